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
