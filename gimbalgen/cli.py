"""Command line: generate the C, simulate, benchmark, check accuracy, collect results.

Every argument is checked before any work starts: ranges by the argparse types below, what needs
the parameter file or the file system by each command's check. A bad argument is one line on
stderr naming the flag (``gimbalgen: error: argument --seeds: ...``; a bad parameter file:
``gimbalgen: error: FILE: 'key': ...``), exit status 2, and nothing written: output paths are
probed by creating and removing a temporary entry.
"""
from __future__ import annotations

import argparse
import math
import os
import shlex
import sys
import tempfile
import time
from pathlib import Path

from . import __version__, abi, ident, runlog
from .balance import advice_lines, advise
from .codegen import build_spec, compare_trees, write_tree
from .codegen.render import PRECISIONS, foreign_files
from .controller import runtime_vector
from .model import CAMERA_PARAMETERS, GimbalModel
from .params import ParamError, load_params
from .scenario import SCENARIOS, get_scenario
from .studies import accuracy, bench, identification, paper, report
from .studies.variants import paper_variants

MAX_SEEDS = 1000            # --seeds, --offline-seeds: each seed is a closed loop of ~0.5 s
MAX_DRAWS = 1000            # --draws: each draw is 1,000 random states
MAX_STATES = 100000         # identify --states: each is one regressor evaluation
MAX_BANDWIDTH_HZ = 200.0    # --bandwidth; also at most 0.1 / Ts of the parameter file
REALS = tuple(PRECISIONS)   # generate's precisions, each a folder of --out
DEFAULT_OUT = "generated"   # generate's --out
IDENT_SCENARIO = "identification"     # simulate's scenario of the identification routine
MEKF_ONLY = ("seeds", "offline_seeds", "bandwidth", "rotational_ff")    # simulate's, dest names


def _cmd_simulate(a) -> int:
    if a.scenario == IDENT_SCENARIO:
        return _simulate_identification(a)
    opts = paper.Options(tuple(a.variant or ()), a.controller, not a.no_integration_check,
                         a.estimator, a.seeds or 0, a.offline_seeds or 0, a.bandwidth,
                         a.rotational_ff, not a.no_plots)
    out = Path(a.out)
    summary = paper.simulate(GimbalModel(a.loaded), get_scenario(a.scenario, a.loaded.scenario), opts, out)
    print("\n".join(report.format_summary(summary)))
    print(f"\nwrote {out / 'summary.json'} and {out / 'report.md'}")
    return 0


def _simulate_identification(a) -> int:
    run = identification.simulate_run(a.loaded, seed=a.seed)
    flags = [f.name.removeprefix("GIMBAL_IDENT_") for f in abi.IDENT_FLAGS
             if run.finish & f.mask]
    print(f"{a.loaded.source}: the identification routine (generated float C) on the full "
          f"plant, {run.t[-1] + a.loaded.controller.Ts:.3f} s: {' '.join(flags) or 'no flag'}")
    if a.log:
        path = runlog.write_log(Path(a.log), run.t, run.sensors, run.valid, run.tau)
        print(f"wrote {path} ({len(run.t)} rows)")
    return 0


def _cmd_bench(a) -> int:
    res = bench.run_bench(a.loaded, Path(a.out), tuple(a.only or bench.PARTS))
    print("\n".join(report.format_bench(res)))
    print(f"wrote {a.out}")
    return 0


def _cmd_generate(a) -> int:
    t0 = time.perf_counter()
    spec = build_spec(a.loaded)
    reals = (a.real,) if a.real else REALS
    out = Path(a.out)
    if a.check:
        diff = compare_trees(spec, out, reals)
        if diff:
            sys.stdout.write(diff)
            again = " ".join(["gimbalgen generate",
                              *(["--params", shlex.quote(a.params)] if a.params else []),
                              *(["--out", shlex.quote(a.out)] if a.out != DEFAULT_OUT else []),
                              *(["--real", a.real] if a.real else [])])
            print(f"gimbalgen: {out} is stale: run `{again}`", file=sys.stderr)
            return 1
        print(f"{out} is up to date ({', '.join(reals)}; {time.perf_counter() - t0:.1f} s)")
        return 0
    files = write_tree(spec, out, reals, force=a.force, on_wait=lambda: print(
        f"gimbalgen: waiting for another gimbalgen generate writing {out}", file=sys.stderr))
    for f in files:
        print(f"wrote {f}")
    print(f"generated {len(files)} files in {time.perf_counter() - t0:.1f} s")
    return 0


def _cmd_accuracy(a) -> int:
    res = accuracy.accuracy(a.loaded, a.draws, a.real)
    print("\n".join(accuracy.format_accuracy(res, a.draws, a.real)))
    return 0


def _cmd_identify(a) -> int:
    model = GimbalModel(a.loaded)
    if a.explain:
        print(f"{a.loaded.source}: the camera's inertial parameters pi = "
              f"[{', '.join(CAMERA_PARAMETERS)}] (kg, kg m, kg m^2; about frame 3's origin)")
        for kind in ident.EXCITATIONS:
            print("\n".join(ident.explain(model, kind, a.states, a.seed)))
    if a.log:
        return _identify_log(a)
    if a.balance:
        cam = a.loaded.camera
        print(f"{a.loaded.source}: balancing the camera of [camera] (mass {cam.mass:g} kg, COG "
              f"{', '.join(f'{1e3 * x:.1f}' for x in cam.com)} mm in frame 3) over the working "
              "range of [identification]:")
        print("\n".join(advice_lines(model, advise(model, runtime_vector(a.loaded)))))
    return 0


def _identify_log(a) -> int:
    res, base = identification.fit_log(a.loaded, a.read_log)
    if not isinstance(res, tuple):
        print(f"{a.log}: the log's first sample has no encoder reading: nothing fitted",
              file=sys.stderr)
        return 1
    rt, beta, std, status = res
    flags = [f.name.removeprefix("GIMBAL_IDENT_") for f in abi.IDENT_FLAGS if status & f.mask]
    print(f"{a.log}: {len(a.read_log['t'])} ticks; the fit: {' '.join(flags) or 'no flag'}")
    if not status & abi.flag("GIMBAL_IDENT_WRITTEN"):
        print("refused: nothing written (docs/identification.md: the flags)", file=sys.stderr)
        return 1
    lines = identification.camera_section(a.loaded, rt, beta, std, base, a.log)
    print("\n".join(lines))
    Path(a.out_camera).write_text("\n".join(lines) + "\n")
    print(f"wrote {a.out_camera}")
    if a.balance:
        print("\n".join(advice_lines(GimbalModel(a.loaded), advise(GimbalModel(a.loaded), rt))))
    return 0


def _cmd_results(a) -> int:
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    path = report.write_results(out, a.run, Path(a.bench) if a.bench else None, a.text)
    print(f"wrote {path}")
    return 0


# Argument types: a bad value is argparse's one error line naming the flag.

def _int_in(lo: int, hi: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be in {lo}..{hi}, got {v}")
        return v
    return parse


def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


def _bandwidth(text: str) -> float:
    v = _finite(text)
    if not 0.0 < v <= MAX_BANDWIDTH_HZ:
        raise argparse.ArgumentTypeError(f"must be > 0 and <= {MAX_BANDWIDTH_HZ:g} Hz, got {v:g}")
    return v


def _weight(text: str) -> float:
    # the rule of controller.rotational_feedforward in the parameter file
    v = _finite(text)
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"must be a weight in [0, 1], got {v:g}")
    return v


def _title_dir(text: str) -> tuple[str, str]:
    title, sep, d = text.partition("=")
    if not (sep and title and d):
        raise argparse.ArgumentTypeError(f"expected TITLE=DIR, got {text!r}")
    return title, d


# Output paths: each check says why nothing could be written there (None: it can), without
# leaving anything behind.

def _probe(folder: Path, as_folder: bool) -> str | None:
    """Create and remove a temporary folder (or file) in the existing ``folder``: the only sure
    test (permissions, read-only or special file systems such as /proc)."""
    try:
        if as_folder:
            os.rmdir(tempfile.mkdtemp(prefix=".gimbalgen-probe-", dir=folder))
        else:
            fd, name = tempfile.mkstemp(prefix=".gimbalgen-probe-", dir=folder)
            os.close(fd)
            os.unlink(name)
    except OSError as e:
        return f"cannot write in {folder}: {e.strerror}"
    return None


def _folder_problem(path: Path, target: Path | None = None) -> str | None:
    """A folder to be created (with its parents) if absent, and written into; ``target`` is
    what will be written there, for the message."""
    path = path.absolute()
    target = target or path
    base = path
    while not os.path.lexists(base):
        base = base.parent
    if not base.is_dir():
        return f"{base} is not a folder" + ("" if base == target else f" (a parent of {target})")
    return _probe(base, as_folder=base != path)


def _file_problem(path: Path) -> str | None:
    """A file to be written (its parents created if absent)."""
    if path.is_dir():
        return f"{path} is a folder, expected a file name"
    if os.path.lexists(path):
        try:
            os.close(os.open(path, os.O_WRONLY | os.O_APPEND))     # opened, not changed
        except OSError as e:
            return f"cannot write {path}: {e.strerror}"
        return None
    return _folder_problem(path.absolute().parent, path.absolute())


def _need(ap: argparse.ArgumentParser, flag: str, problem: str | None) -> None:
    if problem:
        ap.error(f"argument {flag}: {problem}")


def _load(a) -> None:
    # representable in the precisions this command emits or runs (generate --real: that one)
    reals = (a.real,) if getattr(a, "cmd", "") == "generate" and a.real else ("float", "double")
    a.loaded = load_params(a.params, reals=reals)   # a ParamError names the file and the key


# Per-command checks after parsing, before any work; the output path is checked last, so that
# nothing is probed when another argument is wrong.

def _check_generate(a, ap) -> None:
    if a.check and a.force:
        ap.error("argument --force: not with --check, which writes nothing")
    _load(a)
    if a.check:
        return
    out = Path(a.out)
    if not a.force:      # before the work; write_tree checks again under its lock
        reals = (a.real,) if a.real else REALS
        foreign = [f for real in reals for f in foreign_files(out / real)]
        if foreign:
            ap.error(f"argument --out: refusing to overwrite what gimbalgen did not write "
                     f"(--force replaces it): {'; '.join(foreign)}")
    _need(ap, "--out", _folder_problem(out))


def _check_simulate(a, ap) -> None:
    if a.scenario == IDENT_SCENARIO:
        for flag, bad in (("--variant", a.variant), ("--estimator", a.estimator != "ideal"),
                          ("--controller", a.controller != "python")):
            if bad:
                ap.error(f"argument {flag}: not with --scenario {IDENT_SCENARIO} (the "
                         "identification routine drives the joints)")
    else:
        for flag, v in (("--log", a.log), ("--seed", a.seed)):
            if v is not None:
                ap.error(f"argument {flag}: only with --scenario {IDENT_SCENARIO}")
    if a.log is not None:
        if Path(a.log).suffix not in (".csv", ".npz"):
            ap.error(f"argument --log: a log is .csv or .npz, got {a.log!r}")
        _need(ap, "--log", _file_problem(Path(a.log)))
    if a.estimator != "mekf":
        for dest in MEKF_ONLY:
            if getattr(a, dest) is not None:
                ap.error(f"argument --{dest.replace('_', '-')}: only with --estimator mekf")
    _load(a)
    if a.estimator == "mekf" and a.loaded.estimator is None:
        ap.error("argument --estimator: mekf needs [sensors] and [estimator] in the parameter "
                 f"file, which {a.params or 'the packaged file'} has not")
    specs = paper_variants(a.loaded)
    mekf = [paper.mekf_variant(a.bandwidth, a.rotational_ff)] if a.estimator == "mekf" else []
    known = [*specs, *mekf]
    for v in a.variant or ():
        if v not in known:
            also = "" if mekf else f"; {paper.MEKF_VARIANT} with --estimator mekf"
            ap.error(f"argument --variant: unknown variant {v!r} (known: {', '.join(known)}"
                     f"{also})")
    if a.controller != "python" and a.variant and not any(
            specs[v].is_proposed for v in a.variant if v in specs):
        laws = ", ".join(v for v in specs if specs[v].is_proposed)
        ap.error("argument --controller: the generated C runs the proposed law, and --variant "
                 f"names none of its variants ({laws})")
    top = 0.1 / a.loaded.controller.Ts
    if a.bandwidth is not None and a.bandwidth > top:
        ap.error(f"argument --bandwidth: must be <= 0.1 / Ts = {top:g} Hz of the parameter "
                 f"file, got {a.bandwidth:g}")
    _need(ap, "--out", _folder_problem(Path(a.out)))


def _check_bench(a, ap) -> None:
    _load(a)
    if {"host", "m4"} & set(a.only or bench.PARTS):
        try:
            bench.firmware_dir()
        except ValueError as e:
            ap.error(f"argument --only: {e}")
    _need(ap, "--out", _file_problem(Path(a.out)))


def _check_identify(a, ap) -> None:
    if not (a.explain or a.balance or a.log):
        ap.error("argument --explain/--balance/--log: identify needs one of them")
    if a.out is not None and not a.log:
        ap.error("argument --out: only with --log")
    _load(a)
    if a.log:
        a.out_camera = a.out or str(Path(a.log).with_name(Path(a.log).stem + "_camera.toml"))
        _need(ap, "--out", _file_problem(Path(a.out_camera)))
        try:
            a.read_log = runlog.read_log(a.log, a.loaded.controller.Ts)
        except runlog.LogError as e:
            ap.error(f"argument --log: {e}")


def _check_accuracy(a, ap) -> None:
    _load(a)


def _check_results(a, ap) -> None:
    for title, d in a.run:
        if not (Path(d) / "summary.json").is_file():
            ap.error(f"argument --run: no {Path(d) / 'summary.json'} (run {title!r})")
    if a.bench and not Path(a.bench).is_file():
        ap.error(f"argument --bench: no file {a.bench}")
    for title, f in a.text:
        if not Path(f).is_file():
            ap.error(f"argument --text: no file {f} ({title!r})")
    _need(ap, "--out", _file_problem(Path(a.out)))


class _Parser(argparse.ArgumentParser):
    """Errors as one line, ``gimbalgen: error: argument --flag: problem``, exit status 2, as for
    a bad parameter file (the usage is one --help away)."""

    def error(self, message):
        self.exit(2, f"gimbalgen: error: {message}\n")


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="gimbalgen", description=__doc__)
    ap.add_argument("--version", action="version", version=f"gimbalgen {__version__}")
    sub = ap.add_subparsers(dest="cmd", required=True)
    par = dict(help="parameter TOML (default: the packaged prototype)")
    seeds = _int_in(0, MAX_SEEDS)
    g = sub.add_parser("generate", help="emit the C controller and estimator into generated/")
    g.add_argument("--params", **par)
    g.add_argument("--real", choices=("float", "double"), help="only this precision")
    g.add_argument("--out", default=DEFAULT_OUT,
                   help="each OUT/<real> folder is replaced whole and atomically; a concurrent "
                        "generate into the same OUT waits for this one")
    g.add_argument("--check", action="store_true",
                   help="render in memory, write nothing; fail with a diff if --out differs")
    g.add_argument("--force", action="store_true",
                   help="replace OUT/<real> even if it holds files gimbalgen did not write "
                        "(they are deleted)")
    g.set_defaults(func=_cmd_generate, check_args=_check_generate, parser=g)
    s = sub.add_parser("simulate", help="closed-loop simulation of a scenario, with report")
    s.add_argument("--params", **par)
    s.add_argument("--scenario", default="paper", choices=tuple(SCENARIOS) + (IDENT_SCENARIO,),
                   help=f"{IDENT_SCENARIO}: the handle still, the camera identification "
                        "routine (generated float C) drives the joints")
    s.add_argument("--log", metavar="FILE", help=f"with --scenario {IDENT_SCENARIO}: write the "
                   "run's log (.csv or .npz; columns: docs/identification.md)")
    s.add_argument("--seed", type=_int_in(0, 2 ** 32 - 1), default=None,
                   help="sensor seed of a single run (default: the file's)")
    s.add_argument("--out", default="out")
    s.add_argument("--variant", action="append",
                   help="only this variant (repeatable; the names of the report's table; "
                        f"{paper.MEKF_VARIANT}, the everything-real run, comes with --estimator "
                        "mekf whichever are named)")
    s.add_argument("--controller", default="python", choices=paper.CONTROLLERS,
                   help="reference graph, or the generated C in the loop (SIL)")
    s.add_argument("--estimator", default="ideal", choices=("ideal", "mekf"),
                   help="mekf: also the closed loop with simulated sensors and the MEKF")
    s.add_argument("--seeds", type=seeds, metavar="N",
                   help=f"with --estimator mekf: also over sensor seeds 1..N (Monte Carlo), "
                        f"N <= {MAX_SEEDS}")
    s.add_argument("--bandwidth", type=_bandwidth, metavar="HZ",
                   help="with --estimator mekf: feedback gains for this bandwidth (zeta 0.8) "
                        "set at run time, variant proposed_mekf_<HZ>hz; 0 < HZ <= "
                        f"min({MAX_BANDWIDTH_HZ:g}, 0.1 / Ts)")
    s.add_argument("--offline-seeds", type=seeds, metavar="N",
                   help="with --estimator mekf: both IMUs against IMU0 only on sensor seeds 1..N "
                        f"of the same motion (offline, paired), N <= {MAX_SEEDS}")
    s.add_argument("--rotational-ff", type=_weight, metavar="W",
                   help="with --estimator mekf: weight in [0, 1] of the handle-rotation "
                        "feedforward set at run time (0: eq. 21 as published), variant "
                        "proposed_mekf_rotff<W>")
    s.add_argument("--no-plots", action="store_true")
    s.add_argument("--no-integration-check", action="store_true")
    s.set_defaults(func=_cmd_simulate, check_args=_check_simulate, parser=s)
    b = sub.add_parser("bench", help="cost figures: simulation, generation, host, Cortex-M4F")
    b.add_argument("--params", **par)
    b.add_argument("--out", default="out/bench.json", help="the JSON file written")
    b.add_argument("--only", action="append", choices=bench.PARTS)
    b.set_defaults(func=_cmd_bench, check_args=_check_bench, parser=b)
    c = sub.add_parser("accuracy", help="generated controller vs reference over random draws")
    c.add_argument("--params", **par)
    c.add_argument("--draws", type=_int_in(1, MAX_DRAWS), default=8, metavar="N",
                   help=f"1 <= N <= {MAX_DRAWS}")
    c.add_argument("--real", choices=("float", "double"), default="float")
    c.set_defaults(func=_cmd_accuracy, check_args=_check_accuracy, parser=c)
    i = sub.add_parser("identify", help="which of the camera's inertial parameters the joint "
                                        "torques determine; how to balance it")
    i.add_argument("--params", **par)
    i.add_argument("--explain", action="store_true",
                   help="print the base parameters (the identifiable combinations) of the "
                        "camera, the handle still and moving")
    i.add_argument("--balance", action="store_true",
                   help="print how far to move each slide of [balance] to balance the camera of "
                        "[camera], and the gravity torques before and after")
    i.add_argument("--log", metavar="FILE", help="fit the camera to a log of the routine (.csv "
                   "or .npz, from simulate --log or a gimbal's telemetry); print and write "
                   "the [camera] found")
    i.add_argument("--out", metavar="FILE", help="with --log: where the [camera] goes (default "
                   "FILE_camera.toml beside the log)")
    i.add_argument("--states", type=_int_in(10, MAX_STATES), default=200, metavar="N",
                   help=f"random states of the excitation, 10 <= N <= {MAX_STATES}")
    i.add_argument("--seed", type=_int_in(0, 2 ** 32 - 1), default=1)
    i.set_defaults(func=_cmd_identify, check_args=_check_identify, parser=i)
    r = sub.add_parser("results", help="write docs/results.md from simulate and bench outputs")
    r.add_argument("--run", action="append", default=[], metavar="TITLE=DIR", type=_title_dir,
                   help="a section from DIR/summary.json (repeatable, in order)")
    r.add_argument("--bench", metavar="FILE", help="bench.json")
    r.add_argument("--text", action="append", default=[], metavar="TITLE=FILE", type=_title_dir,
                   help="a section holding a markdown report of another command (repeatable)")
    r.add_argument("--out", default="docs/results.md")
    r.set_defaults(func=_cmd_results, check_args=_check_results, parser=r)
    return ap


def main(argv=None) -> int:
    try:
        a = _parser().parse_args(argv)
        a.check_args(a, a.parser)             # before any work
    except SystemExit as e:                   # --help, --version, or a bad argument (printed)
        return 0 if e.code is None else e.code
    except ParamError as e:                   # names the file and the key
        print(f"gimbalgen: error: {e}", file=sys.stderr)
        return 2
    try:
        return a.func(a)
    except (ParamError, ValueError) as e:     # ParamError is a ValueError naming the key
        print(f"gimbalgen: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:                      # the file system failed during the work
        print(f"gimbalgen: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
