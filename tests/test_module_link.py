"""ModuleLink against a small pymavlink peer standing in for a module FC, over real loopback UDP.

The link is handed a SimClock (its timers: heartbeat, retries, TIMESYNC), the bytes cross real sockets.
Checks: heartbeats both ways; setpoints arrive with the right NED quaternion, thrust, rates and feed-forward;
commands get ACKs / refusals with reasons, retries on lost ACKs; foreign sysid and NaN telemetry ignored and
counted; TIMESYNC RTT measured; loss from seq gaps; garbage bytes counted; signing drops unsigned input.
"""

import math
import os
import socket
import struct
import time

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from famdq_link import frames  # noqa: E402
from famdq_link.clock import SimClock  # noqa: E402
from famdq_link.link import ModuleLink  # noqa: E402
from famdq_link.mavlink import local_port, open_connection  # noqa: E402
from famdq_link.state import ModuleSetpoint  # noqa: E402

m = mavutil.mavlink
OFFBOARD = 6 << 16
AUTO_LAND = (4 << 16) | (6 << 24)


class Peer:
    """A minimal module FC: heartbeats on demand, records what it receives, answers by policy."""

    def __init__(self, port, sysid=1, signing_key=None):
        self.m = open_connection(f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=1,
                                 signing_key=signing_key)
        self.received = []
        self.custom_mode, self.armed = 0, False
        self.command_policy = None        # callable(msg) -> None; default: no answer
        self.timesync_reply = False

    def heartbeat(self):
        base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self.m.mav.heartbeat_send(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, base, self.custom_mode,
                                  m.MAV_STATE_ACTIVE)

    def service(self):
        for _ in range(1000):
            msg = self.m.recv_msg()
            if msg is None:
                return
            if msg.get_type() == "BAD_DATA":
                continue
            self.received.append(msg)
            if msg.get_type() == "COMMAND_LONG" and self.command_policy:
                self.command_policy(msg)
            if msg.get_type() == "TIMESYNC" and msg.tc1 == 0 and self.timesync_reply:
                self.m.mav.timesync_send(123456789, msg.ts1)

    def of_type(self, mtype):
        return [x for x in self.received if x.get_type() == mtype]

    def ack(self, msg, result):
        self.m.mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def close(self):
        self.m.close()


def pump(link, peers, until, timeout_s=5.0):
    """Poll both sides until `until()` holds (bounded in wall time)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        link.poll()
        for p in peers:
            p.service()
        if until():
            return True
        time.sleep(0.0005)
    return False


@pytest.fixture
def rig():
    clock = SimClock(10.0)
    link = ModuleLink("udpin:127.0.0.1:0", target_system=1, clock=clock, name="module1")
    port = local_port(link.conn)
    peer = Peer(port)
    peer.heartbeat()
    assert pump(link, [peer], lambda: link.heartbeat is not None)
    yield clock, link, peer, port
    peer.close()
    link.close()


def test_heartbeats_both_ways_and_mode_decoding(rig):
    clock, link, peer, _ = rig
    assert link.heartbeat.mode_name == "MODE_0" and not link.armed
    clock.advance(1.0)                                           # our 1 Hz heartbeat is due
    assert pump(link, [peer], lambda: peer.of_type("HEARTBEAT"))
    hb = peer.of_type("HEARTBEAT")[0]
    assert hb.type == m.MAV_TYPE_ONBOARD_CONTROLLER
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (245, 191)
    peer.custom_mode, peer.armed = OFFBOARD, True
    peer.heartbeat()
    assert pump(link, [peer], lambda: link.armed)
    assert link.mode_name == "OFFBOARD" and link.in_offboard
    peer.custom_mode = AUTO_LAND
    peer.heartbeat()
    assert pump(link, [peer], lambda: link.mode_name == "AUTO.LAND")
    clock.advance(0.25)
    assert link.since_heartbeat_s() == pytest.approx(0.25)


@pytest.mark.parametrize("R_wi_d, q_ned_expected", [
    (frames.rot_z(math.pi / 2), [1.0, 0.0, 0.0, 0.0]),                     # nose north in ENU = NED yaw 0
    (np.eye(3), [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]),  # nose east = NED yaw +90°
    (frames.rot_z(0.4) @ frames.rot_y(0.3) @ frames.rot_x(-0.2), None),
])
def test_setpoint_arrives_as_ned_quaternion_thrust_rates_and_feedforward(rig, R_wi_d, q_ned_expected):
    clock, link, peer, _ = rig
    sp = ModuleSetpoint(R_wi_d=R_wi_d, thrust_n=2.0, thrust_norm=0.4, omega_d_i=np.array([0.1, 0.2, 0.3]),
                        tau_ff_nm=0.05, z_c_w=R_wi_d[:, 2])
    assert link.send_setpoint(sp)
    assert pump(link, [peer], lambda: peer.of_type("SET_ATTITUDE_TARGET") and peer.of_type("FAMDQ_MODULE_FF"))
    sat = peer.of_type("SET_ATTITUDE_TARGET")[0]
    assert (sat.target_system, sat.target_component, sat.type_mask) == (1, 1, 0)
    q = np.array(sat.q)
    if q_ned_expected is not None:
        assert abs(abs(np.dot(q, q_ned_expected)) - 1.0) < 1e-6
    # Independent check: every body vector maps the same way in both conventions.
    R_ned_frd = frames.quat_to_rot(q)
    for b_flu in np.eye(3):
        assert np.allclose(R_ned_frd @ frames.vec_flu_to_frd(b_flu), frames.vec_enu_to_ned(R_wi_d @ b_flu), atol=1e-6)
    assert sat.thrust == pytest.approx(0.4, abs=1e-6)
    assert [sat.body_roll_rate, sat.body_pitch_rate, sat.body_yaw_rate] == pytest.approx([0.1, -0.2, -0.3], abs=1e-6)
    ff = peer.of_type("FAMDQ_MODULE_FF")[0]
    assert (ff.target_system, ff.target_component) == (1, 1)
    assert ff.tau_ff_nm == pytest.approx(0.05, abs=1e-7)
    assert np.allclose(ff.z_c_ned, frames.vec_enu_to_ned(R_wi_d[:, 2]), atol=1e-6)
    # y_b = z_c × x_i, which for z_c = z_i is the module's own y axis
    assert np.allclose(ff.tau_axis_ned, frames.vec_enu_to_ned(R_wi_d[:, 1]), atol=1e-6)


def test_nonfinite_setpoint_is_refused_and_counted(rig):
    _, link, peer, _ = rig
    sp = ModuleSetpoint(R_wi_d=np.eye(3), thrust_n=math.nan, thrust_norm=math.nan)
    assert not link.send_setpoint(sp)
    assert not link.send_servo(math.inf)
    assert not link.send_setpoint(ModuleSetpoint(R_wi_d=np.eye(4), thrust_n=1.0, thrust_norm=0.2))
    assert not link.send_setpoint(ModuleSetpoint(R_wi_d=np.eye(3), thrust_n=1.0, thrust_norm=0.2, z_c_w=[0, 1]))
    assert link.counters["setpoint_nonfinite"] == 1 and link.counters["servo_nonfinite"] == 1
    assert link.counters["setpoint_malformed"] == 2
    pump(link, [peer], lambda: False, timeout_s=0.1)
    assert not peer.of_type("SET_ATTITUDE_TARGET")



def test_setpoint_from_floats_is_sent_as_the_same_frames_as_from_arrays(rig):
    """The controller's setpoints carry floats (ModuleSetpoint.from_floats): the link encodes those
    without the ndarray and sends exactly what the array form sends; non-finite floats are refused."""
    _, link, peer, _ = rig
    R = frames.rot_z(0.4) @ frames.rot_y(0.3) @ frames.rot_x(-0.2)
    z_c = R[:, 2] * 1.01
    sp_a = ModuleSetpoint(R_wi_d=R, thrust_n=2.0, thrust_norm=0.4, omega_d_i=np.array([0.1, 0.2, 0.3]),
                          tau_ff_nm=0.05, z_c_w=z_c)
    sp_f = ModuleSetpoint.from_floats(tuple(tuple(r) for r in R.tolist()), 2.0, 0.4, 0.05, tuple(z_c.tolist()),
                                      (0.1, 0.2, 0.3))
    assert link.send_setpoint(sp_a) and link.send_setpoint(sp_f)
    assert pump(link, [peer], lambda: len(peer.of_type("SET_ATTITUDE_TARGET")) == 2
                and len(peer.of_type("FAMDQ_MODULE_FF")) == 2)
    for mtype in ("SET_ATTITUDE_TARGET", "FAMDQ_MODULE_FF"):
        a, f = (x.to_dict() for x in peer.of_type(mtype))
        a.pop("time_boot_ms", None), f.pop("time_boot_ms", None)
        assert a == f
    bad = ModuleSetpoint.from_floats(((1.0, 0.0, 0.0), (0.0, math.nan, 0.0), (0.0, 0.0, 1.0)), 2.0, 0.4, 0.0,
                                     (0.0, 0.0, 1.0))
    assert not link.send_setpoint(bad)
    assert link.counters["setpoint_nonfinite"] == 1

def test_servo_and_odometry_encoding(rig):
    _, link, peer, _ = rig
    assert link.send_servo(-1.047)                              # half of the ±2.094 rad range
    yaw = 0.3
    q_wb = frames.rot_to_quat(frames.rot_z(yaw))
    assert link.send_odometry([1.0, 2.0, 3.0], q_wb, [0.5, 0.0, 0.0], t_s=12.5)
    assert pump(link, [peer], lambda: peer.of_type("COMMAND_LONG") and peer.of_type("ODOMETRY"))
    cmd = peer.of_type("COMMAND_LONG")[0]
    assert cmd.command == m.MAV_CMD_DO_SET_ACTUATOR and cmd.param1 == pytest.approx(-0.5, abs=1e-6)
    assert math.isnan(cmd.param2) and cmd.param7 == 0
    odo = peer.of_type("ODOMETRY")[0]
    assert (odo.frame_id, odo.child_frame_id, odo.estimator_type) == (
        m.MAV_FRAME_LOCAL_NED, m.MAV_FRAME_BODY_FRD, m.MAV_ESTIMATOR_TYPE_VISION)
    assert [odo.x, odo.y, odo.z] == pytest.approx([2.0, 1.0, -3.0])
    assert odo.time_usec == 12_500_000
    # ENU yaw 0.3 from east = NED yaw (π/2 − 0.3) from north
    roll, pitch, yaw_ned = frames.euler_zyx(frames.quat_to_rot(odo.q))
    assert yaw_ned == pytest.approx(math.pi / 2 - yaw, abs=1e-6)
    # velocity in the body FRD frame: 0.5 m/s east, body yawed 0.3 rad left of east
    assert [odo.vx, odo.vy, odo.vz] == pytest.approx([0.5 * math.cos(yaw), 0.5 * math.sin(yaw), 0.0], abs=1e-6)


def test_arm_accepted_then_confirmed_by_heartbeat(rig):
    _, link, peer, _ = rig

    def policy(msg):
        if msg.command == m.MAV_CMD_COMPONENT_ARM_DISARM:
            peer.ack(msg, m.MAV_RESULT_ACCEPTED)
            peer.armed = msg.param1 == 1
            peer.heartbeat()
    peer.command_policy = policy
    res = link.request_arm()
    assert not res.done
    assert pump(link, [peer], lambda: res.done)
    assert res.ok and res.tries == 1 and res.ack_name == "ACCEPTED"
    cmd = peer.of_type("COMMAND_LONG")[0]
    assert (cmd.target_system, cmd.target_component, cmd.param1, cmd.param2) == (1, 1, 1, 0)
    res2 = link.request_disarm(force=True)
    assert pump(link, [peer], lambda: res2.done) and res2.ok and not link.armed
    assert peer.of_type("COMMAND_LONG")[-1].param2 == 21196


def test_stale_heartbeat_never_confirms_a_command(rig):
    """The heartbeat showing 'disarmed' from before the request must not pass for the disarm's effect."""
    clock, link, peer, _ = rig
    assert not link.armed
    res = link.request_disarm(force=True)
    assert pump(link, [peer], lambda: peer.of_type("COMMAND_LONG"))     # it was really sent
    assert not res.done
    for _ in range(3):
        clock.advance(0.5)
        pump(link, [peer], lambda: False, timeout_s=0.03)
    assert res.status == "timeout" and len(peer.of_type("COMMAND_LONG")) == 3
    res = link.request_disarm(force=True)
    peer.heartbeat()                                                    # a new heartbeat: disarmed
    assert pump(link, [peer], lambda: res.done) and res.ok and "no ACK" in res.reason


def test_refusal_carries_result_name_and_statustext(rig):
    _, link, peer, _ = rig

    def policy(msg):
        peer.m.mav.statustext_send(m.MAV_SEVERITY_CRITICAL, b"Offboard denied: no setpoint stream")
        peer.ack(msg, m.MAV_RESULT_DENIED)
    peer.command_policy = policy
    res = link.request_offboard()
    assert pump(link, [peer], lambda: res.done)
    assert res.status == "refused"
    assert res.reason == "DENIED: Offboard denied: no setpoint stream"
    cmd = peer.of_type("COMMAND_LONG")[0]
    assert (cmd.command, cmd.param1, cmd.param2) == (m.MAV_CMD_DO_SET_MODE, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6)
    assert any("Offboard denied" in e.text for e in link.events)


def test_chunked_statustext_is_reassembled(rig):
    _, link, peer, _ = rig
    text = "Arming denied: " + "x" * 60 + " end"
    chunks = [text[i:i + 50] for i in range(0, len(text), 50)]
    for seq, chunk in enumerate(chunks):
        peer.m.mav.statustext_send(m.MAV_SEVERITY_CRITICAL, chunk.encode(), 9, seq)
    assert pump(link, [peer], lambda: any(e.text == text for e in link.events))
    assert len(chunks) == 2 and not any(e.text == chunks[0] for e in link.events)


def test_retry_after_lost_ack_uses_confirmation_counter(rig):
    clock, link, peer, _ = rig

    def policy(msg):
        if msg.confirmation == 0:
            return                                            # the first ACK is "lost"
        peer.ack(msg, m.MAV_RESULT_ACCEPTED)
        peer.custom_mode = OFFBOARD
        peer.heartbeat()
    peer.command_policy = policy
    res = link.request_offboard()
    assert pump(link, [peer], lambda: peer.of_type("COMMAND_LONG"))
    pump(link, [peer], lambda: False, timeout_s=0.05)
    assert not res.done and res.tries == 1
    clock.advance(0.5)                                        # retry is due
    assert pump(link, [peer], lambda: res.done)
    assert res.ok and res.tries == 2
    assert [c.confirmation for c in peer.of_type("COMMAND_LONG")] == [0, 1]


def test_no_answer_times_out_after_three_tries(rig):
    clock, link, peer, _ = rig
    peer.armed = True                                         # (a disarmed module counts as landed)
    peer.heartbeat()
    assert pump(link, [peer], lambda: link.armed)
    res = link.request_land()
    for _ in range(4):
        pump(link, [peer], lambda: False, timeout_s=0.05)
        clock.advance(0.5)
    pump(link, [peer], lambda: res.done, timeout_s=1.0)
    assert res.status == "timeout" and res.tries == 3
    assert len(peer.of_type("COMMAND_LONG")) == 3


def test_foreign_sysid_and_nonfinite_telemetry_ignored_and_counted(rig):
    _, link, peer, port = rig
    intruder = Peer(port, sysid=7)
    try:
        intruder.custom_mode, intruder.armed = OFFBOARD, True
        intruder.heartbeat()
        intruder.m.mav.attitude_quaternion_send(0, 1, 0, 0, 0, 0, 0, 0)
        assert pump(link, [peer], lambda: link.counters.get("foreign", 0) >= 2)
        assert not link.armed and link.attitude is None
        # valid attitude: NED yaw 0 (nose north) = ENU rotation of +90° about z
        peer.m.mav.attitude_quaternion_send(100, 1, 0, 0, 0, 0.1, 0.2, 0.3)
        assert pump(link, [peer], lambda: link.attitude is not None)
        assert np.allclose(link.attitude.R_wi, frames.rot_z(math.pi / 2), atol=1e-6)
        assert link.attitude.omega_i == pytest.approx([0.1, -0.2, -0.3], abs=1e-6)
        peer.m.mav.attitude_quaternion_send(200, math.nan, 0, 0, 0, 0, 0, 0)
        peer.m.mav.attitude_quaternion_send(300, 1, 0, 0, 0, math.inf, 0, 0)
        peer.m.mav.attitude_quaternion_send(400, 0, 0, 0, 0, 0, 0, 0)
        assert pump(link, [peer], lambda: link.counters.get("nonfinite", 0) == 2
                    and link.counters.get("bad_value", 0) == 1)
        assert link.attitude.time_boot_ms == 100                 # the last good sample is kept
        assert link.counters.get("handler_error", 0) == 0
    finally:
        intruder.close()


def test_frames_the_link_must_not_act_on_are_counted_by_reason(rig):
    """From the right system but not for us or not asked for: another component's telemetry, an ACK for
    another system or for a command we never sent, a NaN parameter value, a TIMESYNC reply to no request;
    then a handler that raises. None changes the link's view; each has its counter; the link keeps working."""
    _, link, peer, port = rig
    camera = open_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=100)
    try:
        camera.mav.attitude_quaternion_send(0, 1, 0, 0, 0, 0, 0, 0)            # MAV_COMP_ID_CAMERA's attitude
        peer.m.mav.command_ack_send(m.MAV_CMD_COMPONENT_ARM_DISARM, m.MAV_RESULT_ACCEPTED, 0, 0, 77, 1)
        peer.m.mav.command_ack_send(m.MAV_CMD_DO_SET_MODE, m.MAV_RESULT_ACCEPTED, 0, 0, 0, 0)
        peer.m.mav.param_value_send(b"MPC_XY_P", math.nan, m.MAV_PARAM_TYPE_REAL32, 1, 0)
        peer.m.mav.timesync_send(5, 123456)
        want = {"other_component": 1, "not_for_us": 1, "ack_unexpected": 1, "nonfinite": 1, "timesync_unmatched": 1}
        assert pump(link, [peer], lambda: all(link.counters.get(k, 0) >= n for k, n in want.items())), link.counters
        assert link.attitude is None and not link.armed
        assert {k: link.counters.get(k, 0) for k in want} == want

        def broken(self, msg, t_s):
            raise RuntimeError("handler bug")
        link._HANDLERS = {**ModuleLink._HANDLERS, "SYS_STATUS": broken}       # this link only
        peer.m.mav.sys_status_send(0, 0, 0, 500, 12000, -1, -1, 0, 0, 0, 0, 0, 0)
        assert pump(link, [peer], lambda: link.counters.get("handler_error", 0) == 1)
        assert "SYS_STATUS: RuntimeError('handler bug')" in link.last_error
        peer.m.mav.attitude_quaternion_send(100, 1, 0, 0, 0, 0.1, 0.2, 0.3)   # still working
        assert pump(link, [peer], lambda: link.attitude is not None)
    finally:
        camera.close()


def test_timesync_rtt_measured_on_the_link_clock(rig):
    clock, link, peer, _ = rig
    peer.timesync_reply = True
    clock.advance(1.0)
    link.poll()                                               # sends the TIMESYNC request at t
    assert pump(link, [peer], lambda: False or peer.of_type("TIMESYNC"), timeout_s=5.0)
    clock.advance(0.042)                                      # the reply is read 42 ms later on our clock
    assert pump(link, [peer], lambda: link.stats.rtt_samples >= 1)
    assert link.stats.rtt_s == pytest.approx(0.042, abs=1e-9)


def test_timesync_request_from_the_fc_is_answered(rig):
    _, link, peer, _ = rig
    peer.m.mav.timesync_send(0, 777)
    assert pump(link, [peer], lambda: any(t.ts1 == 777 and t.tc1 != 0 for t in peer.of_type("TIMESYNC")))


def test_loss_from_sequence_gaps(rig):
    _, link, peer, _ = rig
    base_received = link.stats.received
    for k in range(10):
        if k in (3, 7):
            peer.m.mav.seq = (peer.m.mav.seq + 2) % 256          # two frames "lost" on the way, twice
        peer.m.mav.attitude_quaternion_send(k, 1, 0, 0, 0, 0, 0, 0)
    assert pump(link, [peer], lambda: link.stats.received - base_received == 10)
    assert link.stats.lost == 4
    assert link.stats.snapshot(link.clock.now_s()).loss_fraction == pytest.approx(4 / (link.stats.received + 4))


def test_garbage_bytes_counted_link_keeps_working(rig):
    _, link, peer, port = rig
    rng = np.random.default_rng(1)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for _ in range(20):
            s.sendto(rng.integers(0, 256, 60, dtype=np.uint8).tobytes(), ("127.0.0.1", port))
        # a frame with a corrupted CRC, then a truncated one directly before the peer's next real frame:
        # the truncated frame must not swallow it (UDP: frames never span datagrams)
        frame = peer.m.mav.attitude_quaternion_encode(1, 1, 0, 0, 0, 0, 0, 0).pack(peer.m.mav)
        bad = bytearray(frame)
        bad[-1] ^= 0xFF
        s.sendto(bytes(bad), ("127.0.0.1", port))
        s.sendto(frame[:10], ("127.0.0.1", port))
        peer.m.mav.attitude_quaternion_send(555, 1, 0, 0, 0, 0, 0, 0)
        assert pump(link, [peer], lambda: link.attitude is not None and link.attitude.time_boot_ms == 555)
        assert link.counters["bad_frame"] > 0 and link.counters["truncated"] >= 1
        # the garbage sender did not become a destination of what we send
        n_hb = len(peer.of_type("HEARTBEAT"))
        link.clock.advance(1.0)
        assert pump(link, [peer], lambda: len(peer.of_type("HEARTBEAT")) > n_hb)
        s.settimeout(0.2)
        with pytest.raises(socket.timeout):
            s.recv(4096)
    finally:
        s.close()
    assert link.counters.get("handler_error", 0) == 0


def _attitude_spy(monkeypatch):
    seen = []
    orig = ModuleLink._HANDLERS["ATTITUDE_QUATERNION"]

    def spy(self, msg, t_s):
        seen.append(msg.time_boot_ms)
        orig(self, msg, t_s)
    monkeypatch.setitem(ModuleLink._HANDLERS, "ATTITUDE_QUATERNION", spy)
    return seen


def _damaged_stream(mav):
    """Frames 1..5 where frame 1 is cut off, a fake 3-byte header precedes frame 3 and 40 bytes of
    garbage precede frame 4: everything but frame 1 must be found again."""
    good = [mav.attitude_quaternion_encode(k, 1, 0, 0, 0, 0, 0, 0).pack(mav) for k in range(1, 6)]
    return good[0][:12] + good[1] + bytes([0xFD, 9, 0]) + good[2] + bytes(range(40)) + good[3] + good[4]


def test_stream_resyncs_after_truncated_and_fake_frames(monkeypatch):
    """Serial radio (pseudo-terminal): a truncated frame must not swallow the real frames behind it."""
    from famdq_sitl.ptylink import PtyPair
    seen = _attitude_spy(monkeypatch)
    with PtyPair() as pty:
        link = ModuleLink(pty.device_b, target_system=1, clock=SimClock(0.0))
        peer = open_connection(pty.device_a, source_system=1, source_component=1)
        try:
            peer.write(_damaged_stream(peer.mav))
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline and len(seen) < 4:
                link.poll()
                time.sleep(0.005)
            assert seen == [2, 3, 4, 5]
            assert link.counters["resync"] >= 2 and link.counters.get("handler_error", 0) == 0
        finally:
            peer.close()
            link.close()


def test_datagram_resyncs_within_one_datagram(rig, monkeypatch):
    _, link, peer, port = rig
    seen = _attitude_spy(monkeypatch)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.sendto(_damaged_stream(peer.m.mav), ("127.0.0.1", port))
        assert pump(link, [peer], lambda: len(seen) >= 4, timeout_s=2.0)
    finally:
        s.close()
    assert seen == [2, 3, 4, 5]


def test_param_read_int32_float_and_missing(rig):
    clock, link, peer, _ = rig
    table = {"MAV_TYPE": (struct.unpack("<f", struct.pack("<i", 2))[0], m.MAV_PARAM_TYPE_INT32),
             "FDQ_ATT_KR": (0.06, m.MAV_PARAM_TYPE_REAL32)}
    requests = []

    def on_req(msg):
        name = msg.param_id.rstrip("\x00")
        requests.append(name)
        if name in table:
            v, t = table[name]
            peer.m.mav.param_value_send(name.encode(), v, t, len(table), list(table).index(name))
        else:
            peer.m.mav.statustext_send(m.MAV_SEVERITY_ERROR, f"unknown param {name}".encode())

    orig_service = peer.service

    def service():
        n = len(peer.received)
        orig_service()
        for msg in peer.received[n:]:
            if msg.get_type() == "PARAM_REQUEST_READ":
                on_req(msg)
    peer.service = service
    read = link.read_params(["MAV_TYPE", "FDQ_ATT_KR", "NO_SUCH_P"])
    assert pump(link, [peer], lambda: len(read.values) == 2)
    assert read.values["MAV_TYPE"] == 2 and isinstance(read.values["MAV_TYPE"], int)
    assert read.values["FDQ_ATT_KR"] == pytest.approx(0.06)
    assert read.max_tries == 6                    # ModuleLink's default (a lossy radio: see read_params)
    for _ in range(read.max_tries):
        clock.advance(0.5)
        pump(link, [peer], lambda: False, timeout_s=0.05)
    assert read.done and read.missing == ["NO_SUCH_P"]
    assert requests.count("NO_SUCH_P") == read.max_tries


def test_signing_drops_unsigned_and_wrong_key(tmp_path):
    key = bytes(range(32))
    clock = SimClock(0.0)
    link = ModuleLink("udpin:127.0.0.1:0", target_system=1, clock=clock, signing_key=key)
    port = local_port(link.conn)
    good, unsigned, wrong = Peer(port, signing_key=key), Peer(port), Peer(port, signing_key=bytes(32))
    try:
        unsigned.heartbeat()                                   # HEARTBEAT may pass unsigned (PX4)
        assert pump(link, [good], lambda: link.heartbeat is not None)
        unsigned.m.mav.attitude_quaternion_send(1, 1, 0, 0, 0, 0, 0, 0)
        wrong.m.mav.attitude_quaternion_send(2, 1, 0, 0, 0, 0, 0, 0)
        assert pump(link, [good], lambda: link.counters["unsigned_dropped"] >= 1
                    and link.counters["bad_signature"] >= 1)
        assert link.attitude is None
        good.m.mav.attitude_quaternion_send(3, 1, 0, 0, 0, 0, 0, 0)
        assert pump(link, [good], lambda: link.attitude is not None)
        assert link.attitude.time_boot_ms == 3
        # what the link sends is signed: the good peer accepts a command from it
        link.request_arm()
        assert pump(link, [good], lambda: good.of_type("COMMAND_LONG"))
    finally:
        for p in (good, unsigned, wrong):
            p.close()
        link.close()


# ---- against the emulated PX4 module (famdq_sitl.module_fc.ModuleFC) over real UDP ------------------

class FCRig:
    """ModuleLink ↔ ModuleFC over loopback UDP, both on one SimClock advanced 4 ms per iteration."""

    def __init__(self, tmp_path, sysid=1, signing_key=None):
        from famdq_link.vehicle import load_vehicle
        from famdq_sitl.module_fc import ModuleFC
        self.clock = SimClock(0.0)
        self.vehicle = load_vehicle()
        self.link = ModuleLink("udpin:127.0.0.1:0", target_system=sysid, clock=self.clock,
                               servo_range_rad=self.vehicle.servo.range_rad, signing_key=signing_key)
        port = local_port(self.link.conn)
        self.fc = ModuleFC(sysid, self.vehicle, f"udpout:127.0.0.1:{port}", self.clock, state_dir=tmp_path,
                           imu_noise=False, signing_key=signing_key)
        self.R_wi = frames.rot_z(0.5)
        self.setpoint = None

    def run(self, until, sim_s=5.0, timeout_s=30.0):
        deadline = time.monotonic() + timeout_s
        t_end = self.clock.now_s() + sim_s
        k = 0
        while self.clock.now_s() < t_end and time.monotonic() < deadline:
            self.fc.service()
            self.fc.control_step(self.R_wi, np.zeros(3), 0.004)
            if self.setpoint is not None and k % 5 == 0:
                self.link.send_setpoint(self.setpoint)          # 50 Hz stream
            self.link.poll()
            if until():
                return True
            self.clock.advance(0.004)
            k += 1
            if k % 20 == 0:
                time.sleep(0.0005)                             # let the kernel deliver
        return until()

    def close(self):
        self.fc.close()
        self.link.close()


@pytest.fixture
def fc_rig(tmp_path):
    r = FCRig(tmp_path)
    yield r
    r.close()


def test_module_fc_offboard_refused_without_stream_then_accepted_and_armed(fc_rig):
    r, link = fc_rig, fc_rig.link
    assert r.run(lambda: link.heartbeat is not None)
    assert link.heartbeat.autopilot == m.MAV_AUTOPILOT_PX4 and not link.armed
    res = link.request_offboard()
    assert r.run(lambda: res.done)
    assert res.status == "refused" and res.ack_name == "DENIED"
    assert "no setpoint stream" in res.reason
    r.setpoint = ModuleSetpoint(R_wi_d=frames.rot_z(0.5), thrust_n=0.0, thrust_norm=0.0)
    assert r.run(lambda: False, sim_s=0.6) is False         # stream for 0.6 s first (PX4's rule)
    res = link.request_offboard()
    assert r.run(lambda: res.done)
    assert res.ok and link.mode_name == "OFFBOARD", res.reason
    arm = link.request_arm()
    assert r.run(lambda: arm.done)
    assert arm.ok and link.armed and r.fc.armed, arm.reason
    land = link.request_land()
    assert r.run(lambda: land.done)
    assert land.ok and link.mode_name == "AUTO.LAND", land.reason


def test_module_fc_receives_setpoint_ff_servo_and_we_get_its_attitude(fc_rig):
    r, link = fc_rig, fc_rig.link
    R_d = frames.rot_z(0.2) @ frames.rot_y(0.3) @ frames.rot_x(0.1)
    r.setpoint = ModuleSetpoint(R_wi_d=R_d, thrust_n=2.0, thrust_norm=0.35, omega_d_i=np.array([0.0, 0.1, 0.0]),
                                tau_ff_nm=0.04, z_c_w=R_d[:, 2])
    assert not link.send_servo(0.1)                              # udpin: the FC's address is not known yet
    assert link.counters["send_no_peer"] >= 1
    assert r.run(lambda: link.heartbeat is not None)
    assert link.send_servo(0.5 * r.vehicle.servo.range_rad)
    assert r.run(lambda: r.fc.sp_R_wi_d is not None and r.fc.ff_t_s is not None and link.attitude is not None
                 and link.attitude.time_boot_ms >= 100 and abs(r.fc.servo_target_rad - 0.5 * r.vehicle.servo.range_rad) < 1e-6)
    assert np.allclose(r.fc.sp_R_wi_d, R_d, atol=1e-5)           # the FC decoded our NED quaternion back
    assert r.fc.sp_thrust_norm == pytest.approx(0.35, abs=1e-6)
    assert r.fc.sp_omega_d_i == pytest.approx([0.0, 0.1, 0.0], abs=1e-6)
    assert np.allclose(r.fc.ff_z_c_w, R_d[:, 2], atol=1e-6)
    assert np.allclose(r.fc.ff_tau_w, 0.04 * R_d[:, 1], atol=1e-6)  # τ_d1 about y (z_c × x)
    assert np.allclose(link.attitude.R_wi, r.R_wi, atol=1e-5)     # its ATTITUDE_QUATERNION, in z-up/FLU
    assert r.fc.counters["rx_nonfinite"] == 0 and r.fc.counters["rx_out_of_range"] == 0


def test_module_fc_params_timesync_and_counters(fc_rig):
    r, link = fc_rig, fc_rig.link
    read = link.read_params(["MAV_SYS_ID", "COM_OF_LOSS_T", "NO_SUCH_PARAM"])
    assert r.run(lambda: read.done, sim_s=read.max_tries * 0.5 + 1.0)     # an unknown name: every try unanswered
    assert read.values["MAV_SYS_ID"] == 1 and isinstance(read.values["MAV_SYS_ID"], int)
    assert read.values["COM_OF_LOSS_T"] > 0
    assert read.missing == ["NO_SUCH_PARAM"]
    assert r.run(lambda: link.stats.rtt_samples >= 2, sim_s=3.0)
    assert 0.0 <= link.stats.rtt_s < 0.1                          # on the sim clock: a few 4 ms iterations
    snap = link.stats.snapshot(r.clock.now_s())
    assert snap.rates_hz.get("ATTITUDE_QUATERNION", 0) > 10 and snap.lost == 0
    assert link.sys_status is not None and 9.0 < link.sys_status.voltage_v < 13.0   # the FC's 3S battery
    assert link.counters.get("handler_error", 0) == 0 and link.counters.get("foreign", 0) == 0


def test_module_fc_signed_link(tmp_path):
    key = bytes(range(1, 33))
    r = FCRig(tmp_path, sysid=2, signing_key=key)
    try:
        arm = None
        assert r.run(lambda: r.link.heartbeat is not None)
        res = r.link.request_offboard()
        assert r.run(lambda: res.done)
        assert res.ack_name == "DENIED"                            # signed both ways: the FC answered us
        assert r.link.counters["unsigned_dropped"] == 0 and r.fc.counters["rx_unsigned_dropped"] == 0
    finally:
        r.close()


class _Capture:
    """A byte transport that keeps every frame written (one write per frame)."""
    name = "capture"

    def __init__(self):
        self.frames = []

    def write(self, b):
        self.frames.append(bytes(b))
        return len(b)

    def read(self, n=None):
        return b""

    def close(self):
        pass


def test_setpoint_bytes_equal_the_frames_maps_through_pymavlink():
    """The scalar hot path (fused quaternion, clamp, lean encoder) writes exactly the bytes of the plain
    recipe: frames' maps (wire_math = frames, tested) and pymavlink's own set_attitude_target_send /
    famdq_module_ff_send — for random attitudes (all quaternion branches), thrust beyond [0, 1] and −0.0."""
    from famdq_link.link import wire_math
    from famdq_link.mavlink.signing import FamdqMAVLink

    clock = SimClock()
    cap = _Capture()
    link = ModuleLink(cap, target_system=2, clock=clock, name="module2")
    ref = _Capture()
    mav = FamdqMAVLink(ref, link.source_system, link.source_component)
    rng = np.random.default_rng(7)
    for k in range(300):
        clock.set(0.005 * k)
        R = frames.expm_so3(rng.uniform(-3.3, 3.3, 3))
        thrust = [-0.0, 0.0, -0.2, 1.3, 1.0][k % 5] if k % 3 == 0 else float(rng.uniform(0, 1))
        sp = ModuleSetpoint(R_wi_d=R, thrust_n=1.0, thrust_norm=thrust, omega_d_i=rng.normal(0, 0.5, 3),
                            tau_ff_nm=float(rng.normal(0, 0.05)), z_c_w=R[:, 2].copy())
        mav.seq = link.mav.seq
        assert link.send_setpoint(sp)
        rows = R.tolist()
        boot = int(clock.now_s() * 1000.0) & 0xFFFFFFFF
        w = [float(x) for x in sp.omega_d_i]
        mav.set_attitude_target_send(boot, 2, 1, 0, wire_math.rot_to_quat(wire_math.rot_enu_flu_to_ned_frd(rows)),
                                     *wire_math.vec_flu_to_frd(w), min(1.0, max(0.0, thrust)))
        z = R[:, 2]
        axis = np.cross(z, R[:, 0])
        axis /= math.sqrt(float(axis @ axis))
        zc = z / math.sqrt(float(z @ z))
        mav.famdq_module_ff_send(boot, 2, 1, sp.tau_ff_nm, wire_math.vec_enu_to_ned([float(v) for v in axis]),
                                 wire_math.vec_enu_to_ned([float(v) for v in zc]))
        assert cap.frames[-2:] == ref.frames[-2:], k
    link.close()


def test_memory_link_poll_skips_the_parser_only_when_nothing_arrived(monkeypatch):
    """In-memory transport (linkemu): a poll with nothing delivered and nothing buffered does not touch the
    parser; a frame split over two deliveries, and the frames behind a damaged one, are still all found."""
    from famdq_sitl.linkemu import LinkSpec, MemoryLink
    clock = SimClock(0.0)
    a, b = MemoryLink(clock, LinkSpec(latency_s=0.001, jitter_s=0.0))
    link = ModuleLink(a, target_system=1, clock=clock)
    peer = open_connection(b, source_system=1, source_component=1)
    seen = _attitude_spy(monkeypatch)
    calls = []
    recv_msg = link.conn.recv_msg
    monkeypatch.setattr(link.conn, "recv_msg", lambda: calls.append(1) or recv_msg())
    try:
        assert link.poll() == 0 and calls == []                   # nothing on the way: no parser call
        frame = peer.mav.attitude_quaternion_encode(1, 1, 0, 0, 0, 0, 0, 0).pack(peer.mav)
        peer.write(frame[:9])                                     # first part now, the rest later
        assert link.poll() == 0 and calls == []                   # in flight, not delivered yet
        clock.advance(0.002)
        assert link.poll() == 0 and calls                         # delivered: parsed, incomplete, buffered
        n = len(calls)
        peer.write(frame[9:])                                     # buffered bytes: the parser looks every poll
        assert link.poll() == 0 and len(calls) > n and seen == []
        clock.advance(0.002)
        assert link.poll() == 1 and seen == [1]
        peer.write(_damaged_stream(peer.mav))
        clock.advance(0.002)
        for _ in range(5):
            link.poll()
        assert seen == [1, 2, 3, 4, 5]
        n = len(calls)
        assert link.poll() == 0 and len(calls) == n               # all consumed: quiet again
    finally:
        link.close()


def test_udp_setpoint_is_one_datagram_with_both_frames_in_sequence():
    """On UDP a setpoint's SET_ATTITUDE_TARGET + FAMDQ_MODULE_FF share one datagram (one sendto), each frame
    encoded as alone: consecutive seq numbers, both decodable by pymavlink from the datagram as a stream."""
    from famdq_link.mavlink import famdq as dialect
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(2.0)
        link = ModuleLink(f"udpout:127.0.0.1:{rx.getsockname()[1]}", target_system=1, clock=SimClock(1.0),
                          name="module1")
        try:
            sent_before = link.mav.total_packets_sent
            sp = ModuleSetpoint(R_wi_d=np.eye(3), thrust_n=2.0, thrust_norm=0.4, tau_ff_nm=0.01, z_c_w=np.array([0, 0, 1.0]))
            for _ in range(3):
                assert link.send_setpoint(sp)
            assert link.mav.total_packets_sent - sent_before == 6
            decoder = dialect.MAVLink(None)
            seqs = []
            for _ in range(3):
                data, _addr = rx.recvfrom(4096)
                msgs = decoder.parse_buffer(data)
                assert [x.get_type() for x in msgs] == ["SET_ATTITUDE_TARGET", "FAMDQ_MODULE_FF"]
                seqs += [x.get_seq() for x in msgs]
            assert seqs == [(seqs[0] + k) % 256 for k in range(6)]
            rx.settimeout(0.05)
            with pytest.raises(socket.timeout):
                rx.recvfrom(4096)                       # nothing else was sent
        finally:
            link.close()


@pytest.mark.parametrize("signed", [False, True])
def test_memory_link_frames_of_one_delivery_all_decoded_and_posted(monkeypatch, signed):
    """Several frames delivered at once: one poll hands over all of them in order, each posted to the
    mavfile as recv_msg posts it (per-type latest message, counts); a signed link (pymavlink's parser) too."""
    from famdq_sitl.linkemu import LinkSpec, MemoryLink
    key = bytes(range(32)) if signed else None
    clock = SimClock(0.0)
    a, b = MemoryLink(clock, LinkSpec(latency_s=0.0, jitter_s=0.0))
    link = ModuleLink(a, target_system=1, clock=clock, signing_key=key)
    peer = open_connection(b, source_system=1, source_component=1, signing_key=key)
    seen = _attitude_spy(monkeypatch)
    try:
        peer.mav.heartbeat_send(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, 0, 0, m.MAV_STATE_ACTIVE)
        assert link.poll() == 1                                   # the first delivery (MAVLink version)
        count0 = link.conn.mav_count
        for k in range(2, 6):
            peer.mav.attitude_quaternion_send(k, 1, 0, 0, 0, 0, 0, 0)
        assert link.poll() == 4 and seen == [2, 3, 4, 5]
        assert link.conn.sysid_state[1].messages["ATTITUDE_QUATERNION"].time_boot_ms == 5
        assert link.conn.mav_count == count0 + 4 and link.conn.mav_loss == 0
        assert link.attitude.time_boot_ms == 5 and link.poll() == 0
    finally:
        link.close()
