"""The firmware on an emulated board (QEMU -M netduinoplus2, STM32F405): tests/hil.py.

Skipped without qemu-system-arm or arm-none-eabi-gcc, failed instead under CI=true."""
import numpy as np
import pytest

from gimbalgen import abi, load_params
from tests import hil
from tests.conftest import require_tool


@pytest.fixture(scope="module")
def builds(tmp_path_factory):
    require_tool("arm-none-eabi-gcc")
    require_tool(hil.QEMU)
    return hil.build(tmp_path_factory.mktemp("hil"))


@pytest.fixture(scope="module")
def replay(builds, tmp_path_factory):
    """The canned closed loop through the test image on QEMU and through the host build."""
    c = hil.canned()
    data = hil.write_records(c.records, tmp_path_factory.mktemp("replay") / "replay.bin")
    return c, hil.run_qemu_replay(builds.hil, data), hil.run_host(builds.host, data)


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
    # same code, same inputs: only libm differs, so the ticks are bit-identical up to the first
    # libm ulp that matters: the power-up's (no libm on its path) and well beyond it (the
    # camera caught after the power-up's fall takes the friction's tanh far from 0 at once)
    warm = round(load_params().estimator.warmup_time / load_params().controller.Ts)
    assert cmp_["first_divergent_tick"] > warm + 10 and cmp_["bit_identical_ticks"] > 2 * warm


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
    assert n - k0 == 3000


def test_replay_reproduces_the_recorded_closed_loop(replay):
    """Before the first bad sample the replayed tick is the closed loop's gimbal_step."""
    c, _, host = replay
    k = c.first_bad
    assert np.abs(host.tau[:k] - c.tau[:k]).max() <= 1e-6
    lib_bits = 0x0FFFFFFF                    # the generated flags; 28-31 are the app's own
    assert np.array_equal(host.status[:k] & lib_bits, c.status[:k])


def test_instructions_per_tick(replay):
    _, m4, _ = replay
    ins, cal = hil.instructions(m4)
    assert abs(cal - 1000) < 0.5          # the SysTick method counts 1000 NOPs as 1000
    direct, gen = ins[:hil.FOLLOW_FROM], ins[hil.FOLLOW_FROM:]
    # the estimator and controller's budget (README): the tick on the HAL's set-point
    assert direct.mean() <= 8000
    # the whole tick with the set-point generator within a tenth of the 1 ms tick (168,000
    # cycles at 168 MHz), worst case too; its mean and split go to the report (make hil)
    assert ins.max() <= 16_800
