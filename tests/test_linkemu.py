"""Link emulation: exact latency on a SimClock, binomial loss, outages, seeds, FIFO jitter, UDP proxy."""

from __future__ import annotations

import math
import os
import time

os.environ["MAVLINK20"] = "1"

import pytest

from famdq_link.clock import SimClock
from famdq_link.mavlink import local_port, open_connection
from famdq_sitl.linkemu import LinkSpec, MemoryLink, UdpLinkProxy


def mav_pair(clock, spec_ab=None, spec_ba=None, seed=0):
    link = MemoryLink(clock, spec_ab, spec_ba, seed=seed)
    gcs = open_connection(link.end_a, source_system=255, source_component=190)
    fc = open_connection(link.end_b, source_system=1)
    return link, gcs, fc


def drain(m, type_=None):
    out = []
    for _ in range(100_000):  # bounded
        msg = m.recv_match(type=type_, blocking=False)
        if msg is None:
            return out
        out.append(msg)
    raise AssertionError("drain did not terminate")


def send_ff(m, t_ms):
    m.mav.famdq_module_ff_send(t_ms, 1, 1, 0.0, [0.0, 1.0, 0.0], [0.0, 0.0, -1.0])


def test_message_arrives_exactly_after_latency_not_before():
    clock = SimClock(1.25)
    link, gcs, fc = mav_pair(clock, LinkSpec(latency_s=0.010), LinkSpec(latency_s=0.030))
    send_ff(gcs, 1250)
    due_s = 1.25 + 0.010
    assert link.end_b.next_delivery_s() == due_s
    clock.set(math.nextafter(due_s, 0.0))
    assert drain(fc) == []
    clock.set(due_s)
    (msg,) = drain(fc, "FAMDQ_MODULE_FF")
    assert msg.time_boot_ms == 1250 and msg.get_srcSystem() == 255
    # The other direction has its own latency.
    fc.mav.heartbeat_send(2, 12, 0, 0, 3)
    clock.advance(0.029)
    assert drain(gcs) == []
    clock.advance(0.002)
    assert [m.get_type() for m in drain(gcs)] == ["HEARTBEAT"]
    assert link.counters()["ab"]["delivered"] == 1 and link.counters()["ba"]["delivered"] == 1


def test_loss_rate_within_binomial_bounds():
    clock = SimClock()
    n, p = 4000, 0.2
    link, gcs, fc = mav_pair(clock, LinkSpec(latency_s=0.0, loss=p), seed=7)
    for i in range(n):
        send_ff(gcs, i)
        clock.advance(0.001)
    received = drain(fc, "FAMDQ_MODULE_FF")
    c = link.counters()["ab"]
    sd = math.sqrt(n * p * (1 - p))
    assert abs(c["dropped_loss"] - n * p) < 5 * sd  # ±5σ: fails about once in 1.7 million seeds
    assert c["sent"] == n and c["delivered"] == len(received) == n - c["dropped_loss"]
    assert c["bytes_delivered"] == sum(len(m.get_msgbuf()) for m in received)
    # The receiver's sequence-gap count sees exactly the drops after its first packet.
    first = received[0].time_boot_ms
    assert fc.mav_loss == c["dropped_loss"] - first


def test_outage_window_drops_everything_inside():
    clock = SimClock()
    link, gcs, fc = mav_pair(clock, LinkSpec(latency_s=0.005, outages=[(1.0, 2.0)]))
    for i in range(300):  # one packet every 10 ms for 3 s
        send_ff(gcs, i * 10)
        clock.advance(0.010)
    clock.advance(0.1)
    stamps = [m.time_boot_ms for m in drain(fc, "FAMDQ_MODULE_FF")]
    assert not [t for t in stamps if 1000 <= t < 2000]
    assert len(stamps) == 200 and stamps == sorted(stamps)
    assert link.counters()["ab"]["dropped_outage"] == 100


def delivery_record(seed, spec):
    clock = SimClock()
    link = MemoryLink(clock, spec, seed=seed)
    record = []
    for i in range(500):
        link.end_a.write(i.to_bytes(2, "little"))
        clock.advance(0.002)
        data = link.end_b.read()
        record.append((round(clock.now_s(), 9), data))
    return record


def test_same_seed_same_run_other_seed_other_run():
    spec = LinkSpec(latency_s=0.004, jitter_s=0.006, loss=0.1)
    assert delivery_record(3, spec) == delivery_record(3, spec)
    assert delivery_record(3, spec) != delivery_record(4, spec)


def test_jitter_bounded_and_never_reorders():
    clock = SimClock()
    latency, jitter = 0.010, 0.008
    link = MemoryLink(clock, LinkSpec(latency_s=latency, jitter_s=jitter), seed=1)
    delays, order = [], []
    sent_at = {}
    for i in range(400):
        sent_at[i] = clock.now_s()
        link.end_a.write(i.to_bytes(2, "little"))
        clock.advance(0.0005)
        for k in range(0, len(data := link.end_b.read()), 2):
            j = int.from_bytes(data[k : k + 2], "little")
            order.append(j)
            delays.append(clock.now_s() - sent_at[j])
    assert order == sorted(order) and len(order) > 300
    assert min(delays) >= latency - 1e-12
    # Read granularity is 0.5 ms; FIFO can hold a packet behind a later-jittered one by ≤ jitter.
    assert max(delays) <= latency + jitter + 0.0005 + 1e-9
    spread = max(delays) - min(delays)
    assert spread > jitter / 2  # the jitter is really there


def test_endpoint_closed_and_counters():
    clock = SimClock()
    link = MemoryLink(clock, LinkSpec(latency_s=0.0))
    link.end_a.write(b"abc")
    link.end_b.close()
    assert link.end_b.read() == b""
    with pytest.raises(OSError, match="closed"):
        link.end_b.write(b"x")
    assert link.counters()["ab"]["sent"] == 1


@pytest.mark.parametrize(
    "kwargs, text",
    [
        ({"latency_s": -0.001}, "latency_s"),
        ({"jitter_s": float("nan")}, "jitter_s"),
        ({"loss": 1.5}, "loss"),
        ({"outages": [(2.0, 1.0)]}, "outages[0]"),
        ({"outages": [(1.0,)]}, "outages[0]"),
    ],
)
def test_bad_specs(kwargs, text):
    with pytest.raises(ValueError, match=text.replace("[", r"\[").replace("]", r"\]")):
        LinkSpec(**kwargs)


def recv(m, type_, timeout_s=3.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = m.recv_match(type=type_, blocking=True, timeout=0.1)
        if msg is not None:
            return msg
    return None


def test_udp_proxy_delays_real_packets_both_ways():
    latency = 0.080
    fly = open_connection("udpin:127.0.0.1:0", source_system=255)
    proxy = UdpLinkProxy(("127.0.0.1", 0), ("127.0.0.1", local_port(fly)), LinkSpec(latency_s=latency))
    sitl = None
    try:
        proxy.start()
        sitl = open_connection(f"udpout:127.0.0.1:{proxy.listen_address[1]}", source_system=1)
        t0 = time.monotonic()
        sitl.mav.heartbeat_send(2, 12, 0, 0, 3)
        assert recv(fly, "HEARTBEAT") is not None
        up_s = time.monotonic() - t0
        t1 = time.monotonic()
        fly.mav.famdq_module_ff_send(1, 1, 1, 0.2, [0, 1, 0], [0, 0, -1])
        back = recv(sitl, "FAMDQ_MODULE_FF")
        down_s = time.monotonic() - t1
        assert back is not None and abs(back.tau_ff_nm - 0.2) < 1e-7
        # Loose bounds: never early; late by at most a loaded machine's scheduling.
        assert latency * 0.95 <= up_s < latency + 1.0
        assert latency * 0.95 <= down_s < latency + 1.0
        deadline = time.monotonic() + 2.0  # the relay thread counts just after its sendto returns
        while proxy.counters()["down"]["delivered"] < 1 and time.monotonic() < deadline:
            time.sleep(0.005)
        c = proxy.counters()
        assert c["up"]["delivered"] == 1 and c["down"]["delivered"] == 1
    finally:
        proxy.close()
        fly.close()
        if sitl is not None:
            sitl.close()


def test_udp_proxy_applies_loss():
    fly = open_connection("udpin:127.0.0.1:0", source_system=255)
    with UdpLinkProxy("127.0.0.1:0", f"127.0.0.1:{local_port(fly)}", LinkSpec(latency_s=0.0, loss=1.0)) as proxy:
        sitl = open_connection(f"udpout:127.0.0.1:{proxy.listen_address[1]}", source_system=1)
        try:
            for _ in range(20):
                sitl.mav.heartbeat_send(2, 12, 0, 0, 3)
            deadline = time.monotonic() + 5.0
            while proxy.counters()["up"]["dropped_loss"] < 20 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert proxy.counters()["up"]["dropped_loss"] == proxy.counters()["up"]["sent"] == 20
            assert fly.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2) is None
        finally:
            sitl.close()
            fly.close()


def test_udp_proxy_bad_address():
    with pytest.raises(ValueError, match="forward"):
        UdpLinkProxy(("127.0.0.1", 0), "nowhere", LinkSpec())


def test_garbage_and_truncated_frames_do_not_hide_valid_ones():
    import random

    clock = SimClock()
    link, gcs, fc = mav_pair(clock, LinkSpec(latency_s=0.0))
    rng = random.Random(5)
    frame = gcs.mav.famdq_module_ff_encode(3, 1, 1, 0.5, [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]).pack(gcs.mav)
    link.end_a.write(bytes(rng.randrange(256) for _ in range(300)))  # noise
    link.end_a.write(frame[:20])  # truncated frame
    corrupted = bytearray(frame)
    corrupted[15] ^= 0xFF  # bad CRC
    link.end_a.write(bytes(corrupted))
    for t_ms in range(100, 110):
        send_ff(gcs, t_ms)
    stamps = [m.time_boot_ms for m in drain(fc, "FAMDQ_MODULE_FF")]
    # A bogus header can swallow up to one maximal frame (280 B) of what follows, as in any
    # MAVLink parser; after that the stream resynchronises and nothing invalid gets through.
    assert stamps == list(range(110 - len(stamps), 110)) and len(stamps) >= 10 - 280 // len(frame) - 1


def test_signed_memory_link():
    key = bytes(range(32))
    clock = SimClock()
    link = MemoryLink(clock, LinkSpec(latency_s=0.004))
    gcs = open_connection(link.end_a, source_system=255, signing_key=key)
    fc = open_connection(link.end_b, source_system=1, signing_key=key)
    send_ff(gcs, 5)
    clock.advance(0.004)
    (msg,) = drain(fc, "FAMDQ_MODULE_FF")
    assert msg.get_signed() and msg.time_boot_ms == 5


def test_signed_lock_step_bytes_repeat_with_a_fixed_signing_timestamp():
    def run():
        clock = SimClock()
        link = MemoryLink(clock, LinkSpec(latency_s=0.002, loss=0.3), seed=11)
        tx = open_connection(link.end_a, source_system=255, signing_key=bytes(32), signing_timestamp=10**12)
        received = bytearray()
        for i in range(50):
            send_ff(tx, i)
            clock.advance(0.001)
            received += link.end_b.read()
        return bytes(received)

    first = run()
    assert len(first) > 0 and first == run()


def test_bandwidth_serialises_packets_in_closed_form():
    clock = SimClock()
    latency, bandwidth = 0.005, 80_000.0  # 100 B take 0.01 s on the air
    link = MemoryLink(clock, LinkSpec(latency_s=latency, bandwidth_bps=bandwidth))
    for k in range(5):
        link.end_a.write(bytes([k]) * 100)  # a burst at t = 0
    arrivals = []
    for _ in range(80):  # 1 ms steps to 80 ms
        clock.advance(0.001)
        data = link.end_b.read()
        arrivals += [(round(clock.now_s(), 6), data[i]) for i in range(0, len(data), 100)]
    # The k-th packet (k = 1..5) leaves after k·0.01 s and arrives latency later.
    assert arrivals == [(round(k * 0.010 + latency, 6), k - 1) for k in range(1, 6)]


def test_sender_buffer_overflow_drops_and_counts():
    clock = SimClock()
    link = MemoryLink(clock, LinkSpec(latency_s=0.0, bandwidth_bps=80_000.0, buffer_bytes=250))
    for _ in range(4):
        link.end_a.write(b"x" * 100)  # 100 B, 200 B queued; the third would make 300 > 250
    c = link.counters()["ab"]
    assert c["dropped_overflow"] == 2 and c["sent"] == 4
    clock.advance(0.015)  # one packet on the air for 10 ms is gone, the second half-way: 50 B queued
    link.end_a.write(b"y" * 100)  # 150 B queued
    link.end_a.write(b"z" * 100)  # 250 B: exactly full, still fits
    link.end_a.write(b"w" * 100)  # would be 350 B
    assert link.counters()["ab"]["dropped_overflow"] == 3
    clock.advance(1.0)
    assert link.end_b.read() == b"x" * 200 + b"y" * 100 + b"z" * 100


def test_proxy_command_relays_and_stops_on_interrupt():
    import signal
    import subprocess
    import sys

    fly = open_connection("udpin:127.0.0.1:0", source_system=255)
    proc = subprocess.Popen(
        [sys.executable, "-m", "famdq_sitl.linkemu", "--listen", "127.0.0.1:0", "--forward",
         f"127.0.0.1:{local_port(fly)}", "--latency-s", "0.02"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    sitl = None
    try:
        line = proc.stdout.readline()  # "relaying 127.0.0.1:PORT <-> ..."
        assert line.startswith("relaying 127.0.0.1:"), line + proc.stderr.read()
        port = int(line.split()[1].rsplit(":", 1)[1])
        sitl = open_connection(f"udpout:127.0.0.1:{port}", source_system=1)
        sitl.mav.heartbeat_send(2, 12, 0, 0, 3)
        assert recv(fly, "HEARTBEAT") is not None
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=10)
        assert proc.returncode == 0 and "'delivered': 1" in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)
        fly.close()
        if sitl is not None:
            sitl.close()


def test_proxy_command_bad_arguments():
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "famdq_sitl.linkemu", "--listen", "127.0.0.1:0", "--forward", "bad"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "'bad'" in done.stderr


def test_ready_says_whether_read_would_return_bytes():
    clock = SimClock()
    link = MemoryLink(clock, LinkSpec(latency_s=0.010))
    assert not link.end_b.ready()
    link.end_a.write(b"abc")
    assert not link.end_b.ready()                       # in flight
    clock.advance(0.010)
    assert link.end_b.ready() and not link.end_a.ready()
    assert link.end_b.read(2) == b"ab" and link.end_b.ready() and link.end_b.read() == b"c"
    assert not link.end_b.ready() and link.end_b.read() == b""
    link.end_a.write(b"x")
    clock.advance(0.010)
    link.end_b.close()
    assert not link.end_b.ready()
