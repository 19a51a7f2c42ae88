"""ControllerTelemetry: the glue between CentralController (famdq_link/flight.py) and a telemetry sink (H8).

    sink = open_sink(out_dir / "flight.rrd", recording_id=..., timeline="sim_time")
    tlog = TlogWriter(out_dir / "flight.tlog", clock); [tlog.attach(link.conn) for link in links]
    telemetry = ControllerTelemetry(sink, tlog=tlog)
    controller = CentralController(..., telemetry=telemetry)
    ...
    telemetry.close()

CentralController calls `on_event(event)` for each new supervisor Event and `on_tick(controller)` after every
tick. Each builds what the sink needs (a TelemetryFrame, an event tuple) and hands it over; the sink queues it.
`every_n` decimates frames (1 = every tick). `deferred=True` (default) hands the sink a TickCapture (references
to the tick's fresh state, reference and command objects, ≈2 µs) and the sink's thread copies them into a
frame; `deferred=False` builds the frame on the controller's thread (≈15 µs) for sinks that need frames. Any exception here is caught and counted (`errors`): telemetry
never stops the loop — CentralController also guards the call.
"""

from __future__ import annotations

from famdq_link.telemetry.frame import capture, frame_from_controller


class ControllerTelemetry:
    def __init__(self, sink, *, tlog=None, every_n: int = 1, arm_length_m: float | None = None, deferred: bool = True):
        if every_n < 1:
            raise ValueError(f"every_n must be ≥ 1, got {every_n}")
        self.sink, self.tlog = sink, tlog
        self.every_n = int(every_n)
        self.arm_length_m = arm_length_m
        self._build = capture if deferred and getattr(sink, "accepts_captures", False) else frame_from_controller
        self.ticks = 0
        self.errors = 0

    def on_tick(self, controller) -> None:
        self.ticks += 1
        if (self.ticks - 1) % self.every_n:
            return
        try:
            self.sink.log(self._build(controller, arm_length_m=self.arm_length_m))
        except Exception:
            self.errors += 1

    def on_event(self, event) -> None:
        try:
            self.sink.event(event.t_s, event.level, event.kind, event.text)
        except Exception:
            self.errors += 1

    def close(self) -> dict:
        """Close the sink and the tlog; returns their stats as plain dicts."""
        out = {"ticks": self.ticks, "errors": self.errors}
        stats = self.sink.close()
        out["sink"] = dict(vars(stats)) if stats is not None else {}
        if self.tlog is not None:
            out["tlog"] = dict(vars(self.tlog.close()))
        return out


def open_telemetry(rerun_target, *, clock, links=(), tlog_path=None, timeline: str = "flight_time",
                   recording_id: str | None = None, vehicle=None, epoch_unix_s: float | None = None,
                   every_n: int = 1) -> ControllerTelemetry:
    """One call for a flight process: the Rerun sink for `rerun_target` (a sinks.py target string: PATH.rrd,
    spawn, connect URL, serve, none), the .tlog at `tlog_path` (None: no MAVLink log) hooked on every link
    (`link.conn`, a pymavlink mavfile), and the ControllerTelemetry to hand to CentralController(telemetry=).

    clock: the controller's Clock (stamps the .tlog). epoch_unix_s: UNIX time of clock 0 — a real-time caller
    passes `time.time() - clock.now_s()`; default: the fixed lock-step epoch (LOCKSTEP_EPOCH_UNIX_S).
    Raises ValueError for a malformed target (user input: exit 2); I/O failures are counted, never raised."""
    from famdq_link.telemetry.sinks import open_sink
    from famdq_link.telemetry.tlog import LOCKSTEP_EPOCH_UNIX_S, TlogWriter

    sink = open_sink(rerun_target, recording_id=recording_id, timeline=timeline, vehicle=vehicle)
    tlog = None
    if tlog_path is not None:
        tlog = TlogWriter(tlog_path, clock, epoch_unix_s=LOCKSTEP_EPOCH_UNIX_S if epoch_unix_s is None else epoch_unix_s)
        for link in links:
            tlog.attach(getattr(link, "conn", link))
    L = float(vehicle.geometry.arm_length_m) if vehicle is not None else None
    return ControllerTelemetry(sink, tlog=tlog, every_n=every_n, arm_length_m=L)
