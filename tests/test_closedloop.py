"""The compiled vector field agrees with the plain oracle of tests/plain_model.py."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import compiled, p_by_hand, pe_by_hand, plain_fleet, random_tree_scenario, vanishing_by_hand
from plain_model import plain_signals, plain_vector_field

from leaderfollower.core.closedloop import (
    E_DOT,
    ETA_STAR,
    ETA_STAR_DOT,
    ETA_TILDE,
    RHO_DOT,
    SIGNAL_COLUMNS,
    E,
    U,
)
from leaderfollower.engine.fleet import fleet_arrays, initial_state, state_layout
from leaderfollower.scenario.types import VanishingReference

CONTROLLERS = ("kinematic", "dynamic", "adaptive")
RHO_MODES = ("leader", "forwarded", "minimum")


def random_states(scenario, rng, count):
    """States spread around the initial state, so that errors, velocities and ρ all vary."""
    y0 = initial_state(scenario)
    layout = state_layout(scenario)
    for _ in range(count):
        y = y0 + rng.normal(scale=1.0, size=y0.size)
        blocks = layout.blocks(y)
        if layout.has("rho"):
            blocks[:, layout.fields.index("rho")] = rng.uniform(0.0, 1.5, blocks.shape[0])
        yield rng.uniform(0.0, 30.0), y


@pytest.mark.parametrize("rho_mode", RHO_MODES)
@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("reference", ["pe", "vanishing"])
def test_vector_field_agrees_with_plain_oracle_at_random_states(controller, reference, rho_mode):
    scenario = random_tree_scenario(controller)
    scenario = dataclasses.replace(scenario, excitation=dataclasses.replace(scenario.excitation, rho_mode=rho_mode))
    by_hand = pe_by_hand
    if reference == "vanishing":
        scenario = dataclasses.replace(scenario, reference=VanishingReference(a=50, b=100, v0=1, omega0=1))
        by_hand = vanishing_by_hand
    oracle = plain_fleet(scenario, by_hand, p_by_hand)
    rng = np.random.default_rng(11)
    for t, y in random_states(scenario, rng, 25):
        dy, signals = compiled(scenario, t, y)
        expected = plain_vector_field(t, y, oracle)
        # Both are float64 evaluations of the same formulas in a different order: 1e-9 leaves
        # room for rounding (and the sinc series switch) and catches any wrong term.
        np.testing.assert_allclose(dy, expected, rtol=1e-9, atol=1e-9)
        plain = plain_signals(t, y, oracle)
        for column, key, width in (
            (E, "e", 3),
            (E_DOT, "e_dot", 3),
            (ETA_STAR, "eta_star", 2),
            (ETA_STAR_DOT, "eta_star_dot", 2),
            (ETA_TILDE, "eta_tilde", 2),
            (U, "u", 2),
            (RHO_DOT, "rho_dot", None),
        ):
            mine = signals[:, column] if width is None else signals[:, column : column + width]
            np.testing.assert_allclose(mine, plain[key], rtol=1e-9, atol=1e-9, err_msg=key)


def test_the_rho_modes_drive_the_followers_weights_differently():
    """At random states, F of the leaders' actual velocities differs from F of the reference's:
    so the agreement above, for each mode, tells the modes apart."""
    base = random_tree_scenario("dynamic")
    followers = [i for i, robot in enumerate(base.robots) if robot.leader != "reference"]
    rates = {}
    for mode in RHO_MODES:
        scenario = dataclasses.replace(base, excitation=dataclasses.replace(base.excitation, rho_mode=mode))
        t, y = next(random_states(scenario, np.random.default_rng(5), 1))
        rates[mode] = compiled(scenario, t, y)[1][followers, RHO_DOT]
    assert not np.allclose(rates["leader"], rates["forwarded"])
    # ρ̇ = -F ρ with ρ >= 0: the smaller F is the larger (less negative) ρ̇
    np.testing.assert_array_equal(rates["minimum"], np.maximum(rates["leader"], rates["forwarded"]))


def test_oracle_agreement_is_sensitive_to_a_wrong_parameter():
    """The comparison above can fail: one robot's Coriolis coefficient changed by 1e-3 shows."""
    scenario = random_tree_scenario("adaptive")
    oracle = plain_fleet(scenario)
    params = oracle.params.copy()
    params[3, 2] += 1e-3
    wrong = dataclasses.replace(oracle, params=params)
    t, y = next(random_states(scenario, np.random.default_rng(5), 1))
    dy, _ = compiled(scenario, t, y)
    assert not np.allclose(dy, plain_vector_field(t, y, wrong), rtol=1e-9, atol=1e-9)


def test_adaptive_lyapunov_derivative_is_minus_kd_eta_tilde_squared():
    """V = η̃ᵀMη̃/2 + |Θ̃|²/(2γ) has V̇ = -k_d |η̃|² exactly (24)-(26), robot by robot."""
    scenario = random_tree_scenario("adaptive", robots=6, seed=8)
    layout = state_layout(scenario)
    rng = np.random.default_rng(2)
    for t, y in random_states(scenario, rng, 10):
        dy, signals = compiled(scenario, t, y)
        # η̇* at (t, y) is in the signal table; its value along the flow is what V̇ needs.
        blocks, rates = layout.blocks(y), layout.blocks(dy)
        for i, robot in enumerate(scenario.robots):
            m1, m2 = robot.params.m1, robot.params.m2
            M = np.array([[m1, m2], [m2, m1]])
            eta_tilde = signals[i, ETA_TILDE : ETA_TILDE + 2]
            eta_tilde_dot = rates[i, 3:5] - signals[i, ETA_STAR_DOT : ETA_STAR_DOT + 2]
            theta_tilde = blocks[i, 6:9] - robot.params.as_array()
            v_dot = eta_tilde @ M @ eta_tilde_dot + theta_tilde @ rates[i, 6:9] / robot.gains.gamma
            expected = -robot.gains.kd * eta_tilde @ eta_tilde
            assert v_dot == pytest.approx(expected, rel=1e-10, abs=1e-12)


def test_vector_field_compiles_without_reference_counting():
    """No atomic refcount operation in the walk of the fleet (fleet_walk, inlined in every engine's
    stage loop): it runs ~10^5 times per run, and a callee that may raise (an unpruned error path)
    once made them half of its cost."""
    import re

    from numba import njit

    from leaderfollower.core.closedloop import ReferenceSignals, fleet_walk
    from leaderfollower.core.layout import ADAPTIVE

    def walk_once(reference, y, fleet, dy, signals):
        fleet_walk(ADAPTIVE, reference, y, fleet, dy, signals)

    scenario = random_tree_scenario("adaptive", robots=5)
    fleet, y = fleet_arrays(scenario), initial_state(scenario)
    fresh = njit(nogil=True, error_model="numpy")(walk_once)
    fresh(ReferenceSignals(1.0, 0.0, 0.5, 0.0, 0.3, 0.1), y, fleet, np.empty(y.size), np.empty((5, SIGNAL_COLUMNS)))
    (ir,) = fresh.inspect_llvm().values()
    bodies = [f for f in ir.split("\ndefine ") if re.match(r"[^@]*@_ZN\d+test_closedloop.*?\d+walk_once", f)]
    assert len(bodies) == 1
    assert "@NRT_incref(" not in bodies[0] and "@NRT_decref(" not in bodies[0]
