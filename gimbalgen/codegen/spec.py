"""What gets generated, separate from how it is rendered (SymForce-style spec objects).

A :class:`Kernel` is one SX Function (taken from the model/controller graphs, then CSE'd) plus
how its inputs bind to C: a plain array argument, or the fields of ``gimbal_params``.
:func:`build_spec` collects the kernels and the data the templates need.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from .. import abi
from ..controller import controller_function, runtime_vector
from ..balance import balance_function
from ..follow import follow_functions, follow_vector
from ..ident import describe
from ..ident_tick import ident_functions
from ..mekf import (N_EST, N_FLAGS, N_SENSORS, N_STATE, SCHEDULE, estimator_vector,
                    mekf_functions)
from ..model import GimbalModel
from ..params import Params
from ..tick import gimbal_step_function

__all__ = ["Arg", "Kernel", "GenSpec", "build_spec"]


def _param_refs(offset: int, size: int) -> list[str]:
    """C expressions of entries offset..offset+size-1 of gimbal_params' real vector."""
    return abi.PARAMS.c_refs("p")[offset:offset + size]


@dataclass
class Arg:
    name: str
    size: int
    comment: str = ""
    params_offset: int | None = None     # bound to gimbal_params fields instead of an argument
    refs: list[str] | None = None        # bound to these C lvalues/rvalues (struct fields)

    @property
    def is_param(self) -> bool:
        """Not an array argument of the C function (read from a struct instead)."""
        return self.params_offset is not None or self.refs is not None

    def c_refs(self) -> list[str]:
        if self.refs is not None:
            return self.refs
        if self.params_offset is not None:
            return _param_refs(self.params_offset, self.size)
        return [f"{self.name}[{j}]" for j in range(self.size)]


@dataclass
class Kernel:
    name: str
    function: ca.Function
    inputs: list[Arg]
    outputs: list[Arg]
    doc: str
    public: bool = True
    signature: str | None = None         # C parameter list; default: params + array arguments
    in_place: bool = False               # outputs share lvalues with inputs (state structs)

    def c_signature(self) -> str:
        if self.signature is not None:
            return self.signature
        parts = ["const gimbal_params *p"]
        parts += [f"const gimbal_real {a.name}[{a.size}]" for a in self.inputs if not a.is_param]
        parts += [f"gimbal_real {a.name}[{a.size}]" for a in self.outputs if not a.is_param]
        return ", ".join(parts)

    def input_refs(self) -> list[list[str]]:
        return [a.c_refs() for a in self.inputs]

    def output_refs(self) -> list[list[str]]:
        return [a.c_refs() for a in self.outputs]


@dataclass
class GenSpec:
    params: Params
    params_sha256: str
    params_name: str
    kernels: list[Kernel]
    defaults: dict = field(default_factory=dict)    # field -> list of floats
    abi_version: int = abi.ABI_VERSION
    has_estimator: bool = False
    schedule: dict = field(default_factory=dict)    # window phase -> kernel name
    ident_base: list = field(default_factory=list)  # the routine's base parameters, as text
    ident_index: list = field(default_factory=list)  # which entry of pi each one starts from
    follow_defaults: dict = field(default_factory=dict)  # gimbal_follow_params field -> floats


def _row_major(M):
    return ca.vec(ca.densify(M).T)


def _kernel_from(name, fn: ca.Function, args: list[Arg], out: list[Arg], doc, transform=None,
                 public=True, signature=None, in_place=False) -> Kernel:
    sx = [ca.SX.sym(a.name, a.size) for a in args]
    res = fn.call(sx)
    res = [(transform or _row_major)(r) for r in res]
    # CSE across all outputs at once, so that subexpressions shared between outputs are shared.
    res = ca.vertsplit(ca.cse(ca.vertcat(*res)), list(np.cumsum([0] + [r.numel() for r in res])))
    for o, r in zip(out, res):
        assert r.numel() == o.size, (name, o.name, r.shape)
    return Kernel(name, ca.Function(name, sx, res), args, out, doc, public, signature, in_place)


def build_spec(params: Params) -> GenSpec:
    model = GimbalModel(params)
    cam = Arg("camera", 10, params_offset=abi.PARAMS.offset("camera_mass"))
    fric = Arg("friction", 9, params_offset=abi.PARAMS.offset("friction_viscous"))
    q = Arg("q", 3, "joint angles q [rad]")
    r0 = Arg("r0", 4, "base attitude r_I^0 (w x y z)")
    K = [
        _kernel_from("gimbal_D", model.D_rt, [q, cam, fric], [Arg("D", 9)],
                     "Generalised mass matrix D(q), eq. (14a), row-major 3x3 [kg m^2]."),
        _kernel_from("gimbal_Et", model.Et_rt, [q, r0, cam, fric], [Arg("Et", 9)],
                     "Translational base coupling E_t(q, r_I^0), eqs. (14b), (20), row-major 3x3 "
                     "[kg m]."),
        _kernel_from("gimbal_g", model.g_rt, [q, r0, cam, fric], [Arg("g", 3)],
                     "Gravity torques g(q, r_I^0), eq. (16) [N m]."),
        _kernel_from("gimbal_Jr", model.Jr_rt, [q, r0, cam, fric], [Arg("Jr", 12)],
                     "J_r = d f_c / d q, eq. (24), row-major 4x3 [1/rad]."),
        _kernel_from("gimbal_A", model.A_rt, [q, r0, cam, fric], [Arg("A", 12)],
                     "A = (J_r^T J_r)^-1 J_r^T, eq. (29) (damped near q2 = +-pi/2), row-major "
                     "3x4 [rad]."),
    ]
    ctrl = controller_function(model)
    u_args = [Arg(n, ctrl.numel_in(i)) for i, n in enumerate(ctrl.name_in()[:-1])]
    rt = Arg("rt", ctrl.numel_in(len(u_args)), params_offset=abi.PARAMS.group_offset("controller"))
    K.append(_kernel_from("gimbal_ctrl_kernel", ctrl, u_args + [rt],
                          [Arg("tau", 3), Arg("tau_ff", 3), Arg("tau_fb", 3),
                           Arg("singular", 1)],
                          "Control law (21)+(22) plus rot_ff times the handle-rotation "
                          "feedforward (docs/controller.md), saturated.", transform=lambda r: r,
                          public=False))
    paper = controller_function(model, rotational=False)
    K.append(_kernel_from("gimbal_ctrl_paper_kernel", paper,
                          [a for a in u_args if a.name not in ("omega0", "domega0")] + [rt],
                          [Arg("tau", 3), Arg("tau_ff", 3), Arg("tau_fb", 3),
                           Arg("singular", 1)],
                          "Control law (21)+(22) as published (rot_ff = 0: the rotational "
                          "feedforward's work skipped), saturated.", transform=lambda r: r,
                          public=False))
    res = abi.BALANCE_RESULT.c_refs("res")
    n_adj = len(params.balance)
    K.append(_kernel_from(
        "gimbal_balance_kernel", balance_function(model), [rt],
        [Arg("d", n_adj, refs=res[abi.BALANCE_RESULT.slice("d")][:n_adj])]
        + [Arg(n, 3, refs=res[abi.BALANCE_RESULT.slice(n)])
           for n in ("worst_before", "worst_after", "nominal_before", "nominal_after")],
        "The balance advice (docs/identification.md).", lambda r: ca.densify(ca.vec(r)), False,
        "const gimbal_params *p, gimbal_balance_result *res"))
    has_est = params.estimator is not None and params.sensors is not None
    ident_base, ident_index = [], []
    if has_est:
        K += _mekf_kernels(model)
        kernels, base = _ident_kernels(model)
        K += kernels + _follow_kernels(params)
        ident_base, ident_index = describe(base), list(base.independent)
    src = Path(params.source)
    sha = hashlib.sha256(src.read_bytes()).hexdigest() if src.exists() else "in-memory"
    rv = np.concatenate([runtime_vector(params),
                         estimator_vector(params) if has_est else np.zeros(N_EST)])
    defaults = {n: [float(x) for x in v] for n, v in abi.PARAMS.split(rv).items()}
    follow_defaults = ({n: [float(x) for x in v]
                        for n, v in abi.FOLLOW_PARAMS.split(follow_vector(params)).items()}
                       if has_est else {})
    return GenSpec(params, sha, src.name, K, defaults, abi.ABI_VERSION, has_est,
                   {ph: f"gimbal_{name}_kernel" for ph, name in SCHEDULE.items()}, ident_base,
                   ident_index, follow_defaults)


def _ident_kernels(model: GimbalModel) -> tuple[list[Kernel], object]:
    """The camera identification's kernels (gimbalgen.ident_tick): its state in place in a
    gimbal_ident_state, the result in a gimbal_ident_result."""
    f, L, base = ident_functions(model)
    nb = base.rank
    flat = lambda r: ca.densify(ca.vec(r))   # noqa: E731
    st_in = Arg("state", L.size, refs=abi.IDENT_STATE.c_refs("s"))
    st = Arg("state_next", L.size, refs=abi.IDENT_STATE.c_refs("s"))
    sens = Arg("sens", N_SENSORS)
    rt = Arg("rt", abi.PARAMS.n_reals("controller"),
             params_offset=abi.PARAMS.group_offset("controller"))
    ok = Arg("ok", 1, refs=["ok"])
    res = abi.IDENT_RESULT.c_refs("res")
    cam = Arg("camera", abi.N_PI, refs=res[abi.IDENT_RESULT.slice("camera")])
    beta = Arg("beta", nb, refs=res[abi.IDENT_RESULT.slice("beta")][:nb])
    std = Arg("std", nb, refs=res[abi.IDENT_RESULT.slice("std")][:nb])
    one = lambda n: Arg(n, 1, refs=[f"{n}[0]"])   # noqa: E731
    sx = f"gimbal_ident_state *s, const gimbal_real sens[{N_SENSORS}]"
    K = [_kernel_from("gimbal_ident_start_kernel", f["ident_start"], [sens, rt], [st],
                      "Identification: a fresh state at this sample (docs/identification.md).",
                      flat, False, f"{sx}, const gimbal_params *p"),
         _kernel_from("gimbal_ident_track_kernel", f["ident_track"], [st_in, sens, ok, rt],
                      [st, Arg("tau", 3), one("status"), one("rec")],
                      "Identification tick: excitation, computed torque, filters, the handle's "
                      "monitor, the flags (docs/identification.md).", flat, False,
                      f"{sx}, gimbal_real ok, const gimbal_params *p, gimbal_real tau[3], "
                      "gimbal_real status[1], gimbal_real rec[1]", in_place=True),
         _kernel_from("gimbal_ident_rows_kernel", f["ident_rows"], [st_in, rt], [st],
                      "Identification: the filtered sample's regressor rows (even ticks of the "
                      "record).", flat, False, "gimbal_ident_state *s, const gimbal_params *p",
                      in_place=True),
         _kernel_from("gimbal_ident_qr_kernel", f["ident_qr"], [st_in], [st],
                      "Identification: the rows rotated into the square-root information "
                      "(odd ticks of the record).", flat, False, "gimbal_ident_state *s",
                      in_place=True),
         _kernel_from("gimbal_ident_finish_kernel", f["ident_finish"], [st_in, rt],
                      [cam, beta, std, one("status")],
                      "Identification: the fit, its standard deviations, the camera.", flat,
                      False, "const gimbal_ident_state *s, const gimbal_params *p, "
                      "gimbal_ident_result *res, gimbal_real status[1]")]
    return K, base


def _follow_kernels(params: Params) -> list[Kernel]:
    """The set-point generator's kernels (gimbalgen.follow): its state in place in a
    gimbal_follow_state, the set-point into a gimbal_setpoint."""
    f = follow_functions(params)
    flat = lambda r: ca.densify(ca.vec(r))   # noqa: E731
    st_in = Arg("state", abi.FOLLOW_STATE.n_reals(), refs=abi.FOLLOW_STATE.c_refs("s"))
    st = Arg("state_next", abi.FOLLOW_STATE.n_reals(), refs=abi.FOLLOW_STATE.c_refs("s"))
    u = Arg("u", abi.FOLLOW_INPUT.n_reals(), refs=abi.FOLLOW_INPUT.c_refs("in"))
    fp = Arg("fp", abi.FOLLOW_PARAMS.n_reals(), refs=abi.FOLLOW_PARAMS.c_refs("fp"))
    n_cmd = 1 + len(abi.FOLLOW_COMMANDS)
    cmd = Arg("cmd", n_cmd)
    sp = abi.SETPOINT.c_refs("sp")
    r3d = Arg("r3d", 4, refs=sp[abi.SETPOINT.slice("r3d")])
    w3d = Arg("omega3d", 3, refs=sp[abi.SETPOINT.slice("omega3d")])
    inp = abi.FOLLOW_INPUT.c_refs("in")
    r3 = Arg("r3", 4, refs=inp[abi.FOLLOW_INPUT.slice("r3")])
    r0 = Arg("r0", 4, refs=inp[abi.FOLLOW_INPUT.slice("r0")])
    one = lambda n: Arg(n, 1, refs=[f"{n}[0]"])   # noqa: E731
    est = abi.MEKF_OUTPUT.c_refs("est")
    return [
        _kernel_from("gimbal_follow_step_kernel", f["follow_step"], [st_in, u, cmd, fp],
                     [st, r3d, w3d, one("status")],
                     "Set-point generator tick (docs/follow.md).", flat, False,
                     f"gimbal_follow_state *s, const gimbal_follow_input *in, "
                     f"const gimbal_real cmd[{n_cmd}], const gimbal_follow_params *fp, "
                     "gimbal_setpoint *sp, gimbal_real status[1]", in_place=True),
        _kernel_from("gimbal_follow_init_kernel", f["follow_init"], [r3, r0], [st],
                     "Set-point generator: a fresh state at the camera's attitude.", flat, False,
                     "gimbal_follow_state *s, const gimbal_follow_input *in"),
        _kernel_from("gimbal_follow_hold_kernel", f["follow_hold"], [st_in], [r3d, w3d],
                     "Set-point generator: the state's set-point, at rest.", flat, False,
                     "const gimbal_follow_state *s, gimbal_setpoint *sp"),
        _kernel_from("gimbal_follow_check_kernel", f["follow_check"], [fp], [one("bad")],
                     "Set-point generator: 1 when a parameter is out of range.", flat, False,
                     "const gimbal_follow_params *fp, gimbal_real bad[1]"),
        _kernel_from("gimbal_follow_report_kernel", f["follow_report"],
                     [Arg("r0", 4, refs=est[abi.MEKF_OUTPUT.slice("r0")]),
                      Arg("r3", 4, refs=est[abi.MEKF_OUTPUT.slice("r3")]),
                      Arg("omega3", 3, refs=est[abi.MEKF_OUTPUT.slice("omega3")])],
                     [Arg("q", 4), Arg("rate", 3), one("delta_yaw"), one("ok")],
                     "Set-point generator: the camera's attitude as a gimbal device reports it.",
                     flat, False, "const gimbal_mekf_output *est, gimbal_real q[4], "
                     "gimbal_real rate[3], gimbal_real delta_yaw[1], gimbal_real ok[1]")]


def _mekf_kernels(model: GimbalModel) -> list[Kernel]:
    """The estimator kernels: state in place in a gimbal_state, outputs in gimbal_mekf_output."""
    f = mekf_functions(model)
    # The state is updated in place (the printer orders each write after the read it replaces).
    st_in = Arg("state", N_STATE, refs=abi.STATE.c_refs("s"))
    st = Arg("state_next", N_STATE, refs=abi.STATE.c_refs("s"))
    sens = Arg("sens", N_SENSORS)
    flags = Arg("flags", N_FLAGS)
    est = Arg("est", N_EST, params_offset=abi.PARAMS.group_offset("estimator"))
    out = Arg("out", abi.MEKF_OUTPUT.n_reals(), refs=abi.MEKF_OUTPUT.c_refs("o"))
    flat = lambda r: ca.densify(ca.vec(r))   # noqa: E731  (state vectors are already flat)
    samples = f"const gimbal_real sens[{N_SENSORS}], const gimbal_real flags[{N_FLAGS}]"
    sig_tick = f"gimbal_state *s, {samples}, const gimbal_params *p, gimbal_mekf_output *o"
    cal = Arg("sens", N_SENSORS, refs=[f"sens[{j}]" for j in range(N_SENSORS)])
    K = [_kernel_from("gimbal_mekf_calibrate_kernel", f["mekf_calibrate"], [cal, est], [cal],
                      "The sanitised raw sample calibrated in place: IMU mountings, encoder zero "
                      "and direction (docs/mekf.md).", flat, False,
                      f"gimbal_real sens[{N_SENSORS}], const gimbal_params *p", in_place=True),
         _kernel_from("gimbal_mekf_start_kernel", f["mekf_start"], [sens, flags, est], [st],
                      "A power-up from nothing (gimbal_state_init; docs/mekf.md).", flat, False,
                      f"gimbal_state *s, {samples}, const gimbal_params *p"),
         _kernel_from("gimbal_mekf_init_kernel", f["mekf_init"], [sens, flags, est], [st],
                      "The tick guard's re-initialisation from this sample, the heading 0; a "
                      "power-up if the sample has no tilt (docs/mekf.md).", flat, False,
                      f"gimbal_state *s, {samples}, const gimbal_params *p"),
         _kernel_from("gimbal_mekf_warm_kernel", f["mekf_warm"], [st_in, sens, flags, est],
                      [st, Arg("done", 1, refs=["done[0]"])],
                      "A power-up tick: the averages; done[0] = 1 after warmup_time "
                      "(docs/mekf.md).", flat, False,
                      f"gimbal_state *s, {samples}, const gimbal_params *p, gimbal_real done[1]",
                      in_place=True),
         _kernel_from("gimbal_mekf_ready_kernel", f["mekf_ready"], [st_in, sens, flags, est],
                      [st], "The power-up's end: READY from the averages, or the averages again "
                      "(docs/mekf.md).", flat, False,
                      f"gimbal_state *s, {samples}, const gimbal_params *p", in_place=True),
         _kernel_from("gimbal_mekf_reinit_kernel", f["mekf_reinit"], [st_in, sens, flags, est],
                      [st], "Re-initialisation from this sample at once (REINIT, DIVERGED, RESUMED): "
                      "tilt from the accelerometers, the heading kept from the estimate where "
                      "finite (docs/mekf.md).", flat, False,
                      f"gimbal_state *s, {samples}, const gimbal_params *p", in_place=True),
         _kernel_from("gimbal_mekf_tick_kernel", f["mekf_tick"], [st_in, sens, flags, est],
                      [st, out], "MEKF tick: propagation and accumulation (docs/mekf.md).",
                      flat, False, sig_tick, in_place=True)]
    for name, doc in (("mekf_cov_a", "covariance propagation over the window, first tick: "
                                     "Phi and the first half of the new P into the scratch"),
                      ("mekf_cov_b", "covariance propagation, second tick: the rest of P"),
                      ("mekf_gyro", "IMU3-gyro block: gain and state correction"),
                      ("mekf_acc", "accelerometer block: gain and state correction"),
                      ("mekf_joseph_a", "Joseph-form covariance update, first third of P"),
                      ("mekf_joseph_b", "Joseph-form covariance update, second third of P"),
                      ("mekf_joseph_c", "Joseph-form covariance update, last third of P")):
        K.append(_kernel_from(f"gimbal_{name}_kernel", f[name], [st_in, est], [st],
                              f"MEKF {doc} (docs/mekf.md).", flat, False,
                              "gimbal_state *s, const gimbal_params *p", in_place=True))
    K.append(_kernel_from("gimbal_state_attitude", f["mekf_attitude"], [st_in], [Arg("r0", 4)],
                          "The current estimate r_I^0 held in a state (for telemetry: the r0 "
                          "field is the base of the rotation accumulated since the last fold).",
                          flat, True, "const gimbal_state *s, gimbal_real r0[4]"))
    step = gimbal_step_function(model, f)
    rt = Arg("rt", abi.PARAMS.n_reals("controller"),
             params_offset=abi.PARAMS.group_offset("controller"))
    sp = abi.SETPOINT.c_refs("sp")
    sp_r = Arg("r3d", 4, refs=sp[abi.SETPOINT.slice("r3d")])
    sp_w = Arg("omega3d", 3, refs=sp[abi.SETPOINT.slice("omega3d")])
    c = abi.CTRL_OUTPUT.c_refs("c")
    c_out = [Arg(n, 3, refs=c[abi.CTRL_OUTPUT.slice(n)]) for n in ("tau", "tau_ff", "tau_fb")]
    K.append(_kernel_from(
        "gimbal_step_kernel", step, [st_in, sens, flags, rt, est, sp_r, sp_w],
        [st, out] + c_out + [Arg("singular", 1, refs=["singular[0]"])],
        "The 1 kHz tick in one graph: MEKF tick, then the controller (21)+(22).", flat, False,
        f"gimbal_state *s, {samples}, const gimbal_params *p, const gimbal_setpoint *sp, "
        "gimbal_mekf_output *o, gimbal_ctrl_output *c, gimbal_real singular[1]", in_place=True))
    return K

