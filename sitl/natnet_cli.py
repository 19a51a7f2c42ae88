"""The emulated NatNet server as a command, demo scenes, and a child-process helper for tests.

    python -m famdq_sitl.natnet_cli --command-port 0 --data-port 0 --scene static --duration 10

prints `READY <command port> <data port>` once bound, streams until --duration or SIGTERM, then
`DONE frames_sent=… commands=…`. libmotioncapture's connect() holds the GIL while it waits for
the server, so a client and this server in one Python process deadlock: run the server in its
own process (`ServerProcess`), as a lab runs Motive.

Owner: H5 (mocap).
"""

from __future__ import annotations

import argparse
import math
import sys
import threading

import numpy as np

from famdq_link.frames import rot_to_quat, rot_x, rot_y, rot_z
from famdq_sitl.mocap_emu import MocapEmulator
from famdq_sitl.natnet_server import SEND_MODES, NatNetServer, free_udp_port  # noqa: F401 (re-exported)


def demo_scene(name: str):
    """A callable(t) → {name: (p_w, q_wb)} for tests and manual runs.

    "static": four bodies at fixed, distinct poses (one pitched 90°, one rolled and yawed).
    "clock": "static" plus a body "clock" at p_w = (t, 0, 0) (server time in its position).
    "circle": the frame on a 1 m circle at 1 m height, period 4 s, yawing along.
    """
    if name == "static":
        poses = {
            "frame": (np.array([0.5, -0.25, 1.0]), rot_to_quat(rot_z(0.3))),
            "module1": (np.array([0.5, 0.2, 1.05]), rot_to_quat(rot_y(math.pi / 2))),
            "module2": (np.array([0.5, -0.7, 0.95]), rot_to_quat(rot_z(-1.0) @ rot_x(0.4))),
            "end_effector": (np.array([0.62, -0.25, 0.98]), rot_to_quat(rot_y(-0.6))),
        }
        return lambda t: poses
    if name == "clock":
        # The static bodies plus "clock" at x = t: a client that cannot see frame numbers
        # (libmotioncapture's Python binding) can still tell which capture it got.
        static = demo_scene("static")
        unit = rot_to_quat(np.eye(3))
        return lambda t: {**static(t), "clock": (np.array([t, 0.0, 0.0]), unit)}
    if name == "circle":
        def circle(t):
            a = 2 * math.pi * t / 4.0
            p = np.array([math.cos(a), math.sin(a), 1.0])
            q = rot_to_quat(rot_z(a + math.pi / 2))
            return {"frame": (p, q), "module1": (p + [0, 0, 0.05], q), "module2": (p - [0, 0, 0.05], q),
                    "end_effector": (p, q)}
        return circle
    raise ValueError(f"unknown demo scene {name!r}: choose 'static', 'clock' or 'circle'")


def _window(text: str) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"dropout window {text!r}: write T0:T1 in seconds") from None
    return a, b


class ServerProcess:
    """The stand-alone server as a child process (`python -m famdq_sitl.natnet_cli ARGS`).

    libmotioncapture's connect() holds the GIL while it waits for the server, so a client and
    a server in one Python process deadlock: the server must live in another process.
    Waits (bounded by ready_timeout_s) for the READY line; `.command_port`, `.data_port`;
    stop() terminates it (then kills after 2 s). A context manager.
    """

    def __init__(self, args: list[str], ready_timeout_s: float = 15.0):
        import subprocess

        self.proc = subprocess.Popen([sys.executable, "-m", "famdq_sitl.natnet_cli", *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        ready = threading.Event()
        self.lines: list[str] = []

        def reader():
            for line in self.proc.stdout:
                self.lines.append(line.strip())
                if line.startswith("READY"):
                    ready.set()

        self._reader = threading.Thread(target=reader, daemon=True)
        self._reader.start()
        if not ready.wait(ready_timeout_s):
            self.stop()
            err = self.proc.stderr.read() if self.proc.stderr else ""
            raise RuntimeError(f"natnet_server did not become ready in {ready_timeout_s} s: {err.strip()}")
        _, cmd, data = self.lines[-1].split()[:3]
        self.command_port, self.data_port = int(cmd), int(data)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(2.0)
            except Exception:
                self.proc.kill()
                self.proc.wait(2.0)
        self._reader.join(2.0)  # it ends at EOF; close the pipes only after it
        for f in (self.proc.stdout, self.proc.stderr):
            if f is not None:
                f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


def _body_window(text: str) -> tuple[str, tuple[float, float]]:
    name, sep, window = text.partition(":")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"body dropout {text!r}: write NAME:T0:T1 (seconds)")
    return name, _window(window)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m famdq_sitl.natnet_cli", description="Emulated OptiTrack NatNet server (unicast).")
    ap.add_argument("--bind", default="127.0.0.1")
    ap.add_argument("--command-port", type=int, default=1510)
    ap.add_argument("--data-port", type=int, default=1511)
    ap.add_argument("--rate", type=float, default=240.0, help="Hz")
    ap.add_argument("--latency", type=float, default=0.0, help="s")
    ap.add_argument("--noise-pos", type=float, default=0.0, help="m (1 σ)")
    ap.add_argument("--noise-rot", type=float, default=0.0, help="rad (1 σ)")
    ap.add_argument("--dropout", type=_window, action="append", default=[], help="T0:T1 s after start; repeatable")
    ap.add_argument("--body-dropout", type=_body_window, action="append", default=[],
                    help="NAME:T0:T1 — the body streams untracked in that window; repeatable")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scene", default="static", choices=("static", "clock", "circle"))
    ap.add_argument("--send-to", default="data_port", choices=SEND_MODES)
    ap.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    a = ap.parse_args(argv)
    try:
        emu = MocapEmulator(rate_hz=a.rate, latency_s=a.latency, noise_pos_m=a.noise_pos,
                            noise_rot_rad=a.noise_rot, dropouts=a.dropout, seed=a.seed,
                            body_dropouts={n: [w for m, w in a.body_dropout if m == n] for n, _ in a.body_dropout})
        srv = NatNetServer(a.bind, a.command_port, a.data_port, None, demo_scene(a.scene), emulator=emu, send_to=a.send_to)
        srv.bind()
    except (ValueError, OSError) as exc:
        print(f"natnet_server: {exc}", file=sys.stderr)
        return 2
    print(f"READY {srv.command_port} {srv.data_port}", flush=True)
    try:
        srv.serve_forever(a.duration)
    except KeyboardInterrupt:
        pass
    finally:
        srv.stop()
    print(f"DONE frames_sent={srv.stats.frames_sent} commands={srv.stats.commands}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
