"""What the global controller tracks: a reference sample (paper §IV-A). Owner: H1.

Frames: `_w` world (z up), `_e` end-effector. Position is that of O_b (the EE origin, where the
rod's centre sits), like `VehicleState.p_w`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Reference:
    """One reference sample.

    p_w: desired position of O_b, m (3).  v_w: its velocity, m/s.  a_w: its acceleration, m/s²
    (feed-forward).  R_we: desired EE attitude (EE → world).  omega_we: optional desired EE
    angular velocity, rad/s, expressed in the world frame (feed-forward of the rod pointing;
    its component along the rod is ignored: the servo, not the rates, sets the EE about the rod).
    f_ff_e, tau_ff_e: optional feed-forward wrench the EE should exert, added to the controller's
    demand before the allocation — force in N and torque about O_b in N·m, both in F_e (τy is
    ignored: not a control DoF). For interaction: the static-torque dock (ramp tau_ff_e[0]) and
    screw driving (push along the tool, turn about x_e).
    """
    p_w: np.ndarray
    v_w: np.ndarray
    a_w: np.ndarray
    R_we: np.ndarray
    omega_we: np.ndarray | None = None
    f_ff_e: np.ndarray | None = None
    tau_ff_e: np.ndarray | None = None

    @staticmethod
    def hover(p_w, R_we=None) -> "Reference":
        """Hold position p_w (m) at attitude R_we (identity by default), at rest."""
        return Reference(p_w=np.asarray(p_w, dtype=float), v_w=np.zeros(3), a_w=np.zeros(3),
                         R_we=np.eye(3) if R_we is None else np.asarray(R_we, dtype=float))
