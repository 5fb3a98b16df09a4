"""``sin`` and ``cos`` of one argument at once, in branch-free arithmetic that LLVM vectorises.

Numba calls libm for ``np.sin``/``np.cos``, one lane at a time, even inside a loop it otherwise
vectorises; the ensemble engine needs a dozen of them per vector-field evaluation. This version
reduces the argument by multiples of π/2 (Cody and Waite: π/2 in three parts, the first two with
33 significant bits so that ``k * part`` is exact for ``|k| < 2**20``) and evaluates the Taylor
series of ``sin`` and ``cos`` on ``[-π/4, π/4]`` one term past the point where the truncation
error falls below half an ulp. The quadrant is chosen by comparisons of floats (selects, no
branches and no float-to-integer conversion, which AVX2 lacks for doubles).

Accuracy (tests/test_ensemble_sincos.py, against NumPy): within 1-2 ulp of the correctly rounded
value for ``|x| < 2**20 π/2 ≈ 1.6e6``, which covers every state the integrator accepts (the
divergence bound defaults to 1e6) and the arguments of the reference signals over any horizon
that fits in memory; beyond, the reduction loses about ``log2(|x| / 1.6e6)`` bits.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
from numba import njit

# π to 60 significant digits (more than the 3 × 53 bits the reduction uses).
_PI = Fraction("3.14159265358979323846264338327950288419716939937510582097494")
_HALF_PI = _PI / 2


def _truncated(value: Fraction, bits: int) -> float:
    """``value`` (positive) truncated to ``bits`` significant bits, exactly representable."""
    exponent = math.floor(math.log2(value)) - bits + 1
    scaled = math.floor(value / Fraction(2) ** exponent)
    return float(Fraction(scaled) * Fraction(2) ** exponent)


_PIO2_1 = _truncated(_HALF_PI, 33)
_PIO2_2 = _truncated(_HALF_PI - Fraction(_PIO2_1), 33)
_PIO2_3 = float(_HALF_PI - Fraction(_PIO2_1) - Fraction(_PIO2_2))
_TWO_OVER_PI = float(1 / _HALF_PI)
REDUCTION_LIMIT = 2.0**20 * float(_HALF_PI)
"""``|x|`` below which the reduction is exact to the last bit of ``r``."""

# Taylor coefficients (-1)^j / (2j+1)! and (-1)^j / (2j)!, rounded to double.
_S1, _S2, _S3, _S4, _S5, _S6, _S7, _S8 = (float(Fraction((-1) ** j, math.factorial(2 * j + 1))) for j in range(1, 9))
_C2, _C3, _C4, _C5, _C6, _C7, _C8, _C9 = (float(Fraction((-1) ** j, math.factorial(2 * j))) for j in range(2, 10))


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def sincos(x: float) -> tuple[float, float]:
    """``(sin x, cos x)`` to about 1 ulp, without branches (see the module's note on accuracy)."""
    k = np.floor(x * _TWO_OVER_PI + 0.5)
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    z = r * r
    sin_r = r + r * z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * (_S6 + z * (_S7 + z * _S8)))))))
    cos_tail = _C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * (_C6 + z * (_C7 + z * (_C8 + z * _C9))))))
    cos_r = 1.0 - 0.5 * z + z * z * cos_tail
    quadrant = k - 4.0 * np.floor(0.25 * k)  # 0, 1, 2 or 3, as a float
    odd = (quadrant == 1.0) | (quadrant == 3.0)
    s = cos_r if odd else sin_r
    c = sin_r if odd else cos_r
    s = -s if quadrant >= 2.0 else s
    c = -c if (quadrant == 1.0) | (quadrant == 2.0) else c
    return s, c


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def libm_sincos(x: float) -> tuple[float, float]:
    """``(np.sin(x), np.cos(x))``: libm's, one call each (scalar even inside a vector loop), the
    values :func:`leaderfollower.core.closedloop.fleet_rhs` uses, to the last bit."""
    return np.sin(x), np.cos(x)
