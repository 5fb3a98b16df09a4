"""The ensemble engine's run queue: threads share one queue of runs, and each run is taken once."""

from __future__ import annotations

import threading
import time
from functools import partial

import numpy as np
import pytest
from conftest import wait_until
from numba import njit
from test_ensemble import CASES, _initial_states, assert_runs_agree, runs_of

from leaderfollower.engine import ensemble
from leaderfollower.engine._atomic import compare_exchange, load_acquire
from leaderfollower.engine.fleet import fleet_arrays
from leaderfollower.engine.lanes import stepper
from leaderfollower.engine.lanes.claims import hand_over, take_handed
from leaderfollower.engine.lanes.layout import (
    ENDED,
    FLAG_HANDED,
    LANES,
    LF_H_ABS,
    LF_T,
    LI_FLAGS,
    LI_RUN,
    NOT_STARTED,
    Q_HANDED,
    Q_LOCK,
    Q_STOP,
)
from leaderfollower.engine.lanes.workspace import workspaces
from leaderfollower.engine.stepping import FINISHED

_wait_until = partial(wait_until, what="the queue's threads did not get there in time", timeout=60.0, interval=0.001)


@njit(nogil=True)
def _take_all(counter: np.ndarray, last: int, taken: np.ndarray, arrived: np.ndarray, threads: int) -> int:
    """Take numbers from ``counter[0]`` until ``last`` as the run queue does (load, then compare
    and exchange), marking each one taken in ``taken``; how many this thread took. It starts once
    ``threads`` threads have counted themselves in ``arrived[0]`` (so none takes them all first)."""
    while True:
        seen = load_acquire(arrived, 0)
        if compare_exchange(arrived, 0, seen, seen + 1):
            break
    spins = 0
    while load_acquire(arrived, 0) < threads and spins < 2_000_000_000:  # a few seconds at most
        spins += 1
    count = 0
    while True:
        value = load_acquire(counter, 0)
        if value >= last:
            return count
        if compare_exchange(counter, 0, value, value + 1):
            taken[value] += 1
            count += 1


def test_threads_taking_from_one_counter_take_every_number_once():
    # With a plain load and store in place of the compare-and-exchange, two threads take some
    # numbers twice: the counts below then differ from one.
    last = 4_000_000
    counter, taken = np.zeros(1, dtype=np.int64), np.zeros(last, dtype=np.int64)
    _take_all(np.zeros(1, dtype=np.int64), 0, taken, np.zeros(1, dtype=np.int64), 1)  # compiled first
    counts = [0, 0]
    arrived = np.zeros(1, dtype=np.int64)

    def take(i: int) -> None:
        counts[i] = _take_all(counter, last, taken, arrived, 2)

    threads = [threading.Thread(target=take, args=(i,)) for i in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert counter[0] == last
    np.testing.assert_array_equal(taken, 1)
    assert sum(counts) == last and min(counts) > 0  # both threads took some


@pytest.mark.parametrize("case", ["kinematic", "adaptive", "random-tree"])
def test_threads_sharing_a_queue_give_every_run_its_results_alone(case, paper):
    """Two or three threads take runs from one queue: each run's results are those of one thread
    taking them all, to the last bit (a run taken twice, or by no thread, would differ), or where
    not BIT_EQUAL_ORDER within the integration error (see assert_runs_agree: the threads share
    the last runs, which finish in the scalar engine, whose sums then round otherwise)."""
    scenario = CASES[case](paper)
    y0s = _initial_states(scenario, 40)
    fleet, times, solver = fleet_arrays(scenario), scenario.sample_times, scenario.solver
    alone = ensemble.simulate_runs(fleet, y0s, times, solver)
    assert np.all(alone.status == FINISHED)
    for threads in (2, 3):
        shared = ensemble.simulate_runs(fleet, y0s, times, solver, threads=threads)
        assert_runs_agree(shared, alone, fleet)


def test_a_queue_runs_what_is_published_and_stops_before_the_rest(paper):
    """Threads take only published runs and wait for more; a stop leaves the runs not taken
    (NOT_STARTED, never harvested), and the runs that ended are each harvested once, with the
    results they have alone."""
    scenario = CASES["dynamic"](paper)
    y0s = _initial_states(scenario, 30)
    fleet, times, solver = fleet_arrays(scenario), scenario.sample_times, scenario.solver
    queue = ensemble.RunQueue(fleet, 30, y0s.shape[1], times, solver)
    queue.start(2)
    time.sleep(0.05)
    assert queue.taken == 0 and queue.harvest().size == 0  # nothing published: nothing taken
    queue.y0s[:12] = y0s[:12]
    queue.publish(12)
    _wait_until(lambda: np.all(queue.ended[:12] == ENDED))
    assert queue.taken == 12 and not queue.wait(0.05)  # the threads wait for more runs
    first = queue.harvest()
    queue.y0s[12:20] = y0s[12:20]
    queue.publish(20)
    _wait_until(lambda: np.all(queue.ended[12:20] == ENDED))
    queue.stop()
    assert queue.wait(60.0)
    second = queue.harvest()
    np.testing.assert_array_equal(np.sort(first), np.arange(12))
    np.testing.assert_array_equal(np.sort(second), np.arange(12, 20))
    assert queue.harvest().size == 0  # each run harvested once
    alone = ensemble.simulate_runs(fleet, y0s[:20], times, solver)
    done = queue.results()
    assert_runs_agree(runs_of(done, slice(0, 20)), alone, fleet)
    np.testing.assert_array_equal(done.status[20:], NOT_STARTED)


def test_a_stop_lets_the_runs_under_way_end(paper):
    """Stopped while its lanes are full, a queue ends the runs it took (in its lanes, then the
    last few alone) and starts no other."""
    scenario = CASES["adaptive"](paper)
    y0s = _initial_states(scenario, 200)
    fleet, times, solver = fleet_arrays(scenario), scenario.sample_times, scenario.solver
    queue = ensemble.RunQueue(fleet, 200, y0s.shape[1], times, solver)
    queue.y0s[:] = y0s
    queue.publish(200)
    queue.start(1)
    _wait_until(lambda: queue.taken > 0)
    queue.stop()
    assert queue.wait(60.0)
    taken = queue.taken
    assert 0 < taken < 200
    done = queue.results()
    assert np.all(done.status[:taken] == FINISHED)
    assert np.all(done.status[taken:] == NOT_STARTED)
    np.testing.assert_array_equal(np.sort(queue.harvest()), np.arange(taken))
    alone = ensemble.simulate_runs(fleet, y0s[:taken], times, solver)
    assert_runs_agree(runs_of(done, slice(0, taken)), alone, fleet, ("accepted", "final_e"))


def test_the_pool_gives_the_run_with_most_steps_left_first(paper):
    """A lane handed over keeps its whole state in the pool, and the first thread with empty
    lanes takes the run with the most steps left (at its step size): the longest goes first."""
    scenario = CASES["dynamic"](paper)
    fleet, times, solver = fleet_arrays(scenario), scenario.sample_times, scenario.solver
    n = _initial_states(scenario, 1).shape[1]
    queue = ensemble.RunQueue(fleet, 3, n, times, solver)
    lanes, _ = workspaces(fleet, n)
    rng = np.random.default_rng(0)
    lanes.y[:], lanes.f[:], lanes.acc[:] = (
        rng.random(lanes.y.size),
        rng.random(lanes.f.size),
        rng.random(lanes.acc.shape),
    )
    kept = {}
    # runs 0, 1, 2 in lanes 3, 7, 9, at the start of a step: 10, 40 and 20 steps left to t = 6
    for k, (run, t) in zip((3, 7, 9), ((0, 5.0), (1, 2.0), (2, 4.0)), strict=True):
        lanes.lane_int[LI_RUN, k] = run
        lanes.lane_float[LF_T, k], lanes.lane_float[LF_H_ABS, k] = t, 0.1
        kept[run] = (lanes.y[k::LANES].copy(), lanes.f[k::LANES].copy(), lanes.acc[:, k].copy())
        hand_over(lanes, k, queue.queue, queue.pool)
    assert queue.queue[Q_HANDED] == 3
    order = []
    for _ in range(3):
        assert take_handed(lanes, 0, queue.queue, queue.pool, 6.0)
        run = int(lanes.lane_int[LI_RUN, 0])
        order.append(run)
        y, f, acc = kept[run]
        np.testing.assert_array_equal(lanes.y[::LANES], y)
        np.testing.assert_array_equal(lanes.f[::LANES], f)
        np.testing.assert_array_equal(lanes.acc[:, 0], acc)
        assert lanes.lane_int[LI_FLAGS, 0] & FLAG_HANDED
    assert order == [1, 2, 0]
    assert not take_handed(lanes, 0, queue.queue, queue.pool, 6.0)
    assert queue.queue[Q_LOCK] == 0  # the lock is free


def test_a_thread_that_fails_stops_the_queue_and_its_error_is_raised(paper, monkeypatch):
    """A thread whose kernel raises stops the queue; the other threads end the runs under way
    and stop waiting for its hand-overs, and ``wait`` raises the error (instead of waiting for
    ever). The kernel is replaced where RunQueue.work looks it up at each call: the fleet's
    controller's entry of the KERNELS table (lanes.stepper's, which ensemble imports)."""
    scenario = CASES["dynamic"](paper)
    y0s = _initial_states(scenario, 40)
    fleet, times, solver = fleet_arrays(scenario), scenario.sample_times, scenario.solver
    kernels = ensemble.KERNELS
    assert kernels is stepper.KERNELS
    real, lock, failed = kernels[fleet.controller], threading.Lock(), []

    def fails_once(*args):
        with lock:  # the first call with runs to take (not the compile-ahead call of start)
            fail = args[3].shape[0] > 0 and not any(failed)
            failed.append(fail)
        if fail:
            raise RuntimeError("a lane thread failed")
        return real(*args)

    monkeypatch.setitem(kernels, fleet.controller, fails_once)
    queue = ensemble.RunQueue(fleet, 40, y0s.shape[1], times, solver)
    queue.y0s[:] = y0s
    queue.publish(40)
    queue.start(2)
    with pytest.raises(RuntimeError, match="a lane thread failed"):
        queue.wait(60.0)
    assert queue.queue[Q_STOP] == 1
    assert failed.count(True) == 1  # the error raised is the replaced kernel's
