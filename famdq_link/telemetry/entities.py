"""Entity paths of a FAM-DQ Rerun recording — the one list the sink, the blueprint, replay and tests share (H8).

CONTRACT.md "What a Rerun recording holds", made concrete:

  /world/frame, /world/module1, /world/module2, /world/end_effector   Transform3D per tick (body → world)
  /world/reference                                                    Transform3D: the reference EE pose
  /world/thrust/module1, /world/thrust/module2                        Arrows3D from the module, world frame,
                                                                      THRUST_ARROW_M_PER_N m per N
  /plots/position_error_m        Scalars ×3  x, y, z (estimate − reference, world, m)
  /plots/attitude_error_deg      Scalars ×3  rotation vector of R_refᵀ R_we (F_e), deg
  /plots/thrust_n                Scalars ×2  module-1, module-2 commanded thrust, N
  /plots/joint_angles_deg        Scalars ×4  φ1, θ1, φ2, θ2, deg
  /plots/servo_angle_deg         Scalars ×1  commanded servo angle, deg
  /plots/ff_torque_nm           Scalars ×1  module-1's driving-torque feed-forward τ_d1, N·m
  /plots/link/latency_ms         Scalars ×2  per-module latency (TIMESYNC RTT / 2), ms
  /plots/link/loss               Scalars ×2  per-module loss fraction from sequence gaps
  /events                        TextLog     supervisor events "[kind] text" (INFO / WARN / ERROR)
  /phase                         TextLog     the supervisor phase, one row per change

Plots are displayed in ms and degrees (readable); the TelemetryFrame itself stays in s and rad.
Timeline: one, "sim_time" (lock-step) or "flight_time" (real time), a duration in seconds.
"""

BODIES = ("frame", "module1", "module2", "end_effector")
BODY_PATHS = tuple(f"/world/{b}" for b in BODIES)
REFERENCE = "/world/reference"
THRUST_ARROWS = ("/world/thrust/module1", "/world/thrust/module2")

POSITION_ERROR = "/plots/position_error_m"
ATTITUDE_ERROR = "/plots/attitude_error_deg"
THRUST = "/plots/thrust_n"
JOINT_ANGLES = "/plots/joint_angles_deg"
SERVO_ANGLE = "/plots/servo_angle_deg"
FF_TORQUE = "/plots/ff_torque_nm"
LINK = "/plots/link"
LATENCY = "/plots/link/latency_ms"
LOSS = "/plots/link/loss"
EVENTS = "/events"
PHASE = "/phase"

SERIES_NAMES = {
    POSITION_ERROR: ["x", "y", "z"],
    ATTITUDE_ERROR: ["roll (x_e)", "pitch (y_e)", "yaw (z_e)"],
    THRUST: ["module1", "module2"],
    JOINT_ANGLES: ["phi1", "theta1", "phi2", "theta2"],
    SERVO_ANGLE: ["servo"],
    FF_TORQUE: ["tau_d1"],
    LATENCY: ["module1", "module2"],
    LOSS: ["module1", "module2"],
}

# Every per-tick entity (one row per logged frame with finite data) — what tests count.
PER_TICK = (*BODY_PATHS, REFERENCE, *THRUST_ARROWS, *SERIES_NAMES)

TIMELINES = ("sim_time", "flight_time")
LEVELS = {"info": "INFO", "warning": "WARN", "warn": "WARN", "error": "ERROR", "debug": "DEBUG"}
