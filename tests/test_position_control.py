"""The cascaded position controller on an ideal double integrator M p̈ = f − M g e3: closed forms."""

import dataclasses
import math

import numpy as np
import pytest

from famdq_link.control.position import PositionController
from famdq_link.gains import load_gains
from famdq_link.vehicle import GRAVITY_MPS2, load_vehicle

VEHICLE = load_vehicle()
GAINS = load_gains()
M = VEHICLE.total_mass_kg
DT = 0.001


def _controller(**velocity_overrides):
    vg = dataclasses.replace(GAINS.velocity, **velocity_overrides)
    return PositionController(M, GAINS.position, vg)


def _simulate(ctrl, p_ref, duration_s, plant_mass_kg=M, p0=(0.0, 0.0, 0.0), record_integrator=False):
    """Zero-order hold of the commanded force on an exact double integrator (plant mass may differ)."""
    p, v = np.array(p0, float), np.zeros(3)
    xs, integ, sat = [], [], []
    for _ in range(int(round(duration_s / DT))):
        out = ctrl.update(p, v, p_ref, (0, 0, 0), (0, 0, 0), DT)
        a = np.array(out.f_w) / plant_mass_kg - [0, 0, GRAVITY_MPS2]
        p = p + v * DT + 0.5 * a * DT * DT
        v = v + a * DT
        xs.append(p.copy())
        if record_integrator:
            integ.append(list(ctrl.integrator_mps2))
            sat.append(out.saturated)
    return np.array(xs), np.array(integ), np.array(sat)


def test_second_order_step_matches_the_closed_form():
    # Integrator and derivative off: the cascade is p̈ + kv ṗ + kp kv p = kp kv r.
    ctrl = _controller(ki_per_s2=0.0, kd=0.0)
    zeta, wn = GAINS.position_damping, GAINS.position_natural_frequency_rad_s
    step = 0.3                                       # small enough that no limit acts
    xs, _, _ = _simulate(ctrl, (step, 0.0, 0.0), 4.0)
    x = xs[:, 0]
    overshoot = (x.max() - step) / step
    expected = math.exp(-math.pi * zeta / math.sqrt(1 - zeta * zeta))
    assert overshoot == pytest.approx(expected, abs=0.002)          # 4.3 % for the file's gains
    t_peak = (np.argmax(x) + 1) * DT
    assert t_peak == pytest.approx(math.pi / (wn * math.sqrt(1 - zeta * zeta)), rel=0.01)
    # 2 % settling time ≈ 4 / (ζ ω_n) = 1.6 s; after 2.5 s we are well inside.
    assert np.all(np.abs(x[int(2.5 / DT):] - step) < 0.02 * step)
    np.testing.assert_allclose(xs[:, 1:], 0.0, atol=1e-12)            # no cross-coupling


def _closed_form_third_order(kp, kv, ki, step, t):
    """x(t) of p̈ = kv e_v + ki ∫e_v, e_v = kp (r − p) − ṗ, from rest: state (p, v, ∫e_v)."""
    A = np.array([[0.0, 1.0, 0.0],
                  [-kv * kp, -kv, ki],
                  [-kp, -1.0, 0.0]])
    b = np.array([0.0, kv * kp, kp]) * step
    x_eq = np.linalg.solve(A, -b)
    w, V = np.linalg.eig(A)
    c = np.linalg.solve(V, -x_eq)                    # x(0) = 0
    x = (V @ (c[:, None] * np.exp(np.outer(w, t)))).real.T + x_eq
    return x[:, 0]


def test_with_integrator_matches_the_linear_closed_form():
    ctrl = _controller(kd=0.0)
    g = GAINS
    step = 0.2
    xs, _, _ = _simulate(ctrl, (0.0, step, 0.0), 5.0)
    t = np.arange(1, len(xs) + 1) * DT
    ref = _closed_form_third_order(g.position.kp_per_s, g.velocity.kp_per_s, g.velocity.ki_per_s2, step, t)
    assert np.max(np.abs(xs[:, 1] - ref)) < 0.002 * step
    over_sim = xs[:, 1].max() - step
    over_ref = ref.max() - step
    assert over_sim == pytest.approx(over_ref, abs=0.001 * step)


def test_integrator_removes_a_mass_error():
    # Plant 10 % heavier than the model: without integrator the height sags by Δa/(kp kv);
    # with it the error goes to zero.
    heavy = 1.1 * M
    sag = GRAVITY_MPS2 * (1 - M / heavy)             # acceleration deficit at hover, m/s²
    kp, kv = GAINS.position.kp_per_s, GAINS.velocity.kp_per_s
    xs, _, _ = _simulate(_controller(ki_per_s2=0.0), (0.0, 0.0, 1.0), 6.0, plant_mass_kg=heavy, p0=(0, 0, 1.0))
    # p̈ = (M/heavy)(a + g) − g: steady state (M/heavy) kp kv e = sag → e = sag·heavy/(M kp kv).
    assert 1.0 - xs[-1, 2] == pytest.approx(sag * heavy / (M * kp * kv), rel=1e-3)
    xs, _, _ = _simulate(_controller(), (0.0, 0.0, 1.0), 15.0, plant_mass_kg=heavy, p0=(0, 0, 1.0))
    assert abs(1.0 - xs[-1, 2]) < 1e-3


def test_anti_windup_bounds_the_integrator_under_saturation():
    ctrl = _controller()
    lim = GAINS.velocity.integrator_limit_mps2
    # A 6 m step saturates speed and acceleration for seconds.
    xs, integ, sat = _simulate(ctrl, (6.0, 0.0, 0.0), 10.0, record_integrator=True)
    assert sat[:100].all()
    assert np.all(np.abs(integ) <= lim + 1e-12)
    # While the acceleration is saturated and pushed, nothing is integrated on that axis.
    assert np.all(integ[:100, 0] == 0.0)
    # Big step, little overshoot (no windup kick): < 2 % of the step.
    assert xs[:, 0].max() - 6.0 < 0.12
    assert abs(xs[-1, 0] - 6.0) < 0.01


def test_integrator_never_exceeds_its_limit_on_an_impossible_demand():
    # Plant 3× heavier: even full climb acceleration cannot hold it; the integrator saturates at its limit.
    ctrl = _controller()
    lim = GAINS.velocity.integrator_limit_mps2
    _, integ, _ = _simulate(ctrl, (0.0, 0.0, 1.0), 5.0, plant_mass_kg=3 * M, p0=(0, 0, 1.0), record_integrator=True)
    assert np.all(np.abs(integ) <= lim + 1e-12)


def test_hover_force_is_the_weight_and_limits_hold():
    ctrl = _controller()
    out = ctrl.update((0, 0, 1), (0, 0, 0), (0, 0, 1), (0, 0, 0), (0, 0, 0), 0.005)
    assert out.f_w == pytest.approx((0.0, 0.0, VEHICLE.weight_n))
    assert not out.saturated
    vg = GAINS.velocity
    out = ctrl.update((0, 0, 1), (0, 0, 0), (100, 100, -100), (0, 0, 0), (0, 0, 0), 0.005)
    assert np.linalg.norm(out.v_sp_w) == pytest.approx(GAINS.position.max_speed_mps)
    assert out.saturated
    out = ctrl.update((0, 0, 1), (0, 0, 0), (0, 0, 1), (0, 0, 0), (20, 20, -20), 0.005)
    assert math.hypot(*out.a_w[:2]) == pytest.approx(vg.max_accel_xy_mps2)
    assert out.a_w[2] == pytest.approx(-vg.max_descent_accel_mps2)
    assert out.f_w[2] == pytest.approx(M * (GRAVITY_MPS2 - vg.max_descent_accel_mps2)) and out.f_w[2] > 0.0
    out = ctrl.update((0, 0, 1), (0, 0, 0), (0, 0, 1), (0, 0, 0), (0, 0, 20), 0.005)
    assert out.a_w[2] == pytest.approx(vg.max_climb_accel_mps2)
