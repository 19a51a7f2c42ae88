"""`famdq report` (issue 7): a --quick report over the circle writes REPORT.md, report.json with the contract
keys and real PNG figures; the bounds, variants and quick shortening are checked against what they must do."""

import json
import math
import shutil
import struct
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from famdq_link.cli import main
from famdq_sitl.scenario import bundled_scenario, load_scenario
from famdq_tools import report_sweep as rs
from famdq_tools.report_plots import plot_screw, plot_torque

CONTRACT_KEYS = {"scenario", "seed", "sim_time_s", "wall_time_s", "real_time_factor", "completed", "crashed",
                 "failsafes", "position_error_max_m", "position_error_rms_m", "attitude_error_max_deg",
                 "attitude_error_rms_deg", "fixture"}


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    return struct.unpack(">II", data[16:24])


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    """One --quick report: the circle (from a folder holding only circle.toml) + its one-variant sweep."""
    root = tmp_path_factory.mktemp("report")
    scen = root / "scenarios"
    scen.mkdir()
    shutil.copyfile(bundled_scenario("circle"), scen / "circle.toml")
    out = root / "out"
    code = main(["report", "--out", str(out), "--quick", "--jobs", "2", "--scenarios", str(scen)])
    return code, out


@pytest.mark.timeout(240)
def test_quick_report_writes_the_contract(quick_report):
    code, out = quick_report
    assert code == 0
    report = json.loads((out / "report.json").read_text())
    assert set(report) == {"circle", "attitude", "torque", "screw"}
    circle = report["circle"]
    assert CONTRACT_KEYS <= set(circle) and circle["scenario"] == "circle"
    assert circle["completed"] and not circle["crashed"] and circle["window_samples"] > 500
    # the report's own run: plant inertia and thrust off the model, as the conditions say
    assert circle["conditions"]["plant_inertia_scale"] == pytest.approx(rs.INERTIA_SCALE)
    assert circle["conditions"]["plant_thrust_scale"] == pytest.approx(rs.THRUST_SCALE)
    # the paper's bounds on the circle, from the plant's truth
    assert all(b["passed"] for b in circle["bounds"]), circle["bounds"]
    assert max(circle["position_error_max_m"]) <= 0.05 and max(circle["attitude_error_max_deg"]) <= 1.5
    for name in ("attitude", "torque", "screw"):
        assert report[name]["available"] is False and f"{name}.toml" in report[name]["reason"]
    # per-run metrics.json equals the report's object (contract keys)
    run_metrics = json.loads((out / "runs" / "circle" / "nominal" / "metrics.json").read_text())
    assert {k: run_metrics[k] for k in CONTRACT_KEYS} == {k: circle[k] for k in CONTRACT_KEYS}


def test_quick_report_markdown_figures_and_sweep(quick_report):
    code, out = quick_report
    md = (out / "REPORT.md").read_text()
    assert "| position error max x (m) | ±0.05 |" in md
    assert "PASS (7/7 bounds)" in md
    assert md.count("Not available") == 3
    assert "## Robustness sweep" in md and "plant mass +10 %" in md and "## Conditions" in md
    for png in ("circle_xy.png", "circle_errors.png", "sweep.png"):
        assert f"]({png})" in md
        w, h = png_size(out / png)
        assert w >= 400 and h >= 400 and (out / png).stat().st_size > 10_000
    sweep = json.loads((out / "sweep.json").read_text())
    assert [r["variant"] for r in sweep] == ["nominal", "mass+10"]
    assert all(r["completed"] for r in sweep)


OTHERS = [n for n in ("attitude", "torque", "screw") if bundled_scenario(n).is_file()]


@pytest.mark.skipif(not OTHERS, reason="no other bundled experiment scenario in the tree yet")
@pytest.mark.timeout(300)
def test_quick_report_of_the_other_bundled_experiments(tmp_path):
    """Every other experiment whose scenario is bundled, --quick, in one report (two at a time)."""
    out = tmp_path / "out"
    code = main(["report", "--out", str(out), "--quick", "--no-sweep", "--only", *OTHERS, "--jobs", "2"])
    assert code == 0
    report = json.loads((out / "report.json").read_text())
    assert set(report) == set(OTHERS)
    md = (out / "REPORT.md").read_text()
    for name in OTHERS:
        assert CONTRACT_KEYS <= set(report[name]) and report[name]["bounds"], name
        pngs = list(out.glob(f"{name}_*.png"))
        assert pngs and all(p.stat().st_size > 10_000 for p in pngs), name
        assert all(f"]({p.name})" in md for p in pngs)
    if "torque" in report:
        assert report["torque"]["fixture"]["max_torque_nm"] > 0.0     # the dock's sensor read the ramp
    if "screw" in report:
        assert report["screw"]["fixture"]["screw_depth_m"] > 0.0


@pytest.mark.parametrize("argv, needle", [
    (["--jobs", "0"], "--jobs"),
    (["--thrust-scale", "nan"], "--thrust-scale"),
    (["--scenarios", "/nonexistent/famdq"], "--scenarios"),
])
def test_bad_flags_exit_2_and_name_the_flag(argv, needle, tmp_path, capsys):
    assert main(["report", "--out", str(tmp_path / "o"), *argv]) == 2
    assert needle in capsys.readouterr().err
    assert not (tmp_path / "o" / "report.json").exists()


# ---- the pure parts ------------------------------------------------------------------------------

def _metrics(pos, att, torque=0.0, depth=0.0, completed=True):
    return {"completed": completed, "crashed": False, "position_error_max_m": pos, "attitude_error_max_deg": att,
            "fixture": {"max_torque_nm": torque, "screw_depth_m": depth}}


def test_circle_and_attitude_bounds_are_the_papers():
    ok = rs.check_bounds("circle", _metrics([0.05, 0.0, 0.01], [1.5, 0.2, 0.3]))
    assert all(b.passed for b in ok) and len(ok) == 7
    bad = rs.check_bounds("circle", _metrics([0.0501, 0.0, 0.01], [0.1, 0.2, 1.51]))
    assert [b.label for b in bad if not b.passed] == ["position error max x", "attitude error max yaw"]
    att = rs.check_bounds("attitude", _metrics([0.079, 0.049, 0.021], [5, 5, 5]),
                          extra={"reference_amplitude_deg": [20.0, 0.0, 29.0]})
    assert {b.label: b.passed for b in att} == {"mission completed, no crash": True, "position error max x": True,
                                               "position error max y": True, "position error max z": False,
                                               "roll amplitude tracked": True, "yaw amplitude tracked": False}
    assert not rs.check_bounds("circle", _metrics([0, 0, 0], [0, 0, 0], completed=False))[0].passed


def test_torque_bound_is_the_paper_and_95_percent_of_attainable():
    from famdq_link.vehicle import load_vehicle
    att = load_vehicle().attainable_torque_x_nm
    need = max(rs.PAPER_TORQUE_NM, 0.95 * att)
    assert all(b.passed for b in rs.check_bounds("torque", _metrics([0] * 3, [0] * 3, torque=need), attainable_torque_nm=att))
    below = rs.check_bounds("torque", _metrics([0] * 3, [0] * 3, torque=need - 0.002), attainable_torque_nm=att)
    assert not all(b.passed for b in below)


def test_screw_depth_and_torque_continuity():
    t = np.arange(0.0, 10.0, 0.01)
    depth = np.clip((t - 1.0) * 0.004, 0.0, rs.SCREW_LENGTH_M)      # 6 s of tightening, then seated
    torque = np.where(depth > 0, 0.3, 0.0)
    cont = rs.torque_continuity(t, depth, torque)
    assert cont["fraction_on"] == 1.0 and cont["longest_gap_s"] == 0.0
    assert cont["tightening_s"] == pytest.approx(6.98 - 1.13, abs=0.02)   # 0.5 mm in → seated
    gap = torque.copy()
    gap[(t > 3.0) & (t < 3.5)] = 0.0                                  # the bit slipped for half a second
    cont_gap = rs.torque_continuity(t, depth, gap)
    assert cont_gap["longest_gap_s"] == pytest.approx(0.5, abs=0.02)
    b_ok = rs.check_bounds("screw", _metrics([0] * 3, [0] * 3, depth=0.024), extra={"torque_continuous": cont})
    b_gap = rs.check_bounds("screw", _metrics([0] * 3, [0] * 3, depth=0.024), extra={"torque_continuous": cont_gap})
    assert all(b.passed for b in b_ok) and [b.passed for b in b_gap] == [True, False]
    assert not rs.check_bounds("screw", _metrics([0] * 3, [0] * 3, depth=0.020))[0].passed
    assert rs.torque_continuity(t, np.zeros_like(t), torque) is None


def test_variants_change_one_thing_each():
    s = rs.report_conditions(load_scenario(bundled_scenario("circle")))
    assert s.plant.inertia_scale == pytest.approx(rs.INERTIA_SCALE) and s.plant.thrust_scale == pytest.approx(rs.THRUST_SCALE)
    assert rs.apply_variant(s, "mass-10").plant.mass_scale == pytest.approx(0.9)
    assert rs.apply_variant(s, "mass+10").plant.mass_scale == pytest.approx(1.1)
    lossy = rs.apply_variant(s, "loss5")
    assert lossy.links.module1.loss == lossy.links.module2.loss == 0.05
    assert lossy.links.module1.latency_s == s.links.module1.latency_s
    late = rs.apply_variant(s, "latency30")
    assert late.links.module1.latency_s == late.links.module2.latency_s == 0.030
    assert late.links.module1.jitter_s == s.links.module1.jitter_s
    assert rs.apply_variant(s, "mocap100").mocap.rate_hz == 100.0
    assert rs.apply_variant(s, "nominal") == s
    for v in rs.SWEEP:
        changed = rs.apply_variant(s, v.name)
        diffs = [f for f in ("plant", "links", "mocap", "mission", "window", "duration_s")
                 if getattr(changed, f) != getattr(s, f)]
        assert len(diffs) == 1, (v.name, diffs)
    with pytest.raises(KeyError):
        rs.apply_variant(s, "gale")


def test_quick_shortens_to_one_lap_and_keeps_the_window_inside_the_mission():
    from famdq_link.mission import mission_from_dict
    s = load_scenario(bundled_scenario("circle"))
    q = rs.quick(s)
    full = mission_from_dict(s.mission, None, "mission").duration_s
    short = mission_from_dict(q.mission, None, "mission").duration_s
    assert q.mission["laps"] == 1 and short < full
    assert q.window.end_s <= short and q.window.start_s < q.window.end_s
    assert q.duration_s <= rs.QUICK_MAX_S
    assert s.mission["laps"] == 2                                     # the original is untouched
    att = replace(s, mission={"kind": "attitude", "point_m": [0, 0, 1], "gap_s": 1.0, "segments": [
        {"duration_s": 12.0, "roll": {"amplitude_deg": 20.0, "period_s": 4.0}},
        {"duration_s": 12.0, "yaw": {"amplitude_deg": 30.0, "period_s": 6.0}}]})
    qa = rs.quick(att)
    assert qa.mission["segments"] == [{"duration_s": 6.0, "yaw": {"amplitude_deg": 30.0, "period_s": 6.0}}]
    assert mission_from_dict(qa.mission, None, "mission").duration_s < mission_from_dict(att.mission, None, "mission").duration_s


def test_torque_and_screw_figures_from_series(tmp_path):
    t = np.linspace(0.0, 10.0, 1001)
    series = {"t_s": t, "torque_x_nm": np.minimum(t * 0.15, 1.03), "rotor_thrust_n": np.c_[2 + 0.1 * t, 2 - 0.1 * t],
              "screw_depth_m": np.clip(t * 0.003, 0, 0.024), "screw_axial_force_n": np.full_like(t, 3.0),
              "screw_torque_nm": np.full_like(t, 0.4)}
    paths = plot_torque(series, tmp_path, attainable_nm=1.056, paper_nm=1.019) + plot_screw(series, tmp_path, length_m=0.024)
    assert [p.name for p in paths] == ["torque_ramp.png", "screw_driving.png"]
    for p in paths:
        w, h = png_size(p)
        assert w > 500 and h > 400 and p.stat().st_size > 10_000
    assert math.isfinite(float(series["torque_x_nm"].max()))


def test_progress_bar_on_a_tty_and_lines_otherwise():
    import io

    from famdq_tools.report import _Progress

    class Tty(io.StringIO):
        def isatty(self):
            return True
    tty = Tty()
    p = _Progress(4, tty)
    p.update("circle/nominal", 12.0, 40.0)
    p.finished("circle/nominal", True)
    p.close()
    text = tty.getvalue()
    assert "\r[" in text and "circle/nominal 12/40s" in text and "1/4 runs" in text and "[######" in text
    plain = io.StringIO()
    q = _Progress(2, plain)
    q.update("circle/nominal", 5.0, 40.0)                 # no carriage-return drawing into a log
    q.finished("circle/nominal", False)
    assert "\r" not in plain.getvalue() and "1/2 circle/nominal FAILED" in plain.getvalue()


def test_a_run_that_fails_is_reported_and_exits_1(tmp_path, capsys):
    scen = tmp_path / "scenarios"
    scen.mkdir()
    text = bundled_scenario("circle").read_text().replace('kind = "circle"', 'kind = "spiral"')
    (scen / "circle.toml").write_text(text)
    out = tmp_path / "out"
    code = main(["report", "--out", str(out), "--only", "circle", "--no-sweep", "--jobs", "1", "--scenarios", str(scen)])
    assert code == 1
    report = json.loads((out / "report.json").read_text())
    assert report["circle"]["available"] is False and "spiral" in report["circle"]["error"]
    assert "**Run failed**" in (out / "REPORT.md").read_text()
    assert "circle: run FAILED" in capsys.readouterr().out
