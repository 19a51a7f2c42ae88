"""`famdq fly`: the real-time central-controller process (CONTRACT.md, issue 4). Owner: H7a.

    famdq fly [--config FILE] [--sitl] [--module1 CONN] [--module2 CONN] [--mocap SPEC]
              [--signing-key FILE] [--mission FILE] [--rate HZ] [--duration S] [--summary-json FILE]
              [--rerun TARGET] [--tlog FILE] [--telemetry-hz HZ] [--sync-mocap | --fixed-rate]
              [--rt-priority PRIO] [--cpus LIST]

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
  --sync-mocap, --fixed-rate tick on each new mocap frame (lower latency) or on the --rate grid; default: on
                             each frame when the mocap streams at ≥ 95 % of --rate (famdq_link.link.fly_setup.
                             choose_loop_mode), else the grid. On each frame, the tick runs on the mocap
                             reader thread as the frame arrives (loop_timing.run_on_input; the main thread
                             keeps the fallback ticks), so no thread wake-up lies between frame and setpoints
  --rt-priority PRIO         SCHED_FIFO for the loop and its threads (the latency tail on a busy machine)
  --cpus LIST                pin this process (every thread) to these CPUs, --sitl's child to the others
                             (fly_setup.set_cpu_affinity: the SITL then cannot preempt the tick)
  --rerun TARGET, --tlog FILE  telemetry (famdq_link.telemetry): Rerun recording/viewer and the MAVLink log;
                             the loop report and overruns go in as "loop" events
--sitl starts `famdq sitl serve` beside it as a child process (its module-i sends to our udpin ports, its
NatNet server on our mocap port), waits for both modules' heartbeats, and stops it at exit.

FAMDQ_FLY_PROFILE=FILE in the environment: a cProfile of the controller ticks (pstats) written there at exit.

Operator (famdq_link.operator): Ctrl-C (or SIGTERM) requests a landing; a second Ctrl-C kills (force-disarm
both, then wait up to KILL_FLUSH_S for the heartbeats to confirm); a third exits without waiting. SIGUSR1
holds at the current point. Command lines on stdin while flying: land (l), hold (h), kill (k), help (?).
Exit codes: 0 — mission flown, landed and both disarmed; 2 — bad flags or config (message names the flag
or file/key/reason; nothing flies); 1 — anything else at run time (interrupted, failsafe landing, SITL or
link failure, duration exceeded without landing).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

from famdq_link.config import ConfigError
from famdq_link.gc_pacing import GcPacer
from famdq_link.operator import Operator, command_list
from famdq_link.link.fly_setup import (MOCAP_FORMS, FlagError, MocapLatency, MocapSpec,  # noqa: F401
                                       _telemetry_event, apply_flags, build_links, build_mocap, build_telemetry,
                                       check_rt_priority, choose_loop_mode, default_mission, link_summary,
                                       other_cpus, parse_cpus, parse_mocap_spec, set_cpu_affinity,
                                       set_realtime_priority, sitl_command, stop_child, wait_heartbeats)

EXIT_OK, EXIT_RUNTIME, EXIT_BAD_INPUT = 0, 1, 2
KILL_FLUSH_S = 2.0          # chosen: after a kill, tick at most this long for the disarms to be confirmed
                            # (3 tries 0.5 s apart, heartbeats at 1 Hz)
PROFILE_ENV = "FAMDQ_FLY_PROFILE"   # =FILE: cProfile of the controller ticks (pstats format), written at exit
LAND_GRACE_S = 10.0         # chosen: beyond failsafe.landing_timeout_s after --duration before giving up



def run(args) -> int:
    """The `famdq fly` handler; returns the exit code."""
    from famdq_link.clock import WallClock
    from famdq_link.flight_config import load_flight_config
    from famdq_link.link.loop_timing import LoopTiming, run_data_synced, run_fixed_rate, run_on_input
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
        check_rt_priority("--rt-priority", args.rt_priority)
        cpus = parse_cpus("--cpus", args.cpus) if getattr(args, "cpus", None) is not None else None
        sitl_cpus = other_cpus(cpus)          # before ours are narrowed
        if args.sync_mocap and args.fixed_rate:
            raise FlagError("--fixed-rate", "contradicts --sync-mocap: give one")
    except FlagError as exc:
        print(f"famdq fly: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    why = set_realtime_priority(args.rt_priority)   # before any thread starts: they inherit it (--sitl's child too)
    if why:
        print(f"famdq fly: warning: --rt-priority: {why}; flying at normal priority", file=sys.stderr)
    why = set_cpu_affinity(cpus)                     # likewise inherited by every thread started later
    if why:
        print(f"famdq fly: warning: --cpus: {why}; flying unpinned", file=sys.stderr)
        cpus = sitl_cpus = None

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
    profiler = None
    cpu = {}                     # CPU time of this process over the flight loop (issue 4: ≤ 25 % of a core at 200 Hz)
    timing = LoopTiming(cfg.rates.controller_hz)
    latency = MocapLatency()
    gc_pacer = GcPacer()
    loop_mode = {"mode": None, "why": ""}
    outcome, code = "", EXIT_RUNTIME
    try:
        if child_cmd is not None:
            # --cpus: the SITL on the other CPUs (set in the child before exec: all its threads inherit it)
            child = subprocess.Popen(child_cmd, preexec_fn=None if sitl_cpus is None else
                                     (lambda: os.sched_setaffinity(0, sitl_cpus)))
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
        console = operator.start_console()
        if operator.console_reading:
            print(f"famdq fly: operator commands on stdin ({console}): {command_list()}", file=sys.stderr)
        mode, why = choose_loop_mode(args.sync_mocap, args.fixed_rate, mocap, clock, cfg.rates.controller_hz)
        loop_mode["mode"], loop_mode["why"] = mode, why
        print(f"famdq fly: loop: {'ticking on each mocap frame' if mode == 'mocap' else 'fixed grid'} ({why})",
              file=sys.stderr)
        state = {"land_sent": False, "kill_t": None, "land_t": None, "ever_armed": False}
        t0 = clock.now_s()
        cpu["t0_s"], cpu["cpu0_s"] = t0, time.process_time()
        limit_s = args.duration

        printed = [0]
        skipped = {"n": 0, "t": -math.inf}

        used = {"frame_number": None}
        if os.environ.get(PROFILE_ENV):
            import cProfile
            profiler = cProfile.Profile()

        def is_new() -> bool:
            f = mocap.latest()
            return f is not None and f.frame_number != used["frame_number"]

        wait_frame = getattr(mocap, "wait_frame", None)     # the reader thread's hand-off (no polling)

        def wait_new(deadline_s: float) -> bool:
            return wait_frame(used["frame_number"], deadline_s - clock.now_s())

        def step():
            t_start = clock.now_s()
            frame = mocap.latest()
            used["frame_number"] = frame.frame_number if frame is not None else None
            sent = controller.counters.get("setpoints_sent", 0) if hasattr(controller, "counters") else 0
            if profiler is not None:                # FAMDQ_FLY_PROFILE: the ticks alone, on whichever thread
                profiler.enable()
                try:
                    controller.step()
                finally:
                    profiler.disable()
            else:
                controller.step()
            if hasattr(controller, "counters") and controller.counters.get("setpoints_sent", 0) > sent:
                t_end = clock.now_s()
                t_sent = getattr(controller, "t_setpoints_sent_s", None)   # the instant they were written
                latency.on_send(frame, t_sent if t_sent is not None and t_start <= t_sent <= t_end else t_end,
                                t_start, t_end)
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
            gc_pacer.after_tick()             # the setpoints are out: collect now, not inside the next tick

        def should_stop() -> bool:
            nonlocal outcome
            now = clock.now_s()
            state["ever_armed"] = state["ever_armed"] or any(link.armed for link in links)
            for command in operator.take():    # console lines and SIGUSR1, in the order given
                if command == "hold":
                    print("famdq fly: hold at the current point (land or Ctrl-C lands from there)", file=sys.stderr)
                    controller.request_hold()
                elif command == "land":
                    print("famdq fly: landing (operator)", file=sys.stderr)
                    controller.request_land()
                    if not state["land_sent"]:
                        state["land_sent"], state["land_t"] = True, now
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
            if state["kill_t"] is not None and (now - state["kill_t"] >= KILL_FLUSH_S or operator.presses >= 3):
                outcome = "killed"             # a third Ctrl-C does not wait for the disarm confirmations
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

        set_callback = getattr(mocap, "set_frame_callback", None)
        gc_pacer.start()
        if mode == "mocap" and set_callback is not None:
            # tick on the reader thread as the frame arrives: no wake-up of this thread on the path
            run_on_input(step, clock, timing, should_stop, is_new, set_callback)
        elif mode == "mocap":
            run_data_synced(step, clock, timing, should_stop, is_new,
                            wait_new=wait_new if wait_frame is not None else None)
        else:
            run_fixed_rate(step, clock, timing, should_stop)
        finished = bool(getattr(controller, "finished", False))
        unconfirmed = getattr(getattr(controller, "supervisor", None), "disarm_unconfirmed", ())
        if not finished:
            down = "disarm NOT confirmed by both modules"
        elif unconfirmed:
            down = " and ".join(f"module{i + 1}" for i in unconfirmed) + " NOT confirmed disarmed (link lost)"
        else:
            down = "both disarmed"
        if state["kill_t"] is not None:
            outcome = f"killed by the operator: {down}"
        elif operator.presses or operator.taken:
            outcome = f"interrupted by the operator: {'landed, ' if finished and state['ever_armed'] else ''}{down}"
        elif finished and not outcome:
            code = EXIT_OK if getattr(controller, "mission_completed", True) else EXIT_RUNTIME
            if code == EXIT_OK:
                outcome = "mission flown, landed, both disarmed"
            else:
                errors = [e.text for e in getattr(controller, "events", ()) if e.level == "error"]
                why = f": {errors[-1]}" if errors else ""
                outcome = (f"{'landed' if state['ever_armed'] else 'stopped before take-off'} without completing "
                           f"the mission (phase {controller.phase}){why}")
        elif outcome == "duration reached":
            outcome = f"--duration reached: {'landed, ' if finished and state['ever_armed'] else ''}{down}"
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
        gc_pacer.stop()
        operator.restore()
        operator.stop_console()
        report = timing.report()
        cpu_fraction = math.nan
        if cpu:
            wall_s = clock.now_s() - cpu["t0_s"]
            cpu_fraction = (time.process_time() - cpu["cpu0_s"]) / wall_s if wall_s > 0 else math.nan
        mocap_latency = latency.report()
        summary = {"outcome": outcome, "exit_code": code, "loop": report.as_dict(), "cpu_fraction": cpu_fraction,
                   "mocap_to_setpoint": mocap_latency, "loop_mode": loop_mode, "gc": gc_pacer.report(),
                   "cpus": sorted(cpus) if cpus is not None else None,
                   "sitl_cpus": sorted(sitl_cpus) if sitl_cpus is not None and child_cmd is not None else None,
                   "links": {link.name: link_summary(link) for link in links},
                   "phase": getattr(controller, "phase", None),
                   "events": [f"{e.t_s:.3f} {e.level} {e.kind}: {e.text}" for e in getattr(controller, "events", ())][-50:]}
        if timing.ticks:
            print(f"famdq fly: {report.text()}; CPU {100 * cpu_fraction:.0f} % of a core "
                  f"(threads included)", file=sys.stderr)
        if mocap_latency.get("samples"):
            print(f"famdq fly: mocap frame received → setpoints written: median "
                  f"{mocap_latency['median_s'] * 1e6:.0f} µs, p99 {mocap_latency['p99_s'] * 1e6:.0f} µs, "
                  f"p99.9 {mocap_latency['p999_s'] * 1e6:.0f} µs, max {mocap_latency['max_s'] * 1e6:.0f} µs "
                  f"({mocap_latency['samples']} frames; waiting for the tick: median "
                  f"{mocap_latency['wait_median_s'] * 1e6:.0f} µs, p99 {mocap_latency['wait_p99_s'] * 1e6:.0f} µs; "
                  f"to the tick's end: median {mocap_latency.get('tick_end_median_s', math.nan) * 1e6:.0f} µs, p99 "
                  f"{mocap_latency.get('tick_end_p99_s', math.nan) * 1e6:.0f} µs)", file=sys.stderr)
        print(f"famdq fly: {outcome or 'stopped'}", file=sys.stderr)
        if telemetry is not None:
            _telemetry_event(telemetry, clock.now_s(), "info", "loop",
                             f"{report.text()}; CPU {100 * cpu_fraction:.0f} % of a core")
            try:
                summary["telemetry"] = telemetry.close()
            except Exception as exc:  # a sink that fails at close: report, still exit cleanly
                summary["telemetry"] = {"error": repr(exc)}
        if profiler is not None:
            try:
                profiler.dump_stats(os.environ[PROFILE_ENV])
            except OSError as exc:
                print(f"famdq fly: cannot write {PROFILE_ENV}={os.environ[PROFILE_ENV]}: {exc.strerror or exc}",
                      file=sys.stderr)
        if args.summary_json:
            try:
                Path(args.summary_json).write_text(json.dumps(summary, indent=2, default=str), encoding="utf-8")
            except OSError as exc:             # the flight is over; a log that cannot be written is reported
                print(f"famdq fly: cannot write --summary-json {args.summary_json}: {exc.strerror or exc}",
                      file=sys.stderr)
        if mocap is not None:
            try:
                mocap.close()
            except Exception as exc:           # shutting down: report, keep closing the rest
                print(f"famdq fly: mocap close: {exc!r}", file=sys.stderr)
        for link in links:
            link.close()
        stop_child(child)


def register(subparsers) -> None:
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
    p.add_argument("--sync-mocap", action="store_true",
                   help="tick on each new mocap frame (fallback tick after 1.5 periods without one) instead of "
                        "a fixed grid: the frame's age at the setpoints drops from up to a period to one tick's "
                        "work. The default when the mocap streams at ≥ 95 %% of --rate (measured over its first "
                        "frames before the loop starts)")
    p.add_argument("--fixed-rate", action="store_true",
                   help="tick on the fixed --rate grid even when the mocap is fast enough to tick on")
    p.add_argument("--rt-priority", type=int, metavar="PRIO",
                   help="run the loop (and the mocap reader, and --sitl's child) at SCHED_FIFO priority PRIO "
                        "(1..99; needs root or CAP_SYS_NICE, as `chrt -f PRIO` would): a busy machine's scheduler "
                        "is otherwise the tail of the mocap→setpoint latency")
    p.add_argument("--cpus", metavar="LIST",
                   help="pin this process (the loop and every thread it starts) to these CPUs, e.g. 1 or 2-3, and "
                        "--sitl's child to the remaining ones: a SITL on the same CPU, woken by the setpoints, "
                        "preempts the tick (measured: in 4.5 %% of the ticks); no privilege needed")
    p.add_argument("--connect-timeout", type=float, default=30.0, metavar="S",
                   help="--sitl: wait this long for both modules' heartbeats (default 30)")
    p.add_argument("--summary-json", metavar="FILE", help="write loop and link statistics here at exit")
    p.add_argument("--rerun", metavar="TARGET", help="telemetry: FILE.rrd, spawn, connect [URL], serve[:HOST[:PORT[:WEB]]], "
                                                      "none (default: no Rerun telemetry)")
    p.add_argument("--tlog", metavar="FILE", help="MAVLink log of both links (QGroundControl .tlog)")
    p.add_argument("--telemetry-hz", type=float, metavar="HZ", help="Rerun frame rate (default 50; events always)")
    p.set_defaults(handler=run)
