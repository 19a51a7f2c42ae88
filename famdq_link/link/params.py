"""Reading named parameters from a module FC without blocking (for the supervisor's preflight check).

Owner: H7a. Pure: `ModuleLink` sends the PARAM_REQUEST_READs that `due()` names and feeds PARAM_VALUEs in.
PX4 encodes integer parameters byte-wise (an INT32 travels as the float with the same bits, FACTS.md);
values are decoded here by `param_type`. PX4 answers an unknown name with a STATUSTEXT only, so a name
that never answers ends in `missing` after `max_tries` requests `retry_s` apart.
"""

from __future__ import annotations

import math
import struct

# MAV_PARAM_TYPE (common.xml): integer types that PX4 sends byte-wise in the float field.
_INT_FORMATS = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}
PARAM_ID_MAX_LEN = 16


def decode_param_value(value: float, param_type: int) -> int | float:
    """PARAM_VALUE.param_value → the parameter's value (int for integer types, byte-wise as PX4)."""
    fmt = _INT_FORMATS.get(int(param_type))
    if fmt is None:
        return float(value)
    raw = struct.pack("<f", value)
    size = struct.calcsize(fmt)
    return struct.unpack(fmt, raw[:size])[0]


class ParamRead:
    """A non-blocking read of several parameters by name.

    `values` name → value as they arrive; `types` name → MAV_PARAM_TYPE; `missing` the names that never
    answered; `done` once every name answered or ran out of tries; `ok` when done and none is missing."""

    def __init__(self, names, t_s: float, *, max_tries: int = 3, retry_s: float = 0.5):
        names = list(dict.fromkeys(names))
        for name in names:
            if not isinstance(name, str) or not name or len(name) > PARAM_ID_MAX_LEN or not name.isascii():
                raise ValueError(f"parameter name {name!r}: must be 1–{PARAM_ID_MAX_LEN} ASCII characters")
        self.names = names
        self.values: dict[str, int | float] = {}
        self.types: dict[str, int] = {}
        self.missing: list[str] = []
        self.max_tries, self.retry_s = int(max_tries), float(retry_s)
        self._tries = {name: 0 for name in names}
        self._next_s = {name: t_s for name in names}
        self.t_start_s = t_s
        self.t_done_s = math.nan

    @property
    def done(self) -> bool:
        return len(self.values) + len(self.missing) == len(self.names)

    @property
    def ok(self) -> bool:
        return self.done and not self.missing

    def due(self, t_s: float) -> list[str]:
        """Names whose request must be (re)sent now; moves names out of tries into `missing`."""
        out = []
        for name in self.names:
            if name in self.values or name in self.missing or t_s < self._next_s[name]:
                continue
            if self._tries[name] >= self.max_tries:
                self.missing.append(name)
                self._check_done(t_s)
                continue
            self._tries[name] += 1
            self._next_s[name] = t_s + self.retry_s
            out.append(name)
        return out

    def on_value(self, t_s: float, name: str, value: float, param_type: int) -> None:
        if name in self._tries and name not in self.values:
            if name in self.missing:        # a late answer still counts
                self.missing.remove(name)
            self.values[name] = decode_param_value(value, param_type)
            self.types[name] = int(param_type)
            self._check_done(t_s)

    def _check_done(self, t_s: float) -> None:
        if self.done and math.isnan(self.t_done_s):
            self.t_done_s = t_s
