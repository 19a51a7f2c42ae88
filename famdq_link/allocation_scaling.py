"""Step 1 of the allocation's limits (famdq_link/allocation.py): how far a level can be scaled.

Owner: H1 (issue 2). Along the segment t = b + σc of one module's thrust vector (F_e, N), the first
σ ≥ 0 where a limit is violated, in closed form (roots of the quadratic ball and hinge-cone
constraints, the linear half-planes of the θ arc): the priority scaling of `allocate` applies the
largest s ∈ [0, 1] that keeps both modules feasible. Pure scalar `math` (runs inside the tick).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

_TWO_PI = 2.0 * math.pi


def _max_step(b: Sequence[float], c: Sequence[float], f_max: float | None, k_phi: float | None) -> float:
    """Largest s ∈ [0, 1] with b + σc feasible for all σ ∈ [0, s] (b is assumed feasible).

    Constraints are quadratics g(σ) = ασ² + βσ + γ ≤ 0 along the segment:
      ball  |t|² − f_max² ≤ 0;   hinge cone (1 − k²) t_y² − k² (t_x² + t_z²) ≤ 0, k = sin φ_lim.
    """
    s = 1.0
    bx, by, bz = b
    cx, cy, cz = c
    if f_max is not None:
        s = min(s, _first_exit(cx * cx + cy * cy + cz * cz, 2.0 * (bx * cx + by * cy + bz * cz),
                               bx * bx + by * by + bz * bz - f_max * f_max))
    if k_phi is not None:
        k2 = k_phi * k_phi
        my = 1.0 - k2
        s = min(s, _first_exit(my * cy * cy - k2 * (cx * cx + cz * cz),
                               2.0 * (my * by * cy - k2 * (bx * cx + bz * cz)),
                               my * by * by - k2 * (bx * bx + bz * bz)))
    return max(0.0, s)


def _first_exit(a: float, b: float, g0: float) -> float:
    """First σ ≥ 0 where g(σ) = aσ² + bσ + g0 leaves g ≤ 0 (∞ if never); g0 ≤ 0 assumed (tolerant)."""
    scale = abs(a) + abs(b) + abs(g0)
    if scale == 0.0:
        return math.inf
    tol = 1e-12 * scale
    g0 = min(g0, 0.0)
    if abs(a) <= tol:
        return -g0 / b if b > tol else math.inf
    disc = b * b - 4.0 * a * g0
    if a < 0.0 and g0 - b * b / (4.0 * a) <= 1e-12 * (abs(g0) - b * b / (4.0 * a)):
        return math.inf                    # concave and its peak only touches 0 (a double root): no exit
    if a > 0.0:
        # Convex: g ≤ 0 between the roots, σ = 0 inside; exit at the larger root.
        return (-b + math.sqrt(max(disc, 0.0))) / (2.0 * a)
    # Concave: g ≤ 0 outside the roots (if any). Exit at the smaller root if it is ahead.
    if disc <= 0.0:
        return math.inf
    sq = math.sqrt(disc)
    r_lo, r_hi = sorted(((-b + sq) / (2.0 * a), (-b - sq) / (2.0 * a)))
    if r_hi <= 0.0:
        return math.inf
    if r_lo >= 0.0:
        return r_lo
    # σ = 0 lies between the roots although g(0) ≤ 0: only possible at a (rounded) root.
    return 0.0 if b > 0.0 else math.inf


def _half_line_below(h0: float, h1: float) -> tuple[float, float]:
    """{σ ≥ 0 : h0 + h1 σ < 0} as an interval (lo, hi); (inf, inf) when empty."""
    tol = 1e-12 * (abs(h0) + abs(h1))
    if abs(h1) <= tol:
        return (0.0, math.inf) if h0 < -tol else (math.inf, math.inf)
    r = -h0 / h1
    if h1 > 0.0:
        return (0.0, r) if r > 0.0 else (math.inf, math.inf)
    return (max(r, 0.0), math.inf)


def _theta_exit(b: Sequence[float], c: Sequence[float], lo: float, hi: float) -> float:
    """First σ ≥ 0 where the pitch θ = atan2(t_x, t_z) of b + σc leaves the arc [lo, hi] (∞ if never).

    s_β(v) = v_x cos β − v_z sin β has the sign of sin(ψ − β) for v at angle ψ. An arc of width
    ≤ π is the intersection of two half-planes (leave it when either fails); a wider arc is
    the complement of a convex wedge (leave it when both forbidden conditions hold). θ = 0/0
    (thrust along ±y) counts as inside.
    """
    width = hi - lo
    if width >= _TWO_PI:
        return math.inf
    cl, sl, ch, sh = math.cos(lo), math.sin(lo), math.cos(hi), math.sin(hi)
    lo0, lo1 = b[0] * cl - b[2] * sl, c[0] * cl - c[2] * sl          # s_lo along the segment
    hi0, hi1 = b[0] * ch - b[2] * sh, c[0] * ch - c[2] * sh          # s_hi along the segment
    a_lo = _half_line_below(lo0, lo1)                                # where s_lo < 0
    a_hi = _half_line_below(-hi0, -hi1)                              # where s_hi > 0
    if width <= math.pi:
        return min(a_lo[0], a_hi[0])
    start, end = max(a_lo[0], a_hi[0]), min(a_lo[1], a_hi[1])
    return start if start < end else math.inf
