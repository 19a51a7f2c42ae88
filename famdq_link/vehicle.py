"""The vehicle description: typed, validated constants of one FAM-DQ (MODEL.md "Bodies and joints").

`load_vehicle()` reads `famdq_link/data/fam_dq.toml` (or a file given); every constant carries
its unit in its name and its source in the file. Derived quantities (total thrust bounds, the
attainable torque, rotor coefficients) are properties here, computed in one place.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

from famdq_link.config import ConfigError, find_line, load_section, param, read_toml

GRAVITY_MPS2 = 9.81
DEFAULT_VEHICLE_FILE = Path(__file__).parent / "data" / "fam_dq.toml"


@dataclass(frozen=True)
class Geometry:
    arm_length_m: float = param("m", gt=0.05, max=2.0)
    tool_tip_x_m: float = param("m", min=0.0, max=0.5)
    rotor_arm_m: float = param("m", gt=0.0, max=0.5)
    rotor_xy_m: tuple[tuple[float, ...], ...] = param("m", length=4)
    rotor_spin: tuple[int, ...] = param("", length=4, choices={-1, 1})
    module_cg_z_m: float = param("m", min=-0.2, max=0.2)

    def validate(self):
        for i, xy in enumerate(self.rotor_xy_m):
            if len(xy) != 2:
                raise ValueError(f"rotor_xy_m[{i}]", f"expected [x, y], got {len(xy)} numbers")
        if sum(self.rotor_spin) != 0:
            raise ValueError("rotor_spin", "two rotors must spin each way, or yaw torque cannot be balanced")


@dataclass(frozen=True)
class Mass:
    total_kg: float = param("kg", gt=0.0, max=20.0)
    frame_kg: float = param("kg", gt=0.0)
    module_kg: float = param("kg", gt=0.0)
    cframe_kg: float = param("kg", gt=0.0)
    end_effector_kg: float = param("kg", gt=0.0)
    frame_inertia_kgm2: tuple[float, ...] = param("kg·m²", length=3, gt=0.0)
    module_inertia_kgm2: tuple[float, ...] = param("kg·m²", length=3, gt=0.0)
    cframe_inertia_kgm2: tuple[float, ...] = param("kg·m²", length=3, gt=0.0)
    end_effector_inertia_kgm2: tuple[float, ...] = param("kg·m²", length=3, gt=0.0)
    end_effector_cg_x_m: float = param("m", min=-0.5, max=0.5)      # the EE's mass centre along x_e from O_b

    def validate(self):
        parts = self.frame_kg + 2 * self.module_kg + self.cframe_kg + self.end_effector_kg
        if abs(parts - self.total_kg) > 1e-6:
            raise ValueError("total_kg", f"parts add up to {parts:.6f} kg, not {self.total_kg} kg")
        for name in ("frame_inertia_kgm2", "module_inertia_kgm2", "cframe_inertia_kgm2", "end_effector_inertia_kgm2"):
            a, b, c = getattr(self, name)
            if a + b < c - 1e-12 or b + c < a - 1e-12 or a + c < b - 1e-12:
                raise ValueError(name, "principal moments break the triangle inequality (not a physical body)")


@dataclass(frozen=True)
class Rotor:
    max_thrust_n: float = param("N", gt=0.0, max=50.0)
    min_thrust_n: float = param("N", min=0.0)
    max_speed_rad_s: float = param("rad/s", gt=0.0)
    drag_torque_per_thrust_m: float = param("m", min=0.0, max=0.1)
    motor_time_constant_s: float = param("s", gt=0.0, max=1.0)
    thr_mdl_fac: float = param("", min=0.0, max=1.0)

    def validate(self):
        if self.min_thrust_n >= self.max_thrust_n:
            raise ValueError("min_thrust_n", f"must be below max_thrust_n ({self.max_thrust_n} N)")

    @property
    def thrust_coefficient_n_per_rad2s2(self) -> float:
        """k_f in f = k_f ω² (one rotor), from max thrust at max speed."""
        return self.max_thrust_n / self.max_speed_rad_s**2


@dataclass(frozen=True)
class Joints:
    phi_limit_rad: float = param("rad", gt=0.0, max=math.pi / 2)
    cframe_limit_rad: float = param("rad", gt=0.0, max=math.pi)
    friction_nm: float = param("N·m", min=0.0)
    damping_nms: float = param("N·m·s/rad", min=0.0)


@dataclass(frozen=True)
class Servo:
    range_rad: float = param("rad", gt=0.0, max=math.pi)
    speed_rad_s: float = param("rad/s", gt=0.0)
    max_torque_nm: float = param("N·m", gt=0.0)


@dataclass(frozen=True)
class Aero:
    drag_n_per_mps: float = param("N·s/m", min=0.0)
    rotor_drag_per_mps: float = param("1/(m/s)", min=0.0)


@dataclass(frozen=True)
class Link:
    latency_s: float = param("s", min=0.0, max=1.0)


@dataclass(frozen=True)
class Vehicle:
    name: str = param()
    geometry: Geometry = param()
    mass: Mass = param()
    rotor: Rotor = param()
    joints: Joints = param()
    servo: Servo = param()
    aero: Aero = param()
    link: Link = param()

    # ---- derived, in one place -------------------------------------------------------
    @property
    def total_mass_kg(self) -> float:
        return self.mass.total_kg

    @property
    def weight_n(self) -> float:
        return self.mass.total_kg * GRAVITY_MPS2

    @property
    def ee_weight_moment_nm(self) -> float:
        """m_EE g x_cg: the EE's weight times its mass centre's distance along x_e from the rod, N·m."""
        return self.mass.end_effector_kg * GRAVITY_MPS2 * self.mass.end_effector_cg_x_m

    @property
    def module_max_thrust_n(self) -> float:
        """f_max of one module: four rotors at full thrust."""
        return 4 * self.rotor.max_thrust_n

    @property
    def module_min_thrust_n(self) -> float:
        """f_min of one module: four rotors at idle (armed)."""
        return 4 * self.rotor.min_thrust_n

    @property
    def attainable_torque_x_nm(self) -> float:
        """Static torque bound about x_e: one module at f_max, the other at f_min, both along z_e.

        τx^e = L (t_2z − t_1z) (MODEL.md wrench map) is largest with t_2z = f_max, t_1z = f_min
        (modules cannot push downward without flipping past the hinge limits).
        """
        return self.geometry.arm_length_m * (self.module_max_thrust_n - self.module_min_thrust_n)

    @property
    def docked_torque_x_bound_nm(self) -> float:
        """The hard bound about x_e when the EE is held (docked): L·f_max.

        On a fixture the low module may tilt toward the C-frame's hinge limit: its thrust stays ≥ f_min
        but its component along z_e, t_1z = f cosφ cosθ, goes to 0 at θ = 90° (the dock takes the side
        force). So τx^e = L (t_2z − t_1z) ≤ L f_max. `attainable_torque_x_nm` is the bound with both
        modules upright; the static-torque experiment (interaction.py) passes it by that tilt.
        """
        if self.joints.cframe_limit_rad < math.pi / 2 - 1e-6:
            c = math.cos(self.joints.cframe_limit_rad) * self.module_min_thrust_n
            return self.geometry.arm_length_m * (self.module_max_thrust_n - c)
        return self.geometry.arm_length_m * self.module_max_thrust_n

    def replace(self, **sections) -> "Vehicle":
        """A copy with whole sections replaced (scenario overrides for the plant)."""
        return dataclasses.replace(self, **sections)


def load_vehicle(path: str | Path | None = None) -> Vehicle:
    """Load and validate a vehicle file (default: the bundled FAM-DQ). Raises ConfigError."""
    p = Path(path) if path is not None else DEFAULT_VEHICLE_FILE
    return vehicle_from_dict(read_toml(p), p)


def vehicle_from_dict(data: dict, path: str | Path | None = None) -> Vehicle:
    vehicle = load_section(Vehicle, data, path)
    if vehicle.rotor.min_thrust_n * 4 * 2 >= vehicle.weight_n:
        raise ConfigError(path, "rotor.min_thrust_n", "idle thrust alone would lift the vehicle",
                          find_line(path, "rotor.min_thrust_n"))
    if vehicle.module_max_thrust_n * 2 <= vehicle.weight_n:
        raise ConfigError(path, "rotor.max_thrust_n",
                          f"both modules at full thrust ({vehicle.module_max_thrust_n * 2:.2f} N) cannot lift "
                          f"the weight ({vehicle.weight_n:.2f} N)", find_line(path, "rotor.max_thrust_n"))
    return vehicle
