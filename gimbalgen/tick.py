"""The whole 1 kHz tick as one graph: the MEKF's tick, then the controller on its outputs.

One graph so that the two share the trigonometry of q; the window kernels of the MEKF run after
it, exactly as in :class:`gimbalgen.mekf.MekfReference`.
"""
from __future__ import annotations

import casadi as ca

from . import abi
from .controller import N_RUNTIME, controller_function
from .mekf import N_EST, N_FLAGS, N_SENSORS, N_STATE
from .model import GimbalModel

__all__ = ["gimbal_step_function", "DEG_HOLD_TICKS", "DEG_FADE_TICKS", "degraded_fade"]

DEG_HOLD_TICKS = 50     # degraded ticks in a row on the held feedforward, ...
DEG_FADE_TICKS = 100    # ... then faded to zero over this many (docs/controller.md)


def degraded_fade(deg_run):
    """The held feedforward's weight on the deg_run-th degraded tick in a row: 1 for
    DEG_HOLD_TICKS, then down linearly to 0 over DEG_FADE_TICKS. The feedforward of the last
    measured state stops fitting as the handle moves on: held for long, it spins the camera."""
    return ca.fmin(ca.fmax((DEG_HOLD_TICKS + DEG_FADE_TICKS - deg_run) / DEG_FADE_TICKS, 0), 1)


def gimbal_step_function(model: GimbalModel, mekf: dict) -> ca.Function:
    """(state, sensors, flags, rt, est, r3d, omega3d) -> (state', out, tau, tau_ff, tau_fb,
    singular), with ``mekf`` the graphs of :func:`gimbalgen.mekf.mekf_functions` and
    ``sensors`` calibrated (mekf_calibrate)."""
    ctrl = controller_function(model)
    S = ca.SX.sym
    xs, sens, flags = S("state", N_STATE), S("sensors", N_SENSORS), S("flags", N_FLAGS)
    est, rt = S("est", N_EST), S("rt", N_RUNTIME)
    r3d, w3d = S("r3d", 4), S("omega3d", 3)
    x1, out = mekf["mekf_tick"](xs, sens, flags, est)
    o = abi.MEKF_OUTPUT.split(out)
    _, tau_ff, tau_fb, sing = ctrl(o["q"], o["dq"], o["r0"], o["acc0"], o["omega3"], r3d, w3d,
                                   o["omega0"], o["domega0"], rt)
    # degraded (the estimate extrapolated): the last trusted feedforward (kept saturated),
    # faded out, and no feedback on an estimate that is not measured. One saturation serves
    # both (the controller's own, tau_ff + tau_fb saturated, is this one when not degraded)
    s1 = abi.STATE.split(x1)
    deg, hold = s1["degraded"], s1["tau_hold"]
    tau_max = abi.PARAMS.split(rt, "controller")["tau_max"]
    held = degraded_fade(s1["deg_run"]) * hold
    tau = ca.fmin(ca.fmax(ca.if_else(deg > 0, held, tau_ff + tau_fb), -tau_max), tau_max)
    # kept saturated, within the limits; a non-finite feedforward (a torque overflow,
    # TAU_NONFINITE) is none: the last one stays (saturated, a NaN would come out as -tau_max)
    take = ca.logic_and(deg <= 0, ca.fabs(tau_ff) <= abi.STATE_BOUND)
    hold = ca.if_else(take, ca.fmin(ca.fmax(tau_ff, -tau_max), tau_max), hold)
    tau_fb = ca.if_else(deg > 0, ca.DM.zeros(3), tau_fb)
    tau_ff = ca.if_else(deg > 0, held, tau_ff)
    x1 = ca.vertcat(x1[:abi.STATE.offset("tau_hold")], hold,
                    x1[abi.STATE.offset("tau_hold") + 3:])
    return ca.Function("gimbal_step", [xs, sens, flags, rt, est, r3d, w3d],
                       [x1, out, tau, tau_ff, tau_fb, sing],
                       ["state", "sensors", "flags", "rt", "est", "r3d", "omega3d"],
                       ["state_next", "out", "tau", "tau_ff", "tau_fb", "singular"])
