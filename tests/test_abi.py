"""The C interface against its one description (gimbalgen/abi.py): the layout the compiler gives
every struct in both precisions, the flags, and the header that declares them."""
import re
from pathlib import Path

import numpy as np
import pytest

from gimbalgen import abi
from gimbalgen.codegen import build_spec, render_variant
from gimbalgen.codegen.cffi_build import load_generated, reals, view

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module", params=["float", "double"])
def lib(request, params):
    mod = load_generated(params, request.param)
    return request.param, mod.ffi, mod.lib


@pytest.mark.parametrize("struct", abi.STRUCTS, ids=lambda s: s.name)
def test_struct_layout_is_the_description(lib, struct):
    """sizeof and offsetof of every field, as the C compiler lays them out, equal the numpy
    dtype of the description; and a field written through the view is the C field."""
    real, ffi, _ = lib
    dt = struct.dtype(real)
    assert ffi.sizeof(struct.name) == dt.itemsize
    assert [f.name for f in struct.fields] == list(dt.names)
    for f in struct.fields:
        assert ffi.offsetof(struct.name, f.name) == dt.fields[f.name][1], f.name
        ctype = ffi.typeof(f"{struct.name}*").item.fields
        ft = dict(ctype)[f.name].type
        want = "uint32_t" if f.ctype == "uint32" else real
        if f.length > 1:
            assert ft.kind == "array" and ft.length == f.length and ft.item.cname == want
        else:
            assert ft.cname == want, (f.name, ft.cname)
    # writes through the view land in the C fields
    p = ffi.new(f"{struct.name}*")
    v = view(ffi, p, struct.name)
    for k, f in enumerate(struct.fields):
        v[f.name] = np.arange(f.length) + 10 * k + 1 if f.length > 1 else 10 * k + 1
    for k, f in enumerate(struct.fields):
        got = list(getattr(p, f.name)) if f.length > 1 else [getattr(p, f.name)]
        assert got == list(np.arange(f.length) + 10 * k + 1), f.name
    # the flat real vector is the struct's real fields in order
    flat = reals(ffi, p, struct.name)
    assert len(flat) == struct.n_reals()
    for f in struct.real_fields():
        np.testing.assert_array_equal(flat[struct.slice(f.name)], np.atleast_1d(v[f.name]))


def test_flags_are_the_description(lib):
    _, _, L = lib
    for g in abi.FLAG_GROUPS:
        for f in g.flags:
            assert getattr(L, f.name) == f.mask, f.name
    groups = {g.key: g.flags for g in abi.FLAG_GROUPS}
    masks = [f.mask for k in ("status", "mekf") for f in groups[k]]
    assert len(set(masks)) == len(masks)              # the status word: no bit used twice
    assert L.GIMBAL_VALID_ALL == abi.valid_mask(abi.ALL_SENSORS)
    assert L.GIMBALGEN_ABI_VERSION == abi.ABI_VERSION


def test_header_declares_each_field_once(params):
    """Every field appears in the header exactly where the description puts it, with its
    comment, and nowhere else is a struct typedef written by hand."""
    h = render_variant(build_spec(params), "float")["gimbal.h"]
    for s in abi.STRUCTS:
        body = re.search(r"typedef struct \{\n((?:  .*\n)*?)\} " + s.name + ";", h)
        assert body, s.name
        decls = re.findall(r"^\s+(\w+) (\w+)(?:\[(\d+)\])?;", body.group(1), re.M)
        assert [(n, int(k or 1)) for _, n, k in decls] == [(f.name, f.length) for f in s.fields]
        for f in s.fields:
            assert f.doc in body.group(1)
    assert h.count("typedef struct {") == len(abi.STRUCTS)
    for f in abi.FUNCTIONS:
        assert f.name + "(" in h


def test_no_other_module_lists_fields():
    """The field tables exist once: no other source names the fields of gimbal_state or of
    gimbal_params in a table of its own (the old STATE_FIELDS/RUNTIME_FIELDS lists)."""
    for path in (ROOT / "gimbalgen").rglob("*.py"):
        if path.name == "abi.py":
            continue
        text = path.read_text()
        for name in ("STATE_FIELDS", "RUNTIME_FIELDS", "ESTIMATOR_FIELDS", "OUTPUT_FIELDS",
                     "SENSOR_FIELDS", "N_CTRL_RT"):
            assert name not in text, (path, name)
        assert not re.search(r'\("jK", 3 \* 15', text), path
