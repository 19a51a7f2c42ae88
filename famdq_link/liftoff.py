"""The supervisor's lift-off inputs to the loops: the vertical integrator's ramp, and the EE weight's feed-forward.

1. From the climb's start until the vehicle is airborne, while the climb's reference is more than
   takeoff.liftoff_lag_m above the estimate, the position loop's vertical integrator rises at
   takeoff.liftoff_ramp_mps3.
2. From the climb's start, τ_d1 feeds forward the moment of the EE's weight about the rod (control/
   drive_torque.py), in full until airborne, then handed over to module-1's own attitude integral over
   EE_WEIGHT_HANDOVER_S (the share falls linearly to 0).

A mixin of `famdq_link.supervisor.Supervisor` (it reads the supervisor's config, ground point, phase and
climb, and keeps `_lifted_at`). Pure: no clock, no I/O.

Why 1: the climb is a quintic from rest, so at its start the reference barely moves and the thrust above the
model's weight grows from the position error alone. A vehicle heavier or weaker than the model (a sagging
battery, a payload) then sits light on its feet for a second, rocking on them: found by the randomized
fault sweep (mass +9 %, thrust −8 %, 11 ms links: module-1 rocked on one foot, the frame pitched about the
rod past what module-1 can correct, and it tipped onto a propeller at lift-off; famdq_tools.fault_sweep
seed 5035). PX4 ramps the take-off thrust for the same reason (MPC_TKO_RAMP_T: "if it's too slow the drone
might scratch the ground and tip over"). With the ramp the thrust passes the true weight at a known rate
whatever the model's error (3 m/s³: 10 % of g in ≈ 0.33 s), up to the integrator's limit; once airborne the
integrator keeps the value it reached, which is the model's weight error, and the ordinary loop trims it.

Why 2: the EE's mass centre sits 5 cm ahead of the rod, so its weight pitches the frame about the rod by
0.02 N·m. On the floor the feet carry that; module-1's attitude integral starts empty at every take-off (reset
on disarm, as PX4 resets its rate integrals), so at every lift-off module-1 pitched 14–19° until it caught up, and
the differential tilt that made yawed the rod by 14° (lock-step SITL, nominal hover; fed forward, the first
1.2 s of the climb pitch ≤ 1.5° and yaw ≤ 1.9°). Why hand it over rather than feed it for good: measured —
fed for the whole flight (tracking ticks only), the randomized fault sweep crashed 31 of 80 cases instead of
5: entering a failsafe's level setpoints
(no τ_d1 then) dropped 0.02 N·m on a module whose integral was empty, and the frame pitched 15–20° within
0.3 s (cases 5030, 5032). A lost module-1 link would do the same (the FC drops a stale feed-forward after
FDQ_FF_TMO). Handed over, module-1's integral carries it in steady flight, as before; during the hand-over the
level setpoints carry the same share (famdq_link/flight.py), so a failsafe then changes nothing.

Airborne: the estimate at least liftoff_height_m above the ground point; an event says when.
"""

from __future__ import annotations


# Chosen: 4 integral times of the module FC's attitude integral (0.5 s). Measured, lock-step take-off sweep
# (50 cases): frame tilt median / max 2.7° / 4.1° at 2 s, 2.7° / 4.5° at 4 s, 3.8° / 5.9° at 1 s; at 4 s the
# hand-over still ran when the failsafe tests' faults struck (6 s) and 4 of their level descents tipped over
# at touchdown — at 2 s none do.
EE_WEIGHT_HANDOVER_S = 2.0


class LiftoffInputs:
    """Mixin: `_liftoff_inputs(t, inp)` → this tick's {"liftoff_ramp_mps3", "ee_weight_share"} (Output fields of a
    tracking tick); `_ee_weight_share(t)` alone for the level modes (the hand-over goes on through a failsafe)."""

    _lifted_at = None                       # time the vehicle was judged airborne (None: not yet this take-off)

    def _ee_weight_share(self, t) -> float:
        if self._lifted_at is not None:
            return max(0.0, 1.0 - (t - self._lifted_at) / EE_WEIGHT_HANDOVER_S)
        return 1.0 if self._climb is not None else 0.0

    def _liftoff_inputs(self, t, inp) -> dict:
        ramp = 0.0
        if self._lifted_at is None and self.phase == "takeoff" and self._climb is not None:
            s = inp.state
            if s is not None and inp.fresh and s.p_w[2] - self._ground[2] >= self.cfg.takeoff.liftoff_height_m:
                self._lifted_at = t
                self._event(t, "info", "takeoff", f"airborne {t - self._climb[0]:.2f} s into the climb")
            elif s is not None and inp.fresh and self._ref.p_w[2] - s.p_w[2] > self.cfg.takeoff.liftoff_lag_m:
                # still on the floor with the climb ahead: a vehicle that follows its climb needs no ramp (it
                # would leave the ramp's rise in the integrator: 3 m/s³ × 0.46 s, the median time to lift-off
                # with the ramp from the climb's start over the sweep's plants, is +1.4 m/s²);
                # no fresh height, no ramp either (the mocap failsafe decides)
                ramp = self.cfg.takeoff.liftoff_ramp_mps3
        return {"liftoff_ramp_mps3": ramp, "ee_weight_share": self._ee_weight_share(t)}
