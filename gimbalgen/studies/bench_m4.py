"""Cost of the generated C on a Cortex-M4F, measured by emulation (unicorn).

The firmware image built by ``make -C firmware_c m4`` is loaded into an emulated Cortex-M4 (its
FPU included); ``gimbal_ctrl_step`` is called with real inputs and every instruction from call to
return is counted (newlib's sinf/cosf/tanhf included). The stack is painted before each call and
its high-water mark read afterwards, so the stack figure includes the library calls too, unlike
``-fstack-usage``. Instruction counts are exact and repeatable; cycles are not modelled (on a
Cortex-M4F most of these instructions take one cycle, VDIV/VSQRT 14).
"""
from __future__ import annotations

import bisect
import collections
import re
import subprocess
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from .. import abi
from ..codegen.cffi_build import load_generated, reals
from ..ident_tick import BLEND_S, SETTLE_S, excitation_function
from ..model import GimbalModel
from ..params import load_params
from ..scenario import get_scenario
from ..sensors import SensorSim, open_loop_truth, sample_many
from ..sim import loop_pieces, run_closed_loop
from .variants import paper_variants

__all__ = ["M4Emulator", "bench_ctrl_step", "bench_step", "bench_ident", "bench_follow",
           "bench_mavlink", "mavlink_ram", "image_sizes", "linked_bytes"]

FLASH, FLASH_SIZE = 0x08000000, 1 << 20
RAM, RAM_SIZE = 0x20000000, 128 << 10
RETURN_ADDR = FLASH + FLASH_SIZE - 0x100      # an unused flash address the callee "returns" to
SCRATCH = RAM + 0x10000                       # params, input, output structs live here
STACK_TOP, STACK_SIZE = RAM + RAM_SIZE, 0x4000
PAINT = 0xA5A5A5A5


@dataclass
class CallResult:
    instructions: int
    stack_bytes: int
    per_function: dict
    value: int = 0           # r0 on return


class M4Emulator:
    """A Cortex-M4F running functions of an ELF image, one call at a time."""

    def __init__(self, elf_path: Path):
        # unicorn and pyelftools are development dependencies ([dev]): imported where used
        from elftools.elf.elffile import ELFFile
        from unicorn import UC_ARCH_ARM, UC_HOOK_CODE, UC_MODE_MCLASS, UC_MODE_THUMB, Uc
        from unicorn.arm_const import UC_CPU_ARM_CORTEX_M4
        with open(elf_path, "rb") as fh:
            elf = ELFFile(fh)
            symtab = elf.get_section_by_name(".symtab")
            self.symbols = {s.name: s["st_value"] for s in symtab.iter_symbols()}
            funcs = sorted((s["st_value"] & ~1, s["st_size"], s.name)
                           for s in symtab.iter_symbols()
                           if s["st_info"]["type"] == "STT_FUNC" and s["st_size"] > 0)
            sections = [(sec["sh_addr"], sec.data()) for sec in elf.iter_sections()
                        if sec["sh_flags"] & 2 and sec["sh_type"] != "SHT_NOBITS"
                        and sec["sh_size"]]
        self._funcs, self._starts = funcs, [f[0] for f in funcs]
        uc = Uc(UC_ARCH_ARM, UC_MODE_THUMB | UC_MODE_MCLASS)
        uc.ctl_set_cpu_model(UC_CPU_ARM_CORTEX_M4)
        uc.mem_map(FLASH, FLASH_SIZE)
        uc.mem_map(RAM, RAM_SIZE)
        for addr, data in sections:      # .data at its RAM address, as the start-up code would
            uc.mem_write(addr, data)
        self.uc = uc
        self._count = collections.Counter()
        uc.hook_add(UC_HOOK_CODE, self._on_instruction)

    def _on_instruction(self, uc, address, size, data):
        i = bisect.bisect_right(self._starts, address) - 1
        f = self._funcs[i] if i >= 0 else None
        self._count[f[2] if f and address < f[0] + f[1] else "?"] += 1

    def write(self, addr: int, data: bytes):
        self.uc.mem_write(addr, data)

    def read(self, addr: int, n: int) -> bytes:
        return bytes(self.uc.mem_read(addr, n))

    def call(self, name: str, *args: int) -> CallResult:
        from unicorn.arm_const import (UC_ARM_REG_LR, UC_ARM_REG_R0, UC_ARM_REG_R1,
                                       UC_ARM_REG_R2, UC_ARM_REG_R3, UC_ARM_REG_SP)
        uc = self.uc
        base = STACK_TOP - STACK_SIZE
        uc.mem_write(base, PAINT.to_bytes(4, "little") * (STACK_SIZE // 4))
        for reg, v in zip((UC_ARM_REG_R0, UC_ARM_REG_R1, UC_ARM_REG_R2, UC_ARM_REG_R3), args):
            uc.reg_write(reg, v)
        # AAPCS: arguments beyond the fourth go on the stack, 8-byte aligned
        extra = list(args[4:])
        sp = STACK_TOP - 8 * ((len(extra) + 1) // 2)
        for i, v in enumerate(extra):
            uc.mem_write(sp + 4 * i, int(v).to_bytes(4, "little"))
        uc.reg_write(UC_ARM_REG_SP, sp)
        uc.reg_write(UC_ARM_REG_LR, RETURN_ADDR | 1)
        self._count.clear()
        uc.emu_start(self.symbols[name] | 1, RETURN_ADDR)
        words = np.frombuffer(self.read(base, STACK_SIZE), dtype="<u4")
        touched = words != PAINT
        used = STACK_SIZE - 4 * int(np.argmax(touched)) if touched.any() else 0
        return CallResult(sum(self._count.values()), used, dict(self._count),
                          uc.reg_read(UC_ARM_REG_R0))


def _ctrl_inputs(n: int, seed: int = 3):
    """Controller inputs sampled along the paper scenario (reference closed loop)."""
    params = load_params()
    model = GimbalModel(params)
    sc = get_scenario("paper")
    res = run_closed_loop(model, sc, paper_variants(params)["proposed"])
    _, sensors, _ = loop_pieces(model, sc)
    rng = np.random.default_rng(seed)
    steps = np.sort(rng.choice(len(res.log["t"]), size=n, replace=False))
    L = res.log
    return [np.array(sensors(np.concatenate([L["q"][k], L["dq"][k], L["r3d"][k]]),
                             L["t"][k])).ravel() for k in steps]


def _param_offset(field: str) -> int:
    """Byte offset of a gimbal_params field in the float build."""
    return abi.PARAMS.dtype("float").fields[field][1]


def bench_ctrl_step(elf: Path, n_states: int = 50, rot_ff: float | None = None) -> dict:
    """Instructions and stack of gimbal_ctrl_step on the emulated Cortex-M4F, float build;
    ``rot_ff`` overrides the weight of the handle-rotation feedforward (0: eq. 21 as published)."""
    emu = M4Emulator(elf)
    P, I, O = SCRATCH, SCRATCH + 0x400, SCRATCH + 0x800
    emu.call("gimbal_params_default", P)
    if rot_ff is not None:
        emu.write(P + _param_offset("rot_ff"), np.float32(rot_ff).tobytes())
    counts, stacks, per = [], [], collections.Counter()
    for u in _ctrl_inputs(n_states):
        emu.write(I, np.asarray(u, np.float32).tobytes())
        r = emu.call("gimbal_ctrl_step", P, I, O)
        counts.append(r.instructions)
        stacks.append(r.stack_bytes)
        per.update(r.per_function)
    return {"instructions": {"min": int(min(counts)), "mean": float(np.mean(counts)),
                             "max": int(max(counts))},
            "stack_bytes_max": int(max(stacks)),
            "per_function_mean": {k: v / len(counts) for k, v in per.most_common()},
            "n_states": len(counts)}


def _size(tool: str, path: Path) -> dict:
    out = subprocess.run([tool, str(path)], capture_output=True, text=True, check=True).stdout
    text, data, bss = (int(x) for x in out.splitlines()[1].split()[:3])
    return {"text": text, "data": data, "bss": bss}


def image_sizes(elf: Path, size_tool: str = "arm-none-eabi-size") -> dict:
    return _size(size_tool, elf)


def linked_bytes(map_path: Path) -> dict:
    """Bytes the linker kept, by origin, from a GNU ld map file: the controller and estimator
    (gimbal.o), the camera identification and balance advisor (gimbal.o's *ident*, *balance*
    sections), the set-point generator (its *follow* sections), the MAVLink device
    (gimbal_mav.o), newlib's libm, and the rest
    (start-up, application, board, libc)."""
    text = map_path.read_text()
    text = text[text.index("Linker script and memory map"):]
    pat = re.compile(r"^ (\.(?:text|rodata|data|bss)[^\s]*)\s*\n?\s+0x([0-9a-f]+)\s+0x([0-9a-f]+)"
                     r"\s+(\S+)", re.M)
    out = collections.defaultdict(lambda: collections.Counter())
    for sec, addr, size, origin in pat.findall(text):
        if int(addr, 16) == 0:
            continue
        kind = "ram" if sec.startswith((".data", ".bss")) else "flash"
        who = ("identification" if origin.endswith("/gimbal.o")
               and ("ident" in sec or "balance" in sec) else
               "follow" if origin.endswith("/gimbal.o") and "follow" in sec else
               "mavlink" if origin.endswith("/gimbal_mav.o") else
               "controller" if origin.endswith("/gimbal.o") else
               "libm" if "libm.a" in origin else "other")
        out[who][kind] += int(size, 16)
        if sec.startswith(".data"):
            out[who]["flash"] += int(size, 16)       # initial values live in flash
    return {k: dict(v) for k, v in out.items()}


def _sample_bytes(z) -> bytes:
    """A gimbal_sensors of the float build: the sample z, every sensor valid."""
    rec = np.zeros((), abi.SENSORS.dtype("float"))
    for name, v in abi.SENSORS.split(z).items():
        rec[name] = v
    rec["valid"] = abi.valid_mask(abi.ALL_SENSORS)
    return rec.tobytes()


def _run_in(params, fn: str, sens: np.ndarray, sp: np.ndarray) -> bytes:
    """The float gimbal_state after ``fn`` (gimbal_mekf_step or gimbal_step) has run on the
    sensor rows ``sens`` from gimbal_state_init on the first, on the host (the same generated C,
    the same layout): the measured ticks then find the estimator running, as in the loop.
    (Initialised on a still sample and then fed a moving one, it met a jump of every sensor.)"""
    mod = load_generated(params, "float")
    ffi, lib = mod.ffi, mod.lib
    p, st = ffi.new("gimbal_params*"), ffi.new("gimbal_state*")
    lib.gimbal_params_default(p)
    z, est = ffi.new("gimbal_sensors*"), ffi.new("gimbal_mekf_output*")
    setpoint, out = ffi.new("gimbal_setpoint*"), ffi.new("gimbal_ctrl_output*")
    ffi.memmove(setpoint, sp.tobytes(), ffi.sizeof("gimbal_setpoint"))
    z.valid = abi.valid_mask(abi.ALL_SENSORS)
    zr = reals(ffi, z, "gimbal_sensors")
    for k, row in enumerate(sens):
        zr[:] = row
        if k == 0:
            lib.gimbal_state_init(st, p, z)
        if fn == "gimbal_step":
            lib.gimbal_step(st, p, z, setpoint, out)
        else:
            lib.gimbal_mekf_step(st, p, z, est)
    return bytes(ffi.buffer(st))


def bench_step(elf: Path, n_ticks: int = 100, run_in: float = 3.0) -> dict:
    """Instructions and stack of gimbal_mekf_step and gimbal_step per tick, over whole update
    windows of simulated sensor data (paper scenario, moving), after the power-up on the still
    handle and ``run_in`` s of the motion (run on the host: :func:`_run_in`)."""
    params = load_params()
    model = GimbalModel(params)
    Ts = params.controller.Ts
    sc = get_scenario("paper")
    warm = np.arange(-round((params.estimator.warmup_time + 0.5) / Ts), 0) * Ts
    t_in = np.concatenate([warm, np.arange(round(run_in / Ts)) * Ts])
    t = run_in + np.arange(n_ticks) * Ts
    sim = SensorSim(params)
    lead = sample_many(sim, open_loop_truth(model, sc, t_in))
    sens = sample_many(sim, open_loop_truth(model, sc, t))
    still = lead[0]
    emu = M4Emulator(elf)
    P, S, I, SP, O = SCRATCH, SCRATCH + 0x400, SCRATCH + 0x1000, SCRATCH + 0x1400, SCRATCH + 0x1800
    emu.call("gimbal_params_default", P)
    sp = np.zeros((), abi.SETPOINT.dtype("float"))
    sp["r3d"], sp["omega3d"] = [np.cos(np.pi / 4), 0, np.sin(np.pi / 4), 0], [0, 0.1, 0]
    emu.write(SP, sp.tobytes())

    sample = _sample_bytes
    res = {}
    not_ready = abi.flag("GIMBAL_MEKF_NOT_READY")
    for fn, args in (("gimbal_mekf_step", (S, P, I, O)), ("gimbal_step", (S, P, I, SP, O))):
        emu.write(I, sample(still))
        init = emu.call("gimbal_state_init", S, P, I)
        # the power-up on a sample of the handle held still, measured apart
        warm = []
        while not warm or warm[-1].value & not_ready:
            warm.append(emu.call(fn, *args))
        res[fn + " power-up"] = {
            "instructions": {"mean": float(np.mean([r.instructions for r in warm])),
                             "max": max(r.instructions for r in warm)},
            "stack_bytes_max": max(r.stack_bytes for r in warm), "n_ticks": len(warm)}
        emu.write(S, _run_in(params, fn, lead, sp))
        counts, stacks, per, flags = [], [], collections.Counter(), 0
        for z in sens:
            emu.write(I, sample(z))
            r = emu.call(fn, *args)
            counts.append(r.instructions)
            stacks.append(r.stack_bytes)
            per.update(r.per_function)
            flags |= r.value
        res[fn] = {"instructions": {"mean": float(np.mean(counts)), "max": int(max(counts)),
                                    "min": int(min(counts))},
                   "stack_bytes_max": int(max(stacks)), "n_ticks": n_ticks,
                   "flags": [f.name for g in abi.FLAG_GROUPS if g.key in ("status", "mekf")
                             for f in g.flags if flags & f.mask],
                   "per_function_mean": {k: v / n_ticks for k, v in per.most_common(8)}}
    res["gimbal_state_init"] = {"instructions": init.instructions,
                                "stack_bytes_max": init.stack_bytes}
    return res


def _stats(results) -> dict:
    counts = [r.instructions for r in results]
    return {"instructions": {"mean": float(np.mean(counts)), "max": int(max(counts)),
                             "min": int(min(counts))},
            "stack_bytes_max": int(max(r.stack_bytes for r in results)), "n_ticks": len(counts)}


def bench_ident(elf: Path, n_ticks: int = 100, seed: int = 3) -> dict:
    """Instructions and stack of gimbal_ident_step per tick on the emulated Cortex-M4F (float
    build), the handle still: settle ticks (the routine's first second) and record ticks (rows
    on even ticks, rotations on odd ones; the state's tick count set to the record's start),
    and gimbal_ident_finish once."""
    params = load_params()
    model = GimbalModel(params)
    Ts = params.controller.Ts
    sc = get_scenario("still", params.scenario)
    sim = SensorSim(params, seed)
    samples = sample_many(sim, open_loop_truth(model, sc, np.arange(n_ticks) * Ts))
    emu = M4Emulator(elf)
    P, S, I, O, R = (SCRATCH, SCRATCH + 0x400, SCRATCH + 0x1000, SCRATCH + 0x1400,
                     SCRATCH + 0x1800)
    emu.call("gimbal_params_default", P)

    sample = _sample_bytes

    ref = excitation_function(model)
    k_q = abi.SENSORS.slice("q")
    aborts = sum(abi.flag(n) for n in abi.IDENT_ABORTS)
    q0 = samples[0][k_q].copy()

    def ticks(k0: int, n: int):
        # the encoders on the reference (perfect tracking): the routine's normal work
        out = []
        for k in range(n):
            z = samples[k % len(samples)].copy()
            z[k_q] = np.array(ref((k0 + k) * Ts, q0)[0]).ravel()
            emu.write(I, sample(z))
            out.append(emu.call("gimbal_ident_step", S, P, I, O))
            if out[-1].value & aborts:
                raise RuntimeError(f"bench_ident: the routine aborted (0x{out[-1].value:x})")
        return out
    emu.write(I, sample(samples[0]))
    start = emu.call("gimbal_ident_start", S, P, I)
    n_settle = round(SETTLE_S / Ts)
    settle = ticks(0, n_settle)          # the whole settle: its means are the record's gravity
    k0 = round((SETTLE_S + BLEND_S) / Ts)
    emu.write(S + abi.IDENT_STATE.dtype("float").fields["k"][1], np.float32(k0).tobytes())
    record = ticks(k0, n_ticks)
    fin = emu.call("gimbal_ident_finish", S, P, R)
    per = collections.Counter()
    for r in record:
        per.update(r.per_function)
    return {"gimbal_ident_step settle": _stats(settle),
            "gimbal_ident_step record": dict(_stats(record), per_function_mean={
                k: v / len(record) for k, v in per.most_common(6)}),
            "gimbal_ident_start": {"instructions": start.instructions,
                                   "stack_bytes_max": start.stack_bytes},
            "gimbal_ident_finish": {"instructions": fin.instructions,
                                    "stack_bytes_max": fin.stack_bytes}}


def bench_follow(elf: Path, n_ticks: int = 300) -> dict:
    """Instructions and stack of gimbal_follow_step per tick on the emulated Cortex-M4F (float
    build), on the paper scenario's handle motion: n_ticks in each mode, with the stick, and
    from a recenter's start."""
    params = load_params()
    model = GimbalModel(params)
    sc = get_scenario("paper")
    Ts = params.controller.Ts
    ts = ca.SX.sym("t")
    base = ca.Function("r0_of_t", [ts], [sc.base(ts)[0]])
    emu = M4Emulator(elf)
    P, S, I, O = SCRATCH, SCRATCH + 0x400, SCRATCH + 0x1000, SCRATCH + 0x1400
    emu.call("gimbal_follow_params_default", P)
    u = np.zeros((), abi.FOLLOW_INPUT.dtype("float"))
    t = 3.0
    u["r0"] = np.array(base(t)).ravel()
    u["r3"] = np.array(model.fc(np.zeros(3) if sc.joints is None else sc.joints,
                                u["r0"])).ravel()
    emu.write(I, u.tobytes())
    init = emu.call("gimbal_follow_init", S, I)
    f = abi.flag
    parts = (("lock", "GIMBAL_FOLLOW_MODE_LOCK", (0, 0, 0), 0),
             ("pan", "GIMBAL_FOLLOW_MODE_PAN", (0, 0, 0), 0),
             ("pan_tilt", "GIMBAL_FOLLOW_MODE_PAN_TILT", (0, 0, 0), 0),
             ("fpv", "GIMBAL_FOLLOW_MODE_FPV", (0, 0, 0), 0),
             ("stick", "GIMBAL_FOLLOW_MODE_PAN", (0.5, 0.3, 0), 0),
             ("recenter", "GIMBAL_FOLLOW_MODE_PAN", (0, 0, 0), f("GIMBAL_FOLLOW_RECENTER")))
    res, every, per = {}, [], collections.Counter()
    for name, mode, stick, command in parts:
        out = []
        for k in range(n_ticks):
            t += Ts
            u["r0"] = np.array(base(t)).ravel()
            u["mode"], u["joystick"] = f(mode), stick
            u["command"] = command if k == 0 else 0
            emu.write(I, u.tobytes())
            out.append(emu.call("gimbal_follow_step", S, P, I, O))
            per.update(out[-1].per_function)
        res[f"gimbal_follow_step {name}"] = _stats(out)
        every += out
    res["gimbal_follow_step"] = dict(_stats(every), per_function_mean={
        k: v / len(every) for k, v in per.most_common(6)})
    res["gimbal_follow_init"] = {"instructions": init.instructions,
                                 "stack_bytes_max": init.stack_bytes}
    return res


def _mav_report_dtype():
    """gimbal_mav_report of the float build (firmware_c/mavlink/gimbal_mav.h), C layout."""
    return np.dtype([("q", "<f4", 4), ("rate", "<f4", 3), ("delta_yaw", "<f4"),
                     ("status", "<u4"), ("follow_status", "<u4"), ("mode", "<u4"),
                     ("ready", "u1"), ("calibrating", "u1"), ("pitch_min", "<f4"),
                     ("pitch_max", "<f4")], align=True)


def bench_mavlink(elf: Path, seconds: float = 2.0, hz: int = 50) -> dict:
    """Instructions per tick of the MAVLink gimbal device on the emulated Cortex-M4F, as
    gimbal_app_tick runs it (firmware_c/app/gimbal_app.c): a manager streaming
    GIMBAL_DEVICE_SET_ATTITUDE at ``hz`` (each frame's bytes in the tick it completes), the
    device sending its HEARTBEAT and 10 Hz ATTITUDE_STATUS; per tick gimbal_mav_rx,
    gimbal_mav_operator, gimbal_mav_tx_due and, when a frame is due, gimbal_follow_report and
    gimbal_mav_tx. The stack is the deepest of those calls."""
    # pymavlink is a development dependency ([dev]), like unicorn: imported where used
    from pymavlink.dialects.v20 import common
    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    emu = M4Emulator(elf)
    D, IN, EST, REP, BUF, DATA = (SCRATCH, SCRATCH + 0x400, SCRATCH + 0x800, SCRATCH + 0xC00,
                                  SCRATCH + 0x1000, SCRATCH + 0x1400)
    emu.call("gimbal_mav_init", D, 1)
    est = np.zeros((), abi.MEKF_OUTPUT.dtype("float"))
    est["r0"] = [np.cos(np.pi / 4), 0, np.sin(np.pi / 4), 0]
    est["r3"] = est["r0"]
    emu.write(EST, est.tobytes())
    rep = np.zeros((), _mav_report_dtype())
    rep["q"], rep["ready"] = [1, 0, 0, 0], 1
    emu.write(REP, rep.tobytes())
    emu.write(IN, np.zeros((), abi.FOLLOW_INPUT.dtype("float")).tobytes())
    n_ticks, every = int(round(seconds * 1000)), 1000 // hz
    per_tick, stack, sent = [], 0, 0
    for k in range(n_ticks):
        calls = []
        if k % every == 0:
            a = 0.3 * np.sin(k / 1000)
            frame = common.MAVLink_gimbal_device_set_attitude_message(
                1, 154, 0x0C, [float(np.cos(a)), 0.0, float(np.sin(a)), 0.0],
                float("nan"), float("nan"), float("nan")).pack(mav)
            emu.write(DATA, frame)
            calls.append(emu.call("gimbal_mav_rx", D, DATA, len(frame)))
            calls.append(emu.call("gimbal_mav_operator", D, IN))
        due = emu.call("gimbal_mav_tx_due", D, k)
        calls.append(due)
        if due.value:
            calls.append(emu.call("gimbal_follow_report", EST, REP, REP + 16, REP + 28))
            tx = emu.call("gimbal_mav_tx", D, k, REP, BUF, 280)
            calls.append(tx)
            sent += tx.value
        per_tick.append(sum(c.instructions for c in calls))
        stack = max([stack] + [c.stack_bytes for c in calls])
    ins = np.array(per_tick)
    return {"mavlink per tick": {"instructions": {"mean": float(ins.mean()),
                                                  "max": int(ins.max())},
                                 "stack_bytes_max": stack, "n_ticks": n_ticks,
                                 "set_attitude_hz": hz, "bytes_sent_per_s": sent / seconds}}


def mavlink_ram(gen_dir: Path, fw_dir: Path, build_dir: Path) -> int:
    """sizeof(gimbal_mav) on the Cortex-M4F (the device's state; it lives in gimbal_app)."""
    src = ('#include <stddef.h>\n#include "gimbal_mav.h"\n'
           "const unsigned gg_size = sizeof(gimbal_mav);\n")
    r = subprocess.run(["arm-none-eabi-gcc", "-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16",
                        "-mfloat-abi=hard", "-std=c99", "-I", str(fw_dir / "mavlink"), "-I",
                        str(gen_dir), "-isystem", str(build_dir / "mavlink"), "-S", "-o", "-",
                        "-x", "c", "-"], input=src, capture_output=True, text=True, check=True)
    return int(re.search(r"gg_size:\s*\.word\s+(\d+)", r.stdout)[1])
