"""The interaction experiments (famdq_link/interaction.py): the static-torque ramp on the torque-sensor dock and
screw driving, as pure profiles checked against closed forms, and short versions of both flown end to end in the
lock-step SITL (docked start, arm in place, no take-off, disarm in place) with the paper's bounds."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from famdq_link.allocation import AllocationLimits, allocate
from famdq_link.config import ConfigError
from famdq_link.control.linalg3 import twist_y
from famdq_link.frames import rot_x, rot_y, rot_z
from famdq_link.mission import KINDS, mission_from_dict
from famdq_link.state import VehicleState
from famdq_link.vehicle import GRAVITY_MPS2, load_vehicle
from famdq_sitl.scenario import bundled_scenario, load_scenario, scenario_from_dict
from famdq_sitl.fixtures import SEAT_ZONE_M

VEHICLE = load_vehicle()
PAPER_TORQUE_NM = 1.019


def _anchored(table, p_w=(0.0, 0.0, 1.0), R_we=np.eye(3)):
    m = mission_from_dict(table)
    m.anchor(np.array(p_w), R_we, VEHICLE)
    return m


def _state(p_w, R_wb, theta1=0.0):
    return VehicleState(t_s=0.0, p_w=np.array(p_w, dtype=float), v_w=np.zeros(3), R_wb=R_wb, omega_b=np.zeros(3),
                        R_we=R_wb @ rot_y(theta1).T, phi_rad=(0.0, 0.0), theta_rad=(theta1, theta1))


# ---- pure profiles ----------------------------------------------------------------------------------------

def test_interaction_kinds_are_registered_and_docked():
    assert {"torque_ramp", "screw_drive"} <= set(KINDS)
    for kind in ("torque_ramp", "screw_drive"):
        m = mission_from_dict({"kind": kind})
        assert m.docked and m.duration_s > 0 and not m.anchored


def test_torque_ramp_saturates_the_allocation_at_f_max_and_f_min_exactly():
    """With the position loop's M g plus the mission's feed-forward, the allocation (vehicle limits) at the peak
    gives one module f_max and the other f_min: τx^e = L (f_max − f_min) = vehicle.attainable_torque_x_nm."""
    m = _anchored({"kind": "torque_ramp", "side_force_n": 0.0})
    s = m.spec
    t_peak = s.support_s + s.settle_s + s.ramp_s
    ref = m.reference(t_peak)
    f_e = np.array([0.0, 0.0, VEHICLE.total_mass_kg * GRAVITY_MPS2]) + ref.f_ff_e
    assert f_e[2] == pytest.approx(VEHICLE.module_max_thrust_n + VEHICLE.module_min_thrust_n)
    assert ref.tau_ff_e[0] == pytest.approx(-s.peak_torque_nm) and s.peak_torque_nm > VEHICLE.attainable_torque_x_nm
    a = allocate(f_e, ref.tau_ff_e[0], ref.tau_ff_e[2], VEHICLE.geometry.arm_length_m,
                 limits=AllocationLimits.from_vehicle(VEHICLE))
    assert a.thrust_n[0] == pytest.approx(VEHICLE.module_max_thrust_n, abs=1e-9)
    assert a.thrust_n[1] == pytest.approx(VEHICLE.module_min_thrust_n, abs=1e-9)
    assert a.achieved_tau_e[0] == pytest.approx(-VEHICLE.attainable_torque_x_nm, abs=1e-9)


def test_torque_ramp_side_force_tilts_only_the_low_module_past_the_f_min_bound():
    """Default side force c: the low module (2) gets t_2 = (c, 0, low_vertical_n), the high one (1) stays along z_e
    at f_max; τx^e = −L (f_max − low_vertical_n), beyond the f_min bound, with |t_2| ≥ f_min and θ2 inside ±90°."""
    m = _anchored({"kind": "torque_ramp"})
    s = m.spec
    ref = m.reference(s.support_s + s.settle_s + s.ramp_s)
    f_e = np.array([0.0, 0.0, VEHICLE.total_mass_kg * GRAVITY_MPS2]) + ref.f_ff_e
    L = VEHICLE.geometry.arm_length_m
    a = allocate(f_e, ref.tau_ff_e[0], ref.tau_ff_e[2], L, limits=AllocationLimits.from_vehicle(VEHICLE))
    # The allocator places τx before τz (its priority order), while module-1 still carries half the side force
    # (t_1x = c/2): τx is scaled to |t_1| = f_max with t_1z = √(f_max² − (c/2)²), then τz brings t_1x to 0.
    t1z = math.sqrt(VEHICLE.module_max_thrust_n ** 2 - (0.5 * s.side_force_n) ** 2)
    assert a.thrust_n[0] == pytest.approx(t1z, abs=1e-9)
    assert a.theta_rad[0] == pytest.approx(0.0, abs=1e-9)
    t2z = f_e[2] - t1z
    assert a.thrust_n[1] == pytest.approx(math.hypot(s.side_force_n, t2z), abs=1e-9)
    assert a.thrust_n[1] > VEHICLE.module_min_thrust_n and abs(a.theta_rad[1]) < VEHICLE.joints.cframe_limit_rad
    assert a.achieved_tau_e[0] == pytest.approx(-L * (t1z - t2z), abs=1e-9)
    assert -a.achieved_tau_e[0] > VEHICLE.attainable_torque_x_nm           # past the f_min bound


def test_torque_ramp_profile_is_linear_then_released_torque_first():
    m = _anchored({"kind": "torque_ramp", "support_s": 2.0, "settle_s": 1.0, "ramp_s": 10.0, "peak_torque_nm": 1.3,
                   "peak_hold_s": 1.0, "release_s": 2.0})
    assert m.duration_s == pytest.approx(16.0)
    weight = VEHICLE.total_mass_kg * GRAVITY_MPS2
    assert m.reference(0.0).f_ff_e[2] == pytest.approx(-weight)                  # support 0: motors at idle
    for t, tau in ((3.0, 0.0), (5.5, 0.325), (8.0, 0.65), (13.0, 1.3), (14.0, 1.3)):
        assert abs(m.reference(t).tau_ff_e[0]) == pytest.approx(tau, abs=1e-9)
    mid = m.reference(15.0)                                                       # end of the torque release
    assert mid.tau_ff_e[0] == pytest.approx(0.0, abs=1e-12) and mid.f_ff_e[2] > -weight + 3.0
    end = m.reference(16.0)
    assert end.f_ff_e[2] == pytest.approx(-weight) and end.tau_ff_e[0] == pytest.approx(0.0)
    side = m.reference(8.0)                      # the side force: only on the module going to f_min (t_1x = 0)
    L = VEHICLE.geometry.arm_length_m
    assert side.f_ff_e[0] + side.tau_ff_e[2] / L == pytest.approx(0.0, abs=1e-12)


def test_screw_drive_turns_and_follows_the_thread():
    R_we0 = rot_z(0.4) @ rot_y(math.pi / 2)                         # tool down
    p0 = np.array([0.1, -0.2, 0.43])
    m = _anchored({"kind": "screw_drive", "depth_m": 0.024, "pitch_m": 0.00125, "overturn_turns": 0.25,
                   "turn_rate_rad_s": 2.5}, p0, R_we0)
    t0, t1 = m.turning_window_s
    x_e = R_we0[:, 0]
    assert x_e == pytest.approx([0.0, 0.0, -1.0], abs=1e-12)
    for t in np.linspace(t0, t1, 37):
        r = m.reference(t)
        R_rel = R_we0.T @ r.R_we                                    # = R_x(α)
        a = math.atan2(R_rel[2, 1], R_rel[1, 1])
        assert R_rel == pytest.approx(rot_x(a), abs=1e-9)
        depth = float((r.p_w - p0) @ x_e)
        assert np.linalg.norm(r.p_w - p0 - depth * x_e) < 1e-12      # along the tool axis only
        assert 0.0 <= depth <= 0.024 + 1e-12
        assert r.omega_we == pytest.approx(float(r.omega_we @ x_e) * x_e, abs=1e-12)
    end = m.reference(t1)
    assert float((end.p_w - p0) @ x_e) == pytest.approx(0.024)
    turns = (0.024 / 0.00125 + 0.25)
    assert m.spec.turn_angle_rad == pytest.approx(2 * math.pi * turns)
    r = m.reference(0.5 * (t0 + t1))
    assert r.f_ff_e[0] == pytest.approx(m.spec.push_n) and r.tau_ff_e[0] > 0.0   # push into the work, tighten


def test_docked_reference_holds_the_servo_and_follows_the_estimate():
    """With the state: p/v are the estimate's (no position feedback against the fixture), and the controller's
    servo command twist_y(R_we,dᵀ R_wb) is the held angle while the rod direction q_d is unchanged."""
    R_we0 = rot_z(0.3) @ rot_y(math.pi / 2)
    m = _anchored({"kind": "screw_drive"}, (0, 0, 0.4), R_we0)
    rng = np.random.default_rng(3)
    for _ in range(50):
        R_wb = rot_z(rng.uniform(-3, 3)) @ rot_x(rng.uniform(-0.1, 0.1)) @ rot_y(rng.uniform(-0.3, 0.3))
        st = _state(rng.normal(size=3), R_wb, theta1=-math.pi / 2)
        t = rng.uniform(0, m.duration_s)
        plain, held = m.reference(t), m.reference(t, st)
        assert held.p_w == pytest.approx(st.p_w) and held.v_w == pytest.approx(st.v_w)
        assert held.R_we[:, 1] == pytest.approx(plain.R_we[:, 1], abs=1e-9)
        assert twist_y((held.R_we.T @ R_wb).tolist()) == pytest.approx(-math.pi / 2, abs=1e-9)


@pytest.mark.parametrize("table, key", [
    ({"kind": "torque_ramp", "ramp_s": -1.0}, "ramp_s"),
    ({"kind": "torque_ramp", "direction": 2}, "direction"),
    ({"kind": "screw_drive", "push_n": 0.0}, "push_n"),
    ({"kind": "screw_drive", "torque_ff_nm": [0.1]}, "torque_ff_nm"),
    ({"kind": "screw_drive", "depth_m": 0.001, "overturn_turns": 0.0, "turn_rate_rad_s": 20.0}, "spin_up_s"),
    ({"kind": "screw_drive", "bogus": 1}, "bogus"),
])
def test_bad_interaction_tables_name_the_key(table, key):
    with pytest.raises(ConfigError) as e:
        mission_from_dict({"mission": table}["mission"], None, "mission")
    assert key in str(e.value)


# ---- lock-step SITL -----------------------------------------------------------------------------------------

def _short(name: str, mission: dict, **top) -> object:
    data = _toml_dict(bundled_scenario(name))
    data["mission"].update(mission)
    data.update(top)
    return scenario_from_dict(data)


def _toml_dict(path):
    import tomllib
    with open(path, "rb") as fh:
        return tomllib.load(fh)


def _phases(sim):
    return [e.text for e in sim.controller.events if e.kind == "phase"]


@pytest.mark.timeout(180)
def test_static_torque_on_the_dock_reaches_the_bound():
    from famdq_sitl.lockstep import run_scenario
    s = _short("torque", {"support_s": 1.0, "settle_s": 0.5, "ramp_s": 3.0, "peak_hold_s": 1.0, "release_s": 1.0},
               duration_s=15.0, window={"relative_to": "mission", "start_s": 1.5, "end_s": 5.5})
    peak = {"tq": 0.0, "supported": 0.0}

    def on_tick(sim):
        tr = sim.truth
        assert tr.docked and not tr.crashed
        peak["tq"] = max(peak["tq"], abs(tr.torque_x_nm))

    m, sim = run_scenario(s, on_tick=on_tick)
    j = m.to_json()
    assert j["completed"] and not j["crashed"] and j["failsafes"] == [], (j, _phases(sim))
    assert j["final_phase"] == "done"
    phases = " ".join(_phases(sim))
    assert "interact" in phases and "takeoff" not in phases and "land " not in phases
    bound = VEHICLE.attainable_torque_x_nm
    tq = j["fixture"]["max_torque_nm"]
    assert tq == pytest.approx(peak["tq"])
    assert tq >= PAPER_TORQUE_NM and tq >= 0.95 * bound, tq
    # Physics: no more than one module at f_max against nothing (a module cannot push down), plus the C-frame's
    # weight moment (4 g at L) and a sensor count or two.
    L = VEHICLE.geometry.arm_length_m
    assert tq <= L * VEHICLE.module_max_thrust_n + VEHICLE.mass.cframe_kg * GRAVITY_MPS2 * L + 0.005
    assert tq / VEHICLE.total_mass_kg >= 2.28
    assert not any(fc.commander.armed for fc in sim.fcs)


@pytest.mark.timeout(180)
def test_screw_is_driven_to_full_depth_with_continuous_torque():
    from famdq_sitl.lockstep import run_scenario
    from famdq_tools.report_sweep import torque_continuity
    depth = 0.003                                                   # a 3 mm screw: 2.4 turns (the bundled one: 24 mm)
    s = _short("screw", {"depth_m": depth, "torque_ff_nm": [0.06, 0.1], "support_s": 1.5, "hold_s": 0.5,
                         "release_s": 1.0},
               duration_s=25.0, window={"relative_to": "mission", "start_s": 2.0, "end_s": 6.0},
               fixture={"kind": "screw", "position_w_m": [0.0, 0.0, 0.3], "screw_length_m": depth})
    rows = []

    def on_tick(sim):
        tr = sim.truth
        assert not tr.crashed
        rows.append((tr.t_s, tr.screw_depth_m, tr.screw_torque_nm, tr.screw_axial_force_n, tr.screw_seated))

    m, sim = run_scenario(s, on_tick=on_tick)
    j = m.to_json()
    assert j["completed"] and not j["crashed"] and j["failsafes"] == [], (j, _phases(sim))
    t, d, q, f, seated = (np.array(c) for c in zip(*rows))
    assert j["fixture"]["screw_depth_m"] >= depth - SEAT_ZONE_M
    assert seated.any()
    k_seat = int(np.argmax(seated))
    driving = (d > 5e-4) & (np.arange(len(t)) < k_seat)
    assert driving.sum() > 100
    assert np.all(f[driving] >= 1.0)                                 # pushed all the way (the thread catches at 1 N)
    # The report's continuity figure, over the tightening of this short screw (start until it seats).
    cont = torque_continuity(t[:k_seat + 1], d[:k_seat + 1], q[:k_seat + 1])
    assert cont is not None and cont["fraction_on"] >= 0.99 and cont["longest_gap_s"] <= 0.1, cont
    assert np.all(np.diff(d[driving]) > -2e-5)                       # never backs out while driving
    assert not any(fc.commander.armed for fc in sim.fcs)


@pytest.mark.parametrize("fixture, key", [
    ({"kind": "screw", "screw_length_m": 0.0}, "screw_length_m"),
    ({"kind": "torque_dock", "yaw_deg": 400.0}, "yaw_deg"),
    ({"kind": "vise"}, "kind"),
])
def test_bad_fixture_keys_name_the_key(fixture, key):
    data = _toml_dict(bundled_scenario("screw"))
    data["fixture"] = fixture
    with pytest.raises(ConfigError) as e:
        scenario_from_dict(data)
    assert key in str(e.value)


def test_fixture_keys_reach_the_plant_fixture():
    from famdq_sitl.lockstep import build_fixture
    data = _toml_dict(bundled_scenario("screw"))
    data["fixture"] = {"kind": "screw", "position_w_m": [0.1, 0.2, 0.3], "yaw_deg": 30.0, "screw_length_m": 0.012}
    fx = build_fixture(scenario_from_dict(data))
    assert fx.length_m == 0.012 and fx.yaw_rad == pytest.approx(math.radians(30.0)) and fx.position_w == (0.1, 0.2, 0.3)
    dock = build_fixture(load_scenario(bundled_scenario("torque")))
    assert dock.kind == "torque_dock" and dock.position_w == (0.0, 0.0, 1.0) and dock.yaw_rad == 0.0
