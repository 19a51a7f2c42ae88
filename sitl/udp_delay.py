"""A link emulation inside a UDP endpoint: the module FC's own socket as a two-way delay line.

`famdq sitl serve` used to put a relay (linkemu.UdpLinkProxy, two sockets of its own) between a module
FC and the flier when the scenario has link faults: every datagram in both directions was received
and sent once more (≈ 480 extra sendto + recv a second at the default rates, 30–65 µs of CPU each on
a VM). `DelayLineSocket` applies the same `LinkSpec` semantics (linkemu module docstring: latency,
jitter, loss, outages, bandwidth/buffer, FIFO per direction, two seeded draws per datagram) without
a hop: it stands in for the socket of the FC's pymavlink UDP connection (`mavudp.port`), so

  * outgoing (FC → flier, spec `up`): `sendto(data, addr)` admits the datagram at the clock's time
    and holds it; `poll(now)` sends every datagram due by `now` straight to its address, from the
    FC's own socket (the flier sees the FC's address, as without emulation);
  * incoming (flier → FC, spec `down`): the datagrams wait in the kernel's queue; when the FC reads
    (`recvfrom`), every waiting datagram is taken with its kernel receive stamp (SO_TIMESTAMPNS, so a
    datagram read at the FC's next tick is delayed from when it arrived, not from when it was read),
    admitted, and handed out once due. A datagram due between two FC ticks is read at the next one —
    what the FC would read of a relay that delivered it into its socket on time. With kernel stamps a
    read sooner than the latency after a drain leaves the kernel's queue alone (nothing there can be due
    yet), so the FC's read costs what a plain socket's does.

Seeds: the directions use 2·seed (up) and 2·seed + 1 (down), as UdpLinkProxy(seed=seed) does, so a
scenario's seed gives the same draws as the relay it replaces. Timing tolerance: a held datagram leaves
when its owner calls `poll` at or after its due time — serve's loop wakes for it, merging wake-ups that
fall within its stated slack (sitl/serve.py). Applies to UDP connections only (udpout / udpin); serve
runs other connections without link faults, as before.
Counters: `counters()` as UdpLinkProxy's ({"up": …, "down": …}); send_errors (the flier not listening:
a lost datagram, as on a real link).
"""

from __future__ import annotations

import errno
import math
import socket
import struct
import sys
import time
from collections import deque

from famdq_link.clock import Clock, WallClock
from famdq_sitl.linkemu import Direction, LinkSpec

_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)   # Linux; its SCM_TIMESTAMPNS has the same value
_TIMESPEC = struct.Struct("@qq")                             # struct timespec (tv_sec, tv_nsec), 64-bit
_MAX_DATAGRAM = 65535


class DelayLineSocket:
    """A UDP socket whose two directions pass through `Direction`s (module docstring).

    sock: the bound, non-blocking UDP socket to wrap (owned from now on: close() closes it);
    spec_out: FC → peer; spec_in: peer → FC (default: spec_out); clock: the time the specs' outage
    windows and latencies are on (WallClock unless given); seed: int (directions 2·seed, 2·seed + 1).
    The rest of the socket's interface (fileno, getsockname, setsockopt, …) is the wrapped socket's.
    """

    def __init__(self, sock: socket.socket, spec_out: LinkSpec, spec_in: LinkSpec | None = None,
                 clock: Clock | None = None, seed: int = 0):
        self._sock = sock
        self.clock = clock if clock is not None else WallClock()
        self.up = Direction(spec_out, 2 * int(seed))
        self.down = Direction(spec_in if spec_in is not None else spec_out, 2 * int(seed) + 1)
        # Direction is FIFO (a delivery is never before the one admitted before it): plain deques.
        self._out: deque[tuple[float, bytes, tuple]] = deque()
        self._in: deque[tuple[float, bytes, tuple]] = deque()
        self._kernel_stamps = isinstance(self.clock, WallClock) and sys.platform.startswith("linux")
        if self._kernel_stamps:
            try:
                sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
            except OSError:
                self._kernel_stamps = False
        self.send_errors = 0
        self._drained_s = -math.inf     # clock time before the last drain that emptied the kernel's queue

    def __getattr__(self, name):
        return getattr(self._sock, name)

    def counters(self) -> dict[str, dict[str, int]]:
        return {"up": self.up.counters.as_dict(), "down": self.down.counters.as_dict()}

    # ---- outgoing -------------------------------------------------------------------------------
    def sendto(self, data, address) -> int:
        """Admit one datagram (FC → peer) at the clock's time; it leaves at poll() once due. Returns len(data)."""
        data = bytes(data)
        now = self.clock.now_s()
        due = self.up.admit(now, len(data))
        if due is not None:
            if due <= now and not self._out:           # no delay to apply (a zero-latency spec)
                self._send(data, address)
            else:
                self._out.append((due, data, address))
        return len(data)

    def _send(self, data: bytes, address) -> None:
        try:
            self._sock.sendto(data, address)
            self.up.delivered(len(data))
        except OSError:
            self.send_errors += 1

    def poll(self, now_s: float | None = None) -> float:
        """Send every held datagram due by now_s (clock time, s; default now). Returns the clock time of
        the next one due (inf: none held). Never blocks."""
        q = self._out
        if not q:
            return float("inf")
        now = self.clock.now_s() if now_s is None else now_s
        while q and q[0][0] <= now:
            _, data, address = q.popleft()
            self._send(data, address)
        return q[0][0] if q else float("inf")

    def next_due_s(self) -> float:
        """Clock time of the next held outgoing datagram (inf: none)."""
        return self._out[0][0] if self._out else float("inf")

    # ---- incoming -------------------------------------------------------------------------------
    def _drain(self, now_s: float) -> None:
        """Take every datagram waiting in the kernel, stamped with its arrival, into the incoming line.
        now_s: the clock just before (what is left in the kernel afterwards arrived after it)."""
        sock, clock, got = self._sock, self.clock, []
        for _ in range(256):                           # bounded: a flood must not stall the FC's tick
            try:
                got.append(sock.recvmsg(_MAX_DATAGRAM, 64))
            except OSError:                            # nothing more (EAGAIN), or a refused port's error
                self._drained_s = now_s
                break
        else:
            self._drained_s = -math.inf                # stopped by the bound: older datagrams still wait
        if not got:
            return
        now = clock.now_s()                            # after the reads: every arrival stamp is before it
        offset = time.time() - now if self._kernel_stamps else 0.0   # realtime → this clock (≈ 1 µs apart)
        admit, line = self.down.admit, self._in
        for data, anc, _flags, source in got:
            t = now
            for level, kind, raw in anc:
                if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(raw) >= 16:
                    sec, nsec = _TIMESPEC.unpack_from(raw)
                    stamp = sec + nsec * 1e-9 - offset
                    if stamp <= now:                   # never a time in the future (and not NaN)
                        t = stamp
            due = admit(t, len(data))
            if due is not None:
                line.append((due, data, source))

    def recvfrom(self, bufsize: int, flags: int = 0):
        """(data, address) of the next incoming datagram due by now; BlockingIOError (EAGAIN) if none
        is, as a non-blocking socket does. bufsize truncates as recvfrom would."""
        q = self._in
        now = self.clock.now_s()
        if not q or q[0][0] > now:
            self._drain(now)
            if not q or q[0][0] > self.clock.now_s():
                raise BlockingIOError(errno.EAGAIN, "no datagram due")   # a fresh one: a reused instance keeps its traceback
        _, data, source = q.popleft()
        self.down.delivered(len(data))
        return data[:bufsize], source

    def recv(self, bufsize: int, flags: int = 0) -> bytes:
        return self.recvfrom(bufsize, flags)[0]

    def mavfile_recv(self, mavfile):
        """`mavudp.recv` for `mavfile` reading from this line: the next datagram due (b"" when none is),
        with mavudp's bookkeeping of who sent it (udpin: `clients`; broadcast: `last_address`), without
        a socket error raised and caught for every empty read (the FC reads at each of its ticks)."""
        q, clock, drain, down = self._in, self.clock, self._drain, self.down
        # With kernel stamps a datagram's due time is its arrival + ≥ latency, whenever it is read: a read
        # sooner than that after a drain can leave the kernel's datagrams there (no syscall at most FC ticks).
        skip_s = self.down.spec.latency_s if self._kernel_stamps else 0.0

        def recv(n=None):
            now = clock.now_s()
            if not (q and q[0][0] <= now):
                if now < self._drained_s + skip_s:    # what the kernel holds came after the last drain: not due yet
                    return b""
                drain(now)                            # its last read fails when the kernel has no more, as recv's would
                if not (q and q[0][0] <= clock.now_s()):
                    return b""
            _, data, source = q.popleft()
            down.delivered(len(data))
            if mavfile.udp_server:
                mavfile.clients.add(source)
                mavfile.clients_last_alive[source] = time.time()
            elif mavfile.broadcast:
                mavfile.last_address = source
            return data
        return recv

    def pending_in(self) -> int:
        """Incoming datagrams admitted and not yet due (the ones still in the kernel not counted)."""
        return len(self._in)

    def close(self) -> None:
        self._out.clear()
        self._in.clear()
        self._sock.close()


def emulate_link(mavfile, spec_out: LinkSpec, spec_in: LinkSpec | None = None, clock: Clock | None = None,
                 seed: int = 0) -> DelayLineSocket:
    """Put a DelayLineSocket in place of a pymavlink UDP connection's socket (`mavudp.port`, which its
    write uses) and its `recv` (DelayLineSocket.mavfile_recv); returns the line (poll it for the outgoing
    datagrams). The mavfile's fd is unchanged."""
    sock = getattr(mavfile, "port", None)
    if not isinstance(sock, socket.socket) or sock.type != socket.SOCK_DGRAM:
        raise ValueError(f"emulate_link needs a UDP mavfile, got {type(mavfile).__name__}")
    line = DelayLineSocket(sock, spec_out, spec_in, clock=clock, seed=seed)
    mavfile.port = line
    mavfile.recv = line.mavfile_recv(mavfile)      # an instance attribute: recv_msg and ModuleFC read through it
    return line
