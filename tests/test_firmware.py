"""firmware_c/: the host application tick, the ABI guard, and the Cortex-M4F image."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gimbalgen import abi, kinematics as kin, load_params
from gimbalgen.codegen import build_spec
from gimbalgen.codegen.cffi_build import cdef_text, load_generated
from gimbalgen.studies.bench import _host
from gimbalgen.studies.bench_m4 import SCRATCH, M4Emulator
from tests.conftest import random_quat, require_tool
from tests.mavlink_util import build_cffi

ROOT = Path(__file__).resolve().parents[1]
FW = ROOT / "firmware_c"
GEN = ROOT / "generated" / "float"

def _cdef():
    return cdef_text(build_spec(load_params()), "float") + """
typedef struct { gimbal_params params; gimbal_state state; uint32_t ident_status;
                 gimbal_ident_result ident_result; gimbal_setpoint setpoint;
                 gimbal_follow_params follow_params; gimbal_follow_state follow;
                 gimbal_follow_input operator_in; gimbal_mekf_output est; uint32_t est_ok;
                 uint32_t follow_on; uint32_t follow_status; ...; } gimbal_app;
typedef struct {
  gimbal_real q[3], omega0[3], acc0[3], omega3[3], acc3[3], r3d[4], omega3d[3];
  gimbal_follow_input op;
  gimbal_real tau[3]; int fail; int no_setpoint; int fail_operator; unsigned writes;
  int link_on; const unsigned char *link_in; size_t link_in_n; unsigned char link_out[4096];
  size_t link_out_n;
} hal_host_state;
#define GIMBAL_APP_SENSOR_FAULT ...
#define GIMBAL_APP_SETPOINT_FAULT ...
#define GIMBAL_APP_STARTED ...
#define GIMBAL_APP_READY_TIMEOUT ...
#define GIMBAL_APP_READY_GRACE ...
#define GIMBAL_APP_IDENTIFYING ...
#define GIMBAL_APP_IDENT_END ...
#define GIMBAL_APP_FOLLOW_READ_FAULT ...
#define GIMBAL_APP_FOLLOW_WAIT ...
#define GIMBAL_APP_FOLLOW_DIRECT ...
void gimbal_app_init(gimbal_app *app);
void gimbal_app_request_ident(gimbal_app *app);
unsigned hal_host_tick(void *app, hal_host_state *s);
"""


@pytest.fixture(scope="module")
def host(tmp_path_factory):
    d = tmp_path_factory.mktemp("fwhost")
    return build_cffi(d, "_fwhost", _cdef(), '#include "gimbal_app.h"\n#include "hal_host.h"\n',
                      [GEN / "gimbal.c", FW / "app" / "gimbal_app.c",
                       FW / "mavlink" / "gimbal_mav.c", FW / "host" / "hal_host.c"],
                      [GEN, FW / "app", FW / "mavlink", FW / "host"])


def _fill(s, model, rng):
    q = rng.uniform(-0.8, 0.8, 3)
    r0 = np.array([np.cos(np.pi / 4), 0, np.sin(np.pi / 4), 0])
    Rm = kin.numeric(kin.quat_rotmat(r0))
    s.q[0:3] = list(q)
    s.acc0[0:3] = list(Rm.T @ [0, 0, 9.81] + rng.normal(size=3) * 0.01)
    R03 = kin.numeric(kin.quat_rotmat(kin.PAPER.r03(q)))
    s.acc3[0:3] = list(R03.T @ Rm.T @ [0, 0, 9.81])
    s.omega0[0:3] = list(rng.normal(size=3) * 0.01)
    s.omega3[0:3] = list(rng.normal(size=3) * 0.01)
    r3 = np.array(model.fc(q, r0)).ravel()
    s.r3d[0:4] = list(r3 + rng.normal(size=4) * 1e-3)
    s.omega3d[0:3] = list(rng.normal(size=3) * 0.1)


def _sensors_from(ffi, s):
    sens = ffi.new("gimbal_sensors*")
    for n in abi.ALL_SENSORS:
        getattr(sens, n)[0:3] = list(getattr(s, n))
    return sens


def test_tick_runs_estimator_and_controller_on_hal_data(host, model, rng):
    ffi, lib = host
    app = ffi.new("gimbal_app*")
    lib.gimbal_app_init(app)
    s = ffi.new("hal_host_state*")
    _fill(s, model, rng)
    st = lib.hal_host_tick(app, s)
    assert st & lib.GIMBAL_APP_STARTED and s.writes == 1
    # the same ticks through gimbal_state_init + gimbal_step directly
    state, p = ffi.new("gimbal_state*"), ffi.new("gimbal_params*")
    lib.gimbal_params_default(p)
    sens = _sensors_from(ffi, s)
    sens.valid = lib.GIMBAL_VALID_ALL
    lib.gimbal_state_init(state, p, sens)
    sp, out = ffi.new("gimbal_setpoint*"), ffi.new("gimbal_ctrl_output*")
    sp.r3d[0:4] = list(s.r3d)
    sp.omega3d[0:3] = list(s.omega3d)
    lib.gimbal_step(state, p, sens, sp, out)
    assert list(s.tau) == list(out.tau)
    warm = round(p.warmup_time * 1000)
    for k in range(warm + 25):
        s.q[0] += 1e-4
        st = lib.hal_host_tick(app, s)
        sens.q[0] = s.q[0]
        lib.gimbal_step(state, p, sens, sp, out)
        assert list(s.tau) == list(out.tau), k
        assert not st & (lib.GIMBAL_APP_STARTED | lib.GIMBAL_APP_SENSOR_FAULT)
        # the power-up: no torque until READY (warmup_time of samples, the first included)
        assert bool(st & lib.GIMBAL_MEKF_NOT_READY) == (k < warm - 1), k
        if st & lib.GIMBAL_MEKF_NOT_READY:
            assert list(s.tau) == [0.0, 0.0, 0.0]
    assert any(abs(x) > 1e-3 for x in s.tau)


def test_sensor_fault_is_survived(host, model, rng):
    ffi, lib = host
    app = ffi.new("gimbal_app*")
    lib.gimbal_app_init(app)
    s = ffi.new("hal_host_state*")
    _fill(s, model, rng)
    lib.hal_host_tick(app, s)
    s.fail = 1
    st = lib.hal_host_tick(app, s)
    assert st & lib.GIMBAL_APP_SENSOR_FAULT and st & lib.GIMBAL_MEKF_COASTING
    assert all(np.isfinite(list(s.tau)))
    # no direct set-point (before READY): no torque, the generator waits for an estimate
    s.fail, s.no_setpoint = 0, 1
    st = lib.hal_host_tick(app, s)
    assert app.follow_status & lib.GIMBAL_APP_FOLLOW_WAIT and list(s.tau) == [0.0, 0.0, 0.0]
    assert not st & lib.GIMBAL_APP_SETPOINT_FAULT


def test_power_up_without_sensors_times_out(host, model, rng):
    """Every sensor read failing from the first tick: no torque, NOT_READY, and after
    warmup_time plus GIMBAL_APP_READY_GRACE ticks the app says READY_TIMEOUT; the sensors back,
    the flag stays until READY, warmup_time later."""
    ffi, lib = host
    app = ffi.new("gimbal_app*")
    lib.gimbal_app_init(app)
    s = ffi.new("hal_host_state*")
    _fill(s, model, rng)
    s.fail = 1
    warm = round(app.params.warmup_time * lib.GIMBAL_TICK_HZ)
    limit = warm + lib.GIMBAL_APP_READY_GRACE
    for k in range(limit + 5):
        st = lib.hal_host_tick(app, s)
        assert st & lib.GIMBAL_MEKF_NOT_READY and list(s.tau) == [0.0, 0.0, 0.0]
        assert bool(st & lib.GIMBAL_APP_READY_TIMEOUT) == (k >= limit), k
    s.fail = 0
    for k in range(warm):
        st = lib.hal_host_tick(app, s)
        assert st & lib.GIMBAL_MEKF_NOT_READY and st & lib.GIMBAL_APP_READY_TIMEOUT, k
    st = lib.hal_host_tick(app, s)
    assert not st & (lib.GIMBAL_MEKF_NOT_READY | lib.GIMBAL_APP_READY_TIMEOUT)
    assert any(abs(x) > 1e-3 for x in s.tau)


def _until_ready(lib, app, s, limit=1000):
    """Ticks until the first one the estimator is READY; returns that tick's status."""
    for _ in range(limit):
        st = lib.hal_host_tick(app, s)
        if not st & lib.GIMBAL_MEKF_NOT_READY:
            return st
        assert list(s.tau) == [0.0, 0.0, 0.0]
    raise AssertionError("never READY")


def test_generator_drives_the_tick(host, model, rng):
    """No direct set-point: no torque until READY, nor on the READY tick (no estimate yet to
    start the generator from); from the next tick on, the tick equals gimbal_follow_step on the
    last tick's estimate followed by gimbal_step_est, bit for bit, through pan-follow, a stick, a
    recenter, FPV, a failed operator read and an invalid mode."""
    ffi, lib = host
    app, s = ffi.new("gimbal_app*"), ffi.new("hal_host_state*")
    lib.gimbal_app_init(app)
    _fill(s, model, rng)
    s.no_setpoint = 1
    s.op.mode = lib.GIMBAL_FOLLOW_MODE_PAN
    st = _until_ready(lib, app, s)
    assert app.follow_status & lib.GIMBAL_APP_FOLLOW_WAIT and not app.follow_on
    assert list(s.tau) == [0.0, 0.0, 0.0] and app.est_ok == 1
    # the same from here by hand, on copies of the app's estimator state and parameters
    state, p, fp = ffi.new("gimbal_state*"), ffi.new("gimbal_params*"), ffi.new(
        "gimbal_follow_params*")
    ffi.memmove(state, ffi.addressof(app.state), ffi.sizeof("gimbal_state"))
    ffi.memmove(p, ffi.addressof(app.params), ffi.sizeof("gimbal_params"))
    lib.gimbal_follow_params_default(fp)
    fs, fin = ffi.new("gimbal_follow_state*"), ffi.new("gimbal_follow_input*")
    est, sp, out = (ffi.new("gimbal_mekf_output*"), ffi.new("gimbal_setpoint*"),
                    ffi.new("gimbal_ctrl_output*"))
    ffi.memmove(est, ffi.addressof(app.est), ffi.sizeof("gimbal_mekf_output"))
    started, taus = False, []
    for k in range(900):
        s.op.joystick[0] = 0.5 if 100 <= k < 300 else 0.0
        s.op.command = lib.GIMBAL_FOLLOW_RECENTER if k == 400 else 0
        s.op.mode = (lib.GIMBAL_FOLLOW_MODE_FPV if k >= 500 else lib.GIMBAL_FOLLOW_MODE_PAN) \
            if k != 800 else 7
        s.fail_operator = int(k == 700)
        s.q[0] += 2e-4 * np.sin(k / 50)
        st = lib.hal_host_tick(app, s)
        sens = _sensors_from(ffi, s)
        sens.valid = lib.GIMBAL_VALID_ALL
        fin.r0[0:4], fin.r3[0:4] = list(est.r0), list(est.r3)
        if k == 700:       # the read failed: the last mode, no stick, no command
            fin.joystick[0:3], fin.command = [0.0] * 3, 0
        else:
            fin.joystick[0:3], fin.mode, fin.command = list(s.op.joystick), s.op.mode, \
                s.op.command
        if not started:
            lib.gimbal_follow_init(fs, fin)
            started = True
        fst = lib.gimbal_follow_step(fs, fp, fin, sp)
        lib.gimbal_step_est(state, p, sens, sp, out, est)
        assert list(s.tau) == list(out.tau), k
        assert list(app.setpoint.r3d) == list(sp.r3d), k
        assert app.follow_on == 1 and app.follow_status & 0x3FF == fst, k
        faulty = k in (700, 800)
        assert bool(st & lib.GIMBAL_APP_SETPOINT_FAULT) == faulty, k
        assert bool(app.follow_status & lib.GIMBAL_APP_FOLLOW_READ_FAULT) == (k == 700), k
        assert bool(fst & lib.GIMBAL_FOLLOW_MODE_INVALID) == (k == 800), k
        taus.append(list(s.tau))
    assert np.abs(taus).max() > 1e-3 and np.all(np.isfinite(taus))


def test_generator_takes_over_from_a_direct_setpoint(host, model, rng):
    """A board whose direct set-point stops: the generator starts at the last estimate (the
    camera held where it is), the torque carries on; the direct set-point back, the generator
    stops and starts afresh at the next gap."""
    ffi, lib = host
    app, s = ffi.new("gimbal_app*"), ffi.new("hal_host_state*")
    lib.gimbal_app_init(app)
    _fill(s, model, rng)
    _until_ready(lib, app, s)
    for _ in range(50):
        lib.hal_host_tick(app, s)
    assert app.follow_status == lib.GIMBAL_APP_FOLLOW_DIRECT and not app.follow_on
    r3 = list(app.est.r3)
    s.no_setpoint = 1
    st = lib.hal_host_tick(app, s)
    assert app.follow_on and not st & lib.GIMBAL_APP_SETPOINT_FAULT
    assert np.allclose(list(app.setpoint.r3d), r3, atol=1e-6)
    assert list(app.setpoint.omega3d) == [0.0, 0.0, 0.0]
    assert any(abs(x) > 1e-3 for x in s.tau)
    s.no_setpoint = 0
    lib.hal_host_tick(app, s)
    assert not app.follow_on and list(app.setpoint.r3d) == list(s.r3d)


def test_identification_command(host, params):
    """The operator's command on the host build, in closed loop with the full plant (the camera
    20 % heavier, its COG 30 % further out, its inertia 30 % larger than the file's) and
    simulated sensors: the next tick identifies instead of stabilising, its end writes the camera
    into app->params, and the estimator starts again and stabilises with it."""
    from gimbalgen import GimbalModel, sil
    from gimbalgen.ident_tick import total_time
    from gimbalgen.model import camera_parameters
    from gimbalgen.scenario import get_scenario
    from gimbalgen.sensors import SensorSim, split_truth
    from gimbalgen.sim import initial_state
    ffi, lib = host
    c = params.camera
    pt = params.with_camera(c.mass * 1.2, c.com * 1.3, c.inertia * 1.3)
    plant = GimbalModel(pt)
    step, truth_fn = sil._compiled_real(plant, "still", 5)
    sim = SensorSim(pt, 5)
    x = initial_state(plant, get_scenario("still", pt.scenario))
    tr = np.array(truth_fn(x, 0.0, np.zeros(3))[0]).ravel()
    app, s = ffi.new("gimbal_app*"), ffi.new("hal_host_state*")
    lib.gimbal_app_init(app)
    s.r3d[0:4], s.omega3d[0:3] = list(x[6:10]), [0.0, 0.0, 0.0]
    Ts = params.controller.Ts
    statuses = []
    n = int(total_time(params.identification.record_time) / Ts) + 1000
    for k in range(n):
        z = abi.SENSORS.split(sim.sample(split_truth(tr)))
        for name in abi.ALL_SENSORS:
            getattr(s, name)[0:3] = list(z[name])
        if k == 100:
            lib.gimbal_app_request_ident(app)
        statuses.append(lib.hal_host_tick(app, s))
        x, tr = (np.array(v).ravel() for v in step(x, k * Ts, np.array(list(s.tau)))[:2])
    st = np.array(statuses)
    ident = np.flatnonzero(st & lib.GIMBAL_APP_IDENTIFYING)
    end = np.flatnonzero(st & lib.GIMBAL_APP_IDENT_END)
    assert ident[0] == 100 and len(end) == 1 and end[0] == ident[-1]
    assert ident[-1] - ident[0] + 1 == round(total_time(params.identification.record_time) / Ts) + 1
    assert app.ident_result.status & abi.flag("GIMBAL_IDENT_WRITTEN"), app.ident_result.status
    truth = camera_parameters(pt)
    found = camera_parameters(params.with_camera(
        app.params.camera_mass, list(app.params.camera_com), np.array([
            [app.params.camera_inertia[0], app.params.camera_inertia[3], app.params.camera_inertia[4]],
            [app.params.camera_inertia[3], app.params.camera_inertia[1], app.params.camera_inertia[5]],
            [app.params.camera_inertia[4], app.params.camera_inertia[5], app.params.camera_inertia[2]]])))
    np.testing.assert_allclose(found[1:4], truth[1:4], rtol=0.02)
    # after it: the estimator again (STARTED on the next tick), then torque on the set-point
    assert st[end[0] + 1] & lib.GIMBAL_APP_STARTED
    assert not st[-1] & (lib.GIMBAL_MEKF_NOT_READY | lib.GIMBAL_APP_IDENTIFYING)
    assert any(abs(v) > 1e-3 for v in s.tau)
    # a request the routine refuses (no sensor reads) ends at once and leaves no WRITTEN of
    # the run before
    s.fail = 1
    lib.gimbal_app_request_ident(app)
    refused = lib.hal_host_tick(app, s)
    assert refused & lib.GIMBAL_APP_IDENT_END and app.ident_status != 0
    assert app.ident_result.status == app.ident_status
    assert not app.ident_result.status & abi.flag("GIMBAL_IDENT_WRITTEN")


def test_abi_mismatch_is_a_compile_error(tmp_path):
    hdr = (GEN / "gimbal.h").read_text()
    line = f"#define GIMBALGEN_ABI_VERSION {abi.ABI_VERSION}\n"
    assert line in hdr
    (tmp_path / "gimbal.h").write_text(hdr.replace(line, "#define GIMBALGEN_ABI_VERSION 999\n"))
    r = subprocess.run(["cc", "-std=c99", "-I", str(tmp_path), "-I", str(FW / "app"),
                        "-I", str(FW / "mavlink"), "-c",
                        str(FW / "app" / "gimbal_app.c"), "-o", str(tmp_path / "a.o")],
                       capture_output=True, text=True)
    assert r.returncode != 0 and "another gimbalgen ABI version" in r.stderr


def test_host_build_is_strict_clean(tmp_path):
    subprocess.run(["make", "-s", "-C", str(FW), "host", f"BUILD={tmp_path}",
                    f"PYTHON={sys.executable}"], check=True, capture_output=True)


@pytest.fixture(scope="module")
def m4_elf(tmp_path_factory):
    require_tool("arm-none-eabi-gcc")
    d = tmp_path_factory.mktemp("fwm4")
    r = subprocess.run(["make", "-C", str(FW), "m4", f"BUILD={d}", f"PYTHON={sys.executable}"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "no __aeabi_d* symbol" in r.stdout
    return d / "m4" / "gimbal_fw.elf"


def test_m4_image_has_no_double_arithmetic(m4_elf):
    nm = subprocess.run(["arm-none-eabi-nm", str(m4_elf)], capture_output=True, text=True,
                        check=True).stdout
    assert "gimbal_ctrl_step" in nm and "SysTick_Handler" in nm and "Reset_Handler" in nm
    assert "__aeabi_d" not in nm


def test_emulated_m4_agrees_with_the_host_float_build(m4_elf, model, params, rng):
    """The cross-compiled controller, run on the emulated Cortex-M4F, computes what the host
    float build computes (up to libm differences), so its instruction counts are of real work."""
    mod = load_generated(params, "float")
    ffi, lib = mod.ffi, mod.lib
    p = ffi.new("gimbal_params*")
    lib.gimbal_params_default(p)
    emu = M4Emulator(m4_elf)
    P, I, O = SCRATCH, SCRATCH + 0x400, SCRATCH + 0x800
    emu.call("gimbal_params_default", P)
    assert emu.read(P, ffi.sizeof("gimbal_params")) == bytes(ffi.buffer(p))
    inp, out = ffi.new("gimbal_ctrl_input*"), ffi.new("gimbal_ctrl_output*")
    for _ in range(20):
        q, r0 = rng.uniform(-0.8, 0.8, 3), random_quat(rng)
        r3 = np.array(model.fc(q, r0)).ravel()
        vals = abi.CTRL_INPUT.pack(dict(
            q=q, dq=rng.normal(size=3), r0=r0, acc0=rng.normal(size=3) + [0, 0, 9.81],
            omega3=rng.normal(size=3), r3d=r3 + rng.normal(size=4) * 1e-3,
            omega3d=rng.normal(size=3) * 0.1, omega0=rng.normal(size=3) * 2,
            domega0=rng.normal(size=3) * 15)).astype(np.float32)
        ffi.buffer(inp)[:] = vals.tobytes()
        lib.gimbal_ctrl_step(p, inp, out)
        emu.write(I, vals.tobytes())
        r = emu.call("gimbal_ctrl_step", P, I, O)
        n = abi.CTRL_OUTPUT.dtype("float").itemsize
        got = np.frombuffer(emu.read(O, n), dtype=abi.CTRL_OUTPUT.dtype("float"))
        host = np.frombuffer(bytes(ffi.buffer(out)), dtype=abi.CTRL_OUTPUT.dtype("float"))
        got, host = (np.concatenate([x[f][0] for f in ("tau", "tau_ff", "tau_fb")])
                     for x in (got, host))
        assert np.abs(got - host).max() <= 1e-4 * max(1.0, np.abs(host).max())
        assert 500 < r.instructions < 5000 and 0 < r.stack_bytes < 2048


def test_host_benchmark_runs(params):
    """`gimbalgen bench`'s host part: the C loop and the CasADi call on the same inputs."""
    h = _host(params)
    assert 0 < h["c_float_ns_per_step"] < h["casadi_function_ns_per_call"]
