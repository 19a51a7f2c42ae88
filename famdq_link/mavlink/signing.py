"""MAVLink 2 message signing for every famdq link: key files, set-up, and drop counters.

CONTRACT.md: with `--signing-key FILE` every peer signs what it sends and drops what is unsigned
or wrongly signed; HEARTBEAT and RADIO_STATUS may pass unsigned (as in PX4).

`FamdqMAVLink` (the dialect's MAVLink class with a stricter signature check) is what
`open_connection` binds to every link. Two differences from pymavlink's stock check:
  * the signature is verified BEFORE the stream timestamp is advanced, so a forged frame with a
    far-future timestamp cannot poison the replay window of the genuine sender;
  * each rejection is classified (unsigned / bad signature / replay) and counted, for telemetry
    (`signing_stats`). A replay is a validly signed frame whose timestamp is not newer than the
    last accepted one of its stream (link id, system, component), or a new stream more than a
    minute behind our own timestamp (MAVLink signing spec).
Signing timestamps are by protocol definition wall time (10 µs units since 2015-01-01); that is
the one wall-clock read here, done once at set-up unless `initial_timestamp` is given.
"""

from __future__ import annotations

import hashlib
import os
import re
import time
from pathlib import Path
from typing import Any, Iterable

os.environ["MAVLINK20"] = "1"  # before any pymavlink import (FACTS.md)

from famdq_link.config import ConfigError  # noqa: E402
from famdq_link.mavlink import famdq as dialect  # noqa: E402

DEFAULT_ALLOW_UNSIGNED = ("HEARTBEAT", "RADIO_STATUS")
_SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z, the MAVLink signing epoch
_NEW_STREAM_WINDOW = 6000 * 1000  # 60 s in 10 µs units (MAVLink signing spec)
_HEX_KEY = re.compile(r"^[0-9a-fA-F]{64}$")


class FamdqMAVLink(dialect.MAVLink):
    """The project dialect's MAVLink encoder/decoder with classified signature rejections."""

    def __init__(self, file: Any, srcSystem: int = 0, srcComponent: int = 0, use_native: bool = False) -> None:
        super().__init__(file, srcSystem=srcSystem, srcComponent=srcComponent, use_native=use_native)
        self.sig_failure: str | None = None  # why the last signed frame failed, read by the callback
        self.signing_counts = {
            "accepted_signed": 0,
            "accepted_unsigned": 0,  # allowed message ids without a valid signature
            "dropped_unsigned": 0,
            "dropped_bad_signature": 0,
            "dropped_replay": 0,
        }

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        """Verify a signed frame's signature, then its timestamp; record why it failed."""
        signing = self.signing
        link_id = msgbuf[-13]
        timestamp = int.from_bytes(msgbuf[-12:-6], "little")
        digest = hashlib.sha256(signing.secret_key + bytes(msgbuf[:-6])).digest()[:6]
        if digest != bytes(msgbuf[-6:]):
            self.sig_failure = "bad_signature"
            return False
        stream = (link_id, srcSystem, srcComponent)
        last = signing.stream_timestamps.get(stream)
        if (last is not None and timestamp <= last) or (last is None and timestamp + _NEW_STREAM_WINDOW < signing.timestamp):
            self.sig_failure = "replay"
            return False
        signing.stream_timestamps[stream] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        self.sig_failure = None
        self.signing_counts["accepted_signed"] += 1
        return True


def load_signing_key(path: str | Path) -> bytes:
    """Read a signing secret: a text file holding 64 hex digits (surrounding whitespace allowed).

    Returns the 32-byte key. A missing/unreadable file or other content -> ConfigError naming
    the path and the reason.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="ascii").strip()
    except FileNotFoundError:
        raise ConfigError(p, "", "signing key file not found") from None
    except UnicodeDecodeError:
        raise ConfigError(p, "", "signing key file is not text: expected 64 hex digits") from None
    except OSError as exc:
        raise ConfigError(p, "", f"cannot read signing key file ({exc.strerror or exc})") from None
    if not _HEX_KEY.match(text):
        found = f"{len(text)} characters" if text else "an empty file"
        raise ConfigError(p, "", f"signing key must be exactly 64 hex digits (32 bytes); found {found}")
    return bytes.fromhex(text)


def _mavlink_of(mav: Any) -> FamdqMAVLink:
    """Accept a mavfile (with .mav) or the MAVLink object itself."""
    inner = getattr(mav, "mav", mav)
    if not isinstance(inner, dialect.MAVLink):
        raise TypeError(f"expected a famdq MAVLink object or a mavfile bound to one, got {type(inner).__name__}")
    return inner


def message_ids(names: Iterable[str]) -> frozenset[int]:
    """MAVLink message ids of the named messages (e.g. "HEARTBEAT"); unknown name -> ValueError."""
    ids = set()
    for name in names:
        msg_id = getattr(dialect, f"MAVLINK_MSG_ID_{str(name).upper()}", None)
        if msg_id is None:
            raise ValueError(f"allow_unsigned: unknown MAVLink message name {name!r}")
        ids.add(msg_id)
    return frozenset(ids)


def setup_signing(
    mav: Any,
    key: bytes,
    allow_unsigned: Iterable[str] = DEFAULT_ALLOW_UNSIGNED,
    *,
    link_id: int = 0,
    initial_timestamp: int | None = None,
) -> None:
    """Sign every outgoing frame with `key` (32 bytes) and drop unsigned or wrongly signed input.

    mav: a mavfile from `open_connection` or its `.mav`. allow_unsigned: names of messages that
    may arrive without a valid signature (HEARTBEAT, RADIO_STATUS by default). link_id: the
    signing link id (0-255) this end stamps. initial_timestamp: signing time in 10 µs units
    since 2015-01-01 (default: now, from the wall clock, as the protocol defines it).
    """
    m = _mavlink_of(mav)
    if not isinstance(key, (bytes, bytearray)) or len(key) != 32:
        raise ValueError("signing key must be 32 bytes (use load_signing_key for a 64-hex-digit file)")
    if not 0 <= int(link_id) <= 255:
        raise ValueError(f"signing link_id must be 0..255, got {link_id}")
    allowed = message_ids(allow_unsigned)
    counts = m.signing_counts

    def allow_unsigned_callback(mav_obj: Any, msg_id: int) -> bool:
        # Called for frames without a valid signature: unsigned ones, and signed ones that failed.
        failure, mav_obj.sig_failure = mav_obj.sig_failure, None
        if msg_id in allowed:
            counts["accepted_unsigned"] += 1
            return True
        counts["dropped_" + (failure or "unsigned")] += 1
        return False

    if initial_timestamp is None:
        initial_timestamp = int(max(time.time() - _SIGNING_EPOCH_UNIX_S, 0) * 100_000)
    m.signing.secret_key = bytes(key)
    m.signing.sign_outgoing = True
    m.signing.allow_unsigned_callback = allow_unsigned_callback
    m.signing.link_id = int(link_id)
    m.signing.timestamp = int(initial_timestamp)


def signing_stats(mav: Any) -> dict[str, int | bool]:
    """Counters of one link's signature handling: enabled, accepted_signed, accepted_unsigned,
    dropped_unsigned, dropped_bad_signature, dropped_replay (counts since the link opened)."""
    m = _mavlink_of(mav)
    stats: dict[str, int | bool] = {"enabled": m.signing.secret_key is not None}
    stats.update(m.signing_counts)
    return stats
