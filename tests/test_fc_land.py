"""The emulated module FC's Land: PX4's vertical-velocity loop at MPC_LAND_SPEED (sitl/fc_land.py).

Closed forms on a point mass (the loop's fixed point and its limits), the FC's use of it (only in Land,
airborne, with a vertical speed; the open-loop fraction without one; MPC_LAND_SPEED settable over MAVLink),
the plant's module vertical speed against free fall, and a lock-step link loss whose coordinated descent
follows the lost module down at its Land speed.
"""

import math
import os
import struct

os.environ["MAVLINK20"] = "1"

import numpy as np
import pytest

from famdq_link.mavlink import famdq as mavlink
from famdq_link.thrust_curve import newtons_from_normalized, thrust_from_command
from famdq_link.vehicle import GRAVITY_MPS2, load_vehicle
from famdq_sitl.fc_land import ACCEL_LIMIT_MPS2, INTEGRAL_LIMIT_MPS2, LandDescent
from famdq_sitl.fc_runner import LockstepRig
from famdq_sitl.module_fc import LAND_THRUST_FRACTION

VEH = load_vehicle()
SHARE_N = 0.5 * VEH.weight_n
DT = 0.004


def descend(mass_scale: float, seconds: float, v0: float = 0.0, noise: bool = False, seed: int = 0,
            hovered_s: float = 0.0):
    """A point mass M·mass_scale carried by two modules: one in Land, the other matching it (as the supervisor's roll
    loop does in a coordinated descent), so M' v̇ = 2 f − M' g; hovered_s of offboard hover before (its thrust
    learned). Returns (law, speeds)."""
    law = LandDescent(SHARE_N, 0.6, 4.0, 2.0, seed=seed, noise=noise)
    m = VEH.total_mass_kg * mass_scale
    for _ in range(int(hovered_s / DT)):
        law.learn_hover(0.5 * m * GRAVITY_MPS2, DT)
    v, out = v0, []
    for _ in range(int(seconds / DT)):
        f = law.thrust_n(v, DT)
        v += (2.0 * f / m - GRAVITY_MPS2) * DT
        out.append(v)
    return law, out


def test_the_descent_from_hover_follows_the_pi_loops_closed_form():
    # The model's weight: v̇ = a = kp e + ∫ki e, e = −0.6 − v. In deviations x = (v + 0.6, I): ẋ = A x,
    # A = [[−kp, 1], [−ki, 0]], x(0) = (0.6, 0) — poles −2 ± √2 (PX4's gains 4 and 2), v(t) = −0.6 + [e^{At} x(0)]₀.
    _, v = descend(1.0, 4.0)
    A = np.array([[-4.0, 1.0], [-2.0, 0.0]])
    lam, V = np.linalg.eig(A)
    for t_s in (0.5, 1.0, 2.0, 4.0):
        x = (V @ np.diag(np.exp(lam * t_s)) @ np.linalg.inv(V) @ np.array([0.6, 0.0])).real
        assert v[int(round(t_s / DT)) - 1] == pytest.approx(-0.6 + x[0], abs=3e-3)


@pytest.mark.parametrize("mass_scale", [1.0, 0.85, 1.15])
def test_without_a_learned_hover_the_integral_finds_the_weight(mass_scale):
    law, v = descend(mass_scale, 12.0)
    assert v[-1] == pytest.approx(-0.6, abs=1e-3)
    # the integral carries the weight the model missed: a = g (s − 1) at the fixed point, f = share (1 + a/g)
    assert law.integral_mps2 == pytest.approx(GRAVITY_MPS2 * (mass_scale - 1.0), abs=5e-3)
    assert max(v) <= 0.0 and min(v) > -0.95          # 15 % heavy: the integral builds at ki, 0.92 m/s on the way


@pytest.mark.parametrize("mass_scale", [1.0, 0.85, 1.15])
def test_with_the_hover_thrust_learned_in_flight_it_lands_at_the_land_speed(mass_scale):
    law, v = descend(mass_scale, 12.0, hovered_s=10.0)
    assert law.hover_n == pytest.approx(mass_scale * SHARE_N, rel=0.01)       # 5 time constants
    assert v[-1] == pytest.approx(-0.6, abs=1e-3) and abs(law.integral_mps2) < 0.1
    # overdamped poles (ζ ≈ 1.41), but the PI's zero at −ki/kp overshoots the step by ≈ 8 % (closed form above)
    assert max(v) <= 0.0 and min(v) > -0.6 * 1.12


def test_the_hover_estimate_stays_within_its_limits():
    law = LandDescent(SHARE_N, 0.6, 4.0, 2.0, noise=False)
    for _ in range(5000):
        law.learn_hover(10.0 * SHARE_N, DT)
    assert law.hover_n == pytest.approx(1.3 * SHARE_N)


def test_the_open_loop_fraction_it_replaces_sank_ever_faster():
    # what Land did before (0.93 of the hover share, open loop) on a 15 % heavier plant: −1.0 m/s after 0.5 s
    m = VEH.total_mass_kg * 1.15
    a = 2.0 * LAND_THRUST_FRACTION * SHARE_N / m - GRAVITY_MPS2
    assert a * 0.5 < -0.9
    _, v = descend(1.15, 0.5, hovered_s=10.0)
    assert min(v) > -0.65


def test_from_a_fast_sink_it_brakes_within_the_acceleration_limit():
    law, v = descend(1.0, 8.0, v0=-1.5)
    accel = np.diff(np.array([-1.5] + v)) / DT
    assert accel.max() <= ACCEL_LIMIT_MPS2 + 1e-9            # thrust share × 1.5 at most: 2f/M − g ≤ g/2
    assert v[-1] == pytest.approx(-0.6, abs=0.01)
    assert abs(law.integral_mps2) <= INTEGRAL_LIMIT_MPS2


def test_the_estimate_error_is_ekf_grade_and_seeded():
    law = LandDescent(SHARE_N, 0.6, 4.0, 2.0, seed=7)
    err = np.array([law.estimate(0.0, DT) for _ in range(20000)])    # 80 s at 250 Hz
    assert 0.01 < err.std() < 0.1 and abs(err.mean()) < 0.1
    again = LandDescent(SHARE_N, 0.6, 4.0, 2.0, seed=7)
    assert again.estimate(0.0, DT) == err[0]
    _, v = descend(1.0, 6.0, noise=True, seed=3)
    assert np.mean(v[-500:]) == pytest.approx(-0.6, abs=0.1)         # the error's slow part shows in the speed


def test_reset_empties_the_integral():
    law, _ = descend(1.15, 3.0)
    assert law.integral_mps2 > 1.0
    law.reset()
    assert law.integral_mps2 == 0.0


# ---- the FC ------------------------------------------------------------------------------------------

def _set(rig, name, value):
    rig.gcs.mav.param_set_send(rig.sysid, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
    rig.step()
    return rig.take("PARAM_VALUE")


def _into_land(rig):
    """Offboard, armed, airborne, then the setpoint stream stops: COM_OF_LOSS_T later the FC is in Land."""
    assert rig.offboard_and_arm() == (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_ACCEPTED)
    rig.step(0.5, setpoint=lambda: rig.setpoint(thrust=0.5), every=5)
    assert not rig.fc.wants_motion                  # offboard: the FC flies the setpoint's thrust
    rig.step(rig.fc.params["COM_OF_LOSS_T"] + 0.1)
    assert rig.fc.mode_name == "AUTO.LAND" and rig.fc.wants_motion


def _thrust(rig) -> float:
    return float(thrust_from_command(rig.step(), VEH.rotor.max_thrust_n, rig.fc.params["THR_MDL_FAC"]).sum())


def test_fc_land_flies_its_vertical_speed_only_when_handed_one(tmp_path):
    rig = LockstepRig(VEH, 1, state_dir=tmp_path / "s", imu_noise=False)
    try:
        _into_land(rig)
        assert rig.fc.params["MPC_LAND_SPEED"] == pytest.approx(0.6)       # firmware_params/module1.params
        # the hover estimate moved from the model's share towards the offboard thrust it flew in the air: for
        # 0.5 s of stream and COM_OF_LOSS_T more (the last setpoint holds), 1 − e^(−1 s / 2 s) ≈ 0.39 of the way
        offboard_n = float(newtons_from_normalized(0.5, VEH.rotor.max_thrust_n))
        hover = rig.fc.land.hover_n
        assert (hover - SHARE_N) / (offboard_n - SHARE_N) == pytest.approx(1.0 - math.exp(-0.5), abs=0.05)
        # at the land speed the loop flies its hover thrust: MPC_THR_HOVER, as PX4's position controller does until
        # its estimate is valid — never, this rig has not been 1 m above the ground (fc_hte.py)
        assert not rig.fc.hte.valid
        flown = rig.fc.params["MPC_THR_HOVER"] * rig.fc.full_thrust_n
        rig.motion = ((0.0, 0.0, 1.0), (0.0, 0.0, -0.6))
        assert _thrust(rig) == pytest.approx(flown, rel=1e-6)
        rig.motion = ((0.0, 0.0, 1.0), (0.0, 0.0, -1.0))   # sinking too fast: more thrust
        assert _thrust(rig) > 1.1 * flown
        rig.fc.land.reset()
        rig.motion = ((0.0, 0.0, 1.0), (0.0, 0.0, 0.0))   # too slow: less
        assert _thrust(rig) < 0.9 * flown
        rig.motion = None                                       # no motion handed: open loop
        assert _thrust(rig) == pytest.approx(LAND_THRUST_FRACTION * SHARE_N, rel=1e-6)
        echo = _set(rig, "MPC_LAND_SPEED", 1.0)                             # PARAM_SET takes effect at once
        assert echo and echo[0].param_value == pytest.approx(1.0)
        rig.fc.land.reset()
        rig.motion = ((0.0, 0.0, 1.0), (0.0, 0.0, -1.0))
        assert _thrust(rig) == pytest.approx(flown, rel=1e-6)               # at the new land speed: hover thrust
        echo = _set(rig, "MPC_LAND_SPEED", 0.3)                             # below PX4's 0.6 minimum: refused
        assert echo[0].param_value == pytest.approx(1.0) and rig.fc.params["MPC_LAND_SPEED"] == pytest.approx(1.0)
        # On the floor, still: the loop winds the thrust down until its land detector (fc_land_detector) sees ground
        # contact — then MPC_THR_MIN, as PX4's position controller — maybe landed, and landed — then idle.
        rig.fc.land.reset()
        rig.motion = ((0.0, 0.0, 0.12), (0.0, 0.0, 0.0))
        floor_n = rig.fc.params["MPC_THR_MIN"] * 4 * VEH.rotor.max_thrust_n
        idle_n = 4 * VEH.rotor.min_thrust_n
        stages = []                                                         # (ground contact, landed, thrust)
        for _ in range(int(5.0 / rig.dt_s)):
            det = rig.fc.land_detector
            gc, landed = det.ground_contact, det.landed                     # what this step's thrust is made from
            stages.append((gc, landed, _thrust(rig)))
            if landed:
                break
        assert stages[-1][1], "not landed within 5 s"
        p = rig.fc.params                                                   # still the loop's at touchdown:
        loop_n = flown * (1.0 - p["MPC_Z_VEL_P_ACC"] * p["MPC_LAND_SPEED"] / GRAVITY_MPS2)    # H (1 − kp v / g)
        assert stages[0][2] == pytest.approx(max(loop_n, floor_n), rel=0.01) and stages[0][2] > 1.2 * floor_n
        assert all(f == pytest.approx(floor_n, rel=1e-6) for gc, landed, f in stages if gc and not landed)
        assert stages[-1][2] == pytest.approx(idle_n, rel=1e-6)
        t_gc = next(i for i, s in enumerate(stages) if s[0]) * rig.dt_s
        # The ground-contact bound without a valid hover-thrust estimate (fc_hte): 30 % of the way from MPC_THR_MIN
        # to MPC_THR_HOVER. At MPC_LAND_SPEED 1 m/s, still, the loop's thrust H (1 + (−kp − ki τ) v_land / g) falls
        # to it at τ* (closed form, the FC's noise off; 0 when the P term alone takes it below, as with the module
        # files' MPC_Z_VEL_P_ACC); ground contact LNDMC_TRIG_TIME / 3 later (0.1 s in the module file; + up to two
        # 50 Hz updates), landed in as long again twice more (measured 0.13 s and 0.41 s).
        bound_n = (p["MPC_THR_MIN"] + 0.3 * (p["MPC_THR_HOVER"] - p["MPC_THR_MIN"])) * rig.fc.full_thrust_n
        tau_s = max(0.0, ((1.0 - bound_n / flown) * GRAVITY_MPS2 / p["MPC_LAND_SPEED"] - p["MPC_Z_VEL_P_ACC"])
                    / p["MPC_Z_VEL_I_ACC"])
        stage_s = p["LNDMC_TRIG_TIME"] / 3.0
        assert tau_s + stage_s <= t_gc <= tau_s + stage_s + 0.045, (t_gc, tau_s)
        assert tau_s + 3 * stage_s <= len(stages) * rig.dt_s <= tau_s + 3 * stage_s + 0.13, len(stages) * rig.dt_s
        assert rig.fc.wants_motion                                          # landed at idle: the detector still reads v_z
    finally:
        rig.close()


# ---- the plant and the lock-step loop ----------------------------------------------------------------

def test_plant_module_vertical_speed_in_free_fall():
    from famdq_sitl.plant import Plant
    plant = Plant(VEH, start_z_m=2.0)                         # motors off: it falls, linear drag k = c/M
    k = VEH.aero.drag_n_per_mps / VEH.mass.total_kg
    plant.step(300)
    t = plant.t_s
    for i in (0, 1):                                          # the ODE's closed form, as tests/test_plant.py
        assert plant.module_motion(i)[1][2] == pytest.approx(-GRAVITY_MPS2 / k * (1 - math.exp(-k * t)), abs=2e-3)
    with pytest.raises(IndexError):
        plant.module_motion(2)


def test_plant_module_vertical_speed_includes_the_rotation():
    # spun about the world x axis at ω through the tree's mass centre c: module i at o moves up at ω (o_y − c_y)
    from famdq_sitl.plant import Plant
    plant = Plant(VEH, start_z_m=2.0)
    import mujoco
    d = plant.data
    d.qvel[:] = 0.0
    d.qvel[3] = 2.0                                           # the free joint's angular velocity (body frame), rad/s
    mujoco.mj_forward(plant.model, d)
    plant._kin_time = None                                    # the kinematics were refreshed by mj_forward itself
    c = d.subtree_com[plant._tree0]
    v_c = d.cvel[plant._tree0, 5]
    for i in (0, 1):
        o = d.xpos[plant._module_bids[i]]
        assert plant.module_motion(i)[1][2] == pytest.approx(v_c + 2.0 * (o[1] - c[1]), abs=1e-9)
    assert abs(plant.module_motion(0)[1][2] - plant.module_motion(1)[1][2]) > 0.5   # the ends move opposite


def test_link_loss_descent_follows_the_lost_module_down_at_its_land_speed():
    """Module-2's link cut at 6 s for 3 s over a 1 m hover of a plant 12 % heavier than the model: module-2 lands
    itself (Land at MPC_LAND_SPEED = 0.6 m/s), the supervisor keeps the rod level with module-1 and disarms both
    once the link is back. Before, the open-loop Land let this vehicle sink at 1.2 m/s by the floor. Land flies
    around MPC_THR_HOVER — the module files' value is the nominal vehicle's, and PX4's hover-thrust estimate never
    becomes valid less than 1 m above the take-off point (fc_hte.py) — so this heavier plant sinks faster until
    Land's integral has made up the 12 % (measured 0.93 m/s; 0.74 when Land flew the learned estimate)."""
    from test_lockstep_failsafes import assert_safe_end, fly, scenario
    hover = {"kind": "hover", "point_m": [0.0, 0.0, 1.0], "duration_s": 4.0}
    sim, log, _ = fly(scenario(mission=hover, duration_s=22.0, plant={"mass_scale": 1.12},
                               links={"module2": {"outages": [[6.0, 9.0]]}}))
    assert_safe_end(sim, log, "link_loss")
    t, z = np.array(log.t_s), np.array(log.z_m)
    descent = np.array([p == "descent" for p in log.phase])
    sink = -np.gradient(z, t)
    airborne = descent & (z > z.min() + 0.03)
    assert airborne.sum() > 50
    assert sink[airborne].max() < 0.6 + 0.4, sink[airborne].max()
