"""Every field of gimbal_state guarded against non-finite and wild values: a NaN, +1e30 or -1e30
written into any field, in turn, on a still handle (generated C, both precisions): no non-finite
torque ever, the fault either flagged (a re-initialisation: GIMBAL_MEKF_REINIT, or RESUMED or
DIVERGED where a counter was hit) within two update windows (20 ms) or
without effect on the estimate, and the estimate's tilt back within 0.5 deg within 1 s."""
import numpy as np
import pytest

from gimbalgen import abi, kinematics as kin
from gimbalgen.codegen.cffi_build import load_generated, reals
from gimbalgen.mekf import DETECT_WINDOWS, WINDOW
from tests.conftest import power_up

R0_TRUE = kin.numeric(kin.r_I0_euler(0.0, np.pi / 2, 0.0))     # the paper's nominal handle
TICKS_BEFORE, TICKS_AFTER = 300, 1000


@pytest.fixture(scope="module", params=["double", "float"])
def c(request, params):
    mod = load_generated(params, request.param)
    return request.param, mod.ffi, mod.lib


def _tilt_deg(r_est):
    """Angle between the estimated and the true vertical, in frame 0 [deg]."""
    up = [kin.numeric(kin.quat_rotmat(r)).T @ [0, 0, 1] for r in (r_est, R0_TRUE)]
    return float(np.degrees(np.arccos(np.clip(up[0] @ up[1], -1, 1))))


def _run(ffi, lib, field, entry, rng, g, value=np.nan):
    p, st = ffi.new("gimbal_params*"), ffi.new("gimbal_state*")
    sens, sp, out = ffi.new("gimbal_sensors*"), ffi.new("gimbal_setpoint*"), \
        ffi.new("gimbal_ctrl_output*")
    lib.gimbal_params_default(p)
    f = kin.numeric(kin.quat_rotmat(R0_TRUE)).T @ [0, 0, g]
    sp.r3d[0:4] = list(R0_TRUE)
    sp.omega3d[0:3] = [0.0, 0.0, 0.0]
    flags = []

    def sample():
        sens.omega0[0:3] = list(rng.normal(0, 3e-3, 3))
        sens.acc0[0:3] = list(f + rng.normal(0, 2e-2, 3))
        sens.omega3[0:3] = list(rng.normal(0, 3e-3, 3))
        sens.acc3[0:3] = list(f + rng.normal(0, 2e-2, 3))
        sens.q[0:3] = [0.0, 0.0, 0.0]
        sens.valid = lib.GIMBAL_VALID_ALL
    sample()
    power_up(lib, ffi, st, p, sens, sample)
    state = reals(ffi, st, "gimbal_state")
    k = None if field is None else abi.STATE.offset(field) + entry
    for t in range(TICKS_BEFORE + TICKS_AFTER):
        if t == TICKS_BEFORE and field is not None:
            state[k] = value
        sample()
        lib.gimbal_step(st, p, sens, sp, out)
        assert np.all(np.isfinite(list(out.tau))), (field, t)
        flags.append(out.status)
    a = ffi.new("gimbal_real[4]")
    lib.gimbal_state_attitude(st, a)
    return np.array(flags, np.uint32), np.array(list(a)), state.copy()


@pytest.mark.parametrize("value", [np.nan, 1e30, -1e30], ids=["nan", "+1e30", "-1e30"])
def test_a_corrupted_state_field_is_survived(c, params, value):
    """Each field in turn: REINIT within two windows, or (a field rewritten before anything
    reads it, or read through a gate that a NaN closes: one update skipped) an estimate within
    0.05 deg of the run without the fault."""
    real, ffi, lib = c
    seed = 20261216
    _, clean_r0, _ = _run(ffi, lib, None, 0, np.random.default_rng(seed), params.gravity)
    unread = []
    for f in abi.STATE.real_fields():
        entry = f.length // 2
        flags, r0, state = _run(ffi, lib, f.name, entry, np.random.default_rng(seed),
                                params.gravity, value)
        after = flags[TICKS_BEFORE:]
        # a re-initialisation says so: REINIT, or RESUMED / DIVERGED (a corrupted counter)
        reinit = np.flatnonzero(after & (lib.GIMBAL_MEKF_REINIT | lib.GIMBAL_MEKF_RESUMED
                                         | lib.GIMBAL_MEKF_DIVERGED))
        if len(reinit):
            assert reinit[0] <= DETECT_WINDOWS * WINDOW, (f.name, reinit[:3])
        else:             # rewritten before read, or read through a gate a NaN closes
            d = abs(float(kin.numeric(kin.quat_mul(kin.quat_conj(r0), clean_r0))[0]))
            assert np.degrees(2 * np.arccos(min(1.0, d))) < 0.05, f.name
            unread.append(f.name)
        assert np.all(np.isfinite(state)), f.name
        assert _tilt_deg(r0) < 0.5, (f.name, _tilt_deg(r0))
        # after the recovery, no flag but saturation
        late = after[-100:] & ~np.uint32(lib.GIMBAL_STATUS_SATURATED)
        assert np.all(late == 0), (f.name, hex(int(np.bitwise_or.reduce(late))))
    assert len(unread) < len(abi.STATE.real_fields()) // 2, unread
