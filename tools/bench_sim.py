"""Benchmark `lockstep_plant_fcs_rtf`: real-time factor of the plant and both module FCs (issue 3).

Owner: H12. Registers "lockstep_plant_fcs_rtf" in the `famdq bench` registry when imported
(famdq_tools.bench BENCHMARKS); also runnable alone: `python -m famdq_tools.bench_sim [SIM_S]`.

What one run contains (no central controller, no mocap): the MuJoCo plant at 1 kHz, both emulated
PX4 module FCs at 250 Hz (`service()` + `control_step()` on the plant's module attitude), and on the
companion side two `ModuleLink`s over in-memory links (10 ms latency, 2 ms jitter, as the circle
scenario) that `poll()` (decode every frame the FCs send) and send a scripted 200 Hz setpoint stream
(SET_ATTITUDE_TARGET + FAMDQ_MODULE_FF to each module) and the servo at 50 Hz — every MAVLink
message encoded and decoded as in flight. The script: offboard, arm, then a hover at 1 m held by a
PD on the plant's truth (altitude → collective, frame roll → differential thrust), so the plant
integrates a flying vehicle, not one resting on its feet.

The floor figures (`floor_*`, `ceiling_rtf_floor_only`): the parts the run cannot do without (MuJoCo,
the module controller, the lean MAVLink codec), each timed alone
(see floor_figures) — what 50× would leave for everything else.

Figures use this process's CPU time (`time.process_time`), which a shared machine disturbs far less
than wall time: `cpu_real_time_factor` = simulated s / CPU s. Target ≥ 50× (bare MuJoCo at 1 kHz
caps near 65× here). Three spans of the hover are timed one after another: the figures are the
median span's, with the best and worst real-time factor beside them. Also the final altitude and tilt, to show the
run flew.
"""

from __future__ import annotations

import gc
import math
import tempfile
import time
from pathlib import Path

from famdq_tools.bench import benchmark

PHYSICS_HZ, MODULE_HZ, SETPOINT_HZ, SERVO_HZ = 1000, 250, 200, 50
HOVER_Z_M = 1.0
_LEVEL_ROWS, _E3, _ZERO3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)), (0.0, 0.0, 1.0), (0.0, 0.0, 0.0)


class PlantFcsRig:
    """The plant, two FCs and two companion-side ModuleLinks on one SimClock (see module docstring)."""

    def __init__(self, state_dir: str, seed: int = 0):
        import numpy as np

        from famdq_link.clock import SimClock
        from famdq_link.link.module_link import ModuleLink
        from famdq_link.vehicle import load_vehicle
        from famdq_sitl.linkemu import LinkSpec, MemoryLink
        from famdq_sitl.lockstep import FIRMWARE_PARAMS_DIR
        from famdq_sitl.module_fc import ModuleFC
        from famdq_sitl.plant import Plant

        self.np = np
        self.vehicle = v = load_vehicle()
        self.clock = SimClock()
        self.plant = Plant(v, seed=seed, timestep_s=1.0 / PHYSICS_HZ)
        self.fcs, self.links = [], []
        spec = LinkSpec(latency_s=0.010, jitter_s=0.002)
        for i in range(2):
            central, fc_end = MemoryLink(self.clock, spec, spec, seed=seed * 31 + i, name=f"module{i + 1}")
            self.fcs.append(ModuleFC(i + 1, v, fc_end, self.clock,
                                     params_path=FIRMWARE_PARAMS_DIR / f"module{i + 1}.params",
                                     state_dir=Path(state_dir) / f"module{i + 1}", seed=seed, imu_noise=True))
            self.links.append(ModuleLink(central, target_system=i + 1, clock=self.clock, name=f"module{i + 1}",
                                         servo_range_rad=v.servo.range_rad))
        self.k = 0
        self.truth = self.plant.truth()
        self.hover_share_n = 0.5 * v.weight_n
        self.collective_n = 0.0         # ramped up after arming
        self.flying = False
        from famdq_link.state import ModuleSetpoint
        from famdq_link.thrust_curve import normalized_from_newtons
        self._ModuleSetpoint, self._normalized_from_newtons = ModuleSetpoint, normalized_from_newtons

    def _setpoints(self, tr):
        """The scripted stream from a PlantTruth: level modules, collective from an altitude PD, roll from a
        frame-roll PD (the truth of the last module tick: the script itself should cost next to nothing —
        shared constant tuples for the level attitude, zero rates and the vertical axis, plain floats)."""
        ModuleSetpoint, normalized_from_newtons = self._ModuleSetpoint, self._normalized_from_newtons
        f = self.collective_n
        diff = 0.0
        if self.flying:
            z, vz = tr.p_w[0].tolist()[2], tr.v_w[0].tolist()[2]
            f = self.hover_share_n * (1.0 + 1.5 * (HOVER_Z_M - z) - 0.8 * vz)
            _, (_, _, _), (_, r21, r22) = tr.R_w[0].tolist()
            roll = math.atan2(r21, r22)
            roll_rate = tr.omega_body[0].tolist()[0]
            diff = -(2.0 * roll + 0.6 * roll_rate) / self.vehicle.geometry.arm_length_m
        f_max = self.vehicle.rotor.max_thrust_n
        out = []
        for i, sign in ((0, -1.0), (1, 1.0)):     # module-1 at −y, module-2 at +y (sitl/mjcf.py)
            fi = max(0.0, f + sign * 0.5 * diff)
            # from_floats, as the central controller builds its setpoints (the link's encoder reads the floats)
            out.append(ModuleSetpoint.from_floats(_LEVEL_ROWS, fi, normalized_from_newtons(fi, f_max), 0.0,
                                                  _E3, _ZERO3))
        return out

    def step_to(self, k_end: int) -> None:
        """Advance to physics step k_end; the plant steps in one call between events (as lock-step does)."""
        me, se, ve = PHYSICS_HZ // MODULE_HZ, PHYSICS_HZ // SETPOINT_HZ, PHYSICS_HZ // SERVO_HZ
        plant, fcs, links, dt = self.plant, self.fcs, self.links, 1.0 / PHYSICS_HZ
        while self.k < k_end:
            k = self.k
            self.clock.set(k * dt)
            if k % se == 0:
                for link in links:
                    link.poll()
                for link, sp in zip(links, self._setpoints(self.truth)):
                    link.send_setpoint(sp)
                if k % ve == 0:
                    links[0].send_servo(0.0)
            if k % me == 0:
                for i, fc in enumerate(fcs):
                    fc.service()
                    R_wi, omega_i = plant.imu_lists(i)
                    motion = plant.module_motion(i) if fc.wants_motion else None   # as lock-step
                    plant.set_rotor_commands(i, fc.control_step(R_wi, omega_i, me * dt, motion))
                plant.set_servo_target(fcs[0].servo_target_rad)
                self.truth = plant.truth()
            k_next = min(k_end, (k // me + 1) * me, (k // se + 1) * se)
            plant.step(k_next - k)
            self.k = k_next

    def take_off(self, timeout_s: float = 6.0) -> None:
        """Offboard and arm both modules (commands over the links), then ramp to the hover PD."""
        self.step_to(int(0.5 * PHYSICS_HZ))                     # setpoints streaming before the switch
        for link in self.links:
            link.request_offboard()
        self.step_to(self.k + int(0.5 * PHYSICS_HZ))
        for link in self.links:
            link.request_arm()
        k_limit = self.k + int(timeout_s * PHYSICS_HZ)
        while not all(fc.armed and fc.mode_name == "OFFBOARD" for fc in self.fcs):
            if self.k >= k_limit:
                raise RuntimeError("bench set-up failed: modules "
                                   + ", ".join(f"armed={fc.armed} mode={fc.mode_name}" for fc in self.fcs))
            self.step_to(self.k + 100)
        self.flying = True

    def close(self) -> None:
        for fc in self.fcs:
            fc.close()
        for link in self.links:
            link.close()


def run_plant_fcs(sim_s: float = 10.0, settle_s: float = 2.0, repeats: int = 3) -> dict:
    """Take off, settle, then time `repeats` spans of sim_s of the hover, one after the other. Returns the figures
    (see module docstring) of the median span, with the best and worst real-time factor beside them (on a shared VM
    one span alone swings up to 2×)."""
    with tempfile.TemporaryDirectory(prefix="famdq-bench-sim-") as state:
        rig = PlantFcsRig(state)
        try:
            rig.take_off()
            rig.step_to(rig.k + int(settle_s * PHYSICS_HZ))
            spans = []
            for _ in range(max(1, int(repeats))):
                gc.collect()
                k0 = rig.k
                rx0 = sum(fc.counters_raw["rx_msgs"] for fc in rig.fcs)
                tx0 = sum(fc.tx_count for fc in rig.fcs)
                c0, w0 = time.process_time(), time.perf_counter()
                rig.step_to(k0 + int(sim_s * PHYSICS_HZ))
                w1, c1 = time.perf_counter(), time.process_time()
                sim = (rig.k - k0) / PHYSICS_HZ
                rx = sum(fc.counters_raw["rx_msgs"] for fc in rig.fcs) - rx0
                tx = sum(fc.tx_count for fc in rig.fcs) - tx0
                spans.append((sim / (c1 - c0), sim, c1 - c0, w1 - w0, rx, tx))
            spans.sort(key=lambda x: x[0])
            rtf, sim, cpu, wall, rx, tx = spans[(len(spans) - 1) // 2]       # the median span (the lower of two)
            tr = rig.plant.truth()
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(tr.R_w[0][2][2])))))
            return {"sim_s": (sim, "s"), "cpu_s": (cpu, "s"), "cpu_real_time_factor": (rtf, "×"),
                    "cpu_real_time_factor_best": (spans[-1][0], "×"),
                    "cpu_real_time_factor_worst": (spans[0][0], "×"), "repeats": (float(len(spans)), ""),
                    "wall_real_time_factor": (sim / wall, "×"),
                    "cpu_per_sim_s_ms": (cpu / sim * 1000.0, "ms"),
                    "fc_rx_msgs_per_s": (rx / sim, "1/s"),
                    "fc_tx_msgs_per_s": (tx / sim, "1/s"),
                    "final_altitude_m": (float(tr.p_w[0][2]), "m"), "final_tilt_deg": (tilt, "°"),
                    "crashed": (float(tr.crashed), ""), "target_rtf": (50.0, "×"),
                    **floor_figures(rig, rx / sim, tx / sim)}
        finally:
            rig.close()


# ---- the floor: what the irreducible parts alone cost ---------------------------------------

def _cpu_of(fn, reps: int) -> float:
    """CPU seconds of `reps` calls of fn() (this process, garbage collector settled first)."""
    gc.collect()
    c0 = time.process_time()
    for _ in range(reps):
        fn()
    return time.process_time() - c0


def floor_figures(rig: PlantFcsRig, rx_frames_per_s: float, tx_frames_per_s: float) -> dict:
    """CPU per simulated second of the three parts a run cannot do without, each timed alone on the rig's
    own objects, and the real-time factor they allow even if everything else cost nothing:

    * MuJoCo: `mj_step` alone at PHYSICS_HZ on a copy of the flying state, in the run's nstep chunks
      (the plant's own Python — drag, wind, slew, truth — excluded); the copy is put back every 0.2 s
      so it stays a flight, not a fall;
    * the paper's module controller as the FC runs it (ModuleAttitudeController.torque, mix_scalar,
      rotor_commands_scalar on the FC's last inputs), 2 FCs × MODULE_HZ;
    * the MAVLink codec: the lean encoder and decoder of this project (fastpack, fastparse) per frame
      (SET_ATTITUDE_TARGET + FAMDQ_MODULE_FF pairs), times the frames the run moved each way (each
      frame encoded once and decoded once).
    """
    import mujoco

    from famdq_link.mavlink.fastpack import FastMAVLink
    from famdq_link.mavlink.fastparse import parse_clean
    from famdq_link.mavlink.signing import FamdqMAVLink
    from famdq_link.module_control import mix_scalar, rotor_commands_scalar
    from famdq_tools.link_bench import _Capture, _setpoint_stream

    m, d0 = rig.plant.model, rig.plant.data
    scratch = mujoco.MjData(m)
    mujoco.mj_copyData(scratch, m, d0)
    chunk = PHYSICS_HZ // MODULE_HZ
    per_restore = int(0.2 * PHYSICS_HZ) // chunk
    restores = 5                                        # 1 simulated second
    mj_s = 0.0
    for _ in range(restores):
        mujoco.mj_copyData(scratch, m, d0)
        mj_s += _cpu_of(lambda: mujoco.mj_step(m, scratch, nstep=chunk), per_restore)
    mujoco_ms = mj_s / (restores * per_restore * chunk / PHYSICS_HZ) * 1000.0

    ctrl_calls = 2000
    fc = rig.fcs[0]
    Rl, wl = fc._R_est_l, fc._w_est_l
    Rd = fc._sp_R_list if fc._sp_R_list is not None else Rl
    thrust_n, ctl, mixer = fc.sp_thrust_n, fc.ctrl, fc.mixer
    f_max, fac = fc._rotor_max_n, fc._thr_mdl_fac

    def control():
        tau = ctl.torque(Rl, wl, Rd, None, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), 1.0 / MODULE_HZ)
        thrusts, _, _, _ = mix_scalar(thrust_n, tau[0], tau[1], tau[2], mixer, fc._airmode)   # as the FC mixes
        rotor_commands_scalar(thrusts, f_max, fac)
    ctl_ms = _cpu_of(control, ctrl_calls) / ctrl_calls * 2 * MODULE_HZ * 1000.0

    pairs = 2000
    cap = _Capture()
    tx = FastMAVLink(cap, 245, 191)
    enc_us = _cpu_of(lambda: _setpoint_stream(tx, pairs), 1) / (2 * pairs) * 1e6
    frames = iter(cap.frames)
    rx = FamdqMAVLink(None, 1, 1)
    dec_s = _cpu_of(lambda: parse_clean(rx, next(frames)), len(cap.frames))
    if rx.total_packets_received != len(cap.frames) or rx.total_receive_errors:
        raise RuntimeError(f"floor: decoded {rx.total_packets_received} of {len(cap.frames)} frames")
    dec_us = dec_s / len(cap.frames) * 1e6
    codec_ms = (enc_us + dec_us) * (rx_frames_per_s + tx_frames_per_s) / 1000.0
    total = mujoco_ms + ctl_ms + codec_ms
    return {"floor_mujoco_ms_per_sim_s": (mujoco_ms, "ms"),
            "floor_module_controller_ms_per_sim_s": (ctl_ms, "ms"),
            "floor_codec_ms_per_sim_s": (codec_ms, "ms"),
            "floor_codec_us_per_frame": (enc_us + dec_us, "µs"),
            "floor_total_ms_per_sim_s": (total, "ms"),
            "ceiling_rtf_floor_only": (1000.0 / total, "×")}


@benchmark("lockstep_plant_fcs_rtf")
def bench_lockstep_plant_fcs_rtf(sim_s: float = 10.0) -> dict:
    return run_plant_fcs(sim_s)


if __name__ == "__main__":
    import sys
    for name, (value, unit) in run_plant_fcs(float(sys.argv[1]) if len(sys.argv) > 1 else 10.0).items():
        print(f"{name:24s} {value:10.3f} {unit}")
