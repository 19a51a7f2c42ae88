"""`famdq fly --mocap KIND:...` picks that system's axis convention when the config named another system."""

from types import SimpleNamespace

import pytest

from famdq_link.flight_config import load_flight_config
from famdq_link.link.fly_setup import apply_flags


def flags(**kw):
    base = dict(module1=None, module2=None, mocap=None, signing_key=None, rate=None, duration=None)
    base.update(kw)
    return SimpleNamespace(**base)


@pytest.mark.parametrize("spec, kind, axes", [
    ("natnet:127.0.0.1:1510", "optitrack", "optitrack"),
    ("vicon:127.0.0.1", "vicon", "vicon"),
    ("qualisys:127.0.0.1", "qualisys", "zup"),
])
def test_mocap_flag_sets_kind_and_axes(spec, kind, axes):
    cfg = apply_flags(load_flight_config(), flags(mocap=spec))
    assert cfg.mocap.kind == kind and cfg.mocap.axes == axes
