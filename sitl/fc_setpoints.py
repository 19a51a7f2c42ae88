"""The emulated module FC's two setpoint streams (2 × 200 Hz): SET_ATTITUDE_TARGET and FAMDQ_MODULE_FF.

Owner: H3. Handlers `handler(fc, msg, now)` of ModuleFC._handle (module_fc._HANDLERS), split out of module_fc
by concept: each checks the message (a non-finite field → rx_nonfinite, out of range → rx_out_of_range: the
whole message is dropped), converts PX4's NED/FRD to the FC's z-up world / FLU body, and stores the setpoint
on the FC as plain floats (numpy's small-array calls cost more than the arithmetic at this rate).
  * SET_ATTITUDE_TARGET: type_mask bits 0–2 ignore body rates, bit 6 thrust, bit 7 attitude; quaternion
    NED←FRD, thrust [0, 1] (1 = four rotors at max). MAV_TYPE 0 (generic) → thrust dropped, as PX4 does.
  * FAMDQ_MODULE_FF: the constrained axis z_c and τ_d1 (NED).
"""

from __future__ import annotations

import math

MAX_TAU_FF_NM = 5.0             # |τ_d1| beyond this is out of range (≈ 5× the vehicle's attainable torque)
MAX_RATE_RAD_S = 40.0           # body-rate setpoints beyond this are out of range
IGNORE_ROLL_RATE, IGNORE_PITCH_RATE, IGNORE_YAW_RATE, IGNORE_THRUST, IGNORE_ATTITUDE = 1, 2, 4, 64, 128


def _enu_flu_from_ned_frd_quat(w: float, x: float, y: float, z: float) -> list:
    """Unit quaternion NED←FRD → R_enu_flu as nested lists: R_ned from q, then frames' T R B
    (rows 0↔1 swapped, row 2 negated; columns 1, 2 negated), written out for the hot path."""
    r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    r10, r11, r12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    return [[r10, -r11, -r12], [r00, -r01, -r02], [-r20, r21, r22]]


def on_setpoint(fc, msg, now: float) -> None:
    """SET_ATTITUDE_TARGET → fc._sp_R_list (z-up ← FLU, None: attitude ignored), _sp_omega_list (FLU rad/s),
    sp_thrust_norm / sp_thrust_n; the commander notes the stream (offboard needs > 2 Hz)."""
    # Plain floats, one pass: the checks and the frame change, unrolled.
    mask = int(msg.type_mask)
    use_att, use_thrust = not mask & IGNORE_ATTITUDE, not mask & IGNORE_THRUST
    r0 = 0.0 if mask & IGNORE_ROLL_RATE else msg.body_roll_rate       # ignored axes track zero rate
    r1 = 0.0 if mask & IGNORE_PITCH_RATE else msg.body_pitch_rate
    r2 = 0.0 if mask & IGNORE_YAW_RATE else msg.body_yaw_rate
    qw, qx, qy, qz = msg.q
    thrust = msg.thrust
    check = r0 + r1 + r2 + (qw + qx + qy + qz if use_att else 0.0) + (thrust if use_thrust else 0.0)
    if not math.isfinite(check):                                   # NaN/Inf in any used field
        fc._c["rx_nonfinite"] += 1
        return
    qn = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    if (use_att and abs(qn - 1.0) > 0.1) or (use_thrust and not 0.0 <= thrust <= 1.0) \
            or abs(r0) > MAX_RATE_RAD_S or abs(r1) > MAX_RATE_RAD_S or abs(r2) > MAX_RATE_RAD_S:
        fc._c["rx_out_of_range"] += 1
        return
    fc._c["rx_setpoints"] += 1
    fc.commander.note_setpoint(now)
    fc._sp_R_list = _enu_flu_from_ned_frd_quat(qw / qn, qx / qn, qy / qn, qz / qn) if use_att else None
    # FRD body rates → FLU (B = diag(1, −1, −1))
    fc._sp_omega_list = [float(r0), -float(r1), -float(r2)]
    if use_thrust:
        if fc._mav_type_generic:
            fc._c["thrust_dropped_generic"] += 1
            if not fc._generic_warned:
                fc._generic_warned = True
                fc.statustext(4, "MAV_TYPE is generic (0): attitude setpoint thrust ignored")
        else:
            fc.sp_thrust_norm = t = float(thrust)
            # thrust_curve.newtons_from_normalized (t is already checked to lie in [0, 1])
            fc.sp_thrust_n = t * 4.0 * fc._rotor_max_n


def on_ff(fc, msg, now: float) -> None:
    """FAMDQ_MODULE_FF → fc.ff_t_s, _ff_z_c_list (unit, z-up world), _ff_tau_list (N·m, z-up world)."""
    (ax, ay, az), (zx, zy, zz), tau = msg.tau_axis_ned, msg.z_c_ned, msg.tau_ff_nm
    if not math.isfinite(tau + ax + ay + az + zx + zy + zz):     # NaN/Inf in any field poisons the sum
        fc._c["rx_nonfinite"] += 1
        return
    tau = float(tau)
    na, nz = math.sqrt(ax * ax + ay * ay + az * az), math.sqrt(zx * zx + zy * zy + zz * zz)
    if abs(tau) > MAX_TAU_FF_NM or not 0.5 < nz < 1.5 or (tau != 0.0 and not 0.5 < na < 1.5):
        fc._c["rx_out_of_range"] += 1
        return
    fc._c["rx_ff"] += 1
    fc.ff_t_s = now
    fc._ff_z_c_list = [zy / nz, zx / nz, -zz / nz]                       # NED → z-up: [y, x, −z]
    fc._ff_tau_list = [ay / na * tau, ax / na * tau, -az / na * tau] if na > 0 else [0.0, 0.0, 0.0]
