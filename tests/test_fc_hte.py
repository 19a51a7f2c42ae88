"""When the emulated FC trusts its hover-thrust estimate (sitl/fc_hte.py): PX4's mc_hover_thrust_estimator rules —
in air once 1 m above the ground since landed, valid after 2 s of running, the last valid value kept."""

import pytest

from famdq_sitl.fc_hte import IN_AIR_DIST_BOTTOM_M, VALID_HYSTERESIS_S, HoverThrustValidity

DT = 0.02


def fly(h, t0, seconds, height_m, armed=True, landed=False, estimate=0.55):
    t = t0
    for k in range(int(round(seconds / DT))):
        t = t0 + k * DT
        h.update(t, armed, landed, height_m, estimate)
    return t + DT


def test_never_valid_below_1_m_above_the_ground_it_took_off_from():
    h = HoverThrustValidity()
    t = fly(h, 0.0, 1.0, 0.10, landed=True)                    # on its feet: the ground is at 0.10 m
    t = fly(h, t, 10.0, 0.10 + IN_AIR_DIST_BOTTOM_M - 0.05)    # 0.95 m up for 10 s
    assert not h.in_air and not h.valid and h.last_valid_throttle is None
    assert h.hover_throttle(0.5, True) == 0.5                  # MPC_THR_HOVER stands in


def test_valid_2_s_after_it_is_in_air_and_kept_after_the_landing():
    h = HoverThrustValidity()
    t = fly(h, 0.0, 1.0, 0.10, landed=True)
    t_up = t
    t = fly(h, t, VALID_HYSTERESIS_S - 0.1, 1.5)
    assert h.in_air and not h.valid
    t = fly(h, t, 0.2, 1.5, estimate=0.57)
    assert h.valid and t - t_up == pytest.approx(VALID_HYSTERESIS_S + 0.1, abs=DT)
    assert h.hover_throttle(0.5, True) == pytest.approx(0.57)
    assert h.hover_throttle(0.5, False) == 0.5                 # MPC_USE_HTE 0: the parameter
    t = fly(h, t, 0.5, 1.5, landed=True)                       # landed: out of the air, invalid …
    assert not h.in_air and not h.valid
    assert h.hover_throttle(0.5, True) == pytest.approx(0.57)  # … but its users keep the last valid value
    fly(h, t, 3.0, 1.5, armed=False)                           # disarmed: it does not run
    assert not h.valid


def test_without_a_vision_height_it_never_gets_into_the_air():
    h = HoverThrustValidity()
    fly(h, 0.0, 5.0, None)
    assert not h.in_air and not h.valid
