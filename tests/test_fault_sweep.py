"""The randomized fault sweep (tools/fault_sweep.py): valid, repeatable cases inside its envelope; the files
replay as ordinary scenarios; one case flown through the command."""

import json

import pytest

from famdq_sitl.scenario import load_scenario, scenario_from_dict
from famdq_tools import fault_sweep as fs


def test_cases_are_valid_scenarios_inside_the_envelope_and_repeat_per_seed():
    E = fs.ENVELOPE
    kinds = set()
    for seed in range(200):
        case = fs.random_case(seed)
        assert case == fs.random_case(seed)
        s = scenario_from_dict(case)                      # the loader's own checks: types, ranges
        kinds.add(s.mission["kind"])
        for link in (s.links.module1, s.links.module2):
            assert E["link_latency_s"][0] <= link.latency_s <= E["link_latency_s"][1]
            assert link.jitter_s <= E["link_jitter_s"][1] and link.loss in E["link_loss"]
        assert s.mocap.rate_hz in E["mocap_rate_hz"] and s.mocap.latency_s <= E["mocap_latency_s"][1]
        assert all(abs(w) <= E["wind_mps"][1] for w in s.wind.velocity_w_mps)
        assert E["mass_scale"][0] <= s.plant.mass_scale <= E["mass_scale"][1]
    assert kinds == {"hover", "circle"}
    assert fs.random_case(1) != fs.random_case(2)


@pytest.mark.parametrize("seed", [5000, 5003, 5010])
def test_the_written_file_loads_as_the_same_scenario(tmp_path, seed):
    case = fs.random_case(seed)
    path = tmp_path / f"{seed}.toml"
    path.write_text(fs.to_toml(case))
    assert load_scenario(path) == scenario_from_dict(case)


def test_one_case_through_the_command_writes_the_case_and_its_outcome(tmp_path, capsys):
    code = fs.main(["--n", "1", "--seed", "5000", "--jobs", "1", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    results = json.loads((tmp_path / "sweep.json").read_text())
    assert code == 0 and len(results) == 1, out
    r = results[0]
    assert r["seed"] == 5000 and r["completed"] and not r["crashed"] and r["crash_reason"] == "", r
    assert (tmp_path / "cases" / "5000.toml").exists()
    assert "1 cases: 1 completed, 0 crashed" in out


def test_bad_arguments_exit_2(tmp_path, capsys):
    assert fs.main(["--n", "0", "--out", str(tmp_path)]) == 2
    assert "--n" in capsys.readouterr().err
