"""Regenerate the project dialect's Python module from famdq.xml (reproducibly).

    python -m famdq_link.mavlink.regen           # rewrite famdq_link/mavlink/famdq.py
    python -m famdq_link.mavlink.regen --check   # regenerate into a temp dir, compare, exit 1 if stale

famdq.xml includes common.xml, which includes standard.xml and minimal.xml. mavgen resolves an
include relative to the including file, so the generation runs in a temporary directory holding
famdq.xml beside the three public MAVLink XMLs that the pinned pymavlink wheel ships
(pymavlink/dialects/v20/). Same pymavlink version + same famdq.xml -> byte-identical module.
Output: exit code 0 (written / up to date), 1 (stale, with a unified diff summary), 2 (bad input).
"""

from __future__ import annotations

import argparse
import contextlib
import difflib
import io
import shutil
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
XML_PATH = HERE / "famdq.xml"
MODULE_PATH = HERE / "famdq.py"
# The XMLs famdq.xml needs beside it (the include chain common -> standard -> minimal).
INCLUDED_XMLS = ("common.xml", "standard.xml", "minimal.xml")


def pymavlink_xml_dir() -> Path:
    """The directory of MAVLink 2 XML definitions shipped inside the installed pymavlink."""
    import pymavlink

    return Path(pymavlink.__file__).resolve().parent / "dialects" / "v20"


def generate(xml_path: Path = XML_PATH) -> str:
    """Run mavgen (Python, wire protocol 2.0) on `xml_path`; return the generated module's text.

    Raises RuntimeError with mavgen's messages when generation fails (e.g. a bad XML).
    """
    from pymavlink.generator import mavgen, mavparse

    src_dir = pymavlink_xml_dir()
    with tempfile.TemporaryDirectory(prefix="famdq_regen_") as tmp:
        tmp_dir = Path(tmp)
        for name in INCLUDED_XMLS:
            source = src_dir / name
            if not source.is_file():
                raise RuntimeError(f"pymavlink has no {source}: cannot resolve famdq.xml's includes")
            shutil.copyfile(source, tmp_dir / name)
        xml_copy = tmp_dir / "famdq.xml"
        shutil.copyfile(xml_path, xml_copy)
        out_py = tmp_dir / "famdq.py"
        # validate=False: mavgen's schema check needs lxml (absent); mavparse still checks
        # duplicates, field types and ids, and the test suite checks the result.
        opts = mavgen.Opts(str(out_py), wire_protocol=mavparse.PROTOCOL_2_0, language="Python3", validate=False)
        log = io.StringIO()
        try:
            # mavgen writes only the XMLs' base names into the module header: no path leaks in.
            with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
                ok = mavgen.mavgen(opts, [str(xml_copy)])
        except SystemExit as exc:  # mavgen calls exit() on some errors
            raise RuntimeError(f"mavgen failed on {xml_path}:\n{log.getvalue()}") from exc
        if ok is False or not out_py.is_file():
            raise RuntimeError(f"mavgen failed on {xml_path}:\n{log.getvalue()}")
        return out_py.read_text(encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m famdq_link.mavlink.regen", description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare instead of writing; exit 1 if the module is stale")
    parser.add_argument("--xml", type=Path, default=XML_PATH, help="dialect XML (default: famdq.xml beside this file)")
    parser.add_argument("--module", type=Path, default=MODULE_PATH, help="generated module path (default: famdq.py)")
    args = parser.parse_args(argv)
    if not args.xml.is_file():
        print(f"error: dialect XML {args.xml} not found", file=sys.stderr)
        return 2
    try:
        text = generate(args.xml)
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.check:
        current = args.module.read_text(encoding="utf-8") if args.module.is_file() else ""
        if current == text:
            print(f"{args.module} is up to date with {args.xml}")
            return 0
        diff = list(difflib.unified_diff(current.splitlines(), text.splitlines(), "committed", "regenerated", lineterm=""))
        print(f"{args.module} is stale ({len(diff)} diff lines); run python -m famdq_link.mavlink.regen", file=sys.stderr)
        print("\n".join(diff[:40]), file=sys.stderr)
        return 1
    args.module.write_text(text, encoding="utf-8")
    print(f"wrote {args.module} ({len(text)} characters) from {args.xml}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
