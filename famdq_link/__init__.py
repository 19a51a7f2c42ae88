"""famdq-link: flight software for the FAM-DQ dual-quadrotor aerial manipulator.

The flight side (this package) is pure math plus a thin I/O layer; the simulated vehicle
lives in `famdq_sitl` (folder `sitl/`), the operator's tools in `famdq_tools` (`tools/`).
"""

__version__ = "0.1.0"
