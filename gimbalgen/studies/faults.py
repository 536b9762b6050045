"""The fault campaign (issue: when sensors lie): seeded closed loops with everything real -- the
simulated sensors, the generated MEKF and controller, the full plant -- with one sensor fault
injected mid-shot, each measured for how fast it is flagged, how far the camera goes and how
soon it is back.

A fault is a function of the sample (gimbal_sensors' reals in the sensors' own axes: omega0,
acc0, omega3, acc3, q) and the valid bits, applied from ``t0`` for ``duration`` seconds.
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import dataclasses
import os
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
LATE_S = 60.0             # and the error this long after the fault's end (a longer run)
LATE_DEG = 0.3            # ... below this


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
    Fault("imu3_absent_10s", "IMU3 gone (its valid bits clear) for 10 s", 10.0, "imu3",
          _absent("omega3", "acc3")),
    Fault("imu0_absent_1s", "IMU0 gone for 1 s", 1.0, "imu0", _absent("omega0", "acc0")),
    Fault("nan_100ms", "every sample NaN for 100 ms", 0.100, "all", _all(np.nan)),
    Fault("nan_1s", "every sample NaN for 1 s", 1.0, "all", _all(np.nan)),
    Fault("power_up_invalid", "power-up: the first sample's reads fail (every valid bit clear)",
          0.001, "all", _absent(*abi.ALL_SENSORS), POWER_UP),
    Fault("power_up_zero_10ms", "power-up: every sensor reads 0.0, valid, for the first 10 ms",
          0.010, "all", _all(0.0), POWER_UP),
)


def tilt_and_heading(r3: np.ndarray, r3d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The camera's error r_I^3 (x) r_{I,d}^3* (inertial frame) split into its tilt, the angle
    between where it takes the vertical and the vertical (the horizon and the pitch), and its
    heading, the twist about the vertical [deg, per row]. Nothing on the gimbal observes the
    heading: a blackout turns it for good, while the tilt comes back from the accelerometers."""
    w1, v1 = r3[:, 0], r3[:, 1:]
    w2, v2 = r3d[:, 0], -r3d[:, 1:]
    w = w1 * w2 - np.einsum("ij,ij->i", v1, v2)
    v = w1[:, None] * v2 + w2[:, None] * v1 + np.cross(v1, v2)
    # R(qe) e_z's z component: 1 - 2 (x^2 + y^2)
    cz = np.clip(1 - 2 * (v[:, 0] ** 2 + v[:, 1] ** 2), -1, 1)
    tilt = np.degrees(np.arccos(cz))
    heading = np.degrees(2 * np.arctan2(v[:, 2], w))
    return tilt, (heading + 180) % 360 - 180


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
    tilt_recover_s: float       # as recover_s for the camera's tilt (tilt_and_heading)
    end_tilt_deg: float         # largest camera tilt error over the shot's last second
    end_heading_deg: float      # largest |heading error| over the shot's last second
    # with ``late``: over the second that ends LATE_S after the fault's end (else nan)
    late_deg: float = float("nan")          # the largest camera error
    late_tilt_deg: float = float("nan")     # the largest tilt error
    late_heading_deg: float = float("nan")  # the largest |heading error|
    late_base_deg: float = float("nan")     # the fault-free run's largest error then


NO_FAULT = Fault("none", "no fault", 0.0, "-", lambda z, valid, p, z0: (z, valid))


def _late_window(r, t_end: float):
    return (r.t >= t_end + LATE_S - 1) & (r.t < t_end + LATE_S)


def late_figures(r, t_end: float) -> tuple[float, float, float]:
    """(error, tilt, |heading|) [deg], each the largest over the second that ends LATE_S after
    t_end, of a run long enough."""
    w = _late_window(r, t_end)
    if not w.any():
        raise ValueError(f"the run ends at {r.t[-1]:.1f} s, before {t_end + LATE_S:.1f} s")
    tilt, heading = tilt_and_heading(r.truth[w, -4:], r.r3d[w])
    return (float(np.rad2deg(np.abs(r.err_abg[w])).max()), float(tilt.max()),
            float(np.abs(heading).max()))


def run_shot(model: GimbalModel, fault: Fault, real: str = "float", seed: int = 1,
             t0: float | None = None, until: float | None = None):
    """The closed loop of :func:`run_fault` (EstRun); ``until``: the motion runs this long [s]
    (the paper shot's handle motion goes on, the camera held after the shot's moves)."""
    params = model.params
    t0 = fault.t0 if t0 is None else t0
    sc = get_scenario("paper", params.scenario)
    if until is not None:
        sc = dataclasses.replace(sc, duration=max(until, sc.duration))
    z0 = {}

    def inject(t, z, valid):
        if t0 <= t < t0 + fault.duration - 1e-9:
            if "z" not in z0:
                z0["z"] = z.copy()
            return fault.apply(z, valid, params, z0["z"])
        return z, valid
    return run_closed_loop_mekf(model, sc, real, t_still=T_STILL, seed=seed, inject=inject)


def run_fault(model: GimbalModel, fault: Fault, real: str = "float", seed: int = 1,
              t0: float | None = None, late: bool = False) -> FaultResult:
    """The paper shot (everything real) with ``fault`` from ``t0`` s into the motion (default:
    the fault's own onset). ``late``: the motion goes on until LATE_S after the fault's end, for
    the late figures (:func:`campaign` adds the fault-free run's beside them: the heading
    drifts fault-free too)."""
    params = model.params
    t0 = fault.t0 if t0 is None else t0
    t_end = t0 + fault.duration
    # the shot, or as long as the fault and the settling after it need
    shot_end = max(get_scenario("paper", params.scenario).duration, t_end + SETTLE_S + 1)
    full = run_shot(model, fault, real, seed, t0, t_end + LATE_S if late else shot_end)
    late_fig = (float("nan"),) * 4
    if late:
        late_fig = (*late_figures(full, t_end), float("nan"))
    r = _Cut(full, full.t < shot_end - 1e-9)      # the shot's figures on the shot alone
    err = np.rad2deg(np.abs(r.err_abg)).max(axis=1)
    tilt, heading = tilt_and_heading(r.truth[:, -4:], r.r3d)
    on = np.flatnonzero(r.t >= t0 - 1e-9)[0]
    hit = np.flatnonzero((r.status[on:] & FLAG_MASK) != 0)
    window = (r.t >= t0 - 1e-9) & (r.t < t_end + 0.1)
    seen = int(np.bitwise_or.reduce(r.status[window]))
    flags = tuple(f.name.removeprefix("GIMBAL_") for f in FLAG_CLASSES if seen & f.mask)
    after = r.t >= t_end

    def recovered(e):
        bad = np.flatnonzero(after & (e >= RECOVER_DEG))
        if bad.size and bad[-1] == len(r.t) - 1:
            return float("inf")
        return 0.0 if bad.size == 0 else float(r.t[bad[-1]] + 1e-3 - t_end)
    last = r.t >= r.t[-1] - 1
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
                       float(err[before].max()) if before.any() else float("nan"),
                       recovered(err), float(err[last].max()), longest * 1e-3,
                       bool(np.all(np.isfinite(r.tau))), recovered(tilt),
                       float(tilt[last].max()), float(np.abs(heading[last]).max()), *late_fig)


class _Cut:
    """The rows of an EstRun where ``keep``."""

    def __init__(self, r, keep):
        for k in ("t", "err_abg", "tau", "status", "truth", "r3d"):
            setattr(self, k, getattr(r, k)[keep])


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


LATE_REALS = ("float",)   # the precisions whose runs go on for the late figures


_MODELS: dict = {}          # parameter file -> its model, per process


def _model(path: str) -> GimbalModel:
    if path not in _MODELS:
        _MODELS[path] = GimbalModel(load_params(path))
    return _MODELS[path]


def baseline_until(faults=FAULTS) -> float:
    """How long the fault-free run beside the late figures goes on [s of motion]."""
    return max(f.t0 + f.duration for f in faults) + LATE_S


def _baseline_job(job):
    """The fault-free run's late error for each fault's end: {t_end: deg}."""
    path, real, seed, t_ends = job
    r = run_shot(_model(path), NO_FAULT, real, seed, until=max(t_ends) + LATE_S)
    return {t: late_figures(r, t)[0] for t in t_ends}


def _fault_job(job):
    path, name, real, seed = job
    fault = {f.name: f for f in FAULTS}[name]
    return run_fault(_model(path), fault, real, seed, late=real in LATE_REALS)


def campaign(model: GimbalModel, reals=("float", "double"), seeds=(1,), faults=FAULTS,
             workers: int | None = None):
    """Every fault (of FAULTS) in every precision and seed; the LATE_REALS runs go on for the
    late figures, beside a fault-free run as long. The runs are independent: ``workers``
    processes (default: one per CPU; 1: in this process, on ``model``)."""
    path = str(model.params.source)
    t_ends = tuple(sorted({f.t0 + f.duration for f in faults}))
    bjobs = [(path, real, seed, t_ends) for real in reals if real in LATE_REALS
             for seed in seeds]
    jobs = [(path, f.name, real, seed) for f in faults for real in reals for seed in seeds]
    n = workers or os.cpu_count() or 1
    if n == 1:
        _MODELS[path] = model
        bases, res = list(map(_baseline_job, bjobs)), list(map(_fault_job, jobs))
    else:
        with cf.ProcessPoolExecutor(n) as ex:      # the long fault-free runs first
            fb = [ex.submit(_baseline_job, j) for j in bjobs]
            fr = [ex.submit(_fault_job, j) for j in jobs]
            bases, res = [f.result() for f in fb], [f.result() for f in fr]
    base = {(j[1], j[2]): b for j, b in zip(bjobs, bases)}
    by_name = {f.name: f for f in faults}
    return [dataclasses.replace(r, late_base_deg=base[(r.real, r.seed)][
                by_name[r.fault].t0 + by_name[r.fault].duration])
            if (r.real, r.seed) in base else r for r in res]


BLACKOUTS = ("all_zero_100ms", "nan_100ms", "nan_1s")     # every sensor gone at once
ONSETS = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0)   # s into the motion: the blackouts' onsets swept


def _onset_job(job):
    path, name, t0 = job
    return run_fault(_model(path), {f.name: f for f in FAULTS}[name], "float", 1, t0=t0)


def blackout_onsets(model: GimbalModel, names=BLACKOUTS, onsets=ONSETS,
                    workers: int | None = None) -> dict:
    """Each blackout (float, seed 1) from each of ``onsets`` s into the motion: where in the
    hand's motion it falls decides how much heading the extrapolation loses. {name: [(t0,
    FaultResult)]}."""
    path = str(model.params.source)
    jobs = [(path, n, t0) for n in names for t0 in onsets]
    with cf.ProcessPoolExecutor(workers or os.cpu_count() or 1) as ex:
        res = list(ex.map(_onset_job, jobs))
    out: dict = {n: [] for n in names}
    for (_, n, t0), r in zip(jobs, res):
        out[n].append((t0, r))
    return out


def blackout_seeds(model: GimbalModel, names=BLACKOUTS, seeds=range(1, 9), done=(),
                   workers: int | None = None) -> list[FaultResult]:
    """Each blackout (float) on each sensor seed, with the late figures and the fault-free run
    of the same seed beside them: what the seed's still phase left of the heading's drift rate
    decides most of the late error. ``done``: campaign() results to take instead of running
    again."""
    have = {(r.fault, r.seed) for r in done if r.real == "float" and r.fault in names}
    todo = [s for s in seeds if any((n, s) not in have for n in names)]
    new = campaign(model, ("float",), tuple(todo), [f for f in FAULTS if f.name in names],
                   workers) if todo else []
    res = list(done) + [r for r in new if (r.fault, r.seed) not in have]
    return sorted((r for r in res if r.real == "float" and r.fault in names and r.seed in seeds),
                  key=lambda r: (names.index(r.fault), r.seed))


def seeds_report(results) -> list[str]:
    """The blackouts' late figures by sensor seed, for docs/results.md."""
    seeds = sorted({r.seed for r in results})
    rows: dict = {}
    for r in results:
        rows.setdefault(r.fault, {})[r.seed] = r
    lines = [f"Blackouts by sensor seed (float, from {T0:g} s into the motion): the camera error "
             f"[deg] over the second that ends {LATE_S:g} s after the fault's end, and in "
             "brackets the fault-free run's of the same seed then (each seed its own turn-on "
             "biases: the heading drifts at what the still phase left of them).", "",
             "| fault | " + " | ".join(f"seed {s}" for s in seeds)
             + f" | below {LATE_DEG} deg | largest added by the fault |",
             "|---|" + "---|" * (len(seeds) + 2)]
    for name, by in rows.items():
        if sorted(by) != seeds:
            raise ValueError(f"{name}: runs for seeds {sorted(by)}, the table's are {seeds}")
        rs = [by[s] for s in seeds]
        added = float(np.nanmax([r.late_deg - r.late_base_deg for r in rs]))
        lines.append(f"| {name} | " + " | ".join(f"{r.late_deg:.3f} ({r.late_base_deg:.3f})"
                                                 for r in rs)
                     + f" | {sum(r.late_deg < LATE_DEG for r in rs)}/{len(rs)} | "
                     f"{added:+.3f} |")
    return lines


def onsets_report(sweep: dict) -> list[str]:
    """The blackout onset sweep's table for docs/results.md."""
    onsets = [t0 for t0, _ in next(iter(sweep.values()))]
    lines = [f"Blackouts by onset (float, seed 1; the onset in s into the motion): the camera "
             f"error in the shot's last second [deg], and in brackets the seconds until the "
             f"tilt stays below {RECOVER_DEG} deg after the fault's end.", "",
             "| fault | " + " | ".join(f"{t0:g} s" for t0 in onsets) + " | mean | largest |",
             "|---|" + "---|" * (len(onsets) + 2)]
    for name, rows in sweep.items():
        e = np.array([r.end_deg for _, r in rows])
        lines.append(f"| {name} | " + " | ".join(f"{r.end_deg:.2f} ({r.tilt_recover_s:.1f})"
                                                 for _, r in rows)
                     + f" | {e.mean():.2f} | {e.max():.2f} |")
    return lines


CALIBRATIONS = (None, T_STILL - 0.1)   # warmup_time: the file's, and most of the still start


def _calibration_job(job):
    path, warmup, seed = job
    params = load_params(path)
    if warmup is not None:
        params = dataclasses.replace(params, estimator=dataclasses.replace(
            params.estimator, warmup_time=warmup))
    r = run_shot(GimbalModel(params), NO_FAULT, "float", seed, until=T0 + LATE_S)
    return (params.estimator.warmup_time, *late_figures(r, T0))


def calibration_drift(model: GimbalModel, seed: int = 1, warmups=CALIBRATIONS,
                      workers: int | None = None) -> list[tuple]:
    """Fault-free, float: the camera's error, tilt and |heading| [deg] over the second that ends
    LATE_S after T0, for each power-up length (warmup_time; None: the file's). The heading
    drifts at what is left of the gyro biases once the still power-up has calibrated them."""
    jobs = [(str(model.params.source), w, seed) for w in warmups]
    with cf.ProcessPoolExecutor(workers or os.cpu_count() or 1) as ex:
        return list(ex.map(_calibration_job, jobs))


def fault_free_late(model: GimbalModel, seeds=range(1, 9), workers: int | None = None):
    """Fault-free, float, the file's power-up: (seed, error, tilt, |heading|) [deg] over the
    second that ends LATE_S after T0, per sensor seed (what the campaign's late figures stand
    on; the heading is what the still phase left of the drift rate, integrated)."""
    jobs = [(str(model.params.source), None, s) for s in seeds]
    with cf.ProcessPoolExecutor(workers or os.cpu_count() or 1) as ex:
        return [(s, *r[1:]) for s, r in zip(seeds, ex.map(_calibration_job, jobs))]


def _worst(rs, field: str) -> str:
    v = [getattr(r, field) for r in rs if not np.isnan(getattr(r, field))]
    return f"{max(v):.3f}" if v else "-"


def table(results) -> list[str]:
    """The campaign as a markdown table (worst over the seeds per fault and precision)."""
    lines = ["| fault | real | flagged after [ms] | flags | peak error [deg] | recovered "
             f"below {RECOVER_DEG} deg after [s] | error, last second [deg] | tilt below "
             f"{RECOVER_DEG} deg after [s] | tilt, last second [deg] | heading, last second [deg] "
             f"| longest at tau_max [s] | error {LATE_S:g} s after [deg] | fault-free then [deg] "
             f"| tilt {LATE_S:g} s after [deg] |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    groups = {}
    for r in results:
        groups.setdefault((r.fault, r.real), []).append(r)
    for (name, real), rs in groups.items():
        flag = max(r.flag_ms for r in rs)
        flags = sorted({f for r in rs for f in r.flags})
        lines.append(f"| {name} | {real} | {'never' if np.isnan(flag) else f'{flag:.0f}'} | "
                     f"{', '.join(flags)} | {max(r.peak_deg for r in rs):.2f} | "
                     f"{max(r.recover_s for r in rs):.2f} | {max(r.end_deg for r in rs):.3f} | "
                     f"{max(r.tilt_recover_s for r in rs):.2f} | "
                     f"{max(r.end_tilt_deg for r in rs):.3f} | "
                     f"{max(r.end_heading_deg for r in rs):.3f} | "
                     f"{max(r.saturated_s for r in rs):.3f} | "
                     f"{_worst(rs, 'late_deg')} | {_worst(rs, 'late_base_deg')} | "
                     f"{_worst(rs, 'late_tilt_deg')} |")
    return lines


def report(results, alarms: dict | None = None, drift: list | None = None,
           late: list | None = None, onsets: dict | None = None,
           by_seed: list | None = None) -> str:
    """The campaign's section for docs/results.md; ``alarms``: gimbal name -> false_alarms();
    ``drift``: calibration_drift(); ``late``: fault_free_late(); ``onsets``:
    blackout_onsets(); ``by_seed``: blackout_seeds()."""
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
             f"{T_STILL:g} s before it); the shot is the scenario's, or longer, to "
             f"{SETTLE_S + 1:g} s after a fault's end. Flagged: the first tick with an estimator "
             "flag after the onset; recovered: after the fault's end, until the camera error "
             f"(largest of alpha, beta, gamma) stays below {RECOVER_DEG} deg (inf: not by the "
             "shot's end); tilt and heading: the camera's error split into the tilt of its "
             "vertical (horizon and pitch) and the turn about the vertical, which no sensor "
             "on the gimbal observes; the longest run of some |tau| at tau_max; then, in "
             f"{'/'.join(LATE_REALS)}, the motion going on until {LATE_S:g} s after the fault's "
             "end: the largest error over that second, the same of a fault-free run (the "
             "heading drifts without a fault too), and the tilt.", ""]
    lines += table(results)
    lines += ["", "Faults: " + "; ".join(f"`{f.name}`: {f.doc}" for f in FAULTS) + "."]
    if onsets:
        lines += [""] + onsets_report(onsets)
    if by_seed:
        lines += [""] + seeds_report(by_seed)
    if drift:
        lines += ["", f"Fault-free, float, seed 1, {LATE_S:g} s after {T0:g} s into the motion, "
                  "by the length of the still power-up (warmup_time: the gyro biases' "
                  "calibration; zero torque meanwhile):", "",
                  "| warmup_time [s] | error [deg] | tilt [deg] | heading [deg] |",
                  "|---|---|---|---|"]
        lines += [f"| {w:g} | {e:.3f} | {t:.3f} | {h:.3f} |" for w, e, t, h in drift]
    if late:
        e = np.array([x[1] for x in late])
        lines += ["", f"Fault-free, float, the file's power-up, {LATE_S:g} s after {T0:g} s into "
                  "the motion, by sensor seed (each its own turn-on biases and noise):", "",
                  "| seed | error [deg] | tilt [deg] | heading [deg] |", "|---|---|---|---|"]
        lines += [f"| {sd} | {er:.3f} | {t:.3f} | {h:.3f} |" for sd, er, t, h in late]
        lines += ["", f"Error below {LATE_DEG} deg in {int((e < LATE_DEG).sum())}/{len(e)} "
                  f"seeds; mean {e.mean():.3f} deg, largest {e.max():.3f} deg."]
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
    drift = calibration_drift(model)
    late = fault_free_late(model)
    onsets = blackout_onsets(model)
    by_seed = blackout_seeds(model, done=res)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(report(res, alarms, drift, late, onsets, by_seed))
    print(out.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
