"""The module FC's attitude estimate: the plant's truth plus IMU-grade noise and bias, seeded.

Owner: H3. Pure (a small class of its inputs and a seeded generator; no clock of its own).

What a PX4 module with an ICM-class IMU and EKF2 fed by mocap delivers to its attitude loop:
  * body rates  ω̂ = ω + b_g + n_g, n_g white (filtered gyro), b_g a slow random walk (residual bias
    after EKF2's bias estimation), both per axis in F_i;
  * attitude    R̂ = R · exp([δ]×), δ a first-order Gauss–Markov tilt/heading error (EKF2 accuracy).
Numbers ("chosen", typical of the class, documented here in one place):
  gyro noise density 0.0035 rad/s/√Hz (ICM-20602 class) seen through PX4's 30 Hz gyro low-pass
  → σ_n = 0.0035·√30 ≈ 0.019 rad/s; residual bias σ 0.002 rad/s with random walk 1e-4 rad/s/√s;
  attitude error σ 0.2° roll/pitch and 0.5° heading, correlation time 2 s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from famdq_link.frames import expm_so3_rows


@dataclass(frozen=True)
class ImuSpec:
    gyro_noise_rad_s: float = 0.0035 * math.sqrt(30.0)     # σ of the white rate noise per sample
    gyro_bias_rad_s: float = 0.002                         # σ of the turn-on residual bias
    gyro_bias_walk_rad_s_sqrt_s: float = 1.0e-4            # bias random walk
    tilt_error_rad: float = math.radians(0.2)              # σ of the roll/pitch estimate error
    heading_error_rad: float = math.radians(0.5)           # σ of the heading estimate error
    error_time_constant_s: float = 2.0                     # Gauss–Markov correlation time


ERROR_UPDATE_S = 0.05       # the slow errors (bias walk, attitude error) are advanced at 20 Hz: τ = 2 s ≫ 0.05 s
NOISE_BLOCK = 1024          # white gyro noise drawn in blocks (one generator call per 1024 samples)


class ImuModel:
    """Truth (R_wi, ω_i) → the estimate the FC's attitude loop sees. noise=False passes truth through."""

    def __init__(self, seed: int = 0, spec: ImuSpec | None = None, noise: bool = True):
        self.spec = spec or ImuSpec()
        self.noise = bool(noise)
        self._rng = np.random.default_rng(seed)
        s = self.spec
        self.bias_rad_s = self._rng.normal(0.0, s.gyro_bias_rad_s, 3) if self.noise else np.zeros(3)
        self._sigma_att = np.array([s.tilt_error_rad, s.tilt_error_rad, s.heading_error_rad])
        self._sigma_att_l = self._sigma_att.tolist()
        self.att_error_rad = self._rng.normal(0.0, 1.0, 3) * self._sigma_att if self.noise else np.zeros(3)
        self._since_update_s = 0.0
        self._noise: list = []
        self._k = 0
        self._rotate()

    def _rotate(self) -> None:
        e0, e1, e2 = self.att_error_rad.tolist()
        self._E_w_l = expm_so3_rows(0.0, 0.0, e2)          # heading error about the world vertical
        self._E_b_l = expm_so3_rows(e0, e1, 0.0)           # tilt error about the body axes
        self._bias_l = self.bias_rad_s.tolist()

    def _advance_slow(self, dt: float) -> None:
        # The same draws and the same elementwise arithmetic as on arrays, on floats (20 Hz, 3-vectors).
        s = self.spec
        walk = self._rng.normal(0.0, s.gyro_bias_walk_rad_s_sqrt_s * math.sqrt(dt), 3).tolist()
        self.bias_rad_s = np.array([b + w for b, w in zip(self.bias_rad_s.tolist(), walk)])
        a = math.exp(-dt / s.error_time_constant_s)
        k = math.sqrt(1.0 - a * a)
        n = self._rng.normal(size=3).tolist()
        self.att_error_rad = np.array([a * e + k * sg * x
                                       for e, sg, x in zip(self.att_error_rad.tolist(), self._sigma_att_l, n)])
        self._rotate()

    def sample(self, R_wi, omega_i, dt_s: float):
        """One estimate. R_wi: true attitude (z-up world ← FLU module); omega_i: true rates (rad/s, F_i);
        dt_s: time since the last sample (s). Returns (R_wi_est, omega_i_est) as numpy arrays."""
        R = np.asarray(R_wi, dtype=float)
        w = np.asarray(omega_i, dtype=float)
        if not self.noise:
            return R, w
        R_est, w_est = self.sample_lists(R.tolist(), w.tolist(), dt_s)
        return np.array(R_est), np.array(w_est)

    def sample_lists(self, R_wi: list, omega_i: list, dt_s: float) -> tuple[list, list]:
        """`sample` on plain floats (the FC's 250 Hz path): R_wi as nested lists (3×3), omega_i 3 floats
        → (R̂ nested lists, ω̂ list). Same generator draws as `sample`; numpy on 3×3 costs more than the
        45 multiplications."""
        if not self.noise:
            return R_wi, omega_i
        self._since_update_s += max(0.0, float(dt_s))
        if self._since_update_s >= ERROR_UPDATE_S:
            self._advance_slow(self._since_update_s)
            self._since_update_s = 0.0
        if self._k >= len(self._noise):
            self._noise = self._rng.normal(0.0, self.spec.gyro_noise_rad_s, (NOISE_BLOCK, 3)).tolist()
            self._k = 0
        n0, n1, n2 = self._noise[self._k]
        self._k += 1
        b0, b1, b2 = self._bias_l
        w0, w1, w2 = omega_i
        return _mat3_3(self._E_w_l, R_wi, self._E_b_l), [w0 + b0 + n0, w1 + b1 + n1, w2 + b2 + n2]


def _mat3(A, B) -> list:
    """A B of two 3×3 nested lists."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = A
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = B
    return [[a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21, a00 * b02 + a01 * b12 + a02 * b22],
            [a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21, a10 * b02 + a11 * b12 + a12 * b22],
            [a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21, a20 * b02 + a21 * b12 + a22 * b22]]


def _mat3_3(A, B, C) -> list:
    """(A B) C of three 3×3 nested lists: `_mat3(_mat3(A, B), C)` in one call, the same products and sums in the
    same order (bit-identical), without the intermediate lists (the FC's 250 Hz estimate)."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = A
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = B
    t00, t01, t02 = a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21, a00 * b02 + a01 * b12 + a02 * b22
    t10, t11, t12 = a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21, a10 * b02 + a11 * b12 + a12 * b22
    t20, t21, t22 = a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21, a20 * b02 + a21 * b12 + a22 * b22
    (c00, c01, c02), (c10, c11, c12), (c20, c21, c22) = C
    return [[t00 * c00 + t01 * c10 + t02 * c20, t00 * c01 + t01 * c11 + t02 * c21, t00 * c02 + t01 * c12 + t02 * c22],
            [t10 * c00 + t11 * c10 + t12 * c20, t10 * c01 + t11 * c11 + t12 * c21, t10 * c02 + t11 * c12 + t12 * c22],
            [t20 * c00 + t21 * c10 + t22 * c20, t20 * c01 + t21 * c11 + t22 * c21, t20 * c02 + t21 * c12 + t22 * c22]]
