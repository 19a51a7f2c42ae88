"""TelemetryFrame (famdq_link/telemetry/frame.py): the flat row, its vectorised conversions against
famdq_link.frames, and frame_from_controller against MODEL.md's closed forms."""

import math
import time
from types import SimpleNamespace

import numpy as np
import pytest

from famdq_link.frames import expm_so3, logm_so3, rot_to_quat, rot_x, rot_y, rot_z
from famdq_link.state import GlobalCommand, ModuleSetpoint, VehicleState
from famdq_link.telemetry.frame import (ROW_LEN, TelemetryFrame, columns, derived_columns, frame_from_controller,
                                        quats_from_rots, rotvecs)


def _grid_rotations():
    """A grid of attitudes with the awkward ones: identity, 180° about axes and diagonals, near-π."""
    Rs = [np.eye(3)]
    for axis in ([1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -1, 0], [0, 1, -1], [1, 1, 1], [-1, 2, 0.5]):
        a = np.asarray(axis, float) / np.linalg.norm(axis)
        for ang in (1e-9, 0.1, 1.0, 2.0, math.pi - 1e-6, math.pi):
            Rs.append(expm_so3(a * ang))
    rng = np.random.default_rng(3)
    Rs += [expm_so3(rng.normal(0, 2, 3)) for _ in range(200)]
    return np.stack(Rs)


def test_quaternions_match_the_reference_conversion_up_to_sign():
    Rs = _grid_rotations()
    q = quats_from_rots(Rs)
    for R, qi in zip(Rs, q):
        ref = rot_to_quat(R)
        assert np.allclose(qi, ref, atol=1e-9) or np.allclose(qi, -ref, atol=1e-9), (R, qi, ref)
        assert qi[0] >= 0
    bad = np.full((2, 3, 3), np.nan)
    assert np.isnan(quats_from_rots(bad)).all()


def test_rotation_vectors_match_logm_away_from_and_at_pi():
    Rs = _grid_rotations()
    v = rotvecs(Rs)
    for R, vi in zip(Rs, v):
        ref = logm_so3(R)
        near_pi = np.linalg.norm(ref) > math.pi - 1e-3
        # within 1e-3 rad of π the axis comes from logm_so3's symmetric-part branch, good to ≈1e-4 there
        assert np.allclose(expm_so3(vi), R, atol=1e-3 if near_pi else 1e-9), (R, vi)
        assert near_pi or np.allclose(vi, ref, atol=1e-9)


def test_fields_are_views_of_one_row():
    f = TelemetryFrame(1.5, "track")
    assert f.row.shape == (ROW_LEN,) and np.isnan(f.row).all()
    f.thrust_n[1] = 2.0
    f.servo_rad = 0.25
    f.R_w[2] = rot_x(0.3)
    rows = np.stack([f.row, TelemetryFrame(2.0).row])
    assert columns(rows, "thrust_n")[0, 1] == 2.0 and columns(rows, "servo_rad")[0] == 0.25
    assert np.allclose(columns(rows, "R_w")[0, 2], rot_x(0.3))
    assert np.allclose(f.q_wb[2], rot_to_quat(rot_x(0.3)))


def _controller(t_s=2.0):
    L = 0.275
    R_we = rot_z(0.4) @ rot_x(0.05)
    th1, th2, ph1, ph2 = 0.2, -0.1, 0.3, -0.25
    R_wb = R_we @ rot_y(th1)                                        # MODEL.md: R_b^e = R_y(θ1)
    state = VehicleState(t_s=t_s, p_w=np.array([0.5, -0.2, 1.0]), v_w=np.zeros(3), R_wb=R_wb, omega_b=np.zeros(3),
                         R_we=R_we, phi_rad=(ph1, ph2), theta_rad=(th1, th2),
                         R_w1=R_we @ rot_y(th1) @ rot_x(ph1), R_w2=R_we @ rot_y(th2) @ rot_x(ph2))
    ref = SimpleNamespace(p_w=np.array([0.5, -0.25, 1.02]), R_we=rot_z(0.4))
    sps = (ModuleSetpoint(R_wi_d=rot_x(0.1), thrust_n=1.5, thrust_norm=0.4, tau_ff_nm=0.03),
           ModuleSetpoint(R_wi_d=rot_y(-0.2), thrust_n=1.2, thrust_norm=0.3))
    cmd = GlobalCommand(t_s=t_s, modules=sps, servo_angle_rad=th1)
    links = [SimpleNamespace(stats=SimpleNamespace(rtt_mean_s=0.024, loss_fraction=0.02)),
             SimpleNamespace(stats=SimpleNamespace(rtt_mean_s=float("nan"), loss_fraction=0.0))]
    return SimpleNamespace(clock=SimpleNamespace(now_s=lambda: t_s), vehicle=None, last_state=state,
                           last_output=SimpleNamespace(reference=ref), last_command=cmd, links=links,
                           phase="track"), L


def test_frame_from_controller_closed_forms():
    ctrl, L = _controller()
    f = frame_from_controller(ctrl, arm_length_m=L)
    s = ctrl.last_state
    y_b = s.R_wb[:, 1]
    assert f.t_s == 2.0 and f.phase == "track"
    assert np.allclose(f.p_w, [s.p_w, s.p_w - L * y_b, s.p_w + L * y_b, s.p_w])      # modules at ∓L y_b
    assert np.allclose(f.R_w, [s.R_wb, s.R_w1, s.R_w2, s.R_we])
    assert np.allclose(f.joint_rad, [0.3, 0.2, -0.25, -0.1])
    assert np.allclose(f.thrust_n, [1.5, 1.2])
    assert np.allclose(f.thrust_w[0], 1.5 * rot_x(0.1)[:, 2]) and np.allclose(f.thrust_w[1], 1.2 * rot_y(-0.2)[:, 2])
    assert f.servo_rad == 0.2 and f.tau_ff_nm == 0.03
    assert np.allclose(f.latency_s[0], 0.012) and math.isnan(f.latency_s[1])
    assert np.allclose(f.loss, [0.02, 0.0])
    d = derived_columns(f.row[None])
    assert np.allclose(d["position_error_m"][0], [0.0, 0.05, -0.02])                   # estimate − reference
    assert np.allclose(d["attitude_error_deg"][0], [math.degrees(0.05), 0.0, 0.0], atol=1e-9)   # R_refᵀ R_we = R_x(0.05)


def test_given_errors_are_kept_and_unknown_stay_unknown():
    ctrl, L = _controller()
    f = frame_from_controller(ctrl, arm_length_m=L)
    f.position_error_m = [0.1, 0.2, 0.3]                                # e.g. from the plant's truth
    g = TelemetryFrame(0.0)                                             # before any estimate
    d = derived_columns(np.stack([f.row, g.row]))
    assert np.allclose(d["position_error_m"][0], [0.1, 0.2, 0.3])
    assert np.isnan(d["position_error_m"][1]).all() and np.isnan(d["attitude_error_deg"][1]).all()
    assert np.isnan(d["q_wb"][1]).all()


def test_building_a_frame_is_cheap():
    ctrl, L = _controller()
    for _ in range(200):
        frame_from_controller(ctrl, arm_length_m=L)
    n = 2000
    t0 = time.process_time()
    for _ in range(n):
        frame_from_controller(ctrl, arm_length_m=L)
    per_us = (time.process_time() - t0) / n * 1e6
    assert per_us < 100, per_us          # ≈ 15 µs unloaded; generous for a shared machine


def test_capture_then_frame_equals_the_direct_frame():
    from famdq_link.telemetry.frame import capture
    ctrl, L = _controller()
    direct = frame_from_controller(ctrl, arm_length_m=L)
    later = capture(ctrl, arm_length_m=L).to_frame()
    assert later.t_s == direct.t_s and later.phase == direct.phase
    assert np.array_equal(np.isnan(later.row), np.isnan(direct.row))
    assert np.allclose(later.row[~np.isnan(later.row)], direct.row[~np.isnan(direct.row)])


def test_open_telemetry_wires_sink_tlog_and_links(tmp_path):
    """The one call a flight process makes: real UDP links hooked into the .tlog, ticks into the .rrd."""
    import os
    os.environ["MAVLINK20"] = "1"
    from famdq_link.clock import SimClock
    from famdq_link.mavlink import local_port, open_connection
    from famdq_link.supervisor import Event
    from famdq_link.telemetry.live import open_telemetry
    from famdq_link.telemetry.tlog import read_tlog
    from famdq_link.vehicle import load_vehicle
    from test_telemetry_sink import read_rows

    clock = SimClock(0.0)
    central = open_connection("udpin:127.0.0.1:0", source_system=245, source_component=191)
    fc = open_connection(f"udpout:127.0.0.1:{local_port(central)}", source_system=1)
    try:
        tel = open_telemetry(tmp_path / "f.rrd", clock=clock, links=[central], tlog_path=tmp_path / "f.tlog",
                             timeline="flight_time", recording_id="rt", vehicle=load_vehicle(),
                             epoch_unix_s=1.7e9)
        fc.mav.heartbeat_send(2, 12, 0, 0, 4)
        deadline = time.monotonic() + 5.0
        while central.recv_msg() is None and time.monotonic() < deadline:
            time.sleep(0.005)
        ctrl, _ = _controller(t_s=0.5)
        for _ in range(3):
            tel.on_tick(ctrl)
        tel.on_event(Event(0.5, "warning", "failsafe", "test"))
        stats = tel.close()
    finally:
        central.close()
        fc.close()
    assert stats["sink"]["frames_logged"] == 3 and stats["tlog"]["incoming"] == 1 and stats["errors"] == 0
    (t_unix, msg), = list(read_tlog(tmp_path / "f.tlog"))
    assert msg.get_type() == "HEARTBEAT" and t_unix == pytest.approx(1.7e9)
    rows = read_rows(tmp_path / "f.rrd")
    assert rows["/world/module1"][0] == 3 and rows["/events"][0] == 1
    with pytest.raises(ValueError, match="not a .rrd path"):
        open_telemetry("flight.txt", clock=clock)
