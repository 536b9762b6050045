"""A gimbal manager's 20 Hz MAVLink stream (pymavlink) through the firmware's device (C) and
the generated set-point generator drives the full plant with everything real on the paper
scenario's handle motion (gimbalgen.studies.mavlink_sil): every frame taken, the camera on the
commanded shot, the 1 kHz set-point smooth between the frames. Seeded."""
import pytest

from gimbalgen.studies import mavlink_sil


@pytest.fixture(scope="module")
def fig():
    pytest.importorskip("pymavlink")
    return mavlink_sil.figures(mavlink_sil.run(seed=1))


def test_stream_drives_the_camera(fig):
    assert fig["frames_taken"] == fig["frames_sent"] == 200
    # the camera on the manager's angles (the yaw less the estimator's heading at 1 s): the
    # generator's ext_tau lag and the closed loop's error included
    assert max(fig["shot_err_max_deg"]) <= 0.5, fig
    assert max(fig["err_max_deg"][:2]) <= 0.3, fig


def test_setpoint_interpolated_without_ripple(fig):
    assert fig["setpoint_rate_ripple_above_10hz_deg_s"] <= 1.0, fig
