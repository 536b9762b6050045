"""The camera identification's acceptance (issue: identify the camera, docs/identification.md).

A camera whose true mass is 20 % above the parameter file's, its COG 30 % further out and its
inertia 30 % larger. Per shipped gimbal and sensor seed: the generated float routine
(gimbal_ident_*) on the full plant with simulated sensors, its base parameters against the
truth's. On the paper's gimbal, then, the paper scenario with everything real (simulated
sensors, the generated float MEKF and controller) with the controller's camera exact, as in the
file (un-identified) and as identified, with and without the handle-rotation feedforward.

    python -m gimbalgen.studies.identification --out out/identification/report.md
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from .. import abi
from ..controller import runtime_vector
from ..ident_tick import IdentReference
from ..balance import advise
from ..model import (CAMERA_PARAMETERS, N_CAMERA, GimbalModel, camera_from_parameters,
                     camera_parameters, camera_vector)
from ..params import Params, default_params_path, load_params
from ..runlog import sensors_of, torques_of
from ..scenario import get_scenario
from ..controller import PROPOSED
from ..sil import IdentC, run_closed_loop_c, run_closed_loop_mekf, run_identification
from ..sim import VariantSpec
from .metrics import ANGLES, summarise_camera

__all__ = ["true_camera", "identify_seeds", "scenario_comparison", "report", "main",
           "simulate_run", "fit_log", "camera_section"]

MASS_OFF, COG_OFF, INERTIA_OFF = 1.2, 1.3, 1.3
CAMERAS = ("exact", "file", "identified")


def true_camera(p: Params) -> Params:
    """The parameter file with the camera as it really is: mass +20 %, COG +30 %, inertia +30 %."""
    c = p.camera
    return p.with_camera(c.mass * MASS_OFF, c.com * COG_OFF, c.inertia * INERTIA_OFF)


def identify_seeds(p: Params, seeds, real: str = "float") -> dict:
    """The routine per seed: relative error of each base parameter (the first moments also as
    a COG in mm of the true mass), the status, and the identified camera vector."""
    pt = true_camera(p)
    base = IdentReference(GimbalModel(p)).base
    truth = base.beta(camera_parameters(pt))
    out = []
    model_t = GimbalModel(pt)
    k = abi.PARAMS.offset("camera_mass")
    d_true = advise(model_t, runtime_vector(pt)).d
    for sd in seeds:
        run = run_identification(model_t, IdentC(p, real), runtime_vector(p), seed=sd)
        cam = run.rt[k:k + N_CAMERA]
        # the balance advice from the camera found, and with the camera weighed (its true mass,
        # the first moments and inertia found), against the true camera's
        weighed = camera_parameters(pt.with_camera(cam[0], cam[1:4], _inertia(cam[4:10])))
        weighed[0] = pt.camera.mass
        rt_w = run.rt.copy()
        rt_w[k:k + N_CAMERA] = camera_from_parameters(weighed)
        bal = {"found": (advise(model_t, run.rt).d - d_true) * 1e3,
               "weighed": (advise(model_t, rt_w).d - d_true) * 1e3}
        rel = (run.beta - truth) / np.abs(truth)
        mm = [abs(run.beta[r] - truth[r]) / pt.camera.mass * 1e3
              for r, i in enumerate(base.independent) if 1 <= i <= 3]
        out.append({"seed": sd, "status": run.finish, "relative_error": rel.tolist(),
                    "cog_error_mm": mm, "std": run.std.tolist(), "camera": cam.tolist(),
                    "balance_error_mm": {n: v.tolist() for n, v in bal.items()}})
    names = [CAMERA_PARAMETERS[i] for i in base.independent]
    return {"names": names, "per_seed": out, "truth": truth.tolist(),
            "file": base.beta(camera_parameters(p)).tolist(), "advice_true_mm": (d_true * 1e3).tolist(),
            "adjustments": [a.name for a in p.balance]}


def _inertia(v):
    return np.array([[v[0], v[3], v[4]], [v[3], v[1], v[5]], [v[4], v[5], v[2]]])


def scenario_comparison(p: Params, ident: dict, real: str = "float") -> dict:
    """The paper scenario per seed of ``ident``, the camera exact, the file's, and the
    identified, with rot_ff 1 and 0: the largest alpha, beta, gamma errors [deg], everything
    real ("real") and with ideal sensors, the generated controller alone ("ideal")."""
    pt = true_camera(p)
    plant = GimbalModel(pt)
    sc = get_scenario("paper", pt.scenario)
    k = abi.PARAMS.offset("camera_mass")
    res = {"real": {}, "ideal": {}}
    for rot in (1.0, 0.0):
        for name in CAMERAS:
            real_rows, ideal_rows = [], []
            for s in ident["per_seed"]:
                cam = {"exact": camera_vector(pt), "file": camera_vector(p),
                       "identified": np.array(s["camera"])}[name]
                run = run_closed_loop_mekf(plant, sc, real, seed=s["seed"], rot_ff=rot,
                                           camera=cam)
                real_rows.append(summarise_camera(run)["max_abs_error_deg"])
                rt = runtime_vector(pt, rotational_ff=rot)
                rt[k:k + N_CAMERA] = cam
                sim = run_closed_loop_c(plant, sc, VariantSpec("proposed", PROPOSED, rt), real)
                ideal_rows.append(sim.summary()["max_abs_error_deg"])
            res["real"][f"rot_ff={rot:g}/{name}"] = real_rows
            res["ideal"][f"rot_ff={rot:g}/{name}"] = ideal_rows
    return res


def report(idents: dict, scen: dict) -> str:
    seeds = [s["seed"] for s in next(iter(idents.values()))["per_seed"]]
    lines = ["A camera 20 % heavier than the parameter file says, its COG 30 % further out and "
             "its inertia 30 % larger. The generated float routine (`gimbal_ident_*`) on the "
             f"full plant, simulated sensors; sensor seeds {seeds[0]}-{seeds[-1]}. Error: of "
             "each base parameter, relative to the truth (first moments also as a COG of the "
             "true mass).", "",
             "| gimbal | parameter | file | truth | worst error | mean std |",
             "|---|---|---|---|---|---|"]
    for g, r in idents.items():
        rel = np.abs(np.array([s["relative_error"] for s in r["per_seed"]]))
        std = np.array([s["std"] for s in r["per_seed"]])
        mm = np.array([s["cog_error_mm"] for s in r["per_seed"]])
        for j, n in enumerate(r["names"]):
            extra = (f" ({mm[:, ['mcx', 'mcy', 'mcz'].index(n)].max():.3f} mm of COG)"
                     if n in ("mcx", "mcy", "mcz") else "")
            lines.append(f"| {g} | {n} | {r['file'][j]:.5g} | {r['truth'][j]:.5g} | "
                         f"{100 * rel[:, j].max():.2f} %{extra} | {std[:, j].mean():.2g} |")
        ok = sum(bool(s["status"] & abi.flag("GIMBAL_IDENT_WRITTEN")) for s in r["per_seed"])
        lines.append(f"| {g} | written | | | {ok} of {len(r['per_seed'])} seeds | |")
    lines += ["", "The balance advice (gimbalgen.balance) from the camera found, against the "
              "true camera's: the worst error over the seeds per slide. Where the torques do not "
              "see the camera's mass (the paper's gimbal), the file's mass is used; \"weighed\": "
              "the true mass entered instead.", "",
              "| gimbal | slide | true advice [mm] | error [mm] | weighed [mm] |",
              "|---|---|---|---|---|"]
    for g, r in idents.items():
        fe = np.abs(np.array([s["balance_error_mm"]["found"] for s in r["per_seed"]]))
        we = np.abs(np.array([s["balance_error_mm"]["weighed"] for s in r["per_seed"]]))
        for j, n in enumerate(r["adjustments"]):
            lines.append(f"| {g} | {n} | {r['advice_true_mm'][j]:+.1f} | {fe[:, j].max():.2f} | "
                         f"{we[:, j].max():.2f} |")
    for kind, head in (("real", "everything real (simulated sensors, float MEKF and "
                                "controller)"),
                       ("ideal", "ideal sensors, the generated float controller alone (as in "
                                 "section 4 of the paper)")):
        lines += ["", f"The paper scenario on the paper's gimbal with that camera, {head}: the "
                  "largest camera errors, mean over the seeds (worst seed), by the camera the "
                  "controller is given, and the means' deviation from the exact camera's.", "",
                  "| feedforward | camera | alpha [deg] | beta [deg] | gamma [deg] | "
                  "means off the exact camera's |", "|---|---|---|---|---|---|"]
        for rot in ("1", "0"):
            ex = np.array([[r[a] for a in ANGLES] for r in scen[kind][f"rot_ff={rot}/exact"]])
            for name in CAMERAS:
                v = np.array([[r[a] for a in ANGLES] for r in scen[kind][f"rot_ff={rot}/{name}"]])
                dev = (v.mean(axis=0) - ex.mean(axis=0)) / ex.mean(axis=0)
                cells = " | ".join(f"{v[:, i].mean():.3f} ({v[:, i].max():.3f})"
                                   for i in range(3))
                lab = "rotational (rot_ff 1)" if rot == "1" else "as published (rot_ff 0)"
                devs = ", ".join(f"{100 * x:+.1f} %" for x in dev)
                lines.append(f"| {lab} | {name} | {cells} | {devs} |")
    return "\n".join(lines) + "\n"


def simulate_run(p: Params, seed: int | None = None, real: str = "float"):
    """`gimbalgen simulate --scenario identification`: the generated routine on the plant of
    ``p`` (its [camera] the true one and the routine's start), simulated sensors."""
    return run_identification(GimbalModel(p), IdentC(p, real), runtime_vector(p), seed=seed)


def fit_log(p: Params, log: dict):
    """`gimbalgen identify --log`: the routine's fit of a log of it (the Python reference, the
    log's torques): ((rt', beta, std, status), the base parameters) or (None with the flags of
    a start that failed)."""
    ref = IdentReference(GimbalModel(p), native=True)
    res, bad = ref.fit_log(sensors_of(log), log["valid"].astype(np.int64), torques_of(log),
                           runtime_vector(p))
    return (res if res is not None else bad), ref.base


def camera_section(p: Params, rt, beta, std, base, source: str) -> list[str]:
    """The identified [camera] as TOML lines, with the standard deviations."""
    k = abi.PARAMS.offset("camera_mass")
    c = np.asarray(rt[k:k + N_CAMERA], float)
    m = c[0]
    std_of = dict(zip(base.independent, std))
    sd_c = [std_of.get(i, np.nan) / m for i in (1, 2, 3)]
    J = _inertia(c[4:10])
    names = [CAMERA_PARAMETERS[i] for i in base.independent]
    mass_note = (f"std {std_of[0]:.2g}" if 0 in std_of
                 else f"kept from {Path(p.source).name}: the torques do not see it here")
    rows = ", ".join("[" + ", ".join(f"{x:.6g}" for x in r) + "]" for r in J)
    return [f"# identified by gimbalgen identify --log {source} (base parameters "
            f"{', '.join(names)}; standard deviations "
            f"{', '.join(f'{n} {s:.2g}' for n, s in zip(names, std))})",
            "[camera]",
            f"mass = {m:.6g}                       # kg, {mass_note}",
            f"com = [{', '.join(f'{x:.6g}' for x in c[1:4])}]   # m, std "
            f"{', '.join(f'{x:.2g}' for x in sd_c)}",
            f"inertia = [{rows}]   # kg m^2, about the COG, frame-3 axes"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m gimbalgen.studies.identification",
                                 description="the camera identification's acceptance")
    ap.add_argument("--out", required=True, help="markdown file to write")
    ap.add_argument("--seeds", type=int, default=8)
    a = ap.parse_args(argv)
    seeds = tuple(range(1, a.seeds + 1))
    folder = default_params_path().parent
    idents = {g: identify_seeds(load_params(folder / f"{g}.toml"), seeds)
              for g in ("koenigseder2017", "handheld_prt", "underslung")}
    scen = scenario_comparison(load_params(), idents["koenigseder2017"])
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(report(idents, scen))
    print(out.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
