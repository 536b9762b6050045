"""The two-IMU multiplicative extended Kalman filter (docs/mekf.md), as CasADi graphs.

Error state (15): attitude error dtheta of r_I^0 in frame 0, IMU0 gyro bias b0, IMU3 gyro bias
b3, and the handle's velocity v and position p (inertial frame). The accelerometers drive v and p
(strapdown: dv/dt = R_I^0 f + g_I), and the handle's translation is bounded: a pseudo-measurement
p = 0 each window, whose covariance grows when the operator accelerates. A tilt error makes p run
away quadratically (g dtheta t^2 / 2), so tilt is observed without ever mistaking a handle
acceleration, however long it lasts, for gravity. Multi-rate: the attitude is propagated
every 1 ms tick; the covariance and the two measurement blocks run once per window of
``WINDOW`` ticks, each on its own tick of the window (``SCHEDULE``), so no tick carries more than
one of them. Each piece is one CasADi graph serving the Python reference and the generated C:

* ``mekf_tick`` (every tick): encoders and the joint-rate differentiator; propagation of r0 to
  the sample's instant with IMU0's gyro (fallback: IMU3's gyro through the encoders, eq. 9),
  trapezoid plus coning, the rotation accumulated in small numbers (rot_c, rot_v) that the next
  reset folds into r0 (float: no per-tick rounding of a unit quaternion); strapdown velocity and
  position; accumulation of the window's measurements, the specific-force sum rotated along with
  the body so it stays in the current frame 0; at the window's end a snapshot of the sums.
* ``mekf_cov``: P <- Phi P Phi^T + Q over the window.
* ``mekf_gyro``: IMU3's gyro through the encoders, trapezoidal per tick so the encoder increment
  needs no differentiation: z = mean over the window of the residual = -mean(R_3^0) b0 + b3 + v;
  the noise's correlation with the attitude error is modelled, and only the biases are corrected.
* ``mekf_acc``: the bounded handle position, pseudo-measurement p = 0, with a covariance that
  grows (fast attack, slow release) with the operator's acceleration |f - R^T(-g_I)| and rate.
Updates are Joseph-form (gated by the valid flags), followed by the reset of the error state
into r0 (renormalised), b0, b3, v, p.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from . import kinematics as kin
from .model import GimbalModel, _solve_spd3
from .params import Params

__all__ = ["STATE_FIELDS", "ESTIMATOR_FIELDS", "SENSOR_FIELDS", "OUTPUT_FIELDS", "N_ERR",
           "N_STATE", "N_EST", "estimator_vector", "mekf_functions", "unpack_P", "VALID_BITS",
           "valid_mask", "IMU0_ONLY", "state_slice", "WINDOW", "SCHEDULE", "MekfReference", "N_P",
           "gimbal_step_function"]

N_ERR = 15
N_P = N_ERR * (N_ERR + 1) // 2

# gimbal_state (field, size, comment): everything that persists between ticks.
STATE_FIELDS = [
    ("r0", 4, "attitude estimate r_I^0 (w x y z) at the last fold; now: r0 (x) (1 - rot_c, rot_v)"),
    ("rot_c", 1, "rotation since the fold as the quaternion (1 - rot_c, rot_v): 1 - its scalar"),
    ("rot_v", 3, "its vector part"),
    ("b0", 3, "IMU0 gyro bias [rad/s]"),
    ("b3", 3, "IMU3 gyro bias [rad/s]"),
    ("vel", 3, "handle velocity, inertial frame [m/s]"),
    ("pos", 3, "handle position, inertial frame [m]"),
    ("trk_w", 3, "rate tracking loop: base rate, frame 0 [rad/s]"),
    ("trk_dw", 3, "rate tracking loop: its integrator, base angular acceleration [rad/s^2]"),
    ("P", N_P, "error covariance, upper triangle row by row (dtheta, b0, b3, a)"),
    ("q_prev", 3, "last encoder sample [rad]"),
    ("dq", 3, "filtered joint rates [rad/s]"),
    ("m_prev", 3, "last omega3~ - R_3^0 omega0~ [rad/s]"),
    ("R30_prev", 9, "last R_3^0 (row-major)"),
    ("J_prev", 9, "last J3w (row-major)"),
    ("omega0", 3, "last bias-corrected base rate, frame 0 [rad/s]"),
    ("omega3_prev", 3, "last bias-corrected camera rate, frame 3 [rad/s]"),
    ("prev_ok", 1, "1 when the *_prev gyro terms are valid"),
    ("phase", 1, "tick within the update window (0 .. WINDOW-1)"),
    ("own_gyro", 1, "IMU0 gyro's weight in the propagation: 1/2 with IMU3's, 1 alone, 0 fallback"),
    ("gz", 3, "window sum of IMU3-gyro residuals [rad/s]"),
    ("gR", 9, "window sum of mean R_3^0 (row-major)"),
    ("gn", 1, "window count of IMU3-gyro samples"),
    ("fa", 3, "window sum of specific forces, current frame 0 [m/s^2]"),
    ("fn", 1, "window count of accelerometer samples"),
    ("fw", 1, "window sum of |omega0|^2 [rad^2/s^2]"),
    ("gz_w", 3, "snapshot of gz at the last window end"),
    ("gR_w", 9, "snapshot of gR"),
    ("gn_w", 1, "snapshot of gn"),
    ("fa_w", 3, "snapshot of fa, kept in the current frame 0"),
    ("fn_w", 1, "snapshot of fn"),
    ("fw_w", 1, "snapshot of fw"),
    ("motion", 1, "operator-motion part of the position bound's variance [m^2]"),
    ("jK", 3 * 15, "gain of the block being applied (row-major 15x3)"),
    ("jU", 3 * 15, "P H^T of that block (row-major 15x3)"),
    ("jS", 9, "its innovation covariance S (row-major 3x3)"),
]
WINDOW = 10                      # ticks per update window (100 Hz updates at Ts = 1 ms)
# window phase -> the kernel run after mekf_tick on that tick
# Each measurement block: its gain and state correction on one tick, then the Joseph-form
# covariance update split over two ticks (the entries of P are independent given K, U, S).
SCHEDULE = {1: "mekf_cov", 2: "mekf_gyro", 3: "mekf_joseph_a", 4: "mekf_joseph_b",
            5: "mekf_acc", 6: "mekf_joseph_a", 7: "mekf_joseph_b"}

TRACK_ZETA = 0.8      # damping of the angular-acceleration tracking loop
JOSEPH_SPLIT = 60     # packed entries of P updated on the first Joseph tick (of 120)
N_STATE = sum(n for _, n, _ in STATE_FIELDS)

# estimator part of gimbal_params (field, size, comment)
ESTIMATOR_FIELDS = [
    ("imu0_position", 3, "IMU0 position, frame 0 [m]"),
    ("imu3_position", 3, "IMU3 position, frame 3 [m]"),
    ("gyro_noise", 1, "gyro noise density [rad/s/sqrt(Hz)]"),
    ("gyro_bias_rw", 1, "gyro bias random walk [rad/s/sqrt(s)]"),
    ("accel_noise", 1, "accelerometer noise density [m/s^2/sqrt(Hz)]"),
    ("accel_model_noise", 1, "unmodelled acceleration (lever arms) [m/s^2/sqrt(Hz)]"),
    ("handle_position_sigma", 1, "bound on the handle's excursion [m]"),
    ("accel_inflation", 1, "growth of the bound with |f - R^T (-g_I)| [s^2]"),
    ("rate_inflation", 1, "growth of the bound with |omega|^2 [m s^2]"),
    ("motion_release_tau", 1, "release time constant of the grown bound [s]"),
    ("dq_filter_tau", 1, "encoder differentiator time constant [s]"),
    ("domega_bandwidth", 1, "bandwidth of the base angular-acceleration tracking loop [Hz]"),
    ("init_tilt_sigma", 1, "initial tilt std [rad]"),
    ("init_bias_sigma", 1, "initial gyro bias std [rad/s]"),
    ("init_velocity_sigma", 1, "initial handle velocity std [m/s]"),
    ("gyro_pair_inflation", 1, "factor on the IMU3-gyro block's noise variance [-]"),
    ("gyro_range", 1, "gyro full scale: larger samples are rejected [rad/s]"),
    ("accel_range", 1, "accelerometer full scale: larger samples are rejected [m/s^2]"),
    ("encoder_resolution", 1, "encoder step [rad]"),
]
N_EST = sum(n for _, n, _ in ESTIMATOR_FIELDS)

SENSOR_FIELDS = [("omega0", 3), ("acc0", 3), ("omega3", 3), ("acc3", 3), ("q", 3)]
# gimbal_sensors.valid: one bit per sensor
VALID_BITS = {"omega0": 0, "acc0": 1, "omega3": 2, "acc3": 3, "q": 4}
IMU0_ONLY = ("omega0", "acc0", "q")          # the single-IMU comparison of issue 4


def valid_mask(names) -> int:
    """gimbal_sensors.valid with the bits of these sensors set."""
    return sum(1 << VALID_BITS[n] for n in names)


OUTPUT_FIELDS = [("r0", 4), ("omega0", 3), ("dr0", 4), ("r3", 4), ("omega3", 3), ("dq", 3),
                 ("acc0", 3), ("q", 3), ("domega0", 3)]


def estimator_vector(params: Params) -> np.ndarray:
    e, s = params.estimator, params.sensors
    if e is None or s is None:
        raise ValueError(f"{params.source}: no [estimator] and [sensors] tables")
    d2r = np.pi / 180
    vals = dict(imu0_position=s.imu0_position, imu3_position=s.imu3_position,
                gyro_range=s.gyro_range * d2r, accel_range=s.accel_range,
                encoder_resolution=2 * np.pi / 2 ** s.encoder_bits,
                **{f: getattr(e, f) for f in ("gyro_noise", "gyro_bias_rw", "accel_noise",
                                              "accel_model_noise", "handle_position_sigma",
                                              "accel_inflation", "rate_inflation",
                                              "motion_release_tau", "dq_filter_tau",
                                              "domega_bandwidth", "init_tilt_sigma",
                                              "init_bias_sigma", "init_velocity_sigma",
                                              "gyro_pair_inflation")})
    return np.concatenate([np.atleast_1d(np.asarray(vals[n], float)) for n, _, _ in
                           ESTIMATOR_FIELDS])


def state_slice(name: str) -> slice:
    k = 0
    for n, size, _ in STATE_FIELDS:
        if n == name:
            return slice(k, k + size)
        k += size
    raise KeyError(name)


def _split(v, fields):
    out, k = {}, 0
    for f in fields:
        n, size = f[0], f[1]
        out[n] = v[k:k + size]
        k += size
    return out


def _triu_index():
    return [(i, j) for i in range(N_ERR) for j in range(i, N_ERR)]


def unpack_P(packed):
    """Symmetric N_ERR x N_ERR from the packed upper triangle (SX or numpy)."""
    if isinstance(packed, np.ndarray):
        P = np.zeros((N_ERR, N_ERR))
        for k, (i, j) in enumerate(_triu_index()):
            P[i, j] = P[j, i] = packed[k]
        return P
    P = ca.SX.zeros(N_ERR, N_ERR)
    for k, (i, j) in enumerate(_triu_index()):
        P[i, j] = packed[k]
        P[j, i] = packed[k]
    return P


def _pack(P):
    return ca.vertcat(*[P[i, j] for i, j in _triu_index()])


def _rotmat_rows(R):
    return ca.vec(R.T)



def _block_gain(P, H, R, innov, gate, C=None):
    """One 3-dim measurement block: U = P H^T (+ C), S = H U + R (+ C^T H^T), the gated gain
    K = U S^-1 and the error-state correction K innov. C = E[dx v^T] is the correlation of the
    error state with the measurement noise v (zero for an independent measurement); with it, the
    same U and S serve the Joseph form below (Simon, Optimal State Estimation, sec. 7.1)."""
    U = P @ H.T
    S = H @ U + R
    if C is not None:
        U = U + C
        S = S + H @ C + C.T @ H.T
    K = gate * _solve_spd3(S, U.T).T
    return K, U, S, K @ innov


def _joseph(P, K, U, S):
    """Joseph form (I - KH) P (I - KH)^T + K R K^T, expanded with U = P H^T and S = H U + R as
    P - K U^T - U K^T + (K S) K^T: the same expression for any K, so rounding in K cannot make P
    lose symmetry (packed storage) or definiteness, at a cost linear in the entries of P."""
    return P - K @ U.T - U @ K.T + (K @ S) @ K.T


def _compose_small(r, c, v):
    """r (x) (1 - c, v) for a small rotation, as r + r (x) (-c, v): the increment is formed from
    small numbers, so in float it keeps its relative precision and only the final sum rounds."""
    inc = ca.vertcat(-r[0] * c - ca.dot(r[1:], v), r[0] * v - c * r[1:] + ca.cross(r[1:], v))
    return r + inc


def _attitude(st):
    """The current r_I^0: the base r0 times the rotation accumulated since the last fold,
    renormalised."""
    r = _compose_small(st["r0"], st["rot_c"], st["rot_v"])
    return r / ca.norm_2(r)


def _rot_compose(rc, rv, c, v):
    """(1 - rc, rv) (x) (1 - c, v), kept in the small quantities."""
    return (rc + c - rc * c + ca.dot(rv, v),
            rv + v - rc * v - c * rv + ca.cross(rv, v))


def _reset(st, dx, R0=None):
    """The error-state correction into the nominal state. The attitude correction joins the
    rotation accumulated since the last fold (small quantities, no rounding of r0: each fold
    rounds r0, and over a periodic motion those roundings add up). ``R0``: the rotation matrix
    of the current attitude; None for a block whose gain has no attitude rows."""
    out = dict(st)
    if R0 is not None:
        th = R0.T @ dx[0:3]                           # the inertial-frame error, in frame 0
        out["rot_c"], out["rot_v"] = _rot_compose(st["rot_c"], st["rot_v"], ca.dot(th, th) / 8,
                                                  th / 2)
    return dict(out,
                b0=st["b0"] + dx[3:6], b3=st["b3"] + dx[6:9],
                vel=st["vel"] + dx[9:12], pos=st["pos"] + dx[12:15])


def _fold(st, r):
    """r0 <- r = r0 (x) (1 - rot_c, rot_v) renormalised (``_attitude(st)``): once per window
    (the small quantities lose relative precision as the accumulated rotation grows)."""
    return dict(st, r0=r, rot_c=ca.DM(0), rot_v=ca.DM.zeros(3))


def _pack_state(d):
    return ca.vertcat(*[d[n] for n, _, _ in STATE_FIELDS])


def mekf_functions(model: GimbalModel) -> dict[str, ca.Function]:
    """The MEKF graphs: mekf_tick, mekf_cov, mekf_gyro, mekf_acc, mekf_init (module docstring)."""
    params = model.params
    Ts = params.controller.Ts
    Tw = WINDOW * Ts
    g = params.gravity
    g_I = ca.DM([0, 0, -g])
    S = ca.SX.sym
    xs, sens, flags, est = S("state", N_STATE), S("sensors", 15), S("flags", 5), S("est", N_EST)
    st, sn, e = _split(xs, STATE_FIELDS), _split(sens, SENSOR_FIELDS), _split(est, ESTIMATOR_FIELDS)
    ug0, ua0, ug3, ua3, ue = (flags[i] for i in range(5))
    I3, Z3 = ca.SX.eye(3), ca.SX.zeros(3, 3)
    sg2 = e["gyro_noise"] ** 2 / Ts                                   # per-sample variance
    senc2 = (e["encoder_resolution"] ** 2 / 6) / Ts ** 2              # of dq_inc / Ts

    # ---- mekf_tick -----------------------------------------------------------------------
    q = ca.if_else(ue > 0, sn["q"], st["q_prev"])
    dq_inc = q - st["q_prev"]
    alpha = Ts / (e["dq_filter_tau"] + Ts)
    dq = st["dq"] + ue * alpha * (dq_inc / Ts - st["dq"])
    R03 = kin.quat_rotmat(kin.r03(q))
    R30 = R03.T
    J = model.J3w_rt(q, ca.DM.zeros(10), ca.DM.zeros(9))
    b0, b3 = st["b0"], st["b3"]
    w_from3 = R03 @ (sn["omega3"] - b3 - J @ dq)                      # eq. (9) solved for omega0
    w0 = ca.if_else(ug0 > 0, sn["omega0"] - b0,
                    ca.if_else(ug3 * ue > 0, w_from3, st["omega0"]))
    # The handle's angular acceleration for the controller's rotational feedforward: a type-2
    # tracking loop on the raw rate (w0 + b0: the bias steps of the updates are no acceleration).
    # Its rate output y follows a linearly growing rate without lag, so the slope
    # (y_k - y_{k-1}) / Ts errs only at second order in f / domega_bandwidth (docs/mekf.md).
    wn = 2 * np.pi * e["domega_bandwidth"]
    k1, k2 = 2 * TRACK_ZETA * wn * Ts, (wn * Ts) ** 2
    trk_pred = st["trk_w"] + Ts * st["trk_dw"]
    trk_e = (w0 + b0) - trk_pred
    trk_w = trk_pred + k1 * trk_e
    domega0 = st["trk_dw"] + (k1 / Ts) * trk_e                        # = (trk_w - st.trk_w) / Ts
    trk_dw = st["trk_dw"] + (k2 / Ts) * trk_e
    # r0 is the attitude at this sample's instant t_k: propagate over [t_{k-1}, t_k] with the
    # rate at both ends (trapezoid plus the coning term of a linearly varying rate), not
    # r0 (x) exp(omega_k Ts), which would run one tick ahead of the encoders it is combined with.
    w_prev = st["omega0"]
    # IMU3 gyro residual of this tick (trapezoid over [k-1, k]): z1 = b3 - Rbar b0 + noise
    m = sn["omega3"] - R30 @ sn["omega0"]
    R30_prev = ca.reshape(st["R30_prev"], 3, 3).T
    J_prev = ca.reshape(st["J_prev"], 3, 3).T
    g1 = ug0 * ug3 * ue * st["prev_ok"]
    z1 = (m + st["m_prev"]) / 2 - (J + J_prev) / 2 @ dq_inc / Ts
    Rbar = (R30 + R30_prev) / 2
    # Both gyros drive the attitude when both are valid: IMU3's rate through the encoders
    # (eq. 9) is a second, independent measurement of omega0. Its tick increment is IMU0's plus
    # Rbar^T (z1 - (b3 - Rbar b0)) Ts; the equal-weight mean halves the gyro noise variance,
    # and (sum and difference of two equal-variance noises) leaves the attitude noise
    # uncorrelated with the gyro block's measurement z1. The encoder increments telescope.
    own = ug0 * (1 - 0.5 * g1)                          # IMU0's weight in the propagation
    th = ((w_prev + w0) * (Ts / 2) + ca.cross(w_prev, w0) * (Ts ** 2 / 12)
          + (0.5 * g1 * Ts) * (Rbar.T @ (z1 - (b3 - Rbar @ b0))))
    th2 = ca.dot(th, th)
    # exp(th/2) to 4th order, as (1 - c, v). Float: a unit quaternion rounded every tick walks
    # off by ~0.06 deg in 10 min (one-sided rounding in the products and the renormalisation).
    # So the tick's rotation is accumulated exactly in the small quantities (rot_c, rot_v),
    # which keep their relative precision, and folded into r0 once per window (mekf_cov).
    c, v = th2 / 8, th / 2 * (1 - th2 / 24)
    dquat = ca.vertcat(1 - c, v)
    rc, rv = st["rot_c"], st["rot_v"]                  # (1 - rc, rv) (x) (1 - c, v):
    rot_c, rot_v = _rot_compose(rc, rv, c, v)
    r0 = _attitude(dict(st, rot_c=rot_c, rot_v=rot_v))
    dRt = kin.quat_rotmat(dquat).T                                    # old frame 0 -> new
    # both accelerometers, centripetal lever-arm terms removed, in frame 0
    w3 = sn["omega3"] - b3
    f0 = sn["acc0"] - ca.cross(w0, ca.cross(w0, e["imu0_position"]))
    f3 = sn["acc3"] - ca.cross(w3, ca.cross(w3, e["imu3_position"]))
    u3 = ua3 * ue * ug3
    n_acc = ua0 + u3
    g2 = ca.if_else(n_acc > 0, 1, 0)
    # Strapdown translation of the joint-axes intersection. The lever-arm term domega x r
    # integrates exactly over the tick to (omega_k - omega_{k-1}) x r, so no differentiated gyro
    # is needed. (Held when no accelerometer is valid.)
    dv0 = f0 * Ts - ca.cross(w0 - st["omega0"], e["imu0_position"])
    dv3 = R03 @ (f3 * Ts - ca.cross(w3 - st["omega3_prev"], e["imu3_position"]))
    dv = (ua0 * dv0 + u3 * dv3) / ca.fmax(n_acc, 1)
    vel = st["vel"] + g2 * (kin.quat_rotmat(r0) @ dv + g_I * Ts)
    pos = st["pos"] + Ts * vel
    sums = dict(gz=st["gz"] + g1 * z1, gR=st["gR"] + g1 * _rotmat_rows(Rbar), gn=st["gn"] + g1,
                fa=dRt @ st["fa"] + g2 * dv / Ts, fn=st["fn"] + g2,
                fw=st["fw"] + g2 * ca.dot(w0, w0))
    phase = st["phase"] + 1
    wrap = phase >= WINDOW
    new = dict(st, rot_c=rot_c, rot_v=rot_v, pos=pos, vel=vel, q_prev=q, dq=dq, m_prev=m,
               trk_w=trk_w, trk_dw=trk_dw,
               R30_prev=_rotmat_rows(R30), J_prev=_rotmat_rows(J), prev_ok=ug0 * ug3 * ue,
               own_gyro=own,
               phase=ca.if_else(wrap, 0, phase))
    new["omega0"] = ca.if_else(ug0 > 0, sn["omega0"] - b0, w0)
    new["omega3_prev"] = w3
    for k, v in sums.items():
        new[k] = ca.if_else(wrap, ca.DM.zeros(v.shape), v)
        new[k + "_w"] = ca.if_else(wrap, v, dRt @ st["fa_w"] if k == "fa" else st[k + "_w"])
    r3 = kin.quat_mul(r0, kin.r03(q))                                  # eq. (18)
    w3_out = ca.if_else(ug3 > 0, w3, R30 @ w0 + J @ dq)
    # IMU0's specific force moved to the joint-axes intersection (centripetal and, with the
    # tracked angular acceleration, tangential terms): the controller's acc0.
    acc0_O = ca.if_else(ua0 > 0, f0 - ca.cross(domega0, e["imu0_position"]),
                        ca.if_else(u3 > 0, R03 @ f3, kin.quat_rotmat(r0).T @ (-g_I)))
    out = ca.vertcat(r0, w0, kin.quat_rate(r0, w0), r3, w3_out, dq, acc0_O, q, domega0)
    tick = ca.Function("mekf_tick", [xs, sens, flags, est], [_pack_state(new), out],
                       ["state", "sensors", "flags", "est"], ["state_next", "out"])

    # ---- mekf_cov: P <- Phi P Phi^T + Q over the window --------------------------------------
    P = unpack_P(st["P"])
    own = st["own_gyro"]
    R03s = kin.quat_rotmat(kin.r03(st["q_prev"]))
    r0c = _attitude(st)
    R0c = kin.quat_rotmat(r0c)
    fbar = st["fa_w"] / ca.fmax(st["fn_w"], 1)                        # window mean, frame 0
    # dtheta is the attitude error in the inertial frame, so its vertical (the yaw, which no
    # sensor here observes and whose variance grows to degrees) is one coordinate: in frame-0
    # coordinates the small tilt variances would be differences of that large one, and in
    # float the covariance propagation then lost the tilt to rounding (docs/mekf.md).
    F = ca.vertcat(ca.horzcat(Z3, -own * R0c, (own - 1) * R0c @ R03s, Z3, Z3),
                   ca.SX.zeros(6, N_ERR),
                   ca.horzcat(-kin.skew(R0c @ fbar), Z3, Z3, Z3, Z3),   # dv' = -[R f]x dtheta
                   ca.horzcat(Z3, Z3, Z3, I3, Z3))                      # dp' = dv
    Phi = ca.SX.eye(N_ERR) + F * Tw
    qg = e["gyro_noise"] ** 2 * Tw * (own ** 2 + (1 - own) ** 2)      # weighted mean of gyros
    qb = e["gyro_bias_rw"] ** 2 * Tw
    qv = (e["accel_noise"] ** 2 + e["accel_model_noise"] ** 2) * Tw
    Q = ca.diag(ca.vertcat(qg, qg, qg, qb, qb, qb, qb, qb, qb, qv, qv, qv, 0, 0, 0))
    cov = ca.Function("mekf_cov", [xs, est],
                      [_pack_state(dict(_fold(st, r0c), P=_pack(Phi @ P @ Phi.T + Q)))],
                      ["state", "est"], ["state_next"])

    # ---- mekf_gyro: IMU3's gyro through the encoders ----------------------------------------
    def gain_kernel(name, H, R, innov, gate, consumed, C=None, rows=None, extra=None,
                    attitude=True):          # attitude: the gain has attitude rows
        K, U, Sm, dx = _block_gain(P, H, R, innov, gate, C)
        if rows is not None:             # only the error states selected by ``rows`` are corrected
            K = rows @ K
        dx = K @ innov
        new = dict(_reset(st, dx, R0c if attitude else None), jK=_rotmat_rows(K), jU=_rotmat_rows(U),
                   jS=_rotmat_rows(Sm),
                   **(extra or {}))
        new[consumed] = ca.DM(0)
        return ca.Function(name, [xs, est], [_pack_state(new)], ["state", "est"], ["state_next"])

    n1 = ca.fmax(st["gn_w"], 1)
    Rm = ca.reshape(st["gR_w"], 3, 3).T / n1
    H1 = ca.horzcat(Z3, -Rm, I3, Z3, Z3)
    innov1 = st["gz_w"] / n1 - (-Rm @ b0 + b3)
    # Noise of the window mean v = mean(n3 - R_3^0 n0) with trapezoid weights (sum of squares
    # n - 1/2): both gyros' white noise, and the encoders' quantisation, which telescopes over
    # the window (one difference over n Ts).
    wsq = (n1 - 0.5) / n1 ** 2
    # Times gyro_pair_inflation (default 1): larger separates the biases more slowly, better
    # tilt, worse yaw at the start of the motion (measured trade-off in docs/mekf.md).
    R1 = e["gyro_pair_inflation"] * (2 * sg2 * wsq + senc2 / n1 ** 2) * I3
    # IMU0's gyro noise in v is the very noise that drove the attitude propagation over the
    # window (same trapezoid weights): E[dtheta v^T] = Ts sg2 (n - 1/2)/n mean(R_3^0)^T, kept in
    # U (and so in the Joseph update of P's attitude-bias terms).
    # With the weights a (IMU0) and 1 - a (IMU3) of the propagation that is (2a - 1) times
    # this: zero for the equal-weight mean of both gyros.
    C1 = ca.vertcat((2 * st["own_gyro"] - 1) * Ts * sg2 * wsq * n1 * (R0c @ Rm.T),
                    ca.SX.zeros(N_ERR - 3, 3))
    # Biases only (a Schmidt-style partial update: the attitude and translation rows of K are
    # zero). The innovation is mostly gyro noise; through P's attitude-bias terms the full gain
    # would turn each window's bias correction into an attitude step (~0.01 deg RMS per window
    # about the vertical, which no sensor here observes): jitter the camera would show. The
    # attitude is corrected by the accelerometer block alone; the Joseph form keeps P right for
    # this gain.
    bias_only = ca.diag(ca.DM([0.0] * 3 + [1.0] * 6 + [0.0] * 6))
    gyro = gain_kernel("mekf_gyro", H1, R1, innov1, ca.if_else(st["gn_w"] > 0, 1, 0), "gn_w",
                       C=C1, rows=bias_only, attitude=False)

    # ---- mekf_acc: the accelerometers' gravity reference, through the bounded translation ----
    n2 = ca.fmax(st["fn_w"], 1)
    # The operator's acceleration: the window's specific force less the gravity the estimate
    # predicts, |f - R^T (-g_I)|. (| |f| - g | would see a horizontal acceleration a only as
    # a^2 / 2g: the bound would stay tight while the handle moves sideways.)
    dev = e["accel_inflation"] * ca.norm_2(st["fa_w"] / n2 - R0c.T @ (-g_I))
    rate = e["rate_inflation"] * st["fw_w"] / n2
    # The operator's acceleration is zero-mean and passes through zero all the time: the bound
    # attacks at once and releases slowly (motion_release_tau), so it stays wide through those
    # crossings and shrinks to handle_position_sigma only when the handle is really held still.
    rel = Tw / (e["motion_release_tau"] + Tw)
    motion = ca.fmax(dev ** 2 + rate ** 2, (1 - rel) * st["motion"])
    R2 = (e["handle_position_sigma"] ** 2 + motion) * I3
    H2 = ca.horzcat(Z3, Z3, Z3, Z3, I3)
    accf = gain_kernel("mekf_acc", H2, R2, -st["pos"], ca.if_else(st["fn_w"] > 0, 1, 0), "fn_w",
                       extra=dict(motion=ca.if_else(st["fn_w"] > 0, motion, st["motion"])))

    # ---- mekf_joseph_a / _b: the covariance update of the last block, in two halves ---------
    Kj = ca.reshape(st["jK"], 3, N_ERR).T
    Uj = ca.reshape(st["jU"], 3, N_ERR).T
    Sj = ca.reshape(st["jS"], 3, 3).T
    Pj = _pack(_joseph(P, Kj, Uj, Sj))
    Pa = ca.vertcat(Pj[:JOSEPH_SPLIT], st["P"][JOSEPH_SPLIT:])
    Pb = ca.vertcat(st["P"][:JOSEPH_SPLIT], Pj[JOSEPH_SPLIT:])
    jos_a = ca.Function("mekf_joseph_a", [xs, est], [_pack_state(dict(st, P=Pa))],
                        ["state", "est"], ["state_next"])
    jos_b = ca.Function("mekf_joseph_b", [xs, est], [_pack_state(dict(st, P=Pb))],
                        ["state", "est"], ["state_next"])

    # ---- mekf_init: tilt from the accelerometer(s), yaw zero -------------------------------
    # eq. (6) with psi = 0: f/|f| = [-sin(theta) cos(phi), sin(phi), cos(theta) cos(phi)]
    q0 = ca.if_else(ue > 0, sn["q"], ca.DM.zeros(3))
    R03_0 = kin.quat_rotmat(kin.r03(q0))
    # IMU0 first: the handle is held still at power-up, while the gimbal (and IMU3 on it) may
    # still be moving before the first torque; IMU3 through the encoders only as the fallback.
    fi = ca.if_else(ua0 > 0, sn["acc0"],
                    ca.if_else(ua3 * ue > 0, R03_0 @ sn["acc3"], ca.vertcat(-g, 0, 0)))
    fnrm = fi / ca.norm_2(fi)
    phi0 = ca.asin(ca.fmin(ca.fmax(fnrm[1], -1), 1))
    theta0 = ca.atan2(-fnrm[0], fnrm[2])
    r00 = kin.r_I0_euler(phi0, theta0, 0)
    s_t, s_b, s_a = e["init_tilt_sigma"], e["init_bias_sigma"], e["init_velocity_sigma"]
    yaw_sigma = 1e-3                                                   # yaw is defined as 0
    P0 = ca.SX.zeros(N_ERR, N_ERR)
    P0[0:3, 0:3] = ca.diag(ca.vertcat(s_t ** 2, s_t ** 2, yaw_sigma ** 2))   # inertial frame
    for i in range(3, 9):
        P0[i, i] = s_b ** 2
    for i in range(9, 12):                  # held still at power-up
        P0[i, i] = s_a ** 2                 # velocity [m/s]
        P0[i + 3, i + 3] = (s_a * 0.1) ** 2  # position [m]
    zero = {n: ca.SX.zeros(k) for n, k, _ in STATE_FIELDS}
    # the first rate sample, so that the first propagation (trapezoid) starts from it
    w00 = ca.if_else(ug0 > 0, sn["omega0"], ca.DM.zeros(3))
    x0 = _pack_state(dict(zero, r0=r00, P=_pack(P0), q_prev=q0, own_gyro=1, omega0=w00,
                          trk_w=w00))
    initf = ca.Function("mekf_init", [sens, flags, est], [x0], ["sensors", "flags", "est"],
                        ["state"])
    attitude = ca.Function("mekf_attitude", [xs], [_attitude(st)], ["state"], ["r0"])
    return {"mekf_tick": tick, "mekf_cov": cov, "mekf_gyro": gyro, "mekf_acc": accf,
            "mekf_attitude": attitude,
            "mekf_joseph_a": jos_a, "mekf_joseph_b": jos_b,
            "mekf_init": initf}


class MekfReference:
    """The MEKF on numbers: the CasADi graphs run in the order of SCHEDULE (as the C does)."""

    def __init__(self, model: GimbalModel, est: np.ndarray | None = None):
        self.f = mekf_functions(model)
        self.est = estimator_vector(model.params) if est is None else est
        self._phase = state_slice("phase")

    def init(self, sensors, flags) -> np.ndarray:
        return np.array(self.f["mekf_init"](sensors, flags, self.est)).ravel()

    def step(self, state, sensors, flags):
        state, out = self.f["mekf_tick"](state, sensors, flags, self.est)
        state = np.array(state).ravel()
        k = SCHEDULE.get(int(round(state[self._phase][0])))
        if k:
            state = np.array(self.f[k](state, self.est)).ravel()
        return state, np.array(out).ravel()


def gimbal_step_function(model: GimbalModel, mekf: dict | None = None) -> ca.Function:
    """The whole 1 kHz tick as one graph: mekf_tick, then the controller on its outputs.

    (state, sensors, flags, rt, est, r3d, omega3d) -> (state', out, tau, tau_ff, tau_fb, singular)
    One graph so that the two share the trigonometry of q; the scheduled MEKF kernels run after
    it, exactly as in MekfReference.step."""
    from .controller import N_RUNTIME, controller_function
    mekf = mekf or mekf_functions(model)
    ctrl = controller_function(model)
    S = ca.SX.sym
    xs, sens, flags, est = S("state", N_STATE), S("sensors", 15), S("flags", 5), S("est", N_EST)
    rt, r3d, w3d = S("rt", N_RUNTIME), S("r3d", 4), S("omega3d", 3)
    x1, out = mekf["mekf_tick"](xs, sens, flags, est)
    o = _split(out, OUTPUT_FIELDS)
    tau, tau_ff, tau_fb, sing = ctrl(o["q"], o["dq"], o["r0"], o["acc0"], o["omega3"], r3d, w3d,
                                     o["omega0"], o["domega0"], rt)
    return ca.Function("gimbal_step", [xs, sens, flags, rt, est, r3d, w3d],
                       [x1, out, tau, tau_ff, tau_fb, sing],
                       ["state", "sensors", "flags", "rt", "est", "r3d", "omega3d"],
                       ["state_next", "out", "tau", "tau_ff", "tau_fb", "singular"])
