"""famdq_link.mavlink.fastpack.FastMAVLink writes exactly pymavlink's bytes for every lean message (random
fields, hypothesis), keeps seq and the sent counters as pymavlink does, fails alike on out-of-range
values, and leaves signing, send callbacks and MAVLink 1 to pymavlink's own path."""

import math
import os
import struct

os.environ["MAVLINK20"] = "1"

import pytest  # noqa: E402
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from famdq_link.mavlink import famdq as dialect  # noqa: E402
from famdq_link.mavlink import fastpack  # noqa: E402
from famdq_link.mavlink.fastpack import FAST_SENDERS, FastMAVLink, wire_items  # noqa: E402
from famdq_link.mavlink.signing import FamdqMAVLink  # noqa: E402

_INT_RANGES = {"uint8_t": (0, 2**8 - 1), "int8_t": (-2**7, 2**7 - 1), "uint16_t": (0, 2**16 - 1),
               "int16_t": (-2**15, 2**15 - 1), "uint32_t": (0, 2**32 - 1), "int32_t": (-2**31, 2**31 - 1),
               "uint64_t": (0, 2**64 - 1), "int64_t": (-2**63, 2**63 - 1)}


class _Sink:
    def __init__(self):
        self.frames = []

    def write(self, b):
        self.frames.append(bytes(b))
        return len(b)


def _cls(name):
    return dialect.mavlink_map[getattr(dialect, f"MAVLINK_MSG_ID_{name}")]


def _field_strategies(cls, out_of_range=False):
    """Per argument (fieldnames order): a hypothesis strategy of values a caller might pass."""
    alen = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    out = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
        n = alen[name]
        if ftype == "char":
            s = st.binary(max_size=max(n, 1))
        elif ftype in ("float", "double"):
            s = st.floats(width=32 if ftype == "float" else 64)
            if out_of_range and ftype == "float":
                s = st.one_of(s, st.floats(min_value=3.5e38, max_value=1e300), st.just("x"))
        else:
            lo, hi = _INT_RANGES[ftype]
            s = st.integers(lo, hi)
            if out_of_range:
                s = st.one_of(s, st.integers(hi + 1, hi + 1000), st.integers(lo - 1000, lo - 1), st.just(1.5))
        if n and ftype != "char":
            s = st.lists(s, min_size=n, max_size=n)
        out.append(s)
    return out


def _run(mav_cls, method, args, seq, configure=None):
    sink = _Sink()
    mav = mav_cls(sink, 245, 191)
    mav.seq = seq
    if configure:
        configure(mav)
    try:
        getattr(mav, method)(*args)
        err = None
    except Exception as exc:                  # both sides must fail alike
        err = (type(exc).__name__, str(exc))
    return sink.frames, err, mav.seq, mav.total_packets_sent, mav.total_bytes_sent


def _same(name, args, seq, configure=None):
    method = FAST_SENDERS[name]
    slow = _run(FamdqMAVLink, method, args, seq, configure)
    fast = _run(FastMAVLink, method, args, seq, configure)
    assert fast == slow, name
    return fast


def test_every_hot_message_has_a_lean_sender():
    assert set(FAST_SENDERS) == set(fastpack.HOT_MESSAGES)
    for name, method in FAST_SENDERS.items():
        assert getattr(FastMAVLink, method) is not getattr(FamdqMAVLink, method), name


@pytest.mark.parametrize("name", fastpack.HOT_MESSAGES)
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_lean_bytes_equal_pymavlink_for_random_fields(name, data):
    cls = _cls(name)
    args = [data.draw(s) for s in _field_strategies(cls)]
    frames, err, seq, packets, nbytes = _same(name, args, data.draw(st.integers(0, 255)))
    assert err is None and len(frames) == 1 and packets == 1 and nbytes == len(frames[0])


@pytest.mark.parametrize("name", fastpack.HOT_MESSAGES)
@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_out_of_range_values_fail_as_pymavlink_and_change_nothing(name, data):
    cls = _cls(name)
    args = [data.draw(s) for s in _field_strategies(cls, out_of_range=True)]
    frames, err, seq, packets, _ = _same(name, args, 17)
    if err is not None:
        assert frames == [] and seq == 17 and packets == 0


def _callback_view(m):
    d = dict(vars(m))
    return repr(list(d.pop("_header").__dict__.items())), repr(sorted((k, repr(v)) for k, v in d.items()))


@pytest.mark.parametrize("name", ["SET_ATTITUDE_TARGET", "FAMDQ_MODULE_FF", "ODOMETRY", "HEARTBEAT", "COMMAND_LONG"])
@settings(max_examples=20, deadline=None)
@given(data=st.data())
def test_send_callback_gets_the_object_pymavlink_passes(name, data):
    """The .tlog recorder's hook: same bytes, and a message object with the same attributes."""
    args = [data.draw(s) for s in _field_strategies(_cls(name))]
    seen = {FamdqMAVLink: [], FastMAVLink: []}

    def hook(cls):
        return lambda mav: mav.set_send_callback(lambda m, tag: seen[cls].append((tag, m)), "tx")

    slow = _run(FamdqMAVLink, FAST_SENDERS[name], args, 9, hook(FamdqMAVLink))
    fast = _run(FastMAVLink, FAST_SENDERS[name], args, 9, hook(FastMAVLink))
    assert fast == slow
    (tag_a, a), = seen[FamdqMAVLink]
    (tag_b, b), = seen[FastMAVLink]
    assert tag_a == tag_b == "tx" and type(a) is type(b)
    assert _callback_view(a) == _callback_view(b)
    assert bytes(b.get_msgbuf()) == fast[0][0]


def test_char_field_messages_stay_on_pymavlink_path():
    assert not {"STATUSTEXT", "PARAM_VALUE", "PARAM_REQUEST_READ"} & set(FAST_SENDERS)
    assert FastMAVLink.statustext_send is FamdqMAVLink.statustext_send
    with pytest.raises(ValueError, match="char"):
        fastpack._make_send(_cls("STATUSTEXT"), dialect.MAVLink.statustext_send)


def test_trailing_zeros_are_trimmed_to_one_byte_and_seq_wraps():
    frames, err, seq, _, _ = _same("SET_ATTITUDE_TARGET", [0, 0, 0, 0, [0.0] * 4, 0.0, 0.0, 0.0, 0.0], 255)
    assert err is None and seq == 0
    assert frames[0][1] == 1 and len(frames[0]) == 13          # an all-zero payload keeps one byte


def test_default_arguments_are_pymavlink_defaults():
    frames, _, _, _, _ = _same("HEARTBEAT", [6, 8, 0, 0, 4], 3)   # mavlink_version defaults to 3
    assert frames[0][10 + 8] == 3


def test_signing_and_mavlink1_take_pymavlink_path():
    key = bytes(range(32))

    def signed(mav):
        mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.timestamp = key, True, 10**9

    args = [12, 1, 1, 0, [0.9, 0.1, -0.3, 0.2], 0.1, -0.2, 0.3, 0.55]
    frames, err, _, _, _ = _same("SET_ATTITUDE_TARGET", args, 5, signed)
    assert err is None and frames[0][2] & dialect.MAVLINK_IFLAG_SIGNED and len(frames[0]) > 13 + 13
    mav = FastMAVLink(_Sink(), 245, 191)
    mav.set_attitude_target_send(*args)
    slow = FamdqMAVLink(_Sink(), 245, 191)
    slow.seq = mav.seq
    slow.set_attitude_target_send(*args, force_mavlink1=True)
    mav.set_attitude_target_send(*args, force_mavlink1=True)
    assert mav.file.frames[1] == slow.file.frames[0] and mav.file.frames[1][0] == dialect.PROTOCOL_MARKER_V1


def test_lean_frames_decode_back_with_pymavlink():
    """Round trip through pymavlink's own parser: ids, fields, seq, source ids."""
    mav = FastMAVLink(_Sink(), 245, 191)
    mav.famdq_module_ff_send(77, 2, 1, 0.125, [0.0, 1.0, 0.0], [0.0, 0.0, -1.0])
    mav.odometry_send(123, 1, 8, 1.0, 2.0, -3.0, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, 0.3, math.nan, 0.0, 0.0,
                      [math.nan] + [0.0] * 20, [0.0] * 21, 0, 6, 100)
    rx = dialect.MAVLink(_Sink())
    msgs = rx.parse_buffer(b"".join(mav.file.frames))
    assert [m.get_type() for m in msgs] == ["FAMDQ_MODULE_FF", "ODOMETRY"]
    assert [m.get_seq() for m in msgs] == [0, 1] and {m.get_srcSystem() for m in msgs} == {245}
    assert msgs[0].tau_ff_nm == 0.125 and msgs[0].z_c_ned == [0.0, 0.0, -1.0]
    assert msgs[1].z == -3.0 and math.isnan(msgs[1].pose_covariance[0]) and msgs[1].quality == 100
    assert rx.total_receive_errors == 0


def test_wire_items_follow_the_struct_format():
    assert wire_items(_cls("SET_ATTITUDE_TARGET"))[:2] == [("time_boot_ms", 0), ("q", 4)]
    assert ("text", 0) in wire_items(_cls("STATUSTEXT"))                 # char[50]: one 's' item
    cls = _cls("SERVO_OUTPUT_RAW")
    items = wire_items(cls)
    assert sum(k or 1 for _, k in items) == len(cls.unpacker.unpack(bytes(cls.unpacker.size)))
    assert struct.calcsize(cls.unpacker.format) == cls.unpacker.size
