"""The firmware's camera identification routine, one graph per kernel (docs/identification.md).

With the handle still (on a table, or held steadily), the routine

1. holds the joints where they are for SETTLE_S and averages IMU0: its gyro bias and the
   direction of gravity in frame 0 (the base attitude's tilt, eq. 6 with psi = 0);
2. blends into a multisine excitation of every joint about ``[identification].center`` within
   ``+- amplitude`` (BLEND_S), runs it for ``record_time`` and blends back to the start;
3. fits the camera's base parameters beta (:mod:`gimbalgen.ident`) to the torques it commands,
   tau - tau_rest = Y_b beta, by recursive least squares in square-root form: each sample's three
   rows are rotated into an upper-triangular R and its right-hand side z by Givens rotations
   (no normal equations, whose condition number is the square of R's);
4. on :func:`ident_finish_function`: beta = R^-1 z, the residual's variance s^2 = rss / (rows -
   n_b), the standard deviation of each parameter s |row of R^-1|, and the camera that has these
   base parameters (the dependent ones, and the mass where it is not identifiable, kept from
   gimbal_params).

The torque follows the excitation by a computed-torque law with the parameter file's camera:
D(q_ref) (ddq_ref + Kp e + Kd de) + g(q_ref) + tau_f(dq_ref), Kp = w^2, Kd = 2 w at w = 2 pi
PD_HZ. q, dq, ddq for the regressor are the encoders through a second-order state-variable filter
(FILTER_HZ, Butterworth), and the commanded torque goes through the same filter, so both sides
of the fit carry the same delay.

Each kernel is one graph; the C (templates/c/gimbal.c.j2) and :class:`IdentReference` run them in
the same schedule: ``track`` every tick, then ``rows`` on even ticks of the record and ``qr`` on
odd ones (the sample of the even tick rotated in), so that no tick pays for both.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from . import abi
from . import kinematics as kin
from .controller import N_RUNTIME
from .ident import BaseParameters, base_parameters, stacked_regressor
from .jit import compile_native
from .mekf import estimator_vector, mekf_functions
from .model import N_CAMERA, GimbalModel, camera_from_parameters

__all__ = ["SETTLE_S", "BLEND_S", "FILTER_HZ", "PD_HZ", "MOVE_RATE", "MOVE_TILT", "MOVE_TICKS",
           "BAD_TICKS", "HARMONICS", "routine_base", "excitation_function", "sanitize", "IdentLayout", "ident_functions",
           "IdentReference", "total_time"]

SETTLE_S = 1.0          # s, joints held, IMU0 averaged (gyro bias, gravity's direction)
BLEND_S = 2.0           # s, into the excitation and back out
FILTER_HZ = 20.0        # Hz, state-variable filter of the encoders and the torque
PD_HZ = 4.0             # Hz, the tracking loop's bandwidth (critically damped)
MOVE_RATE = 0.035       # rad/s (2 deg/s): IMU0's rate beyond its settle mean is the handle moving
MOVE_TILT = 0.035       # rad (2 deg): the gravity's direction off its settle mean, likewise
MOVE_TICKS = 20         # ticks in a row above either before the routine aborts
BAD_TICKS = 50          # ticks in a row without a usable encoder or IMU0 sample: aborted
TRACK_TOL = 0.2         # rad, a joint this far off its reference: aborted (blocked, or too weak)
# harmonics of 1 / record_time per joint: distinct, so that the columns of Y decorrelate
HARMONICS = ((4, 10, 22), (6, 14, 26), (8, 18, 30))
# refusal: a base parameter whose standard deviation exceeds this is not written
MAX_STD_COM = 3e-4      # m: first moments, as a COG of the file's mass
MAX_STD_MASS = 0.05     # of the file's mass
MAX_STD_INERTIA = 0.03  # of the mean diagonal entry of the file's I_O


def total_time(record_time: float) -> float:
    """s, the routine from start to DONE."""
    return SETTLE_S + 2 * BLEND_S + record_time


def routine_base(model: GimbalModel, n: int = 400, seed: int = 1) -> BaseParameters:
    """The base parameters the routine identifies: the regressor's at random states within the
    excitation's joint range, the handle still at its nominal attitude ([scenario])."""
    p = model.params
    c, a = p.identification.center, p.identification.amplitude
    rng = np.random.default_rng(seed)
    q = c + rng.uniform(-1, 1, (n, 3)) * a
    dq, ddq = rng.uniform(-1, 1, (n, 3)), rng.uniform(-5, 5, (n, 3))
    r0 = np.tile(kin.numeric(kin.r_I0_euler(*p.scenario.handle_attitude)), (n, 1))
    z4, z3 = np.zeros((n, 4)), np.zeros((n, 3))
    return base_parameters(stacked_regressor(model, (q, dq, ddq, r0, z4, z4, z3, z3)))


class IdentLayout:
    """gimbal_ident_state's real vector (abi.IDENT_STATE) as the graphs address it."""
    fields = tuple((f.name, f.length) for f in abi.IDENT_STATE.real_fields())
    size = abi.IDENT_STATE.n_reals()

    @staticmethod
    def split(v) -> dict:
        return abi.IDENT_STATE.split(v)

    @classmethod
    def join(cls, d: dict):
        return ca.vertcat(*[d[name] for name, _ in cls.fields])


def _svf(Ts: float, hz: float):
    """The state-variable filter y'' = w^2 (u - y) - 2 zeta w y', zeta = 1/sqrt(2), discretised
    exactly for u held over a tick: x+ = A x + B u, x = (y, y'); y'' from x and u."""
    w, z = 2 * np.pi * hz, 1 / np.sqrt(2)
    Ac = np.array([[0.0, 1.0], [-w * w, -2 * z * w]])
    Bc = np.array([0.0, w * w])
    # expm of the augmented matrix gives A and B at once
    M = np.zeros((3, 3))
    M[:2, :2], M[:2, 2] = Ac * Ts, Bc * Ts
    E = _expm(M)
    return E[:2, :2], E[:2, 2]


def _expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (small, well-scaled M)."""
    s = max(0, int(np.ceil(np.log2(max(np.abs(M).sum(axis=1).max(), 1e-300)))) + 1)
    A = M / 2 ** s
    E, T = np.eye(len(M)), np.eye(len(M))
    for k in range(1, 20):
        T = T @ A / k
        E = E + T
    for _ in range(s):
        E = E @ E
    return E


def _smooth(x, scale: float):
    """Quintic smoothstep on [0, 1] (zero first and second derivatives at both ends) of x, and
    its first two derivatives with respect to time, x = (t - t0) / scale."""
    x = ca.fmin(ca.fmax(x, 0), 1)
    return (x ** 3 * (10 - 15 * x + 6 * x * x), 30 * x * x * (1 - x) ** 2 / scale,
            60 * x * (1 - x) * (1 - 2 * x) / scale ** 2)


def _multisine():
    """Unit-peak multisine per joint: phases over HARMONICS and the peak to divide by."""
    rng = np.random.default_rng(7)
    phases = rng.uniform(0, 2 * np.pi, (3, len(HARMONICS[0])))
    u = np.linspace(0, 1, 20001)
    peak = np.array([np.abs(sum(np.sin(2 * np.pi * h * u + ph)
                                for h, ph in zip(HARMONICS[j], phases[j]))).max()
                     for j in range(3)])
    return phases, peak


def wrap(a):
    """a in [-pi, pi), without trigonometry."""
    return a - 2 * np.pi * ca.floor(a / (2 * np.pi) + 0.5)


def _reference(model: GimbalModel, t, q_start, centre):
    """q_ref(t) and its first two derivatives for a start at q_start, the sweep about
    ``centre`` (reached from q_start the shortest way round). The harmonics' sines come from
    the fundamental's by the angle-addition recurrence (two trigonometric calls a tick, not one
    per harmonic), their derivatives in closed form."""
    p = model.params.identification
    T = p.record_time
    phases, peak = _multisine()
    t1 = SETTLE_S + BLEND_S                 # the record starts
    t2 = t1 + T                             # ... and ends
    w1 = 2 * np.pi / T                      # rad/s, the fundamental
    th = w1 * (t - t1)
    c1, s1 = ca.cos(th), ca.sin(th)
    C, Sn = {1: c1}, {1: s1}
    for n in range(2, max(max(h) for h in HARMONICS) + 1):
        C[n] = C[n - 1] * c1 - Sn[n - 1] * s1
        Sn[n] = Sn[n - 1] * c1 + C[n - 1] * s1
    exc, dexc, ddexc = [], [], []
    for j in range(3):
        a = p.amplitude[j] / peak[j]
        sin_ = [Sn[h] * np.cos(ph) + C[h] * np.sin(ph) for h, ph in zip(HARMONICS[j], phases[j])]
        cos_ = [C[h] * np.cos(ph) - Sn[h] * np.sin(ph) for h, ph in zip(HARMONICS[j], phases[j])]
        exc.append(a * sum(sin_))
        dexc.append(a * sum(h * w1 * c for h, c in zip(HARMONICS[j], cos_)))
        ddexc.append(-a * sum((h * w1) ** 2 * sv for h, sv in zip(HARMONICS[j], sin_)))
    exc, dexc, ddexc = ca.vertcat(*exc), ca.vertcat(*dexc), ca.vertcat(*ddexc)
    a0, da0, dda0 = _smooth((t - SETTLE_S) / BLEND_S, BLEND_S)
    b0, db0, ddb0 = _smooth((t - t2) / BLEND_S, BLEND_S)
    w, dw, ddw = a0 - b0, da0 - db0, dda0 - ddb0
    delta = centre + exc - q_start
    q_ref = q_start + w * delta
    dq_ref = dw * delta + w * dexc
    ddq_ref = ddw * delta + 2 * dw * dexc + w * ddexc
    return q_ref, dq_ref, ddq_ref, t1, t2


def excitation_function(model: GimbalModel) -> ca.Function:
    """(t [s], q_start [rad]) -> (q_ref, dq_ref, ddq_ref): the routine's joint reference."""
    t, q0 = ca.SX.sym("t"), ca.SX.sym("q_start", 3)
    q, dq, ddq, _, _ = _reference(model, t, q0, _centre(model, q0))
    return ca.Function("ident_reference", [t, q0], [q, dq, ddq], ["t", "q_start"],
                       ["q_ref", "dq_ref", "ddq_ref"])


def _centre(model: GimbalModel, q_start):
    """The sweep's centre reached from q_start the shortest way round."""
    return q_start + wrap(ca.DM(model.params.identification.center) - q_start)


def _tilt(f):
    """A base attitude r_I^0 whose up direction in frame 0, R^T e_z, is that of the specific
    force f (its heading is of no consequence to gravity): the shortest arc from f to e_z,
    through a half turn about x first where f points down (no trigonometry)."""
    fn = f / ca.norm_2(f)
    up = ca.vertcat(1 + fn[2], fn[1], -fn[0], 0)
    # f' = R_x(pi) f = (fx, -fy, -fz); arc a of f' to e_z; r = a (x) (0, 1, 0, 0)
    a = ca.vertcat(1 - fn[2], -fn[1], -fn[0])
    down = ca.vertcat(-a[1], a[0], 0, -a[2])
    r = ca.if_else(fn[2] >= 0, up, down)
    return r / ca.norm_2(r)


def _camera_pi(rt):
    """pi (10) of gimbal_params' camera fields: m, m c, I_O about frame 3's origin."""
    cam = abi.PARAMS.split(rt, "controller")
    m, c = cam["camera_mass"], cam["camera_com"]
    Jv = cam["camera_inertia"]        # xx yy zz xy xz yz
    J = ca.vertcat(ca.horzcat(Jv[0], Jv[3], Jv[4]), ca.horzcat(Jv[3], Jv[1], Jv[5]),
                   ca.horzcat(Jv[4], Jv[5], Jv[2]))
    I_O = J + m * (ca.dot(c, c) * ca.DM.eye(3) - c @ c.T)
    return ca.vertcat(m, m * c, I_O[0, 0], I_O[0, 1], I_O[1, 1], I_O[0, 2], I_O[1, 2], I_O[2, 2])


def _packed(nb: int):
    """Index of R[i, j] (i <= j) in the packed upper triangle, row by row."""
    return lambda i, j: i * nb - i * (i - 1) // 2 + (j - i)


@dataclass
class _Symbols:
    """What every kernel's graph is built from: the inputs' symbols and their fields."""
    model: GimbalModel
    base: BaseParameters
    L: IdentLayout
    xs: ca.SX
    sens: ca.SX
    ok: ca.SX
    rt: ca.SX

    def __post_init__(self):
        p = self.model.params
        self.Ts = p.controller.Ts
        self.b, self.d = list(self.base.independent), list(self.base.dependent)
        self.nb = len(self.b)
        self.st = self.L.split(self.xs)
        self.sn = abi.SENSORS.split(self.sens)
        self.ctl = abi.PARAMS.split(self.rt, "controller")
        rt = self.rt
        self.cam_v = rt[abi.PARAMS.offset("camera_mass"):abi.PARAMS.offset("camera_mass")
                        + N_CAMERA]
        self.fric = rt[abi.PARAMS.offset("friction_viscous"):
                       abi.PARAMS.offset("friction_shape") + 3]
        self.n_settle = round(SETTLE_S / self.Ts)
        self.flag = {f.name: f.mask for f in abi.IDENT_FLAGS}


def ident_functions(model: GimbalModel, base: BaseParameters | None = None):
    """(graphs by name, the state's layout, the base parameters): the routine's graphs (module
    docstring) are

    * ``ident_start(sens, rt) -> state``: a fresh state (q_start from the encoders);
    * ``ident_track(state, sens, ok, rt) -> (state', tau, status)``: every tick; ``sens`` the
      calibrated sample (gimbal_sensors' reals), ``ok`` 1 when the encoders and IMU0 are usable;
    * ``ident_rows(state, rt) -> state'``: the regressor rows of the filtered sample into row_buf;
    * ``ident_qr(state) -> state'``: row_buf rotated into (R, z, rss);
    * ``ident_finish(state, rt) -> (rt', beta, std, status)``: the fit, the camera written into
      the controller part of gimbal_params where every std is within its bound.
    """
    base = base or routine_base(model)
    L = IdentLayout()
    S = ca.SX.sym
    c = _Symbols(model, base, L, S("state", L.size), S("sens", abi.SENSORS.n_reals()), S("ok"),
                 S("rt", N_RUNTIME))
    fn = {f.name(): f for f in (_start(c), _track(c), _track(c, logged=True), _rows(c), _qr(c),
                                _finish(c))}
    return fn, L, base


def _start(c: _Symbols) -> ca.Function:
    """A fresh state: q_start from the encoders, the filters there at rest."""
    L, sens, rt, sn = c.L, c.sens, c.rt, c.sn
    q0 = wrap(sn["q"])
    new = {name: ca.DM.zeros(n) for name, n in L.fields}
    new["q_start"] = q0
    new["centre"] = _centre(c.model, q0)
    new["qf"] = ca.vertcat(q0, ca.DM.zeros(3))
    return ca.Function("ident_start", [sens, rt], [L.join(new)],
                        ["sens", "rt"], ["state"])


def _filters(c: _Symbols, q_in, tau):
    """The state-variable filters, both driven by samples at t_k: the encoders and the torque
    about t_k (the mean of the last command and this one). Returns the encoder filter's next
    angles and rates, the torque filter's next state, and this tick's sample."""
    st, Ts = c.st, c.Ts
    qf, dqf = st["qf"][0:3], st["qf"][3:6]
    A, B = _svf(Ts, FILTER_HZ)
    A_, B_ = ca.DM(A), ca.DM(B)
    tau_mid = 0.5 * (st["tau_prev"] + tau)
    qn, tn = [], []
    for j in range(3):
        qn.append(A_ @ ca.vertcat(qf[j], dqf[j]) + B_ * q_in[j])
        tn.append(A_ @ ca.vertcat(st["tf"][j], st["tf"][3 + j]) + B_ * tau_mid[j])
    qf1, dqf1 = ca.vertcat(*[v[0] for v in qn]), ca.vertcat(*[v[1] for v in qn])
    tf1 = ca.vertcat(*[v[0] for v in tn])
    # the sample at the middle of the tick: a held input's filter has there the mean
    # acceleration over the tick (its value at the tick's start carries the step of the held
    # encoder angle, w^2 times the increment)
    smp = ca.vertcat(0.5 * (qf + qf1), 0.5 * (dqf + dqf1), (dqf1 - dqf) / Ts,
                     0.5 * (st["tf"][0:3] + tf1))
    return qf1, dqf1, ca.vertcat(tf1, *[v[1] for v in tn]), smp


def _track(c: _Symbols, logged: bool = False) -> ca.Function:
    """Every tick: reference, computed torque, the filters, IMU0's monitor, the diagnoses.
    ``logged``: ident_track_logged, the same with the torque an input (a log's commanded
    torque, for the fit offline) instead of the computed one, and no TRACKING."""
    model, L, Ts, xs = c.model, c.L, c.Ts, c.xs
    sens, ok, rt, st, sn = c.sens, c.ok, c.rt, c.st, c.sn
    ctl, cam_v, fric, n_settle, flag = c.ctl, c.cam_v, c.fric, c.n_settle, c.flag
    p = c.model.params
    k = st["k"]
    t = k * Ts
    q_ref, dq_ref, ddq_ref, t1, t2 = _reference(model, t, st["q_start"], st["centre"])
    # the encoders: the angle nearest the filter's (no wrap jump); the filter's own when missing
    qf, dqf = st["qf"][0:3], st["qf"][3:6]
    q_in = ca.if_else(ok > 0, qf + wrap(sn["q"] - qf), qf)
    # IMU0: the settle means, then the handle's motion against them
    n_settle = round(SETTLE_S / Ts)
    settling = t < SETTLE_S
    acc0, w0 = sn["acc0"], sn["omega0"]
    use = ca.logic_and(settling, ok > 0)
    acc_sum = st["acc_sum"] + ca.if_else(use, acc0, ca.DM.zeros(3))
    w_sum = st["w_sum"] + ca.if_else(use, w0, ca.DM.zeros(3))
    acc_lp = ca.if_else(ok > 0, st["acc_lp"] + (acc0 - st["acc_lp"]) * (Ts / 0.05), st["acc_lp"])
    acc_ref, w_bias = st["acc_sum"] / n_settle, st["w_sum"] / n_settle
    cosang = ca.dot(acc_lp, acc_ref) / ca.fmax(ca.norm_2(acc_lp) * ca.norm_2(acc_ref), 1e-9)
    moving = ca.logic_or(ca.norm_2(w0 - w_bias) > MOVE_RATE, cosang < np.cos(MOVE_TILT))
    moving = ca.logic_and(ca.logic_and(ca.logic_not(settling), ok > 0), moving)
    move_run = ca.if_else(moving, st["move_run"] + 1, 0)
    bad_run = ca.if_else(ok > 0, 0, st["bad_run"] + 1)
    # the tilt of the base: the settle mean once there is one, the low-passed sample before
    r0 = _tilt(ca.if_else(settling, acc_lp, acc_ref))
    # computed torque with gimbal_params' camera (the parameter file's until identified)
    wc = 2 * np.pi * PD_HZ
    e, de = q_ref - q_in, dq_ref - dqf
    D = model.D_rt(q_ref, cam_v, fric)
    tau = (D @ (ddq_ref + wc * wc * e + 2 * wc * de) + model.g_rt(q_ref, r0, cam_v, fric)
           + model.tau_f_rt(dq_ref, cam_v, fric))
    tau_max = ctl["tau_max"]
    tau_in = ca.SX.sym("tau_in", 3)
    if logged:
        tau = tau_in
    sat = ca.mmax(ca.fabs(tau) - tau_max) >= 0
    # a sum keeps a NaN (fmax, and so the saturation, would drop it): a corrupted state
    finite = ca.sum1(ca.fabs(tau)) < 1e30
    tau = ca.fmin(ca.fmax(tau, -tau_max), tau_max)
    recording = ca.logic_and(t >= t1, t < t2)
    done_t = total_time(p.identification.record_time)
    diag = st["diag"]
    diag = _add(diag, move_run >= MOVE_TICKS, flag["GIMBAL_IDENT_MOVED"])
    diag = _add(diag, bad_run >= BAD_TICKS, flag["GIMBAL_IDENT_SENSOR"])
    if not logged:
        diag = _add(diag, ca.logic_and(ok > 0, ca.mmax(ca.fabs(e)) > TRACK_TOL),
                    flag["GIMBAL_IDENT_TRACKING"])
    diag = _add(diag, ca.logic_and(recording, sat), flag["GIMBAL_IDENT_SATURATED"])
    diag = _add(diag, t >= done_t, flag["GIMBAL_IDENT_DONE"])
    diag = _add(diag, ca.logic_not(finite), flag["GIMBAL_IDENT_CORRUPT"])
    aborted = _aborted(diag, flag)
    tau = ca.if_else(aborted, ca.DM.zeros(3), tau)
    qf1, dqf1, tf_next, smp = _filters(c, q_in, tau)
    nxt = dict(st, k=ca.if_else(ca.logic_or(aborted, t >= done_t), k, k + 1),
               qf=ca.vertcat(qf1, dqf1), tf=tf_next, tau_prev=tau,
               acc_sum=acc_sum, w_sum=w_sum, acc_lp=acc_lp, smp=smp,
               move_run=ca.fmin(move_run, 1e6), bad_run=ca.fmin(bad_run, 1e6), diag=diag)
    ins, names = [xs, sens, ok, rt], ["state", "sens", "ok", "rt"]
    if logged:
        ins, names = ins + [tau_in], names + ["tau_in"]
    return ca.Function("ident_track_logged" if logged else "ident_track", ins,
                       [L.join(nxt), tau, diag, recording], names,
                       ["state_next", "tau", "status", "recording"])


def _rows(c: _Symbols) -> ca.Function:
    """The filtered sample's regressor rows [Y_b | tau - tau_rest] into row_buf."""
    model, L, b, xs, rt = c.model, c.L, c.b, c.xs, c.rt
    st, fric, n_settle, nb = c.st, c.fric, c.n_settle, c.nb
    reg = model.regressor_functions()
    z3 = ca.DM.zeros(3)
    sm = st["smp"]
    qs, dqs, ddqs, taus = sm[0:3], sm[3:6], sm[6:9], sm[9:12]
    r0s = _tilt(st["acc_sum"] / n_settle)
    Y = reg["camera_regressor_qb_rt"](qs, dqs, ddqs, r0s, z3, z3, z3, z3, fric)
    rest = reg["camera_rest_qb_rt"](qs, dqs, ddqs, r0s, z3, z3, z3, z3, fric)
    rows = ca.horzcat(Y[:, b], taus - rest)
    nxt = dict(st, row_buf=ca.vertcat(ca.vec(rows.T), ca.DM.zeros(3 * (abi.N_PI - nb))))
    return ca.Function("ident_rows", [xs, rt], [L.join(nxt)], ["state", "rt"],
                        ["state_next"])


def _qr(c: _Symbols) -> ca.Function:
    """row_buf's three rows rotated into (R, z) by Givens rotations; rss their residuals."""
    L, nb, xs, st = c.L, c.nb, c.xs, c.st
    at = _packed(nb)
    R = [st["R"][i] for i in range(abi.N_PI_PACKED)]
    z = [st["z"][i] for i in range(abi.N_PI)]
    rss = st["rss"]
    for row in range(3):
        v = [st["row_buf"][row * (nb + 1) + j] for j in range(nb + 1)]
        for i in range(nb):
            a, bb = R[at(i, i)], v[i]
            h = ca.sqrt(a * a + bb * bb)
            hs = ca.fmax(h, 1e-30)
            c, s = ca.if_else(h > 0, a / hs, 1), ca.if_else(h > 0, bb / hs, 0)
            R[at(i, i)] = h
            for j in range(i + 1, nb):
                R[at(i, j)], v[j] = c * R[at(i, j)] + s * v[j], c * v[j] - s * R[at(i, j)]
            z[i], v[nb] = c * z[i] + s * v[nb], c * v[nb] - s * z[i]
        rss = rss + v[nb] * v[nb]
    nxt = dict(st, R=ca.vertcat(*R), z=ca.vertcat(*z), rss=rss, rows=st["rows"] + 3)
    return ca.Function("ident_qr", [xs], [L.join(nxt)], ["state"], ["state_next"])


def _finish(c: _Symbols) -> ca.Function:
    """beta, its standard deviations, and the camera written where within bounds."""
    base, nb, b, d, xs = c.base, c.nb, c.b, c.d, c.xs
    rt, st, flag = c.rt, c.st, c.flag
    at = _packed(nb)
    Rm = ca.SX.zeros(nb, nb)
    for i in range(nb):
        for j in range(i, nb):
            Rm[i, j] = st["R"][at(i, j)]
    Rinv = _upper_inverse(Rm)
    beta = Rinv @ st["z"][:nb]
    dof = ca.fmax(st["rows"] - nb, 1)
    s2 = st["rss"] / dof
    std = ca.sqrt(s2 * ca.sum2(Rinv * Rinv))
    pi_file = _camera_pi(rt)
    pi_new = ca.SX(pi_file)
    Kd = ca.DM(base.K)
    pb = beta - (Kd @ pi_file[d] if d else 0)
    for row, i in enumerate(b):
        pi_new[i] = pb[row]
    cam_new = camera_from_parameters(pi_new)     # m, c, J (xx yy zz xy xz yz)
    # the bounds: first moments as a COG of the file's mass, inertia of the file's I_O
    m_file = pi_file[0]
    scale_I = (pi_file[4] + pi_file[6] + pi_file[9]) / 3
    bound = []
    for i in b:
        bound.append(MAX_STD_MASS * m_file if i == 0 else
                     MAX_STD_COM * m_file if i <= 3 else MAX_STD_INERTIA * scale_I)
    bound = ca.vertcat(*bound)
    within = ca.DM(1)
    for i in range(nb):
        within = ca.logic_and(within, std[i] <= bound[i])
    # a camera: mass > 0, J positive definite (leading minors)
    Jv = cam_new[4:10]
    J = ca.vertcat(ca.horzcat(Jv[0], Jv[3], Jv[4]), ca.horzcat(Jv[3], Jv[1], Jv[5]),
                   ca.horzcat(Jv[4], Jv[5], Jv[2]))
    physical = ca.logic_and(ca.logic_and(cam_new[0] > 0, J[0, 0] > 0),
                            ca.logic_and(ca.det(J[0:2, 0:2]) > 0, ca.det(J) > 0))
    enough = st["rows"] > 3 * nb
    done = ca.logic_and(_has(st["diag"], flag["GIMBAL_IDENT_DONE"]),
                        ca.logic_not(_aborted(st["diag"], flag)))
    diag = st["diag"]
    diag = _add(diag, ca.logic_not(ca.logic_and(within, enough)), flag["GIMBAL_IDENT_UNCERTAIN"])
    diag = _add(diag, ca.logic_not(physical), flag["GIMBAL_IDENT_NOT_PHYSICAL"])
    write = ca.logic_and(ca.logic_and(done, ca.logic_and(within, enough)), physical)
    diag = _add(diag, write, flag["GIMBAL_IDENT_WRITTEN"])
    cam_lo = abi.PARAMS.offset("camera_mass")
    camera = ca.if_else(write, cam_new, rt[cam_lo:cam_lo + N_CAMERA])
    return ca.Function("ident_finish", [xs, rt], [camera, beta, std, diag],
                        ["state", "rt"], ["camera", "beta", "std", "status"])


def _has(bits, mask):
    return ca.fmod(ca.floor(bits / mask), 2) > 0


def _add(bits, cond, mask):
    """bits with the flag ``mask`` set where ``cond`` (sticky: an integer-valued real)."""
    return bits + ca.if_else(ca.logic_and(cond, ca.logic_not(_has(bits, mask))), mask, 0)


def _aborted(bits, flag):
    out = ca.DM(0)
    for name in abi.IDENT_ABORTS:
        out = ca.logic_or(out, _has(bits, flag[name]))
    return out


def _upper_inverse(R):
    """R^-1 of an upper-triangular SX matrix by back substitution (a zero pivot gives inf)."""
    n = R.shape[0]
    X = ca.SX.zeros(n, n)
    for j in range(n):
        X[j, j] = 1 / R[j, j]
        for i in range(j - 1, -1, -1):
            acc = 0
            for kk in range(i + 1, j + 1):
                acc = acc + R[i, kk] * X[kk, j]
            X[i, j] = -acc / R[i, i]
    return X


def sanitize(z, valid: int, est) -> tuple[np.ndarray, float, dict]:
    """The C's sanitize on numbers: a sensor whose valid bit is clear, or whose sample is not
    finite or not below abi.SATURATION of its full scale (abi.Q_RANGE for the encoders), is
    zeroed; then the calibration. Returns (the calibrated sample, ok): ok 1 when the encoders
    and IMU0's gyro and accelerometer are all usable), and each sensor's use."""
    z = np.array(z, float)
    use = {}
    for i, (name, sl, rng) in enumerate(_usable_ranges(tuple(np.asarray(est, float).tolist()))):
        # a NaN is not below the bound either: not usable
        use[name] = bool((valid >> i) & 1) and all(abs(v) < rng for v in z[sl].ravel().tolist())
        if not use[name]:
            z[sl] = 0.0
    return z, float(use["q"] and use["omega0"] and use["acc0"]), use


def _scalar(v) -> float:
    """A 1x1 DM or a one-entry array (a Native result) as a float."""
    return float(np.asarray(v, float).reshape(-1)[0])


@functools.lru_cache(maxsize=8)
def _usable_ranges(est: tuple) -> tuple:
    """(sensor, its slice of gimbal_sensors, the bound of a usable sample) for sanitize."""
    e = abi.PARAMS.split(np.asarray(est, float), "estimator")
    return tuple((name, abi.SENSORS.slice(name),
                  abi.Q_RANGE if abi.SENSOR_RANGE[name] is None
                  else abi.SATURATION * float(e[abi.SENSOR_RANGE[name]][0]))
                 for name in abi.ALL_SENSORS)


class IdentReference:
    """The routine on numbers, in the C's schedule: track every tick, then rows on even ticks of
    the record and qr on odd ones; raw samples with their valid bits, as gimbal_ident_step."""

    def __init__(self, model: GimbalModel, base: BaseParameters | None = None,
                 native: bool = False):
        """``native``: the per-tick graphs called compiled (:mod:`gimbalgen.jit`) instead of
        through CasADi's call, which converts every argument and result: the same graphs, a
        long log's fit in seconds."""
        self.fn, self.layout, self.base = ident_functions(model, base)
        self._cal = mekf_functions(model)["mekf_calibrate"]
        if native:
            for name in ("ident_start", "ident_track", "ident_track_logged", "ident_rows",
                         "ident_qr"):
                self.fn[name] = compile_native(self.fn[name])
            self._cal = compile_native(self._cal)
        self.est = estimator_vector(model.params)
        self.state = None

    def _sample(self, z, valid):
        zc, ok, use = sanitize(z, valid, self.est)
        return np.array(self._cal(zc, self.est)).ravel(), ok, use

    def start(self, z, valid: int, rt) -> int:
        """gimbal_ident_start: SENSOR (the state not touched) without a usable encoder sample."""
        zc, _, use = self._sample(z, valid)
        if not use["q"]:
            return abi.flag("GIMBAL_IDENT_SENSOR")
        self.state = np.array(self.fn["ident_start"](zc, rt)).ravel()
        return 0

    def _schedule(self, x, rec, rt) -> None:
        """After the track kernel: rows on even ticks of the record, qr on odd ones."""
        x = np.array(x).ravel()
        if _scalar(rec) > 0:
            x = np.array(self.fn["ident_rows"](x, rt) if int(self.state[0]) % 2 == 0
                         else self.fn["ident_qr"](x)).ravel()
        self.state = x

    def step(self, z, valid: int, rt):
        """(tau, status) of one tick."""
        zc, ok, _ = self._sample(z, valid)
        x, tau, status, rec = self.fn["ident_track"](self.state, zc, ok, rt)
        self._schedule(x, rec, rt)
        return np.array(tau).ravel(), int(_scalar(status))

    def step_logged(self, z, valid: int, rt, tau):
        """A tick of a log: the commanded torque ``tau`` given (ident_track_logged)."""
        zc, ok, _ = self._sample(z, valid)
        x, _, status, rec = self.fn["ident_track_logged"](self.state, zc, ok, rt, tau)
        self._schedule(x, rec, rt)
        return int(_scalar(status))

    def fit_log(self, sensors, valid, tau, rt):
        """The fit of a log of the routine from its start (rows: raw samples, valid bits,
        commanded torques): finish's (rt', beta, std, status), or ``None`` with the start's
        flags when its first sample has no encoders."""
        bad = self.start(sensors[0], int(valid[0]), rt)
        if bad:
            return None, bad
        for z, v, t in zip(sensors, valid, tau):
            self.step_logged(z, int(v), rt, t)
        return self.finish(rt), 0

    def finish(self, rt):
        """(gimbal_params' controller part after, beta, std, status)."""
        cam, beta, std, status = self.fn["ident_finish"](self.state, rt)
        rt = np.array(rt, float).copy()
        k = abi.PARAMS.offset("camera_mass")
        rt[k:k + N_CAMERA] = np.array(cam).ravel()
        return rt, np.array(beta).ravel(), np.array(std).ravel(), int(float(status))
