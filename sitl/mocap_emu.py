"""Motion-capture emulation: plant truth → the frames a mocap system would deliver.

Pure and clock-free: every call is told the time t (s, simulation time). Given the truth poses
at the capture instant t it returns the frame the flight side receives at t + latency_s:

  * rate: captures at t_k = k / rate_hz (`due`/`capture_times` say which instants);
  * noise: position N(0, noise_pos_m²) per axis; orientation R ← expm(δ) R, δ ~ N(0, noise_rot_rad²)
    per axis (a world-frame perturbation). The noise of frame k is a pure function of
    (seed, k): a frame does not depend on which other frames were asked for;
  * dropouts: windows [t0, t1) with no frame at all; body_dropouts: per-body windows where the
    body is reported untracked (valid=False, as Motive does);
  * faults (for failsafe tests): "freeze" — the body's (or every body's) pose stops updating at
    the first capture inside the window; "jump" — the pose is offset by (offset_m, offset_rot_rad)
    inside the window (t1 = inf for a permanent jump).

The lock-step runner pushes the frames into famdq_link.mocap.memory_source.MemorySource; the
real-time NatNet server (natnet_server.py) streams them.

Owner: H5 (mocap).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from famdq_link.mocap.source import MocapFrame, RigidBodySample


@dataclass(frozen=True)
class MocapFault:
    """A fault on the emulated mocap. kind: "freeze" | "jump"; body None = every body."""
    kind: str
    t0_s: float
    t1_s: float = math.inf
    body: str | None = None
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    offset_rot_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)   # rotation vector, world frame

    def __post_init__(self):
        if self.kind not in ("freeze", "jump"):
            raise ValueError(f"mocap fault kind {self.kind!r}: choose 'freeze' or 'jump'")
        if not self.t1_s > self.t0_s:
            raise ValueError(f"mocap fault window [{self.t0_s}, {self.t1_s}) is empty")

    def active(self, t_s: float, body: str) -> bool:
        return self.t0_s <= t_s < self.t1_s and (self.body is None or self.body == body)


def _check_windows(windows, what: str) -> tuple[tuple[float, float], ...]:
    out = []
    for w in windows:
        t0, t1 = (float(x) for x in w)
        if not (math.isfinite(t0) and t1 > t0):
            raise ValueError(f"{what}: window ({t0}, {t1}) must have t1 > t0")
        out.append((t0, t1))
    return tuple(out)


def _in_any(t: float, windows) -> bool:
    return any(t0 <= t < t1 for t0, t1 in windows)


def noisy_pose_rows(truth: dict, noise: list, sp: float, sr: float) -> list[tuple]:
    """Noisy poses in plain floats, one row (x, y, z, qw, qx, qy, qz) per body of `truth` (name → (p_w, rotation)
    in its order): position + n·σ_p, world-frame δq(n·σ_r) ⊗ q, unit with w ≥ 0 — `sample`'s arithmetic
    (_quat_of_rotvec, _qmul, _unit_w_pos) written out. noise: the frame's draws (`_noise(k, n).tolist()`), 6 a body.
    Shared by the emulator's plain case and the NatNet server's wire bodies (the same bits)."""
    rows = []
    for j, (p_w, rot) in enumerate(truth.values()):
        if type(p_w) is list:
            x, y, z = p_w
        else:
            x, y, z = p_w.tolist() if isinstance(p_w, np.ndarray) else (float(v) for v in p_w)
        bw, bx, by, bz = _as_quat(rot)
        n0, n1, n2, n3, n4, n5 = noise[j]
        rx, ry, rz = n3 * sr, n4 * sr, n5 * sr
        angle = math.sqrt(rx * rx + ry * ry + rz * rz)
        if angle < 1e-12:
            aw, ax, ay, az = 1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz
        else:
            sa = math.sin(0.5 * angle) / angle
            aw, ax, ay, az = math.cos(0.5 * angle), rx * sa, ry * sa, rz * sa
        qw = aw * bw - ax * bx - ay * by - az * bz
        qx = aw * bx + ax * bw + ay * bz - az * by
        qy = aw * by - ax * bz + ay * bw + az * bx
        qz = aw * bz + ax * by - ay * bx + az * bw
        nq = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        if qw < 0:
            nq = -nq
        rows.append((x + n0 * sp, y + n1 * sp, z + n2 * sp, qw / nq, qx / nq, qy / nq, qz / nq))
    return rows


@dataclass
class MocapEmulator:
    """See the module docstring. Units: Hz, s, m, rad."""
    rate_hz: float = 240.0
    latency_s: float = 0.003
    noise_pos_m: float = 0.0002
    noise_rot_rad: float = 0.001
    dropouts: list = field(default_factory=list)
    seed: int = 0
    body_dropouts: dict = field(default_factory=dict)
    faults: list = field(default_factory=list)

    def __post_init__(self):
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"mocap rate_hz must be > 0 (got {self.rate_hz})")
        for name in ("latency_s", "noise_pos_m", "noise_rot_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"mocap {name} must be ≥ 0 (got {v})")
        self.dropouts = _check_windows(self.dropouts, "mocap dropouts")
        self.body_dropouts = {b: _check_windows(w, f"mocap body_dropouts.{b}") for b, w in self.body_dropouts.items()}
        self.faults = tuple(self.faults)
        self._held: dict[tuple[int, str], tuple] = {}
        self._block_key: tuple[int, int] | None = None
        self._block: np.ndarray | None = None
        self._next_k = 0

    # ---- cadence -----------------------------------------------------------------------
    def frame_number(self, t_s: float) -> int:
        """k of the capture instant nearest t (t_k = k / rate_hz)."""
        return int(round(t_s * self.rate_hz))

    def capture_time(self, k: int) -> float:
        return k / self.rate_hz

    def capture_times(self, t_from_s: float, t_to_s: float) -> list[float]:
        """Capture instants in (t_from_s, t_to_s]."""
        k0 = math.floor(t_from_s * self.rate_hz + 1e-9) + 1
        k1 = math.floor(t_to_s * self.rate_hz + 1e-9)
        return [self.capture_time(k) for k in range(k0, k1 + 1)]

    def due(self, t_s: float) -> bool:
        """Stateful helper for a stepping loop: True once per capture instant reached by t_s."""
        k = math.floor(t_s * self.rate_hz + 1e-9)
        if k >= self._next_k:
            self._next_k = k + 1
            return True
        return False

    # ---- the frame -----------------------------------------------------------------------
    def _noise(self, k: int, n_bodies: int) -> np.ndarray:
        """Standard normal draws (n_bodies, 6) of frame k: a pure function of (seed, k, n_bodies).

        Drawn in blocks of 256 frames from a generator seeded by (seed, block), so that a frame
        does not depend on which frames were asked for, and one generator serves 256 frames.
        """
        block, idx = k >> 8, k & 0xFF
        key = (block, n_bodies)
        if self._block_key != key:
            b = block & 0xFFFFFFFFFFFFFFFF
            rng = np.random.default_rng([int(self.seed) & 0xFFFFFFFF, b & 0xFFFFFFFF, b >> 32])
            self._block = rng.normal(0.0, 1.0, (256, n_bodies, 6))
            self._block_key = key
        return self._block[idx]

    def sample(self, t_s: float, truth: dict) -> MocapFrame | None:
        """The frame captured at t_s, delivered at t_s + latency_s; None in a dropout window.

        truth: name → (p_w (3,), R_w (3×3) or q_wb [w, x, y, z]) body→world, z-up/FLU, at t_s.
        Returns a MocapFrame with t_capture_s = t_s, t_received_s = t_s + latency_s;
        samples hold p_w (3,) and a unit q_wb with w ≥ 0. Plain floats inside: at 240 Hz this
        runs in every lock-step tick, where numpy on 3-vectors would cost ~4× more.
        """
        if _in_any(t_s, self.dropouts):
            return None
        k = self.frame_number(t_s)
        noisy = self.noise_pos_m > 0 or self.noise_rot_rad > 0
        noise = self._noise(k, len(truth)).tolist() if noisy else None
        sp, sr = self.noise_pos_m, self.noise_rot_rad
        if noisy and not self.faults and not self.body_dropouts:
            return self._sample_plain(t_s, k, truth, noise, sp, sr)
        bodies = {}
        for j, name in enumerate(truth):
            p_w, rot = truth[name]
            if type(p_w) is list:                                       # Plant.mocap_poses: floats already
                x, y, z = p_w
            else:
                x, y, z = p_w.tolist() if isinstance(p_w, np.ndarray) else (float(v) for v in p_w)   # tolist: floats
            q = _as_quat(rot)
            if self.faults:
                x, y, z, q = self._apply_jumps(t_s, name, x, y, z, q)
            if noisy:
                n = noise[j]
                x, y, z = x + n[0] * sp, y + n[1] * sp, z + n[2] * sp
                q = _qmul(_quat_of_rotvec(n[3] * sr, n[4] * sr, n[5] * sr), q)  # world-frame δ
            if self.faults:
                x, y, z, q = self._apply_freeze(t_s, name, x, y, z, q)
            valid = not (self.body_dropouts and _in_any(t_s, self.body_dropouts.get(name, ())))
            bodies[name] = RigidBodySample(name, np.array((x, y, z)), _unit_w_pos(q), valid)
        return MocapFrame(t_capture_s=t_s, t_received_s=t_s + self.latency_s, frame_number=k, bodies=bodies)

    def _sample_plain(self, t_s, k, truth, noise, sp, sr) -> MocapFrame:
        """`sample` of a noisy mocap without faults or body dropouts (every lock-step run's case): the same
        arithmetic in the same order (noisy_pose_rows), and one array for every body's pose."""
        rows = noisy_pose_rows(truth, noise, sp, sr)
        a = np.array(rows)
        bodies = {name: RigidBodySample(name, a[j, :3], a[j, 3:], True) for j, name in enumerate(truth)}
        return MocapFrame(t_capture_s=t_s, t_received_s=t_s + self.latency_s, frame_number=k, bodies=bodies)

    def _apply_jumps(self, t_s, name, x, y, z, q):
        for f in self.faults:
            if f.kind == "jump" and f.active(t_s, name):
                dx, dy, dz = f.offset_m
                x, y, z = x + dx, y + dy, z + dz
                q = _qmul(_quat_of_rotvec(*f.offset_rot_rad), q)
        return x, y, z, q

    def _apply_freeze(self, t_s, name, x, y, z, q):
        # A frozen mocap repeats its last output bit for bit (noise included).
        for i, f in enumerate(self.faults):
            if f.kind == "freeze" and f.active(t_s, name):
                return self._held.setdefault((i, name), (x, y, z, q))
        return x, y, z, q


# ---- plain-float quaternion helpers ([w, x, y, z]) ---------------------------------------------

def _as_quat(rot) -> tuple[float, float, float, float]:
    if type(rot) is list and len(rot) == 3 and type(rot[0]) is list:    # nested lists of floats (Plant.mocap_poses)
        return _quat_of_rot(rot)
    a = np.asarray(rot, dtype=float)
    if a.shape == (4,):
        return tuple(a.tolist())
    if a.shape == (3, 3):
        return _quat_of_rot(a.tolist())
    raise ValueError(f"truth orientation must be a 3×3 rotation or a quaternion [w, x, y, z], not shape {a.shape}")


def _quat_of_rot(m) -> tuple[float, float, float, float]:
    """Unit quaternion [w, x, y, z] of a rotation given as nested lists of floats."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = m
    tr = m00 + m11 + m22
    if tr > 0.0:  # Shepperd's method, the branch of the largest pivot (as frames.rot_to_quat)
        s = math.sqrt(tr + 1.0) * 2.0
        return (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    if m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2.0
        return ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    if m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2.0
        return ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    s = math.sqrt(1.0 + m22 - m00 - m11) * 2.0
    return ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)


def _quat_of_rotvec(rx: float, ry: float, rz: float) -> tuple[float, float, float, float]:
    """exp of a rotation vector (rad) as a quaternion; exact for any angle."""
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-12:
        return (1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz)
    s = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), rx * s, ry * s, rz * s)


def _qmul(a, b) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def _unit_w_pos(q) -> np.ndarray:
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0:
        n = -n
    return np.array((w / n, x / n, y / n, z / n))
