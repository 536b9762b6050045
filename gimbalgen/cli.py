"""Command line: ``gimbalgen simulate`` (and more as the toolchain grows)."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from .params import ParamError, load_params


def _cmd_simulate(a) -> int:
    from .model import GimbalModel
    from .report import simulate_paper, summary_to_json, write_plots, write_report
    from .scenario import get_scenario
    params = load_params(a.params)
    model = GimbalModel(params)
    scenario = get_scenario(a.scenario)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    summary, results = simulate_paper(model, scenario, a.variant or None,
                                      integration_check=not a.no_integration_check,
                                      controller=a.controller)
    files = [] if a.no_plots or "proposed" not in results else write_plots(out, scenario, results)
    if a.estimator == "mekf":
        from .report import simulate_estimators, write_estimator_plot
        res = simulate_estimators(model, scenario, bandwidth_hz=a.bandwidth,
                                  rotational_ff=a.rotational_ff)
        name = "proposed_mekf" + ("" if a.bandwidth is None else f"_{a.bandwidth:g}hz") + (
            "" if a.rotational_ff is None else f"_rotff{a.rotational_ff:g}")
        summary["variants"][name] = res["proposed_mekf"]
        summary["estimators"] = res["estimators"]
        if not a.no_plots:
            files.append(write_estimator_plot(out, res["series"]))
        if a.seeds:
            from .report import monte_carlo_estimators
            summary["monte_carlo"] = monte_carlo_estimators(model, scenario,
                                                            range(1, a.seeds + 1),
                                                            bandwidth_hz=a.bandwidth,
                                                            rotational_ff=a.rotational_ff)
        if a.offline_seeds:
            from .report import offline_comparison
            summary["offline_monte_carlo"] = offline_comparison(
                model, res["series"]["run"], range(1, a.offline_seeds + 1))
    summary_to_json(summary, out / "summary.json")
    report = write_report(out, summary, files, params)
    for n, v in summary["variants"].items():
        m = v["max_abs_error_deg"]
        print(f"{n:32s} max |error| alpha {m['alpha']:7.3f}  beta {m['beta']:7.3f}  "
              f"gamma {m['gamma']:7.3f} deg")
    for n, v in summary.get("estimators", {}).items():
        print(f"estimator {n:16s} horizontal RMS {v['horizontal_rms_deg']:.3f} deg, max "
              f"{v['horizontal_max_deg']:.3f} deg, vertical drift "
              f"{v['vertical_drift_deg_per_min']:+.2f} deg/min")
    for n, v in summary["variants"].items():
        if n.startswith("proposed_mekf"):
            print(f"{n} jitter above 1 Hz " + "  ".join(
                f"{k} {x:.3f}" for k, x in v["jitter_rms_deg"].items())
                + f" deg; gamma drift {v['gamma_drift_deg_per_min']:+.2f} deg/min")
    if "monte_carlo" in summary:
        mc = summary["monte_carlo"]
        print(f"over sensor seeds {mc['seeds'][0]}..{mc['seeds'][-1]} (mean / max):")
        for n, v in mc["estimators"].items():
            print(f"  estimator {n:14s} horizontal RMS {v['horizontal_rms_deg']['mean']:.3f} / "
                  f"{v['horizontal_rms_deg']['max']:.3f}, max {v['horizontal_max_deg']['mean']:.3f}"
                  f" / {v['horizontal_max_deg']['max']:.3f} deg, |drift| "
                  f"{v['vertical_drift_deg_per_min']['mean']:.2f} / "
                  f"{v['vertical_drift_deg_per_min']['max']:.2f} deg/min")
        c = mc["proposed_mekf"]
        print("  proposed_mekf max |error| " + "  ".join(
            f"{k} {x['mean']:.3f} / {x['max']:.3f}" for k, x in c["max_abs_error_deg"].items())
            + " deg; jitter " + "  ".join(f"{k} {x['mean']:.3f} / {x['max']:.3f}"
                                         for k, x in c["jitter_rms_deg"].items()) + " deg")
    if "offline_monte_carlo" in summary:
        om = summary["offline_monte_carlo"]
        print(f"both IMUs vs IMU0 only, {om['n_seeds']} power-ups offline (mean both / IMU0 only,"
              " both better in):")
        for k, v in om["metrics"].items():
            print(f"  {k:28s} {v['mekf_mean']:.3f} / {v['imu0_only_mean']:.3f}, "
                  f"{v['mekf_better']}/{om['n_seeds']}")
    for n, v in summary.get("sil", {}).items():
        d = v["max_abs_diff_vs_reference_deg"]
        print(f"{n:24s} {a.controller} vs Python reference: max |diff| "
              + "  ".join(f"{k} {x:.1e}" for k, x in d.items()) + " deg")
    print(f"wrote {out / 'summary.json'} and {report}")
    return 0


def _cmd_bench(a) -> int:
    from .bench import print_bench, run_bench
    parts = tuple(a.only) if a.only else ("sim", "generate", "host", "m4")
    res = run_bench(a.params, Path(a.out), parts)
    print_bench(res)
    print(f"wrote {a.out}")
    return 0


def _cmd_generate(a) -> int:
    from .codegen import build_spec, compare_trees, write_tree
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
    from .accuracy import main as accuracy
    accuracy(a.draws, a.real)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="gimbalgen", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("simulate", help="closed-loop simulation of a scenario, with report")
    s.add_argument("--params", help="parameter TOML (default: the packaged prototype)")
    s.add_argument("--scenario", default="paper")
    s.add_argument("--out", default="out")
    s.add_argument("--variant", action="append", help="only this variant (repeatable)")
    s.add_argument("--controller", default="python", choices=("python", "c-float", "c-double"),
                   help="reference graph, or the generated C in the loop (SIL)")
    s.add_argument("--estimator", default="ideal", choices=("ideal", "mekf"),
                   help="mekf: also run the closed loop with simulated sensors and the MEKF")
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
    g = sub.add_parser("generate", help="emit the C controller into generated/")
    g.add_argument("--params", help="parameter TOML (default: the packaged prototype)")
    g.add_argument("--real", choices=("float", "double"), help="only this precision")
    g.add_argument("--out", default="generated")
    g.add_argument("--check", action="store_true",
                   help="regenerate into a temporary folder; fail with a diff if --out differs")
    g.set_defaults(func=_cmd_generate)
    b = sub.add_parser("bench", help="cost figures: simulation, generation, host, Cortex-M4F")
    b.add_argument("--params")
    b.add_argument("--out", default="out/bench.json")
    b.add_argument("--only", action="append", choices=("sim", "generate", "host", "m4"))
    b.set_defaults(func=_cmd_bench)
    c = sub.add_parser("accuracy", help="generated controller vs reference over random draws")
    c.add_argument("--draws", type=int, default=8)
    c.add_argument("--real", choices=("float", "double"), default="float")
    c.set_defaults(func=_cmd_accuracy)
    a = ap.parse_args(argv)
    try:
        return a.func(a)
    except ParamError as e:
        print(f"gimbalgen: error: {e}", file=sys.stderr)
        return 2
    except ValueError as e:
        print(f"gimbalgen: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
