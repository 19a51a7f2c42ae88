"""The default Rerun blueprint of a FAM-DQ recording (CONTRACT.md "What a Rerun recording holds") (H8).

Layout: the 3D view of `/world` on the left (about 45 % of the width); on the right a grid of time-series
plots — position error, EE attitude error, module thrusts, joint angles, servo angle, feed-forward torque, link latency and
loss — and the supervisor event log below them. Entity paths come from `famdq_link.telemetry.entities`.
"""

from __future__ import annotations

from famdq_link.telemetry import entities as E


def default_blueprint(timeline: str = "sim_time"):
    """A `rerun.blueprint.Blueprint` laying out every entity of a recording, on `timeline`, the time cursor
    following the newest data (live: what just happened; a file: its end)."""
    import rerun.blueprint as rrb

    plots = rrb.Grid(
        rrb.TimeSeriesView(origin=E.POSITION_ERROR, name="position error (m)"),
        rrb.TimeSeriesView(origin=E.ATTITUDE_ERROR, name="EE attitude error (deg)"),
        rrb.TimeSeriesView(origin=E.THRUST, name="module thrust (N)"),
        rrb.TimeSeriesView(origin=E.JOINT_ANGLES, name="joint angles (deg)"),
        rrb.TimeSeriesView(origin=E.SERVO_ANGLE, name="servo angle (deg)"),
        rrb.TimeSeriesView(origin=E.FF_TORQUE, name="feed-forward torque τ_d1 (N·m)"),
        rrb.TimeSeriesView(origin=E.LINK, name="link latency (ms) and loss"),
        grid_columns=2,
    )
    right = rrb.Vertical(plots, rrb.TextLogView(origin=E.EVENTS, name="supervisor events"), row_shares=[3, 1])
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Spatial3DView(origin="/world", name="FAM-DQ"), right, column_shares=[45, 55]),
        rrb.TimePanel(timeline=timeline, play_state="following"),
        collapse_panels=True,
    )
