"""fc_telemetry.StreamScheduler: the early return (nothing due before the earliest next time) changes no answer."""

from __future__ import annotations

import random

from famdq_sitl.fc_telemetry import ATTITUDE, DEFAULT_INTERVALS_S, HEARTBEAT, HIGHRES_IMU, StreamScheduler


class _Reference:
    """The scheduler without the early return: every stream looked at on every call."""

    def __init__(self):
        self.intervals = dict(DEFAULT_INTERVALS_S)
        self._next = {}

    def due(self, now_s):
        out = []
        for mid, iv in self.intervals.items():
            if iv is None:
                continue
            t = self._next.get(mid)
            if t is None or now_s >= t:
                out.append(mid)
                self._next[mid] = now_s + iv if t is None or now_s - t > iv else t + iv
        return out

    def set_interval_us(self, mid, us):
        if us == -1:
            self.intervals[mid] = None
        elif us == 0:
            self.intervals[mid] = DEFAULT_INTERVALS_S.get(mid)
        else:
            self.intervals[mid] = max(0.001, us * 1e-6)
        self._next.pop(mid, None)


def test_same_answers_as_looking_at_every_stream():
    rng = random.Random(11)
    fast, ref = StreamScheduler(), _Reference()
    t, seen = 0.0, 0
    for k in range(20000):
        t += rng.choice((0.001, 0.004, 0.004, 0.004, 0.05, 0.3))       # 250 Hz ticks, gaps, a stall
        if rng.random() < 0.01:
            mid = rng.choice((ATTITUDE, HEARTBEAT, HIGHRES_IMU, 12345))
            us = rng.choice((-1, 0, 1000, 5000, 250000, 2e6))
            fast.set_interval_us(mid, us)
            ref.set_interval_us(mid, us)
        got = fast.due(t)
        assert got == ref.due(t), (k, t)
        seen += len(got)
    assert seen > 20000                         # streams were due often (the comparison means something)


def test_a_restarted_stream_is_due_at_once():
    s = StreamScheduler()
    assert HEARTBEAT in s.due(0.0)
    assert s.due(0.001) == []
    s.set_interval_us(HEARTBEAT, 10000)         # 100 Hz from now on: due now, not after the old 1 s
    assert s.due(0.002) == [HEARTBEAT]
    assert s.due(0.011) == []
    assert s.due(0.012) == [HEARTBEAT]
    s.set_interval_us(HEARTBEAT, -1)
    assert HEARTBEAT not in s.due(5.0)
