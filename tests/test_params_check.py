"""gimbal_params_check and the entry points' refusal of bad parameters, field by field, against
the rules declared in gimbalgen/abi.py."""
import numpy as np
import pytest

from gimbalgen import abi
from gimbalgen.codegen.cffi_build import load_generated, view


@pytest.fixture(scope="module", params=["float", "double"])
def lib(request, params):
    mod = load_generated(params, request.param)
    return request.param, mod.ffi, mod.lib


def _bad_values(f: abi.Field, real: str):
    """Values that break the field's rule (each alone, in entry 0), with the flags they raise."""
    fi = np.finfo(np.float32 if real == "float" else np.float64)
    flag = abi.flag(f"GIMBAL_PARAMS_{f.check_flag}")
    nonfinite = flag | abi.flag("GIMBAL_PARAMS_NONFINITE")
    cases = [(np.nan, nonfinite), (np.inf, nonfinite), (-np.inf, nonfinite)]
    if f.check in ("positive", "bandwidth"):
        cases += [(0.0, flag), (-1.0, flag), (float(fi.tiny) / 4, flag)]   # 0, < 0, subnormal
    if f.check == "nonnegative":
        cases += [(-1e-6, flag)]
    if f.check == "unit":
        cases += [(-1e-3, flag), (1.001, flag)]
    if f.check == "bandwidth":
        cases += [(1e6, flag)]                                 # above a tenth of 1 / Ts
    if f.check in ("scale", "scale0", "extent"):
        lo, hi = abi.check_bounds(f.check, real, 1e-3)
        cases += [(hi * 1.01, flag), (-hi * 1.01, flag)]       # squared over Ts: too large
        if f.check == "scale":
            cases += [(0.0, flag), (lo / 2, flag)]
        if f.check == "scale0":
            cases += [(-1e-6, flag)]
    return cases


PARAM_FIELDS = abi.PARAMS.real_fields()


@pytest.mark.parametrize("field", PARAM_FIELDS, ids=lambda f: f.name)
def test_each_rule_of_each_field(lib, field):
    real, ffi, L = lib
    p = ffi.new("gimbal_params*")
    L.gimbal_params_default(p)
    assert L.gimbal_params_check(p) == 0
    v = view(ffi, p, "gimbal_params")
    for value, flags in _bad_values(field, real):
        L.gimbal_params_default(p)
        if field.length == 1:
            v[field.name] = value
        else:
            v[field.name][0] = value
        assert L.gimbal_params_check(p) == flags, (field.name, value)


def test_inertia_must_be_positive_definite(lib):
    _, ffi, L = lib
    p = ffi.new("gimbal_params*")
    for J in ([1e-2, 1e-2, 1e-2, 2e-2, 0, 0],       # |xy| > sqrt(xx yy): second minor < 0
              [1e-2, 1e-2, 1e-2, 0.9e-2, 0.9e-2, -0.9e-2],   # minors ok but det < 0
              [-1e-2, 1e-2, 1e-2, 0, 0, 0]):
        L.gimbal_params_default(p)
        p.camera_inertia[0:6] = J
        assert L.gimbal_params_check(p) == L.GIMBAL_PARAMS_CAMERA, J


def test_entry_points_refuse_bad_parameters(lib, params):
    """With a parameter out of range no kernel runs: zero torque and BAD_PARAMS from the steps,
    the state untouched, gimbal_state_init returns the flags; each step checks the part it
    reads (the controller's for gimbal_ctrl_step, the estimator's for gimbal_mekf_step)."""
    _, ffi, L = lib
    p, st = ffi.new("gimbal_params*"), ffi.new("gimbal_state*")
    sens, sp = ffi.new("gimbal_sensors*"), ffi.new("gimbal_setpoint*")
    out, est = ffi.new("gimbal_ctrl_output*"), ffi.new("gimbal_mekf_output*")
    inp = ffi.new("gimbal_ctrl_input*")
    inp.r0[0] = inp.r3d[0] = sp.r3d[0] = 1.0
    sens.acc0[0:3] = sens.acc3[0:3] = [-9.81, 0, 0]
    sens.valid = L.GIMBAL_VALID_ALL
    L.gimbal_params_default(p)
    assert L.gimbal_state_init(st, p, sens) == 0
    before = bytes(ffi.buffer(st))
    for name, value, ctrl_refuses, mekf_refuses in (("tau_max", -1.0, True, False),
                                                     ("camera_mass", 0.0, True, False),
                                                     ("gyro_noise", 0.0, False, True),
                                                     ("dq_filter_tau", np.nan, False, True)):
        L.gimbal_params_default(p)
        v = view(ffi, p, "gimbal_params")
        v[name] = value if v[name].ndim == 0 else [value] * v[name].size
        out.tau[0:3] = [1.0, 1.0, 1.0]
        st_c = L.gimbal_ctrl_step(p, inp, out)
        assert (st_c == L.GIMBAL_STATUS_BAD_PARAMS) == ctrl_refuses, name
        if ctrl_refuses:
            assert list(out.tau) == [0.0, 0.0, 0.0]
        assert (L.gimbal_mekf_step(st, p, sens, est) == L.GIMBAL_STATUS_BAD_PARAMS) \
            == mekf_refuses, name
        if mekf_refuses:
            assert bytes(ffi.buffer(st)) == before
        out.tau[0:3] = [1.0, 1.0, 1.0]
        fresh = ffi.new("gimbal_state*")
        snapshot = bytes(ffi.buffer(st))
        assert L.gimbal_step(st, p, sens, sp, out) == L.GIMBAL_STATUS_BAD_PARAMS, name
        assert list(out.tau) == [0.0, 0.0, 0.0] and bytes(ffi.buffer(st)) == snapshot
        assert (L.gimbal_state_init(fresh, p, sens) != 0) == mekf_refuses, name
        if mekf_refuses:
            assert bytes(ffi.buffer(fresh)) == bytes(ffi.sizeof("gimbal_state"))
        before = bytes(ffi.buffer(st))
