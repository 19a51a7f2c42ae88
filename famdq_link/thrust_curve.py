"""Thrust curve of one rotor and PX4's normalised collective thrust (MODEL.md "At the MAVLink boundary").

PX4's thrust model (THR_MDL_FAC): a rotor commanded with u ∈ [0, 1] makes
    f(u) = f_max · (fac·u² + (1 − fac)·u).
PX4 inverts this curve so that the normalised thrust setpoint of SET_ATTITUDE_TARGET is
linear in force: thrust_norm = f_module / (4 f_rotor_max). The companion uses
`normalized_from_newtons`; the module firmware uses `command_from_thrust` per rotor; the
plant uses `thrust_from_command` with its *own* (possibly different) f_max and fac.
"""

from __future__ import annotations

import math

import numpy as np


def thrust_from_command(u, max_thrust_n: float, fac: float):
    """Static rotor thrust, N, for command u ∈ [0, 1] (clipped). Works on scalars and arrays."""
    u = np.clip(u, 0.0, 1.0)
    return max_thrust_n * (fac * u * u + (1.0 - fac) * u)


def command_from_thrust(thrust_n, max_thrust_n: float, fac: float):
    """Inverse of `thrust_from_command`: the command u ∈ [0, 1] for a rotor thrust (clipped)."""
    r = np.clip(np.asarray(thrust_n, dtype=float) / max_thrust_n, 0.0, 1.0)
    if fac < 1e-9:
        return r
    # fac u² + (1−fac) u − r = 0, positive root, written to avoid cancellation.
    b = 1.0 - fac
    return 2.0 * r / (b + np.sqrt(b * b + 4.0 * fac * r))


def normalized_from_newtons(module_thrust_n: float, rotor_max_thrust_n: float) -> float:
    """Collective module thrust, N → SET_ATTITUDE_TARGET thrust in [0, 1] (1 = all four at max)."""
    if not math.isfinite(module_thrust_n):
        raise ValueError(f"module thrust must be finite, got {module_thrust_n!r}")
    return min(1.0, max(0.0, module_thrust_n / (4.0 * rotor_max_thrust_n)))


def newtons_from_normalized(thrust_norm: float, rotor_max_thrust_n: float) -> float:
    """SET_ATTITUDE_TARGET thrust in [0, 1] → collective module thrust, N."""
    return min(1.0, max(0.0, thrust_norm)) * 4.0 * rotor_max_thrust_n
