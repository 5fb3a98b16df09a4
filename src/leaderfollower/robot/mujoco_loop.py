"""The formation controller on differential-drive robots simulated by MuJoCo.

Every robot of the scenario becomes a MuJoCo robot built from its ``physical`` parameters
(:mod:`leaderfollower.robot.mujoco_model`), and is driven by its own
:class:`~leaderfollower.robot.controller.FormationController` at the scenario's ``[robot_loop]
rate_hz`` (100 Hz when the scenario has no ``[robot_loop]``): at each sample ``t_k = k T`` every
robot reads its pose from MuJoCo and its ``(v, ω) = T (ω_R, ω_L)`` from its wheels' hinge speeds
(its odometry), takes its leader's message of the same sample (leaders first, as in
:mod:`leaderfollower.engine.sampled`; a robot behind the reference computes the reference on
board), and its wheel torques are held by MuJoCo's motors until ``t_{k+1}``. The reference vehicle's
poses at the samples are the sampled loop's (:func:`leaderfollower.engine.sampled.reference_poses`).

The result follows the ``results.npz`` contract of the sampled loop (plant states at the output
times, with the platforms' true velocities; the torques, ``ρ`` and ``Θ̂`` in effect; ``e`` from the
true poses; ``η̃ = η - η*_k``), and ``physics`` records the engine's
settings and the rolling check: at every sample the platform's measured motion is compared with
the motion its wheel speeds imply (:func:`~leaderfollower.robot.mujoco_model.rolling_violation`);
above ``slip_threshold`` the robot's wheels are reported as slipping (docs/mujoco.md).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from leaderfollower.core.layout import PLANT_STRIDE, REFERENCE_SIZE
from leaderfollower.engine.results import Result
from leaderfollower.engine.sampled import (
    HELD_COLUMNS,
    HELD_ETA_STAR,
    HELD_RHO,
    HELD_TAU,
    HELD_THETA_HAT,
    reference_poses,
)
from leaderfollower.engine.sampled_result import plant_result
from leaderfollower.errors import ScenarioError
from leaderfollower.robot import mujoco_model
from leaderfollower.robot.controller import FormationController, LeaderMessage, RobotState
from leaderfollower.scenario.types import RobotLoop, Scenario, robot_path
from leaderfollower.signals.reference import evaluate_signals, signal_bank

DEFAULT_RATE_HZ = 100.0
"""The controllers' rate when the scenario has no ``[robot_loop]`` table."""
SLIP_THRESHOLD = mujoco_model.ROLLING_TOLERANCE
"""Rolling violation (m/s) above which a robot's wheels are reported as slipping."""
VIDEO_FPS = 30.0


class MujocoRun(NamedTuple):
    """A run in MuJoCo: its result, the world it ran in, and the poses of the video's frames."""

    result: Result
    xml: str
    frame_times: np.ndarray  # (F,) times of the recorded frames
    frames: np.ndarray  # (F, nq) MuJoCo's qpos at those times, to render afterwards
    free_joint_addresses: tuple[int, ...]  # where each robot's position starts in a qpos vector
    names: tuple[str, ...]  # the robots, in scenario order


def physics_scenario(scenario: Scenario) -> Scenario:
    """The scenario as the MuJoCo run uses it: its ``[robot_loop]``, or one at ``DEFAULT_RATE_HZ``
    with no limit, noise, delay or loss. The ideal model's run of the same scenario (for the
    comparison) is :func:`leaderfollower.engine.simulation.simulate` of this scenario."""
    for i, robot in enumerate(scenario.robots):
        if robot.physical is None:
            raise ScenarioError(
                f"{robot_path(i, robot.name)}.physical",
                "missing: a MuJoCo robot is built from its physical parameters (docs/mujoco.md)",
            )
    loop = scenario.robot_loop
    if loop is None:
        return replace(scenario, robot_loop=RobotLoop(rate_hz=DEFAULT_RATE_HZ))
    if loop.delay_samples or loop.loss or loop.noise.position_std or loop.noise.heading_std or loop.noise.velocity_std:
        raise ScenarioError(
            "robot_loop", "expected no delay_samples, loss or noise: the MuJoCo run does not model them"
        )
    for i, robot in enumerate(scenario.robots):
        if robot.rate_hz is not None and robot.rate_hz != loop.rate_hz:
            raise ScenarioError(
                f"{robot_path(i, robot.name)}.rate_hz",
                f"expected the loop's rate {loop.rate_hz:g} Hz: the MuJoCo run samples all robots together",
            )
    return scenario


def _unwrap(angle: float, previous: float) -> float:
    """``angle`` plus the multiple of 2π that puts it nearest ``previous`` (headings are not wrapped)."""
    return previous + math.remainder(angle - previous, 2.0 * math.pi)


def run_mujoco(
    scenario: Scenario,
    *,
    fps: float = VIDEO_FPS,
    wheel_friction: float | None = None,
    slip_threshold: float = SLIP_THRESHOLD,
    progress: Callable[[float], None] | None = None,
) -> MujocoRun:
    """Run the scenario's formation controllers on MuJoCo robots; see the module's docstring.

    ``wheel_friction`` overrides the wheels' friction coefficient (to provoke slip); ``progress``
    is called with the simulated time now and then.
    """
    mujoco = mujoco_model.load_mujoco()
    scenario = physics_scenario(scenario)
    loop = scenario.robot_loop
    period = 1.0 / loop.rate_hz
    substeps = max(1, math.ceil(period / mujoco_model.DEFAULT_TIMESTEP - 1e-9))
    timestep = period / substeps
    robots = scenario.robots
    physicals = [robot.physical.as_parameters() for robot in robots]
    specs = [
        mujoco_model.RobotSpec(robot.name, physical, robot.initial.x, robot.initial.y, robot.initial.theta)
        for robot, physical in zip(robots, physicals, strict=True)
    ]
    options = {} if wheel_friction is None else {"wheel_friction": wheel_friction}
    xml = mujoco_model.world_mjcf(specs, timestep=timestep, torque_limit=loop.torque_limit, **options)
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    handles = mujoco_model.handles(model, scenario.names)
    for robot, handle, physical in zip(robots, handles, physicals, strict=True):
        mujoco_model.set_velocity(model, data, handle, physical, robot.initial.v, robot.initial.omega)
    mujoco.mj_forward(model, data)
    controllers = [FormationController.from_scenario(scenario, robot.name) for robot in robots]

    samples = int(math.floor(scenario.duration / period + 1e-9))
    stride = max(1, round(scenario.output.dt / period))
    frame_stride = max(1, round(1.0 / (fps * period)))
    n = len(robots)
    recorded = samples // stride + 1
    times = np.arange(recorded) * stride * period
    states = np.full((recorded, REFERENCE_SIZE + PLANT_STRIDE * n), np.nan)
    held = np.full((recorded, n, HELD_COLUMNS), np.nan)
    violation = np.zeros(n)
    first_slip = np.full(n, np.nan)
    frame_times, frames = [], []

    # The reference vehicle at every sample: its pose, its velocities and their rates.
    sample_times = np.arange(samples + 1) * period
    reference_pose = reference_poses(scenario, sample_times)
    reference_signals = evaluate_signals(signal_bank(scenario.reference, scenario.excitation.p), sample_times)
    headings = np.array([robot.initial.theta for robot in robots], dtype=float)
    order = [int(i) for i in scenario.tree.order]
    parents = scenario.tree.parents
    bound = scenario.solver.divergence_bound
    status, message = "finished", ""
    started = time.perf_counter()
    last = samples
    for k in range(samples + 1):
        t = sample_times[k]
        reference = reference_pose[k]
        (v_ref, v_ref_dot), (w_ref, w_ref_dot) = reference_signals[k, 0], reference_signals[k, 1]
        readings = []
        for i, (handle, physical) in enumerate(zip(handles, physicals, strict=True)):
            reading = mujoco_model.read_robot(model, data, handle, physical)
            headings[i] = _unwrap(reading.theta, headings[i])
            readings.append(reading)
            violation_now = mujoco_model.rolling_violation(reading, physical)
            violation[i] = max(violation[i], violation_now)
            if violation_now > slip_threshold and math.isnan(first_slip[i]):
                first_slip[i] = t
        bad = [
            i
            for i, r in enumerate(readings)
            if not all(math.isfinite(z) and abs(z) <= bound for z in (r.x, r.y, r.v_body, r.omega_body))
        ]
        if bad:
            status, last = "diverged", k
            message = f"diverged at t = {t:g}: robot {robots[bad[0]].name}'s state is not finite or exceeds {bound:g}"
            break
        messages: list[LeaderMessage | None] = [None] * n
        torques = np.zeros((n, 2))
        for i in order:
            reading, physical = readings[i], physicals[i]
            v, omega = mujoco_model.body_velocities(physical, reading.omega_right, reading.omega_left)
            own = RobotState(reading.x, reading.y, headings[i], v, omega)
            if parents[i] < 0:
                leader = LeaderMessage(t, *reference, v_ref, w_ref, v_ref_dot, w_ref_dot)
            else:
                leader = messages[parents[i]]
            controller = controllers[i]
            rho, theta_hat = controller.rho, controller.theta_hat
            torques[i] = controller.step(t, own, leader)
            messages[i] = controller.message()
            if k % stride == 0:
                row = held[k // stride, i]
                row[HELD_TAU : HELD_TAU + 2] = torques[i]
                row[HELD_RHO] = rho
                row[HELD_THETA_HAT : HELD_THETA_HAT + 3] = theta_hat if theta_hat is not None else np.nan
                row[HELD_ETA_STAR : HELD_ETA_STAR + 2] = controller.virtual_velocities
        if k % stride == 0:
            y = states[k // stride]
            y[:REFERENCE_SIZE] = reference
            for i, reading in enumerate(readings):
                b = REFERENCE_SIZE + PLANT_STRIDE * i
                y[b : b + PLANT_STRIDE] = reading.x, reading.y, headings[i], reading.v_body, reading.omega_body
        if k % frame_stride == 0:
            frame_times.append(t)
            frames.append(data.qpos.copy())
        if k == samples:
            break
        for handle, (tau_right, tau_left) in zip(handles, torques, strict=True):
            mujoco_model.set_torques(data, handle, tau_right, tau_left)
        for _ in range(substeps):
            mujoco.mj_step(model, data)
        if progress is not None and k % 100 == 0:
            progress(t)
    wall = time.perf_counter() - started
    kept = slice(0, last // stride + 1) if status != "finished" else slice(None)
    times, states, held = times[kept], states[kept], held[kept]
    if status != "finished":  # the sample that diverged is not recorded
        keep = np.isfinite(states).all(axis=1)
        times, states, held = times[keep], states[keep], held[keep]
    slipped = [robots[i].name for i in range(n) if not math.isnan(first_slip[i])]
    if slipped and status == "finished":
        i = int(np.nanargmin(first_slip))
        message = (
            f"wheels slipped: {', '.join(slipped)} (first {robots[i].name} at t = {first_slip[i]:g} s, "
            f"rolling violation up to {violation[i]:.3g} m/s > {slip_threshold:g} m/s)"
        )
    physics = {
        "engine": "mujoco",
        "version": getattr(mujoco, "__version__", "unknown"),
        "timestep": timestep,
        "substeps": substeps,
        "wheel_friction": wheel_friction if wheel_friction is not None else mujoco_model.DEFAULT_WHEEL_FRICTION,
        "slip_threshold": slip_threshold,
        "slipped": bool(slipped),
        "robots": [
            {
                "name": robot.name,
                "max_rolling_violation": float(violation[i]),
                "first_slip_time": None if math.isnan(first_slip[i]) else float(first_slip[i]),
            }
            for i, robot in enumerate(robots)
        ],
    }
    return MujocoRun(
        result=_result(scenario, times, states, held, status, message, physics, wall, samples),
        xml=xml,
        frame_times=np.array(frame_times),
        frames=np.array(frames),
        free_joint_addresses=tuple(handle.qpos for handle in handles),
        names=tuple(scenario.names),
    )


def _result(
    scenario: Scenario,
    times: np.ndarray,
    states: np.ndarray,
    held: np.ndarray,
    status: str,
    message: str,
    physics: dict,
    wall: float,
    samples: int,
) -> Result:
    solver = {
        "engine": "mujoco",
        "method": f"MuJoCo {physics['version']}, time step {physics['timestep']:g} s",
        "rtol": scenario.solver.rtol,
        "atol": scenario.solver.atol,
        "samples": int(samples),
        "wall_s": float(wall),
    }
    return plant_result(scenario, times, states, held, status=status, message=message, solver=solver, physics=physics)


def deviation(mujoco: Result, ideal: Result) -> np.ndarray:
    """Distance (m) between each robot in MuJoCo and in the ideal run at the MuJoCo run's times,
    shape (T, N); the ideal positions are interpolated linearly between its samples (NaN outside)."""
    distance = np.empty_like(mujoco.x)
    for i in range(mujoco.x.shape[1]):
        x = np.interp(mujoco.t, ideal.t, ideal.x[:, i], left=np.nan, right=np.nan)
        y = np.interp(mujoco.t, ideal.t, ideal.y[:, i], left=np.nan, right=np.nan)
        distance[:, i] = np.hypot(mujoco.x[:, i] - x, mujoco.y[:, i] - y)
    return distance


def comparison(mujoco: Result, ideal: Result) -> dict:
    """Per robot, the largest and the final distance (m) between its MuJoCo and ideal selves, for
    ``summary.json``."""
    distance = deviation(mujoco, ideal)
    rows = []
    for i, name in enumerate(mujoco.names.tolist()):
        finite = distance[np.isfinite(distance[:, i]), i]
        rows.append({
            "name": name,
            "max_distance": float(finite.max()) if finite.size else None,
            "final_distance": float(finite[-1]) if finite.size else None,
        })  # fmt: skip
    return {"ideal_engine": ideal.solver.get("engine"), "robots": rows}
