"""The ensemble engine: runs side by side in SIMD lanes give the scalar engine's steps and outcomes."""

from __future__ import annotations

import dataclasses
import os
import re

import numpy as np
import pytest
from conftest import random_tree_scenario
from numba import njit

from leaderfollower.core.closedloop import (
    ACCEL,
    ETA,
    REFERENCE_ROWS,
    SIGNAL_COLUMNS,
    TAU,
    E,
    fleet_rhs,
    signals_along,
)
from leaderfollower.core.layout import ADAPTIVE, DYNAMIC, KINEMATIC, THETA, X, Y
from leaderfollower.engine import dop853, ensemble
from leaderfollower.engine._blas import combine_rows, dot_self
from leaderfollower.engine.dop853 import E3, E5, A, B
from leaderfollower.engine.fleet import fleet_arrays, initial_state, state_layout
from leaderfollower.engine.lanes.field import (
    SCRATCH_ROWS,
    TABLE_STAGES,
    TABLE_WIDTH,
    given_rhs,
    lanes_rhs,
    reference_table,
    robot_arrays,
    robot_lanes,
)
from leaderfollower.engine.lanes.intrinsics import HAS_TIME_STAMPS, borrowed, time_stamp
from leaderfollower.engine.lanes.layout import LANES, SIG_AV, SIG_AW, SIG_E, SIG_ROWS, SIG_TAU, SIG_V, SIG_W
from leaderfollower.engine.lanes.openblas import BIT_EQUAL_ORDER, ddot, ddot_lanes, gemv_lanes
from leaderfollower.engine.lanes.samples import interpolate_slots, queue_step_samples
from leaderfollower.engine.lanes.workspace import workspaces
from leaderfollower.engine.results import _outcome
from leaderfollower.scenario.types import MonteCarlo, Output, SetpointReference, VanishingReference
from leaderfollower.studies.draws import initial_conditions
from leaderfollower.studies.montecarlo import montecarlo

L = LANES


def _short(scenario, controller=None, duration=6.0, **solver):
    solver = {"rtol": 1e-6, "atol": 1e-8, **solver}
    return dataclasses.replace(
        scenario,
        controller=controller or scenario.controller,
        duration=duration,
        output=Output(dt=0.05),
        solver=dataclasses.replace(scenario.solver, **solver),
        montecarlo=MonteCarlo(runs=20, seed=5, position_spread=3.0, heading_spread=3.0),
    )


def _initial_states(scenario, runs):
    layout, nominal, spec = state_layout(scenario), initial_state(scenario), scenario.montecarlo
    y0s = np.tile(nominal, (runs, 1))
    for run in range(runs):
        layout.blocks(y0s[run])[:, [X, Y, THETA]] = initial_conditions(scenario, spec, run)
    return y0s


def _scalar_runs(scenario, y0s):
    """dop853.integrate run by run: (status, t_stop, bad, samples, nfev, accepted, rejected), states."""
    fleet, times, solver = fleet_arrays(scenario), scenario.sample_times, scenario.solver
    results = []
    for y0 in y0s:
        states = np.full((times.size, y0.size), np.nan)
        bound, limit = solver.divergence_bound, solver.max_steps
        status = dop853.integrate(fleet, y0, 0.0, times[-1], times, solver.rtol, solver.atol, bound, limit, states)
        results.append((status, states))
    return results


def _reduce(times, states, fleet, tolerance, ok):
    """The outcome of one run's samples by results' own reduction, at ``tolerance``."""
    signals = signals_along(times, states, fleet)
    n = fleet.parents.size
    final_e, settle, peak, theta_tilde = (np.empty(n) for _ in range(4))
    theta_hat = states[:, 3:].reshape(times.size, n, -1)[:, :, 6:9] if fleet.controller == ADAPTIVE else None
    if theta_hat is None:
        theta_hat = np.full((times.size, n, 3), np.nan)
    distance = _outcome(
        times, signals[:, :, E : E + 3], signals[:, :, TAU : TAU + 2], np.ascontiguousarray(theta_hat),
        fleet.params, tolerance if ok else -1.0, final_e, settle, peak, theta_tilde,
    )  # fmt: skip
    return final_e, settle, peak, theta_tilde, distance


RUN_FIELDS = ("status", "t_stop", "nfev", "accepted", "rejected", "samples", "initial_distance", "final_e")
RUN_FIELDS += ("settle_time", "peak_tau", "final_theta_tilde", "bad_component")


def runs_of(done, rows) -> dict[str, np.ndarray]:
    """The fields of runs ``rows`` of ``done`` (EnsembleRuns), by name."""
    return {field: getattr(done, field)[rows] for field in RUN_FIELDS}


def theta_tilde_atol(fleet):
    """An absolute tolerance on each robot's final |Θ̃| where the lanes' sums are not OpenBLAS's
    (0 where BIT_EQUAL_ORDER): 1e-6 of its |Θ|, the runs' rtol. Θ̃ = Θ̂ - Θ is a difference,
    and a converged estimate leaves it at the integration error of Θ̂ (some 1e-9 of |Θ| in these
    runs, that is 1e-5 relative and more of a |Θ̃| of 1e-4 or less)."""
    return 0.0 if BIT_EQUAL_ORDER else 1e-6 * np.linalg.norm(fleet.params, axis=1)


def assert_close(actual, desired, rtol, atol=0.0, err_msg="") -> None:
    """np.testing.assert_allclose (NaNs equal) with an ``atol`` that may be an array (per robot)."""
    actual, desired = np.asarray(actual, dtype=float), np.asarray(desired, dtype=float)
    ok = np.isclose(actual, desired, rtol=rtol, atol=atol, equal_nan=True)
    assert np.all(ok), f"{err_msg}: {actual[~ok]} (actual) against {desired[~ok]} (desired)"


def assert_runs_agree(actual, expected, fleet, fields=RUN_FIELDS) -> None:
    """The same runs' results (EnsembleRuns or :func:`runs_of`) from two calls that integrated them
    differently (batched with other runs, by other threads: more or fewer of their steps in the
    lanes, the rest in the scalar engine): the same to the last bit where the lanes' sums are
    OpenBLAS's (BIT_EQUAL_ORDER). Elsewhere the lanes' sums and the scalar engine's round
    differently, and a run may take a few steps in a thousand more or fewer, by the rule of
    test_ensemble_takes_the_scalar_engines_steps_and_gives_its_outcomes: the same status, samples
    and bad component, accepted steps within 2e-3, final |e|, t_stop and initial distance within
    1e-6 relative; where a run's steps agree, the same counts and the rest within 1e-6 relative,
    where they do not, peak |τ| and final |Θ̃| within 1e-3 (|Θ̃| also within theta_tilde_atol)."""

    def get(runs, field):
        return np.asarray(runs[field] if isinstance(runs, dict) else getattr(runs, field))

    if BIT_EQUAL_ORDER:
        for field in fields:
            np.testing.assert_array_equal(get(actual, field), get(expected, field), err_msg=field)
        return
    same = np.all([get(actual, count) == get(expected, count) for count in ("accepted", "rejected")], axis=0)
    for field in fields:
        mine, theirs = get(actual, field), get(expected, field)
        if field in ("status", "samples", "bad_component"):
            np.testing.assert_array_equal(mine, theirs, err_msg=field)
        elif field == "accepted":
            assert np.all(np.abs(mine - theirs) <= 1 + 2e-3 * theirs), (field, mine, theirs)
        elif field in ("nfev", "rejected"):
            np.testing.assert_array_equal(mine[same], theirs[same], err_msg=field)
        elif field in ("settle_time", "peak_tau", "final_theta_tilde"):
            atol = theta_tilde_atol(fleet) if field == "final_theta_tilde" else 0.0
            assert_close(mine[same], theirs[same], 1e-6, atol, err_msg=field)
            if field != "settle_time":
                assert_close(mine[~same], theirs[~same], 1e-3, atol, err_msg=field)
        else:  # t_stop, initial_distance, final_e
            np.testing.assert_allclose(mine, theirs, rtol=1e-6, err_msg=field)


def assert_sums_agree(actual, expected, magnitude) -> None:
    """Lane sums and OpenBLAS's: bit for bit where the lanes sum in its order (BIT_EQUAL_ORDER:
    its SkylakeX or Haswell kernels), elsewhere to within 1e-12 of the sum of the terms'
    magnitudes ``magnitude`` (the same sum in another order)."""
    if BIT_EQUAL_ORDER:
        np.testing.assert_array_equal(actual, expected)
    else:
        error = np.abs(np.asarray(actual) - expected)
        assert np.all(error <= 1e-12 * magnitude), f"largest error {np.max(error / magnitude):.3g} of the magnitude"


def _lanes(fleet, t, states):
    """lanes_rhs on up to LANES states (rows of ``states``) at times ``t``: ẏ (lanes, n) and signals."""
    count, n = states.shape
    y = np.zeros(n * L)
    y.reshape(n, L)[:, :count] = states.T
    dy = np.zeros(n * L)
    sig = np.zeros((fleet.parents.size + 1) * SIG_ROWS * L)
    times = np.zeros(L)
    times[:count] = t
    stack = np.zeros(2 * fleet.stack.shape[0] * L)
    scratch, known = np.zeros(SCRATCH_ROWS * L), np.zeros(3 * fleet.stack.shape[0])
    lanes_rhs(fleet.controller, fleet, times, y, 0, dy, 0, sig, scratch, stack, known, 0, count)
    return dy.reshape(n, L)[:, :count].T, sig.reshape(-1, SIG_ROWS, L)[:, :, :count]


REFERENCES = {
    "expression": None,
    "vanishing": VanishingReference(a=50.0, b=100.0, v0=1.0, omega0=1.0),
    "setpoint": SetpointReference(),
}


@pytest.mark.parametrize("controller", ["kinematic", "dynamic", "adaptive"])
@pytest.mark.parametrize("reference", ["expression", "vanishing", "setpoint", "table"])
def test_lanes_vector_field_agrees_with_fleet_rhs(controller, reference, paper):
    """Every lane of the branch-free vector field equals fleet_rhs at its own state and time (to
    the last bit: one sincos for both), including e_θ inside sinc's series
    range, |e| = 0 and the dead zone of F (12)."""
    if reference == "table":
        scenario = dataclasses.replace(paper("recorded-reference"), controller=controller)
    else:
        scenario = random_tree_scenario(controller, robots=6, seed=11)
        if REFERENCES[reference] is not None:
            scenario = dataclasses.replace(scenario, reference=REFERENCES[reference])
    fleet, y0 = fleet_arrays(scenario), initial_state(scenario)
    layout = state_layout(scenario)
    rng = np.random.default_rng(2)
    states = y0 + rng.normal(scale=[1.0] * 3 + [0.5] * (y0.size - 3), size=(L, y0.size))
    times = rng.uniform(0.0, 40.0, L)
    leader = int(scenario.tree.order[0])  # follows the reference
    blocks = layout.blocks(states)
    blocks[0, leader, THETA] = states[0, 2] - 1e-3  # e_θ in the series range of sinc
    blocks[1, leader, [X, Y, THETA]] = states[1, :3] - np.array(scenario.robots[leader].offset + (0.0,))  # e = 0
    dy, sig = _lanes(fleet, times, states)
    expected_signals = np.empty((fleet.parents.size, SIGNAL_COLUMNS))
    for k in range(L):
        expected = np.empty(y0.size)
        fleet_rhs(times[k], states[k], fleet, expected, expected_signals)
        np.testing.assert_array_equal(dy[k], expected)  # the same operations in the same order
        rows = sig[:-1, :, k]
        scale = np.abs(expected_signals).max()
        for mine, theirs in (
            (SIG_V, ETA), (SIG_W, ETA + 1), (SIG_AV, ACCEL), (SIG_AW, ACCEL + 1),
            (SIG_E, E), (SIG_E + 1, E + 1), (SIG_E + 2, E + 2),
            (SIG_TAU, TAU), (SIG_TAU + 1, TAU + 1),
        ):  # fmt: skip
            np.testing.assert_allclose(rows[:, mine], expected_signals[:, theirs], rtol=1e-12, atol=1e-12 * scale)


@pytest.mark.parametrize("reference", ["expression", "vanishing", "setpoint", "table"])
def test_an_attempts_reference_table_gives_the_lanes_own_signals_and_rates(reference, paper):
    """The reference's signals of all of an attempt's evaluations, computed in one pass of the
    signal interpreter (reference_table, TABLE_STAGES x LANES columns), then taken by each
    evaluation (given_rhs), give lanes_rhs's rates and signals at the same times to the last
    bit, for every kind of reference (the table's: its spline lookups in the wide pass)."""
    if reference == "table":
        scenario = dataclasses.replace(paper("recorded-reference"), controller="adaptive")
    else:
        scenario = random_tree_scenario("adaptive", robots=5, seed=3)
        if REFERENCES[reference] is not None:
            scenario = dataclasses.replace(scenario, reference=REFERENCES[reference])
    fleet, y0 = fleet_arrays(scenario), initial_state(scenario)
    rng = np.random.default_rng(5)
    evaluations = TABLE_STAGES
    times = rng.uniform(0.0, 40.0, evaluations * L)
    states = y0 + rng.normal(scale=[1.0] * 3 + [0.5] * (y0.size - 3), size=(L, y0.size))
    depth = fleet.stack.shape[0]
    table = np.zeros(REFERENCE_ROWS * TABLE_WIDTH)
    reference_table(fleet, times, evaluations * L, np.zeros(2 * depth * TABLE_WIDTH), np.zeros(3 * depth), table)
    n = y0.size
    y = np.ascontiguousarray(states.T).ravel()
    for column in range(evaluations):
        expected_dy, expected_sig = _lanes(fleet, times[column * L : (column + 1) * L], states)
        dy, sig = np.zeros(n * L), np.zeros((fleet.parents.size + 1) * SIG_ROWS * L)
        scratch = np.zeros(SCRATCH_ROWS * L)
        given_rhs(fleet.controller, fleet, table, column, y, 0, dy, 0, sig, scratch, 0, L)
        np.testing.assert_array_equal(dy.reshape(n, L).T, expected_dy)
        np.testing.assert_array_equal(sig.reshape(-1, SIG_ROWS, L), expected_sig)


CASES = {
    "kinematic": lambda paper: _short(paper("paper-pe-dynamic"), "kinematic"),
    "dynamic": lambda paper: _short(paper("paper-pe-dynamic")),
    "adaptive": lambda paper: _short(paper("paper-pe-adaptive"), duration=3.0),
    "random-tree": lambda paper: _short(random_tree_scenario("adaptive", robots=6, seed=4), duration=3.0),
    # a recorded reference: spline lookups in the reference table's pass over all of an attempt's times
    "recorded-reference": lambda paper: _short(paper("recorded-reference"), "dynamic"),
    # output times 0.7 s apart: an attempt's few sampling lanes defer their dense output (pending tables)
    "sparse-samples": lambda paper: dataclasses.replace(_short(paper("paper-pe-dynamic")), output=Output(dt=0.7)),
}


# Every run takes the scalar engine's step counts, since the lanes' vector
# field is bit-equal to fleet_rhs (one sincos, signals.trig, for both) and their stage sums and error
# norms are OpenBLAS's dgemv and ddot to the last bit (where BIT_EQUAL_ORDER: this machine's OpenBLAS
# runs the SkylakeX or Haswell kernels whose orders the lanes emulate). With libm's sin and cos in
# fleet_rhs and a polynomial in the lanes, a rounding difference flipped accept decisions in the
# ill-conditioned adaptive runs (torques of 1e3-1e5 N m, up to 1e5 steps in 3 s): 14 and 16 runs of
# 20 agreed. Sums in another order do the same: where not BIT_EQUAL_ORDER, runs may differ by a few
# steps in a thousand, and their outcomes agree within the integration error.


@pytest.mark.parametrize("case", list(CASES))
def test_ensemble_takes_the_scalar_engines_steps_and_gives_its_outcomes(case, paper):
    """20 runs in LANES lanes (refill and compaction): the accepted and rejected steps of
    dop853.integrate run by run (where BIT_EQUAL_ORDER; elsewhere within a few in a thousand),
    and outcomes within 1e-6 relative of results' reduction of its samples."""
    scenario = CASES[case](paper)
    runs = 20
    y0s = _initial_states(scenario, runs)
    fleet, times = fleet_arrays(scenario), scenario.sample_times
    done = ensemble.simulate_runs(fleet, y0s, times, scenario.solver)
    scalar = _scalar_runs(scenario, y0s)
    theta_atol = theta_tilde_atol(fleet)
    same_steps = [
        (done.accepted[r], done.rejected[r]) == (status[5], status[6]) for r, (status, _) in enumerate(scalar)
    ]
    if BIT_EQUAL_ORDER:
        assert np.all(same_steps)
    for r, (status, states) in enumerate(scalar):
        assert done.status[r] == status[0] == dop853.FINISHED
        assert done.samples[r] == status[3] == times.size
        final_e, settle, peak, theta_tilde, distance = _reduce(times, states, fleet, 1e-3, True)
        np.testing.assert_allclose(done.final_e[r], final_e, rtol=1e-6)
        assert done.initial_distance[r] == pytest.approx(distance, rel=1e-6)
        if same_steps[r]:
            assert done.nfev[r] == status[4]
            np.testing.assert_allclose(done.peak_tau[r], peak, rtol=1e-6)
            np.testing.assert_allclose(done.settle_time[r], settle, rtol=1e-6)
            assert_close(done.final_theta_tilde[r], theta_tilde, 1e-6, theta_atol)
        else:  # the same run to within its integration error: a few steps in a thousand
            assert abs(done.accepted[r] - status[5]) <= 1 + 2e-3 * status[5]
            np.testing.assert_allclose(done.peak_tau[r], peak, rtol=1e-3)
            assert_close(done.final_theta_tilde[r], theta_tilde, 1e-3, theta_atol)


def _blas_reference(rows, count, weights):
    out = np.empty(rows.shape[1])
    _blas_combine(np.ascontiguousarray(rows), count, np.ascontiguousarray(weights), out)
    return out


@njit
def _blas_combine(rows, count, weights, out):
    combine_rows(rows, count, weights, out)


@njit
def _blas_dot(x):
    return dot_self(x)


def test_lane_sums_are_openblas_dgemv_and_ddot_to_the_last_bit():
    """The lanes' stage sums and error norms equal engine._blas's (SciPy's OpenBLAS, as np.dot
    calls it) bit for bit where BIT_EQUAL_ORDER (elsewhere to 1e-12 of the terms' magnitudes), for
    every state size of 4 ... 69 components, 1 ... 16 stages, DOP853's weights and random ones,
    values over 6 orders of magnitude."""
    rng = np.random.default_rng(0)
    weights = [(s, A[s]) for s in range(1, 16)] + [(12, B), (13, E5), (13, E3)]
    for n in range(4, 70):
        cases = weights + [(count, rng.normal(size=16)) for count in range(1, 17)]
        stages = rng.normal(size=(16, L, n)) * 10.0 ** rng.uniform(-3, 3, size=(16, L, 1))
        flat = np.ascontiguousarray(stages.transpose(0, 2, 1)).ravel()  # row s * n + j, then lanes
        for count, w in cases:
            w = np.ascontiguousarray(w, dtype=float)
            out = np.zeros(n * L)
            gemv_lanes(flat, n, count, w, out)
            expected = np.stack([_blas_reference(stages[:count, k, :], count, w) for k in range(L)], axis=1)
            magnitude = np.einsum("skj,s->jk", np.abs(stages[:count]), np.abs(w[:count]))
            assert_sums_agree(out.reshape(n, L), expected, magnitude)
        x = rng.normal(size=(n, L)) * 10.0 ** rng.uniform(-3, 3, size=(n, 1))
        out = np.zeros(L)
        ddot_lanes(np.ascontiguousarray(x).ravel(), n, out, np.zeros(48 * L))
        expected = np.array([_blas_dot(np.ascontiguousarray(x[:, k])) for k in range(L)])
        assert_sums_agree(out, expected, expected)
        assert_sums_agree([ddot(np.ascontiguousarray(x[:, k])) for k in range(L)], expected, expected)


def test_outcomes_are_results_reduction_of_the_same_samples_at_any_tolerance(paper):
    """On the ensemble's own samples, the streamed outcomes equal results._outcome's (to the
    rounding of the vector field): the settle tolerance is a parameter, not a constant."""
    scenario = _short(paper("paper-pe-adaptive"), duration=4.0)
    y0s = _initial_states(scenario, 10)
    fleet, times = fleet_arrays(scenario), scenario.sample_times
    for tolerance in (1.0, 0.3):
        done = ensemble.simulate_runs(fleet, y0s, times, scenario.solver, tolerance, keep_states=True)
        settled = 0
        for r in range(len(y0s)):
            final_e, settle, peak, theta_tilde, distance = _reduce(times, done.states[r], fleet, tolerance, True)
            np.testing.assert_allclose(done.final_e[r], final_e, rtol=1e-12)
            np.testing.assert_allclose(done.peak_tau[r], peak, rtol=1e-12)
            np.testing.assert_array_equal(done.settle_time[r], settle)
            np.testing.assert_allclose(done.final_theta_tilde[r], theta_tilde, rtol=1e-12)
            assert done.initial_distance[r] == pytest.approx(distance, rel=1e-12)
            settled += np.isfinite(settle).sum()
        assert 0 < settled < 10 * len(scenario.robots)  # the tolerance decides something


@pytest.mark.parametrize("case", ["kinematic", "adaptive"])
def test_a_runs_outcomes_do_not_depend_on_the_runs_beside_it(case, paper):
    """A run's outcomes are the same to the last bit in a full batch, among a few lanes, or alone
    (where it finishes in the scalar engine): a study's numbers do not depend on how its runs were
    batched (workers, chunks of a sweep). Where not BIT_EQUAL_ORDER, the scalar engine's sums
    round otherwise than the lanes': within the integration error (assert_runs_agree)."""
    scenario = CASES[case](paper)
    y0s = _initial_states(scenario, 20)
    fleet, times, solver = fleet_arrays(scenario), scenario.sample_times, scenario.solver
    together = ensemble.simulate_runs(fleet, y0s, times, solver)
    for subset in ([3], [0, 5, 9], list(range(8, 14))):
        part = ensemble.simulate_runs(fleet, y0s[subset], times, solver)
        fields = ("status", "accepted", "rejected", "final_e", "settle_time", "peak_tau", "final_theta_tilde")
        assert_runs_agree(part, runs_of(together, subset), fleet, fields)


def test_diverging_and_step_limited_runs_stop_where_the_scalar_engine_stops(paper):
    base = _short(paper("paper-pe-dynamic"), duration=5.0)
    for solver in ({"divergence_bound": 20.0}, {"max_steps": 40}):
        scenario = dataclasses.replace(base, solver=dataclasses.replace(base.solver, **solver))
        y0s = _initial_states(scenario, 12)
        done = ensemble.simulate_runs(fleet_arrays(scenario), y0s, scenario.sample_times, scenario.solver)
        scalar = _scalar_runs(scenario, y0s)
        statuses = [status[0] for status, _ in scalar]
        assert statuses.count(dop853.FINISHED) < len(statuses)  # some runs stop early
        for r, (status, _) in enumerate(scalar):
            assert (done.status[r], done.bad_component[r], done.samples[r]) == (status[0], status[2], status[3])
            # after tens of steps whose sizes agree to the precision of the error estimate
            assert done.t_stop[r] == pytest.approx(status[1], rel=1e-5)
            if status[0] != dop853.FINISHED:
                assert np.all(np.isnan(done.settle_time[r]))


@pytest.mark.parametrize("case", ["kinematic", "adaptive"])
def test_montecarlo_rows_of_both_engines_agree(case, paper):
    """Same steps, same vector field, same dense output and the same reduction: the rows of
    ``runs.csv`` are the same to the last bit with either engine (the kinematic loop's samples
    take the formation errors alone), where BIT_EQUAL_ORDER; elsewhere a run's steps may differ
    by a few in a thousand: its final |e| within 1e-6, peak |τ| and final |Θ̃| within 1e-3
    (|Θ̃| also within theta_tilde_atol)."""
    scenario = CASES[case](paper)
    scenario = dataclasses.replace(scenario, montecarlo=dataclasses.replace(scenario.montecarlo, runs=10))
    fast = montecarlo(scenario, workers=2, engine="ensemble")
    exact = montecarlo(scenario, workers=2, engine="compiled")
    assert fast.columns == exact.columns and len(fast.rows) == len(exact.rows) == 10
    theta_atol = np.broadcast_to(theta_tilde_atol(fleet_arrays(scenario)), len(scenario.robots))
    atol = {f"{robot.name}_final_theta_tilde": a for robot, a in zip(scenario.robots, theta_atol, strict=True)}
    for a, b in zip(fast.rows, exact.rows, strict=True):
        assert (a["run"], a["status"], a["message"]) == (b["run"], b["status"], b["message"])
        for column in fast.columns[2:-1]:
            if BIT_EQUAL_ORDER:
                np.testing.assert_equal(a[column], b[column], err_msg=column)  # to the last bit
            elif column.endswith(("_peak_tau", "_final_theta_tilde")):
                assert_close(a[column], b[column], 1e-3, atol.get(column, 0.0), err_msg=column)
            elif not column.endswith("_settle_time"):  # it may move by a sample where steps differ
                np.testing.assert_allclose(a[column], b[column], rtol=1e-6, err_msg=column)
    with pytest.raises(ValueError, match="unknown engine"):
        montecarlo(scenario, engine="fast")


@pytest.mark.skipif(not HAS_TIME_STAMPS, reason="no user-mode cycle counter on this processor")
def test_every_run_is_time_stamped_when_it_ends(paper):
    """``retired_at`` (for the benchmark's share of wall time in a study's last runs): every run's
    stamp lies within the call, both for runs that end in the lanes and for the last ones, which
    end in the scalar engine after them."""
    scenario = _short(paper("paper-pe-dynamic"), "kinematic", duration=3.0)
    fleet, y0s = fleet_arrays(scenario), _initial_states(scenario, 20)
    cpus = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(cpus)})  # one CPU's time-stamp counter (its thread inherits it)
    try:
        before = time_stamp()
        done = ensemble.simulate_runs(fleet, y0s, scenario.sample_times, scenario.solver)
        after = time_stamp()
    finally:
        os.sched_setaffinity(0, cpus)
    assert np.all((before < done.retired_at) & (done.retired_at < after))
    assert np.unique(done.retired_at).size == done.retired_at.size
    # runs 16..19 start in lanes freed by the first 16, so each ends after some run of those
    assert np.all(done.retired_at[16:] > done.retired_at[:16].min())


@pytest.mark.parametrize("controller", [KINEMATIC, DYNAMIC, ADAPTIVE])
def test_the_robot_lane_loop_compiles_to_vector_instructions(controller):
    """LLVM vectorises the lane loop only when its accesses are analysable (unsigned indices,
    flat tables, a scratch table): a build that loses that loses the engine's speed."""
    scenario = random_tree_scenario(("kinematic", "dynamic", "adaptive")[controller], robots=3)
    fleet, y0 = fleet_arrays(scenario), initial_state(scenario)
    robot = robot_lanes

    def one_robot(fleet, arrays, y, dy, sig, scr, lo, hi):
        if fleet.controller == KINEMATIC:
            robot(KINEMATIC, arrays, 1, lo, hi, y, 0, dy, 0, sig, scr)
        elif fleet.controller == DYNAMIC:
            robot(DYNAMIC, arrays, 1, lo, hi, y, 0, dy, 0, sig, scr)
        else:
            robot(ADAPTIVE, arrays, 1, lo, hi, y, 0, dy, 0, sig, scr)

    fresh = njit(nogil=True, error_model="numpy")(one_robot)  # the cached kernel cannot be inspected
    n = y0.size
    fresh(fleet, robot_arrays(fleet), np.repeat(y0, L), np.zeros(n * L), np.zeros(4 * SIG_ROWS * L),
          np.zeros(SCRATCH_ROWS * L), 0, L)  # fmt: skip
    (assembly,) = fresh.inspect_asm().values()
    packed = re.findall(r"\n\s+v\w+pd\s[^\n]*%[yz]mm", assembly)  # packed double arithmetic on 256/512-bit registers
    assert len(packed) > 50, "the lane loop was not vectorised"


def test_the_sample_loops_store_contiguously_without_scatters(paper):
    """The dense output's interpolation and the sample queue write whole vectors: with a signed
    row offset or signed slot indices, LLVM had compiled their stores to scatters (and the queue's
    loads to gathers), 1.6x slower for a full set of slots."""
    scenario = paper("paper-pe-dynamic", rtol=1e-6, atol=1e-8)
    fleet, y0 = fleet_arrays(scenario), initial_state(scenario)
    lanes, _ = workspaces(fleet, y0.size)
    interpolate = njit(nogil=True, error_model="numpy")(interpolate_slots.py_func)
    interpolate(lanes, y0.size, 3, 2, 11)
    queue = njit(nogil=True, error_model="numpy")(queue_step_samples.py_func)
    t_out = np.linspace(0.0, 1.0, 40)
    queue(lanes.x_sample, lanes.t_sample, lanes.slot_lane, lanes.slot_sample, t_out, 2, 11, 5, 3, 0.1, 0.5)
    np.testing.assert_array_equal(lanes.t_sample[2:13], t_out[5:16])
    np.testing.assert_array_equal(lanes.slot_sample[2:13], np.arange(5, 16))
    np.testing.assert_array_equal(lanes.x_sample[2:13], (t_out[5:16] - 0.1) / 0.5)
    assert np.all(lanes.slot_lane[2:13] == 3)
    for fresh in (interpolate, queue):  # fresh copies: the cached kernels cannot be inspected
        (assembly,) = fresh.inspect_asm().values()
        assert re.search(r"\n\s+vmovupd\s[^\n]*%[yz]mm", assembly), f"{fresh.__name__}: no vector stores"
        assert not re.search(r"vp?(scatter|gather)", assembly), f"{fresh.__name__}: scatters or gathers"


def test_borrowed_views_share_memory_and_count_no_references():
    """``borrowed`` gives views of the same memory with a null memory-info pointer (Numba's
    increments and decrements then test for null instead of touching a shared counter), for an
    array and for each array of a tuple, leaving its other members as they were."""
    from llvmlite import ir
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def meminfo_address(typingctx, array):
        def codegen(context, builder, signature, args):
            meminfo = context.make_array(signature.args[0])(context, builder, value=args[0]).meminfo
            return builder.ptrtoint(meminfo, ir.IntType(64))

        return types.int64(array), codegen

    @njit
    def probe(a, pair):
        view, views = borrowed(a), borrowed(pair)
        view[0] = 7.0
        views[1][2] = 8.0
        addresses = (meminfo_address(a), meminfo_address(view), meminfo_address(views[1]), meminfo_address(pair[1]))
        return addresses, views[0], views[1].shape[0]

    a, b = np.zeros(3), np.zeros(5)
    (owner, view, member, member_owner), scalar, size = probe(a, (2.5, b))
    assert owner != 0 and member_owner != 0
    assert view == 0 and member == 0
    assert a[0] == 7.0 and b[2] == 8.0  # the same memory
    assert scalar == 2.5 and size == 5
