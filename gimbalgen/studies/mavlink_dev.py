"""The MAVLink gimbal device of firmware_c (firmware_c/mavlink/gimbal_mav.c) on the host: its C
headers from the pinned pymavlink's mavgen, the device with the generated float C as a cffi
module, and pymavlink's codec as the gimbal manager (tests/test_mavlink*.py, and the MAVLink SIL
study). Needs a gimbalgen checkout and the development dependencies."""
from __future__ import annotations

import hashlib
import importlib.metadata
import importlib.util
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import cffi

from ..codegen.cffi_build import cdef_text, extension_tag
from ..codegen.spec import build_spec
from ..jit import build_once, cache_dir
from ..params import load_params
from .bench import firmware_dir

__all__ = ["common_xml", "mavgen", "device_cdef", "build_cffi", "build_device", "client"]


def common_xml() -> Path:
    import pymavlink
    return Path(pymavlink.__file__).parent / "dialects" / "v20" / "common.xml"


def mavgen(out: Path) -> Path:
    """The MAVLink 2 C headers of common.xml into ``out`` (as firmware_c/Makefile does)."""
    subprocess.run([sys.executable, "-m", "pymavlink.tools.mavgen", "--lang", "C",
                    "--wire-protocol", "2.0", "--output", str(out), str(common_xml())],
                   check=True, capture_output=True)
    return out


def device_cdef() -> str:
    """gimbal_mav.h as a cffi cdef: its typedefs and prototypes as written there (comments and
    preprocessor lines dropped, array sizes left to the compiler), its macros as constants."""
    text = re.sub(r"/\*.*?\*/", "", (firmware_dir() / "mavlink" / "gimbal_mav.h").read_text(),
                  flags=re.S)
    defines = re.findall(r"^#define (GIMBAL_MAV_\w+)[ \t]+\S", text, re.M)
    body = "\n".join(ln for ln in text.splitlines() if not ln.lstrip().startswith("#"))
    body = re.sub(r"\[GIMBAL_MAV_\w+\]", "[...]", body)
    return body + "".join(f"\n#define {d} ..." for d in defines) + "\n"


def build_cffi(tmp: Path, name: str, cdef: str, include: str, sources: list, include_dirs: list):
    """A cffi module of these C sources (C99, -O2, the pinned pymavlink's MAVLink headers),
    imported. Cached by content under the gimbalgen cache (the sources, every header of the
    include folders, the cdef, the flags, pymavlink's version and dialects, and
    :func:`~gimbalgen.codegen.cffi_build.extension_tag`): the test files and the MAVLink SIL
    study that build the same module build it once. ``tmp``: scratch."""
    flags = ["-std=c99", "-O2", "-DMAVLINK_NO_CONVERSION_HELPERS"]
    key = hashlib.sha256()
    for part in (cdef, include, *flags, importlib.metadata.version("pymavlink"),
                 extension_tag()):
        key.update(part.encode() + b"\0")
    for xml in sorted(common_xml().parent.glob("*.xml")):      # common.xml and what it includes
        key.update(xml.read_bytes())
    headers = (h for d in include_dirs for h in sorted(Path(d).glob("*.h")))
    for f in [*map(Path, sources), *headers]:
        key.update(str(f.name).encode() + b"\0" + f.read_bytes())
    full = f"{name}_{key.hexdigest()[:12]}"
    if full in sys.modules:
        return sys.modules[full].ffi, sys.modules[full].lib
    so = cache_dir() / f"{full}.so"

    def build():
        headers = mavgen(tmp / "mavlink")
        ffi = cffi.FFI()
        ffi.cdef(cdef)
        ffi.set_source(full, include, sources=[str(s) for s in sources],
                       include_dirs=[str(d) for d in include_dirs],
                       extra_compile_args=[*flags, "-isystem", str(headers)], libraries=["m"])
        with tempfile.TemporaryDirectory(dir=so.parent) as scratch:     # renamed into place
            os.replace(ffi.compile(tmpdir=scratch), so)

    build_once(so, build)
    spec = importlib.util.spec_from_file_location(full, so)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    sys.modules[full] = mod
    return mod.ffi, mod.lib


def build_device(tmp: Path):
    """(ffi, lib): the device and the generated float C."""
    fw = firmware_dir()
    gen = fw.parent / "generated" / "float"
    return build_cffi(tmp, "_gimbal_mav", cdef_text(build_spec(load_params()), "float")
                      + device_cdef(), '#include "gimbal.h"\n#include "gimbal_mav.h"\n',
                      [gen / "gimbal.c", fw / "mavlink" / "gimbal_mav.c"],
                      [gen, fw / "mavlink"])


def client(system: int = 1, component: int = 1):
    """pymavlink's MAVLink 2 codec as the gimbal manager (packs and parses bytes)."""
    # pymavlink is a development dependency ([dev]), like unicorn: imported where used
    from pymavlink.dialects.v20 import common
    mav = common.MAVLink(None, srcSystem=system, srcComponent=component)
    mav.robust_parsing = True
    return common, mav
