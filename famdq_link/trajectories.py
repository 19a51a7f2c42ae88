"""Smooth reference curves in time: the building blocks of missions and of take-off/landing (H7b).

Pure functions of t (seconds) — no clocks. Every curve returns position, velocity and
acceleration (world, z up, m, m/s, m/s²) that are continuous in t, so a cascaded position
controller sees no steps. The shapes:

* `quintic(t, T)`: the minimum-jerk blend s(t) ∈ [0, 1], s = 10u³ − 15u⁴ + 6u⁵ (u = t/T), with
  ṡ = s̈ = 0 at both ends; its peak speed is 1.875/T. Point-to-point moves and attitude blends.
* `ramped_phase(t, rate, ramp_s, total)`: a phase that accelerates from rest to `rate` with a
  smoothstep rate profile (ṡ continuous, s̈ continuous and zero at both ends of the ramp), cruises,
  and decelerates to rest at exactly `total`. Periodic paths (circle, figure-eight) run on it, so
  they start and end at rest: "ramp in and out".
* `envelope(t, duration, ramp_s)`: 0 → 1 → 0 amplitude window (quintic edges) for the attitude sines,
  so their angular velocity is continuous at segment joins.
"""

from __future__ import annotations

import math

import numpy as np


def quintic(t: float, T: float) -> tuple[float, float, float]:
    """Minimum-jerk blend: (s, ds/dt, d²s/dt²) for t ∈ [0, T], clamped outside."""
    if T <= 0.0 or t >= T:
        return 1.0, 0.0, 0.0
    if t <= 0.0:
        return 0.0, 0.0, 0.0
    u = t / T
    s = u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
    ds = 30.0 * u * u * (1.0 - u) ** 2 / T
    dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / (T * T)
    return s, ds, dds


QUINTIC_PEAK_ACCEL = 10.0 / math.sqrt(3.0)   # the quintic's peak |s''| × T² (at u = ½ ∓ √3/6)


def quintic_duration(distance: float, peak_speed: float, peak_accel: float | None = None) -> float:
    """Duration of a quintic move of `distance` whose peak speed is at most `peak_speed` (1.875 d / v) and,
    when given, whose peak acceleration is at most `peak_accel` (√(10/√3 · d / a))."""
    d = abs(distance)
    T = 1.875 * d / peak_speed if peak_speed > 0.0 else 0.0
    if peak_accel is not None and peak_accel > 0.0:
        T = max(T, math.sqrt(QUINTIC_PEAK_ACCEL * d / peak_accel))
    return T


def _smoothstep(u: float) -> tuple[float, float, float]:
    """h(u) = 6u⁵ − 15u⁴ + 10u³, its derivative, and its integral from 0 (H(1) = 1/2)."""
    if u <= 0.0:
        return 0.0, 0.0, 0.0
    if u >= 1.0:
        return 1.0, 0.0, 0.5 + (u - 1.0)
    h = u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
    dh = 30.0 * u * u * (1.0 - u) ** 2
    H = u ** 4 * (2.5 + u * (-3.0 + u))
    return h, dh, H


def ramped_phase(t: float, rate: float, ramp_s: float, total: float) -> tuple[float, float, float]:
    """Phase (s, ṡ, s̈) rising from 0 at rest to `total` at rest, peak rate `rate` (units/s).

    Ramp up over ramp_s (s grows by rate·ramp_s/2), cruise, ramp down over ramp_s. Needs
    total ≥ rate·ramp_s (checked by callers' configs); the end time is `ramped_duration`.
    """
    if ramp_s <= 0.0:
        end = total / rate
        tc = min(max(t, 0.0), end)
        return rate * tc, (rate if 0.0 < t < end else 0.0), 0.0
    end = ramped_duration(rate, ramp_s, total)
    if t <= 0.0:
        return 0.0, 0.0, 0.0
    if t >= end:
        return total, 0.0, 0.0
    if t < ramp_s:
        h, dh, H = _smoothstep(t / ramp_s)
        return rate * ramp_s * H, rate * h, rate * dh / ramp_s
    if t > end - ramp_s:
        h, dh, H = _smoothstep((end - t) / ramp_s)
        return total - rate * ramp_s * H, rate * h, -rate * dh / ramp_s
    return rate * ramp_s * 0.5 + rate * (t - ramp_s), rate, 0.0


def two_rate_descent(t: float, fast_m: float, rate: float, slow_rate: float,
                     ramp_s: float = 0.5) -> tuple[float, float, float]:
    """Distance (s, ṡ, s̈) of a descent that starts at rest, ramps up to `rate` over ramp_s, and slows to
    `slow_rate` so that the blend ends exactly `fast_m` down; it goes on at slow_rate without end (the caller
    stops it at the floor). The speed blends are the smoothstep of `ramped_phase`. When fast_m is too short
    for both blends (less than (2·rate + slow_rate)·ramp_s / 2), the whole descent is at slow_rate.
    PX4's landing does the same for the same reason (MPC_LAND_ALT2 → MPC_LAND_CRWL): touch down slowly."""
    if t <= 0.0:
        return 0.0, 0.0, 0.0
    r = ramp_s
    d_up, d_blend = rate * r * 0.5, (rate + slow_rate) * r * 0.5
    if rate <= slow_rate or r <= 0.0 or fast_m < d_up + d_blend:
        return ramped_phase(t, slow_rate, r, math.inf) if r > 0.0 else (slow_rate * t, slow_rate, 0.0)
    t1 = r + (fast_m - d_up - d_blend) / rate           # the slow-down starts here
    if t < t1:
        return ramped_phase(t, rate, r, math.inf)
    s1 = d_up + rate * (t1 - r)
    u = (t - t1) / r
    h, dh, H = _smoothstep(u)
    dv = rate - slow_rate
    if u < 1.0:
        return s1 + rate * r * u - dv * r * H, rate - dv * h, -dv * dh / r
    return fast_m + slow_rate * (t - t1 - r), slow_rate, 0.0


def ramped_duration(rate: float, ramp_s: float, total: float) -> float:
    """End time of `ramped_phase`: cruise time total/rate − ramp_s plus two ramps."""
    return total / rate + ramp_s


def envelope(t: float, duration: float, ramp_s: float) -> tuple[float, float, float]:
    """Amplitude window (w, ẇ, ẅ): 0 at t ≤ 0, up over ramp_s, 1, down to 0 at `duration`."""
    if t <= 0.0 or t >= duration:
        return 0.0, 0.0, 0.0
    r = min(ramp_s, duration / 2.0)
    if r <= 0.0:
        return 1.0, 0.0, 0.0
    if t < r:
        return quintic(t, r)
    if t > duration - r:
        s, ds, dds = quintic(duration - t, r)
        return s, -ds, dds
    return 1.0, 0.0, 0.0


def sine_with_envelope(t: float, amplitude: float, period_s: float, duration: float, ramp_s: float):
    """Windowed sine x = w(t)·A sin(2πt/P) and its first two derivatives (product rule)."""
    w, dw, ddw = envelope(t, duration, ramp_s)
    if w == 0.0 and dw == 0.0:
        return 0.0, 0.0, 0.0
    k = 2.0 * math.pi / period_s
    s, c = math.sin(k * t), math.cos(k * t)
    x = amplitude * s
    dx = amplitude * k * c
    ddx = -amplitude * k * k * s
    return w * x, dw * x + w * dx, ddw * x + 2.0 * dw * dx + w * ddx


def segment(p0, p1, t: float, T: float):
    """Quintic straight-line move p0 → p1 over T: (p, v, a), world frame (arrays of p0's shape)."""
    p0 = np.asarray(p0, dtype=float)
    p1 = np.asarray(p1, dtype=float)
    s, ds, dds = quintic(t, T)
    if p0.shape == p1.shape == (3,):    # every tick of a take-off: the same arithmetic on floats (same bits)
        a0, a1, a2 = p0.tolist()
        b0, b1, b2 = p1.tolist()
        d0, d1, d2 = b0 - a0, b1 - a1, b2 - a2
        return (np.array((a0 + s * d0, a1 + s * d1, a2 + s * d2)), np.array((ds * d0, ds * d1, ds * d2)),
                np.array((dds * d0, dds * d1, dds * d2)))
    d = p1 - p0
    return p0 + s * d, ds * d, dds * d
