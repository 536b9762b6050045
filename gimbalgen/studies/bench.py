"""``gimbalgen bench``: every cost figure, measured in one run (docs/results.md).

* simulation: wall time of the 10 s paper scenario (full plant, compiled closed loop);
* code generation: wall time of ``gimbalgen generate`` for both precisions;
* host: ns per ``gimbal_ctrl_step`` in a C loop against one call of the CasADi Function;
* Cortex-M4F: instructions per ``gimbal_ctrl_step`` (emulated), flash, RAM and stack.
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ..codegen import build_spec, write_tree
from ..controller import controller_function, runtime_vector
from ..model import GimbalModel
from ..params import Params
from ..scenario import get_scenario
from ..sim import run_closed_loop
from . import bench_m4
from .variants import paper_variants

__all__ = ["run_bench", "PARTS", "firmware_dir"]

PARTS = ("sim", "generate", "host", "m4")


def firmware_dir() -> Path:
    """firmware_c/ of the checkout this package runs from (the host and M4 parts build it)."""
    fw = Path(__file__).resolve().parents[2] / "firmware_c"
    if not (fw / "Makefile").is_file():
        raise ValueError("gimbalgen bench --only host/m4 needs a gimbalgen checkout "
                         f"(no firmware_c/ at {fw.parent})")
    return fw


def _sim(params: Params) -> dict:
    model = GimbalModel(params)
    sc = get_scenario("paper")
    spec = paper_variants(params)["proposed"]
    t0 = time.perf_counter()
    run_closed_loop(model, sc, spec)
    first = time.perf_counter() - t0
    runs = []
    for _ in range(5):
        t0 = time.perf_counter()
        run_closed_loop(model, sc, spec)
        runs.append(time.perf_counter() - t0)
    return {"first_run_s": round(first, 3), "best_s": round(min(runs), 3),
            "median_s": round(float(np.median(runs)), 3),
            "steps": int(round(sc.duration / params.controller.Ts))}


def _generate(params: Params) -> dict:
    t0 = time.perf_counter()
    spec = build_spec(params)
    with tempfile.TemporaryDirectory() as tmp:
        write_tree(spec, Path(tmp))
    return {"both_variants_s": round(time.perf_counter() - t0, 3)}


def _make(*targets: str) -> None:
    subprocess.run(["make", "-s", "-C", str(firmware_dir()), *targets, f"PYTHON={sys.executable}"],
                   check=True, stdout=subprocess.DEVNULL)


def _host(params: Params) -> dict:
    _make("host")
    out = subprocess.run([str(firmware_dir() / "build" / "host" / "bench_host"), "2000000"],
                         capture_output=True, text=True, check=True).stdout
    c_ns = float(out.strip())
    f = controller_function(GimbalModel(params))
    args = [np.array([0.1, -0.2, 0.3]), np.array([0.5, -0.4, 0.2]),
            np.array([0.7071068, 0, 0.7071068, 0]), np.array([9.81, 0.1, 0.2]),
            np.array([0.1, 0.2, -0.3]), np.array([0.7071068, 0.001, 0.7071068, 0.002]),
            np.array([0, 0.1, 0]), np.array([0.5, -1.0, 0.3]), np.array([5.0, -8.0, 3.0]),
            runtime_vector(params)]         # the inputs of firmware_c/host/bench_host.c
    n = 3000
    t0 = time.perf_counter()
    for _ in range(n):
        f(*args)
    py_ns = (time.perf_counter() - t0) / n * 1e9
    return {"c_float_ns_per_step": c_ns, "casadi_function_ns_per_call": round(py_ns, 1),
            "ratio": round(py_ns / c_ns, 1)}


def _m4() -> dict:
    _make("m4")
    build = firmware_dir() / "build" / "m4"
    elf = build / "gimbal_fw.elf"
    su = (build / "gimbal.su").read_text().splitlines()
    stack_su = {line.split("\t")[0].rsplit(":", 1)[-1]: int(line.split("\t")[1]) for line in su}
    return {"gimbal_ctrl_step": bench_m4.bench_ctrl_step(elf),
            "gimbal_ctrl_step_rot_ff_0": bench_m4.bench_ctrl_step(elf, rot_ff=0.0),
            **bench_m4.bench_step(elf),
            **bench_m4.bench_ident(elf),
            **bench_m4.bench_follow(elf),
            **bench_m4.bench_mavlink(elf),
            "mavlink_state_bytes": bench_m4.mavlink_ram(firmware_dir().parent / "generated" /
                                                        "float", firmware_dir(),
                                                        firmware_dir() / "build"),
            "linked_bytes": bench_m4.linked_bytes(build / "gimbal_fw.map"),
            "image_bytes": bench_m4.image_sizes(elf),
            "fstack_usage_bytes": stack_su}


def run_bench(params: Params, out: Path | None = None, parts=PARTS) -> dict:
    """The parts asked for (PARTS); written as JSON to ``out`` when given."""
    res = {}
    if "sim" in parts:
        res["simulation"] = _sim(params)
    if "generate" in parts:
        res["generate"] = _generate(params)
    if "host" in parts:
        res["host"] = _host(params)
    if "m4" in parts:
        res["cortex_m4f"] = _m4()
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(res, indent=2) + "\n")
    return res
