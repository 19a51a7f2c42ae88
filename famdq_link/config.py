"""TOML files into typed, validated dataclasses — one loader for every file the project reads.

Vehicle description, gains, scenarios and missions all go through `load_section`, so every
bad file fails the same way: a `ConfigError` naming the file, the line (when it can be
found), the dotted key and the reason. Nothing is half-loaded: the caller gets a complete,
checked object or an exception.

Field metadata understood (`dataclasses.field(metadata=...)`):
  unit   — text for messages and docs
  min, max — inclusive numeric bounds (applied to every element of a list)
  gt     — exclusive lower bound
  length — required list length
  choices — allowed values
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
import types
import typing
from pathlib import Path
from typing import Any


class ConfigError(ValueError):
    """A user-caused error in a configuration file: names file, line, key and reason."""

    def __init__(self, path: str | Path | None, key: str, reason: str, line: int | None = None):
        self.path = str(path) if path is not None else "<memory>"
        self.key = key
        self.reason = reason
        self.line = line
        where = self.path + (f":{line}" if line else "")
        super().__init__(f"{where}: {key}: {reason}" if key else f"{where}: {reason}")


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file; syntax errors become ConfigError with tomllib's line and column."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(p, "", f"cannot read file ({exc.strerror or exc})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise ConfigError(p, "", f"not valid TOML: {exc}", int(m.group(1)) if m else None) from None


def find_line(path: str | Path | None, dotted_key: str) -> int | None:
    """Best-effort line number of `dotted_key` in a TOML file (for error messages only)."""
    if path is None:
        return None
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except OSError:
        return None
    *sections, leaf = dotted_key.split(".")
    section = ".".join(s for s in sections if not s.isdigit())
    leaf = re.sub(r"\[\d+\]$", "", leaf)
    current = ""
    fallback = None
    for number, line in enumerate(lines, start=1):
        header = re.match(r"\s*\[\[?\s*([^\]]+?)\s*\]\]?", line)
        if header:
            current = header.group(1)
            if current == dotted_key:
                return number
            continue
        if re.match(rf"\s*{re.escape(leaf)}\s*=", line):
            if current == section:
                return number
            fallback = fallback or number
    return fallback


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _convert(value: Any, tp: Any, key: str, path, meta: dict) -> Any:
    """Convert one TOML value to the annotated type, raising ConfigError on mismatch."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)

    def fail(reason: str):
        raise ConfigError(path, key, reason, find_line(path, key))

    if origin in (typing.Union, types.UnionType):
        non_none = [a for a in args if a is not type(None)]
        if value is None and len(non_none) < len(args):
            return None
        return _convert(value, non_none[0], key, path, meta)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            fail(f"expected a table, got {type(value).__name__}")
        return load_section(tp, value, path, key)
    if origin in (list, tuple):
        if not isinstance(value, list):
            fail(f"expected a list, got {type(value).__name__}")
        if "length" in meta and len(value) != meta["length"]:
            fail(f"expected {meta['length']} elements, got {len(value)}")
        elem = args[0] if args else Any
        inner = {k: v for k, v in meta.items() if k != "length"}
        items = [_convert(v, elem, f"{key}[{i}]", path, inner) for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            fail(f"expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            fail(f"must be finite, got {value!r}")
    elif tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            fail(f"expected an integer, got {value!r}")
    elif tp is bool:
        if not isinstance(value, bool):
            fail(f"expected true or false, got {value!r}")
    elif tp is str:
        if not isinstance(value, str):
            fail(f"expected a string, got {value!r}")
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    if "choices" in meta and value not in meta["choices"]:
        fail(f"must be one of {sorted(meta['choices'])}, got {value!r}")
    if "min" in meta and value < meta["min"]:
        fail(f"must be ≥ {meta['min']}{unit}, got {value}")
    if "max" in meta and value > meta["max"]:
        fail(f"must be ≤ {meta['max']}{unit}, got {value}")
    if "gt" in meta and value <= meta["gt"]:
        fail(f"must be > {meta['gt']}{unit}, got {value}")
    return value


def load_section(cls: type, data: dict[str, Any], path: str | Path | None = None, prefix: str = ""):
    """Build dataclass `cls` from a TOML table: unknown, missing and out-of-range keys fail.

    Fields with defaults may be omitted. After construction, a `validate()` method on the
    dataclass (if any) may raise `ValueError(key, reason)` for cross-field checks; it is
    turned into a ConfigError at `prefix.key`.
    """
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    dotted = (lambda k: f"{prefix}.{k}" if prefix else k)
    for k in data:
        if k not in fields:
            raise ConfigError(path, dotted(k), f"unknown key (known: {', '.join(sorted(fields))})",
                              find_line(path, dotted(k)))
    kwargs = {}
    for name, f in fields.items():
        key = dotted(name)
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(path, key, "missing key" + (f" ({f.metadata['unit']})" if f.metadata.get("unit") else ""),
                                  find_line(path, prefix) if prefix else None)
            continue
        kwargs[name] = _convert(data[name], hints[name], key, path, dict(f.metadata))
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        try:
            validate()
        except ValueError as exc:
            if isinstance(exc, ConfigError):
                raise
            k, reason = exc.args if len(exc.args) == 2 else ("", str(exc))
            raise ConfigError(path, dotted(k) if k else prefix, reason, find_line(path, dotted(k) if k else prefix)) from None
    return obj


def spec(unit: str = "", **bounds) -> dict:
    """Field metadata shorthand: `field(metadata=spec("m", gt=0))`."""
    return {"unit": unit, **bounds}


def param(unit: str = "", default: Any = dataclasses.MISSING, **bounds):
    """A dataclass field with unit and bounds; `default` makes it optional in the file."""
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=spec(unit, **bounds))
    if isinstance(default, (list, dict)):
        return dataclasses.field(default_factory=lambda d=default: type(d)(d), metadata=spec(unit, **bounds))
    return dataclasses.field(default=default, metadata=spec(unit, **bounds))
