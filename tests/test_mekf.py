"""The MEKF: generated C against the reference graphs, float stability over 10 minutes, bad
samples, and accuracy in the paper scenario with simulated sensors."""
import dataclasses
import importlib.util
from pathlib import Path

import casadi as ca
import cffi
import numpy as np
import pytest

from gimbalgen import abi
from gimbalgen.tick import DEG_FADE_TICKS, DEG_HOLD_TICKS
from gimbalgen import kinematics as kin
from gimbalgen.codegen import build_spec
from gimbalgen.codegen.cffi_build import load_generated, reals
from gimbalgen.codegen.render import render_variant
from gimbalgen.controller import N_RUNTIME, controller_function, runtime_vector
from gimbalgen.mekf import (DIAG_NAMES, N_EST, N_P, N_STATE, PARITY_RELEASE, RESUME_TICKS,
                            MekfReference, estimator_vector, unpack_P)
from gimbalgen.scenario import get_scenario
from gimbalgen.sensors import (SensorSim, in_sensor_axes, open_loop_truth, sample_many,
                               split_truth)
from gimbalgen.sil import run_closed_loop_mekf, run_mekf_offline
from gimbalgen.studies.estimators import offline_monte_carlo, simulate_estimators
from gimbalgen.studies.metrics import (attitude_error_inertial, estimator_errors, jitter_rms,
                                       summarise_camera)
from tests.conftest import after_power_up, power_up, random_quat

valid_mask, IMU0_ONLY = abi.valid_mask, abi.IMU0_ONLY

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ref(model):
    return MekfReference(model)


@pytest.fixture(scope="module", params=["double", "float"])
def c(request, params):
    mod = load_generated(params, request.param)
    return request.param, mod.ffi, mod.lib


def _random_state(ref, rng):
    """A plausible mid-run state: unit r0, small biases, SPD covariance, random window sums."""
    x = np.zeros(N_STATE)
    sl = abi.STATE.slice
    x[sl("r0")] = random_quat(rng)
    rv = rng.normal(0, 5e-3, 3)               # the rotation accumulated since the last fold
    x[sl("rot_v")], x[sl("rot_c")] = rv * np.sqrt(1 - rv @ rv), 1 - np.sqrt(1 - rv @ rv)
    x[sl("motion")] = rng.uniform(0, 0.5)
    x[sl("b0")], x[sl("b3")] = rng.normal(0, 3e-3, 3), rng.normal(0, 3e-3, 3)
    x[sl("vel")], x[sl("pos")] = rng.normal(0, 0.2, 3), rng.normal(0, 0.05, 3)
    sd = np.r_[np.full(3, 2e-3), np.full(6, 1e-3), np.full(3, 0.1), np.full(3, 0.05)]
    A = rng.normal(size=(15, 15)) * 0.3 + np.eye(15)
    P = np.diag(sd) @ (A @ A.T) @ np.diag(sd)
    x[sl("P")] = [P[i, j] for i in range(15) for j in range(i, 15)]
    q = rng.uniform(-0.8, 0.8, 3)
    x[sl("q_prev")], x[sl("dq")] = q, rng.normal(0, 0.5, 3)
    x[sl("m_prev")] = rng.normal(0, 0.5, 3)
    R30 = kin.numeric(kin.quat_rotmat(kin.PAPER.r03(q))).T
    x[sl("R30_prev")] = R30.ravel()
    x[sl("J_prev")] = rng.normal(0, 0.5, 9)
    x[sl("omega0")], x[sl("omega3_prev")] = rng.normal(0, 0.5, 3), rng.normal(0, 0.5, 3)
    x[sl("prev_ok")], x[sl("own_gyro")] = 1, 1
    x[sl("phase")] = ph = rng.integers(0, 10)
    n = rng.integers(1, max(ph, 1) + 1)       # samples so far in this window
    x[sl("gz")], x[sl("gR")], x[sl("gn")] = rng.normal(0, 1e-2, 3) * n, R30.ravel() * n, n
    x[sl("fa")], x[sl("fn")], x[sl("fw")] = rng.normal(0, 1, 3) + [-9.81 * n, 0, 0], n, n * 0.3
    for k in ("gz", "gR", "gn", "fa", "fn", "fw"):
        x[sl(k + "_w")] = x[sl(k)] * (1 if k in ("gn", "fn") else 1.01)   # counts: integers
    # a pending Joseph update (phases 3, 4, 6, 7): a gain with its U and S
    Hs = rng.normal(size=(3, 15))
    U = P @ Hs.T
    S = Hs @ U + np.eye(3) * 1e-4
    x[sl("jK")] = np.linalg.solve(S, U.T).T.ravel()
    x[sl("jU")], x[sl("jS")] = U.ravel(), S.ravel()
    # the monitor's state: some encoders dead-reckoned, counters and blames anywhere in range
    x[sl("q_held")] = rng.choice([0, 0, 3, 1e6], 3)
    x[sl("fault")], x[sl("calm")] = rng.choice([0, 0, 0, 1, 2, 3]), rng.integers(0, 20)
    x[sl("frozen")], x[sl("gate_run")] = rng.integers(0, 10, 4), rng.integers(0, 20)
    x[sl("raw_ok")] = rng.integers(0, 2)
    x[sl("tau_hold")] = rng.normal(0, 0.5, 3)
    x[sl("deg_run")] = rng.choice([0, 0, 30, 80, 130, 200])     # the hold, the fade, zero
    x[sl("deg_var")] = rng.uniform(0, 1e-4, 2)
    x[sl("ready")] = 1                         # past the power-up
    x[sl("q_raw_prev")] = q + rng.normal(0, 1e-3, 3)
    x[sl("w0_ok")], x[sl("w3_ok")] = rng.normal(0, 0.5, 3), rng.normal(0, 0.5, 3)
    q_meas = q + rng.normal(0, 1e-3, 3)
    sens = np.r_[rng.normal(0, 0.5, 3), rng.normal(0, 2, 3) + [-9.81, 0, 0],
                 rng.normal(0, 0.5, 3), rng.normal(0, 2, 3) + [-9.81, 0, 0], q_meas]
    return x, sens


def diag_status(names) -> int:
    """The GIMBAL_MEKF_* bits of these diagnoses (mekf.DIAG_NAMES)."""
    return sum(abi.DIAG_FLAGS[DIAG_NAMES.index(n)].mask for n in names)


def _struct_to_array(ffi, s, name):
    return reals(ffi, s, name).astype(float)


def test_mekf_step_matches_reference(c, model, ref, rng):
    """1,000 random states through gimbal_mekf_step (tick plus the scheduled kernel of the
    phase): double within 1e-10, float within 1e-5 of each field's scale over the set."""
    real, ffi, lib = c
    p = ffi.new("gimbal_params*")
    lib.gimbal_params_default(p)
    est = _struct_to_array(ffi, p, "gimbal_params")[abi.PARAMS.group_offset("estimator"):]
    st, sens, out = ffi.new("gimbal_state*"), ffi.new("gimbal_sensors*"), \
        ffi.new("gimbal_mekf_output*")
    dtype = np.float32 if real == "float" else np.float64
    ref_ = MekfReference(model, est)          # on the parameters as the C holds them
    got, want, got_o, want_o = [], [], [], []
    for _ in range(1000):
        x, z = _random_state(ref, rng)
        x, z = x.astype(dtype).astype(float), z.astype(dtype).astype(float)
        reals(ffi, st, "gimbal_state")[:] = x
        reals(ffi, sens, "gimbal_sensors")[:] = z
        sens.valid = lib.GIMBAL_VALID_ALL
        status = lib.gimbal_mekf_step(st, p, sens, out)
        xr, outr = ref_.step(x, z, np.ones(5))
        assert status == diag_status(ref_.last_diag), (hex(status), ref_.last_diag)
        got.append(_struct_to_array(ffi, st, "gimbal_state"))
        want.append(xr)
        got_o.append(_struct_to_array(ffi, out, "gimbal_mekf_output"))
        want_o.append(outr)
        a = ffi.new("gimbal_real[4]")
        lib.gimbal_state_attitude(st, a)          # the estimate held in the state
        np.testing.assert_allclose(list(a), np.array(ref_.f["mekf_attitude"](xr)).ravel(),
                                   atol=1e-10 if real == "double" else 1e-5)
    got, want = np.array(got), np.array(want)
    tol = 1e-10 if real == "double" else 1e-5
    for f in abi.STATE.real_fields():
        name, sl = f.name, abi.STATE.slice(f.name)
        scale = max(np.abs(want[:, sl]).max(), 1e-12)
        err = np.abs(got[:, sl] - want[:, sl]).max() / scale
        assert err < tol, (name, err)
    go, wo = np.array(got_o), np.array(want_o)
    assert np.abs(go - wo).max() / np.abs(wo).max() < tol


def test_gimbal_step_matches_reference(c, model, ref, params, rng):
    """The whole tick (estimator, then controller) against the reference graphs."""
    real, ffi, lib = c
    p = ffi.new("gimbal_params*")
    lib.gimbal_params_default(p)
    allp = _struct_to_array(ffi, p, "gimbal_params")
    k = abi.PARAMS.group_offset("estimator")
    rt, est = allp[:k], allp[k:]
    ctrl = controller_function(model)
    st, sens, sp = ffi.new("gimbal_state*"), ffi.new("gimbal_sensors*"), ffi.new("gimbal_setpoint*")
    out = ffi.new("gimbal_ctrl_output*")
    dtype = np.float32 if real == "float" else np.float64
    ref_ = MekfReference(model, est)
    tol = 1e-10 if real == "double" else 1e-5
    got, want = [], []
    for _ in range(200):
        x, z = _random_state(ref, rng)
        x, z = x.astype(dtype).astype(float), z.astype(dtype).astype(float)
        r3d = random_quat(rng).astype(dtype).astype(float)
        w3d = rng.normal(0, 0.3, 3).astype(dtype).astype(float)
        reals(ffi, st, "gimbal_state")[:] = x
        reals(ffi, sens, "gimbal_sensors")[:] = z
        sens.valid = lib.GIMBAL_VALID_ALL
        sp.r3d[0:4] = list(r3d)
        sp.omega3d[0:3] = list(w3d)
        lib.gimbal_step(st, p, sens, sp, out)
        xr, o = ref_.step(x, z, np.ones(5))
        o = abi.MEKF_OUTPUT.split(o)
        tau = kin.numeric(ctrl(o["q"], o["dq"], o["r0"], o["acc0"], o["omega3"], r3d, w3d,
                               o["omega0"], o["domega0"], rt)[0])
        # the held feedforward, faded; no feedback. The tick's own diagnosis and count: a
        # re-initialisation after the tick (RESUMED while still degraded) resets the state's
        if "degraded" in ref_.last_diag:
            n = min(x[abi.STATE.offset("deg_run")] + 1, RESUME_TICKS)
            fade = np.clip((DEG_HOLD_TICKS + DEG_FADE_TICKS - n) / DEG_FADE_TICKS, 0, 1)
            tau = np.clip(fade * x[abi.STATE.slice("tau_hold")], -params.tau_max, params.tau_max)
        got.append(list(out.tau))
        want.append(tau)
    got, want = np.array(got), np.array(want)
    assert np.abs(got - want).max() / np.abs(want).max() < tol


def test_bad_samples_are_rejected_and_the_state_stays_finite(params, rng):
    mod = load_generated(params, "float")
    ffi, lib = mod.ffi, mod.lib
    p, st = ffi.new("gimbal_params*"), ffi.new("gimbal_state*")
    sens, out = ffi.new("gimbal_sensors*"), ffi.new("gimbal_mekf_output*")
    lib.gimbal_params_default(p)
    r0 = np.array([np.cos(np.pi / 4), 0, np.sin(np.pi / 4), 0])
    f = kin.numeric(kin.quat_rotmat(r0)).T @ [0, 0, 9.81]

    def still():
        # with a little noise: bit-identical samples are a frozen sensor (GIMBAL_MEKF_FROZEN)
        sens.omega0[0:3] = list(np.array([0.001, -0.002, 0.0005]) + rng.normal(0, 3e-3, 3))
        sens.acc0[0:3] = list(f + rng.normal(0, 0.01, 3))
        sens.omega3[0:3] = list(np.array([0.0, 0.001, 0.0]) + rng.normal(0, 3e-3, 3))
        sens.acc3[0:3] = list(f + rng.normal(0, 0.01, 3))
        sens.q[0:3] = [0.0, 0.0, 0.0]
        sens.valid = lib.GIMBAL_VALID_ALL
    still()
    power_up(lib, ffi, st, p, sens, still)
    cases = [("omega0", float("nan"), lib.GIMBAL_MEKF_REJECT_OMEGA0),
             ("acc0", float("inf"), lib.GIMBAL_MEKF_REJECT_ACC0),
             ("omega3", 100.0, lib.GIMBAL_MEKF_REJECT_OMEGA3),        # beyond full scale
             ("acc3", float("nan"), lib.GIMBAL_MEKF_REJECT_ACC3),
             ("q", float("nan"), lib.GIMBAL_MEKF_REJECT_Q)]
    for name, bad, flag in cases:
        for k in range(30):
            still()
            getattr(sens, name)[1] = bad
            assert lib.gimbal_mekf_step(st, p, sens, out) & flag
            assert np.all(np.isfinite(_struct_to_array(ffi, st, "gimbal_state")))
        still()
        sens.valid = lib.GIMBAL_VALID_ALL & ~valid_mask([name])
        assert lib.gimbal_mekf_step(st, p, sens, out) & flag
    # both gyros gone: coasting, still finite
    still()
    sens.valid = lib.GIMBAL_VALID_ACC0 | lib.GIMBAL_VALID_ACC3 | lib.GIMBAL_VALID_Q
    assert lib.gimbal_mekf_step(st, p, sens, out) & lib.GIMBAL_MEKF_COASTING
    # IMU3 missing for 2 s: the filter coasts on IMU0 and stays at the truth
    for k in range(2000):
        still()
        sens.valid = lib.GIMBAL_VALID_OMEGA0 | lib.GIMBAL_VALID_ACC0 | lib.GIMBAL_VALID_Q
        lib.gimbal_mekf_step(st, p, sens, out)
    err = kin.numeric(kin.quat_mul(kin.quat_conj(r0), np.array(list(out.r0))))
    assert np.rad2deg(2 * np.abs(err[1:3])).max() < 0.2
    assert abs(np.linalg.norm(list(out.r0)) - 1) < 1e-6


@pytest.mark.parametrize("real", ["float", "double"])
def test_full_scale_rejects_non_finite_samples(params, real):
    """One comparison against abi.SATURATION of the full scale rejects NaN, inf, beyond-range and
    clipped samples, because the full scale itself is finite: a non-finite one is refused by
    gimbal_params_check before any sample is looked at."""
    mod = load_generated(params, real)
    ffi, lib = mod.ffi, mod.lib
    p, st = ffi.new("gimbal_params*"), ffi.new("gimbal_state*")
    sens, out = ffi.new("gimbal_sensors*"), ffi.new("gimbal_mekf_output*")
    lib.gimbal_params_default(p)
    sens.acc0[0:3] = sens.acc3[0:3] = [-9.81, 0.0, 0.0]
    sens.valid = lib.GIMBAL_VALID_ALL
    power_up(lib, ffi, st, p, sens)
    dtype = np.float32 if real == "float" else np.float64
    limit = dtype(abi.SATURATION) * dtype(p.gyro_range)     # as the C computes it
    for bad in (float("inf"), -float("inf"), float("nan"), 1.01 * p.gyro_range, p.gyro_range,
                -p.gyro_range, limit):                      # clipped: a bound, not a rate
        sens.omega0[1] = bad
        assert lib.gimbal_mekf_step(st, p, sens, out) == lib.GIMBAL_MEKF_REJECT_OMEGA0
    sens.omega0[1] = np.nextafter(limit, dtype(0))
    assert lib.gimbal_mekf_step(st, p, sens, out) == 0
    for scale in (float("inf"), float("nan")):
        p.gyro_range = scale
        assert lib.gimbal_params_check(p) == (lib.GIMBAL_PARAMS_ESTIMATOR
                                              | lib.GIMBAL_PARAMS_NONFINITE)
        assert lib.gimbal_mekf_step(st, p, sens, out) == lib.GIMBAL_STATUS_BAD_PARAMS


HARNESS = """
void run_many(void *init, void *step, void *attitude, void *s, const void *p, const double *sens,
              long n, double *r0, double *P, long every);
void sizes(long out[3]);
"""
# The loop alone, on the functions of the generated module (load_generated's, cached by content):
# compiling gimbal.c again for it would cost more than the 600,000 steps.
HARNESS_SRC = """
#include "gimbal.h"
typedef uint32_t (*init_fn)(gimbal_state *, const gimbal_params *, const gimbal_sensors *);
typedef int (*step_fn)(gimbal_state *, const gimbal_params *, const gimbal_sensors *,
                       gimbal_mekf_output *);
typedef void (*attitude_fn)(const gimbal_state *, gimbal_real *);
void sizes(long out[3]) {
  out[0] = (long)sizeof(gimbal_state); out[1] = (long)sizeof(gimbal_params);
  out[2] = (long)sizeof(gimbal_real);
}
void run_many(void *init, void *step, void *attitude, void *s_, const void *p_,
              const double *sens, long n, double *r0, double *P, long every) {
  gimbal_state *s = s_; const gimbal_params *p = p_;
  gimbal_sensors in; gimbal_mekf_output out; gimbal_real a[4]; long k; int j;
  in.valid = GIMBAL_VALID_ALL;
  for (k = 0; k < n; ++k) {
    const double *z = sens + NS_ * k;
    for (j = 0; j < 3; ++j) {
COPY_
    }
    if (k == 0) ((init_fn)init)(s, p, &in);
    ((step_fn)step)(s, p, &in, &out);
    ((attitude_fn)attitude)(s, a);
    for (j = 0; j < 4; ++j) r0[4 * k + j] = (double)a[j];
    if (k % every == 0) for (j = 0; j < NP_; ++j) P[NP_ * (k / every) + j] = (double)s->P[j];
  }
}
"""


def rotation_matrices(rows: np.ndarray) -> np.ndarray:
    """R(r) (n, 3, 3) of rows of unit quaternions, kinematics' graph mapped over them."""
    r = ca.SX.sym("r", 4)
    f = ca.Function("R", [r], [ca.vec(kin.quat_rotmat(r))]).map(len(rows))
    # each column vec(R), column-major: read as rows of 3, R^T
    return np.array(f(rows.T)).T.reshape(-1, 3, 3).transpose(0, 2, 1)


def _harness(params, real, tmp):
    """(the generated module, run_many(st, p, sens, n, r0, P, every) on its functions)."""
    mod = load_generated(params, real)
    d = tmp / real
    d.mkdir(parents=True, exist_ok=True)
    (d / "gimbal.h").write_text(render_variant(build_spec(params), real)["gimbal.h"])
    ffi = cffi.FFI()
    ffi.cdef(HARNESS)
    ffi.set_source(f"_harness_{real}", HARNESS_SRC.replace("NP_", str(N_P))
                   .replace("NS_", str(abi.SENSORS.n_reals()))
                   .replace("COPY_", "\n".join(
                       f"      in.{f.name}[j] = (gimbal_real)z[{abi.SENSORS.offset(f.name)} + j];"
                       for f in abi.SENSORS.real_fields())),
                   include_dirs=[str(d)], extra_compile_args=["-std=c99", "-O2"])
    so = ffi.compile(tmpdir=str(tmp))
    sp = importlib.util.spec_from_file_location(f"_harness_{real}", so)
    m = importlib.util.module_from_spec(sp)
    sp.loader.exec_module(m)

    # the loop reads the structs the module allocates: the same layout, from the same header
    got = m.ffi.new("long[3]")
    m.lib.sizes(got)
    assert list(got) == [mod.ffi.sizeof(t) for t in ("gimbal_state", "gimbal_params",
                                                     "gimbal_real")]
    fns = [mod.ffi.cast("void *", mod.ffi.addressof(mod.lib, name)) for name in
           ("gimbal_state_init", "gimbal_mekf_step", "gimbal_state_attitude")]

    def run_many(st, p, sens, r0, P, every):
        n = len(sens)
        for a, shape in ((sens, (n, abi.SENSORS.n_reals())), (r0, (n, 4)),
                         (P, (-(-n // every), N_P))):
            assert a.dtype == np.float64 and a.flags.c_contiguous and a.shape == shape
        buf = m.ffi.from_buffer
        m.lib.run_many(*fns, st, p, buf("double[]", sens), n, buf("double[]", r0),
                       buf("double[]", P), every)
    return mod, run_many


def test_ten_minutes_in_float(model, params, tmp_path):
    """600,000 steps through the float C: P stays symmetric positive definite (packed storage
    keeps it symmetric), |r0| within 1e-6 of 1, the whole attitude within 0.01 deg of the double
    C, on two power-ups (sensor seeds) of the same motion. What makes it: the attitude error
    taken in the inertial frame (the yaw's large variance on a coordinate of its own, not mixed
    into the tilt's), and the per-tick rotation accumulated in small quantities, folded into r0
    once per window (docs/mekf.md)."""
    n, every = 600_000, 1000
    t = np.arange(n) * params.controller.Ts - 2.0
    truth = open_loop_truth(model, get_scenario("paper"), t)
    libs = {real: _harness(params, real, tmp_path) for real in ("double", "float")}
    for seed in (None, 1):
        sens = sample_many(SensorSim(params, seed), truth)
        res = {}
        for real, (mod, run_many) in libs.items():
            ffi = mod.ffi
            p, st = ffi.new("gimbal_params*"), ffi.new("gimbal_state*")
            mod.lib.gimbal_params_default(p)
            r0, P = np.zeros((n, 4)), np.zeros((-(-n // every), N_P))
            run_many(st, p, np.ascontiguousarray(sens), r0, P, every)
            res[real] = (r0, P)
        rf, Pf = res["float"]
        rd, _ = res["double"]
        assert np.abs(np.linalg.norm(rf, axis=1) - 1).max() < 1e-6
        ready = int(round(params.estimator.warmup_time / params.controller.Ts)) + 1
        for packed in Pf[ready // every + 1:]:            # after the power-up
            assert np.linalg.eigvalsh(unpack_P(packed))[0] > 0
        # angle of rd* (x) rf, robustly (atan2 of the vector part, not arccos of the dot product)
        w = np.einsum("ij,ij->i", rd, rf)
        v = rd[:, :1] * rf[:, 1:] - rf[:, :1] * rd[:, 1:] - np.cross(rd[:, 1:], rf[:, 1:])
        ang = np.rad2deg(2 * np.arctan2(np.linalg.norm(v, axis=1), np.abs(w)))
        e_I = np.einsum("nij,nj->ni", rotation_matrices(rd[::100]),
                        2 * np.sign(w[::100, None]) * v[::100])
        tilt = np.rad2deg(np.hypot(e_I[:, 0], e_I[:, 1]))
        assert tilt.max() < 0.01, (seed, tilt.max())
        assert ang.max() < 0.01, (seed, ang.max())


@pytest.fixture(scope="module")
def paper_mekf(model):
    return simulate_estimators(model, get_scenario("paper"))


def test_estimator_accuracy_in_the_paper_scenario(paper_mekf):
    """The estimator's targets on the default sensor seed: horizontal RMS <= 0.1 deg, max
    <= 0.3 deg; far better than the Mahony filter of the usual open-source firmware, on both
    measures. (Against IMU0 alone, both IMUs win on average over power-ups, not on every one:
    test_camera_targets_over_power_ups.)"""
    e = paper_mekf["estimators"]
    assert e["mekf"]["horizontal_rms_deg"] <= 0.1
    assert e["mekf"]["horizontal_max_deg"] <= 0.3
    assert 10 * e["mekf"]["horizontal_rms_deg"] < e["mahony_imu0"]["horizontal_rms_deg"]
    assert 10 * e["mekf"]["horizontal_max_deg"] < e["mahony_imu0"]["horizontal_max_deg"]


def test_both_imus_over_power_ups(model, paper_mekf):
    """Over 8 power-ups (turn-on biases and noise per seed) on the paper motion: the accuracy
    targets hold on every seed, and the second IMU pays where it must: the drift about the
    vertical is at most half (IMU3 through the encoders observes IMU0's vertical bias once the
    joints move; IMU0 alone has only the still-handle calibration of the 0.1 s power-up, whose
    mean is 0.016 deg/s uncertain), and below 1 deg/min on average.

    Not asserted, because not reached on every power-up: a lower horizontal RMS than IMU0 only.
    Both IMUs are ahead on average (asserted on closed loops in
    test_camera_targets_over_power_ups; the offline comparison over 32 power-ups is in
    docs/results.md), not on each: where IMU0's own turn-on biases are tiny, IMU0 alone is
    ahead."""
    mc = offline_monte_carlo(model, paper_mekf["series"]["run"], range(1, 9))
    assert max(r["horizontal_rms_deg"] for r in mc["mekf"]) <= 0.1
    assert max(r["horizontal_max_deg"] for r in mc["mekf"]) <= 0.3
    drift = {n: np.mean([abs(r["vertical_drift_deg_per_min"]) for r in v]) for n, v in mc.items()}
    assert 2 * drift["mekf"] < drift["mekf_imu0_only"] and drift["mekf"] < 1.0, drift


def test_camera_with_everything_real(paper_mekf, model):
    """The camera targets with the tuned 10 Hz loop and the handle-rotation feedforward
    (the defaults): alpha and beta within 0.3 deg, jitter above 1 Hz <= 0.02 deg RMS on every
    angle; finite drift, no flag but the (expected) first-tick one."""
    cam = paper_mekf["proposed_mekf"]
    assert cam["max_abs_error_deg"]["alpha"] <= 0.3
    assert cam["max_abs_error_deg"]["beta"] <= 0.3
    assert max(cam["jitter_rms_deg"].values()) <= 0.02, cam["jitter_rms_deg"]
    assert np.isfinite(cam["gamma_drift_deg_per_min"])
    assert np.all(after_power_up(paper_mekf["series"]["run"].status, model.params)
                  & ~np.uint32(1) == 0)                                 # SATURATED at most


def test_camera_targets_over_power_ups(model):
    """The same targets on four more power-ups (sensor seeds 1-4: other turn-on biases, noise);
    and on these closed loops the two-IMU estimate of r_I^0 beats the same filter on IMU0 alone
    horizontally, on average over the power-ups (RMS and max). Not on each: where IMU0's own
    turn-on biases are tiny, IMU0 alone is ahead (seed 1 here, and the default seed)."""
    est = {"both": [], "imu0": []}
    for seed in range(1, 5):
        run = run_closed_loop_mekf(model, get_scenario("paper"), seed=seed)
        cam = summarise_camera(run)
        assert cam["max_abs_error_deg"]["alpha"] <= 0.3, (seed, cam["max_abs_error_deg"])
        assert cam["max_abs_error_deg"]["beta"] <= 0.3, (seed, cam["max_abs_error_deg"])
        assert max(cam["jitter_rms_deg"].values()) <= 0.02, (seed, cam["jitter_rms_deg"])
        r_imu0 = run_mekf_offline(model, run.sensors, valid_mask(IMU0_ONLY), "float")
        est["both"].append(estimator_errors(run.t, run.r0_true, run.r0_est))
        est["imu0"].append(estimator_errors(run.t, run.r0_true, r_imu0))
    for key in ("horizontal_rms_deg", "horizontal_max_deg"):
        both, imu0 = (np.mean([r[key] for r in est[k]]) for k in ("both", "imu0"))
        assert both < 0.8 * imu0, (key, both, imu0)


def test_the_published_law_misses_the_jitter_target(model, paper_mekf):
    """Why the rotational feedforward: the same run with eq. (21) as published (rot_ff = 0 at run
    time) leaves the 1.0 and 1.2 Hz handle rotation in the camera, several times the jitter."""
    cam0 = summarise_camera(run_closed_loop_mekf(model, get_scenario("paper"), rot_ff=0.0))
    j0, j1 = cam0["jitter_rms_deg"], paper_mekf["proposed_mekf"]["jitter_rms_deg"]
    assert j0["alpha"] > 0.02
    assert j0["alpha"] > 3 * j1["alpha"], (j0, j1)
    assert cam0["max_abs_error_deg"]["alpha"] > paper_mekf["proposed_mekf"]["max_abs_error_deg"][
        "alpha"]


def test_both_gyros_halve_the_attitude_noise(model, params):
    """Handle and joints still, the gyros' white noise alone, the accelerometers switched off
    (valid bits clear) after the power-up, so that the attitude error is the propagation's: with
    both gyros averaged (IMU3's through the encoders) its spread after t is N_g sqrt(t / 2) per
    axis, with IMU0's alone N_g sqrt(t). 12 seeded power-ups of 20 s, each on a trembling
    handle (IMU0's rate 0.05 rad/s RMS): no still-handle bias calibration, so that both gyros'
    biases start alike and their corrections cancel in the average. (With the accelerometers
    on, the position bound corrects the tilt, and through the noise of the horizontal specific
    force it also nudges the yaw on a still handle.)"""
    n, g = 20_000, params.gravity
    q = np.array([0.3, -0.2, 0.5])
    R03 = np.array(kin.numeric(kin.quat_rotmat(kin.PAPER.r03(q))))
    mod = load_generated(params, "double")
    ffi, lib = mod.ffi, mod.lib
    p, st = ffi.new("gimbal_params*"), ffi.new("gimbal_state*")
    sens, out = ffi.new("gimbal_sensors*"), ffi.new("gimbal_mekf_output*")
    lib.gimbal_params_default(p)
    p.earth_rate_up = 0.0                        # these gyros do not see the Earth turn
    zc, r0 = reals(ffi, sens, "gimbal_sensors"), ffi.new("gimbal_real[4]")
    err = {"both": [], "imu0": []}
    for sd in range(12):
        sim = SensorSim(params, 100 + sd)
        z = np.hstack([sim.rng.normal(0, sim.sg, (n, 3)), np.tile([0, 0, g], (n, 1)),
                       sim.rng.normal(0, sim.sg, (n, 3)), np.tile(R03.T @ [0, 0, g], (n, 1)),
                       np.tile(q, (n, 1))])
        for name, v in (("both", valid_mask(("omega0", "omega3", "q"))),
                        ("imu0", valid_mask(("omega0", "q")))):
            zc[:] = z[0]
            sens.valid = lib.GIMBAL_VALID_ALL
            tremor = np.random.default_rng(sd)

            def trembling():
                sens.omega0[0:3] = list(tremor.normal(0, 0.05, 3))
            ticks = power_up(lib, ffi, st, p, sens, trembling)
            assert list(st.b0) == [0.0, 0.0, 0.0]             # not still: no calibration
            sens.valid = v
            lib.gimbal_state_attitude(st, r0)
            start = np.array(list(r0))
            for zz in z[ticks:]:
                zc[:] = zz
                lib.gimbal_mekf_step(st, p, sens, out)
            err[name].append(attitude_error_inertial(start[None], np.array(list(out.r0))[None])[0])
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in err.items()}   # per axis
    rw = params.estimator.gyro_noise * np.sqrt((n - 100) * params.controller.Ts)
    assert 0.75 < rms["imu0"] / rw < 1.25, (rms, rw)
    assert 0.75 < rms["both"] / (rw / np.sqrt(2)) < 1.25, (rms, rw)


def test_angular_acceleration_tracking(model, paper_mekf):
    """The estimate of domega_0 the rotational feedforward uses (docs/mekf.md), against the
    scenario's exact one: below 5 Hz (where the feedforward acts) within 2 % of the signal, and a
    broadband noise of well under 1 rad/s^2 RMS from the gyro's white noise."""
    run = paper_mekf["series"]["run"]
    sc = get_scenario("paper")
    out = run_mekf_offline(model, run.sensors, valid_mask(abi.ALL_SENSORS), outputs=True)
    sel = run.t >= 0
    true = np.array([kin.numeric(sc.base(t)[2]) for t in run.t[sel]])
    err = out["domega0"][sel] - true
    slow = np.sqrt(np.mean((err - err.mean(axis=0)) ** 2, axis=0) - jitter_rms(run.t[sel], err,
                                                                                 5.0) ** 2)
    assert np.all(slow < 0.02 * np.sqrt(np.mean(true ** 2, axis=0))), slow
    assert np.all(np.sqrt(np.mean(err ** 2, axis=0)) < 1.0)


def test_jitter_rms_is_the_content_above_the_cut():
    """jitter_rms on signals with known answers: a sine above 1 Hz keeps its RMS; a slow sine
    and a ramp (a drift) leak little above the cut (the mirrored extension has no jump at the
    ends, only a kink: a 2 deg ramp reads 0.003 deg, where the plain periodic extension would
    read its sawtooth's 0.15 deg). The leak only ever adds: the figure errs on the safe side."""
    t = np.arange(10000) * 1e-3
    hi = 0.03 * np.sin(2 * np.pi * 2.3 * t)
    lo = 0.5 * np.sin(2 * np.pi * 0.3 * t)
    ramp = 0.2 * t
    j = jitter_rms(t, np.c_[hi, lo, ramp, hi + lo + ramp])
    assert abs(j[0] - 0.03 / np.sqrt(2)) < 1e-2 * 0.03
    assert j[1] < 0.03 * 0.5
    assert j[2] < 0.002 * 2.0
    assert abs(j[3] - np.sqrt(j[0] ** 2 + j[1] ** 2 + j[2] ** 2)) < 0.1 * j[3]


def test_estimator_parameters_are_in_the_params_struct(params):
    assert len(runtime_vector(params)) == N_RUNTIME
    assert len(estimator_vector(params)) == N_EST
    assert abi.PARAMS.n_reals() == N_RUNTIME + N_EST


@pytest.mark.parametrize("real", ["float", "double"])
def test_one_tick_encoder_glitch_is_rejected(params, real, rng):
    """The glitch the fuzz harness found (tests/fuzz/README.md): one encoder reading 0.5 rad for
    the last tick of an update window, every sample valid, the handle still and level. Before
    the step test it threw IMU0's gyro-bias estimate to 12.7 rad/s and the torque to tau_max;
    now the sample is rejected (FAULT_Q) and the biases stay at noise level."""
    mod = load_generated(params, real)
    ffi, lib = mod.ffi, mod.lib
    p, st = ffi.new("gimbal_params*"), ffi.new("gimbal_state*")
    sens, sp, out = ffi.new("gimbal_sensors*"), ffi.new("gimbal_setpoint*"), \
        ffi.new("gimbal_ctrl_output*")
    lib.gimbal_params_default(p)
    sp.r3d[0] = 1.0

    def sample(t):
        sens.omega0[0:3] = list(rng.normal(0, 3e-3, 3))
        sens.omega3[0:3] = list(rng.normal(0, 3e-3, 3))
        sens.acc0[0:3] = list(np.array([0, 0, 9.81]) + rng.normal(0, 0.02, 3))
        sens.acc3[0:3] = list(np.array([0, 0, 9.81]) + rng.normal(0, 0.02, 3))
        sens.q[0:3] = [0.0, 0.5 if t == 19 else 0.0, 0.0]
        sens.valid = lib.GIMBAL_VALID_ALL
    sample(0)
    power_up(lib, ffi, st, p, sens, lambda: sample(0))
    status, tau = [], []
    for t in range(2000):
        sample(t)
        status.append(lib.gimbal_step(st, p, sens, sp, out))
        tau.append(list(out.tau))
    assert status[19] & lib.GIMBAL_MEKF_FAULT_Q
    # the encoders blamed until PARITY_RELEASE consistent ticks after the glitch's two jumps
    assert not any(s & lib.GIMBAL_MEKF_FAULT_Q for s in status[21 + PARITY_RELEASE + 1:])
    assert np.abs(list(st.b0)).max() < 0.01 and np.abs(list(st.b3)).max() < 0.01
    assert np.all(np.abs(np.array(tau)).max(axis=0) < np.array(list(p.tau_max)))


@pytest.mark.parametrize("real", ["float", "double"])
def test_power_up_calibrates_the_gyro_bias_on_a_still_handle(params, real):
    """A still handle (a constant rate: the bias) through the 0.1 s power-up: b0 is that rate
    less the Earth's vertical part; a trembling one, or a power-up of fewer than WARM_STILL_MIN
    samples (no spread to judge), leaves b0 = 0. READY after exactly warmup_time / Ts ticks."""
    mod = load_generated(params, real)
    ffi, lib = mod.ffi, mod.lib
    p, st, sens = ffi.new("gimbal_params*"), ffi.new("gimbal_state*"), ffi.new("gimbal_sensors*")
    lib.gimbal_params_default(p)
    bias = np.array([2e-3, -3e-3, 1e-3])
    rng = np.random.default_rng(7)

    def still():
        sens.omega0[0:3] = list(bias)
    sens.acc0[0:3] = sens.acc3[0:3] = [-params.gravity, 0.0, 0.0]
    sens.q[0:3] = [0.0, 0.0, 0.0]
    sens.valid = lib.GIMBAL_VALID_ALL
    still()
    assert power_up(lib, ffi, st, p, sens, still) == round(p.warmup_time / params.controller.Ts)
    up0 = np.array(list(st.up0))                    # frame 0's vertical: +x0 up here
    np.testing.assert_allclose(up0, [-1, 0, 0], atol=1e-6)
    want = bias - p.earth_rate_up * up0
    np.testing.assert_allclose(list(st.b0), want, atol=1e-6 if real == "float" else 1e-12)

    def trembling():
        sens.omega0[0:3] = list(bias + rng.normal(0, 0.05, 3))
    power_up(lib, ffi, st, p, sens, trembling)
    assert list(st.b0) == [0.0, 0.0, 0.0]
    p.warmup_time = 0.005                            # 5 samples: too few to call it still
    power_up(lib, ffi, st, p, sens, still)
    assert list(st.b0) == [0.0, 0.0, 0.0]


def test_imu3_fallback_follows_the_motion(model, params):
    """With IMU0's gyro excluded, the base rate comes from IMU3's through the encoders (eq. 9,
    docs/mekf.md): on exact samples of a moving handle (the paper scenario's hand motion, the
    joints turning against it; no noise, bias, quantisation or Earth rate), 100 ms of it leave
    the attitude where IMU0's gyro leaves it. The encoder increments are the joints' mean rate
    over a tick; taken as the rate at its end, the fallback lagged half a tick behind the
    joints and kept (Ts/2) times the change of their rate as a heading error."""
    Ts = params.controller.Ts
    sc = get_scenario("paper", params.scenario)
    # the motion of a closed loop: the joints turn against the hand (open_loop_truth's sweeps
    # are slow)
    loop = run_closed_loop_mekf(model, dataclasses.replace(sc, duration=3.1), "float",
                                t_still=0.2, seed=1)
    t, tr = loop.t, split_truth(loop.truth)
    ax = in_sensor_axes(params, tr, earth=False)
    z = np.zeros((len(t), abi.SENSORS.n_reals()))
    for name, v in dict(omega0=ax["omega0"], acc0=ax["f0"], omega3=ax["omega3"], acc3=ax["f3"],
                        q=ax["q"]).items():
        z[:, abi.SENSORS.slice(name)] = v
    mod = load_generated(params, "double")
    ffi, lib = mod.ffi, mod.lib
    p, st = ffi.new("gimbal_params*"), ffi.new("gimbal_state*")
    sens, out = ffi.new("gimbal_sensors*"), ffi.new("gimbal_mekf_output*")
    lib.gimbal_params_default(p)
    p.earth_rate_up = 0.0
    zc = reals(ffi, sens, "gimbal_sensors")
    zc[:] = z[0]
    sens.valid = lib.GIMBAL_VALID_ALL
    power_up(lib, ffi, st, p, sens)
    k_fault = int(np.flatnonzero(t >= 3.0 - 1e-9)[0])
    for zz in z[1:k_fault]:
        zc[:] = zz
        lib.gimbal_mekf_step(st, p, sens, out)
    state = ffi.new("gimbal_state*", st[0])
    ends = {}
    for name, valid in (("both", lib.GIMBAL_VALID_ALL),
                        ("imu3", lib.GIMBAL_VALID_ALL & ~valid_mask(["omega0"]))):
        st2 = ffi.new("gimbal_state*", state[0])
        sens.valid = valid
        for zz in z[k_fault:]:
            zc[:] = zz
            status = lib.gimbal_mekf_step(st2, p, sens, out)
        ends[name] = (np.array(list(out.r0)), status)
    assert ends["imu3"][1] & lib.GIMBAL_MEKF_REJECT_OMEGA0
    turned = np.linalg.norm(attitude_error_inertial(tr["r0"][k_fault][None], tr["r0"][-1][None]))
    assert turned > np.deg2rad(5)                             # the handle turns meanwhile
    d = attitude_error_inertial(ends["both"][0][None], ends["imu3"][0][None])[0]
    assert np.rad2deg(np.linalg.norm(d)) < 0.005, np.rad2deg(d)
