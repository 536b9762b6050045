"""Any gimbal from its parameter file: the model, controller, sensors and estimator of the shipped
gimbals and of random ones (random non-parallel axes, joint offsets up to 10 cm, random bodies)
against independent references (the Newton-Euler recursion of tests/reference, finite
differences, energy), seeded."""
import dataclasses

import casadi as ca
import numpy as np
import pytest

from gimbalgen import GimbalModel, abi, kinematics as kin, load_params
from gimbalgen.controller import controller_function, runtime_vector
from gimbalgen.mekf import MekfReference
from gimbalgen.model import SINGULAR_COS2
from gimbalgen.params import Body, Encoders, Friction, Kinematics, default_params_path
from gimbalgen.scenario import get_scenario
from gimbalgen.sensors import in_sensor_axes, split_truth, truth_expressions
from gimbalgen.sim import simulate_free
from tests.conftest import base_motion, quat_derivatives, random_quat, ref_dict
from tests.reference import newton_euler as ne

SHIPPED = sorted(p.stem for p in default_params_path().parent.glob("*.toml"))
SEED = 20261216


def n(x):
    return kin.numeric(x)


@pytest.fixture(scope="module", params=SHIPPED)
def gimbal(request):
    p = load_params(default_params_path().with_name(request.param + ".toml"))
    return p, GimbalModel(p)


def params_of_reference(ref, base):
    """Params of a random reference gimbal (ne.random_gimbal), the rest from ``base``."""
    bodies = [Body(float(m), np.asarray(c), np.asarray(J))
              for m, c, J in zip(ref["mass"], ref["com"], ref["inertia"])]
    return base.replace(p1=bodies[0], p2=bodies[1], p3=bodies[2], camera=bodies[3],
                        gravity=ref["gravity"],
                        friction=Friction(ref["viscous"], ref["coulomb"], ref["tanh_shape"]),
                        kinematics=Kinematics(np.asarray(ref["axes"]), np.asarray(ref["origins"])))


def random_gimbals(k):
    rng = np.random.default_rng(SEED)
    base = load_params()
    out = []
    for _ in range(k):
        ref = ne.random_gimbal(rng)
        out.append((ref, params_of_reference(ref, base)))
    return out


def J3w(model, q):
    return n(model.J3w(q))


# --- the model against Newton-Euler --------------------------------------------------------------

@pytest.mark.parametrize("k", range(6))
def test_inverse_dynamics_equals_newton_euler_random_gimbals(k):
    """Random axes (consecutive ones >= 20 deg apart), offsets up to 10 cm, random bodies:
    inverse_dynamics equals the recursion within 1e-10 on random states and base motion, and so
    does the mass matrix."""
    ref, p = random_gimbals(6)[k]
    m = GimbalModel(p)
    rng = np.random.default_rng(SEED + k)
    worst = 0.0
    for _ in range(100):
        q = rng.uniform(-np.pi, np.pi, 3)
        dq, ddq = rng.normal(size=3) * 3, rng.normal(size=3) * 30
        base = base_motion(rng)
        tau = m.inverse_dynamics(q, dq, ddq, *base)
        tau_ref = ne.inverse_dynamics_rne(ref, q, dq, ddq, *base)
        worst = max(worst, np.abs(tau - tau_ref).max() / max(1.0, np.abs(tau_ref).max()))
    assert worst < 1e-10, worst
    for _ in range(10):
        q = rng.uniform(-np.pi, np.pi, 3)
        np.testing.assert_allclose(n(m.D(q)), ne.mass_matrix_rne(ref, q), atol=1e-13)


def test_shipped_gimbals_equal_newton_euler(gimbal):
    p, m = gimbal
    ref = ref_dict(p)
    rng = np.random.default_rng(SEED)
    for _ in range(100):
        q = rng.uniform(-np.pi, np.pi, 3)
        dq, ddq = rng.normal(size=3) * 3, rng.normal(size=3) * 30
        base = base_motion(rng)
        tau_ref = ne.inverse_dynamics_rne(ref, q, dq, ddq, *base)
        np.testing.assert_allclose(m.inverse_dynamics(q, dq, ddq, *base), tau_ref, rtol=0,
                                   atol=1e-10 * max(1.0, np.abs(tau_ref).max()))
        z = np.zeros(3)
        r0 = base[0]
        g_ref = ne.inverse_dynamics_rne(ref, q, z, z, r0, np.zeros(4), np.zeros(4), z, z,
                                        friction=False)
        np.testing.assert_allclose(n(m.g(q, r0)), g_ref, atol=1e-13)
        # g = -E_t g_I and E_t R_I^0 depends on q alone (docs/controller.md)
        np.testing.assert_allclose(n(m.g(q, r0)), n(m.Et(q, r0)) @ [0, 0, p.gravity], atol=1e-13)
        np.testing.assert_allclose(n(m.Et(q, r0)) @ n(kin.quat_rotmat(r0)),
                                   n(m.Et(q, [1, 0, 0, 0])), atol=1e-13)


def test_energy_conserved_unactuated_fixed_base(gimbal):
    """tau = 0, no friction, fixed base: 5 s of RK4 (0.2 ms) keep T + V to 1e-8 relative, on the
    model's own energy and on the reference's."""
    p, m = gimbal
    rng = np.random.default_rng(SEED)
    r0 = random_quat(rng)
    q0, dq0 = rng.uniform(-1, 1, 3), rng.uniform(-3, 3, 3)
    X = simulate_free(m, q0, dq0, r0, 5.0, 2e-4)
    z = np.zeros(3)
    E = np.array([float(m.energy(x[:3], x[3:], r0, z, z, z)) for x in X[::100]])
    E_ref = np.array([ne.total_energy(ref_dict(p), x[:3], x[3:], r0) for x in X[::100]])
    scale = max(abs(E[0]), 0.5 * dq0 @ n(m.D(q0)) @ dq0)
    assert np.abs(E - E[0]).max() / scale < 1e-8
    assert np.abs(E_ref - E_ref[0]).max() / scale < 1e-8
    np.testing.assert_allclose(E, E_ref, atol=1e-12 * scale)
    assert np.abs(X[:, :3] - q0).max() > 0.5          # it moved


# --- kinematics -------------------------------------------------------------------------------------

def test_camera_rate_is_the_body_rate_of_fc(gimbal):
    """omega_3^{I3} (eq. 9 for this gimbal) equals 2 vec(r3* dr3/dt), by central differences."""
    p, m = gimbal
    rng = np.random.default_rng(SEED)
    t = ca.SX.sym("t")
    for _ in range(5):
        q0, dq = rng.normal(size=3), rng.normal(size=3)
        r00, w0 = random_quat(rng), rng.normal(size=3)
        ang = ca.norm_2(w0) * t
        r0t = kin.quat_mul(r00, ca.vertcat(ca.cos(ang / 2), ca.sin(ang / 2) * w0 / np.linalg.norm(w0)))
        r3 = ca.Function("r3", [t], [m.chain.fc(q0 + dq * t, r0t)])
        h = 1e-6
        dr3 = (n(r3(h)) - n(r3(-h))) / (2 * h)
        w_fd = n(kin.omega_from_quat_rate(n(r3(0)), dr3))
        np.testing.assert_allclose(n(m.chain.omega3_I3(q0, dq, w0)), w_fd, atol=1e-8)


def test_det_J3w_is_the_determinant_and_bounds_the_conditioning(gimbal):
    p, m = gimbal
    rng = np.random.default_rng(SEED)
    for _ in range(50):
        q = rng.uniform(-np.pi, np.pi, 3)
        J = J3w(m, q)
        d = float(m.det_J3w(q))
        assert abs(d - np.linalg.det(J)) < 1e-14
        s = np.linalg.svd(J, compute_uv=False)
        assert 2 / 3 * abs(d) - 1e-12 <= s[-1] <= abs(d) ** (1 / 3) + 1e-12
        if p.kinematics.origins.any() or not np.array_equal(p.kinematics.axes[0], [0, 1, 0]):
            continue
        assert abs(d - np.cos(q[1])) < 1e-14          # the paper's gimbal: cos q2


# --- the controller ----------------------------------------------------------------------------------

def ddq_hold_fd(m, q, dq, w0, dw0, h=1e-6):
    """The joint acceleration keeping omega_3^{I3} constant, from eq. (9) alone (numpy)."""
    def w3(t):
        return n(m.chain.omega3_I3(q + t * dq, dq, w0 + t * dw0))
    return -np.linalg.solve(J3w(m, q), (w3(h) - w3(-h)) / (2 * h))


@pytest.mark.parametrize("k", range(3))
def test_rotational_feedforward_with_offsets_is_the_inverse_dynamics(k):
    """tau_rot (Newton-Euler over the links, origins accelerating) equals the reference's
    inverse dynamics at the camera-holding ddq, base origin unaccelerated, without gravity and
    friction, on random gimbals with offsets."""
    ref, p = random_gimbals(3)[k]
    m = GimbalModel(p)
    ref0 = dict(ref, gravity=0.0)
    rng = np.random.default_rng(SEED + 10 + k)
    for _ in range(50):
        q = rng.uniform(-1.0, 1.0, 3)
        if abs(float(m.det_J3w(q))) < 0.3:
            continue
        dq, w0, dw0 = rng.normal(size=3) * 2, rng.normal(size=3) * 2, rng.normal(size=3) * 15
        ddq = ddq_hold_fd(m, q, dq, w0, dw0)
        np.testing.assert_allclose(n(m.ddq_hold(q, dq, w0, dw0)), ddq,
                                   atol=1e-6 * max(1, np.abs(ddq).max()))
        r0 = random_quat(rng)
        dr0, ddr0 = quat_derivatives(r0, w0, dw0)
        z = np.zeros(3)
        want = ne.inverse_dynamics_rne(ref0, q, dq, ddq, r0, dr0, ddr0, z, z, friction=False)
        got = n(m.tau_rot(q, dq, w0, dw0))
        np.testing.assert_allclose(got, want, atol=1e-6 * max(1e-3, np.abs(want).max()))


def test_full_feedforward_holds_the_camera_rate(gimbal):
    """A handle rotating, accelerating and translating arbitrarily, the camera on its set-point:
    the plant driven by tau_ff alone gives the camera no angular acceleration."""
    p, m = gimbal
    ctrl = controller_function(m)
    rt = runtime_vector(p, rotational_ff=1.0)
    g_I = np.array([0, 0, -p.gravity])
    rng = np.random.default_rng(SEED)
    worst = 0.0
    for _ in range(50):
        q = rng.uniform(-1.0, 1.0, 3)
        if abs(float(m.det_J3w(q))) < 0.3:
            continue
        dq, w0, dw0 = rng.normal(size=3) * 2, rng.normal(size=3) * 2, rng.normal(size=3) * 15
        r0, ddp, dp = random_quat(rng), rng.normal(size=3) * 5, rng.normal(size=3)
        acc0 = n(kin.quat_rotmat(r0)).T @ (ddp - g_I)
        w3 = n(m.chain.omega3_I3(q, dq, w0))
        tau_ff = n(ctrl(q, dq, r0, acc0, w3, n(m.fc(q, r0)), np.zeros(3), w0, dw0, rt)[1])
        ddq = n(m.forward_dynamics(q, dq, tau_ff, r0, w0, dw0, dp, ddp))
        dw3 = J3w(m, q) @ (ddq - ddq_hold_fd(m, q, dq, w0, dw0))
        worst = max(worst, np.abs(dw3).max())
    assert worst < 1e-5, worst


def test_lock_angles_zero_the_determinant(gimbal):
    p, m = gimbal
    locks = m.chain.lock_q2()
    assert abs(locks[1] - locks[0] - np.pi) < 1e-12
    for a in locks:
        assert abs(float(m.det_J3w([0.3, a, -0.2]))) < 1e-14
    grid = np.linspace(-np.pi, np.pi, 3601)
    d = np.array([float(m.det_J3w([0, a, 0])) for a in grid])
    assert np.count_nonzero(np.diff(np.sign(d))) == 2          # no other lock
    if not p.kinematics.origins.any() and np.array_equal(p.kinematics.axes[0], [0, 1, 0]):
        np.testing.assert_allclose(locks, [-np.pi / 2, np.pi / 2], atol=1e-15)


def test_torque_bounded_and_continuous_through_gimbal_lock(gimbal):
    """Sweeping q2 through the gimbal's own singular configuration (det J3w = 0) with everything
    else fixed: the torque stays finite, within tau_max, changes in steps that halve with the
    sweep's (continuous: no jump), and SINGULAR is raised exactly where |det J3w| < cos 80 deg."""
    p, m = gimbal
    ctrl = controller_function(m)
    rt = runtime_vector(p)
    q2s = m.chain.lock_q2()[1]
    rng = np.random.default_rng(SEED)
    r0 = n(kin.r_I0_euler(*p.scenario.handle_attitude))
    dq, w0, dw0 = rng.normal(size=3) * 0.2, rng.normal(size=3) * 0.2, rng.normal(size=3)
    acc0 = n(kin.quat_rotmat(r0)).T @ [0, 0, p.gravity]
    q1, q3 = p.scenario.joints[0], p.scenario.joints[2]
    r3d = n(kin.quat_mul(n(m.fc([q1, q2s, q3], r0)), kin.quat_abg(0.01, -0.01, 0.02)))
    steps = []
    for n_sweep in (1201, 2401):
        taus, flags = [], []
        for a in np.linspace(q2s - 0.3, q2s + 0.3, n_sweep):
            q = np.array([q1, a, q3])
            w3 = n(m.chain.omega3_I3(q, dq, w0))
            out = ctrl(q, dq, r0, acc0, w3, r3d, np.zeros(3), w0, dw0, rt)
            taus.append(n(out[0]))
            flags.append((float(out[3]) != 0, float(m.det_J3w(q)) ** 2 < SINGULAR_COS2))
        taus = np.array(taus)
        assert np.all(np.isfinite(taus)) and np.all(np.abs(taus) <= p.tau_max + 1e-12)
        steps.append(np.abs(np.diff(taus, axis=0)).max(axis=0))
    # a jump would stay as the sweep's step halves; a steep but continuous torque halves too
    assert np.all(steps[1] <= 0.55 * steps[0] + 1e-9 * p.tau_max), steps
    assert np.all(steps[0] < 0.05 * p.tau_max), steps
    assert all(a == b for a, b in flags)
    assert any(a for a, _ in flags) and not all(a for a, _ in flags)


# --- the simulated sensors and the estimator's calibration ----------------------------------------

def test_simulated_sensors_equal_the_reference_kinematics(gimbal):
    """The truth behind the simulated IMU3 (rate and specific force at its offset position, the
    joints' offsets included) equals the reference's outward recursion."""
    p, m = gimbal
    sc = get_scenario("paper", p.scenario)
    x, t, tau = ca.SX.sym("x", 10), ca.SX.sym("t"), ca.SX.sym("tau", 3)
    f = ca.Function("truth", [x, t, tau], [truth_expressions(m, sc, x, t, tau)])
    ref = ref_dict(p)
    rng = np.random.default_rng(SEED)
    for tk in (0.3, 2.7, 4.1):
        q, dq, tau_k = rng.uniform(-0.5, 0.5, 3), rng.normal(size=3), rng.normal(size=3)
        tr = split_truth(n(f(np.r_[q, dq, 1, 0, 0, 0], tk, tau_k)))
        r0, w0, dw0, pos, dp, ddp = (n(v) for v in sc.base(tk))
        ddq = n(m.forward_dynamics(q, dq, tau_k, r0, w0, dw0, dp, ddp))
        dr0, ddr0 = quat_derivatives(r0, w0, dw0)
        w3, f3 = ne.imu_kinematics(ref, q, dq, ddq, r0, dr0, ddr0, pos, dp, ddp,
                                   p.sensors.imu3_position)
        np.testing.assert_allclose(tr["omega3"], w3, atol=1e-12)
        np.testing.assert_allclose(tr["f3"], f3, atol=1e-10)


def test_mekf_calibration_undoes_the_mounting_and_the_encoders():
    """The same motion seen through rotated IMUs and offset, reversed encoders (whose readings
    wrap at +-pi) gives the estimator the same outputs as frame-aligned sensors: the
    calibration is exact, up to rounding."""
    p = load_params(default_params_path().with_name("handheld_prt.toml"))
    aligned = p.replace(sensors=dataclasses.replace(p.sensors, imu0_rotation=np.eye(3),
                                                    imu3_rotation=np.eye(3)),
                        encoders=Encoders(np.zeros(3), np.ones(3)))
    assert np.any(p.encoders.direction < 0) and np.any(p.sensors.imu3_rotation != np.eye(3))
    rng = np.random.default_rng(SEED)
    flags = np.ones(len(abi.ALL_SENSORS))
    cases = {name: (pp, MekfReference(GimbalModel(pp))) for name, pp in (("cal", p),
                                                                         ("aligned", aligned))}
    states, q = {}, np.array([0.2, -0.1, 3.0])
    for k in range(300):
        q = q + np.array([0.001, -0.002, 0.004])       # q3 crosses pi: the readings wrap
        truth = dict(omega0=rng.normal(size=3) * 0.1,
                     f0=np.array([0, 0, 9.81]) + rng.normal(size=3) * 0.1,
                     omega3=rng.normal(size=3) * 0.1, f3=rng.normal(size=3), q=q,
                     r0=np.array([1.0, 0, 0, 0]), r3=np.array([1.0, 0, 0, 0]))
        outs = {}
        for name, (pp, ref) in cases.items():
            raw = in_sensor_axes(pp, truth)
            z = abi.SENSORS.pack(dict(omega0=raw["omega0"], acc0=raw["f0"], omega3=raw["omega3"],
                                      acc3=raw["f3"], q=raw["q"]))
            if k == 0:
                states[name] = ref.init(z, flags)
            states[name], outs[name] = ref.step(states[name], z, flags)
        a, b = (abi.MEKF_OUTPUT.split(outs[x]) for x in ("cal", "aligned"))
        for f in abi.MEKF_OUTPUT.real_fields():
            if f.name == "q":                         # the same angles modulo 2 pi
                d = np.remainder(a["q"] - b["q"] + np.pi, 2 * np.pi) - np.pi
                np.testing.assert_allclose(d, 0, atol=1e-9)
            elif f.name == "r3":                      # and so the same attitude, r or -r
                s = np.sign(a["r3"] @ b["r3"])
                np.testing.assert_allclose(s * a["r3"], b["r3"], atol=1e-9)
            else:
                np.testing.assert_allclose(a[f.name], b[f.name], atol=1e-9, err_msg=f.name)
