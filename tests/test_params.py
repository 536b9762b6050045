"""The parameter loader: every malformed file gives one clear error naming the key; through the
CLI, one line on stderr, exit 2, and nothing written."""
import contextlib
import io
import math
import os
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from gimbalgen import ParamError, load_params
from gimbalgen.cli import main as cli_main
from gimbalgen.params import MAX_FILE_BYTES, default_params_path, params_from_dict

TEXT = default_params_path().read_text()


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
    # Values that used to load and then became inf.0f or 0.0f in the float C, or failed later
    # without naming a key (or with a traceback).
    (("actuators", "tau_max"), [1e39, 4, 2.5], "actuators.tau_max[0]", "[1e-06, 1000] N m"),
    (("sensors", "imu0_position"), [1e300, 0, 0], "sensors.imu0_position[0]", "[-2, 2] m"),
    (("camera", "mass"), 1e-300, "camera.mass", "[0.0001, 100] kg"),
    (("bodies", "p2", "mass"), 1e-300, "bodies.p2.mass", "[0.0001, 100] kg"),
    (("actuators", "tau_max"), [4, 1e-50, 2.5], "actuators.tau_max[1]", "[1e-06, 1000] N m"),
    (("sensors", "encoder_bits"), 200, "sensors.encoder_bits", "integer in [1, 32]"),
    (("sensors", "encoder_bits"), 2000, "sensors.encoder_bits", "integer in [1, 32]"),
    (("sensors", "encoder_bits"), 10 ** 400, "sensors.encoder_bits", "integer in [1, 32]"),
    (("sensors", "encoder_bits"), 18.0, "sensors.encoder_bits", "integer"),
    (("sensors", "encoder_bits"), True, "sensors.encoder_bits", "integer"),
    (("sensors", "seed"), -1, "sensors.seed", "integer in [0, 9223372036854775808)"),
    (("sensors", "seed"), 2 ** 63, "sensors.seed", "integer in [0, 9223372036854775808)"),
    (("gravity",), 1e308, "gravity", "(0, 100] m/s^2"),
    (("gravity",), 10 ** 400, "gravity", "finite"),
    (("controller", "Ts"), 1e-320, "controller.Ts", "[1e-06, 1] s"),
    (("controller", "Ts"), 2.0, "controller.Ts", "[1e-06, 1] s"),
    (("camera", "inertia"), [[1e3, 0, 0], [0, 1e3, 0], [0, 0, 1e3]], "camera.inertia[0][0]",
     "[-100, 100] kg m^2"),
    (("camera", "inertia"), [[1e-10, 0, 0], [0, 1e-10, 0], [0, 0, 1e-10]], "camera.inertia",
     "smallest principal moment"),
    (("friction", "tanh_shape"), [100, 1e6, 100], "friction.tanh_shape[1]", "(0, 100000]"),
    (("controller", "tuned", "Lambda0"), [1e10, 1, 1], "controller.tuned.Lambda0[0]",
     "(0, 1e+09]"),
    (("sensors", "gyro_range"), 1e6, "sensors.gyro_range", "(0, 100000] deg/s"),
    (("sensors", "accel_range"), 0.0, "sensors.accel_range", "> 0"),
    (("estimator", "motion_release_tau"), 1e4, "estimator.motion_release_tau", "[0.0001, 1000] s"),
    (("estimator", "gyro_noise"), 1e-30, "estimator.gyro_noise", "[1e-09, 1] rad/s/sqrt(Hz)"),
    (("estimator", "accel_inflation"), -1.0, "estimator.accel_inflation", ">= 0"),
    # Values inside their physical range that the float build cannot hold (raw or derived).
    (("friction", "viscous"), [1e-40, 0.004, 0.003], "friction.viscous[0]",
     "underflows to a subnormal or 0 in float"),
    (("controller", "rotational_feedforward"), 1e-300, "controller.rotational_feedforward",
     "underflows"),
    (("bodies", "p1", "com"), [1e-30, 0.0, 0.0], "bodies.p1.com[0]", "mass * com[0] * com[0]"),
    (("gravity",), 1e-36, "gravity", "gravity * mass"),
    (("sensors", "gyro_range"), 1e-37, "sensors.gyro_range", "gyro_range in rad/s"),
    (("estimator", "accel_inflation"), 1e-30, "estimator.accel_inflation",
     "accel_inflation ** 2"),
    # Wrong types where a table or a number is expected.
    (("bodies",), 3, "bodies", "table"),
    (("bodies", "p1"), 5, "bodies.p1", "table"),
    (("camera",), [1, 2], "camera", "table"),
    (("controller", "tuned"), 1, "controller.tuned", "table"),
    (("sensors",), "x", "sensors", "table"),
    (("estimator",), [], "estimator", "table"),
    (("camera", "inertia"), "x", "camera.inertia", "3x3"),
    (("camera", "inertia"), [[1, 0, 0], [0, 1, 0], [0, 0, "x"]], "camera.inertia[2][2]",
     "number"),
    (("camera", "com"), {"x": 1}, "camera.com", "list of 3"),
    (("camera", "com"), [0.0, [0.0], 0.0], "camera.com[1]", "number"),
    # [kinematics], [encoders], [scenario] and the IMU rotations (issue: any gimbal)
    (("kinematics",), {"axes": ["y", "z", "w"]}, "kinematics.axes[2]", "axis name"),
    (("kinematics",), {"axes": ["y", [0, 0.1, 0.99], "x"]}, "kinematics.axes[1]", "unit vector"),
    (("kinematics",), {"axes": ["y", "-y", "x"]}, "kinematics.axes", "must not be parallel"),
    (("kinematics",), {"axes": ["y", [0, math.cos(0.05), math.sin(0.05)], "x"]},
     "kinematics.axes", "parallel"),
    (("kinematics",), {"axes": ["y", "z"]}, "kinematics.axes", "list of three"),
    (("kinematics",), {"origins": [[0, 0, 0], [0, 0, 3.0], [0, 0, 0]]},
     "kinematics.origins[1][2]", "must lie in"),
    (("kinematics",), {"offsets": [0, 0, 0]}, "kinematics.offsets", "unknown key"),
    (("kinematics",), 3, "kinematics", "table"),
    (("encoders",), {"direction": [1, 0.5, 1]}, "encoders.direction[1]", "+1 or -1"),
    (("encoders",), {"direction": [1, True, 1]}, "encoders.direction[1]", "+1 or -1"),
    (("encoders",), {"zero": [0, 7.0, 0]}, "encoders.zero[1]", "must lie in"),
    (("sensors", "imu0_rotation"), ["x", "x", "z"], "sensors.imu0_rotation", "orthonormal"),
    (("sensors", "imu0_rotation"), ["y", "x", "z"], "sensors.imu0_rotation", "determinant +1"),
    (("sensors", "imu3_rotation"), [[1, 0, 0], [0, 1, 0.01], [0, 0, 1]],
     "sensors.imu3_rotation", "orthonormal"),
    (("sensors", "imu3_rotation"), ["x", [0, 1, 0], "z"], "sensors.imu3_rotation",
     "three axis names or a 3x3 matrix"),
    (("scenario",), {"pan_axis": "x", "tilt_axis": "x"}, "scenario.tilt_axis", "perpendicular"),
    (("scenario",), {"joints": [0, 4.0, 0]}, "scenario.joints[1]", "must lie in"),
    (("scenario",), {"handle": [0, 0, 0]}, "scenario.handle", "unknown key"),
]


def test_kinematics_forms_agree():
    """Names, signed names and (nearly) unit vectors give the same gimbal; a rotation given by
    the IMU's axes equals the same matrix given by rows; tiny entries snap to 0."""
    a = params_from_dict(_mutate(("kinematics",), {"axes": ["y", "+z", "x"]}))
    b = params_from_dict(_mutate(("kinematics",), {"axes": [[0, 1, 0], [0, 0, 1 + 5e-7],
                                                            [1, 6e-17, 0]]}))
    np.testing.assert_array_equal(a.kinematics.axes, b.kinematics.axes)
    np.testing.assert_array_equal(a.kinematics.axes, load_params().kinematics.axes)
    c = params_from_dict(_mutate(("sensors", "imu0_rotation"), ["y", "-x", "z"]))
    d = params_from_dict(_mutate(("sensors", "imu0_rotation"), [[0, -1, 0], [1, 0, 0],
                                                                [0, 0, 1]]))
    np.testing.assert_array_equal(c.sensors.imu0_rotation, d.sensors.imu0_rotation)
    np.testing.assert_array_equal(c.sensors.imu0_rotation @ [1, 0, 0], [0, 1, 0])  # IMU x = y0


@pytest.mark.parametrize("path,value,key,words", CASES)
def test_loader_errors_name_the_key(path, value, key, words):
    with pytest.raises(ParamError) as ei:
        params_from_dict(_mutate(path, value), "test.toml")
    assert ei.value.key == key
    assert words in str(ei.value)
    assert str(ei.value).startswith("test.toml: ")


def test_a_misspelt_key_is_named_as_written():
    """A misspelt required key is reported as the unknown key it is, the nearest allowed one
    suggested, not as the right key missing."""
    d = base_doc()
    d["controller"]["Lamda0"] = d["controller"].pop("Lambda0")
    with pytest.raises(ParamError) as ei:
        params_from_dict(d, "test.toml")
    assert ei.value.key == "controller.Lamda0"
    assert "unknown key (did you mean 'Lambda0'?" in str(ei.value)
    d = base_doc()
    d["frction"] = d.pop("friction")
    with pytest.raises(ParamError, match="'frction': unknown key \\(did you mean 'friction'"):
        params_from_dict(d, "test.toml")


@pytest.mark.parametrize("table,other", [("sensors", "estimator"), ("estimator", "sensors")])
def test_sensors_and_estimator_come_together(table, other):
    d = base_doc()
    del d[other]
    with pytest.raises(ParamError) as ei:
        params_from_dict(d, "test.toml")
    assert ei.value.key == other and f"[{table}] needs [{other}]" in str(ei.value)
    del d[table]
    assert params_from_dict(d, "test.toml").estimator is None       # a controller alone


def test_not_a_table_at_the_top():
    with pytest.raises(ParamError, match="expected a table"):
        params_from_dict([1, 2, 3], "test.toml")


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


# --- through the CLI -----------------------------------------------------------------------------

CLI_CASES = [
    ("tau_max = [4.0, 4.0, 2.5]", "tau_max = [1e39, 4, 2.5]", "'actuators.tau_max[0]'"),
    ("imu0_position = [0.06, 0.0, 0.02]", "imu0_position = [1e300, 0, 0]",
     "'sensors.imu0_position[0]'"),
    ("mass = 2.2 ", "mass = 1e-300 ", "'camera.mass'"),
    ("tau_max = [4.0, 4.0, 2.5]", "tau_max = [1e-50, 4, 2.5]", "'actuators.tau_max[0]'"),
    ("encoder_bits = 18", "encoder_bits = 200", "'sensors.encoder_bits'"),
    ("encoder_bits = 18", "encoder_bits = 2000", "'sensors.encoder_bits'"),
    ("gravity = 9.81", "gravity = 1e308", "'gravity'"),
    ("gravity = 9.81", "gravity = nan", "'gravity'"),
    ("Ts = 0.001", "Ts = 1e-320", "'controller.Ts'"),
    ("Ts = 0.001", "Ts = inf", "'controller.Ts'"),
    ("viscous = [0.004,", "viscous = [1e-40,", "'friction.viscous[0]'"),
    ("gravity = 9.81", "gravity = 9.81\n[kinematics]\naxes = [\"y\", \"y\", \"x\"]",
     "'kinematics.axes'"),
    ("gravity = 9.81", "gravity = 9.81\n[kinematics]\norigins = [[0,0,0], [0,0,1e-300], [0,0,0]]",
     "'kinematics.origins[1][2]'"),
    ("seed = 20170612", "seed = 20170612\nimu3_rotation = [\"x\", \"-y\", \"z\"]",
     "'sensors.imu3_rotation'"),
]


def _generate(tmp_path, params_path, real_process=False):
    """`gimbalgen generate` on a bad file: exit 2, one line on stderr, nothing written. In this
    process (the CLI's main) unless ``real_process``: a few cases start the real command."""
    out = tmp_path / "gen"
    argv = ["generate", "--params", str(params_path), "--out", str(out)]
    if real_process:
        r = subprocess.run([sys.executable, "-m", "gimbalgen", *argv], capture_output=True,
                           text=True, timeout=120)
        code, stdout, stderr = r.returncode, r.stdout, r.stderr
    else:
        o, e = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
            code = cli_main(argv)
        stdout, stderr = o.getvalue(), e.getvalue()
    assert code == 2, stderr
    assert "Traceback" not in stderr and stdout == ""
    assert stderr.endswith("\n") and stderr.count("\n") == 1, stderr
    assert not out.exists()
    return stderr


@pytest.mark.parametrize("old,new,key", CLI_CASES, ids=[c[1] for c in CLI_CASES])
def test_cli_generate_refuses_with_one_line(tmp_path, old, new, key):
    assert old in TEXT
    f = tmp_path / "bad.toml"
    f.write_text(TEXT.replace(old, new, 1))
    err = _generate(tmp_path, f, real_process=(new == CLI_CASES[0][1]))
    assert err.startswith(f"gimbalgen: error: {f}: {key}: ")


@pytest.mark.parametrize("kind", ["over-limit", "dev-zero", "directory", "binary"])
def test_cli_generate_refuses_bad_files(tmp_path, kind):
    if kind == "dev-zero" and not os.path.exists("/dev/zero"):
        pytest.skip("no /dev/zero")
    f = {"dev-zero": "/dev/zero", "directory": tmp_path}.get(kind, tmp_path / "bad.toml")
    if kind == "over-limit":
        f.write_bytes(b"#" * (MAX_FILE_BYTES + 1))
    elif kind == "binary":
        f.write_bytes(bytes(range(256)))
    words = {"over-limit": "larger than", "dev-zero": "larger than",
             "directory": "Is a directory", "binary": "not valid TOML"}[kind]
    assert words in _generate(tmp_path, f, real_process=(kind == "dev-zero"))


def test_generate_real_checks_its_own_precision(tmp_path):
    """1e-40 is a normal double but a subnormal float: `generate --real double` writes, `--real
    float` (and both, the default) refuse, naming the key."""
    f = tmp_path / "p.toml"
    f.write_text(TEXT.replace("viscous = [0.004,", "viscous = [1e-40,", 1))
    out = tmp_path / "gen"
    o, e = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
        assert cli_main(["generate", "--params", str(f), "--real", "double",
                         "--out", str(out)]) == 0
    assert (out / "double" / "gimbal.c").is_file() and not (out / "float").exists()
    refused = tmp_path / "float"
    refused.mkdir()
    assert "'friction.viscous[0]'" in _generate(refused, f)         # both, the default
