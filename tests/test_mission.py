"""Missions: closed forms (circle radius and speed), derivatives consistent with positions,
smoothness at joins, rest at both ends, and clear errors for bad tables."""

import math

import numpy as np
import pytest

from famdq_link.config import ConfigError
from famdq_link.frames import euler_zyx, rotation_angle
from famdq_link.mission import load_mission, mission_from_dict
from famdq_link import trajectories as tj


def _check_derivatives(m, dt=1e-4, step=0.01):
    """v ≈ dp/dt and a ≈ dv/dt by central differences everywhere (incl. joins), and p, v, a continuous."""
    ts = np.arange(0.0, m.duration_s, step)
    prev = None
    for t in ts:
        r0, r1, rm = m.reference(t - dt), m.reference(t + dt), m.reference(t)
        np.testing.assert_allclose((r1.p_w - r0.p_w) / (2 * dt), rm.v_w, atol=2e-3, err_msg=f"v at t={t}")
        np.testing.assert_allclose((r1.v_w - r0.v_w) / (2 * dt), rm.a_w, atol=2e-2, err_msg=f"a at t={t}")
        if prev is not None:
            assert np.linalg.norm(rm.p_w - prev.p_w) < 0.05
            assert np.linalg.norm(rm.v_w - prev.v_w) < 0.05
            assert rotation_angle(rm.R_we, prev.R_we) < 0.05
        prev = rm


def _at_rest(m, t):
    r = m.reference(t)
    assert np.linalg.norm(r.v_w) < 1e-9 and np.linalg.norm(r.a_w) < 1e-9


def test_quintic_and_ramped_phase_closed_forms():
    s, ds, dds = tj.quintic(1.0, 2.0)
    assert s == pytest.approx(0.5) and ds == pytest.approx(1.875 / 2.0) and dds == pytest.approx(0.0)
    assert tj.quintic(3.0, 2.0) == (1.0, 0.0, 0.0)
    # ramp up covers rate·ramp/2, cruise at rate, arrives at total at rest
    rate, ramp, total = 2.0, 1.0, 10.0
    end = tj.ramped_duration(rate, ramp, total)
    assert tj.ramped_phase(ramp, rate, ramp, total)[0] == pytest.approx(rate * ramp / 2)
    assert tj.ramped_phase(2.5, rate, ramp, total)[1] == pytest.approx(rate)
    assert tj.ramped_phase(end, rate, ramp, total) == (total, 0.0, 0.0)
    assert tj.ramped_phase(end - 1e-9, rate, ramp, total)[0] == pytest.approx(total)


@pytest.mark.parametrize("d, v, a", [(0.12, 0.5, 1.0), (2.0, 0.5, 1.0), (1.0, 0.5, None), (0.0, 0.5, 1.0)])
def test_quintic_duration_meets_the_peak_speed_and_the_peak_acceleration(d, v, a):
    """T = max(1.875 d / v, √(10/√3 · d / a)): the quintic's peak speed and peak acceleration, found by sampling
    it, stay within both bounds, and the binding one is met exactly (a short move is acceleration-bound)."""
    T = tj.quintic_duration(d, v, a)
    if d == 0.0:
        assert T == 0.0
        return
    us = np.linspace(0.0, T, 20001)
    _, ds, dds = np.array([tj.quintic(u, T) for u in us]).T
    v_peak, a_peak = d * ds.max(), d * np.abs(dds).max()
    assert v_peak <= v * (1 + 1e-9) and (a is None or a_peak <= a * (1 + 1e-6))
    # the crossover: 1.875 d / v = √(10/√3 · d / a) at d = 10/√3 · v² / (1.875² a) = 0.41 m here
    accel_bound = a is not None and d < 10 / math.sqrt(3) * v * v / (1.875 ** 2 * a)
    if accel_bound:                              # 12 cm at 0.5 m/s alone: 0.45 s, 3.4 m/s²
        assert a_peak == pytest.approx(a, rel=1e-6) and v_peak < v
    else:
        assert v_peak == pytest.approx(v, rel=1e-6)


@pytest.mark.parametrize("fast_m", [0.75, 2.0, 0.2, 0.0])
def test_two_rate_descent_closed_forms(fast_m):
    """Ramp up to `rate`, blend down to `slow_rate` ending exactly fast_m down, then slow for good; continuous
    distance and speed everywhere (the speed is the integral's derivative); a short descent is slow throughout."""
    rate, slow, ramp = 0.3, 0.15, 0.5
    ts = np.arange(0.0, 12.0, 0.001)
    s, v, a = np.array([tj.two_rate_descent(t, fast_m, rate, slow, ramp) for t in ts]).T
    assert np.all(np.diff(s) >= 0.0) and v.max() <= rate + 1e-12 and v[-1] == slow
    np.testing.assert_allclose(np.diff(s) / 0.001, 0.5 * (v[1:] + v[:-1]), atol=2e-4)     # ṡ integrates to s
    np.testing.assert_allclose(np.diff(v) / 0.001, 0.5 * (a[1:] + a[:-1]), atol=5e-3)     # s̈ integrates to ṡ
    if fast_m < (2 * rate + slow) * ramp / 2:                                             # 0.1875 m here
        assert v.max() == pytest.approx(slow)
        return
    assert v.max() == pytest.approx(rate)
    k = int(np.argmax((v == slow) & (ts > ramp)))             # the blend's end: slow from here on, fast_m down
    assert s[k] == pytest.approx(fast_m, abs=2e-4) and np.allclose(v[k:], slow)
    t_end = ramp + (fast_m - rate * ramp / 2 - (rate + slow) * ramp / 2) / rate + ramp
    assert ts[k] == pytest.approx(t_end, abs=2e-3)


def test_circle_matches_the_closed_form():
    m = mission_from_dict({"kind": "circle", "center_m": [0.5, -0.2, 1.0], "radius_m": 0.75, "period_s": 8.0,
                           "laps": 2, "ramp_s": 4.0})
    assert m.duration_s == pytest.approx(2 * 8.0 + 4.0)
    c = np.array([0.5, -0.2, 1.0])
    np.testing.assert_allclose(m.reference(0.0).p_w, c + [0.75, 0, 0], atol=1e-12)
    np.testing.assert_allclose(m.reference(m.duration_s).p_w, c + [0.75, 0, 0], atol=1e-9)
    _at_rest(m, 0.0)
    _at_rest(m, m.duration_s)
    for t in np.linspace(0, m.duration_s, 57):
        r = m.reference(t)
        assert np.linalg.norm(r.p_w - c) == pytest.approx(0.75, abs=1e-12)
        assert r.p_w[2] == pytest.approx(1.0)
        assert rotation_angle(r.R_we, np.eye(3)) < 1e-12   # EE attitude held at zero
    for t in (5.0, 9.0, 13.0):                               # cruise: v = 2πr/P, a = v²/r centripetal
        r = m.reference(t)
        v = 2 * math.pi * 0.75 / 8.0
        assert np.linalg.norm(r.v_w) == pytest.approx(v, rel=1e-9)
        assert np.linalg.norm(r.a_w) == pytest.approx(v * v / 0.75, rel=1e-9)
        np.testing.assert_allclose(r.a_w / np.linalg.norm(r.a_w), -(r.p_w - c) / 0.75, atol=1e-9)
    _check_derivatives(m)


def test_circle_by_duration_and_clockwise():
    m = mission_from_dict({"kind": "circle", "center_m": [0, 0, 1], "radius_m": 0.5, "period_s": 4.0,
                           "duration_s": 12.0, "clockwise": True})
    assert m.duration_s == pytest.approx(12.0)
    r = m.reference(6.0)
    assert np.cross(r.p_w - [0, 0, 1], r.v_w)[2] < 0      # clockwise seen from above


def test_figure8_derivatives_and_shape():
    m = mission_from_dict({"kind": "figure8", "center_m": [0, 0, 1.2], "size_m": [1.0, 0.4], "period_s": 10.0,
                           "laps": 1})
    pts = np.array([m.reference(t).p_w for t in np.linspace(0, m.duration_s, 400)])
    assert pts[:, 0].max() == pytest.approx(1.0, abs=1e-3) and pts[:, 0].min() == pytest.approx(-1.0, abs=1e-3)
    assert pts[:, 1].max() == pytest.approx(0.4, abs=2e-3)
    _at_rest(m, 0.0)
    _at_rest(m, m.duration_s)
    _check_derivatives(m)


def test_attitude_sines_roll_then_yaw_then_coupled():
    m = mission_from_dict({"kind": "attitude", "point_m": [0, 0, 1], "ramp_s": 1.0, "gap_s": 1.0, "segments": [
        {"duration_s": 10.0, "roll": {"amplitude_deg": 20.0, "period_s": 4.0}},
        {"duration_s": 12.0, "yaw": {"amplitude_deg": 30.0, "period_s": 6.0}},
        {"duration_s": 12.0, "roll": {"amplitude_deg": 20.0, "period_s": 4.0},
         "yaw": {"amplitude_deg": 30.0, "period_s": 6.0}}]})
    assert m.duration_s == pytest.approx(10 + 1 + 12 + 1 + 12)
    ts = np.arange(0, m.duration_s, 0.005)
    eul = np.degrees(np.array([euler_zyx(m.reference(t).R_we) for t in ts]))
    first, second, third = ts < 10, (ts > 11) & (ts < 23), ts > 24
    assert np.abs(eul[first, 0]).max() == pytest.approx(20.0, abs=0.05)     # roll 20° …
    assert np.abs(eul[first, 2]).max() < 1e-9                               # … and no yaw
    assert np.abs(eul[second, 2]).max() == pytest.approx(30.0, abs=0.05)
    assert np.abs(eul[second, 0]).max() < 1e-9
    assert np.abs(eul[third, 0]).max() > 19.9 and np.abs(eul[third, 2]).max() > 29.9
    # rest between segments and at both ends; angular rate bounded by the sine's (no steps at joins)
    for t in (0.0, 10.5, 23.5, m.duration_s):
        assert rotation_angle(m.reference(t).R_we, np.eye(3)) < 1e-9
    rates = [rotation_angle(m.reference(t).R_we, m.reference(t + 0.005).R_we) / 0.005 for t in ts]
    peak = math.radians(20) * 2 * math.pi / 4 + math.radians(30) * 2 * math.pi / 6
    assert max(rates) < 1.3 * peak
    for t in ts[::50]:
        np.testing.assert_allclose(m.reference(t).p_w, [0, 0, 1])
    # the angular velocity given (world frame) is the one of R_we: Ṙ Rᵀ = [ω]× by central differences
    from famdq_link.frames import vee
    for t in (2.3, 15.1, 27.7, 30.2):
        r0, r1, rm = m.reference(t - 1e-5), m.reference(t + 1e-5), m.reference(t)
        w_num = vee((r1.R_we - r0.R_we) / 2e-5 @ rm.R_we.T)
        np.testing.assert_allclose(rm.omega_we, w_num, atol=1e-5)


def test_waypoints_rest_at_each_and_respect_speed():
    wps = [{"p_m": [0, 0, 1], "hold_s": 1.0}, {"p_m": [1, 0, 1], "hold_s": 2.0, "yaw_deg": 90.0},
           {"p_m": [1, 1, 1.5]}]
    m = mission_from_dict({"kind": "waypoints", "max_speed_mps": 0.5, "waypoints": wps})
    t1 = 1.0 + tj.quintic_duration(1.0, 0.5)
    np.testing.assert_allclose(m.reference(t1).p_w, [1, 0, 1], atol=1e-12)
    _at_rest(m, t1 + 1.0)
    assert math.degrees(euler_zyx(m.reference(t1 + 1.0).R_we)[2]) == pytest.approx(90.0)
    np.testing.assert_allclose(m.reference(m.duration_s).p_w, [1, 1, 1.5], atol=1e-12)
    speeds = [np.linalg.norm(m.reference(t).v_w) for t in np.arange(0, m.duration_s, 0.01)]
    assert max(speeds) == pytest.approx(0.5, rel=1e-3)
    _check_derivatives(m)


def test_hover_and_clamping():
    m = mission_from_dict({"kind": "hover", "point_m": [0.1, 0.2, 0.9], "duration_s": 5.0, "yaw_deg": 45.0})
    for t in (-1.0, 0.0, 2.5, 99.0):
        r = m.reference(t)
        np.testing.assert_allclose(r.p_w, [0.1, 0.2, 0.9])
        assert math.degrees(euler_zyx(r.R_we)[2]) == pytest.approx(45.0)


@pytest.mark.parametrize("table, key, words", [
    ('kind = "spiral"\n', "mission.kind", "one of"),
    ('kind = "circle"\ncenter_m = [0, 0, 1]\nradius_m = 0.5\nperiod_s = 4.0\nlaps = 1\nduration_s = 9.0\n',
     "mission.laps", "exactly one"),
    ('kind = "circle"\ncenter_m = [0, 0]\nradius_m = 0.5\nperiod_s = 4.0\nlaps = 1\n', "mission.center_m", "3 elements"),
    ('kind = "circle"\ncenter_m = [0, 0, 1]\nradius_m = -0.5\nperiod_s = 4.0\nlaps = 1\n', "mission.radius_m", "> 0"),
    ('kind = "attitude"\npoint_m = [0, 0, 1]\n[[mission.segments]]\nduration_s = 3.0\n', "mission.segments[0]",
     "at least one of roll"),
    ('kind = "hover"\npoint_m = [0, 0, 1]\nduration_s = 5.0\nspeed = 3\n', "mission.speed", "unknown key"),
])
def test_bad_missions_name_the_key(tmp_path, table, key, words):
    p = tmp_path / "m.toml"
    p.write_text("[mission]\n" + table)
    with pytest.raises(ConfigError) as ei:
        load_mission(p)
    assert ei.value.key == key and words in ei.value.reason and ei.value.path == str(p)
    if "[" not in key:          # config.find_line does not locate array-of-tables entries
        assert ei.value.line is not None


def test_top_level_mission_file(tmp_path):
    p = tmp_path / "h.toml"
    p.write_text('kind = "hover"\npoint_m = [0, 0, 1]\nduration_s = 3.0\n')
    assert load_mission(p).duration_s == 3.0
    p.write_text('point_m = [0, 0, 1]\n')
    with pytest.raises(ConfigError, match="kind"):
        load_mission(p)


def test_bundled_example_missions_load_and_stay_in_the_default_geofence():
    from pathlib import Path

    from famdq_link.flight_config import load_flight_config
    fence = load_flight_config().geofence
    files = sorted((Path(__file__).parents[1] / "famdq_link" / "data" / "missions").glob("*.toml"))
    assert {f.stem for f in files} >= {"hover", "circle", "attitude", "waypoints", "figure8"}
    for f in files:
        m = load_mission(f)
        assert m.kind == f.stem and m.duration_s > 0
        for t in np.linspace(0, m.duration_s, 200):
            p = m.reference(t).p_w
            assert all(fence.min_m[k] < p[k] < fence.max_m[k] for k in range(3)), (f.name, t, p)
