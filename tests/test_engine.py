"""The compiled DOP853 port takes the steps SciPy's DOP853 takes, and gives its answers."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import random_tree_scenario
from scipy.integrate import solve_ivp

from leaderfollower import simulate
from leaderfollower.core.closedloop import REFERENCE_PROGRAMS, reference_columns, vector_field
from leaderfollower.engine.fleet import fleet_arrays, initial_state
from leaderfollower.engine.simulation import integrate_compiled
from leaderfollower.scenario.types import SetpointReference, VanishingReference
from leaderfollower.signals.expressions import eval_signal


def scipy_reference(scenario):
    """solve_ivp(method="DOP853") on the same vector field, at the scenario's tolerances."""
    fleet = fleet_arrays(scenario)
    y0 = initial_state(scenario)
    times = scenario.sample_times
    sol = solve_ivp(
        vector_field(fleet, y0.size),
        (0.0, scenario.duration),
        y0,
        method="DOP853",
        t_eval=times,
        rtol=scenario.solver.rtol,
        atol=scenario.solver.atol,
        dense_output=True,
    )
    assert sol.success, sol.message
    return sol


def compiled_run(scenario):
    return integrate_compiled(fleet_arrays(scenario), initial_state(scenario), scenario.sample_times, scenario.solver)


CASES = [
    "paper-pe-dynamic",
    "paper-pe-adaptive",
    "paper-vanishing-dynamic",
    "paper-vanishing-adaptive",
    "recorded-reference",  # spline lookups in the pass over an attempt's times (reference_columns)
    "tree",
]


@pytest.mark.parametrize("reference", ["expression", "vanishing", "setpoint", "table"])
def test_an_attempts_reference_columns_are_the_scalar_interpreters_to_the_last_bit(reference, paper):
    """The engines evaluate the reference's signals at all of an attempt's evaluation times in one
    pass (reference_columns): each column is what the one-time interpreter (eval_signal) gives at
    that time, to the last bit, for every kind of reference, at times in any order."""
    if reference == "table":
        scenario = dataclasses.replace(paper("recorded-reference"), controller="adaptive")
    else:
        scenario = random_tree_scenario("adaptive", robots=5, seed=3)
        kinds = {"vanishing": VanishingReference(a=50.0, b=100.0, v0=1.0, omega0=1.0), "setpoint": SetpointReference()}
        if reference in kinds:
            scenario = dataclasses.replace(scenario, reference=kinds[reference])
    fleet = fleet_arrays(scenario)
    rng = np.random.default_rng(7)
    width = 16
    times = rng.uniform(0.0, 40.0, width)
    depth = fleet.stack.shape[0]
    table = np.full(6 * width, np.nan)
    reference_columns(fleet, times, width, width, np.zeros(2 * depth * width), np.zeros(3 * depth), table)
    rows = table.reshape(6, width)
    stack = np.zeros_like(fleet.stack)
    for column in rng.permutation(width):
        for p, program in enumerate(REFERENCE_PROGRAMS):
            value, rate = eval_signal(
                fleet.ops, fleet.consts, fleet.start, program, times[column], fleet.breaks, fleet.coeffs, stack
            )
            assert (rows[2 * p, column], rows[2 * p + 1, column]) == (value, rate)


@pytest.mark.parametrize("case", CASES)
def test_compiled_engine_matches_scipy_dop853(case, paper):
    scenario = random_tree_scenario("adaptive", robots=8, seed=4) if case == "tree" else paper(case)
    sol = scipy_reference(scenario)
    run = compiled_run(scenario)
    assert run.status == 0
    assert run.accepted == len(sol.sol.ts) - 1  # same accepted steps
    # Same steps and the same arithmetic up to summation order: the final states agree far below
    # the integration tolerance (the issue asks for 1e-10).
    np.testing.assert_allclose(run.states[-1], sol.y[:, -1], rtol=0, atol=1e-10)
    # Along the way, rounding differences are transiently amplified where F switches (12) is
    # discontinuous; every sample still agrees to well below the tolerance.
    np.testing.assert_allclose(run.states, sol.y.T, rtol=0, atol=1e-8)


def test_scipy_engine_of_simulate_matches_compiled(paper):
    scenario = paper("paper-pe-adaptive")
    compiled, scipy = simulate(scenario, engine="compiled"), simulate(scenario, engine="scipy")
    assert compiled.solver["accepted"] == scipy.solver["accepted"]
    assert compiled.solver["rejected"] == scipy.solver["rejected"]
    assert compiled.solver["nfev"] == scipy.solver["nfev"]
    np.testing.assert_allclose(compiled.e, scipy.e, rtol=0, atol=1e-10)
    np.testing.assert_allclose(compiled.theta_hat, scipy.theta_hat, rtol=0, atol=1e-10)


def test_tighter_tolerance_converges_to_the_same_trajectory(paper):
    """Accuracy: rtol 1e-8 agrees with rtol 1e-11 to 1e-4 during the violent first second
    (accelerations of hundreds of rad/s² down the chain) and to 2e-6 after it."""
    scenario = paper("paper-pe-adaptive")
    loose = compiled_run(scenario)
    tight = compiled_run(
        dataclasses.replace(scenario, solver=dataclasses.replace(scenario.solver, rtol=1e-11, atol=1e-13))
    )
    assert tight.accepted > loose.accepted
    np.testing.assert_allclose(loose.states, tight.states, rtol=0, atol=1e-4)
    later = loose.times >= 1.0
    np.testing.assert_allclose(loose.states[later], tight.states[later], rtol=0, atol=2e-6)


def test_a_thousand_robot_tree_runs_without_special_handling():
    """N = 1000 in a binary tree behind the reference (dynamic controller: 6003 state components)."""
    from leaderfollower.scenario.types import ExpressionReference, InitialState, Output, Robot, Scenario

    rng = np.random.default_rng(0)
    robots = tuple(
        Robot(
            name=f"r{i}",
            leader="reference" if i == 0 else f"r{(i - 1) // 2}",
            initial=InitialState(*rng.uniform(-0.5, 0.5, 2), rng.uniform(-0.2, 0.2)),
            offset=(-0.3, 0.0),
        )
        for i in range(1000)
    )
    scenario = Scenario(
        name="tree-1000",
        duration=0.5,
        controller="dynamic",
        output=Output(dt=0.1),
        reference=ExpressionReference(v="1 + 0.5*sin(0.2*t)", omega="0.5*sin(0.3*t)"),
        robots=robots,
    )
    result = simulate(scenario)
    assert result.ok and result.e.shape == (6, 1000, 3)
    assert np.all(np.isfinite(result.e))
    # The vector field walks the tree leaders-first: a robot's error uses its leader's pose.
    leader = 1
    follower = 3  # r3 follows r1
    theta = result.theta[-1, follower]
    p_x = result.x[-1, leader] - result.x[-1, follower] + 0.3
    p_y = result.y[-1, leader] - result.y[-1, follower]
    assert result.e[-1, follower, 1] == pytest.approx(np.cos(theta) * p_x + np.sin(theta) * p_y, abs=1e-12)


@pytest.mark.parametrize("size", [1, 5, 39, 300])
def test_blas_intrinsics_give_np_dot_to_the_last_bit(size):
    """The integrator's direct BLAS calls are np.dot's calls: bit-equal to Numba's np.dot (same
    library), and to NumPy's within rounding."""
    from numba import njit

    from leaderfollower.engine._blas import combine_rows, dot_self

    @njit
    def direct(rows, weights, out):
        for count in range(1, rows.shape[0] + 1):
            combine_rows(rows, count, weights, out[count - 1])
        return dot_self(out[-1])

    @njit
    def via_np_dot(rows, weights, out):
        for count in range(1, rows.shape[0] + 1):
            np.dot(rows[:count].T, weights[:count], out[count - 1])
        return np.dot(out[-1], out[-1])

    rng = np.random.default_rng(size)
    rows, weights = rng.normal(size=(16, size)), rng.normal(size=16)
    ours, numba_dot = np.empty((16, size)), np.empty((16, size))
    square = direct(rows, weights, ours)
    assert square == via_np_dot(rows, weights, numba_dot)
    np.testing.assert_array_equal(ours, numba_dot)
    numpy_dot = np.array([np.dot(rows[:count].T, weights[:count]) for count in range(1, 17)])
    np.testing.assert_allclose(ours, numpy_dot, rtol=1e-13, atol=1e-13)
    assert square == pytest.approx(np.dot(numpy_dot[-1], numpy_dot[-1]), rel=1e-14)


def test_blas_intrinsics_refuse_arrays_whose_layout_blas_would_misread():
    from numba import njit
    from numba.core.errors import TypingError

    from leaderfollower.engine._blas import combine_rows

    @njit
    def strided(rows, weights, out):
        combine_rows(rows[:, ::2], 2, weights, out)

    with pytest.raises(TypingError):
        strided(np.ones((4, 6)), np.ones(4), np.empty(3))
