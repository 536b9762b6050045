"""The paper scenario end to end (section 4 of the paper)."""
import json
import subprocess
import sys

import numpy as np
import pytest

from gimbalgen.kinematics import numeric
from gimbalgen.studies.paper import simulate_paper
from gimbalgen.scenario import get_scenario


@pytest.fixture(scope="module")
def paper(model):
    return simulate_paper(model, get_scenario("paper"))


def worst(summary, name):
    return max(summary["variants"][name]["max_abs_error_deg"].values())


def test_proposed_within_paper_accuracy(paper):
    summary, _ = paper
    assert worst(summary, "proposed") <= 0.3


def test_feedforward_matters(paper):
    summary, _ = paper
    assert worst(summary, "no_feedforward") >= 3 * worst(summary, "proposed")
    assert worst(summary, "conventional_feedback") >= 3 * worst(summary, "proposed")


def test_rotational_feedforward_removes_the_handle_rotation(paper):
    """Our extension (docs/controller.md), ideal sensors: with the inertial torques of the handle's
    rotation fed forward the 10 Hz loop has next to nothing left to reject -- the error of the
    published law is almost all the handle's rotation."""
    summary, _ = paper
    assert 5 * worst(summary, "proposed_rotational_ff") <= worst(summary, "proposed")


def test_rotational_feedforward_with_a_wrong_camera_model(paper):
    """With the controller's camera mass and COG 10 % off, the rotational feedforward still helps:
    no angle worse than the published law with the same error."""
    summary, _ = paper
    a = summary["variants"]["rotational_ff_camera_error_10pct"]["max_abs_error_deg"]
    b = summary["variants"]["camera_error_10pct"]["max_abs_error_deg"]
    assert all(a[k] <= b[k] for k in a), (a, b)


def test_camera_error_degrades_but_stays_stable(paper):
    summary, _ = paper
    w = worst(summary, "camera_error_10pct")
    assert worst(summary, "proposed") < w < 3.0


def test_integration_error_negligible(paper):
    summary, _ = paper
    assert summary["integration_check"]["max_abs_diff_error_deg"] < 1e-6


def test_scenario_amplitudes(paper):
    """The base motion and set-point have the amplitudes the scenario documents."""
    _, res = paper
    sc = get_scenario("paper")
    t = res["proposed"].log["t"]
    base = [sc.base(tt) for tt in t[::20]]
    acc = np.array([numeric(b[5]) for b in base])
    w0 = np.array([numeric(b[1]) for b in base])
    w3d = np.array([numeric(sc.omega3d(tt)) for tt in t[::20]])
    ang = np.array([numeric(sc.angles(tt)) for tt in t[::20]])
    assert np.abs(acc).max(axis=0).min() > 4.9
    assert np.rad2deg(np.abs(ang[:, [0, 2]]).max()) > 14.9
    assert np.rad2deg(np.abs(w3d).max()) > 59.9
    assert np.rad2deg(np.linalg.norm(w0, axis=1).max()) > 100


def test_cli_writes_summary_and_plots(tmp_path):
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "gimbalgen", "simulate", "--scenario", "paper",
                        "--out", str(out), "--no-integration-check"], capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert set(s["variants"]) == {"proposed", "proposed_literal_gains", "no_feedforward",
                                  "conventional_feedback", "camera_error_10pct",
                                  "proposed_rotational_ff", "rotational_ff_camera_error_10pct"}
    for v in s["variants"].values():
        assert set(v["max_abs_error_deg"]) == {"alpha", "beta", "gamma"}
        assert set(v["rms_error_deg"]) == {"alpha", "beta", "gamma"}
        assert len(v["max_abs_tau_Nm"]) == 3
    for f in ("fig4_inputs.png", "fig5_proposed.png", "fig6_torques.png", "fig7_comparison.png"):
        assert (out / f).stat().st_size > 10_000
