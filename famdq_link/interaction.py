"""Interaction missions: the paper's static-torque ramp and screw driving (MODEL.md experiments; H11).

Both start *attached* (`docked = True`): the EE tool tip is held by a torque-sensor dock or is on a
screw head. The supervisor (famdq_link/supervisor.py) does not take off or land: it anchors the mission
at the pose it measures before arming (`anchor(p_w, R_we, vehicle)`), arms, then tracks
`reference(t_s)` in its `interact` phase (t_s = 0 at arming) and disarms in place after `duration_s`.
Every reference holds (or moves from) the anchored pose and carries the interaction wrench as the
controller's feed-forward (`Reference.f_ff_e`, `tau_ff_e`, in F_e at O_b; paper eq. fmtaum):

  * support: the position loop always asks for M g (gravity compensation, paper §IV-A); the feed-forward
    f_ff_e = R_we0ᵀ (V(t) − M g) e3 makes the total vertical thrust V(t), ramped from 0 (motors at idle,
    the fixture carries the vehicle) to the support value and back to 0 before the disarm (a module
    disarms only with its thrust at idle).

torque_ramp — the static-torque rig (paper: 1.019 N·m max, 2.28 N·m/kg):
    kind = "torque_ramp"
    support_s = 2.0          # V: 0 → vertical_thrust_n (smooth), s
    settle_s = 1.0           # rest before the ramp, s
    ramp_s = 10.0            # τx^e: 0 → peak_torque_nm, linear, s
    peak_torque_nm = 1.3     # beyond the attainable bound L (f_max − f_min): the allocation saturates
    peak_hold_s = 1.0        # s
    release_s = 2.0          # τx and V back to 0 (smooth), s
    direction = -1           # sign of τx^e (−1: module-1 at f_max; +1: module-2)
    servo_deg = 0            # servo angle θ1 held while docked (the dock: frame level, EE in line), deg
    vertical_thrust_n = 0    # V while ramping, N; 0 = f_max + low_vertical_n: the allocation then saturates
                             # with the high module at f_max and the low one's vertical thrust at low_vertical_n
    side_force_n = 0.3       # thrust along x_e (the tool axis, into the dock) given to the low module only:
                             # f_x^e = c, τz^e = direction·c·L (t_low,x = c, t_high,x = 0). τx is unchanged, but the
                             # low module's attitude stays well defined (a thrust vector of f_min alone turns by tens
                             # of degrees with ±0.05 N of feedback noise, and its rotors, at idle, cannot hold it:
                             # they spin up; the lost torque was ≈ 0.03–0.07 N·m, measured); the dock carries c.
    low_vertical_n = 0.03    # vertical thrust left to the low module, N. With the side force its thrust
                             # |(c, t_z)| stays above f_min while t_z goes below it (the module tilted ≈ 84° toward
                             # the dock, inside the C-frame's ±90°), so τ can pass L (f_max − f_min); without a side
                             # force it is raised to f_min (the vehicle file's attainable_torque_x_nm bound).
  With V = f_max + t_low the allocation (t_1z = (V − τ/L)/2, t_2z = (V + τ/L)/2) saturates both modules at
  the same torque, τ = L (f_max − t_low); the dock carries M g − V.

screw_drive — an M8 screw on the bit, tool pointing down (x_e = −z_w), workpiece below:
    kind = "screw_drive"
    push_n = 1.5             # axial force into the work along x_e, N (the thread catches at ≥ 1 N)
    support_s = 2.0          # support 0 → M g and the push 0 → push_n (smooth; thrust M g − push_n), s
    settle_s = 0.5           # s
    turn_rate_rad_s = 2.5    # rate about x_e while driving, rad/s (tightening: positive about x_e)
    spin_up_s = 1.5          # rate ramp in and out, s
    pitch_m = 0.00125        # thread pitch, m per turn (ISO M8 coarse)
    depth_m = 0.024          # how far to drive, m (M8×24: the screw's length)
    overturn_turns = 0.25    # the reference turns this much beyond full depth so the head seats, turns
    torque_ff_nm = [0.06, 0.36]   # expected running torque at depth 0 and depth_m (feed-forward), N·m
    hold_s = 1.0             # rest after the turning, s
    release_s = 1.5          # push, torque and V back to 0, s
    module2_torque_share = 1.0   # share of the feed-forward torque made by module-2's tilt (0.5: even)
    servo_deg = -90          # servo angle θ1 held (tool down with the frame level), deg
    initial_load = 0.3       # support and push start at this fraction at arming (a step): near zero thrust the
                             # allocation's module directions follow feedback noise, and with only the thread's
                             # friction (≈ 0.05 N·m) holding the yaw, the vehicle spun 90° and unscrewed (measured)
  The reference turns the EE about x_e by α(t) (R_we = R_we0 R_x(α)), follows the screw down by
  d = pitch·α/2π (≤ depth_m) along x_e, feeds forward ω = α̇ x_e and τx^e = torque_ff(d). With the tool
  down, τx^e comes from the modules' horizontal thrust (t_iz, the z_e = horizontal axis): τx^e = L(t_2z − t_1z).
  Module-1 tilts only with the frame, i.e. with the servo, whose range stops it near 120° (θ1 = −90° − tilt),
  so a lateral feed-forward f_z^e = (2s − 1) τ_ff / L moves the torque to module-2 (s = module2_torque_share:
  t_1z = (s − 1) τ_ff/L, t_2z = s τ_ff/L); the screw's joints carry that side load.

Bad tables raise ConfigError (file, key, line, reason) through famdq_link.config.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from famdq_link import trajectories as tj
from famdq_link.config import param
from famdq_link.control.reference import Reference
from famdq_link.control.linalg3 import twist_y
from famdq_link.frames import rot_x, rot_y
from famdq_link.vehicle import GRAVITY_MPS2

__all__ = ["TorqueRampSpec", "ScrewDriveSpec", "InteractionMission", "SPECS", "BUILDERS", "smoothstep"]

_E1, _E3 = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])


def smoothstep(x: float) -> float:
    """Quintic 0 → 1 on x ∈ [0, 1] (zero slope and curvature at both ends), clamped outside."""
    x = min(1.0, max(0.0, x))
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))


@dataclass(frozen=True)
class TorqueRampSpec:
    kind: str = param()
    support_s: float = param("s", default=2.0, gt=0.0, max=60.0)
    settle_s: float = param("s", default=1.0, min=0.0, max=60.0)
    ramp_s: float = param("s", default=10.0, gt=0.0, max=600.0)
    peak_torque_nm: float = param("N·m", default=1.3, gt=0.0, max=10.0)
    peak_hold_s: float = param("s", default=1.0, min=0.0, max=60.0)
    release_s: float = param("s", default=2.0, gt=0.0, max=60.0)
    direction: int = param("", default=-1, choices={-1, 1})
    servo_deg: float = param("deg", default=0.0, min=-180.0, max=180.0)
    vertical_thrust_n: float = param("N", default=0.0, min=0.0, max=100.0)
    side_force_n: float = param("N", default=0.3, min=0.0, max=5.0)
    low_vertical_n: float = param("N", default=0.03, min=0.0, max=5.0)


@dataclass(frozen=True)
class ScrewDriveSpec:
    kind: str = param()
    push_n: float = param("N", default=1.5, gt=0.0, max=20.0)
    support_s: float = param("s", default=2.0, gt=0.0, max=60.0)
    settle_s: float = param("s", default=0.5, min=0.0, max=60.0)
    turn_rate_rad_s: float = param("rad/s", default=2.5, gt=0.0, max=20.0)
    spin_up_s: float = param("s", default=1.5, gt=0.0, max=60.0)
    pitch_m: float = param("m", default=0.00125, gt=0.0, max=0.01)
    depth_m: float = param("m", default=0.024, gt=0.0, max=0.2)
    overturn_turns: float = param("", default=0.25, min=0.0, max=5.0)
    torque_ff_nm: list[float] = param("N·m", default=[0.06, 0.36], length=2, min=0.0, max=5.0)
    hold_s: float = param("s", default=1.0, min=0.0, max=60.0)
    release_s: float = param("s", default=1.5, gt=0.0, max=60.0)
    module2_torque_share: float = param("", default=1.0, min=0.0, max=1.0)
    servo_deg: float = param("deg", default=-90.0, min=-180.0, max=180.0)
    initial_load: float = param("", default=0.3, min=0.0, max=1.0)

    def validate(self):
        if self.turn_rate_rad_s * self.spin_up_s > self.turn_angle_rad:
            raise ValueError("spin_up_s", "turn_rate_rad_s·spin_up_s must not exceed the whole turn angle")

    @property
    def turn_angle_rad(self) -> float:
        """α at the end of the turning: full depth plus the overturn, rad."""
        return 2.0 * math.pi * (self.depth_m / self.pitch_m + self.overturn_turns)


class InteractionMission:
    """A docked mission: `anchor(...)` once (the measured pose before arming), then `reference(t_s)`.

    Before `anchor` the reference is the identity pose at the origin with no wrench (never flown: the
    supervisor anchors before it streams setpoints).
    """
    docked = True

    def __init__(self, kind: str, spec, duration_s: float, profile):
        self.kind, self.spec, self.duration_s = kind, spec, float(duration_s)
        self._profile = profile           # (t, anchor) → Reference
        self.anchored = False
        self.p0_w = np.zeros(3)
        self.R_we0 = np.eye(3)
        self.mass_kg = 0.0
        self.f_min_n = self.f_max_n = 0.0
        self.arm_length_m = 1.0
        self.theta1_hold_rad = 0.0

    def anchor(self, p_w, R_we, vehicle, theta1_rad: float = 0.0) -> None:
        """Fix the pose to hold (O_b position p_w, m; EE attitude R_we), the servo angle to hold (θ1, rad: the
        frame's pitch relative to the EE, where the fixture has it) and the vehicle's mass and module thrust
        bounds (N) the wrench profile is computed with."""
        p = np.asarray(p_w, dtype=float).reshape(3)
        R = np.asarray(R_we, dtype=float).reshape(3, 3)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(R))):
            raise ValueError("anchor: the pose must be finite")
        u, _, vt = np.linalg.svd(R)       # the nearest rotation (a noisy estimate is not exactly orthonormal)
        R = u @ vt
        if np.linalg.det(R) < 0:
            raise ValueError("anchor: R_we is not a rotation")
        self.p0_w, self.R_we0 = p, R
        self.mass_kg = float(vehicle.total_mass_kg)
        self.f_min_n, self.f_max_n = float(vehicle.module_min_thrust_n), float(vehicle.module_max_thrust_n)
        self.arm_length_m = float(vehicle.geometry.arm_length_m)
        # θ1 to hold: the fixture's geometry (the spec's servo_deg), else the angle measured at anchoring
        # (which may already have sagged: a module FC boots with its servo output at 0).
        servo_deg = getattr(self.spec, "servo_deg", None)
        self.theta1_hold_rad = math.radians(servo_deg) if servo_deg is not None else (
            float(theta1_rad) if math.isfinite(theta1_rad) else 0.0)
        self.anchored = True

    def support_ff_e(self, vertical_n: float) -> np.ndarray:
        """Feed-forward force in F_e that turns the position loop's M g into a total vertical thrust V, N."""
        return self.R_we0.T @ ((vertical_n - self.mass_kg * GRAVITY_MPS2) * _E3)

    def reference(self, t_s: float, state=None) -> Reference:
        """The reference at mission time t_s (clamped to [0, duration_s]).

        state (famdq_link.state.VehicleState, optional): with it, (1) the position reference is the estimate
        itself (p_w, v_w; a_w = 0): the fixture holds the EE, so position feedback could only fight it with
        mocap noise (±0.1 N of lateral demand, which at a module's f_min swings its desired attitude by tens
        of degrees); the position loop's error is then zero, its integrator frozen, and its output is the
        gravity compensation M g that the support feed-forward shapes. (2) The desired EE angle about the rod is
        re-expressed so that the controller's servo command twist_y(R_we,dᵀ R_wb) (control/pointing.py) is
        the anchored θ1: R_we,d = R_ref R_y(δ), δ = twist_y(R_refᵀ R_wb) − θ1_hold. R_y(δ) keeps the rod
        direction q_d = R_we,d e2, so the pointing loop is unchanged. Why: with the EE held, a servo
        commanded to the frame's measured pitch (the free-flight law) follows the sag under the fixture's
        load and ratchets; module-1, rigid to the frame in pitch, then fights the servo and saturates.
        """
        if not self.anchored:
            return Reference.hover(np.zeros(3))
        t = min(max(float(t_s), 0.0), self.duration_s)
        ref = self._profile(t, self)
        p_w, v_w = getattr(state, "p_w", None), getattr(state, "v_w", None)
        if p_w is not None and v_w is not None and np.all(np.isfinite(p_w)) and np.all(np.isfinite(v_w)):
            ref.p_w, ref.v_w = np.array(p_w, dtype=float), np.array(v_w, dtype=float)
            ref.a_w = np.zeros(3)
        R_wb = getattr(state, "R_wb", None)
        if R_wb is not None and np.all(np.isfinite(R_wb)):
            delta = twist_y((ref.R_we.T @ np.asarray(R_wb, dtype=float)).tolist()) - self.theta1_hold_rad
            ref.R_we = ref.R_we @ rot_y(delta)
        return ref


# ---- torque ramp ----------------------------------------------------------------------------------

def torque_profile(s: TorqueRampSpec, t: float) -> tuple[float, float]:
    """(support fraction ∈ [0, 1], |τx^e| demand in N·m) at time t of the torque ramp.

    Release: the torque first (first half of release_s), then the support (second half), so the module
    that sat at f_min gets its share back before the thrust goes down."""
    t_ramp0 = s.support_s + s.settle_s
    t_rel0 = t_ramp0 + s.ramp_s + s.peak_hold_s
    if t < t_rel0:
        return smoothstep(t / s.support_s), s.peak_torque_nm * min(1.0, max(0.0, (t - t_ramp0) / s.ramp_s))
    half = 0.5 * s.release_s
    x = (t - t_rel0) / half
    return 1.0 - smoothstep(x - 1.0), (1.0 - smoothstep(x)) * s.peak_torque_nm


def _torque_ramp(s: TorqueRampSpec) -> InteractionMission:
    duration = s.support_s + s.settle_s + s.ramp_s + s.peak_hold_s + s.release_s

    def profile(t, m: InteractionMission) -> Reference:
        support, tau = torque_profile(s, t)
        low = s.low_vertical_n if s.side_force_n > 0.0 else max(s.low_vertical_n, m.f_min_n)
        v_top = s.vertical_thrust_n if s.vertical_thrust_n > 0.0 else m.f_max_n + low
        side = s.side_force_n * support
        return Reference(p_w=m.p0_w.copy(), v_w=np.zeros(3), a_w=np.zeros(3), R_we=m.R_we0.copy(),
                         f_ff_e=m.support_ff_e(support * v_top) + np.array([side, 0.0, 0.0]),
                         tau_ff_e=np.array([s.direction * tau, 0.0, s.direction * side * m.arm_length_m]))

    return InteractionMission("torque_ramp", s, duration, profile)


# ---- screw driving --------------------------------------------------------------------------------

def _screw_drive(s: ScrewDriveSpec) -> InteractionMission:
    alpha_end = s.turn_angle_rad
    t_turn = tj.ramped_duration(s.turn_rate_rad_s, s.spin_up_s, alpha_end)
    t0 = s.support_s + s.settle_s                  # turning starts
    t_rel = t0 + t_turn + s.hold_s                  # release starts
    duration = t_rel + s.release_s
    k_m = s.pitch_m / (2.0 * math.pi)               # m of depth per rad of turn
    tq0, tq1 = s.torque_ff_nm

    def profile(t, m: InteractionMission) -> Reference:
        k0 = s.initial_load
        if t < t_rel:
            load = k0 + (1.0 - k0) * smoothstep(t / s.support_s)
        else:
            load = 1.0 - smoothstep((t - t_rel) / s.release_s)
        a, da, dda = tj.ramped_phase(t - t0, s.turn_rate_rad_s, s.spin_up_s, alpha_end) if t > t0 else (0.0, 0.0, 0.0)
        d = k_m * a
        if d >= s.depth_m:                         # overturning: the head is on the work, no deeper
            d, dd, ddd = s.depth_m, 0.0, 0.0
        else:
            dd, ddd = k_m * da, k_m * dda
        x_e0 = m.R_we0 @ _E1                        # the tool axis, into the work
        turning = t0 < t < t0 + t_turn
        tau_ff = (tq0 + (tq1 - tq0) * d / s.depth_m) * load if turning else 0.0
        push = s.push_n * load
        f_ff = m.support_ff_e(load * m.mass_kg * GRAVITY_MPS2)      # weight carried; the push below lowers it
        f_ff = f_ff + np.array([push, 0.0, (2.0 * s.module2_torque_share - 1.0) * tau_ff / m.arm_length_m])
        return Reference(p_w=m.p0_w + d * x_e0, v_w=dd * x_e0, a_w=ddd * x_e0, R_we=m.R_we0 @ rot_x(a),
                         omega_we=da * x_e0, f_ff_e=f_ff, tau_ff_e=np.array([tau_ff, 0.0, 0.0]))

    mission = InteractionMission("screw_drive", s, duration, profile)
    mission.turning_window_s = (t0, t0 + t_turn)
    return mission


SPECS = {"torque_ramp": TorqueRampSpec, "screw_drive": ScrewDriveSpec}
BUILDERS = {"torque_ramp": _torque_ramp, "screw_drive": _screw_drive}
