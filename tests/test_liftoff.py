"""The supervisor's lift-off inputs (famdq_link/liftoff.py): the position loop's vertical integrator rises at
takeoff.liftoff_ramp_mps3 from the climb's start until the vehicle is airborne; τ_d1 feeds the EE weight's
moment forward from the climb's start, handed over to module-1's integral after lift-off.

Closed forms on the position controller, the supervisor's on/off logic on the fake world of
tests/test_supervisor.py, and the lock-step case the randomized fault sweep found tipping over at take-off."""

import dataclasses
import math

import pytest
from test_supervisor import CFG, DT, Z_GROUND, World, flown

from famdq_link.control.position import PositionController
from famdq_link.gains import load_gains
from famdq_link.liftoff import EE_WEIGHT_HANDOVER_S
from famdq_link.supervisor import Supervisor
from famdq_link.vehicle import load_vehicle

VEHICLE = load_vehicle()
GAINS = load_gains()


def _still(ctrl, ticks, dt=0.01):
    """`ticks` updates with the vehicle exactly on its reference (every error zero): only the ramp integrates."""
    outs = [ctrl.update((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), dt)
            for _ in range(ticks)]
    return outs[-1]


def test_the_ramp_raises_the_vertical_integrator_at_its_rate_up_to_the_limit():
    ctrl = PositionController(VEHICLE.total_mass_kg, GAINS.position, GAINS.velocity)
    ctrl.integrator_ramp_z_mps3 = 3.0
    out = _still(ctrl, 50)                                  # 0.5 s
    assert ctrl.integrator_mps2 == pytest.approx([0.0, 0.0, 1.5], abs=1e-12)
    # the 50th tick's command used the integrator before its own step: thrust 3 × 0.49 m/s² above the weight
    assert out.a_w == pytest.approx((0.0, 0.0, 1.47), abs=1e-12)
    assert out.f_w[2] == pytest.approx(VEHICLE.total_mass_kg * (1.47 + ctrl.g))
    _still(ctrl, 200)                                       # 2.5 s in all: 7.5 m/s² asked, the limit holds
    assert ctrl.integrator_mps2[2] == GAINS.velocity.integrator_limit_mps2
    ctrl.integrator_ramp_z_mps3 = 0.0                       # airborne: the value reached is kept
    _still(ctrl, 10)
    assert ctrl.integrator_mps2[2] == GAINS.velocity.integrator_limit_mps2
    ctrl.reset()
    assert ctrl.integrator_ramp_z_mps3 == 0.0 and ctrl.integrator_mps2 == [0.0, 0.0, 0.0]


def test_the_ramp_waits_while_the_allocation_gives_up_force_or_the_climb_is_at_its_limit():
    ctrl = PositionController(VEHICLE.total_mass_kg, GAINS.position, GAINS.velocity)
    ctrl.integrator_ramp_z_mps3 = 3.0
    ctrl.hold_integrator = True
    _still(ctrl, 20)
    assert ctrl.integrator_mps2[2] == 0.0
    ctrl.hold_integrator = False
    # 1 m below the reference: the climb asks for more than max_climb_accel → clamped, the ramp waits
    vg = GAINS.velocity
    ctrl.integrator_mps2[2] = 0.5
    out = ctrl.update((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.01)
    assert out.a_w[2] == vg.max_climb_accel_mps2
    assert ctrl.integrator_mps2[2] == 0.5


class _Pinned(World):
    """The fake world with the vehicle held on the floor (it cannot lift off)."""

    def _dynamics(self, out):
        pass


def _takeoff_outputs(w):
    return [o for o in w.outputs if o.phase == "takeoff" and o.control == "track"]


def test_a_vehicle_that_follows_its_climb_gets_no_ramp():
    """The fake world tracks the reference exactly: it never lags the climb by liftoff_lag_m, so no ramp (on the
    nominal plant the ramp's rise would only stay in the integrator); it is airborne once 2 cm up, said once."""
    w = flown()
    assert w.run_until(lambda w: w.sup.phase == "transfer", max_s=30.0), w.text()
    assert all(o.liftoff_ramp_mps3 == 0.0 for o in w.outputs)
    airborne = [e for e in w.events if e.kind == "takeoff"]
    assert len(airborne) == 1 and "airborne" in airborne[0].text, w.text()


class _Sticky(World):
    """The fake world with the vehicle held on the floor for the first HOLD_S of the climb, then tracking."""
    HOLD_S = 1.0

    def _dynamics(self, out):
        climb = self.sup._climb
        if out.control == "track" and climb is not None and self.t < climb[0] + self.HOLD_S:
            return
        super()._dynamics(out)


def test_a_vehicle_left_behind_by_its_climb_gets_the_ramp_until_airborne_then_never_again():
    w = _Sticky(Supervisor(CFG, VEHICLE, flown().sup.mission))
    assert w.run_until(lambda w: w.sup.phase == "transfer", max_s=30.0), w.text()
    to = CFG.takeoff
    t0 = w.sup._climb[0]
    t_air = next(e.t_s for e in w.events if e.kind == "takeoff")
    assert t0 + _Sticky.HOLD_S < t_air < t0 + _Sticky.HOLD_S + 0.1        # released, then 2 cm up at once
    times = [round(k * DT, 9) for k in range(len(w.outputs))]
    for k, (t, o) in enumerate(zip(times, w.outputs)):
        if o.phase != "takeoff" or o.control != "track" or t >= t_air:
            assert o.liftoff_ramp_mps3 == 0.0, t
            continue
        # on the floor (Z_GROUND): the ramp runs once the reference of the tick before is 1 cm up
        lag = w.outputs[k - 1].reference.p_w[2] - Z_GROUND if w.outputs[k - 1].reference is not None else 0.0
        if t < t0 + _Sticky.HOLD_S and lag > to.liftoff_lag_m + 1e-3:
            assert o.liftoff_ramp_mps3 == to.liftoff_ramp_mps3, t
        elif lag < to.liftoff_lag_m - 1e-3:
            assert o.liftoff_ramp_mps3 == 0.0, t
    assert sum(1 for o in w.outputs if o.liftoff_ramp_mps3 > 0.0) > 20
    assert sum(1 for e in w.events if e.kind == "takeoff") == 1


def test_the_ee_weight_is_fed_in_full_until_airborne_then_handed_over_linearly():
    w = flown()
    assert w.run_until(lambda w: w.sup.phase == "track", max_s=40.0), w.text()
    t_lift = next(e.t_s for e in w.events if e.kind == "takeoff")
    times = [round(k * DT, 9) for k in range(len(w.outputs))]
    for t, o in zip(times, w.outputs):
        if o.control != "track":
            assert o.ee_weight_share == 0.0                   # idle on the floor, before the climb
        elif t < t_lift:
            assert o.ee_weight_share == 1.0, t
        else:
            assert o.ee_weight_share == pytest.approx(max(0.0, 1.0 - (t - t_lift) / EE_WEIGHT_HANDOVER_S), abs=1e-9)
    assert w.outputs[-1].ee_weight_share == 0.0 and times[-1] - t_lift > EE_WEIGHT_HANDOVER_S


def test_a_vehicle_that_stays_on_the_floor_keeps_the_ramp_until_the_cannot_lift_off_failsafe():
    w = _Pinned(Supervisor(CFG, VEHICLE, flown().sup.mission))
    assert w.run_until(lambda w: w.sup.terminal, max_s=30.0), w.text()
    outs = _takeoff_outputs(w)
    lagging = [o for o in outs if o.reference.p_w[2] - Z_GROUND > CFG.takeoff.liftoff_lag_m + 0.002]
    assert lagging and all(o.liftoff_ramp_mps3 == CFG.takeoff.liftoff_ramp_mps3 for o in lagging)
    assert "saturation" in w.sup.failsafes and "cannot lift off" in w.text()
    assert not any(e.kind == "takeoff" for e in w.events)


def test_no_ramp_without_a_fresh_height():
    w = _Pinned(Supervisor(CFG, VEHICLE, flown().sup.mission))
    assert w.run_until(lambda w: w.sup.phase == "takeoff" and w.outputs[-1].liftoff_ramp_mps3 > 0.0, max_s=30.0)
    w.fresh = False
    w.step()
    assert w.outputs[-1].liftoff_ramp_mps3 == 0.0


def test_ramp_zero_in_the_config_turns_it_off_and_keeps_the_hand_over():
    cfg = dataclasses.replace(CFG, takeoff=dataclasses.replace(CFG.takeoff, liftoff_ramp_mps3=0.0))
    w = flown(cfg=cfg)
    assert w.run_until(lambda w: w.sup.phase == "transfer", max_s=30.0), w.text()
    assert all(o.liftoff_ramp_mps3 == 0.0 for o in w.outputs)
    assert sum(1 for e in w.events if e.kind == "takeoff") == 1
    assert max(o.ee_weight_share for o in w.outputs) == 1.0


# ---- lock-step: the case the randomized fault sweep found (famdq_tools.fault_sweep, seed 5035) -------------

HEAVY_WEAK_LAGGY = {
    "name": "liftoff", "duration_s": 7.0,
    "window": {"relative_to": "mission", "start_s": 0.5, "end_s": 1.0},
    "mission": {"kind": "hover", "point_m": [0.0, 0.0, 1.0], "duration_s": 3.0},
    "plant": {"mass_scale": 1.086, "thrust_scale": 0.916, "inertia_scale": 1.08},
    "wind": {"velocity_w_mps": [0.154, 0.354, 0.0], "gust_std_mps": 0.136},
    "links": {"module1": {"latency_s": 0.011, "jitter_s": 0.004, "loss": 0.05},
              "module2": {"latency_s": 0.004, "jitter_s": 0.004, "loss": 0.02}},
    "mocap": {"rate_hz": 120.0, "latency_s": 0.005},
}


@pytest.mark.parametrize("seed", [1, 3])
def test_a_heavy_weak_plant_lifts_off_upright(seed):
    """Mass × 1.086 and thrust × 0.916 (T/W 1.51 instead of 1.79), 11 ms / 5 % loss on module-1's link, 120 Hz
    mocap, wind. Without the ramp (liftoff_ramp_mps3 = 0, as before) both seeds crash at take-off: the vehicle
    sat light on its feet, module-1 rocked on one foot, the frame pitched about the rod past what module-1 can
    correct and a propeller hit the floor (measured: 83° of frame tilt). With it (and the EE weight fed forward
    at lift-off): airborne 1.04 s into the climb, frame tilt ≤ 5.3° (measured)."""
    from famdq_sitl.lockstep import run_scenario
    from famdq_sitl.scenario import scenario_from_dict

    tilt_deg = [0.0]

    def on_tick(sim):
        if sim.controller.supervisor._climb is not None:
            R = sim.plant.truth().R_w[0]                       # the frame
            tilt_deg[0] = max(tilt_deg[0], math.degrees(math.acos(max(-1.0, min(1.0, float(R[2][2]))))))

    _, sim = run_scenario(scenario_from_dict({**HEAVY_WEAK_LAGGY, "seed": seed}), on_tick=on_tick)
    c, tr = sim.controller, sim.plant.truth()
    events = [f"{e.t_s:.2f} {e.kind}: {e.text}" for e in c.events]
    assert not tr.crashed, (tr.crash_reason, events)
    airborne = [e for e in c.events if e.kind == "takeoff"]
    assert len(airborne) == 1, events
    assert airborne[0].t_s - c.supervisor._climb[0] < 1.3, events       # measured 1.04 s both
    assert tr.p_w[0][2] > 0.5 and c.supervisor.failsafes == [], events  # climbing, nothing failed safe
    assert tilt_deg[0] < 15.0, events                                    # measured 5.3° / 4.7°
