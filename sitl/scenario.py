"""Scenario files for `famdq run` (CONTRACT.md "Scenario files"): one lock-step SITL run, key by key.

A scenario says what to fly (the `[mission]` table, the same schema as a mission file —
famdq_link.mission), for how long, which window the metrics cover, how the simulated vehicle
differs from the controller's model, which faults to inject, which fixture to mount, and the seed.

Keys (all SI; every table but `[mission]` optional, defaults shown in the dataclasses below):

    name = "circle"                  # free text, copied into metrics.json "scenario"
    seed = 0                         # seeds every random source (noise, loss, jitter, wind gusts)
    duration_s = 40.0                # hard stop of simulated time (the run ends earlier when landed)
    [window]                         # metrics window (after take-off settles, before landing)
    start_s = 10.0
    end_s = 30.0
    relative_to = "start"            # "start": simulated time; "mission": time since tracking began
    [mission]                        # what to fly: see famdq_link/mission.py (hover, circle, sines, waypoints, figure8)
    [plant]                          # the plant only — the controller keeps the nominal vehicle
    vehicle = ""                     # another vehicle TOML for the plant ("" = the bundled one)
    mass_scale = 1.0                 # every body's mass ×
    inertia_scale = 1.0              # every body's inertia ×
    thrust_scale = 1.0               # every rotor's max thrust ×
    servo_speed_scale = 1.0          # servo speed ×
    [links.module1] / [links.module2]   # each direction the same spec (uplink = central → module)
    latency_s = 0.010                # one-way latency
    jitter_s = 0.0                   # uniform extra delay in [0, jitter_s]
    loss = 0.0                       # probability a packet is lost
    outages = []                     # [[t_start_s, t_end_s], ...] windows where nothing gets through
    [mocap]
    rate_hz = 240.0, latency_s = 0.003, noise_pos_m = 0.0002, noise_rot_rad = 0.001
    dropouts = []                    # [[t0, t1], ...] no frames at all
    freeze = []                      # [[t0, t1], ...] frames keep coming with the pose frozen
    jump_at_s = -1.0, jump_m = [0, 0, 0]   # a step in the reported position from jump_at_s on (negative = never)
    [wind]
    velocity_w_mps = [0, 0, 0], gust_std_mps = 0.0
    [imu]
    noise = true                     # module attitude estimate = truth + IMU-grade noise and bias
    [fixture]
    kind = "none"                    # "none" | "torque_dock" | "screw"
    position_w_m = [0, 0, 0.5]       # where the EE tool tip is held (dock) / the screw hole's mouth (screw)
    yaw_deg = 0.0                    # heading of the dock's tool axis / of the vehicle on the screw, deg
    screw_length_m = 0.024           # screw: its length = the depth to drive (M8×24)
    [rates]
    controller_hz = 100.0, module_hz = 250.0, physics_hz = 1000.0
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from famdq_link.config import ConfigError, find_line, load_section, param, read_toml


@dataclass(frozen=True)
class Window:
    start_s: float = param("s", min=0.0)
    end_s: float = param("s", gt=0.0)
    relative_to: str = param(default="start", choices={"start", "mission"})

    def validate(self):
        if self.end_s <= self.start_s:
            raise ValueError("end_s", f"must be after start_s ({self.start_s} s)")


@dataclass(frozen=True)
class PlantSpec:
    vehicle: str = param(default="")
    mass_scale: float = param("", default=1.0, gt=0.2, max=5.0)
    inertia_scale: float = param("", default=1.0, gt=0.2, max=5.0)
    thrust_scale: float = param("", default=1.0, gt=0.2, max=5.0)
    servo_speed_scale: float = param("", default=1.0, gt=0.05, max=20.0)


@dataclass(frozen=True)
class LinkFaults:
    latency_s: float = param("s", default=0.010, min=0.0, max=2.0)
    jitter_s: float = param("s", default=0.0, min=0.0, max=1.0)
    loss: float = param("", default=0.0, min=0.0, max=1.0)
    outages: list[list[float]] = param("s", default=[])

    def validate(self):
        check_windows(self.outages, "outages")


@dataclass(frozen=True)
class Links:
    module1: LinkFaults = param(default=LinkFaults())
    module2: LinkFaults = param(default=LinkFaults())


@dataclass(frozen=True)
class MocapFaults:
    rate_hz: float = param("Hz", default=240.0, gt=1.0, max=2000.0)
    latency_s: float = param("s", default=0.003, min=0.0, max=1.0)
    noise_pos_m: float = param("m", default=0.0002, min=0.0, max=1.0)
    noise_rot_rad: float = param("rad", default=0.001, min=0.0, max=1.0)
    dropouts: list[list[float]] = param("s", default=[])
    freeze: list[list[float]] = param("s", default=[])
    jump_at_s: float = param("s", default=-1.0)
    jump_m: list[float] = param("m", default=[0.0, 0.0, 0.0], length=3)

    def validate(self):
        check_windows(self.dropouts, "dropouts")
        check_windows(self.freeze, "freeze")


@dataclass(frozen=True)
class Wind:
    velocity_w_mps: list[float] = param("m/s", default=[0.0, 0.0, 0.0], length=3, min=-30.0, max=30.0)
    gust_std_mps: float = param("m/s", default=0.0, min=0.0, max=20.0)


@dataclass(frozen=True)
class Imu:
    noise: bool = param(default=True)


@dataclass(frozen=True)
class Fixture:
    kind: str = param(default="none", choices={"none", "torque_dock", "screw"})
    position_w_m: list[float] = param("m", default=[0.0, 0.0, 0.5], length=3)
    yaw_deg: float = param("deg", default=0.0, min=-180.0, max=180.0)
    screw_length_m: float = param("m", default=0.024, gt=0.0, max=0.2)


@dataclass(frozen=True)
class Rates:
    controller_hz: float = param("Hz", default=100.0, min=10.0, max=1000.0)
    module_hz: float = param("Hz", default=250.0, min=50.0, max=1000.0)
    physics_hz: float = param("Hz", default=1000.0, min=200.0, max=10000.0)

    def validate(self):
        for name in ("controller_hz", "module_hz"):
            ratio = self.physics_hz / getattr(self, name)
            if abs(ratio - round(ratio)) > 1e-9:
                raise ValueError(name, f"physics_hz ({self.physics_hz}) must be a whole multiple of it")


@dataclass(frozen=True)
class Scenario:
    name: str = param()
    duration_s: float = param("s", gt=0.0, max=3600.0)
    window: Window = param()
    mission: dict = param(default={})          # parsed by famdq_link.mission (its own schema and errors)
    seed: int = param(default=0, min=0)
    plant: PlantSpec = param(default=PlantSpec())
    links: Links = param(default=Links())
    mocap: MocapFaults = param(default=MocapFaults())
    wind: Wind = param(default=Wind())
    imu: Imu = param(default=Imu())
    fixture: Fixture = param(default=Fixture())
    rates: Rates = param(default=Rates())
    path: str = field(default="<memory>", compare=False)

    def validate(self):
        if self.window.relative_to == "start" and self.window.end_s > self.duration_s:
            raise ValueError("window.end_s", f"must not pass duration_s ({self.duration_s} s)")


def check_windows(windows: list, key: str) -> None:
    for i, w in enumerate(windows):
        if len(w) != 2 or not w[1] > w[0] >= 0:
            raise ValueError(f"{key}[{i}]", f"expected [t_start_s, t_end_s] with 0 ≤ start < end, got {w}")


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file. Raises ConfigError naming file, line, key and reason."""
    p = Path(path)
    data = read_toml(p)
    return scenario_from_dict(data, p)


RESERVED_KEYS = ("path",)    # Scenario fields the loader fills in (where the file was read), never a file's key


def scenario_from_dict(data: dict[str, Any], path: str | Path | None = None) -> Scenario:
    import dataclasses
    known = sorted(f.name for f in dataclasses.fields(Scenario) if f.init and f.name not in RESERVED_KEYS)
    for k in data:                 # top-level keys here: the reserved ones are neither accepted nor offered
        if k not in known:
            raise ConfigError(path, k, f"unknown key (known: {', '.join(known)})", find_line(path, k))
    scenario = load_section(Scenario, data, path)
    return _with_path(scenario, str(path) if path is not None else "<memory>")


def _with_path(s: Scenario, path: str) -> Scenario:
    import dataclasses
    return dataclasses.replace(s, path=path)


def bundled_scenario(name: str) -> Path:
    """Path of a scenario shipped in sitl/scenarios/ (circle, attitude, torque, screw)."""
    return Path(__file__).parent / "scenarios" / f"{name}.toml"
