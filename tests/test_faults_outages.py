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


SHORT_BLACKOUTS = [f for f in F.FAULTS if f.name in F.BLACKOUTS and f.duration <= 0.1]


@pytest.mark.parametrize("t0", F.ONSETS)
@pytest.mark.parametrize("fault", SHORT_BLACKOUTS, ids=[f.name for f in SHORT_BLACKOUTS])
def test_short_blackout_anywhere_in_the_shot(model, fault, t0):  # noqa: F811
    """Every sensor reading 0, or NaN, for 100 ms from each of the onset sweep's instants: the
    whole camera error (heading included: the hold's integral is corrected when the gyros are
    back) back within 0.5 deg within 5 s. From 6 s, where the hand turns fast, the monitor
    once stayed alarmed for good (zero torque, the camera 180 deg off): it takes the encoders
    again when every sensor reads."""
    r = F.run_fault(model, fault, "float", seed=1, t0=t0)
    check(r, fault)
    assert "MEKF_DEGRADED" in r.flags, r
