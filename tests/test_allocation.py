"""The closed-form allocation (famdq_link.allocation): round trip, branches, degenerate and saturated demands."""

import math
import re

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from famdq_link.allocation import AllocationLimits, allocate
from famdq_link.frames import rot_x, rot_y, rotation_angle
from famdq_link.model import module_rotation_e, wrench
from famdq_link.vehicle import load_vehicle

L = 0.275
VEHICLE = load_vehicle()
LIMITS = AllocationLimits.from_vehicle(VEHICLE)
F_MIN, F_MAX = LIMITS.thrust_limits_n

force = st.floats(-20.0, 20.0, allow_nan=False)
torque = st.floats(-3.0, 3.0, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)


def _round_trip_ok(a, f_e, tx, tz, L_m, rel=1e-9):
    f, tau = wrench(a.thrust_n, a.phi_rad, a.theta_rad, L_m)
    scale = 1.0 + np.linalg.norm(f_e) + abs(tx) / L_m + abs(tz) / L_m
    # 4e-9: below zero_thrust_n = 1e-9 N per module the attitude is held, not solved.
    np.testing.assert_allclose(f, f_e, atol=4e-9 + rel * scale)
    np.testing.assert_allclose(tau, [tx, 0.0, tz], atol=(4e-9 + rel * scale) * L_m)


def _seeded(n, seed):
    """n random demands (fx, fy, fz, τx, τz) from a fixed seed: the bulk of the 'thousands' (fast);
    hypothesis adds the edge cases and shrinking on top."""
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-20, 20, (n, 3)), rng.uniform(-3, 3, (n, 2))])


def test_round_trip_on_thousands_of_seeded_wrenches():
    for fx, fy, fz, tx, tz in _seeded(5000, 1):
        a = allocate([fx, fy, fz], tx, tz, L)
        _round_trip_ok(a, [fx, fy, fz], tx, tz, L)
        assert a.thrust_n[0] * math.sin(a.phi_rad[0]) == pytest.approx(a.thrust_n[1] * math.sin(a.phi_rad[1]),
                                                                        abs=1e-9 * (1 + abs(fy)))


def test_branch_choice_on_thousands_of_seeded_cases():
    rng = np.random.default_rng(2)
    for (fx, fy, fz, tx, tz), cur in zip(_seeded(3000, 3), rng.uniform(-math.pi, math.pi, (3000, 4))):
        current = ((cur[0], cur[1]), (cur[2], cur[3]))
        a = allocate([fx, fy, fz], tx, tz, L, current)
        _round_trip_ok(a, [fx, fy, fz], tx, tz, L)
        for i in range(2):
            R_cur = module_rotation_e(*current[i])
            tr = np.trace(R_cur.T @ module_rotation_e(a.phi_rad[i], a.theta_rad[i]))
            tr_other = np.trace(R_cur.T @ module_rotation_e(math.pi - a.phi_rad[i], a.theta_rad[i] + math.pi))
            assert tr >= tr_other - 1e-9


def test_limits_hold_on_thousands_of_seeded_demands():
    rng = np.random.default_rng(4)
    for (fx, fy, fz, tx, tz), q in zip(_seeded(3000, 5), rng.uniform(-2, 2, (3000, 2))):
        a = allocate([fx, fy, abs(fz) * 2], tx, tz, L, ((0.0, q[0]), (0.0, q[1])), limits=LIMITS)
        for i in range(2):
            assert F_MIN - 1e-9 <= a.thrust_n[i] <= F_MAX + 1e-9
            assert abs(a.phi_rad[i]) <= LIMITS.phi_limit_rad + 1e-9
        assert abs(a.theta_rad[1] - a.theta_rad[0]) <= LIMITS.cframe_limit_rad + 1e-12


@settings(max_examples=300, deadline=None)
@given(force, force, force, torque, torque, st.floats(0.06, 1.0))
def test_round_trip_through_the_wrench_map(fx, fy, fz, tx, tz, L_m):
    a = allocate([fx, fy, fz], tx, tz, L_m)
    _round_trip_ok(a, [fx, fy, fz], tx, tz, L_m)
    assert not a.saturated and a.scale == (1.0, 1.0, 1.0, 1.0)
    # The balancing constraint t_1y = t_2y, i.e. f1 sinφ1 = f2 sinφ2.
    assert a.thrust_n[0] * math.sin(a.phi_rad[0]) == pytest.approx(a.thrust_n[1] * math.sin(a.phi_rad[1]),
                                                                    abs=1e-9 * (1 + abs(fy)))
    assert all(f >= 0.0 for f in a.thrust_n)
    np.testing.assert_allclose(a.wrench_error, 0.0, atol=1e-8 * (1 + abs(fx) + abs(fy) + abs(fz) + 10))


@settings(max_examples=300, deadline=None)
@given(force, force, force, torque, torque, angle, angle, angle, angle)
def test_branch_choice_is_the_closest_attitude(fx, fy, fz, tx, tz, p1, q1, p2, q2):
    current = ((p1, q1), (p2, q2))
    a = allocate([fx, fy, fz], tx, tz, L, current)
    _round_trip_ok(a, [fx, fy, fz], tx, tz, L)
    for i in range(2):
        if a.degenerate[i]:
            continue
        R_cur = module_rotation_e(*current[i])
        R_d = module_rotation_e(a.phi_rad[i], a.theta_rad[i])
        # The other branch gives the same thrust axis; the chosen one is at least as close.
        other_phi = math.pi - a.phi_rad[i]
        t = R_d[:, 2]
        other_theta = a.theta_rad[i] + math.pi
        R_o = module_rotation_e(other_phi, other_theta)
        np.testing.assert_allclose(R_o[:, 2], t, atol=1e-9)
        assert np.trace(R_cur.T @ R_d) >= np.trace(R_cur.T @ R_o) - 1e-9


def test_paper_two_branch_example():
    # Paper: f = 1, φ = π/3, θ = π/4 gives the same thrust as φ = 2π/3, θ = −3π/4.
    tA = module_rotation_e(math.pi / 3, math.pi / 4)[:, 2]
    tB = module_rotation_e(2 * math.pi / 3, -3 * math.pi / 4)[:, 2]
    np.testing.assert_allclose(tA, tB, atol=1e-15)
    f_e = 2.0 * tA                                      # both modules the same, no torque
    a = allocate(f_e, 0.0, 0.0, L)
    assert a.branch == ("A", "A")
    np.testing.assert_allclose(a.phi_rad, [math.pi / 3] * 2, atol=1e-12)
    np.testing.assert_allclose(a.theta_rad, [math.pi / 4] * 2, atol=1e-12)
    np.testing.assert_allclose(a.thrust_n, [1.0, 1.0], atol=1e-12)
    near_B = ((2 * math.pi / 3 - 0.1, -3 * math.pi / 4 + 0.1),) * 2
    b = allocate(f_e, 0.0, 0.0, L, near_B)
    assert b.branch == ("B", "B")
    np.testing.assert_allclose(b.phi_rad, [2 * math.pi / 3] * 2, atol=1e-12)
    np.testing.assert_allclose(b.theta_rad, [-3 * math.pi / 4] * 2, atol=1e-12)
    # A joint limit below 90° excludes branch B whatever the current attitude.
    c = allocate(f_e, 0.0, 0.0, L, near_B, phi_limit_rad=1.309)
    assert c.branch == ("A", "A")


def _path_step_angles(demands, current):
    steps, branches = [], []
    for f_e, tx, tz in demands:
        a = allocate(f_e, tx, tz, L, current)
        _round_trip_ok(a, f_e, tx, tz, L)
        if current is not None:
            steps.append(max(rotation_angle(module_rotation_e(*current[i]),
                                            module_rotation_e(a.phi_rad[i], a.theta_rad[i])) for i in range(2)))
        current = ((a.phi_rad[0], a.theta_rad[0]), (a.phi_rad[1], a.theta_rad[1]))
        branches.append(a.branch)
    return steps, branches


def test_branch_continuity_along_a_smooth_wrench_path():
    # A wandering demand around hover (lateral forces and torques on smooth sines): no branch flip,
    # module attitudes move in small steps.
    s = np.linspace(0.0, 4 * math.pi, 800)
    demands = [([1.5 * math.sin(u), 1.2 * math.cos(1.3 * u), 4.4 + 1.0 * math.sin(0.7 * u)],
                0.8 * math.sin(2 * u), 0.4 * math.cos(u)) for u in s]
    steps, branches = _path_step_angles(demands, ((0.0, 0.0), (0.0, 0.0)))
    assert set(branches) == {("A", "A")}
    assert max(steps[1:]) < 0.05


def test_passing_phi_90_switches_branch_without_an_attitude_jump():
    # Thrust vector of each module swung in the y–z plane from up, through −y (φ = 90°), to
    # beyond: branch A would flip θ by π there; the closest-attitude choice continues on B.
    alphas = np.radians(np.arange(0.0, 170.0, 0.5))
    demands = [([0.0, -2.0 * math.sin(a), 2.0 * math.cos(a)], 0.0, 0.0) for a in alphas]
    steps, branches = _path_step_angles(demands, ((0.0, 0.0), (0.0, 0.0)))
    assert max(steps) < math.radians(0.5) * 1.01
    assert branches[0] == ("A", "A") and branches[-1] == ("B", "B")


def test_zero_thrust_holds_the_current_attitude():
    a = allocate([0.0, 0.0, 0.0], 0.0, 0.0, L, ((0.2, -0.3), (0.1, 0.4)))
    assert a.thrust_n == (0.0, 0.0) and a.degenerate == ("zero_thrust", "zero_thrust")
    assert a.phi_rad == (0.2, 0.1) and a.theta_rad == (-0.3, 0.4)
    b = allocate([0.0, 0.0, 0.0], 0.0, 0.0, L)
    assert b.phi_rad == (0.0, 0.0) and b.theta_rad == (0.0, 0.0)
    # One module idle: τx = L(t2z − t1z) with fz = τx/L gives t_1 = 0.
    c = allocate([0.0, 0.0, 2.0], 2.0 * L, 0.0, L, ((0.3, 0.5), (0.0, 0.0)))
    assert c.degenerate[0] == "zero_thrust" and (c.phi_rad[0], c.theta_rad[0]) == (0.3, 0.5)
    _round_trip_ok(c, [0.0, 0.0, 2.0], 2.0 * L, 0.0, L)


def test_phi_90_holds_the_current_theta():
    a = allocate([0.0, -2.0, 0.0], 0.0, 0.0, L, ((1.4, 0.7), (1.5, -0.2)))
    assert a.degenerate == ("phi_90", "phi_90")
    np.testing.assert_allclose(a.phi_rad, [math.pi / 2] * 2)
    assert a.theta_rad == (0.7, -0.2)
    _round_trip_ok(a, [0.0, -2.0, 0.0], 0.0, 0.0, L)


@settings(max_examples=400, deadline=None)
@given(force, force, st.floats(-20.0, 40.0), torque, torque, angle, angle)
def test_saturated_demands_respect_limits_and_priority(fx, fy, fz, tx, tz, q1, q2):
    a = allocate([fx, fy, fz], tx, tz, L, ((0.0, q1), (0.0, q2)), limits=LIMITS)
    values = a.thrust_n + a.phi_rad + a.theta_rad + a.achieved_f_e + a.achieved_tau_e + a.wrench_error
    assert all(math.isfinite(v) for v in values)
    for i in range(2):
        assert F_MIN - 1e-9 <= a.thrust_n[i] <= F_MAX + 1e-9
        assert abs(a.phi_rad[i]) <= LIMITS.phi_limit_rad + 1e-9
        lo, hi = LIMITS.theta_limits_rad[i]
        assert lo - 1e-12 <= a.theta_rad[i] <= hi + 1e-12
    assert abs(a.theta_rad[1] - a.theta_rad[0]) <= LIMITS.cframe_limit_rad + 1e-12
    assert all(0.0 <= s <= 1.0 for s in a.scale)
    # Gravity compensation last: an upward vertical demand the modules can carry is kept,
    # up to the f_min floor and whatever the θ ranges forbid.
    if 2 * F_MIN <= fz <= 2 * F_MAX and "theta_range[0]" not in a.clipped and "theta_range[1]" not in a.clipped:
        assert a.scale[0] == 1.0
        assert a.achieved_f_e[2] == pytest.approx(fz, abs=1e-7 + 2 * F_MIN)


def test_priority_order_gives_up_yaw_torque_first():
    # Hover weight plus a roll torque near the attainable bound plus a yaw torque: τz goes first.
    w = VEHICLE.weight_n
    tau_x_max = L * (F_MAX - F_MIN)
    a = allocate([0.0, 0.0, w], 0.7 * tau_x_max, 1.5, L, limits=LIMITS)
    assert a.scale[:3] == (1.0, 1.0, 1.0) and a.scale[3] < 1.0
    assert a.saturated and a.achieved_f_e[2] == pytest.approx(w, abs=1e-9)
    assert a.achieved_tau_e[0] == pytest.approx(0.7 * tau_x_max, abs=1e-9)
    # More roll torque than the modules can make: τx is cut, the weight is still carried.
    b = allocate([0.0, 0.0, w], 2.0 * tau_x_max, 0.0, L, limits=LIMITS)
    assert b.scale[0] == 1.0 and b.scale[2] < 1.0
    assert b.achieved_f_e[2] == pytest.approx(w, abs=1e-9)
    assert max(b.thrust_n) == pytest.approx(F_MAX, abs=1e-9)
    # More than both modules can lift: vertical scaled, nothing else placed.
    c = allocate([0.5, 0.0, 3 * F_MAX], 0.2, 0.1, L, limits=LIMITS)
    assert c.scale[0] == pytest.approx(2 / 3) and c.achieved_f_e[2] == pytest.approx(2 * F_MAX)


@settings(max_examples=300, deadline=None)
@given(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(2.0, 6.0), st.floats(-0.3, 0.3), st.floats(-0.1, 0.1))
def test_limits_change_nothing_when_the_demand_is_feasible(fx, fy, fz, tx, tz):
    free = allocate([fx, fy, fz], tx, tz, L)
    inside = (all(F_MIN <= f <= F_MAX for f in free.thrust_n)
              and all(abs(p) <= LIMITS.phi_limit_rad for p in free.phi_rad)
              and abs(free.theta_rad[1] - free.theta_rad[0]) <= LIMITS.cframe_limit_rad)
    assume(inside)
    lim = allocate([fx, fy, fz], tx, tz, L, limits=LIMITS)
    assert not lim.saturated
    np.testing.assert_allclose(lim.thrust_n, free.thrust_n, atol=1e-12)
    np.testing.assert_allclose(lim.phi_rad, free.phi_rad, atol=1e-12)
    np.testing.assert_allclose(lim.theta_rad, free.theta_rad, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1e9, 1e9), min_size=5, max_size=5), st.booleans())
def test_never_nan_out(v, with_limits):
    kw = {"limits": LIMITS} if with_limits else {}
    a = allocate(v[:3], v[3], v[4], L, **kw)
    assert all(math.isfinite(x) for x in a.thrust_n + a.phi_rad + a.theta_rad + a.achieved_f_e)


@pytest.mark.parametrize("args, kwargs, name", [
    (([0, float("nan"), 1], 0, 0, L), {}, "f_e[1]"),
    (([0, 0, 1], float("inf"), 0, L), {}, "tau_x"),
    (([0, 0, 1], 0, float("-inf"), L), {}, "tau_z"),
    (([0, 0, 1], 0, 0, 0.0), {}, "arm_length_m"),
    (([0, 0], 0, 0, L), {}, "f_e"),
    (([0, 0, 1], 0, 0, L, ((0, float("nan")), (0, 0))), {}, "current[0][1]"),
    (([0, 0, 1], 0, 0, L), {"thrust_limits_n": (1.0, 0.5)}, "thrust_limits_n"),
    (([0, 0, 1], 0, 0, L), {"phi_limit_rad": 2.0}, "phi_limit_rad"),
    (([0, 0, 1], 0, 0, L), {"theta_limits_rad": ((1, 0), (0, 1))}, "theta_limits_rad[0]"),
    (([0, "x", 1], 0, 0, L), {}, "f_e[1]"),
    ((None, 0, 0, L), {}, "f_e"),
    (([0, 0, 1], 0, 0, L), {"limits": {"phi_limit_rad": 1.0}}, "limits"),
    (([0, 0, 1], 0, 0, L), {"thrust_limits_n": (0.0, 1.0, 2.0)}, "thrust_limits_n"),
    (([0, 0, 1], 0, 0, L), {"thrust_limits_n": (0.0, float("nan"))}, "thrust_limits_n[1]"),
    (([0, 0, 1], 0, 0, L), {"theta_limits_rad": ((0, 1), (0, 1), (0, 1))}, "theta_limits_rad"),
    (([0, 0, 1], 0, 0, L), {"theta_limits_rad": ((0, 1), (0, 1, 2))}, "theta_limits_rad[1]"),
    (([0, 0, 1], 0, 0, L), {"cframe_limit_rad": 0.0}, "cframe_limit_rad"),
    (([0, 0, 1], 0, 0, L, ((0, 0), (0,))), {}, "current"),
    (([0, 0, 1], 0, 0, L, ((0, 0), (1e308, 1e308))), {}, "current"),
    (([1e308, 1e308, 1], 0, 0, L), {}, "too large"),
])
def test_bad_input_is_refused_naming_the_argument(args, kwargs, name):
    with pytest.raises(ValueError, match=re.escape(name)):
        allocate(*args, **kwargs)


def test_rotation_helpers_agree_with_frames():
    # The allocator's trace formula tr(R_curᵀ R_d) = cosΔθ + cosΔφ + cosΔθ cosΔφ.
    from famdq_link.allocation import _closeness
    rng = np.random.default_rng(1)
    for p, q, pc, qc in rng.uniform(-math.pi, math.pi, (200, 4)):
        R = rot_y(q) @ rot_x(p)
        Rc = rot_y(qc) @ rot_x(pc)
        assert _closeness(p, q, pc, qc) == pytest.approx(np.trace(Rc.T @ R), abs=1e-12)


def test_the_attainable_torque_bound_of_the_vehicle_file():
    # τx = L (t_2z − t_1z) is largest with module-2 at f_max and module-1 at f_min, both upright:
    # the vehicle file's attainable_torque_x_nm, reached exactly when fz = f_max + f_min.
    tau = VEHICLE.attainable_torque_x_nm
    assert tau >= 1.019                                   # the paper's measured maximum
    a = allocate([0.0, 0.0, F_MAX + F_MIN], tau, 0.0, L, limits=LIMITS)
    assert not a.saturated
    assert a.thrust_n == pytest.approx((F_MIN, F_MAX), abs=1e-12)
    assert a.achieved_tau_e[0] == pytest.approx(tau, abs=1e-12)
    # 1 % more is not attainable: τx is cut back to the bound, the vertical force kept.
    b = allocate([0.0, 0.0, F_MAX + F_MIN], 1.01 * tau, 0.0, L, limits=LIMITS)
    assert b.saturated and b.achieved_f_e[2] == pytest.approx(F_MAX + F_MIN, abs=1e-9)
    assert b.achieved_tau_e[0] == pytest.approx(tau, abs=1e-6)
    # In free hover (fz = weight) the bound is lower: 2 L (f_max − W/2).
    w = VEHICLE.weight_n
    c = allocate([0.0, 0.0, w], 2.0, 0.0, L, limits=LIMITS)
    assert c.achieved_tau_e[0] == pytest.approx(2 * L * (F_MAX - w / 2), abs=1e-9)


def test_common_case_fast_path_is_bit_identical_to_the_general_path(monkeypatch):
    """allocate's written-out common case (all limits, `current` given, feasible, nothing clipped) gives
    the same bits as the general path it short-cuts, and hands every other case to it."""
    import famdq_link.allocation as allocation

    rng = np.random.default_rng(11)
    limit_sets = [LIMITS, AllocationLimits(thrust_limits_n=(0.5, 12.0), phi_limit_rad=0.6,
                                           theta_limits_rad=((-1.0, 1.0), (-1.5, 1.5)), cframe_limit_rad=0.5)]
    cases = []
    for k in range(3000):
        scale = (0.15, 1.0, 4.0)[k % 3]
        f = (rng.normal(0, scale), rng.normal(0, scale), abs(rng.normal(0, scale)) + scale * rng.uniform(0, 8))
        cur = ((rng.normal(0, 1), rng.normal(0, 1)), (rng.normal(0, 1), rng.normal(0, 1)))
        cases.append((f, rng.normal(0, scale / 5), rng.normal(0, scale / 5), cur, limit_sets[k % 2]))
    fast = [allocate(f, tx, tz, L, cur, limits=lim) for f, tx, tz, cur, lim in cases]
    calls = []
    real = allocation._within_limits
    monkeypatch.setattr(allocation, "_within_limits", lambda *a: calls.append(real(*a) is not None))
    general = [allocate(f, tx, tz, L, cur, limits=lim) for f, tx, tz, cur, lim in cases]
    assert 300 < sum(calls) < len(cases)                 # both paths exercised
    for a, b in zip(fast, general):
        assert repr(a) == repr(b)                        # repr: every field, floats to the last bit


def test_allocate_floats_is_allocate():
    """The controller's entry (plain floats, current as four angles) returns what allocate returns, bit for
    bit, in the common case and in the cases it hands over (saturated, no limits cached yet), and refuses
    non-finite input as allocate does."""
    from famdq_link.allocation import allocate_floats

    rng = np.random.default_rng(5)
    for k in range(2000):
        lim = AllocationLimits.from_vehicle(VEHICLE) if k % 500 == 0 else LIMITS    # a fresh object: nothing cached
        scale = (0.15, 1.0, 4.0)[k % 3]
        f = [float(rng.normal(0, scale)), float(rng.normal(0, scale)), float(abs(rng.normal(0, 3 * scale)))]
        tx, tz = float(rng.normal(0, scale / 5)), float(rng.normal(0, scale / 5))
        p1, q1, p2, q2 = (float(x) for x in rng.normal(0, 1, 4))
        a = allocate_floats(*f, tx, tz, L, p1, q1, p2, q2, lim)
        assert repr(a) == repr(allocate(f, tx, tz, L, ((p1, q1), (p2, q2)), limits=lim))
    with pytest.raises(ValueError, match="f_e"):
        allocate_floats(math.nan, 0.0, 4.0, 0.0, 0.0, L, 0.0, 0.0, 0.0, 0.0, LIMITS)
    with pytest.raises(ValueError, match="current"):
        allocate_floats(0.0, 0.0, 4.0, 0.0, 0.0, L, math.inf, 0.0, 0.0, 0.0, LIMITS)
    with pytest.raises(ValueError, match="arm_length_m"):
        allocate_floats(0.0, 0.0, 4.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, LIMITS)
