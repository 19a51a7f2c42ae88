"""Benchmarks: the central controller's MAVLink output for both modules, per tick (issue 4), and the codec.

Owner: H7a, S2-A. Registered in `famdq bench` as "link_setpoints", "tick_and_send" and "link_decode" (famdq_tools.bench
registry, through bench.PLUGIN_MODULES).

What one timed sample is: `ModuleLink.send_setpoint` for module-1 and module-2 (each SET_ATTITUDE_TARGET +
FAMDQ_MODULE_FF: frame conversion, quaternion, encoding, UDP write to a loopback socket) — the link's
share of the controller tick. Also `poll()` of an idle link (one non-blocking recvfrom + timers).
Wall and CPU median / p99 (this thread's CPU time: on a shared machine the wall p99 measures the
neighbours as much as the code).

    python -m famdq_tools.link_bench
"""

from __future__ import annotations

import gc
import math
import socket
import time

from famdq_tools.bench import _timing_figures, benchmark


def _udp_links(clock):
    """Two ModuleLinks (system ids 1, 2) writing to loopback sinks nobody answers from: (sinks, links)."""
    from famdq_link.link import ModuleLink
    sinks, links = [], []
    for sysid in (1, 2):
        sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sink.bind(("127.0.0.1", 0))
        sink.setblocking(False)
        sinks.append(sink)
        links.append(ModuleLink(f"udpout:127.0.0.1:{sink.getsockname()[1]}", target_system=sysid,
                                clock=clock, name=f"module{sysid}"))
    return sinks, links


def _close(links, sinks) -> None:
    """Close what _udp_links opened."""
    for link in links:
        link.close()
    for sink in sinks:
        sink.close()


def _drain(sinks) -> None:
    """Empty the sinks (so the socket buffers never fill during a long run)."""
    for sink in sinks:
        try:
            while sink.recv(4096):
                pass
        except BlockingIOError:
            pass


def bench_link_setpoints(ticks: int = 5000, warmup: int = 500) -> dict:
    import numpy as np

    from famdq_link import frames
    from famdq_link.clock import WallClock
    from famdq_link.link import ModuleLink
    from famdq_link.state import ModuleSetpoint

    clock = WallClock()
    sinks, links = _udp_links(clock)
    try:
        rng = np.random.default_rng(0)
        setpoints = []
        for _ in range(64):
            R = frames.rot_z(rng.uniform(-3, 3)) @ frames.rot_y(rng.uniform(-1, 1)) @ frames.rot_x(rng.uniform(-1, 1))
            setpoints.append(ModuleSetpoint(R_wi_d=R, thrust_n=2.0, thrust_norm=float(rng.uniform(0.2, 0.6)),
                                            omega_d_i=rng.normal(0.0, 0.3, 3), tau_ff_nm=float(rng.normal(0, 0.05)),
                                            z_c_w=R[:, 2].copy()))

        for k in range(warmup):
            links[0].send_setpoint(setpoints[k % 64])
            links[1].send_setpoint(setpoints[(k + 7) % 64])
        _drain(sinks)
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
                _drain(sinks)
        figs = _timing_figures(times, cpu)
        polls = []
        for _ in range(2000):
            t0 = wall()
            links[0].poll()
            polls.append(wall() - t0)
        polls.sort()
        figs["poll_idle_median_us"] = (polls[len(polls) // 2] / 1000.0, "µs")
        figs["poll_idle_p99_us"] = (polls[int(0.99 * len(polls))] / 1000.0, "µs")
        null_links = [ModuleLink(_NullTransport(), target_system=sysid, clock=clock, name=f"null{sysid}")
                      for sysid in (1, 2)]
        links.extend(null_links)
        null_cpu = []
        for k in range(ticks):
            a, b = setpoints[k % 64], setpoints[(k + 7) % 64]
            c0 = cpu_clock()
            null_links[0].send_setpoint(a)
            null_links[1].send_setpoint(b)
            null_cpu.append(cpu_clock() - c0)
        null_cpu.sort()
        figs["null_cpu_median_us"] = (null_cpu[len(null_cpu) // 2] / 1000.0, "µs")
        figs["null_cpu_p99_us"] = (null_cpu[int(0.99 * len(null_cpu))] / 1000.0, "µs")
        return figs
    finally:
        _close(links, sinks)


@benchmark("tick_and_send")
def bench_tick_and_send(ticks: int = 5000, warmup: int = 500) -> dict:
    """Issue 4's figure: one controller tick *including* the MAVLink encoding for both modules, in one timed
    region — GlobalController.update on a pose sample (the controller_tick samples), then
    ModuleLink.send_setpoint for module-1 and module-2 over UDP to loopback sinks. Target p99 ≤ 250 µs."""
    from famdq_link.clock import WallClock
    from famdq_link.control import GlobalController
    from famdq_link.gains import load_gains
    from famdq_link.vehicle import load_vehicle
    from famdq_tools.bench import _pose_samples

    ctrl = GlobalController(load_vehicle(), load_gains())
    samples = _pose_samples(1000)
    clock = WallClock()
    sinks, links = _udp_links(clock)
    try:
        def tick(k):
            s, r = samples[k % len(samples)]
            cmd = ctrl.update(s, r, 0.005)
            links[0].send_setpoint(cmd.modules[0])
            links[1].send_setpoint(cmd.modules[1])

        for k in range(warmup):
            tick(k)
        _drain(sinks)
        gc.collect()
        wall, cpu_clock = time.perf_counter_ns, time.thread_time_ns
        times, cpu = [], []
        for k in range(ticks):
            c0 = cpu_clock()
            t0 = wall()
            tick(k)
            t1 = wall()
            cpu.append(cpu_clock() - c0)
            times.append(t1 - t0)
            if k % 64 == 0:
                _drain(sinks)
        sent = sum(link.stats.counters.get("send_error", 0) for link in links)
        figs = _timing_figures(times, cpu)
        figs["send_errors"] = (float(sent), "")
        figs["target_p99_us"] = (250.0, "µs")
        return figs
    finally:
        _close(links, sinks)


class _NullTransport:
    """A byte transport that drops what is written and never delivers anything."""
    name = "null"

    def write(self, data) -> int:
        return len(data)

    def read(self, n=None) -> bytes:
        return b""

    def close(self) -> None:
        pass


class _Capture:
    """A MAVLink object's `file`: keeps every frame written."""

    def __init__(self):
        self.frames: list[bytes] = []

    def write(self, data) -> int:
        self.frames.append(bytes(data))
        return len(data)


class _Batches(_NullTransport):
    """Delivers `pending` once (a tick's frames); the benchmark re-arms it for the next batch."""
    name = "batches"

    def __init__(self):
        self.pending = b""

    def read(self, n=None) -> bytes:
        out, self.pending = self.pending, b""
        return out


def _setpoint_stream(mav, n: int) -> None:
    """n × (SET_ATTITUDE_TARGET + FAMDQ_MODULE_FF) with varying values through `mav`'s *_send."""
    for k in range(n):
        a = 0.001 * k
        mav.set_attitude_target_send(k, 1, 1, 0, (math.cos(a), 0.0, 0.0, math.sin(a)), 0.1 * a, -0.2, 0.3, 0.4 + 0.1 * math.sin(a))
        mav.famdq_module_ff_send(k, 1, 1, 0.02 * math.cos(a), (0.0, 1.0, 0.0), (0.0, 0.0, -1.0))


def bench_link_decode(batches: int = 4000, frames_per_batch: int = 4, encode_pairs: int = 20000) -> dict:
    """Decode: `batches` reads of one tick's chunk (frames_per_batch frames, both types) drained with
    recv_msg until None; the reference runs pymavlink's parse_char + mavfile.post_message on the same
    chunks. Encode: encode_pairs × the two frames into a null transport. CPU time of this process."""
    import os
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    from famdq_link.mavlink import open_connection
    from famdq_link.mavlink.signing import FamdqMAVLink
    from famdq_link.mavlink.transport import TransportMavfile

    if frames_per_batch < 2 or frames_per_batch % 2:
        raise ValueError("link_decode: frames_per_batch must be even (pairs of SET_ATTITUDE_TARGET + FAMDQ_MODULE_FF)")
    capture = _Capture()
    _setpoint_stream(FamdqMAVLink(capture, 245, 191), frames_per_batch // 2)
    chunk = b"".join(capture.frames)

    class _Stock(TransportMavfile):
        post_message = mavutil.mavfile.post_message

        def recv_msg(self):                 # pymavlink's own parser, as mavudp.recv_msg does it
            self.pre_message()
            msg = self.mav.parse_char(self.recv())
            if msg is not None:
                self.post_message(msg)
            return msg

    def drain(conn) -> tuple[float, int]:
        n = 0
        gc.collect()
        c0 = time.process_time()
        for _ in range(batches):
            conn.transport.pending = chunk
            while conn.recv_msg() is not None:
                n += 1
        return time.process_time() - c0, n

    figs = {}
    for label, cls in (("fast", TransportMavfile), ("pymavlink", _Stock)):
        conn = cls(_Batches(), source_system=1)
        conn.mav = FamdqMAVLink(conn, 1, 1)
        cpu_s, n = drain(conn)
        if n != batches * frames_per_batch or conn.mav.total_receive_errors:
            raise RuntimeError(f"link_decode: {label} decoded {n} frames, expected {batches * frames_per_batch}")
        figs[f"decode_{label}_frames_per_s"] = (n / cpu_s, "1/s")
        figs[f"decode_{label}_us_per_frame"] = (cpu_s / n * 1e6, "µs")
    for label, fast in (("fast", True), ("pymavlink", False)):
        conn = open_connection(_NullTransport(), source_system=245, source_component=191)
        if not fast:
            conn.mav = FamdqMAVLink(conn, 245, 191)
        gc.collect()
        c0 = time.process_time()
        _setpoint_stream(conn.mav, encode_pairs)
        cpu_s = time.process_time() - c0
        figs[f"encode_{label}_us_per_frame"] = (cpu_s / (2 * encode_pairs) * 1e6, "µs")
    return figs


@benchmark("link_setpoints")
def _bench() -> dict:
    return bench_link_setpoints()


@benchmark("link_decode")
def _bench_decode() -> dict:
    return bench_link_decode()


if __name__ == "__main__":
    from famdq_tools.bench import format_table
    print(format_table({"link_setpoints": bench_link_setpoints(), "link_decode": bench_link_decode()}))
