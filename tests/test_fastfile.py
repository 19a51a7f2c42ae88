"""famdq_link.mavlink.fastfile: the lean post_message keeps the mavfile state pymavlink keeps; TransportMavfile
reads a batch with two transport reads; open_connection's UDP links are FastUdp and behave as mavudp."""

from __future__ import annotations

import os
import time

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402

from famdq_link.mavlink import dialect, local_port, open_connection  # noqa: E402
from famdq_link.mavlink.fastfile import FastUdp  # noqa: E402
from famdq_link.mavlink.transport import TransportMavfile  # noqa: E402


class _Pipe:
    """A byte transport: what is written is what read() returns; counts reads."""

    def __init__(self):
        self.data = bytearray()
        self.reads = 0

    def write(self, b):
        self.data.extend(b)
        return len(b)

    def read(self, n=None):
        self.reads += 1
        out, self.data = bytes(self.data), bytearray()
        return out

    def close(self):
        pass


class _StockPost(TransportMavfile):
    post_message = mavutil.mavfile.post_message        # pymavlink's own, for reference


class _Sink:
    def write(self, b):
        pass


def _stream() -> bytes:
    """Frames from several sources with sequence gaps, state-changing types, damage and an unknown id."""
    out = []
    for src, comp in ((1, 1), (2, 1), (1, 190), (ord("3"), ord("D"))):
        tx = dialect.MAVLink(_Sink(), src, comp)
        msgs = [
            tx.attitude_quaternion_encode(1000, 1, 0, 0, 0, 0.1, 0.2, 0.3, [0.0] * 4),
            tx.heartbeat_encode(2, 12, 0x81, 6 << 16, 4),
            tx.set_attitude_target_encode(2500, 1, 1, 0, [1, 0, 0, 0], 0, 0, 0, 0.5),
            tx.highres_imu_encode(123456, *([0.5] * 13), 7),
            tx.param_value_encode(b"FDQ_ATT_KR", 1.5, 9, 120, 3),
            tx.radio_status_encode(200, 190, 90, 80, 70, 0, 0),
            tx.system_time_encode(10**15, 4000),
        ]
        for k, m in enumerate(msgs):
            if k == 3:
                tx.seq = (tx.seq + 5) % 256                     # five frames lost before HIGHRES_IMU
            out.append(bytes(m.pack(tx)))
            tx.seq = (tx.seq + 1) % 256
    bad = bytearray(out[0])
    bad[-2] ^= 0x55                                             # a CRC error
    unknown = bytearray(out[1])
    unknown[7] = 0xEE                                           # an id the dialect does not know
    return b"".join(out[:5]) + bytes(bad) + bytes(unknown) + b"".join(out[5:])


def _state(f):
    st = {}
    for sysid, s in f.sysid_state.items():
        st[sysid] = ({k: (repr(v.to_dict()) if hasattr(v, "to_dict") else type(v).__name__)
                      for k, v in s.messages.items()}, s.flightmode, s.armed, s.mav_type, s.mav_autopilot)
    params = {k: dict(v.params) for k, v in f.param_state.items()}
    return st, params, dict(f.last_seq), f.mav_loss, f.mav_count, f.uptime, f.sysid, f.mav.total_packets_received


def _drain(f, limit=1000):
    got = []
    for _ in range(limit):
        m = f.recv_msg()
        if m is None:
            break
        got.append(m)
    return got


def test_lean_post_message_keeps_what_pymavlink_keeps():
    data = _stream()
    lean, stock = TransportMavfile(_Pipe()), _StockPost(_Pipe())
    for f in (lean, stock):
        f.mav.robust_parsing = True
        f.transport.write(data)
    got_lean, got_stock = _drain(lean), _drain(stock)
    assert [m.get_type() for m in got_lean] == [m.get_type() for m in got_stock]
    assert "BAD_DATA" in [m.get_type() for m in got_lean]
    assert _state(lean) == _state(stock)
    assert lean.mav_loss >= 15 and lean.messages is not None
    assert all(m._posted and abs(m._timestamp - time.time()) < 60 for m in got_lean)
    assert lean.timestamp == got_lean[-1]._timestamp
    lean.post_message(got_lean[0])                                   # posted twice: counted once
    assert _state(lean) == _state(stock)


def test_recv_match_conditions_see_the_lean_state():
    f = TransportMavfile(_Pipe())
    f.transport.write(_stream())
    m = f.recv_match(type="HIGHRES_IMU", condition="ATTITUDE_QUATERNION.rollspeed > 0.05", blocking=False)
    assert m is not None and m.get_type() == "HIGHRES_IMU"


def test_transport_reads_twice_per_batch_and_keeps_the_order():
    tx = dialect.MAVLink(_Sink(), 1, 1)
    frames = [bytes(tx.attitude_quaternion_encode(k, 1, 0, 0, 0, 0, 0, 0, [0.0] * 4).pack(tx)) for k in range(6)]
    for _ in frames:
        tx.seq += 1
    f = TransportMavfile(_Pipe())
    f.transport.write(b"".join(frames[:4]) + frames[4][:9])         # the 5th frame split across deliveries
    first = _drain(f)
    assert [m.time_boot_ms for m in first] == [0, 1, 2, 3] and f.transport.reads == 2
    f.transport.write(frames[4][9:] + frames[5])
    assert [m.time_boot_ms for m in _drain(f)] == [4, 5] and f.mav.buf_len() == 0
    assert f.recv_msg() is None


def test_udp_links_are_fastudp_and_count_losses():
    a = open_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    b = open_connection(f"udpout:127.0.0.1:{local_port(a)}", source_system=1)
    try:
        assert isinstance(a, FastUdp) and isinstance(b, FastUdp) and isinstance(a, mavutil.mavudp)
        assert a.udp_server and not b.udp_server
        for k in range(4):
            if k == 2:
                b.mav.seq += 3                                       # three "lost" frames
            b.mav.attitude_send(k, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
        b.mav.heartbeat_send(2, 12, 0, 0, 4)                          # a vehicle: the listener locks on
        seen = []
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and "HEARTBEAT" not in seen:
            m = a.recv_match(blocking=True, timeout=0.1)
            if m is not None:
                seen.append(m.get_type())
        assert seen == ["ATTITUDE"] * 4 + ["HEARTBEAT"]
        assert a.mav_loss == 3 and a.mav_count == 5 and a.messages["ATTITUDE"].time_boot_ms == 3
        assert a.sysid_state[1].messages["ATTITUDE"].roll == a.messages["ATTITUDE"].roll
        a.mav.heartbeat_send(6, 8, 0, 0, 4)                          # the listener answers its peer
        assert b.recv_match(type="HEARTBEAT", blocking=True, timeout=5.0) is not None
    finally:
        a.close()
        b.close()
