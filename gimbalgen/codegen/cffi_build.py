"""The generated C as a Python extension (cffi, API mode), for the tests and the simulations.

The cdef is made from :mod:`gimbalgen.abi` (structs, flags, entry points) and from the spec (the
public kernels), the same tables the header is rendered from; cffi's API mode then checks every
declaration against the real header with the C compiler. :func:`view` gives numpy views of the
structs with the dtypes of the same description.
"""
from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import os
import pickle
import sys
import tempfile
from pathlib import Path

import cffi
import numpy as np

from .. import abi
from ..jit import build_once, cache_dir
from .render import render_variant
from .spec import GenSpec, build_spec

__all__ = ["cdef_text", "build_extension", "extension_tag", "load_generated", "view", "reals",
           "real_dtype"]


def _struct(s: abi.Struct) -> str:
    body = "\n".join(f"  {f.c_type} {f.declarator};" for f in s.fields)
    return f"typedef struct {{\n{body}\n}} {s.name};"


def cdef_text(spec: GenSpec, real: str) -> str:
    """Everything gimbal.h declares for this spec, as a cffi cdef."""
    est = spec.has_estimator
    parts = [f"typedef {real} gimbal_real;", "#define GIMBALGEN_ABI_VERSION ...",
             "#define GIMBAL_TICK_HZ ...",
             "#define GIMBAL_STATUS_OK ...", "#define GIMBAL_BALANCE_N ..."]
    parts += [_struct(s) for s in abi.STRUCTS if est or not s.estimator]
    parts += [f"#define {f.name} ..." for g in abi.FLAG_GROUPS if est or not g.estimator
              for f in g.flags]
    if est:
        parts += ["#define GIMBAL_VALID_ALL ...", "#define GIMBAL_IDENT_N_BASE ..."]
    parts += [f.prototype for f in abi.FUNCTIONS if est or not f.estimator]
    parts += [f"void {k.name}({k.c_signature()});" for k in spec.kernels if k.public]
    return "\n".join(parts) + "\n"


def extension_tag() -> str:
    """What a cached cffi module also depends on besides its sources: the interpreter's
    extension ABI, cffi's version and the compiler the build would use (CC, CFLAGS)."""
    return "\0".join([importlib.machinery.EXTENSION_SUFFIXES[0], cffi.__version__,
                      os.environ.get("CC", ""), os.environ.get("CFLAGS", "")])


def build_extension(spec: GenSpec, gen_dir: Path, real: str, build_dir: Path,
                    opt: str = "-O2"):
    """Compile ``gen_dir/real/gimbal.c`` into a cffi module and import it (cached by content
    and :func:`extension_tag`)."""
    src_dir = (gen_dir / real).resolve()
    cdef = cdef_text(spec, real)
    key = hashlib.sha256((cdef + (src_dir / "gimbal.c").read_text()
                          + (src_dir / "gimbal.h").read_text() + opt
                          + extension_tag()).encode()).hexdigest()[:12]
    name = f"_gimbal_{real}_{key}"
    build_dir.mkdir(parents=True, exist_ok=True)
    if name in sys.modules:
        return sys.modules[name]
    so = build_dir / f"{name}.so"
    build_once(so, lambda: _build(name, cdef, src_dir, opt, build_dir, so))
    spec_ = importlib.util.spec_from_file_location(name, so)
    mod = importlib.util.module_from_spec(spec_)
    spec_.loader.exec_module(mod)
    sys.modules[name] = mod
    return mod


def _build(name: str, cdef: str, src_dir: Path, opt: str, build_dir: Path, so: Path) -> None:
    ffi = cffi.FFI()
    ffi.cdef(cdef)
    ffi.set_source(name, '#include "gimbal.h"', sources=[str(src_dir / "gimbal.c")],
                   include_dirs=[str(src_dir)],
                   extra_compile_args=["-std=c99", opt, "-Wall", "-Wextra", "-Werror",
                                       "-Wno-unused-parameter"],
                   libraries=["m"])
    # built aside and renamed into place: concurrent builders never see a partial library
    with tempfile.TemporaryDirectory(dir=build_dir) as tmp:
        os.replace(ffi.compile(tmpdir=tmp), so)


_LOADED: dict = {}      # (the parameters' content, real, cache) -> module, per process


def load_generated(params, real: str):
    """Render the C for ``params`` (``real`` precision), compile it with cffi and import it.

    The library is cached by the content of the rendered files under the gimbalgen cache; in
    the process, by the parameters' content too (rendering costs more than a short run)."""
    memo = (pickle.dumps(params), real, str(cache_dir()))
    if memo not in _LOADED:
        _LOADED[memo] = _load(params, real)
    return _LOADED[memo]


def _load(params, real: str):
    spec = build_spec(params)
    files = render_variant(spec, real)
    key = hashlib.sha256("".join(files[k] for k in sorted(files)).encode()).hexdigest()[:12]
    root = cache_dir() / "generated" / key
    d = root / real
    d.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        if not (d / name).exists():
            _write_atomic(d / name, text)
    return build_extension(spec, root, real, cache_dir() / "cffi")


def _write_atomic(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".")
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.replace(tmp, path)


def _real(ffi) -> str:
    return "float" if ffi.sizeof("gimbal_real") == 4 else "double"


def view(ffi, ptr, struct: str) -> np.ndarray:
    """A 0-d numpy view of the struct behind the cffi pointer ``ptr``, fields by name
    (``view(ffi, st, "gimbal_state")["P"]``), with the dtype of :mod:`gimbalgen.abi`."""
    dt = abi.struct(struct).dtype(_real(ffi))
    if ffi.sizeof(struct) != dt.itemsize:
        raise TypeError(f"{struct}: the library's size {ffi.sizeof(struct)} is not the "
                        f"description's {dt.itemsize}")
    return np.frombuffer(ffi.buffer(ptr), dtype=dt).reshape(())


def reals(ffi, ptr, struct: str) -> np.ndarray:
    """The struct's real fields as one flat view, in the order of its real vector."""
    return np.frombuffer(ffi.buffer(ptr), dtype=real_dtype(ffi),
                         count=abi.struct(struct).n_reals())


def real_dtype(ffi) -> type:
    """numpy's type of the library's gimbal_real."""
    return np.float32 if _real(ffi) == "float" else np.float64
