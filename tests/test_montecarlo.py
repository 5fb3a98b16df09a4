"""Monte-Carlo studies: deterministic, reproducible run by run, robust to diverging runs."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from leaderfollower import simulate
from leaderfollower.engine import dop853, ensemble
from leaderfollower.engine.results import SETTLE_TOLERANCE
from leaderfollower.scenario.bundled import bundled_scenario
from leaderfollower.scenario.types import MonteCarlo, Output
from leaderfollower.studies import draws as draws_module
from leaderfollower.studies import montecarlo as montecarlo_module
from leaderfollower.studies.draws import initial_conditions, initial_poses, run_generator, run_scenario, unit_draws
from leaderfollower.studies.montecarlo import RowTable, montecarlo, slowest_results, study_columns, write_study
from leaderfollower.views.plots import montecarlo_figures


@pytest.fixture(scope="module")
def short(paper):
    """The paper's PE scenario with known parameters, cut to 12 s so a study takes a second."""
    base = paper("paper-pe-dynamic", rtol=1e-6, atol=1e-8)
    return dataclasses.replace(
        base,
        duration=12.0,
        output=Output(dt=0.05),
        montecarlo=MonteCarlo(runs=6, seed=7, position_spread=2.0, heading_spread=1.0),
    )


def read_csv(path):
    with open(path, newline="") as stream:
        return list(csv.DictReader(stream))


def test_initial_conditions_are_uniform_within_the_spreads(short):
    spec = dataclasses.replace(short.montecarlo, runs=400)
    nominal = np.array([(r.initial.x, r.initial.y, r.initial.theta) for r in short.robots])
    draws = np.array([initial_conditions(short, spec, k) for k in range(spec.runs)]) - nominal
    assert np.all(np.abs(draws[..., :2]) <= spec.position_spread)
    assert np.all(np.abs(draws[..., 2]) <= spec.heading_spread)
    # A uniform law on [-s, s] has mean 0 and standard deviation s/√3 (400 draws: ±5 %).
    assert np.abs(draws[..., 0].mean()) < 0.15
    assert draws[..., 0].std() == pytest.approx(spec.position_spread / np.sqrt(3), rel=0.05)
    assert not np.allclose(draws[0], draws[1])  # runs differ


@pytest.mark.parametrize("seed", [0, 1, 7, 2**32 - 1, 2**32, 2**40 + 3])
def test_a_runs_generator_is_default_rng_of_seed_and_run(seed):
    # the documented stream of run k: numpy.random.default_rng([seed, k]), also where the
    # fast path (one 32-bit word each) does not apply
    for run in (0, 1, 12345, 2**32 - 1, 2**32, 2**33 + 5):
        expected = np.random.default_rng([seed, run]).uniform(-1.0, 1.0, size=(5, 3))
        assert np.array_equal(run_generator(seed, run).uniform(-1.0, 1.0, size=(5, 3)), expected)


def test_a_batchs_seed_words_are_numpys_seed_sequence():
    # the words PCG64 seeds itself from, against NumPy's SeedSequence run by run: the edges of
    # the 32-bit words and random pairs
    rng = np.random.default_rng(2026)
    seeds = [0, 1, 7, 2**31, 2**32 - 1, *rng.integers(0, 2**32, size=6).tolist()]
    runs = np.array([0, 1, 2, 255, 65536, 2**31 - 1, 2**32 - 1, *rng.integers(0, 2**32, size=25)], dtype=np.uint64)
    words = np.empty((runs.size, 4), dtype=np.uint64)
    for seed in seeds:
        draws_module._seed_words(seed, runs, words)
        for run, got in zip(runs.tolist(), words, strict=True):
            assert np.array_equal(got, np.random.SeedSequence([seed, run]).generate_state(4, np.uint64)), (seed, run)


@pytest.mark.parametrize("seed", [0, 3, 2**32 - 1, 2**32, 2**40 + 3])
def test_a_batchs_draws_are_each_runs_default_rng(seed):
    # also where the batch path does not apply (a seed or a run past 32 bits): NumPy's own
    batches = [list(range(40)), [9, 2, 2**32 - 1, 2], [5, 2**32, 1], [2**33 + 5]]
    for runs in batches:
        draws = unit_draws(seed, runs, 12)
        expected = [np.random.default_rng([seed, run]).uniform(-1.0, 1.0, size=12) for run in runs]
        assert np.array_equal(draws, np.array(expected))
    assert unit_draws(seed, [], 12).shape == (0, 12)


def test_the_batch_path_is_taken_and_checked_against_numpy(monkeypatch):
    # on this NumPy the batch path gives NumPy's numbers, so studies take it...
    draws_module._batch_draws_are_numpys.cache_clear()
    assert draws_module._batch_draws_are_numpys()
    # ...and a batch path that disagreed (here: wrong seed words) would be left for NumPy's own
    monkeypatch.setattr(draws_module, "_seed_words", lambda seed, runs, out: out.fill(12345))
    draws_module._batch_draws_are_numpys.cache_clear()
    try:
        assert not draws_module._batch_draws_are_numpys()
        expected = np.array([np.random.default_rng([4, run]).uniform(-1.0, 1.0, size=6) for run in range(8)])
        assert np.array_equal(unit_draws(4, range(8), 6), expected)
    finally:
        draws_module._batch_draws_are_numpys.cache_clear()


def test_the_initial_poses_of_a_batch_are_each_runs_own(short):
    spec = short.montecarlo
    runs = [3, 0, 11, 5]
    poses = initial_poses(short, spec, runs)
    nominal = np.array([(r.initial.x, r.initial.y, r.initial.theta) for r in short.robots])
    spread = np.array([spec.position_spread, spec.position_spread, spec.heading_spread])
    for row, run in zip(poses, runs, strict=True):
        draws = np.random.default_rng([spec.seed, run]).uniform(-1.0, 1.0, size=nominal.shape)
        assert np.array_equal(row, nominal + draws * spread)
        assert np.array_equal(row, initial_conditions(short, spec, run))


def test_a_slow_block_gets_its_notice_once_and_a_quick_one_none():
    said = []
    with montecarlo_module._notice_after(0.05, "slow", said.append):
        time.sleep(0.5)
    assert said == ["slow"]
    with montecarlo_module._notice_after(0.2, "quick", said.append):
        pass
    time.sleep(0.4)  # the timer would have fired by now
    assert said == ["slow"]


def test_the_progress_bar_says_when_the_engine_is_slow_to_start(short, monkeypatch, capsys):
    # a start as slow as a compilation (here: 0.3 s against a 0.05 s threshold) is explained on
    # stderr, with the progress bar only; a start that loads the kernel (this process has it) is not
    montecarlo(short, runs=2, progress=True)
    assert montecarlo_module.COMPILE_NOTICE not in capsys.readouterr().err
    start = ensemble.RunQueue.start

    def slow_start(queue, threads):
        time.sleep(0.3)
        start(queue, threads)

    monkeypatch.setattr(ensemble.RunQueue, "start", slow_start)
    monkeypatch.setattr(montecarlo_module, "COMPILE_NOTICE_AFTER", 0.05)
    study = montecarlo(short, runs=2, progress=True)
    assert montecarlo_module.COMPILE_NOTICE in capsys.readouterr().err
    assert len(study.rows) == 2 and not study.interrupted
    montecarlo(short, runs=2, progress=False)
    assert montecarlo_module.COMPILE_NOTICE not in capsys.readouterr().err


def _rows_of(scenario, count, seed=3):
    """Rows as a study records them, in a shuffled order: statuses, messages, NaN cells, -0.0."""
    columns = study_columns(scenario)
    rng = np.random.default_rng(seed)
    rows = []
    for run in rng.permutation(count):
        row = {column: float(rng.normal()) for column in columns[2:-1]}
        status = ("ok", "diverged", "failed")[run % 3]
        row.update(run=int(run), status=status, message="" if status == "ok" else f"run {run} stopped at t = 1 s")
        row[columns[5]] = float("nan") if run % 4 == 0 else -0.0 if run % 4 == 1 else row[columns[5]]
        rows.append({column: row[column] for column in columns})
    return columns, rows


def test_the_row_table_gives_back_the_rows_recorded_in_run_order(short):
    columns, rows = _rows_of(short, 500)
    table = RowTable(columns)
    for row in rows:
        table.append(row)
    table = table.sorted_by_run()
    expected = sorted(rows, key=lambda row: row["run"])
    assert len(table) == len(expected)
    for got, want in zip(table, expected, strict=True):
        assert list(got) == list(columns)
        for column in columns:
            assert type(got[column]) is type(want[column]), column
            if isinstance(want[column], float):
                assert np.float64(got[column]).tobytes() == np.float64(want[column]).tobytes(), column
            else:
                assert got[column] == want[column], column
    assert table[-1]["run"] == len(table) - 1
    assert [row["run"] for row in table[10:13]] == [10, 11, 12]
    with pytest.raises(IndexError):
        table[len(table)]


def test_the_row_table_holds_a_row_in_a_few_hundred_bytes(short):
    """The whole table of a study stays in memory (its summary and figures need it): 8 bytes a
    number, not a Python object each (rows as tuples took about 1.2 kB a run here)."""
    import tracemalloc

    columns, rows = _rows_of(short, 2000)
    rows = [dict(row, status="ok", message="") for row in rows] * 25  # 50 000 rows
    tracemalloc.start()
    try:
        table = RowTable(columns)
        for row in rows:
            table.append(row)
        table = table.sorted_by_run()
        held, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    numbers = len(columns) - 3
    assert held / len(rows) < 1.6 * (8 * numbers + 9) + 16, f"{held / len(rows):.0f} bytes a row"


def test_same_seed_gives_an_identical_table_whatever_the_threads(short, tmp_path):
    one = montecarlo(short, workers=1)
    two = montecarlo(short, workers=2)
    one.write_csv(tmp_path / "a.csv")
    two.write_csv(tmp_path / "b.csv")
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    other = montecarlo(short, seed=8, workers=2)
    assert other.rows[0]["R1_x0"] != one.rows[0]["R1_x0"]


def test_a_run_resimulated_alone_gives_the_outcome_it_had_in_the_batch(short, tmp_path):
    # bit for bit, with the ensemble engine (the default) as with the compiled one (tests/test_ensemble.py)
    study = montecarlo(short, workers=2)
    study.write_csv(tmp_path / "runs.csv")
    rows = read_csv(tmp_path / "runs.csv")
    for k in (0, 4):
        alone = simulate(run_scenario(short, study.spec, k))
        outcome = alone.outcome()
        row = rows[k]
        for i, robot in enumerate(short.robots):
            initial = alone.x[0, i], alone.y[0, i], alone.theta[0, i]
            assert tuple(float(row[f"{robot.name}_{c}"]) for c in ("x0", "y0", "theta0")) == initial
            assert float(row[f"{robot.name}_final_e"]) == outcome["final_e"][i]
            assert float(row[f"{robot.name}_peak_tau"]) == outcome["peak_tau"][i]
            settle = row[f"{robot.name}_settle_time"]
            assert (float(settle) if settle else np.nan) == pytest.approx(outcome["settle_time"][i], nan_ok=True)


def test_summary_agrees_with_a_recount_of_the_table(short, tmp_path):
    study = montecarlo(short, runs=8, workers=2)
    write_study(study, tmp_path)
    montecarlo_figures(study, slowest_results(study, 2), tmp_path)
    rows = read_csv(tmp_path / "runs.csv")
    summary = json.loads((tmp_path / "summary.json").read_text())
    names = [r.name for r in short.robots]
    converged = [r["status"] == "ok" and all(float(r[f"{n}_final_e"]) < SETTLE_TOLERANCE for n in names) for r in rows]
    assert summary["runs"] == len(rows) == 8
    assert summary["fraction_converged"] == pytest.approx(np.mean(converged))
    settle = [max(float(r[f"{n}_settle_time"]) if r[f"{n}_settle_time"] else np.inf for n in names) for r in rows]
    finite = [s for s in settle if np.isfinite(s)]
    if finite:
        assert summary["settle_time_percentiles"]["p50"] == pytest.approx(np.percentile(finite, 50))
    assert summary["worst_run"] == int(rows[int(np.argmax(settle))]["run"])
    for name in ("settle_time_histogram.png", "settle_vs_distance.png", "slowest_runs.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_diverging_run_is_recorded_and_the_batch_completes(short):
    # A bound of 20 on the state: positions stay within it for 5 s, but in some runs the robots'
    # catch-up transients spin faster than 20 rad/s.
    tight = dataclasses.replace(
        short,
        duration=5.0,
        solver=dataclasses.replace(short.solver, divergence_bound=20.0),
        montecarlo=dataclasses.replace(short.montecarlo, runs=10, position_spread=4.0),
    )
    study = montecarlo(tight, workers=2)
    statuses = [row["status"] for row in study.rows]
    assert len(study.rows) == 10
    assert "diverged" in statuses and "ok" in statuses
    for row in study.rows:
        if row["status"] == "diverged":
            assert row["t_stop"] < tight.duration
            assert "diverged at t = " in row["message"] and "robot '" in row["message"]
        else:
            assert row["t_stop"] == tight.duration and row["message"] == ""


def test_interrupting_a_study_keeps_the_runs_finished_so_far(short):
    calls = []

    def stop_after_three(done, total):
        calls.append(done)
        if done == 3:
            raise KeyboardInterrupt

    # the ensemble's threads take runs as their lanes free up: those under way when the study
    # stops (at most 2 threads' lanes, and the runs that ended before this thread saw them) end
    study = montecarlo(short, runs=400, workers=2, on_run=stop_after_three)
    assert study.interrupted
    assert 3 <= len(study.rows) < 400
    assert calls == list(range(1, len(study.rows) + 1))  # every kept run reported once
    assert [row["run"] for row in study.rows] == sorted(row["run"] for row in study.rows)


def test_ctrl_c_on_the_command_line_writes_the_rows_finished_so_far(tmp_path):
    scenario = tmp_path / "study.toml"
    text = bundled_scenario("paper-pe-adaptive").read_text().replace("duration = 100.0", "duration = 20.0")
    assert "duration = 20.0" in text  # the runs under way end soon after the Ctrl-C
    scenario.write_text(text + "\n[montecarlo]\nruns = 100000\nseed = 1\n")
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    process = subprocess.Popen(
        [sys.executable, "-m", "leaderfollower.cli", "montecarlo", str(scenario), "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
    )
    deadline = time.monotonic() + 120
    progress = b""
    while time.monotonic() < deadline and b"3/100000" not in progress:  # the progress bar on stderr
        progress += process.stderr.read1(4096)
    process.send_signal(signal.SIGINT)
    stdout, stderr = process.communicate(timeout=120)
    assert process.returncode == 130, stderr.decode()[-2000:]
    rows = read_csv(out / "runs.csv")
    assert 3 <= len(rows) < 100000
    assert json.loads((out / "summary.json").read_text())["interrupted"] is True


@pytest.fixture(scope="module")
def adaptive_study(paper):
    """The paper's adaptive loop over 1 s (most of a run's steps are in its first quarter
    second), 24 runs from ± 3 m and ± 3 rad: their step counts differ by 100x."""
    base = paper("paper-pe-adaptive", rtol=1e-6, atol=1e-8)
    spec = MonteCarlo(runs=24, seed=5, position_spread=3.0, heading_spread=3.0)
    return dataclasses.replace(base, duration=1.0, output=Output(dt=0.05), montecarlo=spec)


def test_the_adaptive_runs_are_ordered_by_their_cost_longest_first(adaptive_study):
    """The probe's order against each run's attempts, counted by integrating it whole: the
    costliest run comes first and the first third of the order holds several times the attempts
    of the last third (a reversed or a random order fails both)."""
    context = montecarlo_module._RunContext(adaptive_study, adaptive_study.montecarlo)
    y0s = context.initial_states(range(24))
    order = context.lane_order(y0s)
    assert sorted(order.tolist()) == list(range(24))
    solver, times = adaptive_study.solver, adaptive_study.sample_times
    attempts = np.empty(24)
    for r, y0 in enumerate(y0s):
        states = np.empty((times.size, y0.size))
        status = dop853.integrate(
            context.fleet, y0.copy(), 0.0, times[-1], times, solver.rtol, solver.atol,
            solver.divergence_bound, solver.max_steps, states,
        )  # fmt: skip
        attempts[r] = status[5] + status[6]
    assert attempts.max() > 20 * attempts.min()  # a study where the order matters
    in_order = attempts[order]
    assert np.argmax(attempts) in order[:3]
    assert in_order[:8].sum() > 4 * in_order[-8:].sum()


def test_runs_taken_longest_first_give_the_rows_of_runs_taken_in_order(adaptive_study, monkeypatch):
    """The order in which the lanes take the runs changes no row, on one thread or two or in a
    sweep's chunk: each row is its own run's (the order of this study is not the identity)."""
    context = montecarlo_module._RunContext(adaptive_study, adaptive_study.montecarlo)
    assert not np.array_equal(context.lane_order(context.initial_states(range(24))), np.arange(24))
    assert adaptive_study.controller in montecarlo_module.LONGEST_FIRST
    longest_first = [montecarlo(adaptive_study, workers=w).rows for w in (1, 2)]
    runs = [5, 3, 11, 0, 17, 23, 8]  # a sweep's chunk (context.rows): the rows in the order asked
    chunk = context.rows(runs)
    monkeypatch.setattr(montecarlo_module, "LONGEST_FIRST", ())
    in_order = montecarlo(adaptive_study, workers=2).rows
    assert [row["run"] for row in chunk] == runs
    for rows in (*longest_first, chunk):
        expected = [in_order[row["run"]] for row in rows]
        assert len(rows) in (24, len(runs))
        for a, b in zip(rows, expected, strict=True):
            assert a.keys() == b.keys()
            for column in a:
                np.testing.assert_equal(a[column], b[column], err_msg=column)  # to the last bit
