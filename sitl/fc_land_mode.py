"""The emulated module FC's Land mode and land detection, on the FC's state (issue 3, "PX4 conventions").

Owner: H3. Glue, like fc_setpoints and fc_commands: functions of a ModuleFC that put its three pure landing parts
together — fc_land (the vertical-velocity loop), fc_land_hold (the horizontal hold on the local position),
fc_land_detector (PX4's land detector) and fc_hte (when PX4 trusts its hover-thrust estimate). module_fc calls
`land_setpoint` each control step in Land and
`detect_land` whenever the detector is due (50 Hz).
"""

from __future__ import annotations

import math

from famdq_sitl.fc_land_hold import tilted_attitude
from famdq_sitl.fc_modes import AutoSub, Main

_AUTO, _LAND = int(Main.AUTO), int(AutoSub.LAND)


def land_setpoint(fc, now: float, Rd, cy: float, sy: float, motion, dt_s: float, open_loop_n: float):
    """(R_d, thrust N) for one control step in Land. Rd: level at the current heading (cos, sin of yaw: cy, sy);
    motion: the module's true (p_w, v_w) or None; open_loop_n: the thrust without a vertical speed. Ground contact:
    MPC_THR_MIN (PX4's mc_pos_control: "flying but ground contact"); landed: idle."""
    det, c = fc.land_detector, fc.counters_raw
    thrust_n = fc.land.thrust_in_land(now, det.landed, None if motion is None else motion[1][2], dt_s, open_loop_n,
                                      det.ground_contact or det.maybe_landed, hover_throttle(fc) * fc.full_thrust_n)
    if motion is not None and not fc.maybe_landed:
        a = fc.land_hold.accel(now, motion[0], motion[1], dt_s, det.ground_contact)
        if a is not None:                  # PX4's Land: the engage point held on the local position
            c["land_hold_steps"] += 1
            Rd, cos_tilt = tilted_attitude(a[0], a[1], cy, sy)
            thrust_n /= cos_tilt
            fc.descend_warned = False
        elif fc.land_hold.valid(now):      # ground contact: no horizontal thrust
            c["land_contact_steps"] += 1
        else:                              # PX4's Descend: level
            c["land_level_steps"] += 1
            if not fc.descend_warned:
                fc.descend_warned = True
                fc.statustext(4, "Land: no local position, descending level")
    return Rd, thrust_n


def hover_throttle(fc) -> float:
    """The hover throttle PX4 judges and flies Land by: the last valid hover-thrust estimate, else MPC_THR_HOVER."""
    return fc.hte.hover_throttle(fc.thr_hover_param, fc.use_hte)


def detect_land(fc, now: float, thrust_n: float, motion, wl) -> None:
    """One step of the land detector on the module's thrust demand (N), its vertical-speed estimate (Land's, or the
    same error process on the motion's v_z), horizontal speed (with a local position) and gyro wl (rad/s); hands
    the verdict to the commander and says whether the next step needs the motion (`fc.wants_vz`)."""
    cm, det, land_loop = fc.commander, fc.land_detector, fc.land
    full_n = fc.full_thrust_n
    climb = cm.main == _AUTO                      # Land and Hold control the climb rate
    land = climb and cm.sub == _LAND
    v_up = v_xy = None
    if motion is not None:
        v_w = motion[1]
        if land:
            v_up = land_loop.v_est_mps            # this step's, from Land (thrust_in_land estimates every step)
        else:
            v_up = land_loop.estimate(float(v_w[2]), min(1.0, now - fc.t_vz_s))
            fc.t_vz_s = now
        if fc.land_hold.valid(now):
            v_xy = math.hypot(v_w[0], v_w[1])
    throttle = thrust_n / full_n
    hte = fc.hte
    hte.update(now, cm.armed, det.landed, fc.vision_up_m, land_loop.hover_n / full_n)
    hover = hover_throttle(fc)
    det.update(now, cm.armed, throttle, hover, hte.valid, climb, land, v_up, v_xy, math.hypot(wl[0], wl[1]))
    fc.wants_vz = cm.armed and throttle <= det.low_throttle(hover, True)     # (the wider of its two bounds)
    if det.landed is not cm.landed:
        cm.set_landed(det.landed, now)
