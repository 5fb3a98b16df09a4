"""The lanes' stepper: each lane its own DOP853, all lanes' attempts in lockstep.

:func:`integrate_runs` keeps ``LANES`` runs in flight: every lane computes the 12 stages of an
attempt with the others, then applies the step logic of :mod:`leaderfollower.engine.stepping`
(SciPy's error norm, accept/reject and step factor) on its own, from its own initial step. A
finished lane takes the next run from the queue; when none is left, the last active lane moves into
the gap; the last few runs go to the hand-over pool and finish alone in the scalar engine
(:func:`leaderfollower.engine.dop853.advance`: the same steps). The controller is a constant of
the compiled code: one kernel per controller (``integrate_runs_kinematic`` and so on).
"""

from __future__ import annotations

import numpy as np
from numba import uint64

from leaderfollower._jit import jit
from leaderfollower.core.closedloop import FleetArrays
from leaderfollower.core.layout import ADAPTIVE, DYNAMIC, KINEMATIC
from leaderfollower.engine._atomic import store_release
from leaderfollower.engine.dop853 import advance_fleet
from leaderfollower.engine.lanes.claims import claim, exhausted, hand_over, take_handed
from leaderfollower.engine.lanes.field import given_rhs, lanes_rhs
from leaderfollower.engine.lanes.intrinsics import borrowed, cycle_counter
from leaderfollower.engine.lanes.layout import (
    ALONE_BELOW,
    ENDED,
    FLAG_ACCEPT,
    FLAG_FRESH,
    FLAG_HANDED,
    FLAG_REJECTED,
    FULL_WIDTH,
    HANDED_OVER,
    LANES,
    LF_DISTANCE,
    LF_H_ABS,
    LF_MIN_STEP,
    LF_T,
    LF_T_NEW,
    LI_ACCEPTED,
    LI_BAD,
    LI_FLAGS,
    LI_NFEV,
    LI_REJECTED,
    LI_RUN,
    LI_SAMPLE,
    LI_STATUS,
    OUT_PEAK_TAU,
    OUT_SETTLE,
    OUTCOMES,
    RES_ACCEPTED,
    RES_BAD,
    RES_DISTANCE,
    RES_NFEV,
    RES_REJECTED,
    RES_RETIRED,
    RES_SAMPLES,
    RES_STATUS,
    RES_T_STOP,
    RUNNING,
    row,
)
from leaderfollower.engine.lanes.openblas import ddot
from leaderfollower.engine.lanes.samples import (
    combine,
    compute_stages,
    defer,
    dense_output,
    error_sums,
    flush_pending,
    record_initial,
    record_states,
    sample_entries,
)
from leaderfollower.engine.lanes.workspace import Handovers, Workspace, first_bad_lane, move_lane
from leaderfollower.engine.stepping import (
    DIVERGED,
    FAILED,
    FINISHED,
    N_STAGES,
    N_STAGES_EXTENDED,
    TOO_MANY_STEPS,
    B,
    Tolerances,
    error_norm,
    first_guess,
    initial_step,
    smallest_step,
    step_factor,
)


@jit(specialise=True)
def start_lane(controller, fleet, w, k, run, y0s, t0, t_end, rtol, atol) -> None:
    """Load run ``run`` into lane ``k``: f(t0, y0) and the initial step (dop853.integrate's rule)."""
    n = y0s.shape[1]
    y, f, y_stage, stages = w.y, w.f, w.y_stage, w.stages
    lf, li = w.lane_float, w.lane_int
    for j in range(n):
        y[j * LANES + k] = y0s[run, j]
    for r in range(li.shape[0]):
        li[r, k] = 0
    li[LI_RUN, k] = run
    li[LI_STATUS, k] = RUNNING
    li[LI_BAD, k] = -1
    li[LI_FLAGS, k] = FLAG_FRESH
    lf[LF_T, k] = t0
    lf[LF_DISTANCE, k] = 0.0
    for r in range(w.acc.shape[0]):
        w.acc[r, k] = np.nan
    for i in range(w.acc.shape[0] // OUTCOMES):
        w.acc[i * OUTCOMES + OUT_PEAK_TAU, k] = 0.0
    w.t_eval[k] = t0
    lanes_rhs(controller, fleet, w.t_eval, y, 0, f, 0, w.sig, w.scr, w.stack, w.known, k, k + 1)
    li[LI_NFEV, k] = 1
    bad = first_bad_lane(f, 0, n, k, np.inf)
    if bad >= 0:
        li[LI_STATUS, k] = DIVERGED
        li[LI_BAD, k] = bad
        return
    interval = abs(t_end - t0)
    column = w.column  # the norms as dop853._rms forms them: ddot, in OpenBLAS's order
    for j in range(n):
        column[j] = y[j * LANES + k] / (atol + abs(y[j * LANES + k]) * rtol)
    d0 = np.sqrt(ddot(column)) / n**0.5
    for j in range(n):
        column[j] = f[j * LANES + k] / (atol + abs(y[j * LANES + k]) * rtol)
    d1 = np.sqrt(ddot(column)) / n**0.5
    h0 = first_guess(d0, d1, interval)
    for j in range(n):
        y_stage[j * LANES + k] = y[j * LANES + k] + h0 * f[j * LANES + k]
    w.t_eval[k] = t0 + h0
    lanes_rhs(controller, fleet, w.t_eval, y_stage, 0, stages, n, w.sig, w.scr, w.stack, w.known, k, k + 1)
    li[LI_NFEV, k] = 2
    for j in range(n):
        column[j] = (stages[(n + j) * LANES + k] - f[j * LANES + k]) / (atol + abs(y[j * LANES + k]) * rtol)
    d2 = np.sqrt(ddot(column)) / n**0.5 / h0
    lf[LF_H_ABS, k] = initial_step(h0, d1, d2, interval)


@jit(specialise=True)
def retire_lane(w, k, out_int, out_float, out_robot, ended) -> None:
    """Write the results of lane ``k``'s finished run, then mark it ended (``ended[run] = 1``,
    with release: a thread that reads the mark with acquire sees the results)."""
    li, lf = w.lane_int, w.lane_float
    run = li[LI_RUN, k]
    status = li[LI_STATUS, k]
    out_int[run, RES_STATUS] = status
    out_int[run, RES_BAD] = li[LI_BAD, k]
    out_int[run, RES_NFEV] = li[LI_NFEV, k]
    out_int[run, RES_ACCEPTED] = li[LI_ACCEPTED, k]
    out_int[run, RES_REJECTED] = li[LI_REJECTED, k]
    out_int[run, RES_SAMPLES] = li[LI_SAMPLE, k]
    out_int[run, RES_RETIRED] = cycle_counter()
    out_float[run, RES_T_STOP] = lf[LF_T, k]
    out_float[run, RES_DISTANCE] = lf[LF_DISTANCE, k] if li[LI_SAMPLE, k] > 0 else np.nan
    for i in range(out_robot.shape[1]):
        for q in range(OUTCOMES):
            out_robot[run, i, q] = w.acc[i * OUTCOMES + q, k]
        if status != FINISHED:
            out_robot[run, i, OUT_SETTLE] = np.nan  # as results.outcome: no settling time unless ok
    store_release(ended, run, ENDED)


@jit(specialise=True)
def finish_alone(controller, fleet, w, k, t_out, t_end, rtol, atol, bound, max_steps, tolerance, states_out) -> None:
    """Run lane ``k``'s remaining steps in the scalar engine, from the start of a step (the same
    steps: the vector field and the sums are bit-equal), then its outcomes at the output times it
    passed, through the sample slots."""
    li, lf = w.lane_int, w.lane_float
    n = w.y.size // LANES
    y, f = np.empty(n), np.empty(n)
    for j in range(n):
        y[j] = w.y[j * LANES + k]
        f[j] = w.f[j * LANES + k]
    first = li[LI_SAMPLE, k]
    states = np.empty((t_out.size, n))
    status, t_stop, bad, samples, nfev, accepted, rejected = advance_fleet(
        controller, fleet, y, f, lf[LF_T, k], lf[LF_H_ABS, k], t_end, t_out, first,
        Tolerances(rtol, atol, bound, max_steps), states, li[LI_NFEV, k], li[LI_ACCEPTED, k], li[LI_REJECTED, k],
    )  # fmt: skip
    record_states(controller, fleet, w, k, states, t_out, first, samples, tolerance, states_out)
    li[LI_STATUS, k] = status
    li[LI_BAD, k] = bad
    li[LI_SAMPLE, k] = samples
    li[LI_NFEV, k] = nfev
    li[LI_ACCEPTED, k] = accepted
    li[LI_REJECTED, k] = rejected
    lf[LF_T, k] = t_stop


@jit(specialise=True)
def integrate_runs(
    controller: int,
    fleet: FleetArrays,
    lanes: Workspace,
    pending_tables: Workspace,
    y0s: np.ndarray,
    t_out: np.ndarray,
    rtol: float,
    atol: float,
    bound: float,
    max_steps: int,
    tolerance: float,
    out_int: np.ndarray,
    out_float: np.ndarray,
    out_robot: np.ndarray,
    states_out: np.ndarray,
    queue: np.ndarray,
    ended: np.ndarray,
    pool: Handovers,
) -> None:
    """Integrate the runs of ``y0s`` (R, n) that this thread takes from ``queue``, from
    ``t_out[0]`` to ``t_out[-1]``, LANES at a time; return when its lanes are empty and no run
    is published for it and none waits in the hand-over ``pool`` (see :class:`RunQueue`: several
    threads can share one queue and its pool).

    Each run follows dop853.integrate's rules on its own; per run it writes ``out_int`` (R, 7:
    status, bad component, nfev, accepted, rejected, samples, time stamp at its end),
    ``out_float`` (R, 2: t_stop, initial distance) and ``out_robot`` (R, N, 4: final |e|,
    settling time below ``tolerance``, peak |τ|, final |Θ̃|), then marks it in ``ended`` (R,).
    ``states_out`` (R, T, n) receives the sampled states when it has R rows (for tests; pass
    shape (0, 0, 0) otherwise). ``lanes`` and ``pending_tables`` are the workspaces of
    :func:`workspaces`, the thread's own.
    """
    n = y0s.shape[1]
    runs = y0s.shape[0]
    n_out = t_out.size
    t0, t_end = t_out[0], t_out[-1]
    # Every array below is a borrowed view (see borrowed) of an argument: its owner is the caller's.
    w = borrowed(lanes)
    pw = borrowed(pending_tables)
    fleet = borrowed(fleet)
    y0s, t_out, out_int, out_float, out_robot = borrowed((y0s, t_out, out_int, out_float, out_robot))
    states_out, queue, ended, pool = borrowed((states_out, queue, ended, pool))
    lf, li = w.lane_float, w.lane_int
    y, f, y_new, stages = w.y, w.f, w.y_new, w.stages
    active = 0
    pending = 0  # columns of the pending tables in use

    while True:
        # Prepare every active lane's attempt; retire finished lanes, refilling or compacting.
        k = 0
        takes = True  # whether a run may be published for this thread (asked again every attempt)
        while k < active or (active < LANES and takes):
            if k >= active:  # an empty lane: start the next run, if one is published
                run = claim(queue)
                if run >= 0:
                    start_lane(controller, fleet, w, active, run, y0s, t0, t_end, rtol, atol)
                    active += 1
                elif active == 0 and take_handed(w, 0, queue, pool, t_end):
                    active = 1  # a run handed over by a thread (this one or another): alone, below
                else:
                    takes = False
                continue
            if li[LI_STATUS, k] == RUNNING:
                flags = li[LI_FLAGS, k]
                if flags & FLAG_FRESH:  # the start of a step (dop853.integrate's outer loop)
                    if active < ALONE_BELOW and exhausted(queue, runs):
                        if pending > 0:  # its deferred samples first: a lane's are in time order
                            flush_pending(controller, fleet, w, pw, pending, t_out, tolerance, states_out)
                            pending = 0
                        if flags & FLAG_HANDED:
                            finish_alone(
                                controller,
                                fleet,
                                w,
                                k,
                                t_out,
                                t_end,
                                rtol,
                                atol,
                                bound,
                                max_steps,
                                tolerance,
                                states_out,
                            )
                        else:  # to the pool, where the first thread with empty lanes takes it
                            hand_over(w, k, queue, pool)
                            li[LI_STATUS, k] = HANDED_OVER
                    elif li[LI_ACCEPTED, k] >= max_steps:
                        li[LI_STATUS, k] = TOO_MANY_STEPS
                    else:
                        t = lf[LF_T, k]
                        lf[LF_MIN_STEP, k] = smallest_step(t)
                        if lf[LF_H_ABS, k] < lf[LF_MIN_STEP, k]:
                            lf[LF_H_ABS, k] = lf[LF_MIN_STEP, k]
                        flags = 0
                if li[LI_STATUS, k] == RUNNING:
                    if lf[LF_H_ABS, k] < lf[LF_MIN_STEP, k]:
                        li[LI_STATUS, k] = FAILED
                    else:
                        t = lf[LF_T, k]
                        t_new = t + lf[LF_H_ABS, k]
                        if t_new > t_end:
                            t_new = t_end
                        lf[LF_T_NEW, k] = t_new
                        w.h[k] = t_new - t
                        lf[LF_H_ABS, k] = abs(t_new - t)
                        li[LI_FLAGS, k] = flags & FLAG_REJECTED
            if li[LI_STATUS, k] != RUNNING:
                if pending > 0:  # deferred samples go to their lanes before a lane is retired or moved
                    flush_pending(controller, fleet, w, pw, pending, t_out, tolerance, states_out)
                    pending = 0
                if li[LI_STATUS, k] != HANDED_OVER:
                    if li[LI_SAMPLE, k] == 0:  # stopped within its first step: y0 is its sample at t_out[0]
                        record_initial(controller, fleet, w, k, y0s, t_out, tolerance, states_out)
                    retire_lane(w, k, out_int, out_float, out_robot, ended)
                run = claim(queue) if takes else -1
                if run >= 0:
                    start_lane(controller, fleet, w, k, run, y0s, t0, t_end, rtol, atol)
                else:
                    takes = False
                    active -= 1
                    if k < active:
                        move_lane(w, active, k)
                continue  # prepare lane k again: a new run, or the one moved into it
            k += 1
        if active == 0:
            break

        # The 12 stages of every active lane, in lockstep, and the 13th at the new state.
        for j in range(n):
            o = row(j)
            for k in range(uint64(LANES)):
                w.h_rows[o + k] = w.h[k]
        for q in range(uint64(n * LANES)):
            stages[q] = f[q]
        compute_stages(controller, fleet, w, 1, N_STAGES, n, True)
        combine(stages, n, N_STAGES, B, y, w.h_rows, y_new)
        # at the step's end: the table's last column (_stages from stage 1 to N_STAGES - 1, then the end)
        given_rhs(
            controller, fleet, w.ref_table, N_STAGES - 1, y_new, 0, stages, N_STAGES * n, w.sig, w.scr, 0, FULL_WIDTH
        )

        # SciPy's error norm, then each lane's own accept/reject and next step size.
        error_sums(w, n, rtol, atol)
        sampled = 0  # accepted lanes whose step passed an output time
        for k in range(active, LANES):  # the inactive lanes keep the state they were left with
            w.mask[k] = 0.0
        for k in range(active):
            w.entry_first[k] = w.entry_stop[k] = 0
            li[LI_NFEV, k] += N_STAGES
            h = w.h[k]
            norm = error_norm(w.sum5[k], w.sum3[k], h, n)
            flags = li[LI_FLAGS, k]
            w.mask[k] = 0.0
            if not np.isfinite(norm):
                bad = first_bad_lane(y_new, 0, n, k, np.inf)
                for s in range(N_STAGES + 1):
                    if bad < 0:
                        bad = first_bad_lane(stages, s * n, n, k, np.inf)
                li[LI_STATUS, k] = DIVERGED
                li[LI_BAD, k] = bad
                continue
            accept, factor = step_factor(norm, (flags & FLAG_REJECTED) != 0)
            lf[LF_H_ABS, k] *= factor
            if accept:
                flags |= FLAG_ACCEPT
                w.mask[k] = 1.0
                sample = li[LI_SAMPLE, k]
                stop = sample
                while stop < n_out and t_out[stop] <= lf[LF_T_NEW, k]:
                    stop += 1
                if stop > sample:
                    w.entry_first[k], w.entry_stop[k] = sample, stop
                    li[LI_SAMPLE, k] = stop
                    li[LI_NFEV, k] += N_STAGES_EXTENDED - N_STAGES - 1
                    sampled += 1
            else:
                flags |= FLAG_REJECTED
                li[LI_REJECTED, k] += 1
            li[LI_FLAGS, k] = flags

        if 2 * sampled > LANES:
            # Most lanes passed an output time: three more stages for all lanes at once, DOP853's
            # dense output, then the samples (after those still pending: a lane's in time order).
            if pending > 0:
                flush_pending(controller, fleet, w, pw, pending, t_out, tolerance, states_out)
                pending = 0
            compute_stages(controller, fleet, w, N_STAGES + 1, N_STAGES_EXTENDED, n, False)
            dense_output(w, n)
            sample_entries(controller, fleet, w, w, active, t_out, tolerance, states_out)
        elif sampled > 0:
            # A few did (the adaptive loop's short steps): their steps wait in the pending tables,
            # whose dense output is computed LANES steps at a time, not for every lane each time.
            if pending + sampled > LANES:
                flush_pending(controller, fleet, w, pw, pending, t_out, tolerance, states_out)
                pending = 0
            for k in range(active):
                if w.entry_stop[k] > w.entry_first[k]:
                    defer(w, pw, k, pending)
                    pending += 1

        # Accepted lanes move on; a state past the bound stops its run (dop853.integrate's checks).
        mask = w.mask
        o_new = row(N_STAGES * n)
        for j in range(n):
            o = row(j)
            for k in range(uint64(LANES)):
                accept = mask[k] != 0.0
                y[o + k] = y_new[o + k] if accept else y[o + k]
                f[o + k] = stages[o_new + o + k] if accept else f[o + k]
        for k in range(active):
            if mask[k] == 0.0:
                continue
            li[LI_ACCEPTED, k] += 1
            lf[LF_T, k] = lf[LF_T_NEW, k]
            li[LI_FLAGS, k] = FLAG_FRESH
            bad = first_bad_lane(y, 0, n, k, bound)
            if bad >= 0:
                li[LI_STATUS, k] = DIVERGED
                li[LI_BAD, k] = bad
            elif lf[LF_T, k] >= t_end:
                li[LI_STATUS, k] = FINISHED


# One entry point per controller; the stepper behind them is compiled once, with the lanes and the
# one-run stepper (finish_alone) of every controller: the first study compiles them all.


@jit(specialise=True)
def integrate_runs_kinematic(*arguments) -> None:
    integrate_runs(KINEMATIC, *arguments)


@jit(specialise=True)
def integrate_runs_dynamic(*arguments) -> None:
    integrate_runs(DYNAMIC, *arguments)


@jit(specialise=True)
def integrate_runs_adaptive(*arguments) -> None:
    integrate_runs(ADAPTIVE, *arguments)


KERNELS = {KINEMATIC: integrate_runs_kinematic, DYNAMIC: integrate_runs_dynamic, ADAPTIVE: integrate_runs_adaptive}
"""The compiled lanes of each controller."""
