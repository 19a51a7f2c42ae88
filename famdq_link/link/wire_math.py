"""The NED/FRD ⇄ z-up/FLU conversions of famdq_link.frames, on plain floats for the link's hot path.

Owner: H12. Same maps, same formulas (frames.py stays the one definition; tests/test_link_wire_math.py
checks these against it): R_ned_frd = T R_enu_flu B with T = [[0,1,0],[1,0,0],[0,0,−1]] and
B = diag(1, −1, −1), quaternions [w, x, y, z] by Shepperd's method with w ≥ 0. Written out because a
module link converts 2 × 200 setpoints and 2 × 50 attitudes a second, and numpy's per-call cost on
3 × 3 matrices is several times the arithmetic (measured: send_setpoint 94 → see the commit).
Rotations are nested lists (3 rows of 3 floats) or anything indexable the same way.
"""

from __future__ import annotations

import math


def rot_enu_flu_to_ned_frd(R) -> list:
    """z-up world ← FLU body → NED ← FRD (frames.rot_enu_flu_to_ned_frd): rows 0↔1 swapped, row 2
    negated, then columns 1 and 2 negated. The map is its own inverse."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = R
    return [[a10, -a11, -a12], [a00, -a01, -a02], [-a20, a21, a22]]


rot_ned_frd_to_enu_flu = rot_enu_flu_to_ned_frd


def rot_to_quat(m) -> tuple:
    """Rotation (nested lists) → unit quaternion (w, x, y, z), w ≥ 0 (frames.rot_to_quat)."""
    tr = m[0][0] + m[1][1] + m[2][2]
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = (0.25 * s, (m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s)
    elif m[0][0] > m[1][1] and m[0][0] > m[2][2]:
        s = math.sqrt(1.0 + m[0][0] - m[1][1] - m[2][2]) * 2.0
        q = ((m[2][1] - m[1][2]) / s, 0.25 * s, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s)
    elif m[1][1] > m[2][2]:
        s = math.sqrt(1.0 + m[1][1] - m[0][0] - m[2][2]) * 2.0
        q = ((m[0][2] - m[2][0]) / s, (m[0][1] + m[1][0]) / s, 0.25 * s, (m[1][2] + m[2][1]) / s)
    else:
        s = math.sqrt(1.0 + m[2][2] - m[0][0] - m[1][1]) * 2.0
        q = ((m[1][0] - m[0][1]) / s, (m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, 0.25 * s)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if q[0] < 0:
        n = -n
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def quat_ned_frd_of_enu_flu(R) -> tuple:
    """z-up world ← FLU body rotation (rows) → the NED ← FRD unit quaternion (w, x, y, z), w ≥ 0:
    rot_to_quat(rot_enu_flu_to_ned_frd(R)) with the permutation and signs substituted, so the
    same float operations in the same order give the same bits (a + (−b) is a − b exactly), without
    building the intermediate matrix (the link's setpoint hot path, 2 × 200 Hz)."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = R
    # m = [[a10, −a11, −a12], [a00, −a01, −a02], [−a20, a21, a22]]
    tr = a10 - a01 + a22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = (0.25 * s, (a21 + a02) / s, (-a12 + a20) / s, (a00 + a11) / s)
    elif a10 > -a01 and a10 > a22:
        s = math.sqrt(1.0 + a10 + a01 - a22) * 2.0
        q = ((a21 + a02) / s, 0.25 * s, (-a11 + a00) / s, (-a12 - a20) / s)
    elif -a01 > a22:
        s = math.sqrt(1.0 - a01 - a10 - a22) * 2.0
        q = ((-a12 + a20) / s, (-a11 + a00) / s, 0.25 * s, (-a02 + a21) / s)
    else:
        s = math.sqrt(1.0 + a22 - a10 + a01) * 2.0
        q = ((a00 + a11) / s, (-a12 - a20) / s, (-a02 + a21) / s, 0.25 * s)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if q[0] < 0:
        n = -n
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def quat_to_rot(q) -> list:
    """[w, x, y, z] (any norm > 0) → rotation (nested lists) (frames.quat_to_rot)."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]


def quat_ned_frd_to_enu_flu(q_ned_frd) -> tuple:
    """MAVLink's NED/FRD body→world quaternion → the z-up/FLU one (frames.quat_ned_frd_to_enu_flu)."""
    return rot_to_quat(rot_ned_frd_to_enu_flu(quat_to_rot(q_ned_frd)))


def vec_enu_to_ned(v) -> list:
    """World vector z-up → NED: [y, x, −z] (its own inverse)."""
    return [v[1], v[0], -v[2]]


def vec_flu_to_frd(v) -> list:
    """Body vector FLU → FRD: [x, −y, −z] (its own inverse)."""
    return [v[0], -v[1], -v[2]]
