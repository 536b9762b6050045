"""Kinematics of the platform, exactly as the paper defines it (eqs. 3-10, 18, 23, 32).

Quaternions are ``[w, x, y, z]`` with the Hamilton product; ``R(r)`` maps child coordinates to
parent coordinates, ``v_parent = R(r) v_child``. Every function is written once with CasADi
operations and so serves both symbols (SX/MX, for derivation and code generation) and numbers
(plain floats or numpy arrays go in, CasADi ``DM`` comes out; ``numeric()`` gives numpy).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["quat_mul", "quat_conj", "quat_vec", "quat_rotmat", "quat_axis", "r01", "r12", "r23",
           "r03", "r_I0_euler", "fc", "omega3_I3", "quat_rate", "omega_from_quat_rate",
           "domega_from_quat_rate", "quat_abg", "abg_from_quat", "skew", "rot_x", "rot_y", "rot_z",
           "numeric"]


def _v(x):
    return x if isinstance(x, (ca.SX, ca.MX, ca.DM)) else ca.DM(np.asarray(x, float))


def _el(x, i):
    return _v(x)[i]


def quat_mul(a, b):
    """Hamilton product a (x) b."""
    a, b = _v(a), _v(b)
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    return ca.vertcat(aw * bw - ax * bx - ay * by - az * bz,
                      aw * bx + ax * bw + ay * bz - az * by,
                      aw * by - ax * bz + ay * bw + az * bx,
                      aw * bz + ax * by - ay * bx + az * bw)


def quat_conj(r):
    r = _v(r)
    return ca.vertcat(r[0], -r[1], -r[2], -r[3])


def quat_vec(v):
    """Pure quaternion [0, v] of a 3-vector."""
    v = _v(v)
    return ca.vertcat(0, v[0], v[1], v[2])


def skew(v):
    v = _v(v)
    return ca.vertcat(ca.horzcat(0, -v[2], v[1]),
                      ca.horzcat(v[2], 0, -v[0]),
                      ca.horzcat(-v[1], v[0], 0))


def quat_rotmat(r):
    """Rotation matrix of a unit quaternion, homogeneous quadratic in r (no normalisation)."""
    r = _v(r)
    w, x, y, z = r[0], r[1], r[2], r[3]
    return ca.vertcat(
        ca.horzcat(w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)),
        ca.horzcat(2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)),
        ca.horzcat(2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z))


def quat_axis(angle, axis: int):
    """Unit quaternion of a rotation by ``angle`` about coordinate axis 0 (x), 1 (y) or 2 (z)."""
    c, s = ca.cos(angle / 2), ca.sin(angle / 2)
    parts = [c, 0, 0, 0]
    parts[1 + axis] = s
    return ca.vertcat(*parts)


def rot_x(a):
    return quat_rotmat(quat_axis(a, 0))


def rot_y(a):
    return quat_rotmat(quat_axis(a, 1))


def rot_z(a):
    return quat_rotmat(quat_axis(a, 2))


def r23(q3):
    """Eq. (4a): frame 3 relative to frame 2, rotation q3 about x."""
    return quat_axis(q3, 0)


def r12(q2):
    """Eq. (4b): frame 2 relative to frame 1, rotation q2 about z."""
    return quat_axis(q2, 2)


def r01(q1):
    """Eq. (4c): frame 1 relative to frame 0, rotation q1 about y."""
    return quat_axis(q1, 1)


def r03(q):
    """r_0^3 = r_0^1 (x) r_1^2 (x) r_2^3, the composition in eq. (5)."""
    return quat_mul(quat_mul(r01(_el(q, 0)), r12(_el(q, 1))), r23(_el(q, 2)))


def r_I0_euler(phi, theta, psi):
    """Eq. (6): base attitude r_I^0 = q_z(psi) (x) q_x(phi) (x) q_y(theta)."""
    return quat_mul(quat_mul(quat_axis(psi, 2), quat_axis(phi, 0)), quat_axis(theta, 1))


def fc(q, r_I0):
    """Eqs. (5), (18), (23): camera attitude r_I^3 = f_c(q, r_I^0) = r_I^0 (x) r_0^3(q)."""
    return quat_mul(r_I0, r03(q))


def omega3_I3(q, dq, omega0):
    """Eq. (9): omega_3^{I3} = R_3^0 omega_0^{I0} + R_3^1 omega_1^{01} + R_3^2 omega_2^{12} + omega_3^{23},
    with the relative rates of eq. (8). All in frame-3 coordinates."""
    q, dq, omega0 = _v(q), _v(dq), _v(omega0)
    R32 = rot_x(q[2]).T
    R31 = R32 @ rot_z(q[1]).T
    R30 = R31 @ rot_y(q[0]).T
    return (R30 @ omega0 + R31 @ ca.vertcat(0, dq[0], 0) + R32 @ ca.vertcat(0, 0, dq[1])
            + ca.vertcat(dq[2], 0, 0))


def quat_rate(r, omega_body):
    """Eq. (10): dr/dt = 1/2 Omega(omega) r = 1/2 r (x) [0, omega], omega in the body frame."""
    return 0.5 * quat_mul(r, quat_vec(omega_body))


def omega_from_quat_rate(r, dr):
    """Inverse of eq. (10) for a unit quaternion: omega = 2 vec(r* (x) dr)."""
    return 2 * quat_mul(quat_conj(r), dr)[1:]


def domega_from_quat_rate(r, dr, ddr):
    """Time derivative of ``omega_from_quat_rate``: 2 vec(dr* (x) dr + r* (x) ddr)."""
    return 2 * (quat_mul(quat_conj(dr), dr) + quat_mul(quat_conj(r), ddr))[1:]


def quat_abg(alpha, beta, gamma):
    """Eq. (32): r_I^3 = q_y(alpha) (x) q_z(beta) (x) q_x(gamma)."""
    return quat_mul(quat_mul(quat_axis(alpha, 1), quat_axis(beta, 2)), quat_axis(gamma, 0))


def abg_from_quat(r):
    """Inverse of eq. (32): [alpha, beta, gamma] of a unit quaternion, beta in [-pi/2, pi/2].

    From R = R_y(alpha) R_z(beta) R_x(gamma): R[1,0] = sin(beta), R[0,0] = c_a c_b,
    R[2,0] = -s_a c_b, R[1,1] = c_b c_g, R[1,2] = -c_b s_g. Singular only at beta = +-pi/2.
    """
    R = quat_rotmat(r)
    beta = ca.atan2(R[1, 0], ca.sqrt(R[0, 0] ** 2 + R[2, 0] ** 2))
    alpha = ca.atan2(-R[2, 0], R[0, 0])
    gamma = ca.atan2(-R[1, 2], R[1, 1])
    return ca.vertcat(alpha, beta, gamma)


def numeric(x) -> np.ndarray:
    """A CasADi DM (or anything array-like) as a flat numpy array, or a 2-D one for matrices."""
    a = np.array(ca.DM(x)) if not isinstance(x, np.ndarray) else x
    return a.ravel() if a.ndim == 2 and 1 in a.shape else a

