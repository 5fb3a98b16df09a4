"""The lanes' tables: a batch's workspace, the state that persists between attempts, and the
hand-over pool, with the copies between them."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from leaderfollower._jit import jit
from leaderfollower.core.closedloop import REFERENCE_ROWS, FleetArrays
from leaderfollower.engine.lanes.field import SCRATCH_ROWS, TABLE_WIDTH
from leaderfollower.engine.lanes.layout import LANES, OUTCOMES, SIG_ROWS
from leaderfollower.engine.stepping import INTERPOLATOR_POWER, N_STAGES_EXTENDED


class Workspace(NamedTuple):
    """The arrays of one batch's lanes (allocated once per call of :func:`integrate_runs`, by
    :func:`workspaces`)."""

    y: np.ndarray  # (n rows) state of each lane
    f: np.ndarray  # (n rows) ẏ at that state
    y_new: np.ndarray  # (n rows)
    y_stage: np.ndarray  # (n rows)
    stages: np.ndarray  # (16 n rows): stage s is rows s n ... s n + n - 1
    dense: np.ndarray  # (7 n rows): the dense-output polynomial
    sig: np.ndarray  # ((N + 1) SIG_ROWS rows)
    scr: np.ndarray  # (SCRATCH_ROWS rows)
    stack: np.ndarray  # (2 depth rows)
    known: np.ndarray  # (3 depth,) the signal evaluator's values common to all lanes
    t_table: np.ndarray  # (TABLE_WIDTH,) the times of an attempt's evaluations, LANES each
    ref_table: np.ndarray  # (REFERENCE_ROWS rows of TABLE_WIDTH) the reference's signals at them
    wide_stack: np.ndarray  # (2 depth rows of TABLE_WIDTH) the signal evaluator's stack for them
    t_eval: np.ndarray  # (LANES,) time of each lane's current evaluation
    y_sample: np.ndarray  # (n rows) interpolated states at output times, a slot per column
    dy_sample: np.ndarray  # (n rows) their ẏ (not used; lanes_rhs writes it)
    t_sample: np.ndarray  # (LANES,) the output time of each slot
    x_sample: np.ndarray  # (LANES,) its fraction of its lane's step
    slot_norms: np.ndarray  # (3 rows) |e|, |τ| and |Θ̃| of one robot at each slot
    slot_lane: np.ndarray  # (LANES,) the lane each slot samples
    slot_sample: np.ndarray  # (LANES,) and which of its output times
    h: np.ndarray  # (LANES,) step of the current attempt
    h_rows: np.ndarray  # (n rows) h repeated in every row, so that products with it are flat loops
    mask: np.ndarray  # (LANES,) 1.0 where the attempt was accepted
    sum5: np.ndarray  # (LANES,) and the rest: per-lane sums of the error norm
    sum3: np.ndarray
    err5: np.ndarray  # (n rows) the scaled error estimates
    err3: np.ndarray
    dot_acc: np.ndarray  # (48 rows) the accumulators of ddot_lanes
    column: np.ndarray  # (n,) one lane's vector, for _start_lane
    acc: np.ndarray  # (N * OUTCOMES, LANES) outcome accumulators
    lane_float: np.ndarray  # (5, LANES): see LF_*
    lane_int: np.ndarray  # (8, LANES): see LI_*
    # The output samples a column's step passed, entry_first .. entry_stop - 1, of lane entry_lane
    # (in the lanes' tables, the column's own lane; in the pending tables, the lane it came from).
    entry_lane: np.ndarray  # (LANES,)
    entry_first: np.ndarray  # (LANES,)
    entry_stop: np.ndarray  # (LANES,)


class Handovers(NamedTuple):
    """The hand-over pool of a queue: the last runs of a thread's lanes, at the start of a step,
    wait here for any thread to finish them alone (longest first), so that the threads share the
    scalar tail of a study. Column ``run`` of each table holds that run's lane (the tables of
    :class:`LaneState`, one column per run instead of one per lane)."""

    y: np.ndarray  # (n, R)
    f: np.ndarray  # (n, R)
    lane_float: np.ndarray  # (5, R)
    lane_int: np.ndarray  # (8, R)
    acc: np.ndarray  # (N * OUTCOMES, R)
    runs: np.ndarray  # (R,) the runs in the pool, queue[Q_HANDED] of them


class LaneState(NamedTuple):
    """What persists of the lanes' runs between attempts, as (rows, LANES) tables: views of a
    :class:`Workspace` (see :func:`lane_state`)."""

    y: np.ndarray
    f: np.ndarray
    lane_float: np.ndarray
    lane_int: np.ndarray
    acc: np.ndarray


@jit(inline=True)
def lane_state(w) -> LaneState:
    """The :class:`LaneState` of workspace ``w`` (its flat y and f as (n, LANES) views)."""
    n = w.y.size // LANES
    return LaneState(w.y.reshape((n, LANES)), w.f.reshape((n, LANES)), w.lane_float, w.lane_int, w.acc)


@jit(specialise=True)
def copy_run(dst, d: int, src, s: int) -> None:
    """Copy column ``s`` of ``src`` to column ``d`` of ``dst``: a run's state, counters and
    outcome accumulators (each a :class:`LaneState` or a :class:`Handovers`)."""
    for j in range(src.y.shape[0]):
        dst.y[j, d] = src.y[j, s]
        dst.f[j, d] = src.f[j, s]
    for r in range(src.lane_float.shape[0]):
        dst.lane_float[r, d] = src.lane_float[r, s]
    for r in range(src.lane_int.shape[0]):
        dst.lane_int[r, d] = src.lane_int[r, s]
    for r in range(src.acc.shape[0]):
        dst.acc[r, d] = src.acc[r, s]


@jit(specialise=True)
def first_bad_lane(a, first_row: int, n: int, k: int, bound: float) -> int:
    """Index of the first of ``n`` components of lane ``k`` from row ``first_row`` of ``a`` that
    is not finite or exceeds ``bound``, else -1."""
    for j in range(n):
        value = a[(first_row + j) * LANES + k]
        if not np.isfinite(value) or abs(value) > bound:
            return j
    return -1


@jit(specialise=True)
def move_lane(w, src: int, dst: int) -> None:
    """Copy everything that persists between attempts from lane ``src`` to lane ``dst``."""
    lanes = lane_state(w)
    copy_run(lanes, dst, lanes, src)


def workspaces(fleet: FleetArrays, n: int) -> tuple[Workspace, Workspace]:
    """The tables of one call of :func:`integrate_runs` for states of ``n`` components: the
    lanes', and the pending tables, where accepted steps wait for their dense output until LANES
    of them are queued (when few lanes pass an output time in an attempt). The pending tables
    have their own step tables and share the rest."""
    rows, depth = n * LANES, max(fleet.stack.shape[0], 1)
    lanes = Workspace(
        y=np.zeros(rows),
        f=np.zeros(rows),
        y_new=np.zeros(rows),
        y_stage=np.zeros(rows),
        stages=np.zeros(N_STAGES_EXTENDED * rows),
        dense=np.zeros(INTERPOLATOR_POWER * rows),
        sig=np.zeros((fleet.parents.size + 1) * SIG_ROWS * LANES),
        scr=np.zeros(SCRATCH_ROWS * LANES),
        stack=np.zeros(2 * depth * LANES),
        known=np.zeros(3 * depth),
        t_table=np.zeros(TABLE_WIDTH),
        ref_table=np.zeros(REFERENCE_ROWS * TABLE_WIDTH),
        wide_stack=np.zeros(2 * depth * TABLE_WIDTH),
        t_eval=np.zeros(LANES),
        y_sample=np.zeros(rows),
        dy_sample=np.zeros(rows),
        t_sample=np.zeros(LANES),
        x_sample=np.zeros(LANES),
        slot_norms=np.zeros(3 * LANES),
        slot_lane=np.zeros(LANES, dtype=np.int64),
        slot_sample=np.zeros(LANES, dtype=np.int64),
        h=np.zeros(LANES),
        h_rows=np.zeros(rows),
        mask=np.zeros(LANES),
        sum5=np.zeros(LANES),
        sum3=np.zeros(LANES),
        err5=np.zeros(rows),
        err3=np.zeros(rows),
        dot_acc=np.zeros(48 * LANES),
        column=np.zeros(n),
        acc=np.zeros((fleet.parents.size * OUTCOMES, LANES)),
        lane_float=np.zeros((5, LANES)),
        lane_int=np.zeros((8, LANES), dtype=np.int64),
        entry_lane=np.arange(LANES, dtype=np.int64),  # each column holds its own lane's step
        entry_first=np.zeros(LANES, dtype=np.int64),
        entry_stop=np.zeros(LANES, dtype=np.int64),
    )
    pending = lanes._replace(
        y=np.zeros(rows),
        y_new=np.zeros(rows),
        stages=np.zeros(N_STAGES_EXTENDED * rows),
        dense=np.zeros(INTERPOLATOR_POWER * rows),
        h=np.zeros(LANES),
        h_rows=np.zeros(rows),
        lane_float=np.zeros((5, LANES)),
        entry_lane=np.zeros(LANES, dtype=np.int64),
        entry_first=np.zeros(LANES, dtype=np.int64),
        entry_stop=np.zeros(LANES, dtype=np.int64),
    )
    return lanes, pending
