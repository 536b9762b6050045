"""Build and run the sanitizer fuzz harness (tests/fuzz/fuzz_gimbal.c) on the generated C.

The harness is one C file compiled together with generated/<real>/gimbal.c. What it knows of the
ABI (every gimbal_params field with its rule and flag, the sensors with their full scales and
flags, every status flag, the unit and encoder tolerances) comes from gimbalgen/abi.py through a
small header written here (fuzz_abi.h), so the oracle follows the ABI's single description.

    python tests/fuzz/run.py                    # the make test counts, gcc (and clang if found)
    python tests/fuzz/run.py --seed 20170612,1,2,3,4,5,6,7 --calls 1000000 --ticks 200000 \
        --valgrind --mutants                    # make fuzz

It prints a line per build (times, counts) with the flags seen and the harness's notes; exit
status 1 when a build failed a check, printed a sanitizer or valgrind report, or left a flag or
an input case unexercised, or when a mutant went uncaught (tests/fuzz/README.md).
"""
from __future__ import annotations

import argparse
import collections
import concurrent.futures
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:           # run as a script from the checkout
    sys.path.insert(0, str(ROOT))

from gimbalgen import abi, load_params  # noqa: E402
from gimbalgen.ident_tick import total_time  # noqa: E402
from gimbalgen.mekf import DETECT_WINDOWS, RESUME_TICKS, WINDOW  # noqa: E402
from gimbalgen.tick import DEG_FADE_TICKS, DEG_HOLD_TICKS  # noqa: E402

HARNESS = Path(__file__).resolve().parent / "fuzz_gimbal.c"
GENERATED = ROOT / "generated"
REALS = ("float", "double")
SANITIZE = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all"]
# -Wpedantic on top of the issue's -Wall -Wextra -Werror: the generated C is pedantic-clean.
WARN = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror"]
# The test builds use line tables only (-g1 / -gline-tables-only): the sanitizer reports keep
# their file:line, and the 13,000-line gimbal.c compiles 2-3x faster than with -g.
DEBUG = {"full": ["-g"], "lines": ["-g1"]}
ASAN_OPTIONS = ("detect_leaks=1:detect_stack_use_after_return=1:check_initialization_order=1:"
                "strict_init_order=1:abort_on_error=0:exitcode=86")
UBSAN_OPTIONS = "print_stacktrace=1:halt_on_error=1:exitcode=87"
SANITIZER_MARKERS = ("AddressSanitizer", "LeakSanitizer", "UndefinedBehaviorSanitizer",
                     "runtime error:", "SUMMARY:")
# The flag groups of the entry points the harness calls (GIMBAL_VALID_* are inputs; the
# set-point generator, gimbal_follow_*, is not fuzzed by it: tests/test_follow.py covers it).
FUZZED_GROUPS = ("status", "params", "mekf", "ident")
# Flags the harness must have seen at least once in a run of the make test size (every
# GIMBAL_STATUS_*, GIMBAL_MEKF_*, GIMBAL_PARAMS_* and GIMBAL_IDENT_* flag).
REQUIRED_FLAGS = tuple(f.name for g in abi.FLAG_GROUPS if g.key in FUZZED_GROUPS
                       for f in g.flags)
TEST_CALLS, TEST_TICKS = 100_000, 10_000

# Broken copies of gimbal.c that the harness must catch (name: pattern, replacement, the check
# expected to fail): the oracle's own test. Patterns match both precisions' code.
MUTANTS = {
    "unit_tolerance_doubled": (r"n2 < 1\.0201", "n2 < 1.0401", "nonunit_status"),
    "saturated_never_set": (r"status \|= GIMBAL_STATUS_SATURATED;", "status |= 0u;",
                            "saturated_iff_sum_exceeds"),
    "saturation_inclusive": (r"\) < range\[i\]\)\) ok = 0;", ") <= range[i])) ok = 0;",
                             "reject_bits"),
    "coasting_needs_both": (r"\|\| (flags\[\d\] == 0\.0f?)\)", r"&& \1)", "coasting"),
    "reinit_not_flagged": (r"status \|= GIMBAL_MEKF_REINIT;", "status |= 0u;",
                           "reinit_after_injected_fault"),
    "no_torque_keeps_ff": (r"out->tau\[i\] = out->tau_ff\[i\] = ", "out->tau[i] = ",
                           "input_nonfinite_zero_torque"),
    "domega0_not_checked": (r" && all_finite\(in->domega0, 3\);", ";", "input_nonfinite_status"),
    "rot_ff_up_to_2": (r"fail \|= !\(real_bits\(p->rot_ff \+ 0\.0f?\) <= 0x3F[8F]0+u(ll)?\);",
                       "fail |= !(p->rot_ff <= 2);", "params_check_rules"),
}
TEST_MUTANTS = ("saturated_never_set", "coasting_needs_both", "domega0_not_checked")
MUTANT_CALLS, MUTANT_TICKS = 20_000, 10_000   # ticks: the power-ups take a share


def abi_header() -> str:
    """fuzz_abi.h: the tables the harness's oracle reads, from gimbalgen/abi.py."""
    params = load_params()
    Ts = params.controller.Ts
    ident_ticks = round(total_time(params.identification.record_time) / Ts)
    checks = {c: f"FZ_CHECK_{(c or 'finite').upper()}" for c in abi.CHECKS}
    out = ["/* Written by tests/fuzz/run.py from gimbalgen/abi.py: do not edit. */",
           "#ifndef FUZZ_ABI_H", "#define FUZZ_ABI_H", "#include <stddef.h>", '#include "gimbal.h"',
           "", f"#if GIMBALGEN_ABI_VERSION != {abi.ABI_VERSION}",
           '#error "fuzz_abi.h and gimbal.h come from different ABIs"', "#endif", "",
           "enum { " + ", ".join(f"{v} = {i}" for i, v in enumerate(checks.values())) + " };",
           "enum { FZ_GROUP_CONTROLLER = 0, FZ_GROUP_ESTIMATOR = 1 };", "",
           f"#define FZ_UNIT_TOL {abi.UNIT_TOL!r}",
           f"#define FZ_Q_RANGE {abi.Q_RANGE!r}",
           f"#define FZ_SATURATION {abi.SATURATION!r}",
           "/* the degraded torque: the held feedforward for FZ_DEG_HOLD ticks, then faded to 0",
           " * over FZ_DEG_FADE (gimbalgen/tick.py) */",
           f"#define FZ_DEG_HOLD {DEG_HOLD_TICKS}",
           f"#define FZ_DEG_FADE {DEG_FADE_TICKS}",
           f"#define FZ_RESUME_TICKS {RESUME_TICKS} /* deg_run's cap (gimbalgen/mekf.py) */",
           f"#define FZ_ROTATION_TOL {abi.ROTATION_TOL!r}",
           f"#define FZ_BANDWIDTH_MAX {0.1 / Ts!r} /* 0.1 / Ts, Ts = {Ts!r} s */",
           "/* gimbal_state: the reals that the REINIT check covers, a slice per tick: each",
           " * within FZ_WINDOW ticks (mekf.DETECT_WINDOWS windows) */",
           f"#define FZ_STATE_CHECKED {abi.STATE_CHECKED}",
           f"#define FZ_STATE_BOUND {abi.STATE_BOUND!r} /* its bound on the magnitudes */",
           f"#define FZ_WINDOW {DETECT_WINDOWS * WINDOW}",
           f"#define FZ_IDENT_TICKS {ident_ticks} /* the identification's ticks to DONE */",
           "/* the estimator's own diagnoses (abi.DIAG_FLAGS) */",
           "#define FZ_DIAG_MASK (" + " | ".join(f.name for f in abi.DIAG_FLAGS) + ")", "",
           "/* each rule's [lo, hi] in this precision (abi.check_bounds) */",
           "#ifdef GIMBALGEN_REAL_IS_FLOAT",
           "#define FZ_BOUNDS(lf, hf, ld, hd) lf, hf",
           "#else",
           "#define FZ_BOUNDS(lf, hf, ld, hd) ld, hd",
           "#endif",
           "typedef struct { const char *name; size_t offset; int length; int check; "
           "uint32_t flag; int group; double lo, hi; } fz_param;",
           "static const fz_param FZ_PARAMS[] = {"]
    for f in abi.PARAMS.real_fields():
        b = [*abi.check_bounds(f.check, "float", Ts), *abi.check_bounds(f.check, "double", Ts)]
        out.append(f'  {{"{f.name}", offsetof(gimbal_params, {f.name}), {f.length}, '
                   f'{checks[f.check]}, GIMBAL_PARAMS_{f.check_flag}, '
                   f'FZ_GROUP_{f.group.upper()}, FZ_BOUNDS({", ".join(repr(x) for x in b)})}},')
    out += ["};", "#define FZ_N_PARAMS (sizeof FZ_PARAMS / sizeof FZ_PARAMS[0])", "",
            "typedef struct { const char *name; size_t offset; int length; } fz_field;"]
    for s in (abi.CTRL_INPUT, abi.SENSORS, abi.SETPOINT, abi.MEKF_OUTPUT, abi.STATE,
              abi.IDENT_STATE):
        tag = s.name.removeprefix("gimbal_").upper()
        out.append(f"static const fz_field FZ_FIELDS_{tag}[] = {{")
        out += [f'  {{"{f.name}", offsetof({s.name}, {f.name}), {f.length}}},'
                for f in s.real_fields()]
        out += ["};", f"#define FZ_N_FIELDS_{tag} {len(s.real_fields())}",
                f"#define FZ_N_REALS_{tag} {s.n_reals()}"]
    out += ["", "/* sensor i: valid bit, reject flag, full scale (params offset; -1: FZ_Q_RANGE) */",
            "typedef struct { const char *name; size_t offset; uint32_t valid; uint32_t reject; "
            "long range; } fz_sensor;", "static const fz_sensor FZ_SENSORS[] = {"]
    for n in abi.ALL_SENSORS:
        rng = abi.SENSOR_RANGE[n]
        out.append(f'  {{"{n}", offsetof(gimbal_sensors, {n}), GIMBAL_VALID_{n.upper()}, '
                   f'GIMBAL_MEKF_REJECT_{n.upper()}, '
                   + (f"(long)offsetof(gimbal_params, {rng})" if rng else "-1") + "},")
    out += ["};", f"#define FZ_N_SENSORS {len(abi.ALL_SENSORS)}", "",
            "/* params: 0 a status flag, 1 gimbal_params_check's, 2 the identification's */",
            "typedef struct { const char *name; uint32_t mask; int params; } fz_flag;",
            "static const fz_flag FZ_FLAGS[] = {"]
    for g in abi.FLAG_GROUPS:
        if g.key in FUZZED_GROUPS:
            kind = {"params": 1, "ident": 2}.get(g.key, 0)
            out += [f'  {{"{f.name}", {f.name}, {kind}}},' for f in g.flags]
    out += ["};", "#define FZ_N_FLAGS (sizeof FZ_FLAGS / sizeof FZ_FLAGS[0])", "",
            "#endif", ""]
    return "\n".join(out)


def cc_flags(sanitize: bool, debug: str = "lines", opt: str = "-O1") -> list[str]:
    return [*WARN, opt, *DEBUG[debug], *(SANITIZE if sanitize else [])]


def mutant_source(real: str, name: str) -> str:
    """gimbal.c of one precision with mutant ``name`` applied (exactly one match required)."""
    pattern, repl, _ = MUTANTS[name]
    text, n = re.subn(pattern, repl, (GENERATED / real / "gimbal.c").read_text())
    if n != 1:
        raise ValueError(f"mutant {name}: {n} matches in generated/{real}/gimbal.c")
    return text


def _version(cc: str) -> str:
    return subprocess.run([cc, "--version"], capture_output=True, text=True).stdout


def build(cc: str, real: str, sanitize: bool = True, debug: str = "lines",
          cache: Path | None = None, mutant: str | None = None) -> Path:
    """The harness binary for one compiler and precision (with gimbal.c broken by ``mutant``),
    cached under the temporary folder by the hash of everything that goes into it (sources,
    flags, compiler version)."""
    header = abi_header()
    gen = GENERATED / real
    source = mutant_source(real, mutant) if mutant else (gen / "gimbal.c").read_text()
    flags = cc_flags(sanitize, debug) if not mutant else [*WARN, "-O0"]
    key = hashlib.sha256()
    for part in (header, HARNESS.read_text(), source, (gen / "gimbal.h").read_text(),
                 " ".join(flags), _version(cc)):
        key.update(part.encode())
    cache = cache or Path(tempfile.gettempdir()) / f"gimbalgen-fuzz-{os.getuid()}"
    kind = f"mutant-{mutant}" if mutant else ("asan" if sanitize else "plain")
    d = cache / f"{Path(cc).name}-{real}-{kind}-{key.hexdigest()[:16]}"
    exe = d / "fuzz_gimbal"
    if exe.exists():
        return exe
    d.mkdir(parents=True, exist_ok=True)
    (d / "fuzz_abi.h").write_text(header)
    src = gen / "gimbal.c"
    if mutant:
        src = d / "gimbal.c"
        src.write_text(source)
    tmp = d / f"fuzz_gimbal.{os.getpid()}.{threading.get_ident()}.tmp"
    cmd = [cc, *flags, "-I", str(gen), "-I", str(d), str(HARNESS), str(src), "-lm", "-o",
           str(tmp)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}\n{r.stdout}{r.stderr}")
    os.replace(tmp, exe)                # atomic: a concurrent build of the same key is harmless
    return exe


def run(exe: Path, seed: int, calls: int, ticks: int, valgrind: bool = False,
        timeout: float = 3600) -> dict:
    """Run the harness; the JSON summary it prints plus returncode, stderr, the sanitizer or
    valgrind lines found, and the wall time."""
    env = dict(os.environ, ASAN_OPTIONS=ASAN_OPTIONS, UBSAN_OPTIONS=UBSAN_OPTIONS)
    cmd = [str(exe), str(seed), str(calls), str(ticks)]
    if valgrind:
        # --no-fill: the outputs and states start uninitialised, so memcheck sees any read of
        # what the code did not write (the pattern fills would hide it)
        cmd = ["valgrind", "--error-exitcode=1", "--leak-check=full", "--errors-for-leak-kinds=all",
               "--track-origins=yes", "-q", *cmd, "--no-fill"]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
    wall = time.perf_counter() - t0
    summary = {}
    for line in r.stdout.splitlines():
        if line.startswith("{"):
            summary = json.loads(line)
    markers = [ln for ln in r.stderr.splitlines()
               if any(m in ln for m in SANITIZER_MARKERS) or (valgrind and ln.startswith("=="))]
    return dict(summary=summary, returncode=r.returncode, stdout=r.stdout, stderr=r.stderr,
                reports=markers, wall=wall, cmd=" ".join(cmd))


def problems(result: dict, calls: int, ticks: int, require_flags: bool = True) -> list[str]:
    """What is wrong with a run (empty: it passed)."""
    s = result["summary"]
    out = []
    if result["returncode"] != 0:
        out.append(f"exit status {result['returncode']}")
    if result["reports"]:
        out.append("sanitizer/valgrind output:\n" + "\n".join(result["reports"][:40]))
    if not s:
        return out + ["no summary line\n" + result["stdout"][-3000:] + result["stderr"][-3000:]]
    if s.get("failures"):
        out.append(f"{s['failures']} oracle failures:\n" + result["stdout"][-6000:])
    if s.get("ctrl_calls") != calls or s.get("ticks") != ticks:
        out.append(f"ran {s.get('ctrl_calls')} calls / {s.get('ticks')} ticks, "
                   f"asked {calls} / {ticks}")
    if require_flags:
        missing = [f for f in REQUIRED_FLAGS if not s.get("flags", {}).get(f)]
        if missing:
            out.append(f"flags never exercised: {missing}")
        missing = [c for c, n in s.get("cases", {}).items() if n == 0]
        if missing:
            out.append(f"input cases never generated: {missing}")
    return out


def mutant_problems(name: str, real: str, cc: str = "gcc", seed: int = 1) -> list[str]:
    """What is wrong when the harness runs on mutant ``name``: empty when it failed as it must
    (exit status 1, the expected check among those that failed, no crash)."""
    res = run(build(cc, real, mutant=name), seed, MUTANT_CALLS, MUTANT_TICKS)
    want = MUTANTS[name][2]
    failed = res["summary"].get("check_failures", {})
    if res["returncode"] == 1 and failed.get(want):
        return []
    return [f"mutant {name} ({real}): exit {res['returncode']}, failed checks {failed}, "
            f"expected {want}"]


def compilers(names=("gcc", "clang")) -> list[str]:
    return [c for c in names if shutil.which(c)]


def _seeds(text: str) -> list[int]:
    try:
        out = [int(s, 0) for s in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a comma-separated list of integers: {text!r}")
    if not out or any(s < 0 for s in out):
        raise argparse.ArgumentTypeError(f"seeds must be >= 0: {text!r}")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=_seeds, default=[20170612],
                    help="comma-separated: the sanitizer builds run each; valgrind and the "
                         "mutants the first")
    ap.add_argument("--calls", type=int, default=TEST_CALLS, help="gimbal_ctrl_step calls")
    ap.add_argument("--ticks", type=int, default=TEST_TICKS, help="estimator / gimbal_step ticks")
    ap.add_argument("--compilers", default="gcc,clang",
                    help="comma-separated; the ones not installed are skipped (gcc is required)")
    ap.add_argument("--reals", default="float,double")
    ap.add_argument("--valgrind", action="store_true",
                    help="also run an unsanitized -O1 -g build under valgrind memcheck")
    ap.add_argument("--valgrind-calls", type=int, default=100_000)
    ap.add_argument("--valgrind-ticks", type=int, default=20_000)
    ap.add_argument("--mutants", action="store_true",
                    help="also check that the harness catches each broken copy of gimbal.c")
    ap.add_argument("--debug", choices=sorted(DEBUG), default="full",
                    help="debug info of the sanitizer builds (full: -g, lines: -g1)")
    ap.add_argument("-j", "--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--report", type=Path, help="also write the summary lines here (markdown)")
    a = ap.parse_args(argv)
    ccs = compilers(a.compilers.split(","))
    if "gcc" not in ccs:
        print("gcc not found", file=sys.stderr)
        return 2
    reals = a.reals.split(",")
    jobs = [(cc, real, "asan", seed) for seed in a.seed for cc in ccs for real in reals]
    if a.valgrind:
        if not shutil.which("valgrind"):
            print("valgrind not found", file=sys.stderr)
            return 2
        jobs += [("gcc", real, "valgrind", a.seed[0]) for real in reals]
    if a.mutants:
        jobs += [("gcc", real, f"mutant:{m}", a.seed[0]) for real in reals for m in MUTANTS]

    locks = collections.defaultdict(threading.Lock)    # one build per binary, the seeds wait

    def one(job):
        cc, real, kind, seed = job
        t0 = time.perf_counter()
        if kind.startswith("mutant:"):
            probs = mutant_problems(kind.split(":", 1)[1], real, cc, seed)
            return job, time.perf_counter() - t0, None, probs
        san = kind == "asan"
        with locks[cc, real, kind]:
            exe = build(cc, real, sanitize=san, debug=a.debug if san else "full")
        t_build = time.perf_counter() - t0
        calls, ticks = (a.calls, a.ticks) if san else (a.valgrind_calls, a.valgrind_ticks)
        res = run(exe, seed, calls, ticks, valgrind=not san)
        return job, t_build, res, problems(
            res, calls, ticks, require_flags=calls >= TEST_CALLS and ticks >= TEST_TICKS)

    bad, lines = 0, []
    t0 = time.perf_counter()

    def say(text):
        print(text)
        lines.append(text)
    with concurrent.futures.ThreadPoolExecutor(max(1, a.jobs)) as pool:
        for (cc, real, kind, seed), t_build, res, probs in pool.map(one, jobs):
            if len(a.seed) > 1:
                cc = f"seed {seed}: {cc}"
            if res is None:
                say(f"{cc} {real} {kind}: caught ({t_build:.1f} s)" if not probs
                    else f"{cc} {real} {kind}: NOT CAUGHT: {probs[0]}")
            else:
                s = res["summary"]
                what = f"{cc} {real} {'asan+ubsan' if kind == 'asan' else 'valgrind memcheck'}"
                say(f"{what}: build {t_build:.1f} s, run {res['wall']:.1f} s, "
                    f"{s.get('ctrl_calls')} ctrl calls, {s.get('ticks')} ticks, "
                    f"{s.get('checks_total')} checks, {s.get('failures')} failures, "
                    f"an injected fault re-initialised within {s.get('reinit_latency_max')} "
                    f"ticks: " + ("ok" if not probs else "FAILED"))
                print("  flags: " + json.dumps(s.get("flags")))
                print("  notes: " + json.dumps(s.get("notes")))
                for p in probs:
                    print(f"  {what}: {p}")
            bad += bool(probs)
    say(f"{len(jobs)} jobs, {time.perf_counter() - t0:.1f} s: "
        + ("all passed" if not bad else f"{bad} FAILED"))
    if a.report:
        a.report.parent.mkdir(parents=True, exist_ok=True)
        a.report.write_text("```\n" + "\n".join(lines) + "\n```\n")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
