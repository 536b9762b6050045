"""The still block (docs/mekf.md): on a handle held still the estimator learns the rate its
attitude propagation integrates about the vertical, the heading's drift, better than a plain
average of IMU0's gyro over the same samples; it stays off on a hand's tremor, a turn and a
moving joint. The truth is the simulation's (gimbalgen.studies.still), seeded."""
import dataclasses

import casadi as ca
import numpy as np
import pytest

from gimbalgen import kinematics as kin
from gimbalgen.scenario import get_scenario
from gimbalgen.sensors import SensorSim
from gimbalgen.studies import still

SEEDS = range(1, 9)


@pytest.fixture(scope="module", params=["float", "double"])
def still_runs(request, model):
    return request.param, [still.calibrate(model, "still", s, real=request.param) for s in SEEDS]


def test_still_block_beats_the_plain_average(still_runs, model, params):
    """RMS over 8 power-ups of the drift rate left: the estimate's below IMU0's whole-phase
    average, and as the still block's samples make it, within a factor 1.5 of
    sigma sqrt(1/2 / N) (the mean of both gyros' white noise over its N samples)."""
    real, cals = still_runs
    mekf = np.sqrt(np.mean([c.mekf ** 2 for c in cals]))
    plain = np.sqrt(np.mean([c.plain ** 2 for c in cals]))
    assert all(c.ready for c in cals)
    assert mekf < 0.9 * plain, (real, mekf, plain)
    sg = SensorSim(params).sg                   # rad/s per sample
    n = 10 * min(c.still_windows for c in cals)
    assert n >= 1500                                  # READY at 0.1 s, the block from 0.2 s
    theory = sg * np.sqrt(0.5 / n) * still.RAD_S_TO_DEG_MIN
    assert 0.5 < mekf / theory < 1.5, (real, mekf, theory)


def test_no_still_block_in_a_hand(model):
    """A hand's sway and tremor (scenario handheld) are no still handle."""
    for seed in (1, 2):
        c = still.calibrate(model, "handheld", seed, real="float")
        assert c.ready and c.still_windows == 0, c


def test_no_still_block_on_a_slow_turn(model, params):
    """The handle still through the power-up and 1 s after it, then turning at 1 deg/s about
    the vertical, the camera carried along (joints held): the turn ends the still run (the rate
    test, mean square within 2 gyro-noise sigmas) and is not taken for bias. (A turn through
    the power-up itself is: no gyro tells it from a bias, IMU0's plain average neither.)"""
    base = get_scenario("still", params.scenario)
    t = ca.SX.sym("t")
    phi, theta, psi = (float(x) for x in params.scenario.handle_attitude)
    turn = np.deg2rad(1.0) * ca.if_else(t > 1.0, t - 1.0, 0)
    r0 = kin.r_I0_euler(phi + 0 * t, theta + 0 * t, psi + turn)
    dr0 = ca.jacobian(r0, t)
    ddr0 = ca.jacobian(dr0, t)
    zero = ca.SX.zeros(3) + 0 * t
    sc = dataclasses.replace(base, name="turn_1dps", base=ca.Function(
        "base_motion", [t], [r0, kin.omega_from_quat_rate(r0, dr0),
                             kin.domega_from_quat_rate(r0, dr0, ddr0), zero, zero, zero]))
    c = still.calibrate(model, sc, 1, t_still=3.0, real="float")
    calm = still.calibrate(model, "still", 1, t_still=1.0, real="float")
    assert c.ready and c.still_windows == 0, c
    assert abs(c.mekf - calm.mekf) < 0.5, (c, calm)          # deg/min; the turn is 60


def test_no_still_block_on_moving_joints(model):
    """The handle still, the joints sweeping (the camera moving on it): refused by the joint
    test, since eq. (9)'s residual errs with the joints' speed."""
    c = still.calibrate(model, "still", 1, real="float", sweep=True)
    assert c.ready and c.still_windows == 0, c
