"""The supervisor's failsafe thrust laws: level modes without the global controller (H7b).

A mixin of `famdq_link.supervisor.Supervisor` (it reads the supervisor's config, vehicle and state):
pure functions of the tick's inputs and time, no I/O.

* `_split`: a total thrust shared by the rod's statics — module-2 also carries the C-frame (0.039 N more
  at hover); the closed loop's thrust trim flown level rolled the rod at 9.5°/s² in the SITL.
* `_learn_hover`: `hover_scale`, the closed loop's vertical thrust in free flight — its mean over the last
  second less what the mean acceleration took — over the model's weight (battery sag, payload, thrust
  curve; PX4 learns MPC_THR_HOVER alike). The open-loop laws below scale their thrust by it: with the
  plant's thrust 9 % short of the model, the blind landing reached the floor too fast and tipped a module
  onto its propeller (SITL).
* `_blind_thrust` / `_blind_pair`: the blind landing (no mocap): M(g − a) until the descent speed,
  then M g, fading to zero after the predicted touchdown; the rod's roll — unobservable from the
  modules, both hinges turn about x — flown on a model I θ̈ = L(f₂ − f₁) started from a fit of the
  last fresh rolls (ROLL_FIT_S) plus the commands still in flight, braked to zero; less the drag at
  the planned speed. `_blind_contact`: near the predicted touchdown, a ground-contact cue from the
  modules' telemetry (module-1's gyro, a module off level) — the supervisor cuts the thrust on it.
* `_descent_thrust`: the coordinated descent with one module out of our hands: a vertical-speed loop
  for the module that may still hear us, a roll PID for the one we fly; or, both ours (a thrust loss),
  the difference on the roll PID first (`_roll_integral_from`: started from the closed loop's
  difference) and the sum on the vertical-speed loop with what is left; one module short of thrust
  ("cannot hold the roll"), `weak_module_pair`: the weak one at its top command (lowered only by the speed
  loop), the strong one matched to what the weak delivers, s_s M (g + a_z), plus the roll PID.
* `level_share`, `level_hover_fraction`, `level_impact_speed_mps`: the rod's statics and the physical limit of
  a one-module loss (below s* = (m_w + m₀/2) g / f_max no strategy holds it level and stops the fall).
* `_yaw_damping_tilt`: yaw damping by tilting the module we fly (τz = L(t₁ₓ − t₂ₓ), MODEL.md), in the descent
  plus a brake on that module's end across the rod (DESCENT_BRAKE_PER_S); both ours:
  module-2 (free in pitch on its C-frame; module-1 tilted pitches the frame).
"""

from __future__ import annotations

import math

import numpy as np

from famdq_link.supervisor_io import Output
from famdq_link.vehicle import GRAVITY_MPS2

ROLL_FIT_S = 0.25       # chosen: window of the roll-rate fit at a mocap loss (noise ≈ 1 mrad → ≈ 0.5°/s)
# Blind ground contact (no mocap): module-1's gyro (the frame's rates without mocap) or a module's attitude
# off its level setpoint, once the predicted height is within the contact window. Chosen from the SITL: in the
# glide the rates stay ≤ 30°/s (47°/s seen once, thrust fading above the floor) and the modules within 4° of
# level; the feet touching kick module-1 to 50–90°/s within 20–40 ms, and with the thrust still on the frame
# pitched over its feet (0.5 m dropout: 76°, a propeller on the floor).
CONTACT_RATE_RAD_S = math.radians(50.0)
CONTACT_TILT_RAD = math.radians(8.0)
CONTACT_WINDOW_M, CONTACT_WINDOW_FRAC = 0.05, 0.15  # window: predicted height left < 5 cm + 15 % of the drop
                                                    # (SITL: contact 10–40 ms after the predicted touchdown)


# chosen: the weak module's speed loop; the loop's gains are ≈ s × these (the total lift ≈ 2 s f_w): ω_n ≈ 2.9 rad/s,
# ζ ≈ 0.7 at s = 0.7 (k = descent_gain_per_s = 2, k_i = 4: the vehicle climbed 0.54 m before it turned, SITL × 0.7).
VZ_KP_PER_S, VZ_KI_PER_S2 = 6.0, 12.0
VZ_I_MAX_MS = 2.0       # its integral's bound, m (≤ 0: it only takes thrust off the top command; k_i × 2 m ≈ 2.4 g)
# The strong module never below this fraction of its hover share: at idle its FC has no differential thrust
# left for its own attitude, and module-1 (rigid to the frame in pitch) let the frame pitch to 15° by the
# floor, which then rolled over module-1's feet after the cut (SITL, module-2 × 0.5, strong module at 0.08 N).
# Module-2 pitches freely on its C-frame: its floor only keeps some attitude authority (module-1 × 0.5:
# 0.5 let the rod roll on to 18° by the floor, SITL).
STRONG_MIN_SHARE = (0.5, 0.35)
# The weak module's top command, × its full thrust. Module-1 carries the frame's pitch: at its FC's thrust
# ceiling (≈ 0.85 × full here) it kept no differential thrust for it, its thrust tilted, the frame drifted to
# 12° in pitch by the floor and tipped after the cut (SITL, module-1 × 0.6 at 0.84; 0.75: 0.2°) — and at 0.75
# × 0.5 it fell too fast: the supervisor flies module-1 weak on the sum/difference law instead (supervisor.py),
# the module-1 entry is for the law's own use. Module-2 pitches freely on its C-frame.
WEAK_MAX_FRAC = (0.75, 1.0)
ACCEL_TAU_S = 0.05      # chosen: low-pass of the differenced vertical speed (mocap-rate noise; the roll loop is ≈ 6 rad/s)


def weak_module_pair(weak: int, share1: float, M_kg: float, a_z_mps2: float, e_mps: float, e_int_m: float,
                     u_n: float, lo_n: float, hi_n: float, k_per_s: float, ki_per_s2: float,
                     weak_top_n: float | None = None) -> tuple[float, float]:
    """Level descent with one module short of thrust (its rotors deliver an unknown fraction s of the command).

    Inputs: `weak` module index (0/1); share1 = (m₁ + m₀/2)/M (the rod's statics, `_split`); total mass M (kg);
    the measured vertical acceleration a_z (m/s², z up); the speed error e = −v_d − v_z (m/s, > 0: sinking too
    fast) and its integral (m, ≤ 0); the roll PID's u (N, > 0: module-1 up — as in `_descent_thrust`); module
    thrust bounds (N); speed-loop gains; the weak module's top command (N; default WEAK_MAX_FRAC × hi).
    Output (f₁, f₂) commanded, N.

    The weak module makes all it can: its command is full thrust, lowered only by the speed loop when the
    vehicle sinks slower than v_d: f_w = hi + s_w M (k e + k_i ∫e), ∫e ≤ 0 (clipped to [lo, hi]). The strong one matches what the
    weak one actually delivers, which the rod's statics give from the measured acceleration — every body
    accelerating with a_z, f_s = s_s M (g + a_z) (its fixed point with M a_z = s f_w + f_s − M g is
    f_s = (s_s/s_w)·s f_w: the rod level) — plus the roll PID's u, which takes the rest. The total lift is
    then (1 + s_s/s_w)·s f_w: the descent is as slow as the weak module allows, the rod level.
    """
    shares = (share1, 1.0 - share1)
    s_w, s_s = shares[weak], shares[1 - weak]
    top = WEAK_MAX_FRAC[weak] * hi_n if weak_top_n is None else weak_top_n
    f_w = top + s_w * M_kg * (k_per_s * e_mps + ki_per_s2 * e_int_m)
    f_s = s_s * M_kg * (GRAVITY_MPS2 + a_z_mps2) + (u_n if weak == 1 else -u_n)
    f_floor = max(lo_n, STRONG_MIN_SHARE[1 - weak] * s_s * M_kg * GRAVITY_MPS2)
    f_w, f_s = min(top, max(lo_n, f_w)), min(hi_n, max(f_floor, f_s))
    return (f_s, f_w) if weak == 1 else (f_w, f_s)


def level_share(vehicle, module: int) -> float:
    """The fraction of the total thrust module `module` (0/1) carries with the rod level (`_split`): the rod's
    statics, (m_i + m₀/2)/M — module-2's m_i includes its C-frame, m₀ = frame + end-effector."""
    m = vehicle.mass
    centre = 0.5 * (m.frame_kg + m.end_effector_kg)
    own = m.module_kg + (m.cframe_kg if module == 1 else 0.0)
    return (own + centre) / (2 * m.module_kg + m.cframe_kg + 2 * centre)


def level_hover_fraction(vehicle, module: int) -> float:
    """The physical limit of a one-module thrust loss: the fraction s* of its thrust below which no strategy
    holds the vehicle level and stops its fall. Level needs f_s = (share_s/share_w) f_w, so the total lift is at
    most s f_max / share_w; it carries the weight M g only if s ≥ s* = share_w M g / f_max = (m_w + m₀/2) g / f_max
    (f_max: the module's four rotors). Default vehicle: module-1 0.554, module-2 0.564."""
    return level_share(vehicle, module) * vehicle.total_mass_kg * GRAVITY_MPS2 / vehicle.module_max_thrust_n


def level_impact_speed_mps(vehicle, module: int, fraction: float, drop_m: float, v0_mps: float = 0.0) -> float:
    """Below s*: the best level descent (the weak module at full thrust, the strong one matched) sinks at
    a = g − s f_max/(share_w M) (drag neglected), reaching the floor drop_m (m) lower at √(v₀² + 2 a h), m/s
    (v₀: sinking speed at the start, m/s); above s* (a ≤ 0) it can land at any chosen speed: returns v₀."""
    a = GRAVITY_MPS2 - fraction * vehicle.module_max_thrust_n / (level_share(vehicle, module) * vehicle.total_mass_kg)
    return math.sqrt(v0_mps * v0_mps + 2.0 * a * drop_m) if a > 0.0 else abs(v0_mps)


BLIND_SINK_LIMITS_MPS = (-1.0, 3.0)   # chosen: the start speed (down +) the blind plan accepts
BLIND_FRESH_MAX_S = 2.0               # chosen: an older last fresh estimate says nothing about now


def blind_start(t: float, last_fresh, z_default: float) -> tuple[float, float, float]:
    """(t0, z0, s0) of a blind descent starting at t: the last fresh estimate (t_f, z_f, v_z) carried to t at
    its vertical speed — the mocap hold before it flies level at the learned weight, so the speed stays —
    and that speed, down positive. The estimator's own prediction is no use here: it lets the speed decay,
    and a plan from rest had a vehicle sinking at 0.48 m/s reach the floor before the contact cue's window
    (the sweep, case 5032: the estimate said 0.99 m and at rest, the truth 0.83 m; tipped over)."""
    if last_fresh is None or not t - last_fresh[0] <= BLIND_FRESH_MAX_S:
        return (t, z_default, 0.0)
    t_f, z_f, v_z = last_fresh
    lo, hi = BLIND_SINK_LIMITS_MPS
    s0 = min(hi, max(lo, -v_z))
    return (t, z_f - s0 * (t - t_f), s0)


HOVER_SCALE_LIMITS = (0.8, 1.25)   # chosen: the learned hover thrust / the model's weight is trusted within these
HOVER_LEARN_PHASES = ("transfer", "track", "hold")   # closed-loop free flight after the take-off settled
HOVER_LEARN_AIRBORNE_S = 1.0       # … and the climb, from this long after lift-off (the lift-off ramp behind it)
# The estimate: the mean vertical thrust over the last HOVER_WINDOW_S of consecutive qualified ticks, less M times
# their mean vertical acceleration (from the heights), once they span HOVER_MIN_SPAN_S. Chosen. Before, a 1 s
# exponential average of the thrust alone: a transfer's quintic (≤ 1 m/s²) left it 1 % high, and a blind landing
# flown on it ran 27 cm behind its plan and dropped from there at the planned touchdown (SITL, mocap lost as a
# transfer ended).
HOVER_WINDOW_S, HOVER_MIN_SPAN_S = 1.0, 0.5
HOVER_FIT_EVERY_S = 0.1            # the estimate is refitted this often (≈ 40 µs a fit)
HOVER_END_S = 0.1                  # the speed at each end of the window: the height's slope over this long there


DESCENT_CONTACT_M = 0.015   # chosen: a descent at 0.7 m/s covers it in 20 ms — motors off at the feet's contact
# The last this far (the lower rod end above the ground point, m) both modules fly level: no yaw-damping tilt.
# A module still tilted at touchdown strikes the floor on one corner first at the lost module's MPC_LAND_SPEED:
# module-1 (rigid to the frame in pitch) kicked it to 4 rad/s about the rod and over its feet (SITL). Chosen
# (0.17 s at 0.6 m/s) from lock-step link cuts 3–6 s into the failsafe tests' flight (either module, every 0.2 s,
# seeds 3–6: 128 cases): 29 tipped without it, 8 with 0.1 m; seeds 3–4: 11 with 0.05 m, 7 with 0.15 m (0.1 m: 2);
# seeds 5–6: 6 with 0.08 m, 7 with 0.12 m (0.1 m: 6).
DESCENT_LEVEL_M = 0.10
# The descent's tilt also brakes the flown module's end across the rod: its end decelerated at this rate times its
# speed. The lost module's Land holds its own point (PX4, sitl/fc_land_hold.py), so the flown end was the one left
# sliding at touchdown. Chosen from the link-cut grid, circle, cuts at 6–8.8 s; tipped over, without / 0.5 / 1:
# seeds 3–4, of 32: 3 / 2 / 1; seeds 5–8, of 64: 6 / 4 / 3. Sweep seeds 5000/6000/8000 × 40: 1 / 1 / 2 (k = 1: 6009
# and 8026, both compound). Sweep seeds 7000/9000 × 40: 1 at 0 and at 1 (7004). The hover grid: 1 of 128 each. k = 2,
# measured only with the brake in the blind landing too: 4 of the 120 sweep flights.
DESCENT_BRAKE_PER_S = 1.0


def _line_fit(points) -> tuple[float, float]:
    """(mean t, slope) of the least-squares line through [(t, z)] (at least two distinct t)."""
    n = len(points)
    tm = sum(a for a, _ in points) / n
    zm = sum(z for _, z in points) / n
    stt = sum((a - tm) * (a - tm) for a, _ in points)
    return tm, sum((a - tm) * (z - zm) for a, z in points) / stt


class DescentLaws:
    """Mixin: the level-mode thrust laws (see the module docstring)."""

    def _descent_tick(self, t, inp):
        """One tick of the `descent` phase: touchdown (estimate, or the lower rod end at the floor) → disarm;
        else the level thrust pair, the yaw damped by a tilt above DESCENT_LEVEL_M; open-loop without mocap."""
        tilt = (0.0, 0.0)
        if inp.fresh and inp.state is not None and not self._descent_open_loop:
            if self._touchdown(t, inp):
                return self._to_disarm(t, "touchdown (coordinated descent)")
            # the lower rod end (a rolled rod's feet touch that much earlier, thrust still on: SITL 76°)
            low_end_m = inp.state.p_w[2] - self.vehicle.geometry.arm_length_m * abs(float(inp.state.R_wb[2, 1])) \
                - self._ground[2]
            if low_end_m < DESCENT_CONTACT_M:
                # Touchdown by height alone: this descent arrives at the lost module's MPC_LAND_SPEED
                # (≥ 0.6 m/s in PX4) and bounces, and thrust on the floor (the yaw-damping tilt) pitched
                # the vehicle over before it came to rest (SITL: 20° in 0.2 s).
                return self._to_disarm(t, "touchdown (coordinated descent): at the floor")
            if self._descent_stopped(t, float(inp.state.v_w[2]), low_end_m):
                return self._to_disarm(t, f"touchdown (coordinated descent): stopped sinking with the estimate "
                                          f"{low_end_m:.2f} m above the floor (the height estimate is off)")
            pair = self._descent_thrust(t, inp)
            if low_end_m >= DESCENT_LEVEL_M:
                tilt = self._yaw_damping_tilt(inp, pair, brake=True)
            if self._since(t) > self.cfg.failsafe.landing_timeout_s:
                return self._landing_timeout(t, inp)
        else:
            pair, done = self._blind_thrust(t, inp)
            if done:
                return self._to_disarm(t, "coordinated descent: predicted touchdown passed")
        return Output(self.phase, control="level", thrust_n=pair, tilt_rad=tilt)

    @staticmethod
    def _roll_of(s) -> tuple[float, float]:
        """The rod's roll about x_b (θ > 0: module-2's end higher) and its rate, from a state."""
        R, w = s.R_wb, s.omega_b
        if isinstance(R, np.ndarray) and isinstance(w, np.ndarray):   # floats (every tick): the same arithmetic
            r20, r21, r22 = R[2].tolist()
            w0, _, w2 = w.tolist()
        else:
            r20, r21, r22 = float(R[2][0]), float(R[2][1]), float(R[2][2])
            w0, w2 = float(w[0]), float(w[2])
        roll = math.asin(max(-1.0, min(1.0, r21)))
        return roll, (-r20 * w2 + r22 * w0) / max(0.2, math.cos(roll))

    def _start_roll_prediction(self, t):
        """The start of the roll model: roll and rate fitted (least squares) to the fresh rolls of the
        last ROLL_FIT_S — the filtered body rate is too noisy for it (SITL: 15°/s off), the fit's
        slope over 0.25 s is good to ≈ 0.5°/s."""
        h = self._roll_hist
        if len(h) < 5:
            self._roll_pred = None
            return
        ts = np.array([a for a, _ in h])
        rs = np.array([b for _, b in h])
        tm = ts.mean()
        var = float(((ts - tm) ** 2).sum())
        rate = float(((ts - tm) * (rs - rs.mean())).sum()) / var if var > 0 else 0.0
        roll = float(rs.mean()) + rate * (t - tm)
        # Commands already sent still act for the link latency plus the motor lag: their thrust
        # difference beyond the trim kicks the roll rate (SITL: ≈ 6°/s without this term).
        last, trim = self._last_thrust, self._trim_seen
        if last is not None and trim is not None:
            veh = self.vehicle
            L = veh.geometry.arm_length_m
            I = veh.mass.frame_inertia_kgm2[0] + 2 * veh.mass.module_kg * L * L
            delta = (last[1] - last[0]) - (trim[1] - trim[0])
            rate += (L / I) * delta * (veh.link.latency_s + veh.rotor.motor_time_constant_s)
        self._roll_pred = [roll, rate, t]

    def _learn_hover(self, inp) -> None:
        """hover_scale from the closed loop's vertical thrust in free flight (HOVER_WINDOW_S) — what the model
        misses (battery sag, payload, the thrust curve), as PX4's hover-thrust estimator learns MPC_THR_HOVER.
        The open-loop laws (mocap hold, blind landing, the descent's feed-forward) multiply by it. Learned from
        HOVER_LEARN_AIRBORNE_S after lift-off on: a mocap loss late in the climb of a plant 20 % stronger than the
        model had the blind landing fly the model's weight and climb to 4.4 m at 2.8 m/s (sweep case 5013)."""
        s, t, f = inp.state, inp.t_s, inp.vertical_thrust_n
        climbing = self.phase == "takeoff" and self._lifted_at is not None \
            and t - self._lifted_at >= HOVER_LEARN_AIRBORNE_S
        win = self._hover_win
        if f is None or not (climbing or self.phase in HOVER_LEARN_PHASES) or not inp.fresh or s is None:
            win.clear()                     # the window holds consecutive qualified ticks only
            self._hover_fit_t = -math.inf
            return
        win.append((t, f, float(s.p_w[2])))
        while t - win[0][0] > HOVER_WINDOW_S:
            win.popleft()
        t0 = win[0][0]
        if t - t0 < HOVER_MIN_SPAN_S or t - self._hover_fit_t < HOVER_FIT_EVERY_S:
            return
        self._hover_fit_t = t
        # The mean thrust less what the mean acceleration took, M Δv / Δt — exact whatever the acceleration did in
        # between (a quintic's is not linear). The speeds at the window's ends are slopes of lines fitted to the
        # height over HOVER_END_S there: the estimate's own speed (its noise ≈ 0.1–0.25 m/s in a hover), differenced,
        # left the hover thrust 0.6 % off in a hover, a quadratic fitted to the whole window's height 3 % in a
        # transfer (SITL; this way within 0.15 %). Not the model's drag at the mean speed: subtracted too, the
        # estimate moved 0.3 % away from the plant's in a transfer.
        head = [(a, z) for a, _, z in win if a <= t0 + HOVER_END_S]
        tail = [(a, z) for a, _, z in win if a >= t - HOVER_END_S]
        if len(head) < 3 or len(tail) < 3:  # ticks too sparse for the end speeds: keep the last estimate
            return
        (ta, va), (tb, vb) = _line_fit(head), _line_fit(tail)
        between = [thrust for a, thrust, _ in win if ta < a <= tb]
        hover_n = sum(between) / len(between) - self.vehicle.total_mass_kg * (vb - va) / (tb - ta)
        lo, hi = HOVER_SCALE_LIMITS
        self.hover_scale = min(hi, max(lo, hover_n / self.vehicle.weight_n))

    def _blind_speed_change(self) -> tuple[float, float, float]:
        """(s0, sign, t_acc) of the plan: from the start's sink speed s0 to blind_descent_mps at blind_accel_mps2
        — sign +1 speeds the sink up (thrust M(g − a)), −1 brakes it (M(g + a)) — taking t_acc s."""
        fs = self.cfg.failsafe
        s0, v = self._blind[2], fs.blind_descent_mps
        return s0, (1.0 if s0 <= v else -1.0), abs(v - s0) / fs.blind_accel_mps2

    def _blind_profile(self, t) -> tuple[float, float, float, float]:
        """The open-loop descent's plan at time t (s): (τ since its start, s; predicted touchdown τ, s;
        the drop h, m; the predicted height left above the ground point, m). The sink goes from s0 to v_d
        at a (one constant-acceleration phase), then stays at v_d."""
        fs = self.cfg.failsafe
        t0, z0 = self._blind[0], self._blind[1]
        tau = t - t0
        a, v = fs.blind_accel_mps2, fs.blind_descent_mps
        s0, sign, t_acc = self._blind_speed_change()
        h = max(0.0, z0 - float(self._ground[2]))
        d_acc = 0.5 * (s0 + v) * t_acc
        if h > d_acc:
            t_touch = t_acc + (h - d_acc) / v
        elif sign > 0:                   # the floor within the speed-up: s0 τ + ½ a τ² = h
            t_touch = (-s0 + math.sqrt(s0 * s0 + 2.0 * a * h)) / a
        else:                            # within the braking: s0 τ − ½ a τ² = h (its first root)
            t_touch = (s0 - math.sqrt(max(0.0, s0 * s0 - 2.0 * a * h))) / a
        dist = s0 * tau + sign * 0.5 * a * tau * tau if tau < t_acc else d_acc + v * (tau - t_acc)
        return tau, t_touch, h, max(0.0, h - dist)

    def _blind_contact(self, t, inp) -> str:
        """Ground contact without mocap: "" or the cue that fired. Within the contact window of the
        predicted touchdown (CONTACT_WINDOW_M + CONTACT_WINDOW_FRAC × the drop), module-1's gyro above
        CONTACT_RATE_RAD_S or a module CONTACT_TILT_RAD off level (both from the modules' own telemetry,
        which needs no mocap). A real landing gear would add a load cell; the predicted time stays the
        fallback (thrust fades after it)."""
        s = inp.state if inp is not None else None
        if s is None or not self._near_ground(t):
            return ""
        rate = float(np.linalg.norm(s.omega_b))
        if rate > CONTACT_RATE_RAD_S:
            return f"module-1 rate {math.degrees(rate):.0f}°/s"
        for i, R in enumerate((s.R_w1, s.R_w2)):
            tilt = math.acos(max(-1.0, min(1.0, float(R[2, 2]))))
            if tilt > CONTACT_TILT_RAD + abs(self._tilt_sent[i]):      # beyond the tilt we asked for
                return f"module{i + 1} {math.degrees(tilt):.0f}° off level"
        return ""

    def _near_ground(self, t) -> bool:
        """Within the contact window of the blind descent's predicted touchdown."""
        if self._blind is None:
            return False
        _, _, h, left = self._blind_profile(t)
        return left <= CONTACT_WINDOW_M + CONTACT_WINDOW_FRAC * h

    def _blind_thrust(self, t, inp=None) -> tuple[tuple[float, float], bool]:
        """Open-loop level descent: total M(g − a) until v_d, then M g, less the vehicle's linear drag at
        the planned speed (vehicle aero.drag_n_per_mps: without it the descent slowed to 0.34 m/s from
        1 m and reached the ground 0.3 s after the predicted touchdown, thrust already fading — SITL);
        fading to zero over blind_margin_s after the predicted touchdown; (pair, done)."""
        fs, M = self.cfg.failsafe, self.vehicle.total_mass_kg
        tau, t_touch, _, _ = self._blind_profile(t)
        s0, sign, t_acc = self._blind_speed_change()
        v = fs.blind_descent_mps
        total = M * (GRAVITY_MPS2 - sign * fs.blind_accel_mps2) if tau < t_acc else M * GRAVITY_MPS2
        ramp = min(1.0, max(0.0, tau) / t_acc) if t_acc > 0.0 else 1.0
        v_plan = s0 + (v - s0) * ramp if tau <= t_touch else 0.0
        total -= self.vehicle.aero.drag_n_per_mps * v_plan    # the drag pushes up while descending
        total *= self.hover_scale                     # the model's newtons → what the closed loop learned they take
        if tau > t_touch and fs.blind_margin_s > 0:   # past the predicted touchdown: thrust fades to zero
            total *= max(0.0, 1.0 - (tau - t_touch) / fs.blind_margin_s)
        return self._blind_pair(t, total, inp), tau > t_touch + fs.blind_margin_s

    def _split(self, total_n: float, inp=None) -> tuple[float, float]:
        """Total thrust (N) shared so that two level modules make no roll torque: the statics of the rod
        (MODEL.md bodies). Each module carries its own mass, module-2 also the C-frame, and the frame and
        EE (their centre of mass on O_b) load both hinges equally; every body accelerating with the same
        vertical a, f_i = (m_i + m_0/2)(g + a), i.e. f_i = total (m_i + m_0/2)/M. Default vehicle:
        0.4955 / 0.5045, f₂ − f₁ = m_c g = 0.039 N at hover. The closed loop's trim (inputs.trim_thrust_n)
        is no measure of it: it flies the modules tilted against the frame and lets the C-frame pitch
        (SITL: 0.021 N) — flown level, that trim rolled the rod at 9.5°/s² (12° by touchdown from 0.5 m)."""
        m = self.vehicle.mass
        centre = 0.5 * (m.frame_kg + m.end_effector_kg)
        share1 = (m.module_kg + centre) / (2 * m.module_kg + m.cframe_kg + 2 * centre)
        return (share1 * total_n, (1.0 - share1) * total_n)

    def _blind_pair(self, t, total_n: float, inp) -> tuple[float, float]:
        """Level thrusts without mocap: the trimmed split, plus a roll correction flown on a model.

        The rod's roll is unobservable from the modules (both hinges turn about x), so it is
        predicted from I θ̈ = L δ (δ = f₂ − f₁ beyond the trim), started from the last fresh estimate,
        and braked to zero with δ = −(I/L)(ω_n² θ̂ + 1.6 ω_n θ̂̇) — "land on prediction". Without it
        the roll rate at the loss carried on (SITL: 7°/s, 28° at touchdown)."""
        f1, f2 = self._split(total_n, inp)
        rp = self._roll_pred
        if rp is None or total_n <= 0.0:
            return (f1, f2)
        veh = self.vehicle
        L = veh.geometry.arm_length_m
        I = veh.mass.frame_inertia_kgm2[0] + 2 * veh.mass.module_kg * L * L
        wn = self.cfg.failsafe.roll_bandwidth_rad_s
        roll, rate, t_prev = rp
        delta = -(I / L) * (wn * wn * roll + 1.6 * wn * rate)
        delta = max(-0.2 * total_n, min(0.2 * total_n, delta))
        dt = min(0.1, max(0.0, t - t_prev))
        rate += (L / I) * delta * dt
        roll += rate * dt
        self._roll_pred = [roll, rate, t]
        lo, hi = veh.module_min_thrust_n, veh.module_max_thrust_n
        return (min(hi, max(lo, f1 - 0.5 * delta)), min(hi, max(lo, f2 + 0.5 * delta)))

    def _descent_thrust(self, t, inp) -> tuple[float, float]:
        """Coordinated descent with one module out of our hands (lost link, or it left offboard).

        Both modules level. The nominal thrust f_n = ½ s M(g + k(−v_d − v_z)) is what a module that still
        hears us should make (s: the learned hover_scale). The rod's roll θ (rotation about x_b; θ > 0:
        module-2's end higher) obeys I θ̈ = L (f₂ − f₁) (MODEL.md τx = L(t₂z − t₁z)), and the lost module's
        thrust is its own (PX4 Land), so the module we still fly keeps the rod level with a PID on θ:
        f_r = f_n ± (I/L)(k_p θ + k_d θ̇ + k_i ∫θ) — it gives up the descent-rate control to stay
        upright when the two differ (vertical speed then follows the lost module's Land thrust).
        """
        fs, M, veh = self.cfg.failsafe, self.vehicle.total_mass_kg, self.vehicle
        s = inp.state
        L = veh.geometry.arm_length_m
        f_n = 0.5 * M * self.hover_scale * (GRAVITY_MPS2 + fs.descent_gain_per_s * (-self.cfg.landing.descent_mps
                                                                                      - float(s.v_w[2])))
        R = s.R_wb
        q_z = max(-1.0, min(1.0, float(R[2, 1])))            # rod direction y_b, its z component
        roll = math.asin(q_z)
        w = s.omega_b
        roll_rate = (-R[2, 0] * w[2] + R[2, 2] * w[0]) / max(0.2, math.cos(roll))
        dt = min(0.1, max(0.0, t - self._t_prev))
        self._t_prev = t
        wn = fs.roll_bandwidth_rad_s
        I = veh.mass.frame_inertia_kgm2[0] + 2 * veh.mass.module_kg * L * L
        self._roll_i = max(-0.5, min(0.5, self._roll_i + roll * dt))
        u = (I / L) * (wn * wn * roll + 1.6 * wn * roll_rate + 0.3 * wn ** 3 * self._roll_i)
        lo, hi = veh.module_min_thrust_n, veh.module_max_thrust_n
        f_n = min(hi, max(lo, f_n))
        if self._both_flown and self._weak is not None:   # one module short of thrust: see weak_module_pair
            v_z = float(s.v_w[2])
            a_z = self._vertical_accel(t, v_z, dt)
            e = -self.cfg.landing.descent_mps - v_z
            self._vz_i = max(-VZ_I_MAX_MS, min(0.0, self._vz_i + e * dt))
            return weak_module_pair(self._weak, level_share(veh, 0), M, a_z, e, self._vz_i, u, lo, hi,
                                    VZ_KP_PER_S, VZ_KI_PER_S2)
        if self._both_flown:                # both ours: the sum holds the speed, the difference the roll
            # Roll before altitude: the mean gives way so that both f_n ± u/2 fit in [lo, hi] — a module
            # clipped at full thrust would otherwise take the difference, and the rod rolls on (SITL).
            h = min(0.5 * abs(u), 0.5 * (hi - lo))
            f_n = min(hi - h, max(lo + h, f_n))
            return (min(hi, max(lo, f_n + 0.5 * u)), min(hi, max(lo, f_n - 0.5 * u)))
        f_r = min(hi, max(lo, f_n + (u if self._lost == 1 else -u)))
        return (f_r, f_n) if self._lost == 1 else (f_n, f_r)

    def _vertical_accel(self, t, v_z, dt) -> float:
        """The vertical acceleration (m/s², z up): the estimate's v_z differenced, low-passed over ACCEL_TAU_S."""
        prev = self._az
        if prev is None or dt <= 0.0:
            self._az = [v_z, 0.0] if prev is None else prev
            return self._az[1]
        a = prev[1] + ((v_z - prev[0]) / dt - prev[1]) * min(1.0, dt / ACCEL_TAU_S)
        self._az = [v_z, a]
        return a

    def _roll_integral_from(self, pair) -> float:
        """The roll PID's integral (rad·s) whose term gives f₂ − f₁ = pair's difference (N): the descent on
        both modules starts where the closed loop left the thrust difference, not from zero — one module
        short of thrust needed ≈ 1.3 N more, which the PI built up only after 20° of roll (SITL, module-2 × 0.6)."""
        if pair is None or not all(math.isfinite(f) for f in pair):
            return 0.0
        veh, wn = self.vehicle, self.cfg.failsafe.roll_bandwidth_rad_s
        L = veh.geometry.arm_length_m
        I = veh.mass.frame_inertia_kgm2[0] + 2 * veh.mass.module_kg * L * L
        # (f₁, f₂) = (f_n + u/2, f_n − u/2) with u ∋ (I/L)·0.3 ω_n³ ∫θ
        return max(-0.5, min(0.5, -(float(pair[1]) - float(pair[0])) / ((I / L) * 0.3 * wn ** 3)))

    def _yaw_damping_tilt(self, inp, pair, brake: bool = False) -> tuple[float, float]:
        """Coordinated descent: damp the vehicle's yaw with the module we still fly.

        Neither module can yaw the vehicle by itself (each FC projects out its constrained axis), and
        level modules make no τz = L(t₁ₓ − t₂ₓ) (MODEL.md): an undamped yaw spun up to 150°/s in the
        SITL and tipped the vehicle at touchdown. The remaining module tilts about its y axis so that
        t_ix = ±τz_d / L with τz_d = −I_z k ω_z (k = roll_bandwidth/2), at most ±15°.
        brake (the descent, mocap fresh): plus −k_b u / (1/M + L²/I_z), u its end's speed along x_b — a force
        there accelerates that end at (1/M + L²/I_z) per N; k_b = DESCENT_BRAKE_PER_S. Not without mocap: the
        prediction's speed is no measurement (sweep case 5035 tipped over with the brake in the blind landing).
        """
        veh, s = self.vehicle, inp.state
        L = veh.geometry.arm_length_m
        I_z = veh.mass.frame_inertia_kgm2[2] + 2 * veh.mass.module_kg * L * L
        w_z = float((s.R_wb @ s.omega_b)[2])                 # yaw rate in the world
        tau = -I_z * 0.5 * self.cfg.failsafe.roll_bandwidth_rad_s * w_z
        # The module we still fly; both ours (a thrust loss): module-2, whose C-frame hinge lets it pitch
        # alone — module-1 pitches with the frame, and tilted 15° at low thrust it pitched the frame to
        # 28° by the floor and tipped it over its feet (SITL, module-2 × 0.5).
        r = 1 if getattr(self, "_both_flown", False) and self.phase == "descent" else 1 - self._lost
        f = max(pair[r], 1e-3)
        sign = 1.0 if r == 0 else -1.0                       # τz = L t₁ₓ, or −L t₂ₓ
        t_x = sign * tau / L
        if brake:                                            # module-1 at y_b = −L, module-2 at +L (MODEL.md)
            y_end = -L if r == 0 else L
            R, w = s.R_wb, s.omega_b
            v_end = s.v_w + R @ np.array([-w[2] * y_end, 0.0, w[0] * y_end])     # v + R (ω × (0, y, 0))
            u = float(R[:, 0] @ v_end)
            t_x -= DESCENT_BRAKE_PER_S * u / (1.0 / veh.total_mass_kg + L * L / I_z)
        tilt = math.asin(max(-0.26, min(0.26, t_x / f)))
        return (tilt, 0.0) if r == 0 else (0.0, tilt)
