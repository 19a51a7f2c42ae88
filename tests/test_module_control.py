"""Module controller (paper §IV-B) and motor allocation: closed forms and invariants."""

import itertools
import math

import numpy as np
import pytest

from famdq_link.frames import expm_so3, quat_to_rot, rot_to_quat, rotation_angle, rot_x, rot_y, rot_z
from famdq_link.module_control import (
    Mixer, ModuleAttitudeController, attitude_errors, effectiveness_matrix, mix, rotor_commands,
)
from famdq_link.thrust_curve import thrust_from_command
from famdq_link.vehicle import load_vehicle

VEH = load_vehicle()
J = np.diag(VEH.mass.module_inertia_kgm2)


def simulate(ctrl, R0, Rd, omega0=np.zeros(3), duration_s=2.5, dt_s=0.002, z_c=None):
    """Ideal rigid body: Ṙ = R[ω]×, Jω̇ = τ − ω×Jω (semi-implicit Euler, exact rotation update)."""
    R, w = R0.copy(), omega0.astype(float).copy()
    Jinv = np.linalg.inv(J)
    for _ in range(int(duration_s / dt_s)):
        tau = ctrl.update(R, w, Rd, None, z_c)
        w = w + dt_s * (Jinv @ (tau - np.cross(w, J @ w)))
        R = R @ expm_so3(w * dt_s)
    return R, w


def test_error_magnitude_is_sine_of_angle_and_sign_is_stabilising():
    Rd = rot_z(0.3)
    for a in (0.1, 1.0, 2.5):
        R = Rd @ rot_x(a)
        e_R, _ = attitude_errors(R, np.zeros(3), Rd, np.zeros(3))
        assert np.allclose(e_R, [math.sin(a), 0, 0], atol=1e-12)
        ctrl = ModuleAttitudeController(VEH, 0.06, 0.006)
        tau = ctrl.update(R, np.zeros(3), Rd)
        assert tau[0] < 0          # pushes back towards R_d
    # e_ω = ω − RᵀR_d ω_d: zero when tracking the desired rate exactly
    R = rot_y(0.4)
    wd = np.array([0.2, -0.1, 0.5])
    _, e_w = attitude_errors(R, wd, R, wd)
    assert np.allclose(e_w, 0.0)


AXES = [np.array(a, float) / np.linalg.norm(a) for a in ([1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -1, 1], [-1, 2, 0.5])]
ANGLES_DEG = [20.0, 90.0, 150.0, 170.0]


@pytest.mark.parametrize("Rd", [np.eye(3), rot_z(2.0) @ rot_x(0.5), rot_y(-0.7) @ rot_z(-2.5)], ids=["I", "zx", "yz"])
def test_converges_from_grid_of_large_errors(Rd):
    ctrl = ModuleAttitudeController(VEH, 0.06, 0.006)
    for axis, ang in itertools.product(AXES if np.allclose(Rd, np.eye(3)) else AXES[1::2], ANGLES_DEG):
        R0 = Rd @ expm_so3(axis * math.radians(ang))
        R, w = simulate(ctrl, R0, Rd)
        assert math.degrees(rotation_angle(R, Rd)) < 0.5, (axis, ang)
        assert np.linalg.norm(w) < 0.02


def test_converges_with_initial_rates():
    ctrl = ModuleAttitudeController(VEH, 0.06, 0.006)
    Rd = rot_x(0.2)
    for w0 in ([3.0, 0, 0], [0, -4.0, 2.0], [1.0, 1.0, -3.0]):
        R, w = simulate(ctrl, rot_y(1.0), Rd, omega0=np.array(w0))
        assert math.degrees(rotation_angle(R, Rd)) < 0.5


def test_antipodal_quaternions_give_identical_torque():
    ctrl = ModuleAttitudeController(VEH, 0.06, 0.006)
    rng = np.random.default_rng(1)
    for _ in range(50):
        q, qd = rng.normal(size=4), rng.normal(size=4)
        w = rng.normal(size=3)
        t1 = ctrl.update(quat_to_rot(q), w, quat_to_rot(qd))
        t2 = ctrl.update(quat_to_rot(-q), w, quat_to_rot(-qd))
        assert np.allclose(t1, t2, atol=1e-14)
        # and the w ≥ 0 canonical quaternion round-trips to the same torque
        t3 = ctrl.update(quat_to_rot(rot_to_quat(quat_to_rot(-q))), w, quat_to_rot(qd))
        assert np.allclose(t1, t3, atol=1e-12)


def test_projection_removes_constrained_axis_torque_exactly():
    ctrl = ModuleAttitudeController(VEH, 0.06, 0.006)
    rng = np.random.default_rng(2)
    for _ in range(100):
        R, Rd = quat_to_rot(rng.normal(size=4)), quat_to_rot(rng.normal(size=4))
        z_c = rng.normal(size=3)
        z_c /= np.linalg.norm(z_c)
        tau = ctrl.update(R, rng.normal(size=3) * 3, Rd, rng.normal(size=3), z_c)
        assert abs(float(tau @ z_c)) < 1e-15
        tau_free = ctrl.update(R, np.zeros(3), Rd)
        tau_p = ctrl.update(R, np.zeros(3), Rd, None, z_c)
        assert np.allclose(tau_p, tau_free - z_c * (z_c @ tau_free))
    # the feed-forward (τ_d1) is added after the projection, untouched
    ff = np.array([0.0, 0.05, 0.0])
    tau = ctrl.update(np.eye(3), np.zeros(3), np.eye(3), None, np.array([0.0, 1.0, 0.0]), ff)
    assert np.allclose(tau, ff)


def test_bad_gains_refused():
    with pytest.raises(ValueError, match="gains"):
        ModuleAttitudeController(VEH, -1.0, 0.006)
    with pytest.raises(ValueError, match="gains"):
        ModuleAttitudeController(VEH, 0.06, float("nan"))


# ---- motor allocation ----------------------------------------------------------------------

def test_effectiveness_matrix_matches_hand_derivation_px4_quad_x():
    a, c = 0.0442, 0.006
    A = effectiveness_matrix(VEH.geometry.rotor_xy_m, VEH.geometry.rotor_spin, c)
    # PX4 quad-X: 1 front-right CCW, 2 back-left CCW, 3 front-left CW, 4 back-right CW (FLU, z up).
    hand = np.array([
        [1, 1, 1, 1],
        [-a, a, a, -a],          # τx = Σ y f: left rotors (y > 0) roll about +x
        [-a, a, -a, a],          # τy = −Σ x f: front rotors pitch nose-down (negative about +y)
        [-c, -c, c, c],          # CCW rotors react clockwise (−z)
    ])
    assert np.allclose(A, hand)
    with pytest.raises(ValueError, match="singular"):
        effectiveness_matrix([[0.1, 0], [0.2, 0], [0.3, 0], [0.4, 0]], [1, 1, -1, -1], c)


def test_mixer_round_trip_unsaturated():
    mixer = Mixer.from_vehicle(VEH)
    rng = np.random.default_rng(3)
    n = 0
    for _ in range(300):
        f = rng.uniform(0.5, 3.4)
        tau = rng.uniform(-1, 1, 3) * np.array([0.02, 0.02, 0.003])
        r = mix(f, tau, mixer)
        if r.saturated:
            continue
        n += 1
        assert np.allclose(mixer.A @ r.rotor_thrust_n, [f, *tau], atol=1e-12)
        assert np.all(r.rotor_thrust_n >= mixer.min_thrust_n) and np.all(r.rotor_thrust_n <= mixer.max_thrust_n)
    assert n > 200


def test_saturation_gives_up_yaw_first_keeping_thrust_and_roll_pitch():
    mixer = Mixer.from_vehicle(VEH)
    f, tx, ty, tz = 2.0, 0.01, -0.008, 0.05      # yaw far beyond what four rotors can make at 2 N
    r = mix(f, [tx, ty, tz], mixer)
    assert r.saturated and 0.0 <= r.yaw_scale < 1.0 and r.roll_pitch_scale == 1.0
    u = mixer.A @ r.rotor_thrust_n
    assert np.allclose(u[:3], [f, tx, ty], atol=1e-12)
    assert 0.0 < u[3] < tz
    # at least one rotor sits on a bound (the yaw kept is the most that fits)
    th = r.rotor_thrust_n
    assert np.isclose(th.max(), mixer.max_thrust_n) or np.isclose(th.min(), mixer.min_thrust_n)


def test_saturation_shifts_thrust_before_dropping_roll_pitch():
    mixer = Mixer.from_vehicle(VEH)
    f, tx = 3.9, 0.03                            # near full thrust plus a roll torque
    r = mix(f, [tx, 0.0, 0.0], mixer)
    u = mixer.A @ r.rotor_thrust_n
    assert r.saturated and r.roll_pitch_scale == 1.0
    assert np.isclose(u[1], tx) and u[0] < f     # roll kept, collective reduced
    # roll/pitch spread beyond the rotor range: scaled, direction kept, all rotors within bounds
    r = mix(2.0, [0.5, 0.5, 0.0], mixer)
    u = mixer.A @ r.rotor_thrust_n
    assert r.saturated and r.roll_pitch_scale < 1.0
    assert np.isclose(u[1], u[2]) and u[1] > 0
    assert np.all(r.rotor_thrust_n >= mixer.min_thrust_n - 1e-12) and np.all(r.rotor_thrust_n <= mixer.max_thrust_n + 1e-12)


def test_mix_accepts_the_vehicle():
    r = mix(2.0, [0.01, 0.0, 0.0], VEH)
    assert np.allclose(Mixer.from_vehicle(VEH).A @ r.rotor_thrust_n, [2.0, 0.01, 0.0, 0.0], atol=1e-12)


def test_nonfinite_demand_idles_never_nan():
    mixer = Mixer.from_vehicle(VEH)
    for bad in ((float("nan"), [0, 0, 0]), (1.0, [float("inf"), 0, 0])):
        r = mix(bad[0], bad[1], mixer)
        assert r.saturated and np.all(np.isfinite(r.rotor_thrust_n))
        assert np.allclose(r.rotor_thrust_n, mixer.min_thrust_n)


def test_rotor_commands_invert_the_thrust_model():
    th = np.array([0.02, 0.3, 0.7, 0.98])
    u = rotor_commands(th, VEH.rotor.max_thrust_n, VEH.rotor.thr_mdl_fac)
    assert np.allclose(thrust_from_command(u, VEH.rotor.max_thrust_n, VEH.rotor.thr_mdl_fac), th)
    hover = VEH.weight_n / 8
    u = rotor_commands(np.full(4, hover), VEH.rotor.max_thrust_n, VEH.rotor.thr_mdl_fac)
    assert 0.0 < u[0] < 1.0


def test_integral_removes_steady_error_of_a_constant_disturbance():
    d = np.array([0.0, 0.02, 0.0])                 # e.g. the end-effector's gravity moment, N·m
    Jinv = np.linalg.inv(J)

    def run(ctrl, duration_s=4.0, dt_s=0.002):
        R, w = np.eye(3), np.zeros(3)
        for _ in range(int(duration_s / dt_s)):
            tau = np.array(ctrl.torque(R.tolist(), w.tolist(), np.eye(3).tolist(), None, None, None, dt_s))
            w = w + dt_s * (Jinv @ (tau + d - np.cross(w, J @ w)))
            R = R @ expm_so3(w * dt_s)
        return R
    p_only = ModuleAttitudeController(VEH, 0.3, 0.012)
    R = run(p_only)
    # closed form of the proportional law's equilibrium: k_R sin θ = |d|
    assert math.isclose(rotation_angle(R, np.eye(3)), math.asin(0.02 / 0.3), rel_tol=1e-3)
    with_i = ModuleAttitudeController(VEH, 0.3, 0.012, k_I=0.6)
    R = run(with_i)
    assert math.degrees(rotation_angle(R, np.eye(3))) < 0.05
    assert np.allclose(with_i.tau_I, -d, atol=1e-4)       # the integral carries the disturbance
    clamped = ModuleAttitudeController(VEH, 0.3, 0.012, k_I=0.6, integral_limit_nm=0.005)
    run(clamped, duration_s=1.0)
    assert max(abs(v) for v in clamped.tau_I) <= 0.005 + 1e-15
    clamped.reset_integral()
    assert clamped.tau_I == [0.0, 0.0, 0.0]


def test_shift_integral_adds_within_the_clamp_and_returns_what_it_added():
    ctrl = ModuleAttitudeController(VEH, 0.3, 0.012, k_I=1.0, integral_limit_nm=0.04)
    assert ctrl.shift_integral((0.01, -0.03, 0.0)) == pytest.approx((0.01, -0.03, 0.0))
    added = ctrl.shift_integral((0.05, -0.05, 0.02))                 # x and y clip at ±0.04
    assert ctrl.tau_I == pytest.approx([0.04, -0.04, 0.02]) and added == pytest.approx((0.03, -0.01, 0.02))
    ctrl.shift_integral(tuple(-a for a in added))                     # the same part back
    assert ctrl.tau_I == pytest.approx([0.01, -0.03, 0.0])


def test_integral_does_not_wind_up_about_the_constrained_axis():
    ctrl = ModuleAttitudeController(VEH, 0.3, 0.012, k_I=1.0)
    z = [0.0, 0.0, 1.0]
    R = rot_z(0.5).tolist()                       # a pure error about the constrained axis
    for _ in range(500):
        tau = ctrl.torque(R, [0.0, 0.0, 0.0], np.eye(3).tolist(), None, z, None, 0.004)
    assert ctrl.tau_I == [0.0, 0.0, 0.0] and abs(tau[2]) < 1e-15


from hypothesis import given, settings, strategies as st  # noqa: E402

_finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=300, deadline=None)
@given(f=st.floats(-5.0, 10.0), tx=st.floats(-1.0, 1.0), ty=st.floats(-1.0, 1.0), tz=st.floats(-0.2, 0.2))
def test_mixer_always_within_bounds_and_keeps_what_it_can(f, tx, ty, tz):
    mixer = Mixer.from_vehicle(VEH)
    r = mix(f, [tx, ty, tz], mixer)
    th = r.rotor_thrust_n
    assert np.all(np.isfinite(th))
    assert np.all(th >= mixer.min_thrust_n - 1e-12) and np.all(th <= mixer.max_thrust_n + 1e-12)
    u = mixer.A @ th
    if not r.saturated:
        assert np.allclose(u, [f, tx, ty, tz], atol=1e-9)
    else:
        # roll/pitch keep their direction (scaled by roll_pitch_scale); yaw keeps its sign
        assert np.allclose(u[1:3], r.roll_pitch_scale * np.array([tx, ty]), atol=1e-9)
        assert u[3] * tz >= -1e-12


def test_airmode_off_never_raises_the_thrust_and_idles_at_zero():
    """PX4's default MC_AIRMODE 0 (the module FCs): at zero thrust a roll/pitch demand leaves every rotor at idle
    (airmode on raises the collective to make it); at low thrust roll/pitch are scaled until the lowest rotor
    is at idle and the collective is kept; at hover both policies agree."""
    mixer = Mixer.from_vehicle(VEH)
    lo = mixer.min_thrust_n
    on, off = mix(0.0, [0.02, -0.01, 0.0], mixer), mix(0.0, [0.02, -0.01, 0.0], mixer, airmode=False)
    assert (mixer.A @ on.rotor_thrust_n)[0] > 0.1                      # airmode on: thrust made for the torque
    assert np.allclose(off.rotor_thrust_n, lo) and off.roll_pitch_scale == 0.0 and off.saturated
    f = 4 * lo + 0.2                                                    # 0.05 N a rotor above idle
    r = mix(f, [0.02, 0.0, 0.0], mixer, airmode=False)
    u = mixer.A @ r.rotor_thrust_n
    assert u[0] == pytest.approx(f, abs=1e-12) and 0.0 < r.roll_pitch_scale < 1.0   # collective kept, roll cut
    assert u[1] == pytest.approx(r.roll_pitch_scale * 0.02, abs=1e-12)
    assert r.rotor_thrust_n.min() == pytest.approx(lo, abs=1e-12)       # the most roll that fits
    for fh in (1.0, 2.2, 3.0):
        a, b = mix(fh, [0.01, -0.008, 0.001], mixer), mix(fh, [0.01, -0.008, 0.001], mixer, airmode=False)
        assert np.allclose(a.rotor_thrust_n, b.rotor_thrust_n, atol=1e-15)


@settings(max_examples=200, deadline=None)
@given(f=st.floats(-5.0, 10.0), tx=st.floats(-1.0, 1.0), ty=st.floats(-1.0, 1.0), tz=st.floats(-0.2, 0.2))
def test_airmode_off_within_bounds_and_the_thrust_never_above_the_demand(f, tx, ty, tz):
    mixer = Mixer.from_vehicle(VEH)
    r = mix(f, [tx, ty, tz], mixer, airmode=False)
    th = r.rotor_thrust_n
    assert np.all(th >= mixer.min_thrust_n - 1e-12) and np.all(th <= mixer.max_thrust_n + 1e-12)
    u = mixer.A @ th
    assert u[0] <= max(f, 4 * mixer.min_thrust_n) + 1e-9              # never raised (only idle clips it up)
    if not r.saturated:
        assert np.allclose(u, [f, tx, ty, tz], atol=1e-9)
