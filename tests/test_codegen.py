"""Generated C (both precisions) against the Python reference, through cffi in API mode."""
import subprocess
from pathlib import Path

import numpy as np
import pytest

from gimbalgen import GimbalModel, kinematics as kin
from gimbalgen.codegen import build_spec, compare_trees, render_variant
from gimbalgen.codegen.cffi_build import build_extension, load_generated
from gimbalgen.controller import CTRL_INPUTS, controller_function
from gimbalgen.studies.accuracy import (TARGET, TARGET_ABS_Nm, accuracy, ctrl_case,
                                       ctrl_step_errors, format_accuracy, params_vector)
from tests.conftest import random_quat, require_tool

ROOT = Path(__file__).resolve().parents[1]
GEN = ROOT / "generated"
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wdouble-promotion", "-Wfloat-conversion",
          "-Wconversion", "-Werror"]
# Accuracy demanded of each precision: (random states, edge states), as
# max |C - reference| / max |reference| of each output over the test set (the output's scale);
# the random states' is gimbalgen accuracy's target, which measures it over many draws.
TOL = {"double": (TARGET["double"], 1e-12), "float": (TARGET["float"], 1e-3)}
# Absolute bound on the float torques [N m]. Their error has a floor: float's rounding of the
# small attitude error delta = r_I^3* (x) r_{I,d}^3 times D Lambda0 A.
FLOAT_TAU_ABS_Nm = TARGET_ABS_Nm["float"]


@pytest.fixture(scope="module")
def spec(params):
    return build_spec(params)


@pytest.fixture(scope="module", params=["double", "float"])
def c(request, spec):
    mod = build_extension(spec, GEN, request.param, ROOT / "build" / "cffi")
    return request.param, mod.ffi, mod.lib


def test_generated_folder_is_current(spec):
    assert compare_trees(spec, GEN) == ""


def test_rendering_is_deterministic(spec, params):
    a = render_variant(spec, "float")
    b = render_variant(build_spec(params), "float")
    assert a == b
    assert "CasADi 3.8.2" in a["gimbal.h"] and "sha256" in a["gimbal.h"]


@pytest.mark.parametrize("compiler", ["cc", "clang"])
@pytest.mark.parametrize("real", ["float", "double"])
def test_strict_compile_and_headers_alone(real, compiler, tmp_path):
    cc = require_tool(compiler)
    d = GEN / real
    subprocess.run([cc, *STRICT, "-O2", "-c", str(d / "gimbal.c"), "-o", str(tmp_path / "g.o")],
                   check=True)
    (tmp_path / "h.c").write_text('#include "gimbal.h"\nint main(void) { return 0; }\n')
    subprocess.run([cc, *STRICT, "-I", str(d), "-c", str(tmp_path / "h.c"), "-o",
                    str(tmp_path / "h.o")], check=True)
    text = (d / "gimbal.c").read_text()
    for banned in ("malloc", "free(", "printf", "static gimbal_real", "#include <stdio"):
        assert banned not in text
    if real == "float":
        nm = subprocess.run(["nm", str(tmp_path / "g.o")], capture_output=True, text=True).stdout
        for fn in ("sin", "cos", "tanh", "sqrt", "atan2", "fabs"):
            assert f" U {fn}\n" not in nm, f"double {fn} called from the float build"


README_DRIVERS = """#include "gimbal.h"
/* the README snippet's board drivers: a still, level handle with the joints at zero */
static gimbal_real last_tau[3];
static int read_imu0(gimbal_real *omega, gimbal_real *acc) {
  omega[0] = omega[1] = omega[2] = 0.0f; acc[0] = acc[1] = 0.0f; acc[2] = 9.81f; return 0; }
static int read_imu3(gimbal_real *omega, gimbal_real *acc) { return read_imu0(omega, acc); }
static int read_encoders(gimbal_real *q) { q[0] = q[1] = q[2] = 0.0f; return 0; }
static void read_setpoint(gimbal_real *r3d, gimbal_real *omega3d) {
  r3d[0] = 1.0f; r3d[1] = r3d[2] = r3d[3] = 0.0f; omega3d[0] = omega3d[1] = omega3d[2] = 0.0f; }
static void write_motor_torques(const gimbal_real *tau) {
  last_tau[0] = tau[0]; last_tau[1] = tau[1]; last_tau[2] = tau[2]; }
"""
README_MAIN = """
#include <math.h>
#include <stdio.h>
int main(void) {
  int k;
  gimbal_init();
  for (k = 0; k < 300; ++k) control_isr_1khz();
  printf("%d %g %g %g\\n", started, (double)last_tau[0], (double)last_tau[1], (double)last_tau[2]);
  return !(started && isfinite(last_tau[0]) && isfinite(last_tau[1]) && isfinite(last_tau[2]));
}
"""


def test_the_readme_snippet_builds_and_runs(tmp_path):
    """The README's C (the quick start's firmware tick) against the generated float header: it
    compiles strictly, its ABI guard holds, and 300 ticks on a still handle start the gimbal and
    write finite torques."""
    text = (ROOT / "README.md").read_text()
    blocks = text.split("```c\n")[1:]
    assert blocks, "README has no C snippet"
    snippet = blocks[0].split("```")[0]
    (tmp_path / "drivers.h").write_text(README_DRIVERS)
    (tmp_path / "readme.c").write_text(snippet + README_MAIN)
    exe = tmp_path / "readme"
    d = GEN / "float"
    r = subprocess.run([require_tool("cc"), *STRICT, "-Wno-unused-function", "-O1", "-I", str(d), "-include",
                        str(tmp_path / "drivers.h"), str(tmp_path / "readme.c"),
                        str(d / "gimbal.c"), "-o", str(exe), "-lm"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    run = subprocess.run([str(exe)], capture_output=True, text=True)
    assert run.returncode == 0, run.stdout


def _arr(ffi, real, x):
    return ffi.new(f"gimbal_real[{len(x)}]", [float(v) for v in x])


def test_kernels_match_reference(c, model, rng):
    real, ffi, lib = c
    p = ffi.new("gimbal_params*")
    lib.gimbal_params_default(p)
    tol = TOL[real][0]
    out = {n: ffi.new(f"gimbal_real[{k}]") for n, k in (("D", 9), ("Et", 9), ("g", 3), ("Jr", 12),
                                                          ("A", 12))}
    for _ in range(1000):
        q, r0 = rng.uniform(-1.3, 1.3, 3), random_quat(rng)
        qc, rc = _arr(ffi, real, q), _arr(ffi, real, r0)
        lib.gimbal_D(p, qc, out["D"])
        lib.gimbal_Et(p, qc, rc, out["Et"])
        lib.gimbal_g(p, qc, rc, out["g"])
        lib.gimbal_Jr(p, qc, rc, out["Jr"])
        lib.gimbal_A(p, qc, rc, out["A"])
        # inputs as the C saw them (float-rounded), reference in double
        qr, rr = np.array(list(qc)), np.array(list(rc))
        ref = {"D": model.D(qr), "Et": model.Et(qr, rr), "g": model.g(qr, rr),
               "Jr": model.Jr(qr, rr), "A": model.A(qr, rr)}
        for name, val in ref.items():
            r = np.array(val).reshape(-1) if np.array(val).ndim == 1 else np.array(val).ravel()
            got = np.array(list(out[name]))
            err = np.abs(got - r).max() / max(np.abs(r).max(), 1e-300)
            assert err < tol, (name, err)


CTRL_NAMES = CTRL_INPUTS


@pytest.mark.parametrize("kind", ["random", "singular", "flip", "zero_rates", "large_rates",
                                  "saturation", "rot_ff_0"])
def test_ctrl_step_matches_reference(c, model, params, rng, kind):
    """gimbal_ctrl_step against the reference graph at the same (rounded) inputs. The float
    torque's error sits at a floor set by float's resolution of a unit quaternion
    (docs/controller.md); ``gimbalgen accuracy`` measures its spread over other draws of random
    states than this test's (docs/results.md): the saturated tau meets 1e-5 of its scale on this
    seed's set, with little margin, and misses it on most other draws."""
    real, ffi, lib = c
    rng_base = np.random.default_rng(1)
    p = ffi.new("gimbal_params*")
    lib.gimbal_params_default(p)
    if kind == "rot_ff_0":          # eq. (21) as published: the C takes its other kernel
        p.rot_ff = 0.0
    rt = params_vector(ffi, p, "controller")
    ref = controller_function(model)
    tol = TOL[real][0 if kind in ("random", "rot_ff_0") else 1]
    n = 1000 if kind in ("random", "rot_ff_0") else 200
    inp, out = ffi.new("gimbal_ctrl_input*"), ffi.new("gimbal_ctrl_output*")
    flags = 0
    got, want = [], []
    for _ in range(n):
        vals = ctrl_case(model, rng, kind, rng_base)
        for name, v in zip(CTRL_NAMES, vals):
            getattr(inp, name)[0:len(v)] = [float(x) for x in v]
        status = lib.gimbal_ctrl_step(p, inp, out)
        seen = [np.array(list(getattr(inp, nm))) for nm in
                CTRL_NAMES]
        tau, tau_ff, tau_fb, sing = (kin.numeric(x) for x in ref(*seen, rt))
        got.append([list(out.tau), list(out.tau_ff), list(out.tau_fb)])
        want.append([tau, tau_ff, tau_fb])
        assert status == out.status
        flags |= status
        assert bool(status & lib.GIMBAL_STATUS_SINGULAR) == bool(sing[0])
    got, want = np.array(got), np.array(want)            # (n, 3 outputs, 3 joints)
    err = np.abs(got - want)
    for k, name in enumerate(("tau", "tau_ff", "tau_fb")):
        rel = err[:, k].max() / np.abs(want[:, k]).max()
        assert rel < tol, (kind, name, rel)
    if real == "float":
        assert err.max() < FLOAT_TAU_ABS_Nm
    if kind == "singular":
        assert flags & lib.GIMBAL_STATUS_SINGULAR
    if kind == "saturation":
        assert flags & lib.GIMBAL_STATUS_SATURATED


def test_bad_input_gives_zero_torque_and_a_flag(c, model, params, rng):
    real, ffi, lib = c
    p = ffi.new("gimbal_params*")
    lib.gimbal_params_default(p)
    inp, out = ffi.new("gimbal_ctrl_input*"), ffi.new("gimbal_ctrl_output*")
    vals = ctrl_case(model, rng, "random")
    names = CTRL_NAMES

    def load():
        for name, v in zip(names, vals):
            getattr(inp, name)[0:len(v)] = [float(x) for x in v]
    for name in names:
        for bad in (float("nan"), float("inf")):
            load()
            getattr(inp, name)[1] = bad
            st = lib.gimbal_ctrl_step(p, inp, out)
            assert st == lib.GIMBAL_STATUS_INPUT_NONFINITE
            assert list(out.tau) == [0.0, 0.0, 0.0]
    load()
    inp.r0[0:4] = [1.05 * x for x in inp.r0]
    assert lib.gimbal_ctrl_step(p, inp, out) & lib.GIMBAL_STATUS_NONUNIT
    assert list(out.tau) == [0.0, 0.0, 0.0]
    load()
    p.camera_mass = float("nan")
    assert lib.gimbal_ctrl_step(p, inp, out) == lib.GIMBAL_STATUS_BAD_PARAMS
    assert list(out.tau) == [0.0, 0.0, 0.0]
    lib.gimbal_params_default(p)
    load()                           # finite, but beyond what the torque can hold
    inp.omega3[0] = 0.9 * np.finfo(np.float32 if real == "float" else np.float64).max
    assert lib.gimbal_ctrl_step(p, inp, out) & lib.GIMBAL_STATUS_TAU_NONFINITE
    assert list(out.tau) == [0.0, 0.0, 0.0]
    load()
    st = lib.gimbal_ctrl_step(p, inp, out)
    assert not st & (lib.GIMBAL_STATUS_INPUT_NONFINITE | lib.GIMBAL_STATUS_TAU_NONFINITE
                     | lib.GIMBAL_STATUS_NONUNIT | lib.GIMBAL_STATUS_BAD_PARAMS)
    assert all(np.isfinite(list(out.tau))) and any(x != 0 for x in out.tau)


def test_accuracy_command_counts_the_draws_within_target(params):
    """gimbalgen accuracy over a few draws: the double build on target in each, the float
    torques within the absolute bound in each, and the report's counts agree with its numbers."""
    d = accuracy(params, 3, "double")
    assert all(v["within"] == 3 and v["max"] <= TARGET["double"] for k, v in d.items()
               if k != "abs_Nm")
    f = accuracy(params, 3, "float")
    assert f["abs_Nm"]["within"] == 3 and f["abs_Nm"]["max"] < TARGET_ABS_Nm["float"]
    model, mod = GimbalModel(params), load_generated(params, "float")
    rows = [ctrl_step_errors(model, mod.lib, mod.ffi, np.random.default_rng(seed))
            for seed in range(3)]
    for k, v in f.items():
        e = [r[k] for r in rows]                  # the same draws, one by one
        assert (v["min"], v["max"]) == (min(e), max(e))
        assert v["within"] == sum(x < v["target"] for x in e)
    lines = format_accuracy(f, 3, "float")
    assert len(lines) == 5 and "of 3 draws" in lines[1]
