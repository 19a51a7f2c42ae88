"""Rotations, quaternions and the one conversion between the paper's z-up frames and MAVLink's.

Conventions (MODEL.md "Frames and angles"):
  * R_ab maps coordinates in frame b to coordinates in frame a (R_wb: body → world).
  * Quaternions are [w, x, y, z], body → world, Hamilton product; `rot_to_quat` returns w ≥ 0.
  * Inside famdq-link the world is ENU-like, z up (F_w), bodies FLU (x forward, y left, z up).
  * MAVLink speaks NED (world) and FRD (body). This module is the only place that converts:
      v_NED = T v_ENU with T = [[0,1,0],[1,0,0],[0,0,-1]]
      v_FRD = B v_FLU with B = diag(1,-1,-1)
      R_ned_frd = T R_enu_flu B     (both T and B are their own inverses).
Euler angles are for display and logs only; control never uses them.
"""

from __future__ import annotations

import math

import numpy as np

T_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
B_FRD_FLU = np.diag([1.0, -1.0, -1.0])
E1, E2, E3 = np.eye(3)


def hat(v) -> np.ndarray:
    """Skew matrix [v]× so that hat(v) @ u == cross(v, u)."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def vee(M) -> np.ndarray:
    """Inverse of hat for a skew matrix (uses the antisymmetric part)."""
    return np.array([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]]) * 0.5


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def expm_so3(omega) -> np.ndarray:
    """Rodrigues: rotation by angle |omega| about omega/|omega|."""
    w = np.asarray(omega, dtype=float)
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3) + hat(w)
    K = hat(w / angle)
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


def logm_so3(R) -> np.ndarray:
    """Rotation vector of R (angle in [0, π]); inverse of expm_so3."""
    c = (np.trace(R) - 1.0) * 0.5
    c = min(1.0, max(-1.0, c))
    angle = math.acos(c)
    if angle < 1e-9:
        return vee(R)  # vee takes the antisymmetric part: sin(angle)·axis ≈ angle·axis
    if math.pi - angle < 1e-6:
        # Near π: axis from the largest diagonal of (R + I)/2.
        M = (R + np.eye(3)) * 0.5
        i = int(np.argmax(np.diag(M)))
        axis = M[:, i] / math.sqrt(max(M[i, i], 1e-300))
        return axis / np.linalg.norm(axis) * angle
    return vee(R) * (angle / math.sin(angle))


def rotation_angle(R_a, R_b) -> float:
    """Geodesic angle between two rotations, rad in [0, π]: atan2(sin, cos) of M = R_aᵀR_b, sin from its skew part,
    cos from its trace — exact near 0, where acos of the trace alone resolves only ≈ 2e-8 rad (one ulp of 3 in the
    trace reads 3e-8, so equal rotations came out apart by a numpy build's rounding)."""
    return rotation_angle_rows(np.asarray(R_a, dtype=float).tolist(), np.asarray(R_b, dtype=float).tolist())


def quat_to_rot(q) -> np.ndarray:
    """[w, x, y, z] (any norm > 0) → rotation matrix."""
    w, x, y, z = np.asarray(q, dtype=float) / math.sqrt(float(np.dot(q, q)))
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rot_to_quat(R) -> np.ndarray:
    """Rotation matrix → unit quaternion [w, x, y, z] with w ≥ 0 (Shepperd's method)."""
    m = np.asarray(R, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2.0
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2.0
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2.0
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product a ⊗ b ([w, x, y, z])."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def quat_conj(q) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


# ---- the one z-up ⇄ NED/FRD conversion point ---------------------------------------------

def vec_enu_to_ned(v) -> np.ndarray:
    """World vector, z-up (ENU) → NED: [y, x, -z]."""
    return np.array([v[1], v[0], -v[2]], dtype=float)


vec_ned_to_enu = vec_enu_to_ned  # T is its own inverse


def vec_flu_to_frd(v) -> np.ndarray:
    """Body vector, FLU → FRD: [x, -y, -z]."""
    return np.array([v[0], -v[1], -v[2]], dtype=float)


vec_frd_to_flu = vec_flu_to_frd  # B is its own inverse


def rot_enu_flu_to_ned_frd(R_enu_flu) -> np.ndarray:
    """R_ned_frd = T R_enu_flu B."""
    return T_NED_ENU @ R_enu_flu @ B_FRD_FLU


rot_ned_frd_to_enu_flu = rot_enu_flu_to_ned_frd  # the same map: T and B are involutions


def quat_enu_flu_to_ned_frd(q_enu_flu) -> np.ndarray:
    """Body→world quaternion, z-up world / FLU body → NED world / FRD body (MAVLink)."""
    return rot_to_quat(rot_enu_flu_to_ned_frd(quat_to_rot(q_enu_flu)))


def quat_ned_frd_to_enu_flu(q_ned_frd) -> np.ndarray:
    """MAVLink's NED/FRD quaternion → the z-up/FLU one used inside famdq-link."""
    return rot_to_quat(rot_ned_frd_to_enu_flu(quat_to_rot(q_ned_frd)))


# ---- the same on plain floats, for hot paths (numpy's per-call overhead on 3×3 costs more than the
# arithmetic: ≈ 20 µs vs 0.5 µs per op chain, `famdq bench --only vec3_numpy_vs_float`). Matrices are
# tuples of 3 row tuples, vectors 3-tuples; results equal the numpy versions above to rounding. ---------

def expm_so3_rows(wx: float, wy: float, wz: float) -> tuple:
    """expm_so3 on floats: rotation by |ω| about ω/|ω| (Rodrigues), as rows."""
    a2 = wx * wx + wy * wy + wz * wz
    if a2 < 1e-24:
        return ((1.0, -wz, wy), (wz, 1.0, -wx), (-wy, wx, 1.0))
    a = math.sqrt(a2)
    s, c = math.sin(a) / a, (1.0 - math.cos(a)) / a2
    return ((1 - c * (wy * wy + wz * wz), c * wx * wy - s * wz, c * wx * wz + s * wy),
            (c * wx * wy + s * wz, 1 - c * (wx * wx + wz * wz), c * wy * wz - s * wx),
            (c * wx * wz - s * wy, c * wy * wz + s * wx, 1 - c * (wx * wx + wy * wy)))


def logm_so3_rows(M) -> tuple[float, float, float]:
    """logm_so3 on rows: rotation vector of M (angle in [0, π]); near π it hands over to logm_so3."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = M
    vx, vy, vz = 0.5 * (m21 - m12), 0.5 * (m02 - m20), 0.5 * (m10 - m01)
    c = 0.5 * (m00 + m11 + m22 - 1.0)
    if c > 1.0 - 1e-12:                       # angle < 1.4e-6 rad: sin(angle)·axis = angle·axis to 1e-12
        return vx, vy, vz
    if c < -0.999:                            # near π the antisymmetric part vanishes: numpy's careful branch
        r = logm_so3(np.array(M, dtype=float))
        return float(r[0]), float(r[1]), float(r[2])
    angle = math.acos(c)
    k = angle / math.sin(angle)
    return vx * k, vy * k, vz * k


def quat_to_rot_rows(w: float, x: float, y: float, z: float) -> tuple:
    """quat_to_rot on floats: [w, x, y, z] (any norm > 0) → rotation matrix rows."""
    n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w * n, x * n, y * n, z * n
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


def rotation_angle_rows(A, B) -> float:
    """rotation_angle on rows (nested lists 3×3): geodesic angle between two rotations, rad in [0, π]."""
    from famdq_link.control.linalg3 import mtm      # not at the top: famdq_link.control imports this module
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = mtm(A, B)
    s = 0.5 * math.sqrt((m21 - m12) ** 2 + (m02 - m20) ** 2 + (m10 - m01) ** 2)
    return math.atan2(s, 0.5 * (m00 + m11 + m22 - 1.0))


# ---- display only --------------------------------------------------------------------------

def euler_zyx(R) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad of R = R_z(yaw) R_y(pitch) R_x(roll). For display and logs only."""
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    roll = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(R[1, 0], R[0, 0])
    return roll, pitch, yaw


def rot_from_euler_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)
