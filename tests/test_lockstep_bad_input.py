"""Bad input on the wire during a lock-step flight on the MuJoCo plant (issue 4, "Show").

One hover flight; during the hover both module ports get, in both directions, random bytes,
truncated and bit-flipped copies of the real frames just sent, well-formed frames from an unknown
system id (7) and NaN-filled messages from the right system id. The flight completes with the
hover's position bound, the central controller never acts on any of it (no failsafe, its view of
each module's attitude and arming stays the truth), and the refusal counters of the central
ModuleLinks and of the emulated FCs show the counts.
"""

from dataclasses import replace

import numpy as np
import pytest

from famdq_link.flight_config import load_flight_config
from famdq_link.link.module_link import COMPANION_SYSTEM_ID
from famdq_sitl import faults as F
from famdq_sitl.lockstep import LockstepSim
from famdq_sitl.scenario import scenario_from_dict

T0, T1, PERIOD = 5.6, 9.0, 0.05          # injection window (inside the hover: track 5.4 → 9.4 s) and period, s
HOVER_BOUND_M = 0.03                     # the clean lock-step hover's bound (tests/test_lockstep.py)
KINDS_UP = ("random", "truncated", "flipped", "foreign_heartbeat", "foreign_attitude", "foreign_disarmed",
            "nan_attitude")
KINDS_DOWN = ("random", "truncated", "flipped", "nan_setpoint", "setpoint_not_for_us", "disarm_not_for_us")


def short_config():
    base = load_flight_config()
    return replace(base, takeoff=replace(base.takeoff, altitude_m=0.5, climb_mps=0.5, settle_s=0.5))


def hover(seed=4):
    return scenario_from_dict({"name": "bad-input", "seed": seed, "duration_s": 16.0,
                               "window": {"relative_to": "mission", "start_s": 0.2, "end_s": 3.8},
                               "mission": {"kind": "hover", "point_m": [0.0, 0.0, 0.5], "duration_s": 4.0}})


def _maker(kind, rng, sysid):
    """A callable(tap) -> bytes making one bad packet of `kind` at injection time."""
    foreign, own = F.encoder(7), F.encoder(sysid)
    central = F.encoder(COMPANION_SYSTEM_ID, 191)
    real = lambda tap: tap.recent[-1] if tap.recent else F.heartbeat_armed_offboard(own)  # noqa: E731
    return {
        "random": lambda tap: F.random_bytes(rng, int(rng.integers(1, 80))),
        "truncated": lambda tap: F.truncated(real(tap), rng),
        "flipped": lambda tap: F.bit_flipped(real(tap), rng),
        "foreign_heartbeat": lambda tap: F.heartbeat_armed_offboard(foreign),
        "foreign_disarmed": lambda tap: F.heartbeat_disarmed_land(foreign),
        "foreign_attitude": lambda tap: F.attitude_quaternion(foreign),        # upside down
        "nan_attitude": lambda tap: F.nan_attitude_quaternion(own),
        "nan_setpoint": lambda tap: F.set_attitude_target(central, sysid, q=(np.nan,) * 4, thrust=np.nan),
        "setpoint_not_for_us": lambda tap: F.set_attitude_target(central, 7, thrust=1.0),
        "disarm_not_for_us": lambda tap: F.command_disarm(central, 7),
    }[kind]


@pytest.fixture(scope="module")
def flight():
    sim = LockstepSim(hover(), flight_config=short_config())
    rng = np.random.default_rng(20261213)
    taps, sent = {}, {}
    for i in range(2):
        for toward, kinds in (("central", KINDS_UP), ("fc", KINDS_DOWN)):
            tap = F.EndpointTap(sim, i, toward=toward)
            taps[(i, toward)] = tap
            n = {k: 0 for k in kinds}
            for j, t in enumerate(np.arange(T0, T1, PERIOD)):
                kind = kinds[j % len(kinds)]
                tap.schedule(float(t) + 0.001 * i, _maker(kind, rng, i + 1))
                n[kind] += 1
            sent[(i, toward)] = n
    log = F.TruthLog(sim)
    errors, lies = [], []

    def watch(s):                    # what the controller believes vs the truth, every tick
        out = s.controller.last_output
        if s.controller.phase == "track" and out is not None and out.reference is not None:
            errors.append(float(np.linalg.norm(s.truth.p_w[4] - out.reference.p_w)))
        for k, link in enumerate(s.module_links):
            att = link.attitude
            if att is not None and (not np.all(np.isfinite(att.R_wi)) or att.R_wi[2, 2] < 0.5):
                lies.append((s.t_s, k, "attitude"))
            if T0 <= s.t_s <= T1 + 0.5 and not (link.armed and link.in_offboard and s.fcs[k].armed):
                lies.append((s.t_s, k, "armed/offboard"))   # both stay armed in offboard through the injection
    sim.hooks.on_controller_tick.append(watch)
    for _ in range(int(sim.scenario.duration_s / sim.dt_s)):
        sim.step()
        if sim.controller.finished or sim.truth.crashed:
            break
    yield sim, taps, sent, log, errors, lies
    sim.close()


def test_the_flight_completes_within_the_hover_bound(flight):
    sim, taps, sent, log, errors, _ = flight
    c = sim.controller
    assert c.phase == "done" and c.mission_completed, [e.text for e in c.events]
    assert c.supervisor.failsafes == []
    assert not sim.truth.crashed and sim.plant.truth().on_ground and not any(fc.armed for fc in sim.fcs)
    assert len(errors) > 300 and max(errors) < HOVER_BOUND_M, max(errors)
    for tap in taps.values():                           # everything scheduled went on the wire during the hover
        assert tap.injected["packets"] == len(np.arange(T0, T1, PERIOD))


def test_the_central_controller_never_acts_on_them(flight):
    sim, _, _, _, _, lies = flight
    c = sim.controller
    assert lies == []
    phases = [e.text for e in c.events if e.kind == "phase"]
    assert not any("descent" in p or "blind" in p or "hold" in p for p in phases), phases
    assert c.counters["nonfinite_refused"] == 0 and c.counters["link_errors"] == 0


def test_the_module_links_count_what_they_refused(flight):
    sim, _, sent, _, _, _ = flight
    for i, link in enumerate(sim.module_links):
        n, cnt = sent[(i, "central")], link.counters
        foreign = n["foreign_heartbeat"] + n["foreign_attitude"] + n["foreign_disarmed"]
        assert cnt.get("foreign", 0) >= foreign, cnt
        assert cnt.get("nonfinite", 0) == n["nan_attitude"], cnt
        assert cnt.get("bad_frame", 0) >= n["truncated"] + n["flipped"], cnt


def test_the_module_fcs_count_what_they_refused(flight):
    sim, _, sent, _, _, _ = flight
    for i, fc in enumerate(sim.fcs):
        n, cnt = sent[(i, "fc")], fc.counters
        assert cnt["rx_nonfinite"] == n["nan_setpoint"], cnt
        assert cnt["rx_not_for_us"] >= n["setpoint_not_for_us"] + n["disarm_not_for_us"], cnt
        assert cnt["rx_bad_crc"] + cnt["rx_bad_data"] >= n["truncated"] + n["flipped"], cnt
        assert cnt["failsafe_offboard_loss"] == 0 and cnt["rx_setpoints"] > 800
