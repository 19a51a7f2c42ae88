"""famdq_link.mavlink.fastparse.parse_char gives exactly what pymavlink's parse_char gives: the same
messages (fields, header, raw bytes), the same BAD_DATA for damaged input, the same parser state."""

import math
import os
import random
import struct

os.environ["MAVLINK20"] = "1"

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from famdq_link.mavlink import famdq as mavlink  # noqa: E402
from famdq_link.mavlink import fastparse  # noqa: E402


class _Sink:
    def write(self, b):
        pass


def _frames(seed: int = 0) -> list[bytes]:
    """One of each message the project sends, trimmed payloads (zeros at the end) included."""
    tx = mavlink.MAVLink(_Sink(), 245, 191)
    tx.seq = seed % 256
    nan = math.nan
    msgs = [
        tx.set_attitude_target_encode(12, 1, 1, 0, [0.9, 0.1, -0.3, 0.2], 0.1, -0.2, 0.3, 0.55),
        tx.set_attitude_target_encode(0, 1, 1, 0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0),   # trimmed
        tx.famdq_module_ff_encode(5, 2, 1, 0.02, [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]),
        tx.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_ACTUATOR, 0, 0.25, nan, nan, nan, nan, nan, 0),
        tx.command_ack_encode(mavlink.MAV_CMD_DO_SET_ACTUATOR, 0),
        tx.heartbeat_encode(2, 12, 0x81, 6 << 16, 4),
        tx.statustext_encode(4, b"Preflight Fail: no setpoint stream", 0, 0),
        tx.param_value_encode(b"FDQ_ATT_KR", 1.5, 9, 120, 3),
        tx.attitude_quaternion_encode(1000, 0.9, 0.1, 0.2, 0.3, 0.01, 0.02, 0.03, [0.0] * 4),
        tx.odometry_encode(123456, 1, 8, 1.0, 2.0, -1.0, [1.0, 0.0, 0.0, 0.0], 0.1, 0.0, 0.0, nan, nan, nan,
                           [nan] + [0.0] * 20, [nan] + [0.0] * 20, 0, 6, 100),
        tx.timesync_encode(0, 123456789),
    ]
    return [bytes(m.pack(tx)) for m in msgs]


def _nan_free(v):
    """NaN → "nan" (NaN ≠ NaN would hide equal messages), into lists too."""
    if isinstance(v, list):
        return [_nan_free(x) for x in v]
    return "nan" if isinstance(v, float) and math.isnan(v) else v


def _describe(m):
    if m is None:
        return None
    t = m.get_type()
    if t == "BAD_DATA":
        return (t, bytes(m.data), m.reason)
    if t.startswith("UNKNOWN_"):
        return (t, bytes(m.data))
    h = m._header
    fields = {k: _nan_free(v) for k, v in m.to_dict().items()}
    return (t, fields, (h.msgId, h.incompat_flags, h.compat_flags, h.mlen, h.seq, h.srcSystem, h.srcComponent),
            bytes(m._msgbuf), bytes(m._payload), m._crc, m._signed)


def _state(mav):
    return (bytes(mav.buf[mav.buf_index:]), mav.expected_length, mav.total_packets_received,
            mav.total_bytes_received, mav.total_receive_errors, mav.have_prefix_error)


def _both(chunks, configure=None):
    out = []
    for fast in (False, True):
        mav = mavlink.MAVLink(_Sink(), 1, 1)
        mav.robust_parsing = True
        if configure:
            configure(mav)
        got = []
        for chunk in chunks:
            for k in range(200):
                data = chunk if k == 0 else b""
                try:
                    m = fastparse.parse_char(mav, data) if fast else mav.parse_char(data)
                except Exception as exc:        # both must raise alike too
                    got.append(("raised", type(exc).__name__, str(exc)))
                    break
                if m is None:
                    break
                got.append(_describe(m))
            got.append(_state(mav))
        out.append(got)
    return out


def test_every_project_message_decodes_identically():
    frames = _frames()
    slow, fast = _both([b"".join(frames)])
    assert slow == fast
    assert len([g for g in fast if g and g[0] not in ("BAD_DATA",)]) >= len(frames)


@settings(max_examples=150, deadline=None)
@given(st.data())
def test_damaged_and_split_streams_match_pymavlink(data):
    raw = bytearray(b"".join(_frames(data.draw(st.integers(0, 255)))))
    for _ in range(data.draw(st.integers(0, 4))):                 # bit flips anywhere (CRC, length, ids)
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] ^= 1 << data.draw(st.integers(0, 7))
    if data.draw(st.booleans()):                                  # junk in front or inside
        at = data.draw(st.integers(0, len(raw)))
        raw[at:at] = data.draw(st.binary(min_size=1, max_size=20))
    cuts = sorted(data.draw(st.lists(st.integers(0, len(raw)), max_size=6)))
    chunks = [bytes(raw[a:b]) for a, b in zip([0, *cuts], [*cuts, len(raw)])]
    slow, fast = _both(chunks)
    assert slow == fast


def test_signed_input_and_signing_parser_use_pymavlink():
    key = bytes(range(32))
    tx = mavlink.MAVLink(_Sink(), 245, 191)
    tx.signing.secret_key, tx.signing.sign_outgoing, tx.signing.timestamp = key, True, 1000
    signed = bytes(tx.heartbeat_encode(2, 12, 0, 0, 4).pack(tx))
    assert signed[2] & mavlink.MAVLINK_IFLAG_SIGNED
    slow, fast = _both([signed, _frames()[0]])
    assert slow == fast
    def with_key(mav):
        mav.signing.secret_key = key
    slow, fast = _both([signed, _frames()[0]], configure=with_key)
    assert slow == fast


def _frame_of(cls, payload: bytes, seq: int, src: tuple[int, int], compat: int = 0) -> bytes:
    """An unsigned MAVLink 2 frame of `cls` around a raw payload (trailing zeros trimmed), valid CRC."""
    p = payload.rstrip(b"\x00") or payload[:1]
    body = struct.pack("<BBBBBBHB", len(p), 0, compat, seq, src[0], src[1], cls.id & 0xFFFF, cls.id >> 16) + p
    crc = mavlink.x25crc(body + bytes((cls.crc_extra,))).crc
    return b"\xfd" + body + struct.pack("<H", crc)


def _attributes(m):
    """Every attribute of a message and of its header, in order, NaN-safe (repr)."""
    d = dict(vars(m))
    header = vars(d.pop("_header"))
    return repr(list(d.items())), repr(list(header.items())), type(m)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_every_dialect_message_builds_the_same_object_as_pymavlink(seed):
    """Random payload bytes (any float bit pattern, strings with and without NULs, trimmed payloads) for
    every message class of the dialect: the fast object has every attribute pymavlink's has, in the same
    order, with the same values."""
    rng = random.Random(seed)
    for cls in mavlink.mavlink_map.values():
        size = cls.unpacker.size
        payload = bytes(rng.getrandbits(8) if rng.random() < 0.8 else 0 for _ in range(size))
        if rng.random() < 0.5:
            payload = payload[: rng.randint(1, size)] + bytes(size)       # zeros to trim
        frame = _frame_of(cls, payload, rng.randint(0, 255), (7, 9), compat=rng.randint(0, 1))
        slow, fast = mavlink.MAVLink(_Sink(), 1, 1), mavlink.MAVLink(_Sink(), 1, 1)
        a = slow.parse_char(frame)
        b = fastparse.parse_char(fast, frame)
        assert _attributes(a) == _attributes(b), cls.msgname
        assert a.to_dict().keys() == b.to_dict().keys() and str(a) == str(b)
        assert (a.get_type(), a.get_srcSystem(), a.get_seq(), a.get_msgbuf()) == \
            (b.get_type(), b.get_srcSystem(), b.get_seq(), b.get_msgbuf())
        assert _state(slow) == _state(fast)


def test_parse_all_and_parse_clean():
    frames = _frames()
    bad = bytearray(frames[1])
    bad[-1] ^= 0xFF                                                   # CRC error in the second frame
    stream = frames[0] + bytes(bad) + frames[2] + frames[3][:7]        # … and a partial frame at the end
    mav = mavlink.MAVLink(_Sink(), 1, 1)
    mav.robust_parsing = True
    clean = fastparse.parse_clean(mav, stream)
    assert [m.get_type() for m in clean] == ["SET_ATTITUDE_TARGET"]     # stops before the damaged frame
    assert bytes(mav.buf[mav.buf_index:]) == bytes(bad) + frames[2] + frames[3][:7]
    assert fastparse.has_clean_frame(mav)                              # whole (its CRC is parse_char's business)
    ref = mavlink.MAVLink(_Sink(), 1, 1)
    ref.robust_parsing = True
    expect = [_describe(m) for m in ref.parse_buffer(stream)]
    got = [_describe(m) for m in clean + fastparse.parse_all(mav, b"")]
    assert got == expect and expect[1][0] == "BAD_DATA"
    assert _state(mav) == _state(ref)
    assert fastparse.parse_all(mav, b"") == [] and fastparse.parse_clean(mav, b"") == []
    assert fastparse.has_clean_frame(mav) is False
    fastparse.parse_clean(mav, frames[3][7:])
    assert mav.buf_len() == 0
