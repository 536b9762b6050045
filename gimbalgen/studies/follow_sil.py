"""The set-point generator in the closed loop (issue 15's SIL figures): the full plant with
everything real (simulated IMUs and encoders, the generated float MEKF and controller), the
generated gimbal_follow_step making the set-point from the previous tick's estimate as
firmware_c's tick does, on the ``follow`` scenario (the paper's handle motion, a 180 deg turn of
the heading at 30 deg/s, a 20 deg tilt of the handle) with an operator's script: LOCK, PAN
through the turn and the tilt, PAN_TILT, a yaw stick in LOCK, a recenter, FPV, LOCK.

    python -m gimbalgen.studies.follow_sil --out out/follow/report.md

Figures (docs/follow.md):

* pan-follow lag over the turn's steady part, against rate tau + deadband (the follow law's
  steady state for a constant handle rate). The handle also shakes (the paper's motion, tens of
  degrees of heading at 0.7-1.2 Hz): the lag and the handle's rate are least-squares fits of a
  mean (and a trend) together with sinusoids at the shake's frequencies, their sums and
  differences (each with a whole period in the window), so that the window's part of a shake
  period does not bias them; the plain window means are reported too;
* the overshoot after the turn, against the turn;
* the camera's rate above 2 Hz (RMS);
* alpha, beta, gamma of eq. (32): the camera against the generated set-point;
* the recenter (its size, time, overshoot), against its target: the handle's heading through
  the generator's HEADING_TAU lag;
* the drift of the set-point and of the camera in LOCK without a stick.
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import casadi as ca
import matplotlib

matplotlib.use("Agg")          # files only, no display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .. import abi, sil  # noqa: E402
from .. import kinematics as kin  # noqa: E402
from ..follow import camera_axes, euler_of, follow_vector  # noqa: E402
from ..model import GimbalModel  # noqa: E402
from ..params import Params, load_params  # noqa: E402
from ..scenario import SHAKE_HZ, get_scenario  # noqa: E402
from ..sensors import split_truth  # noqa: E402

__all__ = ["SCRIPT", "run", "figures", "main", "frd_angles_function", "frd_angles", "wrap_pi",
           "hf_rms"]

DEG = np.pi / 180
NAN4, NAN3 = np.full(4, np.nan), np.full(3, np.nan)
# the operator's script: (from t [s], mode, yaw stick); a RECENTER at RECENTER_AT
SCRIPT = ((-10.0, "LOCK", 0.0), (2.5, "PAN", 0.0), (14.0, "PAN_TILT", 0.0), (16.0, "LOCK", 1.0),
          (17.5, "LOCK", 0.0), (20.0, "FPV", 0.0), (23.0, "LOCK", 0.0))
RECENTER_AT = 18.0
TURN = (3.0, 9.0)             # s: the heading's turn (follow_scenario)
LAG_WINDOW = (5.0, 8.7)       # s: its steady part
OVERSHOOT_WINDOW = (9.0, 10.5)
DRIFT_WINDOW = (23.5, 26.0)
T_STILL = 2.0


def _operator(t: float):
    mode, stick = SCRIPT[0][1], SCRIPT[0][2]
    for t0, m, s in SCRIPT:
        if t >= t0:
            mode, stick = m, s
    return abi.flag(f"GIMBAL_FOLLOW_MODE_{mode}"), stick


class _Generator:
    """The set-point callback of sil.run_closed_loop_mekf: gimbal_follow_step (float C) on the
    last estimate, started at the first READY estimate (before it, the camera's estimate)."""

    def __init__(self, params: Params):
        self.gen = sil.FollowC(params, "float")
        self.started, self.calls = False, 0
        self.log = []                     # (t, status, mode, yaw offset, h_lp) per tick
        self.r0 = []                      # the estimate r0 it was handed
        self._offset = abi.FOLLOW_STATE.slice("offset")
        self._h_lp = abi.FOLLOW_STATE.slice("h_lp")

    def __call__(self, t, est):
        self.calls += 1
        ready = self.calls > 1 and not est.status & abi.flag("GIMBAL_MEKF_NOT_READY")
        r0, r3 = np.array(list(est.r0)), np.array(list(est.r3))
        self.r0.append(r0 if abs(r0 @ r0 - 1) < 1e-3 else np.array([1.0, 0, 0, 0]))
        if not ready:
            self.log.append((t, 0, 0, 0.0, 0.0))
            return (r3 if abs(r3 @ r3 - 1) < 1e-3 else np.array([1.0, 0, 0, 0])), np.zeros(3)
        if not self.started:
            self.gen.init(r3, r0)
            self.started = True
        mode, stick = _operator(t)
        cmd = abi.flag("GIMBAL_FOLLOW_RECENTER") if abs(t - RECENTER_AT) < 5e-4 else 0
        u = dict(r0=r0, r3=r3, joystick=np.array([stick, 0.0, 0.0]), ext_q=NAN4, ext_rate=NAN3)
        r3d, w3d, status = self.gen.step(u, mode, cmd)
        self.log.append((t, status, mode, float(self.gen.state[self._offset][0]),
                         float(self.gen.state[self._h_lp][0])))
        return r3d, w3d


def frd_angles_function(M) -> ca.Function:
    """(yaw, pitch, roll) of the FRD frame T R(r) M of a quaternion (docs/follow.md)."""
    r = ca.SX.sym("r", 4)
    a, _ = euler_of(ca.DM(np.diag([1.0, -1.0, -1.0])) @ kin.quat_rotmat(r) @ ca.DM(M))
    return ca.Function("frd_angles", [r], [a]).map(1 << 15)


def frd_angles(fn, R: np.ndarray) -> np.ndarray:
    out = []
    for k in range(0, len(R), 1 << 15):
        block = np.zeros((1 << 15, 4))
        block[:, 0] = 1
        n = min(1 << 15, len(R) - k)
        block[:n] = R[k:k + n]
        out.append(np.array(fn(block.T)).T[:n])
    return np.vstack(out)


def run(params: Params | None = None, seed: int = 1, scenario: str = "follow") -> dict:
    """The closed loop and its logs: t, the handle's, set-point's and camera's (true) angles,
    the camera's true body rate, the errors, the generator's flags. ``scenario``: "follow", or
    "follow_calm" (the turn and the tilt without the paper's handle motion)."""
    params = params or load_params()
    model = GimbalModel(params)
    gen = _Generator(params)
    res = sil.run_closed_loop_mekf(model, get_scenario(scenario, params.scenario), "float",
                                   t_still=T_STILL, seed=seed, setpoint=gen)
    fn = frd_angles_function(camera_axes(params))
    tr = split_truth(res.truth)
    return dict(t=res.t, handle=frd_angles(fn, res.r0_true), setpoint=frd_angles(fn, res.r3d),
                handle_est=frd_angles(fn, np.array(gen.r0)),
                camera=frd_angles(fn, tr["r3"]), omega3=tr["omega3"], err=res.err_abg,
                status=np.array([g[1] for g in gen.log], np.uint32),
                mode=np.array([g[2] for g in gen.log]),
                offset=np.array([g[3] for g in gen.log]),
                heading_lp=np.array([g[4] for g in gen.log]), tau=res.tau)


def wrap_pi(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _window(t, w):
    return (t >= w[0]) & (t < w[1])


def hf_rms(x: np.ndarray, Ts: float, f0: float = 2.0, seg: float = 8.0) -> float:
    """RMS of x's content above f0 [Hz]: Welch (Hann windows of seg s, half overlapping), so
    that a large motion just below f0 does not leak above it; x (n, k) summed over k."""
    n = int(round(seg / Ts))
    win = np.hanning(n)
    freq = np.fft.rfftfreq(n, Ts)
    power = []
    for k in range(0, len(x) - n + 1, n // 2):
        y = x[k:k + n] - x[k:k + n].mean(axis=0)
        spec = np.fft.rfft(y * win[:, None], axis=0)
        power.append((np.abs(spec[freq >= f0]) ** 2).sum() * 2 / (n * np.sum(win ** 2)))
    return float(np.sqrt(np.mean(power)))


def _shake_free_fit(t: np.ndarray, x: np.ndarray, trend: bool) -> np.ndarray:
    """(mean, [slope]) of x(t) fitted by least squares together with sinusoids at SHAKE_HZ,
    their sums, doubles and differences, those with a whole period or more within t's span."""
    f0 = sorted(SHAKE_HZ)
    freqs = {a + b for i, a in enumerate(f0) for b in f0[i:]} | set(f0)
    freqs |= {abs(a - b) for i, a in enumerate(f0) for b in f0[i + 1:]}
    tt = t - t.mean()
    cols = [np.ones_like(tt)] + ([tt] if trend else [])
    for f in sorted(freqs):
        if f * (t[-1] - t[0]) >= 1.0:
            cols += [np.sin(2 * np.pi * f * tt), np.cos(2 * np.pi * f * tt)]
    return np.linalg.lstsq(np.column_stack(cols), x, rcond=None)[0][:2 if trend else 1]


def _moving_mean(x: np.ndarray, n: int) -> np.ndarray:
    return np.convolve(x, np.ones(n) / n, mode="same")


def figures(log: dict, params: Params | None = None) -> dict:
    """The issue's figures from a run's logs (module docstring)."""
    params = params or load_params()
    Ts = params.controller.Ts
    t, h, s, c = log["t"], log["handle"], log["setpoint"], log["camera"]
    fp = abi.FOLLOW_PARAMS.split(follow_vector(params))
    tau, dead = float(fp["follow_tau"][0]), float(fp["deadband"][0])
    # the follow's lag: the handle's heading as the generator has it (the estimate) plus the
    # offset captured at the switch, less the set-point, against the handle's mean rate over the
    # window (the shake's part included); the camera's against the true heading
    lag_w = _window(t, LAG_WINDOW)
    h_u = np.unwrap(h[:, 0])
    turn = float(h_u[t >= TURN[1]][0] - h_u[t >= TURN[0]][0])
    sgn = np.sign(turn)
    follow_err = wrap_pi(log["handle_est"][:, 0] + log["offset"] - s[:, 0]) * sgn
    cam_err = wrap_pi(h[:, 0] + log["offset"] - c[:, 0]) * sgn
    lag = float(_shake_free_fit(t[lag_w], follow_err[lag_w], False)[0])
    lag_cam = float(_shake_free_fit(t[lag_w], cam_err[lag_w], False)[0])
    rate = float(abs(_shake_free_fit(t[lag_w], h_u[lag_w], True)[1]))
    expect = rate * tau + dead
    lag_plain = float(np.mean(follow_err[lag_w]))
    expect_plain = float(abs(np.polyfit(t[lag_w], h_u[lag_w], 1)[0])) * tau + dead
    # after the turn: the set-point past the handle, both averaged over the shake's periods
    ov = _window(t, OVERSHOOT_WINDOW)
    avg = int(round(1.0 / Ts))
    past = -_moving_mean(follow_err, avg)[ov]
    overshoot = float(max(0.0, np.max(past[avg // 2:-avg // 2])))
    # the camera's rate above 2 Hz (after the start), all of it and in PAN
    run_w = t >= 0
    rate_hf = hf_rms(log["omega3"][run_w], Ts)
    pan_w = _window(t, (SCRIPT[1][0], SCRIPT[2][0]))
    rate_hf_pan = hf_rms(log["omega3"][pan_w], Ts)
    err = np.abs(log["err"][run_w]).max(axis=0)
    # the recenter: from RECENTER_AT to the first tick within 1 deg of its target (the
    # handle's heading through the generator's lag), the overshoot past it from there while
    # RECENTERING (after it, in LOCK, the set-point holds and the heading goes on moving)
    k0 = int(np.argmax(t >= RECENTER_AT))
    k_fpv = int(np.argmax(t >= SCRIPT[5][0]))
    target = log["heading_lp"]
    size = float(wrap_pi(s[k0, 0] - target[k0]))
    gap = wrap_pi(s[k0:k_fpv, 0] - target[k0:k_fpv]) * -np.sign(size)
    k_in = int(np.argmax(gap > -1.0 * DEG))
    rec_flag = abi.flag("GIMBAL_FOLLOW_RECENTERING")
    done = np.flatnonzero((log["status"][k0 + 1:k_fpv] & rec_flag) == 0)
    # the torque's step at each switch (its tick and the next), of tau_max
    d_tau = np.abs(np.diff(log["tau"], axis=0)) / params.tau_max
    switches = [t0 for t0, _, _ in SCRIPT if t0 >= 0] + [RECENTER_AT]
    tau_step = max(float(d_tau[int(np.argmax(t >= t0)) - 1:][:2].max()) for t0 in switches)
    # drift: LOCK, no stick
    dw = _window(t, DRIFT_WINDOW)
    minutes = (DRIFT_WINDOW[1] - DRIFT_WINDOW[0]) / 60
    drift_sp = float(np.abs(wrap_pi(s[dw, 0][-1] - s[dw, 0][0])) / minutes)
    drift_cam = float(np.abs(wrap_pi(c[dw, 0][-1] - c[dw, 0][0])) / minutes)
    return {
        "pan_lag_deg": np.degrees(lag), "pan_lag_camera_deg": np.degrees(lag_cam),
        "pan_handle_rate_deg_s": np.degrees(rate),
        "pan_lag_expected_deg": np.degrees(expect), "pan_lag_error_pct": 100 * (lag / expect - 1),
        "pan_lag_plain_deg": np.degrees(lag_plain),
        "pan_lag_plain_error_pct": 100 * (lag_plain / expect_plain - 1),
        "turn_deg": np.degrees(turn), "overshoot_deg": np.degrees(overshoot),
        "overshoot_pct": 100 * overshoot / abs(turn),
        "camera_rate_above_2hz_rms_deg_s": np.degrees(rate_hf),
        "camera_rate_above_2hz_rms_pan_deg_s": np.degrees(rate_hf_pan),
        "err_max_deg": np.degrees(err).tolist(),
        "recenter_deg": np.degrees(size), "recenter_within_1deg_s": float(t[k0 + k_in] - t[k0]),
        "recenter_overshoot_deg": float(np.degrees(max(0.0, np.max(
            gap[k_in:1 + done[0] if len(done) else len(gap)])))),
        "recenter_done_s": float(t[k0 + 1 + done[0]] - t[k0]) if len(done) else None,
        "switch_torque_step_pct": 100 * tau_step,
        "lock_drift_setpoint_deg_min": np.degrees(drift_sp),
        "lock_drift_camera_deg_min": np.degrees(drift_cam),
        "follow_tau_s": tau, "deadband_deg": np.degrees(dead)}


def plot(log: dict, path: Path) -> Path:
    t = log["t"]
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    names = ("yaw", "pitch", "roll")
    for i, ax in enumerate(axes):
        for name, a, style in (("handle", log["handle"], dict(color="0.6", lw=0.8)),
                               ("set-point", log["setpoint"], dict(color="C0", lw=1.4)),
                               ("camera (true)", log["camera"], dict(color="C1", lw=0.8,
                                                                     ls="--"))):
            ax.plot(t, np.degrees(np.unwrap(a[:, i])), label=name, **style)
        ax.set_ylabel(f"{names[i]} [deg]")
        for t0, m, stick in SCRIPT:
            if t0 >= 0:
                ax.axvline(t0, color="k", lw=0.5, alpha=0.4)
                if i == 0:
                    ax.text(t0, 1.01, m + (" + stick" if stick else ""), fontsize=7,
                            transform=ax.get_xaxis_transform(), rotation=30)
        ax.axvline(RECENTER_AT, color="C3", lw=0.8, alpha=0.7)
    axes[0].legend(loc="lower right", fontsize=8)
    axes[-1].set_xlabel("t [s] (red: recenter)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


ROWS = (
    ("pan-follow lag over the turn, set-point (against rate tau + deadband at the handle's "
     "mean rate; both fitted with the shake's frequencies)", lambda f:
     f"{f['pan_lag_deg']:.2f} deg ({f['pan_lag_error_pct']:+.1f} % of "
     f"{f['pan_lag_expected_deg']:.2f} deg at {f['pan_handle_rate_deg_s']:.1f} deg/s)",
     "within 5 %"),
    ("the same, plain means over the window", lambda f: f"{f['pan_lag_plain_deg']:.2f} deg "
     f"({f['pan_lag_plain_error_pct']:+.1f} %)", ""),
    ("pan-follow lag, the camera (true)", lambda f: f"{f['pan_lag_camera_deg']:.2f} deg", ""),
    ("overshoot after the turn (1 s means)", lambda f: f"{f['overshoot_deg']:.3f} deg "
     f"({f['overshoot_pct']:.2f} % of {abs(f['turn_deg']):.0f} deg)", "<= 1 %"),
    ("camera rate above 2 Hz, RMS, PAN through the turn and the tilt (2.5-14 s)", lambda f:
     f"{f['camera_rate_above_2hz_rms_pan_deg_s']:.3f} deg/s", "<= 0.5 deg/s"),
    ("the same over the whole script: PAN_TILT and FPV following the handle, the operator's "
     "full stick and recenter (docs/follow.md)", lambda f:
     f"{f['camera_rate_above_2hz_rms_deg_s']:.3f} deg/s", ""),
    ("max abs alpha, beta, gamma against the set-point", lambda f: ", ".join(
        f"{e:.3f}" for e in f["err_max_deg"]) + " deg", "alpha, beta <= 0.3 deg"),
    ("recenter to the handle's heading (through HEADING_TAU): its size", lambda f: f"{abs(f['recenter_deg']):.1f} deg",
     "90 deg"),
    ("recenter: within 1 deg of its target after", lambda f: f"{f['recenter_within_1deg_s']:.2f} s",
     "1.5 s"),
    ("recenter: past its target by", lambda f: f"{f['recenter_overshoot_deg']:.2f} deg",
     "<= 0.5 deg"),
    ("recenter: RECENTERING ended after", lambda f: "not before FPV"
     if f["recenter_done_s"] is None else f"{f['recenter_done_s']:.2f} s", ""),
    ("torque step at a switch (mode, stick, recenter), of tau_max", lambda f:
     f"{f['switch_torque_step_pct']:.2f} %", "<= 5 %"),
    ("LOCK, no stick: set-point drift", lambda f: f"{f['lock_drift_setpoint_deg_min']:.4f} "
     "deg/min", "< 0.01 deg/min"),
    ("LOCK, no stick: camera drift (true; the estimator's heading drift included)", lambda f:
     f"{f['lock_drift_camera_deg_min']:.3f} deg/min", ""))


def report(figs: dict, pngs: dict) -> str:
    """figs, pngs: scenario -> figures, -> the plot's link."""
    names = list(figs)
    lines = [
        "The `follow` scenario in the closed loop with everything real (simulated IMUs and "
        "encoders, the float MEKF and controller): the paper's handle motion, a 180 deg heading "
        "turn at 30 deg/s (3-9 s) and a 20 deg tilt of the handle (11-13 s); `follow_calm` is "
        "the turn and the tilt alone. The set-point is the generated `gimbal_follow_step` on "
        "the previous tick's estimate, as in firmware_c. The operator: LOCK, then PAN (2.5 s), "
        "PAN_TILT (14 s), LOCK with a full yaw stick (16-17.5 s), a recenter (18 s), FPV (20 s) "
        "and LOCK (23 s).", "",
        "| figure | " + " | ".join(f"`{n}`" for n in names) + " | target |",
        "|---" * (len(names) + 2) + "|"]
    for label, fmt, target in ROWS:
        lines.append(f"| {label} | " + " | ".join(fmt(figs[n]) for n in names) + f" | {target} |")
    lines.append("")
    lines += [f"![{n}: set-point against the handle]({pngs[n]})" for n in names]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("out/follow/report.md"))
    ap.add_argument("--figure", type=Path, help="the plot (default: follow_modes.png beside "
                    "the report)")
    ap.add_argument("--link-base", type=Path, help="the folder the report's link to the plot "
                    "is relative to (default: the report's; docs/ where docs/results.md "
                    "quotes it)")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    figure = a.figure or a.out.parent / "follow_modes.png"
    base = a.link_base or a.out.parent
    figs, pngs = {}, {}
    for name in ("follow", "follow_calm"):
        log = run(seed=a.seed, scenario=name)
        figs[name] = figures(log)
        png = figure.with_name(figure.stem + ("" if name == "follow" else "_calm") + figure.suffix)
        plot(log, png)
        pngs[name] = os.path.relpath(png, base)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    (a.out.parent / "summary.json").write_text(json.dumps(figs, indent=2) + "\n")
    a.out.write_text(report(figs, pngs) + "\n")
    print(a.out.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
