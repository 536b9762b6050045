"""The paper scenario's report: summary.json, Figs. 4-7 as PNG, and report.md."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from . import kinematics as kin
from .model import GimbalModel
from .params import Params
from .scenario import Scenario
from .sim import SimResult, paper_variants, run_closed_loop, run_closed_loop_c

__all__ = ["simulate_paper", "write_plots", "PAPER_FIGURES"]

# What the paper reports (section 4) for the same comparisons, for the README/report table.
PAPER_FIGURES = {
    "proposed": "+-0.3 deg (Fig. 5c)",
    "proposed_literal_gains": "(the paper's gains; its result is the row above)",
    "no_feedforward": "\"drastically increased\" (Fig. 7a)",
    "conventional_feedback": "clearly worse, even at 20x Lambda1 (Fig. 7b)",
    "camera_error_10pct": "about +-1 deg",
    "proposed_rotational_ff": "(our extension, docs/controller.md)",
    "rotational_ff_camera_error_10pct": "(our extension, with the camera error above)",
    "proposed_mekf": "(issue 4: alpha, beta within +-0.3 deg)",
}


CONTROLLERS = ("python", "c-float", "c-double")
AX = ("alpha", "beta", "gamma")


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
    sil = {}
    results, timing = {}, {}
    for name, spec in specs.items():
        t0 = time.perf_counter()
        ref = run_closed_loop(model, scenario, spec)
        if controller != "python" and tuple(spec.weights) == (1.0, 1.0, 0.0, 0.0):
            results[name] = run_closed_loop_c(model, scenario, spec, controller[2:])
            d = np.rad2deg(np.abs(results[name].log["err_abg"] - ref.log["err_abg"]))
            sil[name] = {"max_abs_diff_vs_reference_deg": dict(zip(AX, map(float, d.max(0)))),
                         "status_flags_seen": int(np.bitwise_or.reduce(
                             results[name].log["status"]))}
        else:
            results[name] = ref
        timing[name] = time.perf_counter() - t0
    summary = {
        "scenario": scenario.name,
        "duration_s": scenario.duration,
        "Ts_s": model.params.controller.Ts,
        "variants": {n: dict(r.summary(), description=specs[n].description)
                     for n, r in results.items()},
        "wall_time_s": {n: round(t, 3) for n, t in timing.items()},
        "controller": controller,
    }
    if sil:
        summary["sil"] = sil
    if integration_check and "proposed" in specs:
        # The same run with 4x finer RK4 sub-steps (0.05 ms): the difference bounds the error.
        fine = run_closed_loop(model, scenario, specs["proposed"], n_sub=20)
        d = np.rad2deg(np.abs(fine.log["err_abg"] - results["proposed"].log["err_abg"]))
        summary["integration_check"] = {
            "rk4_substep_s": [model.params.controller.Ts / 5, model.params.controller.Ts / 20],
            "max_abs_diff_error_deg": float(d.max()),
            "max_abs_diff_q_rad": float(np.abs(fine.log["q"] - results["proposed"].log["q"]).max())}
    return summary, results


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def write_plots(out: Path, scenario: Scenario, results: dict[str, SimResult]) -> list[str]:
    plt = _plt()
    out.mkdir(parents=True, exist_ok=True)
    files = []
    deg = np.rad2deg

    def save(fig, name):
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        files.append(name)

    P = results["proposed"].log
    t = P["t"]
    # Fig. 4: inputs.
    base = [scenario.base(tt) for tt in t[::10]]
    ang = np.array([kin.numeric(scenario.angles(tt)) for tt in t[::10]])
    pos = np.array([kin.numeric(b[3]) for b in base])
    acc = np.array([kin.numeric(b[5]) for b in base])
    w3d = np.array([kin.numeric(scenario.omega3d(tt)) for tt in t[::10]])
    fig, ax = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for i, n in enumerate(("phi", "theta", "psi")):
        ax[0].plot(t[::10], deg(ang[:, i]), label=n)
    ax[0].set_ylabel("base angles [deg]")
    for i, n in enumerate("xyz"):
        ax[1].plot(t[::10], pos[:, i] * 100, label=f"p_{n}")
        ax[2].plot(t[::10], acc[:, i], label=f"ddp_{n}")
        ax[3].plot(t[::10], deg(w3d[:, i]), label=f"omega3d_{n}")
    ax[1].set_ylabel("base position [cm]")
    ax[2].set_ylabel("base accel. [m/s^2]")
    ax[3].set_ylabel("desired rate [deg/s]")
    ax[3].set_xlabel("t [s]")
    for a in ax:
        a.legend(loc="upper right", fontsize=7)
        a.grid(alpha=.3)
    fig.suptitle("Fig. 4: simulation inputs")
    save(fig, "fig4_inputs.png")

    # Fig. 5: q, e_r, angle errors, rate errors (proposed).
    fig, ax = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for i in range(3):
        ax[0].plot(t, deg(P["q"][:, i]), label=f"q{i + 1}")
        ax[2].plot(t, deg(P["err_abg"][:, i]), label=AX[i])
        ax[3].plot(t, deg(P["rate_err"][:, i]), label="xyz"[i])
    for i in range(4):
        ax[1].plot(t, P["e_r"][:, i], label=f"e_r{i}")
    ax[0].set_ylabel("q [deg]")
    ax[1].set_ylabel("e_r [-]")
    ax[2].set_ylabel("angle error [deg]")
    ax[3].set_ylabel("omega3d - omega3 [deg/s]")
    ax[3].set_xlabel("t [s]")
    for a in ax:
        a.legend(loc="upper right", fontsize=7)
        a.grid(alpha=.3)
    fig.suptitle("Fig. 5: proposed controller")
    save(fig, "fig5_proposed.png")

    # Fig. 6: torques.
    fig, ax = plt.subplots(5, 1, figsize=(8, 10), sharex=True)
    for k, (key, lab) in enumerate([("tau", "tau_a"), ("tau_e", "tau_e"), ("tau_g", "tau_g"),
                                    ("tau_f", "tau_f"), ("tau_fb", "tau_fb")]):
        for i in range(3):
            ax[k].plot(t, P[key][:, i], label=f"{lab},{i + 1}")
        ax[k].set_ylabel(f"{lab} [N m]")
        ax[k].legend(loc="upper right", fontsize=7)
        ax[k].grid(alpha=.3)
    ax[-1].set_xlabel("t [s]")
    fig.suptitle("Fig. 6: control input and its parts (proposed)")
    save(fig, "fig6_torques.png")

    # Fig. 7: the comparison laws (and the rest of the variants).
    others = [n for n in results if n != "proposed"]
    if not others:
        return files
    fig, ax = plt.subplots(len(others), 1, figsize=(8, 2.4 * len(others)), sharex=True,
                           squeeze=False)
    for a, n in zip(ax[:, 0], others):
        L = results[n].log
        for i in range(3):
            a.plot(L["t"], deg(L["err_abg"][:, i]), label=AX[i])
        a.set_ylabel("error [deg]")
        a.set_title(n, fontsize=9)
        a.legend(loc="upper right", fontsize=7)
        a.grid(alpha=.3)
    ax[-1, 0].set_xlabel("t [s]")
    fig.suptitle("Fig. 7: comparison laws")
    save(fig, "fig7_comparison.png")
    return files


def write_report(out: Path, summary: dict, files: list[str], params: Params) -> Path:
    lines = ["# gimbalgen: paper scenario report", "",
             f"Parameters: `{params.source}`. Scenario `{summary['scenario']}`, "
             f"{summary['duration_s']:g} s, Ts = {summary['Ts_s'] * 1e3:g} ms.", "",
             "| variant | max abs error alpha / beta / gamma [deg] | RMS [deg] | max abs tau [N m] "
             "| paper |", "|---|---|---|---|---|"]
    for n, v in summary["variants"].items():
        m, r = v["max_abs_error_deg"], v["rms_error_deg"]
        lines.append(f"| {n} | {m['alpha']:.3f} / {m['beta']:.3f} / {m['gamma']:.3f} | "
                     f"{r['alpha']:.3f} / {r['beta']:.3f} / {r['gamma']:.3f} | "
                     + " / ".join(f"{x:.2f}" for x in v["max_abs_tau_Nm"])
                     + f" | {PAPER_FIGURES.get(n, '')} |")
    if "integration_check" in summary:
        ic = summary["integration_check"]
        lines += ["", f"Integration error: RK4 with {ic['rk4_substep_s'][0] * 1e3:g} ms against "
                      f"{ic['rk4_substep_s'][1] * 1e3:g} ms sub-steps differs by at most "
                      f"{ic['max_abs_diff_error_deg']:.2e} deg in the angle errors."]
    if "estimators" in summary:
        lines += ["", "| estimator (r_I^0) | horizontal RMS [deg] | horizontal max [deg] | "
                      "vertical drift [deg/min] |", "|---|---|---|---|"]
        for n, v in summary["estimators"].items():
            lines.append(f"| {n} | {v['horizontal_rms_deg']:.3f} | {v['horizontal_max_deg']:.3f} | "
                         f"{v['vertical_drift_deg_per_min']:+.2f} |")
        for n, pm in summary["variants"].items():
            if n.startswith("proposed_mekf"):
                lines += ["", f"{n} jitter above 1 Hz [deg]: " + ", ".join(
                    f"{k} {x:.3f}" for k, x in pm["jitter_rms_deg"].items())
                    + f"; gamma drift {pm['gamma_drift_deg_per_min']:+.2f} deg/min"]
    if "monte_carlo" in summary:
        mc = summary["monte_carlo"]
        lines += ["", f"Over sensor seeds {mc['seeds'][0]}..{mc['seeds'][-1]} (each a power-up "
                      "with its own turn-on biases and noise), mean / max:", "",
                  "| estimator (r_I^0) | horizontal RMS [deg] | horizontal max [deg] | "
                  "abs vertical drift [deg/min] |", "|---|---|---|---|"]
        for n, v in mc["estimators"].items():
            lines.append(f"| {n} | " + " | ".join(
                f"{v[k]['mean']:.3f} / {v[k]['max']:.3f}" for k in
                ("horizontal_rms_deg", "horizontal_max_deg", "vertical_drift_deg_per_min")) + " |")
        c = mc["proposed_mekf"]
        lines += ["", "| proposed_mekf | alpha | beta | gamma |", "|---|---|---|---|"]
        for k in ("max_abs_error_deg", "jitter_rms_deg"):
            lines.append(f"| {k} | " + " | ".join(f"{c[k][a]['mean']:.3f} / {c[k][a]['max']:.3f}"
                                                  for a in ("alpha", "beta", "gamma")) + " |")
        lines.append(f"\nMEKF horizontal RMS below the IMU0-only filter's in "
                     f"{mc['mekf_beats_imu0_only_horizontal_rms']} seeds.")
    if "offline_monte_carlo" in summary:
        om = summary["offline_monte_carlo"]
        lines += ["", f"Both IMUs against IMU0 only on {om['n_seeds']} power-ups of the same "
                      "motion (offline, double), mean and paired difference (IMU0 only minus "
                      "both, with its standard error):", "",
                  "| metric | both IMUs | IMU0 only | difference | both better in |",
                  "|---|---|---|---|---|"]
        for k, v in om["metrics"].items():
            lines.append(f"| {k} | {v['mekf_mean']:.3f} | {v['imu0_only_mean']:.3f} | "
                         f"{v['paired_diff_mean']:+.4f} ± {v['paired_diff_se']:.4f} | "
                         f"{v['mekf_better']}/{om['n_seeds']} |")
    lines += [""] + [f"![{f}]({f})" for f in files]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def offline_comparison(model: GimbalModel, run, seeds) -> dict:
    """The two-IMU MEKF against the same filter on IMU0 alone over many power-ups of one motion
    (estsim.offline_monte_carlo): per metric (|drift| for the drift) the means, the paired
    difference IMU0-only minus both with its standard error, and on how many seeds both win."""
    from .estsim import offline_monte_carlo
    mc = offline_monte_carlo(model, run, seeds)
    out = {}
    for k in ("horizontal_rms_deg", "horizontal_max_deg", "vertical_drift_deg_per_min"):
        a = np.abs([r[k] for r in mc["mekf"]])
        b = np.abs([r[k] for r in mc["mekf_imu0_only"]])
        d = b - a
        out[k] = {"mekf_mean": float(a.mean()), "imu0_only_mean": float(b.mean()),
                  "paired_diff_mean": float(d.mean()),
                  "paired_diff_se": float(d.std(ddof=1) / np.sqrt(len(d))),
                  "mekf_better": int((a < b).sum())}
    return {"n_seeds": len(list(seeds)), "seeds": [int(s) for s in seeds], "metrics": out}


def summary_to_json(summary: dict, path: Path) -> None:
    path.write_text(json.dumps(summary, indent=2) + "\n")


def simulate_estimators(model: GimbalModel, scenario: Scenario, real: str = "float",
                        seed: int | None = None, bandwidth_hz: float | None = None,
                        rotational_ff: float | None = None) -> dict:
    """Issue 4: the closed loop with everything real and the three estimators on its sensors.

    Returns {"proposed_mekf": {...}, "estimators": {...}, "series": {...} (for the plots)}."""
    from .estsim import (bandwidth_gains, estimator_errors, mahony, run_closed_loop_mekf,
                         run_mekf_offline, summarise_camera)
    from .mekf import IMU0_ONLY, valid_mask
    gains = None if bandwidth_hz is None else bandwidth_gains(bandwidth_hz)
    run = run_closed_loop_mekf(model, scenario, real, seed=seed, gains=gains,
                               rot_ff=rotational_ff)
    r_imu0 = run_mekf_offline(model, run.sensors, valid_mask(IMU0_ONLY), real)
    r_mah = mahony(run.sensors, model.params.controller.Ts, model.params.gravity)
    est = {"mekf": estimator_errors(run.t, run.r0_true, run.r0_est),
           "mekf_imu0_only": estimator_errors(run.t, run.r0_true, r_imu0),
           "mahony_imu0": estimator_errors(run.t, run.r0_true, r_mah)}
    gain_txt = ("the tuned gains" if bandwidth_hz is None else
                f"gains for {bandwidth_hz:g} Hz, zeta 0.8, set at run time")
    w_rot = (model.params.controller.rotational_feedforward if rotational_ff is None
             else rotational_ff)
    gain_txt += (", eq. (21) as published" if w_rot == 0 else
                 f", handle-rotation feedforward weight {w_rot:g}")
    cam = dict(summarise_camera(run), description=f"sensors -> generated MEKF ({real}) -> "
               f"generated controller ({gain_txt}) -> plant; errors from the start of the motion")
    return {"proposed_mekf": cam, "estimators": est,
            "series": {"run": run, "r0": {"mekf": run.r0_est, "mekf_imu0_only": r_imu0,
                                          "mahony_imu0": r_mah}}}


def monte_carlo_estimators(model: GimbalModel, scenario: Scenario, seeds, real: str = "float",
                           bandwidth_hz: float | None = None,
                           rotational_ff: float | None = None) -> dict:
    """simulate_estimators over sensor seeds (turn-on biases, noise): one seed is one power-up.

    Returns {"seeds": [...], "per_seed": [...], "proposed_mekf": {metric: {angle: {mean, max}}},
    "estimators": {name: {metric: {mean, max}}}}, with |drift| for the drifts."""
    per = []
    for sd in seeds:
        r = simulate_estimators(model, scenario, real, seed=sd, bandwidth_hz=bandwidth_hz,
                                rotational_ff=rotational_ff)
        per.append({"seed": sd, "proposed_mekf": r["proposed_mekf"], "estimators": r["estimators"]})

    def stats(vals):
        v = np.abs(np.array(vals, float))
        return {"mean": float(v.mean()), "max": float(v.max())}
    cam = {}
    for key in ("max_abs_error_deg", "jitter_rms_deg"):
        cam[key] = {a: stats([p["proposed_mekf"][key][a] for p in per])
                    for a in ("alpha", "beta", "gamma")}
    cam["gamma_drift_deg_per_min"] = stats([p["proposed_mekf"]["gamma_drift_deg_per_min"]
                                            for p in per])
    est = {n: {k: stats([p["estimators"][n][k] for p in per]) for k in per[0]["estimators"][n]}
           for n in per[0]["estimators"]}
    better = sum(p["estimators"]["mekf"]["horizontal_rms_deg"]
                 < p["estimators"]["mekf_imu0_only"]["horizontal_rms_deg"] for p in per)
    return {"seeds": list(seeds), "per_seed": per, "proposed_mekf": cam, "estimators": est,
            "mekf_beats_imu0_only_horizontal_rms": f"{better}/{len(per)}"}


def write_estimator_plot(out: Path, series: dict) -> str:
    from .estsim import attitude_error_inertial
    plt = _plt()
    run = series["run"]
    fig, ax = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for k, (name, r0) in enumerate(series["r0"].items()):
        e = np.rad2deg(attitude_error_inertial(run.r0_true, r0))
        ax[k].plot(run.t, e[:, 0], label="about x_I")
        ax[k].plot(run.t, e[:, 1], label="about y_I")
        ax[k].plot(run.t, e[:, 2], label="about z_I (vertical)")
        ax[k].set_ylabel("error [deg]")
        ax[k].set_title(f"estimate of r_I^0: {name}", fontsize=9)
        if name == "mahony_imu0":
            ax[k].set_ylim(-6, 6)
        else:
            ax[k].set_ylim(-0.6, 0.6)
    for i in range(3):
        ax[3].plot(run.t, np.rad2deg(run.err_abg[:, i]), label=AX[i])
    ax[3].set_ylabel("camera error [deg]")
    ax[3].set_title("camera attitude error, proposed_mekf (everything real)", fontsize=9)
    ax[3].set_xlabel("t [s] (handle still until 0)")
    for a in ax:
        a.legend(loc="upper right", fontsize=7)
        a.grid(alpha=.3)
        a.axvline(0, color="k", lw=0.5)
    fig.tight_layout()
    fig.savefig(out / "fig8_estimators.png", dpi=110)
    plt.close(fig)
    return "fig8_estimators.png"
