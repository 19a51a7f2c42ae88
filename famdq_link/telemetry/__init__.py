"""Telemetry of FAM-DQ flights (H8, issue 6): TelemetryFrame, the Rerun sink, the .tlog writer, replay.

    from famdq_link.telemetry import TelemetryFrame, RerunSink, TlogWriter, open_sink, ControllerTelemetry, open_telemetry

Heavy imports (rerun) happen only when a sink is built, so importing this package stays cheap.
"""

from famdq_link.telemetry.frame import BODIES, TelemetryFrame, empty_frame, frame_from_controller  # noqa: F401
from famdq_link.telemetry.sinks import NullSink, Target, TelemetrySink, open_sink, parse_target  # noqa: F401


def __getattr__(name):
    if name in ("RerunSink", "SinkStats"):
        from famdq_link.telemetry import rerun_sink
        return getattr(rerun_sink, name)
    if name in ("TlogWriter", "read_tlog"):
        from famdq_link.telemetry import tlog
        return getattr(tlog, name)
    if name in ("ControllerTelemetry", "open_telemetry"):
        from famdq_link.telemetry import live
        return getattr(live, name)
    raise AttributeError(name)
