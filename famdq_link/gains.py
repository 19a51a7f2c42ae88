"""Gains and limits of the global controller (paper §IV-A), typed and validated.

Owner: H1 (issue 2). `load_gains()` reads `famdq_link/data/gains.toml` (or a file given) through
`famdq_link.config.load_section`: a missing, unknown or out-of-range key fails with a
`ConfigError` naming the file, the line and the dotted key. Every value carries its unit in its
name; the file says why each value is what it is.

Linear design (small errors, no saturation), used by the tests as closed forms:
  * position: the cascade a = kv (kp e_p − ė_p) on p̈ = a is second order with
    ω_n = √(kp·kv), ζ = ½ √(kv/kp)  (velocity integrator and derivative off).
  * pointing: α = kw (k_q δ − δ̇) on the rod angle δ gives ω_n = √(k_q·kw), ζ = ½ √(kw/k_q).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from famdq_link.config import load_section, param, read_toml

DEFAULT_GAINS_FILE = Path(__file__).parent / "data" / "gains.toml"


@dataclass(frozen=True)
class PositionGains:
    """Outer loop: position error → velocity setpoint (added to the reference velocity)."""
    kp_per_s: float = param("1/s", gt=0.0, max=50.0)
    max_speed_mps: float = param("m/s", gt=0.0, max=20.0)


@dataclass(frozen=True)
class VelocityGains:
    """Inner loop: velocity error → acceleration (added to the reference acceleration)."""
    kp_per_s: float = param("1/s", gt=0.0, max=100.0)
    ki_per_s2: float = param("1/s²", min=0.0, max=100.0)
    kd: float = param("", min=0.0, max=5.0)
    derivative_filter_s: float = param("s", gt=0.0, max=1.0)
    integrator_limit_mps2: float = param("m/s²", min=0.0, max=20.0)
    max_accel_xy_mps2: float = param("m/s²", gt=0.0, max=30.0)
    max_climb_accel_mps2: float = param("m/s²", gt=0.0, max=30.0)
    max_descent_accel_mps2: float = param("m/s²", gt=0.0, max=9.81)


@dataclass(frozen=True)
class PointingGains:
    """Rod pointing: ω_d = k_q R_wbᵀ (q × q_d), then PID on the rate error → τx, τz."""
    k_q_per_s: float = param("1/s", gt=0.0, max=100.0)
    max_rate_rad_s: float = param("rad/s", gt=0.0, max=20.0)
    rate_kp_per_s: float = param("1/s", gt=0.0, max=500.0)
    rate_ki_per_s2: float = param("1/s²", min=0.0, max=1000.0)
    rate_kd: float = param("", min=0.0, max=5.0)
    derivative_filter_s: float = param("s", gt=0.0, max=1.0)
    integrator_limit_rad_s2: float = param("rad/s²", min=0.0, max=1000.0)
    max_torque_nm: float = param("N·m", gt=0.0, max=20.0)
    reference_feedforward: float = param("", min=0.0, max=1.0)
    max_ff_accel_rad_s2: float = param("rad/s²", gt=0.0, max=1000.0)


@dataclass(frozen=True)
class FramePitchGains:
    """Frame rotation about the rod (module-1 drives it): PD for the driving torque τ_d1."""
    kp_per_s2: float = param("1/s²", min=0.0, max=10000.0)
    kd_per_s: float = param("1/s", min=0.0, max=500.0)
    max_accel_rad_s2: float = param("rad/s²", gt=0.0, max=10000.0)
    max_torque_nm: float = param("N·m", gt=0.0, max=5.0)
    phi_rate_filter_s: float = param("s", gt=0.0, max=1.0)


@dataclass(frozen=True)
class ServoGains:
    """EE servo command (θ1 = frame pitch about the rod − desired EE pitch)."""
    range_margin_rad: float = param("rad", min=0.0, max=1.0)


@dataclass(frozen=True)
class Timing:
    """Controller rate and how much time one tick may integrate."""
    controller_hz: float = param("Hz", gt=1.0, max=2000.0)
    max_dt_s: float = param("s", gt=0.0, max=1.0)


@dataclass(frozen=True)
class Gains:
    position: PositionGains = param()
    velocity: VelocityGains = param()
    pointing: PointingGains = param()
    frame_pitch: FramePitchGains = param()
    servo: ServoGains = param()
    timing: Timing = param()

    def validate(self):
        if self.timing.max_dt_s < 1.0 / self.timing.controller_hz:
            raise ValueError("timing.max_dt_s", f"must be at least one controller period "
                                                f"({1.0 / self.timing.controller_hz:.4f} s)")

    # ---- the closed forms of the linear design (docstring above) -----------------------------
    @property
    def position_natural_frequency_rad_s(self) -> float:
        return math.sqrt(self.position.kp_per_s * self.velocity.kp_per_s)

    @property
    def position_damping(self) -> float:
        return 0.5 * math.sqrt(self.velocity.kp_per_s / self.position.kp_per_s)

    @property
    def pointing_natural_frequency_rad_s(self) -> float:
        return math.sqrt(self.pointing.k_q_per_s * self.pointing.rate_kp_per_s)

    @property
    def pointing_damping(self) -> float:
        return 0.5 * math.sqrt(self.pointing.rate_kp_per_s / self.pointing.k_q_per_s)


def load_gains(path: str | Path | None = None) -> Gains:
    """Load and validate a gains file (default: the bundled one). Raises ConfigError."""
    p = Path(path) if path is not None else DEFAULT_GAINS_FILE
    return gains_from_dict(read_toml(p), p)


def gains_from_dict(data: dict, path: str | Path | None = None) -> Gains:
    return load_section(Gains, data, path)
