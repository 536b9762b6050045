"""The generated controller against the reference graph over many random draws (``gimbalgen
accuracy``): the spread of the float error that one test set (tests/test_codegen.py) samples once.

Error of an output = max |C - reference| / max |reference| over a set of random states (the
output's scale), the reference being the graph evaluated in double at the C's own (rounded)
inputs.
"""
from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from .. import abi
from .. import kinematics as kin
from ..codegen.cffi_build import load_generated, reals
from ..controller import CTRL_INPUTS, controller_function
from ..jit import compile_native
from ..model import GimbalModel
from ..params import Params

__all__ = ["ctrl_case", "ctrl_step_errors", "params_vector", "KINDS", "accuracy",
           "format_accuracy", "TARGET", "TARGET_ABS_Nm"]

KINDS = ("random", "singular", "flip", "zero_rates", "large_rates", "saturation")


def _random_quat(rng):
    r = rng.normal(size=4)
    return r / np.linalg.norm(r)


def ctrl_case(model, rng, kind: str = "random", rng_base=None):
    """Controller inputs (CTRL_INPUTS order) of one case of ``kind`` (KINDS). The base rate and
    angular acceleration (inputs of the rotational feedforward) come from their own stream
    ``rng_base`` when given, so that the other inputs do not depend on them."""
    q = rng.uniform(-1.2, 1.2, 3)
    dq = rng.normal(size=3) * 2
    r0 = _random_quat(rng)
    acc0 = _rotmat(r0).T @ ([0, 0, 9.81] + rng.normal(size=3) * 5)
    w3, w3d = rng.normal(size=3), rng.normal(size=3)
    dist = 0.02
    if kind == "singular":                  # near this gimbal's lock (the paper's: +-pi/2)
        q[1] = rng.choice(model.chain.lock_q2()) + rng.uniform(-0.05, 0.05)
    elif kind == "zero_rates":
        dq[:], w3[:], w3d[:] = 0, 0, 0
    elif kind == "large_rates":
        dq, w3, w3d = dq * 10, w3 * 10, w3d * 10
    elif kind == "saturation":
        dist = 0.5
    rb = rng_base or rng
    w0, dw0 = rb.normal(size=3) * 2, rb.normal(size=3) * 15       # [rad/s], [rad/s^2]
    if kind == "zero_rates":
        w0[:], dw0[:] = 0, 0
    elif kind == "large_rates":
        w0, dw0 = w0 * 5, dw0 * 5
    r3d = _set_point(model)(q, r0, rng.normal(size=3) * dist)[0]
    if kind == "flip" or rng.uniform() < 0.5:
        r3d = -r3d
    return q, dq, r0, acc0, w3, r3d, w3d, w0, dw0


@functools.lru_cache(maxsize=1)
def _rotmat_function():
    r = ca.SX.sym("r", 4)
    return compile_native(ca.Function("gg_acc_rotmat", [r], [kin.quat_rotmat(r)]))


def _rotmat(r0):
    """R(r0) (3x3) as numbers: one compiled call instead of a DM expression's operations."""
    return _rotmat_function()(r0)[0].reshape(3, 3, order="F")


@functools.lru_cache(maxsize=4)
def _set_point(model):
    """(q, r0, abg) -> r3d = fc(q, r0) composed with the alpha-beta-gamma offset abg, compiled:
    a set-point near the camera's attitude."""
    q, r0, abg = ca.SX.sym("q", 3), ca.SX.sym("r0", 4), ca.SX.sym("abg", 3)
    r3d = kin.quat_mul(model.fc(q, r0), kin.quat_abg(abg[0], abg[1], abg[2]))
    return compile_native(ca.Function("gg_acc_setpoint", [q, r0, abg], [r3d]))


def params_vector(ffi, p, group: str | None = None) -> np.ndarray:
    """A gimbal_params struct (cffi) as its real vector (or one group's: "controller" is the
    controller graph's runtime vector), in double."""
    v = reals(ffi, p, "gimbal_params").astype(float)
    if group is None:
        return v
    k = abi.PARAMS.group_offset(group)
    return v[k:k + abi.PARAMS.n_reals(group)]


def ctrl_step_errors(model, lib, ffi, rng, kind: str = "random", n: int = 1000, rng_base=None
                     ) -> dict:
    """Errors of gimbal_ctrl_step's tau, tau_ff, tau_fb (relative to each output's scale over the
    set) and the largest absolute torque error [N m], on n cases of ``kind``."""
    names = CTRL_INPUTS
    p = ffi.new("gimbal_params*")
    lib.gimbal_params_default(p)
    rt = params_vector(ffi, p, "controller")
    inp, out = ffi.new("gimbal_ctrl_input*"), ffi.new("gimbal_ctrl_output*")
    got, seen = [], []
    for _ in range(n):
        for name, v in zip(names, ctrl_case(model, rng, kind, rng_base)):
            getattr(inp, name)[0:len(v)] = [float(x) for x in v]
        lib.gimbal_ctrl_step(p, inp, out)
        seen.append([list(getattr(inp, nm)) for nm in names])      # the C's rounded inputs
        got.append([list(out.tau), list(out.tau_ff), list(out.tau_fb)])
    # the reference on all n at once: one mapped call instead of n
    cols = [np.array([s[k] for s in seen], float).T for k in range(len(names))]
    want = np.stack([np.array(x).T for x in _mapped(model, n)(*cols, rt)[:3]], axis=1)
    err = np.abs(np.array(got) - want)
    res = {nm: float(err[:, k].max() / np.abs(want[:, k]).max())
           for k, nm in enumerate(("tau", "tau_ff", "tau_fb"))}
    res["abs_Nm"] = float(err.max())
    return res


@functools.lru_cache(maxsize=4)
def _mapped(model, n: int):
    return controller_function(model).map(n)


# The generated controller's accuracy targets on random states (issue 3): each output within
# this fraction of its largest magnitude over the set; in float also an absolute floor [N m]
# (the gain times float's resolution of the attitude error, docs/controller.md).
TARGET = {"double": 1e-12, "float": 1e-5}
TARGET_ABS_Nm = {"double": None, "float": 1e-4}


def accuracy(params: Params, draws: int = 8, real: str = "float") -> dict:
    """ctrl_step_errors over ``draws`` seeds (0, 1, ...): per output, the errors of every draw
    (``errors``), their least, median and largest, and the draws within the target."""
    model = GimbalModel(params)
    mod = load_generated(params, real)
    rows = [ctrl_step_errors(model, mod.lib, mod.ffi, np.random.default_rng(seed))
            for seed in range(draws)]
    out = {}
    for k in rows[0]:
        e = np.array([r[k] for r in rows])
        target = TARGET_ABS_Nm[real] if k == "abs_Nm" else TARGET[real]
        out[k] = {"min": float(e.min()), "median": float(np.median(e)), "max": float(e.max()),
                  "target": target, "within": None if target is None else int((e < target).sum())}
    return out


def format_accuracy(res: dict, draws: int, real: str) -> list[str]:
    seeds = "seed 0" if draws == 1 else f"seeds 0-{draws - 1}"
    lines = [f"gimbal_ctrl_step ({real}) against the reference graph at the C's own rounded "
             f"inputs, {draws} draws ({seeds}) of 1,000 random states each. Per draw: "
             "each output's largest error relative to its largest magnitude over the draw, and "
             "the largest absolute torque error [N m]. Over the draws: least / median / largest, "
             "and the draws within the target:"]
    for k, v in res.items():
        unit = " N m" if k == "abs_Nm" else ""
        within = ("no target" if v["target"] is None else
                  f"target {v['target']:.0e}{unit}: {v['within']} of {draws} draws")
        lines.append(f"  {k:7s} {v['min']:.2e} / {v['median']:.2e} / {v['max']:.2e}{unit}  "
                     f"{within}")
    return lines
