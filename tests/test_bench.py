"""`famdq bench` (famdq_tools.bench): the registry, the table and the JSON file. Not a timing test."""

import json

import pytest

from famdq_link.cli import main
from famdq_tools import bench


def test_registry_and_json(tmp_path, capsys, monkeypatch):
    assert {"controller_tick", "allocation", "vec3_numpy_vs_float"} <= set(bench.BENCHMARKS)
    # The command side with a cheap stand-in benchmark, plus the real vec3 one with few reps.
    monkeypatch.setitem(bench.BENCHMARKS, "vec3_numpy_vs_float", lambda: bench.bench_vec3(reps=200))
    out = tmp_path / "bench.json"
    assert main(["bench", "--only", "vec3_numpy_vs_float", "--json", str(out)]) == 0
    table = capsys.readouterr().out
    assert "vec3_numpy_vs_float" in table and "numpy_us" in table and "µs" in table
    data = json.loads(out.read_text(encoding="utf-8"))
    figs = data["vec3_numpy_vs_float"]
    assert set(figs) == {"numpy_us", "float_us"}
    assert all(f["unit"] == "µs" and f["value"] > 0.0 for f in figs.values())


def test_controller_tick_reports_median_and_p99():
    figs = bench.bench_controller_tick(ticks=300, warmup=20)
    assert figs["ticks"] == (300.0, "")
    assert 0.0 < figs["median_us"][0] <= figs["p99_us"][0] <= figs["max_us"][0]
    assert figs["cpu_median_us"][1] == "µs"


def test_unknown_benchmark_and_unwritable_file_are_bad_input(tmp_path, capsys, monkeypatch):
    assert main(["bench", "--only", "nope"]) == 2
    assert "unknown benchmark" in capsys.readouterr().err
    monkeypatch.setitem(bench.BENCHMARKS, "vec3_numpy_vs_float", lambda: {"x_us": (1.0, "µs")})
    assert main(["bench", "--only", "vec3_numpy_vs_float", "--json", str(tmp_path / "no" / "dir.json")]) == 2
    assert "cannot write" in capsys.readouterr().err


def test_percentile_is_nearest_rank():
    v = [float(i) for i in range(1, 101)]
    assert bench._percentile(v, 99.0) == 99.0 and bench._percentile(v, 100.0) == 100.0
    assert bench._percentile([5.0], 99.0) == 5.0


def test_a_failing_benchmark_is_reported_and_the_others_still_run(capsys, monkeypatch):
    def broken():
        raise RuntimeError("no peer")
    monkeypatch.setitem(bench.BENCHMARKS, "broken_one", broken)
    monkeypatch.setitem(bench.BENCHMARKS, "fine_one", lambda: {"x_us": (2.0, "µs")})
    assert main(["bench", "--only", "broken_one", "--only", "fine_one"]) == 1
    captured = capsys.readouterr()
    assert "fine_one" in captured.out and "broken_one failed: RuntimeError: no peer" in captured.err


def test_machine_speed_yardstick_is_a_timing_of_real_work():
    figs = bench.bench_machine_speed(reps=200)
    assert 0.0 < figs["median_us"][0] <= figs["p99_us"][0] <= figs["max_us"][0]
    assert figs["ticks"][0] == 200
    assert figs["p99_over_median"][0] == pytest.approx(figs["p99_us"][0] / figs["median_us"][0])
