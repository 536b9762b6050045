"""The fault campaign of test_faults.py in double precision, on the paper shot alone (10 s):
the faults whose handling differs most between the precisions."""
import pytest

from gimbalgen.studies import faults as F

from .test_faults import check, model  # noqa: F401 (the fixture)

DOUBLE = ("encoder_jump", "gyro_railed_100ms", "accel_railed_100ms", "all_zero_100ms",
          "nan_1s", "imu0_absent_1s", "power_up_invalid")
CASES = [f for f in F.FAULTS if f.name in DOUBLE]


@pytest.mark.parametrize("fault", CASES, ids=[f.name for f in CASES])
def test_fault_is_flagged_and_survived_in_double(model, fault):  # noqa: F811
    check(F.run_fault(model, fault, "double", seed=1), fault)
