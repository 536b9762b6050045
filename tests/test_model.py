"""The Euler-Lagrange model against independent references (seeded)."""
import casadi as ca
import numpy as np
import pytest

from gimbalgen import GimbalModel, kinematics as kin, load_params
from gimbalgen.model import FUNCTIONS, N_CAMERA, N_FRICTION
from gimbalgen.params import Body, default_params_path
from gimbalgen.sim import simulate_free
from tests.conftest import base_motion, random_quat, ref_dict
from tests.reference import newton_euler as ne


def n(x):
    return kin.numeric(x)


def test_D_symmetric_positive_definite(model, rng):
    for _ in range(500):
        D = n(model.D(rng.uniform(-np.pi, np.pi, 3)))
        np.testing.assert_allclose(D, D.T, atol=1e-16)
        assert np.linalg.eigvalsh(D)[0] > 1e-4


def test_D_depends_on_q2_q3_only(model, rng):
    q, r0 = model.sym["q"], model.sym["r0"]
    D = model.expr["D"]
    assert not ca.depends_on(D, q[0])
    assert not ca.depends_on(D, r0)
    assert ca.depends_on(D, q[1]) and ca.depends_on(D, q[2])
    qa = rng.normal(size=3)
    qb = qa.copy()
    qb[0] += 1.234
    np.testing.assert_allclose(n(model.D(qa)), n(model.D(qb)), atol=1e-15)


def test_Ddot_minus_2C_skew(model, rng):
    for _ in range(50):
        q, dq = rng.normal(size=3), rng.normal(size=3) * 3
        h = 1e-6
        Ddot = (n(model.D(q + h * dq)) - n(model.D(q - h * dq))) / (2 * h)
        N = Ddot - 2 * n(model.C(q, dq))
        np.testing.assert_allclose(N + N.T, 0, atol=1e-9)


def test_Gamma_vb_equals_the_lagrange_remainder(model, rng):
    """Gamma v_b reproduces h1 + h2 exactly (Euler split of eq. 16's base-velocity terms)."""
    e = model.expr
    s = model.sym
    vb = ca.vertcat(s["omega0"], s["dp"])
    f = ca.Function("chk", [s["q"], s["dq"], s["r0"], s["omega0"], s["dp"], s["camera"]],
                    [e["Gamma"] @ vb - e["h1"] - e["h2"]])
    for _ in range(20):
        r = f(rng.normal(size=3), rng.normal(size=3), random_quat(rng), rng.normal(size=3),
              rng.normal(size=3), rng.uniform(0.5, 2, 10))
        assert np.abs(n(r)).max() < 1e-13


@pytest.mark.parametrize("toml", ["koenigseder2017", "handheld_prt", "underslung"])
def test_bias_term_equals_the_split_terms(toml, rng):
    """h, eq. (16) less D ddq by forward AD of the Lagrangian (what the simulation integrates),
    is the sum of the split terms the controller uses, C dq + E dv_b + Gamma v_b + g + tau_f,
    at random states with off-unit base quaternions and any camera and friction, on every
    shipped gimbal (the offset axes' too)."""
    model = GimbalModel(load_params(default_params_path().with_name(f"{toml}.toml")))
    e, s = model.expr, model.sym
    vb = ca.vertcat(s["omega0"], s["dp"])
    dvb = ca.vertcat(s["domega0"], s["ddp"])
    split = e["C"] @ s["dq"] + e["E"] @ dvb + e["Gamma"] @ vb + e["g"] + e["tau_f"]
    ins = [s[k] for k in ("q", "dq", "r0", "omega0", "domega0", "dp", "ddp", "camera",
                          "friction")]
    f = ca.Function("chk", ins, [e["h"], split])
    worst = 0.0
    for _ in range(50):
        args = [rng.normal(size=3), rng.normal(size=3) * 3, rng.normal(size=4),
                *(rng.normal(size=3) * 2 for _ in range(4)), rng.uniform(0.5, 2, N_CAMERA),
                rng.uniform(0.0, 2, N_FRICTION)]
        h, ref = (n(x) for x in f(*args))
        worst = max(worst, np.abs(h - ref).max() / max(1.0, np.abs(ref).max()))
    assert worst < 1e-13
    assert f.n_instructions() > 0 and ca.Function("h", ins, [e["h"]]).n_instructions() * 3 \
        < ca.Function("s", ins, [split]).n_instructions()


def test_functions_table_attributes_and_docstring(model):
    """Every declared Function is an attribute in both forms, with the declared inputs, and the
    class docstring lists it with those inputs."""
    doc = " ".join(GimbalModel.__doc__.split())
    for name, inputs in FUNCTIONS:
        f, rt = getattr(model, name), getattr(model, name + "_rt")
        assert f.name_in() == list(inputs) and f.name_out() == [name]
        assert rt.name_in() == [*inputs, "camera", "friction"] and rt.name_out() == [name]
        assert rt.size_in(len(inputs)) == (N_CAMERA, 1)
        assert rt.size_in(len(inputs) + 1) == (N_FRICTION, 1)
        assert f"``{name}({', '.join(inputs)})``" in doc, name
    assert len(model.functions) == 2 * len(FUNCTIONS)
    with pytest.raises(AttributeError):
        model.no_such_function


def _random_params(params, rng):
    def body(mass):
        L = rng.uniform(0.05, 0.3, 3)
        J = mass / 12 * np.diag([L[1] ** 2 + L[2] ** 2, L[0] ** 2 + L[2] ** 2,
                                 L[0] ** 2 + L[1] ** 2])
        Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        return Body(mass, rng.uniform(-0.05, 0.05, 3), Q @ J @ Q.T)
    return params.replace(p1=body(rng.uniform(0.5, 2)), p2=body(rng.uniform(0.3, 1)),
                          p3=body(rng.uniform(0.1, 0.5)), camera=body(rng.uniform(0.5, 3)))


@pytest.mark.parametrize("which", ["packaged", "random"])
def test_inverse_dynamics_equals_newton_euler(params, which, rng):
    p = params if which == "packaged" else _random_params(params, rng)
    m = GimbalModel(p)
    ref = ref_dict(p)
    worst = 0.0
    for _ in range(200):
        q = rng.uniform(-np.pi, np.pi, 3)
        dq, ddq = rng.normal(size=3) * 3, rng.normal(size=3) * 30
        base = base_motion(rng)
        tau = m.inverse_dynamics(q, dq, ddq, *base)
        tau_ref = ne.inverse_dynamics_rne(ref, q, dq, ddq, *base)
        worst = max(worst, np.abs(tau - tau_ref).max() / max(1.0, np.abs(tau_ref).max()))
    assert worst < 1e-10, worst


def test_mass_matrix_equals_newton_euler(model, params, rng):
    ref = ref_dict(params)
    for _ in range(50):
        q = rng.uniform(-np.pi, np.pi, 3)
        np.testing.assert_allclose(n(model.D(q)), ne.mass_matrix_rne(ref, q), atol=1e-14)


def test_forward_dynamics_inverts_inverse_dynamics(model, rng):
    for _ in range(50):
        q, dq, tau = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
        r0, dr0, ddr0, dp, ddp = base_motion(rng)
        w = n(kin.omega_from_quat_rate(r0, dr0))
        dw = n(kin.domega_from_quat_rate(r0, dr0, ddr0))
        ddq = n(model.forward_dynamics(q, dq, tau, r0, w, dw, dp, ddp))
        np.testing.assert_allclose(model.inverse_dynamics(q, dq, ddq, r0, dr0, ddr0, dp, ddp),
                                   tau, atol=1e-12)


def test_g_is_gradient_of_potential_and_Et_identity(model, params, rng):
    ref = ref_dict(params)
    for _ in range(20):
        q, r0 = rng.normal(size=3), random_quat(rng)
        z = np.zeros(3)
        tau_static = ne.inverse_dynamics_rne(ref, q, z, z, r0, np.zeros(4), np.zeros(4), z, z,
                                             friction=False)
        np.testing.assert_allclose(n(model.g(q, r0)), tau_static, atol=1e-13)
        # g = -E_t g_I and E_t R_I^0 depends on q alone (docs/controller.md)
        np.testing.assert_allclose(n(model.g(q, r0)),
                                   n(model.Et(q, r0)) @ [0, 0, params.gravity], atol=1e-13)
        EtR = n(model.Et(q, r0)) @ n(kin.quat_rotmat(r0))
        np.testing.assert_allclose(EtR, n(model.Et(q, [1, 0, 0, 0])), atol=1e-13)


def test_energy_conserved_unactuated_fixed_base(model, rng):
    """tau = 0, no friction, fixed base: 10 s of RK4 (0.2 ms) keep T + V to 1e-8 relative."""
    r0 = random_quat(rng)
    q0, dq0 = rng.uniform(-1, 1, 3), rng.uniform(-3, 3, 3)
    X = simulate_free(model, q0, dq0, r0, 10.0, 2e-4)
    z = np.zeros(3)
    E = np.array([float(model.energy(x[:3], x[3:], r0, z, z, z)) for x in X[::50]])
    T0 = 0.5 * dq0 @ n(model.D(q0)) @ dq0
    scale = max(abs(E[0]), T0)
    assert np.abs(E - E[0]).max() / scale < 1e-8
    # ... and it really moved: the joints travelled well over a radian
    assert np.abs(X[:, :3] - q0).max() > 1.0
    # with friction the energy must fall
    Xf = simulate_free(model, q0, dq0, r0, 2.0, 2e-4, friction=True)
    Ef = float(model.energy(Xf[-1, :3], Xf[-1, 3:], r0, z, z, z))
    assert Ef < E[0] - 1e-3 * T0
