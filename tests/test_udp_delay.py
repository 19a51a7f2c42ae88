"""famdq_sitl.udp_delay: the link emulation inside a UDP endpoint (real loopback sockets, bounded waits).

Times are judged on a SimClock where they can be (exact closed forms: due = t + latency + u·jitter with the
direction's seeded draws), on the WallClock for the kernel-stamped arrivals (generous bounds)."""

import errno
import os
import random
import select
import socket
import time

import pytest

os.environ["MAVLINK20"] = "1"

from famdq_link.clock import SimClock, WallClock  # noqa: E402
from famdq_sitl.linkemu import LinkSpec  # noqa: E402
from famdq_sitl.udp_delay import DelayLineSocket, emulate_link  # noqa: E402


@pytest.fixture
def pair():
    """(wrapped socket's raw socket, peer socket); both closed after the test."""
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for s in (a, b):
        s.bind(("127.0.0.1", 0))
    a.setblocking(False)
    b.settimeout(2.0)
    yield a, b
    a.close()
    b.close()


def _recv_all(sock, n, timeout_s=2.0):
    out = []
    deadline = time.monotonic() + timeout_s
    sock.settimeout(0.05)
    while len(out) < n and time.monotonic() < deadline:
        try:
            out.append(sock.recvfrom(65535)[0])
        except socket.timeout:
            pass
    return out


def _wait_readable(sock, timeout_s=2.0):
    r, _, _ = select.select([sock], [], [], timeout_s)
    assert r, "datagram never arrived"


def test_outgoing_leaves_at_latency_plus_seeded_jitter(pair):
    a, b = pair
    clock = SimClock(10.0)
    spec = LinkSpec(latency_s=0.010, jitter_s=0.004)
    line = DelayLineSocket(a, spec, clock=clock, seed=5)
    rng = random.Random(2 * 5)                        # the up direction's draws: (loss, jitter) per datagram
    expected, last = [], -1.0
    for k in range(20):
        clock.set(10.0 + 0.002 * k)
        line.sendto(bytes([k]), b.getsockname())
        rng.random()
        due = max(clock.now_s() + 0.010 + rng.random() * 0.004, last)   # FIFO: never before the one before
        last = due
        expected.append(due)
    assert line.next_due_s() == pytest.approx(expected[0], abs=1e-12)
    for k, due in enumerate(expected):
        assert 0.010 <= due - (10.0 + 0.002 * k) <= 0.014 + 0.002 * k     # latency ± jitter (FIFO can hold)
    assert len(set(expected)) < len(expected)          # the FIFO held some (the seed's draws): ties covered
    for due in sorted(set(expected)):
        line.poll(due - 1e-6)
        assert line.counters()["up"]["delivered"] == sum(e <= due - 1e-6 for e in expected)   # not a µs early
        nxt = line.poll(due)
        assert line.counters()["up"]["delivered"] == sum(e <= due for e in expected)
        later = [e for e in expected if e > due]
        assert nxt == (later[0] if later else float("inf"))
    assert _recv_all(b, 20) == [bytes([k]) for k in range(20)]


def test_loss_at_the_configured_rate_with_the_seeded_draws(pair):
    a, b = pair
    clock = SimClock()
    n, loss = 2000, 0.2
    line = DelayLineSocket(a, LinkSpec(latency_s=0.0, loss=loss), clock=clock, seed=11)
    rng = random.Random(22)
    expected = 0
    for _ in range(n):
        expected += rng.random() >= loss
        rng.random()
    far = ("127.0.0.1", 9)                            # nothing listens: sendto still succeeds on loopback
    for k in range(n):
        clock.set(k * 0.001)
        line.sendto(b"x", far)
        line.poll()
    c = line.counters()["up"]
    assert c["sent"] == n and c["dropped_loss"] == n - expected
    assert c["delivered"] + line.send_errors == expected
    sd = (n * loss * (1 - loss)) ** 0.5                 # binomial: within 4 sd of n·(1 - loss)
    assert abs(expected - n * (1 - loss)) < 4 * sd


def test_outage_drops_everything_inside_the_window_both_ways(pair):
    a, b = pair
    clock = SimClock()
    spec = LinkSpec(latency_s=0.001, outages=((1.0, 2.0), (11.0, 12.0)))
    line = DelayLineSocket(a, spec, clock=clock, seed=0)
    sent_times = [0.5, 0.999, 1.0, 1.5, 1.999, 2.0, 2.5]
    for t in sent_times:
        clock.set(t)
        line.sendto(f"{t}".encode(), b.getsockname())
        line.poll(t + 0.0011)
    assert _recv_all(b, 4) == [b"0.5", b"0.999", b"2.0", b"2.5"]
    assert line.counters()["up"]["dropped_outage"] == 3
    for t in (11.2, 13.0):                            # incoming: judged when it is read (no kernel stamps here)
        clock.set(t)
        b.sendto(b"in", a.getsockname())
        _wait_readable(a)
        with pytest.raises(BlockingIOError):
            line.recvfrom(100)
        clock.set(t + 0.002)
        if t < 12.0:
            with pytest.raises(BlockingIOError):
                line.recvfrom(100)
        else:
            assert line.recvfrom(100) == (b"in", b.getsockname())
    assert line.counters()["down"]["dropped_outage"] == 1 and line.counters()["down"]["delivered"] == 1


def test_incoming_held_until_due_and_fifo(pair):
    a, b = pair
    clock = SimClock(0.0)
    line = DelayLineSocket(a, LinkSpec(latency_s=0.0), LinkSpec(latency_s=0.050, jitter_s=0.010), clock=clock, seed=3)
    rng = random.Random(7)
    for k in range(3):
        b.sendto(bytes([k]), a.getsockname())
    deadline = time.monotonic() + 2.0
    while line.pending_in() < 3 and time.monotonic() < deadline:   # all three in the kernel, then admitted at t=0
        with pytest.raises(BlockingIOError) as err:
            line.recvfrom(100)
        assert err.value.errno == errno.EAGAIN
    dues, last = [], -1.0
    for _ in range(3):
        rng.random()
        last = max(0.050 + rng.random() * 0.010, last)
        dues.append(last)
    got = []
    for due in dues:
        if clock.now_s() < due - 1e-6:                # a tie (held by the FIFO) is due at once
            clock.set(due - 1e-6)
            with pytest.raises(BlockingIOError):
                line.recvfrom(100)
            clock.set(due)
        got.append(line.recvfrom(100)[0])
    assert got == [b"\x00", b"\x01", b"\x02"]


def test_kernel_stamp_delays_from_arrival_not_from_a_late_read(pair):
    a, b = pair
    clock = WallClock()
    line = DelayLineSocket(a, LinkSpec(latency_s=0.0), LinkSpec(latency_s=0.2), clock=clock)
    time.sleep(0.2)          # Linux enables receive stamping with deferred work: give it its moment
    t_sent = clock.now_s()
    b.sendto(b"late", a.getsockname())
    time.sleep(0.1)                                   # the FC reads late (its next tick)
    with pytest.raises(BlockingIOError):
        line.recvfrom(100)                            # read, stamped at arrival, not due yet
    while clock.now_s() < t_sent + 0.2 - 0.01:
        time.sleep(0.01)
    deadline = time.monotonic() + 2.0
    data = None
    while data is None and time.monotonic() < deadline:
        try:
            data = line.recvfrom(100)[0]
        except BlockingIOError:
            time.sleep(0.002)
    t_out = clock.now_s()
    assert data == b"late"
    assert t_out - t_sent < 0.2 + 0.08                # from the arrival: a read-time stamp would give ≥ 0.3


def test_emulate_link_on_a_pymavlink_udpout_both_ways():
    """The socket of a real pymavlink connection: a HEARTBEAT out after the latency, a reply in after its own."""
    from famdq_link.mavlink import open_connection
    peer = open_connection("udpin:127.0.0.1:0", source_system=255)
    port = peer.port.getsockname()[1]
    fc = open_connection(f"udpout:127.0.0.1:{port}", source_system=1)
    clock = SimClock(0.0)
    try:
        line = emulate_link(fc, LinkSpec(latency_s=0.02), LinkSpec(latency_s=0.03), clock=clock, seed=1)
        assert fc.port is line
        fc.mav.heartbeat_send(2, 12, 0, 0, 0)
        assert line.poll(0.019) == pytest.approx(0.02)
        assert peer.recv_msg() is None
        clock.set(0.02)
        line.poll()
        deadline = time.monotonic() + 2.0
        msg = None
        while msg is None and time.monotonic() < deadline:
            msg = peer.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1)
        assert msg is not None and msg.get_srcSystem() == 1
        peer.mav.heartbeat_send(6, 8, 0, 0, 0)        # answers the FC's own address (no relay in between)
        _wait_readable(line._sock)
        clock.set(0.5)
        assert fc.recv_msg() is None                  # read at 0.5: due at 0.53
        clock.set(0.53)
        got = fc.recv_match(type="HEARTBEAT", blocking=False)
        assert got is not None and got.get_srcSystem() == 255
    finally:
        fc.close()
        peer.close()
    with pytest.raises(ValueError):
        emulate_link(object(), LinkSpec())


def test_emulate_link_on_a_udpin_learns_the_sender_and_answers_it_delayed():
    """udpin (the FC listens): a datagram let through registers its sender as mavudp does, and the reply
    goes to that sender after the outgoing latency; an empty read is b"" with no error."""
    from famdq_link.mavlink import local_port, open_connection
    fc = open_connection("udpin:127.0.0.1:0", source_system=1)
    peer = open_connection(f"udpout:127.0.0.1:{local_port(fc)}", source_system=255)
    clock = SimClock(1.0)
    try:
        line = emulate_link(fc, LinkSpec(latency_s=0.05), LinkSpec(latency_s=0.02), clock=clock, seed=2)
        assert fc.recv() == b"" and not fc.clients
        peer.mav.heartbeat_send(6, 8, 0, 0, 0)
        _wait_readable(line._sock)
        assert fc.recv_msg() is None and not fc.clients     # taken in at 1.0, due at 1.02
        clock.set(1.02)
        msg = fc.recv_match(type="HEARTBEAT", blocking=False)
        assert msg is not None and msg.get_srcSystem() == 255
        assert len(fc.clients) == 1 and line.counters()["down"]["delivered"] == 1
        fc.mav.heartbeat_send(2, 12, 0, 0, 0)                # to the client just learnt, held 50 ms
        assert line.poll(1.069) == pytest.approx(1.07)
        line.poll(1.07)
        got = None
        deadline = time.monotonic() + 2.0
        while got is None and time.monotonic() < deadline:
            got = peer.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1)
        assert got is not None and got.get_srcSystem() == 1
    finally:
        fc.close()
        peer.close()


def test_mavfile_reads_leave_the_kernel_queue_until_something_there_can_be_due(pair):
    """With kernel stamps, a read sooner than latency_s after a drain leaves what the kernel holds (it arrived
    after that drain, so it is not due yet): no syscall then, and the datagram is still timed from its arrival."""
    from famdq_link.mavlink import open_connection
    fc = open_connection("udpin:127.0.0.1:0", source_system=1)
    clock = WallClock()
    try:
        line = emulate_link(fc, LinkSpec(latency_s=0.0), LinkSpec(latency_s=0.15), clock=clock)
        _, b = pair
        time.sleep(0.2)                               # receive stamping's deferred start (see the test above)
        addr = ("127.0.0.1", line.getsockname()[1])
        b.sendto(b"A", addr)
        _wait_readable(line._sock)
        assert fc.recv() == b"" and line.pending_in() == 1          # drained: A due 0.15 s after its arrival
        t_b = clock.now_s()
        b.sendto(b"B", addr)
        _wait_readable(line._sock)
        assert fc.recv() == b"" and line.pending_in() == 1          # B left in the kernel
        while clock.now_s() < t_b + 0.15 + 0.02:
            time.sleep(0.01)
        assert fc.recv() == b"A"
        assert fc.recv() == b"B"                                    # drained now, due from its arrival: out at once
        assert fc.recv() == b"" and line.counters()["down"]["delivered"] == 2
    finally:
        fc.close()
