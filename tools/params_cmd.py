"""`famdq params upload|download|diff` — module parameters on and off the vehicles (issue 5).

Owner: H6. CONTRACT.md: `famdq params upload|download|diff --connect CONN --file FILE [--dry-run]`;
exit 0 success, 2 bad input (nothing written), 1 failure at run time — for `diff` too (a difference is a
result, not a failure); `diff --exit-code` adds 3 = "the values differ", so a script can test for one
without mistaking a lost link for it.
Each action has its own parser (`famdq params upload --help` shows upload's options and sequence).

Both modules in one call: repeat the pair, `--connect C1 --file F1 --connect C2 --file F2`
(the i-th --file goes with the i-th --connect). `diff` with two --file and no --connect
compares the files. Order of an upload, for every module before any write:
connect → HEARTBEAT → fetch every parameter → validate the whole file (famdq_tools.params_plan);
only when all modules validate: backup of each module's current values
(`FILE.backup-<sysid>-<UTC>.params` beside FILE, or --backup PATH) → write, each value read back
(famdq_tools.params_client) → report changed / already matched / failed. A lost link is
exit 1 with what was and was not written; the backup stays, and a rerun finishes the job
(values already written now match and are skipped).
"""

from __future__ import annotations

import datetime as _dt
import sys
from dataclasses import dataclass
from pathlib import Path

from famdq_link.config import ConfigError
from famdq_link.params_file import ParamEntry, read_params_file, write_qgc_params
from famdq_tools import params_bench  # noqa: F401  (registers "params_upload" in famdq bench)

EXIT_OK, EXIT_RUNTIME, EXIT_BAD_INPUT = 0, 1, 2
EXIT_DIFFER = 3                 # `diff --exit-code` only: the values differ (0/1/2 keep CONTRACT.md's meaning)

UPLOAD_HELP = """Put a .params file on a module flight controller, every value read back.

For every module before any write: connect → HEARTBEAT → fetch every parameter → validate the whole file;
only when all validate: a backup of each module's current values (FILE.backup-<sysid>-<UTC>.params beside
FILE, or --backup PATH) → write → report changed / already matched / failed. A lost link is exit 1 with
what was and was not written; the backup stays and the same command finishes the job.
Both modules: --connect C1 --file F1 --connect C2 --file F2.
Exit: 0 written (or nothing to change), 2 bad input (nothing written), 1 failure at run time."""
DOWNLOAD_HELP = """Fetch every parameter of a module into a QGroundControl .params file.
Both modules: --connect C1 --file F1 --connect C2 --file F2.
Exit: 0 written, 2 bad input, 1 failure at run time."""
DIFF_HELP = """Compare a .params file with a module's values (--connect CONN --file FILE), or two files
(--file A --file B, no --connect). Nothing is written.
Exit: 0 compared (same or different), 2 bad input (a file, a value the module would refuse), 1 failure at
run time (no vehicle, link lost). With --exit-code: 3 when the values differ (or a name is on one side only)."""


def _common(p) -> None:
    p.add_argument("--connect", action="append", default=[], metavar="CONN",
                   help="pymavlink connection string of a module (e.g. udpin:127.0.0.1:14541); repeat for module 2")
    p.add_argument("--file", action="append", default=[], metavar="FILE",
                   help="parameter file (QGC .params, or NAME VALUE / NAME,VALUE); repeat, paired with --connect")
    p.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing secret (64 hex digits)")
    p.add_argument("--system", type=int, action="append", default=[], metavar="SYSID",
                   help="expected system id per --connect (default: the file's sysid, else the first vehicle heard)")
    p.add_argument("--encoding", choices=["auto", "bytewise", "ccast"], default="auto",
                   help="INT parameter encoding (auto: ArduPilot C-cast, otherwise byte-wise as PX4)")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S", help="seconds to wait for a vehicle (default 5)")
    p.add_argument("--retries", type=int, default=3, help="re-sends per parameter (default 3)")
    p.add_argument("--echo-timeout", type=float, default=0.5, metavar="S",
                   help="wait for one PARAM_VALUE echo before re-sending a PARAM_SET (default 0.5)")
    p.add_argument("--link-timeout", type=float, default=3.0, metavar="S",
                   help="silence from the vehicle that means the link is lost (default 3)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar even on a terminal")


def register(subparsers) -> None:
    import argparse

    p = subparsers.add_parser(
        "params", help="module parameters: upload, download, diff (QGroundControl .params)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Put a .params file on a module flight controller, fetch one, or compare.\n\n"
                    "  famdq params upload|download|diff --connect CONN --file FILE [--dry-run] [--signing-key FILE]\n\n"
                    "Both modules at once: --connect C1 --file F1 --connect C2 --file F2 (--dry-run: upload only).\n"
                    "`famdq params ACTION --help` shows each action's options and exit codes "
                    "(0 success, 2 bad input, 1 failure at run time; diff --exit-code: 3 when the values differ).")
    actions = p.add_subparsers(dest="action", metavar="{upload,download,diff}", required=True)
    fmt = argparse.RawDescriptionHelpFormatter
    up = actions.add_parser("upload", help="write a .params file to module(s), read back, with a backup",
                            description=UPLOAD_HELP, formatter_class=fmt)
    _common(up)
    up.add_argument("--dry-run", action="store_true", help="print what would change, write nothing")
    up.add_argument("--backup", action="append", default=[], metavar="PATH",
                    help="where to save the vehicle's current values (default FILE.backup-<sysid>-<UTC>.params)")
    up.add_argument("--verbose", "-v", action="store_true", help="also list values that already match")
    down = actions.add_parser("download", help="fetch module(s)' parameters into .params file(s)",
                              description=DOWNLOAD_HELP, formatter_class=fmt)
    _common(down)
    diff = actions.add_parser("diff", help="compare a file with a module, or two files (--exit-code: exit 3 if they differ)",
                              description=DIFF_HELP, formatter_class=fmt)
    _common(diff)
    diff.add_argument("--verbose", "-v", action="store_true", help="also list values that already match")
    diff.add_argument("--exit-code", action="store_true",
                      help="exit 3 when the values differ (default: 0 whenever the comparison ran)")
    for q in (up, down, diff):
        q.set_defaults(handler=run, dry_run=False, backup=[], verbose=False, exit_code=False)


@dataclass
class _Job:
    conn: str
    file: Path
    client: object = None
    mav: object = None
    remote: dict | None = None
    pf: object = None
    plan: object = None
    sysid: int | None = None
    backup: Path | None = None


def _progress_bar(label: str, enabled: bool):
    if not enabled:
        return None

    def show(done, total, name):
        width = 30
        filled = int(width * done / total) if total else width
        sys.stderr.write(f"\r{label} [{'#' * filled}{'.' * (width - filled)}] {done}/{total} {name:<16}")
        if done >= total:
            sys.stderr.write("\n")
        sys.stderr.flush()
    return show


def backup_path(file: Path, sysid: int, now_utc: _dt.datetime) -> Path:
    """`FILE.backup-<sysid>-<YYYYmmddTHHMMSSZ>.params` beside FILE (never overwrites one)."""
    stamp = now_utc.strftime("%Y%m%dT%H%M%SZ")
    base = file.with_name(f"{file.name}.backup-{sysid}-{stamp}.params")
    n, candidate = 1, base
    while candidate.exists():
        candidate = base.with_name(f"{file.name}.backup-{sysid}-{stamp}-{n}.params")
        n += 1
    return candidate


def _entries_of(remote: dict, sysid: int, compid: int) -> list[ParamEntry]:
    return [ParamEntry(p.name, p.value, p.type, sysid, compid) for p in remote.values()]


def _open(job: _Job, args, key, expected):
    from famdq_link.mavlink import open_connection
    from famdq_tools.params_client import GCS_COMPID, GCS_SYSID, ParamClient
    try:
        job.mav = open_connection(job.conn, source_system=GCS_SYSID, source_component=GCS_COMPID, signing_key=key)
    except ValueError as exc:
        raise ConfigError("command line", "--connect", str(exc)) from None
    byte_wise = {"auto": None, "bytewise": True, "ccast": False}[args.encoding]
    job.client = ParamClient(job.mav, target_system=expected, byte_wise=byte_wise, retries=args.retries,
                             timeout_s=args.echo_timeout, link_timeout_s=args.link_timeout)


def run(args) -> int:
    """The `famdq params` handler; returns the exit code."""
    from famdq_tools.params_client import LinkLost
    from famdq_tools.params_plan import diff_files, format_file_diff, format_plan, plan_upload

    out = sys.stdout
    if args.action == "diff" and not args.connect:
        if len(args.file) != 2:
            raise ConfigError("command line", "--file", "diff without --connect compares two files: give --file A --file B")
        a, b = (read_params_file(f) for f in args.file)
        d = diff_files(a, b)
        print("\n".join(format_file_diff(d, args.file[0], args.file[1])), file=out)
        return EXIT_DIFFER if args.exit_code and (d.differ or d.only_a or d.only_b) else EXIT_OK
    if not args.connect:
        raise ConfigError("command line", "--connect", "give --connect CONN (one per module)")
    if len(args.file) != len(args.connect):
        raise ConfigError("command line", "--file", f"{len(args.connect)} --connect but {len(args.file)} --file: give one file per connection")
    if args.backup and len(args.backup) != len(args.connect):
        raise ConfigError("command line", "--backup", "give one --backup per --connect, or none")
    if args.system and len(args.system) != len(args.connect):
        raise ConfigError("command line", "--system", "give one --system per --connect, or none")
    key = None
    if args.signing_key:
        from famdq_link.mavlink import load_signing_key
        key = load_signing_key(args.signing_key)         # ConfigError naming the file → exit 2
    jobs = [_Job(c, Path(f)) for c, f in zip(args.connect, args.file)]
    show_bar = sys.stderr.isatty() and not args.no_progress
    try:
        # 1. read and check every file first (exit 2 before any link is opened), then open the links
        for i, job in enumerate(jobs):
            job.sysid = args.system[i] if args.system else None
            if args.action in ("upload", "diff"):
                job.pf = read_params_file(job.file)
                ids = job.pf.sysids
                if job.sysid is None and len(ids) == 1:   # mixed sysids: lines of the others are refused later
                    job.sysid = next(iter(ids))
        for job in jobs:
            _open(job, args, key, job.sysid)
        # 2. every vehicle, every parameter, every check — before anything is written
        for job in jobs:
            try:
                info = job.client.wait_vehicle(args.timeout)
            except LinkLost as exc:
                if job.client.other_systems and job.sysid is not None:
                    first = job.pf.entries[0] if job.pf and job.pf.entries else None
                    raise ConfigError(job.file, first.name if first else "sysid",
                                      f"the file is for system {job.sysid}, but {job.conn} has system(s) "
                                      f"{sorted(job.client.other_systems)} (wrong file for this module?)",
                                      first.line if first else None) from None
                raise
            job.sysid = info.sysid
            job.remote = job.client.fetch_all(progress=_progress_bar(f"fetch {info.sysid}", show_bar))
            if args.action == "download":
                continue
            from famdq_sitl.px4_params import PARAMS
            declared = PARAMS if info.byte_wise else None
            job.plan = plan_upload(job.pf, job.remote, info.sysid, declared=declared)
        if args.action == "download":
            for job in jobs:
                info = job.client.vehicle
                write_qgc_params(job.file, _entries_of(job.remote, info.sysid, info.compid),
                                 header=f"Onboard parameters for Vehicle {info.sysid}\n\n"
                                        f"Stack: {info.autopilot_name}\nDownloaded by famdq params from {job.conn}")
                print(f"system {info.sysid}: {len(job.remote)} parameters -> {job.file}", file=out)
            return EXIT_OK
        bad = [job for job in jobs if not job.plan.ok]
        if bad or args.action == "diff" or args.dry_run:
            verb = "differ" if args.action == "diff" else "would change"
            for job in jobs:
                print("\n".join(format_plan(job.plan, verb=verb, verbose=args.verbose, with_errors=False)), file=out)
            if bad:
                n = sum(len(j.plan.errors) for j in bad)
                print(f"famdq params: {n} problem(s) in the file(s); nothing was written", file=sys.stderr)
                for job in bad:
                    for err in job.plan.errors:
                        print(f"famdq: error: {err}", file=sys.stderr)
                return EXIT_BAD_INPUT
            if args.action == "diff" and args.exit_code and any(job.plan.changes for job in jobs):
                return EXIT_DIFFER
            return EXIT_OK
        # 3. backups, then the writes
        now = _dt.datetime.now(_dt.timezone.utc)
        for i, job in enumerate(jobs):
            if not job.plan.changes:
                continue
            info = job.client.vehicle
            path = Path(args.backup[i]) if args.backup else backup_path(job.file, info.sysid, now)
            write_qgc_params(path, _entries_of(job.remote, info.sysid, info.compid),
                             header=f"Backup of system {info.sysid} before famdq params upload of {job.file} "
                                    f"({now.strftime('%Y-%m-%d %H:%M:%S')} UTC)")
            job.backup = path
        status = EXIT_OK
        for job in jobs:
            status = max(status, _upload_one(job, out, show_bar))
        return status
    except (LinkLost, OSError) as exc:
        print(f"famdq params: {exc}", file=sys.stderr)
        return EXIT_RUNTIME
    finally:
        for job in jobs:
            if job.mav is not None:
                job.mav.close()


def _upload_one(job: _Job, out, show_bar: bool) -> int:
    from famdq_link.params_file import format_value
    plan, info = job.plan, job.client.vehicle
    if not plan.changes:
        print(f"system {info.sysid}: nothing to change, {len(plan.unchanged)} already match", file=out)
        return EXIT_OK
    items = [(c.name, c.new, c.type) for c in plan.changes]
    res = job.client.write(items, progress=_progress_bar(f"write {info.sysid}", show_bar))
    print(f"system {info.sysid}: {len(res.confirmed)} changed, {len(plan.unchanged)} already matched, "
          f"{len(res.failed) + len(res.not_sent)} failed; backup {job.backup}", file=out)
    for c in plan.changes:
        if c.name in res.confirmed:
            print(f"  ~ {c.name:<16} {format_value(c.old, c.type):>14} -> {format_value(res.confirmed[c.name], c.type)}", file=out)
    for name, why in res.failed.items():
        print(f"  ! {name:<16} FAILED: {why}", file=out)
    for name in res.not_sent:
        print(f"  ! {name:<16} NOT WRITTEN (never sent)", file=out)
    if res.link_lost:
        print(f"famdq params: link to system {info.sysid} lost: {len(res.confirmed)} of {len(items)} written and "
              f"confirmed, {len(res.failed) + len(res.not_sent)} not confirmed; the backup {job.backup} is intact — "
              f"rerun the same command to finish", file=sys.stderr)
        return EXIT_RUNTIME
    if res.failed:
        print(f"famdq params: {len(res.failed)} parameter(s) of system {info.sysid} failed", file=sys.stderr)
        return EXIT_RUNTIME
    return EXIT_OK
