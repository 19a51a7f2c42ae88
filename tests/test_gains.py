"""The gains file (famdq_link.gains): loads, and every bad file fails naming file, line and key."""

import math
import re

import pytest

from famdq_link.config import ConfigError
from famdq_link.gains import DEFAULT_GAINS_FILE, load_gains

TEXT = DEFAULT_GAINS_FILE.read_text(encoding="utf-8")


def _write(tmp_path, text):
    p = tmp_path / "gains.toml"
    p.write_text(text, encoding="utf-8")
    return p


def _line_of(text, needle):
    return next(i for i, line in enumerate(text.splitlines(), 1) if needle in line)


def test_default_file_loads_with_the_documented_design():
    g = load_gains()
    assert g.timing.controller_hz == 200.0
    # The header of gains.toml states the linear design; check the numbers it claims.
    assert g.position_damping == pytest.approx(1 / math.sqrt(2))
    assert g.position_natural_frequency_rad_s == pytest.approx(3.5355, abs=1e-4)
    assert g.pointing_damping == pytest.approx(1.0)
    assert g.pointing_natural_frequency_rad_s == pytest.approx(4.0)


def test_out_of_range_names_file_line_and_key(tmp_path):
    text = TEXT.replace("kp_per_s = 2.5", "kp_per_s = -2.5")
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        load_gains(p)
    assert e.value.key == "position.kp_per_s" and e.value.line == _line_of(text, "kp_per_s = -2.5")
    assert str(p) in str(e.value) and "must be > 0" in str(e.value)


def test_unknown_key_names_it(tmp_path):
    text = TEXT.replace("[servo]\n", "[servo]\nrange_margin_deg = 1.0\n")
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError, match=re.escape("servo.range_margin_deg")) as e:
        load_gains(p)
    assert e.value.line == _line_of(text, "range_margin_deg") and "unknown key" in e.value.reason


def test_missing_key_names_it(tmp_path):
    text = "\n".join(line for line in TEXT.splitlines() if not line.startswith("max_torque_nm = 1.0"))
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        load_gains(p)
    assert e.value.key == "pointing.max_torque_nm" and "missing key" in e.value.reason
    assert e.value.line == _line_of(text, "[pointing]")


def test_wrong_type_and_cross_field_check(tmp_path):
    p = _write(tmp_path, TEXT.replace("k_q_per_s = 2.0", 'k_q_per_s = "fast"'))
    with pytest.raises(ConfigError, match="pointing.k_q_per_s.*expected a number"):
        load_gains(p)
    p = _write(tmp_path, TEXT.replace("max_dt_s = 0.05", "max_dt_s = 0.001"))
    with pytest.raises(ConfigError, match=re.escape("timing.max_dt_s")):
        load_gains(p)


def test_syntax_error_and_missing_file(tmp_path):
    p = _write(tmp_path, TEXT + "\n[broken\n")
    with pytest.raises(ConfigError, match="not valid TOML") as e:
        load_gains(p)
    assert e.value.line is not None
    with pytest.raises(ConfigError, match="cannot read file"):
        load_gains(tmp_path / "nope.toml")
