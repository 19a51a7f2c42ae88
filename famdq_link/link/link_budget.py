"""Does the companion → module stream fit a serial link? (the `famdq fly` start-up check)

A serial radio carries baud / 10 bytes a second (8N1). What the central controller sends each module
is fixed by the config's rates: SET_ATTITUDE_TARGET + FAMDQ_MODULE_FF at rates.setpoint_hz, ODOMETRY at
rates.odometry_hz, module-1's servo command (COMMAND_LONG) at up to rates.servo_hz, a HEARTBEAT and a
TIMESYNC each second. A stream larger than the link does not fail loudly: the serial buffer fills and
every setpoint arrives later than the one before — so `famdq fly` refuses to start instead.

Frame sizes are MAVLink 2's upper bound (10-byte header, the whole payload, 2-byte CRC, 13 more when
signed); pymavlink trims trailing zero bytes, so the real stream is a little smaller. Pure: no I/O.
"""

from __future__ import annotations

from famdq_link.mavlink import famdq as dialect

MAX_USE = 0.8        # chosen: the share of the serial byte rate the uplink may take (headroom for retries)

_HEADER_CRC = dialect.HEADER_LEN_V2 + 2


def frame_bytes(message_class, signed: bool) -> int:
    """Upper bound of one MAVLink 2 frame of this message class on the wire, bytes."""
    return _HEADER_CRC + message_class.unpacker.size + (dialect.MAVLINK_SIGNATURE_BLOCK_LEN if signed else 0)


def uplink_bytes_per_s(rates, module_index: int, signed: bool) -> float:
    """What the central controller sends module `module_index` (1 or 2) at these RatesConfig rates, B/s."""
    d = dialect
    per_setpoint = frame_bytes(d.MAVLink_set_attitude_target_message, signed) \
        + frame_bytes(d.MAVLink_famdq_module_ff_message, signed)
    total = rates.setpoint_hz * per_setpoint + rates.odometry_hz * frame_bytes(d.MAVLink_odometry_message, signed)
    if module_index == 1:                    # the servo is on module-1's auxiliary output
        total += rates.servo_hz * frame_bytes(d.MAVLink_command_long_message, signed)
    total += frame_bytes(d.MAVLink_heartbeat_message, signed) + frame_bytes(d.MAVLink_timesync_message, signed)
    return total


def serial_budget_problem(baud: int, rates, module_index: int, signed: bool) -> str | None:
    """None when module `module_index`'s uplink fits MAX_USE of a `baud` serial link; else the reason."""
    capacity = baud / 10.0
    need = uplink_bytes_per_s(rates, module_index, signed)
    if need <= MAX_USE * capacity:
        return None
    return (f"{baud} baud carries {capacity / 1000:.1f} kB/s; module{module_index}'s stream needs ≈ "
            f"{need / 1000:.1f} kB/s (setpoints at rates.setpoint_hz = {rates.setpoint_hz:g} Hz, odometry at "
            f"{rates.odometry_hz:g} Hz{', servo at %g Hz' % rates.servo_hz if module_index == 1 else ''}"
            f"{', signed' if signed else ''}), more than {MAX_USE:.0%} of it: raise the radio's serial rate "
            f"(921600 with SER_TEL1_BAUD, firmware_params/) or lower the rates")
