"""Thrust-loss detectors of the supervisor: cannot lift off, cannot hold altitude (issue 4 failsafes).

A mixin of `Supervisor` (supervisor.py): pure functions of the last reference (`self._ref`), the
estimate, the ground point and the phase, with their own timers. The supervisor turns a True into the
`saturation` failsafe (disarm in place / level descent).
"""

from __future__ import annotations

import math

# "Cannot hold altitude" (saturation failsafe): the estimate ALT_LOSS_M below the reference and sinking
# ALT_LOSS_MPS faster than it, for ALT_LOSS_S. Chosen: the outer loop caps the climb acceleration, so a
# thrust loss never saturates the allocation — it falls instead (SITL, rotors at 60 %: the floor in
# 0.6 s from 0.5 m); nominal tracking stays within a few cm and cm/s of the reference.
ALT_LOSS_M, ALT_LOSS_MPS, ALT_LOSS_S = 0.05, 0.3, 0.05
# "Cannot hold the roll": the rod's roll (about x_b) ROLL_LOSS_RAD off the reference's for ROLL_LOSS_S. Chosen:
# tracking keeps it within 0.7° (attitude mission, SITL); one module's thrust lost (module-2 × 0.6) rolled
# the rod at up to 70°/s — past 6° in 0.25 s, 14° by the time it was 5 cm low ("cannot hold altitude").
# 4°, not 6°: 20 ms earlier, the rod's roll rate then ≈ 50 instead of 70°/s (module-2 × 0.5: level at the
# floor instead of −14°, SITL).
ROLL_LOSS_RAD, ROLL_LOSS_S = math.radians(4.0), 0.03
# A module silent this long (5 of its 50 Hz attitude telemetry messages) may be a link going: a thrust-loss
# judgment then starts the link-loss descent instead. Chosen: a module-2 link cut in the hand-over to tracking
# rolled the rod 6° in 0.27 s; "cannot hold the roll" flew a descent on both modules, one of which could not
# hear it: it sank at 1.5 m/s and tipped (SITL); waiting for link_loss_s let the rod roll to 42°.
LINK_QUIET_S = 0.1
LIFTOFF_M, LIFTOFF_S = 0.1, 0.2   # chosen: the reference this far above a vehicle still on the ground (within
                                  # touchdown_height_m), this long → cannot lift off (a normal climb lags ≈ 5 cm)


class ThrustWatch:
    """`_cannot_lift_off(t, state)`, `_altitude_lost(t, state)` and `_roll_lost(t, state)`, each True once its
    condition held long enough."""

    def _cannot_lift_off(self, t, s) -> bool:
        """True once the last reference has been LIFTOFF_M above the estimate s (m, z up) while s stays
        within touchdown_height_m of the ground point, for LIFTOFF_S (s): too heavy, or too little thrust, to
        leave the ground — pushing on would tip it over on its feet (SITL, mass × 1.9: over at 6 s)."""
        ref = self._ref
        on_ground = s.p_w[2] < self._ground[2] + self.cfg.landing.touchdown_height_m if self._ground is not None else False
        if ref is None or not on_ground or self.phase not in ("takeoff", "transfer", "track", "hold") \
                or ref.p_w[2] - s.p_w[2] <= LIFTOFF_M:
            self._liftoff_since = None
            return False
        self._liftoff_since = t if getattr(self, "_liftoff_since", None) is None else self._liftoff_since
        return t - self._liftoff_since >= LIFTOFF_S

    def _altitude_lost(self, t, s) -> bool:
        """True once the estimate s has been ALT_LOSS_M below the last reference (m, z up) and sinking
        ALT_LOSS_MPS faster than it (m/s) for ALT_LOSS_S (s): the thrust cannot hold the weight."""
        ref = self._ref
        if ref is None or self.phase not in ("transfer", "track", "hold"):   # not the climb: it lags the spool-up
            self._alt_loss_since = None
            return False
        if ref.p_w[2] - s.p_w[2] > ALT_LOSS_M and ref.v_w[2] - s.v_w[2] > ALT_LOSS_MPS:
            self._alt_loss_since = t if self._alt_loss_since is None else self._alt_loss_since
            return t - self._alt_loss_since >= ALT_LOSS_S
        self._alt_loss_since = None
        return False

    @staticmethod
    def _quiet_module(inp):
        """The module (0/1) silent the longest, if more than LINK_QUIET_S (s); else None."""
        i = max((0, 1), key=lambda k: inp.modules[k].link_age_s)
        return i if inp.modules[i].link_age_s > LINK_QUIET_S else None

    def _quiet_link_descent(self, t, inp, s, what: str):
        """The roll or the altitude (`what`) lost while a module is quiet: its link is going — it flies its last
        setpoint (until COM_OF_LOSS_T) deaf to the loop, so the loop cannot hold the rod. Not a thrust loss (that
        descent would fly the quiet module): the link-loss descent at once, the other module keeping the rod level."""
        i = self._quiet_module(inp)
        lost = (f"the rod {math.degrees(self.roll_error_rad(s)):.1f}° off its roll" if what == "roll" else
                f"{self._ref.p_w[2] - s.p_w[2]:.2f} m below the reference")
        self._failsafe(t, "link_loss", f"module{i + 1} silent for {inp.modules[i].link_age_s:.2f} s and {lost}: its "
                                       "link is going; coordinated level descent, module relies on COM_OF_LOSS_T → Land")
        return self._start_descent(t, inp, lost=i, reclaim=True)

    def roll_error_rad(self, s) -> float:
        """The rod's roll (asin of y_b's z component, rad; > 0: module-2's end higher) of the estimate s less
        the last reference's (the EE's y axis is the rod's: R_we e2 = R_wb e2)."""
        ref = self._ref
        roll = math.asin(max(-1.0, min(1.0, float(s.R_wb[2, 1]))))
        return roll - math.asin(max(-1.0, min(1.0, float(ref.R_we[2, 1]))))

    def _roll_lost(self, t, s) -> bool:
        """True once the rod's roll has been ROLL_LOSS_RAD off the reference's for ROLL_LOSS_S (s): a module's
        thrust short of what the closed loop asks (a rotor or battery gone) — it rolls long before the
        vehicle sinks, and the closed loop rolled on to 41° (SITL, module-2 × 0.6)."""
        if self._ref is None or self.phase not in ("transfer", "track", "hold"):
            self._roll_loss_since = None
            return False
        if abs(self.roll_error_rad(s)) > ROLL_LOSS_RAD:
            since = getattr(self, "_roll_loss_since", None)
            self._roll_loss_since = t if since is None else since
            return t - self._roll_loss_since >= ROLL_LOSS_S
        self._roll_loss_since = None
        return False
