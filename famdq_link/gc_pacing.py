"""Garbage collection between controller ticks, never inside one (issue 4: mocap → setpoints latency).

CPython's cyclic collector runs whenever enough container objects were allocated, wherever that happens:
in the middle of a tick, before the setpoints are written, or on another thread while the tick waits for
the GIL. Measured here (2-core VM): a full (generation 2) pass over the ≈ 47,000 objects a process holds
once `famdq fly`'s modules are imported costs 11.8 ms; a generation 1 pass during a lock-step flight of the
same controller ≈ 1.4 ms on average — against a 240 Hz frame's 4.2 ms and the 2 ms latency budget.

So, for the flight loop: everything built before the loop is moved out of the collector's reach
(`gc.freeze`: start-up objects live until exit anyway, and a frozen object is never scanned), automatic
collection is switched off, and `after_tick()` — called once the tick's setpoints are on the wire — runs
the collection CPython would have run by now, choosing the generation by CPython's own counters and
thresholds. Garbage is still collected at the same pace, in the slack between ticks.
"""

from __future__ import annotations

import gc


class GcPacer:
    """Start with `start()` before the loop, call `after_tick()` at the end of every tick, `stop()` after.

    `collections[g]` counts the passes of generation g it ran. Safe to use when automatic collection was
    already off (it then stays off after stop()) and idempotent in stop()."""

    def __init__(self) -> None:
        self.collections = [0, 0, 0]
        self._active = False
        self._was_enabled = True

    def start(self) -> None:
        if self._active:
            return
        self._was_enabled = gc.isenabled()
        gc.collect()                   # the start-up garbage, once, before the loop
        gc.freeze()
        gc.disable()
        self._active = True

    def after_tick(self) -> int:
        """Run the pass CPython's automatic collector would have run by now; the generation collected, or −1."""
        if not self._active:
            return -1
        c0, c1, c2 = gc.get_count()
        t0, t1, t2 = gc.get_threshold()
        if t0 <= 0 or c0 <= t0:
            return -1
        # CPython: the oldest generation whose count is over its threshold (a younger pass counts one up
        # in the next generation's counter).
        generation = 2 if (c1 > t1 and c2 > t2) else 1 if c1 > t1 else 0
        gc.collect(generation)
        self.collections[generation] += 1
        return generation

    def stop(self) -> None:
        if not self._active:
            return
        self._active = False
        gc.unfreeze()
        if self._was_enabled:
            gc.enable()

    def report(self) -> dict:
        return {"gen0": self.collections[0], "gen1": self.collections[1], "gen2": self.collections[2]}
