"""OpenBLAS's summation orders, emulated in every lane: ``dgemv`` and ``ddot`` as SciPy's OpenBLAS
computes them for DOP853's stage sums and error norms.

The lanes take the steps the scalar engine takes for each run alone only if their sums round as
the BLAS does. The orders of OpenBLAS's SkylakeX and Haswell kernels (the Haswell ones also run on
AMD Zen) are reproduced here; :data:`BIT_EQUAL_ORDER` says whether this machine's OpenBLAS runs one
of them. Where it does not (another kernel, another BLAS), each lane still integrates its run with
DOP853 at the run's tolerances, but its sums may round differently from ``np.dot``'s, so a run's
steps and results agree with the scalar engine's within the integrator's tolerance instead of to
the last bit.
"""

from __future__ import annotations

import numpy as np
from numba import uint64

from leaderfollower._jit import jit
from leaderfollower.engine.lanes.intrinsics import fma
from leaderfollower.engine.lanes.layout import LANES, row


def _openblas_core() -> str:
    """The kernel set of SciPy's OpenBLAS on this machine ("SkylakeX", "Haswell", ...), "" if unknown."""
    import ctypes
    import glob
    import os

    import scipy

    for path in glob.glob(os.path.join(os.path.dirname(scipy.__file__), os.pardir, "scipy.libs", "*openblas*")):
        library = ctypes.CDLL(path)
        for name in ("scipy_openblas_get_corename", "openblas_get_corename", "scipy_openblas_get_corename64_"):
            function = getattr(library, name, None)
            if function is not None:
                function.restype = ctypes.c_char_p
                return function().decode()
    return ""


OPENBLAS_CORE = _openblas_core()
HASWELL_ORDER = OPENBLAS_CORE in ("Haswell", "Zen")
"""Whether SciPy's OpenBLAS runs its Haswell kernels (AVX2; also on Zen), whose ``dgemv`` and
``ddot`` sum in another order than the SkylakeX build's (both emulated, see :func:`gemv_lanes`).
A compile-time constant of the kernels: Numba's cache is per CPU, and the package drops it when
``OPENBLAS_CORETYPE`` (OpenBLAS's choice on the same CPU) changes (engine/_compiled_cache.py)."""

BIT_EQUAL_ORDER = OPENBLAS_CORE in ("SkylakeX", "Haswell", "Zen")
"""Whether the lanes' sums are this machine's OpenBLAS's to the last bit (see the module's text)."""


@jit(specialise=True)
def gemv_lanes(stages, n, count, weights, out) -> None:
    """``out = stages[:count].T @ weights[:count]`` in every lane, bit for bit as OpenBLAS's ``dgemv``.

    ``np.dot(K[:s].T, a)`` (SciPy's DOP853, and dop853.integrate through engine._blas) is
    ``dgemv('n')`` on the (n, s) column-major transpose. SciPy's OpenBLAS on this machine
    (SkylakeX, kernel/x86_64/dgemv_n_4.c) sums the first ``n - n % 4`` components by blocks of
    4 columns, ``fma(a3, x3, fma(a2, x2, fma(a0, x0, a1 x1)))`` (fma: one rounding), then a block
    of 2, ``fma(a0, x0, a1 x1)``, and one of 1, ``a0 x0``, each block added to the component;
    the last ``n % 4`` components are one fused chain over the columns, ``t = fma(a_c, x_c, t)``.
    The Haswell build (``HASWELL_ORDER``) sums a block of 4 as ``fma(a2, x2, a0 x0) + fma(a3,
    x3, a1 x1)``, a block of 2 as ``a0 x0 + a1 x1``, and the last components unfused.
    Found by comparing candidate orders with engine._blas bit for bit; tests/test_ensemble.py
    checks the result against engine._blas for n = 4 ... 69 and 1 ... 16 columns (below 4 rows
    OpenBLAS takes another path, which no fleet has: n >= 7). Every zero weight is kept, so the
    results are the same to the last bit.

    The first ``n - n % 4`` components of a stage are one contiguous block of the flat table (all
    lanes), so each block of columns is one long loop: the loop overhead, not the arithmetic, was
    most of the time with a loop per component. Inactive lanes compute on stale values (never read).
    """
    head = uint64((n - (n & 3)) * LANES)
    size = uint64(n * LANES)
    stage = uint64(n * LANES)
    for q in range(size):
        out[q] = 0.0
    c = 0
    while c + 4 <= count:
        w0, w1, w2, w3 = weights[c], weights[c + 1], weights[c + 2], weights[c + 3]
        o0 = uint64(c) * stage
        o1 = o0 + stage
        o2 = o1 + stage
        o3 = o2 + stage
        if HASWELL_ORDER:  # the assembly micro-kernel: two fused pairs, then their sum
            for q in range(head):
                even = fma(stages[o2 + q], w2, stages[o0 + q] * w0)
                odd = fma(stages[o3 + q], w3, stages[o1 + q] * w1)
                out[q] = out[q] + (even + odd)
        else:
            for q in range(head):
                block = fma(stages[o0 + q], w0, stages[o1 + q] * w1)
                block = fma(stages[o2 + q], w2, block)
                out[q] = out[q] + fma(stages[o3 + q], w3, block)
        c += 4
    if count - c >= 2:
        w0, w1 = weights[c], weights[c + 1]
        o0 = uint64(c) * stage
        o1 = o0 + stage
        if HASWELL_ORDER:
            for q in range(head):
                out[q] = out[q] + (stages[o0 + q] * w0 + stages[o1 + q] * w1)
        else:
            for q in range(head):
                out[q] = out[q] + fma(stages[o0 + q], w0, stages[o1 + q] * w1)
        c += 2
    if count - c >= 1:
        w0, o0 = weights[c], uint64(c) * stage
        for q in range(head):
            out[q] = out[q] + stages[o0 + q] * w0
    for c in range(count):  # the last n % 4 components
        w0, o0 = weights[c], uint64(c) * stage
        if HASWELL_ORDER:  # the Haswell build's tail is not contracted
            for q in range(head, size):
                out[q] = out[q] + stages[o0 + q] * w0
        else:
            for q in range(head, size):
                out[q] = fma(stages[o0 + q], w0, out[q])


@jit(specialise=True)
def ddot_lanes(x, n, out, acc) -> None:
    """``out[k] = x[:, k] @ x[:, k]`` in every lane, bit for bit as OpenBLAS's ``ddot`` on SkylakeX.

    kernel/x86_64/ddot.c with its SkylakeX micro-kernel: the first ``n & -16`` elements go
    into fused accumulators, 32 (four 8-wide vectors) per pass while 32 remain, folded to 16
    (four 4-wide), which take 16 per pass; then the 16 are reduced, ``v_l = ((a_0l + a_1l) +
    a_2l) + a_3l`` and ``(v_0 + v_2) + (v_1 + v_3)``, and the remaining elements are a fused
    chain. ``acc`` is a flat (48, LANES) workspace.
    """
    n1 = n & -16
    n32 = 0 if HASWELL_ORDER else n1 & -32  # Haswell: 16 per pass only
    for q in range(uint64(48 * LANES)):
        acc[q] = 0.0
    i = 0
    while i < n32:  # accumulators 0 .. 31 take rows i .. i + 31: one block of the flat table
        o_x = row(i)
        for q in range(uint64(32 * LANES)):
            acc[q] = fma(x[o_x + q], x[o_x + q], acc[q])
        i += 32
    for q4 in range(4):  # folded: 32 + 4 q4 + l = (8 q4 + l) + (8 q4 + 4 + l), l = 0 .. 3
        o_n, o_lo, o_hi = row(32 + 4 * q4), row(8 * q4), row(8 * q4 + 4)
        for q in range(uint64(4 * LANES)):
            acc[o_n + q] = acc[o_lo + q] + acc[o_hi + q]
    o_16 = row(32)
    while i < n1:
        o_x = row(i)
        for q in range(uint64(16 * LANES)):
            acc[o_16 + q] = fma(x[o_x + q], x[o_x + q], acc[o_16 + q])
        i += 16
    for k in range(uint64(LANES)):
        out[k] = 0.0
    o0, o1, o2, o3 = row(32), row(33), row(34), row(35)  # a_0l of l = 0..3; a_ql is 4 q rows on
    d1, d2, d3 = row(4), row(8), row(12)
    if n1 > 0 and HASWELL_ORDER:  # each accumulator's halves, accumulators pairwise, then the pair
        for k in range(uint64(LANES)):
            a0 = acc[o0 + k] + acc[o2 + k]
            b0 = acc[o1 + k] + acc[o3 + k]
            a1 = acc[o0 + d1 + k] + acc[o2 + d1 + k]
            b1 = acc[o1 + d1 + k] + acc[o3 + d1 + k]
            a2 = acc[o0 + d2 + k] + acc[o2 + d2 + k]
            b2 = acc[o1 + d2 + k] + acc[o3 + d2 + k]
            a3 = acc[o0 + d3 + k] + acc[o2 + d3 + k]
            b3 = acc[o1 + d3 + k] + acc[o3 + d3 + k]
            out[k] = ((a0 + a1) + (a2 + a3)) + ((b0 + b1) + (b2 + b3))
    elif n1 > 0:
        for k in range(uint64(LANES)):
            v0 = ((acc[o0 + k] + acc[o0 + d1 + k]) + acc[o0 + d2 + k]) + acc[o0 + d3 + k]
            v1 = ((acc[o1 + k] + acc[o1 + d1 + k]) + acc[o1 + d2 + k]) + acc[o1 + d3 + k]
            v2 = ((acc[o2 + k] + acc[o2 + d1 + k]) + acc[o2 + d2 + k]) + acc[o2 + d3 + k]
            v3 = ((acc[o3 + k] + acc[o3 + d1 + k]) + acc[o3 + d2 + k]) + acc[o3 + d3 + k]
            out[k] = (v0 + v2) + (v1 + v3)
    for j in range(n1, n):
        o = row(j)
        if HASWELL_ORDER:  # an unfused tail
            for k in range(uint64(LANES)):
                out[k] = out[k] + x[o + k] * x[o + k]
        else:
            for k in range(uint64(LANES)):
                out[k] = fma(x[o + k], x[o + k], out[k])


@jit(specialise=True)
def ddot(x: np.ndarray) -> float:
    """``x @ x`` of one vector, bit for bit as OpenBLAS's ``ddot`` (the order of :func:`ddot_lanes`)."""
    n = x.size
    n1 = n & -16
    n32 = 0 if HASWELL_ORDER else n1 & -32
    acc = np.zeros(48)
    i = 0
    while i < n32:
        for r in range(32):
            acc[r] = fma(x[i + r], x[i + r], acc[r])
        i += 32
    for q in range(4):
        for lane in range(4):
            acc[32 + 4 * q + lane] = acc[8 * q + lane] + acc[8 * q + lane + 4]
    while i < n1:
        for r in range(16):
            acc[32 + r] = fma(x[i + r], x[i + r], acc[32 + r])
        i += 16
    dot = 0.0
    if n1 > 0 and HASWELL_ORDER:
        h = np.empty((4, 2))  # accumulator q's halves: (a_q0 + a_q2, a_q1 + a_q3)
        for q in range(4):
            h[q, 0] = acc[32 + 4 * q] + acc[32 + 4 * q + 2]
            h[q, 1] = acc[32 + 4 * q + 1] + acc[32 + 4 * q + 3]
        low = (h[0, 0] + h[1, 0]) + (h[2, 0] + h[3, 0])
        high = (h[0, 1] + h[1, 1]) + (h[2, 1] + h[3, 1])
        dot = low + high
    elif n1 > 0:
        v = np.empty(4)
        for lane in range(4):
            v[lane] = ((acc[32 + lane] + acc[36 + lane]) + acc[40 + lane]) + acc[44 + lane]
        dot = (v[0] + v[2]) + (v[1] + v[3])
    for j in range(n1, n):
        dot = dot + x[j] * x[j] if HASWELL_ORDER else fma(x[j], x[j], dot)
    return dot
