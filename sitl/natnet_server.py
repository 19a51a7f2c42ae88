"""An emulated OptiTrack Motive NatNet server (unicast, NatNet 3.x), for the real-time SITL.

The flight side reads it through libmotioncapture's `optitrack` client exactly as in a lab:

  client ──NAT_CONNECT──▶ command port        ◀── NAT_SERVERINFO (NatNet 3.0, data port D)
  client ──NAT_REQUEST_MODELDEF──▶            ◀── NAT_MODELDEF (names and ids)
                            FRAMEOFDATA at rate_hz ──▶ (client IP, D)

libmotioncapture binds 0.0.0.0:D itself (D is the port NAT_SERVERINFO reports, FACTS.md) and
closes the socket it sent NAT_CONNECT from, so frames go to the client's IP at the data port
(send_to="data_port", the default). Clients that read frames at their command socket (the
pure-Python `natnet` package) want send_to="command_address"; "both" serves either. The server
never binds D itself (it would steal the client's datagrams on a shared host): it sends from
its command socket.

Poses: `get_bodies(t)` gives the truth, name → (p_w (3,) m, q_wb [w,x,y,z]) in the z-up world
at server time t (s, on `clock`); the orientation may instead be R_wb (body → world) as three lists of
3 floats, Plant.mocap_poses' form, which the emulator takes without a conversion. They pass through a MocapEmulator (rate cadence, latency,
noise, dropouts, freeze/jump faults; noiseless by default) and are sent in Motive's default
y-up axes (famdq_link.mocap.axes), so the flight side's axis conversion is exercised.

Run `python -m famdq_sitl.natnet_cli --help` for a stand-alone server with demo scenes.
Everything binds `bind_ip` (127.0.0.1 by default). Either its own thread (start(); bounded by a stop
event) or polled by the owner's loop (bind(), then poll(now) — `famdq sitl serve` does).

Owner: H5 (mocap).
"""

from __future__ import annotations

import math
import select
import socket
import sys
import threading
from collections import deque
from dataclasses import dataclass

from famdq_link.clock import Clock, WallClock
from famdq_link.link import wire_math
from famdq_link.mocap import axes as mocap_axes
from famdq_link.mocap.source import DEFAULT_BODY_NAMES
from famdq_sitl import natnet_packets as nn
from famdq_sitl.mocap_emu import MocapEmulator, _as_quat, _in_any, noisy_pose_rows

SEND_MODES = ("data_port", "command_address", "both")


@dataclass
class ServerStats:
    frames_sent: int = 0          # FRAMEOFDATA packets handed to the socket (all clients)
    frames_captured: int = 0      # captures that produced a frame (dropout windows produce none)
    commands: int = 0             # well-formed command packets answered
    bad_packets: int = 0          # short, lying or unknown packets (answered or ignored, counted)
    send_errors: int = 0
    get_bodies_errors: int = 0    # the truth callable raised or gave non-finite poses
    overruns: int = 0             # captures skipped because the loop fell behind


class NatNetServer:
    """Emulated Motive. Ports 0 pick free ones (read `.command_port`, `.data_port` after bind()/start()).

    bind_ip: address of the command socket (127.0.0.1 unless told otherwise).
    command_port: Motive's command port (1510 by default). data_port: the port reported in
    NAT_SERVERINFO and streamed to (1511). rate_hz: capture rate (None = the emulator's).
    get_bodies: callable(t_s) → {name: (p_w, q_wb or R_wb rows)}, z-up/FLU. emulator: noise, latency,
    dropouts, faults (default: none). axes: the convention streamed ("optitrack" = y up).
    """

    def __init__(self, bind_ip: str = "127.0.0.1", command_port: int = 1510, data_port: int = 1511,
                 rate_hz: float | None = 240.0, get_bodies=None, *, emulator: MocapEmulator | None = None,
                 clock: Clock | None = None, body_names=None, axes: str = "optitrack",
                 natnet_version=(3, 0, 0, 0), send_to: str = "data_port", max_clients: int = 8):
        if get_bodies is None:
            raise ValueError("NatNetServer needs get_bodies(t) -> {name: (p_w, q_wb)}")
        if send_to not in SEND_MODES:
            raise ValueError(f"send_to {send_to!r}: choose one of {SEND_MODES}")
        if emulator is None:
            emulator = MocapEmulator(rate_hz=rate_hz or 240.0, latency_s=0.0, noise_pos_m=0.0, noise_rot_rad=0.0)
        elif rate_hz is not None and abs(rate_hz - emulator.rate_hz) > 1e-9:
            raise ValueError(f"rate_hz {rate_hz} differs from the emulator's {emulator.rate_hz}: give one")
        for port, what in ((command_port, "command_port"), (data_port, "data_port")):
            if not (isinstance(port, int) and 0 <= port <= 65535):
                raise ValueError(f"{what} {port!r} must be an integer in [0, 65535]")
        mocap_axes.axes_matrix(axes)  # validates the name
        self.bind_ip = bind_ip
        self.command_port = command_port
        self.data_port = data_port
        self.get_bodies = get_bodies
        self.emulator = emulator
        self.rate_hz = emulator.rate_hz
        self.clock = clock or WallClock()
        self.axes = axes
        self.natnet_version = nn.check_version(natnet_version)
        self.send_to = send_to
        self.max_clients = int(max_clients)
        self.body_names = tuple(body_names) if body_names is not None else None
        self.stats = ServerStats()
        self.clients: deque[tuple[str, int]] = deque()      # command addresses, oldest first
        self._sock: socket.socket | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pending: deque[tuple[float, bytes]] = deque()  # (send at, packet), in time order
        self._last_frame: bytes | None = None
        self._ids: dict[str, int] = {}
        self._next_k: int | None = None           # the next capture is at clock time _next_k / rate_hz

    # ---- life cycle ----------------------------------------------------------------------
    def bind(self) -> None:
        """Open the command socket (done by start(); separate so a caller can learn the port)."""
        if self._sock is not None:
            return
        if self.body_names is None:
            self.body_names = tuple(self.get_bodies(0.0).keys()) or DEFAULT_BODY_NAMES
        self._ids = {name: i + 1 for i, name in enumerate(self.body_names)}
        self._At = tuple(tuple(float(v) for v in row) for row in mocap_axes.axes_matrix(self.axes).T)
        self._modeldef = nn.encode_modeldef([(n, i) for n, i in self._ids.items()])
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind((self.bind_ip, self.command_port))
        except OSError:
            s.close()
            raise
        s.setblocking(False)
        self._sock = s
        self._poller = select.poll()      # readiness first: an empty non-blocking recv raises (≈ 10 µs)
        self._poller.register(s, select.POLLIN)
        self.command_port = s.getsockname()[1]
        if self.data_port == 0:
            # "0 = free": a port nobody used a moment ago, never the command port. The client
            # binds it itself when it reads NAT_SERVERINFO, so we only pick and report it.
            while self.data_port in (0, self.command_port):
                self.data_port = free_udp_port(self.bind_ip)

    def start(self) -> "NatNetServer":
        self.bind()
        self._stop.clear()
        self._thread = threading.Thread(target=self.serve_forever, name="natnet-server", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # ---- the loop ------------------------------------------------------------------------
    def serve_forever(self, duration_s: float | None = None) -> None:
        """Answer commands and stream frames until stop() (or duration_s of clock time), on this thread."""
        self.bind()
        sock = self._sock
        t_start = self.clock.now_s()
        t_end = math.inf if duration_s is None else t_start + duration_s
        self._next_k = None
        while not self._stop.is_set():
            now = self.clock.now_s()
            if now >= t_end:
                break
            wake = min(self.poll(now), t_end)
            timeout = min(0.05, max(0.0, wake - self.clock.now_s()))
            try:
                select.select([sock], [], [], timeout)
            except (OSError, ValueError):
                break  # socket closed under us by stop()

    def poll(self, now_s: float | None = None, *, capture_until_s: float | None = None,
             commands: bool = True) -> float:
        """One pass without blocking (bind() first): capture the frames due by now_s (clock time, s; default
        clock.now_s()), send the packets due, then answer the commands waiting. Returns the clock time of the
        next capture or send (the caller sleeps until then, or until a command arrives).

        capture_until_s: also capture, now, the frames whose capture time is before it, each stamped and
        sampled at its own capture time and queued for its own send time. An owner whose truth changes only
        at its ticks (`famdq sitl serve`: get_bodies gives the poses of the last plant step) passes its next
        tick: the frames are the same as captured on time, and no wake-up is spent on captures.
        commands=False leaves the command socket for a later poll (an owner polling often reads it once a tick)."""
        if self._sock is None:
            raise RuntimeError("NatNetServer.poll before bind()")
        now = self.clock.now_s() if now_s is None else now_s
        rate = self.rate_hz
        # Captures on the emulator's instants k / rate (an integer k, no drift, one frame number each).
        if self._next_k is None:
            self._next_k = math.floor(now * rate + 1e-9)     # the first capture at once (the instant just passed)
        behind = math.floor(now * rate + 1e-9) - self._next_k
        if behind > 1:  # fell behind by more than a period: skip, don't burst
            self.stats.overruns += behind - 1
            self._next_k += behind - 1
        horizon = now if capture_until_s is None else max(now, capture_until_s)
        while self._next_k / rate <= now or self._next_k / rate < horizon:
            self._capture(self._next_k / rate)
            self._next_k += 1
        while self._pending and self._pending[0][0] <= now:
            self._send_frame(self._pending.popleft()[1], now)
        if commands:
            try:
                waiting = self._poller.poll(0)
            except (OSError, ValueError):
                waiting = ()
            if waiting:
                self._drain(self._sock)     # commands after the frames due (a new client gets the next one)
        return min(self._next_k / rate, self._pending[0][0] if self._pending else math.inf)

    def _drain(self, sock: socket.socket) -> None:
        for _ in range(64):  # bounded: frames must keep flowing under a command flood
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            self._handle(data, addr)

    def _reply(self, pkt: bytes, addr) -> None:
        try:
            self._sock.sendto(pkt, addr)
        except OSError:
            self.stats.send_errors += 1

    def _handle(self, data: bytes, addr) -> None:
        try:
            mid, payload = nn.split(data)
        except nn.PacketError:
            self.stats.bad_packets += 1
            return
        if mid == nn.NAT_CONNECT:
            self._register(addr)
            self._reply(nn.encode_server_info(self.data_port, natnet_version=self.natnet_version), addr)
        elif mid == nn.NAT_REQUEST_MODELDEF:
            self._reply(self._modeldef, addr)
        elif mid == nn.NAT_REQUEST_FRAMEOFDATA:
            if self._last_frame is not None:
                self._reply(self._last_frame, addr)
        elif mid == nn.NAT_KEEPALIVE:
            self._register(addr)
        elif mid == nn.NAT_DISCONNECT:
            if addr in self.clients:
                self.clients.remove(addr)
        elif mid == nn.NAT_REQUEST:
            # Motive's text commands (TimelinePlay, SetPlaybackTakeName, ...): nothing to do
            # in an emulation, answered with the integer 0 ("done") as Motive does.
            self._reply(nn.packet(nn.NAT_RESPONSE, b"\0\0\0\0"), addr)
        else:
            self.stats.bad_packets += 1
            self._reply(nn.packet(nn.NAT_UNRECOGNIZED_REQUEST), addr)
            return
        self.stats.commands += 1

    def _register(self, addr) -> None:
        if addr in self.clients:
            return
        self.clients.append(addr)
        while len(self.clients) > self.max_clients:
            self.clients.popleft()

    def destinations(self) -> list[tuple[str, int]]:
        out: list[tuple[str, int]] = []
        for ip, port in self.clients:
            if self.send_to in ("data_port", "both") and (ip, self.data_port) not in out:
                out.append((ip, self.data_port))
            if self.send_to in ("command_address", "both") and (ip, port) not in out:
                out.append((ip, port))
        return out

    # ---- frames --------------------------------------------------------------------------
    def _truth(self, t: float) -> dict:
        """name → (p_w, q_wb) of the configured bodies; bodies that cannot be used are left out."""
        try:
            raw = self.get_bodies(t)
        except Exception:  # the truth callable is someone else's code: never let it kill us
            self.stats.get_bodies_errors += 1
            return {}
        out = {}
        for name in self.body_names:
            pose = raw.get(name)
            if pose is None:
                continue
            p_w, rot = pose
            if not (_rows_usable(p_w, rot) if type(rot) is list else _pose_floats(p_w, rot) is not None):
                self.stats.get_bodies_errors += 1
                continue
            out[name] = (p_w, rot)  # the emulator takes quaternions and rotation rows as they are
        return out

    def _passthrough(self) -> bool:
        e = self.emulator
        return not (e.noise_pos_m or e.noise_rot_rad or e.dropouts or e.body_dropouts or e.faults)

    def _wire(self, body_id: int, pose: tuple | None) -> tuple:
        """A body as Motive streams it: F_w pose (7 floats, or None = untracked) → the server's axes,
        unit quaternion with w ≥ 0, in plain floats (numpy on 3-vectors costs ~0.3 ms a frame at 240 Hz).
        Returns its wire row for natnet_packets.encode_frame_rows: (id, x, y, z, qx, qy, qz, qw, error, params)."""
        if pose is None:
            return (body_id, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0x00)
        x, y, z, qw, qx, qy, qz = pose
        (a, b, c), (d, e, f), (g, h, i) = self._At
        n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz) * (1.0 if qw >= 0 else -1.0)
        qw, qx, qy, qz = qw / n, qx / n, qy / n, qz / n
        return (body_id, a * x + b * y + c * z, d * x + e * y + f * z, g * x + h * y + i * z,
                a * qx + b * qy + c * qz, d * qx + e * qy + f * qz, g * qx + h * qy + i * qz, qw, 0.0002, 0x01)

    def _bodies_direct(self, t: float) -> list[tuple]:
        """Noiseless, fault-free frames straight from get_bodies, in plain floats.

        The same result as the emulator path (which it is tested against), at a fraction of
        the cost: at 240 Hz the numpy path spends ~0.3 ms a frame on 3-vectors.
        """
        try:
            raw = self.get_bodies(t)
        except Exception:
            self.stats.get_bodies_errors += 1
            raw = {}
        out = []
        for name in self.body_names:
            pose = raw.get(name)
            floats = None if pose is None else _pose_floats(*pose) if len(pose) == 2 else None
            if floats is None and pose is not None:
                self.stats.get_bodies_errors += 1
            out.append(self._wire(self._ids[name], floats))
        return out

    def _bodies_emulated(self, t: float) -> tuple[int, list[tuple]] | None:
        frame = self.emulator.sample(t, self._truth(t))
        if frame is None:
            return None
        bodies = []
        for name in self.body_names:
            s = frame.bodies.get(name)
            bodies.append(self._wire(self._ids[name], None if s is None or not s.valid else
                                     _pose_floats(s.p_w, s.q_wb)))
        return frame.frame_number, bodies

    def _bodies_noisy(self, t: float) -> tuple[int, list[tuple]] | None:
        """A noisy emulator without faults or body dropouts (the scenarios' default mocap): what
        `_bodies_emulated` gives, bit for bit, in plain floats straight into the wire bodies.

        The arithmetic of MocapEmulator.sample's plain case (`_sample_plain`: the frame's seeded draws
        `_noise(k, n)`, position + n·σ_p, world-frame δq(n·σ_r) ⊗ q, unit with w ≥ 0) in the same order,
        without its arrays and sample objects (≈ 40 % of a capture); tests compare the packets byte for byte.
        """
        e = self.emulator
        if e.dropouts and _in_any(t, e.dropouts):
            return None
        truth = self._truth(t)
        k = e.frame_number(t)
        noise = e._noise(k, len(truth)).tolist()
        sp, sr = e.noise_pos_m, e.noise_rot_rad
        rows = dict(zip(truth, noisy_pose_rows(truth, noise, sp, sr)))
        ids, wire = self._ids, self._wire
        return k, [wire(ids[name], rows.get(name)) for name in self.body_names]

    def _noisy_plain(self) -> bool:
        e = self.emulator
        return (e.noise_pos_m > 0 or e.noise_rot_rad > 0) and not e.faults and not e.body_dropouts

    def _capture(self, t: float) -> None:
        if self._passthrough():
            number, bodies = self.emulator.frame_number(t), self._bodies_direct(t)
        else:
            got = self._bodies_noisy(t) if self._noisy_plain() else self._bodies_emulated(t)
            if got is None:
                return
            number, bodies = got
        hz = 10_000_000
        t_send = t + self.emulator.latency_s
        pkt = nn.encode_frame_rows(number, bodies, timestamp_s=t, mid_exposure_ticks=int(t * hz),
                              data_received_ticks=int(t * hz), transmit_ticks=int(t_send * hz),
                              models_changed=self.stats.frames_captured == 0)
        self.stats.frames_captured += 1
        self._pending.append((t_send, pkt))

    def _send_frame(self, pkt: bytes, now: float) -> None:
        self._last_frame = pkt
        for dest in self.destinations():
            try:
                self._sock.sendto(pkt, dest)
                self.stats.frames_sent += 1
            except OSError:
                self.stats.send_errors += 1


def _rows_usable(p_w, R) -> bool:
    """A position and rotation rows (lists of floats) that are finite: a non-finite value makes the sum so."""
    try:
        (x, y, z), ((a, b, c), (d, e, f), (g, h, i)) = p_w, R
        return math.isfinite(float(x) + float(y) + float(z) + float(a) + float(b) + float(c) + float(d) + float(e)
                             + float(f) + float(g) + float(h) + float(i))
    except (TypeError, ValueError):
        return False


def _pose_floats(p_w, q_wb) -> tuple | None:
    """(x, y, z, qw, qx, qy, qz) as floats of a usable pose (finite position, finite non-zero quaternion of
    4 elements; arrays, lists or tuples — or R_wb as three lists of 3 floats, turned into its quaternion
    with w ≥ 0), else None (as famdq_link.mocap.source.sample_is_finite)."""
    try:
        x, y, z = p_w.tolist() if hasattr(p_w, "tolist") else p_w
        if type(q_wb) is list and len(q_wb) == 3:
            if not _rows_usable(p_w, q_wb):
                return None
            q_wb = wire_math.rot_to_quat(q_wb)
        qw, qx, qy, qz = q_wb.tolist() if hasattr(q_wb, "tolist") else q_wb
        x, y, z, qw, qx, qy, qz = float(x), float(y), float(z), float(qw), float(qx), float(qy), float(qz)
    except (TypeError, ValueError, ZeroDivisionError):     # ZeroDivisionError: rows of no rotation (all 0)
        return None
    n2 = qw * qw + qx * qx + qy * qy + qz * qz
    return (x, y, z, qw, qx, qy, qz) if math.isfinite(x + y + z + n2) and n2 > 1e-12 else None


def free_udp_port(ip: str = "127.0.0.1") -> int:
    """A UDP port that was free a moment ago (for data ports the client binds itself)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((ip, 0))
        return s.getsockname()[1]


if __name__ == "__main__":  # the stand-alone command lives in natnet_cli.py
    from famdq_sitl.natnet_cli import main

    sys.exit(main())
