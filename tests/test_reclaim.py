"""A link-loss descent takes its module back when the link returns high enough (famdq_link/reclaim.py), lock-step.

The template of tests/test_lockstep_failsafes.py: hover at 1 m, module-2's link cut both ways at 6 s. Its FC
leaves offboard after COM_OF_LOSS_T into Land; the supervisor starts the coordinated descent at 6.5 s.
"""

import numpy as np
import pytest

from famdq_sitl import faults as F
from test_lockstep_failsafes import T_FAULT, assert_safe_end, fly, scenario

HOVER_1M = {"kind": "hover", "point_m": [0.0, 0.0, 1.0], "duration_s": 4.0}


def _order(log):
    return [p for i, p in enumerate(log.phase) if i == 0 or p != log.phase[i - 1]]


def _touchdown_sink_mps(log) -> float:
    """The frame's sink speed over the last 0.1 s before its height stopped falling (the feet on the floor)."""
    t, z = np.array(log.t_s), np.array(log.z_m)
    sink = -np.gradient(z, t)
    airborne = np.where((t > T_FAULT) & (z > z.min() + 0.02))[0]
    last = airborne[-1]
    return float(sink[last - 10:last + 1].mean())


@pytest.mark.parametrize("back_s", [0.8, 1.0])
def test_the_module_heard_again_is_taken_back_and_lands_closed_loop(back_s):
    sim, log, _ = fly(scenario(mission=HOVER_1M, duration_s=20.0,
                               links={"module2": {"outages": [[T_FAULT, T_FAULT + back_s]]}}))
    events = assert_safe_end(sim, log, "link_loss")
    order = _order(log)
    assert order[order.index("descent"):][:4] == ["descent", "land", "maybe_landed", "disarm"], order
    assert any("reclaim: module2 heard again" in e for e in events), events
    recovered = [e for e in sim.controller.events if e.kind == "recovered"]
    assert len(recovered) == 1 and "module2 back in offboard" in recovered[0].text, events
    assert recovered[0].t_s - (T_FAULT + back_s) < 0.5           # asked again every 0.2 s until it takes
    assert sim.controller.supervisor.counters.get("reclaimed") == 1
    assert sim.fcs[1].counters["failsafe_offboard_loss"] == 1    # it had been in its own Land
    assert "offboard_lost" not in sim.controller.supervisor.failsafes   # the ACK stood for the mode (1 Hz heartbeat)
    assert _touchdown_sink_mps(log) < 0.25                        # the landing's final rate (0.15), not Land's 0.6


def test_a_link_back_only_near_the_floor_finishes_the_descent():
    sim, log, _ = fly(scenario(mission=HOVER_1M, duration_s=20.0,
                               links={"module2": {"outages": [[T_FAULT, T_FAULT + 1.9]]}}))
    events = assert_safe_end(sim, log, "link_loss")
    assert "land" not in _order(log)[_order(log).index("descent"):], _order(log)
    assert not any(e.kind in ("reclaim", "recovered") for e in sim.controller.events), events


def test_a_module_that_left_offboard_itself_is_not_taken_back():
    # Only the uplink cut (its telemetry keeps coming): the module leaves offboard on its own COM_OF_LOSS_T — its
    # FC's decision, which the supervisor does not undo when the setpoints reach it again.
    def cut(sim):
        tap = F.EndpointTap(sim, 1, toward="fc")
        tap.drop_window(T_FAULT, T_FAULT + 0.8)
        return tap
    sim, log, _ = fly(scenario(mission=HOVER_1M, duration_s=20.0), cut)
    events = assert_safe_end(sim, log, "offboard_lost")
    assert not any(e.kind in ("reclaim", "recovered") for e in sim.controller.events), events
