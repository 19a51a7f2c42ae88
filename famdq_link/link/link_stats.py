"""Statistics of one MAVLink link, computed from what the link saw (pure: times are handed in).

Owner: H7a. Used by `famdq_link.link.module_link.ModuleLink` and read by the supervisor and telemetry.

What it measures (issue 4 "link statistics"):
  * message rate per type, Hz — counted over consecutive windows of `rate_window_s` on the caller's clock;
  * loss from sequence-number gaps — per sending (system, component), MAVLink's 8-bit `seq` must step by one;
    a gap of g means g frames were lost on the way (or dropped by the parser as corrupt);
  * round trip time from TIMESYNC replies, s (last, minimum, maximum, exponential mean);
  * time since the last heartbeat of the target, s;
  * counters of everything refused: bad frames, foreign system ids, non-finite telemetry, signing rejections.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass
class LinkStatsSnapshot:
    """A copy of the statistics at time `t_s` (for telemetry and reports; plain numbers only)."""
    t_s: float
    received: int                         # frames from the target accepted by the parser
    lost: int                             # frames missing from the sequence numbers
    loss_fraction: float                  # lost / (received + lost), 0 when nothing arrived
    rates_hz: dict[str, float]            # message type → rate over the last full window
    rtt_s: float                          # last TIMESYNC round trip, NaN before the first
    rtt_mean_s: float                     # exponential mean of the round trip, NaN before the first
    rtt_min_s: float
    rtt_max_s: float
    since_heartbeat_s: float              # inf before the first heartbeat
    counters: dict[str, int] = field(default_factory=dict)


class LinkStats:
    """Accumulates per-link statistics. Every method takes the caller's time `t_s` (s, any monotonic clock)."""

    RTT_EWMA_ALPHA = 0.2                  # chosen: smooths a few samples, still follows a change within ~5 replies

    def __init__(self, rate_window_s: float = 1.0):
        if not rate_window_s > 0:
            raise ValueError(f"rate_window_s must be > 0, got {rate_window_s!r}")
        self.rate_window_s = float(rate_window_s)
        self.received = 0
        self.lost = 0
        self.duplicates = 0
        self._last_seq: dict[tuple[int, int], int] = {}
        self._window_start_s: float | None = None
        self._window_counts: dict[str, int] = {}
        self.rates_hz: dict[str, float] = {}
        self.rtt_s = math.nan
        self.rtt_mean_s = math.nan
        self.rtt_min_s = math.inf
        self.rtt_max_s = 0.0
        self.rtt_samples = 0
        self.last_heartbeat_s: float | None = None
        self.counters: dict[str, int] = {}

    # ---- inputs -------------------------------------------------------------------------

    def count(self, name: str, n: int = 1) -> None:
        """Add n to a named counter (e.g. 'foreign', 'nonfinite', 'bad_frame')."""
        self.counters[name] = self.counters.get(name, 0) + n

    def on_message(self, t_s: float, msg_type: str, src_system: int, src_component: int, seq: int) -> int:
        """Record one accepted frame from the target; returns the number of frames lost just before it."""
        self.received += 1
        start = self._window_start_s
        if start is None or t_s - start >= self.rate_window_s:     # = _tick_rates' own test (hot: every frame)
            self._tick_rates(t_s)
        self._window_counts[msg_type] = self._window_counts.get(msg_type, 0) + 1
        key = (src_system, src_component)
        last = self._last_seq.get(key)
        self._last_seq[key] = seq
        if last is None:
            return 0
        gap = (seq - last - 1) & 0xFF
        if gap == 0xFF:                   # the same seq again: a duplicate, not 255 losses
            self.duplicates += 1
            return 0
        self.lost += gap
        return gap

    def on_rtt(self, rtt_s: float) -> None:
        """Record one TIMESYNC round trip, s (non-finite or negative samples are counted and ignored)."""
        if not (math.isfinite(rtt_s) and rtt_s >= 0.0):
            self.count("rtt_invalid")
            return
        self.rtt_s = rtt_s
        self.rtt_samples += 1
        self.rtt_min_s = min(self.rtt_min_s, rtt_s)
        self.rtt_max_s = max(self.rtt_max_s, rtt_s)
        if math.isnan(self.rtt_mean_s):
            self.rtt_mean_s = rtt_s
        else:
            self.rtt_mean_s += self.RTT_EWMA_ALPHA * (rtt_s - self.rtt_mean_s)

    def on_heartbeat(self, t_s: float) -> None:
        self.last_heartbeat_s = t_s

    # ---- outputs ------------------------------------------------------------------------

    def since_heartbeat_s(self, t_s: float) -> float:
        """Seconds since the target's last heartbeat (inf if none yet)."""
        return math.inf if self.last_heartbeat_s is None else max(0.0, t_s - self.last_heartbeat_s)

    @property
    def loss_fraction(self) -> float:
        total = self.received + self.lost
        return self.lost / total if total else 0.0

    def snapshot(self, t_s: float) -> LinkStatsSnapshot:
        self._tick_rates(t_s)
        return LinkStatsSnapshot(
            t_s=t_s, received=self.received, lost=self.lost, loss_fraction=self.loss_fraction,
            rates_hz=dict(self.rates_hz), rtt_s=self.rtt_s, rtt_mean_s=self.rtt_mean_s,
            rtt_min_s=self.rtt_min_s if self.rtt_samples else math.nan,
            rtt_max_s=self.rtt_max_s if self.rtt_samples else math.nan,
            since_heartbeat_s=self.since_heartbeat_s(t_s), counters=dict(self.counters))

    def _tick_rates(self, t_s: float) -> None:
        # Close the current window once it is full. After a silence longer than the window the
        # rates are taken over the whole span, so a dead link reads as a low rate, not a stale one.
        if self._window_start_s is None:
            self._window_start_s = t_s
            return
        elapsed = t_s - self._window_start_s
        if elapsed < self.rate_window_s:
            return
        names = set(self.rates_hz) | set(self._window_counts)
        self.rates_hz = {name: self._window_counts.get(name, 0) / elapsed for name in names}
        self._window_counts = {}
        self._window_start_s = t_s
