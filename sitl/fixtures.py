"""Fixtures of the paper's interaction experiments: a torque-sensor dock and an M8 screw in a workpiece.

Owner: H2 (SITL physics). Choose one with `Plant(vehicle, fixture=TorqueDock(...))` or `ScrewFixture(...)`.
Each fixture adds bodies, an equality and sensors to the MJCF (sitl/mjcf.py `MjcfParts`), may place the
vehicle at the start (`start_pose`), runs its law every plant update (`pre_chunk`, every ≤ 5 ms) and fills
its readings into `PlantTruth` (`fill_truth`).

Both hold the EE's tool tip (site `tool_tip`, frame = F_e) with a site weld (solref 0.002 s, stiff: the tip
stays within a few µm under the vehicle's loads). Either engages at the start, or when the tip comes within
`capture_radius_m` of the mount with the tool axis within `capture_angle_rad` of the mount's axis; once engaged
it stays engaged. MuJoCo's force/torque sensors on a site of a body read the wrench the body receives from its
parent, so the vehicle's wrench on the mount is the negated reading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from famdq_link.frames import rot_y, rot_z, rot_to_quat
from famdq_link.vehicle import Vehicle
from famdq_sitl.mjcf import MjcfParts, f

__all__ = ["TorqueDock", "ScrewFixture", "quantise", "SEAT_ZONE_M"]

SEAT_ZONE_M = 5e-5        # the last 0.05 mm of travel counts as seated (the law updates every ≤ 5 ms)

# The thread s = pitch/(2π)·ψ is a tendon equality (slide − c·hinge = 0), its friction the hinge's frictionloss.
# MuJoCo regularises each constraint row with an approximate inverse inertia computed at compile time from the
# screw alone (dof/tendon_invweight0): for a 16 g screw of 3e-7 kg·m² that makes the thread and its friction
# soft against the vehicle welded to it (the vehicle sank 0.1 mm and crept round under its own weight). `bind`
# sets those approximations to what the rows really move — the vehicle's mass and its inertia about the screw
# axis — which changes only the solver's conditioning, not the dynamics (no armature, no added mass).


def quantise(x: float, resolution: float) -> float:
    """A reading rounded to the sensor's resolution (0.001 N·m for the paper's torque sensor)."""
    return round(x / resolution) * resolution


def _check_point(name: str, p) -> tuple[float, float, float]:
    p = tuple(float(x) for x in p)
    if len(p) != 3 or not all(math.isfinite(x) for x in p):
        raise ValueError(f"{name}: expected three finite numbers (m, world z up), got {p!r}")
    return p


class _WeldMount:
    """Common part: a weld between `tool_tip` and a mount site, engaged at start or on capture."""
    weld_name = ""
    mount_site = ""
    engaged_at_start = True
    capture_radius_m = 0.005
    capture_angle_rad = math.radians(10.0)

    def bind(self, plant) -> None:
        m = plant.model
        self._eq = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, self.weld_name)
        self._tip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tool_tip")
        self._mount = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, self.mount_site)
        plant.data.eq_active[self._eq] = bool(self.engaged_at_start)
        self.engage_count = 0
        # The weld's rows are regularised with the EE's compile-time inverse weights (a 40 g EE on a servo:
        # rotationally very light), which left the mount springy against the whole vehicle hanging on it
        # (a 0.5 s yaw wobble, a bounce when a screw seats). They really move the vehicle: use its mass and
        # mean inertia about the tip. Conditioning only; the dynamics are unchanged.
        d = plant.data
        bid = plant._bid
        r = d.xipos[bid] - d.site_xpos[self._tip]
        J = np.zeros((3, 3))
        for b, rb in zip(bid, r):
            Rb = d.ximat[b].reshape(3, 3)
            J += Rb @ np.diag(m.body_inertia[b]) @ Rb.T + m.body_mass[b] * (rb @ rb * np.eye(3) - np.outer(rb, rb))
        ee = m.body("end_effector").id
        m.body_invweight0[ee] = (1.0 / float(m.body_mass[bid].sum()), 3.0 / float(np.trace(J)))

    def engaged(self, plant) -> bool:
        return bool(plant.data.eq_active[self._eq])

    def _try_capture(self, plant) -> None:
        d = plant.data
        if d.eq_active[self._eq]:
            return
        gap = float(np.linalg.norm(d.site_xpos[self._tip] - d.site_xpos[self._mount]))
        cos_axis = float(d.site_xmat[self._tip, 0::3] @ d.site_xmat[self._mount, 0::3])
        if gap <= self.capture_radius_m and cos_axis >= math.cos(self.capture_angle_rad):
            d.eq_active[self._eq] = True
            self.engage_count += 1

    def _wrench_on_mount(self, plant, force_adr: int, torque_adr: int):
        """Force (world, N) and torque (mount frame, N·m) the vehicle applies to the mount."""
        d = plant.data
        R = d.site_xmat[self._mount].reshape(3, 3)
        return -(R @ d.sensordata[force_adr:force_adr + 3]), -d.sensordata[torque_adr:torque_adr + 3]


@dataclass
class TorqueDock(_WeldMount):
    """The paper's static-torque rig: the tool tip held rigidly at `position_w` (m, world), tool axis x_e
    horizontal at heading `yaw_rad`, a torque sensor about x_e with `resolution_nm` (0.001 N·m, paper).

    Readings (PlantTruth): torque_x_nm, the torque the vehicle applies about x_e (τx^e of MODEL.md's wrench map:
    L·(f2 − f1) for module thrusts along z_e), quantised; dock_force_n, the force on the mount (world, N);
    dock_torque_nm, the full torque on the mount in the mount's frame (x = tool axis), unquantised.
    With `engaged_at_start` the vehicle starts hanging on the dock, frame level, servo at 0.
    """
    position_w: tuple[float, float, float] = (0.0, 0.0, 1.0)
    yaw_rad: float = 0.0
    engaged_at_start: bool = True
    resolution_nm: float = 0.001
    capture_radius_m: float = 0.005
    capture_angle_rad: float = math.radians(10.0)

    weld_name = "dock_weld"
    mount_site = "dock_mount"
    kind = "torque_dock"

    def __post_init__(self):
        self.position_w = _check_point("TorqueDock.position_w", self.position_w)
        if not (self.resolution_nm > 0.0 and math.isfinite(self.resolution_nm)):
            raise ValueError(f"TorqueDock.resolution_nm: must be > 0, got {self.resolution_nm!r}")

    def _R_w_mount(self) -> np.ndarray:
        return rot_z(self.yaw_rad)

    def mjcf_parts(self, vehicle: Vehicle) -> MjcfParts:
        q = rot_to_quat(self._R_w_mount())
        wb = (f'<body name="dock" pos="{f(*self.position_w)}" quat="{f(*q)}">'
              f'<site name="dock_mount" size="0.004"/>'
              f'<geom name="dock_post" class="visual" type="box" size="0.01 0.01 0.01" pos="0.014 0 0"/></body>')
        eq = (f'<weld name="dock_weld" site1="tool_tip" site2="dock_mount" solref="0.002 1" '
              f'active="{"true" if self.engaged_at_start else "false"}"/>')
        sens = '<force name="dock_force" site="dock_mount"/><torque name="dock_torque" site="dock_mount"/>'
        return MjcfParts(worldbody=wb, equality=eq, sensor=sens)

    def start_pose(self, vehicle: Vehicle):
        if not self.engaged_at_start:
            return None
        from famdq_sitl.plant import StartPose
        R_we = self._R_w_mount()
        p_b = np.asarray(self.position_w) - R_we @ np.array([vehicle.geometry.tool_tip_x_m, 0.0, 0.0])
        return StartPose(tuple(p_b), R_we, 0.0)   # θ1 = 0: R_wb = R_we

    def bind(self, plant) -> None:
        super().bind(plant)
        m = plant.model
        self._f_adr = int(m.sensor("dock_force").adr[0])
        self._t_adr = int(m.sensor("dock_torque").adr[0])

    def pre_chunk(self, plant, n_steps: int) -> None:
        self._try_capture(plant)

    def fill_truth(self, plant, tr) -> None:
        tr.fixture_kind = self.kind
        tr.docked = self.engaged(plant)
        force_w, torque_m = self._wrench_on_mount(plant, self._f_adr, self._t_adr)
        tr.dock_force_n = force_w
        tr.dock_torque_nm = torque_m
        tr.torque_x_nm = quantise(float(torque_m[0]), self.resolution_nm)


@dataclass
class ScrewFixture(_WeldMount):
    """An M8×24 socket head cap screw on the bit, driven into a fixed workpiece below (paper: screw driving).

    Geometry: `position_w` is the hole's mouth on the workpiece's top face (m, world); the hole axis points
    down (−z_w), which is the tool axis x_e when engaged (tool pointing down: R_we = R_z(yaw) R_y(π/2), θ1 = −π/2
    with the frame level). The screw body sits in the hole on a slide (depth s ∈ [0, length_m]) and a hinge
    (turn ψ) about the axis, coupled by a tendon equality s = pitch/(2π)·ψ: a right-hand thread advances 1.25 mm
    per turn when turned clockwise seen from above (positive about x_e).

    Thread law (applied as the hinge's dry friction, updated every ≤ 5 ms):
      * pushed (axial force ≥ engage_force_n): T_f = running_torque_nm + depth_torque_nm_per_m·s
        + thread_friction_m·F_axial — prevailing torque rising with the engaged thread length plus the
        load-dependent thread friction (μ r_m / cos 30° with μ = 0.15, r_m = 3.6 mm for M8 → 0.62 mm);
      * not pushed: the thread does not catch: T_f = hold_torque_nm (above anything the vehicle can apply);
      * seated (depth within SEAT_ZONE_M of length_m): T_f = hold_torque_nm — the head is on the work and the
        clamp load makes the torque climb far beyond the vehicle's (a dissipative stop; the slide's limit alone,
        fed the vehicle's spin through the thread, made it bounce back out).
    So it advances only while pushed and turned with more than T_f, and stops when the head seats.
    Readings: screw_depth_m, screw_axial_force_n (bit pushing into the work, N), screw_torque_nm (bit torque
    about the axis, tightening positive).
    """
    position_w: tuple[float, float, float] = (0.0, 0.0, 0.3)
    yaw_rad: float = 0.0
    engaged_at_start: bool = True
    pitch_m: float = 0.00125           # ISO M8 coarse pitch
    length_m: float = 0.024            # M8×24
    head_height_m: float = 0.008       # ISO 4762 M8 head
    screw_kg: float = 0.016            # ISO 4762 M8×24, steel
    engage_force_n: float = 1.0        # chosen: push needed for the thread to catch
    running_torque_nm: float = 0.05    # chosen: torque to turn the screw at the first thread
    depth_torque_nm_per_m: float = 12.0   # chosen: +0.29 N·m over the 24 mm (thread-forming into the work)
    thread_friction_m: float = 0.00062    # μ r_m / cos 30°, μ = 0.15, r_m = 3.6 mm (M8 pitch diameter 7.19 mm)
    hold_torque_nm: float = 5.0
    capture_radius_m: float = 0.004
    capture_angle_rad: float = math.radians(10.0)

    weld_name = "screw_weld"
    mount_site = "screw_head"
    kind = "screw"

    def __post_init__(self):
        self.position_w = _check_point("ScrewFixture.position_w", self.position_w)
        for name in ("pitch_m", "length_m", "head_height_m", "screw_kg", "hold_torque_nm"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"ScrewFixture.{name}: must be > 0, got {getattr(self, name)!r}")
        for name in ("engage_force_n", "running_torque_nm", "depth_torque_nm_per_m", "thread_friction_m"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"ScrewFixture.{name}: must be ≥ 0, got {getattr(self, name)!r}")

    def _R_w_screw(self) -> np.ndarray:
        return rot_z(self.yaw_rad) @ rot_y(math.pi / 2)       # x_s = −z_w (into the work)

    def _head_top_w(self) -> np.ndarray:
        """Head top (where the bit sits) at depth 0: the screw's tip at the hole's mouth."""
        return np.asarray(self.position_w) + np.array([0.0, 0.0, self.length_m + self.head_height_m])

    def mjcf_parts(self, vehicle: Vehicle) -> MjcfParts:
        q = rot_to_quat(self._R_w_screw())
        x, y, z = self.position_w
        r_head, r_shank = 0.0065, 0.004
        i_ax = 0.5 * self.screw_kg * r_head**2
        i_tr = max(self.screw_kg * (3 * r_shank**2 + self.length_m**2) / 12, 0.5 * i_ax)   # ≥ ½ I_axis: physical
        L, h = self.length_m, self.head_height_m
        wb = f"""
    <body name="workpiece" pos="{f(x, y, z - 0.02)}">
      <geom name="workpiece" class="world" type="box" size="0.08 0.08 0.02"/>
    </body>
    <body name="screw" pos="{f(*self._head_top_w())}" quat="{f(*q)}">
      <joint name="screw_slide" type="slide" axis="1 0 0" range="0 {f(self.length_m)}" limited="true" solreflimit="0.002 1"/>
      <joint name="screw_turn" type="hinge" axis="1 0 0" frictionloss="{f(self.hold_torque_nm)}"/>
      <inertial pos="{f(h + L / 3, 0, 0)}" mass="{f(self.screw_kg)}" diaginertia="{f(i_ax, i_tr, i_tr)}"/>
      <geom name="screw_head" class="visual" type="cylinder" size="{f(r_head, h / 2)}" pos="{f(h / 2, 0, 0)}" quat="0.7071068 0 0.7071068 0"/>
      <geom name="screw_shank" class="visual" type="cylinder" size="{f(r_shank, L / 2)}" pos="{f(h + L / 2, 0, 0)}" quat="0.7071068 0 0.7071068 0"/>
      <site name="screw_head" size="0.003"/>
    </body>"""
        eq = (f'<weld name="screw_weld" site1="tool_tip" site2="screw_head" solref="0.002 1" '
              f'active="{"true" if self.engaged_at_start else "false"}"/>'
              f'<tendon name="screw_thread" tendon1="screw_thread" solref="0.002 1"/>')
        tendon = (f'<fixed name="screw_thread"><joint joint="screw_slide" coef="1"/>'
                  f'<joint joint="screw_turn" coef="{f(-self.pitch_m / (2 * math.pi))}"/></fixed>')
        sens = '<force name="screw_force" site="screw_head"/><torque name="screw_torque" site="screw_head"/>'
        return MjcfParts(worldbody=wb, equality=eq, sensor=sens, tendon=tendon)

    def start_pose(self, vehicle: Vehicle):
        if not self.engaged_at_start:
            return None
        from famdq_sitl.plant import StartPose
        R_we = self._R_w_screw()
        p_b = self._head_top_w() - R_we @ np.array([vehicle.geometry.tool_tip_x_m, 0.0, 0.0])
        return StartPose(tuple(p_b), rot_z(self.yaw_rad), -math.pi / 2)

    def bind(self, plant) -> None:
        super().bind(plant)
        m = plant.model
        self._f_adr = int(m.sensor("screw_force").adr[0])
        self._t_adr = int(m.sensor("screw_torque").adr[0])
        self._slide_q = int(m.jnt_qposadr[m.joint("screw_slide").id])
        self._turn_dof = int(m.jnt_dofadr[m.joint("screw_turn").id])
        self.friction_torque_nm = self.hold_torque_nm
        self.seated = False
        # Constraint conditioning (see the note at the top): the rows move the whole vehicle.
        d = plant.data
        bid = plant._bid
        axis = d.site_xmat[self._mount, 0::3]
        arm = d.xipos[bid] - d.site_xpos[self._mount]
        lever = np.linalg.norm(np.cross(arm, axis), axis=1)
        i_axis = sum(float(axis @ (d.ximat[b].reshape(3, 3) * m.body_inertia[b]) @ d.ximat[b].reshape(3, 3).T @ axis)
                     for b in bid) + float(m.body_mass[bid] @ lever**2)
        mass = float(m.body_mass[bid].sum()) + self.screw_kg
        self.axis_inertia_kgm2 = i_axis      # the vehicle's inertia about the screw axis (at bind time)
        c = self.pitch_m / (2 * math.pi)
        m.dof_invweight0[self._turn_dof] = 1.0 / i_axis
        m.dof_invweight0[int(m.jnt_dofadr[m.joint("screw_slide").id])] = 1.0 / mass
        m.tendon_invweight0[m.tendon("screw_thread").id] = 1.0 / mass + c * c / i_axis
        m.body_invweight0[m.body("screw").id] = (1.0 / mass, 1.0 / i_axis)   # the bit's weld rows

    def _bit_wrench(self, plant) -> tuple[float, float]:
        """Axial push (N, into the work) and torque about the axis (N·m) the bit applies to the screw."""
        d = plant.data
        if not d.eq_active[self._eq]:
            return 0.0, 0.0
        # The sensors read what the world (through slide, hinge and thread) gives the screw: the bit's
        # load with the sign flipped, plus the screw's own weight and inertia (16 g: < 0.2 N).
        return -float(d.sensordata[self._f_adr]), -float(d.sensordata[self._t_adr])

    def pre_chunk(self, plant, n_steps: int) -> None:
        self._try_capture(plant)
        axial, _ = self._bit_wrench(plant)
        depth = float(plant.data.qpos[self._slide_q])
        self.seated = depth >= self.length_m - SEAT_ZONE_M
        if self.seated:
            t_f = self.hold_torque_nm          # head on the work: the clamp load makes the torque climb steeply
        elif axial >= self.engage_force_n:
            t_f = self.running_torque_nm + self.depth_torque_nm_per_m * depth + self.thread_friction_m * axial
        else:
            t_f = self.hold_torque_nm
        self.friction_torque_nm = t_f
        plant.model.dof_frictionloss[self._turn_dof] = t_f

    def fill_truth(self, plant, tr) -> None:
        tr.fixture_kind = self.kind
        tr.docked = self.engaged(plant)
        axial, torque = self._bit_wrench(plant)
        tr.screw_depth_m = float(plant.data.qpos[self._slide_q])
        tr.screw_axial_force_n = axial
        tr.screw_torque_nm = torque
        tr.screw_seated = self.seated
