"""MJCF (MuJoCo XML) of the FAM-DQ plant, built from the `Vehicle` description (MODEL.md "Bodies and joints").

Owner: H2 (SITL physics). The plant's physics is its own: nothing here uses the controller's model.

Tree (body names are public, other parts look them up):
    world ── frame (free joint; origin O_b at the EE; rod along y_b)
               ├── module1   at −L·y_b, hinge `phi1` about x_b        → R_b1 = R_x(φ1)
               ├── cframe    at +L·y_b, hinge `cframe` about y_b      → R_bc = R_y(θ2 − θ1)
               │     └── module2, hinge `phi2` about x_c               → R_c2 = R_x(φ2)
               └── end_effector at O_b, hinge `servo` about −y_b       → R_eb = R_y(θ1)
The servo hinge axis is −y_b so that the joint value *is* θ1 (MODEL.md: R_b^e = R_y(θ1), i.e. the
frame pitches by θ1 relative to the EE); then θ2 = θ1 + cframe.

Actuators, in this order (index = 4·module + rotor):
  * 8 rotors: site actuators on `module{i}_rotor{k}` (at rotor_xy_m in F_i), gear [0,0,1, 0,0, −spin·k_m/k_f].
    The control is the *target* thrust in N; `dyntype="filterexact"` with τ = motor_time_constant_s makes
    the applied thrust a first-order lag of it (exact discretisation: 63.2 % of a step at t = τ).
    Reaction torque sign: rotor_spin = +1 is counter-clockwise seen from above (spinning about +z_i),
    so the air's drag torque on the rotor, passed to the module, is −k_m/k_f · f about z_i.
    ctrlrange [0, f_max] keeps every thrust ≥ 0 (a filter of non-negative inputs stays non-negative).
  * servo: integrated-velocity position servo on `servo`: activation = setpoint (integral of the control,
    a slew rate in rad/s, limited to ±range_rad), torque = kp·(setpoint − q) − kv·q̇, clipped to ±max_torque_nm.
Contacts: only vehicle ↔ floor/fixtures (contype 2 / conaffinity 1 on the vehicle, 1 / 2 on the world);
the vehicle never collides with itself. Feet are small spheres under each module's corners, each inside a
touch-sensor site (sensordata[0:8], normal contact force on that foot, N). sensordata[8:23] holds each body's
origin velocity in the world and [23:38] its body rates in its own frame (gyros at the origin sites, BODY_NAMES
order), for cheap truth; [38:44] the modules' accelerometers (specific force in F_i, m/s²).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from famdq_link.vehicle import GRAVITY_MPS2, Vehicle

BODY_NAMES = ("frame", "module1", "module2", "cframe", "end_effector")
JOINT_NAMES = ("phi1", "servo", "cframe", "phi2")
ORIGIN_SITES = ("frame_origin", "module1_imu", "module2_imu", "cframe_origin", "end_effector_origin")  # at body origins

# ---- shapes not in the vehicle file (chosen; they only matter for contacts and pictures) ------------------
FOOT_Z_M = -0.115          # chosen: feet 115 mm below each module's hinge axis, so that O_b rests 0.12 m up
FOOT_RADIUS_M = 0.005      # chosen: 5 mm ball feet
FOOT_XY_M = 0.045          # chosen: feet at the module's corners, ±45 mm (just outside the rotor hubs)
MODULE_HALF_M = (0.055, 0.055, 0.015)   # chosen: module body box half-sizes (the 0.12 × 0.12 × 0.03 m box)
PROP_RADIUS_M = 0.038      # class: 3015 propeller, 3 inch = 76 mm diameter
PROP_Z_M = 0.02            # chosen: propeller plane 20 mm above the hinge axis
ROD_RADIUS_M = 0.006       # chosen: 12 mm carbon tube
TOOL_RADIUS_M = 0.004      # chosen: 8 mm tool/bit
# With these, the tool pointing straight down (θ1 = −π/2) clears the floor by 0.12 − tool_tip_x_m = 0.02 m.
REST_HEIGHT_M = -FOOT_Z_M + FOOT_RADIUS_M

# ---- servo loop (chosen: a stiff digital servo; saturates at max torque for errors above ≈ 1.7°) --------
SERVO_KP_NM_PER_RAD = 20.0
SERVO_KV_NMS_PER_RAD = 0.1     # ≈ critical damping of the EE about the servo hinge (I ≈ 1.25e-4 kg·m²)


@dataclass(frozen=True)
class PlantOverrides:
    """Differences of the simulated vehicle from its description, applied to the plant only.

    Scenario files use these so the controller flies a vehicle that differs from its model.
    mass_scale scales every body's mass (not its inertia); inertia_scale every inertia; thrust_scale every
    rotor's f_max; servo_speed_scale the servo's slew rate; motor_time_constant_scale τ; drag_scale both
    drag coefficients; thr_mdl_fac, when given, replaces the rotors' thrust-curve factor.
    """
    mass_scale: float = 1.0
    inertia_scale: float = 1.0
    thrust_scale: float = 1.0
    servo_speed_scale: float = 1.0
    motor_time_constant_scale: float = 1.0
    drag_scale: float = 1.0
    thr_mdl_fac: float | None = None
    ee_cg_x_m: float | None = None

    # ee_cg_x_m: the EE's centre of mass along x_e from O_b, m. Default (None): the vehicle file's
    # mass.end_effector_cg_x_m (0.05 m, half the 0.1 m tool). Its weight pitches frame + module-1 + EE about the
    # rod by m_EE·g·x_cg ≈ 0.02 N·m, which module-1 holds (fed forward in τ_d1 at lift-off: liftoff.py); another
    # value flies a plant whose EE differs from the model (0.0: the EE's mass on the rod axis).

    def __post_init__(self):
        for name in ("mass_scale", "inertia_scale", "thrust_scale", "servo_speed_scale",
                     "motor_time_constant_scale", "drag_scale"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.05 <= v <= 20.0):
                raise ValueError(f"PlantOverrides.{name}: must be a number in [0.05, 20], got {v!r}")
        if self.thr_mdl_fac is not None and not 0.0 <= self.thr_mdl_fac <= 1.0:
            raise ValueError(f"PlantOverrides.thr_mdl_fac: must be in [0, 1], got {self.thr_mdl_fac!r}")
        if self.ee_cg_x_m is not None and not (math.isfinite(self.ee_cg_x_m) and abs(self.ee_cg_x_m) <= 0.5):
            raise ValueError(f"PlantOverrides.ee_cg_x_m: must be within ±0.5 m, got {self.ee_cg_x_m!r}")

    def rotor_max_thrust_n(self, vehicle: Vehicle) -> float:
        return vehicle.rotor.max_thrust_n * self.thrust_scale

    def rotor_fac(self, vehicle: Vehicle) -> float:
        return vehicle.rotor.thr_mdl_fac if self.thr_mdl_fac is None else self.thr_mdl_fac


@dataclass
class MjcfParts:
    """XML fragments a fixture adds to the model (each a string of complete elements)."""
    worldbody: str = ""
    equality: str = ""
    sensor: str = ""
    contact: str = ""
    tendon: str = ""


class FixtureLike(Protocol):
    def mjcf_parts(self, vehicle: Vehicle) -> MjcfParts: ...


def f(*xs) -> str:
    """Numbers for XML attributes (repr keeps every digit; no locale surprises)."""
    return " ".join(repr(float(x)) for x in xs)


def _inertial(pos, mass_kg: float, diag, ov: PlantOverrides) -> str:
    return (f'<inertial pos="{f(*pos)}" mass="{f(mass_kg * ov.mass_scale)}" '
            f'diaginertia="{f(*(x * ov.inertia_scale for x in diag))}"/>')


def _module_xml(i: int, vehicle: Vehicle, ov: PlantOverrides) -> str:
    """Body contents of module i (1 or 2): inertia, box, props, feet, rotor sites, IMU site."""
    g, m = vehicle.geometry, vehicle.mass
    hx, hy, hz = MODULE_HALF_M
    parts = [
        _inertial((0.0, 0.0, g.module_cg_z_m), m.module_kg, m.module_inertia_kgm2, ov),
        f'<geom name="module{i}_body" class="hull" type="box" size="{f(hx, hy, hz)}"/>',
        f'<site name="module{i}_imu" pos="0 0 0"/>',
    ]
    for k, (x, y) in enumerate(g.rotor_xy_m, start=1):
        parts.append(f'<site name="module{i}_rotor{k}" pos="{f(x, y, 0.0)}" size="0.004"/>')
        parts.append(f'<geom name="module{i}_prop{k}" class="hull" type="cylinder" '
                     f'size="{f(PROP_RADIUS_M, 0.002)}" pos="{f(x, y, PROP_Z_M)}"/>')
    for k, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1)), start=1):
        x, y = sx * FOOT_XY_M, sy * FOOT_XY_M
        parts.append(f'<geom name="module{i}_leg{k}" class="visual" type="capsule" size="0.002" '
                     f'fromto="{f(x, y, -hz, x, y, FOOT_Z_M)}"/>')
        parts.append(f'<geom name="module{i}_foot{k}" class="foot" type="sphere" size="{f(FOOT_RADIUS_M)}" '
                     f'pos="{f(x, y, FOOT_Z_M)}"/>')
        parts.append(f'<site name="module{i}_foot{k}" pos="{f(x, y, FOOT_Z_M)}" size="{f(1.6 * FOOT_RADIUS_M)}"/>')
    return "\n".join(parts)


def build_mjcf(vehicle: Vehicle, overrides: PlantOverrides | None = None, fixture: FixtureLike | None = None,
               timestep_s: float = 0.001) -> str:
    """The MJCF XML string of the plant. Inputs: the vehicle description (SI), plant-only overrides,
    an optional fixture adding world bodies/equalities/sensors, the physics step (s).

    The vehicle is built at the origin, level; the plant sets the free joint's start pose afterwards.
    """
    ov = overrides or PlantOverrides()
    g, m, r, j, s = vehicle.geometry, vehicle.mass, vehicle.rotor, vehicle.joints, vehicle.servo
    L = g.arm_length_m
    f_max = ov.rotor_max_thrust_n(vehicle)
    tau = r.motor_time_constant_s * ov.motor_time_constant_scale
    parts = fixture.mjcf_parts(vehicle) if fixture is not None else MjcfParts()
    hinge = (f'limited="true" frictionloss="{f(j.friction_nm)}" damping="{f(j.damping_nms)}"')

    rotors = []
    for i in (1, 2):
        for k, spin in enumerate(g.rotor_spin, start=1):
            yaw = -spin * r.drag_torque_per_thrust_m
            rotors.append(
                f'<general name="module{i}_rotor{k}" site="module{i}_rotor{k}" gear="0 0 1 0 0 {f(yaw)}" '
                f'dyntype="filterexact" dynprm="{f(tau)}" gainprm="1" biastype="none" '
                f'ctrllimited="true" ctrlrange="0 {f(f_max)}"/>')
    kp, kv = SERVO_KP_NM_PER_RAD, SERVO_KV_NMS_PER_RAD
    servo_speed = s.speed_rad_s * ov.servo_speed_scale
    servo = (f'<general name="servo" joint="servo" dyntype="integrator" gainprm="{f(kp)}" biastype="affine" '
             f'biasprm="0 {f(-kp)} {f(-kv)}" actlimited="true" actrange="{f(-s.range_rad, s.range_rad)}" '
             f'ctrllimited="true" ctrlrange="{f(-servo_speed, servo_speed)}" '
             f'forcelimited="true" forcerange="{f(-s.max_torque_nm, s.max_torque_nm)}"/>')

    tip = g.tool_tip_x_m
    return f"""<mujoco model="fam_dq_plant">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{f(timestep_s)}" gravity="0 0 {f(-GRAVITY_MPS2)}" integrator="implicitfast"/>
  <size memory="4M"/>
  <default>
    <geom contype="2" conaffinity="1" friction="0.8 0.005 0.0001" solref="0.004 1" density="0"/>
    <default class="hull"><geom rgba="0.3 0.3 0.35 1"/></default>
    <default class="foot"><geom rgba="0.1 0.1 0.1 1"/></default>
    <default class="visual"><geom contype="0" conaffinity="0" group="1" rgba="0.5 0.5 0.5 1"/></default>
    <default class="world"><geom contype="1" conaffinity="2" rgba="0.8 0.8 0.8 1"/></default>
  </default>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" class="world" type="plane" size="0 0 0.05"/>
    {parts.worldbody}
    <body name="frame">
      <freejoint name="root"/>
      {_inertial((0, 0, 0), m.frame_kg, m.frame_inertia_kgm2, ov)}
      <geom name="rod" class="hull" type="capsule" size="{f(ROD_RADIUS_M)}" fromto="{f(0, -L, 0, 0, L, 0)}"/>
      <site name="frame_origin" pos="0 0 0"/>
      <body name="module1" pos="{f(0, -L, 0)}">
        <joint name="phi1" type="hinge" axis="1 0 0" range="{f(-j.phi_limit_rad, j.phi_limit_rad)}" {hinge}/>
        {_module_xml(1, vehicle, ov)}
      </body>
      <body name="cframe" pos="{f(0, L, 0)}">
        <joint name="cframe" type="hinge" axis="0 1 0" range="{f(-j.cframe_limit_rad, j.cframe_limit_rad)}" {hinge}/>
        {_inertial((0, 0, 0), m.cframe_kg, m.cframe_inertia_kgm2, ov)}
        <site name="cframe_origin"/>
        <body name="module2">
          <joint name="phi2" type="hinge" axis="1 0 0" range="{f(-j.phi_limit_rad, j.phi_limit_rad)}" {hinge}/>
          {_module_xml(2, vehicle, ov)}
        </body>
      </body>
      <body name="end_effector">
        <joint name="servo" type="hinge" axis="0 -1 0" limited="true" range="{f(-s.range_rad, s.range_rad)}"/>
        {_inertial((m.end_effector_cg_x_m if ov.ee_cg_x_m is None else ov.ee_cg_x_m, 0, 0), m.end_effector_kg, m.end_effector_inertia_kgm2, ov)}
        <geom name="tool" class="hull" type="capsule" size="{f(TOOL_RADIUS_M)}" fromto="{f(0.012, 0, 0, tip - TOOL_RADIUS_M, 0, 0)}"/>
        <site name="tool_tip" pos="{f(tip, 0, 0)}" size="0.003"/>
        <site name="end_effector_origin"/>
      </body>
    </body>
  </worldbody>
  <contact>{parts.contact}</contact>
  <tendon>{parts.tendon}</tendon>
  <equality>{parts.equality}</equality>
  <actuator>
    {chr(10).join(rotors)}
    {servo}
  </actuator>
  <sensor>
    {chr(10).join(f'<touch name="module{i}_foot{k}" site="module{i}_foot{k}"/>' for i in (1, 2) for k in (1, 2, 3, 4))}
    {chr(10).join(f'<framelinvel name="{b}_v_w" objtype="xbody" objname="{b}"/>' for b in BODY_NAMES)}
    {chr(10).join(f'<gyro name="{b}_omega_b" site="{site}"/>' for b, site in zip(BODY_NAMES, ORIGIN_SITES))}
    <accelerometer name="module1_accel" site="module1_imu"/>
    <accelerometer name="module2_accel" site="module2_imu"/>
    {parts.sensor}
  </sensor>
</mujoco>
"""
