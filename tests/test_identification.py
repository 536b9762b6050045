"""Identifiability of the camera's parameters (gimbalgen.ident) against the independent
Newton-Euler recursion of tests/reference: its rank from the reference's torques, and the
changes of the camera it calls invisible invisible to the reference, on every shipped gimbal
and both excitations, seeded."""
import subprocess
import sys

import numpy as np
import pytest

from gimbalgen import GimbalModel, ident, load_params
from gimbalgen.model import camera_from_parameters, camera_parameters
from gimbalgen.params import Body, default_params_path
from tests.conftest import ref_dict
from tests.reference import newton_euler as ne

SHIPPED = sorted(p.stem for p in default_params_path().parent.glob("*.toml"))
SEED = 20261217
N_STATES = 60
# a unit change of each parameter for the reference's differences (kg, kg m, kg m^2)
STEP = np.array([1.0, 1e-2, 1e-2, 1e-2, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3])


def camera_of(pi) -> Body:
    c = camera_from_parameters(pi)
    J = np.array([[c[4], c[7], c[8]], [c[7], c[5], c[9]], [c[8], c[9], c[6]]])
    return Body(float(c[0]), c[1:4], J)


def reference_torques(p, pi, states) -> np.ndarray:
    """The Newton-Euler torques (3n) of the gimbal carrying the camera pi, over ``states``."""
    ref = ref_dict(p.replace(camera=camera_of(pi)))
    return np.concatenate([ne.inverse_dynamics_rne(ref, *(x[k] for x in states))
                           for k in range(len(states[0]))])


@pytest.fixture(scope="module", params=[(g, k) for g in SHIPPED for k in ident.EXCITATIONS],
                ids=lambda c: f"{c[0]}-{c[1]}")
def case(request):
    name, kind = request.param
    p = load_params(default_params_path().with_name(name + ".toml"))
    model = GimbalModel(p)
    states = ident.excitation(N_STATES, SEED, kind)
    return name, kind, p, model, states, ident.base_parameters(
        ident.stacked_regressor(model, states))


def test_rank_is_the_references(case):
    """The reference's regressor, by differences of its torques (affine in pi: exact up to
    rounding), has the rank the base parameters claim; the paper's gimbal (every joint axis
    through frame 3's origin) never sees the mass and determines the other nine, the offset
    gimbals all ten."""
    name, kind, p, model, states, bp = case
    pi0 = camera_parameters(p)
    tau0 = reference_torques(p, pi0, states)
    W = np.column_stack([(reference_torques(p, pi0 + STEP[i] * np.eye(10)[i], states) - tau0)
                         / STEP[i] for i in range(10)])
    rms = np.sqrt(np.mean(W ** 2, axis=0))
    zero = rms < 1e-9 * rms.max()                     # rounding: the reference never sees it
    assert tuple(np.flatnonzero(zero)) == bp.unseen
    Ws = W[:, ~zero] / rms[~zero]
    s = np.linalg.svd(Ws, compute_uv=False)
    assert bp.rank == int(np.sum(s > 1e-8 * s[0]))
    meet = not np.any(np.asarray(p.kinematics.origins, float))
    assert (bp.rank, bp.unseen) == ((9, (0,)) if meet else (10, ()))
    assert bp.cond < 1e3


def test_what_it_calls_invisible_is(case):
    """A camera changed along the null space (for the paper's gimbal: its mass, with the first
    moments and the inertia about frame 3's origin kept) gives the reference's torques to 1e-9
    N m over the excitation and keeps the base parameters; a change of any base parameter does
    not."""
    name, kind, p, model, states, bp = case
    rng = np.random.default_rng([SEED, SHIPPED.index(name), ident.EXCITATIONS.index(kind)])
    pi0 = camera_parameters(p)
    tau0 = reference_torques(p, pi0, states)
    N = bp.null_space()
    assert N.shape == (10, 10 - bp.rank)
    if N.shape[1]:
        pi1 = pi0 + N @ rng.uniform(0.2, 1.0, N.shape[1])       # heavier, not lighter
        np.testing.assert_allclose(reference_torques(p, pi1, states), tau0, rtol=0, atol=1e-9)
        np.testing.assert_allclose(bp.beta(pi1), bp.beta(pi0), rtol=0, atol=1e-12)
    for row, i in enumerate(bp.independent):
        pi2 = pi0 + STEP[i] * np.eye(10)[i]
        assert np.max(np.abs(reference_torques(p, pi2, states) - tau0)) > 1e-4, i


def test_identify_explain_prints_each_shipped_gimbal():
    for name in SHIPPED:
        path = default_params_path().with_name(name + ".toml")
        r = subprocess.run([sys.executable, "-m", "gimbalgen", "identify", "--explain",
                            "--params", str(path), "--states", "50"],
                           capture_output=True, text=True, check=True)
        meet = not np.any(np.asarray(load_params(path).kinematics.origins, float))
        want = "9 of 10" if meet else "10 of 10"
        assert r.stdout.count(want) == 2, r.stdout
        assert ("never seen by the torques: m" in r.stdout) == meet
