"""Metrics of one lock-step run, from the plant's truth (CONTRACT.md "metrics.json").

Errors are taken over the scenario's tracking window only. Position error is truth − reference
of the EE origin O_b, per world axis. Attitude error is the rotation vector of R_refᵀ R_true
(EE attitude, in F_e), per axis, in degrees — for small errors these are roll/pitch/yaw errors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from famdq_link.frames import logm_so3, logm_so3_rows


@dataclass
class ErrorStats:
    """Running max |e| and RMS per axis of a 3-vector error."""
    n: int = 0
    max_abs: np.ndarray = field(default_factory=lambda: np.zeros(3))
    sum_sq: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def add(self, e) -> None:
        e0, e1, e2 = (float(v) for v in e)
        self.add3(e0, e1, e2)

    def add3(self, e0: float, e1: float, e2: float) -> None:
        """`add` of three floats (the lock-step path; the arrays are updated in place)."""
        self.n += 1
        a0, a1, a2 = abs(e0), abs(e1), abs(e2)
        m, q = self.max_abs, self.sum_sq
        m0, m1, m2 = m.tolist()
        if a0 > m0 or a1 > m1 or a2 > m2 or a0 != a0 or a1 != a1 or a2 != a2:
            m[:] = (_fmax(m0, a0), _fmax(m1, a1), _fmax(m2, a2))
        q0, q1, q2 = q.tolist()
        q[:] = (q0 + a0 * a0, q1 + a1 * a1, q2 + a2 * a2)

    @property
    def rms(self) -> np.ndarray:
        return np.sqrt(self.sum_sq / self.n) if self.n else np.zeros(3)


def _fmax(m: float, a: float) -> float:
    """np.maximum of two floats (NaN propagates)."""
    return a if (a > m or a != a) else m


def _floats(v) -> tuple:
    return tuple(v.tolist()) if isinstance(v, np.ndarray) else tuple(float(x) for x in v)


def _rows(R) -> list:
    if isinstance(R, np.ndarray):
        return R.tolist()
    if type(R) is list and len(R) == 3 and all(type(r) is list and len(r) == 3 for r in R):
        return R                                     # nested lists of floats already (Plant.mocap_poses)
    return np.asarray(R, dtype=float).tolist()


def attitude_error_rad(R_ref, R_true) -> np.ndarray:
    """Rotation vector of R_refᵀ R_true (in the reference's body frame), rad."""
    return logm_so3(np.asarray(R_ref).T @ np.asarray(R_true))


@dataclass
class RunMetrics:
    scenario: str
    seed: int
    window: tuple[float, float]
    position: ErrorStats = field(default_factory=ErrorStats)
    attitude: ErrorStats = field(default_factory=ErrorStats)
    max_torque_nm: float = 0.0
    screw_depth_m: float = 0.0
    failsafes: list[str] = field(default_factory=list)
    crashed: bool = False
    completed: bool = False
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    extra: dict = field(default_factory=dict)
    window_offset_s: float | None = 0.0   # None: the window's origin (e.g. the mission start) is not known yet

    def in_window(self, t_s: float) -> bool:
        if self.window_offset_s is None:
            return False
        return self.window[0] <= t_s - self.window_offset_s <= self.window[1]

    def add_tracking(self, t_s: float, p_true_w, p_ref_w, R_true_we, R_ref_we) -> None:
        """One sample (100 Hz in lock-step): EE position truth − reference (m, world) and the rotation vector
        of R_refᵀ R_true (deg, F_e). Plain floats: numpy's small-array calls cost more than the arithmetic."""
        if not self.in_window(t_s):
            return
        (px, py, pz), (rx, ry, rz) = _floats(p_true_w), _floats(p_ref_w)
        self.position.add3(px - rx, py - ry, pz - rz)
        (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = _rows(R_ref_we)
        (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = _rows(R_true_we)
        M = ((a00 * b00 + a10 * b10 + a20 * b20, a00 * b01 + a10 * b11 + a20 * b21, a00 * b02 + a10 * b12 + a20 * b22),
             (a01 * b00 + a11 * b10 + a21 * b20, a01 * b01 + a11 * b11 + a21 * b21, a01 * b02 + a11 * b12 + a21 * b22),
             (a02 * b00 + a12 * b10 + a22 * b20, a02 * b01 + a12 * b11 + a22 * b21, a02 * b02 + a12 * b12 + a22 * b22))
        ex, ey, ez = logm_so3_rows(M)
        k = 180.0 / math.pi
        self.attitude.add3(ex * k, ey * k, ez * k)

    def to_json(self) -> dict:
        rtf = self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else math.inf
        out = {
            "scenario": self.scenario,
            "seed": self.seed,
            "sim_time_s": round(self.sim_time_s, 4),
            "wall_time_s": round(self.wall_time_s, 4),
            "real_time_factor": round(rtf, 2) if math.isfinite(rtf) else None,
            "completed": bool(self.completed),
            "crashed": bool(self.crashed),
            "failsafes": list(self.failsafes),
            "position_error_max_m": [round(float(v), 5) for v in self.position.max_abs],
            "position_error_rms_m": [round(float(v), 5) for v in self.position.rms],
            "attitude_error_max_deg": [round(float(v), 4) for v in self.attitude.max_abs],
            "attitude_error_rms_deg": [round(float(v), 4) for v in self.attitude.rms],
            "fixture": {"max_torque_nm": round(self.max_torque_nm, 4), "screw_depth_m": round(self.screw_depth_m, 5)},
            "window_s": [w + (self.window_offset_s or 0.0) for w in self.window],
            "window_samples": self.position.n,
        }
        out.update(self.extra)
        return out
