import numpy as np
import pytest

from gimbalgen import GimbalModel, load_params
from gimbalgen import kinematics as kin
from tests.reference import newton_euler as ne


@pytest.fixture(scope="session")
def params():
    return load_params()


@pytest.fixture(scope="session")
def model(params):
    return GimbalModel(params)


@pytest.fixture
def rng():
    return np.random.default_rng(20170612)


def random_quat(rng):
    r = rng.normal(size=4)
    return r / np.linalg.norm(r)


def quat_derivatives(r0, w, dw):
    """dr0, ddr0 of the base attitude r0 turning at the body rate w with its rate dw."""
    dr0 = kin.numeric(kin.quat_rate(r0, w))
    ddr0 = kin.numeric(kin.quat_accel(r0, dr0, w, dw))
    return dr0, ddr0


def base_motion(rng):
    """A random base motion as inverse_dynamics takes it: r0, dr0, ddr0, dp, ddp."""
    r0 = random_quat(rng)
    dr0, ddr0 = quat_derivatives(r0, rng.normal(size=3) * 3, rng.normal(size=3) * 20)
    return r0, dr0, ddr0, rng.normal(size=3), rng.normal(size=3) * 5


def ref_dict(p):
    """The independent reference's description of a gimbal (read from Params, not from the
    derivation)."""
    b = [p.p1, p.p2, p.p3, p.camera]
    return ne.make_params([x.mass for x in b], [x.com for x in b], [x.inertia for x in b],
                          p.gravity, p.friction.viscous, p.friction.coulomb,
                          p.friction.tanh_shape, axes=p.kinematics.axes,
                          origins=p.kinematics.origins)


def require_tool(name: str) -> str:
    """Path of a command-line tool; a missing tool skips locally but fails under CI=true
    (CI installs everything: .ci/run)."""
    import os
    import shutil
    path = shutil.which(name)
    if path is None:
        if os.environ.get("CI") == "true":
            pytest.fail(f"{name} is not installed (CI must install it: see .ci/run)")
        pytest.skip(f"{name} not installed")
    return path


def require_file(path: str, package: str) -> str:
    """``path`` of a file from the Debian ``package`` ("" when none was found); missing, as
    :func:`require_tool`."""
    import os
    if not path:
        if os.environ.get("CI") == "true":
            pytest.fail(f"{package} is not installed (CI must install it: .ci/run)")
        pytest.skip(f"{package} not installed")
    return path


def power_up(lib, ffi, st, p, sens, sample=None, max_ticks=100_000) -> int:
    """gimbal_state_init, then gimbal_mekf_step on ``sens`` (``sample()`` refills it before each
    tick) until the power-up's averages are done (READY); returns the ticks it took."""
    assert lib.gimbal_state_init(st, p, sens) == 0
    out = ffi.new("gimbal_mekf_output*")
    for k in range(max_ticks):
        if st.ready == 1:
            return k
        if sample is not None:
            sample()
        lib.gimbal_mekf_step(st, p, sens, out)
    raise AssertionError("not READY")


def after_power_up(status, params) -> np.ndarray:
    """The status words of a run from gimbal_state_init on, checked for the power-up: NOT_READY
    on exactly the first warmup_time of ticks (every sample valid), never after; returns the
    words after it."""
    from gimbalgen import abi
    nr = (np.asarray(status) & abi.flag("GIMBAL_MEKF_NOT_READY")) != 0
    n = int(round(params.estimator.warmup_time / params.controller.Ts))
    assert nr[:n].all() and not nr[n:].any(), (n, np.flatnonzero(nr)[-3:])
    return np.asarray(status)[n:]
