"""H9's `famdq bench` figures (issue 7): registered with the CLI, measured side by side, each with its unit.
Short versions of each benchmark: the figures must be finite, positive and consistent with what was run."""

import json
import math

import pytest

import famdq_link.commands  # noqa: F401  (builds the registry the CLI uses)
from famdq_tools import bench_figures as bf
from famdq_tools.bench import BENCHMARKS, to_json

H9_BENCHMARKS = ("setpoint_path", "lockstep_rtf", "process_cpu")


def _finite_positive(figs, names):
    for n in names:
        v, unit = figs[n]
        assert math.isfinite(v) and v > 0, (n, v)
        assert isinstance(unit, str)


def test_registered_with_famdq_bench():
    for name in H9_BENCHMARKS:
        assert BENCHMARKS[name].__module__ == "famdq_tools.bench_figures"


@pytest.mark.timeout(120)
def test_setpoint_path_side_by_side(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))
    figs = bf.bench_setpoint_path(rounds=300, warmup=30)
    assert figs["rounds"] == (300.0, "")
    names = [f"{p}_{q}_us" for p in ("controller_tick", "encode_two_setpoints", "send_two_setpoints_udp",
                                     "mavsdk_set_attitude_two") for q in ("median", "p99")]
    _finite_positive(figs, names)
    for p in ("controller_tick", "encode_two_setpoints", "send_two_setpoints_udp", "mavsdk_set_attitude_two"):
        assert figs[f"{p}_median_us"][0] <= figs[f"{p}_p99_us"][0]
        assert figs[f"{p}_median_us"][1] == "µs"
    # the ratios are the medians' ratios
    assert figs["tick_over_encode_floor"][0] == pytest.approx(
        figs["controller_tick_median_us"][0] / figs["encode_two_setpoints_median_us"][0], rel=1e-9)
    js = to_json({"setpoint_path": figs})
    assert js["setpoint_path"]["mavsdk_over_our_send"]["unit"] == "×"
    json.dumps(js)


@pytest.mark.timeout(120)
def test_lockstep_rtf_counts_the_controller_ticks():
    figs = bf.bench_lockstep_rtf(sim_s=2.0)
    assert figs["sim_s"][0] == pytest.approx(2.0, abs=0.002)
    assert figs["controller_ticks"][0] == pytest.approx(200, abs=1)       # 100 Hz × 2 s
    assert figs["real_time_factor"][0] == pytest.approx(figs["sim_s"][0] / figs["wall_s"][0])
    _finite_positive(figs, ("real_time_factor", "cpu_real_time_factor", "cpu_per_controller_tick_us",
                            "loop_cpu_real_time_factor", "loop_cpu_per_sim_s_ms"))
    # the loop alone is part of the whole run: never slower than it
    assert figs["loop_cpu_real_time_factor"][0] >= figs["cpu_real_time_factor"][0] * 0.98
    assert figs["loop_cpu_per_sim_s_ms"][0] == pytest.approx(1000.0 / figs["loop_cpu_real_time_factor"][0])
    # three identical flights: the headline is the median one, between the best and the worst
    assert figs["repeats"][0] == 3.0
    assert figs["loop_cpu_real_time_factor_worst"][0] <= figs["loop_cpu_real_time_factor"][0] \
        <= figs["loop_cpu_real_time_factor_best"][0]


@pytest.mark.timeout(180)
def test_process_cpu_of_fly_and_serve_over_loopback():
    figs = bf.bench_process_cpu(duration_s=2.0, settle_s=2.5)      # (short: the suite; `famdq bench` runs 10 s)
    _finite_positive(figs, ("window_s", "serve_cpu_fraction", "fly_cpu_fraction", "fly_rate_hz", "fly_ticks"))
    assert 0.0 < figs["serve_cpu_fraction"][0] < 2.0 and 0.0 < figs["fly_cpu_fraction"][0] < 2.0
    assert figs["fly_rate_hz"][0] > 20.0                 # fly's own summary: it ran its loop against the SITL


@pytest.mark.timeout(180)
def test_fly_sitl_pinned_measures_fly_on_its_own_cpu():
    figs = bf.bench_fly_sitl_pinned(duration_s=3.0)
    _finite_positive(figs, ("fly_rate_hz", "fly_mocap_to_setpoint_median_ms", "fly_mocap_to_setpoint_p99_ms",
                            "fly_mocap_to_setpoint_samples"))
    assert figs["fly_rate_hz"][0] > 20.0                 # it flew against its SITL child
    assert figs["fly_mocap_to_setpoint_median_ms"][0] <= figs["fly_mocap_to_setpoint_p99_ms"][0]
    import os
    assert figs["sitl_cpus"][0] == len(os.sched_getaffinity(0)) - 1     # the child on every other CPU
