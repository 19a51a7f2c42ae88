"""The flight supervisor: a pure state machine from connect to done, with every failsafe (H7b).

`Supervisor.update(inputs) -> Output` once per controller tick. Inputs are what the glue
(famdq_link/flight.py) saw this tick — per-module link state, the results of the commands the
supervisor asked for, the estimate and its health, whether the controller's last output was finite
and saturated. The output says which phase it is, how to drive the modules (`control`), the
reference to track, the commands to send, and the events (with reasons) that happened. No clock,
no I/O: every transition is testable with plain numbers.

Normal sequence (issue 4): connect (both heartbeats) → preflight (parameters match the files, mocap fresh,
estimate sane, signing as configured) → stream (idle setpoints ≥ 0.5 s; PX4 needs a stream before offboard) →
offboard (both) → arm (both or neither: a refusal disarms the other and reports the reason) → takeoff (spool
at idle, quintic climb with the lift-off ramp, settle) → transfer (to the mission's first reference) → track
→ land (the last slow_height_m slower; touchdown from the estimate) → maybe_landed (level, the thrust ramped
to zero; sinking instead refutes the height: back to land, ended by thrust — touchdown.py) → disarm → done.
Pre-arm failures end in `aborted` (nothing flew).
Docked missions (`mission.docked`: famdq_link/interaction.py, the torque dock and the screw) start attached:
the mission is anchored at the pose measured when preflight passes, the stream carries its zero-support
reference (so the servo is commanded where the fixture holds it), arming leads to `interact` instead of
take-off (mission time 0 = armed), saturation is expected there (no failsafe), and at the end — or on a
land request — the modules disarm in place (level, zero thrust; the servo kept).

Controls (how flight.py drives the modules):
  none       send nothing;
  idle       level setpoints (each module's current yaw) at zero thrust — armed motors idle;
  track      the global controller on `reference`;
  level      level setpoints with the thrust pair `thrust_n`, a module pitched by `tilt_rad` about its y
             (mocap hold, blind landing, coordinated descent).

Failsafes (each: an Event with the reason, a counter, a defined reaction):
  mocap_stale   no fresh estimate (dropout, frozen stream, or a jump — in flight a jump is never
                re-initialised on): `mocap_hold` — open-loop: both modules level at the weight, split
                by the rod's statics (module-2 carries the C-frame; the rod's roll about x_b is
                unobservable without mocap: both hinges turn about x; a closed loop on a stale roll wound
                up 25° in 0.4 s in the SITL); fresh again within mocap_hold_s → resume. Then `blind_land`:
                total thrust M(g − a) until blind_descent_mps, then M g, less the drag at the planned
                speed, fading to zero over blind_margin_s after the predicted touchdown → disarm; a roll
                model (I θ̈ = L(f₂ − f₁), started from a fit of the last fresh rolls and the commands in
                flight) is braked to zero on the thrust difference, and the yaw is damped by tilting
                module-1 on its gyro (not near the floor). Near the predicted touchdown a ground-contact
                cue from the modules' own telemetry (module-1's gyro, a module off level) cuts the thrust
                at once → disarm (thrust on the floor pitched the frame over its feet). Mocap back →
                closed-loop `land`.
  link_loss     nothing (heartbeat or attitude telemetry) from module i for link_loss_s — or the roll or
                altitude lost while it is silent for LINK_QUIET_S (thrust_watch.py: its link, not a thrust
                loss): `descent` — both modules level; the one that may still hear us gets the vertical-speed
                loop's thrust, the one we still fly keeps the rod level with a roll PID (its thrust matches the
                lost one's own Land thrust) and damps the yaw by tilting (τz = L t_x) until the last
                DESCENT_LEVEL_M; the lost module relies on its own COM_OF_LOSS_T → Land. Touchdown (or the
                blind time without mocap) → disarm; a module that cannot confirm the disarm is asked again for
                lost_disarm_wait_s (its link may return), then reported and left to its auto-disarm.
  offboard_lost a module leaves offboard or disarms in flight: it is sent AUTO.LAND, the other flies the
                same `descent`. Refusals before arming: offboard refused → aborted; arm refused →
                disarm the other, aborted, the reason (ACK + STATUSTEXT) in the event.
  nonfinite     the controller's output not finite: flight.py refuses it and re-sends the last safe
                setpoints; persisting for nonfinite_s → blind_land.
  saturation    allocation saturated continuously for saturation_s → land; or "cannot hold altitude"
                (the estimate ALT_LOSS_M below the reference, sinking ALT_LOSS_MPS faster, for ALT_LOSS_S —
                a thrust loss never saturates the allocation: the outer loop caps the demand), or "cannot
                hold the roll" (the rod's roll ROLL_LOSS_RAD off the reference's for ROLL_LOSS_S: one module
                short of thrust — it rolls long before it sinks) → `descent` on both modules: level;
                altitude: the difference keeping the rod level first (its PI started from the closed loop's
                last thrust difference), the sum on the vertical-speed loop up to full thrust with what is
                left; roll: the lower end's module (the weak one) at its top command, lowered only by the
                speed loop, the other matched to what it delivers (descent.weak_module_pair; below
                descent.level_hover_fraction it sinks as fast as physics says, level); yaw damped with
                module-2; touchdown (the lower rod end at the floor) → disarm. A module that then leaves offboard or
                goes silent hands the descent over to the other (offboard_lost / link_loss).
  geofence      the estimate outside the box → land.
  landing_timeout  `land` or a closed-loop `descent` past landing_timeout_s, still above the floor: the rest
                open-loop from that height (`_landing_timeout`); on the floor → disarm, no failsafe.
Touchdown (touchdown.py): by height, or by thrust — well below the learned hover thrust, not sinking.
Operator: request_land() → land, request_hold() → hold at the current point, request_kill() →
force-disarm both now (`killed`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from famdq_link.flight_config import FlightConfig
from famdq_link.frames import expm_so3, expm_so3_rows, logm_so3, rot_z, rotation_angle  # noqa: F401
from famdq_link.mission import Mission, Reference
from famdq_link import trajectories as tj
from famdq_link.vehicle import GRAVITY_MPS2
from famdq_link.thrust_watch import ALT_LOSS_M, ALT_LOSS_MPS, ALT_LOSS_S, LIFTOFF_M, LIFTOFF_S, ROLL_LOSS_RAD, ThrustWatch  # noqa: F401
from famdq_link.descent import ROLL_FIT_S, DescentLaws, blind_start
from famdq_link.preflight import PrearmSteps
from famdq_link.touchdown import GROUND_THRUST_FRAC, TouchdownTests
from famdq_link.disarming import DisarmPhase
from famdq_link.liftoff import LiftoffInputs
from famdq_link.reclaim import Reclaim
from famdq_link.supervisor_io import Event, Inputs, ModuleInputs, Output, _hold, _yaw_of  # noqa: F401 (re-exported)

LANDING = ("land", "maybe_landed")           # the closed-loop landing: no geofence or saturation landing restarts it
FLYING = ("takeoff", "transfer", "track", "hold", "land", "maybe_landed", "mocap_hold", "blind_land", "descent",
          "interact")
PREARM = ("connect", "preflight", "stream", "offboard", "arm")
TERMINAL = ("done", "aborted", "killed")


class Supervisor(PrearmSteps, DescentLaws, ThrustWatch, DisarmPhase, TouchdownTests, LiftoffInputs, Reclaim):
    """The state machine. `expected_params[i]`: name → value the module must report (may be empty)."""

    def __init__(self, config: FlightConfig, vehicle, mission: Mission, expected_params=({}, {})):
        self.cfg, self.vehicle, self.mission = config, vehicle, mission
        self.expected = tuple(dict(e) for e in expected_params)
        self.phase = "connect"
        self.t_phase = None                 # entry time of the phase
        self.failsafes: list[str] = []
        self.counters: dict[str, int] = {}
        self.mission_completed = False
        self._events, self._cmds, self._requests = [], [], set()    # this tick's events and commands; operator requests
        self._t_start = None
        self._ground = None                 # ground point at arming (p_w)
        self._ground_R = np.eye(3)          # EE attitude for take-off: level, the yaw at arming
        self._ref = None                    # the last reference issued
        self._hold_p = self._hold_R = None
        self._resume = None                 # phase to resume after mocap_hold
        self._t_mission = None
        self._climb = self._transfer = self._land = None
        self._blind = None                  # (t0, z0, sink speed s0) of a blind descent (descent.blind_start)
        self._last_fresh = None             # (t, z, v_z) of the last fresh estimate
        self._blind_why = ""                # "mocap" (may recover) | "nonfinite" | "landing_timeout" | "" (descent)
        self._descent_open_loop = False     # a coordinated descent past its timeout: the blind profile from there
        self._lost, self._roll_i, self._t_prev = 0, 0.0, 0.0   # coordinated descent: module out of our hands
        self._weak, self._vz_i, self._az = None, 0.0, None   # descent on both: the module short of thrust, ∫ e, a_z
        self._last_thrust = self._trim_seen = None   # the closed loop's last thrust pair and its trim
        self.hover_scale = 1.0              # the closed loop's hover thrust / the model's weight (descent._learn_hover)
        self._hover_win, self._hover_fit_t = deque(), -math.inf   # its window (t, vertical thrust, z), last fit
        self._roll_hist = deque()           # (t, roll) of fresh states over ROLL_FIT_S (start of the blind roll model)
        self._roll_pred = None              # [roll, rate, t] of the blind roll model
        self._touch_since = self._pressed_since = None
        self._tilt_sent = (0.0, 0.0)        # the level modes' last module tilts, rad (blind contact cue)
        self._nonfinite_since = self._saturated_since = self._alt_loss_since = None
        self._both_flown = False            # a descent on both modules (saturation), not a lost one
        self._redisarm: dict[int, float] = {}
        self._t_disarm0 = math.inf
        self.motors_safe = True             # every module disarmed, or unreachable (link lost)
        self._abort_reason = ""

    # ---- operator ---------------------------------------------------------------------------
    def request_land(self):
        self._requests.add("land")

    def request_hold(self):
        self._requests.add("hold")

    def request_kill(self):
        self._requests.add("kill")

    @property
    def mission_start_s(self) -> float | None:
        """Clock time tracking started (mission time 0), None before."""
        return self._t_mission

    @property
    def _docked(self) -> bool:
        """The mission starts attached to a fixture (famdq_link/interaction.py): no take-off, no landing."""
        return bool(getattr(self.mission, "docked", False))

    @property
    def terminal(self) -> bool:
        return self.phase in TERMINAL

    # ---- helpers ------------------------------------------------------------------------------
    def _event(self, t, level, kind, text):
        self._events.append(Event(t, level, kind, text))

    def _failsafe(self, t, kind, text):
        self.failsafes.append(kind)
        self.counters[kind] = self.counters.get(kind, 0) + 1
        self._event(t, "warning", "failsafe", f"{kind}: {text}")

    def _enter(self, t, phase, why=""):
        if phase != self.phase:
            self._event(t, "info", "phase", f"{self.phase} → {phase}" + (f" ({why})" if why else ""))
        self.phase, self.t_phase = phase, t

    def _both(self, name):
        self._cmds += [(name, 0), (name, 1)]

    def _since(self, t):
        return t - self.t_phase

    # ---- the tick -----------------------------------------------------------------------------
    def update(self, inp: Inputs) -> Output:
        t = inp.t_s
        self._events, self._cmds = [], []
        loss_s = self.cfg.failsafe.link_loss_s
        safe = True
        for m in inp.modules:               # (a loop, not all(genexpr): every tick)
            if m.armed and not m.link_age_s > loss_s:
                safe = False
                break
        self.motors_safe = safe
        if inp.last_thrust_n is not None and inp.command_finite:
            self._last_thrust, self._trim_seen = inp.last_thrust_n, inp.trim_thrust_n
            self._learn_hover(inp)
        if inp.fresh and inp.state is not None:
            h = self._roll_hist
            h.append((t, self._roll_of(inp.state)[0]))
            self._last_fresh = (t, float(inp.state.p_w[2]), float(inp.state.v_w[2]))
            while h and t - h[0][0] > ROLL_FIT_S:
                h.popleft()
        if self._t_start is None:
            self._t_start = self.t_phase = t
        out = self._step(t, inp)
        if out.control == "level":          # the EE weight's hand-over goes on (liftoff.py)
            out.ee_weight_share = self._ee_weight_share(t)
        if out.control == "idle" and self.phase == "disarm" and self._docked:
            # Attached: level setpoints at zero thrust, but not "idle" — the glue puts the servo to 0 at
            # idle on the ground, which on a fixture would swing the frame 90° about the rod (screw: tool down).
            out.control, out.thrust_n = "level", (0.0, 0.0)
        out.commands, out.events = self._cmds, self._events
        return out

    def _step(self, t, inp: Inputs) -> Output:
        if "kill" in self._requests and self.phase != "killed":
            self._requests.discard("kill")
            self._enter(t, "killed", "operator kill")
            self.counters["kill"] = self.counters.get("kill", 0) + 1
            self._both("force_disarm")
            self._event(t, "warning", "operator", "kill: both modules force-disarmed")
        if self.phase in PREARM:
            out = self._prearm(t, inp)
            if out.control == "idle" and self._docked and self.mission.anchored and self.phase == "stream":
                # Attached (dock, screw): stream the anchored zero-support reference instead of level setpoints,
                # so the servo is commanded where the fixture holds it (the glue's servo angle starts at 0);
                # from offboard on, idle (level, zero thrust) keeps that servo angle and well-defined setpoints.
                out.control, out.reference = "track", self.mission.reference(0.0, inp.state)
            return out
        if self.phase in FLYING:
            self._watch(t, inp)
            if self.phase in FLYING:
                return self._fly(t, inp)
        if self.phase == "disarm":
            return self._disarming(t, inp)
        if self.phase == "killed":
            if any(m.armed for m in inp.modules) and self._since(t) > 0.5:   # keep trying
                self.t_phase = t
                self._cmds += [("force_disarm", i) for i, m in enumerate(inp.modules) if m.armed]
            return Output(self.phase)
        return Output(self.phase)

    # ---- before arming -------------------------------------------------------------------------
    def _inside(self, p) -> bool:
        g = self.cfg.geofence
        x, y, z = p.tolist() if isinstance(p, np.ndarray) else p      # floats: no numpy scalars (every tick)
        lo, hi = g.min_m, g.max_m
        return lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]

    def _watch(self, t, inp: Inputs):
        fs = self.cfg.failsafe
        if self.phase == "descent" and not self._both_flown:
            return self._reclaim(t, inp)    # a module out of our hands: committed, unless it is heard again
        for i, m in enumerate(inp.modules):  # (a descent on both modules still hands one over if it goes)
            if m.link_age_s > fs.link_loss_s:
                self._failsafe(t, "link_loss", f"nothing heard from module{i + 1} for {m.link_age_s:.2f} s; "
                                               "coordinated level descent, module relies on COM_OF_LOSS_T → Land")
                return self._start_descent(t, inp, lost=i, reclaim=True)
            if not ((m.offboard or self._offboard_by_ack(i, m, t)) and m.armed):      # reclaim.py
                what = "disarmed" if not m.armed else "left offboard"
                self._failsafe(t, "offboard_lost", f"module{i + 1} {what} in flight; the other descends level")
                self._cmds.append(("land", i))
                return self._start_descent(t, inp, lost=i)
        if self.phase == "descent" or (self.phase == "blind_land" and self._blind_why != "mocap"):
            return                          # committed: the controller is not trusted any more
        if not inp.command_finite:
            if self._nonfinite_since is None:
                self._nonfinite_since = t
                self.counters["nonfinite"] = self.counters.get("nonfinite", 0) + 1
                self._event(t, "warning", "nonfinite", "controller output not finite: last safe setpoint held")
            elif t - self._nonfinite_since > fs.nonfinite_s and self.phase != "blind_land":
                self._failsafe(t, "nonfinite", f"non-finite output for {t - self._nonfinite_since:.2f} s; blind landing")
                return self._start_blind(t, inp, why="nonfinite")
        else:
            self._nonfinite_since = None
        if not inp.fresh:
            if self.phase not in ("mocap_hold", "blind_land"):
                self._failsafe(t, "mocap_stale", "no fresh mocap; holding on the prediction")
                self._resume = self.phase
                s = inp.state
                self._hold_p = np.array(s.p_w if s is not None else self._ref.p_w)
                self._hold_R = self._ref.R_we if self._ref is not None else np.eye(3)
                self._start_roll_prediction(t)
                self._enter(t, "mocap_hold")
            return
        if self.phase in ("mocap_hold", "blind_land"):
            self._roll_pred = None
        if self.phase == "mocap_hold":
            self._event(t, "info", "recovered", "mocap fresh again; resuming " + self._resume)
            self._enter(t, self._resume)
            return
        if self.phase == "blind_land":
            self._event(t, "info", "recovered", "mocap fresh again; closed-loop landing")
            return self._start_land(t, inp)
        s = inp.state
        if not self._inside(s.p_w) and self.phase not in LANDING:
            self._failsafe(t, "geofence", f"estimate {np.round(s.p_w, 2).tolist()} outside the box; landing")
            return self._start_land(t, inp)
        if self._cannot_lift_off(t, s):
            self._failsafe(t, "saturation", f"cannot lift off: the reference {self._ref.p_w[2] - s.p_w[2]:.2f} m "
                                            "above, the vehicle still on the ground; disarm in place")
            self._to_disarm(t, "cannot lift off")
            return
        roll_lost = self._roll_lost(t, s)
        lost = roll_lost or self._altitude_lost(t, s)
        if lost and self._quiet_module(inp) is not None:   # thrust_watch.py: its link, not its thrust
            return self._quiet_link_descent(t, inp, s, "roll" if roll_lost else "altitude")
        if lost:
            ref = self._ref
            if roll_lost:
                self._failsafe(t, "saturation", f"cannot hold the roll: {math.degrees(self.roll_error_rad(s)):.1f}° "
                                                "off the reference (a module short of thrust); level descent, roll first")
            else:
                self._failsafe(t, "saturation", f"cannot hold altitude: {ref.p_w[2] - s.p_w[2]:.2f} m below the "
                                                f"reference, sinking at {-s.v_w[2]:.2f} m/s; level descent at up to full thrust")
            # Not the closed-loop landing: its outer loop caps the thrust (≈ 6.6 of 7.84 N) below what a
            # weakened vehicle may still need — level modules on a vertical-speed loop use all of it.
            self._start_descent(t, inp, lost=1)
            self._both_flown = True
            self._roll_i = self._roll_integral_from(self._last_thrust)   # bumpless: the closed loop's difference
            if roll_lost and self.roll_error_rad(s) < 0:   # module-2's end lower (θ < 0): module-2 is weak — it
                self._weak, self._roll_i = 1, 0.0           # gives all it has, module-1 is matched to it. Module-1
                # weak keeps the sum/difference law: pinned at its ceiling it has no thrust left for the frame's
                # pitch it carries (SITL, module-1 × 0.45–0.65: tipped at 0.5 and 0.55; this way all down, ≤ 1.7°).
            return
        if inp.saturated and self.phase != "interact":   # an interaction ramp saturates by design (its bound)
            self._saturated_since = t if self._saturated_since is None else self._saturated_since
            if t - self._saturated_since > fs.saturation_s and self.phase not in LANDING:
                self._failsafe(t, "saturation", f"thrust saturated for {t - self._saturated_since:.2f} s; landing")
                return self._start_land(t, inp)
        else:
            self._saturated_since = None
        if "hold" in self._requests:
            self._requests.discard("hold")
            self._hold_p, self._hold_R = np.array(s.p_w), self._ref.R_we if self._ref is not None else s.R_we
            self._event(t, "info", "operator", "hold at the current point")
            self._enter(t, "hold", "operator")
        if "land" in self._requests:
            self._requests.discard("land")
            self._event(t, "info", "operator", "land now")
            if self.phase != "maybe_landed":        # (already down, the thrust ramping to zero)
                self._start_land(t, inp)

    def _start_land(self, t, inp):
        if self.phase == "interact":            # attached: nothing to land; release in place
            return self._to_disarm(t, "docked: disarm in place")
        s = inp.state
        p0 = np.array(s.p_w if s is not None else self._ref.p_w)
        R = self._ref.R_we if self._ref is not None else np.eye(3)
        self._land = (t, p0, R)
        self._touch_since = self._pressed_since = None
        self._enter(t, "land")

    def _start_blind(self, t, inp, phase="blind_land", why=""):
        self._blind_why = why
        if phase == "blind_land" and self._roll_pred is None:
            self._start_roll_prediction(t)
        self._blind = blind_start(t, self._last_fresh, float(self._ground[2]) + self.cfg.takeoff.altitude_m)
        self._touch_since = None
        self._enter(t, phase)

    def _start_descent(self, t, inp, lost: int, reclaim: bool = False):
        self._lost, self._roll_i, self._t_prev, self._reclaim_ok = lost, 0.0, t, reclaim   # reclaim.py
        self._weak, self._vz_i, self._az = None, 0.0, None   # one module short: its index, ∫ speed error, a_z filter
        self._both_flown = False            # True: no module lost, the thrust is short (cannot hold altitude)
        self._descent_open_loop, self._descent_sank, self._stall_since = False, False, None   # touchdown.py
        self._start_blind(t, inp, "descent")

    # ---- references while flying ---------------------------------------------------------------
    def _landing_timeout(self, t, inp) -> Output:
        """`land` or a closed-loop `descent` past landing_timeout_s: on the floor, disarm; above it (idle would drop
        the vehicle), the rest open-loop from this height (`blind_land`, or the descent's blind profile)."""
        tau, s = self._since(t), inp.state
        height = float(s.p_w[2] - self._ground[2]) if s is not None and inp.fresh else None
        what = "landing" if self.phase == "land" else "coordinated descent"
        if height is None or height <= self.cfg.landing.touchdown_height_m:
            return self._to_disarm(t, f"{what} timeout {tau:.1f} s")
        self._failsafe(t, "landing_timeout", f"{what} for {tau:.1f} s and still {height:.2f} m above the ground; "
                                             "open-loop from here")
        if self.phase == "land":
            self._start_blind(t, inp, why="landing_timeout")
        else:
            self._blind, self._touch_since, self._descent_open_loop = blind_start(t, self._last_fresh, 0.0), None, True
        return self._fly(t, inp)

    def _to_disarm(self, t, why):
        self._event(t, "info", "landed", why)
        self._both("disarm")
        self._t_disarm0 = t
        self._enter(t, "disarm", why)
        return Output(self.phase, control="idle")

    def _fly(self, t, inp: Inputs) -> Output:
        to, ld = self.cfg.takeoff, self.cfg.landing
        if self.phase == "maybe_landed":
            out = self._maybe_landed(t, inp)
            if out is not None:
                return out                  # (None: refuted, back in `land` — flown below)
        tau = self._since(t)
        ref = None
        if self.phase == "takeoff":
            if self._climb is None and tau < to.spool_s:   # (re-entered from mocap_hold: in the air, no spool)
                return Output(self.phase, control="idle")
            if self._climb is None:
                top = self._ground + np.array([0.0, 0.0, to.altitude_m])
                self._climb = (t, self._ground.copy(), top, tj.quintic_duration(to.altitude_m, to.climb_mps))
            t0, a, b, T = self._climb
            p, v, acc = tj.segment(a, b, t - t0, T)
            ref = Reference(p_w=p, v_w=v, a_w=acc, R_we=self._ground_R)
            if t - t0 >= T + to.settle_s:
                self._enter(t, "transfer", f"at {to.altitude_m} m")
        elif self.phase == "transfer":
            if self._transfer is None:
                start, goal = self.mission.reference(0.0), self._climb[2]
                d = float(np.linalg.norm(start.p_w - goal))
                ang = rotation_angle(self._ground_R, start.R_we)
                T = max(tj.quintic_duration(d, to.transfer_speed_mps, to.transfer_accel_mps2), 1.875 * ang / 0.5, 0.5)
                self._transfer = (t, goal, start, T, logm_so3(self._ground_R.T @ start.R_we).tolist())
            t0, a, goal, T, (wx, wy, wz) = self._transfer
            p, v, acc = tj.segment(a, goal.p_w, t - t0, T)
            sq = tj.quintic(t - t0, T)[0]             # Rodrigues on floats (every tick of the transfer)
            ref = Reference(p_w=p, v_w=v, a_w=acc, R_we=self._ground_R @ np.array(expm_so3_rows(sq * wx, sq * wy, sq * wz)))
            if t - t0 >= T:
                self._t_mission = t
                self._enter(t, "track", f"mission {self.mission.kind} for {self.mission.duration_s:.1f} s")
        elif self.phase == "track":
            ref = self.mission.reference(t - self._t_mission)
            if t - self._t_mission >= self.mission.duration_s:
                self.mission_completed = True
                self._event(t, "info", "mission", "mission completed")
                self._start_land(t, inp)
        elif self.phase == "interact":
            tm = t - self._t_mission
            ref = self.mission.reference(tm, inp.state)
            if tm >= self.mission.duration_s:
                self.mission_completed = True
                self._event(t, "info", "mission", "mission completed")
                return self._to_disarm(t, f"{self.mission.kind} done: disarm in place")
        elif self.phase in ("hold", "mocap_hold"):
            if self.phase == "mocap_hold" and tau > self.cfg.failsafe.mocap_hold_s:
                self._event(t, "warning", "failsafe", f"mocap stale for {tau:.2f} s; blind landing")
                self._start_blind(t, inp, why="mocap")
                return self._fly(t, inp)
            if self.phase == "mocap_hold":
                # The rod's roll about x_b is seen by the mocap only (both module hinges turn about x):
                # closing the loop on a stale roll winds the pointing loop up (SITL: 25° in 0.4 s). Hold
                # open-loop instead — both modules level at the weight share: no differential thrust, no
                # roll torque — and resume the closed loop if the mocap returns within mocap_hold_s.
                weight_n = self.hover_scale * self.vehicle.weight_n      # what the closed loop found it takes
                return Output(self.phase, control="level", thrust_n=self._blind_pair(t, weight_n, inp))
            ref = _hold(self._hold_p, self._hold_R)
        if self.phase == "land":
            t0, p0, R = self._land
            dist = tj.two_rate_descent(t - t0, p0[2] - self._ground[2] - ld.slow_height_m, ld.descent_mps, ld.final_descent_mps)
            # (the height proved off — touchdown.py: the floor is lower than the ground point; press twice as deep)
            floor = float(self._ground[2]) - ld.below_ground_m * (2.0 if self._height_cue_off else 1.0)
            z = max(p0[2] - dist[0], floor)
            vz, az = (-dist[1], -dist[2]) if z > floor else (0.0, 0.0)
            ref = Reference(p_w=np.array([p0[0], p0[1], z]), v_w=np.array([0.0, 0.0, vz]),
                            a_w=np.array([0.0, 0.0, az]), R_we=R)
            if self._touchdown(t, inp):
                return self._start_maybe_landed(t, inp)          # touchdown.py: thrust ramps down, then disarm
            if self._pressed_on_ground(t, inp):
                h = float(inp.state.p_w[2] - self._ground[2])
                return self._to_disarm(t, f"touchdown by thrust: below {GROUND_THRUST_FRAC:.0%} of hover, not sinking "
                                          f"(the estimate {h:.2f} m above the ground point)")
            # Measured from entering "land" (tau was taken before this tick's transitions: a track
            # phase longer than the timeout would otherwise end the landing at once, at altitude).
            if self._since(t) > self.cfg.failsafe.landing_timeout_s:
                return self._landing_timeout(t, inp)
        if self.phase == "blind_land":
            pair, done = self._blind_thrust(t, inp)
            if done:
                return self._to_disarm(t, "blind landing: predicted touchdown passed")
            contact = self._blind_contact(t, inp)
            if contact:                     # cut at once: thrust on the floor pitched it over (SITL: 76°)
                return self._to_disarm(t, f"blind landing: ground contact ({contact})")
            tilt = (0.0, 0.0)
            if inp.state is not None and sum(pair) > 0.5 * self.vehicle.weight_n and not self._near_ground(t):
                self._lost = 1              # yaw damped with module-1 (its gyro: the estimate's rates without mocap)
                tilt = self._yaw_damping_tilt(inp, pair)   # not near the floor: a module tilted on its feet tips
            self._tilt_sent = tilt
            return Output(self.phase, control="level", thrust_n=pair, tilt_rad=tilt)
        if self.phase == "descent":
            return self._descent_tick(t, inp)               # descent.py
        self._ref = ref
        return Output(self.phase, control="track", reference=ref, **self._liftoff_inputs(t, inp))
