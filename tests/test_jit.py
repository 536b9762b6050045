"""The simulation's compiled CasADi functions: gimbalgen.jit.Native (ctypes on numpy buffers)
gives the bits of CasADi's own call of the same library, sparse outputs scattered dense; the
per-sample sensor rotation on floats gives the bits of the rows' numpy path; concurrent builds of
one library compile it once."""
import os
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

from gimbalgen import sensors
from gimbalgen.jit import compile_function, compile_native


def _function():
    x, t, m = ca.SX.sym("x", 3), ca.SX.sym("t"), ca.SX.sym("m", 2, 2)
    # a structural zero in the first output, a matrix in and out
    return ca.Function("gg_test_native", [x, t, m],
                       [ca.vertcat(ca.sin(x[0]) * t, 0, x[2] / t), x * 2 + m[1, 0],
                        m @ m.T * ca.cos(t)])


def test_native_gives_casadis_bits():
    f = _function()
    ext, nat = compile_function(f), compile_native(f)
    rng = np.random.default_rng(3)
    for _ in range(50):
        x, t, m = rng.normal(size=3), float(rng.uniform(0.1, 2)), rng.normal(size=(2, 2))
        want = [np.array(v).ravel(order="F") for v in ext(x, t, m)]
        got = nat(x, t, m)
        assert len(got) == 3 and all(g.ndim == 1 for g in got)
        for w, g in zip(want, got):
            assert np.array_equal(w, g)
        assert got[0][1] == 0.0
    a = nat(x, t, m)
    a[0][:] = np.nan                                  # a result is the caller's, not a buffer
    assert np.isfinite(nat(x, t, m)[0]).all()


def test_native_refuses_a_wrong_number_of_arguments():
    nat = compile_native(_function())
    with pytest.raises(ValueError):
        nat(np.zeros(3), 1.0)


def test_rotate_back_one_sample_is_the_rows_bits():
    rng = np.random.default_rng(4)
    r = rng.normal(size=(200, 4))
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    x = rng.normal(size=3)
    rows = sensors._rotate_back(r, x)
    one = np.array([sensors._rotate_back(ri, x) for ri in r])
    assert np.array_equal(rows, one)
    w, v = r[:, :1], r[:, 1:]
    ref = x - 2 * w * np.cross(v, x) + 2 * np.cross(v, np.cross(v, x))
    assert np.array_equal(rows, ref)                  # np.cross's operations, in its order


def test_rotate_back_broadcasts_rows_of_vectors():
    rng = np.random.default_rng(5)
    r = rng.normal(size=4)
    r /= np.linalg.norm(r)
    x = rng.normal(size=(3, 3))                       # three vectors, one quaternion
    got = sensors._rotate_back(r, x)
    assert np.array_equal(got, np.array([sensors._rotate_back(r, xi) for xi in x]))


def test_concurrent_builds_of_one_library_compile_it_once(tmp_path):
    """Processes that need the same library at once (pytest-xdist's workers) wait for one
    build: the compiler runs once, and every process loads the library."""
    log = tmp_path / "cc.log"
    cc = tmp_path / "cc"
    cc.write_text(f"#!/bin/sh\necho run >> {log}\nsleep 1\nexec cc \"$@\"\n")
    cc.chmod(0o755)
    code = ("import casadi as ca; from gimbalgen.jit import compile_native; "
            "x = ca.SX.sym('x'); f = compile_native(ca.Function('gg_test_lock', [x], [x * 3])); "
            "assert f(2.0)[0][0] == 6.0")
    env = dict(os.environ, CC=str(cc), GIMBALGEN_CACHE=str(tmp_path / "cache"))
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env) for _ in range(3)]
    assert [p.wait(timeout=120) for p in procs] == [0, 0, 0]
    assert log.read_text().splitlines() == ["run"]
