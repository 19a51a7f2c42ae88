"""The emulated FC's land detector (sitl/fc_land_detector.py): PX4's three stages, their thresholds and timing,
against the values PX4's MulticopterLandDetector derives from the same parameters (closed forms, no plant)."""

import math

import pytest

from famdq_sitl.fc_land_detector import DEFAULTS, UPDATE_PERIOD_S, Hysteresis, LandDetector

HOVER = 0.56           # a module's hover throttle (2.19 N of 3.92 N)
DT = UPDATE_PERIOD_S


def run(det, t0, seconds, **kw):
    """Update every DT for `seconds` from t0; returns the time reached and the first instants each stage held."""
    args = dict(armed=True, throttle=0.05, hover_throttle=HOVER, hte_valid=False, climb_rate_control=False,
                descending=False,
                v_up_mps=0.0, v_xy_mps=None, rate_xy_rad_s=0.0)
    args.update(kw)
    first = {}
    t = t0
    for k in range(int(round(seconds / DT))):
        t = t0 + k * DT
        det.update(t, **args)
        for name in ("ground_contact", "maybe_landed", "landed"):
            if getattr(det, name) and name not in first:
                first[name] = t
    return t, first


def take_off(det, t0=0.0):
    """Armed, thrust up: every stage leaves at once (one update for the stages, one more for `landed`, which
    reads maybe landed's previous state, as PX4)."""
    t, _ = run(det, t0, 3 * DT, throttle=0.6, v_up_mps=0.5)
    assert not det.ground_contact and not det.maybe_landed and not det.landed
    return t + DT


def test_hysteresis_needs_the_delay_to_rise_and_falls_at_once():
    h = Hysteresis(False, 0.3)
    h.update(True, 0.0)
    h.update(True, 0.29)
    assert not h.state
    h.update(True, 0.3)
    assert h.state
    h.update(False, 0.31)
    assert not h.state
    h.update(True, 0.32)
    assert not h.state                       # the delay starts again


def test_disarmed_is_landed_and_armed_stays_landed_until_thrust_rises():
    det = LandDetector()
    run(det, 0.0, 0.5, armed=False, throttle=0.0, v_up_mps=None)
    assert det.ground_contact and det.maybe_landed and det.landed
    run(det, 0.5, 0.5, throttle=0.0)                        # armed at idle on the floor: still landed
    assert det.landed
    take_off(det, 1.0)


def test_offboard_touchdown_walks_the_three_stages_a_third_of_the_trigger_time_apart():
    det = LandDetector()
    t = take_off(det)
    _, first = run(det, t, 2.0, throttle=0.05)               # idle, still: each stage LNDMC_TRIG_TIME / 3 later
    step = DEFAULTS["LNDMC_TRIG_TIME"] / 3.0                   # (+ one 50 Hz update: a stage reads the one before
    assert first["ground_contact"] - t == pytest.approx(step, abs=DT + 1e-9)              # it as it was)
    assert first["maybe_landed"] - first["ground_contact"] == pytest.approx(step + DT, abs=DT + 1e-9)
    assert first["landed"] - first["maybe_landed"] == pytest.approx(step + DT, abs=DT + 1e-9)


def test_thrust_bounds_are_pxs_fractions_of_the_way_from_thr_min_to_hover():
    det = LandDetector()
    thr_min, manthr_min = DEFAULTS["MPC_THR_MIN"], DEFAULTS["MPC_MANTHR_MIN"]
    assert det.low_throttle(HOVER, False) == pytest.approx(thr_min + 0.3 * (HOVER - thr_min))
    assert det.low_throttle(HOVER, True) == pytest.approx(thr_min + 0.6 * (HOVER - thr_min))
    assert det.min_throttle(HOVER, True) == pytest.approx(thr_min + 0.1 * (HOVER - thr_min))
    assert det.min_throttle(HOVER, False) == pytest.approx(manthr_min + 0.01)
    # above the ground-contact bound (offboard): never a stage, however still
    t = take_off(det)
    _, first = run(det, t, 2.0, throttle=det.low_throttle(HOVER, False) + 0.01)
    assert first == {}
    # between the bounds: ground contact, but never maybe landed
    t = take_off(det, 3.0)
    _, first = run(det, t, 2.0, throttle=det.min_throttle(HOVER, False) + 0.01)
    assert "ground_contact" in first and "maybe_landed" not in first


@pytest.mark.parametrize("kw", [dict(v_up_mps=0.3), dict(v_up_mps=-0.3), dict(v_xy_mps=1.6),
                                dict(rate_xy_rad_s=math.radians(25.0))])
def test_motion_or_rotation_holds_off_the_stages(kw):
    """Sinking or climbing faster than LNDMC_Z_VEL_MAX, sliding faster than LNDMC_XY_VEL_MAX: no ground contact;
    rolling faster than LNDMC_ROT_MAX: ground contact but not maybe landed."""
    det = LandDetector()
    t = take_off(det)
    _, first = run(det, t, 2.0, **kw)
    if "rate_xy_rad_s" in kw:
        assert "ground_contact" in first and "maybe_landed" not in first
    else:
        assert first == {}


def test_without_a_vertical_speed_it_waits_8_s_at_minimum_thrust():
    det = LandDetector()
    t = take_off(det)
    _, first = run(det, t, 10.0, v_up_mps=None)
    assert "ground_contact" not in first                      # vertical movement assumed
    assert first["maybe_landed"] - t == pytest.approx(8.0 + DEFAULTS["LNDMC_TRIG_TIME"] / 3.0, abs=2 * DT)


def test_in_land_ground_contact_needs_a_commanded_descent():
    det = LandDetector()
    t = take_off(det)
    low = det.low_throttle(HOVER, True) - 0.01
    _, first = run(det, t, 1.0, throttle=low, hte_valid=True, climb_rate_control=True, descending=False)  # Hold
    assert first == {}
    _, first = run(det, t + 1.0, 1.0, throttle=low, hte_valid=True, climb_rate_control=True, descending=True)
    assert "ground_contact" in first


def test_the_ground_contact_bound_is_60_percent_only_with_a_valid_hover_thrust_estimate():
    """PX4: thr_pct_hover 0.6 with a valid estimate, 0.3 without; a validity lost in a commanded descent is not
    taken up (the descent keeps the wider bound), one gained is."""
    det = LandDetector()
    between = 0.5 * (det.low_throttle(HOVER, True) + det.low_throttle(HOVER, False))
    land = dict(throttle=between, climb_rate_control=True, descending=True)
    t = take_off(det)
    _, first = run(det, t, 1.0, hte_valid=False, **land)
    assert first == {}                                          # 30 %: too much thrust for ground contact
    t = take_off(det, 2.0)
    _, first = run(det, t, 1.0, hte_valid=True, **land)
    assert "ground_contact" in first                            # 60 %
    t = take_off(det, 4.0)
    run(det, t, 3 * DT, hte_valid=True, **land)                 # valid going into the descent …
    _, first = run(det, t + 3 * DT, 1.0, hte_valid=False, **land)
    assert "ground_contact" in first                            # … stays so through it


def test_maybe_landed_widens_the_thresholds_against_a_spool_up_twitch():
    """Once maybe landed, LNDMC_Z_VEL_MAX and LNDMC_ROT_MAX count × 2.5 (PX4 widens on _maybe_landed_hysteresis, not
    on landed): a 0.4 m/s or 30°/s twitch keeps the stages, also in the third of the trigger time before landed."""
    det = LandDetector()
    t = take_off(det)
    t, _ = run(det, t, 1.5)
    assert det.landed
    run(det, t + DT, 0.2, v_up_mps=0.4, rate_xy_rad_s=math.radians(30.0))
    assert det.landed
    run(det, t + 0.3, 0.1, v_up_mps=0.7)                      # beyond 2.5 ×: in the air
    assert not det.ground_contact
    # maybe landed but not yet landed: widened already
    det = LandDetector()
    t = take_off(det)
    _, first = run(det, t, 1.5)
    t_maybe = first["maybe_landed"]
    det = LandDetector()
    t = take_off(det)
    t_end, _ = run(det, t, t_maybe - t + DT)                     # up to one update past maybe landed
    assert det.maybe_landed and not det.landed
    run(det, t_end + DT, DT, v_up_mps=0.4, rate_xy_rad_s=math.radians(30.0))
    assert det.ground_contact and det.maybe_landed


def test_parameters_change_the_timing_and_z_vel_max_is_capped_by_the_land_speed():
    det = LandDetector()
    det.set_params(dict(DEFAULTS, LNDMC_TRIG_TIME=0.3, LNDMC_Z_VEL_MAX=0.9, MPC_LAND_SPEED=0.6))
    assert det.z_vel_max_mps == pytest.approx(0.6 / 1.2)      # PX4 rewrites it to MPC_LAND_SPEED / 1.2
    t = take_off(det)
    _, first = run(det, t, 1.0)
    assert first["landed"] - t == pytest.approx(0.3 + 2 * DT, abs=2 * DT)


def test_updates_faster_than_50_hz_are_ignored():
    det = LandDetector()
    t_last = take_off(det) - DT                                # its last update
    assert not det.due(t_last + 0.001) and det.due(t_last + DT)
    det.update(t_last + 0.001, armed=False, throttle=0.0, hover_throttle=HOVER, hte_valid=False,
               climb_rate_control=False, descending=False, v_up_mps=0.0, v_xy_mps=None, rate_xy_rad_s=0.0)
    assert det.due(t_last + DT)                                # ignored: the 50 Hz schedule did not move
