"""Which of the camera's inertial parameters the joint torques determine (docs/identification.md).

The torques are linear in the camera's ten parameters pi (model.CAMERA_PARAMETERS):
tau_a = Y pi + tau_rest (:meth:`GimbalModel.camera_regressor`). Over an excitation (n states)
the stacked regressor W (3n x 10) has a rank r <= 10; the base parameters are the r combinations
beta = pi_b + K pi_d of r independent columns b (pivoted QR of W with unit columns) and the
others d (W_d = W_b K), which the torques determine; a column of W that is 0 is a parameter
the torques never see.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kinematics as kin
from .model import CAMERA_PARAMETERS, GimbalModel

__all__ = ["BaseParameters", "EXCITATIONS", "excitation", "stacked_regressor",
           "base_parameters", "explain", "describe"]

RANK_TOL = 1e-9          # a pivot below this fraction of the largest (unit columns): dependent
ZERO_TOL = 1e-12         # a column of W below this (N m per unit of pi, RMS): never seen
# the excitations: the handle still and level (the firmware's identification), and any motion
EXCITATIONS = ("still", "moving")


@dataclass(frozen=True)
class BaseParameters:
    """rank, independent (indices b of pi), dependent (d, the rest), K (len(b) x len(d):
    beta = pi_b + K pi_d), unseen (indices whose column of W is 0), cond (condition number of
    W_b with unit columns)."""
    rank: int
    independent: tuple[int, ...]
    dependent: tuple[int, ...]
    K: np.ndarray
    unseen: tuple[int, ...]
    cond: float

    def beta(self, pi) -> np.ndarray:
        """The base parameters of a camera's pi."""
        pi = np.asarray(pi, float)
        return pi[list(self.independent)] + self.K @ pi[list(self.dependent)]

    def null_space(self) -> np.ndarray:
        """(10 x (10 - rank)): the changes of pi that no torque sees (W N = 0)."""
        N = np.zeros((len(CAMERA_PARAMETERS), len(self.dependent)))
        N[list(self.dependent), range(len(self.dependent))] = 1.0
        N[list(self.independent), :] = -self.K
        return N


def excitation(n: int, seed: int, kind: str = "still") -> tuple[np.ndarray, ...]:
    """n random states (q, dq, ddq, r0, dr0, ddr0, dp, ddp; each an (n, k) array): joint angles
    over the whole turn, rates up to 2 rad/s, accelerations up to 10 rad/s^2; ``still``: the
    handle level and at rest, ``moving``: also a random base attitude, rate, acceleration."""
    if kind not in EXCITATIONS:
        raise ValueError(f"excitation: {kind!r} is none of {EXCITATIONS}")
    rng = np.random.default_rng(seed)
    q = rng.uniform(-np.pi, np.pi, (n, 3))
    dq, ddq = rng.uniform(-2, 2, (n, 3)), rng.uniform(-10, 10, (n, 3))
    r0 = np.tile([1.0, 0, 0, 0], (n, 1))
    dr0, ddr0, dp, ddp = (np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 3)),
                          np.zeros((n, 3)))
    if kind == "moving":
        r0 = rng.normal(size=(n, 4))
        r0 /= np.linalg.norm(r0, axis=1, keepdims=True)
        w, dw = rng.normal(size=(n, 3)) * 3, rng.normal(size=(n, 3)) * 20
        for k in range(n):
            dr0[k] = kin.numeric(kin.quat_rate(r0[k], w[k]))
            ddr0[k] = kin.numeric(kin.quat_accel(r0[k], dr0[k], w[k], dw[k]))
        dp, ddp = rng.normal(size=(n, 3)), rng.normal(size=(n, 3)) * 5
    return q, dq, ddq, r0, dr0, ddr0, dp, ddp


def stacked_regressor(model: GimbalModel, states) -> np.ndarray:
    """W (3n x 10): the camera regressor of each state, stacked in state order."""
    q, dq, ddq, r0, dr0, ddr0, dp, ddp = states
    n = len(q)
    Ws = [model.camera_regressor(q[k], dq[k], ddq[k], r0[k], dr0[k], ddr0[k], dp[k], ddp[k])
          for k in range(n)]
    return np.vstack(Ws)


def base_parameters(W: np.ndarray) -> BaseParameters:
    """The base parameters of a stacked regressor (module docstring): pivoted Gram-Schmidt on
    W's columns scaled to unit norm (the parameters' units differ: kg, kg m, kg m^2)."""
    W = np.asarray(W, float)
    norms = np.sqrt(np.mean(W ** 2, axis=0))
    unseen = tuple(int(i) for i in np.flatnonzero(norms <= ZERO_TOL))
    seen = [i for i in range(W.shape[1]) if i not in unseen]
    U = W[:, seen] / np.linalg.norm(W[:, seen], axis=0)
    R = U.copy()
    order, top = [], None
    for _ in range(len(seen)):
        rest = [j for j in range(len(seen)) if j not in order]
        res = np.linalg.norm(R[:, rest], axis=0)
        j = rest[int(np.argmax(res))]
        top = res.max() if top is None else top
        if res.max() <= RANK_TOL * top:
            break
        order.append(j)
        v = R[:, j] / np.linalg.norm(R[:, j])
        R -= np.outer(v, v @ R)
    b = sorted(seen[j] for j in order)         # the order of CAMERA_PARAMETERS
    d = sorted(i for i in range(W.shape[1]) if i not in b)
    Wb = W[:, b]
    K = np.linalg.lstsq(Wb, W[:, d], rcond=None)[0] if d else np.zeros((len(b), 0))
    K[np.abs(K) < 1e-12 * max(1.0, np.abs(K).max(initial=0.0))] = 0.0
    s = np.linalg.svd(Wb / np.linalg.norm(Wb, axis=0), compute_uv=False)
    return BaseParameters(len(b), tuple(b), tuple(d), K, unseen, float(s[0] / s[-1]))


def explain(model: GimbalModel, kind: str = "still", n: int = 200, seed: int = 1) -> list[str]:
    """The base parameters of ``model``'s camera over an excitation, as text lines."""
    bp = base_parameters(stacked_regressor(model, excitation(n, seed, kind)))
    names = CAMERA_PARAMETERS
    head = {"still": "the handle still and level (an identification on a table)",
            "moving": "any motion of the handle"}[kind]
    lines = [f"{head}: {bp.rank} of {len(names)} base parameters (condition number "
             f"{bp.cond:.3g}, unit columns)"]
    lines += [f"  {line}" for line in describe(bp)]
    if bp.unseen:
        lines.append("  never seen by the torques: " + ", ".join(names[i] for i in bp.unseen))
    others = [names[i] for i in bp.dependent if i not in bp.unseen]
    if others:
        lines.append("  not identifiable on their own: " + ", ".join(others))
    return lines


def describe(bp: BaseParameters) -> list[str]:
    """The base parameters as equations, one line each: "beta1 = mcx - 0.5 Ixx"."""
    names = CAMERA_PARAMETERS
    out = []
    for row, i in enumerate(bp.independent):
        terms = [f"{_coef(c)} {names[j]}" for c, j in zip(bp.K[row], bp.dependent) if c != 0]
        out.append(f"beta{row + 1} = {names[i]}" + "".join(f" {t}" for t in terms))
    return out


def _coef(c: float) -> str:
    return f"{'+' if c > 0 else '-'} {abs(c):.6g}" if abs(c) != 1 else ("+" if c > 0 else "-")
