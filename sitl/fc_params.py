"""The parameter store and the MAVLink parameter protocol of the emulated PX4 module FC.

Owner: H3. No sockets here: the FC hands in a `send` object (its MAVLink encoder) and the
messages it received. The declared table is famdq_sitl.px4_params (H6): protocol index =
position in `PARAMS`, param_count = len(PARAMS), exactly as PX4 serves them.

PX4 behaviour copied (FACTS.md, PX4 mavlink_parameters.cpp):
  * PARAM_REQUEST_LIST → every parameter once, contiguous indices 0..count−1 (sent in bursts
    by `pump()` so one service() call stays cheap);
  * PARAM_REQUEST_READ by name, or by index when param_index ≥ 0;
  * PARAM_SET → the new value echoed as PARAM_VALUE; a refused value (out of range, not an
    integer for an INT32, not finite) is echoed with the *current* value plus a STATUSTEXT why;
  * INT32 travels as the float with the same bits (byte-wise, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE);
  * an unknown name gets a STATUSTEXT only, never a PARAM_VALUE.
Values boot from the module's QGC file (`params_path`, default firmware_params/module<sysid>.params
when present, else the declared defaults) and values changed over MAVLink persist in
`state_dir/module<sysid>_params.params` (QGC format), which overlays the boot file at the next start.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from famdq_link.config import ConfigError
from famdq_link.params_file import (
    ParamEntry, decode_param_value, encode_param_value, read_params_file, write_qgc_params,
)
from famdq_sitl import px4_params

MAV_PARAM_TYPE = {"INT32": 6, "REAL32": 9}
LIST_BURST = 25            # PARAM_VALUEs per pump() call while a list is being sent


def _param_id(raw) -> str:
    """param_id (char[16], NUL-padded, maybe bytes) → str."""
    if isinstance(raw, (bytes, bytearray)):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


class ParamStore:
    """Values of one module, in protocol order, with boot file and persistence.

    sysid: MAVLink system id; params_path: QGC file to boot from (None = firmware_params/module<sysid>.params
    if it exists, else defaults); state_dir: where changed values persist (None = not persisted).
    Raises ConfigError (file, name, line) for a bad boot file.
    """

    def __init__(self, sysid: int, params_path: str | Path | None = None, state_dir: str | Path | None = None):
        self.sysid = int(sysid)
        self.names = list(px4_params.PARAMS)
        self.index = {n: i for i, n in enumerate(self.names)}
        path = Path(params_path) if params_path is not None else px4_params.firmware_params_path(sysid)
        if params_path is None and not path.exists():
            self.boot = px4_params.defaults()
            self.boot["MAV_SYS_ID"] = self.sysid
        else:
            self.boot = px4_params.module_values(self.sysid, path)
        self.values = dict(self.boot)
        self.state_path = Path(state_dir) / f"module{self.sysid}_params.params" if state_dir is not None else None
        self.load_warnings: list[str] = []
        if self.state_path is not None and self.state_path.exists():
            self._load_state()
        self.values["MAV_SYS_ID"] = self.sysid

    def _load_state(self) -> None:
        try:
            entries = read_params_file(self.state_path).entries
        except ConfigError as exc:
            self.load_warnings.append(f"ignored persisted parameters: {exc}")
            return
        for e in entries:
            try:
                self.values[e.name] = px4_params.validate_value(e.name, e.value)
            except ValueError as exc:
                self.load_warnings.append(f"{self.state_path}:{e.line}: ignored {e.name}: {exc}")

    def _persist(self) -> None:
        if self.state_path is None:
            return
        changed = [ParamEntry(n, v, px4_params.PARAMS[n].type, self.sysid, 1)
                   for n, v in self.values.items() if v != self.boot.get(n)]
        self.state_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.state_path.with_suffix(".tmp")
        write_qgc_params(tmp, changed, header=f"famdq SITL module {self.sysid}: values changed over MAVLink")
        os.replace(tmp, self.state_path)

    def __getitem__(self, name: str):
        return self.values[name]

    def get(self, name: str, default=None):
        return self.values.get(name, default)

    def set(self, name: str, value) -> int | float:
        """Validate and set; persists. ValueError (with the reason) on a refused value or unknown name."""
        v = px4_params.validate_value(name, value)
        if name == "MAV_SYS_ID" and v != self.sysid:
            raise ValueError(f"MAV_SYS_ID is {self.sysid} for this module (a change needs a reboot and a new link)")
        self.values[name] = v
        self._persist()
        return v

    def wire(self, name: str) -> tuple[float, int]:
        """(param_value float, MAV_PARAM_TYPE) as PX4 sends it."""
        t = px4_params.PARAMS[name].type
        return encode_param_value(self.values[name], t), MAV_PARAM_TYPE[t]


class ParamProtocol:
    """PARAM_* message handling for one module. `mav`: the pymavlink MAVLink encoder (…_send methods);
    `statustext(severity, text)`: how to tell the ground why; `on_change(name, value)`: called after a set."""

    def __init__(self, store: ParamStore, mav, statustext, on_change=None):
        self.store, self.mav, self.statustext = store, mav, statustext
        self.on_change = on_change or (lambda name, value: None)
        self._list_next: int | None = None
        self.counters = {"param_sent": 0, "param_set_ok": 0, "param_set_refused": 0, "param_unknown": 0}

    def _send(self, name: str) -> None:
        value, ptype = self.store.wire(name)
        self.mav.param_value_send(name.encode("ascii"), value, ptype, len(self.store.names), self.store.index[name])
        self.counters["param_sent"] += 1

    def handle(self, msg) -> bool:
        """Handle one PARAM_* message addressed to us; False if it is not a parameter message."""
        t = msg.get_type()
        if t == "PARAM_REQUEST_LIST":
            self._list_next = 0
            self.pump()
        elif t == "PARAM_REQUEST_READ":
            idx = int(msg.param_index)
            if idx >= 0:
                if idx < len(self.store.names):
                    self._send(self.store.names[idx])
                else:
                    self.counters["param_unknown"] += 1
                    self.statustext(4, f"param index {idx} out of range (0..{len(self.store.names) - 1})")
            else:
                self._read_by_name(_param_id(msg.param_id))
        elif t == "PARAM_SET":
            self._set(_param_id(msg.param_id), float(msg.param_value), int(msg.param_type))
        else:
            return False
        return True

    def _read_by_name(self, name: str) -> None:
        if name in self.store.index:
            self._send(name)
        else:
            self.counters["param_unknown"] += 1
            self.statustext(4, f"unknown param: {name}")

    def _set(self, name: str, wire: float, ptype: int) -> None:
        if name not in self.store.index:
            self.counters["param_unknown"] += 1
            self.statustext(4, f"unknown param: {name}")
            return
        declared = px4_params.PARAMS[name].type
        # PX4 reads the value as the declared type (byte-wise for INT32), whatever param_type says.
        value = decode_param_value(wire, declared) if declared == "INT32" else wire
        if declared == "REAL32" and not math.isfinite(value):
            value = float("nan")
        try:
            new = self.store.set(name, value)
        except ValueError as exc:
            self.counters["param_set_refused"] += 1
            self.statustext(4, f"param set refused: {exc}")
            self._send(name)              # echo the unchanged value
            return
        self.counters["param_set_ok"] += 1
        self.on_change(name, new)
        self._send(name)

    @property
    def busy(self) -> bool:
        return self._list_next is not None

    def pump(self) -> None:
        """Send the next burst of an ongoing PARAM_REQUEST_LIST."""
        if self._list_next is None:
            return
        end = min(len(self.store.names), self._list_next + LIST_BURST)
        for i in range(self._list_next, end):
            self._send(self.store.names[i])
        self._list_next = end if end < len(self.store.names) else None
