"""Scenario files: every bad key fails with file, line, key and reason; good files load."""

import pytest

from famdq_link.config import ConfigError
from famdq_sitl.scenario import load_scenario

GOOD = """
name = "t"
duration_s = 20.0
seed = 3
[window]
start_s = 5.0
end_s = 15.0
[links.module1]
latency_s = 0.03
loss = 0.05
outages = [[8.0, 9.0]]
[mocap]
rate_hz = 100.0
"""


def write(tmp_path, text):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_good_file_loads_with_defaults(tmp_path):
    s = load_scenario(write(tmp_path, GOOD))
    assert s.seed == 3 and s.links.module1.loss == 0.05 and s.links.module1.outages == [[8.0, 9.0]]
    assert s.links.module2.latency_s == 0.010          # default: the paper's 10 ms
    assert s.mocap.rate_hz == 100.0 and s.fixture.kind == "none"


@pytest.mark.parametrize("edit, key, reason", [
    (('loss = 0.05', 'loss = 1.5'), "links.module1.loss", "≤ 1.0"),
    (('loss = 0.05', 'lossy = 0.05'), "links.module1.lossy", "unknown key"),
    (('end_s = 15.0', 'end_s = 25.0'), "window.end_s", "duration_s"),
    (('outages = [[8.0, 9.0]]', 'outages = [[9.0, 8.0]]'), "links.module1.outages[0]", "start < end"),
    (('rate_hz = 100.0', 'rate_hz = "fast"'), "mocap.rate_hz", "expected a number"),
    (('duration_s = 20.0\n', ''), "duration_s", "missing key"),
])
def test_bad_files_name_key_and_line(tmp_path, edit, key, reason):
    p = write(tmp_path, GOOD.replace(*edit))
    with pytest.raises(ConfigError) as info:
        load_scenario(p)
    err = info.value
    assert err.key == key and reason in err.reason and str(p) in str(err)
    if "missing" not in reason:
        assert err.line is not None and key.split(".")[-1].split("[")[0] in p.read_text().splitlines()[err.line - 1]


def test_not_toml_reports_line(tmp_path):
    with pytest.raises(ConfigError) as info:
        load_scenario(write(tmp_path, 'name = "t"\nduration_s = = 3\n'))
    assert info.value.line == 2


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_scenario(tmp_path / "nope.toml")


@pytest.mark.parametrize("line", ['bogus = 1', 'path = "/etc/x.toml"'])
def test_unknown_top_level_key_lists_only_keys_a_file_may_have(tmp_path, line):
    """`path` is filled in by the loader (where the file was read): a file may not set it, and the
    "unknown key" message does not offer it."""
    p = write(tmp_path, GOOD.replace('seed = 3', f'seed = 3\n{line}'))
    with pytest.raises(ConfigError) as info:
        load_scenario(p)
    err = info.value
    key = line.split(" ")[0]
    assert err.key == key and err.line == 5 and str(p) in str(err)
    known = err.reason.split("(known: ")[1].rstrip(")").split(", ")
    assert "path" not in known
    assert known == sorted(["duration_s", "fixture", "imu", "links", "mission", "mocap", "name", "plant",
                            "rates", "seed", "wind", "window"])
    assert load_scenario(write(tmp_path, GOOD)).path == str(p)       # the loader's own path still set
