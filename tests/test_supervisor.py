"""Supervisor: the normal sequence and every failsafe, on a fake clock with fake modules and a toy
vehicle (ideal tracking of the reference; the level modes integrate z̈ = Σf/M − g with a ground)."""

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest

from famdq_link.flight_config import load_flight_config
from famdq_link.mission import mission_from_dict
from famdq_link.state import VehicleState
from famdq_link.supervisor import Inputs, ModuleInputs, Supervisor
from famdq_link.vehicle import GRAVITY_MPS2, load_vehicle

VEHICLE = load_vehicle()
CFG = load_flight_config()
Z_GROUND = 0.05
DT = 0.01


@dataclass
class Result:          # field-compatible with famdq_link.link.CommandResult
    status: str
    reason: str = ""


class World:
    """Fake modules that obey (or refuse) commands, and a toy vehicle."""

    def __init__(self, sup, *, refuse=None, params=({}, {}), signing=(False, False)):
        self.sup = sup
        self.refuse = refuse or {}                     # (command, i) → reason
        self.mods = [ModuleInputs(link_age_s=0.0, heartbeat_seen=True, signing=signing[i]) for i in range(2)]
        self.params = params
        self.results = {}
        self.p = np.array([0.2, -0.1, Z_GROUND])
        self.v = np.zeros(3)
        self.fresh = True
        self.finite = True
        self.saturated = False
        self.t = 0.0
        self.phases = [sup.phase]
        self.commands = []
        self.events = []
        self.outputs = []
        self.max_tilt = 0.0
        self.R_wb, self.omega_b = np.eye(3), np.zeros(3)
        self.weight_scale = None          # set: the closed loop's vertical thrust is M (s g + a) (hover learning)
        self.vertical_n = None

    def state(self):
        return VehicleState(t_s=self.t, p_w=self.p.copy(), v_w=self.v.copy(), R_wb=self.R_wb.copy(),
                            omega_b=self.omega_b.copy(), R_we=np.eye(3), phi_rad=(0.0, 0.0), theta_rad=(0.0, 0.0))

    def step(self):
        inp = Inputs(self.t, tuple(replace(m) for m in self.mods), state=self.state(), fresh=self.fresh,
                     results=dict(self.results), command_finite=self.finite, saturated=self.saturated,
                     vertical_thrust_n=self.vertical_n,
                     last_thrust_n=None if self.vertical_n is None else (0.5 * self.vertical_n, 0.5 * self.vertical_n))
        out = self.sup.update(inp)
        self.outputs.append(out)
        self.events += out.events
        if not self.phases or self.phases[-1] != out.phase:
            self.phases.append(out.phase)
        for m in self.mods:                # each tick brings a fresh heartbeat
            m.heartbeat_t_s = self.t
        for name, i in out.commands:
            self.commands.append((name, i))
            m = self.mods[i]
            if (name, i) in self.refuse:
                self.results[(name, i)] = Result("refused", self.refuse[(name, i)])
                continue
            self.results[(name, i)] = Result("done")
            if name == "offboard":
                m.offboard = True
            elif name == "arm":
                m.armed = True
            elif name in ("disarm", "force_disarm"):
                m.armed = False
            elif name == "read_params":
                m.params, m.params_done = dict(self.params[i]), True
        self._dynamics(out)
        self.t = round(self.t + DT, 9)
        return out

    def _dynamics(self, out):
        self.vertical_n = None
        if out.control == "track":
            v0 = self.v[2]
            self.v = (out.reference.p_w - self.p) / DT if self.t > 0 else out.reference.v_w
            self.p = out.reference.p_w.copy()
            if self.weight_scale is not None:
                a = (self.v[2] - v0) / DT
                self.vertical_n = VEHICLE.total_mass_kg * (self.weight_scale * GRAVITY_MPS2 + a)
        elif out.control == "level":
            a = sum(out.thrust_n) / VEHICLE.total_mass_kg - GRAVITY_MPS2
            self.v = self.v + np.array([0, 0, a]) * DT
            self.p = self.p + self.v * DT
        elif self.p[2] > Z_GROUND + 1e-9:         # idle/none in the air: falls
            self.v = self.v + np.array([0, 0, -GRAVITY_MPS2]) * DT
            self.p = self.p + self.v * DT
        if self.p[2] <= Z_GROUND:
            self.p[2], self.v[2] = Z_GROUND, 0.0
            self.v[:] = 0.0

    def run_until(self, cond, max_s=120.0):
        end = self.t + max_s
        while self.t < end:
            self.step()
            if cond(self):
                return True
        return False

    def text(self):
        return "\n".join(f"{e.t_s:.2f} {e.kind}: {e.text}" for e in self.events)


HOVER = mission_from_dict({"kind": "hover", "point_m": [0.0, 0.0, 1.0], "duration_s": 3.0})
CIRCLE = mission_from_dict({"kind": "circle", "center_m": [0, 0, 1], "radius_m": 0.5, "period_s": 4, "laps": 1})


def flown(mission=HOVER, cfg=CFG, **kw):
    return World(Supervisor(cfg, VEHICLE, mission, **{k: v for k, v in kw.items() if k == "expected_params"}),
                 **{k: v for k, v in kw.items() if k != "expected_params"})


def test_normal_flight_from_connect_to_done():
    w = flown(CIRCLE)
    assert w.run_until(lambda w: w.sup.terminal), w.text()
    assert w.phases == ["connect", "preflight", "stream", "offboard", "arm", "takeoff", "transfer", "track",
                        "land", "maybe_landed", "disarm", "done"], w.phases
    assert w.sup.mission_completed and w.sup.failsafes == []
    assert not any(m.armed for m in w.mods)
    assert w.p[2] == pytest.approx(Z_GROUND)
    # offboard before arming, and only after ≥ 0.5 s of streaming
    first = {name: next(k for k, o in enumerate(w.outputs) if (name, 0) in o.commands) for name in ("offboard", "arm")}
    streamed = [o for o in w.outputs[:first["offboard"]] if o.control == "idle"]
    assert len(streamed) * DT >= 0.5 and first["offboard"] < first["arm"]
    # the take-off climbs no faster than the climb rate, the transfer reaches the mission start
    vz = [o.reference.v_w[2] for o in w.outputs if o.phase == "takeoff" and o.reference is not None]
    assert max(vz) == pytest.approx(CFG.takeoff.climb_mps, rel=1e-3)
    track = [o for o in w.outputs if o.phase == "track"]
    np.testing.assert_allclose(track[0].reference.p_w, CIRCLE.reference(0.0).p_w, atol=1e-3)
    land = [o.reference.v_w[2] for o in w.outputs if o.phase == "land"]
    assert min(land) == pytest.approx(-CFG.landing.descent_mps, rel=1e-3)


def test_preflight_parameter_mismatch_aborts_before_anything_arms():
    want = ({"COM_OF_LOSS_T": 0.5}, {"COM_OF_LOSS_T": 0.5})
    w = flown(expected_params=want, params=({"COM_OF_LOSS_T": 0.5}, {"COM_OF_LOSS_T": 2.0}))
    assert w.run_until(lambda w: w.sup.terminal, 20)
    assert w.sup.phase == "aborted"
    assert "module2: parameter COM_OF_LOSS_T = 2.0, the file says 0.5" in w.text()
    assert not any(c[0] in ("offboard", "arm") for c in w.commands)
    ok = flown(expected_params=want, params=want)
    assert ok.run_until(lambda w: w.sup.phase == "stream", 5)


def test_preflight_signing_and_stale_mocap():
    cfg = replace(CFG, signing=replace(CFG.signing, key_file="k.hex"))
    w = flown(cfg=cfg, signing=(True, False))
    assert w.run_until(lambda w: w.sup.terminal, 20)
    assert w.sup.phase == "aborted" and "module2: signing off, configured on" in w.text()
    w = flown()
    w.fresh = False
    assert w.run_until(lambda w: w.sup.terminal, 20)
    assert w.sup.phase == "aborted" and "no fresh pose" in w.text() and w.t > CFG.preflight.timeout_s


def test_preflight_judges_each_links_measured_latency():
    pf = CFG.preflight
    w = flown()
    w.mods[0].latency_s, w.mods[1].latency_s = 0.012, 0.015                 # measured: passes at once
    assert w.run_until(lambda w: w.sup.phase == "stream", 5) and w.t < 0.2, w.text()
    w = flown()
    w.mods[0].latency_s, w.mods[1].latency_s = 0.012, pf.max_link_latency_s + 0.015
    assert w.run_until(lambda w: w.sup.terminal, 20)
    assert w.sup.phase == "aborted" and not any(m.armed for m in w.mods) and ("arm", 0) not in w.commands
    assert f"module2: link latency 55 ms (TIMESYNC round trip / 2) > preflight.max_link_latency_s = 40 ms" \
        in w.text(), w.text()
    w = flown()                                                             # never answered: waits, then warns
    w.mods[0].latency_s = 0.012
    assert w.run_until(lambda w: w.sup.phase == "stream", 10), w.text()
    assert w.t == pytest.approx(pf.latency_wait_s, abs=0.05)
    assert "module2: no TIMESYNC answer in 2.5 s: link latency unchecked" in w.text()


def test_no_heartbeat_aborts():
    w = flown()
    w.mods[1].link_age_s = math.inf
    assert w.run_until(lambda w: w.sup.terminal, 20)
    assert w.sup.phase == "aborted" and "no heartbeat from module2" in w.text()


def test_offboard_refusal_aborts_and_never_arms():
    w = flown(refuse={("offboard", 1): "COMMAND_ACK DENIED: no setpoints"})
    assert w.run_until(lambda w: w.sup.terminal, 20)
    assert w.sup.phase == "aborted"
    assert "module2 refused offboard (COMMAND_ACK DENIED: no setpoints)" in w.text()
    assert not any(c[0] == "arm" for c in w.commands)


def test_coordinated_arming_refusal_disarms_the_other():
    w = flown(refuse={("arm", 1): "TEMPORARILY_REJECTED: Arming denied: battery low"})
    assert w.run_until(lambda w: w.sup.terminal, 20)
    assert w.sup.phase == "aborted"
    assert ("disarm", 0) in w.commands and not w.mods[0].armed
    assert "module2 refused arm (TEMPORARILY_REJECTED: Arming denied: battery low)" in w.text()
    assert "takeoff" not in w.phases


def _fly_to_track(mission=HOVER, **kw):
    w = flown(mission, **kw)
    assert w.run_until(lambda w: w.sup.phase == "track", 60), w.text()
    return w


def _ends_down_disarmed(w, max_s=60):
    assert w.run_until(lambda w: w.sup.terminal, max_s), w.text()
    assert w.sup.phase == "done", w.text()
    for _ in range(50):                  # motors off: whatever height was left, the toy vehicle settles
        w.step()
    assert not any(m.armed for m in w.mods)
    assert w.p[2] == pytest.approx(Z_GROUND)


def test_short_mocap_dropout_holds_then_resumes():
    w = _fly_to_track()
    w.fresh = False
    for _ in range(20):                                    # 0.2 s < mocap_hold_s
        w.step()
    # open-loop hold: both level at the weight (the rod's roll is unobservable without the mocap)
    assert w.sup.phase == "mocap_hold" and w.outputs[-1].control == "level"
    assert sum(w.outputs[-1].thrust_n) == pytest.approx(VEHICLE.weight_n)
    w.fresh = True
    w.step()
    assert w.sup.phase == "track" and w.sup.failsafes == ["mocap_stale"]
    _ends_down_disarmed(w)


def test_a_mocap_dropout_during_the_climb_resumes_the_climb_not_the_spool_up():
    """Re-entering take-off from mocap_hold must not start its idle spool-up again: the vehicle is in the air.
    (The randomized fault sweep, cases 5037 and 8038: a dropout in the climb's settle, and on resuming the
    motors went to idle at 1.1 m; it fell to the floor.)"""
    w = flown()
    assert w.run_until(lambda w: w.sup.phase == "takeoff" and w.p[2] > Z_GROUND + 0.5, 60), w.text()
    w.fresh = False
    for _ in range(10):                                    # 0.1 s < mocap_hold_s
        w.step()
    assert w.sup.phase == "mocap_hold"
    w.fresh = True
    z = w.p[2]
    for _ in range(int(CFG.takeoff.spool_s / DT) + 5):     # as long as the spool-up lasts, and more
        out = w.step()
        assert out.phase == "takeoff" and out.control == "track", w.text()
    assert w.p[2] >= z - 0.01
    _ends_down_disarmed(w)


def test_long_mocap_loss_lands_blind_and_disarms():
    w = _fly_to_track()
    w.fresh = False
    assert w.run_until(lambda w: w.sup.phase == "blind_land", 2)
    assert w.t - w.events[-1].t_s < 0.02
    levels = []
    assert w.run_until(lambda w: (levels.append(w.outputs[-1]) or w.sup.terminal), 30), w.text()
    thrusts = [sum(o.thrust_n) for o in levels if o.control == "level"]
    assert thrusts[0] < VEHICLE.weight_n and max(thrusts) <= VEHICLE.weight_n + 1e-9         # accelerate down, glide
    fs = w.sup.cfg.failsafe                  # the glide: M g less the linear drag at the planned speed
    glide = VEHICLE.weight_n - VEHICLE.aero.drag_n_per_mps * fs.blind_descent_mps
    assert sum(abs(f - glide) < 1e-9 for f in thrusts) > 0.2 / DT
    assert thrusts[-1] < 0.1 * VEHICLE.weight_n                                              # faded out on the ground
    assert w.sup.phase == "done" and w.p[2] == pytest.approx(Z_GROUND)
    assert not any(m.armed for m in w.mods)
    assert "mocap_stale" in w.sup.failsafes


def test_link_loss_gives_a_level_descent_to_touchdown():
    w = _fly_to_track()
    w.mods[0].link_age_s = 1.0
    w.step()
    assert w.sup.phase == "descent" and w.sup.failsafes == ["link_loss"]
    assert w.outputs[-1].control == "level"
    vz = []
    assert w.run_until(lambda w: (vz.append(w.v[2]) or w.sup.terminal), 30), w.text()
    assert min(vz) > -2 * CFG.landing.descent_mps                 # a slow descent, not a drop
    assert w.sup.phase == "done" and not any(m.armed for m in w.mods)
    assert "module1" in w.text() and "COM_OF_LOSS_T" in w.text()


def test_module_leaving_offboard_lands_it_and_descends_the_other():
    w = _fly_to_track()
    w.mods[1].offboard = False
    w.step()
    assert ("land", 1) in w.commands and w.sup.phase == "descent"
    assert "module2 left offboard" in w.text()
    _ends_down_disarmed(w)


def test_nonfinite_output_brief_then_persistent():
    w = _fly_to_track()
    w.finite = False
    w.step()
    w.finite = True
    w.step()
    assert w.sup.phase == "track" and w.sup.counters["nonfinite"] == 1 and w.sup.failsafes == []
    w.finite = False
    assert w.run_until(lambda w: w.sup.phase == "blind_land", 1)
    assert w.sup.failsafes == ["nonfinite"]
    _ends_down_disarmed(w)


def test_persistent_saturation_lands():
    w = _fly_to_track(mission_from_dict({"kind": "hover", "point_m": [0, 0, 1], "duration_s": 30.0}))
    w.saturated = True
    for _ in range(50):
        w.step()
    assert w.sup.phase == "track"                         # 0.5 s < saturation_s
    assert w.run_until(lambda w: w.sup.phase == "land", 1)
    assert w.sup.failsafes == ["saturation"]
    w.saturated = False
    _ends_down_disarmed(w)


def test_geofence_breach_lands():
    w = _fly_to_track(mission_from_dict({"kind": "waypoints", "max_speed_mps": 1.0, "waypoints": [
        {"p_m": [0, 0, 1]}, {"p_m": [3.5, 0, 1]}]}))
    assert w.run_until(lambda w: w.sup.phase == "land", 20)
    assert w.sup.failsafes == ["geofence"] and w.p[0] > 3.0
    _ends_down_disarmed(w)


def test_operator_hold_land_and_kill():
    w = _fly_to_track(mission_from_dict({"kind": "hover", "point_m": [0, 0, 1], "duration_s": 30.0}))
    here = w.p.copy()
    w.sup.request_hold()
    w.step()
    assert w.sup.phase == "hold"
    for _ in range(100):
        w.step()
    np.testing.assert_allclose(w.p, here, atol=1e-9)
    w.sup.request_land()
    w.step()
    assert w.sup.phase == "land"
    _ends_down_disarmed(w)
    k = _fly_to_track()
    k.sup.request_kill()
    k.step()
    assert k.sup.phase == "killed" and ("force_disarm", 0) in k.commands and ("force_disarm", 1) in k.commands
    assert not any(m.armed for m in k.mods)


class StuckInLand(World):
    """In the closed-loop landing the vehicle does not follow the descending reference (it stays where the
    landing began: a wrong thrust curve, an updraft); everything else as World."""

    def _dynamics(self, out):
        if out.control == "track" and self.sup.phase == "land":
            self.v = np.zeros(3)
            return
        super()._dynamics(out)


class JitteryOnTheFloor(World):
    """On the floor, the estimate's vertical speed alternates ±0.5 m/s: the touchdown test never holds."""

    def state(self):
        s = super().state()
        if self.sup.phase == "land" and self.p[2] <= Z_GROUND + 1e-9:
            s.v_w[2] = 0.5 if round(self.t / DT) % 2 else -0.5
        return s


def _land_timeout_world(cls, timeout_s):
    cfg = replace(CFG, failsafe=replace(CFG.failsafe, landing_timeout_s=timeout_s))
    w = cls(Supervisor(cfg, VEHICLE, HOVER))
    assert w.run_until(lambda w: w.sup.phase == "land", 60), w.text()
    return w


def test_landing_timeout_in_the_air_lands_blind_instead_of_cutting_the_motors():
    w = _land_timeout_world(StuckInLand, 3.0)
    assert w.p[2] > 0.9
    assert w.run_until(lambda w: w.sup.phase != "land", 5), w.text()
    assert w.sup.phase == "blind_land" and w.sup.failsafes == ["landing_timeout"], w.text()
    assert "still 0.95 m above the ground" in w.text()
    assert w.outputs[-1].control == "level" and sum(w.outputs[-1].thrust_n) > 0.5 * VEHICLE.weight_n
    vz = []
    assert w.run_until(lambda w: (vz.append(w.v[2]) or w.sup.terminal), 30), w.text()
    assert min(vz) > -1.0                                         # a planned descent, not a drop
    assert w.sup.phase == "done" and not any(m.armed for m in w.mods) and w.p[2] == pytest.approx(Z_GROUND)


def test_landing_timeout_on_the_floor_disarms():
    w = _land_timeout_world(JitteryOnTheFloor, 12.0)              # the descent from 1 m takes ≈ 5 s
    assert w.run_until(lambda w: w.sup.phase != "land", 20), w.text()
    assert w.sup.phase == "disarm" and w.sup.failsafes == [] and "landing timeout 12.0 s" in w.text()
    _ends_down_disarmed(w)


class StuckInDescent(World):
    """The coordinated descent's closed loop does not bring the vehicle down (held where it began)."""

    def _dynamics(self, out):
        if self.sup.phase == "descent" and not self.sup._descent_open_loop:
            self.v = np.zeros(3)
            return
        super()._dynamics(out)


def test_coordinated_descent_timeout_in_the_air_flies_the_rest_open_loop():
    cfg = replace(CFG, failsafe=replace(CFG.failsafe, landing_timeout_s=3.0))
    w = StuckInDescent(Supervisor(cfg, VEHICLE, mission_from_dict({"kind": "hover", "point_m": [0, 0, 1],
                                                                   "duration_s": 30.0})))
    assert w.run_until(lambda w: w.sup.phase == "track", 60), w.text()
    w.mods[0].link_age_s = 1.0                                    # module-1's link lost: coordinated descent
    assert w.run_until(lambda w: "landing_timeout" in w.sup.failsafes, 5), w.text()
    assert w.sup.failsafes == ["link_loss", "landing_timeout"] and w.sup.phase == "descent"
    assert w.p[2] > 0.9 and "open-loop from here" in w.text()
    vz = []
    assert w.run_until(lambda w: (vz.append(w.v[2]) or w.sup.terminal), 30), w.text()
    assert min(vz) > -1.0 and w.p[2] == pytest.approx(Z_GROUND)
    assert "coordinated descent: predicted touchdown passed" in w.text()


def test_touchdown_by_thrust_needs_low_thrust_and_no_sinking_for_the_hold_time():
    from famdq_link.touchdown import GROUND_HOLD_S, GROUND_THRUST_FRAC
    sup = Supervisor(CFG, VEHICLE, HOVER)
    hover = VEHICLE.weight_n

    def inp(t, v_z, thrust_frac, fresh=True):
        s = VehicleState(t_s=t, p_w=np.array([0.0, 0.0, 0.3]), v_w=np.array([0.0, 0.0, v_z]), R_wb=np.eye(3),
                         omega_b=np.zeros(3), R_we=np.eye(3), phi_rad=(0.0, 0.0), theta_rad=(0.0, 0.0))
        f = 0.5 * thrust_frac * hover
        return Inputs(t, (ModuleInputs(), ModuleInputs()), state=s, fresh=fresh, last_thrust_n=(f, f))

    def held(v_z, frac, fresh=True, span=GROUND_HOLD_S + 0.05):
        sup._pressed_since = None
        return any(sup._pressed_on_ground(k * DT, inp(k * DT, v_z, frac, fresh)) for k in range(int(span / DT)))

    low = GROUND_THRUST_FRAC - 0.05
    assert held(0.0, low)                                       # on something: pressed, not sinking
    assert not held(0.0, low, span=GROUND_HOLD_S - 0.05)        # … but only after the hold time
    assert not held(-0.3, low)                                  # sinking: free air (the landing's descent)
    assert not held(0.0, GROUND_THRUST_FRAC + 0.05)             # hovering thrust: in the air
    assert not held(0.0, low, fresh=False)                      # no fresh estimate: no verdict
    sup.hover_scale = 0.8                                       # a lighter vehicle than the model: its own hover
    assert not held(0.0, 0.8 * GROUND_THRUST_FRAC + 0.02) and held(0.0, 0.8 * GROUND_THRUST_FRAC - 0.02)


def test_blind_plan_starts_from_the_last_fresh_height_and_sink_speed():
    """The blind descent's plan: from the last fresh estimate carried to now at its vertical speed (not from
    rest at the estimator's decaying prediction), then from that sink s0 to v_d at a — closed forms."""
    from famdq_link.descent import BLIND_FRESH_MAX_S, blind_start
    fs = CFG.failsafe
    a, v = fs.blind_accel_mps2, fs.blind_descent_mps
    assert blind_start(10.0, (9.5, 1.0, -0.4), 9.9) == pytest.approx((10.0, 0.8, 0.4))
    assert blind_start(10.0, (10.0 - BLIND_FRESH_MAX_S - 0.1, 1.0, -0.4), 0.9) == (10.0, 0.9, 0.0)   # too old
    assert blind_start(10.0, None, 0.9) == (10.0, 0.9, 0.0)
    sup = Supervisor(CFG, VEHICLE, HOVER)
    sup._ground = np.zeros(3)
    h = 1.0
    for s0 in (0.0, v, 0.2, 0.9):                       # from rest, already at v_d, slower, faster (brakes)
        sup._blind = (0.0, h, s0)
        t_acc = abs(v - s0) / a
        d_acc = 0.5 * (s0 + v) * t_acc
        tau, t_touch, drop, left = sup._blind_profile(t_acc)
        assert drop == h and left == pytest.approx(h - d_acc)
        assert t_touch == pytest.approx(t_acc + (h - d_acc) / v)
        _, _, _, left_end = sup._blind_profile(t_touch)
        assert left_end == pytest.approx(0.0, abs=1e-9)
        (f1, f2), _ = sup._blind_thrust(0.5 * t_acc) if t_acc > 0 else sup._blind_thrust(0.1)
        M, g = VEHICLE.total_mass_kg, GRAVITY_MPS2
        sign = 1.0 if s0 <= v else -1.0
        want = M * (g - sign * a) if t_acc > 0 else M * g
        v_plan = s0 + (v - s0) * 0.5 if t_acc > 0 else v
        assert f1 + f2 == pytest.approx(want - VEHICLE.aero.drag_n_per_mps * v_plan, rel=1e-6)
    sup._blind = (0.0, 0.05, 0.9)                       # the floor within the braking
    t_touch = sup._blind_profile(0.0)[1]
    assert 0.9 * t_touch - 0.5 * a * t_touch ** 2 == pytest.approx(0.05)


def test_kill_keeps_forcing_a_module_that_stays_armed():
    """Kill: force-disarm both; a module that stays armed (the command lost, or refused) is forced again
    every 0.5 s until its heartbeat says disarmed."""
    w = _fly_to_track(mission_from_dict({"kind": "hover", "point_m": [0, 0, 1], "duration_s": 30.0}),
                      refuse={("force_disarm", 1): "busy"})
    w.sup.request_kill()
    w.step()
    assert w.sup.phase == "killed" and not w.mods[0].armed and w.mods[1].armed
    for _ in range(160):                                          # 1.6 s
        w.step()
    assert w.commands.count(("force_disarm", 1)) == 4            # at 0, 0.5+, 1.0+, 1.5+ s
    assert w.commands.count(("force_disarm", 0)) == 1            # disarmed at once: asked once
    del w.refuse[("force_disarm", 1)]
    for _ in range(60):
        w.step()
    assert not w.mods[1].armed and w.sup.phase == "killed"
    n = len(w.commands)
    for _ in range(100):
        w.step()
    assert len(w.commands) == n                                   # both down: nothing more sent


def test_level_split_is_the_rods_statics():
    """Two level modules, every body at the same vertical acceleration a = T/M − g: the hinge loads
    f_i − m_i T/M must be equal (the frame's and EE's mass sits on O_b), module-2's side carrying the C-frame."""
    sup = Supervisor(CFG, VEHICLE, HOVER)
    m, M = VEHICLE.mass, VEHICLE.total_mass_kg
    for total in (0.5 * VEHICLE.weight_n, VEHICLE.weight_n, 6.0):
        f1, f2 = sup._split(total)
        assert f1 + f2 == pytest.approx(total, rel=1e-12)
        load1, load2 = f1 - m.module_kg * total / M, f2 - (m.module_kg + m.cframe_kg) * total / M
        assert load1 == pytest.approx(load2, abs=1e-12)
        assert load1 + load2 == pytest.approx((m.frame_kg + m.end_effector_kg) * total / M, abs=1e-12)
    f1, f2 = sup._split(VEHICLE.weight_n)
    assert f2 - f1 == pytest.approx(m.cframe_kg * GRAVITY_MPS2, rel=1e-9)       # hover: the C-frame's weight


def _blind_world():
    w = _fly_to_track()
    w.fresh = False
    assert w.run_until(lambda w: w.sup.phase == "blind_land", 2), w.text()
    return w


def _blind_step(w, omega_b=(0.0, 0.0, 0.0), R_w2=np.eye(3)):
    st = replace(w.state(), omega_b=np.array(omega_b, dtype=float), R_w2=R_w2)
    out = w.sup.update(Inputs(w.t, tuple(w.mods), state=st, fresh=False))
    w.t = round(w.t + DT, 9)
    return out


def test_blind_ground_contact_cuts_the_thrust_only_near_the_predicted_touchdown():
    from famdq_link import descent as D
    from famdq_link.frames import rot_x
    kick = (0.0, 1.2 * D.CONTACT_RATE_RAD_S, 0.0)            # module-1's gyro, as a foot strikes
    w = _blind_world()
    out = _blind_step(w, kick)                               # just after the start, far above the ground: ignored
    assert out.phase == "blind_land" and out.control == "level" and sum(out.thrust_n) > 0.5 * VEHICLE.weight_n
    _, t_touch, h, left = w.sup._blind_profile(w.t)
    assert left > D.CONTACT_WINDOW_M + D.CONTACT_WINDOW_FRAC * h
    while not w.sup._near_ground(w.t):                       # glide on, quiet modules: no contact
        out = _blind_step(w)
        assert out.phase == "blind_land", w.text()
    assert out.tilt_rad == (0.0, 0.0)                        # no yaw-damping tilt near the floor
    tau, t_touch, h, left = w.sup._blind_profile(w.t)
    assert t_touch - tau < (D.CONTACT_WINDOW_M + D.CONTACT_WINDOW_FRAC * h) / CFG.failsafe.blind_descent_mps + DT
    out = _blind_step(w, kick)
    assert out.phase == "disarm" and out.control == "idle" and ("disarm", 0) in out.commands
    assert any("ground contact (module-1 rate" in e.text for e in out.events), out.events
    # the tilt cue: module-2's attitude knocked 10° off level by its feet
    w2 = _blind_world()
    while not w2.sup._near_ground(w2.t):
        _blind_step(w2)
    out = _blind_step(w2, R_w2=rot_x(math.radians(10.0)))
    assert out.phase == "disarm" and any("module2 10° off level" in e.text for e in out.events), out.events


def test_blind_thrust_split_keeps_the_statics_and_brakes_the_predicted_roll():
    from famdq_link.frames import rot_x
    w = _fly_to_track()
    rate = 0.2                                            # rad/s about x_b: module-2's end rising
    roll0, t0 = 0.0, w.t
    for _ in range(30):                                   # 0.3 s of fresh states with a steady roll rate
        R = rot_x((w.t - t0) * rate)
        inp = Inputs(w.t, tuple(w.mods), state=replace(w.state(), R_wb=R, omega_b=np.array([rate, 0, 0])),
                     fresh=True, trim_thrust_n=(2.0, 2.4), last_thrust_n=(2.0, 2.4))
        w.sup.update(inp)
        w.t = round(w.t + DT, 9)
    out = w.sup.update(Inputs(w.t, tuple(w.mods), state=w.state(), fresh=False,
                              trim_thrust_n=(2.0, 2.4), last_thrust_n=(2.0, 2.4)))
    assert out.phase == "mocap_hold" and out.control == "level"
    f1, f2 = out.thrust_n
    assert f1 + f2 == pytest.approx(VEHICLE.weight_n)
    assert (f2 - f1) < VEHICLE.mass.cframe_kg * GRAVITY_MPS2 - 1e-3   # less on module-2 than the statics: brakes
    # the model brings the predicted roll to rest
    for _ in range(300):
        w.t = round(w.t + DT, 9)
        out = w.sup.update(Inputs(w.t, tuple(w.mods), state=w.state(), fresh=False, trim_thrust_n=(2.0, 2.4)))
    roll, roll_rate, _ = w.sup._roll_pred
    assert abs(roll) < 0.01 and abs(roll_rate) < 0.01


def test_a_roll_lost_while_a_module_is_silent_is_its_link_not_a_thrust_loss():
    """The rod rolls 6° off while module-2 has been silent for 0.2 s (a link going: it flies its last setpoint,
    deaf): the link-loss descent at once, on module-1 alone — not "cannot hold the roll", whose descent flies the
    silent module too (the SITL: it sank at 1.5 m/s and tipped). Both links fresh: the thrust-loss descent."""
    roll = math.radians(6.0)
    rolled = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(roll), -math.sin(roll)], [0.0, math.sin(roll), math.cos(roll)]])
    for silent in (True, False):
        w = _fly_to_track()
        w.R_wb = rolled
        if silent:
            w.mods[1].link_age_s = 0.2              # above LINK_QUIET_S, below link_loss_s
        assert w.run_until(lambda w: w.sup.phase == "descent", 0.2), w.text()
        if silent:
            assert w.sup.failsafes == ["link_loss"] and "module2 silent for 0.20 s" in w.text(), w.text()
            assert w.sup._lost == 1 and not w.sup._both_flown
        else:
            assert w.sup.failsafes == ["saturation"] and "cannot hold the roll" in w.text(), w.text()
            assert w.sup._both_flown


def test_the_coordinated_descent_flies_level_near_the_floor():
    """The yaw-damping tilt of the module we fly stops DESCENT_LEVEL_M above the floor (the lower rod end over the
    ground point): a module tilted at touchdown struck on one corner first and tipped the frame over its feet (SITL)."""
    from famdq_link.descent import DESCENT_LEVEL_M
    w = _fly_to_track()
    w.omega_b = np.array([0.0, 0.0, 0.5])          # yawing: the descent damps it by tilting module-2
    w.mods[0].link_age_s = 1.0
    seen = []                                       # (height of the estimate above the ground point, tilt)
    while not w.sup.terminal and w.t < 60.0:
        h = w.p[2] - Z_GROUND
        out = w.step()
        if out.phase == "descent":
            seen.append((h, max(abs(a) for a in out.tilt_rad)))
    high = [tilt for h, tilt in seen if h > DESCENT_LEVEL_M + 0.01]
    low = [tilt for h, tilt in seen if h < DESCENT_LEVEL_M - 0.01]
    assert high and low and min(high) > 0.01 and max(low) == 0.0, seen[-20:]


def test_the_coordinated_descent_brakes_the_flown_modules_end_across_the_rod():
    """Module-1 lost, module-2 flown, its end sliding along x_b at 0.3 m/s, no yaw: its tilt is the brake alone,
    t₂ₓ = −k_b u / (1/M + L²/I_z) (DESCENT_BRAKE_PER_S), against the motion; module-1 (not ours) gets none."""
    from famdq_link.descent import DESCENT_BRAKE_PER_S, DESCENT_LEVEL_M
    w = _fly_to_track()
    w.mods[0].link_age_s = 1.0
    assert w.run_until(lambda w: w.sup.phase == "descent", 1.0), w.text()
    w.v[0] = 0.3
    out = w.step()
    assert out.phase == "descent" and w.p[2] - Z_GROUND > DESCENT_LEVEL_M + 0.01
    L = VEHICLE.geometry.arm_length_m
    I_z = VEHICLE.mass.frame_inertia_kgm2[2] + 2 * VEHICLE.mass.module_kg * L * L
    t_x = -DESCENT_BRAKE_PER_S * 0.3 / (1.0 / VEHICLE.total_mass_kg + L * L / I_z)
    assert out.tilt_rad[0] == 0.0 and out.tilt_rad[1] == pytest.approx(math.asin(t_x / out.thrust_n[1]), rel=1e-6)
    assert out.tilt_rad[1] < -0.01


@pytest.mark.parametrize("scale", [0.9, 1.1])
def test_hover_thrust_is_learned_without_the_bias_of_the_references_acceleration(scale):
    """A vehicle needing `scale` × the model's weight, tracking a take-off and a 0.35 m transfer down exactly: the
    learned hover_scale is `scale` right after the transfer (the window's mean thrust less M × its mean
    acceleration). The thrust's 1 s exponential average, the estimate before, is 1.6 % high here (its plain mean
    over the last second 3.6 %)."""
    w = flown(mission_from_dict({"kind": "hover", "point_m": [0.0, 0.0, 0.7], "duration_s": 3.0}))
    w.weight_scale = scale
    assert w.run_until(lambda w: w.sup.phase == "track", 60), w.text()
    assert w.sup.hover_scale == pytest.approx(scale, rel=1e-3)


@pytest.mark.parametrize("last_heard_armed", [True, False])
def test_the_disarm_phase_waits_for_a_lost_module_only_if_it_was_last_heard_armed(last_heard_armed):
    """A lost module last heard armed is asked for failsafe.lost_disarm_wait_s more (its link may return); one
    last heard disarmed is not waited for (nothing to ask); either way module-1's confirmed disarm counts."""
    sup = Supervisor(CFG, VEHICLE, HOVER)
    sup._to_disarm(0.0, "test")
    timeout, wait = CFG.preflight.command_timeout_s, CFG.failsafe.lost_disarm_wait_s
    mods = (ModuleInputs(link_age_s=0.0, heartbeat_seen=True, heartbeat_t_s=1.0, armed=False),
            ModuleInputs(link_age_s=10.0, heartbeat_seen=True, heartbeat_t_s=-9.0, armed=last_heard_armed))
    inp = lambda t: Inputs(t, mods, state=None, fresh=False)      # noqa: E731
    sup._disarming(timeout + 0.1, inp(timeout + 0.1))
    assert sup.phase == ("disarm" if last_heard_armed else "done")
    if last_heard_armed:
        sup._disarming(timeout + wait - 0.1, inp(timeout + wait - 0.1))
        assert sup.phase == "disarm"
        sup._disarming(timeout + wait + 0.1, inp(timeout + wait + 0.1))
        assert sup.phase == "done" and sup.disarm_unconfirmed == (1,)


def test_the_transfer_keeps_to_its_peak_speed_and_acceleration():
    """Take-off point → mission start (0.2 m down here): a quintic bounded by takeoff.transfer_speed_mps and
    takeoff.transfer_accel_mps2 — a short move is acceleration-bound (at the peak speed alone this one would
    take 2.1 m/s²; 12 cm in 0.5 s took 2.8 m/s²: the thrust dipped 30 % and the frame pitched 11°, SITL)."""
    w = flown(mission_from_dict({"kind": "hover", "point_m": [0.2, -0.1, 0.85], "duration_s": 3.0}))
    assert w.run_until(lambda w: w.sup.phase == "track", 60), w.text()
    refs = [o.reference for o in w.outputs if o.phase == "transfer" and o.reference is not None]
    a_peak = max(float(np.linalg.norm(r.a_w)) for r in refs)
    v_peak = max(float(np.linalg.norm(r.v_w)) for r in refs)
    to = CFG.takeoff
    assert a_peak <= to.transfer_accel_mps2 * 1.001 and v_peak <= to.transfer_speed_mps * 1.001
    assert a_peak == pytest.approx(to.transfer_accel_mps2, rel=0.02)          # the bound that binds


@pytest.mark.parametrize("pitch_deg", [3.0, 10.0])
def test_a_frame_pitched_on_its_feet_at_the_height_test_disarms_without_the_thrust_ramp(pitch_deg):
    """The height test with the frame pitched 10° (resting on its feet after a hard landing): disarm at once;
    at 3° (as in the air): the thrust ramps down first (maybe_landed). Sweep cases 5035, 8006 tipped over
    when level setpoints were ramped on a frame pitched 11° on its feet."""
    w = flown()
    assert w.run_until(lambda w: w.sup.phase == "land", 60), w.text()
    a = math.radians(pitch_deg)
    w.R_wb = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(a), -math.sin(a)], [0.0, math.sin(a), math.cos(a)]])
    assert w.run_until(lambda w: w.sup.phase == "disarm", 30), w.text()
    landed = [e.text for e in w.events if e.kind == "landed"]
    if pitch_deg > 6.0:
        assert "maybe_landed" not in w.phases and landed == ["touchdown (the frame pitched 10° on its feet: no thrust ramp)"]
    else:
        assert "maybe_landed" in w.phases and landed == ["touchdown"], w.text()
