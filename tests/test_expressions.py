"""Tests for leaderfollower.signals.expressions: safe parsing, exact derivatives, splines."""

import math

import numba
import numpy as np
import pytest
from scipy.interpolate import CubicSpline, PPoly

from leaderfollower.signals.expressions import (
    MAX_DEPTH,
    OP_CONST,
    OP_POW,
    OP_SPLINE,
    OP_TIME,
    ExpressionError,
    Program,
    SignalBank,
    compile_expression,
    eval_signal,
    evaluate_bank,
    evaluate_program,
    pack_signals,
    spline_program,
)

# Grid on [0.05, 9.95] without the kink of abs(t-2) and far below the pole of
# tan(0.1*t) at t = 5*pi ~ 15.7.
T = np.linspace(0.05, 9.95, 67)
T = T[np.abs(T - 2.0) > 0.01]

# (text, value, hand-derived derivative), written independently with numpy.
CASES = [
    (
        "1 + 0.5*sin(0.2*t)",
        lambda t: 1 + 0.5 * np.sin(0.2 * t),
        lambda t: 0.1 * np.cos(0.2 * t),
    ),
    ("20*sin(0.5*t)", lambda t: 20 * np.sin(0.5 * t), lambda t: 10 * np.cos(0.5 * t)),
    (
        "exp(-t)*cos(3*t)",
        lambda t: np.exp(-t) * np.cos(3 * t),
        lambda t: -np.exp(-t) * np.cos(3 * t) - 3 * np.exp(-t) * np.sin(3 * t),
    ),
    (
        "sqrt(1+100*t)**-1",
        lambda t: (1 + 100 * t) ** -0.5,
        lambda t: -50 * (1 + 100 * t) ** -1.5,
    ),
    ("t**3 - 2*t**2", lambda t: t**3 - 2 * t**2, lambda t: 3 * t**2 - 4 * t),
    ("log(1+t**2)", lambda t: np.log(1 + t**2), lambda t: 2 * t / (1 + t**2)),
    ("tanh(t-3)", lambda t: np.tanh(t - 3), lambda t: 1 / np.cosh(t - 3) ** 2),
    ("abs(t-2)", lambda t: np.abs(t - 2), lambda t: np.where(t > 2, 1.0, -1.0)),
    ("tan(0.1*t)", lambda t: np.tan(0.1 * t), lambda t: 0.1 / np.cos(0.1 * t) ** 2),
    ("1/(1+t)", lambda t: 1 / (1 + t), lambda t: -1 / (1 + t) ** 2),
    (
        "t/(2+sin(t))",
        lambda t: t / (2 + np.sin(t)),
        lambda t: (2 + np.sin(t) - t * np.cos(t)) / (2 + np.sin(t)) ** 2,
    ),
    ("2*t**2.5", lambda t: 2 * t**2.5, lambda t: 5 * t**1.5),
    ("t**-2", lambda t: t**-2.0, lambda t: -2 * t**-3.0),
    (
        "pi*e*t",
        lambda t: math.pi * math.e * t,
        lambda t: np.full_like(t, math.pi * math.e),
    ),
    ("-cos(t) + +t - -1", lambda t: -np.cos(t) + t + 1, lambda t: np.sin(t) + 1),
    ("3.5", lambda t: np.full_like(t, 3.5), lambda t: np.zeros_like(t)),
    (
        "exp(sin(t))*sqrt(t)",
        lambda t: np.exp(np.sin(t)) * np.sqrt(t),
        lambda t: np.exp(np.sin(t)) * (np.cos(t) * np.sqrt(t) + 0.5 / np.sqrt(t)),
    ),
]


@pytest.mark.parametrize(("text", "f", "df"), CASES, ids=[c[0] for c in CASES])
def test_value_and_derivative_match_hand_formulas(text, f, df):
    value, deriv = evaluate_program(compile_expression(text), T)
    np.testing.assert_allclose(value, f(T), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(deriv, df(T), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(("text", "f", "df"), CASES, ids=[c[0] for c in CASES])
def test_derivative_matches_central_difference(text, f, df):
    # Central difference error ~ h**2/6*|f'''| (<= 1e-12*|f'''|, f''' is at
    # most a few hundred on T) plus rounding ~ eps*|f|/h (~2e-10*|f|, |f| <=
    # ~1e3), so 1e-6 absolute + relative is loose enough yet still catches any
    # wrong derivative rule.  h keeps t +- h on one side of the kink in abs.
    h = 1e-6
    program = compile_expression(text)
    _, deriv = evaluate_program(program, T)
    plus, _ = evaluate_program(program, T + h)
    minus, _ = evaluate_program(program, T - h)
    np.testing.assert_allclose(deriv, (plus - minus) / (2 * h), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize(
    ("text", "t", "value", "deriv"),
    [
        ("2**-1*4", 0.0, 2**-1 * 4, 0.0),  # (2**-1)*4 = 2, as in Python
        ("-t**2", 3.0, -9.0, -6.0),  # -(t**2), not (-t)**2
        ("-2**2", 0.0, -4.0, 0.0),
        ("2*t**2", 3.0, 18.0, 12.0),  # ** before *
        ("1 - t - t", 1.0, -1.0, -2.0),  # left-assoc: (1-t)-t
        ("8 / t / 2", 2.0, 2.0, -1.0),  # (8/t)/2 = 4/t
        ("1/2", 0.0, 0.5, 0.0),  # true division
        ("(1 + t)*2", 1.0, 4.0, 2.0),
        ("t**0", 0.0, 1.0, 0.0),  # 0**0 = 1, derivative exactly 0
        ("t**1", 0.0, 0.0, 1.0),
        ("1_000 + 1e-3*t", 2.0, 1000.002, 1e-3),
    ],
)
def test_precedence_and_special_values(text, t, value, deriv):
    v, d = evaluate_program(compile_expression(text), t)
    assert v.shape == () and d.shape == ()
    assert v == pytest.approx(value, rel=1e-15, abs=0)
    assert d == pytest.approx(deriv, rel=1e-15, abs=0)


def test_division_by_zero_is_ieee_not_an_exception():
    v, d = evaluate_program(compile_expression("1/t"), 0.0)
    assert np.isinf(v) and np.isinf(d)
    v, _ = evaluate_program(compile_expression("log(t)"), -1.0)
    assert np.isnan(v)


def test_program_fields_and_stack_depth():
    p = compile_expression("1 + 0.5*sin(0.2*t)")
    assert isinstance(p, Program)
    assert p.text == "1 + 0.5*sin(0.2*t)"
    assert p.ops.dtype == np.int64 and p.ops.ndim == 2 and p.ops.shape[1] == 2
    assert p.consts.dtype == np.float64
    assert sorted(p.consts.tolist()) == [0.2, 0.5, 1.0]
    assert p.depth == 4  # 1, 0.5, 0.2, t on the stack before the first *
    assert compile_expression("t + t + t + t").depth == 2
    assert compile_expression("t + (t + (t + t))").depth == 4
    pw = compile_expression("t**-2")
    assert pw.ops.tolist() == [[OP_TIME, 0], [OP_POW, 0]]
    assert pw.consts.tolist() == [-2.0]
    assert compile_expression("pi").ops.tolist() == [[OP_CONST, 0]]
    assert compile_expression("pi").consts[0] == math.pi


def test_numbers_accepted_as_constant_signals():
    v, d = evaluate_program(compile_expression(2.5), np.array([0.0, 7.0]))
    np.testing.assert_array_equal(v, [2.5, 2.5])
    np.testing.assert_array_equal(d, [0.0, 0.0])


def test_long_sums_are_not_deep():
    text = "+".join(["t"] * 200)  # 399 characters, a left-associative chain
    v, d = evaluate_program(compile_expression(text), 1.5)
    assert v == pytest.approx(300.0) and d == pytest.approx(200.0)


def test_nesting_limit_boundary():
    ok = "sin(" * MAX_DEPTH + "t" + ")" * MAX_DEPTH
    v, d = evaluate_program(compile_expression(ok), 0.3)
    x, dx = 0.3, 1.0
    for _ in range(MAX_DEPTH):
        x, dx = math.sin(x), math.cos(x) * dx
    assert v == pytest.approx(x, rel=1e-14) and d == pytest.approx(dx, rel=1e-14)
    too_deep = "sin(" * (MAX_DEPTH + 1) + "t" + ")" * (MAX_DEPTH + 1)
    with pytest.raises(ExpressionError, match="nested too deeply"):
        compile_expression(too_deep)


def test_redundant_parentheses_are_not_nesting():
    v, d = evaluate_program(compile_expression("(" * 60 + "t" + ")" * 60), 2.0)
    assert (v, d) == (2.0, 1.0)


def test_evaluate_preserves_shape():
    t = np.linspace(0, 1, 6).reshape(2, 3)
    v, d = evaluate_program(compile_expression("t**2"), t)
    assert v.shape == (2, 3) and d.shape == (2, 3)
    np.testing.assert_allclose(d, 2 * t)


# ---------------------------------------------------------------- splines

X = np.array([0.0, 0.3, 1.0, 1.7, 2.5, 3.2, 4.0, 5.0])
Y = np.column_stack([np.sin(X), X**2 - X, np.exp(-X)])
TS = np.concatenate([np.linspace(-1.0, 6.0, 141), X])  # beyond both ends, and the breaks


@pytest.mark.parametrize("column", [0, 1, 2])
def test_spline_matches_scipy_including_extrapolation(column):
    cs = CubicSpline(X, Y)
    v, d = evaluate_program(spline_program(column), TS, cs.x, cs.c)
    np.testing.assert_allclose(v, cs(TS)[:, column], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(d, cs(TS, 1)[:, column], rtol=1e-12, atol=1e-12)


def test_spline_from_one_dimensional_data():
    cs = CubicSpline(X, np.cos(X), bc_type="natural")
    assert cs.c.ndim == 2
    v, d = evaluate_program(spline_program(0), TS, cs.x, cs.c)
    np.testing.assert_allclose(v, cs(TS), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(d, cs(TS, 1), rtol=1e-12, atol=1e-12)


def test_discontinuous_piecewise_cubic_is_right_continuous_like_ppoly():
    # Random coefficients make a piecewise cubic that jumps at every break;
    # at a break, scipy (and we) use the polynomial starting there.
    rng = np.random.default_rng(7)
    c = rng.normal(size=(4, X.size - 1, 2))
    pp = PPoly(c, X)
    v, d = evaluate_program(spline_program(1), TS, X, c)
    np.testing.assert_allclose(v, pp(TS)[:, 1], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(d, pp(TS, 1)[:, 1], rtol=1e-12, atol=1e-12)


def test_spline_program_fields():
    p = spline_program(3)
    assert p.ops.tolist() == [[OP_SPLINE, 3]]
    assert p.depth == 1 and p.text == "<table column 3>"
    assert p.consts.shape == (0,) and p.consts.dtype == np.float64


def test_spline_column_out_of_range_or_missing_table():
    cs = CubicSpline(X, Y)
    with pytest.raises(ValueError, match="column 3"):
        pack_signals([spline_program(3)], cs.x, cs.c)
    with pytest.raises(ValueError, match="no table"):
        pack_signals([spline_program(0)])
    with pytest.raises(ValueError):
        spline_program(-1)
    with pytest.raises(ValueError, match="both"):
        pack_signals([compile_expression("t")], cs.x, None)
    with pytest.raises(ValueError, match="shape"):
        pack_signals([compile_expression("t")], cs.x, cs.c[:, 1:, :])
    with pytest.raises(ValueError, match="increasing"):
        pack_signals([compile_expression("t")], cs.x[::-1], cs.c)


# ---------------------------------------------------------------- packing


def test_pack_signals_evaluates_each_program():
    cs = CubicSpline(X, Y)
    texts = ["3 + t", "5*t", "exp(-t)*cos(3*t)", None, "2*t**2 - 7", None]
    programs = [
        compile_expression(s) if s else spline_program(c) for s, c in zip(texts, [0, 0, 0, 2, 0, 0], strict=True)
    ]
    bank = pack_signals(programs, cs.x, cs.c)
    assert isinstance(bank, SignalBank)
    assert bank.n_signals == len(programs)
    assert bank.ops.dtype == np.int64 and bank.ops.shape[1] == 2
    assert bank.start.dtype == np.int64 and bank.start.shape == (len(programs) + 1,)
    assert bank.consts.dtype == np.float64
    assert bank.coeffs.shape == (4, X.size - 1, 3)
    assert bank.depth == max(p.depth for p in programs)

    expected = [
        (lambda t: 3 + t, lambda t: 1.0),
        (lambda t: 5 * t, lambda t: 5.0),
        (
            lambda t: math.exp(-t) * math.cos(3 * t),
            lambda t: -math.exp(-t) * (math.cos(3 * t) + 3 * math.sin(3 * t)),
        ),
        (lambda t: float(cs(t)[2]), lambda t: float(cs(t, 1)[2])),
        (lambda t: 2 * t**2 - 7, lambda t: 4 * t),
        (lambda t: float(cs(t)[0]), lambda t: float(cs(t, 1)[0])),
    ]
    stack = bank.new_stack()
    for t in [-0.5, 0.0, 1.3, 4.9, 7.0]:
        for index, (f, df) in enumerate(expected):
            v, d = eval_signal(
                bank.ops,
                bank.consts,
                bank.start,
                index,
                t,
                bank.breaks,
                bank.coeffs,
                stack,
            )
            assert v == pytest.approx(f(t), rel=1e-12, abs=1e-12)
            assert d == pytest.approx(df(t), rel=1e-12, abs=1e-12)
    v, d = evaluate_bank(bank, 1, np.array([1.0, 2.0]))
    np.testing.assert_allclose(v, [5.0, 10.0])
    with pytest.raises(IndexError):
        evaluate_bank(bank, len(programs), 0.0)


def test_pack_signals_default_table_has_fixed_types():
    bank = pack_signals([compile_expression("t")])
    assert bank.breaks.dtype == np.float64 and bank.breaks.tolist() == [0.0, 1.0]
    assert bank.coeffs.dtype == np.float64 and bank.coeffs.shape == (4, 1, 1)
    empty = pack_signals([])
    assert empty.n_signals == 0 and empty.ops.shape == (0, 2) and empty.depth >= 1
    assert empty.ops.dtype == np.int64 and empty.consts.dtype == np.float64


def test_pack_signals_rejects_malformed_programs():
    bad_const = Program("bad", np.array([[OP_CONST, 5]], dtype=np.int64), np.zeros(1), 1)
    with pytest.raises(ValueError, match="out of range"):
        pack_signals([bad_const])
    underflow = Program("bad", np.array([[OP_TIME, 0], [2, 0]], dtype=np.int64), np.zeros(0), 1)
    with pytest.raises(ValueError, match="pops"):
        pack_signals([underflow])
    unknown = Program("bad", np.array([[99, 0]], dtype=np.int64), np.zeros(0), 1)
    with pytest.raises(ValueError, match="opcode"):
        pack_signals([unknown])


def test_eval_signal_callable_from_compiled_code():
    bank = pack_signals([compile_expression("1 + 0.5*sin(0.2*t)"), compile_expression("t**2")])

    @numba.njit
    def total(ops, consts, start, breaks, coeffs, ts):
        stack = np.empty((4, 2))
        acc = 0.0
        for t in ts:
            for s in range(start.shape[0] - 1):
                v, d = eval_signal(ops, consts, start, s, t, breaks, coeffs, stack)
                acc += v + d
        return acc

    ts = np.linspace(0.0, 3.0, 5)
    expected = np.sum(1 + 0.5 * np.sin(0.2 * ts) + 0.1 * np.cos(0.2 * ts) + ts**2 + 2 * ts)
    got = total(bank.ops, bank.consts, bank.start, bank.breaks, bank.coeffs, ts)
    assert got == pytest.approx(expected, rel=1e-13)


# ---------------------------------------------------------------- rejection

UNSAFE = [
    "__import__('os')",
    "().__class__",
    "t.real",
    "lambda: 1",
    "[t][0]",
    "sin(t, t)",
    "sin(x=t)",
    "sin(*[t])",
    "t if t else 1",
    "t < 1",
    "t and 1",
    "x + 1",
    "eval('1')",
    "open('f')",
    "exec('1')",
    "sin(t)(t)",
    "t(1)",
    "sin",
    "2**1000",
    "t**-65",
    "t**t",
    "t**(1/2)",
    "t**pi",
    "10**10**10",
    "t // 2",
    "t % 2",
    "~1",
    "not t",
    "(y := 1)",
    "f'{t}'",
    "'a'",
    "b'a'",
    "True",
    "None",
    "...",
    "1j",
    "1e999",
    "-1e999",
    "1" + "0" * 400,
    "",
    "   ",
    "(((",
    "1 +",
    "t\n+ 1",
    "t; 1",
    "\x00",
    "sin(" * 25 + "t" + ")" * 25 + " + " + "t" * 600,
    "t + " * 150 + "t",  # 601 characters
    "sin(" * 50 + "t" + ")" * 50,
    "-" * 60 + "t",
]


@pytest.mark.parametrize("text", UNSAFE)
def test_unsafe_or_invalid_inputs_are_rejected(text):
    with pytest.raises(ExpressionError) as info:
        compile_expression(text)
    message = str(info.value)
    assert message and "\n" not in message
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("x + 1", "name 'x' is not allowed (use t, pi, e)"),
        ("t.real", "attribute access is not allowed"),
        ("eval('1')", "function 'eval' is not allowed (allowed: sin, cos"),
        ("2**1000", "at most 64"),
        ("t**t", "exponent of ** must be a number"),
        ("(((", "not a valid expression:"),
        ("", "empty"),
        ("t + " * 150 + "t", "too long"),
        ("1e999", "finite"),
    ],
)
def test_error_messages_say_what_is_wrong(text, fragment):
    with pytest.raises(ExpressionError) as info:
        compile_expression(text)
    assert fragment in str(info.value)


def test_non_string_rejected():
    with pytest.raises(ExpressionError):
        compile_expression(True)
    with pytest.raises(ExpressionError):
        compile_expression(["t"])
