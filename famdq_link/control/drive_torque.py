"""Module-1's driving torque τ_d1 about y_b (paper eq. dot_omega_y; MODEL.md "Module controller"). Owner: H1.

Module-1 is rigid to the frame about y_b (its C-frame is part of the rod), so when module-1
pitches, the frame — and, through the servo, the EE — must pitch with it. The torque module-1
has to pass to them on top of what it needs for itself is τ_d1.

Kinematics (paper): ω_1^b = ω^b + φ̇1 e1 (hinge about x_b), whose y part differentiates to
    ω̇_y^b = ω̇_1y^b − ω_z^b φ̇1.
Dynamics of frame + EE about y_b (servo holding, paper eq. sysdn restricted to y):
    J_y ω̇_y^b + (ω^b × J ω^b)_y = τ_d1 + τ_g,    (ω × Jω)_y = ω_z ω_x (J_x − J_z)
with J the inertia of frame + EE about O_b in F_b (vehicle file), and τ_g the moment of the EE's weight
about the rod: its mass centre sits x_cg along x_e (vehicle mass.end_effector_cg_x_m), so
    τ_g = m_EE g x_cg (x_e × (−e3)) · q = m_EE g x_cg (x_e,x q_y − x_e,y q_x)   (x_e, q = y_b in F_w);
level, it is +m_EE g x_cg: a mass centre ahead of the rod pitches the nose down (+y_b), so τ_d1 gets −τ_g.
The paper's model puts every mass centre on the rod axis and leaves τ_g out. With it out (0.02 N·m here),
module-1's own attitude loop has to find it, with its integral, which starts empty at every take-off (reset on
disarm, as PX4): so it pitched 14–19° at every lift-off, where the feet stop carrying the moment, before the
integral caught up —
and the differential module tilt that made yawed the rod by 14° (lock-step SITL, nominal hover). Fed
forward, the first 1.2 s of the climb pitch ≤ 1.5° and yaw ≤ 1.9°. The caller says how much of it to feed
(`weight_share`): the supervisor feeds it around lift-off and hands it over to module-1's integral
afterwards (famdq_link/liftoff.py), so that a lost feed-forward (a link loss, a failsafe's level
setpoints) never drops 0.02 N·m on a module whose integral is empty.
Module-1's wanted pitch
acceleration ω̇_1y^b,d comes from a PD on its pitch error about the rod relative to the
allocation's target: the frame must sit at R_wb,d = R_we R_y(θ1,d), i.e. the error about y_b is
θ1,d − θ1; so
    ω̇_1y,d = clamp(kp (θ1,d − θ1) − kd ω_y^b, ±max_accel)
    τ_d1   = clamp(J_y (ω̇_1y,d − ω_z^b φ̇1) + ω_z ω_x (J_x − J_z), ±max_torque)
φ̇1 is a first-order-filtered finite difference of the measured φ1 (its own filter state here).
"""

from __future__ import annotations

import math

from famdq_link.gains import FramePitchGains


def ee_weight_about_rod_nm(weight_moment_nm: float, ee_x_w, rod_w) -> float:
    """τ_g, the EE weight's moment about the rod, N·m (module docstring): m_EE g x_cg (x_e,x q_y − x_e,y q_x) with
    weight_moment_nm = m_EE g x_cg (Vehicle.ee_weight_moment_nm), ee_x_w the EE's x axis and rod_w = y_b, in F_w."""
    return weight_moment_nm * (ee_x_w[0] * rod_w[1] - ee_x_w[1] * rod_w[0])


class DriveTorque:
    """τ_d1 computation with its φ̇1 filter. J_fe: (Jx, Jy, Jz) of frame + EE about O_b, F_b, kg·m²."""

    def __init__(self, gains: FramePitchGains, inertia_fe_b_kgm2, ee_weight_moment_nm: float = 0.0):
        """ee_weight_moment_nm: m_EE g x_cg, N·m (0: the EE's mass on the rod axis, the paper's model)."""
        self.g = gains
        self.J = tuple(float(j) for j in inertia_fe_b_kgm2)
        if len(self.J) != 3 or not all(math.isfinite(j) and j > 0.0 for j in self.J):
            raise ValueError(f"inertia_fe_b_kgm2: expected 3 finite values > 0, got {inertia_fe_b_kgm2!r}")
        self.ee_weight_moment_nm = float(ee_weight_moment_nm)
        if not math.isfinite(self.ee_weight_moment_nm):
            raise ValueError(f"ee_weight_moment_nm: must be finite, got {ee_weight_moment_nm!r}")
        self.reset()

    def reset(self) -> None:
        self.phi1_rate_rad_s = 0.0
        self._phi1_prev: float | None = None

    def update(self, theta1_d_rad: float, theta1_rad: float, phi1_rad: float, omega_b, dt_s: float,
               ee_x_w=None, rod_w=None, weight_share: float = 1.0) -> float:
        """τ_d1 about y_b, N·m. theta1_d: the allocation's θ1; theta1, phi1: measured; omega_b: frame rates in F_b;
        ee_x_w, rod_w: the EE's x axis and the rod direction y_b in F_w (both given: weight_share × the EE weight's
        moment is fed forward)."""
        g = self.g
        # Scalar, with the wraps and clamps written out (every controller tick).
        sin, cos, atan2 = math.sin, math.cos, math.atan2
        if self._phi1_prev is not None:
            d = phi1_rad - self._phi1_prev
            raw = atan2(sin(d), cos(d)) / dt_s
            self.phi1_rate_rad_s += dt_s / (g.phi_rate_filter_s + dt_s) * (raw - self.phi1_rate_rad_s)
        self._phi1_prev = phi1_rad
        ox, oy, oz = omega_b[0], omega_b[1], omega_b[2]
        e = theta1_d_rad - theta1_rad
        acc = g.kp_per_s2 * atan2(sin(e), cos(e)) - g.kd_per_s * oy
        lim = g.max_accel_rad_s2
        acc = -lim if acc < -lim else (lim if acc > lim else acc)
        Jx, Jy, Jz = self.J
        tau = Jy * (acc - oz * self.phi1_rate_rad_s) + oz * ox * (Jx - Jz)
        if ee_x_w is not None and rod_w is not None:      # − τ_g (module docstring)
            tau -= weight_share * ee_weight_about_rod_nm(self.ee_weight_moment_nm, ee_x_w, rod_w)
        lim = g.max_torque_nm
        return -lim if tau < -lim else (lim if tau > lim else tau)
