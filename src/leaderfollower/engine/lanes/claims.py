"""The run queue as the compiled lanes see it: claiming runs, the hand-over pool's lock, and the
marks of ended runs (the Python side is :class:`leaderfollower.engine.ensemble.RunQueue`)."""

from __future__ import annotations

import numpy as np

from leaderfollower._jit import jit
from leaderfollower.engine._atomic import compare_exchange, load_acquire, store_release
from leaderfollower.engine.lanes.layout import (
    ENDED,
    FLAG_FRESH,
    FLAG_HANDED,
    HARVESTED,
    LF_H_ABS,
    LF_T,
    LI_FLAGS,
    LI_RUN,
    Q_HANDED,
    Q_LOCK,
    Q_NEXT,
    Q_PUBLISHED,
    Q_STOP,
)
from leaderfollower.engine.lanes.workspace import copy_run, lane_state


@jit(specialise=True)
def claim(queue) -> int:
    """The next run whose initial state is published, taken for this thread (no other takes it),
    or -1 when none is published yet or the call stops."""
    while load_acquire(queue, Q_STOP) == 0:
        run = load_acquire(queue, Q_NEXT)
        if run >= load_acquire(queue, Q_PUBLISHED):
            return -1
        if compare_exchange(queue, Q_NEXT, run, run + 1):
            return run
    return -1


@jit(specialise=True)
def exhausted(queue, runs: int) -> bool:
    """Whether no run is left for any thread to take: all taken, or the call stops."""
    return load_acquire(queue, Q_STOP) != 0 or load_acquire(queue, Q_NEXT) >= runs


@jit(specialise=True)
def lock(queue) -> None:
    """Take the hand-over pool's lock (a spin lock: it is held for a few loads and stores)."""
    while not compare_exchange(queue, Q_LOCK, 0, 1):
        pass


@jit(specialise=True)
def hand_over(w, k, queue, pool) -> None:
    """Put lane ``k``'s run, at the start of a step, in the hand-over pool."""
    run = w.lane_int[LI_RUN, k]
    copy_run(pool, run, lane_state(w), k)
    lock(queue)
    count = queue[Q_HANDED]
    pool.runs[count] = run
    queue[Q_HANDED] = count + 1
    store_release(queue, Q_LOCK, 0)


@jit(specialise=True)
def take_handed(w, k, queue, pool, t_end) -> bool:
    """Load the hand-over pool's longest run (by its steps left at its step size) into lane ``k``;
    whether there was one."""
    lock(queue)
    count = queue[Q_HANDED]
    best, longest = -1, -1.0
    for e in range(count):
        run = pool.runs[e]
        left = (t_end - pool.lane_float[LF_T, run]) / pool.lane_float[LF_H_ABS, run]
        if left > longest:
            best, longest = e, left
    run = -1
    if best >= 0:
        run = pool.runs[best]
        pool.runs[best] = pool.runs[count - 1]
        queue[Q_HANDED] = count - 1
    store_release(queue, Q_LOCK, 0)
    if run < 0:
        return False
    copy_run(lane_state(w), k, pool, run)
    w.lane_int[LI_FLAGS, k] = FLAG_FRESH | FLAG_HANDED
    return True


@jit(specialise=True, error_model="python")
def harvest(ended: np.ndarray, out: np.ndarray) -> int:
    """The runs marked ended since the last harvest, into ``out``; their count. One thread
    harvests a queue: it reads each mark with acquire (so the run's results are visible to it)
    and marks the run read."""
    count = 0
    for run in range(ended.size):
        if load_acquire(ended, run) == ENDED:
            ended[run] = HARVESTED
            out[count] = run
            count += 1
    return count
