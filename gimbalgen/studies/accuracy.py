"""The generated controller against the reference graph over many random draws (``gimbalgen
accuracy``): the spread of the float error that one test set (tests/test_codegen.py) samples once.

Error of an output = max |C - reference| / max |reference| over a set of random states (the
output's scale), the reference being the graph evaluated in double at the C's own (rounded)
inputs.
"""
from __future__ import annotations

import numpy as np

from .. import abi
from .. import kinematics as kin
from ..codegen.cffi_build import load_generated, reals
from ..controller import CTRL_INPUTS, controller_function
from ..model import GimbalModel
from ..params import Params

__all__ = ["ctrl_case", "ctrl_step_errors", "params_vector", "KINDS", "accuracy",
           "format_accuracy"]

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
    acc0 = kin.numeric(kin.quat_rotmat(r0)).T @ ([0, 0, 9.81] + rng.normal(size=3) * 5)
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
    r3 = kin.numeric(model.fc(q, r0))
    r3d = kin.numeric(kin.quat_mul(r3, kin.quat_abg(*(rng.normal(size=3) * dist))))
    if kind == "flip" or rng.uniform() < 0.5:
        r3d = -r3d
    return q, dq, r0, acc0, w3, r3d, w3d, w0, dw0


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
    ref = controller_function(model)
    inp, out = ffi.new("gimbal_ctrl_input*"), ffi.new("gimbal_ctrl_output*")
    got, want = [], []
    for _ in range(n):
        for name, v in zip(names, ctrl_case(model, rng, kind, rng_base)):
            getattr(inp, name)[0:len(v)] = [float(x) for x in v]
        lib.gimbal_ctrl_step(p, inp, out)
        seen = [np.array(list(getattr(inp, nm))) for nm in names]
        want.append([kin.numeric(x) for x in ref(*seen, rt)[:3]])
        got.append([list(out.tau), list(out.tau_ff), list(out.tau_fb)])
    got, want = np.array(got), np.array(want)
    err = np.abs(got - want)
    res = {nm: float(err[:, k].max() / np.abs(want[:, k]).max())
           for k, nm in enumerate(("tau", "tau_ff", "tau_fb"))}
    res["abs_Nm"] = float(err.max())
    return res


def accuracy(params: Params, draws: int = 8, real: str = "float") -> dict:
    """ctrl_step_errors over ``draws`` seeds: per output, the least and the largest error."""
    model = GimbalModel(params)
    mod = load_generated(params, real)
    rows = [ctrl_step_errors(model, mod.lib, mod.ffi, np.random.default_rng(seed))
            for seed in range(draws)]
    return {k: {"min": min(r[k] for r in rows), "max": max(r[k] for r in rows)} for k in rows[0]}


def format_accuracy(res: dict, draws: int, real: str) -> list[str]:
    return ([f"gimbal_ctrl_step ({real}) vs reference, {draws} draws of 1,000 random states:"]
            + [f"  {k:7s} {v['min']:.2e} .. {v['max']:.2e}" for k, v in res.items()])
