"""The plant's snapshot types: PlantTruth (one per `Plant.truth()`), BodyTruth (named views), StartPose.

Owner: H2 (SITL physics); split out of sitl/plant.py (S3-C, to keep it under 500 lines), re-exported there:
`from famdq_sitl.plant import PlantTruth, StartPose` keeps working. Frames and units as plant.py: world z up, m,
m/s, rad/s; rotations body → world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_FRAME, _M1, _M2, _CF, _EE = range(5)  # row order of PlantTruth arrays = mjcf.BODY_NAMES


@dataclass(frozen=True)
class StartPose:
    """Initial pose: O_b position (m, world), frame attitude R_wb, servo angle θ1 (rad)."""
    p_w: tuple[float, float, float]
    R_wb: np.ndarray
    servo_rad: float = 0.0


class BodyTruth:
    """True state of one body (views into the PlantTruth arrays, no copies).
    p_w origin position, m; R_w body → world; v_w origin velocity in the world, m/s; omega_body rad/s in the body frame."""
    __slots__ = ("p_w", "R_w", "v_w", "omega_body")

    def __init__(self, p_w, R_w, v_w, omega_body):
        self.p_w, self.R_w, self.v_w, self.omega_body = p_w, R_w, v_w, omega_body


@dataclass
class PlantTruth:
    """A snapshot of the plant. Arrays have one row per body in BODY_NAMES order
    (frame, module1, module2, cframe, end_effector); use the properties for named access."""
    t_s: float
    p_w: np.ndarray            # (5, 3) body origins, m, world z up
    R_w: np.ndarray            # (5, 3, 3) body → world
    v_w: np.ndarray            # (5, 3) origin velocities, m/s, world
    omega_body: np.ndarray     # (5, 3) body rates in each body's frame, rad/s
    phi1: float                # module-1 hinge about x_b, rad
    theta1: float              # servo angle = pitch of the frame relative to the EE about y, rad
    cframe: float              # C-frame hinge about y_b, rad (θ2 − θ1)
    phi2: float                # module-2 hinge about x_c, rad
    theta2: float              # θ1 + cframe, rad
    servo_setpoint_rad: float  # the servo's slewing setpoint (where the horn is being driven)
    rotor_thrust_n: np.ndarray  # (2, 4) actual (lagged) thrust of each rotor, N
    on_ground: bool            # a foot touches the floor
    ground_force_n: float      # total normal force on the feet (touch sensors), N
    crashed: bool              # latched: a non-foot part touched the floor or the tilt passed 80°
    crash_reason: str = ""
    fixture_kind: str = ""     # "", "torque_dock" or "screw"
    docked: bool = False       # the tool is held by the fixture
    torque_x_nm: float = 0.0   # dock: torque the vehicle applies about x_e, quantised to the sensor's resolution
    dock_force_n: np.ndarray | None = None  # dock: force the vehicle applies to the mount, N, world
    dock_torque_nm: np.ndarray | None = None  # dock: torque on the mount in its frame (x = tool axis), N·m
    screw_depth_m: float = 0.0
    screw_axial_force_n: float = 0.0  # push of the bit along the screw axis (into the work), N
    screw_torque_nm: float = 0.0      # torque of the bit about the screw axis (tightening positive), N·m
    screw_seated: bool = False        # the head is on the work (full depth)

    def _body(self, i: int) -> BodyTruth:
        return BodyTruth(self.p_w[i], self.R_w[i], self.v_w[i], self.omega_body[i])

    frame = property(lambda self: self._body(_FRAME))
    module1 = property(lambda self: self._body(_M1))
    module2 = property(lambda self: self._body(_M2))
    cframe_body = property(lambda self: self._body(_CF))
    end_effector = property(lambda self: self._body(_EE))

    @property
    def total_thrust_n(self) -> float:
        return float(self.rotor_thrust_n.sum())
