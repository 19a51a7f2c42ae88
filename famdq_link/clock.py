"""Clocks handed to flight code. Flight code never reads the wall clock itself (ARCHITECTURE.md "Time")."""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def now_s(self) -> float:
        """Seconds on this clock's timeline (monotonic)."""
        ...


class WallClock:
    """Monotonic wall time, for flight and the real-time SITL."""

    def __init__(self):
        self._t0 = time.monotonic()

    def now_s(self) -> float:
        return time.monotonic() - self._t0

    def sleep_until(self, t_s: float) -> None:
        delay = t_s - self.now_s()
        if delay > 0:
            time.sleep(delay)


class SimClock:
    """Simulated time owned by the lock-step simulator; advances only when told to."""

    def __init__(self, t0_s: float = 0.0):
        self._t = float(t0_s)

    def now_s(self) -> float:
        return self._t

    def advance(self, dt_s: float) -> None:
        if dt_s < 0:
            raise ValueError(f"SimClock cannot go backwards (dt_s={dt_s})")
        self._t += dt_s

    def set(self, t_s: float) -> None:
        if t_s < self._t:
            raise ValueError(f"SimClock cannot go backwards ({t_s} < {self._t})")
        self._t = float(t_s)
