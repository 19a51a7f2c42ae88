"""The documentation keeps up with the code (H13): every scenario and mission key is documented in
docs/scenarios.md, every CONTRACT.md command line and flag appears in the README, the real `--help` of
each subcommand knows every flag the README gives it, and every relative link in README.md and
docs/*.md points at a file that exists."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import re
from pathlib import Path

import pytest

from famdq_link import interaction, mission
from famdq_link.cli import build_parser
from famdq_sitl import scenario

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text(encoding="utf-8")
SCENARIOS_MD = (ROOT / "docs" / "scenarios.md").read_text(encoding="utf-8")


def _fields(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls) if f.init and f.name != "path"]


SCENARIO_TABLES = [
    (scenario.Scenario, ""), (scenario.Window, "window."), (scenario.PlantSpec, "plant."),
    (scenario.LinkFaults, "links.moduleN."), (scenario.MocapFaults, "mocap."), (scenario.Wind, "wind."),
    (scenario.Imu, "imu."), (scenario.Fixture, "fixture."), (scenario.Rates, "rates."),
]


@pytest.mark.parametrize("cls,prefix", SCENARIO_TABLES, ids=[c.__name__ for c, _ in SCENARIO_TABLES])
def test_every_scenario_key_is_documented(cls, prefix):
    missing = [prefix + k for k in _fields(cls) if f"`{prefix}{k}`" not in SCENARIOS_MD]
    assert not missing, f"docs/scenarios.md lacks {missing} (sitl/scenario.py {cls.__name__})"


def test_every_mission_kind_and_key_is_documented():
    specs = dict(mission._SPECS)
    assert set(specs) >= {"hover", "circle", "attitude", "waypoints", "figure8"}
    missing = []
    for kind, cls in specs.items():
        if f'kind = "{kind}"' not in SCENARIOS_MD:
            missing.append(f"kind {kind}")
        missing += [f"{kind}.{k}" for k in _fields(cls) if f"`{k}`" not in SCENARIOS_MD]
    for cls, prefix in ((mission.SegmentSpec, "segments[]."), (mission.WaypointSpec, "waypoints[].")):
        missing += [prefix + k for k in _fields(cls) if f"`{prefix}{k}`" not in SCENARIOS_MD]
    missing += [f"{k}" for k in _fields(mission.SineSpec) if f"{k}`" not in SCENARIOS_MD]
    assert not missing, f"docs/scenarios.md lacks {missing} (famdq_link/mission.py, interaction.py)"
    assert set(interaction.SPECS) <= set(specs)


# CONTRACT.md "One command line" and "Flags that scripts rely on", exactly as the README must show them.
CONTRACT_LINES = [
    "famdq fly [--config FILE] [--sitl]",
    "famdq sitl serve [--config FILE]",
    "famdq run SCENARIO.toml --out DIR",
    "famdq replay FILE.rrd|FILE.tlog",
    "famdq report --out DIR",
    "famdq bench [--json FILE]",
    "make demo",
    "make test",
    "metrics.json",
    "flight.rrd",
    "flight.tlog",
]
CONTRACT_FLAGS = {
    ("sitl", "serve"): ["--module1", "--module2", "--mocap-port", "--signing-key", "--config"],
    ("fly",): ["--module1", "--module2", "--mocap", "--signing-key", "--config", "--sitl"],
    ("params",): ["--connect", "--file", "--dry-run", "--signing-key"],
    ("run",): ["--out"],
    ("report",): ["--out"],
    ("bench",): ["--json"],
}


def test_readme_shows_the_contract_command_lines():
    text = README.replace("\\|", "|")
    missing = [line for line in CONTRACT_LINES if line not in text]
    assert not missing, f"README.md lacks CONTRACT.md's {missing}"
    assert "famdq params upload|download|diff --connect CONN --file FILE" in text
    assert "natnet:IP[:PORT]" in text and "14540+i" in text and "1510" in text


def _help(args: tuple[str, ...]) -> str:
    """The real `famdq ARGS --help` text, from the parser `famdq` builds (in-process: fast)."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exit_info:
        build_parser().parse_args([*args, "--help"])
    assert exit_info.value.code == 0
    return out.getvalue()


@pytest.mark.parametrize("args", list(CONTRACT_FLAGS), ids=[" ".join(a) for a in CONTRACT_FLAGS])
def test_contract_flags_exist_and_are_in_the_readme(args):
    help_text = _help(args)
    for flag in CONTRACT_FLAGS[args]:
        assert re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", help_text), f"famdq {' '.join(args)} --help lacks {flag}"
        assert f"`{flag}" in README or f" {flag} " in README, f"README.md does not show {flag} of famdq {' '.join(args)}"


def test_every_relative_link_resolves():
    broken = []
    for doc in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", doc.read_text(encoding="utf-8")):
            if re.match(r"^[a-z]+:", target):
                continue
            if not (doc.parent / target).exists():
                broken.append(f"{doc.relative_to(ROOT)} → {target}")
    assert not broken, f"broken links: {broken}"


def test_bundled_scenarios_named_in_the_docs_exist():
    for name in re.findall(r"sitl/scenarios/([a-z0-9_]+)\.toml", README + SCENARIOS_MD):   # NAME = a placeholder
        assert (ROOT / "sitl" / "scenarios" / f"{name}.toml").is_file(), f"sitl/scenarios/{name}.toml is documented but missing"
