"""The global controller (paper §IV-A): reference, position loop, rod pointing, servo, τ_d1. Owner: H1.

Public: `Reference`, `GlobalController(vehicle, gains)` (`.reset()`, `.update(state, ref, dt_s) -> GlobalCommand`),
`extract_attitude`, `servo_command`, `vehicle_inertias`.
"""

from famdq_link.control.reference import Reference
from famdq_link.control.global_controller import GlobalController, TickDebug, vehicle_inertias
from famdq_link.control.pointing import extract_attitude, servo_command

__all__ = ["Reference", "GlobalController", "TickDebug", "vehicle_inertias", "extract_attitude", "servo_command"]
