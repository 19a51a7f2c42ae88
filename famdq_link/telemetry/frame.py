"""TelemetryFrame: what the operator sees of one controller tick — plain arrays, SI units, world z up (H8).

A frame is built once per tick (100–200 Hz) and handed to a sink (`famdq_link.telemetry.sinks`), which
queues it and writes it off the hot path. Building one costs a few µs: a slotted dataclass of arrays,
no validation here (the sink drops non-finite poses and lets non-finite scalars be gaps in the plots).

Frames and conventions (MODEL.md, docs/INTERFACES.md):
  * positions `p_w` in the z-up world, m; quaternions `q_w*` body → world, [w, x, y, z];
  * body order BODIES = frame (central frame b, origin O_b at the EE), module1, module2, end_effector;
  * position error = estimate (or truth) − reference of O_b per world axis, m (as sitl/metrics.py);
  * EE attitude error = rotation vector of R_refᵀ R_we, in F_e, degrees (small angles: roll/pitch/yaw);
  * joint angles φ1, θ1, φ2, θ2, rad (θ1 = servo angle, the frame's pitch relative to the EE);
  * module thrust f_i, N, and its world vector t_i^w = f_i R_wi,d e3 (paper eq. fm: t_i = f_i R_i^e e3);
  * τ_d1 = module-1's driving-torque feed-forward about y_b (FAMDQ_MODULE_FF), N·m;
  * link latency = TIMESYNC round trip / 2, s (NaN before the first reply); loss = lost / (received + lost).

`frame_from_controller(controller)` fills one from a `famdq_link.flight.CentralController` after its tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from famdq_link.frames import logm_so3, rot_to_quat

BODIES = ("frame", "module1", "module2", "end_effector")
JOINTS = ("phi1", "theta1", "phi2", "theta2")
_NAN3 = np.full(3, np.nan)
_IDQ = np.array([1.0, 0.0, 0.0, 0.0])


@dataclass(slots=True)
class TelemetryFrame:
    """One controller tick. Arrays are read, never kept by reference past `log()` (the sink copies rows)."""
    t_s: float                              # controller time (sim or flight), s
    p_w: np.ndarray                         # (4, 3) positions of BODIES, world, m
    q_wb: np.ndarray                        # (4, 4) attitudes of BODIES, body → world, [w, x, y, z]
    ref_p_w: np.ndarray                     # (3,) reference position of O_b, m (NaN: no reference yet)
    ref_q_we: np.ndarray                    # (4,) reference EE attitude, [w, x, y, z]
    position_error_m: np.ndarray            # (3,) estimate − reference, world axes, m
    attitude_error_deg: np.ndarray          # (3,) rotation vector of R_refᵀ R_we, F_e, deg
    thrust_n: np.ndarray                    # (2,) commanded module thrusts, N
    thrust_w: np.ndarray                    # (2, 3) commanded module thrust vectors, world, N
    joint_rad: np.ndarray                   # (4,) φ1, θ1, φ2, θ2, rad
    servo_rad: float                        # commanded servo angle, rad
    latency_s: np.ndarray                   # (2,) per-module link latency (RTT/2), s
    loss: np.ndarray                        # (2,) per-module link loss fraction, [0, 1]
    phase: str = ""                         # supervisor phase
    tau_ff_nm: float = math.nan             # module-1's driving-torque feed-forward τ_d1 about y_b, N·m


def empty_frame(t_s: float, phase: str = "") -> TelemetryFrame:
    """A frame with every value unknown (NaN) and identity attitudes — fill what you have."""
    return TelemetryFrame(
        t_s=float(t_s), p_w=np.full((4, 3), np.nan), q_wb=np.tile(_IDQ, (4, 1)),
        ref_p_w=_NAN3.copy(), ref_q_we=_IDQ.copy(), position_error_m=_NAN3.copy(),
        attitude_error_deg=_NAN3.copy(), thrust_n=np.full(2, np.nan), thrust_w=np.full((2, 3), np.nan),
        joint_rad=np.full(4, np.nan), servo_rad=math.nan, latency_s=np.full(2, np.nan),
        loss=np.full(2, np.nan), phase=phase)


def attitude_error_deg(R_ref, R_we) -> np.ndarray:
    """Rotation vector of R_refᵀ R_we (F_e), degrees — the convention of sitl/metrics.py."""
    return np.degrees(logm_so3(np.asarray(R_ref).T @ np.asarray(R_we)))


def link_health(link) -> tuple[float, float]:
    """(latency_s, loss_fraction) of a ModuleLink-like object from its `stats` (NaN when unknown).

    Latency is half the smoothed TIMESYNC round trip; loss comes from sequence-number gaps."""
    stats = getattr(link, "stats", None)
    if stats is None:
        return math.nan, math.nan
    rtt = getattr(stats, "rtt_mean_s", math.nan)
    loss = getattr(stats, "loss_fraction", math.nan)
    try:
        return float(rtt) / 2.0, float(loss)
    except (TypeError, ValueError):
        return math.nan, math.nan


def frame_from_controller(ctrl, *, arm_length_m: float | None = None) -> TelemetryFrame:
    """A TelemetryFrame from a CentralController after `step()` (famdq_link/flight.py).

    Reads `clock.now_s()`, `last_state` (VehicleState: O_b, R_wb, R_we, R_w1, R_w2, φ, θ), `last_output.reference`,
    `last_command` (ModuleSetpoints), `links[i].stats`, `phase`. Module positions are O_b ∓ L y_b
    (MODEL.md: module-1 at −L·y_b, module-2 at +L·y_b), L from `arm_length_m` or `ctrl.vehicle`."""
    t = float(ctrl.clock.now_s())
    f = empty_frame(t, str(getattr(ctrl, "phase", "")))
    state = getattr(ctrl, "last_state", None)
    if state is not None:
        L = arm_length_m if arm_length_m is not None else float(ctrl.vehicle.geometry.arm_length_m)
        p = np.asarray(state.p_w, dtype=float)
        R_wb = np.asarray(state.R_wb, dtype=float)
        y_b = R_wb[:, 1]
        f.p_w[0] = p
        f.p_w[1] = p - L * y_b
        f.p_w[2] = p + L * y_b
        f.p_w[3] = p
        for k, R in enumerate((R_wb, state.R_w1, state.R_w2, state.R_we)):
            f.q_wb[k] = rot_to_quat(R)
        f.joint_rad[:] = (state.phi_rad[0], state.theta_rad[0], state.phi_rad[1], state.theta_rad[1])
    out = getattr(ctrl, "last_output", None)
    ref = getattr(out, "reference", None) if out is not None else None
    if ref is not None:
        f.ref_p_w[:] = ref.p_w
        f.ref_q_we[:] = rot_to_quat(ref.R_we)
        if state is not None:
            f.position_error_m[:] = np.asarray(state.p_w, dtype=float) - f.ref_p_w
            f.attitude_error_deg[:] = attitude_error_deg(ref.R_we, state.R_we)
    cmd = getattr(ctrl, "last_command", None)
    if cmd is not None:
        for i, sp in enumerate(cmd.modules):
            f.thrust_n[i] = sp.thrust_n
            f.thrust_w[i] = np.asarray(sp.R_wi_d, dtype=float)[:, 2] * sp.thrust_n
        f.servo_rad = float(cmd.servo_angle_rad)
        f.tau_ff_nm = float(cmd.modules[0].tau_ff_nm)
    for i, link in enumerate(getattr(ctrl, "links", ())[:2]):
        f.latency_s[i], f.loss[i] = link_health(link)
    return f
