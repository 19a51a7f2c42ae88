"""Telemetry of a real lock-step flight (famdq_sitl.lockstep + CentralController + ControllerTelemetry):
one row per controller tick for every CONTRACT.md entity, the events the supervisor raised, errors that agree
with the plant's truth, and a replay of the same flight's .tlog that agrees with the live recording."""

import numpy as np
import pytest

from famdq_link.telemetry import entities as E
from famdq_sitl.lockstep import run_scenario
from famdq_sitl.scenario import scenario_from_dict

from test_telemetry_sink import read_rows


def _series(path, entity, component="Scalars:scalars"):
    """(t_s, values) of one entity from an .rrd, in time order."""
    from rerun.chunk import RrdReader
    t, v = [], []
    for ch in RrdReader(str(path)).stream().collect().stream().to_chunks():
        if str(ch.entity_path) == entity and not ch.is_static:
            rb = ch.to_record_batch()
            names = rb.schema.names
            t += rb.column(names.index("sim_time")).to_numpy(zero_copy_only=False).astype("int64").tolist()
            v += rb.column(names.index(component)).to_pylist()
    order = np.argsort(t)
    return np.asarray(t)[order] / 1e9, np.asarray(v, dtype=float)[order].reshape(len(t), -1)


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("lockstep")
    scen = scenario_from_dict({"name": "hover", "seed": 2, "duration_s": 5.0,
                               "window": {"relative_to": "mission", "start_s": 0.5, "end_s": 1.0},
                               "mission": {"kind": "hover", "point_m": [0.0, 0.0, 0.6], "duration_s": 10.0}})
    seen = {"ticks": 0, "state": 0, "reference": 0, "command": 0, "phases": [], "pos_err_truth": []}

    def on_tick(sim):
        c = sim.controller
        seen["ticks"] += 1
        seen["state"] += c.last_state is not None
        ref = getattr(c.last_output, "reference", None)
        seen["reference"] += ref is not None and c.last_state is not None
        seen["command"] += c.last_command is not None
        if not seen["phases"] or seen["phases"][-1] != c.phase:
            seen["phases"].append(c.phase)
        if ref is not None:
            seen["pos_err_truth"].append(np.abs(sim.truth.p_w[4] - ref.p_w).max())

    metrics, sim = run_scenario(scen, out_dir=out, on_tick=on_tick)
    seen["events"] = len(sim.controller.events)
    return out, metrics, seen


def test_one_row_per_tick_for_every_entity(flight):
    out, metrics, seen = flight
    tel = metrics.extra["telemetry"]
    assert tel["errors"] == 0 and tel["ticks"] == seen["ticks"] > 400          # 5 s at 100 Hz
    assert tel["sink"]["frames_logged"] == seen["ticks"] and tel["sink"]["frames_dropped"] == 0
    assert tel["sink"]["errors"] == 0 and tel["tlog"]["errors"] == 0 and tel["tlog"]["messages"] > 1000
    rows = read_rows(out / "flight.rrd")
    for body in E.BODY_PATHS:
        assert rows[body][0] == seen["state"], body
    assert rows[E.REFERENCE][0] == rows[E.POSITION_ERROR][0] == rows[E.ATTITUDE_ERROR][0] == seen["reference"] > 100
    for entity in (*E.THRUST_ARROWS, E.THRUST, E.SERVO_ANGLE, E.FF_TORQUE):
        assert rows[entity][0] == seen["command"], entity
    for entity in (E.LATENCY, E.LOSS):
        assert rows[entity][0] >= seen["ticks"] - 5, entity      # known from the first reply / message on
    assert rows[E.EVENTS][0] == seen["events"] > 3
    assert rows[E.PHASE][0] == len(seen["phases"]) >= 4         # connect … takeoff/track


def test_logged_errors_and_latency_are_the_flights(flight):
    out, _, seen = flight
    t, err = _series(out / "flight.rrd", E.POSITION_ERROR)
    # the estimate's error (mocap noise, latency) and the truth's error are of one size; both small in hover
    assert np.nanmax(np.abs(err)) < max(seen["pos_err_truth"]) + 0.02
    _, lat = _series(out / "flight.rrd", E.LATENCY)
    # RTT/2: the emulated link's default 10 ms each way, plus half the polling delays (FC 4 ms, controller 10 ms)
    assert 0.010 <= np.nanmedian(lat) / 1e3 <= 0.010 + (0.004 + 0.010) / 2 + 1e-6


def test_replay_of_the_tlog_agrees_with_the_live_recording(flight, tmp_path, monkeypatch):
    from famdq_link.cli import main
    monkeypatch.setenv("HOME", str(tmp_path))
    out, _, _ = flight
    replayed = tmp_path / "replayed.rrd"
    assert main(["replay", str(out / "flight.tlog"), "--out", str(replayed)]) == 0
    for entity, component, tol in (("/world/module1", "Transform3D:translation", 0.02),   # m
                                   ("/world/frame", "Transform3D:translation", 0.04)):
        diff = _replay_vs_live(out / "flight.rrd", replayed, entity, component)
        assert np.nanmedian(diff) < tol / 4 and np.nanmax(diff) < tol, (entity, np.nanmax(diff, axis=0))
    # Joint angles, deg. φ1, φ2 come from attitudes and agree closely. θ1 is the servo command, which the log
    # carries at the servo rate while the live frame has it every tick: during the take-off's fast servo
    # swings the sampled values differ by a few degrees, so θ is judged on the median.
    diff = _replay_vs_live(out / "flight.rrd", replayed, E.JOINT_ANGLES, "Scalars:scalars")
    assert np.nanmax(diff[:, [0, 2]]) < 2.0, np.nanmax(diff, axis=0)
    assert np.all(np.nanmedian(diff, axis=0) < 1.0), np.nanmedian(diff, axis=0)


def _replay_vs_live(live, replayed, entity, component):
    """|replayed − live| at the replay's sample times after take-off starts (t > 1.5 s), per component."""
    tl, vl = _series(live, entity, component)
    tr, vr = _series(replayed, entity, component)
    assert len(tr) > 150, entity
    k = np.searchsorted(tl, tr).clip(0, len(tl) - 1)
    late = tr > 1.5                                             # both carry the pose by then
    return np.abs(vr[late] - vl[k[late]])


def test_failing_sinks_do_not_change_the_flight(tmp_path):
    """An unwritable recording and a full disk under the .tlog: the same seeded flight, to the last bit."""
    from famdq_link.clock import SimClock
    from famdq_link.telemetry.live import ControllerTelemetry
    from famdq_link.telemetry.rerun_sink import RerunSink
    from famdq_link.telemetry.tlog import TlogWriter
    from famdq_sitl.lockstep import LockstepSim

    scen = scenario_from_dict({"name": "hover", "seed": 4, "duration_s": 3.0,
                               "window": {"relative_to": "mission", "start_s": 0.5, "end_s": 1.0},
                               "mission": {"kind": "hover", "point_m": [0.0, 0.0, 0.6], "duration_s": 10.0}})
    (tmp_path / "file").write_text("a file where a folder should be")

    def fly(telemetry, tlog=None):
        sim = LockstepSim(scen, telemetry=telemetry)
        if tlog is not None:
            tlog.clock = sim.clock
            for link in sim.module_links:
                tlog.attach(link.conn)
        trace = []
        for k in range(int(scen.duration_s / sim.dt_s)):
            sim.step()
            if k % 50 == 0:
                tr = sim.plant.truth()
                trace.append(np.concatenate([tr.p_w[4], tr.R_w[4].ravel()]))
        counters = dict(sim.controller.counters)
        sim.close()
        return np.array(trace), counters

    base, c0 = fly(None)
    tlog = TlogWriter("/dev/full", SimClock(), buffer_bytes=512)
    sink = RerunSink(tmp_path / "file" / "flight.rrd")
    tel = ControllerTelemetry(sink, tlog=tlog)
    failing, c1 = fly(tel, tlog)
    stats = tel.close()
    assert stats["sink"]["errors"] >= 1 and stats["tlog"]["errors"] >= 1          # they did fail…
    assert c1["telemetry_errors"] == 0 and stats["errors"] == 0                    # …quietly
    assert c1["ticks"] == c0["ticks"] > 250
    assert np.array_equal(base, failing)                                            # and the flight is the same
    assert base[-1][2] > 0.05                                                       # it had taken off
