"""GlobalController (famdq_link.control): hover equilibrium, setpoint mapping, τ_d1, refusal of bad input."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from famdq_link.control import GlobalController, Reference, vehicle_inertias
from famdq_link.frames import rot_x, rot_y, rot_z
from famdq_link.gains import load_gains
from famdq_link.model import wrench
from famdq_link.state import VehicleState
from famdq_link.thrust_curve import normalized_from_newtons
from famdq_link.vehicle import load_vehicle

VEHICLE = load_vehicle()
GAINS = load_gains()
W = VEHICLE.weight_n
L = VEHICLE.geometry.arm_length_m
EE_MOMENT = VEHICLE.mass.end_effector_kg * 9.81 * VEHICLE.mass.end_effector_cg_x_m   # ≈ 0.0196 N·m


def _state(p=(0, 0, 1), v=(0, 0, 0), R_we=None, theta=(0.0, 0.0), phi=(0.0, 0.0), omega=(0, 0, 0)):
    R_we = np.eye(3) if R_we is None else np.asarray(R_we, float)
    return VehicleState(t_s=1.0, p_w=np.array(p, float), v_w=np.array(v, float), R_wb=R_we @ rot_y(theta[0]),
                        omega_b=np.array(omega, float), R_we=R_we, phi_rad=tuple(phi), theta_rad=tuple(theta))


def test_hover_equilibrium():
    c = GlobalController(VEHICLE, GAINS)
    cmd = c.update(_state(), Reference.hover((0, 0, 1)), 0.005)
    m1, m2 = cmd.modules
    assert m1.thrust_n + m2.thrust_n == pytest.approx(W, abs=1e-12)
    assert m1.thrust_n == pytest.approx(W / 2, abs=1e-12) and m2.thrust_n == pytest.approx(W / 2, abs=1e-12)
    for m in cmd.modules:
        np.testing.assert_allclose(m.R_wi_d, np.eye(3), atol=1e-12)
        assert m.thrust_norm == pytest.approx(normalized_from_newtons(W / 2, VEHICLE.rotor.max_thrust_n))
        np.testing.assert_allclose(m.z_c_w, [0, 0, 1], atol=1e-15)
    assert m1.tau_ff_nm == 0.0 and m2.tau_ff_nm == 0.0      # the paper's τ_d1: nothing for the EE's weight …
    c.set_phase_inputs(ee_weight_share=1.0)                  # … unless asked (around lift-off: liftoff.py)
    m1 = c.update(_state(), Reference.hover((0, 0, 1)), 0.005).modules[0]
    assert m1.tau_ff_nm == pytest.approx(-EE_MOMENT, abs=1e-15)     # its mass centre ahead of the rod: nose down
    assert cmd.servo_angle_rad == 0.0 and not cmd.saturated and cmd.t_s == 1.0


@settings(max_examples=200, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(-1.0, 1.0))
def test_hover_with_any_ee_attitude_keeps_the_world_thrust_vertical(yaw, roll, pitch, servo):
    # At the reference, at rest, the EE held at its desired attitude: the modules together push
    # exactly the weight straight up in the world, whatever the EE attitude and the servo angle.
    R_we = rot_z(yaw) @ rot_x(roll) @ rot_y(pitch)
    c = GlobalController(VEHICLE, GAINS)
    ref = Reference.hover((0, 0, 1), R_we)
    cmd = c.update(_state(R_we=R_we, theta=(servo, servo)), ref, 0.005)
    total = sum(m.thrust_n * np.asarray(m.R_wi_d)[:, 2] for m in cmd.modules)
    np.testing.assert_allclose(total, [0, 0, W], atol=1e-9)
    # The rod already points where it should: no torque demand, equal thrusts.
    assert cmd.modules[0].thrust_n == pytest.approx(W / 2, abs=1e-9)
    assert cmd.modules[1].thrust_n == pytest.approx(W / 2, abs=1e-9)
    # The servo holds the measured angle (the frame is where the EE needs it).
    assert cmd.servo_angle_rad == pytest.approx(servo, abs=1e-9)


def test_setpoints_realise_the_allocated_wrench():
    c = GlobalController(VEHICLE, GAINS)
    R_we = rot_z(0.4) @ rot_x(0.1)
    ref = Reference(p_w=np.array([0.1, -0.05, 1.02]), v_w=np.array([0.2, 0.0, 0.0]), a_w=np.array([0.5, 0.3, 0.0]),
                    R_we=rot_z(0.5) @ rot_x(0.15))
    state = _state(p=(0, 0, 1), v=(0.1, 0.05, 0.0), R_we=R_we, theta=(0.2, 0.25), phi=(0.05, 0.04),
                   omega=(0.1, -0.2, 0.3))
    cmd = c.update(state, ref, 0.005)
    dbg = c.last
    a = dbg.allocation
    # Each module's desired attitude is R_we R_y(θi) R_x(φi) with the allocation's angles.
    for i, m in enumerate(cmd.modules):
        np.testing.assert_allclose(m.R_wi_d, R_we @ rot_y(a.theta_rad[i]) @ rot_x(a.phi_rad[i]), atol=1e-12)
        assert m.thrust_n == a.thrust_n[i]
    # Their thrusts, back in F_e, give the demanded force and torques (nothing saturated here).
    assert not cmd.saturated
    f_e, tau_e = wrench(a.thrust_n, a.phi_rad, a.theta_rad, L)
    np.testing.assert_allclose(f_e, dbg.f_e, atol=1e-9)
    np.testing.assert_allclose([tau_e[0], tau_e[2]], [dbg.pointing.tau_x_e, dbg.pointing.tau_z_e], atol=1e-9)
    # f^e = R_weᵀ f^w.
    np.testing.assert_allclose(R_we @ np.array(dbg.f_e), dbg.position.f_w, atol=1e-12)
    # Constrained axes: module-1 z_b, module-2 the C-frame z = R_wb R_y(θ2 − θ1) e3.
    R_wb = state.R_wb
    np.testing.assert_allclose(cmd.modules[0].z_c_w, R_wb[:, 2], atol=1e-12)
    np.testing.assert_allclose(cmd.modules[1].z_c_w, (R_wb @ rot_y(0.05))[:, 2], atol=1e-12)


def test_drive_torque_follows_the_pitch_error_and_the_constraint_term():
    c = GlobalController(VEHICLE, GAINS)
    Jx, Jy, Jz = vehicle_inertias(VEHICLE)[1]
    fp = GAINS.frame_pitch
    # At hover with θ1 measured 0.05 rad below what the allocation wants (θ1,d = 0 at hover):
    cmd = c.update(_state(theta=(0.05, 0.05)), Reference.hover((0, 0, 1)), 0.005)
    theta1_d = c.last.allocation.theta_rad[0]
    assert cmd.modules[0].tau_ff_nm == pytest.approx(Jy * fp.kp_per_s2 * (theta1_d - 0.05), rel=1e-9)
    assert cmd.modules[0].tau_ff_nm < 0.0
    # The −ω_z φ̇1 term: φ1 moving at 1 rad/s with ω_z = 0.5 rad/s.
    c.reset()
    dt = 0.005
    for k in range(200):                      # let the φ̇1 filter settle
        cmd = c.update(_state(phi=(0.001 * k * 200 * dt, 0.0), omega=(0, 0, 0.5)), Reference.hover((0, 0, 1)), dt)
    assert c.drive.phi1_rate_rad_s == pytest.approx(0.2, rel=1e-3)
    theta1_d = c.last.allocation.theta_rad[0]
    expected = Jy * (fp.kp_per_s2 * theta1_d - 0.5 * c.drive.phi1_rate_rad_s)
    assert cmd.modules[0].tau_ff_nm == pytest.approx(expected, rel=1e-6)


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.0])
@pytest.mark.parametrize("pitch", [0.0, 0.4, -1.0, math.pi / 2])
def test_drive_torque_holds_the_ee_weight_about_the_rod(yaw, pitch):
    """τ_d1's gravity part (when fed: ee_weight_share) is −m_EE g x_cg cos(EE pitch) about the rod whatever the
    heading: the EE's mass centre lies along x_e, its weight's lever about the rod is its horizontal distance;
    pointing straight down (pitch 90°) it has none. Closed form against the controller, the frame-pitch PD
    term (the allocation's θ1,d against θ1 = 0) taken out."""
    c = GlobalController(VEHICLE, GAINS)
    c.set_phase_inputs(ee_weight_share=1.0)
    R_we = rot_z(yaw) @ rot_y(pitch)
    cmd = c.update(_state(R_we=R_we), Reference.hover((0, 0, 1), R_we), 0.005)
    theta1_d = c.last.allocation.theta_rad[0]
    Jy = vehicle_inertias(VEHICLE)[1][1]
    pd = Jy * GAINS.frame_pitch.kp_per_s2 * math.atan2(math.sin(theta1_d), math.cos(theta1_d))
    assert cmd.modules[0].tau_ff_nm - pd == pytest.approx(-EE_MOMENT * math.cos(pitch), abs=1e-12)
    # the same from the moment itself: r_cg × (−m g e3), along the rod
    r = VEHICLE.mass.end_effector_cg_x_m * R_we[:, 0]
    tau_g = np.cross(r, [0.0, 0.0, -VEHICLE.mass.end_effector_kg * 9.81]) @ R_we[:, 1]
    assert cmd.modules[0].tau_ff_nm - pd == pytest.approx(-tau_g, abs=1e-12)
    # a share of it (the hand-over to module-1's integral), and none
    for share in (0.25, 0.0):
        c.reset()
        c.set_phase_inputs(ee_weight_share=share)
        cmd = c.update(_state(R_we=R_we), Reference.hover((0, 0, 1), R_we), 0.005)
        assert cmd.modules[0].tau_ff_nm - pd == pytest.approx(-share * EE_MOMENT * math.cos(pitch), abs=1e-12)


def test_pointing_error_gives_roll_torque_of_the_right_sign():
    # Rod tilted so module-2 (+y) is low: R_wb = R_x(−0.2) → q has −z; the controller must push
    # module-2 up (τx > 0 in F_e) → module-2 thrust above module-1's.
    c = GlobalController(VEHICLE, GAINS)
    R = rot_x(-0.2)
    cmd = c.update(_state(R_we=R), Reference.hover((0, 0, 1)), 0.005)
    assert c.last.pointing.tau_x_e > 0.0
    assert cmd.modules[1].thrust_n > cmd.modules[0].thrust_n


@pytest.mark.parametrize("field, value", [
    ("p_w", np.array([0, np.nan, 0])), ("v_w", np.array([np.inf, 0, 0])), ("omega_b", np.array([0, 0, np.nan])),
    ("R_wb", np.full((3, 3), np.nan)), ("R_we", np.full((3, 3), np.inf)), ("phi_rad", (0.0, np.nan)),
    ("theta_rad", (np.inf, 0.0)),
])
def test_non_finite_state_is_refused_naming_the_field(field, value):
    c = GlobalController(VEHICLE, GAINS)
    s = dataclasses.replace(_state(), **{field: value})
    with pytest.raises(ValueError, match=f"state.{field}"):
        c.update(s, Reference.hover((0, 0, 1)), 0.005)


@pytest.mark.parametrize("field, value", [
    ("p_w", np.array([0, 0, np.nan])), ("v_w", np.array([0, np.inf, 0])), ("a_w", np.array([np.nan, 0, 0])),
    ("R_we", np.full((3, 3), np.nan)), ("omega_we", np.array([0, np.nan, 0])),
])
def test_non_finite_reference_is_refused_naming_the_field(field, value):
    c = GlobalController(VEHICLE, GAINS)
    ref = dataclasses.replace(Reference.hover((0, 0, 1)), **{field: value})
    with pytest.raises(ValueError, match=f"ref.{field}"):
        c.update(_state(), ref, 0.005)


@pytest.mark.parametrize("dt", [0.0, -0.01, float("nan"), float("inf"), "x"])
def test_bad_dt_is_refused(dt):
    with pytest.raises(ValueError, match="dt_s"):
        GlobalController(VEHICLE, GAINS).update(_state(), Reference.hover((0, 0, 1)), dt)


vec = st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3)


@settings(max_examples=120, deadline=None)
@given(vec, vec, vec, vec, vec, vec, st.lists(st.floats(-10, 10), min_size=4, max_size=4), st.floats(1e-4, 10.0))
def test_output_is_always_finite_and_within_limits(p, v, w, rv1, rv2, pref, angles, dt):
    from famdq_link.frames import expm_so3
    R_we = expm_so3(np.array(rv1) * 1e-3)
    ref = Reference(p_w=np.array(pref), v_w=np.array(v), a_w=np.array(w), R_we=expm_so3(np.array(rv2) * 1e-3))
    s = VehicleState(t_s=0.0, p_w=np.array(p), v_w=np.array(v), R_wb=R_we @ rot_y(angles[0]), omega_b=np.array(w),
                     R_we=R_we, phi_rad=(angles[1], angles[2]), theta_rad=(angles[0], angles[3]))
    c = GlobalController(VEHICLE, GAINS)
    for _ in range(3):
        cmd = c.update(s, ref, dt)
        for m in cmd.modules:
            assert np.all(np.isfinite(m.R_wi_d)) and np.all(np.isfinite(m.z_c_w))
            assert VEHICLE.module_min_thrust_n - 1e-9 <= m.thrust_n <= VEHICLE.module_max_thrust_n + 1e-9
            assert 0.0 <= m.thrust_norm <= 1.0 and math.isfinite(m.tau_ff_nm)
            assert abs(m.tau_ff_nm) <= GAINS.frame_pitch.max_torque_nm
        assert abs(cmd.servo_angle_rad) <= VEHICLE.servo.range_rad


def test_reset_clears_the_integrators():
    c = GlobalController(VEHICLE, GAINS)
    for _ in range(50):
        c.update(_state(p=(0, 0, 0.9)), Reference.hover((0, 0, 1)), 0.005)
    assert c.position.integrator_mps2[2] > 0.0
    c.reset()
    assert c.position.integrator_mps2 == [0.0, 0.0, 0.0] and c.pointing.integrator == [0.0, 0.0] and c.last is None


def test_feedforward_wrench_reaches_the_allocation():
    # Static-torque experiment: hover, plus 0.5 N·m about x_e and a 1 N push along −z_e.
    c = GlobalController(VEHICLE, GAINS)
    ref = dataclasses.replace(Reference.hover((0, 0, 1)), f_ff_e=np.array([0.0, 0.0, -1.0]),
                              tau_ff_e=np.array([0.5, 0.3, 0.0]))
    cmd = c.update(_state(), ref, 0.005)
    a = c.last.allocation
    f_e, tau_e = wrench(a.thrust_n, a.phi_rad, a.theta_rad, L)
    np.testing.assert_allclose(f_e, [0.0, 0.0, W - 1.0], atol=1e-9)
    np.testing.assert_allclose(tau_e, [0.5, 0.0, 0.0], atol=1e-9)       # τy is not a control DoF: ignored
    # τx = L (f2 − f1) with both modules upright: module-2 carries 0.5/L more.
    assert cmd.modules[1].thrust_n - cmd.modules[0].thrust_n == pytest.approx(0.5 / L, abs=1e-9)
    with pytest.raises(ValueError, match="ref.tau_ff_e"):
        c.update(_state(), dataclasses.replace(ref, tau_ff_e=np.array([np.nan, 0, 0])), 0.005)


def test_saturated_flags_only_what_the_allocation_gave_up():
    c = GlobalController(VEHICLE, GAINS)
    # Far from the reference: the speed limit acts (normal during a transfer) — not "saturated".
    cmd = c.update(_state(p=(0, 0, 1)), Reference.hover((5, 0, 1)), 0.005)
    assert c.last.position.saturated and not cmd.saturated
    # A torque demand beyond what the modules can make: the allocation gives up → saturated.
    ref = dataclasses.replace(Reference.hover((0, 0, 1)), tau_ff_e=np.array([3.0, 0.0, 0.0]))
    cmd = c.update(_state(), ref, 0.005)
    assert cmd.saturated and c.last.allocation.scale[2] < 1.0


def _ideal_vehicle_flight(ref, seconds=8.0, dt=0.005, p0=(0.0, 0.0, 1.0)):
    """Closed loop on an ideal FAM-DQ: modules take their commanded attitude and thrust at once, the
    servo its angle, the frame follows module-1 about the rod; the rod (frame + modules about x_b, z_b)
    is a rigid body under the modules' moments about O_b. World z up. Returns the final state."""
    from famdq_link.control.linalg3 import twist_y
    from famdq_link.frames import expm_so3
    c = GlobalController(VEHICLE, GAINS)
    J = np.array(vehicle_inertias(VEHICLE)[0])
    M = VEHICLE.total_mass_kg
    p, v = np.array(p0, float), np.zeros(3)
    R_wb, w = np.eye(3), np.zeros(3)
    servo, phi, theta2 = 0.0, (0.0, 0.0), 0.0
    for k in range(int(seconds / dt)):
        R_we = R_wb @ rot_y(servo).T
        s = VehicleState(t_s=k * dt, p_w=p, v_w=v, R_wb=R_wb, omega_b=w, R_we=R_we, phi_rad=phi,
                         theta_rad=(servo, theta2))
        cmd = c.update(s, ref, dt)
        a = c.last.allocation
        q = R_wb[:, 1]
        F = [m.thrust_n * np.asarray(m.R_wi_d)[:, 2] for m in cmd.modules]
        tau_w = np.cross(-L * q, F[0]) + np.cross(L * q, F[1])
        acc = (F[0] + F[1]) / M - [0.0, 0.0, 9.81]
        p, v = p + v * dt + 0.5 * acc * dt * dt, v + acc * dt
        tau_b = R_wb.T @ tau_w
        wdot = (tau_b - np.cross(w, J * w)) / J
        w = w + wdot * dt
        w[1] = 0.0                                   # about the rod the frame follows module-1 (below)
        R_wb = R_wb @ expm_so3(w * dt)
        # Module-1 turns the frame about the rod to its commanded pitch; the servo and the free
        # hinges take their commanded angles.
        R_frame_d = R_we @ rot_y(a.theta_rad[0])
        R_wb = R_wb @ rot_y(twist_y((R_wb.T @ R_frame_d).tolist()))
        servo, phi, theta2 = cmd.servo_angle_rad, a.phi_rad, a.theta_rad[1]
    return p, v, R_wb, R_wb @ rot_y(servo).T


def test_closed_loop_on_an_ideal_vehicle_reaches_position_and_ee_attitude():
    from famdq_link.frames import rotation_angle
    R_d = rot_z(0.4) @ rot_x(0.2) @ rot_y(0.3)       # yaw, roll (tilts the rod) and pitch about the rod
    ref = Reference.hover((0.3, -0.2, 1.2), R_d)
    p, v, R_wb, R_we = _ideal_vehicle_flight(ref)
    np.testing.assert_allclose(p, [0.3, -0.2, 1.2], atol=0.01)
    assert np.linalg.norm(v) < 0.01
    assert rotation_angle(R_we, R_d) < math.radians(0.5)   # rod direction and the angle about it


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3), st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
       st.lists(st.floats(-0.6, 0.6), min_size=4, max_size=4), st.lists(st.floats(-2.0, 2.0), min_size=9, max_size=9))
def test_float_hot_path_equals_the_numpy_reference_for_any_input_type(rv, rv_d, angles, vecs):
    # The tick runs on plain floats (inputs converted once, setpoints written out): its setpoints must be the
    # numpy forms R_we R_y(θi) R_x(φi), z_c = R_wb R_y(θ2 − θ1) e3, servo = twist of R_we,dᵀ R_wb — and the same
    # command whether the inputs come as arrays, lists or tuples (fast path vs the field-by-field checks).
    from famdq_link.control.linalg3 import twist_y
    from famdq_link.frames import expm_so3
    R_we, R_we_d = expm_so3(np.array(rv)), expm_so3(np.array(rv_d))
    th, ph = (angles[0], angles[1]), (angles[2], angles[3])
    p, v, w = np.array(vecs[:3]), np.array(vecs[3:6]), np.array(vecs[6:])
    s = VehicleState(t_s=0.5, p_w=p + [0, 0, 1], v_w=v, R_wb=R_we @ rot_y(th[0]), omega_b=w, R_we=R_we, phi_rad=ph,
                     theta_rad=th)
    ref = Reference(p_w=np.array([0.1, -0.2, 1.0]), v_w=v * 0.5, a_w=w * 0.1, R_we=R_we_d, omega_we=w * 0.2)
    as_lists = VehicleState(t_s=0.5, p_w=list(s.p_w), v_w=tuple(v), R_wb=s.R_wb.tolist(), omega_b=list(w),
                            R_we=tuple(map(tuple, R_we.tolist())), phi_rad=list(ph), theta_rad=list(th))
    ref_lists = Reference(p_w=[0.1, -0.2, 1.0], v_w=list(v * 0.5), a_w=tuple(w * 0.1), R_we=R_we_d.tolist(),
                          omega_we=list(w * 0.2))
    cmds = []
    for st_, rf in ((s, ref), (as_lists, ref_lists)):
        c = GlobalController(VEHICLE, GAINS)
        cmd = c.update(st_, rf, 0.005)
        a = c.last.allocation
        for i, m in enumerate(cmd.modules):
            assert isinstance(m.R_wi_d, np.ndarray) and isinstance(m.z_c_w, np.ndarray)
            np.testing.assert_allclose(m.R_wi_d, R_we @ rot_y(a.theta_rad[i]) @ rot_x(a.phi_rad[i]), atol=1e-12)
            assert m.thrust_norm == normalized_from_newtons(m.thrust_n, VEHICLE.rotor.max_thrust_n)
        np.testing.assert_allclose(cmd.modules[0].z_c_w, s.R_wb[:, 2], atol=1e-12)
        np.testing.assert_allclose(cmd.modules[1].z_c_w, (s.R_wb @ rot_y(th[1] - th[0]))[:, 2], atol=1e-12)
        servo = max(-c.servo_range_rad, min(c.servo_range_rad, twist_y((R_we_d.T @ s.R_wb).tolist())))
        assert cmd.servo_angle_rad == pytest.approx(servo, abs=1e-12)
        cmds.append(cmd)
    for m, n in zip(*(c.modules for c in cmds)):
        np.testing.assert_allclose(m.R_wi_d, n.R_wi_d, atol=1e-15)
        assert (m.thrust_n, m.tau_ff_nm) == pytest.approx((n.thrust_n, n.tau_ff_nm), abs=1e-12)
    # The two input paths read the same numbers.
    from famdq_link.control import global_controller as gc
    flat = lambda x: [float(y) for y in np.asarray(x, float).ravel()] if x is not None else None   # noqa: E731
    for st_, rf in ((s, ref), (as_lists, ref_lists)):
        assert [flat(x) for x in gc._fast_inputs(st_, rf)] == [flat(x) for x in gc._checked_inputs(st_, rf)]
