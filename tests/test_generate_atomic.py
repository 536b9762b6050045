"""``gimbalgen generate`` replaces each precision folder atomically: SIGKILL at random instants,
concurrent runs, and files it did not write.

Two parameter files (the packaged one and a copy with another camera mass) give two versions of
the tree, rendered beforehand; every check compares a folder's bytes with both. A folder is
correct only if it is one version whole.

The write phase of a CLI run is a few milliseconds of about a second, so random kills of
``python -m gimbalgen generate`` (the first test) rarely land in it. The second and third tests
therefore also run ``write_tree`` itself in forked children whose fsync is slowed, rendering
cached: their write phases last tens of milliseconds, and the kills and the overlap of two runs
land between every step of it.
"""
import os
import signal
import subprocess
import sys
import threading
import time
import traceback
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from gimbalgen.codegen import build_spec, render, render_variant
from gimbalgen.codegen.render import LOCK_NAME, TMP_PREFIX
from gimbalgen.params import default_params_path, load_params

REALS = ("float", "double")
SEED = 20170612
# Kills of the real command land almost all before or after its few milliseconds of writing;
# the forked children, rendering done and fsync slowed, are killed inside those milliseconds.
CLI_STREAMS, CLI_KILLS = 2, 6          # kill streams in folders of their own, at once
FORKED_KILLS = 50
SLOW_FSYNC_S = 0.003


@pytest.fixture(scope="module")
def versions(tmp_path_factory):
    """parameter file -> (spec, {real: {name: bytes}}) of its complete tree."""
    d = tmp_path_factory.mktemp("params")
    text = default_params_path().read_text()
    head, sep, tail = text.partition("[camera]")
    assert sep and "mass = 2.2 " in tail
    a, b = d / "a.toml", d / "b.toml"
    a.write_text(text)
    b.write_text(head + sep + tail.replace("mass = 2.2 ", "mass = 2.4 ", 1))
    out = {}
    for p in (a, b):
        spec = build_spec(load_params(p))
        out[p] = spec, {real: {n: t.encode() for n, t in render_variant(spec, real).items()}
                        for real in REALS}
    for real in REALS:
        for name in out[a][1][real]:
            assert out[a][1][real][name] != out[b][1][real][name], (real, name)
    return out


@pytest.fixture(scope="module")
def refs(versions):
    return {p: tree for p, (_, tree) in versions.items()}


def _cmd(out: Path, params: Path, reals=REALS) -> list[str]:
    return ([sys.executable, "-m", "gimbalgen", "generate", "--out", str(out), "--params",
             str(params)] + (["--real", reals[0]] if len(reals) == 1 else []))


def _seed_tree(out: Path, tree) -> None:
    for real, files in tree.items():
        (out / real).mkdir(parents=True)
        for name, data in files.items():
            (out / real / name).write_bytes(data)


def _held(out: Path, real: str, refs) -> Path:
    """The parameter file whose complete folder ``out/real`` is; fails on anything else."""
    folder = out / real
    assert folder.is_dir(), f"{folder} is missing"
    files = {p.name: p.read_bytes() for p in folder.iterdir()}
    for p, ref in refs.items():
        if files == ref[real]:
            return p
    what = {n: next((p.name for p, ref in refs.items() if ref[real].get(n) == b), f"{len(b)} B")
            for n, b in files.items()}
    pytest.fail(f"{folder} is neither complete version: {what}")


def _temporaries(out: Path) -> set[str]:
    return {n for n in os.listdir(out) if n.startswith(TMP_PREFIX)}


def _phase(out, refs, old, before, completed) -> str:
    """Check the invariant after a kill and name the phase the run was in."""
    now = {real: _held(out, real, refs) for real in REALS}
    if completed:
        assert not _temporaries(out) and not (out / LOCK_NAME).exists()
        return "completed"
    if not _temporaries(out) - before:
        return "before writing" if now["float"] == old else "after the clean-up"
    if now["float"] == old:
        return "writing the temporary tree"
    return "swapped, before the clean-up"


def _wait_for_new_tmp(out: Path, before: set[str], alive, deadline: float) -> bool:
    while alive() and time.perf_counter() < deadline:
        if _temporaries(out) - before:
            return True
        time.sleep(0.0002)
    return False


# --- the CLI, killed at instants uniform over its whole run ---

def _cli_kill(out, refs, reals, delay):
    old = _held(out, "float", refs)
    new = next(p for p in refs if p != old)          # so that old and new differ
    before = _temporaries(out)
    t0 = time.perf_counter()
    child = subprocess.Popen(_cmd(out, new, reals), cwd=out.parent,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    time.sleep(max(0.0, t0 + delay - time.perf_counter()))
    child.send_signal(signal.SIGKILL)
    err = child.communicate()[1].decode()
    assert child.returncode in (0, -signal.SIGKILL), err
    return _phase(out, refs, old, before, child.returncode == 0)


def _cli_stream(out, refs, rng, durations, phases, errors):
    try:
        for i in range(CLI_KILLS):
            reals = REALS if i % 6 == 5 else ("float",)     # mostly the faster float-only run
            phases[_cli_kill(out, refs, reals, rng.uniform(0, 1.1 * durations[reals]))] += 1
    except BaseException as e:                              # re-raised by the test
        errors.append(e)


def test_cli_killed_at_random_instants_leaves_old_or_new_complete_folders(refs, tmp_path):
    a, b = refs
    outs = [tmp_path / f"s{k}" / "gen" for k in range(CLI_STREAMS)]
    for out in outs:
        _seed_tree(out, refs[a])
    durations = {}
    for reals, p in ((("float",), b), (REALS, a)):          # one run's duration first
        t0 = time.perf_counter()
        assert subprocess.run(_cmd(outs[0], p, reals), capture_output=True,
                              cwd=tmp_path).returncode == 0
        durations[reals] = time.perf_counter() - t0
    counts, errors = [Counter() for _ in outs], []         # a Counter per thread
    threads = [threading.Thread(target=_cli_stream, args=(
        out, refs, np.random.default_rng([SEED, k]), durations, counts[k], errors))
        for k, out in enumerate(outs)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors:
        raise errors[0]
    phases = sum(counts, Counter())
    assert sum(phases.values()) == CLI_STREAMS * CLI_KILLS
    assert CLI_STREAMS * CLI_KILLS + FORKED_KILLS >= 50
    print(f"\nCLI run {durations[('float',)]:.2f} s (float), {durations[REALS]:.2f} s (both); "
          f"{CLI_STREAMS * CLI_KILLS} kills by phase: {dict(phases)}")
    for out in outs:                     # a further run removes what the killed ones left
        new = next(p for p in refs if p != _held(out, "float", refs))
        r = subprocess.run(_cmd(out, new), capture_output=True, text=True, cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        assert sorted(os.listdir(out)) == sorted(REALS)
        assert all(_held(out, real, refs) == new for real in REALS)


# --- write_tree in forked children, fsync slowed: kills inside the write phase ---

class _Forked:
    """A child that runs write_tree for ``params`` (both precisions), fsync slowed and the
    rendering taken from ``versions``."""

    def __init__(self, versions, params: Path, out: Path):
        self.status = None
        self.pid = os.fork()
        if self.pid == 0:
            self._child(versions, params, out)

    @staticmethod
    def _child(versions, params, out):
        code = 1
        try:
            fsync = os.fsync
            os.fsync = lambda fd: (time.sleep(SLOW_FSYNC_S), fsync(fd))[1]
            texts = {id(spec): {r: {n: b.decode() for n, b in tree[r].items()} for r in REALS}
                     for spec, tree in versions.values()}
            render.render_variant = lambda spec, real: texts[id(spec)][real]
            render.write_tree(versions[params][0], out, REALS)
            code = 0
        except BaseException:
            traceback.print_exc()
        finally:
            os._exit(code)

    def alive(self) -> bool:
        if self.status is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.status = os.waitstatus_to_exitcode(status)
        return self.status is None

    def kill(self) -> None:
        if self.alive():
            os.kill(self.pid, signal.SIGKILL)

    def wait(self) -> int:
        if self.status is None:
            self.status = os.waitstatus_to_exitcode(os.waitpid(self.pid, 0)[1])
        return self.status


def _write_phase(versions, refs, out) -> float:
    """Median over three runs of the time from the appearance of a run's temporary folder to its
    exit (a run whose folder this process did not see in time, being descheduled, is left
    out)."""
    times = []
    for _ in range(10):
        new = next(p for p in refs if p != _held(out, "float", refs))
        before = _temporaries(out)                   # before the fork: it is quick
        child = _Forked(versions, new, out)
        seen = _wait_for_new_tmp(out, before, child.alive, time.perf_counter() + 30)
        t0 = time.perf_counter()
        assert child.wait() == 0
        if seen:
            times.append(time.perf_counter() - t0)
        if len(times) == 3:
            break
    assert times, "no run's temporary folder was seen"
    return float(np.median(times))


def test_kills_inside_the_write_phase(versions, refs, tmp_path):
    out = tmp_path / "gen"
    _seed_tree(out, refs[next(iter(refs))])
    rng = np.random.default_rng(SEED)
    window = _write_phase(versions, refs, out)
    phases = Counter()
    for _ in range(FORKED_KILLS):
        old = {real: _held(out, real, refs) for real in REALS}
        new = next(p for p in refs if p != old["float"])
        before = _temporaries(out)
        child = _Forked(versions, new, out)
        if _wait_for_new_tmp(out, before, child.alive, time.perf_counter() + 30):
            time.sleep(rng.uniform(0, 1.1 * window))
        child.kill()
        assert child.wait() in (0, -signal.SIGKILL)
        phase = _phase(out, refs, old["float"], before, child.wait() == 0)
        if (phase == "swapped, before the clean-up" and old["double"] != new
                and _held(out, "double", refs) == old["double"]):
            phase = "between the two swaps"
        phases[phase] += 1
    print(f"\nwrite phase {window * 1e3:.0f} ms (fsync slowed by {SLOW_FSYNC_S * 1e3:g} ms); "
          f"{FORKED_KILLS} kills by phase: {dict(phases)}")
    assert phases["writing the temporary tree"] and phases["swapped, before the clean-up"] \
        + phases["between the two swaps"], phases
    new = next(p for p in refs if p != _held(out, "float", refs))
    assert _Forked(versions, new, out).wait() == 0    # a further run removes what they left
    assert sorted(os.listdir(out)) == sorted(REALS)
    assert all(_held(out, real, refs) == new for real in REALS)


def test_concurrent_runs_never_mix(versions, refs, tmp_path):
    out = tmp_path / "gen"
    params = list(refs)
    for i in range(10):                # forked, their write phases overlapping
        children = [_Forked(versions, p, out) for p in params[::1 - 2 * (i % 2)]]
        assert [c.wait() for c in children] == [0, 0]
        # the lock serialises whole runs: both folders are the last run's
        assert _held(out, "float", refs) == _held(out, "double", refs)
        assert sorted(os.listdir(out)) == sorted(REALS)
    for _ in range(1):                 # and the real command
        procs = [subprocess.Popen(_cmd(out, p), cwd=tmp_path, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE) for p in params]
        for p in procs:
            assert p.wait() == 0, p.stderr.read()
            p.stderr.close()
        assert _held(out, "float", refs) == _held(out, "double", refs)
        assert sorted(os.listdir(out)) == sorted(REALS)


# --- files gimbalgen did not write ---

def _generate(out, params, *flags, reals=REALS):
    return subprocess.run(_cmd(out, params, reals) + list(flags), capture_output=True, text=True,
                          cwd=out.parent)


def test_refuses_a_foreign_file_unless_forced(refs, tmp_path):
    a = next(iter(refs))
    out = tmp_path / "gen"
    (out / "float").mkdir(parents=True)
    mine = out / "float" / "gimbal.h"
    mine.write_text("/* my own header */\n")
    r = _generate(out, a)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert str(mine) in r.stderr and len(r.stderr.splitlines()) == 1, r.stderr
    assert mine.read_text() == "/* my own header */\n"
    assert sorted(os.listdir(out)) == ["float"] and os.listdir(out / "float") == ["gimbal.h"]
    r = _generate(out, a, "--force", reals=("float",))
    assert r.returncode == 0, r.stderr
    assert _held(out, "float", refs) == a


def test_refuses_a_folder_with_other_files_unless_forced(refs, tmp_path):
    a = next(iter(refs))
    out = tmp_path / "gen"
    _seed_tree(out, {"double": refs[a]["double"]})
    notes = out / "double" / "notes.txt"
    notes.write_text("keep me\n")
    before = {p.name: p.read_bytes() for p in (out / "double").iterdir()}
    r = _generate(out, a)
    assert r.returncode == 2 and str(notes) in r.stderr and "Traceback" not in r.stderr
    assert {p.name: p.read_bytes() for p in (out / "double").iterdir()} == before
    assert sorted(os.listdir(out)) == ["double"]       # float not written either
    r = _generate(out, a, "--force", reals=("double",))
    assert r.returncode == 0, r.stderr
    assert not notes.exists() and _held(out, "double", refs) == a


def test_write_tree_refuses_under_its_lock_too(versions, refs, tmp_path):
    a = next(iter(refs))
    out = tmp_path / "gen"
    (out / "float").mkdir(parents=True)
    (out / "float" / "gimbal.c").write_text("int main(void) { return 0; }\n")
    with pytest.raises(ValueError, match="did not write"):
        render.write_tree(versions[a][0], out, REALS)
    assert sorted(os.listdir(out)) == ["float"]


def test_check_writes_nothing(refs, tmp_path):
    a, b = refs
    out = tmp_path / "gen"
    _seed_tree(out, refs[a])

    def stamp():
        return {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in out.rglob("*") if p.is_file()}
    before = stamp()
    r = _generate(out, b, "--check")
    assert r.returncode == 1 and r.stdout.startswith("--- ")
    assert stamp() == before and sorted(os.listdir(out)) == sorted(REALS)
    r = _generate(out, a, "--check", reals=("float",))
    assert r.returncode == 0 and "is up to date" in r.stdout
