"""The layout of the lanes' tables: the lane count, the rows of the signal and scratch tables, the
status codes and the results' columns, in one place for every module of the lanes.

Every lane array is flat: row r of a (rows, LANES) table holds elements r * LANES ... r * LANES +
LANES - 1, and lane loops index it with unsigned integers. Both matter to LLVM: a signed index
gets a wraparound select that hides the access pattern, and rows at a constant distance from one
another form one group in its alias analysis, so the loops need few runtime checks.
"""

from __future__ import annotations

import numpy as np
from numba import uint64

from leaderfollower._jit import jit
from leaderfollower.core.layout import OMEGA, RHO, STRIDE, THETA, THETA_HAT, V, X, Y

LANES = 16
"""Runs integrated side by side by one thread (a compile-time constant of the kernels)."""

FULL_WIDTH = LANES
"""Lanes every pass of the vector field computes, however few are active (the others on stale
values, never read). LLVM compiles a lane loop to a vector body of several registers' width and
a scalar remainder: with 512-bit registers a pass over fewer lanes than the vector body runs the
scalar remainder, and costs more than a full pass (docs/performance.md)."""

ALONE_BELOW = 5
"""When fewer lanes than this are left and no run waits, each goes to the hand-over pool, where
the first thread with empty lanes finishes it alone in the scalar engine, longest first
(:func:`leaderfollower.engine.dop853.advance`, the same steps): an attempt of the lane tables
costs about as much for a few lanes as for all of them (the threshold measured in
docs/performance.md)."""

RUNNING = -1  # lane status while its run is under way (the others are dop853's codes)
NOT_STARTED = -2  # status of a run no lane took: its study stopped first

HANDED_OVER = -3  # lane status of a run put in the hand-over pool: another lane finishes it

# The run queue that the threads of one call share, an int64 array: the next run to take, how many
# runs' initial states are written (the count published by the thread that writes them), a stop
# flag, the lock of the hand-over pool and the runs in it; and each run's mark in ``ended``: 1 once
# its results are written, 2 once read.
Q_NEXT, Q_PUBLISHED, Q_STOP, Q_LOCK, Q_HANDED = 0, 1, 2, 3, 4
QUEUE_SIZE = 5
ENDED, HARVESTED = 1, 2

# Rows per robot of the lanes' signal table: what followers read of their leader and what the
# outcomes read of every robot. The reference has the last block: v_r, ω_r, their rates, p, ṗ.
SIG_V, SIG_W, SIG_AV, SIG_AW, SIG_E, SIG_TAU, SIG_P = 0, 1, 2, 3, 4, 7, 9
SIG_ROWS = 11

STRIDES = np.array(STRIDE)  # block sizes by controller code, an array (see core.closedloop)

# rows of lane_float and lane_int
LF_T, LF_H_ABS, LF_T_NEW, LF_MIN_STEP, LF_DISTANCE = range(5)
LI_RUN, LI_STATUS, LI_BAD, LI_NFEV, LI_ACCEPTED, LI_REJECTED, LI_SAMPLE, LI_FLAGS = range(8)
FLAG_FRESH, FLAG_REJECTED, FLAG_ACCEPT, FLAG_HANDED = 1, 2, 4, 8


# Outcome accumulators per robot (rows of ``acc``, robot-major) and the columns of the results.
OUT_FINAL_E, OUT_SETTLE, OUT_PEAK_TAU, OUT_THETA_TILDE = 0, 1, 2, 3
OUTCOMES = 4
# Integer results per run.
RES_STATUS, RES_BAD, RES_NFEV, RES_ACCEPTED, RES_REJECTED, RES_SAMPLES, RES_RETIRED = 0, 1, 2, 3, 4, 5, 6
INT_RESULTS = 7
# Float results per run.
RES_T_STOP, RES_DISTANCE = 0, 1
FLOAT_RESULTS = 2


def rows(first: int, count: int) -> tuple[np.uint64, ...]:
    """Element offsets of ``count`` consecutive rows from ``first``, as unsigned constants."""
    return tuple(np.uint64((first + q) * LANES) for q in range(count))


assert (X, Y, THETA, V, OMEGA, RHO, THETA_HAT) == (0, 1, 2, 3, 4, 5, 6)
assert (SIG_V, SIG_W, SIG_AV, SIG_AW, SIG_E, SIG_TAU, SIG_P) == (0, 1, 2, 3, 4, 7, 9)


@jit(inline=True)
def row(r: int) -> np.uint64:
    """Element offset of row ``r`` of a flat lane table."""
    return uint64(r * LANES)


@jit(inline=True)
def wide(r: int, width: np.uint64) -> np.uint64:
    """Element offset of row ``r`` of a flat table whose rows are ``width`` long."""
    return uint64(r) * width
