"""Metrics of one lock-step run, from the plant's truth (CONTRACT.md "metrics.json").

Errors are taken over the scenario's tracking window only. Position error is truth − reference
of the EE origin O_b, per world axis. Attitude error is the rotation vector of R_refᵀ R_true
(EE attitude, in F_e), per axis, in degrees — for small errors these are roll/pitch/yaw errors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from famdq_link.frames import logm_so3


@dataclass
class ErrorStats:
    """Running max |e| and RMS per axis of a 3-vector error."""
    n: int = 0
    max_abs: np.ndarray = field(default_factory=lambda: np.zeros(3))
    sum_sq: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def add(self, e) -> None:
        e = np.abs(np.asarray(e, dtype=float))
        self.n += 1
        np.maximum(self.max_abs, e, out=self.max_abs)
        self.sum_sq += e * e

    @property
    def rms(self) -> np.ndarray:
        return np.sqrt(self.sum_sq / self.n) if self.n else np.zeros(3)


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
        if not self.in_window(t_s):
            return
        self.position.add(np.asarray(p_true_w) - np.asarray(p_ref_w))
        self.attitude.add(np.degrees(attitude_error_rad(R_ref_we, R_true_we)))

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
