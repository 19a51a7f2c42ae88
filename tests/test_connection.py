"""open_connection over real loopback UDP: dialect round trips, signing, clear errors."""

from __future__ import annotations

import os
import time

os.environ["MAVLINK20"] = "1"

import pytest

from famdq_link.config import ConfigError
from famdq_link.mavlink import (
    FamdqMAVLink,
    dialect,
    load_signing_key,
    local_port,
    open_connection,
    parse_connection,
    signing_stats,
)

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))


def recv(m, type_, timeout_s=3.0):
    """First message of `type_` within timeout_s (bounded loop), else None."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = m.recv_match(type=type_, blocking=True, timeout=0.1)
        if msg is not None:
            return msg
    return None


def drain_until_heartbeat(m, timeout_s=3.0):
    """Read everything up to and including the next HEARTBEAT (the in-order end marker on loopback)."""
    seen = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = m.recv_match(blocking=True, timeout=0.1)
        if msg is None:
            continue
        seen.append(msg.get_type())
        if msg.get_type() == "HEARTBEAT":
            return seen
    raise AssertionError(f"no HEARTBEAT marker within {timeout_s} s; saw {seen}")


@pytest.fixture
def pair(request):
    """(listener, sender): a udpin on an ephemeral port and a udpout to it; closed afterwards."""
    opened = []

    def make(listen_key=None, send_key=None, **kw):
        a = open_connection("udpin:127.0.0.1:0", source_system=255, source_component=190, signing_key=listen_key, **kw)
        opened.append(a)
        b = open_connection(f"udpout:127.0.0.1:{local_port(a)}", source_system=1, signing_key=send_key, **kw)
        opened.append(b)
        return a, b

    yield make
    for m in opened:
        m.close()


def send_ff(m, tau=0.25):
    m.mav.famdq_module_ff_send(42, 255, 190, tau, [0.0, 1.0, 0.0], [0.0, 0.0, -1.0])


def heartbeat(m):
    m.mav.heartbeat_send(dialect.MAV_TYPE_QUADROTOR, dialect.MAV_AUTOPILOT_PX4, 0, 0, dialect.MAV_STATE_STANDBY)


def test_module_ff_round_trip_both_ways(pair):
    a, b = pair()
    assert isinstance(a.mav, FamdqMAVLink) and isinstance(b.mav, FamdqMAVLink)
    send_ff(b, tau=0.5)
    msg = recv(a, "FAMDQ_MODULE_FF")
    assert msg is not None
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 1)
    assert (msg.tau_ff_nm, msg.tau_axis_ned, msg.z_c_ned) == (0.5, [0.0, 1.0, 0.0], [0.0, 0.0, -1.0])
    assert msg.get_header().mlen > 0 and msg.get_msgbuf()[0] == 0xFD  # MAVLink 2
    # The listener answers the last sender; its frames carry its own ids.
    a.mav.famdq_link_stats_send(7, 1, 1, 0, 0, 0, 0, 140)
    back = recv(b, "FAMDQ_LINK_STATS")
    assert back is not None and back.rtt_us == 140
    assert (back.get_srcSystem(), back.get_srcComponent()) == (255, 190)
    # Sequence numbers advance per frame; recv_match's bookkeeping still works.
    seq_before = b.mav.seq
    for _ in range(3):
        send_ff(b)
    assert b.mav.seq == (seq_before + 3) % 256
    assert [recv(a, "FAMDQ_MODULE_FF") is not None for _ in range(3)] == [True] * 3
    assert a.mav_count == 4 and a.mav_loss == 0


def test_common_message_through_dialect_link(pair):
    a, b = pair()
    b.mav.set_attitude_target_send(9, 255, 190, 0b111, [0.7071068, 0.7071068, 0.0, 0.0], 0, 0, 0, 0.42)
    msg = recv(a, "SET_ATTITUDE_TARGET")
    assert msg is not None and abs(msg.thrust - 0.42) < 1e-6


def test_signed_link_accepts_signed_frames(pair):
    a, b = pair(listen_key=KEY, send_key=KEY)
    send_ff(b)
    msg = recv(a, "FAMDQ_MODULE_FF")
    assert msg is not None and msg.get_signed()
    stats = signing_stats(a)
    assert stats["enabled"] and stats["accepted_signed"] == 1
    assert stats["dropped_unsigned"] == stats["dropped_bad_signature"] == stats["dropped_replay"] == 0


def test_unsigned_frames_dropped_except_heartbeat(pair):
    a, b = pair(listen_key=KEY, send_key=None)
    send_ff(b)
    b.mav.command_long_send(255, 190, dialect.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    heartbeat(b)
    seen = drain_until_heartbeat(a)
    assert "FAMDQ_MODULE_FF" not in seen and "COMMAND_LONG" not in seen
    stats = signing_stats(a)
    assert stats["dropped_unsigned"] == 2 and stats["accepted_unsigned"] == 1
    assert stats["dropped_bad_signature"] == 0


def test_wrong_key_dropped(pair):
    a, b = pair(listen_key=KEY, send_key=OTHER_KEY)
    send_ff(b)
    send_ff(b)
    heartbeat(b)  # wrongly signed, but HEARTBEAT may pass (PX4 does the same)
    seen = drain_until_heartbeat(a)
    assert "FAMDQ_MODULE_FF" not in seen
    stats = signing_stats(a)
    assert stats["dropped_bad_signature"] == 2 and stats["accepted_signed"] == 0


def test_replayed_frame_dropped(pair):
    a, b = pair(listen_key=KEY, send_key=KEY)
    msg = b.mav.famdq_module_ff_encode(1, 255, 190, 0.1, [0.0, 1.0, 0.0], [0.0, 0.0, -1.0])
    b.mav.send(msg)
    captured = bytes(msg.get_msgbuf())
    assert recv(a, "FAMDQ_MODULE_FF") is not None
    b.write(captured)  # an attacker re-sends the recorded frame byte for byte
    heartbeat(b)
    seen = drain_until_heartbeat(a)
    assert "FAMDQ_MODULE_FF" not in seen
    assert signing_stats(a)["dropped_replay"] == 1


def test_forged_future_timestamp_does_not_block_the_genuine_sender(pair):
    a, b = pair(listen_key=KEY, send_key=KEY)
    # A forger (wrong key) stamps a timestamp an hour ahead, from the genuine sender's ids and link.
    forger = FamdqMAVLink(None, srcSystem=1, srcComponent=1)
    from famdq_link.mavlink import setup_signing

    setup_signing(forger, OTHER_KEY, initial_timestamp=b.mav.signing.timestamp + 360_000_000)
    forged = forger.famdq_module_ff_encode(1, 255, 190, 9.9, [0.0, 1.0, 0.0], [0.0, 0.0, -1.0])
    b.write(bytes(forged.pack(forger)))
    send_ff(b, tau=0.125)
    msg = recv(a, "FAMDQ_MODULE_FF")
    assert msg is not None and msg.tau_ff_nm == 0.125
    stats = signing_stats(a)
    assert stats["dropped_bad_signature"] == 1 and stats["accepted_signed"] == 1


def test_unsigned_receiver_reports_signing_off(pair):
    a, _ = pair()
    assert signing_stats(a)["enabled"] is False


def test_load_signing_key(tmp_path):
    path = tmp_path / "key.hex"
    path.write_text(KEY.hex().upper() + "\n")
    assert load_signing_key(path) == KEY


@pytest.mark.parametrize(
    "content, reason",
    [
        ("", "empty file"),
        ("abcd", "64 hex digits"),
        ("zz" * 32, "64 hex digits"),
        (KEY.hex() + "00", "64 hex digits"),
        (b"\xff\xfe" * 32, "not text"),
    ],
)
def test_bad_key_files(tmp_path, content, reason):
    path = tmp_path / "key.hex"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    with pytest.raises(ConfigError) as exc:
        load_signing_key(path)
    assert str(path) in str(exc.value) and reason in str(exc.value)


def test_missing_key_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_signing_key(tmp_path / "nope.hex")


@pytest.mark.parametrize(
    "conn",
    ["", "udpin:", "udpin:127.0.0.1", "udp:127.0.0.1:99999", "udpout:127.0.0.1:0", "tcp::5760", "ftp:host:21",
     "127.0.0.1:14550", "serial", "/dev/ttyUSB0,fast", "/dev/ttyS0,0"],
)
def test_bad_connection_strings(conn):
    with pytest.raises(ValueError) as exc:
        open_connection(conn, source_system=1)
    assert repr(conn) in str(exc.value)


def test_bad_string_lists_accepted_forms():
    with pytest.raises(ValueError, match="accepted forms: udpin:HOST:PORT"):
        parse_connection("bogus")
    with pytest.raises(ValueError):
        open_connection(12345, source_system=1)


def test_parse_connection_forms():
    assert parse_connection("udpin:127.0.0.1:14541") == ("udpin", "127.0.0.1", 14541)
    assert parse_connection("tcp:localhost:5760") == ("tcp", "localhost", 5760)
    assert parse_connection("/dev/pts/3") == ("serial", "/dev/pts/3", 0)
    assert parse_connection("/dev/ttyUSB0,57600") == ("serial", "/dev/ttyUSB0", 57600)


def test_absent_serial_device(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        open_connection("/dev/famdq-no-such-radio", source_system=1)


def test_bad_ids_and_names():
    with pytest.raises(ValueError, match="source_system"):
        open_connection("udpin:127.0.0.1:0", source_system=0)
    with pytest.raises(ValueError, match="unknown MAVLink message name"):
        open_connection("udpin:127.0.0.1:0", source_system=1, allow_unsigned=("HEARTBEET",))
    with pytest.raises(ValueError, match="32 bytes"):
        open_connection("udpin:127.0.0.1:0", source_system=1, signing_key=b"short")


def test_port_in_use_is_an_oserror_naming_the_string(pair):
    a, _ = pair()
    conn = f"udpin:127.0.0.1:{local_port(a)}"
    with pytest.raises(OSError, match="cannot open MAVLink connection"):
        open_connection(conn, source_system=1)


def test_tcp_round_trip():
    server = open_connection("tcpin:127.0.0.1:0", source_system=1)
    client = None
    try:
        client = open_connection(f"tcp:127.0.0.1:{local_port(server)}", source_system=255, source_component=190)
        send_ff(client, tau=-0.5)
        msg = recv(server, "FAMDQ_MODULE_FF")
        assert msg is not None and msg.tau_ff_nm == -0.5 and msg.get_srcSystem() == 255
        heartbeat(server)
        assert recv(client, "HEARTBEAT") is not None
    finally:
        server.close()
        if client is not None:
            client.close()


def test_signing_interoperates_with_stock_pymavlink():
    # A stock pymavlink peer (its own signer and checker, default dialect) and ours agree on signatures.
    from pymavlink import mavutil

    ours = open_connection("udpin:127.0.0.1:0", source_system=255, signing_key=KEY)
    stock = mavutil.mavlink_connection(f"udpout:127.0.0.1:{local_port(ours)}", source_system=1, source_component=1)
    try:
        stock.setup_signing(KEY, sign_outgoing=True, allow_unsigned_callback=lambda mav, msg_id: False)
        stock.mav.command_long_send(255, 0, dialect.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        cmd = recv(ours, "COMMAND_LONG")
        assert cmd is not None and cmd.get_signed() and signing_stats(ours)["accepted_signed"] == 1
        ours.mav.command_ack_send(dialect.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 1, 1)
        ack = recv(stock, "COMMAND_ACK")
        assert ack is not None and ack.get_signed() and stock.mav.signing.goodsig_count == 1
    finally:
        ours.close()
        stock.close()
