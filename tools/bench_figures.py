"""Issue 7's benchmark figures for `famdq bench`, each measured side by side in one run so ratios hold.

Owner: H9. Registered in famdq_tools.bench's BENCHMARKS when imported (tools/report.py imports this module,
and famdq_link/commands.py imports tools/report.py, so the entries exist whenever the CLI is built):

  setpoint_path — per round, interleaved over the same pose samples along the paper's circle:
      `GlobalController.update` (the controller tick), the floor of pymavlink-encoding the two modules'
      SET_ATTITUDE_TARGET alone (bytes, no send), `ModuleLink.send_setpoint` of both modules over loopback
      UDP (NED conversion + SET_ATTITUDE_TARGET + FAMDQ_MODULE_FF each), and MAVSDK 4.1's
      `offboard.set_attitude` for the same two setpoints, to the two emulated module FCs of a
      `famdq sitl serve` child process over loopback UDP (MAVSDK needs discovered autopilots).
  lockstep_rtf — real-time factor of the full lock-step loop (plant 1 kHz, both FCs 250 Hz, controller
      100 Hz, MAVLink bytes through emulated links) over 10 s of the bundled circle scenario.
  process_cpu — `famdq sitl serve` and `famdq fly` as two processes over loopback UDP and NatNet with free
      ports for ≈ 10 s; each one's CPU (from /proc/PID/stat) over a steady-state window, split into the main
      thread and the others (/proc/PID/task), the 1-minute load at the start, and fly's --summary-json loop
      figures: rate, tick, mocap-frame-received → setpoints-written median/p99/max and its wait part, whether
      it ticked on the mocap frames (its default against the serve's 240 Hz stream). fly_args / rt_priority
      (Python callers) measure --fixed-rate or SCHED_FIFO runs the same way.
  fly_sitl_pinned — `famdq fly --sitl --cpus N` (N: the last CPU this process may use; the SITL child on the
      others) for ≈ duration_s: fly's own --summary-json figures (mocap → setpoints median/p99/max, its
      wait part, the end-of-tick p99, CPU, rate): the latency with the SITL kept off the tick's CPU.
Telemetry overhead is H8's `telemetry_200hz` and `telemetry_lockstep_tick` (one measurement, not two:
a run-length difference of whole lock-step runs was tried here and is too noisy on a shared machine).
The parameter upload time is H6's `params_upload` (tools/params_bench.py).
"""

from __future__ import annotations

import asyncio
import dataclasses
import gc
import json
import math
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"      # before anything imports pymavlink.mavutil

from famdq_tools.bench import _percentile, _pose_samples, benchmark  # noqa: E402


def _free_udp_port(pair: bool = False) -> int:
    """A free loopback UDP port (pair: the next one is free too, as NatNet's data port needs)."""
    for _ in range(50):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        s.close()
        if not pair:
            return port
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            probe.bind(("127.0.0.1", port + 1))
            return port
        except OSError:
            continue
        finally:
            probe.close()
    raise RuntimeError("no free UDP port pair on 127.0.0.1")


def _stats_us(samples_ns: list[int], prefix: str) -> dict:
    us = sorted(s / 1000.0 for s in samples_ns)
    return {f"{prefix}_median_us": (statistics.median(us), "µs"), f"{prefix}_p99_us": (_percentile(us, 99.0), "µs")}


# ---- setpoint_path -------------------------------------------------------------------------------

def _module_fcs_process(port: int, home: str) -> subprocess.Popen:
    """Both emulated module FCs (sysid 1, 2) in a `famdq sitl serve` child, each sending to udpin `port`.
    In a process of their own so their 250 Hz loop does not take the GIL from what is measured here."""
    cmd = [sys.executable, "-m", "famdq_link.cli", "sitl", "serve", "--module1", f"udpout:127.0.0.1:{port}",
           "--module2", f"udpout:127.0.0.1:{port}", "--mocap-port", "0", "--duration", "300", "--quiet"]
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env=dict(os.environ, HOME=home), cwd=home)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5.0)


@benchmark("setpoint_path")
def bench_setpoint_path(rounds: int = 2000, warmup: int = 200, discover_timeout_s: float = 30.0) -> dict:
    """Controller tick vs encoding floor vs our send vs MAVSDK set_attitude, interleaved per round."""
    import shutil

    from pymavlink.dialects.v20 import common as mavcommon

    from famdq_link import frames
    from famdq_link.clock import WallClock
    from famdq_link.control import GlobalController
    from famdq_link.gains import load_gains
    from famdq_link.link.module_link import ModuleLink
    from famdq_link.vehicle import load_vehicle

    home = tempfile.mkdtemp(prefix="famdq-bench-home-")       # MAVSDK writes ~/.cache/mavsdk
    old_home = os.environ.get("HOME")
    os.environ["HOME"] = home
    port = _free_udp_port()
    fcs_proc = _module_fcs_process(port, home)
    drain = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)      # where our links send (nobody reads)
    drain.bind(("127.0.0.1", 0))
    links = [ModuleLink(f"udpout:127.0.0.1:{drain.getsockname()[1]}", target_system=i, clock=WallClock(),
                        name=f"module{i}") for i in (1, 2)]
    encoder = mavcommon.MAVLink(None, srcSystem=191, srcComponent=191)
    ctrl = GlobalController(load_vehicle(), load_gains())
    samples = _pose_samples(500)
    # Precompute what each path is handed: the commands (so the send paths see real setpoints), the
    # NED quaternions (encoding floor) and MAVSDK's Euler angles.
    cmds = []
    for s, r in samples:
        cmds.append(ctrl.update(s, r, 0.005))
    quats, eulers = [], []
    for c in cmds:
        qs, es = [], []
        for sp in c.modules:
            R_ned = frames.rot_enu_flu_to_ned_frd(sp.R_wi_d)
            qs.append([float(x) for x in frames.rot_to_quat(R_ned)])
            es.append(tuple(math.degrees(a) for a in frames.euler_zyx(R_ned)) + (float(sp.thrust_norm),))
        quats.append(qs)
        eulers.append(es)

    async def measure():
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync
        mav = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            await mav.add_any_connection(f"udpin://127.0.0.1:{port}")
            deadline = time.monotonic() + discover_timeout_s
            systems = {}
            while time.monotonic() < deadline and not {1, 2} <= set(systems):
                for s in await mav.get_systems():
                    if await s.has_autopilot():
                        systems[await s.get_system_id()] = s
                await asyncio.sleep(0.05)
            if not {1, 2} <= set(systems):
                raise RuntimeError(f"MAVSDK did not discover both emulated modules in {discover_timeout_s} s")
            offs = [OffboardAsync(systems[1]), OffboardAsync(systems[2])]
            t_tick, t_enc, t_send, t_sdk = [], [], [], []
            clock = time.perf_counter_ns
            gc.collect()
            for k in range(warmup + rounds):
                j = k % len(samples)
                s, r = samples[j]
                t0 = clock()
                ctrl.update(s, r, 0.005)
                t1 = clock()
                for i in range(2):
                    encoder.set_attitude_target_encode(k, i + 1, 1, 0, quats[j][i], 0.0, 0.0, 0.0,
                                                       eulers[j][i][3]).pack(encoder)
                t2 = clock()
                for i in range(2):
                    links[i].send_setpoint(cmds[j].modules[i])
                t3 = clock()
                for i in range(2):
                    e = eulers[j][i]
                    await offs[i].set_attitude(Attitude(e[0], e[1], e[2], e[3]))
                t4 = clock()
                if k >= warmup:
                    t_tick.append(t1 - t0)
                    t_enc.append(t2 - t1)
                    t_send.append(t3 - t2)
                    t_sdk.append(t4 - t3)
            return t_tick, t_enc, t_send, t_sdk
        finally:
            mav.destroy()

    try:
        t_tick, t_enc, t_send, t_sdk = asyncio.run(asyncio.wait_for(measure(), discover_timeout_s + 120.0))
    finally:
        _stop(fcs_proc)
        for link in links:
            link.close()
        drain.close()
        if old_home is None:
            os.environ.pop("HOME", None)
        else:
            os.environ["HOME"] = old_home
        shutil.rmtree(home, ignore_errors=True)
    figs = {}
    figs.update(_stats_us(t_tick, "controller_tick"))
    figs.update(_stats_us(t_enc, "encode_two_setpoints"))
    figs.update(_stats_us(t_send, "send_two_setpoints_udp"))
    figs.update(_stats_us(t_sdk, "mavsdk_set_attitude_two"))
    med = {n: statistics.median(v) for n, v in (("tick", t_tick), ("enc", t_enc), ("send", t_send), ("sdk", t_sdk))}
    figs["tick_over_encode_floor"] = (med["tick"] / med["enc"], "×")
    figs["mavsdk_over_our_send"] = (med["sdk"] / med["send"], "×")
    figs["rounds"] = (float(len(t_tick)), "")
    return figs


# ---- lockstep_rtf ---------------------------------------------------------------------

def _short_circle(sim_s: float):
    from famdq_sitl.scenario import bundled_scenario, load_scenario
    s = load_scenario(bundled_scenario("circle"))
    window = dataclasses.replace(s.window, relative_to="start", start_s=0.0, end_s=sim_s)
    return dataclasses.replace(s, duration_s=sim_s, window=window)


def _timed_run(scenario, out_dir=None, loop: dict | None = None) -> tuple[float, float, float, int]:
    """(sim_s, wall_s, process CPU s, controller ticks) of one lock-step run, set-up included. With `loop`
    (a dict) also the loop alone: CPU s and simulated s from the first controller tick to the last
    (`loop["cpu_s"]`, `loop["sim_s"]`) — without building the plant, the lazy imports and the summary."""
    from famdq_sitl.lockstep import run_scenario
    marks = []

    def on_tick(s):
        marks.append((time.process_time(), s.plant.t_s))
        if len(marks) > 2:
            del marks[1]                   # keep the first and the latest

    gc.collect()
    c0, w0 = time.process_time(), time.perf_counter()
    metrics, sim = run_scenario(scenario, out_dir=out_dir, on_tick=on_tick if loop is not None else None)
    w1, c1 = time.perf_counter(), time.process_time()
    ticks = int(metrics.extra.get("counters", {}).get("controller", {}).get("ticks", 0))
    if loop is not None and len(marks) == 2:
        loop["cpu_s"], loop["sim_s"] = marks[1][0] - marks[0][0], marks[1][1] - marks[0][1]
    return metrics.sim_time_s, w1 - w0, c1 - c0, ticks


@benchmark("lockstep_rtf")
def bench_lockstep_rtf(sim_s: float = 10.0, repeats: int = 3) -> dict:
    """The whole loop (plant, both FCs, mocap emulation, central controller, every MAVLink frame encoded and
    decoded) on the circle: real-time factors of the whole run (set-up included) and of the loop alone.

    `repeats` runs of the same (seeded, identical) flight; the figures are the run with the median loop CPU, and
    the loop's best and worst beside them: on a shared VM the same code costs up to 2× more from one minute to the
    next, so one run says little (measured: 47 to 110 ms per simulated second within ten minutes)."""
    runs = []
    for _ in range(max(1, int(repeats))):
        loop: dict = {}
        sim, wall, cpu, ticks = _timed_run(_short_circle(sim_s), loop=loop)
        loop_rtf = loop["sim_s"] / loop["cpu_s"] if loop.get("cpu_s", 0.0) > 0.0 else sim / cpu
        runs.append((loop_rtf, sim, wall, cpu, ticks, loop))
    runs.sort(key=lambda r: r[0])
    loop_rtf, sim, wall, cpu, ticks, loop = runs[(len(runs) - 1) // 2]      # the median run (the lower of two)
    figs = {"sim_s": (sim, "s"), "wall_s": (wall, "s"), "real_time_factor": (sim / wall, "×"),
            "cpu_real_time_factor": (sim / cpu, "×"), "cpu_per_controller_tick_us": (cpu / max(1, ticks) * 1e6, "µs"),
            "controller_ticks": (float(ticks), "")}
    if loop.get("cpu_s", 0.0) > 0.0:
        figs["loop_cpu_real_time_factor"] = (loop["sim_s"] / loop["cpu_s"], "×")
        figs["loop_cpu_per_sim_s_ms"] = (loop["cpu_s"] / loop["sim_s"] * 1000.0, "ms")
    figs["loop_cpu_real_time_factor_best"] = (runs[-1][0], "×")
    figs["loop_cpu_real_time_factor_worst"] = (runs[0][0], "×")
    figs["repeats"] = (float(len(runs)), "")
    figs["target_rtf"] = (20.0, "×")
    return figs


# ---- process_cpu ---------------------------------------------------------------------------------

def _proc_cpu_s(pid: int) -> float | None:
    """utime + stime of a live process, s (None once it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _thread_cpu_s(pid: int) -> dict[int, float]:
    """utime + stime of each live thread of a process (tid → s); threads that are gone are left out."""
    out = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        try:
            fields = Path(f"/proc/{pid}/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out[int(tid)] = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return out


def _thread_split(pid: int, before: dict[int, float], after: dict[int, float], span_s: float) -> tuple[float, float]:
    """(main thread, all other threads) CPU fraction over a window: where a process's CPU goes."""
    main = (after.get(pid, 0.0) - before.get(pid, 0.0)) / span_s
    rest = sum(v - before.get(tid, 0.0) for tid, v in after.items() if tid != pid) / span_s
    return main, rest


def _voluntary_switches(pid: int) -> int | None:
    """voluntary_ctxt_switches of a process's main thread (/proc/PID/status): how often it slept."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("voluntary_ctxt_switches:"):
                return int(line.split()[1])
    except (OSError, ValueError):
        pass
    return None


def _load_1min() -> float:
    try:
        return float(Path("/proc/loadavg").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return math.nan


@benchmark("process_cpu")
def bench_process_cpu(duration_s: float = 10.0, settle_s: float = 4.0, fly_args: tuple[str, ...] = (),
                      rt_priority: int | None = None) -> dict:
    """`famdq sitl serve` + `famdq fly` over loopback for ≈ duration_s; CPU of each over the steady part.
    serve runs with its defaults (`--sched batch`: it never preempts fly when it wakes), as a user starts it.

    fly_args: extra `famdq fly` flags (e.g. ("--fixed-rate",); fly's default ticks on each frame of the
    serve's 240 Hz NatNet stream). rt_priority: both processes at SCHED_FIFO (`--rt-priority`). Besides each process's CPU, the split
    between its main thread (the loop) and its other threads (NatNet server / mocap reader / relays),
    the 1-minute load average at the start (a shared machine: read the numbers with it), and fly's
    mocap-frame-received → setpoints-written latency from its --summary-json. fly's outcome line goes
    to stderr when it did not exit 0, except for the expected exit 1 of a landing at --duration."""
    import shutil
    p1, p2, natnet = _free_udp_port(), _free_udp_port(), _free_udp_port(pair=True)
    tmp = tempfile.mkdtemp(prefix="famdq-bench-proc-")
    env = dict(os.environ, HOME=tmp)
    summary = Path(tmp) / "summary.json"
    cli = [sys.executable, "-m", "famdq_link.cli"]
    load0 = _load_1min()
    rt = ["--rt-priority", str(rt_priority)] if rt_priority is not None else []
    serve = subprocess.Popen([*cli, "sitl", "serve", *rt, "--module1", f"udpout:127.0.0.1:{p1}", "--module2",
                              f"udpout:127.0.0.1:{p2}", "--mocap-port", str(natnet), "--duration",
                              str(duration_s + settle_s + 60.0), "--quiet"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=tmp)
    fly = None
    fly_err = open(Path(tmp) / "fly.stderr", "w+b")
    try:
        fly = subprocess.Popen([*cli, "fly", "--module1", f"udpin:127.0.0.1:{p1}", "--module2",
                                f"udpin:127.0.0.1:{p2}", "--mocap", f"natnet:127.0.0.1:{natnet}",
                                "--duration", str(duration_s + settle_s), "--summary-json", str(summary),
                                *rt, *fly_args],
                               stdout=subprocess.DEVNULL, stderr=fly_err, env=env, cwd=tmp)
        time.sleep(settle_s)                           # imports, connect, arm: not the steady state
        a = (time.monotonic(), _proc_cpu_s(serve.pid), _proc_cpu_s(fly.pid))
        ta = (_thread_cpu_s(serve.pid), _thread_cpu_s(fly.pid))
        wa = _voluntary_switches(serve.pid)
        time.sleep(duration_s * 0.8)
        b = (time.monotonic(), _proc_cpu_s(serve.pid), _proc_cpu_s(fly.pid))
        tb = (_thread_cpu_s(serve.pid), _thread_cpu_s(fly.pid))
        wb = _voluntary_switches(serve.pid)
        try:
            fly.wait(timeout=duration_s + 90.0)
        except subprocess.TimeoutExpired:
            fly.kill()
            fly.wait(timeout=10.0)
        data = json.loads(summary.read_text()) if summary.exists() else {}
        if fly.returncode != 0:
            fly_err.seek(0)
            tail = fly_err.read().decode(errors="replace").strip().splitlines()[-1:]
            if not (tail and "--duration reached: landed" in tail[0]):     # that one is the bench's own cut
                print(f"process_cpu: famdq fly exited {fly.returncode}: {tail[0] if tail else '(no output)'}",
                      file=sys.stderr)
    finally:
        for p in (fly, serve):
            if p is not None:
                _stop(p)
        fly_err.close()
        shutil.rmtree(tmp, ignore_errors=True)
    if None in a or None in b:
        raise RuntimeError("a process exited before the measurement window ended")
    span = b[0] - a[0]
    figs = {"window_s": (span, "s"), "load_1min_at_start": (load0, ""),
            "serve_cpu_fraction": ((b[1] - a[1]) / span, "core"),
            "fly_cpu_fraction": ((b[2] - a[2]) / span, "core"), "fly_exit_code": (float(fly.returncode), "")}
    if wa is not None and wb is not None:              # each one a sleep that ended: serve's wake-ups
        figs["serve_wakeups_per_s"] = ((wb - wa) / span, "1/s")
    for name, pid, before, after in (("serve", serve.pid, ta[0], tb[0]), ("fly", fly.pid, ta[1], tb[1])):
        main, rest = _thread_split(pid, before, after, span)
        figs[f"{name}_main_thread_cpu_fraction"] = (main, "core")
        figs[f"{name}_other_threads_cpu_fraction"] = (rest, "core")
    loop = data.get("loop") or {}
    for key, unit in (("rate_hz", "Hz"), ("tick_median_s", "s"), ("tick_p99_s", "s"), ("lateness_p99_s", "s"),
                      ("overruns", ""), ("ticks", "")):
        if isinstance(loop.get(key), (int, float)):
            figs[f"fly_{key}"] = (float(loop[key]), unit)
    if isinstance(data.get("cpu_fraction"), (int, float)) and math.isfinite(data["cpu_fraction"]):
        figs["fly_cpu_fraction_own_report"] = (float(data["cpu_fraction"]), "core")
    m2s = data.get("mocap_to_setpoint") or {}
    for key in ("median", "p99", "p999", "max"):           # the summary's seconds, shown in ms (3 decimals in the table)
        if isinstance(m2s.get(f"{key}_s"), (int, float)):
            figs[f"fly_mocap_to_setpoint_{key}_ms"] = (1000.0 * float(m2s[f"{key}_s"]), "ms")
    for key in ("wait_median", "wait_p99"):
        if isinstance(m2s.get(f"{key}_s"), (int, float)):
            figs[f"fly_mocap_to_setpoint_{key}_ms"] = (1000.0 * float(m2s[f"{key}_s"]), "ms")
    if isinstance(m2s.get("samples"), int):
        figs["fly_mocap_to_setpoint_samples"] = (float(m2s["samples"]), "")
    mode = (data.get("loop_mode") or {}).get("mode")
    if mode in ("mocap", "fixed"):
        figs["fly_ticks_on_mocap"] = (1.0 if mode == "mocap" else 0.0, "")
    return figs


# ---- fly_sitl_pinned -----------------------------------------------------------------------------

@benchmark("fly_sitl_pinned")
def bench_fly_sitl_pinned(duration_s: float = 10.0) -> dict:
    """`famdq fly --sitl --cpus N` for duration_s of flight (the default hover mission; --duration lands at
    the limit, so exit 1 is expected): fly on the last CPU it may use, its SITL child on the others
    (fly_setup.set_cpu_affinity: with both on one CPU the SITL, woken by the setpoints, preempted the
    tick). Figures from fly's --summary-json; the 1-minute load at the start."""
    import shutil
    cpu = sorted(os.sched_getaffinity(0))[-1]
    p1, p2, natnet = _free_udp_port(), _free_udp_port(), _free_udp_port(pair=True)
    tmp = tempfile.mkdtemp(prefix="famdq-bench-pinned-")
    summary = Path(tmp) / "summary.json"
    load0 = _load_1min()
    try:
        proc = subprocess.run([sys.executable, "-m", "famdq_link.cli", "fly", "--sitl", "--cpus", str(cpu),
                               "--module1", f"udpin:127.0.0.1:{p1}", "--module2", f"udpin:127.0.0.1:{p2}",
                               "--mocap", f"natnet:127.0.0.1:{natnet}", "--duration", str(duration_s),
                               "--summary-json", str(summary)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                              env=dict(os.environ, HOME=tmp), cwd=tmp, timeout=duration_s + 120.0)
        data = json.loads(summary.read_text()) if summary.exists() else {}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if not data:
        tail = proc.stderr.strip().splitlines()[-1:]
        raise RuntimeError(f"famdq fly --sitl wrote no summary (exit {proc.returncode}): {tail}")
    figs = {"load_1min_at_start": (load0, ""), "fly_exit_code": (float(proc.returncode), ""),
            "fly_cpu": (float(cpu), ""), "sitl_cpus": (float(len(data.get("sitl_cpus") or [])), "")}
    m2s = data.get("mocap_to_setpoint") or {}
    for key in ("median", "p99", "max", "wait_median", "wait_p99", "tick_end_p99"):
        if isinstance(m2s.get(f"{key}_s"), (int, float)):
            figs[f"fly_mocap_to_setpoint_{key}_ms"] = (1000.0 * float(m2s[f"{key}_s"]), "ms")
    if isinstance(m2s.get("samples"), int):
        figs["fly_mocap_to_setpoint_samples"] = (float(m2s["samples"]), "")
    loop = data.get("loop") or {}
    if isinstance(loop.get("rate_hz"), (int, float)):
        figs["fly_rate_hz"] = (float(loop["rate_hz"]), "Hz")
    if isinstance(data.get("cpu_fraction"), (int, float)) and math.isfinite(data["cpu_fraction"]):
        figs["fly_cpu_fraction_own_report"] = (float(data["cpu_fraction"]), "core")
    figs["target_p99_ms"] = (2.0, "ms")
    return figs
