"""famdq_link.link.wire_math: the float-list conversions equal famdq_link.frames' (the one definition)."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from famdq_link import frames
from famdq_link.link import wire_math as wm

finite = st.floats(-3.0, 3.0, allow_nan=False)


def _rot(rv):
    return frames.expm_so3(np.array(rv))


@settings(max_examples=300, deadline=None)
@given(st.tuples(finite, finite, finite))
def test_rotation_and_quaternion_match_frames(rv):
    R = _rot(rv)
    R_ned = wm.rot_enu_flu_to_ned_frd(R.tolist())
    assert np.allclose(R_ned, frames.rot_enu_flu_to_ned_frd(R), atol=0, rtol=0)   # a permutation and signs: exact
    q = wm.rot_to_quat(R_ned)
    q_ref = frames.rot_to_quat(frames.rot_enu_flu_to_ned_frd(R))
    assert np.allclose(q, q_ref, atol=1e-15) and q[0] >= 0.0
    assert np.allclose(wm.quat_to_rot(q), frames.quat_to_rot(q_ref), atol=1e-15)
    back = wm.quat_ned_frd_to_enu_flu(q)
    assert np.allclose(back, frames.quat_ned_frd_to_enu_flu(q_ref), atol=1e-15)
    assert np.allclose(back, frames.rot_to_quat(R), atol=1e-12)               # the round trip


def test_every_shepperd_branch():
    # trace > 0, and the three largest-diagonal branches (rotations by π about x, y, z)
    for R in (np.eye(3), frames.rot_x(math.pi), frames.rot_y(math.pi), frames.rot_z(math.pi),
              frames.rot_x(3.0) @ frames.rot_y(0.2), frames.rot_y(3.0) @ frames.rot_z(0.3)):
        assert np.allclose(wm.rot_to_quat(R.tolist()), frames.rot_to_quat(R), atol=1e-15)


def test_vectors_and_unnormalised_quaternion():
    v = (0.3, -1.2, 2.5)
    assert wm.vec_enu_to_ned(v) == frames.vec_enu_to_ned(v).tolist()
    assert wm.vec_flu_to_frd(v) == frames.vec_flu_to_frd(v).tolist()
    q = (2.0, 0.2, -0.4, 0.6)                 # any norm > 0, as frames.quat_to_rot
    assert np.allclose(wm.quat_to_rot(q), frames.quat_to_rot(q), atol=1e-15)


@settings(max_examples=300, deadline=None)
@given(st.tuples(finite, finite, finite), st.sampled_from([None, 0, 1, 2]))
def test_fused_setpoint_quaternion_is_bit_identical(rv, flip):
    """quat_ned_frd_of_enu_flu(R) == rot_to_quat(rot_enu_flu_to_ned_frd(R)) exactly, in every branch
    (rotations by ≈ π about each axis reach the non-trace branches)."""
    R = _rot(rv)
    if flip is not None:
        axis = np.zeros(3)
        axis[flip] = math.pi
        R = R @ _rot(axis)
    rows = R.tolist()
    assert wm.quat_ned_frd_of_enu_flu(rows) == wm.rot_to_quat(wm.rot_enu_flu_to_ned_frd(rows))
