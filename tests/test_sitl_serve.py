"""`famdq sitl serve` and `famdq fly` as separate processes over real loopback sockets (real time, short).

The SITL's module FCs send MAVLink 2 over UDP to the flier's udpin ports, its NatNet server is read by
libmotioncapture's OptiTrack client inside `famdq fly`: take-off, hover, land, both disarmed, exit 0.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

FAMDQ = [sys.executable, "-m", "famdq_link.cli"]


def free_udp_ports(n):
    socks, ports = [], []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
        ports.append(s.getsockname()[1])
    for s in socks:
        s.close()
    return ports


@pytest.fixture
def env(tmp_path):
    e = dict(os.environ, HOME=str(tmp_path))
    return e


def stop(proc, timeout_s=10.0):
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def test_serve_and_fly_over_udp_take_off_hover_land(tmp_path, env):
    p1, p2, p_mocap = free_udp_ports(3)
    serve = subprocess.Popen(FAMDQ + ["sitl", "serve", "--module1", f"udpout:127.0.0.1:{p1}",
                                      "--module2", f"udpout:127.0.0.1:{p2}", "--mocap-port", str(p_mocap),
                                      "--mocap-data-port", "0", "--duration", "90", "--quiet",
                                      "--state-dir", str(tmp_path / "state")],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        mission = tmp_path / "hover.toml"
        mission.write_text('kind = "hover"\npoint_m = [0.0, 0.0, 0.8]\nduration_s = 2.0\n')
        # A loaded test machine can starve the SITL process for a while; what this test is about is the two
        # processes and their sockets, so the mocap-staleness thresholds are relaxed here (the failsafes
        # themselves are tested in lock-step, where time cannot be starved).
        from famdq_link.flight_config import DEFAULT_FLIGHT_FILE
        config = tmp_path / "flight.toml"
        text = DEFAULT_FLIGHT_FILE.read_text()
        for old, new in (("stale_s = 0.05 ", "stale_s = 0.30 "), ("mocap_hold_s = 0.5 ", "mocap_hold_s = 3.0 ")):
            assert old in text
            text = text.replace(old, new)
        base = DEFAULT_FLIGHT_FILE.parent                      # relative paths in it are relative to its folder
        text = "\n".join(l.replace('params_file = "', f'params_file = "{base}/') if l.startswith("params_file = \"..") else l
                         for l in text.splitlines())
        config.write_text(text)
        summary = tmp_path / "fly.json"
        fly = subprocess.run(FAMDQ + ["fly", "--config", str(config), "--module1", f"udpin:127.0.0.1:{p1}", "--module2", f"udpin:127.0.0.1:{p2}",
                                      "--mocap", f"natnet:127.0.0.1:{p_mocap}", "--mission", str(mission),
                                      "--duration", "60", "--summary-json", str(summary)],
                             capture_output=True, text=True, timeout=120, env=env)
        assert fly.returncode == 0, fly.stdout + fly.stderr
        out = fly.stdout + fly.stderr
        for phase in ("takeoff", "track", "land", "done"):
            assert phase in out
        assert summary.exists() and json.loads(summary.read_text())
    finally:
        stop(serve)
    text = serve.stdout.read()
    assert "natnet_frames=" in text and "ticks=" in text, text
    assert serve.returncode == 0, text


def test_serve_refuses_bad_flags_with_exit_2(env):
    r = subprocess.run(FAMDQ + ["sitl", "serve", "--module1", "carrier-pigeon:1", "--duration", "1"],
                       capture_output=True, text=True, timeout=30, env=env)
    assert r.returncode == 2 and "--module1" in r.stderr
    r = subprocess.run(FAMDQ + ["sitl", "serve", "--config", "/nonexistent/scenario.toml"],
                       capture_output=True, text=True, timeout=30, env=env)
    assert r.returncode == 2 and "/nonexistent/scenario.toml" in r.stderr
