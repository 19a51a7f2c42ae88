"""`famdq replay FILE.rrd|FILE.tlog [--out FILE.rrd] [--spawn | --connect URL | --serve[=HOST[:PORT[:WEB]]]]` (H8).

  FILE.rrd   into a viewer: a spawned native viewer (default), a running one (--connect), or the bundled web
             viewer serving the file bound to 127.0.0.1 (--serve; runs until Ctrl-C). --out does not apply.
  FILE.tlog  converted (famdq_link.telemetry.tlog_frames) into a recording with the live stream's entities:
             --out FILE.rrd writes it (no viewer; what tests use), else it goes to the viewer chosen as above.
Timeline: a lock-step log (timestamps from LOCKSTEP_EPOCH_UNIX_S on) replays on "sim_time" in sim seconds, as the
live recording did; any other log on "flight_time", seconds since its first message.
Exit codes: 0 done, 2 bad input (missing/unreadable/not a recording or a .tlog — the message names the file),
1 a failure at run time (the viewer would not start).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

EXIT_OK, EXIT_RUNTIME, EXIT_BAD_INPUT = 0, 1, 2


def _bad(msg: str) -> int:
    print(f"famdq replay: error: {msg}", file=sys.stderr)
    return EXIT_BAD_INPUT


def convert_tlog(tlog_path, target, *, vehicle=None, rate_hz: float = 50.0, recording_id: str | None = None):
    """Read a .tlog and write it as a Rerun recording to `target` (a RerunSink target). Returns (sink stats, counters).

    Raises ValueError for a file that is not a .tlog (read_tlog) or holds no MAVLink message."""
    from famdq_link.telemetry.rerun_sink import RerunSink
    from famdq_link.telemetry.tlog import LOCKSTEP_EPOCH_UNIX_S, read_tlog
    from famdq_link.telemetry.tlog_frames import TlogFrames

    if vehicle is None:
        from famdq_link.vehicle import load_vehicle
        vehicle = load_vehicle()
    conv = TlogFrames(vehicle, rate_hz=rate_hz)
    t0 = None
    timeline = "flight_time"
    t_last = None
    for t_unix, msg in read_tlog(tlog_path):
        if t0 is None:
            lockstep = LOCKSTEP_EPOCH_UNIX_S <= t_unix < LOCKSTEP_EPOCH_UNIX_S + 86_400.0
            t0 = LOCKSTEP_EPOCH_UNIX_S if lockstep else t_unix
            timeline = "sim_time" if lockstep else "flight_time"
        t_last = t_unix - t0
        conv.add(t_last, msg)
    if t0 is None:
        raise ValueError(f"{tlog_path}: no MAVLink message in this .tlog")
    conv.finish(t_last)
    rid = recording_id or f"replay-{Path(tlog_path).stem}"
    sink = RerunSink(target, recording_id=rid, timeline=timeline, vehicle=vehicle, threaded=False)
    for f in conv.frames:
        sink.log(f)
    for e in conv.events:
        sink.event(*e)
    stats = sink.close()
    return stats, {**conv.counters, "frames": len(conv.frames), "events": len(conv.events)}


def _rrd_ok(path: Path) -> str | None:
    """None if `path` reads as a Rerun recording, else why not."""
    try:
        from rerun.chunk import RrdReader
        if not RrdReader(str(path)).recordings():
            return "holds no recording"
    except Exception as exc:
        return f"is not a Rerun recording ({exc})"
    return None


def _viewer(args, rrd: Path) -> int:
    """Open an .rrd in the viewer the flags ask for."""
    from famdq_link.telemetry.sinks import free_port, parse_target, rerun_binary
    if args.connect:
        import rerun as rr
        from rerun.chunk import RrdReader
        rec_entry = RrdReader(str(rrd)).recordings()[0]
        rec = rr.RecordingStream(rec_entry.application_id, recording_id=rec_entry.recording_id)
        rec.connect_grpc(parse_target(f"connect {args.connect}").url)
        rec.log_file_from_path(str(rrd))
        rec.flush(timeout_sec=10.0)
        rec.disconnect()
        return EXIT_OK
    if args.serve is not None:
        t = parse_target("serve" + (":" + args.serve if args.serve else ""))
        port, web = t.port or free_port(t.host), t.web_port or free_port(t.host)
        print(f"famdq replay: web viewer at http://{t.host}:{web} (Ctrl-C to stop)", flush=True)
        cmd = [rerun_binary(), "--serve-web", "--bind", t.host, "--port", str(port), "--web-viewer-port", str(web), str(rrd)]
    else:
        cmd = [rerun_binary(), str(rrd)]
    try:
        return EXIT_OK if subprocess.call(cmd) == 0 else EXIT_RUNTIME
    except OSError as exc:
        print(f"famdq replay: cannot start the viewer: {exc}", file=sys.stderr)
        return EXIT_RUNTIME


def run(args) -> int:
    path = Path(args.file)
    if not path.is_file():
        return _bad(f"{path}: no such file")
    suffix = path.suffix.lower()
    if sum(bool(x) for x in (args.spawn, args.connect, args.serve is not None)) > 1:
        return _bad("choose one of --spawn, --connect, --serve")
    if suffix == ".rrd":
        if args.out:
            return _bad(f"--out converts a .tlog; {path} is already a recording")
        why = _rrd_ok(path)
        if why:
            return _bad(f"{path} {why}")
        return _viewer(args, path)
    if suffix != ".tlog":
        return _bad(f"{path}: expected a .rrd recording or a .tlog MAVLink log (by its extension)")
    if args.out and Path(args.out).suffix.lower() != ".rrd":
        return _bad(f"--out {args.out}: the output must be a .rrd file")
    try:
        if args.out:
            stats, counters = convert_tlog(path, args.out)
            print(f"famdq replay: {path} → {args.out}: {counters['frames']} frames, {counters['events']} events"
                  f" from {counters['messages']} messages")
            return EXIT_OK if stats.errors == 0 else EXIT_RUNTIME
        if args.connect:
            convert_tlog(path, f"connect {args.connect}")
            return EXIT_OK
        tmp = Path(tempfile.mkdtemp(prefix="famdq-replay-")) / (path.stem + ".rrd")
        convert_tlog(path, tmp)
        print(f"famdq replay: converted to {tmp}")
        return _viewer(args, tmp)
    except ValueError as exc:
        return _bad(str(exc))
    except OSError as exc:
        return _bad(f"{path}: cannot read ({exc.strerror or exc})")


def register(subparsers) -> None:
    p = subparsers.add_parser("replay", help="a past flight (.rrd or .tlog) into the Rerun viewer",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", metavar="FILE", help="FILE.rrd (a recording) or FILE.tlog (a MAVLink log)")
    p.add_argument("--out", metavar="FILE.rrd", help="convert a .tlog into this recording instead of viewing it")
    p.add_argument("--spawn", action="store_true", help="a native viewer spawned by famdq (the default)")
    p.add_argument("--connect", metavar="URL", help="a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    p.add_argument("--serve", metavar="HOST[:PORT[:WEB]]", nargs="?", const="",
                   help="the bundled web viewer, bound to 127.0.0.1 unless HOST says otherwise")
    p.set_defaults(handler=run)
