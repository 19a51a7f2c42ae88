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
  `now_s` (h = now − t_c) with velocity and rate fading linearly to zero over H = `max_predict_s`:
  p + v (h − h²/2H), R exp([ω]× (h − h²/2H)) — a latency of a few ms is compensated in full, a
  dropout ends in a state at rest rather than one drifting away.
* Mocap stale but module-1's telemetry fresh: frame attitude R_wb = R_w1 R_x(φ1)ᵀ (φ1 held) and
  body rates R_x(φ1) ω_1 from module-1's own estimate and gyro — what a blind landing flies on.
* EE attitude (MODEL.md R_b^e = R_y(θ1)): `body` — the EE rigid body's attitude relative to the
  frame, carried on the predicted frame attitude; `servo` — R_we = R_wb R_y(θ1)ᵀ from the
  commanded servo angle θ1 (also the fallback when the EE body is missing).
* Module attitudes: fresh telemetry, else their mocap bodies (relative to the frame), else the
  frame's own attitude (φ = 0). Joint angles from R_ei = R_weᵀ R_wi = R_y(θi) R_x(φi):
  φi = atan2(−M₁₂, M₁₁), θi = atan2(−M₂₀, M₀₀).
* Faults: invalid/non-finite samples are skipped and counted; a frame already seen (same
  frame_number) is no news; an older capture time is counted out-of-order; an innovation beyond
  `jump_m`/`jump_rad` rejects the sample (a jump) unless `jump_reinit_count` consecutive jumped
  samples agree with each other — then the filter re-initialises on them (the body really moved,
  or the mocap's origin shifted: the supervisor holds meanwhile and then resumes on the new
  estimate). `allow_reinit = False` keeps a persistent jump rejected instead, so the estimate goes
  stale and the supervisor lands blind; the glue leaves it True (a blind landing is the riskier
  of the two in the SITL, measured).
  A frozen stream (frames keep coming, the pose bit-identical for `freeze_count` frames after at
  least as many that changed — real mocap always jitters by its noise; a noise-free emulator that
  never changed is not judged) is no news either. Stale = no accepted sample for longer
  than `stale_s`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from famdq_link.flight_config import EstimatorConfig, MocapConfig
from famdq_link.control.linalg3 import mm, mtm
from famdq_link.frames import expm_so3_rows, logm_so3_rows, quat_to_rot_rows
from famdq_link.state import VehicleState


@dataclass
class EstimatorHealth:
    """What the supervisor needs to judge the estimate."""
    initialized: bool = False
    age_s: float = math.inf            # now − capture time of the last accepted frame sample
    fresh: bool = False                # initialized and age_s ≤ stale_s
    jumping: bool = False              # the latest new sample was rejected as a jump
    frozen: bool = False               # the pose stopped changing (bit-identical for freeze_count frames)
    ee_source: str = "none"            # "body" | "servo"
    module_sources: tuple[str, str] = ("none", "none")   # "telemetry" | "mocap" | "frame"
    attitude_source: str = "none"      # frame attitude: "mocap" | "module1" (telemetry while mocap is stale)
    counters: dict = field(default_factory=lambda: {"accepted": 0, "invalid": 0, "jumps": 0,
                                                    "out_of_order": 0, "reinit": 0, "frozen": 0})


def joint_angles(R_we: np.ndarray, R_wi: np.ndarray) -> tuple[float, float]:
    """(φi, θi) from R_weᵀ R_wi = R_y(θi) R_x(φi) (docs/INTERFACES.md)."""
    M = R_we.T @ R_wi
    return math.atan2(-M[1, 2], M[1, 1]), math.atan2(-M[2, 0], M[0, 0])


# ---- small-rotation math on plain floats: matrices are 3 row sequences, vectors 3-tuples (numpy's
# per-call overhead dominates on 3×3: measured ≈ 120 µs per update with frames.expm_so3/logm_so3/
# quat_to_rot, ≈ 30 µs with scalar helpers returning arrays, less again with no array inside) -------

def _joint_angles(E, M) -> tuple[float, float]:
    """joint_angles on rows: only the four entries of Eᵀ M it needs."""
    (e00, e01, e02), (e10, e11, e12), (e20, e21, e22) = E
    (m00, _, m02), (m10, m11, m12), (m20, m21, m22) = M
    a12 = e01 * m02 + e11 * m12 + e21 * m22
    a11 = e01 * M[0][1] + e11 * m11 + e21 * m21
    a20 = e02 * m00 + e12 * m10 + e22 * m20
    a00 = e00 * m00 + e10 * m10 + e20 * m20
    return math.atan2(-a12, a11), math.atan2(-a20, a00)


# As in famdq_link.frames (float versions, rows).
_quat_to_rot = quat_to_rot_rows
_expm = expm_so3_rows
_logm = logm_so3_rows


def _rows(R) -> tuple:
    """A 3×3 matrix (ndarray or nested sequence) as a tuple of 3 row tuples of floats."""
    if type(R) is np.ndarray:
        r0, r1, r2 = R.tolist()
    else:
        r0, r1, r2 = ([float(v) for v in r] for r in R)
    return (tuple(r0), tuple(r1), tuple(r2))


def _floats(v) -> list:
    return v.tolist() if type(v) is np.ndarray else [float(c) for c in v]


def _pose(sample):
    """(p, q) of a usable sample as tuples of floats — valid flag, 3 finite coordinates, a finite non-zero
    quaternion — else None."""
    if sample is None or not getattr(sample, "valid", True):
        return None
    try:
        px, py, pz = _floats(sample.p_w)
        qw, qx, qy, qz = _floats(sample.q_wb)
        if not (math.isfinite(px + py + pz) and math.isfinite(qw + qx + qy + qz)
                and qw * qw + qx * qx + qy * qy + qz * qz > 1e-12):
            return None
    except (TypeError, ValueError):
        return None
    return (px, py, pz), (qw, qx, qy, qz)


def _finite_pose(sample) -> bool:
    """A usable sample: valid flag, 3 finite coordinates, a finite non-zero quaternion."""
    return _pose(sample) is not None


_ZERO3 = (0.0, 0.0, 0.0)
_EYE3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


class Estimator:
    """Mocap + telemetry → VehicleState. `update()` ingests, `estimate(now_s)` predicts to now.

    Internally plain floats (3-tuples, 3×3 as row tuples); the VehicleState it returns holds fresh
    numpy arrays, built once per `estimate`."""

    def __init__(self, est: EstimatorConfig, mocap: MocapConfig):
        self.cfg = est
        self.names = mocap
        self.health = EstimatorHealth()
        self._p = _ZERO3                          # filter position of O_b at t_c, m, F_w
        self._v = _ZERO3                          # its velocity, m/s
        self._P = (1.0, 0.0, 10.0)               # position/velocity covariance (p00, p01, p11), shared by the axes
        self._Pa = (1.0, 0.0, 10.0)              # attitude-error/body-rate covariance, the same way
        self._R = _EYE3                           # frame attitude at t_c (rows)
        self._w = _ZERO3                          # body rates, rad/s, F_b
        self._t_c = -math.inf                     # capture time of the filter state
        self._last_number: int | None = None
        self._R_be: tuple | None = None           # EE relative to frame (EE body), rows
        self._R_bi: list[tuple | None] = [None, None]   # modules relative to frame (mocap bodies), rows
        self._jump_run = 0
        self._jump_last: tuple | None = None      # (p, R rows) of the last jumped sample
        self._telemetry: list[tuple | None] = [None, None]   # (R_wi rows, t_s, ω_i or None, R_wi array)
        self._servo_rad = 0.0
        self._phi1: float | None = None          # module-1's hinge angle at the last fresh estimate
        self._last_key = None                     # the previous frame-body pose, exactly (freeze detection)
        self.allow_reinit = True                  # False: a persistent jump stays rejected (estimate goes stale)
        self._frozen_run = 0
        self._change_run = 0                      # consecutive frames whose pose changed
        self._was_live = False

    # ---- inputs -------------------------------------------------------------------------
    def set_servo_angle(self, angle_rad: float) -> None:
        if math.isfinite(angle_rad):
            self._servo_rad = float(angle_rad)

    def set_module_attitude(self, i: int, R_wi: np.ndarray | None, t_s: float, omega_i=None) -> None:
        """Module i's (0/1) attitude telemetry, z-up/FLU body → world, received at t_s; omega_i its
        gyro rates in F_i, rad/s (optional). Non-finite or malformed telemetry is ignored."""
        if R_wi is None:
            return
        try:
            R = _rows(R_wi)
            total = sum(R[0]) + sum(R[1]) + sum(R[2])     # NaN/inf anywhere → non-finite
        except (TypeError, ValueError):
            return
        if not math.isfinite(total):
            return
        w = None
        if omega_i is not None:
            try:
                wx, wy, wz = _floats(omega_i)
                if math.isfinite(wx + wy + wz):
                    w = (wx, wy, wz)
            except (TypeError, ValueError):
                pass
        self._telemetry[i] = (R, float(t_s), w, np.asarray(R_wi, dtype=float))   # the array, for the state as is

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
        pose = _pose(frame.bodies.get(self.names.frame_body))
        if pose is None:
            c["invalid"] += 1
            return False
        if pose == self._last_key:      # bit-identical pose: a tracked body always jitters by noise
            if self._frozen_run == 0:   # judge only a stream that was live (jittering) until now:
                self._was_live = self._change_run >= self.cfg.freeze_count   # a noise-free source is not frozen
            self._frozen_run += 1
            self._change_run = 0
            if self._was_live and self._frozen_run >= self.cfg.freeze_count:
                if self._frozen_run == self.cfg.freeze_count:
                    c["frozen"] += 1
                self.health.frozen = True
                return False            # not news: the estimate ages and goes stale
        else:
            self._frozen_run = 0
            self._change_run += 1
            self.health.frozen = False
        self._last_key = pose
        z_p, q = pose
        z_R = _quat_to_rot(*q)
        if not self.health.initialized:
            self._reinit(t_c, z_p, z_R)
        elif not self._filter(t_c, z_p, z_R):
            return False
        self._relatives(frame, z_R)
        c["accepted"] += 1
        return True

    # ---- filters ------------------------------------------------------------------------
    def _reinit(self, t_c, z_p, z_R):
        self._p, self._v = z_p, _ZERO3
        self._P = (self.cfg.position_noise_m ** 2, 0.0, 1.0)
        self._Pa = (self.cfg.attitude_noise_rad ** 2, 0.0, 4.0)
        self._R, self._w, self._t_c = z_R, _ZERO3, t_c
        self.health.initialized = True
        self.health.jumping = False
        self._jump_run, self._jump_last = 0, None

    def _filter(self, t_c, z_p, z_R) -> bool:
        """One Kalman step of both filters (2×2 covariances as scalars: p00, p01, p11)."""
        cfg = self.cfg
        dt = t_c - self._t_c
        dt2, dt3 = dt * dt, dt * dt * dt
        (px, py, pz), (vx, vy, vz) = self._p, self._v
        xx, xy, xz = px + vx * dt, py + vy * dt, pz + vz * dt
        wx, wy, wz = self._w
        R_pred = mm(self._R, _expm(wx * dt, wy * dt, wz * dt))
        ix, iy, iz = z_p[0] - xx, z_p[1] - xy, z_p[2] - xz
        ex, ey, ez = _logm(mtm(R_pred, z_R))
        if ix * ix + iy * iy + iz * iz > cfg.jump_m ** 2 or ex * ex + ey * ey + ez * ez > cfg.jump_rad ** 2:
            return self._jumped(t_c, z_p, z_R)
        self._jump_run, self._jump_last = 0, None
        self.health.jumping = False
        # position/velocity
        p00, p01, p11 = self._P
        q = cfg.accel_noise_density ** 2
        a00 = p00 + 2 * dt * p01 + dt2 * p11 + q * dt3 / 3.0
        a01 = p01 + dt * p11 + q * dt2 / 2.0
        a11 = p11 + q * dt
        r = cfg.position_noise_m ** 2
        k0, k1 = a00 / (a00 + r), a01 / (a00 + r)
        self._P = (a00 - k0 * a00, a01 - k0 * a01, a11 - k1 * a01)
        self._p = (xx + k0 * ix, xy + k0 * iy, xz + k0 * iz)
        self._v = (vx + k1 * ix, vy + k1 * iy, vz + k1 * iz)
        # attitude/body rates (error state in the body frame)
        p00, p01, p11 = self._Pa
        q = cfg.angular_accel_noise_density ** 2
        a00 = p00 + 2 * dt * p01 + dt2 * p11 + q * dt3 / 3.0
        a01 = p01 + dt * p11 + q * dt2 / 2.0
        a11 = p11 + q * dt
        r = cfg.attitude_noise_rad ** 2
        k0, k1 = a00 / (a00 + r), a01 / (a00 + r)
        self._Pa = (a00 - k0 * a00, a01 - k0 * a01, a11 - k1 * a01)
        self._R = mm(R_pred, _expm(k0 * ex, k0 * ey, k0 * ez))
        self._w = (wx + k1 * ex, wy + k1 * ey, wz + k1 * ez)
        self._t_c = t_c
        return True

    def _jumped(self, t_c, z_p, z_R) -> bool:
        c = self.health.counters
        c["jumps"] += 1
        self.health.jumping = True
        last = self._jump_last
        consistent = False
        if last is not None:
            (lx, ly, lz), lR = last
            ex, ey, ez = _logm(mtm(lR, z_R))
            consistent = (math.sqrt((z_p[0] - lx) ** 2 + (z_p[1] - ly) ** 2 + (z_p[2] - lz) ** 2) < self.cfg.jump_m
                          and math.sqrt(ex * ex + ey * ey + ez * ez) < self.cfg.jump_rad)
        self._jump_run = self._jump_run + 1 if consistent or last is None else 1
        self._jump_last = (z_p, z_R)
        if self._jump_run >= self.cfg.jump_reinit_count and self.allow_reinit:
            c["reinit"] += 1
            self._reinit(t_c, z_p, z_R)
            return True
        return False

    def _relatives(self, frame, R_wb_meas):
        """EE and module attitudes relative to the frame, only those that will be used."""
        names = self.names
        if names.ee_attitude == "body":
            ee = _pose(frame.bodies.get(names.end_effector_body))
            self._R_be = mtm(R_wb_meas, _quat_to_rot(*ee[1])) if ee is not None else None
        t_rx = float(getattr(frame, "t_received_s", frame.t_capture_s))
        for i, name in enumerate((names.module1_body, names.module2_body)):
            tel = self._telemetry[i]
            if names.module_attitude == "telemetry" and tel is not None \
                    and t_rx - tel[1] <= 0.5 * self.cfg.telemetry_stale_s:
                continue                          # fresh telemetry will be used: skip the work
            m = _pose(frame.bodies.get(name))
            self._R_bi[i] = mtm(R_wb_meas, _quat_to_rot(*m[1])) if m is not None else None

    # ---- output -------------------------------------------------------------------------
    def estimate(self, now_s: float) -> tuple[VehicleState | None, EstimatorHealth]:
        """The state predicted to now_s (None before the first accepted frame) and the health."""
        h = self.health
        if not h.initialized:
            h.age_s, h.fresh = math.inf, False
            return None, h
        cfg = self.cfg
        h.age_s = max(0.0, now_s - self._t_c)
        h.fresh = h.age_s <= cfg.stale_s
        # Prediction with velocity and rate fading linearly to zero over max_predict_s: latency
        # compensation is unaffected (h ≪ H), a long dropout ends at rest instead of drifting away.
        H = cfg.max_predict_s
        hh = min(h.age_s, H)
        fade, dt = 1.0 - hh / H, hh - hh * hh / (2.0 * H)
        (px, py, pz), (vx, vy, vz) = self._p, self._v
        p_w = (px + vx * dt, py + vy * dt, pz + vz * dt)
        v_w = (vx * fade, vy * fade, vz * fade)
        wx, wy, wz = self._w
        R_wb = mm(self._R, _expm(wx * dt, wy * dt, wz * dt))
        omega_b = (wx * fade, wy * fade, wz * fade)
        h.attitude_source = "mocap"
        tel1 = self._telemetry[0]
        if not h.fresh and tel1 is not None and now_s - tel1[1] <= cfg.telemetry_stale_s \
                and self._phi1 is not None:
            # Mocap stale: the frame turns with module-1 about y_b and z_b (R_w1 = R_wb R_x(φ1)), so its
            # attitude and rates follow from module-1's own estimate and gyro, φ1 held at its last value.
            c, s = math.cos(self._phi1), math.sin(self._phi1)
            R_wb = mm(tel1[0], ((1.0, 0.0, 0.0), (0.0, c, s), (0.0, -s, c)))       # R_w1 R_x(φ1)ᵀ
            if tel1[2] is not None:
                gx, gy, gz = tel1[2]
                omega_b = (gx, c * gy - s * gz, s * gy + c * gz)                     # R_x(φ1) ω_1
            h.attitude_source = "module1"
        if self.names.ee_attitude == "body" and self._R_be is not None:
            R_we, h.ee_source = mm(R_wb, self._R_be), "body"
        else:
            c, s = math.cos(self._servo_rad), math.sin(self._servo_rad)
            R_we, h.ee_source = mm(R_wb, ((c, 0.0, -s), (0.0, 1.0, 0.0), (s, 0.0, c))), "servo"   # R_wb R_y(θ1)ᵀ
        arr = np.array
        R_wb_a = arr(R_wb)
        R_wi, R_wi_a, sources = [], [], []
        for i in range(2):
            tel = self._telemetry[i]
            tel_fresh = tel is not None and now_s - tel[1] <= cfg.telemetry_stale_s
            use_tel = tel_fresh and (self.names.module_attitude == "telemetry" or self._R_bi[i] is None)
            if use_tel:                         # the telemetry's own array, as handed in (as before)
                R_wi.append(tel[0]); R_wi_a.append(tel[3]); sources.append("telemetry")
            elif self._R_bi[i] is not None:
                R = mm(R_wb, self._R_bi[i])
                R_wi.append(R); R_wi_a.append(arr(R)); sources.append("mocap")
            else:
                R_wi.append(R_wb); R_wi_a.append(R_wb_a.copy()); sources.append("frame")
        h.module_sources = (sources[0], sources[1])
        (phi1, th1), (phi2, th2) = _joint_angles(R_we, R_wi[0]), _joint_angles(R_we, R_wi[1])
        if h.fresh:
            self._phi1 = phi1
        state = VehicleState(t_s=now_s, p_w=arr(p_w), v_w=arr(v_w), R_wb=R_wb_a, omega_b=arr(omega_b),
                             R_we=arr(R_we), phi_rad=(phi1, phi2), theta_rad=(th1, th2),
                             R_w1=R_wi_a[0], R_w2=R_wi_a[1])
        return state, h
