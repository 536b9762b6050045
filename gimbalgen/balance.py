"""The balance advisor (docs/identification.md): how far to move each of the gimbal's
adjustments so that gravity pulls on no joint.

An adjustment (``[[balance]]`` in the parameter file) slides the parts beyond a joint along a
direction of the frame they move in: in frame 3 the camera on its plate; in frame 2 the tilt
assembly (link 3 and the camera) against link 2, which moves joint 3's axis with it; in frame 1
the roll assembly (links 2, 3 and the camera) against link 1. Sliding a mass M by d along u
(frame k) changes the potential energy by M g e_z^T R_I^0 R_0^k(q) u d, so the gravity torques
(eq. 16's g = dV/dq) change by G(q) d, linear in d. The advice is the d that minimises the
gravity torques over the working range: the joints at center + {-1, 0, 1} amplitude of
``[identification]`` (27 poses, the nominal one among them), the handle at its nominal attitude,
by least squares with a faint prior pulling every moved first moment to zero (a slide that no
torque sees stays put). One graph serves the Python API and the generated C.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from . import abi
from . import kinematics as kin
from .controller import N_RUNTIME
from .model import N_CAMERA, GimbalModel

__all__ = ["LEVELS", "PRIOR", "poses", "balance_function", "Advice", "advise", "advice_lines"]

LEVELS = (-1.0, 0.0, 1.0)      # the working range's samples per joint, in amplitudes
PRIOR = 1e-4                    # N m per kg m of moved first moment: the pull of each to zero


def poses(model: GimbalModel) -> np.ndarray:
    """(27 x 3) the joint angles of the working range the advice balances over [rad]."""
    ident = model.params.identification
    return np.array([ident.center + np.array(lv) * ident.amplitude
                     for lv in itertools.product(LEVELS, repeat=3)])


def _moved_mass(model: GimbalModel, frame: int, m_cam):
    """The mass an adjustment in ``frame`` (1..3) moves: the camera and the links beyond the
    frame's joint."""
    p = model.params
    return m_cam + sum(b.mass for b in p.bodies[frame:])


def balance_function(model: GimbalModel) -> ca.Function:
    """rt (gimbal_params' controller part: the camera) -> (d [m] per adjustment, the worst
    gravity torque per joint over the working range before and after [N m], and at the nominal
    pose before and after [N m]).

    The moved mass M_i of slide i (the camera's and the links beyond its joint) scales its
    column of G: G(q) = C(q) diag(M), C independent of the camera. So the least squares in the
    moved first moments e = M d, min sum_q |g(q) + C(q) e|^2 + PRIOR^2 |e|^2, has a constant
    solution operator P (computed here, by SVD): e = -P g_stacked, d = e / M; the graph holds P
    as numbers, and g is affine in the camera's parameters."""
    p = model.params
    adj = p.balance
    rt = ca.SX.sym("rt", N_RUNTIME)
    k = abi.PARAMS.offset("camera_mass")
    cam = rt[k:k + N_CAMERA]
    fric = rt[abi.PARAMS.offset("friction_viscous"):abi.PARAMS.offset("friction_shape") + 3]
    r0 = kin.r_I0_euler(*p.scenario.handle_attitude)
    RI0 = kin.quat_rotmat(r0)
    q = ca.SX.sym("q", 3)
    chain = model.chain.origin_chain(q)
    # C(q): the gradient of g e_z^T R_I^0 R_0^k(q) u, per unit moved mass
    C_of = ca.Function("C", [q], [ca.horzcat(*[
        ca.gradient(p.gravity * (RI0 @ chain[a.frame - 1][0] @ ca.DM(a.direction))[2], q)
        for a in adj])])
    Q = poses(model)
    C = np.vstack([kin.numeric(C_of(qs)).reshape(3, len(adj)) for qs in Q])
    U, sv, Vt = np.linalg.svd(C, full_matrices=False)
    P = Vt.T @ np.diag(sv / (sv ** 2 + PRIOR ** 2)) @ U.T
    g = ca.vertcat(*[model.g_rt(qs, r0, cam, fric) for qs in Q])      # (3 n_poses), affine
    e = -ca.DM(P) @ g
    M = ca.vertcat(*[_moved_mass(model, a.frame, cam[0]) for a in adj])
    d = e / M
    after = g + ca.DM(C) @ e
    n = len(Q)
    worst = lambda v: ca.vertcat(*[ca.mmax(ca.fabs(v[j::3])) for j in range(3)])   # noqa: E731
    mid = 3 * (n // 2)                    # the nominal pose: all levels 0
    return ca.Function("balance", [rt], [d, worst(g), worst(after), ca.fabs(g[mid:mid + 3]),
                                         ca.fabs(after[mid:mid + 3])],
                       ["rt"], ["d", "worst_before", "worst_after", "nominal_before",
                                "nominal_after"])


@dataclass(frozen=True)
class Advice:
    """What :func:`advise` finds: d [m] per adjustment (in the order of [[balance]]), the
    worst gravity torque per joint over the working range before and after, and at the nominal
    pose [N m]."""
    d: np.ndarray
    worst_before: np.ndarray
    worst_after: np.ndarray
    nominal_before: np.ndarray
    nominal_after: np.ndarray


def advise(model: GimbalModel, rt: np.ndarray) -> Advice:
    """The advice for the camera in ``rt`` (gimbal_params' controller part)."""
    out = balance_function(model)(rt)
    return Advice(*(kin.numeric(v) for v in out))


def advice_lines(model: GimbalModel, a: Advice) -> list[str]:
    """The advice as text, one line per adjustment and the torques before and after."""
    lines = []
    for adj, d in zip(model.params.balance, a.d):
        mm = float(d) * 1e3
        way = adj.plus if mm >= 0 else adj.minus
        lines.append(f"  {adj.name}: {abs(mm):.1f} mm {way}" if abs(mm) >= 0.05
                     else f"  {adj.name}: leave it")
    f = lambda v: ", ".join(f"{x:.3f}" for x in v)    # noqa: E731
    lines.append(f"  gravity torque per joint, worst over the working range: {f(a.worst_before)}"
                 f" N m now, {f(a.worst_after)} N m after")
    lines.append(f"  at the nominal pose: {f(a.nominal_before)} N m now, {f(a.nominal_after)} "
                 "N m after")
    return lines
