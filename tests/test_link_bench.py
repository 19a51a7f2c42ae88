"""famdq_tools.link_bench: the link_setpoints and link_decode entries run and report their figures.
Not a timing test: only that the figures exist, are positive and the decode count check holds."""

import pytest

from famdq_tools import bench
from famdq_tools.link_bench import bench_link_decode, bench_link_setpoints, bench_tick_and_send


def test_entries_are_registered():
    bench.load_all()
    assert {"link_setpoints", "link_decode", "tick_and_send"} <= set(bench.BENCHMARKS)


def test_link_decode_figures():
    figs = bench_link_decode(batches=50, frames_per_batch=4, encode_pairs=100)
    for side in ("fast", "pymavlink"):
        assert figs[f"decode_{side}_frames_per_s"][0] > 0 and figs[f"decode_{side}_frames_per_s"][1] == "1/s"
        assert figs[f"decode_{side}_us_per_frame"][0] > 0 and figs[f"encode_{side}_us_per_frame"][1] == "µs"
    with pytest.raises(ValueError, match="even"):
        bench_link_decode(batches=1, frames_per_batch=3)


def test_link_setpoints_reports_the_null_transport_share():
    figs = bench_link_setpoints(ticks=40, warmup=4)
    assert figs["ticks"] == (40.0, "")
    assert 0 < figs["null_cpu_median_us"][0] <= figs["null_cpu_p99_us"][0]


def test_tick_and_send_times_the_controller_and_both_sends_and_none_fails():
    figs = bench_tick_and_send(ticks=40, warmup=4)
    assert figs["ticks"] == (40.0, "")
    assert 0 < figs["median_us"][0] <= figs["p99_us"][0] <= figs["max_us"][0]
    assert figs["send_errors"][0] == 0.0 and figs["target_p99_us"] == (250.0, "µs")
