"""The operator's set-point generator: follow modes, joystick, recenter and an external target
(MAVLink Gimbal Protocol v2), one graph per kernel (docs/follow.md).

Frames. The controller wants the camera attitude r_{I,d}^3 and its rate omega_3d in frame 3. An
operator thinks in the camera's yaw, pitch and roll: those of its FRD axes (forward = the line of
sight, right, down; the columns of M, frame-3 coordinates, from ``[follow]``) in a world frame W
with z down, W = I turned half a turn about x_I (T = diag(1, -1, -1); I is z up, its heading the
estimator's). The set-point is s = (psi, theta, phi), aerospace Z-Y-X angles:

    R_W^F = R_z(psi) R_y(theta) R_x(phi),    R_I^3d = T R_W^F M^T,
    omega_3d = M [phi' - psi' s_theta,  theta' c_phi + psi' c_theta s_phi,
                  -theta' s_phi + psi' c_theta c_phi]                (frame 3)

The handle's angles h are those of the FRD frame the camera has at q = 0, T R(r_I^0) M: its yaw
is the handle's heading about gravity, for any gimbal.

Per axis and tick, a law gives a commanded rate; it is clipped to rate_max and reached at most
at accel_max (so that s' never jumps: every switch is bumpless), and s integrates it by the
trapezoid rule:

* follow (Pan: yaw; Pan+tilt: yaw, pitch; FPV: all three): e = wrap(h + o - s), the deadband
  e_d = sign(e) max(|e| - d, 0), s' = e_d / tau (with expo: rate_max ((1 - x) u + x u^3),
  u = e_d / (rate_max tau)); at a constant handle rate the lag is Omega tau + d. The offset o
  is captured as wrap(s - h) whenever the axis is not following (so that it starts from where
  it is: yaw lock and follow relative to the heading at the switch; an axis that follows in
  both modes of a switch keeps it) and moved by the joystick;
* lock: s' = 0, plus the joystick: rate joystick_rate ((1 - x) u + x u^3) past the deadband;
* recenter: to (h_f, 0, 0) or the stored pose (h_f + yaw, pitch, roll), h_f the handle's
  heading through a first-order lag of HEADING_TAU (a shaking handle's heading is no target):
  s' = h_f' + sign(e) min(|e| / RECENTER_TAU, sqrt(2 a |e|)), the rate from which
  a = RECENTER_BRAKE accel_max stops at the target;
* external: the frame's angles extrapolated at its rates (given, or from the last two frames),
  s' = rate + the same braking law at external_tau; a rate-only axis s' = rate; older than
  timeout: held where it is (not zero torque) until a new frame, a mode change or a recenter.

The pitch brakes before pitch_limits and is clamped to them.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from . import abi
from . import kinematics as kin
from .params import Params

__all__ = ["MODES", "FOLLOWS", "PHASES", "RECENTER_TAU", "RECENTER_DONE", "RECENTER_DONE_RATE",
           "HEADING_MIN", "HEADING_TAU", "RECENTER_BRAKE", "EXT_DT_MAX", "ext_clock_max", "integer_fields", "follow_state_sane", "camera_axes", "follow_vector", "follow_functions",
           "FollowReference", "wrap", "euler_of", "setpoint_of"]

# the operator's modes (gimbal_follow_input.mode) and which axes (yaw, pitch, roll) follow
MODES = ("LOCK", "PAN", "PAN_TILT", "FPV")
FOLLOWS = ((0, 0, 0), (1, 0, 0), (1, 1, 0), (1, 1, 1))
# gimbal_follow_state.phase
PHASES = ("OPERATOR", "RECENTER", "RECENTER_STORED", "EXTERNAL", "HOLD")
RECENTER_TAU = 0.05          # s, the recenter's last approach is first order with this
RECENTER_DONE = 2e-3         # rad: the recenter ends within this of its target on every axis
RECENTER_DONE_RATE = 2e-2    # rad/s ... and this close to the target's rate
HEADING_MIN = float(np.sin(np.radians(5.0)))   # the handle's forward within 5 deg of vertical:
                                               # its heading and roll are held
HEADING_TAU = 0.5            # s, the recenter's heading: the handle's through this lag
RECENTER_BRAKE = 0.6         # of accel_max: the recenter's braking; the rest is for its
                             # target's own acceleration (a shaking heading) and the frame-3 mix
EXT_DT_MAX = 0.25            # s: frames further apart give no rate; none extrapolated longer
TIMEOUT_MAX = 60.0           # s, the largest timeout (abi.FOLLOW_RANGES)
FOLLOW_SMOOTH = 0.25         # the follow rate's smoothing, of follow_tau: critically damped
GIMBAL_LOCK_C2 = 1e-10       # cos^2 theta below this: theta = +-90 deg, phi folded into psi
T_W = np.diag([1.0, -1.0, -1.0])               # I (z up) -> W (z down)


def ext_clock_max(Ts: float) -> float:
    """ticks: the clock since the last frame stops past the largest timeout (an exact integer in
    float: at most 2^24)."""
    return float(min(int(np.ceil(TIMEOUT_MAX / Ts)) + 2, 2 ** 24))


def wrap(a):
    """a in [-pi, pi), without trigonometry."""
    return a - 2 * np.pi * ca.floor(a / (2 * np.pi) + 0.5)


def camera_axes(params: Params) -> np.ndarray:
    """M: the camera's forward, right and down axes as columns, frame-3 coordinates. Without
    [follow] line_of_sight and up: the shot's roll axis forward, and up whichever of +-pan axis
    points up at the shot's start (its handle attitude and joints)."""
    f = params.follow
    if f.line_of_sight is not None:
        fwd, up = np.asarray(f.line_of_sight, float), np.asarray(f.up, float)
    else:
        shot = params.scenario
        fwd, pan = np.asarray(shot.roll_axis, float), np.asarray(shot.pan_axis, float)
        chain = kin.Chain(params.kinematics.axes, params.kinematics.origins)
        R = kin.numeric(kin.quat_rotmat(kin.quat_mul(kin.r_I0_euler(*shot.handle_attitude),
                                                     chain.r03(shot.joints))))
        up = pan if float((R @ pan)[2]) >= 0 else -pan
    fwd = fwd / np.linalg.norm(fwd)
    down = -(up - (up @ fwd) * fwd)
    down = down / np.linalg.norm(down)
    M = np.column_stack([fwd, np.cross(down, fwd), down])
    return np.where(np.abs(M) < 1e-15, 0.0, M) + 0.0


def follow_vector(params: Params) -> np.ndarray:
    """gimbal_follow_params' real vector of the file's [follow] (gimbal_follow_params_default)."""
    f = params.follow
    return abi.FOLLOW_PARAMS.pack(dict(
        follow_tau=f.tau, deadband=f.deadband, expo=f.expo, rate_max=f.rate_max,
        accel_max=f.accel_max, joy_rate=f.joystick_rate, joy_expo=f.joystick_expo,
        joy_deadband=f.joystick_deadband, ext_tau=f.external_tau, timeout=f.timeout,
        pitch_limits=f.pitch_limits, stored_pose=f.stored_pose))


def euler_of(R):
    """(psi, theta, phi) of R = R_z(psi) R_y(theta) R_x(phi), and the squared cosine of theta
    (from the first column: small where psi and phi are ill-defined)."""
    c2 = R[0, 0] ** 2 + R[1, 0] ** 2
    # at theta = +-90 deg only psi -+ phi is defined: phi = 0, psi from the second column
    lock = c2 < GIMBAL_LOCK_C2
    psi = ca.if_else(lock, ca.atan2(-R[0, 1], R[1, 1]), ca.atan2(R[1, 0], R[0, 0]))
    phi = ca.if_else(lock, 0, ca.atan2(R[2, 1], R[2, 2]))
    return ca.vertcat(psi, ca.atan2(-R[2, 0], ca.sqrt(c2)), phi), c2


def _frd(r, M):
    """The FRD frame of attitude r_I^3 (or of r_I^0 at q = 0) in W: T R(r) M."""
    return ca.DM(T_W) @ kin.quat_rotmat(r) @ ca.DM(M)


def setpoint_of(s, ds, M):
    """(r_{I,d}^3, omega_3d) of the angles s = (psi, theta, phi) and their rates (module
    docstring)."""
    psi, th, phi = s[0], s[1], s[2]
    q_wf = kin.quat_mul(kin.quat_mul(kin.quat_axis(psi, 2), kin.quat_axis(th, 1)),
                        kin.quat_axis(phi, 0))
    q_m = ca.DM(kin.rotmat_to_quat(M))
    r3d = kin.quat_mul(kin.quat_mul(ca.DM([0.0, 1.0, 0.0, 0.0]), q_wf), kin.quat_conj(q_m))
    return r3d, ca.DM(M) @ _euler_rates(s, ds)


def _euler_rates(s, ds):
    """The body rate (FRD axes) of Z-Y-X angles s changing at ds."""
    th, phi = s[1], s[2]
    return ca.vertcat(ds[2] - ds[0] * ca.sin(th),
                      ds[1] * ca.cos(phi) + ds[0] * ca.cos(th) * ca.sin(phi),
                      -ds[1] * ca.sin(phi) + ds[0] * ca.cos(th) * ca.cos(phi))


def _sgn(x):
    return ca.if_else(x < 0, -1, 1)


def _brake(e, tau, a):
    """sign(e) min(|e| / tau, sqrt(2 a |e|)): first order near the target, and never faster
    than accel_max can stop within |e|."""
    m = ca.fabs(e)
    return _sgn(e) * ca.fmin(m / tau, ca.sqrt(2 * a * m))


def _unit_finite(q):
    """1 where q is a finite quaternion of unit norm within abi.UNIT_TOL."""
    n2 = ca.dot(q, q)
    return ca.logic_and(n2 >= (1 - abi.UNIT_TOL) ** 2, n2 <= (1 + abi.UNIT_TOL) ** 2)


BIG = 1e30      # beyond it an input is no number (within float's range, unlike inf)


def _finite(x):
    """1 where |x| <= BIG (NaN and inf fail the conjunction)."""
    return ca.logic_and(x >= -BIG, x <= BIG)


def _nan(x):
    """1 where x is NaN: it fails both comparisons, +-inf passes one (CasADi folds x == x to 1,
    so NaN is told by order)."""
    return ca.logic_not(ca.logic_or(x >= -BIG, x <= BIG))


def follow_functions(params: Params) -> dict:
    """The generator's graphs (names as the kernels):

    * ``follow_init(r3, r0) -> state``: the set-point at the camera's attitude r3 (or, when r3
      is not a unit quaternion, level at the handle's heading), at rest, mode LOCK;
    * ``follow_step(state, u, cmd, fp) -> (state', r3d, omega3d, status)``: one tick; ``u`` the
      real fields of gimbal_follow_input, ``cmd`` its mode (a valid one) and command bits as
      reals (FOLLOW_COMMANDS' order), ``fp`` gimbal_follow_params' reals;
    * ``follow_hold(state) -> (r3d, omega3d)``: the state's set-point at rest;
    * ``follow_check(fp) -> bad``: 1 when a field of gimbal_follow_params is out of its range;
    * ``follow_report(r0, r3, omega3) -> (q, rate, delta_yaw, ok)``: the camera's attitude as a
      MAVLink gimbal device reports it (:func:`_report`).
    """
    c = _Tick(params.controller.Ts, camera_axes(params))
    r3h, w3h = setpoint_of(c.st["s"], ca.DM.zeros(3), c.M)
    return {"follow_step": _step(c), "follow_init": _init(c.M),
            "follow_hold": ca.Function("follow_hold", [c.st_v], [r3h, w3h], ["state"],
                                       ["r3d", "omega3d"]),
            "follow_check": _check_function(c.fp_v, c.fp), "follow_report": _report(c.M)}


class _Tick:
    """A tick's symbols, their fields, and the status word as it is built."""

    def __init__(self, Ts: float, M: np.ndarray):
        S = ca.SX.sym
        self.Ts, self.M = Ts, M
        self.clock_max = ext_clock_max(Ts)
        self.st_v = S("state", abi.FOLLOW_STATE.n_reals())
        self.u_v = S("u", abi.FOLLOW_INPUT.n_reals())
        self.cmd_v = S("cmd", 1 + len(abi.FOLLOW_COMMANDS))
        self.fp_v = S("fp", abi.FOLLOW_PARAMS.n_reals())
        self.st = abi.FOLLOW_STATE.split(self.st_v)
        self.u = abi.FOLLOW_INPUT.split(self.u_v)
        self.fp = abi.FOLLOW_PARAMS.split(self.fp_v)
        self.bit = {f.name: self.cmd_v[1 + i] for i, f in enumerate(abi.FOLLOW_COMMANDS)}
        self.mode = self.cmd_v[0]
        self.status = []
        self._masks = {f.name: f.mask for f in abi.FOLLOW_FLAGS}

    def flag(self, cond, name: str) -> None:
        self.status.append(ca.if_else(cond, self._masks[name], 0))

    def follows(self, i: int, mode=None):
        """1 where the mode (default: this tick's) makes axis i follow the handle."""
        mode = self.mode if mode is None else mode
        fol = ca.DM(0)
        for m, mask in enumerate(FOLLOWS):
            if mask[i]:
                fol = ca.logic_or(fol, mode == m)
        return fol


def _handle(c: _Tick):
    """The handle's angles h (held where its estimate is unusable or its forward near
    vertical), their rates, and which joystick entries are finite."""
    st, u = c.st, c.u
    r0_ok = _unit_finite(u["r0"])
    h_raw, c2 = euler_of(_frd(ca.if_else(r0_ok, u["r0"], ca.DM([1, 0, 0, 0])), c.M))
    held = ca.logic_or(ca.logic_not(r0_ok), c2 < HEADING_MIN ** 2)
    h = ca.vertcat(ca.if_else(held, st["h_prev"][0], h_raw[0]),
                   ca.if_else(r0_ok, h_raw[1], st["h_prev"][1]),
                   ca.if_else(held, st["h_prev"][2], h_raw[2]))
    c.flag(ca.logic_and(r0_ok, c2 < HEADING_MIN ** 2), "GIMBAL_FOLLOW_HEADING_HELD")
    dh = ca.if_else(st["h_ok"] > 0, wrap(h - st["h_prev"]) / c.Ts, ca.DM.zeros(3))
    joy_ok = _finite(u["joystick"])
    c.flag(ca.logic_or(ca.logic_not(r0_ok), ca.logic_not(ca.logic_and(
        ca.logic_and(joy_ok[0], joy_ok[1]), joy_ok[2]))), "GIMBAL_FOLLOW_BAD_INPUT")
    # the recenter's heading: the handle's through a first-order lag, and its rate
    k_h = c.Ts / (HEADING_TAU + c.Ts)
    step_h = ca.if_else(st["h_ok"] > 0, k_h * wrap(h[0] - st["h_lp"]), 0)
    hf = dict(h=ca.if_else(st["h_ok"] > 0, wrap(st["h_lp"] + step_h), h[0]), dh=step_h / c.Ts)
    return h, dh, joy_ok, hf


def _external(c: _Tick) -> dict:
    """The external target after this tick's frame (if EXT_NEW and valid): NaN q = rate only;
    a finite q must be a unit one, the rates finite or NaN, and the frame carry something."""
    st, bit = c.st, c.bit
    q_e = c.u["ext_q"]
    q_nan = ca.logic_or(ca.logic_or(_nan(q_e[0]), _nan(q_e[1])),
                        ca.logic_or(_nan(q_e[2]), _nan(q_e[3])))
    q_good = _unit_finite(q_e)
    # MAVLink's rates are x roll, y pitch, z yaw: here yaw, pitch, roll
    w_e = ca.vertcat(c.u["ext_rate"][2], c.u["ext_rate"][1], c.u["ext_rate"][0])
    w_has = [ca.logic_not(_nan(w_e[i])) for i in range(3)]
    w_bad = ca.DM(0)
    w_top = abi.FOLLOW_RANGES["rate_max"][1]           # rad/s: beyond, no gimbal's rate
    for i in range(3):
        w_ok = ca.logic_and(w_e[i] >= -w_top, w_e[i] <= w_top)
        w_bad = ca.logic_or(w_bad, ca.logic_and(w_has[i], ca.logic_not(w_ok)))
    a_ext, _ = euler_of(kin.quat_rotmat(ca.if_else(q_good, q_e, ca.DM([1, 0, 0, 0]))))
    rel = ca.vertcat(bit["GIMBAL_FOLLOW_EXT_YAW_VEHICLE"], bit["GIMBAL_FOLLOW_EXT_PITCH_VEHICLE"],
                     bit["GIMBAL_FOLLOW_EXT_ROLL_VEHICLE"])
    new = bit["GIMBAL_FOLLOW_EXT_NEW"]
    any_rate = ca.logic_or(ca.logic_or(w_has[0], w_has[1]), w_has[2])
    frame_ok = ca.logic_and(ca.logic_not(w_bad), ca.if_else(q_nan, any_rate, q_good))
    accept = ca.logic_and(new > 0, frame_ok)
    c.flag(ca.logic_and(new > 0, ca.logic_not(frame_ok)), "GIMBAL_FOLLOW_EXT_REJECTED")
    has_a = ca.logic_not(q_nan)
    dt_f = (st["ext_clock"] + 1) * c.Ts               # s since the last frame, at this one
    rate, tgt, kind = [], [], []
    for i in range(3):
        # the rate: given, or the angle's change since the last frame (same kind, recent)
        est = wrap(a_ext[i] - st["ext_prev"][i]) / dt_f
        can_est = ca.logic_and(ca.logic_and(has_a, st["ext_kind"][i] == 2),
                               ca.logic_and(dt_f <= EXT_DT_MAX, st["ext_rel"][i] == rel[i]))
        r_i = ca.if_else(w_has[i], w_e[i], ca.if_else(can_est, est, 0))
        rate.append(ca.if_else(accept, r_i, st["tgt_rate"][i]))
        tgt.append(ca.if_else(accept, ca.if_else(has_a, a_ext[i], 0), st["tgt"][i]))
        kind.append(ca.if_else(accept, ca.if_else(has_a, 2, ca.if_else(w_has[i], 1, 0)),
                               st["ext_kind"][i]))
    clock = ca.if_else(accept, 0, st["ext_clock"] + 1)
    return dict(tgt=ca.vertcat(*tgt), tgt_rate=ca.vertcat(*rate), ext_kind=ca.vertcat(*kind),
                ext_rel=ca.if_else(accept, rel, st["ext_rel"]),
                ext_prev=ca.if_else(ca.logic_and(accept, has_a), a_ext, st["ext_prev"]),
                clock=clock, age=clock * c.Ts, accept=accept,
                fresh=ca.logic_and(st["ext_have"] + accept > 0, clock * c.Ts < c.fp["timeout"]),
                ext_have=ca.if_else(accept, 1, st["ext_have"]))


def _recenter_target(c: _Tick, heading, stored):
    """(heading, 0, 0) or the stored pose, its pitch within pitch_limits."""
    fp = c.fp
    pitch = ca.fmin(ca.fmax(ca.if_else(stored, fp["stored_pose"][1], 0), fp["pitch_limits"][0]),
                    fp["pitch_limits"][1])
    return ca.vertcat(heading + ca.if_else(stored, fp["stored_pose"][0], 0), pitch,
                      ca.if_else(stored, fp["stored_pose"][2], 0))


def _phase(c: _Tick, hf: dict, ext: dict):
    """This tick's phase (PHASES), and whether the operator's mode changed."""
    st, bit = c.st, c.bit
    phase = st["phase"]
    changed = c.mode != st["mode"]
    rc, rcs = bit["GIMBAL_FOLLOW_RECENTER"], bit["GIMBAL_FOLLOW_RECENTER_STORED"]
    op_cmd = ca.logic_or(changed, ca.logic_or(rc > 0, rcs > 0))
    ext_now = ca.logic_or(ext["accept"], ca.logic_and(phase == 3, ext["fresh"]))
    lost = ca.logic_and(phase == 3, ca.logic_not(ext["fresh"]))
    # the recenter is done where last tick's state reached its target
    err = wrap(_recenter_target(c, hf["h"], phase == 2) - st["s"])
    done = ca.DM(1)
    for i in range(3):
        moving = hf["dh"] if i == 0 else 0           # the yaw target turns with the handle
        done = ca.logic_and(done, ca.logic_and(
            ca.fabs(err[i]) < RECENTER_DONE, ca.fabs(st["ds"][i] - moving) < RECENTER_DONE_RATE))
    # at the timeout a mode chosen meanwhile takes over (it was kept: mode_n), else HOLD
    ph = ca.if_else(ext_now, 3, ca.if_else(lost, ca.if_else(changed, 0, 4), ca.if_else(
        rcs > 0, 2, ca.if_else(rc > 0, 1, ca.if_else(
            ca.logic_and(phase == 4, ca.logic_not(op_cmd)), 4, ca.if_else(
                ca.logic_or(changed, ca.logic_and(ca.logic_or(phase == 1, phase == 2), done)),
                0, phase))))))
    c.flag(ca.logic_or(ph == 1, ph == 2), "GIMBAL_FOLLOW_RECENTERING")
    c.flag(ph == 3, "GIMBAL_FOLLOW_EXTERNAL")
    c.flag(ph == 4, "GIMBAL_FOLLOW_HOLD")
    return ph, changed


def _joystick(c: _Tick, i: int, ok):
    """Axis i's joystick rate: deadband, expo, the full stick's rate."""
    fp = c.fp
    j = ca.fmin(ca.fmax(ca.if_else(ok, c.u["joystick"][i], 0), -1), 1)
    jd, xj = fp["joy_deadband"][i], fp["joy_expo"][i]
    uj = _sgn(j) * ca.fmax(ca.fabs(j) - jd, 0) / (1 - jd)
    return fp["joy_rate"][i] * ((1 - xj) * uj + xj * uj ** 3)


def _follow_rate(c: _Tick, i: int, e):
    """Axis i's follow rate of the error e: deadband, expo, braking."""
    fp = c.fp
    a, r = fp["accel_max"][i], fp["rate_max"][i]
    e_d = _sgn(e) * ca.fmax(ca.fabs(e) - fp["deadband"][i], 0)
    uf = ca.fmin(ca.fabs(e_d) / (r * fp["follow_tau"][i]), 1)
    x = fp["expo"][i]
    return _sgn(e_d) * ca.fmin(r * ((1 - x) * uf + x * uf ** 3), ca.sqrt(2 * a * ca.fabs(e_d)))


def _commanded(c: _Tick, h, dh, hf: dict, joy_ok, ext: dict, ph):
    """Per axis the commanded rate of this tick's phase, and the joystick's part on a
    following axis (it moves the offset too)."""
    s, o, fp = c.st["s"], c.st["offset"], c.fp
    rc_target = _recenter_target(c, hf["h"], ph == 2)
    ext_t = ca.fmin(ext["age"], EXT_DT_MAX)
    cmd, joy, fol_rate = [], [], []      # fol_rate: the follow's, where it follows
    for i in range(3):
        fol = c.follows(i)
        jr = _joystick(c, i, joy_ok[i])
        # the follow's rate through a first-order lag of follow_tau * FOLLOW_SMOOTH: the follow
        # then is critically damped and rolls off twice as fast above its corner, so that a
        # shaking handle's motion through the deadband (a square wave of it) reaches the camera
        # smoothed; the steady lag stays rate tau + deadband. The lag starts from the set-point's
        # rate (fol_rate tracks ds while the axis does not follow): no dip when it resumes.
        raw = _follow_rate(c, i, wrap(h[i] + o[i] - s[i]))
        k_f = c.Ts / (FOLLOW_SMOOTH * fp["follow_tau"][i] + c.Ts)
        fr = c.st["fol_rate"][i] + k_f * (raw - c.st["fol_rate"][i])
        fol_rate.append(fr)
        op = ca.if_else(fol, fr, 0) + jr
        rc_rate = (hf["dh"] if i == 0 else 0) + _brake(wrap(rc_target[i] - s[i]), RECENTER_TAU,
                                                    RECENTER_BRAKE * fp["accel_max"][i])
        # external: the target carried on at its rate, relative to the handle where asked
        rel = ext["ext_rel"][i] > 0
        target = ca.if_else(rel, h[i], 0) + ext["tgt"][i] + ext["tgt_rate"][i] * ext_t
        ff = ca.if_else(rel, dh[i], 0) + ca.if_else(ext["age"] <= EXT_DT_MAX,
                                                     ext["tgt_rate"][i], 0)
        kind = ext["ext_kind"][i]
        # a rate-only axis runs at its rate until the timeout
        ex_rate = ca.if_else(kind == 2, ff + _brake(wrap(target - s[i]), fp["ext_tau"],
                                                    fp["accel_max"][i]),
                             ca.if_else(kind == 1, ca.if_else(rel, dh[i], 0)
                                        + ext["tgt_rate"][i], 0))
        cmd.append(ca.if_else(ph == 0, op, ca.if_else(ca.logic_or(ph == 1, ph == 2), rc_rate,
                                                      ca.if_else(ph == 3, ex_rate, 0))))
        joy.append(ca.if_else(ca.logic_and(ph == 0, fol), jr, 0))
    return ca.vertcat(*cmd), joy, ca.vertcat(*fol_rate)


def _integrate(c: _Tick, cmd):
    """The rate limits, the pitch's braking before its limits, the acceleration limits, the
    trapezoid: (s', ds')."""
    s, ds, fp, Ts = c.st["s"], c.st["ds"], c.fp, c.Ts
    a_max, r_max = fp["accel_max"], fp["rate_max"]
    lo, hi = fp["pitch_limits"][0], fp["pitch_limits"][1]
    # the rate from which half of accel_max stops within the room left, in discrete time (half:
    # the frame-3 scaling below may take up to half of a tick's change); from outside the range
    # (a start there, limits narrowed) the pitch is brought in, not clamped
    a_b = 0.5 * a_max[1]
    room = lambda x: a_b * Ts * (ca.sqrt(0.25 + 2 * ca.fmax(x, 0) / (a_b * Ts * Ts)) - 0.5)  # noqa: E731
    inside = ca.logic_and(s[1] >= lo, s[1] <= hi)
    ub = ca.if_else(s[1] <= hi, room(hi - s[1]), _brake(hi - s[1], RECENTER_TAU, a_b))
    lb = ca.if_else(s[1] >= lo, -room(s[1] - lo), _brake(lo - s[1], RECENTER_TAU, a_b))
    c1 = ca.fmin(ca.fmax(cmd[1], lb), ub)
    c.flag(ca.logic_or(c1 != cmd[1], ca.logic_or(s[1] >= hi, s[1] <= lo)),
           "GIMBAL_FOLLOW_PITCH_LIMIT")
    cmd = ca.fmin(ca.fmax(ca.vertcat(cmd[0], c1, cmd[2]), -r_max), r_max)
    step = a_max * Ts
    dds = ca.fmin(ca.fmax(cmd - ds, -step), step)
    # ... and the camera's rate (frame 3, the Euler rates mixed) changes by at most the largest
    # accel_max Ts per component: the whole change scaled down, its direction kept
    # (less what the angles' own change does to that mix at the present rates, so that the
    # whole change stays within it where it can)
    dw = _euler_rates(s, dds)
    mix = _euler_rates(s + ds * Ts, ds) - _euler_rates(s, ds)
    lim = ca.mmax(step)
    lim = ca.fmax(lim - ca.fmax(ca.fmax(ca.fabs(mix[0]), ca.fabs(mix[1])), ca.fabs(mix[2])),
                  0.1 * lim)
    m = ca.fmax(ca.fmax(ca.fabs(dw[0]), ca.fabs(dw[1])), ca.fabs(dw[2]))
    ds_n = ds + dds * (lim / ca.fmax(m, lim))
    s_n = s + 0.5 * Ts * (ds + ds_n)
    pitch = ca.if_else(inside, ca.fmin(ca.fmax(s_n[1], lo), hi), s_n[1])
    ds_n = ca.vertcat(ds_n[0], ca.if_else(pitch != s_n[1], 0, ds_n[1]), ds_n[2])
    return ca.vertcat(wrap(s_n[0]), pitch, wrap(s_n[2])), ds_n


def _step(c: _Tick) -> ca.Function:
    """follow_step (module docstring)."""
    h, dh, joy_ok, hf = _handle(c)
    ext = _external(c)
    ph, changed = _phase(c, hf, ext)
    cmd, joy, fol_rate = _commanded(c, h, dh, hf, joy_ok, ext, ph)
    s_n, ds_n = _integrate(c, cmd)
    fol_rate = ca.vertcat(*[ca.if_else(ca.logic_and(ph == 0, c.follows(i)), fol_rate[i], ds_n[i])
                            for i in range(3)])
    # the follow offsets: captured wherever the axis does not follow, or the joystick moves it
    # (and until the set-point has stopped after the stick: no creep back), so that the follow
    # starts from where the camera is; the pitch's kept within pitch_limits (no wind-up)
    o_n, joy_on = [], []
    a_ts = c.fp["accel_max"] * c.Ts
    for i in range(3):
        stick = ca.logic_or(joy[i] != 0, ca.logic_and(c.st["joy_on"][i] > 0,
                                                      ca.fabs(ds_n[i]) > a_ts[i]))
        joy_on.append(ca.if_else(stick, 1, 0))
        kept = ca.logic_or(ca.logic_not(changed), c.follows(i, c.st["mode"]))
        following = ca.logic_and(ca.logic_and(ph == 0, c.follows(i)),
                                 ca.logic_and(kept, ca.logic_not(stick)))
        o_n.append(ca.if_else(following, c.st["offset"][i], wrap(s_n[i] - h[i])))
    lo, hi = c.fp["pitch_limits"][0], c.fp["pitch_limits"][1]
    o_n[1] = ca.fmin(ca.fmax(o_n[1], lo - h[1]), hi - h[1])
    r3d, w3d = setpoint_of(s_n, ds_n, c.M)
    new = dict(s=s_n, ds=ds_n, offset=ca.vertcat(*o_n), fol_rate=fol_rate, h_prev=h,
               h_ok=ca.DM(1), h_lp=hf["h"],
               joy_on=ca.vertcat(*joy_on),
               tgt=ext["tgt"], tgt_rate=ext["tgt_rate"], ext_prev=ext["ext_prev"],
               ext_kind=ext["ext_kind"], ext_rel=ext["ext_rel"],
               ext_clock=ca.fmin(ext["clock"], c.clock_max), ext_have=ext["ext_have"],
               # an operator's mode change waits while the external target has control
               phase=ph, mode=ca.if_else(ph == 3, c.st["mode"], c.mode), pose=ca.vertcat(wrap(s_n[0] - hf["h"]), s_n[1], s_n[2]))
    st_n = ca.vertcat(*[new[f.name] for f in abi.FOLLOW_STATE.real_fields()])
    return ca.Function("follow_step", [c.st_v, c.u_v, c.cmd_v, c.fp_v],
                       [st_n, r3d, w3d, sum(c.status[1:], c.status[0])],
                       ["state", "u", "cmd", "fp"], ["state_next", "r3d", "omega3d", "status"])


def _init(M) -> ca.Function:
    """follow_init: at the camera's attitude (or level at the handle's heading), at rest."""
    r3_in, r0_in = ca.SX.sym("r3", 4), ca.SX.sym("r0", 4)
    h, _ = euler_of(_frd(ca.if_else(_unit_finite(r0_in), r0_in, ca.DM([1, 0, 0, 0])), M))
    r3_ok = _unit_finite(r3_in)
    cam, _ = euler_of(_frd(ca.if_else(r3_ok, r3_in, ca.DM([1, 0, 0, 0])), M))
    s0 = ca.if_else(r3_ok, cam, ca.vertcat(h[0], 0, 0))
    z = ca.DM.zeros(3)
    init = dict(s=s0, ds=z, offset=wrap(s0 - h), fol_rate=z, h_prev=h, h_ok=ca.DM(0), h_lp=h[0],
                joy_on=z, tgt=z,
                tgt_rate=z,
                ext_prev=z, ext_kind=z, ext_rel=z, ext_clock=ca.DM(0), ext_have=ca.DM(0),
                phase=ca.DM(0), mode=ca.DM(0), pose=ca.vertcat(wrap(s0[0] - h[0]), s0[1], s0[2]))
    return ca.Function("follow_init", [r3_in, r0_in],
                       [ca.vertcat(*[init[f.name] for f in abi.FOLLOW_STATE.real_fields()])],
                       ["r3", "r0"], ["state"])


def _report(M) -> ca.Function:
    """follow_report: the camera's FRD frame in the vehicle frame (W turned by the handle's
    heading: yaw relative to the handle, pitch and roll to the horizon), the handle's heading
    delta_yaw (so that q_W = q_z(delta_yaw) q, MAVLink's q_earth = q_delta_yaw * q_vehicle) and
    the camera's body rates in its FRD axes (x roll right, y pitch up, z yaw right). ok = 0 when
    r0 or r3 is no unit quaternion or omega3 not finite: identity, zeros."""
    r0, r3, w3 = ca.SX.sym("r0", 4), ca.SX.sym("r3", 4), ca.SX.sym("omega3", 3)
    w_ok = ca.logic_and(ca.logic_and(_finite(w3[0]), _finite(w3[1])), _finite(w3[2]))
    ok = ca.logic_and(ca.logic_and(_unit_finite(r0), _unit_finite(r3)), w_ok)
    one = ca.DM([1, 0, 0, 0])
    h, _ = euler_of(_frd(ca.if_else(ok, r0, one), M))
    q_m = ca.DM(kin.rotmat_to_quat(M))
    # FRD in W: conj(q_T) r3 q_M, q_T the half turn about x (setpoint_of's inverse)
    q_w = kin.quat_mul(kin.quat_mul(ca.DM([0.0, -1.0, 0.0, 0.0]), ca.if_else(ok, r3, one)), q_m)
    q_v = kin.quat_mul(kin.quat_axis(-h[0], 2), q_w)
    q_v = ca.if_else(q_v[0] < 0, -q_v, q_v)                # w >= 0: one of the two
    rate = ca.DM(M).T @ ca.if_else(ok, w3, ca.DM.zeros(3))
    return ca.Function("follow_report", [r0, r3, w3],
                       [ca.if_else(ok, q_v, one), rate, ca.if_else(ok, h[0], 0), ok],
                       ["r0", "r3", "omega3"], ["q", "rate", "delta_yaw", "ok"])


def _check_function(fp_v, fp) -> ca.Function:
    """1 when a field of gimbal_follow_params is outside its range (abi.FOLLOW_PARAMS' check
    rules, in rad; NaN fails every comparison)."""
    bad = ca.DM(0)
    for f in abi.FOLLOW_PARAMS.real_fields():
        lo, hi = abi.FOLLOW_RANGES[f.name]
        v = fp[f.name]
        for k in range(f.length):
            bad = ca.logic_or(bad, ca.logic_not(ca.logic_and(v[k] >= lo, v[k] <= hi)))
    pl = fp["pitch_limits"]
    bad = ca.logic_or(bad, ca.logic_not(pl[0] < pl[1]))
    return ca.Function("follow_check", [fp_v], [bad], ["fp"], ["bad"])


class FollowReference:
    """The generator on numbers, as gimbal_follow_init / gimbal_follow_step run it: the
    command word decoded, the parameters checked, the state checked (CORRUPT: re-initialised
    at the input's camera attitude)."""

    def __init__(self, params: Params, fp=None):
        self.fn = follow_functions(params)
        self.Ts = params.controller.Ts
        self.fp = follow_vector(params) if fp is None else np.asarray(fp, float)
        self.state = None

    def init(self, r3, r0) -> None:
        self.state = np.array(self.fn["follow_init"](r3, r0)).ravel()

    def _cmd(self, mode: int, command: int):
        bits = [1.0 if command & f.mask else 0.0 for f in abi.FOLLOW_COMMANDS]
        return np.array([float(mode)] + bits)

    def sane(self) -> bool:
        return self.state is not None and follow_state_sane(self.state, self.Ts)

    def step(self, u: dict, mode: int, command: int = 0):
        """(r3d, omega3d, status) of one tick; ``u`` the real fields of gimbal_follow_input."""
        flags = 0
        if bool(np.asarray(self.fn["follow_check"](self.fp)).ravel()[0]):
            # the state's set-point at rest, or (a corrupted state) the camera's attitude
            if self.sane():
                r3d, w3d = (np.array(v).ravel() for v in self.fn["follow_hold"](self.state))
            else:
                r3 = np.asarray(u["r3"], float)
                n2 = float(r3 @ r3)
                ok = (1 - abi.UNIT_TOL) ** 2 < n2 < (1 + abi.UNIT_TOL) ** 2
                r3d, w3d = (r3 if ok else np.array([1.0, 0, 0, 0])), np.zeros(3)
            return r3d, w3d, abi.flag("GIMBAL_FOLLOW_BAD_PARAMS")
        if not self.sane():
            self.init(u["r3"], u["r0"])
            flags |= abi.flag("GIMBAL_FOLLOW_CORRUPT")
        if mode not in range(len(MODES)):
            mode, flags = 0, flags | abi.flag("GIMBAL_FOLLOW_MODE_INVALID")
        x, r3d, w3d, status = self.fn["follow_step"](self.state, abi.FOLLOW_INPUT.pack(u),
                                                     self._cmd(mode, command), self.fp)
        self.state = np.array(x).ravel()
        return np.array(r3d).ravel(), np.array(w3d).ravel(), int(float(status)) | flags


def integer_fields(Ts: float) -> dict:
    """gimbal_follow_state's integer fields and the largest value each may hold."""
    return {"h_ok": 1, "joy_on": 1, "ext_kind": 2, "ext_rel": 1, "ext_clock": ext_clock_max(Ts),
            "ext_have": 1, "phase": len(PHASES) - 1, "mode": len(MODES) - 1}


def follow_state_sane(x, Ts: float) -> bool:
    """What gimbal_follow_step checks first: every entry within +-abi.STATE_BOUND (finite), the
    integer fields (integer_fields) integers from 0 to their largest value."""
    x = np.asarray(x, float)
    if not np.all(np.abs(x) <= abi.STATE_BOUND):
        return False
    d = abi.FOLLOW_STATE.split(x)
    return all(v == int(v) and 0 <= v <= top for n, top in integer_fields(Ts).items()
               for v in d[n])
