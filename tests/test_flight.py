"""CentralController glue: a whole flight through the real MAVLink path (ModuleLink ↔ emulated PX4
ModuleFC over in-memory links with latency, on a SimClock), with a point-mass vehicle driven by the
setpoints the FCs actually received; and the glue's fault handling with fake links."""

import math
from dataclasses import dataclass, field, replace

import numpy as np
import pytest

from famdq_link.clock import SimClock
from famdq_link.config import ConfigError
from famdq_link.flight import CentralController, expected_params
from famdq_link.flight_config import load_flight_config
from famdq_link.frames import rot_to_quat
from famdq_link.mission import mission_from_dict
from famdq_link.state import GlobalCommand, ModuleSetpoint
from famdq_link.thrust_curve import normalized_from_newtons
from famdq_link.vehicle import GRAVITY_MPS2, load_vehicle

VEHICLE = load_vehicle()
M = VEHICLE.total_mass_kg
RATE = 125.0
Z_GROUND = 0.05


@dataclass
class Body:
    name: str
    p_w: np.ndarray
    q_wb: np.ndarray
    valid: bool = True


@dataclass
class Frame:
    t_capture_s: float
    t_received_s: float
    frame_number: int
    bodies: dict = field(default_factory=dict)


def rot_e3_to(u):
    """The rotation with yaw 0 taking e3 to the unit vector u (thrust direction)."""
    z = u / np.linalg.norm(u)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


class PDController:
    """A stand-in global controller: PD on position → both modules pull along M(a + g e3) / 2."""

    def __init__(self, fault=None):
        self.fault = fault           # None | "nan" | "raise", switched on from outside
        self.calls = 0

    def reset(self):
        pass

    def update(self, state, ref, dt_s):
        self.calls += 1
        if self.fault == "raise":
            raise ValueError("non-finite state")
        a = 4.0 * (ref.p_w - state.p_w) + 3.0 * (ref.v_w - state.v_w) + ref.a_w
        f_w = M * (a + [0, 0, GRAVITY_MPS2])
        f = 0.5 * float(np.linalg.norm(f_w))
        if self.fault == "nan":
            f = math.nan
        R = rot_e3_to(f_w)
        sp = ModuleSetpoint(R_wi_d=R, thrust_n=f, thrust_norm=normalized_from_newtons(f, VEHICLE.rotor.max_thrust_n)
                            if math.isfinite(f) else math.nan)
        return GlobalCommand(t_s=state.t_s, modules=(sp, replace(sp)), servo_angle_rad=0.1)


class PointMass:
    """Vehicle truth: a point mass pushed by the two modules' thrust vectors, resting on the ground."""

    def __init__(self):
        self.p = np.array([0.0, 0.0, Z_GROUND])
        self.v = np.zeros(3)
        self.max_tilt = 0.0
        self.rng = np.random.default_rng(5)

    def step(self, forces_w, dt):
        a = sum(forces_w) / M - np.array([0, 0, GRAVITY_MPS2])
        self.v = self.v + a * dt
        self.p = self.p + self.v * dt
        if self.p[2] <= Z_GROUND:
            self.p[2] = Z_GROUND
            self.v[:] = 0.0

    def frame(self, n, t):
        q = rot_to_quat(np.eye(3))
        p = self.p + self.rng.normal(0.0, 1e-4, 3)          # mocap noise: a frozen stream is a fault
        return Frame(t, t, n, {"frame": Body("frame", p, q), "module1": Body("module1", p.copy(), q),
                               "module2": Body("module2", p.copy(), q)})


class Mocap:
    def __init__(self):
        self.frame = None
        self.fault = None

    def latest(self):
        if self.fault == "raise":
            raise OSError("socket closed")
        return None if self.fault == "freeze" else self.frame


def _config(tmp_path=None, **failsafe):
    cfg = load_flight_config()
    cfg = replace(cfg, rates=replace(cfg.rates, controller_hz=RATE, setpoint_hz=RATE),
                  takeoff=replace(cfg.takeoff, altitude_m=0.6, settle_s=0.5),
                  failsafe=replace(cfg.failsafe, **failsafe))
    return cfg


HOVER = mission_from_dict({"kind": "hover", "point_m": [0.0, 0.0, 0.6], "duration_s": 2.0})


# ---- the real MAVLink path ------------------------------------------------------------------------

def _rig(tmp_path, cfg, controller, mission=HOVER, fc2_attitude=True):
    from famdq_link.link import ModuleLink
    from famdq_sitl.linkemu import LinkSpec, MemoryLink
    from famdq_sitl.module_fc import ModuleFC
    clock = SimClock()
    links, fcs = [], []
    root = cfg.resolve("../../firmware_params")
    for i in (1, 2):
        a, b = MemoryLink(clock, LinkSpec(latency_s=0.010), seed=i, name=f"m{i}")
        links.append(ModuleLink(a, target_system=i, clock=clock, name=f"module{i}"))
        fcs.append(ModuleFC(i, VEHICLE, b, clock, params_path=root / f"module{i}.params", state_dir=tmp_path / f"fc{i}",
                            imu_noise=False))
    cfg = replace(cfg, module1=replace(cfg.module1, params_file="../../firmware_params/module1.params"),
                  module2=replace(cfg.module2, params_file="../../firmware_params/module2.params"))
    mocap = Mocap()
    cc = CentralController(VEHICLE, None, cfg, links, mocap, clock, mission, controller=controller)
    return clock, links, fcs, mocap, cc, fc2_attitude


def _fly(rig, max_s=40.0, on_tick=None):
    clock, links, fcs, mocap, cc, fc2_attitude = rig
    body = PointMass()
    dt_fc = 0.004
    n = 0
    while clock.now_s() < max_s and not cc.finished:
        mocap.frame = body.frame(n, clock.now_s())
        n += 1
        cc.step()
        if on_tick:
            on_tick(cc, clock.now_s())
        for _ in range(int(round(1 / RATE / dt_fc))):      # FCs at 250 Hz, the point mass with them
            forces = []
            for k, fc in enumerate(fcs):
                fc.service()
                if k == 0 or fc2_attitude:       # the FC's own land detector reads the body's motion when it asks
                    fc.control_step(np.eye(3), np.zeros(3), dt_fc, (body.p, body.v) if fc.wants_motion else None)
                if fc.armed and fc.sp_R_wi_d is not None and fc.mode_name == "OFFBOARD":
                    forces.append(fc.sp_thrust_n * fc.sp_R_wi_d[:, 2])
                    body.max_tilt = max(body.max_tilt, math.degrees(math.acos(min(1.0, fc.sp_R_wi_d[2, 2]))))
                elif fc.armed and fc.mode_name == "AUTO.LAND":
                    forces.append(0.93 * 0.5 * VEHICLE.weight_n * np.array([0, 0, 1.0]))
            body.step(forces or [np.zeros(3)], dt_fc)
            clock.advance(dt_fc)
    return body


def test_full_flight_over_mavlink_with_the_emulated_px4_modules(tmp_path):
    rig = _rig(tmp_path, _config(), PDController())
    heights, servo = [], []
    clock, links, fcs, mocap, cc, _ = rig

    def on_tick(cc, t):
        heights.append((cc.phase, cc.last_state.p_w[2] if cc.last_state else 0))
        servo.append((cc.phase, fcs[0].servo_target_rad))

    body = _fly(rig, on_tick=on_tick)
    text = "\n".join(f"{e.t_s:.2f} {e.kind}: {e.text}" for e in cc.events)
    assert cc.finished and cc.phase == "done", text
    assert cc.mission_completed and cc.stats["failsafes"] == []
    assert not any(fc.armed for fc in fcs)
    track = [z for phase, z in heights if phase == "track"]
    assert track and max(abs(z - 0.6) for z in track) < 0.03          # hovered at the mission point
    assert body.p[2] == pytest.approx(Z_GROUND)
    # preflight read the parameters from the real FCs and compared them with firmware_params
    assert "preflight: passed" in text
    s = cc.stats
    assert s["interval_mean_s"] == pytest.approx(1 / RATE, rel=1e-6) and s["counters"]["overruns"] == 0
    assert fcs[0].counters["rx_setpoints"] > 0.9 * RATE * 8 and fcs[1].counters["rx_setpoints"] > 0.9 * RATE * 8
    assert s["counters"]["servo_sent"] == pytest.approx(50.0 / RATE * s["counters"]["setpoints_sent"] / 2, rel=0.05)
    assert [a for p, a in servo if p == "track"][-1] == pytest.approx(0.1, abs=1e-3)   # the servo reached module-1
    assert fcs[0].servo_target_rad == 0.0                                # … and is neutral after landing
    assert s["counters"]["odometry_sent"] > 0


def test_real_arming_refusal_disarms_the_other_module(tmp_path):
    rig = _rig(tmp_path, _config(), PDController(), fc2_attitude=False)   # module-2 has no attitude estimate
    _fly(rig, max_s=15.0)
    clock, links, fcs, mocap, cc, _ = rig
    text = "\n".join(e.text for e in cc.events)
    assert cc.phase == "aborted" and cc.finished, text
    assert "module2 refused" in text and "attitude estimate not ready" in text
    assert not fcs[0].armed and not fcs[1].armed


def test_link_outage_gives_a_level_descent_over_mavlink(tmp_path):
    rig = _rig(tmp_path, _config(), PDController(), mission=mission_from_dict(
        {"kind": "hover", "point_m": [0.0, 0.0, 0.6], "duration_s": 30.0}))
    clock, links, fcs, mocap, cc, _ = rig
    cut = {}

    tilts = []

    def on_tick(cc, t):
        if cc.phase == "track" and "t" not in cut:
            cut["t"] = t
            links[1].poll = lambda: (_ for _ in ()).throw(OSError("radio unplugged"))   # every poll fails
            links[1].stats.on_heartbeat(-100.0)                                         # … and no heartbeat since
        if cc.phase == "descent" and fcs[0].sp_R_wi_d is not None:                      # what module-1 was told
            tilts.append(math.degrees(math.acos(min(1.0, fcs[0].sp_R_wi_d[2, 2]))))

    body = _fly(rig, max_s=60.0, on_tick=on_tick)
    text = "\n".join(f"{e.t_s:.2f} {e.kind}: {e.text}" for e in cc.events)
    assert cc.stats["failsafes"] == ["link_loss"], text
    assert "descent" in text and body.p[2] == pytest.approx(Z_GROUND)
    # level (after the 10 ms link latency), but for the brake on the flown end's slide (descent.DESCENT_BRAKE_PER_S;
    # 0.21° measured here: the body drifting ≈ 4 cm/s across)
    assert len(tilts) > 50 and max(tilts[5:]) < 1.0
    assert cc.finished and "link lost, disarm not confirmed" in text
    assert cc.stats["counters"]["link_errors"] > 10
    assert not fcs[0].armed


# ---- fault handling with a fake controller --------------------------------------------------------

LONG_HOVER = mission_from_dict({"kind": "hover", "point_m": [0.0, 0.0, 0.6], "duration_s": 30.0})


def _fault_in_track(tmp_path, fault, controller=None):
    """A long hover over MAVLink; `fault(rig)` is applied on each tick of the track phase (a setting that then
    stays). Returns (rig, the point-mass body at the end)."""
    rig = _rig(tmp_path, _config(), controller or PDController(), mission=LONG_HOVER)

    def on_tick(cc, t):
        if cc.phase == "track":
            fault(rig)

    return rig, _fly(rig, max_s=60.0, on_tick=on_tick)


def test_nonfinite_output_never_reaches_the_wire_and_lands_blind(tmp_path):
    ctrl = PDController()
    (clock, links, fcs, mocap, cc, _), body = _fault_in_track(tmp_path, lambda rig: setattr(ctrl, "fault", "nan"),
                                                              ctrl)
    assert cc.stats["counters"]["nonfinite_refused"] >= 2
    assert cc.stats["failsafes"] == ["nonfinite"] and cc.phase == "done"
    assert all(fc.counters["rx_nonfinite"] == 0 for fc in fcs)       # never on the wire
    assert body.p[2] == pytest.approx(Z_GROUND) and not any(fc.armed for fc in fcs)


def test_mocap_source_errors_are_counted_then_failsafe(tmp_path):
    (clock, links, fcs, mocap, cc, _), body = _fault_in_track(tmp_path, lambda rig: setattr(rig[3], "fault", "raise"))
    assert cc.stats["counters"]["mocap_errors"] > 10
    assert cc.stats["failsafes"] == ["mocap_stale"] and cc.phase == "done"
    assert body.p[2] == pytest.approx(Z_GROUND, abs=1e-6)


def test_a_raising_controller_is_counted_refused_and_lands(tmp_path):
    """The global controller raising (as it does on a non-finite state) is a controller error: counted, logged
    with the reason a bounded number of times, nothing non-finite on the wire, and the nonfinite failsafe lands."""
    ctrl = PDController()
    (clock, links, fcs, mocap, cc, _), body = _fault_in_track(tmp_path, lambda rig: setattr(ctrl, "fault", "raise"),
                                                              ctrl)
    n = cc.stats["counters"]["controller_errors"]
    logged = [e for e in cc.events if e.kind == "controller_errors" and "non-finite state" in e.text]
    assert n >= 2 and 1 <= len(logged) <= 3, (n, len(logged))
    assert cc.stats["failsafes"] == ["nonfinite"] and cc.phase == "done"
    assert all(fc.counters["rx_nonfinite"] == 0 for fc in fcs)
    assert body.p[2] == pytest.approx(Z_GROUND) and not any(fc.armed for fc in fcs)


def test_a_raising_telemetry_sink_never_stops_the_flight(tmp_path):
    class BrokenSink:
        def __init__(self):
            self.calls = 0

        def on_event(self, e):
            raise RuntimeError("viewer gone")

        def on_tick(self, cc):
            self.calls += 1
            raise RuntimeError("viewer gone")

    rig = _rig(tmp_path, _config(), PDController())
    clock, links, fcs, mocap, cc, _ = rig
    cc.telemetry = sink = BrokenSink()
    body = _fly(rig, max_s=40.0)
    assert cc.finished and cc.phase == "done" and cc.stats["failsafes"] == []
    # one error a tick: on_event raising first (ticks with new events) or else on_tick
    assert cc.stats["counters"]["telemetry_errors"] == cc.stats["counters"]["ticks"] > sink.calls > 100
    assert body.p[2] == pytest.approx(Z_GROUND) and not any(fc.armed for fc in fcs)


def test_a_link_whose_sends_raise_is_a_counted_link_error_not_a_crash(tmp_path):
    """Module-2's setpoint and odometry sends raising mid-track (a serial port yanked): counted as link
    errors, logged, and the loop goes on; the FC stops hearing setpoints and leaves offboard (its own
    failsafe), which the supervisor sees and lands on."""
    def broken(*args, **kwargs):
        raise OSError("write failed: device disconnected")

    def unplug(rig):
        rig[1][1].send_setpoint = rig[1][1].send_odometry = broken

    (clock, links, fcs, mocap, cc, _), _ = _fault_in_track(tmp_path, unplug)
    text = "\n".join(f"{e.t_s:.2f} {e.kind}: {e.text}" for e in cc.events)
    assert cc.stats["counters"]["link_errors"] > 10, text
    assert "module2 send: OSError('write failed: device disconnected')" in text
    assert cc.finished and cc.stats["failsafes"] == ["offboard_lost"] and cc.phase == "done", text
    assert not any(fc.armed for fc in fcs), text


def test_expected_params_from_the_firmware_files(tmp_path):
    cfg = load_flight_config()
    cfg = replace(cfg, module1=replace(cfg.module1, params_file="../../firmware_params/module1.params"),
                  module2=replace(cfg.module2, params_file="../../firmware_params/module2.params"))
    a, b = expected_params(cfg)
    assert a["MAV_SYS_ID"] == 1 and b["MAV_SYS_ID"] == 2 and a["COM_OF_LOSS_T"] == pytest.approx(0.5)
    bad = replace(cfg, preflight=replace(cfg.preflight, params=["NO_SUCH_PARAM"]))
    with pytest.raises(ConfigError, match="NO_SUCH_PARAM"):
        expected_params(bad)


@pytest.mark.parametrize("where", ["R", "omega", "z_c", "thrust", "servo"])
def test_finite_command_checks_the_float_twins_and_the_arrays_alike(where):
    """A setpoint built from floats (the controller's) and the same one from arrays give the same verdict."""
    from famdq_link.control.global_controller import GlobalCommand
    from famdq_link.flight import _finite_command
    from famdq_link.state import ModuleSetpoint
    R = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    w, z, f, servo = [0.1, 0.0, 0.0], [0.0, 0.0, 1.0], 2.0, 0.0
    assert _finite_command(GlobalCommand(0.0, (ModuleSetpoint.from_floats(tuple(map(tuple, R)), f, 0.3, 0.0, tuple(z),
                                                                          tuple(w)),) * 2, servo, False))
    if where == "R":
        R[1][2] = math.nan
    elif where == "omega":
        w[2] = math.inf
    elif where == "z_c":
        z[0] = -math.inf
    elif where == "thrust":
        f = math.nan
    else:
        servo = math.nan
    from_floats = ModuleSetpoint.from_floats(tuple(map(tuple, R)), f, 0.3, 0.0, tuple(z), tuple(w))
    from_arrays = ModuleSetpoint(R_wi_d=np.array(R), thrust_n=f, thrust_norm=0.3, omega_d_i=np.array(w),
                                 tau_ff_nm=0.0, z_c_w=np.array(z))
    ok = ModuleSetpoint.from_floats(((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)), 2.0, 0.3, 0.0, (0.0, 0.0, 1.0))
    for sp in (from_floats, from_arrays):
        assert not _finite_command(GlobalCommand(0.0, (ok, sp), servo, False))


def test_the_setpoints_sent_instant_is_stamped_after_the_second_module_is_written(tmp_path):
    """t_setpoints_sent_s (famdq fly's mocap → setpoints-on-the-wire figure): the clock read just after the
    last setpoint of a tick went to its link; ticks that send none (setpoint_hz decimation) leave it alone."""
    cfg = _config()
    cfg = replace(cfg, rates=replace(cfg.rates, setpoint_hz=RATE / 2))
    rig = _rig(tmp_path, cfg, PDController())
    clock, links, fcs, mocap, cc, _ = rig

    class Reads:                       # the controller's clock, each read a nanosecond later than the last
        def __init__(self, inner):
            self.inner, self.n = inner, 0

        def now_s(self):
            self.n += 1
            return self.inner.now_s() + 1e-9 * self.n

    reads = Reads(clock)
    cc.clock = reads
    written = []
    for link in links:
        def send(sp, _orig=link.send_setpoint):
            written.append(reads.n)
            return _orig(sp)
        link.send_setpoint = send
    checked = {"sent": 0, "quiet": 0}

    def on_tick(cc, t):
        if checked["sent"] + checked["quiet"] >= 400:
            return
        if written:
            assert len(written) == 2
            assert cc.t_setpoints_sent_s == pytest.approx(clock.now_s() + 1e-9 * (written[-1] + 1), abs=1e-12)
            checked["sent"] += 1
            checked["last"] = cc.t_setpoints_sent_s
        elif "last" in checked:
            assert cc.t_setpoints_sent_s == checked["last"]
            checked["quiet"] += 1
        written.clear()

    _fly(rig, max_s=3.0, on_tick=on_tick)
    assert checked["sent"] > 100 and checked["quiet"] > 100
