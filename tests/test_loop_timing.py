"""run_on_input (famdq_link.link.loop_timing): the data-synced loop that ticks on the input's reader thread.

Real threads on the wall clock (a loaded 2-core machine: generous bounds, bounded loops, no tight timing)."""

from __future__ import annotations

import threading
import time

import pytest

from famdq_link.clock import WallClock
from famdq_link.link.loop_timing import LoopTiming, run_on_input


class _Stream:
    """A reader thread that publishes frames (a counter) and calls the callback after each, like
    MotionCaptureSource.set_frame_callback: `schedule` is a list of gaps, s, before each frame."""

    def __init__(self, schedule):
        self.schedule = list(schedule)
        self.number = 0
        self.callback = None
        self.calls = []                    # every set_callback argument, in order
        self.ident = None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def set_callback(self, fn):
        self.calls.append(fn)
        self.callback = fn

    def _run(self):
        self.ident = threading.get_ident()
        for gap in self.schedule:
            time.sleep(gap)
            self.number += 1
            fn = self.callback
            if fn is not None:
                fn()


def _loop(stream, rate_hz=200.0, stop_after_s=None, step_extra=None, max_ticks=None, start_stream=True):
    clock = WallClock()
    timing = LoopTiming(rate_hz)
    used = {"n": 0}
    ticks = []                             # (t_start, thread ident, frame number used)
    busy = {"in_step": False, "overlaps": 0}

    def step():
        busy["in_step"] = True
        used["n"] = stream.number
        ticks.append((clock.now_s(), threading.get_ident(), stream.number))
        if step_extra is not None:
            step_extra(len(ticks))
        busy["in_step"] = False

    def should_stop():
        busy["overlaps"] += busy["in_step"]
        return stop_after_s is not None and clock.now_s() >= stop_after_s

    if start_stream:
        stream.thread.start()
    run_on_input(step, clock, timing, should_stop, lambda: stream.number != used["n"], stream.set_callback,
                 max_ticks=max_ticks)
    return ticks, timing, busy


def test_ticks_run_on_the_reader_thread_once_per_frame_then_fall_back_on_the_loop_thread():
    stream = _Stream([0.01] * 30)          # 100 frames/s for 0.3 s, then the stream stops
    ticks, timing, busy = _loop(stream, rate_hz=100.0, stop_after_s=0.75)
    main = threading.get_ident()
    on_frames = [t for t in ticks if t[1] == stream.ident]
    fallback = [t for t in ticks if t[1] == main]
    assert len(on_frames) + len(fallback) == len(ticks) == timing.ticks
    # every frame was used by exactly one tick, all but the rare one the loop thread took, on the reader thread
    used = [t[2] for t in ticks if t[2] > 0]
    assert sorted(set(used)) == list(range(1, 31))
    assert len(on_frames) >= 25
    # after the last frame: fallback ticks on the loop thread, never closer than 1.5 periods (15 ms)
    t_last_frame = max(t[0] for t in on_frames)
    late = [t for t in fallback if t[0] > t_last_frame]
    assert len(late) >= 5                                   # 0.45 s without frames at 1.5 periods: ~30
    gaps = [b[0] - a[0] for a, b in zip(late, late[1:])]
    assert min(gaps) >= 0.014       # 15 ms less the jitter of taking each tick's time (0.13 ms seen, loaded machine)
    assert busy["overlaps"] == 0                            # should_stop never ran inside step
    assert stream.calls[0] is not None and stream.calls[-1] is None    # the callback is removed at the end


def test_bunched_frames_keep_the_rate_bound():
    """20 frames back to back every 50 ms at a 200 Hz loop: ticks never closer than a quarter period
    (1.25 ms) and at most twice the loop rate on average (token bucket), each tick on the newest frame."""
    stream = _Stream(([0.05] + [0.0] * 19) * 8)
    ticks, timing, _ = _loop(stream, rate_hz=200.0, stop_after_s=0.5)
    starts = [t[0] for t in ticks]
    assert min(b - a for a, b in zip(starts, starts[1:])) >= 0.00125 - 1e-6
    span = starts[-1] - starts[0]
    assert len(ticks) <= 2 * 200.0 * span + 3
    assert timing.ticks == len(ticks)


def test_an_exception_in_a_reader_thread_tick_is_raised_in_the_loop_thread():
    stream = _Stream([0.005] * 400)

    def boom(k):
        if k == 5:
            raise RuntimeError("tick 5 failed")

    t0 = time.monotonic()
    with pytest.raises(RuntimeError, match="tick 5 failed"):
        _loop(stream, rate_hz=200.0, stop_after_s=10.0, step_extra=boom)
    assert time.monotonic() - t0 < 5.0
    assert stream.calls[-1] is None


def test_max_ticks_and_no_input_at_all():
    """Without any frame the loop thread ticks alone (fallback), and max_ticks ends the loop."""
    stream = _Stream([])
    ticks, timing, _ = _loop(stream, rate_hz=200.0, max_ticks=6)
    assert len(ticks) == timing.ticks == 6
    assert {t[1] for t in ticks} == {threading.get_ident()}
    starts = [t[0] for t in ticks]
    assert min(b - a for a, b in zip(starts, starts[1:])) >= 0.0074   # 1.5 periods of 5 ms
