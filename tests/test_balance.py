"""The balance advisor (gimbalgen.balance) on every shipped gimbal: its predicted torques against
the model re-derived with the parts moved as advised (the camera's COG, the joint origins of
[kinematics]); the advice optimal and idempotent; the generated gimbal_balance against it; the
[balance] table's validation."""
import copy
import tomllib

import numpy as np
import pytest

from gimbalgen import GimbalModel, abi, load_params
from gimbalgen import kinematics as kin
from gimbalgen.balance import advise, balance_function, poses
from gimbalgen.codegen.cffi_build import load_generated, reals
from gimbalgen.controller import runtime_vector
from gimbalgen.params import Kinematics, ParamError, default_params_path, params_from_dict

SHIPPED = sorted(p.stem for p in default_params_path().parent.glob("*.toml"))


def load(name):
    return load_params(default_params_path().parent / f"{name}.toml")


def moved(p, d):
    """The parameter file with every slide moved by d [m]: frame 3 the camera's COG, frame 2
    the origin of frame 3 in frame 2 (the tilt assembly), frame 1 that of frame 2 in frame 1."""
    com = p.camera.com.copy()
    origins = np.array(p.kinematics.origins, float).copy()
    for a, x in zip(p.balance, d):
        if a.frame == 3:
            com = com + x * a.direction
        else:
            origins[a.frame] = origins[a.frame] + x * a.direction
    return p.with_camera(com=com).replace(kinematics=Kinematics(p.kinematics.axes, origins))


def gravity(model, q):
    r = kin.numeric(kin.r_I0_euler(*model.params.scenario.handle_attitude))
    return np.array([np.array(model.g(qq, r)).ravel() for qq in q])


@pytest.fixture(scope="module", params=SHIPPED)
def case(request):
    p = load(request.param)
    m = GimbalModel(p)
    return p, m, advise(m, runtime_vector(p))


def test_advice_predicts_the_moved_gimbal(case):
    """The re-derived model of the gimbal with its parts moved has, over the working range,
    the gravity torques the advice predicts: its worst and nominal figures."""
    p, m, a = case
    q = poses(m)
    before = np.abs(gravity(m, q))
    after = np.abs(gravity(GimbalModel(moved(p, a.d)), q))
    np.testing.assert_allclose(before.max(axis=0), a.worst_before, atol=1e-9)
    np.testing.assert_allclose(after.max(axis=0), a.worst_after, atol=1e-9)
    np.testing.assert_allclose(after[len(q) // 2], a.nominal_after, atol=1e-9)
    assert np.all(a.worst_after <= a.worst_before + 1e-12)


def test_advice_is_least_squares_and_idempotent(case):
    """Moving any slide 1 mm either way from the advice raises the gravity torques' sum of
    squares over the working range (unless no torque sees it); advised again, the moved gimbal
    needs nothing."""
    p, m, a = case
    q = poses(m)
    best = np.sum(gravity(GimbalModel(moved(p, a.d)), q) ** 2)
    for i in range(len(a.d)):
        for s in (-1e-3, 1e-3):
            d = a.d.copy()
            d[i] += s
            ss = np.sum(gravity(GimbalModel(moved(p, d)), q) ** 2)
            assert ss >= best - 1e-12, (i, s)
    p2 = moved(p, a.d)
    again = advise(GimbalModel(p2), runtime_vector(p2))
    np.testing.assert_allclose(again.d, 0, atol=2e-6)


@pytest.mark.parametrize("real,tol", [("double", 1e-9), ("float", 2e-4)])
def test_generated_balance_equals_the_python(real, tol):
    p = load("koenigseder2017")
    m = GimbalModel(p)
    mod = load_generated(p, real)
    ffi, lib = mod.ffi, mod.lib
    pp, res = ffi.new("gimbal_params*"), ffi.new("gimbal_balance_result*")
    lib.gimbal_params_default(pp)
    rt = runtime_vector(p)
    k = abi.PARAMS.offset("camera_mass")
    rt[k + 1:k + 4] *= 1.3                                  # a camera off the file's
    reals(ffi, pp, "gimbal_params")[:len(rt)] = rt
    assert lib.gimbal_balance(pp, res) == 0
    a = advise(m, reals(ffi, pp, "gimbal_params")[:len(rt)].astype(float))
    r = abi.BALANCE_RESULT.split(reals(ffi, res, "gimbal_balance_result").astype(float))
    n = lib.GIMBAL_BALANCE_N
    np.testing.assert_allclose(r["d"][:n], a.d, atol=tol * np.abs(a.d).max())
    assert np.all(r["d"][n:] == 0)
    for name in ("worst_before", "worst_after", "nominal_before", "nominal_after"):
        np.testing.assert_allclose(r[name], getattr(a, name), atol=tol * a.worst_before.max())
    pp.camera_mass = -1.0
    assert lib.gimbal_balance(pp, res) == lib.GIMBAL_PARAMS_CAMERA == res.status
    assert list(res.d) == [0.0] * abi.MAX_ADJUSTMENTS


def test_default_slides():
    """Without [balance]: the camera along each axis of frame 3; balanced by them, the paper's
    gimbal has its camera's and link 3's centre of gravity on the axes' intersection."""
    d = copy.deepcopy(tomllib.loads(default_params_path().read_text()))
    del d["balance"]
    p = params_from_dict(d, "t.toml")
    assert [a.frame for a in p.balance] == [3, 3, 3]
    a = advise(GimbalModel(p), runtime_vector(p))
    m3, mc = p.p3.mass, p.camera.mass
    np.testing.assert_allclose(a.d, -(m3 * p.p3.com + mc * p.camera.com) / mc, atol=2e-3)
    assert balance_function(GimbalModel(p)).numel_out(0) == 3


DOC = tomllib.loads(default_params_path().with_name("handheld_prt.toml").read_text())


@pytest.mark.parametrize("change,key", [
    (("roll_arm", "frame", 4), "balance.roll_arm.frame"),
    (("roll_arm", "frame", 1.5), "balance.roll_arm.frame"),
    (("roll_arm", "direction", [1, 1, 0]), "balance.roll_arm.direction"),
    (("roll_arm", "direction", "w"), "balance.roll_arm.direction"),
    (("roll_arm", "label", 'a "quoted" label'), "balance.roll_arm.label"),
    (("roll_arm", "plus", ""), "balance.roll_arm.plus"),
    (("roll_arm", "speed", 3), "balance.roll_arm.speed"),
])
def test_bad_balance_tables_are_refused(change, key):
    d = copy.deepcopy(DOC)
    name, k, v = change
    d["balance"][name][k] = v
    with pytest.raises(ParamError) as ei:
        params_from_dict(d, "t.toml")
    assert ei.value.key == key, str(ei.value)


def test_too_many_slides_are_refused():
    d = copy.deepcopy(DOC)
    for i in range(abi.MAX_ADJUSTMENTS):
        d["balance"][f"extra{i}"] = {"frame": 3, "direction": "x"}
    with pytest.raises(ParamError) as ei:
        params_from_dict(d, "t.toml")
    assert ei.value.key == "balance"
