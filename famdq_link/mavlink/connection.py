"""open_connection: the one way every part of famdq opens a MAVLink link.

Always MAVLink 2, always the project dialect (famdq.xml: common + FAMDQ_* messages), optionally
signed. The transport is chosen by a pymavlink connection string, or is an in-memory byte
transport (famdq_link.mavlink.transport), so the same code flies UDP, TCP, a serial radio, a
pseudo-terminal or the lock-step simulator's links (STYLE.md 2).
"""

from __future__ import annotations

import os
import re
import socket
from typing import Any, Iterable

os.environ["MAVLINK20"] = "1"  # before importing mavutil (FACTS.md)

from pymavlink import mavutil  # noqa: E402

from famdq_link.mavlink.fastfile import FastUdp  # noqa: E402
from famdq_link.mavlink.fastpack import FastMAVLink  # noqa: E402
from famdq_link.mavlink.signing import DEFAULT_ALLOW_UNSIGNED, message_ids, setup_signing  # noqa: E402
from famdq_link.mavlink.transport import TransportMavfile, is_transport  # noqa: E402

ACCEPTED_FORMS = (
    "udpin:HOST:PORT (listen), udpout:HOST:PORT (send to), udp:HOST:PORT (listen), "
    "tcp:HOST:PORT (connect), tcpin:HOST:PORT (listen), "
    "a serial device path such as /dev/ttyUSB0 or /dev/pts/3 (optionally DEVICE,BAUD), "
    "or an in-memory link endpoint (famdq_sitl.linkemu)"
)
_NET = re.compile(r"^(udpin|udpout|udp|tcp|tcpin):([^:\s]+):(\d{1,5})$")
_SERIAL = re.compile(r"^(/dev/[^\s,]+|COM\d+)(?:,(\d+))?$")


DEFAULT_SERIAL_BAUD = 921600        # a serial connection string without ",BAUD" (SER_TEL1_BAUD in firmware_params/)


def parse_connection(conn: str) -> tuple[str, str, int]:
    """Split a connection string into (kind, address, baud_or_port).

    kind: "udpin" | "udpout" | "udp" | "tcp" | "tcpin" -> (kind, host, port);
          "serial" -> ("serial", device, baud) with baud 0 when not given in the string.
    Raises ValueError naming the string and the accepted forms.
    """
    if not isinstance(conn, str):
        raise ValueError(f"bad MAVLink connection {conn!r}: expected a string or a link endpoint; accepted: {ACCEPTED_FORMS}")
    text = conn.strip()
    net = _NET.match(text)
    if net:
        kind, host, port_text = net.groups()
        port = int(port_text)
        lowest = 0 if kind in ("udpin", "udp", "tcpin") else 1  # a listener may take an ephemeral port
        if not lowest <= port <= 65535:
            raise ValueError(f"bad MAVLink connection string {conn!r}: port {port} out of range {lowest}..65535")
        return kind, host, port
    serial = _SERIAL.match(text)
    if serial:
        device, baud_text = serial.groups()
        baud = int(baud_text) if baud_text else 0
        if baud_text is not None and baud <= 0:
            raise ValueError(f"bad MAVLink connection string {conn!r}: baud must be positive")
        return "serial", device, baud
    raise ValueError(f"bad MAVLink connection string {conn!r}; accepted forms: {ACCEPTED_FORMS}")


def _bind_dialect(m: Any, source_system: int, source_component: int) -> None:
    """Replace the mavfile's MAVLink object with the project dialect's, bound to the same file
    (FastMAVLink: FamdqMAVLink with the lean encoders of the hot messages, famdq_link.mavlink.fastpack)."""
    old = m.mav
    new = FastMAVLink(m, srcSystem=source_system, srcComponent=source_component, use_native=False)
    new.robust_parsing = m.robust_parsing
    new.seq = old.seq
    new.callback, new.callback_args, new.callback_kwargs = old.callback, old.callback_args, old.callback_kwargs
    new.send_callback, new.send_callback_args, new.send_callback_kwargs = (
        old.send_callback,
        old.send_callback_args,
        old.send_callback_kwargs,
    )
    m.mav = new
    m.WIRE_PROTOCOL_VERSION = "2.0"
    m.first_byte = False  # never let pymavlink's auto-version switch swap the dialect back


def _refuse_shared_udp_port(host: str, port: int) -> None:
    """pymavlink binds udpin with SO_REUSEADDR, so a second listener on a busy port silently
    steals its datagrams. Probe first without the option: a held port fails loudly here."""
    if port == 0:
        return
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind((host, port))
    finally:
        probe.close()


def open_connection(
    conn: Any,
    *,
    source_system: int,
    source_component: int = 1,
    signing_key: bytes | None = None,
    allow_unsigned: Iterable[str] = DEFAULT_ALLOW_UNSIGNED,
    baud: int = DEFAULT_SERIAL_BAUD,
    input: bool = True,
    link_id: int = 0,
    signing_timestamp: int | None = None,
) -> Any:
    """Open a MAVLink 2 link speaking the famdq dialect; returns a pymavlink mavfile.

    conn: a connection string (see ACCEPTED_FORMS) or a byte-transport object.
    source_system / source_component: this end's MAVLink ids (1..255 / 0..255).
    signing_key: 32-byte secret (load_signing_key); with it, outgoing frames are signed and
      incoming frames without a valid signature are dropped unless named in allow_unsigned.
    baud: serial baud rate (a ",BAUD" suffix in the string wins). input: for "udp:" only,
      listen (True) or send (False). link_id: signing link id stamped by this end.
    signing_timestamp: initial signing timestamp (10 µs units since 2015-01-01; default: now by
      the wall clock) — fix it in lock-step runs whose bytes must repeat.
    Raises ValueError for a bad string, ids or an absent serial device; OSError (naming conn)
    when the OS refuses the socket or device, or when a udpin port is already held (pymavlink
    would share it silently). A udpin link answers whoever sent to it last: with two vehicles on
    one socket, every outgoing frame reaches both (FACTS.md), so open one connection per module.
    """
    if not 1 <= int(source_system) <= 255:
        raise ValueError(f"source_system must be 1..255, got {source_system}")
    if not 0 <= int(source_component) <= 255:
        raise ValueError(f"source_component must be 0..255, got {source_component}")
    allowed = tuple(allow_unsigned)
    message_ids(allowed)  # fail on an unknown name before opening anything
    if is_transport(conn):
        m = TransportMavfile(conn, source_system=source_system, source_component=source_component, input=input)
    else:
        kind, address, extra = parse_connection(conn)
        try:
            if kind == "serial":
                if not os.path.exists(address):
                    raise ValueError(f"bad MAVLink connection string {conn!r}: serial device {address} does not exist")
                m = mavutil.mavlink_connection(
                    address, baud=extra or baud, source_system=source_system, source_component=source_component
                )
            else:
                if kind == "udpin" or (kind == "udp" and input):
                    _refuse_shared_udp_port(address, extra)
                if kind.startswith("udp"):
                    # mavutil.mavlink_connection's mavudp, with the lean receive path (fastfile.FastUdp)
                    m = FastUdp(f"{address}:{extra}", input=kind == "udpin" or (kind == "udp" and input),
                                source_system=source_system, source_component=source_component)
                else:
                    m = mavutil.mavlink_connection(
                        f"{kind}:{address}:{extra}",
                        source_system=source_system,
                        source_component=source_component,
                        input=input,
                    )
        except ValueError:
            raise
        except Exception as exc:  # socket.error, serial.SerialException: name what failed
            raise OSError(f"cannot open MAVLink connection {conn!r}: {exc}") from exc
    _bind_dialect(m, source_system, source_component)
    if signing_key is not None:
        try:
            setup_signing(m, signing_key, allow_unsigned=allowed, link_id=link_id, initial_timestamp=signing_timestamp)
        except Exception:
            m.close()
            raise
    return m


def local_port(m: Any) -> int:
    """The local UDP/TCP port a mavfile is bound to (for "udpin:127.0.0.1:0" or "tcpin:…:0")."""
    sock = getattr(m, "listen", None) or m.port  # tcpin: the listening socket
    return sock.getsockname()[1]
