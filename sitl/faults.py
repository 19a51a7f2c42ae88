"""Fault injectors for the lock-step SITL (famdq_sitl.lockstep): wire garbage, one-way outages,
controller-output corruption, an in-flight loss of rotor thrust, and a truth recorder (H10).

Each injector attaches to a `LockstepSim` and acts at simulated times (the sim's SimClock), so a
run with faults is as repeatable as one without (same scenario + seed → same run).

  tap = EndpointTap(sim, module=0, toward="central")  # the FC-side endpoint of module-1's link
  tap.schedule(t_s, data)                            # those bytes enter the wire at t_s (link latency applies)
  tap.drop_window(t0_s, t1_s)                        # nothing written on this side gets through (one way)
  NonFiniteOutput(sim, t0_s, t1_s)                   # the GlobalController's output has NaN thrusts
  ThrustDrop(sim, t_s, scale)                        # every rotor's max thrust × scale from t_s (plant only)
  TruthLog(sim)                                      # per controller tick: z, tilt, armed, phase (for asserts)

Wire faults go through the real MemoryLink endpoints: what the central controller's ModuleLink (or
the emulated FC) parses is exactly the byte stream a radio or UDP port would hand it. Frame builders
(`frames_for`, `random_bytes`, `truncated`, `bit_flipped`) encode real MAVLink 2 frames with the
project dialect from a chosen system id.
"""

from __future__ import annotations

import math
import os
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

os.environ["MAVLINK20"] = "1"  # before pymavlink (FACTS.md)
from famdq_link.mavlink import famdq as dialect  # noqa: E402


# ---- frame builders ------------------------------------------------------------------------------
class _Sink:
    def write(self, data):
        return len(data)


def encoder(src_system: int, src_component: int = 1):
    """A MAVLink 2 encoder of the project dialect that sends as (src_system, src_component)."""
    mav = dialect.MAVLink(_Sink(), srcSystem=src_system, srcComponent=src_component)
    mav.robust_parsing = True
    return mav


def pack(mav, msg) -> bytes:
    """The wire bytes of one message (advances the encoder's sequence number)."""
    return bytes(msg.pack(mav))


def random_bytes(rng: np.random.Generator, n: int) -> bytes:
    """n uniformly random bytes (may contain MAVLink start markers)."""
    return rng.integers(0, 256, size=n, dtype=np.uint8).tobytes()


def truncated(frame: bytes, rng: np.random.Generator) -> bytes:
    """The frame cut after a random number of bytes (at least the start marker, never whole)."""
    return frame[: int(rng.integers(1, len(frame)))]


def bit_flipped(frame: bytes, rng: np.random.Generator) -> bytes:
    """The frame with one random bit flipped past the start marker (its CRC no longer matches)."""
    b = bytearray(frame)
    k = int(rng.integers(1, len(b)))
    b[k] ^= 1 << int(rng.integers(0, 8))
    return bytes(b)


def heartbeat_armed_offboard(mav) -> bytes:
    """A PX4 quadrotor HEARTBEAT claiming armed, OFFBOARD."""
    m = dialect
    return pack(mav, m.MAVLink_heartbeat_message(
        m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4,
        m.MAV_MODE_FLAG_SAFETY_ARMED | m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6 << 16, m.MAV_STATE_ACTIVE, 3))


def heartbeat_disarmed_land(mav) -> bytes:
    """A PX4 quadrotor HEARTBEAT claiming disarmed in AUTO.LAND (would trip offboard_lost if believed)."""
    m = dialect
    return pack(mav, m.MAVLink_heartbeat_message(
        m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        (4 << 16) | (6 << 24), m.MAV_STATE_STANDBY, 3))


def attitude_quaternion(mav, q=(0.0, 1.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0), time_boot_ms: int = 0) -> bytes:
    """ATTITUDE_QUATERNION (NED←FRD). The default q is a module upside down: believed, it would be a lie."""
    return pack(mav, dialect.MAVLink_attitude_quaternion_message(
        time_boot_ms, float(q[0]), float(q[1]), float(q[2]), float(q[3]),
        float(rates[0]), float(rates[1]), float(rates[2]), [0.0, 0.0, 0.0, 0.0]))


def nan_attitude_quaternion(mav, time_boot_ms: int = 0) -> bytes:
    """ATTITUDE_QUATERNION with every field NaN."""
    nan = math.nan
    return attitude_quaternion(mav, (nan, nan, nan, nan), (nan, nan, nan), time_boot_ms)


def set_attitude_target(mav, target_system: int, q=(1.0, 0.0, 0.0, 0.0), thrust: float = 0.0) -> bytes:
    """SET_ATTITUDE_TARGET (NED←FRD, body rates ignored) to target_system, component 1."""
    return pack(mav, dialect.MAVLink_set_attitude_target_message(
        0, target_system, 1, 0b00000111, [float(v) for v in q], 0.0, 0.0, 0.0, float(thrust)))


def command_disarm(mav, target_system: int) -> bytes:
    """COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM (param1 = 0, forced) to target_system."""
    return pack(mav, dialect.MAVLink_command_long_message(
        target_system, 1, dialect.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0.0, 21196.0, 0, 0, 0, 0, 0))


# ---- wire taps -------------------------------------------------------------------------------------
class EndpointTap:
    """A tap on one side of a module's MemoryLink in a LockstepSim.

    module: 0 = module-1, 1 = module-2. toward: "central" taps the FC's endpoint (bytes written there
    go to the central controller's ModuleLink); "fc" taps the central endpoint (bytes go to the FC).
    It records the last `keep` packets the real sender wrote (`recent`, for corrupted copies of real
    frames), injects scheduled packets when the sim's time reaches them (checked on every module tick
    and on every write), and can drop everything the real sender writes in windows (a one-way outage;
    injected packets still pass). `injected` counts packets and bytes put on the wire.
    """

    def __init__(self, sim, module: int, toward: str = "central", keep: int = 64):
        if toward not in ("central", "fc"):
            raise ValueError(f"toward must be 'central' or 'fc', got {toward!r}")
        central_end = sim.module_links[module].conn.transport
        self.endpoint = central_end.peer if toward == "central" else central_end
        self.clock = sim.clock
        self.recent: deque[bytes] = deque(maxlen=keep)
        self.dropped = 0
        self.injected = {"packets": 0, "bytes": 0}
        self._queue: list[tuple[float, bytes]] = []
        self._windows: list[tuple[float, float]] = []
        self._write = self.endpoint.write
        self.endpoint.write = self._tapped_write
        sim.hooks.on_module_tick.append(lambda s: self.flush())

    def schedule(self, t_s: float, data) -> None:
        """Put `data` on the wire at t_s: bytes, or a callable(tap) -> bytes called then (e.g. a corrupted
        copy of `tap.recent[-1]`, the newest real frame)."""
        self._queue.append((float(t_s), data if callable(data) else bytes(data)))
        self._queue.sort(key=lambda e: e[0])

    def drop_window(self, t0_s: float, t1_s: float) -> None:
        self._windows.append((float(t0_s), float(t1_s)))

    def dropping(self, t_s: float) -> bool:
        return any(t0 <= t_s < t1 for t0, t1 in self._windows)

    def flush(self) -> None:
        now = self.clock.now_s()
        while self._queue and self._queue[0][0] <= now:
            _, data = self._queue.pop(0)
            data = bytes(data(self)) if callable(data) else data
            if not data:
                continue
            self._write(data)
            self.injected["packets"] += 1
            self.injected["bytes"] += len(data)

    def _tapped_write(self, data: bytes) -> int:
        self.flush()
        data = bytes(data)
        if self.dropping(self.clock.now_s()):
            self.dropped += 1
            return len(data)
        self.recent.append(data)
        return self._write(data)

    def detach(self) -> None:
        self.endpoint.write = self._write


# ---- controller and plant faults -------------------------------------------------------------------
class NonFiniteOutput:
    """From t0_s to t1_s the GlobalController's output has NaN module thrusts (a numerical fault
    inside the controller). Wraps the instance's `update`; `corrupted` counts the outputs spoiled."""

    def __init__(self, sim, t0_s: float, t1_s: float):
        self.clock, self.t0_s, self.t1_s = sim.clock, float(t0_s), float(t1_s)
        self.corrupted = 0
        ctrl = sim.controller.controller
        self._update = ctrl.update
        ctrl.update = self._corrupting_update

    def _corrupting_update(self, state, ref, dt_s):
        cmd = self._update(state, ref, dt_s)
        if self.t0_s <= self.clock.now_s() < self.t1_s and cmd is not None:
            self.corrupted += 1
            cmd = replace(cmd, modules=tuple(replace(sp, thrust_n=math.nan, thrust_norm=math.nan)
                                             for sp in cmd.modules))
        return cmd


class ThrustDrop:
    """From t_s on the rotors of the plant make at most `scale` × their max thrust (a sagging battery,
    damaged props), reached linearly over ramp_s (0 = a step); module None = both modules, 0 / 1 = only
    module-1 / module-2. The controller keeps its nominal model; only the plant changes. `scale_now`
    is the factor applied at the last module tick."""

    def __init__(self, sim, t_s: float, scale: float, ramp_s: float = 0.0, module: int | None = None):
        if not 0.0 < scale <= 1.0:
            raise ValueError(f"scale must be in (0, 1], got {scale!r}")
        if not ramp_s >= 0.0:
            raise ValueError(f"ramp_s must be ≥ 0, got {ramp_s!r}")
        if module not in (None, 0, 1):
            raise ValueError(f"module must be None, 0 or 1, got {module!r}")
        self.plant, self.t_s, self.scale, self.ramp_s, self.module = sim.plant, float(t_s), float(scale), float(ramp_s), module
        self.scale_now = 1.0
        self._f_max0 = sim.plant._f_max      # the plant's thrust-curve ceiling (rotor_max_thrust_n), N
        if module is None:
            sim.hooks.on_module_tick.append(self._tick)
        else:                                # scale that module's rotor thrust targets as they are set
            self._set = sim.plant.set_rotor_commands
            sim.plant.set_rotor_commands = self._set_scaled
            self._clock = sim.clock

    def _factor(self, t: float) -> float:
        if t < self.t_s:
            return 1.0
        frac = 1.0 if self.ramp_s == 0.0 else min(1.0, (t - self.t_s) / self.ramp_s)
        return 1.0 + frac * (self.scale - 1.0)

    def _tick(self, sim) -> None:
        self.scale_now = self._factor(sim.clock.now_s())
        self.plant._f_max = self._f_max0 * self.scale_now

    def _set_scaled(self, module_index, u4) -> None:
        self._set(module_index, u4)
        if module_index == self.module:
            self.scale_now = self._factor(self._clock.now_s())
            s = 4 * module_index
            self.plant.data.ctrl[s:s + 4] *= self.scale_now


# ---- truth recorder ----------------------------------------------------------------------------------
@dataclass
class TruthLog:
    """Per controller tick, from the plant's truth: time, frame z, frame tilt (deg from upright),
    FC armed flags, controller phase. `max_tilt_deg(t0, t1)` etc. for the assertions."""
    sim: object
    t_s: list = field(default_factory=list)
    z_m: list = field(default_factory=list)
    p_w: list = field(default_factory=list)
    tilt_deg: list = field(default_factory=list)
    armed: list = field(default_factory=list)
    phase: list = field(default_factory=list)

    def __post_init__(self):
        self.sim.hooks.on_controller_tick.append(self._tick)

    def _tick(self, sim) -> None:
        tr = sim.plant.truth()
        sim.truth = tr
        self.t_s.append(tr.t_s)
        self.p_w.append(np.array(tr.p_w[0]))
        self.z_m.append(float(tr.p_w[0][2]))
        self.tilt_deg.append(frame_tilt_deg(tr.R_w[0]))
        self.armed.append(tuple(fc.armed for fc in sim.fcs))
        self.phase.append(sim.controller.phase)

    def _mask(self, t0_s, t1_s):
        t = np.array(self.t_s)
        return (t >= t0_s) & (t < t1_s)

    def max_tilt_deg(self, t0_s: float = 0.0, t1_s: float = math.inf) -> float:
        m = self._mask(t0_s, t1_s)
        return float(np.max(np.array(self.tilt_deg)[m])) if m.any() else 0.0

    def max_z_m(self, t0_s: float = 0.0, t1_s: float = math.inf) -> float:
        m = self._mask(t0_s, t1_s)
        return float(np.max(np.array(self.z_m)[m])) if m.any() else -math.inf

    def first_time(self, phase: str) -> float | None:
        for t, p in zip(self.t_s, self.phase):
            if p == phase:
                return t
        return None

    def disarmed_at_s(self) -> float | None:
        """The first tick after which both FCs stay disarmed, having been armed (None: never)."""
        was_armed, t_last_armed = False, None
        for t, a in zip(self.t_s, self.armed):
            if any(a):
                was_armed, t_last_armed = True, t
        if not was_armed or any(self.armed[-1]):
            return None
        i = self.t_s.index(t_last_armed)
        return self.t_s[i + 1] if i + 1 < len(self.t_s) else None


def frame_tilt_deg(R_wb) -> float:
    """Angle of the frame's z axis from world up, deg."""
    return math.degrees(math.acos(max(-1.0, min(1.0, float(np.asarray(R_wb)[2, 2])))))
