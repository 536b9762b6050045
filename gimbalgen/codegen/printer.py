"""A C99 printer for CasADi SX Functions: one statement per instruction of the SX algorithm.

Why our own printer: casadi.CodeGenerator, even with ``casadi_real=float``, calls the double
``sin``/``cos``/``tanh``/``sqrt`` and writes unsuffixed double literals, so a float build promotes
every call to software double arithmetic on a single-precision FPU. We walk the SX algorithm that
CasADi itself builds (after ``casadi.cse``) and print each instruction with the precision's own
functions and literals -- the algebra stays CasADi's; this module only spells it.

Inputs and outputs are bound to C expressions by the caller (``inputs[i][nz]`` -> text, e.g.
``p->camera_com[1]``), so kernels can read struct fields directly.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["Precision", "FLOAT", "DOUBLE", "print_body", "literal"]


@dataclass(frozen=True)
class Precision:
    name: str          # "float" | "double"
    suffix: str        # function-name suffix: "f" or ""
    lit_suffix: str    # literal suffix: "f" or ""

    def fn(self, base: str) -> str:
        return base + self.suffix


FLOAT = Precision("float", "f", "f")
DOUBLE = Precision("double", "", "")


def literal(value: float, prec: Precision) -> str:
    """The shortest decimal that round-trips in the target precision, with its suffix."""
    if not np.isfinite(value):
        raise ValueError(f"non-finite constant {value!r} in a kernel")
    v = np.float32(value) if prec is FLOAT else np.float64(value)
    s = np.format_float_positional(v, unique=True, trim="0") if 1e-4 <= abs(v) < 1e7 or v == 0 \
        else np.format_float_scientific(v, unique=True, trim="0")
    if "." not in s and "e" not in s:
        s += ".0"
    if s.endswith("."):
        s += "0"
    s = s.replace(".e", ".0e")
    return ("(" + s + prec.lit_suffix + ")") if s.startswith("-") else s + prec.lit_suffix


# Operations spelled as format strings over the operand work variables a, b and the precision's
# literals one, zero, m_one. Comparisons and logic yield one/zero, as CasADi's own values do.
_SPELL = {
    ca.OP_ADD: "{a} + {b}", ca.OP_SUB: "{a} - {b}", ca.OP_MUL: "{a} * {b}", ca.OP_DIV: "{a} / {b}",
    ca.OP_NEG: "-{a}", ca.OP_ASSIGN: "{a}", ca.OP_SQ: "{a} * {a}", ca.OP_TWICE: "{a} + {a}",
    ca.OP_INV: "{one} / {a}",
    # A compare and select: libm's fminf/fmaxf are out-of-line calls through fpclassify,
    # several times the cost on a Cortex-M4. Identical for the finite values the API admits
    # (gimbal_ctrl_step rejects NaN/inf inputs before any kernel runs).
    ca.OP_FMIN: "({a} < {b}) ? {a} : {b}", ca.OP_FMAX: "({a} > {b}) ? {a} : {b}",
    ca.OP_LT: "({a} < {b}) ? {one} : {zero}", ca.OP_LE: "({a} <= {b}) ? {one} : {zero}",
    ca.OP_EQ: "({a} == {b}) ? {one} : {zero}", ca.OP_NE: "({a} != {b}) ? {one} : {zero}",
    ca.OP_NOT: "({a} == {zero}) ? {one} : {zero}",
    ca.OP_AND: "({a} != {zero} && {b} != {zero}) ? {one} : {zero}",
    ca.OP_OR: "({a} != {zero} || {b} != {zero}) ? {one} : {zero}",
    ca.OP_IF_ELSE_ZERO: "({a} != {zero}) ? {b} : {zero}",
    ca.OP_SIGN: "({a} > {zero}) ? {one} : (({a} < {zero}) ? {m_one} : {zero})",
}
# libm calls, by base name: the precision adds its suffix (sinf vs sin).
_FN1 = {ca.OP_SIN: "sin", ca.OP_COS: "cos", ca.OP_TAN: "tan", ca.OP_ASIN: "asin",
        ca.OP_ACOS: "acos", ca.OP_ATAN: "atan", ca.OP_SQRT: "sqrt", ca.OP_EXP: "exp",
        ca.OP_LOG: "log", ca.OP_TANH: "tanh", ca.OP_SINH: "sinh", ca.OP_COSH: "cosh",
        ca.OP_FABS: "fabs", ca.OP_FLOOR: "floor", ca.OP_CEIL: "ceil"}
_FN2 = {ca.OP_ATAN2: "atan2", ca.OP_POW: "pow",
        ca.OP_CONSTPOW: "pow", ca.OP_FMOD: "fmod", ca.OP_COPYSIGN: "copysign"}


def print_body(f: ca.Function, inputs, outputs, prec: Precision, real: str = "gimbal_real",
               indent: str = "  ", in_place: bool = False) -> list[str]:
    """C statements evaluating SX Function ``f``.

    ``inputs[i][nz]`` and ``outputs[i][nz]`` are C lvalue/rvalue texts for the nonzeros of input
    and output i. Outputs must be dense (densify before building ``f``). Work variables are
    locals w0..w{n-1} (CasADi's live-variable reuse keeps n small).

    ``in_place``: outputs may name the same C lvalue as an input (a state struct updated in
    place). A write that would come before the read of the same lvalue is parked in a temporary
    and stored right after that read; an output that is just its own input, unchanged, is not
    written at all."""
    if not f.is_a("SXFunction"):
        raise TypeError("print_body needs an SX Function")
    for i in range(f.n_out()):
        if f.nnz_out(i) != f.numel_out(i):
            raise ValueError(f"output {f.name_out(i)} of {f.name()} is sparse; densify it")
    writes = _Writes(f, inputs, outputs, real, indent, in_place)
    lines, written = [], set()
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        i, o = f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_OUTPUT:
            lines += writes.output(k, outputs[o[0]][o[1]], i[0])
            continue
        # Reads are bindings, not algebra: the caller's C text for that input nonzero.
        rhs = inputs[i[0]][i[1]] if op == ca.OP_INPUT else _rhs(f, k, prec)
        if k not in writes.dead:
            lines.append(f"{indent}w{o[0]} = {rhs};")
            written.add(o[0])
        lines += writes.assigned(k, o[0], rhs if op == ca.OP_INPUT else None)
    decl = [f"{indent}{real} " + ", ".join(f"w{i}" for i in sorted(written)) + ";"] if written else []
    return decl + lines


def _rhs(f: ca.Function, k: int, prec: Precision) -> str:
    """The C expression for instruction ``k`` of ``f`` (an operation or a constant)."""
    op = f.instruction_id(k)
    if op == ca.OP_CONST:
        return literal(f.instruction_constant(k), prec)
    w = [f"w{v}" for v in f.instruction_input(k)]
    if op in _FN1:
        return f"{prec.fn(_FN1[op])}({w[0]})"
    if op in _FN2:
        return f"{prec.fn(_FN2[op])}({w[0]}, {w[1]})"
    if op in _SPELL:
        return _SPELL[op].format(a=w[0], b=w[1] if len(w) > 1 else "", one=literal(1.0, prec),
                                 zero=literal(0.0, prec), m_one=literal(-1.0, prec))
    names = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}
    raise NotImplementedError(f"{f.name()}: SX operation {names.get(op, op)} "
                              "has no C spelling yet")


class _Writes:
    """Output stores of one body, with the bookkeeping ``in_place`` needs.

    Statements come out in instruction order, so when an output names the same lvalue as an input,
    storing it before that input is read would clobber the value the read expects. Such a store is
    parked in a temporary and done right after the read. An output that is just its own input,
    unchanged, is not stored at all, and a read feeding only such outputs is dropped (``dead``).
    Without ``in_place`` every output is stored where it comes.
    """

    def __init__(self, f: ca.Function, inputs, outputs, real: str, indent: str, in_place: bool):
        self.in_place, self.real, self.indent = in_place, real, indent
        self.read_at = {}       # input lvalue -> index of the instruction reading it
        if in_place:
            for k in range(f.n_instructions()):
                if f.instruction_id(k) == ca.OP_INPUT:
                    i = f.instruction_input(k)
                    self.read_at[inputs[i[0]][i[1]]] = k
        self.dead = _pass_through_reads(f, inputs, outputs) if in_place else set()
        self.holds = {}         # work variable -> the input lvalue it still holds unchanged
        self.parked = {}        # index of a read -> [(lvalue, temporary)] to store after it
        self.n_tmp = 0

    def output(self, k: int, dst: str, v: int) -> list[str]:
        """Statements storing work variable ``v`` to output lvalue ``dst`` at instruction ``k``."""
        if self.in_place and self.holds.get(v) == dst:
            return []                                      # unchanged: nothing to write
        if self.in_place and self.read_at.get(dst, -1) > k:    # its old value is still to be read
            tmp = f"t{self.n_tmp}"
            self.n_tmp += 1
            self.parked.setdefault(self.read_at[dst], []).append((dst, tmp))
            return [f"{self.indent}const {self.real} {tmp} = w{v};"]
        return [f"{self.indent}{dst} = w{v};"]

    def assigned(self, k: int, v: int, read: str | None) -> list[str]:
        """Note that instruction ``k`` set work variable ``v`` (to input lvalue ``read`` if it is
        a read); returns the parked stores now due."""
        if not self.in_place:
            return []
        self.holds.pop(v, None)
        if read is not None:
            self.holds[v] = read
        return [f"{self.indent}{dst} = {tmp};" for dst, tmp in self.parked.pop(k, [])]


def _pass_through_reads(f: ca.Function, inputs, outputs) -> set[int]:
    """Input instructions whose value only goes to outputs naming the same lvalue (in place:
    nothing to write, so the read would be dead code)."""
    dead, pending = set(), {}     # work variable -> index of the input read it holds
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        i, o = f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_OUTPUT:
            src = pending.get(i[0])
            if src is not None and outputs[o[0]][o[1]] != inputs[f.instruction_input(src)[0]][
                    f.instruction_input(src)[1]]:
                pending.pop(i[0])
            continue
        if op not in (ca.OP_CONST, ca.OP_INPUT):
            for v in i:
                pending.pop(v, None)              # used by an operation: live
        if o and o[0] in pending:
            dead.add(pending.pop(o[0]))           # overwritten, never used
        if op == ca.OP_INPUT:
            pending[o[0]] = k
    return dead | set(pending.values())
