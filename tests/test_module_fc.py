"""The emulated PX4 module FC against a real pymavlink peer: lock-step over an in-memory link
(SimClock, deterministic), plus real-time over loopback UDP and a pseudo-terminal pair."""

import math
import os
import struct
import time

os.environ["MAVLINK20"] = "1"

import numpy as np
import pytest

from famdq_link.clock import WallClock
from famdq_link.frames import quat_enu_flu_to_ned_frd, quat_to_rot, rot_to_quat, rot_x, rot_y, rot_z, vec_enu_to_ned
from famdq_link.mavlink import famdq as mavlink
from famdq_link.mavlink.connection import local_port, open_connection
from famdq_link.thrust_curve import command_from_thrust, thrust_from_command
from famdq_link.vehicle import load_vehicle
from famdq_sitl.fc_runner import FCRunner, LockstepRig
from famdq_sitl.module_fc import LAND_THRUST_FRACTION, ModuleFC
from famdq_sitl import px4_params

VEH = load_vehicle()
DT = 0.004


def Rig(tmp_path, sysid=1, imu_noise=False, params_path=None, state_dir=None):
    return LockstepRig(VEH, sysid, state_dir=state_dir if state_dir is not None else tmp_path / "state",
                       params_path=params_path, imu_noise=imu_noise)


@pytest.fixture
def rig(tmp_path):
    r = Rig(tmp_path)
    yield r
    r.close()


def test_heartbeat_identifies_a_px4_quadrotor_in_hold(rig):
    rig.step(1.1)
    hbs = rig.take("HEARTBEAT")
    assert 1 <= len(hbs) <= 3
    hb = hbs[-1]
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == (4 << 16) | (3 << 24)          # AUTO.LOITER (Hold)
    assert hb.system_status == mavlink.MAV_STATE_STANDBY
    # the other streams are there at their default rates (1.1 s of sim time)
    assert 45 <= len(rig.take("ATTITUDE_QUATERNION")) <= 60
    for t in ("SYS_STATUS", "BATTERY_STATUS", "EXTENDED_SYS_STATE"):
        assert len(rig.take(t)) >= 1
    assert rig.fc.counters["rx_bad_crc"] == 0


def test_attitude_telemetry_is_ned_frd(rig):
    rig.R = rot_z(0.4) @ rot_x(0.3)                      # z-up world, FLU body
    rig.w = np.array([0.1, 0.2, -0.3])
    rig.step(0.1)
    q = rig.take("ATTITUDE_QUATERNION")[-1]
    q_ned = np.array([q.q1, q.q2, q.q3, q.q4])
    expect = quat_enu_flu_to_ned_frd(rot_to_quat(rig.R))
    assert np.allclose(q_ned, expect, atol=1e-6) or np.allclose(q_ned, -expect, atol=1e-6)
    assert np.allclose([q.rollspeed, q.pitchspeed, q.yawspeed], [0.1, -0.2, 0.3], atol=1e-6)
    att = rig.take("ATTITUDE")[-1]
    assert math.isclose(att.roll, 0.3, abs_tol=1e-6)          # roll about x: same axis in FLU and FRD
    assert math.isclose(att.yaw, math.pi / 2 - 0.4, abs_tol=1e-6)   # ENU yaw 0.4 = heading 90° − 0.4


def _all_params(rig):
    rig.gcs.mav.param_request_list_send(rig.sysid, 1)
    rig.step(0.1)
    return rig.take("PARAM_VALUE")


def test_param_list_exact_count_contiguous_bytewise(rig):
    values = _all_params(rig)
    n = len(px4_params.PARAMS)
    assert len(values) == n and {v.param_count for v in values} == {n}
    assert sorted(v.param_index for v in values) == list(range(n))
    by_name = {v.param_id: v for v in values}
    assert list(by_name) == list(px4_params.PARAMS)
    sysid = by_name["MAV_SYS_ID"]
    assert sysid.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == 1    # byte-wise, not 1.0
    assert struct.unpack("<i", struct.pack("<f", by_name["MAV_TYPE"].param_value))[0] == 2
    assert by_name["FDQ_ATT_KR"].param_type == mavlink.MAV_PARAM_TYPE_REAL32
    assert math.isclose(by_name["FDQ_ATT_KR"].param_value, 0.06, rel_tol=1e-6)


def test_param_read_by_name_and_index_and_unknown(rig):
    rig.gcs.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
    idx = px4_params.index_of("FDQ_FF_TMO")
    rig.gcs.mav.param_request_read_send(1, 1, b"", idx)
    rig.gcs.mav.param_request_read_send(1, 1, b"NO_SUCH_PARAM", -1)
    rig.step()
    got = rig.take("PARAM_VALUE")
    assert [g.param_id for g in got] == ["COM_OF_LOSS_T", "FDQ_FF_TMO"]
    assert got[1].param_index == idx
    assert any("NO_SUCH_PARAM" in t for t in rig.texts())     # STATUSTEXT only, no PARAM_VALUE


def _set(rig, name, value, ptype):
    wire = struct.unpack("<f", struct.pack("<i", value))[0] if ptype == mavlink.MAV_PARAM_TYPE_INT32 else value
    rig.gcs.mav.param_set_send(rig.sysid, 1, name.encode(), wire, ptype)
    rig.step()
    return rig.take("PARAM_VALUE")


def test_param_set_echo_effect_refusal_and_persistence(tmp_path):
    state = tmp_path / "persist"
    rig = Rig(tmp_path, state_dir=state)
    echo = _set(rig, "FDQ_ATT_KR", 0.08, mavlink.MAV_PARAM_TYPE_REAL32)
    assert len(echo) == 1 and math.isclose(echo[0].param_value, 0.08, rel_tol=1e-6)
    assert math.isclose(rig.fc.ctrl.k_R, 0.08, rel_tol=1e-6)            # takes effect at once
    echo = _set(rig, "COM_OBL_RC_ACT", 7, mavlink.MAV_PARAM_TYPE_INT32)
    assert struct.unpack("<i", struct.pack("<f", echo[0].param_value))[0] == 7
    assert rig.fc.params["COM_OBL_RC_ACT"] == 7
    # refused: out of range → unchanged value echoed and a reason
    echo = _set(rig, "FDQ_ATT_KR", 50.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert math.isclose(echo[0].param_value, 0.08, rel_tol=1e-6)
    assert any("refused" in t for t in rig.texts())
    # unknown: no PARAM_VALUE at all
    assert _set(rig, "NOPE_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32) == []
    rig.fc.close()
    rig.gcs.close()
    again = Rig(tmp_path, state_dir=state)                                  # a restart on the same state_dir
    assert math.isclose(again.fc.params["FDQ_ATT_KR"], 0.08, rel_tol=1e-6) and again.fc.params["COM_OBL_RC_ACT"] == 7
    assert math.isclose(again.fc.ctrl.k_R, 0.08, rel_tol=1e-6)
    again.fc.close()
    again.gcs.close()
    fresh = Rig(tmp_path, state_dir=tmp_path / "other")
    assert math.isclose(fresh.fc.params["FDQ_ATT_KR"], 0.06, rel_tol=1e-6)
    fresh.fc.close()
    fresh.gcs.close()


def test_offboard_needs_a_stream_then_fails_safe_to_land(rig):
    rig.step(0.2)
    assert rig.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mavlink.MAV_RESULT_DENIED
    assert any("Offboard" in t for t in rig.texts())
    assert rig.offboard_and_arm() == (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_ACCEPTED)       # after 0.3 s of a 50 Hz stream
    rig.step(1.0, setpoint=lambda: rig.setpoint(thrust=0.6), every=5)
    hb = rig.take("HEARTBEAT")[-1]
    assert hb.custom_mode == 6 << 16 and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert rig.fc.mode_name == "OFFBOARD"
    # level attitude = level setpoint, no noise: equal rotors at thrust/4 through the thrust curve
    u = rig.step()
    f_rotor = 0.6 * VEH.rotor.max_thrust_n
    assert np.allclose(u, command_from_thrust(f_rotor, VEH.rotor.max_thrust_n, rig.fc.params["THR_MDL_FAC"]), atol=1e-9)
    # the stream stops: after COM_OF_LOSS_T (0.5 s in module1.params) → Land with a STATUSTEXT
    loss_t = rig.fc.params["COM_OF_LOSS_T"]
    rig.step(loss_t - 0.05)
    assert rig.fc.mode_name == "OFFBOARD"
    rig.step(0.1)
    assert rig.fc.mode_name == "AUTO.LAND" and rig.fc.armed
    assert any("offboard signal lost" in t.lower() for t in rig.texts())
    u = rig.step(0.1)
    total = thrust_from_command(u, VEH.rotor.max_thrust_n, rig.fc.params["THR_MDL_FAC"]).sum()
    assert math.isclose(total, LAND_THRUST_FRACTION * VEH.weight_n / 2, rel_tol=1e-6)     # reduced, level
    # on the floor, still (the motion handed: the land detector has a vertical speed), until it says landed; then
    # auto-disarm after COM_DISARM_LAND (set here: the module file disables it with −1)
    _set(rig, "COM_DISARM_LAND", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    rig.motion = ((0.0, 0.0, 0.12), (0.0, 0.0, 0.0))
    for _ in range(int(5.0 / rig.dt_s)):
        if rig.fc.land_detector.landed:
            break
        rig.step()
    assert rig.fc.land_detector.landed
    rig.step(0.9)
    assert rig.fc.armed
    u = rig.step()                                                    # on the ground: idle, not 93 % of hover
    assert np.allclose(thrust_from_command(u, VEH.rotor.max_thrust_n, rig.fc.params["THR_MDL_FAC"]), VEH.rotor.min_thrust_n)
    rig.step(0.2)
    assert not rig.fc.armed and np.all(rig.step() == 0.0)
    assert rig.fc.counters["failsafe_offboard_loss"] == 1 and rig.fc.counters["auto_disarm"] == 1


def test_offboard_loss_disarm_action(rig):
    _set(rig, "COM_OBL_RC_ACT", 7, mavlink.MAV_PARAM_TYPE_INT32)
    assert rig.offboard_and_arm() == (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_ACCEPTED)
    rig.step(rig.fc.params["COM_OF_LOSS_T"] + 0.1)
    assert not rig.fc.armed and any("Disarm" in t for t in rig.texts())


def test_arming_checks_refuse_with_reasons(tmp_path):
    rig = Rig(tmp_path)
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED   # no attitude yet
    assert any("attitude" in t for t in rig.texts())
    rig.step(0.1)
    assert rig.command(mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_ACCEPTED
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED   # Land is not armable
    assert any("armable" in t for t in rig.texts())
    rig.step(0.3, setpoint=lambda: rig.setpoint(thrust=0.7), every=5)
    rig.setpoint(thrust=0.7)
    assert rig.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mavlink.MAV_RESULT_ACCEPTED
    rig.setpoint(thrust=0.7)
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED   # thrust not low
    assert any("thrust" in t for t in rig.texts())
    rig.setpoint(thrust=0.7)
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196) == mavlink.MAV_RESULT_ACCEPTED  # forced
    rig.step(0.1, setpoint=lambda: rig.setpoint(thrust=0.7), every=5)      # the land detector: in the air
    assert not rig.fc.land_detector.landed and not rig.fc.maybe_landed
    rig.setpoint(thrust=0.7)
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED   # in the air
    assert any("not landed" in t for t in rig.texts())
    rig.setpoint(thrust=0.7)
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == mavlink.MAV_RESULT_ACCEPTED
    assert not rig.fc.armed
    # Thrust cut to idle at touchdown: refused until the land detector says "maybe landed" (ground contact for
    # LNDMC_TRIG_TIME / 3, then idle and still for as long again), accepted then, before "landed" (PX4's commander).
    rig.setpoint(thrust=0.7)
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196) == mavlink.MAV_RESULT_ACCEPTED
    rig.step(0.1, setpoint=lambda: rig.setpoint(thrust=0.7), every=5)      # in the air
    rig.motion = ((0.0, 0.0, 0.12), (0.0, 0.0, 0.0))                         # on the floor, still
    rig.step(0.1, setpoint=lambda: rig.setpoint(thrust=0.02), every=5)
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    for _ in range(int(2.0 / rig.dt_s)):
        if rig.fc.land_detector.maybe_landed:
            break
        rig.step(setpoint=lambda: rig.setpoint(thrust=0.02), every=5)
    assert rig.fc.land_detector.maybe_landed and not rig.fc.land_detector.landed
    rig.setpoint(thrust=0.02)
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_ACCEPTED
    assert not rig.fc.armed
    assert rig.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 1, 0) == mavlink.MAV_RESULT_DENIED      # manual: no RC
    assert rig.command(mavlink.MAV_CMD_DO_SET_MODE, 0, 6, 0) == mavlink.MAV_RESULT_DENIED      # no custom flag
    rig.fc.close()
    rig.gcs.close()


def test_set_attitude_target_conversion_and_type_mask(rig):
    R_d = rot_z(1.0) @ rot_y(0.3)
    rig.setpoint(R_d, thrust=0.5, mask=0, rates=(0.1, 0.2, 0.3))
    rig.step()
    assert np.allclose(rig.fc.sp_R_wi_d, R_d, atol=1e-6)
    assert math.isclose(rig.fc.sp_thrust_n, 0.5 * 4 * VEH.rotor.max_thrust_n, rel_tol=1e-6)
    assert np.allclose(rig.fc.sp_omega_d_i, [0.1, -0.2, -0.3], atol=1e-6)               # FRD → FLU
    rig.setpoint(R_d, thrust=0.9, mask=0b111 | 64)                                       # thrust ignored
    rig.step()
    assert math.isclose(rig.fc.sp_thrust_n, 0.5 * 4 * VEH.rotor.max_thrust_n, rel_tol=1e-6)
    assert np.allclose(rig.fc.sp_omega_d_i, 0.0)
    rig.setpoint(R_d, thrust=0.2, mask=128)                                              # attitude ignored
    rig.step()
    assert rig.fc.sp_R_wi_d is None and rig.fc.counters["rx_setpoints"] == 3


def test_generic_mav_type_drops_thrust(rig):
    _set(rig, "MAV_TYPE", 0, mavlink.MAV_PARAM_TYPE_INT32)
    rig.setpoint(thrust=0.5)
    rig.step()
    assert rig.fc.sp_thrust_n == 0.0 and rig.fc.counters["thrust_dropped_generic"] == 1
    assert any("generic" in t for t in rig.texts())


def test_feed_forward_sets_constrained_axis_and_goes_stale(rig):
    rig.step(0.3, setpoint=lambda: rig.setpoint(rot_x(0.2), thrust=0.05), every=5)
    rig.setpoint(rot_x(0.2), thrust=0.05)
    assert rig.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mavlink.MAV_RESULT_ACCEPTED
    rig.setpoint(rot_x(0.2), thrust=0.05)
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    z_c_w = np.array([0.0, 0.6, 0.8])
    y_w = np.array([0.0, 1.0, 0.0])
    rig.gcs.mav.famdq_module_ff_send(0, 1, 1, 0.03, list(vec_enu_to_ned(y_w)), list(vec_enu_to_ned(z_c_w)))
    rig.setpoint(rot_x(0.2), thrust=0.3)
    rig.step()
    assert rig.fc.counters["rx_ff"] == 1
    rig.setpoint(rot_x(0.2), thrust=0.3)
    rig.step()
    tau = rig.fc.torque_i            # R = I, so F_i = world
    # the controller's part has no z_c component; the τ_d1 feed-forward adds 0.03 N·m about y_w
    assert math.isclose(float(tau @ z_c_w), 0.03 * float(y_w @ z_c_w), abs_tol=1e-9)
    rig.step(rig.fc.params["FDQ_FF_TMO"] + 0.05, setpoint=lambda: rig.setpoint(rot_x(0.2), thrust=0.3), every=5)
    assert abs(rig.fc.torque_i[2]) < 1e-12                                    # stale: own body z projected out
    assert rig.fc.torque_i[0] > 0                                             # still turning towards rot_x(0.2)


def test_a_stale_feed_forward_is_handed_to_the_integral_and_back(rig):
    """Bumpless: when the feed-forward goes stale (FDQ_FF_TMO) the attitude integral takes over its last value
    (within ATT_I_LIMIT_NM), and gives it back when a fresh one arrives. Before, the output dropped it at once:
    module-1's link lost during the EE weight's hand-over after lift-off pitched the frame 15° (lock-step SITL)."""
    from famdq_sitl.module_fc import ATT_I_LIMIT_NM
    level = lambda: rig.setpoint(thrust=0.3)                   # noqa: E731 — R = I = R_d: no attitude error
    assert rig.offboard_and_arm() == (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_ACCEPTED)
    y_ned, z_ned = list(vec_enu_to_ned(np.array([0.0, 1.0, 0.0]))), list(vec_enu_to_ned(np.array([0.0, 0.0, 1.0])))

    def ff(tau_nm):                                                       # (float32 on the wire: within 1e-6)
        rig.gcs.mav.famdq_module_ff_send(0, 1, 1, tau_nm, y_ned, z_ned)   # about y, constrained axis the own z
    ff(0.03)
    rig.step(0.1, setpoint=level, every=5)
    assert rig.fc.torque_i[1] == pytest.approx(0.03, abs=1e-6)          # the feed-forward, no integral yet
    tmo = rig.fc.params["FDQ_FF_TMO"]
    rig.step(tmo + 0.05, setpoint=level, every=5)                         # stale now
    assert rig.fc.ctrl.tau_I[1] == pytest.approx(0.03, abs=1e-6)        # carried by the integral …
    assert rig.fc.torque_i[1] == pytest.approx(0.03, abs=1e-6)          # … so the output did not jump
    ff(0.03)                                                              # fresh again
    rig.step(0.02, setpoint=level, every=5)
    assert rig.fc.ctrl.tau_I[1] == pytest.approx(0.0, abs=1e-6)         # given back: not counted twice
    assert rig.fc.torque_i[1] == pytest.approx(0.03, abs=1e-6)
    ff(0.1)                                                               # more than the clamp
    rig.step(0.02, setpoint=level, every=5)
    rig.step(tmo + 0.05, setpoint=level, every=5)
    assert rig.fc.ctrl.tau_I[1] == pytest.approx(ATT_I_LIMIT_NM, abs=1e-6)   # the integral takes what it may
    ff(0.1)
    rig.step(0.02, setpoint=level, every=5)
    assert rig.fc.ctrl.tau_I[1] == pytest.approx(0.0, abs=1e-6) and rig.fc.torque_i[1] == pytest.approx(0.1, abs=1e-6)


def test_message_intervals_and_requests(rig):
    att = mavlink.MAVLINK_MSG_ID_ATTITUDE
    assert rig.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, att, 100000) == mavlink.MAV_RESULT_ACCEPTED
    rig.take("ATTITUDE")
    rig.step(1.0)
    assert 9 <= len(rig.take("ATTITUDE")) <= 11                              # 10 Hz now
    assert rig.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, att) == mavlink.MAV_RESULT_ACCEPTED
    mi = rig.take("MESSAGE_INTERVAL")
    assert mi[-1].message_id == att and mi[-1].interval_us == 100000
    assert rig.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, att, -1) == mavlink.MAV_RESULT_ACCEPTED
    rig.take("ATTITUDE")
    rig.step(0.5)
    assert rig.take("ATTITUDE") == []
    assert rig.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, att, 0) == mavlink.MAV_RESULT_ACCEPTED   # default again
    rig.step(0.5)
    assert len(rig.take("ATTITUDE")) >= 20
    assert rig.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == mavlink.MAV_RESULT_DENIED
    assert rig.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == mavlink.MAV_RESULT_ACCEPTED
    av = rig.take("AUTOPILOT_VERSION")[-1]
    for cap in (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2, mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
                mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET):
        assert av.capabilities & cap
    assert rig.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 395) == mavlink.MAV_RESULT_UNSUPPORTED


def test_servo_commands_and_servo_output_raw(tmp_path):
    rig = Rig(tmp_path, sysid=1)
    rng = VEH.servo.range_rad
    assert rig.command(mavlink.MAV_CMD_DO_SET_SERVO, 9, 2000) == mavlink.MAV_RESULT_ACCEPTED
    assert math.isclose(rig.fc.servo_target_rad, rng)
    assert rig.command(mavlink.MAV_CMD_DO_SET_SERVO, 9, 1250) == mavlink.MAV_RESULT_ACCEPTED
    assert math.isclose(rig.fc.servo_target_rad, -0.5 * rng)
    assert rig.command(mavlink.MAV_CMD_DO_SET_SERVO, 9, 2500) == mavlink.MAV_RESULT_DENIED
    assert rig.command(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500) == mavlink.MAV_RESULT_DENIED    # a motor output
    assert rig.command(mavlink.MAV_CMD_DO_SET_ACTUATOR, 0.25) == mavlink.MAV_RESULT_ACCEPTED
    assert math.isclose(rig.fc.servo_target_rad, 0.25 * rng)
    assert rig.command(mavlink.MAV_CMD_DO_SET_ACTUATOR, float("nan")) == mavlink.MAV_RESULT_ACCEPTED  # no change
    assert math.isclose(rig.fc.servo_target_rad, 0.25 * rng)
    assert rig.command(mavlink.MAV_CMD_DO_SET_ACTUATOR, 1.5) == mavlink.MAV_RESULT_DENIED
    rig.take("SERVO_OUTPUT_RAW")
    rig.step(0.2)
    sor = rig.take("SERVO_OUTPUT_RAW")[-1]
    assert sor.servo9_raw == 1625 and sor.servo1_raw == 1000                   # AUX1; motors disarmed
    rig.fc.close()
    rig.gcs.close()
    two = Rig(tmp_path, sysid=2)
    assert two.command(mavlink.MAV_CMD_DO_SET_ACTUATOR, 0.5) == mavlink.MAV_RESULT_DENIED
    assert any("no servo" in t for t in two.texts())
    two.fc.close()
    two.gcs.close()


def test_timesync_responder(rig):
    rig.step(0.5)
    rig.gcs.mav.timesync_send(0, 123456789)
    rig.step()
    ts = [m for m in rig.take("TIMESYNC") if m.ts1 == 123456789]
    assert len(ts) == 1
    assert abs(ts[0].tc1 - (rig.fc.clock.now_s() - DT) * 1e9) < 1e3       # the FC's time (ns) when it answered


def _talk_over(conn_fc, conn_gcs_factory, tmp_path):
    """Real-time: an FC on its thread, a pymavlink peer reading params and arming."""
    gcs, fc_conn = conn_gcs_factory()
    fc = ModuleFC(1, VEH, fc_conn, WallClock(), state_dir=tmp_path / "rt")
    with FCRunner([fc]) as runner:
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
        assert hb is not None and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
        gcs.mav.param_request_read_send(1, 1, b"FDQ_ATT_KW", -1)
        pv = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=5)
        assert pv is not None and math.isclose(pv.param_value, 0.006, rel_tol=1e-6)
        gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        deadline = time.monotonic() + 5
        ack = None
        while ack is None and time.monotonic() < deadline:
            ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        q = gcs.recv_match(type="ATTITUDE_QUATERNION", blocking=True, timeout=5)
        assert q is not None
        assert not runner.errors
    gcs.close()
    return fc


def test_realtime_over_loopback_udp(tmp_path):
    def make():
        gcs = open_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
        return gcs, f"udpout:127.0.0.1:{local_port(gcs)}"
    fc = _talk_over(None, make, tmp_path)
    assert fc.counters["rx_bad_crc"] == 0


def test_realtime_over_pseudo_terminal_pair(tmp_path):
    ptylink = pytest.importorskip("famdq_sitl.ptylink")
    with ptylink.PtyPair() as radio:
        def make():
            return open_connection(radio.device_b, source_system=255, source_component=190), radio.device_a
        fc = _talk_over(None, make, tmp_path)
    assert fc.counters["rx_bad_crc"] == 0


def test_hot_path_quaternion_conversion_equals_frames():
    from famdq_link.frames import rot_ned_frd_to_enu_flu
    from famdq_sitl.fc_setpoints import _enu_flu_from_ned_frd_quat
    rng = np.random.default_rng(11)
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        assert np.allclose(_enu_flu_from_ned_frd_quat(*q), rot_ned_frd_to_enu_flu(quat_to_rot(q)), atol=1e-12)


def test_telemetry_conversions_equal_frames():
    from famdq_link.frames import rot_enu_flu_to_ned_frd
    from famdq_sitl.fc_telemetry import ned_frd_lists, quat_from_rot_lists
    rng = np.random.default_rng(12)
    for k in range(300):
        R = quat_to_rot(rng.normal(size=4)) if k else rot_z(np.pi)     # include a w = 0 case
        w = rng.normal(size=3)
        R_ned, w_frd = ned_frd_lists(R, w)
        assert np.allclose(R_ned, rot_enu_flu_to_ned_frd(R), atol=1e-12)
        assert np.allclose(w_frd, [w[0], -w[1], -w[2]])
        q = np.array(quat_from_rot_lists(R_ned))
        assert np.allclose(quat_to_rot(q), R_ned, atol=1e-12) and q[0] >= 0
        assert np.allclose(rot_to_quat(np.array(R_ned)), q, atol=1e-9) or abs(q[0]) < 1e-9


def test_control_step_takes_lists_or_arrays_alike(tmp_path):
    """Plant.imu_lists hands nested lists to control_step: the same motor commands as arrays, and a
    non-finite list is refused as an array is."""
    outs = []
    for as_lists in (False, True):
        r = Rig(tmp_path / str(as_lists), imu_noise=True)
        try:
            r.step(0.5, setpoint=lambda: r.setpoint(rot_x(0.1), thrust=0.05), every=5)
            r.setpoint(thrust=0.05)
            assert r.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mavlink.MAV_RESULT_ACCEPTED
            r.setpoint(thrust=0.05)
            assert r.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
            r.setpoint(rot_x(0.1), thrust=0.4)
            r.fc.service()
            R, w = rot_x(0.05), np.array([0.1, -0.05, 0.02])
            u = [r.fc.control_step(R.tolist() if as_lists else R, w.tolist() if as_lists else w, DT) for _ in range(5)]
            bad = r.fc.control_step([[math.nan, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [0.0, 0.0, 0.0], DT)
            assert np.array_equal(bad, u[-1]) and r.fc.counters["imu_nonfinite"] == 1
            assert isinstance(u[-1], np.ndarray) and r.fc.R_wi_est.shape == (3, 3) and r.fc.omega_i_est.shape == (3,)
            outs.append(u)
        finally:
            r.close()
    assert all(np.array_equal(a, b) for a, b in zip(*outs)) and outs[0][-1].max() > 0.0


@pytest.mark.parametrize("airmode", [0, 1])
def test_zero_thrust_idles_every_rotor_with_airmode_off(tmp_path, airmode):
    """PX4's MC_AIRMODE 0 (PX4's default): at zero thrust the mixer never raises the thrust for attitude control,
    so a module pitched on the floor under a level zero-thrust setpoint idles. With 1 (the FAM-DQ files) the
    thrust is raised to pitch it back level — what kept more frames upright after touchdown in the fault sweep
    (firmware_params/README.md)."""
    r = Rig(tmp_path)
    try:
        assert r.offboard_and_arm() == (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_ACCEPTED)
        assert _set(r, "MC_AIRMODE", airmode, mavlink.MAV_PARAM_TYPE_INT32)[-1].param_value is not None
        r.R = rot_y(math.radians(10.0))                    # pitched 10°, the setpoint level at zero thrust
        u = r.step(0.2, setpoint=lambda: r.setpoint(thrust=0.0), every=5)
        idle = float(command_from_thrust(VEH.rotor.min_thrust_n, VEH.rotor.max_thrust_n, r.fc.params["THR_MDL_FAC"]))
        if airmode == 0:
            assert np.allclose(u, idle, atol=1e-9), u
        else:
            assert u.max() > idle + 0.05, u                # thrust raised to pitch back
    finally:
        r.close()
