"""A gimbal manager's MAVLink stream driving the camera in the closed loop (issue 15 item 4): the
full plant with everything real on the paper scenario's handle motion; pymavlink packs a 20 Hz
GIMBAL_DEVICE_SET_ATTITUDE stream (ArduPilot's earth-frame flags ROLL|PITCH|YAW_LOCK), the
device of firmware_c/mavlink (C, through cffi) takes the bytes, its target goes into the
generated set-point generator, whose set-point gimbal_step tracks.

    python -m gimbalgen.studies.mavlink_sil --out out/mavlink/report.md

The shot: the camera tilts down by 30 deg (1-3 s), pans right by 60 deg (2-5 s) and back
(6-9 s), on earth-frame angles, while the handle shakes as in the paper. Reported: the camera
against the generated set-point (alpha, beta, gamma), against the manager's commanded angles,
and the set-point's rate ripple (its part above 10 Hz, half the stream's rate). Needs a
gimbalgen checkout and the development dependencies (pymavlink).
"""
from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from .. import abi, sil
from ..model import GimbalModel
from ..params import load_params
from ..scenario import get_scenario
from ..sensors import split_truth
from ..follow import camera_axes
from .follow_sil import frd_angles, frd_angles_function, hf_rms, wrap_pi
from .mavlink_dev import build_device, client

__all__ = ["shot", "ned_quat", "run", "main"]

DEG = np.pi / 180
HZ = 20
FLAGS = 0x1C            # ROLL_LOCK | PITCH_LOCK | YAW_LOCK: earth frame (ArduPilot)


def _smooth(t, t0, t1):
    x = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return x ** 3 * (10 - 15 * x + 6 * x ** 2)


def shot(t: float) -> np.ndarray:
    """The manager's (yaw, pitch, roll) at t [rad], earth frame."""
    yaw = 60 * DEG * (_smooth(t, 2.0, 5.0) - _smooth(t, 6.0, 9.0))
    return np.array([yaw, -30 * DEG * _smooth(t, 1.0, 3.0), 0.0])


def ned_quat(a) -> list:
    """FRD in NED of Z-Y-X angles (yaw, pitch, roll) [rad]: (w x y z)."""
    cy, sy = np.cos(a[0] / 2), np.sin(a[0] / 2)
    cp, sp = np.cos(a[1] / 2), np.sin(a[1] / 2)
    cr, sr = np.cos(a[2] / 2), np.sin(a[2] / 2)
    return [float(cr * cp * cy + sr * sp * sy), float(sr * cp * cy - cr * sp * sy),
            float(cr * sp * cy + sr * cp * sy), float(cr * cp * sy - sr * sp * cy)]


class _Link:
    """The set-point callback: the stream's frames into the device, its target into the
    generator (LOCK), started at the first READY estimate."""

    def __init__(self, params, dev):
        self.ffi, self.lib = dev
        self.m = self.ffi.new("gimbal_mav*")
        self.lib.gimbal_mav_init(self.m, 1)
        self.inp = self.ffi.new("gimbal_follow_input*")
        self.common, self.mav = client()
        self.gen = sil.FollowC(params, "float")
        self.next_frame, self.started, self.calls = 0.0, False, 0
        self.frames = 0

    def __call__(self, t, est):
        self.calls += 1
        if t >= self.next_frame - 1e-9 and t >= 0:
            msg = self.common.MAVLink_gimbal_device_set_attitude_message(
                1, 154, FLAGS, ned_quat(shot(self.next_frame)), float("nan"), float("nan"),
                float("nan"))
            data = msg.pack(self.mav)
            self.lib.gimbal_mav_rx(self.m, data, len(data))
            self.next_frame += 1.0 / HZ
            self.frames += 1
        r0, r3 = np.array(list(est.r0)), np.array(list(est.r3))
        ready = self.calls > 1 and not est.status & abi.flag("GIMBAL_MEKF_NOT_READY")
        if not ready:
            return (r3 if abs(r3 @ r3 - 1) < 1e-3 else np.array([1.0, 0, 0, 0])), np.zeros(3)
        if not self.started:
            self.gen.init(r3, r0)
            self.started = True
        self.inp.command = 0
        self.lib.gimbal_mav_operator(self.m, self.inp)
        u = dict(r0=r0, r3=r3, joystick=np.zeros(3), ext_q=np.array(list(self.inp.ext_q)),
                 ext_rate=np.array(list(self.inp.ext_rate)))
        r3d, w3d, _ = self.gen.step(u, abi.flag("GIMBAL_FOLLOW_MODE_LOCK"), int(self.inp.command))
        return r3d, w3d


def run(seed: int = 1) -> dict:
    params = load_params()
    with tempfile.TemporaryDirectory(prefix="gg-mav-") as d:
        dev = build_device(Path(d))
    link = _Link(params, dev)
    res = sil.run_closed_loop_mekf(GimbalModel(params), get_scenario("paper", params.scenario),
                                   "float", seed=seed, setpoint=link)
    fn = frd_angles_function(camera_axes(params))
    cam = frd_angles(fn, split_truth(res.truth)["r3"])
    sp = frd_angles(fn, res.r3d)
    want = np.array([shot(t) for t in res.t])
    return dict(t=res.t, camera=cam, setpoint=sp, shot=want, err=res.err_abg,
                frames=link.frames, rx_frames=int(link.m.rx_frames), tau=res.tau)


def figures(log: dict) -> dict:
    t = log["t"]
    w = t >= 1.0
    err = np.abs(log["err"][w])
    # the earth frame is the estimator's: its heading drifts, so the yaw is compared after
    # removing the difference at t = 1 s (the pitch and roll are absolute)
    d = wrap_pi(log["camera"] - log["shot"])
    d[:, 0] -= d[np.argmax(w), 0]
    d = wrap_pi(d)[w]
    rate = np.gradient(np.unwrap(log["setpoint"], axis=0), t, axis=0)
    ripple = hf_rms(rate[t >= 0], float(t[1] - t[0]), f0=HZ / 2, seg=4.0)
    return {"frames_sent": log["frames"], "frames_taken": log["rx_frames"],
            "err_max_deg": np.degrees(err.max(axis=0)).tolist(),
            "err_rms_deg": np.degrees(np.sqrt((err ** 2).mean(axis=0))).tolist(),
            "shot_err_max_deg": np.degrees(np.abs(d).max(axis=0)).tolist(),
            "shot_err_rms_deg": np.degrees(np.sqrt((d ** 2).mean(axis=0))).tolist(),
            "setpoint_rate_ripple_above_10hz_deg_s": float(np.degrees(ripple))}


def report(f: dict) -> str:
    e, er = f["err_max_deg"], f["err_rms_deg"]
    s, sr = f["shot_err_max_deg"], f["shot_err_rms_deg"]
    return "\n".join([
        "The paper scenario's handle motion in the closed loop with everything real; the "
        "set-point from a 20 Hz GIMBAL_DEVICE_SET_ATTITUDE stream packed by pymavlink "
        "(earth frame, ROLL|PITCH|YAW_LOCK as ArduPilot sends it), taken by the MAVLink device "
        "of firmware_c (C) into the generated set-point generator (LOCK). The shot: tilt down "
        "30 deg (1-3 s), pan right 60 deg (2-5 s) and back (6-9 s).", "",
        "| figure | measured | target |", "|---|---|---|",
        f"| frames sent / taken by the device | {f['frames_sent']} / {f['frames_taken']} | all |",
        f"| camera against the set-point: max alpha, beta, gamma | {e[0]:.3f}, {e[1]:.3f}, "
        f"{e[2]:.3f} deg (RMS {er[0]:.3f}, {er[1]:.3f}, {er[2]:.3f}) | |",
        f"| camera against the commanded shot: max yaw, pitch, roll | {s[0]:.2f}, {s[1]:.2f}, "
        f"{s[2]:.2f} deg (RMS {sr[0]:.2f}, {sr[1]:.2f}, {sr[2]:.2f}); the yaw less the "
        "estimator's heading at 1 s, and the generator's ext_tau lag included | |",
        f"| set-point rate ripple above 10 Hz, RMS | "
        f"{f['setpoint_rate_ripple_above_10hz_deg_s']:.3f} deg/s | <= 1 deg/s |"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("out/mavlink/report.md"))
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    f = figures(run(seed=a.seed))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    (a.out.parent / "summary.json").write_text(json.dumps(f, indent=2) + "\n")
    a.out.write_text(report(f) + "\n")
    print(a.out.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
