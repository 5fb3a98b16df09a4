"""``sin`` and ``cos`` of one argument at once, in branch-free arithmetic that LLVM vectorises.

Every sine and cosine of the closed loop (the headings and heading errors of (1), (5), (6), (10),
the reference's signals) is this function's, in the scalar vector field
(:func:`leaderfollower.core.closedloop.fleet_rhs`), in the robot's controller and in the ensemble
engine's SIMD lanes. One definition makes the lanes' vector field bit-equal to the scalar one, so
that a run takes the same steps in either engine. Numba calls libm for ``np.sin``/``np.cos`` one
value at a time, even inside a loop it otherwise vectorises; this version vectorises.

It reduces the argument by multiples of π/2 (Cody and Waite: π/2 in four parts, the first three
with 27 significant bits so that ``k * part`` is exact for ``|k| < 2**26``) and evaluates
minimax polynomials of ``sin`` and ``cos`` on ``[-π/4, π/4]``. The quadrant is chosen by comparisons of floats
(selects, no branches and no float-to-integer conversion, which AVX2 lacks for doubles). Only
``+ - * /`` and ``floor`` are used, none of them contracted, so the scalar and the vectorised code
round alike.

Accuracy (tests/test_trig.py, against NumPy): within 2 ulp of the correctly rounded value for
``|x| < 2**26 π/2 ≈ 1.05e8`` (most values correctly rounded): every state the integrator accepts
(the divergence bound defaults to 1e6), and a reference's ``sin(ω t)`` for ``ω t`` up to 1e8.
Beyond, ``k * part`` rounds and the absolute error grows to about ``ulp(x) / 2``: the uncertainty
the argument itself carries.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

from leaderfollower._jit import jit

# π to 60 significant digits (199 bits, more than the 3 × 27 + 53 of the four parts).
_PI = Fraction("3.14159265358979323846264338327950288419716939937510582097494")
_HALF_PI = _PI / 2


def _truncated(value: Fraction, bits: int) -> float:
    """``value`` (positive) truncated to ``bits`` significant bits, exactly representable."""
    exponent = math.floor(math.log2(value)) - bits + 1
    scaled = math.floor(value / Fraction(2) ** exponent)
    return float(Fraction(scaled) * Fraction(2) ** exponent)


_PIO2_1 = _truncated(_HALF_PI, 27)
_PIO2_2 = _truncated(_HALF_PI - Fraction(_PIO2_1), 27)
_PIO2_3 = _truncated(_HALF_PI - Fraction(_PIO2_1) - Fraction(_PIO2_2), 27)
_PIO2_4 = float(_HALF_PI - Fraction(_PIO2_1) - Fraction(_PIO2_2) - Fraction(_PIO2_3))
_TWO_OVER_PI = float(1 / _HALF_PI)
REDUCTION_LIMIT = 2.0**26 * float(_HALF_PI)
"""``|x|`` below which the reduction is exact to the last bit of ``r``."""

# The minimax polynomials of fdlibm's __kernel_sin and __kernel_cos (Sun Microsystems, 1993), on
# [-π/4, π/4]: |sin(r)/r - (1 + S1 r² + ... + S6 r¹²)| < 2**-58 and |cos(r) - (1 - r²/2 + C1 r⁴ +
# ... + C6 r¹⁴)| < 2**-58. They are evaluated here in Estrin's order (fewer dependent operations
# than Horner's: the scalar vector field waits on them), and cos as fdlibm forms it,
# ``w + ((1 - w) - r²/2 + ...)`` with ``w = 1 - r²/2``, which recovers the rounding of ``w``.
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11


@jit
def sincos(x: float) -> tuple[float, float]:
    """``(sin x, cos x)`` to 1 ulp, without branches (see the module's note on accuracy)."""
    k = np.floor(x * _TWO_OVER_PI + 0.5)
    r = (((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3) - k * _PIO2_4
    z = r * r
    z2 = z * z
    sin_tail = (_S2 + z * _S3) + z2 * ((_S4 + z * _S5) + z2 * _S6)
    sin_r = r + z * r * (_S1 + z * sin_tail)
    cos_tail = z * ((_C1 + z * _C2) + z2 * ((_C3 + z * _C4) + z2 * (_C5 + z * _C6)))
    half_z = 0.5 * z
    w = 1.0 - half_z
    cos_r = w + (((1.0 - w) - half_z) + z * cos_tail)
    quadrant = k - 4.0 * np.floor(0.25 * k)  # 0, 1, 2 or 3, as a float
    odd = (quadrant == 1.0) | (quadrant == 3.0)
    s = cos_r if odd else sin_r
    c = sin_r if odd else cos_r
    s = -s if quadrant >= 2.0 else s
    c = -c if (quadrant == 1.0) | (quadrant == 2.0) else c
    return s, c
