"""Mocap sources behind one interface (source.py): libmotioncapture backends on a thread,
MAVLink ODOMETRY from a bridge, an in-memory source for lock-step runs; axis conventions.

Owner: H5 (mocap). Import the concrete sources from their modules (motioncapture_source,
odometry_source, memory_source) so that importing this package pulls in no I/O library.
"""

from famdq_link.mocap.source import (  # noqa: F401
    DEFAULT_BODY_NAMES,
    MocapFrame,
    MocapSource,
    RigidBodySample,
    SourceStats,
)
