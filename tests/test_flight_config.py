"""FlightConfig: the bundled default loads; bad files fail with file, key, line and reason."""

import tomllib

import pytest

from famdq_link.config import ConfigError
from famdq_link.flight_config import DEFAULT_FLIGHT_FILE, load_flight_config


def test_default_loads_with_documented_values():
    cfg = load_flight_config()
    assert cfg.module1.system_id == 1 and cfg.module2.system_id == 2
    assert cfg.module1.connection == "udpin:127.0.0.1:14541"
    assert cfg.rates.controller_hz == 200.0
    assert cfg.preflight.stream_before_offboard_s >= 0.5
    assert cfg.source_file.endswith("flight.toml")


def _write(tmp_path, text):
    p = tmp_path / "flight.toml"
    p.write_text(text)
    return p


MINIMAL = """
[module1]
connection = "udpin:127.0.0.1:14541"
system_id = 1
[module2]
connection = "udpin:127.0.0.1:14542"
system_id = 2
"""


def test_minimal_file_takes_defaults(tmp_path):
    cfg = load_flight_config(_write(tmp_path, MINIMAL))
    assert cfg.failsafe.mocap_hold_s == 0.5
    assert cfg.geofence.max_m == [3.0, 3.0, 3.0]


@pytest.mark.parametrize("extra, key, words", [
    ("[rates]\ncontroller_hz = 5.0\n", "rates.controller_hz", "≥ 20"),
    ("[rates]\ncontroller_hz = 100.0\nsetpoint_hz = 150.0\n", "rates.setpoint_hz", "controller_hz"),
    ("[geofence]\nmin_m = [0.0, 0.0, 5.0]\n", "geofence.min_m", "must be <"),
    ("[failsafe]\nmocap_hold_s = \"long\"\n", "failsafe.mocap_hold_s", "number"),
    ("[mocap]\nkind = \"kinect\"\n", "mocap.kind", "one of"),
    ("[takeoff]\naltitude = 1.0\n", "takeoff.altitude", "unknown key"),
    ("[preflight]\nstream_before_offboard_s = 0.1\n", "preflight.stream_before_offboard_s", "≥ 0.5"),
    ("[landing]\nfinal_descent_mps = 0.5\n", "landing.final_descent_mps", "≤ landing.descent_mps"),
    ("[landing]\nfinal_descent_mps = 0.08\n", "landing.final_descent_mps", "touchdown_speed_mps"),
    ("[takeoff]\nliftoff_ramp_mps3 = -1.0\n", "takeoff.liftoff_ramp_mps3", "≥ 0"),
])
def test_bad_values_name_file_key_and_line(tmp_path, extra, key, words):
    p = _write(tmp_path, MINIMAL + extra)
    with pytest.raises(ConfigError) as ei:
        load_flight_config(p)
    err = ei.value
    assert err.key == key
    assert words in err.reason
    assert err.path == str(p)
    assert err.line is not None and err.line > 7


def test_same_system_ids_refused(tmp_path):
    p = _write(tmp_path, MINIMAL.replace("system_id = 2", "system_id = 1"))
    with pytest.raises(ConfigError, match="module2.system_id"):
        load_flight_config(p)


def test_missing_params_file_and_key_file_refused(tmp_path):
    p = _write(tmp_path, MINIMAL.replace("system_id = 2", "system_id = 2\nparams_file = \"nope.params\""))
    with pytest.raises(ConfigError, match="module2.params_file.*no such file"):
        load_flight_config(p)
    p = _write(tmp_path, MINIMAL + "[signing]\nrequired = true\n")
    with pytest.raises(ConfigError, match="signing.required"):
        load_flight_config(p)


def test_relative_paths_resolve_against_the_file(tmp_path):
    (tmp_path / "keys").mkdir()
    (tmp_path / "keys" / "k.hex").write_text("00" * 32)
    cfg = load_flight_config(_write(tmp_path, MINIMAL + "[signing]\nkey_file = \"keys/k.hex\"\n"))
    assert cfg.resolve(cfg.signing.key_file) == (tmp_path / "keys" / "k.hex").resolve()


def test_missing_module_section(tmp_path):
    p = _write(tmp_path, MINIMAL.split("[module2]")[0])
    with pytest.raises(ConfigError, match="module2.*missing"):
        load_flight_config(p)


def test_every_default_key_is_in_the_bundled_file():
    # The bundled file documents every key: it must hold each table the dataclass has.
    data = tomllib.loads(DEFAULT_FLIGHT_FILE.read_text())
    for table in ("module1", "module2", "mocap", "signing", "rates", "estimator", "failsafe",
                  "geofence", "takeoff", "landing", "preflight"):
        assert table in data
