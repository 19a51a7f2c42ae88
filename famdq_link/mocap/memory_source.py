"""MemorySource: the lock-step runner's mocap input (no sockets, no threads, no wall clock).

The runner (or sitl/mocap_emu.py) produces each frame at its capture time t and decides when it
arrives (t + latency). Either push it when it arrives (`push`), or hand it over early with its
arrival time (`schedule`) and let the source release it once the Clock reaches that time.
`latest()` returns the newest frame that has arrived by clock.now_s().

Owner: H5 (mocap).
"""

from __future__ import annotations

import heapq
import itertools

from famdq_link.clock import Clock
from famdq_link.mocap.source import DEFAULT_BODY_NAMES, MocapFrame, SourceStats


class MemorySource:
    """A MocapSource fed in memory.

    clock: needed only for `schedule` (frames released when clock.now_s() ≥ their arrival).
    body_names: the configured bodies; used for the `invalid` counter.
    max_pending: bound on scheduled-but-not-arrived frames (oldest dropped and counted).
    """

    def __init__(self, clock: Clock | None = None, *, body_names=DEFAULT_BODY_NAMES, max_pending: int = 1024):
        self.clock = clock
        self.body_names = tuple(body_names)
        self.stats = SourceStats()
        self._latest: MocapFrame | None = None
        self._pending: list[tuple[float, int, MocapFrame]] = []
        self._seq = itertools.count()
        self._max_pending = int(max_pending)
        self._open = False

    def start(self) -> None:
        self._open = True

    def close(self) -> None:
        self._open = False
        self._pending.clear()

    def push(self, frame: MocapFrame) -> None:
        """Deliver a frame now. An older frame (by frame_number) than the latest is ignored and counted."""
        if self._latest is not None and frame.frame_number <= self._latest.frame_number:
            self.stats.on_reject()
            return
        n_invalid = sum(1 for n in self.body_names if frame.pose(n) is None)
        self.stats.on_frame(frame.t_received_s, frame.frame_number, n_invalid)
        self._latest = frame

    def schedule(self, frame: MocapFrame, deliver_at_s: float | None = None) -> None:
        """Queue a frame to arrive at deliver_at_s (default: frame.t_received_s) on the clock."""
        if self.clock is None:
            raise RuntimeError("MemorySource.schedule needs the clock it releases frames by")
        t = frame.t_received_s if deliver_at_s is None else float(deliver_at_s)
        heapq.heappush(self._pending, (t, next(self._seq), frame))
        if len(self._pending) > self._max_pending:
            self._pending.sort()
            self._pending.pop()  # the latest-arriving one goes: the queue is misused
            heapq.heapify(self._pending)
            self.stats.on_reject()

    def _release(self) -> None:
        if not self._pending or self.clock is None:
            return
        now = self.clock.now_s()
        while self._pending and self._pending[0][0] <= now:
            _, _, frame = heapq.heappop(self._pending)
            self.push(frame)

    def latest(self) -> MocapFrame | None:
        self._release()
        return self._latest

    @property
    def pending(self) -> int:
        return len(self._pending)
