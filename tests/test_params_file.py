"""famdq_link.params_file: QGC / two-column parsing, errors with lines, writing, wire encoding."""

import math
import struct

import pytest
from hypothesis import given, settings, strategies as st

from famdq_link.config import ConfigError
from famdq_link.params_file import (
    ParamEntry, decode_param_value, encode_param_value, format_value, parse_params_text, read_params_file,
    to_float32, values_equal, write_qgc_params,
)

QGC = "# header\n#\n1\t1\tMC_ROLL_P\t6.5\t9\n\n1\t1\tCOM_RC_IN_MODE\t4\t6\n# trailing comment\n"


def test_qgc_parses_values_types_and_lines():
    pf = parse_params_text(QGC, "m1.params")
    assert pf.format == "qgc"
    a, b = pf.entries
    assert (a.sysid, a.compid, a.name, a.value, a.type, a.line) == (1, 1, "MC_ROLL_P", 6.5, "REAL32", 3)
    assert (b.name, b.value, b.type, b.line) == ("COM_RC_IN_MODE", 4, "INT32", 5)
    assert isinstance(b.value, int)
    assert pf.sysids == {1}


def test_qgc_with_spaces_and_arducopter_types():
    pf = parse_params_text("1 1 ARMING_CHECK 0 2\n1 1 ANGLE_MAX 3000 4\n")
    assert [e.type for e in pf.entries] == ["INT8", "INT16"]


@pytest.mark.parametrize("text", ["MC_ROLL_P 6.5\nCOM_RC_IN_MODE 4\n", "MC_ROLL_P,6.5\nCOM_RC_IN_MODE,4\n",
                                  "MC_ROLL_P, 6.5\nCOM_RC_IN_MODE ,4\n"])
def test_two_column_forms(text):
    pf = parse_params_text(text)
    assert pf.format == "two-column"
    assert [(e.name, e.value, e.type, e.sysid) for e in pf.entries] == [("MC_ROLL_P", 6.5, None, None),
                                                                         ("COM_RC_IN_MODE", 4, None, None)]
    assert isinstance(pf.entries[1].value, int)


@pytest.mark.parametrize("text, line, key, words", [
    ("1\t1\tA\t1\n", 1, "A", "5 columns"),
    ("# c\n1\t1\tA\t1\t6\n1\t1\tB\t1\t6\t7\n", 3, "B", "5 columns"),
    ("1\t1\tA\t1\t11\n", 1, "A", "unknown type code"),
    ("1\t1\tA\t1\tx\n", 1, "A", "unknown type code"),
    ("1\t1\tA\tabc\t9\n", 1, "A", "not a number"),
    ("1\t1\tA\t1.5\t6\n", 1, "A", "integer"),
    ("1\t1\tA\t3000000000\t6\n", 1, "A", "does not fit INT32"),
    ("1\t1\tA\tnan\t9\n", 1, "A", "finite"),
    ("1\t1\tA\t1e39\t9\n", 1, "A", "REAL32"),
    ("0\t1\tA\t1\t6\n", 1, "A", "sysid"),
    ("x\t1\tA\t1\t6\n", 1, "A", "sysid"),
    ("1\t1\tA\t1\t6\n1\t1\tA\t2\t6\n", 2, "A", "duplicate parameter (first on line 1)"),
    ("1\t1\tTHIS_NAME_IS_TOO_LONG\t1\t6\n", 1, "THIS_NAME_IS_TOO_LONG", "16"),
    ("1\t1\tBAD-NAME\t1\t6\n", 1, "BAD-NAME", "letters"),
    ("1\t1\tA\t1\t6\nB 2\n", 2, "B", "one format per file"),
    ("A 1\nB 2\nA 3\n", 3, "A", "duplicate"),
    ("A\n", 1, "A", "NAME VALUE"),
    ("A,1,2\n", 1, "A", "NAME VALUE"),
])
def test_bad_lines_name_file_line_and_key(text, line, key, words):
    with pytest.raises(ConfigError) as info:
        parse_params_text(text, "bad.params")
    err = info.value
    assert (err.path, err.line, err.key) == ("bad.params", line, key)
    assert words in err.reason
    assert f"bad.params:{line}" in str(err)


def test_same_name_for_two_systems_is_not_a_duplicate():
    pf = parse_params_text("1\t1\tA\t1\t6\n2\t1\tA\t2\t6\n")
    assert [e.value for e in pf.for_sysid(2)] == [2]


def test_missing_and_binary_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        read_params_file(tmp_path / "nope.params")
    bad = tmp_path / "bin.params"
    bad.write_bytes(b"\xff\xfe\x00\x01")
    with pytest.raises(ConfigError, match="UTF-8"):
        read_params_file(bad)


def test_write_then_read_round_trip_is_exact(tmp_path):
    entries = [ParamEntry("MC_ROLL_P", to_float32(0.1), "REAL32", 2, 1), ParamEntry("MAV_SYS_ID", 2, "INT32", 2, 1),
               ParamEntry("CA_ROTOR0_KM", to_float32(-0.006), "REAL32", 2, 1),
               ParamEntry("BIG", to_float32(1.2345678e20), "REAL32", 2, 1), ParamEntry("NEG", -2**31, "INT32", 2, 1)]
    path = write_qgc_params(tmp_path / "out.params", entries, header="Onboard parameters for Vehicle 2")
    text = path.read_text()
    assert text.startswith("# Onboard parameters for Vehicle 2\n")
    assert "2\t1\tMC_ROLL_P\t0.1\t9" in text          # shortest float32 text, not 0.100000001490116
    back = read_params_file(path).entries
    assert [(e.name, e.value, e.type, e.sysid, e.compid) for e in back] == \
        [(e.name, e.value, e.type, e.sysid, e.compid) for e in entries]


def test_write_refuses_entries_without_ids(tmp_path):
    with pytest.raises(ValueError):
        write_qgc_params(tmp_path / "x.params", [ParamEntry("A", 1)])


def test_px4_int32_is_byte_wise():
    # PX4 sends INT32 1 as the float with bits 0x00000001 (a denormal), not as 1.0
    wire = encode_param_value(1, "INT32")
    assert struct.pack("<f", wire) == struct.pack("<i", 1)
    assert wire != 1.0 and wire > 0
    assert decode_param_value(wire, "INT32") == 1
    assert struct.pack("<f", encode_param_value(-1, "INT32")) == b"\xff\xff\xff\xff"   # a NaN pattern survives
    assert decode_param_value(encode_param_value(-1, "INT32"), "INT32") == -1


def test_ardupilot_is_c_cast():
    assert encode_param_value(4001, "INT32", byte_wise=False) == 4001.0
    assert decode_param_value(4001.0, "INT32", byte_wise=False) == 4001
    assert decode_param_value(-3.0, "INT8", byte_wise=False) == -3


def test_real32_and_errors():
    assert encode_param_value(0.1, "REAL32") == to_float32(0.1)
    assert decode_param_value(0.25, "REAL32") == 0.25
    for bad, t in ((1.5, "INT32"), (2**31, "INT32"), (float("nan"), "REAL32"), (1, "CHAR")):
        with pytest.raises(ValueError):
            encode_param_value(bad, t)


def _is_snan_pattern(v):
    u = v & 0xFFFFFFFF
    return (u & 0x7F800000) == 0x7F800000 and (u & 0x007FFFFF) != 0 and not u & 0x00400000


@settings(max_examples=300, deadline=None)
@given(st.integers(-(2**31), 2**31 - 1) | st.integers(-8388607, -4194305) | st.integers(2139095041, 2143289343))
def test_int32_byte_wise_round_trip_or_refused(v):
    if _is_snan_pattern(v):
        with pytest.raises(ValueError, match="signalling-NaN"):
            encode_param_value(v, "INT32")
    else:
        assert decode_param_value(encode_param_value(v, "INT32"), "INT32") == v


@settings(max_examples=100, deadline=None)
@given(st.integers(-128, 127), st.integers(0, 65535))
def test_small_int_types_round_trip(i8, u16):
    assert decode_param_value(encode_param_value(i8, "INT8"), "INT8") == i8
    assert decode_param_value(encode_param_value(u16, "UINT16"), "UINT16") == u16


@settings(max_examples=300, deadline=None)
@given(st.floats(width=32, allow_nan=False, allow_infinity=False))
def test_real32_text_round_trip(x):
    text = format_value(x, "REAL32")
    assert to_float32(float(text)) == x or (x == 0 and float(text) == 0)


def test_values_equal_uses_float32():
    assert values_equal(0.1, to_float32(0.1), "REAL32")
    assert not values_equal(0.1, 0.1000001, "REAL32")
    assert values_equal(3, 3.0, "INT32")
    assert not math.isnan(to_float32(1e-50))
    assert values_equal(float("nan"), float("nan"), "REAL32") and not values_equal(float("nan"), 0.0, "REAL32")
