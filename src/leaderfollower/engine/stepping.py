"""The step logic of SciPy's DOP853, once, for every stepper of the package.

SciPy's ``solve_ivp(method="DOP853")`` chooses its first step by Hairer, Nørsett and Wanner's rule
(``scipy.integrate._ivp.common.select_initial_step``), estimates a step's error from its 5th- and
3rd-order embedded estimates (``DOP853._estimate_error_norm``) and accepts or rejects it by the
rule of ``RungeKutta._step_impl``. These functions are those rules on numbers: the scalar engine
(:mod:`leaderfollower.engine.dop853`), the ensemble's lanes (:mod:`leaderfollower.engine.lanes`)
and the sampled-data loop's plant all call them, so every engine takes SciPy's steps. The norms
they are given are SciPy's: ``np.linalg.norm(x) / sqrt(n)`` with the BLAS ``ddot`` of ``np.dot``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.integrate._ivp import dop853_coefficients as _tableau

from leaderfollower._jit import jit

N_STAGES = _tableau.N_STAGES  # 12
N_STAGES_EXTENDED = _tableau.N_STAGES_EXTENDED  # 16
INTERPOLATOR_POWER = _tableau.INTERPOLATOR_POWER  # 7
A = np.ascontiguousarray(_tableau.A)
B = np.ascontiguousarray(_tableau.B)
C = np.ascontiguousarray(_tableau.C)
E3 = np.ascontiguousarray(_tableau.E3)
E5 = np.ascontiguousarray(_tableau.E5)
D = np.ascontiguousarray(_tableau.D)

SAFETY = 0.9  # Multiply steps computed from asymptotic behaviour of errors by this.
MIN_FACTOR = 0.2  # Minimum allowed decrease in a step size.
MAX_FACTOR = 10.0  # Maximum allowed increase in a step size.
ERROR_EXPONENT = -1.0 / 8.0  # -1 / (error estimator order + 1)
ORDER = 8  # the order of the initial step rule's exponent, 1 / (order of the method + 1)

FINISHED, DIVERGED, FAILED, TOO_MANY_STEPS = 0, 1, 2, 3
"""Status codes of every stepper: reached the end; state non-finite or past the bound; step size
underflow; more accepted steps than allowed."""


class Tolerances(NamedTuple):
    """A solver's settings as the steppers read them (``[solver]`` of a scenario)."""

    rtol: float
    atol: float
    bound: float  # a state component past it (in absolute value) stops the run: DIVERGED
    max_steps: int  # accepted steps after which the run stops: TOO_MANY_STEPS


@jit(inline=True)
def first_guess(d0: float, d1: float, interval: float) -> float:
    """``h0`` of the initial step rule from the norms of ``y0`` and ``f0`` scaled by the tolerances."""
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    return min(h0, interval)


@jit(inline=True)
def initial_step(h0: float, d1: float, d2: float, interval: float) -> float:
    """The first step from ``h0``, the scaled norm ``d1`` of ``f0`` and ``d2``, that of ``(f(t0 + h0,
    y0 + h0 f0) - f0) / h0``."""
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1.0 / ORDER)
    return min(100.0 * h0, h1, interval)


@jit(inline=True)
def smallest_step(t: float) -> float:
    """The smallest step SciPy takes from ``t``: ten spacings of floating-point numbers there."""
    return 10.0 * abs(np.nextafter(t, np.inf) - t)


@jit(inline=True)
def error_norm(squared5: float, squared3: float, h: float, n: int) -> float:
    """DOP853's error norm of a step ``h`` of ``n`` components from the squared norms ``ddot`` gave
    of the scaled 5th- and 3rd-order estimates (SciPy squares ``np.linalg.norm``: so do we)."""
    e5 = np.sqrt(squared5) ** 2
    e3 = np.sqrt(squared3) ** 2
    if e5 == 0.0 and e3 == 0.0:
        return 0.0
    return abs(h) * e5 / np.sqrt((e5 + 0.01 * e3) * n)


@jit(inline=True)
def step_factor(norm: float, rejected_before: bool) -> tuple[bool, float]:
    """Whether a step of error norm ``norm`` is accepted, and the factor of the next step size (of
    this step again when rejected); ``rejected_before``: this step was rejected already."""
    if norm < 1.0:
        factor = MAX_FACTOR if norm == 0.0 else min(MAX_FACTOR, SAFETY * norm**ERROR_EXPONENT)
        return True, (min(1.0, factor) if rejected_before else factor)
    return False, max(MIN_FACTOR, SAFETY * norm**ERROR_EXPONENT)
