"""``make bench``: every cost figure the README quotes, measured in one run.

* simulation: wall time of the 10 s paper scenario (full plant, compiled closed loop);
* code generation: wall time of ``gimbalgen generate`` for both precisions;
* host: ns per ``gimbal_ctrl_step`` in a C loop against one call of the CasADi Function;
* Cortex-M4F: instructions per ``gimbal_ctrl_step`` (emulated), flash, RAM and stack.
"""
from __future__ import annotations

import json
import os
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["run_bench"]

ROOT = Path(__file__).resolve().parents[1]
FW = ROOT / "firmware_c"


def _sim(params) -> dict:
    from .model import GimbalModel
    from .scenario import get_scenario
    from .sim import paper_variants, run_closed_loop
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


def _generate(params_path) -> dict:
    from .codegen import build_spec, write_tree
    from .params import load_params
    t0 = time.perf_counter()
    spec = build_spec(load_params(params_path))
    with tempfile.TemporaryDirectory() as tmp:
        write_tree(spec, Path(tmp))
    return {"both_variants_s": round(time.perf_counter() - t0, 3)}


def _make(*targets: str) -> None:
    subprocess.run(["make", "-s", "-C", str(FW), *targets], check=True,
                   stdout=subprocess.DEVNULL)


def _host(params) -> dict:
    from .controller import controller_function, runtime_vector
    from .model import GimbalModel
    _make("host")
    out = subprocess.run([str(FW / "build" / "host" / "bench_host"), "2000000"],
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
    from .bench_m4 import bench_ctrl_step, bench_step, image_sizes, linked_bytes
    _make("m4")
    elf = FW / "build" / "m4" / "gimbal_fw.elf"
    ctrl = bench_ctrl_step(elf)
    su = (FW / "build" / "m4" / "gimbal.su").read_text().splitlines()
    stack_su = {line.split("\t")[0].rsplit(":", 1)[-1]: int(line.split("\t")[1]) for line in su}
    return {"gimbal_ctrl_step": ctrl,
            "gimbal_ctrl_step_rot_ff_0": bench_ctrl_step(elf, rot_ff=0.0),
            **bench_step(elf),
            "linked_bytes": linked_bytes(FW / "build" / "m4" / "gimbal_fw.map"),
            "image_bytes": image_sizes(elf),
            "fstack_usage_bytes": stack_su}


def run_bench(params_path=None, out: Path | None = None, parts=("sim", "generate", "host", "m4")
              ) -> dict:
    from .params import load_params
    params = load_params(params_path)
    res = {}
    if "sim" in parts:
        res["simulation"] = _sim(params)
    if "generate" in parts:
        res["generate"] = _generate(params_path)
    if "host" in parts:
        res["host"] = _host(params)
    if "m4" in parts:
        res["cortex_m4f"] = _m4()
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(res, indent=2) + "\n")
    return res


def print_bench(res: dict) -> None:
    if "simulation" in res:
        s = res["simulation"]
        print(f"simulation: paper scenario, {s['steps']} controller steps, full plant: "
              f"best {s['best_s']:.3f} s, median {s['median_s']:.3f} s (first run "
              f"{s['first_run_s']:.2f} s incl. build/cache load)")
    if "generate" in res:
        print(f"generate: both variants in {res['generate']['both_variants_s']:.2f} s")
    if "host" in res:
        h = res["host"]
        print(f"host: gimbal_ctrl_step (float C) {h['c_float_ns_per_step']:.0f} ns/step; CasADi "
              f"Function call {h['casadi_function_ns_per_call']:.0f} ns; ratio {h['ratio']:.0f}x")
    if "cortex_m4f" in res:
        m = res["cortex_m4f"]
        c = m["gimbal_ctrl_step"]
        i = c["instructions"]
        for fn in ("gimbal_mekf_step", "gimbal_step"):
            c2 = m[fn]
            i2 = c2["instructions"]
            print(f"cortex-m4f: {fn} {i2['mean']:.0f} instructions per tick mean, worst tick "
                  f"{i2['max']} (min {i2['min']}, {c2['n_ticks']} ticks); stack "
                  f"{c2['stack_bytes_max']} B measured")
        lk, img = m["linked_bytes"], m["image_bytes"]
        print(f"cortex-m4f: gimbal_ctrl_step {i['mean']:.0f} instructions mean (min {i['min']}, "
              f"max {i['max']}, {c['n_states']} paper-scenario states); stack "
              f"{c['stack_bytes_max']} B measured (-fstack-usage: gimbal_ctrl_step "
              f"{m['fstack_usage_bytes'].get('gimbal_ctrl_step', '?')} B, libm not included)")
        i0 = m["gimbal_ctrl_step_rot_ff_0"]["instructions"]
        print(f"cortex-m4f: gimbal_ctrl_step with rot_ff = 0 (eq. 21 as published) "
              f"{i0['mean']:.0f} instructions mean (min {i0['min']}, max {i0['max']})")
        ctl, lm = lk.get("controller", {}), lk.get("libm", {})
        print(f"cortex-m4f: generated C (controller + MEKF) flash {ctl.get('flash', 0)} B, static RAM "
              f"{ctl.get('ram', 0)} B; newlib libm {lm.get('flash', 0)} B flash; whole image "
              f"text {img['text']} B, data {img['data']} B, bss {img['bss']} B (8 KiB stack)")
    if os.environ.get("GIMBALGEN_BENCH_VERBOSE"):
        print(json.dumps(res, indent=2))
