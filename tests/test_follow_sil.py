"""The set-point generator in the closed loop with everything real (gimbalgen.studies.follow_sil):
the generated gimbal_follow_step on the previous tick's estimate drives the full plant through
the `follow` scenario (the paper's handle motion, a 180 deg turn at 30 deg/s, a 20 deg tilt) and
`follow_calm` (the turn and the tilt alone), with the study's operator script. Asserted: the
figures the generator meets (docs/results.md has all of them, the ones it does not meet with the
paper's shake included). Seeded."""
import numpy as np
import pytest

from gimbalgen.studies import follow_sil


@pytest.fixture(scope="module")
def runs():
    out = {}
    for name in ("follow", "follow_calm"):
        log = follow_sil.run(seed=1, scenario=name)
        assert np.all(np.isfinite(log["tau"])) and np.all(np.isfinite(log["setpoint"]))
        out[name] = follow_sil.figures(log)
    return out


@pytest.fixture(params=["follow", "follow_calm"])
def fig(runs, request):
    return request.param, runs[request.param]


def test_pan_follow_smooth_and_accurate(fig):
    name, f = fig
    # the camera's rate above 2 Hz while panning through the turn
    assert f["camera_rate_above_2hz_rms_pan_deg_s"] <= 0.5, f
    # alpha, beta: the camera against the generated set-point, everything real
    assert max(f["err_max_deg"][:2]) <= 0.3, f["err_max_deg"]
    assert f["overshoot_pct"] <= 1.0, f
    assert f["lock_drift_setpoint_deg_min"] < 0.01
    assert f["switch_torque_step_pct"] <= 5.0, f
    # the steady lag rate tau + deadband (with the shake: fitted with the shake's frequencies)
    assert abs(f["pan_lag_error_pct"]) <= 5.0, f


def test_shake_free_fit_takes_the_mean_out_of_a_shake():
    """On a synthetic lag (a mean plus the paper's shake frequencies, their sums and a
    difference) over the study's window: the plain window mean is off, the fit is not."""
    t = np.arange(*follow_sil.LAG_WINDOW, 1e-3)
    mean, slope = 0.16, 0.52
    x = mean + slope * (t - t.mean())
    for k, (f, a) in enumerate(((1.2, 0.25), (0.7, 0.1), (1.0, 0.1), (2.2, 0.03), (0.5, 0.02))):
        x = x + a * np.sin(2 * np.pi * f * t + k)
    fit = follow_sil._shake_free_fit(t, x, True)
    assert abs(fit[0] - mean) < 1e-6 and abs(fit[1] - slope) < 1e-6
    plain = follow_sil._shake_free_fit(t, x - slope * (t - t.mean()), False)[0]
    assert abs(plain - mean) < 1e-6
    assert abs(np.mean(x) - mean) > 1e-3 or abs(np.polyfit(t, x, 1)[0] - slope) > 1e-3


def test_recenter_90deg(fig):
    """A 90 deg recenter to the handle's heading (through the generator's HEADING_TAU lag: with
    the paper's shake the raw heading swings by tens of degrees at 1.2 Hz, no target)."""
    _, f = fig
    assert abs(abs(f["recenter_deg"]) - 90) < 2.0, f["recenter_deg"]
    assert f["recenter_within_1deg_s"] <= 1.5 and f["recenter_done_s"] <= 1.5, f
    assert f["recenter_overshoot_deg"] <= 0.5, f
