"""Compile a CasADi Function to a shared library (for fast simulation) and load it back.

This is a build step for the Python side only (simulation speed); the firmware C of gimbalgen is
emitted by the code generator, not here. Libraries are cached by the hash of their C source, so a
second run costs nothing.
"""
from __future__ import annotations

import hashlib
import os
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

__all__ = ["compile_function", "cache_dir"]


def cache_dir() -> Path:
    d = Path(os.environ.get("GIMBALGEN_CACHE", Path.home() / ".cache" / "gimbalgen"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def compile_function(f: ca.Function, opt: str = "-O2") -> ca.Function:
    """``f`` as a compiled external Function (same inputs and outputs)."""
    name = f.name()
    with tempfile.TemporaryDirectory() as tmp:
        cname = f"{name}.c"
        cg = ca.CodeGenerator(cname, {"with_header": False, "casadi_real": "double"})
        cg.add(f)
        cg.generate(tmp + os.sep)
        src = Path(tmp, cname).read_text()
        key = hashlib.sha256((src + opt + ca.__version__).encode()).hexdigest()[:16]
        so = cache_dir() / f"{name}-{key}.so"
        if not so.exists():
            cc = os.environ.get("CC", "cc")
            # built beside its final name and renamed: concurrent runs never load a partial file
            fd, tmp_so = tempfile.mkstemp(dir=so.parent, prefix=so.name + ".")
            os.close(fd)
            try:
                subprocess.run([cc, opt, "-shared", "-fPIC", "-o", tmp_so,
                                str(Path(tmp, cname)), "-lm"], check=True)
                os.replace(tmp_so, so)
            finally:
                if os.path.exists(tmp_so):
                    os.remove(tmp_so)
    return ca.external(name, str(so))
