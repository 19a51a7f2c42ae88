"""Typed state that crosses layers (STYLE.md: a small dataclass per layer, not a dict).

Frames in names: `_w` world (z up), `_b` central frame, `_e` end-effector, `_1`/`_2` modules.
Quaternions [w, x, y, z], body → world, z-up/FLU convention (NED/FRD only at the MAVLink edge).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class BodyPose:
    """Pose of one rigid body in the world at time t_s."""
    t_s: float
    p_w: np.ndarray                       # position, m
    R_wb: np.ndarray                      # body → world rotation


@dataclass
class VehicleState:
    """The central controller's estimate of the whole vehicle (MODEL.md frames)."""
    t_s: float
    p_w: np.ndarray                       # EE origin O_b (= frame origin), m
    v_w: np.ndarray                       # its velocity, m/s
    R_wb: np.ndarray                      # central frame attitude
    omega_b: np.ndarray                   # frame body rates in F_b, rad/s
    R_we: np.ndarray                      # end-effector attitude
    phi_rad: tuple[float, float]          # module hinge angles φ1, φ2
    theta_rad: tuple[float, float]        # module pitch relative to the EE, θ1 (= servo angle), θ2
    R_w1: np.ndarray = field(default_factory=lambda: np.eye(3))   # module-1 attitude
    R_w2: np.ndarray = field(default_factory=lambda: np.eye(3))   # module-2 attitude


@dataclass
class ModuleSetpoint:
    """What the central controller sends one module (SET_ATTITUDE_TARGET + feed-forward)."""
    R_wi_d: np.ndarray                    # desired module attitude, z-up world ← FLU module
    thrust_n: float                       # collective thrust, N
    thrust_norm: float                    # the same, normalised through the thrust curve, [0, 1]
    omega_d_i: np.ndarray = field(default_factory=lambda: np.zeros(3))  # desired body rates, rad/s (F_i)
    tau_ff_nm: float = 0.0                # driving torque feed-forward τ_d1 about y_b (module-1 only), N·m
    z_c_w: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))  # constrained axis in world


@dataclass
class GlobalCommand:
    """One tick's output of the global controller: both modules' setpoints and the servo."""
    t_s: float
    modules: tuple[ModuleSetpoint, ModuleSetpoint]
    servo_angle_rad: float
    saturated: bool = False               # the allocation had to give something up this tick
