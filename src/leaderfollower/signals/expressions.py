"""Safe time-signal expressions with exact derivatives, evaluable inside Numba.

Users write signals such as ``"1 + 0.5*sin(0.2*t)"`` in a TOML file.  The text
is parsed with :mod:`ast` against a small whitelist (never ``eval``/``exec``),
compiled to a postfix stack-machine :class:`Program`, and evaluated in
nopython code with forward-mode dual numbers, so every signal comes with its
exact time derivative.  Tabulated signals are piecewise cubics (the layout of
``scipy.interpolate.CubicSpline``).  Several programs plus one table are
packed into a :class:`SignalBank` of fixed-type arrays for compiled callers.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from leaderfollower._jit import jit
from leaderfollower.signals.trig import sincos

__all__ = [
    "MAX_DEPTH",
    "MAX_EXPONENT",
    "MAX_LENGTH",
    "OP_ABS",
    "OP_ADD",
    "OP_CONST",
    "OP_COS",
    "OP_DIV",
    "OP_EXP",
    "OP_LOG",
    "OP_MUL",
    "OP_NEG",
    "OP_POW",
    "OP_SIN",
    "OP_SPLINE",
    "OP_SQRT",
    "OP_SUB",
    "OP_TAN",
    "OP_TANH",
    "OP_TIME",
    "ExpressionError",
    "Program",
    "SignalBank",
    "compile_expression",
    "eval_signal",
    "evaluate_bank",
    "evaluate_program",
    "pack_signals",
    "spline_program",
]

# Opcodes (column 0 of ``ops``); column 1 is the argument.
OP_CONST = 0  # push consts[arg]
OP_TIME = 1  # push t
OP_ADD = 2
OP_SUB = 3
OP_MUL = 4
OP_DIV = 5
OP_POW = 6  # top ** consts[arg]
OP_NEG = 7
OP_SIN = 8
OP_COS = 9
OP_TAN = 10
OP_EXP = 11
OP_LOG = 12
OP_SQRT = 13
OP_TANH = 14
OP_ABS = 15
OP_SPLINE = 16  # push table column ``arg`` at t
_N_OPCODES = 17

MAX_LENGTH = 500  # characters of expression text
MAX_DEPTH = 40  # nesting of operations (see compile_expression)
MAX_EXPONENT = 64.0  # largest |c| in ``x ** c``

_FUNCTIONS = {
    "sin": OP_SIN,
    "cos": OP_COS,
    "tan": OP_TAN,
    "exp": OP_EXP,
    "log": OP_LOG,
    "sqrt": OP_SQRT,
    "tanh": OP_TANH,
    "abs": OP_ABS,
}
_FUNC_LIST = ", ".join(_FUNCTIONS)
_CONSTANTS = {"pi": math.pi, "e": math.e}
_BINOPS = {ast.Add: OP_ADD, ast.Sub: OP_SUB, ast.Mult: OP_MUL, ast.Div: OP_DIV}
# Left-associative chains of one precedence level count as one nesting level.
_PRECEDENCE = {OP_ADD: 1, OP_SUB: 1, OP_MUL: 2, OP_DIV: 2}
_OP_SYMBOLS = {
    ast.FloorDiv: "//",
    ast.Mod: "%",
    ast.MatMult: "@",
    ast.LShift: "<<",
    ast.RShift: ">>",
    ast.BitOr: "|",
    ast.BitXor: "^",
    ast.BitAnd: "&",
    ast.Invert: "~",
    ast.Not: "not",
}
_NODE_NAMES = {
    ast.Attribute: "attribute access is",
    ast.Subscript: "subscripts are",
    ast.Lambda: "lambda is",
    ast.IfExp: "conditional expressions are",
    ast.Compare: "comparisons are",
    ast.BoolOp: "boolean operators are",
    ast.ListComp: "comprehensions are",
    ast.SetComp: "comprehensions are",
    ast.DictComp: "comprehensions are",
    ast.GeneratorExp: "comprehensions are",
    ast.List: "lists are",
    ast.Tuple: "tuples are",
    ast.Set: "sets are",
    ast.Dict: "dicts are",
    ast.NamedExpr: "assignment expressions are",
    ast.JoinedStr: "f-strings are",
    ast.Starred: "starred expressions are",
    ast.Await: "await is",
    ast.Yield: "yield is",
    ast.YieldFrom: "yield is",
    ast.Slice: "slices are",
}
_ALLOWED = f"allowed: numbers, t, pi, e, + - * / **, {_FUNC_LIST}"


class ExpressionError(ValueError):
    """A signal expression is malformed or uses something not allowed."""


@dataclass(frozen=True, eq=False)
class Program:
    """A compiled signal: postfix ``ops`` (K, 2) int64 of (opcode, argument),
    its constants, and the stack depth needed to run it."""

    text: str
    ops: np.ndarray
    consts: np.ndarray
    depth: int


@dataclass(frozen=True, eq=False)
class SignalBank:
    """Several programs and one piecewise-cubic table packed for compiled code.

    Program ``s`` is ``ops[start[s]:start[s+1]]`` (constant indices refer to
    the shared ``consts``).  ``breaks``/``coeffs`` follow CubicSpline's ``x``
    and ``c`` (``coeffs`` always 3-D: (4, B-1, ncols)).
    """

    ops: np.ndarray
    consts: np.ndarray
    start: np.ndarray
    depth: int
    breaks: np.ndarray
    coeffs: np.ndarray

    @property
    def n_signals(self) -> int:
        """Number of packed programs."""
        return int(self.start.shape[0]) - 1

    def new_stack(self) -> np.ndarray:
        """A fresh float64 workspace of shape (depth, 2) for :func:`eval_signal`."""
        return np.zeros((self.depth, 2), dtype=np.float64)


# --------------------------------------------------------------------------
# Parsing and compilation
# --------------------------------------------------------------------------


def _numeric_value(node: ast.expr) -> float | None:
    """The float value of a numeric literal node, or None if it is not one."""
    if not isinstance(node, ast.Constant):
        return None
    value = node.value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        if isinstance(value, bool):
            kind = "booleans are"
        elif isinstance(value, complex):
            kind = "complex numbers are"
        elif isinstance(value, (str, bytes)):
            kind = "strings are"
        else:
            kind = f"{value!r} is"
        raise ExpressionError(f"{kind} not allowed (only real numbers)")
    try:
        number = float(value)
    except OverflowError:
        number = math.inf
    if not math.isfinite(number):
        raise ExpressionError("constant is too large (must be a finite number)")
    return number


class _Compiler:
    """Whitelisting AST walker that emits postfix code."""

    def __init__(self) -> None:
        self.ops: list[tuple[int, int]] = []
        self.consts: list[float] = []
        self._const_index: dict[str, int] = {}

    def const(self, value: float) -> int:
        key = float(value).hex()  # distinguishes 0.0 from -0.0
        if key not in self._const_index:
            self._const_index[key] = len(self.consts)
            self.consts.append(float(value))
        return self._const_index[key]

    @staticmethod
    def _enter(level: int) -> int:
        level += 1
        if level > MAX_DEPTH:
            raise ExpressionError(f"expression is nested too deeply (at most {MAX_DEPTH} levels)")
        return level

    def emit(self, node: ast.expr, level: int) -> None:
        if isinstance(node, ast.Constant):
            value = _numeric_value(node)
            self.ops.append((OP_CONST, self.const(value)))
        elif isinstance(node, ast.Name):
            self._name(node.id)
        elif isinstance(node, ast.UnaryOp):
            self._unary(node, level)
        elif isinstance(node, ast.BinOp):
            self._binop(node, level)
        elif isinstance(node, ast.Call):
            self._call(node, level)
        else:
            what = _NODE_NAMES.get(type(node), f"{type(node).__name__} is")
            raise ExpressionError(f"{what} not allowed ({_ALLOWED})")

    def _name(self, name: str) -> None:
        if name == "t":
            self.ops.append((OP_TIME, 0))
        elif name in _CONSTANTS:
            self.ops.append((OP_CONST, self.const(_CONSTANTS[name])))
        elif name in _FUNCTIONS:
            raise ExpressionError(f"function '{name}' must be called, e.g. {name}(t)")
        else:
            raise ExpressionError(f"name '{name}' is not allowed (use t, pi, e)")

    def _unary(self, node: ast.UnaryOp, level: int) -> None:
        if not isinstance(node.op, (ast.UAdd, ast.USub)):
            symbol = _OP_SYMBOLS.get(type(node.op), type(node.op).__name__)
            raise ExpressionError(f"operator '{symbol}' is not allowed (allowed: + - * / **)")
        level = self._enter(level)
        negate = isinstance(node.op, ast.USub)
        if isinstance(node.operand, ast.Constant):  # fold signed literals
            value = _numeric_value(node.operand)
            self.ops.append((OP_CONST, self.const(-value if negate else value)))
            return
        self.emit(node.operand, level)
        if negate:
            self.ops.append((OP_NEG, 0))

    @staticmethod
    def _binop_code(op: ast.operator) -> int:
        if isinstance(op, ast.Pow):
            return OP_POW
        code = _BINOPS.get(type(op))
        if code is None:
            symbol = _OP_SYMBOLS.get(type(op), type(op).__name__)
            raise ExpressionError(f"operator '{symbol}' is not allowed (allowed: + - * / **)")
        return code

    def _binop(self, node: ast.BinOp, level: int) -> None:
        code = self._binop_code(node.op)
        level = self._enter(level)
        if code == OP_POW:
            exponent = self._exponent(node.right)
            self.emit(node.left, level)
            self.ops.append((OP_POW, self.const(exponent)))
            return
        # Walk the left spine of a same-precedence chain (t+t+t+...) without
        # recursion, so long sums and products cost one nesting level.
        spine = [node]
        left = node.left
        while isinstance(left, ast.BinOp) and _PRECEDENCE.get(self._binop_code(left.op)) == _PRECEDENCE[code]:
            spine.append(left)
            left = left.left
        self.emit(left, level)
        for item in reversed(spine):
            self.emit(item.right, level)
            self.ops.append((self._binop_code(item.op), 0))

    @staticmethod
    def _exponent(node: ast.expr) -> float:
        sign = 1.0
        inner = node
        if isinstance(inner, ast.UnaryOp) and isinstance(inner.op, (ast.UAdd, ast.USub)):
            sign = -1.0 if isinstance(inner.op, ast.USub) else 1.0
            inner = inner.operand
        value = _numeric_value(inner)
        if value is None:
            raise ExpressionError("exponent of ** must be a number, e.g. t**2, t**-0.5")
        value *= sign
        if abs(value) > MAX_EXPONENT:
            raise ExpressionError(f"exponent {value:g} is too large (|exponent| must be at most {MAX_EXPONENT:g})")
        return value

    def _call(self, node: ast.Call, level: int) -> None:
        if not isinstance(node.func, ast.Name):
            raise ExpressionError(f"only direct calls are allowed ({_FUNC_LIST})")
        name = node.func.id
        if name not in _FUNCTIONS:
            raise ExpressionError(f"function '{name}' is not allowed (allowed: {_FUNC_LIST})")
        if node.keywords:
            raise ExpressionError(f"keyword arguments are not allowed: use {name}(...)")
        if any(isinstance(arg, ast.Starred) for arg in node.args):
            raise ExpressionError(f"starred arguments are not allowed: use {name}(...)")
        if len(node.args) != 1:
            raise ExpressionError(f"function '{name}' takes exactly one argument")
        level = self._enter(level)
        self.emit(node.args[0], level)
        self.ops.append((_FUNCTIONS[name], 0))


def _stack_depth(ops: np.ndarray, n_consts: int) -> int:
    """Validate postfix code and return the maximum stack height it reaches."""
    height = 0
    depth = 0
    for opcode, arg in ops.tolist():
        if opcode in (OP_CONST, OP_TIME, OP_SPLINE):
            if opcode == OP_CONST and not 0 <= arg < n_consts:
                raise ValueError(f"constant index {arg} out of range")
            height += 1
        elif OP_ADD <= opcode <= OP_DIV:
            height -= 1
        elif OP_POW <= opcode < _N_OPCODES:
            if opcode == OP_POW and not 0 <= arg < n_consts:
                raise ValueError(f"constant index {arg} out of range")
        else:
            raise ValueError(f"unknown opcode {opcode}")
        if height < 1:
            raise ValueError("program pops more than it pushes")
        depth = max(depth, height)
    if height != 1:
        raise ValueError("program must leave exactly one value on the stack")
    return depth


def _readonly(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


def compile_expression(text: str) -> Program:
    """Parse ``text`` (a function of ``t``) against the whitelist and compile it.

    Nesting depth counts enclosing operations (calls, unary and binary
    operators); a left-associative chain such as ``a + b - c + d`` counts as
    one level, so long polynomials are fine.  Raises :class:`ExpressionError`
    with a one-line message on anything not allowed.  A plain real number
    (e.g. a TOML float) is accepted and treated as a constant signal.
    """
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        text = repr(float(text))
    if not isinstance(text, str):
        raise ExpressionError(f"expression must be a string, not {type(text).__name__}")
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"expression is too long ({len(text)} characters, at most {MAX_LENGTH})")
    if not text.strip():
        raise ExpressionError("expression is empty")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        detail = " ".join(str(exc.msg).split())
        raise ExpressionError(f"not a valid expression: {detail}") from None
    except (ValueError, RecursionError, MemoryError) as exc:
        detail = " ".join(str(exc).split()) or type(exc).__name__
        raise ExpressionError(f"not a valid expression: {detail}") from None
    compiler = _Compiler()
    compiler.emit(tree.body, 0)
    ops = np.array(compiler.ops, dtype=np.int64).reshape(-1, 2)
    consts = np.array(compiler.consts, dtype=np.float64)
    depth = _stack_depth(ops, consts.shape[0])
    return Program(text=text, ops=_readonly(ops), consts=_readonly(consts), depth=depth)


def spline_program(column: int) -> Program:
    """A program that pushes column ``column`` of the bank's piecewise cubic."""
    column = int(column)
    if column < 0:
        raise ValueError(f"table column must be >= 0, got {column}")
    ops = np.array([[OP_SPLINE, column]], dtype=np.int64)
    consts = np.zeros(0, dtype=np.float64)
    return Program(
        text=f"<table column {column}>",
        ops=_readonly(ops),
        consts=_readonly(consts),
        depth=1,
    )


def _check_table(breaks: np.ndarray | None, coeffs: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, bool]:
    """Validate (or default) the piecewise-cubic table."""
    if breaks is None and coeffs is None:
        return np.array([0.0, 1.0]), np.zeros((4, 1, 1)), False
    if breaks is None or coeffs is None:
        raise ValueError("give both breaks and coeffs, or neither")
    breaks = np.array(breaks, dtype=np.float64, order="C")
    coeffs = np.array(coeffs, dtype=np.float64, order="C")
    if breaks.ndim != 1 or breaks.shape[0] < 2:
        raise ValueError("breaks must be 1-D with at least 2 points")
    if not np.all(np.isfinite(breaks)) or not np.all(np.diff(breaks) > 0):
        raise ValueError("breaks must be finite and strictly increasing")
    if coeffs.ndim == 2:  # CubicSpline of 1-D data
        coeffs = coeffs[:, :, np.newaxis].copy()
    if coeffs.ndim != 3 or coeffs.shape[:2] != (4, breaks.shape[0] - 1):
        raise ValueError(f"coeffs must have shape (4, {breaks.shape[0] - 1}, ncols), got {coeffs.shape}")
    if coeffs.shape[2] < 1:
        raise ValueError("coeffs must have at least one column")
    if not np.all(np.isfinite(coeffs)):
        raise ValueError("coeffs must be finite")
    return breaks, coeffs, True


def pack_signals(
    programs: Sequence[Program],
    breaks: np.ndarray | None = None,
    coeffs: np.ndarray | None = None,
) -> SignalBank:
    """Concatenate programs (remapping constant indices) with one cubic table.

    Without a table, ``breaks = [0, 1]`` and ``coeffs = zeros((4, 1, 1))`` so
    the arrays keep fixed dtypes and ndims; programs using a table column are
    then rejected.  Programs are re-validated, so hand-made ones are safe.
    """
    breaks, coeffs, has_table = _check_table(breaks, coeffs)
    ncols = coeffs.shape[2]
    all_ops: list[np.ndarray] = []
    all_consts: list[np.ndarray] = []
    start = [0]
    n_consts = 0
    depth = 1
    for index, program in enumerate(programs):
        ops = np.array(program.ops, dtype=np.int64).reshape(-1, 2)
        consts = np.array(program.consts, dtype=np.float64).reshape(-1)
        try:
            depth = max(depth, _stack_depth(ops, consts.shape[0]))
        except ValueError as exc:
            raise ValueError(f"program {index} ({program.text!r}): {exc}") from None
        spline = ops[:, 0] == OP_SPLINE
        for column in ops[spline, 1].tolist():
            if not has_table:
                raise ValueError(
                    f"program {index} ({program.text!r}) uses table column {column} but no table was given"
                )
            if not 0 <= column < ncols:
                raise ValueError(
                    f"program {index} ({program.text!r}) uses table column "
                    f"{column}, but the table has {ncols} column(s)"
                )
        uses_const = (ops[:, 0] == OP_CONST) | (ops[:, 0] == OP_POW)
        ops[uses_const, 1] += n_consts
        all_ops.append(ops)
        all_consts.append(consts)
        n_consts += consts.shape[0]
        start.append(start[-1] + ops.shape[0])
    return SignalBank(
        ops=np.ascontiguousarray(np.concatenate(all_ops) if all_ops else np.zeros((0, 2)), dtype=np.int64),
        consts=np.ascontiguousarray(
            np.concatenate(all_consts) if all_consts else np.zeros(0),
            dtype=np.float64,
        ),
        start=np.array(start, dtype=np.int64),
        depth=depth,
        breaks=breaks,
        coeffs=coeffs,
    )


# --------------------------------------------------------------------------
# Compiled evaluation
# --------------------------------------------------------------------------


@jit(inline=True)
def dual_binary(op: int, a: float, a_dot: float, b: float, b_dot: float) -> tuple[float, float]:
    """A binary operation (OP_ADD ... OP_DIV) on the dual numbers ``(a, ȧ)`` and ``(b, ḃ)``:
    (value, rate). The one arithmetic of :func:`eval_signal` and of the signal columns
    (:mod:`leaderfollower.signals.columns`), which both engines' steps depend on to the bit."""
    if op == OP_ADD:
        return a + b, a_dot + b_dot
    if op == OP_SUB:
        return a - b, a_dot - b_dot
    if op == OP_MUL:
        return a * b, a_dot * b + a * b_dot
    return a / b, (a_dot * b - a * b_dot) / (b * b)


@jit(inline=True)
def dual_unary(op: int, arg: int, a: float, a_dot: float, consts) -> tuple[float, float]:
    """A function of the dual number ``(a, ȧ)`` (``arg`` indexes ``consts`` for OP_POW's
    exponent): (value, rate), as :func:`dual_binary` shared by both evaluators."""
    if op == OP_SIN:
        s, c = sincos(a)
        return s, c * a_dot
    if op == OP_COS:
        s, c = sincos(a)
        return c, -s * a_dot
    if op == OP_NEG:
        return -a, -a_dot
    if op == OP_SQRT:
        value = np.sqrt(a)
        return value, a_dot / (2.0 * value)
    if op == OP_POW:
        c = consts[arg]
        value = a**c
        return value, 0.0 if c == 0.0 else c * a ** (c - 1.0) * a_dot
    if op == OP_TAN:
        cosine = np.cos(a)
        return np.tan(a), a_dot / (cosine * cosine)
    if op == OP_EXP:
        value = np.exp(a)
        return value, value * a_dot
    if op == OP_LOG:
        return np.log(a), a_dot / a
    if op == OP_TANH:
        value = np.tanh(a)
        return value, (1.0 - value * value) * a_dot
    if op == OP_ABS:
        return abs(a), np.sign(a) * a_dot
    return np.nan, np.nan  # unreachable: pack_signals validates every opcode; no raise keeps callers refcount-free


@jit(inline=True)
def spline_at(breaks, coeffs, column: int, t: float) -> tuple[float, float]:
    """Column ``column`` of a cubic-spline table at ``t`` (clamped to its end pieces): (value, rate)."""
    j = np.searchsorted(breaks, t, side="right") - 1
    last = breaks.shape[0] - 2
    j = 0 if j < 0 else (last if j > last else j)
    dx = t - breaks[j]
    c0, c1, c2, c3 = coeffs[0, j, column], coeffs[1, j, column], coeffs[2, j, column], coeffs[3, j, column]
    return ((c0 * dx + c1) * dx + c2) * dx + c3, (3.0 * c0 * dx + 2.0 * c1) * dx + c2


@jit(inline=True)
def eval_signal(ops, consts, start, index, t, breaks, coeffs, stack):
    """(value, d value/dt) of program ``index`` of a bank at time ``t``.

    Forward-mode dual numbers; ``stack`` is a float64 (depth, 2) workspace so
    nothing is allocated.  No bounds checks: pass arrays of one
    :class:`SignalBank` and a stack of at least ``bank.depth`` rows.  IEEE
    semantics (division by zero gives inf/nan, never an exception) in a
    caller compiled with ``error_model="numpy"``: the body is inlined into its
    caller, because a call that may raise keeps Numba from pruning the
    caller's reference counting (22 atomic increments and as many decrements
    per vector-field evaluation, half of its cost).
    """
    sp = 0
    for k in range(start[index], start[index + 1]):
        op = ops[k, 0]
        arg = ops[k, 1]
        if op == OP_CONST:
            stack[sp, 0] = consts[arg]
            stack[sp, 1] = 0.0
            sp += 1
        elif op == OP_TIME:
            stack[sp, 0] = t
            stack[sp, 1] = 1.0
            sp += 1
        elif op == OP_SPLINE:
            stack[sp, 0], stack[sp, 1] = spline_at(breaks, coeffs, arg, t)
            sp += 1
        elif op <= OP_DIV:
            sp -= 1
            stack[sp - 1, 0], stack[sp - 1, 1] = dual_binary(
                op, stack[sp - 1, 0], stack[sp - 1, 1], stack[sp, 0], stack[sp, 1]
            )
        else:
            stack[sp - 1, 0], stack[sp - 1, 1] = dual_unary(op, arg, stack[sp - 1, 0], stack[sp - 1, 1], consts)
    return stack[0, 0], stack[0, 1]


@jit
def _eval_many(ops, consts, start, index, ts, breaks, coeffs, stack, values, derivs):
    """Loop :func:`eval_signal` over a 1-D array of times."""
    for i in range(ts.shape[0]):
        values[i], derivs[i] = eval_signal(ops, consts, start, index, ts[i], breaks, coeffs, stack)


def evaluate_bank(bank: SignalBank, index: int, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Value and time derivative of signal ``index`` of ``bank`` at ``t``.

    Returns two float64 arrays of the shape of ``t`` (0-d for a scalar).
    """
    index = int(index)
    if not 0 <= index < bank.n_signals:
        raise IndexError(f"signal index {index} out of range for {bank.n_signals}")
    ts = np.asarray(t, dtype=np.float64)
    flat = np.ascontiguousarray(ts.reshape(-1))
    values = np.empty_like(flat)
    derivs = np.empty_like(flat)
    _eval_many(
        bank.ops,
        bank.consts,
        bank.start,
        index,
        flat,
        bank.breaks,
        bank.coeffs,
        bank.new_stack(),
        values,
        derivs,
    )
    return values.reshape(ts.shape), derivs.reshape(ts.shape)


def evaluate_program(
    program: Program,
    t: float | np.ndarray,
    breaks: np.ndarray | None = None,
    coeffs: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Value and time derivative of one program at ``t`` (for Python callers)."""
    return evaluate_bank(pack_signals([program], breaks, coeffs), 0, t)
