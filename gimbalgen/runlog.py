"""Logs of a run (docs/identification.md): time, the raw sensor samples with their valid bits,
and the commanded torques, one row per tick, as CSV or .npz.

The columns follow gimbal_sensors (abi.SENSORS): what the firmware reads and commands, so a real
gimbal's telemetry of the same columns is read the same way. ``gimbalgen simulate --log`` writes
them, ``gimbalgen identify --log`` reads them.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from . import abi

__all__ = ["LogError", "COLUMNS", "NAMES", "write_log", "read_log", "sensors_of", "torques_of",
           "MAX_ROWS"]

MAX_ROWS = 10_000_000        # ticks: 2.8 h at 1 kHz


class LogError(ValueError):
    """A log that cannot be used; the message names the file and what is wrong."""


def _columns() -> tuple[tuple[str, str, str], ...]:
    cols = [("t", "s", "time of the tick")]
    for f in abi.SENSORS.real_fields():
        for i in range(f.length):
            name = f"q{i + 1}" if f.name == "q" else f"{f.name}_{'xyz'[i]}"
            cols.append((name, f.unit, f.comment))
    cols += [(f"tau{i + 1}", "N m", "commanded torque of joint " + str(i + 1)) for i in range(3)]
    cols.append(("valid", "", "gimbal_sensors.valid (GIMBAL_VALID_* bits)"))
    return tuple(cols)


COLUMNS = _columns()            # (name, unit, meaning)
NAMES = tuple(c[0] for c in COLUMNS)


def write_log(path: Path, t, sensors, valid, tau) -> Path:
    """Write a log: ``t`` (n), ``sensors`` (n x gimbal_sensors' reals, raw), ``valid`` (n),
    ``tau`` (n x 3); CSV or .npz by the file's suffix."""
    path = Path(path)
    n = len(t)
    data = np.column_stack([np.asarray(t, float), np.asarray(sensors, float),
                            np.asarray(tau, float), np.asarray(valid, float)])
    if data.shape != (n, len(NAMES)):
        raise ValueError(f"write_log: {data.shape} values, expected ({n}, {len(NAMES)})")
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".npz":
        np.savez(path, **{name: data[:, i] for i, name in enumerate(NAMES)})
    elif path.suffix == ".csv":
        np.savetxt(path, data, delimiter=",", header=",".join(NAMES), comments="",
                   fmt=["%.6f"] + ["%.9g"] * (len(NAMES) - 2) + ["%d"])
    else:
        raise ValueError(f"{path}: a log is .csv or .npz")
    return path


def read_log(path, Ts: float) -> dict:
    """The log's columns (name -> array), checked: every column present, as many rows each, all
    finite, t rising by Ts (the tick of the parameter file, within 1 %), valid whole numbers.
    Raises :class:`LogError`."""
    path = Path(path)
    where = f"{path}"
    if path.suffix not in (".csv", ".npz"):
        raise LogError(f"{where}: a log is .csv or .npz, got {path.suffix or 'no suffix'!r}")
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                cols = {k: np.asarray(z[k], float).ravel() for k in z.files}
        else:
            with open(path, encoding="ascii", errors="strict") as f:
                header = f.readline().strip().split(",")
                rows = np.loadtxt(f, delimiter=",", ndmin=2, max_rows=MAX_ROWS + 1)
            if rows.size and rows.shape[1] != len(header):
                raise LogError(f"{where}: {rows.shape[1]} values a row, {len(header)} column "
                               "names")
            cols = {h.strip(): rows[:, i] for i, h in enumerate(header)} if rows.size else {}
    except LogError:
        raise
    except (OSError, ValueError, UnicodeDecodeError) as e:
        raise LogError(f"{where}: cannot read the log: {str(e).splitlines()[0][:200]}") from None
    missing = [n for n in NAMES if n not in cols]
    if missing:
        raise LogError(f"{where}: column {missing[0]!r} missing (a log has {', '.join(NAMES)})")
    n = len(cols["t"])
    if n < 2 or n > MAX_ROWS:
        raise LogError(f"{where}: {n} rows; a log has 2 to {MAX_ROWS}")
    for name in NAMES:
        v = cols[name]
        if len(v) != n:
            raise LogError(f"{where}: column {name!r} has {len(v)} rows, t has {n}")
        bad = np.flatnonzero(~np.isfinite(v)) if name in ("t", "valid") else []
        if len(bad):
            raise LogError(f"{where}: column {name!r} row {bad[0] + 1} is not finite")
    dt = np.diff(cols["t"])
    off = np.flatnonzero(np.abs(dt - Ts) > 0.01 * Ts)
    if len(off):
        raise LogError(f"{where}: t steps by {dt[off[0]]:.6g} s at row {off[0] + 2}; the "
                       f"parameter file's tick is {Ts:g} s")
    v = cols["valid"]
    if np.any(v < 0) or np.any(v != np.round(v)) or np.any(v >= 2 ** 32):
        raise LogError(f"{where}: column 'valid' holds other than 32-bit whole numbers")
    return {name: cols[name] for name in NAMES}


def sensors_of(log: dict) -> np.ndarray:
    """(n x gimbal_sensors' reals) from a read log."""
    return np.column_stack([log[n] for n in NAMES[1:1 + abi.SENSORS.n_reals()]])


def torques_of(log: dict) -> np.ndarray:
    return np.column_stack([log[f"tau{i + 1}"] for i in range(3)])
