"""MavlinkOdometrySource: rigid-body poses from MAVLink ODOMETRY (a mocap-to-MAVLink bridge).

Some labs forward mocap as MAVLink (e.g. a VRPN/NatNet bridge): one ODOMETRY stream per rigid
body, told apart by the sender's component id (or system and component id). Accepted messages
have frame_id MAV_FRAME_LOCAL_NED (or MOCAP_NED) and child_frame_id MAV_FRAME_BODY_FRD; they are
converted once, by famdq_link.frames, into F_w (z up) / FLU:
    p_w = vec_ned_to_enu(x, y, z),   q_wb = quat_ned_frd_to_enu_flu(q).
Anything else — another frame, a NaN/Inf or zero quaternion (MAVLink's "unknown"), an unmapped
sender — is dropped and counted in `stats.rejected`; the last good pose stays.

Frames: each ODOMETRY carries one body, but consumers read a frame's times as those of its
bodies. So a new frame (`latest()`) is published when the *primary* body ("frame" if mapped,
else the first mapped name) arrives: its t_capture_s/t_received_s are that message's, and it
holds every other body's newest sample, each with its own t_received_s. Other bodies' messages
only refresh that cache. t_capture_s is t_received_s − latency_s unless `time_offset_s` maps
the bridge's time_usec onto the consumer's clock (t_capture_s = time_usec·1e-6 + time_offset_s).

Reading: with `own_thread=True` start() runs a reader thread on the connection handed in
(it must then be this source's alone: recv_match consumes other messages). With
own_thread=False the owner of a shared connection calls `handle(msg)` for every ODOMETRY it
receives (or `poll()` to drain a dedicated connection without a thread).

Owner: H5 (mocap).
"""

from __future__ import annotations

import math
import threading

import numpy as np

from famdq_link.clock import Clock
from famdq_link.frames import quat_ned_frd_to_enu_flu, vec_ned_to_enu
from famdq_link.mocap.source import MocapFrame, RigidBodySample, SourceStats, sample_is_finite

MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_MOCAP_NED = 14
MAV_FRAME_BODY_FRD = 12
ACCEPTED_WORLD_FRAMES = (MAV_FRAME_LOCAL_NED, MAV_FRAME_MOCAP_NED)


def _parse_body_map(body_map: dict) -> dict:
    """{compid or (sysid, compid): name} → normalised keys; ValueError naming a bad entry."""
    out = {}
    for key, name in body_map.items():
        if isinstance(key, str) and key.strip().isdigit():
            key = int(key)
        if isinstance(key, int):
            ok = 0 <= key <= 255
        elif isinstance(key, tuple) and len(key) == 2 and all(isinstance(k, int) for k in key):
            ok = all(0 <= k <= 255 for k in key)
        else:
            ok = False
        if not ok or not isinstance(name, str) or not name:
            raise ValueError(f"odometry body map entry {key!r} → {name!r}: key must be a component id "
                             f"0..255 or (system id, component id), value a body name")
        out[key] = name
    if not out:
        raise ValueError("odometry body map is empty: map at least one component id to a body name")
    return out


class MavlinkOdometrySource:
    """A MocapSource fed by ODOMETRY messages.

    conn: a pymavlink connection (mavfile) — only used by start()/poll().
    clock: stamps t_received_s. body_map: {compid: name} or {(sysid, compid): name}.
    latency_s: assumed transport latency. time_offset_s: bridge clock → consumer clock, if known.
    primary_body: the body whose arrival publishes a frame (default "frame" or the first name).
    """

    def __init__(self, conn, clock: Clock, *, body_map: dict, latency_s: float = 0.0,
                 time_offset_s: float | None = None, own_thread: bool = True, recv_timeout_s: float = 0.05,
                 primary_body: str | None = None):
        self.conn = conn
        self.clock = clock
        self.body_map = _parse_body_map(body_map)
        self.body_names = tuple(dict.fromkeys(self.body_map.values()))
        if primary_body is None:
            primary_body = "frame" if "frame" in self.body_names else self.body_names[0]
        if primary_body not in self.body_names:
            raise ValueError(f"odometry primary_body {primary_body!r} is not in the body map {self.body_names}")
        self.primary_body = primary_body
        self.latency_s = float(latency_s)
        self.time_offset_s = time_offset_s
        self.own_thread = own_thread
        self.recv_timeout_s = float(recv_timeout_s)
        self.stats = SourceStats()
        self._bodies: dict[str, RigidBodySample] = {}
        self._latest: MocapFrame | None = None
        self._count = 0
        self._lock = threading.Condition(threading.Lock())   # guards _bodies/_latest; notified per frame
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        if self.own_thread and self._thread is None and self.conn is not None:
            self._thread = threading.Thread(target=self._run, name="mocap-odometry", daemon=True)
            self._thread.start()

    def close(self) -> None:
        """Ends the reader thread within ~recv_timeout_s (recv_match is bounded by it)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(max(1.0, 10 * self.recv_timeout_s))
            self._thread = None

    def latest(self) -> MocapFrame | None:
        with self._lock:
            return self._latest

    def wait_frame(self, after_number: int | None, timeout_s: float) -> bool:
        """Block up to timeout_s (s) until a frame newer than `after_number` (None: any) is published;
        True if one is there. Only the reader thread (own_thread, started) publishes while this waits:
        without it, poll() first (this then returns at once)."""
        with self._lock:
            if self._is_newer(after_number):
                return True
            if timeout_s > 0 and self._thread is not None:
                self._lock.wait(timeout_s)
            return self._is_newer(after_number)

    def _is_newer(self, after_number: int | None) -> bool:
        f = self._latest
        return f is not None and (after_number is None or f.frame_number != after_number)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(type="ODOMETRY", blocking=True, timeout=self.recv_timeout_s)
            except Exception:  # a broken frame or closed port must not kill the thread
                self.stats.on_reject()
                self._stop.wait(self.recv_timeout_s)
                continue
            if msg is not None:
                self.handle(msg)

    def poll(self, max_messages: int = 100) -> int:
        """Drain up to max_messages ODOMETRY without blocking; returns how many were accepted."""
        n = 0
        for _ in range(max_messages):
            msg = self.conn.recv_match(type="ODOMETRY", blocking=False)
            if msg is None:
                break
            n += self.handle(msg)
        return n

    def _body_of(self, msg) -> str | None:
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        return self.body_map.get((sysid, compid), self.body_map.get(compid))

    def handle(self, msg) -> bool:
        """Take one ODOMETRY message; True if it updated a body."""
        if msg.get_type() != "ODOMETRY":
            return False
        name = self._body_of(msg)
        if name is None or msg.frame_id not in ACCEPTED_WORLD_FRAMES or msg.child_frame_id != MAV_FRAME_BODY_FRD:
            self.stats.on_reject()
            return False
        p_ned = np.array([msg.x, msg.y, msg.z], dtype=float)
        q_ned_frd = np.array(msg.q, dtype=float)
        if not sample_is_finite(p_ned, q_ned_frd):
            self.stats.on_reject()
            return False
        t = self.clock.now_s()
        sample = RigidBodySample(name, vec_ned_to_enu(p_ned), quat_ned_frd_to_enu_flu(q_ned_frd), True, t)
        if self.time_offset_s is not None and msg.time_usec > 0:
            t_capture = msg.time_usec * 1e-6 + self.time_offset_s
            if not math.isfinite(t_capture) or t_capture > t:
                t_capture = t - self.latency_s  # a mapping that puts capture after receipt is wrong
        else:
            t_capture = t - self.latency_s
        with self._lock:
            self._bodies[name] = sample
            if name != self.primary_body:
                return True
            self._count += 1
            self._latest = MocapFrame(t_capture_s=t_capture, t_received_s=t, frame_number=self._count,
                                      bodies=dict(self._bodies))
            self._lock.notify_all()
        n_missing = sum(1 for b in self.body_names if b not in self._bodies)
        self.stats.on_frame(t, None, n_missing)
        return True
