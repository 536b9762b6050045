"""Self-checks of the independent Newton-Euler reference (tests/reference/newton_euler.py).

Every check compares the RNE against something that does not share its structure: energy
gradients, power balance, Euler-Lagrange equations from a numerically differentiated Lagrangian,
the quadratic form of the kinetic energy, energy conservation of a free gimbal integrated with the
reference's own forward dynamics, and finite differences of point positions for the IMU kinematics.
They run on the paper's gimbal (axes y, z, x through one point) and on random gimbals with
arbitrary joint axes and joint offsets; a private copy of the paper-only formulas checks that the
general code reproduces them.
"""
import numpy as np
import pytest

try:
    from tests.reference import newton_euler as ne
except ImportError:  # tests/ is not a package: pytest puts tests/ itself on sys.path
    from reference import newton_euler as ne

SEED = 20240517


# --------------------------------------------------------------------------- helpers


def random_rotation(rng):
    qq = rng.normal(size=4)
    return ne.quat_to_rot(qq / np.linalg.norm(qq))


def random_unit_quat(rng):
    qq = rng.normal(size=4)
    return qq / np.linalg.norm(qq)


def random_params(rng, gravity=9.81):
    """Physically valid random bodies: inertia = tr(J) 1 - J with J = R diag(j) R^T, j > 0."""
    mass = rng.uniform(0.2, 3.0, size=4)
    com = rng.uniform(-0.05, 0.05, size=(4, 3))
    inertia = np.empty((4, 3, 3))
    for b in range(4):
        R = random_rotation(rng)
        J = R @ np.diag(rng.uniform(1e-4, 1e-2, size=3)) @ R.T
        inertia[b] = np.trace(J) * np.eye(3) - J
    return ne.make_params(mass, com, inertia, gravity=gravity,
                          viscous=rng.uniform(0.001, 0.01, 3), coulomb=rng.uniform(0.01, 0.03, 3),
                          tanh_shape=rng.uniform(10, 200, 3))


def param_sets():
    """The paper's gimbal (TOML, two random bodies sets) and three random gimbals (random axes,
    joint offsets, bodies, friction)."""
    rng = np.random.default_rng(SEED)
    sets = [("toml", ne.load_reference_params()), ("random0", random_params(rng)),
            ("random1", random_params(rng))]
    rng_g = np.random.default_rng(SEED + 100)
    sets += [(f"gimbal{i}", ne.random_gimbal(rng_g)) for i in range(3)]
    return sets


PARAMS = param_sets()
PARAM_IDS = [name for name, _ in PARAMS]
PARAM_VALUES = [p for _, p in PARAMS]


def random_state(rng):
    return (rng.uniform(-np.pi, np.pi, 3), rng.normal(0.0, 2.0, 3), rng.normal(0.0, 5.0, 3))


def d1(f, x, h):
    """5-point central first derivative of scalar/array function f at scalar x."""
    return (-f(x + 2 * h) + 8 * f(x + h) - 8 * f(x - h) + f(x - 2 * h)) / (12 * h)


def grad(f, x, h):
    x = np.asarray(x, float)
    out = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = 1.0
        out.append(d1(lambda s: f(x + s * e), 0.0, h))
    return np.array(out)


def rel_err(a, b):
    return np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-12)


# --------------------------------------------------------------------------- analytic base motion


def _axis_quat(axis, th, dth, ddth):
    """q(t) = [cos(th/2), sin(th/2) axis] and its 1st/2nd time derivatives."""
    c, s = np.cos(th / 2), np.sin(th / 2)
    a = np.asarray(axis, float)
    qv = np.concatenate(([c], s * a))
    tq = 0.5 * np.concatenate(([-s], c * a))           # dq/dth
    ttq = -0.25 * qv                                     # d2q/dth2
    return qv, dth * tq, ddth * tq + dth ** 2 * ttq


class BaseMotion:
    """r0(t) = rc (x) qz(a1) (x) qy(a2) (x) qx(a3), a_i = A_i sin(W_i t + phi_i);
    p(t) = P sin(Wp t + phip) elementwise.  Analytic 1st/2nd derivatives."""

    def __init__(self, rng):
        self.rc = random_unit_quat(rng)
        self.A = rng.uniform(0.2, 0.6, 3)
        self.W = rng.uniform(1.0, 4.0, 3)
        self.phi = rng.uniform(0, 2 * np.pi, 3)
        self.P = rng.uniform(0.05, 0.2, 3)
        self.Wp = rng.uniform(1.0, 5.0, 3)
        self.phip = rng.uniform(0, 2 * np.pi, 3)

    def angles(self, t):
        ph = self.W * t + self.phi
        return self.A * np.sin(ph), self.A * self.W * np.cos(ph), -self.A * self.W ** 2 * np.sin(ph)

    def quat(self, t):
        th, dth, ddth = self.angles(t)
        facs = [(self.rc, np.zeros(4), np.zeros(4))]
        for i, ax in enumerate(np.eye(3)[[2, 1, 0]]):
            facs.append(_axis_quat(ax, th[i], dth[i], ddth[i]))
        # product rule over the factor list
        r, dr, ddr = facs[0]
        for f, df, ddf in facs[1:]:
            r, dr, ddr = (ne.quat_mul(r, f),
                          ne.quat_mul(dr, f) + ne.quat_mul(r, df),
                          ne.quat_mul(ddr, f) + 2 * ne.quat_mul(dr, df) + ne.quat_mul(r, ddf))
        return r, dr, ddr

    def pos(self, t):
        ph = self.Wp * t + self.phip
        return self.P * np.sin(ph), self.P * self.Wp * np.cos(ph), -self.P * self.Wp ** 2 * np.sin(ph)


def lagrangian(params, base, q, dq, t):
    r, dr, _ = base.quat(t)
    p, dp, _ = base.pos(t)
    T, V = ne.energies(params, q, dq, ne.quat_to_rot(r), ne.quat_to_rot_dot(r, dr), p, dp)
    return T - V


def euler_lagrange_torque(params, base, q, dq, ddq, t0):
    """tau = d/dt dL/ddq - dL/dq along q(s) = q + dq s + ddq s^2/2, all by finite differences.

    L is quadratic in dq, so the inner central difference in dq (step 1) is exact up to rounding.
    """
    def dL_ddq(s):
        qs, dqs = q + dq * s + 0.5 * ddq * s * s, dq + ddq * s
        return grad(lambda v: lagrangian(params, base, qs, v, t0 + s), dqs, 0.5)

    ddt = d1(dL_ddq, 0.0, 1e-3)
    dLdq = grad(lambda x: lagrangian(params, base, x, dq, t0), q, 1e-3)
    return ddt - dLdq


# --------------------------------------------------------------------------- tests


def test_helpers_base_motion_derivatives():
    """The analytic quaternion derivatives of the test's base motion match finite differences."""
    base = BaseMotion(np.random.default_rng(SEED + 1))
    for t in (0.0, 0.37, 1.9):
        r, dr, ddr = base.quat(t)
        assert abs(np.linalg.norm(r) - 1) < 1e-14
        assert abs(r @ dr) < 1e-13
        assert abs(r @ ddr + dr @ dr) < 1e-12
        np.testing.assert_allclose(d1(lambda s: base.quat(s)[0], t, 1e-3), dr, atol=1e-10)
        np.testing.assert_allclose(d1(lambda s: base.quat(s)[1], t, 1e-3), ddr, atol=1e-9)
        np.testing.assert_allclose(d1(lambda s: base.pos(s)[0], t, 1e-3), base.pos(t)[1], atol=1e-10)
        # quat_to_rot_dot is the time derivative of quat_to_rot, and R^T dR = [omega0]x
        R = ne.quat_to_rot(r)
        dR = ne.quat_to_rot_dot(r, dr)
        np.testing.assert_allclose(d1(lambda s: ne.quat_to_rot(base.quat(s)[0]), t, 1e-3), dR,
                                   atol=1e-10)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
        w0, _ = ne.base_kinematics(r, dr, ddr)
        np.testing.assert_allclose(R.T @ dR, ne.skew(w0), atol=1e-13)


def test_rotation_conventions():
    """quat_to_rot is a proper rotation mapping child to parent coordinates; elementary rotations."""
    a = 0.3
    c, s = np.cos(a / 2), np.sin(a / 2)
    np.testing.assert_allclose(ne.quat_to_rot([c, s, 0, 0]), ne.Rx(a), atol=1e-15)
    np.testing.assert_allclose(ne.quat_to_rot([c, 0, s, 0]), ne.Ry(a), atol=1e-15)
    np.testing.assert_allclose(ne.quat_to_rot([c, 0, 0, s]), ne.Rz(a), atol=1e-15)
    np.testing.assert_allclose(ne.Ry(np.pi / 2) @ [0, 0, 1], [1, 0, 0], atol=1e-15)
    rng = np.random.default_rng(SEED + 2)
    r1, r2 = random_unit_quat(rng), random_unit_quat(rng)
    np.testing.assert_allclose(ne.quat_to_rot(ne.quat_mul(r1, r2)),
                               ne.quat_to_rot(r1) @ ne.quat_to_rot(r2), atol=1e-14)


def test_load_params_from_toml():
    p = ne.load_reference_params()
    np.testing.assert_allclose(p["mass"], [1.513, 0.726, 0.183, 2.2])
    np.testing.assert_allclose(p["com"][3], [0.015, 0.004, 0.025])
    assert p["gravity"] == 9.81
    np.testing.assert_allclose(p["inertia"][0], np.diag([0.0147265, 0.0159653, 0.0270606]))
    np.testing.assert_allclose(p["viscous"], [0.004, 0.004, 0.003])
    np.testing.assert_allclose(p["coulomb"], [0.02, 0.02, 0.015])
    np.testing.assert_allclose(p["tanh_shape"], [100.0, 100.0, 100.0])
    q = ne.load_reference_params(gravity=0.0, mass=[1, 1, 1, 1])
    assert q["gravity"] == 0.0 and q["mass"].shape == (4,)


def test_hand_computed_gravity_case():
    """Only a point-like camera, COM d along x3, q = 0, level base: gravity pulls x toward -z, i.e.
    positively about y, so motor 1 holds with tau1 = -m g d; tau2 = tau3 = 0."""
    m, d, g = 2.0, 0.03, 9.81
    p = ne.make_params([0, 0, 0, m], [[0, 0, 0]] * 3 + [[d, 0, 0]], np.zeros((4, 3, 3)), gravity=g)
    z = np.zeros(3)
    tau = ne.inverse_dynamics_rne(p, z, z, z, [1, 0, 0, 0], np.zeros(4), np.zeros(4), z, z)
    np.testing.assert_allclose(tau, [-m * g * d, 0, 0], atol=1e-15)
    # and a pure joint-3 acceleration of a body with inertia about x only
    p = ne.make_params([0] * 4, np.zeros((4, 3)), [np.zeros((3, 3))] * 2 + [np.diag([0.5, 0, 0])] * 2,
                       gravity=g)
    tau = ne.inverse_dynamics_rne(p, z, z, [0, 0, 2.0], [1, 0, 0, 0], np.zeros(4), np.zeros(4), z, z)
    np.testing.assert_allclose(tau, [0, 0, 2.0], atol=1e-15)


@pytest.mark.parametrize("params", PARAM_VALUES, ids=PARAM_IDS)
def test_friction_term(params):
    rng = np.random.default_rng(SEED + 3)
    q, dq, ddq = random_state(rng)
    args = (q, dq, ddq, [1, 0, 0, 0], np.zeros(4), np.zeros(4), np.zeros(3), np.zeros(3))
    diff = ne.inverse_dynamics_rne(params, *args) - ne.inverse_dynamics_rne(params, *args, friction=False)
    expect = params["viscous"] * dq + params["coulomb"] * np.tanh(params["tanh_shape"] * dq)
    np.testing.assert_allclose(diff, expect, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("params", PARAM_VALUES, ids=PARAM_IDS)
def test_static_equals_potential_gradient(params):
    """dq = ddq = 0, static base at random attitude: tau = dV/dq (finite differences)."""
    rng = np.random.default_rng(SEED + 4)
    z3, z4 = np.zeros(3), np.zeros(4)
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, 3)
        r0 = random_unit_quat(rng)
        tau = ne.inverse_dynamics_rne(params, q, z3, z3, r0, z4, z4, z3, z3)
        dV = grad(lambda x: ne.total_energy(params, x, z3, r0), q, 1e-3)
        assert np.max(np.abs(tau - dV)) < 1e-9 * max(1.0, np.max(np.abs(dV)))
        assert np.linalg.norm(tau) > 1e-3  # non-trivial


@pytest.mark.parametrize("params", PARAM_VALUES, ids=PARAM_IDS)
@pytest.mark.parametrize("gravity", [0.0, 9.81])
def test_power_balance_fixed_base(params, gravity):
    """Fixed base, no friction: tau . dq = dE/dt along q(t) = q + dq t + ddq t^2/2."""
    p = dict(params, gravity=gravity)
    rng = np.random.default_rng(SEED + 5)
    z3, z4 = np.zeros(3), np.zeros(4)
    for _ in range(5):
        q, dq, ddq = random_state(rng)
        r0 = random_unit_quat(rng)
        tau = ne.inverse_dynamics_rne(p, q, dq, ddq, r0, z4, z4, z3, z3, friction=False)
        E = lambda t: ne.total_energy(p, q + dq * t + 0.5 * ddq * t * t, dq + ddq * t, r0)
        dEdt = d1(E, 0.0, 1e-3)
        power = tau @ dq
        scale = np.sum(np.abs(tau * dq))
        assert abs(power - dEdt) < 1e-8 * scale, (power, dEdt)


@pytest.mark.parametrize("params", PARAM_VALUES, ids=PARAM_IDS)
def test_euler_lagrange_moving_base(params):
    """Moving base (analytic r0(t), p(t)) with gravity: RNE = Euler-Lagrange torques of the
    numerically differentiated Lagrangian L(q, dq, t) = T - V."""
    rng = np.random.default_rng(SEED + 6)
    base = BaseMotion(rng)
    worst = 0.0
    for _ in range(4):
        q, dq, ddq = random_state(rng)
        t0 = rng.uniform(0.0, 3.0)
        r, dr, ddr = base.quat(t0)
        _, dp, ddp = base.pos(t0)
        tau = ne.inverse_dynamics_rne(params, q, dq, ddq, r, dr, ddr, dp, ddp, friction=False)
        tau_el = euler_lagrange_torque(params, base, q, dq, ddq, t0)
        worst = max(worst, rel_err(tau, tau_el))
    assert worst < 1e-8, worst


@pytest.mark.parametrize("params", PARAM_VALUES, ids=PARAM_IDS)
def test_mass_matrix_spd_and_kinetic_energy(params):
    """mass_matrix_rne is symmetric positive definite and 1/2 dq^T M dq = T (fixed base)."""
    rng = np.random.default_rng(SEED + 7)
    z3 = np.zeros(3)
    for _ in range(10):
        q = rng.uniform(-np.pi, np.pi, 3)
        M = ne.mass_matrix_rne(params, q)
        np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-14 * np.max(np.abs(M)))
        assert np.min(np.linalg.eigvalsh(0.5 * (M + M.T))) > 0.0
        dq = rng.normal(size=3)
        T, _ = ne.energies(params, q, dq)
        assert abs(0.5 * dq @ M @ dq - T) < 1e-13 * T
        # M does not depend on the base attitude once gravity/base motion are off
        zero_g = dict(params, gravity=0.0)
        tau = ne.inverse_dynamics_rne(zero_g, q, z3, dq, random_unit_quat(rng), np.zeros(4),
                                      np.zeros(4), z3, z3, friction=False)
        np.testing.assert_allclose(tau, M @ dq, rtol=1e-12, atol=1e-15)


# --------------------------------------------------------------------------- arbitrary axes, offsets


PAPER_SETS = [(n, p) for n, p in PARAMS if not n.startswith("gimbal")]
GIMBAL_SETS = [(n, p) for n, p in PARAMS if n.startswith("gimbal")]


def test_random_gimbal_properties():
    """random_gimbal: unit axes, consecutive axes >= 20 deg from parallel, offsets <= 0.10 m,
    physical inertias (positive, triangle inequality), seeded."""
    rng = np.random.default_rng(SEED + 8)
    cmax = np.cos(np.radians(20.0))
    for _ in range(20):
        p = ne.random_gimbal(rng)
        np.testing.assert_allclose(np.linalg.norm(p["axes"], axis=1), 1.0, rtol=0, atol=1e-15)
        assert all(abs(p["axes"][n] @ p["axes"][n + 1]) <= cmax for n in range(2))
        assert np.max(np.abs(p["origins"])) <= 0.10 and np.max(np.abs(p["origins"])) > 0.0
        for I in p["inertia"]:
            ev = np.linalg.eigvalsh(I)
            assert ev[0] > 0 and ev[0] + ev[1] >= ev[2]
        assert p["gravity"] == 9.81 and np.all(p["viscous"] > 0) and np.all(p["coulomb"] > 0)
    a, b = ne.random_gimbal(np.random.default_rng(7)), ne.random_gimbal(np.random.default_rng(7))
    assert all(np.array_equal(a[k], b[k]) for k in a)


def test_axis_rotation_conventions():
    """axis_rotation(e, a) = exp(a [e]x): proper, keeps e, equals the quaternion
    [cos a/2, sin a/2 e]; +-coordinate axes give the elementary rotations exactly."""
    rng = np.random.default_rng(SEED + 9)
    for _ in range(10):
        e = rng.normal(size=3)
        e /= np.linalg.norm(e)
        a = rng.uniform(-np.pi, np.pi)
        R = ne.axis_rotation(e, a)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
        assert abs(np.linalg.det(R) - 1.0) < 1e-14
        np.testing.assert_allclose(R @ e, e, atol=1e-15)
        np.testing.assert_allclose(R, ne.quat_to_rot(np.concatenate(([np.cos(a / 2)], np.sin(a / 2) * e))),
                                   atol=1e-15)
        # right-handed: a small turn moves a vector v perpendicular to e towards e x v
        v = np.cross(e, rng.normal(size=3))
        np.testing.assert_allclose((ne.axis_rotation(e, 1e-7) @ v - v) / 1e-7, np.cross(e, v), atol=1e-6)
    for name, Rf, sign in [("x", ne.Rx, 1), ("y", ne.Ry, 1), ("z", ne.Rz, 1),
                           ("-x", ne.Rx, -1), ("-y", ne.Ry, -1), ("-z", ne.Rz, -1)]:
        assert np.array_equal(ne.axis_rotation(ne.parse_axis(name), 0.7), Rf(sign * 0.7))
    assert np.array_equal(np.array(ne.joint_rotations([0.1, 0.2, 0.3])),
                          np.array([ne.Ry(0.1), ne.Rz(0.2), ne.Rx(0.3)]))


def _toml_with(tmp_path, table):
    path = tmp_path / "gimbal.toml"
    path.write_text(ne.DEFAULT_TOML.read_text() + "\n" + table)
    return path


def test_kinematics_table_from_toml(tmp_path):
    """[kinematics] absent = the paper's gimbal; names, "-x" and non-unit vectors; overrides."""
    paper = ne.load_reference_params()
    assert np.array_equal(paper["axes"], [[0, 1, 0], [0, 0, 1], [1, 0, 0]])
    assert np.array_equal(paper["origins"], np.zeros((3, 3)))
    explicit = ne.load_reference_params(_toml_with(tmp_path, '[kinematics]\naxes = ["y", "z", "x"]\n'
                                                   "origins = [[0,0,0], [0,0,0], [0,0,0]]\n"))
    assert paper.keys() == explicit.keys()
    assert all(np.array_equal(paper[k], explicit[k]) for k in paper)
    p = ne.load_reference_params(_toml_with(
        tmp_path, '[kinematics]\naxes = [[0, 2.0, 0], [1, 1, 0], "-x"]\n'
                  "origins = [[0.01, 0, 0], [0, -0.02, 0.03], [0, 0, 0.05]]\n"))
    assert np.array_equal(p["axes"][0], [0, 1, 0])
    np.testing.assert_allclose(p["axes"][1], [2 ** -0.5, 2 ** -0.5, 0], rtol=0, atol=3e-16)
    assert np.array_equal(p["axes"][2], [-1, 0, 0])
    assert np.array_equal(p["origins"], [[0.01, 0, 0], [0, -0.02, 0.03], [0, 0, 0.05]])
    assert np.array_equal(ne.joint_rotations([0.1, 0.2, 0.3], p)[2], ne.Rx(-0.3))
    only_axes = ne.load_reference_params(_toml_with(tmp_path, '[kinematics]\naxes = ["x", "y", "z"]\n'))
    assert np.array_equal(only_axes["origins"], np.zeros((3, 3)))
    o = ne.load_reference_params(axes=["z", "-y", [3, 0, 4]], origins=np.ones((3, 3)))
    np.testing.assert_allclose(o["axes"], [[0, 0, 1], [0, -1, 0], [0.6, 0, 0.8]], rtol=0, atol=1e-16)
    with pytest.raises(ValueError):
        ne.make_params(paper["mass"], paper["com"], paper["inertia"], axes=["y", "w", "x"])
    with pytest.raises(ValueError):
        ne.make_params(paper["mass"], paper["com"], paper["inertia"], axes=["y", [0, 0, 0], "x"])


def test_hand_computed_offset_case():
    """A point mass m at O_2 = O_1 + d x1 (axes y, z, x; O_1 = O_0): joint 1 sees the lever arm d.
    Level, static: tau1 = -m g d (as the camera case above). Fixed base, no gravity, q = dq = 0,
    ddq1 = a: tau1 = m d^2 a; the mass lies on the axes of joints 2 and 3 and is pushed along them
    or across through them, so tau2 = tau3 = 0. And a pure lever about joint 2: d along x1, mass
    at O_3 + l y3 (offset O_3 = O_2 + l y2), ddq2 = a: tau2 = m l^2 a."""
    m, d, g, a = 1.5, 0.07, 9.81, 3.0
    z, z4, q0 = np.zeros(3), np.zeros(4), [1, 0, 0, 0]
    p = ne.make_params([0, 0, 0, m], np.zeros((4, 3)), np.zeros((4, 3, 3)), gravity=g,
                       origins=[[0, 0, 0], [d, 0, 0], [0, 0, 0]])
    np.testing.assert_allclose(ne.inverse_dynamics_rne(p, z, z, z, q0, z4, z4, z, z), [-m * g * d, 0, 0],
                               rtol=1e-15, atol=1e-16)
    np.testing.assert_allclose(ne.inverse_dynamics_rne(dict(p, gravity=0.0), z, z, [a, 0, 0], q0, z4, z4,
                                                       z, z), [m * d * d * a, 0, 0], atol=1e-16)
    # joint 1 turning at constant rate: centripetal force points at the axis, no torque
    np.testing.assert_allclose(ne.inverse_dynamics_rne(dict(p, gravity=0.0), z, [2.0, 0, 0], z, q0,
                                                       z4, z4, z, z), z, atol=1e-16)
    lv = 0.04
    p2 = ne.make_params([0, 0, 0, m], [[0, 0, 0]] * 3 + [[0, lv, 0]], np.zeros((4, 3, 3)), gravity=0.0,
                        origins=[[0, 0, 0], [d, 0, 0], [0, 0, 0]])
    tau = ne.inverse_dynamics_rne(p2, z, z, [0, a, 0], q0, z4, z4, z, z)
    np.testing.assert_allclose(tau, [0, m * lv * lv * a, 0], atol=1e-16)
    M = ne.mass_matrix_rne(p2, z)
    # joint 1 (y through O_0): the mass at (d, lv, 0) is at distance d from the y axis
    np.testing.assert_allclose(M[0, 0], m * d * d, rtol=1e-14)
    # d_n is fixed in frame n-1: turning q2 (z) leaves O_2 = Ry(q1) [d, 0, 0] where it is, and
    # the mass at O_3 + lv y3 turns with q2 about z1 = x_I through O_2: y3 = Ry Rz y = +z_I
    q = [np.pi / 2, np.pi / 2, 0.0]
    np.testing.assert_allclose(ne.point_position(p2, q, q0, z, z, frame=2), [0, 0, -d], atol=1e-16)
    np.testing.assert_allclose(ne.point_position(p2, q, q0, z, [0, lv, 0], frame=3), [0, 0, lv - d],
                               atol=1e-16)


@pytest.mark.parametrize("params", [p for _, p in GIMBAL_SETS] + [PARAM_VALUES[0]],
                         ids=[n for n, _ in GIMBAL_SETS] + ["toml"])
def test_forward_dynamics_inverts_inverse_dynamics(params):
    rng = np.random.default_rng(SEED + 10)
    base = BaseMotion(rng)
    for _ in range(3):
        q, dq, tau = rng.uniform(-np.pi, np.pi, 3), rng.normal(0, 2, 3), rng.normal(0, 0.5, 3)
        r, dr, ddr = base.quat(0.4)
        _, dp, ddp = base.pos(0.4)
        ddq = ne.forward_dynamics(params, q, dq, tau, r, dr, ddr, ddp)
        np.testing.assert_allclose(ne.inverse_dynamics_rne(params, q, dq, ddq, r, dr, ddr, dp, ddp), tau,
                                   rtol=0, atol=1e-12)


def _rk4_energy_drift(params, x0, r0, dt, steps):
    """Unactuated, frictionless gimbal on a fixed base: RK4 of M ddq = -h; returns
    (max |E - E0| / max T, the largest joint excursion)."""
    R0 = ne.quat_to_rot(r0)
    z = np.zeros(3)

    def f(x):
        return np.concatenate((x[3:], ne.forward_dynamics(params, x[:3], x[3:], z, r0, friction=False)))

    x = np.array(x0, float)
    T0, V0 = ne.energies(params, x[:3], x[3:], R0)
    worst, Tmax, excursion = 0.0, T0, 0.0
    for _ in range(steps):
        k1 = f(x)
        k2 = f(x + 0.5 * dt * k1)
        k3 = f(x + 0.5 * dt * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        T, V = ne.energies(params, x[:3], x[3:], R0)
        worst, Tmax = max(worst, abs(T + V - T0 - V0)), max(Tmax, T)
        excursion = max(excursion, np.max(np.abs(x[:3] - x0[:3])))
    return worst / Tmax, excursion


@pytest.mark.parametrize("name,dt", [("toml", 2.5e-3), ("gimbal0", 2e-3)])
def test_energy_conservation_rk4(name, dt):
    """Free motion (tau = 0, no friction, fixed base at a random attitude, gravity on) conserves
    T + V: RK4 with the reference's forward dynamics over 1 s, drift < 1e-8 of the largest kinetic
    energy (RK4's own error, ~dt^4: 2e-9 and 7e-9 here). The motion is large (joints turn by more
    than a radian)."""
    params = dict(PARAMS)[name]
    rng = np.random.default_rng(SEED + 11)
    r0 = random_unit_quat(rng)
    x0 = np.concatenate((rng.uniform(-np.pi, np.pi, 3), rng.normal(0.0, 2.0, 3)))
    drift, excursion = _rk4_energy_drift(params, x0, r0, dt, int(round(1.0 / dt)))
    assert drift < 1e-8, drift
    assert excursion > 1.0, excursion


def d2(f, x, h):
    """5-point central second derivative."""
    return (-f(x + 2 * h) + 16 * f(x + h) - 30 * f(x) + 16 * f(x - h) - f(x - 2 * h)) / (12 * h * h)


def vee(S):
    """The vector of the skew-symmetric part of S."""
    A = 0.5 * (S - S.T)
    return np.array([A[2, 1], A[0, 2], A[1, 0]])


@pytest.mark.parametrize("params", PARAM_VALUES, ids=PARAM_IDS)
def test_imu_kinematics_finite_differences(params):
    """imu_kinematics = finite differences of poses along q(t) = q + dq t + ddq t^2/2 and the
    analytic base motion: omega_3 = vee(R_I3^T dR_I3/dt), f = R_I3^T (d^2x/dt^2 - g_I) with x the
    inertial position of the IMU point (from the frame chain, not from the recursion)."""
    rng = np.random.default_rng(SEED + 12)
    base = BaseMotion(rng)
    g_I = np.array([0.0, 0.0, -params["gravity"]])
    for _ in range(3):
        q, dq, ddq = random_state(rng)
        t0 = rng.uniform(0.0, 3.0)
        imu = rng.uniform(-0.1, 0.1, 3)
        qt = lambda s: q + dq * (s - t0) + 0.5 * ddq * (s - t0) ** 2

        def pose(s):
            R, _, o, _ = ne.frame_poses(params, qt(s), np.zeros(3), ne.quat_to_rot(base.quat(s)[0]),
                                        np.zeros((3, 3)), base.pos(s)[0])
            return R[3], o[3] + R[3] @ imu

        r, dr, ddr = base.quat(t0)
        p, dp, ddp = base.pos(t0)
        w3, f3 = ne.imu_kinematics(params, q, dq, ddq, r, dr, ddr, p, dp, ddp, imu)
        R3 = pose(t0)[0]
        w_fd = vee(R3.T @ d1(lambda s: pose(s)[0], t0, 1e-3))
        f_fd = R3.T @ (d2(lambda s: pose(s)[1], t0, 2e-3) - g_I)
        assert rel_err(w3, w_fd) < 1e-9, (w3, w_fd)
        assert rel_err(f3, f_fd) < 1e-8, (f3, f_fd)
        # the same point via point_position, and the IMU at the origin of a level, resting gimbal
        np.testing.assert_allclose(ne.point_position(params, q, r, p, imu), pose(t0)[1], atol=1e-15)
    z, z4 = np.zeros(3), np.zeros(4)
    w3, f3 = ne.imu_kinematics(params, q, z, z, [1, 0, 0, 0], z4, z4, z, z, z, z)
    np.testing.assert_allclose(w3, z, atol=0)
    np.testing.assert_allclose(ne.frame_poses(params, q, z)[0][3] @ f3, [0, 0, params["gravity"]],
                               atol=1e-14)


# --------------------------------------------------------------------------- the paper-only formulas


def _old_joint_rotations(q):
    return [ne.Ry(q[0]), ne.Rz(q[1]), ne.Rx(q[2])]


_OLD_AXES = (np.eye(3)[1], np.eye(3)[2], np.eye(3)[0])


def _old_rne_core(params, q, dq, ddq, w0, dw0, a0):
    """Private copy of the paper-only RNE (axes y, z, x, one common origin) before the kinematics
    became configurable."""
    q, dq, ddq = (np.asarray(x, dtype=float).reshape(3) for x in (q, dq, ddq))
    Rj = _old_joint_rotations(q)
    w, dw, a = [np.asarray(w0, float)], [np.asarray(dw0, float)], [np.asarray(a0, float)]
    for n in range(3):
        e, RT = _OLD_AXES[n], Rj[n].T
        w.append(RT @ w[n] + dq[n] * e)
        dw.append(RT @ dw[n] + ddq[n] * e + np.cross(RT @ w[n], dq[n] * e))
        a.append(RT @ a[n])
    f_body = [np.zeros(3) for _ in range(4)]
    n_body = [np.zeros(3) for _ in range(4)]
    for b in range(4):
        k = params["frame"][b]
        m, c, I = params["mass"][b], params["com"][b], params["inertia"][b]
        F = m * (a[k] + np.cross(dw[k], c) + np.cross(w[k], np.cross(w[k], c)))
        f_body[k] += F
        n_body[k] += I @ dw[k] + np.cross(w[k], I @ w[k]) + np.cross(c, F)
    tau = np.zeros(3)
    f_next, n_next = np.zeros(3), np.zeros(3)
    for k in (3, 2, 1):
        R_next = Rj[k] if k < 3 else np.eye(3)
        f_next, n_next = f_body[k] + R_next @ f_next, n_body[k] + R_next @ n_next
        tau[k - 1] = _OLD_AXES[k - 1] @ n_next
    return tau


def _old_inverse_dynamics(params, q, dq, ddq, r0, dr0, ddr0, ddp, friction):
    w0, dw0 = ne.base_kinematics(r0, dr0, ddr0)
    a0 = ne.quat_to_rot(r0).T @ (np.asarray(ddp, float) - np.array([0.0, 0.0, -params["gravity"]]))
    tau = _old_rne_core(params, q, dq, ddq, w0, dw0, a0)
    return tau + ne.friction_torque(params, dq) if friction else tau


def _old_energies(params, q, dq, R_I0, dR_I0, p, dp):
    Rj = _old_joint_rotations(q)
    R, dR = [R_I0], [dR_I0]
    for n in range(3):
        R.append(R[n] @ Rj[n])
        dR.append(dR[n] @ Rj[n] + R[n] @ (Rj[n] @ ne.skew(_OLD_AXES[n]) * dq[n]))
    T = V = 0.0
    for b in range(4):
        k = params["frame"][b]
        m, c, I = params["mass"][b], params["com"][b], params["inertia"][b]
        J = 0.5 * np.trace(I) * np.eye(3) - I
        v = dp + dR[k] @ c
        T += 0.5 * m * (v @ v) + 0.5 * np.trace(dR[k] @ J @ dR[k].T)
        V += m * params["gravity"] * (p + R[k] @ c)[2]
    return T, V


def _close(new, old, tol=1e-14):
    new, old = np.asarray(new, float), np.asarray(old, float)
    return np.max(np.abs(new - old)) <= tol * max(1.0, np.max(np.abs(old)))


@pytest.mark.parametrize("params", [p for _, p in PAPER_SETS], ids=[n for n, _ in PAPER_SETS])
def test_paper_gimbal_matches_paper_only_formulas(params):
    """With the default kinematics (axes y, z, x, zero origins) the general code gives what the
    paper-only formulas gave, to 1e-14: torques (moving base, friction on/off), mass matrix,
    energies, total energy."""
    assert np.array_equal(params["axes"], np.array(_OLD_AXES))
    assert np.array_equal(params["origins"], np.zeros((3, 3)))
    rng = np.random.default_rng(SEED + 13)
    base = BaseMotion(rng)
    for _ in range(10):
        q, dq, ddq = random_state(rng)
        t0 = rng.uniform(0.0, 3.0)
        r, dr, ddr = base.quat(t0)
        p, dp, ddp = base.pos(t0)
        for friction in (True, False):
            assert _close(ne.inverse_dynamics_rne(params, q, dq, ddq, r, dr, ddr, dp, ddp, friction),
                          _old_inverse_dynamics(params, q, dq, ddq, r, dr, ddr, ddp, friction))
        z = np.zeros(3)
        M_old = np.column_stack([_old_rne_core(params, q, z, e, z, z, z) for e in np.eye(3)])
        assert _close(ne.mass_matrix_rne(params, q), M_old)
        R, dR = ne.quat_to_rot(r), ne.quat_to_rot_dot(r, dr)
        assert _close(ne.energies(params, q, dq, R, dR, p, dp), _old_energies(params, q, dq, R, dR, p, dp))
        assert _close(ne.total_energy(params, q, dq, r),
                      sum(_old_energies(params, q, dq, R, np.zeros((3, 3)), z, z)))
    # a params dict without the kinematics entries (as built before them) is the paper's gimbal
    legacy = {k: v for k, v in params.items() if k not in ("axes", "origins")}
    assert np.array_equal(ne.mass_matrix_rne(legacy, q), ne.mass_matrix_rne(params, q))
