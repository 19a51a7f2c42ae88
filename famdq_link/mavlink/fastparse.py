"""A faster `parse_char` for the common case: whole, unsigned MAVLink 2 frames of known ids.

Owner: H12. `parse_char(mav, data)` behaves as `mav.parse_char(data)` (pymavlink's MAVLink object of
the project dialect): it appends `data` to the parser's buffer and returns the next message or None,
keeping the rest buffered. A frame at the front of the buffer that is complete, MAVLink 2, unsigned
(incompat_flags 0), of an id the dialect knows and whose CRC (with its CRC_EXTRA) is right is decoded
here, with the same result as pymavlink's `decode` (fields, `_header`, `_msgbuf`, `_payload`, `_crc`,
`_signed`; the parser's counters and receive callback). Everything else — a bad prefix, a partial
frame, MAVLink 1, a signed frame or a parser with a signing key, an unknown id, a CRC error, a length
pymavlink would refuse — goes to pymavlink's own parser untouched, so its BAD_DATA reasons and
resync behaviour (famdq_link.link.frame_reader) are unchanged.

Why: in lock-step the FCs and links decode ≈ 1000 frames per simulated second; pymavlink's generic
path (per-call buffer bookkeeping, per-decode layout computation) costs about twice the work that a
frame needs (measured in the commit adding this file).
"""

from __future__ import annotations

from famdq_link.mavlink import famdq as dialect

_V2 = dialect.PROTOCOL_MARKER_V2
_HEADER_V2 = dialect.HEADER_LEN_V2                       # 10 bytes
_MAP = dialect.mavlink_map
_Header = dialect.MAVLink_header
_x25crc = dialect.x25crc
_plans: dict = {}                                        # message class → (flat, layout, has_bytes)


def _plan(msgtype):
    """How pymavlink's decode turns the unpacked tuple into the constructor's arguments, per type."""
    order_map, len_map = msgtype.orders, msgtype.lengths
    if sum(len_map) == len(len_map):
        plan = (True, tuple(order_map))
    else:
        plan = (False, tuple((sum(len_map[:order]), len_map[order]) for order in order_map))
    _plans[msgtype] = plan
    return plan


def parse_char(mav, data):
    """`mav.parse_char(data)` with the fast path described in the module docstring."""
    buf = mav.buf
    if data:
        buf.extend(data)
        mav.total_bytes_received += len(data)
    i = mav.buf_index
    n = len(buf) - i
    if n == 0:
        return None                                      # pymavlink: nothing to parse either
    if n < _HEADER_V2 + 2 or buf[i] != _V2 or buf[i + 2] != 0 or mav.signing.secret_key is not None:
        return mav.parse_char(b"")
    mlen = buf[i + 1]
    total = mlen + _HEADER_V2 + 2
    if n < total:
        return mav.parse_char(b"")
    msg_id = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
    msgtype = _MAP.get(msg_id)
    if msgtype is None:
        return mav.parse_char(b"")
    msgbuf = buf[i:i + total]
    crc = msgbuf[-2] | (msgbuf[-1] << 8)
    crcbuf = msgbuf[1:-2]
    crcbuf.append(msgtype.crc_extra)
    if _x25crc(crcbuf).crc != crc and not dialect.MAVLINK_IGNORE_CRC:
        return mav.parse_char(b"")                       # pymavlink reports it (BAD_DATA, its reason)
    unpacker = msgtype.unpacker
    csize = unpacker.size
    payload = msgbuf[_HEADER_V2:-2]
    if len(payload) < csize:
        payload.extend(bytes(csize - len(payload)))     # MAVLink 2 trims trailing zeros
    try:
        t = unpacker.unpack(payload[:csize])
        flat, layout = _plans.get(msgtype) or _plan(msgtype)
        if flat:
            args = [t[o] for o in layout]
        else:
            args = []
            for tip, length in layout:
                field = t[tip]
                args.append(field if length == 1 or isinstance(field, bytes) else list(t[tip:tip + length]))
        for k, v in enumerate(args):
            if isinstance(v, bytes):
                args[k] = v.rstrip(b"\x00")
        m = msgtype(*args)
    except Exception:                                    # anything odd: pymavlink's path and its errors
        return mav.parse_char(b"")
    m._signed = False
    m._msgbuf = msgbuf
    m._payload = msgbuf[6:-2]                            # as pymavlink's decode (its offset, not ours)
    m._crc = crc
    m._header = _Header(msg_id, 0, msgbuf[3], mlen, msgbuf[4], msgbuf[5], msgbuf[6])
    mav.buf_index = i + total
    mav.expected_length = _HEADER_V2 + 2                # what pymavlink leaves after a v2 frame
    mav.have_prefix_error = False
    if mav.buf_index == len(buf):                        # as parse_char: an empty buffer is freed
        mav.buf = bytearray()
        mav.buf_index = 0
    mav.total_packets_received += 1
    if mav.callback is not None and mav.callback_args is not None and mav.callback_kwargs is not None:
        mav.callback(m, *mav.callback_args, **mav.callback_kwargs)
    return m
