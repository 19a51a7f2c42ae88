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


@dataclass
class ModuleAttitude:
    """Module attitude from ATTITUDE_QUATERNION, converted to the z-up world / FLU body."""
    t_s: float                       # receive time on our clock
    time_boot_ms: int                # the FC's own stamp
    q_wi: np.ndarray                 # [w, x, y, z], module FLU → world z-up
    R_wi: np.ndarray
    omega_i: np.ndarray              # body rates in FLU, rad/s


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
