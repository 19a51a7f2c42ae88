"""Benchmark: the central controller's MAVLink output for both modules, per tick (issue 4).

Owner: H7a. Registered in `famdq bench` as "link_setpoints" (famdq_tools.bench registry; imported by
famdq_link.fly's register(), so the entry exists whenever the CLI is built).

What one timed sample is: `ModuleLink.send_setpoint` for module-1 and module-2 (each SET_ATTITUDE_TARGET +
FAMDQ_MODULE_FF: frame conversion, quaternion, encoding, UDP write to a loopback socket) — the link's
share of the controller tick. Also `poll()` of an idle link (one non-blocking recvfrom + timers).
Wall and CPU median / p99 (this thread's CPU time: on a shared machine the wall p99 measures the
neighbours as much as the code).

    python -m famdq_tools.link_bench
"""

from __future__ import annotations

import gc
import socket
import time

from famdq_tools.bench import _timing_figures, benchmark


def bench_link_setpoints(ticks: int = 5000, warmup: int = 500) -> dict:
    import numpy as np

    from famdq_link import frames
    from famdq_link.clock import WallClock
    from famdq_link.link import ModuleLink
    from famdq_link.state import ModuleSetpoint

    clock = WallClock()
    sinks, links = [], []
    try:
        for sysid in (1, 2):
            sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sink.bind(("127.0.0.1", 0))
            sink.setblocking(False)
            sinks.append(sink)
            links.append(ModuleLink(f"udpout:127.0.0.1:{sink.getsockname()[1]}", target_system=sysid,
                                    clock=clock, name=f"module{sysid}"))
        rng = np.random.default_rng(0)
        setpoints = []
        for _ in range(64):
            R = frames.rot_z(rng.uniform(-3, 3)) @ frames.rot_y(rng.uniform(-1, 1)) @ frames.rot_x(rng.uniform(-1, 1))
            setpoints.append(ModuleSetpoint(R_wi_d=R, thrust_n=2.0, thrust_norm=float(rng.uniform(0.2, 0.6)),
                                            omega_d_i=rng.normal(0.0, 0.3, 3), tau_ff_nm=float(rng.normal(0, 0.05)),
                                            z_c_w=R[:, 2].copy()))

        def drain():
            for sink in sinks:
                try:
                    while sink.recv(4096):
                        pass
                except BlockingIOError:
                    pass

        for k in range(warmup):
            links[0].send_setpoint(setpoints[k % 64])
            links[1].send_setpoint(setpoints[(k + 7) % 64])
        drain()
        gc.collect()
        wall, cpu_clock = time.perf_counter_ns, time.thread_time_ns
        times, cpu = [], []
        for k in range(ticks):
            a, b = setpoints[k % 64], setpoints[(k + 7) % 64]
            c0 = cpu_clock()
            t0 = wall()
            links[0].send_setpoint(a)
            links[1].send_setpoint(b)
            t1 = wall()
            cpu.append(cpu_clock() - c0)
            times.append(t1 - t0)
            if k % 64 == 0:
                drain()
        figs = _timing_figures(times, cpu)
        polls = []
        for _ in range(2000):
            t0 = wall()
            links[0].poll()
            polls.append(wall() - t0)
        polls.sort()
        figs["poll_idle_median_us"] = (polls[len(polls) // 2] / 1000.0, "µs")
        figs["poll_idle_p99_us"] = (polls[int(0.99 * len(polls))] / 1000.0, "µs")
        return figs
    finally:
        for link in links:
            link.close()
        for sink in sinks:
            sink.close()


@benchmark("link_setpoints")
def _bench() -> dict:
    return bench_link_setpoints()


if __name__ == "__main__":
    from famdq_tools.bench import format_table
    print(format_table({"link_setpoints": bench_link_setpoints()}))
