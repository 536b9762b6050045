"""Software in the loop: the generated C (through cffi) drives the plant of :mod:`gimbalgen.sim`.

* :func:`run_closed_loop_c`: the C controller, ideal sensors (section 4 of the paper);
* :func:`run_closed_loop_mekf`: everything real -- simulated sensors (:mod:`gimbalgen.sensors`),
  the generated MEKF and controller (``gimbal_step``), the full plant; the run starts with the
  handle held still for ``t_still`` seconds (power-up: the filter initialises from the first
  sample and converges), errors count from the start of the motion;
* :func:`run_mekf_offline`: the generated MEKF alone on a recorded sensor stream.

The structs are read and written through numpy views made from :mod:`gimbalgen.abi`.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from . import abi
from . import kinematics as kin
from .codegen.cffi_build import load_generated, real_dtype, reals, view
from .ident_tick import total_time
from .jit import compile_native
from .model import GimbalModel
from .scenario import Scenario, get_scenario
from .sensors import N_TRUTH, SensorSim, split_truth, truth_expressions
from .sim import N_X, LOG_FIELDS, SimResult, VariantSpec, initial_state, loop_pieces, rk4_hold, \
    shot_basis_of, \
    split_log, wrap_angle

__all__ = ["run_closed_loop_c", "EstRun", "run_closed_loop_mekf", "run_mekf_offline",
           "IdentRun", "run_identification", "IdentC"]

N_SAMPLE = abi.SENSORS.n_reals()      # one tick's sensor samples (gimbal_sensors' reals)


@functools.lru_cache(maxsize=4)
def _compiled_ideal(model: GimbalModel, scenario_name: str, n_sub: int):
    """One period of the plant under a given torque, with the ideal sensors at the next sample
    and the reference controller's log at this one."""
    sc = get_scenario(scenario_name, model.params.scenario)
    Ts = model.params.controller.Ts
    rhs, sensors, sample = loop_pieces(model, sc)
    X, Tk, TAU = ca.MX.sym("x", N_X), ca.MX.sym("t"), ca.MX.sym("tau", 3)
    RT, W = ca.MX.sym("rt", sample.numel_in(2)), ca.MX.sym("w", sample.numel_in(3))
    _, LOG = sample(X, Tk, RT, W)
    xn = rk4_hold(rhs, X, Tk, TAU, Ts, n_sub)
    step = ca.Function(f"gg_sil_{scenario_name}_{n_sub}", [X, Tk, TAU, RT, W],
                       [xn, sensors(xn, Tk + Ts), LOG])
    return compile_native(step), sensors


def _params(ffi, lib, runtime=None):
    """A gimbal_params at the packaged defaults, its controller part replaced by ``runtime``."""
    p = ffi.new("gimbal_params*")
    lib.gimbal_params_default(p)
    if runtime is not None:
        k = abi.PARAMS.group_offset("controller")
        reals(ffi, p, "gimbal_params")[k:k + len(runtime)] = runtime
    return p


def run_closed_loop_c(model: GimbalModel, scenario: Scenario, spec: VariantSpec,
                      real: str = "float", n_sub: int = 5) -> SimResult:
    """The generated C controller drives the same plant as :func:`gimbalgen.sim.run_closed_loop`.

    The C implements the proposed law (21)+(22); variants differing only in runtime parameters
    (gains, camera) run through its gimbal_params struct."""
    if not spec.is_proposed:
        raise ValueError(f"variant {spec.name!r} is not the proposed law: the generated C "
                         "implements only eqs. (21)+(22)")
    mod = load_generated(model.params, real)
    ffi, lib = mod.ffi, mod.lib
    p = _params(ffi, lib, spec.runtime)
    step, sensors = _compiled_ideal(model, scenario.name, n_sub)
    Ts = model.params.controller.Ts
    n = int(round(scenario.duration / Ts))
    x = initial_state(model, scenario)
    s = np.array(sensors(x, 0.0)).ravel()
    inp, out = ffi.new("gimbal_ctrl_input*"), ffi.new("gimbal_ctrl_output*")
    u, o = reals(ffi, inp, "gimbal_ctrl_input"), reals(ffi, out, "gimbal_ctrl_output")
    offs = dict(zip((n for n, _ in LOG_FIELDS), np.cumsum([0] + [k for _, k in LOG_FIELDS])))
    rows = np.empty((n, sum(k for _, k in LOG_FIELDS)))
    statuses = np.empty(n, dtype=np.uint32)
    w = np.asarray(spec.weights, float)
    for kk in range(n):
        u[:] = s
        statuses[kk] = lib.gimbal_ctrl_step(p, inp, out)
        tau_all = o.astype(float)
        x, s, log = step(x, kk * Ts, tau_all[abi.CTRL_OUTPUT.slice("tau")], spec.runtime, w)
        x, s = np.array(x).ravel(), np.array(s).ravel()
        row = np.array(log).ravel()
        for name in ("tau", "tau_ff", "tau_fb"):     # the C's torques, not the reference's
            row[offs[name]:offs[name] + 3] = tau_all[abi.CTRL_OUTPUT.slice(name)]
        rows[kk] = row
    log = split_log(rows)
    log["status"] = statuses
    return SimResult(spec.name + f"_c_{real}", log, x)


@functools.lru_cache(maxsize=4)
def _compiled_real(model: GimbalModel, scenario_name: str, n_sub: int):
    """One period of the plant, with the exact sensor quantities, the desired rate and the
    camera's angle error at the next sample; and the same truth at any (x, t, tau)."""
    sc = get_scenario(scenario_name, model.params.scenario)
    Ts = model.params.controller.Ts
    rhs, _, _ = loop_pieces(model, sc)
    x, t, tau = ca.SX.sym("x", N_X), ca.SX.sym("t"), ca.SX.sym("tau", 3)
    tr = truth_expressions(model, sc, x, t, tau)
    r3 = tr[N_TRUTH - 4:]
    b = shot_basis_of(model)
    err = wrap_angle(kin.camera_angles(r3, b) - kin.camera_angles(x[6:10], b))
    truth = ca.Function("truth", [x, t, tau], [tr, sc.omega3d(t), err])
    X, Tk, TAU = ca.MX.sym("x", N_X), ca.MX.sym("t"), ca.MX.sym("tau", 3)
    xn = rk4_hold(rhs, X, Tk, TAU, Ts, n_sub)
    step = ca.Function(f"gg_est_{scenario_name}_{n_sub}", [X, Tk, TAU],
                       [xn, *truth(xn, Tk + Ts, TAU)])
    return compile_native(step), compile_native(
        ca.Function(f"gg_truth_{scenario_name}", [x, t, tau], truth.call([x, t, tau])))


@dataclass
class EstRun:
    """A closed loop with everything real, sample by sample."""
    t: np.ndarray            # s, negative during the still start
    err_abg: np.ndarray      # rad, camera attitude error (true r_I^3 vs r_{I,d}^3)
    r0_true: np.ndarray
    r0_est: np.ndarray
    tau: np.ndarray          # N m
    status: np.ndarray
    sensors: np.ndarray      # the sensor stream, (n, 15)
    turn_on: dict
    truth: np.ndarray        # the exact sensor quantities (rows of sensors.TRUTH_FIELDS)
    r3d: np.ndarray          # the set-point r_{I,d}^3 per sample


@functools.lru_cache(maxsize=4)
def _abg_error(model: GimbalModel):
    """The camera's angle error against a set-point r3d, as _compiled_real reports it against
    the scenario's (compiled: :class:`gimbalgen.jit.Native`)."""
    r3, r3d = ca.SX.sym("r3", 4), ca.SX.sym("r3d", 4)
    b = shot_basis_of(model)
    return compile_native(ca.Function("gg_abg_error", [r3, r3d], [wrap_angle(
        kin.camera_angles(r3, b) - kin.camera_angles(r3d, b))]))


def run_closed_loop_mekf(model: GimbalModel, scenario: Scenario, real: str = "float",
                         t_still: float = 2.0, valid: int | None = None, seed: int | None = None,
                         n_sub: int = 5, gains: tuple | None = None,
                         rot_ff: float | None = None, inject=None,
                         camera: np.ndarray | None = None, setpoint=None) -> EstRun:
    """``gains``: (Lambda0, Lambda1) and ``rot_ff`` (the weight of the handle-rotation
    feedforward) set in gimbal_params at run time instead of the defaults; ``camera`` (10:
    mass, com, inertia xx yy zz xy xz yz, :func:`gimbalgen.model.camera_vector`) the
    controller's camera instead of the plant's. ``inject(t, z,
    valid) -> (z, valid)``: what the sensors deliver instead of the sample z (gimbal_sensors'
    reals, raw) with its valid bits, at time t (a fault campaign); ``sensors`` logs what was
    delivered. ``setpoint(t, est) -> (r3d, omega3d)``: the set-point instead of the scenario's,
    from the previous tick's estimate (a gimbal_mekf_output, as gimbal_step_est gives it; the
    set-point generator's place in firmware_c); ``err_abg`` is then against it."""
    params = model.params
    Ts = params.controller.Ts
    mod = load_generated(params, real)
    ffi, lib = mod.ffi, mod.lib
    p = _params(ffi, lib)
    pv = view(ffi, p, "gimbal_params")
    if gains is not None:
        pv["lambda0"], pv["lambda1"] = gains
    if rot_ff is not None:
        pv["rot_ff"] = rot_ff
    if camera is not None:
        k = abi.PARAMS.offset("camera_mass")
        reals(ffi, p, "gimbal_params")[k:k + len(camera)] = camera
    st, sens = ffi.new("gimbal_state*"), ffi.new("gimbal_sensors*")
    sp, out = ffi.new("gimbal_setpoint*"), ffi.new("gimbal_ctrl_output*")
    z_c, spv = reals(ffi, sens, "gimbal_sensors"), view(ffi, sp, "gimbal_setpoint")
    valid0 = lib.GIMBAL_VALID_ALL if valid is None else valid
    sens.valid = valid0
    step, truth_fn = _compiled_real(model, scenario.name, n_sub)
    sim = SensorSim(params, seed)
    n = int(round((scenario.duration + t_still) / Ts))
    t0 = -t_still
    x = initial_state(model, scenario)
    tr, w3d, err = (np.array(v).ravel() for v in truth_fn(x, t0, np.zeros(3)))
    r0_est = ffi.new("gimbal_real[4]")
    r0_view = np.frombuffer(ffi.buffer(r0_est), real_dtype(ffi))
    tau_view = view(ffi, out, "gimbal_ctrl_output")["tau"]
    est = ffi.new("gimbal_mekf_output*")
    err_of = _abg_error(model) if setpoint is not None else None
    T, E, R0t, R0e, TAU, STA, SEN = (np.empty(n), np.empty((n, 3)), np.empty((n, 4)),
                                     np.empty((n, 4)), np.empty((n, 3)),
                                     np.empty(n, np.uint32), np.empty((n, N_SAMPLE)))
    TR, R3D = np.empty((n, N_TRUTH)), np.empty((n, 4))
    for k in range(n):
        t = t0 + k * Ts
        TR[k] = tr
        truth = split_truth(tr)
        z = sim.sample(truth)
        if inject is not None:
            z, sens.valid = inject(t, z.copy(), valid0)
        z_c[:] = z
        if k == 0:
            lib.gimbal_state_init(st, p, sens)
        if setpoint is None:
            spv["r3d"], spv["omega3d"] = x[6:10], w3d
            STA[k] = lib.gimbal_step(st, p, sens, sp, out)
        else:
            spv["r3d"], spv["omega3d"] = setpoint(t, est)
            err = err_of(truth["r3"], spv["r3d"])[0]
            STA[k] = lib.gimbal_step_est(st, p, sens, sp, out, est)
        lib.gimbal_state_attitude(st, r0_est)
        T[k], E[k], R0t[k], R0e[k], TAU[k], SEN[k] = t, err, truth["r0"], r0_view, tau_view, z
        R3D[k] = spv["r3d"]
        x, tr, w3d, err = step(x, t, TAU[k])
    return EstRun(T, E, R0t, R0e, TAU, STA, SEN, sim.turn_on, TR, R3D)



def run_mekf_offline(model: GimbalModel, sensors: np.ndarray, valid: int, real: str = "double",
                     outputs: bool = False):
    """The generated MEKF alone on a recorded sensor stream (rows of gimbal_sensors' reals);
    returns r_I^0 per sample, or with ``outputs`` every field of gimbal_mekf_output per sample
    (name -> array; "status": the status words)."""
    mod = load_generated(model.params, real)
    ffi, lib = mod.ffi, mod.lib
    p, st = _params(ffi, lib), ffi.new("gimbal_state*")
    sens, out = ffi.new("gimbal_sensors*"), ffi.new("gimbal_mekf_output*")
    z_c, o = reals(ffi, sens, "gimbal_sensors"), reals(ffi, out, "gimbal_mekf_output")
    sens.valid = valid
    rows = np.empty((len(sensors), abi.MEKF_OUTPUT.n_reals()))
    status = np.empty(len(sensors), np.uint32)
    for k, z in enumerate(sensors):
        z_c[:] = z
        if k == 0:
            lib.gimbal_state_init(st, p, sens)
        status[k] = lib.gimbal_mekf_step(st, p, sens, out)
        rows[k] = o
    res = {name: v.T for name, v in abi.MEKF_OUTPUT.split(rows.T).items()}
    res["status"] = status
    return res if outputs else res["r0"]


@dataclass
class IdentRun:
    """A camera identification on the full plant (:func:`run_identification`)."""
    t: np.ndarray            # s
    q: np.ndarray            # rad, true joint angles
    tau: np.ndarray          # N m, commanded
    status: np.ndarray       # GIMBAL_IDENT_* per tick
    rt: np.ndarray           # gimbal_params' controller part after gimbal_ident_finish
    beta: np.ndarray         # the base parameters found
    std: np.ndarray          # their standard deviations
    finish: int              # gimbal_ident_finish's flags
    sensors: np.ndarray      # the samples delivered (gimbal_sensors' reals, raw), per tick
    valid: np.ndarray        # their valid bits


def run_identification(plant: GimbalModel, routine, rt: np.ndarray, scenario: str = "still",
                       seed: int | None = None, n_sub: int = 5, inject=None,
                       duration: float | None = None) -> IdentRun:
    """The identification routine on the plant of ``plant`` (its camera the true one) with
    simulated sensors. ``routine``: start(z, valid, rt), step(z, valid, rt) -> (tau, status),
    finish(rt) -> (rt', beta, std, status) on raw samples (gimbal_sensors' reals and valid
    bits: :class:`gimbalgen.ident_tick.IdentReference`, or :class:`IdentC`); ``rt``
    gimbal_params' controller part (the camera it starts from). ``inject(t, z, valid) -> (z,
    valid)``: what the sensors deliver instead; ``duration``: s, stop there (default: at DONE
    or an abort)."""
    params = plant.params
    Ts = params.controller.Ts
    step, truth_fn = _compiled_real(plant, scenario, n_sub)
    sc = get_scenario(scenario, params.scenario)
    sim = SensorSim(params, seed)
    x = initial_state(plant, sc)
    tr = np.array(truth_fn(x, 0.0, np.zeros(3))[0]).ravel()
    T = duration if duration is not None else total_time(params.identification.record_time)
    n = int(round(T / Ts)) + 1
    t, q, tau_log, sta = np.arange(n) * Ts, np.empty((n, 3)), np.empty((n, 3)), np.empty(n, int)
    sens, val = np.empty((n, N_SAMPLE)), np.empty(n, np.int64)
    stop = abi.flag("GIMBAL_IDENT_DONE") | abi.flag("GIMBAL_IDENT_MOVED") | \
        abi.flag("GIMBAL_IDENT_SENSOR") | abi.flag("GIMBAL_IDENT_TRACKING")
    valid_all = abi.valid_mask(abi.ALL_SENSORS)
    last = n
    for k in range(n):
        z, valid = sim.sample(split_truth(tr)), valid_all
        if inject is not None:
            z, valid = inject(k * Ts, z.copy(), valid)
        if k == 0:
            routine.start(z, valid, rt)
        tau, sta[k] = routine.step(z, valid, rt)
        q[k], tau_log[k], sens[k], val[k] = x[:3], tau, z, valid
        x, tr = (np.array(v).ravel() for v in step(x, k * Ts, tau)[:2])
        if duration is None and sta[k] & stop:
            last = k + 1
            break
    rt_new, beta, std, fin = routine.finish(rt)
    return IdentRun(t[:last], q[:last], tau_log[:last], sta[:last], rt_new, beta, std, fin,
                    sens[:last], val[:last])


class IdentC:
    """The generated gimbal_ident_* through cffi, with :class:`IdentReference`'s interface."""

    def __init__(self, params, real: str = "float"):
        mod = load_generated(params, real)
        self.ffi, self.lib = mod.ffi, mod.lib
        self.st = self.ffi.new("gimbal_ident_state*")
        self.res = self.ffi.new("gimbal_ident_result*")
        self.sens = self.ffi.new("gimbal_sensors*")
        self.out = self.ffi.new("gimbal_ctrl_output*")
        self.p = _params(self.ffi, self.lib)
        self._z = reals(self.ffi, self.sens, "gimbal_sensors")

    def _set(self, z, valid, rt):
        self._z[:] = z
        self.sens.valid = valid
        k = abi.PARAMS.group_offset("controller")
        reals(self.ffi, self.p, "gimbal_params")[k:k + len(rt)] = rt

    def start(self, z, valid, rt) -> int:
        self._set(z, valid, rt)
        return self.lib.gimbal_ident_start(self.st, self.p, self.sens)

    def step(self, z, valid, rt):
        self._set(z, valid, rt)
        status = self.lib.gimbal_ident_step(self.st, self.p, self.sens, self.out)
        return np.array(list(self.out.tau)), int(status)

    def finish(self, rt):
        k = abi.PARAMS.group_offset("controller")
        reals(self.ffi, self.p, "gimbal_params")[k:k + len(rt)] = rt
        status = self.lib.gimbal_ident_finish(self.st, self.p, self.res)
        rv = reals(self.ffi, self.p, "gimbal_params")[k:k + len(rt)].astype(float)
        r = reals(self.ffi, self.res, "gimbal_ident_result").astype(float)
        parts = abi.IDENT_RESULT.split(r)
        nb = self.lib.GIMBAL_IDENT_N_BASE
        return rv, parts["beta"][:nb], parts["std"][:nb], int(status)


class FollowC:
    """The generated gimbal_follow_* through cffi, with :class:`FollowReference`'s interface."""

    def __init__(self, params, real: str = "float", fp=None):
        mod = load_generated(params, real)
        self.ffi, self.lib = mod.ffi, mod.lib
        self.st = self.ffi.new("gimbal_follow_state*")
        self.fp = self.ffi.new("gimbal_follow_params*")
        self.inp = self.ffi.new("gimbal_follow_input*")
        self.sp = self.ffi.new("gimbal_setpoint*")
        self.lib.gimbal_follow_params_default(self.fp)
        if fp is not None:
            self.set_params(fp)
        self._u = reals(self.ffi, self.inp, "gimbal_follow_input")
        self._x = reals(self.ffi, self.st, "gimbal_follow_state")

    def set_params(self, fp) -> None:
        """gimbal_follow_params' real vector."""
        reals(self.ffi, self.fp, "gimbal_follow_params")[:] = fp

    @property
    def state(self) -> np.ndarray:
        return self._x.astype(float)

    @state.setter
    def state(self, x) -> None:
        self._x[:] = x

    def init(self, r3, r0) -> None:
        self._u[abi.FOLLOW_INPUT.slice("r3")] = r3
        self._u[abi.FOLLOW_INPUT.slice("r0")] = r0
        self.lib.gimbal_follow_init(self.st, self.inp)

    def step(self, u: dict, mode: int, command: int = 0):
        self._u[:] = abi.FOLLOW_INPUT.pack(u)
        self.inp.mode, self.inp.command = mode, command
        status = self.lib.gimbal_follow_step(self.st, self.fp, self.inp, self.sp)
        return np.array(list(self.sp.r3d)), np.array(list(self.sp.omega3d)), int(status)
