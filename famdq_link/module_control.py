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
An optional integral term τ_I = −k_I ∫P e_R dt (clamped, inside the projection) removes the steady error
of a constant disturbance torque; k_I = 0 gives the paper's law exactly.

Motor allocation (paper: u_i = [f_i, τ_iᵀ]ᵀ = T ϖ_i): we allocate rotor thrusts f_j = k_f ϖ_j, so
u = A f with A = T / k_f built from the rotor geometry by one static function (PX4 style):
    f  = Σ f_j,  τx = Σ y_j f_j,  τy = −Σ x_j f_j,  τz = −Σ s_j c_m f_j
with (x_j, y_j) the rotor position in F_i, s_j = +1 for counter-clockwise rotors (reaction torque −z) and
c_m = drag torque per thrust (m). Saturation (PX4 airmode-off sequential desaturation): roll/pitch first
(scaled down only if their spread alone exceeds the rotor range), then collective thrust (shifted the least
amount that fits), then yaw (scaled down, given up first). Rotor commands through PX4's thrust model.
"""

from __future__ import annotations

import math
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

    @property
    def columns(self) -> tuple:
        """A⁻¹ by column as float tuples (collective, roll, pitch, yaw) for the scalar hot path."""
        cols = self.__dict__.get("_columns")
        if cols is None:
            cols = tuple(tuple(float(v) for v in self.A_inv[:, k]) for k in range(4))
            object.__setattr__(self, "_columns", cols)
        return cols


@dataclass(frozen=True)
class MixResult:
    rotor_thrust_n: np.ndarray     # (4,) per-rotor thrust, N, within [min, max]
    saturated: bool                # something had to be given up
    yaw_scale: float               # fraction of the demanded yaw torque kept, [0, 1]
    roll_pitch_scale: float        # fraction of the demanded roll/pitch torque kept, [0, 1]


def mix(thrust_n: float, torque_i, mixer, airmode: bool = True) -> MixResult:
    """Collective thrust (N, along z_i) and body torque (N·m, F_i) → 4 rotor thrusts (N), saturated.

    mixer: a Mixer, or a Vehicle (its Mixer is built). Priorities: roll/pitch, then thrust, yaw last.
    airmode True (PX4 MC_AIRMODE 1, roll/pitch): the collective is shifted, up or down, as little as
    fits the roll/pitch demand. False (PX4's default MC_AIRMODE 0): the collective is never raised —
    at low thrust the roll/pitch demand is scaled down until it fits instead, so at zero thrust every
    rotor idles (no attitude authority: on the floor the module does not push on its feet).
    When nothing saturates, A @ result == [thrust_n, *torque_i] exactly.
    """
    if not isinstance(mixer, Mixer):
        mixer = Mixer.from_vehicle(mixer)
    tx, ty, tz = (float(v) for v in torque_i)
    out, saturated, k, rp_scale = mix_scalar(float(thrust_n), tx, ty, tz, mixer, airmode)
    return MixResult(np.array(out), saturated, k, rp_scale)


def mix_scalar(f: float, tx: float, ty: float, tz: float, mixer: Mixer, airmode: bool = True):
    """`mix` on Python floats (the FC's 250 Hz path): → (4 rotor thrusts list, saturated, yaw_scale, rp_scale)."""
    lo, hi = mixer.min_thrust_n, mixer.max_thrust_n
    if not math.isfinite(f + tx + ty + tz):
        # Never NaN out: a non-finite demand means idle on every rotor.
        return [lo] * 4, True, 0.0, 0.0
    cols = mixer.__dict__.get("_columns") or mixer.columns
    (a0, a1, a2, a3), (b0, b1, b2, b3), (p0, p1, p2, p3), (y0, y1, y2, y3) = cols
    # roll/pitch part (zero-sum), yaw part, collective: unrolled over the four rotors, and conditional
    # expressions instead of min()/max() calls (250 Hz path; same values)
    r0, r1, r2, r3 = b0 * tx + p0 * ty, b1 * tx + p1 * ty, b2 * tx + p2 * ty, b3 * tx + p3 * ty
    saturated = False
    rp_scale = 1.0
    spread = max(r0, r1, r2, r3) - min(r0, r1, r2, r3)
    if spread > hi - lo:
        rp_scale = (hi - lo) / spread
        r0, r1, r2, r3 = r0 * rp_scale, r1 * rp_scale, r2 * rp_scale, r3 * rp_scale
        saturated = True
    if not airmode:
        # Never raise the collective: scale roll/pitch down until the lowest rotor is at idle (PX4 airmode off
        # reduces roll, then pitch: the same at zero thrust, where both go; a joint scale otherwise).
        q = 1.0
        for a, r in ((a0, r0), (a1, r1), (a2, r2), (a3, r3)):
            if r < 0.0 and a * f + r < lo:
                g = (a * f - lo) / -r
                q = g if g < q else q
        if q < 1.0:
            q = 0.0 if q < 0.0 else q
            r0, r1, r2, r3 = r0 * q, r1 * q, r2 * q, r3 * q
            rp_scale *= q
            saturated = True
    c0, c1, c2, c3 = a0 * f + r0, a1 * f + r1, a2 * f + r2, a3 * f + r3
    # Shift the collective (the least amount) so that thrust + roll/pitch fits: base + s·d, d = pure collective.
    s_lo = max((lo - c0) / a0, (lo - c1) / a1, (lo - c2) / a2, (lo - c3) / a3)
    s_hi = min((hi - c0) / a0, (hi - c1) / a1, (hi - c2) / a2, (hi - c3) / a3)
    shift = 0.0
    if s_lo > 0.0 and airmode:
        shift = s_lo if s_hi >= s_lo else 0.5 * (s_lo + s_hi)
    elif s_lo > 1e-12:                  # airmode off, the collective below idle: the rotors clip up to it
        saturated = True
    elif s_hi < 0.0:
        shift = s_hi
    if shift != 0.0:
        c0, c1, c2, c3 = c0 + shift * a0, c1 + shift * a1, c2 + shift * a2, c3 + shift * a3
        saturated = True
    # Yaw: the largest k in [0, 1] with lo ≤ base + k·yaw ≤ hi (written out per rotor).
    w0, w1, w2, w3 = y0 * tz, y1 * tz, y2 * tz, y3 * tz
    k = 1.0
    if w0 > 1e-15:
        q = (hi - c0) / w0
        k = q if q < k else k
    elif w0 < -1e-15:
        q = (lo - c0) / w0
        k = q if q < k else k
    if w1 > 1e-15:
        q = (hi - c1) / w1
        k = q if q < k else k
    elif w1 < -1e-15:
        q = (lo - c1) / w1
        k = q if q < k else k
    if w2 > 1e-15:
        q = (hi - c2) / w2
        k = q if q < k else k
    elif w2 < -1e-15:
        q = (lo - c2) / w2
        k = q if q < k else k
    if w3 > 1e-15:
        q = (hi - c3) / w3
        k = q if q < k else k
    elif w3 < -1e-15:
        q = (lo - c3) / w3
        k = q if q < k else k
    if k < 1.0:
        k = 0.0 if k < 0.0 else k
        saturated = True
    v0, v1, v2, v3 = c0 + k * w0, c1 + k * w1, c2 + k * w2, c3 + k * w3
    out = [hi if v0 > hi else (v0 if v0 > lo else lo), hi if v1 > hi else (v1 if v1 > lo else lo),   # NaN → lo,
           hi if v2 > hi else (v2 if v2 > lo else lo), hi if v3 > hi else (v3 if v3 > lo else lo)]   # as max/min did
    return out, saturated, k, rp_scale


def rotor_commands(rotor_thrust_n, max_thrust_n: float, thr_mdl_fac: float) -> np.ndarray:
    """Rotor thrusts (N) → motor commands u ∈ [0, 1] through PX4's thrust model (famdq_link.thrust_curve)."""
    return np.asarray(command_from_thrust(rotor_thrust_n, max_thrust_n, thr_mdl_fac), dtype=float)


def rotor_commands_scalar(rotor_thrust_n, max_thrust_n: float, thr_mdl_fac: float) -> list:
    """`rotor_commands` on Python floats: u = 2r / (b + √(b² + 4·fac·r)), r = f/f_max clipped, b = 1 − fac."""
    b = 1.0 - thr_mdl_fac
    bb, fac4 = b * b, 4.0 * thr_mdl_fac
    linear = thr_mdl_fac < 1e-9
    out = []
    for f in rotor_thrust_n:
        r = f / max_thrust_n
        r = 1.0 if r > 1.0 else (r if r > 0.0 else 0.0)          # NaN → 0, as min/max did
        out.append(r if linear else 2.0 * r / (b + math.sqrt(bb + fac4 * r)))
    return out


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

    def __init__(self, vehicle, k_R: float, k_omega: float, k_I: float = 0.0, integral_limit_nm: float = 0.04):
        self.J = np.diag(np.asarray(vehicle.mass.module_inertia_kgm2, dtype=float))
        self._J = tuple(float(v) for v in vehicle.mass.module_inertia_kgm2)
        self.set_gains(k_R, k_omega, k_I)
        self.integral_limit_nm = float(integral_limit_nm)
        self.reset_integral()

    def set_gains(self, k_R: float, k_omega: float, k_I: float | None = None) -> None:
        """k_R (N·m/rad), k_omega (N·m·s/rad), k_I (N·m/(rad·s); None keeps the current one), all finite ≥ 0."""
        k_I = getattr(self, "k_I", 0.0) if k_I is None else k_I
        if not all(np.isfinite(k) and k >= 0 for k in (k_R, k_omega, k_I)):
            raise ValueError(f"attitude gains must be finite and >= 0, got k_R={k_R}, k_omega={k_omega}, k_I={k_I}")
        self.k_R, self.k_omega, self.k_I = float(k_R), float(k_omega), float(k_I)

    def reset_integral(self) -> None:
        """Zero the integral torque (on disarm, on the ground: PX4 resets its rate integrators when landed)."""
        self.tau_I = [0.0, 0.0, 0.0]

    def shift_integral(self, delta_nm) -> tuple:
        """Add a torque (N·m, F_i) to the integral, each axis kept within ±integral_limit_nm; returns the part
        that was added (the clamp may take some). A bumpless hand-over between a feed-forward and the integral."""
        lim = self.integral_limit_nm
        old = self.tau_I
        self.tau_I = [min(lim, max(-lim, a + b)) for a, b in zip(old, delta_nm)]
        return tuple(a - b for a, b in zip(self.tau_I, old))

    def update(self, R_wi, omega_i, R_wi_d, omega_d_i=None, z_c_i=None, tau_ff_i=None) -> np.ndarray:
        """Body torque τ_i (N·m, F_i).

        R_wi: module attitude (z-up world ← FLU module); omega_i: body rates (rad/s, F_i);
        R_wi_d, omega_d_i: desired attitude and rates (F_i; None = 0); z_c_i: constrained axis in F_i
        (unit; None = no projection, a free rigid body); tau_ff_i: feed-forward torque in F_i added after
        the projection (module-1's τ_d1 about y_b mapped to F_i; None = 0).
        """
        return np.array(self.torque(
            np.asarray(R_wi, dtype=float).tolist(), [float(v) for v in omega_i],
            np.asarray(R_wi_d, dtype=float).tolist(), None if omega_d_i is None else [float(v) for v in omega_d_i],
            None if z_c_i is None else [float(v) for v in z_c_i],
            None if tau_ff_i is None else [float(v) for v in tau_ff_i]))

    def torque(self, R, w, Rd, wd=None, zc=None, ff=None, dt_s: float = 0.0) -> tuple:
        """`update` on nested lists / float sequences (the FC's 250 Hz path); returns (τx, τy, τz).

        dt_s > 0 also integrates the attitude error (τ_I −= k_I·P·e_R·dt, each axis clamped to
        ±integral_limit_nm): it removes the steady error a constant disturbance torque leaves behind
        (module-1 holds the end-effector's gravity moment about y_b), as PX4's rate-loop integrators do.
        """
        # M = R_dᵀ R, written out (m_ij = Σ_k Rd[k][i] R[k][j])
        (d00, d01, d02), (d10, d11, d12), (d20, d21, d22) = Rd
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
        m01 = d00 * r01 + d10 * r11 + d20 * r21
        m02 = d00 * r02 + d10 * r12 + d20 * r22
        m10 = d01 * r00 + d11 * r10 + d21 * r20
        m12 = d01 * r02 + d11 * r12 + d21 * r22
        m20 = d02 * r00 + d12 * r10 + d22 * r20
        m21 = d02 * r01 + d12 * r11 + d22 * r21
        eR0 = 0.5 * (m21 - m12)
        eR1 = 0.5 * (m02 - m20)
        eR2 = 0.5 * (m10 - m01)
        w0, w1, w2 = w
        if wd is None:
            ew0, ew1, ew2 = w0, w1, w2
        else:                                   # e_ω = ω − Mᵀ ω_d (Mᵀ = RᵀR_d)
            m00 = d00 * r00 + d10 * r10 + d20 * r20
            m11 = d01 * r01 + d11 * r11 + d21 * r21
            m22 = d02 * r02 + d12 * r12 + d22 * r22
            wd0, wd1, wd2 = wd
            ew0 = w0 - (m00 * wd0 + m10 * wd1 + m20 * wd2)
            ew1 = w1 - (m01 * wd0 + m11 * wd1 + m21 * wd2)
            ew2 = w2 - (m02 * wd0 + m12 * wd1 + m22 * wd2)
        if dt_s > 0.0 and self.k_I > 0.0:
            i0, i1, i2 = eR0, eR1, eR2
            if zc is not None:                  # do not wind up about the constrained axis
                z0, z1, z2 = zc
                d = (z0 * i0 + z1 * i1 + z2 * i2) / (z0 * z0 + z1 * z1 + z2 * z2)
                i0, i1, i2 = i0 - z0 * d, i1 - z1 * d, i2 - z2 * d
            lim, g = self.integral_limit_nm, self.k_I * dt_s
            tI = self.tau_I
            v0, v1, v2 = tI[0] - g * i0, tI[1] - g * i1, tI[2] - g * i2
            self.tau_I = [lim if v0 > lim else (v0 if v0 > -lim else -lim),
                          lim if v1 > lim else (v1 if v1 > -lim else -lim),
                          lim if v2 > lim else (v2 if v2 > -lim else -lim)]
        J0, J1, J2 = self._J
        h0, h1, h2 = J0 * w0, J1 * w1, J2 * w2       # ω × Jω
        kR, kw = self.k_R, self.k_omega
        tI = self.tau_I
        t0 = -kR * eR0 - kw * ew0 + (w1 * h2 - w2 * h1) + tI[0]
        t1 = -kR * eR1 - kw * ew1 + (w2 * h0 - w0 * h2) + tI[1]
        t2 = -kR * eR2 - kw * ew2 + (w0 * h1 - w1 * h0) + tI[2]
        if zc is not None:
            z0, z1, z2 = zc
            n2 = z0 * z0 + z1 * z1 + z2 * z2
            d = (z0 * t0 + z1 * t1 + z2 * t2) / n2
            t0, t1, t2 = t0 - z0 * d, t1 - z1 * d, t2 - z2 * d
        if ff is not None:
            t0, t1, t2 = t0 + ff[0], t1 + ff[1], t2 + ff[2]
        return t0, t1, t2


def project_out(v, axis) -> np.ndarray:
    """(I − a aᵀ) v for a unit axis a (helper for tests and callers)."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    return np.asarray(v, dtype=float) - a * float(a @ v)


__all__ = ["effectiveness_matrix", "Mixer", "MixResult", "mix", "mix_scalar", "rotor_commands", "rotor_commands_scalar",
           "attitude_errors",
           "ModuleAttitudeController", "project_out", "hat"]
