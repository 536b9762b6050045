"""Compile a CasADi Function to a shared library (for fast simulation) and load it back.

This is a build step for the Python side only (simulation speed); the firmware C of gimbalgen is
emitted by the code generator, not here. Libraries are cached by the hash of their C source, so a
second run costs nothing. :func:`compile_native` calls the same library through ctypes on
numpy buffers: CasADi's call converts every argument and result, which costs more than a
plant period does.
"""
from __future__ import annotations

import contextlib
import ctypes
import fcntl
import hashlib
import os
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

__all__ = ["compile_function", "compile_native", "Native", "cache_dir", "build_lock", "build_once"]


def cache_dir() -> Path:
    d = Path(os.environ.get("GIMBALGEN_CACHE", Path.home() / ".cache" / "gimbalgen"))
    d.mkdir(parents=True, exist_ok=True)
    return d


@contextlib.contextmanager
def build_lock(target: Path):
    """Held while ``target`` is built: concurrent processes (pytest-xdist's workers) wait for
    one build instead of each compiling the same library. Advisory (fcntl), released when the
    holder exits."""
    with open(target.with_name(target.name + ".lock"), "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def build_once(target: Path, build) -> Path:
    """``target``, made by ``build()`` unless it exists: under :func:`build_lock`, checked again
    once the lock is held, since another process may have built it meanwhile. ``build`` writes
    ``target`` by a rename, so that no process ever loads a partial file."""
    if not target.exists():
        with build_lock(target):
            if not target.exists():
                build()
    return target


def compile_function(f: ca.Function, opt: str = "-O2") -> ca.Function:
    """``f`` as a compiled external Function (same inputs and outputs)."""
    return ca.external(f.name(), str(_library(f, opt)))


def compile_native(f: ca.Function, opt: str = "-O2") -> "Native":
    """``f`` compiled, called on numpy arrays (:class:`Native`)."""
    return Native(f, _library(f, opt))


class Native:
    """A compiled Function called through ctypes: ``(arrays) -> tuple`` of its outputs, each a
    new 1-D float array of its dense entries (column-major, as ``np.array(DM).ravel(order='F')``
    of a column). The very library :func:`compile_function` loads, so the same bits. Not
    reentrant: one work buffer per object."""

    def __init__(self, f: ca.Function, so: Path):
        for i in range(f.n_in()):
            if not f.sparsity_in(i).is_dense():
                raise ValueError(f"{f.name()}: input {i} is sparse")
        self._lib = ctypes.CDLL(str(so))      # kept: the functions live as long as it does
        name = f.name()
        if hasattr(self._lib, f"{name}_alloc_mem"):
            raise ValueError(f"{name}: needs CasADi memory objects, which Native does not make")
        self._fn = getattr(self._lib, name)
        self._fn.restype = ctypes.c_int
        sizes = [ctypes.c_longlong() for _ in range(4)]
        getattr(self._lib, f"{name}_work")(*[ctypes.byref(v) for v in sizes])
        n_arg, n_res, n_iw, n_w = (v.value for v in sizes)
        if hasattr(self._lib, f"{name}_incref"):
            getattr(self._lib, f"{name}_incref")()
        self._in = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        self._res = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        sp = [f.sparsity_out(i) for i in range(f.n_out())]
        self._dense = [(s.numel(), None if s.is_dense() else np.array(s.find(), int))
                       for s in sp]
        self._iw = np.zeros(max(n_iw, 1), np.int64)
        self._w = np.zeros(max(n_w, 1))
        ptr = ctypes.c_void_p
        self._arg = (ptr * max(n_arg, 1))(*[a.ctypes.data for a in self._in])
        self._out = (ptr * max(n_res, 1))(*[r.ctypes.data for r in self._res])
        self._args = (self._arg, self._out, ptr(self._iw.ctypes.data),
                      ptr(self._w.ctypes.data), ctypes.c_int(0))

    def __call__(self, *args):
        for buf, a in zip(self._in, args, strict=True):
            buf[:] = np.ravel(a, order="F")
        if self._fn(*self._args) != 0:
            raise RuntimeError("the compiled function failed")
        out = []
        for r, (n, nz) in zip(self._res, self._dense):
            if nz is None:
                out.append(r.copy())
            else:
                d = np.zeros(n)
                d[nz] = r
                out.append(d)
        return tuple(out)


def _library(f: ca.Function, opt: str) -> Path:
    """The shared library of ``f``'s generated C, built once per content."""
    name = f.name()
    with tempfile.TemporaryDirectory() as tmp:
        cname = f"{name}.c"
        cg = ca.CodeGenerator(cname, {"with_header": False, "casadi_real": "double"})
        cg.add(f)
        cg.generate(tmp + os.sep)
        src = Path(tmp, cname).read_text()
        # no fused multiply-adds (gcc contracts a*b + c by default where the host has them)
        flags = [opt, "-ffp-contract=off"]
        key = hashlib.sha256((src + " ".join(flags) + ca.__version__).encode()).hexdigest()[:16]
        so = cache_dir() / f"{name}-{key}.so"
        build_once(so, lambda: _build(flags, Path(tmp, cname), so))
    return so


def _build(flags: list, c_file: Path, so: Path) -> None:
    cc = os.environ.get("CC", "cc")
    # built beside its final name and renamed: concurrent runs never load a partial file
    fd, tmp_so = tempfile.mkstemp(dir=so.parent, prefix=so.name + ".")
    os.close(fd)
    try:
        subprocess.run([cc, *flags, "-shared", "-fPIC", "-o", tmp_so, str(c_file), "-lm"],
                       check=True)
        os.replace(tmp_so, so)
    finally:
        if os.path.exists(tmp_so):
            os.remove(tmp_so)
