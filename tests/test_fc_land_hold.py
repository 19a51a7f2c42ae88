"""The emulated module FC's Land, horizontally (sitl/fc_land_hold.py): PX4 holds the engage point on its local position.

Closed forms of the attitude and of one step of the position controller, the tilt limit, a point mass braked to the
engage point, the dead reckoning's error and its validity (EKF2_EV_CTRL, EKF2_NOAID_TOUT), and the FC's use of it:
ODOMETRY fused, Land holding against the motion, level without a local position (with a STATUSTEXT).
"""

import math
import os

os.environ["MAVLINK20"] = "1"

import numpy as np
import pytest

from famdq_link.mavlink import famdq as mavlink
from famdq_link.vehicle import GRAVITY_MPS2, load_vehicle
from famdq_sitl.fc_land_hold import ACCEL_BIAS_MPS2, LandHold, tilted_attitude
from famdq_sitl.fc_runner import LockstepRig
from famdq_sitl.px4_params import defaults

VEH = load_vehicle()
DT = 0.004
A_MAX = GRAVITY_MPS2 * math.tan(math.radians(12.0))      # MPC_TILTMAX_LND's default


FILES = {**defaults(), "EKF2_EV_CTRL": 11}                  # firmware_params/module{1,2}.params: EV position + yaw


def hold(**kw) -> LandHold:
    law = LandHold(noise=False)
    law.set_params({**FILES, **kw})
    law.vision(0.0)
    return law


@pytest.mark.parametrize("ax, ay, yaw", [(0.0, 0.0, 0.3), (1.5, 0.0, 0.0), (-0.7, 1.2, 2.5), (0.4, -2.0, -1.0)])
def test_tilted_attitude_points_the_thrust_and_keeps_the_heading(ax, ay, yaw):
    R, cos_tilt = tilted_attitude(ax, ay, math.cos(yaw), math.sin(yaw))
    R = np.array(R)
    assert R @ R.T == pytest.approx(np.eye(3), abs=1e-12) and np.linalg.det(R) == pytest.approx(1.0)
    z = np.array([ax, ay, GRAVITY_MPS2])
    assert R[:, 2] == pytest.approx(z / np.linalg.norm(z), abs=1e-12)     # thrust axis: the acceleration against g
    assert cos_tilt == pytest.approx(R[2, 2])
    assert math.atan2(R[1, 0], R[0, 0]) == pytest.approx(yaw, abs=1e-12)  # x_d's heading is ψ (PX4 bodyzToAttitude)


def test_one_step_is_pxs_velocity_loop():
    law = hold()
    a = law.accel(0.0, (1.0, 2.0, 0.5), (0.5, -0.2, 0.0), DT)             # the engage point: here, so v_sp = 0
    assert law.target_xy == (1.0, 2.0)
    assert a == pytest.approx((-1.8 * 0.5, 1.8 * 0.2), rel=1e-6)          # MPC_XY_VEL_P_ACC × (0 − v); no D yet
    a = law.accel(DT, (1.1, 2.0, 0.5), (0.5, 0.0, 0.0), DT)               # 10 cm past it, still at 0.5 m/s
    assert a[0] < -1.8 * (0.95 * 0.1 + 0.5) * (1 - 1e-6)                  # position term and integral push back


def test_the_tilt_is_limited_to_mpc_tiltmax_lnd():
    law = hold()
    a = law.accel(0.0, (0.0, 0.0, 1.0), (3.0, -4.0, 0.0), DT)
    assert math.hypot(*a) == pytest.approx(A_MAX, rel=1e-6)
    assert a[0] / a[1] == pytest.approx(-0.75)                            # straight against the motion
    law = hold(MPC_TILTMAX_LND=30.0)
    assert math.hypot(*law.accel(0.0, (0.0, 0.0, 1.0), (3.0, -4.0, 0.0), DT)) == pytest.approx(
        GRAVITY_MPS2 * math.tan(math.radians(30.0)))


def test_a_point_mass_is_braked_back_to_the_engage_point():
    law = hold()
    p, v = np.array([0.3, -0.1]), np.array([0.47, 0.2])                  # the circle's speed
    far, speed_at_1s = 0.0, None
    for k in range(int(4.9 / DT)):                                      # within EKF2_NOAID_TOUT of the last vision
        a = np.array(law.accel(k * DT, (p[0], p[1], 0.5), (v[0], v[1], -0.6), DT))   # sinking at the land speed
        assert np.linalg.norm(a) <= A_MAX * (1 + 1e-9)
        v = v + a * DT
        p = p + v * DT
        far = max(far, float(np.linalg.norm(p - (0.3, -0.1))))
        if k == int(1.0 / DT):
            speed_at_1s = float(np.linalg.norm(v))
    assert speed_at_1s < 0.06                                            # measured 0.047 m/s: braked within 1 s
    assert far < 0.25                                                    # measured 0.19 m (v²/2a_max = 0.06 m + lag)
    assert np.linalg.norm(v) < 0.05 and np.linalg.norm(p - (0.3, -0.1)) < 0.1   # measured 0.03 m/s, 0.05 m: back


def test_dead_reckoning_error_and_validity():
    law = LandHold(seed=4)
    law.set_params(FILES)
    bx, by = law.bias_mps2
    law.vision(10.0)
    x, y, vx, vy = law.estimate(12.0, (1.0, 2.0, 0.0), (0.1, 0.2, 0.0))
    assert (x, y, vx, vy) == pytest.approx((1.0 + 2.0 * bx, 2.0 + 2.0 * by, 0.1 + 2.0 * bx, 0.2 + 2.0 * by))
    assert law.valid(15.0) and not law.valid(15.01)                      # EKF2_NOAID_TOUT: 5 s after the last sample
    assert law.accel(15.01, (0.0, 0.0, 1.0), (0.5, 0.0, 0.0), DT) is None
    assert LandHold(seed=4).bias_mps2 == law.bias_mps2                    # seeded
    biases = np.array([LandHold(seed=s).bias_mps2 for s in range(400)])
    assert biases.std() == pytest.approx(ACCEL_BIAS_MPS2, rel=0.15)
    no_ev = hold(EKF2_EV_CTRL=10)                                         # vision without horizontal position
    assert not no_ev.valid(0.0) and no_ev.accel(0.0, (0.0, 0.0, 1.0), (0.5, 0.0, 0.0), DT) is None


def test_a_new_entry_takes_the_engage_point_again():
    law = hold()
    law.accel(0.0, (0.0, 0.0, 1.0), (0.0, 0.0, -0.6), DT)
    law.accel(DT, (0.05, 0.0, 1.0), (0.0, 0.0, -0.6), DT)
    assert law.target_xy == (0.0, 0.0) and law.integral_mps2[0] != 0.0
    law.accel(1.0, (2.0, 3.0, 1.0), (0.0, 0.0, -0.6), DT)                 # a second Land, later
    assert law.target_xy == (2.0, 3.0) and law.integral_mps2 == [0.0, 0.0]


def test_ground_contact_turns_the_horizontal_thrust_off():
    """The land detector's ground contact (fc_land_detector): PX4's position controller then has no xy thrust and
    empties its integral; out of it again (a bounce), the hold resumes on the same engage point."""
    law = hold(MPC_LAND_SPEED=0.6)
    drift = ((0.3, 0.0, 0.2), (0.3, 0.0, -0.29))                         # feet down, still sliding
    got = [law.accel(k * DT, *drift, DT) for k in range(50)]
    assert all(a is not None for a in got) and law.integral_mps2 != [0.0, 0.0]
    target = law.target_xy
    assert law.accel(50 * DT, *drift, DT, ground_contact=True) is None
    assert law.integral_mps2 == [0.0, 0.0]
    a = law.accel(51 * DT, *drift, DT)                                   # in the air again: the same point
    assert a is not None and a[0] < 0.0 and law.target_xy == target


# ---- the FC ------------------------------------------------------------------------------------------

def _odometry(rig, x=0.0):
    nan21 = [math.nan] + [0.0] * 20
    rig.gcs.mav.odometry_send(0, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, x, 0.0, -1.0,
                              [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, math.nan, math.nan, math.nan, nan21, nan21, 0,
                              mavlink.MAV_ESTIMATOR_TYPE_VISION, 100)


def _into_land(rig, odometry: bool):
    """Offboard, armed, airborne with (or without) the mocap forwarded, then the link goes quiet: Land."""
    assert rig.offboard_and_arm() == (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_ACCEPTED)

    def stream():
        rig.setpoint(thrust=0.5)
        if odometry:
            _odometry(rig)
    rig.step(0.5, setpoint=stream, every=8)
    rig.step(rig.fc.params["COM_OF_LOSS_T"] + 0.1)
    assert rig.fc.mode_name == "AUTO.LAND" and rig.fc.wants_motion


def _tilt_x(rig) -> float:
    """The module's x-tilt its attitude loop asks for: the torque about y it makes on a level module (N·m)."""
    rig.step()
    return rig.fc._torque[1]


def test_fc_land_holds_against_the_motion_with_a_local_position(tmp_path):
    rig = LockstepRig(VEH, 2, state_dir=tmp_path / "s", imu_noise=False)
    try:
        _into_land(rig, odometry=True)
        assert rig.fc.counters_raw["rx_vision"] >= 5
        rig.motion = ((0.0, 0.0, 1.0), (0.5, 0.0, -0.6))                  # drifting +x at 0.5 m/s
        assert _tilt_x(rig) < -1e-3                                      # pitch towards −x: brake
        rig.motion = ((0.0, 0.0, 1.0), (-0.5, 0.0, -0.6))
        assert _tilt_x(rig) > 1e-3
        assert rig.fc.counters_raw["land_hold_steps"] == 2 and rig.fc.counters_raw["land_level_steps"] == 0
        rig.step(5.0)                                                     # EKF2_NOAID_TOUT without vision: Descend
        assert rig.fc.counters_raw["land_level_steps"] > 0
        assert any("no local position" in m.text for m in rig.take("STATUSTEXT"))
    finally:
        rig.close()


def test_fc_land_without_vision_flies_level_and_says_so(tmp_path):
    rig = LockstepRig(VEH, 2, state_dir=tmp_path / "s", imu_noise=False)
    try:
        _odometry(rig, x=math.nan)                                        # a NaN pose: counted, not fused
        rig.step()
        assert rig.fc.counters_raw["rx_nonfinite"] == 1 and rig.fc.counters_raw["rx_vision"] == 0
        _into_land(rig, odometry=False)
        rig.motion = ((0.0, 0.0, 1.0), (0.5, 0.0, -0.6))
        assert abs(_tilt_x(rig)) < 1e-6                                  # level: nothing to brake with
        texts = [m.text for m in rig.take("STATUSTEXT")]
        assert sum("no local position" in t for t in texts) == 1, texts
    finally:
        rig.close()
