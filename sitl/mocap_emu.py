"""Motion-capture emulation: plant truth → the frames a mocap system would deliver.

Pure and clock-free: every call is told the time t (s, simulation time). Given the truth poses
at the capture instant t it returns the frame the flight side receives at t + latency_s:

  * rate: captures at t_k = k / rate_hz (`due`/`capture_times` say which instants);
  * noise: position N(0, noise_pos_m²) per axis; orientation R ← expm(δ) R, δ ~ N(0, noise_rot_rad²)
    per axis (a world-frame perturbation). The noise of frame k is drawn from a generator seeded
    by (seed, k), so a frame does not depend on which other frames were asked for;
  * dropouts: windows [t0, t1) with no frame at all; body_dropouts: per-body windows where the
    body is reported untracked (valid=False, as Motive does);
  * faults (for failsafe tests): "freeze" — the body's (or every body's) pose stops updating at
    the first capture inside the window; "jump" — the pose is offset by (offset_m, offset_rot_rad)
    inside the window (t1 = inf for a permanent jump).

The lock-step runner pushes the frames into famdq_link.mocap.memory_source.MemorySource; the
real-time NatNet server (natnet_server.py) streams them.

Owner: H5 (mocap).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from famdq_link.frames import expm_so3, rot_to_quat
from famdq_link.mocap.source import MocapFrame, RigidBodySample


@dataclass(frozen=True)
class MocapFault:
    """A fault on the emulated mocap. kind: "freeze" | "jump"; body None = every body."""
    kind: str
    t0_s: float
    t1_s: float = math.inf
    body: str | None = None
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    offset_rot_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)   # rotation vector, world frame

    def __post_init__(self):
        if self.kind not in ("freeze", "jump"):
            raise ValueError(f"mocap fault kind {self.kind!r}: choose 'freeze' or 'jump'")
        if not self.t1_s > self.t0_s:
            raise ValueError(f"mocap fault window [{self.t0_s}, {self.t1_s}) is empty")

    def active(self, t_s: float, body: str) -> bool:
        return self.t0_s <= t_s < self.t1_s and (self.body is None or self.body == body)


def _check_windows(windows, what: str) -> tuple[tuple[float, float], ...]:
    out = []
    for w in windows:
        t0, t1 = (float(x) for x in w)
        if not (math.isfinite(t0) and t1 > t0):
            raise ValueError(f"{what}: window ({t0}, {t1}) must have t1 > t0")
        out.append((t0, t1))
    return tuple(out)


def _in_any(t: float, windows) -> bool:
    return any(t0 <= t < t1 for t0, t1 in windows)


@dataclass
class MocapEmulator:
    """See the module docstring. Units: Hz, s, m, rad."""
    rate_hz: float = 240.0
    latency_s: float = 0.003
    noise_pos_m: float = 0.0002
    noise_rot_rad: float = 0.001
    dropouts: list = field(default_factory=list)
    seed: int = 0
    body_dropouts: dict = field(default_factory=dict)
    faults: list = field(default_factory=list)

    def __post_init__(self):
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"mocap rate_hz must be > 0 (got {self.rate_hz})")
        for name in ("latency_s", "noise_pos_m", "noise_rot_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"mocap {name} must be ≥ 0 (got {v})")
        self.dropouts = _check_windows(self.dropouts, "mocap dropouts")
        self.body_dropouts = {b: _check_windows(w, f"mocap body_dropouts.{b}") for b, w in self.body_dropouts.items()}
        self.faults = tuple(self.faults)
        self._held: dict[tuple[int, str], tuple[np.ndarray, np.ndarray]] = {}
        self._next_k = 0

    # ---- cadence -----------------------------------------------------------------------
    def frame_number(self, t_s: float) -> int:
        """k of the capture instant nearest t (t_k = k / rate_hz)."""
        return int(round(t_s * self.rate_hz))

    def capture_time(self, k: int) -> float:
        return k / self.rate_hz

    def capture_times(self, t_from_s: float, t_to_s: float) -> list[float]:
        """Capture instants in (t_from_s, t_to_s]."""
        k0 = math.floor(t_from_s * self.rate_hz + 1e-9) + 1
        k1 = math.floor(t_to_s * self.rate_hz + 1e-9)
        return [self.capture_time(k) for k in range(k0, k1 + 1)]

    def due(self, t_s: float) -> bool:
        """Stateful helper for a stepping loop: True once per capture instant reached by t_s."""
        k = math.floor(t_s * self.rate_hz + 1e-9)
        if k >= self._next_k:
            self._next_k = k + 1
            return True
        return False

    # ---- the frame -----------------------------------------------------------------------
    def sample(self, t_s: float, truth: dict) -> MocapFrame | None:
        """The frame captured at t_s, delivered at t_s + latency_s; None in a dropout window.

        truth: name → (p_w (3,), R_w (3×3) body→world, z-up/FLU) at t_s.
        Returns a MocapFrame with t_capture_s = t_s, t_received_s = t_s + latency_s.
        """
        if _in_any(t_s, self.dropouts):
            return None
        k = self.frame_number(t_s)
        noisy = self.noise_pos_m > 0 or self.noise_rot_rad > 0
        if noisy:
            rng = np.random.default_rng([int(self.seed) & 0xFFFFFFFF, k & 0xFFFFFFFF, k >> 32])
            # One draw per frame, fixed order (the names' order in `truth`).
            noise = rng.normal(0.0, 1.0, (len(truth), 6))
        bodies = {}
        for j, name in enumerate(truth):
            p_w, R_w = truth[name]
            p = np.array(p_w, dtype=float)
            R = np.array(R_w, dtype=float)
            if self.faults:
                p, R = self._apply_jumps(t_s, name, p, R)
            if noisy:
                p = p + noise[j, :3] * self.noise_pos_m
                R = expm_so3(noise[j, 3:] * self.noise_rot_rad) @ R
            if self.faults:
                p, R = self._apply_freeze(t_s, name, p, R)
            valid = not _in_any(t_s, self.body_dropouts.get(name, ()))
            bodies[name] = RigidBodySample(name, p, rot_to_quat(R), valid)
        return MocapFrame(t_capture_s=t_s, t_received_s=t_s + self.latency_s, frame_number=k, bodies=bodies)

    def _apply_jumps(self, t_s, name, p, R):
        for f in self.faults:
            if f.kind == "jump" and f.active(t_s, name):
                p = p + np.asarray(f.offset_m, dtype=float)
                R = expm_so3(np.asarray(f.offset_rot_rad, dtype=float)) @ R
        return p, R

    def _apply_freeze(self, t_s, name, p, R):
        # A frozen mocap repeats its last output bit for bit (noise included).
        for i, f in enumerate(self.faults):
            if f.kind == "freeze" and f.active(t_s, name):
                p0, R0 = self._held.setdefault((i, name), (p.copy(), R.copy()))
                return p0.copy(), R0.copy()
        return p, R
