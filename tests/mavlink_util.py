"""Shared by the MAVLink tests: the C headers from the pinned pymavlink's mavgen, and the
device (firmware_c/mavlink/gimbal_mav.c) with the generated float C as a cffi module."""
from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import cffi

from gimbalgen import load_params
from gimbalgen.codegen.cffi_build import cdef_text
from gimbalgen.codegen.spec import build_spec

ROOT = Path(__file__).resolve().parents[1]
FW = ROOT / "firmware_c"
GEN = ROOT / "generated" / "float"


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
    text = re.sub(r"/\*.*?\*/", "", (FW / "mavlink" / "gimbal_mav.h").read_text(), flags=re.S)
    defines = re.findall(r"^#define (GIMBAL_MAV_\w+)[ \t]+\S", text, re.M)
    body = "\n".join(ln for ln in text.splitlines() if not ln.lstrip().startswith("#"))
    body = re.sub(r"\[GIMBAL_MAV_\w+\]", "[...]", body)
    return body + "".join(f"\n#define {d} ..." for d in defines) + "\n"


def build_cffi(tmp: Path, name: str, cdef: str, include: str, sources: list, include_dirs: list):
    """A cffi module of these C sources (C99, -O2, the MAVLink headers of ``tmp``), imported."""
    headers = mavgen(tmp / "mavlink")
    ffi = cffi.FFI()
    ffi.cdef(cdef)
    ffi.set_source(name, include, sources=[str(s) for s in sources],
                   include_dirs=[str(d) for d in include_dirs],
                   extra_compile_args=["-std=c99", "-O2", "-isystem", str(headers),
                                       "-DMAVLINK_NO_CONVERSION_HELPERS"], libraries=["m"])
    so = ffi.compile(tmpdir=str(tmp))
    spec = importlib.util.spec_from_file_location(name, so)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.ffi, mod.lib


def build_device(tmp: Path):
    """(ffi, lib): the device and the generated float C."""
    return build_cffi(tmp, "_gimbal_mav", cdef_text(build_spec(load_params()), "float")
                      + device_cdef(), '#include "gimbal.h"\n#include "gimbal_mav.h"\n',
                      [GEN / "gimbal.c", FW / "mavlink" / "gimbal_mav.c"],
                      [GEN, FW / "mavlink"])


def client(system: int = 1, component: int = 1):
    """pymavlink's MAVLink 2 codec as the gimbal manager (packs and parses bytes)."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common
    mav = common.MAVLink(None, srcSystem=system, srcComponent=component)
    mav.robust_parsing = True
    return common, mav
