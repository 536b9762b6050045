"""The fault campaign of test_faults.py for the faults that take sensors away: an IMU absent,
every sensor reading 0 or NaN at once, a power-up without valid samples (float, the motion going
on until 60 s after the fault's end)."""
import pytest

from gimbalgen.studies import faults as F

from .test_faults import LYING, check_late, fault_free, model  # noqa: F401 (the fixtures)

OUTAGES = [f for f in F.FAULTS if f not in LYING]


@pytest.mark.parametrize("fault", OUTAGES, ids=[f.name for f in OUTAGES])
def test_outage_is_flagged_and_survived(model, fault_free, fault):  # noqa: F811
    check_late(model, fault_free, fault)
