"""The MuJoCo plant against closed forms: rest, hover = weight, free fall, motor lag, servo speed,
a passive hinge pendulum, drag and wind, crash detection, determinism."""

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from famdq_link.thrust_curve import command_from_thrust, thrust_from_command
from famdq_link.vehicle import GRAVITY_MPS2, load_vehicle
from famdq_sitl.fixtures import TorqueDock
from famdq_sitl.mjcf import REST_HEIGHT_M
from famdq_sitl.plant import HOLD_STEPS, Plant, PlantOverrides
from famdq_sitl.wind import Wind

G = GRAVITY_MPS2


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle()


def hover_commands(plant, vehicle, total_thrust_n, pitch_trim=True):
    """Σf = total_thrust_n, shared equally, plus module-1's pitch trim: all masses sit on the rod axis except
    the EE (cg x_cg along x_e), whose weight (scaled by the thrust ratio r when accelerating) pitches
    frame + module-1 + EE about the rod; module-1's front/back rotors cancel it:
    δ = r·m_EE·g·x_cg / (4·x_rotor) more thrust on each front rotor, δ less on each back one.
    Module-2's C-frame (m_c at +L) is the one asymmetry about x_b: module-2 carries r·g·m_c more than module-1."""
    r = total_thrust_n / vehicle.weight_n
    f0 = total_thrust_n / 8
    df = r * G * vehicle.mass.cframe_kg / 8
    x_cg = plant.model.body("end_effector").ipos[0]
    x_rotor = np.array([xy[0] for xy in vehicle.geometry.rotor_xy_m])
    delta = r * vehicle.mass.end_effector_kg * G * x_cg / (4 * abs(x_rotor[0])) if pitch_trim else 0.0
    f1 = f0 - df + delta * np.sign(x_rotor)
    cmd = lambda f: command_from_thrust(f, vehicle.rotor.max_thrust_n, vehicle.rotor.thr_mdl_fac)  # noqa: E731
    plant.set_rotor_commands(0, cmd(f1))
    plant.set_rotor_commands(1, cmd(np.full(4, f0 + df)))


def tilt_deg(R):
    return math.degrees(math.acos(min(1.0, R[2, 2])))


def test_rests_stably_on_its_feet(vehicle):
    p = Plant(vehicle, start_xy_m=(0.3, -0.2), start_yaw_rad=0.7)
    assert p.truth().on_ground and math.isclose(p.truth().ground_force_n, vehicle.weight_n, rel_tol=0.1)
    p0 = p.truth().p_w[0].copy()
    p.step(2000)
    tr = p.truth()
    assert tr.on_ground and not tr.crashed
    assert np.linalg.norm(tr.p_w[0] - p0) < 2e-4                  # O_b moved less than 0.2 mm in 2 s
    assert abs(tr.p_w[0][2] - REST_HEIGHT_M) < 1e-4                # rests at 0.12 m (contact compliance < 0.1 mm)
    assert tilt_deg(tr.frame.R_w) < 0.05
    assert math.isclose(tr.ground_force_n, vehicle.weight_n, rel_tol=1e-3)   # the feet carry the weight
    assert np.abs(tr.v_w).max() < 1e-4
    yaw = math.atan2(tr.frame.R_w[1, 0], tr.frame.R_w[0, 0])
    assert math.isclose(yaw, 0.7, abs_tol=1e-4)


def test_hover_thrust_equals_weight_on_the_ground(vehicle):
    """Rotors set for Σf = M g: the feet carry (almost) nothing, the vehicle stays put."""
    p = Plant(vehicle)
    hover_commands(p, vehicle, vehicle.weight_n)
    p.step(300)                                                     # 15 τ: motors settled
    tr = p.truth()
    assert math.isclose(tr.total_thrust_n, vehicle.weight_n, rel_tol=1e-6)
    assert tr.ground_force_n < 0.005 * vehicle.weight_n
    assert abs(tr.p_w[0][2] - REST_HEIGHT_M) < 1e-3 and not tr.crashed
    assert tilt_deg(tr.frame.R_w) < 0.5


@pytest.mark.parametrize("thrust_ratio", [1.0, 1.1])
def test_vertical_motion_under_thrust_matches_closed_form(vehicle, thrust_ratio):
    """In the air, trimmed, Σf = r·M g: z(t) − z0 = (a/k)(t − (1 − e^{−kt})/k), a = (r − 1) g, k = c/M
    (linear drag); r = 1 is hover (no vertical acceleration). MuJoCo's semi-implicit Euler adds a·t·dt/2."""
    p = Plant(vehicle, start_z_m=1.0)
    hover_commands(p, vehicle, thrust_ratio * vehicle.weight_n)
    p.settle_motors()
    z0 = p.truth().p_w[0][2]
    t = 0.3
    p.step(round(t / p.dt_s))
    tr = p.truth()
    a = (thrust_ratio - 1.0) * G
    k = vehicle.aero.drag_n_per_mps / vehicle.mass.total_kg
    dz = a / k * (t - (1 - math.exp(-k * t)) / k) + a * t * p.dt_s / 2
    assert abs((tr.p_w[0][2] - z0) - dz) < 2e-4 + 0.002 * abs(dz)
    assert tilt_deg(tr.frame.R_w) < 0.5 and tilt_deg(tr.module2.R_w) < 0.5     # trimmed: stays level


def test_free_fall_until_contact_then_lands_on_its_feet(vehicle):
    z0 = 0.6
    p = Plant(vehicle, start_z_m=z0)
    k = vehicle.aero.drag_n_per_mps / vehicle.mass.total_kg
    # Fall before the feet reach the floor: t_contact ≈ sqrt(2 (z0 − 0.12) / g) ≈ 0.31 s.
    for t in (0.1, 0.2, 0.3):
        p.step(round(t / p.dt_s) - round(p.t_s / p.dt_s))
        tr = p.truth()
        # The ODE's solution plus semi-implicit Euler's known O(dt) term g·t·dt/2.
        z_closed = z0 - G / k * (t - (1 - math.exp(-k * t)) / k) - G * t * p.dt_s / 2
        assert abs(tr.p_w[0][2] - z_closed) < 3e-4, t
        assert abs(tr.v_w[0][2] + G / k * (1 - math.exp(-k * t))) < 2e-3
        assert not tr.on_ground
    p.step(1500)
    tr = p.truth()
    assert tr.on_ground and not tr.crashed, tr.crash_reason
    assert abs(tr.p_w[0][2] - REST_HEIGHT_M) < 2e-3


def test_motor_lag_63_percent_at_tau_and_thrust_curve(vehicle):
    p = Plant(vehicle, start_z_m=5.0)
    tau = vehicle.rotor.motor_time_constant_s
    u = np.array([0.2, 0.5, 0.8, 1.0])
    target = thrust_from_command(u, vehicle.rotor.max_thrust_n, vehicle.rotor.thr_mdl_fac)
    p.set_rotor_commands(0, u)
    p.step(round(tau / p.dt_s))
    assert np.allclose(p.truth().rotor_thrust_n[0], (1 - math.exp(-1)) * target, rtol=1e-6)
    assert np.allclose(p.truth().rotor_thrust_n[1], 0.0)
    p.step(round(4 * tau / p.dt_s))
    assert np.allclose(p.truth().rotor_thrust_n[0], (1 - math.exp(-5)) * target, rtol=1e-6)
    p.step(round(10 * tau / p.dt_s))
    assert np.allclose(p.truth().rotor_thrust_n[0], vehicle.rotor.max_thrust_n * (0.3 * u**2 + 0.7 * u), rtol=1e-6)
    # Step down: the thrust decays with the same τ and never goes negative.
    p.set_rotor_commands(0, [0.0, -1.0, float("nan"), 0.0])
    assert p.bad_command_count == 1
    p.step(round(tau / p.dt_s))
    assert np.allclose(p.truth().rotor_thrust_n[0], math.exp(-1) * target, rtol=1e-5)
    p.step(1000)
    assert (p.truth().rotor_thrust_n >= 0.0).all()


def test_plant_thrust_overrides_are_its_own(vehicle):
    p = Plant(vehicle, start_z_m=5.0, overrides=PlantOverrides(thrust_scale=0.8, thr_mdl_fac=0.0,
                                                               motor_time_constant_scale=0.5))
    p.set_rotor_commands(1, [0.5] * 4)
    p.step(round(0.5 * vehicle.rotor.motor_time_constant_s / p.dt_s))
    assert np.allclose(p.truth().rotor_thrust_n[1], (1 - math.exp(-1)) * 0.8 * vehicle.rotor.max_thrust_n * 0.5)


@pytest.mark.parametrize("speed_scale", [1.0, 0.5])
def test_servo_moves_at_its_rated_speed(vehicle, speed_scale):
    p = Plant(vehicle, overrides=PlantOverrides(servo_speed_scale=speed_scale))
    speed = vehicle.servo.speed_rad_s * speed_scale
    target = 1.2
    p.set_servo_target(target)
    ts, qs = [], []
    for _ in range(round(1.5 * target / speed / 0.005)):
        p.step(5)
        tr = p.truth()
        ts.append(tr.t_s)
        qs.append(tr.theta1)
    ts, qs = np.array(ts), np.array(qs)
    mid = (qs > 0.25 * target) & (qs < 0.75 * target)
    slope = np.polyfit(ts[mid], qs[mid], 1)[0]
    assert math.isclose(slope, speed, rel_tol=0.02)
    assert abs(qs[-1] - target) < 0.01 and qs.max() < target + 0.01      # arrives, without overshoot
    assert not p.truth().crashed
    p.set_servo_target(99.0)                                               # clipped to the range
    p.step(1000)
    assert abs(p.truth().theta1 - vehicle.servo.range_rad) < 0.02


def test_servo_is_torque_limited(vehicle):
    """Docked (EE held), the servo turns the frame and modules; holding it off by hand with more than the
    stall torque, the servo gives way; the torque it exerts never exceeds max_torque_nm."""
    p = Plant(vehicle, fixture=TorqueDock((0.0, 0.0, 1.0)))
    p.set_servo_target(0.8)
    for _ in range(100):
        p.step(5)
        assert abs(p.data.actuator_force[p.model.actuator("servo").id]) <= vehicle.servo.max_torque_nm + 1e-9
    assert abs(p.truth().theta1 - 0.8) < 0.02


def test_passive_hinge_swings_with_the_pendulum_period(vehicle):
    """Module-1 with its cg l below the hinge (frame held by the dock): T = 2π sqrt((I_xx + m l²) / (m g l))."""
    l = 0.04
    v = vehicle.replace(geometry=dataclasses.replace(vehicle.geometry, module_cg_z_m=-l),
                        joints=dataclasses.replace(vehicle.joints, friction_nm=0.0, damping_nms=0.0))
    p = Plant(v, fixture=TorqueDock((0.0, 0.0, 1.0)))
    p.set_joint_angle("phi1", 0.1)
    m, I = v.mass.module_kg, v.mass.module_inertia_kgm2[0]
    T = 2 * math.pi * math.sqrt((I + m * l * l) / (m * G * l)) * (1 + 0.1**2 / 16)   # finite-amplitude term
    crossings, last = [], 0.1
    while p.t_s < 3.5 * T:
        p.step(1)
        q = p.data.qpos[p._jq["phi1"]]
        if last > 0 >= q or last < 0 <= q:
            crossings.append(p.t_s - p.dt_s * q / (q - last))
        last = q
    periods = np.diff(crossings[::2])
    assert len(periods) >= 3
    assert np.allclose(periods, T, rtol=3e-3)
    assert abs(p.data.qpos[p._jq["phi1"]]) <= 0.1 + 1e-3                 # energy does not grow


def test_linear_and_rotor_drag_act_on_the_air_relative_velocity(vehicle):
    """Docked at hover thrust in a steady wind w: the vehicle pushes the dock with (c + k_rd·Σf)·w."""
    w = np.array([2.0, -1.0, 0.0])

    def docked_force(wind):
        p = Plant(vehicle, fixture=TorqueDock((0.0, 0.0, 1.0)), wind=wind)
        hover_commands(p, vehicle, vehicle.weight_n, pitch_trim=False)   # the dock carries the EE's moment
        p.settle_motors()
        p.step(300)
        return p.truth()

    calm, windy = docked_force(None), docked_force(Wind(mean_w_mps=tuple(w)))
    expected = (vehicle.aero.drag_n_per_mps + vehicle.aero.rotor_drag_per_mps * windy.total_thrust_n) * w
    # Limit: the weld's compliance tilts the thrust by ~1e-4 rad (≈ 4e-4 N of 4.4 N), a bit differently in wind.
    assert np.allclose(windy.dock_force_n - calm.dock_force_n, expected, atol=5e-4)
    assert np.abs(calm.dock_force_n).max() < 2e-3                          # trimmed hover: (almost) no load


def test_gusts_are_seeded_and_repeatable(vehicle):
    def run(seed):
        p = Plant(vehicle, start_z_m=1.0, wind=Wind(gust_std_mps=1.5, gust_time_constant_s=0.5), seed=seed)
        hover_commands(p, vehicle, vehicle.weight_n)
        p.settle_motors()
        p.step(400)
        return p.truth().p_w[0], p.wind_w_mps

    a, b, c = run(3), run(3), run(4)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.allclose(a[0], c[0], atol=1e-7)


def test_flipping_over_counts_as_a_crash(vehicle):
    p = Plant(vehicle)
    p.set_rotor_commands(0, [1.0] * 4)          # module-1 full, module-2 off: rolls over onto module-2
    for _ in range(300):
        p.step(5)
        if p.truth().crashed:
            break
    tr = p.truth()
    assert tr.crashed and tr.crash_reason
    assert np.isfinite(tr.p_w).all()


def test_truth_kinematics_agree_with_mujoco(vehicle):
    p = Plant(vehicle, start_z_m=1.0)
    rng = np.random.default_rng(0)
    p.data.qvel[:] = rng.normal(size=p.model.nv)
    p.set_rotor_commands(0, [0.6, 0.2, 0.4, 0.5])
    p.step(7)
    tr = p.truth()
    out = np.zeros(6)
    for row, name in enumerate(("frame", "module1", "module2", "cframe", "end_effector")):
        bid = p.model.body(name).id
        mujoco.mj_objectVelocity(p.model, p.data, mujoco.mjtObj.mjOBJ_XBODY, bid, out, 1)   # local frame
        assert np.allclose(out[:3], tr.omega_body[row]) and np.allclose(tr.R_w[row] @ out[3:], tr.v_w[row])
    R1, w1 = p.imu(0)
    assert np.allclose(R1, tr.module1.R_w) and np.allclose(w1, tr.module1.omega_body)
    assert math.isclose(tr.theta2, tr.theta1 + tr.cframe)
    q, qd = p.kinematic_truth()
    assert np.allclose(q, [tr.phi1, tr.theta1, tr.cframe, tr.phi2])


def test_diverged_physics_is_a_crash_not_a_log_file(vehicle, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    p = Plant(vehicle, start_z_m=1.0)
    p.data.qvel[0] = 1e12                      # beyond MuJoCo's sanity bound: it resets the state
    p.step(20)
    tr = p.truth()
    assert tr.crashed and "diverged" in tr.crash_reason
    assert np.isfinite(tr.p_w).all() and np.isfinite(tr.v_w).all()
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_ee_cg_override_moves_only_the_ee_mass(vehicle):
    nominal, on_axis = Plant(vehicle), Plant(vehicle, overrides=PlantOverrides(ee_cg_x_m=0.0))
    assert math.isclose(nominal.model.body("end_effector").ipos[0], vehicle.mass.end_effector_cg_x_m)
    assert np.allclose(on_axis.model.body("end_effector").ipos, 0.0)
    assert math.isclose(on_axis.model.body("end_effector").mass[0], vehicle.mass.end_effector_kg)
    # With the EE's mass on the rod axis, equal module thrusts (C-frame trim only) hover level.
    p = Plant(vehicle, overrides=PlantOverrides(ee_cg_x_m=0.0), start_z_m=1.0)
    hover_commands(p, vehicle, vehicle.weight_n)
    p.settle_motors()
    p.step(500)
    assert tilt_deg(p.truth().frame.R_w) < 0.5 and abs(p.truth().p_w[0][2] - 1.0) < 1e-3


def test_module_accelerometers_read_specific_force(vehicle):
    resting = Plant(vehicle)
    resting.step(200)
    for i in (0, 1):
        assert np.allclose(resting.specific_force(i), [0.0, 0.0, G], atol=1e-3)
    falling = Plant(vehicle, start_z_m=2.0)
    falling.step(50)
    v_z = falling.truth().v_w[0][2]
    # Only drag decelerates a free fall; it is held over ≤ HOLD_STEPS steps, so it lags v by up to 5 ms.
    c_per_kg = vehicle.aero.drag_n_per_mps / vehicle.mass.total_kg
    lo, hi = c_per_kg * (abs(v_z) - G * HOLD_STEPS * falling.dt_s), c_per_kg * abs(v_z)
    for i in (0, 1):
        f = falling.specific_force(i)
        assert np.allclose(f[:2], 0.0, atol=1e-6) and lo - 1e-4 <= f[2] <= hi + 1e-4


def _frictionless(vehicle):
    return vehicle.replace(joints=dataclasses.replace(vehicle.joints, friction_nm=0.0, damping_nms=0.0))


def _module_torque_commands(plant, vehicle, module_index, tau_x, tau_y, hover_n):
    """Rotor thrusts giving module `module_index` body torque (tau_x, tau_y) about its x, y (N·m) at collective
    hover_n, from the rotor geometry (τx = Σ y_k f_k, τy = −Σ x_k f_k)."""
    xy = np.array(vehicle.geometry.rotor_xy_m)
    A = np.vstack([np.ones(4), xy[:, 1], -xy[:, 0], np.array(vehicle.geometry.rotor_spin, float)])
    f = np.linalg.solve(A, [hover_n, tau_x, tau_y, 0.0])
    plant.set_rotor_commands(module_index, command_from_thrust(f, vehicle.rotor.max_thrust_n, vehicle.rotor.thr_mdl_fac))


def test_module1_pitch_torque_turns_the_frame_with_it(vehicle):
    """MODEL.md: module-1's C-frame is rigid to the rod, so its torque about y_b turns frame + module-1 + EE
    together (module-2 stays behind on its C-frame hinge): θ(t) = ½ τ / (I1y + Iby + Iey) t²."""
    v = _frictionless(vehicle)
    p = Plant(v, start_z_m=3.0, overrides=PlantOverrides(ee_cg_x_m=0.0))
    tau = 0.01
    trim = G * v.mass.cframe_kg / 2              # module-2 also lifts its C-frame (no roll of the whole vehicle)
    _module_torque_commands(p, v, 0, 0.0, tau, v.weight_n / 2 - trim)
    _module_torque_commands(p, v, 1, 0.0, 0.0, v.weight_n / 2 + trim)
    p.settle_motors()
    t = 0.1
    p.step(round(t / p.dt_s))
    tr = p.truth()
    I = v.mass.module_inertia_kgm2[1] + v.mass.frame_inertia_kgm2[1] + v.mass.end_effector_inertia_kgm2[1]
    pitch = math.atan2(tr.frame.R_w[0, 2], tr.frame.R_w[2, 2])          # rotation of the frame about y
    assert math.isclose(pitch, 0.5 * tau / I * t * t, rel_tol=0.01)
    assert math.isclose(tr.theta1, 0.0, abs_tol=1e-3)                  # the servo holds the EE to the frame
    assert math.isclose(tr.cframe, -pitch, rel_tol=0.02)               # module-2 does not follow
    assert tilt_deg(tr.module2.R_w) < 0.2


def test_module_roll_torque_swings_it_on_its_passive_hinge(vehicle):
    """A module's torque about its hinge axis x turns only the module: φ(t) = ½ τ / I_x t² (cg on the axis)."""
    v = _frictionless(vehicle)
    p = Plant(v, start_z_m=3.0, overrides=PlantOverrides(ee_cg_x_m=0.0))
    tau = 0.002
    trim = G * v.mass.cframe_kg / 2
    _module_torque_commands(p, v, 1, tau, 0.0, v.weight_n / 2 + trim)
    _module_torque_commands(p, v, 0, 0.0, 0.0, v.weight_n / 2 - trim)
    p.settle_motors()
    t = 0.1
    p.step(round(t / p.dt_s))
    tr = p.truth()
    assert math.isclose(tr.phi2, 0.5 * tau / v.mass.module_inertia_kgm2[0] * t * t, rel_tol=0.02)
    assert abs(tr.phi1) < 1e-3 and tilt_deg(tr.frame.R_w) < 0.02


def test_a_plain_pid_hovers_the_default_vehicle(vehicle):
    """Flyable as built (EE cg offset, C-frame asymmetry, lag, drag): per-module attitude PD (PID on module-1's
    pitch, which carries frame + EE), differential thrust for the frame's roll, rotor yaw torque for heading,
    collective for height. Not the project's controller: a check that the plant is a sane, controllable body."""
    p = Plant(vehicle, start_z_m=1.0)
    xy = np.array(vehicle.geometry.rotor_xy_m)
    spin = np.array(vehicle.geometry.rotor_spin, float)
    A_inv = np.linalg.inv(np.vstack([np.ones(4), xy[:, 1], -xy[:, 0], -vehicle.rotor.drag_torque_per_thrust_m * spin]))
    M, L = vehicle.mass.total_kg, vehicle.geometry.arm_length_m
    dt, i_pitch1, worst_tilt = 4 * p.dt_s, 0.0, 0.0
    for k in range(round(3.0 / dt)):
        tr = p.truth()
        Rb, wb = tr.frame.R_w, tr.frame.omega_body
        T = M * (G + 6.0 * (1.0 - tr.p_w[0][2]) - 4.0 * tr.v_w[0][2]) / Rb[2, 2]
        dT = (-0.7 * math.atan2(Rb[2, 1], Rb[2, 2]) - 0.2 * wb[0]) / L
        tau_z = (-0.11 * math.atan2(Rb[1, 0], Rb[0, 0]) - 0.08 * wb[2]) / 2
        for i, (f_i, body) in enumerate(((T / 2 - dT / 2, tr.module1), (T / 2 + dT / 2, tr.module2))):
            R, w = body.R_w, body.omega_body
            roll, pitch = math.atan2(R[2, 1], R[2, 2]), -math.asin(max(-1.0, min(1.0, R[2, 0])))
            if i == 0:
                i_pitch1 += pitch * dt
                tau_y = -0.58 * pitch - 0.02 * w[1] - 2.0 * i_pitch1
            else:
                tau_y = -0.09 * pitch - 0.0064 * w[1]
            f = A_inv @ [f_i, -0.09 * roll - 0.0064 * w[0], tau_y, tau_z]
            p.set_rotor_commands(i, command_from_thrust(f, vehicle.rotor.max_thrust_n, vehicle.rotor.thr_mdl_fac))
        p.step(4)
        if k * dt > 0.5:
            worst_tilt = max(worst_tilt, max(tilt_deg(R) for R in tr.R_w[:3]))
    tr = p.truth()
    assert not tr.crashed and not tr.on_ground
    assert abs(tr.p_w[0][2] - 1.0) < 0.005 and worst_tilt < 3.0
    assert np.linalg.norm(tr.p_w[0][:2]) < 0.3          # no position loop: only a slow drift


def test_gust_statistics_match_the_gauss_markov_closed_form():
    """Stationary σ per axis (z scaled) and autocorrelation e^{−Δt/T}, independent of the step."""
    from famdq_sitl.wind import WindField
    sigma, T, dt = 1.2, 0.5, 0.05
    wf = WindField(Wind(mean_w_mps=(1.0, 0.0, 0.0), gust_std_mps=sigma, gust_time_constant_s=T), seed=7)
    xs = []
    for _ in range(40000):
        wf.advance(dt)
        xs.append(wf.velocity_w().copy())
    xs = np.array(xs)
    assert np.allclose(xs.mean(axis=0), [1.0, 0.0, 0.0], atol=0.05)
    assert np.allclose(xs.std(axis=0), [sigma, sigma, 0.5 * sigma], rtol=0.05)
    g = xs[:, 0] - 1.0
    lag = round(T / dt)
    assert math.isclose(np.corrcoef(g[:-lag], g[lag:])[0, 1], math.exp(-1.0), abs_tol=0.03)
    with pytest.raises(ValueError, match="gust_std_mps"):
        Wind(gust_std_mps=-1.0)


def test_mass_override_is_the_plants_own(vehicle):
    p = Plant(vehicle, overrides=PlantOverrides(mass_scale=1.2))
    p.step(500)
    assert math.isclose(p.truth().ground_force_n, 1.2 * vehicle.weight_n, rel_tol=2e-3)


def test_float_readers_equal_the_array_ones_and_the_truth_is_cached_per_step(vehicle):
    """imu_lists / mocap_poses read the same numbers as imu / truth; truth() is one snapshot
    until the plant steps or a joint is placed."""
    from famdq_sitl.lockstep import truth_poses
    p = Plant(vehicle, start_z_m=1.0)
    p.data.qvel[:] = np.random.default_rng(3).normal(size=p.model.nv)
    p.set_rotor_commands(1, np.array([0.6, 0.2, 0.4, 0.5]))
    p.step(7)
    for i in (0, 1):
        R, w = p.imu(i)
        Rl, wl = p.imu_lists(i)
        assert type(Rl) is list and np.array_equal(np.array(Rl), R) and np.allclose(wl, w, rtol=0, atol=1e-15)
    tr = p.truth()
    poses, ref = p.mocap_poses(), truth_poses(tr)
    assert list(poses) == list(ref)
    for name, (p_w, R_w) in poses.items():
        assert type(p_w) is list and np.array_equal(p_w, ref[name][0]) and np.array_equal(R_w, ref[name][1])
    assert tr.on_ground is False
    assert p.truth() is tr                                   # no step in between: the same snapshot
    p.set_joint_angle("phi1", 0.1)
    tr2 = p.truth()
    assert tr2 is not tr and math.isclose(tr2.phi1, 0.1)
    p.step(1)
    assert p.truth() is not tr2 and p.truth().t_s > tr2.t_s
    with pytest.raises(IndexError):
        p.imu_lists(2)

