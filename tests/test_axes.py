"""Axis conventions (famdq_link/mocap/axes.py) against hand-worked cases."""

import math

import numpy as np
import pytest

from famdq_link.frames import quat_to_rot, rot_x, rot_y, rot_z, rot_to_quat
from famdq_link.mocap import axes

C45 = math.cos(math.pi / 4)


def test_optitrack_position_y_up_to_z_up():
    # Motive y up: a marker 2 m up (y_o = 2), 3 m toward +z_o (which is -y_w) -> p_w = (1, -3, 2).
    p_w = axes.position_to_world([1.0, 2.0, 3.0], "optitrack")
    np.testing.assert_allclose(p_w, [1.0, -3.0, 2.0], atol=1e-15)
    np.testing.assert_allclose(axes.position_from_world(p_w, "optitrack"), [1.0, 2.0, 3.0], atol=1e-15)


def test_optitrack_up_is_world_up():
    np.testing.assert_allclose(axes.position_to_world([0, 1, 0], "optitrack"), [0, 0, 1], atol=1e-15)


def test_optitrack_pitch_90_deg():
    # Nose down by +90° pitch about y_w. y_w = -z_o, so in Motive it is -90° about z_o:
    # q_o = [cos 45°, 0, 0, -sin 45°].
    q_o = np.array([C45, 0.0, 0.0, -C45])
    R_wb = quat_to_rot(axes.quat_to_world(q_o, "optitrack"))
    np.testing.assert_allclose(R_wb, rot_y(math.pi / 2), atol=1e-12)
    np.testing.assert_allclose(R_wb @ [1, 0, 0], [0, 0, -1], atol=1e-12)  # the nose points down
    np.testing.assert_allclose(axes.quat_from_world(rot_to_quat(rot_y(math.pi / 2)), "optitrack"), q_o, atol=1e-12)


def test_optitrack_yaw_90_deg():
    # Yaw +90° about z_w = y_o: q_o = [cos 45°, 0, sin 45°, 0]; the nose goes to +y_w.
    q_o = np.array([C45, 0.0, C45, 0.0])
    R_wb = quat_to_rot(axes.quat_to_world(q_o, "optitrack"))
    np.testing.assert_allclose(R_wb, rot_z(math.pi / 2), atol=1e-12)


def test_optitrack_roll_30_deg():
    # Roll about x is the same axis in both conventions: the quaternion is unchanged.
    q = rot_to_quat(rot_x(math.radians(30)))
    np.testing.assert_allclose(axes.quat_to_world(q, "optitrack"), q, atol=1e-12)


@pytest.mark.parametrize("name", ["vicon", "zup"])
def test_zup_conventions_are_identity(name):
    R = rot_z(0.3) @ rot_y(-0.7) @ rot_x(1.1)
    np.testing.assert_allclose(axes.rotation_to_world(R, name), R, atol=1e-15)
    np.testing.assert_allclose(axes.position_to_world([1, 2, 3], name), [1, 2, 3])


def test_round_trip_over_a_grid_and_rotation_angle_kept():
    rng = np.random.default_rng(1)
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        p = rng.normal(size=3)
        p_o, q_o = axes.pose_from_world(p, q, "optitrack")
        p2, q2 = axes.pose_to_world(p_o, q_o, "optitrack")
        np.testing.assert_allclose(p2, p, atol=1e-12)
        assert abs(abs(float(np.dot(q2, q))) - 1.0) < 1e-12  # same rotation (q ~ -q)
        assert abs(abs(q_o[0]) - abs(q[0])) < 1e-12          # conjugation keeps the angle


def test_unknown_convention_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown mocap axes 'yup'.*optitrack"):
        axes.axes_matrix("yup")
