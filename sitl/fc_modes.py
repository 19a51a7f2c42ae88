"""Modes, arming and the offboard-loss failsafe of the emulated PX4 module FC (PX4 commander rules).

Owner: H3. Pure logic: every method takes the time `now_s` (from the FC's Clock) and returns
decisions; no I/O. The FC turns (result, reason) into COMMAND_ACK + STATUSTEXT.

PX4 behaviour copied (FACTS.md "PX4 behaviour worth copying"):
  * custom_mode = main << 16 | sub << 24 (px4_custom_mode.h); DO_SET_MODE carries main in param2, sub in param3;
  * OFFBOARD is accepted only while setpoints already stream: here ≥ 2 setpoints in the last 0.5 s
    (> 2 Hz) and the newest younger than 0.5 s; otherwise DENIED with a reason;
  * in OFFBOARD, COM_OF_LOSS_T without a setpoint runs COM_OBL_RC_ACT. A module has no position
    control of its own (the central controller flies the vehicle), so Position/Altitude/Return/Hold
    fall back to Land as PX4 does without a position estimate; 6 Terminate and 7 Disarm cut the motors;
  * in Land, once landed for COM_DISARM_LAND s: auto-disarm; armed and landed without take-off for
    COM_DISARM_PRFLT s: auto-disarm (both only when the land detector knows, see `landed`);
  * arming checks refuse with a reason (force = param2 21196 skips them); disarm in the air is refused
    unless forced or the thrust demand is at idle ("maybe landed"). A refused arm/disarm is TEMPORARILY_REJECTED, as PX4's commander answers
    (TRANSITION_DENIED); a refused mode switch is DENIED (PX4 says TEMPORARILY_REJECTED there too;
    the project's links and tests key on DENIED for "offboard without a stream").
"""

from __future__ import annotations

from collections import deque
from enum import IntEnum


class Main(IntEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class AutoSub(IntEnum):
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


MODE_NAMES = {(1, 0): "MANUAL", (2, 0): "ALTCTL", (3, 0): "POSCTL", (5, 0): "ACRO", (6, 0): "OFFBOARD",
              (7, 0): "STABILIZED", (4, 1): "AUTO.READY", (4, 2): "AUTO.TAKEOFF", (4, 3): "AUTO.LOITER",
              (4, 4): "AUTO.MISSION", (4, 5): "AUTO.RTL", (4, 6): "AUTO.LAND"}
OBL_ACTION_NAMES = {0: "Position", 1: "Altitude", 2: "Stabilized", 3: "Return", 4: "Land", 5: "Hold",
                    6: "Terminate", 7: "Disarm"}
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED = 0, 1, 2, 3   # MAV_RESULT
FORCE_MAGIC = 21196
STREAM_WINDOW_S = 0.5
ARM_THRUST_MAX_NORM = 0.25      # offboard thrust setpoint must be below this to arm (no jump on arming)
ATTITUDE_FRESH_S = 0.5


class Commander:
    """Mode and arming state of one module. `params`: a mapping with COM_OF_LOSS_T, COM_OBL_RC_ACT,
    COM_DISARM_LAND, COM_DISARM_PRFLT (read at each decision, so PARAM_SET takes effect at once)."""

    def __init__(self, params):
        self.params = params
        self.armed = False
        self.main, self.sub = int(Main.AUTO), int(AutoSub.LOITER)      # boot in Hold, as PX4 with a position estimate
        self.landed: bool | None = None                                # None: the land detector has not said
        self._setpoints: deque[float] = deque(maxlen=32)
        self.last_setpoint_s: float | None = None
        self.last_attitude_s: float | None = None
        self.failsafe: str | None = None
        self._landed_since_s: float | None = None
        self._armed_since_s: float | None = None
        self._took_off = False                                         # since this arming (COM_DISARM_PRFLT)
        self.counters = {"arm_denied": 0, "mode_denied": 0, "failsafe_offboard_loss": 0, "auto_disarm": 0}

    # ---- inputs --------------------------------------------------------------------------
    def note_setpoint(self, now_s: float) -> None:
        self._setpoints.append(now_s)
        self.last_setpoint_s = now_s

    def note_attitude(self, now_s: float) -> None:
        self.last_attitude_s = now_s

    def set_landed(self, landed: bool, now_s: float) -> None:
        landed = bool(landed)
        if landed and self.landed is not True:
            self._landed_since_s = now_s
        if not landed and self.armed:
            self._took_off = True            # PX4's _have_taken_off_since_arming: ends the preflight auto-disarm
        self.landed = landed

    # ---- queries -------------------------------------------------------------------------
    @property
    def mode_name(self) -> str:
        return MODE_NAMES.get((self.main, self.sub if self.main == Main.AUTO else 0), f"MODE({self.main},{self.sub})")

    @property
    def custom_mode(self) -> int:
        return (self.main << 16) | ((self.sub if self.main == Main.AUTO else 0) << 24)

    def stream_ok(self, now_s: float) -> bool:
        """Setpoints stream at > 2 Hz: ≥ 2 in the last 0.5 s, the newest younger than 0.5 s."""
        recent = sum(1 for t in self._setpoints if now_s - t <= STREAM_WINDOW_S)
        return recent >= 2 and self.last_setpoint_s is not None and now_s - self.last_setpoint_s <= STREAM_WINDOW_S

    def attitude_ok(self, now_s: float) -> bool:
        return self.last_attitude_s is not None and now_s - self.last_attitude_s <= ATTITUDE_FRESH_S

    # ---- requests ------------------------------------------------------------------------
    def request_mode(self, main: int, sub: int, now_s: float) -> tuple[int, str]:
        """DO_SET_MODE (param2 = main, param3 = sub). Returns (MAV_RESULT, reason or '')."""
        if main == Main.OFFBOARD:
            if not self.stream_ok(now_s):
                self.counters["mode_denied"] += 1
                return DENIED, "Switching to Offboard is currently not possible: no setpoint stream (> 2 Hz)"
            self._enter(Main.OFFBOARD, 0)
            return ACCEPTED, ""
        if main == Main.AUTO and sub in (AutoSub.LOITER, AutoSub.LAND):
            self._enter(Main.AUTO, sub)
            return ACCEPTED, ""
        if main == Main.AUTO and sub in (AutoSub.TAKEOFF, AutoSub.MISSION, AutoSub.RTL, AutoSub.READY):
            self.counters["mode_denied"] += 1
            return DENIED, f"{MODE_NAMES[(4, int(sub))]} not available: a module has no position control"
        if main in (Main.MANUAL, Main.ALTCTL, Main.POSCTL, Main.ACRO, Main.STABILIZED):
            self.counters["mode_denied"] += 1
            return DENIED, f"Switching to {Main(main).name} not possible: no manual control input"
        self.counters["mode_denied"] += 1
        return DENIED, f"unknown mode main={main} sub={sub}"

    def request_arm(self, arm: bool, force: bool, now_s: float, thrust_sp_norm: float = 0.0,
                    maybe_landed: bool = False) -> tuple[int, str]:
        """COMPONENT_ARM_DISARM. Returns (MAV_RESULT, reason or '').

        maybe_landed: the FC's land detector says maybe landed (fc_land_detector): PX4's commander lets a disarm
        through then, although "landed" is not yet confirmed."""
        if not arm:
            if not self.armed:
                return ACCEPTED, ""
            if self.landed is False and not maybe_landed and not force:
                self.counters["arm_denied"] += 1
                return TEMPORARILY_REJECTED, "Disarming denied: not landed"
            self.disarm()
            return ACCEPTED, ""
        if self.armed:
            return ACCEPTED, ""
        if not force:
            reason = self._arm_check(now_s, thrust_sp_norm)
            if reason:
                self.counters["arm_denied"] += 1
                return TEMPORARILY_REJECTED, "Arming denied: " + reason
        self.armed = True
        self._armed_since_s = now_s
        self._took_off = False
        self.failsafe = None
        return ACCEPTED, ""

    def _arm_check(self, now_s: float, thrust_sp_norm: float) -> str:
        if not self.attitude_ok(now_s):
            return "attitude estimate not ready"
        if self.main == Main.OFFBOARD:
            if not self.stream_ok(now_s):
                return "offboard setpoints not streaming"
            if thrust_sp_norm > ARM_THRUST_MAX_NORM:
                return f"thrust setpoint not low ({thrust_sp_norm:.2f} > {ARM_THRUST_MAX_NORM})"
        elif not (self.main == Main.AUTO and self.sub == AutoSub.LOITER):
            return f"{self.mode_name} is not an armable mode (use Hold or Offboard)"
        return ""

    def disarm(self) -> None:
        self.armed = False
        self._armed_since_s = None

    def _enter(self, main: int, sub: int) -> None:
        self.main, self.sub = int(main), int(sub)

    # ---- time ----------------------------------------------------------------------------
    def update(self, now_s: float) -> list[tuple[int, str]]:
        """Run the failsafe and auto-disarm timers. Returns STATUSTEXTs to send: [(severity, text)]."""
        events: list[tuple[int, str]] = []
        p = self.params
        if self.main == Main.OFFBOARD:
            last = self.last_setpoint_s
            if last is None or now_s - last > float(p["COM_OF_LOSS_T"]):
                self.counters["failsafe_offboard_loss"] += 1
                events.append(self._offboard_loss(int(p["COM_OBL_RC_ACT"])))
        if self.armed and self.landed is True and self._landed_since_s is not None:
            landed_for = now_s - self._landed_since_s
            armed_for = now_s - (self._armed_since_s if self._armed_since_s is not None else now_s)
            disarm_land_s = float(p["COM_DISARM_LAND"])        # < 0: disabled (PX4)
            if self.main == Main.AUTO and self.sub == AutoSub.LAND and 0.0 <= disarm_land_s <= landed_for:
                self.disarm()
                self.counters["auto_disarm"] += 1
                events.append((6, "Disarmed by auto-disarm on land"))
            elif self.main != Main.OFFBOARD and not self._took_off \
                    and min(landed_for, armed_for) >= float(p["COM_DISARM_PRFLT"]) > 0:
                self.disarm()
                self.counters["auto_disarm"] += 1
                events.append((6, "Disarmed by auto preflight disarming"))
        return events

    def _offboard_loss(self, action: int) -> tuple[int, str]:
        name = OBL_ACTION_NAMES.get(action, f"action {action}")
        if action in (6, 7):
            self.disarm()
            self._enter(Main.AUTO, AutoSub.LOITER)
            self.failsafe = "offboard_loss_" + name.lower()
            return 2, f"Failsafe: offboard signal lost, {name}: motors off"
        self._enter(Main.AUTO, AutoSub.LAND)
        self.failsafe = "offboard_loss_land"
        note = "" if action == 4 else f" ({name} needs position control: Land instead)"
        return 2, f"Failsafe: offboard signal lost, activating Land{note}"
