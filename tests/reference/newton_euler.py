"""Independent numerical reference for the gimbal dynamics (recursive Newton-Euler).

Shares no code with ``gimbalgen``; only reads the parameter TOML file.  stdlib + numpy only.

Conventions
-----------
* Quaternions ``[w, x, y, z]``, Hamilton product.  ``quat_to_rot(r)`` returns
  ``R = I + 2 w [v]x + 2 [v]x^2`` (r = [w, v]), so that ``v_parent = R v_child``.
* Frames: inertial I, base 0 (prescribed), bodies 1, 2, 3; camera is rigid with frame 3.
  All frames share the origin O at the intersection of the joint axes; O is at ``p(t)`` (inertial).
  ``R_I^0 = R(r0)``, ``R_0^1 = Ry(q1)``, ``R_1^2 = Rz(q2)``, ``R_2^3 = Rx(q3)`` (right-handed
  elementary rotations).  Joint axes: y of frame 0/1, z of frame 1/2, x of frame 2/3.
* Base angular velocity in frame-0 coordinates: ``dr0 = 0.5 r0 (x) [0, omega0]``.
* Gravity ``g_I = [0, 0, -g]``; potential energy of a COM is ``m g z`` (inertial z).
* ``tau_a`` (returned by :func:`inverse_dynamics_rne`) is the torque the motor n applies to body n
  (reaction on body n-1) about joint axis n, positive along the positive joint axis
  (positive tau accelerates q_n positively), plus friction
  ``tau_f,n = v_n dq_n + c_n tanh(alpha_n dq_n)`` (the motor overcomes friction).
* Parameter dict (see :func:`make_params`): ``gravity`` (float), ``mass`` (4,), ``com`` (4, 3),
  ``inertia`` (4, 3, 3) about the COM in body axes, ``frame`` (4,) = [1, 2, 3, 3] (frame each body
  is fixed to), ``viscous``/``coulomb``/``tanh_shape`` (3,).  Body order: p1, p2, p3, camera.
"""
from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

BODY_NAMES = ("p1", "p2", "p3", "camera")
BODY_FRAMES = (1, 2, 3, 3)
DEFAULT_TOML = Path(__file__).resolve().parents[2] / "gimbalgen" / "data" / "koenigseder2017.toml"

# --------------------------------------------------------------------------- parameters


def make_params(mass, com, inertia, gravity=9.81, viscous=(0.0, 0.0, 0.0),
                coulomb=(0.0, 0.0, 0.0), tanh_shape=(1.0, 1.0, 1.0)):
    """Build the parameter dict from arrays (body order p1, p2, p3, camera).

    mass (4,) kg; com (4, 3) m in the coordinates of frames 1, 2, 3, 3; inertia (4, 3, 3) kg m^2
    about each COM in those frame axes; friction arrays (3,) per joint.
    """
    p = {
        "gravity": float(gravity),
        "mass": np.asarray(mass, dtype=float).reshape(4),
        "com": np.asarray(com, dtype=float).reshape(4, 3),
        "inertia": np.asarray(inertia, dtype=float).reshape(4, 3, 3),
        "frame": np.array(BODY_FRAMES, dtype=int),
        "viscous": np.asarray(viscous, dtype=float).reshape(3),
        "coulomb": np.asarray(coulomb, dtype=float).reshape(3),
        "tanh_shape": np.asarray(tanh_shape, dtype=float).reshape(3),
    }
    return p


def load_reference_params(path=DEFAULT_TOML, **overrides):
    """Read the TOML parameter file with tomllib into the dict of :func:`make_params`.

    Keyword ``overrides`` replace entries of the result (e.g. ``gravity=0.0``, ``mass=...``).
    """
    with open(path, "rb") as fh:
        d = tomllib.load(fh)
    blocks = [d["bodies"]["p1"], d["bodies"]["p2"], d["bodies"]["p3"], d["camera"]]
    fr = d["friction"]
    p = make_params(
        mass=[b["mass"] for b in blocks],
        com=[b["com"] for b in blocks],
        inertia=[b["inertia"] for b in blocks],
        gravity=d["gravity"],
        viscous=fr["viscous"], coulomb=fr["coulomb"], tanh_shape=fr["tanh_shape"],
    )
    for k, v in overrides.items():
        if k not in p:
            raise KeyError(f"unknown parameter {k!r}")
        p[k] = float(v) if k == "gravity" else np.asarray(v, dtype=float).reshape(np.shape(p[k]))
    return p


# --------------------------------------------------------------------------- kinematics helpers


def skew(v):
    """[v]x with skew(a) @ b == cross(a, b)."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def quat_mul(a, b):
    """Hamilton product a (x) b, quaternions [w, x, y, z]."""
    aw, av = a[0], np.asarray(a[1:])
    bw, bv = b[0], np.asarray(b[1:])
    return np.concatenate(([aw * bw - av @ bv], aw * bv + bw * av + np.cross(av, bv)))


def quat_conj(a):
    return np.array([a[0], -a[1], -a[2], -a[3]], dtype=float)


def quat_to_rot(r):
    """R = I + 2 w [v]x + 2 [v]x^2 for r = [w, v]; v_parent = R v_child (r unit)."""
    r = np.asarray(r, dtype=float)
    S = skew(r[1:])
    return np.eye(3) + 2.0 * r[0] * S + 2.0 * S @ S


def quat_to_rot_dot(r, dr):
    """Time derivative of quat_to_rot(r(t)) given dr = dr/dt (product rule, no omega)."""
    r = np.asarray(r, dtype=float)
    dr = np.asarray(dr, dtype=float)
    S, dS = skew(r[1:]), skew(dr[1:])
    return 2.0 * dr[0] * S + 2.0 * r[0] * dS + 2.0 * (dS @ S + S @ dS)


def Rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def Ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def Rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


_EX, _EY, _EZ = np.eye(3)
JOINT_AXES = (_EY, _EZ, _EX)          # joint n axis, identical in frame n-1 and frame n coords
_ELEM = (Ry, Rz, Rx)


def joint_rotations(q):
    """[R_0^1, R_1^2, R_2^3] = [Ry(q1), Rz(q2), Rx(q3)]."""
    return [_ELEM[i](q[i]) for i in range(3)]


def friction_torque(params, dq):
    """tau_f,n = v_n dq_n + c_n tanh(alpha_n dq_n) (paper eq. 17)."""
    dq = np.asarray(dq, dtype=float)
    return params["viscous"] * dq + params["coulomb"] * np.tanh(params["tanh_shape"] * dq)


def base_kinematics(r0, dr0, ddr0):
    """(omega0, domega0) of frame 0 in frame-0 coordinates from the quaternion and derivatives.

    [0, omega0] = 2 conj(r0) (x) dr0 ;  [*, domega0] = 2 (conj(dr0) (x) dr0 + conj(r0) (x) ddr0).
    """
    r0, dr0, ddr0 = (np.asarray(x, dtype=float) for x in (r0, dr0, ddr0))
    w = 2.0 * quat_mul(quat_conj(r0), dr0)[1:]
    dw = 2.0 * (quat_mul(quat_conj(dr0), dr0) + quat_mul(quat_conj(r0), ddr0))[1:]
    return w, dw


# --------------------------------------------------------------------------- Newton-Euler


def _rne_core(params, q, dq, ddq, w0, dw0, a0, full=False):
    """RNE with base kinematics given in frame-0 coordinates.

    w0, dw0: angular velocity / acceleration of frame 0; a0: acceleration of O minus g_I, i.e.
    ``R_I^0^T (ddp - g_I)`` (gravity as fictitious upward acceleration).  Returns joint torques
    (moments about O projected on the joint axes), no friction.
    """
    q, dq, ddq = (np.asarray(x, dtype=float).reshape(3) for x in (q, dq, ddq))
    Rj = joint_rotations(q)
    # outward recursion: quantities of body n in frame-n coordinates
    w, dw, a = [np.asarray(w0, float)], [np.asarray(dw0, float)], [np.asarray(a0, float)]
    for n in range(3):
        e, RT = JOINT_AXES[n], Rj[n].T
        wn = RT @ w[n] + dq[n] * e
        dwn = RT @ dw[n] + ddq[n] * e + np.cross(RT @ w[n], dq[n] * e)
        an = RT @ a[n]                       # common origin O: no lever arm between frames
        w.append(wn), dw.append(dwn), a.append(an)
    # body wrenches (inertial force and moment about O needed), summed per frame
    f_body = [np.zeros(3) for _ in range(4)]
    n_body = [np.zeros(3) for _ in range(4)]
    for b in range(4):
        k = params["frame"][b]
        m, c, I = params["mass"][b], params["com"][b], params["inertia"][b]
        ac = a[k] + np.cross(dw[k], c) + np.cross(w[k], np.cross(w[k], c))
        F = m * ac
        N = I @ dw[k] + np.cross(w[k], I @ w[k])
        f_body[k] += F
        n_body[k] += N + np.cross(c, F)
    # inward recursion: wrench transmitted through joint n (from body n-1 onto body n), frame n
    f = [None] * 4
    nm = [None] * 4
    tau = np.zeros(3)
    f_next, n_next = np.zeros(3), np.zeros(3)
    for k in (3, 2, 1):
        R_next = Rj[k] if k < 3 else np.eye(3)    # R_k^{k+1}
        f[k] = f_body[k] + R_next @ f_next
        nm[k] = n_body[k] + R_next @ n_next        # moments about the common origin O
        tau[k - 1] = JOINT_AXES[k - 1] @ nm[k]
        f_next, n_next = f[k], nm[k]
    if full:
        return tau, {"omega": w, "domega": dw, "acc_O": a, "force": f, "moment": nm}
    return tau


def inverse_dynamics_rne(params, q, dq, ddq, r0, dr0, ddr0, dp, ddp, friction=True):
    """Motor torques tau_a (3,) by recursive Newton-Euler, moving base, gravity, friction.

    q, dq, ddq: joint positions/rates/accelerations.  r0, dr0, ddr0: base attitude quaternion
    (R_I^0 = R(r0)) and its 1st/2nd time derivatives.  dp, ddp: velocity/acceleration of O in
    inertial coordinates (dp does not enter the dynamics, since all frames share O; accepted for
    interface completeness).  friction=True adds tau_f = v dq + c tanh(alpha dq).
    """
    w0, dw0 = base_kinematics(r0, dr0, ddr0)
    R_I0 = quat_to_rot(r0)
    g_I = np.array([0.0, 0.0, -params["gravity"]])
    a0 = R_I0.T @ (np.asarray(ddp, dtype=float) - g_I)
    tau = _rne_core(params, q, dq, ddq, w0, dw0, a0)
    if friction:
        tau = tau + friction_torque(params, dq)
    return tau


def mass_matrix_rne(params, q):
    """3x3 joint-space mass matrix: columns = RNE with ddq = e_k, dq = 0, no gravity,
    fixed base, no friction."""
    z = np.zeros(3)
    return np.column_stack([_rne_core(params, q, z, e, z, z, z) for e in np.eye(3)])


# --------------------------------------------------------------------------- energies


def body_poses(params, q, dq, R_I0=np.eye(3), dR_I0=np.zeros((3, 3))):
    """For each body: (R_I^k, dR_I^k/dt) of its frame, from the rotation chain and its
    analytic derivative (dRx(a)/da = Rx(a) [e_x]x etc.)."""
    q, dq = np.asarray(q, float), np.asarray(dq, float)
    Rj = joint_rotations(q)
    dRj = [Rj[n] @ skew(JOINT_AXES[n]) * dq[n] for n in range(3)]
    R, dR = [R_I0], [dR_I0]
    for n in range(3):
        R.append(R[n] @ Rj[n])
        dR.append(dR[n] @ Rj[n] + R[n] @ dRj[n])
    return R, dR


def energies(params, q, dq, R_I0=np.eye(3), dR_I0=np.zeros((3, 3)), p=np.zeros(3), dp=np.zeros(3)):
    """(kinetic, potential) energy computed directly from body velocities.

    Per body: x = p + R c, v = dp + dR c; T = 1/2 m |v|^2 + 1/2 tr(dR J dR^T) with the second
    moment J = tr(I)/2 * 1 - I (equal to 1/2 w^T I w); V = m g x_z.
    R_I0/dR_I0: base attitude matrix and its time derivative; p/dp: position/velocity of O.
    """
    R, dR = body_poses(params, q, dq, R_I0, dR_I0)
    p, dp = np.asarray(p, float), np.asarray(dp, float)
    T = V = 0.0
    for b in range(4):
        k = params["frame"][b]
        m, c, I = params["mass"][b], params["com"][b], params["inertia"][b]
        J = 0.5 * np.trace(I) * np.eye(3) - I
        x = p + R[k] @ c
        v = dp + dR[k] @ c
        T += 0.5 * m * (v @ v) + 0.5 * np.trace(dR[k] @ J @ dR[k].T)
        V += m * params["gravity"] * x[2]
    return T, V


def total_energy(params, q, dq, r0=(1.0, 0.0, 0.0, 0.0)):
    """Kinetic + potential energy for a FIXED base with attitude r0 and O at the inertial origin."""
    T, V = energies(params, q, dq, R_I0=quat_to_rot(r0))
    return T + V
