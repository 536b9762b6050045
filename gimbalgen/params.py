"""Gimbal parameter files: TOML, validated on load.

The schema (see ``data/koenigseder2017.toml``) is fixed; other tools read it. Every problem in a file
raises :class:`ParamError` naming the dotted key and what is wrong with it, so the CLI can print one
clear line instead of a traceback.

Three layers of checks, in this order: the schema (tables, keys, types, vector shapes); the
physical range of each key (:data:`RANGES`, with the unit and the reason next to each bound); and
:func:`check_representable`, which makes sure every value that reaches the generated C or
``gimbal_params`` -- derived ones included -- is a finite, normal number in each target precision,
so that no value silently becomes ``inf`` or ``0`` in the float build.
"""
from __future__ import annotations

import dataclasses
import difflib
import fnmatch
import math
import os
import stat
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from .abi import FOLLOW_RANGES, MAX_ADJUSTMENTS

__all__ = ["ParamError", "Body", "Friction", "Gains", "Controller", "Sensors", "Estimator",
           "Kinematics", "Encoders", "Shot", "PAPER_AXES", "paper_kinematics", "identity_encoders",
           "paper_shot", "AXIS_NAMES", "MIN_AXIS_ANGLE_DEG", "Params", "Range", "RANGES", "MAX_FILE_BYTES", "PRECISIONS", "range_of",
           "check_representable", "params_from_dict", "load_params", "default_params_path"]

# A parameter file is a few kB; anything larger is a mistake (a wrong path, a device, a log), and
# reading it whole could exhaust memory. Files above this are refused after reading at most one
# byte more than the limit.
MAX_FILE_BYTES = 1 << 20        # 1 MiB

# The target precisions of the generated C, by the name `gimbalgen generate --real` takes.
PRECISIONS = {"float": np.float32, "double": np.float64}
_SHOW_CHARS = 60                # longest value shown in a message (a key may hold a huge list)
_KEY_CHARS = 120                # longest key shown in a message (TOML keys have no length limit)


def _one_line(text: str) -> str:
    """``text`` with control characters escaped, so that a message is always one line (a TOML
    key or a file name may hold a newline)."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _clip(text: str, n: int) -> str:
    return text if len(text) <= n else text[:n - 3] + "..."


def _show(v) -> str:
    """A value for a message: plain Python numbers (no ``np.float64(...)``), clipped."""
    if isinstance(v, np.ndarray):
        v = v.tolist()
    elif isinstance(v, np.generic):
        v = v.item()
    return _clip(repr(v), _SHOW_CHARS)


class ParamError(ValueError):
    """A parameter file is unreadable or violates the schema; ``key`` is the dotted key at fault."""

    def __init__(self, key: str, problem: str, source: str | None = None):
        self.key, self.problem, self.source = key, problem, source
        where = f"{source}: " if source else ""
        shown = _clip(str(key), _KEY_CHARS)
        super().__init__(_one_line(f"{where}'{shown}': {problem}" if key else f"{where}{problem}"))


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
    # rad/s: the joint rate at which a large attitude error is taken back (docs/controller.md)
    slew_rate: float = 2.0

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
    # the IMUs' own axes: v_frame = R v_imu (columns: the IMU's x, y, z in frame coordinates);
    # runtime fields of gimbal_params (per-unit calibration)
    imu0_rotation: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))  # frame 0
    imu3_rotation: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))  # frame 3
    # deg, the site's latitude: the Earth's rotation in the simulated gyros and its vertical part
    # in the estimator (gimbal_params.earth_rate_up); 0 where not given
    latitude: float = 0.0


@dataclass(frozen=True)
class Kinematics:
    """[kinematics]: frame n is frame n-1 translated by ``origins[n]`` (frame n-1 coordinates,
    at q = 0) and then turned by q_n about ``axes[n]``. Folded into the generated code."""
    axes: np.ndarray         # (3, 3), row n: unit axis of joint n, frame n-1 (= frame n) coords
    origins: np.ndarray      # (3, 3) m, row n: frame n's origin in frame n-1 coordinates


PAPER_AXES = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])   # y, z, x (eq. 4)


def paper_kinematics() -> Kinematics:
    return Kinematics(PAPER_AXES.copy(), np.zeros((3, 3)))


@dataclass(frozen=True)
class Encoders:
    """[encoders]: q = direction * (reading - zero); runtime fields of gimbal_params."""
    zero: np.ndarray         # rad
    direction: np.ndarray    # +1 or -1 per joint


def identity_encoders() -> Encoders:
    return Encoders(np.zeros(3), np.ones(3))


@dataclass(frozen=True)
class Shot:
    """[scenario]: the shot `gimbalgen simulate` runs on this gimbal (gimbalgen.scenario)."""
    handle_attitude: np.ndarray   # rad, [phi, theta, psi] of eq. (6): the nominal r_I^0
    joints: np.ndarray            # rad, q at the start; the set-point starts at fc(q, r_I^0)
    pan_axis: np.ndarray          # frame-3 unit vectors the camera moves about
    tilt_axis: np.ndarray
    roll_axis: np.ndarray


def paper_shot() -> Shot:
    """The paper's: handle at theta = 90 deg (x0 down), q = 0, pan x3, tilt y3, roll z3."""
    return Shot(np.array([0.0, np.pi / 2, 0.0]), np.zeros(3), np.eye(3)[0], np.eye(3)[1],
                np.eye(3)[2])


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
    warmup_time: float = 0.1   # s, power-up: accelerometers and gyro averaged before READY


@dataclass(frozen=True)
class Identification:
    """[identification]: the excitation of the camera identification (gimbalgen.ident_tick): every
    joint within center +- amplitude."""
    center: np.ndarray         # rad, the excitation's centre per joint
    amplitude: np.ndarray      # rad, its half-width per joint
    record_time: float = 20.0  # s, recorded (the routine takes ident_tick.total_time of it)


IDENT_AMPLITUDE = math.radians(30.0)   # rad, the default half-width


@dataclass(frozen=True)
class Follow:
    """[follow]: the set-point generator (gimbalgen.follow, docs/follow.md). The camera's axes
    are folded into the code; the rest are the defaults of gimbal_follow_params. Per axis in the
    order yaw, pitch, roll; angles in rad."""
    line_of_sight: np.ndarray | None = None   # frame-3 unit vector (None: the shot's roll axis)
    up: np.ndarray | None = None              # frame-3 unit vector, up on a level camera
    tau: np.ndarray = dataclasses.field(default_factory=lambda: np.array([0.3, 0.3, 0.3]))
    deadband: np.ndarray = dataclasses.field(
        default_factory=lambda: np.radians([0.25, 0.25, 0.25]))
    expo: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    rate_max: np.ndarray = dataclasses.field(
        default_factory=lambda: np.radians([180.0, 120.0, 90.0]))
    accel_max: np.ndarray = dataclasses.field(
        default_factory=lambda: np.radians([400.0, 400.0, 400.0]))
    joystick_rate: np.ndarray = dataclasses.field(
        default_factory=lambda: np.radians([60.0, 45.0, 30.0]))
    joystick_expo: np.ndarray = dataclasses.field(default_factory=lambda: np.full(3, 0.3))
    joystick_deadband: np.ndarray = dataclasses.field(default_factory=lambda: np.full(3, 0.05))
    external_tau: float = 0.1                 # s
    timeout: float = 1.0                      # s
    pitch_limits: np.ndarray = dataclasses.field(
        default_factory=lambda: np.radians([-90.0, 45.0]))
    stored_pose: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))


@dataclass(frozen=True)
class Adjustment:
    """[balance.<name>]: a slide of the gimbal (gimbalgen.balance). ``frame`` 3 moves the
    camera on its plate, 2 the tilt assembly (link 3 and the camera) against link 2, 1 the roll
    assembly (links 2, 3, camera) against link 1, along ``direction`` (that frame's axes)."""
    name: str
    frame: int
    direction: np.ndarray
    plus: str = "+"            # what a positive displacement is called ("forward")
    minus: str = "-"           # and a negative one ("back")


def default_balance() -> tuple[Adjustment, ...]:
    """Without [balance]: the camera slid along each axis of frame 3."""
    return tuple(Adjustment(f"camera along {c}3", 3, np.eye(3)[i], f"+{c}3", f"-{c}3")
                 for i, c in enumerate("xyz"))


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
    kinematics: Kinematics = dataclasses.field(default_factory=paper_kinematics)
    encoders: Encoders = dataclasses.field(default_factory=identity_encoders)
    scenario: Shot = dataclasses.field(default_factory=paper_shot)
    ident: Identification | None = None
    balance: tuple = dataclasses.field(default_factory=default_balance)
    follow: Follow = dataclasses.field(default_factory=Follow)

    @property
    def identification(self) -> Identification:
        """The file's [identification], or its defaults: about the shot's start joints, +-30 deg."""
        return self.ident or Identification(np.asarray(self.scenario.joints, float),
                                            np.full(3, IDENT_AMPLITUDE))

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


# --- physical ranges --------------------------------------------------------------------------------

@dataclass(frozen=True)
class Range:
    """The physical range of one key (of each entry, for vectors and matrices)."""
    lo: float
    hi: float
    unit: str
    why: str
    lo_open: bool = False       # lo itself excluded
    hi_open: bool = False       # hi itself excluded
    integer: bool = False       # an integer key (no floats, no booleans)

    def __contains__(self, x) -> bool:
        above = x > self.lo if self.lo_open else x >= self.lo
        below = x < self.hi if self.hi_open else x <= self.hi
        return above and below

    def interval(self) -> str:
        fmt = (lambda v: str(int(v))) if self.integer else (lambda v: f"{v:g}")
        return (f"{'(' if self.lo_open else '['}{fmt(self.lo)}, {fmt(self.hi)}"
                f"{')' if self.hi_open else ']'}{' ' + self.unit if self.unit else ''}")


# Generous bounds for a handheld or drone camera gimbal: wide enough for any real one (tiny
# sensor gimbals to cinema rigs, consumer MEMS to navigation-grade IMUs), narrow enough that
# a typo of a few orders of magnitude, or a value that no float holds, is caught on load.
# Keys are fnmatch patterns of the dotted key; a vector's or matrix's entries share its range.
_MASS = Range(1e-4, 100.0, "kg", "0.1 g, lighter than any camera mount, to a 100 kg rig")
_COM = Range(-2.0, 2.0, "m", "a centre of gravity within 2 m of its frame's origin")
_INERTIA = Range(-100.0, 100.0, "kg m^2", "above a 100 kg, 2 m cube (67)")
_GAIN = "far beyond the bandwidth of any gimbal's mechanics"
_TAU = Range(1e-4, 1e3, "s", "time constants from 0.1 ms to 17 min")
# [follow] key -> (gimbal_follow_params field, unit, why): the ranges are the C's (abi)
_FOLLOW_KEYS = {
    "tau": ("follow_tau", "s", "from 10 ms (ten ticks) to 17 min"),
    "deadband": ("deadband", "deg", "a follow that waits at most 30 deg"),
    "expo": ("expo", "", "0 linear, 1 cubic"),
    "rate_max": ("rate_max", "deg/s", "up to the fastest gimbal motors' reach"),
    "accel_max": ("accel_max", "deg/s^2", "at most 0.5 deg/s per 1 ms tick: every switch "
                  "bumpless"),
    "joystick_rate": ("joy_rate", "deg/s", "the full stick's rate"),
    "joystick_expo": ("joy_expo", "", "0 linear, 1 cubic"),
    "joystick_deadband": ("joy_deadband", "", "of the full stick"),
    "external_tau": ("ext_tau", "s", "from 10 ms (ten ticks) to 17 min"),
    "timeout": ("timeout", "s", "from a 20 Hz stream's gap to a minute"),
    "pitch_limits": ("pitch_limits", "deg", "the camera's pitch over the horizon"),
    "stored_pose": ("stored_pose", "deg", "yaw from the handle's heading, pitch, roll"),
}
RANGES: dict[str, Range] = {
    "gravity": Range(0.0, 100.0, "m/s^2", "any planet or moon; Jupiter's is 25", lo_open=True),
    "bodies.*.mass": _MASS, "camera.mass": _MASS,
    "bodies.*.com": _COM, "camera.com": _COM,
    "bodies.*.inertia": _INERTIA, "camera.inertia": _INERTIA,
    "friction.viscous": Range(0.0, 100.0, "N m s/rad", "gimbal bearings: ~1e-3"),
    "friction.coulomb": Range(0.0, 100.0, "N m", "100 N m is a seized joint"),
    "friction.tanh_shape": Range(0.0, 1e5, "s/rad", "a sign smoothed over at least 10 urad/s",
                                 lo_open=True),
    "controller.Lambda0": Range(0.0, 1e9, "1/s^2", _GAIN, lo_open=True),
    "controller.Lambda1": Range(0.0, 1e9, "1/s", _GAIN, lo_open=True),
    "controller.tuned.Lambda0": Range(0.0, 1e9, "1/s^2", _GAIN, lo_open=True),
    "controller.tuned.Lambda1": Range(0.0, 1e9, "1/s", _GAIN, lo_open=True),
    "controller.Ts": Range(1e-6, 1.0, "s", "control rates from 1 Hz to 1 MHz"),
    "controller.rotational_feedforward": Range(0.0, 1.0, "", "a weight"),
    "controller.slew_rate": Range(0.0, 1e6, "rad/s", "a joint rate (1e6: the linear law of eq. "
                                  "22 at any error)", lo_open=True),
    "actuators.tau_max": Range(1e-6, 1e3, "N m", "1 uN m, a micro gimbal, to 1 kN m"),
    "sensors.imu?_position": Range(-2.0, 2.0, "m", "an IMU within 2 m of its frame's origin"),
    "sensors.imu?_rotation": Range(-1.000001, 1.000001, "", "a rotation matrix's entries, "
                                   "orthonormal within 1e-6"),
    "kinematics.axes": Range(-1.000001, 1.000001, "", "a unit vector's entries (normalised "
                             "within 1e-6)"),
    "kinematics.origins": Range(-2.0, 2.0, "m", "a joint within 2 m of the one before"),
    "encoders.zero": Range(-2 * math.pi, 2 * math.pi, "rad", "within a turn either way"),
    "encoders.direction": Range(-1, 1, "", "+1 or -1 (the encoder counts with or against q)",
                                integer=True),
    "scenario.handle_attitude": Range(-360.0, 360.0, "deg", "Euler angles of eq. (6)"),
    "scenario.joints": Range(-math.pi, math.pi, "rad", "a turn"),
    "balance.*.frame": Range(1, 3, "", "the frame the slide moves in: 3 the camera, 2 the tilt "
                             "assembly, 1 the roll assembly", integer=True),
    "balance.*.direction": Range(-1.000001, 1.000001, "", "a unit vector's entries (normalised "
                                 "within 1e-6)"),
    "identification.center": Range(-180.0, 180.0, "deg", "a turn either way"),
    "identification.amplitude": Range(0.0, 180.0, "deg", "up to a whole turn's sweep",
                                      lo_open=True),
    "identification.record_time": Range(5.0, 24.0, "s", "long enough for the slowest harmonic, "
                                        "short enough for the routine's 30 s"),
    **{f"follow.{k}": Range(*(np.array(FOLLOW_RANGES[f]) * (180 / math.pi if u.startswith("deg")
                                                          else 1.0)), u, why)
       for k, (f, u, why) in _FOLLOW_KEYS.items()},
    "follow.*": Range(-1.000001, 1.000001, "", "a unit vector's entries (normalised "
                      "within 1e-6)"),
    "scenario.*_axis": Range(-1.000001, 1.000001, "", "a unit vector's entries (normalised "
                             "within 1e-6)"),
    # Simulation only, in datasheet units; from strategic-grade IMUs to the noisiest MEMS.
    "sensors.gyro_arw": Range(1e-5, 100.0, "deg/sqrt(h)", "strategic grade 1e-4, MEMS ~0.2-5"),
    "sensors.gyro_bias_instability": Range(1e-5, 1e4, "deg/h",
                                           "strategic grade 1e-4, consumer MEMS up to ~1e3"),
    "sensors.gyro_turn_on_bias": Range(0.0, 100.0, "deg/s", "consumer MEMS: up to +-20"),
    "sensors.accel_vrw": Range(1e-6, 100.0, "m/s/sqrt(h)", "navigation grade 3e-3, MEMS ~0.2"),
    "sensors.accel_bias_instability": Range(1e-6, 100.0, "mg", "1e-9 g to 0.1 g"),
    "sensors.accel_turn_on_bias": Range(0.0, 1e3, "mg", "consumer MEMS: up to ~100"),
    "sensors.gyro_range": Range(0.0, 1e5, "deg/s", "MEMS full scales are <= 4000",
                                lo_open=True),
    "sensors.accel_range": Range(0.0, 1e4, "m/s^2", "1000 g; MEMS full scales are <= 400 g",
                                 lo_open=True),
    "sensors.encoder_bits": Range(1, 32, "bits/rev", "the finest absolute encoders have ~30",
                                  integer=True),
    "sensors.latitude": Range(-90.0, 90.0, "deg", "a latitude"),
    "sensors.seed": Range(0, 2 ** 63, "", "a signed 64-bit integer, as other readers store it",
                          hi_open=True, integer=True),
    # [estimator]: the lower bounds of the noise densities and sigmas lie far below any real
    # sensor and keep their squares (the filter works with variances) normal floats.
    "estimator.gyro_noise": Range(1e-9, 1.0, "rad/s/sqrt(Hz)",
                                  "strategic grade 3e-8, consumer MEMS ~3e-4"),
    "estimator.gyro_bias_rw": Range(1e-10, 1.0, "rad/s/sqrt(s)", "below a navigation-grade drift, up to 57 deg/s/sqrt(s)"),
    "estimator.accel_noise": Range(1e-8, 10.0, "m/s^2/sqrt(Hz)",
                                   "navigation grade 1e-5, consumer MEMS ~4e-3"),
    "estimator.accel_model_noise": Range(1e-8, 100.0, "m/s^2/sqrt(Hz)",
                                         "up to a 10 g/sqrt(Hz) unmodelled acceleration"),
    "estimator.handle_position_sigma": Range(1e-6, 1e3, "m", "1 um to 1 km"),
    "estimator.accel_inflation": Range(0.0, 1e3, "s^2", "0 disables the growth"),
    "estimator.rate_inflation": Range(0.0, 1e3, "m s^2", "0 disables the growth"),
    "estimator.motion_release_tau": _TAU,
    "estimator.dq_filter_tau": _TAU,
    "estimator.domega_bandwidth": Range(1e-3, 1e5, "Hz", "also <= 0.1 / Ts, checked apart"),
    "estimator.init_tilt_sigma": Range(1e-6, math.pi, "rad", "a tilt is at most pi"),
    "estimator.init_bias_sigma": Range(1e-9, 10.0, "rad/s", "up to 570 deg/s"),
    "estimator.init_velocity_sigma": Range(1e-6, 100.0, "m/s", "up to 360 km/h"),
    "estimator.warmup_time": Range(1e-3, 60.0, "s", "at least a tick, at most a minute"),
}
# A principal moment below this is no body that carries a camera (a 0.1 g, 8 mm cube has 1e-9),
# and keeps the mass matrix far from singular in float.
MIN_PRINCIPAL_MOMENT = 1e-9     # kg m^2


def range_of(key: str) -> Range:
    """The :class:`Range` of a dotted key (an index such as ``[1]`` or ``[0][2]`` is dropped)."""
    base = key.split("[", 1)[0]
    for pattern, r in RANGES.items():
        if fnmatch.fnmatchcase(base, pattern):
            return r
    raise KeyError(f"no physical range for {key!r}")


def _in_range(x, key: str):
    r = range_of(key)
    if x not in r:
        raise ParamError(key, f"must lie in {r.interval()} ({r.why}), got {_show(x)}")
    return x



def ranges_table() -> list[str]:
    """RANGES as markdown table rows (docs/parameters.md holds them; a test keeps them equal)."""
    return ["| key | range | why |", "|---|---|---|"] + [
        f"| `{k}` | {r.interval()} | {r.why} |" for k, r in RANGES.items()]

# --- validation -------------------------------------------------------------------------------------

def _number(v, key):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ParamError(key, f"expected a number, got {type(v).__name__} {_show(v)}")
    try:
        x = float(v)
    except OverflowError:           # an integer beyond the range of a double
        raise ParamError(key, f"must be finite (beyond the range of a double), got {_show(v)}"
                         ) from None
    if not math.isfinite(x):
        raise ParamError(key, f"must be finite, got {v!r}")
    return x


def _positive(v, key):
    x = _number(v, key)
    if x <= 0:
        raise ParamError(key, f"must be > 0, got {x!r}")
    return x


def _scalar(v, key, sign=None):
    """A number; ``sign`` "positive" or "nonnegative" keeps those rules' messages; then its
    physical range."""
    x = _positive(v, key) if sign == "positive" else _number(v, key)
    if sign == "nonnegative" and x < 0:
        raise ParamError(key, f"must be >= 0, got {x!r}")
    return _in_range(x, key)


def _integer(v, key):
    r = range_of(key)
    if isinstance(v, bool) or not isinstance(v, int) or v not in r:
        raise ParamError(key, f"expected an integer in {r.interval()} ({r.why}), got {_show(v)}")
    return v


def _vector(v, key, n=3, positive=False, nonnegative=False):
    if not isinstance(v, list) or len(v) != n:
        got = f"{len(v)} entries" if isinstance(v, list) else type(v).__name__
        raise ParamError(key, f"expected a list of {n} numbers, got {got}")
    out = np.array([_number(x, f"{key}[{i}]") for i, x in enumerate(v)])
    if positive and np.any(out <= 0):
        raise ParamError(key, f"every entry must be > 0, got {_show(v)}")
    if nonnegative and np.any(out < 0):
        raise ParamError(key, f"every entry must be >= 0, got {_show(v)}")
    for i, x in enumerate(out):
        _in_range(float(x), f"{key}[{i}]")
    return out


def _inertia(v, key):
    if (not isinstance(v, list) or len(v) != 3
            or not all(isinstance(row, list) and len(row) == 3 for row in v)):
        raise ParamError(key, "expected a 3x3 matrix (a list of three lists of three numbers)")
    J = np.array([[_in_range(_number(x, f"{key}[{i}][{j}]"), f"{key}[{i}][{j}]")
                   for j, x in enumerate(row)] for i, row in enumerate(v)])
    if not np.allclose(J, J.T, rtol=0, atol=1e-12 * max(1.0, np.abs(J).max())):
        raise ParamError(key, "must be symmetric")
    eig = np.linalg.eigvalsh(J)
    if eig[0] <= 0:
        raise ParamError(key, f"must be positive definite (eigenvalues {eig.tolist()})")
    if eig[0] < MIN_PRINCIPAL_MOMENT:
        raise ParamError(key, f"smallest principal moment must be >= {MIN_PRINCIPAL_MOMENT:g} "
                              f"kg m^2 (no body that carries a camera is smaller), "
                              f"got {eig[0]:g}")
    # A physical body's principal moments obey I_a + I_b >= I_c (mass cannot lie beyond its axes).
    tol = 1e-9 * eig.sum()
    if eig[0] + eig[1] < eig[2] - tol:
        raise ParamError(key, f"principal moments {eig.tolist()} break the triangle inequality "
                              "I1 + I2 >= I3: no rigid body has this inertia")
    return J


def _table(v, key, keys_required, keys_optional=()):
    if not isinstance(v, dict):
        raise ParamError(key, f"expected a table, got {type(v).__name__}")
    allowed = set(keys_required) | set(keys_optional)
    # unknown keys first: a misspelt required key is named as the user wrote it
    for k in v:
        if k not in allowed:
            near = difflib.get_close_matches(str(k), sorted(allowed), n=1)
            hint = f"did you mean {near[0]!r}? " if near else ""
            raise ParamError(f"{key}.{k}" if key else k,
                             f"unknown key ({hint}allowed here: {', '.join(sorted(allowed))})")
    for k in keys_required:
        if k not in v:
            raise ParamError(f"{key}.{k}" if key else k, "missing")
    return v


def _body(v, key):
    _table(v, key, ("mass", "com", "inertia"))
    return Body(_scalar(v["mass"], f"{key}.mass", "positive"), _vector(v["com"], f"{key}.com"),
                _inertia(v["inertia"], f"{key}.inertia"))


def _gains(v, key):
    _table(v, key, ("Lambda0", "Lambda1"))
    return Gains(_vector(v["Lambda0"], f"{key}.Lambda0", positive=True),
                 _vector(v["Lambda1"], f"{key}.Lambda1", positive=True))


# --- kinematics, calibration, the shot ---------------------------------------------------------------

AXIS_NAMES = {f"{sign}{c}": (-1.0 if sign == "-" else 1.0) * np.eye(3)[i] + 0.0
              for i, c in enumerate("xyz") for sign in ("", "+", "-")}
UNIT_TOL = 1e-6                 # |axis| and R^T R - 1 within this are normalised, else an error
# Consecutive joint axes are at a fixed angle (axis n has the same coordinates in frames n-1
# and n); below this the gimbal would be in gimbal lock everywhere.
MIN_AXIS_ANGLE_DEG = 5.0
_SNAP = 1e-12                   # entries below this after normalisation are exactly 0


def _snap(a: np.ndarray) -> np.ndarray:
    """Tiny entries to 0, so that [6e-17, 1, 0] is the axis "y" (and prints as it)."""
    a = np.where(np.abs(a) < _SNAP, 0.0, a)
    return a + 0.0                  # no -0.0


def _axis(v, key):
    """A unit vector: a name ("x", "-y", "+z") or three numbers of norm 1 within UNIT_TOL."""
    if isinstance(v, str):
        if v.strip().lower() not in AXIS_NAMES:
            raise ParamError(key, f"expected an axis name ({', '.join(AXIS_NAMES)}) or three "
                                  f"numbers, got {_show(v)}")
        return AXIS_NAMES[v.strip().lower()].copy()
    a = _vector(v, key)
    n = float(np.linalg.norm(a))
    if abs(n - 1.0) > UNIT_TOL:
        raise ParamError(key, f"must be a unit vector (|a| = 1 within {UNIT_TOL:g}), "
                              f"got |a| = {n:.9g}")
    return _snap(a / n)


def _three(v, key, what):
    if not isinstance(v, list) or len(v) != 3:
        got = f"{len(v)} entries" if isinstance(v, list) else type(v).__name__
        raise ParamError(key, f"expected a list of three {what}, got {got}")
    return v


def _rotation(v, key):
    """A rotation matrix R (v_frame = R v_imu): three axis names (the IMU's own x, y, z in frame
    coordinates, i.e. the columns) or a 3x3 matrix (rows), orthonormal within UNIT_TOL, det +1."""
    _three(v, key, "axis names or a 3x3 matrix")
    if all(isinstance(x, str) for x in v):
        R = np.column_stack([_axis(x, f"{key}[{i}]") for i, x in enumerate(v)])
    elif all(isinstance(x, list) for x in v):
        R = np.array([_vector(row, f"{key}[{i}]") for i, row in enumerate(v)])
    else:
        raise ParamError(key, "expected three axis names or a 3x3 matrix (three lists of three "
                              "numbers)")
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > UNIT_TOL:
        raise ParamError(key, f"must be orthonormal (R^T R = 1 within {UNIT_TOL:g}), off by "
                              f"{err:.3g}: the axes are not three perpendicular unit vectors")
    if np.linalg.det(R) < 0:
        raise ParamError(key, "must have determinant +1 (a rotation), got -1: a mirror image "
                              "(left-handed axes)")
    U, _, Vt = np.linalg.svd(R)
    return _snap(U @ Vt)             # the nearest rotation


def _kinematics(v, key="kinematics") -> Kinematics:
    _table(v, key, (), ("axes", "origins"))
    axes = (np.array([_axis(a, f"{key}.axes[{i}]")
                      for i, a in enumerate(_three(v["axes"], f"{key}.axes", "axes"))])
            if "axes" in v else PAPER_AXES.copy())
    for n in range(2):
        s = float(np.linalg.norm(np.cross(axes[n], axes[n + 1])))
        ang = math.degrees(math.asin(min(s, 1.0)))
        if ang < MIN_AXIS_ANGLE_DEG:
            raise ParamError(f"{key}.axes", f"joint axes {n + 1} and {n + 2} must not be parallel "
                                            f"(at least {MIN_AXIS_ANGLE_DEG:g} deg apart), got "
                                            f"{ang:.3g} deg: the gimbal would be locked "
                                            "everywhere")
    origins = (np.array([_vector(o, f"{key}.origins[{i}]") for i, o in
                         enumerate(_three(v["origins"], f"{key}.origins", "vectors"))])
               if "origins" in v else np.zeros((3, 3)))
    return Kinematics(axes, origins)


def _direction(v, key):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or v not in (1, -1):
        raise ParamError(key, f"must be +1 or -1 (the encoder counts with or against q), "
                              f"got {_show(v)}")
    return float(v)


def _encoders(v, key="encoders") -> Encoders:
    _table(v, key, (), ("zero", "direction"))
    zero = _vector(v["zero"], f"{key}.zero") if "zero" in v else np.zeros(3)
    if "direction" in v:
        d = _three(v["direction"], f"{key}.direction", "signs")
        direction = np.array([_direction(x, f"{key}.direction[{i}]") for i, x in enumerate(d)])
    else:
        direction = np.ones(3)
    return Encoders(zero, direction)


def _shot(v, key="scenario") -> Shot:
    names = ("pan_axis", "tilt_axis", "roll_axis")
    _table(v, key, (), ("handle_attitude", "joints") + names)
    base = paper_shot()
    att = (np.radians(_vector(v["handle_attitude"], f"{key}.handle_attitude"))
           if "handle_attitude" in v else base.handle_attitude)
    joints = _vector(v["joints"], f"{key}.joints") if "joints" in v else base.joints
    axes = {n: _axis(v[n], f"{key}.{n}") if n in v else getattr(base, n) for n in names}
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            if abs(float(axes[a] @ axes[b])) > UNIT_TOL:
                raise ParamError(f"{key}.{b}", f"must be perpendicular to {key}.{a} (the camera "
                                               f"axes of the shot), got cos = "
                                               f"{float(axes[a] @ axes[b]):.3g}")
    return Shot(att, joints, **axes)


def _identification(v, shot: Shot, key="identification") -> Identification:
    _table(v, key, (), ("center", "amplitude", "record_time"))
    centre = (np.radians(_vector(v["center"], f"{key}.center")) if "center" in v
              else np.asarray(shot.joints, float))
    amp = (np.radians(_vector(v["amplitude"], f"{key}.amplitude")) if "amplitude" in v
           else np.full(3, IDENT_AMPLITUDE))
    rec = (_scalar(v["record_time"], f"{key}.record_time") if "record_time" in v
           else Identification.record_time)
    return Identification(centre, amp, rec)


_TEXT_OK = set(" !#$%&'()+,-.0123456789:;<=>?@ABCDEFGHIJKLMNOPQRSTUVWXYZ[]^_abcdefghijklmnopqrstuvwxyz{|}~")


_FOLLOW_DEG = ("deadband", "rate_max", "accel_max", "joystick_rate", "pitch_limits",
               "stored_pose")


def _follow(v, key="follow") -> Follow:
    vectors = ("tau", "deadband", "expo", "rate_max", "accel_max", "joystick_rate",
               "joystick_expo", "joystick_deadband", "pitch_limits", "stored_pose")
    scalars = ("external_tau", "timeout")
    _table(v, key, (), ("line_of_sight", "up") + vectors + scalars)
    base, out = Follow(), {}
    for n in ("line_of_sight", "up"):
        out[n] = _axis(v[n], f"{key}.{n}") if n in v else None
    if (out["line_of_sight"] is None) != (out["up"] is None):
        raise ParamError(f"{key}.{'up' if out['up'] is None else 'line_of_sight'}",
                         "line_of_sight and up go together (the camera's axes, frame 3)")
    if out["up"] is not None and abs(float(out["up"] @ out["line_of_sight"])) > UNIT_TOL:
        raise ParamError(f"{key}.up", f"must be perpendicular to {key}.line_of_sight, got cos = "
                                      f"{float(out['up'] @ out['line_of_sight']):.3g}")
    for n in vectors:
        if n not in v:
            out[n] = getattr(base, n)
            continue
        x = _vector(v[n], f"{key}.{n}", 2 if n == "pitch_limits" else 3)
        out[n] = np.radians(x) if n in _FOLLOW_DEG else x
    for n in scalars:
        out[n] = _scalar(v[n], f"{key}.{n}", "positive") if n in v else getattr(base, n)
    if not out["pitch_limits"][0] < out["pitch_limits"][1]:
        raise ParamError(f"{key}.pitch_limits", "the lower limit must lie below the upper, got "
                                                f"{_show(v['pitch_limits'])}")
    return Follow(**out)


def _text(v, key) -> str:
    """A short label for a display and for gimbal.h: printable ASCII, no quote or backslash."""
    if not isinstance(v, str) or not v.strip() or len(v) > 60 or not set(v) <= _TEXT_OK:
        raise ParamError(key, f"expected a short text (1-60 printable ASCII characters, no quote, "
                              f"backslash or asterisk), got {_show(v)}")
    return v


def _balance(v, key="balance") -> tuple[Adjustment, ...]:
    if not isinstance(v, dict) or not v:
        raise ParamError(key, "expected a table of adjustments ([balance.<name>] with frame, "
                              "direction)")
    if len(v) > MAX_ADJUSTMENTS:
        raise ParamError(key, f"at most {MAX_ADJUSTMENTS} adjustments, got {len(v)}")
    out = []
    for name, a in v.items():
        k = f"{key}.{name}"
        _table(a, k, ("frame", "direction"), ("label", "plus", "minus"))
        texts = {t: _text(a[t], f"{k}.{t}") for t in ("label", "plus", "minus") if t in a}
        out.append(Adjustment(texts.get("label", _text(name, k)),
                              _integer(a["frame"], f"{k}.frame"),
                              _axis(a["direction"], f"{k}.direction"), texts.get("plus", "+"),
                              texts.get("minus", "-")))
    return tuple(out)


SENSOR_KEYS = ("imu0_position", "imu3_position", "gyro_arw", "gyro_bias_instability",
               "gyro_turn_on_bias", "accel_vrw", "accel_bias_instability", "accel_turn_on_bias",
               "gyro_range", "accel_range", "encoder_bits", "seed")
ESTIMATOR_KEYS = tuple(f.name for f in dataclasses.fields(Estimator))
ESTIMATOR_OPTIONAL = ("warmup_time",)
ESTIMATOR_REQUIRED = tuple(k for k in ESTIMATOR_KEYS if k not in ESTIMATOR_OPTIONAL)


SENSOR_OPTIONAL = ("imu0_rotation", "imu3_rotation")


def _sensors(v, key="sensors"):
    _table(v, key, SENSOR_KEYS, SENSOR_OPTIONAL + ("latitude",))
    out = {k: _rotation(v[k], f"{key}.{k}") for k in SENSOR_OPTIONAL if k in v}
    if "latitude" in v:
        out["latitude"] = _scalar(v["latitude"], f"{key}.latitude")
    for k in SENSOR_KEYS:
        if k.endswith("_position"):
            out[k] = _vector(v[k], f"{key}.{k}")
        elif k in ("encoder_bits", "seed"):
            out[k] = _integer(v[k], f"{key}.{k}")
        elif k in ("gyro_turn_on_bias", "accel_turn_on_bias"):
            out[k] = _scalar(v[k], f"{key}.{k}", "nonnegative")
        else:
            out[k] = _scalar(v[k], f"{key}.{k}", "positive")
    return Sensors(**out)


def _estimator(v, key="estimator"):
    _table(v, key, ESTIMATOR_REQUIRED, ESTIMATOR_OPTIONAL)
    out = {}
    for k in ESTIMATOR_KEYS:
        if k not in v:
            continue
        sign = "nonnegative" if k in ("accel_inflation", "rate_inflation") else "positive"
        out[k] = _scalar(v[k], f"{key}.{k}", sign)
    return Estimator(**out)


# --- what each precision can represent --------------------------------------------------------------

def _code_values(p: Params) -> list[tuple[str | None, tuple]]:
    """Every value that reaches the generated C (folded constants) or ``gimbal_params``
    (runtime defaults), as (what, factors): ``what`` None for a key's own value, else the name of
    a derived value that is the product of its factors, each (key or None for a constant,
    the key's value as written, this factor's value). The products are those of the model's
    folded constants (m c, m c c, g m c, ...) and of the estimator's variances."""
    out = []

    def own(key, x):
        out.append((None, ((key, float(x), float(x)),)))

    def vec(key, xs):
        for i, x in enumerate(np.ravel(xs)):
            own(f"{key}[{i}]" if np.ndim(xs) == 1 else f"{key}[{i // 3}][{i % 3}]", x)

    g, Ts = ("gravity", p.gravity, p.gravity), ("controller.Ts", p.controller.Ts, p.controller.Ts)
    own(*g[:2])
    for name, b in (("bodies.p1", p.p1), ("bodies.p2", p.p2), ("bodies.p3", p.p3),
                    ("camera", p.camera)):
        m = (f"{name}.mass", b.mass, b.mass)
        c = [(f"{name}.com[{i}]", float(x), float(x)) for i, x in enumerate(b.com)]
        own(*m[:2])
        vec(f"{name}.com", b.com)
        vec(f"{name}.inertia", b.inertia)
        out.append(("gravity * mass", (g, m)))
        for i in range(3):
            out.append((f"mass * com[{i}]", (m, c[i])))
            out.append((f"gravity * mass * com[{i}]", (g, m, c[i])))
            for j in range(i, 3):
                out.append((f"mass * com[{i}] * com[{j}]", (m, c[i], c[j])))
    out += _kinematics_values(p, g)
    for name in ("viscous", "coulomb", "tanh_shape"):
        vec(f"friction.{name}", getattr(p.friction, name))
    vec("controller.Lambda0", p.controller.Lambda0)
    vec("controller.Lambda1", p.controller.Lambda1)
    if p.controller.tuned is not None:
        vec("controller.tuned.Lambda0", p.controller.tuned.Lambda0)
        vec("controller.tuned.Lambda1", p.controller.tuned.Lambda1)
    own(*Ts[:2])
    own("controller.rotational_feedforward", p.controller.rotational_feedforward)
    own("controller.slew_rate", p.controller.slew_rate)
    out += [("1 / Ts", (("controller.Ts", Ts[1], 1 / Ts[1]),)),
            ("Ts ** 2 / 12", (Ts, Ts, (None, 1 / 12, 1 / 12))), ("gravity * Ts", (g, Ts))]
    vec("actuators.tau_max", p.tau_max)
    if p.sensors is not None:
        out += _sensor_values(p.sensors, Ts)
    if p.estimator is not None:
        out += _estimator_values(p.estimator, Ts)
    return out


def _kinematics_values(p: Params, g) -> list:
    """The joint axes and origins (folded into the code) with the products the model forms of an
    origin and a body beyond it (m o, g m o, m o o'), and the encoder zeros."""
    out = []
    k = p.kinematics
    for name, arr in (("kinematics.axes", k.axes), ("kinematics.origins", k.origins)):
        for i, row in enumerate(arr):
            for j, x in enumerate(row):
                out.append((None, ((f"{name}[{i}][{j}]", float(x), float(x)),)))
    offs = [(f"kinematics.origins[{i}][{j}]", float(x), float(x))
            for i, row in enumerate(k.origins) for j, x in enumerate(row) if x != 0]
    for b_name, b in (("bodies.p1", p.p1), ("bodies.p2", p.p2), ("bodies.p3", p.p3),
                      ("camera", p.camera)):
        m = (f"{b_name}.mass", b.mass, b.mass)
        for o in offs:
            out.append(("mass * origin", (m, o)))
            out.append(("gravity * mass * origin", (g, m, o)))
            out += [("mass * origin * origin", (m, o, o2)) for o2 in offs]
    out += [(None, ((f"encoders.zero[{i}]", float(x), float(x)),))
            for i, x in enumerate(p.encoders.zero)]
    return out


def _sensor_values(s: Sensors, Ts) -> list:
    """The sensors' part of gimbal_params: positions, full scales (the gyro's in rad/s) and the
    encoder resolution 2 pi / 2^bits, with the quantisation variance the filter derives from it."""
    out = [(None, ((f"sensors.{k}[{i}]", float(x), float(x)),))
           for k in ("imu0_position", "imu3_position") for i, x in enumerate(getattr(s, k))]
    out += [(None, ((f"sensors.{k}[{i // 3}][{i % 3}]", float(x), float(x)),))
            for k in SENSOR_OPTIONAL for i, x in enumerate(np.ravel(getattr(s, k)))]
    res = ("sensors.encoder_bits", s.encoder_bits, 2 * math.pi / 2.0 ** s.encoder_bits)
    out += [("gyro_range in rad/s",
             (("sensors.gyro_range", s.gyro_range, math.radians(s.gyro_range)),)),
            (None, (("sensors.accel_range", s.accel_range, s.accel_range),)),
            ("encoder_resolution = 2 pi / 2^bits", (res,)),
            ("encoder_resolution ** 2 / 6 / Ts ** 2",
             (res, res, (None, 1 / 6, 1 / 6), (Ts[0], Ts[1], 1 / Ts[1] ** 2)))]
    return out


def _estimator_values(e: Estimator, Ts) -> list:
    """Each estimator key, its square (the filter works with variances), the per-sample gyro
    variance and the tracking loop's discrete gain (2 pi bandwidth Ts)^2."""
    out = []
    for k in ESTIMATOR_KEYS:
        f = (f"estimator.{k}", getattr(e, k), getattr(e, k))
        out += [(None, (f,)), (f"{k} ** 2", (f, f))]
    n = ("estimator.gyro_noise", e.gyro_noise, e.gyro_noise)
    w = ("estimator.domega_bandwidth", e.domega_bandwidth, 2 * math.pi * e.domega_bandwidth)
    out += [("gyro_noise ** 2 / Ts", (n, n, (Ts[0], Ts[1], 1 / Ts[1]))),
            ("(2 pi domega_bandwidth Ts) ** 2", (w, w, Ts, Ts))]
    return out


def _fate(value: float, nonzero: bool, real: str) -> str | None:
    """How ``value`` fails in ``real`` ("overflows ..." / "underflows ..."), None if it fits.
    ``nonzero``: no factor of it is 0 (a product of tiny doubles may already be 0)."""
    t = PRECISIONS[real]
    with np.errstate(over="ignore", under="ignore"):
        y = t(value)
    if not np.isfinite(y):
        return f"overflows to inf in {real}"
    if nonzero and abs(y) < np.finfo(t).tiny:
        return f"underflows to a subnormal or 0 in {real}"
    return None


def check_representable(params: Params, reals=("float", "double")) -> None:
    """Raise :class:`ParamError` naming the key if a value the generated code or gimbal_params
    holds (see :func:`_code_values`) is not finite, or is nonzero with a magnitude outside
    [smallest normal, largest finite] of one of ``reals`` (float: 1.18e-38 .. 3.4e38): such a
    value would become inf, 0 or a subnormal (flushed to 0 on many FPUs) in that build.
    A derived value that fails is blamed on its factor that is smallest (underflow) or largest
    (overflow) in magnitude."""
    reals = (reals,) if isinstance(reals, str) else tuple(reals)
    for real in reals:
        if real not in PRECISIONS:
            raise ValueError(f"unknown precision {real!r} (choose from {', '.join(PRECISIONS)})")
    values = _code_values(params)
    for real in reals:
        fi = np.finfo(PRECISIONS[real])
        limits = f"a nonzero magnitude must lie in [{fi.tiny:.8g}, {fi.max:.8g}]"
        for what, factors in values:
            value = math.prod(f[2] for f in factors)
            fate = _fate(value, all(f[2] != 0 for f in factors), real)
            if fate is None:
                continue
            keyed = [f for f in factors if f[0] is not None]
            big = fate.startswith("over")
            key, raw, _ = (max if big else min)(keyed, key=lambda f: abs(f[2]))
            head = f"{what} = {value:.3g} " if what else ""
            raise ParamError(key, f"{head}{fate} ({limits}), got {_show(raw)}", params.source)


# --- reading ----------------------------------------------------------------------------------------

def params_from_dict(d: dict, source: str = "<memory>", reals=("float", "double")) -> Params:
    """Validate a parsed TOML document and build :class:`Params` (raises :class:`ParamError`):
    the schema, each key's physical range (:data:`RANGES`), then :func:`check_representable` for
    each of ``reals`` (the precisions the C will be generated in)."""
    try:
        _table(d, "", ("gravity", "bodies", "camera", "friction", "controller", "actuators"),
               ("sensors", "estimator", "kinematics", "encoders", "scenario", "identification",
                "balance", "follow"))
        bodies = _table(d["bodies"], "bodies", ("p1", "p2", "p3"))
        fr = _table(d["friction"], "friction", ("viscous", "coulomb", "tanh_shape"))
        ctl = _table(d["controller"], "controller", ("Lambda0", "Lambda1", "Ts"),
                     ("tuned", "rotational_feedforward", "slew_rate"))
        w_rot = _number(ctl.get("rotational_feedforward", 0.0), "controller.rotational_feedforward")
        if not 0.0 <= w_rot <= 1.0:
            raise ParamError("controller.rotational_feedforward",
                             f"must be a weight in [0, 1], got {w_rot!r}")
        slew = _scalar(ctl.get("slew_rate", Controller.slew_rate), "controller.slew_rate",
                       "positive")
        act = _table(d["actuators"], "actuators", ("tau_max",))
        g = Gains(_vector(ctl["Lambda0"], "controller.Lambda0", positive=True),
                  _vector(ctl["Lambda1"], "controller.Lambda1", positive=True))
        for have, need in (("sensors", "estimator"), ("estimator", "sensors")):
            if have in d and need not in d:
                raise ParamError(need, f"missing: [{have}] needs [{need}] too (the estimator "
                                 "is generated from both, or neither for a controller alone)")
        est = _estimator(d["estimator"]) if "estimator" in d else None
        Ts = _scalar(ctl["Ts"], "controller.Ts", "positive")
        # The tracking loop's discrete gains 2 zeta w Ts, (w Ts)^2 stay accurate (and far from
        # the alpha-beta stability bound, about 150 Hz at 1 kHz) below a tenth of the rate.
        if est is not None and est.domega_bandwidth > 0.1 / Ts:
            raise ParamError("estimator.domega_bandwidth",
                             f"must be <= 0.1 / Ts = {0.1 / Ts:g} Hz, got {est.domega_bandwidth!r}")
        params = Params(
            gravity=_scalar(d["gravity"], "gravity", "positive"),
            p1=_body(bodies["p1"], "bodies.p1"),
            p2=_body(bodies["p2"], "bodies.p2"),
            p3=_body(bodies["p3"], "bodies.p3"),
            camera=_body(d["camera"], "camera"),
            friction=Friction(_vector(fr["viscous"], "friction.viscous", nonnegative=True),
                              _vector(fr["coulomb"], "friction.coulomb", nonnegative=True),
                              _vector(fr["tanh_shape"], "friction.tanh_shape", positive=True)),
            controller=Controller(
                g.Lambda0, g.Lambda1, Ts,
                _gains(ctl["tuned"], "controller.tuned") if "tuned" in ctl else None, w_rot,
                slew),
            tau_max=_vector(act["tau_max"], "actuators.tau_max", positive=True),
            source=source,
            sensors=_sensors(d["sensors"]) if "sensors" in d else None,
            estimator=est,
            kinematics=_kinematics(d.get("kinematics", {})),
            encoders=_encoders(d.get("encoders", {})),
            scenario=_shot(d.get("scenario", {})))
        if "identification" in d:
            params = params.replace(ident=_identification(d["identification"], params.scenario))
        if "balance" in d:
            params = params.replace(balance=_balance(d["balance"]))
        if "follow" in d:
            params = params.replace(follow=_follow(d["follow"]))
        check_representable(params, reals)
        return params
    except ParamError as e:
        if e.source is None:
            raise ParamError(e.key, e.problem, source) from None
        raise


def _read_limited(path: Path, source: str) -> bytes:
    """The file's bytes, refusing more than MAX_FILE_BYTES: a regular file by its size before
    reading anything, anything else (a device, a pipe) after at most MAX_FILE_BYTES + 1 bytes."""
    too_big = f"larger than the {MAX_FILE_BYTES}-byte (1 MiB) limit of a parameter file, got "
    size = None
    try:
        with open(path, "rb") as f:
            st = os.fstat(f.fileno())
            if stat.S_ISREG(st.st_mode) and st.st_size > MAX_FILE_BYTES:
                size = st.st_size
            else:
                data = f.read(MAX_FILE_BYTES + 1)
    except OSError as e:
        raise ParamError("", f"cannot read parameter file: {e.strerror or e}", source) from None
    except ValueError as e:             # e.g. an embedded NUL byte in the path
        raise ParamError("", f"cannot read parameter file: {e}", source) from None
    if size is not None:
        raise ParamError("", too_big + f"{size} bytes", source)
    if len(data) > MAX_FILE_BYTES:
        raise ParamError("", too_big + f"more than {MAX_FILE_BYTES} bytes", source)
    return data


def load_params(path: str | Path | None = None, reals=("float", "double")) -> Params:
    """Load and validate a parameter file (default: the packaged Koenigseder 2017 prototype).
    ``reals``: the precisions whose representability is checked (``generate --real`` needs
    only its own)."""
    path = Path(path) if path is not None else default_params_path()
    source = str(path)
    data = _read_limited(path, source)
    try:
        doc = tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise ParamError("", f"not valid TOML: not UTF-8 text ({e.reason} at byte {e.start})",
                         source) from None
    except tomllib.TOMLDecodeError as e:
        raise ParamError("", f"not valid TOML: {e}", source) from None
    except RecursionError:              # arrays or inline tables nested thousands deep
        raise ParamError("", "not valid TOML: nested too deeply", source) from None
    except ValueError as e:             # e.g. an integer of more digits than Python converts
        raise ParamError("", f"not valid TOML: {e}", source) from None
    return params_from_dict(doc, source, reals)
