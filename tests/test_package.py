"""The package as a user installs it: a wheel (not the checkout) generates the same C."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The wheel built from this checkout, unpacked into a folder of its own (its dependencies
    are this environment's); commands run from another folder with only that on the path."""
    d = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(d / "dist"),
                    str(ROOT)], check=True, capture_output=True)
    wheel, = (d / "dist").glob("gimbalgen-*.whl")
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target",
                    str(d / "site"), str(wheel)], check=True, capture_output=True)
    env = dict(os.environ, PYTHONPATH=str(d / "site"))
    work = d / "work"
    work.mkdir()

    def run(*args):
        return subprocess.run([sys.executable, *args], cwd=work, env=env, capture_output=True,
                              text=True)
    return run, work, d / "site"


def test_the_wheel_is_what_runs(installed):
    run, _, site = installed
    r = run("-c", "import gimbalgen, gimbalgen.codegen.render as r; "
                  "print(gimbalgen.__file__); print(r.templates_dir())")
    assert r.returncode == 0, r.stderr
    mod, tpl = r.stdout.split()
    assert mod.startswith(str(site)) and tpl.startswith(str(site))
    assert (Path(tpl) / "gimbal.h.j2").is_file()


def test_the_wheel_generates_the_committed_c(installed):
    run, work, _ = installed
    r = run("-m", "gimbalgen", "--version")
    assert r.returncode == 0 and r.stdout.startswith("gimbalgen "), r.stderr
    r = run("-m", "gimbalgen", "generate", "--out", "gen")
    assert r.returncode == 0, r.stderr
    for real in ("float", "double"):
        for name in ("gimbal.h", "gimbal.c"):
            assert (work / "gen" / real / name).read_bytes() == \
                (ROOT / "generated" / real / name).read_bytes(), (real, name)


def test_the_wheel_simulates(installed):
    run, work, _ = installed
    r = run("-m", "gimbalgen", "simulate", "--scenario", "paper", "--out", "sim",
            "--variant", "proposed", "--no-integration-check")
    assert r.returncode == 0, r.stderr
    assert (work / "sim" / "report.md").is_file()
    assert (work / "sim" / "fig5_proposed.png").stat().st_size > 10_000
