"""Missions: what the vehicle tracks between take-off and landing, from a TOML table (H7b).

`Mission.reference(t_s)` gives the global controller's reference at mission time t_s (0 = the
start of tracking): EE position p_w, velocity v_w, acceleration a_w (world, z up, m, m/s, m/s²)
and the desired EE attitude R_we. Every kind is smooth in time — it starts and ends at rest with
continuous velocity and acceleration (trajectories.py) — and holds its end point after
`duration_s`. Take-off and landing are the supervisor's, not the mission's; the supervisor flies
from the take-off point to `reference(0)` before tracking starts.

The table (a mission file's top level, or `[mission]` in a scenario or mission file):

    kind = "hover" | "circle" | "attitude" | "waypoints" | "figure8"
           | "torque_ramp" | "screw_drive"   # docked interaction kinds: famdq_link/interaction.py
    ee_attitude_deg = [0, 0, 0]   # base EE attitude, roll, pitch, yaw (R_we = R_z R_y R_x), deg; all kinds

    # hover — hold a point
    point_m = [0, 0, 1]           # EE position, m
    yaw_deg = 0                   # EE yaw added to ee_attitude_deg[2], deg
    duration_s = 10               # s

    # circle — the paper's circle experiment (r = 0.75 m, EE attitude held)
    center_m = [0, 0, 1]          # m; the path starts at center + radius·[cos a0, sin a0, 0]
    radius_m = 0.75               # m
    period_s = 8                  # one lap at cruise speed, s
    laps = 2                      # number of laps, or instead:
    duration_s = 0                # total time including the ramps (exactly one of laps / duration_s)
    ramp_s = 4                    # speed ramp in and out, s (default: period_s / 2)
    start_angle_deg = 0           # a0, deg
    clockwise = false

    # attitude — EE attitude sines at a fixed point (the paper's hover attitude experiment)
    point_m = [0, 0, 1]
    ramp_s = 1                    # amplitude ramp in/out of each segment, s
    gap_s = 1                     # rest between segments, s
    [[mission.segments]]          # in order, e.g. roll, then yaw, then coupled roll + yaw
    duration_s = 12
    roll = { amplitude_deg = 20, period_s = 4 }     # any of roll / pitch / yaw, at least one
    yaw = { amplitude_deg = 30, period_s = 6 }

    # waypoints — straight quintic moves, at rest at each waypoint
    max_speed_mps = 0.5           # peak speed of each move
    [[mission.waypoints]]
    p_m = [0, 0, 1]               # m
    hold_s = 1                    # rest at this waypoint, s
    yaw_deg = 0                   # EE yaw here (blended between waypoints), deg

    # figure8 — lemniscate of Gerono: center + [a sin s, b sin 2s, 0]
    center_m = [0, 0, 1]
    size_m = [1.0, 0.5]           # a, b, m
    period_s = 10, laps = 1 (or duration_s), ramp_s (default period_s / 2)

Bad tables raise ConfigError naming file, key, line and reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from famdq_link.config import ConfigError, find_line, load_section, param, read_toml
from famdq_link.frames import rot_from_euler_zyx
from famdq_link import trajectories as tj

try:  # H1's Reference; a field-compatible stand-in until famdq_link.control lands
    from famdq_link.control import Reference
except ImportError:  # pragma: no cover - only before the controller exists
    @dataclass
    class Reference:  # type: ignore[no-redef]
        p_w: np.ndarray
        v_w: np.ndarray
        a_w: np.ndarray
        R_we: np.ndarray
        omega_we: np.ndarray | None = None

KINDS = ("hover", "circle", "attitude", "waypoints", "figure8")
_Z3 = np.zeros(3)


# ---- the schema, one dataclass per kind ------------------------------------------------------

@dataclass(frozen=True)
class HoverSpec:
    kind: str = param()
    point_m: list[float] = param("m", length=3)
    duration_s: float = param("s", gt=0.0)
    yaw_deg: float = param("deg", default=0.0, min=-360.0, max=360.0)
    ee_attitude_deg: list[float] = param("deg", default=[0.0, 0.0, 0.0], length=3, min=-180.0, max=180.0)


@dataclass(frozen=True)
class _Periodic:
    """Shared checks of the periodic paths (laps xor duration, the ramps fit)."""

    def validate(self):
        if (self.laps > 0) == (self.duration_s > 0):
            raise ValueError("laps", "give exactly one of laps or duration_s (> 0)")
        ramp = self.ramp
        if self.duration_s > 0 and self.duration_s < 2 * ramp:
            raise ValueError("duration_s", f"must be ≥ 2·ramp_s = {2 * ramp} s")
        if self.laps > 0 and self.laps * self.period_s < ramp:
            raise ValueError("laps", f"laps·period_s must be ≥ ramp_s ({ramp} s): too short to ramp in and out")

    @property
    def ramp(self) -> float:
        return self.ramp_s if self.ramp_s >= 0 else self.period_s / 2.0

    @property
    def total_phase(self) -> float:
        rate = 2 * math.pi / self.period_s
        return 2 * math.pi * self.laps if self.laps > 0 else rate * (self.duration_s - self.ramp)


@dataclass(frozen=True)
class CircleSpec(_Periodic):
    kind: str = param()
    center_m: list[float] = param("m", length=3)
    radius_m: float = param("m", gt=0.0, max=20.0)
    period_s: float = param("s", gt=0.0)
    laps: float = param("", default=0.0, min=0.0)
    duration_s: float = param("s", default=0.0, min=0.0)
    ramp_s: float = param("s", default=-1.0)
    start_angle_deg: float = param("deg", default=0.0, min=-360.0, max=360.0)
    clockwise: bool = param("", default=False)
    ee_attitude_deg: list[float] = param("deg", default=[0.0, 0.0, 0.0], length=3, min=-180.0, max=180.0)


@dataclass(frozen=True)
class Figure8Spec(_Periodic):
    kind: str = param()
    center_m: list[float] = param("m", length=3)
    size_m: list[float] = param("m", length=2, gt=0.0)
    period_s: float = param("s", gt=0.0)
    laps: float = param("", default=0.0, min=0.0)
    duration_s: float = param("s", default=0.0, min=0.0)
    ramp_s: float = param("s", default=-1.0)
    ee_attitude_deg: list[float] = param("deg", default=[0.0, 0.0, 0.0], length=3, min=-180.0, max=180.0)


@dataclass(frozen=True)
class SineSpec:
    amplitude_deg: float = param("deg", min=0.0, max=90.0)
    period_s: float = param("s", gt=0.0)


@dataclass(frozen=True)
class SegmentSpec:
    duration_s: float = param("s", gt=0.0)
    roll: SineSpec | None = param(default=None)
    pitch: SineSpec | None = param(default=None)
    yaw: SineSpec | None = param(default=None)

    def validate(self):
        if self.roll is None and self.pitch is None and self.yaw is None:
            raise ValueError("", "a segment needs at least one of roll, pitch, yaw")


@dataclass(frozen=True)
class AttitudeSpec:
    kind: str = param()
    point_m: list[float] = param("m", length=3)
    segments: list[SegmentSpec] = param()
    ramp_s: float = param("s", default=1.0, min=0.0)
    gap_s: float = param("s", default=1.0, min=0.0)
    ee_attitude_deg: list[float] = param("deg", default=[0.0, 0.0, 0.0], length=3, min=-180.0, max=180.0)

    def validate(self):
        if not self.segments:
            raise ValueError("segments", "needs at least one [[segments]] table")


@dataclass(frozen=True)
class WaypointSpec:
    p_m: list[float] = param("m", length=3)
    hold_s: float = param("s", default=0.0, min=0.0)
    yaw_deg: float = param("deg", default=0.0, min=-360.0, max=360.0)


@dataclass(frozen=True)
class WaypointsSpec:
    kind: str = param()
    max_speed_mps: float = param("m/s", gt=0.0, max=10.0)
    waypoints: list[WaypointSpec] = param()
    ee_attitude_deg: list[float] = param("deg", default=[0.0, 0.0, 0.0], length=3, min=-180.0, max=180.0)

    def validate(self):
        if len(self.waypoints) < 1:
            raise ValueError("waypoints", "needs at least one [[waypoints]] table")


_SPECS = {"hover": HoverSpec, "circle": CircleSpec, "attitude": AttitudeSpec,
          "waypoints": WaypointsSpec, "figure8": Figure8Spec}


# ---- the mission object -----------------------------------------------------------------------

@dataclass
class Mission:
    """A validated mission: `reference(t_s)` for t_s in [0, duration_s] (clamped outside)."""
    kind: str
    duration_s: float
    spec: object
    _sample: Callable[[float], tuple]      # t → (p_w, v_w, a_w, R_we)

    def reference(self, t_s: float) -> Reference:
        t = min(max(float(t_s), 0.0), self.duration_s)
        out = self._sample(t)
        if len(out) == 5:            # kinds that know their angular velocity (world frame) give it
            return Reference(p_w=out[0], v_w=out[1], a_w=out[2], R_we=out[3], omega_we=out[4])
        p, v, a, R = out
        return Reference(p_w=p, v_w=v, a_w=a, R_we=R)


def _base_rotation(deg3, extra_yaw_deg: float = 0.0) -> np.ndarray:
    r, p, y = (math.radians(x) for x in deg3)
    return rot_from_euler_zyx(r, p, y + math.radians(extra_yaw_deg))


def _hover(s: HoverSpec) -> Mission:
    p = np.array(s.point_m, dtype=float)
    R = _base_rotation(s.ee_attitude_deg, s.yaw_deg)
    return Mission("hover", s.duration_s, s, lambda t: (p.copy(), _Z3.copy(), _Z3.copy(), R.copy()))


def _periodic(kind: str, s, path) -> Mission:
    """A closed path p(φ) run on a ramped phase: v = p′φ̇, a = p″φ̇² + p′φ̈."""
    rate = 2 * math.pi / s.period_s
    total, ramp = s.total_phase, s.ramp
    R = _base_rotation(s.ee_attitude_deg)

    def sample(t):
        ph, dph, ddph = tj.ramped_phase(t, rate, ramp, total)
        p, dp, ddp = path(ph)      # float triples: the arithmetic numpy would do, element by element (same bits)
        return (np.array(p), np.array((dp[0] * dph, dp[1] * dph, dp[2] * dph)),
                np.array((ddp[0] * dph * dph + dp[0] * ddph, ddp[1] * dph * dph + dp[1] * ddph,
                          ddp[2] * dph * dph + dp[2] * ddph)), R.copy())

    return Mission(kind, tj.ramped_duration(rate, ramp, total), s, sample)


def _circle(s: CircleSpec) -> Mission:
    cx, cy, cz = (float(x) for x in s.center_m)
    r, a0 = float(s.radius_m), math.radians(s.start_angle_deg)
    sign = -1.0 if s.clockwise else 1.0
    sr, nr = sign * r, -r

    def path(ph):
        """p, p′, p″ at phase ph as float triples (plain floats: every tick of a circle)."""
        a = a0 + sign * ph
        ca, sa = math.cos(a), math.sin(a)
        return ((cx + r * ca, cy + r * sa, cz + r * 0.0), (sr * -sa, sr * ca, sr * 0.0), (nr * ca, nr * sa, nr * 0.0))

    return _periodic("circle", s, path)


def _figure8(s: Figure8Spec) -> Mission:
    cx, cy, cz = (float(x) for x in s.center_m)
    ax, by = (float(x) for x in s.size_m)

    def path(ph):
        """p, p′, p″ at phase ph as float triples."""
        s1, c1, s2, c2 = math.sin(ph), math.cos(ph), math.sin(2 * ph), math.cos(2 * ph)
        return ((cx + ax * s1, cy + by * s2, cz + 0.0), (ax * c1, 2 * by * c2, 0.0), (-ax * s1, -4 * by * s2, 0.0))

    return _periodic("figure8", s, path)


def _attitude(s: AttitudeSpec) -> Mission:
    p = np.array(s.point_m, dtype=float)
    base = [math.radians(x) for x in s.ee_attitude_deg]
    starts, t = [], 0.0
    for seg in s.segments:
        starts.append(t)
        t += seg.duration_s + s.gap_s
    duration = t - s.gap_s

    def sample(t):
        angles, rates = list(base), [0.0, 0.0, 0.0]
        for t0, seg in zip(starts, s.segments):
            if t0 <= t < t0 + seg.duration_s:
                for i, axis in enumerate((seg.roll, seg.pitch, seg.yaw)):
                    if axis is not None:
                        x, dx, _ = tj.sine_with_envelope(t - t0, math.radians(axis.amplitude_deg), axis.period_s,
                                                         seg.duration_s, s.ramp_s)
                        angles[i] += x
                        rates[i] += dx
                break
        r, pt, y = angles
        # ZYX Euler rates → world angular velocity: ω = ẏ e_z + ṗ R_z e_y + ṙ R_z R_y e_x
        cy, sy, cp, sp = math.cos(y), math.sin(y), math.cos(pt), math.sin(pt)
        omega_w = np.array([rates[1] * -sy + rates[0] * cy * cp,
                            rates[1] * cy + rates[0] * sy * cp,
                            rates[2] - rates[0] * sp])
        return p.copy(), _Z3.copy(), _Z3.copy(), rot_from_euler_zyx(*angles), omega_w

    return Mission("attitude", duration, s, sample)


def _waypoints(s: WaypointsSpec) -> Mission:
    pts = [np.array(w.p_m, dtype=float) for w in s.waypoints]
    legs, t = [], 0.0        # (t_start, T, i, j): rest at i (i == j) or quintic move i → j
    for i, w in enumerate(s.waypoints):
        if w.hold_s > 0:
            legs.append((t, w.hold_s, i, i))
            t += w.hold_s
        if i + 1 < len(pts):
            T = tj.quintic_duration(float(np.linalg.norm(pts[i + 1] - pts[i])), s.max_speed_mps)
            yaw_move = abs(s.waypoints[i + 1].yaw_deg - w.yaw_deg)
            T = max(T, 1.875 * math.radians(yaw_move) / 1.0)   # EE yaw at most 1 rad/s
            if T > 0:
                legs.append((t, T, i, i + 1))
                t += T
    duration = max(t, 1e-3)

    def rest(k):
        return pts[k].copy(), _Z3.copy(), _Z3.copy(), _base_rotation(s.ee_attitude_deg, s.waypoints[k].yaw_deg)

    def sample(t):
        for t0, T, i, j in legs:
            if t < t0 + T:
                break
        else:                       # past the last leg: rest at the last waypoint
            return rest(len(pts) - 1)
        if i == j:
            return rest(i)
        pos, vel, acc = tj.segment(pts[i], pts[j], t - t0, T)
        sq = tj.quintic(t - t0, T)[0]
        yaw = (1 - sq) * s.waypoints[i].yaw_deg + sq * s.waypoints[j].yaw_deg
        return pos, vel, acc, _base_rotation(s.ee_attitude_deg, yaw)

    return Mission("waypoints", duration, s, sample)


_BUILDERS = {"hover": _hover, "circle": _circle, "attitude": _attitude, "waypoints": _waypoints, "figure8": _figure8}

# The docked interaction kinds (torque_ramp, screw_drive): famdq_link/interaction.py (H11).
from famdq_link import interaction as _interaction  # noqa: E402
_SPECS.update(_interaction.SPECS)
_BUILDERS.update(_interaction.BUILDERS)
KINDS = KINDS + tuple(_interaction.SPECS)


def mission_from_dict(data: dict, path: str | Path | None = None, prefix: str = "") -> Mission:
    """Validate a mission table and build the Mission. Raises ConfigError (file, key, line, reason)."""
    key = f"{prefix}.kind" if prefix else "kind"
    if not isinstance(data, dict) or "kind" not in data:
        raise ConfigError(path, key, f"missing key: the mission kind, one of {list(KINDS)}", find_line(path, prefix or key))
    kind = data["kind"]
    if kind not in _SPECS:
        raise ConfigError(path, key, f"must be one of {list(KINDS)}, got {kind!r}", find_line(path, key))
    spec = load_section(_SPECS[kind], data, path, prefix)
    mission = _BUILDERS[kind](spec)
    if kind in _FREE_KINDS:
        _check_servo_reach(mission, path, prefix, data)
    return mission


_FREE_KINDS = ("hover", "circle", "attitude", "waypoints", "figure8")   # the docked kinds check their own poses
_REACH_SAMPLES = 2000        # chosen: attitude sines ≥ 1 s period sampled ≥ 30×/period up to a minute
_FIXED_ATTITUDE_KINDS = ("hover", "circle", "figure8")   # one EE attitude for the whole mission: one sample


def servo_angle_upright_rad(R_we: np.ndarray) -> float:
    """The servo angle θ1 (rad) that EE attitude R_we needs with the frame as upright as it can be.

    R_we = R_wb R_y(θ1) (MODEL.md): the EE and the frame share the rod axis y, so the frame's z axis
    lies in the plane ⊥ y_e; the most upright choice is world up projected on it, b3 = e3 − (e3·y_e) y_e.
    In F_e that is (−sin θ1, 0, cos θ1). (A rod pointing straight up has no upright frame: θ1 = 0.)"""
    R = np.asarray(R_we, dtype=float)
    y_e = R[:, 1]
    b3 = np.array([0.0, 0.0, 1.0]) - y_e[2] * y_e
    if float(b3 @ b3) < 1e-12:
        return 0.0
    b3_e = R.T @ b3
    return math.atan2(-float(b3_e[0]), float(b3_e[2]))


def _check_servo_reach(mission: Mission, path, prefix: str, data: dict, range_rad: float | None = None):
    """Refuse a mission whose EE attitude needs the servo beyond its travel (±range_rad, the bundled
    vehicle's servo.range_rad by default) with an upright frame: flown, the controller would tilt the
    frame to make up the difference (SITL: ee_attitude_deg = [0, 150, 0] tipped it over)."""
    if range_rad is None:
        from famdq_link.vehicle import load_vehicle
        range_rad = load_vehicle().servo.range_rad
    n = max(2, min(_REACH_SAMPLES, int(mission.duration_s * 100.0) + 1))
    times = (0.0,) if mission.kind in _FIXED_ATTITUDE_KINDS else np.linspace(0.0, mission.duration_s, n)
    for t in times:
        theta = servo_angle_upright_rad(mission.reference(float(t)).R_we)
        if abs(theta) > range_rad + 1e-9:
            name = "ee_attitude_deg" if mission.kind != "attitude" or "segments" not in data else "segments"
            key = f"{prefix}.{name}" if prefix else name
            raise ConfigError(path, key, f"the EE attitude at mission time {t:.2f} s needs the servo at "
                                         f"{math.degrees(theta):.1f}°, beyond its ±{math.degrees(range_rad):.0f}° "
                                         "travel (servo.range_rad) with the frame upright",
                              find_line(path, key) or find_line(path, prefix or key))


def load_mission(path: str | Path) -> Mission:
    """A mission file: the table at top level, or under `[mission]` (the scenario schema)."""
    data = read_toml(path)
    if "kind" not in data and isinstance(data.get("mission"), dict):
        return mission_from_dict(data["mission"], path, "mission")
    return mission_from_dict(data, path, "")
