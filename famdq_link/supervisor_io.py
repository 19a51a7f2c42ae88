"""What the supervisor is handed and hands back each tick (famdq_link/supervisor.py), and its events.

Plain dataclasses, no behaviour: the glue (famdq_link/flight.py) fills `Inputs` from the links, the
estimator and the controller's last output; `Supervisor.update` returns an `Output`. Owner: H7b.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from famdq_link.mission import Reference


@dataclass
class Event:
    t_s: float
    level: str          # "info" | "warning" | "error"
    kind: str           # e.g. "phase", "failsafe", "refused", "preflight"
    text: str


@dataclass
class ModuleInputs:
    """One module as the link sees it this tick."""
    link_age_s: float = math.inf        # since the newest message (heartbeat or attitude telemetry), s
    heartbeat_seen: bool = False        # a HEARTBEAT has arrived (mode and armed state known)
    heartbeat_t_s: float = -math.inf    # when the newest HEARTBEAT arrived (armed/offboard are that old)
    armed: bool = False
    offboard: bool = False
    signing: bool = False
    params: dict | None = None          # name → value read so far (None: no read started)
    params_done: bool = False
    params_missing: tuple = ()
    latency_s: float = math.nan          # one-way link latency: TIMESYNC round trip / 2 (mean), s; NaN: not measured


@dataclass
class Inputs:
    t_s: float
    modules: tuple[ModuleInputs, ModuleInputs]
    state: object = None                # famdq_link.state.VehicleState or None
    fresh: bool = False                 # estimator health: fresh
    results: dict = field(default_factory=dict)   # (command, i) → CommandResult-like (status, reason)
    command_finite: bool = True
    saturated: bool = False
    module_yaw_rad: tuple[float, float] = (0.0, 0.0)
    trim_thrust_n: tuple[float, float] | None = None   # the modules' thrusts averaged over the last closed-loop second
    last_thrust_n: tuple[float, float] | None = None   # the closed loop's last thrust pair (None when not tracking)
    vertical_thrust_n: float | None = None  # vertical part of both modules' thrusts at the last closed-loop tick, N


@dataclass
class Output:
    phase: str
    control: str = "none"
    reference: Reference | None = None
    thrust_n: tuple[float, float] | None = None
    tilt_rad: tuple[float, float] = (0.0, 0.0)      # level modes: each module pitched about its own y by this
    liftoff_ramp_mps3: float = 0.0                    # track: the position loop's vertical integrator rises this fast (lift-off)
    ee_weight_share: float = 0.0                      # track: share of the EE weight's moment τ_d1 feeds forward (liftoff.py)
    commands: list = field(default_factory=list)     # [(name, i)]: offboard, arm, disarm, force_disarm, land, read_params
    events: list = field(default_factory=list)


def _hold(p, R) -> Reference:
    return Reference(p_w=np.array(p, dtype=float), v_w=np.zeros(3), a_w=np.zeros(3), R_we=np.array(R, dtype=float))


def _yaw_of(R) -> float:
    return math.atan2(R[1, 0], R[0, 0])
