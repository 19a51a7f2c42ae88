"""sitl/natnet_server.py + natnet_packets.py: the emulated Motive, read by real clients over loopback.

libmotioncapture's connect() holds the GIL while it waits for the server, so the client tests
run the server as a child process (ServerProcess) and the client in a thread of this one.
Pure-Python checks of the protocol (handshake, bad packets, dropouts) use an in-process server.
"""

import socket
import struct
import threading
import time

import numpy as np
import pytest

from famdq_link.frames import quat_to_rot, rotation_angle
from famdq_link.mocap import axes
from famdq_sitl import natnet_packets as nn
from famdq_sitl.mocap_emu import MocapEmulator
from famdq_sitl.natnet_cli import ServerProcess, demo_scene
from famdq_sitl.natnet_server import NatNetServer, free_udp_port

F32 = 2e-7  # relative float32 precision, with margin


# ---- the wire format ---------------------------------------------------------------------------

def test_packet_round_trips():
    info = nn.decode_server_info(nn.encode_server_info(4321, natnet_version=(3, 1, 0, 0)))
    assert info["data_port"] == 4321 and info["natnet_version"] == (3, 1, 0, 0) and not info["multicast"]
    assert len(nn.encode_server_info(1)) == 4 + 279  # the SDK's sSender_Server size
    assert nn.decode_modeldef(nn.encode_modeldef([("frame", 1), ("end_effector", 4)])) == [("frame", 1), ("end_effector", 4)]
    rb = nn.RigidBodyData(3, (1.0, 2.0, 3.0), (0.0, 0.0, 0.6, 0.8), 0.001, False)
    f = nn.decode_frame(nn.encode_frame(77, [rb], timestamp_s=1.25, transmit_ticks=99))
    assert f["frame_number"] == 77 and f["timestamp_s"] == 1.25 and f["transmit_ticks"] == 99
    (b,) = f["bodies"]
    assert b.id == 3 and b.position == (1.0, 2.0, 3.0) and not b.tracked
    assert b.quat_xyzw == pytest.approx((0.0, 0.0, 0.6, 0.8), rel=F32)
    rows = [(3, 1.0, 2.0, 3.0, 0.0, 0.0, 0.6, 0.8, 0.001, 0x00), (5, -1.0, 0.5, 2.0, 0.6, 0.0, 0.0, 0.8, 0.0, 0x01)]
    assert nn.encode_frame_rows(77, rows, timestamp_s=1.25, transmit_ticks=99, models_changed=True) == nn.encode_frame(
        77, [rb, nn.RigidBodyData(5, (-1.0, 0.5, 2.0), (0.6, 0.0, 0.0, 0.8), 0.0, True)], timestamp_s=1.25,
        transmit_ticks=99, models_changed=True)


def test_frame_layout_matches_the_sdk_offsets():
    # One body: header 4 + frame/sets/other 12 + count 4 + body 38 + 4 counts 16 + tail 46 = 120 bytes
    # (tail: timecode 4, sub 4, timestamp 8, three high-res stamps 24, params 2, eod 4).
    pkt = nn.encode_frame(1, [nn.RigidBodyData(1, (0, 0, 0), (0, 0, 0, 1))], timestamp_s=0.0)
    assert len(pkt) == 120 and struct.unpack_from("<HH", pkt) == (7, 116)
    assert struct.unpack_from("<h", pkt, 4 + 12 + 4 + 36)[0] == 1  # params: tracked bit


def test_decoders_refuse_truncated_and_lying_packets():
    pkt = nn.encode_frame(1, [nn.RigidBodyData(1, (0, 0, 0), (0, 0, 0, 1))], timestamp_s=0.0)
    with pytest.raises(nn.PacketError, match="shorter than the 4-byte header"):
        nn.split(b"\x07")
    with pytest.raises(nn.PacketError, match="declares"):
        nn.decode_frame(pkt[:50])
    lying = struct.pack("<HH", 7, 20) + pkt[4:24]  # honest header, payload cut inside the bodies
    with pytest.raises(nn.PacketError, match="truncated"):
        nn.decode_frame(lying)
    with pytest.raises(ValueError, match="3.x"):
        nn.encode_server_info(1, natnet_version=(4, 1, 0, 0))


# ---- an in-process server, a raw-socket client ----------------------------------------------------

class RawClient:
    """A minimal NatNet client: command socket + its own data socket at the reported port."""

    def __init__(self, cmd_port):
        self.cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.cmd.bind(("127.0.0.1", 0))
        self.cmd.settimeout(2.0)
        self.server = ("127.0.0.1", cmd_port)

    def ask(self, mid, payload=b""):
        self.cmd.sendto(struct.pack("<HH", mid, len(payload)) + payload, self.server)
        return self.cmd.recvfrom(65535)[0]

    def close(self):
        self.cmd.close()


@pytest.fixture
def server_and_data():
    data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    data.bind(("127.0.0.1", 0))
    data.settimeout(2.0)
    servers = []

    def make(**kw):
        s = NatNetServer("127.0.0.1", 0, data.getsockname()[1], kw.pop("rate_hz", 200.0), demo_scene("static"), **kw)
        servers.append(s.start())
        return s

    yield make, data
    for s in servers:
        s.stop()
    data.close()


def test_handshake_modeldef_and_frames_in_y_up(server_and_data):
    make, data = server_and_data
    srv = make()
    c = RawClient(srv.command_port)
    try:
        info = nn.decode_server_info(c.ask(nn.NAT_CONNECT))
        assert info["natnet_version"][:2] == (3, 0) and info["data_port"] == data.getsockname()[1]
        names = dict(nn.decode_modeldef(c.ask(nn.NAT_REQUEST_MODELDEF)))
        assert set(names) == {"frame", "module1", "module2", "end_effector"}
        f = nn.decode_frame(data.recvfrom(65535)[0])
        truth = demo_scene("static")(0.0)
        for b in f["bodies"]:
            name = {i: n for n, i in names.items()}[b.id]
            p_w, q_wb = truth[name]
            np.testing.assert_allclose(b.position, axes.position_from_world(p_w, "optitrack"), rtol=F32, atol=1e-7)
            x, y, z, w = b.quat_xyzw
            R = axes.rotation_to_world(quat_to_rot([w, x, y, z]), "optitrack")
            assert rotation_angle(R, quat_to_rot(q_wb)) < 1e-6
        # Unknown and malformed commands: answered or ignored, counted, the stream goes on.
        assert struct.unpack_from("<H", c.ask(55))[0] == nn.NAT_UNRECOGNIZED_REQUEST
        c.cmd.sendto(b"\x01", c.server)
        c.cmd.sendto(struct.pack("<HH", 4, 500), c.server)
        n0 = srv.stats.frames_sent
        deadline = time.monotonic() + 5
        while srv.stats.frames_sent < n0 + 5 and time.monotonic() < deadline:
            data.recvfrom(65535)
        assert srv.stats.bad_packets == 3 and srv.stats.frames_sent >= n0 + 5
    finally:
        c.close()


def test_dropout_window_stops_the_stream(server_and_data):
    make, data = server_and_data
    t0 = time.monotonic()
    srv = make(rate_hz=None, emulator=MocapEmulator(rate_hz=200, noise_pos_m=0, noise_rot_rad=0, dropouts=[(0.5, 1.0)]))
    c = RawClient(srv.command_port)
    try:
        c.ask(nn.NAT_CONNECT)
        stamps = []
        while time.monotonic() - t0 < 1.5:
            try:
                f = nn.decode_frame(data.recvfrom(65535)[0])
            except socket.timeout:
                break
            stamps.append(f["timestamp_s"])
        gaps = np.diff(stamps)
        assert gaps.max() > 0.4  # the 0.5 s window, less scheduling slack
        assert any(t < 0.5 for t in stamps) and any(t >= 1.0 for t in stamps)
        assert not any(0.5 <= t < 1.0 for t in stamps)
    finally:
        c.close()


def test_bad_construction_is_refused():
    with pytest.raises(ValueError, match="get_bodies"):
        NatNetServer("127.0.0.1", 0, 0, 100.0, None)
    with pytest.raises(ValueError, match="send_to"):
        NatNetServer("127.0.0.1", 0, 0, 100.0, demo_scene("static"), send_to="everyone")
    with pytest.raises(ValueError, match="data_port"):
        NatNetServer("127.0.0.1", 0, 70000, 100.0, demo_scene("static"))


def test_a_failing_truth_callable_does_not_stop_the_server(server_and_data):
    make, data = server_and_data
    calls = {"n": 0}

    def flaky(t):
        calls["n"] += 1
        if calls["n"] % 2:
            raise RuntimeError("plant busy")
        return {"frame": ([0.0, 0.0, float("nan")], [1, 0, 0, 0]), "module1": ([0, 0, 1.0], [1, 0, 0, 0])}

    srv = NatNetServer("127.0.0.1", 0, data.getsockname()[1], 200.0, flaky, body_names=("frame", "module1")).start()
    c = RawClient(srv.command_port)
    try:
        c.ask(nn.NAT_CONNECT)
        # Every other call raises (a frame of untracked bodies); which one comes first after the connect
        # depends on the scheduler, so look at a few frames.
        seen = [{b.id: b.tracked for b in nn.decode_frame(data.recvfrom(65535)[0])["bodies"]} for _ in range(4)]
        assert {1: False, 2: True} in seen    # the NaN body goes out untracked, the other one tracked
        assert {1: False, 2: False} in seen   # the raising calls: a frame with nothing tracked, still sent
        assert srv.stats.get_bodies_errors >= 2
    finally:
        c.close()
        srv.stop()


# ---- libmotioncapture's optitrack client ---------------------------------------------------------

def lmc_connect(cmd_port, timeout_s=10.0):
    import motioncapture

    box = {}

    def run():
        try:
            box["mc"] = motioncapture.connect("optitrack", {"hostname": "127.0.0.1", "port_command": str(cmd_port)})
        except Exception as exc:  # pragma: no cover - reported below
            box["err"] = exc

    th = threading.Thread(target=run, daemon=True)
    th.start()
    th.join(timeout_s)
    assert "mc" in box, f"libmotioncapture did not connect: {box.get('err')}"
    return box["mc"]


def lmc_wake(data_port):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(b"\0\0\0\0", ("127.0.0.1", data_port))


def test_libmotioncapture_reads_names_poses_and_rate():
    # Scene "clock" carries the server's capture time in a body's x, so the client can count
    # the captures it was offered even when libmotioncapture coalesces datagrams on a loaded
    # machine (it returns only the newest one per wake-up).
    with ServerProcess(["--command-port", "0", "--data-port", str(free_udp_port()), "--rate", "240",
                        "--scene", "clock", "--duration", "20"]) as sp:
        mc = lmc_connect(sp.command_port)
        out = {}

        def clock_of():
            return float(mc.rigidBodies["clock"].position[0])

        def reader():
            mc.waitForNextFrame()
            t0, c0, n = time.monotonic(), clock_of(), 0
            while time.monotonic() - t0 < 1.5:
                mc.waitForNextFrame()
                n += 1
            dt = time.monotonic() - t0
            out["stream_hz"] = (clock_of() - c0) * 240 / dt  # captures offered per second
            out["wakeups_hz"] = n / dt
            out["bodies"] = {k: (np.array(v.position), [v.rotation.w, v.rotation.x, v.rotation.y, v.rotation.z])
                             for k, v in mc.rigidBodies.items()}

        th = threading.Thread(target=reader, daemon=True)
        th.start()
        th.join(8.0)
        if th.is_alive():
            lmc_wake(sp.data_port)
        assert "stream_hz" in out, "no frames reached libmotioncapture"
        assert 0.8 * 240 <= out["stream_hz"] <= 1.2 * 240, out
        assert out["wakeups_hz"] >= 0.25 * 240, out  # ≈ 240 on an idle machine
        truth = demo_scene("clock")(0.0)
        assert set(out["bodies"]) == set(truth)
        for name, (p_o, q_o) in out["bodies"].items():
            if name == "clock":
                continue
            p_w, q_wb = axes.pose_to_world(p_o, q_o, "optitrack")
            np.testing.assert_allclose(p_w, truth[name][0], rtol=F32, atol=2e-7)
            assert rotation_angle(quat_to_rot(q_wb), quat_to_rot(truth[name][1])) < 1e-6
        del mc


def test_libmotioncapture_sees_the_dropout_as_staleness():
    with ServerProcess(["--command-port", "0", "--data-port", str(free_udp_port()), "--rate", "200",
                        "--dropout", "1.5:2.2", "--duration", "20"]) as sp:
        mc = lmc_connect(sp.command_port)
        stamps = []

        def reader():
            t_end = time.monotonic() + 2.5
            while time.monotonic() < t_end:
                mc.waitForNextFrame()
                stamps.append(time.monotonic())

        th = threading.Thread(target=reader, daemon=True)
        th.start()
        th.join(6.0)
        if th.is_alive():
            lmc_wake(sp.data_port)
            th.join(2.0)
        gaps = np.diff(stamps)
        assert len(stamps) > 100
        assert gaps.max() > 0.5   # 0.7 s without frames, less slack
        assert np.sort(gaps)[-2] < 0.3  # only one long gap
        del mc


# ---- the pure-Python `natnet` client (reads unicast frames at its command socket) -------------------

def test_natnet_python_client_reads_the_emulation():
    natnet = pytest.importorskip("natnet")
    srv = NatNetServer("127.0.0.1", 0, 0, 240.0, demo_scene("static"), send_to="command_address").start()
    frames, descs = [], []
    c = natnet.NatNetClient(server_ip_address="127.0.0.1", local_ip_address="127.0.0.1",
                            command_port=srv.command_port, use_multicast=False)
    c.on_data_frame_received_event.handlers.append(frames.append)
    c.on_data_description_received_event.handlers.append(descs.append)
    try:
        c.connect(timeout=5.0)
        v = c.server_info.nat_net_protocol_version
        assert (v.major, v.minor) == (3, 0)
        c.run_async()
        c.request_modeldef()
        deadline = time.monotonic() + 5
        while (len(frames) < 20 or not descs) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert descs and len(frames) >= 20
        names = {rb.id_num: rb.name for rb in descs[0].rigid_bodies}
        assert set(names.values()) == {"frame", "module1", "module2", "end_effector"}
        truth = demo_scene("static")(0.0)
        for rb in frames[-1].rigid_bodies:
            assert rb.tracking_valid
            p_w, q_wb = axes.pose_to_world(rb.pos, [rb.rot[3], *rb.rot[:3]], "optitrack")
            np.testing.assert_allclose(p_w, truth[names[rb.id_num]][0], rtol=F32, atol=2e-7)
            assert rotation_angle(quat_to_rot(q_wb), quat_to_rot(truth[names[rb.id_num]][1])) < 1e-6
        assert frames[-1].prefix.frame_number > frames[0].prefix.frame_number
    finally:
        c.shutdown()
        srv.stop()


def test_direct_path_equals_the_emulator_path():
    # Noise-free servers take a plain-float shortcut; it must send what the emulator path sends.
    fast = NatNetServer("127.0.0.1", 0, 0, 240.0, demo_scene("circle"))
    slow = NatNetServer("127.0.0.1", 0, 0, None, demo_scene("circle"), emulator=MocapEmulator(
        rate_hz=240.0, latency_s=0.0, noise_pos_m=0.0, noise_rot_rad=0.0, body_dropouts={"nobody": [(9.0, 9.5)]}))
    try:
        fast.bind()
        slow.bind()
        assert fast._passthrough() and not slow._passthrough()
        for t in (0.0, 0.37, 1.1, 2.9):
            fast._capture(t)
            slow._capture(t)
            a = nn.decode_frame(fast._pending.pop()[1])
            b = nn.decode_frame(slow._pending.pop()[1])
            assert a["frame_number"] == b["frame_number"] == round(t * 240)
            for x, y in zip(a["bodies"], b["bodies"]):
                assert x.id == y.id and x.tracked and y.tracked
                np.testing.assert_allclose(x.position, y.position, atol=1e-6)
                np.testing.assert_allclose(x.quat_xyzw, y.quat_xyzw, atol=1e-6)
    finally:
        fast.stop()
        slow.stop()


def test_rotation_rows_stream_as_their_quaternion_on_both_paths():
    """get_bodies may give R_wb as rows (Plant.mocap_poses' form, what serve hands over): the frames are those
    of the same poses as quaternions, on the plain path and through a noisy emulator (same seed, same draws);
    non-finite rows are counted and left out."""
    scene = demo_scene("circle")

    def as_rows(t):
        return {n: (list(map(float, p)), quat_to_rot(np.asarray(q, dtype=float)).tolist()) for n, (p, q) in scene(t).items()}

    bad = {"flag": False}

    def rows_or_bad(t):
        out = as_rows(t)
        if bad["flag"]:
            p, R = out["frame"]
            out["frame"] = (p, [[float("nan"), 0.0, 0.0]] + R[1:])
        return out

    def emu():
        return MocapEmulator(rate_hz=240.0, latency_s=0.0, noise_pos_m=0.001, noise_rot_rad=0.01, seed=4)
    servers = [NatNetServer("127.0.0.1", 0, 0, 240.0, scene), NatNetServer("127.0.0.1", 0, 0, 240.0, rows_or_bad),
               NatNetServer("127.0.0.1", 0, 0, None, scene, emulator=emu()),
               NatNetServer("127.0.0.1", 0, 0, None, rows_or_bad, emulator=emu())]
    try:
        for srv in servers:
            srv.bind()
        for t in (0.0, 0.37, 1.1, 2.9):
            frames = []
            for srv in servers:
                srv._capture(t)
                frames.append(nn.decode_frame(srv._pending.pop()[1]))
            for q_form, r_form in ((frames[0], frames[1]), (frames[2], frames[3])):
                assert q_form["frame_number"] == r_form["frame_number"]
                for x, y in zip(q_form["bodies"], r_form["bodies"]):
                    assert x.id == y.id and x.tracked and y.tracked
                    np.testing.assert_allclose(x.position, y.position, atol=1e-6)
                    np.testing.assert_allclose(x.quat_xyzw, y.quat_xyzw, atol=1e-6)
            assert frames[0]["bodies"][0].position != frames[2]["bodies"][0].position      # the noise is there
        bad["flag"] = True
        for srv in servers[1::2]:
            srv._capture(3.0)
            frame = nn.decode_frame(srv._pending.pop()[1])
            assert srv.stats.get_bodies_errors == 1
            assert [b.tracked for b in frame["bodies"]] == [False, True, True, True]     # the bad one untracked
    finally:
        for srv in servers:
            srv.stop()


def test_noisy_float_path_sends_the_emulator_paths_bytes():
    """The default (noisy, fault-free) mocap's float path: the same packets, byte for byte, as the emulator path
    (MocapEmulator.sample) on random poses given as quaternions, arrays or rotation rows, a body missing, a
    non-finite body, and no frame inside a dropout window."""
    rng = np.random.default_rng(8)
    names = ("frame", "module1", "module2", "end_effector")
    state = {}

    def truth(t):
        return state["poses"]

    def random_poses(form):
        out = {}
        for name in names:
            q = rng.normal(size=4)
            q /= np.linalg.norm(q)
            p = rng.normal(size=3)
            if form == "rows":
                out[name] = (p.tolist(), quat_to_rot(q).tolist())
            elif form == "arrays":
                out[name] = (p, q)
            else:
                out[name] = (tuple(p.tolist()), tuple(q.tolist()))
        return out

    emu = dict(rate_hz=240.0, latency_s=0.003, noise_pos_m=0.0002, noise_rot_rad=0.001, seed=9, dropouts=[(2.0, 2.1)])
    fast = NatNetServer("127.0.0.1", 0, 0, None, truth, emulator=MocapEmulator(**emu))
    slow = NatNetServer("127.0.0.1", 0, 0, None, truth, emulator=MocapEmulator(**emu))
    slow._noisy_plain = lambda: False                 # the general path, as before the float path
    try:
        state["poses"] = random_poses("rows")
        fast.bind()
        slow.bind()
        assert fast._noisy_plain() and not fast._passthrough()
        sent = 0
        for i in range(300):
            form = ("rows", "arrays", "tuples")[i % 3]
            state["poses"] = random_poses(form)
            if i % 50 == 7:
                del state["poses"]["module2"]
            if i % 50 == 13:
                state["poses"]["frame"] = ([float("nan"), 0.0, 0.0], state["poses"]["frame"][1])
            t = float(rng.uniform(0.0, 5.0))
            fast._capture(t)
            slow._capture(t)
            if 2.0 <= t < 2.1:
                assert not fast._pending and not slow._pending
                continue
            assert fast._pending.pop() == slow._pending.pop()
            sent += 1
        assert sent > 250 and fast.stats.get_bodies_errors == slow.stats.get_bodies_errors == 6
    finally:
        fast.stop()
        slow.stop()


def test_data_port_zero_picks_and_reports_a_free_port():
    srv = NatNetServer("127.0.0.1", 0, 0, 100.0, demo_scene("static")).start()
    c = RawClient(srv.command_port)
    try:
        assert srv.data_port not in (0, srv.command_port)
        info = nn.decode_server_info(c.ask(nn.NAT_CONNECT))
        assert info["data_port"] == srv.data_port
    finally:
        c.close()
        srv.stop()


def test_polled_server_captures_on_the_emulator_instants_and_sends_at_their_latency(server_and_data):
    """poll() as `famdq sitl serve` drives it (no thread): frames captured ahead up to capture_until_s are
    stamped at their own instants k / rate and sent only when their latency has passed; poll returns when
    the next send or capture is due."""
    from famdq_link.clock import SimClock
    _, data = server_and_data
    clock = SimClock(1.0)
    srv = NatNetServer("127.0.0.1", 0, data.getsockname()[1], None, demo_scene("static"), clock=clock,
                       emulator=MocapEmulator(rate_hz=200.0, latency_s=0.003, noise_pos_m=0.0, noise_rot_rad=0.0,
                                              dropouts=[(9.0, 9.5)]))
    srv.bind()
    c = RawClient(srv.command_port)
    try:
        c.cmd.sendto(struct.pack("<HH", nn.NAT_CONNECT, 0), ("127.0.0.1", srv.command_port))
        time.sleep(0.05)                                         # loopback delivery of the command
        srv.poll()                                               # answers it: a client now
        assert nn.split(c.cmd.recvfrom(65535)[0])[0] == nn.NAT_SERVERINFO
        clock.set(1.001)
        wake = srv.poll(capture_until_s=1.012)                   # instants 1.005, 1.010 captured ahead
        assert srv.stats.frames_captured == 3 and srv.stats.frames_sent == 0    # (1.000 at the first poll)
        assert wake == pytest.approx(1.003)                      # 1.000's frame is due at +3 ms
        clock.set(1.0085)
        assert srv.poll() == pytest.approx(1.013)                # 1.000, 1.005 sent; next: 1.010 due at +3 ms
        numbers = [nn.decode_frame(data.recvfrom(65535)[0])["frame_number"] for _ in range(2)]
        assert numbers == [200, 201]
        assert srv.stats.frames_sent == 2 and srv.stats.overruns == 0
        clock.set(1.040)                                         # fell behind by several periods: skip
        srv.poll()
        assert srv.stats.overruns >= 4
    finally:
        c.close()
        srv.stop()
