"""Simulation scenarios: forced base motion q_I(t) and the desired camera rate, given analytically.

Everything is an SX expression of the time t, so the first and second derivatives handed to the
plant (omega_0^{I0}, its derivative, dp, ddp) are exact, by symbolic differentiation.

Scenario ``paper`` (mimics Fig. 4 of the paper, "the fastest motions expected in the real
application"), 10 s, about the gimbal's nominal handle attitude and along its camera axes (the
parameter file's [scenario]; the values below are the paper gimbal's):
* base rotation, eq. (6): phi = 15 deg sin(2 pi 1.0 Hz t), theta = 90 deg + 10 deg sin(2 pi 0.7 Hz t + 1),
  psi = 15 deg sin(2 pi 1.2 Hz t + 0.5): up to 15 deg at 1.2 Hz, i.e. ~110 deg/s and ~850 deg/s^2;
* base translation: p_i = a_i / w_i^2 sin(w_i t + phase_i) with a = 5 m/s^2 on each axis at 1.0, 1.3
  and 0.8 Hz: +-5 m/s^2 handle accelerations (12.7 cm, 7.5 cm, 19.8 cm displacement);
* all base motion fades in over the first second with a quintic smoothstep, so that the gimbal
  starts at rest without an initial transient;
* desired camera rate omega_{3,d}^{I3} (frame 3): a pan about x3 (vertical at the start) peaking at
  60 deg/s between 2.0 and 4.5 s (75 deg in all), a tilt about y3 of +30 deg/s (5.0-7.0 s) and
  -30 deg/s (7.5-9.5 s), a roll about z3 of 20 deg/s (3.0-5.0 s); each a sin^2 bump, integrated
  into r_{I,d}^3 by the simulator (eq. 10), starting from r_{I,d}^3(0) = r_I^3(0) at the
  scenario's start joints.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from . import kinematics as kin
from .params import Shot, paper_shot

__all__ = ["Scenario", "SHAKE_HZ", "HAND_TREMOR", "paper_scenario", "handheld_scenario",
           "follow_scenario", "SCENARIOS", "get_scenario"]

DEG = np.pi / 180


def _smoothstep(t, t0, t1):
    x = ca.fmin(ca.fmax((t - t0) / (t1 - t0), 0), 1)
    return x ** 3 * (10 - 15 * x + 6 * x ** 2)


def _bump(t, t0, t1):
    """sin^2 window on [t0, t1], zero outside (C1)."""
    x = (t - t0) / (t1 - t0)
    return ca.if_else(ca.logic_and(x > 0, x < 1), ca.sin(np.pi * x) ** 2, 0)


# the paper's handle motion: the frequencies of its roll, pitch and yaw [Hz] (eq. 6's phi,
# theta, psi)
SHAKE_HZ = (1.0, 0.7, 1.2)


@dataclass(frozen=True)
class Scenario:
    name: str
    duration: float                 # s
    base: ca.Function               # t -> r0, omega0, domega0, p, dp, ddp
    omega3d: ca.Function            # t -> desired camera rate (frame 3) [rad/s]
    description: str
    angles: ca.Function | None = None   # t -> [phi, theta, psi] of eq. (6) [rad], for plots
    joints: np.ndarray | None = None    # q at the start [rad] (None: 0)


def _base_function(r0, p, t):
    dr0 = ca.jacobian(r0, t)
    ddr0 = ca.jacobian(dr0, t)
    omega0 = kin.omega_from_quat_rate(r0, dr0)
    domega0 = kin.domega_from_quat_rate(r0, dr0, ddr0)
    dp = ca.jacobian(p, t)
    ddp = ca.jacobian(dp, t)
    return ca.Function("base_motion", [t], [r0, omega0, domega0, p, dp, ddp], ["t"],
                       ["r0", "omega0", "domega0", "p", "dp", "ddp"])


def _handle(shot: Shot, t, phi_t, theta_t, psi_t):
    """Eq. (6) at the shot's nominal handle attitude plus the motion (a zero angle adds nothing)."""
    phi0, theta0, psi0 = (float(x) for x in shot.handle_attitude)
    add = lambda a, b: b if a == 0 else a + b       # noqa: E731
    return add(phi0, phi_t), add(theta0, theta_t), add(psi0, psi_t)


def _camera_moves(shot: Shot, pan, tilt, roll):
    """The desired camera rate (frame 3) of pan, tilt and roll rates about the shot's axes."""
    return (kin.scaled_axis(shot.pan_axis, pan) + kin.scaled_axis(shot.tilt_axis, tilt)
            + kin.scaled_axis(shot.roll_axis, roll))


def paper_scenario(shot: Shot | None = None) -> Scenario:
    """The paper's shot (module docstring) about the nominal handle attitude and along the camera
    axes of ``shot`` (a parameter file's [scenario]; default: the paper's gimbal)."""
    shot = shot or paper_shot()
    t = ca.SX.sym("t")
    env = _smoothstep(t, 0.0, 1.0)
    w = 2 * np.pi
    f_phi, f_theta, f_psi = SHAKE_HZ
    phi, theta, psi = _handle(shot, t, env * 15 * DEG * ca.sin(w * f_phi * t),
                              env * 10 * DEG * ca.sin(w * f_theta * t + 1.0),
                              env * 15 * DEG * ca.sin(w * f_psi * t + 0.5))
    r0 = kin.r_I0_euler(phi, theta, psi)
    acc, freq, phase = 5.0, np.array([1.0, 1.3, 0.8]), np.array([0.0, 0.7, 1.9])
    p = ca.vertcat(*[env * acc / (w * f) ** 2 * ca.sin(w * f * t + ph)
                     for f, ph in zip(freq, phase)])
    omega3d = _camera_moves(shot, 60 * DEG * _bump(t, 2.0, 4.5),
                            30 * DEG * (_bump(t, 5.0, 7.0) - _bump(t, 7.5, 9.5)),
                            20 * DEG * _bump(t, 3.0, 5.0))
    return Scenario("paper", 10.0, _base_function(r0, p, t),
                    ca.Function("omega3d", [t], [omega3d], ["t"], ["omega3d"]),
                    __doc__.split("Scenario ``paper``")[1].strip(),
                    ca.Function("angles", [t], [ca.vertcat(phi, theta, psi)]), shot.joints)


def still_scenario(shot: Shot | None = None, duration: float = 10.0) -> Scenario:
    """Base at rest at the nominal attitude, no camera motion."""
    shot = shot or paper_shot()
    t = ca.SX.sym("t")
    phi, theta, psi = (float(x) + 0 * t for x in shot.handle_attitude)
    r0 = kin.r_I0_euler(phi, theta, psi)
    return Scenario("still", duration, _base_function(r0, ca.SX.zeros(3) + 0 * t, t),
                    ca.Function("omega3d", [t], [ca.SX.zeros(3) + 0 * t]), "base at rest",
                    ca.Function("angles", [t], [ca.vertcat(phi, theta, psi)]), shot.joints)


# a hand holding the gimbal "still" (the power-up's hand-held variant): per Euler angle of eq.
# (6), the body's sway and the hand's physiological tremor, (amplitude [deg], frequency [Hz]);
# each angle's phases differ. The rate is about 2 deg/s RMS per angle, the tremor's near half
# of it; the sway moves the handle by 3 mm at 0.4 Hz along each axis.
HAND_TREMOR = ((0.30, 0.4), (0.20, 1.1), (0.02, 8.5), (0.015, 10.5))
HAND_SWAY_M = 0.003


def handheld_scenario(shot: Shot | None = None, duration: float = 10.0) -> Scenario:
    """The handle in a hand that holds it still (HAND_TREMOR about the nominal attitude,
    HAND_SWAY_M of translation), no camera motion: the hand-held power-up."""
    shot = shot or paper_shot()
    t = ca.SX.sym("t")
    w = 2 * np.pi
    angles = [sum(a * DEG * ca.sin(w * f * t + 1.3 * i + 0.7 * j)
                  for j, (a, f) in enumerate(HAND_TREMOR)) for i in range(3)]
    phi, theta, psi = _handle(shot, t, *angles)
    r0 = kin.r_I0_euler(phi, theta, psi)
    p = ca.vertcat(*[HAND_SWAY_M * ca.sin(w * 0.4 * t + 2.1 * i) for i in range(3)])
    return Scenario("handheld", duration, _base_function(r0, p, t),
                    ca.Function("omega3d", [t], [ca.SX.zeros(3) + 0 * t]),
                    "a hand holding the handle still: sway and tremor",
                    ca.Function("angles", [t], [ca.vertcat(phi, theta, psi)]), shot.joints)


def follow_scenario(shot: Shot | None = None, shake: bool = True) -> Scenario:
    """The paper's handle motion (base rotation and translation) plus a turn and a tilt of the
    handle, for the set-point generator (gimbalgen.studies.follow_sil drives the camera with it;
    here the camera is only held, omega3d = 0), 26 s: the heading turns at 30 deg/s from 3 to
    9 s (180 deg, 0.3 s smooth ramps at each end), the handle tilts by 20 deg from 11 to 13 s
    (a smoothstep). ``shake=False``: the turn and the tilt alone ("follow_calm")."""
    shot = shot or paper_shot()
    t = ca.SX.sym("t")
    env = _smoothstep(t, 0.0, 1.0) * (1.0 if shake else 0.0)
    w = 2 * np.pi
    ramp = 30 * DEG * _ramp_integral(t, 3.0, 9.0, 0.3)
    tilt = 20 * DEG * _smoothstep(t, 11.0, 13.0)
    f_phi, f_theta, f_psi = SHAKE_HZ
    phi, theta, psi = _handle(shot, t, env * 15 * DEG * ca.sin(w * f_phi * t),
                              env * 10 * DEG * ca.sin(w * f_theta * t + 1.0) + tilt,
                              env * 15 * DEG * ca.sin(w * f_psi * t + 0.5) + ramp)
    r0 = kin.r_I0_euler(phi, theta, psi)
    acc, freq, phase = 5.0, np.array([1.0, 1.3, 0.8]), np.array([0.0, 0.7, 1.9])
    p = ca.vertcat(*[env * acc / (w * f) ** 2 * ca.sin(w * f * t + ph)
                     for f, ph in zip(freq, phase)])
    return Scenario("follow" if shake else "follow_calm", 26.0, _base_function(r0, p, t),
                    ca.Function("omega3d", [t], [ca.SX.zeros(3) + 0 * t]),
                    follow_scenario.__doc__.split("\n\n")[0],
                    ca.Function("angles", [t], [ca.vertcat(phi, theta, psi)]), shot.joints)


def _ramp_integral(t, t0, t1, tr):
    """The time integral of a unit rate that rises over tr from t0 and falls over tr to t1
    (quintic smoothsteps): 0 before t0, t1 - t0 - tr after t1."""
    def smooth_int(a, b):      # integral of smoothstep(t, a, b) from a to t
        x = ca.fmin(ca.fmax((t - a) / (b - a), 0), 1)
        inside = (b - a) * (x ** 4 * (2.5 - 3 * x + x ** 2))
        return ca.if_else(t > b, (b - a) / 2 + (t - b), inside)
    return smooth_int(t0, t0 + tr) - smooth_int(t1 - tr, t1)


def follow_calm_scenario(shot: Shot | None = None) -> Scenario:
    """follow_scenario's turn and tilt without the paper's handle motion."""
    return follow_scenario(shot, shake=False)


SCENARIOS = {"paper": paper_scenario, "still": still_scenario, "handheld": handheld_scenario,
             "follow": follow_scenario, "follow_calm": follow_calm_scenario}


def get_scenario(name: str, shot: Shot | None = None) -> Scenario:
    """A scenario by name, on the gimbal whose [scenario] is ``shot`` (default: the paper's)."""
    try:
        make = SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r} (known: {', '.join(SCENARIOS)})") from None
    return make(shot)
