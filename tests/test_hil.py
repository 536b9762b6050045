"""The firmware on an emulated board (QEMU -M netduinoplus2, STM32F405): tests/hil.py.

Skipped without qemu-system-arm or arm-none-eabi-gcc, failed instead under CI=true."""
import numpy as np
import pytest

from gimbalgen import abi, load_params
from tests import hil
from tests.conftest import require_file, require_tool


@pytest.fixture(scope="module")
def builds(tmp_path_factory):
    require_tool("arm-none-eabi-gcc")
    require_tool(hil.QEMU)
    require_file(hil.newlib_tar(), "newlib-source")   # the image's libm, built for the host
    return hil.build(tmp_path_factory.mktemp("hil"))


@pytest.fixture(scope="module")
def replay_file(tmp_path_factory):
    c = hil.canned()
    return c, hil.write_records(c.records, tmp_path_factory.mktemp("replay") / "replay.bin")


@pytest.fixture(scope="module")
def replay(builds, replay_file):
    """The canned closed loop through the test image on QEMU and through the host build on the
    image's libm."""
    c, data = replay_file
    return (c, hil.run_qemu_replay(builds.hil, data, c.link.data),
            hil.run_host(builds.host, data, c.link.data))


def test_unmodified_image_ticks_at_1khz(builds):
    r = hil.tick_rate(builds.image, "pacer")
    assert r["systick_csr"] & 7 == 7 and r["systick_reload"] == hil.CPU_HZ // 1000 - 1
    assert r["nvic_enabled"] == [0, 0]        # so the pacer's interrupt never reaches the CPU
    assert r["virtual_s"] >= 2.0 and r["overruns"] == 0
    assert abs(r["hz"] / 1000 - 1) <= hil.TOL_RATE, r


def test_emulated_m4_matches_the_host_float_build(replay):
    c, m4, host = replay
    cmp_ = hil.compare(m4, host)
    assert cmp_["ticks"] >= 10_000 and cmp_["ticks_equal_length"]
    assert np.array_equal(m4.tick, np.arange(len(c.records)))
    assert cmp_["status_equal"], cmp_
    assert np.all(np.isfinite(m4.tau)) and np.all(np.isfinite(host.tau))
    assert cmp_["max_dtau"] <= hil.TOL_TAU, cmp_
    # the same code, inputs and libm, and IEEE-754 single precision on both: every tick
    # bit-identical (on glibc's libm the two part at the first differently rounded sinf, and
    # the estimator's unobserved heading carries the difference on)
    assert cmp_["bit_identical_ticks"] == cmp_["ticks"], cmp_


def test_bad_samples_are_flagged_and_survived(replay):
    c, m4, _ = replay
    app = hil.app_flags()
    f = abi.flag
    expect = {  # tick -> flags that must be set
        5000: f("GIMBAL_MEKF_REJECT_OMEGA3"), 5001: f("GIMBAL_MEKF_REJECT_ACC0"),
        5002: f("GIMBAL_MEKF_REJECT_Q"),
        5003: app["GIMBAL_APP_SENSOR_FAULT"] | f("GIMBAL_MEKF_REJECT_OMEGA0"),
        5006: app["GIMBAL_APP_SENSOR_FAULT"] | f("GIMBAL_MEKF_REJECT_Q"),
        8000: f("GIMBAL_MEKF_REJECT_OMEGA0"),
        8001: app["GIMBAL_APP_SENSOR_FAULT"] | f("GIMBAL_MEKF_COASTING"),
        8003: f("GIMBAL_STATUS_BAD_SETPOINT")}
    assert set(expect) <= set(c.bad)
    for k, mask in expect.items():
        assert m4.status[k] & mask == mask, (k, c.bad[k], hex(m4.status[k]))
    assert np.all(m4.tau[8003] == 0)
    # no direct set-point for a tick: the generator's, started at the estimate (at rest: the
    # camera is stopped), drives on
    assert np.abs(m4.tau[8002]).max() > 0.05
    faults = app["GIMBAL_APP_SENSOR_FAULT"] | app["GIMBAL_APP_SETPOINT_FAULT"]
    clean = np.setdiff1d(np.arange(len(m4.status)), list(c.bad))
    clean = np.setdiff1d(clean, [hil.FOLLOW_FROM + 2800, hil.FOLLOW_FROM + 2900])
    assert not np.any(m4.status[clean] & faults)
    # the loop carries on: torques well away from zero again after the last bad tick
    assert np.abs(m4.tau[8010:8100]).max() > 0.05


def test_generator_ticks(replay):
    """The operator's script on the generator's set-point: the failed operator read and the
    invalid mode flagged, each on its tick only; the torque finite and never zeroed."""
    c, m4, _ = replay
    app = hil.app_flags()
    k0, n = hil.FOLLOW_FROM, len(m4.status)
    for k in (k0 + 2800, k0 + 2900):
        assert m4.status[k] & app["GIMBAL_APP_SETPOINT_FAULT"], (k, c.events[k])
    gen = m4.tau[k0:]
    assert np.all(np.isfinite(gen)) and np.all(np.abs(gen).max(axis=1) > 0)
    assert hil.LINK_FROM - k0 == 3000 and n - hil.LINK_FROM == 4000


def test_replay_reproduces_the_recorded_closed_loop(builds, replay_file):
    """Before the first bad sample the replayed tick is the closed loop's gimbal_step (the host
    reference on the closed loop's libm, glibc's)."""
    c, data = replay_file
    host = hil.run_host(builds.recorded, data, c.link.data)
    k = c.first_bad
    assert np.abs(host.tau[:k] - c.tau[:k]).max() <= 1e-6
    lib_bits = 0x0FFFFFFF                    # the generated flags; 28-31 are the app's own
    assert np.array_equal(host.status[:k] & lib_bits, c.status[:k])


def test_instructions_per_tick(replay):
    _, m4, _ = replay
    ins, cal = hil.instructions(m4)
    assert abs(cal - 1000) < 0.5          # the SysTick method counts 1000 NOPs as 1000
    direct, gen = ins[:hil.FOLLOW_FROM], ins[hil.FOLLOW_FROM:hil.LINK_FROM]
    # the estimator and controller's budget (README): the tick on the HAL's set-point
    assert direct.mean() <= 8000
    # the whole tick with the set-point generator within a tenth of the 1 ms tick (168,000
    # cycles at 168 MHz), worst case too; its mean and split go to the report (make hil)
    assert gen.max() <= 16_800
    # and with the MAVLink device parsing a frame and sending one, within an eighth
    assert ins[hil.LINK_FROM:].max() <= 21_000


@pytest.fixture(scope="module")
def link(replay):
    c, m4, host = replay
    return c, m4, host, hil.link_summary(c, m4, host), hil.link_frames(m4)


def test_link_frames_in_through_usart1(link):
    """Every good frame of the manager's stream taken by the device, on the emulated board as
    on the host; the broken checksum and the invalid frame counted and not taken."""
    c, m4, host, s, _ = link
    dev = m4.device
    assert dev == host.device
    assert dev["rx_frames"] == c.link.frames and dev["rx_bad_crc"] == c.link.bad_crc
    assert dev["rx_rejected"] == c.link.invalid
    assert dev["rx_skipped"] >= 40                  # the random bytes at least


def test_link_frames_out_parsed_by_pymavlink(link):
    """What the image sent on USART1, as pymavlink (the gimbal manager) reads it: discovery,
    INFORMATION and ACKs within 100 ms, the status rate asked for, one YAW_IN flag, the
    time-out to HOLD reported; the same frames on the same ticks as the host build's."""
    from gimbalgen.studies.mavlink_dev import client
    common, _ = client()
    c, m4, host, s, frames = link
    L = c.link
    assert s["tx_counts_equal"] and s["frames_equal"] and s["status_q_max_diff"] <= 1e-5
    assert not np.any(m4.tx[:hil.LINK_FROM])       # nothing before the link is connected
    assert s["heartbeats"] == [hil.LINK_FROM + 1000 * k for k in range(4)]
    assert s["heartbeat_types"] == [common.MAV_TYPE_GIMBAL] and s["src_components"] == [154]
    assert 0 <= s["info_after_ms"] <= 100
    acked = {cmd: (k, res) for k, cmd, res in s["acks"]}
    for cmd, k in ((common.MAV_CMD_REQUEST_MESSAGE, L.request_tick),
                   (common.MAV_CMD_SET_MESSAGE_INTERVAL, L.interval_tick)):
        assert acked[cmd][1] == common.MAV_RESULT_ACCEPTED and 0 <= acked[cmd][0] - k <= 100
    assert abs(s["status_interval_before_ms"] - 100) <= 1      # the default 10 Hz
    assert abs(s["status_interval_after_ms"] - 20) <= 0.5 and s["status_interval_after_max_ms"] <= 21
    assert s["one_yaw_in_flag"]
    # no manager until its first frame; the set-point times out 1 s after the last one
    first_att = L.attitude_ticks[0]
    for k, m in frames:
        if m.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS" and k < L.request_tick:
            assert m.failure_flags & common.GIMBAL_DEVICE_ERROR_FLAGS_NO_MANAGER
        if m.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS" and first_att < k < L.last_tick + 1000:
            assert not m.failure_flags & (common.GIMBAL_DEVICE_ERROR_FLAGS_NO_MANAGER
                                          | common.GIMBAL_DEVICE_ERROR_FLAGS_COMMS_ERROR), k
    assert 1000 <= s["hold_after_ms"] <= 1000 + 25


def test_link_stream_points_the_camera(link):
    """The stream holds the camera where the recorded closed loop held it: once the generator
    is there the torque is the loop's again (the replayed sensors are the loop's), and it
    stays so in HOLD after the time-out -- held, not zeroed."""
    c, m4, _, s, _ = link
    tau_max = float(np.max(load_params().tau_max))
    assert s["dtau_before_ms0"] > 0.5 * tau_max     # FPV on the replayed sensors: far off
    assert s["dtau_held_max"] <= 0.025 * tau_max
    assert s["dtau_hold_max"] <= 0.025 * tau_max
    assert np.all(np.isfinite(m4.tau[hil.LINK_FROM:]))
