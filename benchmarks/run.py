"""Benchmarks of the compiled engine (``make bench``); every figure is a ratio measured in this run.

1. single run: the compiled engine against the plain implementation kept in the tests
   (tests/plain_model.py, integrated by SciPy's DOP853), on the paper's adaptive PE scenario at
   rtol 1e-8; both final states are compared.
2. Monte-Carlo throughput, robot-seconds simulated per wall second, at rtol 1e-6, for each
   controller, with all cores against one.
3. scaling in N: wall time of one vector-field evaluation per robot at N = 4 ... 1000, relative
   to N = 64.
4. sweep overhead: a sweep on a local Dask cluster of two worker processes against the in-process
   Monte-Carlo (two threads) of the same points and runs.
5. the sampled-data loop of a [robot_loop] scenario at 100 and 1000 Hz against the continuous run
   of the same scenario (100 s, 4 robots).
6. the `run` command on the bundled 100 s adaptive scenario: simulation plus everything it writes
   (figures, formation.gif, report.html) against the simulation alone, and the whole command in a
   fresh process (imports and the compiled cache's loading included).
7. ``Result.summary()`` of 1000 robots and 10 001 samples, against one pass over ``|e|``.
8. the ensemble engine (runs side by side in SIMD lanes) against dop853.integrate on the same
   runs, taken in the order montecarlo's lanes take them, and the montecarlo study with either
   engine, all over all cores.
9. the montecarlo study against the montecarlo of the day the ensemble engine's issue was filed
   (commit ISSUE_12_BASELINE, extracted from this clone's history), on the same runs, each in a
   process of its own, interleaved: the ratios the issue's targets are stated in.
10. cold start: CPU and wall seconds of what a user compiles (each kernel of
   leaderfollower.engine.warm, and the first `run` and `montecarlo` commands), each from an empty
   Numba cache of its own, in a fresh process; and a warm `run` split into imports, loading the
   cache, the simulation and the outputs.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import json
import math
import os
import shutil
import subprocess
import sys
import tarfile
import time
from pathlib import Path

import numpy as np
from numba import njit
from scipy.integrate import solve_ivp

import leaderfollower as lf
from leaderfollower.core.closedloop import (
    SIGNAL_COLUMNS,
    fleet_rhs,
)
from leaderfollower.engine.fleet import fleet_arrays, initial_state
from leaderfollower.scenario.bundled import bundled_scenario
from leaderfollower.scenario.types import InitialState, MonteCarlo, Robot, RobotLoop, Solver
from leaderfollower.studies.montecarlo import montecarlo

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from plain_model import PlainFleet, plain_vector_field  # noqa: E402
from study_timer import ATOL, RTOL, study_scenario  # noqa: E402

REPEATS = 5
THROUGHPUT_REPEATS = 3


def paper(name: str, rtol: float, atol: float) -> lf.Scenario:
    scenario = lf.load_scenario(bundled_scenario(name))
    return dataclasses.replace(scenario, solver=dataclasses.replace(scenario.solver, rtol=rtol, atol=atol))


def single_run() -> None:
    scenario = paper("paper-pe-adaptive", 1e-8, 1e-10)
    lf.simulate(scenario)  # compile / load the cache
    compiled_wall = np.inf
    for _ in range(REPEATS):  # the best of several: this machine's timings jitter by tens of per cent
        start = time.perf_counter()
        compiled = lf.simulate(scenario)
        compiled_wall = min(compiled_wall, time.perf_counter() - start)
    robots = scenario.robots
    oracle = PlainFleet(
        controller="adaptive",
        parents=[int(p) for p in scenario.tree.parents],
        offsets=np.array([r.offset for r in robots]),
        params=np.array([r.params.as_array() for r in robots]),
        gains=np.array([r.gains.as_array() for r in robots]),
        F_threshold=scenario.excitation.F_threshold,
        reference=lambda t: (
            1 + 0.5 * np.sin(0.2 * t),
            0.5 * np.sin(0.3 * t),
            0.1 * np.cos(0.2 * t),
            0.15 * np.cos(0.3 * t),
        ),
        excitation=lambda t: (20 * np.sin(0.5 * t), 10 * np.cos(0.5 * t)),
    )
    start = time.perf_counter()
    plain = solve_ivp(
        lambda t, y: plain_vector_field(t, y, oracle),
        (0.0, scenario.duration),
        initial_state(scenario),
        method="DOP853",
        t_eval=scenario.sample_times,
        rtol=1e-8,
        atol=1e-10,
    )
    plain_wall = time.perf_counter() - start
    final = np.concatenate(
        [compiled.reference[-1, :3]]
        + [
            np.r_[
                compiled.x[-1, i],
                compiled.y[-1, i],
                compiled.theta[-1, i],
                compiled.v[-1, i],
                compiled.omega[-1, i],
                compiled.rho[-1, i],
                compiled.theta_hat[-1, i],
            ]
            for i in range(len(robots))
        ]
    )
    difference = np.abs(final - plain.y[:, -1]).max()
    print("1. single run, paper-pe-adaptive, rtol 1e-8, 100 s")
    print(
        f"   compiled engine  {compiled_wall * 1e3:9.1f} ms  (best of {REPEATS}; "
        f"{compiled.solver['accepted']} steps, {compiled.solver['nfev']} evaluations)"
    )
    print(f"   plain (tests)    {plain_wall * 1e3:9.1f} ms  ({plain.nfev} evaluations)")
    print(f"   speed-up         {plain_wall / compiled_wall:9.0f}x   (target >= 300x)")
    print(f"   max |final state difference| {difference:.1e}   (target <= 1e-8)")


def throughput(runs: int) -> None:
    print(
        f"2. Monte-Carlo throughput, {runs} runs, rtol 1e-6, paper poses +- 3 m / +- 3.14 rad, "
        f"best of {THROUGHPUT_REPEATS}"
    )
    cores = os.cpu_count() or 1
    for controller in ("kinematic", "dynamic", "adaptive"):
        scenario = paper(f"paper-pe-{'adaptive' if controller == 'adaptive' else 'dynamic'}", 1e-6, 1e-8)
        scenario = dataclasses.replace(scenario, controller=controller, montecarlo=MonteCarlo(runs=runs, seed=1))
        montecarlo(scenario, runs=2, workers=1)  # compile / load the cache
        rates = {1: 0.0, cores: 0.0}
        for _ in range(THROUGHPUT_REPEATS):  # interleaved, best of each
            for workers in rates:
                start = time.perf_counter()
                study = montecarlo(scenario, workers=workers)
                rate = runs * len(scenario.robots) * scenario.duration / (time.perf_counter() - start)
                rates[workers] = max(rates[workers], rate)
        converged = study.summary()["fraction_converged"]
        print(
            f"   {controller:9s}  {rates[cores]:10.3g} robot-s/s on {cores} cores, {rates[1]:10.3g} on 1 "
            f"({rates[cores] / rates[1]:.2f}x)   converged {100 * converged:.0f}%   (target >= 1e5)"
        )


def tree(n: int, controller: str = "adaptive") -> lf.Scenario:
    """A binary tree of n robots behind the reference, spread over the plane."""
    rng = np.random.default_rng(n)
    robots = tuple(
        Robot(
            name=f"r{i}",
            leader="reference" if i == 0 else f"r{(i - 1) // 2}",
            initial=InitialState(*rng.uniform(-5, 5, 2), rng.uniform(-1, 1), 0.0, 0.0),
            offset=(-1.0, 0.5 if i % 2 else -0.5),
        )
        for i in range(n)
    )
    return lf.Scenario(
        name=f"tree-{n}",
        duration=1.0,
        controller=controller,
        reference=lf.ExpressionReference(v="1 + 0.5*sin(0.2*t)", omega="0.5*sin(0.3*t)"),
        robots=robots,
        solver=Solver(),
    )


@njit(cache=True)
def _evaluations(t0, y, fleet, count):
    dy = np.empty(y.size)
    signals = np.empty((fleet.parents.size, SIGNAL_COLUMNS))
    total = 0.0
    for k in range(count):
        fleet_rhs(t0 + 1e-6 * k, y, fleet, dy, signals)
        total += dy[-1]
    return total


def scaling() -> None:
    print("3. cost of one vector-field evaluation per robot (adaptive controller, binary tree)")
    per_robot = {}
    for n in (4, 16, 64, 256, 1000):
        scenario = tree(n)
        fleet, y = fleet_arrays(scenario), initial_state(scenario)
        count = max(2000, 400000 // n)
        _evaluations(0.0, y, fleet, 10)
        best = np.inf
        for _ in range(5):
            start = time.perf_counter()
            _evaluations(0.0, y, fleet, count)
            best = min(best, (time.perf_counter() - start) / count / n)
        per_robot[n] = best
    for n, cost in per_robot.items():
        print(f"   N = {n:5d}   {cost * 1e9:7.1f} ns per robot   {cost / per_robot[64]:.2f}x of N = 64")
    flat = max(per_robot[n] for n in (64, 256, 1000)) / min(per_robot[n] for n in (64, 256, 1000))
    print(f"   spread from N = 64 on: {flat:.2f}x   (target <= 1.3x)")


SWEEP_CHUNK = 64  # the default --chunk of the command
SWEEP_TEXT = """base = "{base}"
name = "bench"
[axes]
"defaults.gains.kd" = [10.0, 15.0]
"excitation.p" = ["10*sin(0.5*t)", "20*sin(0.5*t)"]
[montecarlo]
runs = {runs}
seed = 1
position_spread = 3.0
heading_spread = 3.14
"""


def sweep_overhead(runs: int) -> None:
    import tempfile

    from distributed import Client, LocalCluster

    from leaderfollower.studies.sweep import load_sweep, prepare, run_sweep

    print(f"4. sweep on a local Dask cluster (2 worker processes) vs in-process Monte-Carlo (2 threads), "
          f"4 points x {runs} runs, dynamic, 30 s, rtol 1e-6")  # fmt: skip
    with tempfile.TemporaryDirectory() as folder:
        base = paper("paper-pe-dynamic", 1e-6, 1e-8)
        text = (bundled_scenario("paper-pe-dynamic")).read_text()
        text = text.replace("duration = 100.0", "duration = 30.0").replace("rtol = 1e-8", "rtol = 1e-6")
        (Path(folder) / "base.toml").write_text(text)
        (Path(folder) / "sweep.toml").write_text(SWEEP_TEXT.format(base="base.toml", runs=runs))
        sweep = load_sweep(Path(folder) / "sweep.toml")
        scenarios = [sweep.scenario(point) for point in range(len(sweep.points))]
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
            with Client(cluster) as client:
                client.run(lambda: lf.simulate(base))  # every worker loads the compiled code once
                montecarlo(scenarios[0], runs=2, workers=1)
                best_sweep, best_local = np.inf, np.inf
                for repeat in range(THROUGHPUT_REPEATS):  # interleaved, best of each
                    out = Path(folder) / f"out{repeat}"
                    start = time.perf_counter()
                    run_sweep(sweep, out, client, SWEEP_CHUNK, prepare(sweep, out, SWEEP_CHUNK, False))
                    best_sweep = min(best_sweep, time.perf_counter() - start)
                    start = time.perf_counter()
                    for scenario in scenarios:
                        montecarlo(scenario, runs=runs, seed=sweep.spec.seed, workers=2)
                    best_local = min(best_local, time.perf_counter() - start)
    robot_seconds = len(scenarios) * runs * 4 * 30.0
    print(f"   sweep on Dask    {robot_seconds / best_sweep:10.3g} robot-s/s  ({best_sweep:.2f} s)")
    print(f"   in-process       {robot_seconds / best_local:10.3g} robot-s/s  ({best_local:.2f} s)")
    print(f"   overhead of Dask {100 * (best_sweep / best_local - 1):+9.1f} %   (target < 10 %)")


def sampled_loop() -> None:
    print("5. sampled-data loop ([robot_loop], engine/sampled.py) against the continuous run, 100 s, 4 robots")
    for name, extra in (("paper-pe-dynamic", {}), ("paper-pe-adaptive", {"adaptation": "normalized"})):
        scenario = paper(name, 1e-8, 1e-10)
        for rate in (100.0, 1000.0):
            sampled = dataclasses.replace(scenario, robot_loop=RobotLoop(rate_hz=rate, **extra))
            lf.simulate(scenario), lf.simulate(sampled)  # compile / load the cache
            best = {"continuous": np.inf, "sampled": np.inf}
            for _ in range(REPEATS):  # interleaved, best of each
                for label, run in (("continuous", scenario), ("sampled", sampled)):
                    start = time.perf_counter()
                    result = lf.simulate(run)
                    best[label] = min(best[label], time.perf_counter() - start)
                    assert result.ok, result.message
            print(
                f"   {name:18s} {rate:6.0f} Hz  sampled {best['sampled'] * 1e3:7.1f} ms, continuous "
                f"{best['continuous'] * 1e3:7.1f} ms: {best['sampled'] / best['continuous']:.2f}x"
                f"{'   (target <= 3x)' if rate == 100.0 else ''}"
            )


def run_command() -> None:
    import subprocess  # noqa: PLC0415
    import tempfile  # noqa: PLC0415

    from leaderfollower.cli import write_run  # noqa: PLC0415

    print("6. `run` on paper-pe-adaptive (100 s): outputs against the simulation alone")
    scenario = lf.load_scenario(bundled_scenario("paper-pe-adaptive"))
    with tempfile.TemporaryDirectory() as folder:
        write_run(lf.simulate(scenario), Path(folder) / "warm")  # compile / load the cache, fonts
        simulation = outputs = np.inf
        for k in range(REPEATS):
            start = time.perf_counter()
            result = lf.simulate(scenario)
            middle = time.perf_counter()
            write_run(result, Path(folder) / f"run{k}")
            end = time.perf_counter()
            simulation, outputs = min(simulation, middle - start), min(outputs, end - middle)
        command = np.inf
        for k in range(3):
            start = time.perf_counter()
            command_line = [sys.executable, "-m", "leaderfollower.cli", "run"]
            command_line += [str(bundled_scenario("paper-pe-adaptive")), "--out", str(Path(folder) / f"cli{k}")]
            subprocess.run(command_line, check=True, capture_output=True)
            command = min(command, time.perf_counter() - start)
    print(f"   simulation {simulation * 1e3:7.1f} ms   figures + formation.gif + report.html {outputs * 1e3:7.1f} ms"
          f"   ratio {outputs / simulation:.1f}x")  # fmt: skip
    print(f"   simulation + outputs {simulation + outputs:.2f} s (target < 2 s);"
          f" the whole command in a fresh process {command:.2f} s")  # fmt: skip


def summary_cost() -> None:
    """``Result.summary()`` of a 1000-robot, 10 001-sample result (issue 9: it was O(N²·T)), against
    one pass over the formation errors ``|e|`` measured in the same run."""
    from leaderfollower.engine.results import Result  # noqa: PLC0415

    print("7. Result.summary() of N = 1000 robots, T = 10 001 samples (random arrays)")
    robots, samples = 1000, 10_001
    rng = np.random.default_rng(0)
    fields = {name: rng.normal(size=(samples, robots)) for name in ("x", "y", "theta", "v", "omega", "rho")}
    result = Result(
        scenario_name="bench", controller="adaptive", t=np.linspace(0.0, 500.0, samples),
        names=np.array([f"r{i}" for i in range(robots)]), leaders=np.array(["reference"] * robots),
        e=rng.normal(size=(samples, robots, 3)), eta_tilde=rng.normal(size=(samples, robots, 2)),
        tau=rng.normal(size=(samples, robots, 2)), theta_hat=rng.normal(size=(samples, robots, 3)),
        reference=rng.normal(size=(samples, 5)), params=rng.normal(size=(robots, 3)), **fields,
    )  # fmt: skip
    result.summary()  # compile the outcome pass
    best, one_pass = np.inf, np.inf
    for _ in range(3):
        start = time.perf_counter()
        result.summary()
        best = min(best, time.perf_counter() - start)
        start = time.perf_counter()
        np.linalg.norm(result.e, axis=-1)
        one_pass = min(one_pass, time.perf_counter() - start)
    start = time.perf_counter()
    for i in range(20):  # the former summary: a full (T, N) norm per robot, for 20 robots
        float(result.velocity_error_norm[-1, i])
    former = (time.perf_counter() - start) / 20 * robots
    print(
        f"   summary() {best:.3f} s = {best / one_pass:.1f}x one pass over |e| ({one_pass:.3f} s); "
        f"the former per-robot norms alone: ~{former:.1f} s   (target < 1 s)"
    )


ENSEMBLE_CASES = (("kinematic", 30.0), ("dynamic", 30.0), ("dynamic", 100.0), ("adaptive", 30.0))
"""Controllers and horizons of sections 8 and 9: the cases of issue 12's targets."""


def ensemble_throughput(runs: int) -> None:
    """8. The ensemble engine against dop853.integrate on the same runs, both over all cores."""
    from leaderfollower.engine import ensemble

    cores = os.cpu_count() or 1
    print(
        f"8. ensemble engine ({ensemble.LANES} lanes), {runs} runs, rtol 1e-6, paper poses +- 3 m / +- 3.14 rad, "
        f"{cores} threads, robot-s per wall second (best of {ENSEMBLE_PASSES[0]} to {ENSEMBLE_PASSES[1]} "
        f"interleaved passes, {ENSEMBLE_BUDGET:.0f} s per case), ratios to dop853.integrate on the same runs"
    )
    for controller, duration in ENSEMBLE_CASES:
        _ensemble_case(controller, duration, runs, cores)


# The VM's speed varies by up to 2x within a minute: each case takes the best of several passes
# (each pass times every engine once, in turn), as many as fit in the budget, within these bounds.
ENSEMBLE_PASSES = (2, 8)
ENSEMBLE_BUDGET = 30.0


def _ensemble_case(controller: str, duration: float, runs: int, cores: int) -> None:
    from concurrent.futures import ThreadPoolExecutor

    from leaderfollower.engine import dop853, ensemble
    from leaderfollower.engine.fleet import state_layout
    from leaderfollower.studies.draws import initial_conditions
    from leaderfollower.studies.montecarlo import _RunContext

    scenario = study_scenario(controller, duration, runs)  # the study benchmark 9 times too
    spec = scenario.montecarlo
    fleet, layout, times, solver = (
        fleet_arrays(scenario),
        state_layout(scenario),
        scenario.sample_times,
        scenario.solver,
    )
    y0s = np.tile(initial_state(scenario), (runs, 1))
    for run in range(runs):
        layout.blocks(y0s[run])[:, [0, 1, 2]] = initial_conditions(scenario, spec, run)
    steps = np.zeros((runs, 2), dtype=np.int64)
    # the engine takes the runs in the order montecarlo's lanes take them (its probe is timed
    # with montecarlo, not here): longest first for the adaptive loop, else in run order
    order = _RunContext(scenario, spec).lane_order(y0s)

    def scalar(run: int) -> None:
        states = np.empty((times.size, y0s.shape[1]))
        # a signal workspace per run, as montecarlo gives each: threads sharing fleet.stack race on
        # it (wrong reference signals now and then, so other steps: measured 88.5 % same steps of
        # 200 kinematic runs, 2 threads against 1)
        own = fleet._replace(stack=np.empty_like(fleet.stack))
        result = dop853.integrate(own, y0s[run], 0.0, times[-1], times, solver.rtol, solver.atol,
                                  solver.divergence_bound, solver.max_steps, states)  # fmt: skip
        steps[run] = result[5], result[6]

    ensemble.simulate_runs(fleet, y0s[:2], times, solver)  # compile / load the cache
    montecarlo(dataclasses.replace(scenario, montecarlo=dataclasses.replace(spec, runs=2)), workers=1)
    best = {"integrate": np.inf, "ensemble": np.inf, "montecarlo ensemble": np.inf, "montecarlo compiled": np.inf}
    last_share = np.nan  # of the ensemble's wall time, after 95 % of its runs had ended
    passes = 0
    began = time.perf_counter()
    with ThreadPoolExecutor(cores) as pool:
        while passes < ENSEMBLE_PASSES[1] and (
            passes < ENSEMBLE_PASSES[0] or time.perf_counter() - began < ENSEMBLE_BUDGET
        ):
            passes += 1
            start = time.perf_counter()
            list(pool.map(scalar, range(runs)))
            best["integrate"] = min(best["integrate"], time.perf_counter() - start)
            start, stamp = time.perf_counter(), ensemble.time_stamp()
            lanes = ensemble.simulate_runs(fleet, y0s[order], times, solver, threads=cores)  # one queue for all
            wall, ended = time.perf_counter() - start, ensemble.time_stamp()
            if wall < best["ensemble"] and ensemble.HAS_TIME_STAMPS:  # else the stamps are 0
                retired = np.sort(lanes.retired_at)
                last_share = (ended - retired[math.ceil(0.95 * runs) - 1]) / (ended - stamp)
            best["ensemble"] = min(best["ensemble"], wall)
            for engine in ("ensemble", "compiled"):
                start = time.perf_counter()
                montecarlo(scenario, workers=cores, engine=engine)
                best[f"montecarlo {engine}"] = min(best[f"montecarlo {engine}"], time.perf_counter() - start)
    same = np.mean((lanes.accepted == steps[order, 0]) & (lanes.rejected == steps[order, 1]))
    rate = {name: runs * len(scenario.robots) * duration / wall for name, wall in best.items()}
    base = rate["integrate"]
    print(
        f"   {controller:9s} {duration:5.0f} s   integrate {base:8.3g}   ensemble {rate['ensemble']:8.3g} "
        f"({rate['ensemble'] / base:4.2f}x)   montecarlo --engine ensemble {rate['montecarlo ensemble']:8.3g} "
        f"({rate['montecarlo ensemble'] / base:4.2f}x), compiled {rate['montecarlo compiled']:8.3g} "
        f"({rate['montecarlo compiled'] / base:4.2f}x)   same steps {100 * same:.1f}%   ({passes} passes)"
    )
    share = "not measured (no cycle counter)" if np.isnan(last_share) else f"{100 * last_share:.0f}% of its wall time"
    print(f"   {'':9s}          the ensemble's last 5% of runs to end: {share}")
    if controller == "adaptive":  # a study cannot end before its slowest run
        slowest = np.argsort(steps[:, 0])[-max(1, runs // 20) :]
        start = time.perf_counter()
        scalar(int(slowest[-1]))
        alone = time.perf_counter() - start
        print(
            f"   adaptive: accepted steps per run median {np.median(steps[:, 0]):.0f}, max {steps[:, 0].max()}; "
            f"the slowest 5% of runs take {100 * steps[slowest, 0].sum() / steps[:, 0].sum():.0f}% of all steps; "
            f"the slowest run alone (dop853.integrate) takes {100 * alone / best['montecarlo ensemble']:.0f}% "
            f"of the ensemble study's wall time"
        )


ISSUE_12_BASELINE = "b3530d8"
"""The last commit before the ensemble engine's first draft: its ``montecarlo`` is the "today" of
issue 12's targets (one run at a time on the compiled engine, libm's sin and cos)."""
REPOSITORY = Path(__file__).resolve().parents[1]
BASELINE_DIR = REPOSITORY / "build" / f"baseline-{ISSUE_12_BASELINE}"
STUDY_TIMER = Path(__file__).resolve().parent / "study_timer.py"


def _baseline_sources() -> Path | None:
    """The baseline commit's ``src`` tree, extracted once into build/ (where its Numba cache then
    stays); None when this clone's history does not hold the commit (a shallow clone)."""
    if (BASELINE_DIR / "src" / "leaderfollower").is_dir():
        return BASELINE_DIR / "src"
    archive = subprocess.run(
        ["git", "-C", str(REPOSITORY), "archive", "--format=tar", ISSUE_12_BASELINE, "src"],
        capture_output=True,
        check=False,
    )
    if archive.returncode != 0:
        return None
    partial = BASELINE_DIR.with_name(BASELINE_DIR.name + ".partial")
    if partial.exists():
        shutil.rmtree(partial)
    partial.mkdir(parents=True)
    with tarfile.open(fileobj=io.BytesIO(archive.stdout)) as tar:
        tar.extractall(partial, filter="data")
    partial.rename(BASELINE_DIR)
    return BASELINE_DIR / "src"


class _StudyProcess:
    """A :mod:`study_timer` process on the sources of ``source``: one study per :meth:`time`."""

    def __init__(self, source: Path, controller: str, duration: float, runs: int, workers: int) -> None:
        environment = dict(os.environ, PYTHONPATH=str(source))
        self.process = subprocess.Popen(
            [sys.executable, str(STUDY_TIMER), controller, str(duration), str(runs), str(workers)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=environment,
            cwd=str(REPOSITORY / "build"),
        )
        if self.process.stdout.readline().strip() != "ready":
            raise RuntimeError(f"the study timer on {source} did not start")

    def time(self) -> tuple[float, np.ndarray]:
        self.process.stdin.write("go\n")
        self.process.stdin.flush()
        answer = json.loads(self.process.stdout.readline())
        return answer["wall"], np.array(answer["final_e"], dtype=float)

    def close(self) -> None:
        self.process.stdin.close()
        self.process.wait(timeout=60)


# Issue 12's targets, robot-seconds per wall second on its machine; the adaptive one as a ratio.
ISSUE_12_TARGETS = {("kinematic", 30.0): 1e6, ("dynamic", 30.0): 1.5e5, ("dynamic", 100.0): 1.5e5}
ISSUE_12_ADAPTIVE_RATIO = 3.0


def against_baseline(runs: int) -> None:
    """9. montecarlo now against montecarlo at ISSUE_12_BASELINE, same runs, interleaved passes."""
    cores = os.cpu_count() or 1
    print(
        f"9. montecarlo against montecarlo at {ISSUE_12_BASELINE} (issue 12's baseline), {runs} runs as in 8, "
        f"{cores} threads, each in its own process, best of {ENSEMBLE_PASSES[0]} to {ENSEMBLE_PASSES[1]} "
        f"interleaved passes ({ENSEMBLE_BUDGET:.0f} s per case)"
    )
    baseline = _baseline_sources()
    if baseline is None:
        print(f"   not measured: commit {ISSUE_12_BASELINE} is not in this clone's history (a shallow clone?)")
        return
    for controller, duration in ENSEMBLE_CASES:
        processes = {
            "baseline": _StudyProcess(baseline, controller, duration, runs, cores),
            "now": _StudyProcess(REPOSITORY / "src", controller, duration, runs, cores),
        }
        best, final_e = {name: np.inf for name in processes}, {}
        passes, began = 0, time.perf_counter()
        while passes < ENSEMBLE_PASSES[1] and (
            passes < ENSEMBLE_PASSES[0] or time.perf_counter() - began < ENSEMBLE_BUDGET
        ):
            passes += 1
            for name, process in processes.items():
                wall, final_e[name] = process.time()
                best[name] = min(best[name], wall)
        for process in processes.values():
            process.close()
        robots = final_e["now"].shape[1]
        rate = {name: runs * robots * duration / wall for name, wall in best.items()}
        ratio = rate["now"] / rate["baseline"]
        # the baseline's sin and cos were libm's: its runs take slightly other steps, so the same
        # runs agree to the solver's tolerances, not to the bit
        agree = np.abs(final_e["now"] - final_e["baseline"]) <= RTOL * np.abs(final_e["baseline"]) + ATOL
        target = (
            f"target {ISSUE_12_ADAPTIVE_RATIO:.0f}x"
            if controller == "adaptive"
            else f"target {ISSUE_12_TARGETS[(controller, duration)]:.3g}"
        )
        print(
            f"   {controller:9s} {duration:5.0f} s   baseline {rate['baseline']:8.3g}   now {rate['now']:8.3g} "
            f"({ratio:4.2f}x, {target})   final |e| of every robot within {RTOL:g} relative + {ATOL:g}: "
            f"{100 * np.mean(np.all(agree, axis=1)):.1f}% of runs   ({passes} passes)"
        )


def _child_seconds(command: list[str], environment: dict[str, str]) -> tuple[float, float]:
    """(wall, CPU) seconds of a child process, its own children's CPU included."""
    import resource  # noqa: PLC0415

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(command, check=True, capture_output=True, env=environment, cwd=str(REPOSITORY))
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def cold_start() -> None:
    """10. Compiling from an empty cache, per kernel and per first command; a warm run's parts."""
    import tempfile  # noqa: PLC0415

    from leaderfollower.engine import warm  # noqa: PLC0415

    print("10. cold start: wall and CPU seconds from an empty Numba cache (NUMBA_CACHE_DIR of its own), fresh process")
    python = sys.executable
    jobs = [(warm.describe(kernel), [python, "-m", "leaderfollower.engine.warm", kernel]) for kernel in warm.KERNELS]
    jobs += [
        ("run paper-pe-dynamic --out DIR (outputs included)", [python, "-m", "leaderfollower.cli", "run",
                                                               "paper-pe-dynamic", "--out", "{out}"]),
        ("montecarlo paper-pe-dynamic --runs 32", [python, "-m", "leaderfollower.cli", "montecarlo",
                                                   "paper-pe-dynamic", "--runs", "32", "--out", "{out}",
                                                   "--no-progress"]),
    ]  # fmt: skip
    for name, command in jobs:
        with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as folder:
            environment = dict(os.environ, NUMBA_CACHE_DIR=cache)
            line = [part.replace("{out}", str(Path(folder) / "out")) for part in command]
            wall, cpu = _child_seconds(line, environment)
        print(f"   {name:52s} wall {wall:6.1f} s   CPU {cpu:6.1f} s")
    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder) / "warm"
        command = [python, "-m", "leaderfollower.cli", "run", "paper-pe-dynamic", "--out", str(out), "--force"]
        _child_seconds(command, dict(os.environ))  # fills this checkout's cache when it lacks the kernel
        importing = [python, "-c", "import leaderfollower.cli, leaderfollower.engine.simulation"]
        imports = min(_child_seconds(importing, dict(os.environ))[0] for _ in range(3))
        whole = min(_child_seconds(command, dict(os.environ))[0] for _ in range(3))
        solver = json.loads((out / "summary.json").read_text())["solver"]
    print(
        f"   warm `run paper-pe-dynamic`, fresh process: {whole:.2f} s in all (target <= 2 s): imports "
        f"{imports:.2f} s, loading the cache {solver['load_s']:.2f} s, simulation {solver['wall_s']:.3f} s, "
        f"the rest (scenario, outputs) {whole - imports - solver['load_s'] - solver['wall_s']:.2f} s"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=200, help="runs per Monte-Carlo measurement")
    parser.add_argument(
        "--only",
        choices=(
            "single",
            "throughput",
            "scaling",
            "sweep",
            "sampled",
            "run",
            "summary",
            "ensemble",
            "baseline",
            "cold",
        ),
        default=None,
    )
    args = parser.parse_args()
    if args.only in (None, "single"):
        single_run()
    if args.only in (None, "throughput"):
        throughput(args.runs)
    if args.only in (None, "scaling"):
        scaling()
    if args.only in (None, "sweep"):
        sweep_overhead(args.runs)
    if args.only in (None, "sampled"):
        sampled_loop()
    if args.only in (None, "run"):
        run_command()
    if args.only in (None, "summary"):
        summary_cost()
    if args.only in (None, "ensemble"):
        ensemble_throughput(args.runs)
    if args.only in (None, "baseline"):
        against_baseline(args.runs)
    if args.only in (None, "cold"):
        cold_start()


if __name__ == "__main__":
    main()
