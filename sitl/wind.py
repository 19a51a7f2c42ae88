"""Wind for the plant: a constant mean plus seeded gusts (first-order Gauss–Markov per axis).

Owner: H2 (SITL physics). The plant's aerodynamic drag acts on the velocity relative to this air
velocity (sitl/plant.py). The gust process g obeys dg = −g/T dt + σ·sqrt(2/T) dW, stationary standard
deviation σ and correlation time T (the Dryden-like model used by small-UAV simulators, without the
spectral shaping filters). It is advanced with its exact discretisation, so the statistics do not
depend on the step: g_{k+1} = a·g_k + σ·sqrt(1 − a²)·n_k, a = exp(−Δt/T), n_k ~ N(0, I).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Wind:
    """Wind settings (world frame, z up). mean_w_mps: constant air velocity, m/s;
    gust_std_mps: stationary standard deviation of the gusts per axis, m/s (z uses gust_vertical_ratio of it);
    gust_time_constant_s: correlation time of the gusts, s."""
    mean_w_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_mps: float = 0.0
    gust_time_constant_s: float = 2.0
    gust_vertical_ratio: float = 0.5

    def __post_init__(self):
        if len(self.mean_w_mps) != 3 or not all(math.isfinite(float(x)) for x in self.mean_w_mps):
            raise ValueError(f"Wind.mean_w_mps: expected three finite numbers (m/s), got {self.mean_w_mps!r}")
        if not (math.isfinite(self.gust_std_mps) and 0.0 <= self.gust_std_mps <= 30.0):
            raise ValueError(f"Wind.gust_std_mps: must be in [0, 30] m/s, got {self.gust_std_mps!r}")
        if not (math.isfinite(self.gust_time_constant_s) and self.gust_time_constant_s > 0.0):
            raise ValueError(f"Wind.gust_time_constant_s: must be > 0 s, got {self.gust_time_constant_s!r}")
        if not 0.0 <= self.gust_vertical_ratio <= 1.0:
            raise ValueError(f"Wind.gust_vertical_ratio: must be in [0, 1], got {self.gust_vertical_ratio!r}")


class WindField:
    """The air velocity over time for one run: `velocity_w()` now, `advance(dt_s)` to move on."""

    def __init__(self, wind: Wind | None, seed: int = 0):
        self.wind = wind or Wind()
        self._rng = np.random.default_rng(seed)
        self._mean = np.asarray(self.wind.mean_w_mps, dtype=float)
        self._std = self.wind.gust_std_mps * np.array([1.0, 1.0, self.wind.gust_vertical_ratio])
        # Start from the stationary distribution, so the first seconds look like the rest.
        self._gust = self._std * self._rng.standard_normal(3) if self.wind.gust_std_mps > 0 else np.zeros(3)
        self._v = self._mean + self._gust
        self.is_calm = not np.any(self._mean) and self.wind.gust_std_mps == 0.0

    def velocity_w(self) -> np.ndarray:
        """Air velocity in the world, m/s (z up). Do not modify the returned array."""
        return self._v

    def advance(self, dt_s: float) -> None:
        if self.wind.gust_std_mps == 0.0 or dt_s <= 0.0:
            return
        a = math.exp(-dt_s / self.wind.gust_time_constant_s)
        self._gust = a * self._gust + self._std * math.sqrt(1.0 - a * a) * self._rng.standard_normal(3)
        self._v = self._mean + self._gust
