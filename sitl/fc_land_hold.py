"""The emulated module FC's Land, horizontally: PX4 lands "at the position where the mode was engaged" (issue 3).

Owner: H3. Pure (a small class of its inputs and a seeded generator; no clock, no I/O).

PX4's Land needs a valid local position (PX4 Land mode docs); without one the failsafe flies Descend: level, on
altitude alone. A FAM-DQ module has a local position while its EKF2 fuses the mocap pose the companion forwards
(ODOMETRY, estimator VISION, with EKF2_EV_CTRL bit 0 "horizontal position"), and for EKF2_NOAID_TOUT after the
last fused sample, dead-reckoning on its IMU. A lost link takes the ODOMETRY with it, so a module whose link was
cut starts its Land (COM_OF_LOSS_T later) on dead reckoning, and holds the engage point:
  * PX4's PositionControl: a velocity setpoint MPC_XY_P × (engage point − position), within MPC_XY_VEL_MAX; an
    acceleration MPC_XY_VEL_P_ACC × (setpoint − velocity) + its integral (MPC_XY_VEL_I_ACC) − MPC_XY_VEL_D_ACC ×
    the velocity's derivative, low-passed at MPC_VELD_LP; the thrust tilted by at most MPC_TILTMAX_LND
    (FlightTaskAuto's land), the heading kept (`tilted_attitude`);
  * the estimate is the truth plus the dead reckoning's error: a residual accelerometer bias b (σ ACCEL_BIAS_MPS2
    per horizontal axis, drawn once per FC: it is that IMU's), integrated since the last fused sample:
    δv = b τ, δp = b τ²/2;
  * no vision bit, or EKF2_NOAID_TOUT passed: no local position, `accel` says None and the FC flies level;
  * ground contact (the FC's land detector, fc_land_detector: the thrust low and not moving, in Land): PX4's position
    controller drops its setpoints, so no xy thrust — None too, the integral emptied. Without it, a module whose
    feet are on the floor while the other end still flies goes on tilting to hold its point; module-1's tilt about
    the rod pitches the whole frame. (Until the FC had PX4's land detector, this module ran its own test on |v_z|
    alone for 0.35 s; the detector's, which also needs the thrust low, left the link-cut grids where they were:
    10 of 224 cuts tipped either way.)

Before this, every Land of the emulation flew level (Descend). A lost module then kept the speed it had across the
rod to the floor, and the module the supervisor still flies cannot stop that end. Seen from it, the rod's far end
barely moves under its force (1/M − L²/I_z ≈ −0.5 m/s² per N). So the vehicle touched down sliding at 0.3–0.7 m/s
and tipped over its feet. In the link-cut grid (`python -m famdq_tools.link_cut_grid`) that was 13 of 32 cuts in a
circle and 7 of 128 in a hover; with the hold, 3 and 1 (mean speed across the floor in the circle 0.38 → 0.15 m/s).
"""

from __future__ import annotations

import math

import numpy as np

from famdq_link.vehicle import GRAVITY_MPS2

ACCEL_BIAS_MPS2 = 0.05   # chosen: σ of a MEMS accelerometer's residual bias per axis after EKF2's calibration
EV_HORIZONTAL_POSITION = 1   # EKF2_EV_CTRL bit 0


class LandHold:
    """The horizontal acceleration (m/s², z-up world) of one module's Land (see the module docstring).

    `vision(now_s)` on every fused external-vision sample; `accel(now_s, p_w, v_w, dt_s)` each control step in
    Land with the module's true position and velocity (a step more than two steps after the previous one is a
    new entry: the engage point is taken again and the integral starts empty); `set_params(params)` after a
    PARAM_SET. seed / noise: the dead reckoning's bias."""

    def __init__(self, seed: int = 0, noise: bool = True):
        rng = np.random.default_rng(seed)
        self.bias_mps2 = tuple(rng.normal(0.0, ACCEL_BIAS_MPS2, size=2).tolist()) if noise else (0.0, 0.0)
        self.vision_s = -math.inf          # the last fused external-vision sample
        self.target_xy = None              # the engage point (estimate), m
        self.integral_mps2 = [0.0, 0.0]
        self._t_last_s = -math.inf
        self._v_last = None                # the last velocity estimate, for the D term
        self._v_dot = [0.0, 0.0]           # its low-passed derivative, m/s²
        self.set_gains(0.95, 1.8, 0.4, 0.2, 12.0, 12.0, 5.0, 5.0, EV_HORIZONTAL_POSITION)

    def set_gains(self, xy_p: float, vel_p: float, vel_i: float, vel_d: float, vel_max_mps: float,
                  tilt_max_deg: float, noaid_tout_s: float, veld_lp_hz: float, ev_ctrl: int) -> None:
        self.xy_p, self.vel_p, self.vel_i, self.vel_d = float(xy_p), float(vel_p), float(vel_i), float(vel_d)
        self.vel_max_mps, self.noaid_tout_s, self.veld_lp_hz = float(vel_max_mps), float(noaid_tout_s), float(veld_lp_hz)
        self.accel_max_mps2 = GRAVITY_MPS2 * math.tan(math.radians(min(89.0, max(0.0, float(tilt_max_deg)))))
        self.ev_ctrl = int(ev_ctrl)

    def set_params(self, params) -> None:
        """The gains again from the FC's parameters (PX4 names; EKF2_NOAID_TOUT in µs)."""
        self.set_gains(params["MPC_XY_P"], params["MPC_XY_VEL_P_ACC"], params["MPC_XY_VEL_I_ACC"],
                       params["MPC_XY_VEL_D_ACC"], params["MPC_XY_VEL_MAX"], params["MPC_TILTMAX_LND"],
                       params["EKF2_NOAID_TOUT"] * 1e-6, params["MPC_VELD_LP"], params["EKF2_EV_CTRL"])

    def vision(self, now_s: float) -> None:
        """An external-vision sample was fused at now_s (s)."""
        self.vision_s = float(now_s)

    def valid(self, now_s: float) -> bool:
        """A local position: vision aiding on, and the last sample within EKF2_NOAID_TOUT."""
        return bool(self.ev_ctrl & EV_HORIZONTAL_POSITION) and now_s - self.vision_s <= self.noaid_tout_s

    def estimate(self, now_s: float, p_w, v_w) -> tuple[float, float, float, float]:
        """(x, y, vx, vy) the module's EKF2 reports: the truth plus the dead reckoning's error since the last sample."""
        tau = max(0.0, now_s - self.vision_s)
        bx, by = self.bias_mps2
        h = 0.5 * tau * tau
        return p_w[0] + bx * h, p_w[1] + by * h, v_w[0] + bx * tau, v_w[1] + by * tau

    def accel(self, now_s: float, p_w, v_w, dt_s: float, ground_contact: bool = False):
        """(a_x, a_y) m/s² for this step in Land, within the tilt limit; None without a local position or in ground
        contact (the FC's land detector, fc_land_detector: level, the integral emptied)."""
        if not self.valid(now_s):
            self._t_last_s = -math.inf
            return None
        x, y, vx, vy = self.estimate(now_s, p_w, v_w)
        if not now_s - self._t_last_s <= 2.0 * dt_s + 1e-9:       # a new entry into Land
            self.target_xy = (x, y)
            self.integral_mps2 = [0.0, 0.0]
            self._v_last, self._v_dot = None, [0.0, 0.0]
        self._t_last_s = now_s
        if ground_contact:                                         # PX4: no xy thrust, the integral reset
            self.integral_mps2 = [0.0, 0.0]
            self._v_last = None
            return None
        dt = max(0.0, float(dt_s))
        if self._v_last is not None and dt > 0.0:                 # the D term's derivative, low-passed
            k = min(1.0, 2.0 * math.pi * self.veld_lp_hz * dt)
            self._v_dot = [d + k * ((v - v0) / dt - d) for d, v, v0 in zip(self._v_dot, (vx, vy), self._v_last)]
        self._v_last = (vx, vy)
        tx, ty = self.target_xy
        sx, sy = self.xy_p * (tx - x), self.xy_p * (ty - y)
        n = math.hypot(sx, sy)
        if n > self.vel_max_mps:
            sx, sy = sx * self.vel_max_mps / n, sy * self.vel_max_mps / n
        ex, ey = sx - vx, sy - vy
        ix, iy = self.integral_mps2
        ax = self.vel_p * ex + ix - self.vel_d * self._v_dot[0]
        ay = self.vel_p * ey + iy - self.vel_d * self._v_dot[1]
        amax = self.accel_max_mps2
        n = math.hypot(ax, ay)
        if n < amax or ax * ex + ay * ey < 0.0:     # anti-windup: no integrating further into the tilt limit
            lim = amax
            self.integral_mps2 = [min(lim, max(-lim, ix + self.vel_i * ex * dt)),
                                  min(lim, max(-lim, iy + self.vel_i * ey * dt))]
        if n > amax:
            ax, ay = ax * amax / n, ay * amax / n
        return ax, ay


def tilted_attitude(ax: float, ay: float, cos_yaw: float, sin_yaw: float) -> tuple[list, float]:
    """The attitude (R z-up world ← FLU, nested lists) whose thrust axis gives the horizontal acceleration (ax, ay)
    against gravity, heading kept (PX4's bodyzToAttitude: x_d = normalize(y_C × z_d), y_C = (−sin ψ, cos ψ, 0)),
    and the cosine of its tilt (the collective is divided by it: the vertical thrust stays)."""
    n = math.sqrt(ax * ax + ay * ay + GRAVITY_MPS2 * GRAVITY_MPS2)
    zx, zy, zz = ax / n, ay / n, GRAVITY_MPS2 / n
    cx, cy = -sin_yaw, cos_yaw                             # y_C
    xx, xy, xz = cy * zz, -cx * zz, cx * zy - cy * zx      # y_C × z_d
    m = math.sqrt(xx * xx + xy * xy + xz * xz)
    xx, xy, xz = xx / m, xy / m, xz / m
    yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx   # z_d × x_d
    return [[xx, yx, zx], [xy, yy, zy], [xz, yz, zz]], zz
