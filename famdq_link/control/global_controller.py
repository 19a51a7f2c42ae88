"""The global controller of the central computer (paper §IV-A; MODEL.md "Global controller"). Owner: H1.

One tick, `GlobalController.update(state, ref, dt_s) -> GlobalCommand`:
  1. position (control/position.py): f^w = M (a + g e3);  f^e = R_weᵀ f^w with the *current* EE attitude
     (+ ref.f_ff_e, the interaction force);
  2. pointing (control/pointing.py): τx^e, τz^e from the rod direction error (+ ref.tau_ff_e);
  3. allocation (famdq_link.allocation.allocate, closed form, vehicle limits, branch closest to the
     measured joint angles);
  4. module-1's driving torque τ_d1 (control/drive_torque.py) toward the allocation's θ1, plus the share
     `set_phase_inputs` gives of the moment the EE's weight exerts about the rod (its mass centre is off
     the axis; the paper's model omits it);
  5. per-module setpoints: R_wi,d = R_we R_y(θi) R_x(φi) (allocation's angles), thrust in N and
     normalised through the thrust curve, the constrained axis z_c in F_w (module-1: z_b = R_wb e3;
     module-2: the C-frame's z, R_wb R_y(θ2 − θ1) e3 with the measured angles), τ_d1 for module-1;
  6. the servo angle θ1 = twist_y(R_we,dᵀ R_wb), within the servo range.
Anti-windup across stages: when the allocation gives up force (vertical/lateral level scaled) the
position integrator holds; when it gives up torque (τx/τz levels), the pointing integrator holds.

Pure: no clock, no I/O; time enters only as dt_s (clamped to gains.timing.max_dt_s). Non-finite
state or reference → ValueError naming the field; every output is finite. `last` holds the
tick's intermediate values for telemetry (`TickDebug`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from math import hypot

import numpy as np

from famdq_link.allocation import Allocation, AllocationLimits, allocate_floats
from famdq_link.control.drive_torque import DriveTorque
from famdq_link.control.linalg3 import twist_y_tm
from famdq_link.control.pointing import PointingController, PointingOutput
from famdq_link.control.position import PositionController, PositionOutput
from famdq_link.control.reference import Reference
from famdq_link.gains import Gains
from famdq_link.state import GlobalCommand, ModuleSetpoint, VehicleState
from famdq_link.vehicle import Vehicle

_INF = math.inf


@dataclass(slots=True)
class TickDebug:
    """Intermediate values of one tick (for telemetry and tests)."""
    position: PositionOutput
    pointing: PointingOutput
    f_e: tuple[float, float, float]          # force demand in F_e, N (incl. ref.f_ff_e)
    tau_e: tuple[float, float, float]        # torque demand in F_e, N·m (τx, 0, τz; incl. ref.tau_ff_e)
    allocation: Allocation
    tau_d1_nm: float
    servo_limited: bool


def vehicle_inertias(vehicle: Vehicle) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(J_vehicle, J_frame_ee): principal inertias about O_b in F_b, kg·m², at hover (φ = 0, θ2 = θ1).

    J_vehicle is what the rod pointing turns about x_b and z_b: frame, EE, C-frame, and the
    modules as point masses at ±L y_b; a module's own inertia about x is left out (it hangs on a
    hinge about x), its inertia about z is in (module-1 is rigid to the frame about z_b, module-2
    to the C-frame about z_c). About y_b: frame + EE + module-1 (module-2 turns freely about y).
    J_frame_ee is frame + EE alone, what τ_d1 drives (module-1's own inertia is module-1's business).
    """
    m, L = vehicle.mass, vehicle.geometry.arm_length_m
    fx, fy, fz = m.frame_inertia_kgm2
    ex, ey, ez = m.end_effector_inertia_kgm2
    cx, _, cz = m.cframe_inertia_kgm2
    _, my, mz = m.module_inertia_kgm2
    arm = (2.0 * m.module_kg + m.cframe_kg) * L * L
    J = (fx + ex + cx + arm, fy + ey + my, fz + ez + cz + 2.0 * mz + arm)
    return J, (fx + ex, fy + ey, fz + ez)


def _finite_vec(name: str, v, n: int = 3) -> list:
    """v as a list of n finite floats, else ValueError naming the field (fast path for numpy arrays)."""
    try:
        a = v.tolist() if hasattr(v, "tolist") else [float(x) for x in v]
        total = 0.0
        for x in a:
            total += abs(x)            # nan or inf anywhere makes the sum non-finite
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected {n} numbers, got {v!r}") from None
    if len(a) != n:
        raise ValueError(f"{name}: expected {n} numbers, got {len(a)}")
    if not math.isfinite(total):
        raise ValueError(f"{name}: must be finite numbers, got {a}")
    return a


def _finite_mat(name: str, R) -> tuple:
    """R as a tuple of 3 row lists of finite floats, else ValueError naming the field."""
    try:
        rows = R.tolist() if hasattr(R, "tolist") else [[float(x) for x in r] for r in R]
        r0, r1, r2 = rows
        if len(r0) != 3 or len(r1) != 3 or len(r2) != 3:
            raise ValueError
        total = (abs(r0[0]) + abs(r0[1]) + abs(r0[2]) + abs(r1[0]) + abs(r1[1]) + abs(r1[2])
                 + abs(r2[0]) + abs(r2[1]) + abs(r2[2]))
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a 3×3 rotation matrix, got {R!r}") from None
    if not math.isfinite(total):
        raise ValueError(f"{name}: must be finite, got {rows}")
    if total < 1e-6:
        raise ValueError(f"{name}: is zero, not a rotation")
    return (r0, r1, r2)


class GlobalController:
    """Central controller of FAM-DQ: `GlobalController(vehicle, gains)`, `.reset()`, `.update(state, ref, dt_s)`."""

    def __init__(self, vehicle: Vehicle, gains: Gains):
        self.vehicle = vehicle
        self.gains = gains
        self.arm_length_m = vehicle.geometry.arm_length_m
        self.limits = AllocationLimits.from_vehicle(vehicle)
        self.inertia_b_kgm2, self.inertia_frame_ee_b_kgm2 = vehicle_inertias(vehicle)
        self.position = PositionController(vehicle.total_mass_kg, gains.position, gains.velocity)
        self.pointing = PointingController(gains.pointing, self.inertia_b_kgm2)
        self.drive = DriveTorque(gains.frame_pitch, self.inertia_frame_ee_b_kgm2, vehicle.ee_weight_moment_nm)
        self.ee_weight_share = 0.0         # set_phase_inputs
        self.servo_range_rad = max(0.0, vehicle.servo.range_rad - gains.servo.range_margin_rad)
        self.rotor_max_thrust_n = vehicle.rotor.max_thrust_n
        self._last_raw: tuple | TickDebug | None = None
        self.reset()

    def reset(self) -> None:
        """Forget integrators, filters and the previous tick (before a take-off, after a failsafe)."""
        self.position.reset()
        self.pointing.reset()
        self.drive.reset()
        self.last = None

    def set_phase_inputs(self, liftoff_ramp_mps3: float = 0.0, ee_weight_share: float = 0.0) -> None:
        """What the supervisor's phase changes in the loops, for the next ticks: the take-off's lift-off ramp
        of the vertical integrator (m/s³, 0 = none; control/position.py), and the share (0–1) of the EE weight's
        moment about the rod that τ_d1 feeds forward (control/drive_torque.py; 0 = the paper's τ_d1)."""
        self.position.integrator_ramp_z_mps3 = float(liftoff_ramp_mps3)
        self.ee_weight_share = min(1.0, max(0.0, float(ee_weight_share)))

    def update(self, state: VehicleState, ref: Reference, dt_s: float) -> GlobalCommand:
        """One controller tick: state estimate + reference → both modules' setpoints and the servo angle.

        state: `famdq_link.state.VehicleState` (F_w z up, rates in F_b); ref: `Reference`;
        dt_s: time since the previous tick, s (> 0; clamped to gains.timing.max_dt_s).
        """
        try:
            dt = float(dt_s)
        except (TypeError, ValueError):
            dt = math.nan
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt_s: must be finite and > 0 s, got {dt_s!r}")
        max_dt = self.gains.timing.max_dt_s
        if dt > max_dt:
            dt = max_dt
        inputs = _fast_inputs(state, ref)
        if inputs is None:                     # something is off: the per-field checks name it
            inputs = _checked_inputs(state, ref)
        p_w, v_w, omega_b, R_wb, R_we, phi, theta, p_ref, v_ref, a_ref, R_we_d, omega_ff, f_ff, tau_ff = inputs
        t_s = float(state.t_s) if math.isfinite(state.t_s) else 0.0
        th1, th2 = theta

        # 1. Position → force in the world, then in the current EE frame (f^e = R_weᵀ f^w).
        pos = self.position.update(p_w, v_w, p_ref, v_ref, a_ref, dt)
        fwx, fwy, fwz = pos.f_w
        (e00, e01, e02), (e10, e11, e12), (e20, e21, e22) = R_we
        f_e = (e00 * fwx + e10 * fwy + e20 * fwz, e01 * fwx + e11 * fwy + e21 * fwz,
               e02 * fwx + e12 * fwy + e22 * fwz)
        if f_ff is not None:                   # interaction force the EE should exert, F_e
            f_e = (f_e[0] + f_ff[0], f_e[1] + f_ff[1], f_e[2] + f_ff[2])
        # 2. Rod pointing → τx^e, τz^e (+ the reference's interaction torque).
        pt = self.pointing.update(R_wb, omega_b, R_we_d, th1, dt, omega_ff)
        tau_x, tau_z = pt.tau_x_e, pt.tau_z_e
        if tau_ff is not None:
            tau_x, tau_z = tau_x + tau_ff[0], tau_z + tau_ff[2]
        # 3. Allocation, branch closest to the measured joint angles.
        alloc = allocate_floats(f_e[0], f_e[1], f_e[2], tau_x, tau_z, self.arm_length_m, phi[0], th1, phi[1], th2,
                                self.limits)
        s_vert, s_lat, s_tx, s_tz = alloc.scale
        self.position.hold_integrator = s_vert < 1.0 or s_lat < 1.0
        self.pointing.hold_integrator = s_tx < 1.0 or s_tz < 1.0
        a_th1, a_th2 = alloc.theta_rad
        a_ph1, a_ph2 = alloc.phi_rad
        f1, f2 = alloc.thrust_n
        # 4. Module-1's driving torque toward the allocation's θ1, with the EE weight's moment about the rod.
        share = self.ee_weight_share
        if share > 0.0:
            tau_d1 = self.drive.update(a_th1, th1, phi[0], omega_b, dt, (e00, e10, e20),
                                       (R_wb[0][1], R_wb[1][1], R_wb[2][1]), share)
        else:
            tau_d1 = self.drive.update(a_th1, th1, phi[0], omega_b, dt)
        # 5. Setpoints: R_wi,d = R_we R_y(θi) R_x(φi); z_c in F_w (module-1: z_b = R_wb e3, module-2:
        #    R_wb R_y(θ2 − θ1) e3 = R_wb (sin Δ, 0, cos Δ)); thrust normalised through the thrust curve.
        (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = R_wb
        d = th2 - th1
        sd, cd = math.sin(d), math.cos(d)
        four_f_max = 4.0 * self.rotor_max_thrust_n      # = thrust_curve.normalized_from_newtons (f is finite)
        R_w1d, R_w2d = _module_attitudes(R_we, a_th1, a_ph1, a_th2, a_ph2)
        n1, n2 = f1 / four_f_max, f2 / four_f_max                  # within [0, 1] (= min(1, max(0, ·)))
        n1 = (n1 if n1 < 1.0 else 1.0) if n1 > 0.0 else 0.0
        n2 = (n2 if n2 < 1.0 else 1.0) if n2 > 0.0 else 0.0
        m1 = _setpoint(R_w1d, f1, n1, tau_d1, (b02, b12, b22))
        m2 = _setpoint(R_w2d, f2, n2, 0.0, (b00 * sd + b02 * cd, b10 * sd + b12 * cd, b20 * sd + b22 * cd))
        # 6. Servo: servo_command written out (twist_y(R_we,dᵀ R_wb) within ±range).
        servo = twist_y_tm(R_we_d, R_wb)
        lim = self.servo_range_rad
        servo_limited = servo < -lim or servo > lim
        if servo_limited:
            servo = -lim if servo < -lim else lim
        self.drive_axis_w = (b01, b11, b21)
        self._last_raw = (pos, pt, f_e, tau_x, tau_z, alloc, tau_d1, servo_limited)   # `last` on demand
        # `saturated` means what state.py says: the allocation gave up part of the wrench this tick
        # (the supervisor lands after saturation_s of it). The outer loops' own speed/rate limits are
        # normal operation (a long transfer runs at max_speed) and stay in `last.position/pointing`;
        # the f_min floor adds thrust rather than giving any up.
        gave_up = False
        for c in alloc.clipped:
            if not c.startswith("thrust_min"):
                gave_up = True
                break
        return GlobalCommand(t_s, (m1, m2), servo, gave_up)

    @property
    def last(self) -> TickDebug | None:
        """The last tick's intermediate values (None before the first tick and after `reset`), built when read."""
        raw = self._last_raw
        if raw is None:
            return None
        if type(raw) is tuple:
            pos, pt, f_e, tau_x, tau_z, alloc, tau_d1, servo_limited = raw
            raw = self._last_raw = TickDebug(position=pos, pointing=pt, f_e=f_e, tau_e=(tau_x, 0.0, tau_z),
                                             allocation=alloc, tau_d1_nm=tau_d1, servo_limited=servo_limited)
        return raw

    @last.setter
    def last(self, value: TickDebug | None) -> None:
        self._last_raw = value

_setpoint = ModuleSetpoint.from_floats    # the ndarrays only when someone reads them


def _module_attitudes(R_we, theta1: float, phi1: float, theta2: float, phi2: float) -> tuple:
    """(R_w1,d, R_w2,d) as row tuples: R_we R_y(θi) R_x(φi) (MODEL.md: R_i^w = R_e^w R_y(θi) R_x(φi)), R_we as rows."""
    (e00, e01, e02), (e10, e11, e12), (e20, e21, e22) = R_we
    cos, sin = math.cos, math.sin
    out = []
    for theta, phi in ((theta1, phi1), (theta2, phi2)):
        cp, sp, ct, st = cos(phi), sin(phi), cos(theta), sin(theta)
        ss, sc, cs, cc = st * sp, st * cp, ct * sp, ct * cp   # R_y R_x = [[ct, ss, sc], [0, cp, −sp], [−st, cs, cc]]
        out.append(((e00 * ct - e02 * st, e00 * ss + e01 * cp + e02 * cs, e00 * sc - e01 * sp + e02 * cc),
                    (e10 * ct - e12 * st, e10 * ss + e11 * cp + e12 * cs, e10 * sc - e11 * sp + e12 * cc),
                    (e20 * ct - e22 * st, e20 * ss + e21 * cp + e22 * cs, e20 * sc - e21 * sp + e22 * cc)))
    return out


def _seq(v):
    """A vector as a list of Python floats (ndarray fast path); unpacking it checks the length."""
    return v.tolist() if type(v) is np.ndarray else list(map(float, v))


def _fast_inputs(state, ref):
    """All controller inputs as plain floats, or None when any is malformed, non-finite or a zero matrix.

    One C-level `math.hypot` over the vectors and one per matrix replaces a check per field: NaN or
    ±inf anywhere makes the norm non-finite; a matrix norm ≥ 1e-6 implies its |entries| sum is too
    (what `_finite_mat` demands). None → `_checked_inputs` finds and names the culprit.
    """
    try:
        nd = np.ndarray                 # the ndarray fast path inlined (10 calls of _seq/_rows cost ≈ 0.6 µs)
        v = state.p_w
        px, py, pz = p_w = v.tolist() if type(v) is nd else _seq(v)
        v = state.v_w
        vx, vy, vz = v_w = v.tolist() if type(v) is nd else _seq(v)
        v = state.omega_b
        wx, wy, wz = omega_b = v.tolist() if type(v) is nd else _seq(v)
        v = state.phi_rad                # usually a tuple of two floats: taken as it is (float(x) is x)
        ph1, ph2 = phi = v if type(v) is tuple and len(v) == 2 and type(v[0]) is float and type(v[1]) is float \
            else _seq(v)
        v = state.theta_rad
        th1, th2 = theta = v if type(v) is tuple and len(v) == 2 and type(v[0]) is float and type(v[1]) is float \
            else _seq(v)
        v = ref.p_w
        rx, ry, rz = p_ref = v.tolist() if type(v) is nd else _seq(v)
        v = ref.v_w
        ux, uy, uz = v_ref = v.tolist() if type(v) is nd else _seq(v)
        v = ref.a_w
        ax, ay, az = a_ref = v.tolist() if type(v) is nd else _seq(v)
        v = state.R_wb
        (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = R_wb = v.tolist() if type(v) is nd else v
        v = state.R_we
        (e00, e01, e02), (e10, e11, e12), (e20, e21, e22) = R_we = v.tolist() if type(v) is nd else v
        v = ref.R_we
        (d00, d01, d02), (d10, d11, d12), (d20, d21, d22) = R_we_d = v.tolist() if type(v) is nd else v
        if not (hypot(px, py, pz, vx, vy, vz, wx, wy, wz, ph1, ph2, th1, th2, rx, ry, rz, ux, uy, uz, ax, ay, az)
                < _INF and 1e-6 <= hypot(b00, b01, b02, b10, b11, b12, b20, b21, b22) < _INF
                and 1e-6 <= hypot(e00, e01, e02, e10, e11, e12, e20, e21, e22) < _INF
                and 1e-6 <= hypot(d00, d01, d02, d10, d11, d12, d20, d21, d22) < _INF):
            return None
        omega_ff = ref.omega_we          # a Reference's fields (an object without them: AttributeError → None)
        if omega_ff is not None:
            fx_, fy_, fz_ = omega_ff = _seq(omega_ff)
            if not hypot(fx_, fy_, fz_) < _INF:
                return None
        f_ff = ref.f_ff_e
        if f_ff is not None:
            fx_, fy_, fz_ = f_ff = _seq(f_ff)
            if not hypot(fx_, fy_, fz_) < _INF:
                return None
        tau_ff = ref.tau_ff_e
        if tau_ff is not None:
            fx_, fy_, fz_ = tau_ff = _seq(tau_ff)
            if not hypot(fx_, fy_, fz_) < _INF:
                return None
    except (TypeError, ValueError, OverflowError, AttributeError):
        return None
    return p_w, v_w, omega_b, R_wb, R_we, phi, theta, p_ref, v_ref, a_ref, R_we_d, omega_ff, f_ff, tau_ff


def _checked_inputs(state, ref):
    """The same as `_fast_inputs`, field by field: ValueError naming the first bad field."""
    omega_ff = None if getattr(ref, "omega_we", None) is None else _finite_vec("ref.omega_we", ref.omega_we)
    f_ff = None if getattr(ref, "f_ff_e", None) is None else _finite_vec("ref.f_ff_e", ref.f_ff_e)
    tau_ff = None if getattr(ref, "tau_ff_e", None) is None else _finite_vec("ref.tau_ff_e", ref.tau_ff_e)
    return (_finite_vec("state.p_w", state.p_w), _finite_vec("state.v_w", state.v_w),
            _finite_vec("state.omega_b", state.omega_b), _finite_mat("state.R_wb", state.R_wb),
            _finite_mat("state.R_we", state.R_we), _finite_vec("state.phi_rad", state.phi_rad, 2),
            _finite_vec("state.theta_rad", state.theta_rad, 2), _finite_vec("ref.p_w", ref.p_w),
            _finite_vec("ref.v_w", ref.v_w), _finite_vec("ref.a_w", ref.a_w), _finite_mat("ref.R_we", ref.R_we),
            omega_ff, f_ff, tau_ff)
