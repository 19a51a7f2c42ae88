"""Benchmark: one tick of the emulated PX4 module FC (issue 3) — `service()` + `control_step()`.

Owner: H3. Registers "module_fc_tick" in the `famdq bench` registry when imported
(famdq_tools.bench BENCHMARKS); also runnable alone: `python -m famdq_tools.fc_bench`.

One timed sample = `ModuleFC.service()` (MAVLink in/out over an in-memory link, default telemetry
streams) + `control_step()` (IMU estimate with noise, geometric attitude control, mixer, thrust curve)
for an armed module in OFFBOARD, while a ground peer sends SET_ATTITUDE_TARGET + FAMDQ_MODULE_FF at
100 Hz (every 2.5 ticks at 250 Hz, as the central controller does). Time is a SimClock advanced 4 ms
per tick, so the work per tick is exactly what lock-step runs pay. Wall and this thread's CPU time
(on a shared machine the wall p99 measures the neighbours as much as the code). Target: each FC tick
well under 100 µs (lock-step plant + 2 FCs at ≥ 50× real time).
"""

from __future__ import annotations

import gc
import tempfile
import time

from famdq_tools.bench import _timing_figures, benchmark


@benchmark("module_fc_tick")
def bench_module_fc_tick(ticks: int = 5000, warmup: int = 500) -> dict:
    import numpy as np

    from famdq_link.frames import rot_x
    from famdq_link.vehicle import load_vehicle
    from famdq_sitl.fc_runner import LockstepRig

    with tempfile.TemporaryDirectory(prefix="famdq-fc-bench-") as state:
        rig = LockstepRig(load_vehicle(), 1, state_dir=state, imu_noise=True)
        try:
            rig.step(0.5, setpoint=lambda: rig.setpoint(rot_x(0.1), thrust=0.05), every=5)
            rig.setpoint(thrust=0.05)
            rig.command(176, 1, 6, 0)
            rig.setpoint(thrust=0.05)
            rig.command(400, 1)
            if not rig.fc.armed or rig.fc.mode_name != "OFFBOARD":
                raise RuntimeError(f"bench set-up failed: armed={rig.fc.armed} mode={rig.fc.mode_name}")
            fc, clock, mav = rig.fc, rig.clock, rig.gcs.mav
            R, w = rot_x(0.05), np.array([0.1, 0.0, 0.0])
            times, cpu = [], []
            for k in range(warmup + ticks):
                if k % 5 in (0, 2):                                  # 100 Hz of 250 Hz ticks
                    rig.setpoint(rot_x(0.1), thrust=0.5)
                    mav.famdq_module_ff_send(0, 1, 1, 0.01, [1.0, 0.0, 0.0], [0.0, 0.0, -1.0])
                if k == warmup:
                    gc.collect()
                c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
                fc.service()
                fc.control_step(R, w, 0.004)
                t1, c1 = time.perf_counter_ns(), time.thread_time_ns()
                if k >= warmup:
                    times.append(t1 - t0)
                    cpu.append(c1 - c0)
                clock.advance(0.004)
                rig.raw.read(None)                                   # the ground side's bytes: discarded
            figs = _timing_figures(times, cpu)
            figs["target_us"] = (100.0, "µs")
            return figs
        finally:
            rig.close()


if __name__ == "__main__":
    for name, (value, unit) in bench_module_fc_tick().items():
        print(f"{name:16s} {value:10.1f} {unit}")
