"""Drive emulated module FCs without a plant (for protocol tests and tools).

Owner: H3.
* `LockstepRig`: one FC and a pymavlink ground peer joined by an in-memory link (latency 0), time
  owned by the caller (SimClock): deterministic, no threads, no sockets.
* `FCRunner`: real time. A background thread calls `service()` and `control_step()` of each FC at `rate_hz`
on its own WallClock, feeding a stand-in attitude: a fixed R_wi (default level) and zero rates, so
everything on the MAVLink side behaves as on the vehicle sitting still. `stop()` joins the thread
and closes the FCs' links (no leaks); it is also a context manager.
"""

from __future__ import annotations

import os
import threading
import time

os.environ["MAVLINK20"] = "1"

import numpy as np  # noqa: E402

from famdq_link.clock import SimClock  # noqa: E402
from famdq_link.frames import quat_enu_flu_to_ned_frd, rot_to_quat  # noqa: E402
from famdq_link.mavlink.connection import open_connection  # noqa: E402
from famdq_link.mavlink.famdq import MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE  # noqa: E402


class LockstepRig:
    """An FC (`.fc`) and a ground peer (`.gcs`, sysid 255 / comp 190) over a MemoryLink; `.raw` is the
    ground end's byte transport (write raw bytes to the FC). `step(seconds)` services the FC and runs its
    control loop at dt_s on the stand-in attitude (`.R`, `.w`), collecting what the FC sent in `.inbox`."""

    def __init__(self, vehicle, sysid: int = 1, *, state_dir=None, params_path=None, imu_noise: bool = False,
                 signing_key=None, gcs_signing_key=None, dt_s: float = 0.004):
        from famdq_sitl.linkemu import LinkSpec, MemoryLink
        from famdq_sitl.module_fc import ModuleFC
        self.clock = SimClock()
        self.dt_s = dt_s
        a, b = MemoryLink(self.clock, LinkSpec(latency_s=0.0), name=f"m{sysid}")
        self.raw = b
        self.fc = ModuleFC(sysid, vehicle, a, self.clock, params_path=params_path, state_dir=state_dir,
                           imu_noise=imu_noise, signing_key=signing_key)
        self.gcs = open_connection(b, source_system=255, source_component=190, signing_key=gcs_signing_key)
        self.sysid = sysid
        self.R, self.w = np.eye(3), np.zeros(3)
        self.motion = None                  # the module's (p_w, v_w) handed to control_step (Land): m, m/s
        self.inbox = []
        self.bad = []

    def step(self, seconds: float | None = None, setpoint=None, every: int = 1):
        n = max(1, int(round((seconds if seconds is not None else self.dt_s) / self.dt_s)))
        out = None
        for k in range(n):
            if setpoint is not None and k % every == 0:
                setpoint()
            self.fc.service()
            out = self.fc.control_step(self.R, self.w, self.dt_s, self.motion)
            self.clock.advance(self.dt_s)
            self.drain()
        return out

    def drain(self) -> None:
        while (m := self.gcs.recv_msg()) is not None:
            (self.bad if m.get_type() == "BAD_DATA" else self.inbox).append(m)

    def take(self, type_: str) -> list:
        got = [m for m in self.inbox if m.get_type() == type_]
        self.inbox = [m for m in self.inbox if m.get_type() != type_]
        return got

    def texts(self) -> list[str]:
        return [m.text for m in self.take("STATUSTEXT")]

    def command(self, cmd: int, *p) -> int | None:
        """COMMAND_LONG to the FC; the result of its one COMMAND_ACK (None when no ACK came)."""
        p = list(p) + [0.0] * (7 - len(p))
        self.gcs.mav.command_long_send(self.sysid, 1, cmd, 0, *p)
        self.step()
        acks = [a for a in self.take("COMMAND_ACK") if a.command == cmd]
        if not acks:
            return None
        assert len(acks) == 1, f"expected one ACK for {cmd}, got {acks}"
        assert acks[0].target_system == 255 and acks[0].target_component == 190
        return acks[0].result

    def offboard_and_arm(self, thrust: float = 0.05) -> tuple[int | None, int | None]:
        """Stream level setpoints at 50 Hz for 0.3 s, then DO_SET_MODE OFFBOARD and arm, a setpoint before each (as a
        companion does). Returns the two COMMAND_ACK results (mode, arm)."""
        self.step(0.3, setpoint=lambda: self.setpoint(thrust=thrust), every=5)
        self.setpoint(thrust=thrust)
        mode = self.command(MAV_CMD_DO_SET_MODE, 1, 6, 0)
        self.setpoint(thrust=thrust)
        return mode, self.command(MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def setpoint(self, R_wi_d=None, thrust: float = 0.1, mask: int = 0b111, rates=(0.0, 0.0, 0.0)) -> None:
        q = quat_enu_flu_to_ned_frd(rot_to_quat(np.eye(3) if R_wi_d is None else R_wi_d))
        self.gcs.mav.set_attitude_target_send(0, self.sysid, 1, mask, [float(v) for v in q], *rates, thrust)

    def close(self) -> None:
        self.fc.close()
        self.gcs.close()


class FCRunner:
    """Run FCs in a thread. attitude(i, t_s) -> (R_wi, omega_i) may replace the level stand-in."""

    def __init__(self, fcs, rate_hz: float = 250.0, attitude=None, close_links: bool = True):
        self.fcs = list(fcs)
        self.dt_s = 1.0 / float(rate_hz)
        self.attitude = attitude or (lambda i, t: (np.eye(3), np.zeros(3)))
        self.close_links = close_links
        self.errors: list[BaseException] = []
        self.ticks = 0
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="fc-runner", daemon=True)

    def start(self) -> "FCRunner":
        self._thread.start()
        return self

    def call(self, fn):
        """Run fn() between ticks (the FCs are not thread-safe)."""
        with self._lock:
            return fn()

    def _run(self) -> None:
        t0 = time.monotonic()
        n = 0
        while not self._stop.is_set():
            with self._lock:
                t = time.monotonic() - t0
                for i, fc in enumerate(self.fcs):
                    try:
                        fc.service()
                        R, w = self.attitude(i, t)
                        fc.control_step(R, w, self.dt_s)
                    except BaseException as exc:  # a test must see it, the thread must not die silently
                        self.errors.append(exc)
                self.ticks += 1
            n += 1
            delay = t0 + n * self.dt_s - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            elif delay < -0.5:              # badly overloaded machine: do not try to catch up
                n = int((time.monotonic() - t0) / self.dt_s)

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        if self.close_links:
            for fc in self.fcs:
                try:
                    fc.close()
                except OSError:
                    pass

    def __enter__(self) -> "FCRunner":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
