"""The emulated module FC's commander (sitl/fc_modes.py) on its own: the auto-disarms PX4 does on the floor."""

from famdq_sitl import px4_params
from famdq_sitl.fc_modes import AutoSub, Commander, Main


def _armed_in_land(params) -> Commander:
    c = Commander(params)
    c.last_attitude_s = 0.0
    c.set_landed(True, 0.0)
    assert c.request_arm(True, True, 0.0)[0] == 0                # forced: no stream needed for this test
    c._enter(Main.AUTO, AutoSub.LAND)
    return c


def test_preflight_auto_disarm_only_without_a_take_off_since_arming():
    """COM_DISARM_PRFLT disarms a module armed on the floor that never took off (PX4: _have_taken_off_since_arming);
    a module that flew and landed in Land with COM_DISARM_LAND −1 (the FAM-DQ files) stays armed. Before, the
    preflight rule disarmed that one too, 10 s after its touchdown (seen in a 44 s lock-step flight)."""
    p = dict(px4_params.defaults())
    p["COM_DISARM_LAND"], p["COM_DISARM_PRFLT"] = -1.0, 10.0
    never = _armed_in_land(p)
    assert never.update(9.9) == [] and never.armed
    assert never.update(10.1) == [(6, "Disarmed by auto preflight disarming")] and not never.armed
    flew = _armed_in_land(p)
    flew.set_landed(False, 1.0)                                    # took off …
    flew.set_landed(True, 5.0)                                     # … and landed
    assert flew.update(30.0) == [] and flew.armed
    p["COM_DISARM_LAND"] = 2.0                                     # PX4's own auto-disarm on land, when enabled
    assert flew.update(30.1) == [(6, "Disarmed by auto-disarm on land")] and not flew.armed
