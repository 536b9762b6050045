"""The sensor-fault campaign (gimbalgen.studies.faults) in the closed loop: the paper shot with
everything real -- simulated sensors, the generated C estimator and controller, the full plant
-- and one fault from 3 s into the motion, or at the power-up (the first samples, 2 s before
the motion). Seeded (sensor seed 1).

For every fault: the torque stays finite, the fault is flagged within 20 ms, and no torque stays
at tau_max longer than the fault plus 100 ms. Where some sensor still measures the motion, the
camera is back within 0.5 deg within 5 s of the fault's end. Where every sensor is gone at once
(all reading 0, NaN bursts), the heading turned during the blackout is lost for good (no sensor
observes heading): those are held to the rest only, and docs/results.md reports their figures.
"""
import pytest

from gimbalgen import load_params
from gimbalgen.model import GimbalModel
from gimbalgen.studies import faults as F

BLACKOUTS = ("all_zero_100ms", "nan_100ms", "nan_1s")
DOUBLE = ("encoder_jump", "gyro_railed_100ms", "accel_railed_100ms", "all_zero_100ms",
          "imu0_absent_1s", "power_up_invalid")
CASES = [(f, "float") for f in F.FAULTS] + [(f, "double") for f in F.FAULTS if f.name in DOUBLE]


@pytest.fixture(scope="module")
def model():
    return GimbalModel(load_params())


@pytest.mark.parametrize("fault,real", CASES, ids=[f"{f.name}-{r}" for f, r in CASES])
def test_fault_is_flagged_and_survived(model, fault, real):
    r = F.run_fault(model, fault, real, seed=1)
    assert r.tau_finite
    assert r.flag_ms <= 20, r
    assert r.saturated_s <= fault.duration + 0.1, r
    if fault.name not in BLACKOUTS:
        assert r.recover_s <= F.SETTLE_S, r
        assert r.end_deg < F.RECOVER_DEG, r
