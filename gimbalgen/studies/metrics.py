"""Error measures of the runs: the estimate of r_I^0, the camera's angle errors and jitter."""
from __future__ import annotations

import numpy as np

from ..sil import EstRun

__all__ = ["attitude_error_inertial", "estimator_errors", "jitter_rms", "summarise_camera",
           "RAD2DEG", "ANGLES"]

RAD2DEG = 180 / np.pi
ANGLES = ("alpha", "beta", "gamma")       # eq. (32)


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
    e = attitude_error_inertial(r0_true[sel], r0_est[sel]) * RAD2DEG
    h = np.hypot(e[:, 0], e[:, 1])
    slope = np.polyfit(t[sel], e[:, 2], 1)[0] * 60
    return {"horizontal_rms_deg": float(np.sqrt(np.mean(h ** 2))),
            "horizontal_max_deg": float(h.max()),
            "vertical_drift_deg_per_min": float(slope)}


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
    """The camera's angle errors of an everything-real run: max, RMS, jitter above 1 Hz, the
    drift of gamma (the yaw, unobserved), and the largest torques."""
    sel = run.t >= t_from
    e = run.err_abg[sel] * RAD2DEG
    drift = np.polyfit(run.t[sel], e[:, 2], 1)[0] * 60
    return {"max_abs_error_deg": dict(zip(ANGLES, map(float, np.abs(e).max(axis=0)))),
            "rms_error_deg": dict(zip(ANGLES, map(float, np.sqrt((e ** 2).mean(axis=0))))),
            "max_abs_tau_Nm": [float(v) for v in np.abs(run.tau[sel]).max(axis=0)],
            "jitter_rms_deg": dict(zip(ANGLES, map(float, jitter_rms(run.t[sel], e)))),
            "gamma_drift_deg_per_min": float(drift)}
