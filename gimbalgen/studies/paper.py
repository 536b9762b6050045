"""The paper scenario study (section 4): every variant in the closed loop, the generated C in the
loop against the reference, the integration check, and with ``estimator="mekf"`` the closed loop
with everything real and the estimator comparisons. :func:`simulate` writes summary.json, the
figures and report.md, and returns the summary that the CLI prints."""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..model import GimbalModel
from ..scenario import Scenario
from ..sil import run_closed_loop_c
from ..sim import SimResult, run_closed_loop
from . import estimators, plots, report
from .metrics import ANGLES
from .variants import paper_variants

__all__ = ["CONTROLLERS", "MEKF_VARIANT", "Options", "mekf_variant", "simulate_paper", "simulate"]

CONTROLLERS = ("python", "c-float", "c-double")
MEKF_VARIANT = "proposed_mekf"      # the everything-real row of --estimator mekf


@dataclass(frozen=True)
class Options:
    variants: tuple[str, ...] = ()           # only these (default: all)
    controller: str = "python"               # or the generated C in the loop: c-float, c-double
    integration_check: bool = True
    estimator: str = "ideal"                 # "mekf": also everything real
    seeds: int = 0                           # closed loops over sensor seeds 1..N
    offline_seeds: int = 0                   # both IMUs vs IMU0 only over power-ups 1..N
    bandwidth_hz: float | None = None        # feedback gains for this bandwidth at run time
    rotational_ff: float | None = None       # rot_ff at run time
    plots: bool = True


def _sil_check(model, scenario, spec, ref: SimResult, real: str):
    res = run_closed_loop_c(model, scenario, spec, real)
    d = np.rad2deg(np.abs(res.log["err_abg"] - ref.log["err_abg"]))
    return res, {"max_abs_diff_vs_reference_deg": dict(zip(ANGLES, map(float, d.max(0)))),
                 "status_flags_seen": int(np.bitwise_or.reduce(res.log["status"]))}


def simulate_paper(model: GimbalModel, scenario: Scenario, variants=None,
                   integration_check: bool = True, controller: str = "python"
                   ) -> tuple[dict, dict[str, SimResult]]:
    """Run every variant; returns (summary dict, results).

    ``controller`` "c-float"/"c-double" puts the generated C in the loop (software in the loop)
    for the variants that are the proposed law, and compares each with the Python reference."""
    if controller not in CONTROLLERS:
        raise ValueError(f"unknown controller {controller!r} (known: {', '.join(CONTROLLERS)})")
    specs = paper_variants(model.params)
    if variants:
        specs = {k: v for k, v in specs.items() if k in variants}
    sil, results, timing = {}, {}, {}
    for name, spec in specs.items():
        t0 = time.perf_counter()
        results[name] = run_closed_loop(model, scenario, spec)
        if controller != "python" and spec.is_proposed:
            results[name], sil[name] = _sil_check(model, scenario, spec, results[name],
                                                  controller[2:])
        timing[name] = time.perf_counter() - t0
    Ts = model.params.controller.Ts
    summary = {"scenario": scenario.name, "duration_s": scenario.duration, "Ts_s": Ts,
               "variants": {n: dict(r.summary(), description=specs[n].description)
                            for n, r in results.items()},
               "wall_time_s": {n: round(t, 3) for n, t in timing.items()},
               "controller": controller}
    if sil:
        summary["sil"] = sil
    if integration_check and "proposed" in specs:
        # The same run with 4x finer RK4 sub-steps: the difference bounds the error.
        fine = run_closed_loop(model, scenario, specs["proposed"], n_sub=20)
        d = np.rad2deg(np.abs(fine.log["err_abg"] - results["proposed"].log["err_abg"]))
        summary["integration_check"] = {
            "rk4_substep_s": [Ts / 5, Ts / 20], "max_abs_diff_error_deg": float(d.max()),
            "max_abs_diff_q_rad": float(np.abs(fine.log["q"]
                                               - results["proposed"].log["q"]).max())}
    return summary, results


def mekf_variant(bandwidth_hz: float | None = None, rotational_ff: float | None = None) -> str:
    """The name of the everything-real row, with what was set at run time."""
    return MEKF_VARIANT + ("" if bandwidth_hz is None else f"_{bandwidth_hz:g}hz") \
        + ("" if rotational_ff is None else f"_rotff{rotational_ff:g}")


def _estimator_study(model, scenario, opts: Options, summary: dict) -> dict:
    """Adds the everything-real runs to ``summary``; returns the series for the plots."""
    res = estimators.simulate_estimators(model, scenario, bandwidth_hz=opts.bandwidth_hz,
                                         rotational_ff=opts.rotational_ff)
    name = mekf_variant(opts.bandwidth_hz, opts.rotational_ff)
    summary["variants"][name] = res["proposed_mekf"]
    summary["estimators"] = res["estimators"]
    if opts.seeds:
        summary["monte_carlo"] = estimators.monte_carlo_estimators(
            model, scenario, range(1, opts.seeds + 1), bandwidth_hz=opts.bandwidth_hz,
            rotational_ff=opts.rotational_ff)
    if opts.offline_seeds:
        summary["offline_monte_carlo"] = estimators.offline_comparison(
            model, res["series"]["run"], range(1, opts.offline_seeds + 1))
    return res["series"]


def simulate(model: GimbalModel, scenario: Scenario, opts: Options, out: Path) -> dict:
    """The whole study into ``out``: summary.json, figures, report.md. ``out`` is created only
    once everything is computed, so that a run that fails leaves no empty folder."""
    summary, results = simulate_paper(model, scenario, opts.variants or None,
                                      opts.integration_check, opts.controller)
    series = (_estimator_study(model, scenario, opts, summary) if opts.estimator == "mekf"
              else None)
    out.mkdir(parents=True, exist_ok=True)
    files = (plots.paper_figures(out, scenario, results)
             if opts.plots and "proposed" in results else [])
    if series is not None and opts.plots:
        files.append(plots.estimator_figure(out, series))
    summary["parameters"] = model.params.source
    report.write_summary(out, summary, files)
    return summary
