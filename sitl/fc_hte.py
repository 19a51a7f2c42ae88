"""The emulated module FC's hover-thrust estimate: when PX4 trusts it (issue 3, "PX4 conventions").

Owner: H3. Pure (no clock, no I/O).

PX4's mc_hover_thrust_estimator learns the hover throttle in flight; the estimate's value here is the FC's
`LandDescent.learn_hover` (fc_land.py). What this part adds is PX4's rule for *when* the estimate counts
(MulticopterHoverThrustEstimator::Run): it runs only armed and "in air" — in air once the height above the ground
(the local position's dist_bottom) has exceeded 1 m since the land detector last said landed; it is valid after its
condition has held for 2 s (a hysteresis; the filter's own variance test is taken as met once it runs) — in any
mode in v1.14, which the FCs report (PX4 pull requests 16404: "only start to run once truly in air"; 19633). Disarmed,
it starts again. Its users keep the last valid value (the land detector's hover throttle, the position controller's
hover thrust); before any, they use MPC_THR_HOVER. The land detector also reads whether it is valid now: its
ground-contact bound is 60 % of the way from MPC_THR_MIN to hover with a valid estimate, 30 % without.

So a module that never climbs 1 m above where it took off — every flight of this vehicle so far, 0.5 m and 1 m
over the floor — never has a valid estimate: PX4 then flies Land around MPC_THR_HOVER and judges ground contact at
30 %, which is why the module files set MPC_THR_HOVER to the hover throttle measured in the SITL
(firmware_params/README.md).

dist_bottom without a distance sensor: EKF2's terrain estimate stays where it started, on the floor, so it is the
height above the ground point; here, the height of the module's vision (ODOMETRY) position above where it was last
seen landed.
"""

from __future__ import annotations

IN_AIR_DIST_BOTTOM_M = 1.0     # PX4: "in air" once dist_bottom > 1 m (not landed)
VALID_HYSTERESIS_S = 2.0       # PX4: _valid_hysteresis, false → true after 2 s


class HoverThrustValidity:
    """`update(now_s, armed, landed, height_m)` at the land detector's rate; read `valid` (now) and
    `last_valid_throttle` (the last valid estimate, None before the first). height_m: the vision height (m, up) or
    None when the module has none."""

    def __init__(self):
        self.in_air = False
        self.valid = False
        self.last_valid_throttle: float | None = None
        self._ground_m: float | None = None
        self._running_since_s: float | None = None

    def update(self, now_s: float, armed: bool, landed: bool, height_m: float | None,
               estimate_throttle: float) -> None:
        if landed:
            self.in_air = False
            if height_m is not None:
                self._ground_m = height_m          # EKF2's terrain: the floor it stands on
        elif height_m is not None and self._ground_m is not None \
                and height_m - self._ground_m > IN_AIR_DIST_BOTTOM_M:
            self.in_air = True
        running = armed and self.in_air
        if not running:
            self._running_since_s = None
            self.valid = False
        else:
            if self._running_since_s is None:
                self._running_since_s = now_s
            self.valid = now_s - self._running_since_s >= VALID_HYSTERESIS_S - 1e-9
        if self.valid:
            self.last_valid_throttle = float(estimate_throttle)

    def hover_throttle(self, thr_hover_param: float, use_hte: bool) -> float:
        """The hover throttle PX4's land detector and position controller use: the last valid estimate (MPC_USE_HTE
        = 1), else MPC_THR_HOVER."""
        if use_hte and self.last_valid_throttle is not None:
            return self.last_valid_throttle
        return float(thr_hover_param)
