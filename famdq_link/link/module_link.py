"""The central controller's MAVLink link to one module flight controller (issue 4, "Module links").

Owner: H7a. Pure I/O around a pymavlink connection; handed a `Clock`, never reads the wall clock, never
blocks: `poll()` reads what is pending and sends what is due (heartbeat 1 Hz, TIMESYNC, command retries,
parameter reads), the `send_*` methods encode and write one message each and return at once.

Identity of the companion (this side), chosen and documented:
  system id 245, component 191 (MAV_COMP_ID_ONBOARD_COMPUTER), heartbeat type MAV_TYPE_ONBOARD_CONTROLLER.
  Not 255, so a ground station on its usual 255 can talk to the same modules without id clashes.
The module FC is `target_system` (1 or 2), component 1; every message we send names both explicitly.

Frames: telemetry comes in NED/FRD and is stored z-up/FLU; setpoints go out NED/FRD. All conversions are
`famdq_link.frames`' maps (the one conversion point), on plain floats through `wire_math` (tested equal).

Refused input — each is ignored, counted in `stats.counters`, and never acted on:
  `foreign`       frames from a system id other than target_system
  `other_component` frames from the target system but another component (telemetry only from the FC)
  `bad_frame`, `unknown_id`, `truncated`   damaged frames (frame_reader.py resyncs after them: `resync`)
  `nonfinite`     telemetry with NaN/Inf fields; `bad_value` e.g. a zero quaternion
  `not_for_us`    COMMAND_ACKs addressed to another system
  `unsigned_dropped`, `bad_signature`, `replay_dropped` when signing is on (famdq_link.mavlink.signing_stats)
Decoded state types live in module_state.py, the damage-tolerant reader in frame_reader.py.
"""

from __future__ import annotations

import math
import os
from collections import deque

os.environ["MAVLINK20"] = "1"  # before pymavlink.mavutil (FACTS.md)
from pymavlink import mavutil  # noqa: E402

from famdq_link.mavlink import open_connection, signing_stats  # noqa: E402
from famdq_link.link.commands import CommandResult, CommandSpec, PendingCommand  # noqa: E402
from famdq_link.link.frame_reader import FrameReader  # noqa: E402
from famdq_link.link import wire_math  # noqa: E402
from famdq_link.link.link_stats import LinkStats  # noqa: E402
from famdq_link.link.module_state import (PX4_AUTO_LAND, PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD,  # noqa: E402,F401
                                          Heartbeat, ModuleAttitude, StatusText, StatusTextAssembler, SysStatus,
                                          px4_mode_name)
from famdq_link.link.params import ParamRead  # noqa: E402
from famdq_link.link.module_tx import (SERVO_DEADBAND, SERVO_KEEPALIVE_S, SERVO_RETRY_S,  # noqa: E402,F401
                                       ModuleSender)

m = mavutil.mavlink

COMPANION_SYSTEM_ID = 245
COMPANION_COMPONENT_ID = m.MAV_COMP_ID_ONBOARD_COMPUTER          # 191
FORCE_MAGIC = 21196                                               # PX4's "force" value for arm/disarm param2
WARNING_SEVERITY = m.MAV_SEVERITY_WARNING                         # texts at this level or worse explain refusals
TIMESYNC_MAX_OUTSTANDING = 16
# Streams of the module FC this link never reads: switched off with SET_MESSAGE_INTERVAL(−1) when they
# show up, as a PX4 companion configures its link at preflight (the FC's default set is for a GCS).
# ATTITUDE_QUATERNION (attitude + rates) carries everything of ATTITUDE we use.
UNUSED_STREAMS = (m.MAVLINK_MSG_ID_ATTITUDE, m.MAVLINK_MSG_ID_HIGHRES_IMU, m.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW)
STREAM_OFF_RETRY_S = 1.0        # a stream still arriving this long after the request: ask again


def _finite(*values) -> bool:
    return all(math.isfinite(v) for v in values)


def open_link_connection(conn, *, source_system: int, source_component: int, signing_key: bytes | None):
    """A mavfile for `conn`: an already open mavfile is used as is; anything else (connection string,
    in-memory byte transport) goes through famdq_link.mavlink.open_connection (dialect + signing)."""
    if hasattr(conn, "mav") and hasattr(conn, "recv_msg"):
        return conn
    return open_connection(conn, source_system=source_system, source_component=source_component,
                           signing_key=signing_key)


class ModuleLink(ModuleSender):
    """One module's link. Call `poll()` every controller tick; read the latest state from the attributes.

    Args:
        conn: pymavlink connection string (`udpin:127.0.0.1:14541`, `tcp:…`, `/dev/pts/N`, …), an in-memory
              endpoint of famdq_sitl.linkemu, or an open mavfile.
        target_system: the module FC's system id (1 or 2); target_component its component (1).
        clock: a famdq_link.clock.Clock; all times in this object are on it, seconds.
        signing_key: 32-byte MAVLink 2 secret, or None for no signing.
        servo_range_rad: servo half-travel; `send_servo` sends angle / range ∈ [−1, 1] (vehicle.servo.range_rad).
    """

    def __init__(self, conn, *, target_system: int, clock, target_component: int = 1,
                 source_system: int = COMPANION_SYSTEM_ID, source_component: int = COMPANION_COMPONENT_ID,
                 signing_key: bytes | None = None, name: str = "module1", servo_range_rad: float = 2.094,
                 heartbeat_period_s: float = 1.0, timesync_period_s: float = 1.0,
                 max_messages_per_poll: int = 2000, events_kept: int = 500, streams_off=UNUSED_STREAMS):
        if not 1 <= int(target_system) <= 255:
            raise ValueError(f"{name}: target_system must be 1..255, got {target_system!r}")
        if not servo_range_rad > 0:
            raise ValueError(f"{name}: servo_range_rad must be > 0, got {servo_range_rad!r}")
        self.name = name
        self.clock = clock
        self.target_system, self.target_component = int(target_system), int(target_component)
        self.source_system, self.source_component = int(source_system), int(source_component)
        self.signing = signing_key is not None
        self.servo_range_rad = float(servo_range_rad)
        self.heartbeat_period_s, self.timesync_period_s = float(heartbeat_period_s), float(timesync_period_s)
        self.max_messages_per_poll = int(max_messages_per_poll)
        self.conn = open_link_connection(conn, source_system=self.source_system,
                                         source_component=self.source_component, signing_key=signing_key)
        self.mav = self.conn.mav
        self.stats = LinkStats()
        self._reader = FrameReader(self.conn, self.target_system, self.stats, self.max_messages_per_poll)
        self.heartbeat: Heartbeat | None = None
        self.heartbeats_received = 0
        self.statustexts_received = 0
        self.attitude: ModuleAttitude | None = None
        self.sys_status: SysStatus | None = None
        self.events: deque[StatusText] = deque(maxlen=events_kept)
        self.last_error = ""
        self.servo_last_refusal = ""
        self._commands: dict[int, PendingCommand] = {}
        self._param_reads: list[ParamRead] = []
        self._timesync_sent: dict[int, float] = {}
        self._next_heartbeat_s = -math.inf
        self._next_timesync_s = -math.inf
        self._texts = StatusTextAssembler()
        self._recently_refused: list[PendingCommand] = []   # refusals whose STATUSTEXT may still come
        self._has_ff = hasattr(self.mav, "famdq_module_ff_send")
        self._streams_off = frozenset(int(i) for i in streams_off)
        self._stream_seen: dict[int, float] = {}      # unwanted stream id → last receive time
        self._stream_asked: dict[int, float] = {}     # … → when we last asked the FC to stop it
        self._stream_due_s = math.inf                 # when _service must look at those again
        self._servo_value: float | None = None        # last DO_SET_ACTUATOR value written, its time, ACKed?
        self._servo_t_s = -math.inf
        self._servo_acked = False

    # ---- state read by the flight code ------------------------------------------------------

    @property
    def armed(self) -> bool:
        return bool(self.heartbeat and self.heartbeat.armed)

    @property
    def mode_name(self) -> str:
        return self.heartbeat.mode_name if self.heartbeat else "UNKNOWN"

    @property
    def in_offboard(self) -> bool:
        return bool(self.heartbeat and self.heartbeat.main_mode == PX4_MAIN_OFFBOARD)

    @property
    def counters(self) -> dict[str, int]:
        """Every refusal counter of this link, signing rejections included."""
        c = dict(self.stats.counters)
        if self.signing:
            try:
                sig = signing_stats(self.conn)
            except TypeError:           # a mavfile not bound to the project dialect: no classified counts
                sig = {}
            c["unsigned_dropped"] = int(sig.get("dropped_unsigned", 0))
            c["bad_signature"] = int(sig.get("dropped_bad_signature", 0))
            c["replay_dropped"] = int(sig.get("dropped_replay", 0))
        return c

    def since_heartbeat_s(self) -> float:
        return self.stats.since_heartbeat_s(self.clock.now_s())

    # ---- the tick ---------------------------------------------------------------------------

    def poll(self) -> int:
        """Read every pending message (bounded), then send what is due. Returns the messages handled."""
        messages = self._reader.read()
        if self._reader.last_error:
            self.last_error, self._reader.last_error = self._reader.last_error, ""
        handled = 0
        for msg in messages:
            handled += 1
            try:
                self._handle(msg, self.clock.now_s())
            except Exception as exc:  # a bug in a handler: counted and visible, never fatal in flight
                self.stats.count("handler_error")
                self.last_error = f"{msg.get_type()}: {exc!r}"
        self._service(self.clock.now_s())
        return handled

    def _handle(self, msg, t_s: float) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.stats.count("bad_frame")
            return
        if mtype.startswith("UNKNOWN_"):
            self.stats.count("unknown_id")
            return
        src = msg.get_srcSystem()
        if src != self.target_system:
            self.stats.count("foreign")
            return
        src_comp = msg.get_srcComponent()
        self.stats.on_message(t_s, mtype, src, src_comp, msg.get_seq())
        if src_comp != self.target_component and mtype not in ("STATUSTEXT",):
            self.stats.count("other_component")
            return
        handler = self._HANDLERS.get(mtype)
        if handler is not None:
            handler(self, msg, t_s)
        elif self._streams_off and msg.get_msgId() in self._streams_off:
            self._stream_seen[msg.get_msgId()] = t_s
            self._stream_due_s = -math.inf      # judged at this poll's _service

    def _on_heartbeat(self, msg, t_s: float) -> None:
        if msg.type in (m.MAV_TYPE_GCS, m.MAV_TYPE_ONBOARD_CONTROLLER):
            return
        cm = int(msg.custom_mode)
        self.heartbeat = Heartbeat(t_s, msg.type, msg.autopilot, msg.base_mode, cm, msg.system_status,
                                   bool(msg.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED),
                                   (cm >> 16) & 0xFF, (cm >> 24) & 0xFF, px4_mode_name(cm))
        self.heartbeats_received += 1
        self.stats.on_heartbeat(t_s)

    def _on_attitude_quaternion(self, msg, t_s: float) -> None:
        q1, q2, q3, q4 = q_ned = (msg.q1, msg.q2, msg.q3, msg.q4)
        r, p, y = msg.rollspeed, msg.pitchspeed, msg.yawspeed
        # One sum first (NaN/inf propagate; hot: 2 × 50 Hz); only a non-finite sum needs the per-field look.
        if not math.isfinite(q1 + q2 + q3 + q4 + r + p + y) and not _finite(q1, q2, q3, q4, r, p, y):
            self.stats.count("nonfinite")
            return
        if not 0.5 < math.sqrt(q1 * q1 + q2 * q2 + q3 * q3 + q4 * q4) < 1.5:
            self.stats.count("bad_value")
            return
        q_wi = wire_math.quat_ned_frd_to_enu_flu(q_ned)          # frames' maps on floats
        self.attitude = ModuleAttitude(t_s, int(msg.time_boot_ms), q_wi, wire_math.quat_to_rot(q_wi),
                                       (float(r), -float(p), -float(y)))    # vec_flu_to_frd; arrays when read

    def _on_sys_status(self, msg, t_s: float) -> None:
        v = math.nan if msg.voltage_battery == 0xFFFF else msg.voltage_battery / 1000.0
        a = math.nan if msg.current_battery < 0 else msg.current_battery / 100.0
        pct = math.nan if msg.battery_remaining < 0 else float(msg.battery_remaining)
        self.sys_status = SysStatus(t_s, v, a, pct, msg.load / 10.0)

    def _on_statustext(self, msg, t_s: float) -> None:
        text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
        text = text.split("\x00", 1)[0]
        for whole in self._texts.add(t_s, int(msg.severity), text, int(getattr(msg, "id", 0) or 0)):
            self._emit_text(*whole)

    def _emit_text(self, t_s: float, severity: int, text: str) -> None:
        self.events.append(StatusText(t_s, severity, text))
        self.statustexts_received += 1       # consumers take events[-(received - seen):] to get only new ones
        if severity <= WARNING_SEVERITY:
            for pending in self._commands.values():
                pending.on_statustext(t_s, text)
            for pending in self._recently_refused:
                pending.on_statustext(t_s, text)

    def _on_command_ack(self, msg, t_s: float) -> None:
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.source_system):
            self.stats.count("not_for_us")
            return
        pending = self._commands.get(msg.command)
        if pending is None:
            if msg.command == m.MAV_CMD_DO_SET_ACTUATOR:
                if msg.result == m.MAV_RESULT_ACCEPTED:
                    self.stats.count("servo_ack_ok")
                    self._servo_acked = True
                else:
                    self.stats.count("servo_ack_refused")
                    self.servo_last_refusal = mavutil.mavlink.enums["MAV_RESULT"][msg.result].name \
                        if msg.result in mavutil.mavlink.enums["MAV_RESULT"] else str(msg.result)
            elif msg.command == m.MAV_CMD_SET_MESSAGE_INTERVAL:
                self.stats.count("stream_off_ack_ok" if msg.result == m.MAV_RESULT_ACCEPTED else "stream_off_refused")
            else:
                self.stats.count("ack_unexpected")
            return
        pending.on_ack(t_s, msg.result)
        if pending.result.done:
            self._retire(msg.command, pending)

    def _on_param_value(self, msg, t_s: float) -> None:
        name = msg.param_id if isinstance(msg.param_id, str) else bytes(msg.param_id).decode("ascii", "replace")
        name = name.rstrip("\x00")
        if not math.isfinite(msg.param_value):
            self.stats.count("nonfinite")
            return
        for read in self._param_reads:
            read.on_value(t_s, name, msg.param_value, msg.param_type)

    def _on_timesync(self, msg, t_s: float) -> None:
        if msg.tc1 == 0:
            # The FC asks: answer with our time (PX4 does the same for its peers).
            self._send("timesync", lambda: self.mav.timesync_send(self._now_ns(t_s), msg.ts1))
            return
        t_sent = self._timesync_sent.pop(msg.ts1, None)
        if t_sent is None:
            self.stats.count("timesync_unmatched")
            return
        self.stats.on_rtt(t_s - t_sent)

    _HANDLERS = {
        "HEARTBEAT": _on_heartbeat, "ATTITUDE_QUATERNION": _on_attitude_quaternion, "SYS_STATUS": _on_sys_status,
        "STATUSTEXT": _on_statustext, "COMMAND_ACK": _on_command_ack, "PARAM_VALUE": _on_param_value,
        "TIMESYNC": _on_timesync,
    }

    def _service(self, t_s: float) -> None:
        for whole in self._texts.expire(t_s):
            self._emit_text(*whole)
        if t_s >= self._next_heartbeat_s:
            self._next_heartbeat_s = t_s + self.heartbeat_period_s
            self._send("heartbeat", lambda: self.mav.heartbeat_send(
                m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE))
        if t_s >= self._next_timesync_s:
            self._next_timesync_s = t_s + self.timesync_period_s
            ts1 = self._now_ns(t_s)
            if len(self._timesync_sent) >= TIMESYNC_MAX_OUTSTANDING:  # replies lost: forget the oldest
                self._timesync_sent.pop(next(iter(self._timesync_sent)))
            self._timesync_sent[ts1] = t_s
            self._send("timesync", lambda: self.mav.timesync_send(0, ts1))
        if self._commands:
            for command_id, pending in list(self._commands.items()):
                self._service_one(command_id, pending, t_s)
        if t_s >= self._stream_due_s:
            self._service_streams(t_s)
        if self._param_reads:
            for read in self._param_reads:
                for name in read.due(t_s):
                    self._send("param_request", lambda: self.mav.param_request_read_send(
                        self.target_system, self.target_component, name.encode("ascii"), -1))
            self._param_reads = [r for r in self._param_reads if not r.done]
        if self._recently_refused:
            self._recently_refused = [p for p in self._recently_refused if t_s - p.result.t_done_s <= 0.5]

    def _service_streams(self, t_s: float) -> None:
        """Ask the FC to stop each unwanted stream still arriving; `_stream_due_s` becomes the next time
        one may be due (a stream seen since its last request; inf when none is: a new frame resets it)."""
        due = math.inf
        for mid, t_seen in self._stream_seen.items():
            asked = self._stream_asked.get(mid, -math.inf)
            if t_seen > asked + 0.1 * STREAM_OFF_RETRY_S:
                if t_s - asked >= STREAM_OFF_RETRY_S:
                    self._stream_asked[mid] = asked = t_s
                    self.stats.count("stream_off_requested")
                    self._send("stream interval", lambda: self.mav.command_long_send(
                        self.target_system, self.target_component, m.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                        mid, -1, 0, 0, 0, 0, 0))
                    continue                # just asked: due again only once a frame arrives after this
                due = min(due, asked + STREAM_OFF_RETRY_S)
        self._stream_due_s = due

    def _retire(self, command_id: int, pending: PendingCommand) -> None:
        if self._commands.get(command_id) is pending:
            del self._commands[command_id]
        if pending.result.status == "refused":
            self._recently_refused = [*self._recently_refused, pending]

    # ---- sending ----------------------------------------------------------------------------

    def _now_ns(self, t_s: float) -> int:
        return int(t_s * 1e9) + 1          # +1: never 0, which TIMESYNC reserves for "request"

    def _boot_ms(self) -> int:
        return int(self.clock.now_s() * 1000.0) & 0xFFFFFFFF

    def _send(self, what: str, write) -> bool:
        if getattr(self.conn, "udp_server", False) and not getattr(self.conn, "clients", True):
            # udpin learns where the FC is from its first datagram; until then a write goes nowhere.
            self.stats.count("send_no_peer")
            return False
        try:
            write()
            return True
        except Exception as exc:  # a full socket buffer or an unplugged radio: count, do not crash
            self.stats.count("send_error")
            self.last_error = f"send {what}: {exc!r}"
            return False

    # ---- commands ---------------------------------------------------------------------------

    def _request(self, spec: CommandSpec, effect=None) -> CommandResult:
        """Start a command. `effect(heartbeat) -> bool` is its visible effect; only a heartbeat received
        after this request counts (a stale one would show the old state, e.g. "disarmed" just after arming)."""
        t_s = self.clock.now_s()
        if effect is not None:
            seen = self.heartbeats_received      # counted, not timed: exact on a simulated clock too
            spec.confirm = lambda: self.heartbeats_received > seen and effect(self.heartbeat)
        old = self._commands.get(spec.command)
        if old is not None:
            old.supersede(t_s)
        pending = PendingCommand(spec, t_s)
        self._commands[spec.command] = pending
        self._service_one(spec.command, pending, t_s)
        return pending.result

    def _service_one(self, command_id: int, pending: PendingCommand, t_s: float) -> None:
        confirmation = pending.due(t_s)
        if confirmation is not None:
            p = pending.spec.params
            self._send("command", lambda: self.mav.command_long_send(
                self.target_system, self.target_component, pending.spec.command, confirmation, *p))
        if pending.result.done:
            self._retire(command_id, pending)

    def request_offboard(self) -> CommandResult:
        """DO_SET_MODE (param1 = CUSTOM_MODE_ENABLED, param2 = 6 OFFBOARD); done when the heartbeat shows OFFBOARD."""
        return self._request(CommandSpec("offboard", m.MAV_CMD_DO_SET_MODE,
                                         (m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_OFFBOARD, 0, 0, 0, 0, 0)),
                             effect=lambda hb: hb.main_mode == PX4_MAIN_OFFBOARD)

    def request_land(self) -> CommandResult:
        """DO_SET_MODE to PX4's AUTO.LAND (param2 = 4 AUTO, param3 = 6 LAND); done when the heartbeat shows
        AUTO.LAND, or disarmed (it landed and auto-disarmed before the heartbeat showed the mode)."""
        return self._request(CommandSpec("land", m.MAV_CMD_DO_SET_MODE,
                                         (m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_AUTO, PX4_AUTO_LAND, 0, 0, 0, 0)),
                             effect=lambda hb: not hb.armed or (hb.main_mode == PX4_MAIN_AUTO
                                                                and hb.sub_mode == PX4_AUTO_LAND))

    def request_arm(self, force: bool = False) -> CommandResult:
        """COMPONENT_ARM_DISARM(1, 21196 if force); done when the heartbeat shows armed."""
        return self._request(CommandSpec("arm", m.MAV_CMD_COMPONENT_ARM_DISARM,
                                         (1, FORCE_MAGIC if force else 0, 0, 0, 0, 0, 0)),
                             effect=lambda hb: hb.armed)

    def request_disarm(self, force: bool = False) -> CommandResult:
        """COMPONENT_ARM_DISARM(0, 21196 if force); done when the heartbeat shows disarmed."""
        return self._request(CommandSpec("disarm", m.MAV_CMD_COMPONENT_ARM_DISARM,
                                         (0, FORCE_MAGIC if force else 0, 0, 0, 0, 0, 0)),
                             effect=lambda hb: not hb.armed)

    def read_params(self, names, *, max_tries: int = 6, retry_s: float = 0.5) -> ParamRead:
        """Start reading parameters by name (PARAM_REQUEST_READ); non-blocking, see ParamRead. Six tries: on a
        link losing 10 % each way a request goes unanswered 19 % of the time, so three tries left one of the
        preflight's six parameters unread in ≈ 4 % of flights (fault sweep case 6007 aborted so); six, 3 s of
        the preflight's 10 s, leave ≈ 3·10⁻⁴."""
        read = ParamRead(names, self.clock.now_s(), max_tries=max_tries, retry_s=retry_s)
        self._param_reads.append(read)
        for name in read.due(self.clock.now_s()):
            self._send("param_request", lambda: self.mav.param_request_read_send(
                self.target_system, self.target_component, name.encode("ascii"), -1))
        return read

    def close(self) -> None:
        try:
            self.conn.close()
        except Exception:  # closing twice or a dead transport: nothing left to do
            pass
