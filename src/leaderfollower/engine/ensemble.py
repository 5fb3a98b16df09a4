"""The ensemble engine: many runs of one scenario side by side in SIMD lanes, each with its own steps.

A Monte-Carlo study is many independent integrations of the same vector field from different
initial states. The lanes (:mod:`leaderfollower.engine.lanes`) keep ``LANES`` of them in flight: every state is stored
structure-of-arrays, ``(component, lane)`` with the lanes contiguous, so that one pass of the
vector field computes all lanes at once and LLVM turns the lane loop into vector instructions.

- **Each lane is its own DOP853.** All lanes compute the 12 stages of an *attempt* in lockstep;
  then every lane applies SciPy's error norm, accept/reject and step-size rule on its own (the
  rules of :mod:`leaderfollower.engine.dop853`), from its own initial step. Lanes are in lockstep
  in attempts, not in time: no run takes a step it would not take alone. The stage sums and
  error norms are those of OpenBLAS's ``dgemv`` and ``ddot`` (:mod:`leaderfollower.engine.lanes.openblas`:
  their summation order, with fused multiply-adds, where this machine's OpenBLAS runs its
  SkylakeX or Haswell kernels), and each lane calls the closed loop the scalar engine calls
  (:func:`leaderfollower.core.law.robot_law`), so every run takes the accepted and rejected steps
  of dop853.integrate, to the last bit where the sums' order is OpenBLAS's.
- **Refill and compaction.** A finished lane takes the next run from the queue that all threads
  of a study share (:class:`RunQueue`); when none is left, the last active lane moves into the
  gap, so the active lanes are always ``0 .. active-1`` and no lane computes while masked. The
  last few runs (``ALONE_BELOW``) finish in the scalar engine.
- **Branch-free vector field.** The closed loop is branch-free (:mod:`leaderfollower.core.control`):
  the series of ``sinc`` (10) near 0, the dead zone of ``F`` (12) and ``|e| = 0`` in ``d|e|/dt``
  are selects between two finite values; ``sincos`` is branch-free arithmetic too, so the loop
  bodies over the lanes have no calls and no branches.
- **Outcomes inside the loop.** The output times a step passed are queued in slots, LANES at a
  time: each slot's state is interpolated (DOP853's dense output), the vector field gives its
  errors and torques, and the final ``|e|``, settling time, peak ``|τ|`` and final ``|Θ̃|`` are
  accumulated by :func:`leaderfollower.engine.results.accumulate_outcome`, the reduction
  :func:`leaderfollower.engine.results.outcome` runs over stored samples; no trajectory is stored.
  A study's rows are the compiled engine's (to the last bit where the sums are OpenBLAS's).
  When only a few lanes of an attempt passed an output time (the adaptive loop's short steps),
  their steps wait in pending tables and get their dense output LANES at a time.

This module is the engine's Python side: the run queue that threads share and
:func:`simulate_runs`. Compiled with ``cache=True``, one kernel per controller: later processes
load the machine code.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from leaderfollower.core.closedloop import FleetArrays
from leaderfollower.engine._atomic import publish
from leaderfollower.engine.lanes.claims import exhausted, harvest
from leaderfollower.engine.lanes.field import SCRATCH_ROWS, TABLE_STAGES, TABLE_WIDTH, lanes_rhs, robot_arrays
from leaderfollower.engine.lanes.intrinsics import HAS_TIME_STAMPS, borrowed, time_stamp
from leaderfollower.engine.lanes.layout import (
    ENDED,
    FLAG_HANDED,
    FLOAT_RESULTS,
    INT_RESULTS,
    LANES,
    LF_H_ABS,
    LF_T,
    LI_FLAGS,
    LI_RUN,
    NOT_STARTED,
    OUT_FINAL_E,
    OUT_PEAK_TAU,
    OUT_SETTLE,
    OUT_THETA_TILDE,
    OUTCOMES,
    Q_HANDED,
    Q_LOCK,
    Q_NEXT,
    Q_PUBLISHED,
    Q_STOP,
    QUEUE_SIZE,
    RES_ACCEPTED,
    RES_BAD,
    RES_DISTANCE,
    RES_NFEV,
    RES_REJECTED,
    RES_RETIRED,
    RES_SAMPLES,
    RES_STATUS,
    RES_T_STOP,
    SIG_AV,
    SIG_AW,
    SIG_E,
    SIG_ROWS,
    SIG_TAU,
    SIG_V,
    SIG_W,
)
from leaderfollower.engine.lanes.openblas import BIT_EQUAL_ORDER, HASWELL_ORDER, OPENBLAS_CORE
from leaderfollower.engine.lanes.stepper import KERNELS
from leaderfollower.engine.lanes.workspace import Handovers, workspaces
from leaderfollower.engine.results import SETTLE_TOLERANCE
from leaderfollower.engine.stepping import DIVERGED, FAILED, FINISHED, TOO_MANY_STEPS
from leaderfollower.scenario.types import Solver

__all__ = [
    "BIT_EQUAL_ORDER", "DIVERGED", "ENDED", "FAILED", "FINISHED", "FLAG_HANDED", "HASWELL_ORDER", "HAS_TIME_STAMPS",
    "LANES", "LF_H_ABS", "LF_T", "LI_FLAGS", "LI_RUN", "NOT_STARTED", "OPENBLAS_CORE", "Q_HANDED", "Q_LOCK",
    "Q_STOP", "SCRATCH_ROWS", "SIG_AV", "SIG_AW", "SIG_E", "SIG_ROWS", "SIG_TAU", "SIG_V", "SIG_W", "TABLE_STAGES",
    "TABLE_WIDTH", "TOO_MANY_STEPS", "EnsembleRuns", "RunQueue", "borrowed", "lanes_rhs", "robot_arrays",
    "simulate_runs", "time_stamp", "workspaces",
]  # fmt: skip


@dataclass(frozen=True)
class EnsembleRuns:
    """What :func:`simulate_runs` reports of each run (R runs, N robots)."""

    status: np.ndarray  # (R,) dop853's codes: FINISHED, DIVERGED, FAILED, TOO_MANY_STEPS; or NOT_STARTED
    t_stop: np.ndarray  # (R,)
    bad_component: np.ndarray  # (R,) state index that diverged, else -1
    nfev: np.ndarray  # (R,)
    accepted: np.ndarray  # (R,)
    rejected: np.ndarray  # (R,)
    samples: np.ndarray  # (R,) output samples reached
    initial_distance: np.ndarray  # (R,) max_i |e_i(0)|
    final_e: np.ndarray  # (R, N)
    settle_time: np.ndarray  # (R, N), NaN: never settled, or the run did not finish
    peak_tau: np.ndarray  # (R, N)
    final_theta_tilde: np.ndarray  # (R, N), NaN unless adaptive
    retired_at: np.ndarray  # (R,) time_stamp() when the run ended (timing only)
    states: np.ndarray | None  # (R, T, n) sampled states when asked for (tests), else None


class RunQueue:
    """Runs of one fleet integrated by the lanes of one or more threads, which take them in order
    from one queue as their initial states are published. A thread whose lanes free up takes the
    next run, so the threads end together, and the call drains its lanes once, not once a batch
    (adaptive study of 200 runs on 2 threads: 9.5 s as 2 batches, 12.9 s as 4). Its last runs
    wait in a hand-over pool (:class:`Handovers`) for any thread to finish them alone, longest
    first: the threads share the scalar tail too (the same study 8.4-8.6 s against 9.3-10.1 s).

    Write initial states into rows of :attr:`y0s` and :meth:`publish` them; :meth:`start`
    threads (or :meth:`work` in the calling one); :meth:`harvest` gives the runs ended since it
    was last asked, whose :meth:`results` are then final; :meth:`stop` leaves the runs not taken
    (status NOT_STARTED) and lets the runs under way end; :meth:`wait` for the threads to end.
    """

    def __init__(
        self,
        fleet: FleetArrays,
        runs: int,
        n: int,
        times: np.ndarray,
        solver: Solver,
        settle_tolerance: float = SETTLE_TOLERANCE,
        keep_states: bool = False,
    ) -> None:
        self.fleet = fleet
        self.times = np.ascontiguousarray(times, dtype=float)
        self.solver = solver
        self.settle_tolerance = float(settle_tolerance)
        self.keep_states = keep_states
        self.y0s = np.zeros((runs, n))
        self.out_int = np.zeros((runs, INT_RESULTS), dtype=np.int64)
        self.out_int[:, RES_STATUS] = NOT_STARTED
        self.out_int[:, RES_BAD] = -1
        self.out_float = np.full((runs, FLOAT_RESULTS), np.nan)
        self.out_robot = np.full((runs, fleet.parents.size, OUTCOMES), np.nan)
        self.states = np.full((runs, self.times.size, n), np.nan) if keep_states else np.zeros((0, 0, 0))
        self.queue = np.zeros(QUEUE_SIZE, dtype=np.int64)
        self.ended = np.zeros(runs, dtype=np.int64)
        # rows for every run: a run is handed over at most once (at most 4 a thread at a time)
        self.pool = Handovers(
            y=np.zeros((n, runs)),
            f=np.zeros((n, runs)),
            lane_float=np.zeros((5, runs)),
            lane_int=np.zeros((8, runs), dtype=np.int64),
            acc=np.zeros((fleet.parents.size * OUTCOMES, runs)),
            runs=np.zeros(runs, dtype=np.int64),
        )
        self._harvested = np.zeros(runs, dtype=np.int64)
        self._changed = threading.Condition()  # a publish, a stop, a thread's end
        self._threads: list[threading.Thread] = []
        self._working = 0
        self._in_lanes = 0  # threads inside integrate_runs: they may hand runs over
        self._errors: list[BaseException] = []

    @property
    def taken(self) -> int:
        """Runs the threads have taken so far."""
        return int(self.queue[Q_NEXT])

    def publish(self, count: int) -> None:
        """Rows ``0 .. count-1`` of :attr:`y0s` hold their runs' initial states: threads may take them."""
        publish(self.queue, Q_PUBLISHED, count)
        with self._changed:
            self._changed.notify_all()

    def stop(self) -> None:
        """Take no more runs; those under way end (their results are kept)."""
        publish(self.queue, Q_STOP, 1)
        with self._changed:
            self._changed.notify_all()

    def _exhausted(self) -> bool:
        return exhausted(self.queue, self.y0s.shape[0])

    def _again(self) -> bool:
        """Whether a thread whose lanes emptied has more to do (wait for it under ``_changed``):
        a run handed over, a run published, or, while other threads still have lanes, their
        hand-overs to come (looked for every millisecond: compiled code cannot notify)."""
        while True:
            if self.queue[Q_HANDED] > 0:
                return True
            if not self._exhausted():
                if self.queue[Q_NEXT] < self.queue[Q_PUBLISHED]:
                    return True
                self._changed.wait()  # a publish or a stop notifies
            elif self._in_lanes == 0:
                return False
            else:
                self._changed.wait(0.001)

    def work(self) -> None:
        """Integrate runs in this thread, with lanes of its own, until none is left to take."""
        fleet = self.fleet._replace(stack=np.empty_like(self.fleet.stack))  # its signal workspace
        kernel = KERNELS[fleet.controller]
        tables = workspaces(fleet, self.y0s.shape[1])
        solver = self.solver
        arguments = (float(solver.rtol), float(solver.atol), float(solver.divergence_bound), int(solver.max_steps))
        while True:
            with self._changed:
                self._in_lanes += 1
            try:
                kernel(
                    fleet, *tables, self.y0s, self.times, *arguments, self.settle_tolerance,
                    self.out_int, self.out_float, self.out_robot, self.states, self.queue, self.ended, self.pool,
                )  # fmt: skip
            except BaseException:
                self.stop()  # the others end their runs under way, and wait raises this
                raise
            finally:
                with self._changed:  # its lanes are empty (or it failed): the others need not wait
                    self._in_lanes -= 1
                    self._changed.notify_all()
            with self._changed:  # wait for more, or end
                if not self._again():
                    return

    def _thread(self) -> None:
        try:
            self.work()
        except BaseException as error:  # raised again by wait
            self._errors.append(error)
        finally:
            with self._changed:
                self._working -= 1
                self._changed.notify_all()

    def start(self, threads: int) -> None:
        """Start ``threads`` threads (daemons) working on the queue."""
        # Compile (or load) the kernel here first, before any other thread runs: compiled by the
        # first of two new threads, its first use took 320 s instead of 223 s (cold cache).
        RunQueue(self.fleet, 0, self.y0s.shape[1], self.times, self.solver, self.settle_tolerance).work()
        for _ in range(threads):
            thread = threading.Thread(target=self._thread, name="leaderfollower-lanes", daemon=True)
            with self._changed:
                self._working += 1
            self._threads.append(thread)
            thread.start()

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until every thread started has ended (at most ``timeout`` s); whether they have.
        Raises what a thread raised."""
        with self._changed:
            ended = self._changed.wait_for(lambda: self._working == 0, timeout)
        if ended:
            for thread in self._threads:
                thread.join()
            if self._errors:
                raise self._errors[0]
        return ended

    def harvest(self) -> np.ndarray:
        """Indices of the runs ended since the last call (from one thread), whose results are final."""
        return self._harvested[: harvest(self.ended, self._harvested)].copy()

    def results(self, runs: np.ndarray | slice = slice(None)) -> EnsembleRuns:
        """What the runs ``runs`` (indices into :attr:`y0s`) gave, as copies."""
        out_int, out_float, out_robot = self.out_int[runs], self.out_float[runs], self.out_robot[runs]
        return EnsembleRuns(
            status=out_int[:, RES_STATUS].copy(),
            t_stop=out_float[:, RES_T_STOP].copy(),
            bad_component=out_int[:, RES_BAD].copy(),
            nfev=out_int[:, RES_NFEV].copy(),
            accepted=out_int[:, RES_ACCEPTED].copy(),
            rejected=out_int[:, RES_REJECTED].copy(),
            samples=out_int[:, RES_SAMPLES].copy(),
            initial_distance=out_float[:, RES_DISTANCE].copy(),
            final_e=out_robot[:, :, OUT_FINAL_E].copy(),
            settle_time=out_robot[:, :, OUT_SETTLE].copy(),
            peak_tau=out_robot[:, :, OUT_PEAK_TAU].copy(),
            final_theta_tilde=out_robot[:, :, OUT_THETA_TILDE].copy(),
            retired_at=out_int[:, RES_RETIRED].copy(),
            states=self.states[runs].copy() if self.keep_states else None,
        )


def simulate_runs(
    fleet: FleetArrays,
    y0s: np.ndarray,
    times: np.ndarray,
    solver: Solver,
    settle_tolerance: float = SETTLE_TOLERANCE,
    keep_states: bool = False,
    threads: int = 1,
) -> EnsembleRuns:
    """Integrate the runs ``y0s`` (R, n) of one fleet over ``times`` and return their outcomes.

    Every run takes the steps :func:`leaderfollower.engine.dop853.integrate` takes for it alone
    (to rounding), and its outcomes are those of :func:`leaderfollower.engine.results.outcome` on
    its samples at ``times``, with ``settle_tolerance``. ``threads`` threads share the runs (1:
    the calling thread alone); the results do not depend on how many.
    """
    runs, n = np.shape(y0s)
    queue = RunQueue(fleet, runs, n, times, solver, settle_tolerance, keep_states)
    queue.y0s[:] = y0s
    queue.publish(runs)
    if threads <= 1:
        queue.work()
    else:
        queue.start(threads)
        queue.wait()
    return queue.results()
