"""Real-time loop timing: measured rate, jitter and overruns of a fixed-rate loop (issue 4 "Time").

Owner: H7a (kept in famdq_link/link/ beside the links it paces). `LoopTiming` is pure (fed the scheduled, start and end time of each tick, seconds on one
clock); `run_fixed_rate` is the thin loop that sleeps on a clock with `sleep_until` (famdq_link.clock.WallClock
in flight, a simulated one in tests) and calls a step function on schedule; `run_data_synced` ticks when
new input arrives (a mocap frame), with a fallback tick when it does not; `run_on_input` does the same with the
tick run on the input's own reader thread (no thread hand-off between the frame and its setpoints).

Definitions (what the report's numbers mean):
  lateness  = t_start − t_scheduled of a tick (≥ 0 when the OS wakes us late); jitter is its distribution.
  overrun   = a tick that ended after the next tick's scheduled time (its work + lateness exceeded one period).
  skipped   = scheduled slots dropped after an overrun longer than a period: the schedule re-anchors instead
              of bursting to catch up (a burst would send setpoints in clumps).
  rate_hz   = (ticks − 1) / (last start − first start): measured, not assumed.
"""

from __future__ import annotations

import math
import threading
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np


@dataclass
class LoopReport:
    """Loop statistics; times in seconds."""
    ticks: int
    target_hz: float
    rate_hz: float                   # measured from tick start times
    lateness_median_s: float
    lateness_p99_s: float
    lateness_max_s: float
    tick_median_s: float             # work per tick (step duration)
    tick_p99_s: float
    tick_max_s: float
    overruns: int
    skipped: int

    def as_dict(self) -> dict:
        return asdict(self)

    def text(self) -> str:
        us = 1e6
        return (f"loop: {self.ticks} ticks at {self.rate_hz:.1f} Hz (target {self.target_hz:g}); "
                f"lateness median {self.lateness_median_s * us:.0f} µs, p99 {self.lateness_p99_s * us:.0f} µs, "
                f"max {self.lateness_max_s * us:.0f} µs; tick median {self.tick_median_s * us:.0f} µs, "
                f"p99 {self.tick_p99_s * us:.0f} µs; overruns {self.overruns}, skipped slots {self.skipped}")


class LoopTiming:
    """Accumulates per-tick timing. Keeps the last `keep` ticks for percentiles; counts cover all ticks."""

    def __init__(self, rate_hz: float, keep: int = 60_000):
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"loop rate must be a positive number of Hz, got {rate_hz!r}")
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self._late = np.zeros(keep)
        self._work = np.zeros(keep)
        self._n = 0
        self.overruns = 0
        self.skipped = 0
        self._first_start_s = math.nan
        self._last_start_s = math.nan

    def on_tick(self, t_scheduled_s: float, t_start_s: float, t_end_s: float) -> None:
        i = self._n % self._late.size
        self._late[i] = t_start_s - t_scheduled_s
        self._work[i] = t_end_s - t_start_s
        self._n += 1
        if self._n == 1:
            self._first_start_s = t_start_s
        self._last_start_s = t_start_s
        if t_end_s > t_scheduled_s + self.period_s:
            self.overruns += 1

    def on_skipped(self, n: int) -> None:
        self.skipped += int(n)

    @property
    def ticks(self) -> int:
        return self._n

    def report(self) -> LoopReport:
        n = min(self._n, self._late.size)
        late, work = self._late[:n], self._work[:n]
        span = self._last_start_s - self._first_start_s
        rate = (self._n - 1) / span if self._n > 1 and span > 0 else math.nan

        def pct(a, q):
            return float(np.percentile(a, q)) if a.size else math.nan
        return LoopReport(self._n, self.rate_hz, rate, pct(late, 50), pct(late, 99),
                          float(late.max()) if n else math.nan, pct(work, 50), pct(work, 99),
                          float(work.max()) if n else math.nan, self.overruns, self.skipped)


def run_fixed_rate(step: Callable[[], None], clock, timing: LoopTiming, should_stop: Callable[[], bool],
                   max_ticks: int | None = None) -> None:
    """Call `step()` every `timing.period_s` on `clock` (which must have `now_s()` and `sleep_until(t_s)`)
    until `should_stop()` is true (checked before every tick) or `max_ticks` ticks ran."""
    period = timing.period_s
    t_next = clock.now_s()
    ticks = 0
    while not should_stop() and (max_ticks is None or ticks < max_ticks):
        clock.sleep_until(t_next)
        t_start = clock.now_s()
        step()
        t_end = clock.now_s()
        timing.on_tick(t_next, t_start, t_end)
        ticks += 1
        t_next += period
        if t_end > t_next:
            # Overran past the next slot: drop the slots already missed and re-anchor on the grid.
            missed = int((t_end - t_next) // period) + 1
            timing.on_skipped(missed)
            t_next += missed * period


class _RateBound:
    """The data-synced loops' rate bound (run_data_synced, run_on_input): a token bucket (tokens at 2 × rate,
    at most two saved, one per tick) and never closer than a quarter period; the fallback tick's deadline
    1.5 periods after the last tick. Times in s on the loop's clock."""

    def __init__(self, period_s: float, t_now_s: float):
        self.period = period_s
        self.token_s = 0.5 * period_s
        self.t_last = t_now_s - period_s
        self.tokens = 2.0

    def earliest(self) -> float:
        earliest = self.t_last + 0.25 * self.period
        if self.tokens < 1.0:
            earliest = max(earliest, self.t_last + (1.0 - self.tokens) * self.token_s)
        return earliest

    def deadline(self) -> float:
        return self.t_last + 1.5 * self.period

    def on_tick(self, t_start_s: float) -> None:
        self.tokens = min(2.0, self.tokens + (t_start_s - self.t_last) / self.token_s) - 1.0
        self.t_last = t_start_s


def run_data_synced(step: Callable[[], None], clock, timing: LoopTiming, should_stop: Callable[[], bool],
                    is_new: Callable[[], bool], *, poll_s: float = 0.00025, max_ticks: int | None = None,
                    wait_new: Callable[[float], bool] | None = None) -> None:
    """Call `step()` as soon as `is_new()` reports fresh input (a new mocap frame), so the input's age at
    the output is one tick's work instead of up to a whole period; without input for 1.5 periods, tick
    anyway (the supervisor's failsafes must keep running when the mocap stops).

    Rate bound: on average at most twice the loop rate (a token bucket: one tick costs a token, tokens come
    at 2 × rate, at most two saved), and never closer than a quarter period. A frame that arrives soon after
    the previous tick — frames bunch when the machine is busy — is served at once instead of waiting for half
    a period (measured: the 3-4 % of frames that did were the mocap→setpoint p99), while a stream far faster
    than the loop still cannot drive it beyond 2 × rate.

    Waiting: with `wait_new(deadline_s)` — a blocking wait that returns True as soon as fresh input is
    there, or False once `clock` reaches deadline_s (e.g. MotionCaptureSource.wait_frame on the reader
    thread's condition) — the loop sleeps until the input arrives: one wake-up per frame, and the hand-off
    is the thread wake-up alone. Without it, `is_new()` is polled every `poll_s` (each poll is a timed
    sleep: on a VM ≈ 50 µs of CPU per wake-up, so 4000 polls/s cost a fifth of a core).

    Timing: a data-triggered tick is "scheduled" at its start (lateness 0 by construction: its real lateness
    is the input's age, measured by the caller); a fallback tick is scheduled at its deadline."""
    bound = _RateBound(timing.period_s, clock.now_s())
    ticks = 0
    while not should_stop() and (max_ticks is None or ticks < max_ticks):
        deadline = bound.deadline()
        earliest = bound.earliest()
        scheduled = deadline
        while True:
            now = clock.now_s()
            if now >= deadline:
                break
            if now < earliest:
                clock.sleep_until(earliest)
                continue
            if is_new():
                scheduled = now
                break
            if wait_new is not None:
                if wait_new(deadline):
                    scheduled = clock.now_s()
                    break
                now = clock.now_s()       # a wait that gave up early (no reader thread): poll, never spin
            clock.sleep_until(min(deadline, now + poll_s))
        t_start = clock.now_s()
        bound.on_tick(t_start)
        step()
        t_end = clock.now_s()
        timing.on_tick(min(scheduled, t_start), t_start, t_end)
        ticks += 1


def run_on_input(step: Callable[[], None], clock, timing: LoopTiming, should_stop: Callable[[], bool],
                 is_new: Callable[[], bool], set_callback: Callable[[Callable[[], None] | None], None], *,
                 max_ticks: int | None = None) -> None:
    """`run_data_synced`'s loop (same rate bound, same fallback tick after 1.5 periods without input, same
    timing records), but a data-triggered tick runs on the thread that received the input: `set_callback(fn)`
    makes the source call fn() on its reader thread after each frame it publishes (set_callback(None) removes
    it; e.g. MotionCaptureSource.set_frame_callback), and fn ticks there at once, or after sleeping to the
    rate bound's earliest time. Why: handing a frame from the reader thread to the loop thread is an OS
    wake-up of a sleeping thread, measured here (2-core VM, NatNet 240 Hz) at median 0.09 ms but p99 2.2 ms,
    max 6.5 ms — the p99 of mocap→setpoints; the reader thread is awake already when the frame is there.

    The calling thread waits, wakes for the fallback tick when input stops (so the supervisor's failsafes
    keep running) and returns once should_stop() is true (checked before every tick, by whichever thread
    ticks) or max_ticks ticks ran; it then removes the callback and waits for a tick in progress to end.
    step() and should_stop() never run at the same time (one lock). An exception from step() or should_stop()
    on the reader thread ends the loop and is raised here, in the calling thread. `clock` must be the
    clock the wait timeouts run on (WallClock: the reader thread is real)."""
    period = timing.period_s
    cv = threading.Condition(threading.Lock())        # held while ticking; notified when the loop stops
    bound = _RateBound(period, clock.now_s())
    run = {"stop": False, "ticks": 0, "error": None}

    def tick(scheduled: float) -> None:               # with cv held
        if should_stop() or (max_ticks is not None and run["ticks"] >= max_ticks):
            run["stop"] = True
            cv.notify_all()
            return
        t_start = clock.now_s()
        bound.on_tick(t_start)
        step()
        t_end = clock.now_s()
        timing.on_tick(min(scheduled, t_start), t_start, t_end)
        run["ticks"] += 1

    def on_input() -> None:                           # the reader thread, after each frame
        try:
            with cv:
                if run["stop"] or not is_new():
                    return
                wait = bound.earliest() - clock.now_s()
            if wait > 0:                              # bunched frames: this thread waits out the rate bound
                clock.sleep_until(clock.now_s() + wait)
            with cv:
                if not run["stop"] and is_new():      # the loop thread may have ticked on it meanwhile
                    tick(clock.now_s())
        except BaseException as exc:                  # noqa: BLE001 — handed to the loop thread, raised there
            with cv:
                run["error"] = exc
                run["stop"] = True
                cv.notify_all()

    set_callback(on_input)
    try:
        with cv:
            if is_new():                              # a frame that came before the callback was set
                tick(clock.now_s())
            while not run["stop"]:
                deadline = bound.deadline()
                now = clock.now_s()
                if now < deadline:
                    cv.wait(deadline - now)           # lets the reader thread tick; wakes for the fallback
                    continue
                tick(deadline)                        # no input for 1.5 periods: tick anyway
    finally:
        set_callback(None)
        with cv:                                      # a reader tick in progress ends before we return
            run["stop"] = True
    if run["error"] is not None:
        raise run["error"]
