"""famdq_link.control.linalg3: the scalar 3-vector helpers of the controller's hot path, against numpy."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from famdq_link.control import linalg3 as la
from famdq_link.frames import expm_so3, rot_x, rot_y

mat = st.lists(st.floats(-5, 5), min_size=9, max_size=9).map(lambda v: np.array(v).reshape(3, 3))
vec = st.lists(st.floats(-5, 5), min_size=3, max_size=3).map(np.array)


@settings(max_examples=200, deadline=None)
@given(mat, mat, vec, vec)
def test_products_match_numpy(A, B, a, b):
    Al, Bl = la.to_rows(A), la.to_rows(B)
    np.testing.assert_allclose(la.mm(Al, Bl), A @ B, atol=1e-12)
    np.testing.assert_allclose(la.mtm(Al, Bl), A.T @ B, atol=1e-12)
    np.testing.assert_allclose(la.mv(Al, a), A @ a, atol=1e-12)
    np.testing.assert_allclose(la.mtv(Al, a), A.T @ a, atol=1e-12)
    np.testing.assert_allclose(la.cross(a, b), np.cross(a, b), atol=1e-12)
    assert abs(la.dot(a, b) - a @ b) < 1e-12 and abs(la.norm(a) - np.linalg.norm(a)) < 1e-12
    np.testing.assert_allclose(la.col(Al, 1), A[:, 1])


@settings(max_examples=300, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi), st.floats(-1.5, 1.5), st.floats(-1.5, 1.5))
def test_rotations_and_twist(theta, alpha, sx, sz):
    np.testing.assert_allclose(la.roty(theta), rot_y(theta), atol=1e-15)
    np.testing.assert_allclose(la.rot_y_then_x(theta, alpha), rot_y(theta) @ rot_x(alpha), atol=1e-15)
    # Twist about y of a swing (axis ⟂ y) times R_y(α) is α.
    swing = expm_so3(np.array([sx, 0.0, sz]))
    for M, tol in ((swing @ rot_y(alpha), 1e-9), (rot_y(alpha) @ swing, 1e-9), (rot_y(alpha), 1e-12)):
        d = la.twist_y(la.to_rows(M)) - alpha
        assert abs(math.atan2(math.sin(d), math.cos(d))) < tol      # equal as angles (±π alike)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=6, max_size=6))
def test_twist_of_a_product_equals_the_full_product_bit_for_bit(rv):
    # The servo command's shortcut twist_y_tm(A, B) = twist_y(Aᵀ B), on rotations and on any matrix.
    A, B = expm_so3(np.array(rv[:3])).tolist(), expm_so3(np.array(rv[3:])).tolist()
    assert la.twist_y_tm(A, B) == la.twist_y(la.mtm(A, B))
    C = np.array(rv + rv[:3]).reshape(3, 3).tolist()
    assert la.twist_y_tm(C, A) == la.twist_y(la.mtm(C, A))
