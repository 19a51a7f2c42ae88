"""COMMAND_LONG / COMMAND_INT handling of the emulated PX4 module FC.

Owner: H3. Every command gets exactly one COMMAND_ACK addressed to its sender (MAVLink 2
target fields); a refusal also gets a STATUSTEXT with the reason (PX4 style "... denied: ...").
Supported (PX4 semantics):
  176 DO_SET_MODE (param1 base mode with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 main, param3 sub)
  400 COMPONENT_ARM_DISARM (param1 1/0, param2 21196 = force)
  21  NAV_LAND → AUTO.LAND
  511 SET_MESSAGE_INTERVAL (param1 msg id, param2 µs: −1 off, 0 default), 510 GET_MESSAGE_INTERVAL → MESSAGE_INTERVAL
  512 REQUEST_MESSAGE (param1 msg id), 520 REQUEST_AUTOPILOT_CAPABILITIES → AUTOPILOT_VERSION
  183 DO_SET_SERVO (param1 instance 9 = AUX1, param2 PWM µs), 187 DO_SET_ACTUATOR (param1 ∈ [−1, 1], NaN = no change)
Anything else: UNSUPPORTED, counted as rx_unknown_cmd.
"""

from __future__ import annotations

import math

from famdq_link.mavlink import famdq as mavlink
from famdq_sitl import fc_telemetry as tm
from famdq_sitl.fc_modes import ACCEPTED, DENIED, FORCE_MAGIC, UNSUPPORTED, AutoSub, Main

SERVO_INSTANCE_AUX1 = 9


def handle_command(fc, msg, now: float) -> None:
    """Handle one COMMAND_LONG or COMMAND_INT addressed to fc (target already checked)."""
    if msg.get_type() == "COMMAND_INT":
        params = [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), float(msg.z)]
    else:
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
    cmd = int(msg.command)
    handler = _HANDLERS.get(cmd)
    if handler is None:
        fc.counters_raw["rx_unknown_cmd"] += 1
        result, reason = UNSUPPORTED, ""
    else:
        result, reason = handler(fc, params, now)
    if reason:
        fc.statustext(4 if result != ACCEPTED else 6, reason)
    fc.mav.command_ack_send(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
    fc.tx_count += 1


def _finite(*vals) -> bool:
    return all(math.isfinite(v) for v in vals)


def _set_mode(fc, p, now):
    if not _finite(p[0], p[1], p[2]):
        return DENIED, "Mode change denied: non-finite parameters"
    if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return DENIED, "Mode change denied: only PX4 custom modes (param1 with the custom-mode flag)"
    result, reason = fc.commander.request_mode(int(p[1]), int(p[2]), now)
    return result, reason


def _arm(fc, p, now):
    if not _finite(p[0], p[1]) or p[0] not in (0.0, 1.0):
        return DENIED, f"Arming denied: param1 must be 1 (arm) or 0 (disarm), got {p[0]}"
    return fc.commander.request_arm(p[0] == 1.0, int(p[1]) == FORCE_MAGIC, now, fc.sp_thrust_norm,
                                    maybe_landed=fc.maybe_landed)


def _land(fc, p, now):
    return fc.commander.request_mode(Main.AUTO, AutoSub.LAND, now)


def _set_interval(fc, p, now):
    if not _finite(p[0], p[1]):
        return DENIED, "SET_MESSAGE_INTERVAL denied: non-finite parameters"
    mid, iv = int(p[0]), p[1]
    if mid not in tm.STREAMABLE or mid == tm.AUTOPILOT_VERSION:
        return DENIED, f"SET_MESSAGE_INTERVAL denied: message {mid} is not streamed by this module"
    if iv < -1:
        return DENIED, f"SET_MESSAGE_INTERVAL denied: interval {iv} µs"
    fc.streams.set_interval_us(mid, iv)
    return ACCEPTED, ""


def _get_interval(fc, p, now):
    if not _finite(p[0]):
        return DENIED, "GET_MESSAGE_INTERVAL denied: non-finite message id"
    mid = int(p[0])
    iv = fc.streams.interval_us(mid) if mid in tm.STREAMABLE else 0       # 0 = not available
    fc.mav.message_interval_send(mid, iv)
    fc.tx_count += 1
    return ACCEPTED, ""


def _request_message(fc, p, now):
    if not _finite(p[0]):
        return DENIED, "REQUEST_MESSAGE denied: non-finite message id"
    mid = int(p[0])
    if mid == mavlink.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
        return _get_interval(fc, [p[1]] + p[1:], now)
    if not tm.send(fc, mid):
        return UNSUPPORTED, ""
    return ACCEPTED, ""


def _capabilities(fc, p, now):
    tm.send(fc, tm.AUTOPILOT_VERSION)
    return ACCEPTED, ""


def _set_servo(fc, p, now):
    if not fc.has_servo:
        return DENIED, "DO_SET_SERVO denied: this module has no servo output"
    if not _finite(p[0], p[1]):
        return DENIED, "DO_SET_SERVO denied: non-finite parameters"
    if int(p[0]) != SERVO_INSTANCE_AUX1:
        return DENIED, f"DO_SET_SERVO denied: output {int(p[0])} is not the EE servo (AUX1 = 9)"
    lo, hi = fc.params.get("PWM_AUX_MIN1", 1000), fc.params.get("PWM_AUX_MAX1", 2000)
    if not lo <= p[1] <= hi:
        return DENIED, f"DO_SET_SERVO denied: PWM {p[1]:.0f} outside {lo}-{hi} us"
    fc.set_servo_normalized((p[1] - 0.5 * (lo + hi)) / (0.5 * (hi - lo)))
    return ACCEPTED, ""


def _set_actuator(fc, p, now):
    if not fc.has_servo:
        return DENIED, "DO_SET_ACTUATOR denied: this module has no servo output"
    index = p[6]
    if not _finite(index) or int(index) != 0:
        return DENIED, f"DO_SET_ACTUATOR denied: only actuator set 1 (param7 = 0) exists, got {index}"
    v = p[0]
    if math.isnan(v):
        return ACCEPTED, ""                 # NaN: leave this actuator as it is (MAVLink spec)
    if not -1.0 <= v <= 1.0:
        return DENIED, f"DO_SET_ACTUATOR denied: {v} outside [-1, 1]"
    fc.set_servo_normalized(v)
    return ACCEPTED, ""


_HANDLERS = {
    mavlink.MAV_CMD_DO_SET_MODE: _set_mode,
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: _arm,
    mavlink.MAV_CMD_NAV_LAND: _land,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: _set_interval,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: _get_interval,
    mavlink.MAV_CMD_REQUEST_MESSAGE: _request_message,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _capabilities,
    mavlink.MAV_CMD_DO_SET_SERVO: _set_servo,
    mavlink.MAV_CMD_DO_SET_ACTUATOR: _set_actuator,
}
