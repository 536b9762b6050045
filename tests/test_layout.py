"""The code's layout: the library never imports the studies, no module imports another's
private names, and dependencies are visible at module level."""
import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "gimbalgen"
LIBRARY = [p for p in PKG.rglob("*.py") if "studies" not in p.parts and p.name != "cli.py"]
# imported inside functions on purpose: optional development dependencies of the M4 bench
LAZY_OK = {"unicorn", "unicorn.arm_const", "elftools.elf.elffile", "pymavlink", "pymavlink.dialects.v20"}


def _imports(path, tree=None):
    tree = tree or ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            yield node, node.module or "", [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield node, a.name, []


def _absolute(path, node, module):
    if not isinstance(node, ast.ImportFrom) or node.level == 0:
        return module
    base = list(path.relative_to(PKG.parent).with_suffix("").parts)[:-node.level]
    return ".".join(base + ([module] if module else []))


@pytest.mark.parametrize("path", LIBRARY, ids=lambda p: str(p.relative_to(PKG)))
def test_library_does_not_import_studies(path):
    for node, module, names in _imports(path):
        full = _absolute(path, node, module)
        assert not full.startswith("gimbalgen.studies"), (path, full)
        assert not (full == "gimbalgen" and "studies" in names), path


@pytest.mark.parametrize("path", sorted(PKG.rglob("*.py")), ids=lambda p: str(p.relative_to(PKG)))
def test_no_private_names_across_modules_and_imports_at_module_level(path):
    tree = ast.parse(path.read_text())
    top = {id(n) for n in tree.body}
    for node, module, names in _imports(path, tree):
        full = _absolute(path, node, module)
        if full.startswith("gimbalgen"):
            assert not any(n.startswith("_") and not n.startswith("__") for n in names), \
                (path, full, names)
        if id(node) not in top:
            assert full in LAZY_OK, f"{path.name}: import of {full} inside a function"


def _functions(tree):
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield node


@pytest.mark.parametrize("path", LIBRARY, ids=lambda p: str(p.relative_to(PKG)))
def test_no_library_function_over_80_lines(path):
    for fn in _functions(ast.parse(path.read_text())):
        n = fn.end_lineno - fn.lineno + 1
        assert n <= 80, f"{path.name}:{fn.name} has {n} lines"
