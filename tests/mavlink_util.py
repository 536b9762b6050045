"""Shared by the MAVLink tests: gimbalgen.studies.mavlink_dev's builders, and the paths."""
from pathlib import Path

from gimbalgen.studies.mavlink_dev import (build_cffi, build_device, client, common_xml,  # noqa: F401
                                           device_cdef, mavgen)

ROOT = Path(__file__).resolve().parents[1]
FW = ROOT / "firmware_c"
GEN = ROOT / "generated" / "float"
