"""The emulated PX4 flight controller of one FAM-DQ propulsion module (issue 3; MODEL.md "At the MAVLink boundary").

Owner: H3. Thin glue around pure parts: famdq_link.module_control (paper §IV-B controller and mixer),
fc_modes (commander), fc_params (parameter protocol), fc_telemetry (streams), imu (estimate).
It never touches the plant: the simulator hands it an IMU sample and takes rotor commands back.

    fc = ModuleFC(1, vehicle, "udpout:127.0.0.1:14541", clock, params_path=..., state_dir=..., signing_key=key)
    fc.service()                                   # MAVLink in/out; call often (cheap when idle)
    u4 = fc.control_step(R_wi, omega_i, dt_s)     # 250 Hz attitude loop → motor commands [0, 1]
    plant.set_servo_target(fc.servo_target_rad)   # module-1's EE servo (AUX1)

MAVLink behaviour is PX4's (see fc_setpoints, fc_modes, fc_params, fc_telemetry for the details):
  * SET_ATTITUDE_TARGET: type_mask bits 0–2 ignore body rates, bit 6 thrust, bit 7 attitude;
    quaternion NED←FRD, thrust [0, 1] (1 = four rotors at max). Non-finite or out-of-range fields →
    the whole setpoint is dropped and counted (rx_nonfinite / rx_out_of_range). MAV_TYPE 0 (generic)
    → thrust dropped, as PX4 does.
  * FAMDQ_MODULE_FF: constrained axis z_c and τ_d1 (NED); older than FDQ_FF_TMO → project out own body z,
    the attitude integral takes over the last τ_d1 (bumpless; a fresh one takes it back).
  * COMMAND_LONG/COMMAND_INT: every one answered by COMMAND_ACK (ACCEPTED / DENIED / UNSUPPORTED /
    TEMPORARILY_REJECTED), a refusal with a STATUSTEXT saying why.
  * Servo (module-1, AUX1): DO_SET_SERVO (instance 9, 1000–2000 µs ↦ ±servo.range_rad), DO_SET_ACTUATOR
    (param1 ∈ [−1, 1] ↦ ±range, NaN = no change); reported as servo9_raw of SERVO_OUTPUT_RAW.
  * Signing (signing_key): everything sent is signed; unsigned / wrongly signed / replayed input is dropped
    and counted (HEARTBEAT and RADIO_STATUS may pass unsigned).
Attitude loop: famdq_link.module_control with k_R = FDQ_ATT_KR, k_ω = FDQ_ATT_KW and a clamped integral
k_I = ATT_KI_PER_S·k_R (integrated only when airborne, held on the ground and at idle, reset on disarm: PX4).
Mixer: MC_AIRMODE as PX4 — 0 (PX4's default) never raises the thrust for roll/pitch, so a zero-thrust setpoint
idles every rotor; 1 or 2 (the FAM-DQ files: 1, firmware_params/README.md) shift the collective up to keep
attitude control.
Land (failsafe or NAV_LAND): descending at MPC_LAND_SPEED on the vertical speed of the module's motion the
simulator hands `control_step` (PX4's vertical-velocity loop, fc_land.py; without one, an open-loop
LAND_THRUST_FRACTION of the module's hover share, as PX4 descends without an altitude estimate), heading kept;
with a local position (ODOMETRY fused within EKF2_NOAID_TOUT, EKF2_EV_CTRL bit 0) it holds the engage point on
its dead-reckoned estimate (PX4's Land, fc_land_hold.py), without one it flies level (PX4's Descend); once its
land detector says ground contact: MPC_THR_MIN; landed: idle, and auto-disarm after COM_DISARM_LAND (< 0 disables
it, as PX4).
Land detector: PX4's, per module, on its own thrust demand, vertical-speed estimate and gyro (fc_land_detector.py;
the simulator hands `control_step` the module's motion while the thrust demand is low enough to need it), its
bounds from the hover throttle PX4 trusts (fc_hte.py: the estimate once valid, else MPC_THR_HOVER).
"""

from __future__ import annotations

import math
import os
from collections import deque

os.environ["MAVLINK20"] = "1"  # before any pymavlink import (FACTS.md)

import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from famdq_link.mavlink import famdq as mavlink  # noqa: E402
from famdq_link.mavlink import fastparse  # noqa: E402
from famdq_link.mavlink.connection import open_connection  # noqa: E402
from famdq_link.mavlink.signing import setup_signing, signing_stats  # noqa: E402
from famdq_link.mavlink.transport import TransportMavfile  # noqa: E402
from famdq_link.module_control import Mixer, ModuleAttitudeController, mix_scalar, rotor_commands_scalar  # noqa: E402
from famdq_link.thrust_curve import newtons_from_normalized  # noqa: E402
from famdq_sitl import fc_telemetry as tm  # noqa: E402
from famdq_sitl.fc_commands import handle_command  # noqa: E402
from famdq_sitl.fc_land import LandDescent  # noqa: E402
from famdq_sitl.fc_hte import HoverThrustValidity  # noqa: E402
from famdq_sitl.fc_land_detector import LandDetector  # noqa: E402
from famdq_sitl.fc_land_hold import LandHold  # noqa: E402
from famdq_sitl.fc_land_mode import detect_land, land_setpoint  # noqa: E402
from famdq_sitl.fc_setpoints import on_ff, on_setpoint  # noqa: E402
from famdq_sitl.fc_modes import AutoSub, Commander, Main  # noqa: E402
from famdq_sitl.fc_params import ParamProtocol, ParamStore  # noqa: E402
from famdq_sitl.imu import ImuModel  # noqa: E402

MAX_RX_PER_SERVICE = 256        # bound the work of one service() call
LAND_THRUST_FRACTION = 0.93     # of the module's hover share: Land without a vertical speed (≈ −0.7 m/s², open loop)
ATT_KI_PER_S = 2.0              # k_I = 2/s · k_R: integral time 0.5 s (chosen; no PX4 parameter carries it)
ATT_I_LIMIT_NM = 0.04           # integral torque clamp per axis, ≈ half a module's roll/pitch authority
E3 = np.array([0.0, 0.0, 1.0])
_OFFBOARD, _AUTO, _LAND = int(Main.OFFBOARD), int(Main.AUTO), int(AutoSub.LAND)   # plain ints: no enum look-ups at 250 Hz
# The frames that arrive at rate (2 × 200 Hz). Unsigned, they skip the mavfile's post_message bookkeeping
# (per-type `messages`, sequence-loss counts, timestamps): nothing reads it of an FC's link (the FC never
# calls recv_match on it; grep of sitl/, tools/, tests/), and it cost ≈ 5 µs a frame. Signed frames are
# posted (pymavlink adopts their link id for the FC's replies), and so is everything while a message hook is set.
_UNPOSTED = frozenset(("SET_ATTITUDE_TARGET", "FAMDQ_MODULE_FF"))


class ModuleFC:
    """One emulated module FC. sysid: MAVLink system id (1 = module-1 with the EE servo, 2 = module-2);
    vehicle: famdq_link.vehicle.Vehicle; conn: pymavlink connection string, byte transport, or an open
    mavfile; clock: famdq_link.clock.Clock. params_path: QGC .params to boot from; state_dir: where
    changed parameters persist; signing_key: 32-byte MAVLink 2 secret; seed / imu_noise: the estimate."""

    def __init__(self, sysid: int, vehicle, conn, clock, *, params_path=None, state_dir=None, signing_key=None,
                 seed: int = 0, imu_noise: bool = True, compid: int = 1):
        self.sysid, self.compid = int(sysid), int(compid)
        self.vehicle, self.clock = vehicle, clock
        self.params = ParamStore(self.sysid, params_path, state_dir)
        if hasattr(conn, "mav") and hasattr(conn, "recv_msg"):
            self.link = conn
            if signing_key is not None:
                setup_signing(conn, signing_key)
        else:
            self.link = open_connection(conn, source_system=self.sysid, source_component=self.compid,
                                        signing_key=signing_key)
        self.mav = self.link.mav
        self._datagrams = isinstance(self.link, mavutil.mavudp)
        # A TransportMavfile whose transport can say "nothing delivered" cheaply (linkemu.Endpoint.ready).
        transport = getattr(self.link, "transport", None) if isinstance(self.link, TransportMavfile) else None
        self._rx_ready = getattr(transport, "ready", None)
        self.signing = signing_key is not None
        self.commander = Commander(self.params)
        self.ctrl = ModuleAttitudeController(vehicle, self.params["FDQ_ATT_KR"], self.params["FDQ_ATT_KW"],
                                             ATT_KI_PER_S * self.params["FDQ_ATT_KR"], ATT_I_LIMIT_NM)
        self.mixer = Mixer.from_vehicle(vehicle)
        self.imu = ImuModel(seed=int(seed) * 7919 + self.sysid, noise=imu_noise)
        self.streams = tm.StreamScheduler()
        self.battery = tm.Battery(cells=int(self.params.get("BAT1_N_CELLS", 3) or 3))
        self.param_proto = ParamProtocol(self.params, self.mav, self.statustext, self._on_param_change)
        self.has_servo = self.sysid == 1
        self.servo_target_rad = 0.0
        self.events: deque[tuple[float, int, str]] = deque(maxlen=200)    # (t_s, severity, text) sent
        self.tx_count = 0
        self._text_id = 0
        self.load_permille = 0
        self._t0_s = clock.now_s()
        self._c = {k: 0 for k in ("rx_msgs", "rx_bad_crc", "rx_bad_data", "rx_unknown_cmd", "rx_nonfinite",
                                  "rx_out_of_range", "rx_not_for_us", "rx_truncated", "rx_setpoints", "rx_ff",
                                  "rx_vision", "imu_nonfinite", "land_hold_steps", "land_level_steps",
                                  "land_contact_steps",
                                  "mix_saturated", "thrust_dropped_generic", "control_steps")}
        # setpoint (z-up/FLU), feed-forward, estimate, outputs
        self.sp_thrust_n = 0.0
        self.sp_thrust_norm = 0.0
        self.ff_t_s: float | None = None
        self._R_est_l = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]   # the estimate, floats (R_wi_est)
        self._w_est_l = [0.0, 0.0, 0.0]
        self.u4 = np.zeros(4)
        self._torque = (0.0, 0.0, 0.0)
        self._generic_warned = False
        self._sp_R_list = None
        self._sp_omega_list = [0.0, 0.0, 0.0]
        self._ff_z_c_list = [0.0, 0.0, 1.0]
        self._ff_tau_list = [0.0, 0.0, 0.0]
        self._ff_last_i = None          # the feed-forward of the last step it was fresh (F_i), None once handed over
        self._ff_in_integral = None     # the part of it the integral took over when it went stale (F_i)
        self._rotor_max_n = float(vehicle.rotor.max_thrust_n)
        self.full_thrust_n = 4.0 * self._rotor_max_n      # four rotors at full: thrust 1 (normalised)
        self._hover_share_n = 0.5 * float(vehicle.weight_n)
        self.land = LandDescent(self._hover_share_n, 0.0, 0.0, 0.0, seed=int(seed) * 7919 + 101 * self.sysid,
                                noise=imu_noise)       # its gains from the parameters: _cache_params
        self.land_hold = LandHold(seed=int(seed) * 7919 + 211 * self.sysid, noise=imu_noise)
        self.descend_warned = False     # this Land's "no local position" STATUSTEXT went out (fc_land_mode)
        self.land_detector = LandDetector()     # PX4's, on this module's own thrust and estimates (fc_land_detector)
        self.hte = HoverThrustValidity()        # when PX4 trusts the hover-thrust estimate (fc_hte)
        self.vision_up_m: float | None = None   # the last vision (ODOMETRY) height, m up: fc_hte's dist_bottom
        self.wants_vz = False           # the thrust demand is low enough for the land detector to need v_z (fc_land_mode)
        self.t_vz_s = -math.inf         # the last vertical-speed estimate outside Land (its error process's step)
        self._cache_params()
        for w in self.params.load_warnings:
            self.statustext(4, w)

    # ---- public state ------------------------------------------------------------------------
    @property
    def armed(self) -> bool:
        return self.commander.armed

    @property
    def mode_name(self) -> str:
        return self.commander.mode_name

    @property
    def counters_raw(self) -> dict:
        return self._c

    @property
    def counters(self) -> dict:
        """Every counter of this FC (rx_*, signing, commander, parameters)."""
        out = dict(self._c)
        if self.signing:
            s = signing_stats(self.link)
            out["rx_unsigned_dropped"] = s["dropped_unsigned"]
            out["rx_bad_signature"] = s["dropped_bad_signature"]
            out["rx_replay_dropped"] = s["dropped_replay"]
        else:
            out["rx_unsigned_dropped"] = out["rx_bad_signature"] = out["rx_replay_dropped"] = 0
        out.update(self.commander.counters)
        out.update(self.param_proto.counters)
        return out

    @property
    def R_wi_est(self) -> np.ndarray:
        """The attitude estimate of the last control_step (z-up world ← FLU module)."""
        return np.array(self._R_est_l)

    @property
    def omega_i_est(self) -> np.ndarray:
        """The body-rate estimate of the last control_step, rad/s, F_i (FLU)."""
        return np.array(self._w_est_l)

    @property
    def sp_R_wi_d(self):
        """The offboard attitude setpoint (z-up world ← FLU module), or None (attitude ignored / none yet)."""
        return None if self._sp_R_list is None else np.array(self._sp_R_list)

    @property
    def sp_omega_d_i(self) -> np.ndarray:
        """The offboard body-rate setpoint, rad/s, F_i (FLU)."""
        return np.array(self._sp_omega_list)

    @property
    def torque_i(self) -> np.ndarray:
        """The attitude controller's last body torque demand, N·m, F_i (before the mixer)."""
        return np.array(self._torque)

    @property
    def maybe_landed(self) -> bool:
        """The land detector's "maybe landed" (or landed): PX4's commander lets a disarm through."""
        d = self.land_detector
        return d.maybe_landed or d.landed

    def time_boot_ms(self) -> int:
        return int((self.clock.now_s() - self._t0_s) * 1000) & 0xFFFFFFFF

    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT, split into 50-character chunks with a common id as MAVLink 2 does."""
        self.events.append((self.clock.now_s(), severity, text))
        data = text.encode("utf-8", errors="replace")
        chunks = [data[i:i + 50] for i in range(0, len(data), 50)] or [b""]
        msg_id = 0
        if len(chunks) > 1:                      # a multi-chunk text: a fresh id (1..65535) for its chunks
            self._text_id = self._text_id % 65535 + 1
            msg_id = self._text_id
        for seq, chunk in enumerate(chunks):
            self.mav.statustext_send(severity, chunk, msg_id, seq)
            self.tx_count += 1

    def close(self) -> None:
        self.link.close()

    # ---- MAVLink in/out ----------------------------------------------------------------------
    def service(self) -> None:
        """Read every pending message (at most MAX_RX_PER_SERVICE), handle it, send what is due."""
        now = self.clock.now_s()
        if self._datagrams:
            self._rx_datagrams(now)
        elif self._rx_ready is not None:
            mav = self.mav
            if len(mav.buf) > mav.buf_index or self._rx_ready():    # most 250 Hz ticks: nothing has arrived
                self._rx_transport(now)
        else:
            for _ in range(MAX_RX_PER_SERVICE):
                try:
                    msg = self.link.recv_msg()
                except Exception:            # a malformed frame the parser could not classify: count, go on
                    self._c["rx_bad_data"] += 1
                    continue
                if msg is None:
                    break
                self._handle(msg, now)
        for sev, text in self.commander.update(now):
            self.statustext(sev, text)
        self.param_proto.pump()
        for mid in self.streams.due(now):
            tm.send(self, mid)

    def _rx_transport(self, now: float) -> None:
        """A byte transport (TransportMavfile, e.g. a lock-step MemoryLink): read what has been delivered
        once and parse every whole frame in one pass — what repeated `recv_msg()` calls do, without a
        read per frame and the final empty call. The unparsed rest stays buffered in the parser."""
        link, mav = self.link, self.mav
        data = link.recv()
        if data and link.first_byte:
            link.auto_mavlink_version(data)
            mav = self.mav
        parse, post, handle = fastparse.parse_char, link.post_message, self._handle
        lean = _UNPOSTED if not link.message_hooks else ()
        for _ in range(MAX_RX_PER_SERVICE):
            try:
                msg = parse(mav, data)
            except Exception:                # a malformed frame the parser could not classify: count, go on
                self._c["rx_bad_data"] += 1
                data = b""
                continue
            data = b""
            if msg is None:
                return
            d = msg.__dict__
            if d.get("_type") not in lean or d.get("_signed"):
                post(msg)
            handle(msg, now)

    def _rx_datagrams(self, now: float) -> None:
        """UDP: every datagram holds whole frames. A frame cut off at a datagram's end can never
        complete, so it is dropped (rx_truncated) instead of swallowing the next datagram's frames."""
        mav = self.mav
        for _ in range(MAX_RX_PER_SERVICE):
            data = self.link.recv()
            if not data:
                return
            try:
                msgs = []                                # mav.parse_buffer, with the fast path for whole frames
                msg = fastparse.parse_char(mav, data)
                while msg is not None:
                    msgs.append(msg)
                    msg = fastparse.parse_char(mav, b"")
            except Exception:
                self._c["rx_bad_data"] += 1
                msgs = []
            if mav.buf_len() > 0:
                self._c["rx_truncated"] += 1
                mav.buf, mav.buf_index = bytearray(), 0
                mav.expected_length, mav.have_prefix_error = mavlink.HEADER_LEN_V1 + 2, False
            lean = _UNPOSTED if not self.link.message_hooks else ()
            for msg in msgs:
                d = msg.__dict__
                if d.get("_type") not in lean or d.get("_signed"):
                    self.link.post_message(msg)
                self._handle(msg, now)

    def _handle(self, msg, now: float) -> None:
        d = msg.__dict__                 # message fields are instance attributes: one dict, no getattr chain
        t = d.get("_type") or msg.get_type()
        if t == "BAD_DATA":
            reason = str(getattr(msg, "reason", ""))
            if "signature" in reason.lower():
                return                   # counted by the signing layer
            self._c["rx_bad_crc" if "crc" in reason.lower() else "rx_bad_data"] += 1
            return
        c = self._c
        c["rx_msgs"] += 1
        target = d.get("target_system")
        if target is not None and target != 0 and target != self.sysid:
            c["rx_not_for_us"] += 1
            return
        target_comp = d.get("target_component")
        if target_comp is not None and target_comp != 0 and target_comp != self.compid:
            c["rx_not_for_us"] += 1          # for a camera, gimbal … on this system: not the autopilot's
            return
        fn = _HANDLERS.get(t)            # dispatch by type: one dict look-up, not a chain of compares
        if fn is not None:
            fn(self, msg, now)
        elif t.startswith("PARAM_"):
            self.param_proto.handle(msg)

    def _on_odometry(self, msg, now: float) -> None:
        """ODOMETRY in a local frame with a finite position: an external-vision sample EKF2 fuses (fc_land_hold)."""
        if not math.isfinite(msg.x + msg.y + msg.z):
            self._c["rx_nonfinite"] += 1
            return
        if msg.frame_id in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_FRD):
            self._c["rx_vision"] += 1
            self.land_hold.vision(now)
            self.vision_up_m = -float(msg.z)

    def _on_timesync(self, msg, now: float) -> None:
        if msg.tc1 == 0:                 # a request: answer with our time (ns), echo theirs
            self.mav.timesync_send(int(self.clock.now_s() * 1e9), msg.ts1)
            self.tx_count += 1

    @property
    def ff_z_c_w(self) -> np.ndarray:
        """The last feed-forward's constrained axis z_c, z-up world (unit)."""
        return np.array(self._ff_z_c_list)

    @property
    def ff_tau_w(self) -> np.ndarray:
        """The last feed-forward's torque τ_d1 as a vector, N·m, z-up world."""
        return np.array(self._ff_tau_list)

    def _cache_params(self) -> None:
        """Parameters the 250 Hz loop reads, as floats (refreshed on every PARAM_SET)."""
        self._ff_timeout_s = float(self.params["FDQ_FF_TMO"])
        self._thr_mdl_fac = float(self.params["THR_MDL_FAC"])
        self._airmode = int(self.params["MC_AIRMODE"]) != 0     # PX4's default 0: thrust never raised (mix)
        self._mav_type_generic = int(self.params["MAV_TYPE"]) == 0
        self.land.set_params(self.params)
        self.land.thrust_min_n = float(self.params["MPC_THR_MIN"]) * self.full_thrust_n
        self.land_hold.set_params(self.params)
        self.land_detector.set_params(self.params)
        self.thr_hover_param = float(self.params["MPC_THR_HOVER"])
        self.use_hte = int(self.params["MPC_USE_HTE"]) == 1

    def _on_param_change(self, name: str, value) -> None:
        if name in ("FDQ_ATT_KR", "FDQ_ATT_KW"):
            self.ctrl.set_gains(self.params["FDQ_ATT_KR"], self.params["FDQ_ATT_KW"], ATT_KI_PER_S * self.params["FDQ_ATT_KR"])
        self._cache_params()

    # ---- servo ---------------------------------------------------------------------------------
    def set_servo_normalized(self, value: float) -> None:
        """AUX1 in [−1, 1] ↦ servo angle ±servo.range_rad (module-1's EE servo)."""
        v = float(value)
        v = 1.0 if v > 1.0 else (-1.0 if v < -1.0 else v)          # np.clip on a float (NaN stays NaN), no numpy call
        self.servo_target_rad = v * self.vehicle.servo.range_rad

    def servo_pwm(self) -> float:
        lo, hi = self.params.get("PWM_AUX_MIN1", 1000), self.params.get("PWM_AUX_MAX1", 2000)
        x = self.servo_target_rad / self.vehicle.servo.range_rad
        return 0.5 * (lo + hi) + 0.5 * (hi - lo) * x

    def motor_pwm(self) -> np.ndarray:
        if not self.armed:
            return np.full(4, 1000.0)
        return 1000.0 + 1000.0 * self.u4

    # ---- the 250 Hz attitude loop ---------------------------------------------------------------
    @property
    def wants_motion(self) -> bool:
        """In Land and airborne: the next `control_step` flies PX4's position controller; at a thrust demand low
        enough for ground contact: the land detector needs the vertical speed. Either way the simulator hands it the
        module's true position and velocity (the FC adds its estimator's error). Otherwise none is needed."""
        cm = self.commander
        return cm.armed and (self.wants_vz or (cm.main == _AUTO and cm.sub == _LAND and cm.landed is not True))

    def control_step(self, R_wi, omega_i, dt_s: float, motion=None) -> np.ndarray:
        """True module attitude R_wi (z-up world ← FLU) and rates omega_i (rad/s, F_i), time step dt_s (s)
        → motor commands u4 ∈ [0, 1] (PX4 thrust model, THR_MDL_FAC). Zeros when disarmed.
        R_wi / omega_i: arrays, or nested lists / lists of floats (Plant.imu_lists: no conversion).
        motion: the module's true (p_w, v_w) — m and m/s, z-up world, Plant.module_motion — used in Land
        (`wants_motion`)."""
        now = self.clock.now_s()
        c = self._c
        c["control_steps"] += 1
        Rl = R_wi if type(R_wi) is list else np.asarray(R_wi, dtype=float).tolist()
        wl = omega_i if type(omega_i) is list else np.asarray(omega_i, dtype=float).tolist()
        r0, r1, r2 = Rl
        if not math.isfinite(r0[0] + r0[1] + r0[2] + r1[0] + r1[1] + r1[2] + r2[0] + r2[1] + r2[2]
                             + wl[0] + wl[1] + wl[2]):   # NaN/Inf anywhere poisons the sum
            c["imu_nonfinite"] += 1         # keep the last output; the estimate goes stale → arming refused
            return self.u4.copy()
        Rl, wl = self.imu.sample_lists(Rl, wl, dt_s)
        self._R_est_l, self._w_est_l = Rl, wl
        cm = self.commander
        cm.last_attitude_s = now
        if not cm.armed:
            if self.land_detector.due(now):
                detect_land(self, now, 0.0, None, wl)       # disarmed: landed
            self.ctrl.reset_integral()
            self._ff_last_i = self._ff_in_integral = None
            self.u4 = u = np.zeros(4)
            self._torque = (0.0, 0.0, 0.0)
            self.battery.step(0.0, dt_s)
            return u
        omega_d = None
        main = cm.main
        if main == _OFFBOARD:
            Rd = self._sp_R_list if self._sp_R_list is not None else Rl
            omega_d = self._sp_omega_list
            thrust_n = self.sp_thrust_n
        else:
            hover_share_n = self._hover_share_n
            yaw = math.atan2(Rl[1][0], Rl[0][0])                    # level, keep heading (frames.rot_z)
            cy, sy = math.cos(yaw), math.sin(yaw)
            Rd = [[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]]
            if main == _AUTO and cm.sub == _LAND:
                Rd, thrust_n = land_setpoint(self, now, Rd, cy, sy, motion, dt_s, LAND_THRUST_FRACTION * hover_share_n)
            else:                                                    # Hold: idle on the ground, hover share aloft
                thrust_n = hover_share_n if cm.landed is False else 0.0
        if self.ff_t_s is not None and now - self.ff_t_s <= self._ff_timeout_s:
            (zx, zy, zz), (tx, ty, tz) = self._ff_z_c_list, self._ff_tau_list     # world → F_i: Rᵀ v
            (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = Rl
            z_c_i = (a00 * zx + a10 * zy + a20 * zz, a01 * zx + a11 * zy + a21 * zz, a02 * zx + a12 * zy + a22 * zz)
            tau_ff_i = (a00 * tx + a10 * ty + a20 * tz, a01 * tx + a11 * ty + a21 * tz, a02 * tx + a12 * ty + a22 * tz)
            if self._ff_in_integral is not None:         # fresh again: the integral gives back what it took over
                self.ctrl.shift_integral([-a for a in self._ff_in_integral])
                self._ff_in_integral = None
            self._ff_last_i = tau_ff_i
        else:
            z_c_i, tau_ff_i = (0.0, 0.0, 1.0), None                   # stale: project out own body z
            if self._ff_last_i is not None:
                # Bumpless: the integral takes over the last feed-forward (within its clamp), which it would
                # otherwise have to learn from the error — module-1's link lost in the EE weight's hand-over
                # after lift-off (liftoff.py) dropped 0.02 N·m and the frame pitched 15° (lock-step SITL).
                self._ff_in_integral = self.ctrl.shift_integral(self._ff_last_i)
                self._ff_last_i = None
        # Integrate only when the module can act on its attitude (not on the ground, not at idle); there the
        # integral is held, not reset — PX4 resets its rate integrals on disarm only (above) and freezes them while
        # (maybe) landed. A reset at touchdown dropped the EE weight's moment module-1 was holding (0.02 N·m) while
        # the vehicle was still light on its feet: it pitched over on them (fault sweep cases 6008, 6022, 6029 tipped
        # after touchdown; 6022 had pitched 14° on its feet before the disarm — held, ≤ 1° and all three land).
        if self.land_detector.due(now):
            detect_land(self, now, thrust_n, motion, wl)
        airborne = not self.maybe_landed and thrust_n >= 0.3 * self._hover_share_n
        if airborne and main == _OFFBOARD:
            self.land.learn_hover(thrust_n, dt_s)       # PX4's hover-thrust estimator (fc_land.py)
        tau = self.ctrl.torque(Rl, wl, Rd, omega_d, z_c_i, tau_ff_i, dt_s if airborne else 0.0)
        thrusts, saturated, _, _ = mix_scalar(thrust_n, tau[0], tau[1], tau[2], self.mixer, self._airmode)
        if saturated and thrust_n > 0.0:     # idle on the ground always clips: not news
            c["mix_saturated"] += 1
        self._torque = tau
        self.u4 = u = np.array(rotor_commands_scalar(thrusts, self._rotor_max_n, self._thr_mdl_fac))
        self.battery.step(thrusts[0] + thrusts[1] + thrusts[2] + thrusts[3], dt_s)
        return u


# Message type → handler(fc, msg, now) for ModuleFC._handle (PARAM_* go to the parameter protocol).
_HANDLERS = {"SET_ATTITUDE_TARGET": on_setpoint, "FAMDQ_MODULE_FF": on_ff,
             "COMMAND_LONG": handle_command, "COMMAND_INT": handle_command, "TIMESYNC": ModuleFC._on_timesync,
             "ODOMETRY": ModuleFC._on_odometry}
