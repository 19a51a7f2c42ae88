"""`famdq sitl serve`: the SITL in real time behind real endpoints (CONTRACT.md).

The same plant and module FC emulations as the lock-step runner, but on the wall clock and behind
the interfaces real hardware has: each module FC speaks MAVLink 2 on a pymavlink connection
(default, like PX4 SITL: module-i sends to UDP 127.0.0.1:(14540+i)), and an emulated OptiTrack
NatNet server streams the rigid bodies `frame`, `module1`, `module2`, `end_effector` (command port
1510 on 127.0.0.1). A central controller (`famdq fly`) cannot tell it from the vehicle.

--config takes a scenario file (sitl/scenario.py): its plant overrides, mocap rate/noise/latency/
dropouts, wind, fixture and seed apply; its mission and window are ignored (the flier decides).
Its link faults apply when a module's connection is UDP (`udpout:`, `udpin:`, `udp:`): the FC's own
socket becomes a delay line (famdq_sitl.udp_delay) adding the latency, jitter, loss and outages in both
directions, with the seeds the relay (linkemu.UdpLinkProxy) had; tcp and serial run without them (a
warning says so). A connection without faults is opened as it is: it pays nothing for the emulation.

The loop: every module tick (250 Hz) service both FCs, run their attitude loops on the plant's
module attitudes, step the plant to the wall clock. Overruns are counted; the status line and the
exit report give loop timing and CPU.

One thread does it all: between ticks it sends the NatNet frames and the delay lines' datagrams at
their times (NatNetServer.poll, DelayLineSocket.poll) and sleeps until the next one is due. A thread each
(as in session 1) cost 0.15 core more at 240 Hz mocap and 10 ms links: every wake-up of a thread costs
≈ 50 µs of CPU on a VM. Frames are captured at their own instants on the poses of the last plant step
(as a thread reading them would), at the end of each tick; datagrams for a module FC are taken in when
it reads its socket, each once due from its kernel arrival stamp.
Wake-ups: each sleep that ends costs ≈ 30 µs of CPU here, and the first datagram that wakes the sleeping
flier ≈ 50 µs more (the ones right after it ≈ 4 µs). So a NatNet frame may leave up to FRAME_SLACK_S
(0.25 ms) and a delay line's datagram up to LINK_SLACK_S (1 ms) after its due time, to share a wake-up
with the other or with the tick: the mocap latency is then 3–3.25 ms for the default 3 ms, a link's
latency + U(0, jitter) gains at most 1 ms (the flier → FC direction is already read at the FC's 4 ms
ticks, as a real FC polls its UART). Nothing leaves early.
FAMDQ_SERVE_PROFILE=FILE (a developer's switch) writes a cProfile (CPU time) of the loop to FILE at exit.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

from famdq_link.clock import WallClock
from famdq_link.config import ConfigError
from famdq_link.vehicle import load_vehicle

DEFAULT_CONNECTIONS = ("udpout:127.0.0.1:14541", "udpout:127.0.0.1:14542")
# Timing tolerances of what run() sends between ticks (module docstring, "Wake-ups"): how late after its
# due time a NatNet frame / a delay line's datagram may leave so that it shares a wake-up with another.
FRAME_SLACK_S = 0.00025
LINK_SLACK_S = 0.001


def register(subparsers) -> None:
    p = subparsers.add_parser("sitl", help="the bundled SITL (real time)")
    sub = p.add_subparsers(dest="sitl_command", metavar="SUBCOMMAND")
    s = sub.add_parser("serve", help="the SITL in real time behind real MAVLink and NatNet endpoints",
                       description=__doc__.split("\n\n")[1])
    s.add_argument("--config", metavar="FILE", help="scenario file: plant overrides, mocap, wind, fixture, seed, link faults")
    s.add_argument("--module1", metavar="CONN", default=DEFAULT_CONNECTIONS[0],
                   help=f"where module-1 sends (pymavlink connection string; default {DEFAULT_CONNECTIONS[0]})")
    s.add_argument("--module2", metavar="CONN", default=DEFAULT_CONNECTIONS[1],
                   help=f"where module-2 sends (default {DEFAULT_CONNECTIONS[1]})")
    s.add_argument("--mocap-port", metavar="PORT", type=int, default=1510, help="NatNet command port (default 1510; 0 = free)")
    s.add_argument("--mocap-data-port", metavar="PORT", type=int, default=None,
                   help="NatNet data port (default: command port + 1; 0 = free)")
    s.add_argument("--bind", metavar="IP", default="127.0.0.1", help="address the NatNet server binds (default 127.0.0.1)")
    s.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing secret (64 hex digits)")
    s.add_argument("--state-dir", metavar="DIR", help="where the module FCs persist changed parameters "
                   "(default: a temporary folder, forgotten at exit)")
    s.add_argument("--duration", metavar="S", type=float, help="stop after S seconds (default: until Ctrl-C)")
    s.add_argument("--quiet", action="store_true", help="no periodic status line")
    s.add_argument("--rt-priority", type=int, metavar="PRIO",
                   help="run at SCHED_FIFO priority PRIO (1..99; root or CAP_SYS_NICE): frames and datagrams on "
                        "time on a busy machine")
    s.add_argument("--sched", choices=("batch", "normal"), default="batch",
                   help="batch (default): the SITL runs under SCHED_BATCH, so that it never preempts the flight "
                        "loop on a machine it shares with `famdq fly` (the module FCs it stands for have CPUs of "
                        "their own); normal: the default policy. --rt-priority overrides both")
    s.set_defaults(handler=serve)
    p.set_defaults(handler=lambda args: (p.print_help(), 2)[1])


def serve(args) -> int:
    from famdq_link.mavlink import load_signing_key, parse_connection
    from famdq_sitl.scenario import load_scenario, scenario_from_dict

    scenario = load_scenario(args.config) if args.config else scenario_from_dict(
        {"name": "serve", "duration_s": 3600.0, "window": {"start_s": 0.0, "end_s": 1.0}})
    for flag, conn in (("--module1", args.module1), ("--module2", args.module2)):
        try:
            parse_connection(conn)
        except ValueError as exc:
            raise ConfigError(None, flag, str(exc)) from None
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ConfigError(None, "--duration", f"must be a positive number of seconds, got {args.duration}")
    from famdq_link.link.fly_setup import (FlagError, check_rt_priority, sched_policy_name, set_realtime_priority,
                                           yield_to_flight)
    try:
        check_rt_priority("--rt-priority", args.rt_priority)
    except FlagError as exc:
        raise ConfigError(None, "--rt-priority", exc.reason) from None
    key = load_signing_key(args.signing_key) if args.signing_key else None
    sitl = RealtimeSitl(scenario, (args.module1, args.module2), mocap_port=args.mocap_port,
                        mocap_data_port=args.mocap_data_port, bind_ip=args.bind, signing_key=key,
                        state_dir=args.state_dir)
    why = set_realtime_priority(getattr(args, "rt_priority", None))
    if why:
        print(f"famdq sitl serve: warning: --rt-priority: {why}; running at normal priority", file=sys.stderr)
    if getattr(args, "sched", "batch") == "batch":     # before any thread starts: they inherit it
        why = yield_to_flight()
        if why:
            print(f"famdq sitl serve: warning: --sched batch: {why}; running at normal priority", file=sys.stderr)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    signal.signal(signal.SIGINT, lambda *a: stop.set())
    try:
        sitl.start()
    except OSError as exc:
        print(f"famdq sitl serve: cannot open an endpoint: {exc}", file=sys.stderr)
        sitl.close()
        return 1
    print(f"famdq sitl serve: module1 → {args.module1}, module2 → {args.module2}, NatNet {args.bind}:"
          f"{sitl.natnet.command_port} (data {sitl.natnet.data_port}); Ctrl-C stops", flush=True)
    profile_path = os.environ.get("FAMDQ_SERVE_PROFILE")   # a developer's cProfile of the loop (pstats file)
    profiler = None
    if profile_path:
        import cProfile
        profiler = cProfile.Profile(time.process_time)
    try:
        if profiler is not None:
            profiler.enable()
        sitl.run(stop, duration_s=args.duration, status=None if args.quiet else sys.stdout)
    finally:
        if profiler is not None:
            profiler.disable()
            profiler.dump_stats(profile_path)
        report = sitl.close()
        report["sched"] = sched_policy_name()
    print("famdq sitl serve: " + ", ".join(f"{k}={v}" for k, v in report.items()), flush=True)
    return 0


class RealtimeSitl:
    """Plant + two module FCs + NatNet server on the wall clock. `start()`, `run(stop)`, `close()`."""

    def __init__(self, scenario, connections, *, mocap_port=1510, mocap_data_port=None, bind_ip="127.0.0.1",
                 signing_key=None, state_dir=None, vehicle=None):
        from famdq_sitl.lockstep import FIRMWARE_PARAMS_DIR, build_mocap_emulator, build_plant, link_spec
        from famdq_sitl.module_fc import ModuleFC
        from famdq_sitl.natnet_server import NatNetServer

        self.scenario = scenario
        self.vehicle = vehicle or load_vehicle()
        self.clock = WallClock()
        self.plant = build_plant(scenario, self.vehicle)
        self.dt_s = self.plant.dt_s
        self.module_dt_s = 1.0 / scenario.rates.module_hz
        self._tmp = None
        if state_dir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="famdq-sitl-")
            state_dir = self._tmp.name
        self.delay_lines = []
        self.fcs = []
        for i, (conn, faults) in enumerate(zip(connections, (scenario.links.module1, scenario.links.module2))):
            conn = self._with_link_emulation(i + 1, conn, link_spec(faults), scenario.seed * 31 + i)
            self.fcs.append(ModuleFC(i + 1, self.vehicle, conn, self.clock,
                                     params_path=FIRMWARE_PARAMS_DIR / f"module{i + 1}.params",
                                     state_dir=Path(state_dir) / f"module{i + 1}", signing_key=signing_key,
                                     seed=scenario.seed, imu_noise=scenario.imu.noise))
        self._poses, self._poses_tick = None, -1
        emu = build_mocap_emulator(scenario)
        data_port = mocap_data_port if mocap_data_port is not None else (mocap_port + 1 if mocap_port else 0)
        self.natnet = NatNetServer(bind_ip, mocap_port, data_port, None, self._bodies, emulator=emu,
                                   clock=self.clock)
        self.ticks = self.overruns = 0
        self._frame_due = -math.inf           # NatNet's next capture or send (clock time), as its last poll said
        self.max_lateness_s = 0.0
        self._cpu0 = time.process_time()
        self._wall0 = time.monotonic()

    def _with_link_emulation(self, sysid: int, conn: str, spec, seed: int):
        """A UDP connection with link faults → the FC's connection opened here, its socket a delay line
        (famdq_sitl.udp_delay); without faults, or not UDP, the string unchanged (no emulation to pay for)."""
        from famdq_link.mavlink import open_connection, parse_connection
        from famdq_sitl.udp_delay import emulate_link
        if spec.latency_s == 0 and spec.jitter_s == 0 and spec.loss == 0 and not spec.outages:
            return conn
        kind = parse_connection(conn)[0]
        if not kind.startswith("udp"):
            print(f"famdq sitl serve: link faults need a UDP connection; {conn} runs without them", file=sys.stderr)
            return conn
        link = open_connection(conn, source_system=sysid, source_component=1)   # signed by ModuleFC if keyed
        try:
            self.delay_lines.append(emulate_link(link, spec, spec, clock=self.clock, seed=seed))
        except Exception:
            link.close()
            raise
        return link

    def start(self) -> None:
        """Open the NatNet command socket (OSError if it cannot bind). run() serves it."""
        self.natnet.bind()

    def _bodies(self, t_s: float) -> dict:
        """NatNet's truth: name → (p_w [x, y, z] m, R_wb rows) of the last plant step (t_s is the capture
        time; the poses are those of the step before it, as a server reading them on a thread would get).
        Plant.mocap_poses once per tick, on demand: plain floats, the form the mocap emulator takes as the
        lock-step runner gives it (no PlantTruth, no quaternion conversion here)."""
        if self._poses_tick != self.ticks:
            self._poses = self.plant.mocap_poses()
            self._poses_tick = self.ticks
        return self._poses

    def run(self, stop: threading.Event, duration_s: float | None = None, status=None) -> None:
        """Step in real time until `stop` is set or duration_s passes."""
        plant, fcs, clock, natnet, lines = self.plant, self.fcs, self.clock, self.natnet, self.delay_lines
        natnet.bind()
        steps_per_tick = max(1, int(round(self.module_dt_s / self.dt_s)))
        t_next = clock.now_s()
        t_end = t_next + duration_s if duration_s is not None else math.inf
        next_status = t_next + 5.0
        while not stop.is_set() and t_next < t_end:
            now = clock.now_s()
            lateness = now - t_next
            if lateness > self.module_dt_s:
                self.overruns += 1
                if lateness > 0.5:            # fell far behind (a stall): skip ahead, do not replay
                    t_next = now
            self.max_lateness_s = max(self.max_lateness_s, lateness)
            for i, fc in enumerate(fcs):
                fc.service()
                R_wi, omega_i = plant.imu_lists(i)       # plain floats: the FC's float path (as lock-step)
                motion = plant.module_motion(i) if fc.wants_motion else None   # Land, low thrust
                plant.set_rotor_commands(i, fc.control_step(R_wi, omega_i, self.module_dt_s, motion))
            if clock.now_s() >= self._frame_due:  # a frame due mid-tick goes out now, not after the tick (jitter)
                natnet.poll(commands=False)
            for line in lines:                # datagrams due by now (their wake-up merged into the tick)
                line.poll(now)
            plant.set_servo_target(fcs[0].servo_target_rad)
            plant.step(steps_per_tick)
            self.ticks += 1
            if status is not None and now >= next_status:
                next_status += 5.0
                tr = plant.truth()
                print(f"  t={now:7.1f} s  z={tr.p_w[0][2]:.2f} m  armed={[fc.armed for fc in fcs]}  "
                      f"modes={[fc.mode_name for fc in fcs]}  overruns={self.overruns}", file=status, flush=True)
            t_next += self.module_dt_s
            self._between_ticks(t_next, stop)
            clock.sleep_until(t_next)

    def _between_ticks(self, t_next: float, stop: threading.Event) -> None:
        """Until the next tick: NatNet frames (captured now on this tick's poses, each sent at its time)
        and the delay lines' datagrams towards the flier, sleeping until each is due. Datagrams from the
        flier wait in the FC's socket with their kernel stamps until the FC reads it at its next tick."""
        clock, natnet, lines = self.clock, self.natnet, self.delay_lines
        now = clock.now_s()
        line_due = min((line.next_due_s() for line in lines), default=math.inf)
        commands = True                       # NatNet commands (connect, 1 Hz keep-alives): once a tick
        while True:
            frame_due = natnet.poll(now, capture_until_s=t_next, commands=commands)
            commands = False
            if now >= line_due:
                line_due = min(line.poll(now) for line in lines)
            # Each thing may wait out its slack for another: one wake-up (≈ 30 µs of CPU) and one wake of the
            # flier (the first datagram to a sleeping receiver ≈ 50 µs, the ones right after it ≈ 4 µs) for both.
            wake = min(frame_due + FRAME_SLACK_S, line_due + LINK_SLACK_S)
            if wake >= t_next or stop.is_set():     # the tick sends what is due by then
                self._frame_due = frame_due
                return
            clock.sleep_until(wake)
            now = clock.now_s()

    def close(self) -> dict:
        wall = max(1e-9, time.monotonic() - self._wall0)
        report = {"ticks": self.ticks, "overruns": self.overruns,
                  "max_lateness_ms": round(self.max_lateness_s * 1000, 2),
                  "cpu_percent_of_core": round(100.0 * (time.process_time() - self._cpu0) / wall, 1),
                  "natnet_frames": getattr(self.natnet.stats, "frames_sent", 0)}
        try:
            self.natnet.stop()
        except Exception:
            pass
        for fc in self.fcs:
            fc.close()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None
        return report
