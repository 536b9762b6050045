"""The camera regressor: tau_a = Y(q, ...) pi + tau_rest for the camera's ten inertial parameters
pi, on every shipped gimbal, against the model's own inverse dynamics and the independent
Newton-Euler recursion of tests/reference, for random cameras and states, seeded."""
import numpy as np
import pytest

from gimbalgen import GimbalModel, kinematics as kin, load_params
from gimbalgen.model import (CAMERA_PARAMETERS, camera_from_parameters, camera_parameters,
                             camera_vector, friction_vector)
from gimbalgen.params import Body, default_params_path
from tests.conftest import base_motion, ref_dict
from tests.reference import newton_euler as ne

SHIPPED = sorted(p.stem for p in default_params_path().parent.glob("*.toml"))
SEED = 20261217


def random_camera(rng) -> Body:
    """A camera of 0.5 .. 5 kg, its COG within 5 cm of frame 3's origin, a random positive
    definite inertia about the COG."""
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    J = Q @ np.diag(rng.uniform(0.005, 0.05, 3)) @ Q.T
    return Body(float(rng.uniform(0.5, 5.0)), rng.uniform(-0.05, 0.05, 3), J)


def random_state(rng):
    return (rng.normal(size=3), rng.normal(size=3) * 2, rng.normal(size=3) * 10,
            *base_motion(rng))


@pytest.fixture(scope="module", params=SHIPPED)
def gimbal(request):
    p = load_params(default_params_path().with_name(request.param + ".toml"))
    return request.param, p, GimbalModel(p)


def test_parameters_are_pinocchios_and_invert():
    """pi = [m, m c, I about frame 3's origin (xx xy yy xz yz zz)] by the parallel-axis theorem,
    written out here, and camera_from_parameters undoes it."""
    rng = np.random.default_rng(SEED)
    base = load_params(default_params_path())
    assert CAMERA_PARAMETERS == ("m", "mcx", "mcy", "mcz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")
    for _ in range(20):
        cam = random_camera(rng)
        p = base.replace(camera=cam)
        m, c, J = cam.mass, np.asarray(cam.com), np.asarray(cam.inertia)
        I_O = J + m * (c @ c * np.eye(3) - np.outer(c, c))
        want = [m, *(m * c), I_O[0, 0], I_O[0, 1], I_O[1, 1], I_O[0, 2], I_O[1, 2], I_O[2, 2]]
        pi = camera_parameters(p)
        np.testing.assert_allclose(pi, want, rtol=1e-14, atol=1e-16)
        np.testing.assert_allclose(camera_from_parameters(pi), camera_vector(p), rtol=1e-12,
                                   atol=1e-15)


def test_regressor_reproduces_the_inverse_dynamics(gimbal):
    """Y pi + tau_rest equals tau_a for random cameras and states within 1e-10 N m: the model's
    inverse dynamics with that camera as a runtime input, and the Newton-Euler recursion on a
    gimbal carrying it."""
    name, p, model = gimbal
    rng = np.random.default_rng([SEED, SHIPPED.index(name)])
    fv = friction_vector(p)
    worst = 0.0
    for _ in range(25):
        pc = p.replace(camera=random_camera(rng))
        q, dq, ddq, r0, dr0, ddr0, dp, ddp = random_state(rng)
        Y = model.camera_regressor(q, dq, ddq, r0, dr0, ddr0, dp, ddp)
        assert Y.shape == (3, 10)
        tau = Y @ camera_parameters(pc) + model.camera_rest(q, dq, ddq, r0, dr0, ddr0, dp, ddp)
        w0, dw0 = kin.omega_from_quat_rate(r0, dr0), kin.domega_from_quat_rate(r0, dr0, ddr0)
        own = kin.numeric(model.inverse_dynamics_qb_rt(q, dq, ddq, r0, w0, dw0, dp, ddp,
                                                       camera_vector(pc), fv))
        ref = ne.inverse_dynamics_rne(ref_dict(pc), q, dq, ddq, r0, dr0, ddr0, dp, ddp)
        np.testing.assert_allclose(tau, own, rtol=0, atol=1e-10)
        np.testing.assert_allclose(tau, ref, rtol=0, atol=1e-10)
        worst = max(worst, float(np.max(np.abs(tau - ref))))
        assert np.max(np.abs(ref)) > 0.1                   # the torques are not trivially 0
    assert worst <= 1e-10


def test_mass_alone_never_enters_where_the_axes_meet(gimbal):
    """The mass column of Y: a point mass at frame 3's origin. On a gimbal whose joint axes all
    pass through that point (the paper's), no force on it has a moment about any axis: the
    column is 0 for every motion, so the mass is not identifiable from the joint torques alone.
    On a gimbal with offsets it is not 0."""
    name, p, model = gimbal
    rng = np.random.default_rng([SEED, 7, SHIPPED.index(name)])
    meet = not np.any(np.asarray(p.kinematics.origins, float))
    cols = np.array([model.camera_regressor(*random_state(rng))[:, 0] for _ in range(10)])
    if meet:
        np.testing.assert_allclose(cols, 0, atol=1e-12)
    else:
        assert np.max(np.abs(cols)) > 1e-2
