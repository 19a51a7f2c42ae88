"""Reading MAVLink frames from a module's connection, robust to damaged input (owner: H7a; used by ModuleLink).

pymavlink's parser, with three fixes for what a flight link meets:
  * resync: after a frame that fails its CRC (or its length/flags, or carries an unknown id — pymavlink
    returns those before any CRC check), its bytes are scanned again from the one after its start marker;
    pymavlink would drop the whole declared length, so one truncated frame swallowed the real frames
    behind it on a byte stream (measured on a pseudo-terminal: 2 of 5 frames lost; with resync 0);
  * datagrams (UDP): a frame cut off at a datagram's end can never complete, so it is dropped
    (`truncated`) instead of swallowing the start of the next datagram;
  * peers (udpin): replies go only to addresses that sent a valid frame from the target system, not to
    every sender of garbage (pymavlink adds every sender to the addresses it writes to).
Counters go to the LinkStats handed in: bad_frame, truncated, resync, recv_error.
"""

from __future__ import annotations

import math
import os

os.environ["MAVLINK20"] = "1"  # before pymavlink.mavutil (FACTS.md)
from pymavlink import mavutil  # noqa: E402

from famdq_link.mavlink import dialect, fastparse  # noqa: E402

_RESYNC_REASONS = ("invalid MAVLink CRC", "invalid incompat_flags", "invalid MAVLink message length",
                   "Unable to unpack")                            # pymavlink's reasons for a malformed frame


class FrameReader:
    """`read()` → every frame pending on `conn` (at most `max_frames`), without blocking.

    conn: a pymavlink mavfile; target_system: whose valid frames make a UDP sender a peer;
    stats: famdq_link.link.link_stats.LinkStats for the counters."""

    def __init__(self, conn, target_system: int, stats, max_frames: int = 2000):
        self.conn, self.mav = conn, conn.mav
        self.target_system = int(target_system)
        self.stats = stats
        self.max_frames = int(max_frames)
        self.datagrams = isinstance(conn, mavutil.mavudp)
        self.last_error = ""
        # An in-memory byte transport that can say "nothing has arrived" cheaply (famdq_sitl.linkemu's
        # Endpoint.ready): a tick without news then skips the parser and the transport read.
        self._ready = getattr(getattr(conn, "transport", None), "ready", None)

    def read(self) -> list:
        return self._read_datagrams() if self.datagrams else self._read_stream()

    def _read_stream(self) -> list:
        out = []
        ready = self._ready
        if ready is not None and not getattr(self.conn, "_closed", False):
            # An in-memory transport: nothing delivered and nothing buffered → no frame (most ticks); else one
            # read of everything delivered and the clean frames at the front decoded in one go — the frames
            # recv_msg() would return one by one (it reads the same bytes, only later), each posted as it
            # posts them. What is left (a damaged or partial frame) goes through recv_msg() below.
            conn = self.conn
            mav = conn.mav
            try:
                if len(mav.buf) == mav.buf_index and not ready():
                    return out
                if not conn.first_byte:              # (the first bytes pick the MAVLink version: recv_msg)
                    out = fastparse.parse_clean(mav, conn.recv(), self.max_frames)
                    for msg in out:
                        conn.post_message(msg)
                    if len(mav.buf) == mav.buf_index and not ready():
                        return out
            except Exception as exc:  # a transport fault must not stop the controller
                self.stats.count("recv_error")
                self.last_error = f"recv: {exc!r}"
                return out
        for _ in range(self.max_frames - len(out)):
            try:
                msg = self.conn.recv_msg()
            except Exception as exc:  # a transport fault must not stop the controller
                self.stats.count("recv_error")
                self.last_error = f"recv: {exc!r}"
                break
            if msg is None:
                break
            self._resync_after(msg)
            out.append(msg)
        return out

    def _resync_after(self, msg) -> None:
        """Re-scan a malformed frame's bytes past its start marker (module docstring). Frames whose
        signature was rejected are not re-scanned: those were whole."""
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            if not str(getattr(msg, "reason", "")).startswith(_RESYNC_REASONS):
                return
        elif not mtype.startswith("UNKNOWN_"):
            return                            # unknown ids skip pymavlink's CRC check: often garbage too
        data = bytes(getattr(msg, "data", b""))
        if len(data) < 2:
            return
        mav = self.mav
        mav.buf = bytearray(data[1:]) + mav.buf[mav.buf_index:]
        mav.buf_index = 0
        mav.expected_length = dialect.HEADER_LEN_V1 + 2
        self.stats.count("resync")

    def _parse_datagram(self, data: bytes) -> list:
        mav = self.mav
        out = []
        msg = fastparse.parse_char(mav, data)          # = mav.parse_char, faster for whole frames
        for _ in range(self.max_frames):
            if msg is None:
                break
            self._resync_after(msg)
            out.append(msg)
            msg = fastparse.parse_char(mav, b"")
        return out

    def _read_datagrams(self) -> list:
        """UDP: whole frames per datagram; a listening socket is read here (recvfrom) to choose the peers."""
        out = []
        mav = self.mav
        server = bool(getattr(self.conn, "udp_server", False))
        for _ in range(self.max_frames):
            try:
                if server:
                    data, addr = self.conn.port.recvfrom(65535)
                else:
                    data, addr = self.conn.recv(), None
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                break
            except Exception as exc:
                self.stats.count("recv_error")
                self.last_error = f"recv: {exc!r}"
                break
            if not data:
                break
            try:
                msgs = self._parse_datagram(data)
            except Exception:         # a frame the parser could not classify
                self.stats.count("bad_frame")
                msgs = []
            if mav.buf_len() > 0:
                self.stats.count("truncated")
                mav.buf, mav.buf_index = bytearray(), 0
                mav.expected_length, mav.have_prefix_error = dialect.HEADER_LEN_V1 + 2, False  # as a new parser
            from_target = False
            for msg in msgs:
                self.conn.post_message(msg)
                out.append(msg)
                from_target |= msg.get_type() != "BAD_DATA" and msg.get_srcSystem() == self.target_system
            if server and from_target and addr not in self.conn.clients:
                self.conn.clients.add(addr)
                self.conn.clients_last_alive[addr] = math.inf   # never expire: we pick our peers
        return out
