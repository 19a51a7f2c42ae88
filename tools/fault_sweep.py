"""`python -m famdq_tools.fault_sweep`: random compound faults in the lock-step SITL — does every run end safely?

Each case is a scenario drawn from one seed (`random_case`): a hover or a one-lap circle with faults from
ENVELOPE at once — link latency, jitter, loss and outages; mocap rate, latency, dropouts, freezes and
position jumps; wind and gusts; the plant's mass, inertia and thrust off the controller's model. The
envelope is the one the flight software is meant to handle (docs/scenarios.md); beyond it (slower links,
stronger wind) crashes are expected, and the preflight refuses links slower than its latency limit.

    python -m famdq_tools.fault_sweep --n 40 --seed 5000 --out out/sweep [--jobs 2]

writes DIR/cases/SEED.toml (each an ordinary scenario file: `famdq run DIR/cases/5003.toml --out X` replays
it), DIR/sweep.json (per case: seed, completed, crashed, crash_reason, failsafes, final_phase) and prints a
table. Exit 0 when no case crashed, 1 when one did, 2 on bad arguments. A crash is the plant's: a non-foot
part touching the floor or a tilt past 80°. Found this way (session 4): the open-loop failsafes flying the
model's weight, touchdown judged by height alone, slow links flown; each fixed and tested.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
from pathlib import Path

# The fault envelope: (low, high) of a uniform draw unless said otherwise. Chosen: what an indoor lab with a
# wired or low-latency link sees, with everything going wrong at once.
ENVELOPE = {
    "link_latency_s": (0.0, 0.015), "link_jitter_s": (0.0, 0.005), "link_loss": (0.0, 0.0, 0.02, 0.05, 0.1),
    "outage_chance": 0.25, "outage_s": (0.2, 5.0),
    "mocap_rate_hz": (120.0, 240.0, 360.0), "mocap_latency_s": (0.0, 0.01),
    "dropout_chance": 0.3, "dropout_s": (0.05, 3.0), "freeze_chance": 0.15, "freeze_s": (0.05, 2.0),
    "jump_chance": 0.15, "jump_m": (0.3, 0.2),          # |x| ≤ 0.3 m, |z| ≤ 0.2 m
    "wind_mps": (-0.5, 0.5), "gust_std_mps": (0.0, 0.3),
    "mass_scale": (0.9, 1.15), "inertia_scale": (0.9, 1.1), "thrust_scale": (0.9, 1.1),
    "fault_window_s": (8.0, 20.0),                       # faults start in this span of simulated time
}


def random_case(seed: int) -> dict:
    """The scenario dict (sitl/scenario.py's schema) of case `seed`: the same seed, the same case."""
    r, E = random.Random(seed), ENVELOPE

    def u(key):
        lo, hi = E[key]
        return round(r.uniform(lo, hi), 3)

    def window(key):
        t0 = r.uniform(*E["fault_window_s"])
        return [[round(t0, 2), round(t0 + r.uniform(*E[key]), 2)]]

    if r.random() < 0.5:
        mission = {"kind": "hover", "point_m": [round(r.uniform(-1, 1), 2), round(r.uniform(-1, 1), 2),
                                                round(r.uniform(0.5, 2.0), 2)], "duration_s": round(r.uniform(3, 8), 1)}
    else:
        mission = {"kind": "circle", "center_m": [0.0, 0.0, 1.0], "radius_m": round(r.uniform(0.2, 1.0), 2),
                   "period_s": round(r.uniform(6, 15), 1), "laps": 1}
    links = {}
    for m in ("module1", "module2"):
        links[m] = {"latency_s": u("link_latency_s"), "jitter_s": u("link_jitter_s"), "loss": r.choice(E["link_loss"])}
        if r.random() < E["outage_chance"]:
            links[m]["outages"] = window("outage_s")
    mocap = {"rate_hz": r.choice(E["mocap_rate_hz"]), "latency_s": u("mocap_latency_s")}
    if r.random() < E["dropout_chance"]:
        mocap["dropouts"] = window("dropout_s")
    if r.random() < E["freeze_chance"]:
        mocap["freeze"] = window("freeze_s")
    if r.random() < E["jump_chance"]:
        jx, jz = E["jump_m"]
        mocap["jump_at_s"] = round(r.uniform(*E["fault_window_s"]), 2)
        mocap["jump_m"] = [round(r.uniform(-jx, jx), 3), 0.0, round(r.uniform(-jz, jz), 3)]
    return {"name": f"fault_sweep_{seed}", "seed": seed, "duration_s": 40.0,
            "window": {"relative_to": "mission", "start_s": 0.5, "end_s": 3.0}, "mission": mission,
            "plant": {"mass_scale": u("mass_scale"), "inertia_scale": u("inertia_scale"),
                      "thrust_scale": u("thrust_scale")},
            "links": links, "mocap": mocap,
            "wind": {"velocity_w_mps": [u("wind_mps"), u("wind_mps"), 0.0], "gust_std_mps": u("gust_std_mps")}}


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)                 # a TOML basic string for what these cases hold
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else str(v)


def to_toml(case: dict) -> str:
    """A case as a scenario file: top-level keys, then one [table] per nested dict (two levels deep)."""
    lines = [f"{key} = {_value(v)}" for key, v in case.items() if not isinstance(v, dict)]
    for name, table in ((k, v) for k, v in case.items() if isinstance(v, dict)):
        inner = [(k, v) for k, v in table.items() if isinstance(v, dict)]
        lines.append(f"\n[{name}]")
        lines += [f"{k} = {_value(v)}" for k, v in table.items() if not isinstance(v, dict)]
        for k, sub in inner:
            lines.append(f"\n[{name}.{k}]")
            lines += [f"{kk} = {_value(vv)}" for kk, vv in sub.items()]
    return "\n".join(lines) + "\n"


def run_case(path: str) -> dict:
    """Fly one case file to its end (in a worker process). Returns its outcome; an exception is an outcome too."""
    from famdq_sitl.lockstep import run_scenario
    from famdq_sitl.scenario import load_scenario
    seed = int(Path(path).stem)
    try:
        m = run_scenario(load_scenario(path))[0].to_json()
    except Exception as exc:                 # the sweep reports it, it never stops the sweep
        return {"seed": seed, "error": f"{type(exc).__name__}: {exc}", "crashed": False, "completed": False}
    return {"seed": seed, "completed": m["completed"], "crashed": m["crashed"], "crash_reason": m["crash_reason"],
            "failsafes": m["failsafes"], "final_phase": m["final_phase"], "sim_time_s": m["sim_time_s"]}


def _run_all(paths: list[str], jobs: int) -> list[dict]:
    if jobs <= 1 or len(paths) <= 1:
        return [run_case(p) for p in paths]
    import concurrent.futures as cf
    import multiprocessing as mp
    with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
        return list(pool.map(run_case, paths))


def summary_lines(results: list[dict]) -> list[str]:
    """One line per case, then the counts."""
    out = []
    for r in results:
        verdict = ("ERROR " + r["error"]) if "error" in r else ("CRASHED " + r["crash_reason"]) if r["crashed"] \
            else "completed" if r["completed"] else f"ended {r['final_phase']}"
        fs = ", ".join(r.get("failsafes", [])) or "-"
        out.append(f"{r['seed']:>7}  {verdict:<60}  failsafes: {fs}")
    n = len(results)
    crashed = sum(bool(r["crashed"]) for r in results)
    errors = sum("error" in r for r in results)
    aborted = sum(r.get("final_phase") == "aborted" for r in results)
    done = sum(bool(r["completed"]) for r in results)
    out.append(f"{n} cases: {done} completed, {crashed} crashed, {aborted} refused before take-off, "
               f"{n - done - crashed - aborted - errors} ended by a failsafe without a crash, {errors} errors")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m famdq_tools.fault_sweep", description=__doc__.split("\n")[0])
    p.add_argument("--n", type=int, default=40, help="number of cases (default 40)")
    p.add_argument("--seed", type=int, default=5000, help="seed of the first case (default 5000)")
    p.add_argument("--jobs", type=int, default=2, help="cases flown at once (worker processes; default 2)")
    p.add_argument("--out", required=True, help="output folder (created)")
    args = p.parse_args(argv)
    if args.n < 1 or args.jobs < 1 or args.seed < 0:
        print("fault_sweep: error: --n and --jobs must be ≥ 1, --seed ≥ 0", file=sys.stderr)
        return 2
    out = Path(args.out)
    cases = out / "cases"
    cases.mkdir(parents=True, exist_ok=True)
    paths = []
    for seed in range(args.seed, args.seed + args.n):
        path = cases / f"{seed}.toml"
        path.write_text(to_toml(random_case(seed)), encoding="utf-8")
        paths.append(str(path))
    results = _run_all(paths, args.jobs)
    (out / "sweep.json").write_text(json.dumps(results, indent=1) + "\n", encoding="utf-8")
    for line in summary_lines(results):
        print(line)
    return 1 if any(r["crashed"] or "error" in r for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
