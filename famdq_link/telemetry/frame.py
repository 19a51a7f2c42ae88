"""TelemetryFrame: what the operator sees of one controller tick — plain arrays, SI units, world z up (H8).

A frame is built once per tick (100–200 Hz) and handed to a sink (`famdq_link.telemetry.sinks`), which
queues it and writes it off the hot path. To keep the tick cheap a frame is ONE flat float64 row
(`ROW_LEN` numbers, unknown = NaN) plus its time and phase; the named fields are views into it, and
everything costly (rotation → quaternion, tracking errors) is done later, vectorised over a batch, by the
sink's thread (`derived_columns`). Building one from a controller costs ≈ 15 µs.

Frames and conventions (MODEL.md, docs/INTERFACES.md):
  * positions `p_w` in the z-up world, m; attitudes `R_w` body → world rotation matrices; `q_wb` gives them as
    quaternions [w, x, y, z];
  * body order BODIES = frame (central frame b, origin O_b at the EE), module1, module2, end_effector;
  * position error = estimate (or truth) − reference of O_b per world axis, m (as sitl/metrics.py);
  * EE attitude error = rotation vector of R_refᵀ R_we, in F_e, degrees (small angles: roll/pitch/yaw);
    both are derived from the poses and the reference when left NaN, or taken as given (e.g. from truth);
  * joint angles φ1, θ1, φ2, θ2, rad (θ1 = servo angle, the frame's pitch relative to the EE);
  * module thrust f_i, N, and its world vector t_i^w = f_i R_wi,d e3 (paper eq. fm: t_i = f_i R_i^e e3);
  * τ_d1 = module-1's driving-torque feed-forward about y_b (FAMDQ_MODULE_FF), N·m;
  * link latency = TIMESYNC round trip / 2, s (NaN before the first reply); loss = lost / (received + lost).

`frame_from_controller(controller)` fills one from a `famdq_link.flight.CentralController` after its tick;
`capture(controller)` only keeps references (≈2 µs) and leaves the copying to the sink's thread (`to_frame()`).
"""

from __future__ import annotations

import math

import numpy as np

from famdq_link.frames import logm_so3

BODIES = ("frame", "module1", "module2", "end_effector")
JOINTS = ("phi1", "theta1", "phi2", "theta2")

# Row layout: name → (offset, shape).
LAYOUT = {}
_o = 0
for _name, _shape in (("p_w", (4, 3)), ("R_w", (4, 3, 3)), ("ref_p_w", (3,)), ("ref_R_we", (3, 3)),
                      ("position_error_m", (3,)), ("attitude_error_deg", (3,)), ("thrust_n", (2,)),
                      ("thrust_w", (2, 3)), ("joint_rad", (4,)), ("servo_rad", ()), ("tau_ff_nm", ()),
                      ("latency_s", (2,)), ("loss", (2,))):
    LAYOUT[_name] = (_o, _shape)
    _o += int(np.prod(_shape)) if _shape else 1
ROW_LEN = _o
_TEMPLATE = np.full(ROW_LEN, np.nan)


class TelemetryFrame:
    """One controller tick: `t_s` (s, sim or flight time), `phase` (supervisor phase) and `row`.

    Fields (views into `row`, writable): p_w (4, 3) m · R_w (4, 3, 3) · ref_p_w (3,) m · ref_R_we (3, 3) ·
    position_error_m (3,) · attitude_error_deg (3,) · thrust_n (2,) N · thrust_w (2, 3) N · joint_rad (4,) ·
    latency_s (2,) s · loss (2,); scalars servo_rad (rad), tau_ff_nm (N·m). A new frame is all NaN."""

    __slots__ = ("t_s", "phase", "row")

    def __init__(self, t_s: float, phase: str = "", row: np.ndarray | None = None):
        self.t_s = float(t_s)
        self.phase = phase
        self.row = _TEMPLATE.copy() if row is None else row

    @property
    def q_wb(self) -> np.ndarray:
        """(4, 4) body attitudes as quaternions [w, x, y, z] (computed from R_w)."""
        return quats_from_rots(self.R_w)

    @property
    def ref_q_we(self) -> np.ndarray:
        return quats_from_rots(self.ref_R_we[None])[0]


def _field(name):
    off, shape = LAYOUT[name]
    if not shape:
        def get(self):
            return float(self.row[off])

        def put(self, v):
            self.row[off] = v
    else:
        n = int(np.prod(shape))

        def get(self):
            return self.row[off:off + n].reshape(shape)

        def put(self, v):
            self.row[off:off + n] = np.asarray(v, dtype=float).reshape(-1)
    return property(get, put)


for _name in LAYOUT:
    setattr(TelemetryFrame, _name, _field(_name))


def empty_frame(t_s: float, phase: str = "") -> TelemetryFrame:
    """A frame with every value unknown (NaN) — fill what you have."""
    return TelemetryFrame(t_s, phase)


def columns(rows: np.ndarray, name: str) -> np.ndarray:
    """The field `name` of a stack of rows (n, ROW_LEN) as an (n, *shape) array (a view)."""
    off, shape = LAYOUT[name]
    n = int(np.prod(shape)) if shape else 1
    return rows[:, off:off + n].reshape((rows.shape[0], *shape)) if shape else rows[:, off]


# ---- vectorised conversions (the sink's thread) -------------------------------------------------------
def quats_from_rots(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) → unit quaternions (..., 4) [w, x, y, z] with w ≥ 0 (Shepperd's method:
    per matrix, the largest of tr, R00, R11, R22 picks the well-conditioned formula). NaN in → NaN out."""
    R = np.asarray(R, dtype=float)
    shape = R.shape[:-2]
    M = R.reshape(-1, 3, 3)
    r00, r11, r22 = M[:, 0, 0], M[:, 1, 1], M[:, 2, 2]
    tr = r00 + r11 + r22
    d = np.stack([tr, r00, r11, r22], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = 2.0 * np.sqrt(np.maximum(1.0 + np.stack([tr, 2 * r00 - tr, 2 * r11 - tr, 2 * r22 - tr], axis=1), 1e-12))
        a, b, c = M[:, 2, 1] - M[:, 1, 2], M[:, 0, 2] - M[:, 2, 0], M[:, 1, 0] - M[:, 0, 1]
        e, f, g = M[:, 0, 1] + M[:, 1, 0], M[:, 0, 2] + M[:, 2, 0], M[:, 1, 2] + M[:, 2, 1]
        cand = np.stack([
            np.stack([s[:, 0] / 4, a / s[:, 0], b / s[:, 0], c / s[:, 0]], axis=1),
            np.stack([a / s[:, 1], s[:, 1] / 4, e / s[:, 1], f / s[:, 1]], axis=1),
            np.stack([b / s[:, 2], e / s[:, 2], s[:, 2] / 4, g / s[:, 2]], axis=1),
            np.stack([c / s[:, 3], f / s[:, 3], g / s[:, 3], s[:, 3] / 4], axis=1),
        ], axis=1)                                                    # (n, case, 4)
        k = np.argmax(np.nan_to_num(d, nan=-np.inf), axis=1)
        q = cand[np.arange(len(M)), k]
        q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1.0
    q[~np.isfinite(M).all(axis=(1, 2))] = np.nan
    return q.reshape((*shape, 4))


def rotvecs(R: np.ndarray) -> np.ndarray:
    """Rotation vectors (n, 3), rad, of matrices (n, 3, 3) — logm_so3 vectorised (per-row near π)."""
    R = np.asarray(R, dtype=float)
    v = 0.5 * np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    s = np.linalg.norm(v, axis=1)
    c = 0.5 * (R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2] - 1.0)
    ang = np.arctan2(s, c)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(s > 1e-12, ang / s, 1.0)
    out = v * scale[:, None]
    for i in np.nonzero(np.isfinite(ang) & (ang > math.pi - 1e-3))[0]:   # axis from the symmetric part
        out[i] = logm_so3(R[i])
    return out


def derived_columns(rows: np.ndarray) -> dict:
    """What the sink draws, from a stack of rows: quaternions (n, 4, 4) and (n, 4) of the reference,
    position and attitude errors (n, 3) — each given value kept, NaN ones derived from the poses."""
    p = columns(rows, "p_w")
    R = columns(rows, "R_w")
    ref_p = columns(rows, "ref_p_w")
    ref_R = columns(rows, "ref_R_we")
    pos = columns(rows, "position_error_m").copy()
    att = columns(rows, "attitude_error_deg").copy()
    miss = np.isnan(pos).all(axis=1)
    pos[miss] = p[miss, 0] - ref_p[miss]
    miss = np.isnan(att).all(axis=1) & np.isfinite(ref_R).all(axis=(1, 2)) & np.isfinite(R[:, 3]).all(axis=(1, 2))
    if miss.any():
        att[miss] = np.degrees(rotvecs(np.swapaxes(ref_R[miss], 1, 2) @ R[miss, 3]))
    return {"q_wb": quats_from_rots(R), "ref_q_we": quats_from_rots(ref_R), "position_error_m": pos,
            "attitude_error_deg": att}


def attitude_error_deg(R_ref, R_we) -> np.ndarray:
    """Rotation vector of R_refᵀ R_we (F_e), degrees — the convention of sitl/metrics.py."""
    return np.degrees(logm_so3(np.asarray(R_ref).T @ np.asarray(R_we)))


# ---- from the central controller ------------------------------------------------------------------------
def link_health(link) -> tuple[float, float]:
    """(latency_s, loss_fraction) of a ModuleLink-like object from its `stats` (NaN when unknown).

    Latency is half the smoothed TIMESYNC round trip; loss comes from sequence-number gaps."""
    stats = getattr(link, "stats", None)
    if stats is None:
        return math.nan, math.nan
    try:
        return float(getattr(stats, "rtt_mean_s", math.nan)) / 2.0, float(getattr(stats, "loss_fraction", math.nan))
    except (TypeError, ValueError):
        return math.nan, math.nan


_P, _R, _RP, _RR = (LAYOUT[k][0] for k in ("p_w", "R_w", "ref_p_w", "ref_R_we"))
_TH, _TW, _J = (LAYOUT[k][0] for k in ("thrust_n", "thrust_w", "joint_rad"))
_SV, _TAU, _LAT, _LOSS = (LAYOUT[k][0] for k in ("servo_rad", "tau_ff_nm", "latency_s", "loss"))


class TickCapture:
    """What one controller tick produced, by reference: (t_s, phase, VehicleState, Reference, GlobalCommand,
    link health). Capturing costs ≈ 2 µs; `to_frame()` does the copying later, on the sink's thread.

    Safe because the estimator, the supervisor and the global controller build NEW state, reference and
    command objects every tick (famdq_link/estimator.py, supervisor.py, control/global_controller.py) and
    never modify one they have handed out; a caller that does reuse objects must build frames instead."""

    __slots__ = ("t_s", "phase", "state", "ref", "cmd", "health", "L")

    def __init__(self, t_s, phase, state, ref, cmd, health, L):
        self.t_s, self.phase, self.state, self.ref, self.cmd, self.health, self.L = t_s, phase, state, ref, cmd, health, L

    def to_frame(self) -> "TelemetryFrame":
        f = TelemetryFrame(self.t_s, self.phase)
        _fill(f.row, self.state, self.ref, self.cmd, self.health, self.L)
        return f


def capture(ctrl, *, arm_length_m: float | None = None) -> TickCapture:
    """A TickCapture of a CentralController after `step()` (see frame_from_controller for what is read)."""
    state = getattr(ctrl, "last_state", None)
    L = arm_length_m
    if L is None and state is not None:
        L = float(ctrl.vehicle.geometry.arm_length_m)
    out = getattr(ctrl, "last_output", None)
    ref = getattr(out, "reference", None) if out is not None else None
    health = tuple(link_health(link) for link in getattr(ctrl, "links", ())[:2])
    return TickCapture(float(ctrl.clock.now_s()), str(getattr(ctrl, "phase", "")), state, ref,
                       getattr(ctrl, "last_command", None), health, L)


def frame_from_controller(ctrl, *, arm_length_m: float | None = None) -> TelemetryFrame:
    """A TelemetryFrame from a CentralController after `step()` (famdq_link/flight.py).

    Reads `clock.now_s()`, `last_state` (VehicleState: O_b, R_wb, R_we, R_w1, R_w2, φ, θ), `last_output.reference`,
    `last_command` (ModuleSetpoints), `links[i].stats`, `phase`. Module positions are O_b ∓ L y_b
    (MODEL.md: module-1 at −L·y_b, module-2 at +L·y_b), L from `arm_length_m` or `ctrl.vehicle`.
    Copies numbers only (plain slices of one row): the errors and quaternions are left to the sink."""
    return capture(ctrl, arm_length_m=arm_length_m).to_frame()


def _fill(row, state, ref, cmd, health, L) -> None:
    if state is not None:
        p = state.p_w
        R_wb = state.R_wb
        px, py, pz = float(p[0]), float(p[1]), float(p[2])
        yx, yy, yz = L * float(R_wb[0, 1]), L * float(R_wb[1, 1]), L * float(R_wb[2, 1])
        row[_P:_P + 12] = (px, py, pz, px - yx, py - yy, pz - yz, px + yx, py + yy, pz + yz, px, py, pz)
        for k, R in enumerate((R_wb, state.R_w1, state.R_w2, state.R_we)):
            row[_R + 9 * k:_R + 9 * k + 9] = R.reshape(9)
        row[_J:_J + 4] = (state.phi_rad[0], state.theta_rad[0], state.phi_rad[1], state.theta_rad[1])
    if ref is not None:
        row[_RP:_RP + 3] = ref.p_w
        row[_RR:_RR + 9] = ref.R_we.reshape(9)
    if cmd is not None:
        for i, sp in enumerate(cmd.modules):
            f_n = float(sp.thrust_n)
            R = sp.R_wi_d
            row[_TH + i] = f_n
            row[_TW + 3 * i:_TW + 3 * i + 3] = (f_n * R[0, 2], f_n * R[1, 2], f_n * R[2, 2])
        row[_SV] = cmd.servo_angle_rad
        row[_TAU] = cmd.modules[0].tau_ff_nm
    for i, (lat, loss) in enumerate(health):
        row[_LAT + i], row[_LOSS + i] = lat, loss
