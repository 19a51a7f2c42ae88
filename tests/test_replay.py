"""`famdq replay` (famdq_link/telemetry/replay.py, tlog_frames.py): a real two-module .tlog converted into a
recording with the live stream's entities and the geometry's closed forms; bad files exit 2. Never spawns a viewer."""

import math

import numpy as np
import pytest

from famdq_link.cli import main
from famdq_link.telemetry import entities as E
from famdq_link.thrust_curve import newtons_from_normalized
from famdq_link.vehicle import load_vehicle

from test_tlog import record_exchange                 # the same real exchange (ModuleLink ↔ ModuleFC over UDP)
from test_telemetry_sink import column, read_rows


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    d = tmp_path_factory.mktemp("replay")
    tlog, stats, snaps = record_exchange(d, sim_s=1.5)
    out = d / "replayed.rrd"
    return tlog, out, main(["replay", str(tlog), "--out", str(out)]), snaps


@pytest.fixture(autouse=True)
def _home(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))          # the rerun binary writes under HOME


def test_tlog_becomes_a_recording_with_the_live_entities(converted):
    _, out, code, _ = converted
    assert code == 0 and out.is_file()
    rows = read_rows(out)
    n = rows["/world/module1"][0]
    assert 60 <= n <= 80                                # 1.5 s sampled at 50 Hz, from the first message with a pose
    carried = (*E.BODY_PATHS, *E.THRUST_ARROWS, E.THRUST, E.JOINT_ANGLES, E.SERVO_ANGLE, E.FF_TORQUE, E.LATENCY, E.LOSS)
    for entity in carried:
        assert rows.get(entity, [0])[0] > 0.8 * n, (entity, rows.get(entity))
    for static in ("/world/frame/rod", "/world/module1/rotors"):
        assert rows[static][1] == 1
    # not in a .tlog: the reference and the tracking errors
    assert rows.get(E.REFERENCE, [0])[0] == 0 and rows.get(E.POSITION_ERROR, [0])[0] == 0
    texts = [t for row in column(out, E.EVENTS, "TextLog:text") for t in row]
    assert any("module2: module two says hello" in t for t in texts)
    assert any("[mode] module1 mode" in t for t in texts)


def test_poses_and_joint_angles_match_the_closed_form(converted):
    _, out, _, _ = converted
    v = load_vehicle()
    frame_p = column(out, "/world/frame", "Transform3D:translation")
    assert np.allclose(frame_p[-1], [0.0, 0.0, 1.0], atol=1e-6)            # midpoint of the modules' mocap poses
    m2 = column(out, "/world/module2", "Transform3D:translation")
    assert np.allclose(m2[-1], [0.0, v.geometry.arm_length_m, 1.0], atol=1e-6)
    # frame level, module-1 = R_x(0.1), module-2 = R_x(−0.2), servo 0.3 rad → φ1 0.1, θ1 0.3, θ2 0.3, φ2 −0.2
    # (MODEL.md: R_w1 = R_we R_y(θ1) R_x(φ1), R_w2 = R_we R_y(θ2) R_x(φ2)); the FC reports its estimate
    joints = np.array(column(out, E.JOINT_ANGLES, "Scalars:scalars")[-1])
    assert np.allclose(joints, np.degrees([0.1, 0.3, -0.2, 0.3]), atol=0.5), joints
    servo = column(out, E.SERVO_ANGLE, "Scalars:scalars")[-1]
    assert math.isclose(servo[0], math.degrees(0.3), rel_tol=1e-4)
    thrust = column(out, E.THRUST, "Scalars:scalars")[-1]
    expect = [newtons_from_normalized(u, v.rotor.max_thrust_n) for u in (0.2, 0.3)]
    assert np.allclose(thrust, expect, rtol=1e-5)
    arrow = np.array(column(out, E.THRUST_ARROWS[0], "Arrows3D:vectors")[-1][0])
    R1 = np.array([[1, 0, 0], [0, math.cos(0.1), -math.sin(0.1)], [0, math.sin(0.1), math.cos(0.1)]])
    assert np.allclose(arrow, 0.1 * expect[0] * R1[:, 2], atol=1e-5)         # f R_1,d e3 at 0.1 m/N
    tau = column(out, E.FF_TORQUE, "Scalars:scalars")[-1]
    assert math.isclose(tau[0], 0.01, rel_tol=1e-5)


def test_link_health_from_the_log_matches_the_live_link(converted):
    _, out, _, snaps = converted
    lat = np.array(column(out, E.LATENCY, "Scalars:scalars")[-1])   # ms
    loss = np.array(column(out, E.LOSS, "Scalars:scalars")[-1])
    for i in range(2):
        assert snaps[i].rtt_s == snaps[i].rtt_s                     # the live link measured a round trip
        assert math.isclose(lat[i], 1e3 * snaps[i].rtt_s / 2, abs_tol=1e-3)
        assert loss[i] == pytest.approx(snaps[i].loss_fraction, abs=1e-9)


def test_replay_uses_the_sim_time_timeline_of_a_lockstep_log(converted):
    from rerun.chunk import RrdReader
    _, out, _, _ = converted
    names = set()
    for ch in RrdReader(str(out)).stream().collect().stream().to_chunks():
        names |= set(ch.timeline_names) if not ch.is_static else set()
    assert names == {"sim_time"}


def test_missing_file_exits_2_naming_it(tmp_path, capsys):
    assert main(["replay", str(tmp_path / "nope.tlog"), "--out", str(tmp_path / "x.rrd")]) == 2
    assert "nope.tlog" in capsys.readouterr().err


def test_garbage_tlog_exits_2_naming_it(tmp_path, capsys):
    bad = tmp_path / "garbage.tlog"
    bad.write_bytes(b"\x00" * 8 + b"not mavlink at all, sorry" * 4)
    assert main(["replay", str(bad), "--out", str(tmp_path / "x.rrd")]) == 2
    err = capsys.readouterr().err
    assert "garbage.tlog" in err and "not a MAVLink .tlog" in err
    assert not (tmp_path / "x.rrd").exists()


def test_garbage_rrd_and_wrong_extension_exit_2(tmp_path, capsys):
    bad = tmp_path / "broken.rrd"
    bad.write_bytes(b"definitely not a rerun file")
    assert main(["replay", str(bad)]) == 2                       # refused before any viewer starts
    assert "broken.rrd" in capsys.readouterr().err
    other = tmp_path / "flight.csv"
    other.write_text("t,x\n")
    assert main(["replay", str(other)]) == 2
    assert "flight.csv" in capsys.readouterr().err


def test_out_with_an_rrd_input_is_refused(tmp_path, converted, capsys):
    _, out, _, _ = converted
    assert main(["replay", str(out), "--out", str(tmp_path / "y.rrd")]) == 2
    assert "--out" in capsys.readouterr().err


def _packed(mav, msg):
    msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return msg


def test_loss_and_latency_from_the_log_closed_form():
    """Module 1 sends 200 heartbeats with every 10th lost on the way; a TIMESYNC round trip of 30 ms."""
    from famdq_link.mavlink import FamdqMAVLink
    from famdq_link.telemetry.tlog_frames import TlogFrames
    conv = TlogFrames(load_vehicle(), rate_hz=10.0)
    fc = FamdqMAVLink(None, srcSystem=1, srcComponent=1)
    comp = FamdqMAVLink(None, srcSystem=245, srcComponent=191)
    for k in range(200):
        msg = _packed(fc, fc.heartbeat_encode(2, 12, 0, 0, 4))
        if k % 10 != 9:                                   # the 10th, 20th, … never arrive
            conv.add(0.01 * k, msg)
    conv.add(2.0, _packed(comp, comp.timesync_encode(0, 123456)))
    conv.add(2.03, _packed(fc, fc.timesync_encode(999, 123456)))
    conv.add(2.1, _packed(fc, fc.heartbeat_encode(2, 12, 0, 0, 4)))
    conv.finish(2.1)                                      # a last sample after the last message
    f = conv.frames[-1]
    assert f.t_s == 2.1
    assert f.loss[0] == pytest.approx(20 / (182 + 20))     # 180 + 2 arrived; 20 gaps in module 1's sequence
    assert f.latency_s[0] == pytest.approx(0.015)
    assert math.isnan(f.loss[1]) and math.isnan(f.latency_s[1])     # nothing from module 2
    kinds = [e[2] for e in conv.events]
    assert kinds == ["disarmed", "mode"]                    # the first heartbeat says so; no change after


def test_odometry_is_attributed_by_the_sending_links_sequence():
    from famdq_link.mavlink import FamdqMAVLink
    from famdq_link.telemetry.tlog_frames import TlogFrames
    conv = TlogFrames(load_vehicle(), rate_hz=10.0)
    links = [FamdqMAVLink(None, srcSystem=245, srcComponent=191) for _ in range(2)]   # one mavlink object per link
    links[1].seq = 100
    nan = float("nan")
    for k in range(5):
        for i, mav in enumerate(links):
            conv.add(0.1 * k, _packed(mav, mav.set_attitude_target_encode(0, i + 1, 1, 0, [1, 0, 0, 0], 0, 0, 0, 0.5)))
            y_ned = -0.275 if i == 0 else 0.275               # NED x = ENU y
            conv.add(0.1 * k, _packed(mav, mav.odometry_encode(0, 1, 8, y_ned, 0.0, -1.0, [1, 0, 0, 0], 0, 0, 0,
                                                               nan, nan, nan, [nan] * 21, [nan] * 21, 0, 6, 0)))
    assert conv.counters["odometry_unattributed"] == 0
    assert np.allclose(conv._p_w[0], [0.0, -0.275, 1.0]) and np.allclose(conv._p_w[1], [0.0, 0.275, 1.0])
    links[1].seq = links[0].seq                                # both links at the same number: ambiguous
    conv.add(0.6, _packed(links[0], links[0].set_attitude_target_encode(0, 1, 1, 0, [1, 0, 0, 0], 0, 0, 0, 0.5)))
    conv.add(0.6, _packed(links[1], links[1].set_attitude_target_encode(0, 2, 1, 0, [1, 0, 0, 0], 0, 0, 0, 0.5)))
    conv.add(0.6, _packed(links[0], links[0].odometry_encode(0, 1, 8, 5.0, 5.0, -1.0, [1, 0, 0, 0], 0, 0, 0, nan, nan,
                                                              nan, [nan] * 21, [nan] * 21, 0, 6, 0)))
    assert conv.counters["odometry_unattributed"] == 1     # skipped, not guessed
    assert np.allclose(conv._p_w[0], [0.0, -0.275, 1.0])
