"""TlogWriter: every MAVLink message in and out of the module links, in the standard .tlog format (H8, issue 6).

Format (what pymavlink's `mavlogfile`, `mavlogdump.py`, QGroundControl and MAVProxy read): for each message
an 8-byte big-endian unsigned timestamp in microseconds since the UNIX epoch, then the message's raw bytes
exactly as on the wire (MAVLink 2 header, payload, CRC, and the 13-byte signature when signed).

Time: the writer is handed a `Clock` (flight code never reads the wall clock) and an epoch:
  timestamp_us = round((epoch_unix_s + clock.now_s()) · 1e6).
In lock-step runs the default LOCKSTEP_EPOCH_UNIX_S (2026-01-01T00:00:00Z) + sim time makes the log
repeatable byte for byte; a real-time caller passes `epoch_unix_s = time.time() − clock.now_s()` once at start.

`attach(mavfile)` hooks pymavlink's receive callback (`mav.set_callback`, chaining one already there) and
the connection's `write` (every frame sent goes through it: pymavlink's `MAVLink.send` and
famdq_link.mavlink.fastpack alike; a write of several frames — a UDP setpoint's datagram — is split into them). Outgoing frames are logged as the bytes written, not through pymavlink's
send callback: with a send callback set, fastpack must build a message object per frame (≈ 2–3 µs) only for
the log to ask it for those same bytes. Hook every link (both modules) into one writer. Off the hot path: a hook only queues the message with its time; a background
thread formats and writes (buffered: one write() per BUFFER_BYTES). Thread-safe (one lock). A failing disk is counted in `stats` and logged once; it never raises into the caller.
BAD_DATA (unparseable bytes) is not logged: there is no message to write (counted as `skipped`).

`read_tlog(path)` reads a .tlog back with the project dialect (so FAMDQ_* messages decode too).
"""

from __future__ import annotations

import logging
import os
import struct
import threading
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

os.environ["MAVLINK20"] = "1"  # before importing pymavlink (FACTS.md)

log = logging.getLogger(__name__)

LOCKSTEP_EPOCH_UNIX_S = 1_767_225_600.0      # 2026-01-01T00:00:00Z: fixed, so lock-step logs repeat
BUFFER_BYTES = 64 * 1024                      # chosen: ~1 s of both links at 200 Hz; one write() per fill
_TS = struct.Struct(">Q")


@dataclass
class TlogStats:
    messages: int = 0           # messages written (queued into the buffer)
    incoming: int = 0
    outgoing: int = 0
    bytes: int = 0              # bytes written to disk
    skipped: int = 0            # BAD_DATA or messages without bytes
    errors: int = 0             # failed opens / writes


class TlogWriter:
    """See the module docstring. `path`: the .tlog file (parent folders are created); `clock`: a Clock.

    The hooks only append (time, message or sent frame's bytes, direction) to a queue (≈1 µs: received message
    objects are new per receive and never change); a background thread (`threaded=True`) formats and writes them every
    `flush_period_s`; `flush()` and `close()` do it on the caller's thread. More than `max_pending` unwritten
    messages (the disk stalls) → the newest are dropped and counted."""

    def __init__(self, path, clock, *, epoch_unix_s: float = LOCKSTEP_EPOCH_UNIX_S, buffer_bytes: int = BUFFER_BYTES,
                 threaded: bool = True, flush_period_s: float = 0.5, max_pending: int = 200_000):
        self.path = Path(path)
        self.clock = clock
        self.epoch_unix_s = float(epoch_unix_s)
        self.stats = TlogStats()
        self._buffer_bytes = int(buffer_bytes)
        self._buf = bytearray()
        self._pending: deque = deque()     # (t_s, msg, incoming); deque: append/popleft are atomic across threads
        self._max_pending = int(max_pending)
        self._lock = threading.Lock()
        self._warned = False
        self._closed = False
        self._attached: list = []
        self._file = None
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")
        except OSError as exc:
            self._fail("open", exc)
        self._stop = threading.Event()
        self._period = float(flush_period_s)
        self._thread = None
        if threaded and self._file is not None:
            self._thread = threading.Thread(target=self._run, name="famdq-tlog", daemon=True)
            self._thread.start()

    # ---- hooks ------------------------------------------------------------------------------------
    def attach(self, mavfile) -> None:
        """Log every message received and sent on `mavfile` (a pymavlink mavfile, e.g. from open_connection)."""
        mav = mavfile.mav
        prev_rx = (mav.callback, mav.callback_args or (), mav.callback_kwargs or {})
        write = self.write
        queue_tx = self._queue_sent

        def on_rx(msg, *args, **kwargs):
            write(msg, incoming=True)
            if prev_rx[0] is not None:
                prev_rx[0](msg, *prev_rx[1], **prev_rx[2])

        had_own = "write" in vars(mavfile)          # an instance attribute already (another hook): put it back
        prev_write = mavfile.write

        def write_and_log(buf):
            n = prev_write(buf)
            queue_tx(buf)                            # after the write, as pymavlink calls its send callback
            return n

        mav.set_callback(on_rx)
        mavfile.write = write_and_log
        self._attached.append((mav, prev_rx, mavfile, had_own, prev_write))

    def detach_all(self) -> None:
        """Put back the receive callback and the `write` each attached connection had before."""
        for mav, rx, mavfile, had_own, prev_write in self._attached:
            if rx[0] is not None:
                mav.set_callback(rx[0], *rx[1], **rx[2])
            else:
                _clear(mav, "callback")
            if had_own:
                mavfile.write = prev_write
            else:
                vars(mavfile).pop("write", None)     # the class's own again
        self._attached = []

    # ---- writing -----------------------------------------------------------------------------------
    def timestamp_us(self, t_s: float | None = None) -> int:
        """UNIX µs of clock time t_s (default: now on the clock)."""
        return int(round((self.epoch_unix_s + (self.clock.now_s() if t_s is None else t_s)) * 1e6))

    def _queue_sent(self, buf) -> None:
        """Queue what was written to a connection, stamped now, one record per frame: a UDP link may send a
        setpoint's two frames in one datagram (link/module_tx.py). Bytes that are no whole frame are queued as
        they are. O(frames); never raises."""
        try:
            data = buf if type(buf) is bytes else bytes(buf)
            t_s = self.clock.now_s()
            n = _frame_length(data, 0)
            if n == len(data) or n == 0:            # one frame (the usual write), or not a frame at all
                self._queue_frame(t_s, data)
                return
            i = 0
            while i < len(data):
                n = _frame_length(data, i) or len(data) - i
                self._queue_frame(t_s, data[i:i + n])
                i += n
        except Exception as exc:  # never into the flight loop
            self._fail("queue", exc)

    def _queue_frame(self, t_s: float, frame: bytes) -> None:
        if self._closed or len(self._pending) >= self._max_pending:
            self.stats.skipped += 1
            return
        self._pending.append((t_s, frame, False))

    def write(self, msg, *, incoming: bool = True) -> None:
        """Queue one pymavlink message, stamped with the clock's time now. O(1); never raises."""
        try:
            if self._closed or len(self._pending) >= self._max_pending:
                self.stats.skipped += 1
                return
            self._pending.append((self.clock.now_s(), msg, incoming))
        except Exception as exc:  # never into the flight loop
            self._fail("queue", exc)

    def write_raw(self, raw: bytes, timestamp_us: int, *, incoming: bool = True) -> None:
        """Append one message's raw bytes with an explicit UNIX timestamp, µs (after what is queued)."""
        with self._lock:
            self._format_pending()
            self._append(raw, timestamp_us, incoming)

    def flush(self) -> None:
        """Format and write everything queued, then flush the file (caller's thread)."""
        with self._lock:
            self._format_pending()
            self._write_out()
            if self._file is not None:
                try:
                    self._file.flush()
                except OSError as exc:
                    self._fail("flush", exc)

    def close(self) -> TlogStats:
        """Detach from every connection, write what is queued, close the file. Idempotent."""
        self.detach_all()
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout=10.0)
            self._thread = None
        with self._lock:
            if self._closed:
                return self.stats
            self._format_pending()
            self._write_out()
            self._closed = True
            if self._file is not None:
                try:
                    self._file.close()
                except OSError as exc:
                    self._fail("close", exc)
        return self.stats

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _run(self) -> None:
        while not self._stop.wait(self._period):
            with self._lock:
                self._format_pending()

    # ---- internals ---------------------------------------------------------------------------------
    def _format_pending(self) -> None:   # caller holds the lock
        pending = self._pending
        for _ in range(len(pending)):
            t_s, msg, incoming = pending.popleft()
            try:
                if type(msg) is bytes:                   # a frame as written (outgoing)
                    raw = msg
                elif msg.get_type() == "BAD_DATA":
                    self.stats.skipped += 1
                    continue
                else:
                    raw = msg.get_msgbuf()
                if not raw:
                    self.stats.skipped += 1
                    continue
                self._append(raw, self.timestamp_us(t_s), incoming)
            except Exception as exc:
                self._fail("encode", exc)

    def _append(self, raw, timestamp_us: int, incoming: bool) -> None:   # caller holds the lock
        if self._closed or self._file is None:
            self.stats.skipped += 1
            return
        self._buf += _TS.pack(max(0, int(timestamp_us)))
        self._buf += raw
        self.stats.messages += 1
        if incoming:
            self.stats.incoming += 1
        else:
            self.stats.outgoing += 1
        if len(self._buf) >= self._buffer_bytes:
            self._write_out()

    def _write_out(self) -> None:   # caller holds the lock
        if not self._buf or self._file is None:
            return
        data, self._buf = bytes(self._buf), bytearray()
        try:
            self._file.write(data)
            self.stats.bytes += len(data)
        except (OSError, ValueError) as exc:
            self._fail("write", exc)

    def _fail(self, what: str, exc: Exception) -> None:
        self.stats.errors += 1
        if not self._warned:
            self._warned = True
            log.warning("telemetry: .tlog %s %s failed (%r); counting further errors silently", self.path, what, exc)


def _clear(mav, name: str) -> None:
    setattr(mav, name, None)
    setattr(mav, name + "_args", None)
    setattr(mav, name + "_kwargs", None)


def _frame_length(buf: bytes, i: int) -> int:
    """Length of the MAVLink frame starting at buf[i] (0 if not a frame start or truncated)."""
    if i + 2 > len(buf):
        return 0
    stx = buf[i]
    if stx == 0xFD:
        if i + 3 > len(buf):
            return 0
        n = 12 + buf[i + 1] + (13 if buf[i + 2] & 0x01 else 0)
    elif stx == 0xFE:
        n = 8 + buf[i + 1]
    else:
        return 0
    return n if i + n <= len(buf) else 0


def read_tlog(path) -> Iterator[tuple[float, object]]:
    """Yield (t_unix_s, message) for every decodable message of a .tlog, with the project dialect.

    Raises ValueError (naming the file and byte offset) if the file is not a .tlog: a record whose
    timestamp is not followed by a MAVLink frame start. Undecodable frames (bad CRC) are skipped."""
    from famdq_link.mavlink import FamdqMAVLink

    p = Path(path)
    data = p.read_bytes()
    mav = FamdqMAVLink(None, srcSystem=255, srcComponent=0)
    mav.robust_parsing = True
    i = 0
    while i + 8 < len(data):
        (t_us,) = _TS.unpack_from(data, i)
        n = _frame_length(data, i + 8)
        if n == 0:
            if i + 8 + 2 >= len(data):      # a truncated last record (a flight cut short): stop
                return
            raise ValueError(f"{p}: not a MAVLink .tlog (no MAVLink frame after the timestamp at byte {i})")
        frame = data[i + 8:i + 8 + n]
        i += 8 + n
        try:
            msg = mav.decode(bytearray(frame))
        except Exception:
            continue
        yield t_us / 1e6, msg
