"""firmware_params/ ⇄ vehicle description ⇄ the SITL's declared parameter table (issue 5)."""

import re
from pathlib import Path

import pytest

from famdq_link.config import ConfigError
from famdq_link.params_file import read_params_file, to_float32
from famdq_link.vehicle import load_vehicle
from famdq_sitl import px4_params
from famdq_sitl.px4_params import PARAMS, lookup, module_values, validate_value

FILES = {1: px4_params.firmware_params_path(1), 2: px4_params.firmware_params_path(2)}
README = px4_params.FIRMWARE_PARAMS_DIR / "README.md"


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle()


@pytest.mark.parametrize("sysid", [1, 2])
def test_every_line_declared_typed_in_range_and_for_this_module(sysid):
    pf = read_params_file(FILES[sysid])
    assert pf.format == "qgc" and pf.sysids == {sysid}
    for e in pf.entries:
        assert e.compid == 1, e
        d = lookup(e.name)
        assert e.type == d.type, e
        assert validate_value(e.name, e.value) == (e.value if d.type == "INT32" else to_float32(e.value))
    values = module_values(sysid)
    assert values["MAV_SYS_ID"] == sysid


@pytest.mark.parametrize("sysid", [1, 2])
def test_what_fam_dq_needs(sysid):
    v = module_values(sysid)
    assert v["MAV_TYPE"] == 2                       # a GENERIC type would drop the thrust
    assert v["COM_RC_IN_MODE"] == 4                 # RC-less
    assert v["COM_RCL_EXCEPT"] & 0b100              # no RC-loss failsafe in offboard
    assert 0 < v["COM_OF_LOSS_T"] <= 1.0
    assert v["COM_OF_LOSS_T"] > v["FDQ_FF_TMO"]     # feed-forward goes stale before offboard is lost
    assert v["COM_OBL_RC_ACT"] in (4, 5)            # land or hold, never position mode without RC
    assert v["MC_YAW_WEIGHT"] == 0.0                # the frame constrains the module's yaw
    assert v["MC_YAWRATE_P"] == 0.0 and v["MC_YAWRATE_I"] == 0.0
    assert v["EKF2_EV_CTRL"] & 0b1000               # mocap yaw
    assert v["EKF2_HGT_REF"] == 3
    assert v["EKF2_GPS_CTRL"] == 0
    assert v["COM_ARM_WO_GPS"] != 0
    assert v["MAV_0_RATE"] * 10 <= v["SER_TEL1_BAUD"]   # within the link's 8N1 byte rate
    assert v["FDQ_ATT_KR"] == to_float32(0.06) and v["FDQ_ATT_KW"] == to_float32(0.006)


def test_outputs_motors_on_main_and_only_module_1_drives_the_end_effector_servo():
    names = px4_params.OUTPUT_FUNCTIONS
    for sysid in (1, 2):
        v = module_values(sysid)
        assert [names[v[f"PWM_MAIN_FUNC{i}"]] for i in range(1, 5)] == ["Motor 1", "Motor 2", "Motor 3", "Motor 4"]
    assert names[module_values(1)["PWM_AUX_FUNC1"]] == "Offboard Actuator Set 1"
    assert names[module_values(2)["PWM_AUX_FUNC1"]] == "Disabled"


@pytest.mark.parametrize("sysid", [1, 2])
def test_geometry_and_thrust_model_match_the_vehicle(sysid, vehicle):
    v = module_values(sysid)
    g, r = vehicle.geometry, vehicle.rotor
    assert v["THR_MDL_FAC"] == to_float32(r.thr_mdl_fac)
    assert v["CA_ROTOR_COUNT"] == len(g.rotor_xy_m) == 4
    for i, ((x_flu, y_flu), spin) in enumerate(zip(g.rotor_xy_m, g.rotor_spin)):
        # vehicle file: module frame FLU; PX4: FRD → y flips sign
        assert v[f"CA_ROTOR{i}_PX"] == to_float32(x_flu)
        assert v[f"CA_ROTOR{i}_PY"] == to_float32(-y_flu)
        assert v[f"CA_ROTOR{i}_KM"] == to_float32(spin * r.drag_torque_per_thrust_m)   # > 0 for CCW
    # EKF2_EV_DELAY covers the radio latency (plus at most one 100 Hz mocap period)
    assert vehicle.link.latency_s * 1000 <= v["EKF2_EV_DELAY"] <= vehicle.link.latency_s * 1000 + 10


def test_px4_quad_x_order_front_right_rear_left_front_left_rear_right():
    v = module_values(1)
    quadrants = [(v[f"CA_ROTOR{i}_PX"] > 0, v[f"CA_ROTOR{i}_PY"] > 0) for i in range(4)]
    assert quadrants == [(True, True), (False, False), (True, False), (False, True)]


def test_the_two_files_differ_only_in_sysid_and_servo():
    a = {e.name: e.value for e in read_params_file(FILES[1]).entries}
    b = {e.name: e.value for e in read_params_file(FILES[2]).entries}
    assert a.keys() == b.keys()
    assert {k for k in a if a[k] != b[k]} == {"MAV_SYS_ID", "PWM_AUX_FUNC1"}


def test_readme_explains_every_line():
    text = README.read_text()
    names = {e.name for s in (1, 2) for e in read_params_file(FILES[s]).entries}
    missing = [n for n in sorted(names) if not re.search(rf"`{n}`", text)]
    assert not missing, f"README.md does not explain {missing}"


def test_table_is_consistent():
    for name, d in PARAMS.items():
        assert name == d.name and len(name) <= 16 and d.type in ("INT32", "REAL32")
        assert validate_value(name, d.default) is not None, name     # defaults are valid
        if d.min is not None and d.max is not None:
            assert d.min <= d.max, name
    for name in ("FDQ_ATT_KR", "FDQ_ATT_KW", "FDQ_FF_TMO"):
        assert PARAMS[name].type == "REAL32"
    assert [PARAMS["FDQ_ATT_KR"].default, PARAMS["FDQ_ATT_KW"].default, PARAMS["FDQ_FF_TMO"].default] == [0.06, 0.006, 0.2]
    assert px4_params.index_of("MAV_SYS_ID") == 0


@pytest.mark.parametrize("name, value, words", [
    ("NOPE", 1, "no parameter"), ("MAV_TYPE", 1.5, "not an integer"), ("MC_ROLL_P", 13.0, "above the maximum"),
    ("COM_OBL_RC_ACT", -1, "below the minimum"), ("EKF2_MAG_TYPE", 3, "not one of"), ("MC_ROLL_P", float("inf"), "finite"),
])
def test_validate_value_reasons(name, value, words):
    with pytest.raises(ValueError, match=words):
        validate_value(name, value)


def test_module_values_refuses_bad_files(tmp_path):
    cases = {
        "2\t1\tMC_ROLL_P\t6.5\t9\n": "system 2",
        "1\t1\tNOT_A_PARAM\t1\t6\n": "no such parameter",
        "1\t1\tMC_ROLL_P\t6\t6\n": "type INT32",
        "1\t1\tMC_ROLL_P\t60\t9\n": "above the maximum",
        "1\t1\tMAV_SYS_ID\t3\t6\n": "MAV_SYS_ID 3",
    }
    for i, (text, words) in enumerate(cases.items()):
        p = tmp_path / f"bad{i}.params"
        p.write_text("# c\n" + text)
        with pytest.raises(ConfigError, match=words) as info:
            module_values(1, p)
        assert info.value.line == 2


@pytest.mark.parametrize("sysid", [1, 2])
def test_the_sitl_module_boots_from_these_files(sysid):
    from famdq_sitl.fc_params import ParamStore
    store = ParamStore(sysid)                       # no path: firmware_params/module<sysid>.params
    assert store.values == module_values(sysid)
    assert list(store.values) == list(PARAMS)       # protocol index = table order
