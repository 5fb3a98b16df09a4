"""A compiled port of SciPy's DOP853 (``solve_ivp(method="DOP853")``) for the fleet's vector field.

Same Butcher tableau (read from SciPy itself), same error norm, same step-size control and initial
step selection, and the same 7th-order dense output for sampling; so the compiled engine takes the
same steps as SciPy does at equal tolerances and its answers can be checked against SciPy's. It
stops early when the state stops being finite or grows past a bound, reporting when and where.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.integrate._ivp import dop853_coefficients as _tableau

from leaderfollower.core.closedloop import SIGNAL_COLUMNS, FleetArrays, fleet_rhs, fleet_rhs_at, reference_columns
from leaderfollower.engine._blas import combine_rows, dot_self

N_STAGES = _tableau.N_STAGES  # 12
N_STAGES_EXTENDED = _tableau.N_STAGES_EXTENDED  # 16
INTERPOLATOR_POWER = _tableau.INTERPOLATOR_POWER  # 7
A = np.ascontiguousarray(_tableau.A)
B = np.ascontiguousarray(_tableau.B)
C = np.ascontiguousarray(_tableau.C)
E3 = np.ascontiguousarray(_tableau.E3)
E5 = np.ascontiguousarray(_tableau.E5)
D = np.ascontiguousarray(_tableau.D)

SAFETY = 0.9
MIN_FACTOR = 0.2
MAX_FACTOR = 10.0
ERROR_EXPONENT = -1.0 / 8.0  # -1 / (error estimator order + 1)

REFERENCE_COLUMNS = 16
"""Times of an attempt whose reference signals one interpreter pass computes: stages 1-11 and the
13th evaluation (12), padded to 16 so that each of the interpreter's loops is one whole vector
body (with 512-bit registers; fewer would run its scalar remainder)."""

FINISHED, DIVERGED, FAILED, TOO_MANY_STEPS = 0, 1, 2, 3
"""Status codes: reached the end; state non-finite or past the bound; step size underflow; more
accepted steps than allowed."""


@njit(cache=True, nogil=True, error_model="numpy")
def _rms(x: np.ndarray) -> float:
    """RMS norm as SciPy computes it: ``np.linalg.norm(x) / x.size ** 0.5``."""
    return np.sqrt(dot_self(x)) / x.size**0.5


# SciPy forms every linear combination of stages with ``np.dot``; this port makes the same BLAS
# calls (leaderfollower.engine._blas: np.dot's own dgemv/ddot, without its wrapper's views and checks),
# so that the two agree to the last bit and take the same accept/reject decisions even where the
# vector field is discontinuous (F of eq (12) switching on and off). The products are written into
# preallocated arrays: the hot loop allocates nothing.


@njit(cache=True, nogil=True, error_model="numpy")
def _stage_state(K: np.ndarray, y: np.ndarray, s: int, h: float, work: np.ndarray, out: np.ndarray) -> None:
    """``out = y + np.dot(K[:s].T, A[s, :s]) * h``: the state at which stage s is evaluated."""
    combine_rows(K, s, A[s], work)
    for j in range(y.size):
        out[j] = y[j] + work[j] * h


@njit(cache=True, nogil=True, error_model="numpy")
def _first_bad(y: np.ndarray, bound: float) -> int:
    """Index of the first component of y that is not finite or exceeds the bound, else -1."""
    for j in range(y.size):
        if not np.isfinite(y[j]) or abs(y[j]) > bound:
            return j
    return -1


@njit(cache=True, nogil=True, error_model="numpy")
def integrate(
    fleet: FleetArrays,
    y0: np.ndarray,
    t0: float,
    t_end: float,
    t_out: np.ndarray,
    rtol: float,
    atol: float,
    bound: float,
    max_steps: int,
    states_out: np.ndarray,
) -> tuple[int, float, int, int, int, int, int]:
    """Integrate the fleet from ``(t0, y0)`` to ``t_end``, sampling the state at ``t_out``.

    Writes the samples into ``states_out`` (len(t_out), n). Returns ``(status, t_stop,
    bad_component, samples_written, nfev, accepted, rejected)``; ``bad_component`` is the state
    index that was not finite or past ``bound`` when ``status == DIVERGED``, else -1.
    """
    n = y0.size
    signals = np.empty((fleet.parents.size, SIGNAL_COLUMNS))
    y = y0.copy()
    f = np.empty(n)
    f_trial = np.empty(n)  # ẏ at the trial step of the initial-step rule
    scale = np.empty(n)
    y_stage = np.empty(n)

    fleet_rhs(t0, y, fleet, f, signals)
    bad = _first_bad(f, np.inf)
    if bad >= 0:
        return DIVERGED, t0, bad, 0, 1, 0, 0

    # Initial step: Hairer, Norsett & Wanner, Sec. II.4, as in scipy.integrate._ivp.common.
    interval = abs(t_end - t0)
    for j in range(n):
        scale[j] = atol + abs(y[j]) * rtol
    d0 = _rms(y / scale)
    d1 = _rms(f / scale)
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    h0 = min(h0, interval)
    for j in range(n):
        y_stage[j] = y[j] + h0 * f[j]
    fleet_rhs(t0 + h0, y_stage, fleet, f_trial, signals)
    d2 = _rms((f_trial - f) / scale) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1.0 / 8.0)
    h_abs = min(100.0 * h0, h1, interval)
    return advance(fleet, y, f, t0, h_abs, t_end, t_out, 0, rtol, atol, bound, max_steps, states_out, 2, 0, 0)


@njit(cache=True, nogil=True, error_model="numpy")
def advance(
    fleet: FleetArrays,
    y: np.ndarray,
    f: np.ndarray,
    t: float,
    h_abs: float,
    t_end: float,
    t_out: np.ndarray,
    sample: int,
    rtol: float,
    atol: float,
    bound: float,
    max_steps: int,
    states_out: np.ndarray,
    nfev: int,
    accepted: int,
    rejected: int,
) -> tuple[int, float, int, int, int, int, int]:
    """The step loop of :func:`integrate`, from the start of a step at ``(t, y)`` with ``f =
    ẏ(t, y)`` and the next step ``h_abs``, output sample ``sample`` next and the counts so far
    (the ensemble engine hands a run's last steps to it). ``y`` and ``f`` are updated in place."""
    n = y.size
    signals = np.empty((fleet.parents.size, SIGNAL_COLUMNS))
    K = np.empty((N_STAGES_EXTENDED, n))
    y_new = np.empty(n)
    y_stage = np.empty(n)
    scale = np.empty(n)
    err5 = np.empty(n)
    err3 = np.empty(n)
    combination = np.empty(n)
    F = np.empty((INTERPOLATOR_POWER, n))
    n_out = t_out.size
    # the reference's signals at an attempt's 12 evaluation times, in one pass (reference_columns)
    times = np.empty(REFERENCE_COLUMNS)
    reference = np.empty(6 * REFERENCE_COLUMNS)
    depth = max(fleet.stack.shape[0], 1)
    wide_stack = np.empty(2 * depth * REFERENCE_COLUMNS)
    known = np.empty(3 * depth)

    while t < t_end:
        if accepted >= max_steps:
            return TOO_MANY_STEPS, t, -1, sample, nfev, accepted, rejected
        min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
        if h_abs < min_step:
            h_abs = min_step
        step_rejected = False
        while True:
            if h_abs < min_step:
                return FAILED, t, -1, sample, nfev, accepted, rejected
            t_new = t + h_abs
            if t_new > t_end:
                t_new = t_end
            h = t_new - t
            h_abs = abs(h)

            K[0] = f
            for s in range(1, N_STAGES):
                times[s - 1] = t + C[s] * h
            for c in range(N_STAGES - 1, REFERENCE_COLUMNS):
                times[c] = t + h  # the 13th evaluation's time, then padding
            reference_columns(fleet, times, REFERENCE_COLUMNS, REFERENCE_COLUMNS, wide_stack, known, reference)
            for s in range(1, N_STAGES):
                _stage_state(K, y, s, h, combination, y_stage)
                fleet_rhs_at(s - 1, reference, REFERENCE_COLUMNS, y_stage, fleet, K[s], signals)
            combine_rows(K, N_STAGES, B, combination)
            for j in range(n):
                y_new[j] = y[j] + h * combination[j]
            fleet_rhs_at(N_STAGES - 1, reference, REFERENCE_COLUMNS, y_new, fleet, K[N_STAGES], signals)
            nfev += N_STAGES

            for j in range(n):
                scale[j] = atol + max(abs(y[j]), abs(y_new[j])) * rtol
            combine_rows(K, N_STAGES + 1, E5, err5)
            combine_rows(K, N_STAGES + 1, E3, err3)
            for j in range(n):
                err5[j] /= scale[j]
                err3[j] /= scale[j]
            e5 = np.sqrt(dot_self(err5)) ** 2
            e3 = np.sqrt(dot_self(err3)) ** 2
            if e5 == 0.0 and e3 == 0.0:
                error_norm = 0.0
            else:
                error_norm = abs(h) * e5 / np.sqrt((e5 + 0.01 * e3) * n)
            if not np.isfinite(error_norm):
                bad = _first_bad(y_new, np.inf)
                for k in range(N_STAGES + 1):
                    if bad < 0:
                        bad = _first_bad(K[k], np.inf)
                return DIVERGED, t, bad, sample, nfev, accepted, rejected

            if error_norm < 1.0:
                if error_norm == 0.0:
                    factor = MAX_FACTOR
                else:
                    factor = min(MAX_FACTOR, SAFETY * error_norm**ERROR_EXPONENT)
                if step_rejected:
                    factor = min(1.0, factor)
                h_abs *= factor
                break
            h_abs *= max(MIN_FACTOR, SAFETY * error_norm**ERROR_EXPONENT)
            step_rejected = True
            rejected += 1
        accepted += 1

        if sample < n_out and t_out[sample] <= t_new:
            # Dense output of DOP853 (scipy's Dop853DenseOutput): three extra stages.
            for s in range(N_STAGES + 1, N_STAGES_EXTENDED):
                _stage_state(K, y, s, h, combination, y_stage)
                fleet_rhs(t + C[s] * h, y_stage, fleet, K[s], signals)
            nfev += N_STAGES_EXTENDED - N_STAGES - 1
            # F[3:] = D @ K, summed stage by stage (the ensemble engine's order: a run's samples
            # are then the same to the last bit whichever engine, or lane, integrates it)
            for r in range(INTERPOLATOR_POWER - 3):
                F[3 + r] = 0.0
                for s in range(N_STAGES_EXTENDED):
                    weight = D[r, s]
                    if weight != 0.0:
                        for j in range(n):
                            F[3 + r, j] += weight * K[s, j]
            for j in range(n):
                delta = y_new[j] - y[j]
                F[0, j] = delta
                F[1, j] = h * K[0, j] - delta
                F[2, j] = 2.0 * delta - h * (K[N_STAGES, j] + K[0, j])
                for r in range(3, INTERPOLATOR_POWER):
                    F[r, j] *= h
            while sample < n_out and t_out[sample] <= t_new:
                x = (t_out[sample] - t) / h
                for j in range(n):
                    acc = 0.0
                    for i in range(INTERPOLATOR_POWER):
                        acc += F[INTERPOLATOR_POWER - 1 - i, j]
                        acc *= x if i % 2 == 0 else 1.0 - x
                    states_out[sample, j] = acc + y[j]
                sample += 1

        bad = _first_bad(y_new, bound)
        y[:] = y_new
        f[:] = K[N_STAGES]
        t = t_new
        if bad >= 0:
            return DIVERGED, t, bad, sample, nfev, accepted, rejected
    return FINISHED, t, -1, sample, nfev, accepted, rejected
