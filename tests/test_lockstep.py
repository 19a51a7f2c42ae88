"""Lock-step SITL: the whole loop (plant, both module FCs, central controller, MAVLink bytes) on a SimClock.

Bounds are the paper's (MODEL.md): the circle within ±0.05 m and ±1.5° under 10 ms link latency with
jitter, mocap noise and latency, IMU noise and motor lag (sitl/scenarios/circle.toml).
"""

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from famdq_sitl.lockstep import LockstepSim, run_scenario
from famdq_sitl.scenario import bundled_scenario, load_scenario, scenario_from_dict


def hover_scenario(**extra):
    data = {"name": "hover", "seed": 1, "duration_s": 25.0,
            "window": {"relative_to": "mission", "start_s": 2.0, "end_s": 4.0},
            "mission": {"kind": "hover", "point_m": [0.0, 0.0, 1.0], "duration_s": 4.0}}
    data.update(extra)
    return scenario_from_dict(data)


def test_hover_takes_off_hovers_lands_and_disarms():
    metrics, sim = run_scenario(hover_scenario())
    m = metrics.to_json()
    assert m["completed"] and not m["crashed"] and m["failsafes"] == [] and m["crash_reason"] == ""
    assert m["final_phase"] == "done" and m["landed"]
    assert not any(fc.armed for fc in sim.fcs)
    assert m["window_samples"] >= 150                       # 2 s at the 100 Hz controller rate
    assert max(m["position_error_max_m"]) < 0.03
    assert max(m["attitude_error_max_deg"]) < 2.5         # yaw settles slowly after the transfer (pointing loop)
    # Real MAVLink crossed the links: both FCs saw setpoints and the feed-forward.
    for fc in sim.fcs:
        assert fc.counters["rx_setpoints"] > 500 and fc.counters["rx_ff"] > 500


def test_a_crash_says_which_part_touched_and_when(tmp_path):
    """The plant's crash reason reaches metrics.json and the printed summary (the randomized failsafe
    sweep showed bare "CRASHED" lines): here module-1's thrust is cut near the top of the climb — it rolls over.
    (Both modules cut there, it now falls 1.1 m flat onto its feet, upright.)"""
    from famdq_sitl import faults as F
    from famdq_sitl.lockstep import LockstepSim
    from famdq_sitl.metrics import RunMetrics
    from famdq_sitl.run_cmd import summary
    sim = LockstepSim(hover_scenario())
    try:
        drops = [F.ThrustDrop(sim, t_s=7.0, scale=0.02, module=0)]    # module-1 dead at 1 m: it rolls over
        while sim.t_s < 12.0 and not sim.plant.crashed:
            sim.step()
    finally:
        sim.close()
    assert drops and sim.plant.crashed and re.fullmatch(r"tilt > 80° at t=\d+\.\d{3} s", sim.plant.crash_reason)
    m = RunMetrics("hover", 0, (0.0, 1.0))
    m.crashed, m.extra["crash_reason"] = True, sim.plant.crash_reason
    text = summary(m.to_json(), tmp_path)
    assert f"CRASHED ({sim.plant.crash_reason})" in text.splitlines()[0]


def test_same_seed_same_run_other_seed_differs():
    short = dict(duration_s=4.0, window={"start_s": 2.0, "end_s": 4.0})

    def z_trace(seed):
        sim = LockstepSim(hover_scenario(seed=seed, **short))
        zs = []
        for _ in range(4000):
            sim.step()
            if sim.k % 100 == 0:
                zs.append(float(sim.plant.truth().p_w[0][2]))
        sim.close()
        return np.array(zs)

    a, b, c = z_trace(5), z_trace(5), z_trace(6)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_paper_circle_within_bounds():
    metrics, _ = run_scenario(load_scenario(bundled_scenario("circle")))
    m = metrics.to_json()
    assert m["completed"] and not m["crashed"] and m["failsafes"] == []
    assert m["window_samples"] > 2000                      # the whole of both laps
    assert max(m["position_error_max_m"]) <= 0.05, m["position_error_max_m"]
    assert max(m["attitude_error_max_deg"]) <= 1.5, m["attitude_error_max_deg"]


def test_famdq_run_writes_metrics_recording_and_tlog(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))
    scen = tmp_path / "hover.toml"
    scen.write_text('name = "hover"\nduration_s = 25.0\n[window]\nrelative_to = "mission"\nstart_s = 0.5\nend_s = 2.0\n'
                    '[mission]\nkind = "hover"\npoint_m = [0.0, 0.0, 0.8]\nduration_s = 2.0\n')
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "famdq_link.cli", "run", str(scen), "--out", str(out)],
                       capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stdout + r.stderr
    m = json.loads((out / "metrics.json").read_text())
    for key in ("scenario", "seed", "sim_time_s", "wall_time_s", "real_time_factor", "completed", "crashed",
                "failsafes", "position_error_max_m", "position_error_rms_m", "attitude_error_max_deg",
                "attitude_error_rms_deg", "fixture"):
        assert key in m
    assert m["completed"] is True and len(m["position_error_max_m"]) == 3
    assert (out / "flight.rrd").stat().st_size > 10_000
    assert (out / "flight.tlog").stat().st_size > 10_000
    assert "completed" in r.stdout


@pytest.mark.parametrize("text, where", [
    ('name = "x"\nduration_s = 5\n[window]\nstart_s = 1\nend_s = 2\n[mission]\nkind = "spiral"\n', "mission.kind"),
    ('name = "x"\nduration_s = 5\n[window]\nstart_s = 1\nend_s = 9\n[mission]\nkind = "hover"\n', "window.end_s"),
    ('name = "x"\nduration_s = 5\n[window]\nstart_s = 1\nend_s = 2\n[links.module3]\nloss = 0.1\n', "links.module3"),
])
def test_famdq_run_bad_scenario_exits_2_naming_the_key(tmp_path, text, where):
    scen = tmp_path / "bad.toml"
    scen.write_text(text)
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "famdq_link.cli", "run", str(scen), "--out", str(out)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    assert where in r.stderr and str(scen) in r.stderr
    assert not out.exists()                                 # nothing written, nothing flown


def test_sim_truth_is_the_plants_and_hooks_see_the_tick_instant():
    """The mocap capture reads only poses: sim.truth is built when asked, at the instant it is asked for,
    and a controller-tick hook sees the truth of its tick."""
    sim = LockstepSim(hover_scenario(duration_s=1.0, window={"start_s": 0.0, "end_s": 1.0}))
    seen = []
    sim.hooks.on_controller_tick.append(lambda s: seen.append((s.k, s.truth.t_s, s.truth is s.plant.truth())))
    try:
        sim.run_until(300)
        assert sim.truth is sim.plant.truth() and sim.truth.t_s == sim.plant.t_s
        assert [k for k, _, _ in seen] == list(range(0, 300, sim.controller_every))
        assert all(abs(t_s - k * sim.dt_s) < 1e-9 and same for k, t_s, same in seen)
        sim.invalidate_truth()
        tr = sim.truth
        assert tr is sim.plant.truth()
    finally:
        sim.close()


def test_reading_the_truth_from_a_hook_never_changes_the_flight():
    """An observer (metrics, a truth log, a test) must not change the simulation. Before: the FCs' land detector
    was fed from whichever truth was read last, so a hook reading the truth at each controller tick moved the
    lift-off by a few ms and the flight by 1.1 cm within 10 s (found by the fault sweep's replays)."""
    import numpy as np

    from famdq_sitl.lockstep import LockstepSim

    def fly(observe: bool):
        sim = LockstepSim(hover_scenario())
        if observe:
            def look(s):
                s.truth = s.plant.truth()
            sim.hooks.on_controller_tick.append(look)
        try:
            while sim.t_s < 9.0:                      # through the lift-off and the climb
                sim.step()
            tr = sim.plant.truth()
            return np.array(tr.p_w), np.array(tr.v_w), sim.controller.phase
        finally:
            sim.close()

    (p0, v0, ph0), (p1, v1, ph1) = fly(False), fly(True)
    assert ph0 == ph1 and np.array_equal(p0, p1) and np.array_equal(v0, v1), float(np.max(np.abs(p0 - p1)))
