"""`famdq fly`: bad flags and files exit 2 naming what was wrong (and nothing flies); the mocap spec parser;
the --sitl command line; the real-time loop's measured rate, lateness, overruns and skipped slots."""

import math
import socket
import sys

import pytest

from famdq_link import cli
from famdq_link.clock import SimClock, WallClock
from famdq_link.fly import FlagError, MocapSpec, parse_mocap_spec, sitl_command, apply_flags
from famdq_link.flight_config import load_flight_config
from famdq_link.link.loop_timing import LoopTiming, run_fixed_rate


def fly(argv, capsys):
    try:
        code = cli.main(["fly", *argv])
    except SystemExit as exc:                       # argparse's own errors
        code = exc.code
    return code, capsys.readouterr().err


@pytest.mark.parametrize("argv, needle", [
    (["--rate", "5"], "--rate: 5 Hz is outside 20..1000 Hz"),
    (["--rate", "fast"], "--rate"),
    (["--duration", "-1"], "--duration"),
    (["--rerun", "serve:127.0.0.1:notaport"], "--rerun: bad telemetry target"),
    (["--telemetry-hz", "0"], "--telemetry-hz"),
    (["--mocap", "kinect:1.2.3.4"], "--mocap: 'kinect:1.2.3.4' is not a mocap source"),
    (["--mocap", "natnet:localhost"], "must be an IP address literal"),
    (["--mocap", "natnet:127.0.0.1:99999"], "must be 1..65535"),
    (["--module1", "bogus:thing"], "--module1: bad MAVLink connection string 'bogus:thing'"),
    (["--module1", "udpin:127.0.0.1:14600", "--module2", "udpin:127.0.0.1:14600"], "--module2: must differ"),
    (["--signing-key", "/nonexistent/key.hex"], "--signing-key: no such file"),
    (["--sitl", "--module1", "tcp:127.0.0.1:5760"], "--sitl: module1 connection 'tcp:127.0.0.1:5760' must be udpin"),
    (["--sitl", "--mocap", "vrpn:127.0.0.1"], "--sitl: the SITL serves an OptiTrack NatNet stream"),
    (["--sync-mocap", "--fixed-rate"], "--fixed-rate: contradicts --sync-mocap"),
    (["--rt-priority", "0"], "--rt-priority: 0 must be a SCHED_FIFO priority 1..99"),
    (["--module1", "/dev/ttyUSB0,57600"], "--module1: 57600 baud carries 5.8 kB/s; module1's stream needs ≈ 29.0 kB/s"),
    (["--module2", "/dev/ttyUSB1,230400"], "--module2: 230400 baud carries 23.0 kB/s; module2's stream needs ≈ 26.8"),
])
def test_bad_flags_exit_2_naming_the_flag(argv, needle, capsys):
    code, err = fly(argv, capsys)
    assert code == 2
    assert needle in err


def test_bad_files_exit_2_naming_file_and_key(tmp_path, capsys):
    cfg = tmp_path / "flight.toml"
    cfg.write_text('[module1]\nconnection = "udpin:127.0.0.1:14541"\nsystem_id = 1\n'
                   '[module2]\nconnection = "udpin:127.0.0.1:14542"\nsystem_id = 2\n'
                   '[rates]\ncontroller_hz = "fast"\n')
    code, err = fly(["--config", str(cfg)], capsys)
    assert code == 2 and str(cfg) in err and "rates.controller_hz" in err

    key = tmp_path / "key.hex"
    key.write_text("not hex at all")
    code, err = fly(["--signing-key", str(key)], capsys)
    assert code == 2 and str(key) in err and "64 hex digits" in err

    mission = tmp_path / "mission.toml"
    mission.write_text('kind = "spiral"\n')
    code, err = fly(["--mission", str(mission)], capsys)
    assert code == 2 and str(mission) in err and "kind" in err


def test_a_serial_link_too_slow_for_the_configured_stream_is_refused_by_config_file_and_key(tmp_path, capsys):
    cfg = tmp_path / "flight.toml"
    cfg.write_text('[module1]\nconnection = "udpin:127.0.0.1:14541"\nsystem_id = 1\n'
                   '[module2]\nconnection = "/dev/ttyUSB1,115200"\nsystem_id = 2\n')
    code, err = fly(["--config", str(cfg)], capsys)
    assert code == 2 and f"{cfg}: module2.connection: 115200 baud carries 11.5 kB/s" in err, err
    # the same radio with the rates lowered to what it carries: accepted (the check, not the device)
    import argparse
    args = argparse.Namespace(module1=None, module2=None, mocap=None, signing_key=None, rate=20.0, duration=None)
    flown = apply_flags(load_flight_config(str(cfg)), args)
    assert flown.module2.connection == "/dev/ttyUSB1,115200" and flown.rates.setpoint_hz == 20.0


def test_nothing_opens_on_bad_input(capsys):
    # Hold a port: if fly opened its link before validating, it would fail with exit 1, not 2.
    held = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    held.bind(("127.0.0.1", 0))
    try:
        port = held.getsockname()[1]
        code, err = fly(["--module1", f"udpin:127.0.0.1:{port}", "--rate", "2000"], capsys)
        assert code == 2 and "--rate" in err
    finally:
        held.close()


@pytest.mark.parametrize("text, spec", [
    ("natnet:127.0.0.1", MocapSpec("optitrack", "127.0.0.1", 1510)),
    ("natnet:10.0.0.5:1600", MocapSpec("optitrack", "10.0.0.5", 1600)),
    ("vicon:192.168.1.2", MocapSpec("vicon", "192.168.1.2", 0)),
    ("qualisys:192.168.1.3:22223", MocapSpec("qualisys", "192.168.1.3", 22223)),
    ("vrpn:tracker.local", MocapSpec("vrpn", "tracker.local", 0)),
    ("mavlink-odometry:udpin:127.0.0.1:14550", MocapSpec("mavlink-odometry", "udpin:127.0.0.1:14550", 0)),
])
def test_parse_mocap_spec(text, spec):
    assert parse_mocap_spec(text) == spec


def test_sitl_command_mirrors_our_endpoints(tmp_path):
    class Args:
        module1, module2, mocap, signing_key, rate, duration = (
            "udpin:127.0.0.1:15541", "udpin:127.0.0.1:15542", "natnet:127.0.0.1:16510", None, 100.0, None)
        sitl_config = None
    cfg = apply_flags(load_flight_config(), Args)
    assert cfg.rates.controller_hz == 100.0 and cfg.rates.setpoint_hz == 100.0
    cmd = sitl_command(cfg, Args)
    assert cmd[:5] == [sys.executable, "-m", "famdq_link.cli", "sitl", "serve"]
    assert cmd[5:] == ["--module1", "udpout:127.0.0.1:15541", "--module2", "udpout:127.0.0.1:15542",
                       "--mocap-port", "16510"]


# ---- the fixed-rate loop -----------------------------------------------------------------------

class SteppedClock(SimClock):
    """A simulated clock whose sleep_until jumps (plus a scripted wake-up delay)."""

    def __init__(self, wake_delay_s=0.0):
        super().__init__(0.0)
        self.wake_delay_s = wake_delay_s

    def sleep_until(self, t_s):
        if t_s > self.now_s():
            self.set(t_s)
        self.advance(self.wake_delay_s)


def test_loop_on_schedule_measures_rate_and_lateness():
    clock = SteppedClock(wake_delay_s=0.0002)
    timing = LoopTiming(200.0)
    run_fixed_rate(lambda: clock.advance(0.001), clock, timing, lambda: False, max_ticks=400)
    r = timing.report()
    assert r.ticks == 400 and r.overruns == 0 and r.skipped == 0
    assert r.rate_hz == pytest.approx(200.0, rel=1e-6)
    assert r.lateness_median_s == pytest.approx(0.0002, abs=1e-9)
    assert r.tick_p99_s == pytest.approx(0.001, abs=1e-9)


def test_loop_overrun_skips_slots_instead_of_bursting():
    clock = SteppedClock()
    timing = LoopTiming(100.0)                     # 10 ms period
    works = iter([0.001] * 5 + [0.035] + [0.001] * 5)
    starts = []

    def step():
        starts.append(clock.now_s())
        clock.advance(next(works))
    run_fixed_rate(step, clock, timing, lambda: False, max_ticks=11)
    r = timing.report()
    assert r.overruns == 1
    assert r.skipped == 3                          # the 35 ms tick covered slots 6, 7, 8
    assert starts[6] == pytest.approx(0.090)       # next start on the grid, not a burst at 0.085
    assert all(b - a >= 0.01 - 1e-12 for a, b in zip(starts, starts[1:]))


def test_loop_stops_on_request_and_runs_on_the_wall_clock():
    clock = WallClock()
    timing = LoopTiming(200.0)
    t_end = clock.now_s() + 0.3
    run_fixed_rate(lambda: None, clock, timing, lambda: clock.now_s() >= t_end)
    r = timing.report()
    # Generous bounds: the machine is shared; this checks the loop paces itself, not the OS.
    assert 3 <= r.ticks <= 62                     # never faster than the rate; slower only on a starved machine
    assert r.rate_hz < 210.0
    assert r.lateness_median_s >= 0.0


def test_loop_rejects_bad_rate():
    with pytest.raises(ValueError, match="positive"):
        LoopTiming(0.0)
    with pytest.raises(ValueError):
        LoopTiming(math.nan)


def test_sitl_child_that_fails_gives_exit_1(tmp_path, capsys, monkeypatch):
    """With --sitl, a SITL that dies before the modules answer is a run-time failure (exit 1), cleaned up."""
    import famdq_link.fly as fly_mod
    monkeypatch.setattr(fly_mod, "sitl_command",
                        lambda cfg, args: [sys.executable, "-c", "import sys; sys.exit(3)"])
    ports = []
    for _ in range(2):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        ports.append(s.getsockname()[1])
        s.close()
    summary = tmp_path / "summary.json"
    code, err = fly(["--sitl", "--module1", f"udpin:127.0.0.1:{ports[0]}", "--module2", f"udpin:127.0.0.1:{ports[1]}",
                     "--connect-timeout", "20", "--summary-json", str(summary)], capsys)
    assert code == 1
    assert "the SITL exited with code 3" in err
    assert summary.is_file()



# ---- the real-time process against two emulated PX4 modules and the emulated NatNet server ---------

def _free_udp_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.fixture
def make_rig(tmp_path):
    """Two ModuleFCs (FCRunner thread, vehicle standing still) and a NatNet server with the vehicle on the
    ground; `famdq fly` runs as its own process against them (UDP, or a pseudo-terminal radio for module-1;
    optionally signed)."""
    import subprocess
    import time
    from famdq_link.clock import WallClock
    from famdq_link.vehicle import load_vehicle
    from famdq_sitl.fc_runner import FCRunner
    from famdq_sitl.module_fc import ModuleFC
    from famdq_sitl.natnet_server import NatNetServer
    from famdq_sitl.ptylink import PtyPair
    cleanup = []

    def make(signing=False, pty_module1=False):
        vehicle = load_vehicle()
        L = vehicle.geometry.arm_length_m
        level = [1.0, 0.0, 0.0, 0.0]
        bodies = {"frame": ([0.0, 0.0, 0.0], level), "module1": ([0.0, -L, 0.0], level),
                  "module2": ([0.0, L, 0.0], level), "end_effector": ([0.0, 0.0, 0.0], level)}
        server = NatNetServer("127.0.0.1", 0, _free_udp_port(), rate_hz=120.0, get_bodies=lambda t: bodies,
                              body_names=list(bodies)).start()
        cleanup.append(server.stop)
        key, key_args = None, []
        if signing:
            key = bytes(range(100, 132))
            (tmp_path / "key.hex").write_text(key.hex())
            key_args = ["--signing-key", str(tmp_path / "key.hex")]
        ports = (_free_udp_port(), _free_udp_port())
        fc_conns = [f"udpout:127.0.0.1:{p}" for p in ports]
        fly_conns = [f"udpin:127.0.0.1:{p}" for p in ports]
        if pty_module1:
            pty = PtyPair()
            cleanup.append(pty.close)
            fc_conns[0], fly_conns[0] = pty.device_a, pty.device_b
        clock = WallClock()
        fcs = [ModuleFC(i, vehicle, conn, clock, state_dir=tmp_path / f"fc{i}", imu_noise=False, signing_key=key)
               for i, conn in zip((1, 2), fc_conns)]
        runner = FCRunner(fcs).start()
        cleanup.insert(0, runner.stop)
        cmd = [sys.executable, "-m", "famdq_link.cli", "fly", "--module1", fly_conns[0], "--module2", fly_conns[1],
               "--mocap", f"natnet:127.0.0.1:{server.command_port}", "--summary-json", str(tmp_path / "summary.json"),
               *key_args]

        def start(*extra, stdin=None):
            import os
            env = dict(os.environ, HOME=str(tmp_path / "home"))      # rerun may write under HOME
            proc = subprocess.Popen(cmd + list(extra), stderr=subprocess.PIPE, text=True, env=env, stdin=stdin)

            def stop():
                if proc.poll() is None:
                    proc.kill()
                proc.communicate(timeout=10)
            cleanup.insert(0, stop)
            return proc

        def wait_armed(proc, timeout_s=30.0):
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline and proc.poll() is None:
                if all(runner.call(lambda fc=fc: fc.armed) for fc in fcs):
                    return True
                time.sleep(0.02)
            return False
        return {"start": start, "wait_armed": wait_armed, "fcs": fcs, "summary": tmp_path / "summary.json",
                "dir": tmp_path,
                "fly_ports": [p for p, c in zip(ports, fly_conns) if c.startswith("udpin")]}

    yield make
    for fn in cleanup:
        fn()


def _finish(proc, timeout_s=45.0):
    _, err = proc.communicate(timeout=timeout_s)
    return proc.returncode, err


def _inject_bad_input(ports, stop):
    """Garbage on the wire at fly's module ports: random bytes, truncated and corrupted frames, valid frames
    from an unknown system id, NaN-filled attitude claiming to be the module (MAVLink 2, unsigned)."""
    import numpy as np
    from famdq_link.mavlink import dialect
    rng = np.random.default_rng(7)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    class Sink:
        def write(self, b):
            return len(b)
    foreign = dialect.MAVLink(Sink(), srcSystem=7, srcComponent=1)
    spoof = [dialect.MAVLink(Sink(), srcSystem=i, srcComponent=1) for i in (1, 2)]
    try:
        while not stop.is_set():
            for k, port in enumerate(ports):
                good = spoof[k].attitude_quaternion_encode(1, 1, 0, 0, 0, 0, 0, 0).pack(spoof[k])
                bad_crc = bytearray(good)
                bad_crc[-1] ^= 0x55
                frames = [rng.integers(0, 256, 64, dtype=np.uint8).tobytes(), good[:9], bytes(bad_crc),
                          foreign.heartbeat_encode(2, 12, 0x81, 6 << 16, 4).pack(foreign),
                          spoof[k].attitude_quaternion_encode(2, float("nan"), 0, 0, 0, 0, 0, 0).pack(spoof[k])]
                for f in frames:
                    sock.sendto(f, ("127.0.0.1", port))
            stop.wait(0.05)
    finally:
        sock.close()


@pytest.mark.parametrize("signing, pty_module1", [(False, False), (True, True)],
                         ids=["udp+bad-input", "signed+pty"])
def test_fly_process_arms_both_and_lands_at_duration(make_rig, signing, pty_module1):
    import json
    import threading
    rig = make_rig(signing=signing, pty_module1=pty_module1)
    proc = rig["start"]("--duration", "3")      # lands before the stand-in vehicle (no physics) trips "cannot lift off"
    stop = threading.Event()
    injector = None
    if not signing:
        injector = threading.Thread(target=_inject_bad_input, args=(rig["fly_ports"], stop), daemon=True)
        injector.start()
    try:
        assert rig["wait_armed"](proc), "both modules armed by famdq fly"
        code, err = _finish(proc)
    finally:
        stop.set()
        if injector is not None:
            injector.join(5)
    assert code == 1 and "--duration reached: landed, both disarmed" in err, err   # mission not completed: 1
    assert "phase: disarm → done" in err, err
    assert not any(fc.armed for fc in rig["fcs"])
    s = json.loads(rig["summary"].read_text())
    assert s["loop"]["ticks"] > 100 and 20.0 < s["loop"]["rate_hz"] < 210.0   # loose: shared, loaded machine
    for name in ("module1", "module2"):
        link = s["links"][name]
        c = link["counters"]
        assert link["received"] > 50 and link["rtt_mean_s"] < 1.0 and c.get("handler_error", 0) == 0
        if injector is None:
            assert link["lost"] == 0 and c.get("foreign", 0) == 0 and c.get("bad_frame", 0) == 0
            assert c.get("unsigned_dropped", 0) == 0 and c.get("bad_signature", 0) == 0
        else:                                  # the garbage was seen, counted, and never acted on
            assert c["bad_frame"] > 10 and c["foreign"] > 10 and c["nonfinite"] > 10, c
    for fc in rig["fcs"]:
        assert fc.counters["rx_setpoints"] > 50 and fc.counters["rx_ff"] > 50
        assert fc.counters["rx_unsigned_dropped"] == 0 and fc.counters["rx_nonfinite"] == 0


def test_fly_process_ctrl_c_lands_and_second_ctrl_c_kills(make_rig):
    """Also: telemetry (the Rerun recording and the .tlog of both links) and the mocap-synced loop."""
    import json
    import signal
    import time
    rig = make_rig()
    rrd, tlog = rig["dir"] / "out" / "flight.rrd", rig["dir"] / "out" / "flight.tlog"
    proc = rig["start"]("--rerun", str(rrd), "--tlog", str(tlog), "--sync-mocap", "--rate", "250")
    assert rig["wait_armed"](proc)
    proc.send_signal(signal.SIGINT)
    time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    code, err = _finish(proc)
    assert code == 1
    assert "landing (Ctrl-C again to kill)" in err and "kill: disarming both modules" in err, err
    assert "killed by the operator: both disarmed" in err
    assert not any(fc.armed for fc in rig["fcs"]), err
    summary = json.loads(rig["summary"].read_text())
    assert summary["mocap_to_setpoint"]["samples"] > 20 and summary["mocap_to_setpoint"]["median_s"] < 0.1
    assert summary["mocap_to_setpoint"]["p99_s"] <= summary["mocap_to_setpoint"]["p999_s"]
    # collections ran between ticks (≈ 1 s of 250 Hz ticks allocates far past gen 0's threshold of 700)
    assert summary["gc"]["gen0"] + summary["gc"]["gen1"] + summary["gc"]["gen2"] > 0, summary["gc"]
    tel = summary["telemetry"]
    assert tel["errors"] == 0 and tel["sink"]["frames_logged"] > 10 and tel["sink"]["events_logged"] > 5
    assert rrd.stat().st_size > 1000
    os_env_mavlink20()
    from pymavlink import mavutil
    log = mavutil.mavlink_connection(str(tlog))
    seen = set()
    while (msg := log.recv_match()) is not None:
        seen.add((msg.get_type(), msg.get_srcSystem()))
    log.close()
    assert {("SET_ATTITUDE_TARGET", 245), ("COMMAND_LONG", 245), ("HEARTBEAT", 1), ("HEARTBEAT", 2),
            ("ATTITUDE_QUATERNION", 2)} <= seen


def test_fly_process_operator_console_holds_then_lands(make_rig):
    """Operator commands on fly's stdin while it flies: a typo is answered and changes nothing, `hold` and
    SIGUSR1 hold at the current point, `land` lands (a stand-in vehicle: no physics, the phases are the
    supervisor's; the hold comes before its "cannot lift off" would)."""
    import signal
    import subprocess
    import threading
    import time
    rig = make_rig()
    proc = rig["start"]("--duration", "20", stdin=subprocess.PIPE)
    lines, seen = [], threading.Event()

    def read():                                    # stderr as it comes (the pipe must not fill up)
        for line in proc.stderr:
            lines.append(line)
            seen.set()
    reader = threading.Thread(target=read, daemon=True)
    reader.start()

    def wait_for(text, timeout_s=20.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and proc.poll() is None:
            if any(text in line for line in lines):
                return True
            seen.wait(0.05)
            seen.clear()
        return any(text in line for line in lines)
    assert wait_for("operator commands on stdin"), "".join(lines)
    assert wait_for("→ takeoff"), "".join(lines)   # before take-off any operator request aborts the start
    proc.stdin.write("takeoff please\nhold\n")
    proc.stdin.flush()
    assert wait_for("hold at the current point (land or Ctrl-C"), "".join(lines)
    assert wait_for("operator: hold at the current point"), "".join(lines)      # the supervisor's event
    assert any("unknown operator command 'takeoff please'" in line for line in lines)
    proc.send_signal(signal.SIGUSR1)                # the same from another terminal
    deadline = time.monotonic() + 10.0
    while sum("operator: hold at the current point" in line for line in lines) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert sum("operator: hold at the current point" in line for line in lines) >= 2, "".join(lines)
    proc.stdin.write("land\n")
    proc.stdin.flush()
    proc.wait(timeout=45)                          # stdin stays open: the rig's clean-up closes it
    reader.join(5)
    err = "".join(lines)
    assert proc.returncode == 1 and "landing (operator)" in err and "operator: land now" in err, err
    assert "interrupted by the operator: landed, both disarmed" in err, err
    assert "Fatal Python error" not in err, err    # the console's reader thread blocked on stdin at exit
    assert not any(fc.armed for fc in rig["fcs"]), err


def os_env_mavlink20():
    import os
    os.environ["MAVLINK20"] = "1"


def test_data_synced_loop_ticks_on_new_frames_and_falls_back_without():
    from famdq_link.link.loop_timing import run_data_synced
    clock = SteppedClock()
    timing = LoopTiming(250.0)                    # 4 ms period: fallback after 6 ms, never faster than 2 ms
    frame_times = [0.0041 * k for k in range(1, 25)]   # 244 Hz frames until ~0.098 s, then the mocap stops
    state = {"used": 0}

    def is_new():
        return sum(1 for t in frame_times if t <= clock.now_s()) > state["used"]
    starts = []

    def step():
        starts.append(clock.now_s())
        state["used"] = sum(1 for t in frame_times if t <= clock.now_s())
        clock.advance(0.0003)
    run_data_synced(step, clock, timing, lambda: clock.now_s() > 0.15, is_new, poll_s=0.0001)
    synced = [t for t in starts if t <= frame_times[-1] + 1e-9][1:]
    # each tick starts within one poll interval of its frame
    for t in synced:
        nearest = max(f for f in frame_times if f <= t + 1e-12)
        assert 0.0 <= t - nearest <= 0.0001 + 1e-9
    assert len(synced) >= 22
    gaps = [b - a for a, b in zip(starts, starts[1:]) if a > frame_times[-1] + 0.001]
    assert gaps and all(g == pytest.approx(0.006, abs=1e-9) for g in gaps)   # fallback at 1.5 periods
    assert timing.report().lateness_max_s <= 1e-9


def test_fly_process_with_nobody_answering_exits_1_with_the_reason(tmp_path):
    import subprocess
    ports = (_free_udp_port(), _free_udp_port())
    cfg = tmp_path / "flight.toml"
    cfg.write_text(f'[module1]\nconnection = "udpin:127.0.0.1:{ports[0]}"\nsystem_id = 1\n'
                   f'[module2]\nconnection = "udpin:127.0.0.1:{ports[1]}"\nsystem_id = 2\n'
                   '[preflight]\ntimeout_s = 1.0\n')
    proc = subprocess.run([sys.executable, "-m", "famdq_link.cli", "fly", "--config", str(cfg),
                           "--mocap", f"natnet:127.0.0.1:{_free_udp_port()}"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert "stopped before take-off" in proc.stderr and "no heartbeat from module1 and module2" in proc.stderr


def test_cpus_flag_parses_lists_and_refuses_what_cannot_be_had():
    import os

    from famdq_link.link.fly_setup import FlagError, other_cpus, parse_cpus
    allowed = sorted(os.sched_getaffinity(0))
    first = allowed[0]
    assert parse_cpus("--cpus", str(first)) == {first}
    assert parse_cpus("--cpus", f"{first}-{first}") == {first}
    assert parse_cpus("--cpus", ",".join(map(str, allowed))) == set(allowed)
    assert other_cpus(None) is None and other_cpus(set(allowed)) is None
    assert other_cpus({first}) == set(allowed) - {first} or (len(allowed) == 1 and other_cpus({first}) is None)
    for bad, why in (("x", "not a CPU list"), ("1-", "not a CPU list"), ("", "not a CPU list"),
                     (f"{first + 1}-{first}", "runs backwards"), (str(max(allowed) + 1000), "not available")):
        with pytest.raises(FlagError, match=why) as info:
            parse_cpus("--cpus", bad)
        assert info.value.flag == "--cpus"


def test_cpus_pins_the_fly_process_and_reports_it(tmp_path):
    """--cpus N: every thread of the process on CPU N (read back from /proc), written in the summary; a bad
    list exits 2 naming the flag; the SITL child's preexec pins it to the others (checked on a child)."""
    import json
    import os
    import subprocess
    import time

    from famdq_link.link.fly_setup import other_cpus
    cpu = sorted(os.sched_getaffinity(0))[-1]
    ports = (_free_udp_port(), _free_udp_port())
    cfg = tmp_path / "flight.toml"
    cfg.write_text(f'[module1]\nconnection = "udpin:127.0.0.1:{ports[0]}"\nsystem_id = 1\n'
                   f'[module2]\nconnection = "udpin:127.0.0.1:{ports[1]}"\nsystem_id = 2\n'
                   '[preflight]\ntimeout_s = 1.0\n')
    summary = tmp_path / "s.json"
    proc = subprocess.Popen([sys.executable, "-m", "famdq_link.cli", "fly", "--config", str(cfg), "--cpus", str(cpu),
                             "--mocap", f"natnet:127.0.0.1:{_free_udp_port()}", "--summary-json", str(summary)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    last = {}                                                   # thread id → its affinity when last seen
    try:
        t_end = time.monotonic() + 30.0
        while proc.poll() is None and time.monotonic() < t_end:
            try:
                tids = os.listdir(f"/proc/{proc.pid}/task")
            except OSError:
                break
            for tid in tids:
                try:
                    last[tid] = os.sched_getaffinity(int(tid))
                except OSError:
                    continue
            time.sleep(0.02)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    assert proc.returncode == 1, err                            # nobody answers: stops before take-off
    # seen before the flags were read, the interpreter runs anywhere; every thread ends up pinned, the mocap
    # reader (started after the pinning) included
    assert len(last) >= 2 and all(mask == {cpu} for mask in last.values()), last
    assert json.loads(summary.read_text())["cpus"] == [cpu]
    bad = subprocess.run([sys.executable, "-m", "famdq_link.cli", "fly", "--cpus", "9999"], capture_output=True,
                         text=True, timeout=60)
    assert bad.returncode == 2 and "--cpus" in bad.stderr and "9999" in bad.stderr
    rest = other_cpus({cpu})
    if rest is not None:                                        # what --sitl's child gets (fly.run's preexec)
        out = subprocess.run([sys.executable, "-c", "import os; print(sorted(os.sched_getaffinity(0)))"],
                             preexec_fn=lambda: os.sched_setaffinity(0, rest), capture_output=True, text=True,
                             timeout=60)
        assert out.stdout.strip() == str(sorted(rest))


def test_fly_sitl_starts_the_bundled_sitl_and_stops_it(tmp_path):
    """--sitl: `famdq sitl serve` runs as a child on our endpoints, both modules answer, and it is stopped
    (its final report printed, its NatNet port released) when fly exits."""
    import os
    import subprocess
    ports = [_free_udp_port(), _free_udp_port()]
    for _ in range(20):                                   # NatNet needs the command port and the next one
        natnet = _free_udp_port()
        try:
            probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            probe.bind(("127.0.0.1", natnet + 1))
            probe.close()
            break
        except OSError:
            probe.close()
    env = dict(os.environ, HOME=str(tmp_path))
    proc = subprocess.run([sys.executable, "-m", "famdq_link.cli", "fly", "--sitl",
                           "--module1", f"udpin:127.0.0.1:{ports[0]}", "--module2", f"udpin:127.0.0.1:{ports[1]}",
                           "--mocap", f"natnet:127.0.0.1:{natnet}", "--duration", "1"],
                          capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path)
    err = proc.stderr
    assert proc.returncode == 1 and "--duration reached" in err, err
    assert "phase: connect → preflight (both modules answer)" in err
    assert "famdq sitl serve: ticks=" in proc.stdout + err   # the child's exit report: it was stopped cleanly
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", natnet))                       # released
    finally:
        s.close()


def test_mocap_latency_counts_each_frame_once():
    from types import SimpleNamespace as NS
    from famdq_link.fly import MocapLatency
    lat = MocapLatency()
    assert lat.report() == {"samples": 0}
    lat.on_send(None, 1.0)
    for k in range(100):
        frame = NS(frame_number=k, t_received_s=k * 0.01)
        lat.on_send(frame, k * 0.01 + 0.001 * (1 + k % 5))     # 1..5 ms after arrival
        lat.on_send(frame, k * 0.01 + 0.009)                    # the same frame again: not counted
    r = lat.report()
    assert r["samples"] == 100
    assert r["median_s"] == pytest.approx(0.003) and r["max_s"] == pytest.approx(0.005)
    assert r["p999_s"] == pytest.approx(0.005)                  # 1 sample in 1000 of 100: the largest
    assert "wait_median_s" not in r                             # no tick starts given: no split


def test_mocap_latency_splits_the_wait_for_the_tick_from_the_tick_work():
    from types import SimpleNamespace as NS
    from famdq_link.fly import MocapLatency
    lat = MocapLatency()
    for k in range(100):
        t = k * 0.01
        lat.on_send(NS(frame_number=k, t_received_s=t), t + 0.0025 + 0.0005 * (k % 2), t_start_s=t + 0.002)
    r = lat.report()
    assert r["wait_median_s"] == pytest.approx(0.002) and r["wait_p99_s"] == pytest.approx(0.002)
    assert r["work_median_s"] == pytest.approx(0.001) and r["work_p99_s"] == pytest.approx(0.001)
    assert r["p99_s"] == pytest.approx(0.003)


def test_mocap_latency_reports_the_tick_end_beside_the_send():
    """With each tick's end given, tick_end_* is arrival → end of tick (work after the send included)."""
    from types import SimpleNamespace as NS
    from famdq_link.fly import MocapLatency
    lat = MocapLatency()
    for k in range(100):
        t = k * 0.01
        lat.on_send(NS(frame_number=k, t_received_s=t), t + 0.001, t_start_s=t + 0.0002, t_end_s=t + 0.0015 + 0.001 * (k == 7))
    r = lat.report()
    assert r["median_s"] == pytest.approx(0.001) and r["tick_end_median_s"] == pytest.approx(0.0015)
    assert r["tick_end_p99_s"] == pytest.approx(0.0025)          # the one slow end is the 99th percentile of 100
    lat = MocapLatency()
    lat.on_send(NS(frame_number=1, t_received_s=0.0), 0.001, t_start_s=0.0)
    assert "tick_end_median_s" not in lat.report()


class _FakeController:
    """Stands in for CentralController to check fly's exit-code mapping (the real one is exercised above)."""

    def __init__(self, vehicle, gains, config, links, mocap, clock, mission, telemetry=None):
        self.links, self.clock, self.ticks = links, clock, 0
        self.events, self.counters, self.phase = [], {"setpoints_sent": 0}, "track"
        self.completed = _FakeController.completes

    completes = True

    def step(self):
        self.ticks += 1
        if self.ticks == 20:
            self.phase = "done" if self.completed else "aborted"

    @property
    def finished(self):
        return self.ticks >= 20

    @property
    def mission_completed(self):
        return self.completed and self.phase == "done"

    def request_land(self):
        pass

    def request_kill(self):
        pass


class _NoMocap:
    """A mocap source that never has a frame (the loop then ticks on the grid)."""

    def start(self):
        pass

    def latest(self):
        return None

    def close(self):
        pass


@pytest.mark.parametrize("completes, code, text", [(True, 0, "mission flown, landed, both disarmed"),
                                                   (False, 1, "stopped before take-off without completing")])
def test_exit_code_follows_the_controllers_verdict(monkeypatch, capsys, completes, code, text):
    import famdq_link.flight as flight
    import famdq_link.fly as fly_mod

    monkeypatch.setattr(flight, "CentralController", _FakeController)
    monkeypatch.setattr(_FakeController, "completes", completes)
    monkeypatch.setattr(fly_mod, "build_mocap", lambda cfg, clock: _NoMocap())
    ports = (_free_udp_port(), _free_udp_port())
    got, err = fly(["--module1", f"udpin:127.0.0.1:{ports[0]}", "--module2", f"udpin:127.0.0.1:{ports[1]}"], capsys)
    assert got == code and text in err, err
    assert "loop: 20 ticks" in err


def test_fly_profile_env_writes_a_cprofile_of_the_ticks(monkeypatch, capsys, tmp_path):
    """FAMDQ_FLY_PROFILE=FILE: a pstats file of the controller's step() calls, one per tick."""
    import pstats

    import famdq_link.flight as flight
    import famdq_link.fly as fly_mod

    monkeypatch.setattr(flight, "CentralController", _FakeController)
    monkeypatch.setattr(fly_mod, "build_mocap", lambda cfg, clock: _NoMocap())
    out = tmp_path / "fly.prof"
    monkeypatch.setenv(fly_mod.PROFILE_ENV, str(out))
    ports = (_free_udp_port(), _free_udp_port())
    got, err = fly(["--module1", f"udpin:127.0.0.1:{ports[0]}", "--module2", f"udpin:127.0.0.1:{ports[1]}"], capsys)
    assert got == 0, err
    calls = {fn[2]: st[1] for fn, st in pstats.Stats(str(out)).stats.items()}
    assert calls["step"] == 20                        # _FakeController.step, once per tick


def test_data_synced_loop_waits_on_the_hand_off_instead_of_polling():
    """With wait_new (the mocap reader's condition), the loop ticks on each frame without polling is_new
    while it waits, and still falls back after 1.5 periods when the frames stop."""
    frame_times = [0.0041 * k for k in range(1, 25)]
    state = {}
    starts = _synced_run(frame_times, 250.0, 0.15, step_s=0.0003, counts=state)
    synced = [t for t in starts if t <= frame_times[-1] + 1e-9][1:]
    for t in synced:                              # each tick starts at its frame's arrival exactly
        assert min(abs(t - f) for f in frame_times) < 1e-9
    assert len(synced) >= 22
    assert state["polls"] <= len(starts) + 1      # one look per tick, no polling in between
    gaps = [b - a for a, b in zip(starts, starts[1:]) if a > frame_times[-1] + 0.001]
    assert gaps and all(g == pytest.approx(0.006, abs=1e-9) for g in gaps)


class _ProbeMocap:
    """A source whose reader thread 'streams' at rate_hz on a SteppedClock (frames counted from t0)."""

    def __init__(self, clock, rate_hz, threaded=True):
        from famdq_link.mocap.source import SourceStats
        self.clock, self.rate_hz, self.stats, self.t0 = clock, rate_hz, SourceStats(), clock.now_s()
        if threaded:
            self.wait_frame = lambda after, timeout_s: True
        self._n = 0

    def tick(self):
        if self.rate_hz <= 0:
            return
        while self.t0 + self._n / self.rate_hz <= self.clock.now_s():
            self.stats.on_frame(self.t0 + self._n / self.rate_hz)
            self._n += 1


class _ProbeClock(SteppedClock):
    def __init__(self):
        super().__init__()
        self.sources = []

    def sleep_until(self, t_s):
        super().sleep_until(t_s)
        for src in self.sources:
            src.tick()


@pytest.mark.parametrize("rate_hz, threaded, mode, why", [
    (240.0, True, "mocap", "mocap at 240 Hz ≥ the 200 Hz loop rate"),
    (200.0, True, "mocap", "mocap at 200 Hz"),
    (120.0, True, "fixed", "mocap at 120 Hz < the 200 Hz loop rate"),
    (240.0, False, "fixed", "polled"),
    (0.0, True, "fixed", "no mocap rate measured within 1 s"),
])
def test_default_loop_mode_ticks_on_the_mocap_when_it_is_as_fast_as_the_loop(rate_hz, threaded, mode, why):
    from famdq_link.link.fly_setup import choose_loop_mode
    clock = _ProbeClock()
    src = _ProbeMocap(clock, rate_hz, threaded)
    clock.sources.append(src)
    got_mode, got_why = choose_loop_mode(False, False, src, clock, 200.0, probe_s=1.0)
    assert (got_mode, why in got_why) == (mode, True), got_why
    assert clock.now_s() <= 1.0 + 1e-9                     # bounded probe
    assert choose_loop_mode(True, False, src, clock, 200.0)[0] == "mocap"      # the flags decide
    assert choose_loop_mode(False, True, src, clock, 200.0)[0] == "fixed"


def test_default_loop_mode_sees_past_a_stall_in_the_first_frames():
    """240 Hz with a 100 ms stall after the 6th frame: the first 20 frames average 168 Hz (as a busy machine
    once gave, and the fixed grid was chosen); the sliding window's best within the probe is the stream's."""
    from famdq_link.link.fly_setup import choose_loop_mode
    clock = _ProbeClock()
    src = _ProbeMocap(clock, 240.0)
    times = [k / 240.0 for k in range(6)] + [0.1 + k / 240.0 for k in range(6, 400)]

    def tick():
        while src._n < len(times) and times[src._n] <= clock.now_s():
            src.stats.on_frame(times[src._n])
            src._n += 1
    src.tick = tick
    clock.sources.append(src)
    mode, why = choose_loop_mode(False, False, src, clock, 200.0, probe_s=1.0)
    assert mode == "mocap" and "mocap at 240 Hz" in why, why
    assert clock.now_s() < 0.6                              # done once the stall left the window


def test_rt_priority_is_set_for_the_process_or_says_why_not():
    """SCHED_FIFO in a child (this test process keeps its policy): either it took (root / CAP_SYS_NICE)
    or the reason is given; None leaves the scheduling alone."""
    import subprocess
    from famdq_link.link.fly_setup import set_realtime_priority
    assert set_realtime_priority(None) == ""
    code = ("import os, threading; from famdq_link.link.fly_setup import set_realtime_priority as s; why = s(7); "
            "out = []; t = threading.Thread(target=lambda: out.append(os.sched_getscheduler(0))); t.start(); t.join(); "
            "print(repr(why), os.sched_getscheduler(0) == os.SCHED_FIFO, out[0] == os.SCHED_FIFO)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    why, main_fifo, thread_fifo = r.stdout.split()
    if why == "''":
        assert main_fifo == "True" and thread_fifo == "True"   # and a thread started afterwards inherits it
    else:
        assert "SCHED_FIFO 7" in why and main_fifo == "False"


def _synced_run(frame_times, rate_hz, t_end_s, step_s=0.0002, counts=None):
    """run_data_synced on a SteppedClock, frames arriving at frame_times (s), a blocking wait_new that jumps to
    the next frame or the deadline, each step taking step_s. Returns the tick start times; `counts` (a dict)
    gets the number of is_new looks ("polls") and wait_new calls ("waits")."""
    from famdq_link.link.loop_timing import run_data_synced
    clock = SteppedClock()
    timing = LoopTiming(rate_hz)
    used = {"n": 0}
    counts = {} if counts is None else counts
    counts.update(polls=0, waits=0)

    def arrived():
        return sum(1 for t in frame_times if t <= clock.now_s() + 1e-12)

    def is_new():
        counts["polls"] += 1
        return arrived() > used["n"]

    def wait_new(deadline_s):
        counts["waits"] += 1
        nxt = [t for t in frame_times if t > clock.now_s() + 1e-12]
        if arrived() > used["n"]:
            return True
        if nxt and nxt[0] <= deadline_s:
            clock.set(nxt[0])
            return True
        clock.set(max(clock.now_s(), deadline_s))
        return False
    starts = []

    def step():
        starts.append(clock.now_s())
        used["n"] = arrived()
        clock.advance(step_s)
    run_data_synced(step, clock, timing, lambda: clock.now_s() > t_end_s, is_new, wait_new=wait_new)
    return starts


def test_data_synced_loop_serves_bunched_frames_at_once():
    """Frames in pairs 1.1 ms apart (a busy machine delivers them late, then together): the second of a pair
    is served at its arrival, not half a period after the first tick (the old bound: +1 ms here)."""
    pairs = [k * 0.0055 + d for k in range(1, 16) for d in (0.0, 0.0011)]     # 364 Hz on average
    starts = _synced_run(pairs, 250.0, 0.1)
    for f in pairs:
        tick = min(t for t in starts if t >= f - 1e-12)
        assert tick - f < 1e-6, (f, tick)


def test_data_synced_loop_rate_stays_within_twice_the_loop_rate_on_a_fast_stream():
    """A 2 kHz stream against a 200 Hz loop: ticks at most 2 × 200 Hz on average (token bucket), never
    closer than a quarter period (1.25 ms)."""
    frames = [k * 0.0005 for k in range(1, 2000)]
    starts = _synced_run(frames, 200.0, 0.9)
    window = [t for t in starts if 0.1 <= t <= 0.9]
    assert len(window) / 0.8 <= 2 * 200.0 * 1.02
    assert len(window) / 0.8 >= 200.0                 # but it does tick on the data
    assert min(b - a for a, b in zip(starts, starts[1:])) >= 0.25 / 200.0 - 1e-9
