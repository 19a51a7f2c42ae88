"""The supervisor's `disarm` phase: confirm both modules disarmed, ask again, force (issue 4, after landing).

A mixin of `Supervisor` (supervisor.py), split out of it by concept (one phase's logic). It uses the
supervisor's config, timers (`_t_disarm0`, `_redisarm`, `t_phase`), `_abort_reason`, and its `_enter`,
`_event`, `_since`, `_cmds`, `counters`. Pure: no clock, no I/O.
"""

from __future__ import annotations

import math

from famdq_link.supervisor_io import Inputs, Output

# A refused disarm is asked again this often: PX4's land detector confirms "maybe landed" about 2/3 LNDMC_TRIG_TIME
# after the thrust is cut and the vehicle is still (0.67 s at the default 1 s), so a 0.5 s cadence lost up to 0.5 s.
REDISARM_S = 0.2


def lost_module_text(i: int, params: dict | None) -> str:
    """What becomes of module i (0/1) left armed with its link lost, from its COM_DISARM_LAND as read in preflight:
    PX4 lands it in its own failsafe (COM_OF_LOSS_T → COM_OBL_RC_ACT), and disarms it after touchdown only when
    COM_DISARM_LAND ≥ 0. The FAM-DQ files set −1 (a docked tool looks landed to PX4's land detector), so such a
    module idles armed on the floor until its link returns or it is powered off: the operator must be told."""
    v = (params or {}).get("COM_DISARM_LAND")
    head = f"module{i + 1}: link lost, disarm not confirmed; "
    if v is None:
        return head + "it relies on its own failsafe (COM_OF_LOSS_T → Land; auto-disarm only if COM_DISARM_LAND ≥ 0)"
    if v >= 0:
        return head + f"its own failsafe lands it and disarms it {v:g} s after touchdown (COM_DISARM_LAND)"
    return head + (f"COM_DISARM_LAND is {v:g}: it lands in its own failsafe but STAYS ARMED at idle until its "
                   "link returns or it is powered off — approach with care")


class DisarmPhase:
    """`_disarming(t, inp) -> Output`: one tick of the disarm phase (done/aborted once confirmed)."""

    disarm_unconfirmed: tuple = ()      # modules (0/1) the phase ended without a confirmed disarm (link lost)
    _lost_wait_told = False             # the wait for a lost module's link was announced

    def _disarming(self, t, inp: Inputs) -> Output:
        # Disarmed only by heartbeats newer than the request: an older one may predate an arm in flight.
        # A module whose link is lost cannot confirm: it is asked again (the forced disarm below, every command
        # timeout) for failsafe.lost_disarm_wait_s more — a link that returns gets it disarmed, where before the
        # flight ended and left it armed at idle on the floor (COM_DISARM_LAND −1) — then left to its own
        # failsafe (COM_OF_LOSS_T → Land, auto-disarm if COM_DISARM_LAND ≥ 0), reported as an error.
        lost = [i for i, m in enumerate(inp.modules) if m.link_age_s > self.cfg.failsafe.link_loss_s]
        timeout = self.cfg.preflight.command_timeout_s
        wait = self.cfg.failsafe.lost_disarm_wait_s if any(inp.modules[i].armed for i in lost) else 0.0
        waited = t - self._t_disarm0 > timeout + wait            # (last heard disarmed: no wait)
        if wait > 0 and not self._lost_wait_told and t - self._t_disarm0 > timeout:
            self._lost_wait_told = True
            self._event(t, "warning", "disarm", " and ".join(f"module{i + 1}" for i in lost) + ": link lost, still "
                        f"armed; its disarm is asked for {wait:.0f} s more in case the link returns")
        if all((not m.armed and m.heartbeat_t_s >= self._t_disarm0) or (i in lost and waited)
               for i, m in enumerate(inp.modules)):
            unconfirmed = [i for i, m in enumerate(inp.modules) if m.armed or m.heartbeat_t_s < self._t_disarm0]
            self.disarm_unconfirmed = tuple(unconfirmed)
            for i in unconfirmed:
                self._event(t, "error", "disarm", lost_module_text(i, inp.modules[i].params))
            if self._abort_reason:
                self._enter(t, "aborted", self._abort_reason)
            elif unconfirmed:
                self._enter(t, "done", " and ".join(f"module{i + 1}" for i in unconfirmed)
                            + " not confirmed disarmed: link lost")
            else:
                self._enter(t, "done", "both disarmed")
            return Output(self.phase)
        for i, m in enumerate(inp.modules):   # a disarm judged done on a stale heartbeat: ask again
            r = inp.results.get(("disarm", i))
            # "refused": PX4 denies a disarm until its land detector says maybe landed ("not landed": the thrust
            # not yet low and still for LNDMC_TRIG_TIME/3, a bounce at touchdown) — ask again rather than force.
            status = getattr(r, "status", "")
            if m.armed and (status == "refused" or (m.heartbeat_t_s >= self._t_disarm0 and status in ("done", "superseded"))) \
                    and t - self._redisarm.get(i, -math.inf) > REDISARM_S:
                self._redisarm[i] = t
                self._cmds.append(("disarm", i))
        if self._since(t) > self.cfg.preflight.command_timeout_s:
            still = [i for i, m in enumerate(inp.modules) if m.armed]
            self.counters["force_disarm"] = self.counters.get("force_disarm", 0) + 1
            self._event(t, "warning", "disarm", "disarm not confirmed by " +
                        " and ".join(f"module{i + 1}" for i in still) + "; forcing")
            self._cmds += [("force_disarm", i) for i in still]
            self.t_phase = t
        return Output(self.phase, control="idle")
