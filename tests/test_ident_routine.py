"""The camera identification routine on the full plant with simulated sensors, every shipped
gimbal, the generated float C (gimbal_ident_*) in the loop: a camera 20 % heavier, its COG 30 %
further out and its inertia 30 % larger than the parameter file's is found. The generated C
against the Python reference (gimbalgen.ident_tick) on the same samples, both precisions; the
square-root least squares against numpy's; the aborts (handle moved, sensors missing, a joint
blocked, a corrupted state, bad parameters). Seeded."""
import numpy as np
import pytest

from gimbalgen import GimbalModel, abi, load_params, sil
from gimbalgen.controller import runtime_vector
from gimbalgen.ident_tick import BAD_TICKS, BLEND_S, MOVE_TICKS, SETTLE_S, IdentReference
from gimbalgen.model import CAMERA_PARAMETERS, camera_parameters
from gimbalgen.params import default_params_path

SHIPPED = sorted(p.stem for p in default_params_path().parent.glob("*.toml"))
SEED = 4
F = {f.name: f.mask for f in abi.IDENT_FLAGS}


def off_camera(p):
    """The true camera: mass +20 %, COG +30 %, inertia +30 % of the file's."""
    c = p.camera
    return p.with_camera(c.mass * 1.2, c.com * 1.3, c.inertia * 1.3)


def load(name):
    return load_params(default_params_path().parent / f"{name}.toml")


@pytest.fixture(scope="module", params=SHIPPED)
def identified(request):
    p = load(request.param)
    pt = off_camera(p)
    ref = IdentReference(GimbalModel(p))
    run = sil.run_identification(GimbalModel(pt), sil.IdentC(p, "float"), runtime_vector(p),
                                 seed=SEED)
    return p, pt, ref, run


def test_finds_the_camera(identified):
    p, pt, ref, run = identified
    assert run.finish & F["GIMBAL_IDENT_WRITTEN"], run.finish
    assert not run.status[-1] & (F["GIMBAL_IDENT_MOVED"] | F["GIMBAL_IDENT_SATURATED"])
    truth = ref.base.beta(camera_parameters(pt))
    m = pt.camera.mass
    for row, i in enumerate(ref.base.independent):
        name, err = CAMERA_PARAMETERS[i], run.beta[row] - truth[row]
        if 1 <= i <= 3:      # first moments: 2 %, or 0.3 mm of COG
            assert abs(err) <= max(0.02 * abs(truth[row]), 3e-4 * m), (name, err)
        else:                # the mass, the inertia about frame 3's origin: 10 %
            assert abs(err) <= 0.10 * abs(truth[row]), (name, err, truth[row])
        assert run.std[row] > 0


def test_writes_the_camera(identified):
    """gimbal_params' camera after the routine has the base parameters found; the rest of the
    controller part is untouched."""
    p, _, ref, run = identified
    rt0 = runtime_vector(p)
    cam = abi.PARAMS.split(run.rt, "controller")
    pn = p.with_camera(float(cam["camera_mass"][0]), cam["camera_com"],
                       _inertia(cam["camera_inertia"]))
    # the camera is written in float: its base parameters agree to float's rounding
    np.testing.assert_allclose(ref.base.beta(camera_parameters(pn)), run.beta, rtol=1e-5,
                               atol=1e-9)
    k = abi.PARAMS.offset("friction_viscous")
    np.testing.assert_array_equal(run.rt[k:], rt0[k:].astype(np.float32))


def _inertia(v):
    return np.array([[v[0], v[3], v[4]], [v[3], v[1], v[5]], [v[4], v[5], v[2]]])


def test_square_root_least_squares_equals_numpy():
    """Rows rotated in by ident_qr, solved by ident_finish: numpy's least squares and its
    covariance s^2 (W^T W)^-1, s^2 = |r|^2 / (rows - n)."""
    p = load("handheld_prt")
    ref = IdentReference(GimbalModel(p))
    L = ref.layout
    nb = ref.base.rank
    rng = np.random.default_rng(SEED)
    sl = L.split(np.arange(L.size))
    x = np.zeros(L.size)
    Ws, ys = [], []
    for _ in range(40):
        rows = rng.normal(size=(3, nb + 1)) * np.r_[rng.uniform(0.01, 1, nb), 1.0]
        x[sl["row_buf"]] = rows.ravel()
        x = np.array(ref.fn["ident_qr"](x)).ravel()
        Ws.append(rows[:, :nb])
        ys.append(rows[:, nb])
    W, y = np.vstack(Ws), np.concatenate(ys)
    _, beta, std, _ = ref.fn["ident_finish"](x, runtime_vector(p))
    b_np, res, *_ = np.linalg.lstsq(W, y, rcond=None)
    np.testing.assert_allclose(np.array(beta).ravel(), b_np, rtol=1e-9)
    s2 = float(res[0]) / (len(y) - nb)
    np.testing.assert_allclose(np.array(std).ravel(),
                               np.sqrt(s2 * np.diag(np.linalg.inv(W.T @ W))), rtol=1e-9)


@pytest.fixture(scope="module")
def paper():
    p = load("koenigseder2017")
    return p, GimbalModel(p)


ROUTINES = {"reference": lambda p, m: IdentReference(m), "c_float": lambda p, m: sil.IdentC(p)}


@pytest.mark.parametrize("routine", ROUTINES)
def test_aborts_when_the_handle_moves(paper, routine):
    """The paper's shot (the operator walking) instead of a table: MOVED soon after the settle,
    zero torque from then on, nothing written."""
    p, m = paper
    run = sil.run_identification(m, ROUTINES[routine](p, m), runtime_vector(p), scenario="paper",
                                 seed=SEED, duration=3.0)
    moved = np.flatnonzero(run.status & F["GIMBAL_IDENT_MOVED"])
    assert moved.size and run.t[moved[0]] <= SETTLE_S + 0.1 + MOVE_TICKS * p.controller.Ts
    assert np.all(run.tau[moved[0]:] == 0)
    assert not run.finish & F["GIMBAL_IDENT_WRITTEN"]


@pytest.mark.parametrize("routine", ROUTINES)
def test_aborts_without_sensors(paper, routine):
    p, m = paper
    t_cut = 2.0

    def cut(t, z, valid):
        return z, valid if t < t_cut else 0
    run = sil.run_identification(m, ROUTINES[routine](p, m), runtime_vector(p), seed=SEED,
                                 inject=cut, duration=2.5)
    bad = np.flatnonzero(run.status & F["GIMBAL_IDENT_SENSOR"])
    assert bad.size and abs(run.t[bad[0]] - (t_cut + (BAD_TICKS - 1) * p.controller.Ts)) < 2e-3
    assert np.all(run.tau[bad[0]:] == 0)
    assert not run.finish & F["GIMBAL_IDENT_WRITTEN"]


@pytest.mark.parametrize("routine", ROUTINES)
def test_aborts_on_a_blocked_joint(paper, routine):
    """An encoder that stops (the joint blocked, as the routine sees it): TRACKING once the
    excitation has left it 0.2 rad behind; tau = 0 after."""
    p, m = paper
    k_q = abi.SENSORS.slice("q")
    held = {}

    def block(t, z, valid):
        if t >= SETTLE_S:
            held.setdefault("q", z[k_q].copy())
            z[k_q] = held["q"]
        return z, valid
    run = sil.run_identification(m, ROUTINES[routine](p, m), runtime_vector(p), seed=SEED,
                                 inject=block, duration=8.0)
    bad = np.flatnonzero(run.status & F["GIMBAL_IDENT_TRACKING"])
    assert bad.size
    assert np.all(run.tau[bad[0]:] == 0)
    assert not run.finish & F["GIMBAL_IDENT_WRITTEN"]


@pytest.mark.parametrize("routine", ROUTINES)
def test_refuses_too_little_data(paper, routine):
    """Finished right after the settle: no rows, UNCERTAIN, nothing written."""
    p, m = paper
    run = sil.run_identification(m, ROUTINES[routine](p, m), runtime_vector(p), seed=SEED,
                                 duration=1.5)
    assert run.finish & F["GIMBAL_IDENT_UNCERTAIN"]
    assert not run.finish & F["GIMBAL_IDENT_WRITTEN"]
    rt = runtime_vector(p)
    np.testing.assert_array_equal(run.rt, rt.astype(np.float32) if routine == "c_float" else rt)


class Recorder:
    """A routine that passes the samples on and keeps them."""

    def __init__(self, inner):
        self.inner, self.samples = inner, []

    def start(self, z, valid, rt):
        return self.inner.start(z, valid, rt)

    def step(self, z, valid, rt):
        self.samples.append((z.copy(), valid))
        return self.inner.step(z, valid, rt)

    def finish(self, rt):
        return self.inner.finish(rt)


@pytest.mark.parametrize("real,tol", [("double", 1e-9), ("float", 2e-3)])
def test_generated_c_equals_the_reference(paper, real, tol):
    """The reference's samples of a run into the record (with one missing encoder sample and a
    NaN) replayed into the generated C: the torques per tick, the state and the fit agree
    (``tol`` relative to each quantity's scale: float's rounding, amplified by the torque
    law's stiffness)."""
    p, m = paper
    pt = off_camera(p)
    rt = runtime_vector(p)
    T = SETTLE_S + BLEND_S + 1.0

    def glitch(t, z, valid):
        if abs(t - 3.5) < 1e-9:
            valid &= ~abi.flag("GIMBAL_VALID_Q")
        if abs(t - 3.6) < 1e-9:
            z[0] = np.nan
        return z, valid
    rec = Recorder(IdentReference(m))
    run = sil.run_identification(GimbalModel(pt), rec, rt, seed=SEED, inject=glitch, duration=T)
    ref = rec.inner
    c = sil.IdentC(p, real)
    c.start(*rec.samples[0], rt)
    taus = np.array([c.step(z, v, rt)[0] for z, v in rec.samples])
    np.testing.assert_allclose(taus, run.tau, atol=tol * np.abs(run.tau).max())
    x_c = sil.reals(c.ffi, c.st, "gimbal_ident_state").astype(float)
    parts_c, parts_r = abi.IDENT_STATE.split(x_c), abi.IDENT_STATE.split(ref.state)
    for name in ("k", "diag", "rows", "move_run", "bad_run"):
        assert parts_c[name] == parts_r[name], name
    for name in ("R", "z", "qf", "tf", "acc_sum"):
        scale = np.abs(parts_r[name]).max()
        np.testing.assert_allclose(parts_c[name], parts_r[name], atol=tol * scale, err_msg=name)
    rt_c, beta_c, std_c, fin_c = c.finish(rt)
    _, beta_r, std_r, fin_r = ref.finish(rt)
    assert fin_c == fin_r
    np.testing.assert_allclose(beta_c, beta_r, rtol=10 * tol, atol=10 * tol * np.abs(beta_r).max())


def test_corrupted_state_and_bad_params(paper):
    p, m = paper
    rt = runtime_vector(p)
    c = sil.IdentC(p, "double")
    z = np.zeros(abi.SENSORS.n_reals())
    z[abi.SENSORS.slice("acc0")] = [-9.81, 0, 0]
    valid = abi.valid_mask(abi.ALL_SENSORS)
    assert c.start(z, 0, rt) == F["GIMBAL_IDENT_SENSOR"]
    assert c.start(z, valid, rt) == 0
    tau, st = c.step(z, valid, rt)
    assert st & F["GIMBAL_IDENT_CORRUPT"] == 0
    c.st.k = float("nan")
    tau, st = c.step(z, valid, rt)
    assert st == F["GIMBAL_IDENT_CORRUPT"] and np.all(tau == 0)
    c.st.k = 10.0
    c.st.qf[0] = float("nan")
    tau, st = c.step(z, valid, rt)
    assert st & F["GIMBAL_IDENT_CORRUPT"] and np.all(tau == 0)
    tau, st = c.step(z, valid, rt)             # sticky: aborted
    assert st & F["GIMBAL_IDENT_CORRUPT"] and np.all(tau == 0)
    bad = rt.copy()
    bad[abi.PARAMS.offset("camera_mass")] = -1.0
    tau, st = c.step(z, valid, bad)
    assert st == F["GIMBAL_IDENT_BAD_PARAMS"] and np.all(tau == 0)
    assert c.start(z, valid, bad) == F["GIMBAL_IDENT_BAD_PARAMS"]
    _, _, _, fin = c.finish(rt)
    assert not fin & F["GIMBAL_IDENT_WRITTEN"]


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_offline_fit_of_the_log_equals_the_routine(identified, tmp_path, suffix):
    """The run's log (gimbalgen.runlog) fitted offline (the reference on the logged torques)
    gives the base parameters the generated float routine found on board."""
    from gimbalgen import runlog
    from gimbalgen.studies.identification import fit_log
    p, _, _, run = identified
    path = runlog.write_log(tmp_path / f"run{suffix}", run.t, run.sensors, run.valid, run.tau)
    log = runlog.read_log(path, p.controller.Ts)
    (rt, beta, std, status), base = fit_log(p, log)
    assert status == run.finish
    np.testing.assert_allclose(beta, run.beta, rtol=2e-3, atol=2e-3 * np.abs(run.beta).max())
    np.testing.assert_allclose(std, run.std, rtol=0.2)


def test_the_compiled_reference_steps_as_casadis_call(identified):
    """IdentReference(native=True), which fit_log uses, goes through a log's ticks (the record's
    rows and qr among them) with the state of CasADi's call of the same graphs."""
    p, _, ref, run = identified
    rt = runtime_vector(p)
    fast = IdentReference(GimbalModel(p), native=True)
    k0 = int(round((SETTLE_S + BLEND_S) / p.controller.Ts)) - 500
    for r in (ref, fast):
        assert r.start(run.sensors[0], int(run.valid[0]), rt) == 0
    for k in range(k0 + 1500):
        args = (run.sensors[k], int(run.valid[k]), rt, run.tau[k])
        if k < k0:                          # the settle phase: the slow one only where it counts
            fast.step_logged(*args)
            continue
        if k == k0:
            ref.state = fast.state.copy()
        assert ref.step_logged(*args) == fast.step_logged(*args)
        np.testing.assert_allclose(fast.state, ref.state, rtol=1e-12, atol=1e-12)
    assert np.any(abi.IDENT_STATE.split(fast.state)["R"] != 0)      # rows went into the fit


def test_bad_logs_are_refused(tmp_path, paper):
    from gimbalgen import runlog
    p, _ = paper
    n = 10
    t = np.arange(n) * p.controller.Ts
    z = np.zeros((n, abi.SENSORS.n_reals()))
    good = runlog.write_log(tmp_path / "g.npz", t, z, np.full(n, 31), np.zeros((n, 3)))
    assert len(runlog.read_log(good, p.controller.Ts)["t"]) == n
    cases = {"steps": (t * 2, 31), "nonfinite": (np.r_[t[:-1], np.nan], 31),
             "valid": (t, -1)}
    for name, (tt, v) in cases.items():
        f = runlog.write_log(tmp_path / f"{name}.csv", tt, z, np.full(n, v), np.zeros((n, 3)))
        with pytest.raises(runlog.LogError):
            runlog.read_log(f, p.controller.Ts)
    (tmp_path / "short.csv").write_text("t,q1\n0,1\n")
    with pytest.raises(runlog.LogError, match="'omega0_x' missing"):
        runlog.read_log(tmp_path / "short.csv", p.controller.Ts)
    with pytest.raises(runlog.LogError, match=r"\.csv or \.npz"):
        runlog.read_log(tmp_path / "x.txt", p.controller.Ts)
