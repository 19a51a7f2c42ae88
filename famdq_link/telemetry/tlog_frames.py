"""A MAVLink .tlog of both module links → TelemetryFrames and events, as far as the log carries them (H8).

Pure: a state machine fed (t_s, message) pairs; no files, no clock. `famdq replay FILE.tlog` writes its output
through a RerunSink, so a converted log has the same entities as the live stream.

What comes from where (module i = MAVLink system id i; the companion is every other sender):
  module attitude      ATTITUDE_QUATERNION from module i (NED/FRD → z-up/FLU through famdq_link.frames)
  module position      ODOMETRY the companion sends module i (its mocap pose). ODOMETRY names no target, so it is
                       attributed by the sending connection's sequence number: each link counts its own `seq`,
                       and the targeted messages before it (SET_ATTITUDE_TARGET, FAMDQ_MODULE_FF, COMMAND_LONG)
                       tell which link is at which number. Ambiguous ones are skipped (counted).
  frame pose           O_b = the midpoint of the modules (module-1 at −L y_b, module-2 at +L y_b), y_b along
                       module-1 → module-2, x_b = module-1's x axis made orthogonal (its hinge keeps x_1 = x_b)
  EE attitude, θ1      R_we = R_wb R_y(−θ1) with θ1 the commanded servo angle (MODEL.md R_b^e = R_y(θ1))
  φ1, φ2, θ2           from R_b1 = R_x(φ1) and R_e2 = R_y(θ2) R_x(φ2)
  thrust               SET_ATTITUDE_TARGET: normalised thrust → N (thrust_curve.newtons_from_normalized), its
                       quaternion for the world thrust vector f R_wi,d e3
  τ_d1                 FAMDQ_MODULE_FF to module 1
  servo                COMMAND_LONG DO_SET_ACTUATOR to module 1, param1 × servo range
  link latency         TIMESYNC: the companion's request (tc1 = 0, ts1) and module i's reply with the same ts1:
                       (t_reply − t_request) / 2
  link loss            gaps in module i's sequence numbers, lost / (received + lost)
  events               STATUSTEXT (severity ≤ 3 error, 4 warning, else info), HEARTBEAT armed/disarmed and
                       PX4 mode changes
Not in a .tlog: the reference and the tracking errors (they stay unknown: NaN), the supervisor phase.
Frames are sampled at `rate_hz` (sample and hold of the newest values).
"""

from __future__ import annotations

import math

import numpy as np

from famdq_link import frames as fr
from famdq_link.telemetry.frame import TelemetryFrame, empty_frame
from famdq_link.thrust_curve import newtons_from_normalized

MAV_CMD_DO_SET_ACTUATOR = 187
MAV_MODE_FLAG_SAFETY_ARMED = 128
_TARGETED = ("SET_ATTITUDE_TARGET", "FAMDQ_MODULE_FF", "COMMAND_LONG", "PARAM_REQUEST_READ", "PARAM_SET")


def _px4_mode(custom_mode: int) -> str:
    from famdq_link.link.module_link import px4_mode_name
    return px4_mode_name(custom_mode)


class TlogFrames:
    """Feed `add(t_s, msg)` in log order; read `frames` and `events` ((t_s, level, kind, text)); `counters`."""

    def __init__(self, vehicle, rate_hz: float = 50.0):
        self.L = float(vehicle.geometry.arm_length_m)
        self.rotor_max_n = float(vehicle.rotor.max_thrust_n)
        self.servo_range = float(vehicle.servo.range_rad)
        self.period = 1.0 / float(rate_hz)
        self.frames: list[TelemetryFrame] = []
        self.events: list[tuple[float, str, str, str]] = []
        self.counters = {"messages": 0, "odometry_unattributed": 0, "nonfinite": 0}
        self._next_t = None
        self._R_w = [None, None]            # module attitudes (telemetry, else odometry)
        self._p_w = [None, None]
        self._sp = [None, None]             # (thrust_n, R_wi_d)
        self._tau = math.nan
        self._servo = math.nan
        self._next_seq = [None, None]       # companion → module i: the seq its link sends next
        self._ts_sent: dict[int, float] = {}
        self._latency = [math.nan, math.nan]
        self._seq_in = [None, None]
        self._rx = [0, 0]
        self._lost = [0, 0]
        self._hb = [None, None]             # (armed, custom_mode)

    # ---- input -------------------------------------------------------------------------------
    def add(self, t_s: float, msg) -> None:
        self.counters["messages"] += 1
        if self._next_t is None:
            self._next_t = t_s
        while t_s >= self._next_t:          # sample before this message changes the state
            self.frames.append(self._frame(self._next_t))
            self._next_t += self.period
        src = msg.get_srcSystem()
        mtype = msg.get_type()
        if src in (1, 2):
            self._from_module(src - 1, t_s, mtype, msg)
        else:
            self._from_companion(t_s, mtype, msg)

    def _from_module(self, i, t_s, mtype, msg):
        seq = msg.get_seq()
        if self._seq_in[i] is not None:
            gap = (seq - self._seq_in[i] - 1) & 0xFF
            if gap != 0xFF:
                self._lost[i] += gap
        self._seq_in[i] = seq
        self._rx[i] += 1
        if mtype == "ATTITUDE_QUATERNION":
            q = np.array([msg.q1, msg.q2, msg.q3, msg.q4], dtype=float)
            if np.all(np.isfinite(q)) and np.linalg.norm(q) > 0.5:
                self._R_w[i] = fr.quat_to_rot(fr.quat_ned_frd_to_enu_flu(q / np.linalg.norm(q)))
            else:
                self.counters["nonfinite"] += 1
        elif mtype == "TIMESYNC" and msg.tc1 != 0:
            # Not popped: both links send the same ts1 when they share a clock (lock-step), each module answers.
            t_out = self._ts_sent.get(msg.ts1)
            if t_out is not None:
                self._latency[i] = 0.5 * (t_s - t_out)
        elif mtype == "STATUSTEXT":
            level = "error" if msg.severity <= 3 else "warning" if msg.severity == 4 else "info"
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
            self.events.append((t_s, level, "statustext", f"module{i + 1}: {text.rstrip(chr(0))}"))
        elif mtype == "HEARTBEAT":
            armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
            prev = self._hb[i]
            if prev is None or prev[0] != armed:
                self.events.append((t_s, "info", "armed" if armed else "disarmed",
                                    f"module{i + 1} {'armed' if armed else 'disarmed'}"))
            if prev is None or prev[1] != msg.custom_mode:
                self.events.append((t_s, "info", "mode", f"module{i + 1} mode {_px4_mode(msg.custom_mode)}"))
            self._hb[i] = (armed, msg.custom_mode)

    def _from_companion(self, t_s, mtype, msg):
        seq = msg.get_seq()
        target = getattr(msg, "target_system", None) if mtype in _TARGETED else None
        if target in (1, 2):
            i = target - 1
            self._next_seq[i] = (seq + 1) & 0xFF
            if mtype == "SET_ATTITUDE_TARGET":
                q = np.array(msg.q, dtype=float)
                if np.all(np.isfinite(q)) and np.linalg.norm(q) > 0.5 and math.isfinite(msg.thrust):
                    R = fr.quat_to_rot(fr.quat_ned_frd_to_enu_flu(q / np.linalg.norm(q)))
                    self._sp[i] = (newtons_from_normalized(msg.thrust, self.rotor_max_n), R)
                else:
                    self.counters["nonfinite"] += 1
            elif mtype == "FAMDQ_MODULE_FF" and i == 0:
                self._tau = float(msg.tau_ff_nm)
            elif mtype == "COMMAND_LONG" and msg.command == MAV_CMD_DO_SET_ACTUATOR and i == 0:
                if math.isfinite(msg.param1):
                    self._servo = float(msg.param1) * self.servo_range
            return
        if mtype == "TIMESYNC" and msg.tc1 == 0:
            self._ts_sent[msg.ts1] = t_s
            if len(self._ts_sent) > 64:                   # unanswered requests: forget the oldest
                self._ts_sent.pop(next(iter(self._ts_sent)))
            self._advance_untargeted(seq)
        elif mtype == "ODOMETRY":
            owners = [i for i in (0, 1) if self._next_seq[i] == seq]
            if len(owners) != 1:
                self.counters["odometry_unattributed"] += 1
                return
            i = owners[0]
            self._next_seq[i] = (seq + 1) & 0xFF
            p = np.array([msg.x, msg.y, msg.z], dtype=float)
            q = np.array(msg.q, dtype=float)
            if np.all(np.isfinite(p)):
                self._p_w[i] = fr.vec_enu_to_ned(p)            # the swap is its own inverse: NED → ENU
            if self._R_w[i] is None and np.all(np.isfinite(q)) and np.linalg.norm(q) > 0.5:
                self._R_w[i] = fr.quat_to_rot(fr.quat_ned_frd_to_enu_flu(q / np.linalg.norm(q)))
        else:
            self._advance_untargeted(seq)

    def _advance_untargeted(self, seq):
        # A heartbeat or TIMESYNC went out on one of the links: whichever link it was, that link's next seq moved.
        for i in (0, 1):
            if self._next_seq[i] == seq:
                self._next_seq[i] = (seq + 1) & 0xFF

    # ---- output ------------------------------------------------------------------------------
    def finish(self, t_end_s: float | None = None) -> None:
        """Emit the last sample (at the time of the last message)."""
        if self._next_t is not None and t_end_s is not None and t_end_s > self._next_t - self.period:
            self.frames.append(self._frame(t_end_s))

    def _frame(self, t_s: float) -> TelemetryFrame:
        f = empty_frame(t_s)
        R1, R2 = self._R_w
        p1, p2 = self._p_w
        if p1 is not None:
            f.p_w[1] = p1
        if p2 is not None:
            f.p_w[2] = p2
        for k, R in ((1, R1), (2, R2)):
            if R is not None:
                f.R_w[k] = R
            else:
                f.p_w[k] = np.nan              # no attitude: not drawn
        theta1 = self._servo
        if p1 is not None and p2 is not None and R1 is not None:
            y = p2 - p1
            n = np.linalg.norm(y)
            x = R1[:, 0] - np.dot(R1[:, 0], y / n) * y / n if n > 1e-6 else np.zeros(3)
            if n > 1e-6 and np.linalg.norm(x) > 1e-6:
                y = y / n
                x = x / np.linalg.norm(x)
                R_wb = np.column_stack([x, y, np.cross(x, y)])
                f.p_w[0] = f.p_w[3] = 0.5 * (p1 + p2)
                f.R_w[0] = R_wb
                R_b1 = R_wb.T @ R1
                phi1 = math.atan2(R_b1[2, 1], R_b1[1, 1])
                f.joint_rad[0] = phi1
                if math.isfinite(theta1):
                    R_we = R_wb @ fr.rot_y(-theta1)
                    f.R_w[3] = R_we
                    f.joint_rad[1] = theta1
                    if R2 is not None:
                        R_e2 = R_we.T @ R2
                        f.joint_rad[2] = math.atan2(-R_e2[1, 2], R_e2[1, 1])
                        f.joint_rad[3] = math.atan2(-R_e2[2, 0], R_e2[0, 0])
                else:
                    f.p_w[3] = np.nan
        for i in (0, 1):
            sp = self._sp[i]
            if sp is not None:
                f.thrust_n[i] = sp[0]
                f.thrust_w[i] = sp[1][:, 2] * sp[0]
            f.latency_s[i] = self._latency[i]
            total = self._rx[i] + self._lost[i]
            f.loss[i] = self._lost[i] / total if total else math.nan
        f.servo_rad = theta1
        f.tau_ff_nm = self._tau
        return f
