"""Closed loop with everything real (issue 4): simulated sensors -> generated MEKF -> generated
controller -> full plant; plus the estimator comparisons on the same sensor stream.

The run starts with the handle held still for ``t_still`` seconds (power-up: the filter
initialises from the first sample and converges); errors count from the start of the motion.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from . import kinematics as kin
from .jit import compile_function
from .model import GimbalModel
from .scenario import Scenario, get_scenario
from .sensors import TRUTH_FIELDS, SensorSim, split_truth, truth_expressions
from .sim import N_X, _pieces, _rk4, initial_state, wrap_angle

__all__ = ["EstRun", "run_closed_loop_mekf", "estimator_errors", "mahony", "run_mekf_offline",
           "jitter_rms", "summarise_camera", "offline_monte_carlo", "bandwidth_gains",
           "attitude_error_inertial"]

N_TRUTH = sum(n for _, n in TRUTH_FIELDS)
DEG = 180 / np.pi


@functools.lru_cache(maxsize=4)
def _compiled(model: GimbalModel, scenario_name: str, n_sub: int):
    sc = get_scenario(scenario_name)
    Ts = model.params.controller.Ts
    rhs, _, _ = _pieces(model, sc)
    x, t, tau = ca.SX.sym("x", N_X), ca.SX.sym("t"), ca.SX.sym("tau", 3)
    tr = truth_expressions(model, sc, x, t, tau)
    r3 = tr[N_TRUTH - 4:]
    err = wrap_angle(kin.abg_from_quat(r3) - kin.abg_from_quat(x[6:10]))
    truth = ca.Function("truth", [x, t, tau], [tr, sc.omega3d(t), err])
    X, Tk, TAU = ca.MX.sym("x", N_X), ca.MX.sym("t"), ca.MX.sym("tau", 3)
    xn = _rk4(rhs, X, Tk, TAU, Ts, n_sub)
    step = ca.Function(f"gg_est_{scenario_name}_{n_sub}", [X, Tk, TAU],
                       [xn, *truth(xn, Tk + Ts, TAU)])
    return compile_function(step), compile_function(
        ca.Function(f"gg_truth_{scenario_name}", [x, t, tau], truth.call([x, t, tau])))


@dataclass
class EstRun:
    t: np.ndarray            # s, negative during the still start
    err_abg: np.ndarray      # rad, camera attitude error (true r_I^3 vs r_{I,d}^3)
    r0_true: np.ndarray
    r0_est: np.ndarray
    tau: np.ndarray
    status: np.ndarray
    sensors: np.ndarray      # the sensor stream, (n, 15)
    turn_on: dict
    truth: np.ndarray        # the exact sensor quantities (rows of TRUTH_FIELDS)


def bandwidth_gains(f_hz: float, zeta: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
    """Lambda0 = w^2, Lambda1 = 2 zeta w per joint for a feedback bandwidth f_hz [Hz] (eq. 30)."""
    w = 2 * np.pi * f_hz
    return np.full(3, w * w), np.full(3, 2 * zeta * w)


def run_closed_loop_mekf(model: GimbalModel, scenario: Scenario, real: str = "float",
                         t_still: float = 2.0, valid: int | None = None, seed: int | None = None,
                         n_sub: int = 5, gains: tuple | None = None,
                         rot_ff: float | None = None, overrides: dict | None = None) -> EstRun:
    """``gains``: (Lambda0, Lambda1) and ``rot_ff`` (the weight of the handle-rotation
    feedforward) set in gimbal_params at run time instead of the defaults; ``overrides``: other
    gimbal_params fields (tuning studies)."""
    from .codegen.cffi_build import load_generated
    params = model.params
    Ts = params.controller.Ts
    mod = load_generated(params, real)
    ffi, lib = mod.ffi, mod.lib
    p = ffi.new("gimbal_params*")
    lib.gimbal_params_default(p)
    if gains is not None:
        p.lambda0[0:3] = [float(v) for v in gains[0]]
        p.lambda1[0:3] = [float(v) for v in gains[1]]
    if rot_ff is not None:
        p.rot_ff = float(rot_ff)
    for k, v in (overrides or {}).items():
        setattr(p, k, v)
    st, sens = ffi.new("gimbal_state*"), ffi.new("gimbal_sensors*")
    sp, out = ffi.new("gimbal_setpoint*"), ffi.new("gimbal_ctrl_output*")
    valid = lib.GIMBAL_VALID_ALL if valid is None else valid
    step, truth_fn = _compiled(model, scenario.name, n_sub)
    sim = SensorSim(params, seed)
    n = int(round((scenario.duration + t_still) / Ts))
    t0 = -t_still
    x = initial_state(model, scenario)
    tr, w3d, err = (np.array(v).ravel() for v in truth_fn(x, t0, np.zeros(3)))
    dtype = np.float32 if real == "float" else np.float64
    sens_buf = np.frombuffer(ffi.buffer(sens, 15 * np.dtype(dtype).itemsize), dtype=dtype)
    sens.valid = valid
    r0_est = ffi.new("gimbal_real[4]")
    T, E, R0t, R0e, TAU, STA, SEN = (np.empty(n), np.empty((n, 3)), np.empty((n, 4)),
                                     np.empty((n, 4)), np.empty((n, 3)),
                                     np.empty(n, np.uint32), np.empty((n, 15)))
    TR = np.empty((n, N_TRUTH))
    for k in range(n):
        t = t0 + k * Ts
        TR[k] = tr
        truth = split_truth(tr)
        z = sim.sample(truth)
        sens_buf[:] = z
        if k == 0:
            lib.gimbal_state_init(st, p, sens)
        sp.r3d[0:4] = [float(v) for v in x[6:10]]
        sp.omega3d[0:3] = [float(v) for v in w3d]
        STA[k] = lib.gimbal_step(st, p, sens, sp, out)
        tau = np.array(list(out.tau))
        lib.gimbal_state_attitude(st, r0_est)
        T[k], E[k], R0t[k], R0e[k], TAU[k], SEN[k] = t, err, truth["r0"], list(r0_est), tau, z
        x, tr, w3d, err = (np.array(v).ravel() for v in step(x, t, tau))
    return EstRun(T, E, R0t, R0e, TAU, STA, SEN, sim.turn_on, TR)


def offline_monte_carlo(model: GimbalModel, run: EstRun, seeds, real: str = "double") -> dict:
    """The MEKF with both IMUs and with IMU0 only on other sensor realisations of the same
    motion (run.truth): per seed a new power-up (turn-on biases, noise). Returns
    {"mekf" | "mekf_imu0_only": [estimator_errors per seed]}."""
    from .mekf import IMU0_ONLY, VALID_BITS, valid_mask
    from .sensors import sample_many
    imu0, both = valid_mask(IMU0_ONLY), valid_mask(VALID_BITS)
    out = {"mekf": [], "mekf_imu0_only": []}
    for sd in seeds:
        z = sample_many(SensorSim(model.params, sd), run.truth)
        for name, v in (("mekf", both), ("mekf_imu0_only", imu0)):
            out[name].append(estimator_errors(run.t, run.r0_true,
                                              run_mekf_offline(model, z, v, real)))
    return out


def attitude_error_inertial(r0_true, r0_est) -> np.ndarray:
    """Per row, the error of r0_est against r0_true as a small rotation vector in the inertial
    frame [rad]: R(r_true) 2 vec(r_true* (x) r_est) = 2 vec(r_est (x) r_true*) (the rotation of
    the vector part by r_true), sign of the shorter way. Vectorised numpy."""
    a, b = np.asarray(r0_est, float), np.asarray(r0_true, float)
    aw, av, bw, bv = a[:, :1], a[:, 1:], b[:, :1], -b[:, 1:]          # r_est (x) conj(r_true)
    w = aw * bw - np.sum(av * bv, axis=1, keepdims=True)
    v = aw * bv + bw * av + np.cross(av, bv)
    return 2 * np.where(w < 0, -v, v)


def estimator_errors(t, r0_true, r0_est, t_from: float = 0.0) -> dict:
    """Attitude error of r_I^0 as a rotation vector in the inertial frame: horizontal (about x_I,
    y_I: the tilt) RMS and max, and the drift about the vertical z_I (slope of a line fit)."""
    sel = t >= t_from
    e = attitude_error_inertial(r0_true[sel], r0_est[sel]) * DEG
    h = np.hypot(e[:, 0], e[:, 1])
    slope = np.polyfit(t[sel], e[:, 2], 1)[0] * 60
    return {"horizontal_rms_deg": float(np.sqrt(np.mean(h ** 2))),
            "horizontal_max_deg": float(h.max()),
            "vertical_drift_deg_per_min": float(slope)}


def run_mekf_offline(model: GimbalModel, sensors: np.ndarray, valid: int, real: str = "double",
                     overrides: dict | None = None, outputs: bool = False):
    """The generated MEKF alone on a recorded sensor stream; returns r_I^0 per sample, or with
    ``outputs`` every field of gimbal_mekf_output per sample (a dict of arrays).
    ``overrides``: gimbal_params fields set after the defaults (tuning studies)."""
    from .mekf import OUTPUT_FIELDS
    from .codegen.cffi_build import load_generated
    mod = load_generated(model.params, real)
    ffi, lib = mod.ffi, mod.lib
    p, st = ffi.new("gimbal_params*"), ffi.new("gimbal_state*")
    sens, out = ffi.new("gimbal_sensors*"), ffi.new("gimbal_mekf_output*")
    lib.gimbal_params_default(p)
    for k, v in (overrides or {}).items():
        setattr(p, k, v)
    dtype = np.float32 if real == "float" else np.float64
    sens_buf = np.frombuffer(ffi.buffer(sens, 15 * np.dtype(dtype).itemsize), dtype=dtype)
    sens.valid = valid
    # gimbal_mekf_output is the OUTPUT_FIELDS reals, then the status word: read them as one view
    n_out = sum(k for _, k in OUTPUT_FIELDS)
    out_buf = np.frombuffer(ffi.buffer(out, n_out * np.dtype(dtype).itemsize), dtype=dtype)
    rows = np.empty((len(sensors), n_out))
    for k, z in enumerate(sensors):
        sens_buf[:] = z
        if k == 0:
            lib.gimbal_state_init(st, p, sens)
        lib.gimbal_mekf_step(st, p, sens, out)
        rows[k] = out_buf
    res, i = {}, 0
    for n, size in OUTPUT_FIELDS:
        res[n] = rows[:, i:i + size]
        i += size
    return res if outputs else res["r0"]


def mahony(sensors: np.ndarray, Ts: float, g: float, kp: float = 0.5, ki: float = 0.05,
           gate: float = 0.1) -> np.ndarray:
    """Mahony's complementary filter on IMU0 alone, as in the usual open-source gimbal firmware:
    proportional-integral correction of the gyro by the accelerometer's gravity direction,
    applied only while | |f| - g | < gate g. Initialised like the MEKF (tilt from the first
    sample, yaw zero). Returns r_I^0 per sample."""
    f = sensors[0, 3:6] / np.linalg.norm(sensors[0, 3:6])
    r = kin.numeric(kin.r_I0_euler(np.arcsin(np.clip(f[1], -1, 1)), np.arctan2(-f[0], f[2]), 0))
    b = np.zeros(3)
    out = np.empty((len(sensors), 4))
    for k, z in enumerate(sensors):
        w, a = z[0:3], z[3:6]
        w0, x, y, zz = r
        up = np.array([2 * (x * zz - w0 * y), 2 * (y * zz + w0 * x), w0 * w0 - x * x - y * y + zz * zz])
        na = np.linalg.norm(a)
        e = np.cross(a / na, up) if abs(na - g) < gate * g else np.zeros(3)
        b -= ki * e * Ts
        om = w - b + kp * e
        th = om * Ts
        dq = np.r_[1 - th @ th / 8, th / 2]
        r = np.array([r[0] * dq[0] - r[1:] @ dq[1:],
                      *(r[0] * dq[1:] + dq[0] * r[1:] + np.cross(r[1:], dq[1:]))])
        r /= np.linalg.norm(r)
        out[k] = r
    return out


def jitter_rms(t, e, f_cut: float = 1.0) -> np.ndarray:
    """RMS of each column of e above f_cut [Hz]: FFT brick-wall high-pass of the even (mirrored)
    extension, mean removed. Mirroring leaves no jump at the ends, so a slow drift is not read as
    the sawtooth that the plain periodic extension makes of it (which leaks into every band)."""
    dt = t[1] - t[0]
    x = e - e.mean(axis=0)
    x = np.concatenate([x, x[::-1]], axis=0)
    E = np.fft.rfft(x, axis=0)
    fr = np.fft.rfftfreq(len(x), dt)
    E[fr < f_cut] = 0
    hp = np.fft.irfft(E, n=len(x), axis=0)[:len(t)]
    return np.sqrt(np.mean(hp ** 2, axis=0))


def summarise_camera(run: EstRun, t_from: float = 0.0) -> dict:
    sel = run.t >= t_from
    e = run.err_abg[sel] * DEG
    names = ("alpha", "beta", "gamma")
    drift = np.polyfit(run.t[sel], e[:, 2], 1)[0] * 60
    return {"max_abs_error_deg": dict(zip(names, map(float, np.abs(e).max(axis=0)))),
            "rms_error_deg": dict(zip(names, map(float, np.sqrt((e ** 2).mean(axis=0))))),
            "max_abs_tau_Nm": [float(v) for v in np.abs(run.tau[sel]).max(axis=0)],
            "jitter_rms_deg": dict(zip(names, map(float, jitter_rms(run.t[sel], e)))),
            "gamma_drift_deg_per_min": float(drift)}
