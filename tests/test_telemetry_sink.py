"""RerunSink (famdq_link/telemetry/rerun_sink.py): every CONTRACT.md entity, read back from a real .rrd;
off the hot path (bounded queue, drops counted); a failing sink never raises."""

import math
import socket
import time

import numpy as np
import pytest

from famdq_link.frames import rot_to_quat, rot_z
from famdq_link.telemetry import entities as E
from famdq_link.telemetry.frame import empty_frame
from famdq_link.telemetry.rerun_sink import RerunSink
from famdq_link.telemetry.sinks import NullSink, open_sink, parse_target, stop_process

N = 200
DT = 0.005


def synthetic_frame(k: int):
    """A 200 Hz tick of a slow yaw turn at 1 m: values known in closed form for the read-back."""
    t = k * DT
    f = empty_frame(t, "takeoff" if k < 50 else "track")
    R = rot_z(0.5 * t)
    p = np.array([0.1 * t, 0.0, 1.0])
    y_b = R[:, 1]
    f.p_w[:] = [p, p - 0.275 * y_b, p + 0.275 * y_b, p]
    f.R_w[:] = R
    f.ref_p_w[:] = [0.0, 0.0, 1.0]
    f.ref_R_we[:] = np.eye(3)                 # errors left NaN: the sink derives p − ref and log(R_refᵀ R_we)
    f.thrust_n[:] = [1.1, 1.2]
    f.thrust_w[:] = [[0.0, 0.0, 1.1], [0.0, 0.0, 1.2]]
    f.joint_rad[:] = [0.01, 0.02, 0.03, 0.04]
    f.servo_rad = 0.02
    f.tau_ff_nm = 0.05
    f.latency_s[:] = [0.005, 0.006]
    f.loss[:] = [0.0, 0.01]
    return f


def read_rows(path, recording_id=None) -> dict:
    """entity path → (rows over the timeline, static rows) from an .rrd read back with rerun.chunk
    (of the recording `recording_id` when the file holds several)."""
    from rerun.chunk import RrdReader
    reader = RrdReader(str(path))
    entry = next((e for e in reader.recordings() if e.recording_id == recording_id), None) if recording_id else None
    store = reader.stream(store=entry).collect()
    rows: dict = {}
    for ch in store.stream().to_chunks():
        r = rows.setdefault(str(ch.entity_path), [0, 0])
        r[1 if ch.is_static else 0] += ch.num_rows
    return rows


def column(path, entity, component):
    """All values of one component of one entity (timeline rows, in time order)."""
    from rerun.chunk import RrdReader
    store = RrdReader(str(path)).stream().collect()
    out = []
    for ch in store.stream().to_chunks():
        if str(ch.entity_path) == entity and not ch.is_static:
            rb = ch.to_record_batch()
            if component in rb.schema.names:
                tcol = rb.column(rb.schema.names.index(next(n for n in rb.schema.names if n.endswith("_time"))))
                t = tcol.to_numpy(zero_copy_only=False).astype("int64").tolist()     # ns
                vals = rb.column(rb.schema.names.index(component)).to_pylist()
                out += list(zip(t, vals))
    out.sort(key=lambda tv: tv[0])
    return [v for _, v in out]


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rrd") / "flight.rrd"
    sink = RerunSink(path, recording_id="test-200")
    for k in range(N):
        sink.log(synthetic_frame(k))
    sink.event(0.0, "info", "phase", "connect → preflight")
    sink.event(0.2, "warning", "failsafe", "mocap stale")
    sink.event(0.3, "error", "refused", "arm refused")
    stats = sink.close()
    return path, stats


def test_every_contract_entity_has_one_row_per_frame(recording):
    path, stats = recording
    assert stats.frames_logged == N and stats.frames_dropped == 0 and stats.errors == 0
    rows = read_rows(path)
    for entity in E.PER_TICK:
        assert rows.get(entity, [0])[0] == N, (entity, rows.get(entity))
    assert rows[E.EVENTS][0] == 3
    assert rows[E.PHASE][0] == 2                              # takeoff, then track
    for static in ("/world/frame/rod", "/world/module1/arms", "/world/module1/rotors", "/world/module2/arms",
                   "/world/module2/rotors", "/world/end_effector/tool", "/world/end_effector/body"):
        assert rows[static][1] == 1, static
    for series in E.SERIES_NAMES:                              # series names, static
        assert rows[series][1] == 1


def test_values_round_trip_units_and_quaternion_order(recording):
    path, _ = recording
    k = 150
    f = synthetic_frame(k)
    quat = column(path, "/world/frame", "Transform3D:quaternion")
    q = rot_to_quat(rot_z(0.5 * f.t_s))                                      # famdq_link.frames, [w, x, y, z]
    assert np.allclose(quat[k], q[[1, 2, 3, 0]], atol=1e-6) or np.allclose(quat[k], -q[[1, 2, 3, 0]], atol=1e-6)
    pos = column(path, E.POSITION_ERROR, "Scalars:scalars")
    assert np.allclose(pos[k], [0.1 * f.t_s, 0.0, 0.0], atol=1e-9)           # estimate − reference
    att = column(path, E.ATTITUDE_ERROR, "Scalars:scalars")
    assert np.allclose(att[k], [0.0, 0.0, np.degrees(0.5 * f.t_s)], atol=1e-6)   # log(R_refᵀ R_we), deg
    trans = column(path, "/world/module2", "Transform3D:translation")
    assert np.allclose(trans[k], f.p_w[2], atol=1e-6)
    lat = column(path, E.LATENCY, "Scalars:scalars")
    assert np.allclose(lat[k], [5.0, 6.0])                                 # ms on screen
    joints = column(path, E.JOINT_ANGLES, "Scalars:scalars")
    assert np.allclose(joints[k], np.degrees([0.01, 0.02, 0.03, 0.04]))
    arrows = column(path, E.THRUST_ARROWS[1], "Arrows3D:vectors")
    assert np.allclose(arrows[k], [[0.0, 0.0, 0.12]], atol=1e-6)            # 1.2 N at 0.1 m/N
    texts = column(path, E.EVENTS, "TextLog:text")
    levels = column(path, E.EVENTS, "TextLog:level")
    assert texts[1] == ["[failsafe] mocap stale"] and levels[1] == ["WARN"] and levels[2] == ["ERROR"]


def test_blueprint_is_in_the_recording(recording):
    from rerun.chunk import RrdReader
    path, _ = recording
    reader = RrdReader(str(path))
    assert [e.application_id for e in reader.blueprints()] == ["famdq"], "no default blueprint in the file"
    assert [e.recording_id for e in reader.recordings()] == ["test-200"]


def test_unknown_values_are_left_out_not_drawn_at_the_origin(tmp_path):
    path = tmp_path / "nan.rrd"
    sink = RerunSink(path, threaded=False)
    for k in range(10):
        f = synthetic_frame(k)
        if k < 4:                       # before the first estimate: no poses, no reference, no errors
            g = empty_frame(f.t_s, "connect")
            g.latency_s[:] = [0.004, math.nan]
            f = g
        sink.log(f)
    sink.close()
    rows = read_rows(path)
    assert rows["/world/frame"][0] == 6 and rows[E.REFERENCE][0] == 6 and rows[E.POSITION_ERROR][0] == 6
    assert rows[E.LATENCY][0] == 10          # partly known rows stay (NaN is a gap in that series)


def test_log_never_blocks_a_full_queue_drops_and_counts(tmp_path):
    sink = RerunSink(tmp_path / "q.rrd", queue_size=16, batch_period_s=30.0)   # the writer sleeps: queue fills
    try:
        f = synthetic_frame(0)
        t0 = time.perf_counter()
        for _ in range(1000):
            sink.log(f)
        per_call_s = (time.perf_counter() - t0) / 1000
        assert sink.stats.frames_dropped == 1000 - 16
        assert per_call_s < 2e-4, per_call_s          # an append, not a write (≈1 µs unloaded)
    finally:
        stats = sink.close()
    assert stats.frames_logged == 16


def test_unwritable_path_counts_one_error_and_carries_on(tmp_path, caplog):
    (tmp_path / "file").write_text("a file, not a folder")
    sink = RerunSink(tmp_path / "file" / "flight.rrd", threaded=False)
    for k in range(20):
        sink.log(synthetic_frame(k))                  # never raises
    sink.event(0.0, "info", "phase", "x")
    stats = sink.close()
    assert stats.errors >= 1
    assert sum("Rerun sink" in r.message for r in caplog.records) == 1     # one warning, then counts


def test_viewer_gone_never_raises_and_close_is_bounded(tmp_path):
    # In a child process: rerun's gRPC client for the unreachable viewer lives on after close() and can
    # abort() in interpreter teardown — that must not take the test runner's process down with it.
    import json
    import subprocess
    import sys
    with socket.socket() as s:                        # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    script = f"""
import json, sys, time
sys.path.insert(0, {str(__import__("pathlib").Path(__file__).parent)!r})
from test_telemetry_sink import N, synthetic_frame
from famdq_link.telemetry.rerun_sink import RerunSink
sink = RerunSink("connect rerun+http://127.0.0.1:{port}/proxy", batch_period_s=0.02, close_timeout_s=0.5)
for k in range(N):
    sink.log(synthetic_frame(k))
time.sleep(0.1)
t0 = time.monotonic()
stats = sink.close()
print(json.dumps({{"close_s": time.monotonic() - t0, "logged": stats.frames_logged,
                  "dropped": stats.frames_dropped, "errors": stats.errors}}), flush=True)
import os
os._exit(0)   # skip interpreter teardown: rerun's gRPC thread for the dead viewer may abort() in it
"""
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60,
                       env=dict(__import__("os").environ, HOME=str(tmp_path)))
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["close_s"] < 10.0
    assert out["logged"] + out["dropped"] == N
    assert out["errors"] >= 1                         # the failed flush is counted


def test_dead_viewer_exit_waits_for_reruns_shutdown_instead_of_aborting(tmp_path):
    """`famdq fly --rerun connect` to a viewer that has died: close() returns in close_timeout_s while rerun's
    gRPC client still tries for 5 s; a thread of ours returning from that native call after interpreter
    finalisation began aborted the process (SIGABRT in 2 of 12 runs, 3 at a time). The sink tracks such
    threads and joins them at exit: children exit normally (no os._exit), 3 at once to load the machine."""
    import json
    import subprocess
    import sys
    with socket.socket() as s:                        # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    script = f"""
import json, sys, threading, time
sys.path.insert(0, {str(__import__("pathlib").Path(__file__).parent)!r})
from test_telemetry_sink import synthetic_frame
from famdq_link.telemetry import rerun_sink as RS
sink = RS.RerunSink("connect rerun+http://127.0.0.1:{port}/proxy", batch_period_s=0.02, close_timeout_s=0.5)
for k in range(50):
    sink.log(synthetic_frame(k))
time.sleep(float(sys.argv[1]))
sink.close()
pending_after_close = sum(t.is_alive() for t in RS._pending)
t0 = time.monotonic()
done = RS.wait_for_network_shutdown()
print(json.dumps({{"pending_after_close": pending_after_close, "done": done, "wait_s": time.monotonic() - t0,
                  "rerun_threads": [t.name for t in threading.enumerate() if t.name.startswith("famdq-rerun")]}}),
      flush=True)
"""
    env = dict(__import__("os").environ, HOME=str(tmp_path))
    procs = [subprocess.Popen([sys.executable, "-c", script, str(delay)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env) for delay in (0.0, 0.5, 1.0)]
    try:
        results = [p.communicate(timeout=60) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate(timeout=10)
    for p, (out, err) in zip(procs, results):
        assert p.returncode == 0, err[-2000:]
        r = json.loads(out.strip().splitlines()[-1])
        assert r["pending_after_close"] >= 1          # close() returned with rerun's disconnect still running …
        assert r["done"] and r["rerun_threads"] == []  # … joined before exit (bounded: rerun gives up after 5 s)
        assert r["wait_s"] < 8.0


def test_two_sinks_coexist(tmp_path):
    a = RerunSink(tmp_path / "a.rrd", recording_id="a", threaded=False)
    b = RerunSink("memory", recording_id="b", threaded=False)
    for k in range(30):
        a.log(synthetic_frame(k))
    for k in range(7):
        b.log(synthetic_frame(k))
    a.close()
    b.close()
    (tmp_path / "b.rrd").write_bytes(b.memory.drain_as_bytes())
    assert read_rows(tmp_path / "a.rrd")["/world/frame"][0] == 30
    assert read_rows(tmp_path / "b.rrd")["/world/frame"][0] == 7


@pytest.mark.parametrize("spec, kind", [
    ("out/flight.rrd", "file"), ("spawn", "spawn"), ("memory", "memory"), ("none", "none"),
    ("connect", "connect"), ("connect rerun+http://127.0.0.1:9877/proxy", "connect"),
    ("rerun+http://127.0.0.1:9877/proxy", "connect"), ("serve", "serve"), ("serve:127.0.0.1:9000:9001", "serve"),
])
def test_target_forms(spec, kind):
    t = parse_target(spec)
    assert t.kind == kind
    if kind == "serve":
        assert t.host == "127.0.0.1"                 # bound to loopback unless told otherwise


@pytest.mark.parametrize("spec, words", [
    ("flight.txt", "flight.txt"), ("connect http://x", r"rerun\+http"), ("serve:127.0.0.1:http", "'http'"),
    ("serve:127.0.0.1:70000", "70000"), ("", "empty"),
])
def test_bad_targets_name_what_is_wrong(spec, words):
    with pytest.raises(ValueError, match=words):
        parse_target(spec)


def test_open_sink_none_is_a_counting_null_sink():
    s = open_sink("none")
    assert isinstance(s, NullSink)
    s.log(synthetic_frame(0))
    s.event(0.0, "info", "x", "y")
    assert s.close().frames_logged == 1


def read_listening(port: int) -> set[str]:
    """Local addresses (hex, /proc/net/tcp) listening on a TCP port."""
    out = set()
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = open(name).read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.rsplit(":", 1)
            if int(p, 16) == port and state == "0A":
                out.add(addr)
    return out


def test_served_web_viewer_binds_loopback_and_its_death_is_survived(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))         # the rerun binary writes under HOME
    sink = RerunSink("serve", batch_period_s=0.02, close_timeout_s=1.0)
    try:
        deadline = time.monotonic() + 20.0
        while sink.serve is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert sink.serve is not None, sink.stats
        assert read_listening(sink.serve.port) == {"0100007F"}       # 127.0.0.1 only, not the wildcard address
        assert read_listening(sink.serve.web_port) == {"0100007F"}
        for k in range(100):
            sink.log(synthetic_frame(k))
        time.sleep(0.2)
        stop_process(sink.serve.proc)                  # the viewer goes away mid-flight
        t0 = time.perf_counter()
        for k in range(100, N):
            sink.log(synthetic_frame(k))
        assert time.perf_counter() - t0 < 0.5
    finally:
        t0 = time.monotonic()
        stats = sink.close()
    assert time.monotonic() - t0 < 10.0
    assert stats.frames_logged + stats.frames_dropped == N
    assert not read_listening(sink.serve.port) and not read_listening(sink.serve.web_port)   # nothing left behind


@pytest.mark.filterwarnings("ignore:RRD")          # a saved stream has no footer; it holds two recordings
def test_connect_reaches_a_running_viewer_and_replay_sends_a_recording(tmp_path, monkeypatch, recording):
    """The 'viewer' is the bundled rerun binary as a gRPC proxy saving what it receives (--save)."""
    import subprocess
    from rerun.chunk import RrdReader

    from famdq_link.cli import main
    from famdq_link.telemetry.sinks import free_port, rerun_binary, stop_process
    monkeypatch.setenv("HOME", str(tmp_path))
    saved = tmp_path / "received.rrd"
    port = free_port()
    proc = subprocess.Popen([rerun_binary(), "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port),
                             "--save", str(saved)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 20.0
        while not read_listening(port) and time.monotonic() < deadline:
            time.sleep(0.1)
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        sink = RerunSink(f"connect {url}", recording_id="live-42")
        for k in range(50):
            sink.log(synthetic_frame(k))
        assert sink.close().errors == 0
        assert main(["replay", str(recording[0]), "--connect", url]) == 0       # the 200-frame file
        time.sleep(0.5)
    finally:
        stop_process(proc)                              # SIGTERM: the proxy closes its --save file
    assert not read_listening(port)
    ids = {e.recording_id for e in RrdReader(str(saved)).recordings()}   # (a stream has no footer: a warning)
    assert ids == {"live-42", "test-200"}
    assert read_rows(saved, "live-42")["/world/frame"][0] == 50
    assert read_rows(saved, "test-200")["/world/frame"][0] == N


def test_garbage_items_and_infinite_values_are_refused_not_fatal(tmp_path):
    path = tmp_path / "junk.rrd"
    sink = RerunSink(path, threaded=False)
    good = synthetic_frame(0)
    good.latency_s[:] = [float("inf"), 0.004]               # e.g. a dead link's age: not a number to plot
    sink.log(good)
    sink.log(object())                                       # neither a frame nor a capture
    sink.log(synthetic_frame(1))
    stats = sink.close()
    assert stats.frames_logged == 2 and stats.frames_dropped == 1 and stats.errors == 1
    lat = column(path, E.LATENCY, "Scalars:scalars")
    assert math.isnan(lat[0][0]) and lat[0][1] == pytest.approx(4.0)
