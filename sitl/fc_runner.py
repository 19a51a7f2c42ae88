"""Drive emulated module FCs in real time without a plant (for protocol tests and tools).

Owner: H3. A background thread calls `service()` and `control_step()` of each FC at `rate_hz`
on its own WallClock, feeding a stand-in attitude: a fixed R_wi (default level) and zero rates, so
everything on the MAVLink side behaves as on the vehicle sitting still. `stop()` joins the thread
and closes the FCs' links (no leaks); it is also a context manager.
"""

from __future__ import annotations

import threading
import time

import numpy as np


class FCRunner:
    """Run FCs in a thread. attitude(i, t_s) -> (R_wi, omega_i) may replace the level stand-in."""

    def __init__(self, fcs, rate_hz: float = 250.0, attitude=None, close_links: bool = True):
        self.fcs = list(fcs)
        self.dt_s = 1.0 / float(rate_hz)
        self.attitude = attitude or (lambda i, t: (np.eye(3), np.zeros(3)))
        self.close_links = close_links
        self.errors: list[BaseException] = []
        self.ticks = 0
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="fc-runner", daemon=True)

    def start(self) -> "FCRunner":
        self._thread.start()
        return self

    def call(self, fn):
        """Run fn() between ticks (the FCs are not thread-safe)."""
        with self._lock:
            return fn()

    def _run(self) -> None:
        t0 = time.monotonic()
        n = 0
        while not self._stop.is_set():
            with self._lock:
                t = time.monotonic() - t0
                for i, fc in enumerate(self.fcs):
                    try:
                        fc.service()
                        R, w = self.attitude(i, t)
                        fc.control_step(R, w, self.dt_s)
                    except BaseException as exc:  # a test must see it, the thread must not die silently
                        self.errors.append(exc)
                self.ticks += 1
            n += 1
            delay = t0 + n * self.dt_s - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            elif delay < -0.5:              # badly overloaded machine: do not try to catch up
                n = int((time.monotonic() - t0) / self.dt_s)

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        if self.close_links:
            for fc in self.fcs:
                try:
                    fc.close()
                except OSError:
                    pass

    def __enter__(self) -> "FCRunner":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
