"""The supervisor's way back from a link-loss descent: the lost module heard again is taken back into offboard.

A mixin of `Supervisor` (supervisor.py), split out of it by concept. It uses the supervisor's config, phase
state (`_lost`, `_ground`, `_descent_open_loop`), its `_event`, `_cmds`, `_start_land`, `counters`. Pure: no
clock, no I/O.

Why: a radio that drops out for a second used to commit the vehicle to the coordinated descent all the way
down — the lost module landing itself at MPC_LAND_SPEED (≥ 0.6 m/s in PX4), the rod kept level by the other,
nothing braking the drift — although the link was back while it was still high up (fault sweep case 8029,
with the emulated FC's former open-loop Land: the link back at 0.72 m, touchdown at 1.14 m/s drifting at
0.58 m/s, tipped over). The module's own failsafe put it in AUTO.LAND; PX4 leaves it there until told
otherwise, and accepts OFFBOARD again once setpoints stream (they do: the descent keeps sending the speed
loop's level setpoint to the module that may hear us). Taken back, the closed-loop landing brings the
vehicle down from where it is, at the landing's slower rates, with the position loop braking the drift.

When: a descent started by a link loss (not a module that left offboard or disarmed on its own — that was
its FC's or its pilot's decision), the module heard again (link age under link_loss_s), armed, the mocap
fresh, the estimate more than landing.slow_height_m above the ground (below it the descent is nearly done:
the switch of controllers at the floor is the riskier step), not past the descent's timeout. The request is
repeated every RECLAIM_RETRY_S; the landing starts on its COMMAND_ACK ACCEPTED (PX4 switches the mode before
it answers) or on a heartbeat newer than the first request showing OFFBOARD, whichever comes first — the
heartbeat comes at 1 Hz, a second of descent. Until a heartbeat after the ACK speaks for itself (at most
ACK_TRUST_S), the ACK stands for the module's mode in the supervisor's watch (`_offboard_by_ack`). If the link
goes again, the descent simply goes on — it never stopped.
"""

from __future__ import annotations

import math

RECLAIM_RETRY_S = 0.2      # chosen: how often DO_SET_MODE OFFBOARD is asked again (the first, as the link returns,
                           # may come before the module sees a setpoint stream again: refused; or its ACK is lost)
ACK_TRUST_S = 2.0          # chosen: an ACK stands for the mode until a heartbeat after it, at most this long (1 Hz)


class Reclaim:
    """`_reclaim(t, inp)`: one tick of the link-loss descent's way back (see the module docstring)."""

    _reclaim_ok = False            # this descent may take its lost module back (it began with a link loss)
    _reclaim_asked = -math.inf     # when OFFBOARD was first asked of it (−inf: not yet)
    _reclaim_last = -math.inf      # when it was last asked
    _reclaim_ack = None            # (module, t) of the ACCEPTED that took it back

    def _offboard_by_ack(self, i, m, t) -> bool:
        """Module i counts as in offboard on the reclaim's ACCEPTED until a heartbeat after it (≤ ACK_TRUST_S)."""
        ack = self._reclaim_ack
        return ack is not None and ack[0] == i and m.heartbeat_t_s < ack[1] and t - ack[1] <= ACK_TRUST_S

    def _reclaim(self, t, inp):
        if not self._reclaim_ok or self._descent_open_loop:
            return None
        i, s = self._lost, inp.state
        m = inp.modules[i]
        if m.link_age_s > self.cfg.failsafe.link_loss_s or not m.armed or not inp.fresh or s is None:
            return None
        height = float(s.p_w[2] - self._ground[2])
        asked = self._reclaim_asked
        r = inp.results.get(("offboard", i))            # (the arming's own request is older than `asked`)
        acked = asked > -math.inf and r is not None and r.status in ("accepted", "done") and r.t_start_s >= asked
        if acked or (asked > -math.inf and m.offboard and m.heartbeat_t_s >= asked):
            self._reclaim_ack = (i, t) if acked and not m.offboard else None
            self._reclaim_ok, self._reclaim_asked, self._reclaim_last = False, -math.inf, -math.inf
            self.counters["reclaimed"] = self.counters.get("reclaimed", 0) + 1
            self._event(t, "info", "recovered", f"module{i + 1} back in offboard at {height:.2f} m; "
                                                "closed-loop landing")
            return self._start_land(t, inp)
        if asked == -math.inf and height < self.cfg.landing.slow_height_m:
            return None
        if t - self._reclaim_last >= RECLAIM_RETRY_S:
            if asked == -math.inf:
                self._reclaim_asked = t
                self._event(t, "info", "reclaim", f"module{i + 1} heard again at {height:.2f} m: asking it back "
                                                  "into offboard")
            self._reclaim_last = t
            self._cmds.append(("offboard", i))
        return None
