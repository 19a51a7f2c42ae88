"""The module controller of each propulsion module (paper §IV-B; MODEL.md "Module controller").

Owner: H3. Pure math: functions and a small class of their inputs; no clocks, sockets or threads.

Attitude (Lee, Leok, McClamroch 2010, geometric control on SO(3)), module frame F_i (FLU, z = thrust):
    e_R = ½ (R_dᵀ R − Rᵀ R_d)^∨            (attitude error, F_i; |e_R| = sin of the error angle)
    e_ω = ω − Rᵀ R_d ω_d                   (rate error, F_i)
    τ   = P (−k_R e_R − k_ω e_ω + ω × J ω) + τ_d
    P   = I − z_c z_cᵀ                     (projection: no torque about the constrained axis z_c)
MODEL.md writes the same law with both errors negated (e_R' = −e_R, e_ω' = −e_ω, τ = P(k_R e_R' + k_ω e_ω' + ω×Jω));
the two forms are identical. τ_d is module-1's driving torque τ_d1 about y_b (paper §IV-B), computed by the
central controller and added *after* the projection: it is the torque that turns the frame with the module.
Without a fresh constrained axis the FC projects out its own body z (like PX4 with MC_YAW_WEIGHT = 0).

Motor allocation (paper: u_i = [f_i, τ_iᵀ]ᵀ = T ϖ_i): we allocate rotor thrusts f_j = k_f ϖ_j, so
u = A f with A = T / k_f built from the rotor geometry by one static function (PX4 style):
    f  = Σ f_j,  τx = Σ y_j f_j,  τy = −Σ x_j f_j,  τz = −Σ s_j c_m f_j
with (x_j, y_j) the rotor position in F_i, s_j = +1 for counter-clockwise rotors (reaction torque −z) and
c_m = drag torque per thrust (m). Saturation (PX4 airmode-off sequential desaturation): roll/pitch first
(scaled down only if their spread alone exceeds the rotor range), then collective thrust (shifted the least
amount that fits), then yaw (scaled down, given up first). Rotor commands through PX4's thrust model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from famdq_link.frames import hat, vee
from famdq_link.thrust_curve import command_from_thrust

E3 = np.array([0.0, 0.0, 1.0])


def effectiveness_matrix(rotor_xy_m, rotor_spin, drag_torque_per_thrust_m: float) -> np.ndarray:
    """A (4×4): [f (N), τx, τy, τz (N·m), F_i] = A @ rotor thrusts (N). PX4's effectiveness matrix, thrust form.

    rotor_xy_m: 4 rotor positions [x, y] in F_i (m); rotor_spin: +1 counter-clockwise seen from above, −1 clockwise.
    """
    A = np.zeros((4, 4))
    for j, ((x, y), s) in enumerate(zip(rotor_xy_m, rotor_spin)):
        A[:, j] = [1.0, y, -x, -s * drag_torque_per_thrust_m]
    if abs(np.linalg.det(A)) < 1e-12:
        raise ValueError("rotor geometry gives a singular effectiveness matrix (rotors collinear or spins unbalanced)")
    return A


@dataclass(frozen=True)
class Mixer:
    """Motor allocation of one module: A, its inverse and the rotor thrust bounds (N)."""
    A: np.ndarray
    A_inv: np.ndarray
    min_thrust_n: float
    max_thrust_n: float

    @staticmethod
    def from_vehicle(vehicle) -> "Mixer":
        g, r = vehicle.geometry, vehicle.rotor
        A = effectiveness_matrix(g.rotor_xy_m, g.rotor_spin, r.drag_torque_per_thrust_m)
        return Mixer(A, np.linalg.inv(A), r.min_thrust_n, r.max_thrust_n)


@dataclass(frozen=True)
class MixResult:
    rotor_thrust_n: np.ndarray     # (4,) per-rotor thrust, N, within [min, max]
    saturated: bool                # something had to be given up
    yaw_scale: float               # fraction of the demanded yaw torque kept, [0, 1]
    roll_pitch_scale: float        # fraction of the demanded roll/pitch torque kept, [0, 1]


def mix(thrust_n: float, torque_i, mixer: Mixer) -> MixResult:
    """Collective thrust (N, along z_i) and body torque (N·m, F_i) → 4 rotor thrusts (N), saturated.

    Priorities (PX4 airmode off): roll/pitch, then thrust, yaw last. When nothing saturates,
    A @ result == [thrust_n, *torque_i] exactly (the round trip).
    """
    lo, hi = mixer.min_thrust_n, mixer.max_thrust_n
    span = hi - lo
    tx, ty, tz = (float(v) for v in torque_i)
    f = float(thrust_n)
    if not np.isfinite([f, tx, ty, tz]).all():
        # Never NaN out: a non-finite demand means idle on every rotor.
        return MixResult(np.full(4, lo), True, 0.0, 0.0)
    Ai = mixer.A_inv
    rp = Ai[:, 1] * tx + Ai[:, 2] * ty          # zero-sum part from roll/pitch
    yaw = Ai[:, 3] * tz
    coll = Ai[:, 0] * f                         # = f/4 on each rotor for a symmetric module
    saturated = False
    rp_scale = 1.0
    spread = float(rp.max() - rp.min())
    if spread > span:
        rp_scale = span / spread
        rp = rp * rp_scale
        saturated = True
    base = coll + rp
    # Shift the collective (the least amount) so that thrust + roll/pitch fits: base + s·d, d = pure collective.
    d = Ai[:, 0]
    s_lo = float(np.max((lo - base) / d))
    s_hi = float(np.min((hi - base) / d))
    shift = 0.0
    if s_lo > 0.0:
        shift = min(s_lo, s_hi) if s_hi >= s_lo else 0.5 * (s_lo + s_hi)
    elif s_hi < 0.0:
        shift = s_hi
    if shift != 0.0:
        base = base + shift * d
        saturated = True
    # Yaw: the largest k in [0, 1] with lo ≤ base + k·yaw ≤ hi.
    k = 1.0
    for b, y in zip(base, yaw):
        if y > 1e-15:
            k = min(k, (hi - b) / y)
        elif y < -1e-15:
            k = min(k, (lo - b) / y)
    k = max(0.0, k)
    if k < 1.0:
        saturated = True
    out = np.clip(base + k * yaw, lo, hi)
    return MixResult(out, saturated, k, rp_scale)


def rotor_commands(rotor_thrust_n, max_thrust_n: float, thr_mdl_fac: float) -> np.ndarray:
    """Rotor thrusts (N) → motor commands u ∈ [0, 1] through PX4's thrust model (famdq_link.thrust_curve)."""
    return np.asarray(command_from_thrust(rotor_thrust_n, max_thrust_n, thr_mdl_fac), dtype=float)


def attitude_errors(R_wi, omega_i, R_wi_d, omega_d_i):
    """(e_R, e_ω) of Lee et al. 2010 in F_i: e_R = ½(R_dᵀR − RᵀR_d)^∨, e_ω = ω − RᵀR_d ω_d."""
    RdtR = R_wi_d.T @ R_wi
    e_R = vee(RdtR)   # frames.vee uses the antisymmetric part: vee(M) = ½(M − Mᵀ)^∨
    e_w = np.asarray(omega_i, dtype=float) - RdtR.T @ np.asarray(omega_d_i, dtype=float)
    return e_R, e_w


class ModuleAttitudeController:
    """Geometric attitude controller of one module (paper §IV-B, Lee et al. 2010).

    vehicle: famdq_link.vehicle.Vehicle (module inertia J_i from mass.module_inertia_kgm2);
    k_R (N·m/rad), k_omega (N·m·s/rad): the FDQ_ATT_KR / FDQ_ATT_KW parameters.
    """

    def __init__(self, vehicle, k_R: float, k_omega: float):
        self.J = np.diag(np.asarray(vehicle.mass.module_inertia_kgm2, dtype=float))
        self.set_gains(k_R, k_omega)

    def set_gains(self, k_R: float, k_omega: float) -> None:
        if not (np.isfinite(k_R) and np.isfinite(k_omega) and k_R >= 0 and k_omega >= 0):
            raise ValueError(f"attitude gains must be finite and >= 0, got k_R={k_R}, k_omega={k_omega}")
        self.k_R = float(k_R)
        self.k_omega = float(k_omega)

    def update(self, R_wi, omega_i, R_wi_d, omega_d_i=None, z_c_i=None, tau_ff_i=None) -> np.ndarray:
        """Body torque τ_i (N·m, F_i).

        R_wi: module attitude (z-up world ← FLU module); omega_i: body rates (rad/s, F_i);
        R_wi_d, omega_d_i: desired attitude and rates (F_i; None = 0); z_c_i: constrained axis in F_i
        (unit; None = no projection, a free rigid body); tau_ff_i: feed-forward torque in F_i added after
        the projection (module-1's τ_d1 about y_b mapped to F_i; None = 0).
        """
        omega = np.asarray(omega_i, dtype=float)
        e_R, e_w = attitude_errors(R_wi, omega, R_wi_d, np.zeros(3) if omega_d_i is None else omega_d_i)
        tau = -self.k_R * e_R - self.k_omega * e_w + np.cross(omega, self.J @ omega)
        if z_c_i is not None:
            z = np.asarray(z_c_i, dtype=float)
            z = z / np.linalg.norm(z)
            tau = tau - z * float(z @ tau)
        if tau_ff_i is not None:
            tau = tau + np.asarray(tau_ff_i, dtype=float)
        return tau


def project_out(v, axis) -> np.ndarray:
    """(I − a aᵀ) v for a unit axis a (helper for tests and callers)."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    return np.asarray(v, dtype=float) - a * float(a @ v)


__all__ = ["effectiveness_matrix", "Mixer", "MixResult", "mix", "rotor_commands", "attitude_errors",
           "ModuleAttitudeController", "project_out", "hat"]
