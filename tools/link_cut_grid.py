"""`python -m famdq_tools.link_cut_grid`: a module's link cut at every moment of a short flight: lands upright?

The flight is the failsafe tests' template (tests/test_lockstep_failsafes.py imports it from here): take-off to
0.5 m (`short_config`), then a 2.5 s hover at 0.5 m or two laps of a 0.3 m circle (0.47 m/s), lock-step on the
MuJoCo plant. Each case cuts module-1's or module-2's link both ways for `--outage` s starting at t0, for every
t0 on the grid and every seed; the seed draws the plant's, the links' and the mocap's noise.

    python -m famdq_tools.link_cut_grid [--seeds 3,4,5,6] [--from 3.0] [--to 6.0] [--step 0.2]
                                        [--mission hover|circle] [--jobs 2]

prints one line per case (outcome, touchdown's horizontal and vertical speed, the first failsafe) and the
count. Exit 0 when none tipped over, 1 when one did, 2 on bad arguments. Session 8 (the same flights, flown
by a script before this tool): 60 of the 128 hover cuts (seeds 3–6, 3–6 s) tipped over at touchdown before
its fixes, 7 after (tests/test_lockstep_link_cuts.py); in the circle (seeds 3–4, 6–8.8 s) 12 of 32 before,
13 after, for the drift across the rod at touchdown. Session 10: the lost module's Land holds its engage point on
its dead-reckoned position, as PX4's Land does (sitl/fc_land_hold.py). Hover 1 of 128 tipped, circle 3 of 32.
Session 12, the FCs' ground contact judged without a valid hover-thrust estimate, as PX4 on this vehicle
(sitl/fc_hte.py), with the files' MPC_THR_HOVER 0.56 and MPC_Z_VEL_P_ACC 7: hover 2 of 128, circle 2 of 32.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace

HOVER = {"kind": "hover", "point_m": [0.0, 0.0, 0.5], "duration_s": 2.5}   # tracking 5.4 → 7.9 s (seed 3)
CIRCLE = {"kind": "circle", "center_m": [0.0, 0.0, 0.5], "radius_m": 0.3, "period_s": 4.0, "laps": 2}


def short_config(**geofence):
    """The bundled flight config with the template's short take-off (0.5 m at 0.5 m/s, 0.5 s settle)."""
    from famdq_link.flight_config import load_flight_config
    base = load_flight_config()
    cfg = replace(base, takeoff=replace(base.takeoff, altitude_m=0.5, climb_mps=0.5, settle_s=0.5))
    if geofence:
        cfg = replace(cfg, geofence=replace(cfg.geofence, **geofence))
    return cfg


def scenario(mission=None, duration_s=16.0, **keys):
    """The template's scenario (seed 3, a hover unless `mission`), scenario keys added or replaced by `keys`."""
    from famdq_sitl.scenario import scenario_from_dict
    data = {"name": "failsafe", "seed": 3, "duration_s": duration_s,
            "window": {"relative_to": "mission", "start_s": 0.2, "end_s": 0.5}, "mission": mission or HOVER}
    data.update(keys)
    return scenario_from_dict(data)


def fly_cut(seed: int, module: str, t0_s: float, mission: str = "hover", outage_s: float = 4.0,
            duration_s: float = 25.0) -> dict:
    """One case: the outcome, the first touchdown after the cut (speeds from the plant's truth) and the cut module's
    control steps in Land holding its engage point and flying level (its FC's land_hold_steps, land_level_steps)."""
    from famdq_sitl.lockstep import LockstepSim
    sc = replace(scenario(HOVER if mission == "hover" else CIRCLE, duration_s=duration_s,
                          links={module: {"outages": [[t0_s, t0_s + outage_s]]}}), seed=seed)
    sim = LockstepSim(sc, flight_config=short_config())
    touchdown = None
    try:
        for k in range(int(sc.duration_s / sim.dt_s)):
            sim.step()
            if touchdown is None and k % 4 == 0 and sim.plant.t_s > t0_s + 0.3:
                tr = sim.plant.truth()
                if tr.on_ground:
                    touchdown = (sim.plant.t_s, math.hypot(tr.v_w[0][0], tr.v_w[0][1]), float(tr.v_w[0][2]))
            if sim.controller.finished or sim.plant.truth().crashed:
                break
    finally:
        sim.close()
    tr = sim.plant.truth()
    first = next((e.text for e in sim.controller.events if e.kind == "failsafe"), "")
    lost = sim.fcs[0 if module == "module1" else 1].counters_raw
    return {"seed": seed, "module": module, "t0_s": t0_s, "crashed": bool(tr.crashed), "crash_reason": tr.crash_reason,
            "final_phase": sim.controller.phase, "touchdown": touchdown, "first_failsafe": first,
            "lost_land_steps": (lost["land_hold_steps"], lost["land_level_steps"])}


def _fly_cut_args(a):
    return fly_cut(*a)


def line(r: dict) -> str:
    td = r["touchdown"]
    where = f"touchdown {td[0]:6.2f} s  across {td[1]:.2f} m/s  down {-td[2]:+.2f} m/s" if td else "no touchdown"
    verdict = "TIPPED " + r["crash_reason"] if r["crashed"] else f"ended {r['final_phase']}"
    return f"{r['seed']:>4} {r['module']} {r['t0_s']:5.1f} s  {verdict:<50}  {where}  {r['first_failsafe'][:60]}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m famdq_tools.link_cut_grid", description=__doc__.split("\n")[0])
    p.add_argument("--seeds", default="3,4", help="comma-separated seeds (default 3,4)")
    p.add_argument("--from", dest="t_from", type=float, default=3.0, help="first cut, s (default 3.0)")
    p.add_argument("--to", dest="t_to", type=float, default=6.0, help="last cut, s (default 6.0)")
    p.add_argument("--step", type=float, default=0.2, help="between cuts, s (default 0.2)")
    p.add_argument("--outage", type=float, default=4.0, help="each cut's length, s (default 4.0)")
    p.add_argument("--mission", choices=("hover", "circle"), default="hover")
    p.add_argument("--modules", default="module1,module2", help="comma-separated (default both)")
    p.add_argument("--jobs", type=int, default=2, help="cases flown at once (worker processes; default 2)")
    args = p.parse_args(argv)
    try:
        seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError:
        seeds = []
    modules = args.modules.split(",")
    if not seeds or any(s < 0 for s in seeds) or args.step <= 0 or args.t_to < args.t_from or args.outage <= 0 \
            or args.jobs < 1 or not set(modules) <= {"module1", "module2"}:
        print("link_cut_grid: error: --seeds must be integers ≥ 0, --step and --outage > 0, --to ≥ --from, "
              "--jobs ≥ 1, --modules of module1, module2", file=sys.stderr)
        return 2
    n_t = int(round((args.t_to - args.t_from) / args.step)) + 1
    cases = [(seed, m, round(args.t_from + i * args.step, 3), args.mission, args.outage)
             for seed in seeds for m in modules for i in range(n_t)]
    if args.jobs > 1 and len(cases) > 1:
        import concurrent.futures as cf
        import multiprocessing as mp
        with cf.ProcessPoolExecutor(max_workers=args.jobs, mp_context=mp.get_context("spawn")) as pool:
            results = list(pool.map(_fly_cut_args, cases))
    else:
        results = [_fly_cut_args(c) for c in cases]
    for r in results:
        print(line(r))
    tipped = sum(r["crashed"] for r in results)
    print(f"{len(results)} cuts ({args.mission}): {tipped} tipped over, {len(results) - tipped} down upright")
    return 1 if tipped else 0


if __name__ == "__main__":
    sys.exit(main())
