"""`famdq report --out DIR [--quick] [--only NAME ...] [--jobs N]`: the paper's experiments in SITL (issue 7).

Owner: H9. Runs the four experiments of MODEL.md (circle, attitude, torque, screw) in lock-step SITL with the
scenario files' imperfections (link latency + jitter, mocap noise and latency, IMU noise, motor lag) and the
plant's inertia and thrust off the controller's model (tools/report_sweep.py), then the robustness sweep
(circle and attitude with plant mass ±10 %, 5 % loss, 30 ms latency, mocap at 100 Hz). Runs are independent
and seeded: `--jobs N` flies N at once in worker processes. Writes into DIR:

    REPORT.md           paper vs this project per experiment, pass/fail per bound, conditions, figures, sweep
    report.json         {"circle": metrics, "attitude": ..., "torque": ..., "screw": ...} — each the run's
                        metrics.json content (CONTRACT.md) plus "bounds"; {"available": false, ...} when the
                        experiment's scenario file is missing or the run failed
    sweep.json          one row per sweep run
    *.png               the figures;  runs/<experiment>/<variant>/metrics.json + series.npz

Exit 0 when every available experiment ran (bounds failing is a result, not an error), 1 when a run failed.
"""

from __future__ import annotations

import datetime
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from famdq_tools.report_sweep import (EXPERIMENT_NAMES, EXPERIMENTS, INERTIA_SCALE, QUICK_SWEEP, SWEEP,
                                      THRUST_SCALE, experiment)

_PROGRESS_Q = None      # a multiprocessing queue in worker processes (progress of the sim time)


@dataclass(frozen=True)
class Job:
    experiment: str
    variant: str                 # "nominal" or a SWEEP name
    scenario_path: str
    run_dir: str
    quick: bool = False
    inertia_scale: float = INERTIA_SCALE
    thrust_scale: float = THRUST_SCALE

    @property
    def key(self) -> str:
        return f"{self.experiment}/{self.variant}"


def scenario_conditions(s) -> dict:
    """What a run flew with, for the report's conditions table."""
    l1 = s.links.module1
    return {"duration_s": s.duration_s, "seed": s.seed, "mission": s.mission.get("kind"),
            "link_latency_s": l1.latency_s, "link_jitter_s": l1.jitter_s, "link_loss": l1.loss,
            "mocap_rate_hz": s.mocap.rate_hz, "mocap_latency_s": s.mocap.latency_s,
            "mocap_noise_pos_m": s.mocap.noise_pos_m, "mocap_noise_rot_rad": s.mocap.noise_rot_rad,
            "imu_noise": s.imu.noise, "plant_mass_scale": s.plant.mass_scale,
            "plant_inertia_scale": s.plant.inertia_scale, "plant_thrust_scale": s.plant.thrust_scale,
            "controller_hz": s.rates.controller_hz, "module_hz": s.rates.module_hz,
            "physics_hz": s.rates.physics_hz, "fixture": s.fixture.kind}


def series_figures(name: str, series: dict, window_s) -> dict:
    """Figures the bounds need beyond metrics.json: tracked reference amplitudes, screw torque continuity."""
    import numpy as np

    from famdq_tools.report_sweep import torque_continuity
    from famdq_tools.timeseries import tracking_mask
    out: dict = {}
    mask = tracking_mask(series, window_s)
    if name == "attitude" and mask.any():
        out["reference_amplitude_deg"] = [round(float(v), 3) for v in np.max(np.abs(series["att_ref_deg"][mask]), axis=0)]
        out["truth_amplitude_deg"] = [round(float(v), 3) for v in np.max(np.abs(series["att_deg"][mask]), axis=0)]
    if name == "screw":
        out["torque_continuous"] = torque_continuity(series["t_s"], series["screw_depth_m"], series["screw_torque_nm"])
        if len(series["t_s"]):
            out["screw_torque_max_nm"] = round(float(np.max(series["screw_torque_nm"])), 4)
            out["screw_axial_force_max_n"] = round(float(np.max(series["screw_axial_force_n"])), 3)
    return out


def run_job(job: Job) -> dict:
    """Fly one job (in a worker or in-process). Returns {"key", "metrics", "extra", "conditions"} or {"key", "error"}."""
    try:
        from famdq_sitl.lockstep import run_scenario
        from famdq_sitl.scenario import load_scenario
        from famdq_tools.report_sweep import apply_variant, quick, report_conditions
        from famdq_tools.timeseries import FlightRecorder, save_series

        s = report_conditions(load_scenario(job.scenario_path), job.inertia_scale, job.thrust_scale)
        s = apply_variant(s, job.variant)
        if job.quick:
            s = quick(s)
        rec = FlightRecorder(every=1)
        q = _PROGRESS_Q

        def progress(t_s: float, duration_s: float) -> None:
            if q is not None:
                q.put((job.key, t_s, duration_s))

        metrics, _ = run_scenario(s, on_tick=rec, progress=progress)
        m = metrics.to_json()
        series = rec.arrays()
        extra = series_figures(job.experiment, series, m.get("window_s"))
        if rec.crash_reason:
            extra["crash_reason"] = rec.crash_reason
        run_dir = Path(job.run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        save_series(run_dir / "series.npz", series)
        (run_dir / "metrics.json").write_text(json.dumps(m, indent=2) + "\n", encoding="utf-8")
        return {"key": job.key, "metrics": m, "extra": extra, "conditions": scenario_conditions(s)}
    except Exception as exc:     # a run that blows up is reported, never crashes the report
        return {"key": job.key, "error": f"{type(exc).__name__}: {exc}"}


def _init_worker(q) -> None:
    global _PROGRESS_Q
    _PROGRESS_Q = q


class _Progress:
    """A one-line progress bar on a TTY (runs done, sim time of the runs in flight); plain lines otherwise."""

    def __init__(self, total: int, stream=None):
        self.total, self.done = total, 0
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.live: dict[str, tuple[float, float]] = {}
        self.t0 = time.monotonic()

    def update(self, key: str, t_s: float, duration_s: float) -> None:
        self.live[key] = (t_s, duration_s)
        self._draw()

    def finished(self, key: str, ok: bool) -> None:
        self.done += 1
        self.live.pop(key, None)
        if self.tty:
            self._draw()
        else:
            print(f"famdq report: {self.done}/{self.total} {key} {'done' if ok else 'FAILED'} "
                  f"({time.monotonic() - self.t0:.0f} s)", file=self.stream, flush=True)

    def _draw(self) -> None:
        if not self.tty:
            return
        width = 24
        n = int(width * self.done / max(1, self.total))
        live = "  ".join(f"{k} {t:.0f}/{d:.0f}s" for k, (t, d) in list(self.live.items())[:3])
        line = f"\r[{'#' * n}{'.' * (width - n)}] {self.done}/{self.total} runs  {live}"
        print(line[:160].ljust(100), end="", file=self.stream, flush=True)

    def close(self) -> None:
        if self.tty:
            print(file=self.stream, flush=True)


def run_jobs(jobs: list[Job], n_workers: int, progress: _Progress | None = None) -> dict[str, dict]:
    """Run the jobs, n_workers at once (worker processes when > 1). Returns key → run_job's result."""
    results: dict[str, dict] = {}
    if n_workers <= 1 or len(jobs) <= 1:
        global _PROGRESS_Q
        for job in jobs:
            class _Q:
                @staticmethod
                def put(item):
                    if progress is not None:
                        progress.update(*item)
            _PROGRESS_Q = _Q()
            try:
                results[job.key] = run_job(job)
            finally:
                _PROGRESS_Q = None
            if progress is not None:
                progress.finished(job.key, "error" not in results[job.key])
        return results
    import concurrent.futures as cf
    import multiprocessing as mp
    import queue as queue_mod
    ctx = mp.get_context("spawn")       # a fresh interpreter per worker: no inherited threads or MuJoCo state
    q = ctx.Queue()
    with cf.ProcessPoolExecutor(max_workers=min(n_workers, len(jobs)), mp_context=ctx,
                                initializer=_init_worker, initargs=(q,)) as pool:
        pending = {pool.submit(run_job, job): job for job in jobs}
        while pending:
            done, _ = cf.wait(pending, timeout=0.5, return_when=cf.FIRST_COMPLETED)
            while True:
                try:
                    item = q.get_nowait()
                except queue_mod.Empty:
                    break
                if progress is not None:
                    progress.update(*item)
            for fut in done:
                job = pending.pop(fut)
                try:
                    results[job.key] = fut.result()
                except Exception as exc:    # a worker that died
                    results[job.key] = {"key": job.key, "error": f"{type(exc).__name__}: {exc}"}
                if progress is not None:
                    progress.finished(job.key, "error" not in results[job.key])
    q.close()
    return results


def plan_jobs(out: Path, *, only=None, quick: bool = False, sweep: bool = True, scenario_dir=None,
              inertia_scale: float = INERTIA_SCALE, thrust_scale: float = THRUST_SCALE):
    """The jobs to fly and the experiments not available: (jobs, {name: reason})."""
    from famdq_sitl.scenario import bundled_scenario
    names = list(only) if only else list(EXPERIMENT_NAMES)
    for n in names:
        experiment(n)                   # KeyError on an unknown name
    jobs, missing = [], {}
    for exp in EXPERIMENTS:
        if exp.name not in names:
            continue
        path = Path(scenario_dir) / f"{exp.scenario}.toml" if scenario_dir else bundled_scenario(exp.scenario)
        if not path.is_file():
            missing[exp.name] = f"scenario file {path} does not exist"
            continue
        variants = ["nominal"]
        if sweep and exp.sweep:
            variants += [v.name for v in SWEEP if not quick or v.name in QUICK_SWEEP]
        for v in variants:
            jobs.append(Job(exp.name, v, str(path), str(out / "runs" / exp.name / v), quick, inertia_scale, thrust_scale))
    return jobs, missing


def build_report(out_dir, *, only=None, quick: bool = False, jobs: int = 2, sweep: bool = True, scenario_dir=None,
                 inertia_scale: float = INERTIA_SCALE, thrust_scale: float = THRUST_SCALE, stream=None) -> dict:
    """Fly, plot and write the report into out_dir. Returns report.json's content."""
    from famdq_link.vehicle import load_vehicle
    from famdq_tools.report_md import write_outputs

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plan, missing = plan_jobs(out, only=only, quick=quick, sweep=sweep, scenario_dir=scenario_dir,
                              inertia_scale=inertia_scale, thrust_scale=thrust_scale)
    progress = _Progress(len(plan), stream)
    wall0 = time.perf_counter()
    try:
        results = run_jobs(plan, jobs, progress)
    finally:
        progress.close()
    meta = {"generated_utc": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "quick": quick, "jobs": jobs, "wall_time_s": round(time.perf_counter() - wall0, 1),
            "inertia_scale": inertia_scale, "thrust_scale": thrust_scale,
            "selected": list(only) if only else list(EXPERIMENT_NAMES)}
    return write_outputs(out, plan, results, missing, load_vehicle(), meta)


def register(subparsers) -> None:
    p = subparsers.add_parser("report", help="the paper's experiments in SITL, with plots and a table against the paper",
                              description="Fly the paper's four experiments (circle, attitude, torque, screw) in "
                                          "lock-step SITL with realistic imperfections, then a robustness sweep; write "
                                          "DIR/REPORT.md, DIR/report.json, DIR/sweep.json and PNG figures.")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    p.add_argument("--quick", action="store_true", help="shortened runs and a two-variant sweep (for tests)")
    p.add_argument("--only", metavar="NAME", nargs="+", choices=EXPERIMENT_NAMES,
                   help=f"only these experiments ({', '.join(EXPERIMENT_NAMES)})")
    p.add_argument("--jobs", type=int, default=2, metavar="N", help="runs flown at once (worker processes; default 2)")
    p.add_argument("--no-sweep", action="store_true", help="skip the robustness sweep")
    p.add_argument("--scenarios", metavar="DIR", help="read <experiment>.toml from DIR instead of the bundled scenarios")
    p.add_argument("--inertia-scale", type=float, default=INERTIA_SCALE,
                   help=f"plant inertia × (off the controller's model; default {INERTIA_SCALE})")
    p.add_argument("--thrust-scale", type=float, default=THRUST_SCALE,
                   help=f"plant rotor thrust × (default {THRUST_SCALE})")
    p.set_defaults(handler=_handler)


def _handler(args) -> int:
    from famdq_link.cli import EXIT_BAD_INPUT, EXIT_OK, EXIT_RUNTIME
    if args.jobs < 1:
        print(f"famdq report: error: --jobs must be ≥ 1, got {args.jobs}", file=sys.stderr)
        return EXIT_BAD_INPUT
    for flag, v in (("--inertia-scale", args.inertia_scale), ("--thrust-scale", args.thrust_scale)):
        if not (math.isfinite(v) and 0.2 < v <= 5.0):
            print(f"famdq report: error: {flag} must be in (0.2, 5], got {v}", file=sys.stderr)
            return EXIT_BAD_INPUT
    if args.scenarios and not Path(args.scenarios).is_dir():
        print(f"famdq report: error: --scenarios {args.scenarios}: not a folder", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        Path(args.out).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"famdq report: error: cannot write to {args.out}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    report = build_report(args.out, only=args.only, quick=args.quick, jobs=args.jobs, sweep=not args.no_sweep,
                          scenario_dir=args.scenarios, inertia_scale=args.inertia_scale, thrust_scale=args.thrust_scale)
    failed = [n for n, v in report.items() if v.get("available") is False and v.get("error")]
    print(f"wrote {Path(args.out) / 'REPORT.md'} and {Path(args.out) / 'report.json'}")
    for name, v in report.items():
        if v.get("available") is False and v.get("error"):
            print(f"  {name}: run FAILED ({v['error']})")
        elif v.get("available") is False:
            print(f"  {name}: not available ({v.get('reason')})")
        else:
            passed = sum(b["passed"] for b in v["bounds"])
            print(f"  {name}: {passed}/{len(v['bounds'])} bounds met")
    return EXIT_RUNTIME if failed else EXIT_OK
