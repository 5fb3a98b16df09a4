"""``simulate(scenario) -> Result``: integrate the closed loop and sample it every ``output.dt``.

Two engines take the same steps on the same compiled vector field: ``compiled`` (the default, a
Numba port of DOP853, :mod:`leaderfollower.engine.dop853`) and ``scipy`` (SciPy's own DOP853 driven step
by step, kept as the validation route). Both stop early, keeping what was computed, when the state
stops being finite or grows past ``solver.divergence_bound``.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np
from scipy.integrate import DOP853

from leaderfollower.core.closedloop import (
    ETA,
    ETA_TILDE,
    TAU,
    E,
    FleetArrays,
    signals_along,
    vector_field,
)
from leaderfollower.core.layout import REFERENCE_FIELDS, REFERENCE_SIZE, StateLayout
from leaderfollower.engine import capabilities, dop853
from leaderfollower.engine.fleet import fleet_arrays, initial_state, state_layout
from leaderfollower.engine.results import Result
from leaderfollower.scenario.types import Scenario, Solver
from leaderfollower.signals.reference import evaluate_signals, signal_bank

STATUS_NAMES = {
    dop853.FINISHED: "finished",
    dop853.DIVERGED: "diverged",
    dop853.FAILED: "failed",
    dop853.TOO_MANY_STEPS: "failed",
}


@dataclass(frozen=True)
class Trajectory:
    """Raw integrator output: sampled states and how the integration ended."""

    times: np.ndarray  # (T,) samples actually reached
    states: np.ndarray  # (T, n)
    status: int
    t_stop: float
    bad_component: int
    nfev: int
    accepted: int
    rejected: int
    wall_s: float  # the integration alone
    compile_s: float = 0.0  # compiling its kernel, before it (the first use in an environment)
    load_s: float = 0.0  # loading its kernel from Numba's cache, before it


def integrate_compiled(fleet: FleetArrays, y0: np.ndarray, times: np.ndarray, solver: Solver) -> Trajectory:
    """Integrate with the compiled DOP853 port from ``times[0]`` to ``times[-1]``."""
    states = np.empty((times.size, y0.size))
    compile_s, load_s = dop853.prepare(fleet, y0, times, states)
    start = time.perf_counter()
    status, t_stop, bad, count, nfev, accepted, rejected = dop853.integrate(
        fleet,
        y0,
        float(times[0]),
        float(times[-1]),
        times,
        solver.rtol,
        solver.atol,
        solver.divergence_bound,
        solver.max_steps,
        states,
    )
    wall = time.perf_counter() - start
    if count == 0:  # stopped within the first step: the initial state is still the sample at times[0]
        states[0], count = y0, 1
    return Trajectory(
        times[:count], states[:count], status, t_stop, bad, nfev, accepted, rejected, wall, compile_s, load_s
    )


def integrate_scipy(fleet: FleetArrays, y0: np.ndarray, times: np.ndarray, settings: Solver) -> Trajectory:
    """Integrate with SciPy's DOP853, stepping as ``solve_ivp`` does and sampling its dense output."""
    start = time.perf_counter()
    solver = DOP853(vector_field(fleet, y0.size), times[0], y0, times[-1], rtol=settings.rtol, atol=settings.atol)
    samples: list[np.ndarray] = []
    taken = 0
    accepted = 0
    dense_evaluations = 0
    status, bad = dop853.FINISHED, -1
    while solver.status == "running":
        if accepted >= settings.max_steps:
            status = dop853.TOO_MANY_STEPS
            break
        solver.step()
        if solver.status == "failed":
            status = dop853.FAILED
            break
        accepted += 1
        reached = int(np.searchsorted(times, solver.t, side="right"))
        if reached > taken:
            samples.append(np.atleast_2d(solver.dense_output()(times[taken:reached]).T))
            dense_evaluations += 1
            taken = reached
        past = np.flatnonzero(~(np.abs(solver.y) <= settings.divergence_bound))
        if past.size:
            status, bad = dop853.DIVERGED, int(past[0])
            break
    wall = time.perf_counter() - start
    states = np.concatenate(samples) if samples else y0[None, :].copy()  # at least the initial sample
    taken = max(taken, 1)
    # nfev counts f(t0) and the initial-step probe, 12 per attempted step, 3 per dense output.
    attempts = (solver.nfev - 2 - 3 * dense_evaluations) // 12
    return Trajectory(
        times[:taken], states, status, float(solver.t), bad, solver.nfev, accepted, attempts - accepted, wall
    )


ENGINES = {"compiled": integrate_compiled, "scipy": integrate_scipy}


def simulate(scenario: Scenario, engine: str | None = None) -> Result:
    """Simulate a scenario and return its sampled trajectories (see :mod:`leaderfollower.engine.results`).

    ``engine`` overrides ``scenario.solver.engine``. A run that diverges or whose step size
    underflows returns what was computed up to then, with ``status`` and ``message`` saying why.
    """
    engine = engine or scenario.solver.engine
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r} (expected one of {', '.join(ENGINES)})")
    if engine != scenario.solver.engine:
        scenario = dataclasses.replace(scenario, solver=dataclasses.replace(scenario.solver, engine=engine))
    if scenario.robot_loop is not None:  # the sampled-data loop of a real robot (engine/sampled.py)
        capabilities.check("sampled", scenario)
        from leaderfollower.engine.sampled_result import simulate_sampled  # noqa: PLC0415

        return simulate_sampled(scenario)
    capabilities.check(engine, scenario)
    fleet = fleet_arrays(scenario)
    trajectory = ENGINES[engine](fleet, initial_state(scenario), scenario.sample_times, scenario.solver)
    return build_result(scenario, fleet, trajectory, engine)


def failure_message(scenario: Scenario, layout: StateLayout, trajectory: Trajectory) -> str:
    """One line saying why a run stopped early, naming the time and the robot (and the reference,
    when its velocities or their derivatives are not finite or exceed the divergence bound there)."""
    if trajectory.status == dop853.FINISHED:
        return ""
    when = f"t = {trajectory.t_stop:.6g} s"
    note = _reference_note(scenario, trajectory.t_stop)
    if trajectory.status == dop853.FAILED:
        return f"integration failed at {when}: the step size fell below the spacing of floating-point times{note}"
    if trajectory.status == dop853.TOO_MANY_STEPS:
        return (
            f"integration failed at {when}: {scenario.solver.max_steps} steps taken without reaching the "
            f"end (see [solver] max_steps){note}"
        )
    return _divergence_message(scenario, layout, trajectory, when) + note


def _reference_note(scenario: Scenario, t: float) -> str:
    """``; the reference's velocities ... reach X there`` when ``v_r, ω_r`` or a derivative is not finite
    or beyond the divergence bound at ``t``, else an empty string."""
    with np.errstate(all="ignore"):
        values = evaluate_signals(signal_bank(scenario.reference, scenario.excitation.p), np.array([float(t)]))
        signals = np.abs(values[0, :2, :])
    bound = scenario.solver.divergence_bound
    if np.all(np.isfinite(signals)) and signals.max() <= bound:
        return ""
    worst = float(np.nanmax(np.where(np.isfinite(signals), signals, np.inf))) if signals.size else float("nan")
    return f"; the reference's velocities or their derivatives reach {worst:.3g} there"


def _divergence_message(scenario: Scenario, layout: StateLayout, trajectory: Trajectory, when: str) -> str:
    index = trajectory.bad_component
    robot = layout.robot_of(index)
    if index < 0:
        return f"diverged at {when}"
    if robot < 0:
        where = f"the reference's {REFERENCE_FIELDS[index]}"
    else:
        field = layout.fields[(index - REFERENCE_SIZE) % layout.stride]
        where = f"robot '{scenario.robots[robot].name}' ({field})"
    bound = scenario.solver.divergence_bound
    return f"diverged at {when}: the state of {where} is not finite or exceeds {bound:g}"


def build_result(scenario: Scenario, fleet: FleetArrays, trajectory: Trajectory, engine: str) -> Result:
    """Turn sampled states into the arrays of the results contract."""
    layout = state_layout(scenario)
    times, states = trajectory.times, trajectory.states
    signals = signals_along(times, states, fleet)
    velocities = evaluate_signals(signal_bank(scenario.reference, scenario.excitation.p), times)
    reference = np.column_stack([states[:, :REFERENCE_SIZE], velocities[:, 0, 0], velocities[:, 1, 0]])
    n = len(scenario.robots)
    theta_hat = layout.get_estimates(states).copy() if layout.has("m1_hat") else np.full((times.size, n, 3), np.nan)
    return Result(
        scenario_name=scenario.name,
        controller=scenario.controller,
        coordinates=scenario.model.coordinates,
        t=times.copy(),
        names=np.array(scenario.names, dtype=str),
        leaders=np.array([robot.leader for robot in scenario.robots], dtype=str),
        x=layout.get(states, "x").copy(),
        y=layout.get(states, "y").copy(),
        theta=layout.get(states, "theta").copy(),
        v=signals[:, :, ETA].copy(),
        omega=signals[:, :, ETA + 1].copy(),
        rho=layout.get(states, "rho").copy(),
        e=signals[:, :, E : E + 3].copy(),
        eta_tilde=signals[:, :, ETA_TILDE : ETA_TILDE + 2].copy(),
        tau=signals[:, :, TAU : TAU + 2].copy(),
        theta_hat=theta_hat,
        reference=reference,
        params=fleet.params.copy(),
        status=STATUS_NAMES[trajectory.status],
        settle_tolerance=scenario.output.settle_tolerance,
        message=failure_message(scenario, layout, trajectory),
        solver={
            "engine": engine,
            "method": "DOP853",
            "rtol": scenario.solver.rtol,
            "atol": scenario.solver.atol,
            "nfev": int(trajectory.nfev),
            "accepted": int(trajectory.accepted),
            "rejected": int(trajectory.rejected),
            "wall_s": float(trajectory.wall_s),
            "compile_s": float(trajectory.compile_s),
            "load_s": float(trajectory.load_s),
        },
    )
