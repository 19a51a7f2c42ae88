"""The MAVLink parameter protocol, client side: find the vehicle, fetch every parameter, write
parameters and read each one back (issue 5).

Owner: H6. Works on any pymavlink mavfile (famdq_link.mavlink.open_connection: UDP, TCP,
serial, in-memory). Deadlines are judged on a handed-in `Clock` (famdq_link.clock); every
loop is bounded.

Protocol (MAVLink parameter microservice):
  * the vehicle: the first HEARTBEAT from an autopilot component (not a GCS); its `autopilot`
    field picks the INT encoding — ArduPilot (3) C-casts, everything else (PX4 12, MAVSDK's
    generic 0) copies the bytes (famdq_link.params_file.encode_param_value);
  * fetch: PARAM_REQUEST_LIST, collect PARAM_VALUE by param_index; indices still missing once the
    stream goes quiet are asked for one by one (PARAM_REQUEST_READ by index), a few rounds;
  * write: PARAM_SET, a window of them in flight; each is confirmed only by a PARAM_VALUE echo
    holding the value asked for (PX4 echoes the old value when it refuses one); unanswered or
    refused writes are re-sent up to `retries` times. If the vehicle says nothing at all for
    `link_timeout_s`, the link is declared lost and the write stops, reporting what was
    confirmed and what was not.
"""

from __future__ import annotations

import os
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

os.environ["MAVLINK20"] = "1"  # before pymavlink is imported anywhere below (FACTS.md)

from famdq_link.clock import WallClock  # noqa: E402
from famdq_link.params_file import (  # noqa: E402
    PARAM_TYPE_CODES, PARAM_TYPE_NAMES, decode_param_value, encode_param_value, values_equal,
)
from famdq_tools.params_plan import RemoteParam  # noqa: E402

MAV_AUTOPILOT_GENERIC, MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_INVALID, MAV_AUTOPILOT_PX4 = 0, 3, 8, 12
MAV_TYPE_GCS = 6
MAV_CMD_REQUEST_MESSAGE = 512
GCS_SYSID, GCS_COMPID = 255, 190               # MAV_COMP_ID_MISSIONPLANNER, what QGC uses

Progress = Callable[[int, int, str], None]


class LinkLost(RuntimeError):
    """The vehicle stopped answering (or never did)."""


@dataclass(frozen=True)
class VehicleInfo:
    sysid: int
    compid: int
    autopilot: int
    mav_type: int

    @property
    def byte_wise(self) -> bool:
        return self.autopilot != MAV_AUTOPILOT_ARDUPILOTMEGA

    @property
    def autopilot_name(self) -> str:
        return {MAV_AUTOPILOT_PX4: "PX4", MAV_AUTOPILOT_ARDUPILOTMEGA: "ArduPilot",
                MAV_AUTOPILOT_GENERIC: "generic"}.get(self.autopilot, f"autopilot {self.autopilot}")


@dataclass
class WriteResult:
    """confirmed: name → value the vehicle echoed; failed: name → reason; not_sent: never sent
    (the link was lost first); link_lost: whether the write stopped for silence."""

    confirmed: dict[str, int | float] = field(default_factory=dict)
    failed: dict[str, str] = field(default_factory=dict)
    not_sent: list[str] = field(default_factory=list)
    link_lost: bool = False
    messages_sent: int = 0


def _param_id(raw) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


class ParamClient:
    """Parameter client for one vehicle on one mavfile `mav`.

    target_system: the sysid expected (None: the first autopilot heard). byte_wise: INT
    encoding (None: from the HEARTBEAT's autopilot). timeout_s: wait for one echo before a
    re-send; retries: re-sends per parameter; link_timeout_s: silence that means the link is lost.
    """

    def __init__(self, mav, *, clock=None, target_system: int | None = None, target_component: int | None = None,
                 byte_wise: bool | None = None, timeout_s: float = 0.5, retries: int = 3,
                 link_timeout_s: float = 3.0, window: int = 16):
        self.mav = mav
        self.clock = clock or WallClock()
        self.target_system = target_system
        self.target_component = target_component
        self.byte_wise = byte_wise
        self.timeout_s = timeout_s
        self.retries = retries
        self.link_timeout_s = link_timeout_s
        self.window = max(1, window)
        self.vehicle: VehicleInfo | None = None
        self.other_systems: set[int] = set()
        self.rtt_s: float | None = None        # measured: list request → first PARAM_VALUE
        self.statustexts: deque[str] = deque(maxlen=50)
        self._last_hb_sent = -1e9

    # ---- discovery -----------------------------------------------------------------------
    def _heartbeat_out(self) -> None:
        """A GCS heartbeat every 0.5 s, so a vehicle behind udpout/tcp learns where we are, and a
        REQUEST_MESSAGE(HEARTBEAT) so a vehicle beating at 1 Hz answers at once (read-only;
        a vehicle that does not support it just refuses it)."""
        now = self.clock.now_s()
        if now - self._last_hb_sent >= 0.5:
            self.mav.mav.heartbeat_send(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, 0)
            # broadcast: a vehicle of another system answers too, so a wrong link is named quickly
            self.mav.mav.command_long_send(0, 0, MAV_CMD_REQUEST_MESSAGE, 0, 0, 0, 0, 0, 0, 0, 0)
            self._last_hb_sent = now

    def wait_vehicle(self, timeout_s: float = 5.0) -> VehicleInfo:
        """Wait for the vehicle's HEARTBEAT; raises LinkLost naming other systems heard, if any."""
        deadline = self.clock.now_s() + timeout_s
        while self.clock.now_s() < deadline:
            self._heartbeat_out()
            msg = self.mav.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1)
            if msg is None or msg.type == MAV_TYPE_GCS or msg.autopilot == MAV_AUTOPILOT_INVALID:
                continue
            sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
            if self.target_system is not None and sysid != self.target_system:
                self.other_systems.add(sysid)
                continue
            if self.target_component is not None and compid != self.target_component:
                continue
            self.vehicle = VehicleInfo(sysid, compid, msg.autopilot, msg.type)
            self.target_system, self.target_component = sysid, compid
            if self.byte_wise is None:
                self.byte_wise = self.vehicle.byte_wise
            return self.vehicle
        heard = f"; heard only system(s) {sorted(self.other_systems)}" if self.other_systems else ""
        raise LinkLost(f"no HEARTBEAT from a vehicle within {timeout_s:g} s{heard}")

    # ---- receiving -----------------------------------------------------------------------
    def _recv_param(self, timeout_s: float):
        """Next PARAM_VALUE from the target, or None after timeout_s. The target's STATUSTEXTs
        on the way are kept in `statustexts` (PX4 says there why it refused a value)."""
        deadline = self.clock.now_s() + timeout_s
        while True:
            left = deadline - self.clock.now_s()
            msg = self.mav.recv_match(type=["PARAM_VALUE", "STATUSTEXT"], blocking=left > 0, timeout=max(left, 0.0))
            if msg is None:
                return None
            if msg.get_srcSystem() == self.target_system and (
                    self.target_component is None or msg.get_srcComponent() == self.target_component):
                if msg.get_type() == "PARAM_VALUE":
                    return msg
                self.statustexts.append(_param_id(msg.text))
            if self.clock.now_s() >= deadline:
                return None

    def said_about(self, name: str) -> str | None:
        """The vehicle's latest STATUSTEXT that names parameter `name`, if any."""
        for text in reversed(self.statustexts):
            if name in text:
                return text
        return None

    def _decode(self, msg) -> RemoteParam | None:
        type_name = PARAM_TYPE_NAMES.get(int(msg.param_type))
        if type_name is None:
            return None
        try:
            value = decode_param_value(msg.param_value, type_name, byte_wise=self.byte_wise is not False)
        except ValueError:
            return None
        return RemoteParam(_param_id(msg.param_id), value, type_name, int(msg.param_index))

    # ---- timing from the measured round trip -------------------------------------------------
    def _note_rtt(self, rtt_s: float) -> None:
        if rtt_s >= 0:
            self.rtt_s = rtt_s if self.rtt_s is None else min(self.rtt_s, rtt_s)

    def _quiet(self, ceiling_s: float) -> float:
        """How long a silent stream means "the rest was lost": a few round trips, ≤ ceiling_s."""
        return ceiling_s if self.rtt_s is None else min(ceiling_s, max(0.05, 3 * self.rtt_s + 0.03))

    def _echo_timeout(self) -> float:
        """Re-send a PARAM_SET after this long without its echo: a few round trips, ≤ timeout_s."""
        return self.timeout_s if self.rtt_s is None else min(self.timeout_s, max(0.08, 4 * self.rtt_s + 0.05))

    # ---- fetch ---------------------------------------------------------------------------
    def fetch_all(self, *, timeout_s: float = 30.0, quiet_s: float = 0.2, rounds: int = 5,
                  progress: Progress | None = None) -> dict[str, RemoteParam]:
        """Every parameter of the vehicle, in index order. Raises LinkLost when the list
        cannot be completed: no answer, or `rounds` re-requests in a row that brought nothing new."""
        if self.vehicle is None:
            self.wait_vehicle()
        ts, tc = self.target_system, self.target_component
        start = self.clock.now_s()
        deadline = start + timeout_s
        by_index: dict[int, RemoteParam] = {}
        count: int | None = None
        list_requests, stalls, got_at_last_request = 0, 0, -1
        last_rx = start
        asked_at = start
        self.mav.mav.param_request_list_send(ts, tc)
        list_requests += 1
        while self.clock.now_s() < deadline:
            msg = self._recv_param(0.05)
            now = self.clock.now_s()
            if msg is not None:
                p = self._decode(msg)
                if p is None:
                    continue
                if count is None:              # the first answer: measures the round trip
                    self._note_rtt(now - asked_at)
                count = int(msg.param_count)
                if 0 <= p.index < count and p.index not in by_index:
                    by_index[p.index] = p
                    last_rx = now
                    if progress:
                        progress(len(by_index), count, p.name)
                if count is not None and len(by_index) >= count:
                    break
                continue
            if now - last_rx < self._quiet(quiet_s):
                continue
            if count is None:                  # nothing yet: ask for the list again
                if list_requests > self.retries:
                    raise LinkLost(f"system {ts} sent no parameters ({list_requests} PARAM_REQUEST_LIST unanswered)")
                self.mav.mav.param_request_list_send(ts, tc)
                list_requests += 1
                asked_at = now
                last_rx = now + 0.3            # ≥ half a second between list requests
                continue
            missing = [i for i in range(count) if i not in by_index]
            stalls = stalls + 1 if len(by_index) == got_at_last_request else 0
            if stalls >= rounds:               # `rounds` re-requests in a row brought nothing new
                raise LinkLost(f"{len(missing)} of {count} parameters of system {ts} never arrived "
                               f"(indices {missing[:10]}{'…' if len(missing) > 10 else ''})")
            for i in missing[:64]:             # a bounded burst, so a slow radio is not flooded
                self.mav.mav.param_request_read_send(ts, tc, b"", i)
            got_at_last_request = len(by_index)
            last_rx = now
        else:
            got = len(by_index)
            raise LinkLost(f"parameter list of system {ts} incomplete after {timeout_s:g} s "
                           f"({got} of {count if count is not None else '?'})")
        return {p.name: p for _, p in sorted(by_index.items())}

    # ---- write ---------------------------------------------------------------------------
    def write(self, items: list[tuple[str, int | float, str]], *, progress: Progress | None = None) -> WriteResult:
        """Write (name, value, type) items, each confirmed by its echo; see the module docstring."""
        if self.vehicle is None:
            self.wait_vehicle()
        ts, tc = self.target_system, self.target_component
        byte_wise = self.byte_wise is not False
        result = WriteResult()
        pending = deque(items)
        outstanding: dict[str, list] = {}      # name → [value, type, wire, sent_at, tries, last_seen]
        total = len(items)
        last_rx = self.clock.now_s()
        echo_s = self._echo_timeout()

        def send(name, slot):
            self.mav.mav.param_set_send(ts, tc, name.encode("ascii"), slot[2], PARAM_TYPE_CODES[slot[1]])
            slot[3] = self.clock.now_s()
            slot[4] += 1
            result.messages_sent += 1

        while pending or outstanding:
            while pending and len(outstanding) < self.window:
                name, value, type_name = pending.popleft()
                wire = encode_param_value(value, type_name, byte_wise=byte_wise)
                outstanding[name] = slot = [value, type_name, wire, 0.0, 0, None]
                send(name, slot)
            msg = self._recv_param(0.02)
            now = self.clock.now_s()
            if msg is not None:
                last_rx = now
                p = self._decode(msg)
                slot = outstanding.get(p.name) if p is not None else None
                if slot is not None:
                    if p.type == slot[1] and values_equal(p.value, slot[0], slot[1]):
                        result.confirmed[p.name] = p.value
                        del outstanding[p.name]
                        if progress:
                            progress(len(result.confirmed) + len(result.failed), total, p.name)
                    else:
                        slot[5] = p.value          # an echo with another value: refused (or stale)
                        if slot[4] > self.retries:
                            said = self.said_about(p.name)
                            result.failed[p.name] = (f"vehicle kept {p.value!r} ({slot[4]} attempts)"
                                                     + (f"; it said: {said}" if said else ""))
                            del outstanding[p.name]
                        elif now - slot[3] > echo_s / 4:
                            send(p.name, slot)
            elif now - last_rx > self.link_timeout_s:
                result.link_lost = True
                break
            for name, slot in list(outstanding.items()):   # checked on every pass, even while echoes flow
                if now - slot[3] > echo_s:
                    if slot[4] > self.retries and last_rx >= slot[3]:
                        # others answered since it was sent: this one is refused or lost for good;
                        # while the vehicle is silent altogether it stays (the link-loss clock runs)
                        seen = f", last echo {slot[5]!r}" if slot[5] is not None else ""
                        result.failed[name] = f"no matching echo after {slot[4]} attempts{seen}"
                        del outstanding[name]
                    else:
                        send(name, slot)
        if result.link_lost:
            for name in outstanding:
                result.failed[name] = "link lost before the echo"
            result.not_sent = [name for name, _, _ in pending]
        return result
