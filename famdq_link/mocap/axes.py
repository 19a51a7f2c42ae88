"""Axis conventions of motion-capture systems, and the conversion into famdq-link's world.

Inside famdq-link the world F_w is z up (ENU-like) and bodies are FLU (frames.py). Mocap systems
stream their own convention:

  * "optitrack": Motive's default is **y up** (x, y up, z; right-handed). The z-up world used
    here is x_w = x_o, y_w = -z_o, z_w = y_o, i.e. p_w = A p_o with
        A = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]   (a +90° rotation about x; det A = +1).
    A rigid body created in Motive with the vehicle level takes the y-up axes as its local
    frame, so its local frame is the y-up image of FLU, and the body rotation converts by
    conjugation: R_wb = A R_ob Aᵀ. For quaternions that is (w, A·v): the rotation angle is kept,
    the axis is re-expressed.
  * "vicon": Vicon streams z up, x forward — the same as F_w: identity.
  * "zup": any source already in F_w/FLU (the SITL truth, MAVLink after frames.py): identity.

libmotioncapture passes the poses through untouched (it only adds the MODELDEF offsets), so
this module is the one place the axis convention is applied on the flight side; the NatNet
emulation uses the inverse (`from_world`) so that the conversion is exercised end to end.
Quaternions are [w, x, y, z], body → world.
"""

from __future__ import annotations

import numpy as np

# p_w = A p_src for each convention (a proper rotation; its transpose is the inverse).
_A_OPTITRACK_YUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
AXES: dict[str, np.ndarray] = {
    "optitrack": _A_OPTITRACK_YUP,
    "vicon": np.eye(3),
    "zup": np.eye(3),
}


def _matrix(axes: str) -> np.ndarray:
    try:
        return AXES[axes]
    except KeyError:
        raise ValueError(f"unknown mocap axes {axes!r}: choose one of {sorted(AXES)}") from None


def axes_matrix(axes: str) -> np.ndarray:
    """The rotation A (p_w = A p_src) of a named convention; ValueError naming the choices."""
    return _matrix(axes).copy()


def position_to_world(p_src, axes: str) -> np.ndarray:
    """Position (m) in the mocap's frame → F_w (m, z up)."""
    return _matrix(axes) @ np.asarray(p_src, dtype=float)


def position_from_world(p_w, axes: str) -> np.ndarray:
    """Position (m) in F_w → the mocap's frame (inverse of `position_to_world`)."""
    return _matrix(axes).T @ np.asarray(p_w, dtype=float)


def rotation_to_world(R_src, axes: str) -> np.ndarray:
    """Body→mocap rotation (body axes in the mocap's convention) → R_wb (FLU body → F_w)."""
    A = _matrix(axes)
    return A @ np.asarray(R_src, dtype=float) @ A.T


def rotation_from_world(R_wb, axes: str) -> np.ndarray:
    """R_wb (FLU → F_w) → the body→mocap rotation the mocap would stream."""
    A = _matrix(axes)
    return A.T @ np.asarray(R_wb, dtype=float) @ A


def _conjugated(q, A) -> np.ndarray:
    # A R(q) Aᵀ is the rotation by the same angle about A·axis: (w, A v), normalised, w ≥ 0.
    q = np.asarray(q, dtype=float)
    out = np.empty(4)
    out[0] = q[0]
    out[1:] = A @ q[1:]
    out /= np.sqrt(out @ out)
    return -out if out[0] < 0 else out


def quat_to_world(q_src, axes: str) -> np.ndarray:
    """Body→mocap quaternion [w, x, y, z] → q_wb [w, x, y, z] (w ≥ 0)."""
    return _conjugated(q_src, _matrix(axes))


def quat_from_world(q_wb, axes: str) -> np.ndarray:
    """q_wb [w, x, y, z] (FLU → F_w) → the body→mocap quaternion [w, x, y, z] (w ≥ 0)."""
    return _conjugated(q_wb, _matrix(axes).T)


def pose_to_world(p_src, q_src, axes: str) -> tuple[np.ndarray, np.ndarray]:
    """(position m, quaternion) as streamed → (p_w, q_wb) in F_w."""
    return position_to_world(p_src, axes), quat_to_world(q_src, axes)


def pose_from_world(p_w, q_wb, axes: str) -> tuple[np.ndarray, np.ndarray]:
    """(p_w, q_wb) in F_w → (position, quaternion) as the mocap would stream them."""
    return position_from_world(p_w, axes), quat_from_world(q_wb, axes)
