"""The failsafes H10 found not ending safely on the MuJoCo plant (issue 4, H14): an EE attitude the
servo cannot reach is refused before anything flies; further cases (blind landing to the ground, a
frozen mocap) fly lock-step with the template of tests/test_lockstep_failsafes.py."""

import math

import numpy as np
import pytest

from famdq_link.config import ConfigError
from famdq_link.frames import rot_from_euler_zyx, rot_y, rot_z
from famdq_link.mission import load_mission, mission_from_dict, servo_angle_upright_rad


@pytest.mark.parametrize("pitch_deg", [150.0, -150.0])
def test_ee_attitude_beyond_the_servo_travel_is_refused(tmp_path, pitch_deg):
    f = tmp_path / "m.toml"
    f.write_text(f'[mission]\nkind = "hover"\npoint_m = [0, 0, 1]\nduration_s = 5\n'
                 f'ee_attitude_deg = [0, {pitch_deg}, 0]\n')
    with pytest.raises(ConfigError) as e:
        load_mission(f)
    err = e.value
    assert err.key == "mission.ee_attitude_deg" and err.line == 5 and str(f) in str(err)
    assert "servo" in err.reason and "120" in err.reason and f"{pitch_deg:.1f}°" in err.reason


def test_ee_attitude_within_the_travel_and_sines_beyond_it():
    assert mission_from_dict({"kind": "hover", "point_m": [0, 0, 1], "duration_s": 2,
                              "ee_attitude_deg": [0, 110, 0]}).kind == "hover"
    with pytest.raises(ConfigError, match="segments"):   # 100° base + 30° sine reaches 130°
        mission_from_dict({"kind": "attitude", "point_m": [0, 0, 1], "ee_attitude_deg": [0, 100, 0],
                           "segments": [{"duration_s": 4, "pitch": {"amplitude_deg": 30, "period_s": 2}}]})


def test_servo_angle_upright_closed_forms():
    # R_we = R_z(ψ) R_y(θ): the frame level at yaw ψ, the servo at θ.
    for psi in (-2.0, 0.0, 0.7):
        for th in (-2.5, -1.0, 0.0, 0.4, 2.0):
            assert servo_angle_upright_rad(rot_z(psi) @ rot_y(th)) == pytest.approx(th, abs=1e-9)
    # An EE roll about x_e tilts the rod; the servo angle is unchanged for a small pitch.
    R = rot_from_euler_zyx(math.radians(20), math.radians(30), 0.0)
    th = servo_angle_upright_rad(R)
    b3 = R @ rot_y(th).T @ np.array([0.0, 0.0, 1.0])          # the frame's z axis, R_wb = R_we R_y(θ)ᵀ
    y_e = R[:, 1]
    best = np.array([0.0, 0.0, 1.0]) - y_e[2] * y_e
    assert b3 @ best / np.linalg.norm(best) == pytest.approx(1.0, abs=1e-9)   # as upright as the rod allows



# ---- the "cannot hold altitude" rule on the supervisor alone (tests/test_supervisor.py's toy world) ----

from test_supervisor import DT, VEHICLE, World, flown  # noqa: E402
from famdq_link import supervisor as S  # noqa: E402
from famdq_link.vehicle import GRAVITY_MPS2  # noqa: E402
from famdq_link.mission import mission_from_dict as _mission  # noqa: E402


class SinkingWorld(World):
    """Tracking gives way: from `t_sink` the toy vehicle sinks at sink_mps whatever the reference; level
    thrust is delivered × thrust_scale (a weakened plant)."""

    def __init__(self, sup, sink_mps, t_sink, thrust_scale=0.6):
        super().__init__(sup)
        self.sink_mps, self.t_sink, self.thrust_scale = sink_mps, t_sink, thrust_scale

    def _dynamics(self, out):
        if out.control == "track" and self.t >= self.t_sink:
            self.p = np.array([out.reference.p_w[0], out.reference.p_w[1], self.p[2] - self.sink_mps * DT])
            self.v = np.array([0.0, 0.0, -self.sink_mps])
            return
        if out.control == "level":
            out = type(out)(out.phase, control="level", thrust_n=tuple(self.thrust_scale * f for f in out.thrust_n))
        super()._dynamics(out)


def _sinking(sink_mps):
    w0 = flown(_mission({"kind": "hover", "point_m": [0, 0, 1], "duration_s": 30.0}))
    w = SinkingWorld(w0.sup, sink_mps, t_sink=math.inf)
    assert w.run_until(lambda w: w.sup.phase == "track", 60), w.text()
    w.t_sink = w.t
    return w


def test_sinking_faster_than_the_threshold_is_cannot_hold_altitude():
    w = _sinking(0.5)
    t0 = w.t
    assert w.run_until(lambda w: w.sup.phase == "descent", 1.0), w.text()
    # below by ALT_LOSS_M after 0.1 s at 0.5 m/s, then held ALT_LOSS_S (± a tick)
    assert w.t - t0 == pytest.approx(S.ALT_LOSS_M / 0.5 + S.ALT_LOSS_S, abs=2.5 * DT)
    assert w.sup.failsafes == ["saturation"] and "cannot hold altitude" in w.text()
    out = w.outputs[-1]
    M, k, v_d = VEHICLE.total_mass_kg, w.sup.cfg.failsafe.descent_gain_per_s, w.sup.cfg.landing.descent_mps
    f_n = min(VEHICLE.module_max_thrust_n, 0.5 * M * (GRAVITY_MPS2 + k * (-v_d + 0.5)))   # level rod: equal pair
    assert out.control == "level" and out.thrust_n == pytest.approx((f_n, f_n), abs=1e-6)
    assert w.run_until(lambda w: w.sup.terminal, 30), w.text()          # full thrust × 0.6 > weight: lands
    assert w.sup.phase == "done" and not any(m.armed for m in w.mods)


def test_sinking_slower_than_the_threshold_is_no_failsafe():
    w = _sinking(0.8 * S.ALT_LOSS_MPS)
    for _ in range(int(1.0 / DT)):                # 0.24 m below the reference, but not falling
        w.step()
    assert w.sup.phase == "track" and w.sup.failsafes == [], w.text()


# ---- lock-step flights (template and checks: tests/test_lockstep_failsafes.py) -----------------------

from test_lockstep_failsafes import T_FAULT, assert_safe_end, fly, load_flight_config, scenario  # noqa: E402
from famdq_sitl import faults as F  # noqa: E402


@pytest.mark.parametrize("scale", [0.55, 0.65])
def test_thrust_loss_cannot_hold_altitude_descends_level_at_full_thrust(scale):
    """Every rotor's thrust × scale from T_FAULT (0.2 s ramp): the controller's demand stays within the
    allocation (its outer loop caps the climb acceleration), so nothing saturates — before H14 the vehicle
    fell and tipped at the floor with no failsafe. Now: "cannot hold altitude" → level descent on both
    modules at up to full thrust (0.55 × 7.84 N = 4.3 N ≈ the 4.39 N weight) → touchdown → disarm."""
    sim, log, drop = fly(scenario(duration_s=10.0), lambda s: F.ThrustDrop(s, T_FAULT, scale, ramp_s=0.2))
    events = assert_safe_end(sim, log, "saturation")
    assert any("cannot hold altitude" in e for e in events), events
    assert drop.scale_now == pytest.approx(scale)
    t_fs = next(e.t_s for e in sim.controller.events if e.kind == "failsafe")
    assert t_fs - T_FAULT < 0.6, events                      # measured 0.34–0.37 s
    assert "descent" in log.phase and not sim.controller.mission_completed


@pytest.mark.parametrize("module", [0, 1])
def test_one_module_short_of_thrust_descends_keeping_the_rod_level(module):
    """One module's rotors at 60 % from T_FAULT (0.2 s ramp; the controller's model unchanged, nothing saturates:
    the plant silently delivers less). S1: the rod rolled to −25° and tipped at the floor (module-2). Now: the
    roll 6° off the reference → "cannot hold the roll" → the level descent on both modules, the roll first
    (the PI starts from the closed loop's thrust difference, the mean gives way to the difference), touchdown
    judged by the lower rod end → disarm, upright."""
    sim, log, drop = fly(scenario(duration_s=9.0), lambda s: F.ThrustDrop(s, T_FAULT, 0.6, ramp_s=0.2, module=module))
    events = assert_safe_end(sim, log, "saturation")
    assert any("cannot hold the roll" in e for e in events), events
    assert drop.scale_now == pytest.approx(0.6)
    t_fs = next(e.t_s for e in sim.controller.events if e.kind == "failsafe")
    assert t_fs - T_FAULT < 0.5, events                               # measured 0.31 s
    i_fs = min(range(len(log.t_s)), key=lambda k: abs(log.t_s[k] - t_fs))
    assert log.max_z_m(t_fs) < log.z_m[i_fs] + 0.02, events          # a failsafe descent never climbs (× 0.7 on
                                                                      # a slow speed loop: +0.54 m, SITL)
    assert "descent" in log.phase and not sim.controller.mission_completed
    assert log.max_tilt_deg(T_FAULT) < 20.0, events                   # measured 11.4° (module-1), 10.4° (module-2)
    assert log.tilt_deg[-1] < 10.0                                    # measured 1.7°, 0.0° (S2 before: 0.1°, 1.8°)


def test_mocap_freeze_is_stale_and_lands_blind():
    """The mocap keeps streaming with the pose bit-identical from T_FAULT (a hung tracker; H10: never
    detected, crash 2.8 s later). Now stale after a few frames → hold → blind landing → disarm."""
    sim, log, _ = fly(scenario(mocap={"freeze": [[T_FAULT, 30.0]]}))
    events = assert_safe_end(sim, log, "mocap_stale")
    assert sim.controller.estimator.health.counters["frozen"] >= 1
    order = [p for i, p in enumerate(log.phase) if i == 0 or p != log.phase[i - 1]]
    assert order[order.index("mocap_hold"):][:3] == ["mocap_hold", "blind_land", "disarm"], order
    assert log.first_time("mocap_hold") - T_FAULT < 0.2, events     # measured 0.10 s


def test_nonfinite_output_for_longer_lands_blind():
    """NaN controller output for 0.5 s (> nonfinite_s): the last safe setpoint, then the blind landing
    (H10: tipped past 80° at 8.3 s) — now down, upright, disarmed."""
    sim, log, bad = fly(scenario(), lambda s: F.NonFiniteOutput(s, T_FAULT, T_FAULT + 0.5))
    events = assert_safe_end(sim, log, "nonfinite")
    assert bad.corrupted >= 5 and "blind_land" in log.phase
    assert sim.controller.supervisor.failsafes == ["nonfinite"], events


def fly_bundled(name):
    """A bundled failsafe scenario (sitl/scenarios/NAME.toml, default flight config: 1 m hover, fault at 10 s)
    run to the end (finished, crashed or its duration)."""
    from famdq_sitl.scenario import bundled_scenario, load_scenario
    return fly(load_scenario(bundled_scenario(name)), config=load_flight_config())


def test_bundled_mocap_dropout_to_the_ground_lands_blind_from_1m():
    """H10: the dropout lasting to the ground crashed at 14.6 s (thrust held at M·g after the predicted
    touchdown). Now: hold → blind landing → thrust fades → disarm, upright."""
    sim, log, _ = fly_bundled("failsafe_mocap_dropout")
    events = assert_safe_end(sim, log, "mocap_stale")
    order = [p for i, p in enumerate(log.phase) if i == 0 or p != log.phase[i - 1]]
    assert order[order.index("mocap_hold"):][:3] == ["mocap_hold", "blind_land", "disarm"], order
    assert log.max_tilt_deg(10.0) < 15.0, events                   # measured 3.9° (11.5° before S2's statics split)
    assert any(e.kind == "landed" and "ground contact" in e.text for e in sim.controller.events), events


def test_bundled_link_loss_descends_level_and_disarms_from_1m():
    """H10: module-2's own Land is open-loop, the vehicle reached ≈ 0.9 m/s and a propeller hit the floor
    at 12.34 s. Now: descent (rod level, yaw damped) → touchdown at the floor by height → both disarmed
    (module-1 asked again after a "not landed" refusal; module-2 forced once its link is back)."""
    sim, log, _ = fly_bundled("failsafe_link_loss")
    events = assert_safe_end(sim, log, "link_loss")
    assert "descent" in log.phase and sim.fcs[1].counters["failsafe_offboard_loss"] == 1
    assert log.max_tilt_deg(10.0) < 30.0, events                   # measured 19.3°


def test_mocap_dropout_to_the_ground_from_half_a_metre_lands_level_and_cuts_at_contact():
    """S2: the dropout lasting to the ground from the 0.5 m hover tipped over at touchdown (76°, a propeller on
    the floor): the level split was the closed loop's trim, 0.017 N short on module-2 (the C-frame's side), the
    rod rolled at 9.5°/s² to 12° by touchdown, module-2's feet struck first and the thrust still on pitched the
    frame over its feet. Now: the split from the rod's statics (roll ≈ 1° at touchdown), and the first
    contact cue near the predicted touchdown cuts the thrust."""
    sim, log, _ = fly(scenario(mocap={"dropouts": [[T_FAULT, 30.0]]}, duration_s=10.0))   # disarm: PX4 maybe landed
    events = assert_safe_end(sim, log, "mocap_stale")
    order = [p for i, p in enumerate(log.phase) if i == 0 or p != log.phase[i - 1]]
    assert order[order.index("mocap_hold"):][:3] == ["mocap_hold", "blind_land", "disarm"], order
    cut = next(e for e in sim.controller.events if e.kind == "landed")
    assert "ground contact" in cut.text, events
    i = min(range(len(log.t_s)), key=lambda k: abs(log.t_s[k] - cut.t_s))
    assert log.z_m[i] - log.z_m[-1] < 0.03, (log.z_m[i], log.z_m[-1])     # cut on the ground, not above it
    assert log.tilt_deg[i] < 10.0 and log.max_tilt_deg(T_FAULT) < 10.0, events   # measured 3.4° and 4.9°
    assert log.tilt_deg[-1] < 3.0                                                # measured 0.0°


@pytest.mark.parametrize("thrust_scale", [0.91, 1.1])
def test_blind_landing_on_a_plant_off_its_thrust_model_uses_the_learned_hover_thrust(thrust_scale):
    """The plant's rotors 9 % weaker (a sagging battery) or 10 % stronger than the controller's model, the
    mocap lost for good from 1 m: before, the open-loop landing flew the model's M g — 9 % short, it reached
    the floor too fast and tipped module-1 onto a propeller (found by a randomized sweep). Now it flies the
    closed loop's learned hover thrust (hover_scale ≈ 1 / thrust_scale) and lands upright."""
    sim, log, _ = fly(scenario(mission={"kind": "hover", "point_m": [0.0, 0.0, 1.0], "duration_s": 8.0},
                               plant={"thrust_scale": thrust_scale}, mocap={"dropouts": [[9.0, 40.0]]},
                               duration_s=16.0), config=load_flight_config())
    events = assert_safe_end(sim, log, "mocap_stale")
    # within 1 %: a 1 % error had the blind landing 27 cm behind its plan at the planned touchdown (measured 0.2 %)
    assert sim.controller.supervisor.hover_scale == pytest.approx(1.0 / thrust_scale, rel=0.01), events
    assert "blind_land" in log.phase
    # the descent as planned: its speed stays near blind_descent_mps, not the runaway of a thrust deficit
    fs = load_flight_config().failsafe
    t, z = np.array(log.t_s), np.array(log.z_m)
    v = np.abs(np.diff(z) / np.diff(t))[t[1:] > 9.0]
    assert v.max() < 1.6 * fs.blind_descent_mps, (v.max(), events)


@pytest.mark.parametrize("detector", [True, False])
def test_a_height_offset_in_the_landing_is_caught_by_the_thrust(detector, monkeypatch):
    """The mocap re-acquired 13 cm high (and 12 cm off in x) during the landing (found by the randomized
    sweep): the height test never sees the floor. Without the thrust test the vehicle pressed on the floor,
    motors on, until the landing timeout (in the sweep it tipped onto a propeller while correcting the x
    offset); with it: touchdown by thrust within GROUND_HOLD_S of the contact, upright."""
    from famdq_link import touchdown
    if not detector:
        monkeypatch.setattr(touchdown, "GROUND_HOLD_S", 1e9)
    sim, log, _ = fly(scenario(mission={"kind": "hover", "point_m": [0.0, 0.0, 1.0], "duration_s": 2.0},
                               mocap={"jump_at_s": 13.0, "jump_m": [0.12, 0.0, 0.13]}, duration_s=24.0),
                      config=load_flight_config())
    c, tr = sim.controller, sim.plant.truth()
    events = [f"{e.t_s:.2f} {e.kind}: {e.text}" for e in c.events]
    assert any(e.kind == "phase" and "→ land" in e.text and e.t_s < 13.0 for e in c.events), events   # jump in land
    if detector:
        assert not tr.crashed and c.phase == "done" and tr.on_ground, (tr.crash_reason, events)
        cut = next(e for e in c.events if e.kind == "landed")
        assert "touchdown by thrust" in cut.text and "0.13 m above the ground point" in cut.text, events
        i = min(range(len(log.t_s)), key=lambda k: abs(log.t_s[k] - cut.t_s))
        assert log.z_m[i] - log.z_m[-1] < 0.02, (log.z_m[i], log.z_m[-1])     # on the floor when it said so
        assert log.tilt_deg[-1] < 5.0 and not any(fc.armed for fc in sim.fcs)
    else:                                             # what the detector is for: motors on, pressing, for
        assert tr.crashed or (c.phase == "land" and tr.on_ground), events   # seconds (in the sweep: tipped over)


@pytest.mark.parametrize("ramp", [True, False])
def test_a_height_too_low_in_the_landing_is_refuted_by_the_thrust_ramp(ramp):
    """The mocap's z drops 10 cm during the landing, below jump_m, so the estimate takes it as motion (the
    randomized sweep, case 5038: 11 cm). The height test then fires 10 cm above the floor. Cutting the motors
    there dropped the frame, which tipped over. With touchdown_ramp_s the thrust ramps down instead, the
    vehicle sinks, the supervisor says the height is off, lands on closed-loop and ends by the thrust test
    on the floor, upright."""
    from dataclasses import replace
    cfg = load_flight_config()
    if not ramp:
        cfg = replace(cfg, landing=replace(cfg.landing, touchdown_ramp_s=0.0))
    # at 14.3 s the landing is 13 cm above the floor: the jump puts the estimate in the height test's band
    sim, log, _ = fly(scenario(mission={"kind": "hover", "point_m": [0.0, 0.0, 1.0], "duration_s": 2.0},
                               mocap={"jump_at_s": 14.3, "jump_m": [0.0, 0.0, -0.10]}, duration_s=22.0), config=cfg)
    c, tr = sim.controller, sim.plant.truth()
    events = [f"{e.t_s:.2f} {e.kind}: {e.text}" for e in c.events]
    assert any(e.kind == "phase" and "→ land" in e.text and e.t_s < 14.3 for e in c.events), events   # jump in land
    cut = next(e for e in c.events if e.kind == "landed")
    i = min(range(len(log.t_s)), key=lambda k: abs(log.t_s[k] - cut.t_s))
    if ramp:
        assert any(e.kind == "touchdown" and "not on the ground" in e.text for e in c.events), events
        assert not tr.crashed and c.phase == "done" and tr.on_ground, (tr.crash_reason, events)
        assert "touchdown by thrust" in cut.text and cut.t_s < 17.0, events     # measured 16.21 (pressed 1.5 s)
        assert log.z_m[i] - log.z_m[-1] < 0.02, (log.z_m[i], log.z_m[-1])     # on the floor when it said so
        assert log.max_tilt_deg(14.0) < 15.0 and not any(fc.armed for fc in sim.fcs), events   # measured 10.6°
        assert log.tilt_deg[-1] < 3.0                                         # measured 0.0°
    else:                                             # what the ramp is for: the motors cut ≈ 11 cm up
        assert log.z_m[i] - log.z_m[-1] > 0.06, (log.z_m[i], log.z_m[-1], events)


def test_a_link_slower_than_the_gains_allow_is_refused_before_arming():
    """50 ms one-way on module-2's link (a slow radio): in the lock-step circle 50 ms crashed, 40 ms gave 4.4°
    of EE pitch error. Preflight measures it (TIMESYNC) and aborts before anything arms."""
    sim, log, _ = fly(scenario(links={"module2": {"latency_s": 0.05}}, duration_s=12.0), config=load_flight_config())
    c = sim.controller
    events = [f"{e.t_s:.2f} {e.kind}: {e.text}" for e in c.events]
    assert c.phase == "aborted" and not any(any(a) for a in log.armed), events
    assert any("module2: link latency" in e and "> preflight.max_link_latency_s = 40 ms" in e for e in events), events
    assert not any("module1: link latency" in e for e in events), events


def test_too_heavy_to_lift_off_disarms_in_place():
    """Plant mass × 1.9 (8.3 N weight > the 7.84 N the rotors make): H10 saw it tip over on its feet at
    take-off. Now: the climb reference leaves it behind on the ground → "cannot lift off" → disarm in place."""
    sim, log, _ = fly(scenario(duration_s=8.0, plant={"mass_scale": 1.9}))
    c, tr = sim.controller, sim.plant.truth()
    events = [f"{e.t_s:.2f} {e.kind}: {e.text}" for e in c.events]
    assert not tr.crashed and tr.on_ground and log.tilt_deg[-1] < 5.0, events
    assert c.supervisor.failsafes == ["saturation"] and any("cannot lift off" in e for e in events), events
    assert c.phase == "done" and c.finished and not any(fc.armed for fc in sim.fcs)
    assert log.max_z_m() < 0.125 and log.max_tilt_deg() < 5.0          # never left the floor, never tipped
    t_fs = next(e.t_s for e in c.events if e.kind == "failsafe")
    assert t_fs - next(e.t_s for e in c.events if "→ takeoff" in e.text) < 2.5, events   # measured 1.34 s


@pytest.mark.parametrize("scale", [0.5, 0.55])
def test_module2_below_the_hover_fraction_lands_level_at_the_physical_sink_rate(scale):
    """Module-2's rotors at 50 / 55 % (0.2 s ramp) — below s* = (m₂ + m_c + m₀/2) g / f_max = 0.564, the fraction
    under which no strategy both keeps the rod level and stops the fall (descent.level_hover_fraction). S2 before:
    impact at 1.3 m/s with the rod rolled 13° and the frame pitched 31° (module-1 tilted for yaw damping at low
    thrust), over on a propeller. Now: the weak module at full command, the strong one matched to what it delivers
    (descent.weak_module_pair) → the rod level at the floor, cut there → down, upright, disarmed; the vehicle
    reaches the floor at the closed-form level descent's speed from where the failsafe began plus what the roll's
    recovery cost."""
    from famdq_link.descent import level_impact_speed_mps
    sim, log, _ = fly(scenario(duration_s=8.5), lambda s: F.ThrustDrop(s, T_FAULT, scale, ramp_s=0.2, module=1))
    events = assert_safe_end(sim, log, "saturation")
    assert any("cannot hold the roll" in e for e in events), events
    c = sim.controller
    t_fs = next(e.t_s for e in c.events if e.kind == "failsafe")
    cut = next(e for e in c.events if e.kind == "landed")
    assert "at the floor" in cut.text and "descent" in log.phase, events
    i_fs = min(range(len(log.t_s)), key=lambda k: abs(log.t_s[k] - t_fs))
    i_cut = min(range(len(log.t_s)), key=lambda k: abs(log.t_s[k] - cut.t_s))
    def sink(i):                                            # truth, m/s down, over the last 2 ticks
        return (log.z_m[i - 2] - log.z_m[i]) / (log.t_s[i] - log.t_s[i - 2])
    v0, v_cut = sink(i_fs), sink(i_cut)
    v_bound = level_impact_speed_mps(sim.vehicle, 1, scale, log.z_m[i_fs] - log.z_m[-1], v0)
    # No law beats the level bound (drag aside); this one gives ≈ 0.4 m/s to the roll's recovery first (the
    # strong module at its floor): measured 1.32 vs 0.93 m/s (× 0.5), 0.88 vs 0.50 (× 0.55).
    assert v_bound - 0.05 < v_cut < v_bound + 0.5, (v_cut, v_bound)
    assert log.tilt_deg[i_cut] < 8.0, events                 # level at the floor: measured 0.5°, 3.7°
    assert log.max_tilt_deg(T_FAULT) < 20.0                  # measured 14.5°, 13.1°
    assert log.tilt_deg[-1] < 10.0                           # measured 4.2°, 4.1°


@pytest.mark.parametrize("scale", [0.5, 0.55])
def test_module1_below_the_hover_fraction_lands_down_upright(scale):
    """Module-1's rotors at 50 / 55 % (below s* = 0.554): before S2-H, × 0.5 tipped over (the rod 15° rolled at
    the floor at 1 m/s, a propeller down). Module-1 weak keeps the sum/difference law (pinned at its ceiling it
    has no thrust left for the frame's pitch it carries); "cannot hold the roll" at 4° and the yaw damped with
    module-2 (module-1 tilted pitched the frame) → down, upright, disarmed."""
    sim, log, _ = fly(scenario(duration_s=8.5), lambda s: F.ThrustDrop(s, T_FAULT, scale, ramp_s=0.2, module=0))
    events = assert_safe_end(sim, log, "saturation")
    assert any("cannot hold the roll" in e for e in events), events
    assert sim.controller.supervisor._weak is None           # module-1 weak: not the matched law
    assert log.max_tilt_deg(T_FAULT) < 20.0                  # measured 16.2°, 14.2°
    assert log.tilt_deg[-1] < 10.0                           # measured 0.5°, 0.7°


def test_a_mocap_loss_in_the_climb_lands_blind_on_the_hover_thrust_learned_in_it():
    """A plant 20 % stronger than the model (mass × 0.9, thrust × 1.085) loses the mocap for good late in its
    climb (found by the randomized sweep, case 5013): the hover thrust was learned only after the take-off, so
    the blind landing flew the model's weight and climbed to 4.4 m at 2.8 m/s. Now it is learned from 1 s after
    lift-off on, the blind landing flies ≈ 0.84 of the model's weight and comes down (learning only after the
    take-off, this flight climbed to 4.1 m before its blind landing cut the motors there)."""
    sim, log, _ = fly(scenario(plant={"mass_scale": 0.9, "thrust_scale": 1.085},
                               mocap={"dropouts": [[4.2, 40.0]]}, duration_s=14.0))   # the short take-off (0.5 m)
    c = sim.controller
    events = [f"{e.t_s:.2f} {e.kind}: {e.text}" for e in c.events]
    assert log.first_time("takeoff") is not None and "mocap_stale" in c.supervisor.failsafes, events
    assert any("→ mocap_hold" in e for e in events if float(e.split()[0]) < 4.5), events   # lost in the take-off
    assert c.supervisor.hover_scale == pytest.approx(0.9 / 1.085, rel=0.02), events       # measured 0.841, 1.4 %
    # high (0.842 before): learned in the climb's last 0.5 s, rising at up to 0.5 m/s (its drag is not taken off)
    i_loss = min(range(len(log.t_s)), key=lambda k: abs(log.t_s[k] - 4.2))
    assert log.max_z_m(4.2) < log.z_m[i_loss] + 0.15, events                             # it never climbed away
    assert not sim.plant.truth().crashed and c.phase == "done", events
    assert log.tilt_deg[-1] < 10.0 and not any(fc.armed for fc in sim.fcs)


def test_a_module_lost_for_good_is_reported_armed_not_disarmed():
    """Module-2's link lost at 6 s and never back: it lands in its own Land, but the FAM-DQ files disable PX4's
    auto-disarm (COM_DISARM_LAND −1), so it idles armed on the floor. The supervisor asks for its disarm for
    lost_disarm_wait_s more, then ends the flight (module-1 disarmed) and says so — before, its last word was
    "both disarmed" and that the module would auto-disarm."""
    from dataclasses import replace
    from test_lockstep_failsafes import fly, scenario, short_config
    cfg = short_config()                            # the wait shortened from its 30 s: the same mechanism, less to fly
    cfg = replace(cfg, failsafe=replace(cfg.failsafe, lost_disarm_wait_s=5.0))
    wait = cfg.failsafe.lost_disarm_wait_s
    sim, log, _ = fly(scenario(duration_s=14.0 + wait, links={"module2": {"outages": [[6.0, 100.0]]}}), config=cfg)
    c, tr = sim.controller, sim.plant.truth()
    events = [f"{e.t_s:.2f} {e.kind}: {e.text}" for e in c.events]
    assert not tr.crashed and tr.on_ground and c.finished and c.phase == "done", events
    told = next(e for e in c.events if e.kind == "disarm" and "asked for" in e.text)
    ended = next(e for e in c.events if e.kind == "phase" and e.text.startswith("disarm → done"))
    assert "module2: link lost, still armed" in told.text and ended.t_s - told.t_s == pytest.approx(wait, abs=0.1)
    assert not sim.fcs[0].armed and sim.fcs[1].armed and sim.fcs[1].mode_name == "AUTO.LAND"
    assert c.supervisor.disarm_unconfirmed == (1,)
    assert any(e.level == "error" and "module2" in e.text and "STAYS ARMED" in e.text for e in c.events), events
    assert any(e.kind == "phase" and "module2 not confirmed disarmed" in e.text for e in c.events), events
    assert not any("both disarmed" in e.text for e in c.events), events


def test_a_lost_module_whose_link_returns_after_the_landing_is_disarmed():
    """Module-2's link lost at 6 s and back at 14 s, the vehicle down by 8 s: the disarm asked again while the
    flight waits for it (lost_disarm_wait_s) reaches it — before, the flight had ended at ≈ 11 s and left it
    armed at idle on the floor."""
    from test_lockstep_failsafes import fly, scenario
    sim, log, _ = fly(scenario(duration_s=30.0, links={"module2": {"outages": [[6.0, 14.0]]}}))
    c = sim.controller
    events = [f"{e.t_s:.2f} {e.kind}: {e.text}" for e in c.events]
    assert c.phase == "done" and not any(fc.armed for fc in sim.fcs), events
    assert c.supervisor.disarm_unconfirmed == () and any("both disarmed" in e.text for e in c.events), events
    done = next(e for e in c.events if e.kind == "phase" and e.text.startswith("disarm → done"))
    assert 14.0 < done.t_s < 14.0 + load_flight_config().preflight.command_timeout_s + 1.0, events


def test_lost_module_text_follows_its_com_disarm_land():
    from famdq_link.disarming import lost_module_text
    assert "STAYS ARMED" in lost_module_text(1, {"COM_DISARM_LAND": -1.0})
    assert "disarms it 2 s after touchdown" in lost_module_text(0, {"COM_DISARM_LAND": 2.0})
    assert lost_module_text(0, None).startswith("module1: link lost") and "only if COM_DISARM_LAND ≥ 0" in \
        lost_module_text(0, None)


def test_the_preflight_reads_its_parameters_through_a_lossy_link():
    """Fault-sweep case 6007: module-2's link loses 10 % each way; with three tries per parameter the preflight's
    read of COM_OF_LOSS_T went unanswered thrice and the flight was refused (1.52 s). Six tries read all six."""
    from famdq_sitl.lockstep import LockstepSim
    from famdq_sitl.scenario import scenario_from_dict
    scen = scenario_from_dict({"name": "lossy", "seed": 6007, "duration_s": 5.0,
                               "window": {"start_s": 0.0, "end_s": 1.0},
                               "mission": {"kind": "hover", "point_m": [0, 0, 1], "duration_s": 1.0},
                               "links": {"module1": {"latency_s": 0.009, "jitter_s": 0.003, "loss": 0.02},
                                         "module2": {"latency_s": 0.003, "jitter_s": 0.003, "loss": 0.1}}})
    sim = LockstepSim(scen)
    try:
        while sim.controller.phase in ("connect", "preflight") and sim.t_s < 5.0:
            sim.run_until(sim.k + 10)
        events = [f"{e.t_s:.2f} {e.kind}: {e.text}" for e in sim.controller.events]
        assert sim.controller.phase not in ("aborted", "preflight", "connect"), events
        assert any("preflight: passed" in e for e in events), events
    finally:
        sim.close()


@pytest.mark.parametrize("cue", [True, False])
def test_a_height_too_high_in_the_coordinated_descent_ends_by_the_stopped_sink(cue, monkeypatch):
    """Module-2's link lost at 6 s, and at 7 s the mocap's z jumps 8.5 cm up, below jump_m (the randomized sweep,
    case 8036). The vehicle reaches the floor with the estimate still 9 cm up. By height alone the descent flew on,
    its yaw-damping tilt on, and the frame tipped over. Now the descent sank at the lost module's MPC_LAND_SPEED and
    stopped near the floor, so it is down: measured 0.13 s after the feet touched, upright."""
    import famdq_link.touchdown as touchdown
    if not cue:
        monkeypatch.setattr(touchdown, "DESCENT_STALL_M", -1.0)    # the cue off: only the height tests
    sim, log, _ = fly(scenario(links={"module2": {"outages": [[6.0, 10.0]]}},
                               mocap={"jump_at_s": 7.0, "jump_m": [0.0, 0.0, 0.085]}, duration_s=20.0))
    c, tr = sim.controller, sim.plant.truth()
    events = [f"{e.t_s:.2f} {e.kind}: {e.text}" for e in c.events]
    assert "link_loss" in c.supervisor.failsafes, events
    if cue:
        landed = next(e for e in c.events if e.kind == "landed")
        assert "stopped sinking" in landed.text and 7.2 < landed.t_s < 7.8, events     # measured 7.48 s
        assert not tr.crashed and c.phase == "done" and tr.on_ground, (tr.crash_reason, events)
        assert log.max_tilt_deg(6.0) < 20.0 and log.tilt_deg[-1] < 3.0, events       # measured 11.4°, 0.0°
    else:                                                 # pressing on the floor with the tilt on: over it goes
        assert tr.crashed or c.phase == "descent", events
