"""Cascaded position controller with gravity compensation (paper §IV-A; MODEL.md "Global controller"). Owner: H1.

    v_sp = v_ref + kp (p_ref − p)                       limited: |v_sp| ≤ max_speed
    e_v  = v_sp − v
    a    = a_ref + kv e_v + I + kd·D(e_v)               limited: |a_xy| ≤ max_xy, −max_descent ≤ a_z ≤ max_climb
    İ    = ki e_v   (conditional integration: an axis that is saturated and pushed further stops integrating;
                     |I_k| ≤ integrator_limit per axis)
    İ_z += r        while the caller sets integrator_ramp_z_mps3 = r > 0 (lift-off: the supervisor's take-off
                    ramp, so that thrust passes the vehicle's true weight at a known rate whatever the model's error)
    f^w  = M (a + g e3)
D(·) is a first-order-filtered derivative (time constant derivative_filter_s); it starts at zero.
All vectors in the world frame F_w (z up), SI units. Pure: the state is the integrator and the
derivative filter; time enters only as the dt handed to `update`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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
        self.integrator_ramp_z_mps3 = 0.0      # set by the caller while lifting off (see the module docstring)

    def update(self, p_w, v_w, p_ref_w, v_ref_w, a_ref_w, dt_s: float) -> PositionOutput:
        """One tick. Inputs are 3-sequences of floats in F_w (m, m/s, m/s²); dt_s > 0 in s."""
        pg, vg = self.pg, self.vg
        # Scalar and unrolled on purpose: this runs every controller tick (see control/linalg3.py).
        px, py, pz = p_w
        rx, ry, rz = p_ref_w
        kp = pg.kp_per_s
        # Outer loop → velocity setpoint, limited in norm (direction kept).
        vx = v_ref_w[0] + kp * (rx - px)
        vy = v_ref_w[1] + kp * (ry - py)
        vz = v_ref_w[2] + kp * (rz - pz)
        saturated = False
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        if speed > pg.max_speed_mps:
            k = pg.max_speed_mps / speed
            vx, vy, vz = vx * k, vy * k, vz * k
            saturated = True
        ex, ey, ez = vx - v_w[0], vy - v_w[1], vz - v_w[2]

        # Filtered derivative of the velocity error (zero on the first tick: no kick).
        D = self._d_filt
        kd = vg.kd
        prev = self._e_v_prev
        if kd > 0.0 and prev is not None:
            alpha = dt_s / (vg.derivative_filter_s + dt_s)
            D[0] += alpha * ((ex - prev[0]) / dt_s - D[0])
            D[1] += alpha * ((ey - prev[1]) / dt_s - D[1])
            D[2] += alpha * ((ez - prev[2]) / dt_s - D[2])
        self._e_v_prev = (ex, ey, ez)

        I = self.integrator_mps2
        kv = vg.kp_per_s
        ax = a_ref_w[0] + kv * ex + I[0] + kd * D[0]
        ay = a_ref_w[1] + kv * ey + I[1] + kd * D[1]
        az = a_ref_w[2] + kv * ez + I[2] + kd * D[2]
        # Limits: horizontal in norm, vertical asymmetric (never ask for less than g − max_descent).
        sat_xy = sat_z = pushed_z = False
        hxy = math.hypot(ax, ay)
        if hxy > vg.max_accel_xy_mps2:
            k = vg.max_accel_xy_mps2 / hxy
            ax *= k
            ay *= k
            sat_xy = True
        lo, hi = -vg.max_descent_accel_mps2, vg.max_climb_accel_mps2
        az_c = lo if az < lo else (hi if az > hi else az)               # clamp, inlined
        if az_c != az:
            sat_z = True
            pushed_z = (az > az_c) == (ez > 0.0)
            az = az_c
        saturated = saturated or sat_xy or sat_z

        # Conditional integration (anti-windup): skip an axis that is saturated in the direction
        # the error pushes, and everything while the allocation reports it gave up force.
        ki = vg.ki_per_s2
        if ki > 0.0 and not self.hold_integrator:
            lim = vg.integrator_limit_mps2
            lo = -lim
            if not (sat_xy and (ex * ax + ey * ay) > 0.0):
                i0, i1 = I[0] + ki * ex * dt_s, I[1] + ki * ey * dt_s
                I[0] = lo if i0 < lo else (lim if i0 > lim else i0)     # clamp, inlined
                I[1] = lo if i1 < lo else (lim if i1 > lim else i1)
            if not (sat_z and pushed_z):
                i2 = I[2] + ki * ez * dt_s
                I[2] = lo if i2 < lo else (lim if i2 > lim else i2)
        ramp = self.integrator_ramp_z_mps3
        if ramp > 0.0 and not self.hold_integrator and not (sat_z and az > 0.0):
            i2 = I[2] + ramp * dt_s
            lim = vg.integrator_limit_mps2
            I[2] = lim if i2 > lim else i2

        m = self.mass_kg
        return PositionOutput((ax, ay, az), (m * ax, m * ay, m * (az + self.g)), (vx, vy, vz), saturated)
