"""Fixtures: the torque-sensor dock (reads L·Δf) and the M8 screw (1.25 mm per turn, needs push and torque)."""

import math

import numpy as np
import pytest

from famdq_link.thrust_curve import command_from_thrust
from famdq_link.vehicle import GRAVITY_MPS2, load_vehicle
from famdq_sitl.fixtures import SEAT_ZONE_M, ScrewFixture, TorqueDock, quantise
from famdq_sitl.mjcf import REST_HEIGHT_M
from famdq_sitl.plant import Plant

G = GRAVITY_MPS2


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle()


def set_rotor_thrusts(plant, vehicle, module_index, thrust_n):
    u = command_from_thrust(np.broadcast_to(np.asarray(thrust_n, float), (4,)), vehicle.rotor.max_thrust_n,
                            vehicle.rotor.thr_mdl_fac)
    plant.set_rotor_commands(module_index, u)


def docked_reading(vehicle, f1_rotor, f2_rotor, steps=300):
    p = Plant(vehicle, fixture=TorqueDock((0.0, 0.0, 1.0), yaw_rad=0.4))
    set_rotor_thrusts(p, vehicle, 0, f1_rotor)
    set_rotor_thrusts(p, vehicle, 1, f2_rotor)
    p.settle_motors()
    p.step(steps)
    return p.truth()


@pytest.mark.parametrize("f1, f2", [(0.3, 0.8), (0.8, 0.3), (0.1, 0.9), (0.55, 0.45)])
def test_dock_reads_L_times_thrust_difference(vehicle, f1, f2):
    """τx^e = L (f2 − f1) for module thrusts along z_e (MODEL.md wrench map); the C-frame's weight at +L adds
    the constant −m_c·g·L, which the difference to the balanced case removes."""
    L = vehicle.geometry.arm_length_m
    balanced = docked_reading(vehicle, 0.5, 0.5)
    tr = docked_reading(vehicle, f1, f2)
    assert tr.docked and tr.fixture_kind == "torque_dock" and not tr.crashed
    assert abs((tr.torque_x_nm - balanced.torque_x_nm) - L * 4 * (f2 - f1)) <= 0.0015
    assert abs(tr.torque_x_nm - (L * 4 * (f2 - f1) - vehicle.mass.cframe_kg * G * L)) <= 0.0015
    assert tr.torque_x_nm == quantise(tr.torque_x_nm, 0.001)
    # The mount carries the rest of the weight: vertical force = −(M g − Σf) (down when thrust < weight).
    assert abs(tr.dock_force_n[2] + (vehicle.weight_n - tr.total_thrust_n)) < 2e-3
    # Held rigidly: the tool tip stays put within 0.1 mm.
    tip = tr.p_w[0] + tr.end_effector.R_w @ np.array([vehicle.geometry.tool_tip_x_m, 0, 0])
    assert np.linalg.norm(tip - [0.0, 0.0, 1.0]) < 1e-4


def test_dock_maximum_static_torque_clears_the_paper(vehicle):
    """Module-2 at full thrust, module-1 off: L·4·f_max − m_c g L = 1.067 N·m ≥ the paper's 1.019 N·m."""
    tr = docked_reading(vehicle, 0.0, vehicle.rotor.max_thrust_n)
    expected = vehicle.geometry.arm_length_m * (4 * vehicle.rotor.max_thrust_n - vehicle.mass.cframe_kg * G)
    assert abs(tr.torque_x_nm - expected) <= 0.0015
    assert tr.torque_x_nm > 1.019


def test_dock_captures_the_tip_only_when_it_arrives(vehicle):
    tip_at_rest = (vehicle.geometry.tool_tip_x_m, 0.0, REST_HEIGHT_M)
    near = Plant(vehicle, fixture=TorqueDock(tip_at_rest, engaged_at_start=False))
    far = Plant(vehicle, fixture=TorqueDock((0.3, 0.0, 0.5), engaged_at_start=False))
    assert not near.truth().docked and not far.truth().docked
    near.step(10)
    far.step(10)
    assert near.truth().docked and near.fixture.engage_count == 1
    assert not far.truth().docked and far.truth().on_ground


def yaw_torque_commands(plant, vehicle, spin_plus_n, spin_minus_n):
    """Both modules: rotors with spin +1 at one thrust, spin −1 at another. With the tool down (x_e = −z_w),
    the reaction torque about x_e is +k_m/k_f·(Σ f_spin+ − Σ f_spin−): tightening when spin+ rotors pull more."""
    f = np.where(np.array(vehicle.geometry.rotor_spin) > 0, spin_plus_n, spin_minus_n)
    set_rotor_thrusts(plant, vehicle, 0, f)
    set_rotor_thrusts(plant, vehicle, 1, f)
    plant.settle_motors()
    return vehicle.rotor.drag_torque_per_thrust_m * 2 * 2 * (spin_plus_n - spin_minus_n)


def test_screw_holds_the_vehicle_under_its_own_weight(vehicle):
    fx = ScrewFixture((0.4, 0.0, 0.2))
    p = Plant(vehicle, fixture=fx)
    p.step(1000)
    tr = p.truth()
    assert tr.docked and tr.fixture_kind == "screw" and not tr.crashed
    assert abs(tr.screw_axial_force_n - (vehicle.weight_n + fx.screw_kg * G)) < 0.01   # it pushes with its weight
    assert tr.screw_depth_m < 1e-5 and abs(tr.screw_torque_nm) < 1e-3                # but nothing turns it
    assert math.isclose(tr.theta1, -math.pi / 2, abs_tol=1e-3)                          # tool straight down
    assert np.allclose(tr.end_effector.R_w[:, 0], [0, 0, -1], atol=1e-3)


def test_screw_advances_one_pitch_per_turn_when_pushed_and_turned(vehicle):
    """Push (weight − thrust ≈ 1.7 N) and a rotor reaction torque T above the thread friction T_f: the vehicle
    turns with the screw as ψ = ½ (T − T_f)/I t², and the depth follows 1.25 mm per turn exactly."""
    fx = ScrewFixture((0.4, 0.0, 0.2), running_torque_nm=0.004, depth_torque_nm_per_m=0.0)
    p = Plant(vehicle, fixture=fx)
    torque = yaw_torque_commands(p, vehicle, 0.7, 0.0)
    turn_q = p.model.jnt_qposadr[p.model.joint("screw_turn").id]
    yaw0 = math.atan2(p.truth().frame.R_w[1, 0], p.truth().frame.R_w[0, 0])
    t = 1.0
    p.step(round(t / p.dt_s))
    tr = p.truth()
    psi = float(p.data.qpos[turn_q])
    assert tr.screw_axial_force_n > fx.engage_force_n
    t_f = fx.running_torque_nm + fx.thread_friction_m * tr.screw_axial_force_n
    assert math.isclose(psi, 0.5 * (torque - t_f) / fx.axis_inertia_kgm2 * t * t, rel_tol=0.05)
    assert tr.screw_depth_m > 2e-5
    # 1.25 mm per turn, up to the thread constraint's compliance (≈ 1 µm per N of push)
    assert abs(tr.screw_depth_m - fx.pitch_m / (2 * math.pi) * psi) < 1e-6 * (1 + tr.screw_axial_force_n)
    assert math.isclose(tr.screw_torque_nm, t_f, rel_tol=0.1, abs_tol=3e-4)        # the bit feels the thread
    yaw = math.atan2(tr.frame.R_w[1, 0], tr.frame.R_w[0, 0])
    assert math.isclose(yaw - yaw0, -psi, abs_tol=1e-3)                            # turning about −z_w
    assert not tr.crashed


def test_screw_does_not_advance_without_push_or_below_thread_friction(vehicle):
    # Pushed with ≈ 1.7 N but the torque (0.017 N·m) is below the default running torque (0.05 N·m).
    p = Plant(vehicle, fixture=ScrewFixture((0.4, 0.0, 0.2)))
    yaw_torque_commands(p, vehicle, 0.7, 0.0)
    p.step(1000)
    assert p.truth().screw_depth_m < 1e-5
    # Turned hard (0.023 N·m, above a low running torque) but barely pushed (≈ 0.5 N < 1 N): the thread does not catch.
    fx = ScrewFixture((0.4, 0.0, 0.2), running_torque_nm=0.004, depth_torque_nm_per_m=0.0)
    p = Plant(vehicle, fixture=fx)
    hold = vehicle.weight_n + fx.screw_kg * G - 0.5
    yaw_torque_commands(p, vehicle, 0.98, hold / 4 - 0.98)
    p.step(1000)
    tr = p.truth()
    assert 0.0 < tr.screw_axial_force_n < fx.engage_force_n
    assert tr.screw_depth_m < 1e-5


@pytest.mark.parametrize("bad", [dict(position_w=(0, 0)), dict(position_w=(0, float("nan"), 1)), dict(pitch_m=0.0),
                                 dict(engage_force_n=-1.0)])
def test_screw_refuses_bad_settings_by_name(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        ScrewFixture(**bad)


def test_dock_refuses_bad_settings_by_name():
    with pytest.raises(ValueError, match="position_w"):
        TorqueDock(position_w=(1.0, 2.0))
    with pytest.raises(ValueError, match="resolution_nm"):
        TorqueDock(resolution_nm=0.0)


def test_dock_sees_the_rotor_reaction_torques(vehicle):
    """Rotors with spin +1 (CCW from above) at f+, spin −1 at f−, on both modules, level: the vehicle twists the
    mount about z by −k_m/k_f·2·2·(f+ − f−) (reaction of a CCW rotor is clockwise)."""
    k = vehicle.rotor.drag_torque_per_thrust_m
    spin = np.array(vehicle.geometry.rotor_spin)

    def reading(f_plus, f_minus):
        p = Plant(vehicle, fixture=TorqueDock((0.0, 0.0, 1.0)))
        for i in (0, 1):
            set_rotor_thrusts(p, vehicle, i, np.where(spin > 0, f_plus, f_minus))
        p.settle_motors()
        p.step(800)                 # the weld's yaw compliance against the vehicle's yaw inertia settles in ≈ 0.5 s
        return p.truth().dock_torque_nm

    base, twisted = reading(0.5, 0.5), reading(0.8, 0.2)
    assert abs((twisted[2] - base[2]) - (-k * 4 * (0.8 - 0.2))) < 5e-5
    assert abs(twisted[0] - base[0]) < 1e-3                                    # no roll from it


def test_screw_seats_at_full_depth(vehicle):
    """A coarse test thread (50 mm/turn, 1 mm long) so it bottoms out in a second: the head seats, depth stops."""
    fx = ScrewFixture((0.4, 0.0, 0.2), pitch_m=0.05, length_m=0.001, running_torque_nm=0.004,
                      depth_torque_nm_per_m=0.0)
    p = Plant(vehicle, fixture=fx)
    yaw_torque_commands(p, vehicle, 0.7, 0.0)
    p.step(1500)
    depth_1 = p.truth().screw_depth_m
    p.step(500)
    tr = p.truth()
    assert fx.length_m - SEAT_ZONE_M - 2e-5 <= depth_1 <= fx.length_m + 1e-5
    assert abs(tr.screw_depth_m - depth_1) < 1e-5 and tr.screw_seated               # it stays seated
    assert abs(p.data.qvel[p.model.jnt_dofadr[p.model.joint("screw_turn").id]]) < 1e-3
    assert tr.screw_torque_nm > 0.01 and not tr.crashed                              # the bit still drives it
