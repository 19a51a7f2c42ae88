"""Telemetry of the emulated PX4 module FC: the stream scheduler and one sender per message.

Owner: H3. The scheduler is pure (times in, due message ids out); the senders read the FC's
state and call the pymavlink encoder. Frames: inside z-up/FLU, on the wire NED/FRD through
famdq_link.frames only (MODEL.md "At the MAVLink boundary").

Default rates (chosen, like PX4's "onboard" MAVLink mode, trimmed to what a module link needs):
HEARTBEAT 1 Hz, SYS_STATUS 1 Hz, EXTENDED_SYS_STATE 1 Hz, BATTERY_STATUS 1 Hz, ATTITUDE 50 Hz,
ATTITUDE_QUATERNION 50 Hz, HIGHRES_IMU 10 Hz, SERVO_OUTPUT_RAW 10 Hz. SET_MESSAGE_INTERVAL
changes any of them (−1 stops a stream, 0 restores the default), for any message the FC can build.
"""

from __future__ import annotations

import math

import numpy as np

from famdq_link.frames import rot_enu_flu_to_ned_frd, vec_flu_to_frd
from famdq_link.mavlink import famdq as mavlink
from famdq_link.vehicle import GRAVITY_MPS2
from famdq_link.link.wire_math import rot_to_quat as _wire_rot_to_quat

HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS
EXTENDED_SYS_STATE = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
BATTERY_STATUS = mavlink.MAVLINK_MSG_ID_BATTERY_STATUS
ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
ATTITUDE_QUATERNION = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
HIGHRES_IMU = mavlink.MAVLINK_MSG_ID_HIGHRES_IMU
SERVO_OUTPUT_RAW = mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW
AUTOPILOT_VERSION = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION

DEFAULT_INTERVALS_S = {
    HEARTBEAT: 1.0, SYS_STATUS: 1.0, EXTENDED_SYS_STATE: 1.0, BATTERY_STATUS: 1.0,
    ATTITUDE: 0.02, ATTITUDE_QUATERNION: 0.02, HIGHRES_IMU: 0.1, SERVO_OUTPUT_RAW: 0.1,
}
MIN_INTERVAL_S = 0.001          # 1 kHz at most, as PX4 caps a stream
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
FLIGHT_SW_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 0xFF     # reported as PX4 v1.14.0 release
# SYS_STATUS sensor bits: 3D gyro, 3D accel, attitude stabilisation, motor outputs, battery, prearm check.
_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
            | mavlink.MAV_SYS_STATUS_PREARM_CHECK)


class StreamScheduler:
    """Which telemetry messages are due. Intervals in seconds; None = stream off."""

    def __init__(self, defaults: dict[int, float] | None = None):
        self.defaults = dict(DEFAULT_INTERVALS_S if defaults is None else defaults)
        self.intervals: dict[int, float | None] = dict(self.defaults)
        self._next: dict[int, float] = {}
        self._earliest = -math.inf      # min of _next over the running streams (−inf: not known, look)

    def due(self, now_s: float) -> list[int]:
        """The message ids due at now_s (s), in `intervals` order; each one's next time advanced."""
        if now_s < self._earliest:      # most FC ticks (250 Hz, fastest stream 50 Hz): nothing due
            return []
        out = []
        nxt = self._next
        earliest = math.inf
        for mid, iv in self.intervals.items():
            if iv is None:
                continue
            t = nxt.get(mid)
            if t is None or now_s >= t:
                out.append(mid)
                # keep the phase (no drift), but never burst to catch up after a gap
                nxt[mid] = t = now_s + iv if t is None or now_s - t > iv else t + iv
            if t < earliest:
                earliest = t
        self._earliest = earliest
        return out

    def set_interval_us(self, msg_id: int, interval_us: float) -> None:
        """SET_MESSAGE_INTERVAL semantics: −1 off, 0 default, > 0 that interval (µs)."""
        if interval_us == -1:
            self.intervals[msg_id] = None
        elif interval_us == 0:
            self.intervals[msg_id] = self.defaults.get(msg_id)
        else:
            self.intervals[msg_id] = max(MIN_INTERVAL_S, interval_us * 1e-6)
        self._next.pop(msg_id, None)
        self._earliest = -math.inf      # a (re)started stream is due at once

    def interval_us(self, msg_id: int) -> int:
        """GET_MESSAGE_INTERVAL answer: µs, −1 when the stream is off (MESSAGE_INTERVAL semantics)."""
        iv = self.intervals.get(msg_id)
        return -1 if iv is None else int(round(iv * 1e6))


def base_mode(fc) -> int:
    m = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if fc.armed:
        m |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    if fc.commander.main in (4, 6):             # AUTO, OFFBOARD: PX4 sets auto | guided | stabilize
        m |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    return m


def system_status(fc) -> int:
    if fc.commander.failsafe is not None and fc.armed:
        return mavlink.MAV_STATE_CRITICAL
    return mavlink.MAV_STATE_ACTIVE if fc.armed else mavlink.MAV_STATE_STANDBY


def landed_state(fc) -> int:
    c = fc.commander
    if c.landed is None:
        return mavlink.MAV_LANDED_STATE_UNDEFINED
    if c.landed:
        return mavlink.MAV_LANDED_STATE_ON_GROUND
    if c.main == 4 and c.sub == 6:
        return mavlink.MAV_LANDED_STATE_LANDING
    return mavlink.MAV_LANDED_STATE_IN_AIR


def send(fc, msg_id: int) -> bool:
    """Send one telemetry message; False if this FC cannot build it."""
    fn = _SENDERS.get(msg_id)
    if fn is None:
        return False
    fn(fc, fc.mav, fc.time_boot_ms())
    fc.tx_count += 1
    return True


def _heartbeat(fc, mav, t_ms):
    mav.heartbeat_send(int(fc.params["MAV_TYPE"]), mavlink.MAV_AUTOPILOT_PX4, base_mode(fc),
                       fc.commander.custom_mode, system_status(fc))


def _sys_status(fc, mav, t_ms):
    b = fc.battery
    health = _SENSORS if fc.commander.attitude_ok(fc.clock.now_s()) else _SENSORS & ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
    c = fc.counters_raw
    mav.sys_status_send(_SENSORS, _SENSORS, health, int(fc.load_permille), int(b.voltage_v * 1000),
                        int(b.current_a * 100), int(b.remaining_pct), 0,
                        min(65535, c["rx_bad_crc"] + c["rx_bad_data"]), 0, 0, 0, 0)


def _extended_sys_state(fc, mav, t_ms):
    mav.extended_sys_state_send(mavlink.MAV_VTOL_STATE_UNDEFINED, landed_state(fc))


def _battery_status(fc, mav, t_ms):
    b = fc.battery
    cell_mv = int(b.voltage_v * 1000 / b.cells)
    voltages = [cell_mv] * b.cells + [65535] * (10 - b.cells)
    mav.battery_status_send(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 2500, voltages,
                            int(b.current_a * 100), int(b.consumed_mah), int(b.consumed_mah * 3.6 * b.nominal_v / 100),
                            int(b.remaining_pct))


def ned_frd_lists(R_wi, omega_i):
    """z-up/FLU attitude and rates (arrays or nested lists) → R_ned_frd (nested lists) and FRD rates:
    frames' T R B written out
    (rows 0↔1 swapped, row 2 negated; columns 1, 2 negated), cheap enough for 50 Hz streams."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = R_wi.tolist() if hasattr(R_wi, "tolist") else R_wi
    w0, w1, w2 = omega_i.tolist() if hasattr(omega_i, "tolist") else omega_i
    return [[a10, -a11, -a12], [a00, -a01, -a02], [-a20, a21, a22]], (w0, -w1, -w2)


# Rotation (nested lists) → unit quaternion (w, x, y, z), w ≥ 0: the one float version (frames.rot_to_quat's twin).
quat_from_rot_lists = _wire_rot_to_quat


def _attitude(fc, mav, t_ms):
    R, w = ned_frd_lists(fc._R_est_l, fc._w_est_l)
    pitch = math.asin(max(-1.0, min(1.0, -R[2][0])))              # frames.euler_zyx, on lists
    roll, yaw = math.atan2(R[2][1], R[2][2]), math.atan2(R[1][0], R[0][0])
    mav.attitude_send(t_ms, roll, pitch, yaw, w[0], w[1], w[2])


def _attitude_quaternion(fc, mav, t_ms):
    R, w = ned_frd_lists(fc._R_est_l, fc._w_est_l)
    q = quat_from_rot_lists(R)
    mav.attitude_quaternion_send(t_ms, q[0], q[1], q[2], q[3], w[0], w[1], w[2])


def _highres_imu(fc, mav, t_ms):
    # Specific force of a body at rest (the FC is handed attitude and rates, not accelerations):
    # f = −g expressed in FRD, i.e. R_ned_frdᵀ (0, 0, −g).
    R = rot_enu_flu_to_ned_frd(fc.R_wi_est)
    f = R.T @ np.array([0.0, 0.0, -GRAVITY_MPS2])
    w = vec_flu_to_frd(fc.omega_i_est)
    updated = 0b111111  # x/y/z acc, x/y/z gyro
    mav.highres_imu_send(t_ms * 1000, float(f[0]), float(f[1]), float(f[2]), float(w[0]), float(w[1]), float(w[2]),
                         0.0, 0.0, 0.0, 1013.25, 0.0, 0.0, 25.0, updated)


def _servo_output_raw(fc, mav, t_ms):
    pwm = [int(v) for v in fc.motor_pwm()]
    aux1 = int(fc.servo_pwm()) if fc.has_servo else 0
    mav.servo_output_raw_send(t_ms * 1000 & 0xFFFFFFFF, 0, *pwm, 0, 0, 0, 0, aux1)


def _autopilot_version(fc, mav, t_ms):
    uid = 0x46444D0000000000 | fc.sysid          # "FDM" + sysid: stable per module
    mav.autopilot_version_send(CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x26AC, 0x0011, uid)


_SENDERS = {
    HEARTBEAT: _heartbeat, SYS_STATUS: _sys_status, EXTENDED_SYS_STATE: _extended_sys_state,
    BATTERY_STATUS: _battery_status, ATTITUDE: _attitude, ATTITUDE_QUATERNION: _attitude_quaternion,
    HIGHRES_IMU: _highres_imu, SERVO_OUTPUT_RAW: _servo_output_raw, AUTOPILOT_VERSION: _autopilot_version,
}
STREAMABLE = frozenset(_SENDERS)


class Battery:
    """A 3S LiPo pack of one module (chosen: 450 mAh class), drained by the rotor thrust.

    current = 0.5 A (avionics) + 1.8 A per N of module thrust (1204-class motors at ≈ 3 g/W);
    voltage = cells · (4.2 − 0.7 · used fraction) − current · 0.05 Ω.
    """

    def __init__(self, cells: int = 3, capacity_mah: float = 450.0):
        self.cells, self.capacity_mah = int(cells), float(capacity_mah)
        self.nominal_v = 3.7 * self.cells
        self.consumed_mah = 0.0
        self.current_a = 0.5

    def step(self, module_thrust_n: float, dt_s: float) -> None:
        if math.isfinite(module_thrust_n) and dt_s > 0:
            self.current_a = 0.5 + 1.8 * max(0.0, module_thrust_n)
            self.consumed_mah += self.current_a * dt_s / 3.6

    @property
    def remaining_pct(self) -> float:
        return max(0.0, 100.0 * (1.0 - self.consumed_mah / self.capacity_mah))

    @property
    def voltage_v(self) -> float:
        used = min(1.0, self.consumed_mah / self.capacity_mah)
        return self.cells * (4.2 - 0.7 * used) - self.current_a * 0.05
