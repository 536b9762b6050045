"""The power-up's gyro calibration (issue: when sensors lie): after a still phase, how well the
estimator knows the rate its attitude propagation integrates about the vertical -- the heading's
drift, which no sensor on the gimbal observes -- against a plain average of IMU0's gyro over the
same samples, and against the power-up's own average (warmup_time).

The generated MEKF alone on the simulated sensors (white noise, turn-on biases and their walk,
the Earth's rotation at the file's latitude) of a handle held still (scenario ``still``) or in a
hand (``handheld``: sway and tremor, gimbalgen.scenario), the joints held at the shot's start
pose. The true drift rate is the simulation's: the gyros' biases, less what the estimate takes
out, along the vertical (the horizontal part of the Earth's rotation is a bias to the estimator,
as the module docs/mekf.md explains).
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import abi
from .. import kinematics as kin
from ..codegen.cffi_build import load_generated, reals
from ..model import GimbalModel
from ..params import load_params
from ..mekf import STILL_WINDOWS
from ..scenario import HAND_TREMOR, Scenario, get_scenario
from ..sensors import SensorSim, earth_rate, held_truth, open_loop_truth, split_truth

__all__ = ["Calibration", "calibrate", "calibrations", "report"]

T_STILL = 2.0          # s of power-up before the motion (the fault campaign's, sil's default)
RAD_S_TO_DEG_MIN = 180 / np.pi * 60


@dataclass(frozen=True)
class Calibration:
    scenario: str
    seed: int
    mekf: float            # deg/min, the estimate's drift rate about the vertical at the end
    plain: float           # deg/min, IMU0's gyro averaged over the whole phase instead
    power_up: float        # deg/min, ... over the power-up's warmup_time only
    still_windows: int     # windows the still block ran (still_run at the end, less the wait)
    ready: bool


def _rotmat(r: np.ndarray) -> np.ndarray:
    return np.asarray(kin.numeric(kin.quat_rotmat(r)), float)


def calibrate(model: GimbalModel, scenario: str | Scenario = "still", seed: int = 1,
              t_still: float = T_STILL, real: str = "double",
              sweep: bool = False) -> Calibration:
    """One power-up of ``t_still`` seconds on ``scenario``'s handle (module docstring; a name or
    a Scenario); ``sweep``: the joints on open_loop_truth's sweeps instead of held."""
    params = model.params
    Ts = params.controller.Ts
    n = int(round(t_still / Ts))
    sc = get_scenario(scenario, params.scenario) if isinstance(scenario, str) else scenario
    t = np.arange(n) * Ts
    truth = open_loop_truth(model, sc, t) if sweep else held_truth(model, sc, t)
    sim = SensorSim(params, seed)
    mod = load_generated(params, real)
    ffi, lib = mod.ffi, mod.lib
    p, st = ffi.new("gimbal_params*"), ffi.new("gimbal_state*")
    sens, out = ffi.new("gimbal_sensors*"), ffi.new("gimbal_mekf_output*")
    lib.gimbal_params_default(p)
    zc, sv = reals(ffi, sens, "gimbal_sensors"), reals(ffi, st, "gimbal_state")
    sens.valid = lib.GIMBAL_VALID_ALL
    R0m = np.asarray(params.sensors.imu0_rotation, float)
    w0_sum, n_warm = np.zeros((2, 3)), int(round(params.estimator.warmup_time / Ts))
    w0 = abi.SENSORS.slice("omega0")
    for k, row in enumerate(truth):
        z = sim.sample(split_truth(row))
        zc[:] = z
        if k == 0:
            lib.gimbal_state_init(st, p, sens)
        lib.gimbal_mekf_step(st, p, sens, out)
        w0_sum[0] += R0m @ z[w0]
        if k < n_warm:
            w0_sum[1] += R0m @ z[w0]
    tr = split_truth(truth[-1])
    RI0, RI3 = _rotmat(tr["r0"]), _rotmat(tr["r3"])
    R30 = RI3.T @ RI0
    up = RI0[2, :]                                   # the vertical in frame 0
    Om0 = RI0.T @ earth_rate(params.sensors.latitude)
    eps = (Om0 @ up) * up                            # what the estimator takes out itself
    b0t = R0m @ sim.bg0 + Om0 - eps                  # the biases as the estimator models them
    b3t = np.asarray(params.sensors.imu3_rotation, float) @ sim.bg3 + R30 @ (Om0 - eps)
    s = abi.STATE.split(np.array(sv))
    # the propagation's rate: the mean of both gyros' base rates (docs/mekf.md)
    mix = 0.5 * ((b0t - s["b0"]) + R30.T @ (b3t - s["b3"]))

    def vertical(x):
        return float(up @ x * RAD_S_TO_DEG_MIN)
    return Calibration(sc.name, seed, vertical(mix),
                       vertical(b0t + eps - w0_sum[0] / n),
                       vertical(b0t + eps - w0_sum[1] / n_warm),
                       max(int(s["still_run"][0]) - STILL_WINDOWS + 1, 0), bool(s["ready"][0] == 1))


def _job(job):
    path, scenario, seed = job
    return calibrate(GimbalModel(load_params(path)), scenario, seed)


def calibrations(model: GimbalModel, scenarios=("still", "handheld"), seeds=range(1, 9),
                 workers: int | None = None) -> list[Calibration]:
    jobs = [(str(model.params.source), s, seed) for s in scenarios for seed in seeds]
    with cf.ProcessPoolExecutor(workers or os.cpu_count() or 1) as ex:
        return list(ex.map(_job, jobs))


def _stats(v) -> str:
    a = np.abs(np.asarray(v, float))
    return f"{np.sqrt(np.mean(a ** 2)):.3f} / {a.max():.3f}"


def report(cals: list[Calibration], params) -> str:
    """The section for docs/results.md."""
    seeds = sorted({c.seed for c in cals})
    tremor = ", ".join(f"{a:g} deg at {f:g} Hz" for a, f in HAND_TREMOR)
    lines = [f"A power-up of {T_STILL:g} s (warmup_time {params.estimator.warmup_time:g} s, then "
             "READY), the generated MEKF alone (double) on the simulated sensors (white noise, "
             "turn-on biases and their walk, the Earth's rotation at "
             f"{params.sensors.latitude:g} deg), joints held, sensor seeds {seeds[0]}-{seeds[-1]}. "
             "The error of the rate the attitude propagation integrates about the vertical at "
             "the phase's end, the heading's drift, which nothing on the gimbal observes, RMS / "
             "largest over the seeds [deg/min]: the estimate's (the still block's zero-rate "
             "updates, docs/mekf.md), IMU0's gyro averaged over the whole phase instead, and "
             "over the power-up's warmup_time alone. `handheld`: the handle in a hand (per "
             f"angle {tremor}; gimbalgen.scenario.HAND_TREMOR).", "",
             "| handle | estimate | IMU0 averaged, whole phase | IMU0 averaged, warmup_time | "
             "still-block windows |", "|---|---|---|---|---|"]
    for name in dict.fromkeys(c.scenario for c in cals):
        cs = [c for c in cals if c.scenario == name]
        lines.append(f"| {name} | {_stats([c.mekf for c in cs])} | {_stats([c.plain for c in cs])} "
                     f"| {_stats([c.power_up for c in cs])} | "
                     f"{min(c.still_windows for c in cs)}-{max(c.still_windows for c in cs)} |")
    wins = [c for c in cals if c.scenario == "still"]
    if wins:
        n = sum(abs(c.mekf) < abs(c.plain) for c in wins)
        lines += ["", f"Still handle: the estimate's drift below the whole phase's IMU0 average's "
                  f"in {n}/{len(wins)} seeds."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m gimbalgen.studies.still",
                                 description="the power-up's gyro calibration (docs/results.md)")
    ap.add_argument("--out", required=True, help="markdown file to write")
    ap.add_argument("--seeds", type=int, default=8)
    a = ap.parse_args(argv)
    model = GimbalModel(load_params())
    text = report(calibrations(model, seeds=range(1, a.seeds + 1)), model.params)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
