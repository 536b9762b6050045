import numpy as np
import pytest

from gimbalgen import GimbalModel, load_params


@pytest.fixture(scope="session")
def params():
    return load_params()


@pytest.fixture(scope="session")
def model(params):
    return GimbalModel(params)


@pytest.fixture
def rng():
    return np.random.default_rng(20170612)


def random_quat(rng):
    r = rng.normal(size=4)
    return r / np.linalg.norm(r)
