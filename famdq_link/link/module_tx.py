"""What the central controller writes to one module: setpoints, the servo, the mocap pose (issue 4).

A mixin of `ModuleLink` (module_link.py) — the encoding half of the link, kept apart so each file
stays one concept. It uses the link's `mav`, `_send`, `_boot_ms`, `stats`, `clock`, target ids and
servo state. Frames: z-up/FLU in, NED/FRD on the wire, through `wire_math` (frames' maps on floats).
"""

from __future__ import annotations

import math
import os

import numpy as np

os.environ["MAVLINK20"] = "1"  # before pymavlink.mavutil (FACTS.md)
from pymavlink import mavutil  # noqa: E402

from famdq_link.link import wire_math  # noqa: E402

m = mavutil.mavlink

# Servo: DO_SET_ACTUATOR only when the value moves, plus a retry until ACKed and a slow keep-alive.
SERVO_DEADBAND = 0.001          # normalised; half of PX4's 1 µs PWM step over its 1000 µs half-span
SERVO_RETRY_S = 0.1             # no ACCEPTED ACK yet (lost either way): send again after this
SERVO_KEEPALIVE_S = 1.0         # the same value again after this, ACKed or not


def _floats3(v) -> tuple[float, float, float]:
    """A 3-vector as three Python floats (ndarray.tolist() is far cheaper than float() per numpy scalar)."""
    x, y, z = v.tolist() if isinstance(v, np.ndarray) else v
    return float(x), float(y), float(z)



def _floats_n(v, n: int) -> list:
    """An n-vector as a list of Python floats; an ndarray of shape (n,) by one tolist() (its floats as they
    are), anything else as before: np.asarray(float).reshape(n) (ValueError/TypeError when it cannot)."""
    if type(v) is np.ndarray and v.shape == (n,) and v.dtype == np.float64:
        return v.tolist()
    return [float(x) for x in np.asarray(v, dtype=float).reshape(n).tolist()]


# ODOMETRY's covariances: unknown (NaN first element), the same list every frame (never modified).
_COV_UNKNOWN = [math.nan] + [0.0] * 20


class _FrameBatch:
    """Stands in for the mavfile while a setpoint's two frames are encoded: collects what would be written."""

    __slots__ = ("frames",)

    def __init__(self):
        self.frames = []

    def write(self, buf) -> int:
        self.frames.append(bytes(buf))
        return len(buf)


def _batches_datagrams(conn) -> bool:
    """UDP links take a setpoint's SET_ATTITUDE_TARGET + FAMDQ_MODULE_FF in one datagram: a MAVLink receiver
    parses a datagram as a byte stream (PX4's mavlink module, pymavlink, our FCs), and one sendto instead of
    two halves the per-datagram cost on both ends (≈ 40 µs of CPU a loopback sendto on this VM, measured
    in `famdq sitl serve` under cProfile) and the relays in between. Byte streams (serial, TCP) and the
    lock-step memory links (one write = one emulated packet) keep one write per frame."""
    return isinstance(conn, mavutil.mavudp)


class ModuleSender:
    """send_setpoint / send_servo / send_odometry of ModuleLink."""

    def send_setpoint(self, sp) -> bool:
        """SET_ATTITUDE_TARGET + FAMDQ_MODULE_FF for this module (paper §IV-B inputs). Returns False if refused.
        On a UDP link both frames go out in one datagram (`_batches_datagrams`); each is encoded exactly as alone
        (own seq, counters, .tlog callback)."""
        conn = self.conn
        if self._batch_udp is None:
            self._batch_udp = _batches_datagrams(conn)
        if not self._batch_udp:
            return self._send_setpoint_frames(sp)
        mav = self.mav
        batch = _FrameBatch()
        real_file, mav.file = mav.file, batch
        try:
            ok = self._send_setpoint_frames(sp)
        finally:
            mav.file = real_file
        if batch.frames:
            try:
                real_file.write(b"".join(batch.frames))
            except Exception as exc:  # a full socket buffer or an unplugged link: count, do not crash
                self.stats.count("send_error")
                self.last_error = f"send setpoint: {exc!r}"
                return False
        return ok

    _batch_udp = None          # decided on the first setpoint (the connection does not change)

    def _send_setpoint_frames(self, sp) -> bool:
        """send_setpoint's encoding: SET_ATTITUDE_TARGET + FAMDQ_MODULE_FF written to `self.mav.file`.

        `sp`: famdq_link.state.ModuleSetpoint — R_wi_d (z-up ← FLU) sent as the NED ← FRD quaternion,
        thrust_norm ∈ [0, 1] as thrust, omega_d_i (FLU, rad/s) sent as FRD body rates (type_mask 0: rates
        used as feed-forward). The feed-forward carries tau_ff_nm about y_b and z_c_w, both in NED; the
        torque axis is `sp.tau_axis_w` when present, else y_b = z_c × x_i (module-1's hinge keeps x_1 = x_b).
        Non-finite input is refused (counter `setpoint_nonfinite`), nothing is sent."""
        # Scalar math on purpose: this runs twice per tick at 200 Hz, and numpy's small-array calls
        # (cross, norm, isfinite) cost more than the MAVLink encoding (measured for both modules, 4 frames
        # with UDP writes: median 183 µs with numpy, 62 µs like this).
        try:
            # The controller's setpoints carry their values as floats (ModuleSetpoint.from_floats): no ndarray.
            rows = getattr(sp, "R_wi_d_floats", None)
            if rows is None:
                rows = np.asarray(sp.R_wi_d, dtype=float).tolist()     # plain floats: no numpy scalars
            (r00, _, _), (r10, _, _), (r20, _, _) = rows
            w = getattr(sp, "omega_d_i_floats", None)
            wx, wy, wz = _floats3(sp.omega_d_i) if w is None else w
            z = getattr(sp, "z_c_w_floats", None)
            zx, zy, zz = _floats3(sp.z_c_w) if z is None else z
            thrust = float(sp.thrust_norm)
            tau = float(sp.tau_ff_nm)
        except (TypeError, ValueError):
            self.stats.count("setpoint_malformed")
            return False
        if not (len(rows[0]) == len(rows[1]) == len(rows[2]) == 3 and math.isfinite(
                sum(rows[0]) + sum(rows[1]) + sum(rows[2]) + wx + wy + wz + zx + zy + zz + thrust + tau)):
            self.stats.count("setpoint_nonfinite")
            return False
        q_ned = wire_math.quat_ned_frd_of_enu_flu(rows)      # frames' maps on floats (same bits)
        thrust = thrust if thrust <= 1.0 else 1.0
        thrust = thrust if thrust > 0.0 else 0.0             # = min(1, max(0, thrust)), −0.0 → 0.0 too
        boot_ms = self._boot_ms()
        mav, ts, tc = self.mav, self.target_system, self.target_component
        conn = self.conn
        if getattr(conn, "udp_server", False) and not getattr(conn, "clients", True):
            self.stats.count("send_no_peer")                # as _send: udpin without a peer yet
            ok = False
        else:
            ok = self._write("setpoint", mav.set_attitude_target_send, boot_ms, ts, tc, 0, q_ned, wx, -wy, -wz, thrust)
        if not self._has_ff:
            self.stats.count("ff_no_dialect")
            return ok
        axis_w = getattr(sp, "tau_axis_w", None)
        if axis_w is None:
            x1x, x1y, x1z = r00, r10, r20
            ax, ay, az = zy * x1z - zz * x1y, zz * x1x - zx * x1z, zx * x1y - zy * x1x   # z_c × x_i
        else:
            ax, ay, az = _floats3(axis_w)
        n_axis = math.sqrt(ax * ax + ay * ay + az * az)
        n_zc = math.sqrt(zx * zx + zy * zy + zz * zz)
        if not (n_axis > 1e-9 and n_zc > 1e-9 and math.isfinite(n_axis)):
            self.stats.count("ff_degenerate_axis")
            return ok
        # vec_enu_to_ned (frames' map: [y, x, −z]) written out on the normalised axes
        axis_ned = (ay / n_axis, ax / n_axis, -(az / n_axis))
        z_c_ned = (zy / n_zc, zx / n_zc, -(zz / n_zc))
        if getattr(conn, "udp_server", False) and not getattr(conn, "clients", True):
            self.stats.count("send_no_peer")
            return False
        return self._write("feed-forward", mav.famdq_module_ff_send, boot_ms, ts, tc, tau, axis_ned, z_c_ned) and ok

    def _write(self, what: str, send, *args) -> bool:
        """`send(*args)` as ModuleLink._send does it after its peer check: False + counter on failure."""
        try:
            send(*args)
            return True
        except Exception as exc:  # a full socket buffer or an unplugged radio: count, do not crash
            self.stats.count("send_error")
            self.last_error = f"send {what}: {exc!r}"
            return False

    def send_servo(self, angle_rad: float) -> bool:
        """MAV_CMD_DO_SET_ACTUATOR, param1 = angle / servo_range_rad clipped to [−1, 1]; params 2–6 NaN =
        "leave unchanged". ACKs are counted as servo_ack_ok / servo_ack_refused.

        Call it at the servo rate; it writes only when needed: the value moved by SERVO_DEADBAND or more
        since the last write (less cannot change a 1 µs PWM output), or that write has no ACCEPTED ACK after
        SERVO_RETRY_S, or SERVO_KEEPALIVE_S passed. Otherwise nothing is sent (counter `servo_unchanged`)
        and it returns True: the module has the value. False: non-finite input or a failed write."""
        if not math.isfinite(angle_rad):
            self.stats.count("servo_nonfinite")
            return False
        value = min(1.0, max(-1.0, angle_rad / self.servo_range_rad))
        t_s = self.clock.now_s()
        if self._servo_value is not None and abs(value - self._servo_value) < SERVO_DEADBAND:
            age = t_s - self._servo_t_s
            if age < (SERVO_KEEPALIVE_S if self._servo_acked else SERVO_RETRY_S):
                self.stats.count("servo_unchanged")
                return True
        nan = math.nan
        ok = self._send("servo", lambda: self.mav.command_long_send(
            self.target_system, self.target_component, m.MAV_CMD_DO_SET_ACTUATOR, 0,
            value, nan, nan, nan, nan, nan, 0))
        if ok:
            self._servo_value, self._servo_t_s, self._servo_acked = value, t_s, False
        return ok

    def send_odometry(self, p_w, q_wb, v_w, t_s: float, omega_b=None) -> bool:
        """ODOMETRY (frame LOCAL_NED, child BODY_FRD, estimator VISION) of this module's mocap pose.

        p_w (m), v_w (m/s) in the z-up world, q_wb [w,x,y,z] FLU body → z-up world, t_s the capture time
        on our clock. Velocity is sent in the child (body FRD) frame as the message defines; body rates
        omega_b (FLU, rad/s) or NaN (unknown); covariances unknown (NaN first element)."""
        try:                                  # plain floats (2 × 30 Hz): frames' maps via wire_math
            p, q, v = _floats_n(p_w, 3), _floats_n(q_wb, 4), _floats_n(v_w, 3)
            t_s = float(t_s)
        except (TypeError, ValueError):
            self.stats.count("odometry_nonfinite")
            return False
        if not math.isfinite(sum(p) + sum(q) + sum(v) + t_s) or q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3] < 0.25:
            self.stats.count("odometry_nonfinite")
            return False
        R = wire_math.rot_enu_flu_to_ned_frd(wire_math.quat_to_rot(q))
        q_ned = wire_math.rot_to_quat(R)
        p_ned = wire_math.vec_enu_to_ned(p)
        vn = wire_math.vec_enu_to_ned(v)
        v_frd = [R[0][k] * vn[0] + R[1][k] * vn[1] + R[2][k] * vn[2] for k in range(3)]     # R_ned_frdᵀ v
        w_frd = (math.nan,) * 3 if omega_b is None else wire_math.vec_flu_to_frd([float(x) for x in omega_b])
        conn = self.conn
        if getattr(conn, "udp_server", False) and not getattr(conn, "clients", True):
            self.stats.count("send_no_peer")                # as _send: udpin without a peer yet
            return False
        cov = _COV_UNKNOWN
        return self._write("odometry", self.mav.odometry_send,
                           int(max(0.0, t_s) * 1e6), m.MAV_FRAME_LOCAL_NED, m.MAV_FRAME_BODY_FRD,
                           p_ned[0], p_ned[1], p_ned[2], q_ned, v_frd[0], v_frd[1], v_frd[2],
                           w_frd[0], w_frd[1], w_frd[2], cov, cov, 0, m.MAV_ESTIMATOR_TYPE_VISION, 100)
