"""A pymavlink mavfile over any byte transport (in-memory links, test harnesses).

A *byte transport* is any object with
    write(data: bytes) -> int        one call = one packet (pymavlink writes one frame per call)
    read(n: int | None = None) -> bytes   the bytes delivered so far (up to n), b"" if none; never blocks
    close() -> None
and optionally a `name` (str) for messages. `famdq_sitl.linkemu.MemoryLink` endpoints are such
transports; the flight side depends only on this protocol, never on the SITL.
"""

from __future__ import annotations

import os
from typing import Any, Protocol, runtime_checkable

os.environ["MAVLINK20"] = "1"  # before importing mavutil (FACTS.md)

from pymavlink import mavutil  # noqa: E402

from famdq_link.mavlink import fastparse  # noqa: E402
from famdq_link.mavlink.fastfile import LeanPostMixin  # noqa: E402


@runtime_checkable
class ByteTransport(Protocol):
    def write(self, data: bytes) -> int: ...

    def read(self, n: int | None = None) -> bytes: ...

    def close(self) -> None: ...


def is_transport(obj: Any) -> bool:
    """True for a byte-transport object (not a connection string)."""
    return not isinstance(obj, (str, bytes, os.PathLike)) and isinstance(obj, ByteTransport)


class TransportMavfile(LeanPostMixin, mavutil.mavfile):
    """mavfile whose bytes go through a ByteTransport; `recv_match(blocking=False)` returns the
    messages delivered so far. No file descriptor (fd=None): blocking waits poll with sleeps, so
    with a simulated clock use non-blocking reads and let the simulator advance time.
    `post_message` is the lean one of famdq_link.mavlink.fastfile (the same state kept)."""

    def __init__(self, transport: Any, source_system: int = 255, source_component: int = 0, input: bool = True):
        self.transport = transport
        name = getattr(transport, "name", None) or type(transport).__name__
        super().__init__(None, f"transport:{name}", source_system=source_system, source_component=source_component, input=input)
        self._closed = False

    def recv(self, n: int | None = None) -> bytes:
        if self._closed:
            return b""
        return self.transport.read(None)  # everything delivered; the parser buffers the rest

    def write(self, buf: bytes) -> int:
        if self._closed:
            raise OSError(f"{self.address}: write on a closed link")
        return self.transport.write(bytes(buf))

    def recv_msg(self):
        """One message (or None): the same sequence as feeding every delivered byte to the parser on
        each call (as pymavlink's UDP mavfile does with a datagram), the rest staying buffered. A clean
        whole frame already buffered is decoded without reading the transport first (the bytes behind
        it are the same whenever they are read), so a loop of recv_msg() reads the transport twice per
        batch, not once per frame; nothing delivered and nothing buffered returns at once."""
        self.pre_message()
        mav = self.mav
        if fastparse.has_clean_frame(mav):
            msg = fastparse.parse_char(mav, b"")
        else:
            data = self.recv()
            if data and self.first_byte:
                self.auto_mavlink_version(data)
                mav = self.mav
            if not data and len(mav.buf) == mav.buf_index:
                return None
            msg = fastparse.parse_char(mav, data)     # = mav.parse_char, faster for whole frames
        if msg is not None:
            self.post_message(msg)
        return msg

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.transport.close()
