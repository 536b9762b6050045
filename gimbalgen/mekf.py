"""The two-IMU multiplicative extended Kalman filter (docs/mekf.md), as CasADi graphs.

Error state (15): attitude error dtheta of r_I^0 in the inertial frame, IMU0 gyro bias b0, IMU3
gyro bias b3, and the handle's velocity v and position p (inertial frame). The accelerometers drive v and p
(strapdown: dv/dt = R_I^0 f + g_I), and the handle's translation is bounded: a pseudo-measurement
p = 0 each window, whose covariance grows when the operator accelerates. A tilt error makes p run
away quadratically (g dtheta t^2 / 2), so tilt is observed without ever mistaking a handle
acceleration, however long it lasts, for gravity. Multi-rate: the attitude is propagated
every 1 ms tick; the covariance and the two measurement blocks run once per window of
``WINDOW`` ticks, each on its own tick of the window (``SCHEDULE``), so no tick carries more than
one of them. Each piece is one CasADi graph serving the Python reference and the generated C:

* ``mekf_tick`` (every tick): encoders and the joint-rate differentiator; propagation of r0 to
  the sample's instant with the mean of both gyros (IMU3's through the encoders, eq. 9; either
  alone when the other is rejected), trapezoid plus coning, the rotation accumulated in small
  numbers (rot_c, rot_v) that the next window's covariance kernel folds into r0 (float: no
  per-tick rounding of a unit quaternion); the angular-acceleration tracking loop; strapdown
  velocity and
  position; accumulation of the window's measurements, the specific-force sum rotated along with
  the body so it stays in the current frame 0; at the window's end a snapshot of the sums.
* ``mekf_cov_a``, ``mekf_cov_b``: P <- Phi P Phi^T + Q over the window, over two ticks.
* ``mekf_gyro``: IMU3's gyro through the encoders, trapezoidal per tick so the encoder increment
  needs no differentiation: z = mean over the window of the residual = -mean(R_3^0) b0 + b3 + v;
  the noise's correlation with the attitude error is modelled, and only the biases are corrected.
* ``mekf_acc``: the bounded handle position, pseudo-measurement p = 0, with a covariance that
  grows (fast attack, slow release) with the operator's acceleration |f - R^T(-g_I)| and rate.
Updates are Joseph-form (gated on the window having samples of the block), followed by the reset
of the error state: the attitude correction joins the accumulated rotation, b0, b3, v, p are
corrected.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import casadi as ca
import numpy as np

from . import abi
from . import kinematics as kin
from .model import GimbalModel, solve_spd3
from .params import Params

__all__ = ["N_ERR", "N_P", "N_STATE", "N_EST", "N_SENSORS", "N_FLAGS", "WINDOW", "SCHEDULE",
           "CHECK_CHUNK", "CHECK_PHASES", "DETECT_WINDOWS", "state_check_bounds", "state_check_slice", "state_sane", "tick_sane", "DIAG_NAMES",
           "decode_diag", "diag_known",
           "estimator_vector", "wrap_pi", "mekf_functions", "unpack_P", "MekfReference"]

N_ERR, N_P = abi.N_ERR, abi.N_P
N_STATE = abi.STATE.n_reals()
N_EST = abi.PARAMS.n_reals("estimator")
N_SENSORS = abi.SENSORS.n_reals()
N_FLAGS = len(abi.VALID_FLAGS)
N_OUT = abi.MEKF_OUTPUT.n_reals()

WINDOW = 10                      # ticks per update window (100 Hz updates at Ts = 1 ms)
# window phase -> the kernel run after mekf_tick on that tick
# The covariance propagation over two ticks; each measurement block: its gain and state
# correction on one tick, then the Joseph-form covariance update split over three ticks (the
# entries of P are independent given K, U, S). Phase 0 is the tick that snapshots the window.
SCHEDULE = {1: "mekf_cov_a", 2: "mekf_cov_b", 3: "mekf_gyro", 4: "mekf_joseph_a",
            5: "mekf_joseph_b", 6: "mekf_joseph_c", 7: "mekf_acc", 8: "mekf_joseph_a",
            9: "mekf_joseph_b", 0: "mekf_joseph_c"}
SCHEDULE_GYRO = next(k for k, v in SCHEDULE.items() if v == "mekf_gyro")   # its phase

TRACK_ZETA = 0.8      # damping of the angular-acceleration tracking loop
JOSEPH_PARTS = ("mekf_joseph_a", "mekf_joseph_b", "mekf_joseph_c")   # P's packed entries in thirds


# the window's phases that check a slice of the state: all but the gyro block's, the window's
# costliest tick (its worst case is the estimator's)
CHECK_PHASES = tuple(ph for ph in range(WINDOW) if ph != SCHEDULE_GYRO)
CHECK_CHUNK = -(-abi.STATE_CHECKED // len(CHECK_PHASES))   # entries the check sums per tick
# A corrupted entry is caught within DETECT_WINDOWS windows: in place within one; a value that
# the window's kernels carry on before its slice comes round (a sum into its snapshot at the
# window's end, a snapshot into a block's gain, the gain into P) in its new place
DETECT_WINDOWS = 2


def state_check_bounds() -> tuple[tuple[int, int], ...]:
    """(lo, hi) per window phase of the slice of gimbal_state's real vector that the integrity
    check sums: CHECK_CHUNK entries on each of CHECK_PHASES in turn (the last one's the last
    CHECK_CHUNK, overlapping the one before: every slice is as long, and unrolled alike), none
    on the others."""
    n, out, lo = abi.STATE_CHECKED, [], 0
    for ph in range(WINDOW):
        hi = min(lo + CHECK_CHUNK, n) if ph in CHECK_PHASES else lo
        out.append((min(lo, hi - CHECK_CHUNK) if hi > lo else lo, hi))
        lo = hi
    return tuple(out)


def state_check_slice(phase: float) -> slice:
    """The entries of gimbal_state's real vector that the integrity check sums on a tick that
    ends at window phase ``phase`` (:func:`state_check_bounds`), so that each entry is checked
    once per window at a ninth of the cost; all of them when the phase is not an integer of 0 ..
    WINDOW - 1 (a corrupted phase)."""
    n = abi.STATE_CHECKED
    if not (0 <= phase <= WINDOW - 1 and phase == int(phase)):
        return slice(0, n)
    return slice(*state_check_bounds()[int(phase)])


def integer_fields() -> dict[str, tuple[int, int]]:
    """The fields of gimbal_state that hold integers (counters, codes, 0/1 flags) and their
    ranges, all from 0. They are stored as gimbal_real because the kernels are one real vector;
    the integrity check holds each entry to an integer within its range. The window phase and
    ``ready`` are tested on every tick before anything reads them (tick_guard, the power-up)."""
    return {"prev_ok": (0, 1), "q_held": (0, int(HELD_MAX)),
            "fault": (0, 4), "calm": (0, PARITY_RELEASE), "frozen": (0, FROZEN_TICKS),
            "q_sync": (0, ENC_SYNC), "q_start": (0, 1), "raw_ok": (0, 1), "acc_fault": (0, 2),
            "acc_calm": (0, PARITY_RELEASE), "degraded": (0, 1), "deg_run": (0, RESUME_TICKS),
            "held": (0, 1),
            "warm_n": (0, 0), "gate_run": (0, DIVERGE_WINDOWS),
            "diag": (0, 2 ** len(abi.DIAG_FLAGS) - 1), "still_run": (0, STILL_RUN_MAX),
            "gn": (0, WINDOW), "fn": (0, WINDOW),
            "gn_w": (0, WINDOW), "fn_w": (0, WINDOW)}


def integer_entries() -> tuple[tuple[int, int, int], ...]:
    """(index in the state's real vector, lo, hi) of every integer entry, grouped by the window
    phase that checks it: entry i of the index order on the i-th of CHECK_PHASES (mod their
    number), so that the checks spread evenly over the window (the fields cluster in the
    state)."""
    out = []
    for name, (lo, hi) in integer_fields().items():
        k = abi.STATE.offset(name)
        out += [(k + j, lo, hi) for j in range(abi.STATE.field(name).length)]
    out.sort()
    m = len(CHECK_PHASES)
    return tuple(e for ph in range(WINDOW) if ph in CHECK_PHASES
                 for e in out[CHECK_PHASES.index(ph)::m])


def integer_groups() -> list[int]:
    """The first row of each phase's group in :func:`integer_entries` (WINDOW + 1 bounds)."""
    n, m = len(integer_entries()), len(CHECK_PHASES)
    size = [len(range(CHECK_PHASES.index(ph), n, m)) if ph in CHECK_PHASES else 0
            for ph in range(WINDOW)]
    return [sum(size[:p]) for p in range(WINDOW + 1)]


def state_sane(state: np.ndarray) -> bool:
    """The integrity check of the C (state_sane): the slice's magnitudes sum to at most
    abi.STATE_BOUND (False for NaN and inf), and each integer entry of the phase's group
    (:func:`integer_entries`; all of them for a corrupted phase) is an integer within its
    range."""
    ph = float(state[abi.STATE.offset("phase")])
    x = state[state_check_slice(ph)]
    ents, first = integer_entries(), integer_groups()
    if 0 <= ph <= WINDOW - 1 and ph == int(ph):
        ents = ents[first[int(ph)]:first[int(ph) + 1]]
    return bool(np.sum(np.abs(x)) <= abi.STATE_BOUND
                and all(lo <= state[k] <= hi and state[k] == int(state[k]) for k, lo, hi in ents))


def tick_sane(state: np.ndarray) -> bool:
    """The C's tick_guard, before a tick: what the tick would launder before state_sane's slice
    comes round. r0 a unit quaternion within UNIT_TOL (a fold renormalises a wild one into a
    wrong attitude), the rotation since the fold (rot_c, rot_v) below 1 per entry, the phase an
    integer 0 .. WINDOW - 1 (a huge one wraps to 0)."""
    r0 = state[abi.STATE.slice("r0")]
    rot = state[abi.STATE.offset("rot_c"):abi.STATE.offset("rot_v") + 3]
    ph = float(state[abi.STATE.offset("phase")])
    n2 = float(r0 @ r0)
    return bool((1 - abi.UNIT_TOL) ** 2 < n2 < (1 + abi.UNIT_TOL) ** 2 and np.all(np.abs(rot) <= 1)
                and 0 <= ph <= WINDOW - 1 and ph == int(ph))


def estimator_vector(params: Params) -> np.ndarray:
    """The estimator's part of gimbal_params (its ``estimator`` group) from a parameter file."""
    e, s = params.estimator, params.sensors
    if e is None or s is None:
        raise ValueError(f"{params.source}: no [estimator] and [sensors] tables")
    vals = dict(imu0_position=s.imu0_position, imu3_position=s.imu3_position,
                imu0_mounting=kin.rotmat_to_quat(s.imu0_rotation),
                imu3_mounting=kin.rotmat_to_quat(s.imu3_rotation),
                encoder_zero=params.encoders.zero, encoder_direction=params.encoders.direction,
                gyro_range=np.deg2rad(s.gyro_range), accel_range=s.accel_range,
                encoder_resolution=2 * np.pi / 2 ** s.encoder_bits,
                earth_rate_up=abi.EARTH_RATE * np.sin(np.deg2rad(s.latitude)))
    for f in abi.PARAMS.real_fields("estimator"):
        if f.name not in vals:
            vals[f.name] = getattr(e, f.name)
    return abi.PARAMS.pack(vals, "estimator")


def wrap_pi(x, steps: int = 1):
    """x less the multiple of 2 pi that brings it into [-pi, pi), for x within +-(2 steps + 1) pi
    (each step a comparison and a multiply-add: cheaper than floor on a Cortex-M4F); beyond,
    still x modulo 2 pi. Exact (x itself) within [-pi, pi)."""
    for _ in range(steps):
        x = x - (2 * np.pi) * ((x >= np.pi) - (x < -np.pi))
    return x


def _triu_index():
    return [(i, j) for i in range(N_ERR) for j in range(i, N_ERR)]


def unpack_P(packed):
    """Symmetric N_ERR x N_ERR from the packed upper triangle (SX or numpy)."""
    if isinstance(packed, np.ndarray):
        P = np.zeros((N_ERR, N_ERR))
        for k, (i, j) in enumerate(_triu_index()):
            P[i, j] = P[j, i] = packed[k]
        return P
    P = ca.SX.zeros(N_ERR, N_ERR)
    for k, (i, j) in enumerate(_triu_index()):
        P[i, j] = packed[k]
        P[j, i] = packed[k]
    return P


def _pack(P):
    return ca.vertcat(*[P[i, j] for i, j in _triu_index()])


def _rotmat_rows(R):
    return ca.vec(R.T)


def _joseph(P, K, U, S):
    """Joseph form (I - KH) P (I - KH)^T + K R K^T, expanded with U = P H^T and S = H U + R as
    P - K U^T - U K^T + (K S) K^T: the same expression for any K, so rounding in K cannot make P
    lose symmetry (packed storage) or definiteness, at a cost linear in the entries of P."""
    return P - K @ U.T - U @ K.T + (K @ S) @ K.T


def _compose_small(r, c, v):
    """r (x) (1 - c, v) for a small rotation, as r + r (x) (-c, v): the increment is formed from
    small numbers, so in float it keeps its relative precision and only the final sum rounds."""
    inc = ca.vertcat(-r[0] * c - ca.dot(r[1:], v), r[0] * v - c * r[1:] + ca.cross(r[1:], v))
    return r + inc


def _attitude(st):
    """The current r_I^0: the base r0 times the rotation accumulated since the last fold,
    renormalised."""
    r = _compose_small(st["r0"], st["rot_c"], st["rot_v"])
    return r / ca.norm_2(r)


def _rot_compose(rc, rv, c, v):
    """(1 - rc, rv) (x) (1 - c, v), kept in the small quantities."""
    return (rc + c - rc * c + ca.dot(rv, v),
            rv + v - rc * v - c * rv + ca.cross(rv, v))


def _reset(st, dx, R0=None):
    """The error-state correction into the nominal state. The attitude correction joins the
    rotation accumulated since the last fold (small quantities, no rounding of r0: each fold
    rounds r0, and over a periodic motion those roundings add up). ``R0``: the rotation matrix
    of the current attitude; None for a block whose gain has no attitude rows."""
    out = dict(st)
    if R0 is not None:
        th = R0.T @ dx[0:3]                           # the inertial-frame error, in frame 0
        out["rot_c"], out["rot_v"] = _rot_compose(st["rot_c"], st["rot_v"], ca.dot(th, th) / 8,
                                                  th / 2)
    return dict(out,
                b0=st["b0"] + dx[3:6], b3=st["b3"] + dx[6:9],
                vel=st["vel"] + dx[9:12], pos=st["pos"] + dx[12:15])


def _fold(st, r):
    """r0 <- r = r0 (x) (1 - rot_c, rot_v) renormalised (``_attitude(st)``): once per window
    (the small quantities lose relative precision as the accumulated rotation grows)."""
    return dict(st, r0=r, rot_c=ca.DM(0), rot_v=ca.DM.zeros(3))


def _pack_state(d):
    return ca.vertcat(*[d[f.name] for f in abi.STATE.real_fields()])


@dataclass(frozen=True)
class _Inputs:
    """The symbolic inputs the kernels share: the state, one sanitised sample with its use flags,
    the estimator's parameters (each also split by field), and the model's constants."""
    model: GimbalModel
    xs: ca.SX
    sens: ca.SX
    flags: ca.SX
    est: ca.SX

    @property
    def st(self) -> dict:
        return abi.STATE.split(self.xs)

    @property
    def sn(self) -> dict:
        """The sample, calibrated (:func:`_calibrate`)."""
        return abi.SENSORS.split(self.sens)

    @property
    def e(self) -> dict:
        return abi.PARAMS.split(self.est, "estimator")

    @property
    def Ts(self) -> float:
        return self.model.params.controller.Ts

    @property
    def g_I(self) -> ca.DM:
        return ca.DM([0, 0, -self.model.params.gravity])

    def use(self, name: str):
        """The use flag (1/0) of a sensor."""
        return self.flags[abi.ALL_SENSORS.index(name)]

    def kernel(self, name: str, new: dict) -> ca.Function:
        """A window kernel: (state, est) -> state_next."""
        return ca.Function(name, [self.xs, self.est], [_pack_state(new)], ["state", "est"],
                           ["state_next"])


# ---- mekf_calibrate (every tick, before the others) ---------------------------------------------

def _calibrate(I: _Inputs) -> ca.Function:
    """mekf_calibrate: (raw sample, est) -> the sample the kernels take. The IMUs' own axes are
    turned into their frames' (v = R v_imu, R of the mounting quaternion), the encoder readings
    into joint angles, q = direction (reading - zero): modulo 2 pi, as a single-turn encoder
    wraps (every use of q is periodic but the increment, which :func:`_joints` wraps). Its own
    kernel, so that the code exists once for the init, tick and whole-step kernels."""
    raw, e = abi.SENSORS.split(I.sens), I.e
    R0, R3 = kin.quat_rotmat(e["imu0_mounting"]), kin.quat_rotmat(e["imu3_mounting"])
    cal = dict(omega0=R0 @ raw["omega0"], acc0=R0 @ raw["acc0"], omega3=R3 @ raw["omega3"],
               acc3=R3 @ raw["acc3"], q=e["encoder_direction"] * (raw["q"] - e["encoder_zero"]))
    return ca.Function("mekf_calibrate", [I.sens, I.est],
                       [ca.vertcat(*[cal[n] for n in abi.ALL_SENSORS])], ["sensors", "est"],
                       ["sensors_cal"])


# ---- mekf_tick (every tick) -------------------------------------------------------------------

# ---- fault detection and isolation (every tick, before the rest; docs/mekf.md) ----------------

FROZEN_TICKS = 10         # an IMU sensor whose 3 axes repeat bit for bit this many samples: frozen
PARITY_CHI2 = 100.0       # per-tick consistency test: |e|^2 > this times 3 sigma^2 (10 sigma)
PARITY_REL = 0.02         # and more than this fraction of |omega0| + |omega3| (scale factors)
PARITY_RELEASE = 20       # consistent ticks that release a blamed sensor
RESYNC_TICKS = 20         # degraded ticks after which all three blamed, every sensor reading, take
                          # the encoders as they are (the monitor's geometry from the prediction)
ENC_TOL = 2e-3            # rad: an encoder sample this far off its gyro prediction is rejected
ENC_GROWTH_GYRO = 0.05    # rad/s: the tolerance growing with the time dead-reckoned on the gyros
ENC_GROWTH_HELD = 1.0     # rad/s: ... or on the held joint rate (no gyro prediction)
DR_DET_MIN = 0.2          # |det J3w| below which the gyros give no joint-rate prediction
ENC_SYNC = 10             # moving increments matching the gyros that re-synchronise an encoder
ENC_SYNC_RATE = 0.2       # rad/s: an increment matches the gyros' joint rate within this
HELD_MAX = 1.0e6          # cap of the q_held counters (ticks)
CHI2_GATE_GYRO = 40.0     # chi-square (3 dof) gates of the two measurement blocks
CHI2_GATE_ACC = 40.0
STILL_WINDOWS = 10        # windows of a still handle in a row before the still block (0.1 s)
STILL_RUN_MAX = 1000      # cap of still_run
STILL_SIGMAS = 2.0        # still window: IMU0's rate within 2 gyro-noise sigmas, mean square
STILL_DQ = 0.05           # rad/s: and every filtered joint rate within this (eq. 9's residual
                          # errs with the joints' speed: a camera swinging after the power-up)
DIVERGE_WINDOWS = 20      # accelerometer windows gated in a row that re-initialise
RESUME_TICKS = 200        # degraded this long: the estimate is re-initialised when sensors return
BIAS_KEEP = 5.0           # a re-initialisation keeps gyro biases within this many init_bias_sigma
DEG_ACCEL = 10.0          # rad/s^2: the handle's angular acceleration the extrapolation misses
                          # while degraded (the tilt's sigma grows as DEG_ACCEL t^2 / 2) ...
DEG_LIN_ACCEL = 2.0       # m/s^2: ... and its acceleration (the velocity's as DEG_LIN_ACCEL t)
HOLD_TAU = 0.05           # s: with no gyro the held rate decays with this time constant (a hand's
                          # rate is correlated over a fraction of its motion's period; held, a
                          # rate integrated over a long outage would turn the estimate by radians)
EXTRAP_TIME = 0.1         # s: ... after it has gone on at the tracked angular acceleration this long
                          # (over a fraction of the motion's period, so is the hand's acceleration)
EXTRAP_ACCEL = 50.0       # rad/s^2: ... clipped to this per axis (a hand's; a knock's spike in the
                          # tracked acceleration, extrapolated, would turn the estimate by radians)
HOLD_FIX_EXTRA = 10       # ticks: a hold of up to EXTRAP_TIME and this many more is corrected
                          # when a gyro reads again (its decay has barely begun)
REINIT_TILT_SIGMA = 0.3   # rad: a re-initialisation's tilt from one sample of a moving handle
REINIT_VELOCITY_SIGMA = 1.0   # m/s: ... and its velocity, unknown
ACC_TOL = 15.0            # m/s^2: the two accelerometers disagree (lever arms taken out; the
                          # offset gimbals reach 4.2 fault-free, the origin motion from dq)
_IMU_SENSORS = ("omega0", "acc0", "omega3", "acc3")


def _solve3(A, b):
    """A^-1 b for a 3x3 A by its adjugate (Cramer): no pivoting needed where |det A| is bounded
    away from 0, as it is where this is used."""
    c0, c1, c2 = A[:, 0], A[:, 1], A[:, 2]
    det = ca.dot(c0, ca.cross(c1, c2))
    return ca.vertcat(ca.dot(b, ca.cross(c1, c2)), ca.dot(c0, ca.cross(b, c2)),
                      ca.dot(c0, ca.cross(c1, b))) / det


DIAG_NAMES = tuple(f.name.removeprefix("GIMBAL_MEKF_").lower() for f in abi.DIAG_FLAGS)


def _diag(base, **entries) -> ca.SX:
    """gimbal_state.diag: ``base`` plus 2^i for each named diagnosis (DIAG_NAMES, the i-th of
    abi.DIAG_FLAGS) that is 1 (each entry 0/1; a diagnosis is set by one kernel of a tick)."""
    unknown = set(entries) - set(DIAG_NAMES)
    if unknown:
        raise KeyError(f"no diagnosis {sorted(unknown)}")
    return base + sum(float(2 ** DIAG_NAMES.index(n)) * v for n, v in entries.items())


def diag_known(code: float) -> bool:
    """A gimbal_state.diag value that is a code (the C's mekf_schedule: else the tick's
    diagnoses are lost, and the state is re-initialised, REINIT)."""
    return 0 <= code < 2 ** len(DIAG_NAMES)


def decode_diag(code: float) -> tuple[str, ...]:
    """The names of the diagnoses set in a gimbal_state.diag value."""
    if not diag_known(code):                        # as the C: none from a corrupted value
        return ()
    c = int(code)
    return tuple(n for i, n in enumerate(DIAG_NAMES) if (c >> i) & 1)


def _frozen(I: _Inputs, raw: dict):
    """Per IMU sensor: frozen (1/0), the count of repeats, the sum of the sample's axes. A
    sample repeats when the sum of its axes does (a live sensor's sums do not repeat
    FROZEN_TICKS times in a row either: one comparison instead of three)."""
    st, sn = I.st, I.sn
    sums = [ca.sum1(sn[n]) for n in _IMU_SENSORS]
    frozen, count = {}, []
    for k, n in enumerate(_IMU_SENSORS):
        c = (st["frozen"][k] + 1) * (raw[n] * (sums[k] == st["last"][k]))
        count.append(ca.fmin(c, FROZEN_TICKS))
        frozen[n] = c >= FROZEN_TICKS - 1
    return frozen, count, sums


def _fdi(I: _Inputs) -> dict:
    """The sample's faults, from the redundancy of eq. (9): omega3 = R_3^0 omega0 + J3w dq
    (docs/mekf.md, fault detection).

    * frozen IMU sensors (:func:`_frozen`) are excluded while they repeat;
    * the consistency monitor: the per-tick parity residual
      e = mean(omega3 - R_3^0 omega0) - J3w dq_inc / Ts - (b3 - R_3^0 b0) over the tick, from the
      samples as read (previous tick's R_3^0 and J3w: the difference is second order). Its noise
      per axis is sigma^2 = sg2 + senc2 (the gyro block's R at one tick). When it exceeds
      PARITY_CHI2 3 sigma^2 (plus PARITY_REL of the rates, for scale-factor errors), the sensor
      whose sample changed most since the last consistent tick is blamed (a knock, a spike, a
      railed or a dropped reading is a jump of the faulty sensor; a healthy pair follows the
      true motion, which keeps the residual small), all three when more than one jumped, and
      excluded until PARITY_RELEASE consistent ticks;
    * the encoders against their prediction (:func:`_encoder_test`).
    Returns the effective use flags, the encoder's per-axis verdict and whether every sensor
    reads (valid, in range, not frozen: ``all_live``)."""
    st, sn, e, Ts = I.st, I.sn, I.e, I.Ts
    raw = {n: I.use(n) for n in abi.ALL_SENSORS}
    frozen, count, sums = _frozen(I, raw)
    live = {n: raw[n] * (1 - frozen[n]) if n in frozen else raw[n] for n in abi.ALL_SENSORS}
    # the monitor, on the samples as read
    R30p = ca.reshape(st["R30_prev"], 3, 3).T
    Jp = ca.reshape(st["J_prev"], 3, 3).T
    m_now = sn["omega3"] - R30p @ sn["omega0"]
    dq_raw = wrap_pi(sn["q"] - st["q_raw_prev"]) * (1 / Ts)
    ok = live["omega0"] * live["omega3"] * live["q"]
    mon = ok * st["raw_ok"]
    res = (m_now + st["m_prev"]) / 2 - Jp @ dq_raw - (st["b3"] - R30p @ st["b0"])
    w2 = ca.dot(sn["omega0"], sn["omega0"]) + ca.dot(sn["omega3"], sn["omega3"])
    thr = (PARITY_CHI2 * 3 * (e["gyro_noise"] ** 2 / Ts + (e["encoder_resolution"] ** 2 / 6)
                              / Ts ** 2) + 2 * PARITY_REL ** 2 * w2)
    alarm = mon * (ca.dot(res, res) > thr)
    d0, d3 = sn["omega0"] - st["w0_ok"], sn["omega3"] - st["w3_ok"]
    de = Jp @ (dq_raw - st["dq"])
    n0, n3, ne = ca.dot(d0, d0), ca.dot(d3, d3), ca.dot(de, de)
    all_live = live["omega0"]
    for n in abi.ALL_SENSORS[1:]:
        all_live = all_live * live[n]
    # more than one sensor jumped by more than the residual allows: all three are suspect (a
    # common fault, a bus or a power glitch): 4, none is used until they agree again
    several = ((n0 > thr) + (n3 > thr) + (ne > thr)) >= 2
    blame = ca.if_else(several, 4, ca.if_else(n0 >= ca.fmax(n3, ne), 1,
                                              ca.if_else(n3 >= ne, 2, 3)))
    onset = alarm * (st["fault"] == 0)
    calm = ca.if_else(alarm > 0, 0, ca.if_else(mon > 0, ca.fmin(st["calm"] + 1, PARITY_RELEASE),
                                                st["calm"]))
    fault = ca.if_else(onset > 0, blame, ca.if_else(calm >= PARITY_RELEASE, 0, st["fault"]))
    calm = ca.if_else(fault == 0, 0, calm)
    consistent = mon * (1 - alarm)
    # all three blamed: a tick on which they agree, both gyros' samples new (a stuck bus repeats
    # its readings; all at 0 agree), uses the gyros rather than extrapolating to the release
    fresh = (count[_IMU_SENSORS.index("omega0")] == 0) * (count[_IMU_SENSORS.index("omega3")] == 0)
    common = ca.fmax(fault != 4, consistent * fresh)
    ug0 = live["omega0"] * (fault != 1) * common
    ug3 = live["omega3"] * (fault != 2) * common
    # all blamed, every sensor reading again, still alarmed: the residual's joints, predicted,
    # may be too far off after a fast blackout; the joints start again from the encoders
    resync = (fault == 4) * all_live * (st["deg_run"] >= RESYNC_TICKS)
    enc = _encoder_test(I, live["q"] * (fault < 3), ug0 * ug3 * ca.fmax(consistent, fault == 3),
                        Jp, R30p, m_now, dq_raw, resync)
    ax_ok = enc["ax_ok"]
    ue = ax_ok[0] * ax_ok[1] * ax_ok[2]
    use = dict(live, omega0=ug0, omega3=ug3, q=ue)
    eff = ca.vertcat(*[use[n] for n in abi.ALL_SENSORS])
    return dict(flags=eff, ax_ok=ax_ok, q_pred=enc["q_pred"], dq_pred=enc["dq_pred"],
                consistent=consistent, all_live=all_live, resync=resync,
                state=dict(frozen=ca.vertcat(*count), fault=fault, calm=calm,
                           w0_ok=ca.if_else(consistent > 0, sn["omega0"], st["w0_ok"]),
                           w3_ok=ca.if_else(consistent > 0, sn["omega3"], st["w3_ok"]),
                           last=ca.vertcat(*sums),
                           q_raw_prev=sn["q"], raw_ok=ok, q_sync=enc["sync"],
                           q_held=ca.if_else(ax_ok > 0, ca.DM.zeros(3),
                                             ca.fmin(st["q_held"] + 1, HELD_MAX))),
                diag=dict(fault_omega0=ca.fmax(fault == 1, fault == 4),
                          fault_omega3=ca.fmax(fault == 2, fault == 4),
                          fault_q=ca.fmax(fault >= 3, live["q"] * (1 - ue)),
                          frozen=ca.fmax(ca.fmax(frozen["omega0"], frozen["acc0"]),
                                         ca.fmax(frozen["omega3"], frozen["acc3"]))))


def _encoder_test(I: _Inputs, usable, vouched, Jp, R30p, m_now, dq_raw, force) -> dict:
    """Each encoder axis against its prediction q_prev + Ts dq_pred, dq_pred the gyros' joint
    rate J3w^-1 (omega3 - R_3^0 omega0) less the biases where the monitor ``vouched`` for them
    and |det J3w| > DR_DET_MIN, else the filtered rate. A sample within the tolerance (growing
    while dead-reckoned) is accepted. One off it is accepted again, re-synchronised, once
    ENC_SYNC of its increments in a row moved and matched the gyros' joint rate within
    ENC_SYNC_RATE: the encoder is absolute, the prediction drifts. A reading stuck or frozen
    does not move, and a jump does not match, so neither re-synchronises.
    After an initialisation that had no joint rate (q_start 1) there is nothing to predict
    with: usable samples are accepted as they are until the differentiator has started from an
    increment between two of them (:func:`_joints`). ``force``: the monitor's re-synchronisation
    (:func:`_fdi`), every axis accepted as it reads."""
    st, sn, Ts = I.st, I.sn, I.Ts
    gyro_dr = vouched * (ca.fabs(ca.dot(Jp[:, 0], ca.cross(Jp[:, 1], Jp[:, 2]))) > DR_DET_MIN)
    Jp_safe = ca.if_else(gyro_dr > 0, Jp, ca.DM.eye(3))
    dq_gyro = _solve3(Jp_safe, m_now - (st["b3"] - R30p @ st["b0"]))
    dq_pred = ca.if_else(gyro_dr > 0, dq_gyro, st["dq"])
    q_pred = st["q_prev"] + Ts * dq_pred
    growth = ca.if_else(gyro_dr > 0, ENC_GROWTH_GYRO, ENC_GROWTH_HELD) * Ts
    near = ca.fabs(wrap_pi(sn["q"] - q_pred)) <= ENC_TOL + growth * st["q_held"]
    match = gyro_dr * (dq_raw != 0) * (ca.fabs(dq_raw - dq_gyro) <= ENC_SYNC_RATE)
    miss = (1 - gyro_dr * (ca.fabs(dq_raw - dq_gyro) <= ENC_SYNC_RATE)) * (dq_raw != 0)
    sync = usable * (1 - near) * (1 - miss) * ca.fmin(st["q_sync"] + match, ENC_SYNC)
    ok = usable * ca.fmax(ca.fmax(near, sync >= ENC_SYNC), st["q_start"])
    return dict(ax_ok=ca.fmax(ok, force),
                q_pred=q_pred, dq_pred=dq_pred, sync=sync)


def _joints(I: _Inputs, fd: dict) -> dict:
    """Encoders (per axis: the sample, or its prediction when rejected or off it; see
    :func:`_fdi`), the joint-rate differentiator, R_3^0 and J3w at q. The differentiator runs
    on an axis accepted on this tick and the last; otherwise the predicted rate stands in. After
    an initialisation without a rate (q_start 1), the first such increment is the rate itself
    (the filter's gain 1): from 0, the filter would lag a moving joint, and the encoder test
    would reject it."""
    st, sn, e, Ts = I.st, I.sn, I.e, I.Ts
    ok = fd["ax_ok"]
    q = ca.if_else(ok > 0, sn["q"], fd["q_pred"])
    dq_inc = wrap_pi(q - st["q_prev"])          # across the wrap at +-pi
    alpha = Ts / (e["dq_filter_tau"] + Ts)
    run = ok * (st["q_held"] == 0)
    gain = ca.fmax(alpha, st["q_start"])
    dq = ca.if_else(run > 0, st["dq"] + gain * (dq_inc / Ts - st["dq"]), fd["dq_pred"])
    R03 = kin.quat_rotmat(I.model.chain.r03(q))
    J = I.model.J3w_rt(q, ca.DM.zeros(10), ca.DM.zeros(9))
    return dict(q=q, dq_inc=dq_inc, dq=dq, R03=R03, R30=R03.T, J=J,
                q_start=ca.fmax(st["q_start"], fd["resync"]) * (1 - run))


def _base_rate(I: _Inputs, j: dict) -> dict:
    """The bias-corrected base rate (IMU0's gyro; fallback IMU3's through the encoders, eq. 9;
    else extrapolated: for EXTRAP_TIME at the tracked angular acceleration, then decaying
    with HOLD_TAU; a short hold's integral corrected on the first gyro tick after it) and the
    type-2 tracking loop on the raw rate that gives the handle's
    angular acceleration to the rotational feedforward: its rate output follows a linearly
    growing rate without lag, so the slope errs only at second order in f / domega_bandwidth.
    (w0 + b0: the bias steps of the updates are no acceleration.)"""
    st, sn, e, Ts = I.st, I.sn, I.e, I.Ts
    ug0, ug3, ue = I.use("omega0"), I.use("omega3"), I.use("q")
    b0, b3 = st["b0"], st["b3"]
    # eq. (9) solved for omega0, with the encoder increments rather than the filtered rate
    # (which lags a moving joint by dq_filter_tau: integrated, an attitude error). An increment
    # is the mean rate over its tick, half a tick behind t_k; extrapolated to t_k from the last
    # two, since a rate half a tick late, integrated, leaves the attitude (Ts/2) times the
    # change of the joints' rate behind (a heading error while IMU0's gyro is excluded)
    dq_k = (1.5 / Ts) * j["dq_inc"] - (0.5 / Ts) * st["dq_inc_prev"]
    w_from3 = j["R03"] @ (sn["omega3"] - b3 - j["J"] @ dq_k)
    # the Earth's rotation about the vertical, in frame 0 (R^T e_z: the third row of R(r0)), is
    # no motion of the handle against the local level; its horizontal part, which depends on
    # the unknown heading, stays in the biases
    eps = e["earth_rate_up"] * st["up0"]
    # no gyro: deg_run counts the ticks since (docs/mekf.md, degraded torque)
    dw = ca.fmin(ca.fmax(st["trk_dw"], -EXTRAP_ACCEL), EXTRAP_ACCEL)
    held = ca.if_else(st["deg_run"] < round(EXTRAP_TIME / Ts), st["omega0"] + Ts * dw,
                      float(np.exp(-Ts / HOLD_TAU)) * st["omega0"])
    no_gyro = (1 - ug0) * (1 - ug3 * ue)
    w0 = ca.if_else(ug0 > 0, sn["omega0"] - b0 - eps,
                    ca.if_else(ug3 * ue > 0, w_from3 - eps, held))
    # the first gyro tick after a short hold: the rate over the hold is taken as the quadratic
    # through its start (rate and tracked acceleration, which the extrapolation went on at) and
    # this tick's rate, instead of the extrapolation. Their integrals differ by
    # n Ts / 3 (w0 - the last held rate) (docs/mekf.md, degraded torque)
    # (the propagation's weight s of that difference: 0 on every other tick). Not where the
    # rate jumped by more than a hand's acceleration (EXTRAP_ACCEL per axis) over the hold
    # could: a reading that far off is no end of the same motion, and its share would turn the
    # estimate by radians
    n = st["deg_run"]
    d = w0 - st["omega0"]
    hold_s = (st["held"] * (1 - no_gyro) * (n <= round(EXTRAP_TIME / Ts) + HOLD_FIX_EXTRA)
              * (ca.dot(d, d) <= (3 * (EXTRAP_ACCEL * Ts) ** 2) * (n * n)) * (Ts / 3)) * n
    wn = 2 * np.pi * e["domega_bandwidth"]
    k1, k2 = 2 * TRACK_ZETA * wn * Ts, (wn * Ts) ** 2
    trk_pred = st["trk_w"] + Ts * st["trk_dw"]
    trk_e = (w0 + b0) - trk_pred
    return dict(w0=w0, held=no_gyro, hold_s=hold_s, trk_w=trk_pred + k1 * trk_e,
                domega0=st["trk_dw"] + (k1 / Ts) * trk_e,          # = (trk_w - st.trk_w) / Ts
                trk_dw=st["trk_dw"] + (k2 / Ts) * trk_e)


def _propagation(I: _Inputs, j: dict, w0, hold_s) -> dict:
    """r0 to this sample's instant t_k over [t_{k-1}, t_k] with the rate at both ends (trapezoid
    plus the coning term of a linearly varying rate; not r0 (x) exp(omega_k Ts), which would run
    one tick ahead of the encoders it is combined with), and this tick's IMU3-gyro residual.

    Both gyros drive the attitude when both are valid: IMU3's rate through the encoders (eq. 9)
    is a second, independent measurement of omega0. Its tick increment is IMU0's plus
    Rbar^T (z1 - (b3 - Rbar b0)) Ts; the equal-weight mean halves the gyro noise variance, and
    (sum and difference of two equal-variance noises) leaves the attitude noise uncorrelated with
    the gyro block's measurement z1. The encoder increments telescope."""
    st, sn, Ts = I.st, I.sn, I.Ts
    ug0, ug3, ue = I.use("omega0"), I.use("omega3"), I.use("q")
    w_prev = st["omega0"]
    m = sn["omega3"] - j["R30"] @ sn["omega0"]          # residual (trapezoid over [k-1, k]):
    R30_prev = ca.reshape(st["R30_prev"], 3, 3).T       # z1 = b3 - Rbar b0 + noise
    J_prev = ca.reshape(st["J_prev"], 3, 3).T
    g1 = ug0 * ug3 * ue * st["prev_ok"]
    z1 = (m + st["m_prev"]) / 2 - (j["J"] + J_prev) / 2 @ j["dq_inc"] / Ts
    Rbar = (j["R30"] + R30_prev) / 2
    own = ug0 * (1 - 0.5 * g1)                          # IMU0's weight in the propagation
    # (w_prev + w0) Ts / 2 + hold_s (w0 - w_prev): the trapezoid, and the correction of a hold
    # (:func:`_base_rate`)
    th = (w_prev * (Ts / 2 - hold_s) + w0 * (Ts / 2 + hold_s) + ca.cross(w_prev, w0) * (Ts ** 2 / 12)
          + (0.5 * g1 * Ts) * (Rbar.T @ (z1 - (st["b3"] - Rbar @ st["b0"]))))
    th2 = ca.dot(th, th)
    # exp(th/2) to third order in th, as (1 - c, v). In float a unit quaternion rounded every tick walks
    # off (one-sided rounding in the products and the renormalisation), so the tick's rotation
    # is accumulated exactly in the small quantities (rot_c, rot_v), which keep their relative
    # precision, and folded into r0 once per window (mekf_cov_a).
    c, v = th2 / 8, th / 2 * (1 - th2 / 24)
    rot_c, rot_v = _rot_compose(st["rot_c"], st["rot_v"], c, v)
    return dict(m=m, z1=z1, Rbar=Rbar, g1=g1, own=own, rot_c=rot_c, rot_v=rot_v,
                r0=_attitude(dict(st, rot_c=rot_c, rot_v=rot_v)),
                dRt=kin.quat_rotmat(ca.vertcat(1 - c, v)).T)     # old frame 0 -> new


def _strapdown(I: _Inputs, j: dict, w0, r0, vouched) -> dict:
    """Both accelerometers, centripetal lever-arm terms removed, in frame 0, and the strapdown
    translation of frame 0's origin (held when no accelerometer is valid). The lever-arm term
    domega x r integrates exactly over the tick to (omega_k - omega_{k-1}) x r, so no
    differentiated gyro is needed; likewise the motion of frame 3's origin (offset gimbals).
    ``vouched``: the gyro monitor found this tick's rates consistent (the lever-arm terms
    depend on them: only then are the accelerometers compared, :func:`_acc_monitor`)."""
    st, sn, e, Ts = I.st, I.sn, I.e, I.Ts
    ua0, ua3 = I.use("acc0"), I.use("acc3")
    ug3, ue = I.use("omega3"), I.use("q")
    w3 = sn["omega3"] - st["b3"]
    f0 = sn["acc0"] - ca.cross(w0, ca.cross(w0, e["imu0_position"]))
    f3 = sn["acc3"] - ca.cross(w3, ca.cross(w3, e["imu3_position"]))
    u3 = ua3 * ue * ug3
    dv0 = f0 * Ts - ca.cross(w0 - st["omega0"], e["imu0_position"])
    dv3 = j["R03"] @ (f3 * Ts - ca.cross(w3 - st["omega3_prev"], e["imu3_position"]))
    vo3 = _origin3_velocity(I, j["q"], j["dq"], w0)
    if vo3 is not None:
        # frame 3's origin moves relative to frame 0's: its inertial acceleration, in frame 0,
        # is w0 x vo3 + d/dt vo3, the latter integrating exactly over the tick
        dv3 = dv3 - ca.cross(w0, vo3) * Ts - (vo3 - st["vo3_prev"])
    mon = _acc_monitor(I, ua0, u3, dv0, dv3, vouched)
    ua0, u3 = mon["ua0"], mon["u3"]
    n_acc = ua0 + u3
    g2 = ca.if_else(n_acc > 0, 1, 0)
    dv = (ua0 * dv0 + u3 * dv3) / ca.fmax(n_acc, 1)
    vel = st["vel"] + g2 * (kin.quat_rotmat(r0) @ dv + I.g_I * Ts)
    return dict(w3=w3, f0=f0, f3=f3, ua0=ua0, u3=u3, g2=g2, dv=dv, vel=vel,
                pos=st["pos"] + Ts * vel, vo3=st["vo3_prev"] if vo3 is None else vo3,
                state=mon["state"], diag=mon["diag"])


def _acc_monitor(I: _Inputs, ua0, u3, dv0, dv3, vouched) -> dict:
    """The two accelerometers against each other: both measure the specific force of frame 0's
    origin once the lever arms (and the motion of frame 3's origin) are taken out. When they
    differ by more than ACC_TOL, the one whose sample moved most since the last consistent
    tick is blamed and left out of the strapdown until ACC_RELEASE consistent ticks (as the gyro
    monitor of :func:`_fdi`; a rail, a spike, a dropped reading is a jump)."""
    st, sn, Ts = I.st, I.sn, I.Ts
    both = ua0 * u3 * vouched
    ra = (dv0 - dv3) * (1 / Ts)
    alarm = both * (ca.dot(ra, ra) > ACC_TOL ** 2)
    d0, d3 = sn["acc0"] - st["a0_ok"], sn["acc3"] - st["a3_ok"]
    blame = ca.if_else(ca.dot(d0, d0) >= ca.dot(d3, d3), 1, 2)
    calm = ca.if_else(alarm > 0, 0, ca.if_else(both > 0, ca.fmin(st["acc_calm"] + 1,
                                                                  PARITY_RELEASE), st["acc_calm"]))
    fault = ca.if_else(alarm * (st["acc_fault"] == 0) > 0, blame,
                       ca.if_else(calm >= PARITY_RELEASE, 0, st["acc_fault"]))
    consistent = both * (1 - alarm)
    return dict(ua0=ua0 * (fault != 1), u3=u3 * (fault != 2),
                state=dict(acc_fault=fault, acc_calm=ca.if_else(fault == 0, 0, calm),
                           a0_ok=ca.if_else(consistent > 0, sn["acc0"], st["a0_ok"]),
                           a3_ok=ca.if_else(consistent > 0, sn["acc3"], st["a3_ok"])),
                diag=dict(fault_acc0=fault == 1, fault_acc3=fault == 2))


def _origin3_velocity(I: _Inputs, q, dq, w0):
    """The velocity of frame 3's origin relative to frame 0's, frame 0 (the base's rotation
    included): d o3/dq dq + w0 x o3; None where all origins coincide (the paper's gimbal)."""
    qs = ca.SX.sym("q", 3)
    o3 = I.model.chain.origin_chain(qs)[2][1]
    if o3 is None:
        return None
    o3f = ca.Function("o3", [qs], [o3, ca.jacobian(o3, qs)])
    o, Jo = o3f(q)
    return Jo @ dq + ca.cross(w0, o)


def _window_sums(I: _Inputs, pr: dict, sd: dict, w0) -> dict:
    """This tick's terms added to the window's measurement sums (the specific-force sum rotated
    along with the body, so it stays in the current frame 0); at the window's end the sums are
    snapshot for the window's kernels and restarted."""
    st, Ts = I.st, I.Ts
    g1, g2, dRt = pr["g1"], sd["g2"], pr["dRt"]
    sums = dict(gz=st["gz"] + g1 * pr["z1"], gR=st["gR"] + g1 * _rotmat_rows(pr["Rbar"]),
                gn=st["gn"] + g1,
                fa=dRt @ st["fa"] + g2 * sd["dv"] / Ts, fn=st["fn"] + g2,
                fw=st["fw"] + g2 * ca.dot(w0, w0))
    phase = st["phase"] + 1
    wrap = phase >= WINDOW
    # the still block's rate in frame 3, R_3^0 omega0~ (= omega3~ - m) plus half the residual:
    # the mean of both gyros' base rates through eq. (9); summed until the gyro kernel takes it
    out = dict(phase=ca.if_else(wrap, 0, phase),
               ws=st["ws"] + g1 * (I.sn["omega3"] - pr["m"] + 0.5 * pr["z1"]))
    for k, v in sums.items():
        out[k] = ca.if_else(wrap, ca.DM.zeros(v.shape), v)
        out[k + "_w"] = ca.if_else(wrap, v, dRt @ st["fa_w"] if k == "fa" else st[k + "_w"])
    return out


def _tick(I: _Inputs) -> ca.Function:
    """mekf_tick: (state, sensors, flags, est) -> (state_next, gimbal_mekf_output's reals)."""
    fd = _fdi(I)
    flags_in = I.flags
    I = dataclasses.replace(I, flags=fd["flags"])          # the sample as the monitor lets it
    st, sn, e = I.st, I.sn, I.e
    ug0, ug3, ue = I.use("omega0"), I.use("omega3"), I.use("q")
    j = _joints(I, fd)
    br = _base_rate(I, j)
    w0 = br["w0"]
    pr = _propagation(I, j, w0, br["hold_s"])
    r0 = pr["r0"]
    sd = _strapdown(I, j, w0, r0, fd["consistent"])
    # the estimate is extrapolated, not measured: no gyro drives the attitude, or no encoder
    # sample and no gyro prediction for the joints (docs/mekf.md, degraded torque)
    degraded = ca.fmax(br["held"], (1 - ue) * (1 - ug0 * ug3))
    # back from a long extrapolation: the estimate is not worth keeping (RESUMED re-initialises);
    # so too when still degraded with every sensor reading again (a backstop: a monitor that
    # stayed alarmed would leave the motors at zero torque for good)
    resumed = (st["deg_run"] >= RESUME_TICKS) * ca.fmax(1 - degraded, fd["all_live"])
    deg_run = degraded * ca.fmin(st["deg_run"] + 1, RESUME_TICKS)
    # the extrapolated rate errs as the hand's acceleration changes, and the strapdown misses
    # its motion: after n degraded ticks the tilt's sigma is DEG_ACCEL (n Ts)^2 / 2 and the
    # velocity's DEG_LIN_ACCEL n Ts; this tick's share of those variances
    # (4 n^3 and 2 n: the increments of n^4 and n^2 to leading order)
    n2 = deg_run * deg_run
    deg_var = st["deg_var"] + degraded * ca.vertcat(
        (DEG_ACCEL * I.Ts ** 2 / 2) ** 2 * 4 * n2 * deg_run, (DEG_LIN_ACCEL * I.Ts) ** 2 * 2 * deg_run)
    new = dict(st, rot_c=pr["rot_c"], rot_v=pr["rot_v"], pos=sd["pos"], vel=sd["vel"],
               q_prev=j["q"], dq_inc_prev=j["dq_inc"], dq=j["dq"], q_start=j["q_start"], m_prev=pr["m"], trk_w=br["trk_w"], trk_dw=br["trk_dw"],
               R30_prev=_rotmat_rows(j["R30"]), J_prev=_rotmat_rows(j["J"]),
               prev_ok=ug0 * ug3 * ue, own_gyro=pr["own"],
               omega0=w0, omega3_prev=sd["w3"],
               vo3_prev=sd["vo3"], **fd["state"], **sd["state"],
               degraded=degraded, deg_run=deg_run, deg_var=deg_var, held=br["held"],
               diag=_diag(0, **fd["diag"], **sd["diag"], degraded=degraded, resumed=resumed),
               **_window_sums(I, pr, sd, w0))
    w3_out = ca.if_else(ug3 > 0, sd["w3"], j["R30"] @ w0 + j["J"] @ j["dq"])
    # IMU0's specific force moved to frame 0's origin (centripetal and, with the tracked angular
    # acceleration, tangential terms): the controller's acc0. (The IMU3 fallback leaves out the
    # acceleration of frame 3's origin, which is small next to the specific force's g.)
    acc0_O = ca.if_else(sd["ua0"] > 0,
                        sd["f0"] - ca.cross(br["domega0"], e["imu0_position"]),
                        ca.if_else(sd["u3"] > 0, j["R03"] @ sd["f3"],
                                   kin.quat_rotmat(r0).T @ (-I.g_I)))
    out = dict(r0=r0, omega0=w0, dr0=kin.quat_rate(r0, w0),
               r3=kin.quat_mul(r0, I.model.chain.r03(j["q"])),        # eq. (18)
               omega3=w3_out, dq=j["dq"], acc0=acc0_O, q=j["q"], domega0=br["domega0"])
    return ca.Function("mekf_tick", [I.xs, I.sens, flags_in, I.est],
                       [_pack_state(new),
                        ca.vertcat(*[out[f.name] for f in abi.MEKF_OUTPUT.real_fields()])],
                       ["state", "sensors", "flags", "est"], ["state_next", "out"])


# ---- the window kernels (one per tick of the window, SCHEDULE) ----------------------------------

def _window_frame(I: _Inputs) -> dict:
    """What the window kernels share: P, the current attitude and its rotation matrix."""
    r0c = _attitude(I.st)
    return dict(P=unpack_P(I.st["P"]), r0c=r0c, R0c=kin.quat_rotmat(r0c))


COV_SPLIT = 24      # packed entries of the new P on the first cov tick (about half the work)
_SCRATCH = ("jK", "jU", "jS")   # free between the last Joseph tick and the gyro block


def _cov(I: _Inputs) -> dict[str, ca.Function]:
    """mekf_cov_a / _b: fold the window's rotation into r0, P <- Phi P Phi^T + Q over the window,
    over two ticks: the first computes Phi's varying blocks and the first COV_SPLIT entries of
    the new P into the scratch of the Joseph update (free then), the second the rest from the
    still unchanged P with the same Phi, and then installs both halves.

    dtheta is the attitude error in the inertial frame, so its vertical (the yaw, which no sensor
    here observes and whose variance grows to degrees) is one coordinate: in frame-0 coordinates
    the small tilt variances would be differences of that large one, and in float the covariance
    propagation then lost the tilt to rounding (docs/mekf.md)."""
    st, e, Tw = I.st, I.e, WINDOW * I.Ts
    w = _window_frame(I)
    own, R0c = st["own_gyro"], w["R0c"]
    R03s = kin.quat_rotmat(I.model.chain.r03(st["q_prev"]))
    fbar = st["fa_w"] / ca.fmax(st["fn_w"], 1)                        # window mean, frame 0
    qg = e["gyro_noise"] ** 2 * Tw * (own ** 2 + (1 - own) ** 2)      # weighted mean of gyros
    blocks = ca.vertcat(_rotmat_rows(-own * Tw * R0c), _rotmat_rows((own - 1) * Tw * R0c @ R03s),
                        Tw * (R0c @ fbar), qg, st["deg_var"])
    scratch = ca.vertcat(*[st[k] for k in _SCRATCH])
    sizes = [abi.STATE.field(k).length for k in _SCRATCH]

    def new_P(P, b):
        """Phi P Phi^T + Q, packed, from Phi's blocks b: F's rows are dtheta' = -own R0c b0 +
        (own - 1) R0c R03 b3, dv' = -[R0c fbar]x dtheta, dp' = dv."""
        a1, a3 = ca.reshape(b[0:9], 3, 3).T, ca.reshape(b[9:18], 3, 3).T
        I3, Z3 = ca.SX.eye(3), ca.SX.zeros(3, 3)
        F = ca.vertcat(ca.horzcat(Z3, a1, a3, Z3, Z3), ca.SX.zeros(6, N_ERR),
                       ca.horzcat(-kin.skew(b[18:21]), Z3, Z3, Z3, Z3),
                       ca.horzcat(Z3, Z3, Z3, Tw * I3, Z3))
        Phi = ca.SX.eye(N_ERR) + F
        qb = e["gyro_bias_rw"] ** 2 * Tw
        qv = (e["accel_noise"] ** 2 + e["accel_model_noise"] ** 2) * Tw
        # the degraded ticks' extrapolation on the tilt only: a large heading variance would let
        # the accelerometer block's noise turn the heading, which nothing here observes
        qt, qw = b[21] + b[22], qv + b[23]
        Q = ca.diag(ca.vertcat(qt, qt, b[21], qb, qb, qb, qb, qb, qb, qw, qw, qw, 0, 0, 0))
        return _pack(Phi @ P @ Phi.T + Q)

    head = new_P(w["P"], blocks)[:COV_SPLIT]
    filled = ca.vertcat(head, blocks, scratch[COV_SPLIT + blocks.numel():])
    # the vertical in frame 0 for the next window's ticks (its change over a window is far
    # below what the Earth's rotation's 5e-5 rad/s would make of it)
    a = dict(_fold(st, w["r0c"]), up0=R0c[2, :].T, deg_var=ca.DM.zeros(2), **dict(zip(_SCRATCH, ca.vertsplit(filled, np.cumsum(
        [0] + sizes).tolist()))))
    b_blocks = scratch[COV_SPLIT:COV_SPLIT + blocks.numel()]
    b = dict(st, P=ca.vertcat(scratch[:COV_SPLIT], new_P(unpack_P(st["P"]), b_blocks)[COV_SPLIT:]))
    return {"mekf_cov_a": I.kernel("mekf_cov_a", a), "mekf_cov_b": I.kernel("mekf_cov_b", b)}


def _apply_block(I: _Inputs, w: dict, name: str, H, R, innov, consumed: str, gate: float,
                 C=None, rows=None, attitude: bool = True,
                 extra=None) -> ca.Function:
    """A measurement block's kernel: the chi-square test of the innovation (d2 = nu^T S^-1 nu
    against ``gate``; 3 degrees of freedom), the gain (on the window having samples of the block
    and the test passed), the correction of the error states selected by ``rows`` (all by
    default) reset into the nominal state, and K, U, S kept for the Joseph-form update of the
    next two ticks (K = 0 when gated: P unchanged). ``attitude``: the gain has attitude rows.
    ``extra(passed, gated)``: further state entries, from the test's outcome.

    U = P H^T (+ C), S = H U + R (+ C^T H^T), K = U S^-1, where C = E[dx v^T] is the correlation
    of the error state with the measurement noise v (None for an independent measurement); with
    it, the same U and S serve the Joseph form (Simon, Optimal State Estimation, sec. 7.1)."""
    st = I.st
    U = w["P"] @ H.T
    S = H @ U + R
    if C is not None:
        U = U + C
        S = S + H @ C + C.T @ H.T
    d2 = ca.dot(innov, solve_spd3(S, innov))
    have = st[consumed] > 0
    passed = have * (d2 <= gate)
    gated = have * (1 - passed)
    K = ca.if_else(passed, 1, 0) * solve_spd3(S, U.T).T
    if rows is not None:
        K = rows @ K
    new = dict(_reset(st, K @ innov, w["R0c"] if attitude else None), jK=_rotmat_rows(K),
               jU=_rotmat_rows(U), jS=_rotmat_rows(S), **(extra(passed, gated) if extra else {}))
    new[consumed] = ca.DM(0)
    return I.kernel(name, new)


def _gyro_block(I: _Inputs) -> ca.Function:
    """mekf_gyro: IMU3's gyro through the encoders, z = mean over the window of the residual
    = -mean(R_3^0) b0 + b3 + v; or, while the handle is still, the still block.

    Noise of the window mean v = mean(n3 - R_3^0 n0) with trapezoid weights (sum of squares
    n - 1/2): both gyros' white noise, and the encoders' quantisation, which telescopes over the
    window (one difference over n Ts). IMU0's gyro noise in v is the very noise that drove the
    attitude propagation over the window: with the propagation's weights a (IMU0) and 1 - a
    (IMU3), E[dtheta v^T] = (2a - 1) Ts sg2 (n - 1/2)/n mean(R_3^0)^T, zero for the equal-weight
    mean of both gyros.

    The still block (a zero-rate update): with the handle and the joints still, the rate the
    propagation integrates, the mean of both gyros' base rates, is the Earth's vertical part
    alone. In frame 3 its window mean less that is z = mean(R_3^0 omega0~ + z1 / 2) - Rm eps
    = (Rm b0 + b3) / 2 + v, the noise v = (R n0 + n3) / 2 a quarter of the residual's and
    E[dtheta v^T] = -1/2 Ts sg2 (n - 1/2)/n R0c Rm^T: the same block with H = [0, Rm/2, I/2,
    0, 0], R a quarter of the residual's. It measures the heading's drift rate, which nothing
    else observes; the residual, which the motion then makes observe IMU3's bias against
    IMU0's along every axis, takes over when the handle moves. The sum runs from one gyro kernel
    to the next (no snapshot), so its ticks are the last window's from phase
    SCHEDULE_GYRO + 1 and this window's up to it.
    Still (from STILL_WINDOWS windows in a row on): every sample of those ticks valid, IMU0's
    bias-corrected rate within STILL_SIGMAS gyro-noise sigmas in the mean square (2 sigma
    against the noise's 1), and every filtered joint rate within STILL_DQ (the residual's
    encoder term errs with the joints' speed). A turn of the handle carrying the camera along,
    slower than that bound (about 2 sqrt(3) sigma), would be taken for bias; the gate
    (CHI2_GATE_GYRO) and the joint test stop anything faster or a camera held against it. A
    still window the gate rejects ends the run and flags nothing.

    Biases only (a Schmidt-style partial update: the attitude and translation rows of K are
    zero). The innovation is mostly gyro noise; through P's attitude-bias terms the full gain
    would turn each window's bias correction into an attitude step about the vertical, which no
    sensor here observes: jitter the camera would show. The attitude is corrected by the
    accelerometer block alone; the Joseph form keeps P right for this gain."""
    st, e, Ts = I.st, I.e, I.Ts
    w = _window_frame(I)
    I3, Z3 = ca.SX.eye(3), ca.SX.zeros(3, 3)
    sg2 = e["gyro_noise"] ** 2 / Ts                                   # per-sample variance
    senc2 = (e["encoder_resolution"] ** 2 / 6) / Ts ** 2              # of dq_inc / Ts
    n1 = ca.fmax(st["gn_w"], 1)
    Rm = ca.reshape(st["gR_w"], 3, 3).T / n1
    Rb0 = Rm @ st["b0"]
    innov1 = st["gz_w"] / n1 - (-Rb0 + st["b3"])
    # the still sum runs from this kernel to the next (no snapshot), the other sums a window
    # up to the last tick 0: those ticks and the 3 of this window all with both gyros
    innov_s = (st["ws"] * (1 / WINDOW) - Rm @ (e["earth_rate_up"] * st["up0"])
               - 0.5 * (Rb0 + st["b3"]))
    wsq = (n1 - 0.5) / n1 ** 2
    # the still test on this window's snapshot and the run
    full = (st["gn_w"] >= WINDOW) * (st["fn_w"] >= WINDOW) * (st["gn"] >= SCHEDULE_GYRO)
    calm = st["fw_w"] / ca.fmax(st["fn_w"], 1) <= STILL_SIGMAS ** 2 * 3 * sg2
    joints = ca.mmax(ca.fabs(st["dq"])) <= STILL_DQ
    still = full * calm * joints
    run = still * ca.fmin(st["still_run"] + 1, STILL_RUN_MAX)
    s = run >= STILL_WINDOWS
    H1 = ca.horzcat(Z3, ca.if_else(s, 0.5, -1) * Rm, ca.if_else(s, 0.5, 1) * I3, Z3, Z3)
    R1 = (ca.if_else(s, 0.25, 1) * (2 * sg2 * wsq + senc2 / n1 ** 2)) * I3
    C1 = ca.vertcat((ca.if_else(s, -0.5, 2 * st["own_gyro"] - 1) * Ts * sg2 * wsq * n1)
                    * (w["R0c"] @ Rm.T), ca.SX.zeros(N_ERR - 3, 3))
    bias_only = ca.diag(ca.DM([0.0] * 3 + [1.0] * 6 + [0.0] * 6))

    def extra(passed, gated):
        return dict(diag=_diag(st["diag"], gated_gyro=gated * (1 - s)),
                    still_run=run * (1 - gated * s), ws=ca.DM.zeros(3))
    return _apply_block(I, w, "mekf_gyro", H1, R1, ca.if_else(s, innov_s, innov1), "gn_w",
                        CHI2_GATE_GYRO, C=C1, rows=bias_only, attitude=False, extra=extra)


def _acc_block(I: _Inputs) -> ca.Function:
    """mekf_acc: the accelerometers' gravity reference, through the bounded translation: the
    pseudo-measurement p = 0 with a variance that grows with the operator's motion.

    The operator's acceleration is the window's specific force less the gravity the estimate
    predicts, |f - R^T (-g_I)| (| |f| - g | would see a horizontal acceleration a only as
    a^2 / 2g: the bound would stay tight while the handle moves sideways). It is zero-mean and
    passes through zero all the time: the bound attacks at once and releases slowly
    (motion_release_tau), so it stays wide through those crossings and shrinks to
    handle_position_sigma only when the handle is really held still."""
    st, e, Tw = I.st, I.e, WINDOW * I.Ts
    w = _window_frame(I)
    Z3 = ca.SX.zeros(3, 3)
    n2 = ca.fmax(st["fn_w"], 1)
    dev = e["accel_inflation"] * ca.norm_2(st["fa_w"] / n2 - w["R0c"].T @ (-I.g_I))
    rate = e["rate_inflation"] * st["fw_w"] / n2
    rel = Tw / (e["motion_release_tau"] + Tw)
    motion = ca.fmax(dev ** 2 + rate ** 2, (1 - rel) * st["motion"])
    R2 = (e["handle_position_sigma"] ** 2 + motion) * ca.SX.eye(3)
    H2 = ca.horzcat(Z3, Z3, Z3, Z3, ca.SX.eye(3))

    def extra(passed, gated):
        run = ca.if_else(gated > 0, st["gate_run"] + 1, ca.if_else(passed > 0, 0, st["gate_run"]))
        return dict(motion=ca.if_else(st["fn_w"] > 0, motion, st["motion"]), gate_run=run,
                    diag=_diag(st["diag"], gated_acc=gated,
                                   diverged=run >= DIVERGE_WINDOWS))
    return _apply_block(I, w, "mekf_acc", H2, R2, -st["pos"], "fn_w", CHI2_GATE_ACC,
                        extra=extra)


def _joseph_parts(I: _Inputs) -> dict[str, ca.Function]:
    """mekf_joseph_a / _b / _c: the covariance update of the last block, a third of P each."""
    st = I.st
    Kj = ca.reshape(st["jK"], 3, N_ERR).T
    Uj = ca.reshape(st["jU"], 3, N_ERR).T
    Sj = ca.reshape(st["jS"], 3, 3).T
    Pj = _pack(_joseph(unpack_P(st["P"]), Kj, Uj, Sj))
    n = len(JOSEPH_PARTS)
    cuts = [N_P * k // n for k in range(n + 1)]
    return {name: I.kernel(name, dict(st, P=ca.vertcat(st["P"][:lo], Pj[lo:hi], st["P"][hi:])))
            for name, lo, hi in zip(JOSEPH_PARTS, cuts, cuts[1:])}


def _finite_or_zero(x):
    """x where its magnitudes sum to at most abi.STATE_BOUND (the integrity check's bound: NaN
    and inf fail it), else zeros. (Not ``x - x == 0``: CasADi folds x - x to 0.)"""
    return ca.if_else(ca.sum1(ca.fabs(x)) <= abi.STATE_BOUND, x, ca.DM.zeros(x.shape[0]))


def _reinit(I: _Inputs) -> ca.Function:
    """mekf_reinit: the re-initialisation from this sample (a failed integrity check, DIVERGED,
    RESUMED). As mekf_init, but the heading is kept from the current estimate (eq. 6's
    psi = atan2(-R_01, R_11) of r_I^0): no sensor observes it, so the estimate's is the best
    there is, and resetting it to 0 would turn the camera by the handle's heading. A non-finite
    estimate gives psi = 0; a sample without a tilt, a power-up (NOT_READY).
    The gyro biases are kept where each axis is within BIAS_KEEP init_bias_sigma (a sensor's
    bias outlives a blackout; the consistency monitor takes them out of its residual, and
    learning them again takes minutes); a corrupted one starts from 0."""
    R = kin.quat_rotmat(_attitude(I.st))
    psi = ca.atan2(-R[0, 1], R[1, 1])
    psi = _finite_or_zero(psi)
    lim = BIAS_KEEP * I.e["init_bias_sigma"]
    keep = [ca.if_else(ca.fabs(I.st[b]) <= lim, I.st[b], ca.DM.zeros(3)) for b in ("b0", "b3")]
    return ca.Function("mekf_reinit", [I.xs, I.sens, I.flags, I.est],
                       [ca.if_else(_has_tilt(I), _init_state(I, psi, keep=keep, moving=True),
                                   _start(I))],
                       ["state", "sensors", "flags", "est"], ["state_next"])


WARM_STILL = 3.0     # power-up: still when the rate samples spread within 3 gyro-noise sigmas
WARM_STILL_MIN = 20  # ... over at least this many samples (one sample has no spread)
WARM_G_TOL = 0.25    # power-up: a mean specific force off g by more than this fraction restarts
WARM_FIELDS = ("warm_n", "warm_acc", "warm_w", "warm_w2")   # the power-up's sums


def _warm(I: _Inputs) -> ca.Function:
    """mekf_warm: a power-up tick. IMU0's specific force and rate are summed over the samples
    where both are valid and the specific force is within WARM_G_TOL of g, and the joint-rate
    differentiator runs (the gimbal, unpowered, may be
    swinging when READY comes, and a rate of 0 then would read as gyro biases). ``done``: 1 once
    warmup_time of samples are summed (then mekf_ready)."""
    st, sn, e, Ts = I.st, I.sn, I.e, I.Ts
    # a sample whose specific force is off g by more than WARM_G_TOL is no still handle's (a
    # read of zeros, a knock): left out of the sums
    g = I.model.params.gravity
    plausible = ca.fabs(ca.norm_2(sn["acc0"]) - g) <= WARM_G_TOL * g
    ok = I.use("acc0") * I.use("omega0") * plausible
    n = st["warm_n"] + ok
    sums = dict(warm_n=n, warm_acc=st["warm_acc"] + ok * sn["acc0"],
                warm_w=st["warm_w"] + ok * sn["omega0"],
                warm_w2=st["warm_w2"] + ok * ca.dot(sn["omega0"], sn["omega0"]))
    ue = I.use("q")
    dq = ca.if_else(ue * st["raw_ok"] > 0, st["dq"] + Ts / (e["dq_filter_tau"] + Ts)
                    * (wrap_pi(sn["q"] - st["q_prev"]) / Ts - st["dq"]), st["dq"])
    dq = _finite_or_zero(dq)                           # a corrupted one starts from 0
    # the rest of the state is rebuilt from zeros: nothing else is carried through a power-up
    zero = {f.name: ca.DM.zeros(f.length) for f in abi.STATE.real_fields()}
    x = _pack_state(dict(zero, **sums, **_blank(I), dq=dq))
    return ca.Function("mekf_warm", [I.xs, I.sens, I.flags, I.est],
                       [x, n * Ts >= e["warmup_time"]],
                       ["state", "sensors", "flags", "est"], ["state_next", "done"])


def _blank(I: _Inputs) -> dict:
    """The fields of a power-up state that are not its sums and rate: no estimate yet (the
    identity attitude, so that gimbal_state_attitude is defined), this sample's encoders as the
    differentiator's last."""
    ue = I.use("q")
    q_prev = I.st["q_prev"]
    q_prev = _finite_or_zero(q_prev)
    return dict(ready=ca.DM(0), diag=ca.DM(0), r0=ca.DM([1, 0, 0, 0]), rot_c=ca.DM(0),
                rot_v=ca.DM.zeros(3), phase=ca.DM(0), raw_ok=ue,
                q_prev=ca.if_else(ue > 0, I.sn["q"], q_prev))


def _ready(I: _Inputs) -> ca.Function:
    """mekf_ready: the end of the power-up (READY). The state is initialised from the mean
    specific force (tilt, eq. 6 with psi = 0) and, when the handle was still, the mean rate as
    IMU0's gyro bias: b0 = mean(omega0) - R^T (0, 0, earth_rate_up). Its covariance stays
    init_bias_sigma^2, as IMU3's: shrunk to the mean's, it would make the gyro block correct
    IMU3's bias alone, and each such correction would turn the averaged rate. Still: the
    samples' spread |omega0 - mean|^2 averages at most WARM_STILL^2 times the gyro noise's
    3 sg2 (a tremor or a turn is far more), over at least WARM_STILL_MIN samples; otherwise
    b0 = 0.
    A mean specific force off g by more than WARM_G_TOL (the handle shaken, an accelerometer
    lying) is no tilt: the averages start again (NOT_READY)."""
    st, e, Ts = I.st, I.e, I.Ts
    n = ca.fmax(st["warm_n"], 1)
    mean_w, mean_f = st["warm_w"] / n, st["warm_acc"] / n
    sg2 = e["gyro_noise"] ** 2 / Ts
    still = (st["warm_w2"] / n - ca.dot(mean_w, mean_w) <= WARM_STILL ** 2 * 3 * sg2) \
        * (st["warm_n"] >= WARM_STILL_MIN)
    ready = _init_state(I, 0, acc=mean_f, dq=st["dq"], bias=(still, mean_w))
    g = I.model.params.gravity
    level = ca.fabs(ca.norm_2(mean_f) - g) <= WARM_G_TOL * g
    again = _pack_state(dict(st, **{k: ca.DM.zeros(abi.STATE.field(k).length)
                                    for k in WARM_FIELDS}, ready=ca.DM(0)))
    return ca.Function("mekf_ready", [I.xs, I.sens, I.flags, I.est],
                       [ca.if_else(level, ready, again)],
                       ["state", "sensors", "flags", "est"], ["state_next"])


def warm_sane(state: np.ndarray, warmup_ticks: float) -> bool:
    """The C's check before a power-up tick: the sums finite and the count an integer 0 ..
    warmup_ticks + 1 (warmup_time / Ts; a corrupted count would end the power-up never, or at
    once)."""
    w = state[abi.STATE.offset("warm_n"):abi.STATE.offset("warm_w2") + 1]
    n = float(w[0])
    return bool(np.all(np.isfinite(w)) and 0 <= n <= warmup_ticks + 1 and n == int(n))


def _start(I: _Inputs) -> ca.SX:
    """gimbal_state_init's state: a power-up from nothing (the sample is summed by the ticks)."""
    zero = ca.DM.zeros(N_STATE)
    st = abi.STATE.split(zero)
    return _pack_state(dict(st, **_blank(_Inputs(I.model, zero, I.sens, I.flags, I.est))))


def _has_tilt(I: _Inputs):
    """1 where this sample gives a tilt: IMU0's accelerometer, or IMU3's through the encoders."""
    return ca.fmax(I.use("acc0"), I.use("acc3") * I.use("q"))


def _init(I: _Inputs) -> ca.Function:
    """mekf_init: :func:`_init_state` with the heading 0 (the tick guard's re-initialisation);
    from a sample without a tilt, a power-up instead (NOT_READY)."""
    return ca.Function("mekf_init", [I.sens, I.flags, I.est],
                       [ca.if_else(_has_tilt(I), _init_state(I, 0), _start(I))],
                       ["sensors", "flags", "est"], ["state"])


def _init_state(I: _Inputs, psi, acc=None, bias=None, dq=None, keep=None,
                moving: bool = False) -> ca.SX:
    """The initial state: tilt from the accelerometer(s) (``acc``: a specific force in frame 0
    instead, the power-up's mean), heading psi, biases zero (``bias``: (still, mean rate) of
    the power-up, :func:`_ready`; ``keep``: (b0, b3) carried over), joint rates zero (``dq``:
    the power-up's differentiator, where finite; without it the encoders start the rate,
    q_start).

    Eq. (6) with psi = 0: f/|f| = [-sin(theta) cos(phi), sin(phi), cos(theta) cos(phi)]. IMU0
    first: the handle is held still at power-up, while the gimbal (and IMU3 on it) may still be
    moving before the first torque; IMU3 through the encoders only as the fallback."""
    sn, e, g = I.sn, I.e, I.model.params.gravity
    ug0, ua0, ua3, ue = I.use("omega0"), I.use("acc0"), I.use("acc3"), I.use("q")
    q0 = ca.if_else(ue > 0, sn["q"], ca.DM.zeros(3))
    R03_0 = kin.quat_rotmat(I.model.chain.r03(q0))
    fi = ca.if_else(ua0 > 0, sn["acc0"],
                    ca.if_else(ua3 * ue > 0, R03_0 @ sn["acc3"], ca.vertcat(-g, 0, 0)))
    if acc is not None:
        fi = acc
    fnrm = fi / ca.norm_2(fi)
    phi0 = ca.asin(ca.fmin(ca.fmax(fnrm[1], -1), 1))
    theta0 = ca.atan2(-fnrm[0], fnrm[2])
    r00 = kin.r_I0_euler(phi0, theta0, psi)
    s_t, s_b, s_a = e["init_tilt_sigma"], e["init_bias_sigma"], e["init_velocity_sigma"]
    if moving:
        s_t, s_a = ca.fmax(s_t, REINIT_TILT_SIGMA), ca.fmax(s_a, REINIT_VELOCITY_SIGMA)
    yaw_sigma = 1e-3                                                   # yaw is defined as 0
    P0 = ca.SX.zeros(N_ERR, N_ERR)
    P0[0:3, 0:3] = ca.diag(ca.vertcat(s_t ** 2, s_t ** 2, yaw_sigma ** 2))   # inertial frame
    for i in range(3, 9):
        P0[i, i] = s_b ** 2
    b00, b30 = ca.DM.zeros(3), ca.DM.zeros(3)
    if bias is not None:
        still, mean_w = bias
        b00 = still * (mean_w - e["earth_rate_up"] * kin.quat_rotmat(r00)[2, :].T)
    if keep is not None:
        b00, b30 = keep
    for i in range(9, 12):                  # held still at power-up
        P0[i, i] = s_a ** 2                 # velocity [m/s]
        P0[i + 3, i + 3] = (s_a * 0.1) ** 2  # position [m]
    zero = {f.name: ca.SX.zeros(f.length) for f in abi.STATE.real_fields()}
    # the first rate sample, so that the first propagation (trapezoid) starts from it
    w00 = ca.if_else(ug0 > 0, sn["omega0"], ca.DM.zeros(3))
    up0 = kin.quat_rotmat(r00)[2, :].T
    eps0 = e["earth_rate_up"] * up0
    dq0 = ca.DM.zeros(3) if dq is None else ue * _finite_or_zero(dq)
    vo3 = _origin3_velocity(I, q0, dq0, w00)
    # IMU3's rate too (the lever-arm term of the first tick): the gimbal may be swinging
    J0 = I.model.J3w_rt(q0, ca.DM.zeros(10), ca.DM.zeros(9))
    # the monitor starts from this sample; an encoder without one accepts its first sample
    fdi = dict(last=ca.vertcat(*[ca.sum1(sn[n]) for n in _IMU_SENSORS]), q_raw_prev=sn["q"],
               w0_ok=sn["omega0"], w3_ok=sn["omega3"], a0_ok=sn["acc0"], a3_ok=sn["acc3"],
               q_held=ca.if_else(ue > 0, 0, HELD_MAX) * ca.DM.ones(3),
               q_start=(1 - ue * (dq is not None)) * ca.DM.ones(3))
    x0 = _pack_state(dict(zero, r0=r00, P=_pack(P0), q_prev=q0, dq_inc_prev=I.Ts * dq0, dq=dq0,
                          own_gyro=1, b0=b00, b3=b30,
                          omega0=ca.if_else(ug0 > 0, w00 - b00 - eps0, w00), trk_w=w00,
                          vo3_prev=zero["vo3_prev"] if vo3 is None else vo3, ready=ca.DM(1),
                          up0=up0,
                          omega3_prev=ca.if_else(I.use("omega3") > 0, sn["omega3"],
                                                 R03_0.T @ w00 + J0 @ dq0),
                          **fdi))
    return x0


def mekf_functions(model: GimbalModel) -> dict[str, ca.Function]:
    """The MEKF graphs by name: mekf_calibrate (the raw sample into what the others take),
    mekf_tick, mekf_cov_a/_b, mekf_gyro, mekf_acc, mekf_joseph_a/_b/_c, mekf_init and mekf_attitude
    (the current r_I^0 held in a state)."""
    S = ca.SX.sym
    I = _Inputs(model, S("state", N_STATE), S("sensors", N_SENSORS), S("flags", N_FLAGS),
                S("est", N_EST))
    return {"mekf_calibrate": _calibrate(I), "mekf_tick": _tick(I), **_cov(I),
            "mekf_gyro": _gyro_block(I),
            "mekf_acc": _acc_block(I),
            "mekf_attitude": ca.Function("mekf_attitude", [I.xs], [_attitude(I.st)], ["state"],
                                         ["r0"]),
            **_joseph_parts(I), "mekf_init": _init(I), "mekf_reinit": _reinit(I),
            "mekf_warm": _warm(I), "mekf_ready": _ready(I),
            "mekf_start": ca.Function("mekf_start", [I.sens, I.flags, I.est], [_start(I)],
                                      ["sensors", "flags", "est"], ["state"])}


class MekfReference:
    """The MEKF on numbers: the CasADi graphs run in the order of SCHEDULE (as the C does)."""

    def __init__(self, model: GimbalModel, est: np.ndarray | None = None):
        self.f = mekf_functions(model)
        self.est = estimator_vector(model.params) if est is None else est
        self._phase = abi.STATE.slice("phase")
        self._diag = abi.STATE.offset("diag")
        self._ready = abi.STATE.offset("ready")
        self._warmup = abi.PARAMS.offset("warmup_time") - abi.PARAMS.group_offset("estimator")
        self.Ts = model.params.controller.Ts
        o = dict.fromkeys((f.name for f in abi.MEKF_OUTPUT.real_fields()), 0.0)
        o["r0"] = o["r3"] = [1.0, 0.0, 0.0, 0.0]
        self._no_estimate = np.concatenate([np.ravel(np.broadcast_to(
            o[f.name], (f.length,))) for f in abi.MEKF_OUTPUT.real_fields()])
        self.last_diag = ()

    def calibrate(self, sensors) -> np.ndarray:
        """A raw sample (gimbal_sensors' reals) as the kernels take it."""
        return np.array(self.f["mekf_calibrate"](sensors, self.est)).ravel()

    def init(self, sensors, flags) -> np.ndarray:
        """gimbal_state_init's state from a raw first sample: a power-up (NOT_READY until
        warmup_time of valid samples, :func:`_warm`)."""
        return np.array(self.f["mekf_start"](self.calibrate(sensors), flags, self.est)).ravel()

    def init_ready(self, sensors, flags) -> np.ndarray:
        """The state initialised from this one raw sample at once (READY)."""
        return np.array(self.f["mekf_init"](self.calibrate(sensors), flags, self.est)).ravel()

    def step(self, state, sensors, flags):
        """One tick on a raw sample: (state', gimbal_mekf_output's reals), as the C runs it. A
        power-up tick while not READY (no estimate); before a tick, the tick guard; after it, a
        state that failed the integrity check, or that the watchdog condemns, re-initialised
        from the sample (the diagnoses of the tick are then in ``self.last_diag``)."""
        cal = self.calibrate(sensors)
        self.last_diag = ()
        ready = state[self._ready]
        if not ready == 1:                                   # the power-up: no estimate yet
            if ready != 0:                                   # corrupted: at once
                state = np.array(self.f["mekf_reinit"](state, cal, flags, self.est)).ravel()
            elif not warm_sane(state, self.est[self._warmup] / self.Ts):
                state = np.array(self.f["mekf_start"](cal, flags, self.est)).ravel()
            else:
                state, done = self.f["mekf_warm"](state, cal, flags, self.est)
                state = np.array(state).ravel()
                if float(done) != 0:
                    state = np.array(self.f["mekf_ready"](state, cal, flags, self.est)).ravel()
            return state, self._no_estimate
        if not tick_sane(state):
            state = np.array(self.f["mekf_init"](cal, flags, self.est)).ravel()
            if not state[self._ready] == 1:
                return state, self._no_estimate
        state, out = self.f["mekf_tick"](state, cal, flags, self.est)
        state = np.array(state).ravel()
        k = SCHEDULE.get(int(round(state[self._phase][0])))
        if k:
            state = np.array(self.f[k](state, self.est)).ravel()
        self.last_diag = decode_diag(state[self._diag])
        # the diagnoses not an integer code (a NaN from a corrupted entry): the state is lost
        if not diag_known(float(state[self._diag])) or not state_sane(state):
            state = np.array(self.f["mekf_reinit"](state, cal, flags, self.est)).ravel()
        elif {"diverged", "resumed"} & set(self.last_diag):
            state = np.array(self.f["mekf_reinit"](state, cal, flags, self.est)).ravel()
        if not state[self._ready] == 1:          # re-initialised from a sample without a tilt
            return state, self._no_estimate
        return state, np.array(out).ravel()
