"""The report's figures as PNG: Figs. 4-7 of the paper for the paper scenario, and the
estimators' errors of the run with everything real."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")          # files only, no display
import matplotlib.pyplot as plt  # noqa: E402

import numpy as np  # noqa: E402

from .. import kinematics as kin  # noqa: E402
from ..scenario import Scenario  # noqa: E402
from ..sim import SimResult  # noqa: E402
from .metrics import ANGLES, attitude_error_inertial  # noqa: E402

__all__ = ["paper_figures", "estimator_figure"]

deg = np.rad2deg


def _save(fig, out: Path, name: str) -> str:
    for a in fig.axes:
        a.legend(loc="upper right", fontsize=7)
        a.grid(alpha=.3)
    fig.tight_layout()
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name


def fig4_inputs(out: Path, scenario: Scenario, t: np.ndarray) -> str:
    """Fig. 4: the base motion and the desired camera rate."""
    ts = t[::10]
    base = [scenario.base(tt) for tt in ts]
    ang = np.array([kin.numeric(scenario.angles(tt)) for tt in ts])
    pos = np.array([kin.numeric(b[3]) for b in base])
    acc = np.array([kin.numeric(b[5]) for b in base])
    w3d = np.array([kin.numeric(scenario.omega3d(tt)) for tt in ts])
    fig, ax = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for i, n in enumerate(("phi", "theta", "psi")):
        ax[0].plot(ts, deg(ang[:, i]), label=n)
    for i, n in enumerate("xyz"):
        ax[1].plot(ts, pos[:, i] * 100, label=f"p_{n}")
        ax[2].plot(ts, acc[:, i], label=f"ddp_{n}")
        ax[3].plot(ts, deg(w3d[:, i]), label=f"omega3d_{n}")
    for a, lab in zip(ax, ("base angles [deg]", "base position [cm]", "base accel. [m/s^2]",
                           "desired rate [deg/s]")):
        a.set_ylabel(lab)
    ax[3].set_xlabel("t [s]")
    fig.suptitle("Fig. 4: simulation inputs")
    return _save(fig, out, "fig4_inputs.png")


def fig5_proposed(out: Path, P: dict) -> str:
    """Fig. 5: q, e_r, the angle and rate errors of the proposed law."""
    t = P["t"]
    fig, ax = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for i in range(3):
        ax[0].plot(t, deg(P["q"][:, i]), label=f"q{i + 1}")
        ax[2].plot(t, deg(P["err_abg"][:, i]), label=ANGLES[i])
        ax[3].plot(t, deg(P["rate_err"][:, i]), label="xyz"[i])
    for i in range(4):
        ax[1].plot(t, P["e_r"][:, i], label=f"e_r{i}")
    for a, lab in zip(ax, ("q [deg]", "e_r [-]", "angle error [deg]",
                           "omega3d - omega3 [deg/s]")):
        a.set_ylabel(lab)
    ax[3].set_xlabel("t [s]")
    fig.suptitle("Fig. 5: proposed controller")
    return _save(fig, out, "fig5_proposed.png")


def fig6_torques(out: Path, P: dict) -> str:
    """Fig. 6: the control input and its parts (proposed)."""
    parts = [("tau", "tau_a"), ("tau_e", "tau_e"), ("tau_g", "tau_g"), ("tau_f", "tau_f"),
             ("tau_fb", "tau_fb")]
    fig, ax = plt.subplots(len(parts), 1, figsize=(8, 10), sharex=True)
    for a, (key, lab) in zip(ax, parts):
        for i in range(3):
            a.plot(P["t"], P[key][:, i], label=f"{lab},{i + 1}")
        a.set_ylabel(f"{lab} [N m]")
    ax[-1].set_xlabel("t [s]")
    fig.suptitle("Fig. 6: control input and its parts (proposed)")
    return _save(fig, out, "fig6_torques.png")


def fig7_comparison(out: Path, results: dict[str, SimResult]) -> str:
    """Fig. 7: the angle errors of the comparison laws and the other variants."""
    others = [n for n in results if n != "proposed"]
    fig, ax = plt.subplots(len(others), 1, figsize=(8, 2.4 * len(others)), sharex=True,
                           squeeze=False)
    for a, n in zip(ax[:, 0], others):
        L = results[n].log
        for i in range(3):
            a.plot(L["t"], deg(L["err_abg"][:, i]), label=ANGLES[i])
        a.set_ylabel("error [deg]")
        a.set_title(n, fontsize=9)
    ax[-1, 0].set_xlabel("t [s]")
    fig.suptitle("Fig. 7: comparison laws")
    return _save(fig, out, "fig7_comparison.png")


def paper_figures(out: Path, scenario: Scenario, results: dict[str, SimResult]) -> list[str]:
    """Figs. 4-6 of the proposed run, and Fig. 7 when there are other variants."""
    P = results["proposed"].log
    files = [fig4_inputs(out, scenario, P["t"]), fig5_proposed(out, P), fig6_torques(out, P)]
    if len(results) > 1:
        files.append(fig7_comparison(out, results))
    return files


def estimator_figure(out: Path, series: dict) -> str:
    """Fig. 8: the error of each estimate of r_I^0, and the camera's error, everything real."""
    run = series["run"]
    fig, ax = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for a, (name, r0) in zip(ax, series["r0"].items()):
        e = deg(attitude_error_inertial(run.r0_true, r0))
        for i, lab in enumerate(("about x_I", "about y_I", "about z_I (vertical)")):
            a.plot(run.t, e[:, i], label=lab)
        a.set_ylabel("error [deg]")
        a.set_title(f"estimate of r_I^0: {name}", fontsize=9)
        a.set_ylim(*((-6, 6) if name == "mahony_imu0" else (-0.6, 0.6)))
    for i in range(3):
        ax[3].plot(run.t, deg(run.err_abg[:, i]), label=ANGLES[i])
    ax[3].set_ylabel("camera error [deg]")
    ax[3].set_title("camera attitude error, proposed_mekf (everything real)", fontsize=9)
    ax[3].set_xlabel("t [s] (handle still until 0)")
    for a in ax:
        a.axvline(0, color="k", lw=0.5)
    return _save(fig, out, "fig8_estimators.png")
