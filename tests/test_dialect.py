"""The famdq MAVLink dialect: reproducible generation, private ids, common messages, wire format."""

from __future__ import annotations

import os
import re
import struct

os.environ["MAVLINK20"] = "1"

from famdq_link.mavlink import dialect, regen


def test_committed_module_matches_xml():
    # The committed generated module is exactly what regen produces from famdq.xml.
    assert regen.main(["--check"]) == 0


def test_check_detects_a_stale_module(tmp_path, capsys):
    stale = tmp_path / "famdq.py"
    stale.write_text(regen.MODULE_PATH.read_text(encoding="utf-8").replace("FAMDQ_MODULE_FF", "FAMDQ_MODULE_XX", 1))
    assert regen.main(["--check", "--module", str(stale)]) == 1
    assert "stale" in capsys.readouterr().err


def test_regen_writes_an_identical_module(tmp_path):
    out = tmp_path / "famdq.py"
    assert regen.main(["--module", str(out)]) == 0
    assert out.read_bytes() == regen.MODULE_PATH.read_bytes()


def test_bad_xml_is_refused_with_a_message(tmp_path, capsys):
    bad = tmp_path / "bad.xml"
    # Reuses HEARTBEAT's id 0: mavparse must refuse the duplicate.
    bad.write_text(
        regen.XML_PATH.read_text(encoding="utf-8").replace('id="52500"', 'id="0"'), encoding="utf-8"
    )
    assert regen.main(["--check", "--xml", str(bad), "--module", str(tmp_path / "x.py")]) == 2
    assert "mavgen failed" in capsys.readouterr().err
    assert regen.main(["--xml", str(tmp_path / "missing.xml")]) == 2


def _ids_in_pymavlink_xmls() -> dict[int, str]:
    ids: dict[int, str] = {}
    for path in sorted(regen.pymavlink_xml_dir().glob("*.xml")):
        for msg_id, name in re.findall(r'<message id="(\d+)" name="(\w+)"', path.read_text(encoding="utf-8")):
            ids.setdefault(int(msg_id), f"{path.name}:{name}")
    return ids


def test_private_ids_collide_with_nothing_shipped():
    ours = {dialect.MAVLINK_MSG_ID_FAMDQ_MODULE_FF, dialect.MAVLINK_MSG_ID_FAMDQ_LINK_STATS}
    assert ours == {52500, 52501}
    shipped = _ids_in_pymavlink_xmls()
    assert len(shipped) > 300  # the scan really read the definitions (all.xml and friends)
    assert not ours & shipped.keys(), {i: shipped[i] for i in ours & shipped.keys()}


def test_every_common_message_is_in_the_dialect():
    from pymavlink.dialects.v20 import common

    assert len(common.mavlink_map) > 200
    for msg_id, cls in common.mavlink_map.items():
        ours = dialect.mavlink_map.get(msg_id)
        assert ours is not None, cls.msgname
        assert (ours.msgname, ours.crc_extra, ours.fieldnames) == (cls.msgname, cls.crc_extra, cls.fieldnames)


def _encoder():
    class Sink:
        def __init__(self):
            self.frames = []

        def write(self, buf):
            self.frames.append(bytes(buf))

    sink = Sink()
    return dialect.MAVLink(sink, srcSystem=255, srcComponent=190), sink


def test_module_ff_round_trip_and_wire_format():
    tx, sink = _encoder()
    axis = [0.0, 0.6, 0.8]
    z_c = [0.1, -0.2, -0.9746794344808963]
    tx.famdq_module_ff_send(123456, 1, 1, -0.3141592, axis, z_c)
    (frame,) = sink.frames
    assert frame[0] == 0xFD  # MAVLink 2
    assert int.from_bytes(frame[7:10], "little") == 52500
    # Wire order (MAVLink 2 sorts by size): uint32, floats, uint8 -> 4 + 4 + 12 + 12 + 1 + 1 = 34 bytes,
    # minus the zero bytes that MAVLink 2 truncates at the end (target_component = 1 is not zero).
    assert frame[1] == 34
    rx, _ = _encoder()
    msg = rx.parse_char(frame)
    assert msg.get_type() == "FAMDQ_MODULE_FF"
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (255, 190)
    assert (msg.time_boot_ms, msg.target_system, msg.target_component) == (123456, 1, 1)
    f32 = lambda v: struct.unpack("<f", struct.pack("<f", v))[0]  # noqa: E731
    assert msg.tau_ff_nm == f32(-0.3141592)
    assert msg.tau_axis_ned == [f32(v) for v in axis]
    assert msg.z_c_ned == [f32(v) for v in z_c]


def test_link_stats_round_trip():
    tx, sink = _encoder()
    tx.famdq_link_stats_send(10, 2, 1000, 7, 3, 2, 1, 450)
    rx, _ = _encoder()
    msg = rx.parse_char(sink.frames[0])
    assert msg.to_dict() == {
        "mavpackettype": "FAMDQ_LINK_STATS",
        "time_boot_ms": 10,
        "peer_system": 2,
        "packets_received": 1000,
        "packets_lost": 7,
        "unsigned_dropped": 3,
        "bad_signature_dropped": 2,
        "replay_dropped": 1,
        "rtt_us": 450,
    }


def test_common_messages_decode_through_the_dialect():
    tx, sink = _encoder()
    tx.heartbeat_send(dialect.MAV_TYPE_GCS, dialect.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    tx.set_attitude_target_send(5, 1, 1, 0b00000111, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.5)
    rx, _ = _encoder()
    types = [rx.parse_char(frame).get_type() for frame in sink.frames]
    assert types == ["HEARTBEAT", "SET_ATTITUDE_TARGET"]


def test_regen_check_as_a_command():
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "famdq_link.mavlink.regen", "--check"], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "up to date" in done.stdout
