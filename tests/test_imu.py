"""The module FC's attitude estimate model (famdq_sitl.imu): seeded, the stated noise and bias."""

import math

import numpy as np

from famdq_link.frames import rot_x, rot_z, rotation_angle
from famdq_sitl.imu import ImuModel, ImuSpec


def run(imu, n, R=None, w=None, dt=0.004):
    R = rot_z(0.3) @ rot_x(0.2) if R is None else R
    w = np.array([0.1, -0.2, 0.3]) if w is None else w
    out = [imu.sample(R, w, dt) for _ in range(n)]
    return R, w, out


def test_noise_off_is_truth():
    R, w, out = run(ImuModel(noise=False), 10)
    assert all(np.array_equal(r, R) and np.array_equal(v, w) for r, v in out)


def test_seeded_and_repeatable():
    _, _, a = run(ImuModel(seed=4), 300)
    _, _, b = run(ImuModel(seed=4), 300)
    _, _, c = run(ImuModel(seed=5), 300)
    assert all(np.array_equal(x[1], y[1]) and np.array_equal(x[0], y[0]) for x, y in zip(a, b))
    assert not np.array_equal(a[-1][1], c[-1][1])


def test_gyro_noise_and_bias_match_the_spec():
    spec = ImuSpec()
    imu = ImuModel(seed=1, spec=spec)
    R, w, out = run(imu, 20000)
    err = np.array([v for _, v in out]) - w
    # white part: std per axis ≈ σ_n (the bias walks by only ~1e-4·√80 s over the run)
    assert np.allclose(err.std(axis=0), spec.gyro_noise_rad_s, rtol=0.05)
    # residual bias: of the stated class (≤ 4σ), and constant-ish over the run
    assert np.all(np.abs(err.mean(axis=0)) < 4 * spec.gyro_bias_rad_s + 5 * spec.gyro_bias_walk_rad_s_sqrt_s * math.sqrt(80))


def test_attitude_error_is_small_correlated_and_of_the_stated_size():
    spec = ImuSpec()
    imu = ImuModel(seed=2, spec=spec)
    R, w, out = run(imu, 50000)                          # 200 s ≫ the 2 s correlation time
    ang = np.array([rotation_angle(r, R) for r, _ in out])
    sigma_total = math.sqrt(2 * spec.tilt_error_rad ** 2 + spec.heading_error_rad ** 2)
    assert ang.max() < 5 * sigma_total
    assert 0.5 * sigma_total < math.sqrt(np.mean(ang ** 2)) < 1.5 * sigma_total
    # correlated: consecutive samples differ far less than the error itself
    assert np.median(np.abs(np.diff(ang))) < 0.05 * sigma_total


def test_float_path_draws_the_same_estimate_as_the_array_path():
    """sample_lists (the FC's 250 Hz path) and sample give the same estimate for the same seed and inputs."""
    a, b = ImuModel(seed=11), ImuModel(seed=11)
    R, w = rot_z(0.3) @ rot_x(0.2), np.array([0.1, -0.2, 0.3])
    for _ in range(600):                      # across a noise block and many slow-error updates
        Ra, wa = a.sample(R, w, 0.004)
        Rb, wb = b.sample_lists(R.tolist(), w.tolist(), 0.004)
        assert type(Rb) is list and np.array_equal(Ra, np.array(Rb)) and np.array_equal(wa, np.array(wb))
    off = ImuModel(noise=False)
    Rl, wl = R.tolist(), w.tolist()
    assert off.sample_lists(Rl, wl, 0.004) == (Rl, wl)
