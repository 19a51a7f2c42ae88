"""Lean MAVLink 2 encoding of the hot messages: the frame built with one precompiled struct (issues 3, 4).

Owner: S2-A. `FastMAVLink` is the project's MAVLink class (signing.FamdqMAVLink) whose `<name>_send`
methods for the messages in `HOT_MESSAGES` write the frame without building a message object:
payload = the dialect class's own `unpacker.pack` over the arguments in wire order (arrays expanded
exactly as the generated `pack` does, `q[0], q[1], …`), MAVLink 2 trailing-zero truncation (at least
one byte kept), the 10-byte header with the link's `seq`, `srcSystem`, `srcComponent`, the X.25 CRC
with the message's CRC_EXTRA. Then, as pymavlink's `MAVLink.send`: `file.write(frame)`, `seq` + 1
mod 256, `total_packets_sent` + 1, `total_bytes_sent` + len(frame). The bytes are identical to
pymavlink's (tests/test_fastpack.py, random fields for every message here).

pymavlink's own path is taken, unchanged, whenever the lean one could differ: signing on
(`signing.sign_outgoing`), `force_mavlink1`, or no C CRC (fastcrc) installed. With a send callback
set (the .tlog recorder) the frame is still built here, and the callback gets the message object
pymavlink's send would pass: the constructor's object with `_payload`, `_header`, `_msgbuf` and `_crc`
as its `_pack` sets them. Out-of-range values fail in the same `struct.pack` call with the same values
as pymavlink's (struct.error / OverflowError), before seq or counters move.

Why: pymavlink's encode + pack + send is 4–7 µs of CPU a frame here, mostly Python object overhead
(message object, header object, bytearray appends); this path is 1.0–1.7 µs (`famdq bench --only
link_decode`, encode_* figures). The functions are generated once, at import, from each message
class's metadata (no hand copies); generating all of them costs ≈ 5 ms.
"""

from __future__ import annotations

import inspect
import re
import struct

from famdq_link.mavlink import famdq as dialect
from famdq_link.mavlink.signing import FamdqMAVLink

# The messages a flight encodes at rate (companion → FC and FC → companion/GCS); the rest stay on
# pymavlink's path (parameters, mission, logs… at most a few a second).
HOT_MESSAGES = (
    "SET_ATTITUDE_TARGET", "FAMDQ_MODULE_FF", "ODOMETRY", "COMMAND_LONG", "COMMAND_ACK", "HEARTBEAT",
    "TIMESYNC", "ATTITUDE", "ATTITUDE_QUATERNION", "HIGHRES_IMU", "SERVO_OUTPUT_RAW", "SYS_STATUS",
    "EXTENDED_SYS_STATE", "BATTERY_STATUS", "FAMDQ_LINK_STATS", "MESSAGE_INTERVAL",
)
# Not here on purpose: messages with char[] fields (STATUSTEXT, PARAM_VALUE, …) — their constructors
# decode the text and fail differently from struct.pack on a str, and none of them is sent at rate.

_HAVE_CRC = getattr(dialect, "mcrf4xx", None) is not None
_TOKEN = re.compile(r"(\d*)([xcbB?hHiIlLqQnNefdspP])")


def wire_items(cls) -> list[tuple[str, int]]:
    """(argument name, struct items) in wire order for message class `cls`: 0 = one scalar or one
    char[] string ('Ns'), k > 0 = a numeric array packed element by element (k items)."""
    tokens = _TOKEN.findall(cls.unpacker.format.lstrip("<>!=@"))
    if len(tokens) != len(cls.ordered_fieldnames):
        raise ValueError(f"{cls.msgname}: struct format {cls.unpacker.format!r} does not match its fields")
    out = []
    for name, alen, (count, code) in zip(cls.ordered_fieldnames, cls.array_lengths, tokens):
        if alen and code != "s":
            if int(count or 1) != alen:
                raise ValueError(f"{cls.msgname}.{name}: array of {alen} but struct code {count}{code}")
            out.append((name, alen))
        else:
            out.append((name, 0))
    return out


_HEAD = struct.Struct("<BBBBBBHB")           # the v2 header after its 0xFD marker
_CRC = struct.Struct("<H")
_mcrf4xx = dialect.mcrf4xx


def _make_send(cls, slow):
    """`<name>_send` for `cls`: same signature as pymavlink's `slow` method, lean body (module docstring)."""
    sig = inspect.signature(slow)
    params = [p for p in sig.parameters.values() if p.name not in ("self", "force_mavlink1")]
    names = [p.name for p in params]
    if sorted(names) != sorted(cls.fieldnames):
        raise ValueError(f"{cls.msgname}: {slow.__name__} arguments {names} are not its fields")
    defaults = {}
    head = []
    for p in params:
        if p.default is inspect.Parameter.empty:
            head.append(p.name)
        else:
            defaults[f"_d_{p.name}"] = p.default
            head.append(f"{p.name}=_d_{p.name}")
    if "s" in cls.unpacker.format:
        raise ValueError(f"{cls.msgname}: messages with char[] fields stay on pymavlink's path (HOT_MESSAGES)")
    items = []
    for name, k in wire_items(cls):
        items.extend([f"{name}[{j}]" for j in range(k)] if k else [name])
    mid = int(cls.id)
    src = (
        f"def {slow.__name__}(self, {', '.join(head)}, force_mavlink1=False):\n"
        f"    if force_mavlink1 or self.signing.sign_outgoing:\n"
        f"        return _slow(self, {', '.join(names)}, force_mavlink1=force_mavlink1)\n"
        f"    p = _pack({', '.join(items)})\n"
        f"    p = p.rstrip(b'\\x00') or p[:1]\n"
        f"    seq = self.seq\n"
        f"    body = _head(len(p), 0, 0, seq, self.srcSystem, self.srcComponent, {mid & 0xFFFF}, {mid >> 16}) + p\n"
        f"    crc = _mcrf4xx(body + _extra, 0xFFFF)\n"
        f"    frame = b'\\xfd' + body + _crc(crc)\n"
        f"    self.file.write(frame)\n"
        f"    self.seq = (seq + 1) % 256\n"
        f"    self.total_packets_sent += 1\n"
        f"    self.total_bytes_sent += len(frame)\n"
        f"    if self.send_callback is not None and self.send_callback_args is not None and self.send_callback_kwargs is not None:\n"
        f"        m = _cls({', '.join(names)})\n"
        f"        m._payload = p\n"
        f"        m._header = _Header({mid}, 0, 0, len(p), seq, self.srcSystem, self.srcComponent)\n"
        f"        m._msgbuf = bytearray(frame)\n"
        f"        m._crc = crc\n"
        f"        self.send_callback(m, *self.send_callback_args, **self.send_callback_kwargs)\n"
    )
    namespace = {"_slow": slow, "_cls": cls, "_Header": dialect.MAVLink_header, "_pack": cls.unpacker.pack,
                 "_head": _HEAD.pack, "_crc": _CRC.pack,
                 "_mcrf4xx": _mcrf4xx, "_extra": bytes((cls.crc_extra,)), **defaults}
    exec(compile(src, f"<famdq fastpack {cls.msgname}>", "exec"), namespace)
    fn = namespace[slow.__name__]
    fn.__doc__ = (slow.__doc__ or "") + "\n        (famdq fastpack: lean encoding, same bytes.)\n"
    fn.__wrapped_slow__ = slow
    return fn


def _class_of(name: str):
    cls = dialect.mavlink_map.get(getattr(dialect, f"MAVLINK_MSG_ID_{name}", None))
    if cls is None:
        raise ValueError(f"fastpack: {name} is not a message of the famdq dialect")
    return cls


class FastMAVLink(FamdqMAVLink):
    """FamdqMAVLink with lean `<name>_send` for HOT_MESSAGES (module docstring); everything else,
    receive side included, is FamdqMAVLink's."""


FAST_SENDERS: dict[str, str] = {}              # message name → method name, the lean ones installed
if _HAVE_CRC and float(dialect.WIRE_PROTOCOL_VERSION) == 2.0:
    for _name in HOT_MESSAGES:
        _cls = _class_of(_name)
        _method = f"{_name.lower()}_send"
        setattr(FastMAVLink, _method, _make_send(_cls, getattr(dialect.MAVLink, _method)))
        FAST_SENDERS[_name] = _method
