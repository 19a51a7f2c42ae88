"""The mocap interface: what every source (libmotioncapture, MAVLink ODOMETRY, lock-step memory) gives.

A source delivers `MocapFrame`s: rigid-body poses already converted into famdq-link's world
F_w (z up) with FLU bodies (axes.py), quaternions [w, x, y, z] body → world. `latest()` never
blocks and never judges freshness: the consumer compares `t_received_s` with its own clock
(the sources stamp frames with the Clock they are handed, so both share a timeline).

Owner: H5 (mocap).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

DEFAULT_BODY_NAMES: tuple[str, ...] = ("frame", "module1", "module2", "end_effector")


@dataclass(frozen=True)
class RigidBodySample:
    """One rigid body in one frame.

    p_w:  position of the body's origin in F_w, m (z up).
    q_wb: orientation, [w, x, y, z], FLU body → F_w.
    valid: False when the mocap lost the body in this frame (p_w/q_wb then hold the last
           valid pose or NaN and must not be used).
    t_received_s: when this body's pose arrived, consumer's clock (sources that assemble a
           frame from per-body messages, e.g. ODOMETRY, set it; None = the frame's time).
    """
    name: str
    p_w: np.ndarray
    q_wb: np.ndarray
    valid: bool = True
    t_received_s: float | None = None


@dataclass(frozen=True)
class MocapFrame:
    """One mocap frame.

    t_capture_s:  the capture instant on the consumer's clock when known (mocap timestamp
                  mapped, or t_received_s − the configured latency), s.
    t_received_s: when the frame reached the flight side, consumer's clock, s.
    frame_number: the mocap's frame counter (or the source's own count when it has none).
    bodies:       name → RigidBodySample (only configured names; absent = never seen).
    """
    t_capture_s: float
    t_received_s: float
    frame_number: int
    bodies: dict[str, RigidBodySample] = field(default_factory=dict)

    def pose(self, name: str) -> RigidBodySample | None:
        """The body's sample if present and valid, else None."""
        s = self.bodies.get(name)
        return s if s is not None and s.valid else None


def sample_is_finite(p_w, q_wb) -> bool:
    """True when a pose can be used: finite position, finite non-zero quaternion."""
    p = np.asarray(p_w, dtype=float)
    q = np.asarray(q_wb, dtype=float)
    if p.shape != (3,) or q.shape != (4,):
        return False
    qq = float(q @ q)
    # One finite sum stands for all finite elements (inf − inf and nan propagate to nan).
    return math.isfinite(float(p.sum()) + float(q.sum()) + qq) and qq > 1e-12


class SourceStats:
    """Counters a source keeps (thread-safe reads of plain numbers).

    frames:       frames delivered to `latest()`.
    dropped:      frames known to be missing (gaps in frame numbers).
    invalid:      configured bodies absent, untracked or non-finite, summed over frames.
    rejected:     inputs thrown away (bad messages, non-finite poses, unknown ids).
    last_rate_hz: frame rate over the last `window` received frames (0 until two frames).
    """

    def __init__(self, window: int = 50):
        self.frames = 0
        self.dropped = 0
        self.invalid = 0
        self.rejected = 0
        self.last_rate_hz = 0.0
        self._times: deque[float] = deque(maxlen=window)
        self._last_number: int | None = None
        self._lock = threading.Lock()

    def on_frame(self, t_received_s: float, frame_number: int | None = None, n_invalid: int = 0) -> None:
        with self._lock:
            self.frames += 1
            self.invalid += n_invalid
            if frame_number is not None:
                if self._last_number is not None and frame_number > self._last_number + 1:
                    self.dropped += frame_number - self._last_number - 1
                self._last_number = frame_number
            self._times.append(t_received_s)
            if len(self._times) >= 2:
                span = self._times[-1] - self._times[0]
                self.last_rate_hz = (len(self._times) - 1) / span if span > 0 else 0.0

    def on_invalid(self, n: int) -> None:
        with self._lock:
            self.invalid += n

    def on_reject(self, n: int = 1) -> None:
        with self._lock:
            self.rejected += n

    def as_dict(self) -> dict[str, float]:
        with self._lock:
            return {"frames": self.frames, "dropped": self.dropped, "invalid": self.invalid,
                    "rejected": self.rejected, "last_rate_hz": self.last_rate_hz}


class MocapSource(Protocol):
    """What the estimator reads. start() may spawn I/O; latest() never blocks; close() is bounded."""

    stats: SourceStats

    def start(self) -> None: ...

    def latest(self) -> MocapFrame | None: ...

    def close(self) -> None: ...
