"""Simulated sensors: two ADIS16480/16485-class IMUs and 18-bit encoders, seeded.

Truth comes from the exact kinematics of the plant (``truth_function``); this module adds what
real sensors add. Per 1 kHz sample (Ts):
* gyros: white noise of the angle random walk ARW [rad/sqrt(s)], sigma = ARW / sqrt(Ts); a
  turn-on bias uniform in +-gyro_turn_on_bias per axis (not told to the filter); a bias random
  walk whose 100 s spread equals the bias instability B: sigma_rw = B / sqrt(100 s) per sqrt(s);
* accelerometers: white noise of the velocity random walk VRW, sigma = VRW / sqrt(Ts); a turn-on
  bias uniform in +-accel_turn_on_bias, and a random walk of the bias instability the same way;
* both clipped at full scale;
* encoders: quantised to 2 pi / 2^bits;
* the Earth's rotation in both gyros: Omega_E (cos lat, 0, sin lat) in the inertial frame
  (x north, z up; the latitude of ``[sensors]``), in each IMU's frame through the true attitude.
The specific forces include the lever arms exactly: f = R^T (ddp - g_I) plus the acceleration
of each IMU's position relative to frame 0's origin (IMU3's through the joints' offsets and
ddq). The truth is in the frames' coordinates; the samples are what the sensors report: each IMU
in its own axes (v_imu = R^T v_frame, its mounting), the encoders as readings
(reading = direction q + zero, wrapped into [-pi, pi)), the noise and the full scale applied in
the sensor's axes.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from . import abi
from . import kinematics as kin
from .jit import compile_function
from .model import GimbalModel
from .params import Params
from .scenario import Scenario

__all__ = ["TRUTH_FIELDS", "N_TRUTH", "truth_expressions", "split_truth", "in_sensor_axes",
           "earth_rate",
           "SensorSim",
           "open_loop_truth", "held_truth", "sample_many"]

# the exact sensor quantities (a simulation record, not a C struct)
TRUTH_FIELDS = [("r0", 4), ("omega0", 3), ("f0", 3), ("omega3", 3), ("f3", 3), ("q", 3),
                ("dq", 3), ("r3", 4)]
N_TRUTH = sum(n for _, n in TRUTH_FIELDS)
D2R = np.pi / 180


def truth_expressions(model: GimbalModel, scenario: Scenario, x, t, tau):
    """Exact sensor quantities at (x, t) with the torque tau acting (for ddq), in the frames'
    coordinates (the IMUs' mounting and the encoders' calibration are applied by SensorSim)."""
    p = model.params
    s = p.sensors
    chain = model.chain
    g_I = ca.DM([0, 0, -p.gravity])
    r0, omega0, domega0, _, dp, ddp = scenario.base(t)
    q, dq = x[0:3], x[3:6]
    ddq = model.forward_dynamics(q, dq, tau, r0, omega0, domega0, dp, ddp)
    R0 = kin.quat_rotmat(r0)
    R03 = kin.quat_rotmat(chain.r03(q))
    qs, dqs, ddqs = ca.SX.sym("q", 3), ca.SX.sym("dq", 3), ca.SX.sym("ddq", 3)
    # IMU3's position s(q) relative to frame 0's origin (frame 0) and its relative velocity and
    # acceleration, so that its inertial acceleration is, in frame 0,
    # R^T ddp + domega0 x s + omega0 x (omega0 x s) + 2 omega0 x ds + dds
    s3 = chain.point3(qs, ca.DM(s.imu3_position))
    ds3 = ca.jtimes(s3, qs, dqs)
    dds3 = ca.jtimes(ds3, qs, dqs) + ca.jtimes(ds3, dqs, ddqs)
    pos3 = ca.Function("imu3_point", [qs, dqs, ddqs], [s3, ds3, dds3])
    w3 = chain.omega3_I3(q, dq, omega0)
    r_0 = ca.DM(s.imu0_position)
    f0 = R0.T @ (ddp - g_I) + ca.cross(domega0, r_0) + ca.cross(omega0, ca.cross(omega0, r_0))
    p3, v3, a3 = pos3(q, dq, ddq)
    f3 = R03.T @ (R0.T @ (ddp - g_I) + ca.cross(domega0, p3)
                  + ca.cross(omega0, ca.cross(omega0, p3)) + 2 * ca.cross(omega0, v3) + a3)
    r3 = chain.fc(q, r0)
    d = dict(r0=r0, omega0=omega0, f0=f0, omega3=w3, f3=f3, q=q, dq=dq, r3=r3)
    return ca.vertcat(*[d[n] for n, _ in TRUTH_FIELDS])


def split_truth(v: np.ndarray) -> dict:
    out, k = {}, 0
    for n, size in TRUTH_FIELDS:
        out[n] = v[..., k:k + size]
        k += size
    return out


@dataclass
class SensorSim:
    """Seeded noise, biases and quantisation on top of the truth (module docstring). The noise
    sizes and full scales are fixed at construction; ``bg0``, ``bg3``, ``ba0``, ``ba3`` (read
    only) are the biases of the last sample. :meth:`sample` draws its noise from ``rng`` BLOCK
    ticks ahead, the same stream as drawing each tick's in turn (per tick the bias steps of
    gyro0, gyro3, acc0, acc3, then the white noise of each): ``rng`` is not for other draws
    once it has."""
    params: Params
    seed: int | None = None

    BLOCK = 1000

    def __post_init__(self):
        s = self.params.sensors
        self.Ts = self.params.controller.Ts
        self.rng = np.random.default_rng(s.seed if self.seed is None else self.seed)
        g0 = 9.80665e-3                                     # m/s^2 per mg
        self.sg = s.gyro_arw * D2R / 60 / np.sqrt(self.Ts)
        self.sa = s.accel_vrw / 60 / np.sqrt(self.Ts)
        self.sgb = s.gyro_bias_instability * D2R / 3600 / np.sqrt(100.0) * np.sqrt(self.Ts)
        self.sab = s.accel_bias_instability * g0 / np.sqrt(100.0) * np.sqrt(self.Ts)
        u = lambda a: self.rng.uniform(-a, a, 3)            # noqa: E731
        bg0, bg3 = u(s.gyro_turn_on_bias * D2R), u(s.gyro_turn_on_bias * D2R)
        ba0, ba3 = u(s.accel_turn_on_bias * g0), u(s.accel_turn_on_bias * g0)
        self.turn_on = dict(gyro0=bg0.copy(), gyro3=bg3.copy(), acc0=ba0.copy(),
                            acc3=ba3.copy())
        self._b = np.concatenate([bg0, bg3, ba0, ba3])      # the biases now
        self.res = 2 * np.pi / 2 ** s.encoder_bits
        self.wmax, self.amax = s.gyro_range * D2R, s.accel_range
        self._axes = _Axes.of(self.params)
        self._scale = np.repeat([self.sgb, self.sgb, self.sab, self.sab,
                                 self.sg, self.sg, self.sa, self.sa], 3)
        self._hi = np.repeat([self.wmax, self.wmax, self.amax, self.amax], 3)
        self._lo = -self._hi
        self._walk = self._white = np.empty((0, 12))
        self._k = 0
        # the sample's entries from (omega0, omega3, f0, f3) and q, in gimbal_sensors' order
        at = dict(omega0=0, omega3=3, acc0=6, acc3=9, q=12)
        self._order = np.concatenate([at[f.name] + np.arange(f.length)
                                      for f in abi.SENSORS.real_fields()])

    bg0 = property(lambda self: self._b[0:3].copy())
    bg3 = property(lambda self: self._b[3:6].copy())
    ba0 = property(lambda self: self._b[6:9].copy())
    ba3 = property(lambda self: self._b[9:12].copy())

    def _draw(self):
        """The next BLOCK ticks' noise: the bias walks (each row the biases after that tick's
        step, accumulated in sequence as one step a tick would) and the white noise."""
        z = self._scale * self.rng.standard_normal((self.BLOCK, 24))
        self._walk = np.cumsum(np.vstack([self._b, z[:, :12]]), axis=0)[1:]
        self._white = z[:, 12:]
        self._k = 0

    def sample(self, truth: dict) -> np.ndarray:
        """One sample as the sensors report it: gimbal_sensors' real vector."""
        if self._k == len(self._walk):
            self._draw()
        self._b, white = self._walk[self._k], self._white[self._k]
        self._k += 1
        tr = self._axes.apply(truth)
        clean = np.concatenate([tr["omega0"], tr["omega3"], tr["f0"], tr["f3"]])
        noisy = np.clip(clean + self._b + white, self._lo, self._hi)
        q = np.round(tr["q"] / self.res) * self.res
        return np.concatenate([noisy, q])[self._order]

    def drawn_ahead(self) -> bool:
        """Whether sample() holds noise drawn from rng that it has not used yet."""
        return self._k < len(self._walk)


def earth_rate(latitude_deg: float) -> np.ndarray:
    """The Earth's rotation in the inertial frame (x north, z up) [rad/s]."""
    lat = np.deg2rad(latitude_deg)
    return abi.EARTH_RATE * np.array([np.cos(lat), 0.0, np.sin(lat)])


def _rotate_back(r, x):
    """R(r)^T x for unit quaternions r (rows or one) and a vector x (or rows). One sample on
    Python floats (np.cross's axis handling costs more than the products, every tick of a
    closed loop), in np.cross's order of operations: the same bits as the rows'."""
    r = np.asarray(r, float)
    if r.ndim == 1 and np.ndim(x) == 1:
        w, v0, v1, v2 = r.tolist()
        x0, x1, x2 = np.asarray(x, float).tolist()
        c0, c1, c2 = v1 * x2 - v2 * x1, v2 * x0 - v0 * x2, v0 * x1 - v1 * x0
        d0, d1, d2 = v1 * c2 - v2 * c1, v2 * c0 - v0 * c2, v0 * c1 - v1 * c0
        tw = 2 * w
        return np.array([x0 - tw * c0 + 2 * d0, x1 - tw * c1 + 2 * d1, x2 - tw * c2 + 2 * d2])
    w, v = r[..., :1], r[..., 1:]
    c = np.cross(v, x)
    return x - 2 * w * c + 2 * np.cross(v, c)


@dataclass(frozen=True, eq=False)
class _Axes:
    """What in_sensor_axes needs of the parameters, looked up once."""
    R0: np.ndarray
    R3: np.ndarray
    we: np.ndarray          # rad/s, the Earth's rotation in the inertial frame
    direction: np.ndarray
    zero: np.ndarray

    @classmethod
    def of(cls, params: Params, earth: bool = True) -> "_Axes":
        s, enc = params.sensors, params.encoders
        return cls(np.asarray(s.imu0_rotation), np.asarray(s.imu3_rotation),
                   earth_rate(s.latitude) if earth else np.zeros(3),
                   np.asarray(enc.direction), np.asarray(enc.zero))

    def apply(self, truth: dict) -> dict:
        reading = self.direction * truth["q"] + self.zero
        w0 = truth["omega0"] + _rotate_back(truth["r0"], self.we)
        w3 = truth["omega3"] + _rotate_back(truth["r3"], self.we)
        return dict(truth, omega0=w0 @ self.R0, f0=truth["f0"] @ self.R0,   # R^T v, row-wise
                    omega3=w3 @ self.R3, f3=truth["f3"] @ self.R3,
                    q=reading - 2 * np.pi * np.floor((reading + np.pi) / (2 * np.pi)))


def in_sensor_axes(params: Params, truth: dict, earth: bool = True) -> dict:
    """The truth (rows or one sample) as the sensors see it before noise: each IMU's rate, the
    Earth's rotation included (``earth``), and specific force in its own axes, the encoders'
    readings direction q + zero, wrapped into [-pi, pi) as a single-turn absolute encoder
    reports them."""
    return _Axes.of(params, earth).apply(truth)


def open_loop_truth(model: GimbalModel, scenario: Scenario, t: np.ndarray,
                    sweep: bool = True) -> np.ndarray:
    """Truth (rows of TRUTH_FIELDS) for the scenario's base motion with the joints moving on a
    prescribed analytic path instead of under control: for long estimator runs, where only the
    sensors matter. q(t) mixes slow sweeps about the scenario's start joints: 0.2, 0.15, 0.5 rad
    at 0.3, 0.5, 0.1 Hz; ``sweep=False``: held at the start joints (:func:`held_truth`)."""
    ts = ca.SX.sym("t")
    w = 2 * np.pi
    q = ca.vertcat(0.2 * ca.sin(w * 0.3 * ts), 0.15 * ca.sin(w * 0.5 * ts + 1.0),
                   0.5 * ca.sin(w * 0.1 * ts)) * (1.0 if sweep else 0.0)
    if scenario.joints is not None and np.any(scenario.joints):
        q = q + ca.DM(scenario.joints)           # about the gimbal's start pose
    dq, ddq = ca.jacobian(q, ts), ca.jacobian(ca.jacobian(q, ts), ts)
    x = ca.vertcat(q, dq, ca.DM([1, 0, 0, 0]))
    # a torque that produces exactly this ddq, so truth_expressions' forward dynamics return it
    r0, omega0, domega0, _, dp, ddp = scenario.base(ts)
    tau = model.inverse_dynamics_qb(q, dq, ddq, r0, omega0, domega0, dp, ddp)
    f = ca.Function("ol_truth", [ts], [truth_expressions(model, scenario, x, ts, tau)])
    name = f"gg_ol_truth_{scenario.name}" + ("" if sweep else "_held")
    fm = compile_function(ca.Function(name, [ts], [f(ts)]).map(20000))
    out = []
    for k in range(0, len(t), 20000):
        chunk = np.zeros(20000)
        n = min(20000, len(t) - k)
        chunk[:n] = t[k:k + n]
        out.append(np.array(fm(chunk)).T[:n])
    return np.vstack(out)


def held_truth(model: GimbalModel, scenario: Scenario, t: np.ndarray) -> np.ndarray:
    """:func:`open_loop_truth` with the joints held at the scenario's start (the motors holding
    the camera to the handle, say, at a power-up)."""
    return open_loop_truth(model, scenario, t, sweep=False)


def sample_many(sim: "SensorSim", truth: np.ndarray) -> np.ndarray:
    """The noise model of sim.sample over many rows at once, vectorised: a stream of its own
    (each noise drawn for all rows in turn), not sample()'s tick by tick."""
    if sim.drawn_ahead():
        raise ValueError("sample_many after sample: the noise stream would skip")
    n = len(truth)
    tr = in_sensor_axes(sim.params, split_truth(truth))
    rng = sim.rng

    def walk(b0, sd):
        return b0 + np.cumsum(rng.normal(0, sd, (n, 3)), axis=0)
    bg0, bg3 = walk(sim.bg0, sim.sgb), walk(sim.bg3, sim.sgb)
    ba0, ba3 = walk(sim.ba0, sim.sab), walk(sim.ba3, sim.sab)
    w0 = np.clip(tr["omega0"] + bg0 + rng.normal(0, sim.sg, (n, 3)), -sim.wmax, sim.wmax)
    w3 = np.clip(tr["omega3"] + bg3 + rng.normal(0, sim.sg, (n, 3)), -sim.wmax, sim.wmax)
    a0 = np.clip(tr["f0"] + ba0 + rng.normal(0, sim.sa, (n, 3)), -sim.amax, sim.amax)
    a3 = np.clip(tr["f3"] + ba3 + rng.normal(0, sim.sa, (n, 3)), -sim.amax, sim.amax)
    q = np.round(tr["q"] / sim.res) * sim.res
    cols = dict(omega0=w0, acc0=a0, omega3=w3, acc3=a3, q=q)
    return np.hstack([cols[f.name] for f in abi.SENSORS.real_fields()])
