"""Small 3-vector / 3×3 helpers on plain floats (tuples and row lists), for the controller's hot path.

Why not numpy here: one controller tick does a few dozen 3-vector operations; numpy's
per-call overhead (≈ 1 µs each) costs more than the arithmetic (measured with `famdq bench`).
Matrices are row-major sequences of 3 rows; vectors are 3-sequences. Pure functions.
"""

from __future__ import annotations

import math


def to_rows(R) -> tuple:
    """A 3×3 numpy array (or nested sequence) → tuple of row lists of floats."""
    return tuple(R.tolist()) if hasattr(R, "tolist") else tuple(list(map(float, r)) for r in R)


def mv(R, v) -> tuple[float, float, float]:
    """R v."""
    r0, r1, r2 = R
    x, y, z = v
    return (r0[0] * x + r0[1] * y + r0[2] * z, r1[0] * x + r1[1] * y + r1[2] * z, r2[0] * x + r2[1] * y + r2[2] * z)


def mtv(R, v) -> tuple[float, float, float]:
    """Rᵀ v."""
    r0, r1, r2 = R
    x, y, z = v
    return (r0[0] * x + r1[0] * y + r2[0] * z, r0[1] * x + r1[1] * y + r2[1] * z, r0[2] * x + r1[2] * y + r2[2] * z)


def mm(A, B) -> tuple:
    """A B (3×3), unrolled (hot path)."""
    a0, a1, a2 = A
    b0, b1, b2 = B
    b00, b01, b02 = b0
    b10, b11, b12 = b1
    b20, b21, b22 = b2
    return ((a0[0] * b00 + a0[1] * b10 + a0[2] * b20, a0[0] * b01 + a0[1] * b11 + a0[2] * b21,
             a0[0] * b02 + a0[1] * b12 + a0[2] * b22),
            (a1[0] * b00 + a1[1] * b10 + a1[2] * b20, a1[0] * b01 + a1[1] * b11 + a1[2] * b21,
             a1[0] * b02 + a1[1] * b12 + a1[2] * b22),
            (a2[0] * b00 + a2[1] * b10 + a2[2] * b20, a2[0] * b01 + a2[1] * b11 + a2[2] * b21,
             a2[0] * b02 + a2[1] * b12 + a2[2] * b22))


def mtm(A, B) -> tuple:
    """Aᵀ B (3×3), unrolled (hot path)."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = A
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = B
    return ((a00 * b00 + a10 * b10 + a20 * b20, a00 * b01 + a10 * b11 + a20 * b21, a00 * b02 + a10 * b12 + a20 * b22),
            (a01 * b00 + a11 * b10 + a21 * b20, a01 * b01 + a11 * b11 + a21 * b21, a01 * b02 + a11 * b12 + a21 * b22),
            (a02 * b00 + a12 * b10 + a22 * b20, a02 * b01 + a12 * b11 + a22 * b21, a02 * b02 + a12 * b12 + a22 * b22))


def col(R, j: int) -> tuple[float, float, float]:
    """Column j of R (R e_j)."""
    return (R[0][j], R[1][j], R[2][j])


def cross(a, b) -> tuple[float, float, float]:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def norm(a) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def roty(a: float) -> tuple:
    """R_y(a) as rows."""
    c, s = math.cos(a), math.sin(a)
    return ((c, 0.0, s), (0.0, 1.0, 0.0), (-s, 0.0, c))


def rot_y_then_x(theta: float, phi: float) -> tuple:
    """R_y(θ) R_x(φ) as rows (module attitude relative to the EE, MODEL.md)."""
    cp, sp, ct, st = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
    return ((ct, st * sp, st * cp), (0.0, cp, -sp), (-st, ct * sp, ct * cp))


def twist_y(M) -> float:
    """Angle of the rotation about y in the swing–twist split of M, rad in (−π, π].

    M = R_swing R_y(α) (or R_y(α) R_swing) with the swing about an axis ⟂ y gives α. From the
    quaternion of M (Shepperd's branch for accuracy everywhere, also near w = 0):
    α = 2 atan2(q_y, q_w); the sign of q does not matter. Undefined (returns some angle) only when
    M is a half turn about an axis ⟂ y.
    """
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = M
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, y = 0.25 * s, (m02 - m20) / s
    elif m11 >= m00 and m11 >= m22:
        s = 2.0 * math.sqrt(max(1.0 + m11 - m00 - m22, 1e-300))
        w, y = (m02 - m20) / s, 0.25 * s
    elif m00 >= m22:
        s = 2.0 * math.sqrt(max(1.0 + m00 - m11 - m22, 1e-300))
        w, y = (m21 - m12) / s, (m01 + m10) / s
    else:
        s = 2.0 * math.sqrt(max(1.0 + m22 - m00 - m11, 1e-300))
        w, y = (m10 - m01) / s, (m12 + m21) / s
    return _twist_angle(y, w)


def _twist_angle(y: float, w: float) -> float:
    """2·atan2(y, w) wrapped to (−π, π]: the twist angle of the quaternion part (w, y)."""
    a = 2.0 * math.atan2(y, w)
    if a > math.pi:
        a -= 2.0 * math.pi
    elif a <= -math.pi:
        a += 2.0 * math.pi
    return a


def twist_y_tm(A, B) -> float:
    """twist_y(Aᵀ B), equal to it bit for bit, computing only the entries of Aᵀ B the branch needs.

    The servo command's hot path (control/pointing.py `servo_command`): usually 5 of the 9 entries.
    """
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = A
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = B
    m00 = a00 * b00 + a10 * b10 + a20 * b20
    m11 = a01 * b01 + a11 * b11 + a21 * b21
    m22 = a02 * b02 + a12 * b12 + a22 * b22
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        m02 = a00 * b02 + a10 * b12 + a20 * b22
        m20 = a02 * b00 + a12 * b10 + a22 * b20
        return _twist_angle((m02 - m20) / s, 0.25 * s)
    return twist_y(mtm(A, B))


def clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else (hi if x > hi else x)
