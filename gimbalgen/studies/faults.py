"""The fault campaign (issue: when sensors lie): seeded closed loops with everything real -- the
simulated sensors, the generated MEKF and controller, the full plant -- with one sensor fault
injected mid-shot, each measured for how fast it is flagged, how far the camera goes and how
soon it is back.

A fault is a function of the sample (gimbal_sensors' reals in the sensors' own axes: omega0,
acc0, omega3, acc3, q) and the valid bits, applied from ``t0`` for ``duration`` seconds.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import abi
from ..model import GimbalModel
from ..params import default_params_path, load_params
from ..scenario import get_scenario
from ..sensors import SensorSim, open_loop_truth, sample_many
from ..sil import run_closed_loop_mekf, run_mekf_offline

__all__ = ["Fault", "FAULTS", "FLAG_CLASSES", "FaultResult", "run_fault", "campaign"]

SLICES = {n: abi.SENSORS.slice(n) for n in abi.ALL_SENSORS}
# what counts as "the fault flagged": every estimator diagnosis and rejection
FLAG_CLASSES = tuple(f for f in abi.MEKF_FLAGS if f.name != "GIMBAL_STATUS_BAD_SETPOINT")
FLAG_MASK = sum(f.mask for f in FLAG_CLASSES)
T0 = 3.0                  # s into the shot's motion: the fault starts
T_STILL = 2.0             # s of still handle before the motion (run_closed_loop_mekf's t_still)
POWER_UP = -T_STILL       # the onset of a power-up fault: the first sample
RECOVER_DEG = 0.5         # the camera back within this
SETTLE_S = 5.0            # ... within this long after the fault's end


@dataclass(frozen=True)
class Fault:
    name: str
    doc: str
    duration: float                   # s
    sensor: str                       # the sensor the fault hits (for the table)
    apply: object                     # (z, valid, params, z0) -> (z, valid); z0: the sample at onset
    t0: float = T0                    # s, the onset (POWER_UP: the first sample)


def _set(name, value, axes=slice(None)):
    def f(z, valid, p, z0):
        z[SLICES[name]][axes] = value(p) if callable(value) else value
        return z, valid
    return f


def _hold(name, axes=slice(None)):
    def f(z, valid, p, z0):
        z[SLICES[name]][axes] = z0[SLICES[name]][axes]
        return z, valid
    return f


def _add(name, value, axes):
    def f(z, valid, p, z0):
        z[SLICES[name]][axes] += value(p) if callable(value) else value
        return z, valid
    return f


def _absent(*names):
    def f(z, valid, p, z0):
        return z, valid & ~abi.valid_mask(names)
    return f


def _all(value):
    def f(z, valid, p, z0):
        z[:] = value
        return z, valid
    return f


FS_GYRO = lambda p: 0.99 * np.deg2rad(p.sensors.gyro_range)        # noqa: E731
FS_ACC = lambda p: 0.99 * p.sensors.accel_range                    # noqa: E731

FAULTS = (
    Fault("encoders_zero_10ms", "all encoders read 0 (connector glitch), valid bit set", 0.010,
          "q", _set("q", 0.0)),
    Fault("encoders_zero_1s", "all encoders read 0 for 1 s", 1.0, "q", _set("q", 0.0)),
    Fault("encoder_jump", "one encoder jumps by 1 rad for one sample", 0.001, "q",
          _add("q", 1.0, 1)),
    Fault("encoder_frozen_1s", "one encoder repeats its reading for 1 s", 1.0, "q",
          _hold("q", 0)),
    Fault("gyro_railed_100ms", "IMU0's gyro at 0.99 of full scale on one axis (a knock)", 0.100,
          "omega0", _set("omega0", FS_GYRO, 0)),
    Fault("gyro_stuck_zero_1s", "IMU0's gyro reads 0 on every axis for 1 s", 1.0, "omega0",
          _set("omega0", 0.0)),
    Fault("gyro_spike", "IMU3's gyro: one sample 0.9 of full scale off", 0.001, "omega3",
          _add("omega3", lambda p: 0.9 * np.deg2rad(p.sensors.gyro_range), 2)),
    Fault("accel_railed_100ms", "IMU0's accelerometer at 0.99 of full scale on one axis",
          0.100, "acc0", _set("acc0", FS_ACC, 0)),
    Fault("all_zero_100ms", "every sensor reads 0.0 for 100 ms", 0.100, "all", _all(0.0)),
    Fault("imu3_absent_5s", "IMU3 gone (its valid bits clear) for 5 s", 5.0, "imu3",
          _absent("omega3", "acc3")),
    Fault("imu0_absent_1s", "IMU0 gone for 1 s", 1.0, "imu0", _absent("omega0", "acc0")),
    Fault("nan_100ms", "every sample NaN for 100 ms", 0.100, "all", _all(np.nan)),
    Fault("nan_1s", "every sample NaN for 1 s", 1.0, "all", _all(np.nan)),
    Fault("power_up_invalid", "power-up: the first sample's reads fail (every valid bit clear)",
          0.001, "all", _absent(*abi.ALL_SENSORS), POWER_UP),
    Fault("power_up_zero_10ms", "power-up: every sensor reads 0.0, valid, for the first 10 ms",
          0.010, "all", _all(0.0), POWER_UP),
)


@dataclass(frozen=True)
class FaultResult:
    fault: str
    real: str
    seed: int
    flag_ms: float              # first flagged tick after the onset [ms] (nan: never)
    flags: tuple                # the flags seen during the fault and 100 ms after
    peak_deg: float             # largest camera error from the onset to the end of the run
    before_deg: float           # largest camera error in the second before the onset
    recover_s: float            # after the fault's end, until the error stays below RECOVER_DEG
    end_deg: float              # largest camera error over the run's last second
    saturated_s: float          # longest run of some |tau| at tau_max after the onset
    tau_finite: bool


def run_fault(model: GimbalModel, fault: Fault, real: str = "float", seed: int = 1,
              t0: float | None = None) -> FaultResult:
    """The paper shot (everything real) with ``fault`` from ``t0`` s into the motion (default:
    the fault's own onset)."""
    params = model.params
    t0 = fault.t0 if t0 is None else t0
    sc = get_scenario("paper", params.scenario)
    z0 = {}

    def inject(t, z, valid):
        if t0 <= t < t0 + fault.duration - 1e-9:
            if "z" not in z0:
                z0["z"] = z.copy()
            return fault.apply(z, valid, params, z0["z"])
        return z, valid
    r = run_closed_loop_mekf(model, sc, real, t_still=T_STILL, seed=seed, inject=inject)
    err = np.rad2deg(np.abs(r.err_abg)).max(axis=1)
    t_end = t0 + fault.duration
    on = np.flatnonzero(r.t >= t0 - 1e-9)[0]
    hit = np.flatnonzero((r.status[on:] & FLAG_MASK) != 0)
    window = (r.t >= t0 - 1e-9) & (r.t < t_end + 0.1)
    seen = int(np.bitwise_or.reduce(r.status[window]))
    flags = tuple(f.name.removeprefix("GIMBAL_") for f in FLAG_CLASSES if seen & f.mask)
    after = r.t >= t_end
    bad = np.flatnonzero(after & (err >= RECOVER_DEG))
    recover = 0.0 if bad.size == 0 else float(r.t[bad[-1]] + 1e-3 - t_end)
    if bad.size and bad[-1] == len(r.t) - 1:
        recover = float("inf")
    before = (r.t >= t0 - 1) & (r.t < t0)         # none for a power-up fault
    tau_max = np.asarray(params.tau_max, float)
    sat = np.any(np.abs(r.tau) >= tau_max * (1 - 1e-6), axis=1) & (r.t >= t0)
    longest, run = 0, 0
    for s in sat:
        run = run + 1 if s else 0
        longest = max(longest, run)
    return FaultResult(fault.name, real, seed,
                       float(hit[0]) if hit.size else float("nan"), flags,
                       float(err[on:].max()),
                       float(err[before].max()) if before.any() else float("nan"), recover,
                       float(err[r.t >= r.t[-1] - 1].max()), longest * 1e-3,
                       bool(np.all(np.isfinite(r.tau))))


def false_alarms(model: GimbalModel, seeds=range(1, 9), seconds: float = 75.0,
                 real: str = "float") -> dict:
    """Fault-free: the generated MEKF on each seed's sensors of the paper shot's motion (open
    loop: the joints on their prescribed path, sensors.open_loop_truth), ``seconds`` per seed;
    how many ticks carry each diagnosis, and the total time."""
    params = model.params
    sc = get_scenario("paper", params.scenario)
    t = np.arange(int(round(seconds / params.controller.Ts))) * params.controller.Ts
    truth = open_loop_truth(model, sc, t)
    counts = {f.name: 0 for f in abi.DIAG_FLAGS}
    for seed in seeds:
        z = sample_many(SensorSim(params, seed), truth)
        st = run_mekf_offline(model, z, abi.valid_mask(abi.ALL_SENSORS), real,
                              outputs=True)["status"]
        for f in abi.DIAG_FLAGS:
            counts[f.name] += int(np.count_nonzero(st & f.mask))
    return dict(counts=counts, minutes=len(t) * len(list(seeds)) * params.controller.Ts / 60)


def campaign(model: GimbalModel, reals=("float", "double"), seeds=(1,), faults=FAULTS):
    return [run_fault(model, f, real, seed) for f in faults for real in reals for seed in seeds]


def table(results) -> list[str]:
    """The campaign as a markdown table (worst over the seeds per fault and precision)."""
    lines = ["| fault | real | flagged after [ms] | flags | peak error [deg] | recovered "
             f"below {RECOVER_DEG} deg after [s] | error, last second [deg] | longest at tau_max [s] |",
             "|---|---|---|---|---|---|---|---|"]
    groups = {}
    for r in results:
        groups.setdefault((r.fault, r.real), []).append(r)
    for (name, real), rs in groups.items():
        flag = max(r.flag_ms for r in rs)
        flags = sorted({f for r in rs for f in r.flags})
        lines.append(f"| {name} | {real} | {'never' if np.isnan(flag) else f'{flag:.0f}'} | "
                     f"{', '.join(flags)} | {max(r.peak_deg for r in rs):.2f} | "
                     f"{max(r.recover_s for r in rs):.2f} | {max(r.end_deg for r in rs):.3f} | "
                     f"{max(r.saturated_s for r in rs):.3f} |")
    return lines


def report(results, alarms: dict | None = None) -> str:
    """The campaign's section for docs/results.md; ``alarms``: gimbal name -> false_alarms()."""
    lines = []
    for name, a in (alarms or {}).items():
        seen = {k.removeprefix("GIMBAL_MEKF_"): v for k, v in a["counts"].items() if v}
        lines.append(f"Fault-free, {name}: {a['minutes']:.1f} min of the paper shot's motion "
                     f"(8 sensor seeds, open loop, float): ticks with a diagnosis: "
                     f"{seen or 'none'}.")
    if lines:
        lines.append("")
    lines += [f"Paper shot, everything real, sensor seed {sorted({r.seed for r in results})}; each "
             f"fault from {T0:g} s into the motion (a power-up fault at the first sample, "
             f"{T_STILL:g} s before it). Flagged: the first tick with an estimator "
             "flag after the onset; recovered: after the fault's end, until the camera error "
             f"(largest of alpha, beta, gamma) stays below {RECOVER_DEG} deg (inf: not by the "
             "shot's end); the last column the longest run of some |tau| at tau_max.", ""]
    lines += table(results)
    lines += ["", "Faults: " + "; ".join(f"`{f.name}`: {f.doc}" for f in FAULTS) + "."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m gimbalgen.studies.faults",
                                 description="the sensor-fault campaign (docs/results.md)")
    ap.add_argument("--out", required=True, help="markdown file to write")
    ap.add_argument("--seeds", type=int, default=1)
    a = ap.parse_args(argv)
    model = GimbalModel(load_params())
    alarms = {"paper gimbal": false_alarms(model)}
    for name in ("handheld_prt", "underslung"):
        alarms[name] = false_alarms(GimbalModel(load_params(default_params_path().with_name(
            f"{name}.toml"))))
    res = campaign(model, seeds=tuple(range(1, a.seeds + 1)))
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(report(res, alarms))
    print(out.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
