"""Reference velocities ``v_r(t), ω_r(t)`` of eq (4) and the excitation ``p(t)``, as compiled signals.

Every kind of reference becomes a :class:`~leaderfollower.expressions.SignalBank` of three
programs, in this order: ``v_r``, ``ω_r``, ``p``. The compiled vector field evaluates them with
their exact time derivatives, so it never needs to know which kind of reference it follows.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline

from .expressions import (
    Program,
    SignalBank,
    compile_expression,
    evaluate_bank,
    pack_signals,
    spline_program,
)
from .scenario import (
    Excitation,
    ExpressionReference,
    Reference,
    SetpointReference,
    TableReference,
    VanishingReference,
)

SIGNAL_V, SIGNAL_OMEGA, SIGNAL_P = 0, 1, 2


def _vanishing(rate: float, initial: float) -> Program:
    """Closed form of ``ẋ = -rate x³``, ``x(0) = initial``: ``x = initial / sqrt(1 + 2 rate initial² t)``."""
    initial = float(initial)
    return compile_expression(f"{initial!r} / sqrt(1 + {2.0 * float(rate) * initial * initial!r} * t)")


def signal_bank(reference: Reference, excitation: Excitation) -> SignalBank:
    """Compile ``v_r``, ``ω_r`` and ``p`` of a scenario into one bank of programs."""
    p = compile_expression(excitation.p)
    if isinstance(reference, ExpressionReference):
        v, omega = compile_expression(reference.v), compile_expression(reference.omega)
    elif isinstance(reference, VanishingReference):
        v, omega = _vanishing(reference.a, reference.v0), _vanishing(reference.b, reference.omega0)
    elif isinstance(reference, SetpointReference):
        v = omega = compile_expression("0")
    elif isinstance(reference, TableReference):
        spline = CubicSpline(np.asarray(reference.t), np.column_stack([reference.v, reference.omega]))
        return pack_signals([spline_program(0), spline_program(1), p], spline.x, spline.c)
    else:
        raise TypeError(f"unknown reference {reference!r}")
    return pack_signals([v, omega, p])


def evaluate_signals(bank: SignalBank, times: np.ndarray) -> np.ndarray:
    """Values and derivatives of every signal of ``bank`` at ``times``: shape (T, S, 2)."""
    times = np.asarray(times, dtype=float)
    out = np.empty((times.size, bank.n_signals, 2))
    for s in range(bank.n_signals):
        out[:, s, 0], out[:, s, 1] = evaluate_bank(bank, s, times)
    return out
