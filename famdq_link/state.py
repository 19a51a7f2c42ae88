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


class _FloatsOrArray:
    """A ModuleSetpoint field that may be handed over as plain floats and reads as an ndarray.

    Assigned a value (what the dataclass __init__ does), it keeps that value as it is and
    `<name>_floats` becomes None. The global controller instead sets `<name>_floats` (a tuple of
    floats, rows for a matrix) and leaves the array unset: the ndarray is built on the first read
    only (np.array of the tuple, ≈ 1.5 µs, four per tick), read-only so that it cannot drift from
    the floats (assign a new array instead: that drops the floats).
    The class default (a tuple) is stored the same way, so the default reads as a fresh ndarray.
    """
    __slots__ = ("key", "floats_key", "default")

    def __init__(self, default: tuple | None = None):
        self.default = default

    def __set_name__(self, owner, name: str) -> None:
        self.key, self.floats_key = "_" + name, name + "_floats"

    def __get__(self, obj, owner=None):
        if obj is None:                          # dataclasses asks the class for the field's default
            if self.default is None:
                raise AttributeError(self.key)
            return self.default
        d = obj.__dict__
        v = d[self.key]
        if v is None:
            v = d[self.key] = np.array(d[self.floats_key])
            v.flags.writeable = False            # its `_floats` twin stays true: no in-place edits
        return v

    def __set__(self, obj, value) -> None:
        d = obj.__dict__
        if value is self.default:
            d[self.key], d[self.floats_key] = None, value
        else:
            d[self.key], d[self.floats_key] = value, None


@dataclass
class ModuleSetpoint:
    """What the central controller sends one module (SET_ATTITUDE_TARGET + feed-forward).

    R_wi_d, omega_d_i and z_c_w read as ndarrays (or whatever was passed to the constructor).
    `R_wi_d_floats`, `omega_d_i_floats`, `z_c_w_floats`: the same values as tuples of Python floats
    (rows for R) when the setpoint was built from floats (`from_floats`, or a default), else None —
    readers on the hot path (the link's encoder) use them and skip the ndarray.
    """
    R_wi_d: np.ndarray = _FloatsOrArray()  # required; desired module attitude, z-up world ← FLU module
    thrust_n: float                       # collective thrust, N
    thrust_norm: float                    # the same, normalised through the thrust curve, [0, 1]
    omega_d_i: np.ndarray = _FloatsOrArray((0.0, 0.0, 0.0))  # desired body rates, rad/s (F_i)
    tau_ff_nm: float = 0.0                # driving torque feed-forward τ_d1 about y_b (module-1 only), N·m
    z_c_w: np.ndarray = _FloatsOrArray((0.0, 0.0, 1.0))      # constrained axis in world

    @classmethod
    def from_floats(cls, R_rows: tuple, thrust_n: float, thrust_norm: float, tau_ff_nm: float,
                    z_c_w: tuple, omega_d_i: tuple = (0.0, 0.0, 0.0)) -> "ModuleSetpoint":
        """A setpoint from plain floats: R_rows = 3 row tuples of R_wi_d, z_c_w and omega_d_i 3-tuples
        (not copied: pass tuples). The ndarrays are built when first read. Same values as the constructor."""
        sp = _new(cls)
        sp.__dict__ = {"_R_wi_d": None, "R_wi_d_floats": R_rows, "thrust_n": thrust_n, "thrust_norm": thrust_norm,
                       "_omega_d_i": None, "omega_d_i_floats": omega_d_i, "tau_ff_nm": tau_ff_nm,
                       "_z_c_w": None, "z_c_w_floats": z_c_w}
        return sp


_new = object.__new__


@dataclass
class GlobalCommand:
    """One tick's output of the global controller: both modules' setpoints and the servo."""
    t_s: float
    modules: tuple[ModuleSetpoint, ModuleSetpoint]
    servo_angle_rad: float
    saturated: bool = False               # the allocation had to give something up this tick
