"""sitl/contact_gate.py: the collision pass is skipped only where it provably finds nothing."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from famdq_link.vehicle import load_vehicle
from famdq_sitl.contact_gate import SLACK_M, ContactGate
from famdq_sitl.fixtures import TorqueDock
from famdq_sitl.plant import Plant


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle()


def _collidable_vehicle_geoms(m):
    return [g for g in range(m.ngeom) if (m.geom_contype[g] or m.geom_conaffinity[g]) and m.geom_bodyid[g] != 0]


def test_gate_only_without_a_fixture(vehicle):
    assert Plant(vehicle)._gate is not None
    assert Plant(vehicle, fixture=TorqueDock((0.0, 0.0, 1.0)))._gate is None


def test_reach_bounds_every_collidable_geom_for_any_joint_angles(vehicle):
    p = Plant(vehicle, start_z_m=1.0)
    m, d, gate = p.model, p.data, p._gate
    root = m.body("frame").id
    geoms = _collidable_vehicle_geoms(m)
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(200):
        d.qpos[7:] = rng.uniform(-math.pi, math.pi, m.nq - 7)        # hinge angles anywhere
        mujoco.mj_kinematics(m, d)
        for g in geoms:
            worst = max(worst, float(np.linalg.norm(d.geom_xpos[g] - d.xpos[root])) + float(m.geom_rbound[g]))
    assert worst <= gate.reach_m + 1e-9
    assert worst > 0.8 * gate.reach_m          # a bound, not a wild one


def test_free_only_with_clearance_beyond_the_travel(vehicle):
    p = Plant(vehicle)
    gate, d = p._gate, p.data
    assert not gate.free(d.qpos, d.qvel, 0.005)                      # on its feet
    q, v = d.qpos.copy(), d.qvel.copy()
    q[2] = gate.reach_m + SLACK_M + 0.05
    assert gate.free(q, v, 0.005)                                    # at rest, 5 cm beyond the slack
    v[2] = -6.0                                                      # 2·6·0.005 = 6 cm of travel: not enough
    assert not gate.free(q, v, 0.005)
    v[2] = 0.0
    v[6] = 30.0                                                      # a fast hinge: 2·30·2·reach·T
    assert not gate.free(q, v, 0.005)
    v[6] = float("nan")
    assert not gate.free(q, v, 0.005)


def test_a_gated_fall_onto_the_floor_is_bit_identical_to_an_ungated_one(vehicle):
    """Drop from 1.5 m (rotors off), then land: the gate skips the pass in the air and runs it before the feet
    arrive (a missed contact would show as a difference in the state)."""
    gated, plain = Plant(vehicle, start_z_m=1.5), Plant(vehicle, start_z_m=1.5)
    plain._gate = None
    calls = [0, 0]
    free = gated._gate.free

    def counted(*a):
        r = free(*a)
        calls[r] += 1
        return r
    gated._gate.free = counted
    for _ in range(300):                                             # 1.2 s in chunks of 4 ms
        for p in (gated, plain):
            p.step(4)
        assert gated.data.ncon == plain.data.ncon
    for name in ("qpos", "qvel", "act", "qacc", "sensordata"):
        assert np.array_equal(getattr(gated.data, name), getattr(plain.data, name)), name
    assert gated.truth().on_ground and plain.truth().on_ground
    assert calls[True] > 50 and calls[False] > 50                    # both branches ran
