"""famdq_tools.bench_sim: the plant + both FCs benchmark runs, flies, and is registered in famdq bench."""

import pytest

from famdq_tools.bench import BENCHMARKS
from famdq_tools.bench_sim import run_plant_fcs


def test_registered_through_the_cli():
    import famdq_link.cli  # noqa: F401  (building the CLI imports every registering module)
    from famdq_link.cli import build_parser
    build_parser()
    assert "lockstep_plant_fcs_rtf" in BENCHMARKS and "module_fc_tick" in BENCHMARKS


@pytest.fixture(scope="module")
def short_run():
    return run_plant_fcs(sim_s=0.5, settle_s=0.5)


def test_short_run_flies_and_reports_cpu_figures(short_run):
    figs = short_run
    assert figs["sim_s"][0] == pytest.approx(0.5)
    assert figs["crashed"][0] == 0.0 and figs["final_tilt_deg"][0] < 10.0
    assert 0.3 < figs["final_altitude_m"][0] < 1.5                  # taking off toward the 1 m hover
    assert figs["cpu_real_time_factor"][0] == pytest.approx(0.5 / figs["cpu_s"][0])
    assert figs["fc_rx_msgs_per_s"][0] > 2 * 2 * 200 * 0.9          # SET_ATTITUDE_TARGET + FF, 200 Hz, both
    assert figs["repeats"][0] == 3.0                               # three spans: the median one, best and worst
    assert figs["cpu_real_time_factor_worst"][0] <= figs["cpu_real_time_factor"][0] \
        <= figs["cpu_real_time_factor_best"][0]


def test_floor_parts_are_measured_and_each_below_the_whole_run(short_run):
    """The floor (MuJoCo alone, the module controller alone, the codec alone) is a part of the run: each
    part and their sum cost less CPU per simulated second than the whole run, and the ceiling is its
    reciprocal."""
    figs = short_run
    whole_ms = figs["cpu_per_sim_s_ms"][0]
    parts = [figs[k][0] for k in ("floor_mujoco_ms_per_sim_s", "floor_module_controller_ms_per_sim_s",
                                  "floor_codec_ms_per_sim_s")]
    assert all(p > 0.0 for p in parts)
    assert figs["floor_total_ms_per_sim_s"][0] == pytest.approx(sum(parts))
    assert sum(parts) < whole_ms
    assert figs["ceiling_rtf_floor_only"][0] == pytest.approx(1000.0 / sum(parts))
    assert 1.0 < figs["floor_codec_us_per_frame"][0] < 200.0
