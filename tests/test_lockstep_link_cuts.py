"""A module's link cut at other moments of a flight than the failsafe tests' mid-hover (issue 4, "a module link
lost: coordinated descent that keeps the vehicle upright"), lock-step on the MuJoCo plant, the template of
tests/test_lockstep_failsafes.py (take-off to 0.5 m, hover). The link is cut both ways for 4 s.

Found by cutting either module's link every 0.2 s from 3 to 6 s (lift-off is at 2.86 s) with seeds 3–6: 60 of
those 128 flights tipped over before these changes, 7 after (python -m famdq_tools.link_cut_grid --seeds 3,4,5,6):
  * in the EE weight's hand-over after lift-off (liftoff.py) a lost module-1 dropped the weight's feed-forward
    after FDQ_FF_TMO and pitched the frame 15° — its FC now hands a stale feed-forward to its integral;
  * the rod rolled past "cannot hold the roll" before the link-loss timeout, and the thrust-loss descent flew
    the deaf module too — a quiet module's link is now judged first (thrust_watch.LINK_QUIET_S);
  * the yaw-damping tilt of the module we fly made it strike the floor on one corner at the lost module's
    MPC_LAND_SPEED — the descent flies level for its last DESCENT_LEVEL_M;
  * the transfer to the mission's start dipped the thrust 30 % (12 cm in 0.5 s) and pitched the frame 11°, a
    module cut then stayed frozen at that thrust — the transfer's acceleration is now bounded
    (takeoff.transfer_accel_mps2);
  * the lost module's Land flew level, so its end kept its speed across the rod to the floor. It now holds its
    engage point on its dead-reckoned position, as PX4's Land does (sitl/fc_land_hold.py). That took the hover
    grid from 7 of 128 tipped to 1, and a circle grid (seeds 3–4, cuts at 6–8.8 s) from 13 of 32 to 3.
"""

import dataclasses

import pytest

from test_lockstep_failsafes import fly, scenario


def cut(module: str, t0_s: float, seed: int):
    sc = scenario(duration_s=20.0, links={module: {"outages": [[t0_s, t0_s + 4.0]]}})
    return fly(dataclasses.replace(sc, seed=seed))


def assert_down_upright(sim, log, module: str, t0_s: float) -> list:
    c, tr = sim.controller, sim.plant.truth()
    events = [f"{e.t_s:.2f} {e.kind}: {e.text}" for e in c.events]
    assert not tr.crashed, (tr.crash_reason, events)
    assert c.phase == "done" and tr.on_ground and log.tilt_deg[-1] < 30.0, events
    assert log.max_tilt_deg(t0_s) < 20.0, events             # measured ≤ 13.0° (4 seeds)
    flown = 1 if module == "module1" else 0
    assert not sim.fcs[flown].armed, events                  # the module we fly is disarmed; the lost one is
    assert "link_loss" in c.supervisor.failsafes, events     # left to its own Land (COM_DISARM_LAND −1)
    return events


@pytest.mark.parametrize("seed", [3, 4, 5, 6])
def test_module1_lost_in_the_ee_weights_hand_over_lands_upright(seed):
    """Cut 0.5 s after lift-off, 1.5 s before the hand-over ends: all four seeds tipped over at touchdown before
    (air tilt 7–17°, 0.46–0.80 m/s across the floor); now ≤ 13° and 0.06–0.36 m/s, down upright."""
    sim, log, _ = cut("module1", 3.4, seed)
    assert_down_upright(sim, log, "module1", 3.4)


@pytest.mark.parametrize("module", ["module1", "module2"])
def test_a_link_cut_in_the_hover_is_judged_by_the_silence_not_as_a_thrust_loss(module):
    """The rod rolls 5° off within 0.3 s of the cut, before link_loss_s: before, "cannot hold the roll" fired
    first (a thrust loss) and its descent flew the deaf module too; now the first failsafe is the link loss."""
    sim, log, _ = cut(module, 5.2, 3)
    events = assert_down_upright(sim, log, module, 5.2)
    first = next(e for e in sim.controller.events if e.kind == "failsafe")
    assert first.text.startswith(f"link_loss: {module} silent for"), events
    assert "saturation" not in sim.controller.supervisor.failsafes, events


@pytest.mark.parametrize("module, t0_s, across_max_mps", [("module1", 8.0, 0.3), ("module2", 8.4, 0.3),
                                                         ("module1", 7.6, 0.4)])
def test_a_module_lost_in_the_circle_holds_its_engage_point_and_lands_upright(module, t0_s, across_max_mps):
    """Cut in the circle (0.47 m/s): the lost module's Land holds the point where it was engaged on its dead-reckoned
    position (PX4's Land, sitl/fc_land_hold.py). When it flew level, this end kept its speed across the rod to the floor:
    0.67 and 0.63 m/s at touchdown, and both tipped over. With the hold: 0.10 m/s each, down upright. The circle
    grid (seeds 3–4, cuts 6–8.8 s) went from 13 of 32 tipped to 3. Module-1 lost at 7.6 s still tipped over with
    the hold alone: the flown module-2's end slid at 0.38 m/s; the descent's brake on it (DESCENT_BRAKE_PER_S) lands
    it upright, and the grid at 1 of 32."""
    from famdq_tools.link_cut_grid import fly_cut
    r = fly_cut(3, module, t0_s, mission="circle")
    assert not r["crashed"], r
    assert r["final_phase"] == "done" and r["first_failsafe"].startswith("link_loss"), r
    assert r["touchdown"] is not None and r["touchdown"][1] < across_max_mps, r   # across the floor: 0.10, 0.10, 0.33
    held, level = r["lost_land_steps"]
    assert held > 100 and level == 0, r                                        # its Land held, never level
