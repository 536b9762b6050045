"""Euler-Lagrange model of the gimbal on a forced moving base (paper, eqs. 11-17), derived in CasADi.

Pinocchio-style split: the derivation is a chain of module-level functions, each an algorithm on
plain inputs (:func:`_symbols` -> :func:`_body_chain` -> :func:`_energies` ->
:func:`_lagrangian_terms` -> :func:`_dynamics`, beside them :func:`_error_maps` and
:func:`_rnea_hold`); :class:`GimbalModel` holds their results (``expr``) and the CasADi Functions
declared in :data:`FUNCTIONS`. The Functions evaluate on numbers (the Python reference) and are
the very graphs the code generator prints. There is no second, hand-kept copy of any formula.

Base motion is described by body-frame velocities. The paper writes E and Gamma against the time
derivatives of q_I = [r_I^0, p_I^{I0}] (7 coordinates, one of them redundant); we use the base's
quasi-velocities v_b = [omega_0^{I0} (frame 0), dp_I^{I0} (inertial)] instead, so that

    tau_a = D(q) ddq + C(q, dq) dq + E(q, r_I^0) dv_b + Gamma(q, dq, r_I^0, v_b) v_b + g(q, r_I^0) + tau_f(dq)   (16)

with E = [E_r(q) | E_t(q, r_I^0)]: E_r multiplies domega_0^{I0}, E_t multiplies ddp_I^{I0} (eq. 20).
Any gimbal (:class:`kinematics.Chain`: joint axes and the offsets between them, from the
parameter file's [kinematics]); the paper's has all frame origins at the joint-axes intersection.
The kinetic energy (11) is written with body-frame velocities (each frame's origin velocity
carried along the chain) and |R x| = |x|, so D depends on q alone (no leftover |r_I^0| factor) --
exactly, not just on the unit sphere.

Runtime parameters: the camera (mass, COG, inertia) and the friction coefficients stay symbolic
inputs of the "_rt" Functions, so generated firmware can be re-tuned without regenerating; p1-p3,
the axes and the offsets are folded into constants. The plain Functions (``D``, ``Et``, ...) substitute the loaded values.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from . import kinematics as kin
from .params import Params

__all__ = ["GimbalModel", "FUNCTIONS", "camera_vector", "friction_vector", "N_CAMERA",
           "N_FRICTION", "inertia_from_vector", "inertia_to_vector", "solve_spd3",
           "camera_parameters", "camera_from_parameters", "CAMERA_PARAMETERS"]

N_CAMERA = 10     # mass, com[3], inertia[6] (xx yy zz xy xz yz)
# the camera's ten inertial parameters pi, in the order of Pinocchio's dynamic parameters: mass
# [kg], first moments m c [kg m] and inertia about frame 3's origin [kg m^2], frame-3 axes
CAMERA_PARAMETERS = ("m", "mcx", "mcy", "mcz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")
N_FRICTION = 9    # viscous[3], coulomb[3], tanh_shape[3]


def inertia_to_vector(J) -> np.ndarray:
    J = np.asarray(J, float)
    return np.array([J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2]])


def inertia_from_vector(v):
    return ca.vertcat(ca.horzcat(v[0], v[3], v[4]),
                      ca.horzcat(v[3], v[1], v[5]),
                      ca.horzcat(v[4], v[5], v[2]))


def camera_vector(params: Params) -> np.ndarray:
    c = params.camera
    return np.concatenate([[c.mass], c.com, inertia_to_vector(c.inertia)])


def _steiner(m, c):
    """m (|c|^2 1 - c c^T): the inertia of a point mass m at c about the origin."""
    return m * (ca.dot(c, c) * ca.DM.eye(3) - c @ c.T)


def camera_parameters(params: Params) -> np.ndarray:
    """pi (CAMERA_PARAMETERS) of the camera in ``params``: the joint torques are linear in it
    (:meth:`GimbalModel.camera_regressor`)."""
    c = params.camera
    com = ca.DM(c.com)
    I_O = ca.DM(c.inertia) + _steiner(c.mass, com)
    return np.concatenate([[c.mass], c.mass * np.asarray(c.com, float),
                           np.array(I_O)[[0, 0, 1, 0, 1, 2], [0, 1, 1, 2, 2, 2]]])


def camera_from_parameters(pi):
    """The camera vector (:func:`camera_vector`: mass, COG, inertia about the COG) of pi; pi[0]
    (the mass) must not be 0. A CasADi expression of one, or numbers (then a numpy array)."""
    numeric = not isinstance(pi, (ca.SX, ca.MX))
    if numeric:
        pi = ca.DM(np.asarray(pi, float).ravel())
    m, c = pi[0], pi[1:4] / pi[0]
    I_O = ca.vertcat(ca.horzcat(pi[4], pi[5], pi[7]), ca.horzcat(pi[5], pi[6], pi[8]),
                     ca.horzcat(pi[7], pi[8], pi[9]))
    J = I_O - _steiner(m, c)
    cam = ca.vertcat(m, c, J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2])
    return np.array(cam).ravel() if numeric else cam


def friction_vector(params: Params) -> np.ndarray:
    f = params.friction
    return np.concatenate([f.viscous, f.coulomb, f.tanh_shape])


# The Functions of GimbalModel: name -> input names (keys of GimbalModel.sym). Each is built twice,
# "<name>_rt" with camera and friction as extra trailing inputs and "<name>" with them substituted.
# The output is the expr entry of the same name; ddq_hold, energy, inverse_dynamics_qb and
# forward_dynamics get theirs in GimbalModel.__init__.
FUNCTIONS = (
    ("D", ("q",)),
    ("C", ("q", "dq")),
    ("Er", ("q",)),
    ("Et", ("q", "r0")),
    ("E", ("q", "r0")),
    ("Gamma", ("q", "dq", "r0", "omega0", "dp")),
    ("g", ("q", "r0")),
    ("tau_f", ("dq",)),
    ("fc", ("q", "r0")),
    ("Jr", ("q", "r0")),
    ("A", ("q", "r0")),
    ("J3w", ("q",)),
    ("det_J3w", ("q",)),
    ("J3w_pinv", ("q",)),
    ("tau_rot", ("q", "dq", "omega0", "domega0")),
    ("ddq_hold", ("q", "dq", "omega0", "domega0")),
    ("energy", ("q", "dq", "r0", "omega0", "dp", "p")),
    ("inverse_dynamics_qb", ("q", "dq", "ddq", "r0", "omega0", "domega0", "dp", "ddp")),
    ("forward_dynamics", ("q", "dq", "tau", "r0", "omega0", "domega0", "dp", "ddp")),
)


class GimbalModel:
    """Symbolic model of one gimbal and its CasADi Functions (see module docstring).

    ``sym``: the free symbols, ``expr``: the derived expressions, ``functions``: the Functions
    by name, each also an attribute (``model.D``, ``model.D_rt``). Inputs, all column vectors:
    q, dq, ddq (3) joint angles [rad] and their rates; r0 (4) base attitude r_I^0 (w x y z);
    omega0, domega0 (3) base angular velocity omega_0^{I0} and its rate, frame 0; p, dp, ddp (3)
    base position p_I^{I0} and its derivatives, inertial; tau (3) joint torques tau_a.

    Numeric Functions (camera and friction from ``params``), output size after the signature:

    - ``D(q)`` 3x3: mass matrix, eq. (14a)
    - ``C(q, dq)`` 3x3: Coriolis matrix, Christoffel form
    - ``Er(q)`` 3x3: the part of E multiplying domega0, eq. (20)
    - ``Et(q, r0)`` 3x3: the part of E multiplying ddp, eq. (20)
    - ``E(q, r0)`` 3x6: [Er | Et], eq. (14b)
    - ``Gamma(q, dq, r0, omega0, dp)`` 3x6: base-velocity terms of eq. (16)
    - ``g(q, r0)`` 3: gravity torques dV/dq, eqs. (15, 16)
    - ``tau_f(dq)`` 3: joint friction, eq. (17)
    - ``fc(q, r0)`` 4: camera attitude r_I^3, eq. (18)
    - ``Jr(q, r0)`` 4x3: d fc / dq, eq. (24)
    - ``A(q, r0)`` 3x4: (J_r^T J_r)^-1 J_r^T, eq. (29), damped near gimbal lock
    - ``J3w(q)`` 3x3: omega_3^{03} = J3w dq
    - ``det_J3w(q)`` 1: det J3w, the triple product of the joint axes (cos q2 for the paper's
      gimbal): 1 for orthogonal axes, 0 in gimbal lock
    - ``J3w_pinv(q)`` 3x3: damped pseudo-inverse of J3w (Remark 1)
    - ``tau_rot(q, dq, omega0, domega0)`` 3: handle-rotation feedforward torques
    - ``ddq_hold(q, dq, omega0, domega0)`` 3: the joint acceleration holding the camera's rate
    - ``energy(q, dq, r0, omega0, dp, p)`` 1: T + V, eqs. (11, 15)
    - ``inverse_dynamics_qb(q, dq, ddq, r0, omega0, domega0, dp, ddp)`` 3: tau_a of eq. (16)
    - ``forward_dynamics(q, dq, tau, r0, omega0, domega0, dp, ddp)`` 3: ddq of eq. (16)

    The same with ``_rt`` appended take the camera vector (10, :func:`camera_vector`) and the
    friction vector (9, :func:`friction_vector`) as two extra trailing inputs.
    """

    def __init__(self, params: Params):
        self.params = params
        self.sym = s = _symbols()
        k = params.kinematics
        self.chain = kin.Chain(k.axes, k.origins)
        bc = _body_chain(params, s, self.chain)
        en = _energies(bc, s, params.gravity)
        lt = _lagrangian_terms(en, s)
        dyn = _dynamics(en, lt, s)
        em = _error_maps(s, self.chain)
        # Handle-rotation feedforward (our extension of eq. 21, docs/controller.md) by Newton-Euler
        # over the same bodies: the same torques as the Lagrangian terms (tests/test_controller.py
        # checks it) at far fewer operations, which the firmware's control tick needs.
        tau_rot, ddq_h = _rnea_hold(self.chain, bc, s["dq"], s["omega0"], s["domega0"],
                                    em["J3w_pinv"], em["J3w"])
        _check_depends(tau_rot, "tau_rot",
                       allowed=[s["q"], s["dq"], s["omega0"], s["domega0"], s["camera"]])

        self.expr = dict(T=en["T"], T0=en["T0"], T1=en["T1"], T2=en["T2"], V=en["V"],
                         D=lt["D"], C=lt["C"], E=lt["E"], Er=lt["Er"], Et=lt["Et"],
                         Gamma=lt["Gamma"], g=lt["g"], tau_f=lt["tau_f"], h=dyn["h"],
                         tau_id=dyn["tau_id"], ddq=dyn["ddq"], fc=em["fc"], Jr=em["Jr"], A=em["A"], J3w=em["J3w"],
                         det_J3w=em["det_J3w"], J3w_pinv=em["J3w_pinv"], h1=lt["h1"], h2=lt["h2"], ddq_h=ddq_h,
                         tau_rot=tau_rot)
        e = self.expr
        out = dict(e, ddq_hold=e["ddq_h"], energy=e["T"] + e["V"],
                   inverse_dynamics_qb=e["tau_id"], forward_dynamics=e["ddq"])
        self.functions = {}
        for name, inputs in FUNCTIONS:
            self._add_function(name, inputs, out[name])

    def _add_function(self, name, inputs, out):
        """Store ``<name>_rt`` (inputs, then camera and friction) and ``<name>``, the same with
        camera and friction from ``params`` (substituted by calling the _rt graph, so both print
        the same operations)."""
        ins = [self.sym[n] for n in inputs]
        names = list(inputs)
        rt = ca.Function(name + "_rt", ins + [self.sym["camera"], self.sym["friction"]], [out],
                         names + ["camera", "friction"], [name])
        cv, fv = camera_vector(self.params), friction_vector(self.params)
        self.functions[name + "_rt"] = rt
        self.functions[name] = ca.Function(name, ins, [rt(*ins, cv, fv)], names, [name])

    def __getattr__(self, name):
        # only called when normal lookup fails; "functions" may be unset (during __init__)
        fns = self.__dict__.get("functions", {})
        if name in fns:
            return fns[name]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def __dir__(self):
        return [*super().__dir__(), *self.__dict__.get("functions", {})]

    def regressor_functions(self) -> dict:
        """camera_regressor_qb and camera_rest_qb (built on first use): tau_a of eq. (16) is
        affine in the camera's parameters pi (its kinetic energy is 1/2 m |v|^2 + m c . (v x w)
        + 1/2 w^T I_O w, its potential m g z), tau_a = Y pi + tau_rest. Y is the Jacobian of the
        model's own tau_a with the camera written through pi, at any pi (here m = 1, c = 0,
        I_O = 1), and tau_rest (the links and the friction) what is left there."""
        if "camera_regressor_qb" not in self.functions:
            s = self.sym
            names = ("q", "dq", "ddq", "r0", "omega0", "domega0", "dp", "ddp")
            ins = [s[n] for n in names]
            pi = ca.SX.sym("pi", N_CAMERA)
            tau = self.inverse_dynamics_qb_rt(*ins, camera_from_parameters(pi), s["friction"])
            ref = ca.DM([1, 0, 0, 0, 1, 0, 1, 0, 0, 1])
            Y = ca.substitute(ca.jacobian(tau, pi), pi, ref)
            rest = ca.substitute(tau, pi, ref) - Y @ ref
            fv = friction_vector(self.params)
            for name, out in (("camera_regressor_qb", Y), ("camera_rest_qb", rest)):
                rt = ca.Function(name + "_rt", ins + [s["friction"]], [out],
                                 list(names) + ["friction"], [name])
                self.functions[name + "_rt"] = rt
                self.functions[name] = ca.Function(name, ins, [rt(*ins, fv)], list(names),
                                                   [name])
        return self.functions

    def camera_regressor(self, q, dq, ddq, r0, dr0, ddr0, dp, ddp) -> np.ndarray:
        """Y (3 x 10): tau_a = Y pi + tau_rest, pi the camera's parameters (CAMERA_PARAMETERS,
        :func:`camera_parameters`); arguments as :meth:`inverse_dynamics`."""
        f = self.regressor_functions()["camera_regressor_qb"]
        return kin.numeric(f(q, dq, ddq, r0, *_base_rates(r0, dr0, ddr0), dp, ddp))

    def camera_rest(self, q, dq, ddq, r0, dr0, ddr0, dp, ddp) -> np.ndarray:
        """tau_rest (3): the torques of the links and the friction, no camera; arguments as
        :meth:`inverse_dynamics`."""
        f = self.regressor_functions()["camera_rest_qb"]
        return kin.numeric(f(q, dq, ddq, r0, *_base_rates(r0, dr0, ddr0), dp, ddp))

    def inverse_dynamics(self, q, dq, ddq, r0, dr0, ddr0, dp, ddp) -> np.ndarray:
        """tau_a of eq. (16), every term, friction included, for a base motion given by the
        quaternion r_I^0 with its first and second time derivatives and the position derivatives
        dp, ddp of p_I^{I0} (inertial) [m/s, m/s^2]."""
        return kin.numeric(self.inverse_dynamics_qb(q, dq, ddq, r0, *_base_rates(r0, dr0, ddr0),
                                                    dp, ddp))


def _base_rates(r0, dr0, ddr0):
    """omega_0^{I0} and its rate (frame 0) from the quaternion and its derivatives."""
    return kin.omega_from_quat_rate(r0, dr0), kin.domega_from_quat_rate(r0, dr0, ddr0)


def _check_depends(expr, name, allowed):
    """Fail the derivation if ``expr`` uses a symbol outside ``allowed``: the dependencies the
    docstrings state (D on q and the camera alone, so free of r_I^0) are checked, not assumed."""
    names = {s.name() for a in allowed for s in ca.symvar(a)}
    bad = sorted({s.name() for s in ca.symvar(expr)} - names)
    if bad:
        raise AssertionError(f"{name} depends on {bad}")


def _symbols() -> dict:
    """The free symbols (the keys of ``GimbalModel.sym``): joint angles q with dq, ddq; base
    attitude r_I^0 (r0, eq. 10's quaternion) with omega_0^{I0}, domega_0^{I0} (frame 0); base
    position p_I^{I0} with dp, ddp (inertial); joint torques tau_a (tau, eq. 16); the runtime
    camera (N_CAMERA) and friction (N_FRICTION, eq. 17) vectors."""
    S = ca.SX.sym
    q, dq, ddq = S("q", 3), S("dq", 3), S("ddq", 3)
    r0, omega0, domega0 = S("r0", 4), S("omega0", 3), S("domega0", 3)
    p, dp, ddp = S("p", 3), S("dp", 3), S("ddp", 3)
    tau = S("tau", 3)
    cam, fric = S("camera", N_CAMERA), S("friction", N_FRICTION)
    return dict(q=q, dq=dq, ddq=ddq, r0=r0, omega0=omega0, domega0=domega0, p=p, dp=dp,
                ddp=ddp, tau=tau, camera=cam, friction=fric)


def _body_chain(params: Params, sym: dict, chain: kin.Chain) -> dict:
    """Body chain (eqs. 4, 8) of any gimbal: the base rotation R_I^0, the joint rotations
    R_{n-1}^n, the angular velocity w_n of frame n in frame-n axes, and the bodies on the links.

    Returns R_I0, rots = (R_0^1, R_1^2, R_2^3), omegas = (w_1, w_2, w_3), vos = the velocity of
    frame n's origin relative to frame 0's (base rotation included, dp not), frame-n axes, and
    origins = frame n's origin in frame 0 (both None where every origin so far is zero), and
    bodies: (mass, COG, inertia about the COG, R_0^n, w_n, vo_n, o_n) for p1, p2, p3
    (constants) and the camera (from the camera vector, on link 3). A body's w_n is the very
    object in omegas: that is how :func:`_rnea_hold` finds the link it rides on."""
    q, dq, omega0, cam = sym["q"], sym["dq"], sym["omega0"], sym["camera"]
    R_I0 = kin.quat_rotmat(sym["r0"])
    rots = tuple(chain.R(n, q[n]) for n in range(3))
    omegas, vos, w, vo = [], [], omega0, None
    for n in range(3):
        off = chain.origins[n]
        if any(off):                    # the origin moves with the previous frame's rotation
            v = ca.cross(w, ca.DM(off))
            vo = v if vo is None else vo + v
        vo = None if vo is None else rots[n].T @ vo
        w = rots[n].T @ w + chain.joint_axis(n, dq[n])
        omegas.append(w)
        vos.append(vo)
    frames = chain.origin_chain(q)
    R0n = [f[0] for f in frames]
    on = [f[1] for f in frames]
    links = [(params.p1.mass, ca.DM(params.p1.com), ca.DM(params.p1.inertia), 0),
             (params.p2.mass, ca.DM(params.p2.com), ca.DM(params.p2.inertia), 1),
             (params.p3.mass, ca.DM(params.p3.com), ca.DM(params.p3.inertia), 2),
             (cam[0], cam[1:4], inertia_from_vector(cam[4:10]), 2)]
    bodies = [(m, c, J, R0n[k], omegas[k], vos[k], on[k]) for m, c, J, k in links]
    return dict(R_I0=R_I0, rots=rots, omegas=tuple(omegas), vos=tuple(vos), origins=tuple(on),
                bodies=bodies)


def _energies(chain: dict, sym: dict, grav: float) -> dict:
    """Kinetic (11) and potential (15) energy of the bodies, v_C = dp + R_I^0 R_0^n u with
    u = vo_n + w_n x c_n, the COG's velocity relative to frame 0's origin in frame-n axes.

    T is split by degree in dq, T = T0 + T1 + T2 of eq. (13) (the D, E and F parts): T0
    quadratic in dq, T1 bilinear in dq and v_b, T2 free of dq. Returns T, T0, T1, T2, V."""
    dq, p, dp, R_I0 = sym["dq"], sym["p"], sym["dp"], chain["R_I0"]
    T0 = T1 = T2 = V = 0
    for m, c, J, R0n, w, vo, o in chain["bodies"]:
        u = ca.cross(w, c)                      # COG velocity relative to frame 0's origin
        if vo is not None:
            u = vo + u
        T = 0.5 * m * (ca.dot(dp, dp) + 2 * ca.dot(dp, R_I0 @ (R0n @ u)) + ca.dot(u, u)) \
            + 0.5 * ca.dot(w, J @ w)
        x = R0n @ c if o is None else o + R0n @ c
        V = V + m * grav * (p[2] + (R_I0 @ x)[2])
        Tq0 = ca.substitute(T, dq, ca.DM.zeros(3))
        T2 = T2 + Tq0
        Tlin = ca.jtimes(T, dq, dq)             # = 2 T0 + T1  (Euler, homogeneous in dq)
        T1 = T1 + (2 * (T - Tq0) - Tlin)
        T0 = T0 + (Tlin - (T - Tq0))
    return dict(T=T0 + T1 + T2, T0=T0, T1=T1, T2=T2, V=V)


def _lagrangian_terms(en: dict, sym: dict) -> dict:
    """The terms of eq. (16) from the energies: D and E by eqs. (14a, 14b), E = [E_r | E_t]
    (eq. 20), C in Christoffel form, Gamma, g, and the friction tau_f of eq. (17).

    Also h1, h2: what is left of d/dt(dT/ddq) - dT/dq once D ddq, C dq and E dv_b are out, which
    Gamma v_b reproduces (h1 bilinear in dq and v_b, h2 quadratic in v_b)."""
    q, dq, r0, omega0, fric = sym["q"], sym["dq"], sym["r0"], sym["omega0"], sym["friction"]
    vb = ca.vertcat(omega0, sym["dp"])
    # Eq. (14a, 14b): D = d2T/ddq2, E = d2T/(ddq dv_b).
    dTdqd = ca.gradient(en["T"], dq)
    D = ca.jacobian(dTdqd, dq)
    E = ca.jacobian(dTdqd, vb)
    D = 0.5 * (D + D.T)
    _check_depends(D, "D", allowed=[q, sym["camera"]])
    C = _christoffel(D, q, dq)
    dr0 = kin.quat_rate(r0, omega0)
    Evb = E @ vb
    h1 = ca.jtimes(Evb, q, dq) - ca.gradient(en["T1"], q)
    h2 = ca.jtimes(Evb, r0, dr0) - ca.gradient(en["T2"], q)
    Gamma = ca.jacobian(h1, vb) + 0.5 * ca.jacobian(h2, vb)  # Euler: Gamma v_b = h1 + h2
    g = ca.gradient(en["V"], q)
    v, cc, a = fric[0:3], fric[3:6], fric[6:9]
    tau_f = v * dq + cc * ca.tanh(a * dq)                      # eq. (17)
    return dict(D=D, C=C, E=E, Er=E[:, :3], Et=E[:, 3:], Gamma=Gamma, g=g, tau_f=tau_f,
                h1=h1, h2=h2)


def _christoffel(D, q, dq):
    """C(q, dq) of eq. (16) from the Christoffel symbols of D, the form in which dD/dt - 2C is
    skew-symmetric."""
    dD = [ca.jacobian(D[:, k], q) for k in range(3)]   # dD[k][i, j] = d D[i,k] / d q_j
    C = ca.SX.zeros(3, 3)
    for k in range(3):
        for j in range(3):
            C[k, j] = sum(0.5 * (dD[j][k, i] + dD[i][k, j] - dD[j][i, k]) * dq[i]
                          for i in range(3))
    return C


def _dynamics(en: dict, lt: dict, sym: dict) -> dict:
    """Eq. (16) both ways: tau_id, the joint torques tau_a (every term, friction included), and
    ddq, the forward dynamics D^-1 (tau_a - h).

    h = C dq + E dv_b + Gamma v_b + g + tau_f, everything but D ddq, is the Euler-Lagrange
    operator at ddq = 0, d/dt(dT/ddq) - dT/dq + dV/dq + tau_f, its time derivative taken along
    (q, r_I^0, omega0, dp) by one forward-mode product (jtimes). That sum equals the split
    terms' (tests/test_model.py) at a fraction of their operations: the Christoffel symbols and
    Gamma are never formed, and the simulation evaluates it 20 times a tick."""
    q, dq, r0, omega0 = sym["q"], sym["dq"], sym["r0"], sym["omega0"]
    dTdqd = ca.gradient(en["T"], dq)
    z = ca.vertcat(q, r0, omega0, sym["dp"])
    dz = ca.vertcat(dq, kin.quat_rate(r0, omega0), sym["domega0"], sym["ddp"])
    h = ca.jtimes(dTdqd, z, dz) - ca.gradient(en["T"], q) + ca.gradient(en["V"], q) \
        + lt["tau_f"]
    D = lt["D"]
    return dict(h=h, tau_id=D @ sym["ddq"] + h, ddq=solve_spd3(D, sym["tau"] - h))


def _error_maps(sym: dict, chain: kin.Chain) -> dict:
    """The camera attitude and its maps to the joints: fc = r_I^3 (eq. 18), Jr = d fc/dq
    (eq. 24), J3w with omega_3^{03} = J3w dq (eq. 9 at omega_0 = 0), det J3w (the conditioning
    measure of :meth:`kinematics.Chain.det_J3w`), the damped pseudo-inverse J3w_pinv
    (Remark 1), and A of eq. (29)."""
    q, dq, r0 = sym["q"], sym["dq"], sym["r0"]
    f_c = chain.fc(q, r0)
    Jr = ca.jacobian(f_c, q)
    J3w = ca.jacobian(chain.omega3_I3(q, dq, ca.DM.zeros(3)), dq)
    det = chain.det_J3w(q[1])
    # Eq. (29), A = (J_r^T J_r)^-1 J_r^T, in closed form: column i of J_r is 1/2 r_I^3 (x) [0, a_i]
    # with a_i the joint axes in frame 3 (the columns of J3w), so for a unit r_I^3
    # A v = 2 J3w^-1 vec(r_I^3* (x) v). Same map, fewer operations, and no products of r_I^0
    # inside a 3x3 inverse, which keeps its float error down.
    v4 = ca.SX.sym("v", 4)
    Lc = ca.jacobian(kin.quat_mul(kin.quat_conj(f_c), v4)[1:], v4)
    J3w_pinv = _damped_pinv(J3w, det, 4 * MU2_MAX)
    A = 2 * J3w_pinv @ Lc
    return dict(fc=f_c, Jr=Jr, J3w=J3w, det_J3w=det, J3w_pinv=J3w_pinv, A=A)


def _axis_component(axis, v):
    """axis . v, as the plain entry for a coordinate axis."""
    name = kin.axis_name(axis)
    if name is None:
        return ca.dot(ca.DM(axis), v)
    x = v["xyz".index(name[-1])]
    return -x if name[0] == "-" else x


def _link_inertias(bodies, omegas):
    """Per link: mass, first moment h = sum m c and inertia about the frame's origin
    (sum J + m (|c|^2 1 - c c^T)) of the bodies riding on it."""
    out = [[0, 0, 0] for _ in range(3)]
    for m, c, J, _, w, _, _ in bodies:
        k = [o is w for o in omegas].index(True)         # the link this body rides on
        out[k][0] = out[k][0] + m
        out[k][1] = out[k][1] + m * c
        out[k][2] = out[k][2] + J + m * (ca.dot(c, c) * ca.DM.eye(3) - c @ c.T)
    return out


def _rnea_hold(chain: kin.Chain, bc: dict, dq, omega0, domega0, J3w_pinv, J3w):
    """Newton-Euler on the chain p1, p2, p3 (+ camera) with frame 0's origin unaccelerated and no
    gravity: the joint torques that the rotational inertial terms of eq. (16) take at
    ddq_h = -J3w^+ (d omega_3/dt at ddq = 0), the joint acceleration holding the camera's rate.

    Each link's moment about its frame's origin, in its own axes, is I dw + w x I w + h x a
    (I, h: its inertia and first moment about that origin, a: the origin's acceleration), its
    force m a + dw x h + w x (w x h); the backward pass adds the next link's moment and the
    moment of its force about the joint's offset. With all origins at O (the paper's gimbal)
    no origin accelerates here and the forces drop out: each link turns about a fixed point.
    Returns (tau_rot, ddq_h)."""
    rots, omegas = bc["rots"], bc["omegas"]
    # angular accelerations outwards at ddq = 0; ddq enters linearly: S_k ddq
    dw0, dw = [], domega0
    for k in range(3):
        dw = rots[k].T @ dw + ca.cross(omegas[k], chain.joint_axis(k, dq[k]))
        dw0.append(dw)
    ddq_h = -J3w_pinv @ dw0[2]
    dws = [dw0[0] + chain.joint_axis(0, ddq_h[0]),
           dw0[1] + rots[1].T @ chain.joint_axis(0, ddq_h[0]) + chain.joint_axis(1, ddq_h[1]),
           dw0[2] + J3w @ ddq_h]
    links = _link_inertias(bc["bodies"], omegas)
    # the origins' accelerations (None: zero), frame-k axes
    acc, a = [], None
    for k in range(3):
        off = chain.origins[k]
        if any(off):
            w_prev, dw_prev = (omega0, domega0) if k == 0 else (omegas[k - 1], dws[k - 1])
            o = ca.DM(off)
            t = ca.cross(dw_prev, o) + ca.cross(w_prev, ca.cross(w_prev, o))
            a = t if a is None else a + t
        a = None if a is None else rots[k].T @ a
        acc.append(a)
    tau, n, f = [None] * 3, 0, None
    for k in (2, 1, 0):                      # moments of everything beyond joint k, frame k
        m, h, I = links[k]
        w, dwk = omegas[k], dws[k]
        fk = None if chain.concurrent else (ca.cross(dwk, h) + ca.cross(w, ca.cross(w, h))
                                            + (m * acc[k] if acc[k] is not None else 0))
        nk = I @ dwk + ca.cross(w, I @ w)
        if acc[k] is not None:
            nk = nk + ca.cross(h, acc[k])
        if k < 2:
            nk = nk + rots[k + 1] @ n
            if f is not None:
                Rf = rots[k + 1] @ f
                if any(chain.origins[k + 1]):
                    nk = nk + ca.cross(ca.DM(chain.origins[k + 1]), Rf)
                fk = fk + Rf
        n, f = nk, fk
        tau[k] = _axis_component(chain.axes[k], n)
    return ca.vertcat(*tau), ddq_h


def solve_spd3(D, b):
    """x = D^-1 b for a symmetric 3x3 D through its adjugate (short, branch-free for codegen)."""
    a, bb, c = D[0, 0], D[1, 1], D[2, 2]
    d, e, f = D[0, 1], D[0, 2], D[1, 2]
    A00, A11, A22 = bb * c - f * f, a * c - e * e, a * bb - d * d
    A01, A02, A12 = e * f - d * c, d * f - e * bb, d * e - a * f
    det = a * A00 + d * A01 + e * A02
    adj = ca.vertcat(ca.horzcat(A00, A01, A02), ca.horzcat(A01, A11, A12),
                     ca.horzcat(A02, A12, A22))
    return (adj @ b) / det


# Damped least squares near gimbal lock (Remark 1): below |det J3w| = cos(80 deg) (|cos q2| for the
# paper's gimbal, within 10 deg of the lock) a damping mu^2 that grows smoothly to MU2_MAX keeps A
# bounded; elsewhere A is exactly eq. (29).
SINGULAR_COS2 = float(np.cos(np.deg2rad(80.0)) ** 2)
MU2_MAX = 0.01


def _damped_pinv(J, det, mu2_max=MU2_MAX):
    """(J^T J + mu^2 I)^-1 J^T for a joint-axes Jacobian J with det(J^T J) = det^2."""
    JtJ = J.T @ J
    # det(J3w^T J3w) = det(J3w)^2, from the triple product of the axes (a function of q2 alone:
    # cos^2 q2 for the paper's gimbal), so the damping is cheap.
    c2 = det ** 2
    s = ca.fmax(0, 1 - c2 / SINGULAR_COS2)
    mu2 = mu2_max * s * s
    return solve_spd3(JtJ + mu2 * ca.DM.eye(3), J.T)
