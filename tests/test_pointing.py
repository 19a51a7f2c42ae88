"""Rod pointing, attitude extraction and the servo command (famdq_link.control.pointing)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from famdq_link.control import extract_attitude, servo_command, vehicle_inertias
from famdq_link.control.linalg3 import mm, twist_y
from famdq_link.control.pointing import PointingController
from famdq_link.frames import expm_so3, hat, rot_x, rot_y, rot_z
from famdq_link.gains import load_gains
from famdq_link.vehicle import load_vehicle

VEHICLE = load_vehicle()
GAINS = load_gains()
J = np.array(vehicle_inertias(VEHICLE)[0])


def _swing(q_d):
    """Smallest rotation taking e2 to the unit vector q_d."""
    e2 = np.array([0.0, 1.0, 0.0])
    axis = np.cross(e2, q_d)
    s, c = np.linalg.norm(axis), float(e2 @ q_d)
    if s < 1e-12:
        return np.eye(3) if c > 0 else rot_x(math.pi)
    return expm_so3(axis / s * math.atan2(s, c))


def _angle(a, b):
    return math.atan2(np.linalg.norm(np.cross(a, b)), float(a @ b))


@settings(max_examples=300, deadline=None)
@given(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(-3.1, 3.1))
def test_extraction_recovers_direction_and_angle_about_the_rod(x, y, z, theta_d):
    q = np.array([x, y, z])
    if np.linalg.norm(q) < 0.1 or float(q @ [0, 1, 0]) / np.linalg.norm(q) < -0.99:
        return                                       # swing undefined near −e2 (π about any ⟂ axis)
    q /= np.linalg.norm(q)
    R = _swing(q) @ rot_y(theta_d)
    q_d, th = extract_attitude(R.tolist())
    np.testing.assert_allclose(q_d, q, atol=1e-12)
    assert th == pytest.approx(theta_d, abs=1e-9)


@settings(max_examples=300, deadline=None)
@given(st.floats(-2.0, 2.0), st.floats(-math.pi, math.pi), st.floats(-1.2, 1.2), st.floats(-math.pi, math.pi))
def test_servo_command_puts_the_ee_at_its_desired_angle(s, yaw, roll, pitch_d):
    # Frame = desired EE rotated by s about the rod (R_wb = R_we,d R_y(s)): the servo angle is s.
    R_we_d = rot_z(yaw) @ rot_x(roll) @ rot_y(pitch_d)
    R_wb = R_we_d @ rot_y(s)
    angle, limited = servo_command(R_wb.tolist(), R_we_d.tolist(), VEHICLE.servo.range_rad)
    assert angle == pytest.approx(s, abs=1e-9) and not limited
    # And the EE that results, R_wb R_y(angle)ᵀ, is the desired one.
    np.testing.assert_allclose(R_wb @ rot_y(angle).T, R_we_d, atol=1e-9)


def test_servo_command_is_limited_to_its_range():
    angle, limited = servo_command(rot_y(3.0).tolist(), np.eye(3).tolist(), 2.0)
    assert angle == 2.0 and limited
    assert twist_y(rot_y(math.pi).tolist()) == pytest.approx(math.pi)


def _rodrigues(w, dt):
    """expm([w dt]×) on plain floats (the test's plant must be cheap: thousands of steps)."""
    x, y, z = w[0] * dt, w[1] * dt, w[2] * dt
    a = math.sqrt(x * x + y * y + z * z)
    if a < 1e-12:
        return ((1.0, -z, y), (z, 1.0, -x), (-y, x, 1.0))
    s, c = math.sin(a) / a, (1.0 - math.cos(a)) / (a * a)
    return ((1 - c * (y * y + z * z), -s * z + c * x * y, s * y + c * x * z),
            (s * z + c * x * y, 1 - c * (x * x + z * z), -s * x + c * y * z),
            (-s * y + c * x * z, s * x + c * y * z, 1 - c * (x * x + y * y)))


def _fly_rod(R0, q_d, seconds=5.0, dt=0.004, omega0=(0.0, 0.0, 0.0)):
    """Ideal rigid body: Ṙ = R[ω]×, J ω̇ = τ − ω × Jω with τ from the pointing loop (τ_y = 0). Explicit Euler."""
    ctrl = PointingController(GAINS.pointing, J)
    R_we_d = _swing(q_d).tolist()
    R, w = tuple(np.asarray(R0).tolist()), list(map(float, omega0))
    Jx, Jy, Jz = (float(j) for j in J)
    for _ in range(int(seconds / dt)):
        out = ctrl.update(R, w, R_we_d, 0.0, dt)
        tx, ty, tz = out.tau_b
        assert out.omega_d_b[1] == 0.0 and ty == 0.0
        wx, wy, wz = w
        w = [wx + dt * (tx - (wy * Jz * wz - wz * Jy * wy)) / Jx,
             wy + dt * (ty - (wz * Jx * wx - wx * Jz * wz)) / Jy,
             wz + dt * (tz - (wx * Jy * wy - wy * Jx * wx)) / Jz]
        R = mm(R, _rodrigues(w, dt))
    R = np.array(R)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
    return np.array([_angle(R[:, 1], q_d)])


def test_pointing_converges_from_a_grid_of_initial_directions():
    q_d = np.array([0.0, 1.0, 0.0])
    for tilt_deg in (5, 45, 90, 135, 175):
        for az_deg in range(0, 360, 90):
            for spin_deg in (0, 90):
                # Rod tilted away from q_d by tilt about an axis ⟂ y, frame spun about its own rod by spin.
                axis = rot_y(math.radians(az_deg)) @ [1.0, 0.0, 0.0]
                R0 = expm_so3(axis * math.radians(tilt_deg)) @ rot_y(math.radians(spin_deg))
                errs = _fly_rod(R0, q_d, seconds=7.0)
                assert errs[-1] < math.radians(0.5), (tilt_deg, az_deg, spin_deg, math.degrees(errs[-1]))


def test_pointing_converges_to_an_arbitrary_desired_direction_with_initial_rates():
    rng = np.random.default_rng(7)
    for _ in range(10):
        q_d = rng.normal(size=3)
        q_d /= np.linalg.norm(q_d)
        R0 = expm_so3(rng.uniform(-2, 2, 3))
        errs = _fly_rod(R0, q_d, seconds=8.0, omega0=rng.uniform(-2, 2, 3))
        assert errs[-1] < math.radians(0.5)


def test_small_error_follows_the_linear_design():
    # ζ = 1 in the file: a 5° error decays without overshoot, like (1 + ω_n t) e^{−ω_n t}.
    wn = GAINS.pointing_natural_frequency_rad_s
    assert GAINS.pointing_damping == pytest.approx(1.0)
    delta0 = math.radians(5.0)
    dt = 0.001
    # Integrator off for the pure second-order comparison.
    import dataclasses
    g = dataclasses.replace(GAINS.pointing, rate_ki_per_s2=0.0)
    ctrl = PointingController(g, J)
    R, w = rot_z(delta0), np.zeros(3)                 # rod tilted 5° about z
    errs = []
    for _ in range(3000):
        out = ctrl.update(R.tolist(), w, np.eye(3).tolist(), 0.0, dt)
        w = w + dt * (np.array(out.tau_b) - np.cross(w, J * w)) / J
        R = R @ expm_so3(w * dt)
        errs.append(_angle(R[:, 1], [0, 1, 0]))
    t = np.arange(1, 3001) * dt
    expected = delta0 * (1 + wn * t) * np.exp(-wn * t)
    assert np.max(np.abs(np.array(errs) - expected)) < 0.02 * delta0


def test_torque_is_mapped_into_the_ee_frame():
    ctrl = PointingController(GAINS.pointing, J)
    R_wb = rot_z(0.2)
    out0 = ctrl.update(R_wb.tolist(), np.zeros(3), np.eye(3).tolist(), 0.0, 0.005)
    ctrl.reset()
    theta1 = 0.7
    out = ctrl.update(R_wb.tolist(), np.zeros(3), np.eye(3).tolist(), theta1, 0.005)
    np.testing.assert_allclose(out.tau_b, out0.tau_b)
    tau_e = rot_y(theta1) @ np.array(out.tau_b)       # τ^e = R_b^e τ^b
    assert (out.tau_x_e, tau_e[1], out.tau_z_e) == pytest.approx(tuple(tau_e), abs=1e-15)
    # Torque limit holds.
    ctrl.reset()
    big = ctrl.update(rot_z(2.5).tolist(), np.array([0, 0, 5.0]), np.eye(3).tolist(), 0.0, 0.005)
    assert math.hypot(big.tau_b[0], big.tau_b[2]) <= GAINS.pointing.max_torque_nm + 1e-12


def test_hat_sanity():
    # frames.hat is what the plant-side check above relies on for Ṙ = R[ω]×.
    np.testing.assert_allclose(hat([1, 2, 3]) @ [4, 5, 6], np.cross([1, 2, 3], [4, 5, 6]))


def _track_rotating_reference(feedforward: float, rate_rad_s: float = 0.5, seconds: float = 8.0, dt: float = 0.004):
    import dataclasses
    g = dataclasses.replace(GAINS.pointing, reference_feedforward=feedforward)
    ctrl = PointingController(g, J)
    R, w = tuple(np.eye(3).tolist()), [0.0, 0.0, 0.0]
    Jx, Jy, Jz = (float(j) for j in J)
    n = int(seconds / dt)
    for k in range(n):
        R_d = rot_z(rate_rad_s * k * dt)                 # desired rod turns about world z at a constant rate
        out = ctrl.update(R, w, R_d.tolist(), 0.0, dt)
        tx, _, tz = out.tau_b
        wx, wy, wz = w
        w = [wx + dt * (tx - (wy * Jz * wz - wz * Jy * wy)) / Jx, wy + dt * (-(wz * Jx * wx - wx * Jz * wz)) / Jy,
             wz + dt * (tz - (wx * Jy * wy - wy * Jx * wx)) / Jz]
        R = mm(R, _rodrigues(w, dt))
    return _angle(np.array(R)[:, 1], R_d[:, 1])


def test_reference_feedforward_removes_the_ramp_lag():
    # Without feed-forward the outer P loop needs an error to command the rate: k_q sin δ = ω_ref.
    lag = _track_rotating_reference(0.0)
    assert lag == pytest.approx(math.asin(0.5 / GAINS.pointing.k_q_per_s), rel=0.02)
    # With the reference's own rate fed forward, the error goes (nearly) to zero.
    assert _track_rotating_reference(1.0) < math.radians(0.2)


def test_exactly_reversed_rod_is_not_a_trap():
    # q_d = −q: the paper's k_q (q × q_d) is zero there; the controller must still turn the rod round.
    errs = _fly_rod(np.eye(3), np.array([0.0, -1.0, 0.0]), seconds=8.0)
    assert errs[-1] < math.radians(0.5)
