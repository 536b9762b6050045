"""The C interface of the generated code, declared once.

Every struct of ``gimbal.h``, every field (name, C type, length, unit, meaning), every flag bit and
the ABI version live here and nowhere else. The header's structs and flag macros are rendered from
these tables (templates/c/gimbal.h.j2), the cffi cdef is made from them (codegen/cffi_build.py),
and so are the numpy structured dtypes and the pack/split helpers that the model graphs, the
simulation, the benches and the tests use to read and write the structs.

Pure data and numpy: no CasADi, no cffi, so any layer may import it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ABI_VERSION", "UNIT_TOL", "Q_RANGE", "SATURATION", "Field", "Struct", "Flag", "STRUCTS", "struct",
           "PARAMS", "CTRL_INPUT", "CTRL_OUTPUT", "SENSORS", "SETPOINT", "MEKF_OUTPUT", "STATE",
           "STATUS_FLAGS", "VALID_FLAGS", "IDENT_FLAGS", "IDENT_STATE", "IDENT_RESULT", "N_PI", "BALANCE_RESULT", "MAX_ADJUSTMENTS", "MEKF_FLAGS", "PARAMS_FLAGS", "CHECKS", "check_bounds", "FLAG_GROUPS", "FlagGroup", "flag", "valid_mask",
           "SENSOR_RANGE", "IMU0_ONLY", "ALL_SENSORS", "C_TYPES", "Function", "FUNCTIONS",
           "N_ERR", "N_P", "ROTATION_TOL", "STATE_CHECKED", "STATE_BOUND", "DIAG_FLAGS", "Enum",
           "FOLLOW_PARAMS", "FOLLOW_INPUT", "FOLLOW_STATE", "FOLLOW_RANGES", "FOLLOW_MODES",
           "FOLLOW_COMMANDS", "FOLLOW_FLAGS"]

# Bumped whenever the C API or the layout of a struct changes (firmware_c checks it).
ABI_VERSION = 17

# Quaternion inputs whose squared norm is outside (1 -+ UNIT_TOL)^2 are rejected.
UNIT_TOL = 1e-2
# Encoder samples beyond this magnitude are rejected [rad] (a wrapped or garbage reading); the
# encoder zero of gimbal_params must lie within it too.
Q_RANGE = 100.0
# An IMU sample is used only below this fraction of its full scale: a clipped reading is a bound,
# not a measurement (a gyro railed by a fast turn reads the full scale while the true rate is
# larger, and trusted, it turns the estimate).
SATURATION = 0.999
# gimbal_params' IMU mountings: unit quaternions with | |r|^2 - 1 | within this (a float-rounded one
# passes; the rotation matrix of a longer one would scale every rate and specific force).
ROTATION_TOL = 1e-4

C_TYPES = {"real": "gimbal_real", "uint32": "uint32_t"}


@dataclass(frozen=True)
class Field:
    name: str
    length: int = 1
    unit: str = ""
    comment: str = ""
    ctype: str = "real"         # "real" (gimbal_real) or "uint32" (uint32_t)
    group: str = ""             # gimbal_params: which kernels read it ("controller", "estimator")
    check: str = ""             # gimbal_params: the rule of gimbal_params_check (CHECKS)
    check_flag: str = ""        # gimbal_params: the GIMBAL_PARAMS_* flag it raises

    @property
    def c_type(self) -> str:
        return C_TYPES[self.ctype]

    @property
    def declarator(self) -> str:
        return self.name + (f"[{self.length}]" if self.length > 1 else "")

    @property
    def doc(self) -> str:
        """The field's comment with its unit, as the header prints it."""
        return f"{self.comment} [{self.unit}]" if self.unit else self.comment


# The rules of gimbal_params_check, besides finiteness (every real field): "positive" is at least
# the smallest normal number of the precision (no subnormal, which float rounds to garbage);
# "spd" a symmetric 3x3 matrix stored xx yy zz xy xz yz that is positive definite; "bandwidth"
# positive and at most a tenth of the sampling rate (the tracking loop's discrete gains);
# "scale" (positive), "scale0" (or zero) and "extent" (either sign) bound a value whose square,
# divided by Ts twice, enters the estimator (noise densities, sigmas, full scales, lever arms):
# within those bounds no such term leaves the precision's normal range. "quaternion": a unit
# quaternion (w x y z) within ROTATION_TOL; "sign": each entry +1 or -1; "angle": within +-Q_RANGE;
# "earth": within +-EARTH_RATE; "warmup": a tick to WARMUP_MAX; "slew": positive, at most SLEW_MAX;
# "torque": positive, at most TORQUE_MAX.
CHECKS = ("", "positive", "nonnegative", "unit", "spd", "bandwidth", "scale", "scale0", "extent",
          "quaternion", "sign", "angle", "earth", "warmup", "slew", "torque")
EARTH_RATE = 7.2921159e-5        # rad/s, the Earth's rotation (sidereal)
WARMUP_MAX = 60.0                # s, the longest power-up average
SLEW_MAX = 1e6                   # rad/s: a slew rate this high leaves eq. (22) linear
TORQUE_MAX = 1e6                 # N m: a torque limit this high is none; gimbal_step keeps the
                                 # feedforward saturated to it in the state (tau_hold), within
                                 # the integrity check's STATE_BOUND


def check_bounds(check: str, real: str, Ts: float) -> tuple[float, float]:
    """[lo, hi] of a rule of CHECKS in the ``real`` precision ("spd": per entry only)."""
    fi = np.finfo(np.float32 if real == "float" else np.float64)
    big, tiny = float(fi.max), float(fi.tiny)
    # x^2 / Ts^2 within [tiny, big / 1e3], with a factor 1e3 of room for the other factors
    s_hi = float(np.sqrt(big / 1e3)) * Ts
    s_lo = float(np.sqrt(tiny)) / Ts
    bounds = {"": (-big, big), "positive": (tiny, big), "nonnegative": (0.0, big),
              "unit": (0.0, 1.0), "spd": (-big, big), "bandwidth": (tiny, 0.1 / Ts),
              "scale": (s_lo, s_hi), "scale0": (0.0, s_hi), "extent": (-s_hi, s_hi),
              "quaternion": (-1.0 - ROTATION_TOL, 1.0 + ROTATION_TOL), "sign": (-1.0, 1.0),
              "angle": (-Q_RANGE, Q_RANGE), "earth": (-EARTH_RATE, EARTH_RATE),
              "warmup": (Ts, WARMUP_MAX), "slew": (tiny, SLEW_MAX),
              "torque": (tiny, TORQUE_MAX)}[check]
    cast = np.float32 if real == "float" else np.float64
    return tuple(float(cast(v)) for v in bounds)


@dataclass(frozen=True)
class Struct:
    """A C struct: its real fields first (the kernels address them as one vector), then at most
    a few uint32_t words (status, valid bits)."""
    name: str
    doc: str
    fields: tuple[Field, ...]
    estimator: bool = False     # declared only when the parameter file has an estimator

    def __post_init__(self):
        for f in self.fields:
            if f.check not in CHECKS:
                raise ValueError(f"{self.name}.{f.name}: unknown check {f.check!r}")
        kinds = [f.ctype for f in self.fields]
        if "uint32" in kinds and "real" in kinds[kinds.index("uint32"):]:
            raise ValueError(f"{self.name}: real fields must precede the integer words")

    def field(self, name: str) -> Field:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(f"{self.name} has no field {name!r}")

    def real_fields(self, group: str | None = None) -> tuple[Field, ...]:
        return tuple(f for f in self.fields if f.ctype == "real"
                     and (group is None or f.group == group))

    def n_reals(self, group: str | None = None) -> int:
        """Number of gimbal_real entries (of one group of gimbal_params)."""
        return sum(f.length for f in self.real_fields(group))

    def offset(self, name: str) -> int:
        """Index of a real field's first entry in the struct's real vector."""
        k = 0
        for f in self.real_fields():
            if f.name == name:
                return k
            k += f.length
        raise KeyError(f"{self.name} has no real field {name!r}")

    def slice(self, name: str) -> slice:
        k = self.offset(name)
        return slice(k, k + self.field(name).length)

    def group_offset(self, group: str) -> int:
        """Index of the first entry of a group (the groups of gimbal_params are contiguous)."""
        return self.offset(self.real_fields(group)[0].name)

    def split(self, vec, group: str | None = None) -> dict:
        """Name -> the slice of ``vec`` (the struct's, or one group's, real vector): works on
        numpy arrays and CasADi expressions alike."""
        out, k = {}, 0
        for f in self.real_fields(group):
            out[f.name] = vec[k:k + f.length]
            k += f.length
        return out

    def pack(self, values: dict, group: str | None = None) -> np.ndarray:
        """The real vector from name -> value (every field of the struct or group)."""
        fields = self.real_fields(group)
        missing = [f.name for f in fields if f.name not in values]
        extra = set(values) - {f.name for f in fields}
        if missing or extra:
            raise KeyError(f"{self.name}: missing {missing}, unknown {sorted(extra)}")
        parts = []
        for f in fields:
            v = np.atleast_1d(np.asarray(values[f.name], float)).ravel()
            if v.size != f.length:
                raise ValueError(f"{self.name}.{f.name}: {v.size} values, expected {f.length}")
            parts.append(v)
        return np.concatenate(parts)

    def c_refs(self, var: str, group: str | None = None) -> list[str]:
        """C expressions of the real entries, e.g. ``p->camera_com[1]``, in vector order."""
        return [f"{var}->{f.name}" if f.length == 1 else f"{var}->{f.name}[{j}]"
                for f in self.real_fields(group) for j in range(f.length)]

    def dtype(self, real: str) -> np.dtype:
        """numpy structured dtype with the C layout of the ``real`` ("float"/"double") build."""
        fmt = {"real": np.float32 if real == "float" else np.float64, "uint32": np.uint32}
        return np.dtype([(f.name, fmt[f.ctype], (f.length,)) if f.length > 1
                         else (f.name, fmt[f.ctype]) for f in self.fields], align=True)


@dataclass(frozen=True)
class Flag:
    name: str
    bit: int
    comment: str

    @property
    def mask(self) -> int:
        return 1 << self.bit


@dataclass(frozen=True)
class Enum(Flag):
    """One value of an enumeration (``bit`` is the value itself)."""

    @property
    def mask(self) -> int:
        return self.bit


R = Field   # brevity in the tables below

PARAMS = Struct("gimbal_params", "Runtime parameters: re-tune for another camera, calibrate "
                "another unit without regenerating; the gimbal's links p1-p3, joint axes and "
                "offsets are folded into the code.", (
    R("camera_mass", 1, "kg", "camera mass", group="controller",
      check="positive", check_flag="CAMERA"),
    R("camera_com", 3, "m", "camera centre of gravity, frame 3", group="controller",
      check_flag="CAMERA"),
    R("camera_inertia", 6, "kg m^2", "camera inertia about its COG, frame 3: xx yy zz xy xz yz",
      group="controller",
      check="spd", check_flag="CAMERA"),
    R("friction_viscous", 3, "N m s/rad", "viscous friction v_n, eq. (17)", group="controller",
      check="nonnegative", check_flag="FRICTION"),
    R("friction_coulomb", 3, "N m", "Coulomb friction c_n, eq. (17)", group="controller",
      check="nonnegative", check_flag="FRICTION"),
    R("friction_shape", 3, "s/rad", "tanh shape alpha_n, eq. (17)", group="controller",
      check="positive", check_flag="FRICTION"),
    R("lambda0", 3, "1/s^2", "feedback gain Lambda0, eq. (22)", group="controller",
      check="positive", check_flag="GAINS"),
    R("lambda1", 3, "1/s", "feedback gain Lambda1, eq. (22)", group="controller",
      check="positive", check_flag="GAINS"),
    R("tau_max", 3, "N m", "torque limit per joint", group="controller",
      check="torque", check_flag="TAU_MAX"),
    R("rot_ff", 1, "-", "weight of the handle-rotation feedforward, 0: eq. (21) as published",
      group="controller",
      check="unit", check_flag="ROT_FF"),
    R("slew_rate", 1, "rad/s", "joint rate at which a large attitude error is taken back: "
      "the feedback's joint-space error clipped to slew_rate lambda1 / lambda0 (1e6: eq. (22) "
      "as published)", group="controller", check="slew", check_flag="GAINS"),
    R("imu0_position", 3, "m", "IMU0 position, frame 0, from its origin", group="estimator",
      check="extent", check_flag="ESTIMATOR"),
    R("imu3_position", 3, "m", "IMU3 position, frame 3, from its origin", group="estimator",
      check="extent", check_flag="ESTIMATOR"),
    R("imu0_mounting", 4, "-", "IMU0's axes in frame 0 as a unit quaternion (w x y z): "
      "v_frame0 = R(r) v_imu", group="estimator", check="quaternion", check_flag="CALIBRATION"),
    R("imu3_mounting", 4, "-", "IMU3's axes in frame 3, likewise", group="estimator",
      check="quaternion", check_flag="CALIBRATION"),
    R("encoder_zero", 3, "rad", "encoder reading at q = 0: q = direction (reading - zero)",
      group="estimator", check="angle", check_flag="CALIBRATION"),
    R("encoder_direction", 3, "-", "+1 or -1: the encoder counts with or against q",
      group="estimator", check="sign", check_flag="CALIBRATION"),
    R("gyro_noise", 1, "rad/s/sqrt(Hz)", "gyro noise density", group="estimator",
      check="scale", check_flag="ESTIMATOR"),
    R("gyro_bias_rw", 1, "rad/s/sqrt(s)", "gyro bias random walk", group="estimator",
      check="scale", check_flag="ESTIMATOR"),
    R("accel_noise", 1, "m/s^2/sqrt(Hz)", "accelerometer noise density", group="estimator",
      check="scale", check_flag="ESTIMATOR"),
    R("accel_model_noise", 1, "m/s^2/sqrt(Hz)", "unmodelled acceleration (lever arms)",
      group="estimator",
      check="scale", check_flag="ESTIMATOR"),
    R("handle_position_sigma", 1, "m", "bound on the handle's excursion", group="estimator",
      check="scale", check_flag="ESTIMATOR"),
    R("accel_inflation", 1, "s^2", "growth of the bound with |f - R^T (-g_I)|",
      group="estimator",
      check="scale0", check_flag="ESTIMATOR"),
    R("rate_inflation", 1, "m s^2", "growth of the bound with |omega|^2", group="estimator",
      check="scale0", check_flag="ESTIMATOR"),
    R("motion_release_tau", 1, "s", "release time constant of the grown bound",
      group="estimator",
      check="positive", check_flag="ESTIMATOR"),
    R("dq_filter_tau", 1, "s", "encoder differentiator time constant", group="estimator",
      check="positive", check_flag="ESTIMATOR"),
    R("domega_bandwidth", 1, "Hz", "bandwidth of the base angular-acceleration tracking loop",
      group="estimator",
      check="bandwidth", check_flag="ESTIMATOR"),
    R("init_tilt_sigma", 1, "rad", "initial tilt std", group="estimator",
      check="scale", check_flag="ESTIMATOR"),
    R("init_bias_sigma", 1, "rad/s", "initial gyro bias std", group="estimator",
      check="scale", check_flag="ESTIMATOR"),
    R("init_velocity_sigma", 1, "m/s", "initial handle velocity std", group="estimator",
      check="scale", check_flag="ESTIMATOR"),
    R("gyro_range", 1, "rad/s", "gyro full scale: larger samples are rejected",
      group="estimator",
      check="scale", check_flag="ESTIMATOR"),
    R("accel_range", 1, "m/s^2", "accelerometer full scale: larger samples are rejected",
      group="estimator",
      check="scale", check_flag="ESTIMATOR"),
    R("encoder_resolution", 1, "rad", "encoder step", group="estimator",
      check="scale", check_flag="ESTIMATOR"),
    R("earth_rate_up", 1, "rad/s", "vertical part of the Earth's rotation at the site, "
      "Omega_E sin(latitude)", group="estimator", check="earth", check_flag="ESTIMATOR"),
    R("warmup_time", 1, "s", "power-up: accelerometers and IMU0's gyro averaged this long before "
      "READY", group="estimator", check="warmup", check_flag="ESTIMATOR"),
))

CTRL_INPUT = Struct("gimbal_ctrl_input", "Inputs of one controller step (gimbal_ctrl_step).", (
    R("q", 3, "rad", "joint angles (calibrated encoders)"),
    R("dq", 3, "rad/s", "joint rates"),
    R("r0", 4, "", "estimated base attitude r_I^0 (w x y z)"),
    R("acc0", 3, "m/s^2", "specific force at frame 0's origin, frame 0 (+g up at rest)"),
    R("omega3", 3, "rad/s", "camera rate omega_3^{I3}, frame 3"),
    R("r3d", 4, "", "desired camera attitude r_{I,d}^3 (w x y z)"),
    R("omega3d", 3, "rad/s", "desired camera rate, frame 3"),
    R("omega0", 3, "rad/s", "base rate omega_0^{I0}, frame 0"),
    R("domega0", 3, "rad/s^2", "its time derivative, frame 0"),
))

CTRL_OUTPUT = Struct("gimbal_ctrl_output", "Outputs of a controller step.", (
    R("tau", 3, "N m", "motor torques, saturated to tau_max"),
    R("tau_ff", 3, "N m", "feedforward part, eq. (21) (+ rot_ff tau_rot)"),
    R("tau_fb", 3, "N m", "feedback part, eq. (22)"),
    R("status", 1, "", "GIMBAL_STATUS_* flags (and GIMBAL_MEKF_* from gimbal_step)",
      ctype="uint32"),
))

SENSORS = Struct("gimbal_sensors", "Raw sensor samples of one tick. valid: one bit per sensor "
                 "(GIMBAL_VALID_*); a sample whose bit is clear, or that is non-finite or beyond "
                 "full scale, is rejected.", (
    R("omega0", 3, "rad/s", "IMU0 (handle) gyro, the IMU's own axes"),
    R("acc0", 3, "m/s^2", "IMU0 specific force, the IMU's own axes"),
    R("omega3", 3, "rad/s", "IMU3 (camera mount) gyro, the IMU's own axes"),
    R("acc3", 3, "m/s^2", "IMU3 specific force, the IMU's own axes"),
    R("q", 3, "rad", "encoder readings as counted (a single-turn wrap through +-pi is handled)"),
    R("valid", 1, "", "GIMBAL_VALID_* bits", ctype="uint32"),
), estimator=True)

SETPOINT = Struct("gimbal_setpoint", "The operator's set-point.", (
    R("r3d", 4, "", "desired camera attitude r_{I,d}^3 (w x y z)"),
    R("omega3d", 3, "rad/s", "desired camera rate, frame 3"),
), estimator=True)

MEKF_OUTPUT = Struct("gimbal_mekf_output", "What one estimator tick hands the controller.", (
    R("r0", 4, "", "estimated base attitude r_I^0 (w x y z)"),
    R("omega0", 3, "rad/s", "bias-corrected base rate, frame 0"),
    R("dr0", 4, "1/s", "d r_I^0 / dt"),
    R("r3", 4, "", "camera attitude r_I^3, eq. (18)"),
    R("omega3", 3, "rad/s", "bias-corrected camera rate, frame 3"),
    R("dq", 3, "rad/s", "filtered joint rates"),
    R("acc0", 3, "m/s^2", "specific force at frame 0's origin, frame 0"),
    R("q", 3, "rad", "joint angles used (calibrated encoders, modulo 2 pi; held when rejected)"),
    R("domega0", 3, "rad/s^2", "base angular acceleration (tracking loop), frame 0"),
    R("status", 1, "", "GIMBAL_MEKF_* flags", ctype="uint32"),
), estimator=True)

N_ERR = 15                       # MEKF error state: dtheta, b0, b3, v, p (docs/mekf.md)
N_P = N_ERR * (N_ERR + 1) // 2   # its covariance, packed upper triangle

STATE = Struct("gimbal_state", "Everything that persists between ticks (caller-owned; no hidden "
               "state).", (
    R("r0", 4, "", "attitude estimate r_I^0 (w x y z) at the last fold; now: "
      "r0 (x) (1 - rot_c, rot_v)"),
    R("rot_c", 1, "", "rotation since the fold as the quaternion (1 - rot_c, rot_v): "
      "1 - its scalar"),
    R("rot_v", 3, "", "its vector part"),
    R("b0", 3, "rad/s", "IMU0 gyro bias"),
    R("b3", 3, "rad/s", "IMU3 gyro bias"),
    R("vel", 3, "m/s", "handle velocity, inertial frame"),
    R("pos", 3, "m", "handle position, inertial frame"),
    R("trk_w", 3, "rad/s", "rate tracking loop: base rate, frame 0"),
    R("trk_dw", 3, "rad/s^2", "rate tracking loop: its integrator, base angular acceleration"),
    R("P", N_P, "", "error covariance (dtheta, b0, b3, v, p), upper triangle row by row"),
    R("q_prev", 3, "rad", "last encoder sample"),
    R("dq_inc_prev", 3, "rad", "last tick's encoder increment (wrapped)"),
    R("dq", 3, "rad/s", "filtered joint rates"),
    R("m_prev", 3, "rad/s", "last omega3~ - R_3^0 omega0~"),
    R("R30_prev", 9, "", "last R_3^0 (row-major)"),
    R("J_prev", 9, "", "last J3w (row-major)"),
    R("omega0", 3, "rad/s", "last bias-corrected base rate, frame 0"),
    R("omega3_prev", 3, "rad/s", "last bias-corrected camera rate, frame 3"),
    R("vo3_prev", 3, "m/s", "last velocity of frame 3's origin relative to frame 0's, frame 0 "
      "(0 where all origins coincide)"),
    R("prev_ok", 1, "", "1 when the *_prev gyro terms are valid"),
    R("phase", 1, "", "tick within the update window (0 .. WINDOW-1)"),
    R("own_gyro", 1, "", "IMU0 gyro's weight in the propagation: 1/2 with IMU3's, 1 alone, "
      "0 fallback"),
    R("q_held", 3, "ticks", "per encoder: ticks since its sample was last accepted (0: this "
      "tick); dead-reckoned meanwhile"),
    R("fault", 1, "", "the sensor the consistency monitor blames: 0 none, 1 IMU0 gyro, 2 IMU3 "
      "gyro, 3 encoders, 4 all three"),
    R("calm", 1, "ticks", "consecutive consistent ticks since the blame (released at "
      "PARITY_RELEASE)"),
    R("w0_ok", 3, "rad/s", "IMU0 gyro sample at the last consistent tick, frame 0"),
    R("w3_ok", 3, "rad/s", "IMU3 gyro sample at the last consistent tick, frame 3"),
    R("last", 4, "", "the sums of the axes of the last samples omega0, acc0, omega3, acc3 "
      "(frozen test)"),
    R("frozen", 4, "ticks", "per IMU sensor: consecutive samples bit-identical to the last"),
    R("q_raw_prev", 3, "rad", "last calibrated encoder sample as read (the monitor's increment)"),
    R("q_sync", 3, "ticks", "per encoder off its prediction: increments in a row that moved "
      "and matched the gyros (ENC_SYNC re-synchronise it)"),
    R("q_start", 3, "", "per encoder: 1 after an initialisation without a joint rate, until an "
      "increment between two accepted samples has started the differentiator"),
    R("raw_ok", 1, "", "1 when last tick's gyros and encoders were all usable by the monitor"),
    R("acc_fault", 1, "", "the accelerometer the monitor blames: 0 none, 1 IMU0's, 2 IMU3's"),
    R("acc_calm", 1, "ticks", "consecutive consistent ticks since that blame"),
    R("a0_ok", 3, "m/s^2", "IMU0 accelerometer sample at the last consistent tick, frame 0"),
    R("a3_ok", 3, "m/s^2", "IMU3 accelerometer sample at the last consistent tick, frame 3"),
    R("degraded", 1, "", "1 when this tick's estimate is extrapolated, not measured (DEGRADED)"),
    R("deg_run", 1, "ticks", "consecutive degraded ticks (up to RESUME_TICKS)"),
    R("held", 1, "", "1 when this tick's base rate was extrapolated, no gyro reading (the first "
      "gyro tick after a short hold corrects the attitude it integrated)"),
    R("deg_var", 2, "rad^2, m^2/s^2", "tilt and velocity variance the degraded ticks since the "
      "last fold add to the next window's process noise"),
    R("ready", 1, "", "0 while the power-up averages run (NOT_READY), 1 after"),
    R("warm_n", 1, "", "power-up: samples averaged"),
    R("warm_acc", 3, "m/s^2", "power-up: sum of IMU0's specific force, frame 0"),
    R("warm_w", 3, "rad/s", "power-up: sum of IMU0's rate, frame 0"),
    R("warm_w2", 1, "rad^2/s^2", "power-up: sum of |IMU0's rate|^2 (the still test)"),
    R("up0", 3, "", "the vertical in frame 0, R(r0)^T e_z, at the last fold (the Earth's rotation's "
      "vertical part, earth_rate_up up0, is taken out of IMU0's rate)"),
    R("tau_hold", 3, "N m", "feedforward of the last tick that was not degraded (gimbal_step)"),
    R("gate_run", 1, "windows", "consecutive accelerometer-block windows rejected by the gate"),
    R("motion", 1, "m^2", "operator-motion part of the position bound's variance"),
    R("still_run", 1, "windows", "consecutive windows with the handle still (from "
      "STILL_WINDOWS on, the gyro kernel runs the still block)"),
    # this tick's diagnoses (DIAG_FLAGS), written by the tick kernel and the window kernel after it
    R("diag", 1, "", "this tick's diagnoses: sum of 2^i over the DIAG_FLAGS set (i-th flag)"),
    # the window's sums, their snapshots and the pending Joseph update: each is rewritten within
    # a window, so a non-finite entry there is flushed or reaches the checked fields above
    R("gz", 3, "rad/s", "window sum of IMU3-gyro residuals"),
    R("gR", 9, "", "window sum of mean R_3^0 (row-major)"),
    R("gn", 1, "", "window count of IMU3-gyro samples"),
    R("fa", 3, "m/s^2", "window sum of specific forces, current frame 0"),
    R("fn", 1, "", "window count of accelerometer samples"),
    R("fw", 1, "rad^2/s^2", "window sum of |omega0|^2"),
    R("ws", 3, "rad/s", "sum of R_3^0 omega0~ + z1 / 2 (frame 3) since the last gyro kernel "
      "(the still block)"),
    R("gz_w", 3, "rad/s", "snapshot of gz at the last window end"),
    R("gR_w", 9, "", "snapshot of gR"),
    R("gn_w", 1, "", "snapshot of gn"),
    R("fa_w", 3, "m/s^2", "snapshot of fa, kept in the current frame 0"),
    R("fn_w", 1, "", "snapshot of fn"),
    R("fw_w", 1, "rad^2/s^2", "snapshot of fw"),
    R("jK", 3 * N_ERR, "", "gain of the block being applied (row-major 15x3)"),
    R("jU", 3 * N_ERR, "", "P H^T of that block (row-major 15x3)"),
    R("jS", 9, "", "its innovation covariance S (row-major 3x3)"),
), estimator=True)
del R

# gimbal_state's integrity check (docs/mekf.md): every real entry, a slice of them per tick
# (the slice of the window phase), their magnitudes summed against STATE_BOUND; a NaN, an inf
# or an entry beyond the bound re-initialises (REINIT). No entry of a working estimator comes
# near it: counters stop at 1e6, and the largest, an innovation covariance with the largest
# inflation and full scale gimbal_params allows short of the extremes, stays below 1e15.
STATE_CHECKED = STATE.n_reals()
STATE_BOUND = 1.0e20

N_PI = 10                        # the camera's inertial parameters (model.CAMERA_PARAMETERS)
N_PI_PACKED = N_PI * (N_PI + 1) // 2

R = Field
IDENT_STATE = Struct("gimbal_ident_state", "The camera identification's state (caller-owned; "
                     "docs/identification.md). Sized for all ten parameters; a gimbal with fewer "
                     "base parameters (GIMBAL_IDENT_N_BASE) leaves the rest of R, z and row_buf 0.", (
    R("k", 1, "ticks", "ticks since gimbal_ident_start (stops at DONE or an abort)"),
    R("q_start", 3, "rad", "joint angles at the start (wrapped): where the routine begins and ends"),
    R("centre", 3, "rad", "the sweep's centre, reached from q_start the shortest way round"),
    R("qf", 6, "rad, rad/s", "encoder filter: angles, then rates"),
    R("tf", 6, "N m, N m/s", "torque filter: torques, then their rates"),
    R("tau_prev", 3, "N m", "last tick's torque"),
    R("acc_sum", 3, "m/s^2", "settle: sum of IMU0's specific force, frame 0"),
    R("w_sum", 3, "rad/s", "settle: sum of IMU0's rate, frame 0"),
    R("acc_lp", 3, "m/s^2", "IMU0's specific force, low-passed (the handle's tilt)"),
    R("smp", 12, "", "this tick's filtered sample at mid-tick: q, dq, ddq, tau"),
    R("R", N_PI_PACKED, "", "square-root information matrix, upper triangle row by row"),
    R("z", N_PI, "N m", "its right-hand side"),
    R("rss", 1, "N^2 m^2", "sum of the squared residuals rotated out"),
    R("rows", 1, "", "rows rotated in"),
    R("row_buf", 3 * (N_PI + 1), "", "the last sample's three rows [Y_b | tau - tau_rest]"),
    R("move_run", 1, "ticks", "consecutive ticks with the handle moving"),
    R("bad_run", 1, "ticks", "consecutive ticks without a usable encoder or IMU0 sample"),
    R("diag", 1, "", "the GIMBAL_IDENT_* flags so far, as an exact integer"),
), estimator=True)

IDENT_RESULT = Struct("gimbal_ident_result", "What gimbal_ident_finish found.", (
    R("beta", N_PI, "kg, kg m, kg m^2", "the base parameters (GIMBAL_IDENT_N_BASE of them, the "
      "rest 0; gimbal.h lists them)"),
    R("std", N_PI, "kg, kg m, kg m^2", "their standard deviations"),
    R("camera", N_PI, "kg, m, kg m^2", "the camera with these base parameters: mass, com[3], "
      "inertia about its COG (xx yy zz xy xz yz); written into gimbal_params when WRITTEN"),
    R("status", 1, "", "GIMBAL_IDENT_* flags", ctype="uint32"),
), estimator=True)
MAX_ADJUSTMENTS = 6              # [balance]'s slides (params.MAX_ADJUSTMENTS)
BALANCE_RESULT = Struct("gimbal_balance_result", "What gimbal_balance advises (docs/"
                        "identification.md).", (
    R("d", MAX_ADJUSTMENTS, "m", "how far to move each adjustment (GIMBAL_BALANCE_N of them, in "
      "the order of GIMBAL_BALANCE_LABELS; > 0 the way of GIMBAL_BALANCE_PLUS), the rest 0"),
    R("worst_before", 3, "N m", "the largest gravity torque per joint over the working range, "
      "now"),
    R("worst_after", 3, "N m", "the same after the moves"),
    R("nominal_before", 3, "N m", "the gravity torque per joint at the nominal pose, now"),
    R("nominal_after", 3, "N m", "the same after the moves"),
    R("status", 1, "", "0, or GIMBAL_PARAMS_* flags of the controller's part: nothing computed",
      ctype="uint32"),
))
FOLLOW_PARAMS = Struct("gimbal_follow_params", "The set-point generator's runtime parameters "
                       "(docs/follow.md): per axis yaw, pitch, roll. gimbal_follow_step checks "
                       "them (GIMBAL_FOLLOW_BAD_PARAMS).", (
    R("follow_tau", 3, "s", "follow time constant: at a constant handle rate the lag is rate tau "
      "+ deadband"),
    R("deadband", 3, "rad", "follow deadband"),
    R("expo", 3, "", "follow expo: 0 linear, 1 cubic (up to rate_max)"),
    R("rate_max", 3, "rad/s", "set-point rate limit"),
    R("accel_max", 3, "rad/s^2", "set-point acceleration limit (<= 0.5 deg/s per tick: bumpless)"),
    R("joy_rate", 3, "rad/s", "joystick: the full stick's rate"),
    R("joy_expo", 3, "", "joystick expo: 0 linear, 1 cubic"),
    R("joy_deadband", 3, "", "joystick deadband, of the full stick"),
    R("ext_tau", 1, "s", "external target: the time constant its angle is tracked with"),
    R("timeout", 1, "s", "external target: older than this, the set-point is held (HOLD)"),
    R("pitch_limits", 2, "rad", "the set-point's pitch range over the horizon (min, max)"),
    R("stored_pose", 3, "rad", "RECENTER_STORED's pose: yaw from the handle's heading, pitch, "
      "roll"),
), estimator=True)
_DEG = np.pi / 180
# gimbal_follow_params' ranges (SI; gimbal_follow_step checks them, [follow] too, in its units)
FOLLOW_RANGES = {"follow_tau": (0.01, 1e3), "deadband": (0.0, 30 * _DEG), "expo": (0.0, 1.0),
                 "rate_max": (0.1 * _DEG, 1000 * _DEG), "accel_max": (0.1 * _DEG, 500 * _DEG),
                 "joy_rate": (0.0, 1000 * _DEG), "joy_expo": (0.0, 1.0),
                 "joy_deadband": (0.0, 0.5), "ext_tau": (0.01, 1e3), "timeout": (0.05, 60.0),
                 "pitch_limits": (-90 * _DEG, 90 * _DEG), "stored_pose": (-180 * _DEG, 180 * _DEG)}

FOLLOW_INPUT = Struct("gimbal_follow_input", "One tick's inputs of the set-point generator.", (
    R("r0", 4, "", "estimated base attitude r_I^0 (gimbal_mekf_output.r0)"),
    R("r3", 4, "", "estimated camera attitude r_I^3 (gimbal_mekf_output.r3): where a restart "
      "begins"),
    R("joystick", 3, "", "joystick rate per axis (yaw right, pitch up, roll right), -1 .. 1"),
    R("ext_q", 4, "", "external target (EXT_NEW): the camera's FRD frame in NED with the "
      "estimator's heading (w x y z); NaN: rate only"),
    R("ext_rate", 3, "rad/s", "external target's rates: roll, pitch, yaw (MAVLink's x y z); NaN: "
      "none"),
    R("mode", 1, "", "GIMBAL_FOLLOW_MODE_*", ctype="uint32"),
    R("command", 1, "", "GIMBAL_FOLLOW_* command bits, each acting on the tick it is set",
      ctype="uint32"),
), estimator=True)

FOLLOW_STATE = Struct("gimbal_follow_state", "The set-point generator's state (caller-owned; "
                      "docs/follow.md).", (
    R("s", 3, "rad", "the set-point: yaw, pitch, roll of the camera's FRD axes (Z-Y-X)"),
    R("ds", 3, "rad/s", "their rates"),
    R("offset", 3, "rad", "per axis: the set-point's offset from the handle while following"),
    R("fol_rate", 3, "rad/s", "per axis: the follow's rate command, smoothed over follow_tau "
      "/ 4 (the follow critically damped); the set-point's rate while the axis does not follow"),
    R("h_prev", 3, "rad", "last tick's handle angles"),
    R("h_ok", 1, "", "1 when h_prev is a tick old (its difference a rate)"),
    R("h_lp", 1, "rad", "the handle's heading through a first-order lag of HEADING_TAU: the "
      "recenter's target"),
    R("joy_on", 3, "", "per axis: 1 while the joystick moves it, and until the set-point has "
      "stopped after it (a following axis follows from there)"),
    R("tgt", 3, "rad", "external target: the last frame's angles (relative where ext_rel)"),
    R("tgt_rate", 3, "rad/s", "external target: its rates (given, or from the last two frames)"),
    R("ext_prev", 3, "rad", "external target: the last attitude frame's angles"),
    R("ext_kind", 3, "", "external target per axis: 0 none, 1 rate only, 2 angle"),
    R("ext_rel", 3, "", "external target per axis: 1 relative to the handle (vehicle frame)"),
    R("ext_clock", 1, "ticks", "ticks since the last accepted frame"),
    R("ext_have", 1, "", "1 once a frame was accepted"),
    R("phase", 1, "", "0 operator, 1 recenter, 2 recenter to the stored pose, 3 external, 4 hold"),
    R("mode", 1, "", "the operator's mode of the last tick"),
    R("pose", 3, "rad", "the set-point as stored_pose would hold it (yaw from the handle's "
      "heading, pitch, roll): copy it there to store the pose"),
), estimator=True)
del R

STRUCTS = (PARAMS, CTRL_INPUT, CTRL_OUTPUT, SENSORS, SETPOINT, MEKF_OUTPUT, STATE, IDENT_STATE,
           IDENT_RESULT, BALANCE_RESULT, FOLLOW_PARAMS, FOLLOW_INPUT, FOLLOW_STATE)


def struct(name: str) -> Struct:
    for s in STRUCTS:
        if s.name == name:
            return s
    raise KeyError(name)


STATUS_FLAGS = (
    Flag("GIMBAL_STATUS_SATURATED", 0, "some |tau_ff + tau_fb| exceeded tau_max: clipped"),
    Flag("GIMBAL_STATUS_SINGULAR", 1, "|det J3w| < cos 80 deg (near gimbal lock; |cos q2| for "
         "the paper's gimbal): damped pseudo-inverse in use"),
    Flag("GIMBAL_STATUS_INPUT_NONFINITE", 2, "an input was NaN or inf: tau = 0"),
    Flag("GIMBAL_STATUS_NONUNIT", 3, f"| |r0| - 1 | or | |r3d| - 1 | > {UNIT_TOL:g}: tau = 0"),
    Flag("GIMBAL_STATUS_TAU_NONFINITE", 4, "the torque computed was not finite (beyond the "
         "precision's range): tau = 0"),
    Flag("GIMBAL_STATUS_BAD_PARAMS", 5, "gimbal_params_check() found a parameter out of its "
         "range: nothing computed, tau = 0"),
)
# gimbal_sensors.valid: one bit per sensor, in the order of the struct's fields
VALID_FLAGS = tuple(Flag(f"GIMBAL_VALID_{f.name.upper()}", i, f.comment)
                    for i, f in enumerate(SENSORS.real_fields()))
MEKF_FLAGS = (
    Flag("GIMBAL_MEKF_REJECT_OMEGA0", 8, "IMU0 gyro sample rejected"),
    Flag("GIMBAL_MEKF_REJECT_ACC0", 9, "IMU0 accelerometer sample rejected"),
    Flag("GIMBAL_MEKF_REJECT_OMEGA3", 10, "IMU3 gyro sample rejected"),
    Flag("GIMBAL_MEKF_REJECT_ACC3", 11, "IMU3 accelerometer sample rejected"),
    Flag("GIMBAL_MEKF_REJECT_Q", 12, "encoder sample rejected: last angles held"),
    Flag("GIMBAL_MEKF_COASTING", 13, "no gyro for propagation: the last rate held, decaying"),
    Flag("GIMBAL_MEKF_REINIT", 14, "the state went non-finite or beyond STATE_BOUND: "
         "re-initialised"),
    Flag("GIMBAL_STATUS_BAD_SETPOINT", 15, "set-point non-finite or non-unit: tau = 0"),
) + (DIAG_FLAGS := (
    # the estimator's own diagnoses (docs/mekf.md, fault detection): the entries of state.diag
    Flag("GIMBAL_MEKF_FAULT_OMEGA0", 16, "the gyro consistency monitor blames IMU0's gyro: "
         "excluded until consistent again"),
    Flag("GIMBAL_MEKF_FAULT_OMEGA3", 17, "the monitor blames IMU3's gyro: excluded likewise"),
    Flag("GIMBAL_MEKF_FAULT_Q", 18, "an encoder sample off its gyro prediction, or the "
         "monitor blames the encoders: dead-reckoned"),
    Flag("GIMBAL_MEKF_FROZEN", 19, "an IMU sensor's samples bit-identical for FROZEN_TICKS "
         "ticks: excluded"),
    Flag("GIMBAL_MEKF_GATED_GYRO", 20, "the IMU3-gyro block's innovation failed the chi-square "
         "gate: update skipped"),
    Flag("GIMBAL_MEKF_GATED_ACC", 21, "the accelerometer block's innovation failed the gate: "
         "update skipped"),
    Flag("GIMBAL_MEKF_DIVERGED", 22, "the accelerometer block gated for DIVERGE_WINDOWS "
         "windows in a row: re-initialised"),
    Flag("GIMBAL_MEKF_FAULT_ACC0", 23, "the accelerometers disagree and IMU0's is blamed: "
         "excluded until they agree again"),
    Flag("GIMBAL_MEKF_FAULT_ACC3", 24, "likewise, IMU3's accelerometer blamed"),
    Flag("GIMBAL_MEKF_DEGRADED", 25, "the estimate is extrapolated (no gyro left to drive the "
         "attitude, or the joints have neither encoders nor a gyro prediction): gimbal_step "
         "holds the last trusted feedforward, no feedback"),
    Flag("GIMBAL_MEKF_RESUMED", 26, "the sensors back after RESUME_TICKS degraded ticks: "
         "re-initialised (the heading kept)"),
)) + (
    Flag("GIMBAL_MEKF_NOT_READY", 27, "power-up: the accelerometers and IMU0's gyro are still being "
         "averaged (warmup_time of valid samples): no estimate, no torque"),
)
# gimbal_params_check(): what is out of range (the groups of PARAMS' check_flag)
PARAMS_FLAGS = (
    Flag("GIMBAL_PARAMS_NONFINITE", 0, "a field is NaN or inf (its group's flag is set too)"),
    Flag("GIMBAL_PARAMS_CAMERA", 1, "camera: mass not > 0, or inertia not positive definite"),
    Flag("GIMBAL_PARAMS_FRICTION", 2, "friction: a coefficient < 0, or a tanh shape not > 0"),
    Flag("GIMBAL_PARAMS_GAINS", 3, "a feedback gain not > 0"),
    Flag("GIMBAL_PARAMS_TAU_MAX", 4, "a torque limit not in (0, 1e6] N m"),
    Flag("GIMBAL_PARAMS_ROT_FF", 5, "rot_ff outside [0, 1]"),
    Flag("GIMBAL_PARAMS_ESTIMATOR", 6, "an estimator field out of its range (a noise, time "
         "constant, full scale or bound not > 0 or too large to square, an inflation < 0, "
         "domega_bandwidth above 0.1 / Ts)"),
    Flag("GIMBAL_PARAMS_CALIBRATION", 7, "an IMU mounting not a unit quaternion, an encoder direction "
         f"not +1 or -1, or an encoder zero beyond +-{Q_RANGE:g} rad"),
)
# The camera identification routine (gimbalgen.ident_tick, docs/identification.md)
IDENT_FLAGS = (
    Flag("GIMBAL_IDENT_DONE", 0, "the excitation is over: call gimbal_ident_finish"),
    Flag("GIMBAL_IDENT_MOVED", 1, "the handle moved (IMU0's rate or tilt off its settle mean): "
         "aborted, tau = 0"),
    Flag("GIMBAL_IDENT_SENSOR", 2, "no usable encoder or IMU0 sample for a while: aborted, "
         "tau = 0"),
    Flag("GIMBAL_IDENT_TRACKING", 3, "a joint far off its excitation (blocked, or a motor too "
         "weak): aborted, tau = 0"),
    Flag("GIMBAL_IDENT_SATURATED", 4, "the torque reached tau_max during the record (the fit "
         "still runs on the torques commanded)"),
    Flag("GIMBAL_IDENT_UNCERTAIN", 5, "gimbal_ident_finish: a parameter's standard deviation "
         "beyond its bound, or too few samples: nothing written"),
    Flag("GIMBAL_IDENT_NOT_PHYSICAL", 6, "gimbal_ident_finish: the camera found has a mass <= 0 "
         "or an inertia that is not positive definite: nothing written"),
    Flag("GIMBAL_IDENT_WRITTEN", 7, "gimbal_ident_finish: the camera written into gimbal_params"),
    Flag("GIMBAL_IDENT_BAD_PARAMS", 8, "gimbal_params_check() found a parameter out of range: "
         "nothing done, tau = 0"),
    Flag("GIMBAL_IDENT_CORRUPT", 9, "the state's tick count or flags are no integers, or the "
         "torque came out non-finite: aborted, tau = 0"),
)
# The set-point generator (gimbalgen.follow, docs/follow.md)
FOLLOW_MODES = tuple(Enum(f"GIMBAL_FOLLOW_MODE_{n}", i, c) for i, (n, c) in enumerate((
    ("LOCK", "every axis holds its attitude (the joystick moves it)"),
    ("PAN", "the yaw follows the handle's heading"),
    ("PAN_TILT", "yaw and pitch follow the handle"),
    ("FPV", "every axis follows the handle"))))
FOLLOW_COMMANDS = (
    Flag("GIMBAL_FOLLOW_RECENTER", 0, "recenter: to the handle's heading and a level horizon"),
    Flag("GIMBAL_FOLLOW_RECENTER_STORED", 1, "recenter to stored_pose"),
    Flag("GIMBAL_FOLLOW_EXT_NEW", 2, "ext_q and ext_rate hold a new external frame"),
    Flag("GIMBAL_FOLLOW_EXT_YAW_VEHICLE", 3, "its yaw is relative to the handle's heading"),
    Flag("GIMBAL_FOLLOW_EXT_PITCH_VEHICLE", 4, "its pitch is relative to the handle's"),
    Flag("GIMBAL_FOLLOW_EXT_ROLL_VEHICLE", 5, "its roll is relative to the handle's"),
)
FOLLOW_FLAGS = (
    Flag("GIMBAL_FOLLOW_RECENTERING", 0, "a recenter is under way"),
    Flag("GIMBAL_FOLLOW_EXTERNAL", 1, "the set-point tracks the external target"),
    Flag("GIMBAL_FOLLOW_HOLD", 2, "the external target timed out: the attitude held until a new "
         "frame, a mode change or a recenter"),
    Flag("GIMBAL_FOLLOW_EXT_REJECTED", 3, "this tick's external frame rejected (a finite q not "
         "unit, an infinite rate, or nothing in it)"),
    Flag("GIMBAL_FOLLOW_HEADING_HELD", 4, "the handle's forward within 5 deg of vertical: its "
         "heading and roll held"),
    Flag("GIMBAL_FOLLOW_PITCH_LIMIT", 5, "the pitch brakes at, or sits on, pitch_limits"),
    Flag("GIMBAL_FOLLOW_BAD_INPUT", 6, "r0 not a unit quaternion (the handle's angles held) or "
         "a joystick entry not finite (taken as 0)"),
    Flag("GIMBAL_FOLLOW_MODE_INVALID", 7, "mode unknown: LOCK"),
    Flag("GIMBAL_FOLLOW_CORRUPT", 8, "the state was not finite, or an integer field no integer "
         "in range: restarted at r3 (at rest)"),
    Flag("GIMBAL_FOLLOW_BAD_PARAMS", 9, "a gimbal_follow_params field out of range: the set-point "
         "held, the state not touched"),
)
IDENT_ABORTS = ("GIMBAL_IDENT_MOVED", "GIMBAL_IDENT_SENSOR", "GIMBAL_IDENT_TRACKING",
                "GIMBAL_IDENT_CORRUPT")


@dataclass(frozen=True)
class FlagGroup:
    key: str
    title: str
    flags: tuple[Flag, ...]
    estimator: bool = False     # declared only when the parameter file has an estimator

    @property
    def enum(self) -> bool:
        """Values, not bits."""
        return all(isinstance(f, Enum) for f in self.flags)


FLAG_GROUPS = (
    FlagGroup("status", "Status flags of gimbal_ctrl_output.status (also the return value of "
              "gimbal_ctrl_step)", STATUS_FLAGS),
    FlagGroup("valid", "gimbal_sensors.valid", VALID_FLAGS, True),
    FlagGroup("params", "What gimbal_params_check() finds out of range", PARAMS_FLAGS),
    FlagGroup("mekf", "Estimator status flags (gimbal_mekf_output.status; or'ed into "
              "gimbal_ctrl_output.status by gimbal_step)", MEKF_FLAGS, True),
    FlagGroup("follow_mode", "gimbal_follow_input.mode", FOLLOW_MODES, True),
    FlagGroup("follow_command", "gimbal_follow_input.command bits", FOLLOW_COMMANDS, True),
    FlagGroup("follow", "Set-point generator status (gimbal_follow_step's return)", FOLLOW_FLAGS,
              True),
    FlagGroup("ident", "Camera identification (gimbal_ident_step's return and "
              "gimbal_ctrl_output.status; gimbal_ident_result.status)", IDENT_FLAGS, True),
)
_ALL_FLAGS = {f.name: f for g in FLAG_GROUPS for f in g.flags}


def flag(name: str) -> int:
    """The mask of a flag, by its C name."""
    return _ALL_FLAGS[name].mask


# sensor -> the gimbal_params field holding its full scale (None: Q_RANGE)
SENSOR_RANGE = {"omega0": "gyro_range", "acc0": "accel_range", "omega3": "gyro_range",
                "acc3": "accel_range", "q": None}
ALL_SENSORS = tuple(f.name for f in SENSORS.real_fields())
IMU0_ONLY = ("omega0", "acc0", "q")          # the single-IMU comparison


def valid_mask(names) -> int:
    """gimbal_sensors.valid with the bits of these sensors set."""
    return sum(1 << ALL_SENSORS.index(n) for n in names)


@dataclass(frozen=True)
class Function:
    """A hand-written entry point of gimbal.c (the generated kernels are declared by the spec)."""
    ret: str
    name: str
    args: str
    doc: str
    estimator: bool = False

    @property
    def prototype(self) -> str:
        return f"{self.ret} {self.name}({self.args});"


FUNCTIONS = (
    Function("void", "gimbal_params_default", "gimbal_params *p",
             "The packaged parameter values (the file the code was generated from)."),
    Function("uint32_t", "gimbal_params_check", "const gimbal_params *p",
             "The GIMBAL_PARAMS_* flags of the fields out of range (0: all good). Every entry "
             "point runs the part it reads; call it after changing parameters to learn which."),
    Function("int", "gimbal_ctrl_step", "const gimbal_params *p, const gimbal_ctrl_input *in, "
             "gimbal_ctrl_output *out",
             "One 1 kHz controller step, eqs. (21)+(22) plus the handle-rotation feedforward "
             "weighted by p->rot_ff (0: the paper's law; docs/controller.md). Reentrant, no "
             "state. Returns out->status."),
    Function("uint32_t", "gimbal_state_init", "gimbal_state *s, const gimbal_params *p, "
             "const gimbal_sensors *first",
             "Start a power-up: no estimate and GIMBAL_MEKF_NOT_READY (no torque from "
             "gimbal_step) until the ticks have averaged warmup_time of valid samples (tilt from "
             "the accelerometers, yaw zero, IMU0's gyro bias when the handle is still; "
             "docs/mekf.md). first gives the encoders' last reading; the ticks sum the samples. "
             "Returns gimbal_params_check()'s flags of the estimator's part: with any set, the "
             "state is not touched.", estimator=True),
    Function("int", "gimbal_mekf_step", "gimbal_state *s, const gimbal_params *p, "
             "const gimbal_sensors *in, gimbal_mekf_output *out",
             "One estimator tick. Returns out->status.", estimator=True),
    Function("int", "gimbal_step", "gimbal_state *s, const gimbal_params *p, "
             "const gimbal_sensors *in, const gimbal_setpoint *sp, gimbal_ctrl_output *out",
             "The whole 1 kHz tick: estimator, then the controller on its outputs. Returns "
             "out->status.", estimator=True),
    Function("int", "gimbal_step_est", "gimbal_state *s, const gimbal_params *p, "
             "const gimbal_sensors *in, const gimbal_setpoint *sp, gimbal_ctrl_output *out, "
             "gimbal_mekf_output *est",
             "gimbal_step, with the tick's estimate in est (its status: the tick's estimator "
             "flags; no estimate while NOT_READY: identity attitudes, zeros): the set-point "
             "generator's r0 and r3 for the next tick.", estimator=True),
    Function("uint32_t", "gimbal_balance", "const gimbal_params *p, gimbal_balance_result *res",
             "The balance advice for the camera in p (after gimbal_ident_finish wrote it): how far "
             "to move each slide so that gravity pulls on no joint, and the gravity torques before "
             "and after. Returns res->status."),
    Function("void", "gimbal_follow_params_default", "gimbal_follow_params *fp",
             "The parameter file's [follow] values.", estimator=True),
    Function("void", "gimbal_follow_init", "gimbal_follow_state *s, const gimbal_follow_input *in",
             "Start the set-point generator at the camera's attitude in->r3 (or, not a unit "
             "quaternion, level at the handle's heading from in->r0), at rest, in LOCK: the first "
             "set-point is where the camera is (docs/follow.md).", estimator=True),
    Function("uint32_t", "gimbal_follow_step", "gimbal_follow_state *s, const gimbal_follow_params "
             "*fp, const gimbal_follow_input *in, gimbal_setpoint *sp",
             "One 1 kHz tick of the set-point generator: the mode, joystick, recenter or the "
             "external target into sp (for gimbal_step). Returns the GIMBAL_FOLLOW_* flags.",
             estimator=True),
    Function("uint32_t", "gimbal_follow_report", "const gimbal_mekf_output *est, gimbal_real q[4], "
             "gimbal_real rate[3], gimbal_real *delta_yaw",
             "The camera's attitude as a MAVLink gimbal device reports it (docs/follow.md): q its "
             "FRD axes in the vehicle frame (yaw from the handle's heading, pitch and roll from "
             "the horizon; w x y z), rate its body rates (x roll right, y pitch up, z yaw right) "
             "[rad/s], delta_yaw the handle's heading [rad] (earth q = q_z(delta_yaw) q). Returns "
             "GIMBAL_FOLLOW_BAD_INPUT (q identity, zeros) when est holds no attitude, else 0.",
             estimator=True),
    Function("uint32_t", "gimbal_ident_start", "gimbal_ident_state *s, const gimbal_params *p, "
             "const gimbal_sensors *first",
             "Start the camera identification (docs/identification.md) with the handle still: "
             "the joints held where they are. Returns GIMBAL_IDENT_BAD_PARAMS (the state not "
             "touched) or GIMBAL_IDENT_SENSOR (no usable encoder sample: call again), else 0.",
             estimator=True),
    Function("uint32_t", "gimbal_ident_step", "gimbal_ident_state *s, const gimbal_params *p, "
             "const gimbal_sensors *in, gimbal_ctrl_output *out",
             "One 1 kHz tick of the identification, in place of gimbal_step: the excitation's "
             "torque in out->tau (tau_ff = tau, tau_fb = 0). Returns the GIMBAL_IDENT_* flags so "
             "far: DONE, then call gimbal_ident_finish; MOVED, SENSOR or TRACKING: aborted, tau = "
             "0.", estimator=True),
    Function("uint32_t", "gimbal_ident_finish", "const gimbal_ident_state *s, gimbal_params *p, "
             "gimbal_ident_result *res",
             "The fit: base parameters, standard deviations, the camera. Written into p's camera "
             "fields (WRITTEN) only after DONE with every standard deviation within its bound "
             "and a physical camera; else p is not touched. Returns res->status.",
             estimator=True),
)
if len(DIAG_FLAGS) > 24:
    raise ValueError("gimbal_state.diag holds DIAG_FLAGS as an integer exact in float")
