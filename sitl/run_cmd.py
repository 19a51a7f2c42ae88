"""`famdq run SCENARIO.toml --out DIR`: one lock-step SITL run (CONTRACT.md).

Writes DIR/metrics.json (errors from the plant's truth), DIR/flight.rrd (the Rerun recording of
the central controller's telemetry) and DIR/flight.tlog (every MAVLink message in and out of both
module links), plus DIR/scenario.toml (a copy of what was flown). Exit 0 when the mission
completed, 1 when it did not (crash, failsafe, timeout), 2 on a bad scenario file.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser("run", help="a lock-step SITL run of one scenario",
                              description="Run one scenario in lock-step SITL; write metrics.json, flight.rrd, flight.tlog.")
    p.add_argument("scenario", metavar="SCENARIO.toml", help="scenario file (see sitl/scenario.py; bundled: sitl/scenarios/)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(handler=run)


def run(args) -> int:
    from famdq_sitl.scenario import load_scenario

    scenario = load_scenario(args.scenario)          # ConfigError → exit 2 (cli.py)
    from famdq_link.mission import mission_from_dict
    mission_from_dict(scenario.mission, args.scenario, "mission")   # validate before anything is written
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(args.scenario, out / "scenario.toml")
    except OSError as exc:
        print(f"famdq run: cannot write to {out}: {exc}", file=sys.stderr)
        return 2

    from famdq_sitl.lockstep import run_scenario

    show = not args.quiet and sys.stderr.isatty()

    def progress(t_s: float, duration_s: float) -> None:
        if show:
            print(f"\r  sim {t_s:6.1f} / {duration_s:.0f} s", end="", file=sys.stderr, flush=True)

    metrics, _ = run_scenario(scenario, out_dir=out, progress=progress)
    if show:
        print(file=sys.stderr)
    result = metrics.to_json()
    (out / "metrics.json").write_text(json.dumps(result, indent=2) + "\n")
    print(summary(result, out))
    return 0 if result["completed"] else 1


def summary(m: dict, out: Path) -> str:
    fmt = lambda v: "[" + ", ".join(f"{x:.3f}" for x in v) + "]"  # noqa: E731
    why = f" ({m['crash_reason']})" if m.get("crash_reason") else ""
    lines = [
        f"scenario {m['scenario']} (seed {m['seed']}): {'completed' if m['completed'] else 'NOT completed'}"
        f"{', CRASHED' + why if m['crashed'] else ''}; final phase {m.get('final_phase', '?')}",
        f"  simulated {m['sim_time_s']:.1f} s in {m['wall_time_s']:.1f} s ({m['real_time_factor']}× real time)",
        f"  position error max {fmt(m['position_error_max_m'])} m, rms {fmt(m['position_error_rms_m'])} m",
        f"  EE attitude error max {fmt(m['attitude_error_max_deg'])} deg, rms {fmt(m['attitude_error_rms_deg'])} deg",
        f"  failsafes: {', '.join(m['failsafes']) or 'none'}",
    ]
    if m["fixture"]["max_torque_nm"] or m["fixture"]["screw_depth_m"]:
        lines.append(f"  fixture: max torque {m['fixture']['max_torque_nm']:.3f} N·m, screw depth "
                     f"{m['fixture']['screw_depth_m'] * 1000:.1f} mm")
    lines.append(f"  wrote {out / 'metrics.json'}, {out / 'flight.rrd'}, {out / 'flight.tlog'}")
    return "\n".join(lines)
