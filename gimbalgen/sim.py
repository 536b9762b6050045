"""Closed-loop software-in-the-loop simulation (paper, section 4).

Plant: the complete eq. (16) of :class:`GimbalModel` with the true parameters -- no approximation,
rotational base acceleration included -- under the analytic base motion of a scenario. Controller:
the reference graph of :mod:`controller`, sampled every Ts with zero-order hold; the plant is
integrated between samples by fixed-step RK4 (``n_sub`` sub-steps per period, default 5, i.e.
0.2 ms). Sensors are ideal and attitudes exact, as in section 4 of the paper (the base rate and
angular acceleration too, for the handle-rotation feedforward).

One period (controller, then RK4 across Ts) is a single CasADi graph; ``mapaccum`` chains all
periods of a run, and the chain is compiled to C once (see :mod:`jit`), so a 10 s run takes one
call. The runners that put the generated C in the loop are in :mod:`gimbalgen.sil`.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from . import kinematics as kin
from .controller import CTRL_INPUTS, N_RUNTIME, PROPOSED, controller_terms
from .jit import compile_function
from .model import GimbalModel, camera_vector, friction_vector
from .scenario import Scenario, get_scenario

__all__ = ["LOG_FIELDS", "N_X", "VariantSpec", "run_closed_loop", "SimResult", "wrap_angle",
           "simulate_free", "loop_pieces", "rk4_hold", "initial_state", "split_log", "shot_basis_of"]

# Logged at each controller sample t_k (before the plant moves on).
LOG_FIELDS = [("t", 1), ("q", 3), ("dq", 3), ("err_abg", 3), ("abg", 3), ("abg_d", 3),
              ("rate_err", 3), ("tau", 3), ("tau_ff", 3), ("tau_fb", 3), ("tau_e", 3),
              ("tau_g", 3), ("tau_f", 3), ("e_r", 4), ("r3d", 4)]
N_X = 10   # q, dq, r3d
N_W = 4    # w_ff, w_fb, w_conv, lambda1_conv


def shot_basis_of(model: GimbalModel):
    """The basis of the camera angles (kinematics.camera_angles) of the gimbal's [scenario]."""
    sh = model.params.scenario
    return kin.shot_basis(sh.pan_axis, sh.tilt_axis, sh.roll_axis)


def wrap_angle(a):
    return ca.atan2(ca.sin(a), ca.cos(a))


@dataclass(frozen=True)
class VariantSpec:
    """A controller set-up: the law's weights (w_ff, w_fb, w_conv, lambda1_conv) of
    :func:`gimbalgen.controller.controller_terms` and its runtime vector (gimbal_params'
    controller part)."""
    name: str
    weights: tuple
    runtime: np.ndarray = field(repr=False)
    description: str = ""

    @property
    def is_proposed(self) -> bool:
        """The law the generated C implements, eqs. (21)+(22)."""
        return tuple(self.weights) == PROPOSED


def loop_pieces(model: GimbalModel, scenario: Scenario):
    """The SX building blocks of a closed loop: the plant right-hand side, the ideal sensors at a
    sample instant, and the reference controller with everything it logs."""
    p = model.params
    g_I = ca.DM([0, 0, -p.gravity])
    S = ca.SX.sym
    x, t, tau = S("x", N_X), S("t"), S("tau", 3)
    rt, w = S("rt", N_RUNTIME), S("w", N_W)

    # Plant right-hand side with the true parameters (eq. 16) and the desired-attitude integrator.
    r0, omega0, domega0, _, dp, ddp = scenario.base(t)
    q, dq, r3d = x[0:3], x[3:6], x[6:10]
    ddq = model.forward_dynamics(q, dq, tau, r0, omega0, domega0, dp, ddp)
    omega3d = scenario.omega3d(t)
    rhs = ca.Function("plant_rhs", [x, t, tau],
                      [ca.vertcat(dq, ddq, kin.quat_rate(r3d, omega3d))])

    # Ideal sensors at the sample instant, then the controller.
    acc0 = kin.quat_rotmat(r0).T @ (ddp - g_I)           # IMU0 specific force, frame 0
    omega3 = model.chain.omega3_I3(q, dq, omega0)        # eq. (9)
    u = dict(q=q, dq=dq, r0=r0, acc0=acc0, omega3=omega3, r3d=r3d, omega3d=omega3d,
             omega0=omega0, domega0=domega0)
    sensors = ca.Function("sensors", [x, t], [ca.vertcat(*[u[n] for n in CTRL_INPUTS])])
    c = controller_terms(model, u, rt, (w[0], w[1], w[2], w[3]))
    r3 = c["r3"]
    b = shot_basis_of(model)
    abg, abg_d = kin.camera_angles(r3, b), kin.camera_angles(r3d, b)
    log = dict(t=t, q=q, dq=dq, err_abg=wrap_angle(abg - abg_d), abg=abg, abg_d=abg_d,
               rate_err=omega3d - omega3, tau=c["tau"], tau_ff=c["tau_ff"], tau_fb=c["tau_fb"],
               tau_e=c["tau_e"], tau_g=c["tau_g"], tau_f=c["tau_fr"], e_r=c["e_r"], r3d=r3d)
    sample = ca.Function("sample", [x, t, rt, w],
                         [c["tau"], ca.vertcat(*[log[n] for n, _ in LOG_FIELDS])])
    return rhs, sensors, sample


def rk4_hold(rhs, X, Tk, TAU, Ts: float, n_sub: int):
    """The plant across one period with the torque held (zero-order hold), as an MX graph."""
    h = Ts / n_sub
    xk = X
    for i in range(n_sub):
        ti = Tk + i * h
        k1 = rhs(xk, ti, TAU)
        k2 = rhs(xk + h / 2 * k1, ti + h / 2, TAU)
        k3 = rhs(xk + h / 2 * k2, ti + h / 2, TAU)
        k4 = rhs(xk + h * k3, ti + h, TAU)
        xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    # r_{I,d}^3 is integrated alongside; keep it on the unit sphere.
    return ca.vertcat(xk[0:6], xk[6:10] / ca.norm_2(xk[6:10]))


def _period_function(model: GimbalModel, scenario: Scenario, n_sub: int) -> ca.Function:
    rhs, _, sample = loop_pieces(model, scenario)
    X, Tk, RT, W = ca.MX.sym("x", N_X), ca.MX.sym("t"), ca.MX.sym("rt", N_RUNTIME), \
        ca.MX.sym("w", N_W)
    TAU, LOG = sample(X, Tk, RT, W)
    xk = rk4_hold(rhs, X, Tk, TAU, model.params.controller.Ts, n_sub)
    return ca.Function("period", [X, Tk, RT, W], [xk, LOG], ["x", "t", "rt", "w"],
                       ["x_next", "log"])


@functools.lru_cache(maxsize=8)
def _compiled(model: GimbalModel, scenario_name: str, n_sub: int, n_steps: int):
    sc = get_scenario(scenario_name, model.params.scenario)
    period = _period_function(model, sc, n_sub)
    chain = period.mapaccum("closed_loop", n_steps, [0], [0])
    # Name the chain for the cache; the hash of the C keys the library.
    chain = ca.Function(f"gg_{scenario_name}_{n_sub}_{n_steps}", chain.mx_in(),
                        chain.call(chain.mx_in()))
    return compile_function(chain)


@dataclass
class SimResult:
    variant: str
    log: dict
    x_final: np.ndarray

    def summary(self) -> dict:
        e = np.rad2deg(self.log["err_abg"])
        names = ("alpha", "beta", "gamma")
        return {"max_abs_error_deg": dict(zip(names, map(float, np.abs(e).max(axis=0)))),
                "rms_error_deg": dict(zip(names, map(float, np.sqrt((e ** 2).mean(axis=0))))),
                "max_abs_tau_Nm": [float(v) for v in np.abs(self.log["tau"]).max(axis=0)]}


def initial_state(model: GimbalModel, scenario: Scenario) -> np.ndarray:
    """Gimbal at rest at the scenario's start joints, desired camera attitude = the actual one
    (eq. 7)."""
    r0 = kin.numeric(scenario.base(0.0)[0])
    q0 = np.zeros(3) if scenario.joints is None else np.asarray(scenario.joints, float)
    return np.concatenate([q0, np.zeros(3), kin.numeric(model.fc(q0, r0))])


def run_closed_loop(model: GimbalModel, scenario: Scenario, spec: VariantSpec,
                    n_sub: int = 5) -> SimResult:
    p = model.params
    n = int(round(scenario.duration / p.controller.Ts))
    f = _compiled(model, scenario.name, n_sub, n)
    tk = np.arange(n) * p.controller.Ts
    X, LOG = f(initial_state(model, scenario), tk.reshape(1, -1), spec.runtime,
               np.asarray(spec.weights, float))
    return SimResult(spec.name, split_log(np.array(LOG).T), np.array(X)[:, -1])


def split_log(rows: np.ndarray) -> dict:
    """Rows of LOG_FIELDS (one per sample) as name -> column(s)."""
    log, i = {}, 0
    for name, k in LOG_FIELDS:
        log[name] = rows[:, i] if k == 1 else rows[:, i:i + k]
        i += k
    return log


def simulate_free(model: GimbalModel, q0, dq0, r0, duration: float, h: float,
                  friction: bool = False) -> np.ndarray:
    """Unactuated motion (tau = 0) on a fixed base at attitude r0, RK4 with step h.

    Returns the states [q, dq] at every step (rows), the initial one first. Friction is the
    model's (eq. 17) or none."""
    x, tau = ca.SX.sym("x", 6), ca.DM.zeros(3)
    cam = camera_vector(model.params)
    fric = friction_vector(model.params) if friction else np.r_[np.zeros(6), np.ones(3)]
    z = ca.DM.zeros(3)

    def f(xx):
        return ca.vertcat(xx[3:6], model.forward_dynamics_rt(xx[0:3], xx[3:6], tau, r0, z, z, z, z,
                                                            cam, fric))
    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    step = ca.Function("free_step", [x], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    n = int(round(duration / h))
    chain = step.mapaccum("free_chain", n)
    chain = compile_function(ca.Function(f"gg_free_{n}", chain.mx_in(), chain.call(chain.mx_in())))
    X = np.array(chain(np.r_[q0, dq0]))
    return np.vstack([np.r_[q0, dq0], X.T])
