"""The paper's claims, and the behaviour model-notes.md says a faithful implementation shows."""

from __future__ import annotations

import numpy as np
import pytest

from leaderfollower import simulate


@pytest.fixture(scope="module")
def runs(paper):
    cache = {}

    def run(name):
        if name not in cache:
            cache[name] = simulate(paper(name))
        return cache[name]

    return run


def at(result, time):
    return int(np.searchsorted(result.t, time))


def test_pe_reference_with_known_parameters_formation_errors_vanish(runs):
    """Proposition 4: with a persistently exciting reference, every |e_i| < 1e-6 by t = 100 s."""
    result = runs("paper-pe-dynamic")
    assert result.ok and result.t[-1] == pytest.approx(100.0)
    assert np.all(result.error_norm[-1] < 1e-6)
    assert np.all(result.velocity_error_norm[-1] < 1e-6)
    assert np.all(result.error_norm[0] > 0.5)  # they did start far from the formation


def test_pe_reference_with_adaptive_law_errors_and_parameter_errors_converge(runs):
    """Proposition 5: |e_i| < 1e-3 and |Θ̃_i| below a fifth of its start, far below for followers."""
    result = runs("paper-pe-adaptive")
    assert result.ok
    assert np.all(result.error_norm[-1] < 1e-3)
    theta_tilde = result.parameter_error_norm
    ratio = theta_tilde[-1] / theta_tilde[0]
    assert np.all(ratio < 0.2)
    # Followers see their leaders' transients as extra excitation (model-notes.md).
    assert np.all(ratio[1:] < 0.1 * ratio[0])


def test_branching_tree_converges_like_the_chain(runs):
    result = runs("branching-tree")
    assert result.ok and len(result.names) >= 6
    assert len(set(result.leaders.tolist())) > 2  # a tree, not a chain
    assert np.all(result.error_norm[-1] < 1e-3)


def test_kinematic_loop_with_recorded_reference_converges(runs):
    """Proposition 3 with η̃ ≡ 0, following a tabulated reference."""
    result = runs("recorded-reference")
    assert result.ok
    assert np.all(result.error_norm[-1] < 1e-9)
    assert np.all(result.velocity_error_norm == 0.0)


@pytest.mark.parametrize("name", ["paper-vanishing-dynamic", "paper-vanishing-adaptive"])
def test_vanishing_reference_shows_the_documented_behaviour(runs, name):
    """model-notes.md: slow convergence; followers' ρ collapses early; followers may stall."""
    result = runs(name)
    assert result.ok
    e = result.error_norm
    # Everyone gets close to the formation, the leader of the chain keeps improving...
    assert np.all(e[-1] < 0.05) and np.all(e[-1] < e[at(result, 1.0)])
    assert e[-1, 0] < 0.7 * e[at(result, 50.0), 0]
    # ... but slowly: nothing like the exponential convergence of the PE test.
    assert np.all(e[-1] > 1e-3)
    # R1's ρ is driven by the reference, whose ∫F is finite (14): it stays away from zero.
    assert result.rho[-1, 0] > 0.5
    # The followers' ρ is driven by their leaders' catch-up transients: gone within 10 s.
    assert np.all(result.rho[at(result, 10.0), 1:] < 1e-6)
    # With ρ ≈ 0 a follower behind a vanishing reference stalls at a visible error.
    stalled = e[at(result, 50.0), 1:] / e[-1, 1:]
    assert np.any(stalled < 1.05)


def test_setpoint_errors_decrease_slowly(runs):
    result = runs("setpoint")
    assert result.ok
    assert np.all(np.abs(result.reference[:, 3:]) == 0.0)
    e = result.error_norm
    window = lambda a, b: e[at(result, a) : at(result, b)].max(axis=0)  # noqa: E731
    assert np.all(window(80, 100) <= window(20, 40))  # bounded and not growing
    assert np.all(e[-1] < 0.2)
    assert np.all(e[-1] > 1e-3)  # polynomial-like, not exponential
