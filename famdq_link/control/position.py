"""Cascaded position controller with gravity compensation (paper §IV-A; MODEL.md "Global controller"). Owner: H1.

    v_sp = v_ref + kp (p_ref − p)                       limited: |v_sp| ≤ max_speed
    e_v  = v_sp − v
    a    = a_ref + kv e_v + I + kd·D(e_v)               limited: |a_xy| ≤ max_xy, −max_descent ≤ a_z ≤ max_climb
    İ    = ki e_v   (conditional integration: an axis that is saturated and pushed further stops integrating;
                     |I_k| ≤ integrator_limit per axis)
    f^w  = M (a + g e3)
D(·) is a first-order-filtered derivative (time constant derivative_filter_s); it starts at zero.
All vectors in the world frame F_w (z up), SI units. Pure: the state is the integrator and the
derivative filter; time enters only as the dt handed to `update`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from famdq_link.control.linalg3 import clamp
from famdq_link.gains import PositionGains, VelocityGains
from famdq_link.vehicle import GRAVITY_MPS2


@dataclass(slots=True)
class PositionOutput:
    a_w: tuple[float, float, float]          # commanded acceleration, m/s², F_w (after limits)
    f_w: tuple[float, float, float]          # commanded force M (a + g e3), N, F_w
    v_sp_w: tuple[float, float, float]       # velocity setpoint, m/s, F_w (after limit)
    saturated: bool                          # a speed or acceleration limit acted


class PositionController:
    """Cascaded P (position) / PID (velocity) loop. `update(...)` once per tick."""

    def __init__(self, mass_kg: float, position: PositionGains, velocity: VelocityGains,
                 gravity_mps2: float = GRAVITY_MPS2):
        if not (math.isfinite(mass_kg) and mass_kg > 0.0):
            raise ValueError(f"mass_kg: must be finite and > 0, got {mass_kg!r}")
        self.mass_kg = mass_kg
        self.pg = position
        self.vg = velocity
        self.g = gravity_mps2
        self.reset()

    def reset(self) -> None:
        self.integrator_mps2 = [0.0, 0.0, 0.0]
        self._d_filt = [0.0, 0.0, 0.0]
        self._e_v_prev: tuple[float, float, float] | None = None
        self.hold_integrator = False           # set by the caller when the allocation gave up force

    def update(self, p_w, v_w, p_ref_w, v_ref_w, a_ref_w, dt_s: float) -> PositionOutput:
        """One tick. Inputs are 3-sequences of floats in F_w (m, m/s, m/s²); dt_s > 0 in s."""
        pg, vg = self.pg, self.vg
        # Outer loop → velocity setpoint, limited in norm (direction kept).
        vx = v_ref_w[0] + pg.kp_per_s * (p_ref_w[0] - p_w[0])
        vy = v_ref_w[1] + pg.kp_per_s * (p_ref_w[1] - p_w[1])
        vz = v_ref_w[2] + pg.kp_per_s * (p_ref_w[2] - p_w[2])
        saturated = False
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        if speed > pg.max_speed_mps:
            k = pg.max_speed_mps / speed
            vx, vy, vz = vx * k, vy * k, vz * k
            saturated = True
        e_v = (vx - v_w[0], vy - v_w[1], vz - v_w[2])

        # Filtered derivative of the velocity error (zero on the first tick: no kick).
        if vg.kd > 0.0 and self._e_v_prev is not None:
            alpha = dt_s / (vg.derivative_filter_s + dt_s)
            for k in range(3):
                raw = (e_v[k] - self._e_v_prev[k]) / dt_s
                self._d_filt[k] += alpha * (raw - self._d_filt[k])
        self._e_v_prev = e_v

        I = self.integrator_mps2
        a = [a_ref_w[k] + vg.kp_per_s * e_v[k] + I[k] + vg.kd * self._d_filt[k] for k in range(3)]
        # Limits: horizontal in norm, vertical asymmetric (never ask for less than g − max_descent).
        sat_xy = sat_z = False
        hxy = math.hypot(a[0], a[1])
        if hxy > vg.max_accel_xy_mps2:
            k = vg.max_accel_xy_mps2 / hxy
            a[0] *= k
            a[1] *= k
            sat_xy = True
        az = clamp(a[2], -vg.max_descent_accel_mps2, vg.max_climb_accel_mps2)
        if az != a[2]:
            sat_z = True
            pushed_z = (a[2] > az) == (e_v[2] > 0.0)
            a[2] = az
        saturated = saturated or sat_xy or sat_z

        # Conditional integration (anti-windup): skip an axis that is saturated in the direction
        # the error pushes, and everything while the allocation reports it gave up force.
        if vg.ki_per_s2 > 0.0 and not self.hold_integrator:
            lim = vg.integrator_limit_mps2
            push_xy = sat_xy and (e_v[0] * a[0] + e_v[1] * a[1]) > 0.0
            for k in range(3):
                if (k < 2 and push_xy) or (k == 2 and sat_z and pushed_z):
                    continue
                I[k] = clamp(I[k] + vg.ki_per_s2 * e_v[k] * dt_s, -lim, lim)

        m, g = self.mass_kg, self.g
        a_t = (a[0], a[1], a[2])
        return PositionOutput(a_w=a_t, f_w=(m * a[0], m * a[1], m * (a[2] + g)), v_sp_w=(vx, vy, vz),
                              saturated=saturated)
