"""The reference attitude controller (paper, eqs. 19-29) as one CasADi expression graph.

Conventions:
* Accelerometer sign. An IMU measures the specific force a~ = R_I^0^T (ddp - g_I), with
  g_I = [0, 0, -g] (at rest and level it reads +g upwards). Hence the paper's eq. (20)
  ddp ~ R a~ - g_I reads, with this sign convention, ddp ~ R a~ + g_I, and
  tau_ff = E_t (R a~ + g_I) + g + tau_f                                              (21)
  A base at rest in any attitude therefore gives tau_ff = g(q, r_I^0) + tau_f exactly.
* Quaternion sign. r and -r are the same attitude; the controller uses the sign of r_{I,d}^3 that
  makes |e_r| smallest (dot(r_I^3, r_{I,d}^3) >= 0), so the torque does not jump when the
  set-point generator hands over the other representative.
* e_r = r_I^3 - r_{I,d}^3 (eq. 25), de_r from eq. (10) with the measured omega_3^{I3} and the
  desired omega_{3,d}^{I3} (both frame 3); e_q = A e_r, de_q = A de_r (eq. 29);
  tau_fb = D(q) (-Lambda1 de_q - Lambda0 e_q) (eq. 22). Output saturated to +-tau_max.

``controller_terms`` carries weights (w_ff, w_fb, w_conv, lambda1_conv) that select the
comparison laws of section 4 for the simulation: feedback only (w_ff = 0) and the conventional rate
feedback tau_fb = lambda1_conv J_{3,w}^{0C3}^+ (omega_{3,d} - omega_3), read as eq. (1),
K_v J^-1 Delta omega. ``controller_function`` is the proposed law alone (weights substituted, no
trace of the others): what gets printed as C.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from . import abi
from . import kinematics as kin
from .model import SINGULAR_COS2, GimbalModel, inertia_to_vector
from .params import Gains, Params

__all__ = ["CTRL_INPUTS", "PROPOSED", "controller_terms", "controller_function",
           "runtime_vector", "N_RUNTIME"]

# the inputs of gimbal_ctrl_step, in the order of gimbal_ctrl_input
CTRL_INPUTS = tuple(f.name for f in abi.CTRL_INPUT.real_fields())
# the controller's part of gimbal_params: the runtime vector ``rt`` of the graphs
N_RUNTIME = abi.PARAMS.n_reals("controller")
PUBLISHED_SLEW = 1e6   # rad/s: a slew rate whose clip never acts (eq. 22 as published)
PROPOSED = (1.0, 1.0, 0.0, 0.0)      # (w_ff, w_fb, w_conv, lambda1_conv) of eqs. (21)+(22)


def runtime_vector(params: Params, gains: Gains | None = None,
                   rotational_ff: float | None = None, slew_rate: float | None = None
                   ) -> np.ndarray:
    """The runtime parameter vector of the controller: camera, friction, Lambda0, Lambda1, tau_max,
    the weight of the handle-rotation feedforward and the slew rate (default: the parameter
    file's)."""
    g = gains or params.gains
    w = params.controller.rotational_feedforward if rotational_ff is None else rotational_ff
    slew = params.controller.slew_rate if slew_rate is None else slew_rate
    cam, fr = params.camera, params.friction
    return abi.PARAMS.pack(dict(
        camera_mass=cam.mass, camera_com=cam.com, camera_inertia=inertia_to_vector(cam.inertia),
        friction_viscous=fr.viscous, friction_coulomb=fr.coulomb, friction_shape=fr.tanh_shape,
        lambda0=g.Lambda0, lambda1=g.Lambda1, tau_max=params.tau_max, rot_ff=w,
        slew_rate=slew), "controller")


def controller_terms(model: GimbalModel, u: dict, rt, weights=None, rotational: bool = True
                     ) -> dict:
    """Every term of the control law as SX expressions of the inputs ``u`` (CTRL_INPUTS) and the
    runtime parameter vector ``rt``; ``weights`` = (w_ff, w_fb, w_conv, lambda1_conv), default
    PROPOSED.
    ``rotational=False`` leaves the handle-rotation feedforward out of the graph (what the law
    computes at rot_ff = 0, without the work)."""
    q, dq, r0, acc0 = u["q"], u["dq"], u["r0"], u["acc0"]
    omega3, r3d, omega3d = u["omega3"], u["r3d"], u["omega3d"]
    p = abi.PARAMS.split(rt, "controller")
    cam = ca.vertcat(p["camera_mass"], p["camera_com"], p["camera_inertia"])
    fric = ca.vertcat(p["friction_viscous"], p["friction_coulomb"], p["friction_shape"])
    lam0, lam1, tau_max, w_rot = p["lambda0"], p["lambda1"], p["tau_max"], p["rot_ff"]
    slew = p["slew_rate"]
    w_ff, w_fb, w_conv, lam1c = weights if weights is not None else PROPOSED
    g_I = ca.vertcat(0, 0, -model.params.gravity)

    # Feedforward, eq. (21) (sign convention in the module docstring). Since g = -E_t g_I and
    # E_t(q, r0) R(r0) = E_t(q, 1) for a unit r0, tau_e + tau_g = E_t(q, 1) a~: the torque the
    # controller applies needs no attitude estimate. tau_e and tau_g are kept for the plots.
    tau_e = model.Et_rt(q, r0, cam, fric) @ (kin.quat_rotmat(r0) @ acc0 + g_I)
    tau_g = model.g_rt(q, r0, cam, fric)
    tau_eg = model.Et_rt(q, ca.DM([1, 0, 0, 0]), cam, fric) @ acc0
    tau_fr = model.tau_f_rt(dq, cam, fric)
    # Handle-rotation feedforward (our extension, docs/controller.md; w_rot = 0 is eq. 21 as
    # published): the inertial torques of the handle's rotation at the joint acceleration that
    # holds the camera's rate, from the estimated base rate and angular acceleration.
    tau_rot = (model.tau_rot_rt(q, dq, u["omega0"], u["domega0"], cam, fric) if rotational
               else ca.SX.zeros(3))
    tau_ff = w_ff * (tau_eg + tau_fr + w_rot * tau_rot)

    # Feedback on the quaternion error, eqs. (22)-(29), evaluated as follows. With
    # delta = r_I^3* (x) r_{I,d}^3 and A = 2 J3w^+ vec(r_I^3* (x) .) (see GimbalModel):
    #   e_q  = A e_r  = -2 s J3w^+ vec(delta)                         (29a)
    #   de_q = A de_r = J3w^+ (|r_I^3|^2 omega_3 - s vec(delta (x) [0, omega_3d]))   (29b, 10)
    # where s = sign(delta_w) picks the representative of r_{I,d}^3 nearest r_I^3. Algebraically
    # identical to A (r_I^3 - s r_{I,d}^3), but the small error is formed in one product instead of
    # as a difference of two unit quaternions, and J_r is never built.
    # delta is associated as r_0^3(q)* (x) (r_I^0* (x) r_{I,d}^3): two roundings fewer on the long
    # factor than forming r_I^3 first, which halves its float error.
    r3 = model.fc_rt(q, r0, cam, fric)                              # eq. (18)
    delta = kin.quat_mul(kin.quat_conj(model.chain.r03(q)), kin.quat_mul(kin.quat_conj(r0), r3d))
    sgn = ca.if_else(delta[0] < 0, -1, 1)
    Jp = model.J3w_pinv_rt(q, cam, fric)
    e_q = -2 * sgn * (Jp @ delta[1:])
    de_q = Jp @ (ca.dot(r0, r0) * omega3 - sgn * kin.quat_mul(delta, kin.quat_vec(omega3d))[1:])
    e_r = r3 - sgn * r3d                                            # eq. (25), for the logs
    D = model.D_rt(q, cam, fric)
    # a large error (a re-acquisition after a lost estimate, a set-point step) is fed back as
    # at most what the damping balances at the slew rate, Lambda0 e_q clipped per joint to
    # slew Lambda1 (e_q to slew Lambda1 / Lambda0): the camera slews back at about that joint
    # rate instead of being thrown at full torque (eq. 22 unchanged below it)
    p_max = slew * lam1
    tau_fb_prop = D @ (-lam1 * de_q - ca.fmin(ca.fmax(lam0 * e_q, -p_max), p_max))
    # Conventional law of section 4 (eq. 1 form), only built when asked for.
    if not (isinstance(w_conv, float) and w_conv == 0.0):
        tau_fb_conv = lam1c * (Jp @ (omega3d - omega3))
    else:
        tau_fb_conv = ca.SX.zeros(3)
    tau_fb = w_fb * tau_fb_prop + w_conv * tau_fb_conv
    tau = ca.fmin(ca.fmax(tau_ff + tau_fb, -tau_max), tau_max)
    return dict(tau=tau, tau_ff=tau_ff, tau_fb=tau_fb, tau_e=w_ff * tau_e, tau_g=w_ff * tau_g,
                tau_fr=w_ff * tau_fr, tau_rot=w_ff * w_rot * tau_rot, e_r=e_r, e_q=e_q, de_q=de_q,
                r3=r3)


def controller_function(model: GimbalModel, rotational: bool = True) -> ca.Function:
    """gimbal_ctrl(q, dq, r0, acc0, omega3, r3d, omega3d, omega0, domega0, rt)
    -> (tau, tau_ff, tau_fb, singular): the proposed law (21)+(22) with rot_ff times the
    handle-rotation feedforward. With ``rotational=False``: the law at rot_ff = 0, whose graph
    has neither the rotational term nor its inputs omega0, domega0."""
    u = {f.name: ca.SX.sym(f.name, f.length) for f in abi.CTRL_INPUT.real_fields()}
    rt = ca.SX.sym("rt", N_RUNTIME)
    t = controller_terms(model, u, rt, PROPOSED, rotational)
    names = [n for n in CTRL_INPUTS if rotational or n not in ("omega0", "domega0")]
    # 1 where the damped pseudo-inverse is active (|det J3w| below cos 80 deg), for the status word
    singular = model.chain.det_J3w(u["q"][1]) ** 2 < SINGULAR_COS2
    return ca.Function("gimbal_ctrl", [u[n] for n in names] + [rt],
                       [t["tau"], t["tau_ff"], t["tau_fb"], singular], names + ["rt"],
                       ["tau", "tau_ff", "tau_fb", "singular"])
