"""The central controller's configuration: `FlightConfig` from `data/flight.toml` (owned by H7b).

Everything `famdq fly` and the lock-step runner need besides the vehicle and the gains: where the
two modules are, the mocap source, signing, loop and stream rates, estimator thresholds, failsafe
thresholds, the geofence, take-off and landing, and the preflight parameter check. Loaded with
`famdq_link.config.load_section`, so a bad file raises `ConfigError(file, key, reason, line)` and
the CLI exits 2 before anything flies.

Relative paths in the file (`signing.key_file`, `module*.params_file`) are resolved against the
directory of the file that names them, so the bundled default works from any working directory.
Each key is documented beside it in `famdq_link/data/flight.toml`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from famdq_link.config import ConfigError, find_line, load_section, param, read_toml

DEFAULT_FLIGHT_FILE = Path(__file__).with_name("data") / "flight.toml"

MOCAP_KINDS = ("optitrack", "vicon", "qualisys", "vrpn", "mock", "mavlink-odometry", "memory")
AXES = ("optitrack", "vicon", "zup")


@dataclass(frozen=True)
class ModuleConfig:
    """One propulsion module's flight controller."""
    connection: str = param()                               # pymavlink connection string
    system_id: int = param("", min=1, max=255)              # its MAVLink system id (target_system)
    component_id: int = param("", default=1, min=0, max=255)
    params_file: str = param("", default="")                # QGC .params with the expected values ("" = no check)


@dataclass(frozen=True)
class MocapConfig:
    kind: str = param("", default="optitrack", choices=MOCAP_KINDS)
    address: str = param("", default="127.0.0.1")           # server IP (OptiTrack needs an IP literal) or connection
    port: int = param("", default=1510, min=0, max=65535)   # command port (NatNet) when the backend takes one
    axes: str = param("", default="optitrack", choices=AXES)
    frame_body: str = param("", default="frame")
    module1_body: str = param("", default="module1")
    module2_body: str = param("", default="module2")
    end_effector_body: str = param("", default="end_effector")
    ee_attitude: str = param("", default="body", choices=("body", "servo"))  # EE attitude from its body or frame+servo
    module_attitude: str = param("", default="telemetry", choices=("telemetry", "mocap"))


@dataclass(frozen=True)
class SigningConfig:
    key_file: str = param("", default="")                   # 64 hex digits; "" = signing off
    required: bool = param("", default=False)               # preflight fails unless both links sign


@dataclass(frozen=True)
class RatesConfig:
    controller_hz: float = param("Hz", default=200.0, min=20.0, max=1000.0)
    setpoint_hz: float = param("Hz", default=200.0, min=5.0, max=1000.0)   # > 2 Hz for PX4 offboard
    servo_hz: float = param("Hz", default=50.0, min=1.0, max=1000.0)
    odometry_hz: float = param("Hz", default=30.0, min=1.0, max=1000.0)

    def validate(self):
        for key in ("setpoint_hz", "servo_hz", "odometry_hz"):
            if getattr(self, key) > self.controller_hz:
                raise ValueError(key, f"must be ≤ rates.controller_hz ({self.controller_hz} Hz): streams are sent from the loop")


@dataclass(frozen=True)
class EstimatorConfig:
    position_noise_m: float = param("m", default=0.0005, gt=0.0)       # mocap position noise (1σ)
    accel_noise_density: float = param("m/s²/√Hz", default=2.0, gt=0.0)   # white-acceleration noise density (CV model)
    attitude_noise_rad: float = param("rad", default=0.001, gt=0.0)    # mocap attitude noise (1σ)
    angular_accel_noise_density: float = param("rad/s²/√Hz", default=10.0, gt=0.0)  # the same for the attitude filter
    stale_s: float = param("s", default=0.05, gt=0.0, max=5.0)         # no accepted frame for longer → stale
    max_predict_s: float = param("s", default=0.5, gt=0.0, max=5.0)    # prediction horizon cap
    jump_m: float = param("m", default=0.15, gt=0.0)                   # innovation beyond → jump (sample rejected)
    jump_rad: float = param("rad", default=0.5, gt=0.0, max=3.15)
    jump_reinit_count: int = param("", default=25, min=1)              # consistent jumped samples → re-initialise
    freeze_count: int = param("", default=5, min=2)                    # bit-identical frame poses in a row → frozen
    telemetry_stale_s: float = param("s", default=0.1, gt=0.0)         # module attitude telemetry older → use mocap / model


@dataclass(frozen=True)
class FailsafeConfig:
    mocap_hold_s: float = param("s", default=0.5, min=0.0, max=10.0)   # open-loop level hold before landing blind
    link_loss_s: float = param("s", default=0.5, gt=0.0, max=10.0)     # nothing heard (heartbeat, attitude) for longer → link lost
    saturation_s: float = param("s", default=1.0, gt=0.0)              # saturated allocation for longer → land
    nonfinite_s: float = param("s", default=0.1, gt=0.0)               # non-finite controller output for longer → land blind
    blind_descent_mps: float = param("m/s", default=0.5, gt=0.0, max=2.0)
    blind_accel_mps2: float = param("m/s²", default=1.0, gt=0.0, max=5.0)
    blind_margin_s: float = param("s", default=0.5, min=0.0)           # thrust fades to zero over this after the predicted touchdown
    descent_gain_per_s: float = param("1/s", default=2.0, gt=0.0)      # vertical-speed loop of the coordinated descent
    roll_bandwidth_rad_s: float = param("rad/s", default=6.0, gt=0.0, max=50.0)  # rod-roll PID of the remaining module
    landing_timeout_s: float = param("s", default=30.0, gt=0.0)        # longer: disarm on the floor, else blind landing
    lost_disarm_wait_s: float = param("s", default=30.0, min=0.0, max=3600.0)  # a lost module's disarm asked this much longer


@dataclass(frozen=True)
class GeofenceConfig:
    min_m: list[float] = param("m", default=[-3.0, -3.0, -0.5], length=3)
    max_m: list[float] = param("m", default=[3.0, 3.0, 3.0], length=3)

    def validate(self):
        for i, axis in enumerate("xyz"):
            if self.min_m[i] >= self.max_m[i]:
                raise ValueError("min_m", f"{axis}: min {self.min_m[i]} m must be < max {self.max_m[i]} m")


@dataclass(frozen=True)
class TakeoffConfig:
    altitude_m: float = param("m", default=1.0, gt=0.0, max=10.0)     # above the ground point at arming
    climb_mps: float = param("m/s", default=0.4, gt=0.0, max=3.0)     # peak climb rate
    transfer_speed_mps: float = param("m/s", default=0.5, gt=0.0, max=5.0)  # take-off point → mission start
    transfer_accel_mps2: float = param("m/s²", default=1.0, gt=0.0, max=10.0)  # … and its peak acceleration
    settle_s: float = param("s", default=1.0, min=0.0)                # hold at altitude before the transfer
    spool_s: float = param("s", default=0.5, min=0.0)                 # armed at idle before climbing
    liftoff_ramp_mps3: float = param("m/s³", default=3.0, min=0.0, max=20.0)   # vertical integrator rise until airborne
    liftoff_height_m: float = param("m", default=0.02, gt=0.0, max=0.5)  # estimate this far above the ground point = airborne
    liftoff_lag_m: float = param("m", default=0.01, min=0.0, max=0.5)   # ramp only while the climb is this far ahead


@dataclass(frozen=True)
class LandingConfig:
    descent_mps: float = param("m/s", default=0.3, gt=0.0, max=2.0)
    slow_height_m: float = param("m", default=0.25, min=0.0, max=5.0)  # the last this far above the ground point …
    final_descent_mps: float = param("m/s", default=0.15, gt=0.0, max=2.0)  # … at this speed (touch down slowly)
    touchdown_height_m: float = param("m", default=0.05, gt=0.0)      # above the ground point
    touchdown_speed_mps: float = param("m/s", default=0.1, gt=0.0)
    touchdown_hold_s: float = param("s", default=0.1, min=0.0)
    touchdown_ramp_s: float = param("s", default=0.4, min=0.0, max=5.0)  # then the thrust ramps to zero (0: at once)
    below_ground_m: float = param("m", default=0.15, min=0.0)         # reference ends this far below the ground

    def validate(self):
        if self.final_descent_mps > self.descent_mps:
            raise ValueError("final_descent_mps", f"must be ≤ landing.descent_mps ({self.descent_mps} m/s): it is the slow part")
        if self.final_descent_mps <= self.touchdown_speed_mps:
            raise ValueError("final_descent_mps", f"must be > landing.touchdown_speed_mps ({self.touchdown_speed_mps} m/s), "
                                                  "or the touchdown test fires while still descending")


@dataclass(frozen=True)
class PreflightConfig:
    params: list[str] = param("", default=["COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_DISARM_LAND", "MPC_LAND_SPEED",
                                           "MAV_SYS_ID", "THR_MDL_FAC"])
    param_tolerance: float = param("", default=1e-4, min=0.0)         # relative
    timeout_s: float = param("s", default=10.0, gt=0.0)               # whole preflight
    stream_before_offboard_s: float = param("s", default=0.5, min=0.5)  # PX4 needs a stream before the switch
    command_timeout_s: float = param("s", default=3.0, gt=0.0)        # offboard / arm / disarm answers
    max_tilt_deg: float = param("deg", default=20.0, gt=0.0, max=90.0)  # estimate sane: frame upright
    max_speed_mps: float = param("m/s", default=0.3, gt=0.0)          # estimate sane: at rest
    max_link_latency_s: float = param("s", default=0.04, gt=0.0)      # TIMESYNC round trip / 2 of each module link
    latency_wait_s: float = param("s", default=2.5, min=0.0)          # wait this long for a TIMESYNC answer


@dataclass(frozen=True)
class FlightConfig:
    module1: ModuleConfig = param()
    module2: ModuleConfig = param()
    mocap: MocapConfig = param(default=MocapConfig())
    signing: SigningConfig = param(default=SigningConfig())
    rates: RatesConfig = param(default=RatesConfig())
    estimator: EstimatorConfig = param(default=EstimatorConfig())
    failsafe: FailsafeConfig = param(default=FailsafeConfig())
    geofence: GeofenceConfig = param(default=GeofenceConfig())
    takeoff: TakeoffConfig = param(default=TakeoffConfig())
    landing: LandingConfig = param(default=LandingConfig())
    preflight: PreflightConfig = param(default=PreflightConfig())
    source_file: str = ""          # set by the loader; base for relative paths

    @property
    def modules(self) -> tuple[ModuleConfig, ModuleConfig]:
        return (self.module1, self.module2)

    def resolve(self, path_text: str) -> Path | None:
        """A path from the file, made absolute against the file's folder; None for ""."""
        if not path_text:
            return None
        p = Path(path_text).expanduser()
        if not p.is_absolute() and self.source_file:
            p = Path(self.source_file).parent / p
        return p

    def validate(self):
        if self.module1.system_id == self.module2.system_id:
            raise ValueError("module2.system_id", f"must differ from module1.system_id ({self.module1.system_id})")
        if self.module1.connection == self.module2.connection:
            raise ValueError("module2.connection", "must differ from module1.connection (one connection per module)")


def flight_config_from_dict(data: dict, path: str | Path | None = None, prefix: str = "") -> FlightConfig:
    """Validate a flight-config table (a whole file, or a table embedded in a scenario)."""
    data = dict(data)
    if "source_file" in data:
        key = f"{prefix}.source_file" if prefix else "source_file"
        raise ConfigError(path, key, "reserved key (set by the loader)", find_line(path, key))
    cfg = load_section(FlightConfig, data, path, prefix)
    cfg = replace(cfg, source_file=str(Path(path).resolve()) if path is not None else "")
    for i, m in enumerate(cfg.modules, start=1):
        pf = cfg.resolve(m.params_file)
        if pf is not None and not pf.is_file():
            key = (f"{prefix}." if prefix else "") + f"module{i}.params_file"
            raise ConfigError(path, key, f"no such file: {pf}", find_line(path, key))
    kf = cfg.resolve(cfg.signing.key_file)
    if kf is not None and not kf.is_file():
        key = (f"{prefix}." if prefix else "") + "signing.key_file"
        raise ConfigError(path, key, f"no such file: {kf}", find_line(path, key))
    if cfg.signing.required and kf is None:
        key = (f"{prefix}." if prefix else "") + "signing.required"
        raise ConfigError(path, key, "signing required but signing.key_file is empty", find_line(path, key))
    return cfg


def load_flight_config(path: str | Path | None = None) -> FlightConfig:
    """Load and validate a flight config (default: the bundled `data/flight.toml`). Raises ConfigError."""
    p = Path(path) if path is not None else DEFAULT_FLIGHT_FILE
    return flight_config_from_dict(read_toml(p), p)
