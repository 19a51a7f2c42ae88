"""MotionCaptureSource: libmotioncapture's backends (optitrack, vicon, qualisys, vrpn, mock) on a thread.

libmotioncapture (`import motioncapture`, 1.1) facts this design rests on (measured here):
  * `connect(kind, {"hostname": ..., ...})` blocks until the server answers and **holds the GIL
    while it waits** — with no server the whole Python process freezes. For OptiTrack we
    therefore first ask the server ourselves (NAT_CONNECT from a Python socket, bounded by
    `probe_timeout_s`, retried until close()) and call connect() only once it has answered.
    (Corollary: a NatNet server in the same Python process would deadlock connect(); the SITL
    runs its server in its own process, as a lab runs Motive.) Vicon's connect() freezes the
    same way (measured: > 20 s without a server), so a TCP connect to its port (801) comes
    first. Qualisys raises at once without a server, VRPN returns at once; connect errors are
    recorded in `last_error` and retried every `retry_s` until close().
  * VRPN's waitForNextFrame() polls: without a server it returns frames with no bodies.
    A frame with none of the configured bodies is not published (staleness stays visible).
  * `waitForNextFrame()` releases the GIL, has no timeout and blocks forever without data;
    it returns after the newest datagram. `rigidBodies` is then a dict name → RigidBody with
    `.position` (numpy (3,), m) and `.rotation` (`.w .x .y .z`); untracked bodies are absent.
    The Python binding exposes no timestamp or frame number: t_capture_s is t_received_s −
    `latency_s` (configured), and frame_number is this source's own count.
  * OptiTrack's hostname must be an IP literal (checked here with a clear message).

How the thread ends: close() sets a stop flag, then (OptiTrack) sends a 4-byte datagram to
127.0.0.1 at the data port the server reported — libmotioncapture ignores packets of ≤ 4 bytes,
so waitForNextFrame() returns, the thread sees the flag and exits. For other backends close()
waits at most `close_timeout_s` for the next frame to arrive; if none comes, the daemon thread
stays parked in the C++ call (it holds no lock of ours and dies with the process) and
`stats_dict()["thread_alive"]` says so. close() never hangs. The OptiTrack keep-alive thread
(NAT_KEEPALIVE every keepalive_s, so that a restarted unicast server streams to us again)
waits on the same stop flag and ends at once.

Poses are converted to F_w (z up, FLU) with axes.py's conventions (`axes`: "optitrack" y-up,
"vicon", "zup"); the reader thread inlines the same p_w = A p, q = (w, A v) in plain floats.

Owner: H5 (mocap).
"""

from __future__ import annotations

import ipaddress
import math
import socket
import struct
import threading

import numpy as np

from famdq_link.clock import Clock
from famdq_link.mocap import axes as mocap_axes
from famdq_link.mocap.source import DEFAULT_BODY_NAMES, MocapFrame, RigidBodySample, SourceStats

KINDS = ("optitrack", "vicon", "qualisys", "vrpn", "mock")
DEFAULT_AXES = {"optitrack": "optitrack", "vicon": "vicon", "qualisys": "zup", "vrpn": "zup", "mock": "zup"}
NAT_CONNECT, NAT_SERVERINFO, NAT_KEEPALIVE = 0, 1, 10
VICON_PORT = 801  # Vicon DataStream SDK's TCP port


class MocapConnectError(RuntimeError):
    """The mocap server could not be reached (names the server and what was tried)."""


def probe_natnet(hostname: str, port_command: int, timeout_s: float) -> int:
    """Ask a NatNet server for NAT_SERVERINFO; returns the data port it reports.

    Raises MocapConnectError when nothing valid answers within timeout_s.
    """
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.settimeout(timeout_s)
        s.sendto(struct.pack("<HH", NAT_CONNECT, 0), (hostname, port_command))
        data, _ = s.recvfrom(65535)
    except OSError as exc:
        raise MocapConnectError(f"NatNet server {hostname}:{port_command} did not answer NAT_CONNECT "
                                f"within {timeout_s} s ({exc.__class__.__name__})") from None
    finally:
        s.close()
    if len(data) < 4 + 279 or struct.unpack_from("<H", data)[0] != NAT_SERVERINFO:
        raise MocapConnectError(f"NatNet server {hostname}:{port_command} answered with something "
                                f"that is not NAT_SERVERINFO ({len(data)} bytes)")
    return struct.unpack_from("<H", data, 4 + 256 + 16)[0]


class MotionCaptureSource:
    """A MocapSource reading one libmotioncapture backend on a daemon thread.

    kind: one of KINDS. hostname: the mocap server (an IP literal for optitrack).
    clock: stamps t_received_s (the consumer's clock). body_names: rigid bodies to report.
    axes: the server's convention (default per kind). port_command: OptiTrack's command port
    (1510). interface_ip: local interface for the data socket (libmotioncapture's option).
    options: extra libmotioncapture options (e.g. mock's "rigid_bodies"). latency_s: assumed
    transport latency (t_capture_s = t_received_s − latency_s). keepalive_s: NAT_KEEPALIVE
    period for OptiTrack (0 = off), so a restarted unicast server finds this client again.
    """

    def __init__(self, kind: str, hostname: str, clock: Clock, *, body_names=DEFAULT_BODY_NAMES,
                 axes: str | None = None, port_command: int = 1510, interface_ip: str | None = None,
                 options: dict | None = None, latency_s: float = 0.0, probe_timeout_s: float = 0.5,
                 close_timeout_s: float = 1.0, keepalive_s: float = 1.0, retry_s: float = 1.0):
        if kind not in KINDS:
            raise ValueError(f"mocap kind {kind!r}: choose one of {KINDS}")
        if kind == "optitrack":
            try:
                ipaddress.ip_address(hostname)
            except ValueError:
                raise ValueError(f"mocap hostname {hostname!r}: libmotioncapture's optitrack backend needs an "
                                 f"IP literal (e.g. 127.0.0.1), not a host name") from None
            if not (isinstance(port_command, int) and 0 < port_command <= 65535):
                raise ValueError(f"mocap port_command {port_command!r} must be in 1..65535")
        self.axes = axes if axes is not None else DEFAULT_AXES[kind]
        self._A = tuple(tuple(float(v) for v in row) for row in mocap_axes.axes_matrix(self.axes))
        self.kind = kind
        self.hostname = hostname
        self.clock = clock
        self.body_names = tuple(body_names)
        self.port_command = port_command
        self.interface_ip = interface_ip
        self.options = dict(options or {})
        self.latency_s = float(latency_s)
        self.probe_timeout_s = float(probe_timeout_s)
        self.close_timeout_s = float(close_timeout_s)
        self.keepalive_s = float(keepalive_s)
        self.retry_s = float(retry_s)
        self.stats = SourceStats()
        self.state = "idle"              # idle → connecting → streaming → closed
        self.last_error: str | None = None
        self.data_port: int | None = None
        self._latest: MocapFrame | None = None
        self._lock = threading.Condition(threading.Lock())   # guards _latest; notified on each new frame
        self._stop = threading.Event()
        self._first = threading.Event()
        self._thread: threading.Thread | None = None
        self._keepalive: threading.Thread | None = None
        self._count = 0
        self._on_frame = None            # set_frame_callback: called on the reader thread after each frame

    # ---- life cycle ------------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            return
        self.state = "connecting"
        self._thread = threading.Thread(target=self._run, name=f"mocap-{self.kind}", daemon=True)
        self._thread.start()
        if self.kind == "optitrack" and self.keepalive_s > 0:
            self._keepalive = threading.Thread(target=self._keep_alive, name="mocap-natnet-keepalive", daemon=True)
            self._keepalive.start()

    def wait_first_frame(self, timeout_s: float) -> bool:
        """Block up to timeout_s for the first frame (for start-up only, never in the loop)."""
        return self._first.wait(timeout_s)

    def close(self) -> None:
        self._stop.set()
        th = self._thread
        if th is not None and th.is_alive() and self.data_port is not None:
            self._wake()
        if th is not None:
            th.join(self.close_timeout_s)
            if th.is_alive() and self.data_port is not None:
                self._wake()
                th.join(self.close_timeout_s)
        if self._keepalive is not None:
            self._keepalive.join(self.close_timeout_s)
            self._keepalive = None
        self.state = "closed"

    def _keep_alive(self) -> None:
        """NAT_KEEPALIVE to the command port every keepalive_s once streaming.

        A unicast server streams to the clients it has heard from; libmotioncapture speaks
        only once (NAT_CONNECT), so a restarted server would never stream to it again.
        Keep-alives (as the NatNet SDK's own clients send) let it find us again.
        """
        pkt = struct.pack("<HH", NAT_KEEPALIVE, 0)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            while not self._stop.wait(self.keepalive_s):
                if self.data_port is None:
                    continue
                try:
                    s.sendto(pkt, (self.hostname, self.port_command))
                except OSError:
                    pass

    def _wake(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.sendto(b"\0\0\0\0", (self.interface_ip or "127.0.0.1", self.data_port))
        except OSError:
            pass
        finally:
            s.close()

    def latest(self) -> MocapFrame | None:
        with self._lock:
            return self._latest

    def wait_frame(self, after_number: int | None, timeout_s: float) -> bool:
        """Block up to timeout_s (s) until a frame newer than frame number `after_number` (None: any
        frame) is published; True if one is there. The reader thread notifies on each frame, so a
        data-synced loop wakes once per frame instead of polling `latest()` (famdq_link.link.loop_timing)."""
        with self._lock:
            if self._is_newer(after_number):
                return True
            if timeout_s > 0:
                self._lock.wait(timeout_s)
            return self._is_newer(after_number)

    def set_frame_callback(self, fn) -> None:
        """fn() is called on the reader thread right after each new frame is published (None: no call).
        For a loop that ticks on the frame where it arrives (famdq_link.link.loop_timing.run_on_input)
        instead of waking another thread. An exception from fn is recorded in `last_error` and counted in
        stats.rejected; the thread goes on reading."""
        self._on_frame = fn

    def _is_newer(self, after_number: int | None) -> bool:
        f = self._latest
        return f is not None and (after_number is None or f.frame_number != after_number)

    def stats_dict(self) -> dict:
        d = self.stats.as_dict()
        d.update(state=self.state, last_error=self.last_error,
                 thread_alive=bool(self._thread is not None and self._thread.is_alive()))
        return d

    # ---- the reader thread -------------------------------------------------------------------
    def _probe(self) -> None:
        """Raise MocapConnectError unless the server answers (backends whose connect() would
        freeze the process without a server: optitrack (NatNet UDP), vicon (TCP 801))."""
        if self.kind == "optitrack":
            self.data_port = probe_natnet(self.hostname, self.port_command, self.probe_timeout_s)
        elif self.kind == "vicon":
            host, _, port = self.hostname.rpartition(":") if ":" in self.hostname else (self.hostname, "", "")
            port_n = int(port) if port.isdigit() else VICON_PORT
            try:
                socket.create_connection((host or self.hostname, port_n), self.probe_timeout_s).close()
            except OSError as exc:
                raise MocapConnectError(f"Vicon DataStream {host or self.hostname}:{port_n} refused or did not "
                                        f"answer a TCP connect within {self.probe_timeout_s} s ({exc})") from None

    def _connect(self):
        """Probe, then connect; retried every retry_s until close(). None when closed first."""
        import motioncapture  # imported here: the library is only needed when this source is used

        opts = {"hostname": self.hostname, **{k: str(v) for k, v in self.options.items()}}
        if self.kind == "optitrack":
            opts["port_command"] = str(self.port_command)
            if self.interface_ip:
                opts["interface_ip"] = self.interface_ip
        while not self._stop.is_set():
            try:
                self._probe()
                return motioncapture.connect(self.kind, opts)
            except MocapConnectError as exc:
                self.last_error = str(exc)
                wait_s = 0.0 if self.kind == "optitrack" else self.retry_s  # the probe itself waited
            except Exception as exc:  # the library's own errors (e.g. Qualisys refused)
                self.last_error = f"{self.kind} connect to {self.hostname} failed: {exc}"
                wait_s = self.retry_s
            if self._stop.wait(wait_s):
                break
        return None

    def _run(self) -> None:
        mc = self._connect()
        if mc is None:
            return
        self.state = "streaming"
        self.last_error = None  # the connect attempts' errors are history now
        while not self._stop.is_set():
            try:
                mc.waitForNextFrame()
                if self._stop.is_set():
                    break
                t = self.clock.now_s()
                rbs = mc.rigidBodies
            except Exception as exc:  # a library error must not escape the thread: record, go on
                self.last_error = f"{self.kind} read failed: {exc}"
                self.stats.on_reject()
                self._stop.wait(0.01)  # no busy loop on a persistent error
                continue
            self._publish(t, rbs)

    def _publish(self, t: float, rbs) -> None:
        # Plain floats: numpy on 3-vectors costs ~4× more per frame at mocap rates; on the path frame →
        # setpoints (the tick runs after this), so names bound locally and the position read in one tolist().
        (a, b, c), (d, e, f), (g, h, k) = self._A
        bodies = {}
        n_invalid = 0
        get, array, isfinite, sample = rbs.get, np.array, math.isfinite, RigidBodySample
        for name in self.body_names:
            rb = get(name)
            if rb is None:
                n_invalid += 1
                continue
            r = rb.rotation
            pos = rb.position                        # the binding's numpy float32 (3,)
            x, y, z = pos.tolist() if type(pos) is np.ndarray else (float(v) for v in pos)   # = float(v) each
            qw, qx, qy, qz = float(r.w), float(r.x), float(r.y), float(r.z)
            n2 = qw * qw + qx * qx + qy * qy + qz * qz
            if not (isfinite(x + y + z + n2) and n2 > 1e-12):
                n_invalid += 1
                self.stats.on_reject()
                bodies[name] = sample(name, np.full(3, np.nan), array([1.0, 0, 0, 0]), False)
                continue
            n = math.sqrt(n2) * (1.0 if qw >= 0 else -1.0)
            qw, qx, qy, qz = qw / n, qx / n, qy / n, qz / n
            # axes.py: p_w = A p, q_wb = (w, A v) (conjugation by the axes rotation).
            bodies[name] = sample(name, array((a * x + b * y + c * z, d * x + e * y + f * z, g * x + h * y + k * z)),
                                  array((qw, a * qx + b * qy + c * qz, d * qx + e * qy + f * qz,
                                         g * qx + h * qy + k * qz)), True)
        if len(bodies) == 0:
            # Nothing we track (e.g. VRPN polling with no server, every body lost): no new
            # frame, so that the consumer sees the staleness in t_received_s.
            self.stats.on_invalid(n_invalid)
            return
        self._count += 1
        frame = MocapFrame(t_capture_s=t - self.latency_s, t_received_s=t, frame_number=self._count, bodies=bodies)
        with self._lock:
            self._latest = frame
            self._lock.notify_all()
        self.stats.on_frame(t, None, n_invalid)
        if not self._first.is_set():      # Event.set takes its condition's lock: once is enough
            self._first.set()
        fn = self._on_frame
        if fn is not None:
            try:
                fn()
            except Exception as exc:  # the consumer's error must not end the reader: record, go on
                self.last_error = f"frame callback failed: {exc!r}"
                self.stats.on_reject()
