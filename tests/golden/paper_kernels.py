"""The golden record of the paper gimbal's kernels: every model, controller and estimator graph
on seeded inputs, stored by field name so that a later layout (new fields) still compares.

``python -m tests.golden.paper_kernels --update`` rewrites ``paper_kernels.npz`` from the code
as it is; the record in the repository was made by the code before the kinematics became
configurable (the paper's axes and origins hard-wired), and tests/test_paper_unchanged.py holds
today's code to it within 1e-12. The estimator's part was recorded again when the fault monitor
came: its random samples are mutually inconsistent (IMU3's rates unrelated to IMU0's and the
encoders'), which the monitor now rejects by design; the model and controller parts are the
original record's.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from gimbalgen import abi, load_params
from gimbalgen.controller import controller_function, runtime_vector
from gimbalgen.mekf import estimator_vector, mekf_functions
from gimbalgen.model import FUNCTIONS, GimbalModel
from gimbalgen.tick import gimbal_step_function

PATH = Path(__file__).with_name("paper_kernels.npz")
SEED = 20261216
N_CASES = 12
MODEL_INPUTS = dict(q=3, dq=3, ddq=3, r0=4, omega0=3, domega0=3, p=3, dp=3, ddp=3, tau=3)


def _unit(v):
    return v / np.linalg.norm(v)


def model_cases(rng):
    """Random arguments of the model Functions (camera and friction perturbed)."""
    out = []
    for _ in range(N_CASES):
        a = {k: rng.uniform(-1.5, 1.5, n) for k, n in MODEL_INPUTS.items()}
        a["r0"] = _unit(rng.normal(size=4))
        out.append(a)
    return out


def sensor_sequence(rng, n):
    """Plausible samples: gravity-like specific forces, small rates, joints near the nominal."""
    rows = []
    for k in range(n):
        w0 = rng.normal(0, 0.3, 3)
        f0 = np.array([-9.81, 0.0, 0.0]) + rng.normal(0, 0.5, 3)
        q = np.array([0.1, -0.2, 0.3]) + 0.01 * k + rng.normal(0, 1e-3, 3)
        w3 = rng.normal(0, 0.3, 3)
        f3 = rng.normal(0, 5.0, 3)
        rows.append(dict(omega0=w0, acc0=f0, omega3=w3, acc3=f3, q=q))
    return rows


def mekf_cases(model, rng):
    """(state, sensors, flags) along a short run from init: every window kernel on each."""
    f = mekf_functions(model)
    est = estimator_vector(model.params)
    seq = sensor_sequence(rng, 17)
    flags_all = np.ones(len(abi.ALL_SENSORS))
    pack = lambda d: np.concatenate([d[n] for n in abi.ALL_SENSORS])   # noqa: E731
    state = np.array(f["mekf_init"](pack(seq[0]), flags_all, est)).ravel()
    cases = []
    for k, s in enumerate(seq[1:]):
        flags = flags_all.copy()
        if k % 7 == 3:
            flags[rng.integers(len(flags))] = 0
        cases.append(dict(state=state.copy(), sensors=s, flags=flags))
        state = np.array(f["mekf_tick"](state, pack(s), flags, est)[0]).ravel()
        window = (("mekf_cov_a", "mekf_cov_b"), ("mekf_gyro",), ("mekf_acc",), ("mekf_joseph_a",))
        for name in window[k % 4]:
            state = np.array(f[name](state, est)).ravel()
    return cases


def record(params=None) -> dict:
    """name -> array of outputs, and the inputs as fields (see module docstring)."""
    params = params or load_params()
    model = GimbalModel(params)
    rng = np.random.default_rng(SEED)
    rec = {}
    cams = [np.r_[2.0 + rng.uniform(-0.5, 0.5), rng.uniform(-0.03, 0.03, 3),
                  0.01 + rng.uniform(0, 0.002, 3), rng.uniform(-5e-4, 5e-4, 3)]
            for _ in range(N_CASES)]
    frics = [np.r_[rng.uniform(0, 0.01, 3), rng.uniform(0, 0.03, 3), rng.uniform(50, 150, 3)]
             for _ in range(N_CASES)]
    cases = model_cases(rng)
    for k, a in enumerate(cases):
        for n, v in a.items():
            rec[f"in/model/{k}/{n}"] = v
        rec[f"in/model/{k}/camera"], rec[f"in/model/{k}/friction"] = cams[k], frics[k]
        for name, inputs in FUNCTIONS:
            fn = model.functions[name + "_rt"]
            rec[f"out/model/{k}/{name}"] = np.array(
                fn(*[a[i] for i in inputs], cams[k], frics[k]))
    rt = runtime_vector(params)
    for rot in (True, False):
        ctrl = controller_function(model, rotational=rot)
        for k, a in enumerate(cases):
            u = dict(q=a["q"], dq=a["dq"], r0=a["r0"], acc0=np.array([-9.81, 0.3, 0.2]) + a["p"],
                     omega3=a["omega0"] * 0.7, r3d=_unit(a["r0"] + 0.05 * a["dp"][[0, 1, 2, 0]]),
                     omega3d=a["dp"] * 0.1, omega0=a["omega0"], domega0=a["domega0"] * 5)
            for n, v in u.items():
                rec[f"in/ctrl/{k}/{n}"] = v
            args = [u[n] for n in ctrl.name_in()[:-1]] + [rt]
            for n, v in zip(ctrl.name_out(), ctrl(*args)):
                rec[f"out/ctrl{int(rot)}/{k}/{n}"] = np.array(v)
    f = mekf_functions(model)
    est = estimator_vector(params)
    step = gimbal_step_function(model, f)
    pack = lambda d: np.concatenate([d[n] for n in abi.ALL_SENSORS])   # noqa: E731
    for k, c in enumerate(mekf_cases(model, rng)):
        sens = pack(c["sensors"])
        for n, v in abi.STATE.split(c["state"]).items():
            rec[f"in/mekf/{k}/state/{n}"] = v
        for n, v in c["sensors"].items():
            rec[f"in/mekf/{k}/sensors/{n}"] = v
        rec[f"in/mekf/{k}/flags"] = c["flags"]
        x1, out = f["mekf_tick"](c["state"], sens, c["flags"], est)
        _store_state(rec, f"out/mekf/{k}/mekf_tick", np.array(x1).ravel())
        for n, v in abi.MEKF_OUTPUT.split(np.array(out).ravel()).items():
            rec[f"out/mekf/{k}/mekf_tick/out/{n}"] = v
        for name in ("mekf_cov_a", "mekf_cov_b", "mekf_gyro", "mekf_acc", "mekf_joseph_a",
                     "mekf_joseph_b", "mekf_joseph_c"):
            _store_state(rec, f"out/mekf/{k}/{name}", np.array(f[name](c["state"], est)).ravel())
        rec[f"out/mekf/{k}/mekf_attitude"] = np.array(f["mekf_attitude"](c["state"])).ravel()
        _store_state(rec, f"out/mekf/{k}/mekf_init",
                     np.array(f["mekf_init"](sens, c["flags"], est)).ravel())
        r3d = _unit(np.array([0.7, 0.1, 0.7, 0.05]) + 0.01 * k)
        w3d = np.array([0.1, -0.2, 0.05])
        res = step(c["state"], sens, c["flags"], rt, est, r3d, w3d)
        _store_state(rec, f"out/mekf/{k}/gimbal_step", np.array(res[0]).ravel())
        for n, v in zip(step.name_out()[1:], res[1:]):
            rec[f"out/mekf/{k}/gimbal_step/{n}"] = np.array(v).ravel()
        rec[f"in/mekf/{k}/r3d"], rec[f"in/mekf/{k}/omega3d"] = r3d, w3d
    return rec


def save(rec: dict, path: Path = PATH) -> None:
    """One flat array with the keys and their sizes (one zip member per key would be 20x larger);
    the shapes of matrix outputs are not kept: comparisons are entry by entry."""
    keys = sorted(rec)
    vals = [np.ravel(rec[k]).astype(float) for k in keys]
    np.savez_compressed(path, keys=np.array(keys), sizes=np.array([v.size for v in vals]),
                        values=np.concatenate(vals))


def load(path: Path = PATH) -> dict:
    d = np.load(path)
    parts = np.split(d["values"], np.cumsum(d["sizes"])[:-1])
    return dict(zip(d["keys"].tolist(), parts))


def _store_state(rec, prefix, x):
    for n, v in abi.STATE.split(x).items():
        rec[f"{prefix}/state/{n}"] = v


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--update", action="store_true", help="rewrite the record")
    if ap.parse_args().update:
        save(record())
        print(f"wrote {PATH}")
