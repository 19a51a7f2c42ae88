"""ModuleLink's link configuration against the emulated PX4 FC over an in-memory link (SimClock):
unused streams switched off with SET_MESSAGE_INTERVAL, the servo command written only when needed."""

import os

os.environ["MAVLINK20"] = "1"

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from famdq_link.clock import SimClock  # noqa: E402
from famdq_link.link import ModuleLink  # noqa: E402
from famdq_link.link.module_link import SERVO_DEADBAND, SERVO_KEEPALIVE_S, UNUSED_STREAMS  # noqa: E402
from famdq_link.mavlink import famdq as mavlink  # noqa: E402
from famdq_link.vehicle import load_vehicle  # noqa: E402
from famdq_sitl.linkemu import LinkSpec, MemoryLink  # noqa: E402
from famdq_sitl.module_fc import ModuleFC  # noqa: E402


class Rig:
    """Module-1's FC and our link; `run(s)` steps both at 250 Hz and counts what the FC received."""

    def __init__(self, tmp_path, spec=LinkSpec(latency_s=0.01), streams_off=UNUSED_STREAMS, spec_up=None):
        self.clock = SimClock()
        self.vehicle = load_vehicle()
        central, fc_end = MemoryLink(self.clock, spec_up or spec, spec, seed=1, name="m1")   # up: ours → the FC
        self.fc = ModuleFC(1, self.vehicle, fc_end, self.clock, state_dir=tmp_path / "fc", imu_noise=False)
        self.link = ModuleLink(central, target_system=1, clock=self.clock, servo_range_rad=self.vehicle.servo.range_rad,
                               streams_off=streams_off)
        self.rx = {}                                    # FC side: message type → count
        self.tx = {}                                    # our side: message type → count
        handle = self.fc._handle

        def counting(msg, now):
            self.rx[msg.get_type()] = self.rx.get(msg.get_type(), 0) + 1
            handle(msg, now)
        self.fc._handle = counting
        link_handle = self.link._handle

        def counting_link(msg, t_s):
            self.tx[msg.get_type()] = self.tx.get(msg.get_type(), 0) + 1
            link_handle(msg, t_s)
        self.link._handle = counting_link

    def run(self, seconds, servo=None, every=5):
        for k in range(int(round(seconds / 0.004))):
            self.fc.service()
            self.fc.control_step(np.eye(3), np.zeros(3), 0.004)
            if k % every == 0:
                self.link.poll()
                if servo is not None:
                    self.link.send_servo(servo(self.clock.now_s()))
            self.clock.advance(0.004)

    def close(self):
        self.fc.close()
        self.link.close()


@pytest.fixture
def rig(tmp_path):
    r = Rig(tmp_path)
    yield r
    r.close()


def test_unused_streams_are_switched_off_and_attitude_quaternion_stays(rig):
    rig.run(1.0)
    for mid in UNUSED_STREAMS:
        assert rig.fc.streams.intervals[mid] is None            # the FC accepted SET_MESSAGE_INTERVAL(−1)
    assert rig.link.counters["stream_off_ack_ok"] == len(UNUSED_STREAMS)
    assert rig.link.counters.get("ack_unexpected", 0) == 0
    before = dict(rig.tx)
    rig.run(2.0)
    assert rig.tx.get("ATTITUDE", 0) == before.get("ATTITUDE", 0)       # nothing more of them
    assert rig.tx.get("HIGHRES_IMU", 0) == before.get("HIGHRES_IMU", 0)
    assert rig.tx["ATTITUDE_QUATERNION"] - before["ATTITUDE_QUATERNION"] == pytest.approx(100, abs=2)   # 50 Hz
    assert rig.link.attitude is not None
    assert rig.link.counters["stream_off_requested"] == len(UNUSED_STREAMS)   # asked once each


def test_stream_request_lost_is_asked_again(tmp_path):
    r = Rig(tmp_path, spec_up=LinkSpec(latency_s=0.01, outages=((0.0, 0.5),)))  # our first requests are lost
    try:
        r.run(3.0)
        assert all(r.fc.streams.intervals[mid] is None for mid in UNUSED_STREAMS)
        assert r.link.counters["stream_off_requested"] > len(UNUSED_STREAMS)
    finally:
        r.close()


def test_streams_kept_when_asked_to(tmp_path):
    r = Rig(tmp_path, streams_off=())
    try:
        r.run(1.0)
        assert r.tx["ATTITUDE"] == pytest.approx(50, abs=2) and "COMMAND_LONG" not in r.rx
    finally:
        r.close()


def test_servo_written_on_change_with_keepalive(rig):
    R = rig.vehicle.servo.range_rad
    rig.run(3.5, servo=lambda t: 0.3)                          # the same value at 50 Hz for 3.5 s
    assert rig.fc.servo_target_rad == pytest.approx(0.3, abs=1e-6)
    servo_sent = rig.rx["COMMAND_LONG"] - len(UNUSED_STREAMS)  # the others were the stream requests
    assert servo_sent == 1 + int(3.5 / SERVO_KEEPALIVE_S)      # the first, then a keep-alive a second
    assert rig.link.counters["servo_ack_ok"] == servo_sent
    assert rig.link.counters["servo_unchanged"] == 175 - servo_sent
    n = rig.rx["COMMAND_LONG"]
    rig.run(0.1, servo=lambda t: 0.3 + 0.4 * SERVO_DEADBAND * R)   # within the deadband: nothing new
    assert rig.rx["COMMAND_LONG"] == n
    rig.run(0.1, servo=lambda t: 0.3 + 1.5 * SERVO_DEADBAND * R)   # beyond: at once
    assert rig.rx["COMMAND_LONG"] == n + 1
    assert rig.fc.servo_target_rad == pytest.approx(0.3 + 1.5 * SERVO_DEADBAND * R, abs=1e-6)
    rig.run(1.0, servo=lambda t: 0.5 * np.sin(2 * t))          # moving: follows (error ≤ the deadband)
    assert abs(rig.fc.servo_target_rad - 0.5 * np.sin(2 * (rig.clock.now_s() - 0.03))) < 2 * SERVO_DEADBAND * R + 0.02


def test_servo_lost_is_resent_until_acked(tmp_path):
    r = Rig(tmp_path, spec_up=LinkSpec(latency_s=0.01, outages=((0.0, 0.3),)))
    try:
        r.run(1.0, servo=lambda t: -0.5)
        assert r.fc.servo_target_rad == pytest.approx(-0.5, abs=1e-6)   # got there after the outage
        assert r.link.counters["servo_ack_ok"] >= 1
        sent = r.link.stats.counters.get("servo_unchanged", 0)
        assert sent < 50                                           # resent every 0.1 s while unanswered
    finally:
        r.close()
