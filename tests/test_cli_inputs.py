"""The CLI checks its arguments before any work: a bad one is exit status 2, one line on stderr
naming the flag, no traceback, and nothing written.

The cases run in-process with the work itself replaced by a function that fails the test, so a
check that comes too late shows as that failure; a few run as real commands too."""
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gimbalgen import cli
from gimbalgen.params import default_params_path
from gimbalgen.studies import accuracy, bench, paper, report

MEKF = ["simulate", "--estimator", "mekf", "--out", "{tmp}/o"]
CASES = [  # (flag named in the error, argv; {tmp} is the test's folder)
    # (a bad parameter file is named with its key, as params.ParamError does: "FILE: 'key': ")
    ("--bandwidth", MEKF + ["--bandwidth", "-5"]),
    ("--bandwidth", MEKF + ["--bandwidth", "0"]),
    ("--bandwidth", MEKF + ["--bandwidth", "nan"]),
    ("--bandwidth", MEKF + ["--bandwidth", "inf"]),
    ("--bandwidth", MEKF + ["--bandwidth", "500"]),             # above the 200 Hz bound
    ("--bandwidth", MEKF + ["--bandwidth", "150"]),             # above 0.1 / Ts = 100 Hz
    ("--bandwidth", MEKF + ["--bandwidth", "fast"]),
    ("--rotational-ff", MEKF + ["--rotational-ff", "nan"]),
    ("--rotational-ff", MEKF + ["--rotational-ff", "1.5"]),
    ("--rotational-ff", MEKF + ["--rotational-ff", "-0.1"]),
    ("--seeds", MEKF + ["--seeds", "-1"]),
    ("--seeds", MEKF + ["--seeds", "1001"]),
    ("--seeds", MEKF + ["--seeds", "2.5"]),
    ("--offline-seeds", MEKF + ["--offline-seeds", "-1"]),
    ("--seeds", ["simulate", "--out", "{tmp}/o", "--seeds", "2"]),      # only with mekf
    ("--offline-seeds", ["simulate", "--out", "{tmp}/o", "--offline-seeds", "2"]),
    ("--bandwidth", ["simulate", "--out", "{tmp}/o", "--bandwidth", "10"]),
    ("--rotational-ff", ["simulate", "--out", "{tmp}/o", "--rotational-ff", "0"]),
    ("--variant", ["simulate", "--out", "{tmp}/o", "--variant", "proposed", "--variant", "nope"]),
    ("--variant", ["simulate", "--out", "{tmp}/o", "--variant", "proposed_mekf"]),  # mekf's row
    ("--estimator", MEKF + ["--params", "{tmp}/controller_only.toml"]),
    ("--variant", MEKF + ["--bandwidth", "10", "--variant", "proposed_mekf"]),   # ..._10hz
    ("--controller", MEKF + ["--variant", "proposed_mekf", "--controller", "c-float"]),
    ("--controller", ["simulate", "--out", "{tmp}/o", "--controller", "c-half"]),
    ("--params", ["simulate", "--out", "{tmp}/o", "--params", "{tmp}/missing.toml"]),
    ("--params", ["simulate", "--out", "{tmp}/o", "--params", "{tmp}/bad.toml"]),
    ("--out", ["simulate", "--out", "{tmp}/afile/o"]),          # under a file
    ("--out", ["simulate", "--out", "{tmp}/afile"]),            # a file
    ("--out", ["simulate", "--out", "/proc/self"]),             # a folder that takes no files
    ("--out", ["simulate", "--out", "/proc/self/o/p"]),         # nor folders
    ("--out", ["bench", "--out", "{tmp}/adir"]),                # a folder, not a file name
    ("--out", ["bench", "--out", "{tmp}/afile/bench.json"]),
    ("--out", ["bench", "--out", "/proc/self/bench.json"]),
    ("--only", ["bench", "--out", "{tmp}/b.json", "--only", "gpu"]),
    ("--params", ["bench", "--out", "{tmp}/b.json", "--params", "{tmp}/missing.toml"]),
    ("--draws", ["accuracy", "--draws", "0"]),
    ("--draws", ["accuracy", "--draws", "-1"]),
    ("--draws", ["accuracy", "--draws", "many"]),
    ("--draws", ["accuracy", "--draws", "1001"]),
    ("--real", ["accuracy", "--real", "half"]),
    ("--out", ["generate", "--out", "{tmp}/afile"]),
    ("--out", ["generate", "--out", "{tmp}/afile/gen"]),
    ("--out", ["generate", "--out", "/proc/self/gen"]),
    ("--force", ["generate", "--out", "{tmp}/g", "--check", "--force"]),
    ("--params", ["generate", "--out", "{tmp}/g", "--params", "{tmp}/bad.toml"]),
    ("--run", ["results", "--out", "{tmp}/r.md", "--run", "no-equals-sign"]),
    ("--run", ["results", "--out", "{tmp}/r.md", "--run", "T={tmp}/adir"]),   # no summary.json
    ("--bench", ["results", "--out", "{tmp}/r.md", "--bench", "{tmp}/missing.json"]),
    ("--out", ["results", "--out", "{tmp}/adir"]),
    ("--explain/--balance/--log", ["identify"]),
    ("--log", ["identify", "--log", "{tmp}/missing.csv"]),
    ("--log", ["identify", "--log", "{tmp}/afile"]),
    ("--out", ["identify", "--balance", "--out", "{tmp}/c.toml"]),
    ("--log", ["simulate", "--log", "{tmp}/l.csv"]),
    ("--seed", ["simulate", "--seed", "3"]),
    ("--log", ["simulate", "--scenario", "identification", "--log", "{tmp}/l.txt"]),
    ("--log", ["simulate", "--scenario", "identification", "--log", "{tmp}/adir"]),
    ("--estimator", ["simulate", "--scenario", "identification", "--estimator", "mekf"]),
    ("--states", ["identify", "--explain", "--states", "9"]),
    ("--states", ["identify", "--explain", "--states", "many"]),
    ("--seed", ["identify", "--explain", "--seed", "-1"]),
    ("--params", ["identify", "--explain", "--params", "{tmp}/bad.toml"]),
]
# what each may not create: the out paths above that do not exist beforehand
FRESH = ("o", "b.json", "g", "r.md", "c.toml", "l.csv")
# the real command for these cases
REAL = {"--seeds": MEKF + ["--seeds", "-1"], "--out": ["simulate", "--out", "/proc/self"],
        "--draws": ["accuracy", "--draws", "0"]}


@pytest.fixture
def folder(tmp_path, monkeypatch):
    (tmp_path / "afile").write_text("a file\n")
    (tmp_path / "adir").mkdir()
    (tmp_path / "bad.toml").write_text("this is = = not TOML\n")
    # the packaged file without [sensors] and [estimator]: a controller alone
    kept, skip = [], False
    for line in default_params_path().read_text().splitlines(keepends=True):
        if line.startswith("["):
            skip = line.split("]")[0].strip("[").split(".")[0] in ("sensors", "estimator")
        if not skip:
            kept.append(line)
    (tmp_path / "controller_only.toml").write_text("".join(kept))
    monkeypatch.chdir(tmp_path)                  # where the default outputs would go
    return tmp_path


def _listing(root: Path):
    return sorted((str(p.relative_to(root)), p.stat().st_mtime_ns) for p in root.rglob("*"))


def _argv(argv, tmp):
    return [a.format(tmp=tmp) for a in argv]


def _names(line: str, flag: str, argv: list[str]) -> bool:
    if flag == "--params":
        return line.startswith(f"gimbalgen: error: {argv[argv.index('--params') + 1]}: ")
    return line.startswith(f"gimbalgen: error: argument {flag}: ")


@pytest.fixture
def no_work(monkeypatch):
    """The work of every command fails the test: the checks must all come before it."""
    def work(*args, **kwargs):
        raise AssertionError("the work started before the arguments were checked")
    for mod, name in ((paper, "simulate"), (bench, "run_bench"), (accuracy, "accuracy"),
                      (report, "write_results"), (cli, "write_tree"), (cli, "build_spec"),
                      (cli, "compare_trees"), (cli, "GimbalModel")):
        monkeypatch.setattr(mod, name, work)


@pytest.mark.parametrize("flag,argv", CASES, ids=[" ".join(c[1][:1] + c[1][-2:]) for c in CASES])
def test_bad_argument(flag, argv, folder, no_work, capsys):
    before = _listing(folder)
    proc_before = sorted(os.listdir("/proc/self"))
    argv = _argv(argv, folder)
    t0 = time.perf_counter()
    code = cli.main(argv)
    took = time.perf_counter() - t0
    out, err = capsys.readouterr()
    assert code == 2, err
    assert err.endswith("\n") and err.count("\n") == 1 and "Traceback" not in err, err
    assert _names(err, flag, argv) and out == "", err
    assert _listing(folder) == before                           # nothing written
    assert not any((folder / n).exists() for n in FRESH)
    assert sorted(os.listdir("/proc/self")) == proc_before
    assert took < 2.0, f"{took:.1f} s: heavy work before the check?"


def test_unwritable_folder(folder, no_work, capsys):
    if os.geteuid() == 0:
        pytest.skip("root writes anywhere (the /proc/self cases cover a folder taking nothing)")
    ro = folder / "ro"
    ro.mkdir(mode=0o500)
    for argv in (["simulate", "--out", str(ro)], ["simulate", "--out", str(ro / "o")],
                 ["bench", "--out", str(ro / "b.json")], ["generate", "--out", str(ro / "g")]):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("gimbalgen: error: argument --out: ") and err.count("\n") == 1
        assert os.listdir(ro) == []


def test_good_arguments_pass_the_checks(folder, no_work):
    # valid edge values reach the work (which here fails the test on purpose)
    for argv in (MEKF + ["--bandwidth", "100", "--rotational-ff", "0", "--seeds", "0",
                         "--offline-seeds", "1000"],
                 ["simulate", "--out", "{tmp}/adir", "--variant", "proposed"],
                 MEKF + ["--variant", "proposed_mekf"],
                 MEKF + ["--bandwidth", "10", "--variant", "proposed_mekf_10hz"],
                 ["simulate", "--out", "{tmp}/o", "--params", "{tmp}/controller_only.toml"],
                 ["bench", "--out", "{tmp}/afile"], ["accuracy", "--draws", "1"],
                 ["generate", "--out", "{tmp}/g"], ["identify", "--explain", "--states", "10"]):
        with pytest.raises(AssertionError, match="the work started"):
            cli.main(_argv(argv, folder))


@pytest.fixture(scope="module")
def start_up():
    """Wall time of ``gimbalgen --version``: the interpreter and the imports."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "gimbalgen", "--version"], check=True,
                   capture_output=True)
    return time.perf_counter() - t0


@pytest.mark.parametrize("flag", sorted(REAL))
def test_the_command(flag, folder, start_up):
    """The installed entry point: exit 2, one line, nothing written, in about its start-up."""
    before = _listing(folder)
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "gimbalgen", *_argv(REAL[flag], folder)],
                       capture_output=True, text=True)
    took = time.perf_counter() - t0
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.count("\n") == 1 and _names(r.stderr, flag, REAL[flag]), r.stderr
    assert r.stdout == "" and _listing(folder) == before
    assert took < 2 * start_up + 1.0, f"{took:.1f} s against a start-up of {start_up:.1f} s"


def test_the_readme_lists_every_option():
    """README's "Command line" names each subcommand's every option in that command's item
    (argparse is the one source of the options; the README must not fall behind it)."""
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = text.split("## Command line\n")[1].split("\n## ")[0]
    items = {i.split("`gimbalgen ")[1].split()[0].rstrip("`"): i
             for i in section.split("\n* ")[1:] if i.startswith("`gimbalgen ")}
    sub = next(a for a in cli._parser()._actions if a.choices and "generate" in a.choices)
    missing = []
    for name, parser in sub.choices.items():
        assert name in items, f"README has no item for gimbalgen {name}"
        for action in parser._actions:
            for opt in action.option_strings:
                named = re.search(rf"(?<![\w-]){re.escape(opt)}(?![\w-])", items[name])
                if opt.startswith("--") and opt != "--help" and not named:
                    missing.append(f"{name} {opt}")
    assert not missing, missing
