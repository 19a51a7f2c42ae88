"""The emulated module FC's land detector: PX4's multicopter land detector, per module (issue 3, "PX4 conventions").

Owner: H3. Pure (a small class of its inputs; no clock, no I/O).

Before this, both FCs were told "landed" by the simulator the instant any foot touched the floor: one foot of a
tilted touchdown idled the other module's Land too. A PX4 module knows nothing of feet. Its land detector
(MulticopterLandDetector) judges from its own thrust demand and estimates, in three stages, each of which has to
hold for LNDMC_TRIG_TIME / 3 and is left at once when its conditions fail:

1. **ground contact**: the thrust demand is low — at most MPC_THR_MIN + k (hover − MPC_THR_MIN), k = 0.6 while
   the hover-thrust estimate is valid (fc_hte.py; latched through a commanded descent), 0.3 otherwise — the
   vertical speed estimate is within LNDMC_Z_VEL_MAX (× 2.5 once maybe landed), the horizontal one (when a local position exists)
   within LNDMC_XY_VEL_MAX; in a climb-rate mode a descent must be commanded (until maybe landed);
2. **maybe landed**: ground contact, the thrust demand at its minimum — MPC_THR_MIN + 0.1 (hover − MPC_THR_MIN)
   in a climb-rate mode, MPC_MANTHR_MIN + 0.01 otherwise (offboard attitude) — and no roll/pitch rotation above
   LNDMC_ROT_MAX (× 2.5 once maybe landed). Without a vertical speed estimate: the minimum thrust for 8 s instead;
3. **landed**: maybe landed, held.

Disarmed, all three are true. PX4 lets a disarm through when landed or maybe landed, idles Land at maybe landed
(mc_pos_control's limit_thrust_during_landing), and freezes the rate integrals while (maybe) landed — module_fc.

Inputs per update (PX4 runs it at 50 Hz, UPDATE_PERIOD_S): the collective thrust demand normalised to [0, 1]
(four rotors at full), the hover throttle (the last valid hover-thrust estimate, else MPC_THR_HOVER: fc_hte.py) and
whether the estimate is valid now, the vertical speed estimate (None: the FC has none this step — the detector then
sees vertical movement, as PX4 without a local position), the horizontal speed (None: no local position), the gyro's roll/pitch rate.
Not emulated: the free-fall check (no accelerometer in the emulation) and the distance-sensor stages.
"""

from __future__ import annotations

import math

UPDATE_PERIOD_S = 0.02          # PX4's land_detector runs at 50 Hz
WIDEN_WHEN_MAYBE_LANDED = 2.5   # PX4: thresholds × 2.5 while maybe landed, against a false "in air" on spool-up
NO_VZ_MIN_THRUST_S = 8.0        # PX4: maybe landed without a vertical speed estimate after 8 s at minimum thrust
DEFAULTS = {"LNDMC_TRIG_TIME": 1.0, "LNDMC_Z_VEL_MAX": 0.25, "LNDMC_XY_VEL_MAX": 1.5, "LNDMC_ROT_MAX": 20.0,
            "MPC_THR_MIN": 0.12, "MPC_MANTHR_MIN": 0.08,
            "MPC_LAND_SPEED": 0.7}


class Hysteresis:
    """PX4's systemlib::Hysteresis with a delay only from false to true: the state turns true once the input has
    been true for delay_s, and false at the first false input."""

    def __init__(self, state: bool = True, delay_s: float = 0.0):
        self.state = bool(state)
        self.delay_s = float(delay_s)
        self._true_since_s: float | None = 0.0 if state else None

    def update(self, value: bool, now_s: float) -> None:
        if not value:
            self.state, self._true_since_s = False, None
            return
        if self._true_since_s is None:
            self._true_since_s = now_s
        if not self.state and now_s - self._true_since_s >= self.delay_s - 1e-9:
            self.state = True


class LandDetector:
    """One module's land detector. `update(...)` every UPDATE_PERIOD_S (a call sooner does nothing); read
    `ground_contact`, `maybe_landed`, `landed`. `set_params(params)` after a parameter change."""

    def __init__(self, params=None):
        self._gc, self._maybe, self._landed = Hysteresis(), Hysteresis(), Hysteresis()
        self._min_thrust_8s = Hysteresis(False, NO_VZ_MIN_THRUST_S)
        self._t_last_s = -math.inf
        self._hte_valid = self._in_descend = False
        self.set_params(params or DEFAULTS)

    def set_params(self, params) -> None:
        def g(name: str) -> float:                       # a parameter the FC's store lacks: PX4's default
            return float(params.get(name, DEFAULTS[name]))
        self.trig_time_s = max(0.0, g("LNDMC_TRIG_TIME"))
        for h in (self._gc, self._maybe, self._landed):
            h.delay_s = self.trig_time_s / 3.0
        land_speed = g("MPC_LAND_SPEED")
        # PX4 caps LNDMC_Z_VEL_MAX at MPC_LAND_SPEED / 1.2 (it reports and rewrites the parameter)
        self.z_vel_max_mps = min(g("LNDMC_Z_VEL_MAX"), land_speed / 1.2)
        self.xy_vel_max_mps = g("LNDMC_XY_VEL_MAX")
        self.rot_max_rad_s = math.radians(g("LNDMC_ROT_MAX"))
        self.thr_min, self.manthr_min = g("MPC_THR_MIN"), g("MPC_MANTHR_MIN")

    # ---- the stages -------------------------------------------------------------------------
    @property
    def ground_contact(self) -> bool:
        return self._gc.state

    @property
    def maybe_landed(self) -> bool:
        return self._maybe.state

    @property
    def landed(self) -> bool:
        return self._landed.state

    def due(self, now_s: float) -> bool:
        """An update at now_s would run (UPDATE_PERIOD_S since the last)."""
        return now_s - self._t_last_s >= UPDATE_PERIOD_S - 1e-9

    def low_throttle(self, hover_throttle: float, hte_valid: bool) -> float:
        """The ground-contact bound on the thrust demand (normalised)."""
        k = 0.6 if hte_valid else 0.3                 # PX4: relaxed to 60 % with a valid hover-thrust estimate
        return self.thr_min + (hover_throttle - self.thr_min) * k

    def min_throttle(self, hover_throttle: float, climb_rate_control: bool) -> float:
        """The maybe-landed bound on the thrust demand (normalised)."""
        if climb_rate_control:
            return self.thr_min + (hover_throttle - self.thr_min) * 0.1
        return self.manthr_min + 0.01

    def update(self, now_s: float, armed: bool, throttle: float, hover_throttle: float, hte_valid: bool,
               climb_rate_control: bool, descending: bool, v_up_mps: float | None, v_xy_mps: float | None,
               rate_xy_rad_s: float) -> None:
        """One step at now_s (s). throttle: thrust demand ∈ [0, 1]; hover_throttle: the hover throttle to judge by
        (normalised; fc_hte's); hte_valid: the hover-thrust estimate is valid now; climb_rate_control: the mode
        controls the climb rate (Land, Hold); descending: it commands a descent faster than 1.1 LNDMC_Z_VEL_MAX; v_up_mps: vertical speed estimate (None: none); v_xy_mps:
        horizontal speed (None: no local position); rate_xy_rad_s: |(ω_x, ω_y)| of the gyro."""
        if not self.due(now_s):
            return
        self._t_last_s = now_s
        hover = hover_throttle
        if not self._in_descend or hte_valid:       # PX4: a validity lost during a descent is not taken up
            self._hte_valid = hte_valid
        self._in_descend = climb_rate_control and descending
        landed_now, maybe_now = self._landed.state, self._maybe.state   # PX4 widens on maybe landed
        # every stage reads the others' previous states, then all update (PX4's LandDetector::Run)
        if not armed:
            gc = maybe = landed = True
            self._min_thrust_8s.update(True, now_s)
        else:
            v_thr = self.z_vel_max_mps * (WIDEN_WHEN_MAYBE_LANDED if maybe_now else 1.0)
            vertical_movement = v_up_mps is None or not abs(v_up_mps) < v_thr
            horizontal_movement = v_xy_mps is not None and v_xy_mps > self.xy_vel_max_mps
            gc = throttle <= self.low_throttle(hover, self._hte_valid)
            if climb_rate_control and not self._maybe.state and not landed_now:
                gc = gc and descending             # ground contact needs a commanded descent until maybe landed
            gc = gc and not horizontal_movement and not vertical_movement
            min_thrust = throttle <= self.min_throttle(hover, climb_rate_control)
            self._min_thrust_8s.update(min_thrust, now_s)
            r_thr = self.rot_max_rad_s * (WIDEN_WHEN_MAYBE_LANDED if maybe_now else 1.0)
            still = min_thrust and not rate_xy_rad_s > r_thr
            maybe = still and (self._gc.state if v_up_mps is not None else self._min_thrust_8s.state)
            landed = self._maybe.state
        self._gc.update(gc, now_s)
        self._maybe.update(maybe, now_s)
        self._landed.update(landed, now_s)
