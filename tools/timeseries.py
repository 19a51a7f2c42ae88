"""Time series of one lock-step run, recorded from the plant's truth for the report's figures (issue 7).

Owner: H9. `FlightRecorder` is an `on_tick(sim)` hook for `famdq_sitl.lockstep.run_scenario`: after every
central-controller tick it stores the EE's true pose and the supervisor's reference, the joint angles and the
fixture readings. Truth only (never the controller's estimate), like sitl/metrics.py.

Series (one row per controller tick; world z up, SI, angles in degrees for display):
    t_s             simulated time, s
    p_w             EE origin O_b, truth, m, world (n, 3)
    p_ref_w         supervisor's reference position, m, world (n, 3) (NaN before the first reference)
    att_deg         EE roll, pitch, yaw of R_we (truth), deg (n, 3), R = R_z R_y R_x (famdq_link.frames.euler_zyx)
    att_ref_deg     the same of the reference R_we, deg (n, 3)
    joints_deg      φ1, θ1, φ2, θ2, deg (n, 4)
    torque_x_nm     torque-sensor reading about x_e (dock), N·m
    screw_depth_m, screw_axial_force_n, screw_torque_nm   screw fixture readings
    rotor_thrust_n  total thrust of module 1 and 2, N (n, 2)
    mission_t_s     time since tracking began, s (NaN before)
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from famdq_link.frames import euler_zyx

SERIES = ("t_s", "p_w", "p_ref_w", "att_deg", "att_ref_deg", "joints_deg", "torque_x_nm", "screw_depth_m",
          "screw_axial_force_n", "screw_torque_nm", "rotor_thrust_n", "mission_t_s")
_NAN3 = (math.nan, math.nan, math.nan)


def _deg3(R) -> tuple[float, float, float]:
    r, p, y = euler_zyx(R)
    return math.degrees(r), math.degrees(p), math.degrees(y)


class FlightRecorder:
    """Callable `on_tick(sim)` hook; `every` keeps one tick in `every` (figures need ≈ 100 Hz at most)."""

    def __init__(self, every: int = 1):
        if every < 1:
            raise ValueError(f"every must be ≥ 1, got {every}")
        self.every = every
        self._k = 0
        self._rows: dict[str, list] = {name: [] for name in SERIES}
        self.crash_reason = ""          # the plant's reason, once it latched a crash

    def __call__(self, sim) -> None:
        k, self._k = self._k, self._k + 1
        if k % self.every:
            return
        tr = sim.truth                      # run_scenario refreshed it for this tick
        if tr.crashed and not self.crash_reason:
            self.crash_reason = tr.crash_reason or "crashed"
        out = sim.controller.last_output
        ref = getattr(out, "reference", None) if out is not None else None
        t_mission = sim.controller.supervisor.mission_start_s
        rows = self._rows
        rows["t_s"].append(float(tr.t_s))
        rows["p_w"].append(tuple(float(x) for x in tr.p_w[4]))
        rows["att_deg"].append(_deg3(tr.R_w[4]))
        if ref is not None:
            rows["p_ref_w"].append(tuple(float(x) for x in ref.p_w))
            rows["att_ref_deg"].append(_deg3(np.asarray(ref.R_we)))
        else:
            rows["p_ref_w"].append(_NAN3)
            rows["att_ref_deg"].append(_NAN3)
        rows["joints_deg"].append(tuple(math.degrees(a) for a in (tr.phi1, tr.theta1, tr.phi2, tr.theta2)))
        rows["torque_x_nm"].append(float(tr.torque_x_nm))
        rows["screw_depth_m"].append(float(tr.screw_depth_m))
        rows["screw_axial_force_n"].append(float(tr.screw_axial_force_n))
        rows["screw_torque_nm"].append(float(tr.screw_torque_nm))
        thrust = np.asarray(tr.rotor_thrust_n, dtype=float)
        rows["rotor_thrust_n"].append((float(thrust[0].sum()), float(thrust[1].sum())))
        rows["mission_t_s"].append(float(tr.t_s) - t_mission if t_mission is not None else math.nan)

    def __len__(self) -> int:
        return len(self._rows["t_s"])

    def arrays(self) -> dict[str, np.ndarray]:
        """The series as float arrays (shapes in the module docstring)."""
        return {name: np.asarray(values, dtype=float) for name, values in self._rows.items()}


def save_series(path: str | Path, series: dict[str, np.ndarray]) -> Path:
    """Write the series to a compressed .npz file; returns its path."""
    path = Path(path)
    np.savez_compressed(path, **series)
    return path


def load_series(path: str | Path) -> dict[str, np.ndarray]:
    """Read series written by save_series (missing names come back as empty arrays)."""
    with np.load(Path(path)) as data:
        out = {name: np.asarray(data[name]) for name in data.files}
    for name in SERIES:
        out.setdefault(name, np.zeros(0))
    return out


def tracking_mask(series: dict[str, np.ndarray], window_s: tuple[float, float] | list[float] | None) -> np.ndarray:
    """Boolean mask of the rows inside the metrics window (absolute simulated time [t0, t1], s) that have a reference."""
    t = series["t_s"]
    has_ref = np.all(np.isfinite(series["p_ref_w"]), axis=1) if len(t) else np.zeros(0, bool)
    if window_s is None:
        return has_ref
    return has_ref & (t >= window_s[0]) & (t <= window_s[1])
