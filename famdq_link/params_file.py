"""Parameter files: QGroundControl `.params` and two-column `NAME VALUE` / `NAME,VALUE` (issue 5).

Owner: H6 (module parameters). Used by `famdq params` (famdq_tools.params_*), by the SITL's
emulated module flight controllers (famdq_sitl.module_fc) and by the firmware_params test.

Formats read:
  * QGroundControl: `sysid<TAB>compid<TAB>NAME<TAB>VALUE<TAB>TYPE`, `#` comment lines; TYPE is a
    MAV_PARAM_TYPE code (6 = INT32, 9 = REAL32; the other integer codes ArduPilot writes are
    accepted too). Runs of spaces are accepted in place of tabs.
  * Two columns: `NAME VALUE` (whitespace) or `NAME,VALUE` (Mission Planner). No sysid, no type:
    the type comes from the vehicle (or the declared table) when the file is used.
A file is one format throughout; a line of the other format is an error naming the line.

Every error a user can cause is a `ConfigError(path, NAME, reason, line)`; nothing is returned
half-read. Values: integers stay `int`, REAL32 values are rounded to float32 (what travels).

The wire encoding lives here too, in one place for the tool and the SITL:
`encode_param_value(value, type, byte_wise=True) -> float` puts the value into PARAM_SET /
PARAM_VALUE's float `param_value`: PX4 copies an INT32's bytes into the float ("byte-wise");
ArduPilot casts it (C cast, `byte_wise=False`). `decode_param_value` is the inverse.
"""

from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path

from famdq_link.config import ConfigError

# MAV_PARAM_TYPE (MAVLink common.xml) — code → name, and back.
PARAM_TYPE_NAMES: dict[int, str] = {
    1: "UINT8", 2: "INT8", 3: "UINT16", 4: "INT16", 5: "UINT32", 6: "INT32",
    7: "UINT64", 8: "INT64", 9: "REAL32", 10: "REAL64",
}
PARAM_TYPE_CODES: dict[str, int] = {v: k for k, v in PARAM_TYPE_NAMES.items()}
INT_TYPE_RANGES: dict[str, tuple[int, int]] = {
    "UINT8": (0, 2**8 - 1), "INT8": (-(2**7), 2**7 - 1), "UINT16": (0, 2**16 - 1),
    "INT16": (-(2**15), 2**15 - 1), "UINT32": (0, 2**32 - 1), "INT32": (-(2**31), 2**31 - 1),
    "UINT64": (0, 2**64 - 1), "INT64": (-(2**63), 2**63 - 1),
}
REAL_TYPES = ("REAL32", "REAL64")
PARAM_ID_MAX_LEN = 16                        # MAVLink PARAM_* param_id is char[16]
_NAME_RE = re.compile(r"^[A-Za-z0-9_]+$")
FLOAT32_MAX = 3.4028234663852886e38


@dataclass(frozen=True)
class ParamEntry:
    """One parameter line. `type` is a MAV_PARAM_TYPE name ("INT32", "REAL32", ...) or None
    (two-column files); `sysid`/`compid` are None in two-column files; `line` is 1-based."""

    name: str
    value: int | float
    type: str | None = None
    sysid: int | None = None
    compid: int | None = None
    line: int | None = None


@dataclass
class ParamsFile:
    """A parsed parameter file: `entries` in file order; `format` is "qgc" or "two-column"."""

    path: str
    entries: list[ParamEntry] = field(default_factory=list)
    format: str = "qgc"

    def by_name(self) -> dict[str, ParamEntry]:
        """Entries keyed by name (a file holds one vehicle component; duplicates were refused)."""
        return {e.name: e for e in self.entries}

    @property
    def sysids(self) -> set[int]:
        return {e.sysid for e in self.entries if e.sysid is not None}

    def for_sysid(self, sysid: int) -> list[ParamEntry]:
        """Entries meant for vehicle `sysid` (all of them in a two-column file)."""
        return [e for e in self.entries if e.sysid is None or e.sysid == sysid]


# ---------------------------------------------------------------------------------------
# Values and the wire encoding
# ---------------------------------------------------------------------------------------

def to_float32(x: float) -> float:
    """Round a Python float to the nearest float32 (what a REAL32 parameter can hold)."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


def format_value(value: int | float, type_name: str | None) -> str:
    """Text of a value for a file: integers as integers, REAL32 as the shortest decimal that
    reads back to the same float32 (so a write/read round trip is exact)."""
    if type_name in INT_TYPE_RANGES or (type_name is None and isinstance(value, int)):
        return str(int(value))
    v = float(value)
    if type_name == "REAL64":
        return repr(v)
    v32 = to_float32(v)
    for digits in range(1, 10):
        text = f"{v32:.{digits}g}"
        try:
            if to_float32(float(text)) == v32:
                break
        except OverflowError:             # rounded text just past FLT_MAX: take more digits
            continue
    return repr(float(text))                  # "10.0" not "1e+01"; keeps REAL32 visibly a real


def encode_param_value(value: int | float, type_name: str, *, byte_wise: bool = True) -> float:
    """The float that carries `value` in PARAM_SET/PARAM_VALUE.param_value.

    byte_wise=True (PX4): an integer's little-endian bytes reinterpreted as a float32
    (`struct.unpack('<f', struct.pack('<i', v))`); byte_wise=False (ArduPilot): C cast
    (float(v)). REAL32 is the float itself either way. Raises ValueError for a value that
    does not fit the type.
    """
    if type_name in REAL_TYPES:
        v = float(value)
        if not math.isfinite(v):
            raise ValueError(f"{type_name} value must be finite, got {value!r}")
        return to_float32(v) if type_name == "REAL32" else v
    if type_name not in INT_TYPE_RANGES:
        raise ValueError(f"unknown parameter type {type_name!r}")
    iv = _as_int(value, type_name)
    if not byte_wise:
        return float(iv)
    if type_name in ("INT64", "UINT64"):
        raise ValueError(f"{type_name} does not fit the 4-byte param_value field")
    fmt = {"UINT8": "<I", "INT8": "<i", "UINT16": "<I", "INT16": "<i", "UINT32": "<I", "INT32": "<i"}[type_name]
    raw = struct.pack(fmt, iv & 0xFFFFFFFF if fmt == "<I" else iv)
    wire = struct.unpack("<f", raw)[0]
    if struct.pack("<f", wire) != raw:
        # a signalling-NaN bit pattern: turning it into a Python (double) float sets the quiet
        # bit, so these few integers cannot travel byte-wise through a float API like pymavlink's
        raise ValueError(f"{type_name} {iv} is a signalling-NaN bit pattern that a float cannot carry byte-wise")
    return wire


def decode_param_value(wire: float, type_name: str, *, byte_wise: bool = True) -> int | float:
    """Inverse of `encode_param_value`: the parameter's value from param_value's float.

    For byte-wise integers the float's bytes are reread as the integer (PX4 sends
    INT32 1 as the denormal 1.4e-45). Quiet-NaN bit patterns (e.g. INT32 −1) survive;
    signalling-NaN ones (0x7F800001–0x7FBFFFFF, 0xFF800001–0xFFBFFFFF) are refused by the encoder.
    """
    if type_name in REAL_TYPES:
        return float(wire)
    if type_name not in INT_TYPE_RANGES:
        raise ValueError(f"unknown parameter type {type_name!r}")
    if not byte_wise:
        if not math.isfinite(wire):
            raise ValueError(f"C-cast {type_name} carried a non-finite float {wire!r}")
        return int(round(wire))
    raw = struct.pack("<f", wire)
    if type_name.startswith("U"):
        v = struct.unpack("<I", raw)[0]
    else:
        v = struct.unpack("<i", raw)[0]
    bits = {"UINT8": 8, "INT8": 8, "UINT16": 16, "INT16": 16}.get(type_name)
    if bits:                                  # smaller types sit in the low bytes
        mask = (1 << bits) - 1
        v = struct.unpack("<I", raw)[0] & mask
        if not type_name.startswith("U") and v >= 1 << (bits - 1):
            v -= 1 << bits
    return v


def values_equal(a: int | float, b: int | float, type_name: str | None) -> bool:
    """Whether two values are the same parameter value (REAL32 compared as float32)."""
    if type_name in INT_TYPE_RANGES:
        return int(a) == int(b)
    fa, fb = float(a), float(b)
    if math.isnan(fa) or math.isnan(fb):
        return math.isnan(fa) and math.isnan(fb)     # a vehicle's NaN default is not a "change"
    if type_name == "REAL64":
        return fa == fb
    return to_float32(fa) == to_float32(fb)


def _as_int(value: int | float, type_name: str) -> int:
    if isinstance(value, bool):
        value = int(value)
    if isinstance(value, float):
        if not math.isfinite(value) or value != int(value):
            raise ValueError(f"{type_name} needs an integer, got {value!r}")
        value = int(value)
    lo, hi = INT_TYPE_RANGES[type_name]
    if not lo <= value <= hi:
        raise ValueError(f"{value} does not fit {type_name} [{lo}, {hi}]")
    return value


def parse_value(text: str, type_name: str | None) -> int | float:
    """Number text of a file → int (integer types) or float (REAL32 rounded to float32).

    type None (two-column files): an integer literal stays int, anything else is a float.
    Raises ValueError with the reason.
    """
    t = text.strip()
    if type_name in INT_TYPE_RANGES or (type_name is None and re.fullmatch(r"[+-]?\d+", t)):
        try:
            iv = int(t)
        except ValueError:
            try:
                fv = float(t)
            except ValueError:
                raise ValueError(f"not a number: {text!r}") from None
            if not math.isfinite(fv) or fv != int(fv):
                raise ValueError(f"{type_name} needs an integer, got {text!r}") from None
            iv = int(fv)
        if type_name is not None:
            _as_int(iv, type_name)
        return iv
    try:
        fv = float(t)
    except ValueError:
        raise ValueError(f"not a number: {text!r}") from None
    if not math.isfinite(fv):
        raise ValueError(f"must be finite, got {text!r}")
    if type_name != "REAL64":
        if abs(fv) > FLOAT32_MAX:
            raise ValueError(f"{text!r} does not fit REAL32")
        fv = to_float32(fv)
    return fv


# ---------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------

def check_name(name: str) -> str | None:
    """Reason a parameter name is not valid on MAVLink, or None."""
    if not name:
        return "empty parameter name"
    if len(name) > PARAM_ID_MAX_LEN:
        return f"name longer than {PARAM_ID_MAX_LEN} characters (MAVLink param_id)"
    if not _NAME_RE.match(name):
        return "name may hold only letters, digits and '_'"
    return None


def read_params_file(path: str | Path) -> ParamsFile:
    """Read a `.params` file (QGC or two-column). Raises ConfigError naming file, line, name."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(p, "", f"cannot read parameter file ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise ConfigError(p, "", "not a text file (not UTF-8)") from None
    return parse_params_text(text, p)


def parse_params_text(text: str, path: str | Path | None = None) -> ParamsFile:
    """Parse parameter-file text (see module docstring); `path` is used in messages."""
    where = str(path) if path is not None else "<memory>"
    entries: list[ParamEntry] = []
    seen: dict[tuple, int] = {}
    fmt: str | None = None
    fmt_line = 0
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if "\t" in line or len(line.split()) >= 3:
            cols = [c.strip() for c in (line.split("\t") if "\t" in line else line.split())]
            cols = [c for c in cols if c != ""]
            kind = "qgc"
        elif "," in line:
            cols = [c.strip() for c in line.split(",")]
            kind = "two-column"
        else:
            cols = line.split()
            kind = "two-column"
        if fmt is None:
            fmt, fmt_line = kind, number
        elif kind != fmt:
            raise ConfigError(where, cols[0] if cols else "", f"{len(cols)} columns, but the file is in "
                              f"{_describe(fmt)} format (from line {fmt_line}); one format per file", number)
        if kind == "qgc":
            entry = _parse_qgc(cols, where, number)
        else:
            entry = _parse_two(cols, where, number)
        key = (entry.sysid, entry.compid, entry.name)
        if key in seen:
            raise ConfigError(where, entry.name, f"duplicate parameter (first on line {seen[key]})", number)
        seen[key] = number
        entries.append(entry)
    return ParamsFile(where, entries, fmt or "qgc")


def _describe(fmt: str) -> str:
    return "QGroundControl 5-column (sysid compid name value type)" if fmt == "qgc" else "two-column (NAME VALUE)"


def _parse_qgc(cols: list[str], where: str, number: int) -> ParamEntry:
    if len(cols) != 5:
        raise ConfigError(where, cols[2] if len(cols) > 2 else "",
                          f"expected 5 columns (sysid compid name value type), got {len(cols)}", number)
    sys_text, comp_text, name, value_text, type_text = cols
    ids = []
    for label, t, lo, hi in (("sysid", sys_text, 1, 255), ("compid", comp_text, 0, 255)):
        if not re.fullmatch(r"\d+", t) or not lo <= int(t) <= hi:
            raise ConfigError(where, name, f"{label} must be an integer in [{lo}, {hi}], got {t!r}", number)
        ids.append(int(t))
    reason = check_name(name)
    if reason:
        raise ConfigError(where, name, reason, number)
    if not re.fullmatch(r"\d+", type_text) or int(type_text) not in PARAM_TYPE_NAMES:
        raise ConfigError(where, name, f"unknown type code {type_text!r} (MAV_PARAM_TYPE: 6 = INT32, 9 = REAL32, "
                          f"known {sorted(PARAM_TYPE_NAMES)})", number)
    type_name = PARAM_TYPE_NAMES[int(type_text)]
    try:
        value = parse_value(value_text, type_name)
    except ValueError as exc:
        raise ConfigError(where, name, f"bad value: {exc}", number) from None
    return ParamEntry(name, value, type_name, ids[0], ids[1], number)


def _parse_two(cols: list[str], where: str, number: int) -> ParamEntry:
    if len(cols) != 2:
        raise ConfigError(where, cols[0] if cols else "", f"expected NAME VALUE or NAME,VALUE, got {len(cols)} "
                          "column(s)", number)
    name, value_text = cols
    reason = check_name(name)
    if reason:
        raise ConfigError(where, name, reason, number)
    try:
        value = parse_value(value_text, None)
    except ValueError as exc:
        raise ConfigError(where, name, f"bad value: {exc}", number) from None
    return ParamEntry(name, value, None, None, None, number)


# ---------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------

def format_qgc_params(entries, header: str | None = None) -> str:
    """QGC `.params` text of `entries` (each needs sysid, compid and type)."""
    out = []
    if header:
        out += [("# " + h).rstrip() for h in header.splitlines()]
    out.append("# Vehicle-Id\tComponent-Id\tName\tValue\tType")
    for e in entries:
        if e.sysid is None or e.compid is None or e.type is None:
            raise ValueError(f"{e.name}: a QGC line needs sysid, compid and type")
        out.append(f"{e.sysid}\t{e.compid}\t{e.name}\t{format_value(e.value, e.type)}\t{PARAM_TYPE_CODES[e.type]}")
    return "\n".join(out) + "\n"


def write_qgc_params(path: str | Path, entries, header: str | None = None) -> Path:
    """Write entries as a QGC `.params` file atomically (temp file + rename); returns the path."""
    p = Path(path)
    text = format_qgc_params(entries, header)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(p)
    return p
