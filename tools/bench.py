"""`famdq bench [--json FILE] [--only NAME]`: the project's benchmarks, measured side by side in one run.

Owner: H1 (registry and `controller_tick`); others add entries with `@benchmark("name")`.

Registry: `BENCHMARKS: dict[name, fn() -> {figure: (value, unit)}]`. Each function measures on
the machine it runs on and returns plain numbers; nothing here is a pass/fail test.
`--json FILE` writes `{name: {figure: {"value": v, "unit": u}}}`.

Benchmarks here:
  controller_tick — one central-controller tick for one pose sample: GlobalController.update
      (position loop, pointing, allocation with the vehicle limits, τ_d1, setpoint mapping with
      the thrust curve, servo). 500 warm-up ticks, then ≥ 5000 timed ticks over a set of
      pose samples along the paper's circle with noise. Target p99 ≤ 150 µs (issue 2).
  allocation — `allocate` alone with the vehicle limits, on the same demands.
  vec3_numpy_vs_float — why the hot path is scalar Python: one rotate + cross + norm on
      3-vectors with numpy vs plain floats.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

Figures = dict[str, tuple[float, str]]
BENCHMARKS: dict[str, Callable[[], Figures]] = {}


# The modules that register benchmarks, loaded once by `load_all()` (the command and `run` call it):
# one list, so a benchmark is never missing because nobody happened to import its module.
PLUGIN_MODULES = (
    "famdq_tools.params_bench",      # params_upload (H6)
    "famdq_tools.link_bench",        # link_setpoints (H7a)
    "famdq_tools.fc_bench",          # module_fc_tick (H3)
    "famdq_tools.telemetry_bench",   # telemetry_200hz, telemetry_lockstep_tick (H8)
    "famdq_tools.bench_figures",     # setpoint_path, lockstep_rtf, process_cpu (H9)
    "famdq_tools.bench_sim",         # lockstep_plant_fcs_rtf (H12)
)


def load_all() -> None:
    """Import every benchmark module in PLUGIN_MODULES (idempotent)."""
    import importlib
    for name in PLUGIN_MODULES:
        importlib.import_module(name)


def benchmark(name: str):
    """Decorator: add `fn() -> {figure: (value, unit)}` to BENCHMARKS under `name`."""
    def deco(fn):
        if name in BENCHMARKS:
            raise ValueError(f"benchmark {name!r} registered twice")
        BENCHMARKS[name] = fn
        return fn
    return deco


def _percentile(sorted_values: list[float], q: float) -> float:
    """Nearest-rank percentile of an ascending list (q in [0, 100])."""
    k = max(0, min(len(sorted_values) - 1, math.ceil(q / 100.0 * len(sorted_values)) - 1))
    return sorted_values[k]


def _timing_figures(samples_ns: list[int], cpu_ns: list[int] | None = None) -> Figures:
    """Wall-clock median/p99/max of the samples; with cpu_ns also this thread's CPU time (what the
    code costs when the scheduler does not take the core away — on a shared machine the wall p99
    measures the neighbours as much as the code)."""
    us = sorted(s / 1000.0 for s in samples_ns)
    figs = {"median_us": (statistics.median(us), "µs"), "p99_us": (_percentile(us, 99.0), "µs"),
            "max_us": (us[-1], "µs")}
    if cpu_ns is not None:
        cpu = sorted(s / 1000.0 for s in cpu_ns)
        figs["cpu_median_us"] = (statistics.median(cpu), "µs")
        figs["cpu_p99_us"] = (_percentile(cpu, 99.0), "µs")
    figs["ticks"] = (float(len(us)), "")
    return figs


def _pose_samples(n: int):
    """n VehicleState/Reference pairs along the paper's circle (r = 0.75 m), with small errors and noise."""
    import numpy as np

    from famdq_link.control import Reference
    from famdq_link.frames import expm_so3, rot_y
    from famdq_link.state import VehicleState

    rng = np.random.default_rng(0)
    period_s, radius_m = 8.0, 0.75
    out = []
    for k in range(n):
        t = k * 0.005
        w = 2 * math.pi / period_s
        p = np.array([radius_m * math.cos(w * t), radius_m * math.sin(w * t), 1.0])
        v = np.array([-radius_m * w * math.sin(w * t), radius_m * w * math.cos(w * t), 0.0])
        a = -w * w * (p - [0, 0, 1.0])
        R_we = expm_so3(rng.normal(0, 0.02, 3))
        th = (rng.normal(0, 0.05), rng.normal(0, 0.05))
        state = VehicleState(t_s=t, p_w=p + rng.normal(0, 0.01, 3), v_w=v + rng.normal(0, 0.02, 3),
                             R_wb=R_we @ rot_y(th[0]), omega_b=rng.normal(0, 0.1, 3), R_we=R_we,
                             phi_rad=(rng.normal(0, 0.1), rng.normal(0, 0.1)), theta_rad=th)
        out.append((state, Reference(p_w=p, v_w=v, a_w=a, R_we=np.eye(3))))
    return out


@benchmark("controller_tick")
def bench_controller_tick(ticks: int = 5000, warmup: int = 500) -> Figures:
    from famdq_link.control import GlobalController
    from famdq_link.gains import load_gains
    from famdq_link.vehicle import load_vehicle

    ctrl = GlobalController(load_vehicle(), load_gains())
    samples = _pose_samples(1000)
    dt = 0.005
    for k in range(warmup):
        s, r = samples[k % len(samples)]
        ctrl.update(s, r, dt)
    gc.collect()
    clock, cpu_clock = time.perf_counter_ns, time.thread_time_ns
    times, cpu = [], []
    for k in range(ticks):
        s, r = samples[k % len(samples)]
        c0 = cpu_clock()
        t0 = clock()
        ctrl.update(s, r, dt)
        t1 = clock()
        cpu.append(cpu_clock() - c0)
        times.append(t1 - t0)
    figs = _timing_figures(times, cpu)
    figs["target_p99_us"] = (150.0, "µs")
    return figs


@benchmark("allocation")
def bench_allocation(calls: int = 5000) -> Figures:
    from famdq_link.allocation import AllocationLimits, allocate
    from famdq_link.control import GlobalController
    from famdq_link.gains import load_gains
    from famdq_link.vehicle import load_vehicle

    vehicle = load_vehicle()
    ctrl = GlobalController(vehicle, load_gains())
    demands = []
    for s, r in _pose_samples(500):            # the controller's own demands along the circle
        ctrl.update(s, r, 0.005)
        d = ctrl.last
        demands.append((d.f_e, d.pointing.tau_x_e, d.pointing.tau_z_e,
                        ((s.phi_rad[0], s.theta_rad[0]), (s.phi_rad[1], s.theta_rad[1]))))
    limits = AllocationLimits.from_vehicle(vehicle)
    L = vehicle.geometry.arm_length_m
    clock, cpu_clock = time.perf_counter_ns, time.thread_time_ns
    times, cpu = [], []
    for k in range(calls):
        f_e, tx, tz, cur = demands[k % len(demands)]
        c0 = cpu_clock()
        t0 = clock()
        allocate(f_e, tx, tz, L, cur, limits=limits)
        t1 = clock()
        cpu.append(cpu_clock() - c0)
        times.append(t1 - t0)
    return _timing_figures(times, cpu)


@benchmark("vec3_numpy_vs_float")
def bench_vec3(reps: int = 20000) -> Figures:
    import numpy as np

    from famdq_link.control.linalg3 import cross, mtv, norm

    R = np.eye(3)
    a, b = np.array([0.1, 0.2, 0.3]), np.array([0.3, -0.1, 0.2])
    Rl, al, bl = tuple(R.tolist()), tuple(a.tolist()), tuple(b.tolist())
    clock = time.perf_counter_ns
    t0 = clock()
    for _ in range(reps):
        np.linalg.norm(np.cross(R.T @ a, b))
    t1 = clock()
    for _ in range(reps):
        norm(cross(mtv(Rl, al), bl))
    t2 = clock()
    return {"numpy_us": ((t1 - t0) / reps / 1000.0, "µs"), "float_us": ((t2 - t1) / reps / 1000.0, "µs")}


@benchmark("machine_speed")
def bench_machine_speed(reps: int = 2000) -> Figures:
    """A fixed pure-Python loop (2000 float additions), median and p99 of its wall time: the yardstick to
    read the other figures against. On this VM it was seen anywhere from 78 to 134 µs median within minutes
    (the host's load), and its p99/median ratio is the scheduler jitter every p99 figure here carries."""
    def work():
        s = 0.0
        for i in range(2000):
            s += i * 0.5
        return s

    clock = time.perf_counter_ns
    times = []
    for _ in range(reps):
        t0 = clock()
        work()
        times.append(clock() - t0)
    figs = _timing_figures(times)
    figs["p99_over_median"] = (figs["p99_us"][0] / figs["median_us"][0], "×")
    return figs


# ---- the command ----------------------------------------------------------------------------

def run(names: list[str] | None = None, errors: dict[str, str] | None = None) -> dict[str, Figures]:
    """Run the named benchmarks (all by default) one after the other; returns their figures.

    Unknown names raise KeyError before anything runs. With `errors` (a dict), a benchmark that
    raises is recorded there as {name: message} and the others still run; without it, it raises.
    """
    load_all()
    chosen = names or list(BENCHMARKS)
    unknown = [n for n in chosen if n not in BENCHMARKS]
    if unknown:
        raise KeyError(f"unknown benchmark(s) {', '.join(unknown)} (known: {', '.join(BENCHMARKS)})")
    results = {}
    for name in chosen:
        if errors is None:
            results[name] = BENCHMARKS[name]()
            continue
        try:
            results[name] = BENCHMARKS[name]()
        except Exception as exc:  # one broken benchmark must not hide the others' figures
            errors[name] = f"{type(exc).__name__}: {exc}"
    return results


def format_table(results: dict[str, Figures]) -> str:
    rows = [("benchmark", "figure", "value", "unit")]
    for name, figs in results.items():
        for fig, (value, unit) in figs.items():
            rows.append((name, fig, f"{value:.3f}" if abs(value) < 1e6 else f"{value:.3e}", unit))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = ["  ".join(c.ljust(w) if i != 2 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def to_json(results: dict[str, Figures]) -> dict:
    return {name: {fig: {"value": float(v), "unit": u} for fig, (v, u) in figs.items()} for name, figs in results.items()}


def _handler(args) -> int:
    from famdq_link.cli import EXIT_BAD_INPUT, EXIT_OK, EXIT_RUNTIME
    errors: dict[str, str] = {}
    try:
        results = run(args.only, errors)
    except KeyError as exc:
        print(f"famdq bench: error: {exc.args[0]}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(format_table(results), flush=True)
    for name, message in errors.items():
        print(f"famdq bench: error: benchmark {name} failed: {message}", file=sys.stderr)
    if args.json:
        path = Path(args.json)
        try:
            path.write_text(json.dumps(to_json(results), indent=2) + "\n", encoding="utf-8")
        except OSError as exc:
            print(f"famdq bench: error: {path}: cannot write ({exc.strerror or exc})", file=sys.stderr)
            return EXIT_BAD_INPUT
    return EXIT_RUNTIME if errors else EXIT_OK


def register(subparsers) -> None:
    load_all()
    p = subparsers.add_parser("bench", help="run the benchmarks and print a table",
                              description="Run the project's benchmarks side by side and print a table "
                                          "(figures with units). Known: " + ", ".join(BENCHMARKS) + ".")
    p.add_argument("--json", metavar="FILE", help='also write {name: {figure: {"value": v, "unit": u}}} to FILE')
    p.add_argument("--only", metavar="NAME", action="append", help="run only this benchmark (repeatable)")
    p.set_defaults(handler=_handler)


if __name__ == "__main__":  # python -m famdq_tools.bench
    parser = argparse.ArgumentParser(prog="famdq_tools.bench")
    sub = parser.add_subparsers()
    register(sub)
    sys.exit(_handler(parser.parse_args(["bench", *sys.argv[1:]])))
