"""What a module FC tells the central controller, decoded (owner: H7a; filled by ModuleLink).

PX4's mode encoding (custom_mode = main << 16 | sub << 24), the latest HEARTBEAT, the module attitude in the
z-up/FLU convention, SYS_STATUS, STATUSTEXT — and the reassembly of STATUSTEXT chunks (PX4 splits texts longer
than 50 characters into chunks sharing a nonzero `id`; the last chunk is the one shorter than 50).
Plain data and pure logic: no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PX4_MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED", 8: "RATTITUDE"}
PX4_AUTO_SUB_MODES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW_TARGET", 9: "PRECLAND"}
PX4_MAIN_OFFBOARD, PX4_MAIN_AUTO, PX4_AUTO_LAND = 6, 4, 6
STATUSTEXT_CHUNK_LEN = 50                                        # STATUSTEXT.text is char[50]
CHUNK_TIMEOUT_S = 0.5                                             # chosen: an unfinished chunked text is emitted after this


def px4_mode_name(custom_mode: int) -> str:
    """PX4's custom_mode (main << 16 | sub << 24) → 'OFFBOARD', 'AUTO.LAND', ... ('MODE_<n>' when unknown)."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    name = PX4_MAIN_MODES.get(main, f"MODE_{main}")
    if main == PX4_MAIN_AUTO and sub:
        name += "." + PX4_AUTO_SUB_MODES.get(sub, str(sub))
    return name


@dataclass
class Heartbeat:
    """The target's latest HEARTBEAT, decoded."""
    t_s: float                       # receive time on our clock
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int
    armed: bool                      # base_mode & MAV_MODE_FLAG_SAFETY_ARMED
    main_mode: int                   # (custom_mode >> 16) & 0xFF
    sub_mode: int                    # (custom_mode >> 24) & 0xFF
    mode_name: str


class ModuleAttitude:
    """Module attitude from ATTITUDE_QUATERNION, converted to the z-up world / FLU body.

    t_s: receive time on our clock, s; time_boot_ms: the FC's own stamp; q_wi: [w, x, y, z], module FLU →
    world z-up; R_wi: the same rotation (3×3); omega_i: body rates in FLU, rad/s. Constructed with the values
    as the link computes them (tuples of floats, rows for R_wi — kept as given in `q_wi_floats`, `R_wi_rows`,
    `omega_i_floats`); `q_wi`, `R_wi`, `omega_i` read as ndarrays, each built on its first read only — the
    link decodes 2 × 50 of these a second and the controller reads R_wi alone (the rates as floats)."""

    __slots__ = ("t_s", "time_boot_ms", "q_wi_floats", "R_wi_rows", "omega_i_floats", "_q", "_R", "_w")

    def __init__(self, t_s: float, time_boot_ms: int, q_wi, R_wi, omega_i):
        self.t_s, self.time_boot_ms = t_s, time_boot_ms
        self.q_wi_floats, self.R_wi_rows, self.omega_i_floats = q_wi, R_wi, omega_i
        self._q = self._R = self._w = None

    @property
    def q_wi(self) -> np.ndarray:
        if self._q is None:
            self._q = np.array(self.q_wi_floats)
        return self._q

    @property
    def R_wi(self) -> np.ndarray:
        if self._R is None:
            self._R = np.array(self.R_wi_rows)
        return self._R

    @property
    def omega_i(self) -> np.ndarray:
        if self._w is None:
            self._w = np.array(self.omega_i_floats)
        return self._w

    def __repr__(self) -> str:
        return (f"ModuleAttitude(t_s={self.t_s!r}, time_boot_ms={self.time_boot_ms!r}, q_wi={self.q_wi_floats!r}, "
                f"R_wi={self.R_wi_rows!r}, omega_i={self.omega_i_floats!r})")


@dataclass
class SysStatus:
    t_s: float
    voltage_v: float                 # NaN when the FC reports it unknown
    current_a: float
    remaining_pct: float
    load_pct: float


@dataclass
class StatusText:
    t_s: float
    severity: int                    # MAV_SEVERITY (0 emergency … 7 debug)
    text: str


class StatusTextAssembler:
    """Chunked STATUSTEXT → whole texts. `add()` returns the (t_s, severity, text) completed by this chunk
    (or None); `expire(t_s)` returns an unfinished text older than CHUNK_TIMEOUT_S (its tail was lost)."""

    def __init__(self):
        self._chunk: list | None = None                   # [id, severity, t_s, parts]

    def add(self, t_s: float, severity: int, text: str, chunk_id: int) -> list[tuple[float, int, str]]:
        if chunk_id == 0:
            return [(t_s, severity, text)]
        out = []
        if self._chunk is not None and self._chunk[0] != chunk_id:
            out.append(self._flush())                     # a new text started: the old one lost its tail
        if self._chunk is None:
            self._chunk = [chunk_id, severity, t_s, []]
        self._chunk[3].append(text)
        if len(text) < STATUSTEXT_CHUNK_LEN:
            out.append(self._flush())
        return out

    def expire(self, t_s: float) -> list[tuple[float, int, str]]:
        if self._chunk is not None and t_s - self._chunk[2] > CHUNK_TIMEOUT_S:
            return [self._flush()]
        return []

    def _flush(self) -> tuple[float, int, str]:
        _, severity, t_s, parts = self._chunk
        self._chunk = None
        return (t_s, severity, "".join(parts))
