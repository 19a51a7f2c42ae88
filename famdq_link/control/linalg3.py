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
    """A B (3×3)."""
    b0, b1, b2 = B
    return tuple((a[0] * b0[0] + a[1] * b1[0] + a[2] * b2[0],
                  a[0] * b0[1] + a[1] * b1[1] + a[2] * b2[1],
                  a[0] * b0[2] + a[1] * b1[2] + a[2] * b2[2]) for a in A)


def mtm(A, B) -> tuple:
    """Aᵀ B (3×3)."""
    a0, a1, a2 = A
    b0, b1, b2 = B
    return tuple((a0[i] * b0[0] + a1[i] * b1[0] + a2[i] * b2[0],
                  a0[i] * b0[1] + a1[i] * b1[1] + a2[i] * b2[1],
                  a0[i] * b0[2] + a1[i] * b1[2] + a2[i] * b2[2]) for i in range(3))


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
    """Angle of the rotation about y in the swing-twist split of M, rad in (−π, π].

    Exact for M = R_y(α) (returns α); for M = R_swing R_y(α) with the swing about an axis ⟂ y
    it returns α as well. Uses the quaternion of M: α = 2 atan2(q_y, q_w) with q_y ∝ M02 − M20,
    q_w ∝ 1 + tr M, written without the square roots.
    """
    qy = M[0][2] - M[2][0]            # 4 w q_y
    qw = 1.0 + M[0][0] + M[1][1] + M[2][2]   # 4 w²  (same positive factor 4w)
    if abs(qy) < 1e-15 and abs(qw) < 1e-15:
        # Rotation by π about an axis ⟂ ... fall back to the xz block (pure y rotation by π).
        return math.atan2(M[0][2], M[0][0])
    a = 2.0 * math.atan2(qy, qw)
    return a - 2.0 * math.pi if a > math.pi else (a + 2.0 * math.pi if a <= -math.pi else a)


def clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else (hi if x > hi else x)
