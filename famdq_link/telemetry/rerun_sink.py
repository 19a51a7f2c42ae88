"""RerunSink: the telemetry of every controller tick into a Rerun recording, off the hot path (H8, issue 6).

    sink = RerunSink("out/flight.rrd", recording_id="circle-0")      # or "spawn", "connect URL", "serve", "memory"
    sink.log(frame)                   # in the control loop: O(1), never blocks, never raises
    sink.event(t_s, "warning", "failsafe", "mocap stale")
    sink.close()                      # drains the queue, flushes, disconnects; returns stats

`log()` and `event()` only append to bounded queues (a full queue drops the newest item and counts it).
A background thread wakes every `batch_period_s` (0.5 s: the viewer lags by that much; a batch costs ≈8 ms of
CPU whatever its size, so 2 batches/s keep the writer near 2 % of a core), stacks the queued frames into arrays and writes each
entity with ONE `send_columns` call per batch (FACTS.md: one `rr.log` per scalar per tick costs 2.6 ms
at 200 Hz; `send_columns` of 2000 rows × 20 scalars ≈ 3 ms). Any failure of the recording (viewer gone,
disk unwritable) is counted in `stats.errors`, logged once as a warning, and never raised into the
caller. `threaded=False` writes synchronously in `flush()`/`close()` and never drops (replay uses it).

Entities: famdq_link.telemetry.entities. The recording is its own `rr.RecordingStream` (not the global
one), so two sinks can coexist.

A viewer that is gone (connect/spawn/serve): rerun's gRPC client keeps trying for 5 s at disconnect, longer
than `close()` waits (close_timeout_s). A thread of ours still inside that native call when the interpreter
finalises is killed on its way back and the process aborts (SIGABRT, "terminate called without an active
exception": measured here, 1 run in 6 under load). So every such thread is tracked, and an atexit handler —
registered after rerun's own, so it runs first — joins them (`wait_for_network_shutdown`, ≤ AT_EXIT_WAIT_S)
while the interpreter is still whole: the exit waits up to ≈5 s for a dead viewer instead of aborting.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from famdq_link.telemetry import entities as E
from famdq_link.telemetry.frame import TelemetryFrame, columns, derived_columns
from famdq_link.telemetry.geometry import THRUST_ARROW_M_PER_N, THRUST_COLORS
from famdq_link.telemetry.sinks import Target, parse_target, start_serve

log = logging.getLogger(__name__)

_XYZW = [1, 2, 3, 0]          # Rerun quaternions are [x, y, z, w]; ours are [w, x, y, z]
AT_EXIT_WAIT_S = 8.0          # chosen: rerun gives an unreachable viewer 5 s at shutdown, plus margin

_pending: list[threading.Thread] = []      # threads that may still be inside rerun's network shutdown
_pending_lock = threading.Lock()
_atexit_registered = False


def _track(thread: threading.Thread) -> None:
    """Remember a thread still inside (or about to enter) rerun's network calls, to be joined before exit."""
    global _atexit_registered
    import atexit

    with _pending_lock:
        _pending[:] = [t for t in _pending if t.is_alive()]
        _pending.append(thread)
        if not _atexit_registered:          # after `import rerun` (its atexit shutdown): LIFO, ours runs first
            atexit.register(wait_for_network_shutdown)
            _atexit_registered = True


def wait_for_network_shutdown(timeout_s: float = AT_EXIT_WAIT_S) -> bool:
    """Join the sinks' threads still in rerun's network shutdown (a viewer that is gone), at most timeout_s
    in all. True when none is left. Called at interpreter exit (atexit); callers may call it earlier."""
    deadline = time.monotonic() + max(0.0, float(timeout_s))
    with _pending_lock:
        threads = list(_pending)
    for t in threads:
        t.join(max(0.0, deadline - time.monotonic()))
    with _pending_lock:
        _pending[:] = [t for t in _pending if t.is_alive()]
        return not _pending


@dataclass
class SinkStats:
    frames_logged: int = 0      # frames written to the recording
    frames_dropped: int = 0     # frames refused because the queue was full (or the sink was closed)
    events_logged: int = 0
    events_dropped: int = 0
    errors: int = 0             # failed writes / failed set-up (each counted, the first logged)
    batches: int = 0            # send batches written
    writer_cpu_s: float = 0.0   # CPU time the writer spent converting and sending (its own thread), s


class RerunSink:
    """TelemetrySink writing to Rerun. See the module docstring.

    target: a `.rrd` path (default), "spawn", "connect [URL]", "serve[:HOST[:PORT]]", "memory", or a
      parsed `Target`. recording_id: Rerun recording id (same id → the viewer merges). timeline:
      "sim_time" (lock-step) or "flight_time" (real time). vehicle: for the display geometry
      (default: the bundled description). queue_size: frames held at most before dropping.
    Raises ValueError only for a malformed target string (user input); I/O failures are counted."""

    accepts_captures = True          # log() takes TickCaptures too (ControllerTelemetry's deferred mode)

    def __init__(self, target: str | Target = "flight.rrd", *, recording_id: str | None = None, app_id: str = "famdq",
                 blueprint: bool = True, timeline: str = "sim_time", vehicle=None, queue_size: int = 8192,
                 batch_period_s: float = 0.5, threaded: bool = True, close_timeout_s: float = 2.0):
        import rerun as rr

        self._rr = rr
        self.target = target if isinstance(target, Target) else parse_target(target)
        if timeline not in E.TIMELINES:
            raise ValueError(f"timeline must be one of {E.TIMELINES}, got {timeline!r}")
        self.timeline = timeline
        self.stats = SinkStats()
        self.memory = None               # rr MemoryRecording for target "memory"
        self.serve = None                # ServeProcess for target "serve"
        self._warned = False
        self._frames: deque = deque()
        self._events: deque = deque()
        self._queue_size = int(queue_size)
        self._phase = None
        self._closed = False
        self._lock = threading.Lock()    # one writer at a time (thread vs flush/close)
        self.rec = rr.RecordingStream(app_id, recording_id=recording_id)
        bp = None
        if blueprint:
            from famdq_link.telemetry.blueprint import default_blueprint
            bp = default_blueprint(timeline)
        self._wake = threading.Event()
        self._stop = False
        self._thread = None
        self._period = float(batch_period_s)
        self._close_timeout_s = float(close_timeout_s)
        setup = (bp, vehicle)
        if threaded and self.target.kind in ("spawn", "connect", "serve"):
            # Connecting waits for the viewer (≈6 s when none answers): done on the writer thread, while
            # log() already queues.
            self._thread = threading.Thread(target=self._run, args=(setup,), name="famdq-rerun-sink", daemon=True)
            self._thread.start()
            return
        self._setup(setup)
        if threaded:
            self._thread = threading.Thread(target=self._run, name="famdq-rerun-sink", daemon=True)
            self._thread.start()

    # ---- the hot path -------------------------------------------------------------------------------
    def log(self, frame) -> None:
        """Queue one TelemetryFrame (or a TickCapture, made into a frame on the writer thread); O(1), never
        blocks. A full queue drops this frame and counts it."""
        if self._closed or (self._thread is not None and len(self._frames) >= self._queue_size):
            self.stats.frames_dropped += 1
            return
        self._frames.append(frame)

    def event(self, t_s: float, level: str, kind: str, text: str) -> None:
        """Queue one supervisor event (level info | warning | error) for the `/events` text log."""
        if self._closed or (self._thread is not None and len(self._events) >= self._queue_size):
            self.stats.events_dropped += 1
            return
        self._events.append((float(t_s), str(level), str(kind), str(text)))

    # ---- life cycle ---------------------------------------------------------------------------------
    def flush(self) -> None:
        """Write everything queued now (on the caller's thread)."""
        self._drain()

    def close(self) -> SinkStats:
        """Stop the thread, write what is queued, flush and disconnect the recording. Idempotent."""
        if self._closed:
            return self.stats
        self._closed = True
        if self._thread is not None:
            self._stop = True
            self._wake.set()
            network = self.target.kind in ("spawn", "connect", "serve")
            self._thread.join(timeout=self._close_timeout_s if network else 30.0)
            if self._thread.is_alive():
                _track(self._thread)         # still connecting or writing: joined before the interpreter exits
        self._drain()
        # A viewer that is gone would hold a full flush for ever: bounded for network targets.
        timeout = 60.0 if self.target.kind in ("file", "memory") else self._close_timeout_s
        self._guard(lambda: self.rec.flush(timeout_sec=timeout), "flush")
        if self.target.kind in ("file",):
            self._guard(lambda: self.rec.disconnect(), "disconnect")
        elif self.target.kind != "memory":
            # rerun waits up to 5 s for an unreachable viewer on disconnect: bounded here too.
            done = threading.Thread(target=lambda: self._guard(self.rec.disconnect, "disconnect"),
                                    name="famdq-rerun-disconnect", daemon=True)
            _track(done)
            done.start()
            done.join(timeout=self._close_timeout_s)
        if self.serve is not None:
            self.serve.stop()
        return self.stats

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ---- internals ----------------------------------------------------------------------------------
    def _guard(self, fn, what: str):
        try:
            return fn()
        except Exception as exc:  # a failing sink never raises into the flight loop
            self._count_error(what, exc)
            return None

    def _count_error(self, what: str, exc: Exception) -> None:
        self.stats.errors += 1
        if not self._warned:
            self._warned = True
            log.warning("telemetry: Rerun sink %s failed (%r); counting further errors silently", what, exc)

    def _open(self, t: Target, bp) -> None:
        rec = self.rec
        if t.kind == "file":
            t.path.parent.mkdir(parents=True, exist_ok=True)
            rec.save(str(t.path), default_blueprint=bp)
        elif t.kind == "memory":
            self.memory = rec.memory_recording()
            if bp is not None:
                rec.send_blueprint(bp)
        elif t.kind == "spawn":
            rec.spawn(default_blueprint=bp, detach_process=True)
        elif t.kind == "connect":
            rec.connect_grpc(t.url, default_blueprint=bp)
        elif t.kind == "serve":
            self.serve = start_serve(t.host, t.port, t.web_port)
            rec.connect_grpc(self.serve.url, default_blueprint=bp)

    def _log_static(self, vehicle) -> None:
        from famdq_link.telemetry.geometry import log_static_geometry

        rr = self._rr
        log_static_geometry(self.rec, vehicle)
        for path, names in E.SERIES_NAMES.items():
            self.rec.log(path, rr.SeriesLines(names=names), static=True)

    def _setup(self, setup) -> None:
        bp, vehicle = setup
        self._guard(lambda: self._open(self.target, bp), "open")
        self._guard(lambda: self._log_static(vehicle), "static geometry")

    def _run(self, setup=None) -> None:
        if setup is not None:
            self._setup(setup)
        while not self._stop:
            self._wake.wait(self._period)
            self._drain()

    def _drain(self) -> None:
        with self._lock:
            c0 = time.thread_time()
            self._drain_locked()
            self.stats.writer_cpu_s += time.thread_time() - c0

    def _drain_locked(self) -> None:
        frames = [self._frames.popleft() for _ in range(len(self._frames))]
        events = [self._events.popleft() for _ in range(len(self._events))]
        if frames:
            frames = self._as_frames(frames)
        if frames and self._guard(lambda: self._write_frames(frames), "write") is not None:
            self.stats.frames_logged += len(frames)
            self.stats.batches += 1
        if events and self._guard(lambda: self._write_events(events), "write events") is not None:
            self.stats.events_logged += len(events)

    def _as_frames(self, items) -> list:
        """TelemetryFrames (TickCaptures made into frames); an item that is neither is counted and left out."""
        out = []
        for f in items:
            try:
                out.append(f if isinstance(f, TelemetryFrame) else f.to_frame())
            except Exception as exc:
                self.stats.frames_dropped += 1
                self._count_error("frame conversion", exc)
        return out

    def _time(self, t):
        return [self._rr.TimeColumn(self.timeline, duration=t)]

    def _send(self, path, t, mask, columns):
        if mask is not None:
            if not mask.any():
                return
            t = t[mask]
        self.rec.send_columns(path, indexes=self._time(t), columns=columns)
        # Let the control thread have the GIL between entities: it waits at most one call (≈0.1–0.3 ms),
        # not Python's 5 ms switch interval.
        time.sleep(0)

    def _write_frames(self, frames: list[TelemetryFrame]) -> bool:
        rr = self._rr
        t = np.fromiter((f.t_s for f in frames), float, len(frames))
        rows = np.stack([f.row for f in frames])                  # (n, ROW_LEN): one copy, then views
        d = derived_columns(rows)
        p, q = columns(rows, "p_w"), d["q_wb"]                     # (n, 4, 3), (n, 4, 4) wxyz
        for k, path in enumerate(E.BODY_PATHS):
            ok = np.isfinite(p[:, k]).all(axis=1) & np.isfinite(q[:, k]).all(axis=1)
            self._send(path, t, ok, rr.Transform3D.columns(translation=p[ok, k], quaternion=q[ok, k][:, _XYZW]))
        rp, rq = columns(rows, "ref_p_w"), d["ref_q_we"]
        ok = np.isfinite(rp).all(axis=1) & np.isfinite(rq).all(axis=1)
        self._send(E.REFERENCE, t, ok, rr.Transform3D.columns(translation=rp[ok], quaternion=rq[ok][:, _XYZW]))
        tw = columns(rows, "thrust_w")                             # (n, 2, 3)
        for i, path in enumerate(E.THRUST_ARROWS):
            origin = p[:, 1 + i]
            ok = np.isfinite(origin).all(axis=1) & np.isfinite(tw[:, i]).all(axis=1)
            n = int(ok.sum())
            self._send(path, t, ok, rr.Arrows3D.columns(
                origins=origin[ok], vectors=tw[ok, i] * THRUST_ARROW_M_PER_N,
                colors=np.tile(np.array(THRUST_COLORS[i], dtype=np.uint8), (n, 1))))
        series = {
            E.POSITION_ERROR: d["position_error_m"],
            E.ATTITUDE_ERROR: d["attitude_error_deg"],
            E.THRUST: columns(rows, "thrust_n"),
            E.JOINT_ANGLES: np.degrees(columns(rows, "joint_rad")),
            E.SERVO_ANGLE: np.degrees(columns(rows, "servo_rad"))[:, None],
            E.FF_TORQUE: columns(rows, "tau_ff_nm")[:, None],
            E.LATENCY: 1e3 * columns(rows, "latency_s"),
            E.LOSS: columns(rows, "loss"),
        }
        for path, values in series.items():
            # A row with nothing known is left out; a partly known row keeps NaN (a gap in that series);
            # ±inf (e.g. a dead link's age) would wreck the plot's scale: a gap too.
            values = np.where(np.isfinite(values), values, np.nan)
            known = ~np.isnan(values).all(axis=1)
            self._send(path, t, known, rr.Scalars.columns(scalars=values[known]))
        phases_t, phases = [], []
        for f in frames:
            if f.phase and f.phase != self._phase:
                self._phase = f.phase
                phases_t.append(f.t_s)
                phases.append(f.phase)
        if phases:
            self._send(E.PHASE, np.array(phases_t), None, rr.TextLog.columns(text=phases, level=["INFO"] * len(phases)))
        return True

    def _write_events(self, events) -> bool:
        t = np.array([e[0] for e in events])
        levels = [E.LEVELS.get(e[1].lower(), e[1].upper()) for e in events]
        texts = [f"[{e[2]}] {e[3]}" for e in events]
        self._send(E.EVENTS, t, None, self._rr.TextLog.columns(text=texts, level=levels))
        return True
