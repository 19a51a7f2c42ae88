"""famdq_link.state: ModuleSetpoint's float form (from_floats) reads exactly like the array form."""

import copy
import dataclasses
import math
import pickle

import numpy as np
import pytest

from famdq_link.frames import rot_x, rot_y
from famdq_link.state import ModuleSetpoint

R = rot_y(0.3) @ rot_x(-0.2)
ROWS = tuple(tuple(r) for r in R.tolist())


def _float_sp():
    return ModuleSetpoint.from_floats(ROWS, 2.0, 0.4, 0.05, (0.0, 0.1, 0.99), (0.1, -0.2, 0.3))


def test_from_floats_reads_as_the_same_arrays_as_the_constructor():
    sp = _float_sp()
    ref = ModuleSetpoint(R_wi_d=R, thrust_n=2.0, thrust_norm=0.4, omega_d_i=np.array([0.1, -0.2, 0.3]),
                         tau_ff_nm=0.05, z_c_w=np.array([0.0, 0.1, 0.99]))
    for name in ("R_wi_d", "omega_d_i", "z_c_w"):
        a, b = getattr(sp, name), getattr(ref, name)
        assert type(a) is np.ndarray and a.dtype == np.float64 and a.shape == b.shape
        assert a.tolist() == b.tolist()                    # same bits
    assert (sp.thrust_n, sp.thrust_norm, sp.tau_ff_nm) == (2.0, 0.4, 0.05)
    assert repr(sp) == repr(ref)
    assert sp.R_wi_d_floats == ROWS and sp.z_c_w_floats == (0.0, 0.1, 0.99)
    assert ref.R_wi_d_floats is None and ref.omega_d_i_floats is None and ref.z_c_w_floats is None
    assert sp.R_wi_d[:, 2].tolist() == R[:, 2].tolist()
    assert sp.R_wi_d is sp.R_wi_d                          # built once


def test_float_form_arrays_are_read_only_and_reassignment_drops_the_floats():
    sp = _float_sp()
    with pytest.raises(ValueError):
        sp.R_wi_d[0, 0] = 5.0                              # would leave R_wi_d_floats stale
    sp.R_wi_d = np.eye(3)
    assert sp.R_wi_d_floats is None and sp.R_wi_d.tolist() == np.eye(3).tolist()


def test_defaults_are_fresh_arrays_and_required_fields_stay_required():
    a = ModuleSetpoint(R_wi_d=np.eye(3), thrust_n=1.0, thrust_norm=0.2)
    b = ModuleSetpoint(np.eye(3), 1.0, 0.2)
    assert a.omega_d_i.tolist() == [0.0, 0.0, 0.0] and a.z_c_w.tolist() == [0.0, 0.0, 1.0]
    assert a.z_c_w.dtype == np.float64 and a.z_c_w is not b.z_c_w
    assert a.z_c_w_floats == (0.0, 0.0, 1.0)
    with pytest.raises(TypeError):
        ModuleSetpoint(thrust_n=1.0, thrust_norm=0.2)     # R_wi_d has no default
    assert [f.name for f in dataclasses.fields(ModuleSetpoint)] == [
        "R_wi_d", "thrust_n", "thrust_norm", "omega_d_i", "tau_ff_nm", "z_c_w"]


def test_replace_copy_and_pickle_keep_the_values():
    sp = _float_sp()
    bad = dataclasses.replace(sp, thrust_n=math.nan)           # what sitl/faults.py does
    assert math.isnan(bad.thrust_n) and bad.R_wi_d.tolist() == R.tolist() and bad.z_c_w.tolist() == [0.0, 0.1, 0.99]
    for other in (copy.deepcopy(sp), pickle.loads(pickle.dumps(sp))):
        assert repr(other) == repr(sp) and other.R_wi_d_floats == ROWS
