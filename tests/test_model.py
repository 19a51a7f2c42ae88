"""The wrench map (famdq_link.model) against the paper's scalar equations and hand-worked cases."""

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from famdq_link.frames import rot_x, rot_y
from famdq_link.model import (module_rotation_e, module_thrust_vectors, transmitted_module_torques_e, wrench,
                              wrench_full)

angle = st.floats(-math.pi, math.pi, allow_nan=False)
thrust = st.floats(0.0, 5.0, allow_nan=False)
arm = st.floats(0.06, 1.0, allow_nan=False)


@settings(max_examples=500, deadline=None)
@given(thrust, thrust, angle, angle, angle, angle, arm)
def test_wrench_matches_the_scalar_equations(f1, f2, p1, p2, q1, q2, L):
    f_e, tau_e = wrench((f1, f2), (p1, p2), (q1, q2), L)
    # Paper eqs. fm / taub written out component by component.
    fx = f1 * math.cos(p1) * math.sin(q1) + f2 * math.cos(p2) * math.sin(q2)
    fy = -f1 * math.sin(p1) - f2 * math.sin(p2)
    fz = f1 * math.cos(p1) * math.cos(q1) + f2 * math.cos(p2) * math.cos(q2)
    tx = L * (f2 * math.cos(p2) * math.cos(q2) - f1 * math.cos(p1) * math.cos(q1))
    tz = L * (f1 * math.cos(p1) * math.sin(q1) - f2 * math.cos(p2) * math.sin(q2))
    np.testing.assert_allclose(f_e, [fx, fy, fz], atol=1e-12)
    np.testing.assert_allclose(tau_e, [tx, 0.0, tz], atol=1e-12)
    # And as the moment of two forces at ∓L e2 (r × F summed), not only as the closed form.
    t1, t2 = module_thrust_vectors((f1, f2), (p1, p2), (q1, q2))
    moment = np.cross([0.0, -L, 0.0], t1) + np.cross([0.0, L, 0.0], t2)
    np.testing.assert_allclose(tau_e, moment, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(angle, angle)
def test_module_rotation_is_Ry_times_Rx(phi, theta):
    R = module_rotation_e(phi, theta)
    np.testing.assert_allclose(R, rot_y(theta) @ rot_x(phi), atol=1e-14)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    t = module_thrust_vectors((2.0, 0.0), (phi, 0.0), (theta, 0.0))[0]
    np.testing.assert_allclose(t, 2.0 * R[:, 2], atol=1e-14)


def test_hand_worked_cases():
    L = 0.275
    # Both modules level at 2 N: 4 N up, no torque.
    f_e, tau_e = wrench((2.0, 2.0), (0.0, 0.0), (0.0, 0.0), L)
    np.testing.assert_allclose(f_e, [0, 0, 4.0])
    np.testing.assert_allclose(tau_e, [0, 0, 0], atol=1e-15)
    # Only module-2 (at +L y) pushes up 1 N: roll torque +L about x_e (right-hand rule).
    f_e, tau_e = wrench((0.0, 1.0), (0.0, 0.0), (0.0, 0.0), L)
    np.testing.assert_allclose(tau_e, [L, 0, 0], atol=1e-15)
    # Module-1 pitched +90° pushes along +x_e at −L y: yaw torque +L about z_e.
    f_e, tau_e = wrench((1.0, 0.0), (0.0, 0.0), (math.pi / 2, 0.0), L)
    np.testing.assert_allclose(f_e, [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(tau_e, [0, 0, L], atol=1e-15)
    # Hinge at +90°: thrust along −y_e, no torque about O_b (parallel to the rod).
    f_e, tau_e = wrench((1.0, 1.0), (math.pi / 2, math.pi / 2), (0.3, -1.0), L)
    np.testing.assert_allclose(f_e, [0, -2, 0], atol=1e-15)
    np.testing.assert_allclose(tau_e, [0, 0, 0], atol=1e-15)


@settings(max_examples=300, deadline=None)
@given(thrust, thrust, angle, angle, angle, angle, arm,
       st.lists(st.floats(-0.1, 0.1), min_size=6, max_size=6))
def test_wrench_full_transmission(f1, f2, p1, p2, q1, q2, L, taus):
    tau1, tau2 = np.array(taus[:3]), np.array(taus[3:])
    f0, tau0 = wrench((f1, f2), (p1, p2), (q1, q2), L)
    f_e, tau_e = wrench_full((f1, f2), (p1, p2), (q1, q2), L, (tau1, tau2))
    np.testing.assert_allclose(f_e, f0, atol=1e-14)
    a1, a2 = transmitted_module_torques_e((tau1, tau2), (p1, p2), (q1, q2))
    np.testing.assert_allclose(tau_e, tau0 + a1 + a2, atol=1e-14)
    # Nothing is transmitted about a free joint axis: module-1's hinge x_b (in F_e: R_y(θ1) e1),
    # module-2's C-frame hinge y and its own hinge x_c (in F_e: R_y(θ2) e1).
    assert abs(a1 @ (rot_y(q1) @ [1, 0, 0])) < 1e-14
    assert abs(a2 @ [0, 1, 0]) < 1e-14
    assert abs(a2 @ (rot_y(q2) @ [1, 0, 0])) < 1e-14
    # The constrained components pass unchanged: module-1's torque along y_b, z_b; module-2's along z_c.
    R1e = module_rotation_e(p1, q1)
    for axis_b in ([0, 1, 0], [0, 0, 1]):
        axis_e = rot_y(q1) @ axis_b
        assert abs(a1 @ axis_e - (R1e @ tau1) @ axis_e) < 1e-14
    zc_e = rot_y(q2) @ [0, 0, 1]
    assert abs(a2 @ zc_e - (module_rotation_e(p2, q2) @ tau2) @ zc_e) < 1e-14


def test_wrench_full_defaults_equal_wrench():
    args = ((1.0, 2.0), (0.2, -0.1), (0.3, 0.4), 0.3)
    for a, b in zip(wrench(*args), wrench_full(*args)):
        np.testing.assert_allclose(a, b, atol=0)


@pytest.mark.parametrize("kwargs, name", [
    (dict(thrust_n=(1.0, float("nan")), phi_rad=(0, 0), theta_rad=(0, 0), arm_length_m=0.3), "thrust_n[1]"),
    (dict(thrust_n=(1.0, 1.0), phi_rad=(float("inf"), 0), theta_rad=(0, 0), arm_length_m=0.3), "phi_rad[0]"),
    (dict(thrust_n=(1.0, 1.0), phi_rad=(0, 0), theta_rad=(0,), arm_length_m=0.3), "theta_rad"),
    (dict(thrust_n=(1.0, 1.0), phi_rad=(0, 0), theta_rad=(0, 0), arm_length_m=0.0), "arm_length_m"),
    (dict(thrust_n=(1.0, 1.0), phi_rad=(0, 0), theta_rad=(0, 0), arm_length_m=float("nan")), "arm_length_m"),
])
def test_bad_input_names_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=re.escape(name)):
        wrench(**kwargs)


def test_bad_module_torque_names_the_argument():
    with pytest.raises(ValueError, match=re.escape("module_torque_nm[1]")):
        wrench_full((1, 1), (0, 0), (0, 0), 0.3, ((0, 0, 0), (0, float("nan"), 0)))

