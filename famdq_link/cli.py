"""The `famdq` command line (CONTRACT.md). Subcommands register here as they are built.

Exit codes: 0 success, 2 bad input (message names file, line or field), 1 failure at run time.
"""

from __future__ import annotations

import argparse
import sys

from famdq_link.config import ConfigError

EXIT_OK, EXIT_RUNTIME, EXIT_BAD_INPUT = 0, 1, 2


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="famdq", description="FAM-DQ flight software: central controller, SITL and tools.")
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    from famdq_link import commands  # each subcommand module adds its own parser
    for register in commands.REGISTRY:
        register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.version:
        from famdq_link import __version__
        print(__version__)
        return EXIT_OK
    if not getattr(args, "handler", None):
        parser.print_help()
        return EXIT_BAD_INPUT
    try:
        return int(args.handler(args) or 0)
    except ConfigError as exc:
        print(f"famdq: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("famdq: interrupted", file=sys.stderr)
        return EXIT_RUNTIME


if __name__ == "__main__":
    sys.exit(main())
