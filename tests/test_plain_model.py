"""Sanity checks of the plain reference implementation in plain_model.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
from plain_model import (
    BLOCK_SIZE,
    PlainFleet,
    plain_signals,
    plain_vector_field,
    sinc,
    sinc_prime,
    topological_order,
)
from scipy.integrate import solve_ivp

CONTROLLERS = ["kinematic", "dynamic", "adaptive"]
PAPER_PARAMS = (0.6227, -0.2577, 0.2025)  # m1, m2, c
PAPER_GAINS = (1.0, 1.0, 1.0, 15.0, 10.0)  # kx, ky, ktheta, kd, gamma


def pe_reference(t: float) -> tuple[float, float, float, float]:
    """v_r = 1 + 0.5 sin(0.2 t), w_r = 0.5 sin(0.3 t) and their derivatives; |eta_r| >= 0.5."""
    return (
        1.0 + 0.5 * np.sin(0.2 * t),
        0.5 * np.sin(0.3 * t),
        0.1 * np.cos(0.2 * t),
        0.15 * np.cos(0.3 * t),
    )


def paper_excitation(t: float) -> tuple[float, float]:
    """p(t) = 20 sin(0.5 t)."""
    return 20.0 * np.sin(0.5 * t), 10.0 * np.cos(0.5 * t)


def make_fleet(controller, parents, offsets=None, params=None, gains=None, F_threshold=0.1):
    n = len(parents)
    if offsets is None:
        offsets = np.zeros((n, 2))
    if params is None:
        params = np.tile(PAPER_PARAMS, (n, 1))
    if gains is None:
        gains = np.tile(PAPER_GAINS, (n, 1))
    return PlainFleet(
        controller=controller,
        parents=list(parents),
        offsets=np.asarray(offsets, dtype=float),
        params=np.asarray(params, dtype=float),
        gains=np.asarray(gains, dtype=float),
        F_threshold=F_threshold,
        reference=pe_reference,
        excitation=paper_excitation,
    )


def robot_block(controller, x, y, theta, v, omega, rho, theta_hat=(0.0, 0.0, 0.0)):
    if controller == "kinematic":
        return [x, y, theta, rho]
    if controller == "dynamic":
        return [x, y, theta, v, omega, rho]
    return [x, y, theta, v, omega, rho, *theta_hat]


def random_state(rng, fleet, theta_hat=None):
    """A random state; theta_hat=None draws random estimates, else uses the given (N, 3)."""
    n = len(fleet.parents)
    blocks = [list(rng.normal(size=2)) + [rng.uniform(-np.pi, np.pi)]]
    for i in range(n):
        x, y = rng.normal(scale=1.5, size=2)
        theta = rng.uniform(-4.0, 4.0)
        v, omega = rng.normal(size=2)
        rho = rng.uniform(0.0, 1.0)
        est = rng.normal(size=3) if theta_hat is None else theta_hat[i]
        blocks.append(robot_block(fleet.controller, x, y, theta, v, omega, rho, est))
    return np.concatenate(blocks)


def block_slice(fleet, i):
    size = BLOCK_SIZE[fleet.controller]
    return slice(3 + size * i, 3 + size * (i + 1))


# ---------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------


def test_sinc_series_matches_closed_form_across_threshold():
    def reference_dphi(s):
        # 16-term Taylor series of phi'(s): exact to double precision for |s| < 0.1
        return sum((-1) ** k * 2 * k * s ** (2 * k - 1) / math.factorial(2 * k + 1) for k in range(1, 17))

    assert sinc(0.0) == 1.0
    assert sinc_prime(0.0) == 0.0
    for s in [1e-8, 1e-4, 5e-3, 9.999e-3, -9.999e-3, 1.0001e-2, 0.05, 0.3, -2.0]:
        assert sinc(s) == pytest.approx(np.sin(s) / s, rel=2e-16, abs=0)
        if abs(s) < 0.1:
            # inside the series zone: full precision; just outside it the closed form
            # (s cos s - sin s)/s^2 loses ~5 digits to cancellation
            rel = 1e-14 if abs(s) < 1e-2 else 1e-10
            assert sinc_prime(s) == pytest.approx(reference_dphi(s), rel=rel, abs=0)
        else:
            ref = (s * np.cos(s) - np.sin(s)) / s**2
            assert sinc_prime(s) == pytest.approx(ref, rel=1e-13, abs=0)
    # continuity at the series threshold
    for side in (1.0, -1.0):
        a, b = side * (1e-2 - 1e-15), side * (1e-2 + 1e-15)
        assert sinc(a) == pytest.approx(sinc(b), rel=1e-14, abs=0)
        assert sinc_prime(a) == pytest.approx(sinc_prime(b), rel=1e-10, abs=0)


def test_topological_order_and_cycles():
    order = topological_order([2, -1, 1, 0])
    assert sorted(order) == [0, 1, 2, 3]
    position = {robot: k for k, robot in enumerate(order)}
    for robot, parent in enumerate([2, -1, 1, 0]):
        if parent != -1:
            assert position[parent] < position[robot]
    with pytest.raises(ValueError):
        topological_order([1, 2, 0])
    with pytest.raises(ValueError):
        topological_order([-1, 1])  # self-loop
    with pytest.raises(ValueError):
        topological_order([-1, 5])  # no such robot
    fleet = make_fleet("dynamic", [-1, 2, 1])
    with pytest.raises(ValueError):
        plain_vector_field(0.0, np.zeros(3 + 6 * 3), fleet)


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_robot_in_formation_stays_in_formation(controller):
    """e = 0 and eta = eta_r give eta* = eta_r, e' = 0 and eta*' = eta_r'."""
    fleet = make_fleet(controller, [-1], offsets=[[0.3, -0.7]], params=[PAPER_PARAMS])
    t = 1.7
    v_r, omega_r, v_r_dot, omega_r_dot = pe_reference(t)
    ref = [0.4, -1.1, 0.9]
    robot = robot_block(controller, 0.4 - 0.3, -1.1 + 0.7, 0.9, v_r, omega_r, 0.6, PAPER_PARAMS)
    y = np.array(ref + robot)
    sig = plain_signals(t, y, fleet)
    np.testing.assert_allclose(sig["e"][0], 0.0, atol=1e-15)
    np.testing.assert_allclose(sig["e_dot"][0], 0.0, atol=1e-15)
    np.testing.assert_allclose(sig["eta_star"][0], [v_r, omega_r], rtol=1e-15)
    np.testing.assert_allclose(sig["eta_star_dot"][0], [v_r_dot, omega_r_dot], rtol=1e-14)
    np.testing.assert_allclose(sig["eta_tilde"][0], 0.0, atol=1e-15)
    dy = plain_vector_field(t, y, fleet)
    # the robot moves exactly like the reference
    np.testing.assert_allclose(dy[3:6], dy[0:3], rtol=1e-15)
    assert sig["rho_dot"][0] == pytest.approx(-np.hypot(v_r, omega_r) * 0.6, rel=1e-15, abs=0)
    if controller != "kinematic":
        np.testing.assert_allclose(dy[6:8], [v_r_dot, omega_r_dot], rtol=1e-13)


def test_F_threshold():
    """rho' = 0 when the leader's |eta| is at or below the threshold, -|eta| rho above."""
    fleet = make_fleet("dynamic", [-1, 0], F_threshold=0.1)
    # robot 0 (the leader of robot 1) moves with eta = [0.1, 0]: exactly at the threshold
    y = np.array([0, 0, 0] + [0, 0, 0, 0.1, 0.0, 1.0] + [0, 1, 0, 2.0, 1.0, 0.5])
    sig = plain_signals(0.0, y, fleet)
    assert sig["rho_dot"][1] == 0.0
    # robot 0 is led by the reference, |eta_r(0)| = 1 > 0.1
    assert sig["rho_dot"][0] == pytest.approx(-1.0, rel=1e-15, abs=0)
    y[3 + 3 : 3 + 5] = [0.3, 0.4]  # |eta_0| = 0.5
    sig = plain_signals(0.0, y, fleet)
    assert sig["rho_dot"][1] == pytest.approx(-0.5 * 0.5, rel=1e-15, abs=0)


# ---------------------------------------------------------------------------
# e' from (6) and eta*' against finite differences along trajectories
# ---------------------------------------------------------------------------


def _integrate(fleet, t0, y0, t1):
    sol = solve_ivp(plain_vector_field, (t0, t1), y0, args=(fleet,), method="DOP853", rtol=1e-10, atol=1e-12)
    assert sol.success
    return sol.y[:, -1]


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("topology", ["single", "chain2"])
def test_derivatives_against_finite_differences(controller, topology):
    if topology == "single":
        parents, offsets = [-1], [[0.5, -0.5]]
    else:
        parents, offsets = [-1, 0], [[0.5, -0.5], [-1.0, 0.0]]
    fleet = make_fleet(controller, parents, offsets=offsets)
    blocks = [[0.0, 0.0, 0.0]]
    blocks.append(robot_block(controller, -1.0, -1.0, 0.3, 0.5, 0.2, 1.0, (0.3, -0.1, 0.1)))
    if topology == "chain2":
        blocks.append(robot_block(controller, -1.0, 0.5, -0.4, 0.8, 0.0, 1.0, (0.5, 0.0, 0.3)))
    y0 = np.concatenate(blocks)

    dense = solve_ivp(
        plain_vector_field,
        (0.0, 3.0),
        y0,
        args=(fleet,),
        method="DOP853",
        rtol=1e-10,
        atol=1e-12,
        dense_output=True,
    )
    assert dense.success

    h = 1e-3
    for t in [0.5, 1.2, 2.0, 2.9]:
        y = dense.sol(t)
        sig = plain_signals(t, y, fleet)
        # F must not switch inside [t - h, t + h]: the leaders' speeds stay away from 0.1
        eta_leaders = [np.hypot(*pe_reference(t)[:2])] + [np.hypot(*sig["eta"][p]) for p in parents if p != -1]
        assert min(abs(s - fleet.F_threshold) for s in eta_leaders) > 0.02
        assert np.all(np.hypot(sig["e"][:, 1], sig["e"][:, 2]) > 1e-3)  # n stays away from 0

        sig_plus = plain_signals(t + h, _integrate(fleet, t, y, t + h), fleet)
        sig_minus = plain_signals(t - h, _integrate(fleet, t, y, t - h), fleet)
        for name, dname in [("e", "e_dot"), ("eta_star", "eta_star_dot")]:
            fd = (sig_plus[name] - sig_minus[name]) / (2 * h)
            scale = max(1.0, np.max(np.abs(sig[dname])))
            np.testing.assert_allclose(sig[dname], fd, rtol=0, atol=2e-5 * scale, err_msg=f"{name} at t={t}")
        # the weight: rho' against a finite difference of rho
        rho_index = 3 if controller == "kinematic" else 5
        for i in range(len(parents)):
            rho_index_i = block_slice(fleet, i).start + rho_index
            y_plus = _integrate(fleet, t, y, t + h)
            y_minus = _integrate(fleet, t, y, t - h)
            fd_rho = (y_plus[rho_index_i] - y_minus[rho_index_i]) / (2 * h)
            assert sig["rho_dot"][i] == pytest.approx(fd_rho, rel=1e-5, abs=1e-8)


# ---------------------------------------------------------------------------
# Lyapunov identities
# ---------------------------------------------------------------------------

TREE_PARENTS = [2, -1, 1, 1, 0]  # not listed in topological order


def _random_tree_fleet(rng, controller):
    n = len(TREE_PARENTS)
    params = np.column_stack([rng.uniform(0.5, 1.5, n), rng.uniform(-0.3, 0.3, n), rng.uniform(0.05, 0.5, n)])
    gains = rng.uniform(0.5, 3.0, size=(n, 5))
    gains[:, 3] = rng.uniform(5.0, 20.0, n)
    return make_fleet(
        controller,
        TREE_PARENTS,
        offsets=rng.normal(size=(n, 2)),
        params=params,
        gains=gains,
        F_threshold=0.5,
    )


def test_adaptive_lyapunov_derivative():
    """V = eta~' M eta~ / 2 + |Theta~|^2 / (2 gamma) has V' = -kd |eta~|^2 exactly."""
    rng = np.random.default_rng(20240611)
    for _ in range(20):
        fleet = _random_tree_fleet(rng, "adaptive")
        t = rng.uniform(0.0, 50.0)
        y = random_state(rng, fleet)
        dy = plain_vector_field(t, y, fleet)
        sig = plain_signals(t, y, fleet)
        for i in range(len(fleet.parents)):
            block, dblock = y[block_slice(fleet, i)], dy[block_slice(fleet, i)]
            m1, m2, _ = fleet.params[i]
            kd, gamma = fleet.gains[i, 3], fleet.gains[i, 4]
            M = np.array([[m1, m2], [m2, m1]])
            eta_tilde = block[3:5] - sig["eta_star"][i]
            np.testing.assert_allclose(eta_tilde, sig["eta_tilde"][i], rtol=1e-15)
            eta_tilde_dot = dblock[3:5] - sig["eta_star_dot"][i]
            theta_tilde = block[6:9] - fleet.params[i]
            V_dot = eta_tilde @ M @ eta_tilde_dot + theta_tilde @ dblock[6:9] / gamma
            expected = -kd * (eta_tilde @ eta_tilde)
            scale = abs(expected) + abs(eta_tilde @ M @ eta_tilde_dot)
            assert abs(V_dot - expected) <= 1e-10 * scale


def test_dynamic_lyapunov_derivative():
    """Known parameters (22): V = eta~' M eta~ / 2 has V' = -kd |eta~|^2."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        fleet = _random_tree_fleet(rng, "dynamic")
        t = rng.uniform(0.0, 50.0)
        y = random_state(rng, fleet)
        dy = plain_vector_field(t, y, fleet)
        sig = plain_signals(t, y, fleet)
        for i in range(len(fleet.parents)):
            block, dblock = y[block_slice(fleet, i)], dy[block_slice(fleet, i)]
            m1, m2, _ = fleet.params[i]
            M = np.array([[m1, m2], [m2, m1]])
            eta_tilde = block[3:5] - sig["eta_star"][i]
            V_dot = eta_tilde @ M @ (dblock[3:5] - sig["eta_star_dot"][i])
            expected = -fleet.gains[i, 3] * (eta_tilde @ eta_tilde)
            assert V_dot == pytest.approx(expected, rel=1e-10, abs=0)


# ---------------------------------------------------------------------------
# Adaptive with exact estimates == known-parameter controller
# ---------------------------------------------------------------------------


def test_adaptive_with_true_parameters_equals_dynamic():
    rng = np.random.default_rng(11)
    for _ in range(10):
        adaptive = _random_tree_fleet(rng, "adaptive")
        dynamic = PlainFleet(**{**adaptive.__dict__, "controller": "dynamic"})
        t = rng.uniform(0.0, 50.0)
        y_ad = random_state(rng, adaptive, theta_hat=adaptive.params)
        keep = [0, 1, 2]
        for i in range(len(adaptive.parents)):
            keep += list(range(block_slice(adaptive, i).start, block_slice(adaptive, i).start + 6))
        y_dyn = y_ad[keep]
        dy_ad = plain_vector_field(t, y_ad, adaptive)
        dy_dyn = plain_vector_field(t, y_dyn, dynamic)
        np.testing.assert_allclose(dy_ad[keep], dy_dyn, rtol=1e-12, atol=1e-12)
        sig_ad, sig_dyn = plain_signals(t, y_ad, adaptive), plain_signals(t, y_dyn, dynamic)
        for name in sig_dyn:
            np.testing.assert_allclose(sig_ad[name], sig_dyn[name], rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------------------
# Robot order does not matter
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_chain_order_does_not_matter(controller):
    rng = np.random.default_rng(3)
    parents = [-1, 0, 1]  # chain R0 -> R1 -> R2, listed in order
    n = 3
    fleet = make_fleet(
        controller,
        parents,
        offsets=rng.normal(size=(n, 2)),
        params=np.column_stack([rng.uniform(0.5, 1.5, n), rng.uniform(-0.3, 0.3, n), rng.uniform(0.05, 0.5, n)]),
        gains=rng.uniform(0.5, 3.0, size=(n, 5)),
        F_threshold=0.1,
    )
    # New listing: position k holds original robot perm[k] (leaders come later in the list).
    perm = [2, 0, 1]
    new_index = {old: k for k, old in enumerate(perm)}
    permuted_parents = [-1 if parents[old] == -1 else new_index[parents[old]] for old in perm]
    assert permuted_parents == [2, -1, 1]
    permuted = PlainFleet(
        controller=controller,
        parents=permuted_parents,
        offsets=fleet.offsets[perm],
        params=fleet.params[perm],
        gains=fleet.gains[perm],
        F_threshold=fleet.F_threshold,
        reference=fleet.reference,
        excitation=fleet.excitation,
    )

    def permute(vec):
        return np.concatenate([vec[0:3]] + [vec[block_slice(fleet, old)] for old in perm])

    for _ in range(5):
        t = rng.uniform(0.0, 30.0)
        y = random_state(rng, fleet)
        dy = plain_vector_field(t, y, fleet)
        dy_perm = plain_vector_field(t, permute(y), permuted)
        np.testing.assert_allclose(dy_perm, permute(dy), rtol=1e-14, atol=1e-14)
        sig, sig_perm = plain_signals(t, y, fleet), plain_signals(t, permute(y), permuted)
        for name in sig:
            np.testing.assert_allclose(sig_perm[name], sig[name][perm], rtol=1e-14, atol=1e-14)
