"""What an upload would do, and diffs — pure functions of a parameter file and a vehicle's list.

Owner: H6 (issue 5). No sockets, no clock: `famdq_tools.params_cmd` fetches the vehicle's
parameters with `famdq_tools.params_client` and hands them here.

`plan_upload` validates *everything* before anything is written (issue 5): names the vehicle
does not have, types that differ from the vehicle's, a line whose sysid is not the vehicle's,
a value that does not fit its type, and — for names the SITL's table declares with the same
type (`famdq_sitl.px4_params`, PX4's own ranges) — values out of the declared range or not one
of an enum's codes. Each problem is a `ConfigError` naming file, line and name.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from famdq_link.config import ConfigError
from famdq_link.params_file import (
    INT_TYPE_RANGES, ParamEntry, ParamsFile, format_value, parse_value, to_float32, values_equal,
)


@dataclass(frozen=True)
class RemoteParam:
    """A parameter as the vehicle reported it (PARAM_VALUE), value already decoded."""

    name: str
    value: int | float
    type: str
    index: int = -1


@dataclass(frozen=True)
class Change:
    name: str
    old: int | float
    new: int | float
    type: str
    line: int | None = None


@dataclass
class UploadPlan:
    """changes: values to write; unchanged: names whose value already matches;
    errors: every problem found (an upload with errors writes nothing);
    vehicle_only: names on the vehicle the file does not mention (left alone)."""

    sysid: int
    changes: list[Change] = field(default_factory=list)
    unchanged: list[str] = field(default_factory=list)
    errors: list[ConfigError] = field(default_factory=list)
    vehicle_only: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.errors


def normalise(value: int | float, type_name: str) -> int | float:
    """A file value as the vehicle's type holds it; ValueError if it does not fit."""
    if type_name in INT_TYPE_RANGES:
        if isinstance(value, float) and value != int(value):
            raise ValueError(f"{type_name} needs an integer, got {value!r}")
        return parse_value(str(int(value)), type_name)
    v = float(value)
    return to_float32(v) if type_name == "REAL32" else v


def plan_upload(pf: ParamsFile, remote: dict[str, RemoteParam], sysid: int, *,
                declared: dict | None = None) -> UploadPlan:
    """Compare file `pf` with the vehicle's `remote` list (vehicle system `sysid`).

    declared: name → ParamDef (famdq_sitl.px4_params.PARAMS) whose ranges apply when the
    vehicle's type for that name agrees; None to skip range checks (a foreign autopilot).
    """
    plan = UploadPlan(sysid)
    mentioned = set()
    for e in pf.entries:
        mentioned.add(e.name)
        err = _check_entry(pf.path, e, remote, sysid, declared)
        if isinstance(err, ConfigError):
            plan.errors.append(err)
            continue
        r, new = remote[e.name], err
        if values_equal(r.value, new, r.type):
            plan.unchanged.append(e.name)
        else:
            plan.changes.append(Change(e.name, r.value, new, r.type, e.line))
    plan.vehicle_only = [n for n in remote if n not in mentioned]
    return plan


def _check_entry(path, e: ParamEntry, remote, sysid, declared):
    """The normalised new value, or the ConfigError that refuses the line."""
    def fail(reason):
        return ConfigError(path, e.name, reason, e.line)

    if e.sysid is not None and e.sysid != sysid:
        return fail(f"line is for system {e.sysid}, but the vehicle is system {sysid} (wrong file for this module?)")
    r = remote.get(e.name)
    if r is None:
        return fail(f"the vehicle (system {sysid}) has no parameter {e.name}")
    if e.type is not None and e.type != r.type:
        return fail(f"type {e.type} in the file, but the vehicle's {e.name} is {r.type}")
    try:
        new = normalise(e.value, r.type)
    except ValueError as exc:
        return fail(str(exc))
    d = declared.get(e.name) if declared is not None else None
    if d is not None and d.type == r.type:
        from famdq_sitl.px4_params import validate_value   # the one declared table
        try:
            new = validate_value(e.name, new)
        except ValueError as exc:
            reason = str(exc)
            return fail(reason[len(e.name) + 2:] if reason.startswith(e.name + ": ") else reason)
    return new


# ---------------------------------------------------------------------------------------
# Diffs and reports
# ---------------------------------------------------------------------------------------

@dataclass
class FileDiff:
    """differ: (name, a, b, type); only_a / only_b: names present on one side only."""

    differ: list[tuple[str, int | float, int | float, str | None]] = field(default_factory=list)
    same: list[str] = field(default_factory=list)
    only_a: list[str] = field(default_factory=list)
    only_b: list[str] = field(default_factory=list)


def diff_files(a: ParamsFile, b: ParamsFile) -> FileDiff:
    """File-to-file diff by name (types taken from whichever side has one)."""
    da, db = a.by_name(), b.by_name()
    out = FileDiff()
    for name, ea in da.items():
        eb = db.get(name)
        if eb is None:
            out.only_a.append(name)
            continue
        t = ea.type or eb.type
        if values_equal(ea.value, eb.value, t):
            out.same.append(name)
        else:
            out.differ.append((name, ea.value, eb.value, t))
    out.only_b = [n for n in db if n not in da]
    return out


def format_plan(plan: UploadPlan, *, verb: str = "would change", verbose: bool = False,
                with_errors: bool = True) -> list[str]:
    """Human-readable lines of a plan (dry-run / diff output); errors last unless with_errors=False."""
    lines = [f"system {plan.sysid}: {len(plan.changes)} {verb}, {len(plan.unchanged)} already match, "
             f"{len(plan.vehicle_only)} on the vehicle not in the file (left alone)"]
    for c in plan.changes:
        lines.append(f"  ~ {c.name:<16} {format_value(c.old, c.type):>14} -> {format_value(c.new, c.type)}")
    if verbose:
        lines += [f"  = {n}" for n in plan.unchanged]
    if with_errors:
        lines += [f"  ! {err}" for err in plan.errors]
    return lines


def format_file_diff(d: FileDiff, a_name: str, b_name: str) -> list[str]:
    lines = [f"{a_name} vs {b_name}: {len(d.differ)} differ, {len(d.same)} same, "
             f"{len(d.only_a)} only in the first, {len(d.only_b)} only in the second"]
    for name, va, vb, t in d.differ:
        lines.append(f"  ~ {name:<16} {format_value(va, t):>14} -> {format_value(vb, t)}")
    lines += [f"  - {n} (only in {a_name})" for n in d.only_a]
    lines += [f"  + {n} (only in {b_name})" for n in d.only_b]
    return lines
