"""The results contract of a sampled-data run: a run of :mod:`leaderfollower.engine.sampled`
(or of the MuJoCo loop) as a :class:`~leaderfollower.engine.results.Result`, with the errors from
the true poses, the controllers' held values, the ``[robot_loop]`` settings and a one-line
account of a divergence."""

from __future__ import annotations

import numpy as np

from leaderfollower._jit import jit
from leaderfollower.core import control
from leaderfollower.core.layout import ADAPTIVE, CONTROLLER_CODES, PLANT_STRIDE, REFERENCE_SIZE
from leaderfollower.engine.results import Result
from leaderfollower.engine.sampled import (
    FINISHED,
    HELD_ETA_STAR,
    HELD_RHO,
    HELD_TAU,
    HELD_THETA_HAT,
    SUBSTEP,
    SampledRun,
    run_loop,
)
from leaderfollower.engine.stepping import TOO_MANY_STEPS
from leaderfollower.scenario.types import Scenario
from leaderfollower.signals.reference import evaluate_signals, signal_bank


@jit
def true_errors(states, parents, offsets):
    """``e`` (5) of every robot at every output sample from the true poses, shape (S, N, 3)."""
    samples, n = states.shape[0], parents.size
    e = np.empty((samples, n, 3))
    for s in range(samples):
        y = states[s]
        for i in range(n):
            b = REFERENCE_SIZE + PLANT_STRIDE * i
            lb = 0 if parents[i] < 0 else REFERENCE_SIZE + PLANT_STRIDE * parents[i]
            e[s, i, 0], e[s, i, 1], e[s, i, 2] = control.formation_error(
                y[b], y[b + 1], y[b + 2], y[lb], y[lb + 1], y[lb + 2], offsets[i, 0], offsets[i, 1]
            )
    return e


def failure_message(scenario: Scenario, run: SampledRun) -> str:
    """One line saying when and where the sampled loop diverged."""
    if run.status == FINISHED:
        return ""
    if run.bad_field == "":
        why = "too many steps" if run.plant_status == TOO_MANY_STEPS else "its step fell below the smallest allowed"
        return f"the plant's DOP853 failed at t = {run.t_stop:.6g} s between two samples: {why}"
    if run.bad_robot < 0:
        where = f"the reference's {run.bad_field}"
    else:
        where = f"robot '{scenario.robots[run.bad_robot].name}' ({run.bad_field})"
    bound = scenario.solver.divergence_bound
    rate = scenario.robot_loop.rate_hz
    if run.bad_robot >= 0:
        rate = scenario.robots[run.bad_robot].rate_hz or rate
    return (
        f"diverged at t = {run.t_stop:.6g} s (sampled loop at {rate:g} Hz): {where} is not finite or exceeds {bound:g}"
    )


def plant_method(scenario: Scenario) -> str:
    """How the plant is integrated between samples, in words (``meta.solver.method``)."""
    if scenario.robot_loop.plant_integrator == "rk4":
        return f"RK4, substeps <= {SUBSTEP:g} s between samples"
    return f"DOP853 between samples (rtol {scenario.solver.rtol:g}, atol {scenario.solver.atol:g})"


def robot_loop_meta(scenario: Scenario) -> dict:
    """The ``[robot_loop]`` settings as stored in ``meta.robot_loop`` of ``results.npz``."""
    loop = scenario.robot_loop
    return {
        "rate_hz": loop.rate_hz,
        "torque_limit": loop.torque_limit,
        "leader_acceleration": loop.leader_acceleration,
        "delay_samples": loop.delay_samples,
        "loss": loop.loss,
        "noise": {
            "seed": loop.noise.seed,
            "position_std": loop.noise.position_std,
            "heading_std": loop.noise.heading_std,
            "velocity_std": loop.noise.velocity_std,
        },
        "estimate_bounds": None if loop.estimate_bounds is None else [list(pair) for pair in loop.estimate_bounds],
        "adaptation": loop.adaptation,
        "plant_integrator": loop.plant_integrator,
        "nominal_params": [list(robot.nominal_params.as_array()) for robot in scenario.robots],
        "robot_rates_hz": [robot.rate_hz or loop.rate_hz for robot in scenario.robots],
    }


def plant_result(
    scenario: Scenario,
    times: np.ndarray,
    states: np.ndarray,
    held: np.ndarray,
    *,
    status: str,
    message: str,
    solver: dict,
    physics: dict | None = None,
) -> Result:
    """The results contract of a sampled-data run: plant states ``(x, y, θ, v, ω)`` per robot after
    the reference's pose (S, 3 + 5 N) at the output times, the controllers' ``held`` values in
    effect (S, N, HELD_COLUMNS: τ, ``ρ_k``, ``Θ̂_k``, ``v*_k, ω*_k``); ``e`` from the true poses,
    ``η̃ = η - η*_k``. Shared by this loop and the MuJoCo loop (robot.mujoco_loop)."""
    n = len(scenario.robots)
    blocks = states[:, REFERENCE_SIZE:].reshape(states.shape[0], n, PLANT_STRIDE)
    velocities = evaluate_signals(signal_bank(scenario.reference, scenario.excitation.p), times)
    reference = np.column_stack([states[:, :REFERENCE_SIZE], velocities[:, 0, 0], velocities[:, 1, 0]])
    adaptive = CONTROLLER_CODES[scenario.controller] == ADAPTIVE
    return Result(
        scenario_name=scenario.name,
        controller=scenario.controller,
        coordinates=scenario.model.coordinates,
        t=times,
        names=np.array(scenario.names, dtype=str),
        leaders=np.array([robot.leader for robot in scenario.robots], dtype=str),
        x=blocks[:, :, 0].copy(),
        y=blocks[:, :, 1].copy(),
        theta=blocks[:, :, 2].copy(),
        v=blocks[:, :, 3].copy(),
        omega=blocks[:, :, 4].copy(),
        rho=held[:, :, HELD_RHO].copy(),
        e=true_errors(states, scenario.tree.parents, np.array([r.offset for r in scenario.robots], dtype=float)),
        eta_tilde=blocks[:, :, 3:5] - held[:, :, HELD_ETA_STAR : HELD_ETA_STAR + 2],
        tau=held[:, :, HELD_TAU : HELD_TAU + 2].copy(),
        theta_hat=held[:, :, HELD_THETA_HAT : HELD_THETA_HAT + 3].copy()
        if adaptive
        else np.full((times.size, n, 3), np.nan),
        reference=reference,
        params=np.array([robot.params.as_array() for robot in scenario.robots], dtype=float),
        status=status,
        message=message,
        solver=solver,
        settle_tolerance=scenario.output.settle_tolerance,
        robot_loop=robot_loop_meta(scenario),
        physics=physics,
    )


def sampled_result(scenario: Scenario, run: SampledRun) -> Result:
    """The results contract of a run of this loop (:func:`plant_result`)."""
    return plant_result(
        scenario,
        run.times,
        run.states,
        run.held,
        status="finished" if run.status == FINISHED else "diverged",
        message=failure_message(scenario, run),
        solver={
            "engine": "sampled",
            "method": plant_method(scenario),
            "plant_integrator": scenario.robot_loop.plant_integrator,
            "rtol": scenario.solver.rtol,
            "atol": scenario.solver.atol,
            "samples": int(run.samples),
            "nfev": run.plant_steps[0],
            "accepted_steps": run.plant_steps[1],
            "rejected_steps": run.plant_steps[2],
            "wall_s": float(run.wall_s),
        },
    )


def simulate_sampled(scenario: Scenario) -> Result:
    """Simulate a scenario with a ``[robot_loop]`` table through the sampled-data loop."""
    return sampled_result(scenario, run_loop(scenario))
