"""Software in the loop: the generated C controller drives the full plant (section 4)."""
import numpy as np
import pytest

from gimbalgen.scenario import get_scenario
from gimbalgen.sil import run_closed_loop_c
from gimbalgen.sim import run_closed_loop
from gimbalgen.studies.variants import paper_variants


@pytest.fixture(scope="module")
def reference(model):
    return run_closed_loop(model, get_scenario("paper"), paper_variants(model.params)["proposed"])


@pytest.mark.parametrize("real,bound_deg", [("float", 0.01), ("double", 1e-9)])
def test_generated_c_in_the_loop_tracks_the_reference(model, reference, real, bound_deg):
    spec = paper_variants(model.params)["proposed"]
    c = run_closed_loop_c(model, get_scenario("paper"), spec, real)
    d = np.rad2deg(np.abs(c.log["err_abg"] - reference.log["err_abg"])).max()
    assert d < bound_deg
    assert max(c.summary()["max_abs_error_deg"].values()) <= 0.3
    assert not np.any(c.log["status"] & ~np.uint32(1))   # at most saturation, never bad input


def test_rotational_feedforward_in_the_loop(model):
    """The C's rotational-feedforward kernel (rot_ff = 1) in the loop with exact base rate and
    angular acceleration: within 0.01 deg of the reference loop, at its 10x smaller error."""
    spec = paper_variants(model.params)["proposed_rotational_ff"]
    ref = run_closed_loop(model, get_scenario("paper"), spec)
    c = run_closed_loop_c(model, get_scenario("paper"), spec, "float")
    assert np.rad2deg(np.abs(c.log["err_abg"] - ref.log["err_abg"])).max() < 0.01
    assert max(c.summary()["max_abs_error_deg"].values()) <= 0.03


def test_only_the_proposed_law_is_generated(model):
    with pytest.raises(ValueError, match="proposed law"):
        run_closed_loop_c(model, get_scenario("paper"), paper_variants(model.params)["no_feedforward"])
