"""The paper's gimbal is unchanged by configurable kinematics: every kernel's output (model,
controller, estimator, whole tick) on the golden record's seeded inputs equals what the code
gave before the axes and offsets came from the parameter file, within 1e-12 (double)."""
import numpy as np

from tests.golden import paper_kernels as golden


def test_every_kernel_equals_the_golden_record():
    old, new = golden.load(), golden.record()
    assert len(old) > 5000
    worst, bad = 0.0, []
    for key, want in old.items():
        assert key in new, key
        got = np.ravel(new[key]).astype(float)
        assert got.shape == want.shape, key
        if key.startswith("in/"):
            np.testing.assert_array_equal(got, want, err_msg=key)   # the same inputs
            continue
        err = float(np.max(np.abs(got - want) / np.maximum(1.0, np.abs(want)), initial=0.0))
        worst = max(worst, err)
        if not err <= 1e-12:
            bad.append((key, err))
    assert not bad, bad[:10]
    assert worst <= 1e-12
