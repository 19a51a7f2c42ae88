"""Rod pointing, attitude extraction and the servo command (paper §IV-A; MODEL.md "Global controller"). Owner: H1.

Frames: F_w world (z up), F_b central frame (rod along y_b), F_e end-effector. R_wb = R_we R_y(θ1)
(MODEL.md: R_b^e = R_y(θ1), θ1 = the servo angle), so the frame and the EE share the rod axis
y_b = y_e and differ only by the servo rotation about it.

* Attitude extraction: a desired EE attitude R_we,d gives the desired rod direction
  q_d = R_we,d e2 and the desired EE angle about the rod θ_d = twist_y(R_we,d) (the swing–twist
  split R_we,d = R_swing(e2 → q_d) R_y(θ_d)).
* Pointing: ω_d^b = k_q R_wbᵀ (q × q_d) + R_wbᵀ ω_ff⊥, |ω_d| ≤ max_rate; it is ⟂ y_b by
  construction. At q_d = −q exactly (where q × q_d = 0 would hold the rod reversed) it turns
  about z_b at k_q instead. ω_ff is the reference's own rod rate (ref.omega_we, or q̇_d from successive
  references) and α_ff its derivative, both ⟂ q, scaled by reference_feedforward (0 = off).
  PID on the rate error e_ω = ω_d − ω^b in the x_b, z_b plane plus α_ff gives an angular
  acceleration α; the torque is τ^b = J α + ω^b × J ω^b (x, z parts: the rotation
  about the rod is module-1's, not this loop's), |τ^b_xz| ≤ max_torque. The allocator wants
  F_e components: τ^e = R_b^e τ^b = R_y(θ1) τ^b (paper eq. sysdn: ω̇^b = J⁻¹(R_e^b τ^e − ω^b × Jω^b)).
  Linearised about q = q_d: δ̈ = kw (−k_q δ − δ̇) → ω_n = √(k_q kw), ζ = ½ √(kw/k_q).
* Servo: with R_we = R_wb R_y(θ1)ᵀ, the EE sits at its desired angle about the rod when
  θ1 = twist_y(R_we,dᵀ R_wb): the frame's pitch about the rod minus the desired EE pitch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from famdq_link.control.linalg3 import clamp, col, twist_y, twist_y_tm
from famdq_link.gains import PointingGains


def extract_attitude(R_we_d) -> tuple[tuple[float, float, float], float]:
    """(q_d, θ_d): desired rod direction in F_w (unit 3-vector) and desired EE angle about the rod, rad."""
    return col(R_we_d, 1), twist_y(R_we_d)


def servo_command(R_wb, R_we_d, range_rad: float) -> tuple[float, bool]:
    """Servo angle θ1, rad, that puts the EE at its desired angle about the rod given the frame now.

    R_wb: current frame attitude; R_we_d: desired EE attitude (rows or arrays). Limited to
    ±range_rad; returns (angle, limited?).
    """
    s = twist_y_tm(R_we_d, R_wb)
    c = clamp(s, -range_rad, range_rad)
    return c, c != s


@dataclass(slots=True)
class PointingOutput:
    omega_d_b: tuple[float, float, float]    # desired frame rate, rad/s, F_b (y = 0)
    tau_b: tuple[float, float, float]        # torque demand, N·m, F_b (y = 0)
    tau_x_e: float                           # the same in F_e, x and z (what the allocator takes)
    tau_z_e: float
    q_w: tuple[float, float, float]          # current rod direction, F_w
    q_d_w: tuple[float, float, float]        # desired rod direction, F_w
    saturated: bool


class PointingController:
    """Rod pointing loop; `update(...)` once per tick. J: principal inertia (Jx, Jy, Jz) about O_b in F_b, kg·m²."""

    def __init__(self, gains: PointingGains, inertia_b_kgm2):
        self.g = gains
        self.J = tuple(float(j) for j in inertia_b_kgm2)
        if len(self.J) != 3 or not all(math.isfinite(j) and j > 0.0 for j in self.J):
            raise ValueError(f"inertia_b_kgm2: expected 3 finite values > 0, got {inertia_b_kgm2!r}")
        self.reset()

    def reset(self) -> None:
        self.integrator = [0.0, 0.0]            # rad/s², x_b and z_b
        self._d_filt = [0.0, 0.0]
        self._e_prev: tuple[float, float] | None = None
        self._q_d_prev: tuple[float, float, float] | None = None
        self._w_ff_prev: tuple[float, float, float] | None = None
        self.hold_integrator = False            # set by the caller when the allocation gave up torque

    def _reference_rates(self, q_d, omega_ff_w, dt_s: float):
        """Feed-forward (ω_ff, α_ff) in F_w of the desired rod direction, ⟂ q_d.

        ω_ff: ref.omega_we if given, else the reference's own motion q̇_d ≈ (q_d,prev × q_d)/dt
        (references are smooth and noise-free; differencing them is safe). α_ff: difference of
        ω_ff. Both clamped (max_rate, max_ff_accel) so a step in the reference cannot kick.
        """
        g = self.g
        k = g.reference_feedforward
        if k == 0.0:
            return None, None
        prev = self._q_d_prev
        if omega_ff_w is not None:
            wx, wy, wz = omega_ff_w[0], omega_ff_w[1], omega_ff_w[2]
        elif prev is not None:
            (px, py, pz), (dx, dy, dz) = prev, q_d                       # (q_d,prev × q_d) / dt
            wx, wy, wz = (py * dz - pz * dy) / dt_s, (pz * dx - px * dz) / dt_s, (px * dy - py * dx) / dt_s
        else:
            wx = wy = wz = 0.0
        self._q_d_prev = q_d
        n = math.sqrt(wx * wx + wy * wy + wz * wz)
        lim = g.max_rate_rad_s
        if n > lim:
            wx, wy, wz = wx * lim / n, wy * lim / n, wz * lim / n
        w = (k * wx, k * wy, k * wz)
        p = self._w_ff_prev
        if p is None:
            a = (0.0, 0.0, 0.0)
        else:
            ax, ay, az = (w[0] - p[0]) / dt_s, (w[1] - p[1]) / dt_s, (w[2] - p[2]) / dt_s
            na = math.sqrt(ax * ax + ay * ay + az * az)
            lim = g.max_ff_accel_rad_s2
            if na > lim:
                ax, ay, az = ax * lim / na, ay * lim / na, az * lim / na
            a = (ax, ay, az)
        self._w_ff_prev = w
        return w, a

    def update(self, R_wb, omega_b, R_we_d, theta1_rad: float, dt_s: float, omega_ff_w=None) -> PointingOutput:
        """R_wb, R_we_d: rows of the current frame / desired EE attitude; omega_b: frame rates in F_b, rad/s;
        theta1_rad: current servo angle; dt_s > 0; omega_ff_w: optional desired angular velocity in F_w."""
        g = self.g
        # Scalar and unrolled on purpose (every controller tick; see control/linalg3.py).
        (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = R_wb
        q = (b01, b11, b21)                               # rod direction y_b in F_w
        q_d = (R_we_d[0][1], R_we_d[1][1], R_we_d[2][1])
        dx, dy, dz = q_d
        cx, cy, cz = b11 * dz - b21 * dy, b21 * dx - b01 * dz, b01 * dy - b11 * dx      # q × q_d
        wx = b00 * cx + b10 * cy + b20 * cz                                          # R_wbᵀ (q × q_d), x and z
        wz = b02 * cx + b12 * cy + b22 * cz
        if wx * wx + wz * wz < 1e-6 and b01 * dx + b11 * dy + b21 * dz < 0.0:
            # q_d ≈ −q: q × q_d vanishes at this (unstable) equilibrium of the paper's law, which
            # would leave the rod reversed. Turn about the body z axis (a yaw of the rod) at full gain.
            wx, wz = 0.0, 1.0
        wx, wz = g.k_q_per_s * wx, g.k_q_per_s * wz     # y part is 0 up to rounding: q ⟂ q × q_d
        w_ff, a_ff = self._reference_rates(q_d, omega_ff_w, dt_s)
        afx = afz = 0.0
        if w_ff is not None:
            # Only the part ⟂ q moves the rod; F_w → F_b.
            # R_wbᵀ v, x and z rows (= linalg3.mtv, the same operations), of v = w_ff − (w_ff·q) q.
            w0, w1, w2 = w_ff
            along = w0 * b01 + w1 * b11 + w2 * b21
            vx, vy, vz = w0 - along * b01, w1 - along * b11, w2 - along * b21
            wx, wz = wx + (b00 * vx + b10 * vy + b20 * vz), wz + (b02 * vx + b12 * vy + b22 * vz)
            w0, w1, w2 = a_ff
            along = w0 * b01 + w1 * b11 + w2 * b21
            vx, vy, vz = w0 - along * b01, w1 - along * b11, w2 - along * b21
            afx, afz = b00 * vx + b10 * vy + b20 * vz, b02 * vx + b12 * vy + b22 * vz
        rate = math.hypot(wx, wz)
        saturated = False
        if rate > g.max_rate_rad_s:
            k = g.max_rate_rad_s / rate
            wx, wz = wx * k, wz * k
            saturated = True
        ox, oy, oz = omega_b[0], omega_b[1], omega_b[2]
        ex, ez = wx - ox, wz - oz

        D = self._d_filt
        kd = g.rate_kd
        e_prev = self._e_prev
        if kd > 0.0 and e_prev is not None:
            alpha = dt_s / (g.derivative_filter_s + dt_s)
            D[0] += alpha * ((ex - e_prev[0]) / dt_s - D[0])
            D[1] += alpha * ((ez - e_prev[1]) / dt_s - D[1])
        self._e_prev = (ex, ez)

        I = self.integrator
        kp = g.rate_kp_per_s
        ax = kp * ex + I[0] + kd * D[0] + afx
        az = kp * ez + I[1] + kd * D[1] + afz
        Jx, Jy, Jz = self.J
        # τ = J α + ω × J ω, x and z components.
        tx = Jx * ax + (oy * Jz * oz - oz * Jy * oy)
        tz = Jz * az + (ox * Jy * oy - oy * Jx * ox)
        tn = math.hypot(tx, tz)
        torque_sat = tn > g.max_torque_nm
        if torque_sat:
            k = g.max_torque_nm / tn
            tx, tz = tx * k, tz * k
            saturated = True

        ki = g.rate_ki_per_s2
        if ki > 0.0 and not self.hold_integrator and not torque_sat:
            lim = g.integrator_limit_rad_s2
            i0, i1 = I[0] + ki * ex * dt_s, I[1] + ki * ez * dt_s
            I[0] = -lim if i0 < -lim else (lim if i0 > lim else i0)        # clamp, inlined
            I[1] = -lim if i1 < -lim else (lim if i1 > lim else i1)

        c, s = math.cos(theta1_rad), math.sin(theta1_rad)
        # τ^e = R_y(θ1) τ^b with τ^b_y = 0.
        return PointingOutput((wx, 0.0, wz), (tx, 0.0, tz), c * tx + s * tz, -s * tx + c * tz, q, q_d, saturated)
