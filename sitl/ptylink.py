"""A serial radio stand-in: two pseudo-terminals joined by a byte pump (FACTS.md "Serial radios").

    with PtyPair() as radio:                       # optionally PtyPair(spec=LinkSpec(...))
        fc  = open_connection(radio.device_a, source_system=1)     # e.g. the SITL's module FC
        gcs = open_connection(radio.device_b, source_system=255)   # e.g. famdq fly

Bytes written to device_a come out of device_b and back. Both pseudo-terminals are in raw mode
(no echo, no line discipline), so MAVLink bytes pass untouched; pymavlink opens the paths as
serial ports (the baud rate is accepted and ignored by a pty). The pump keeps the slave ends
open itself so a client may close and reopen a device without the pump seeing a hang-up.

With a LinkSpec (sitl.linkemu) each direction applies latency, jitter, loss and outages per
chunk the pump reads (a chunk is what the writer pushed since the pump's last read — usually one
MAVLink frame; a lost chunk is a radio dropping a burst, and the receiver's CRC discards any
partial frame). A far end that does not read fills the pty buffer; what no longer fits is
dropped and counted in `overflow_bytes`, as a radio's buffer overflows.
"""

from __future__ import annotations

import errno
import heapq
import os
import select
import threading
import tty

from famdq_link.clock import Clock, WallClock
from famdq_sitl.linkemu import Direction, LinkSpec

__all__ = ["PtyPair"]

_CHUNK = 4096


class PtyPair:
    """Two joined pseudo-terminals. Attributes: device_a, device_b (paths like /dev/pts/N).

    spec: a → b LinkSpec (None = no emulation, bytes pass at once); spec_back: b → a (default
    spec). clock: the timeline of outage windows and delays (WallClock by default: it is real
    time). seed: for loss and jitter draws. Starts pumping on construction; close() (or the
    context manager) stops the pump thread and closes every descriptor it opened.
    """

    def __init__(self, spec: LinkSpec | None = None, spec_back: LinkSpec | None = None, clock: Clock | None = None, seed: int = 0):
        self._fds: list[int] = []
        try:
            self._master_a, self._slave_a = self._open_raw_pty()
            self._master_b, self._slave_b = self._open_raw_pty()
        except OSError:
            self._close_fds()
            raise
        self.device_a = os.ttyname(self._slave_a)
        self.device_b = os.ttyname(self._slave_b)
        self.clock = clock if clock is not None else WallClock()
        self._emulate = spec is not None
        spec = spec if spec is not None else LinkSpec(latency_s=0.0)
        self.ab = Direction(spec, 2 * int(seed))
        self.ba = Direction(spec_back if spec_back is not None else spec, 2 * int(seed) + 1)
        self.overflow_bytes = 0
        self._queue: list[tuple[float, int, int, bytes]] = []  # (deliver_s, order, out_fd, data)
        self._order = 0
        self._wake_r, self._wake_w = os.pipe()
        self._fds += [self._wake_r, self._wake_w]
        self._stop = threading.Event()
        self._closed = False
        self._thread = threading.Thread(target=self._pump, name="PtyPair", daemon=True)
        self._thread.start()

    def _open_raw_pty(self) -> tuple[int, int]:
        master, slave = os.openpty()
        self._fds += [master, slave]
        tty.setraw(slave)
        os.set_blocking(master, False)
        return master, slave

    def __enter__(self) -> "PtyPair":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def counters(self) -> dict[str, dict[str, int]]:
        return {"ab": self.ab.counters.as_dict(), "ba": self.ba.counters.as_dict()}

    def _write(self, fd: int, data: bytes, direction: Direction) -> None:
        try:
            written = os.write(fd, data)
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EIO):
                raise
            written = 0
        self.overflow_bytes += len(data) - written
        if written:
            direction.delivered(written)

    def _forward(self, data: bytes, out_fd: int, direction: Direction) -> None:
        if not self._emulate:
            direction.admit(0.0, len(data))  # counts only: no spec, nothing dropped or delayed
            self._write(out_fd, data, direction)
            return
        deliver_s = direction.admit(self.clock.now_s(), len(data))
        if deliver_s is not None:
            heapq.heappush(self._queue, (deliver_s, self._order, out_fd, data))
            self._order += 1

    def _flush(self) -> None:
        now = self.clock.now_s()
        while self._queue and self._queue[0][0] <= now:
            _, _, out_fd, data = heapq.heappop(self._queue)
            self._write(out_fd, data, self.ab if out_fd == self._master_b else self.ba)

    def _pump(self) -> None:
        routes = {self._master_a: (self._master_b, self.ab), self._master_b: (self._master_a, self.ba)}
        watched = [self._master_a, self._master_b, self._wake_r]
        while not self._stop.is_set():
            timeout = 0.5
            if self._queue:
                timeout = max(self._queue[0][0] - self.clock.now_s(), 0.0)
            try:
                ready, _, _ = select.select(watched, [], [], timeout)
            except (OSError, ValueError):
                return
            for fd in ready:
                if fd == self._wake_r:
                    return
                try:
                    data = os.read(fd, _CHUNK)
                except OSError as exc:  # EIO: no slave open (cannot happen while we hold them)
                    if exc.errno in (errno.EAGAIN, errno.EIO):
                        continue
                    return
                if data:
                    out_fd, direction = routes[fd]
                    self._forward(data, out_fd, direction)
            self._flush()

    def _close_fds(self) -> None:
        for fd in self._fds:
            try:
                os.close(fd)
            except OSError:
                pass
        self._fds = []

    def close(self) -> None:
        """Stop the pump and close every descriptor this pair opened (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass
        self._thread.join(timeout=2.0)
        self._close_fds()
