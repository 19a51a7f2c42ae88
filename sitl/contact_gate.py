"""Collision detection off while no vehicle geom can reach the floor within the next chunk (issue 3, plant CPU).

Owner: S3-C. In flight MuJoCo's collision pass finds nothing, yet costs ≈ 1.5 µs of a ≈ 9 µs `mj_step` here
(measured, mjDSBL_CONTACT on the flying vehicle). With no contact there to find, skipping it changes nothing:
a step with the pass off is bit-identical to one with the pass on that found no contact (checked on qpos,
qvel, act, qacc, sensordata, xpos, cvel, qfrc_constraint over 600 flying steps).

When is "nothing there to find" provable? The Plant's model without a fixture: the only world geom that can
collide is the level floor plane, the vehicle cannot collide with itself (contype/conaffinity, mjcf.py), its
root is a free joint and every other joint a hinge at its body's origin. Then every point of every collidable
vehicle geom lies within `reach_m` of the root body's origin, for any joint angles (the sum of the body
offsets down the chain, the geom's offset and its bounding radius `geom_rbound`), and its height falls at
most at  |v_z| + (|ω| + Σ|q̇_j|)·2·reach_m  (m/s; the root's world velocity v, body rate ω, hinge rates q̇).
A chunk of duration T may skip the pass when

    z_root − reach_m − margin − z_floor  >  2·speed·T + SLACK_M

(the doubled speed and the 0.1 m slack: closing 0.1 m more within a 5 ms chunk takes ≥ 800 g without a
contact — this vehicle's rotors give ≈ 2 g). Near the floor (take-off, landing, resting) the pass runs.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

SLACK_M = 0.10          # clearance kept beyond the velocity bound (see module docstring)
CONTACT_OFF = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)


class ContactGate:
    """Say whether a chunk of physics can skip collision detection. Build with `for_model` (None when the
    model does not qualify); `free(qpos, qvel, horizon_s)` on MjData's qpos / qvel arrays (m, m/s, rad/s)."""

    def __init__(self, reach_m: float, margin_m: float, floor_z_m: float, root_qpos_z: int, nv: int):
        self.reach_m, self.margin_m, self.floor_z_m = float(reach_m), float(margin_m), float(floor_z_m)
        self._qz = int(root_qpos_z)
        self._height0 = self.reach_m + self.margin_m + self.floor_z_m     # z_root must exceed this + the travel
        self._lever = 2.0 * self.reach_m
        self._nv = int(nv)

    @classmethod
    def for_model(cls, m, floor_geom: int, root_joint: int) -> ContactGate | None:
        """The gate for MjModel m (floor_geom: the floor plane's id; root_joint: the vehicle's free joint),
        or None when the conditions of the module docstring do not all hold."""
        if m.jnt_type[root_joint] != mujoco.mjtJoint.mjJNT_FREE or m.jnt_dofadr[root_joint] != 0 or m.npair:
            return None
        for j in range(m.njnt):                        # below the root: hinges at their body's origin only
            if j != root_joint and (m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE or np.any(m.jnt_pos[j] != 0.0)):
                return None
        if m.nv != 6 + (m.njnt - 1):
            return None
        if m.geom_type[floor_geom] != mujoco.mjtGeom.mjGEOM_PLANE or m.geom_bodyid[floor_geom] != 0 \
                or list(m.geom_quat[floor_geom]) != [1.0, 0.0, 0.0, 0.0]:
            return None
        root_body = int(m.jnt_bodyid[root_joint])
        reach, margin = 0.0, float(m.geom_margin[floor_geom])
        for g in range(m.ngeom):
            if not (m.geom_contype[g] or m.geom_conaffinity[g]) or g == floor_geom:
                continue
            b = int(m.geom_bodyid[g])
            if b == 0:
                return None                            # another world geom (a fixture's): not the floor alone
            r = float(np.linalg.norm(m.geom_pos[g])) + float(m.geom_rbound[g])
            while b != root_body:
                if b == 0:
                    return None                        # a collidable body outside the vehicle
                r += float(np.linalg.norm(m.body_pos[b]))
                b = int(m.body_parentid[b])
            reach = max(reach, r)
            margin = max(margin, float(m.geom_margin[g]))
        return cls(reach, margin, float(m.geom_pos[floor_geom][2]), int(m.jnt_qposadr[root_joint]) + 2, m.nv)

    def free(self, qpos, qvel, horizon_s: float) -> bool:
        """True when no collidable vehicle geom can come within the contact margin of the floor during the
        next horizon_s seconds from this state (qpos, qvel: MjData arrays)."""
        clear = float(qpos[self._qz]) - self._height0 - SLACK_M
        if clear <= 0.0:
            return False
        v = qvel.tolist()
        wx, wy, wz = v[3], v[4], v[5]
        rate = math.sqrt(wx * wx + wy * wy + wz * wz)
        for i in range(6, self._nv):
            q = v[i]
            rate += q if q >= 0.0 else -q
        speed = abs(v[2]) + rate * self._lever
        return clear > 2.0 * speed * horizon_s       # False for NaN: the pass runs
