"""Link emulation: latency, jitter, loss and outages per direction, in memory or as a UDP relay.

Two ways to use it (ARCHITECTURE.md "Time"):
  * lock-step: `MemoryLink(clock, spec_ab, spec_ba, seed)` gives two byte-transport endpoints;
    delivery is judged by the handed Clock (a SimClock owned by the simulator), so nothing
    here sleeps or reads the wall clock. `open_connection(end_a, source_system=255)` turns an
    endpoint into a pymavlink mavfile (famdq_link.mavlink.transport.TransportMavfile).
  * real time: `UdpLinkProxy(listen, forward, spec)` relays loopback UDP datagrams both ways on
    a thread, applying the same LinkSpec, between any two UDP programs (`python -m famdq_sitl.linkemu`).
    `famdq sitl serve` applies its scenario's links without a relay: famdq_sitl.udp_delay makes each
    module FC's own socket the delay line (same Direction semantics and seeds, no extra hop).

Semantics of a LinkSpec, per packet (one write call / one datagram = one MAVLink frame):
  * a packet sent at clock time t inside an outage window [t_start_s, t_end_s) is dropped;
  * with a bandwidth, it waits behind the bytes queued before it and takes size·8/bandwidth_bps
    on the air (dropped if the sender's buffer_bytes would overflow); call t' the time its last
    bit leaves (t' = t without a bandwidth);
  * otherwise it is dropped with probability `loss` (a lost packet still used the air time);
  * otherwise it is delivered at t' + latency_s + U(0, jitter_s), never earlier than the packet
    sent before it on the same direction: the link is FIFO (like a serial radio), so jitter
    never reorders frames.
Random draws come from one seeded generator per direction, two draws per packet whatever the
outcome, so a run is repeatable for a seed and the draws do not shift when a spec changes.
"""

from __future__ import annotations

import heapq
import math
import random
import select
import socket
import struct
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from famdq_link.clock import Clock, WallClock
from famdq_link.mavlink.transport import TransportMavfile

_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)   # Linux; its SCM_TIMESTAMPNS has the same value
_TIMESPEC = struct.Struct("@qq")                             # struct timespec (tv_sec, tv_nsec), 64-bit

__all__ = ["LinkSpec", "LinkCounters", "Direction", "Endpoint", "MemoryLink", "UdpLinkProxy", "TransportMavfile"]


@dataclass(frozen=True)
class LinkSpec:
    """One direction of a link. latency_s, jitter_s ≥ 0 (s); loss in [0, 1]; outages: list of
    (t_start_s, t_end_s) windows on the link's clock, t_end_s > t_start_s.
    bandwidth_bps: bits per second on the air (0 = unlimited; a UART at 57600 baud 8N1 carries
    46080 bit/s of bytes); buffer_bytes: the sender's queue (0 = unlimited) — a packet that does
    not fit behind the bytes still waiting to go out is dropped (a radio's buffer overflowing)."""

    latency_s: float = 0.010
    jitter_s: float = 0.0
    loss: float = 0.0
    outages: tuple[tuple[float, float], ...] = ()
    bandwidth_bps: float = 0.0
    buffer_bytes: int = 0

    def __post_init__(self):
        for name in ("latency_s", "jitter_s", "bandwidth_bps", "buffer_bytes"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"LinkSpec.{name} must be a finite number ≥ 0, got {value!r}")
        if not (isinstance(self.loss, (int, float)) and 0.0 <= self.loss <= 1.0):
            raise ValueError(f"LinkSpec.loss must be in [0, 1], got {self.loss!r}")
        windows = []
        for i, window in enumerate(self.outages):
            try:
                t0, t1 = (float(v) for v in window)
            except (TypeError, ValueError):
                raise ValueError(f"LinkSpec.outages[{i}] must be a pair (t_start_s, t_end_s), got {window!r}") from None
            if not (math.isfinite(t0) and math.isfinite(t1) and t1 > t0):
                raise ValueError(f"LinkSpec.outages[{i}] needs finite t_end_s > t_start_s, got {window!r}")
            windows.append((t0, t1))
        object.__setattr__(self, "outages", tuple(windows))

    def in_outage(self, t_s: float) -> bool:
        return any(t0 <= t_s < t1 for t0, t1 in self.outages)


@dataclass
class LinkCounters:
    """Per-direction counts since the link was made."""

    sent: int = 0
    delivered: int = 0
    dropped_loss: int = 0
    dropped_outage: int = 0
    dropped_overflow: int = 0
    bytes_sent: int = 0
    bytes_delivered: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class Direction:
    """The pure timing/loss decision of one direction (no I/O): `admit(t_s, size)` returns the
    delivery time of a packet sent at t_s, or None if it is dropped; it updates the counters."""

    spec: LinkSpec
    seed: int
    counters: LinkCounters = field(default_factory=LinkCounters)

    def __post_init__(self):
        self._rng = random.Random(self.seed)
        self._last_delivery_s = -math.inf
        self._tx_free_s = -math.inf  # when the sender's queue will have drained (bandwidth model)
        spec = self.spec
        # Same draws and the same arithmetic either way; the plain case only skips the checks that cannot apply.
        self._plain = not spec.outages and spec.bandwidth_bps <= 0 and spec.buffer_bytes <= 0 and spec.loss <= 0.0

    def backlog_bytes(self, t_s: float) -> float:
        """Bytes queued at the sender and not yet on the air at t_s (0 without a bandwidth)."""
        if self.spec.bandwidth_bps <= 0:
            return 0.0
        return max(self._tx_free_s - t_s, 0.0) * self.spec.bandwidth_bps / 8.0

    def admit(self, t_s: float, size: int) -> float | None:
        rng = self._rng
        loss_draw, jitter_draw = rng.random(), rng.random()
        c = self.counters
        c.sent += 1
        c.bytes_sent += size
        spec = self.spec
        if self._plain:             # no outages, bandwidth, buffer or loss (the common lock-step link)
            deliver_s = t_s + spec.latency_s + jitter_draw * spec.jitter_s
            if deliver_s < self._last_delivery_s:
                deliver_s = self._last_delivery_s
            self._last_delivery_s = deliver_s
            return deliver_s
        if spec.outages and spec.in_outage(t_s):
            c.dropped_outage += 1
            return None
        if spec.buffer_bytes > 0 and self.backlog_bytes(t_s) + size > spec.buffer_bytes + 1e-9:
            c.dropped_overflow += 1
            return None
        on_air_s = t_s
        if spec.bandwidth_bps > 0:  # serialisation: queue behind earlier bytes, then size·8/B on the air
            self._tx_free_s = max(t_s, self._tx_free_s) + size * 8.0 / spec.bandwidth_bps
            on_air_s = self._tx_free_s
        if loss_draw < spec.loss:
            c.dropped_loss += 1
            return None
        deliver_s = max(on_air_s + spec.latency_s + jitter_draw * spec.jitter_s, self._last_delivery_s)
        self._last_delivery_s = deliver_s
        return deliver_s

    def delivered(self, size: int) -> None:
        self.counters.delivered += 1
        self.counters.bytes_delivered += size


class Endpoint:
    """One end of a MemoryLink: a byte transport (write/read/close) for TransportMavfile."""

    def __init__(self, name: str, clock: Clock, outgoing: Direction, lock: threading.Lock):
        self.name = name
        self._clock = clock
        self._out = outgoing
        self._lock = lock
        self._in_flight: deque[tuple[float, bytes]] = deque()  # packets heading TO this endpoint
        self._rx = bytearray()
        self.peer: Endpoint | None = None
        self.closed = False

    @property
    def counters(self) -> LinkCounters:
        """Counters of the direction this endpoint sends on."""
        return self._out.counters

    def write(self, data: bytes) -> int:
        """Send one packet to the peer at the clock's current time; returns len(data)."""
        if self.closed:
            raise OSError(f"link endpoint {self.name} is closed")
        data = bytes(data)
        with self._lock:
            deliver_s = self._out.admit(self._clock.now_s(), len(data))
            peer = self.peer
            if deliver_s is not None and peer is not None and not peer.closed:
                peer._in_flight.append((deliver_s, data))
        return len(data)

    def _collect(self, now: float) -> None:
        q, rx = self._in_flight, self._rx
        c = self.peer._out.counters
        while q and q[0][0] <= now:
            data = q.popleft()[1]
            rx += data
            c.delivered += 1
            c.bytes_delivered += len(data)

    def ready(self) -> bool:
        """True when `read()` would return bytes now (delivered, or due by the clock). Cheap: lets a
        reader skip its parser when nothing has arrived."""
        with self._lock:
            if self.closed:
                return False
            q = self._in_flight
            return bool(self._rx) or (bool(q) and q[0][0] <= self._clock.now_s())

    def read(self, n: int | None = None) -> bytes:
        """Bytes delivered by now (up to n); b"" if none. Never blocks."""
        with self._lock:
            if self.closed:
                return b""
            q = self._in_flight
            if q and q[0][0] <= self._clock.now_s():
                self._collect(self._clock.now_s())
            rx = self._rx
            if not rx:
                return b""
            if n is None or n >= len(rx):
                data = bytes(rx)
                rx.clear()
                return data
            data = bytes(rx[:n])
            del rx[:n]
            return data

    def pending(self) -> int:
        """Packets still in flight towards this endpoint."""
        with self._lock:
            return len(self._in_flight)

    def next_delivery_s(self) -> float | None:
        """Clock time of the next packet due here (lets a simulator skip idle time), or None."""
        with self._lock:
            return self._in_flight[0][0] if self._in_flight else None

    def close(self) -> None:
        with self._lock:
            self.closed = True
            self._in_flight.clear()
            self._rx.clear()


class MemoryLink:
    """A two-ended in-memory link driven by `clock`. Unpack it: `end_a, end_b = MemoryLink(...)`.

    spec_ab: the direction a → b; spec_ba: b → a (default: same as spec_ab). seed: int; the two
    directions use the derived seeds 2·seed and 2·seed + 1.
    """

    def __init__(self, clock: Clock, spec_ab: LinkSpec | None = None, spec_ba: LinkSpec | None = None, seed: int = 0, name: str = "link"):
        spec_ab = spec_ab if spec_ab is not None else LinkSpec()
        spec_ba = spec_ba if spec_ba is not None else spec_ab
        lock = threading.Lock()
        self.ab = Direction(spec_ab, 2 * int(seed))
        self.ba = Direction(spec_ba, 2 * int(seed) + 1)
        self.end_a = Endpoint(f"{name}.a", clock, self.ab, lock)
        self.end_b = Endpoint(f"{name}.b", clock, self.ba, lock)
        self.end_a.peer, self.end_b.peer = self.end_b, self.end_a

    def __iter__(self):
        return iter((self.end_a, self.end_b))

    def counters(self) -> dict[str, dict[str, int]]:
        return {"ab": self.ab.counters.as_dict(), "ba": self.ba.counters.as_dict()}


def _address(value: Any, what: str) -> tuple[str, int]:
    """("127.0.0.1", 14541) from a (host, port) pair or "host:port"."""
    given = value
    if isinstance(value, str):
        host, _, port = value.rpartition(":")
        value = (host, port)
    try:
        host, port = value
        port = int(port)
    except (TypeError, ValueError):
        raise ValueError(f"UdpLinkProxy {what}: expected (host, port) or 'host:port', got {given!r}") from None
    if not host or not 0 <= port <= 65535:
        raise ValueError(f"UdpLinkProxy {what}: bad address {given!r}")
    return host, port


class UdpLinkProxy:
    """A loopback UDP relay applying LinkSpecs in both directions, on its own thread or polled.

    listen: address the proxy binds for the "near" side (port 0 = ephemeral; see
    `listen_address`); datagrams arriving there go to `forward` (the far side, e.g. the
    `udpin` of `famdq fly`) from a second socket of the proxy; the far side's replies to that
    socket go back to the near side's most recent source address. spec: near → far;
    spec_back: far → near (default: spec). clock: WallClock unless given (it is real time).
    Use as a context manager, or start() / close().
    Two ways to run it: start() runs it on a thread of its own (woken by arrivals and deliveries);
    or the owner of a loop calls poll(now) in it and sleeps until the time poll returns (`famdq sitl
    serve` does: one thread instead of three, as each thread wake-up costs ≈ 50 µs of CPU on a VM).
    Arrival times come from the kernel's receive timestamps (SO_TIMESTAMPNS) when the clock is a
    WallClock, so a datagram read late by a polling owner is still delayed from when it arrived (Linux
    enables the stamping with deferred work: in the first moments after the first such socket opens, a
    datagram may carry its read time instead — the old behaviour, never a time in the future).
    """

    def __init__(self, listen: Any, forward: Any, spec: LinkSpec | None = None, spec_back: LinkSpec | None = None,
                 clock: Clock | None = None, seed: int = 0):
        self.forward_address = _address(forward, "forward")
        listen_address = _address(listen, "listen")
        spec = spec if spec is not None else LinkSpec()
        self.clock = clock if clock is not None else WallClock()
        self.up = Direction(spec, 2 * int(seed))
        self.down = Direction(spec_back if spec_back is not None else spec, 2 * int(seed) + 1)
        self._near = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._far = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._near.bind(listen_address)
            self._far.bind((listen_address[0], 0))
        except OSError as exc:
            self._near.close()
            self._far.close()
            raise OSError(f"UdpLinkProxy cannot bind {listen_address[0]}:{listen_address[1]}: {exc}") from exc
        self.listen_address: tuple[str, int] = self._near.getsockname()
        self._kernel_stamps = isinstance(self.clock, WallClock) and sys.platform.startswith("linux")
        for sock in (self._near, self._far):
            sock.setblocking(False)
            if self._kernel_stamps:
                try:
                    sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                except OSError:
                    self._kernel_stamps = False
        # Readiness first: a recv on an empty non-blocking socket raises, ≈ 10 µs a time at 1000+ polls/s.
        self._poller = select.poll()
        for sock in (self._near, self._far):
            self._poller.register(sock, select.POLLIN)
        self._near_peer: tuple[str, int] | None = None
        # (deliver_s, order, data) per direction: up = near → far, down = far → near
        self._queue_up: list[tuple[float, int, bytes]] = []
        self._queue_down: list[tuple[float, int, bytes]] = []
        self._order = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="UdpLinkProxy", daemon=True)
        self.send_errors = 0
        self.unroutable = 0

    def start(self) -> "UdpLinkProxy":
        self._thread.start()
        return self

    def __enter__(self) -> "UdpLinkProxy":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def counters(self) -> dict[str, dict[str, int]]:
        return {"up": self.up.counters.as_dict(), "down": self.down.counters.as_dict()}

    def poll(self, now_s: float | None = None, *, deliver_down: bool = True) -> float:
        """One pass without blocking: take every datagram waiting on both sockets, send what is due by
        now_s (clock time, s; default clock.now_s()). deliver_down=False leaves far → near datagrams
        queued: an owner that reads the near side only at its own ticks (serve's module FCs) delivers
        them right before it reads, with the same result and no wake-up of its own for them.
        Returns the clock time of the next delivery due among the directions delivered (inf: none)."""
        try:
            ready = self._poller.poll(0)
        except (OSError, ValueError):
            ready = ()
        for fd, _ in ready:
            if fd == self._near.fileno():
                self._drain(self._near, True)
            elif fd == self._far.fileno():
                self._drain(self._far, False)
        now = self.clock.now_s() if now_s is None else now_s
        self._flush(self._queue_up, True, now)
        if deliver_down:
            self._flush(self._queue_down, False, now)
        nxt = self._queue_up[0][0] if self._queue_up else math.inf
        if deliver_down and self._queue_down:
            nxt = min(nxt, self._queue_down[0][0])
        return nxt

    def _drain(self, sock: socket.socket, upward: bool, max_datagrams: int = 256) -> None:
        offset = None
        for _ in range(max_datagrams):      # bounded: a flood must not starve the deliveries
            try:
                data, anc, _flags, source = sock.recvmsg(65535, 64)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            t = None
            if self._kernel_stamps and anc:
                for level, kind, raw in anc:
                    if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(raw) >= 16:
                        if offset is None:   # realtime → this clock, sampled back to back (≈ 1 µs)
                            offset = time.time() - self.clock.now_s()
                        sec, nsec = _TIMESPEC.unpack_from(raw)
                        t = sec + nsec * 1e-9 - offset
            now = self.clock.now_s()
            t = now if t is None or not (t <= now) else t
            self._admit(upward, source, data, t)

    def _admit(self, upward: bool, source, data: bytes, t_s: float) -> None:
        if upward:
            self._near_peer = source
        direction = self.up if upward else self.down
        deliver_s = direction.admit(t_s, len(data))
        if deliver_s is not None:
            heapq.heappush(self._queue_up if upward else self._queue_down, (deliver_s, self._order, data))
            self._order += 1

    def _flush(self, queue: list, upward: bool, now: float) -> None:
        while queue and queue[0][0] <= now:
            _, _, data = heapq.heappop(queue)
            target = self.forward_address if upward else self._near_peer
            if target is None:
                self.unroutable += 1  # a reply before the near side ever sent: nobody to give it to
                continue
            try:
                (self._far if upward else self._near).sendto(data, target)
                (self.up if upward else self.down).delivered(len(data))
            except OSError:
                self.send_errors += 1  # far side not listening yet: a lost datagram, as on a real link

    def _run(self) -> None:
        sockets = [self._near, self._far]
        while not self._stop.is_set():
            nxt = self.poll()
            timeout = min(0.05, max(nxt - self.clock.now_s(), 0.0))
            try:
                select.select(sockets, [], [], timeout)
            except (OSError, ValueError):
                break

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._near.close()
        self._far.close()


def main(argv: list[str] | None = None) -> int:
    """`python -m famdq_sitl.linkemu --listen HOST:PORT --forward HOST:PORT [--latency-s …]`: run a
    UdpLinkProxy until Ctrl-C (e.g. `famdq sitl serve --module1 udpout:127.0.0.1:14641` and this
    relaying 14641 → `famdq fly`'s udpin:127.0.0.1:14541). Exit 0, or 2 on bad arguments."""
    import argparse
    import signal
    import threading

    parser = argparse.ArgumentParser(prog="python -m famdq_sitl.linkemu", description="Loopback UDP link emulator")
    parser.add_argument("--listen", required=True, help="HOST:PORT the near side sends to")
    parser.add_argument("--forward", required=True, help="HOST:PORT of the far side (a udpin listener)")
    parser.add_argument("--latency-s", type=float, default=0.010)
    parser.add_argument("--jitter-s", type=float, default=0.0)
    parser.add_argument("--loss", type=float, default=0.0)
    parser.add_argument("--bandwidth-bps", type=float, default=0.0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        spec = LinkSpec(latency_s=args.latency_s, jitter_s=args.jitter_s, loss=args.loss, bandwidth_bps=args.bandwidth_bps)
        proxy = UdpLinkProxy(args.listen, args.forward, spec, seed=args.seed)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    # Ctrl-C and SIGTERM stop it, with handlers of its own: started in the background by a non-interactive shell,
    # a process inherits SIGINT ignored, and this tool's only way to stop would be lost (as famdq fly and serve do).
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *a: stop.set())
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    with proxy:
        print(f"relaying {proxy.listen_address[0]}:{proxy.listen_address[1]} <-> {args.forward} with {spec}", flush=True)
        while not stop.wait(0.5):
            pass
    print(f"counters: {proxy.counters()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
