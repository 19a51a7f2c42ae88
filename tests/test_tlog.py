"""TlogWriter (famdq_link/telemetry/tlog.py): a standard .tlog of both module links, read back by pymavlink.

The exchange is real: two ModuleLinks (the central controller's side) and two emulated PX4 module FCs
(famdq_sitl.module_fc) over loopback UDP, on one SimClock; the writer hooks both links' connections.
"""

import math
import os
import struct
import time

os.environ["MAVLINK20"] = "1"
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from famdq_link import frames  # noqa: E402
from famdq_link.clock import SimClock  # noqa: E402
from famdq_link.link.module_link import ModuleLink  # noqa: E402
from famdq_link.mavlink import local_port, open_connection  # noqa: E402
from famdq_link.state import ModuleSetpoint  # noqa: E402
from famdq_link.telemetry.tlog import LOCKSTEP_EPOCH_UNIX_S, TlogWriter, read_tlog  # noqa: E402


def record_exchange(tmp_path, sim_s=1.5, name="flight.tlog"):
    """Both modules for sim_s seconds: heartbeats, attitude telemetry, 50 Hz setpoints + feed-forward, servo,
    ODOMETRY, a STATUSTEXT, an arm attempt. Returns (tlog path, writer stats, the two links' stats snapshots)."""
    from famdq_link.vehicle import load_vehicle
    from famdq_sitl.module_fc import ModuleFC
    clock = SimClock(0.0)
    vehicle = load_vehicle()
    tlog = TlogWriter(tmp_path / name, clock)
    links, fcs = [], []
    try:
        for sysid in (1, 2):
            link = ModuleLink("udpin:127.0.0.1:0", target_system=sysid, clock=clock, name=f"module{sysid}",
                              servo_range_rad=vehicle.servo.range_rad)
            tlog.attach(link.conn)
            links.append(link)
            fcs.append(ModuleFC(sysid, vehicle, f"udpout:127.0.0.1:{local_port(link.conn)}", clock,
                                state_dir=tmp_path / f"fc{sysid}", imu_noise=False))
        R = [frames.rot_x(0.1), frames.rot_x(-0.2)]            # frame level: φ1 = 0.1; with θ1 = 0.3, φ2 = −0.2
        P = [np.array([0.0, -0.275, 1.0]), np.array([0.0, 0.275, 1.0])]   # module-i hinges at ∓L y_b, 1 m up
        deadline = time.monotonic() + 20.0
        k = 0
        while clock.now_s() < sim_s and time.monotonic() < deadline:
            for i in range(2):
                fcs[i].service()
                fcs[i].control_step(R[i], np.zeros(3), 0.004)
                if k % 5 == 0 and links[i].heartbeat is not None:
                    links[i].send_setpoint(ModuleSetpoint(R_wi_d=R[i], thrust_n=1.0 + i, thrust_norm=0.2 + 0.1 * i,
                                                          tau_ff_nm=0.01 if i == 0 else 0.0))
                    if i == 0:
                        links[0].send_servo(0.3)
                    # the module's mocap pose, as the central controller forwards it (after the targeted ones)
                    links[i].send_odometry(P[i], frames.rot_to_quat(R[i]), np.zeros(3), clock.now_s())
                links[i].poll()
            if k == 100:
                fcs[1].statustext(4, "module two says hello")
                links[0].request_arm()
            clock.advance(0.004)
            k += 1
            if k % 10 == 0:
                time.sleep(0.0005)           # let the kernel deliver
        snaps = [l.stats.snapshot(clock.now_s()) for l in links]
    finally:
        for fc in fcs:
            fc.close()
        stats = tlog.close()
        for l in links:
            l.close()
    return tmp_path / name, stats, snaps


@pytest.fixture(scope="module")
def exchange(tmp_path_factory):
    return record_exchange(tmp_path_factory.mktemp("tlog"))


def _stock_read(path):
    """Every message through pymavlink's own .tlog reader (mavutil.mavlink_connection on a file)."""
    mlog = mavutil.mavlink_connection(str(path))
    out = []
    try:
        while True:
            msg = mlog.recv_msg()
            if msg is None:
                return out
            out.append(msg)
    finally:
        mlog.close()


def test_stock_pymavlink_reads_both_modules_heartbeats_and_setpoints(exchange):
    path, stats, _ = exchange
    msgs = _stock_read(path)
    assert len(msgs) == stats.messages > 200
    hb = {m.get_srcSystem() for m in msgs if m.get_type() == "HEARTBEAT"}
    assert {1, 2, 245} <= hb                          # both FCs and the companion's own heartbeat
    sat = [m for m in msgs if m.get_type() == "SET_ATTITUDE_TARGET"]
    by_target = {t: [m for m in sat if m.target_system == t] for t in (1, 2)}
    # 1.5 s at 50 Hz, from the first heartbeat on: about 70 each
    assert all(len(v) > 50 for v in by_target.values()), {t: len(v) for t, v in by_target.items()}
    assert math.isclose(by_target[1][-1].thrust, 0.2, abs_tol=1e-6)
    assert math.isclose(by_target[2][-1].thrust, 0.3, abs_tol=1e-6)
    att = {m.get_srcSystem() for m in msgs if m.get_type() == "ATTITUDE_QUATERNION"}
    assert att == {1, 2}
    assert stats.incoming > 0 and stats.outgoing > 0 and stats.errors == 0


def test_timestamps_are_epoch_plus_sim_time_and_monotonic(exchange):
    path, _, _ = exchange
    data = path.read_bytes()
    (t0_us,) = struct.unpack(">Q", data[:8])
    assert LOCKSTEP_EPOCH_UNIX_S * 1e6 <= t0_us <= (LOCKSTEP_EPOCH_UNIX_S + 0.1) * 1e6
    ts = [t for t, _ in read_tlog(path)]
    assert all(b >= a for a, b in zip(ts, ts[1:]))
    assert 1.3 < ts[-1] - LOCKSTEP_EPOCH_UNIX_S <= 1.51
    msgs = _stock_read(path)
    assert math.isclose(msgs[0]._timestamp, ts[0], abs_tol=1e-6)   # pymavlink sees the same clock


def test_project_reader_decodes_the_dialect_feed_forward_and_servo(exchange):
    path, stats, _ = exchange
    msgs = [m for _, m in read_tlog(path)]
    assert len(msgs) == stats.messages
    ff = [m for m in msgs if m.get_type() == "FAMDQ_MODULE_FF"]
    assert {m.target_system for m in ff} == {1, 2}
    assert all(math.isclose(m.tau_ff_nm, 0.01, rel_tol=1e-6) for m in ff if m.target_system == 1)
    assert all(m.tau_ff_nm == 0.0 for m in ff if m.target_system == 2)
    servo = [m for m in msgs if m.get_type() == "COMMAND_LONG" and m.command == mavutil.mavlink.MAV_CMD_DO_SET_ACTUATOR]
    assert servo and all(m.target_system == 1 for m in servo)
    assert math.isclose(servo[-1].param1, 0.3 / 2.094, rel_tol=1e-4)
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    assert "module two says hello" in texts


def test_existing_callbacks_are_chained_and_restored(tmp_path):
    clock = SimClock(0.0)
    a = open_connection("udpin:127.0.0.1:0", source_system=245, source_component=191)
    b = open_connection(f"udpout:127.0.0.1:{local_port(a)}", source_system=1)
    seen_rx, seen_tx = [], []
    a.mav.set_callback(lambda m, tag: seen_rx.append((tag, m.get_type())), "rx")
    a.mav.set_send_callback(lambda m, tag: seen_tx.append((tag, m.get_type())), "tx")
    w = TlogWriter(tmp_path / "c.tlog", clock)
    try:
        w.attach(a)
        b.mav.heartbeat_send(2, 12, 0, 0, 4)
        deadline = time.monotonic() + 5.0
        while not seen_rx and time.monotonic() < deadline:
            a.recv_msg()
            time.sleep(0.005)
        a.mav.heartbeat_send(18, 8, 0, 0, 4)
        assert seen_rx == [("rx", "HEARTBEAT")] and seen_tx == [("tx", "HEARTBEAT")]
        w.flush()
        assert w.stats.incoming == 1 and w.stats.outgoing == 1
    finally:
        w.close()                                   # detaches: the old callbacks are back
    a.mav.heartbeat_send(18, 8, 0, 0, 4)
    assert seen_tx[-1] == ("tx", "HEARTBEAT") and len(seen_tx) == 2
    assert len(list(read_tlog(tmp_path / "c.tlog"))) == 2
    a.close()
    b.close()


def test_failing_disk_is_counted_never_raised():
    clock = SimClock(0.0)
    sender = open_connection("udpout:127.0.0.1:9", source_system=1)   # the discard port; nothing listens
    try:
        w = TlogWriter("/dev/full", clock, buffer_bytes=256)        # every write fails with ENOSPC
        w.attach(sender)
        for _ in range(50):
            sender.mav.heartbeat_send(2, 12, 0, 0, 4)
            clock.advance(0.01)
        stats = w.close()
        assert stats.errors >= 1 and stats.messages == 50
    finally:
        sender.close()


def test_unopenable_path_counts_and_keeps_quiet(tmp_path):
    (tmp_path / "file").write_text("not a folder")
    w = TlogWriter(tmp_path / "file" / "x.tlog", SimClock(0.0))
    assert w.stats.errors == 1
    w.write_raw(b"\xfd\x00", 0)                    # no file: skipped, no exception
    assert w.close().skipped == 1


def test_reader_refuses_a_file_that_is_not_a_tlog(tmp_path):
    p = tmp_path / "bad.tlog"
    p.write_bytes(b"this is not a MAVLink telemetry log at all")
    with pytest.raises(ValueError, match="bad.tlog"):
        list(read_tlog(p))


def test_outgoing_frames_are_logged_as_written_without_a_send_callback(tmp_path):
    """The send side is hooked at the connection's write: no pymavlink send callback is installed (so the
    lean encoder builds no message object), and the log holds exactly the bytes that went on the link,
    stamped at the send time; detaching puts the class's write back."""
    from famdq_sitl.linkemu import LinkSpec, MemoryLink
    clock = SimClock(2.0)
    a, b = MemoryLink(clock, LinkSpec(latency_s=0.0, jitter_s=0.0))
    conn = open_connection(a, source_system=245, source_component=191)
    w = TlogWriter(tmp_path / "tx.tlog", clock, threaded=False)
    w.attach(conn)
    assert conn.mav.send_callback is None
    conn.mav.heartbeat_send(18, 8, 0, 0, 4)
    clock.advance(0.25)
    conn.mav.timesync_send(0, 123)
    conn.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    wire = b.read()
    w.close()
    assert "write" not in vars(conn)                              # detached: the class's own write again
    conn.mav.heartbeat_send(18, 8, 0, 0, 4)                       # not logged any more
    raw = (tmp_path / "tx.tlog").read_bytes()
    records, i = [], 0
    while i < len(raw):
        (t_us,) = struct.unpack_from(">Q", raw, i)
        n = raw[i + 9] + 12                                       # MAVLink 2, unsigned: payload length + 12
        records.append((t_us, raw[i + 8:i + 8 + n]))
        i += 8 + n
    assert b"".join(frame for _, frame in records) == wire and len(records) == 3
    assert [t for t, _ in records] == [round((LOCKSTEP_EPOCH_UNIX_S + s) * 1e6) for s in (2.0, 2.25, 2.25)]
    assert [m.get_type() for _, m in read_tlog(tmp_path / "tx.tlog")] == ["HEARTBEAT", "TIMESYNC", "COMMAND_LONG"]
    assert w.stats.outgoing == 3 and w.stats.incoming == 0
    conn.close()


def test_a_datagram_of_two_frames_is_logged_as_two_records(tmp_path):
    """A UDP link sends a setpoint's SET_ATTITUDE_TARGET and FAMDQ_MODULE_FF in one write: two .tlog records."""
    from famdq_sitl.linkemu import MemoryLink
    clock = SimClock(1.0)
    a, _ = MemoryLink(clock)
    conn = open_connection(a, source_system=245, source_component=191)
    two = (conn.mav.heartbeat_encode(18, 8, 0, 0, 4).pack(conn.mav)
           + conn.mav.timesync_encode(0, 7).pack(conn.mav))
    with TlogWriter(tmp_path / "two.tlog", clock, threaded=False) as w:
        w.attach(conn)
        conn.write(two)
    assert [m.get_type() for _, m in read_tlog(tmp_path / "two.tlog")] == ["HEARTBEAT", "TIMESYNC"]
    assert w.stats.outgoing == 2
    conn.close()


def test_pymavlinks_mavlogdump_tool_reads_the_log(exchange):
    """What a user runs on a flight log: pymavlink's own `mavlogdump.py` script, as a process."""
    import subprocess
    import sys
    from pathlib import Path
    path, _, _ = exchange
    tool = Path(sys.executable).parent / "mavlogdump.py"
    r = subprocess.run([sys.executable, str(tool), "--types", "SET_ATTITUDE_TARGET", "--format", "csv", str(path)],
                       capture_output=True, text=True, timeout=60, env={**os.environ, "MAVLINK20": "1"})
    assert r.returncode == 0, r.stderr
    header, *rows = r.stdout.strip().splitlines()
    assert header.startswith("timestamp,SET_ATTITUDE_TARGET.time_boot_ms,SET_ATTITUDE_TARGET.target_system")
    stock = [m for m in _stock_read(path) if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert len(rows) == len(stock) > 100
    assert {row.split(",")[2] for row in rows} == {"1", "2"}          # target_system: both modules
    # the project's FAMDQ_MODULE_FF is not in pymavlink's dialects: the stock tools name it by its id
    r = subprocess.run([sys.executable, str(tool), "--types", "UNKNOWN_52500", str(path)],
                       capture_output=True, text=True, timeout=60, env={**os.environ, "MAVLINK20": "1"})
    assert r.returncode == 0 and "UNKNOWN_52500" in r.stdout, r.stderr
