"""Command line: generate the C, simulate, benchmark, check accuracy, collect results."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from . import __version__
from .codegen import build_spec, compare_trees, write_tree
from .model import GimbalModel
from .params import ParamError, load_params
from .scenario import SCENARIOS, get_scenario
from .studies import accuracy, bench, paper, report


def _cmd_simulate(a) -> int:
    params = load_params(a.params)
    opts = paper.Options(tuple(a.variant or ()), a.controller, not a.no_integration_check,
                         a.estimator, a.seeds, a.offline_seeds, a.bandwidth, a.rotational_ff,
                         not a.no_plots)
    out = Path(a.out)
    paper.simulate(GimbalModel(params), get_scenario(a.scenario), opts, out)
    summary = json.loads((out / "summary.json").read_text())
    print("\n".join(report.format_summary(summary)))
    print(f"\nwrote {out / 'summary.json'} and {out / 'report.md'}")
    return 0


def _cmd_bench(a) -> int:
    res = bench.run_bench(load_params(a.params), Path(a.out), tuple(a.only or bench.PARTS))
    print("\n".join(report.format_bench(res)))
    print(f"wrote {a.out}")
    return 0


def _cmd_generate(a) -> int:
    t0 = time.perf_counter()
    spec = build_spec(load_params(a.params))
    reals = (a.real,) if a.real else ("float", "double")
    out = Path(a.out)
    if a.check:
        diff = compare_trees(spec, out, reals)
        if diff:
            sys.stdout.write(diff)
            print(f"gimbalgen: {out} is stale: run `gimbalgen generate`", file=sys.stderr)
            return 1
        print(f"{out} is up to date ({', '.join(reals)}; {time.perf_counter() - t0:.1f} s)")
        return 0
    files = write_tree(spec, out, reals)
    for f in files:
        print(f"wrote {f}")
    print(f"generated {len(files)} files in {time.perf_counter() - t0:.1f} s")
    return 0


def _cmd_accuracy(a) -> int:
    res = accuracy.accuracy(load_params(a.params), a.draws, a.real)
    print("\n".join(accuracy.format_accuracy(res, a.draws, a.real)))
    return 0


def _cmd_results(a) -> int:
    bad = [r for r in a.run if "=" not in r]
    if bad:
        raise ValueError(f"--run {bad[0]!r}: expected TITLE=DIR")
    runs = [tuple(r.split("=", 1)) for r in a.run]
    path = report.write_results(Path(a.out), runs, Path(a.bench) if a.bench else None)
    print(f"wrote {path}")
    return 0


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="gimbalgen", description=__doc__)
    ap.add_argument("--version", action="version", version=f"gimbalgen {__version__}")
    sub = ap.add_subparsers(dest="cmd", required=True)
    par = dict(help="parameter TOML (default: the packaged prototype)")
    g = sub.add_parser("generate", help="emit the C controller and estimator into generated/")
    g.add_argument("--params", **par)
    g.add_argument("--real", choices=("float", "double"), help="only this precision")
    g.add_argument("--out", default="generated")
    g.add_argument("--check", action="store_true",
                   help="regenerate into a temporary folder; fail with a diff if --out differs")
    g.set_defaults(func=_cmd_generate)
    s = sub.add_parser("simulate", help="closed-loop simulation of a scenario, with report")
    s.add_argument("--params", **par)
    s.add_argument("--scenario", default="paper", choices=tuple(SCENARIOS))
    s.add_argument("--out", default="out")
    s.add_argument("--variant", action="append", help="only this variant (repeatable)")
    s.add_argument("--controller", default="python", choices=paper.CONTROLLERS,
                   help="reference graph, or the generated C in the loop (SIL)")
    s.add_argument("--estimator", default="ideal", choices=("ideal", "mekf"),
                   help="mekf: also the closed loop with simulated sensors and the MEKF")
    s.add_argument("--seeds", type=int, default=0, metavar="N",
                   help="with --estimator mekf: also over sensor seeds 1..N (Monte Carlo)")
    s.add_argument("--bandwidth", type=float, metavar="HZ",
                   help="with --estimator mekf: feedback gains for this bandwidth (zeta 0.8) "
                        "set at run time, variant proposed_mekf_<HZ>hz")
    s.add_argument("--offline-seeds", type=int, default=0, metavar="N",
                   help="with --estimator mekf: both IMUs against IMU0 only on sensor seeds 1..N "
                        "of the same motion (offline, paired)")
    s.add_argument("--rotational-ff", type=float, metavar="W",
                   help="with --estimator mekf: weight of the handle-rotation feedforward set at "
                        "run time (0: eq. 21 as published), variant proposed_mekf_rotff<W>")
    s.add_argument("--no-plots", action="store_true")
    s.add_argument("--no-integration-check", action="store_true")
    s.set_defaults(func=_cmd_simulate)
    b = sub.add_parser("bench", help="cost figures: simulation, generation, host, Cortex-M4F")
    b.add_argument("--params", **par)
    b.add_argument("--out", default="out/bench.json")
    b.add_argument("--only", action="append", choices=bench.PARTS)
    b.set_defaults(func=_cmd_bench)
    c = sub.add_parser("accuracy", help="generated controller vs reference over random draws")
    c.add_argument("--params", **par)
    c.add_argument("--draws", type=int, default=8)
    c.add_argument("--real", choices=("float", "double"), default="float")
    c.set_defaults(func=_cmd_accuracy)
    r = sub.add_parser("results", help="write docs/results.md from simulate and bench outputs")
    r.add_argument("--run", action="append", default=[], metavar="TITLE=DIR",
                   help="a section from DIR/summary.json (repeatable, in order)")
    r.add_argument("--bench", metavar="FILE", help="bench.json")
    r.add_argument("--out", default="docs/results.md")
    r.set_defaults(func=_cmd_results)
    return ap


def main(argv=None) -> int:
    a = _parser().parse_args(argv)
    try:
        return a.func(a)
    except (ParamError, ValueError) as e:     # ParamError is a ValueError naming the key
        print(f"gimbalgen: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
