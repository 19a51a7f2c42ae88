"""The emulated module FC's Land descent: PX4's vertical-velocity loop at MPC_LAND_SPEED (issue 3, "PX4 conventions").

Owner: H3. Pure (a small class of its inputs and a seeded generator; no clock, no I/O).

PX4's Land, entered as a failsafe, needs only an altitude estimate ("typically a barometer", PX4 Land mode
docs): it descends at MPC_LAND_SPEED (default 0.7 m/s, at least 0.6) on EKF2's vertical speed, through the
position controller's vertical-velocity PID (MPC_Z_VEL_P_ACC, MPC_Z_VEL_I_ACC: m/s² per m/s and per m)
around the hover thrust — MPC_LAND_CRWL needs a distance sensor, which these modules do not have. Before
this, the emulation flew a constant 0.93 of the hover share, open loop: a heavy or weak plant sank ever
faster, and the coordinated descent that follows the lost module reached the floor at 0.7–1.1 m/s
(fault sweep, session 7: case 8029 at 1.14 m/s).

The hover thrust it flies around (`thrust_in_land`'s hover_n): PX4's position controller takes the hover-thrust estimator's
(MPC_USE_HTE) last valid estimate, else MPC_THR_HOVER — fc_hte.py says when it is valid: on this vehicle, flown
below 1 m over its take-off point, never. The estimate itself (`hover_n`, `learn_hover`) is here the commanded
thrust low-passed over HOVER_TAU_S while the module flies offboard in the air (the vertical
acceleration averages out over seconds), starting from the model's share and kept within HOVER_LIMITS of it:
with only the integral to find the weight, a 15 % heavier point mass overshot to 0.92 m/s (tests/test_fc_land.py).

The vertical speed the FC sees: the module's true vertical speed plus EKF2-grade error (baro + accelerometer):
a first-order Gauss–Markov error (σ VZ_ERROR_MPS, correlation time VZ_ERROR_TAU_S) and white noise
(σ VZ_NOISE_MPS) — chosen, typical of a baro-aided EKF2 indoors.
"""

from __future__ import annotations

import math

import numpy as np

from famdq_link.vehicle import GRAVITY_MPS2

VZ_ERROR_MPS = 0.05        # chosen: σ of EKF2's slow vertical-speed error (baro drift, accelerometer bias)
VZ_ERROR_TAU_S = 2.0       # chosen: its correlation time
VZ_NOISE_MPS = 0.02        # chosen: σ of the white part per sample
HOVER_TAU_S = 2.0          # chosen: the hover-thrust estimate's low-pass time constant
HOVER_LIMITS = (0.7, 1.3)  # chosen: the estimate within these × the model's share
ACCEL_LIMIT_MPS2 = 0.5 * GRAVITY_MPS2   # the loop's upward acceleration demand is kept within g/2 (PX4: MPC_ACC_UP_MAX)
INTEGRAL_LIMIT_MPS2 = 0.3 * GRAVITY_MPS2  # its integral's share of it: a hover thrust 30 % off is still learned
# Downward, PX4 bounds the loop by the thrust, not an acceleration: at least MPC_THR_MIN (`thrust_min_n`), the
# integral within g, integrating stopped at the bound. On the floor the loop still asks to descend, so the thrust
# winds down to MPC_THR_MIN, and the land detector's "maybe landed" (fc_land_detector: 10 % of the way from
# MPC_THR_MIN to hover) can fire: bounded at −g/2, a module's Land never went below half its hover thrust.
INTEGRAL_DOWN_LIMIT_MPS2 = GRAVITY_MPS2


class LandDescent:
    """Thrust (N) of one module in Land: `thrust_in_land(…)` each control step in Land (it resets the integral on
    a new entry), `learn_hover(thrust_n, dt_s)` each step of offboard flight in the air.

    hover_share_n: the module's share of the vehicle's weight in its model (N), the hover estimate's start;
    speed_mps, kp, ki: MPC_LAND_SPEED, MPC_Z_VEL_P_ACC, MPC_Z_VEL_I_ACC (`set_gains`, `set_params`); noise: the
    EKF2-grade error on the vertical speed."""

    def __init__(self, hover_share_n: float, speed_mps: float, kp: float, ki: float, seed: int = 0,
                 noise: bool = True):
        self.hover_share_n = float(hover_share_n)
        self.hover_n = self.hover_share_n          # the hover-thrust estimate
        self.set_gains(speed_mps, kp, ki)
        self.noise = bool(noise)
        self._rng = np.random.default_rng(seed)
        self._err = float(self._rng.normal(0.0, VZ_ERROR_MPS)) if self.noise else 0.0
        self.integral_mps2 = 0.0
        self.thrust_min_n = 0.0                # MPC_THR_MIN in N (module_fc sets it): the loop's floor
        self.v_est_mps = None                  # the last vertical-speed estimate (m/s, up) the loop flew on
        self._t_last_s = -math.inf             # the last step in Land (thrust_in_land)

    def set_gains(self, speed_mps: float, kp: float, ki: float) -> None:
        self.speed_mps, self.kp, self.ki = float(speed_mps), float(kp), float(ki)

    def set_params(self, params) -> None:
        """The gains again from the FC's parameters (after a PARAM_SET)."""
        self.set_gains(params["MPC_LAND_SPEED"], params["MPC_Z_VEL_P_ACC"], params["MPC_Z_VEL_I_ACC"])

    def thrust_in_land(self, now_s: float, landed: bool, v_up_mps, dt_s: float, open_loop_n: float,
                       ground_contact: bool = False, hover_n: float | None = None) -> float:
        """The module's thrust (N) for one control step in Land: idle once landed; MPC_THR_MIN (`thrust_min_n`) in
        ground contact (PX4's position controller then asks for a "high downwards acceleration to make sure there's
        no thrust" and resets its integral); the loop on v_up_mps when the simulator handed one; else open_loop_n
        (PX4 without an altitude estimate). A step more than two steps after the previous one in Land is a new entry
        into it: the integral starts empty (`reset`). hover_n: the hover thrust the loop flies around (N) — PX4's
        position controller takes the last valid estimate, else MPC_THR_HOVER (fc_hte.py); None: the estimate."""
        if not now_s - self._t_last_s <= 2.0 * dt_s + 1e-9:
            self.reset()
        self._t_last_s = now_s
        if hover_n is None:
            hover_n = self.hover_n
        v_est = None
        if v_up_mps is not None and math.isfinite(v_up_mps):     # every step: the land detector reads it too
            self.v_est_mps = v_est = self.estimate(float(v_up_mps), dt_s)
        if landed:
            return 0.0
        if ground_contact:
            self.integral_mps2 = 0.0
            return min(self.thrust_min_n, hover_n)
        if v_est is not None:
            return self._loop_thrust(v_est, dt_s, hover_n)
        return open_loop_n

    def learn_hover(self, thrust_n: float, dt_s: float) -> None:
        """One step of the hover-thrust estimate: the commanded thrust (N) low-passed over HOVER_TAU_S."""
        lo, hi = HOVER_LIMITS
        h = self.hover_n + (thrust_n - self.hover_n) * min(1.0, max(0.0, dt_s) / HOVER_TAU_S)
        self.hover_n = min(hi * self.hover_share_n, max(lo * self.hover_share_n, h))

    def reset(self) -> None:
        """Entering Land: the integral starts empty (PX4 starts the vertical-velocity integral at the mode switch)."""
        self.integral_mps2 = 0.0

    def estimate(self, v_up_mps: float, dt_s: float) -> float:
        """EKF2's vertical speed (m/s, up) from the true one: Gauss–Markov error plus white noise."""
        if self.noise:
            a = math.exp(-max(0.0, dt_s) / VZ_ERROR_TAU_S)
            n1, n2 = self._rng.normal(size=2).tolist()
            self._err = a * self._err + math.sqrt(1.0 - a * a) * VZ_ERROR_MPS * n1
            return v_up_mps + self._err + VZ_NOISE_MPS * n2
        return v_up_mps

    def thrust_n(self, v_up_mps: float, dt_s: float) -> float:
        """The module's thrust (N, ≥ 0) for this step: hover thrust × (g + a)/g, a = P e + I ∫e, e = −speed − v̂."""
        self.v_est_mps = v_est = self.estimate(float(v_up_mps), dt_s)
        return self._loop_thrust(v_est, dt_s, self.hover_n)

    def _loop_thrust(self, v_est: float, dt_s: float, hover_n: float) -> float:
        e = -self.speed_mps - v_est
        a_lo = -GRAVITY_MPS2 * max(0.0, 1.0 - self.thrust_min_n / hover_n) if hover_n > 0.0 else 0.0
        a = self.kp * e + self.integral_mps2
        if a_lo < a < ACCEL_LIMIT_MPS2 or a * e < 0.0:     # anti-windup: no integrating further into the limit
            self.integral_mps2 = min(INTEGRAL_LIMIT_MPS2, max(-INTEGRAL_DOWN_LIMIT_MPS2,
                                                              self.integral_mps2 + self.ki * e * max(0.0, dt_s)))
        a = min(ACCEL_LIMIT_MPS2, max(a_lo, self.kp * e + self.integral_mps2))
        return max(0.0, hover_n * (1.0 + a / GRAVITY_MPS2))
