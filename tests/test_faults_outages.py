"""The fault campaign of test_faults.py for the faults that take sensors away: an IMU absent,
every sensor reading 0 or NaN at once, a power-up without valid samples (float, the motion going
on until 60 s after the fault's end)."""
import pytest

from gimbalgen.studies import faults as F

from .test_faults import LYING, check, check_late, fault_free, model  # noqa: F401 (the fixtures)

OUTAGES = [f for f in F.FAULTS if f not in LYING]


@pytest.mark.parametrize("fault", OUTAGES, ids=[f.name for f in OUTAGES])
def test_outage_is_flagged_and_survived(model, fault_free, fault):  # noqa: F811
    check_late(model, fault_free, fault)


def test_blackout_in_a_fast_motion_is_left_behind(model):  # noqa: F811
    """Every sensor reading 0 for 100 ms, 6 s into the motion, where the hand turns fast: the
    monitor, which had blamed all three rate sensors, takes the encoders again (the joints the
    estimate dead-reckoned were too far off for its residual to agree), and the camera's tilt is
    back within 5 s. Before, it stayed alarmed: zero torque for good, the camera 180 deg off."""
    fault = {f.name: f for f in F.FAULTS}["all_zero_100ms"]
    r = F.run_fault(model, fault, "float", seed=1, t0=6.0)
    check(r, fault)
    assert "MEKF_DEGRADED" in r.flags and r.end_deg < 1.0, r
