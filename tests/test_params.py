"""The parameter loader: every malformed file gives one clear error naming the key."""
import math
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from gimbalgen import ParamError, load_params
from gimbalgen.params import default_params_path, params_from_dict


def base_doc():
    return tomllib.loads(default_params_path().read_text())


def test_packaged_file_loads(params):
    assert params.p1.mass == 1.513 and params.camera.mass == 2.2
    assert params.controller.Ts == 0.001
    np.testing.assert_array_equal(params.controller.Lambda0, [10, 10, 10])
    np.testing.assert_array_equal(params.controller.Lambda1, [0.13, 0.13, 0.13])
    assert params.controller.tuned is not None
    # Table 1 masses
    assert [b.mass for b in params.bodies] == [1.513, 0.726, 0.183]


def _mutate(path, value):
    d = base_doc()
    node = d
    for k in path[:-1]:
        node = node[k]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return d


CASES = [
    (("camera", "mass"), KeyError, "camera.mass", "missing"),
    (("gravity",), KeyError, "gravity", "missing"),
    (("camera", "colour"), "red", "camera.colour", "unknown key"),
    (("bogus",), 1, "bogus", "unknown key"),
    (("bodies", "p1", "com"), [0.0, 0.0], "bodies.p1.com", "list of 3"),
    (("bodies", "p2", "inertia"), [[1, 0, 0], [0, 1, 0]], "bodies.p2.inertia", "3x3"),
    (("friction", "viscous"), [0.1, math.nan, 0.1], "friction.viscous[1]", "finite"),
    (("gravity",), math.inf, "gravity", "finite"),
    (("bodies", "p3", "mass"), 0.0, "bodies.p3.mass", "> 0"),
    (("camera", "mass"), -2.2, "camera.mass", "> 0"),
    (("camera", "inertia"), [[1e-2, 1e-3, 0], [0, 1e-2, 0], [0, 0, 1e-2]], "camera.inertia",
     "symmetric"),
    (("camera", "inertia"), [[1e-2, 0, 0], [0, -1e-2, 0], [0, 0, 1e-2]], "camera.inertia",
     "positive definite"),
    (("camera", "inertia"), [[1e-3, 0, 0], [0, 1e-3, 0], [0, 0, 1e-2]], "camera.inertia",
     "triangle inequality"),
    (("controller", "Ts"), 0.0, "controller.Ts", "> 0"),
    (("controller", "Ts"), "1ms", "controller.Ts", "number"),
    (("controller", "Lambda0"), [10, 10, -1], "controller.Lambda0", "> 0"),
    (("actuators", "tau_max"), [1, 1, 1, 1], "actuators.tau_max", "list of 3"),
    (("friction",), 3, "friction", "table"),
    (("estimator", "gyro_noise"), KeyError, "estimator.gyro_noise", "missing"),
    (("estimator", "dq_filter_tau"), -1.0, "estimator.dq_filter_tau", "> 0"),
    (("estimator", "domega_bandwidth"), 0.0, "estimator.domega_bandwidth", "> 0"),
    (("estimator", "domega_bandwidth"), 250.0, "estimator.domega_bandwidth", "0.1 / Ts"),
    (("controller", "rotational_feedforward"), 1.5, "controller.rotational_feedforward",
     "[0, 1]"),
    (("controller", "rotational_feedforward"), "yes", "controller.rotational_feedforward",
     "number"),
    (("sensors", "encoder_bits"), 0, "sensors.encoder_bits", "integer"),
    (("sensors", "imu0_position"), [0.1, 0.0], "sensors.imu0_position", "list of 3"),
]


@pytest.mark.parametrize("path,value,key,words", CASES)
def test_loader_errors_name_the_key(path, value, key, words):
    with pytest.raises(ParamError) as ei:
        params_from_dict(_mutate(path, value), "test.toml")
    assert ei.value.key == key
    assert words in str(ei.value)
    assert str(ei.value).startswith("test.toml: ")


def test_bad_toml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("gravity = = 3\n")
    with pytest.raises(ParamError, match="not valid TOML"):
        load_params(bad)
    with pytest.raises(ParamError, match="cannot read"):
        load_params(tmp_path / "nope.toml")


def test_cli_prints_one_line_without_traceback(tmp_path):
    text = default_params_path().read_text().replace("mass = 2.2", "mass = -2.2")
    f = tmp_path / "p.toml"
    f.write_text(text)
    r = subprocess.run([sys.executable, "-m", "gimbalgen", "simulate", "--params", str(f),
                        "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode != 0
    assert "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0
    assert "'camera.mass': must be > 0" in r.stderr
