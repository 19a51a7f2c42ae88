"""Run metrics: max and RMS against hand-computed values, window respected, attitude error axes."""

import math

import numpy as np

from famdq_link.frames import rot_x, rot_z
from famdq_sitl.metrics import RunMetrics


def test_position_max_rms_and_window():
    m = RunMetrics("t", 0, (1.0, 2.0))
    I = np.eye(3)
    m.add_tracking(0.5, [9, 9, 9], [0, 0, 0], I, I)        # outside the window: ignored
    m.add_tracking(1.0, [0.03, -0.04, 0.0], [0, 0, 0], I, I)
    m.add_tracking(2.0, [0.0, 0.0, 0.0], [0, 0, 0], I, I)
    j = m.to_json()
    assert j["position_error_max_m"] == [0.03, 0.04, 0.0]
    assert math.isclose(j["position_error_rms_m"][1], math.sqrt(0.04**2 / 2), rel_tol=1e-3)
    assert j["window_samples"] == 2


def test_attitude_error_is_per_axis_degrees():
    m = RunMetrics("t", 0, (0.0, 1.0))
    m.add_tracking(0.5, [0, 0, 0], [0, 0, 0], rot_x(math.radians(1.0)), np.eye(3))
    m.add_tracking(0.6, [0, 0, 0], [0, 0, 0], rot_z(math.radians(-2.0)), np.eye(3))
    j = m.to_json()
    assert np.allclose(j["attitude_error_max_deg"], [1.0, 0.0, 2.0], atol=1e-6)
    for key in ("scenario", "seed", "sim_time_s", "wall_time_s", "real_time_factor", "completed", "crashed",
                "failsafes", "fixture"):
        assert key in j
