"""Everything real on every shipped gimbal besides the paper's (tests/test_mekf.py has its):
simulated sensors (this gimbal's rotated IMUs, offset and reversed encoders that wrap) ->
generated float MEKF -> generated float controller -> the full plant, over the gimbal's own
shot ([scenario]), on 8 sensor seeds: the camera targets of the paper's gimbal."""
import numpy as np
import pytest

from gimbalgen import GimbalModel, load_params
from gimbalgen.params import default_params_path
from gimbalgen.scenario import get_scenario
from gimbalgen.sil import run_closed_loop_mekf
from gimbalgen.studies.metrics import estimator_errors, summarise_camera
from tests.conftest import after_power_up

OTHERS = sorted(p.stem for p in default_params_path().parent.glob("*.toml")
                if p.name != default_params_path().name)
SEEDS = range(1, 9)


@pytest.mark.parametrize("name", OTHERS)
def test_camera_targets_with_everything_real(name):
    params = load_params(default_params_path().with_name(name + ".toml"))
    model = GimbalModel(params)
    sc = get_scenario("paper", params.scenario)
    for seed in SEEDS:
        run = run_closed_loop_mekf(model, sc, seed=seed)
        cam = summarise_camera(run)
        est = estimator_errors(run.t, run.r0_true, run.r0_est)
        where = (name, seed)
        assert cam["max_abs_error_deg"]["alpha"] <= 0.3, (where, cam["max_abs_error_deg"])
        assert cam["max_abs_error_deg"]["beta"] <= 0.3, (where, cam["max_abs_error_deg"])
        assert max(cam["jitter_rms_deg"].values()) <= 0.02, (where, cam["jitter_rms_deg"])
        assert est["horizontal_rms_deg"] <= 0.1, (where, est)
        assert np.all(after_power_up(run.status, params) & ~np.uint32(1) == 0), where
