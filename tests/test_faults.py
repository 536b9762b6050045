"""The sensor-fault campaign (gimbalgen.studies.faults) in the closed loop, float: the paper
shot with everything real -- simulated sensors, the generated C estimator and controller, the
full plant -- and one fault from 3 s into the motion, or at the power-up (the first samples, 2 s
before the motion), the motion going on until 60 s after the fault's end. Seeded (sensor seed
1). The faults that take sensors away (outages, blackouts, power-ups) are in
test_faults_outages.py, the double-precision cases in test_faults_double.py (a file per xdist
worker).

For every fault: the torque stays finite, the fault is flagged within 20 ms, no torque stays at
tau_max longer than the fault plus 100 ms, the camera's tilt (horizon and pitch) is back within
0.5 deg within 5 s of the fault's end and below 0.3 deg 60 s after it. Where some sensor still
measures the motion, the whole camera error is back within 0.5 deg within 5 s, and 60 s after
the fault it is below 0.3 deg and within 0.05 deg of a fault-free run's (the heading drifts
without a fault too: docs/results.md). Where every sensor is gone at once (all reading 0, NaN bursts), the heading
turned during the blackout is lost for good, since no sensor observes heading: a 100 ms
blackout's is corrected on its end (docs/mekf.md, degraded torque) and held to the 5 s figures
above, a longer one's only to the tilt; 60 s on, both only to the tilt.
"""
import pytest

from gimbalgen import load_params
from gimbalgen.model import GimbalModel
from gimbalgen.studies import faults as F

BLACKOUTS = F.BLACKOUTS
LONG_BLACKOUTS = ("nan_1s",)    # longer than the hold the first gyro tick corrects
LATE_MARGIN = 0.05      # deg: a fault's lasting trace in the error, against the fault-free run


@pytest.fixture(scope="module")
def model():
    return GimbalModel(load_params())


@pytest.fixture(scope="module")
def fault_free(model):
    """The fault-free run, as long as the longest faulted one."""
    return F.run_shot(model, F.NO_FAULT, "float", 1, until=F.baseline_until())


def check(r, fault):
    assert r.tau_finite
    assert r.flag_ms <= 20, r
    assert r.saturated_s <= fault.duration + 0.1, r
    assert r.tilt_recover_s <= F.SETTLE_S, r
    if fault.name not in LONG_BLACKOUTS:
        assert r.recover_s <= F.SETTLE_S, r
        assert r.end_deg < F.RECOVER_DEG, r


LYING = [f for f in F.FAULTS if f.sensor not in ("all", "imu0", "imu3")]     # sensors that lie


def check_late(model, fault_free, fault):
    r = F.run_fault(model, fault, "float", seed=1, late=True)
    check(r, fault)
    assert r.late_tilt_deg < F.LATE_DEG, r
    if fault.name not in BLACKOUTS:
        assert r.late_deg < F.LATE_DEG, r
        base = F.late_figures(fault_free, fault.t0 + fault.duration)[0]
        assert r.late_deg <= base + LATE_MARGIN, (r, base)


@pytest.mark.parametrize("fault", LYING, ids=[f.name for f in LYING])
def test_fault_is_flagged_and_survived(model, fault_free, fault):
    check_late(model, fault_free, fault)


def test_blackout_seeds_takes_the_campaigns_runs_and_reports_each_seed():
    """The by-seed table reuses the runs it is given (no simulation here) and counts against
    LATE_DEG the late error, not the fault-free run's beside it."""
    def res(name, seed, late, base, real="float"):
        nan = float("nan")
        return F.FaultResult(name, real, seed, 0.0, (), 1.0, nan, 0.0, 0.1, 0.0, True, 0.0,
                             0.05, 0.05, late, 0.03, late, base)
    done = [res(n, s, 0.1 * s, 0.05 * s) for n in BLACKOUTS for s in (2, 1, 3)]
    done += [res("gyro_spike", 1, 9.0, 0.1), res("nan_1s", 1, 9.0, 0.1, real="double")]
    rows = F.blackout_seeds(None, seeds=(1, 2, 3), done=done)
    assert [(r.fault, r.seed) for r in rows] == [(n, s) for n in BLACKOUTS for s in (1, 2, 3)]
    assert all(r.real == "float" for r in rows)
    table = F.seeds_report(rows)
    line = next(x for x in table if x.startswith("| nan_100ms |"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells == ["nan_100ms", "0.100 (0.050)", "0.200 (0.100)", "0.300 (0.150)", "2/3",
                     "+0.150"]
