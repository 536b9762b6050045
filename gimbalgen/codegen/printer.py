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


_BIN = {ca.OP_ADD: "+", ca.OP_SUB: "-", ca.OP_MUL: "*", ca.OP_DIV: "/"}
_CMP = {ca.OP_LT: "<", ca.OP_LE: "<=", ca.OP_EQ: "==", ca.OP_NE: "!="}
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
    one, zero = literal(1.0, prec), literal(0.0, prec)
    lines, written = [], set()
    w = lambda k: f"w{k}"   # noqa: E731
    read_at = {}
    if in_place:
        for k in range(f.n_instructions()):
            if f.instruction_id(k) == ca.OP_INPUT:
                i = f.instruction_input(k)
                read_at[inputs[i[0]][i[1]]] = k
    dead = _pass_through_reads(f, inputs, outputs) if in_place else set()
    holds = {}          # work variable -> the input lvalue it still holds unchanged
    parked = {}         # instruction index of a read -> [(lvalue, temporary)] to store after it
    n_tmp = 0
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        i = f.instruction_input(k)
        o = f.instruction_output(k)
        if op == ca.OP_OUTPUT:
            dst = outputs[o[0]][o[1]]
            if in_place and holds.get(i[0]) == dst:
                continue                                   # unchanged: nothing to write
            if in_place and read_at.get(dst, -1) > k:      # its old value is still to be read
                lines.append(f"{indent}const {real} t{n_tmp} = {w(i[0])};")
                parked.setdefault(read_at[dst], []).append((dst, f"t{n_tmp}"))
                n_tmp += 1
                continue
            lines.append(f"{indent}{dst} = {w(i[0])};")
            continue
        if op == ca.OP_CONST:
            rhs = literal(f.instruction_constant(k), prec)
        elif op == ca.OP_INPUT:
            rhs = inputs[i[0]][i[1]]
        elif op in _BIN:
            rhs = f"{w(i[0])} {_BIN[op]} {w(i[1])}"
        elif op == ca.OP_NEG:
            rhs = f"-{w(i[0])}"
        elif op == ca.OP_ASSIGN:
            rhs = w(i[0])
        elif op == ca.OP_SQ:
            rhs = f"{w(i[0])} * {w(i[0])}"
        elif op == ca.OP_TWICE:
            rhs = f"{w(i[0])} + {w(i[0])}"
        elif op == ca.OP_INV:
            rhs = f"{one} / {w(i[0])}"
        elif op in _FN1:
            rhs = f"{prec.fn(_FN1[op])}({w(i[0])})"
        elif op in (ca.OP_FMIN, ca.OP_FMAX):
            # A compare and select: libm's fminf/fmaxf are out-of-line calls through fpclassify
            # (~35 instructions each on a Cortex-M4). Identical for the finite values the API
            # admits (gimbal_ctrl_step rejects NaN/inf inputs before any kernel runs).
            cmp = "<" if op == ca.OP_FMIN else ">"
            rhs = f"({w(i[0])} {cmp} {w(i[1])}) ? {w(i[0])} : {w(i[1])}"
        elif op in _FN2:
            rhs = f"{prec.fn(_FN2[op])}({w(i[0])}, {w(i[1])})"
        elif op in _CMP:
            rhs = f"({w(i[0])} {_CMP[op]} {w(i[1])}) ? {one} : {zero}"
        elif op == ca.OP_NOT:
            rhs = f"({w(i[0])} == {zero}) ? {one} : {zero}"
        elif op == ca.OP_AND:
            rhs = f"({w(i[0])} != {zero} && {w(i[1])} != {zero}) ? {one} : {zero}"
        elif op == ca.OP_OR:
            rhs = f"({w(i[0])} != {zero} || {w(i[1])} != {zero}) ? {one} : {zero}"
        elif op == ca.OP_IF_ELSE_ZERO:
            rhs = f"({w(i[0])} != {zero}) ? {w(i[1])} : {zero}"
        elif op == ca.OP_SIGN:
            rhs = (f"({w(i[0])} > {zero}) ? {one} : (({w(i[0])} < {zero}) ? "
                   f"{literal(-1.0, prec)} : {zero})")
        else:
            names = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}
            raise NotImplementedError(f"{f.name()}: SX operation {names.get(op, op)} "
                                      "has no C spelling yet")
        if k not in dead:
            lines.append(f"{indent}{w(o[0])} = {rhs};")
            written.add(o[0])
        if in_place:
            holds = {v: r for v, r in holds.items() if v != o[0]}
            if op == ca.OP_INPUT:
                holds[o[0]] = rhs
            for dst, tmp in parked.pop(k, []):
                lines.append(f"{indent}{dst} = {tmp};")
    decl = [f"{indent}{real} " + ", ".join(f"w{i}" for i in sorted(written)) + ";"] if written else []
    return decl + lines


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
