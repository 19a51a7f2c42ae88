"""COMMAND_LONG as a non-blocking state machine: send, retry on a lost ACK, confirm, explain a refusal.

Owner: H7a. Pure: the machine is handed the time and what arrived; it returns what to send. The I/O
(`ModuleLink`) encodes and writes, and feeds it COMMAND_ACKs, STATUSTEXTs and the heartbeat state.

Life of one command (MAVLink command protocol, as PX4 answers it):
  PENDING   — sent; no ACK yet. Resent every `retry_s` with `confirmation` + 1, at most `max_tries` sends.
  ACCEPTED  — ACK MAV_RESULT_ACCEPTED arrived; waiting for a heartbeat newer than the request to show the
              effect (`confirm`). After `confirm_timeout_s` without it the command is sent again (back to
              PENDING) while tries remain. Commands without a `confirm` test finish here as DONE.
  DONE      — confirmed (ACK, then heartbeat). Also reached when every ACK was lost but the heartbeat shows
              the effect anyway (`reason` says so).
  REFUSED   — ACK with DENIED / TEMPORARILY_REJECTED / UNSUPPORTED / FAILED / CANCELLED; `reason` holds the
              result's name and the STATUSTEXT(s) the vehicle sent with it.
  TIMEOUT   — no ACK after `max_tries` sends (and no heartbeat confirmation), or accepted but never confirmed.
  SUPERSEDED — a newer request for the same command replaced it.
MAV_RESULT_IN_PROGRESS keeps the command alive and restarts its retry timer (the vehicle is working on it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

# MAV_RESULT values (common.xml), named here so this module needs no pymavlink import.
MAV_RESULT_NAMES = {
    0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
    5: "IN_PROGRESS", 6: "CANCELLED", 7: "COMMAND_LONG_ONLY", 8: "COMMAND_INT_ONLY", 9: "UNSUPPORTED_MAV_FRAME",
}
MAV_RESULT_ACCEPTED, MAV_RESULT_IN_PROGRESS = 0, 5

PENDING, ACCEPTED, DONE, REFUSED, TIMEOUT, SUPERSEDED = (
    "pending", "accepted", "done", "refused", "timeout", "superseded")
FINAL_STATES = (DONE, REFUSED, TIMEOUT, SUPERSEDED)

LATE_TEXT_S = 0.3   # chosen: a STATUSTEXT this soon after a refusal still explains it (PX4 may send it after the ACK)


@dataclass
class CommandResult:
    """The visible state of one command; `ok` is True only once DONE."""
    name: str                          # e.g. "arm", "offboard"
    command: int                       # MAV_CMD id
    status: str = PENDING
    tries: int = 0                     # COMMAND_LONG frames sent
    ack_result: int | None = None      # last MAV_RESULT received
    reason: str = ""                   # why it was refused / timed out / how it was confirmed
    statustexts: list[str] = field(default_factory=list)
    t_start_s: float = math.nan
    t_done_s: float = math.nan

    @property
    def done(self) -> bool:
        return self.status in FINAL_STATES

    @property
    def ok(self) -> bool:
        return self.status == DONE

    @property
    def ack_name(self) -> str:
        return "" if self.ack_result is None else MAV_RESULT_NAMES.get(self.ack_result, f"RESULT_{self.ack_result}")


@dataclass
class CommandSpec:
    """What to send and how to judge it."""
    name: str
    command: int
    params: tuple[float, float, float, float, float, float, float]
    confirm: Callable[[], bool] | None = None   # heartbeat-based confirmation, e.g. lambda: link.armed
    max_tries: int = 3                          # chosen: brief's "3 tries, 0.5 s apart"
    retry_s: float = 0.5
    confirm_timeout_s: float = 1.5              # chosen: one heartbeat period at PX4's 1 Hz plus margin


class PendingCommand:
    """One command's state machine. `due(t_s)` tells when to (re)send; the rest are event handlers."""

    def __init__(self, spec: CommandSpec, t_s: float):
        self.spec = spec
        self.result = CommandResult(spec.name, spec.command, t_start_s=t_s)
        self._next_send_s = t_s
        self._accepted_s = math.nan

    def due(self, t_s: float) -> int | None:
        """If a COMMAND_LONG must go out now, returns its `confirmation` number (0 first); else None.

        Also advances timeouts, so call it every tick. The heartbeat test counts only after the first
        send (the caller's `confirm` must itself ignore heartbeats older than the request)."""
        r = self.result
        if r.done:
            return None
        if self.spec.confirm is not None and r.tries >= 1 and self.spec.confirm():
            self._finish(t_s, DONE, "confirmed by heartbeat" if r.status == ACCEPTED
                         else "confirmed by heartbeat (no ACK received)")
            return None
        if r.status == ACCEPTED:
            if t_s - self._accepted_s < self.spec.confirm_timeout_s:
                return None
            if r.tries >= self.spec.max_tries:
                self._finish(t_s, TIMEOUT, f"ACK ACCEPTED but the heartbeat did not confirm within "
                                          f"{self.spec.confirm_timeout_s:g} s, {r.tries} tries")
                return None
            # Accepted but not in effect: the ACK may have answered an older command with the same id
            # (MAVLink ACKs carry only the command id). Sending again is harmless: these are idempotent.
            r.status = PENDING
            self._next_send_s = t_s
        if t_s < self._next_send_s:
            return None
        if r.tries >= self.spec.max_tries:
            self._finish(t_s, TIMEOUT, f"no COMMAND_ACK after {r.tries} tries "
                                      f"{self.spec.retry_s:g} s apart")
            return None
        confirmation = r.tries
        r.tries += 1
        self._next_send_s = t_s + self.spec.retry_s
        return confirmation

    def on_ack(self, t_s: float, result: int) -> None:
        r = self.result
        if r.done:
            return
        r.ack_result = int(result)
        if result == MAV_RESULT_IN_PROGRESS:
            self._next_send_s = t_s + self.spec.retry_s
            return
        if result == MAV_RESULT_ACCEPTED:
            if self.spec.confirm is None or self.spec.confirm():
                self._finish(t_s, DONE, "ACK ACCEPTED" + ("" if self.spec.confirm is None else ", heartbeat agrees"))
            else:
                r.status = ACCEPTED
                self._accepted_s = t_s
            return
        self._finish(t_s, REFUSED, r.ack_name)
        self._update_refusal_reason()

    def on_statustext(self, t_s: float, text: str) -> None:
        """Keep texts that arrive while the command is open (or just after a refusal) as its explanation."""
        r = self.result
        if not r.done or (r.status == REFUSED and t_s - r.t_done_s <= LATE_TEXT_S):
            r.statustexts.append(text)
            if r.status == REFUSED:
                self._update_refusal_reason()

    def supersede(self, t_s: float) -> None:
        if not self.result.done:
            self._finish(t_s, SUPERSEDED, "replaced by a newer request")

    def _finish(self, t_s: float, status: str, reason: str) -> None:
        self.result.status = status
        self.result.reason = reason
        self.result.t_done_s = t_s

    def _update_refusal_reason(self) -> None:
        r = self.result
        r.reason = r.ack_name + (": " + "; ".join(r.statustexts) if r.statustexts else "")
