"""The stages of the lanes' attempts and their output samples: DOP853's stage combinations and
dense output in every lane, and the outcomes accumulated at each output time a step passed
(:func:`leaderfollower.engine.results.accumulate_outcome`, the one reduction of the outcomes), so
that no trajectory is stored."""

from __future__ import annotations

import numpy as np
from numba import int64, uint64

from leaderfollower._jit import jit
from leaderfollower.core.layout import ADAPTIVE, KINEMATIC, REFERENCE_SIZE, THETA_HAT
from leaderfollower.engine.lanes.field import errors_lanes, given_rhs, lanes_rhs, reference_table
from leaderfollower.engine.lanes.layout import (
    FULL_WIDTH,
    LANES,
    LF_DISTANCE,
    LF_T,
    LI_RUN,
    LI_SAMPLE,
    OUT_FINAL_E,
    OUT_PEAK_TAU,
    OUT_SETTLE,
    OUT_THETA_TILDE,
    OUTCOMES,
    SIG_E,
    SIG_ROWS,
    SIG_TAU,
    STRIDES,
    row,
)
from leaderfollower.engine.lanes.openblas import ddot_lanes, gemv_lanes
from leaderfollower.engine.results import accumulate_outcome
from leaderfollower.engine.stepping import E3, E5, INTERPOLATOR_POWER, N_STAGES, N_STAGES_EXTENDED, A, C, D


@jit(inline=True)
def combine(stages, n, count, weights, y, h_rows, out) -> None:
    """``out = y + np.dot(stages[:count].T, weights[:count]) * h`` per lane, as SciPy forms it
    (``h_rows``: each lane's step in every row)."""
    gemv_lanes(stages, n, count, weights, out)
    for q in range(uint64(n * LANES)):
        out[q] = y[q] + out[q] * h_rows[q]


@jit(inline=True)
def compute_stages(controller, fleet, w, first, last, n, end) -> None:
    """Stages ``first .. last-1`` of every lane: their states, then the vector field. The
    reference's signals at all their times come first, in one pass (:func:`_reference_table`),
    with those at the end of the step after them if ``end`` (the 13th evaluation's, column
    ``last - first`` of the table). Every pass computes all LANES lanes, the inactive ones on
    stale values (never read): see :data:`FULL_WIDTH`."""
    t, h, t_table = w.lane_float[LF_T], w.h, w.t_table
    for s in range(first, last):
        o = uint64((s - first) * LANES)
        for k in range(uint64(LANES)):
            t_table[o + k] = t[k] + C[s] * h[k]
    columns = last - first
    if end:
        o = uint64(columns * LANES)
        for k in range(uint64(LANES)):
            t_table[o + k] = t[k] + h[k]
        columns += 1
    reference_table(fleet, t_table, columns * LANES, w.wide_stack, w.known, w.ref_table)
    for s in range(first, last):
        combine(w.stages, n, s, A[s], w.y, w.h_rows, w.y_stage)
        given_rhs(controller, fleet, w.ref_table, s - first, w.y_stage, 0, w.stages, s * n, w.sig, w.scr, 0, FULL_WIDTH)


@jit(inline=True)
def error_sums(w, n, rtol, atol) -> None:
    """Per lane, the squared norms of SciPy's 5th- and 3rd-order error estimates, scaled: the
    ``np.dot`` of the stages with E5 and E3, divided by the scale, then ``ddot`` of each with
    itself, in OpenBLAS's orders (as dop853.integrate and SciPy form them)."""
    stages, y, y_new = w.stages, w.y, w.y_new
    err5, err3 = w.err5, w.err3
    gemv_lanes(stages, n, N_STAGES + 1, E5, err5)
    gemv_lanes(stages, n, N_STAGES + 1, E3, err3)
    for q in range(uint64(n * LANES)):
        scale = atol + max(abs(y[q]), abs(y_new[q])) * rtol
        err5[q] = err5[q] / scale
        err3[q] = err3[q] / scale
    ddot_lanes(err5, n, w.sum5, w.dot_acc)
    ddot_lanes(err3, n, w.sum3, w.dot_acc)


@jit(specialise=True)
def dense_output(w, n) -> None:
    """The coefficients of DOP853's dense output (scipy's Dop853DenseOutput) in every lane."""
    stages, dense, y, y_new, h = w.stages, w.dense, w.y, w.y_new, w.h_rows
    size = uint64(n * LANES)
    for r in range(INTERPOLATOR_POWER - 3):
        o_r = uint64((3 + r) * n * LANES)
        for q in range(size):
            dense[o_r + q] = 0.0
        for s in range(N_STAGES_EXTENDED):
            weight = D[r, s]
            if weight != 0.0:
                o_s = uint64(s * n * LANES)
                for q in range(size):
                    dense[o_r + q] += weight * stages[o_s + q]
        for q in range(size):
            dense[o_r + q] *= h[q]
    o1, o2, o_k12 = row(n), row(2 * n), row(N_STAGES * n)
    for q in range(size):
        delta = y_new[q] - y[q]
        dense[q] = delta
        dense[o1 + q] = h[q] * stages[q] - delta
        dense[o2 + q] = 2.0 * delta - h[q] * (stages[o_k12 + q] + stages[q])


@jit(specialise=True)
def interpolate_slots(w, n, k, first, count) -> None:
    """Lane ``k``'s dense output at the fractions ``x_sample[first : first + count]`` of its step,
    into those columns of ``y_sample`` (a lane passes several output times in a long step: the
    loop over them vectorises)."""
    dense, y, out, xs = w.dense, w.y, w.y_sample, w.x_sample
    for j in range(n):
        o = row(j)  # unsigned: with a signed row offset, the stores below compiled to scatters
        c6, c5, c4 = dense[(6 * n + j) * LANES + k], dense[(5 * n + j) * LANES + k], dense[(4 * n + j) * LANES + k]
        c3, c2, c1 = dense[(3 * n + j) * LANES + k], dense[(2 * n + j) * LANES + k], dense[(n + j) * LANES + k]
        c0, y0 = dense[j * LANES + k], y[j * LANES + k]
        for q in range(uint64(first), uint64(first + count)):
            x = xs[q]
            x1 = 1.0 - x
            acc = c6 * x
            acc = (acc + c5) * x1
            acc = (acc + c4) * x
            acc = (acc + c3) * x1
            acc = (acc + c2) * x
            acc = (acc + c1) * x1
            acc = (acc + c0) * x
            out[o + q] = acc + y0


@jit(specialise=True)
def record_samples(controller, fleet, w, slots, tolerance, states_out) -> None:
    """Accumulate the outcomes of the ``slots`` samples (states and signals in the columns of the
    sample tables) into their lanes, in queue order: per lane, time order.

    The arithmetic of results._outcome, in time order: ``|e|`` at the last sample, the time from
    which ``|e|`` stays below ``tolerance`` (a sample above it restarts the clock), the largest
    ``|τ|``, ``|Θ̃|`` at the last sample, and the largest ``|e|`` at the first sample. The norms
    are computed for all slots at once, then reduced slot by slot.
    """
    sig, acc, y, norms = w.sig, w.acc, w.y_sample, w.slot_norms
    stride = STRIDES[controller]
    o_e, o_tau, o_tilde = row(0), row(1), row(2)
    for i in range(fleet.parents.size):
        own = i * SIG_ROWS
        a = i * OUTCOMES
        o_th, o_x, o_y = row(own + SIG_E), row(own + SIG_E + 1), row(own + SIG_E + 2)
        o_t1, o_t2 = row(own + SIG_TAU), row(own + SIG_TAU + 1)
        for q in range(uint64(slots)):
            norms[o_e + q] = np.sqrt(sig[o_th + q] ** 2 + sig[o_x + q] ** 2 + sig[o_y + q] ** 2)
            norms[o_tau + q] = np.sqrt(sig[o_t1 + q] ** 2 + sig[o_t2 + q] ** 2)
        if controller == ADAPTIVE:
            h = REFERENCE_SIZE + i * stride + THETA_HAT
            o_m1, o_m2, o_c = row(h), row(h + 1), row(h + 2)
            m1, m2, c = fleet.params[i, 0], fleet.params[i, 1], fleet.params[i, 2]
            for q in range(uint64(slots)):
                norms[o_tilde + q] = np.sqrt((y[o_m1 + q] - m1) ** 2 + (y[o_m2 + q] - m2) ** 2 + (y[o_c + q] - c) ** 2)
        for q in range(slots):
            k = w.slot_lane[q]
            norm = norms[q]
            if w.slot_sample[q] == 0:
                w.lane_float[LF_DISTANCE, k] = max(w.lane_float[LF_DISTANCE, k], norm)
            acc[a + OUT_FINAL_E, k], acc[a + OUT_SETTLE, k], acc[a + OUT_PEAK_TAU, k] = accumulate_outcome(
                acc[a + OUT_FINAL_E, k], acc[a + OUT_SETTLE, k], acc[a + OUT_PEAK_TAU, k], norm, norms[LANES + q],
                w.t_sample[q], tolerance,
            )  # fmt: skip
            if controller == ADAPTIVE:
                acc[a + OUT_THETA_TILDE, k] = norms[2 * LANES + q]
    if states_out.shape[0] > 0:
        for q in range(slots):
            run = w.lane_int[LI_RUN, w.slot_lane[q]]
            for j in range(y.size // LANES):
                states_out[run, w.slot_sample[q], j] = y[j * LANES + q]


@jit(inline=True)
def flush_samples(controller, fleet, w, slots, tolerance, states_out) -> None:
    """The vector field at the ``slots`` interpolated samples, side by side, then each sample's
    outcomes into its lane's accumulators, in the order the samples were queued (per lane, time
    order)."""
    if controller == KINEMATIC:  # the outcomes need only e: no vector field
        errors_lanes(fleet, w.y_sample, w.sig, 0, FULL_WIDTH)
    else:
        lanes_rhs(
            controller, fleet, w.t_sample, w.y_sample, 0, w.dy_sample, 0, w.sig, w.scr, w.stack, w.known, 0, FULL_WIDTH
        )
    record_samples(controller, fleet, w, slots, tolerance, states_out)


@jit(inline=True)
def flush_full(controller, fleet, w, slots, tolerance, states_out) -> int:
    """Evaluate the queued slots when all LANES are taken; the slots still queued."""
    if slots < LANES:
        return slots
    flush_samples(controller, fleet, w, slots, tolerance, states_out)
    return 0


@jit(specialise=True)
def queue_step_samples(x_sample, t_sample, slot_lane, slot_sample, t_out, first, take, sample, lane, t, h) -> None:
    """Queue output samples ``sample .. sample+take-1`` of lane ``lane``, whose step from ``t``
    is ``h``, in slots ``first ..``: their times, and their fractions of the step. The indices
    are unsigned: with signed ones, this loop compiled to gathers and scatters."""
    for q in range(uint64(first), uint64(first + take)):
        at = t_out[uint64(sample) + (q - uint64(first))]
        x_sample[q] = (at - t) / h
        t_sample[q] = at
        slot_lane[q] = lane
        slot_sample[q] = sample + int64(q - uint64(first))


@jit(specialise=True)
def sample_entries(controller, fleet, w, src, entries, t_out, tolerance, states_out) -> None:
    """The output samples of columns ``0 .. entries-1`` of ``src``'s step tables (``w`` itself or
    the pending tables), from their dense output, queued a slot each (a lane's in time order) and
    evaluated LANES slots at a time into the accumulators of their lanes in ``w``."""
    n = src.y.size // LANES
    slots = 0
    for e in range(entries):
        sample, stop, lane = src.entry_first[e], src.entry_stop[e], src.entry_lane[e]
        t, h = src.lane_float[LF_T, e], src.h[e]
        while sample < stop:
            first = slots
            take = min(LANES - slots, stop - sample)
            queue_step_samples(
                w.x_sample, w.t_sample, w.slot_lane, w.slot_sample, t_out, first, take, sample, lane, t, h
            )
            slots += take
            sample += take
            interpolate_slots(src, n, e, first, take)
            slots = flush_full(controller, fleet, w, slots, tolerance, states_out)
    if slots > 0:
        flush_samples(controller, fleet, w, slots, tolerance, states_out)


@jit(specialise=True)
def defer(w, pw, k, p) -> None:
    """Copy what lane ``k``'s dense output needs of its accepted step (its state before and after,
    its step, stages 0 .. 12 and the samples it passed) into column ``p`` of the pending tables."""
    n = w.y.size // LANES
    for j in range(n):
        q, r = j * LANES + k, j * LANES + p
        pw.y[r] = w.y[q]
        pw.y_new[r] = w.y_new[q]
        pw.h_rows[r] = w.h_rows[q]
    for j in range((N_STAGES + 1) * n):
        pw.stages[j * LANES + p] = w.stages[j * LANES + k]
    pw.h[p] = w.h[k]
    pw.lane_float[LF_T, p] = w.lane_float[LF_T, k]
    pw.entry_lane[p] = k
    pw.entry_first[p] = w.entry_first[k]
    pw.entry_stop[p] = w.entry_stop[k]


@jit(specialise=True)
def flush_pending(controller, fleet, w, pw, pending, t_out, tolerance, states_out) -> None:
    """The dense output of the ``pending`` deferred steps side by side (their three more stages,
    as in the lanes), then their output samples."""
    n = w.y.size // LANES
    compute_stages(controller, fleet, pw, N_STAGES + 1, N_STAGES_EXTENDED, n, False)
    dense_output(pw, n)
    sample_entries(controller, fleet, w, pw, pending, t_out, tolerance, states_out)


@jit(specialise=True)
def record_states(controller, fleet, w, k, states, t_out, first, stop, tolerance, states_out) -> None:
    """The outcomes of lane ``k``'s run at output samples ``first .. stop-1``, whose states are
    rows ``first ..`` of ``states`` (computed elsewhere), through the sample slots."""
    slots = 0
    for sample in range(first, stop):
        for j in range(states.shape[1]):
            w.y_sample[j * LANES + slots] = states[sample, j]
        # its state is given: the fraction of a step (t = 0, h = 1) is not used
        queue_step_samples(w.x_sample, w.t_sample, w.slot_lane, w.slot_sample, t_out, slots, 1, sample, k, 0.0, 1.0)
        slots = flush_full(controller, fleet, w, slots + 1, tolerance, states_out)
    if slots > 0:
        flush_samples(controller, fleet, w, slots, tolerance, states_out)


@jit(specialise=True)
def record_initial(controller, fleet, w, k, y0s, t_out, tolerance, states_out) -> None:
    """The outcomes of lane ``k``'s run at its initial state, as its only sample (a run that stops
    within its first step: the scalar engine's rule, engine.simulation.integrate_compiled)."""
    run = w.lane_int[LI_RUN, k]
    record_states(controller, fleet, w, k, y0s[run : run + 1], t_out, 0, 1, tolerance, states_out)
    w.lane_int[LI_SAMPLE, k] = 1
