"""Estimator: convergence on closed-form motions, latency compensation, stale/jump/invalid handling,
joint angles from relative rotations."""

import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from famdq_link.estimator import Estimator, joint_angles
from famdq_link.flight_config import EstimatorConfig, MocapConfig
from famdq_link.frames import expm_so3, rot_to_quat, rot_x, rot_y, rot_z, rotation_angle


@dataclass
class Body:          # field-compatible with famdq_link.mocap.RigidBodySample
    name: str
    p_w: np.ndarray
    q_wb: np.ndarray
    valid: bool = True


@dataclass
class Frame:         # field-compatible with famdq_link.mocap.MocapFrame
    t_capture_s: float
    t_received_s: float
    frame_number: int
    bodies: dict = field(default_factory=dict)


def frame(n, t_cap, p, R, latency=0.003, **others):
    bodies = {"frame": Body("frame", np.asarray(p, float), rot_to_quat(R))}
    for name, (pp, RR) in others.items():
        bodies[name] = Body(name, np.asarray(pp, float), rot_to_quat(RR))
    return Frame(t_cap, t_cap + latency, n, bodies)


def make(**kw):
    kw.setdefault("freeze_count", 10**6)     # most tests feed noise-free (hence repeated) poses
    return Estimator(EstimatorConfig(**kw), MocapConfig())


def test_constant_velocity_with_noise_and_latency():
    rng = np.random.default_rng(1)
    est = make()
    v = np.array([0.3, -0.2, 0.1])
    p0 = np.array([0.0, 0.0, 1.0])
    rate, lat = 240.0, 0.004
    errs_p, errs_v = [], []
    for n in range(480):
        t = n / rate
        est.update(frame(n, t, p0 + v * t + rng.normal(0, 0.0002, 3), np.eye(3), latency=lat))
        now = t + lat                                       # the controller asks at arrival time
        state, health = est.estimate(now)
        if n > 240:
            errs_p.append(state.p_w - (p0 + v * now))     # against the truth *now*, not at capture
            errs_v.append(state.v_w - v)
    assert health.fresh and health.counters["accepted"] == 480
    bias = np.linalg.norm(np.mean(errs_p, axis=0))
    assert bias < 0.0003                 # latency compensated: uncompensated, the bias is |v|·4 ms = 1.5 mm
    assert np.sqrt(np.mean(np.sum(np.square(errs_p), axis=1))) < 0.0007
    assert np.sqrt(np.mean(np.sum(np.square(errs_v), axis=1))) < 0.07   # raw differencing: 0.2 mm·√2·240·√3 ≈ 0.12


def test_uncompensated_latency_would_fail_the_same_bound():
    est = make()
    v = np.array([0.3, -0.2, 0.1])
    for n in range(240):
        est.update(frame(n, n / 240, v * n / 240, np.eye(3), latency=0.004))
    now = 239 / 240 + 0.004
    state, _ = est.estimate(now)
    assert np.linalg.norm(state.p_w - v * now) < 1e-4
    assert np.linalg.norm(v * (239 / 240) - v * now) > 0.0014


def test_body_rates_from_a_steady_rotation():
    est = make()
    w_b = np.array([0.4, -0.3, 1.0])                      # rad/s in the body frame
    R0 = rot_z(0.3) @ rot_x(0.1)
    for n in range(480):
        t = n / 240
        est.update(frame(n, t, [0, 0, 1], R0 @ expm_so3(w_b * t)))
    now = 479 / 240 + 0.003
    state, _ = est.estimate(now)
    np.testing.assert_allclose(state.omega_b, w_b, atol=0.01)
    assert rotation_angle(state.R_wb, R0 @ expm_so3(w_b * now)) < 1e-3


def test_stale_after_the_threshold_and_prediction_capped():
    est = make(stale_s=0.05, max_predict_s=0.2)
    v = np.array([1.0, 0.0, 0.0])
    for n in range(100):
        est.update(frame(n, n / 100, v * n / 100, np.eye(3)))
    t_last = 0.99
    assert est.estimate(t_last + 0.04)[1].fresh
    s, h = est.estimate(t_last + 0.06)
    assert not h.fresh and h.age_s == pytest.approx(0.06)
    s, h = est.estimate(t_last + 5.0)                      # prediction fades to rest over max_predict_s:
    assert s.p_w[0] == pytest.approx(t_last + 0.2 / 2, abs=1e-3)   # p0 + v·H/2
    assert np.linalg.norm(s.v_w) == 0.0 and np.linalg.norm(s.omega_b) == 0.0
    s, _ = est.estimate(t_last + 0.1)                      # half way: v at half, p0 + v(h − h²/2H)
    assert s.v_w[0] == pytest.approx(0.5, abs=1e-3) and s.p_w[0] == pytest.approx(t_last + 0.075, abs=1e-3)
    assert est.update(est_frame := frame(99, 0.99, [0, 0, 0], np.eye(3))) is False   # same frame number: no news
    assert est_frame.frame_number == 99


def test_jump_rejected_then_reinitialised_when_it_persists():
    est = make(jump_m=0.1, jump_reinit_count=5)
    for n in range(50):
        est.update(frame(n, n / 100, [0, 0, 1], np.eye(3)))
    assert est.update(frame(50, 0.50, [0.5, 0, 1], np.eye(3))) is False
    s, h = est.estimate(0.5)
    assert h.jumping and h.counters["jumps"] == 1
    assert np.linalg.norm(s.p_w - [0, 0, 1]) < 1e-3         # the jump did not enter the estimate
    assert est.update(frame(51, 0.51, [0, 0, 1], np.eye(3)))    # back to normal
    assert not est.estimate(0.51)[1].jumping
    for k in range(5):                                     # a persistent, self-consistent offset …
        est.update(frame(52 + k, 0.52 + k / 100, [0.5, 0, 1], np.eye(3)))
    s, h = est.estimate(0.57)
    assert h.counters["reinit"] == 1 and np.linalg.norm(s.p_w - [0.5, 0, 1]) < 1e-3   # … is accepted


def test_attitude_jump_rejected():
    est = make(jump_rad=0.3)
    for n in range(20):
        est.update(frame(n, n / 100, [0, 0, 1], np.eye(3)))
    assert not est.update(frame(20, 0.2, [0, 0, 1], rot_x(1.0)))
    assert rotation_angle(est.estimate(0.2)[0].R_wb, np.eye(3)) < 1e-6


def test_invalid_nonfinite_and_out_of_order_are_counted_and_ignored():
    est = make()
    assert est.estimate(0.0) == (None, est.health) and not est.health.initialized
    est.update(frame(0, 0.0, [0, 0, 1], np.eye(3)))
    bad = frame(1, 0.01, [np.nan, 0, 1], np.eye(3))
    assert not est.update(bad)
    gone = frame(2, 0.02, [0, 0, 1], np.eye(3))
    gone.bodies["frame"].valid = False
    assert not est.update(gone)
    missing = Frame(0.03, 0.033, 3, {})
    assert not est.update(missing)
    assert not est.update(frame(4, -0.5, [0, 0, 1], np.eye(3)))      # captured before the last one
    c = est.health.counters
    assert c["invalid"] == 3 and c["out_of_order"] == 1 and c["accepted"] == 1
    s, _ = est.estimate(0.04)
    assert np.all(np.isfinite(s.p_w)) and np.all(np.isfinite(s.R_wb))


@pytest.mark.parametrize("theta1, phi1, theta2, phi2", [(0.3, -0.2, 0.5, 0.4), (-1.0, 0.6, 0.2, -0.7), (0, 0, 0, 0)])
def test_joint_angles_from_telemetry_and_ee_body(theta1, phi1, theta2, phi2):
    R_we = rot_z(0.7) @ rot_x(0.1)
    R_wb = R_we @ rot_y(theta1)                             # MODEL.md: R_b^e = R_y(θ1)
    R_w1 = R_we @ rot_y(theta1) @ rot_x(phi1)
    R_w2 = R_we @ rot_y(theta2) @ rot_x(phi2)
    assert joint_angles(R_we, R_w1) == pytest.approx((phi1, theta1), abs=1e-12)
    est = make()
    est.set_module_attitude(0, R_w1, 0.0)
    est.set_module_attitude(1, R_w2, 0.0)
    est.update(frame(0, 0.0, [0, 0, 1], R_wb, end_effector=([0, 0, 1], R_we)))
    s, h = est.estimate(0.003)
    assert h.ee_source == "body" and h.module_sources == ("telemetry", "telemetry")
    assert rotation_angle(s.R_we, R_we) < 1e-9
    assert s.phi_rad == pytest.approx((phi1, phi2), abs=1e-9)
    assert s.theta_rad == pytest.approx((theta1, theta2), abs=1e-9)


def test_ee_from_servo_and_modules_from_mocap():
    theta1 = 0.4
    R_we = rot_z(-0.5)
    R_wb = R_we @ rot_y(theta1)
    R_w1, R_w2 = R_wb @ rot_x(0.2), R_we @ rot_y(0.1) @ rot_x(-0.3)
    est = Estimator(EstimatorConfig(freeze_count=10**6), MocapConfig(ee_attitude="servo"))
    est.set_servo_angle(theta1)
    est.update(frame(0, 0.0, [0, 0, 1], R_wb, module1=([0, -0.275, 1], R_w1), module2=([0, 0.275, 1], R_w2)))
    s, h = est.estimate(0.003)
    assert h.ee_source == "servo" and h.module_sources == ("mocap", "mocap")
    assert rotation_angle(s.R_we, R_we) < 1e-9
    assert s.phi_rad == pytest.approx((0.2, -0.3), abs=1e-9)
    assert s.theta_rad == pytest.approx((theta1, 0.1), abs=1e-9)
    # telemetry that went stale is not used
    est.set_module_attitude(0, np.eye(3), 0.0)
    assert est.estimate(0.5)[1].module_sources[0] == "mocap"


def test_body_rate_follows_a_fast_swing_about_the_rod():
    """The frame swings ±20° at 2.5 Hz about y (peak 5.5 rad/s): the rate estimate, against the truth at
    the capture instant, stays within 8 % rms with 1 mrad mocap noise (≈ 10 % of the rms rate)."""
    rng = np.random.default_rng(0)
    est = make()
    A, f = math.radians(20.0), 2.5
    errs, rates = [], []
    for n in range(720):
        t = n / 240
        R = rot_y(A * math.sin(2 * math.pi * f * t)) @ expm_so3(rng.normal(0, 0.001, 3))
        est.update(frame(n, t, [0, 0, 1], R, latency=0.004))
        w = A * 2 * math.pi * f * math.cos(2 * math.pi * f * t)
        if n > 120:
            errs.append(est.estimate(t)[0].omega_b[1] - w)      # asked at the capture instant
            rates.append(w)
    assert np.sqrt(np.mean(np.square(errs))) < 0.08 * np.sqrt(np.mean(np.square(rates)))


def test_stale_mocap_falls_back_on_module1_attitude_and_gyro():
    est = make(stale_s=0.05)
    phi1 = 0.3
    R_wb0 = rot_z(0.2)
    for n in range(50):
        t = n / 100
        est.set_module_attitude(0, R_wb0 @ rot_x(phi1), t)
        est.update(frame(n, t, [0, 0, 1], R_wb0))
    s, h = est.estimate(0.49)
    assert h.fresh and h.attitude_source == "mocap" and s.phi_rad[0] == pytest.approx(phi1, abs=1e-9)
    # mocap stops; the frame keeps turning and module-1 reports it (hinge unchanged)
    R_wb1 = rot_z(0.2) @ rot_y(0.4)
    w_1 = np.array([0.0, 1.5, 0.0])                      # module-1 gyro, F_1
    est.set_module_attitude(0, R_wb1 @ rot_x(phi1), 0.80, w_1)
    s, h = est.estimate(0.82)
    assert not h.fresh and h.attitude_source == "module1"
    assert rotation_angle(s.R_wb, R_wb1) < 1e-9
    np.testing.assert_allclose(s.omega_b, rot_x(phi1) @ w_1, atol=1e-12)
    assert est.estimate(2.0)[1].attitude_source == "mocap"       # telemetry stale too: prediction only


def test_frozen_stream_goes_stale():
    est = make(freeze_count=5, stale_s=0.05)
    rng = np.random.default_rng(2)
    for n in range(20):
        est.update(frame(n, n / 100, [0, 0, 1] + rng.normal(0, 2e-4, 3), np.eye(3)))
    frozen = frame(20, 0.20, [0.1, 0, 1], np.eye(3))
    for n in range(20, 40):                      # frames keep coming, the pose does not change
        est.update(Frame(n / 100, n / 100 + 0.003, n, dict(frozen.bodies)))
    s, h = est.estimate(0.40)
    assert h.frozen and not h.fresh and h.counters["frozen"] == 1
    assert h.age_s == pytest.approx(0.40 - 0.24, abs=1e-9)   # the first 4 repeats still counted
    est.update(frame(40, 0.40, [0.1, 0, 1.0001], np.eye(3)))  # moving again
    assert est.estimate(0.40)[1].fresh and not est.health.frozen


def test_no_reinit_on_a_jump_in_flight():
    est = make(jump_m=0.1, jump_reinit_count=5, stale_s=0.05)
    for n in range(20):
        est.update(frame(n, n / 100, [0, 0, 1], np.eye(3)))
    est.allow_reinit = False                  # flying: a persistent jump is a mocap fault
    for k in range(20):
        est.update(frame(20 + k, 0.2 + k / 100, [0.5, 0, 1], np.eye(3)))
    s, h = est.estimate(0.40)
    assert h.counters["reinit"] == 0 and h.jumping and not h.fresh
    assert np.linalg.norm(s.p_w - [0, 0, 1]) < 1e-3


def test_a_source_that_never_jittered_is_not_frozen():
    est = make(freeze_count=5)
    for n in range(50):                            # a noise-free emulator serving a vehicle at rest
        est.update(frame(n, n / 100, [0, 0, 0.1], np.eye(3)))
    s, h = est.estimate(0.49)
    assert h.fresh and not h.frozen and h.counters["frozen"] == 0


# ---- the float helpers of the hot path against the numpy reference (famdq_link.frames) -------------

from hypothesis import given, settings                 # noqa: E402
from hypothesis import strategies as st                # noqa: E402

from famdq_link import estimator as est_mod           # noqa: E402
from famdq_link.frames import logm_so3, quat_to_rot   # noqa: E402

_rv = st.lists(st.floats(-3.1, 3.1), min_size=3, max_size=3)


@settings(max_examples=200, deadline=None)
@given(_rv, _rv, st.lists(st.floats(-2.0, 2.0), min_size=4, max_size=4).filter(lambda q: sum(c * c for c in q) > 1e-6))
def test_float_rotation_helpers_equal_the_numpy_reference(rv, rv2, q):
    np.testing.assert_allclose(est_mod._expm(*rv), expm_so3(rv), atol=1e-12)
    np.testing.assert_allclose(est_mod._expm(*(1e-13 * np.array(rv))), expm_so3(1e-13 * np.array(rv)), atol=1e-15)
    R, R2 = expm_so3(rv), expm_so3(rv2)
    np.testing.assert_allclose(est_mod._logm(R.tolist()), logm_so3(R), atol=1e-9)    # also near π (→ logm_so3)
    np.testing.assert_allclose(est_mod._quat_to_rot(*q), quat_to_rot(np.array(q)), atol=1e-12)
    assert est_mod._joint_angles(R.tolist(), R2.tolist()) == pytest.approx(joint_angles(R, R2), abs=1e-12)


def test_state_holds_fresh_arrays_and_bad_telemetry_is_ignored():
    est = make()
    R_w1 = rot_x(0.2)
    est.set_module_attitude(0, R_w1, 0.0, np.array([0.0, 0.1, 0.0]))
    est.set_module_attitude(1, np.full((3, 3), np.nan), 0.0)           # non-finite: ignored
    est.set_module_attitude(1, [[1.0, 0.0], [0.0, 1.0]], 0.0)          # malformed: ignored
    est.update(frame(0, 0.0, [0, 0, 1], np.eye(3)))
    s, h = est.estimate(0.003)
    assert h.module_sources == ("telemetry", "frame")
    for name in ("p_w", "v_w", "R_wb", "omega_b", "R_we", "R_w1", "R_w2"):
        assert isinstance(getattr(s, name), np.ndarray)
    np.testing.assert_allclose(s.R_w1, R_w1, atol=1e-15)
    s.R_wb[0, 0] = 7.0                                                  # a caller's edit does not reach the filter
    assert est.estimate(0.003)[0].R_wb[0, 0] == pytest.approx(1.0)
