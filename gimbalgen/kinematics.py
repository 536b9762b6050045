"""Kinematics of a gimbal: the paper's (eqs. 3-10, 18, 23, 32) for any joint axes and offsets.

Quaternions are ``[w, x, y, z]`` with the Hamilton product; ``R(r)`` maps child coordinates to
parent coordinates, ``v_parent = R(r) v_child``. Every function is written once with CasADi
operations and so serves both symbols (SX/MX, for derivation and code generation) and numbers
(plain floats or numpy arrays go in, CasADi ``DM`` comes out; ``numeric()`` gives numpy).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["quat_mul", "quat_conj", "quat_vec", "quat_rotmat", "quat_axis", "quat_about",
           "axis_name", "scaled_axis", "Chain", "PAPER", "r_I0_euler", "quat_rate", "omega_from_quat_rate",
           "domega_from_quat_rate", "quat_abg", "abg_from_quat", "shot_basis", "camera_angles", "rotmat_to_quat", "skew", "rot_x", "rot_y", "rot_z",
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


def axis_name(axis) -> str | None:
    """"x", "-y", ... for a signed coordinate axis, None for any other direction."""
    a = np.asarray(axis, float)
    k = int(np.argmax(np.abs(a)))
    if np.count_nonzero(a) == 1 and abs(a[k]) == 1.0:
        return ("-" if a[k] < 0 else "") + "xyz"[k]
    return None


def scaled_axis(axis, x):
    """axis * x as a 3-vector, written entry by entry so that a coordinate axis gives the plain
    [0, x, 0] (no multiplications by 0 or 1 in the graph)."""
    parts = []
    for a in np.asarray(axis, float):
        parts.append(0 if a == 0 else x if a == 1 else -x if a == -1 else float(a) * x)
    return ca.vertcat(*parts)


def quat_about(angle, axis):
    """Unit quaternion of a rotation by ``angle`` about the unit vector ``axis`` (numbers):
    [cos(angle/2), sin(angle/2) axis], with a coordinate axis written as :func:`quat_axis`."""
    name = axis_name(axis)
    if name is not None and name[0] != "-":
        return quat_axis(angle, "xyz".index(name))
    c, s = ca.cos(angle / 2), ca.sin(angle / 2)
    return ca.vertcat(c, scaled_axis(axis, s))


class Chain:
    """The kinematic chain of a gimbal (the role of eqs. 4, 5, 8, 9, 18 for any gimbal): frame n
    is frame n-1 translated by ``origins[n]`` (frame n-1 coordinates) and then turned by q_n
    about ``axes[n]`` (a unit vector with the same coordinates in frames n-1 and n).

    Numbers describe the chain; the methods take symbols or numbers for q, dq, r_I^0, omega_0.
    The paper's gimbal (:data:`PAPER`): axes y, z, x, all origins at the joint-axes
    intersection O, where its methods print exactly the paper's expressions.
    """

    def __init__(self, axes, origins=None):
        self.axes = tuple(tuple(float(x) for x in a) for a in np.asarray(axes, float))
        o = np.zeros((3, 3)) if origins is None else np.asarray(origins, float)
        self.origins = tuple(tuple(float(x) for x in v) for v in o)

    def __repr__(self):
        return f"Chain(axes={self.axes}, origins={self.origins})"

    def __eq__(self, other):
        return isinstance(other, Chain) and (self.axes, self.origins) == (other.axes,
                                                                          other.origins)

    def __hash__(self):
        return hash((self.axes, self.origins))

    @property
    def concurrent(self) -> bool:
        """All frame origins at one point (the paper's case): each link turns about O."""
        return not any(any(v) for v in self.origins)

    def r(self, n: int, angle):
        """r_{n-1}^n, the rotation of joint n (0-based) by ``angle`` (eq. 4)."""
        return quat_about(angle, self.axes[n])

    def R(self, n: int, angle):
        """R_{n-1}^n as a matrix."""
        return quat_rotmat(self.r(n, angle))

    def joint_axis(self, n: int, x):
        """axes[n] * x (frame n coordinates), e.g. the relative rate of eq. (8)."""
        return scaled_axis(self.axes[n], x)

    def r03(self, q):
        """r_0^3 = r_0^1 (x) r_1^2 (x) r_2^3, the composition in eq. (5)."""
        return quat_mul(quat_mul(self.r(0, _el(q, 0)), self.r(1, _el(q, 1))), self.r(2, _el(q, 2)))

    def fc(self, q, r_I0):
        """Eqs. (5), (18), (23): camera attitude r_I^3 = f_c(q, r_I^0) = r_I^0 (x) r_0^3(q)."""
        return quat_mul(r_I0, self.r03(q))

    def omega3_I3(self, q, dq, omega0):
        """Eq. (9): omega_3^{I3} = R_3^0 omega_0^{I0} + R_3^1 omega_1^{01} + R_3^2 omega_2^{12}
        + omega_3^{23}, with the relative rates of eq. (8). All in frame-3 coordinates."""
        q, dq, omega0 = _v(q), _v(dq), _v(omega0)
        R32 = self.R(2, q[2]).T
        R31 = R32 @ self.R(1, q[1]).T
        R30 = R31 @ self.R(0, q[0]).T
        return (R30 @ omega0 + R31 @ self.joint_axis(0, dq[0]) + R32 @ self.joint_axis(1, dq[1])
                + self.joint_axis(2, dq[2]))

    def det_J3w(self, q2):
        """det J3w, J3w = d omega_3^{03} / d dq: the triple product a1 . (a2 x R_1^2(q2) a3) of
        the unit joint axes (frame-1 coordinates), a function of q2 alone. |det| <= 1, equal
        to 1 for mutually orthogonal axes and 0 in gimbal lock; with unit columns the smallest
        singular value of J3w lies in [2/3 |det|, |det|^(1/3)], so |det| measures its
        conditioning. Paper gimbal: cos q2."""
        a1, a2 = ca.DM(self.axes[0]), ca.DM(self.axes[1])
        a3 = self.R(1, q2) @ ca.DM(self.axes[2])
        return ca.dot(a1, ca.cross(a2, a3))

    def lock_q2(self) -> tuple[float, float]:
        """The two q2 of gimbal lock, in (-pi, pi]: with Rodrigues' R_1^2(q2) a3,
        det J3w = A cos q2 + B sin q2, A = a1 . (a2 x a3), B = (a1 . a2)(a2 . a3) - a1 . a3."""
        a1, a2, a3 = (np.asarray(a) for a in self.axes)
        A = float(a1 @ np.cross(a2, a3))
        B = float((a1 @ a2) * (a2 @ a3) - a1 @ a3)
        q = float(np.arctan2(-A, B))
        other = q - np.pi if q > 0 else q + np.pi
        return tuple(sorted((q, float(other))))

    def origin_chain(self, q):
        """Per link n: (R_0^n, the position of frame n's origin in frame 0), q symbolic or
        numeric; a zero offset adds nothing to the graph."""
        out, R, o = [], None, None
        for n in range(3):
            off = ca.DM(self.origins[n])
            if any(self.origins[n]):
                step = off if R is None else R @ off
                o = step if o is None else o + step
            Rn = self.R(n, _el(q, n))
            R = Rn if R is None else R @ Rn
            out.append((R, o))
        return out

    def point3(self, q, p3):
        """The position in frame 0 of a point fixed in frame 3 at ``p3`` (frame-3 coordinates
        from frame 3's origin)."""
        R03, o3 = self.origin_chain(q)[2]
        x = R03 @ _v(p3)
        return x if o3 is None else o3 + x


PAPER = Chain(np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0]]))


def r_I0_euler(phi, theta, psi):
    """Eq. (6): base attitude r_I^0 = q_z(psi) (x) q_x(phi) (x) q_y(theta)."""
    return quat_mul(quat_mul(quat_axis(psi, 2), quat_axis(phi, 0)), quat_axis(theta, 1))


def quat_rate(r, omega_body):
    """Eq. (10): dr/dt = 1/2 Omega(omega) r = 1/2 r (x) [0, omega], omega in the body frame."""
    return 0.5 * quat_mul(r, quat_vec(omega_body))


def quat_accel(r, dr, omega_body, domega_body):
    """Time derivative of eq. (10): ddr/dt2 = 1/2 dr (x) [0, omega] + 1/2 r (x) [0, domega]."""
    return 0.5 * quat_mul(dr, quat_vec(omega_body)) + 0.5 * quat_mul(r, quat_vec(domega_body))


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


def rotmat_to_quat(R) -> np.ndarray:
    """The unit quaternion (w >= 0) of a rotation matrix (numbers), by the largest of the four
    squared components (accurate near half turns too)."""
    R = np.asarray(R, float)
    t = np.trace(R)
    cand = [1 + t, 1 + R[0, 0] - R[1, 1] - R[2, 2], 1 - R[0, 0] + R[1, 1] - R[2, 2],
            1 - R[0, 0] - R[1, 1] + R[2, 2]]
    k = int(np.argmax(cand))
    s = 2 * np.sqrt(cand[k])
    if k == 0:
        r = [s / 4, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif k == 1:
        r = [(R[2, 1] - R[1, 2]) / s, s / 4, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif k == 2:
        r = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, s / 4, (R[1, 2] + R[2, 1]) / s]
    else:
        r = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, s / 4]
    r = np.array(r)
    r = -r if r[0] < 0 else r
    return np.where(np.abs(r) < 1e-15, 0.0, r) + 0.0


def shot_basis(pan, tilt, roll):
    """The unit quaternion b of the rotation taking the paper's shot axes (pan x3, tilt y3,
    roll z3) to these (frame-3 unit vectors, orthonormal), or None where they are the paper's.
    A left-handed triad is made right-handed by reversing pan (which flips gamma's sign)."""
    B = np.column_stack([pan, tilt, roll]).astype(float)
    if np.array_equal(B, np.eye(3)):
        return None
    if np.linalg.det(B) < 0:
        B[:, 0] = -B[:, 0]
    return rotmat_to_quat(B)


def camera_angles(r, basis=None):
    """The camera's angles [alpha, beta, gamma] of eq. (32) about the shot's tilt, roll and pan
    axes: r_I^3 = q_tilt(alpha) (x) q_roll(beta) (x) q_pan(gamma), with ``basis`` from
    :func:`shot_basis` (None: the paper's axes, eq. 32 itself)."""
    if basis is None:
        return abg_from_quat(r)
    b = ca.DM(basis)
    return abg_from_quat(quat_mul(quat_mul(quat_conj(b), r), b))


def numeric(x) -> np.ndarray:
    """A CasADi DM (or anything array-like) as a flat numpy array, or a 2-D one for matrices."""
    a = np.array(ca.DM(x)) if not isinstance(x, np.ndarray) else x
    return a.ravel() if a.ndim == 2 and 1 in a.shape else a

