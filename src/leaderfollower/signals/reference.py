"""Reference velocities ``v_r(t), ω_r(t)`` of eq (4) and the excitation ``p(t)``, as compiled signals.

Every kind of reference becomes a :class:`~leaderfollower.signals.expressions.SignalBank` of three
programs, in this order: ``v_r``, ``ω_r``, ``p``. The compiled vector field evaluates them with
their exact time derivatives, so it never needs to know which kind of reference it follows.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.interpolate import CubicSpline

from leaderfollower.signals.expressions import (
    Program,
    SignalBank,
    compile_expression,
    evaluate_bank,
    pack_signals,
    spline_program,
)

SIGNAL_V, SIGNAL_OMEGA, SIGNAL_P = 0, 1, 2


def _vanishing(rate: float, initial: float) -> Program:
    """Closed form of ``ẋ = -rate x³``, ``x(0) = initial``: ``x = initial / sqrt(1 + 2 rate initial² t)``."""
    initial = float(initial)
    return compile_expression(f"{initial!r} / sqrt(1 + {2.0 * float(rate) * initial * initial!r} * t)")


def signal_bank(reference: Any, p: str) -> SignalBank:
    """Compile ``v_r``, ``ω_r`` and the excitation ``p`` into one bank of programs.

    ``reference`` is any object with the fields of its ``kind`` (the scenario's reference types
    have them): ``expression``: ``v``, ``omega`` (expressions of t); ``vanishing``: ``a, b, v0,
    omega0``; ``setpoint``: none; ``table``: ``t, v, omega`` samples. Signals know nothing of
    scenarios, so the scenario layer can validate its references with them.
    """
    program = compile_expression(p)
    kind = getattr(reference, "kind", None)
    if kind == "expression":
        v, omega = compile_expression(reference.v), compile_expression(reference.omega)
    elif kind == "vanishing":
        v, omega = _vanishing(reference.a, reference.v0), _vanishing(reference.b, reference.omega0)
    elif kind == "setpoint":
        v = omega = compile_expression("0")
    elif kind == "table":
        spline = CubicSpline(np.asarray(reference.t), np.column_stack([reference.v, reference.omega]))
        return pack_signals([spline_program(0), spline_program(1), program], spline.x, spline.c)
    else:
        raise TypeError(f"unknown reference {reference!r}")
    return pack_signals([v, omega, program])


def evaluate_signals(bank: SignalBank, times: np.ndarray) -> np.ndarray:
    """Values and derivatives of every signal of ``bank`` at ``times``: shape (T, S, 2)."""
    times = np.asarray(times, dtype=float)
    out = np.empty((times.size, bank.n_signals, 2))
    for s in range(bank.n_signals):
        out[:, s, 0], out[:, s, 1] = evaluate_bank(bank, s, times)
    return out
