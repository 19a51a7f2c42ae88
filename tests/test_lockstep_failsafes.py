"""Failsafes in lock-step flights on the MuJoCo plant (issue 4, "Show"): each fault injected mid-hover,
each failsafe named with an Event and its reason, and the vehicle down (plant truth on the ground),
upright (frame tilt < 30° at the end, never `crashed`), both FCs disarmed within a bounded time, and
nothing non-finite on a link or at the rotors.

One template: take off to 0.5 m (shortened take-off), hover, fault at T_FAULT = 6.0 s (tracking began
at 5.4 s), run until the controller is finished (≤ 16 s simulated). The faults come from the scenario
keys (mocap dropouts/jump, link outages) or from famdq_sitl.faults (one-way uplink outage, corrupted
controller output, plant thrust loss). tests/test_flight.py covers the same failsafes on a fake plant.
"""

import numpy as np
import pytest

from famdq_link.flight_config import load_flight_config
from famdq_sitl import faults as F
from famdq_sitl.lockstep import LockstepSim
from famdq_sitl.scenario import bundled_scenario, load_scenario

T_FAULT = 6.0
DISARM_WITHIN_S = 8.0       # landing begun → both FCs disarmed (measured 1.0–4.0 s; a lost module: forced after 3 s)
LANDING = ("land", "descent", "blind_land", "disarm")
MAX_TILT_IN_FLIGHT_DEG = 45.0   # the frame pitches to accelerate (it carries the thrust); measured ≤ 34° here
# The template (take-off to 0.5 m, a hover at 0.5 m) lives with the link-cut grid that flies it too.
from famdq_tools.link_cut_grid import scenario, short_config  # noqa: E402


def fly(scen, setup=None, config=None):
    """Run to the end (finished, crashed, or duration). Returns (sim, TruthLog, setup's object)."""
    sim = LockstepSim(scen, flight_config=config or short_config())
    log = F.TruthLog(sim)
    obj = setup(sim) if setup is not None else None
    try:
        for _ in range(int(scen.duration_s / sim.dt_s)):
            sim.step()
            if sim.controller.finished or sim.plant.truth().crashed:
                break
    finally:
        sim.close()
    return sim, log, obj


def assert_safe_end(sim, log, failsafe: str | None):
    c, tr = sim.controller, sim.plant.truth()
    events = [f"{e.t_s:.2f} {e.kind}: {e.text}" for e in c.events]
    assert not tr.crashed, (tr.crash_reason, events)
    if failsafe is not None:
        assert failsafe in c.supervisor.failsafes, events
        assert any(e.kind == "failsafe" and e.text.startswith(failsafe + ":") and e.t_s >= T_FAULT
                   for e in c.events), events
    assert c.phase == "done" and c.finished, events
    assert tr.on_ground and log.tilt_deg[-1] < 30.0
    assert log.max_tilt_deg(T_FAULT) < MAX_TILT_IN_FLIGHT_DEG
    assert not any(fc.armed for fc in sim.fcs)
    t_land = next(t for t, ph in zip(log.t_s, log.phase) if t >= T_FAULT and ph in LANDING)
    t_disarmed = log.disarmed_at_s()
    assert t_disarmed is not None and t_disarmed - t_land < DISARM_WITHIN_S, (t_land, t_disarmed, events)
    for fc in sim.fcs:                               # nothing non-finite crossed a link or reached a rotor
        assert fc.counters["rx_nonfinite"] == 0 and fc.counters["imu_nonfinite"] == 0
    assert sim.plant.bad_command_count == 0
    return events


def test_mocap_dropout_holds_on_the_prediction_then_resumes():
    sim, log, _ = fly(scenario(mocap={"dropouts": [[T_FAULT, T_FAULT + 0.3]]}))   # shorter than mocap_hold_s
    events = assert_safe_end(sim, log, "mocap_stale")
    assert sim.controller.mission_completed
    assert any(e.kind == "recovered" and "resuming track" in e.text for e in sim.controller.events), events
    assert "mocap_hold" in log.phase and "blind_land" not in log.phase
    i0, i1 = log.t_s.index(log.first_time("mocap_hold")), log.t_s.index(log.first_time("mocap_hold")) + 30
    assert max(abs(z - 0.5) for z in log.z_m[i0:i1]) < 0.05     # held on the prediction, truth


def test_mocap_dropout_longer_than_the_hold_lands():
    """stale → hold mocap_hold_s → blind landing → the mocap back at 7 s → closed-loop landing → disarm.
    (A dropout to the ground from 1 m: tests/test_lockstep_failsafes_more.py.)"""
    sim, log, _ = fly(scenario(mocap={"dropouts": [[T_FAULT, T_FAULT + 1.0]]}))
    events = assert_safe_end(sim, log, "mocap_stale")
    assert not sim.controller.mission_completed
    order = [p for i, p in enumerate(log.phase) if i == 0 or p != log.phase[i - 1]]
    assert order[order.index("mocap_hold"):][:5] == ["mocap_hold", "blind_land", "land", "maybe_landed", "disarm"], order
    hold = log.first_time("blind_land") - log.first_time("mocap_hold")
    assert hold == pytest.approx(sim.config.failsafe.mocap_hold_s, abs=0.03)
    assert any(e.kind == "recovered" and "closed-loop landing" in e.text for e in sim.controller.events), events


def test_mocap_jump_is_rejected_then_reinitialised():
    sim, log, _ = fly(scenario(mocap={"jump_at_s": T_FAULT, "jump_m": [0.4, 0.0, 0.0]}))
    events = assert_safe_end(sim, log, "mocap_stale")
    assert any(e.kind == "recovered" for e in sim.controller.events), events
    health = sim.controller.estimator.health.counters
    assert health["jumps"] >= 20 and health["reinit"] >= 1, health   # rejected until jump_reinit_count agree


def test_module2_link_lost_both_ways_descends_level():
    sim, log, _ = fly(scenario(links={"module2": {"outages": [[T_FAULT, T_FAULT + 3.0]]}}))
    assert_safe_end(sim, log, "link_loss")
    assert "descent" in log.phase
    assert sim.fcs[1].counters["failsafe_offboard_loss"] == 1      # module-2 ran its own COM_OF_LOSS_T → Land
    t_d = log.first_time("descent")
    assert t_d - T_FAULT < 0.7                                      # link_loss_s = 0.5 s


@pytest.mark.parametrize("module", [0, 1])
def test_uplink_outage_longer_than_com_of_loss_t_leaves_offboard(module):
    def cut(sim):
        tap = F.EndpointTap(sim, module, toward="fc")      # central → module only; its telemetry still arrives
        tap.drop_window(T_FAULT, T_FAULT + 3.0)
        return tap
    sim, log, tap = fly(scenario(), cut)
    events = assert_safe_end(sim, log, "offboard_lost")
    assert tap.dropped > 100
    assert any(f"module{module + 1} left offboard" in e for e in events), events
    assert sim.fcs[module].counters["failsafe_offboard_loss"] == 1
    assert sim.fcs[1 - module].counters["failsafe_offboard_loss"] == 0
    assert "link_loss" not in sim.controller.supervisor.failsafes    # the downlink was fine
    assert log.first_time("descent") - T_FAULT < 2.0   # COM_OF_LOSS_T 0.5 s + the next 1 Hz HEARTBEAT


def test_nonfinite_controller_output_is_refused_and_the_last_safe_setpoint_held():
    sim, log, bad = fly(scenario(), lambda s: F.NonFiniteOutput(s, T_FAULT, T_FAULT + 0.06))   # < nonfinite_s
    events = assert_safe_end(sim, log, None)
    c = sim.controller
    assert bad.corrupted >= 5 and c.counters["nonfinite_refused"] == bad.corrupted
    assert c.supervisor.counters.get("nonfinite") == 1 and c.supervisor.failsafes == []
    assert any(e.kind == "nonfinite" and "last safe setpoint" in e.text for e in c.events), events
    assert c.mission_completed
    i = log.t_s.index(log.first_time("track"))
    assert max(abs(z - 0.5) for t, z in zip(log.t_s[i:], log.z_m[i:]) if t < T_FAULT + 1.0) < 0.03


def test_geofence_exit_lands():
    mission = {"kind": "waypoints", "max_speed_mps": 0.6,
               "waypoints": [{"p_m": [0.0, 0.0, 0.5], "hold_s": 0.6}, {"p_m": [1.2, 0.0, 0.5]}]}
    sim, log, _ = fly(scenario(mission, duration_s=16.0), config=short_config(max_m=[0.6, 3.0, 3.0]))
    events = assert_safe_end(sim, log, "geofence")
    assert not sim.controller.mission_completed
    x_max = max(p[0] for p in log.p_w)
    assert 0.6 < x_max < 0.9, (x_max, events)                # caught at the fence, stopped soon after


def test_thrust_drop_scales_the_plant_rotors_only():
    """The plant-side injector used to probe the saturation failsafe (see the H10 report): module-2's
    rotor thrust targets × scale from t_s, module-1's untouched, the controller's model unchanged."""
    sim = LockstepSim(scenario(duration_s=1.0), flight_config=short_config())
    try:
        drop = F.ThrustDrop(sim, 0.5, 0.6, ramp_s=0.2, module=1)
        u = [0.5, 0.5, 0.5, 0.5]
        sim.clock.set(0.4)
        sim.plant.set_rotor_commands(0, u)
        sim.plant.set_rotor_commands(1, u)
        full = np.array(sim.plant.data.ctrl[:8])
        assert np.allclose(full[4:], full[:4]) and full[0] > 0
        for t, k in ((0.6, 0.8), (0.8, 0.6), (5.0, 0.6)):
            sim.clock.set(t)
            sim.plant.set_rotor_commands(0, u)
            sim.plant.set_rotor_commands(1, u)
            assert np.allclose(sim.plant.data.ctrl[4:8], k * full[4:]) and np.allclose(sim.plant.data.ctrl[:4], full[:4])
        assert drop.scale_now == pytest.approx(0.6)
    finally:
        sim.close()


def test_bundled_failsafe_scenarios_load_with_their_fault():
    """sitl/scenarios/failsafe_*.toml (for `famdq run`, default flight config): valid, and the fault is on."""
    faults = {"failsafe_mocap_dropout": lambda s: s.mocap.dropouts == [[10.0, 30.0]],
              "failsafe_mocap_freeze": lambda s: s.mocap.freeze == [[10.0, 30.0]],
              "failsafe_link_loss": lambda s: s.links.module2.outages == [[10.0, 14.0]] and not s.links.module1.outages,
              "failsafe_geofence": lambda s: max(w.p_m[0] for w in _waypoints(s)) > load_flight_config().geofence.max_m[0]}
    for name, has_fault in faults.items():
        scen = load_scenario(bundled_scenario(name))
        assert scen.name == name and has_fault(scen), name


def _waypoints(scen):
    from famdq_link.mission import mission_from_dict
    return mission_from_dict(scen.mission, scen.path, "mission").spec.waypoints
