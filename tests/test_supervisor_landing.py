"""Regression: a landing's timeout counts from the start of the landing, not of the phase before it.

A mission tracked longer than failsafe.landing_timeout_s once ended the landing on its first tick
("landing timeout 38 s" at 1 m: disarmed in the air, found in the lock-step SITL)."""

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
