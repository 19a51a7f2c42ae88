"""Building the `famdq fly` process from flags and the flight config (owner: H7a; used by famdq_link.fly).

Flag parsing and overrides (`apply_flags`, `parse_mocap_spec`; a bad flag raises `FlagError` naming it), the
`famdq sitl serve` command line for --sitl, the links / mocap source / telemetry builders, the child-process
and heartbeat helpers, and the mocap-to-setpoint latency meter. Kept in famdq_link/link/ beside the links
they build, so fly.py stays the loop and its exit codes.
"""

from __future__ import annotations

import ipaddress
import math
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

MOCAP_FORMS = ("natnet:IP[:PORT], vicon:IP[:PORT], qualisys:IP[:PORT], vrpn:HOST[:PORT], "
               "mavlink-odometry:CONN")
_MOCAP_KINDS = {"natnet": "optitrack", "optitrack": "optitrack", "vicon": "vicon", "qualisys": "qualisys",
                "vrpn": "vrpn", "mavlink-odometry": "mavlink-odometry", "mock": "mock"}
DEFAULT_NATNET_PORT = 1510


class FlagError(ValueError):
    """A bad command-line flag: names the flag and the reason (exit 2)."""

    def __init__(self, flag: str, reason: str):
        self.flag, self.reason = flag, reason
        super().__init__(f"{flag}: {reason}")


@dataclass(frozen=True)
class MocapSpec:
    kind: str        # a FlightConfig mocap.kind
    address: str     # IP literal, host or connection string
    port: int        # command port (0 = the backend's default / not applicable)


# What each system streams when left at its factory setting (Motive: y up; Vicon Tracker, QTM: z up).
DEFAULT_AXES = {"optitrack": "optitrack", "vicon": "vicon", "qualisys": "zup"}


def parse_mocap_spec(text: str) -> MocapSpec:
    """`natnet:127.0.0.1:1510` → MocapSpec('optitrack', '127.0.0.1', 1510). Raises FlagError('--mocap', …)."""
    scheme, sep, rest = text.partition(":")
    kind = _MOCAP_KINDS.get(scheme.strip().lower())
    if not sep or kind is None or not rest:
        raise FlagError("--mocap", f"{text!r} is not a mocap source; accepted: {MOCAP_FORMS}")
    if kind == "mavlink-odometry":
        return MocapSpec(kind, rest, 0)
    host, _, port_text = rest.partition(":")
    port = DEFAULT_NATNET_PORT if kind == "optitrack" else 0
    if port_text:
        if not port_text.isdigit() or not 1 <= int(port_text) <= 65535:
            raise FlagError("--mocap", f"{text!r}: port {port_text!r} must be 1..65535")
        port = int(port_text)
    if not host:
        raise FlagError("--mocap", f"{text!r}: missing host; accepted: {MOCAP_FORMS}")
    if kind in ("optitrack", "vicon", "qualisys"):
        try:
            ipaddress.ip_address(host)   # libmotioncapture's OptiTrack backend needs an IP literal (FACTS.md)
        except ValueError:
            raise FlagError("--mocap", f"{text!r}: {host!r} must be an IP address literal") from None
    return MocapSpec(kind, host, port)


def apply_flags(cfg, args):
    """The flight config with the command-line overrides applied (FlagError on a bad flag)."""
    from famdq_link.mavlink import parse_connection
    m1, m2 = cfg.module1, cfg.module2
    for flag, value in (("--module1", args.module1), ("--module2", args.module2)):
        if value is not None:
            try:
                parse_connection(value)
            except ValueError as exc:
                raise FlagError(flag, str(exc)) from None
    if args.module1 is not None:
        m1 = replace(m1, connection=args.module1)
    if args.module2 is not None:
        m2 = replace(m2, connection=args.module2)
    if m1.connection == m2.connection:
        raise FlagError("--module2", f"must differ from module-1's connection {m1.connection!r} (one per module)")
    mocap = cfg.mocap
    if args.mocap is not None:
        spec = parse_mocap_spec(args.mocap)
        axes = mocap.axes
        if spec.kind != mocap.kind and spec.kind in DEFAULT_AXES:
            axes = DEFAULT_AXES[spec.kind]      # the config's axes were for another system: take the new one's
        mocap = replace(mocap, kind=spec.kind, address=spec.address, port=spec.port or mocap.port, axes=axes)
    signing = cfg.signing
    if args.signing_key is not None:
        if not Path(args.signing_key).is_file():
            raise FlagError("--signing-key", f"no such file: {args.signing_key}")
        signing = replace(signing, key_file=str(Path(args.signing_key).resolve()))
    rates = cfg.rates
    if args.rate is not None:
        if not (math.isfinite(args.rate) and 20.0 <= args.rate <= 1000.0):
            raise FlagError("--rate", f"{args.rate:g} Hz is outside 20..1000 Hz")
        rates = replace(rates, controller_hz=args.rate, setpoint_hz=min(rates.setpoint_hz, args.rate),
                        servo_hz=min(rates.servo_hz, args.rate), odometry_hz=min(rates.odometry_hz, args.rate))
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise FlagError("--duration", f"{args.duration:g} s must be a positive number of seconds")
    _check_serial_budgets((m1, m2), (args.module1, args.module2), rates, bool(signing.key_file), cfg.source_file)
    return replace(cfg, module1=m1, module2=m2, mocap=mocap, signing=signing, rates=rates)


def _check_serial_budgets(modules, flag_values, rates, signed: bool, config_file: str) -> None:
    """FlagError when a serial module link cannot carry its stream (famdq_link.link.link_budget): named by
    the flag when it came from one, else by the config file and key."""
    from famdq_link.link.link_budget import serial_budget_problem
    from famdq_link.mavlink import parse_connection
    from famdq_link.mavlink.connection import DEFAULT_SERIAL_BAUD
    for i, (mc, flag_value) in enumerate(zip(modules, flag_values), start=1):
        try:
            kind, _, baud = parse_connection(mc.connection)
        except ValueError:
            continue                          # a config connection is checked where the link opens
        if kind != "serial":
            continue
        problem = serial_budget_problem(baud or DEFAULT_SERIAL_BAUD, rates, i, signed)
        if problem:
            where = (f"--module{i}" if flag_value is not None
                     else f"{config_file or 'flight config'}: module{i}.connection")
            raise FlagError(where, problem)


def sitl_command(cfg, args) -> list[str]:
    """The `famdq sitl serve` command line that feeds this process (udpin ports ↔ udpout, NatNet port)."""
    from famdq_link.mavlink import parse_connection
    out = [sys.executable, "-m", "famdq_link.cli", "sitl", "serve"]
    for i, mc in enumerate(cfg.modules, start=1):
        kind, host, port = parse_connection(mc.connection)
        if kind not in ("udpin", "udp") or port == 0:
            raise FlagError("--sitl", f"module{i} connection {mc.connection!r} must be udpin:HOST:PORT "
                                      f"(the SITL sends there)")
        out += [f"--module{i}", f"udpout:{host}:{port}"]
    if cfg.mocap.kind != "optitrack":
        raise FlagError("--sitl", f"the SITL serves an OptiTrack NatNet stream; --mocap must be natnet:IP[:PORT], "
                                  f"not {cfg.mocap.kind}")
    out += ["--mocap-port", str(cfg.mocap.port)]
    key = cfg.resolve(cfg.signing.key_file)
    if key is not None:
        out += ["--signing-key", str(key)]
    if args.sitl_config:
        out += ["--config", args.sitl_config]
    return out


def build_mocap(cfg, clock):
    """The mocap source named by cfg.mocap (famdq_link.mocap, H5), not yet started.

    mavlink-odometry: the bridge at `mocap.address` sends one ODOMETRY stream per rigid body, from
    component ids 1, 2, 3, 4 = frame, module-1, module-2, end-effector (chosen convention, documented here)."""
    mc = cfg.mocap
    names = (mc.frame_body, mc.module1_body, mc.module2_body, mc.end_effector_body)
    if mc.kind == "mavlink-odometry":
        from famdq_link.link import COMPANION_COMPONENT_ID, COMPANION_SYSTEM_ID
        from famdq_link.mavlink import open_connection
        from famdq_link.mocap.odometry_source import MavlinkOdometrySource
        conn = open_connection(mc.address, source_system=COMPANION_SYSTEM_ID, source_component=COMPANION_COMPONENT_ID)
        return MavlinkOdometrySource(conn, clock, body_map={i + 1: name for i, name in enumerate(names)})
    from famdq_link.mocap.motioncapture_source import MotionCaptureSource
    return MotionCaptureSource(mc.kind, mc.address, clock, body_names=names, axes=mc.axes, port_command=mc.port)


def build_links(cfg, clock, vehicle, signing_key):
    from famdq_link.link import ModuleLink
    links = []
    try:
        for i, mc in enumerate(cfg.modules, start=1):
            links.append(ModuleLink(mc.connection, target_system=mc.system_id, target_component=mc.component_id,
                                    clock=clock, signing_key=signing_key, name=f"module{i}",
                                    servo_range_rad=vehicle.servo.range_rad))
    except Exception:
        for link in links:
            link.close()
        raise
    return tuple(links)


def default_mission(cfg):
    from famdq_link.mission import mission_from_dict
    return mission_from_dict({"kind": "hover", "point_m": [0.0, 0.0, cfg.takeoff.altitude_m], "duration_s": 5.0},
                             None, "mission")


class MocapLatency:
    """Latency from a mocap frame's arrival (its t_received_s) to the setpoints written in the first tick
    that used it (issue 4 benchmark "mocap-sample-to-setpoints-on-the-wire"). Each frame counts once.
    With the tick's start time it is split into the wait (arrival → tick start: the hand-off from the
    reader thread, or the fixed grid's phase) and the work (tick start → setpoints written). With the
    tick's end time as well, `tick_end_*` is arrival → end of that tick (the work after the send included:
    odometry, status texts, telemetry, and whatever else the tick does after the setpoints)."""

    def __init__(self, keep: int = 100_000):
        self.samples: list[float] = []
        self.waits: list[float] = []
        self.ends: list[float] = []
        self.keep = keep
        self._last_number = None

    def on_send(self, frame, t_sent_s: float, t_start_s: float | None = None, t_end_s: float | None = None) -> None:
        if frame is None or frame.frame_number == self._last_number or len(self.samples) >= self.keep:
            return
        self._last_number = frame.frame_number
        self.samples.append(t_sent_s - frame.t_received_s)
        if t_start_s is not None:
            self.waits.append(t_start_s - frame.t_received_s)
        if t_end_s is not None:
            self.ends.append(t_end_s - frame.t_received_s)

    def report(self) -> dict:
        if not self.samples:
            return {"samples": 0}

        def med_p99(v):
            v = sorted(v)
            return v[len(v) // 2], v[min(len(v) - 1, int(0.99 * len(v)))]
        a = sorted(self.samples)
        out = {"samples": len(a), "median_s": a[len(a) // 2], "p99_s": a[min(len(a) - 1, int(0.99 * len(a)))],
               "p999_s": a[min(len(a) - 1, int(0.999 * len(a)))], "max_s": a[-1]}
        if len(self.waits) == len(self.samples):
            out["wait_median_s"], out["wait_p99_s"] = med_p99(self.waits)
            out["work_median_s"], out["work_p99_s"] = med_p99([s - x for s, x in zip(self.samples, self.waits)])
        if len(self.ends) == len(self.samples):
            out["tick_end_median_s"], out["tick_end_p99_s"] = med_p99(self.ends)
        return out


SYNC_MIN_RATIO = 0.95      # chosen: data-synced by default when the mocap streams at ≥ 95 % of the loop rate
SYNC_PROBE_S = 1.0         # chosen: how long the default waits for the mocap's rate before the loop starts
SYNC_PROBE_FRAMES = 20


def choose_loop_mode(sync_flag: bool, fixed_flag: bool, mocap, clock, controller_hz: float,
                     probe_s: float = SYNC_PROBE_S) -> tuple[str, str]:
    """("mocap" | "fixed", why) — how `famdq fly` ticks.

    --sync-mocap / --fixed-rate decide. Otherwise (the default): tick on each mocap frame when the source hands
    frames over from a reader thread (`wait_frame`) and streams at ≥ SYNC_MIN_RATIO × the loop rate, measured
    over its sliding window once it has SYNC_PROBE_FRAMES frames, the best window within probe_s on `clock`
    (s; a stream fast enough ends the probe at once). Why that default: a 240 Hz
    stream against a 200 Hz grid leaves a frame waiting up to a period for its tick (measured median 2.7 ms,
    data-synced 0.6-0.8 ms), for ≈ 20 % more ticks (CPU 0.16-0.20 core either way at 200-240 Hz). A slower
    stream (e.g. 120 Hz) keeps the fixed grid: ticking on it would halve the controller's rate."""
    if sync_flag:
        return "mocap", "--sync-mocap"
    if fixed_flag:
        return "fixed", "--fixed-rate"
    if not callable(getattr(mocap, "wait_frame", None)):
        return "fixed", "the mocap source is polled (no reader thread to tick on)"
    # The best rate over the probe of the source's sliding window (its last 50 frames), not its first look:
    # one stall among the first frames (seen here on a busy machine: 168 Hz measured on a 240 Hz stream, and
    # the fixed grid's p99 of 7.8 ms instead of 2.4) slides out of the window; a slower stream never
    # reaches the bar and is judged at the end of the probe.
    need = SYNC_MIN_RATIO * controller_hz
    deadline = clock.now_s() + probe_s
    best = 0.0
    while clock.now_s() < deadline:
        if mocap.stats.frames >= SYNC_PROBE_FRAMES:
            rate = float(mocap.stats.last_rate_hz)
            best = rate if math.isfinite(rate) and rate > best else best
            if best >= need:
                break
        clock.sleep_until(min(deadline, clock.now_s() + 0.02))
    if mocap.stats.frames >= 2:
        rate = float(mocap.stats.last_rate_hz)
        best = rate if math.isfinite(rate) and rate > best else best
    if mocap.stats.frames < 2 or best <= 0:
        return "fixed", f"no mocap rate measured within {probe_s:g} s"
    if best >= need:
        return "mocap", f"mocap at {best:.0f} Hz ≥ the {controller_hz:g} Hz loop rate"
    return "fixed", f"mocap at {best:.0f} Hz < the {controller_hz:g} Hz loop rate"


def set_realtime_priority(priority: int | None) -> str:
    """SCHED_FIFO at `priority` (1..99) for the calling thread and the threads it starts afterwards (Linux:
    call it before starting the mocap reader); None: leave the scheduling alone. Returns '' or why not
    (e.g. no CAP_SYS_NICE: the caller warns and flies at normal priority). Why: on a shared or busy machine
    the tail of mocap→setpoint latency is the scheduler (measured: p99 4-8 ms under load 3 on 2 cores,
    1.3 ms with both processes at SCHED_FIFO); PX4 runs its loops the same way. Every loop here sleeps
    between ticks, and the kernel's RT throttling keeps 5 % of each core for the rest."""
    import os
    if priority is None:
        return ""
    if not hasattr(os, "sched_setscheduler"):
        return "this OS has no SCHED_FIFO"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except OSError as exc:
        return f"SCHED_FIFO {priority}: {exc.strerror or exc}"
    return ""


def sched_policy_name() -> str:
    """The calling thread's scheduling policy: "other", "batch", "idle", "fifo", "rr" (or "unknown")."""
    import os
    if not hasattr(os, "sched_getscheduler"):
        return "unknown"
    names = {getattr(os, n): n[6:].lower() for n in ("SCHED_OTHER", "SCHED_BATCH", "SCHED_IDLE", "SCHED_FIFO",
                                                     "SCHED_RR") if hasattr(os, n)}
    return names.get(os.sched_getscheduler(0), "unknown")


def yield_to_flight() -> str:
    """Put the calling thread (and the threads it starts afterwards) under SCHED_BATCH when it runs under the
    normal policy (SCHED_OTHER); an inherited or chosen real-time policy is kept. Returns '' or why not.
    For `famdq sitl serve`: the SITL stands in for module FCs that have microcontrollers of their own, so
    on a machine it shares with `famdq fly` it must not take the CPU from the flight loop. A SCHED_BATCH
    thread that wakes does not preempt a running one (sched(7)); it runs as soon as a CPU is free, with the
    same share of CPU. Measured (2-core VM, serve + fly unpinned, 5 runs each): fly's mocap→setpoints p99
    1.72-2.27 ms with serve under SCHED_OTHER, 1.40-1.56 ms under SCHED_BATCH. Needs no privilege."""
    import os
    if not hasattr(os, "SCHED_BATCH"):
        return "this OS has no SCHED_BATCH"
    try:
        if os.sched_getscheduler(0) == os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    except OSError as exc:
        return f"SCHED_BATCH: {exc.strerror or exc}"
    return ""


def parse_cpus(flag: str, text: str) -> frozenset[int]:
    """`--cpus` LIST → CPU numbers: "1", "0,2", "2-3", "0-1,3". FlagError(flag, …) unless the list is well
    formed and every CPU is one this process may run on (os.sched_getaffinity)."""
    import os
    if not hasattr(os, "sched_setaffinity"):
        raise FlagError(flag, "this OS has no CPU affinity (sched_setaffinity)")
    allowed = os.sched_getaffinity(0)
    cpus = set()
    for part in str(text).split(","):
        lo, dash, hi = part.strip().partition("-")
        if not lo.isdigit() or (dash and not hi.isdigit()):
            raise FlagError(flag, f"{text!r} is not a CPU list (e.g. 1, 0,2 or 2-3)")
        a, b = int(lo), int(hi) if dash else int(lo)
        if b < a:
            raise FlagError(flag, f"{text!r}: the range {part.strip()!r} runs backwards")
        cpus.update(range(a, b + 1))
    if not cpus <= allowed:
        raise FlagError(flag, f"CPU {sorted(cpus - allowed)} not available: this process may run on {sorted(allowed)}")
    return frozenset(cpus)


def set_cpu_affinity(cpus) -> str:
    """Pin this process to `cpus`: every thread it has now (on Linux each thread has its own mask: numpy's
    BLAS starts workers at import) and, by inheritance, every thread started afterwards; None: leave it
    alone. Returns '' or why not. Why (measured, `famdq bench` process_cpu
    with fly on CPU 1 and the SITL on CPU 0, 2-core VM, 3 runs each): the SITL's module emulations, woken
    by the setpoints, were scheduled onto the tick's CPU and preempted it in ≈ 4.5 % of the ticks (an
    involuntary context switch inside the two sends; 39 of 44 sends slower than 0.5 ms); kept apart,
    15 ticks in 3371 and mocap → setpoints p99 2.67/2.39/2.44 → 2.24/1.82/2.30 ms. No privilege needed."""
    import os
    if cpus is None:
        return ""
    try:
        os.sched_setaffinity(0, set(cpus))
        try:
            tids = [int(t) for t in os.listdir("/proc/self/task")]
        except OSError:                  # no /proc: the calling thread (and what it starts) only
            tids = []
        for tid in tids:
            try:
                os.sched_setaffinity(tid, set(cpus))
            except ProcessLookupError:   # a thread that ended meanwhile
                pass
    except OSError as exc:
        return f"CPU affinity {sorted(cpus)}: {exc.strerror or exc}"
    return ""


def other_cpus(cpus) -> frozenset[int] | None:
    """The CPUs this process may run on besides `cpus` (where `--sitl`'s child goes); None when there are
    none or `cpus` is None (the child then shares them). Call it before set_cpu_affinity narrows ours."""
    import os
    if cpus is None:
        return None
    rest = frozenset(os.sched_getaffinity(0)) - frozenset(cpus)
    return rest or None


def check_rt_priority(flag: str, priority) -> None:
    """FlagError unless priority is None or an integer 1..99 (SCHED_FIFO's range on Linux)."""
    if priority is not None and not (isinstance(priority, int) and 1 <= priority <= 99):
        raise FlagError(flag, f"{priority!r} must be a SCHED_FIFO priority 1..99")


def link_summary(link) -> dict:
    snap = link.stats.snapshot(link.clock.now_s())
    return {"received": snap.received, "lost": snap.lost, "loss_fraction": snap.loss_fraction,
            "rtt_mean_s": snap.rtt_mean_s, "since_heartbeat_s": snap.since_heartbeat_s,
            "rates_hz": snap.rates_hz, "counters": link.counters, "mode": link.mode_name, "armed": link.armed}


def stop_child(proc, timeout_s: float = 5.0) -> int | None:
    """SIGINT, then SIGTERM, then SIGKILL; returns the exit code."""
    if proc is None:
        return None
    for action, wait_s in ((proc.send_signal, timeout_s), (lambda _s: proc.terminate(), 3.0), (lambda _s: proc.kill(), 3.0)):
        if proc.poll() is not None:
            break
        action(signal.SIGINT)
        try:
            proc.wait(wait_s)
        except subprocess.TimeoutExpired:
            continue
    return proc.poll()


def wait_heartbeats(links, child, timeout_s: float) -> str:
    """Poll both links until each has a heartbeat; '' on success, else the reason."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for link in links:
            link.poll()
        if all(link.heartbeat is not None for link in links):
            return ""
        if child is not None and child.poll() is not None:
            return f"the SITL exited with code {child.returncode} before both modules answered"
        time.sleep(0.01)
    missing = [link.name for link in links if link.heartbeat is None]
    return f"no heartbeat from {', '.join(missing)} within {timeout_s:g} s"


def build_telemetry(args, cfg, vehicle, clock, links):
    """ControllerTelemetry (H8) to the --rerun target and/or the --tlog file; None when neither is asked for.

    Frames are decimated to --telemetry-hz (default 50 Hz: a Rerun frame costs ≈ 1 ms, FACTS.md, so every
    tick at 200 Hz would take a sixth of a core); events (supervisor, loop overruns) all go through."""
    if args.rerun is None and args.tlog is None:
        return None
    from famdq_link.telemetry import ControllerTelemetry, TlogWriter, open_sink
    start_unix_s = time.time() - clock.now_s()      # the log's time origin: this flight's start, wall time
    sink = open_sink(args.rerun or "none", recording_id=f"famdq-fly-{int(start_unix_s)}", timeline="flight_time",
                     vehicle=vehicle)
    tlog = None
    if args.tlog is not None:
        tlog = TlogWriter(args.tlog, clock, epoch_unix_s=start_unix_s)
        for link in links:
            tlog.attach(link.conn)
    every_n = max(1, round(cfg.rates.controller_hz / (args.telemetry_hz or 50.0)))
    return ControllerTelemetry(sink, tlog=tlog, every_n=every_n, arm_length_m=vehicle.geometry.arm_length_m)


def _telemetry_event(telemetry, t_s: float, level: str, kind: str, text: str) -> None:
    if telemetry is None:
        return
    from famdq_link.supervisor import Event
    telemetry.on_event(Event(t_s, level, kind, text))
