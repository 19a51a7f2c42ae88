"""The MuJoCo plant of FAM-DQ: the truth the controller is tested against (MODEL.md "Bodies and joints").

Owner: H2 (SITL physics). Its physics is its own (sitl/mjcf.py builds the model from the Vehicle);
it never uses the controller's simplified wrench model or allocation.

    plant = Plant(vehicle, fixture=None, wind=None, seed=0)
    plant.set_rotor_commands(0, [u1, u2, u3, u4])   # module-1, normalised commands u ∈ [0, 1]
    plant.set_servo_target(theta1_rad)
    plant.step(4)                                   # 4 × 1 ms
    tr = plant.truth()                              # PlantTruth (poses, rates, joints, thrusts, contacts)

What is simulated beyond the rigid bodies and joints (friction, damping, limits from the Vehicle):
  * rotors: thrust curve f = f_max(fac·u² + (1−fac)·u) (thrust_curve.thrust_from_command, inlined, with the
    plant's own f_max, fac), first-order lag of the thrust with τ (MuJoCo filterexact), reaction torque −spin·k_m/k_f·f.
  * servo: slew-rate-limited setpoint at servo.speed_rad_s, stiff PD torque-limited to servo.max_torque_nm.
  * aerodynamics, relative to the wind's air velocity: linear drag −c·(m_b/M)·v_rel on every body at its
    centre of mass (sums to −c·v_rel for a translating vehicle, adds no moment about the CoM), and rotor
    induced drag −k_rd·f_module·(I − z zᵀ)·v_rel on each module at its rotor plane centre.
    Both are held constant over at most HOLD_STEPS physics steps (a zero-order hold of ≤ 5 ms).
  * contacts: feet and floor; `crashed` latches when a non-foot part touches the floor or the frame tilts
    beyond CRASH_TILT_RAD (its z_b more than 80° from world z).
"""

from __future__ import annotations

import logging
import math

import mujoco
import numpy as np

from famdq_link.frames import rot_to_quat, rot_z
from famdq_link.vehicle import Vehicle
from famdq_sitl.contact_gate import CONTACT_OFF, ContactGate
from famdq_sitl.mjcf import BODY_NAMES, REST_HEIGHT_M, PlantOverrides, build_mjcf
from famdq_sitl.plant_truth import _EE, _FRAME, _M1, _M2, BodyTruth, PlantTruth, StartPose  # noqa: F401
from famdq_sitl.wind import Wind, WindField

__all__ = ["Plant", "PlantOverrides", "PlantTruth", "BodyTruth", "StartPose", "CRASH_TILT_RAD", "HOLD_STEPS"]

_log = logging.getLogger("famdq_sitl.plant")
if mujoco.get_mju_user_warning() is None:
    # MuJoCo otherwise appends its warnings to MUJOCO_LOG.TXT in the working directory.
    mujoco.set_mju_user_warning(lambda msg: _log.warning("MuJoCo: %s", msg))
_BADQACC, _BADQVEL, _BADQPOS = (int(mujoco.mjtWarning.mjWARN_BADQACC), int(mujoco.mjtWarning.mjWARN_BADQVEL),
                                 int(mujoco.mjtWarning.mjWARN_BADQPOS))
START_PENETRATION_M = 2.1e-6          # feet start pressed in by their static compression: on the ground at t = 0
HOLD_STEPS = 5                       # physics steps per chunk between drag/servo/fixture updates
CRASH_TILT_RAD = math.radians(80.0)  # frame tilt beyond which the run counts as crashed
_COS_CRASH_TILT = math.cos(CRASH_TILT_RAD)
_XBODY = mujoco.mjtObj.mjOBJ_XBODY


class Plant:
    """The simulated vehicle. Time advances only through `step`; nothing here reads a clock.

    vehicle: the plant's Vehicle (may differ from the controller's); overrides: PlantOverrides (plant only);
    fixture: TorqueDock / ScrewFixture or None (one instance per plant: it binds to this model); wind: Wind or
    None; seed: seeds the gusts; timestep_s: physics step, s. Start: resting on the feet at start_xy_m (m) and
    heading start_yaw_rad (rad), or level at height start_z_m (O_b, m) when given; a fixture engaged at the
    start places the vehicle itself (the start_* arguments are then ignored).
    """

    def __init__(self, vehicle: Vehicle, *, overrides: PlantOverrides | None = None, fixture=None,
                 wind: Wind | None = None, seed: int = 0, timestep_s: float = 0.001,
                 start_xy_m=(0.0, 0.0), start_yaw_rad: float = 0.0, start_z_m: float | None = None):
        if not (math.isfinite(timestep_s) and 1e-5 <= timestep_s <= 0.01):
            raise ValueError(f"Plant timestep_s: must be in [1e-5, 0.01] s, got {timestep_s!r}")
        start_values = (*start_xy_m, start_yaw_rad) + (() if start_z_m is None else (start_z_m,))
        if len(start_xy_m) != 2 or not all(math.isfinite(float(x)) for x in start_values):
            raise ValueError(f"Plant start pose: start_xy_m (2 numbers), start_yaw_rad and start_z_m must be finite, "
                             f"got {start_xy_m!r}, {start_yaw_rad!r}, {start_z_m!r}")
        self.vehicle = vehicle
        self.overrides = overrides or PlantOverrides()
        self.fixture = fixture
        self.xml = build_mjcf(vehicle, self.overrides, fixture, timestep_s)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        m, d = self.model, self.data
        self.dt_s = float(m.opt.timestep)
        # MjData's arrays are fixed buffers: keep the views (each attribute access builds a new wrapper).
        self._act, self._ctrl, self._sens = d.act, d.ctrl, d.sensordata
        self._xpos, self._xmat, self._xipos, self._cvel = d.xpos, d.xmat, d.xipos, d.cvel
        self._xfrc, self._subtree_linvel = d.xfrc_applied, d.subtree_linvel
        # Views the hot paths read (made once: slicing and reshaping cost more than the reads).
        self._touch, self._act8, self._act24 = d.sensordata[:8], d.act[:8], d.act[:8].reshape(2, 4)
        self._vel_sens = d.sensordata[8:38].reshape(2, 5, 3)
        self._warn = (d.warning[_BADQACC], d.warning[_BADQVEL], d.warning[_BADQPOS])
        self._wind = WindField(wind, seed)

        name = lambda kind, n: mujoco.mj_name2id(m, kind, n)  # noqa: E731
        self._bid = np.array([name(mujoco.mjtObj.mjOBJ_BODY, b) for b in BODY_NAMES])
        self._frame_id = int(self._bid[_FRAME])
        self._module_bids = (int(self._bid[_M1]), int(self._bid[_M2]))
        joints = ("phi1", "servo", "cframe", "phi2")
        self._jq = {j: int(m.jnt_qposadr[name(mujoco.mjtObj.mjOBJ_JOINT, j)]) for j in joints}
        self._jqs = np.array([self._jq[j] for j in joints])
        self._jdofs = np.array([m.jnt_dofadr[name(mujoco.mjtObj.mjOBJ_JOINT, j)] for j in joints])
        self._servo_act = int(m.actuator_actadr[name(mujoco.mjtObj.mjOBJ_ACTUATOR, "servo")])
        self._servo_ctrl = name(mujoco.mjtObj.mjOBJ_ACTUATOR, "servo")
        assert list(m.actuator_actadr[:8]) == list(range(8)), "rotor activations must be act[0:8]"
        assert m.sensor("frame_v_w").adr[0] == 8 and m.sensor("module2_accel").adr[0] == 41, \
            "vehicle sensors must come first (feet, then velocities)"

        # Aerodynamic coefficients (plant's own, scaled by the overrides).
        aero = vehicle.aero
        self._rotor_drag = aero.rotor_drag_per_mps * self.overrides.drag_scale
        self._f_max = self.overrides.rotor_max_thrust_n(vehicle)
        self._fac = self.overrides.rotor_fac(vehicle)
        self._servo_speed = vehicle.servo.speed_rad_s * self.overrides.servo_speed_scale
        self._servo_range = vehicle.servo.range_rad
        self._u = np.zeros(8)

        # Geom classes for contact bookkeeping: 1 = foot, 2 = any other vehicle geom, 0 = world/fixture.
        self._floor = name(mujoco.mjtObj.mjOBJ_GEOM, "floor")
        # Collision pass off while nothing can reach the floor (contact_gate.py; never with a fixture).
        self._gate = None if fixture is not None else \
            ContactGate.for_model(m, self._floor, name(mujoco.mjtObj.mjOBJ_JOINT, "root"))
        self._opt, self._qpos, self._qvel = m.opt, d.qpos, d.qvel
        self._gate_open, self._gate_edits = False, 0     # decided at each _slow_update for its HOLD_STEPS
        vehicle_bodies = set(int(b) for b in self._bid)
        cls = np.zeros(m.ngeom, dtype=np.int8)
        for g in range(m.ngeom):
            if int(m.geom_bodyid[g]) in vehicle_bodies and m.geom_contype[g]:
                gname = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
                cls[g] = 1 if "_foot" in gname else 2
        self._geom_class = cls
        self._hull_geoms = frozenset(int(g) for g in np.nonzero(cls == 2)[0])
        # Vehicle bodies are contiguous in tree order (frame, module1, cframe, module2, end_effector).
        self._tree0 = self._frame_id
        tree_masses = m.body_mass[self._tree0:self._tree0 + 5]
        assert set(range(self._tree0, self._tree0 + 5)) == set(int(b) for b in self._bid)
        self._lin_drag_tree = -(aero.drag_n_per_mps * self.overrides.drag_scale) * tree_masses / tree_masses.sum()
        self._lin_drag_tree_l = self._lin_drag_tree.tolist()
        self._module_rows = ((int(self._bid[_M1]), 0), (int(self._bid[_M2]), 4))
        self._mocap_rows = tuple((n, int(self._bid[i]) - self._tree0) for n, i in
                                 (("frame", _FRAME), ("module1", _M1), ("module2", _M2), ("end_effector", _EE)))
        self._geom_names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}" for g in range(m.ngeom)]
        self._vel6 = np.zeros(6)

        self.crashed = False
        self.crash_reason = ""
        self.bad_command_count = 0   # non-finite rotor commands or servo targets (treated as 0 / ignored)
        self._kin_time = -1.0
        self._n_steps = 0                 # physics steps taken (the truth cache's clock: MuJoCo may reset d.time)
        self._n_edits = 0                 # state edits outside step (joint placement, motor settling)
        self._truth_key: tuple[int, int] | None = None
        self._truth: PlantTruth | None = None
        self._since_update = HOLD_STEPS   # forces an update before the first step
        self._last_update_t = 0.0

        start = fixture.start_pose(vehicle) if fixture is not None and hasattr(fixture, "start_pose") else None
        if start is None:
            z = REST_HEIGHT_M - START_PENETRATION_M if start_z_m is None else float(start_z_m)
            start = StartPose((float(start_xy_m[0]), float(start_xy_m[1]), z), rot_z(float(start_yaw_rad)), 0.0)
        rq = int(m.jnt_qposadr[name(mujoco.mjtObj.mjOBJ_JOINT, "root")])   # fixtures' joints may come first
        d.qpos[rq:rq + 3] = start.p_w
        d.qpos[rq + 3:rq + 7] = rot_to_quat(np.asarray(start.R_wb, dtype=float))
        d.qpos[self._jq["servo"]] = start.servo_rad
        d.act[self._servo_act] = start.servo_rad
        self._servo_target = float(start.servo_rad)
        mujoco.mj_forward(m, d)
        if fixture is not None:
            fixture.bind(self)
            mujoco.mj_forward(m, d)
        self._kin_time = d.time

    # ---- commands ------------------------------------------------------------------------------
    def set_rotor_commands(self, module_index: int, u4) -> None:
        """Normalised rotor commands u ∈ [0, 1] (clipped) of module `module_index` (0 = module-1, 1 = module-2),
        in rotor_xy_m order. The target thrust follows the plant's thrust curve; the actual thrust lags it
        by τ. A non-finite command stops that rotor (target 0) and counts in `bad_command_count`."""
        if module_index not in (0, 1):
            raise IndexError(f"module_index must be 0 or 1, got {module_index!r}")
        if len(u4) != 4:
            raise ValueError(f"expected 4 rotor commands, got {len(u4)}")
        # Plain floats: 4 numbers through numpy cost more than the arithmetic (called at 2 × 250 Hz).
        s = 4 * module_index
        f_max, fac = self._f_max, self._fac
        if isinstance(u4, np.ndarray):
            a, b, c, e = u4.tolist()
        else:
            a, b, c, e = u4
            a, b, c, e = float(a), float(b), float(c), float(e)
        if not math.isfinite(a + b + c + e):       # a NaN/Inf poisons the sum: only then look at each value
            bad = [not math.isfinite(u) for u in (a, b, c, e)]
            self.bad_command_count += sum(bad)
            a, b, c, e = (0.0 if x else u for u, x in zip((a, b, c, e), bad))
        a = 0.0 if a < 0.0 else (1.0 if a > 1.0 else a)      # unrolled: a loop or comprehension costs more here
        b = 0.0 if b < 0.0 else (1.0 if b > 1.0 else b)
        c = 0.0 if c < 0.0 else (1.0 if c > 1.0 else c)
        e = 0.0 if e < 0.0 else (1.0 if e > 1.0 else e)
        lin = 1.0 - fac                            # thrust_curve.thrust_from_command
        self._u[s:s + 4] = (a, b, c, e)
        self._ctrl[s:s + 4] = (f_max * (fac * a * a + lin * a), f_max * (fac * b * b + lin * b),
                               f_max * (fac * c * c + lin * c), f_max * (fac * e * e + lin * e))

    def set_servo_target(self, angle_rad: float) -> None:
        """Servo target θ1, rad (clipped to ±range). The setpoint slews toward it at the servo's speed.
        A non-finite target is ignored (the servo holds) and counted."""
        a = float(angle_rad)
        if not math.isfinite(a):
            self.bad_command_count += 1
            return
        self._servo_target = min(self._servo_range, max(-self._servo_range, a))

    def set_joint_angle(self, joint: str, angle_rad: float) -> None:
        """Place a joint ("phi1", "servo", "cframe", "phi2") at an angle, rad, at rest (initial conditions of a
        scenario or test). The servo's setpoint and target move with it, so it holds there."""
        if joint not in self._jq:
            raise KeyError(f"unknown joint {joint!r}; expected one of {sorted(self._jq)}")
        a = float(angle_rad)
        if not math.isfinite(a):
            raise ValueError(f"joint angle of {joint} must be finite, got {angle_rad!r}")
        d = self.data
        d.qpos[self._jq[joint]] = a
        d.qvel[self.model.jnt_dofadr[self.model.joint(joint).id]] = 0.0
        if joint == "servo":
            d.act[self._servo_act] = a
            self._servo_target = a
        mujoco.mj_forward(self.model, d)
        self._kin_time = d.time
        self._n_edits += 1

    def settle_motors(self) -> None:
        """Set every rotor's actual thrust to its target at once (motors already spun up; for start-ups and tests)."""
        self.data.act[:8] = self.data.ctrl[:8]
        self._n_edits += 1

    # ---- time --------------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        return float(self.data.time)

    def step(self, n: int = 1) -> None:
        """Advance n physics steps (mujoco.mj_step with nstep in C between updates). Commands hold; drag,
        wind, fixture laws and the crash check update every HOLD_STEPS steps, the servo slew at every call."""
        m, d = self.model, self.data
        act, ctrl, sa, speed = self._act, self._ctrl, self._servo_act, self._servo_speed
        left = int(n)
        while left > 0:
            if self._since_update >= HOLD_STEPS:
                self._slow_update()
            k = HOLD_STEPS - self._since_update
            if left < k:
                k = left
            # Slew: a setpoint velocity that lands exactly on the target after k steps, or full speed.
            vel = (self._servo_target - float(act[sa])) / (k * self.dt_s)
            ctrl[self._servo_ctrl] = vel if -speed < vel < speed else math.copysign(speed, vel)
            if self._gate_open and self._gate_edits == self._n_edits:     # no joint placed since the decision
                flags = self._opt.disableflags
                self._opt.disableflags = flags | CONTACT_OFF
                try:
                    mujoco.mj_step(m, d, nstep=k)
                finally:
                    self._opt.disableflags = flags
            else:
                mujoco.mj_step(m, d, nstep=k)
            self._n_steps += k
            self._since_update += k
            left -= k

    def _slow_update(self) -> None:
        """Every HOLD_STEPS steps: crash check, wind, aerodynamic forces, fixture law (zero-order hold)."""
        t = self.data.time
        self._refresh_kinematics()
        if not self.crashed:
            self._check_crash()
            w_acc, w_vel, w_pos = self._warn
            if t < self._last_update_t or w_acc.number or w_vel.number or w_pos.number:
                # MuJoCo found NaN/huge qpos, qvel or qacc and reset the state (and its clock) to the defaults.
                self.crashed = True
                self.crash_reason = f"physics diverged after t={self._last_update_t:.3f} s (MuJoCo reset the state)"
        if t > self._last_update_t:
            self._wind.advance(t - self._last_update_t)
        self._last_update_t = t
        self._apply_aero()
        # The collision pass may be off for the HOLD_STEPS until the next update (contact_gate.py).
        self._gate_open = self._gate is not None and self._gate.free(self._qpos, self._qvel, HOLD_STEPS * self.dt_s)
        self._gate_edits = self._n_edits
        if self.fixture is not None:
            self.fixture.pre_chunk(self, HOLD_STEPS)
        self._since_update = 0

    # ---- internals ---------------------------------------------------------------------------
    def _refresh_kinematics(self) -> None:
        """Bring positions and velocities (xpos, xmat, cvel, …) up to the current qpos, qvel (mj_step leaves
        them one step old). Pure function of the state: calling it never changes the simulation."""
        d = self.data
        t = d.time
        if self._kin_time != t:
            m = self.model
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            mujoco.mj_comVel(m, d)
            self._kin_time = t

    def _apply_aero(self) -> None:
        """Drag forces into xfrc_applied (world frame, at each body's CoM), held until the next update.

        Linear drag −c·(v_cm − air) of the whole vehicle, shared by mass (each body gets m_b/M of it, so it acts
        at the vehicle's CoM); rotor induced drag −k_rd·f_i·(I − z_i z_iᵀ)(v_i − air) on module i at its rotor
        plane centre (the module origin), f_i the sum of its four actual thrusts. Written with plain floats:
        this runs at 200 Hz and numpy's per-call overhead exceeds the arithmetic."""
        m, d = self.model, self.data
        ax, ay, az = self._wind.velocity_w().tolist()
        mujoco.mj_subtreeVel(m, d)
        vx, vy, vz = self._subtree_linvel[self._frame_id].tolist()
        rx, ry, rz = vx - ax, vy - ay, vz - az
        # One row of 6 floats per vehicle body (force, torque), written to xfrc_applied in one assignment:
        # numpy element reads and in-place element updates cost more than the arithmetic here.
        rows = [[c * rx, c * ry, c * rz, 0.0, 0.0, 0.0] for c in self._lin_drag_tree_l]
        if self._rotor_drag > 0.0:
            act = self._act8.tolist()
            xmat, xpos, xipos = self._xmat, self._xpos, self._xipos
            v6 = self._vel6
            for b, s in self._module_rows:
                f_i = act[s] + act[s + 1] + act[s + 2] + act[s + 3]
                if f_i <= 0.0:
                    continue
                mujoco.mj_objectVelocity(m, d, _XBODY, b, v6, 0)
                _, _, _, wx, wy, wz = v6.tolist()
                _, _, zx, _, _, zy, _, _, zz = xmat[b].tolist()         # z_i = third column of R_wi
                ux, uy, uz = wx - ax, wy - ay, wz - az
                dot = zx * ux + zy * uy + zz * uz
                c = -self._rotor_drag * f_i
                fx, fy, fz = c * (ux - zx * dot), c * (uy - zy * dot), c * (uz - zz * dot)
                (ox, oy, oz), (ix, iy, iz) = xpos[b].tolist(), xipos[b].tolist()
                px, py, pz = ox - ix, oy - iy, oz - iz                   # CoM → rotor plane centre
                row = rows[b - self._tree0]
                row[0] += fx
                row[1] += fy
                row[2] += fz
                row[3:] = (py * fz - pz * fy, pz * fx - px * fz, px * fy - py * fx)
        self._xfrc[self._tree0:self._tree0 + 5] = rows       # the vehicle's rows

    def _check_crash(self) -> None:
        d = self.data
        if d.xmat[self._frame_id, 8] < _COS_CRASH_TILT:
            self.crashed, self.crash_reason = True, f"tilt > {math.degrees(CRASH_TILT_RAD):.0f}° at t={d.time:.3f} s"
            return
        n = d.ncon
        if not n:
            return
        floor, hull = self._floor, self._hull_geoms
        for g1, g2 in d.contact.geom[:n].tolist():
            part = g2 if g1 == floor else (g1 if g2 == floor else -1)
            if part in hull:
                self.crashed = True
                self.crash_reason = f"{self._geom_names[part]} touched the floor at t={d.time:.3f} s"
                return

    def _ground(self) -> tuple[bool, float]:
        """Feet touch sensors (sensordata[0:8], N): whether a foot carries load and the total normal force."""
        f = float(self._touch.sum())
        return f > 0.0, f

    # ---- truth -------------------------------------------------------------------------------
    def truth(self) -> PlantTruth:
        """The plant's state now (copies of MuJoCo's arrays). Contact and fixture forces are those of the
        last physics step. Asked again before the plant steps, it returns the same snapshot (treat it as
        read-only): the lock-step loop asks at the mocap capture and at the controller tick."""
        key = (self._n_steps, self._n_edits)
        if key == self._truth_key:
            return self._truth
        self._refresh_kinematics()
        d = self.data
        bid = self._bid
        p = self._xpos[bid]
        R = self._xmat[bid].reshape(5, 3, 3)
        mujoco.mj_sensorVel(self.model, d)        # framelinvel / frameangvel sensors at the current state
        vel = self._vel_sens.copy()   # one copy; v and ω are its halves (p, R: fancy-index copies)
        v, omega_b = vel[0], vel[1]
        phi1, th1, cf, phi2 = d.qpos[self._jqs].tolist()
        on_ground, f_ground = self._ground()
        act = self._act
        tr = PlantTruth(
            t_s=float(d.time), p_w=p, R_w=R, v_w=v, omega_body=omega_b,
            phi1=phi1, theta1=th1, cframe=cf, phi2=phi2, theta2=th1 + cf,
            servo_setpoint_rad=float(act[self._servo_act]),
            rotor_thrust_n=self._act24.copy(),
            on_ground=on_ground, ground_force_n=f_ground,
            crashed=self.crashed, crash_reason=self.crash_reason)
        if self.fixture is not None:
            self.fixture.fill_truth(self, tr)
        self._truth_key, self._truth = key, tr
        return tr

    def mocap_poses(self) -> dict:
        """The mocap rigid bodies now, as plain floats for the mocap emulator: name → (p_w [x, y, z] m,
        R_w body → world as nested lists 3×3) for frame, module1, module2, end_effector (lockstep.truth_poses
        of a PlantTruth, without building one)."""
        self._refresh_kinematics()
        t0 = self._tree0
        p = self._xpos[t0:t0 + 5].tolist()          # the vehicle's bodies are contiguous (a slice, not a gather)
        r = self._xmat[t0:t0 + 5].tolist()
        out = {}
        for name, b in self._mocap_rows:
            m = r[b]
            out[name] = (p[b], [m[0:3], m[3:6], m[6:9]])
        return out

    def imu(self, module_index: int) -> tuple[np.ndarray, np.ndarray]:
        """True attitude R_wi (module FLU → world z up) and body rates ω_i in F_i (rad/s) of module i (0 or 1)."""
        if module_index not in (0, 1):
            raise IndexError(f"module_index must be 0 or 1, got {module_index!r}")
        self._refresh_kinematics()
        b = self._bid[_M1 if module_index == 0 else _M2]
        R = self.data.xmat[b].reshape(3, 3).copy()
        return R, R.T @ self.data.cvel[b, :3]

    def imu_lists(self, module_index: int) -> tuple[list, list]:
        """`imu` as plain floats for the 250 Hz lock-step path: (R_wi as nested lists 3×3, ω_i as 3 floats)."""
        if module_index not in (0, 1):
            raise IndexError(f"module_index must be 0 or 1, got {module_index!r}")
        self._refresh_kinematics()
        b = self._module_bids[module_index]
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = self._xmat[b].tolist()
        wx, wy, wz = self._cvel[b, :3].tolist()    # angular velocity, world frame
        return ([[r00, r01, r02], [r10, r11, r12], [r20, r21, r22]],
                [r00 * wx + r10 * wy + r20 * wz, r01 * wx + r11 * wy + r21 * wz, r02 * wx + r12 * wy + r22 * wz])

    def module_motion(self, module_index: int) -> tuple[tuple, tuple]:
        """(p_w, v_w): position (m) and velocity (m/s) of module i's body origin (0 or 1), z-up world, plain floats —
        what a module's estimator tracks (Land: fc_land, fc_land_hold). MuJoCo's cvel is the body's spatial velocity
        at its tree's centre of mass c: v_o = v_c + ω × (o − c)."""
        if module_index not in (0, 1):
            raise IndexError(f"module_index must be 0 or 1, got {module_index!r}")
        self._refresh_kinematics()
        b = self._module_bids[module_index]
        wx, wy, wz, vx, vy, vz = self._cvel[b].tolist()
        ox, oy, oz = self._xpos[b].tolist()
        cx, cy, cz = self.data.subtree_com[self._tree0].tolist()
        rx, ry, rz = ox - cx, oy - cy, oz - cz
        return (ox, oy, oz), (vx + wy * rz - wz * ry, vy + wz * rx - wx * rz, vz + wx * ry - wy * rx)

    def specific_force(self, module_index: int) -> np.ndarray:
        """Accelerometer of module i (0 or 1): specific force (acceleration minus gravity) in F_i, m/s², at rest
        [0, 0, +g]. From the last physics step's dynamics (≤ 1 step old)."""
        if module_index not in (0, 1):
            raise IndexError(f"module_index must be 0 or 1, got {module_index!r}")
        a = 38 + 3 * module_index
        return self.data.sensordata[a:a + 3].copy()

    def kinematic_truth(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles and rates [φ1, θ1 (servo), cframe, φ2] (rad, rad/s)."""
        d = self.data
        return d.qpos[self._jqs].copy(), d.qvel[self._jdofs].copy()

    @property
    def rotor_commands(self) -> np.ndarray:
        """The last normalised commands (2, 4)."""
        return self._u.reshape(2, 4).copy()

    @property
    def wind_w_mps(self) -> np.ndarray:
        return self._wind.velocity_w().copy()
