"""The parameters of the emulated PX4 module flight controller, declared once (STYLE.md).

Owner: H6 (module parameters). Each `ParamDef` has the real PX4 name, type, default, range,
unit and meaning (checked against PX4's parameter metadata: commander_params.yaml,
mc_att_control_params.yaml, mc_rate_control_params.yaml, ekf2 params_*.yaml, mavlink
module.yaml, control_allocator module.yaml), plus FAM-DQ's own `FDQ_*` parameters read by the
module attitude controller (paper §IV-B). `PARAMS` keeps a stable order: the index of a
parameter in the MAVLink parameter protocol is its position here.

Defaults are PX4's, except where a PX4 default would make the emulation meaningless
(MAV_SYS_ID is set per module by the file anyway). The per-module configuration FAM-DQ flies
with is `firmware_params/module{1,2}.params` (see its README); `module_values(sysid)` is the
table's defaults overlaid with that file — what the SITL module boots with.

Public API: `PARAMS`, `ParamDef`, `lookup(name)`, `validate_value(name, value)`,
`defaults()`, `module_values(sysid, params_file=None)`, `firmware_params_path(sysid)`,
and (re-exported from famdq_link.params_file) `encode_param_value`, `decode_param_value`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from famdq_link.config import ConfigError
from famdq_link.params_file import (  # noqa: F401  (re-exported: one encoding for SITL and tool)
    decode_param_value, encode_param_value, read_params_file, to_float32, values_equal,
)

INT32, REAL32 = "INT32", "REAL32"
INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1
FIRMWARE_PARAMS_DIR = Path(__file__).resolve().parent.parent / "firmware_params"


@dataclass(frozen=True)
class ParamDef:
    """One declared parameter. `values` (enum) restricts an INT32 to the listed codes;
    `bitmask` marks an INT32 whose bits are flags (range then bounds the whole word)."""

    name: str
    type: str
    default: int | float
    min: float | None
    max: float | None
    unit: str
    description: str
    values: dict[int, str] | None = field(default=None)
    bitmask: dict[int, str] | None = field(default=None)
    reboot_required: bool = False


def _e(name: str, default: int, description: str, values: dict[int, str], **kw) -> ParamDef:
    """An enum INT32: range from its codes, and only its codes accepted."""
    return ParamDef(name, INT32, default, min(values), max(values), "", description, values=values, **kw)


OUTPUT_FUNCTIONS = {0: "Disabled", 1: "Constant Min", 2: "Constant Max", **{100 + i: f"Motor {i}" for i in range(1, 13)},
          **{200 + i: f"Servo {i}" for i in range(1, 9)}, **{300 + i: f"Offboard Actuator Set {i}" for i in range(1, 7)}}
_OBL_ACTIONS = {0: "Position mode", 1: "Altitude mode", 2: "Stabilized", 3: "Return mode", 4: "Land mode",
                5: "Hold mode", 6: "Terminate", 7: "Disarm"}
_BAUDS = [0, 50, 75, 110, 134, 150, 200, 300, 600, 1200, 1800, 2400, 4800, 9600, 19200, 38400, 57600, 115200,
          230400, 460800, 500000, 921600, 1000000, 1500000, 2000000, 3000000]

_DEFS: list[ParamDef] = [
    # ---- system and MAVLink identity ---------------------------------------------------
    ParamDef("MAV_SYS_ID", INT32, 1, 1, 250, "", "MAVLink system id (module-i is i)", reboot_required=True),
    ParamDef("MAV_COMP_ID", INT32, 1, 1, 250, "", "MAVLink component id of the autopilot", reboot_required=True),
    ParamDef("MAV_TYPE", INT32, 0, 0, 23, "", "MAVLink airframe type (MAV_TYPE); 2 = quadrotor. PX4 ignores the "
             "thrust of attitude setpoints when the type is generic (0)",
             values={0: "Generic", 1: "Fixed wing", 2: "Quadrotor", 3: "Coaxial", 4: "Helicopter", 7: "Airship",
                     8: "Free balloon", 10: "Ground rover", 11: "Surface vessel", 12: "Submarine", 13: "Hexarotor",
                     14: "Octorotor", 15: "Tricopter", 19: "VTOL tailsitter duo", 20: "VTOL tailsitter quad",
                     21: "VTOL tiltrotor", 22: "VTOL standard", 23: "VTOL tailsitter"}),
    ParamDef("SYS_AUTOSTART", INT32, 0, 0, 9999999, "", "Airframe configuration (4001 = generic quadcopter X)",
             reboot_required=True),
    ParamDef("MAV_PROTO_VER", INT32, 2, 1, 2, "", "MAVLink protocol version", values={1: "v1 → v2", 2: "Version 2"}),
    # ---- commander: arming, failsafes, RC-less ------------------------------------------
    ParamDef("COM_OF_LOSS_T", REAL32, 1.0, 0.0, 60.0, "s",
             "Offboard loss timeout: without a setpoint for this long, run COM_OBL_RC_ACT"),
    _e("COM_OBL_RC_ACT", 0, "Offboard loss failsafe action", _OBL_ACTIONS),
    _e("COM_RC_IN_MODE", 3, "Manual control input source (4 = no manual control)",
             {0: "RC only", 1: "MAVLink only", 2: "RC or MAVLink with fallback", 3: "RC or MAVLink keep first",
                      4: "Disable manual control", 5: "Prio RC>MAVL1>MAVL2", 6: "Prio MAVL1>MAVL2>RC",
                      7: "Prio RC>MAVL2>MAVL1", 8: "Prio MAVL2>MAVL1>RC"}),
    ParamDef("COM_RCL_EXCEPT", INT32, 0, 0, 31, "", "Manual control loss exceptions (bit 2 = Offboard)",
             bitmask={0: "Mission", 1: "Auto modes", 2: "Offboard", 3: "External mode", 4: "Altitude cruise"}),
    ParamDef("COM_RC_LOSS_T", REAL32, 0.5, 0.0, 35.0, "s", "Manual control loss timeout"),
    _e("NAV_RCL_ACT", 2, "Manual control loss failsafe action",
             {1: "Hold mode", 2: "Return mode", 3: "Land mode", 5: "Terminate", 6: "Disarm"}),
    _e("NAV_DLL_ACT", 0, "GCS connection loss failsafe action",
             {0: "Disabled", 1: "Hold mode", 2: "Return mode", 3: "Land mode", 5: "Terminate", 6: "Disarm"}),
    _e("COM_ARM_WO_GPS", 1, "Arming without GNSS",
             {0: "Deny arming", 1: "Allow arming (with warning)", 2: "Allow arming (no warning)"}),
    ParamDef("COM_DISARM_LAND", REAL32, 2.0, -1.0, 20.0, "s",
             "Auto-disarm after landing detected (≤ 0 disables)"),
    ParamDef("COM_DISARM_PRFLT", REAL32, 10.0, -1.0, 60.0, "s", "Auto-disarm if no take-off after arming (< 0 disables)"),
    # ---- the land detector (land_detector, sitl/fc_land_detector.py) --------------------------
    ParamDef("LNDMC_TRIG_TIME", REAL32, 1.0, 0.1, 10.0, "s", "Multicopter land detection trigger time (all three stages)"),
    ParamDef("LNDMC_Z_VEL_MAX", REAL32, 0.25, 0.0, None, "m/s", "Multicopter vertical velocity threshold"),
    ParamDef("LNDMC_XY_VEL_MAX", REAL32, 1.5, 0.0, None, "m/s", "Multicopter max horizontal velocity"),
    ParamDef("LNDMC_ROT_MAX", REAL32, 20.0, 0.0, None, "deg/s", "Multicopter max rotational speed"),
    ParamDef("MPC_THR_MIN", REAL32, 0.12, 0.05, 1.0, "norm", "Minimum collective thrust in climb rate controlled modes"),
    ParamDef("MPC_MANTHR_MIN", REAL32, 0.08, 0.0, 1.0, "norm", "Minimum collective thrust in manual and attitude modes"),
    ParamDef("MPC_THR_HOVER", REAL32, 0.5, 0.1, 0.8, "norm", "Vehicle thrust if altitude is held"),
    _e("MPC_USE_HTE", 1, "Hover thrust source selector", {0: "use MPC_THR_HOVER", 1: "use hover thrust estimate"}),
    # ---- Land (mc_pos_control's vertical-velocity loop, sitl/fc_land.py) ---------------------
    ParamDef("MPC_LAND_SPEED", REAL32, 0.7, 0.6, None, "m/s", "Landing descend rate"),
    ParamDef("MPC_Z_VEL_P_ACC", REAL32, 4.0, 2.0, 15.0, "", "Proportional gain for vertical velocity error"),
    ParamDef("MPC_Z_VEL_I_ACC", REAL32, 2.0, 0.2, 3.0, "", "Integral gain for vertical velocity error"),
    # ---- Land, horizontally: the engage point held on the local position (sitl/fc_land_hold.py) ----------
    ParamDef("MPC_XY_P", REAL32, 0.95, 0.0, 2.0, "", "Proportional gain for horizontal position error"),
    ParamDef("MPC_XY_VEL_P_ACC", REAL32, 1.8, 1.2, 5.0, "", "Proportional gain for horizontal velocity error"),
    ParamDef("MPC_XY_VEL_I_ACC", REAL32, 0.4, 0.0, 60.0, "", "Integral gain for horizontal velocity error"),
    ParamDef("MPC_XY_VEL_D_ACC", REAL32, 0.2, 0.1, 2.0, "", "Differential gain for horizontal velocity error"),
    ParamDef("MPC_XY_VEL_MAX", REAL32, 12.0, 0.0, 20.0, "m/s", "Maximum horizontal velocity"),
    ParamDef("MPC_VELD_LP", REAL32, 5.0, 0.0, 10.0, "Hz", "Low pass filter cut frequency for numerical velocity derivative"),
    ParamDef("MPC_TILTMAX_LND", REAL32, 12.0, 0.0, 180.0, "deg", "Maximum tilt during inertial landing"),
    # ---- attitude control (mc_att_control) -------------------------------------------------
    ParamDef("MC_ROLL_P", REAL32, 4.0, 0.0, 12.0, "1/s", "Roll P gain: rate setpoint (rad/s) per rad of error"),
    ParamDef("MC_PITCH_P", REAL32, 4.0, 0.0, 12.0, "1/s", "Pitch P gain"),
    ParamDef("MC_YAW_P", REAL32, 2.8, 0.0, 5.0, "1/s", "Yaw P gain"),
    ParamDef("MC_YAW_WEIGHT", REAL32, 0.4, 0.0, 1.0, "", "Yaw weight in the attitude error (0 = ignore yaw)"),
    ParamDef("MC_ROLLRATE_MAX", REAL32, 220.0, 0.0, 1800.0, "deg/s", "Max roll rate"),
    ParamDef("MC_PITCHRATE_MAX", REAL32, 220.0, 0.0, 1800.0, "deg/s", "Max pitch rate"),
    ParamDef("MC_YAWRATE_MAX", REAL32, 200.0, 0.0, 1800.0, "deg/s", "Max yaw rate"),
    # ---- rate control (mc_rate_control); output is normalised torque per rad/s -----------
    ParamDef("MC_ROLLRATE_P", REAL32, 0.15, 0.01, 0.5, "", "Roll rate P gain"),
    ParamDef("MC_ROLLRATE_I", REAL32, 0.2, 0.0, None, "", "Roll rate I gain"),
    ParamDef("MC_ROLLRATE_D", REAL32, 0.003, 0.0, 0.01, "", "Roll rate D gain"),
    ParamDef("MC_ROLLRATE_K", REAL32, 1.0, 0.01, 5.0, "", "Roll rate controller global gain"),
    ParamDef("MC_PITCHRATE_P", REAL32, 0.15, 0.01, 0.6, "", "Pitch rate P gain"),
    ParamDef("MC_PITCHRATE_I", REAL32, 0.2, 0.0, None, "", "Pitch rate I gain"),
    ParamDef("MC_PITCHRATE_D", REAL32, 0.003, 0.0, None, "", "Pitch rate D gain"),
    ParamDef("MC_PITCHRATE_K", REAL32, 1.0, 0.01, 5.0, "", "Pitch rate controller global gain"),
    ParamDef("MC_YAWRATE_P", REAL32, 0.2, 0.0, 0.6, "", "Yaw rate P gain"),
    ParamDef("MC_YAWRATE_I", REAL32, 0.1, 0.0, None, "", "Yaw rate I gain"),
    ParamDef("MC_YAWRATE_D", REAL32, 0.0, 0.0, None, "", "Yaw rate D gain"),
    ParamDef("MC_YAWRATE_K", REAL32, 1.0, 0.01, 5.0, "", "Yaw rate controller global gain"),
    # ---- thrust model and control allocation -------------------------------------------
    ParamDef("THR_MDL_FAC", REAL32, 0.0, 0.0, 1.0, "",
             "Thrust model factor: thrust ∝ fac·u² + (1 − fac)·u, u the normalised command"),
    _e("MC_AIRMODE", 0, "Multicopter air-mode: the mixer may raise the total thrust to keep attitude control",
       {0: "Disabled", 1: "Roll/Pitch", 2: "Roll/Pitch/Yaw"}),
    _e("CA_AIRFRAME", 0, "Control allocation airframe", {0: "Multirotor"}),
    ParamDef("CA_ROTOR_COUNT", INT32, 0, 0, 8, "", "Total number of rotors"),
    *[ParamDef(f"CA_ROTOR{i}_{axis}", REAL32, 0.0, -100.0, 100.0, "m",
               f"Position of rotor {i} along the {axis[1]} body axis (FRD)")
      for i in range(4) for axis in ("PX", "PY")],
    *[ParamDef(f"CA_ROTOR{i}_KM", REAL32, 0.05, -1.0, 1.0, "m",
               f"Moment coefficient of rotor {i}: torque = KM·thrust; > 0 for CCW rotation")
      for i in range(4)],
    # ---- outputs: motors on MAIN, the end-effector servo on AUX -------------------------
    # output functions: PX4 has more codes than the emulation knows (landing gear 400, gimbal 420, ...),
    # so only the range is declared; OUTPUT_FUNCTIONS names the ones FAM-DQ uses
    *[ParamDef(f"PWM_MAIN_FUNC{i}", INT32, 0, 0, 2099, "", f"Output function of MAIN {i} (101–112 = motor 1–12)")
      for i in range(1, 5)],
    ParamDef("PWM_AUX_FUNC1", INT32, 0, 0, 2099, "",
             "Output function of AUX 1 (EE servo: 301 = Offboard Actuator Set 1)"),
    ParamDef("PWM_AUX_MIN1", INT32, 1000, 800, 1400, "us", "AUX 1 PWM at actuator −1"),
    ParamDef("PWM_AUX_MAX1", INT32, 2000, 1600, 2200, "us", "AUX 1 PWM at actuator +1"),
    ParamDef("PWM_AUX_DIS1", INT32, 1500, 0, 2200, "us", "AUX 1 PWM when disarmed (servo centre)"),
    # ---- estimator: motion capture as external vision ----------------------------------
    ParamDef("EKF2_EV_CTRL", INT32, 0, 0, 15, "", "External vision aiding bits",
             bitmask={0: "Horizontal position", 1: "Vertical position", 2: "3D velocity", 3: "Yaw"}),
    ParamDef("EKF2_NOAID_TOUT", INT32, 5000000, 500000, 10000000, "us",
             "Maximum inertial dead-reckoning time: longer without aiding, the local position is invalid"),
    ParamDef("EKF2_EV_DELAY", REAL32, 0.0, 0.0, 300.0, "ms", "Vision delay relative to IMU measurements",
             reboot_required=True),
    _e("EKF2_HGT_REF", 1, "Height reference sensor",
             {0: "Barometric", 1: "GNSS", 2: "Range sensor", 3: "Vision"}),
    ParamDef("EKF2_GPS_CTRL", INT32, 7, 0, 15, "", "GNSS aiding bits (0 = no GNSS fusion)",
             bitmask={0: "Lon/lat", 1: "Altitude", 2: "3D velocity", 3: "Dual antenna heading"}),
    _e("EKF2_MAG_TYPE", 0, "Magnetometer fusion type",
             {0: "Automatic", 1: "Magnetic heading", 2: "3-axis", 5: "None", 6: "Init"}),
    # ---- telemetry radio -----------------------------------------------------------------
    ParamDef("MAV_0_CONFIG", INT32, 101, 0, 1000, "", "Serial port of MAVLink instance 0 (101 = TELEM 1)",
             reboot_required=True),
    _e("MAV_0_MODE", 0, "MAVLink mode of instance 0 (stream set)",
             {0: "Normal", 1: "Custom", 2: "Onboard", 3: "OSD", 4: "Magic", 5: "Config", 7: "Minimal",
                      8: "External Vision", 10: "Gimbal", 11: "Onboard Low Bandwidth", 12: "uAvionix",
                      13: "Low Bandwidth"}, reboot_required=True),
    ParamDef("MAV_0_RATE", INT32, 1200, 0, 10_000_000, "B/s", "Max MAVLink send rate of instance 0 (0 = baud/20)",
             reboot_required=True),
    _e("SER_TEL1_BAUD", 57600, "TELEM 1 baud rate",
             {b: str(b) for b in _BAUDS}, reboot_required=True),
    # ---- battery -----------------------------------------------------------------------
    ParamDef("BAT1_N_CELLS", INT32, 0, 0, 16, "", "Number of battery cells in series (0 = unknown)"),
    # ---- FAM-DQ module attitude controller (paper §IV-B, Lee et al. 2010) ---------------
    ParamDef("FDQ_ATT_KR", REAL32, 0.06, 0.0, 1.0, "N·m/rad",
             "k_R: attitude-error gain of the module's geometric controller (τ = P(k_R e_R + k_ω e_ω + ω×Jω))"),
    ParamDef("FDQ_ATT_KW", REAL32, 0.006, 0.0, 0.1, "N·m·s/rad", "k_ω: angular-rate-error gain of the same"),
    ParamDef("FDQ_FF_TMO", REAL32, 0.2, 0.01, 5.0, "s",
             "Feed-forward (FAMDQ_MODULE_FF) timeout: older than this, project out the module's own body z"),
]

PARAMS: dict[str, ParamDef] = {d.name: d for d in _DEFS}
assert len(PARAMS) == len(_DEFS), "duplicate parameter name in the table"


def lookup(name: str) -> ParamDef:
    """The declaration of `name`; KeyError (with close names) if the module has no such parameter."""
    try:
        return PARAMS[name]
    except KeyError:
        close = [n for n in PARAMS if n.split("_")[0] == name.split("_")[0]][:6]
        raise KeyError(f"no parameter {name!r} on the module" + (f" (similar: {', '.join(close)})" if close else "")) from None


def index_of(name: str) -> int:
    """Protocol index (param_index) of `name`."""
    return list(PARAMS).index(lookup(name).name)


def validate_value(name: str, value: int | float) -> int | float:
    """Check `value` for parameter `name`; returns it normalised (int, or float32-rounded float).

    Raises ValueError with the reason: unknown name, wrong type (an INT32 given a fraction),
    not finite, outside [min, max], not one of the enum values.
    """
    try:
        d = lookup(name)
    except KeyError as exc:
        raise ValueError(exc.args[0]) from None
    if isinstance(value, bool):
        value = int(value)
    if d.type == INT32:
        if isinstance(value, float):
            if not math.isfinite(value) or value != int(value):
                raise ValueError(f"{name} is INT32; {value!r} is not an integer")
            value = int(value)
        if not isinstance(value, int):
            raise ValueError(f"{name} is INT32; got {value!r}")
        if not INT32_MIN <= value <= INT32_MAX:
            raise ValueError(f"{name}: {value} does not fit INT32")
    else:
        if not isinstance(value, (int, float)) or not math.isfinite(float(value)):
            raise ValueError(f"{name} is REAL32; got {value!r} (must be a finite number)")
        value = to_float32(float(value))
    unit = f" {d.unit}" if d.unit else ""
    lo = d.min if d.min is None or d.type == INT32 else to_float32(d.min)
    hi = d.max if d.max is None or d.type == INT32 else to_float32(d.max)
    if lo is not None and value < lo:
        raise ValueError(f"{name}: {value}{unit} is below the minimum {d.min}{unit}")
    if hi is not None and value > hi:
        raise ValueError(f"{name}: {value}{unit} is above the maximum {d.max}{unit}")
    if d.values is not None and value not in d.values:
        raise ValueError(f"{name}: {value} is not one of " + ", ".join(f"{k} ({v})" for k, v in d.values.items()))
    return value


def defaults() -> dict[str, int | float]:
    """Every parameter at its declared default, in protocol order."""
    return {n: (d.default if d.type == INT32 else to_float32(float(d.default))) for n, d in PARAMS.items()}


def firmware_params_path(sysid: int) -> Path:
    """`firmware_params/module<sysid>.params` of this checkout."""
    return FIRMWARE_PARAMS_DIR / f"module{sysid}.params"


def module_values(sysid: int, params_file: str | Path | None = None) -> dict[str, int | float]:
    """The values module `sysid` boots with: defaults overlaid with its parameter file.

    `params_file` defaults to `firmware_params/module<sysid>.params`. Every line must name a
    declared parameter of the right type, in range, for this sysid — else ConfigError naming
    the line. MAV_SYS_ID is `sysid` (a file saying otherwise is refused).
    """
    path = Path(params_file) if params_file is not None else firmware_params_path(sysid)
    values = defaults()
    for e in read_params_file(path).entries:
        if e.sysid is not None and e.sysid != sysid:
            raise ConfigError(path, e.name, f"line is for system {e.sysid}, this module is system {sysid}", e.line)
        if e.name not in PARAMS:
            raise ConfigError(path, e.name, "the module has no such parameter", e.line)
        d = PARAMS[e.name]
        if e.type is not None and e.type != d.type:
            raise ConfigError(path, e.name, f"type {e.type} in the file, the module declares {d.type}", e.line)
        try:
            values[e.name] = validate_value(e.name, e.value)
        except ValueError as exc:
            raise ConfigError(path, e.name, str(exc), e.line) from None
        if e.name == "MAV_SYS_ID" and e.value != sysid:
            raise ConfigError(path, e.name, f"MAV_SYS_ID {e.value} in the file of module {sysid}", e.line)
    values["MAV_SYS_ID"] = sysid
    return values
