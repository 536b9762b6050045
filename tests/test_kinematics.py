"""Kinematics of eqs. (3)-(10), (18), (23), (32), against numbers worked out independently."""
import casadi as ca
import numpy as np

from gimbalgen import kinematics as kin
from tests.conftest import random_quat


def n(x):
    return kin.numeric(x)


def test_nominal_attitude_eq7():
    r0 = n(kin.r_I0_euler(0.0, np.pi / 2, 0.0))
    np.testing.assert_allclose(r0, [np.cos(np.pi / 4), 0, np.sin(np.pi / 4), 0], atol=1e-15)
    np.testing.assert_allclose(n(kin.PAPER.fc(np.zeros(3), r0)), r0, atol=1e-15)


def test_rotmat_matches_elementary_rotations(rng):
    a = rng.uniform(-3, 3)
    c, s = np.cos(a), np.sin(a)
    np.testing.assert_allclose(n(kin.rot_x(a)), [[1, 0, 0], [0, c, -s], [0, s, c]], atol=1e-15)
    np.testing.assert_allclose(n(kin.rot_y(a)), [[c, 0, s], [0, 1, 0], [-s, 0, c]], atol=1e-15)
    np.testing.assert_allclose(n(kin.rot_z(a)), [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-15)
    ra, rb = random_quat(rng), random_quat(rng)
    np.testing.assert_allclose(n(kin.quat_rotmat(kin.quat_mul(ra, rb))),
                               n(kin.quat_rotmat(ra)) @ n(kin.quat_rotmat(rb)), atol=1e-14)


def test_abg_roundtrip(rng):
    for _ in range(200):
        abg = rng.uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi])
        r = n(kin.quat_abg(*abg))
        np.testing.assert_allclose(n(kin.abg_from_quat(r)), abg, atol=1e-12)
        np.testing.assert_allclose(n(kin.abg_from_quat(-r)), abg, atol=1e-12)


def test_quat_rate_eq10_matches_matrix_form(rng):
    r, w = random_quat(rng), rng.normal(size=3)
    wx, wy, wz = w
    Omega = np.array([[0, -wx, -wy, -wz], [wx, 0, wz, -wy], [wy, -wz, 0, wx], [wz, wy, -wx, 0]])
    np.testing.assert_allclose(n(kin.quat_rate(r, w)), 0.5 * Omega @ r, atol=1e-15)


def test_omega3_eq9_is_the_body_rate_of_fc(rng):
    """omega_3^{I3} of eq. (9) equals 2 vec(r3* dr3/dt), dr3/dt by central differences."""
    t = ca.SX.sym("t")
    q0, dq = rng.normal(size=3), rng.normal(size=3)
    r00, w0 = random_quat(rng), rng.normal(size=3)
    # base turning at a constant body rate: r0(t) = r00 (x) exp(w0 t / 2)
    ang = ca.norm_2(w0) * t
    ax = w0 / np.linalg.norm(w0)
    r0t = kin.quat_mul(r00, ca.vertcat(ca.cos(ang / 2), ca.sin(ang / 2) * ax))
    r3 = ca.Function("r3", [t], [kin.PAPER.fc(q0 + dq * t, r0t)])
    h = 1e-5
    dr3 = (n(r3(h)) - n(r3(-h))) / (2 * h)
    w_fd = n(kin.omega_from_quat_rate(n(r3(0)), dr3))
    np.testing.assert_allclose(n(kin.PAPER.omega3_I3(q0, dq, w0)), w_fd, atol=1e-8)


def test_domega_from_quat_rate(rng):
    t = ca.SX.sym("t")
    r = kin.r_I0_euler(0.3 * ca.sin(2 * t), 1.5 + 0.2 * ca.cos(3 * t), 0.4 * t ** 2)
    dr = ca.jacobian(r, t)
    ddr = ca.jacobian(dr, t)
    w = ca.Function("w", [t], [kin.omega_from_quat_rate(r, dr)])
    dw = ca.Function("dw", [t], [kin.domega_from_quat_rate(r, dr, ddr)])
    h, t0 = 1e-5, 0.7
    np.testing.assert_allclose(n(dw(t0)), (n(w(t0 + h)) - n(w(t0 - h))) / (2 * h), atol=1e-8)
