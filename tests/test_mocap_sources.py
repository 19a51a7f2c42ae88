"""famdq_link/mocap sources: libmotioncapture on a thread (mock, and optitrack against the SITL's
NatNet server in a child process), MAVLink ODOMETRY over loopback UDP with pymavlink."""

import math
import os
import time

os.environ["MAVLINK20"] = "1"

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from famdq_link.clock import WallClock  # noqa: E402
from famdq_link.frames import quat_to_rot, rot_to_quat, rot_y, rot_z, rotation_angle  # noqa: E402
from famdq_link.mocap.motioncapture_source import MotionCaptureSource  # noqa: E402
from famdq_link.mocap.odometry_source import MavlinkOdometrySource  # noqa: E402
from famdq_sitl.natnet_cli import ServerProcess, demo_scene  # noqa: E402
from famdq_sitl.natnet_server import free_udp_port  # noqa: E402

NAMES = ("frame", "module1", "module2", "end_effector")


def wait_for(pred, timeout_s, step_s=0.01):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step_s)
    return pred()


# ---- libmotioncapture: mock backend (in process) ------------------------------------------------

def test_mock_backend_axes_and_close():
    # mock's rigid_bodies option: name(x, y, z, qw, qx, qy, qz). A y-up pose: 90° about z_o.
    c = math.cos(math.pi / 4)
    src = MotionCaptureSource("mock", "", WallClock(), body_names=("a", "missing"), axes="optitrack",
                              options={"rigid_bodies": f"a(1,2,3,{c},0,0,{-c})"})
    src.start()
    try:
        assert src.wait_first_frame(5.0)
        f = src.latest()
        s = f.pose("a")
        np.testing.assert_allclose(s.p_w, [1, -3, 2], atol=1e-6)
        assert rotation_angle(quat_to_rot(s.q_wb), rot_y(math.pi / 2)) < 1e-6
        assert f.pose("missing") is None and "missing" not in f.bodies
        assert wait_for(lambda: src.stats.frames >= 20, 5.0)
        assert 50 < src.stats.last_rate_hz < 150  # mock runs at 100 Hz
        assert src.stats.invalid >= 20            # "missing" counted in every frame
    finally:
        t0 = time.monotonic()
        src.close()
    assert time.monotonic() - t0 < 2.5
    assert not src.stats_dict()["thread_alive"]  # mock's next frame (10 ms) lets the thread end


def test_bad_arguments_are_clear_errors():
    with pytest.raises(ValueError, match="IP literal"):
        MotionCaptureSource("optitrack", "localhost", WallClock())
    with pytest.raises(ValueError, match="mocap kind 'phasespace'"):
        MotionCaptureSource("phasespace", "127.0.0.1", WallClock())
    with pytest.raises(ValueError, match="unknown mocap axes"):
        MotionCaptureSource("vicon", "127.0.0.1", WallClock(), axes="ned")


# ---- libmotioncapture: optitrack against the SITL's NatNet server ---------------------------------

def test_optitrack_through_the_natnet_emulation():
    # Scene "clock": body "clock" carries the server's capture time (x = t), which tells the
    # stream's rate even when a loaded machine makes libmotioncapture coalesce datagrams.
    with ServerProcess(["--command-port", "0", "--data-port", str(free_udp_port()), "--rate", "240",
                        "--scene", "clock", "--duration", "30"]) as sp:
        clock = WallClock()
        src = MotionCaptureSource("optitrack", "127.0.0.1", clock, body_names=NAMES + ("clock",),
                                  port_command=sp.command_port)
        src.start()
        try:
            assert src.wait_first_frame(10.0), src.stats_dict()
            n0, t0, c0 = src.stats.frames, clock.now_s(), src.latest().pose("clock").p_w[0]
            time.sleep(1.5)
            f = src.latest()
            dt = clock.now_s() - t0
            stream_hz = (f.pose("clock").p_w[0] - c0) * 240 / dt
            assert 0.8 * 240 <= stream_hz <= 1.2 * 240, stream_hz
            assert (src.stats.frames - n0) / dt >= 0.25 * 240  # frames published (≈ 240 when idle)
            assert clock.now_s() - f.t_received_s < 0.2  # fresh
            truth = demo_scene("static")(0.0)
            assert set(f.bodies) == set(NAMES) | {"clock"}
            for name in NAMES:
                s = f.pose(name)
                np.testing.assert_allclose(s.p_w, truth[name][0], rtol=2e-7, atol=2e-7)
                assert rotation_angle(quat_to_rot(s.q_wb), quat_to_rot(truth[name][1])) < 1e-6
            assert src.state == "streaming" and src.data_port == sp.data_port
        finally:
            t_close = time.monotonic()
            src.close()
        assert time.monotonic() - t_close < 1.5  # woken by the 4-byte datagram, not by a frame
        assert not src.stats_dict()["thread_alive"]


def test_optitrack_dropout_shows_as_staleness_then_recovers():
    with ServerProcess(["--command-port", "0", "--data-port", str(free_udp_port()), "--rate", "200",
                        "--dropout", "1.5:2.3", "--duration", "30"]) as sp:
        clock = WallClock()
        src = MotionCaptureSource("optitrack", "127.0.0.1", clock, port_command=sp.command_port)
        src.start()
        try:
            assert src.wait_first_frame(10.0)
            ages = []
            t_end = time.monotonic() + 2.5
            while time.monotonic() < t_end:
                f = src.latest()
                ages.append(clock.now_s() - f.t_received_s)
                time.sleep(0.01)
            assert max(ages) > 0.5          # the consumer sees the 0.8 s hole
            assert ages[-1] < 0.2           # and fresh frames after it
        finally:
            src.close()


def test_no_server_does_not_freeze_the_process_and_close_returns():
    port = free_udp_port()  # nobody listens there
    src = MotionCaptureSource("optitrack", "127.0.0.1", WallClock(), port_command=port, probe_timeout_s=0.2)
    src.start()
    ticks = 0
    t_end = time.monotonic() + 0.6
    while time.monotonic() < t_end:  # the main thread keeps running while the source probes
        ticks += 1
        time.sleep(0.001)
    assert ticks > 20  # not frozen (≈ 500 on an idle machine)
    assert src.latest() is None and src.state == "connecting"
    assert "did not answer NAT_CONNECT" in (src.last_error or "")
    t0 = time.monotonic()
    src.close()
    assert time.monotonic() - t0 < 1.0 and not src.stats_dict()["thread_alive"]


# ---- MAVLink ODOMETRY -----------------------------------------------------------------------------

@pytest.fixture
def odometry_link():
    port = free_udp_port()
    rx = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    bridges = {c: mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=42, source_component=c)
               for c in (197, 198, 199)}
    yield rx, bridges
    for b in bridges.values():
        b.close()
    rx.close()


def send_odometry(conn, p_ned, q_ned_frd, frame_id=1, child=12, t_us=0):
    nan21 = [float("nan")] * 21
    conn.mav.odometry_send(t_us, frame_id, child, *p_ned, list(q_ned_frd), 0, 0, 0, 0, 0, 0, nan21, nan21, 0, 2, 100)


def test_odometry_converts_ned_frd_to_zup_flu(odometry_link):
    rx, br = odometry_link
    clock = WallClock()
    src = MavlinkOdometrySource(rx, clock, body_map={197: "frame", (42, 198): "end_effector"})
    src.start()
    try:
        # EE pitched nose-up 0.4 rad (FRD pitch +0.4) while facing north: cached, no frame yet.
        q_ee_ned = rot_to_quat(rot_y(0.4))
        send_odometry(br[198], (0.0, 0.0, -1.0), q_ee_ned)
        # North 1, east 2, 3 m up; identity NED/FRD attitude = facing north = yaw +90° in ENU.
        # The primary body ("frame") publishes a frame that carries the cached EE too.
        for _ in range(25):
            send_odometry(br[197], (1.0, 2.0, -3.0), (1, 0, 0, 0))
            if wait_for(lambda: src.latest() is not None and len(src.latest().bodies) == 2, 0.2):
                break
        f = src.latest()
        assert f is not None and set(f.bodies) == {"frame", "end_effector"}
        assert f.t_received_s == f.bodies["frame"].t_received_s >= f.bodies["end_effector"].t_received_s
        fr = f.bodies["frame"]
        np.testing.assert_allclose(fr.p_w, [2.0, 1.0, 3.0], atol=1e-6)
        assert rotation_angle(quat_to_rot(fr.q_wb), rot_z(math.pi / 2)) < 1e-6
        ee = quat_to_rot(f.bodies["end_effector"].q_wb)
        # FLU pitch is about the left axis: nose-up in FRD is a negative rotation about y_FLU.
        assert rotation_angle(ee, rot_z(math.pi / 2) @ rot_y(-0.4)) < 1e-6
        assert ee[2, 0] == pytest.approx(math.sin(0.4), abs=1e-6)  # the nose points up
        assert fr.t_received_s <= f.t_received_s <= clock.now_s()
        assert src.stats.rejected == 0
    finally:
        src.close()
    assert src._thread is None


def test_odometry_rejects_bad_and_unmapped_messages(odometry_link):
    rx, br = odometry_link
    src = MavlinkOdometrySource(rx, WallClock(), body_map={197: "frame"})
    src.start()
    try:
        send_odometry(br[197], (1.0, 0.0, 0.0), (1, 0, 0, 0))
        assert wait_for(lambda: src.stats.frames == 1, 5.0)
        send_odometry(br[197], (float("nan"), 0.0, 0.0), (1, 0, 0, 0))   # unknown position
        send_odometry(br[197], (5.0, 0.0, 0.0), (0, 0, 0, 0))            # null quaternion
        send_odometry(br[197], (5.0, 0.0, 0.0), (1, 0, 0, 0), frame_id=8)  # MAV_FRAME_BODY_NED
        send_odometry(br[197], (5.0, 0.0, 0.0), (1, 0, 0, 0), child=8)
        send_odometry(br[199], (5.0, 0.0, 0.0), (1, 0, 0, 0))            # unmapped component
        assert wait_for(lambda: src.stats.rejected == 5, 5.0), src.stats.as_dict()
        np.testing.assert_allclose(src.latest().bodies["frame"].p_w, [0.0, 1.0, 0.0], atol=1e-9)
        assert src.stats.frames == 1
    finally:
        src.close()


def test_odometry_body_map_errors():
    with pytest.raises(ValueError, match="component id"):
        MavlinkOdometrySource(None, WallClock(), body_map={300: "frame"})
    with pytest.raises(ValueError, match="empty"):
        MavlinkOdometrySource(None, WallClock(), body_map={})
    with pytest.raises(ValueError, match="primary_body"):
        MavlinkOdometrySource(None, WallClock(), body_map={1: "frame"}, primary_body="module1")


def test_odometry_only_the_primary_body_publishes_frames(odometry_link):
    rx, br = odometry_link
    src = MavlinkOdometrySource(rx, WallClock(), body_map={197: "frame", 198: "end_effector"}, own_thread=False)
    for _ in range(3):
        send_odometry(br[198], (0.0, 0.0, -1.0), (1, 0, 0, 0))
    time.sleep(0.2)  # loopback delivery
    assert src.poll() == 3  # three EE messages taken in ...
    assert src.latest() is None and src.stats.frames == 0  # ... but EE updates alone make no frame
    send_odometry(br[197], (0.0, 0.0, -2.0), (1, 0, 0, 0))
    assert wait_for(lambda: (src.poll(), src.latest())[1] is not None, 5.0)
    f = src.latest()
    assert f.frame_number == 1 and set(f.bodies) == {"frame", "end_effector"}
    np.testing.assert_allclose(f.bodies["end_effector"].p_w, [0, 0, 1], atol=1e-9)


def test_optitrack_resumes_after_the_server_restarts():
    cmd, data = free_udp_port(), free_udp_port()
    args = ["--command-port", str(cmd), "--data-port", str(data), "--rate", "200", "--duration", "30"]
    clock = WallClock()
    src = MotionCaptureSource("optitrack", "127.0.0.1", clock, port_command=cmd, keepalive_s=0.2)
    try:
        with ServerProcess(args):
            src.start()
            assert src.wait_first_frame(10.0)
        time.sleep(0.5)
        assert clock.now_s() - src.latest().t_received_s > 0.4  # stale while the server is down
        n = src.stats.frames
        with ServerProcess(args):  # same ports: the keep-alive makes it stream to us again
            assert wait_for(lambda: src.stats.frames > n + 50, 10.0), src.stats_dict()
            assert clock.now_s() - src.latest().t_received_s < 0.2
    finally:
        src.close()
    assert not src.stats_dict()["thread_alive"]


@pytest.mark.parametrize("kind,error", [("vicon", "TCP connect"), ("qualisys", "connect to")])
def test_other_backends_without_a_server_neither_freeze_nor_hang(kind, error):
    # Vicon's connect() would hold the GIL for good without a server; the TCP probe prevents it.
    port = free_udp_port()
    src = MotionCaptureSource(kind, f"127.0.0.1:{port}" if kind == "vicon" else "127.0.0.1", WallClock(),
                              probe_timeout_s=0.2, retry_s=0.1)
    src.start()
    ticks = 0
    t_end = time.monotonic() + 0.5
    while time.monotonic() < t_end:
        ticks += 1
        time.sleep(0.001)
    assert ticks > 20 and src.latest() is None  # not frozen
    assert error in (src.last_error or ""), src.last_error
    t0 = time.monotonic()
    src.close()
    assert time.monotonic() - t0 < 1.0 and not src.stats_dict()["thread_alive"]


def test_vrpn_without_a_server_publishes_no_frames():
    port = free_udp_port()
    src = MotionCaptureSource("vrpn", f"127.0.0.1:{port}", WallClock())
    src.start()
    try:
        time.sleep(0.5)
        assert src.state == "streaming" and src.latest() is None and src.stats.frames == 0
        assert src.stats.invalid > 0  # polls came back without any configured body
    finally:
        src.close()
    assert not src.stats_dict()["thread_alive"]


def test_optitrack_untracked_body_is_absent_while_the_others_stream():
    # Motive flags a lost body untracked; libmotioncapture drops it; the frame keeps the others.
    with ServerProcess(["--command-port", "0", "--data-port", str(free_udp_port()), "--rate", "200",
                        "--body-dropout", "module1:0.0:2.0", "--duration", "30"]) as sp:
        src = MotionCaptureSource("optitrack", "127.0.0.1", WallClock(), port_command=sp.command_port)
        src.start()
        try:
            assert src.wait_first_frame(1.5)  # well inside the window (connecting takes ~50 ms)
            f = src.latest()
            assert f.pose("module1") is None and "module1" not in f.bodies
            assert all(f.pose(n) is not None for n in ("frame", "module2", "end_effector"))
            assert src.stats.invalid >= 1
            assert wait_for(lambda: src.latest().pose("module1") is not None, 5.0)  # tracked again
            np.testing.assert_allclose(src.latest().pose("module1").p_w, demo_scene("static")(0)["module1"][0],
                                       rtol=2e-7, atol=2e-7)
        finally:
            src.close()


def test_wait_frame_wakes_on_the_next_frame_of_the_reader_thread():
    """The data-synced loop's hand-off: wait_frame returns when the reader publishes a newer frame
    (mock backend, 100 Hz), at once when one is already there, and False after its timeout otherwise."""
    src = MotionCaptureSource("mock", "", WallClock(), body_names=("a",), options={"rigid_bodies": "a(0,0,1,1,0,0,0)"})
    assert src.wait_frame(None, 0.0) is False                 # nothing published yet, no wait asked
    src.start()
    try:
        assert src.wait_frame(None, 5.0)
        for _ in range(5):
            n = src.latest().frame_number
            assert src.wait_frame(n, 5.0)                     # mock streams at 100 Hz: well inside 5 s
            assert src.latest().frame_number != n
        assert src.wait_frame(n, 0.0)                         # an older number: newer frame already there
    finally:
        src.close()
    n = src.latest().frame_number
    t0 = time.monotonic()
    assert src.wait_frame(n, 0.05) is False                   # closed: no new frame, the timeout holds
    assert time.monotonic() - t0 >= 0.04


def test_frame_callback_runs_on_the_reader_thread_after_each_frame_and_survives_errors():
    """set_frame_callback: fn() on the reader thread after each published frame (the frame is already
    latest()); an exception from it is recorded and counted, and the reader goes on; None stops the calls."""
    import threading
    src = MotionCaptureSource("mock", "", WallClock(), body_names=("a",), options={"rigid_bodies": "a(0,0,1,1,0,0,0)"})
    seen = []

    def fn():
        seen.append((threading.get_ident(), src.latest().frame_number))
        if len(seen) == 3:
            raise RuntimeError("consumer failed")

    src.set_frame_callback(fn)
    src.start()
    try:
        assert wait_for(lambda: len(seen) >= 8, 5.0)               # mock streams at 100 Hz
        src.set_frame_callback(None)
        n = len(seen)
        assert src.wait_frame(src.latest().frame_number, 5.0)
        assert src.wait_frame(src.latest().frame_number, 5.0)
        assert len(seen) <= n + 1                                   # at most a call already under way
    finally:
        src.close()
    assert {ident for ident, _ in seen} == {src._thread.ident} != {threading.get_ident()}
    numbers = [k for _, k in seen]
    assert numbers == sorted(set(numbers))                          # each call saw a newer frame
    assert "consumer failed" in (src.last_error or "") and src.stats.rejected >= 1


def test_odometry_wait_frame_with_and_without_the_reader_thread(odometry_link):
    rx, br = odometry_link
    src = MavlinkOdometrySource(rx, WallClock(), body_map={197: "frame"}, own_thread=False)
    t0 = time.monotonic()
    assert src.wait_frame(None, 1.0) is False                 # no reader thread: returns at once
    assert time.monotonic() - t0 < 0.5
    src = MavlinkOdometrySource(rx, WallClock(), body_map={197: "frame"}, own_thread=True)
    src.start()
    try:
        send_odometry(br[197], (0.0, 0.0, -1.0), (1, 0, 0, 0))
        assert src.wait_frame(None, 5.0)
        n = src.latest().frame_number
        send_odometry(br[197], (0.0, 0.0, -2.0), (1, 0, 0, 0))
        assert src.wait_frame(n, 5.0) and src.latest().frame_number == n + 1
    finally:
        src.close()
