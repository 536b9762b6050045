"""Independent numerical reference for the gimbal dynamics (recursive Newton-Euler).

Shares no code with ``gimbalgen``; only reads the parameter TOML file.  stdlib + numpy only.

Conventions
-----------
* Quaternions ``[w, x, y, z]``, Hamilton product.  ``quat_to_rot(r)`` returns
  ``R = I + 2 w [v]x + 2 [v]x^2`` (r = [w, v]), so that ``v_parent = R v_child``.
* Frames: inertial I, base 0 (the handle, prescribed), bodies 1, 2, 3; the camera is rigid with
  frame 3.  Frame 0 has its origin O_0 at ``p(t)`` (inertial coordinates) and attitude
  ``R_I^0 = R(r0)``.
* Joint n (n = 1, 2, 3; array index n-1): frame n is frame n-1 translated by ``d_n = origins[n-1]``
  (a constant vector in frame n-1 coordinates) and then turned by ``q_n`` about the unit vector
  ``e_n = axes[n-1]`` (right-handed):  ``O_n = O_{n-1} + R_I^{n-1} d_n`` and
  ``R_{n-1}^n = exp(q_n [e_n]x)`` (Rodrigues).  ``e_n`` has the same coordinates in frames n-1
  and n; the joint axis is the line through O_n along e_n.  The paper's gimbal (the default, and
  what a TOML file without a ``[kinematics]`` table means) is ``axes = y, z, x`` and zero origins,
  i.e. ``R_0^1 = Ry(q1)``, ``R_1^2 = Rz(q2)``, ``R_2^3 = Rx(q3)``, all origins at one point; an
  axis equal to +-(a coordinate axis) uses the elementary rotation, so that case gives bit for bit
  the numbers of the paper-only formulas.
* Body n (p1, p2, p3) has its centre of gravity ``com`` in frame-n coordinates measured from O_n
  and its inertia about that COG in frame-n axes; the camera likewise in frame 3.
* Base angular velocity in frame-0 coordinates: ``dr0 = 0.5 r0 (x) [0, omega0]``.
* Gravity ``g_I = [0, 0, -g]``; potential energy of a COM is ``m g z`` (inertial z).
* ``tau_a`` (returned by :func:`inverse_dynamics_rne`) is the torque the motor n applies to body n
  (reaction on body n-1) about joint axis n, positive along +e_n (positive tau accelerates q_n
  positively), plus friction ``tau_f,n = v_n dq_n + c_n tanh(alpha_n dq_n)`` (the motor overcomes
  friction).
* Parameter dict (see :func:`make_params`): ``gravity`` (float), ``mass`` (4,), ``com`` (4, 3),
  ``inertia`` (4, 3, 3) about the COM in body axes, ``frame`` (4,) = [1, 2, 3, 3] (frame each body
  is fixed to), ``viscous``/``coulomb``/``tanh_shape`` (3,), ``axes`` (3, 3) unit joint axes
  (row n-1 = e_n), ``origins`` (3, 3) (row n-1 = d_n, m).  Body order: p1, p2, p3, camera.
"""
from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

BODY_NAMES = ("p1", "p2", "p3", "camera")
BODY_FRAMES = (1, 2, 3, 3)
DEFAULT_TOML = Path(__file__).resolve().parents[2] / "gimbalgen" / "data" / "koenigseder2017.toml"

_EX, _EY, _EZ = np.eye(3)
JOINT_AXES = (_EY, _EZ, _EX)          # the paper's joint axes (e_1, e_2, e_3)
PAPER_AXES = np.array(JOINT_AXES)
PAPER_ORIGINS = np.zeros((3, 3))
_AXIS_NAMES = {"x": _EX, "y": _EY, "z": _EZ}

# --------------------------------------------------------------------------- parameters


def parse_axis(a):
    """A joint axis as a unit 3-vector: "x", "y", "z", "-x", "-y", "-z" (also "+x"), or a nonzero
    3-vector (normalised)."""
    if isinstance(a, str):
        s = a.strip().lower()
        sign = 1.0
        if s[:1] in "+-":
            sign, s = (-1.0 if s[0] == "-" else 1.0), s[1:].strip()
        if s not in _AXIS_NAMES:
            raise ValueError(f"unknown axis name {a!r}")
        return sign * _AXIS_NAMES[s]
    v = np.asarray(a, dtype=float).reshape(3)
    nrm = np.linalg.norm(v)
    if not np.isfinite(nrm) or nrm == 0.0:
        raise ValueError(f"joint axis {a!r} is not a nonzero finite vector")
    return v / nrm


def parse_axes(axes):
    """(3, 3) array of unit joint axes (row n-1 = e_n) from 3 names/vectors; None = paper's."""
    if axes is None:
        return PAPER_AXES.copy()
    if isinstance(axes, np.ndarray) and axes.dtype != object:
        axes = list(np.asarray(axes, dtype=float).reshape(3, 3))
    axes = list(axes)
    if len(axes) != 3:
        raise ValueError("need exactly 3 joint axes")
    return np.array([parse_axis(a) for a in axes])


def parse_origins(origins):
    """(3, 3) array of joint origins (row n-1 = d_n, frame n-1 coordinates); None = zeros."""
    if origins is None:
        return PAPER_ORIGINS.copy()
    o = np.asarray(origins, dtype=float)
    if o.shape != (3, 3) or not np.all(np.isfinite(o)):
        raise ValueError("origins must be 3 finite 3-vectors")
    return o.copy()


def make_params(mass, com, inertia, gravity=9.81, viscous=(0.0, 0.0, 0.0),
                coulomb=(0.0, 0.0, 0.0), tanh_shape=(1.0, 1.0, 1.0), axes=None, origins=None):
    """Build the parameter dict from arrays (body order p1, p2, p3, camera).

    mass (4,) kg; com (4, 3) m in the coordinates of frames 1, 2, 3, 3 from those frames' origins;
    inertia (4, 3, 3) kg m^2 about each COM in those frame axes; friction arrays (3,) per joint.
    axes: 3 joint axes (names "x", "-y", ... or vectors, normalised), default the paper's y, z, x;
    origins: (3, 3) d_n = origin of frame n in frame n-1 coordinates, default zeros.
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
        "axes": parse_axes(axes),
        "origins": parse_origins(origins),
    }
    return p


def load_reference_params(path=DEFAULT_TOML, **overrides):
    """Read the TOML parameter file with tomllib into the dict of :func:`make_params`.

    An optional ``[kinematics]`` table gives ``axes`` (names or vectors) and/or ``origins``;
    absent entries are the paper's (y, z, x; zero origins).  Keyword ``overrides`` replace entries
    of the result (e.g. ``gravity=0.0``, ``mass=...``, ``axes=["x", "y", "z"]``).
    """
    with open(path, "rb") as fh:
        d = tomllib.load(fh)
    blocks = [d["bodies"]["p1"], d["bodies"]["p2"], d["bodies"]["p3"], d["camera"]]
    fr = d["friction"]
    kin = d.get("kinematics", {})
    p = make_params(
        mass=[b["mass"] for b in blocks],
        com=[b["com"] for b in blocks],
        inertia=[b["inertia"] for b in blocks],
        gravity=d["gravity"],
        viscous=fr["viscous"], coulomb=fr["coulomb"], tanh_shape=fr["tanh_shape"],
        axes=kin.get("axes"), origins=kin.get("origins"),
    )
    for k, v in overrides.items():
        if k not in p:
            raise KeyError(f"unknown parameter {k!r}")
        if k == "gravity":
            p[k] = float(v)
        elif k == "axes":
            p[k] = parse_axes(v)
        elif k == "origins":
            p[k] = parse_origins(v)
        else:
            p[k] = np.asarray(v, dtype=float).reshape(np.shape(p[k]))
    return p


def _random_rotation(rng):
    qq = rng.normal(size=4)
    return quat_to_rot(qq / np.linalg.norm(qq))


def _random_unit(rng):
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def random_gimbal(rng, gravity=9.81, min_angle_deg=20.0, max_offset=0.10):
    """A random, physically valid gimbal: unit joint axes with consecutive axes at least
    ``min_angle_deg`` from parallel (either sense), origins with entries in [-max_offset,
    max_offset] m, random bodies (inertia = tr(J) 1 - J, J = R diag(j) R^T, j > 0; COM entries
    within 5 cm of the frame origin) and random friction.  ``rng``: numpy Generator."""
    cmax = np.cos(np.radians(min_angle_deg))
    axes = [_random_unit(rng)]
    while len(axes) < 3:
        e = _random_unit(rng)
        if abs(e @ axes[-1]) <= cmax:
            axes.append(e)
    origins = rng.uniform(-max_offset, max_offset, size=(3, 3))
    mass = rng.uniform(0.2, 3.0, size=4)
    com = rng.uniform(-0.05, 0.05, size=(4, 3))
    inertia = np.empty((4, 3, 3))
    for b in range(4):
        R = _random_rotation(rng)
        J = R @ np.diag(rng.uniform(1e-4, 1e-2, size=3)) @ R.T
        inertia[b] = np.trace(J) * np.eye(3) - J
    return make_params(mass, com, inertia, gravity=gravity,
                       viscous=rng.uniform(0.001, 0.01, 3), coulomb=rng.uniform(0.01, 0.03, 3),
                       tanh_shape=rng.uniform(10, 200, 3), axes=np.array(axes), origins=origins)


# --------------------------------------------------------------------------- kinematics helpers


def skew(v):
    """[v]x with skew(a) @ b == cross(a, b)."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def cross(a, b):
    """a x b of 3-vectors: the same arithmetic as np.cross (a1 b2 - a2 b1, ...), bit for bit,
    without its axis handling, which dominates the run time of the recursion."""
    a0, a1, a2 = a.tolist() if isinstance(a, np.ndarray) else map(float, a)
    b0, b1, b2 = b.tolist() if isinstance(b, np.ndarray) else map(float, b)
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def quat_mul(a, b):
    """Hamilton product a (x) b, quaternions [w, x, y, z]."""
    aw, av = a[0], np.asarray(a[1:])
    bw, bv = b[0], np.asarray(b[1:])
    return np.concatenate(([aw * bw - av @ bv], aw * bv + bw * av + cross(av, bv)))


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


_ELEM = (Rx, Ry, Rz)


def axis_rotation(e, a):
    """Rotation by angle a about the unit vector e (right-handed): exp(a [e]x).

    e = +-(coordinate axis) gives the elementary rotation Rx/Ry/Rz(+-a) exactly; otherwise
    Rodrigues' formula cos a 1 + sin a [e]x + (1 - cos a) e e^T."""
    ex, ey, ez = np.asarray(e, dtype=float).tolist()
    for i, (u, v, w) in enumerate(((ex, ey, ez), (ey, ez, ex), (ez, ex, ey))):
        if v == 0.0 and w == 0.0 and abs(u) == 1.0:
            return _ELEM[i](a if u > 0 else -a)
    c, s = np.cos(a), np.sin(a)
    t = 1.0 - c
    return np.array([[c + t * ex * ex, t * ex * ey - s * ez, t * ex * ez + s * ey],
                     [t * ey * ex + s * ez, c + t * ey * ey, t * ey * ez - s * ex],
                     [t * ez * ex - s * ey, t * ez * ey + s * ex, c + t * ez * ez]])


def _axes_of(axes):
    if axes is None:
        return PAPER_AXES
    if isinstance(axes, dict):
        return axes.get("axes", PAPER_AXES)
    return np.asarray(axes, dtype=float).reshape(3, 3)


def _origins_of(params):
    return params.get("origins", PAPER_ORIGINS)


def joint_rotations(q, axes=None):
    """[R_0^1, R_1^2, R_2^3], R_{n-1}^n = rotation by q_n about e_n.

    ``axes``: (3, 3) unit axes, or a params dict (its ``axes``), or None for the paper's gimbal
    ([Ry(q1), Rz(q2), Rx(q3)])."""
    ax = _axes_of(axes)
    return [axis_rotation(ax[i], q[i]) for i in range(3)]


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


def _outward(params, q, dq, ddq, w0, dw0, a0, Rj=None):
    """Outward recursion: per frame k = 0..3, in frame-k coordinates, the angular velocity and
    acceleration and the acceleration of the origin O_k minus g_I.  Also returns the joint
    rotations."""
    E, D = _axes_of(params), _origins_of(params)
    if Rj is None:
        Rj = joint_rotations(q, E)
    w, dw, a = [np.asarray(w0, float)], [np.asarray(dw0, float)], [np.asarray(a0, float)]
    for n in range(3):
        e, d, RT = E[n], D[n], Rj[n].T
        wp = RT @ w[n]                       # frame n-1's angular velocity, frame-n coordinates
        wn = wp + dq[n] * e
        dwn = RT @ dw[n] + ddq[n] * e + cross(wp, dq[n] * e)
        # O_{n+1} = O_n + R_I^n d: rigid-body transport of the acceleration within frame n
        an = RT @ (a[n] + cross(dw[n], d) + cross(w[n], cross(w[n], d)))
        w.append(wn), dw.append(dwn), a.append(an)
    return w, dw, a, Rj


def _rne_core(params, q, dq, ddq, w0, dw0, a0, full=False, Rj=None):
    """RNE with base kinematics given in frame-0 coordinates.

    w0, dw0: angular velocity / acceleration of frame 0; a0: acceleration of O_0 minus g_I, i.e.
    ``R_I^0^T (ddp - g_I)`` (gravity as fictitious upward acceleration).  Returns joint torques
    (moments about O_n projected on e_n), no friction.  Rj: the joint rotations at q, if known.
    """
    q, dq, ddq = (np.asarray(x, dtype=float).reshape(3) for x in (q, dq, ddq))
    E, D = _axes_of(params), _origins_of(params)
    w, dw, a, Rj = _outward(params, q, dq, ddq, w0, dw0, a0, Rj)
    # body wrenches (inertial force, and moment about the frame origin O_k), summed per frame
    f_body = [np.zeros(3) for _ in range(4)]
    n_body = [np.zeros(3) for _ in range(4)]
    for b, k in enumerate(params["frame"].tolist()):
        m, c, I = params["mass"][b], params["com"][b], params["inertia"][b]
        ac = a[k] + cross(dw[k], c) + cross(w[k], cross(w[k], c))
        F = m * ac
        N = I @ dw[k] + cross(w[k], I @ w[k])
        f_body[k] += F
        n_body[k] += N + cross(c, F)
    # inward recursion: wrench transmitted through joint k (from body k-1 onto bodies k..3),
    # frame-k coordinates, moment about O_k
    f = [None] * 4
    nm = [None] * 4
    tau = np.zeros(3)
    zero = np.zeros(3)
    f[3], nm[3] = f_body[3] + zero, n_body[3] + zero     # nothing beyond body 3
    tau[2] = E[2] @ nm[3]
    for k in (2, 1):
        R_next, d_next = Rj[k], D[k]           # R_k^{k+1}, O_{k+1} - O_k in frame k
        fk = R_next @ f[k + 1]
        f[k] = f_body[k] + fk
        nm[k] = n_body[k] + R_next @ nm[k + 1] + cross(d_next, fk)
        tau[k - 1] = E[k - 1] @ nm[k]
    if full:
        return tau, {"omega": w, "domega": dw, "acc_O": a, "force": f, "moment": nm}
    return tau


def _base_terms(params, r0, dr0, ddr0, ddp):
    w0, dw0 = base_kinematics(r0, dr0, ddr0)
    R_I0 = quat_to_rot(r0)
    g_I = np.array([0.0, 0.0, -params["gravity"]])
    a0 = R_I0.T @ (np.asarray(ddp, dtype=float) - g_I)
    return w0, dw0, a0


def inverse_dynamics_rne(params, q, dq, ddq, r0, dr0, ddr0, dp, ddp, friction=True):
    """Motor torques tau_a (3,) by recursive Newton-Euler, moving base, gravity, friction.

    q, dq, ddq: joint positions/rates/accelerations.  r0, dr0, ddr0: base attitude quaternion
    (R_I^0 = R(r0)) and its 1st/2nd time derivatives.  dp, ddp: velocity/acceleration of the base
    origin O_0 in inertial coordinates (dp does not enter the dynamics, which are invariant under
    a uniform velocity; accepted for interface completeness).  friction=True adds
    tau_f = v dq + c tanh(alpha dq).
    """
    w0, dw0, a0 = _base_terms(params, r0, dr0, ddr0, ddp)
    tau = _rne_core(params, q, dq, ddq, w0, dw0, a0)
    if friction:
        tau = tau + friction_torque(params, dq)
    return tau


def mass_matrix_rne(params, q):
    """3x3 joint-space mass matrix: columns = RNE with ddq = e_k, dq = 0, no gravity,
    fixed base, no friction."""
    z = np.zeros(3)
    Rj = joint_rotations(np.asarray(q, dtype=float).reshape(3), params)
    return np.column_stack([_rne_core(params, q, z, e, z, z, z, Rj=Rj) for e in np.eye(3)])


def forward_dynamics(params, q, dq, tau, r0=(1.0, 0.0, 0.0, 0.0), dr0=np.zeros(4),
                     ddr0=np.zeros(4), ddp=np.zeros(3), friction=True):
    """Joint accelerations ddq solving M(q) ddq = tau - h, h = RNE(q, dq, ddq = 0) (bias: Coriolis,
    centrifugal, gravity, base motion, and friction if ``friction``).  Defaults: fixed base."""
    h = inverse_dynamics_rne(params, q, dq, np.zeros(3), r0, dr0, ddr0, np.zeros(3), ddp,
                             friction=friction)
    return np.linalg.solve(mass_matrix_rne(params, q), np.asarray(tau, float) - h)


def imu_kinematics(params, q, dq, ddq, r0, dr0, ddr0, p, dp, ddp, imu3_position):
    """What an ideal IMU fixed in frame 3 measures, from the RNE outward recursion.

    Returns ``(omega3, f3)``: the angular velocity of frame 3 relative to the inertial frame, in
    frame-3 coordinates (omega_3^{I3}), and the specific force ``R_I^3^T (a - g_I)`` at the point
    fixed in frame 3 at ``imu3_position`` (frame-3 coordinates from O_3), a its inertial
    acceleration.  p, dp (position/velocity of O_0) do not enter; accepted for completeness.
    """
    w0, dw0, a0 = _base_terms(params, r0, dr0, ddr0, ddp)
    q, dq, ddq = (np.asarray(x, dtype=float).reshape(3) for x in (q, dq, ddq))
    w, dw, a, _ = _outward(params, q, dq, ddq, w0, dw0, a0)
    r = np.asarray(imu3_position, dtype=float).reshape(3)
    f3 = a[3] + cross(dw[3], r) + cross(w[3], cross(w[3], r))
    return w[3].copy(), f3


# --------------------------------------------------------------------------- poses and energies


def frame_poses(params, q, dq, R_I0=np.eye(3), dR_I0=np.zeros((3, 3)), p=np.zeros(3),
                dp=np.zeros(3)):
    """For frames k = 0..3: lists (R_I^k, dR_I^k/dt, O_k, dO_k/dt) from the rotation chain and its
    analytic derivative (d/dq exp(q [e]x) = exp(q [e]x) [e]x), O_{n} = O_{n-1} + R_I^{n-1} d_n.
    Positions/velocities inertial; R_I0, dR_I0, p, dp: base attitude, its derivative, O_0, dO_0."""
    q, dq = np.asarray(q, float), np.asarray(dq, float)
    E, D = _axes_of(params), _origins_of(params)
    Rj = joint_rotations(q, E)
    dRj = [Rj[n] @ skew(E[n]) * dq[n] for n in range(3)]
    R, dR = [np.asarray(R_I0, float)], [np.asarray(dR_I0, float)]
    o, do = [np.asarray(p, float)], [np.asarray(dp, float)]
    for n in range(3):
        o.append(o[n] + R[n] @ D[n])
        do.append(do[n] + dR[n] @ D[n])
        R.append(R[n] @ Rj[n])
        dR.append(dR[n] @ Rj[n] + R[n] @ dRj[n])
    return R, dR, o, do


def body_poses(params, q, dq, R_I0=np.eye(3), dR_I0=np.zeros((3, 3))):
    """For each frame k = 0..3: (R_I^k, dR_I^k/dt) lists (see :func:`frame_poses`)."""
    R, dR, _, _ = frame_poses(params, q, dq, R_I0, dR_I0)
    return R, dR


def point_position(params, q, r0, p, point, frame=3):
    """Inertial position of a point fixed in frame ``frame`` at ``point`` (frame coordinates from
    its origin), base attitude quaternion r0 and base origin p."""
    R, _, o, _ = frame_poses(params, q, np.zeros(3), quat_to_rot(r0), np.zeros((3, 3)), p)
    return o[frame] + R[frame] @ np.asarray(point, float)


def energies(params, q, dq, R_I0=np.eye(3), dR_I0=np.zeros((3, 3)), p=np.zeros(3), dp=np.zeros(3)):
    """(kinetic, potential) energy computed directly from body velocities.

    Per body (fixed to frame k): x = O_k + R c, v = dO_k + dR c; T = 1/2 m |v|^2 +
    1/2 tr(dR J dR^T) with the second moment J = tr(I)/2 * 1 - I (equal to 1/2 w^T I w);
    V = m g x_z.  R_I0/dR_I0: base attitude matrix and its time derivative; p/dp: position and
    velocity of the base origin O_0.
    """
    R, dR, o, do = frame_poses(params, q, dq, R_I0, dR_I0, p, dp)
    T = V = 0.0
    for b in range(4):
        k = params["frame"][b]
        m, c, I = params["mass"][b], params["com"][b], params["inertia"][b]
        J = 0.5 * np.trace(I) * np.eye(3) - I
        x = o[k] + R[k] @ c
        v = do[k] + dR[k] @ c
        T += 0.5 * m * (v @ v) + 0.5 * np.trace(dR[k] @ J @ dR[k].T)
        V += m * params["gravity"] * x[2]
    return T, V


def total_energy(params, q, dq, r0=(1.0, 0.0, 0.0, 0.0)):
    """Kinetic + potential energy for a FIXED base with attitude r0 and O_0 at the inertial
    origin."""
    T, V = energies(params, q, dq, R_I0=quat_to_rot(r0))
    return T + V
