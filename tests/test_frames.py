"""famdq_link.frames: rotations, quaternions ([w, x, y, z]) and the one ENU/FLU ⇄ NED/FRD conversion."""

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from famdq_link import frames as F

vec = st.lists(st.floats(-10, 10), min_size=3, max_size=3).map(np.array)
quat = st.lists(st.floats(-1, 1), min_size=4, max_size=4).map(np.array).filter(lambda q: np.linalg.norm(q) > 0.1)
S2 = math.sqrt(0.5)


def _is_rotation(R):
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)


@settings(max_examples=200, deadline=None)
@given(vec, vec)
def test_hat_vee(v, u):
    np.testing.assert_allclose(F.hat(v) @ u, np.cross(v, u), atol=1e-12)
    np.testing.assert_allclose(F.vee(F.hat(v)), v, atol=1e-15)
    np.testing.assert_allclose(F.hat(v), -F.hat(v).T)


def test_elementary_rotations_by_hand():
    e1, e2, e3 = np.eye(3)
    np.testing.assert_allclose(F.rot_z(math.pi / 2) @ e1, e2, atol=1e-15)
    np.testing.assert_allclose(F.rot_x(math.pi / 2) @ e2, e3, atol=1e-15)
    np.testing.assert_allclose(F.rot_y(math.pi / 2) @ e3, e1, atol=1e-15)
    for a in np.linspace(-3, 3, 7):
        for R in (F.rot_x(a), F.rot_y(a), F.rot_z(a)):
            _is_rotation(R)


@settings(max_examples=500, deadline=None)
@given(vec)
def test_expm_logm_round_trip(w):
    n = np.linalg.norm(w)
    if n > math.pi - 1e-3:                           # logm returns the angle in [0, π]
        w = w / n * (math.pi - 1e-3) * (n % 1.0)
    R = F.expm_so3(w)
    _is_rotation(R)
    np.testing.assert_allclose(F.logm_so3(R), w, atol=1e-9)
    assert F.rotation_angle(np.eye(3), R) == pytest.approx(np.linalg.norm(w), abs=1e-12)
    assert F.rotation_angle(R, R) < 1e-15            # equal rotations: 0, whatever the trace's rounding


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-9, 1e-6, 1.0, math.pi - 1e-6, math.pi])
def test_rotation_angle_is_exact_near_zero_and_a_half_turn(angle):
    # acos of the trace alone resolved only ≈ 2e-8 rad near 0 (one ulp of 3 in the trace reads 3e-8).
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    R0 = F.expm_so3(np.array([0.4, 1.1, -2.0]))
    R1 = R0 @ F.expm_so3(angle * axis)
    assert F.rotation_angle(R0, R1) == pytest.approx(angle, rel=1e-9, abs=1e-15)
    assert F.rotation_angle(R1, R0) == pytest.approx(angle, rel=1e-9, abs=1e-15)


@pytest.mark.parametrize("angle", [0.0, 1e-10, 1e-6, 0.5, math.pi - 1e-4, math.pi])
@pytest.mark.parametrize("axis", [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1), (-1, 2, 0.5)])
def test_logm_edge_angles(angle, axis):
    a = np.array(axis, float) / np.linalg.norm(axis)
    R = F.expm_so3(a * angle)
    w = F.logm_so3(R)
    # Near and at π the axis sign is ambiguous; the rotation it gives is not.
    np.testing.assert_allclose(F.expm_so3(w), R, atol=1e-6)
    assert np.linalg.norm(w) == pytest.approx(angle, abs=1e-6)


@settings(max_examples=500, deadline=None)
@given(quat)
def test_quaternion_round_trip_and_antipodes(q):
    q = q / np.linalg.norm(q)
    R = F.quat_to_rot(q)
    _is_rotation(R)
    np.testing.assert_allclose(F.quat_to_rot(-q), R, atol=1e-12)          # q and −q: the same rotation
    back = F.rot_to_quat(R)
    assert back[0] >= 0.0
    if abs(q[0]) > 1e-6:
        np.testing.assert_allclose(back, q if q[0] >= 0 else -q, atol=1e-9)
    else:                                            # w = 0: both signs have w ≥ 0
        assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 1e-6


@settings(max_examples=300, deadline=None)
@given(quat, quat)
def test_quat_mul_matches_matrix_product(a, b):
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    np.testing.assert_allclose(F.quat_to_rot(F.quat_mul(a, b)), F.quat_to_rot(a) @ F.quat_to_rot(b), atol=1e-12)
    np.testing.assert_allclose(F.quat_mul(a, F.quat_conj(a)), [1, 0, 0, 0], atol=1e-12)


def test_vectors_ned_frd_by_hand():
    # East 1, north 2, up 3 → north 2, east 1, down −3.
    np.testing.assert_allclose(F.vec_enu_to_ned([1, 2, 3]), [2, 1, -3])
    np.testing.assert_allclose(F.vec_ned_to_enu([2, 1, -3]), [1, 2, 3])
    # Forward 1, left 2, up 3 → forward 1, right −2, down −3.
    np.testing.assert_allclose(F.vec_flu_to_frd([1, 2, 3]), [1, -2, -3])
    np.testing.assert_allclose(F.vec_frd_to_flu([1, -2, -3]), [1, 2, 3])


def test_attitudes_ned_frd_by_hand():
    # Identity in ENU/FLU: the body's nose points east → in NED that is yaw +90° about down.
    q = F.quat_enu_flu_to_ned_frd([1, 0, 0, 0])
    np.testing.assert_allclose(q, [S2, 0, 0, S2], atol=1e-12)
    # Nose north in ENU (yaw +90° about up) → identity in NED/FRD.
    q = F.quat_enu_flu_to_ned_frd([S2, 0, 0, S2])
    np.testing.assert_allclose(q, [1, 0, 0, 0], atol=1e-12)
    # Nose north, rolled right wing down (FLU: roll about x by −30° lowers the right side? FLU y is left:
    # +30° about x raises the left wing = right wing down) → NED roll +30° (right wing down is positive roll).
    R_enu_flu = F.rot_z(math.pi / 2) @ F.rot_x(math.radians(30))
    R_ned_frd = F.rot_enu_flu_to_ned_frd(R_enu_flu)
    roll, pitch, yaw = F.euler_zyx(R_ned_frd)
    assert (math.degrees(roll), math.degrees(pitch), math.degrees(yaw)) == pytest.approx((30.0, 0.0, 0.0), abs=1e-9)
    # Nose north, pitched up 10° in ENU/FLU (nose up = rotation about y_left by −10°) → NED pitch +10°.
    R_enu_flu = F.rot_z(math.pi / 2) @ F.rot_y(math.radians(-10))
    roll, pitch, yaw = F.euler_zyx(F.rot_enu_flu_to_ned_frd(R_enu_flu))
    assert math.degrees(pitch) == pytest.approx(10.0, abs=1e-9) and abs(roll) < 1e-12


def test_conversion_grid_round_trips_including_antipodal_quaternions():
    angles = np.radians([-179.0, -120.0, -45.0, 0.0, 30.0, 90.0, 180.0])
    for r, p, y in itertools.product(angles, np.radians([-89.0, -30.0, 0.0, 45.0, 89.0]), angles):
        R = F.rot_from_euler_zyx(r, p, y)
        q = F.rot_to_quat(R)
        for qq in (q, -q):                           # both hemispheres
            q_ned = F.quat_enu_flu_to_ned_frd(qq)
            back = F.quat_ned_frd_to_enu_flu(q_ned)
            np.testing.assert_allclose(F.quat_to_rot(back), R, atol=1e-9)
            # The converted attitude maps converted vectors: v_NED = R_ned_frd v_FRD.
            v_flu = np.array([0.3, -1.2, 0.7])
            np.testing.assert_allclose(F.quat_to_rot(q_ned) @ F.vec_flu_to_frd(v_flu),
                                       F.vec_enu_to_ned(R @ v_flu), atol=1e-9)


@settings(max_examples=300, deadline=None)
@given(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))
def test_euler_display_round_trip(roll, pitch, yaw):
    assert F.euler_zyx(F.rot_from_euler_zyx(roll, pitch, yaw)) == pytest.approx((roll, pitch, yaw), abs=1e-9)


# ---- the float versions (rows) against the numpy ones ------------------------------------------------

_rvec = st.lists(st.floats(-3.2, 3.2), min_size=3, max_size=3)


@settings(max_examples=300, deadline=None)
@given(_rvec, _rvec, st.lists(st.floats(-2.0, 2.0), min_size=4, max_size=4).filter(lambda q: sum(c * c for c in q) > 1e-6))
def test_row_versions_equal_the_numpy_versions(rv, rv2, q):
    from famdq_link import frames as fr
    np.testing.assert_allclose(fr.expm_so3_rows(*rv), fr.expm_so3(rv), atol=1e-12)
    tiny = 1e-13 * np.array(rv)
    np.testing.assert_allclose(fr.expm_so3_rows(*tiny), fr.expm_so3(tiny), atol=1e-15)
    R, R2 = fr.expm_so3(rv), fr.expm_so3(rv2)
    np.testing.assert_allclose(fr.logm_so3_rows(R.tolist()), fr.logm_so3(R), atol=1e-9)
    np.testing.assert_allclose(fr.quat_to_rot_rows(*q), fr.quat_to_rot(np.array(q)), atol=1e-12)


def test_row_logm_at_and_near_a_half_turn():
    from famdq_link import frames as fr
    for angle in (math.pi, math.pi - 1e-4, math.pi - 0.05, 1e-8, 0.0):
        for axis in (np.array([1.0, 0, 0]), np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])):
            R = fr.expm_so3(axis * angle)
            r = np.array(fr.logm_so3_rows(R.tolist()))
            np.testing.assert_allclose(r, fr.logm_so3(R), atol=1e-12)         # the numpy version's answer
            np.testing.assert_allclose(fr.expm_so3(r), R, atol=1e-7)          # same rotation (numpy's near-π error 8e-9)
            assert np.linalg.norm(r) == pytest.approx(angle, abs=1e-7)
