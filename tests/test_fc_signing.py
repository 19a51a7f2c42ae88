"""MAVLink 2 signing on the emulated module FC: unsigned, wrongly signed and replayed packets change
nothing and are counted; HEARTBEAT may pass unsigned; everything the FC sends is signed."""

import math
import os

os.environ["MAVLINK20"] = "1"

import pytest

from famdq_link.mavlink import famdq as mavlink
from famdq_link.mavlink.signing import setup_signing
from famdq_link.vehicle import load_vehicle
from famdq_sitl.fc_runner import LockstepRig

VEH = load_vehicle()
KEY = bytes(range(32))
WRONG = bytes(32 - i for i in range(32))


@pytest.fixture
def rig(tmp_path):
    r = LockstepRig(VEH, 1, state_dir=tmp_path / "state", signing_key=KEY)      # ground peer unsigned for now
    r.step(0.1)
    yield r
    r.close()


def test_unsigned_arm_and_param_set_change_nothing(rig):
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196) is None         # dropped: no ACK
    assert not rig.fc.armed
    rig.gcs.mav.param_set_send(1, 1, b"FDQ_ATT_KR", 0.09, mavlink.MAV_PARAM_TYPE_REAL32)
    rig.step()
    assert rig.take("PARAM_VALUE") == []
    assert math.isclose(rig.fc.params["FDQ_ATT_KR"], 0.06, rel_tol=1e-6)
    assert rig.fc.counters["rx_unsigned_dropped"] == 2
    # an unsigned HEARTBEAT passes (as PX4)
    before = rig.fc.counters["rx_msgs"]
    rig.gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
    rig.step()
    assert rig.fc.counters["rx_msgs"] == before + 1


def test_signed_peer_is_served_and_fc_output_is_signed(rig):
    setup_signing(rig.gcs, KEY)
    rig.inbox.clear()
    rig.step(1.05)
    assert rig.inbox and not rig.bad                        # the peer verified every FC frame
    hb = rig.take("HEARTBEAT")[-1]
    assert hb.get_signed()
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert rig.fc.armed
    rig.gcs.mav.param_set_send(1, 1, b"FDQ_ATT_KR", 0.09, mavlink.MAV_PARAM_TYPE_REAL32)
    rig.step()
    assert math.isclose(rig.fc.params["FDQ_ATT_KR"], 0.09, rel_tol=1e-6)


def test_wrong_key_and_replay_dropped_and_counted(rig):
    setup_signing(rig.gcs, WRONG)
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196) is None
    assert not rig.fc.armed and rig.fc.counters["rx_bad_signature"] == 1
    setup_signing(rig.gcs, KEY)
    arm = rig.gcs.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 21196, 0, 0, 0, 0, 0)
    buf = arm.pack(rig.gcs.mav)
    rig.raw.write(buf)
    rig.step()
    assert rig.fc.armed and [a.result for a in rig.take("COMMAND_ACK")] == [mavlink.MAV_RESULT_ACCEPTED]
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == mavlink.MAV_RESULT_ACCEPTED
    assert not rig.fc.armed
    rig.raw.write(buf)                                       # the recorded arm again: a replay
    rig.step()
    assert not rig.fc.armed and rig.fc.counters["rx_replay_dropped"] == 1
