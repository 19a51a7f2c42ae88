"""The supervisor's steps before arming: preflight checks, offboard and coordinated arming (H7b).

A mixin of `famdq_link.supervisor.Supervisor`: connect (both modules heard) → preflight (parameters
read from each module equal the firmware_params files, signing as configured, each link's latency
(TIMESYNC) within preflight.max_link_latency_s — the gains' margin, measured in lock-step — mocap fresh,
estimate sane: finite, upright, at rest, inside the geofence) → stream (idle setpoints ≥ 0.5 s) → offboard on
both → arm both, or neither: a refusal or a timeout of either disarms the other and aborts with the
module's reason (COMMAND_ACK result + STATUSTEXT). Nothing flies after an abort.
"""

from __future__ import annotations

import math

import numpy as np

from famdq_link.frames import rot_z
from famdq_link.supervisor_io import Inputs, Output, _yaw_of


class PrearmSteps:
    """Mixin: the pre-arm phases (see the module docstring)."""

    def _abort(self, t, reason, disarm=False):
        self._abort_reason = reason
        self._event(t, "error", "abort", reason)
        if disarm:
            self._both("disarm")
            self._t_disarm0 = t
            self._enter(t, "disarm", "aborted: " + reason)
        else:
            self._enter(t, "aborted", reason)
        return Output(self.phase)

    def _preflight_problems(self, inp: Inputs) -> list[str]:
        pf, problems = self.cfg.preflight, []
        t_wait = inp.t_s - self.t_phase                 # in preflight since
        for i, m in enumerate(inp.modules):
            name = f"module{i + 1}"
            want = self.expected[i]
            if want:
                if m.params is None or not m.params_done:
                    problems.append(f"{name}: parameters not read yet")
                elif m.params_missing:
                    problems.append(f"{name}: no answer for parameter(s) {', '.join(m.params_missing)}")
                else:
                    for key, value in want.items():
                        got = m.params.get(key)
                        if got is None or abs(got - value) > pf.param_tolerance * max(1.0, abs(value)):
                            problems.append(f"{name}: parameter {key} = {got}, the file says {value}")
            if m.latency_s > pf.max_link_latency_s:
                problems.append(f"{name}: link latency {1000 * m.latency_s:.0f} ms (TIMESYNC round trip / 2) > "
                                f"preflight.max_link_latency_s = {1000 * pf.max_link_latency_s:.0f} ms")
            elif m.latency_s != m.latency_s and t_wait < pf.latency_wait_s:      # NaN: no answer yet
                problems.append(f"{name}: link latency not measured yet (no TIMESYNC answer)")
            expect_signing = bool(self.cfg.signing.key_file)
            if m.signing != expect_signing:
                problems.append(f"{name}: signing {'off' if expect_signing else 'on'}, configured "
                                f"{'on' if expect_signing else 'off'}")
        s = inp.state
        if s is None or not inp.fresh:
            problems.append("mocap: no fresh pose of the frame")
        else:
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(s.R_wb[2, 2])))))
            if not (np.all(np.isfinite(s.p_w)) and np.all(np.isfinite(s.v_w))):
                problems.append("estimate: not finite")
            elif tilt > pf.max_tilt_deg:
                problems.append(f"estimate: frame tilted {tilt:.1f}° > {pf.max_tilt_deg}°")
            elif np.linalg.norm(s.v_w) > pf.max_speed_mps:
                problems.append(f"estimate: moving at {np.linalg.norm(s.v_w):.2f} m/s")
            elif not self._inside(s.p_w):
                problems.append(f"estimate: {np.round(s.p_w, 2).tolist()} outside the geofence")
        return problems

    def _prearm(self, t, inp: Inputs) -> Output:
        pf = self.cfg.preflight
        if self._requests & {"land", "hold"}:
            self._requests -= {"land", "hold"}
            return self._abort(t, "operator stop before take-off", disarm=self.phase == "arm")
        lost = [i for i, m in enumerate(inp.modules)
                if m.link_age_s > self.cfg.failsafe.link_loss_s or not m.heartbeat_seen]
        if self.phase == "connect":
            if not lost:
                self._enter(t, "preflight", "both modules answer")
                if any(self.expected):
                    self._cmds += [("read_params", i) for i in range(2) if self.expected[i]]
            elif t - self._t_start > pf.timeout_s:
                return self._abort(t, "no heartbeat from " + " and ".join(f"module{i + 1}" for i in lost))
            return Output(self.phase)
        if lost:
            return self._abort(t, "lost the heartbeat of " + " and ".join(f"module{i + 1}" for i in lost),
                               disarm=self.phase == "arm")
        if self.phase == "preflight":
            problems = self._preflight_problems(inp)
            if not problems:
                for i, m in enumerate(inp.modules):
                    if m.latency_s != m.latency_s:
                        self._event(t, "warning", "preflight", f"module{i + 1}: no TIMESYNC answer in "
                                                               f"{pf.latency_wait_s:g} s: link latency unchecked")
                self._event(t, "info", "preflight", "passed: parameters, signing, mocap, estimate, link latency")
                if self._docked:                 # hold the pose the fixture holds: measured now, before arming
                    self.mission.anchor(inp.state.p_w, inp.state.R_we, self.vehicle, float(inp.state.theta_rad[0]))
                self._enter(t, "stream")
                return Output(self.phase, control="idle")        # the stream starts this tick
            elif t - self._t_start > pf.timeout_s or any("the file says" in p or "no answer" in p or "signing" in p
                                                         for p in problems):
                return self._abort(t, "preflight: " + "; ".join(problems))
            return Output(self.phase)
        if self.phase == "stream":
            if self._since(t) >= pf.stream_before_offboard_s:
                self._both("offboard")
                self._enter(t, "offboard", f"streamed {self._since(t):.2f} s")
            return Output(self.phase, control="idle")
        if self.phase == "offboard":
            return self._await_both(t, inp, "offboard", lambda m: m.offboard, next_phase="arm")
        return self._await_both(t, inp, "arm", lambda m: m.armed, next_phase="takeoff")

    def _await_both(self, t, inp, name, confirmed, next_phase) -> Output:
        """Both modules must confirm `name`; a refusal or timeout of either stops it for both."""
        for i in range(2):
            r = inp.results.get((name, i))
            status = getattr(r, "status", "pending")
            if status in ("refused", "timeout", "superseded"):
                reason = getattr(r, "reason", "") or status
                self.counters[f"{name}_refused"] = self.counters.get(f"{name}_refused", 0) + 1
                self._event(t, "error", "refused", f"module{i + 1} refused {name}: {reason}")
                other = "the other module disarmed" if name == "arm" else "nothing armed"
                return self._abort(t, f"module{i + 1} refused {name} ({reason}); {other}", disarm=name == "arm")
        if all(confirmed(m) for m in inp.modules):
            if next_phase == "arm":
                self._both("arm")
                self._enter(t, "arm", "both in offboard")
            else:
                self._ground = np.array(inp.state.p_w, dtype=float) if inp.state is not None else np.zeros(3)
                self._ground_R = rot_z(_yaw_of(inp.state.R_we)) if inp.state is not None else np.eye(3)
                if self._docked:                 # attached: no take-off; the mission starts at arming
                    self._t_mission = t
                    self._enter(t, "interact", f"both armed, docked: {self.mission.kind} for "
                                               f"{self.mission.duration_s:.1f} s")
                else:
                    self._enter(t, "takeoff", "both armed")
            return Output(self.phase, control="idle")
        if self._since(t) > self.cfg.preflight.command_timeout_s:
            slow = [f"module{i + 1}" for i, m in enumerate(inp.modules) if not confirmed(m)]
            return self._abort(t, f"{name} not confirmed by {' and '.join(slow)} within "
                                  f"{self.cfg.preflight.command_timeout_s} s", disarm=name == "arm")
        return Output(self.phase, control="idle")

    # ---- watching for failsafes while flying ---------------------------------------------------
