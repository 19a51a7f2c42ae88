"""The serial link budget (famdq_link/link/link_budget.py) against the frame sizes counted by hand."""

from dataclasses import replace

import pytest

from famdq_link.flight_config import load_flight_config
from famdq_link.link.link_budget import MAX_USE, serial_budget_problem, uplink_bytes_per_s

RATES = load_flight_config().rates          # 200 Hz setpoints, 30 Hz odometry, 50 Hz servo


def test_the_default_stream_in_bytes_counted_by_hand():
    assert (RATES.setpoint_hz, RATES.odometry_hz, RATES.servo_hz) == (200.0, 30.0, 50.0)
    # MAVLink 2 frame = 10 header + payload + 2 CRC: SET_ATTITUDE_TARGET 39, FAMDQ_MODULE_FF 34, ODOMETRY 233,
    # COMMAND_LONG 33, HEARTBEAT 9, TIMESYNC 16 bytes of payload
    common = 200 * ((12 + 39) + (12 + 34)) + 30 * (12 + 233) + (12 + 9) + (12 + 16)
    assert uplink_bytes_per_s(RATES, 2, signed=False) == pytest.approx(common)
    assert uplink_bytes_per_s(RATES, 1, signed=False) == pytest.approx(common + 50 * (12 + 33))
    frames_1 = 200 * 2 + 30 + 50 + 2
    assert uplink_bytes_per_s(RATES, 1, signed=True) == pytest.approx(common + 50 * 45 + 13 * frames_1)


@pytest.mark.parametrize("baud, fits", [(57600, False), (115200, False), (230400, False), (460800, True),
                                        (921600, True)])
def test_which_serial_rates_carry_the_default_stream(baud, fits):
    assert (serial_budget_problem(baud, RATES, 1, signed=False) is None) == fits


def test_the_limit_is_max_use_of_the_byte_rate():
    need = uplink_bytes_per_s(RATES, 1, signed=False)
    just_enough = need / MAX_USE * 10.0          # baud at which the stream is exactly MAX_USE of baud / 10
    assert serial_budget_problem(int(just_enough) + 1, RATES, 1, False) is None
    assert serial_budget_problem(int(just_enough) - 1, RATES, 1, False) is not None
    slow = replace(RATES, controller_hz=20.0, setpoint_hz=20.0, odometry_hz=20.0, servo_hz=20.0)
    assert serial_budget_problem(115200, slow, 1, False) is None
    text = serial_budget_problem(57600, RATES, 1, True)
    assert "rates.setpoint_hz = 200 Hz" in text and "servo at 50 Hz" in text and "signed" in text
