"""Every parameter against its physical range and against what each precision represents, and
the file itself (size limit, encoding, nesting): always one ParamError line naming the key.
(The same failures through the CLI are in test_params.py.)"""
import copy
import math
import os
import re
import time
import tomllib

import numpy as np
import pytest

from gimbalgen import ParamError, load_params
from gimbalgen.codegen import build_spec, render_variant
from gimbalgen.params import (MAX_FILE_BYTES, RANGES, check_representable, default_params_path,
                              params_from_dict, range_of)

TEXT = default_params_path().read_text()
DOC = tomllib.loads(TEXT)
FLOAT = np.finfo(np.float32)


def _leaves(node, path=()):
    """(path, value) of every numeric leaf; list indices are ints in the path."""
    items = node.items() if isinstance(node, dict) else enumerate(node)
    for k, v in items:
        if isinstance(v, (dict, list)):
            yield from _leaves(v, path + (k,))
        else:
            yield path + (k,), v


# The tables the paper's file leaves out (its gimbal is their default) are taken from the
# shipped handheld's file, which has them all.
NEW_TABLES = ("kinematics", "encoders", "scenario")
EXTRA_PATH = default_params_path().with_name("handheld_prt.toml")
EXTRA_DOC = tomllib.loads(EXTRA_PATH.read_text())


def _is_extra(path) -> bool:
    return path[0] in NEW_TABLES or (path[0] == "sensors" and str(path[1]).endswith("_rotation"))


LEAVES = [(p, v) for p, v in _leaves(DOC) if isinstance(v, (int, float))] + [
    (p, v) for p, v in _leaves(EXTRA_DOC) if isinstance(v, (int, float)) and _is_extra(p)]
SHIPPED = {f.name: tomllib.loads(f.read_text())
           for f in sorted(default_params_path().parent.glob("*.toml"))}
# keys that the shipped files give as names ("x", "-y"): their numeric form is tested apart
NAME_VALUED = {"kinematics.axes", "scenario.*_axis", "sensors.imu?_rotation", "balance.*.direction",
               "follow.*"}


def dotted(path) -> str:
    return ".".join(k for k in path if isinstance(k, str)) + "".join(
        f"[{k}]" for k in path if isinstance(k, int))


def base_key(key: str) -> str:
    return key.split("[", 1)[0]


def with_leaf(path, value, doc=None) -> dict:
    """A copy of ``doc`` (default: the packaged file, or the handheld's for the tables the
    paper's leaves out) with one leaf replaced."""
    d = copy.deepcopy(doc if doc is not None else EXTRA_DOC if _is_extra(path) else DOC)
    node = d
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return d


def test_every_leaf_has_a_range_that_holds_its_packaged_value():
    """Every numeric leaf of every shipped file, within its range; every pattern of the table
    used by some shipped leaf (no stale pattern), but those the files give by name."""
    used = set()
    for name, doc in SHIPPED.items():
        for path, v in _leaves(doc):
            if isinstance(v, str):
                continue
            key = dotted(path)
            r = range_of(key)
            used |= {p for p, rr in RANGES.items() if rr is r}
            assert v in r, (name, key, v, r.interval())
    assert used | NAME_VALUED == set(RANGES), set(RANGES) - used - NAME_VALUED


def test_packaged_file_is_representable_in_both_precisions(params):
    check_representable(params, ("float", "double"))
    check_representable(params, "float")
    with pytest.raises(ValueError, match="unknown precision"):
        check_representable(params, ("half",))


def _outside(r):
    """Values just beyond each end of a Range."""
    if r.integer:
        return [r.lo - 1, r.hi if r.hi_open else r.hi + 1]
    lo = r.lo if r.lo_open else (r.lo - max(1e-3, abs(r.lo)) if r.lo <= 0 else r.lo / 2)
    hi = r.hi if r.hi_open else r.hi * 2 if r.hi > 0 else r.hi / 2
    return [lo, hi]


@pytest.mark.parametrize("path", [p for p, _ in LEAVES], ids=[dotted(p) for p, _ in LEAVES])
def test_just_outside_the_range_is_refused_naming_the_key(path):
    key = dotted(path)
    for value in _outside(range_of(key)):
        with pytest.raises(ParamError) as ei:
            params_from_dict(with_leaf(path, value), "t.toml")
        assert base_key(ei.value.key) == base_key(key), (value, str(ei.value))


# --- property: extreme values at every leaf ------------------------------------------------------

EXTREMES = [1e39, -1e39, 1e-300, math.nan, math.inf, -math.inf, 0, "4.0", True, [1.0]]
_LITERAL = re.compile(r"(?<![\w.])(\d+\.\d*(?:e[+-]?\d+)?)f\b")
_NONFINITE = re.compile(r"(?<![\w.])-?(?:inf|nan)\.0f\b")


def _float_rendering_is_finite(params):
    """Generate the float C for accepted params: it must render, and every literal it holds
    must be finite and zero or a normal float."""
    text = "".join(render_variant(build_spec(params), "float").values())
    assert not _NONFINITE.search(text)
    for lit in _LITERAL.findall(text):
        x = np.float32(lit)
        assert np.isfinite(x) and (x == 0 or abs(x) >= FLOAT.tiny), lit


def _packed(group: dict, doc: dict) -> list:
    """The params of ``group``'s edits (path -> value, each accepted alone) packed greedily into
    as few documents as params_from_dict accepts: an edit joins the first pack that still
    loads with it, or starts one of its own."""
    packs = []                                        # [document, params]
    for path, value in group.items():
        for pack in packs:
            d = with_leaf(path, value, pack[0])
            try:
                pack[1] = params_from_dict(d, "t.toml")
            except ParamError:
                continue
            pack[0] = d
            break
        else:
            d = with_leaf(path, value, doc)
            packs.append([d, params_from_dict(d, "t.toml")])
    return [params for _, params in packs]


def test_extreme_values_are_refused_or_render_finite():
    """Every numeric leaf set to each extreme: a ParamError naming that leaf, or params that
    render finite float C. The accepted edits are rendered together, apart for the leaves folded
    into the code and the runtime ones, and packed into as few files as load (some extremes
    refuse each other), so that the test derives the model a few times, not once per accepted
    value."""
    accepted = {}
    for path, _ in LEAVES:
        key = dotted(path)
        for value in EXTREMES:
            try:
                params_from_dict(with_leaf(path, value), "t.toml")
            except ParamError as e:
                assert base_key(e.key) == base_key(key), (value, str(e))
                assert str(e).startswith("t.toml: '") and "\n" not in str(e)
                continue
            assert isinstance(value, (int, float)) and not isinstance(value, bool), (key, value)
            accepted.setdefault(path, value)          # one accepted value per leaf suffices
    extra = {p: v for p, v in accepted.items() if _is_extra(p)}
    folded = {p: v for p, v in accepted.items() if p[0] in ("gravity", "bodies")
              or p[:2] == ("controller", "Ts")}
    runtime = {p: v for p, v in accepted.items() if p not in folded and p not in extra}
    assert folded and runtime and extra, (len(folded), len(runtime), len(extra))
    for group in (folded, runtime, extra):
        for params in _packed(group, EXTRA_DOC if group is extra else DOC):
            _float_rendering_is_finite(params)


def test_seeded_mutations_of_the_file_never_escape_as_other_errors(tmp_path):
    """Random edits of the packaged text (numbers swapped for extremes, bytes flipped, cut
    short) give a ParamError or valid params: never another exception."""
    rng = np.random.default_rng(20170612)
    numbers = [m.span() for m in re.finditer(r"(?<![\w.])-?\d+\.?\d*(?:e-?\d+)?", TEXT)]
    junk = ["1e39", "-1e39", "1e-300", "nan", "inf", "-inf", "0", "'x'", "true", "[]", "{}",
            "1979-05-27", "9" * 400, "[[1]]", "1e-40", "2000", "-0.0"]
    f = tmp_path / "m.toml"
    outcomes = {"error": 0, "ok": 0}
    for i in range(300):
        data = TEXT.encode()
        kind = i % 3
        if kind == 0:
            a, b = numbers[rng.integers(len(numbers))]
            data = (TEXT[:a] + junk[rng.integers(len(junk))] + TEXT[b:]).encode()
        elif kind == 1:
            buf = bytearray(data)
            for _ in range(rng.integers(1, 4)):
                buf[rng.integers(len(buf))] = int(rng.integers(256))
            data = bytes(buf)
        else:
            data = data[:rng.integers(len(data))]
        f.write_bytes(data)
        try:
            check_representable(load_params(f))
            outcomes["ok"] += 1
        except ParamError as e:
            assert "\n" not in str(e) and str(e).startswith(str(f)), str(e)
            outcomes["error"] += 1
    assert outcomes["error"] > 100 and outcomes["ok"] > 0, outcomes


# --- each precision on its own -------------------------------------------------------------------

def test_reals_selects_the_precisions_checked(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text(TEXT.replace("viscous = [0.004,", "viscous = [1e-40,"))
    p = load_params(f, reals=("double",))            # a normal double, so fine for --real double
    assert p.friction.viscous[0] == 1e-40
    for reals in (("float",), ("float", "double")):
        with pytest.raises(ParamError) as ei:
            load_params(f, reals=reals)
        assert ei.value.key == "friction.viscous[0]" and "in float" in str(ei.value)
    with pytest.raises(ParamError, match="friction.viscous"):
        load_params(f)                               # both precisions by default
    with pytest.raises(ParamError, match="friction.viscous"):
        check_representable(p, ("float",))
    assert load_params(default_params_path()).gravity == load_params().gravity == 9.81


def test_a_product_is_blamed_on_its_smallest_factor():
    d = with_leaf(("camera", "com"), [1e-25, 0.0, 0.0])
    with pytest.raises(ParamError) as ei:
        params_from_dict(d, "t.toml", reals=("float",))
    assert ei.value.key == "camera.com[0]" and "mass * com[0] * com[0]" in str(ei.value)
    params_from_dict(d, "t.toml", reals=("double",))


# --- the file itself -----------------------------------------------------------------------------

def test_a_file_of_exactly_the_limit_loads(tmp_path):
    f = tmp_path / "p.toml"
    pad = MAX_FILE_BYTES - len(TEXT.encode()) - 1
    f.write_bytes(TEXT.encode() + b"#" * pad + b"\n")
    assert f.stat().st_size == MAX_FILE_BYTES == 1 << 20
    assert load_params(f).camera.mass == 2.2


def test_one_byte_over_the_limit_is_refused_quickly(tmp_path):
    f = tmp_path / "p.toml"
    f.write_bytes(TEXT.encode() + b"#" * (MAX_FILE_BYTES - len(TEXT.encode())) + b"\n")
    assert f.stat().st_size == MAX_FILE_BYTES + 1
    t0 = time.perf_counter()
    with pytest.raises(ParamError, match=r"larger than the 1048576-byte \(1 MiB\) limit"):
        load_params(f)
    assert time.perf_counter() - t0 < 1.0


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="no /dev/zero")
def test_an_endless_device_is_refused_quickly():
    t0 = time.perf_counter()
    with pytest.raises(ParamError, match="larger than"):
        load_params("/dev/zero")
    assert time.perf_counter() - t0 < 1.0


@pytest.mark.parametrize("content,words", [
    (b"\xff\xfe\x00g", "not UTF-8"),
    (b"gravity = 9.81\n\xc3(", "not UTF-8"),
    (b"a = " + b"[" * 100000 + b"]" * 100000, "nested too deeply"),
    (b"a = " + b"{b = " * 50000 + b"1" + b"}" * 50000, "nested too deeply"),
    (b"gravity = " + b"9" * 5000, "not valid TOML"),
    (b"gravity = = 3", "not valid TOML"),
    (b"\x00\x00", "not valid TOML"),
    (b"", "'gravity': missing"),
    (TEXT.replace("gravity = 9.81", "gravity = {a = 1}").encode(),
     "'gravity': expected a number, got dict"),
    (("estimator = 3\n" + TEXT[:TEXT.index("[estimator]")]).encode(),
     "'estimator': expected a table"),
])
def test_unparsable_content_is_one_error_line(tmp_path, content, words):
    f = tmp_path / "p.toml"
    f.write_bytes(content)
    with pytest.raises(ParamError) as ei:
        load_params(f)
    assert words in str(ei.value) and "\n" not in str(ei.value)
    assert str(ei.value).startswith(str(f))


def test_unreadable_paths(tmp_path):
    with pytest.raises(ParamError, match="cannot read parameter file: Is a directory"):
        load_params(tmp_path)
    with pytest.raises(ParamError, match="cannot read"):
        load_params(str(tmp_path / "a\0b.toml"))
    if os.geteuid() != 0:                            # root reads any file
        f = tmp_path / "locked.toml"
        f.write_text(TEXT)
        f.chmod(0)
        with pytest.raises(ParamError, match="cannot read parameter file: Permission denied"):
            load_params(f)


def test_messages_stay_on_one_short_line():
    with pytest.raises(ParamError) as ei:
        params_from_dict(dict(DOC, **{"x\ny": 1}), "t.toml")
    assert ei.value.key == "x\ny" and "\n" not in str(ei.value) and "'x\\ny'" in str(ei.value)
    with pytest.raises(ParamError) as ei:
        params_from_dict(dict(DOC, **{"k" * 100000: 1}), "t.toml")
    assert len(str(ei.value)) < 400
    with pytest.raises(ParamError) as ei:
        params_from_dict(with_leaf(("actuators", "tau_max"), [1.0] * 100000), "t.toml")
    assert "list of 3" in str(ei.value) and len(str(ei.value)) < 200


def test_the_documented_ranges_are_the_code_s():
    from pathlib import Path

    from gimbalgen.params import ranges_table
    doc = (Path(__file__).resolve().parents[1] / "docs" / "parameters.md").read_text()
    start = doc.index("<!-- ranges:")
    block = doc[doc.index("\n", start) + 1:doc.index("<!-- end ranges -->")].strip()
    assert block.splitlines() == ranges_table()
