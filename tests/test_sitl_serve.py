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
    assert "sched=batch" in text, text          # by default the SITL never preempts the flier (--sched)
    assert serve.returncode == 0, text


def test_serve_refuses_bad_flags_with_exit_2(env):
    r = subprocess.run(FAMDQ + ["sitl", "serve", "--module1", "carrier-pigeon:1", "--duration", "1"],
                       capture_output=True, text=True, timeout=30, env=env)
    assert r.returncode == 2 and "--module1" in r.stderr
    r = subprocess.run(FAMDQ + ["sitl", "serve", "--config", "/nonexistent/scenario.toml"],
                       capture_output=True, text=True, timeout=30, env=env)
    assert r.returncode == 2 and "/nonexistent/scenario.toml" in r.stderr
    r = subprocess.run(FAMDQ + ["sitl", "serve", "--sched", "fastest", "--duration", "1"],
                       capture_output=True, text=True, timeout=30, env=env)
    assert r.returncode == 2 and "--sched" in r.stderr and "fastest" in r.stderr


_POLICY_PROBE = """
import os, sys
from famdq_link.link.fly_setup import sched_policy_name, yield_to_flight
if sys.argv[1] == "idle":
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
before = sched_policy_name()
why = yield_to_flight()
print(before, sched_policy_name(), repr(why))
"""


@pytest.mark.skipif(not hasattr(os, "SCHED_BATCH"), reason="Linux scheduling policies")
@pytest.mark.parametrize("start, expected", [("other", "batch"), ("idle", "idle")])
def test_yield_to_flight_moves_only_the_normal_policy_to_batch(start, expected):
    # In a child process: the policy is the process's own; the test process keeps its own.
    r = subprocess.run([sys.executable, "-c", _POLICY_PROBE, start], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == [start, expected, "''"]


def test_link_relay_polled_delays_from_the_kernel_arrival_and_holds_the_fc_side():
    """UdpLinkProxy.poll as serve drives it: a datagram read late is still delivered latency_s after it
    arrived (kernel receive stamps), and deliver_down=False keeps far → near datagrams for the owner's tick."""
    from famdq_link.clock import WallClock
    from famdq_sitl.linkemu import LinkSpec, UdpLinkProxy
    clock = WallClock()
    far = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    far.bind(("127.0.0.1", 0))
    far.settimeout(2.0)
    near = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    near.bind(("127.0.0.1", 0))
    near.settimeout(2.0)
    proxy = UdpLinkProxy(("127.0.0.1", 0), far.getsockname(), LinkSpec(latency_s=0.2), clock=clock)
    try:
        # Linux turns receive stamping on with deferred work when the first socket asks: a datagram in the
        # first moments may be stamped when read instead (seen in ~1 of 15 runs). Give it that moment.
        time.sleep(0.2)
        t_sent = clock.now_s()
        near.sendto(b"up", proxy.listen_address)
        time.sleep(0.1)                                   # the owner reads late
        due = proxy.poll()
        assert t_sent <= due - 0.2 <= t_sent + 0.05       # from the arrival, not from the late read
        while clock.now_s() < due:
            time.sleep(max(0.0, due - clock.now_s()))
        assert proxy.poll() == float("inf")
        data, relay = far.recvfrom(100)
        assert data == b"up"
        far.sendto(b"down", relay)
        time.sleep(0.25)                                  # past its latency, but held for the owner's tick
        assert proxy.poll(deliver_down=False) == float("inf")
        near.settimeout(0.05)
        with pytest.raises(socket.timeout):
            near.recvfrom(100)
        proxy.poll()                                      # the owner's tick: delivered now
        near.settimeout(2.0)
        assert near.recvfrom(100)[0] == b"down"
        assert proxy.counters()["up"]["delivered"] == 1 and proxy.counters()["down"]["delivered"] == 1
    finally:
        proxy.close()
        far.close()
        near.close()


def _sitl_to_sinks(tmp_path, *, links=None, data_sink=False, **kwargs):
    """A RealtimeSitl (not started) whose module-i sends to a loopback UDP sink of ours (udpout), and a daemon
    thread for its run() (20 s bound). data_sink: a third socket as the NatNet data port (else a free port).
    Returns (sitl, stop event, runner thread, [sink1, sink2(, data)]), every socket with a 3 s timeout."""
    import threading
    from famdq_sitl.scenario import scenario_from_dict
    from famdq_sitl.serve import RealtimeSitl
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3 if data_sink else 2)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
        s.settimeout(3.0)
    spec = {"name": "serve", "duration_s": 3600.0, "window": {"start_s": 0.0, "end_s": 1.0}}
    if links is not None:
        spec["links"] = links
    sitl = RealtimeSitl(scenario_from_dict(spec), tuple(f"udpout:127.0.0.1:{s.getsockname()[1]}" for s in socks[:2]),
                        mocap_port=0, mocap_data_port=socks[2].getsockname()[1] if data_sink else 0,
                        state_dir=tmp_path / "state", **kwargs)
    stop = threading.Event()
    return sitl, stop, threading.Thread(target=sitl.run, args=(stop, 20.0), daemon=True), socks


def test_realtime_sitl_runs_natnet_and_the_link_relays_on_its_one_thread(tmp_path):
    """The default scenario has 10 ms links (two relays) and a 240 Hz mocap: all of it is served by run()'s
    thread — no thread of their own — and both still work (NatNet frames reach a client; FC heartbeats
    come through the relays)."""
    import struct
    import threading
    before = set(threading.enumerate())
    sitl, stop, runner, (sink1, sink2, data) = _sitl_to_sinks(tmp_path, data_sink=True)
    try:
        sitl.start()
        assert len(sitl.delay_lines) == 2
        runner.start()
        time.sleep(0.2)
        assert set(threading.enumerate()) - before == {runner}
        cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        cmd.bind(("127.0.0.1", 0))
        cmd.sendto(struct.pack("<HH", 0, 0), ("127.0.0.1", sitl.natnet.command_port))   # NAT_CONNECT
        frames = 0
        deadline = time.monotonic() + 5.0
        while frames < 20 and time.monotonic() < deadline:
            frames += struct.unpack_from("<H", data.recvfrom(65535)[0])[0] == 7            # NAT_FRAMEOFDATA
        cmd.close()
        assert frames >= 20
        for sink in (sink1, sink2):
            assert sink.recvfrom(65535)[0][0] == 0xFD      # a MAVLink 2 frame came through the relay
    finally:
        stop.set()
        runner.join(10.0)
        report = sitl.close()
        for s in (sink1, sink2, data):
            s.close()
    assert report["ticks"] > 20 and report["natnet_frames"] >= 20


def test_realtime_sitl_link_faults_apply_on_the_fcs_own_sockets(tmp_path):
    """A scenario's link faults in serve (delay lines on the FCs' UDP sockets, no relay): module-1's 0.2 s
    latency holds its first datagram that long, module-2's loss = 1 lets nothing out; the flier's datagram to
    module-1's own address (it sees no relay) is taken in after its latency."""
    sitl, stop, runner, (sink1, sink2) = _sitl_to_sinks(
        tmp_path, links={"module1": {"latency_s": 0.2}, "module2": {"loss": 1.0}})
    try:
        sitl.start()
        line1, line2 = sitl.delay_lines
        t0 = time.monotonic()
        runner.start()
        data, fc_addr = sink1.recvfrom(65535)
        assert time.monotonic() - t0 >= 0.2 - 0.01 and data[0] == 0xFD
        assert fc_addr[1] == line1.getsockname()[1]               # straight from the FC's own socket
        sink1.sendto(b"\xfd\x00", fc_addr)
        deadline = time.monotonic() + 5.0
        while line1.counters()["down"]["delivered"] < 1 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert line1.counters()["down"]["delivered"] == 1
        sink2.settimeout(0.5)
        with pytest.raises(socket.timeout):
            sink2.recvfrom(65535)
        c2 = line2.counters()["up"]
        assert c2["sent"] > 0 and c2["dropped_loss"] == c2["sent"] and c2["delivered"] == 0
    finally:
        stop.set()
        runner.join(10.0)
        sitl.close()
        for s in (sink1, sink2):
            s.close()


def test_realtime_sitl_signs_through_the_delay_line(tmp_path):
    """With a signing key and the default 10 ms links, the FC's frames leave the delay line signed
    (MAVLink 2 incompat flag 0x01, 13-byte signature) and an unsigned command from the flier is dropped."""
    os.environ["MAVLINK20"] = "1"
    from pymavlink.dialects.v20 import common as mavlink2
    sitl, stop, runner, (sink, other) = _sitl_to_sinks(tmp_path, signing_key=bytes(range(32)))
    try:
        sitl.start()
        assert len(sitl.delay_lines) == 2
        runner.start()
        data, fc_addr = sink.recvfrom(65535)
        assert data[0] == 0xFD and data[2] & 0x01 and len(data) == 12 + data[1] + 13
        mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        arm = mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)
        sink.sendto(arm, fc_addr)
        deadline = time.monotonic() + 5.0
        while sitl.fcs[0].counters["rx_unsigned_dropped"] < 1 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert sitl.fcs[0].counters["rx_unsigned_dropped"] == 1 and not sitl.fcs[0].armed
    finally:
        stop.set()
        runner.join(10.0)
        sitl.close()
        for s in (sink, other):
            s.close()


def test_realtime_sitl_without_link_faults_opens_plain_sockets(tmp_path):
    """No latency, jitter, loss or outage: no delay line, the FCs' pymavlink sockets as they are."""
    from famdq_sitl.scenario import scenario_from_dict
    from famdq_sitl.serve import RealtimeSitl
    none = {"latency_s": 0.0}
    scenario = scenario_from_dict({"name": "serve", "duration_s": 3600.0, "window": {"start_s": 0.0, "end_s": 1.0},
                                   "links": {"module1": none, "module2": {"latency_s": 0.005}}})
    sitl = RealtimeSitl(scenario, ("udpout:127.0.0.1:9", "udpout:127.0.0.1:9"), mocap_port=0, mocap_data_port=0,
                        state_dir=tmp_path / "state")
    try:
        assert len(sitl.delay_lines) == 1
        assert isinstance(sitl.fcs[0].link.port, socket.socket) and "recv" not in vars(sitl.fcs[0].link)
        assert sitl.fcs[1].link.port is sitl.delay_lines[0]
    finally:
        sitl.close()
