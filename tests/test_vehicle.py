"""famdq_link.vehicle: the bundled vehicle file, derived numbers, and every bad file naming file, key and line."""

import re

import pytest

from famdq_link.config import ConfigError
from famdq_link.vehicle import DEFAULT_VEHICLE_FILE, GRAVITY_MPS2, load_vehicle

TEXT = DEFAULT_VEHICLE_FILE.read_text(encoding="utf-8")


def _write(tmp_path, text):
    p = tmp_path / "vehicle.toml"
    p.write_text(text, encoding="utf-8")
    return p


def _line_of(text, needle):
    return next(i for i, line in enumerate(text.splitlines(), 1) if needle in line)


def _fails(tmp_path, text, key, reason_re):
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        load_vehicle(p)
    err = e.value
    assert err.key == key, str(err)
    assert re.search(reason_re, err.reason), str(err)
    assert str(p) in str(err)
    return err


def test_bundled_vehicle_and_derived_numbers():
    v = load_vehicle()
    m = v.mass
    assert m.frame_kg + 2 * m.module_kg + m.cframe_kg + m.end_effector_kg == pytest.approx(0.447)
    assert v.weight_n == pytest.approx(0.447 * GRAVITY_MPS2)
    assert v.module_max_thrust_n == pytest.approx(4 * v.rotor.max_thrust_n)
    # The paper's headline torque is attainable: L (f_max − f_min) ≥ 1.019 N·m.
    assert v.attainable_torque_x_nm == pytest.approx(0.275 * (3.92 - 0.08))
    assert v.attainable_torque_x_nm >= 1.019
    assert v.rotor.thrust_coefficient_n_per_rad2s2 * v.rotor.max_speed_rad_s ** 2 == pytest.approx(v.rotor.max_thrust_n)
    # Both modules can lift it with margin for torque.
    assert 2 * v.module_max_thrust_n > 1.5 * v.weight_n


def test_missing_key_names_the_section_line(tmp_path):
    text = TEXT.replace("arm_length_m = 0.275", "")
    err = _fails(tmp_path, text, "geometry.arm_length_m", "missing key")
    assert err.line == _line_of(text, "[geometry]")


def test_unknown_key_names_its_line(tmp_path):
    text = TEXT.replace("[servo]\n", "[servo]\nrange_deg = 120\n")
    err = _fails(tmp_path, text, "servo.range_deg", "unknown key")
    assert err.line == _line_of(text, "range_deg = 120")


@pytest.mark.parametrize("old, new, key, reason", [
    ("arm_length_m = 0.275", "arm_length_m = 5.0", "geometry.arm_length_m", r"≤ 2.0"),
    ("max_thrust_n = 0.98", "max_thrust_n = -1.0", "rotor.max_thrust_n", r"> 0.0"),
    ("phi_limit_rad = 1.309", "phi_limit_rad = 2.0", "joints.phi_limit_rad", r"≤ 1.57"),
    ("latency_s = 0.010", "latency_s = -0.1", "link.latency_s", r"≥ 0.0"),
    ("thr_mdl_fac = 0.3", "thr_mdl_fac = 1.5", "rotor.thr_mdl_fac", r"≤ 1.0"),
    ("speed_rad_s = 6.0", 'speed_rad_s = "fast"', "servo.speed_rad_s", "expected a number"),
    ("rotor_spin = [1, 1, -1, -1]", "rotor_spin = [1, 1, -1]", "geometry.rotor_spin", "expected 4 elements"),
    ("rotor_spin = [1, 1, -1, -1]", "rotor_spin = [1, 1, 2, -1]", "geometry.rotor_spin[2]", "must be one of"),
])
def test_out_of_range_and_wrong_values_name_key_and_line(tmp_path, old, new, key, reason):
    assert old in TEXT
    text = TEXT.replace(old, new, 1)
    err = _fails(tmp_path, text, key, reason)
    assert err.line == _line_of(text, new)


def test_parts_not_adding_to_the_total_mass(tmp_path):
    text = TEXT.replace("frame_kg = 0.047", "frame_kg = 0.060")
    err = _fails(tmp_path, text, "mass.total_kg", r"parts add up to 0\.460000 kg, not 0\.447 kg")
    assert err.line == _line_of(text, "total_kg = 0.447")


@pytest.mark.parametrize("old, new, key, reason", [
    ("rotor_spin = [1, 1, -1, -1]", "rotor_spin = [1, 1, 1, -1]", "geometry.rotor_spin", "yaw torque"),
    ("frame_inertia_kgm2 = [8.0e-4, 6.0e-6, 8.0e-4]", "frame_inertia_kgm2 = [8.0e-4, 6.0e-6, 9.0e-3]",
     "mass.frame_inertia_kgm2", "triangle inequality"),
    ("min_thrust_n = 0.02", "min_thrust_n = 1.5", "rotor.min_thrust_n", "below max_thrust_n"),
    ("min_thrust_n = 0.02", "min_thrust_n = 0.6", "rotor.min_thrust_n", "idle thrust alone would lift"),
    ("max_thrust_n = 0.98", "max_thrust_n = 0.5", "rotor.max_thrust_n", "cannot lift"),
])
def test_cross_field_checks(tmp_path, old, new, key, reason):
    assert old in TEXT
    text = TEXT.replace(old, new, 1)
    err = _fails(tmp_path, text, key, reason)
    assert err.line == _line_of(text, key.split(".")[-1] + " =")


def test_not_toml_and_missing_file(tmp_path):
    p = _write(tmp_path, TEXT + "\nthis is not toml\n")
    with pytest.raises(ConfigError, match="not valid TOML") as e:
        load_vehicle(p)
    assert e.value.line == len((TEXT + "\nthis is not toml\n").splitlines())
    with pytest.raises(ConfigError, match="cannot read file"):
        load_vehicle(tmp_path / "absent.toml")


def test_a_bad_file_changes_nothing(tmp_path):
    before = load_vehicle()
    with pytest.raises(ConfigError):
        load_vehicle(_write(tmp_path, TEXT.replace("total_kg = 0.447", "total_kg = 0.5")))
    assert load_vehicle() == before


def test_docked_torque_bound_is_l_times_f_max_with_the_cframe_at_90_degrees():
    import math

    v = load_vehicle()
    assert v.joints.cframe_limit_rad >= math.pi / 2 - 1e-3
    assert v.docked_torque_x_bound_nm == pytest.approx(0.275 * 3.92)
    assert v.docked_torque_x_bound_nm > v.attainable_torque_x_nm
