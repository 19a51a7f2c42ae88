"""A faster `parse_char` for the common case: whole, unsigned MAVLink 2 frames of known ids.

Owner: H12, S2-A. `parse_char(mav, data)` behaves as `mav.parse_char(data)` (pymavlink's MAVLink
object of the project dialect): it appends `data` to the parser's buffer and returns the next message
or None, keeping the rest buffered. A frame at the front of the buffer that is complete, MAVLink 2,
unsigned (incompat_flags 0), of an id the dialect knows and whose CRC (with its CRC_EXTRA) is right
is decoded here, with the same result as pymavlink's `decode` (fields, `_header`, `_msgbuf`,
`_payload`, `_crc`, `_signed`, every attribute its constructor sets; the parser's counters and
receive callback). Everything else — a bad prefix, a partial frame, MAVLink 1, a signed frame or a
parser with a signing key, an unknown id, a CRC error, a length pymavlink would refuse — goes to
pymavlink's own parser untouched, so its BAD_DATA reasons and resync behaviour
(famdq_link.link.frame_reader) are unchanged.

    parse_char(mav, data) -> message | None     one message, as mav.parse_char
    parse_all(mav, data) -> list                every message now parseable, as mav.parse_buffer (but [] not None)
    parse_clean(mav, data) -> list              the run of clean frames at the front; stops before the
                                                first one pymavlink's parser must see (damage, signing…)
    has_clean_frame(mav) -> bool                a clean, complete frame waits at the front of the buffer

How a message is built: per class, once, a small function generated from the class's metadata
(`orders`, `lengths`, `fieldnames`) sets the attributes pymavlink's constructor would set, in the
same order, on `cls.__new__(cls)` — no per-field loop, no header constructor. Classes whose
constructor does more than assign (char[] fields: STATUSTEXT decodes its text) are built by calling
the constructor with the same arguments as pymavlink's decode. tests/test_fastparse.py compares every
attribute with pymavlink's for random payloads of every message of the dialect.

Why: in lock-step the FCs and links decode ≈ 1000 frames per simulated second; pymavlink's generic
decode is ≈ 8 µs a frame here, almost all Python object overhead.
"""

from __future__ import annotations

from famdq_link.mavlink import famdq as dialect

_MAP = dialect.mavlink_map
_Header = dialect.MAVLink_header
_x25crc = dialect.x25crc
_mcrf4xx = getattr(dialect, "mcrf4xx", None)
_new = object.__new__
_decoders: dict = {}                       # msg id → (unpack_from, unpack, size, crc_extra byte, build)


def _crc_of(body, extra: bytes) -> int:
    """X.25 CRC of frame bytes 1..−2 plus the CRC_EXTRA byte (pymavlink's x25crc)."""
    if _mcrf4xx is not None:
        return _mcrf4xx(extra, _mcrf4xx(body, 0xFFFF))
    return _x25crc(bytes(body) + extra).crc


def _make_build(msgtype):
    """`build(t, msgbuf, mlen, crc) -> message` for unpacked tuple `t` (see module docstring)."""
    order_map, len_map = msgtype.orders, msgtype.lengths
    fmt_items = []                                     # per field (fieldnames order): expression over t
    if sum(len_map) == len(len_map):
        fmt_items = [f"t[{o}]" for o in order_map]
    else:
        for order in order_map:
            tip, n = sum(len_map[:order]), len_map[order]
            fmt_items.append(f"t[{tip}]" if n == 1 else f"[{', '.join(f't[{tip + j}]' for j in range(n))}]")
    head = ("    h = _new(_Header)\n    hd = _htmpl.copy()\n    hd['mlen'] = mlen\n    hd['seq'] = msgbuf[4]\n"
            "    hd['srcSystem'] = msgbuf[5]\n    hd['srcComponent'] = msgbuf[6]\n    hd['compat_flags'] = msgbuf[3]\n"
            "    h.__dict__ = hd\n")
    if "s" in msgtype.unpacker.format:
        # char[] fields: bytes from struct, NUL-trimmed as pymavlink's decode; its constructor decodes them.
        args = [f"_strip({e})" if e.startswith("t[") else e for e in fmt_items]
        body = (f"    m = _cls({', '.join(args)})\n"
                "    m._signed = False\n    m._msgbuf = msgbuf\n    m._payload = msgbuf[6:-2]\n"
                "    m._crc = crc\n    m._header = h\n    return m\n")
    else:
        # A copy of a template with every key in pymavlink's order (presized), then stores: measured the
        # cheapest way to fill an instance dict here (a 20-key literal costs three times as much).
        stores = "".join(f"    d[{name!r}] = {e}\n" for name, e in zip(msgtype.fieldnames, fmt_items))
        body = ("    d = _tmpl.copy()\n    d['_header'] = h\n    d['_payload'] = msgbuf[6:-2]\n"
                "    d['_msgbuf'] = msgbuf\n    d['_crc'] = crc\n" + stores
                + "    m = _new(_cls)\n    m.__dict__ = d\n    return m\n")
    src = "def build(t, msgbuf, mlen, crc):\n" + head + body
    tmpl = {"_header": None, "_payload": None, "_msgbuf": None, "_crc": None, "_fieldnames": msgtype.fieldnames,
            "_type": msgtype.msgname, "_signed": False, "_link_id": None, "_instances": None,
            "_instance_field": msgtype.instance_field, "_instance_offset": msgtype.instance_offset}
    tmpl.update(dict.fromkeys(msgtype.fieldnames))
    htmpl = {"mlen": 0, "seq": 0, "srcSystem": 0, "srcComponent": 0, "msgId": int(msgtype.id),
             "incompat_flags": 0, "compat_flags": 0}
    namespace = {"_cls": msgtype, "_new": _new, "_Header": _Header, "_tmpl": tmpl, "_htmpl": htmpl,
                 "_strip": _strip}
    exec(compile(src, f"<famdq fastparse {msgtype.msgname}>", "exec"), namespace)
    return namespace["build"]


def _strip(value):
    """pymavlink's decode: bytes fields lose their trailing NULs (other values pass)."""
    return value.rstrip(b"\x00") if isinstance(value, bytes) else value


def _decoder(msg_id: int):
    msgtype = _MAP.get(msg_id)
    if msgtype is None:
        return None
    u = msgtype.unpacker
    dec = (u.unpack_from, u.unpack, u.size, bytes((msgtype.crc_extra,)), _make_build(msgtype))
    _decoders[msg_id] = dec
    return dec


def _fast(mav):
    """The clean frame at the front of mav's buffer decoded (parser state advanced), or None when
    there is none (nothing touched: pymavlink's parser must look at what is there)."""
    buf = mav.buf
    i = mav.buf_index
    n = len(buf) - i
    if n < 12 or buf[i] != 0xFD or buf[i + 2] != 0 or mav.signing.secret_key is not None:
        return None
    mlen = buf[i + 1]
    total = mlen + 12
    if n < total:
        return None
    msg_id = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
    dec = _decoders.get(msg_id) or _decoder(msg_id)
    if dec is None:
        return None
    unpack_from, unpack, size, extra, build = dec
    msgbuf = buf[i:i + total]
    crc = msgbuf[-2] | (msgbuf[-1] << 8)
    if _crc_of(msgbuf[1:-2], extra) != crc and not dialect.MAVLINK_IGNORE_CRC:
        return None                                     # pymavlink reports it (BAD_DATA, its reason)
    try:
        if mlen >= size:
            t = unpack_from(msgbuf, 10)
        else:                                           # MAVLink 2 trims trailing zeros
            t = unpack(bytes(msgbuf[10:10 + mlen]) + bytes(size - mlen))
        m = build(t, msgbuf, mlen, crc)
    except Exception:                                   # anything odd: pymavlink's path and its errors
        return None
    end = i + total
    mav.expected_length = 12                            # what pymavlink leaves after a v2 frame
    mav.have_prefix_error = False
    if end == len(buf):                                 # as parse_char: an empty buffer is freed
        mav.buf = bytearray()
        mav.buf_index = 0
    else:
        mav.buf_index = end
    mav.total_packets_received += 1
    if mav.callback is not None and mav.callback_args is not None and mav.callback_kwargs is not None:
        mav.callback(m, *mav.callback_args, **mav.callback_kwargs)
    return m


def _feed(mav, data) -> None:
    if data:
        mav.buf.extend(data)
        mav.total_bytes_received += len(data)


def parse_char(mav, data):
    """`mav.parse_char(data)` with the fast path described in the module docstring."""
    if data:
        mav.buf.extend(data)
        mav.total_bytes_received += len(data)
    if len(mav.buf) == mav.buf_index:
        return None                                     # pymavlink: nothing to parse either
    m = _fast(mav)
    return m if m is not None else mav.parse_char(b"")


def parse_all(mav, data, max_frames: int = 100_000) -> list:
    """Every message parseable now (at most max_frames), as pymavlink's `parse_buffer` (which
    returns None for none; this returns []). Damaged input gives its BAD_DATA entries as parse_char."""
    _feed(mav, data)
    out = []
    for _ in range(max_frames):
        m = parse_char(mav, b"")
        if m is None:
            break
        out.append(m)
    return out


def parse_clean(mav, data, max_frames: int = 100_000) -> list:
    """Append `data`, then decode the clean frames at the front of the buffer (module docstring) and
    stop before the first thing that is not one; that, and everything behind it, stays buffered for
    `parse_char` / pymavlink (so a caller that resyncs after a BAD_DATA sees the buffer it expects)."""
    _feed(mav, data)
    out = []
    for _ in range(max_frames):
        m = _fast(mav)
        if m is None:
            break
        out.append(m)
    return out


def has_clean_frame(mav) -> bool:
    """True when a complete unsigned MAVLink 2 frame of a known id starts the buffer (CRC unchecked)."""
    buf, i = mav.buf, mav.buf_index
    n = len(buf) - i
    return (n >= 12 and buf[i] == 0xFD and buf[i + 2] == 0 and n >= buf[i + 1] + 12
            and (buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)) in _MAP)
