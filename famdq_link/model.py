"""The paper's wrench map: module thrusts and joint angles → wrench on the vehicle at O_b, in F_e.

Owner: H1 (issue 2). MODEL.md "Wrench map"; paper eqs. fm, taub, fmtaum.

Conventions (MODEL.md "Frames and angles"): module i's attitude relative to the end-effector
is R_i^e = R_y(θi) R_x(φi); its thrust axis is z_i, so its thrust in F_e is
    t_i = f_i R_i^e e3 = f_i [cosφi sinθi, −sinφi, cosφi cosθi].
Module-1 sits at −L y_e, module-2 at +L y_e (y_b = y_e: rotations about y keep y), so the
moment about O_b is  τ^e = (−L e2) × t_1 + (L e2) × t_2 = L e2 × (t_2 − t_1).

Everything here is a pure function of its arguments (no state, no I/O).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def module_rotation_e(phi_rad: float, theta_rad: float) -> np.ndarray:
    """R_i^e = R_y(θ) R_x(φ): module attitude relative to the end-effector (MODEL.md)."""
    cp, sp = math.cos(phi_rad), math.sin(phi_rad)
    ct, st = math.cos(theta_rad), math.sin(theta_rad)
    # R_y(θ) @ R_x(φ), multiplied out.
    return np.array([
        [ct, st * sp, st * cp],
        [0.0, cp, -sp],
        [-st, ct * sp, ct * cp],
    ])


def thrust_vector_e(thrust_n: float, phi_rad: float, theta_rad: float) -> tuple[float, float, float]:
    """t_i in F_e, N: f [cosφ sinθ, −sinφ, cosφ cosθ] (paper eq. fm, one module). Plain floats (fast path)."""
    cp = math.cos(phi_rad)
    return (thrust_n * cp * math.sin(theta_rad), -thrust_n * math.sin(phi_rad), thrust_n * cp * math.cos(theta_rad))


def module_thrust_vectors(thrust_n: Sequence[float], phi_rad: Sequence[float],
                          theta_rad: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """(t_1, t_2): each module's thrust vector in F_e, N (paper eq. fm)."""
    _check_pairs(thrust_n=thrust_n, phi_rad=phi_rad, theta_rad=theta_rad)
    return (np.array(thrust_vector_e(thrust_n[0], phi_rad[0], theta_rad[0])),
            np.array(thrust_vector_e(thrust_n[1], phi_rad[1], theta_rad[1])))


def wrench(thrust_n: Sequence[float], phi_rad: Sequence[float], theta_rad: Sequence[float],
           arm_length_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Wrench at O_b in F_e from module thrusts, module body torques neglected (paper eq. fmtaum).

    thrust_n, phi_rad, theta_rad: pairs (module 1, module 2) — collective thrust f_i in N,
    hinge angle φi and pitch relative to the EE θi in rad. arm_length_m: L, m (> 0).
    Returns (f_e, tau_e): force, N, and torque about O_b, N·m, both numpy 3-vectors in F_e:
        f^e = t_1 + t_2,   τ^e = L e2 × (t_2 − t_1) = L [t_2z − t_1z, 0, t_1x − t_2x].
    """
    _check_pairs(thrust_n=thrust_n, phi_rad=phi_rad, theta_rad=theta_rad)
    _check_arm(arm_length_m)
    t1 = thrust_vector_e(thrust_n[0], phi_rad[0], theta_rad[0])
    t2 = thrust_vector_e(thrust_n[1], phi_rad[1], theta_rad[1])
    f_e = np.array([t1[0] + t2[0], t1[1] + t2[1], t1[2] + t2[2]])
    tau_e = np.array([arm_length_m * (t2[2] - t1[2]), 0.0, arm_length_m * (t1[0] - t2[0])])
    return f_e, tau_e


def transmitted_module_torques_e(module_torque_nm: Sequence[Sequence[float]], phi_rad: Sequence[float],
                                 theta_rad: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """The part of each module's body torque that reaches the frame and end-effector, in F_e, N·m.

    module_torque_nm: (τ_1 in F_1, τ_2 in F_2), the torques each module's rotors make about its
    own centre (roll, pitch, yaw), N·m.

    What is transmitted follows from the joints (MODEL.md "Bodies and joints"), quasi-statically:
    a passive hinge passes every torque component except the one about its own axis, which
    only turns the module on the hinge.
      * Module-1 hangs on one hinge about x_b (= x_1, since R_1^b = R_x(φ1) keeps x). Its
        torque about y_b and z_b goes into the frame: in F_b, (I − e1 e1ᵀ) R_x(φ1) τ_1; the
        y_b part is the driving torque τ_d1 that turns the frame about the rod (the servo
        then carries it to the EE), the z_b part is the constrained-axis torque.
      * Module-2 hangs on the C-frame hinge about y_b and its own hinge about x_c: only the
        component about z_c (= x_c × y_c) is transmitted. In F_c: P R_x(φ2) τ_2 with the
        paper's P = diag(0, 0, 1); F_c → F_e is R_y(θ2) (the C-frame is pitched θ2 about y).
    In F_e: τ_1→e = R_y(θ1) diag(0,1,1) R_x(φ1) τ_1,  τ_2→e = R_y(θ2) P R_x(φ2) τ_2.
    """
    if len(module_torque_nm) != 2:
        raise ValueError(f"module_torque_nm: expected a pair of 3-vectors, got {len(module_torque_nm)} items")
    tau1 = _vec3(module_torque_nm[0], "module_torque_nm[0]")
    tau2 = _vec3(module_torque_nm[1], "module_torque_nm[1]")
    out = []
    for i, (tau, keep) in enumerate(((tau1, (0.0, 1.0, 1.0)), (tau2, (0.0, 0.0, 1.0)))):
        R_x = module_rotation_e(phi_rad[i], 0.0)          # R_y(0) R_x(φ) = R_x(φ)
        R_y = module_rotation_e(0.0, theta_rad[i])        # R_y(θ)
        out.append(R_y @ (np.array(keep) * (R_x @ tau)))
    return out[0], out[1]


def wrench_full(thrust_n: Sequence[float], phi_rad: Sequence[float], theta_rad: Sequence[float],
                arm_length_m: float, module_torque_nm: Sequence[Sequence[float]] = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
                ) -> tuple[np.ndarray, np.ndarray]:
    """Wrench at O_b in F_e including module body torques (paper eqs. fm, taub, fmtaum).

    Inputs as `wrench`, plus module_torque_nm = (τ_1 in F_1, τ_2 in F_2), N·m.
    Returns (f_e, tau_e), numpy 3-vectors in F_e (N, N·m):
        f^e = t_1 + t_2
        τ^e = L e2 × (t_2 − t_1) + R_y(θ1) diag(0,1,1) R_x(φ1) τ_1 + R_y(θ2) P R_x(φ2) τ_2
    (see `transmitted_module_torques_e` for why each term is what it is). With zero module
    torques this equals `wrench`. Note τy^e ≠ 0 here in general: module-1's pitch torque
    reaches the EE through the servo, which is why τy is not a control DoF of the allocator.
    """
    f_e, tau_e = wrench(thrust_n, phi_rad, theta_rad, arm_length_m)
    tau1_e, tau2_e = transmitted_module_torques_e(module_torque_nm, phi_rad, theta_rad)
    return f_e, tau_e + tau1_e + tau2_e


# ---- argument checks ---------------------------------------------------------------------

def _check_arm(arm_length_m: float) -> None:
    if not isinstance(arm_length_m, (int, float, np.floating, np.integer)) or not math.isfinite(arm_length_m) \
            or arm_length_m <= 0.0:
        raise ValueError(f"arm_length_m: must be a finite number > 0 m, got {arm_length_m!r}")


def _check_pairs(**pairs) -> None:
    for name, pair in pairs.items():
        try:
            n = len(pair)
        except TypeError:
            raise ValueError(f"{name}: expected a pair (module 1, module 2), got {pair!r}") from None
        if n != 2:
            raise ValueError(f"{name}: expected a pair (module 1, module 2), got {n} items")
        for i, v in enumerate(pair):
            try:
                ok = math.isfinite(v)
            except TypeError:
                ok = False
            if not ok:
                raise ValueError(f"{name}[{i}]: must be a finite number, got {v!r}")


def _vec3(v, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,):
        raise ValueError(f"{name}: expected a 3-vector, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: must be finite, got {a.tolist()}")
    return a
