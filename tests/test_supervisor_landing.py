"""Regression: a landing's timeout counts from the start of the landing, not of the phase before it.

A mission tracked longer than failsafe.landing_timeout_s once ended the landing on its first tick
("landing timeout 38 s" at 1 m: disarmed in the air, found in the lock-step SITL)."""

import pytest
from test_supervisor import CFG, Z_GROUND, flown

from famdq_link.mission import mission_from_dict


def test_long_mission_lands_by_touchdown_not_timeout():
    long_s = CFG.failsafe.landing_timeout_s + 5.0
    w = flown(mission_from_dict({"kind": "hover", "point_m": [0.0, 0.0, 1.0], "duration_s": long_s}))
    assert w.run_until(lambda w: w.sup.terminal, max_s=long_s + 60.0), w.text()
    assert "landing timeout" not in w.text()
    assert "touchdown" in w.text()
    land_ticks = sum(1 for o in w.outputs if o.phase == "land")
    assert land_ticks * 0.01 > 2.0                     # it really descended from 1 m at the descent rate
    assert w.p[2] == Z_GROUND and w.sup.mission_completed


def test_the_last_part_of_the_landing_is_flown_at_the_final_descent_rate():
    """descent_mps down to slow_height_m above the ground point, final_descent_mps from there to the floor
    (the slow-down blended in above it): a 0.3 m/s touchdown bounced and rocked a module on its feet past the
    tipping point in 2 of 100 hover-and-land cases of the randomized envelope (lock-step SITL); 0 of 100 now."""
    ld = CFG.landing
    w = flown()
    assert w.run_until(lambda w: w.sup.terminal, max_s=60.0), w.text()
    land = [o.reference for o in w.outputs if o.phase == "land"]
    ground = Z_GROUND
    fast = [-r.v_w[2] for r in land if r.p_w[2] > ground + ld.slow_height_m + 0.1]
    slow = [-r.v_w[2] for r in land if ground < r.p_w[2] <= ground + ld.slow_height_m]
    assert max(fast) == pytest.approx(ld.descent_mps, rel=1e-9)
    assert slow and all(v == pytest.approx(ld.final_descent_mps, rel=1e-9) for v in slow)
    assert "touchdown" in w.text() and w.p[2] == Z_GROUND
