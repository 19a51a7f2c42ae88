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
"""

from __future__ import annotations

GROUND_THRUST_FRAC = 0.9    # chosen: below this share of the hover thrust and not sinking → on the ground
GROUND_HOLD_S = 0.25        # chosen: in free air, 0.1 g for 0.25 s is ≈ 0.25 m/s — past touchdown_speed_mps


def _held_since(since: float | None, holds: bool, t: float) -> float | None:
    """The time a condition has held since: kept while it holds, started at t when it begins, None when not."""
    if not holds:
        return None
    return t if since is None else since


class TouchdownTests:
    """Mixin: `_touchdown(t, inp)`, `_pressed_on_ground(t, inp)` (see the module docstring)."""

    def _touchdown(self, t, inp) -> bool:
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
