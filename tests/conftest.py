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


def require_tool(name: str) -> str:
    """Path of a command-line tool; a missing tool skips locally but fails under CI=true
    (CI installs everything: .ci/run)."""
    import os
    import shutil
    path = shutil.which(name)
    if path is None:
        if os.environ.get("CI") == "true":
            pytest.fail(f"{name} is not installed (CI must install it: see .ci/run)")
        pytest.skip(f"{name} not installed")
    return path
