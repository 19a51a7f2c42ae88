"""Where telemetry goes: target strings, the TelemetrySink protocol, the served web viewer (H8, issue 6).

Target strings (`--rerun TARGET` of `famdq run` / `famdq fly`, `RerunSink(target)`):

  PATH.rrd                    a recording file (the default; parent folders are created)
  spawn                       a native viewer spawned by famdq (rerun's own `spawn`)
  connect [URL]               a running viewer or proxy, e.g. `connect rerun+http://127.0.0.1:9876/proxy`
                              (a bare `rerun+http://…` URL means the same)
  serve[:HOST[:PORT[:WEB]]]   the bundled `rerun` binary as a gRPC proxy + web viewer, bound to HOST
                              (default 127.0.0.1; the Python serve calls would listen on 0.0.0.0, FACTS.md),
                              gRPC on PORT and the web page on WEB (default: free ports, printed)
  memory                      an in-memory recording (tests)
  none                        no telemetry (a NullSink)

A TelemetrySink has `log(frame)`, `event(t_s, level, kind, text)`, `close()` and `stats`; `log` and `event`
never block and never raise.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"
TARGET_FORMS = "PATH.rrd, spawn, connect [URL], serve[:HOST[:PORT[:WEBPORT]]], memory, none"


class TelemetrySink(Protocol):
    stats: object

    def log(self, frame) -> None: ...

    def event(self, t_s: float, level: str, kind: str, text: str) -> None: ...

    def close(self): ...


@dataclass(frozen=True)
class Target:
    kind: str                     # file | spawn | connect | serve | memory | none
    path: Path | None = None
    url: str | None = None
    host: str = "127.0.0.1"
    port: int = 0
    web_port: int = 0


def _port(text: str, spec: str) -> int:
    try:
        p = int(text)
    except ValueError:
        raise ValueError(f"bad telemetry target {spec!r}: port {text!r} is not a number; accepted: {TARGET_FORMS}") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"bad telemetry target {spec!r}: port {p} out of range 0..65535")
    return p


def parse_target(spec: str | os.PathLike) -> Target:
    """A target string (module docstring) → Target. Raises ValueError naming the string and the forms."""
    if isinstance(spec, os.PathLike):
        return Target("file", path=Path(spec))
    text = str(spec).strip()
    if not text:
        raise ValueError(f"empty telemetry target; accepted: {TARGET_FORMS}")
    head, _, rest = text.partition(" ")
    rest = rest.strip()
    if text in ("spawn", "memory", "none"):
        return Target(text)
    if head == "connect":
        url = rest or DEFAULT_CONNECT_URL
        if not url.startswith(("rerun://", "rerun+http://", "rerun+https://")):
            raise ValueError(f"bad telemetry target {text!r}: the URL must start with rerun+http:// (e.g. {DEFAULT_CONNECT_URL})")
        return Target("connect", url=url)
    if text.startswith(("rerun://", "rerun+http://", "rerun+https://")):
        return Target("connect", url=text)
    if text == "serve" or text.startswith("serve:"):
        parts = text.split(":")[1:]
        if len(parts) > 3:
            raise ValueError(f"bad telemetry target {text!r}; accepted: {TARGET_FORMS}")
        host = parts[0] if parts and parts[0] else "127.0.0.1"
        port = _port(parts[1], text) if len(parts) > 1 else 0
        web = _port(parts[2], text) if len(parts) > 2 else 0
        return Target("serve", host=host, port=port, web_port=web)
    if text.endswith(".rrd"):
        return Target("file", path=Path(text))
    raise ValueError(f"bad telemetry target {text!r}: not a .rrd path nor a known form; accepted: {TARGET_FORMS}")


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on host right now (bind 0, read, close)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def rerun_binary() -> str:
    """The native `rerun` executable of rerun-sdk (rerun_cli/rerun). Not `.venv/bin/rerun`: that is a Python
    wrapper that runs the binary as ITS child, so stopping the wrapper would orphan the server."""
    try:
        import rerun_cli
        exe = Path(rerun_cli.__file__).parent / "rerun"
        if exe.exists():
            return str(exe)
    except ImportError:
        pass
    found = shutil.which("rerun")
    if found is None:
        raise FileNotFoundError("the rerun binary (from rerun-sdk) is neither in rerun_cli nor on PATH")
    return found


class ServeProcess:
    """The bundled `rerun --serve-web --bind HOST` as a child process; `url` is its gRPC proxy."""

    def __init__(self, proc: subprocess.Popen, host: str, port: int, web_port: int):
        self.proc, self.host, self.port, self.web_port = proc, host, port, web_port
        self.url = f"rerun+http://{host}:{port}/proxy"
        self.web_url = f"http://{host}:{web_port}/?url={self.url}"

    def stop(self, timeout_s: float = 5.0) -> None:
        """Terminate the server and anything it started (its own process group), then reap it."""
        stop_process(self.proc, timeout_s)


def stop_process(proc: subprocess.Popen, timeout_s: float = 5.0) -> None:
    """SIGTERM the process group of `proc` (started with start_new_session=True), SIGKILL after timeout_s."""
    import signal
    for sig in (signal.SIGTERM, signal.SIGKILL):
        if proc.poll() is not None:
            break
        try:
            os.killpg(proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            proc.send_signal(sig)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            continue
    try:                                    # the group may outlive its leader: make sure nothing stays
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def start_serve(host: str = "127.0.0.1", port: int = 0, web_port: int = 0, *, timeout_s: float = 15.0) -> ServeProcess:
    """Start the web viewer bound to `host` and wait until its gRPC port accepts; ports 0 → free ones."""
    port = port or free_port(host)
    web_port = web_port or free_port(host)
    cmd = [rerun_binary(), "--serve-web", "--bind", host, "--port", str(port), "--web-viewer-port", str(web_port)]
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    serve = ServeProcess(proc, host, port, web_port)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise OSError(f"rerun --serve-web exited with {proc.returncode} (ports {port}/{web_port} on {host} taken?)")
        try:
            with socket.create_connection((host, port), timeout=0.5):
                return serve
        except OSError:
            time.sleep(0.1)
    serve.stop()
    raise OSError(f"rerun --serve-web did not listen on {host}:{port} within {timeout_s} s")


class NullSink:
    """Counts what it is given and keeps nothing (target `none`)."""

    accepts_captures = True

    def __init__(self):
        from famdq_link.telemetry.rerun_sink import SinkStats
        self.stats = SinkStats()

    def log(self, frame) -> None:
        self.stats.frames_logged += 1

    def event(self, t_s, level, kind, text) -> None:
        self.stats.events_logged += 1

    def close(self):
        return self.stats


def open_sink(target: str | os.PathLike, **kwargs) -> TelemetrySink:
    """A sink for a target string: NullSink for `none`, else a RerunSink(target, **kwargs)."""
    t = parse_target(target)
    if t.kind == "none":
        return NullSink()
    from famdq_link.telemetry.rerun_sink import RerunSink
    return RerunSink(t, **kwargs)
