"""Closed-form allocation: desired wrench in F_e → module thrusts and joint angles.

Owner: H1 (issue 2). MODEL.md "Allocation (closed form)"; inverts paper eq. fmtaum.

Demand: f^e = (fx, fy, fz) in N and τx^e, τz^e in N·m, all in F_e at O_b; L = arm_length_m.
With the balancing constraint t_1y = t_2y (f1 sinφ1 = f2 sinφ2):
    t_1 = ((fx + τz/L)/2, fy/2, (fz − τx/L)/2),   t_2 = ((fx − τz/L)/2, fy/2, (fz + τx/L)/2)
    f_i = |t_i|; branch A: φi = asin(−t_iy/f_i), θi = atan2(t_ix, t_iz)   (cos φi ≥ 0)
                 branch B: φi = π − φi^A (wrapped to (−π, π]), θi = atan2(−t_ix, −t_iz)
Both branches give the same t_i. Per module the branch whose R_d = R_y(θ) R_x(φ) maximises
tr(R_currentᵀ R_d) = cosΔθ + cosΔφ + cosΔθ cosΔφ is chosen (closest to now; without
`current`, branch A). A call with only the four positional arguments (and `current`) is
exactly this closed form: no limit, no clipping.

What the paper leaves open, decided here:
  * f_i ≤ zero_thrust_n: the attitude is undefined → hold the current (φi, θi) (zeros without
    `current`); the thrust is the tiny |t_i| (or f_min with limits). `degenerate[i] = "zero_thrust"`.
  * φi → ±90° (t_ix, t_iz both ≈ 0): θi is undefined → hold the current θi; the thrust vector
    f_i [0, ∓1, 0] does not depend on θi, so nothing is lost. `degenerate[i] = "phi_90"`.
  * Limits (keyword-only, all optional): thrust bounds (f_min, f_max) per module, the passive
    hinge limit |φi| ≤ φ_lim, the pitch ranges of θ1 (the servo) and θ2, and the C-frame hinge
    |θ2 − θ1| ≤ cframe_limit. Enforced as follows, in this order:
      1. Priority scaling (f_max, φ_lim, θ ranges). The demand is split into four levels, each
         with its exact contribution to t_1 and t_2:  vertical fz (gravity compensation) — lateral
         (fx, fy) — τx — τz.  Level by level, most important first, the largest factor
         s_k ∈ [0, 1] is applied to that level such that |t_i| ≤ f_max, |t_iy| ≤ |t_i| sin φ_lim
         and θi^A = atan2(t_ix, t_iz) ∈ [lo_i, hi_i] hold for both modules all along the way,
         given the levels already placed (closed-form roots of the quadratic and linear
         constraints along the segment, so exact, no iteration). Given up first: the
         yaw torque τz, then τx, then the lateral force, and the vertical force last. Why this
         order: losing fz drops the vehicle; losing lateral force drifts it slowly (the outer
         loop's integrator takes it back); τx/τz only slow the rod's pointing, which recovers once
         the demand falls. τz before τx because τz competes directly with fx for t_ix while τx
         only redistributes fz between the modules. Scaling a level keeps its direction and
         keeps t_1y = t_2y.
      2. f_min: a module below f_min is raised to f_min along the same direction (≤ f_min of
         excess force; an armed rotor cannot spin slower).
      3. What step 1 cannot see — the C-frame hinge |θ2 − θ1| ≤ cframe_limit (couples the two
         modules) and a branch-B angle out of range: θ is first moved by 2π into its range if
         that works (same attitude), else θ1 is clipped to its range, then θ2 to its range and
         to [θ1 − cframe_limit, θ1 + cframe_limit]; the thrust of a clipped module becomes the
         component of t_i along the attainable axis, within [f_min, f_max].
    Whatever was given up is reported: `achieved_f_e`, `achieved_tau_e` (forward map of the
    outputs, exact) and `wrench_error` = demanded − achieved (fx, fy, fz, τx, τz).
  * Non-finite or malformed input raises ValueError naming the argument. Outputs are always finite.

Pure function of its arguments; scalar `math` on purpose (this runs every controller tick and
numpy's per-call overhead on 3-vectors costs more than the arithmetic; see `famdq bench`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from famdq_link.allocation_scaling import _max_step, _theta_exit

_TWO_PI = 2.0 * math.pi
LEVELS = ("vertical", "lateral", "tau_x", "tau_z")


@dataclass(frozen=True)
class AllocationLimits:
    """Vehicle limits for `allocate` (all optional). Angles in rad, thrust in N per module."""
    thrust_limits_n: tuple[float, float] | None = None        # (f_min, f_max) of one module
    phi_limit_rad: float | None = None                        # |φi| ≤ this (passive hinges)
    theta_limits_rad: tuple[tuple[float, float], tuple[float, float]] | None = None  # (lo, hi) of θ1, θ2
    cframe_limit_rad: float | None = None                     # |θ2 − θ1| ≤ this (C-frame hinge)

    @classmethod
    def from_vehicle(cls, vehicle) -> "AllocationLimits":
        """Limits of a `famdq_link.vehicle.Vehicle`: module thrust bounds, hinge stops, servo range."""
        servo = vehicle.servo.range_rad
        cf = vehicle.joints.cframe_limit_rad
        return cls(thrust_limits_n=(vehicle.module_min_thrust_n, vehicle.module_max_thrust_n),
                   phi_limit_rad=vehicle.joints.phi_limit_rad,
                   theta_limits_rad=((-servo, servo), (-servo - cf, servo + cf)),
                   cframe_limit_rad=cf)

    def as_kwargs(self) -> dict:
        return {"thrust_limits_n": self.thrust_limits_n, "phi_limit_rad": self.phi_limit_rad,
                "theta_limits_rad": self.theta_limits_rad, "cframe_limit_rad": self.cframe_limit_rad}


@dataclass(slots=True)
class Allocation:
    """Result of `allocate`. Pairs are (module 1, module 2). (Not frozen: a frozen dataclass costs ≈ 2 µs to build.)"""
    thrust_n: tuple[float, float]                  # collective module thrust f_i, N
    phi_rad: tuple[float, float]                   # hinge angles φi, rad in (−π, π]
    theta_rad: tuple[float, float]                 # pitch relative to the EE θi, rad in (−π, π]
    branch: tuple[str, str]                        # 'A' (cos φ ≥ 0) or 'B' per module
    saturated: bool                                # anything at all was given up or clipped
    scale: tuple[float, float, float, float]       # factor kept of each level (LEVELS order)
    achieved_f_e: tuple[float, float, float]       # forward map of the outputs, N, F_e
    achieved_tau_e: tuple[float, float, float]     # likewise, N·m (τy always 0)
    wrench_error: tuple[float, float, float, float, float]  # demanded − achieved (fx, fy, fz, τx, τz)
    degenerate: tuple[str, str] = ("", "")         # '', 'zero_thrust' or 'phi_90' per module
    clipped: tuple[str, ...] = field(default_factory=tuple)  # names of the limits that acted


def _finite(name: str, v) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be a finite number, got {v!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{name}: must be finite, got {v!r}")
    return x


def _wrap(a: float) -> float:
    """Angle into (−π, π]."""
    a = math.fmod(a + math.pi, _TWO_PI)
    if a <= 0.0:
        a += _TWO_PI
    return a - math.pi


def _closeness(phi: float, theta: float, cur_phi: float, cur_theta: float) -> float:
    """tr(R_curᵀ R_d) for R = R_y(θ) R_x(φ): = cosΔθ + cosΔφ + cosΔθ cosΔφ (both R_x, R_y commute out)."""
    cp, ct = math.cos(phi - cur_phi), math.cos(theta - cur_theta)
    return ct + cp + ct * cp


def _feasible(t: Sequence[float], f_max: float | None, k_phi: float | None, th: tuple[float, float] | None) -> bool:
    """t within |t| ≤ f_max, |t_y| ≤ |t| sin φ_lim and θ^A = atan2(t_x, t_z) ∈ [lo, hi] (the limits step 1 enforces)."""
    x, y, z = t
    n2 = x * x + y * y + z * z
    if f_max is not None and n2 > f_max * f_max:
        return False
    if k_phi is not None and y * y > k_phi * k_phi * n2:
        return False
    if th is not None and (x != 0.0 or z != 0.0) and th[1] - th[0] < _TWO_PI:
        a = math.atan2(x, z)
        lo, hi = th
        if not (lo <= a <= hi or lo <= a + _TWO_PI <= hi or lo <= a - _TWO_PI <= hi):
            return False
    return True


def _parse_limits(thrust_limits_n, phi_limit_rad, theta_limits_rad, cframe_limit_rad, limits):
    if limits is not None:
        if not isinstance(limits, AllocationLimits):
            raise ValueError(f"limits: expected an AllocationLimits, got {type(limits).__name__}")
        thrust_limits_n = limits.thrust_limits_n if thrust_limits_n is None else thrust_limits_n
        phi_limit_rad = limits.phi_limit_rad if phi_limit_rad is None else phi_limit_rad
        theta_limits_rad = limits.theta_limits_rad if theta_limits_rad is None else theta_limits_rad
        cframe_limit_rad = limits.cframe_limit_rad if cframe_limit_rad is None else cframe_limit_rad
    f_min = f_max = None
    if thrust_limits_n is not None:
        if len(thrust_limits_n) != 2:
            raise ValueError("thrust_limits_n: expected (f_min, f_max) in N")
        f_min = _finite("thrust_limits_n[0]", thrust_limits_n[0])
        f_max = _finite("thrust_limits_n[1]", thrust_limits_n[1])
        if not 0.0 <= f_min < f_max:
            raise ValueError(f"thrust_limits_n: need 0 ≤ f_min < f_max, got ({f_min}, {f_max}) N")
    k_phi = phi_lim = None
    if phi_limit_rad is not None:
        phi_lim = _finite("phi_limit_rad", phi_limit_rad)
        if not 0.0 < phi_lim <= math.pi / 2:
            raise ValueError(f"phi_limit_rad: must be in (0, π/2] rad, got {phi_lim}")
        k_phi = math.sin(phi_lim) if phi_lim < math.pi / 2 else None   # π/2 constrains nothing
    th = None
    if theta_limits_rad is not None:
        pairs = theta_limits_rad
        if len(pairs) == 2 and not hasattr(pairs[0], "__len__"):
            pairs = (pairs, pairs)                         # one (lo, hi) for both modules
        if len(pairs) != 2:
            raise ValueError("theta_limits_rad: expected ((lo1, hi1), (lo2, hi2)) or (lo, hi) in rad")
        th = []
        for i, p in enumerate(pairs):
            if len(p) != 2:
                raise ValueError(f"theta_limits_rad[{i}]: expected (lo, hi) in rad")
            lo, hi = _finite(f"theta_limits_rad[{i}][0]", p[0]), _finite(f"theta_limits_rad[{i}][1]", p[1])
            if not lo < hi:
                raise ValueError(f"theta_limits_rad[{i}]: need lo < hi, got ({lo}, {hi})")
            th.append((lo, hi))
    cf = None
    if cframe_limit_rad is not None:
        cf = _finite("cframe_limit_rad", cframe_limit_rad)
        if cf <= 0.0:
            raise ValueError(f"cframe_limit_rad: must be > 0 rad, got {cf}")
    return f_min, f_max, phi_lim, k_phi, th, cf


def allocate(f_e, tau_x, tau_z, arm_length_m, current=None, *, thrust_limits_n=None, phi_limit_rad=None,
             theta_limits_rad=None, cframe_limit_rad=None, limits: AllocationLimits | None = None,
             zero_thrust_n: float = 1e-9) -> Allocation:
    """Module thrusts and joint angles for a wrench demand (see the module docstring for the rules).

    f_e: desired force at O_b in F_e, N (3). tau_x, tau_z: desired torque about x_e, z_e, N·m.
    arm_length_m: L, m. current: ((φ1, θ1), (φ2, θ2)) today's joint angles, rad, for the
    branch choice and for holding undefined angles. Keyword-only limits as in `AllocationLimits`
    (or `limits=AllocationLimits(...)`); without them the paper's closed form is solved exactly.
    zero_thrust_n: below this module thrust, N, the module attitude counts as undefined.
    Returns an `Allocation`.
    """
    try:
        n = len(f_e)
    except TypeError:
        raise ValueError(f"f_e: expected a 3-vector in N, got {f_e!r}") from None
    if n != 3:
        raise ValueError(f"f_e: expected a 3-vector in N, got {n} items")
    try:                                      # fast path: one finiteness test for all scalars
        fx, fy, fz, tx_d, tz_d, L = (float(f_e[0]), float(f_e[1]), float(f_e[2]), float(tau_x), float(tau_z),
                                     float(arm_length_m))
        total = abs(fx) + abs(fy) + abs(fz) + abs(tx_d) + abs(tz_d) + abs(L)
    except (TypeError, ValueError):
        total = math.nan
    if not math.isfinite(total):              # slow path: name the culprit
        fx, fy, fz = (_finite(f"f_e[{i}]", f_e[i]) for i in range(3))
        tx_d = _finite("tau_x", tau_x)
        tz_d = _finite("tau_z", tau_z)
        L = _finite("arm_length_m", arm_length_m)
        raise ValueError("f_e, tau_x, tau_z, arm_length_m: too large to be a wrench demand")
    if L <= 0.0:
        raise ValueError(f"arm_length_m: must be > 0 m, got {L}")
    if current is None:
        cur = ((0.0, 0.0), (0.0, 0.0))
        have_current = False
    else:
        try:
            (p1, q1), (p2, q2) = current
            cur = ((float(p1), float(q1)), (float(p2), float(q2)))
            ok = math.isfinite(abs(cur[0][0]) + abs(cur[0][1]) + abs(cur[1][0]) + abs(cur[1][1]))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            try:
                if len(current) != 2 or any(len(c) != 2 for c in current):
                    raise TypeError
            except TypeError:
                raise ValueError("current: expected ((phi1, theta1), (phi2, theta2)) in rad") from None
            for i in range(2):
                _finite(f"current[{i}][0]", current[i][0])
                _finite(f"current[{i}][1]", current[i][1])
            raise ValueError("current: joint angles too large")
        have_current = True
    if (limits is not None and thrust_limits_n is None and phi_limit_rad is None and theta_limits_rad is None
            and cframe_limit_rad is None and isinstance(limits, AllocationLimits)):
        parsed = limits.__dict__.get("_parsed")
        if parsed is None:                      # validated once per limits object, then reused every tick
            parsed = _parse_limits(None, None, None, None, limits)
            object.__setattr__(limits, "_parsed", parsed)
    else:
        parsed = _parse_limits(thrust_limits_n, phi_limit_rad, theta_limits_rad, cframe_limit_rad, limits)
    f_min, f_max, phi_lim, k_phi, th_lim, cf_lim = parsed
    eps_f = zero_thrust_n if type(zero_thrust_n) is float and math.isfinite(zero_thrust_n) else \
        _finite("zero_thrust_n", zero_thrust_n)
    if have_current and f_max is not None and k_phi is not None and th_lim is not None and cf_lim is not None:
        done = _within_limits(fx, fy, fz, tx_d, tz_d, L, cur, f_min, f_max, phi_lim, k_phi, th_lim, cf_lim, eps_f)
        if done is not None:
            return done

    # Each level's contribution to (t_1, t_2), F_e, N (module docstring).
    hx, hy, hz, ax, az = 0.5 * fx, 0.5 * fy, 0.5 * fz, 0.5 * tx_d / L, 0.5 * tz_d / L
    clipped: list[str] = []
    t = [[hx + az, hy, hz - ax], [hx - az, hy, hz + ax]]
    if f_max is None and k_phi is None and th_lim is None:
        scale = (1.0, 1.0, 1.0, 1.0)
    elif _feasible(t[0], f_max, k_phi, th_lim[0] if th_lim else None) and \
            _feasible(t[1], f_max, k_phi, th_lim[1] if th_lim else None):
        scale = (1.0, 1.0, 1.0, 1.0)           # the whole demand fits: nothing to give up
    else:
        t = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
        kept = []
        contributions = (
            ((0.0, 0.0, hz), (0.0, 0.0, hz)),       # vertical
            ((hx, hy, 0.0), (hx, hy, 0.0)),         # lateral
            ((0.0, 0.0, -ax), (0.0, 0.0, ax)),      # tau_x
            ((az, 0.0, 0.0), (-az, 0.0, 0.0)),      # tau_z
        )
        for c1, c2 in contributions:
            s = min(_max_step(t[0], c1, f_max, k_phi), _max_step(t[1], c2, f_max, k_phi))
            if th_lim is not None:
                s = min(s, _theta_exit(t[0], c1, *th_lim[0]), _theta_exit(t[1], c2, *th_lim[1]))
            s = max(s, 0.0)
            if s > 1.0 - 1e-12:
                s = 1.0
            for ti, ci in ((t[0], c1), (t[1], c2)):
                ti[0] += s * ci[0]
                ti[1] += s * ci[1]
                ti[2] += s * ci[2]
            kept.append(s)
        scale = tuple(kept)
        if any(s < 1.0 for s in scale):
            clipped.append("priority_scaling")

    thrust, phis, thetas, branches, degenerate = [], [], [], [], []
    for i in range(2):
        tix, tiy, tiz = t[i]
        f = math.sqrt(tix * tix + tiy * tiy + tiz * tiz)
        cphi, ctheta = cur[i]
        if f <= eps_f:
            phi, theta, br, deg = cphi, ctheta, "A" if math.cos(cphi) >= 0.0 else "B", "zero_thrust"
            if f_min is not None and f < f_min:
                f = f_min
                clipped.append(f"thrust_min[{i}]")
        else:
            if f_min is not None and f < f_min:
                f = f_min                                   # same direction, a little more thrust
                clipped.append(f"thrust_min[{i}]")
            h_xz = math.hypot(tix, tiz)
            phi_a = math.atan2(-tiy, h_xz)             # = asin(−t_y/f), well conditioned near ±90°
            if h_xz <= eps_f:
                # φ = ±90°: θ undefined, the thrust vector does not depend on it → hold θ.
                deg = "phi_90"
                theta_a = theta_b = ctheta
            else:
                deg = ""
                theta_a = math.atan2(tix, tiz)
                theta_b = math.atan2(-tix, -tiz)
            phi_b = _wrap(math.pi - phi_a)
            ok_a = ok_b = True
            if phi_lim is not None:
                ok_a, ok_b = abs(phi_a) <= phi_lim + 1e-12, abs(phi_b) <= phi_lim + 1e-12
                if not ok_a and not ok_b:
                    ok_a = True                              # neither fits: branch A (clipped below)
            if ok_a and ok_b and have_current:
                ca = _closeness(phi_a, theta_a, cphi, ctheta)
                cb = _closeness(phi_b, theta_b, cphi, ctheta)
                br, phi, theta = ("B", phi_b, theta_b) if cb > ca else ("A", phi_a, theta_a)
            elif ok_a:
                br, phi, theta = "A", phi_a, theta_a
            else:
                br, phi, theta = "B", phi_b, theta_b
        thrust.append(f)
        phis.append(phi)
        thetas.append(theta)
        branches.append(br)
        degenerate.append(deg)

    # Hinge limit: step 1 keeps |φ| ≤ φ_lim up to rounding at its tolerance; make it exact here.
    if phi_lim is not None:
        for i in range(2):
            if abs(phis[i]) > phi_lim:
                phis[i] = math.copysign(phi_lim, phis[i])
                thrust[i] = _along(t[i], phis[i], thetas[i], f_min, f_max)
                clipped.append(f"phi_limit[{i}]")

    # Joint ranges of θ (servo θ1, θ2, C-frame θ2 − θ1): clip, then keep the attainable thrust component.
    if th_lim is not None or cf_lim is not None:
        new_theta = list(thetas)
        if th_lim is not None:
            for i in range(2):
                lo, hi = th_lim[i]
                if not lo <= new_theta[i] <= hi:
                    shifted = lo + math.fmod(new_theta[i] - lo, _TWO_PI) % _TWO_PI   # the same angle in [lo, lo + 2π)
                    if shifted <= hi:
                        thetas[i] = new_theta[i] = shifted                 # same attitude, in range
            new_theta[0] = min(max(new_theta[0], th_lim[0][0]), th_lim[0][1])
        lo2, hi2 = (th_lim[1] if th_lim is not None else (-math.inf, math.inf))
        if cf_lim is not None:
            lo2, hi2 = max(lo2, new_theta[0] - cf_lim), min(hi2, new_theta[0] + cf_lim)
        if lo2 <= hi2:
            new_theta[1] = min(max(new_theta[1], lo2), hi2)
        for i in range(2):
            if new_theta[i] != thetas[i]:
                clipped.append(f"theta_range[{i}]")
                thetas[i] = new_theta[i]
                thrust[i] = _along(t[i], phis[i], thetas[i], f_min, f_max)

    # Forward map of what we command (paper eq. fmtaum), for the report of what was given up.
    a1 = _t(thrust[0], phis[0], thetas[0])
    a2 = _t(thrust[1], phis[1], thetas[1])
    ach_f = (a1[0] + a2[0], a1[1] + a2[1], a1[2] + a2[2])
    ach_tau = (L * (a2[2] - a1[2]), 0.0, L * (a1[0] - a2[0]))
    err = (fx - ach_f[0], fy - ach_f[1], fz - ach_f[2], tx_d - ach_tau[0], tz_d - ach_tau[2])
    return Allocation(
        thrust_n=(thrust[0], thrust[1]), phi_rad=(phis[0], phis[1]), theta_rad=(thetas[0], thetas[1]),
        branch=(branches[0], branches[1]), saturated=bool(clipped), scale=scale,
        achieved_f_e=ach_f, achieved_tau_e=ach_tau, wrench_error=err,
        degenerate=(degenerate[0], degenerate[1]), clipped=tuple(clipped))


def allocate_floats(fx: float, fy: float, fz: float, tau_x: float, tau_z: float, arm_length_m: float,
                    phi1: float, theta1: float, phi2: float, theta2: float, limits: AllocationLimits) -> Allocation:
    """`allocate((fx, fy, fz), tau_x, tau_z, arm_length_m, ((phi1, theta1), (phi2, theta2)), limits=limits)`,
    the same result, for a caller on the hot path that holds Python floats (the controller tick): the
    common case goes straight to the written-out solution, without re-checking and re-packing the
    arguments; anything else (a non-finite value, limits missing, a limit acting) is handed to `allocate`."""
    parsed = limits.__dict__.get("_parsed") if type(limits) is AllocationLimits else None
    if (parsed is not None and math.isfinite(fx + fy + fz + tau_x + tau_z + phi1 + theta1 + phi2 + theta2)
            and arm_length_m > 0.0 and math.isfinite(arm_length_m)):
        f_min, f_max, phi_lim, k_phi, th_lim, cf_lim = parsed   # (a sum is finite only if every term is)
        if f_max is not None and k_phi is not None and th_lim is not None and cf_lim is not None:
            done = _within_limits(fx, fy, fz, tau_x, tau_z, arm_length_m, ((phi1, theta1), (phi2, theta2)),
                                  f_min, f_max, phi_lim, k_phi, th_lim, cf_lim, 1e-9)
            if done is not None:
                return done
    return allocate((fx, fy, fz), tau_x, tau_z, arm_length_m, ((phi1, theta1), (phi2, theta2)), limits=limits)


_NO_SCALE = (1.0, 1.0, 1.0, 1.0)
_NONE_DEGENERATE = ("", "")


def _within_limits(fx, fy, fz, tx_d, tz_d, L, cur, f_min, f_max, phi_lim, k_phi, th_lim, cf_lim, eps_f):
    """`allocate`'s common case on plain floats — all four limits, `current` given, the whole demand
    feasible, no hinge or θ-range clip, no degenerate module — or None (then `allocate` takes its
    general path). The same float operations in the same order as the general path (same bits):
    _feasible, the branch choice (_wrap, _closeness) and the forward map (_t) written out, the
    feasibility's |t|² reused for f = |t|, its atan2(t_x, t_z) for θ^A."""
    hx, hy, hz, ax, az = 0.5 * fx, 0.5 * fy, 0.5 * fz, 0.5 * tx_d / L, 0.5 * tz_d / L
    f_max2, k2 = f_max * f_max, k_phi * k_phi
    pi, two_pi, atan2, cos = math.pi, _TWO_PI, math.atan2, math.cos
    clipped = None
    out = []
    for tix, tiy, tiz, (lo, hi), (cphi, ctheta) in ((hx + az, hy, hz - ax, th_lim[0], cur[0]),
                                                    (hx - az, hy, hz + ax, th_lim[1], cur[1])):
        n2 = tix * tix + tiy * tiy + tiz * tiz
        if n2 > f_max2 or tiy * tiy > k2 * n2 or not (tix != 0.0 or tiz != 0.0):
            return None                     # infeasible (priority scaling), or t along ±y
        theta_a = atan2(tix, tiz)
        if hi - lo < two_pi and not (lo <= theta_a <= hi or lo <= theta_a + two_pi <= hi
                                     or lo <= theta_a - two_pi <= hi):
            return None                     # an arc ≥ 2π constrains nothing (as in _feasible)
        f = math.sqrt(n2)
        if f <= eps_f:
            return None
        if f_min is not None and f < f_min:
            f = f_min                                   # same direction, a little more thrust
            clipped = [] if clipped is None else clipped
            clipped.append(f"thrust_min[{len(out)}]")
        h_xz = math.hypot(tix, tiz)
        if h_xz <= eps_f:
            return None
        phi_a = atan2(-tiy, h_xz)
        phi_b = math.fmod(pi - phi_a + pi, two_pi)   # _wrap(π − φ^A)
        if phi_b <= 0.0:
            phi_b += two_pi
        phi_b = phi_b - pi
        ok_a, ok_b = abs(phi_a) <= phi_lim + 1e-12, abs(phi_b) <= phi_lim + 1e-12
        if not ok_a and not ok_b:
            ok_a = True
        if ok_a and ok_b:
            theta_b = atan2(-tix, -tiz)
            cp, ct = cos(phi_a - cphi), cos(theta_a - ctheta)
            ca = ct + cp + ct * cp
            cp, ct = cos(phi_b - cphi), cos(theta_b - ctheta)
            cb = ct + cp + ct * cp
            br, phi, theta = ("B", phi_b, theta_b) if cb > ca else ("A", phi_a, theta_a)
        elif ok_a:                          # (with φ_lim < 90° only one branch fits: θ^B is not needed)
            br, phi, theta = "A", phi_a, theta_a
        else:
            br, phi, theta = "B", phi_b, atan2(-tix, -tiz)
        if abs(phi) > phi_lim or not lo <= theta <= hi:
            return None                     # a clip (or a 2π shift) of the general path
        out.append((f, phi, theta, br))
    (f1, p1, q1, b1), (f2, p2, q2, b2) = out
    lo2, hi2 = max(th_lim[1][0], q1 - cf_lim), min(th_lim[1][1], q1 + cf_lim)
    if lo2 <= hi2 and not lo2 <= q2 <= hi2:
        return None                         # the C-frame hinge clips θ2
    sin = math.sin
    c1, c2 = cos(p1), cos(p2)
    a1x, a1y, a1z = f1 * c1 * sin(q1), -f1 * sin(p1), f1 * c1 * cos(q1)
    a2x, a2y, a2z = f2 * c2 * sin(q2), -f2 * sin(p2), f2 * c2 * cos(q2)
    ach_f = (a1x + a2x, a1y + a2y, a1z + a2z)
    ach_tau = (L * (a2z - a1z), 0.0, L * (a1x - a2x))
    err = (fx - ach_f[0], fy - ach_f[1], fz - ach_f[2], tx_d - ach_tau[0], tz_d - ach_tau[2])
    return Allocation((f1, f2), (p1, p2), (q1, q2), (b1, b2), clipped is not None, _NO_SCALE, ach_f, ach_tau, err,
                      _NONE_DEGENERATE, () if clipped is None else tuple(clipped))


def _along(t: Sequence[float], phi: float, theta: float, f_min: float | None, f_max: float | None) -> float:
    """Thrust for a module whose axis had to move: the component of the wanted t along the new axis, bounded."""
    cp = math.cos(phi)
    along = t[0] * cp * math.sin(theta) - t[1] * math.sin(phi) + t[2] * cp * math.cos(theta)
    lo = f_min if f_min is not None else 0.0
    hi = f_max if f_max is not None else math.inf
    return min(max(along, lo), hi)


def _t(f: float, phi: float, theta: float) -> tuple[float, float, float]:
    cp = math.cos(phi)
    return (f * cp * math.sin(theta), -f * math.sin(phi), f * cp * math.cos(theta))
