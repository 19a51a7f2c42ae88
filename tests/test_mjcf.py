"""The MJCF built from the Vehicle: masses, joints, actuators and the angle conventions of MODEL.md."""

import math

import mujoco
import numpy as np
import pytest

from famdq_link.frames import rot_x, rot_y
from famdq_link.vehicle import load_vehicle
from famdq_sitl.mjcf import BODY_NAMES, REST_HEIGHT_M, PlantOverrides, build_mjcf


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle()


def compile_model(vehicle, **kw):
    return mujoco.MjModel.from_xml_string(build_mjcf(vehicle, **kw))


def test_masses_and_inertias_come_from_the_vehicle(vehicle):
    m = compile_model(vehicle)
    mass = {b: m.body(b).mass[0] for b in BODY_NAMES}
    assert math.isclose(sum(mass.values()), vehicle.mass.total_kg, rel_tol=1e-9)
    assert math.isclose(mass["module1"], vehicle.mass.module_kg) and math.isclose(mass["module2"], vehicle.mass.module_kg)
    assert np.allclose(sorted(m.body("module1").inertia), sorted(vehicle.mass.module_inertia_kgm2))
    ov = PlantOverrides(mass_scale=1.2, inertia_scale=0.5)
    m2 = compile_model(vehicle, overrides=ov)
    assert math.isclose(sum(m2.body(b).mass[0] for b in BODY_NAMES), 1.2 * vehicle.mass.total_kg, rel_tol=1e-9)
    assert np.allclose(m2.body("frame").inertia, 0.5 * m.body("frame").inertia)


def test_rotor_actuators_thrust_range_lag_and_reaction_sign(vehicle):
    m = compile_model(vehicle, overrides=PlantOverrides(thrust_scale=0.9, motor_time_constant_scale=2.0))
    k = vehicle.rotor.drag_torque_per_thrust_m
    for i in (1, 2):
        for r, spin in enumerate(vehicle.geometry.rotor_spin, start=1):
            a = m.actuator(f"module{i}_rotor{r}")
            assert np.allclose(a.gear, [0, 0, 1, 0, 0, -spin * k])     # CCW (+1) rotor: reaction torque −z
            assert np.allclose(a.ctrlrange, [0.0, 0.9 * vehicle.rotor.max_thrust_n])
            assert math.isclose(a.dynprm[0], 2.0 * vehicle.rotor.motor_time_constant_s)
            site = m.site(f"module{i}_rotor{r}")
            assert np.allclose(site.pos[:2], vehicle.geometry.rotor_xy_m[r - 1])
    servo = m.actuator("servo")
    assert np.allclose(servo.forcerange, [-vehicle.servo.max_torque_nm, vehicle.servo.max_torque_nm])
    assert np.allclose(servo.actrange, [-vehicle.servo.range_rad, vehicle.servo.range_rad])


def test_joint_limits_friction_damping(vehicle):
    m = compile_model(vehicle)
    j = vehicle.joints
    for name, lim in (("phi1", j.phi_limit_rad), ("phi2", j.phi_limit_rad), ("cframe", j.cframe_limit_rad),
                      ("servo", vehicle.servo.range_rad)):
        assert np.allclose(m.joint(name).range, [-lim, lim])
    for name in ("phi1", "phi2", "cframe"):
        dof = m.jnt_dofadr[m.joint(name).id]
        assert math.isclose(m.dof_frictionloss[dof], j.friction_nm) and math.isclose(m.dof_damping[dof], j.damping_nms)


@pytest.mark.parametrize("seed", range(5))
def test_angle_conventions_match_model_md(vehicle, seed):
    """R_wb = R_we R_y(θ1); R_w1 = R_we R_y(θ1) R_x(φ1); R_w2 = R_we R_y(θ2) R_x(φ2), θ2 = θ1 + cframe."""
    rng = np.random.default_rng(seed)
    m = compile_model(vehicle)
    d = mujoco.MjData(m)
    d.qpos[3:7] = rng.normal(size=4) / 2 + [1, 0, 0, 0]
    d.qpos[3:7] /= np.linalg.norm(d.qpos[3:7])
    phi1, th1, cf, phi2 = rng.uniform(-1.0, 1.0, 4)
    for name, q in (("phi1", phi1), ("servo", th1), ("cframe", cf), ("phi2", phi2)):
        d.qpos[m.jnt_qposadr[m.joint(name).id]] = q
    mujoco.mj_kinematics(m, d)
    R = {b: d.xmat[m.body(b).id].reshape(3, 3) for b in BODY_NAMES}
    R_we, th2 = R["end_effector"], th1 + cf
    assert np.allclose(R["frame"], R_we @ rot_y(th1), atol=1e-12)
    assert np.allclose(R["module1"], R_we @ rot_y(th1) @ rot_x(phi1), atol=1e-12)
    assert np.allclose(R["module2"], R_we @ rot_y(th2) @ rot_x(phi2), atol=1e-12)
    # Module hinges sit at ∓L·y_b; the rod direction q = R_wb e2 = R_we e2.
    L = vehicle.geometry.arm_length_m
    p_b = d.xpos[m.body("frame").id]
    assert np.allclose(d.xpos[m.body("module1").id], p_b - L * R["frame"][:, 1])
    assert np.allclose(d.xpos[m.body("module2").id], p_b + L * R["frame"][:, 1])
    assert np.allclose(R["frame"][:, 1], R_we[:, 1])


@pytest.mark.parametrize("servo_rad", [0.0, -math.pi / 2, math.pi / 2])
def test_only_the_feet_touch_the_floor_at_rest_height(vehicle, servo_rad):
    """At O_b height REST_HEIGHT_M, level, the feet touch z = 0 and nothing else reaches it, even with the
    tool straight down or up (collision detection on the compiled model, margin 0, ±10 µm)."""
    m = compile_model(vehicle)
    d = mujoco.MjData(m)
    d.qpos[2] = REST_HEIGHT_M - 1e-5          # 10 µm into the floor
    d.qpos[m.jnt_qposadr[m.joint("servo").id]] = servo_rad
    mujoco.mj_forward(m, d)
    touching = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g)) for pair in d.contact.geom[:d.ncon] for g in pair}
    touching.discard("floor")
    assert touching == {f"module{i}_foot{k}" for i in (1, 2) for k in (1, 2, 3, 4)}
    assert np.allclose(d.contact.dist[:d.ncon], -1e-5, atol=1e-9)
    d.qpos[2] = REST_HEIGHT_M + 1e-5          # lifted a hair: no contact at all
    mujoco.mj_forward(m, d)
    assert d.ncon == 0


@pytest.mark.parametrize("bad", [dict(mass_scale=0.0), dict(thrust_scale=float("nan")), dict(thr_mdl_fac=1.5),
                                 dict(servo_speed_scale=100.0)])
def test_overrides_refuse_bad_values_by_name(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        PlantOverrides(**bad)
