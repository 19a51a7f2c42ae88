"""The supervisor's touchdown tests: by height, and by thrust when the height cannot be trusted.

A mixin of `famdq_link.supervisor.Supervisor` (it reads the supervisor's config, vehicle, ground point,
`hover_scale` and its timers `_touch_since` / `_pressed_since`). Pure: no clock, no I/O.

* `_touchdown`: the estimate within landing.touchdown_height_m of the ground point and slower than
  touchdown_speed_mps vertically, for touchdown_hold_s.
* `_pressed_on_ground`: PX4's land detector's idea — the closed loop's thrust well below what hovering
  takes (the learned hover thrust) while the vehicle does not sink. In free air that thrust would have it
  sinking at ≥ (1 − GROUND_THRUST_FRAC) g, faster than touchdown_speed_mps within GROUND_HOLD_S: so it
  is on something. It catches a height estimate that is off: a mocap offset re-acquired in flight (the
  randomized sweep: 13 cm high, the landing pressed on the floor for seconds and the controller's lateral
  correction tipped the vehicle onto a propeller), a floor higher than the take-off point.
* `_maybe_landed`: the height test alone does not cut the motors (PX4's land detector has the same stages:
  ground contact → maybe landed → landed). Both modules level, the closed loop's last thrust pair ramps to
  zero over landing.touchdown_ramp_s, then disarm. A vehicle still in the air sinks at once: sinking faster
  than REFUTE_SPEED_MPS and REFUTE_DROP_M below where the ramp began means the height estimate is off (a
  mocap offset below jump_m is accepted as motion: the randomized sweep, case 5038 — an 11 cm drop of the
  mocap's z during a landing, the height test fired 8 cm above the floor, the motors were cut and the frame
  fell and tipped over). Then the landing goes on closed-loop from where it is, and for the rest of the
  flight only the thrust test (`_pressed_on_ground`) ends it. A frame pitched on its feet at the cue
  (RAMP_MAX_TILT_DEG) is down: no ramp.
* `_descent_stopped`: the coordinated descent (descent.py) sank at the lost module's Land speed and has stopped near
  the floor: down, whatever the height estimate says (DESCENT_SANK_MPS, DESCENT_STALL_M).
"""

from __future__ import annotations

import math

from famdq_link.supervisor_io import Output

GROUND_THRUST_FRAC = 0.9    # chosen: below this share of the hover thrust and not sinking → on the ground
GROUND_HOLD_S = 0.25        # chosen: in free air, 0.1 g for 0.25 s is ≈ 0.25 m/s — past touchdown_speed_mps
REFUTE_SPEED_MPS = 0.2      # chosen: maybe_landed is refuted by sinking this fast and …
REFUTE_DROP_M = 0.02        # … this far (not a settle of the last cm onto the feet: SITL, a cue 1 cm above the floor
                            # sank 0.12 m/s onto it, a bounce after a hard blind landing 0.13 m/s); in the air ≈ 0.2 s
                            # into a 0.4 s ramp (sweep case 5038: at 0.30 m/s)
# The coordinated descent's touchdown by stopping (`_descent_stopped`): it sank at least DESCENT_SANK_MPS (the lost
# module's Land sinks at MPC_LAND_SPEED ≥ 0.6 m/s until its own feet touch) and then stopped (touchdown_speed_mps, for
# touchdown_hold_s) with the lower rod end within DESCENT_STALL_M of the ground point. That catches a height estimate
# that is off. A mocap offset below estimator.jump_m (0.15 m) is taken as motion. In the randomized sweep (case 8036) a
# jump of 8.5 cm up in the descent left the vehicle on the floor, the estimate still 8.5 cm up. The descent flew on, the
# yaw-damping tilt on (above DESCENT_LEVEL_M by the estimate). It tipped over 1 s later, or it sat in `descent` for the
# rest of the run. Chosen.
DESCENT_SANK_MPS = 0.3
DESCENT_STALL_M = 0.25
RAMP_MAX_TILT_DEG = 6.0     # chosen: a frame pitched more than this at the cue rests on its feet (in the air the closed
                            # loop holds it within ≈ 1.5°): disarm at once — level setpoints ramped on a tilted frame
                            # fight the floor (sweep cases 5035, 8006: 11° at the cue after a hard blind landing, tipped
                            # over with the ramp, down upright without)


def _held_since(since: float | None, holds: bool, t: float) -> float | None:
    """The time a condition has held since: kept while it holds, started at t when it begins, None when not."""
    if not holds:
        return None
    return t if since is None else since


class TouchdownTests:
    """Mixin: `_touchdown(t, inp)`, `_pressed_on_ground(t, inp)`, `_start_maybe_landed(t, inp)`, the
    phase's tick `_maybe_landed(t, inp)` and `_descent_stopped(t, v_z, low_end_m)` (see the module docstring)."""

    _descent_sank = False       # this descent sank at DESCENT_SANK_MPS (set again by Supervisor._start_descent) …
    _stall_since = None         # … and has stopped since (`_descent_stopped`)
    _height_cue_off = False     # the height test proved wrong this flight (sank in maybe_landed): thrust test only
    _settle_pair = (0.0, 0.0)   # the thrust pair maybe_landed ramps down from, N …
    _settle_z = None            # … and the estimate's height then, m

    def _touchdown(self, t, inp) -> bool:
        if self._height_cue_off:
            return False
        ld, s = self.cfg.landing, inp.state
        low = s is not None and inp.fresh and s.p_w[2] < self._ground[2] + ld.touchdown_height_m \
            and abs(s.v_w[2]) < ld.touchdown_speed_mps
        self._touch_since = _held_since(self._touch_since, low, t)
        return low and t - self._touch_since >= ld.touchdown_hold_s

    def _pressed_on_ground(self, t, inp) -> bool:
        s, f = inp.state, inp.last_thrust_n
        low = s is not None and inp.fresh and f is not None and inp.command_finite \
            and abs(float(s.v_w[2])) < self.cfg.landing.touchdown_speed_mps \
            and f[0] + f[1] < GROUND_THRUST_FRAC * self.hover_scale * self.vehicle.weight_n
        self._pressed_since = _held_since(self._pressed_since, low, t)
        return low and t - self._pressed_since >= GROUND_HOLD_S

    def _start_maybe_landed(self, t, inp) -> Output:
        s = inp.state
        cos_tilt = float(s.R_wb[2, 2]) if s is not None else 1.0
        if cos_tilt < math.cos(math.radians(RAMP_MAX_TILT_DEG)):
            return self._to_disarm(t, f"touchdown (the frame pitched {math.degrees(math.acos(max(-1.0, cos_tilt))):.0f}° "
                                      "on its feet: no thrust ramp)")
        f = inp.last_thrust_n
        if f is None or not inp.command_finite:       # (the closed loop's last pair; else the weight, shared)
            f = (0.5 * self.hover_scale * self.vehicle.weight_n,) * 2
        self._settle_pair = (float(f[0]), float(f[1]))
        self._settle_z = float(inp.state.p_w[2]) if inp.state is not None else None
        self._enter(t, "maybe_landed", f"at the ground point by height: thrust to zero over "
                                       f"{self.cfg.landing.touchdown_ramp_s:.2f} s")
        return self._maybe_landed(t, inp)

    def _maybe_landed(self, t, inp) -> Output | None:
        ld, s, tau = self.cfg.landing, inp.state, self._since(t)
        z0 = self._settle_z
        if inp.fresh and s is not None and z0 is not None and float(s.v_w[2]) < -REFUTE_SPEED_MPS \
                and float(s.p_w[2]) < z0 - REFUTE_DROP_M:
            self._height_cue_off = True
            self.counters["touchdown_refuted"] = self.counters.get("touchdown_refuted", 0) + 1
            self._event(t, "warning", "touchdown", f"not on the ground: sinking at {-float(s.v_w[2]):.2f} m/s "
                        f"{tau:.2f} s into the thrust ramp (the height estimate is off); landing on closed-loop, "
                        "touchdown by thrust only")
            self._start_land(t, inp)
            return None                 # the caller flies this tick in `land`
        share = 1.0 - tau / ld.touchdown_ramp_s if ld.touchdown_ramp_s > 0.0 else 0.0
        if share <= 0.0:
            return self._to_disarm(t, "touchdown")
        f1, f2 = self._settle_pair
        return Output(self.phase, control="level", thrust_n=(share * f1, share * f2))

    def _descent_stopped(self, t, v_z: float, low_end_m: float) -> bool:
        """The descent sank (DESCENT_SANK_MPS) and has stopped within DESCENT_STALL_M of the floor for
        touchdown_hold_s: on the floor, whatever the height estimate says."""
        if v_z < -DESCENT_SANK_MPS:
            self._descent_sank = True
        ld = self.cfg.landing
        stopped = self._descent_sank and abs(v_z) < ld.touchdown_speed_mps and low_end_m < DESCENT_STALL_M
        self._stall_since = _held_since(self._stall_since, stopped, t)
        return stopped and t - self._stall_since >= ld.touchdown_hold_s
