"""Gimbal parameter files: TOML, validated on load.

The schema (see ``data/koenigseder2017.toml``) is fixed; other tools read it. Every problem in a file
raises :class:`ParamError` naming the dotted key and what is wrong with it, so the CLI can print one
clear line instead of a traceback.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

__all__ = ["ParamError", "Body", "Friction", "Gains", "Controller", "Sensors", "Estimator",
           "Params", "load_params", "default_params_path"]


class ParamError(ValueError):
    """A parameter file is unreadable or violates the schema; ``key`` is the dotted key at fault."""

    def __init__(self, key: str, problem: str, source: str | None = None):
        self.key, self.problem, self.source = key, problem, source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}'{key}': {problem}" if key else f"{where}{problem}")


@dataclass(frozen=True)
class Body:
    """A rigid body: mass [kg], centre of gravity ``com`` [m] and inertia about it [kg m^2], both
    in the coordinates of the frame the body is fixed to."""
    mass: float
    com: np.ndarray
    inertia: np.ndarray


@dataclass(frozen=True)
class Friction:
    """Eq. (17): tau_f,n = viscous_n dq_n + coulomb_n tanh(tanh_shape_n dq_n)."""
    viscous: np.ndarray      # N m s/rad
    coulomb: np.ndarray      # N m
    tanh_shape: np.ndarray   # s/rad


@dataclass(frozen=True)
class Gains:
    """Feedback gains of eq. (22): tau_fb = D(q) (-Lambda1 de_q - Lambda0 e_q)."""
    Lambda0: np.ndarray      # 1/s^2
    Lambda1: np.ndarray      # 1/s


@dataclass(frozen=True)
class Controller:
    Lambda0: np.ndarray
    Lambda1: np.ndarray
    Ts: float                # s
    tuned: Gains | None = None
    # weight of the handle-rotation feedforward (0: eq. 21 as published; docs/controller.md)
    rotational_feedforward: float = 0.0

    @property
    def literal(self) -> Gains:
        return Gains(self.Lambda0, self.Lambda1)


@dataclass(frozen=True)
class Sensors:
    """The simulated sensors: ADIS16480/16485-class IMUs and 18-bit encoders.
    Datasheet units, converted where used."""
    imu0_position: np.ndarray          # m, frame 0, from the joint-axes intersection
    imu3_position: np.ndarray          # m, frame 3
    gyro_arw: float                    # deg/sqrt(h), angle random walk
    gyro_bias_instability: float       # deg/h, modelled as a bias random walk (see sensors.py)
    gyro_turn_on_bias: float           # deg/s, per axis, uniform in +-this, unknown to the filter
    accel_vrw: float                   # m/s/sqrt(h), velocity random walk
    accel_bias_instability: float      # mg, as a random walk
    accel_turn_on_bias: float          # mg, per axis, uniform in +-this
    gyro_range: float                  # deg/s, saturation
    accel_range: float                 # m/s^2, saturation
    encoder_bits: int
    seed: int


@dataclass(frozen=True)
class Estimator:
    """MEKF tuning (docs/mekf.md); runtime fields of gimbal_params."""
    gyro_noise: float          # rad/s/sqrt(Hz)
    gyro_bias_rw: float        # rad/s/sqrt(s)
    accel_noise: float         # m/s^2/sqrt(Hz)
    accel_model_noise: float   # m/s^2/sqrt(Hz), unmodelled acceleration (lever-arm terms)
    handle_position_sigma: float  # m, bound on the handle's excursion (pseudo-measurement)
    accel_inflation: float     # s^2, the bound grows with (accel_inflation * |f - R^T(-g_I)|)^2
    rate_inflation: float      # m s^2, the bound grows with (rate_inflation * |omega|^2)^2
    motion_release_tau: float  # s, the grown bound relaxes with this time constant
    dq_filter_tau: float       # s, time constant of the encoder differentiator
    domega_bandwidth: float    # Hz, bandwidth of the tracking loop estimating domega_0
    init_tilt_sigma: float     # rad
    init_bias_sigma: float     # rad/s
    init_velocity_sigma: float  # m/s


@dataclass(frozen=True)
class Params:
    gravity: float           # m/s^2
    p1: Body
    p2: Body
    p3: Body
    camera: Body
    friction: Friction
    controller: Controller
    tau_max: np.ndarray      # N m
    source: str = "<memory>"
    sensors: Sensors | None = None
    estimator: Estimator | None = None

    @property
    def bodies(self) -> tuple[Body, Body, Body]:
        return (self.p1, self.p2, self.p3)

    @property
    def gains(self) -> Gains:
        """The gains the `proposed` controller uses: the tuned set where the file has one."""
        return self.controller.tuned or self.controller.literal

    def replace(self, **changes) -> "Params":
        return dataclasses.replace(self, **changes)

    def with_camera(self, mass: float | None = None, com=None, inertia=None) -> "Params":
        cam = self.camera
        return self.replace(camera=Body(
            cam.mass if mass is None else float(mass),
            cam.com if com is None else np.asarray(com, float),
            cam.inertia if inertia is None else np.asarray(inertia, float)))


def default_params_path() -> Path:
    return Path(str(resources.files("gimbalgen") / "data" / "koenigseder2017.toml"))


# --- validation -------------------------------------------------------------------------------------

def _number(v, key):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ParamError(key, f"expected a number, got {type(v).__name__} {v!r}")
    if not math.isfinite(v):
        raise ParamError(key, f"must be finite, got {v!r}")
    return float(v)


def _positive(v, key):
    x = _number(v, key)
    if x <= 0:
        raise ParamError(key, f"must be > 0, got {x!r}")
    return x


def _vector(v, key, n=3, positive=False, nonnegative=False):
    if not isinstance(v, list) or len(v) != n:
        got = f"{len(v)} entries" if isinstance(v, list) else type(v).__name__
        raise ParamError(key, f"expected a list of {n} numbers, got {got}")
    out = np.array([_number(x, f"{key}[{i}]") for i, x in enumerate(v)])
    if positive and np.any(out <= 0):
        raise ParamError(key, f"every entry must be > 0, got {v!r}")
    if nonnegative and np.any(out < 0):
        raise ParamError(key, f"every entry must be >= 0, got {v!r}")
    return out


def _inertia(v, key):
    if (not isinstance(v, list) or len(v) != 3
            or not all(isinstance(row, list) and len(row) == 3 for row in v)):
        raise ParamError(key, "expected a 3x3 matrix (a list of three lists of three numbers)")
    J = np.array([[_number(x, f"{key}[{i}][{j}]") for j, x in enumerate(row)]
                  for i, row in enumerate(v)])
    if not np.allclose(J, J.T, rtol=0, atol=1e-12 * max(1.0, np.abs(J).max())):
        raise ParamError(key, "must be symmetric")
    eig = np.linalg.eigvalsh(J)
    if eig[0] <= 0:
        raise ParamError(key, f"must be positive definite (eigenvalues {eig.tolist()})")
    # A physical body's principal moments obey I_a + I_b >= I_c (mass cannot lie beyond its axes).
    tol = 1e-9 * eig.sum()
    if eig[0] + eig[1] < eig[2] - tol:
        raise ParamError(key, f"principal moments {eig.tolist()} break the triangle inequality "
                              "I1 + I2 >= I3: no rigid body has this inertia")
    return J


def _table(v, key, keys_required, keys_optional=()):
    if not isinstance(v, dict):
        raise ParamError(key, f"expected a table, got {type(v).__name__}")
    for k in keys_required:
        if k not in v:
            raise ParamError(f"{key}.{k}" if key else k, "missing")
    allowed = set(keys_required) | set(keys_optional)
    for k in v:
        if k not in allowed:
            raise ParamError(f"{key}.{k}" if key else k,
                             f"unknown key (allowed here: {', '.join(sorted(allowed))})")
    return v


def _body(v, key):
    _table(v, key, ("mass", "com", "inertia"))
    return Body(_positive(v["mass"], f"{key}.mass"), _vector(v["com"], f"{key}.com"),
                _inertia(v["inertia"], f"{key}.inertia"))


def _gains(v, key):
    _table(v, key, ("Lambda0", "Lambda1"))
    return Gains(_vector(v["Lambda0"], f"{key}.Lambda0", positive=True),
                 _vector(v["Lambda1"], f"{key}.Lambda1", positive=True))


SENSOR_KEYS = ("imu0_position", "imu3_position", "gyro_arw", "gyro_bias_instability",
               "gyro_turn_on_bias", "accel_vrw", "accel_bias_instability", "accel_turn_on_bias",
               "gyro_range", "accel_range", "encoder_bits", "seed")
ESTIMATOR_KEYS = tuple(f.name for f in dataclasses.fields(Estimator))


def _sensors(v, key="sensors"):
    _table(v, key, SENSOR_KEYS)
    out = {}
    for k in SENSOR_KEYS:
        if k.endswith("_position"):
            out[k] = _vector(v[k], f"{key}.{k}")
        elif k in ("encoder_bits", "seed"):
            x = v[k]
            if isinstance(x, bool) or not isinstance(x, int) or x < (1 if k == "encoder_bits" else 0):
                raise ParamError(f"{key}.{k}", f"expected a non-negative integer, got {x!r}")
            out[k] = x
        elif k in ("gyro_turn_on_bias", "accel_turn_on_bias"):
            out[k] = _number(v[k], f"{key}.{k}")
            if out[k] < 0:
                raise ParamError(f"{key}.{k}", f"must be >= 0, got {out[k]!r}")
        else:
            out[k] = _positive(v[k], f"{key}.{k}")
    return Sensors(**out)


def _estimator(v, key="estimator"):
    _table(v, key, ESTIMATOR_KEYS)
    out = {}
    for k in ESTIMATOR_KEYS:
        out[k] = (_number(v[k], f"{key}.{k}") if k in ("accel_inflation", "rate_inflation")
                  else _positive(v[k], f"{key}.{k}"))
        if out[k] < 0:
            raise ParamError(f"{key}.{k}", f"must be >= 0, got {out[k]!r}")
    return Estimator(**out)


def params_from_dict(d: dict, source: str = "<memory>") -> Params:
    """Validate a parsed TOML document and build :class:`Params` (raises :class:`ParamError`)."""
    try:
        _table(d, "", ("gravity", "bodies", "camera", "friction", "controller", "actuators"),
               ("sensors", "estimator"))
        bodies = _table(d["bodies"], "bodies", ("p1", "p2", "p3"))
        fr = _table(d["friction"], "friction", ("viscous", "coulomb", "tanh_shape"))
        ctl = _table(d["controller"], "controller", ("Lambda0", "Lambda1", "Ts"),
                     ("tuned", "rotational_feedforward"))
        w_rot = _number(ctl.get("rotational_feedforward", 0.0), "controller.rotational_feedforward")
        if not 0.0 <= w_rot <= 1.0:
            raise ParamError("controller.rotational_feedforward",
                             f"must be a weight in [0, 1], got {w_rot!r}")
        act = _table(d["actuators"], "actuators", ("tau_max",))
        g = Gains(_vector(ctl["Lambda0"], "controller.Lambda0", positive=True),
                  _vector(ctl["Lambda1"], "controller.Lambda1", positive=True))
        est = _estimator(d["estimator"]) if "estimator" in d else None
        Ts = _positive(ctl["Ts"], "controller.Ts")
        # The tracking loop's discrete gains 2 zeta w Ts, (w Ts)^2 stay accurate (and far from
        # the alpha-beta stability bound, about 150 Hz at 1 kHz) below a tenth of the rate.
        if est is not None and est.domega_bandwidth > 0.1 / Ts:
            raise ParamError("estimator.domega_bandwidth",
                             f"must be <= 0.1 / Ts = {0.1 / Ts:g} Hz, got {est.domega_bandwidth!r}")
        return Params(
            gravity=_positive(d["gravity"], "gravity"),
            p1=_body(bodies["p1"], "bodies.p1"),
            p2=_body(bodies["p2"], "bodies.p2"),
            p3=_body(bodies["p3"], "bodies.p3"),
            camera=_body(d["camera"], "camera"),
            friction=Friction(_vector(fr["viscous"], "friction.viscous", nonnegative=True),
                              _vector(fr["coulomb"], "friction.coulomb", nonnegative=True),
                              _vector(fr["tanh_shape"], "friction.tanh_shape", positive=True)),
            controller=Controller(
                g.Lambda0, g.Lambda1, Ts,
                _gains(ctl["tuned"], "controller.tuned") if "tuned" in ctl else None, w_rot),
            tau_max=_vector(act["tau_max"], "actuators.tau_max", positive=True),
            source=source,
            sensors=_sensors(d["sensors"]) if "sensors" in d else None,
            estimator=est)
    except ParamError as e:
        if e.source is None:
            raise ParamError(e.key, e.problem, source) from None
        raise


def load_params(path: str | Path | None = None) -> Params:
    """Load and validate a parameter file (default: the packaged Koenigseder 2017 prototype)."""
    path = Path(path) if path is not None else default_params_path()
    try:
        text = path.read_bytes()
    except OSError as e:
        raise ParamError("", f"cannot read parameter file: {e.strerror}", str(path)) from None
    try:
        doc = tomllib.loads(text.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ParamError("", f"not valid TOML: {e}", str(path)) from None
    return params_from_dict(doc, str(path))
