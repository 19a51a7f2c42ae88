"""`famdq fly`: the real-time central-controller process (CONTRACT.md, issue 4). Owner: H7a.

    famdq fly [--config FILE] [--sitl] [--module1 CONN] [--module2 CONN] [--mocap SPEC]
              [--signing-key FILE] [--mission FILE] [--rate HZ] [--duration S] [--summary-json FILE]
              [--rerun TARGET] [--tlog FILE] [--telemetry-hz HZ]

Builds both `ModuleLink`s, the mocap source and the `CentralController` (famdq_link.flight), then runs
`controller.step()` at the controller rate on a `WallClock`, measuring loop rate, lateness (jitter) and
overruns (famdq_link.link.loop_timing), printed at exit and written with `--summary-json`.

Flags override the flight config (`--config`, default famdq_link/data/flight.toml):
  --module1/--module2 CONN   pymavlink connection strings (module*.connection)
  --mocap SPEC               natnet:IP[:PORT] (OptiTrack, NatNet command port, default 1510), vicon:IP[:PORT],
                             qualisys:IP[:PORT], vrpn:HOST[:PORT], mavlink-odometry:CONN  (mocap.kind/address/port)
  --signing-key FILE         64 hex digits (signing.key_file)
  --rate HZ                  controller rate (rates.controller_hz; stream rates are capped to it)
  --mission FILE             mission TOML (famdq_link.mission); default: hover 5 s at the take-off altitude
  --duration S               wall-time limit: at S a landing is requested, as with Ctrl-C
  --rerun TARGET, --tlog FILE  telemetry (famdq_link.telemetry): Rerun recording/viewer and the MAVLink log;
                             the loop report and overruns go in as "loop" events
--sitl starts `famdq sitl serve` beside it as a child process (its module-i sends to our udpin ports, its
NatNet server on our mocap port), waits for both modules' heartbeats, and stops it at exit.

Operator: Ctrl-C (or SIGTERM) requests a landing; a second Ctrl-C kills (disarm both now).
Exit codes: 0 — mission flown, landed and both disarmed; 2 — bad flags or config (message names the flag
or file/key/reason; nothing flies); 1 — anything else at run time (interrupted, failsafe landing, SITL or
link failure, duration exceeded without landing).
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import math
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

from famdq_link.config import ConfigError

EXIT_OK, EXIT_RUNTIME, EXIT_BAD_INPUT = 0, 1, 2
MOCAP_FORMS = ("natnet:IP[:PORT], vicon:IP[:PORT], qualisys:IP[:PORT], vrpn:HOST[:PORT], "
               "mavlink-odometry:CONN")
_MOCAP_KINDS = {"natnet": "optitrack", "optitrack": "optitrack", "vicon": "vicon", "qualisys": "qualisys",
                "vrpn": "vrpn", "mavlink-odometry": "mavlink-odometry", "mock": "mock"}
DEFAULT_NATNET_PORT = 1510
KILL_FLUSH_S = 2.0          # chosen: after a kill, tick at most this long for the disarms to be confirmed
                            # (3 tries 0.5 s apart, heartbeats at 1 Hz)
LAND_GRACE_S = 10.0         # chosen: beyond failsafe.landing_timeout_s after --duration before giving up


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
        mocap = replace(mocap, kind=spec.kind, address=spec.address, port=spec.port or mocap.port)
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
    return replace(cfg, module1=m1, module2=m2, mocap=mocap, signing=signing, rates=rates)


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


class Operator:
    """Ctrl-C / SIGTERM → counted flags the loop acts on (a signal handler must not re-enter step())."""

    def __init__(self):
        self.presses = 0
        self._old = {}

    def install(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._on_signal)

    def restore(self):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()

    def _on_signal(self, signum, frame):
        self.presses += 1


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


def run(args) -> int:
    """The `famdq fly` handler; returns the exit code."""
    from famdq_link.clock import WallClock
    from famdq_link.flight_config import load_flight_config
    from famdq_link.link.loop_timing import LoopTiming, run_fixed_rate
    from famdq_link.vehicle import load_vehicle

    try:
        cfg = apply_flags(load_flight_config(args.config), args)
        vehicle = load_vehicle(args.vehicle)
        from famdq_link.mission import load_mission
        mission = load_mission(args.mission) if args.mission else default_mission(cfg)
        key = None
        if cfg.signing.key_file:
            from famdq_link.mavlink import load_signing_key
            key = load_signing_key(cfg.resolve(cfg.signing.key_file))
        child_cmd = sitl_command(cfg, args) if args.sitl else None
        if args.rerun is not None:
            from famdq_link.telemetry import parse_target
            try:
                parse_target(args.rerun)
            except ValueError as exc:
                raise FlagError("--rerun", str(exc)) from None
        if args.telemetry_hz is not None and not (math.isfinite(args.telemetry_hz) and args.telemetry_hz > 0):
            raise FlagError("--telemetry-hz", f"{args.telemetry_hz:g} must be a positive rate in Hz")
    except FlagError as exc:
        print(f"famdq fly: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT

    clock = WallClock()
    try:
        links = build_links(cfg, clock, vehicle, key)
    except ValueError as exc:
        print(f"famdq fly: error: module connection: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        print(f"famdq fly: error: {exc}", file=sys.stderr)
        return EXIT_RUNTIME

    child, mocap, controller, operator, telemetry = None, None, None, Operator(), None
    cpu = {}                     # CPU time of this process over the flight loop (issue 4: ≤ 25 % of a core at 200 Hz)
    timing = LoopTiming(cfg.rates.controller_hz)
    outcome, code = "", EXIT_RUNTIME
    try:
        if child_cmd is not None:
            child = subprocess.Popen(child_cmd)
            reason = wait_heartbeats(links, child, args.connect_timeout)
            if reason:
                print(f"famdq fly: error: --sitl: {reason}", file=sys.stderr)
                return EXIT_RUNTIME
        mocap = build_mocap(cfg, clock)
        mocap.start()
        from famdq_link.flight import CentralController
        from famdq_link.gains import load_gains
        telemetry = build_telemetry(args, cfg, vehicle, clock, links)
        controller = CentralController(vehicle, load_gains(args.gains), cfg, links, mocap, clock, mission,
                                       telemetry=telemetry)
        operator.install()
        state = {"land_sent": False, "kill_t": None, "land_t": None}
        t0 = clock.now_s()
        cpu["t0_s"], cpu["cpu0_s"] = t0, time.process_time()
        limit_s = args.duration

        printed = [0]
        skipped = {"n": 0, "t": -math.inf}

        def step():
            controller.step()
            if timing.skipped > skipped["n"] and clock.now_s() - skipped["t"] >= 1.0:
                # Overruns into telemetry, at most one event a second.
                _telemetry_event(telemetry, clock.now_s(), "warning", "loop",
                                 f"{timing.skipped - skipped['n']} controller slots skipped "
                                 f"({timing.overruns} overruns so far)")
                skipped["n"], skipped["t"] = timing.skipped, clock.now_s()
            events = getattr(controller, "events", ())
            if len(events) > printed[0]:          # supervisor events to the operator as they happen
                for ev in events[printed[0]:]:
                    print(f"famdq fly: [{ev.t_s:8.3f} s] {ev.level}: {ev.kind}: {ev.text}", file=sys.stderr)
                printed[0] = len(events)

        def should_stop() -> bool:
            nonlocal outcome
            now = clock.now_s()
            if operator.presses >= 2 and state["kill_t"] is None:
                print("famdq fly: kill: disarming both modules", file=sys.stderr)
                controller.request_kill()
                state["kill_t"] = now
            elif operator.presses == 1 and not state["land_sent"]:
                print("famdq fly: landing (Ctrl-C again to kill)", file=sys.stderr)
                controller.request_land()
                state["land_sent"], state["land_t"] = True, now
            if limit_s is not None and now - t0 >= limit_s and not state["land_sent"]:
                print(f"famdq fly: --duration {limit_s:g} s reached: landing", file=sys.stderr)
                controller.request_land()
                state["land_sent"], state["land_t"] = True, now
                outcome = "duration reached"
            if state["kill_t"] is not None and now - state["kill_t"] >= KILL_FLUSH_S:
                outcome = "killed"
                return True
            if getattr(controller, "finished", False):
                return True
            if state["land_t"] is not None and now - state["land_t"] > cfg.failsafe.landing_timeout_s + LAND_GRACE_S:
                outcome = "landing did not finish in time"
                return True
            if child is not None and child.poll() is not None:
                outcome = f"the SITL exited with code {child.returncode}"
                return True
            return False

        run_fixed_rate(step, clock, timing, should_stop)
        finished = bool(getattr(controller, "finished", False))
        down = "both disarmed" if finished else "disarm NOT confirmed by both modules"
        if state["kill_t"] is not None:
            outcome = f"killed by the operator: {down}"
        elif operator.presses:
            outcome = f"interrupted by the operator: {'landed, ' if finished else ''}{down}"
        elif finished and not outcome:
            code = EXIT_OK if getattr(controller, "mission_completed", True) else EXIT_RUNTIME
            outcome = ("mission flown, landed, both disarmed" if code == EXIT_OK
                       else f"landed without completing the mission (phase {controller.phase})")
        elif outcome == "duration reached":
            outcome = f"--duration reached: {'landed, ' if finished else ''}{down}"
        return code
    except ConfigError:
        raise
    except Exception as exc:  # the last line of defence: report, land/disarm what we can, exit 1
        outcome = f"runtime failure: {exc!r}"
        if controller is not None:
            try:
                controller.request_kill()
                for _ in range(int(KILL_FLUSH_S / timing.period_s)):
                    controller.step()
                    clock.sleep_until(clock.now_s() + timing.period_s)
            except Exception:
                pass
        return EXIT_RUNTIME
    finally:
        operator.restore()
        report = timing.report()
        cpu_fraction = math.nan
        if cpu:
            wall_s = clock.now_s() - cpu["t0_s"]
            cpu_fraction = (time.process_time() - cpu["cpu0_s"]) / wall_s if wall_s > 0 else math.nan
        summary = {"outcome": outcome, "exit_code": code, "loop": report.as_dict(), "cpu_fraction": cpu_fraction,
                   "links": {link.name: link_summary(link) for link in links},
                   "phase": getattr(controller, "phase", None),
                   "events": [f"{e.t_s:.3f} {e.level} {e.kind}: {e.text}" for e in getattr(controller, "events", ())][-50:]}
        if timing.ticks:
            print(f"famdq fly: {report.text()}; CPU {100 * cpu_fraction:.0f} % of a core "
                  f"(threads included)", file=sys.stderr)
        print(f"famdq fly: {outcome or 'stopped'}", file=sys.stderr)
        if telemetry is not None:
            _telemetry_event(telemetry, clock.now_s(), "info", "loop",
                             f"{report.text()}; CPU {100 * cpu_fraction:.0f} % of a core")
            try:
                summary["telemetry"] = telemetry.close()
            except Exception as exc:  # a sink that fails at close: report, still exit cleanly
                summary["telemetry"] = {"error": repr(exc)}
        if args.summary_json:
            Path(args.summary_json).write_text(json.dumps(summary, indent=2, default=str), encoding="utf-8")
        if mocap is not None:
            mocap.close()
        for link in links:
            link.close()
        stop_child(child)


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


def register(subparsers) -> None:
    import famdq_tools.link_bench  # noqa: F401  (registers the "link_setpoints" benchmark with `famdq bench`)
    p = subparsers.add_parser("fly", help="the real-time central controller (optionally with the bundled SITL)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", metavar="FILE", help="flight config TOML (default: the bundled data/flight.toml)")
    p.add_argument("--vehicle", metavar="FILE", help="vehicle description TOML (default: data/fam_dq.toml)")
    p.add_argument("--gains", metavar="FILE", help="controller gains TOML (default: the bundled gains)")
    p.add_argument("--sitl", action="store_true", help="start `famdq sitl serve` beside this process")
    p.add_argument("--sitl-config", metavar="FILE", help="config passed to `famdq sitl serve --config`")
    p.add_argument("--module1", metavar="CONN", help="module-1 connection (default udpin:127.0.0.1:14541)")
    p.add_argument("--module2", metavar="CONN", help="module-2 connection (default udpin:127.0.0.1:14542)")
    p.add_argument("--mocap", metavar="SPEC", help=f"mocap source: {MOCAP_FORMS}")
    p.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing secret, 64 hex digits")
    p.add_argument("--mission", metavar="FILE", help="mission TOML (default: hover 5 s at take-off altitude)")
    p.add_argument("--rate", type=float, metavar="HZ", help="controller rate, Hz (20..1000)")
    p.add_argument("--duration", type=float, metavar="S", help="land after S seconds of wall time")
    p.add_argument("--connect-timeout", type=float, default=30.0, metavar="S",
                   help="--sitl: wait this long for both modules' heartbeats (default 30)")
    p.add_argument("--summary-json", metavar="FILE", help="write loop and link statistics here at exit")
    p.add_argument("--rerun", metavar="TARGET", help="telemetry: FILE.rrd, spawn, connect [URL], serve[:HOST[:PORT[:WEB]]], "
                                                      "none (default: no Rerun telemetry)")
    p.add_argument("--tlog", metavar="FILE", help="MAVLink log of both links (QGroundControl .tlog)")
    p.add_argument("--telemetry-hz", type=float, metavar="HZ", help="Rerun frame rate (default 50; events always)")
    p.set_defaults(handler=run)
