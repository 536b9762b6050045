"""The set-point generator (gimbalgen.follow, gimbal_follow_*): the generated C against the
Python reference on a scripted session (every mode, switch, the joystick, recenters, external
frames of every kind, bad input), both precisions, every shipped gimbal; and its behaviour
against closed forms: omega3d the derivative of r3d, bumpless switches, the follow's steady
lag Omega tau + d without overshoot, a 90 deg recenter, no drift, the external target's rules,
a corrupted state and bad parameters. Seeded."""
import itertools
import pickle

import numpy as np
import pytest

from gimbalgen import abi, load_params, sil
from gimbalgen import kinematics as kin
from gimbalgen.follow import (EXT_DT_MAX, FollowReference, camera_axes, follow_state_sane,
                              follow_vector, setpoint_of)
from gimbalgen.params import default_params_path

SHIPPED = sorted(p.stem for p in default_params_path().parent.glob("*.toml"))
DEG = np.pi / 180
TS = 1e-3
F = {f.name: f.mask for f in abi.FOLLOW_FLAGS}
C = {f.name: f.mask for f in abi.FOLLOW_COMMANDS}
MODE = {f.name.split("MODE_")[1]: f.mask for f in abi.FOLLOW_MODES}
NAN4, NAN3 = np.full(4, np.nan), np.full(3, np.nan)


def load(name):
    return load_params(default_params_path().parent / f"{name}.toml")


def frd_quat(params, r0, yaw=0.0, pitch=0.0, roll=0.0):
    """The camera attitude r_I^3 with these Z-Y-X angles of its FRD axes (independently of the
    graph: rotation matrices, then a quaternion)."""
    M = camera_axes(params)
    R = kin.numeric(kin.rot_z(yaw)) @ kin.numeric(kin.rot_y(pitch)) @ kin.numeric(kin.rot_x(roll))
    return kin.rotmat_to_quat(np.diag([1.0, -1.0, -1.0]) @ R @ M.T)


def _qmul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def euler_r0(phi, theta, psi):
    """Eq. (6) in numpy (fast): q_z(psi) q_x(phi) q_y(theta)."""
    c = lambda a, i: np.r_[np.cos(a / 2), np.sin(a / 2) * np.eye(3)[i]]   # noqa: E731
    return _qmul(_qmul(c(psi, 2), c(phi, 0)), c(theta, 1))


def handle(params, t, rng_phase):
    """r_I^0 of a handle turning about the shot's nominal attitude: up to 10 deg at ~1 Hz."""
    phi0, th0, psi0 = params.scenario.handle_attitude
    a = [10 * DEG * np.sin(2 * np.pi * f * t + ph) for f, ph in zip((0.9, 0.7, 1.1), rng_phase)]
    return euler_r0(phi0 + a[0], th0 + a[1], psi0 + a[2] - 0.5 * t)


def ext_q(yaw, pitch, roll):
    """A MAVLink q (FRD in NED, w x y z) of Z-Y-X angles."""
    R = kin.numeric(kin.rot_z(yaw)) @ kin.numeric(kin.rot_y(pitch)) @ kin.numeric(kin.rot_x(roll))
    return kin.rotmat_to_quat(R)


_SESSIONS: dict = {}


def session(params, seed=3, T=24.0):
    """Per tick (u, mode, command, event): a scripted session. ``event`` names a switch. Made
    once per content and kept (every run of the module takes the same inputs), its arrays read
    only."""
    key = (pickle.dumps(params), seed, T)
    if key not in _SESSIONS:
        ticks = tuple(_session(params, seed, T))
        for u, *_ in ticks:
            for v in u.values():
                v.setflags(write=False)
        _SESSIONS[key] = ticks
    return _SESSIONS[key]


def _session(params, seed, T):
    rng = np.random.default_rng(seed)
    ph = rng.uniform(0, 2 * np.pi, 3)
    n = int(round(T / TS))
    for k in range(n):
        t = k * TS
        r0 = handle(params, t, ph)
        u = dict(r0=r0, r3=r0, joystick=np.zeros(3), ext_q=NAN4, ext_rate=NAN3)
        mode, cmd, ev = MODE["LOCK"], 0, None
        if 2.0 <= t < 4.0:
            mode = MODE["PAN"]
        elif 4.0 <= t < 6.0:
            mode = MODE["PAN_TILT"]
        elif 6.0 <= t < 8.0:
            mode = MODE["FPV"]
        elif 8.0 <= t < 12.0:
            mode = MODE["PAN"]
            if 8.5 <= t < 9.5:
                u["joystick"] = np.array([0.8, -0.5, 0.3])
        if k in (round(2.0 / TS), round(4.0 / TS), round(6.0 / TS), round(8.0 / TS),
                 round(12.0 / TS)):
            ev = "mode"
        if k in (round(8.5 / TS), round(9.5 / TS)):
            ev = "joystick"
        if k == round(10.0 / TS):
            cmd, ev = C["GIMBAL_FOLLOW_RECENTER"], "recenter"
        if k == round(11.0 / TS):
            cmd, ev = C["GIMBAL_FOLLOW_RECENTER_STORED"], "recenter"
        if 13.0 <= t < 20.0 and k % 50 == 0:
            # a 20 Hz external stream: attitude (earth yaw), then vehicle-relative yaw with
            # rates, then rate only, a bad frame, then nothing (timeout)
            cmd |= C["GIMBAL_FOLLOW_EXT_NEW"]
            if t < 15.0:
                u["ext_q"] = ext_q(0.3 + 0.2 * (t - 13), -20 * DEG, 0.0)
            elif t < 17.0:
                u["ext_q"] = ext_q(0.1, -30 * DEG + 0.1 * (t - 15), 0.0)
                u["ext_rate"] = np.array([0.0, 0.1, 0.0])
                cmd |= C["GIMBAL_FOLLOW_EXT_YAW_VEHICLE"]
            elif t < 18.0:
                u["ext_rate"] = np.array([np.nan, -0.05, 0.2])
            elif t < 18.1:
                u["ext_q"] = np.array([0.9, 0.1, 0.0, 0.0])         # not unit: rejected
            if k == round(13.0 / TS):
                ev = "external"
        if k == round(19.1 / TS):
            ev = "timeout"
        if t >= 21.0:
            mode = MODE["PAN"]
            if k == round(21.0 / TS):
                ev = "mode"
        if 22.0 <= t < 22.1:
            u["joystick"] = np.array([np.nan, 0.0, 0.0])
        yield u, mode, cmd, ev


def run(gen, params, **kw):
    """r3d, omega3d, status per tick, and the events' ticks."""
    out_r, out_w, out_s, events = [], [], [], []
    first = True
    for k, (u, mode, cmd, ev) in enumerate(session(params, **kw)):
        if first:
            gen.init(u["r3"], u["r0"])
            first = False
        r, w, s = gen.step(u, mode, cmd)
        out_r.append(r)
        out_w.append(w)
        out_s.append(s)
        if ev:
            events.append((k, ev))
    return np.array(out_r), np.array(out_w), np.array(out_s), events


class _Recorded:
    """A generator that keeps its state from before each step."""

    def __init__(self, gen):
        self.gen, self.states = gen, []

    def init(self, r3, r0):
        self.gen.init(r3, r0)

    def step(self, u, mode, cmd):
        self.states.append(np.array(self.gen.state, float))
        return self.gen.step(u, mode, cmd)


@pytest.fixture(scope="module", params=SHIPPED)
def ref_run(request):
    """The reference through the session: params, run()'s outputs, its state before each tick."""
    p = load(request.param)
    rec = _Recorded(FollowReference(p))
    return p, run(rec, p), rec.states


def _rel(r_a, r_b):
    """The rotation angle between two unit quaternions [rad] (2 |vec(a* b)|: accurate near 0,
    where an arccos of their dot product is not)."""
    a = np.asarray(r_a, float)
    d = _qmul(np.r_[a[0], -a[1:]], np.asarray(r_b, float))
    return 2 * float(np.arcsin(min(np.linalg.norm(d[1:]), 1.0)))


def test_c_equals_reference_double(ref_run):
    """The generated double C run on its own through the session equals the reference."""
    p, (r, w, s, _), _ = ref_run
    rc, wc, sc, _ = run(sil.FollowC(p, "double"), p)
    assert max(_rel(a, b) for a, b in zip(r, rc)) < 1e-9
    assert np.abs(w - wc).max() < 1e-9
    assert np.array_equal(s, sc)


def test_c_equals_reference_float(ref_run):
    """The float C: tick by tick from the reference's state (rounded to float), the same
    set-point within float's rounding (the rates within 1e-3 rad/s: the handle's rate is the
    difference of float angles over a tick) and the same flags; run on its own, within 1e-3 rad (the
    angles integrate float's rounding: a set-point at 1 rad moves in steps of 6e-8 rad)."""
    p, (r, w, s, _), states = ref_run
    c = sil.FollowC(p, "float")
    worst_r = worst_w = 0.0
    same = 0
    for k, (u, mode, cmd, _) in enumerate(session(p)):
        c.state = states[k]
        rb, wb, sb = c.step(u, mode, cmd)
        worst_r = max(worst_r, _rel(r[k], rb))
        worst_w = max(worst_w, float(np.abs(w[k] - wb).max()))
        same += s[k] == sb
    assert worst_r < 2e-6, worst_r
    assert worst_w < 1e-3, worst_w     # the handle's rate: a float angle's step over Ts
    assert same >= len(r) - 5, len(r) - same
    rc, wc, sc, _ = run(sil.FollowC(p, "float"), p)
    assert max(_rel(a, b) for a, b in zip(r, rc)) < 1e-3


def test_omega_is_the_derivative(ref_run):
    """The finite difference of r3d over a tick equals the mean of omega3d at its ends (frame 3)
    within 1e-3 rad/s, everywhere in the session."""
    _, (r, w, _, _), _ = ref_run
    worst = 0.0
    for k in range(len(r) - 1):
        a, b = r[k], r[k + 1] * (1 if np.dot(r[k], r[k + 1]) >= 0 else -1)
        d = _qmul(np.r_[a[0], -a[1:]], b)
        rate = 2 * d[1:] / TS            # small-angle: 2 vec(delta) / Ts, frame 3
        worst = max(worst, float(np.abs(rate - 0.5 * (w[k] + w[k + 1])).max()))
    assert worst < 1e-3, worst


def test_bumpless(ref_run):
    """At every switch (mode, joystick start/stop, recenter start, external take-over and
    timeout): r3d within 0.01 deg of last tick's set-point carried on at its rate, omega3d
    within 0.5 deg/s of last tick's."""
    _, (r, w, _, events), _ = ref_run
    kinds = {ev for _, ev in events}
    assert kinds == {"mode", "joystick", "recenter", "external", "timeout"}
    assert _max_rate_step(w) < 0.5 * DEG, _max_rate_step(w) / DEG
    for k, ev in events:
        n = float(np.linalg.norm(w[k - 1]))
        turn = kin.quat_about(n * TS, w[k - 1] / n) if n > 0 else np.array([1.0, 0, 0, 0])
        pred = kin.numeric(kin.quat_mul(r[k - 1], turn))
        assert _rel(pred, r[k]) < 0.01 * DEG, (k, ev, _rel(pred, r[k]) / DEG)
        assert np.abs(w[k] - w[k - 1]).max() < 0.5 * DEG, (k, ev)


def test_session_flags(ref_run):
    _, (_, _, s, events), _ = ref_run
    at = lambda t: s[round(t / TS)]   # noqa: E731
    assert at(10.05) & F["GIMBAL_FOLLOW_RECENTERING"]
    assert at(14.0) & F["GIMBAL_FOLLOW_EXTERNAL"]
    assert s[round(18.0 / TS)] & F["GIMBAL_FOLLOW_EXT_REJECTED"]
    assert at(19.5) & F["GIMBAL_FOLLOW_HOLD"] and not at(19.5) & F["GIMBAL_FOLLOW_EXTERNAL"]
    assert not at(21.5) & F["GIMBAL_FOLLOW_HOLD"]           # a mode change ends the hold
    assert at(22.05) & F["GIMBAL_FOLLOW_BAD_INPUT"]
    assert not any(x & F["GIMBAL_FOLLOW_CORRUPT"] for x in s)


def _yaw_lag(p, omega, T=8.0, mode="PAN", fp=None):
    """A handle turning at omega about the vertical from 1 s to T - 3 s, then still: the
    camera's yaw lag behind the handle over time [rad]."""
    gen = FollowReference(p, fp)
    phi0, th0, psi0 = p.scenario.handle_attitude
    lag = []
    for k in range(int(T / TS)):
        t = k * TS
        psi = psi0 - omega * min(max(t - 1.0, 0.0), T - 4.0)     # z up: -psi is yaw right
        r0 = euler_r0(phi0, th0, psi)
        if k == 0:
            gen.init(r0, r0)
        u = dict(r0=r0, r3=r0, joystick=np.zeros(3), ext_q=NAN4, ext_rate=NAN3)
        gen.step(u, MODE[mode])
        st = abi.FOLLOW_STATE.split(gen.state)
        lag.append(float(st["h_prev"][0] - st["s"][0]))
    return np.array(lag)


@pytest.mark.parametrize("name", SHIPPED)
def test_pan_follow_lag(name):
    """At a constant handle rate the lag is Omega tau + d within 5 %; after the handle stops
    the camera stops at the deadband, without overshoot."""
    p = load(name)
    f = p.follow
    omega = 30 * DEG
    lag = _yaw_lag(p, omega)
    want = omega * f.tau[0] + f.deadband[0]
    steady = lag[round(4.5 / TS)]
    assert abs(steady / want - 1) < 0.05, (steady / DEG, want / DEG)
    after = lag[round(5.0 / TS):]
    assert after.min() > f.deadband[0] * 0.99          # never past the handle's heading
    assert abs(after[-1] - f.deadband[0]) < 1e-3 * DEG


def test_recenter_90deg():
    """The camera 90 deg off the handle's heading: RECENTER brings it within 0.1 deg in 1.5 s,
    overshooting at most 0.5 deg, and ends (RECENTERING clear)."""
    p = load("koenigseder2017")
    r0 = kin.numeric(kin.r_I0_euler(*p.scenario.handle_attitude))
    gen = FollowReference(p)
    gen.init(frd_quat(p, r0, yaw=90 * DEG), r0)
    u = dict(r0=r0, r3=r0, joystick=np.zeros(3), ext_q=NAN4, ext_rate=NAN3)
    yaw, flags = [], []
    for k in range(3000):
        gen.step(u, MODE["LOCK"], C["GIMBAL_FOLLOW_RECENTER"] if k == 0 else 0)
        st = abi.FOLLOW_STATE.split(gen.state)
        yaw.append(float(st["s"][0] - st["h_prev"][0]))
        flags.append(float(st["phase"][0]))
    yaw = np.array(yaw)
    assert np.abs(yaw[round(1.5 / TS):]).max() < 0.1 * DEG, yaw[1500] / DEG
    assert -yaw.min() <= 0.5 * DEG                     # the overshoot past 0
    assert flags[-1] == 0                               # back to the operator's mode


@pytest.mark.parametrize("real", ["double", "float"])
def test_lock_does_not_drift(real):
    """LOCK for a minute with the joystick at rest (noise inside its deadband) and the handle
    turning: the generated set-point does not move at all (< 0.01 deg/min, by far)."""
    p = load("handheld_prt")
    gen = sil.FollowC(p, real)
    rng = np.random.default_rng(5)
    ph = rng.uniform(0, 2 * np.pi, 3)
    r_first = None
    for k in range(60000):
        r0 = handle(p, k * TS, ph)
        if k == 0:
            gen.init(r0, r0)
        u = dict(r0=r0, r3=r0, joystick=rng.uniform(-0.04, 0.04, 3), ext_q=NAN4, ext_rate=NAN3)
        r, w, _ = gen.step(u, MODE["LOCK"])
        r_first = r if r_first is None else r_first
        assert not w.any()
    assert np.array_equal(r, r_first)


def test_external_pitch_down():
    """A MAVLink pitch of -30 deg points the line of sight 30 deg below the horizon, on every
    shipped gimbal (the NED/FRD mapping)."""
    for name in SHIPPED:
        p = load(name)
        r0 = kin.numeric(kin.r_I0_euler(*p.scenario.handle_attitude))
        gen = FollowReference(p)
        gen.init(r0, r0)
        q = ext_q(0.0, -30 * DEG, 0.0)
        for k in range(3000):
            u = dict(r0=r0, r3=r0, joystick=np.zeros(3), ext_rate=NAN3, ext_q=q)
            r, _, s = gen.step(u, MODE["LOCK"], C["GIMBAL_FOLLOW_EXT_NEW"] if k % 50 == 0 else 0)
        los = kin.numeric(kin.quat_rotmat(r)) @ camera_axes(p)[:, 0]    # inertial, z up
        assert abs(np.degrees(np.arcsin(los[2])) + 30) < 0.01, (name, los)
        assert s & F["GIMBAL_FOLLOW_EXTERNAL"]


def test_external_timeout_holds():
    """A 20 Hz attitude stream of a 20 deg/s pan that stops: the set-point carries the pan on
    for EXT_DT_MAX, then holds; HOLD from the timeout on, at rest, until a mode change; a
    rate-only stream runs at its rate until the timeout."""
    p = load("underslung")
    r0 = kin.numeric(kin.r_I0_euler(*p.scenario.handle_attitude))
    gen = FollowReference(p)
    gen.init(r0, r0)
    yaw, flags = [], []
    for k in range(4000):
        new = k % 50 == 0 and k <= 1000
        u = dict(r0=r0, r3=r0, joystick=np.zeros(3), ext_rate=NAN3,
                 ext_q=ext_q(20 * DEG * k * TS, 0.0, 0.0) if new else NAN4)
        _, w, s = gen.step(u, MODE["PAN"] if k >= 3000 else MODE["LOCK"],
                           C["GIMBAL_FOLLOW_EXT_NEW"] if new else 0)
        yaw.append(float(abi.FOLLOW_STATE.split(gen.state)["s"][0]))
        flags.append(s)
    yaw = np.array(yaw)
    assert abs(yaw[1000] - 20 * DEG) < 0.2 * DEG
    assert yaw[1000 + round(EXT_DT_MAX / TS)] - yaw[1000] > 0.8 * 20 * DEG * EXT_DT_MAX
    assert flags[1900] & F["GIMBAL_FOLLOW_EXTERNAL"] and not flags[1900] & F["GIMBAL_FOLLOW_HOLD"]
    assert all(f & F["GIMBAL_FOLLOW_HOLD"] for f in flags[2100:3000])
    assert np.ptp(yaw[2100:3000]) < 1e-9 and not w.any()
    assert not flags[3001] & F["GIMBAL_FOLLOW_HOLD"]              # the mode change ends it
    gen.init(r0, r0)                                               # rate only
    for k in range(1500):
        new = k == 0
        u = dict(r0=r0, r3=r0, joystick=np.zeros(3), ext_q=NAN4,
                 ext_rate=np.array([0.0, 0.0, 0.3]) if new else NAN3)
        gen.step(u, MODE["LOCK"], C["GIMBAL_FOLLOW_EXT_NEW"] if new else 0)
        if k == 900:
            assert abs(abi.FOLLOW_STATE.split(gen.state)["ds"][0] - 0.3) < 1e-9
    assert abi.FOLLOW_STATE.split(gen.state)["ds"][0] == 0.0


def _still(p):
    r0 = kin.numeric(kin.r_I0_euler(*p.scenario.handle_attitude))
    return r0, dict(r0=r0, r3=r0, joystick=np.zeros(3), ext_q=NAN4, ext_rate=NAN3)


def _started(p, fp=None):
    """The handle still at the shot's attitude, its input, and a generator started there."""
    r0, u = _still(p)
    gen = FollowReference(p, fp)
    gen.init(r0, r0)
    return r0, u, gen


def _max_rate_step(ws):
    return float(np.abs(np.diff(np.array(ws), axis=0)).max())


def test_recenter_ends_while_the_handle_turns():
    """PAN, the handle turning at 20 deg/s: a recenter ends (RECENTERING clears) within 1.5 s
    and the camera follows on; a stored pose above the pitch limit is brought to the limit and
    ends too."""
    p = load("koenigseder2017")
    phi0, th0, psi0 = p.scenario.handle_attitude
    gen = FollowReference(p)
    for stored, k_end in (((0.0, 0.0, 0.0), 1500), ((0.0, 80 * DEG, 0.0), 2500)):
        fp = follow_vector(p)
        fp[abi.FOLLOW_PARAMS.slice("stored_pose")] = stored
        gen.fp = fp
        flags = []
        for k in range(3000):
            r0 = euler_r0(phi0, th0, psi0 - 20 * DEG * k * TS)
            if k == 0:
                gen.init(frd_quat(p, r0, yaw=40 * DEG), r0)
            u = dict(r0=r0, r3=r0, joystick=np.zeros(3), ext_q=NAN4, ext_rate=NAN3)
            cmd = (C["GIMBAL_FOLLOW_RECENTER_STORED"] if any(stored) else
                   C["GIMBAL_FOLLOW_RECENTER"]) if k == 100 else 0
            _, _, s = gen.step(u, MODE["PAN"], cmd)
            flags.append(s)
        assert flags[100] & F["GIMBAL_FOLLOW_RECENTERING"]
        assert not any(f & F["GIMBAL_FOLLOW_RECENTERING"] for f in flags[100 + k_end:]), stored
        st = abi.FOLLOW_STATE.split(gen.state)
        assert abs(st["s"][1] - min(stored[1], p.follow.pitch_limits[1])) < 1e-3


def test_pitch_limit_is_bumpless():
    """Full pitch stick into the upper limit, and a start 15 deg outside it: the pitch stops at
    (or is brought to) the limit with no rate step above 0.5 deg/s; no offset wind-up in
    PAN_TILT: the stick back down moves the camera at once."""
    p = load("handheld_prt")
    hi = p.follow.pitch_limits[1]
    r0, u = _still(p)
    for start, mode in ((0.0, "LOCK"), (hi + 15 * DEG, "LOCK"), (0.0, "PAN_TILT")):
        gen = FollowReference(p)
        gen.init(frd_quat(p, r0, pitch=start), r0)
        ws, pitch = [], []
        for k in range(5000):
            u["joystick"] = np.array([0.0, 1.0 if start == 0.0 and k < 4000 else
                                      (-1.0 if k >= 4000 else 0.0), 0.0])
            _, w, _ = gen.step(u, MODE[mode])
            ws.append(w)
            pitch.append(float(abi.FOLLOW_STATE.split(gen.state)["s"][1]))
        assert _max_rate_step(ws) < 0.5 * DEG, (start, mode, _max_rate_step(ws) / DEG)
        assert max(pitch[:4000]) <= max(hi, start) + 1e-9
        assert abs(pitch[3999] - hi) < 1e-6, (start, mode, pitch[3999] / DEG)
        assert pitch[4500] < hi - 5 * DEG, (start, mode)     # the stick back: it moves


def test_joystick_release_does_not_creep():
    """PAN, the handle still: a yaw pan by stick stops where the stick lets it stop."""
    p = load("koenigseder2017")
    r0, u, gen = _started(p)
    yaw = []
    for k in range(4000):
        u["joystick"] = np.array([1.0 if k < 1000 else 0.0, 0.0, 0.0])
        gen.step(u, MODE["PAN"])
        yaw.append(float(abi.FOLLOW_STATE.split(gen.state)["s"][0]))
    stop = int(np.argmax(np.abs(np.diff(yaw[1000:])) == 0)) + 1000
    assert abs(yaw[-1] - yaw[stop]) < 1e-9, (yaw[-1] - yaw[stop]) / DEG


def test_nadir_target_keeps_its_heading():
    """A MAVLink nadir (pitch -90 deg) with a yaw: the line of sight straight down and the
    image turned by that yaw (Z-Y-X at gimbal lock)."""
    p = load("underslung")
    fp = follow_vector(p)
    fp[abi.FOLLOW_PARAMS.slice("pitch_limits")] = [-90 * DEG, 30 * DEG]
    r0, u, gen = _started(p, fp)
    for k in range(4000):
        u["ext_q"] = ext_q(60 * DEG, -90 * DEG, 0.0) if k % 50 == 0 else NAN4
        r, _, _ = gen.step(u, MODE["LOCK"], C["GIMBAL_FOLLOW_EXT_NEW"] if k % 50 == 0 else 0)
    want = frd_quat(p, r0, yaw=60 * DEG, pitch=-90 * DEG)
    assert _rel(r, want) < 0.05 * DEG, _rel(r, want) / DEG


def test_absurd_external_rates_rejected():
    p = load("koenigseder2017")
    r0, u, gen = _started(p)
    u["ext_rate"] = np.array([0.0, 0.0, 1e21])
    _, _, s = gen.step(u, MODE["LOCK"], C["GIMBAL_FOLLOW_EXT_NEW"])
    assert s & F["GIMBAL_FOLLOW_EXT_REJECTED"] and not s & F["GIMBAL_FOLLOW_EXTERNAL"]


def test_mode_change_during_external_waits():
    """A mode change while the external target has control is kept: at the timeout the
    operator's mode takes over (no HOLD)."""
    p = load("koenigseder2017")
    r0, u, gen = _started(p)
    flags = []
    for k in range(2500):
        new = k % 50 == 0 and k <= 500
        u["ext_q"] = ext_q(0.2, -0.1, 0.0) if new else NAN4
        _, _, s = gen.step(u, MODE["PAN"] if k >= 300 else MODE["LOCK"],
                           C["GIMBAL_FOLLOW_EXT_NEW"] if new else 0)
        flags.append(s)
    assert flags[400] & F["GIMBAL_FOLLOW_EXTERNAL"]
    assert not any(f & (F["GIMBAL_FOLLOW_EXTERNAL"] | F["GIMBAL_FOLLOW_HOLD"])
                   for f in flags[1600:])


def test_external_rate_from_frames():
    """Attitude frames at 20 Hz without rates, of a 30 deg/s pan: interpolated to 1 kHz, the
    set-point's rate ripple below 1 deg/s once settled."""
    p = load("koenigseder2017")
    r0 = kin.numeric(kin.r_I0_euler(*p.scenario.handle_attitude))
    gen = FollowReference(p)
    gen.init(r0, r0)
    rates = []
    for k in range(6000):
        new = k % 50 == 0
        u = dict(r0=r0, r3=r0, joystick=np.zeros(3), ext_rate=NAN3,
                 ext_q=ext_q(30 * DEG * k * TS, -10 * DEG, 0.0) if new else NAN4)
        gen.step(u, MODE["LOCK"], C["GIMBAL_FOLLOW_EXT_NEW"] if new else 0)
        rates.append(abi.FOLLOW_STATE.split(gen.state)["ds"][0])
    rates = np.array(rates[3000:])
    assert np.abs(rates - 30 * DEG).max() < 1 * DEG, np.abs(rates - 30 * DEG).max() / DEG


@pytest.mark.parametrize("real", ["double", "float"])
def test_corrupt_state_restarts(real):
    """Any field of the state set to NaN, +-1e30 or (integer fields) 0.5: CORRUPT, restarted at
    r3, the next tick clean; bad parameters: BAD_PARAMS, the state not touched."""
    p = load("koenigseder2017")
    gen = sil.FollowC(p, real)
    r0 = kin.numeric(kin.r_I0_euler(*p.scenario.handle_attitude))
    r3 = frd_quat(p, r0, yaw=0.2, pitch=-0.1)
    u = dict(r0=r0, r3=r3, joystick=np.zeros(3), ext_q=NAN4, ext_rate=NAN3)
    for f in abi.FOLLOW_STATE.real_fields():
        for bad in (np.nan, 1e30, -1e30, 0.5):
            gen.init(r3, r0)
            for _ in range(5):
                gen.step(u, MODE["PAN"])
            x = gen.state
            x[abi.FOLLOW_STATE.slice(f.name)][0] = bad
            gen.state = x
            r, w, s = gen.step(u, MODE["PAN"])
            insane = not follow_state_sane(x, TS)
            assert bool(s & F["GIMBAL_FOLLOW_CORRUPT"]) == insane, (f.name, bad)
            if insane:
                assert _rel(r, r3) < 1e-4
            r, w, s = gen.step(u, MODE["PAN"])
            assert not s & F["GIMBAL_FOLLOW_CORRUPT"] and np.all(np.isfinite(r)), (f.name, bad)
    fp = follow_vector(p)
    for f in abi.FOLLOW_PARAMS.real_fields():
        lo, hi = abi.FOLLOW_RANGES[f.name]
        for i, bad in itertools.product(range(f.length), (np.nan, np.inf, lo - 1e-3 - abs(lo),
                                                          hi + 1e-3 + abs(hi))):
            v = fp.copy()
            v[abi.FOLLOW_PARAMS.offset(f.name) + i] = bad
            g = gen
            g.set_params(fp)
            g.init(r3, r0)
            g.set_params(v)
            before = g.state
            _, _, s = g.step(u, MODE["PAN"])
            assert s == F["GIMBAL_FOLLOW_BAD_PARAMS"], (f.name, i, bad)
            assert np.array_equal(g.state, before)
    x = gen.state                                   # bad parameters and a corrupted state:
    x[0] = np.nan                                   # the camera's attitude, at rest
    gen.state = x
    r, w, s = gen.step(u, MODE["PAN"])
    assert s == F["GIMBAL_FOLLOW_BAD_PARAMS"] and _rel(r, r3) < 1e-6 and not w.any()
    v = fp.copy()                                   # the pitch limits out of order
    v[abi.FOLLOW_PARAMS.slice("pitch_limits")] = [0.2, -0.2]
    g.set_params(v)
    assert g.step(u, MODE["PAN"])[2] == F["GIMBAL_FOLLOW_BAD_PARAMS"]


def test_reference_and_c_setpoint_agree_with_closed_form():
    """setpoint_of against rotation matrices: r3d = T R_z R_y R_x M^T, omega3d = M (Euler-rate
    map), for random angles."""
    rng = np.random.default_rng(11)
    for name in SHIPPED:
        p = load(name)
        M = camera_axes(p)
        assert np.allclose(M.T @ M, np.eye(3)) and np.linalg.det(M) > 0
        for _ in range(20):
            s = rng.uniform([-np.pi, -1.4, -np.pi], [np.pi, 1.4, np.pi])
            ds = rng.normal(size=3)
            r, w = setpoint_of(s, ds, M)
            r = kin.numeric(r)
            R = (np.diag([1.0, -1.0, -1.0]) @ kin.numeric(kin.rot_z(s[0]))
                 @ kin.numeric(kin.rot_y(s[1])) @ kin.numeric(kin.rot_x(s[2])) @ M.T)
            assert np.allclose(kin.numeric(kin.quat_rotmat(r)), R, atol=1e-12)
            # omega by differentiating R numerically
            h = 1e-6
            s2 = s + h * ds
            r2 = kin.numeric(setpoint_of(s2, ds, M)[0])
            d = kin.numeric(kin.quat_mul(kin.quat_conj(r), r2))
            assert np.allclose(2 * d[1:] / h, kin.numeric(w), atol=1e-5)


def _report_c(lib, ffi, r0, r3, w3):
    est = ffi.new("gimbal_mekf_output*")
    est.r0[0:4], est.r3[0:4], est.omega3[0:3] = list(r0), list(r3), list(w3)
    q, rate, dy = ffi.new("gimbal_real[4]"), ffi.new("gimbal_real[3]"), ffi.new("gimbal_real*")
    status = lib.gimbal_follow_report(est, q, rate, dy)
    return np.array(list(q)), np.array(list(rate)), float(dy[0]), int(status)


@pytest.mark.parametrize("real", ["double", "float"])
@pytest.mark.parametrize("name", SHIPPED)
def test_report_against_rotation_matrices(name, real):
    """gimbal_follow_report against numpy: q_z(delta_yaw) q is the camera's FRD frame in W
    (T R(r3) M, built from rotation matrices), delta_yaw the heading of the handle's FRD frame
    (T R(r0) M), the rate M^T omega3; both precisions, random attitudes."""
    p = load(name)
    mod = sil.load_generated(p, real)
    M, T = camera_axes(p), np.diag([1.0, -1.0, -1.0])
    rng = np.random.default_rng(11)
    tol = 1e-12 if real == "double" else 3e-6
    for _ in range(200):
        r0, r3 = (v / np.linalg.norm(v) for v in rng.normal(size=(2, 4)))
        w3 = rng.normal(size=3)
        q, rate, dy, status = _report_c(mod.lib, mod.ffi, r0, r3, w3)
        assert status == 0 and q[0] >= 0
        Rh = T @ kin.numeric(kin.quat_rotmat(r0)) @ M
        c2 = Rh[0, 0] ** 2 + Rh[1, 0] ** 2
        heading = np.arctan2(Rh[1, 0], Rh[0, 0]) if c2 > 1e-10 else np.arctan2(-Rh[0, 1],
                                                                                Rh[1, 1])
        assert abs(np.angle(np.exp(1j * (dy - heading)))) < 10 * tol / max(c2, 1e-3)
        q_w = _qmul([np.cos(dy / 2), 0, 0, np.sin(dy / 2)], q)
        R_cam = T @ kin.numeric(kin.quat_rotmat(r3)) @ M
        assert np.abs(kin.numeric(kin.quat_rotmat(q_w)) - R_cam).max() < 10 * tol
        assert np.abs(rate - M.T @ w3).max() < 10 * tol * (1 + np.abs(w3).max())


def test_report_rejects_what_is_no_attitude():
    p = load(SHIPPED[0])
    mod = sil.load_generated(p, "float")
    good = np.array([1.0, 0, 0, 0])
    for r0, r3, w3 in ((good, NAN4, np.zeros(3)), (2 * good, good, np.zeros(3)),
                       (good, good, [0, np.inf, 0]), (np.zeros(4), good, np.zeros(3))):
        q, rate, dy, status = _report_c(mod.lib, mod.ffi, r0, r3, w3)
        assert status == F["GIMBAL_FOLLOW_BAD_INPUT"]
        assert list(q) == [1, 0, 0, 0] and not rate.any() and dy == 0


def test_report_of_an_external_target_round_trips():
    """A MAVLink target (yaw 40 deg from the handle's heading, pitch -30 deg, roll 5 deg, vehicle
    frame for the yaw) through the generator comes back from gimbal_follow_report as the same
    vehicle-frame q, on every shipped gimbal."""
    for name in SHIPPED:
        p = load(name)
        r0 = kin.numeric(kin.r_I0_euler(*p.scenario.handle_attitude))
        gen, fc = FollowReference(p), sil.FollowC(p, "double")
        gen.init(r0, r0)
        target = ext_q(40 * DEG, -30 * DEG, 5 * DEG)
        cmd = C["GIMBAL_FOLLOW_EXT_NEW"] | C["GIMBAL_FOLLOW_EXT_YAW_VEHICLE"]
        for k in range(3000):
            u = dict(r0=r0, r3=r0, joystick=np.zeros(3), ext_rate=NAN3, ext_q=target)
            r, _, s = gen.step(u, MODE["LOCK"], cmd if k % 50 == 0 else 0)
        q, _, _, status = _report_c(fc.lib, fc.ffi, r0, r, np.zeros(3))
        assert status == 0
        assert min(np.abs(q - target).max(), np.abs(q + target).max()) < 1e-6, (name, q, target)
