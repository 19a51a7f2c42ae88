"""PtyPair: pymavlink over two joined pseudo-terminals, as over a serial radio."""

from __future__ import annotations

import os
import time

os.environ["MAVLINK20"] = "1"

from famdq_link.mavlink import open_connection
from famdq_sitl.linkemu import LinkSpec
from famdq_sitl.ptylink import PtyPair


def recv(m, type_, timeout_s=3.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = m.recv_match(type=type_, blocking=True, timeout=0.1)
        if msg is not None:
            return msg
    return None


def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def test_heartbeat_crosses_both_ways_and_close_leaks_nothing():
    before = open_fds()
    radio = PtyPair()
    assert radio.device_a.startswith("/dev/pts/") and radio.device_a != radio.device_b
    fc = open_connection(radio.device_a, source_system=1, baud=921600)
    gcs = open_connection(radio.device_b, source_system=255, source_component=190)
    try:
        fc.mav.heartbeat_send(2, 12, 0, 0, 3)
        hb = recv(gcs, "HEARTBEAT")
        assert hb is not None and hb.get_srcSystem() == 1 and hb.autopilot == 12
        gcs.mav.heartbeat_send(6, 8, 0, 0, 4)
        hb = recv(fc, "HEARTBEAT")
        assert hb is not None and hb.get_srcSystem() == 255 and hb.type == 6
        # The project dialect crosses too, byte for byte.
        gcs.mav.famdq_module_ff_send(7, 1, 1, 0.75, [0.0, 1.0, 0.0], [0.0, 0.0, -1.0])
        ff = recv(fc, "FAMDQ_MODULE_FF")
        assert ff is not None and ff.tau_ff_nm == 0.75
        deadline = time.monotonic() + 2.0  # the pump counts just after its write returns
        while radio.counters()["ba"]["bytes_delivered"] < radio.counters()["ba"]["bytes_sent"] and time.monotonic() < deadline:
            time.sleep(0.005)
        c = radio.counters()
        assert c["ab"]["bytes_delivered"] == c["ab"]["bytes_sent"] > 0
        assert c["ba"]["bytes_delivered"] == c["ba"]["bytes_sent"] > 0
    finally:
        fc.close()
        gcs.close()
        radio.close()
    assert not radio._thread.is_alive()
    assert open_fds() == before
    radio.close()  # idempotent


def test_many_frames_in_order_without_corruption():
    with PtyPair() as radio:
        a = open_connection(radio.device_a, source_system=1)
        b = open_connection(radio.device_b, source_system=255)
        try:
            for i in range(200):
                a.mav.famdq_module_ff_send(i, 255, 0, float(i), [0.0, 1.0, 0.0], [0.0, 0.0, -1.0])
            got = []
            deadline = time.monotonic() + 10.0
            while len(got) < 200 and time.monotonic() < deadline:
                msg = b.recv_match(type="FAMDQ_MODULE_FF", blocking=True, timeout=0.1)
                if msg is not None:
                    got.append(msg.time_boot_ms)
            assert got == list(range(200))
            assert b.mav_loss == 0
        finally:
            a.close()
            b.close()


def test_latency_through_the_pump():
    latency = 0.060
    with PtyPair(spec=LinkSpec(latency_s=latency)) as radio:
        a = open_connection(radio.device_a, source_system=1)
        b = open_connection(radio.device_b, source_system=255)
        try:
            t0 = time.monotonic()
            a.mav.heartbeat_send(2, 12, 0, 0, 3)
            assert recv(b, "HEARTBEAT") is not None
            elapsed = time.monotonic() - t0
            assert latency * 0.95 <= elapsed < latency + 1.0  # loose: a loaded machine is late, never early
        finally:
            a.close()
            b.close()


def test_reopening_a_device_keeps_the_pump_alive():
    with PtyPair() as radio:
        first = open_connection(radio.device_b, source_system=255)
        first.close()
        a = open_connection(radio.device_a, source_system=1)
        b = open_connection(radio.device_b, source_system=255)
        try:
            a.mav.heartbeat_send(2, 12, 0, 0, 3)
            assert recv(b, "HEARTBEAT") is not None
            assert radio._thread.is_alive()
        finally:
            a.close()
            b.close()
