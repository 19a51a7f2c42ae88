"""Display geometry of FAM-DQ for the Rerun 3D view: rod, two quadrotor modules, end-effector and tool (H8).

Pure functions of the vehicle description (famdq_link/data/fam_dq.toml) that return point arrays in each
body's own frame (m, FLU / z-up axes as in MODEL.md); `log_static_geometry` logs them once, static, under the
body entities, so the per-tick transforms of `/world/<body>` move them. Display only — nothing here feeds control.

  /world/frame/rod            line from −L·y_b to +L·y_b (module-1 at −L, module-2 at +L: MODEL.md)
  /world/module<i>/arms       the quad-X arms from the module centre to each rotor (geometry.rotor_xy_m)
  /world/module<i>/rotors     one circle per rotor, radius PROP_RADIUS_M, in the rotor plane z = 0
  /world/end_effector/body    a small box at O_b (servo horn and bit holder)
  /world/end_effector/tool    the tool axis x_e up to the tip (geometry.tool_tip_x_m)
  /world/reference/axes       RGB axes of the reference EE pose
"""

from __future__ import annotations

import numpy as np

PROP_RADIUS_M = 0.0381       # class: a 3015 propeller is 3 in (76.2 mm) across — display only
CIRCLE_SEGMENTS = 24          # chosen: smooth enough on screen, few points
AXIS_LENGTH_M = 0.08          # chosen: reference axes a bit shorter than the tool so both stay visible
THRUST_ARROW_M_PER_N = 0.1    # chosen: hover thrust (≈1.1 N per module) draws a ≈0.11 m arrow

ROD_COLOR = (60, 60, 60)
MODULE_COLORS = ((220, 80, 40), (40, 110, 220))     # module-1 orange-red, module-2 blue
EE_COLOR = (30, 160, 70)
THRUST_COLORS = ((255, 140, 0), (0, 170, 255))


def rod_strip(arm_length_m: float) -> np.ndarray:
    """(2, 3) the rod in F_b: from module-1's hinge (−L y_b) to module-2's (+L y_b), m."""
    return np.array([[0.0, -arm_length_m, 0.0], [0.0, arm_length_m, 0.0]])


def arm_strips(rotor_xy_m) -> list[np.ndarray]:
    """One (2, 3) segment per rotor from the module centre to the rotor, F_i, m."""
    return [np.array([[0.0, 0.0, 0.0], [float(x), float(y), 0.0]]) for x, y in rotor_xy_m]


def rotor_circles(rotor_xy_m, radius_m: float = PROP_RADIUS_M, segments: int = CIRCLE_SEGMENTS) -> list[np.ndarray]:
    """One closed (segments + 1, 3) polyline per rotor disc, centred on the rotor, in the plane z = 0 of F_i."""
    a = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    ring = np.stack([radius_m * np.cos(a), radius_m * np.sin(a), np.zeros_like(a)], axis=1)
    return [ring + np.array([float(x), float(y), 0.0]) for x, y in rotor_xy_m]


def axes_vectors(length_m: float = AXIS_LENGTH_M) -> np.ndarray:
    """(3, 3) the unit axes x, y, z scaled to length_m."""
    return np.eye(3) * length_m


def log_static_geometry(rec, vehicle=None) -> None:
    """Log the vehicle's display geometry once (static) into the RecordingStream `rec`.

    vehicle: a famdq_link.vehicle.Vehicle (default: the bundled description)."""
    import rerun as rr

    if vehicle is None:
        from famdq_link.vehicle import load_vehicle
        vehicle = load_vehicle()
    g = vehicle.geometry
    rec.log("/world/frame/rod", rr.LineStrips3D([rod_strip(g.arm_length_m)], radii=0.004, colors=[ROD_COLOR]),
            static=True)
    for i, color in enumerate(MODULE_COLORS, start=1):
        rec.log(f"/world/module{i}/arms", rr.LineStrips3D(arm_strips(g.rotor_xy_m), radii=0.0025, colors=[color]),
                static=True)
        rec.log(f"/world/module{i}/rotors", rr.LineStrips3D(rotor_circles(g.rotor_xy_m), radii=0.001,
                                                            colors=[color]), static=True)
    rec.log("/world/end_effector/body", rr.Boxes3D(half_sizes=[[0.015, 0.012, 0.012]], colors=[EE_COLOR]),
            static=True)
    rec.log("/world/end_effector/tool", rr.Arrows3D(vectors=[[g.tool_tip_x_m, 0.0, 0.0]], radii=0.003,
                                                    colors=[EE_COLOR], labels=["tool x_e"]), static=True)
    rec.log("/world/reference/axes", rr.Arrows3D(vectors=axes_vectors(), radii=0.002,
                                                 colors=[(255, 0, 0), (0, 200, 0), (0, 0, 255)]), static=True)
