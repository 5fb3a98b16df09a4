"""Shared helpers of the test suite: bundled scenarios, random fleets, the plain oracle's adapter."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np
import pytest
from plain_model import PlainFleet
from scipy.integrate import quad

from leaderfollower import load_scenario
from leaderfollower.core.closedloop import SIGNAL_COLUMNS, fleet_rhs
from leaderfollower.engine.fleet import fleet_arrays
from leaderfollower.scenario.bundled import bundled_scenario
from leaderfollower.scenario.types import (
    ExpressionReference,
    Gains,
    InitialState,
    Params,
    Robot,
    Scenario,
)


def wait_until(condition: Callable[[], object], what: str, timeout: float = 30.0, interval: float = 0.05) -> None:
    """Poll ``condition()`` every ``interval`` s until it is true; fail naming ``what`` after
    ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"after {timeout:.0f} s: {what}")
        time.sleep(interval)


# Reference velocities and p(t) written out by hand with their hand-derived derivatives, so that
# the plain oracle does not share the package's expression compiler.
PE_REFERENCE = ExpressionReference(v="1 + 0.5*sin(0.2*t)", omega="0.5*sin(0.3*t)")


def pe_by_hand(t: float) -> tuple[float, float, float, float]:
    return 1 + 0.5 * np.sin(0.2 * t), 0.5 * np.sin(0.3 * t), 0.1 * np.cos(0.2 * t), 0.15 * np.cos(0.3 * t)


def vanishing_by_hand(t: float) -> tuple[float, float, float, float]:
    v, w = (1 + 100 * t) ** -0.5, (1 + 200 * t) ** -0.5  # v̇ = -50 v³, ω̇ = -100 ω³, v(0) = ω(0) = 1
    return v, w, -50 * v**3, -100 * w**3


def vanishing_rho(t_end: float, rho0: float = 1.0, threshold: float = 0.1) -> float:
    """ρ(t_end) of a robot whose ρ is driven by the reference of ``vanishing_by_hand``:
    ρ̇ = -F(η_r) ρ gives ρ0 exp(-∫F dt). |η_r|² = 1/(1 + 100 t) + 1/(1 + 200 t) falls through
    threshold² once, at 1 + 100 t* = a the root above 1 of 2 h² a² - (h² + 3) a + 1 = 0 (h the
    threshold); F = |η_r| before, 0 after. The integral of |η_r| is elliptic: by quadrature."""
    h2 = threshold**2
    a = ((h2 + 3.0) + np.sqrt((h2 + 3.0) ** 2 - 8.0 * h2)) / (4.0 * h2)
    t_star = (a - 1.0) / 100.0
    speed = lambda t: np.sqrt(1.0 / (1.0 + 100.0 * t) + 1.0 / (1.0 + 200.0 * t))  # noqa: E731
    integral, _ = quad(speed, 0.0, min(t_star, t_end), epsabs=1e-14, epsrel=1e-13)
    return rho0 * float(np.exp(-integral))


def p_by_hand(t: float) -> tuple[float, float]:
    return 20 * np.sin(0.5 * t), 10 * np.cos(0.5 * t)


def compiled(scenario: Scenario, t: float, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``ẏ`` and the signal table of the package's compiled vector field at ``(t, y)``."""
    dy = np.empty_like(y)
    signals = np.empty((len(scenario.robots), SIGNAL_COLUMNS))
    fleet_rhs(t, y, fleet_arrays(scenario), dy, signals)
    return dy, signals


def plain_fleet(scenario: Scenario, reference=pe_by_hand, excitation=p_by_hand) -> PlainFleet:
    """The plain oracle's description of a scenario (reference and p given by hand)."""
    return PlainFleet(
        controller=scenario.controller,
        parents=[int(p) for p in scenario.tree.parents],
        offsets=np.array([r.offset for r in scenario.robots]),
        params=np.array([r.params.as_array() for r in scenario.robots]),
        gains=np.array([r.gains.as_array() for r in scenario.robots]),
        F_threshold=scenario.excitation.F_threshold,
        reference=reference,
        excitation=excitation,
        rho_mode=scenario.excitation.rho_mode,
        wheels=None
        if scenario.model.coordinates == "body"
        else np.array([(r.physical.wheel_radius, r.physical.half_axle) for r in scenario.robots]),
    )


def random_tree_scenario(
    controller: str, robots: int = 7, seed: int = 3, reference=PE_REFERENCE, duration: float = 20.0
) -> Scenario:
    """A random spanning tree listed in a shuffled (non-topological) order, random parameters."""
    rng = np.random.default_rng(seed)
    order = rng.permutation(robots)  # order[k] joins the tree k-th: its leader joined before it
    names = [f"robot{i}" for i in range(robots)]
    leaders = {}
    for k, i in enumerate(order):
        leaders[i] = "reference" if k == 0 or rng.random() < 0.2 else names[order[rng.integers(0, k)]]
    fleet = []
    for i in range(robots):
        m1 = rng.uniform(0.4, 1.2)
        fleet.append(Robot(
            name=names[i],
            leader=leaders[i],
            initial=InitialState(*rng.uniform(-3, 3, 2), rng.uniform(-1, 1), *rng.uniform(-0.3, 0.3, 2)),
            offset=tuple(rng.uniform(-1.5, 1.5, 2)),
            params=Params(m1=m1, m2=rng.uniform(-0.9, 0.9) * m1, c=rng.uniform(-0.5, 0.5)),
            gains=Gains(*rng.uniform(0.5, 2.0, 3), rng.uniform(5, 20), rng.uniform(1, 10)),
            estimate0=tuple(rng.uniform(-0.5, 0.5, 3)),
            B=((1.0, 0.3), (-0.2, 0.8)),
            rho0=rng.uniform(0.2, 1.5),
        ))  # fmt: skip
    return Scenario(
        name=f"random-{controller}", duration=duration, controller=controller, reference=reference, robots=tuple(fleet)
    )


@pytest.fixture(scope="session")
def paper():
    """Load a bundled scenario by name, optionally with other solver settings."""

    def load(name: str, **solver) -> Scenario:
        scenario = load_scenario(bundled_scenario(name))
        if solver:
            scenario = dataclasses.replace(scenario, solver=dataclasses.replace(scenario.solver, **solver))
        return scenario

    return load


@pytest.fixture(scope="session", autouse=True)
def _ensemble_kernel_compiled(paper):
    """Compile the ensemble engine's kernel (or load it from Numba's cache) in this process before
    any test: the command-line tests that run a study in a subprocess then load it, instead of
    compiling it within their time limits (a first, uncached compilation takes minutes)."""
    from leaderfollower.engine import ensemble
    from leaderfollower.engine.fleet import initial_state

    scenario = dataclasses.replace(paper("paper-pe-dynamic"), duration=0.1)
    y0s = initial_state(scenario)[None, :]
    ensemble.simulate_runs(fleet_arrays(scenario), y0s, scenario.sample_times, scenario.solver)
