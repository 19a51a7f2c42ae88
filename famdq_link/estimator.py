"""The vehicle state estimate from mocap and module telemetry (H7b). Pure: handed times, no clock.

Inputs each tick: the latest mocap frame (bodies in F_w, z up; famdq_link.mocap), each module's
attitude telemetry (z-up/FLU, with its receive time) and the commanded servo angle. Output: a
`famdq_link.state.VehicleState` at the time asked for, and an `EstimatorHealth` for the supervisor.

* Position/velocity of O_b (the `frame` body's origin): a constant-velocity Kalman filter per
  axis (the three axes share one 2×2 covariance: same noise, same sample times), continuous
  white-acceleration process noise of density `accel_noise_density` (Q = q²[[dt³/3, dt²/2], [dt²/2, dt]]),
  measurement noise r = position_noise².
* Attitude/body rates of the frame: the same constant-rate Kalman filter on SO(3) (error state in
  the body frame, per axis): predict R⁻ = R exp([ω]× dt), innovation e = log(R⁻ᵀ R_meas),
  R = R⁻ exp([K₀ e]×), ω += K₁ e, noise density `angular_accel_noise_density`, r = attitude_noise².
  The frame swings fast about the rod, so the rate estimate must not lag: measured in the lock-step
  SITL, fixed α-β gains α = 0.5, β = 0.15 destabilised the pointing loop while α = 0.9, β = 0.8
  flew; the default density 10 rad/s²/√Hz gives steady-state α ≈ 0.90, β ≈ 0.85 at 240 Hz (and the
  least rate error on a 2.5 Hz, 20° swing with 1 mrad noise among 2–50, measured).
* Latency-aware: the filters live at the last capture instant t_c; the output is predicted to
  `now_s`: p + v h, R exp([ω]× h), with h = now − t_c capped at `max_predict_s`.
* EE attitude (MODEL.md R_b^e = R_y(θ1)): `body` — the EE rigid body's attitude relative to the
  frame, carried on the predicted frame attitude; `servo` — R_we = R_wb R_y(θ1)ᵀ from the
  commanded servo angle θ1 (also the fallback when the EE body is missing).
* Module attitudes: fresh telemetry, else their mocap bodies (relative to the frame), else the
  frame's own attitude (φ = 0). Joint angles from R_ei = R_weᵀ R_wi = R_y(θi) R_x(φi):
  φi = atan2(−M₁₂, M₁₁), θi = atan2(−M₂₀, M₀₀).
* Faults: invalid/non-finite samples are skipped and counted; a frame already seen (same
  frame_number) is no news; an older capture time is counted out-of-order; an innovation beyond
  `jump_m`/`jump_rad` rejects the sample (a jump) unless `jump_reinit_count` consecutive jumped
  samples agree with each other — then the filter re-initialises on them (the body really moved).
  Stale = no accepted sample for longer than `stale_s`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from famdq_link.flight_config import EstimatorConfig, MocapConfig
from famdq_link.frames import expm_so3, logm_so3, quat_to_rot, rot_y
from famdq_link.state import VehicleState


@dataclass
class EstimatorHealth:
    """What the supervisor needs to judge the estimate."""
    initialized: bool = False
    age_s: float = math.inf            # now − capture time of the last accepted frame sample
    fresh: bool = False                # initialized and age_s ≤ stale_s
    jumping: bool = False              # the latest new sample was rejected as a jump
    ee_source: str = "none"            # "body" | "servo"
    module_sources: tuple[str, str] = ("none", "none")   # "telemetry" | "mocap" | "frame"
    counters: dict = field(default_factory=lambda: {"accepted": 0, "invalid": 0, "jumps": 0,
                                                    "out_of_order": 0, "reinit": 0})


def joint_angles(R_we: np.ndarray, R_wi: np.ndarray) -> tuple[float, float]:
    """(φi, θi) from R_weᵀ R_wi = R_y(θi) R_x(φi) (docs/INTERFACES.md)."""
    M = R_we.T @ R_wi
    return math.atan2(-M[1, 2], M[1, 1]), math.atan2(-M[2, 0], M[0, 0])


def _finite_pose(sample) -> bool:
    if sample is None or not getattr(sample, "valid", True):
        return False
    p = np.asarray(sample.p_w, dtype=float)
    q = np.asarray(sample.q_wb, dtype=float)
    return p.shape == (3,) and q.shape == (4,) and bool(np.all(np.isfinite(p)) and np.all(np.isfinite(q))) \
        and float(q @ q) > 1e-12


class Estimator:
    """Mocap + telemetry → VehicleState. `update()` ingests, `estimate(now_s)` predicts to now."""

    def __init__(self, est: EstimatorConfig, mocap: MocapConfig):
        self.cfg = est
        self.names = mocap
        self.health = EstimatorHealth()
        self._x = np.zeros((2, 3))               # rows: position, velocity (per axis columns)
        self._P = np.diag([1.0, 10.0])
        self._Pa = np.diag([1.0, 10.0])           # attitude error / body-rate covariance (shared by the axes)
        self._R = np.eye(3)
        self._w = np.zeros(3)
        self._t_c = -math.inf                     # capture time of the filter state
        self._last_number: int | None = None
        self._R_be: np.ndarray | None = None      # EE relative to frame (EE body)
        self._R_bi: list[np.ndarray | None] = [None, None]   # modules relative to frame (mocap bodies)
        self._jump_run = 0
        self._jump_last: tuple[np.ndarray, np.ndarray] | None = None
        self._telemetry: list[tuple[np.ndarray, float] | None] = [None, None]
        self._servo_rad = 0.0

    # ---- inputs -------------------------------------------------------------------------
    def set_servo_angle(self, angle_rad: float) -> None:
        if math.isfinite(angle_rad):
            self._servo_rad = float(angle_rad)

    def set_module_attitude(self, i: int, R_wi: np.ndarray | None, t_s: float) -> None:
        """Module i's (0/1) attitude telemetry, z-up/FLU body → world, received at t_s."""
        if R_wi is None or not np.all(np.isfinite(R_wi)):
            return
        self._telemetry[i] = (np.asarray(R_wi, dtype=float), float(t_s))

    def update(self, frame) -> bool:
        """Ingest a mocap frame (or None). Returns True when a new frame-body sample was accepted."""
        if frame is None:
            return False
        number = getattr(frame, "frame_number", None)
        if number is not None and self._last_number is not None and number == self._last_number:
            return False                          # the same frame again: no news
        c = self.health.counters
        t_c = float(frame.t_capture_s)
        if not math.isfinite(t_c) or t_c <= self._t_c:
            c["out_of_order"] += 1
            self._last_number = number
            return False
        self._last_number = number
        body = frame.bodies.get(self.names.frame_body)
        if not _finite_pose(body):
            c["invalid"] += 1
            return False
        z_p = np.asarray(body.p_w, dtype=float)
        z_R = quat_to_rot(body.q_wb)
        if not self.health.initialized:
            self._reinit(t_c, z_p, z_R)
        elif not self._filter(t_c, z_p, z_R):
            return False
        self._relatives(frame, z_R)
        c["accepted"] += 1
        return True

    # ---- filters ------------------------------------------------------------------------
    def _reinit(self, t_c, z_p, z_R):
        self._x[0], self._x[1] = z_p, 0.0
        self._P = np.diag([self.cfg.position_noise_m ** 2, 1.0])
        self._Pa = np.diag([self.cfg.attitude_noise_rad ** 2, 4.0])
        self._R, self._w, self._t_c = z_R, np.zeros(3), t_c
        self.health.initialized = True
        self.health.jumping = False
        self._jump_run, self._jump_last = 0, None

    def _filter(self, t_c, z_p, z_R) -> bool:
        dt = t_c - self._t_c
        F = np.array([[1.0, dt], [0.0, 1.0]])
        x = F @ self._x
        Qn = np.array([[dt ** 3 / 3.0, dt ** 2 / 2.0], [dt ** 2 / 2.0, dt]])
        P = F @ self._P @ F.T + self.cfg.accel_noise_density ** 2 * Qn
        Pa = F @ self._Pa @ F.T + self.cfg.angular_accel_noise_density ** 2 * Qn
        R_pred = self._R @ expm_so3(self._w * dt)
        innov_p = z_p - x[0]
        innov_R = logm_so3(R_pred.T @ z_R)
        if np.linalg.norm(innov_p) > self.cfg.jump_m or np.linalg.norm(innov_R) > self.cfg.jump_rad:
            return self._jumped(t_c, z_p, z_R)
        self._jump_run, self._jump_last = 0, None
        self.health.jumping = False
        S = P[0, 0] + self.cfg.position_noise_m ** 2
        K = P[:, 0] / S
        self._x = x + np.outer(K, innov_p)
        self._P = P - np.outer(K, P[0, :])
        Sa = Pa[0, 0] + self.cfg.attitude_noise_rad ** 2
        Ka = Pa[:, 0] / Sa
        self._Pa = Pa - np.outer(Ka, Pa[0, :])
        self._R = R_pred @ expm_so3(Ka[0] * innov_R)
        self._w = self._w + Ka[1] * innov_R
        self._t_c = t_c
        return True

    def _jumped(self, t_c, z_p, z_R) -> bool:
        c = self.health.counters
        c["jumps"] += 1
        self.health.jumping = True
        last = self._jump_last
        consistent = last is not None and np.linalg.norm(z_p - last[0]) < self.cfg.jump_m \
            and np.linalg.norm(logm_so3(last[1].T @ z_R)) < self.cfg.jump_rad
        self._jump_run = self._jump_run + 1 if consistent or last is None else 1
        self._jump_last = (z_p, z_R)
        if self._jump_run >= self.cfg.jump_reinit_count:
            c["reinit"] += 1
            self._reinit(t_c, z_p, z_R)
            return True
        return False

    def _relatives(self, frame, R_wb_meas):
        ee = frame.bodies.get(self.names.end_effector_body)
        self._R_be = R_wb_meas.T @ quat_to_rot(ee.q_wb) if _finite_pose(ee) else None
        for i, name in enumerate((self.names.module1_body, self.names.module2_body)):
            m = frame.bodies.get(name)
            self._R_bi[i] = R_wb_meas.T @ quat_to_rot(m.q_wb) if _finite_pose(m) else None

    # ---- output -------------------------------------------------------------------------
    def estimate(self, now_s: float) -> tuple[VehicleState | None, EstimatorHealth]:
        """The state predicted to now_s (None before the first accepted frame) and the health."""
        h = self.health
        if not h.initialized:
            h.age_s, h.fresh = math.inf, False
            return None, h
        h.age_s = max(0.0, now_s - self._t_c)
        h.fresh = h.age_s <= self.cfg.stale_s
        dt = min(h.age_s, self.cfg.max_predict_s)
        p_w = self._x[0] + self._x[1] * dt
        R_wb = self._R @ expm_so3(self._w * dt)
        if self.names.ee_attitude == "body" and self._R_be is not None:
            R_we, h.ee_source = R_wb @ self._R_be, "body"
        else:
            R_we, h.ee_source = R_wb @ rot_y(self._servo_rad).T, "servo"
        R_wi, sources = [], []
        for i in range(2):
            tel = self._telemetry[i]
            tel_fresh = tel is not None and now_s - tel[1] <= self.cfg.telemetry_stale_s
            use_tel = tel_fresh and (self.names.module_attitude == "telemetry" or self._R_bi[i] is None)
            if use_tel:
                R_wi.append(tel[0]); sources.append("telemetry")
            elif self._R_bi[i] is not None:
                R_wi.append(R_wb @ self._R_bi[i]); sources.append("mocap")
            else:
                R_wi.append(R_wb); sources.append("frame")
        h.module_sources = (sources[0], sources[1])
        (phi1, th1), (phi2, th2) = joint_angles(R_we, R_wi[0]), joint_angles(R_we, R_wi[1])
        state = VehicleState(t_s=now_s, p_w=p_w, v_w=self._x[1].copy(), R_wb=R_wb, omega_b=self._w.copy(),
                             R_we=R_we, phi_rad=(phi1, phi2), theta_rad=(th1, th2), R_w1=R_wi[0], R_w2=R_wi[1])
        return state, h
