"""sitl/mocap_emu.py: cadence, latency, noise statistics, dropouts, faults, repeatability."""

import math

import numpy as np
import pytest

from famdq_link.clock import SimClock
from famdq_link.frames import logm_so3, quat_to_rot, rot_y, rot_z, rotation_angle
from famdq_link.mocap.memory_source import MemorySource
from famdq_sitl.mocap_emu import MocapEmulator, MocapFault


def truth_at(t):
    """A vehicle on a 1 m circle, yawing with it; the EE pitched 0.3 rad."""
    p = np.array([math.cos(t), math.sin(t), 1.0])
    R = rot_z(t)
    return {"frame": (p, R), "module1": (p + [0, 0.3, 0], R), "end_effector": (p, R @ rot_y(0.3))}


def test_latency_and_stamps_without_noise():
    emu = MocapEmulator(rate_hz=100, latency_s=0.004, noise_pos_m=0, noise_rot_rad=0)
    f = emu.sample(0.25, truth_at(0.25))
    assert f.t_capture_s == 0.25 and f.t_received_s == pytest.approx(0.254)
    assert f.frame_number == 25
    s = f.bodies["end_effector"]
    np.testing.assert_allclose(s.p_w, truth_at(0.25)["end_effector"][0], atol=1e-15)
    np.testing.assert_allclose(quat_to_rot(s.q_wb), truth_at(0.25)["end_effector"][1], atol=1e-12)
    assert s.valid


def test_capture_cadence():
    emu = MocapEmulator(rate_hz=240)
    ts = emu.capture_times(0.0, 1.0)
    assert len(ts) == 240 and ts[0] == pytest.approx(1 / 240) and ts[-1] == pytest.approx(1.0)
    # A 1 kHz stepping loop over [0, 1] s sees exactly one due() per capture instant (k = 0..240).
    n = sum(emu.due(i * 0.001) for i in range(0, 1001))
    assert n == 241


def test_noise_statistics_match_the_configured_sigma():
    emu = MocapEmulator(rate_hz=240, noise_pos_m=0.002, noise_rot_rad=0.01, seed=3)
    dp, dr = [], []
    for k in range(2000):
        t = k / 240
        tr = truth_at(t)
        s = emu.sample(t, tr).bodies["frame"]
        dp.append(s.p_w - tr["frame"][0])
        dr.append(logm_so3(quat_to_rot(s.q_wb) @ tr["frame"][1].T))
    dp, dr = np.array(dp), np.array(dr)
    # 2000 samples: the sample σ is within ±7 % of σ with overwhelming probability (≈ 5 σ_σ).
    np.testing.assert_allclose(dp.std(axis=0), 0.002, rtol=0.07)
    np.testing.assert_allclose(dr.std(axis=0), 0.01, rtol=0.07)
    assert np.all(np.abs(dp.mean(axis=0)) < 0.002 * 0.12)


def test_seeded_and_independent_of_call_pattern():
    a = MocapEmulator(seed=7)
    b = MocapEmulator(seed=7)
    c = MocapEmulator(seed=8)
    fa = a.sample(0.5, truth_at(0.5))
    for k in range(10):  # b is asked for other frames first
        b.sample(k / 240, truth_at(k / 240))
    fb = b.sample(0.5, truth_at(0.5))
    fc = c.sample(0.5, truth_at(0.5))
    np.testing.assert_array_equal(fa.bodies["frame"].p_w, fb.bodies["frame"].p_w)
    assert not np.array_equal(fa.bodies["frame"].p_w, fc.bodies["frame"].p_w)


def test_dropouts_and_untracked_bodies():
    emu = MocapEmulator(dropouts=[(1.0, 1.5)], body_dropouts={"module1": [(2.0, 2.1)]})
    assert emu.sample(0.99, truth_at(0.99)) is not None
    assert emu.sample(1.0, truth_at(1.0)) is None
    assert emu.sample(1.49, truth_at(1.49)) is None
    assert emu.sample(1.5, truth_at(1.5)) is not None
    f = emu.sample(2.05, truth_at(2.05))
    assert not f.bodies["module1"].valid and f.bodies["frame"].valid
    assert f.pose("module1") is None


def test_freeze_repeats_the_last_output_exactly():
    emu = MocapEmulator(faults=[MocapFault("freeze", 1.0, 2.0, body="frame")])
    f1 = emu.sample(1.0, truth_at(1.0))
    f2 = emu.sample(1.5, truth_at(1.5))
    f3 = emu.sample(2.0, truth_at(2.0))
    np.testing.assert_array_equal(f1.bodies["frame"].p_w, f2.bodies["frame"].p_w)
    np.testing.assert_array_equal(f1.bodies["frame"].q_wb, f2.bodies["frame"].q_wb)
    assert not np.array_equal(f1.bodies["module1"].p_w, f2.bodies["module1"].p_w)  # others move on
    assert np.linalg.norm(f3.bodies["frame"].p_w - truth_at(2.0)["frame"][0]) < 0.01


def test_jump_offsets_position_and_attitude():
    off = (0.5, 0.0, -0.2)
    emu = MocapEmulator(noise_pos_m=0, noise_rot_rad=0,
                        faults=[MocapFault("jump", 3.0, offset_m=off, offset_rot_rad=(0, 0, 0.4))])
    before = emu.sample(2.9, truth_at(2.9)).bodies["frame"]
    after = emu.sample(4.0, truth_at(4.0)).bodies["frame"]
    np.testing.assert_allclose(before.p_w, truth_at(2.9)["frame"][0], atol=1e-15)
    np.testing.assert_allclose(after.p_w - truth_at(4.0)["frame"][0], off, atol=1e-12)
    assert rotation_angle(quat_to_rot(after.q_wb), truth_at(4.0)["frame"][1]) == pytest.approx(0.4, abs=1e-9)


def test_bad_configuration_is_refused():
    with pytest.raises(ValueError, match="rate_hz"):
        MocapEmulator(rate_hz=0)
    with pytest.raises(ValueError, match="dropouts"):
        MocapEmulator(dropouts=[(2.0, 1.0)])
    with pytest.raises(ValueError, match="freeze"):
        MocapFault("melt", 0.0, 1.0)


def test_lock_step_delivery_through_memory_source():
    clock = SimClock()
    emu = MocapEmulator(rate_hz=100, latency_s=0.0125, body_dropouts={})
    src = MemorySource(clock, body_names=("frame", "module1", "module2", "end_effector"))
    src.start()
    seen = []
    for i in range(0, 201):  # 1 kHz for 0.2 s
        clock.set(i * 0.001)
        t = clock.now_s()
        if emu.due(t):
            src.schedule(emu.sample(t, truth_at(t)))
        f = src.latest()
        if f is not None:
            seen.append((t, f.t_capture_s))
    # The first frame (captured at 0 s) arrives at 0.0125 s, seen at the 0.013 s step;
    # ages stay in [latency, latency + period).
    assert seen[0] == (pytest.approx(0.013), 0.0)
    ages = [t - tc for t, tc in seen]
    assert min(ages) >= 0.0125 - 1e-9 and max(ages) < 0.0125 + 0.01 + 1e-9
    assert src.stats.frames == 19 and src.stats.dropped == 0 and src.pending == 2  # 0.19, 0.2 in flight
    assert src.stats.invalid == 19  # module2 is configured but never in the truth
    assert src.stats.last_rate_hz == pytest.approx(100, rel=1e-6)
    src.close()


def test_memory_source_counts_gaps_and_ignores_stale_frames():
    emu = MocapEmulator(rate_hz=100, dropouts=[(0.05, 0.08)])
    src = MemorySource()
    for k in range(11):
        f = emu.sample(k / 100, truth_at(k / 100))
        if f is not None:
            src.push(f)
    assert src.stats.frames == 8 and src.stats.dropped == 3
    src.push(emu.sample(0.02, truth_at(0.02)))  # older than the latest: ignored
    assert src.latest().frame_number == 10 and src.stats.rejected == 1


def test_truth_as_rotation_or_quaternion_gives_the_same_frame():
    from famdq_link.frames import rot_to_quat, rot_x

    emu = MocapEmulator(seed=5)
    rng = np.random.default_rng(2)
    for k in range(50):
        # Cover every branch of the matrix → quaternion conversion, 180° turns included.
        R = rot_z(rng.uniform(-4, 4)) @ rot_y(rng.uniform(-4, 4)) @ rot_x(rng.uniform(-4, 4))
        if k < 3:
            R = [rot_x(math.pi), rot_y(math.pi), rot_z(math.pi)][k]
        p = rng.normal(size=3)
        a = emu.sample(k / 240, {"b": (p, R)}).bodies["b"]
        b = emu.sample(k / 240, {"b": (p, rot_to_quat(R))}).bodies["b"]
        np.testing.assert_allclose(a.p_w, b.p_w, atol=1e-15)
        assert rotation_angle(quat_to_rot(a.q_wb), quat_to_rot(b.q_wb)) < 1e-9
        assert a.q_wb[0] >= 0 and abs(np.linalg.norm(a.q_wb) - 1) < 1e-12
    with pytest.raises(ValueError, match="3×3 rotation or a quaternion"):
        emu.sample(0.0, {"b": (p, np.eye(2))})
