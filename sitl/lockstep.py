"""Lock-step SITL: the plant, both module FCs and the central controller advance together.

The simulator owns time (a SimClock). Every physics step (1 ms by default):
  * the module FCs run at `rates.module_hz`: `service()` (MAVLink in/out), `control_step()` on the
    plant's true module attitude (the FC adds its own IMU noise), rotor commands → plant;
    module-1's auxiliary output drives the EE servo;
  * the mocap emulator captures the truth at its rate; frames reach the central controller's
    MemorySource after the mocap latency;
  * the central controller `step()`s at `rates.controller_hz`;
  * the plant steps.
The central controller and the FCs exchange real MAVLink 2 bytes through in-memory links with the
scenario's latency, jitter, loss and outages (famdq_sitl.linkemu), so what they do is exactly what
they would do over UDP or a radio — only time is simulated. Same scenario + seed → same run.

Metrics come from the plant's truth (sitl/metrics.py), never from the controller's estimate.
"""

from __future__ import annotations

import math
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from famdq_link.clock import SimClock
from famdq_link.vehicle import Vehicle, load_vehicle
from famdq_sitl.scenario import Scenario

FIRMWARE_PARAMS_DIR = Path(__file__).resolve().parent.parent / "firmware_params"
MOCAP_BODIES = ("frame", "module1", "module2", "end_effector")


@dataclass
class StepHooks:
    """Optional callbacks for tests and tools: each gets the LockstepSim after the event."""
    on_controller_tick: list = field(default_factory=list)
    on_module_tick: list = field(default_factory=list)


def plant_vehicle_for(scenario: Scenario, nominal: Vehicle) -> Vehicle:
    """The vehicle the plant simulates: the scenario's file, or the controller's nominal one."""
    return load_vehicle(scenario.plant.vehicle) if scenario.plant.vehicle else nominal


def build_fixture(scenario: Scenario):
    from famdq_sitl.fixtures import ScrewFixture, TorqueDock
    fx = scenario.fixture
    kind, pos, yaw = fx.kind, tuple(fx.position_w_m), math.radians(fx.yaw_deg)
    if kind == "torque_dock":
        return TorqueDock(position_w=pos, yaw_rad=yaw)
    if kind == "screw":
        return ScrewFixture(position_w=pos, yaw_rad=yaw, length_m=fx.screw_length_m)
    return None


def build_mocap_emulator(scenario: Scenario):
    from famdq_sitl.mocap_emu import MocapEmulator, MocapFault
    m = scenario.mocap
    faults = [MocapFault("freeze", t0, t1) for t0, t1 in m.freeze]
    if m.jump_at_s >= 0.0:
        faults.append(MocapFault("jump", m.jump_at_s, offset_m=tuple(m.jump_m)))
    return MocapEmulator(rate_hz=m.rate_hz, latency_s=m.latency_s, noise_pos_m=m.noise_pos_m,
                         noise_rot_rad=m.noise_rot_rad, dropouts=[tuple(w) for w in m.dropouts],
                         seed=scenario.seed * 1009 + 17, faults=faults)


def build_plant(scenario: Scenario, nominal: Vehicle):
    """The MuJoCo plant of a scenario: its vehicle, the plant-only overrides, fixture, wind, seed."""
    from famdq_sitl.mjcf import PlantOverrides
    from famdq_sitl.plant import Plant
    from famdq_sitl.wind import Wind
    p = scenario.plant
    overrides = PlantOverrides(mass_scale=p.mass_scale, inertia_scale=p.inertia_scale,
                               thrust_scale=p.thrust_scale, servo_speed_scale=p.servo_speed_scale)
    wind = Wind(mean_w_mps=tuple(scenario.wind.velocity_w_mps), gust_std_mps=scenario.wind.gust_std_mps)
    return Plant(plant_vehicle_for(scenario, nominal), overrides=overrides, fixture=build_fixture(scenario), wind=wind,
                 seed=scenario.seed, timestep_s=1.0 / scenario.rates.physics_hz)


def truth_poses(tr) -> dict:
    """The mocap rigid bodies from a PlantTruth: name → (p_w, R_w)."""
    return {"frame": (tr.p_w[0], tr.R_w[0]), "module1": (tr.p_w[1], tr.R_w[1]),
            "module2": (tr.p_w[2], tr.R_w[2]), "end_effector": (tr.p_w[4], tr.R_w[4])}


def link_spec(faults):
    from famdq_sitl.linkemu import LinkSpec
    return LinkSpec(latency_s=faults.latency_s, jitter_s=faults.jitter_s, loss=faults.loss,
                    outages=tuple(tuple(w) for w in faults.outages))


class LockstepSim:
    """One scenario, assembled and ready to `run()`.

    vehicle: the controller's model (default: the bundled FAM-DQ); the plant may differ (scenario).
    flight_config: famdq_link.flight_config.FlightConfig (default: the bundled one, with the
    scenario's controller rate); state_dir: where the module FCs persist parameters (default: a temp
    dir removed with the sim); telemetry: anything with the CentralController telemetry hooks.
    """

    def __init__(self, scenario: Scenario, *, vehicle: Vehicle | None = None, gains=None, flight_config=None,
                 telemetry=None, state_dir: str | Path | None = None, out_dir: str | Path | None = None):
        from famdq_link.flight import CentralController
        from famdq_link.flight_config import load_flight_config
        from famdq_link.gains import load_gains
        from famdq_link.link.module_link import ModuleLink
        from famdq_link.mission import mission_from_dict
        from famdq_link.mocap.memory_source import MemorySource
        from famdq_sitl.linkemu import MemoryLink
        from famdq_sitl.module_fc import ModuleFC

        self.scenario = scenario
        self.vehicle = vehicle or load_vehicle()
        self.mission = mission_from_dict(scenario.mission, scenario.path if scenario.path != "<memory>" else None,
                                         "mission")
        gains = gains or load_gains()
        config = flight_config or load_flight_config()
        config = replace(config, rates=replace(config.rates, controller_hz=scenario.rates.controller_hz,
                                               setpoint_hz=min(config.rates.setpoint_hz, scenario.rates.controller_hz)),
                         mocap=replace(config.mocap, kind="memory"))
        self.config = config
        rates = scenario.rates
        self.dt_s = 1.0 / rates.physics_hz
        self.module_every = int(round(rates.physics_hz / rates.module_hz))
        self.controller_every = int(round(rates.physics_hz / rates.controller_hz))
        self.clock = SimClock()
        self.tlog = None
        if out_dir is not None:   # the recording and the MAVLink log of the central controller's links
            from famdq_link.telemetry.live import ControllerTelemetry
            from famdq_link.telemetry.rerun_sink import RerunSink
            from famdq_link.telemetry.tlog import TlogWriter
            out = Path(out_dir)
            self.tlog = TlogWriter(out / "flight.tlog", self.clock)
            sink = RerunSink(str(out / "flight.rrd"), vehicle=self.vehicle, timeline="sim_time",
                             recording_id=f"{scenario.name}-seed{scenario.seed}")
            telemetry = ControllerTelemetry(sink, tlog=self.tlog, arm_length_m=self.vehicle.geometry.arm_length_m)
        self.telemetry = telemetry

        self.plant = build_plant(scenario, self.vehicle)

        self._tmp = None
        if state_dir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="famdq-lockstep-")
            state_dir = self._tmp.name
        self.links, self.fcs, self.module_links = [], [], []
        for i, faults in enumerate((scenario.links.module1, scenario.links.module2)):
            spec = link_spec(faults)
            central_end, fc_end = MemoryLink(self.clock, spec, spec, seed=scenario.seed * 31 + i, name=f"module{i + 1}")
            fc = ModuleFC(i + 1, self.vehicle, fc_end, self.clock,
                          params_path=FIRMWARE_PARAMS_DIR / f"module{i + 1}.params",
                          state_dir=Path(state_dir) / f"module{i + 1}", seed=scenario.seed,
                          imu_noise=scenario.imu.noise)
            link = ModuleLink(central_end, target_system=i + 1, clock=self.clock, name=f"module{i + 1}",
                              servo_range_rad=self.vehicle.servo.range_rad)
            if self.tlog is not None:
                self.tlog.attach(link.conn)
            self.fcs.append(fc)
            self.module_links.append(link)
        self.mocap_emu = build_mocap_emulator(scenario)
        self.mocap = MemorySource(self.clock)
        self.mocap.start()
        self.controller = CentralController(self.vehicle, gains, config, self.module_links, self.mocap, self.clock,
                                            self.mission, telemetry=telemetry)
        self.hooks = StepHooks()
        self.k = 0
        self._k_mocap = 0
        self.truth = self.plant.truth()

    @property
    def truth(self):
        """The plant's truth as of the last controller tick (run_scenario's record sets it) — or, when it has
        not been taken since the last mocap capture, the plant's truth now (built on demand: the capture
        itself only reads the poses)."""
        if self._truth is None:
            self._truth = self.plant.truth()
        return self._truth

    @truth.setter
    def truth(self, tr) -> None:
        self._truth = tr

    def invalidate_truth(self) -> None:
        """The plant moved on (or may have): `truth` is rebuilt when next asked."""
        self._truth = None

    # ---- stepping --------------------------------------------------------------------------------
    def step(self) -> None:
        """Advance one physics step (1 ms by default)."""
        self.run_until(self.k + 1)

    def run_until(self, k_end: int, stop=None) -> None:
        """Advance to physics step k_end. Between events (a module tick, a mocap capture, a controller
        tick — all on the physics grid) the plant steps in one call (MuJoCo's nstep loop in C). The
        events happen at the same instants as when stepping one physics step at a time; the plant's
        servo slew is planned per call, so the two differ by that discretisation (< 1 mm over 4 s),
        and each is repeatable. `stop()` is checked after every controller tick."""
        plant, fcs = self.plant, self.fcs
        me, ce, dt = self.module_every, self.controller_every, self.dt_s
        while self.k < k_end:
            k = self.k
            t = k * dt
            self.clock.set(t)
            if k % me == 0:
                dt_mod = me * dt
                for i, fc in enumerate(fcs):
                    fc.service()
                    R_wi, omega_i = plant.imu_lists(i)
                    motion = plant.module_motion(i) if fc.wants_motion else None   # Land, low thrust
                    plant.set_rotor_commands(i, fc.control_step(R_wi, omega_i, dt_mod, motion))
                plant.set_servo_target(fcs[0].servo_target_rad)
                for fn in self.hooks.on_module_tick:
                    fn(self)
            if k >= self._k_mocap:
                self.mocap_emu.due(t)                  # keep the emulator's own cadence state in step
                # The poses and the feet only (plain floats): the full truth is built when someone asks.
                frame = self.mocap_emu.sample(t, plant.mocap_poses())
                self.invalidate_truth()
                if frame is not None:
                    self.mocap.schedule(frame)
                self._k_mocap = self._next_capture_k(k)
            ticked = k % ce == 0
            if ticked:
                self.controller.step()
                for fn in self.hooks.on_controller_tick:
                    fn(self)
            # Next event on the physics grid: module tick, controller tick, mocap capture, or the end.
            k_next = min(k_end, (k // me + 1) * me, (k // ce + 1) * ce, self._k_mocap)
            plant.step(k_next - k)
            self.k = k_next
            if ticked and stop is not None and stop():
                return

    def _next_capture_k(self, k: int) -> int:
        """First physics step after k at or past the mocap's next capture instant (t_n = n / rate)."""
        rate, dt = self.mocap_emu.rate_hz, self.dt_s
        n = math.floor((k * dt) * rate + 1e-9) + 1
        return max(k + 1, math.ceil(n / rate / dt - 1e-9))

    @property
    def t_s(self) -> float:
        return self.k * self.dt_s

    def close(self) -> dict:
        """Stop everything; returns the telemetry's stats (empty without telemetry)."""
        stats = {}
        if self.telemetry is not None and hasattr(self.telemetry, "close"):
            stats = self.telemetry.close()
            self.telemetry = None
        for fc in self.fcs:
            fc.close()
        for link in self.module_links:
            link.close()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None
        return stats


def run_scenario(scenario: Scenario, *, out_dir=None, telemetry=None, progress=None, vehicle=None, flight_config=None,
                 gains=None, on_tick=None, close: bool = True):
    """Run one scenario to its end (landed and disarmed, or duration_s). Returns (RunMetrics, LockstepSim).

    progress: callable(t_s, duration_s) called about every simulated second; on_tick(sim) after every
    controller tick (for tools that record more than the metrics).
    """
    from famdq_sitl.metrics import RunMetrics

    sim = LockstepSim(scenario, telemetry=telemetry, out_dir=out_dir, vehicle=vehicle, flight_config=flight_config,
                      gains=gains)
    metrics = RunMetrics(scenario.name, scenario.seed, (scenario.window.start_s, scenario.window.end_s),
                         window_offset_s=None if scenario.window.relative_to == "mission" else 0.0)

    def record(s: LockstepSim):
        plant = s.plant
        if plant.fixture is not None:           # the fixture's readings live in the PlantTruth
            tr = plant.truth()
            s.truth = tr
            t_s, p_ee, R_ee, crashed = tr.t_s, tr.p_w[4], tr.R_w[4], tr.crashed
            metrics.max_torque_nm = max(metrics.max_torque_nm, abs(tr.torque_x_nm))
            metrics.screw_depth_m = max(metrics.screw_depth_m, tr.screw_depth_m)
        else:                                   # the EE pose only (floats); sim.truth is built if a hook asks
            s.invalidate_truth()
            t_s, crashed = plant.t_s, plant.crashed
            p_ee, R_ee = plant.mocap_poses()["end_effector"]
        out = s.controller.last_output
        ref = getattr(out, "reference", None) if out is not None else None
        if scenario.window.relative_to == "mission" and metrics.window_offset_s is None:
            t_mission = s.controller.supervisor.mission_start_s
            if t_mission is not None:
                metrics.window_offset_s = t_mission
        if ref is not None:
            metrics.add_tracking(t_s, p_ee, ref.p_w, R_ee, ref.R_we)
        if crashed:
            metrics.crashed = True
        if on_tick is not None:
            on_tick(s)

    sim.hooks.on_controller_tick.append(record)
    n_steps = int(math.ceil(scenario.duration_s / sim.dt_s))
    wall0 = time.perf_counter()
    def done() -> bool:
        return sim.controller.finished or metrics.crashed

    try:
        while sim.k < n_steps and not done():
            sim.run_until(min(n_steps, sim.k + int(round(1.0 / sim.dt_s))), stop=done)
            if progress is not None:
                progress(sim.t_s, scenario.duration_s)
    finally:
        metrics.wall_time_s = time.perf_counter() - wall0
        metrics.sim_time_s = sim.t_s
        metrics.failsafes = list(sim.controller.supervisor.failsafes)
        metrics.completed = bool(sim.controller.mission_completed) and not metrics.crashed
        metrics.extra["final_phase"] = sim.controller.phase
        metrics.extra["landed"] = bool(sim.plant.truth().on_ground)
        metrics.extra["crash_reason"] = sim.plant.crash_reason     # "" unless crashed: which part, when
        metrics.extra["counters"] = {"controller": dict(sim.controller.counters),
                                     "module1": dict(sim.fcs[0].counters), "module2": dict(sim.fcs[1].counters)}
        if close:
            metrics.extra["telemetry"] = sim.close()
    return metrics, sim
