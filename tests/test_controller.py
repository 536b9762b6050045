"""The reference controller of eqs. (19)-(29)."""
import numpy as np
import pytest

from gimbalgen import kinematics as kin
from gimbalgen.controller import PUBLISHED_SLEW, controller_function, runtime_vector
from tests.conftest import random_quat


def n(x):
    return kin.numeric(x)


@pytest.fixture(scope="module")
def ctrl(model):
    return controller_function(model)


@pytest.fixture(scope="module")
def rt(params):
    return runtime_vector(params)


@pytest.fixture(scope="module")
def rt_paper(params):
    """The published law: no handle-rotation feedforward, no slew limit."""
    return runtime_vector(params, rotational_ff=0.0, slew_rate=PUBLISHED_SLEW)


def test_stationary_base_feedforward_is_gravity_plus_friction(ctrl, rt, rt_paper, model, params,
                                                              rng):
    """A base at rest in any attitude: the accelerometer reads R^T [0, 0, g] and tau_ff = g + tau_f
    (eq. 21); with the rotational feedforward, plus the velocity-product torques of the joints'
    own motion (tau_rot at omega_0 = domega_0 = 0)."""
    z = np.zeros(3)
    for _ in range(200):
        q, dq, r0 = rng.uniform(-1.4, 1.4, 3), rng.normal(size=3), random_quat(rng)
        acc0 = n(kin.quat_rotmat(r0)).T @ [0, 0, params.gravity]
        r3 = n(model.fc(q, r0))
        w3, w3d = rng.normal(size=3), rng.normal(size=3)
        expect = n(model.g(q, r0)) + n(model.tau_f(dq))
        tau_ff = ctrl(q, dq, r0, acc0, w3, r3, w3d, z, z, rt_paper)[1]
        np.testing.assert_allclose(n(tau_ff), expect, rtol=0, atol=1e-14)
        tau_ff = ctrl(q, dq, r0, acc0, w3, r3, w3d, z, z, rt)[1]
        np.testing.assert_allclose(n(tau_ff), expect + n(model.tau_rot(q, dq, z, z)), rtol=0,
                                   atol=1e-14)


def _ddq_hold_fd(q, dq, w0, dw0, h=1e-6):
    """The joint acceleration that keeps omega_3^{I3} constant, from eq. (9) alone: the rate of
    omega_3 at ddq = 0 by central differences, cancelled through J3w (numpy)."""
    def w3(t):
        return n(kin.PAPER.omega3_I3(q + t * dq, dq, w0 + t * dw0))
    J = np.column_stack([n(kin.PAPER.omega3_I3(q, e, np.zeros(3))) for e in np.eye(3)])
    return -np.linalg.solve(J, (w3(h) - w3(-h)) / (2 * h))


def test_rotational_feedforward_is_the_lagrangian_inverse_dynamics(model, rng):
    """tau_rot (a Newton-Euler recursion) equals the Euler-Lagrange terms of eq. (16),
    D ddq + C dq + E_r domega_0 + Gamma [omega_0; 0], at the camera-holding ddq taken from the
    kinematics by finite differences."""
    for _ in range(200):
        q = rng.uniform(-1.2, 1.2, 3)
        dq, w0, dw0 = rng.normal(size=3) * 2, rng.normal(size=3) * 2, rng.normal(size=3) * 15
        ddq = _ddq_hold_fd(q, dq, w0, dw0)
        np.testing.assert_allclose(n(model.ddq_hold(q, dq, w0, dw0)), ddq,
                                   atol=1e-6 * max(1, np.abs(ddq).max()))
        lag = (n(model.D(q)) @ ddq + n(model.C(q, dq)) @ dq + n(model.Er(q)) @ dw0
               + n(model.Gamma(q, dq, random_quat(rng), w0, np.zeros(3))) @ np.r_[w0, 0, 0, 0])
        got = n(model.tau_rot(q, dq, w0, dw0))
        np.testing.assert_allclose(got, lag, atol=1e-6 * max(1e-3, np.abs(lag).max()))


def test_full_feedforward_holds_the_camera_rate(ctrl, rt, model, params, rng):
    """The physical statement: a handle rotating and accelerating arbitrarily, the camera on its
    set-point, the plant (eq. 16, forward dynamics) driven by tau_ff alone gives the camera no
    angular acceleration -- with the paper's tau_ff it does."""
    g_I = np.array([0, 0, -params.gravity])
    worst = {}
    for w_rot in (1.0, 0.0):
        rt_w = runtime_vector(params, rotational_ff=w_rot)
        dw3 = []
        for _ in range(100):
            q = rng.uniform(-1.0, 1.0, 3)
            dq, w0, dw0 = rng.normal(size=3) * 2, rng.normal(size=3) * 2, rng.normal(size=3) * 15
            r0, ddp, dp = random_quat(rng), rng.normal(size=3) * 5, rng.normal(size=3)
            acc0 = n(kin.quat_rotmat(r0)).T @ (ddp - g_I)
            w3 = n(kin.PAPER.omega3_I3(q, dq, w0))
            r3 = n(model.fc(q, r0))
            tau_ff = n(ctrl(q, dq, r0, acc0, w3, r3, np.zeros(3), w0, dw0, rt_w)[1])
            ddq = n(model.forward_dynamics(q, dq, tau_ff, r0, w0, dw0, dp, ddp))
            J = np.column_stack([n(kin.PAPER.omega3_I3(q, e, np.zeros(3))) for e in np.eye(3)])
            # d/dt omega_3 = (rate at ddq = 0) + J3w ddq
            dw3.append(-J @ _ddq_hold_fd(q, dq, w0, dw0) + J @ ddq)
        worst[w_rot] = np.abs(dw3).max()
    assert worst[1.0] < 1e-5, worst
    assert worst[0.0] > 1.0, worst


def _inputs(model, params, rng):
    q = rng.uniform(-1.2, 1.2, 3)
    dq, r0 = rng.normal(size=3), random_quat(rng)
    acc0 = rng.normal(size=3) * 3 + [0, 0, 9.81]
    w3, w3d = rng.normal(size=3), rng.normal(size=3)
    r3 = n(model.fc(q, r0))
    r3d = n(kin.quat_mul(r3, kin.quat_abg(*(rng.normal(size=3) * 0.02))))
    w0, dw0 = rng.normal(size=3) * 2, rng.normal(size=3) * 15     # [rad/s], [rad/s^2]
    return q, dq, r0, acc0, w3, r3d, w3d, w0, dw0


def test_quaternion_sign_of_setpoint_does_not_matter(ctrl, rt, model, params, rng):
    for _ in range(200):
        q, dq, r0, acc0, w3, r3d, w3d, w0, dw0 = _inputs(model, params, rng)
        a = ctrl(q, dq, r0, acc0, w3, r3d, w3d, w0, dw0, rt)
        b = ctrl(q, dq, r0, acc0, w3, -r3d, w3d, w0, dw0, rt)
        c = ctrl(q, dq, -r0, acc0, w3, r3d, w3d, w0, dw0, rt)   # the base estimate flips sign too
        for x, y, z in zip(a, b, c):
            np.testing.assert_allclose(n(x), n(y), atol=1e-13)
            np.testing.assert_allclose(n(x), n(z), atol=1e-13)


def test_torque_continuous_along_a_setpoint_that_flips(ctrl, rt, model, params, rng):
    """A set-point path whose representative jumps from r to -r halfway gives a continuous torque."""
    q, dq, r0, acc0, w3, _, w3d, w0, dw0 = _inputs(model, params, rng)
    r3 = n(model.fc(q, r0))
    path = np.linspace(-0.05, 0.05, 401)
    taus = []
    for i, s in enumerate(path):
        r3d = n(kin.quat_mul(r3, kin.quat_abg(s, 0.5 * s, -s)))
        if i > 200:
            r3d = -r3d
        taus.append(n(ctrl(q, dq, r0, acc0, w3, r3d, w3d, w0, dw0, rt)[0]))
    steps = np.abs(np.diff(np.array(taus), axis=0)).max()
    assert steps < 2e-2 * np.abs(taus).max()


def test_error_maps_are_pseudo_inverses(model, rng):
    for _ in range(100):
        q, r0 = rng.uniform(-1.3, 1.3, 3), random_quat(rng)
        A, Jr = n(model.A(q, r0)), n(model.Jr(q, r0))
        np.testing.assert_allclose(A @ Jr, np.eye(3), atol=1e-12)
        # eq. (25): e_r = J_r e_q to first order
        dq = rng.normal(size=3) * 1e-6
        e_r = n(model.fc(q + dq, r0)) - n(model.fc(q, r0))
        np.testing.assert_allclose(A @ e_r, dq, atol=1e-11)


def test_pseudo_inverse_bounded_and_continuous_at_singularity(model, rng):
    r0 = random_quat(rng)
    q2 = np.linspace(np.pi / 2 - 0.3, np.pi / 2 + 0.3, 601)
    norms = [np.abs(n(model.A([0.2, a, -0.4], r0))).max() for a in q2]
    assert max(norms) < 20
    assert np.abs(np.diff(norms)).max() < 0.5


def test_feedback_drives_attitude_error_down(ctrl, rt, model, params, rng):
    """tau_fb of eq. (22) pushes along -e_q: for a pure attitude error with zero rates the
    feedback torque is -D Lambda0 e_q."""
    q, dq, r0, acc0, _, _, _, w0, dw0 = _inputs(model, params, rng)
    e_q = np.array([0.01, -0.02, 0.015])
    r3d = n(model.fc(q - e_q, r0))
    w3 = n(kin.PAPER.omega3_I3(q, np.zeros(3), np.zeros(3)))
    tau_fb = ctrl(q, np.zeros(3), r0, acc0, w3, r3d, np.zeros(3), w0, dw0, rt)[2]
    expect = -n(model.D(q)) @ (params.gains.Lambda0 * e_q)
    np.testing.assert_allclose(n(tau_fb), expect, rtol=2e-2)


def test_saturation(ctrl, rt, model, params, rng):
    q, dq, r0, acc0, w3, r3d, w3d, w0, dw0 = _inputs(model, params, rng)
    big = n(kin.quat_mul(n(model.fc(q, r0)), kin.quat_abg(0.5, 0.3, 0.4)))
    tau, tau_ff, tau_fb = (n(x) for x in ctrl(q, dq, r0, acc0, w3, big, w3d, w0, dw0, rt)[:3])
    assert np.all(np.abs(tau) <= params.tau_max + 1e-15)
    assert np.any(np.abs(tau_ff + tau_fb) > params.tau_max)


def test_A_is_eq29_literally(model, rng):
    """The closed form of A equals (J_r^T J_r)^-1 J_r^T computed numerically from J_r."""
    for _ in range(200):
        q, r0 = rng.uniform(-1.3, 1.3, 3), random_quat(rng)
        Jr = n(model.Jr(q, r0))
        np.testing.assert_allclose(n(model.A(q, r0)), np.linalg.solve(Jr.T @ Jr, Jr.T),
                                   atol=1e-12)


def test_control_law_equals_the_literal_equations(ctrl, rt, rt_paper, model, params, rng):
    """The graph's restatement equals eqs. (21), (22), (25), (29), (10) evaluated literally with
    numpy from the model's E_t, g, tau_f, f_c, J_r and D (unit quaternions)."""
    g_I = np.array([0, 0, -params.gravity])
    lam0, lam1 = params.gains.Lambda0, params.gains.Lambda1
    for _ in range(200):
        q, dq, r0, acc0, w3, r3d, w3d, w0, dw0 = _inputs(model, params, rng)
        R = n(kin.quat_rotmat(r0))
        tau_ff = n(model.Et(q, r0)) @ (R @ acc0 + g_I) + n(model.g(q, r0)) + n(model.tau_f(dq))

        r3 = n(model.fc(q, r0))
        r3d_s = r3d if r3 @ r3d >= 0 else -r3d
        Jr = n(model.Jr(q, r0))
        A = np.linalg.solve(Jr.T @ Jr, Jr.T)
        e_q = A @ (r3 - r3d_s)
        de_q = A @ (n(kin.quat_rate(r3, w3)) - n(kin.quat_rate(r3d_s, w3d)))
        tau_fb = n(model.D(q)) @ (-lam1 * de_q - lam0 * e_q)
        out = ctrl(q, dq, r0, acc0, w3, r3d, w3d, w0, dw0, rt_paper)
        np.testing.assert_allclose(n(out[1]), tau_ff, atol=1e-12)
        # the rotational feedforward adds tau_rot (checked against the Lagrangian terms above)
        full = ctrl(q, dq, r0, acc0, w3, r3d, w3d, w0, dw0, rt)
        w_rot = params.controller.rotational_feedforward
        np.testing.assert_allclose(n(full[1]) - n(out[1]),
                                   w_rot * n(model.tau_rot(q, dq, w0, dw0)), atol=1e-13)
        np.testing.assert_allclose(n(out[2]), tau_fb, atol=1e-10 * max(1, np.abs(tau_fb).max()))
        # the slew limit: e_q clipped per joint to slew_rate Lambda1 / Lambda0 (docs/controller.md)
        e_max = params.controller.slew_rate * lam1 / lam0
        tau_fb_slew = n(model.D(q)) @ (-lam1 * de_q - lam0 * np.clip(e_q, -e_max, e_max))
        np.testing.assert_allclose(n(full[2]), tau_fb_slew,
                                   atol=1e-10 * max(1, np.abs(tau_fb_slew).max()))


def test_slew_limit_leaves_small_errors_alone_and_bounds_large_ones(ctrl, rt, rt_paper, model,
                                                                    params, rng):
    """Below the clip the law is eq. (22) itself; a camera 90 deg off its set-point gets a
    feedback no larger than the damping of the slew rate balances (the joint-space error at the
    clip), while the published law's grows with the error."""
    lam0, lam1 = params.gains.Lambda0, params.gains.Lambda1
    e_max = params.controller.slew_rate * lam1 / lam0
    q, dq, r0, acc0, w3, _, w3d, w0, dw0 = _inputs(model, params, rng)
    r3 = n(model.fc(q, r0))
    small = n(kin.quat_mul(r3, kin.quat_abg(*(0.2 * e_max))))
    np.testing.assert_allclose(n(ctrl(q, dq, r0, acc0, w3, small, w3d, w0, dw0, rt)[2]),
                               n(ctrl(q, dq, r0, acc0, w3, small, w3d, w0, dw0, rt_paper)[2]),
                               atol=1e-9)
    far = n(kin.quat_mul(r3, kin.quat_abg(np.pi / 2, 0.0, 0.0)))
    w3_zero = np.zeros(3)
    D = n(model.D(q))
    fb = np.linalg.solve(D, n(ctrl(q, dq, r0, acc0, w3_zero, far, np.zeros(3), w0, dw0, rt)[2]))
    fb_paper = np.linalg.solve(D, n(ctrl(q, dq, r0, acc0, w3_zero, far, np.zeros(3), w0, dw0,
                                         rt_paper)[2]))
    # de_q = 0 at rest on a still set-point: the feedback is -Lambda0 e_q, clipped
    assert np.all(np.abs(fb) <= lam0 * e_max * (1 + 1e-9)), (fb, lam0 * e_max)
    assert np.abs(fb_paper).max() > 10 * np.abs(fb).max()


def test_torque_bounded_and_continuous_through_the_singularity(ctrl, rt, model, params, rng):
    """Sweeping q2 across pi/2 (gimbal lock) with everything else fixed: tau_fb stays bounded and
    changes in steps that shrink with the sweep step (no jump, no blow-up)."""
    q0, dq, r0, acc0, w3, _, w3d, w0, dw0 = _inputs(model, params, rng)
    r3d_fixed = None
    taus = []
    for a in np.linspace(np.pi / 2 - 0.2, np.pi / 2 + 0.2, 801):
        q = np.array([q0[0], a, q0[2]])
        if r3d_fixed is None:
            r3d_fixed = n(kin.quat_mul(n(model.fc(q, r0)), kin.quat_abg(0.01, -0.01, 0.02)))
        taus.append(n(ctrl(q, dq, r0, acc0, w3, r3d_fixed, w3d, w0, dw0, rt)[2]))
    taus = np.array(taus)
    assert np.all(np.isfinite(taus)) and np.abs(taus).max() < 1e3
    assert np.abs(np.diff(taus, axis=0)).max() < 0.05 * np.abs(taus).max()
