"""Programs of a signal bank evaluated at many times at once, the same arithmetic as :func:`eval_signal`.

The ensemble engine evaluates the reference's programs for all of its lanes, and both engines for
all the stages of a DOP853 attempt, in one pass: each operation of a program is one loop over
the times (which LLVM vectorises), so the interpreter's dispatch is paid once per operation, not
once per time. Every value and rate is :func:`leaderfollower.signals.expressions.eval_signal`'s
to the last bit: both evaluators apply the same functions of dual numbers
(:func:`~leaderfollower.signals.expressions.dual_binary`, ``dual_unary``, ``spline_at``).
"""

from __future__ import annotations

import numpy as np
from numba import uint64

from leaderfollower._jit import jit
from leaderfollower.signals.expressions import (
    OP_ADD,
    OP_CONST,
    OP_COS,
    OP_DIV,
    OP_MUL,
    OP_NEG,
    OP_SIN,
    OP_SPLINE,
    OP_SQRT,
    OP_SUB,
    OP_TIME,
    dual_binary,
    dual_unary,
    spline_at,
)


@jit(inline=True)
def _wide(r: int, width: np.uint64) -> np.uint64:
    """Element offset of row ``r`` of a flat table whose rows are ``width`` long."""
    return uint64(r) * width


@jit(inline=True)
def _binary_rows(op, stack, va, da, vb, db, a_known, b_known, a, a_dot, b, b_dot, lo, hi) -> None:
    """:func:`dual_binary` over lanes ``lo .. hi-1``; ``op`` is a constant at every call site, so that
    the branches on it fold away and the loop vectorises."""
    if b_known:
        for k in range(uint64(lo), uint64(hi)):
            stack[va + k], stack[da + k] = dual_binary(op, stack[va + k], stack[da + k], b, b_dot)
    elif a_known:
        for k in range(uint64(lo), uint64(hi)):
            stack[va + k], stack[da + k] = dual_binary(op, a, a_dot, stack[vb + k], stack[db + k])
    else:
        for k in range(uint64(lo), uint64(hi)):
            stack[va + k], stack[da + k] = dual_binary(op, stack[va + k], stack[da + k], stack[vb + k], stack[db + k])


@jit(inline=True)
def _unary_rows(op, arg, consts, stack, va, da, lo, hi) -> None:
    """:func:`dual_unary` over lanes ``lo .. hi-1`` (``op`` constant at the vectorised call sites)."""
    for k in range(uint64(lo), uint64(hi)):
        stack[va + k], stack[da + k] = dual_unary(op, arg, stack[va + k], stack[da + k], consts)


@jit
def eval_signal_columns(
    ops, consts, start, index, t, lo, hi, breaks, coeffs, stack, known, out, row_value, row_rate, width
) -> None:
    """Program ``index`` of the signal bank at each lane's time ``t[k]``, with its exact derivative
    (dual numbers, as :func:`leaderfollower.signals.expressions.eval_signal`), into rows
    ``row_value`` and ``row_rate`` of ``out``. ``stack`` is a flat (2 * depth, width) workspace,
    and the rows of ``out`` are ``width`` long too: LANES for one evaluation of the lanes, more for
    several stages' times at once (:func:`leaderfollower.core.closedloop.reference_columns`).

    Values that are the same in every lane (constants, and what is computed from constants alone)
    stay scalars in ``known`` (flag, value, rate per stack level): no loop pushes them, and an
    operation with one of them reads one row, not two. The arithmetic is eval_signal's throughout.
    """
    sp = 0
    for q in range(start[index], start[index + 1]):
        op = ops[q, 0]
        arg = ops[q, 1]
        if op == OP_CONST:
            known[3 * sp], known[3 * sp + 1], known[3 * sp + 2] = 1.0, consts[arg], 0.0
            sp += 1
        elif op == OP_TIME or op == OP_SPLINE:
            known[3 * sp] = 0.0
            v0, d0 = _wide(2 * sp, width), _wide(2 * sp + 1, width)
            sp += 1
            if op == OP_TIME:
                for k in range(uint64(lo), uint64(hi)):
                    stack[v0 + k] = t[k]
                    stack[d0 + k] = 1.0
            else:
                for k in range(uint64(lo), uint64(hi)):
                    stack[v0 + k], stack[d0 + k] = spline_at(breaks, coeffs, arg, t[k])
        elif op <= OP_DIV:
            sp -= 1
            va, da = _wide(2 * sp - 2, width), _wide(2 * sp - 1, width)
            vb, db = _wide(2 * sp, width), _wide(2 * sp + 1, width)
            a_known, b_known = known[3 * sp - 3] != 0.0, known[3 * sp] != 0.0
            a, a_dot, b, b_dot = known[3 * sp - 2], known[3 * sp - 1], known[3 * sp + 1], known[3 * sp + 2]
            if a_known and b_known:
                known[3 * sp - 2], known[3 * sp - 1] = dual_binary(op, a, a_dot, b, b_dot)
            else:
                known[3 * sp - 3] = 0.0
                if op == OP_ADD:
                    _binary_rows(OP_ADD, stack, va, da, vb, db, a_known, b_known, a, a_dot, b, b_dot, lo, hi)
                elif op == OP_SUB:
                    _binary_rows(OP_SUB, stack, va, da, vb, db, a_known, b_known, a, a_dot, b, b_dot, lo, hi)
                elif op == OP_MUL:
                    _binary_rows(OP_MUL, stack, va, da, vb, db, a_known, b_known, a, a_dot, b, b_dot, lo, hi)
                else:
                    _binary_rows(OP_DIV, stack, va, da, vb, db, a_known, b_known, a, a_dot, b, b_dot, lo, hi)
        else:
            va, da = _wide(2 * sp - 2, width), _wide(2 * sp - 1, width)
            if known[3 * sp - 3] != 0.0:
                known[3 * sp - 2], known[3 * sp - 1] = dual_unary(op, arg, known[3 * sp - 2], known[3 * sp - 1], consts)
            elif op == OP_SIN:  # vectorised
                _unary_rows(OP_SIN, arg, consts, stack, va, da, lo, hi)
            elif op == OP_COS:
                _unary_rows(OP_COS, arg, consts, stack, va, da, lo, hi)
            elif op == OP_NEG:
                _unary_rows(OP_NEG, arg, consts, stack, va, da, lo, hi)
            elif op == OP_SQRT:
                _unary_rows(OP_SQRT, arg, consts, stack, va, da, lo, hi)
            else:  # the rarer functions: libm, one lane at a time
                _unary_rows(op, arg, consts, stack, va, da, lo, hi)
    o_value, o_rate = _wide(row_value, width), _wide(row_rate, width)
    if known[0] != 0.0:
        for k in range(uint64(lo), uint64(hi)):
            out[o_value + k] = known[1]
            out[o_rate + k] = known[2]
    else:
        for k in range(uint64(lo), uint64(hi)):
            out[o_value + k] = stack[k]
            out[o_rate + k] = stack[width + k]
