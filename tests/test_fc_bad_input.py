"""Bad input to the emulated module FC: random bytes, corrupted and truncated frames, NaN/Inf and
out-of-range setpoints, unknown commands, bad parameter files. It keeps running, answers what it
can, refuses the rest with a reason, and counts."""

import math
import os
import socket
import time

os.environ["MAVLINK20"] = "1"

import numpy as np
import pytest

from famdq_link.clock import WallClock
from famdq_link.config import ConfigError
from famdq_link.frames import rot_x
from famdq_link.mavlink import famdq as mavlink
from famdq_link.mavlink.connection import local_port, open_connection
from famdq_link.vehicle import load_vehicle
from famdq_sitl.fc_runner import FCRunner, LockstepRig
from famdq_sitl.module_fc import ModuleFC

VEH = load_vehicle()
NAN, INF = float("nan"), float("inf")


@pytest.fixture
def rig(tmp_path):
    r = LockstepRig(VEH, 1, state_dir=tmp_path / "state")
    r.step(0.1)
    yield r
    r.close()


def still_answers(rig):
    """A client retries (a byte stream may still be inside a bogus frame's length): ≥ 1 answer of 3."""
    rig.inbox.clear()
    for _ in range(3):
        rig.gcs.mav.param_request_read_send(1, 1, b"FDQ_ATT_KR", -1)
        rig.step(0.35)
    pv = rig.take("PARAM_VALUE")
    assert 1 <= len(pv) <= 3 and all(math.isclose(p.param_value, 0.06, rel_tol=1e-6) for p in pv)
    assert rig.take("HEARTBEAT")


def frame(rig, msg):
    return msg.pack(rig.gcs.mav)


def arm_frame(rig):
    return frame(rig, rig.gcs.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 21196, 0, 0, 0, 0, 0))


def test_random_bytes_are_survived_and_counted(rig):
    rng = np.random.default_rng(7)
    for _ in range(200):
        rig.raw.write(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes())
        rig.step()
    # random bytes with MAVLink start markers salted in, so the parser tries (and fails) real frames
    for _ in range(100):
        junk = bytearray(rng.integers(0, 256, 60, dtype=np.uint8).tobytes())
        junk[0] = 0xFD
        rig.raw.write(bytes(junk))
        rig.step()
    c = rig.fc.counters
    assert c["rx_bad_crc"] + c["rx_bad_data"] > 0
    assert not rig.fc.armed
    still_answers(rig)


def test_corrupted_and_truncated_frames_change_nothing(rig):
    good = arm_frame(rig)
    bad = bytearray(good)
    bad[12] ^= 0x55                               # payload bit flips → CRC mismatch
    rig.raw.write(bytes(bad))
    rig.step()
    assert rig.fc.counters["rx_bad_crc"] >= 1 and not rig.fc.armed and rig.take("COMMAND_ACK") == []
    rig.raw.write(good[: len(good) // 2])        # truncated, then good traffic
    rig.step()
    for _ in range(3):
        rig.raw.write(frame(rig, rig.gcs.mav.heartbeat_encode(6, 8, 0, 0, 0)))
    rig.step()
    assert not rig.fc.armed
    still_answers(rig)
    rig.raw.write(arm_frame(rig))                # an intact one still works afterwards
    rig.step()
    assert rig.fc.armed


@pytest.mark.parametrize("field,value", [
    ("thrust", NAN), ("thrust", INF), ("thrust", 1.5), ("thrust", -0.1),
    ("q", (NAN, 0, 0, 0)), ("q", (INF, 0, 0, 0)), ("q", (0, 0, 0, 0)), ("q", (2.0, 0, 0, 0)),
    ("rate", NAN), ("rate", 1e3),
])
def test_bad_setpoints_dropped_and_counted(rig, field, value):
    rig.setpoint(rot_x(0.1), thrust=0.3, mask=0)
    rig.step()
    before = (rig.fc.sp_R_wi_d.copy(), rig.fc.sp_thrust_n, rig.fc.counters["rx_setpoints"])
    q = [1.0, 0.0, 0.0, 0.0] if field != "q" else list(value)
    thrust = value if field == "thrust" else 0.3
    rate = value if field == "rate" else 0.0
    rig.gcs.mav.set_attitude_target_send(0, 1, 1, 0, q, rate, 0.0, 0.0, thrust)
    rig.step()
    c = rig.fc.counters
    assert c["rx_nonfinite"] + c["rx_out_of_range"] == 1
    assert np.allclose(rig.fc.sp_R_wi_d, before[0]) and rig.fc.sp_thrust_n == before[1]
    assert c["rx_setpoints"] == before[2]
    # a NaN in an *ignored* field is fine (type_mask): rates ignored, thrust ignored
    rig.gcs.mav.set_attitude_target_send(0, 1, 1, 0b111 | 64, [1.0, 0, 0, 0], NAN, NAN, NAN, NAN)
    rig.step()
    assert rig.fc.counters["rx_setpoints"] == before[2] + 1


def test_bad_feed_forward_dropped(rig):
    rig.gcs.mav.famdq_module_ff_send(0, 1, 1, NAN, [0, 1, 0], [0, 0, -1])
    rig.gcs.mav.famdq_module_ff_send(0, 1, 1, 0.01, [0, 1, 0], [0, 0, 0])       # zero axis
    rig.gcs.mav.famdq_module_ff_send(0, 1, 1, 100.0, [0, 1, 0], [0, 0, -1])     # absurd torque
    rig.step()
    c = rig.fc.counters
    assert c["rx_nonfinite"] == 1 and c["rx_out_of_range"] == 2 and c["rx_ff"] == 0 and rig.fc.ff_t_s is None


def test_unknown_and_malformed_commands_refused_with_reason(rig):
    assert rig.command(31999, 1, 2, 3) == mavlink.MAV_RESULT_UNSUPPORTED
    assert rig.fc.counters["rx_unknown_cmd"] == 1
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, NAN) == mavlink.MAV_RESULT_DENIED
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 3) == mavlink.MAV_RESULT_DENIED
    assert rig.command(mavlink.MAV_CMD_DO_SET_MODE, NAN, 6, 0) == mavlink.MAV_RESULT_DENIED
    assert rig.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 42, 0) == mavlink.MAV_RESULT_DENIED
    assert rig.command(mavlink.MAV_CMD_DO_SET_SERVO, 9, INF) == mavlink.MAV_RESULT_DENIED
    assert rig.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, NAN, 1000) == mavlink.MAV_RESULT_DENIED
    texts = rig.texts()
    assert len(texts) >= 6 and all(t for t in texts)
    assert not rig.fc.armed and rig.fc.mode_name == "AUTO.LOITER"
    # commands for another system are not ours to answer
    rig.gcs.mav.command_long_send(7, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 21196, 0, 0, 0, 0, 0)
    rig.step()
    assert rig.take("COMMAND_ACK") == [] and not rig.fc.armed and rig.fc.counters["rx_not_for_us"] == 1


def test_bad_param_values_refused(rig):
    for value in (NAN, INF, -1.0):
        rig.gcs.mav.param_set_send(1, 1, b"FDQ_ATT_KR", value, mavlink.MAV_PARAM_TYPE_REAL32)
    rig.step()
    echoes = rig.take("PARAM_VALUE")
    assert len(echoes) == 3 and all(math.isclose(e.param_value, 0.06, rel_tol=1e-6) for e in echoes)
    assert rig.fc.counters["param_set_refused"] == 3 and math.isclose(rig.fc.ctrl.k_R, 0.06, rel_tol=1e-6)


def test_nonfinite_imu_sample_never_nans_out(rig):
    u = rig.fc.control_step(np.full((3, 3), NAN), np.zeros(3), 0.004)
    assert np.all(np.isfinite(u)) and rig.fc.counters["imu_nonfinite"] == 1
    u = rig.fc.control_step(np.eye(3), np.array([INF, 0, 0]), 0.004)
    assert np.all(np.isfinite(u)) and rig.fc.counters["imu_nonfinite"] == 2


def test_malformed_params_file_names_the_line(tmp_path):
    bad = tmp_path / "module1.params"
    bad.write_text("# header\n1\t1\tFDQ_ATT_KR\t0.07\t9\n1\t1\tFDQ_ATT_KW\tabc\t9\n")
    with pytest.raises(ConfigError) as e:
        LockstepRig(VEH, 1, params_path=bad, state_dir=tmp_path / "s")
    assert "module1.params" in str(e.value) and "3" in str(e.value) and "FDQ_ATT_KW" in str(e.value)
    wrong_sys = tmp_path / "m.params"
    wrong_sys.write_text("2\t1\tFDQ_ATT_KR\t0.07\t9\n")
    with pytest.raises(ConfigError, match="system"):
        LockstepRig(VEH, 1, params_path=wrong_sys, state_dir=tmp_path / "s")


def test_corrupt_persisted_state_is_ignored_with_a_warning(tmp_path):
    state = tmp_path / "state"
    state.mkdir()
    (state / "module1_params.params").write_text("1\t1\tFDQ_ATT_KR\tnot-a-number\t9\n")
    rig = LockstepRig(VEH, 1, state_dir=state)
    try:
        assert math.isclose(rig.fc.params["FDQ_ATT_KR"], 0.06, rel_tol=1e-6)
        rig.step(0.01)
        assert any("ignored" in t for t in rig.texts())
    finally:
        rig.close()


def test_random_datagrams_over_real_udp(tmp_path):
    gcs = open_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    fc = ModuleFC(1, VEH, f"udpout:127.0.0.1:{local_port(gcs)}", WallClock(), state_dir=tmp_path / "u")
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = np.random.default_rng(3)
    try:
        with FCRunner([fc]) as runner:
            assert gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=5) is not None
            fc_port = runner.call(lambda: local_port(fc.link))      # bound once it has sent
            for _ in range(300):
                junk.sendto(rng.integers(0, 256, int(rng.integers(1, 500)), dtype=np.uint8).tobytes(), ("127.0.0.1", fc_port))
            time.sleep(0.2)
            pv = None
            for _ in range(5):           # the parser may still be inside a bogus frame: retry, as clients do
                gcs.mav.param_request_read_send(1, 1, b"MAV_TYPE", -1)
                pv = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.0)
                if pv is not None:
                    break
            assert pv is not None and pv.param_id == "MAV_TYPE"
            assert runner.call(lambda: fc.counters["rx_bad_crc"] + fc.counters["rx_bad_data"]) > 0
            assert not runner.errors
    finally:
        junk.close()
        gcs.close()


def test_long_statustext_is_chunked_and_other_components_ignored(rig):
    rig.fc.statustext(4, "x" * 120)
    rig.step()
    chunks = [m for m in rig.take("STATUSTEXT") if m.text.startswith("x")]
    assert [len(c.text) for c in chunks] == [50, 50, 20]
    assert len({c.id for c in chunks}) == 1 and chunks[0].id != 0 and [c.chunk_seq for c in chunks] == [0, 1, 2]
    rig.gcs.mav.command_long_send(1, 100, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 21196, 0, 0, 0, 0, 0)   # a camera
    rig.step()
    assert rig.take("COMMAND_ACK") == [] and not rig.fc.armed and rig.fc.counters["rx_not_for_us"] == 1
