"""Benchmark: what telemetry costs the central controller at 200 Hz (issue 6). Owner: H8.

Registered in `famdq bench` as "telemetry_200hz" (famdq_tools.bench registry; imported by the
`famdq replay` register(), so the entry exists whenever the CLI is built).

One run = two paced loops of `seconds` each at 200 Hz on the wall clock (sleeping to each deadline, as the
real-time controller does), over the same pose samples as `controller_tick`:
  baseline   a synthetic controller tick: GlobalController.update;
  telemetry  the same tick + capture (ControllerTelemetry's default) + RerunSink.log (a .rrd in a temp folder, the batching
             thread running) + TlogWriter.write of the tick's 4 MAVLink messages (2 × SET_ATTITUDE_TARGET and
             FAMDQ_MODULE_FF, pre-encoded, as the link's send callback hands them over).
Figures: telemetry CPU as a share of one core = (process CPU with − process CPU without) / wall time — every
thread of the process counts, rerun's own included (target ≤ 5 %); the tick's wall p99 with and without, and
its increase (target ≤ 10 %), also as the tick thread's CPU time (what the code costs when neighbours do not
take the core); the per-tick cost of frame building + log + tlog on the tick's thread.
GlobalController.update alone is the smallest tick there is; "telemetry_lockstep_tick" measures against the
whole CentralController.step (links, estimator, supervisor, controller) of a lock-step hover, with the
recording and the .tlog on and off.
"""

from __future__ import annotations

import gc
import math
import os
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

from famdq_tools.bench import _percentile, _pose_samples, benchmark

RATE_HZ = 200.0


def _fake_controller(vehicle, state, ref, cmd, t_s):
    """What frame_from_controller reads of a CentralController, from one synthetic tick."""
    link = SimpleNamespace(stats=SimpleNamespace(rtt_mean_s=0.02, loss_fraction=0.001))
    return SimpleNamespace(clock=SimpleNamespace(now_s=lambda: t_s), vehicle=vehicle, last_state=state,
                           last_output=SimpleNamespace(reference=ref), last_command=cmd, links=(link, link),
                           phase="track")


def _messages():
    os.environ["MAVLINK20"] = "1"
    from famdq_link.mavlink import FamdqMAVLink
    mav = FamdqMAVLink(None, srcSystem=245, srcComponent=191)
    out = []
    for target in (1, 2):
        m = mav.set_attitude_target_encode(1000, target, 1, 0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.3)
        m.pack(mav)
        f = mav.famdq_module_ff_encode(1000, target, 1, 0.01, [0.0, 1.0, 0.0], [0.0, 0.0, -1.0])
        f.pack(mav)
        out += [m, f]
    return out


def _loop(ctrl, vehicle, samples, seconds, sink=None, tlog=None):
    from famdq_link.telemetry.frame import capture

    period = 1.0 / RATE_HZ
    n = int(seconds * RATE_HZ)
    msgs = _messages() if tlog is not None else ()
    ticks, tel, cpu = [], [], []
    gc.collect()
    cpu0, wall0 = time.process_time(), time.perf_counter()
    deadline = wall0
    for k in range(n):
        s, r = samples[k % len(samples)]
        c0 = time.thread_time_ns()
        t0 = time.perf_counter_ns()
        cmd = ctrl.update(s, r, period)
        t1 = time.perf_counter_ns()
        if sink is not None:
            sink.log(capture(_fake_controller(vehicle, s, r, cmd, k * period)))   # as ControllerTelemetry does
            for m in msgs:
                tlog.write(m, incoming=False)
        t2 = time.perf_counter_ns()
        cpu.append(time.thread_time_ns() - c0)
        ticks.append(t2 - t0)
        tel.append(t2 - t1)
        deadline += period
        delay = deadline - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    wall = time.perf_counter() - wall0
    return time.process_time() - cpu0, wall, sorted(ticks), sorted(tel), sorted(cpu)


@benchmark("telemetry_200hz")
def bench_telemetry(seconds: float = 4.0, batch_period_s: float = 0.5) -> dict:
    from famdq_link.clock import SimClock
    from famdq_link.control import GlobalController
    from famdq_link.gains import load_gains
    from famdq_link.telemetry.rerun_sink import RerunSink
    from famdq_link.telemetry.tlog import TlogWriter
    from famdq_link.vehicle import load_vehicle

    vehicle = load_vehicle()
    ctrl = GlobalController(vehicle, load_gains())
    samples = _pose_samples(1000)
    for s, r in samples[:500]:                         # warm-up
        ctrl.update(s, r, 1.0 / RATE_HZ)
    cpu_base, wall_base, ticks_base, _, tcpu_base = _loop(ctrl, vehicle, samples, seconds)
    with tempfile.TemporaryDirectory(prefix="famdq-bench-telemetry-") as d:
        sink = RerunSink(Path(d) / "bench.rrd", recording_id="bench", timeline="flight_time", vehicle=vehicle,
                         batch_period_s=batch_period_s)
        tlog = TlogWriter(Path(d) / "bench.tlog", SimClock())
        cpu_tel, wall_tel, ticks_tel, tel, tcpu_tel = _loop(ctrl, vehicle, samples, seconds, sink, tlog)
        t_close = time.perf_counter()
        stats = sink.close()
        tlog.close()
        close_s = time.perf_counter() - t_close
        size = (Path(d) / "bench.rrd").stat().st_size
    p99_base = _percentile(ticks_base, 99.0) / 1e3
    p99_tel = _percentile(ticks_tel, 99.0) / 1e3
    cpu_share = (cpu_tel / wall_tel - cpu_base / wall_base) * 100.0
    return {
        "telemetry_cpu_pct_of_core": (cpu_share, "%"),
        "target_cpu_pct": (5.0, "%"),
        "tick_p99_baseline_us": (p99_base, "µs"),
        "tick_p99_with_telemetry_us": (p99_tel, "µs"),
        "tick_p99_increase_pct": ((p99_tel / p99_base - 1.0) * 100.0, "%"),
        "target_p99_increase_pct": (10.0, "%"),
        "tick_cpu_p99_baseline_us": (_percentile(tcpu_base, 99.0) / 1e3, "µs"),
        "tick_cpu_p99_with_telemetry_us": (_percentile(tcpu_tel, 99.0) / 1e3, "µs"),
        "tick_median_baseline_us": (ticks_base[len(ticks_base) // 2] / 1e3, "µs"),
        "tick_median_with_telemetry_us": (ticks_tel[len(ticks_tel) // 2] / 1e3, "µs"),
        "on_thread_telemetry_median_us": (tel[len(tel) // 2] / 1e3, "µs"),
        "on_thread_telemetry_p99_us": (_percentile(tel, 99.0) / 1e3, "µs"),
        "frames": (float(stats.frames_logged), ""),
        "frames_dropped": (float(stats.frames_dropped), ""),
        "batches": (float(stats.batches), ""),
        "batch_period_s": (batch_period_s, "s"),
        "writer_thread_cpu_pct_of_core": (stats.writer_cpu_s / wall_tel * 100.0, "%"),
        "close_s": (close_s, "s"),
        "rrd_bytes_per_frame": (size / max(1, stats.frames_logged), "B"),
        "rate_hz": (RATE_HZ, "Hz"),
        "seconds_per_loop": (seconds, "s"),
    }


@benchmark("telemetry_lockstep_tick")
def bench_lockstep_tick(sim_s: float = 5.0) -> dict:
    from famdq_sitl.lockstep import LockstepSim
    from famdq_sitl.scenario import scenario_from_dict

    scen = scenario_from_dict({"name": "hover", "seed": 2, "duration_s": sim_s,
                               "window": {"relative_to": "mission", "start_s": 0.5, "end_s": 1.0},
                               "mission": {"kind": "hover", "point_m": [0.0, 0.0, 0.6], "duration_s": 10.0}})

    def run(out_dir):
        sim = LockstepSim(scen, out_dir=out_dir)
        step = sim.controller.step
        wall, cpu = [], []

        def timed():
            c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
            step()
            wall.append(time.perf_counter_ns() - t0)
            cpu.append(time.thread_time_ns() - c0)

        sim.controller.step = timed
        for _ in range(int(sim_s / sim.dt_s)):
            sim.step()
        sim.close()
        return sorted(wall), sorted(cpu)

    with tempfile.TemporaryDirectory(prefix="famdq-bench-lockstep-") as d:
        w0, c0 = run(None)
        w1, c1 = run(d)
    med = lambda v: v[len(v) // 2] / 1e3  # noqa: E731
    p99 = lambda v: _percentile(v, 99.0) / 1e3  # noqa: E731
    return {
        "step_cpu_median_without_us": (med(c0), "µs"), "step_cpu_median_with_us": (med(c1), "µs"),
        "step_cpu_p99_without_us": (p99(c0), "µs"), "step_cpu_p99_with_us": (p99(c1), "µs"),
        "step_cpu_p99_increase_pct": ((p99(c1) / p99(c0) - 1.0) * 100.0, "%"),
        "step_wall_p99_without_us": (p99(w0), "µs"), "step_wall_p99_with_us": (p99(w1), "µs"),
        "ticks": (float(len(c1)), ""),
    }


if __name__ == "__main__":  # python -m famdq_tools.telemetry_bench [BATCH_PERIOD_S]
    import sys
    for name, (value, unit) in bench_telemetry(batch_period_s=float(sys.argv[1]) if len(sys.argv) > 1 else 0.5).items():
        print(f"{name:34s} {value:12.2f} {unit}" if math.isfinite(value) else f"{name:34s} {value} {unit}")
