"""LinkStats (pure): loss from sequence gaps incl. wrap-around, rates per type, TIMESYNC RTT, heartbeat age;
the command state machine and the parameter read (pure, on handed-in times)."""

import math
import struct

import pytest

from famdq_link.link.commands import (ACCEPTED, DONE, PENDING, REFUSED, SUPERSEDED, TIMEOUT, CommandSpec,
                                      PendingCommand)
from famdq_link.link.link_stats import LinkStats
from famdq_link.link.params import ParamRead, decode_param_value


def feed(stats, seqs, t0=0.0, dt=0.01, mtype="ATTITUDE", src=(1, 1)):
    for k, seq in enumerate(seqs):
        stats.on_message(t0 + k * dt, mtype, src[0], src[1], seq)


def test_no_loss_for_consecutive_seq_across_wrap():
    s = LinkStats()
    feed(s, [(250 + k) % 256 for k in range(20)])
    assert (s.received, s.lost, s.loss_fraction) == (20, 0, 0.0)


def test_gaps_count_lost_frames_including_wrap():
    s = LinkStats()
    # 253, 254, [255, 0 lost], 1, 2, [3..6 lost], 7
    feed(s, [253, 254, 1, 2, 7])
    assert s.lost == 2 + 4
    assert s.loss_fraction == pytest.approx(6 / (6 + 5))


def test_duplicate_is_not_255_losses_and_streams_are_separate():
    s = LinkStats()
    feed(s, [10, 11, 11, 12])
    assert (s.lost, s.duplicates) == (0, 1)
    feed(s, [0, 5], src=(1, 2))          # another component has its own sequence
    assert s.lost == 4


def test_rates_per_type_over_windows():
    s = LinkStats(rate_window_s=1.0)
    # 50 Hz ATTITUDE and 1 Hz HEARTBEAT for 3 s
    seq = 0
    for k in range(150):
        t = k * 0.02
        s.on_message(t, "ATTITUDE", 1, 1, seq % 256)
        seq += 1
        if k % 50 == 0:
            s.on_message(t, "HEARTBEAT", 1, 1, seq % 256)
            seq += 1
    snap = s.snapshot(3.0)
    assert snap.rates_hz["ATTITUDE"] == pytest.approx(50.0, rel=0.05)
    assert snap.rates_hz["HEARTBEAT"] == pytest.approx(1.0, rel=0.05)
    # silence: the next window reads zero, not the stale 50 Hz
    assert s.snapshot(5.0).rates_hz["ATTITUDE"] == 0.0


def test_rtt_statistics():
    s = LinkStats()
    assert math.isnan(s.snapshot(0.0).rtt_s)
    for rtt in (0.010, 0.020, 0.004):
        s.on_rtt(rtt)
    s.on_rtt(math.nan)
    s.on_rtt(-1.0)
    snap = s.snapshot(1.0)
    assert (snap.rtt_s, snap.rtt_min_s, snap.rtt_max_s) == (0.004, 0.004, 0.020)
    # EWMA with alpha 0.2: 0.010 → 0.012 → 0.0104
    assert snap.rtt_mean_s == pytest.approx(0.0104)
    assert snap.counters["rtt_invalid"] == 2


def test_heartbeat_age():
    s = LinkStats()
    assert s.since_heartbeat_s(5.0) == math.inf
    s.on_heartbeat(2.0)
    assert s.since_heartbeat_s(3.5) == pytest.approx(1.5)


# ---- command state machine -------------------------------------------------------------------

def spec(confirm=None, **kw):
    return CommandSpec("arm", 400, (1, 0, 0, 0, 0, 0, 0), confirm=confirm, **kw)


def test_command_retries_then_times_out():
    p = PendingCommand(spec(), 0.0)
    sends = [(t, p.due(t)) for t in (0.0, 0.1, 0.5, 0.9, 1.0, 1.4, 1.5)]
    assert [(t, c) for t, c in sends if c is not None] == [(0.0, 0), (0.5, 1), (1.0, 2)]
    assert p.result.status == TIMEOUT and p.result.tries == 3
    assert "no COMMAND_ACK after 3 tries" in p.result.reason


def test_ack_then_heartbeat_confirmation():
    state = {"armed": False}
    p = PendingCommand(spec(confirm=lambda: state["armed"]), 0.0)
    assert p.due(0.0) == 0
    p.on_ack(0.05, 0)
    assert p.result.status == ACCEPTED
    assert p.due(0.6) is None                         # accepted: no resend while waiting for the heartbeat
    state["armed"] = True
    p.due(0.9)
    assert p.result.status == DONE and p.result.ok and p.result.tries == 1


def test_accepted_but_not_in_effect_is_resent_then_times_out():
    p = PendingCommand(spec(confirm=lambda: False, confirm_timeout_s=1.5), 0.0)
    assert p.due(0.0) == 0
    p.on_ack(0.1, 0)
    assert p.due(1.5) is None and p.result.status == ACCEPTED
    assert p.due(1.6) == 1                            # a stale ACK? send again
    p.on_ack(1.7, 0)
    assert p.due(3.3) == 2
    p.on_ack(3.4, 0)
    assert p.due(4.8) is None
    p.due(4.9)
    assert p.result.status == TIMEOUT and "did not confirm" in p.result.reason and p.result.tries == 3


def test_heartbeat_confirmation_needs_a_send_first():
    p = PendingCommand(spec(confirm=lambda: True), 0.0)
    assert p.due(0.0) == 0                            # sent even though the state already looks right
    p.due(0.01)
    assert p.result.ok


def test_lost_acks_but_heartbeat_confirms():
    state = {"armed": False}
    p = PendingCommand(spec(confirm=lambda: state["armed"]), 0.0)
    p.due(0.0)
    state["armed"] = True
    p.due(0.2)
    assert p.result.status == DONE and "no ACK" in p.result.reason


def test_refusal_reason_has_result_name_and_texts_even_late():
    p = PendingCommand(spec(), 0.0)
    p.due(0.0)
    p.on_statustext(0.01, "Arming denied: throttle not low")
    p.on_ack(0.02, 2)
    assert p.result.status == REFUSED
    assert p.result.reason == "DENIED: Arming denied: throttle not low"
    p.on_statustext(0.1, "second reason")
    assert p.result.reason.endswith("; second reason")
    p.on_statustext(1.0, "unrelated later text")
    assert "unrelated" not in p.result.reason


def test_in_progress_keeps_alive_and_supersede():
    p = PendingCommand(spec(), 0.0)
    p.due(0.0)
    p.on_ack(0.4, 5)                                   # IN_PROGRESS restarts the retry timer
    assert p.due(0.6) is None and p.result.status == PENDING
    assert p.due(0.9) == 1
    p.supersede(1.0)
    assert p.result.status == SUPERSEDED and p.result.done


# ---- parameter reads ---------------------------------------------------------------------------

def test_decode_int32_bytewise_and_float():
    as_float = struct.unpack("<f", struct.pack("<i", 21196))[0]
    assert decode_param_value(as_float, 6) == 21196
    assert decode_param_value(0.06, 9) == pytest.approx(0.06)
    neg = struct.unpack("<f", struct.pack("<i", -3))[0]
    assert decode_param_value(neg, 6) == -3


def test_param_read_retries_and_missing():
    r = ParamRead(["A", "B"], 0.0, max_tries=2, retry_s=0.5)
    assert r.due(0.0) == ["A", "B"]
    r.on_value(0.1, "A", 1.5, 9)
    assert r.due(0.5) == ["B"]
    assert r.due(1.0) == [] and r.done and r.missing == ["B"] and not r.ok
    assert r.values == {"A": 1.5}


def test_param_name_validation():
    with pytest.raises(ValueError, match="1–16 ASCII"):
        ParamRead(["X" * 17], 0.0)


# ---- STATUSTEXT chunks -------------------------------------------------------------------------

def test_statustext_chunks_reassemble_and_expire():
    from famdq_link.link.module_state import StatusTextAssembler
    a = StatusTextAssembler()
    assert a.add(0.0, 2, "whole", 0) == [(0.0, 2, "whole")]
    assert a.add(1.0, 2, "x" * 50, 7) == []
    assert a.add(1.01, 2, "tail", 7) == [(1.0, 2, "x" * 50 + "tail")]
    assert a.add(2.0, 3, "y" * 50, 8) == []
    # a new id flushes the unfinished one (its tail was lost) and starts over
    assert a.add(2.1, 3, "z" * 50, 9) == [(2.0, 3, "y" * 50)]
    assert a.expire(2.5) == [] and a.expire(2.61) == [(2.1, 3, "z" * 50)]
