"""CentralController: one tick of the central controller — thin glue around the pure pieces (H7b).

    poll both links → latest mocap frame → estimator → supervisor → global controller + allocation
    → setpoints (SET_ATTITUDE_TARGET + FAMDQ_MODULE_FF), servo, ODOMETRY at their rates → events,
    telemetry.

Constructed by `famdq fly` (real time, WallClock, UDP/serial links, libmotioncapture) and by the
lock-step runner (SimClock, in-memory links, memory mocap) in exactly the same way:
`CentralController(vehicle, gains, config, links, mocap, clock, mission, telemetry=None)`; the
caller calls `step()` at `config.rates.controller_hz`.

`step()` never raises on bad inputs: a link or mocap source that throws, a controller that throws
or returns non-finite numbers — each is counted in `stats["counters"]`, reported as an Event
(through the supervisor when it changes what the vehicle does) and answered safely: non-finite
output is refused and the last safe setpoints are sent again (supervisor: blind landing if it
persists). Nothing non-finite reaches a link.

Telemetry (H8): when given, `telemetry.on_tick(controller)` is called after each tick and
`telemetry.on_event(event)` for each new event; either may be missing; errors are counted.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from famdq_link.config import ConfigError, find_line
from famdq_link.control.drive_torque import ee_weight_about_rod_nm
from famdq_link.estimator import Estimator
from famdq_link.frames import E3
from famdq_link.state import GlobalCommand, ModuleSetpoint
from famdq_link.supervisor import TERMINAL, Event, Inputs, ModuleInputs, Supervisor
from famdq_link.thrust_curve import normalized_from_newtons


def expected_params(config) -> tuple[dict, dict]:
    """name → value of `config.preflight.params` from each module's params_file (empty without one)."""
    out = []
    for i, mc in enumerate(config.modules, start=1):
        path = config.resolve(mc.params_file)
        if path is None or not config.preflight.params:
            out.append({})
            continue
        from famdq_link.params_file import read_params_file
        entries = {e.name: e for e in read_params_file(path).for_sysid(mc.system_id)}
        want = {}
        for name in config.preflight.params:
            if name not in entries:
                raise ConfigError(config.source_file or None, "preflight.params",
                                  f"{name} is not in module{i}'s params_file {path}",
                                  find_line(config.source_file or None, "preflight.params"))
            want[name] = entries[name].value
        out.append(want)
    return out[0], out[1]


def _total(x) -> float:
    """Sum of every number in x as a Python float (NaN and ±inf propagate; a sum of finite values can
    overflow to inf only beyond 1e308 — refusing that is right too). ndarray fast path: tolist + sum."""
    if type(x) is np.ndarray:
        return sum(x.ravel().tolist())
    return float(np.sum(x))


def _latency_s(link) -> float:
    """A link's one-way latency from its TIMESYNC round trips (mean / 2), s; NaN when none was measured."""
    try:
        return 0.5 * float(link.stats.rtt_mean_s)
    except (AttributeError, TypeError, ValueError):
        return math.nan


def _axis_z(sp) -> float:
    """The world-z component of a module setpoint's thrust axis (R_wi_d[2][2])."""
    rows = getattr(sp, "R_wi_d_floats", None)
    return rows[2][2] if rows is not None else float(sp.R_wi_d[2][2])


def _finite_command(cmd) -> bool:
    """Every number of a GlobalCommand finite (one float sum: NaN and ±inf propagate through it)."""
    if cmd is None:
        return False
    try:
        total = float(cmd.servo_angle_rad)
        nd = np.ndarray
        for sp in cmd.modules:
            total += float(sp.thrust_n) + float(sp.thrust_norm) + float(sp.tau_ff_nm)
            Rf, wf, zf = (getattr(sp, "R_wi_d_floats", None), getattr(sp, "omega_d_i_floats", None),
                          getattr(sp, "z_c_w_floats", None))
            if Rf is not None and wf is not None and zf is not None:
                # the controller's float twins (reading R_wi_d etc. would build their arrays): rows and triples
                total += (float(sum(Rf[0])) + float(sum(Rf[1])) + float(sum(Rf[2])) + float(sum(wf))
                          + float(sum(zf)))
                continue
            R, w, z = sp.R_wi_d, sp.omega_d_i, sp.z_c_w
            total += ((sum(R.ravel().tolist()) if type(R) is nd else _total(R))      # = _total, inline (every tick)
                      + (sum(w.tolist()) if type(w) is nd and w.ndim == 1 else _total(w))
                      + (sum(z.tolist()) if type(z) is nd and z.ndim == 1 else _total(z)))
    except (TypeError, ValueError, AttributeError):
        return False
    return math.isfinite(total)


# CentralController._inputs builds these positionally (≈ 0.5 µs less each than by keyword): the order it uses.
_MODULE_INPUTS_FIELDS = ("link_age_s", "heartbeat_seen", "heartbeat_t_s", "armed", "offboard", "signing", "params",
                         "params_done", "params_missing", "latency_s")
_INPUTS_FIELDS = ("t_s", "modules", "state", "fresh", "results", "command_finite", "saturated", "module_yaw_rad",
                  "trim_thrust_n", "last_thrust_n", "vertical_thrust_n")
if (tuple(f.name for f in dataclasses.fields(ModuleInputs)) != _MODULE_INPUTS_FIELDS
        or tuple(f.name for f in dataclasses.fields(Inputs)) != _INPUTS_FIELDS):
    raise ImportError("famdq_link.flight: supervisor_io's ModuleInputs/Inputs fields changed; update _inputs")
_NO_YAW = (0.0, 0.0)
_E3_FLOATS = tuple(float(c) for c in E3)       # world z (z-up), as floats


class _Every:
    """Send decimation at a rate, judged on the controller's clock (no bursts after a gap)."""

    def __init__(self, rate_hz: float):
        self.period = 1.0 / rate_hz
        self.next = -math.inf

    def due(self, t: float) -> bool:
        if t + 1e-9 < self.next:
            return False
        self.next = self.next + self.period if t - self.next < self.period else t + self.period
        return True


class CentralController:
    """See the module docstring. Public: step(), phase, finished, mission_completed, events,
    request_land/hold/kill(), stats, last_command, last_state, last_health, last_output,
    t_setpoints_sent_s (clock time, s, just after the last setpoint pair was written; None before)."""

    def __init__(self, vehicle, gains, config, links, mocap, clock, mission, telemetry=None, *,
                 controller=None, expected=None):
        self.vehicle, self.config, self.clock, self.mission = vehicle, config, clock, mission
        self.links, self.mocap, self.telemetry = tuple(links), mocap, telemetry
        if controller is None:
            from famdq_link.control import GlobalController
            controller = GlobalController(vehicle, gains)
        self.controller = controller
        self.estimator = Estimator(config.estimator, config.mocap)
        self.supervisor = Supervisor(config, vehicle, mission, expected if expected is not None else expected_params(config))
        self.events: list[Event] = []
        self.last_command: GlobalCommand | None = None
        self.last_state = None
        self.last_health = None
        self.last_output = None
        self._safe: GlobalCommand | None = None
        self._results: dict = {}
        self._reads = [None, None]
        self._params_cache = [None, None]          # (key, read, values copy, missing) per module
        self._att_seen = [None, None]              # (attitude object, its t_s) last handed to the estimator
        self._finite, self._saturated = True, False
        self._trim = None
        self._last_f = None                # the last closed-loop thrust pair (None outside tracking)
        self._vertical_n = None            # vertical thrust of both at the last closed-loop tick (hover learning)
        self._servo_rad = 0.0
        self._control_prev = "none"
        self._t_ctrl = None
        self._t_prev = None
        self._text_seen = [-math.inf, -math.inf]
        r = config.rates
        self._sp, self._servo, self._odo = _Every(r.setpoint_hz), _Every(r.servo_hz), _Every(r.odometry_hz)
        self._odo_bodies = (config.mocap.module1_body, config.mocap.module2_body)
        self._period = 1.0 / r.controller_hz
        self.counters = {k: 0 for k in ("ticks", "link_errors", "mocap_errors", "controller_errors", "nonfinite_refused",
                                        "setpoints_sent", "servo_sent", "odometry_sent", "telemetry_errors",
                                        "overruns")}
        self._dt = (0, 0.0, 0.0, 0.0)   # tick intervals from the clock: count, Σ, Σ², max
        self.t_setpoints_sent_s = None  # the clock right after the last setpoint pair was written, s

    # ---- public ---------------------------------------------------------------------------------
    @property
    def phase(self) -> str:
        return self.supervisor.phase

    @property
    def finished(self) -> bool:
        """The run is over: a terminal phase (done, aborted, killed) and both modules disarmed (or unreachable)."""
        return self.supervisor.phase in TERMINAL and self.supervisor.motors_safe

    @property
    def mission_completed(self) -> bool:
        return self.supervisor.mission_completed and self.supervisor.phase == "done"

    def request_land(self):
        self.supervisor.request_land()

    def request_hold(self):
        self.supervisor.request_hold()

    def request_kill(self):
        self.supervisor.request_kill()

    @property
    def stats(self) -> dict:
        """Loop timing measured from the clock (intervals between ticks) and the counters."""
        n, s1, s2, mx = self._dt
        mean = s1 / n if n else 0.0
        jitter = math.sqrt(max(0.0, s2 / n - mean * mean)) if n else 0.0
        return {"ticks": self.counters["ticks"], "period_s": self._period,
                "interval_mean_s": mean, "interval_max_s": mx,
                "jitter_s": jitter, "counters": dict(self.counters),
                "supervisor": dict(self.supervisor.counters), "failsafes": list(self.supervisor.failsafes),
                "estimator": dict(self.estimator.health.counters)}

    # ---- the tick ---------------------------------------------------------------------------------
    def step(self) -> None:
        t = self.clock.now_s()
        self._timing(t)
        for i, link in enumerate(self.links):
            try:
                link.poll()
            except Exception as exc:  # a dead transport must not stop the loop: counted, judged by heartbeat age
                self._count_error("link_errors", t, f"module{i + 1} poll: {exc!r}")
        try:
            frame = self.mocap.latest()
        except Exception as exc:
            frame = None
            self._count_error("mocap_errors", t, f"mocap: {exc!r}")
        self.estimator.update(frame)
        for i, link in enumerate(self.links):
            att = getattr(link, "attitude", None)
            if att is not None:
                seen = self._att_seen[i]        # telemetry at 50 Hz, ticks at 200: hand over only what is new
                if seen is None or seen[0] is not att or seen[1] != att.t_s:
                    w = getattr(att, "omega_i_floats", None)      # the link's floats: no array built for them
                    self.estimator.set_module_attitude(i, att.R_wi, att.t_s,
                                                       w if w is not None else getattr(att, "omega_i", None))
                    self._att_seen[i] = (att, att.t_s)
        self.estimator.set_servo_angle(self._servo_rad)
        state, health = self.estimator.estimate(t)
        self.last_state, self.last_health = state, health
        out = self.supervisor.update(self._inputs(t, state, health))
        self.last_output = out
        self._execute(out.commands)
        self._drive(t, out, state)
        if frame is not None and self._odo.due(t):
            self._send_odometry(frame, state)
        texts = self._statustexts()
        if texts or out.events:                 # most ticks have none: no lists built
            new_events = list(out.events) + texts
            self.events += new_events
        else:
            new_events = ()
        if self.telemetry is not None:
            self._telemetry(new_events)

    # ---- pieces -----------------------------------------------------------------------------------
    def _timing(self, t):
        self.counters["ticks"] += 1
        if self._t_prev is not None:
            dt = t - self._t_prev
            n, s1, s2, mx = self._dt
            self._dt = (n + 1, s1 + dt, s2 + dt * dt, max(mx, dt))
            if dt > 1.5 * self._period:
                self.counters["overruns"] += 1
        self._t_prev = t

    def _count_error(self, key, t, text):
        self.counters[key] += 1
        if self.counters[key] <= 3 or self.counters[key] % 1000 == 0:     # bounded log, every count kept
            self.events.append(Event(t, "error", key, text))

    def _inputs(self, t, state, health) -> Inputs:
        mods = []
        inf = math.inf
        for i, link in enumerate(self.links):
            try:                       # link alive: the newest heartbeat or attitude message (50 Hz vs 1 Hz)
                age = float(link.since_heartbeat_s())
                att = getattr(link, "attitude", None)
                if att is not None:
                    since = t - att.t_s
                    since = since if since > 0.0 else 0.0      # = max(0.0, since), NaN → 0.0 as max gives
                    if since < age:                            # = min(age, since)
                        age = since
            except Exception:
                age = inf
            hb = getattr(link, "heartbeat", None)
            params, done, missing = self._params_view(i) if self._reads[i] is not None else (None, False, ())
            # positional, in _MODULE_INPUTS_FIELDS order (checked at import): every tick, twice
            mods.append(ModuleInputs(age if age == age else inf, hb is not None, hb.t_s if hb else -inf,
                                     bool(link.armed), bool(link.in_offboard), bool(getattr(link, "signing", False)),
                                     params, done, missing, _latency_s(link)))
        return Inputs(t, (mods[0], mods[1]), state, health.fresh, self._results, self._finite, self._saturated,
                      _NO_YAW, self._trim, self._last_f, self._vertical_n)

    def _params_view(self, i):
        """(params copy, done, missing) of module i's parameter read; the copy is made again only when the
        read changed (a read only ever adds names to `values`/`missing`), not every tick."""
        read = self._reads[i]
        if read is None:
            return None, False, ()
        done = read.done
        key = (id(read), len(read.values), len(read.missing), done)
        cached = self._params_cache[i]
        if cached is None or cached[0] != key:
            cached = self._params_cache[i] = (key, read, dict(read.values), tuple(read.missing))
        return cached[2], done, cached[3]

    def _execute(self, commands):
        for name, i in commands:
            link = self.links[i]
            try:
                if name == "read_params":
                    self._reads[i] = link.read_params(self.config.preflight.params)
                elif name == "offboard":
                    self._results[(name, i)] = link.request_offboard()
                elif name == "arm":
                    self._results[(name, i)] = link.request_arm()
                elif name == "disarm":
                    self._results[(name, i)] = link.request_disarm()
                elif name == "force_disarm":
                    self._results[("disarm", i)] = link.request_disarm(force=True)
                elif name == "land":
                    self._results[(name, i)] = link.request_land()
            except Exception as exc:
                self._count_error("link_errors", self.clock.now_s(), f"module{i + 1} {name}: {exc!r}")

    def _level_setpoints(self, state, thrust_pair, tilt=(0.0, 0.0),
                         ee_weight_share=0.0) -> tuple[ModuleSetpoint, ModuleSetpoint]:
        """Both modules level at their current yaw (z up), with the given thrusts, N; `tilt` pitches a
        module about its own y (the supervisor's yaw damping in a coordinated descent), rad; module-1's τ_d1
        carries ee_weight_share of the EE weight's moment about the rod (the lift-off's hand-over, liftoff.py).
        R_d = R_z(yaw) R_y(tilt) written out, the setpoints built from floats (ModuleSetpoint.from_floats:
        the link encodes the floats, an ndarray is made only if someone reads it) — this runs every tick
        of a spool-up or a landing."""
        sps = []
        f_max = self.vehicle.rotor.max_thrust_n
        for i in range(2):
            if state is not None:
                R_wi = state.R_w1 if i == 0 else state.R_w2
                yaw = math.atan2(R_wi[1, 0], R_wi[0, 0])
                if i == 0:                                   # z_b = R_wb e3
                    (_, _, b02), (_, _, b12), (_, _, b22) = np.asarray(state.R_wb, dtype=float).tolist()
                    z_c = (b02, b12, b22)
                else:                                        # C-frame z: R_we R_y(θ2) e3
                    s2, c2 = math.sin(state.theta_rad[1]), math.cos(state.theta_rad[1])
                    (e00, _, e02), (e10, _, e12), (e20, _, e22) = np.asarray(state.R_we, dtype=float).tolist()
                    z_c = (e00 * s2 + e02 * c2, e10 * s2 + e12 * c2, e20 * s2 + e22 * c2)
            else:
                yaw = 0.0
                z_c = _E3_FLOATS
            f = float(thrust_pair[i])
            cy, sy = math.cos(yaw), math.sin(yaw)
            a = float(tilt[i])
            if a:
                ct, st = math.cos(a), math.sin(a)
                R_d = ((cy * ct, -sy, cy * st), (sy * ct, cy, sy * st), (-st, 0.0, ct))
            else:
                R_d = ((cy, -sy, 0.0), (sy, cy, 0.0), (0.0, 0.0, 1.0))
            tau_ff = 0.0
            if i == 0 and ee_weight_share > 0.0 and state is not None:
                R_we, R_wb = state.R_we, state.R_wb
                ee_x, rod = (R_we[0, 0], R_we[1, 0], R_we[2, 0]), (R_wb[0, 1], R_wb[1, 1], R_wb[2, 1])
                tau_ff = -ee_weight_share * ee_weight_about_rod_nm(self.vehicle.ee_weight_moment_nm, ee_x, rod)
            sps.append(ModuleSetpoint.from_floats(R_d, f, normalized_from_newtons(f, f_max), tau_ff, z_c))
        return sps[0], sps[1]

    def _drive(self, t, out, state):
        control = out.control
        if control == "track":
            if self._control_prev != "track" and hasattr(self.controller, "reset"):
                self.controller.reset()
            dt = self._period if self._t_ctrl is None else min(0.1, max(1e-4, t - self._t_ctrl))
            self._t_ctrl = t
            cmd = None
            phase_inputs = getattr(self.controller, "set_phase_inputs", None)
            if phase_inputs is not None:            # the lift-off ramp and the EE weight's feed-forward (liftoff.py)
                phase_inputs(out.liftoff_ramp_mps3, out.ee_weight_share)
            try:
                if state is not None:
                    cmd = self.controller.update(state, out.reference, dt)
            except Exception as exc:  # the controller refuses non-finite input with ValueError: refuse, hold
                self._count_error("controller_errors", t, f"controller: {exc!r}")
            self._finite = _finite_command(cmd)
            if self._finite:
                self._safe, self._saturated = cmd, bool(cmd.saturated)
                k = min(1.0, dt / 1.0)              # trim: 1 s average of the closed-loop thrusts
                f = (cmd.modules[0].thrust_n, cmd.modules[1].thrust_n)
                self._last_f = f
                trim = self._trim
                self._trim = f if trim is None else (trim[0] + k * (f[0] - trim[0]), trim[1] + k * (f[1] - trim[1]))
                self._vertical_n = f[0] * _axis_z(cmd.modules[0]) + f[1] * _axis_z(cmd.modules[1])
            else:
                self.counters["nonfinite_refused"] += 1
                cmd = self._safe
            if cmd is not None:
                self._servo_rad = float(cmd.servo_angle_rad)
                self._send(t, cmd.modules)
            else:
                self._send(t, self._level_setpoints(state, (0.0, 0.0)))
            self.last_command = cmd
        else:
            self._t_ctrl = None
            self._finite, self._saturated, self._last_f, self._vertical_n = True, False, None, None
            if control == "idle" and out.phase in ("disarm", "takeoff", "aborted", "done"):
                self._servo_rad = 0.0       # on the ground: servo neutral (EE in line with the frame)
            if control in ("idle", "level"):
                pair = out.thrust_n if control == "level" else (0.0, 0.0)
                sps = self._level_setpoints(state, pair, getattr(out, "tilt_rad", (0.0, 0.0)),
                                            getattr(out, "ee_weight_share", 0.0))
                self.last_command = GlobalCommand(t_s=t, modules=sps, servo_angle_rad=self._servo_rad)
                self._send(t, sps)
        self._control_prev = control
        if control != "none" and self._servo.due(t):
            # the servo hangs on module-1's flight controller (its actuator output)
            self._guard(self.links[0], "send_servo", "servo_sent", 0, self._servo_rad)

    def _send(self, t, setpoints):
        if not self._sp.due(t):
            return
        counters = self.counters
        for i, link in enumerate(self.links):
            try:                            # = _guard, written out (2 × every tick)
                if link.send_setpoint(setpoints[i]) is not False:
                    counters["setpoints_sent"] += 1
            except Exception as exc:
                self._count_error("link_errors", self.clock.now_s(), f"module{i + 1} send: {exc!r}")
        self.t_setpoints_sent_s = self.clock.now_s()    # `famdq fly`'s mocap → setpoints-on-the-wire latency

    def _guard(self, link, method, counter, i, *args):
        """link.method(*args) on module i's link: counted in `counter` unless it returns False; an exception
        (a missing method too) is a link error (counted, logged), never raised."""
        try:
            if getattr(link, method)(*args) is not False:
                self.counters[counter] += 1
        except Exception as exc:
            self._count_error("link_errors", self.clock.now_s(), f"module{i + 1} send: {exc!r}")

    def _send_odometry(self, frame, state):
        names = self._odo_bodies
        v = state.v_w if state is not None else np.zeros(3)
        bodies, t_c, counters = frame.bodies, frame.t_capture_s, self.counters
        for i, link in enumerate(self.links):
            body = bodies.get(names[i])
            if body is None or not getattr(body, "valid", True):
                continue
            try:                            # = _guard, written out (2 × at the odometry rate)
                if link.send_odometry(body.p_w, body.q_wb, v, t_c) is not False:
                    counters["odometry_sent"] += 1
            except Exception as exc:
                self._count_error("link_errors", self.clock.now_s(), f"module{i + 1} send: {exc!r}")

    def _statustexts(self) -> list[Event]:
        out = []
        for i, link in enumerate(self.links):
            texts = getattr(link, "events", None)
            if not texts or texts[-1].t_s <= self._text_seen[i]:
                continue
            new = [s for s in texts if s.t_s > self._text_seen[i]]
            if new:
                self._text_seen[i] = max(s.t_s for s in new)
                out += [Event(s.t_s, "warning" if s.severity <= 4 else "info", "statustext",
                              f"module{i + 1}: {s.text}") for s in new[-20:]]
        return out

    def _telemetry(self, new_events):
        if self.telemetry is None:
            return
        try:
            for e in new_events:
                if hasattr(self.telemetry, "on_event"):
                    self.telemetry.on_event(e)
            if hasattr(self.telemetry, "on_tick"):
                self.telemetry.on_tick(self)
        except Exception as exc:
            self._count_error("telemetry_errors", self.clock.now_s(), f"telemetry: {exc!r}")
