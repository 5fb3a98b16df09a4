"""Independent checks of the mathematics along simulated trajectories (not just "it runs")."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import random_tree_scenario
from scipy.integrate import simpson

from leaderfollower import simulate
from leaderfollower.core.closedloop import (
    E_DOT,
    ETA,
    ETA_STAR,
    ETA_STAR_DOT,
    E,
    signals_along,
)
from leaderfollower.engine.fleet import fleet_arrays, initial_state
from leaderfollower.engine.simulation import integrate_compiled
from leaderfollower.scenario.types import ExpressionReference, Output, Solver


def finely_sampled(scenario, duration, dt, rtol=1e-11, atol=1e-13):
    """States and the per-robot signal table, sampled every dt from the dense output."""
    scenario = dataclasses.replace(
        scenario, duration=duration, output=Output(dt=dt), solver=Solver(rtol=rtol, atol=atol)
    )
    fleet = fleet_arrays(scenario)
    run = integrate_compiled(fleet, initial_state(scenario), scenario.sample_times, scenario.solver)
    assert run.status == 0
    return scenario, run.times, run.states, signals_along(run.times, run.states, fleet)


def derivative(values, dt):
    """Fourth-order central difference along axis 0 (drops two samples at each end)."""
    return (-values[4:] + 8 * values[3:-1] - 8 * values[1:-3] + values[:-4]) / (12 * dt)


def leader_speed(scenario, times, signals):
    """|η_l(t)| of each robot's leader (the reference's for robots it leads)."""
    ref = ExpressionReference  # the scenarios below use the PE reference
    assert isinstance(scenario.reference, ref)
    v_r = 1 + 0.5 * np.sin(0.2 * times)
    w_r = 0.5 * np.sin(0.3 * times)
    speeds = np.empty((times.size, len(scenario.robots)))
    for i, parent in enumerate(scenario.tree.parents):
        if parent < 0:
            speeds[:, i] = np.hypot(v_r, w_r)
        else:
            speeds[:, i] = np.hypot(signals[:, parent, ETA], signals[:, parent, ETA + 1])
    return speeds


def smooth_stencils(scenario, times, signals, margin=0.02):
    """(T-4, N) mask: the 5-point stencil stays away from every switching of F for the robot
    (its leader's speed is never within ``margin`` of the threshold, nor its leader's leader's...)."""
    far = np.abs(leader_speed(scenario, times, signals) - scenario.excitation.F_threshold) > margin
    far[times < 0.1] = False
    for i in scenario.tree.order:  # a leader's switching reaches its followers through η̇_l
        parent = scenario.tree.parents[i]
        if parent >= 0:
            far[:, i] &= far[:, parent]
    return far[:-4] & far[1:-3] & far[2:-2] & far[3:-1] & far[4:]


def assert_rate_matches_finite_difference(controller, column, rate_column, width):
    """Along a random tree's trajectory, the signal at ``rate_column`` is the time derivative of the
    one at ``column``: compared with a 4th-order central difference of 0.5 ms samples."""
    scenario = random_tree_scenario(controller, robots=5, seed=1)
    dt = 5e-4
    scenario, times, _, signals = finely_sampled(scenario, 4.0, dt)
    numeric = derivative(signals[:, :, column : column + width], dt)
    analytic = signals[2:-2, :, rate_column : rate_column + width]
    # Both rates jump where F switches (ρ̇ enters ω̇*, hence η̇): difference only smooth stretches.
    usable = smooth_stencils(scenario, times, signals)
    assert usable.mean() > 0.5
    # Dense output (rtol 1e-11) differenced over 0.5 ms: ~1e-7 noise once the first 0.1 s are
    # over (the adaptive loop starts with millisecond oscillations no stencil resolves); a wrong
    # term would show at the level of the rate itself.
    scale = max(1.0, np.abs(analytic).max())
    assert np.abs(numeric - analytic)[usable].max() < 1e-5 * scale


@pytest.mark.parametrize("controller", ["kinematic", "dynamic", "adaptive"])
def test_error_dynamics_6_are_the_time_derivative_of_errors_5(controller):
    assert_rate_matches_finite_difference(controller, E, E_DOT, 3)


@pytest.mark.parametrize("controller", ["kinematic", "dynamic", "adaptive"])
def test_analytic_virtual_control_rate_matches_numerical_derivative(controller):
    assert_rate_matches_finite_difference(controller, ETA_STAR, ETA_STAR_DOT, 2)


def test_adaptive_lyapunov_function_decreases_by_the_integral_of_kd_eta_tilde_squared():
    """V(T) - V(0) = -∫ k_d |η̃|² dt along the adaptive closed loop (eqs 24-26)."""
    scenario = random_tree_scenario("adaptive", robots=4, seed=6)
    dt = 5e-4
    scenario, times, states, signals = finely_sampled(scenario, 3.0, dt)
    result = simulate(scenario)
    np.testing.assert_allclose(result.t, times)
    for i, robot in enumerate(scenario.robots):
        m1, m2 = robot.params.m1, robot.params.m2
        M = np.array([[m1, m2], [m2, m1]])
        eta_tilde = result.eta_tilde[:, i]
        theta_tilde = result.theta_hat[:, i] - robot.params.as_array()
        V = 0.5 * np.einsum("ti,ij,tj->t", eta_tilde, M, eta_tilde) + (theta_tilde**2).sum(1) / (2 * robot.gains.gamma)
        dissipated = simpson(robot.gains.kd * (eta_tilde**2).sum(1), x=times)
        assert V[0] > 1e-2  # the check is not vacuous: the robot starts off its virtual control
        assert V[-1] - V[0] == pytest.approx(-dissipated, rel=1e-6, abs=1e-9 * V[0])


@pytest.mark.parametrize("controller", ["dynamic", "adaptive"])
def test_formation_is_invariant_under_a_rigid_motion_of_the_plane(controller, paper):
    """Rotate and translate reference, offsets and initial poses together: e, η̃, τ, Θ̂ are unchanged."""
    base = paper(f"paper-pe-{controller}", rtol=1e-11, atol=1e-13)
    base = dataclasses.replace(base, duration=30.0)
    angle, shift = 2.1, np.array([13.0, -7.5])
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])

    def move(x, y):
        return tuple(rotation @ np.array([x, y]) + shift)

    x_r, y_r, theta_r = base.reference.start
    reference = dataclasses.replace(base.reference, start=(*move(x_r, y_r), theta_r + angle))
    robots = tuple(
        dataclasses.replace(
            robot,
            offset=tuple(rotation @ np.array(robot.offset)),
            initial=dataclasses.replace(
                robot.initial,
                theta=robot.initial.theta + angle,
                **dict(zip("xy", move(robot.initial.x, robot.initial.y), strict=True)),
            ),
        )
        for robot in base.robots
    )
    moved = dataclasses.replace(base, reference=reference, robots=robots)
    a, b = simulate(base), simulate(moved)
    assert a.ok and b.ok
    # Different absolute positions give different step sizes, so agreement is to the accuracy of
    # the integration (rtol 1e-11 here), not to the last bit.
    np.testing.assert_allclose(a.e, b.e, atol=1e-6)
    np.testing.assert_allclose(a.eta_tilde, b.eta_tilde, atol=1e-6)
    np.testing.assert_allclose(a.tau, b.tau, atol=1e-5)
    if controller == "adaptive":
        np.testing.assert_allclose(a.theta_hat, b.theta_hat, atol=1e-6)
    np.testing.assert_allclose(b.theta - a.theta, angle, atol=1e-6)
    assert not np.allclose(a.x, b.x)  # the motion did move the robots
