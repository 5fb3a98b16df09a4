"""A validated :class:`~leaderfollower.scenario.types.Scenario` turned into the flat arrays of the
compiled vector field (:class:`~leaderfollower.core.closedloop.FleetArrays`) and its initial state.

This is the one place where the scenario layer meets the paper's equations: ``core`` works on
numbers and arrays only, so a robot can import the control laws without the scenario files.
"""

from __future__ import annotations

import numpy as np

from leaderfollower.core.closedloop import FleetArrays
from leaderfollower.core.layout import (
    ADAPTIVE,
    CONTROLLER_CODES,
    KINEMATIC,
    OMEGA,
    REFERENCE_SIZE,
    RHO,
    RHO_KINEMATIC,
    RHO_MODE_CODES,
    THETA,
    THETA_HAT,
    StateLayout,
    V,
    X,
    Y,
)
from leaderfollower.scenario.types import Scenario
from leaderfollower.signals.reference import signal_bank


def fleet_arrays(scenario: Scenario) -> FleetArrays:
    """Flatten a validated scenario for the compiled vector field."""
    robots = scenario.robots
    bank = signal_bank(scenario.reference, scenario.excitation.p)
    maps = np.ascontiguousarray(scenario.velocity_maps(), dtype=float)
    return FleetArrays(
        controller=CONTROLLER_CODES[scenario.controller],
        parents=scenario.tree.parents.copy(),
        order=scenario.tree.order.copy(),
        offsets=np.array([robot.offset for robot in robots], dtype=float),
        params=np.array([robot.params.as_array() for robot in robots], dtype=float),
        gains=np.array([robot.gains.as_array() for robot in robots], dtype=float),
        b_inverse=np.array([np.linalg.inv(np.array(robot.B)) for robot in robots], dtype=float),
        velocity_map=maps,
        velocity_map_inverse=np.linalg.inv(maps),
        body_coordinates=bool(np.array_equal(maps, np.tile(np.eye(2), (len(robots), 1, 1)))),
        f_threshold=float(scenario.excitation.F_threshold),
        rho_mode=RHO_MODE_CODES[scenario.excitation.rho_mode],
        ops=bank.ops,
        consts=bank.consts,
        start=bank.start,
        breaks=bank.breaks,
        coeffs=bank.coeffs,
        stack=np.empty((max(bank.depth, 1), 2)),
    )


def state_layout(scenario: Scenario) -> StateLayout:
    return StateLayout(CONTROLLER_CODES[scenario.controller], len(scenario.robots))


def initial_state(scenario: Scenario) -> np.ndarray:
    """The state vector at t = 0: reference at its start pose, robots at their initial states."""
    layout = state_layout(scenario)
    y0 = np.zeros(layout.size)
    y0[:REFERENCE_SIZE] = scenario.reference.start
    blocks = layout.blocks(y0)
    for i, robot in enumerate(scenario.robots):
        blocks[i, X], blocks[i, Y], blocks[i, THETA] = robot.initial.x, robot.initial.y, robot.initial.theta
        if layout.controller == KINEMATIC:
            blocks[i, RHO_KINEMATIC] = robot.rho0
            continue
        blocks[i, V], blocks[i, OMEGA], blocks[i, RHO] = robot.initial.v, robot.initial.omega, robot.rho0
        if layout.controller == ADAPTIVE:
            blocks[i, THETA_HAT : THETA_HAT + 3] = robot.estimate0
    return y0
