"""The firmware on an emulated board: QEMU's netduinoplus2 (STM32F405, Cortex-M4F, 168 MHz).

Two checks (tests/test_hil.py runs them under ``make test``; ``make hil`` prints the report of
:func:`main`):

* the unmodified image (``make -C firmware_c m4``: stub board, SysTick at 1 kHz, WFI between
  ticks) boots, and its tick counter ``g_app.ticks`` advances at 1 kHz of virtual time
  (:func:`tick_rate`; QMP reads the counter and a virtual-time clock with the machine stopped);
* the test image (``make -C firmware_c hil``: the normal image's objects for the generated
  code, the application tick and the start-up code, on the replay board of firmware_c/hil/)
  replays canned sensor data -- the paper scenario's closed loop with everything real, recorded
  from :func:`gimbalgen.sil.run_closed_loop_mekf`, with a few ticks of bad samples written over
  it -- streamed in from a host file by semihosting, and prints per tick the torques (IEEE-754
  bits) and the status word on the semihosting console. The host float build of the same
  sources (firmware_c/hil/replay_host.c), linked with the image's libm (newlib's sources built
  for the host: firmware_c/Makefile), replays the same file; the two are compared tick by
  tick. (Linked with glibc's libm instead, it reproduces the recorded closed loop.) From LINK_FROM on the board's MAVLink link is connected: USART1 of the emulated
  board, fed from a Unix socket with a gimbal manager's canned stream packed by pymavlink
  (:func:`link_stream`: discovery, INFORMATION, a 50 Hz status rate, a 20 Hz attitude stream
  with garbage, a bad checksum and an invalid frame in it, then silence to the time-out); the
  bytes the image sends back are parsed by pymavlink, and must equal the host build's. The
  test image runs under ``-icount shift=ICOUNT_SHIFT,sleep=off``, where every
  instruction lasts 2^shift ns of virtual time: SysTick, which counts the 168 MHz core clock of
  that virtual time, gives each ``gimbal_app_tick``'s instruction count (:func:`instructions`;
  calibrated in the image with 1000 NOPs). Instructions, not cycles: QEMU models no pipeline,
  flash wait states or FPU latencies.

QEMU runs bounded (time-outs) and is always killed; its QMP and qtest servers listen on Unix
sockets in a temporary folder, nothing on the network.
"""
from __future__ import annotations

import argparse
import json
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from unittest import mock

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FW = ROOT / "firmware_c"
QEMU = "qemu-system-arm"
MACHINE = "netduinoplus2"
CPU_HZ = 168_000_000          # BOARD_CPU_HZ (firmware_c/m4/board.h), netduinoplus2's SYSCLK
ICOUNT_SHIFT = 5              # 32 ns per instruction: 5.376 SysTick counts per instruction
TOL_TAU = 1e-4                # N m, emulated M4 vs host float build
TOL_RATE = 0.01               # relative, tick rate of the unmodified image

# firmware_c/hil/board_replay.h: replay_record, and its REPLAY_FAIL_* bits
RECORD = np.dtype([("omega0", "<f4", 3), ("acc0", "<f4", 3), ("omega3", "<f4", 3),
                   ("acc3", "<f4", 3), ("q", "<f4", 3), ("r3d", "<f4", 4),
                   ("omega3d", "<f4", 3), ("fail", "<u4"), ("joystick", "<f4", 3),
                   ("mode", "<u4"), ("command", "<u4"), ("link", "<u4")])
assert RECORD.itemsize == 116
FAIL_ENCODERS, FAIL_IMU0, FAIL_IMU3, FAIL_SETPOINT, FAIL_OPERATOR = 1, 2, 4, 8, 16
LINK_UP, LINK_BYTES = 1 << 31, 0xFFFF
LINK_READY = 0xA5             # the image's first byte on USART1 (hil/main_replay.c)
# From this tick on the board gives no direct set-point: the set-point generator's, driven by
# the operator's script of operator_script() (its cost is the difference of the two parts).
FOLLOW_FROM = 9000
# From this tick on the MAVLink link is connected (link_stream), to the end (MOTION_S of the
# paper scenario's handle motion after its 2 s still start).
LINK_FROM = 12000
MOTION_S = 14.0


def app_flags() -> dict:
    """GIMBAL_APP_* of firmware_c/app/gimbal_app.h (name -> mask)."""
    text = (FW / "app" / "gimbal_app.h").read_text()
    return {m[1]: 1 << int(m[2])
            for m in re.finditer(r"#define (GIMBAL_APP_\w+) \(1u << (\d+)\)", text)}


# ---- canned data: the paper scenario's closed loop ----------------------------------------------

class _Recorder:
    """Stands in for the cffi module of the generated float C: everything passes through to the
    real one, and gimbal_step also records what it was handed (sensors, set-point) and what it
    returned."""

    def __init__(self, mod):
        self.ffi, self.real = mod.ffi, mod.lib
        self.sensors, self.setpoints, self.tau, self.status = [], [], [], []
        self.lib = _RecordingLib(self)


class _RecordingLib:
    def __init__(self, rec: _Recorder):
        self._rec = rec

    def __getattr__(self, name):
        return getattr(self._rec.real, name)

    def gimbal_step(self, st, p, sens, sp, out):
        rec = self._rec
        rec.sensors.append(bytes(rec.ffi.buffer(sens)))
        rec.setpoints.append(bytes(rec.ffi.buffer(sp)))
        status = rec.real.gimbal_step(st, p, sens, sp, out)
        rec.tau.append(list(out.tau))
        rec.status.append(status)
        return status


@dataclass
class Canned:
    records: np.ndarray       # RECORD, one per tick
    tau: np.ndarray           # (n, 3) float32: the closed loop's own torques (before injection)
    status: np.ndarray        # gimbal_step's status words in the closed loop
    bad: dict                 # tick -> what was written over it
    first_bad: int
    events: dict              # tick -> the operator's script (operator_script)
    link: "LinkStream"        # the gimbal manager's bytes (link_stream)


def record_closed_loop(seed: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The paper scenario with everything real (gimbalgen.sil.run_closed_loop_mekf, float C,
    2 s still start + MOTION_S of motion = 16,000 ticks; the camera held from 9.5 s on) with
    gimbal_step's inputs recorded: records (fail = 0, link = 0), the loop's torques and status
    words."""
    import dataclasses

    from gimbalgen import GimbalModel, load_params, sil
    from gimbalgen.codegen.cffi_build import load_generated
    from gimbalgen.scenario import get_scenario

    params = load_params()
    rec = _Recorder(load_generated(params, "float"))
    with mock.patch.object(sil, "load_generated", lambda p, real: rec):
        run = sil.run_closed_loop_mekf(
            GimbalModel(params), dataclasses.replace(get_scenario("paper"), duration=MOTION_S),
            "float", seed=seed)
    n = len(run.t)
    assert len(rec.sensors) == n, "run_closed_loop_mekf no longer calls load_generated().lib"
    sens = np.frombuffer(b"".join(s[:60] for s in rec.sensors), "<f4").reshape(n, 15)
    sp = np.frombuffer(b"".join(s[:28] for s in rec.setpoints), "<f4").reshape(n, 7)
    out = np.zeros(n, RECORD)
    for k, name in enumerate(("omega0", "acc0", "omega3", "acc3", "q")):
        out[name] = sens[:, 3 * k:3 * k + 3]
    out["r3d"], out["omega3d"] = sp[:, :4], sp[:, 4:]
    tau = np.array(rec.tau, np.float32)
    assert np.array_equal(tau, run.tau.astype(np.float32))
    return out, tau, np.array(rec.status, np.uint32)


def inject_bad_samples(records: np.ndarray) -> dict:
    """A few ticks of bad samples written over the recording (in place): non-finite, beyond full
    scale (gyro 450 deg/s, accelerometer 10 g), failed HAL reads (their valid bits cleared by the
    tick), a failed and a non-finite set-point. Returns tick -> description."""
    bad = {}

    def put(k, what, field=None, idx=None, value=None, fail=0):
        if field is not None:
            records[field][k, idx] = value
        records["fail"][k] |= fail
        bad[k] = what
    put(5000, "IMU3 gyro x NaN", "omega3", 0, np.nan)
    put(5001, "IMU0 accelerometer z 200 m/s^2 (> 10 g)", "acc0", 2, 200.0)
    put(5002, "encoder q2 +inf", "q", 1, np.inf)
    for k in (5003, 5004, 5005):
        put(k, "IMU0 read fails", fail=FAIL_IMU0)
    put(5006, "encoder read fails", fail=FAIL_ENCODERS)
    put(8000, "IMU0 gyro y 20 rad/s (> 450 deg/s)", "omega0", 1, 20.0)
    put(8001, "both IMU reads fail", fail=FAIL_IMU0 | FAIL_IMU3)
    put(8002, "no direct set-point: the generator's, from the estimate", fail=FAIL_SETPOINT)
    put(8003, "set-point r3d w NaN", "r3d", 0, np.nan)
    return bad


def operator_script(records: np.ndarray) -> dict:
    """From FOLLOW_FROM on (in place): the generator's set-point, the operator in pan-follow,
    a yaw stick, a recenter, FPV, a failed operator read and an invalid mode. Returns tick ->
    description of the events."""
    from gimbalgen.abi import flag
    gen = slice(FOLLOW_FROM, None)
    records["fail"][gen] |= FAIL_SETPOINT
    records["mode"][gen] = flag("GIMBAL_FOLLOW_MODE_PAN")
    records["joystick"][FOLLOW_FROM + 1000:FOLLOW_FROM + 1500, 0] = 0.5
    records["command"][FOLLOW_FROM + 2000] = flag("GIMBAL_FOLLOW_RECENTER")
    records["mode"][FOLLOW_FROM + 2500:] = flag("GIMBAL_FOLLOW_MODE_FPV")
    records["fail"][FOLLOW_FROM + 2800] |= FAIL_OPERATOR
    records["mode"][FOLLOW_FROM + 2900] = 7
    return {FOLLOW_FROM: "pan-follow", FOLLOW_FROM + 1000: "yaw stick 0.5 for 0.5 s",
            FOLLOW_FROM + 2000: "recenter", FOLLOW_FROM + 2500: "FPV",
            FOLLOW_FROM + 2800: "operator read fails", FOLLOW_FROM + 2900: "mode 7 (invalid)"}


@dataclass
class LinkStream:
    data: bytes               # the manager's bytes, in order
    events: dict              # tick -> what arrives before it
    frames: int               # good frames sent (the device counts them all)
    bad_crc: int              # frames sent with a broken checksum
    invalid: int              # SET_ATTITUDE frames it must refuse (both YAW_IN flags)
    attitude_ticks: list      # ticks whose good SET_ATTITUDE carries the target
    target_q: list            # the target, FRD in NED (w x y z)
    request_tick: int         # REQUEST_MESSAGE(GIMBAL_DEVICE_INFORMATION) arrives before it
    interval_tick: int        # SET_MESSAGE_INTERVAL(ATTITUDE_STATUS, 20 ms) arrives before it
    last_tick: int            # the last attitude frame arrives before it


LINK_HZ = 20                  # the attitude stream's rate (PX4's)
STATUS_US = 20_000            # the status interval asked for: 50 Hz


def link_stream(records: np.ndarray, seed: int = 7) -> LinkStream:
    """A gimbal manager (system 1, component 1) on the link from LINK_FROM (in place: sets
    records["link"]): its HEARTBEAT and a REQUEST_MESSAGE for the device's INFORMATION, a
    SET_MESSAGE_INTERVAL for a 50 Hz ATTITUDE_STATUS, then a 20 Hz GIMBAL_DEVICE_SET_ATTITUDE
    stream for 2 s with PX4's flags (ROLL|PITCH|YAW_LOCK: earth frame) holding the camera where
    the recorded closed loop held it (so the replayed sensors agree with the commanded
    set-point once the generator is there), with random bytes and false start bytes, a frame
    with a broken checksum (a 60 deg pitch) and an invalid frame (both YAW_IN flags) between
    its frames; then silence, so the device times out to HOLD 1 s after the last frame."""
    from gimbalgen import load_params
    from gimbalgen.follow import camera_axes
    from gimbalgen.studies.follow_sil import frd_angles, frd_angles_function
    from gimbalgen.studies.mavlink_dev import client
    from gimbalgen.studies.mavlink_sil import ned_quat

    common, mav = client()
    fn = frd_angles_function(camera_axes(load_params()))
    hold = records["r3d"][LINK_FROM].astype(float)
    assert np.allclose(records["r3d"][LINK_FROM:], hold, atol=1e-6), "the camera is not held"
    q = ned_quat(frd_angles(fn, hold[None, :])[0])
    lock = (common.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | common.GIMBAL_DEVICE_FLAGS_PITCH_LOCK
            | common.GIMBAL_DEVICE_FLAGS_YAW_LOCK)
    nan = float("nan")
    rng = np.random.default_rng(seed)
    at: dict = {}             # tick -> [(bytes, description)]

    def put(k, data, what):
        at.setdefault(k, []).append((data, what))

    def cmd(command, *p):
        return common.MAVLink_command_long_message(1, 154, command, 0, *p, *[0.0] * (7 - len(p)))

    def attitude(qq, flags=lock):
        return common.MAVLink_gimbal_device_set_attitude_message(1, 154, flags, qq, nan, nan, nan)

    req, itv = LINK_FROM + 100, LINK_FROM + 200
    put(req, common.MAVLink_heartbeat_message(common.MAV_TYPE_QUADROTOR,
                                               common.MAV_AUTOPILOT_PX4, 0, 0,
                                               common.MAV_STATE_ACTIVE, 3).pack(mav),
        "manager HEARTBEAT")
    put(req, cmd(common.MAV_CMD_REQUEST_MESSAGE,
                 common.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION).pack(mav),
        "REQUEST_MESSAGE(GIMBAL_DEVICE_INFORMATION)")
    put(itv, cmd(common.MAV_CMD_SET_MESSAGE_INTERVAL,
                 common.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS, STATUS_US).pack(mav),
        "SET_MESSAGE_INTERVAL(ATTITUDE_STATUS, 20 ms)")
    period = 1000 // LINK_HZ
    ticks = list(range(LINK_FROM + 300, LINK_FROM + 2301, period))
    for k in ticks:
        put(k, attitude(q).pack(mav), "SET_ATTITUDE (hold, earth frame)")
    garbage = bytes(int(b) for b in rng.integers(0, 256, 40) if b not in (0xFD, 0xFE))
    put(ticks[8] + 25, garbage + b"\xfe\xfe\xfd" + bytes(rng.integers(0, 256, 5).astype(np.uint8)),
        "40 random bytes, false start bytes, a truncated frame")
    wild = bytearray(attitude(ned_quat([0.0, 60 * np.pi / 180, 0.0])).pack(mav))
    wild[-1] ^= 0x5A
    put(ticks[10] + 25, bytes(wild), "SET_ATTITUDE, pitch +60 deg, checksum broken")
    put(ticks[12] + 25, attitude(ned_quat([0.0, 60 * np.pi / 180, 0.0]),
                                 lock | common.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
                                 | common.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME).pack(mav),
        "SET_ATTITUDE with both YAW_IN flags (invalid)")
    data, events = bytearray(), {}
    records["link"][LINK_FROM:] = LINK_UP
    for k in sorted(at):
        chunk = b"".join(d for d, _ in at[k])
        assert len(chunk) <= 256, "more than the app reads in one tick"
        data += chunk
        records["link"][k] |= len(chunk)
        events[k] = "; ".join(w for _, w in at[k])
    return LinkStream(bytes(data), events, frames=3 + len(ticks) + 1, bad_crc=1, invalid=1,
                      attitude_ticks=ticks, target_q=q, request_tick=req, interval_tick=itv,
                      last_tick=ticks[-1])


def canned(seed: int | None = None) -> Canned:
    records, tau, status = record_closed_loop(seed)
    bad = inject_bad_samples(records)
    events = operator_script(records)
    link = link_stream(records)
    return Canned(records, tau, status, bad, min(bad), events, link)


# ---- builds and runs ----------------------------------------------------------------------------

@dataclass
class Build:
    image: Path        # the unmodified image
    hil: Path          # the test image
    host: Path         # its host reference, on the image's libm (newlib's, built for the host)
    recorded: Path     # the host reference on glibc's libm: the recorded closed loop's


def newlib_tar() -> str:
    """The newlib sources the host reference is built from, as firmware_c/Makefile finds them
    ("" when newlib-source is not installed)."""
    r = subprocess.run(["make", "-s", "-C", str(FW), "newlib-tar"], capture_output=True,
                       text=True, check=True)
    return r.stdout.strip()


def build(build_dir: Path) -> Build:
    r = subprocess.run(["make", "-s", "-C", str(FW), "hil", f"BUILD={build_dir}",
                        f"PYTHON={sys.executable}"],
                       capture_output=True, text=True, timeout=300)
    if r.returncode != 0:
        raise RuntimeError(f"make -C firmware_c hil failed:\n{r.stdout}{r.stderr}")
    return Build(build_dir / "m4" / "gimbal_fw.elf", build_dir / "hil" / "gimbal_hil.elf",
                 build_dir / "hil" / "replay_host_newlib", build_dir / "hil" / "replay_host")


@dataclass
class Replay:
    tick: np.ndarray       # uint32
    tau_bits: np.ndarray   # (n, 3) uint32
    status: np.ndarray     # uint32
    counts: np.ndarray     # SysTick counts across gimbal_app_tick (0 on the host)
    tx: np.ndarray         # bytes the tick wrote on the link
    cal: tuple             # SysTick counts: two back-to-back reads, 1000 NOPs between two reads
    device: dict           # the MAVLink device's counters at the end
    link_out: bytes = b""  # the bytes written on the link, in order
    wall_s: float = 0.0

    @property
    def tau(self) -> np.ndarray:
        return self.tau_bits.view(np.float32)


def parse_replay(text: str) -> Replay:
    lines = text.splitlines()
    if not lines or not lines[0].startswith("c ") or not lines[-1].startswith("e "):
        raise ValueError(f"not a replay output: {text[:200]!r} ... {text[-200:]!r}")
    cal = tuple(int(w, 16) for w in lines[0].split()[1:3])
    rows = np.array([[int(w, 16) for w in ln.split()[1:]] for ln in lines[1:-1]], np.uint32)
    end = [int(w, 16) for w in lines[-1].split()[1:]]
    if len(rows) != end[0]:
        raise ValueError("replay output: tick lines missing")
    device = dict(zip(("rx_frames", "rx_bad_crc", "rx_skipped", "rx_rejected"), end[1:]))
    return Replay(rows[:, 0], rows[:, 1:4].copy(), rows[:, 4].copy(), rows[:, 5].copy(),
                  rows[:, 6].copy(), cal, device)


def write_records(records: np.ndarray, path: Path) -> Path:
    path.write_bytes(records.astype(RECORD).tobytes())
    return path


def run_host(exe: Path, data: Path, link_in: bytes, timeout: float = 60) -> Replay:
    """The host reference on the replay file and the link's bytes."""
    lin, lout = data.with_suffix(".link_in"), data.with_suffix(".host_link_out")
    lin.write_bytes(link_in)
    t0 = time.monotonic()
    r = subprocess.run([str(exe), str(data), str(lin), str(lout)], capture_output=True,
                       text=True, timeout=timeout)
    if r.returncode != 0:
        raise RuntimeError(f"{exe.name} failed ({r.returncode}): {r.stderr}")
    rep = parse_replay(r.stdout)
    rep.link_out = lout.read_bytes()
    rep.wall_s = time.monotonic() - t0
    return rep


def _qemu_opt(path: Path) -> str:
    return str(path).replace(",", ",,")     # a comma inside a QEMU option value is doubled


def run_qemu_replay(elf: Path, data: Path, link_in: bytes, shift: int = ICOUNT_SHIFT,
                    timeout: float = 180) -> Replay:
    """The test image under -icount shift=SHIFT,sleep=off; the data file is named on the
    semihosting command line, the semihosting console goes to a file. USART1 is a Unix socket
    QEMU serves (it starts the machine once connected): after the image's LINK_READY byte the
    link's bytes go in (the image takes each tick's from USART1 before the tick), and what the
    image sends is read until QEMU exits."""
    data = data.resolve()
    out = data.with_suffix(".out")
    out.unlink(missing_ok=True)
    with tempfile.TemporaryDirectory(prefix="gg-hil-") as d:
        uart = Path(d) / "uart.sock"
        cmd = [QEMU, "-M", MACHINE, "-nographic", "-monitor", "none",
               "-chardev", f"socket,id=uart,path={_qemu_opt(uart)},server=on,wait=on",
               "-serial", "chardev:uart", "-icount", f"shift={shift},sleep=off",
               "-chardev", f"file,id=semihost,path={_qemu_opt(out)}",
               "-semihosting-config", f"enable=on,target=native,chardev=semihost,"
                                      f"arg=gimbal_hil,arg={data.name}",
               "-kernel", str(elf)]
        t0 = time.monotonic()
        p = subprocess.Popen(cmd, cwd=data.parent, stdin=subprocess.DEVNULL,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            sock = _connect(uart, p, 30)
            with sock:
                sock.settimeout(timeout)
                first = sock.recv(1)
                if first != bytes([LINK_READY]):
                    raise RuntimeError(f"USART1: {first!r} before the stream, not LINK_READY")
                sock.sendall(link_in)
                got = bytearray()
                while chunk := sock.recv(65536):       # QEMU closes the socket as it exits
                    got += chunk
                    if time.monotonic() - t0 > timeout:
                        raise RuntimeError(f"QEMU did not exit within {timeout} s")
            _, err = p.communicate(timeout=max(1.0, timeout - (time.monotonic() - t0)))
        except (subprocess.TimeoutExpired, socket.timeout):
            raise RuntimeError(f"QEMU did not exit within {timeout} s: {' '.join(cmd)}") from None
        finally:
            if p.poll() is None:
                p.kill()
                p.communicate()
    wall = time.monotonic() - t0
    text = out.read_text() if out.exists() else ""
    if p.returncode != 0:
        raise RuntimeError(f"QEMU exited with {p.returncode}: {err}\n{text[-500:]}")
    rep = parse_replay(text)
    rep.link_out, rep.wall_s = bytes(got), wall
    return rep


def instructions(rep: Replay, shift: int = ICOUNT_SHIFT) -> tuple[np.ndarray, float]:
    """Instructions per tick from the SysTick counts (less the two reads' own counts), and the
    calibration: the 1000 NOPs measured the same way (1000 when the method is exact)."""
    per_insn = CPU_HZ * 2 ** shift / 1e9
    empty, nops = rep.cal
    return (rep.counts.astype(float) - empty) / per_insn, (nops - empty) / per_insn


def compare(m4: Replay, host: Replay) -> dict:
    """Tick by tick: the emulated M4 against the host float build."""
    n = min(len(m4.tick), len(host.tick))
    d = np.abs(m4.tau[:n].astype(float) - host.tau[:n].astype(float))
    same = np.all(m4.tau_bits[:n] == host.tau_bits[:n], axis=1)
    diverge = np.flatnonzero(~same)
    return dict(ticks=n, ticks_equal_length=len(m4.tick) == len(host.tick),
                max_dtau=float(np.nanmax(d)) if n else np.nan,
                max_dtau_tick=int(np.nanargmax(d.max(axis=1))) if n else -1,
                nan_mismatch=int(np.sum(np.isnan(m4.tau[:n]) != np.isnan(host.tau[:n]))),
                bit_identical_ticks=int(same.sum()),
                first_divergent_tick=int(diverge[0]) if len(diverge) else None,
                status_equal=bool(np.array_equal(m4.status[:n], host.status[:n])),
                status_mismatches=int(np.sum(m4.status[:n] != host.status[:n])))


# ---- the unmodified image: the tick rate through QMP --------------------------------------------

def symbol(elf: Path, name: str) -> int:
    nm = subprocess.run(["arm-none-eabi-nm", str(elf)], capture_output=True, text=True,
                        check=True).stdout
    hits = [int(a, 16) for a, _, s in (ln.split() for ln in nm.splitlines() if ln.count(" ") == 2)
            if s == name]
    if len(hits) != 1:
        raise LookupError(f"{name}: {len(hits)} symbols in {elf}")
    return hits[0]


def ticks_offset() -> int:
    """offsetof(gimbal_app, ticks) for the M4 target (the cross compiler's own layout)."""
    src = ('#include <stddef.h>\n#include "gimbal_app.h"\n'
           "const unsigned gg_off = offsetof(gimbal_app, ticks);\n")
    r = subprocess.run(["arm-none-eabi-gcc", "-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16",
                        "-mfloat-abi=hard", "-std=c99", "-I", str(FW / "app"), "-I",
                        str(FW / "mavlink"), "-I", str(ROOT / "generated" / "float"), "-S", "-o",
                        "-", "-x", "c", "-"],
                       input=src, capture_output=True, text=True, check=True)
    return int(re.search(r"gg_off:\s*\.word\s+(\d+)", r.stdout)[1])


def _connect(path: Path, proc: subprocess.Popen, timeout: float) -> socket.socket:
    """A Unix socket QEMU serves (its file appears before QEMU listens on it)."""
    t_end = time.monotonic() + timeout
    while True:
        sock = socket.socket(socket.AF_UNIX)
        sock.settimeout(timeout)
        try:
            sock.connect(str(path))
            return sock
        except (FileNotFoundError, ConnectionRefusedError):
            sock.close()
            if proc.poll() is not None or time.monotonic() > t_end:
                raise RuntimeError(f"QEMU did not serve {path.name}: "
                                   f"{proc.communicate()[1] if proc.poll() is not None else ''}")
            time.sleep(0.01)


class Qmp:
    """A minimal QMP client (JSON lines)."""

    def __init__(self, sock: socket.socket):
        self.sock, self.f = sock, sock.makefile("rw")
        json.loads(self.f.readline())                       # the greeting
        self.cmd("qmp_capabilities")

    def cmd(self, name: str, **args):
        self.f.write(json.dumps({"execute": name, "arguments": args}) + "\n")
        self.f.flush()
        while True:
            line = self.f.readline()
            if not line:
                raise ConnectionError("QMP closed")
            r = json.loads(line)
            if "error" in r:
                raise RuntimeError(f"QMP {name}: {r['error']}")
            if "return" in r:
                return r["return"]

    def words(self, addr: int, n: int = 1) -> list[int]:
        """32-bit words through the CPU's view of memory (the monitor's x, which also sees the
        System Control Space: SysTick, NVIC)."""
        out = self.cmd("human-monitor-command", **{"command-line": f"x /{n}wx {addr:#x}"})
        return [int(w, 16) for ln in out.splitlines() for w in ln.split(":")[1].split()]


class Qtest:
    """QEMU's qtest protocol, for its one use here: register writes the monitor cannot make
    (QEMU's gdbstub drops debug writes to device registers)."""

    def __init__(self, sock: socket.socket):
        self.sock, self.f = sock, sock.makefile("rw")

    def writel(self, addr: int, value: int):
        self.f.write(f"writel {addr:#x} {value:#x}\n")
        self.f.flush()
        if self.f.readline().strip() != "OK":
            raise RuntimeError(f"qtest writel {addr:#x} failed")


SYST_CSR = 0xE000_E010        # SysTick control/status, reload, current value
NVIC_ISER0 = 0xE000_E100      # NVIC interrupt set-enable registers (IRQ 0-63)
TIM2, TIM3 = 0x4000_0000, 0x4000_0400
TIM_CR1, TIM_DIER, TIM_CNT, TIM_PSC, TIM_ARR = 0x00, 0x0C, 0x24, 0x28, 0x2C
TIM2_CNT = TIM2 + TIM_CNT
PACER_NS = 300_000            # TIM3 period in the "pacer" mode: 0.3 ms (QEMU's timers: 1 GHz)
RATE_MODES = ("pacer", "plain", "realtime")


def tick_rate(elf: Path, mode: str = "pacer", virtual_s: float = 2.0,
              timeout: float = 30) -> dict:
    """Boot the unmodified image, run it for ``virtual_s`` seconds of virtual time and count
    its ticks (g_app.ticks) against the virtual clock.

    Before the first instruction (-S), TIM2's prescaler is set to 999 through qtest, so that its
    counter counts virtual microseconds (QEMU's STM32 timers run at 1 GHz and count while
    disabled; the image never uses TIM2). QMP then runs the machine and samples the counters
    with the machine stopped. Modes:

    * ``pacer`` (the check): -icount shift=3,sleep=off, deterministic: virtual time advances by
      instructions and jumps from one timer deadline to the next while the CPU sleeps in WFI,
      however busy the host is. QEMU 7.2 notices an interrupt that wakes the CPU from WFI only
      at the next such deadline, which in this image is the next SysTick expiry: it would take
      every second SysTick ("plain"). So TIM3 runs as a pacer, a timer deadline every 0.3 ms,
      with its update interrupt pending in the NVIC but never enabled (the image enables no
      NVIC interrupt: checked) -- it never reaches the CPU;
    * ``plain``: the same without the pacer (shows the QEMU artefact: ~500 Hz);
    * ``realtime``: no -icount, the virtual clock is the host clock; a busy host starves QEMU
      for more than 1 ms now and then and ticks are lost (never gained)."""
    if mode not in RATE_MODES:
        raise ValueError(f"mode: one of {RATE_MODES}")
    ticks_addr = symbol(elf, "g_app") + ticks_offset()
    over_addr = symbol(elf, "g_overruns")
    icount = [] if mode == "realtime" else ["-icount", "shift=3,sleep=off"]
    with tempfile.TemporaryDirectory(prefix="gg-hil-") as d:
        qmp_sock, qtest_sock = Path(d) / "qmp.sock", Path(d) / "qtest.sock"
        cmd = [QEMU, "-M", MACHINE, "-nographic", "-monitor", "none", "-serial", "none", "-S",
               *icount, "-qmp", f"unix:{_qemu_opt(qmp_sock)},server=on,wait=off",
               "-qtest", f"unix:{_qemu_opt(qtest_sock)},server=on,wait=off",
               "-qtest-log", "/dev/null",
               "-kernel", str(elf)]
        p = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
        socks = []
        try:
            socks.append(_connect(qtest_sock, p, timeout))
            socks.append(_connect(qmp_sock, p, timeout))
            qt, qmp = Qtest(socks[0]), Qmp(socks[1])
            qt.writel(TIM2 + TIM_PSC, 999)
            if mode == "pacer":
                for reg, v in ((TIM_ARR, PACER_NS - 1), (TIM_DIER, 1), (TIM_CNT, 0), (TIM_CR1, 1)):
                    qt.writel(TIM3 + reg, v)

            def sample():
                qmp.cmd("stop")
                return dict(ticks=qmp.words(ticks_addr)[0], overruns=qmp.words(over_addr)[0],
                            us=qmp.words(TIM2_CNT)[0], wall=time.monotonic())
            qmp.cmd("cont")
            t_end = time.monotonic() + timeout
            time.sleep(0.05)
            a = sample()                   # after boot: the first ticks have run
            qmp.cmd("cont")
            while True:
                time.sleep(0.05)
                b = sample()
                if (b["us"] - a["us"]) % 2 ** 32 >= virtual_s * 1e6:
                    break
                if time.monotonic() > t_end:
                    raise RuntimeError(f"{mode}: {virtual_s} s of virtual time took > {timeout} s")
                qmp.cmd("cont")
            csr, rvr, _ = qmp.words(SYST_CSR, 3)
            iser = qmp.words(NVIC_ISER0, 2)
        finally:
            for sk in socks:
                sk.close()
            p.kill()
            p.communicate()
    virt = ((b["us"] - a["us"]) % 2 ** 32) / 1e6
    n = b["ticks"] - a["ticks"]
    return dict(mode=mode, ticks=n, overruns=b["overruns"] - a["overruns"], virtual_s=virt,
                wall_s=b["wall"] - a["wall"], hz=n / virt, start_ticks=a["ticks"],
                systick_csr=csr, systick_reload=rvr, nvic_enabled=iser,
                systick_hz=CPU_HZ / (rvr + 1) if csr & 7 == 7 else 0.0)


# ---- the link: the image's bytes back through pymavlink ----------------------------------------

def link_frames(rep: Replay) -> list:
    """(tick, message) of every frame the replay wrote on the link, parsed by pymavlink (the
    gimbal manager's side)."""
    from gimbalgen.studies.mavlink_dev import client

    _, mav = client()
    ticks = np.repeat(np.arange(len(rep.tx)), rep.tx)
    if len(ticks) != len(rep.link_out):
        raise ValueError(f"link: {len(rep.link_out)} bytes out, the tick lines count {len(ticks)}")
    out = []
    for k, b in zip(ticks, rep.link_out):
        m = mav.parse_char(bytes([b]))
        if m is not None:
            out.append((int(k), m))
    if mav.total_receive_errors:
        raise ValueError(f"link: {mav.total_receive_errors} frames pymavlink could not take")
    return out


def link_summary(c: Canned, m4: Replay, host: Replay) -> dict:
    """The link segment: what the device took, what it sent (parsed), the M4 against the host,
    and the torque against the recorded closed loop once the stream holds the camera where the
    loop held it (the replayed sensors are the loop's)."""
    L = c.link
    fm, fh = link_frames(m4), link_frames(host)
    same = len(fm) == len(fh) and all(
        a[0] == b[0] and a[1].get_type() == b[1].get_type() for a, b in zip(fm, fh))
    dq = max((float(np.max(np.abs(np.subtract(a[1].q, b[1].q)))) for a, b in zip(fm, fh)
              if a[1].get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS"), default=np.nan)
    by = lambda name: [(k, m) for k, m in fm if m.get_type() == name]     # noqa: E731
    status = by("GIMBAL_DEVICE_ATTITUDE_STATUS")
    st_k = np.array([k for k, _ in status])
    before = np.diff(st_k[st_k < L.interval_tick])
    after = np.diff(st_k[st_k > L.interval_tick + 1])
    info = [k for k, _ in by("GIMBAL_DEVICE_INFORMATION")]
    acks = [(k, m.command, m.result) for k, m in by("COMMAND_ACK")]
    comm_err = [k for k, m in status if m.failure_flags & 128]     # COMMS_ERROR: HOLD
    one_yaw_in = all(bin(m.flags & 0x60).count("1") == 1 for _, m in status)
    d = np.abs(m4.tau.astype(float) - c.tau.astype(float)).max(axis=1)
    held = slice(L.last_tick - 200, L.last_tick)
    hold = slice(L.last_tick + 1100, len(d))
    ins, _ = instructions(m4)
    link_ins = ins[LINK_FROM:]
    rx = (c.records["link"][LINK_FROM:] & LINK_BYTES) > 0
    return dict(
        bytes_in=len(L.data), bytes_out=len(m4.link_out), frames_sent=L.frames,
        bad_crc_sent=L.bad_crc, invalid_sent=L.invalid, device_m4=m4.device,
        device_host=host.device, frames_out=len(fm), frames_equal=same,
        tx_counts_equal=bool(np.array_equal(m4.tx, host.tx)), status_q_max_diff=dq,
        heartbeats=[k for k, _ in by("HEARTBEAT")],
        heartbeat_types=sorted({m.type for _, m in by("HEARTBEAT")}),
        src_components=sorted({m.get_srcComponent() for _, m in fm}),
        info_after_ms=(info[0] - L.request_tick) if info else None, acks=acks,
        status_interval_before_ms=(float(before.mean()) if len(before) else np.nan),
        status_interval_after_ms=(float(after.mean()) if len(after) else np.nan),
        status_interval_after_max_ms=(int(after.max()) if len(after) else -1),
        one_yaw_in_flag=one_yaw_in,
        hold_after_ms=(comm_err[0] - L.last_tick) if comm_err else None,
        dtau_before_ms0=float(d[LINK_FROM - 100:LINK_FROM].max()),
        dtau_held_max=float(d[held].max()), dtau_hold_max=float(d[hold].max()),
        tau_loop_held_max=float(np.abs(c.tau[held]).max()),
        insn_mean=float(link_ins.mean()), insn_worst=float(link_ins.max()),
        insn_worst_tick=int(LINK_FROM + link_ins.argmax()),
        insn_rx_mean=float(link_ins[rx].mean()),
        insn_split=float(link_ins.mean() - ins[FOLLOW_FROM:LINK_FROM].mean()))


# ---- the report ---------------------------------------------------------------------------------

def summary(c: Canned, m4: Replay, host: Replay, recorded: Replay) -> dict:
    """``host``: the host reference on the image's libm; ``recorded``: on the recorded closed
    loop's (glibc's)."""
    cmp_ = compare(m4, host)
    ins, cal = instructions(m4)
    k = c.first_bad
    loop = np.abs(recorded.tau[:k].astype(float) - c.tau[:k].astype(float))
    direct, gen = ins[:FOLLOW_FROM], ins[FOLLOW_FROM:LINK_FROM]
    return dict(
        compare=cmp_, calibration_1000_nops=cal, icount_shift=ICOUNT_SHIFT,
        insn_mean=float(direct.mean()), insn_worst=float(direct.max()),
        insn_worst_tick=int(direct.argmax()), insn_first=float(ins[0]),
        insn_worst_after_first=float(direct[1:].max()),
        insn_p99=float(np.percentile(direct, 99)),
        follow_ticks=len(gen), follow_insn_mean=float(gen.mean()),
        follow_insn_worst=float(gen.max()), follow_insn_p99=float(np.percentile(gen, 99)),
        follow_insn_split=float(gen.mean() - direct[FOLLOW_FROM // 2:].mean()),
        replay_vs_closed_loop_max_dtau=float(loop.max()),
        replay_vs_closed_loop_bit_identical=int(np.all(recorded.tau_bits[:k]
                                                       == c.tau[:k].view(np.uint32), axis=1).sum()),
        replay_vs_closed_loop_ticks=k, bad_ticks=len(c.bad),
        qemu_wall_s=m4.wall_s, host_wall_s=host.wall_s, link=link_summary(c, m4, host))


def report(s: dict, rates: dict) -> str:
    """``s`` from :func:`summary`, ``rates`` mode -> :func:`tick_rate`."""
    c = s["compare"]
    lines = [
        f"emulated board: qemu-system-arm -M {MACHINE} (STM32F405, Cortex-M4F, 168 MHz)",
        f"replay: {c['ticks']} ticks of the paper scenario's closed loop "
        f"({s['bad_ticks']} ticks of bad samples), QEMU {s['qemu_wall_s']:.2f} s wall",
        f"  max |tau_m4 - tau_host| = {c['max_dtau']:.3g} N m (tick {c['max_dtau_tick']}; "
        f"limit {TOL_TAU:g})",
        f"  bit-identical ticks: {c['bit_identical_ticks']} / {c['ticks']} "
        f"(first difference at tick {c['first_divergent_tick']})",
        f"  status words equal: {c['status_equal']} ({c['status_mismatches']} mismatches)",
        f"  host replay (glibc's libm) vs the recorded closed loop, ticks before the first "
        f"bad sample "
        f"({s['replay_vs_closed_loop_ticks']}): max |dtau| = "
        f"{s['replay_vs_closed_loop_max_dtau']:.3g} N m, "
        f"{s['replay_vs_closed_loop_bit_identical']} bit-identical",
        f"instructions per tick (gimbal_app_tick, -icount shift={s['icount_shift']}, SysTick "
        f"counts; 1000 NOPs measure {s['calibration_1000_nops']:.2f}):",
        f"  the HAL's set-point (ticks 0-{FOLLOW_FROM - 1}): mean {s['insn_mean']:.0f}, worst "
        f"{s['insn_worst']:.0f} (tick {s['insn_worst_tick']}), worst after the first "
        f"{s['insn_worst_after_first']:.0f}, p99 {s['insn_p99']:.0f}, first tick "
        f"{s['insn_first']:.0f}",
        f"  the set-point generator's ({s['follow_ticks']} ticks from {FOLLOW_FROM}: pan-follow, "
        f"stick, recenter, FPV): mean {s['follow_insn_mean']:.0f}, worst "
        f"{s['follow_insn_worst']:.0f}, p99 {s['follow_insn_p99']:.0f}; the generator's share "
        f"of the mean {s['follow_insn_split']:.0f} (against the HAL's set-point's ticks "
        f"{FOLLOW_FROM // 2}-{FOLLOW_FROM - 1})",
    ]
    k = s["link"]
    dev = k["device_m4"]
    lines += [
        f"MAVLink on USART1 (ticks {LINK_FROM}-{c['ticks'] - 1}; set-point generator, the "
        f"operator in FPV): {k['bytes_in']} bytes in from a pymavlink manager, "
        f"{k['bytes_out']} out",
        f"  device took {dev['rx_frames']} frames of {k['frames_sent']} good sent (its "
        f"counters on the host: {'the same' if k['device_host'] == dev else k['device_host']}),"
        f" {dev['rx_bad_crc']} bad checksum, {dev['rx_rejected']} refused, {dev['rx_skipped']}"
        f" bytes skipped",
        f"  out, parsed by pymavlink: {k['frames_out']} frames, HEARTBEAT at ticks "
        f"{k['heartbeats']}, INFORMATION {k['info_after_ms']} ms after the request, ACKs "
        f"{[(a[0], a[1], a[2]) for a in k['acks']]} (tick, command, result)",
        f"  ATTITUDE_STATUS every {k['status_interval_before_ms']:.1f} ms, then "
        f"{k['status_interval_after_ms']:.1f} ms (worst {k['status_interval_after_max_ms']}) "
        f"after SET_MESSAGE_INTERVAL 20 ms; one YAW_IN flag in each: {k['one_yaw_in_flag']}; "
        f"HOLD (COMMS_ERROR) {k['hold_after_ms']} ms after the last frame",
        f"  M4 and host: the same frames on the same ticks {k['frames_equal']}, status q within "
        f"{k['status_q_max_diff']:.2g}",
        f"  |tau_m4 - tau_loop|, the recorded loop holding the camera where the stream holds it: "
        f"{k['dtau_before_ms0']:.3f} N m before the link (FPV on the replayed sensors), "
        f"{k['dtau_held_max']:.3f} N m over the stream's last 200 ms (the loop's |tau| up to "
        f"{k['tau_loop_held_max']:.3f}), {k['dtau_hold_max']:.3f} N m in HOLD after the time-out",
        f"  instructions per tick: mean {k['insn_mean']:.0f} (ticks receiving bytes "
        f"{k['insn_rx_mean']:.0f}), worst {k['insn_worst']:.0f} (tick {k['insn_worst_tick']}); "
        f"the link's share of the mean {k['insn_split']:.0f} (against ticks "
        f"{FOLLOW_FROM}-{LINK_FROM - 1})",
    ]
    for mode, r in rates.items():
        if mode == RATE_MODES[0]:
            lines.append(f"unmodified image: SysTick CSR {r['systick_csr']:#x}, reload "
                         f"{r['systick_reload']} -> {r['systick_hz']:.1f} Hz at "
                         f"{CPU_HZ / 1e6:g} MHz; NVIC enabled {r['nvic_enabled']}")
        lines.append(f"  tick rate ({mode}): {r['ticks']} ticks in {r['virtual_s']:.6f} s "
                     f"virtual ({r['wall_s']:.2f} s host) = {r['hz']:.2f} Hz, overruns "
                     f"{r['overruns']}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--build", type=Path, default=FW / "build",
                    help="firmware_c build folder (default firmware_c/build)")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "hil",
                    help="replay data, outputs and summary.json (default out/hil)")
    a = ap.parse_args(argv)
    if shutil.which(QEMU) is None:
        print(f"{QEMU} is not installed (Debian: apt-get install qemu-system-arm)")
        return 2
    a.out.mkdir(parents=True, exist_ok=True)
    b = build(a.build.resolve())
    c = canned()
    data = write_records(c.records, a.out / "replay.bin")
    m4, host = run_qemu_replay(b.hil, data, c.link.data), run_host(b.host, data, c.link.data)
    recorded = run_host(b.recorded, data, c.link.data)
    rates = {mode: tick_rate(b.image, mode) for mode in RATE_MODES}
    s = summary(c, m4, host, recorded)
    (a.out / "summary.json").write_text(json.dumps(dict(s, tick_rate=rates), indent=2) + "\n")
    text = report(s, rates)
    (a.out / "report.md").write_text("```\n" + text + "\n```\n")
    print(text)
    failures = problems(s, rates[RATE_MODES[0]])
    print("hil: ok" if not failures else "hil: FAILED: " + "; ".join(failures))
    return 0 if not failures else 1


def problems(s: dict, rate: dict) -> list[str]:
    """What fails the issue's criteria (empty: all met)."""
    c, out = s["compare"], []
    if c["ticks"] < 10_000 or not c["ticks_equal_length"]:
        out.append(f"ticks compared: {c['ticks']}")
    if not c["status_equal"]:
        out.append(f"{c['status_mismatches']} status words differ")
    if not c["max_dtau"] <= TOL_TAU or c["nan_mismatch"]:
        out.append(f"max |dtau| {c['max_dtau']:.3g} N m > {TOL_TAU:g}")
    if abs(s["calibration_1000_nops"] - 1000) >= 0.5:
        out.append(f"1000 NOPs measure {s['calibration_1000_nops']:.2f} instructions")
    if abs(rate["hz"] / 1000 - 1) > TOL_RATE or rate["systick_hz"] != 1000:
        out.append(f"tick rate {rate['hz']:.2f} Hz (SysTick {rate['systick_hz']:.1f} Hz)")
    k = s["link"]
    if k["device_m4"]["rx_frames"] != k["frames_sent"] or k["device_m4"] != k["device_host"]:
        out.append(f"link: the device took {k['device_m4']} of {k['frames_sent']} frames")
    if not (k["frames_equal"] and k["tx_counts_equal"]):
        out.append("link: the M4 and the host sent different frames")
    if k["info_after_ms"] is None or k["info_after_ms"] > 100:
        out.append(f"link: INFORMATION {k['info_after_ms']} ms after the request")
    return out


if __name__ == "__main__":
    sys.exit(main())
