"""A compiled port of SciPy's DOP853 (``solve_ivp(method="DOP853")``) for the fleet's vector field.

Same Butcher tableau (read from SciPy itself), and the step logic of
:mod:`leaderfollower.engine.stepping` (SciPy's error norm, step-size control and initial step), the
same BLAS products (:mod:`leaderfollower.engine._blas`) and the same 7th-order dense output for
sampling: the compiled engine takes the steps SciPy takes at equal tolerances, and its answers can
be checked against SciPy's. It stops early when the state stops being finite or grows past a
bound, reporting when and where.

The controller is a constant of the compiled code: :func:`integrate` runs the kernel of the
fleet's controller (``advance_kinematic``, ``advance_dynamic``, ``advance_adaptive``), so a
scenario compiles its own controller's closed loop only, and once: every evaluation of the
vector field an integration makes goes through one out-of-line stage loop (:func:`_stage_loop`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from leaderfollower._jit import jit
from leaderfollower.core.closedloop import (
    REFERENCE_ROWS,
    SIGNAL_COLUMNS,
    FleetArrays,
    fleet_walk,
    plant_walk,
    reference_at,
    reference_columns,
)
from leaderfollower.core.layout import ADAPTIVE, DYNAMIC, KINEMATIC
from leaderfollower.engine._blas import combine_rows, dot_self
from leaderfollower.engine.stepping import (
    DIVERGED,
    E3,
    E5,
    FAILED,
    FINISHED,
    INTERPOLATOR_POWER,
    N_STAGES,
    N_STAGES_EXTENDED,
    TOO_MANY_STEPS,
    A,
    B,
    C,
    D,
    Tolerances,
    error_norm,
    first_guess,
    initial_step,
    smallest_step,
    step_factor,
)

__all__ = [
    "DIVERGED", "FAILED", "FINISHED", "FLEET", "PLANT", "TOO_MANY_STEPS", "Integration", "advance", "integrate"
]  # fmt: skip

FLEET, PLANT = 0, 1
"""What :func:`advance` integrates: the closed loop (:func:`~leaderfollower.core.closedloop.fleet_walk`)
or the sampled loop's plant under held forces (:func:`~leaderfollower.core.closedloop.plant_walk`)."""

REFERENCE_COLUMNS = 16
"""Times of an attempt whose reference signals one interpreter pass computes: stages 1-11 and the
13th evaluation (12), padded to 16 so that each of the interpreter's loops is one whole vector
body (with 512-bit registers; fewer would run its scalar remainder)."""


class Integration(NamedTuple):
    """How an integration ended: ``status`` (FINISHED, DIVERGED, FAILED, TOO_MANY_STEPS), the time
    reached, the state index that was not finite or past the bound (-1: none), the output samples
    written and the counts of evaluations and of accepted and rejected steps."""

    status: int
    t_stop: float
    bad_component: int
    samples: int
    nfev: int
    accepted: int
    rejected: int


@jit
def _rms(x: np.ndarray) -> float:
    """RMS norm as SciPy computes it: ``np.linalg.norm(x) / x.size ** 0.5``."""
    return np.sqrt(dot_self(x)) / x.size**0.5


@jit
def _first_bad(y: np.ndarray, bound: float) -> int:
    """Index of the first component of y that is not finite or exceeds the bound, else -1."""
    for j in range(y.size):
        if not np.isfinite(y[j]) or abs(y[j]) > bound:
            return j
    return -1


@jit(inline=True)
def _stage_loop(controller, system, fleet, held, K, y, y_new, y_stage, h, first, last, combination,
                reference, signals) -> None:  # fmt: skip
    """Stages ``first`` to ``last - 1`` of an attempt of size ``h`` from ``y`` into the rows of ``K``,
    the time of stage ``s`` being column ``s - first`` of the ``reference`` table: stage ``s`` is
    evaluated at ``y + np.dot(K[:s].T, A[s, :s]) * h`` (as SciPy forms it), stage 12 at the step's
    end ``y_new`` (formed here), stage 0 at ``y_stage`` as given. The one place the vector field is
    evaluated: the closed loop (FLEET) or the plant under the held forces (PLANT)."""
    n = y.size
    for s in range(first, last):
        if s == N_STAGES:
            combine_rows(K, N_STAGES, B, combination)
            for j in range(n):
                y_new[j] = y[j] + h * combination[j]
                y_stage[j] = y_new[j]
        elif s > 0:
            combine_rows(K, s, A[s], combination)
            for j in range(n):
                y_stage[j] = y[j] + combination[j] * h
        signals_now = reference_at(s - first, reference, REFERENCE_COLUMNS)
        if system == FLEET:
            fleet_walk(controller, signals_now, y_stage, fleet, K[s], signals)
        else:
            plant_walk(controller, signals_now, y_stage, fleet, K[s], held)


# The stage loop compiled once per controller and system, out of line: every evaluation of an
# integration (initial step, attempts, dense output) goes through one copy of the vector field.


@jit
def _stages_fleet_kinematic(fleet, held, K, y, y_new, y_stage, h, first, last, combination, reference, signals):
    _stage_loop(KINEMATIC, FLEET, fleet, held, K, y, y_new, y_stage, h, first, last, combination, reference, signals)


@jit
def _stages_fleet_dynamic(fleet, held, K, y, y_new, y_stage, h, first, last, combination, reference, signals):
    _stage_loop(DYNAMIC, FLEET, fleet, held, K, y, y_new, y_stage, h, first, last, combination, reference, signals)


@jit
def _stages_fleet_adaptive(fleet, held, K, y, y_new, y_stage, h, first, last, combination, reference, signals):
    _stage_loop(ADAPTIVE, FLEET, fleet, held, K, y, y_new, y_stage, h, first, last, combination, reference, signals)


@jit
def _stages_plant_kinematic(fleet, held, K, y, y_new, y_stage, h, first, last, combination, reference, signals):
    _stage_loop(KINEMATIC, PLANT, fleet, held, K, y, y_new, y_stage, h, first, last, combination, reference, signals)


@jit
def _stages_plant_dynamic(fleet, held, K, y, y_new, y_stage, h, first, last, combination, reference, signals):
    _stage_loop(DYNAMIC, PLANT, fleet, held, K, y, y_new, y_stage, h, first, last, combination, reference, signals)


@jit
def _stages_plant_adaptive(fleet, held, K, y, y_new, y_stage, h, first, last, combination, reference, signals):
    _stage_loop(ADAPTIVE, PLANT, fleet, held, K, y, y_new, y_stage, h, first, last, combination, reference, signals)


@jit(inline=True)
def _stages(controller, system, fleet, held, K, y, y_new, y_stage, h, first, last, combination, reference,
            signals) -> None:  # fmt: skip
    """:func:`_stage_loop` of ``controller`` and ``system`` (constants at every call site)."""
    if system == FLEET:
        if controller == KINEMATIC:
            _stages_fleet_kinematic(fleet, held, K, y, y_new, y_stage, h, first, last, combination, reference, signals)
        elif controller == DYNAMIC:
            _stages_fleet_dynamic(fleet, held, K, y, y_new, y_stage, h, first, last, combination, reference, signals)
        else:
            _stages_fleet_adaptive(fleet, held, K, y, y_new, y_stage, h, first, last, combination, reference, signals)
    elif controller == KINEMATIC:
        _stages_plant_kinematic(fleet, held, K, y, y_new, y_stage, h, first, last, combination, reference, signals)
    elif controller == DYNAMIC:
        _stages_plant_dynamic(fleet, held, K, y, y_new, y_stage, h, first, last, combination, reference, signals)
    else:
        _stages_plant_adaptive(fleet, held, K, y, y_new, y_stage, h, first, last, combination, reference, signals)


@jit(inline=True)
def advance(
    controller: int,
    system: int,
    fleet: FleetArrays,
    held: np.ndarray,
    y: np.ndarray,
    f: np.ndarray,
    t: float,
    h_abs: float,
    t_end: float,
    t_out: np.ndarray,
    sample: int,
    tolerances: Tolerances,
    states_out: np.ndarray,
    nfev: int,
    accepted: int,
    rejected: int,
) -> Integration:
    """Integrate from ``(t, y)`` to ``t_end``, writing the state at the output times ``t_out[sample:]``
    into ``states_out`` (the counts so far are ``nfev``, ``accepted``, ``rejected``).

    With ``h_abs > 0``, ``(t, y)`` is the start of a step whose size is ``h_abs`` and ``f`` is
    ``ẏ(t, y)`` (the ensemble engine hands a run's last steps over so); with ``h_abs = 0``, ``f``
    and the first step are computed first (SciPy's initial step rule). ``y`` and ``f`` are
    updated in place. ``controller`` and ``system`` (FLEET, PLANT) are constants at every call
    site; ``held`` is the plant's held force (N, 2) (unused for FLEET).
    """
    n = y.size
    rtol, atol, bound, max_steps = tolerances.rtol, tolerances.atol, tolerances.bound, tolerances.max_steps
    signals = np.empty((fleet.parents.size, SIGNAL_COLUMNS))
    K = np.empty((N_STAGES_EXTENDED, n))
    y_new = np.empty(n)
    y_stage = np.empty(n)
    scale = np.empty(n)
    err5 = np.empty(n)
    err3 = np.empty(n)
    combination = np.empty(n)
    dense = np.empty((INTERPOLATOR_POWER, n))
    n_out = t_out.size
    times = np.empty(REFERENCE_COLUMNS)
    reference = np.empty(REFERENCE_ROWS * REFERENCE_COLUMNS)
    depth = max(fleet.stack.shape[0], 1)
    wide_stack = np.empty(2 * depth * REFERENCE_COLUMNS)
    known = np.empty(3 * depth)

    if h_abs <= 0.0:  # Initial step: Hairer, Norsett & Wanner, Sec. II.4, as SciPy
        interval = abs(t_end - t)
        h0 = d1 = 0.0
        for probe in range(2):  # f(t, y) first, then f(t + h0, y + h0 f)
            times[0] = t + h0
            reference_columns(fleet, times, 1, REFERENCE_COLUMNS, wide_stack, known, reference)
            for j in range(n):
                y_stage[j] = y[j] + h0 * f[j] if probe else y[j]
            _stages(controller, system, fleet, held, K, y, y_new, y_stage, 0.0, 0, 1, combination, reference,
                    signals)  # fmt: skip
            nfev += 1
            if probe:
                break
            for j in range(n):
                f[j] = K[0, j]
            bad = _first_bad(f, np.inf)
            if bad >= 0:
                return Integration(DIVERGED, t, bad, sample, nfev, accepted, rejected)
            for j in range(n):
                scale[j] = atol + abs(y[j]) * rtol
            d1 = _rms(f / scale)
            h0 = first_guess(_rms(y / scale), d1, interval)
        d2 = _rms((K[0] - f) / scale) / h0
        h_abs = initial_step(h0, d1, d2, interval)

    while t < t_end:
        if accepted >= max_steps:
            return Integration(TOO_MANY_STEPS, t, -1, sample, nfev, accepted, rejected)
        min_step = smallest_step(t)
        h_abs = max(h_abs, min_step)
        step_rejected = False
        while True:  # attempts of this step, smaller after each rejection
            if h_abs < min_step:
                return Integration(FAILED, t, -1, sample, nfev, accepted, rejected)
            t_new = min(t + h_abs, t_end)
            h = t_new - t
            h_abs = abs(h)
            for j in range(n):
                K[0, j] = f[j]  # the first stage is f: no evaluation
            # The reference's signals at the 12 evaluations' times in one pass, then the stages; the
            # 12th evaluation is at the step's end, at y_new.
            for s in range(1, N_STAGES):
                times[s - 1] = t + C[s] * h
            for c in range(N_STAGES - 1, REFERENCE_COLUMNS):
                times[c] = t + h  # the 13th evaluation's time, then padding
            reference_columns(fleet, times, REFERENCE_COLUMNS, REFERENCE_COLUMNS, wide_stack, known, reference)
            _stages(controller, system, fleet, held, K, y, y_new, y_stage, h, 1, N_STAGES + 1, combination,
                    reference, signals)  # fmt: skip
            nfev += N_STAGES

            for j in range(n):
                scale[j] = atol + max(abs(y[j]), abs(y_new[j])) * rtol
            combine_rows(K, N_STAGES + 1, E5, err5)
            combine_rows(K, N_STAGES + 1, E3, err3)
            for j in range(n):
                err5[j] /= scale[j]
                err3[j] /= scale[j]
            norm = error_norm(dot_self(err5), dot_self(err3), h, n)
            if not np.isfinite(norm):
                bad = _first_bad(y_new, np.inf)
                for k in range(N_STAGES + 1):
                    if bad < 0:
                        bad = _first_bad(K[k], np.inf)
                return Integration(DIVERGED, t, bad, sample, nfev, accepted, rejected)
            accept, factor = step_factor(norm, step_rejected)
            h_abs *= factor
            if accept:
                break
            step_rejected = True
            rejected += 1
        accepted += 1

        if sample < n_out and t_out[sample] <= t_new:
            # scipy's Dop853DenseOutput: three more stages, then F[3:] = D @ K summed stage by stage
            # (the lanes' order)
            extra = N_STAGES_EXTENDED - N_STAGES - 1
            for c in range(extra):
                times[c] = t + C[N_STAGES + 1 + c] * h
            reference_columns(fleet, times, extra, REFERENCE_COLUMNS, wide_stack, known, reference)
            _stages(controller, system, fleet, held, K, y, y_new, y_stage, h, N_STAGES + 1, N_STAGES_EXTENDED,
                    combination, reference, signals)  # fmt: skip
            nfev += extra
            for r in range(INTERPOLATOR_POWER - 3):
                for j in range(n):
                    dense[3 + r, j] = 0.0
                for s in range(N_STAGES_EXTENDED):
                    weight = D[r, s]
                    if weight != 0.0:
                        for j in range(n):
                            dense[3 + r, j] += weight * K[s, j]
            for j in range(n):
                delta = y_new[j] - y[j]
                dense[0, j] = delta
                dense[1, j] = h * K[0, j] - delta
                dense[2, j] = 2.0 * delta - h * (K[N_STAGES, j] + K[0, j])
                for r in range(3, INTERPOLATOR_POWER):
                    dense[r, j] *= h
            while sample < n_out and t_out[sample] <= t_new:
                x = (t_out[sample] - t) / h
                for j in range(n):
                    acc = 0.0
                    for i in range(INTERPOLATOR_POWER):
                        acc += dense[INTERPOLATOR_POWER - 1 - i, j]
                        acc *= x if i % 2 == 0 else 1.0 - x
                    states_out[sample, j] = acc + y[j]
                sample += 1

        # The step is taken: (t, y) moves on; a state past the bound stops the run.
        bad = _first_bad(y_new, bound)
        for j in range(n):
            y[j] = y_new[j]
            f[j] = K[N_STAGES, j]
        t = t_new
        if bad >= 0:
            return Integration(DIVERGED, t, bad, sample, nfev, accepted, rejected)
    return Integration(FINISHED, t, -1, sample, nfev, accepted, rejected)


# The closed loop's stepper, one compiled copy per controller (the controller a constant of each,
# so the law's selects fold): the scalar engine's runs and the lanes' runs finishing alone.
@jit
def advance_kinematic(fleet, y, f, t, h_abs, t_end, t_out, sample, tolerances, states_out, nfev, accepted, rejected):
    held = np.empty((0, 2))
    return advance(KINEMATIC, FLEET, fleet, held, y, f, t, h_abs, t_end, t_out, sample, tolerances, states_out,
                   nfev, accepted, rejected)  # fmt: skip


@jit
def advance_dynamic(fleet, y, f, t, h_abs, t_end, t_out, sample, tolerances, states_out, nfev, accepted, rejected):
    held = np.empty((0, 2))
    return advance(DYNAMIC, FLEET, fleet, held, y, f, t, h_abs, t_end, t_out, sample, tolerances, states_out,
                   nfev, accepted, rejected)  # fmt: skip


@jit
def advance_adaptive(fleet, y, f, t, h_abs, t_end, t_out, sample, tolerances, states_out, nfev, accepted, rejected):
    held = np.empty((0, 2))
    return advance(ADAPTIVE, FLEET, fleet, held, y, f, t, h_abs, t_end, t_out, sample, tolerances, states_out,
                   nfev, accepted, rejected)  # fmt: skip


@jit(inline=True)
def advance_fleet(controller, fleet, y, f, t, h_abs, t_end, t_out, sample, tolerances, states_out, nfev, accepted,
                  rejected) -> Integration:  # fmt: skip
    """:func:`advance` of the closed loop under ``controller`` (a value known only at run time)."""
    if controller == KINEMATIC:
        return advance_kinematic(fleet, y, f, t, h_abs, t_end, t_out, sample, tolerances, states_out, nfev,
                                 accepted, rejected)  # fmt: skip
    if controller == DYNAMIC:
        return advance_dynamic(fleet, y, f, t, h_abs, t_end, t_out, sample, tolerances, states_out, nfev,
                               accepted, rejected)  # fmt: skip
    return advance_adaptive(fleet, y, f, t, h_abs, t_end, t_out, sample, tolerances, states_out, nfev, accepted,
                            rejected)  # fmt: skip


KERNELS = {KINEMATIC: advance_kinematic, DYNAMIC: advance_dynamic, ADAPTIVE: advance_adaptive}
"""The compiled integrator of each controller."""


def prepare(fleet: FleetArrays, y0: np.ndarray, t_out: np.ndarray, states_out: np.ndarray) -> tuple[float, float]:
    """Compile or load :func:`integrate`'s kernel for these arrays before it runs (so that its time
    is the integration's alone): ``(compile_s, load_s)``, see :func:`leaderfollower.engine.warm.prepare`."""
    from leaderfollower.engine.warm import prepare as prepare_kernel  # noqa: PLC0415

    if fleet.controller in _PREPARED:  # typing the arguments again would cost a study of short
        return 0.0, 0.0  # runs a tenth of its time
    tolerances = Tolerances(1.0, 1.0, 1.0, 1)
    y0 = np.ascontiguousarray(y0, dtype=float)
    arguments = (fleet, y0, y0, 0.0, 0.0, 1.0, t_out, 0, tolerances, states_out, 0, 0, 0)
    seconds = prepare_kernel(KERNELS[fleet.controller], arguments)
    _PREPARED.add(fleet.controller)
    return seconds


_PREPARED: set[int] = set()
"""The controllers whose kernel :func:`prepare` has made ready in this process."""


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
) -> Integration:
    """Integrate the fleet from ``(t0, y0)`` to ``t_end``, sampling the state at ``t_out`` into
    ``states_out`` (len(t_out), n); see :class:`Integration` for what it returns."""
    tolerances = Tolerances(float(rtol), float(atol), float(bound), int(max_steps))
    y = np.array(y0, dtype=float)  # advanced in place
    f = np.empty(y.size)
    return KERNELS[fleet.controller](
        fleet, y, f, float(t0), 0.0, float(t_end), t_out, 0, tolerances, states_out, 0, 0, 0
    )
