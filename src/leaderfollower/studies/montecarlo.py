"""Monte-Carlo studies: many runs of one scenario from random initial conditions, over all cores.

Run ``k`` of a study with seed ``s`` draws its initial poses from ``numpy.random.default_rng([s, k])``,
so every run is reproducible on its own: :func:`leaderfollower.studies.draws.run_scenario` rebuilds
the scenario of one run, and
``simulate(run_scenario(...))`` gives the same outcome as the batch. Runs are independent adaptive
integrations (each its own steps), side by side in SIMD lanes (:mod:`leaderfollower.engine.ensemble`)
and spread over threads: the engines release the GIL.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from tqdm import tqdm

from leaderfollower.core.closedloop import TAU, E, signals_along
from leaderfollower.core.layout import THETA, X, Y
from leaderfollower.engine import capabilities, dop853, ensemble
from leaderfollower.engine.dop853 import FINISHED
from leaderfollower.engine.fleet import fleet_arrays, initial_state, state_layout
from leaderfollower.engine.outputs import StreamedFile, atomic_write, deferred_signals
from leaderfollower.engine.results import Result, outcome, write_json
from leaderfollower.engine.simulation import ENGINES, STATUS_NAMES, Trajectory, failure_message, simulate
from leaderfollower.scenario.types import MonteCarlo, Scenario
from leaderfollower.studies.draws import initial_conditions, initial_poses, run_scenario

RUN_STATUS = {"finished": "ok", "diverged": "diverged", "failed": "failed"}
STUDY_ENGINES = ("ensemble", "compiled")
"""``ensemble``: runs side by side in SIMD lanes (:mod:`leaderfollower.engine.ensemble`);
``compiled``: one run at a time with the scenario's ``[solver] engine``."""
ROBOT_COLUMNS = ("x0", "y0", "theta0", "final_e", "settle_time", "peak_tau")


class RowTable(Sequence[dict[str, Any]]):
    """A study's rows kept as columns, handed out as dicts of the columns: the run ids, each
    row's status as a code, every number in one float64 table, and the messages of the runs that
    have one. As tuples of Python objects, the rows of a four-robot study took about 1.2 kB a run
    (its memory grew by 15 MB a second in a study of short runs); as columns, 8 bytes a number.
    A Python float holds a float64 exactly: the rows handed out are the rows recorded."""

    __slots__ = ("columns", "_runs", "_status", "_statuses", "_numbers", "_messages", "_count")

    def __init__(self, columns: tuple[str, ...]) -> None:
        if columns[:2] != ("run", "status") or columns[-1] != "message":
            raise ValueError(f"a study's columns are run, status, its numbers, message: not {columns}")
        self.columns = columns
        self._runs = np.empty(0, dtype=np.int64)
        self._status = np.empty(0, dtype=np.int8)
        self._statuses: list[str] = []
        self._numbers = np.empty((0, len(columns) - 3))
        self._messages: dict[int, str] = {}
        self._count = 0

    def append(self, row: dict[str, Any]) -> None:
        """Add ``row`` (a dict of the columns) at the end."""
        index = self._count
        if index == self._runs.size:  # grow by half: amortised O(1), at most 1.5x the rows' memory
            capacity = max(64, index + index // 2)
            self._runs = np.resize(self._runs, capacity)
            self._status = np.resize(self._status, capacity)
            self._numbers = np.resize(self._numbers, (capacity, self._numbers.shape[1]))
        status = row["status"]
        if status not in self._statuses:
            self._statuses.append(status)
        self._runs[index] = row["run"]
        self._status[index] = self._statuses.index(status)
        self._numbers[index] = [row[column] for column in self.columns[2:-1]]
        if row["message"]:
            self._messages[index] = row["message"]
        self._count = index + 1

    def sorted_by_run(self) -> RowTable:
        """The same rows in the order of their run ids."""
        order = np.argsort(self._runs[: self._count], kind="stable")
        table = RowTable(self.columns)
        table._runs = self._runs[order]
        table._status = self._status[order]
        table._statuses = list(self._statuses)
        table._numbers = self._numbers[order]
        position = np.empty_like(order)
        position[order] = np.arange(order.size)
        table._messages = {int(position[index]): message for index, message in self._messages.items()}
        table._count = self._count
        return table

    def __len__(self) -> int:
        return self._count

    def _row(self, index: int) -> dict[str, Any]:
        row: dict[str, Any] = {"run": int(self._runs[index]), "status": self._statuses[self._status[index]]}
        row.update(zip(self.columns[2:-1], self._numbers[index].tolist(), strict=True))
        row["message"] = self._messages.get(index, "")
        return row

    def __getitem__(self, index: int | slice) -> Any:
        if isinstance(index, slice):
            return [self._row(k) for k in range(*index.indices(self._count))]
        if not -self._count <= index < self._count:
            raise IndexError(f"row {index} of {self._count}")
        return self._row(index % self._count)


@dataclass(frozen=True)
class Study:
    """The table of a Monte-Carlo study: one row per finished run, ordered by run id."""

    scenario: Scenario
    spec: MonteCarlo
    columns: tuple[str, ...]
    rows: Sequence[dict[str, Any]]
    interrupted: bool = False
    stop_signal: int = 0

    @property
    def settle_tolerance(self) -> float:
        """``|e|`` below which a robot counts as settled: the scenario's ``[output] settle_tolerance``."""
        return self.scenario.output.settle_tolerance

    def column(self, name: str) -> np.ndarray:
        """One numeric column of the table, as an array."""
        return np.array([row[name] for row in self.rows], dtype=float)

    def run_settle_time(self) -> np.ndarray:
        """Per row, the time after which every robot stays settled (inf: some robot never does)."""
        names = self.scenario.names
        times = np.array([[row[f"{n}_settle_time"] for n in names] for row in self.rows], dtype=float)
        times = np.where(np.isnan(times), np.inf, times)
        return times.max(axis=1) if self.rows else np.empty(0)

    def converged(self) -> np.ndarray:
        """Per row: the run finished and every robot's final ``|e|`` is below the settle tolerance."""
        names = self.scenario.names
        return np.array([
            row["status"] == "ok" and all(row[f"{n}_final_e"] < self.settle_tolerance for n in names)
            for row in self.rows
        ], dtype=bool)  # fmt: skip

    def slowest(self, count: int = 5) -> list[int]:
        """Run ids of the ``count`` slowest runs (never-settled runs first)."""
        order = np.argsort(-self.run_settle_time(), kind="stable")[:count]
        return [int(self.rows[k]["run"]) for k in order]

    def summary(self) -> dict[str, Any]:
        settle = self.run_settle_time()
        finite = settle[np.isfinite(settle)]
        percentiles = {f"p{q}": (float(np.percentile(finite, q)) if finite.size else None) for q in (10, 50, 90, 99)}
        percentiles["max"] = float(finite.max()) if finite.size else None
        statuses = [row["status"] for row in self.rows]
        worst = self.slowest(1)
        return {
            "scenario": self.scenario.name,
            "controller": self.scenario.controller,
            "runs_requested": self.spec.runs,
            "runs": len(self.rows),
            "interrupted": self.interrupted,
            "seed": self.spec.seed,
            "position_spread": self.spec.position_spread,
            "heading_spread": self.spec.heading_spread,
            "settle_tolerance": self.settle_tolerance,
            "fraction_converged": float(self.converged().mean()) if self.rows else None,
            "status_counts": {s: statuses.count(s) for s in ("ok", "diverged", "failed")},
            "settle_time_percentiles": percentiles,
            "runs_never_settled": int(np.isinf(settle).sum()),
            "worst_run": worst[0] if worst else None,
            "rtol": self.scenario.solver.rtol,
            "atol": self.scenario.solver.atol,
        }

    def write_csv(self, path: str | os.PathLike[str]) -> Path:
        """Write the table; floats in full precision (``repr``), so a row reproduces its run."""

        def write(stream: BinaryIO) -> None:
            text = io.TextIOWrapper(stream, encoding="utf-8", newline="")
            writer = csv.writer(text)
            writer.writerow(self.columns)
            for row in self.rows:
                writer.writerow([_cell(row[c]) for c in self.columns])
            text.flush()
            text.detach()

        return atomic_write(path, write)


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return "" if math.isnan(value) else repr(value)
    return str(value)


def study_columns(scenario: Scenario) -> tuple[str, ...]:
    per_robot = ROBOT_COLUMNS + (("final_theta_tilde",) if scenario.controller == "adaptive" else ())
    robots = tuple(f"{robot.name}_{c}" for robot in scenario.robots for c in per_robot)
    return ("run", "status", "t_stop", "initial_distance", *robots, "message")


class _RunContext:
    """What every run of a study shares (fleet arrays, layout, nominal state); ``row`` is
    thread-safe: each run gets its own signal workspace."""

    def __init__(
        self, scenario: Scenario, spec: MonteCarlo, engine: str = "ensemble", notice: Callable[[str], None] = print
    ) -> None:
        self.scenario = scenario
        self.spec = spec
        self.engine = capabilities.choose(scenario, study_engines(scenario, engine), notice)
        self.fleet = fleet_arrays(scenario)
        self.layout = state_layout(scenario)
        self.nominal = initial_state(scenario)
        self.integrate = ENGINES[scenario.solver.engine]
        self.names = scenario.names
        prefix = f"{self.names[0]}_"
        self.per_robot = [c[len(prefix) :] for c in study_columns(scenario) if c.startswith(prefix)]
        self.cell_names = [f"{name}_{key}" for name in self.names for key in self.per_robot]

    def _cells(self, values: dict[str, np.ndarray]) -> np.ndarray:
        """The per-robot cells in the table's order (robot by robot, ``per_robot`` in each), from
        ``values[key]`` of shape (..., N): shape (..., N * len(per_robot))."""
        table = np.stack([np.asarray(values[key], dtype=float) for key in self.per_robot], axis=-1)
        return table.reshape(*table.shape[:-2], -1)

    def _row(self, run: int, status: str, t_stop: float, distance: float, message: str, cells: list) -> dict[str, Any]:
        """One row of the table: the run's own columns, then its per-robot ``cells``."""
        row: dict[str, Any] = {
            "run": run,
            "status": RUN_STATUS[status],
            "t_stop": t_stop,
            "initial_distance": distance,
            "message": message,
        }
        row.update(zip(self.cell_names, cells, strict=True))
        return row

    def row(self, run: int) -> dict[str, Any]:
        """Simulate run ``run`` and return its row of the study's table."""
        if self.scenario.robot_loop is not None:
            return self.sampled_row(run)
        scenario, layout, solver = self.scenario, self.layout, self.scenario.solver
        y0 = self.nominal.copy()
        blocks = layout.blocks(y0)
        blocks[:, [X, Y, THETA]] = initial_conditions(scenario, self.spec, run)
        fleet = self.fleet._replace(stack=np.empty_like(self.fleet.stack))  # a workspace per run
        trajectory = self.integrate(fleet, y0, scenario.sample_times, solver)
        signals = signals_along(trajectory.times, trajectory.states, fleet)
        if layout.has("m1_hat"):
            theta_hat = layout.get_estimates(trajectory.states)
        else:
            theta_hat = np.full((trajectory.times.size, len(self.names), 3), np.nan)
        status = STATUS_NAMES[trajectory.status]
        values = outcome(
            trajectory.times,
            signals[:, :, E : E + 3],
            signals[:, :, TAU : TAU + 2],
            theta_hat,
            fleet.params,
            status == "finished",
            scenario.output.settle_tolerance,
        )
        values.update(x0=blocks[:, X], y0=blocks[:, Y], theta0=blocks[:, THETA])
        message = failure_message(scenario, layout, trajectory)
        distance = float(values["initial_distance"])
        return self._row(run, status, float(trajectory.t_stop), distance, message, self._cells(values).tolist())

    def sampled_row(self, run: int) -> dict[str, Any]:
        """The row of run ``run`` of a scenario with a ``[robot_loop]``: its sampled-data loop."""
        result = simulate(run_scenario(self.scenario, self.spec, run))
        values = result.outcome()
        poses = initial_conditions(self.scenario, self.spec, run)
        values.update(x0=poses[:, 0], y0=poses[:, 1], theta0=poses[:, 2])
        distance = float(values["initial_distance"])
        return self._row(
            run, result.status, float(result.t[-1]), distance, result.message, self._cells(values).tolist()
        )

    def rows(self, runs: Sequence[int]) -> list[dict[str, Any]]:
        """The rows of runs ``runs``: with the ensemble engine, integrated side by side."""
        if self.engine != "ensemble":
            return [self.row(run) for run in runs]
        y0s = self.initial_states(runs)
        scenario = self.scenario
        tolerance = scenario.output.settle_tolerance
        order = self.lane_order(y0s)  # the rows come back in the order asked
        done = ensemble.simulate_runs(self.fleet, y0s[order], scenario.sample_times, scenario.solver, tolerance)
        rows = self.ensemble_rows([runs[i] for i in order], y0s[order], done)
        return [rows[p] for p in np.argsort(order)]

    def initial_states(self, runs: Sequence[int]) -> np.ndarray:
        """The initial states of runs ``runs``, shape (len(runs), n): the nominal state with each
        run's own poses."""
        y0s = np.tile(self.nominal, (len(runs), 1))
        self.layout.blocks(y0s)[:, :, [X, Y, THETA]] = initial_poses(self.scenario, self.spec, runs)
        return y0s

    def lane_order(self, y0s: np.ndarray) -> np.ndarray:
        """The order in which the lanes take the runs from ``y0s`` (R, n): run order, or, for the
        controllers of LONGEST_FIRST, by their probed cost, longest first. Each is then
        integrated for PROBE_STEPS accepted steps (the compiled engine, the study's solver), and
        the one that reached the earliest time, its steps the shortest, comes first (ties in run
        order). The order never changes a run's steps or result: each run is integrated from
        its own start in the lanes."""
        if self.scenario.controller not in LONGEST_FIRST:
            return np.arange(len(y0s))
        scenario, solver = self.scenario, self.scenario.solver
        times = scenario.sample_times
        t0, t_end = float(times[0]), float(times[-1])
        first_sample, sample = times[:1], np.empty((1, y0s.shape[1]))
        fleet = self.fleet._replace(stack=np.empty_like(self.fleet.stack))  # a workspace of its own
        reached = np.empty(len(y0s))
        for r, y0 in enumerate(y0s):
            probe = dop853.integrate(
                fleet, y0, t0, t_end, first_sample, solver.rtol, solver.atol,
                solver.divergence_bound, PROBE_STEPS, sample,
            )  # fmt: skip
            reached[r] = probe[1]
        return np.argsort(reached, kind="stable")

    def ensemble_rows(self, runs: Sequence[int], y0s: np.ndarray, done: ensemble.EnsembleRuns) -> list[dict[str, Any]]:
        """The rows of runs ``runs`` from their initial states ``y0s`` and what the ensemble
        engine gave for them, ``done``."""
        scenario, layout = self.scenario, self.layout
        blocks = layout.blocks(y0s)
        # The per-robot cells of the whole batch as one table, converted to Python floats at once
        # (cell by cell, they took 4 ms of a 62 ms kinematic study of 200 runs on one thread; now 1 ms).
        columns = {
            "x0": blocks[:, :, X],
            "y0": blocks[:, :, Y],
            "theta0": blocks[:, :, THETA],
            "final_e": done.final_e,
            "settle_time": done.settle_time,
            "peak_tau": done.peak_tau,
            "final_theta_tilde": done.final_theta_tilde,
        }
        cells = self._cells(columns).tolist()
        empty = np.empty(0)
        rows = []
        for r, run in enumerate(runs):
            status, t_stop = int(done.status[r]), float(done.t_stop[r])
            message = ""
            if status != FINISHED:
                stopped = Trajectory(empty, empty, status, t_stop, int(done.bad_component[r]), 0, 0, 0, 0.0)
                message = failure_message(scenario, layout, stopped)
            distance = float(done.initial_distance[r])
            rows.append(self._row(run, STATUS_NAMES[status], t_stop, distance, message, cells[r]))
        return rows


def study_engines(scenario: Scenario, engine: str = "ensemble") -> list[str]:
    """The engines a study of ``scenario`` asked to run on ``engine`` tries, in order: the ensemble
    (when asked for), then the engine of one run (the sampled loop with a ``[robot_loop]``, else
    ``[solver] engine``); see :func:`leaderfollower.engine.capabilities.choose`."""
    one_run = "sampled" if scenario.robot_loop is not None else scenario.solver.engine
    return ["ensemble", one_run] if engine == "ensemble" else [one_run]


def montecarlo(
    scenario: Scenario,
    runs: int | None = None,
    seed: int | None = None,
    workers: int | None = None,
    progress: bool = False,
    on_run: Callable[[int, int], None] | None = None,
    settle_tolerance: float | None = None,
    on_row: Callable[[dict[str, Any]], bool | None] | None = None,
    stop_signals: tuple[int, ...] = (signal.SIGINT,),
    engine: str = "ensemble",
) -> Study:
    """Simulate ``runs`` runs of ``scenario`` from random initial poses and tabulate their outcome.

    ``runs``/``seed`` override the scenario's ``[montecarlo]`` table (or its defaults). Runs are
    spread over ``workers`` threads (default: all cores), each run with its own adaptive steps,
    and memory does not grow with ``runs``: the ensemble engine's threads take runs from queues
    of at most QUEUE_RUNS, whose initial states the calling thread writes a few lanes ahead of
    them (and it turns the runs that end into rows); the compiled engine's runs are submitted a
    few per thread at a time (with 1 worker, in the calling thread). ``settle_tolerance``
    overrides ``[output] settle_tolerance``.
    ``progress=True`` shows a progress bar on stderr; ``on_run(done, total)`` is called after each
    run, ``on_row(row)`` with each finished row (in the calling thread; returning False stops the
    study, e.g. a full disk). Ctrl-C (and any of ``stop_signals``, pressed any number of times)
    stops the study: the runs under way finish, and every finished run is returned, with
    ``interrupted=True`` and ``stop_signal`` the signal's number.

    ``engine`` is one of STUDY_ENGINES: ``ensemble`` (the default: runs side by side in SIMD lanes,
    see :mod:`leaderfollower.engine.ensemble`; a scenario that uses a feature it does not implement
    runs one run at a time, with one line on stderr saying so, see :func:`study_engines`) or
    ``compiled`` (one run at a time). Both take SciPy's steps exactly and give the same rows.

    Returns a :class:`Study`: its ``rows`` (one dict per finished run, the columns of
    ``runs.csv``), ``summary()`` (the content of ``summary.json``), ``converged()`` and
    ``run_settle_time()`` per row.
    """
    if engine not in STUDY_ENGINES:
        raise ValueError(f"unknown engine {engine!r} (expected one of {', '.join(STUDY_ENGINES)})")
    if settle_tolerance is not None:
        output = dataclasses.replace(scenario.output, settle_tolerance=settle_tolerance)
        scenario = dataclasses.replace(scenario, output=output)
    spec = scenario.montecarlo or MonteCarlo()
    spec = dataclasses.replace(spec, runs=spec.runs if runs is None else runs, seed=spec.seed if seed is None else seed)
    workers = min(workers or os.cpu_count() or 1, spec.runs)
    columns = study_columns(scenario)
    rows = RowTable(columns)  # in the order the runs end
    stopped = False
    bar = tqdm(total=spec.runs, unit="run", disable=not progress, smoothing=0.1, dynamic_ncols=True)

    def record(row: dict[str, Any]) -> bool:
        """Keep a finished row (as columns: see RowTable); False when the study must stop."""
        rows.append(row)
        bar.update(1)
        keep_going = True
        if on_row is not None and on_row(row) is False:
            keep_going = False
        if on_run is not None:
            on_run(len(rows), spec.runs)
        return keep_going

    with deferred_signals(stop_signals, deliver=False) as received:
        try:
            context = _RunContext(scenario, spec, engine, lambda line: bar.write(f"leaderfollower: {line}", sys.stderr))
            if context.engine == "ensemble":
                notice = (lambda line: bar.write(line, file=sys.stderr)) if progress else None
                stopped = _run_on_queues(context, workers, record, received, notice)
            elif workers == 1:
                for run in range(spec.runs):
                    if received or not _record_all(record, context.rows((run,))):
                        stopped = True
                        break
            else:
                stopped = _run_in_threads(context, workers, record, received)
        except KeyboardInterrupt:
            stopped = True
        finally:
            bar.close()
    return Study(
        scenario=scenario,
        spec=spec,
        columns=columns,
        rows=rows.sorted_by_run(),
        interrupted=stopped or bool(received),
        stop_signal=received[0] if received else 0,
    )


RUNS_PER_WORKER = 4
"""Runs submitted ahead per thread: enough to keep every thread busy, few enough to keep memory flat."""

QUEUE_RUNS = 1 << 14
"""Runs per run queue of the ensemble engine: its tables bound a study's memory whatever its size
(the lanes drain once a queue)."""
AHEAD_LANES = 4
"""Initial states written ahead of the runs the threads have taken, in lanes' worth per thread."""
POLL = 0.002
"""Seconds between two looks at a queue (its ended runs, the states to write ahead)."""
LONGEST_FIRST = ("adaptive",)
"""Controllers whose runs the ensemble's lanes take in the order of their probed cost, longest
first (:meth:`_RunContext.lane_order`), not in run order. A study cannot end before its slowest
run, and the adaptive loop's runs differ by 100x in steps: taken longest first, the long runs
start at once and the short ones fill the lanes at the end (docs/performance.md). The kinematic
and dynamic runs are alike in cost: they keep run order."""
ORDER_BLOCK = 1024
"""Runs probed and ordered together (longest first): the order matters only near a queue's
end, and a block's probe (about 50 us a run, adaptive) delays its first run by at most 0.05 s."""
PROBE_STEPS = 8
"""Accepted steps of a run's probe: the time they reach ranks the runs' costs (a stiffer start,
shorter steps, more of them)."""
COMPILE_NOTICE_AFTER = 5.0
"""Seconds the ensemble engine may take to start before the progress bar says why: loading its
machine code from Numba's cache takes about a second, compiling it (its first use in an
environment, or after the package's sources changed) minutes (docs/performance.md)."""
COMPILE_NOTICE = (
    "leaderfollower: compiling the ensemble engine for this environment: a few minutes on its "
    "first use here (later studies load it from Numba's cache)"
)


@contextmanager
def _notice_after(seconds: float, message: str, write: Callable[[str], None] | None) -> Iterator[None]:
    """Call ``write(message)`` once if the block is still running after ``seconds`` (from a
    timer thread; nothing when ``write`` is None)."""
    if write is None:
        yield
        return
    timer = threading.Timer(seconds, write, args=(message,))
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()


def _record_all(record: Callable[[dict[str, Any]], bool], rows: list[dict[str, Any]]) -> bool:
    """Record every row, even after one returned False or raised KeyboardInterrupt (``on_run``
    may: that row is kept, the study stops), then raise it again; whether all returned True."""
    keep_going, interrupted = True, False
    for row in rows:
        try:
            keep_going = record(row) and keep_going
        except KeyboardInterrupt:
            interrupted = True
    if interrupted:
        raise KeyboardInterrupt
    return keep_going


def _run_on_queues(
    context: _RunContext,
    workers: int,
    record: Callable[[dict[str, Any]], bool],
    received: list[int],
    notice: Callable[[str], None] | None = None,
) -> bool:
    """Run the study on the ensemble engine's run queues, ``workers`` threads sharing each
    (:class:`leaderfollower.engine.ensemble.RunQueue`). This thread writes the runs' initial
    states a few lanes ahead of the threads (the controllers of LONGEST_FIRST's in blocks of
    ORDER_BLOCK runs, each block longest first) and turns the runs that end into rows as they end;
    returns whether it stopped early (a signal in ``received``, a KeyboardInterrupt, ``record``
    returning False): then the runs not taken are left, and those under way end and are kept.
    ``notice`` (the progress bar's) is told when the engine is slow to start: it is compiling."""
    scenario, total = context.scenario, context.spec.runs
    ahead = AHEAD_LANES * ensemble.LANES * workers
    block = ORDER_BLOCK if scenario.controller in LONGEST_FIRST else ensemble.LANES
    stopped = False
    for first in range(0, total, QUEUE_RUNS):
        count = min(QUEUE_RUNS, total - first)
        queue = ensemble.RunQueue(
            context.fleet, count, context.nominal.size, scenario.sample_times, scenario.solver,
            scenario.output.settle_tolerance,
        )  # fmt: skip

        run_of_row = np.empty(count, dtype=np.int64)  # the study's run in each row of the queue

        def keep_ended(queue: ensemble.RunQueue = queue, run_of_row: np.ndarray = run_of_row) -> bool:
            ended = queue.harvest()
            if ended.size == 0:
                return True
            runs = run_of_row[ended].tolist()
            return _record_all(record, context.ensemble_rows(runs, queue.y0s[ended], queue.results(ended)))

        with _notice_after(COMPILE_NOTICE_AFTER, COMPILE_NOTICE, notice if first == 0 else None):
            queue.start(workers)  # compiles or loads the kernel first
        published = written = 0
        try:
            while True:
                while not stopped and published < count and published - queue.taken < ahead:
                    if published == written:  # the next block's states, in the order the lanes take them
                        start, written = written, min(count, written + block)
                        states = context.initial_states(range(first + start, first + written))
                        order = context.lane_order(states)
                        queue.y0s[start:written] = states[order]
                        run_of_row[start:written] = first + start + order
                    published = min(written, published + ensemble.LANES)
                    queue.publish(published)
                stopped = not keep_ended() or stopped or bool(received)
                if stopped:
                    queue.stop()
                if queue.wait(POLL):
                    break
        except KeyboardInterrupt:
            stopped = True
        finally:
            queue.stop()  # no-op once every run is taken
            queue.wait()
            try:
                stopped = not keep_ended() or stopped
            except KeyboardInterrupt:
                stopped = True
        if stopped:
            break
    return stopped


def _run_in_threads(
    context: _RunContext, workers: int, record: Callable[[dict[str, Any]], bool], received: list[int]
) -> bool:
    """Run the study over threads (the compiled engine releases the GIL), a bounded window of
    runs in flight; returns whether it stopped early. When it stops (a signal in ``received``, a
    KeyboardInterrupt, ``record`` returning False), runs not started are cancelled and those under
    way finish and are kept."""
    total = context.spec.runs
    window = workers * RUNS_PER_WORKER
    pending: set[Future] = set()
    submitted = 0
    stopped = False

    def keep(rows: list[dict[str, Any]]) -> bool:
        return _record_all(record, rows)

    with ThreadPoolExecutor(max_workers=workers) as pool:
        try:
            while (submitted < total or pending) and not stopped:
                while submitted < total and len(pending) < window:
                    pending.add(pool.submit(context.rows, (submitted,)))
                    submitted += 1
                done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                for future in done:
                    pending.discard(future)
                    if not keep(future.result()):
                        stopped = True
                stopped = stopped or bool(received)
        except KeyboardInterrupt:  # raised by on_run: its row is kept, the study stops
            stopped = True
        for future in pending:
            future.cancel()
        for future in pending:
            if not future.cancelled():
                try:
                    keep(future.result())
                except KeyboardInterrupt:
                    pass
    return stopped or submitted < total


class RowStream:
    """The study's table written as its rows finish: ``runs.csv`` in run order, streamed into a
    temporary file (memory bounded by the runs in flight), published whole by :meth:`commit`.
    When the disk fills, the rows written before stay and :attr:`full` is set."""

    def __init__(self, path: str | os.PathLike[str], columns: tuple[str, ...]) -> None:
        self.columns = columns
        self.file = StreamedFile(path)
        self.waiting: dict[int, dict[str, Any]] = {}
        self.next_run = 0
        self.written = 0
        self.full = False
        self._append([self.columns])

    def _append(self, lines: list) -> bool:
        text = io.StringIO()
        writer = csv.writer(text)
        writer.writerows(lines)
        if not self.file.append(text.getvalue().encode("utf-8")):
            self.full = True
        return not self.full

    def _line(self, row: dict[str, Any]) -> list[str]:
        return [_cell(row[c]) for c in self.columns]

    def add(self, row: dict[str, Any]) -> bool:
        """Take one finished row; rows are written once every earlier run is in. False when the
        disk is full."""
        if self.full:
            return False
        self.waiting[row["run"]] = row
        ready = []
        while self.next_run in self.waiting:
            ready.append(self._line(self.waiting.pop(self.next_run)))
            self.next_run += 1
        if ready and self._append(ready):
            self.written += len(ready)
        return not self.full

    def commit(self) -> Path:
        """Write the rows still waiting (runs after a gap left by an interruption), in run order,
        and publish the file."""
        if self.waiting and not self.full:
            ready = [self._line(self.waiting[k]) for k in sorted(self.waiting)]
            if self._append(ready):
                self.written += len(ready)
            self.waiting.clear()
        return self.file.commit()

    def close(self) -> None:
        """Drop the temporary file if it was not published."""
        self.file.close()


def write_study(study: Study, out: Path) -> list[Path]:
    """Write the study's tables into ``out``: ``runs.csv`` and ``summary.json`` (figures are drawn
    by :func:`leaderfollower.views.plots.montecarlo_figures`)."""
    out.mkdir(parents=True, exist_ok=True)
    return [study.write_csv(out / "runs.csv"), write_json(out / "summary.json", study.summary())]


def slowest_results(study: Study, count: int = 5) -> dict[int, Result]:
    """The full results of the study's ``count`` slowest runs, rerun alone, by run id."""
    return {run: simulate(run_scenario(study.scenario, study.spec, run)) for run in study.slowest(count)}
