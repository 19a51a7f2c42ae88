"""The level descent with one module short of thrust (famdq_link/descent.py `weak_module_pair`) and the physical
limit of such a loss (`level_hover_fraction`, `level_impact_speed_mps`) against their closed forms."""

import math

import pytest

from famdq_link import descent as D
from famdq_link.vehicle import GRAVITY_MPS2, load_vehicle

VEH = load_vehicle()
M = VEH.total_mass_kg
HI, LO = VEH.module_max_thrust_n, VEH.module_min_thrust_n
K, KI = D.VZ_KP_PER_S, D.VZ_KI_PER_S2


def test_level_shares_are_the_rod_statics_and_add_to_one():
    m = VEH.mass
    m0 = m.frame_kg + m.end_effector_kg
    assert D.level_share(VEH, 0) == pytest.approx((m.module_kg + m0 / 2) / M, rel=1e-12)
    assert D.level_share(VEH, 1) == pytest.approx((m.module_kg + m.cframe_kg + m0 / 2) / M, rel=1e-12)
    assert D.level_share(VEH, 0) + D.level_share(VEH, 1) == pytest.approx(1.0, abs=1e-12)


def test_hover_fraction_closed_form_from_the_vehicle_file():
    # (m_w + m0/2) g / (4 f_rotor): module-1 0.2215 kg, module-2 0.2255 kg, 4 × 0.98 N
    assert D.level_hover_fraction(VEH, 0) == pytest.approx(0.2215 * GRAVITY_MPS2 / 3.92, rel=1e-9)
    assert D.level_hover_fraction(VEH, 1) == pytest.approx(0.2255 * GRAVITY_MPS2 / 3.92, rel=1e-9)
    assert 0.55 < D.level_hover_fraction(VEH, 0) < D.level_hover_fraction(VEH, 1) < 0.57


@pytest.mark.parametrize("module", [0, 1])
def test_impact_speed_closed_form(module):
    s_star = D.level_hover_fraction(VEH, module)
    a = GRAVITY_MPS2 * (1.0 - 0.5 / s_star)                    # g − s f_max/(share_w M) = g (1 − s/s*)
    assert D.level_impact_speed_mps(VEH, module, 0.5, 0.34, 0.4) == pytest.approx(math.sqrt(0.16 + 2 * a * 0.34))
    assert D.level_impact_speed_mps(VEH, module, s_star + 0.01, 0.34, 0.2) == pytest.approx(0.2)   # above s*: v0
    assert D.level_impact_speed_mps(VEH, module, 0.0, 0.5) == pytest.approx(math.sqrt(2 * GRAVITY_MPS2 * 0.5))


@pytest.mark.parametrize("weak", [0, 1])
def test_weak_module_full_while_sinking_too_fast_and_strong_on_the_statics(weak):
    share1 = D.level_share(VEH, 0)
    s_s = (share1, 1 - share1)[1 - weak]
    top = D.WEAK_MAX_FRAC[weak] * HI
    pair = D.weak_module_pair(weak, share1, M, -1.5, 0.4, 0.0, 0.0, LO, HI, K, KI)
    assert pair[weak] == pytest.approx(top)
    assert pair[1 - weak] == pytest.approx(s_s * M * (GRAVITY_MPS2 - 1.5))
    # the roll PID's u (> 0: module-1 up) goes to the strong module with its sign
    up = D.weak_module_pair(weak, share1, M, -1.5, 0.4, 0.0, 0.3, LO, HI, K, KI)
    assert up[1 - weak] - pair[1 - weak] == pytest.approx(0.3 if weak == 1 else -0.3)
    # the strong module's floor: a fraction of its hover share (its FC keeps attitude authority)
    low = D.weak_module_pair(weak, share1, M, -9.0, 0.4, 0.0, 0.0, LO, HI, K, KI)
    assert low[1 - weak] == pytest.approx(D.STRONG_MIN_SHARE[1 - weak] * s_s * M * GRAVITY_MPS2)
    # sinking slower than v_d: the speed loop takes thrust off the weak module, s_w M (k e + k_i ∫e)
    s_w = (share1, 1 - share1)[weak]
    slow = D.weak_module_pair(weak, share1, M, 0.0, -0.1, -0.2, 0.0, LO, HI, K, KI)
    assert slow[weak] == pytest.approx(top + s_w * M * (K * -0.1 + KI * -0.2))
    assert D.weak_module_pair(weak, share1, M, 0.0, 0.1, -0.2, 0.0, LO, HI, K, KI)[weak] == pytest.approx(
        top + s_w * M * (K * 0.1 + KI * -0.2))
    assert D.weak_module_pair(weak, share1, M, 0.0, 0.1, 0.0, 0.0, LO, HI, K, KI, weak_top_n=2.0)[weak] == 2.0


@pytest.mark.parametrize("weak", [0, 1])
@pytest.mark.parametrize("s", [0.45, 0.5, 0.6, 0.8])
def test_weak_module_pair_converges_to_the_level_split(weak, s):
    """The law on the rod's vertical and roll dynamics (rigid, level modules; the weak module delivers s × its
    command; both act through a first-order lag): the rod stays level, the strong module's delivered thrust
    converges to (s_s/s_w)·(what the weak delivers), and the sink rate to the closed form — g (1 − s/s*)
    downward below s* (here s* of the weak module's top command), v_d held above it."""
    share1 = D.level_share(VEH, 0)
    shares = (share1, 1 - share1)
    L = VEH.geometry.arm_length_m
    I = VEH.mass.frame_inertia_kgm2[0] + 2 * VEH.mass.module_kg * L * L
    wn, v_d, dt, tau = 6.0, 0.3, 0.002, 0.02
    v = a_f = th = w = roll_i = e_int = 0.0
    f = [shares[0] * M * GRAVITY_MPS2, shares[1] * M * GRAVITY_MPS2]        # delivered, N
    vs = []
    for k in range(int(8.0 / dt)):
        roll_i = max(-0.5, min(0.5, roll_i + th * dt))
        u = (I / L) * (wn * wn * th + 1.6 * wn * w + 0.3 * wn ** 3 * roll_i)
        e = -v_d - v
        e_int = max(-D.VZ_I_MAX_MS, min(0.0, e_int + e * dt))
        cmd = D.weak_module_pair(weak, share1, M, a_f, e, e_int, u, LO, HI, K, KI)
        for i in (0, 1):
            target = cmd[i] * (s if i == weak else 1.0)
            f[i] += (target - f[i]) * dt / tau
        acc = (f[0] + f[1]) / M - GRAVITY_MPS2
        a_f += (acc - a_f) * min(1.0, dt / D.ACCEL_TAU_S)
        v += acc * dt
        # the rod's roll: f₂ − f₁ beyond the level split (θ > 0: module-2's end higher)
        w += (L / I) * (f[1] - f[0] * shares[1] / shares[0]) * dt
        th += w * dt
        vs.append(v)
    assert abs(th) < math.radians(0.5)
    assert f[1 - weak] == pytest.approx(shares[1 - weak] / shares[weak] * f[weak], rel=0.02)
    top = D.WEAK_MAX_FRAC[weak] * HI
    s_star = D.level_hover_fraction(VEH, weak) * HI / top                   # the law's limit: its top command
    if s < s_star:
        assert f[weak] == pytest.approx(s * top, rel=1e-3)                      # all it may
        slope = (vs[-1] - vs[-251]) / (250 * dt)
        assert slope == pytest.approx(-GRAVITY_MPS2 * (1 - s / s_star), rel=0.03, abs=0.02)
    else:
        assert vs[-1] == pytest.approx(-v_d, abs=0.02)
