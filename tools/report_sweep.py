"""The report's experiments, their bounds, and the scenario variants it flies (issue 7).

Owner: H9. Pure functions of scenarios and metrics dicts — no runs, no files written here.

* `EXPERIMENTS`: one small spec per paper experiment (MODEL.md's table): the bundled scenario file, the
  paper's result, which figure shows it. An experiment whose scenario file is missing is "not available".
* `report_conditions(s, ...)`: the report's run of a scenario — the plant's inertia and thrust off the
  controller's model by a few percent (plant-only overrides; the scenario already carries link latency and
  jitter, mocap noise and latency, IMU noise; motor lag is always on in the plant).
* `quick(s)`: a shortened version for tests (`famdq report --quick`).
* `SWEEP`: the robustness variants (plant mass ±10 %, 5 % packet loss, 30 ms latency, mocap at 100 Hz).
* `check_bounds(name, metrics, ...)`: pass/fail per bound of issue 7, from a metrics.json dict.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, replace

from famdq_sitl.scenario import Scenario

# Plant off the controller's model (issue 7: "inertias and thrust off by a few percent"). Chosen: +5 % inertia
# (an unmodelled payload/cabling), -2 % thrust (a battery under nominal voltage).
INERTIA_SCALE = 1.05
THRUST_SCALE = 0.98

PAPER_TORQUE_NM = 1.019            # paper: maximum static torque
PAPER_TORQUE_PER_KG = 2.28         # paper: N·m/kg at 0.447 kg
PAPER_MASS_KG = 0.447
SCREW_LENGTH_M = 0.024             # M8×24 (sitl/fixtures.py ScrewFixture.length_m)
SCREW_DEPTH_TOL_M = 5e-5           # sitl/fixtures.py SEAT_ZONE_M: the last 0.05 mm counts as seated
SCREW_TORQUE_ON_NM = 0.02          # "torque continuous": the bit keeps turning the screw above this
QUICK_MAX_S = 40.0                 # --quick: hard cap on simulated time per run


@dataclass(frozen=True)
class Experiment:
    name: str            # key in report.json
    scenario: str        # bundled scenario name (sitl/scenarios/<scenario>.toml)
    title: str
    paper: str           # the paper's published result (MODEL.md)
    sweep: bool          # part of the robustness sweep


EXPERIMENTS = (
    Experiment("circle", "circle", "Circle tracking (r = 0.75 m, EE attitude held)",
               "position error within ±0.05 m, attitude within ±1.5°", True),
    Experiment("attitude", "attitude", "Hover attitude tracking (roll 20°, yaw 30°, coupled)",
               "position error within ±0.08 m (x), ±0.05 m (y), ±0.02 m (z)", True),
    Experiment("torque", "torque", "Static torque (EE docked in a torque sensor)",
               "maximum 1.019 N·m; 2.28 N·m/kg at 0.447 kg", False),
    Experiment("screw", "screw", "Screw driving (M8×24)",
               "screw driven in; continuous torque during tightening", False),
)
EXPERIMENT_NAMES = tuple(e.name for e in EXPERIMENTS)


@dataclass(frozen=True)
class Variant:
    name: str
    label: str


SWEEP = (
    Variant("mass-10", "plant mass −10 %"),
    Variant("mass+10", "plant mass +10 %"),
    Variant("loss5", "5 % packet loss (both links)"),
    Variant("latency30", "30 ms link latency"),
    Variant("mocap100", "mocap at 100 Hz"),
)
QUICK_SWEEP = ("mass+10",)


def experiment(name: str) -> Experiment:
    for e in EXPERIMENTS:
        if e.name == name:
            return e
    raise KeyError(f"unknown experiment {name!r} (known: {', '.join(EXPERIMENT_NAMES)})")


def report_conditions(s: Scenario, inertia_scale: float = INERTIA_SCALE, thrust_scale: float = THRUST_SCALE) -> Scenario:
    """The scenario with the plant's inertia and thrust off the model (multiplying the file's own scales)."""
    plant = replace(s.plant, inertia_scale=s.plant.inertia_scale * inertia_scale,
                    thrust_scale=s.plant.thrust_scale * thrust_scale)
    return replace(s, plant=plant)


def apply_variant(s: Scenario, variant: str) -> Scenario:
    """One robustness variant of a scenario (names in SWEEP; "nominal" returns it unchanged)."""
    links = s.links
    if variant == "nominal":
        return s
    if variant in ("mass-10", "mass+10"):
        k = 0.9 if variant == "mass-10" else 1.1
        return replace(s, plant=replace(s.plant, mass_scale=s.plant.mass_scale * k))
    if variant == "loss5":
        return replace(s, links=replace(links, module1=replace(links.module1, loss=0.05),
                                        module2=replace(links.module2, loss=0.05)))
    if variant == "latency30":
        return replace(s, links=replace(links, module1=replace(links.module1, latency_s=0.030),
                                        module2=replace(links.module2, latency_s=0.030)))
    if variant == "mocap100":
        return replace(s, mocap=replace(s.mocap, rate_hz=100.0))
    raise KeyError(f"unknown variant {variant!r} (known: nominal, {', '.join(v.name for v in SWEEP)})")


def quick(s: Scenario) -> Scenario:
    """A shortened run for tests: one lap of a circle, the last attitude segment only (one period of its
    slowest sine), a 5 s hover, and at most QUICK_MAX_S of simulated time."""
    m = copy.deepcopy(s.mission)
    kind = m.get("kind")
    if kind in ("circle", "figure8"):
        m.pop("duration_s", None)
        m["laps"] = 1
    elif kind == "attitude":
        if m.get("segments"):
            m["segments"] = m["segments"][-1:]     # the last one (the paper's: coupled roll + yaw)
        for seg in m.get("segments", []):
            periods = [float(seg[a]["period_s"]) for a in ("roll", "pitch", "yaw")
                       if isinstance(seg.get(a), dict) and "period_s" in seg[a]]
            if "duration_s" in seg and periods:
                seg["duration_s"] = min(float(seg["duration_s"]), max(periods))
        if "gap_s" in m:
            m["gap_s"] = min(float(m["gap_s"]), 0.5)
    elif kind == "hover" and "duration_s" in m:
        m["duration_s"] = min(float(m["duration_s"]), 5.0)
    duration = min(s.duration_s, QUICK_MAX_S)
    w = s.window
    if w.relative_to == "start":
        end = min(w.end_s, duration)
        w = replace(w, end_s=end, start_s=min(w.start_s, 0.5 * end))
    else:
        from famdq_link.mission import mission_from_dict
        mission_s = mission_from_dict(m, None, "mission").duration_s
        end = min(w.end_s, mission_s)
        w = replace(w, end_s=end, start_s=min(w.start_s, 0.5 * end))
    return replace(s, mission=m, duration_s=duration, window=w)


@dataclass(frozen=True)
class Bound:
    label: str           # what is bounded, e.g. "position error max x"
    value: float | None  # what this project reached (None: not measured)
    limit: str           # the bound, as text
    passed: bool


def _max_bounds(prefix: str, values, limits, unit: str, axes: str) -> list[Bound]:
    out = []
    for ax, v, lim in zip(axes, values, limits):
        out.append(Bound(f"{prefix} {ax}", float(v), f"≤ {lim:g} {unit}", math.isfinite(v) and abs(v) <= lim))
    return out


def check_bounds(name: str, m: dict, *, attainable_torque_nm: float | None = None,
                 extra: dict | None = None) -> list[Bound]:
    """Pass/fail per bound of issue 7 from a metrics.json dict `m` (+ `extra`: the report's series figures)."""
    extra = extra or {}
    ran = Bound("mission completed, no crash", None, "completed", bool(m.get("completed")) and not m.get("crashed"))
    if name == "circle":
        return [ran, *_max_bounds("position error max", m["position_error_max_m"], (0.05,) * 3, "m", "xyz"),
                *_max_bounds("attitude error max", m["attitude_error_max_deg"], (1.5,) * 3, "°", ("roll", "pitch", "yaw"))]
    if name == "attitude":
        out = [ran, *_max_bounds("position error max", m["position_error_max_m"], (0.08, 0.05, 0.02), "m", "xyz")]
        amp = extra.get("reference_amplitude_deg")
        if amp is not None:
            out.append(Bound("roll amplitude tracked", amp[0], "≥ 20 °", amp[0] >= 20.0 - 1e-6))
            out.append(Bound("yaw amplitude tracked", amp[2], "≥ 30 °", amp[2] >= 30.0 - 1e-6))
        return out
    if name == "torque":
        tq = float(m["fixture"]["max_torque_nm"])
        out = [Bound("maximum torque", tq, f"≥ {PAPER_TORQUE_NM} N·m", tq >= PAPER_TORQUE_NM)]
        if attainable_torque_nm:
            need = 0.95 * attainable_torque_nm
            out.append(Bound("maximum torque vs attainable", tq, f"≥ 95 % of {attainable_torque_nm:.3f} = {need:.3f} N·m",
                             tq >= need))
        return out
    if name == "screw":
        depth = float(m["fixture"]["screw_depth_m"])
        full_mm = (SCREW_LENGTH_M - SCREW_DEPTH_TOL_M) * 1000.0
        out = [Bound("screw depth (mm)", depth * 1000.0, f"≥ {full_mm:g} mm (24 mm less the 0.05 mm seat zone)",
                     depth >= SCREW_LENGTH_M - SCREW_DEPTH_TOL_M)]
        cont = extra.get("torque_continuous")
        if cont is not None:
            out.append(Bound("torque on during tightening", cont["fraction_on"],
                             f"≥ 0.99 of samples > {SCREW_TORQUE_ON_NM} N·m, no gap > 0.1 s",
                             cont["fraction_on"] >= 0.99 and cont["longest_gap_s"] <= 0.1))
        return out
    raise KeyError(f"unknown experiment {name!r}")


def torque_continuity(t_s, depth_m, torque_nm) -> dict | None:
    """Over tightening (from depth > 0.5 mm until seated): fraction of samples with torque above
    SCREW_TORQUE_ON_NM and the longest run below it (s). None when the screw never went in."""
    import numpy as np
    t, d, q = (np.asarray(a, dtype=float) for a in (t_s, depth_m, torque_nm))
    started = np.nonzero(d > 5e-4)[0]
    if len(started) == 0:
        return None
    seated = np.nonzero(d >= SCREW_LENGTH_M - SCREW_DEPTH_TOL_M)[0]
    i0 = int(started[0])
    i1 = int(seated[0]) if len(seated) and seated[0] > i0 else len(t)
    on = q[i0:i1] > SCREW_TORQUE_ON_NM
    if len(on) == 0:
        return None
    longest, run_start = 0.0, None
    for k, flag in enumerate(on):
        if not flag and run_start is None:
            run_start = t[i0 + k]
        if flag and run_start is not None:
            longest = max(longest, t[i0 + k] - run_start)
            run_start = None
    if run_start is not None:
        longest = max(longest, t[i1 - 1] - run_start)
    return {"fraction_on": float(on.mean()), "longest_gap_s": float(longest),
            "tightening_s": float(t[i1 - 1] - t[i0]), "mean_torque_nm": float(q[i0:i1].mean()),
            "max_torque_nm": float(q[i0:i1].max())}
