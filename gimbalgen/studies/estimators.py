"""Estimator studies: the closed loop with everything real, and the MEKF against the same filter
on IMU0 alone and against Mahony's complementary filter, on one power-up or many (sensor seeds)."""
from __future__ import annotations

import functools

import numpy as np

from .. import abi
from .. import kinematics as kin
from ..mekf import estimator_vector, mekf_functions
from ..model import GimbalModel
from ..scenario import Scenario
from ..sensors import SensorSim, sample_many
from ..sil import EstRun, run_closed_loop_mekf, run_mekf_offline
from .metrics import ANGLES, estimator_errors, summarise_camera

__all__ = ["bandwidth_gains", "mahony", "calibrated", "simulate_estimators", "monte_carlo_estimators",
           "offline_monte_carlo", "offline_comparison"]


def bandwidth_gains(f_hz: float, zeta: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
    """Lambda0 = w^2, Lambda1 = 2 zeta w per joint for a feedback bandwidth f_hz [Hz] (eq. 30)."""
    w = 2 * np.pi * f_hz
    return np.full(3, w * w), np.full(3, 2 * zeta * w)


def mahony(sensors: np.ndarray, Ts: float, g: float, kp: float = 0.5, ki: float = 0.05,
           gate: float = 0.1) -> np.ndarray:
    """Mahony's complementary filter on IMU0 alone (calibrated samples: frame-0 axes), as in the
    usual open-source gimbal firmware:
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
        up = np.array([2 * (x * zz - w0 * y), 2 * (y * zz + w0 * x),
                       w0 * w0 - x * x - y * y + zz * zz])
        na = np.linalg.norm(a)
        e = np.cross(a / na, up) if abs(na - g) < gate * g else np.zeros(3)
        b -= ki * e * Ts
        th = (w - b + kp * e) * Ts
        dq = np.r_[1 - th @ th / 8, th / 2]
        r = np.array([r[0] * dq[0] - r[1:] @ dq[1:],
                      *(r[0] * dq[1:] + dq[0] * r[1:] + np.cross(r[1:], dq[1:]))])
        r /= np.linalg.norm(r)
        out[k] = r
    return out


def calibrated(model: GimbalModel, sensors: np.ndarray) -> np.ndarray:
    """Raw samples (rows of gimbal_sensors' reals) as the estimator's kernels see them: the IMU
    mountings and the encoders' zero and direction applied (the mekf_calibrate graph)."""
    f = _calibrate_function(model)
    return np.array(f.map(len(sensors))(sensors.T, estimator_vector(model.params))).T


@functools.lru_cache(maxsize=4)
def _calibrate_function(model: GimbalModel):
    """The model's mekf_calibrate graph, built once per model (per power-up it is the same)."""
    return mekf_functions(model)["mekf_calibrate"]


def simulate_estimators(model: GimbalModel, scenario: Scenario, real: str = "float",
                        seed: int | None = None, bandwidth_hz: float | None = None,
                        rotational_ff: float | None = None) -> dict:
    """The closed loop with everything real, and the three estimators on its sensors.

    Returns {"proposed_mekf": camera summary, "estimators": {name: errors of r_I^0},
    "series": {"run": EstRun, "r0": {name: r_I^0 per sample}} (for the plots)}."""
    gains = None if bandwidth_hz is None else bandwidth_gains(bandwidth_hz)
    run = run_closed_loop_mekf(model, scenario, real, seed=seed, gains=gains,
                               rot_ff=rotational_ff)
    r_imu0 = run_mekf_offline(model, run.sensors, abi.valid_mask(abi.IMU0_ONLY), real)
    r_mah = mahony(calibrated(model, run.sensors), model.params.controller.Ts,
                   model.params.gravity)
    est = {"mekf": estimator_errors(run.t, run.r0_true, run.r0_est),
           "mekf_imu0_only": estimator_errors(run.t, run.r0_true, r_imu0),
           "mahony_imu0": estimator_errors(run.t, run.r0_true, r_mah)}
    gain_txt = ("the tuned gains" if bandwidth_hz is None else
                f"gains for {bandwidth_hz:g} Hz, zeta 0.8, set at run time")
    w_rot = (model.params.controller.rotational_feedforward if rotational_ff is None
             else rotational_ff)
    gain_txt += (", eq. (21) as published" if w_rot == 0 else
                 f", handle-rotation feedforward weight {w_rot:g}")
    cam = dict(summarise_camera(run), description=f"sensors -> generated MEKF ({real}) -> "
               f"generated controller ({gain_txt}) -> plant; errors from the start of the motion")
    return {"proposed_mekf": cam, "estimators": est,
            "series": {"run": run, "r0": {"mekf": run.r0_est, "mekf_imu0_only": r_imu0,
                                          "mahony_imu0": r_mah}}}


def _stats(vals) -> dict:
    v = np.abs(np.array(vals, float))
    return {"mean": float(v.mean()), "max": float(v.max())}


def monte_carlo_estimators(model: GimbalModel, scenario: Scenario, seeds, real: str = "float",
                           bandwidth_hz: float | None = None,
                           rotational_ff: float | None = None) -> dict:
    """simulate_estimators over sensor seeds (turn-on biases, noise): one seed is one power-up.

    Returns {"seeds", "per_seed", "proposed_mekf": {metric: {angle: {mean, max}}},
    "estimators": {name: {metric: {mean, max}}}}, with |drift| for the drifts."""
    per = []
    for sd in seeds:
        r = simulate_estimators(model, scenario, real, seed=sd, bandwidth_hz=bandwidth_hz,
                                rotational_ff=rotational_ff)
        per.append({"seed": sd, "proposed_mekf": r["proposed_mekf"], "estimators": r["estimators"]})
    cam = {key: {a: _stats([p["proposed_mekf"][key][a] for p in per]) for a in ANGLES}
           for key in ("max_abs_error_deg", "jitter_rms_deg")}
    cam["gamma_drift_deg_per_min"] = _stats([p["proposed_mekf"]["gamma_drift_deg_per_min"]
                                             for p in per])
    est = {n: {k: _stats([p["estimators"][n][k] for p in per]) for k in per[0]["estimators"][n]}
           for n in per[0]["estimators"]}
    better = sum(p["estimators"]["mekf"]["horizontal_rms_deg"]
                 < p["estimators"]["mekf_imu0_only"]["horizontal_rms_deg"] for p in per)
    return {"seeds": list(seeds), "per_seed": per, "proposed_mekf": cam, "estimators": est,
            "mekf_beats_imu0_only_horizontal_rms": f"{better}/{len(per)}"}


def offline_monte_carlo(model: GimbalModel, run: EstRun, seeds, real: str = "double") -> dict:
    """The MEKF with both IMUs and with IMU0 only on other sensor realisations of the same
    motion (run.truth): per seed a new power-up (turn-on biases, noise). Returns
    {"mekf" | "mekf_imu0_only": [estimator_errors per seed]}."""
    imu0, both = abi.valid_mask(abi.IMU0_ONLY), abi.valid_mask(abi.ALL_SENSORS)
    out = {"mekf": [], "mekf_imu0_only": []}
    for sd in seeds:
        z = sample_many(SensorSim(model.params, sd), run.truth)
        for name, v in (("mekf", both), ("mekf_imu0_only", imu0)):
            out[name].append(estimator_errors(run.t, run.r0_true,
                                              run_mekf_offline(model, z, v, real)))
    return out


def offline_comparison(model: GimbalModel, run: EstRun, seeds) -> dict:
    """The two-IMU MEKF against the same filter on IMU0 alone over many power-ups of one motion:
    per metric (|drift| for the drift) the means, the paired difference IMU0-only minus both
    with its standard error, and on how many seeds both win."""
    seeds = list(seeds)
    mc = offline_monte_carlo(model, run, seeds)
    out = {}
    for k in ("horizontal_rms_deg", "horizontal_max_deg", "vertical_drift_deg_per_min"):
        a = np.abs([r[k] for r in mc["mekf"]])
        b = np.abs([r[k] for r in mc["mekf_imu0_only"]])
        d = b - a
        out[k] = {"mekf_mean": float(a.mean()), "imu0_only_mean": float(b.mean()),
                  "paired_diff_mean": float(d.mean()),
                  "paired_diff_se": float(d.std(ddof=1) / np.sqrt(len(d))),
                  "mekf_better": int((a < b).sum())}
    return {"n_seeds": len(seeds), "seeds": [int(s) for s in seeds], "metrics": out}
