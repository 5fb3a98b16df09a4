"""The fleet's closed-loop vector field: every robot's model (1)-(3) under the control laws.

The scenario is turned once into flat arrays (:class:`FleetArrays`); :func:`fleet_walk` then walks
the formation tree in topological order, so that each follower sees its leader's actual velocity
and acceleration, at a cost linear in the number of robots. Each robot's closed loop is
:func:`leaderfollower.core.law.robot_law`, the function the ensemble's lanes and the discrete law
call too. The same walk fills a table of per-robot signals (errors, virtual controls, torques)
that is used both to pass leaders' quantities down the tree and to report them.

The controller is a constant of the compiled code (``fleet_walk(KINEMATIC, ...)`` and so on): a
scenario compiles only its own controller's closed loop. :func:`fleet_rhs` is the vector field
for Python callers (tests, SciPy's solvers).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import uint64

from leaderfollower._jit import jit
from leaderfollower.core import model
from leaderfollower.core.law import (
    Excitation,
    Follower,
    LawSettings,
    Leader,
    RobotConstants,
    plant_acceleration,
    robot_law,
)
from leaderfollower.core.layout import (
    ADAPTIVE,
    DYNAMIC,
    KINEMATIC,
    OMEGA,
    PLANT_STRIDE,
    REFERENCE_SIZE,
    RHO,
    RHO_KINEMATIC,
    STRIDE,
    THETA,
    THETA_HAT,
    V,
    X,
    Y,
)
from leaderfollower.signals.columns import eval_signal_columns
from leaderfollower.signals.reference import SIGNAL_OMEGA, SIGNAL_P, SIGNAL_V

REFERENCE_PROGRAMS = (SIGNAL_V, SIGNAL_OMEGA, SIGNAL_P)
"""The reference's programs in the order of :func:`reference_columns`'s rows: v_r, ω_r, p."""
REFERENCE_ROWS = 2 * len(REFERENCE_PROGRAMS)  # a value and a rate each: v_r, v̇_r, ω_r, ω̇_r, p, ṗ

# Columns of the per-robot signal table filled by every evaluation of the vector field.
E = 0  # e_θ, e_x, e_y (5)
E_DOT = 3  # ė (6)
ETA = 6  # actual v, ω
ETA_STAR = 8  # v*, ω* (10)
ETA_STAR_DOT = 10  # v̇*, ω̇*
ETA_TILDE = 12  # η - η* (8)
U = 14  # generalised force u (22)/(24a); zero for the kinematic controller (wheel coordinates: u = τ)
TAU = 16  # wheel torques B⁻¹ u
ACCEL = 18  # actual v̇, ω̇ (η̇* for the kinematic controller)
RHO_DOT = 20  # ρ̇ (11)
SIGNAL_COLUMNS = 21

# Block sizes by controller code as an array: indexing the STRIDE tuple by a runtime code adds a
# path that may raise, which keeps Numba from pruning reference counting.
_STRIDES = np.array(STRIDE)


class FleetArrays(NamedTuple):
    """A scenario flattened into the arrays the compiled vector field reads."""

    controller: int
    parents: np.ndarray  # (N,) leader index, -1 for the reference
    order: np.ndarray  # (N,) topological order
    offsets: np.ndarray  # (N, 2) d_x, d_y
    params: np.ndarray  # (N, 3) true m1, m2, c
    gains: np.ndarray  # (N, 5) kx, ky, ktheta, kd, gamma
    b_inverse: np.ndarray  # (N, 2, 2)
    velocity_map: np.ndarray  # (N, 2, 2) T: generalised velocity q to η = (v, ω); identity in body coordinates
    velocity_map_inverse: np.ndarray  # (N, 2, 2) T⁻¹: η to q (the wheel speeds in wheel coordinates)
    body_coordinates: bool  # T = I for every robot: q = η, and the vector field skips the maps
    f_threshold: float
    rho_mode: int  # RHO_LEADER (the paper), RHO_FORWARDED or RHO_MINIMUM (core.layout)
    ops: np.ndarray  # signal programs: v_r, ω_r, p (see reference.py)
    consts: np.ndarray
    start: np.ndarray
    breaks: np.ndarray
    coeffs: np.ndarray
    stack: np.ndarray  # workspace of the signal evaluator


class ReferenceSignals(NamedTuple):
    """The reference's signals at one time: ``v_r, ω_r`` of (4) and the excitation ``p`` of (10),
    each with its rate."""

    v: float
    v_dot: float
    omega: float
    omega_dot: float
    p: float
    p_dot: float


@jit(inline=True)
def law_settings(fleet: FleetArrays) -> LawSettings:
    """What every robot of ``fleet`` shares in :func:`~leaderfollower.core.law.robot_law`."""
    return LawSettings(fleet.rho_mode, fleet.f_threshold, fleet.body_coordinates)


@jit(inline=True)
def robot_constants(fleet: FleetArrays, i: int, params: np.ndarray) -> RobotConstants:
    """Robot ``i``'s constants with the parameters ``params[i]``: the true ones (``fleet.params``)
    in the model and its plant, the nominal ones a sampled robot's laws believe."""
    g, to_q, to_body = fleet.gains[i], fleet.velocity_map_inverse[i], fleet.velocity_map[i]
    return RobotConstants(
        fleet.offsets[i, 0], fleet.offsets[i, 1], g[0], g[1], g[2], g[3], g[4],
        params[i, 0], params[i, 1], params[i, 2],
        (to_q[0, 0], to_q[0, 1], to_q[1, 0], to_q[1, 1]), (to_body[0, 0], to_body[0, 1], to_body[1, 0], to_body[1, 1]),
    )  # fmt: skip


@jit(inline=True)
def follower_state(controller: int, y: np.ndarray, base: int) -> Follower:
    """The :class:`~leaderfollower.core.law.Follower` of the robot whose block starts at ``base``
    (what its controller's block holds; zeros for the rest)."""
    if controller == KINEMATIC:
        return Follower(y[base + X], y[base + Y], y[base + THETA], 0.0, 0.0, y[base + RHO_KINEMATIC], 0.0, 0.0, 0.0)
    if controller == DYNAMIC:
        return Follower(y[base + X], y[base + Y], y[base + THETA], y[base + V], y[base + OMEGA], y[base + RHO],
                        0.0, 0.0, 0.0)  # fmt: skip
    h = base + THETA_HAT
    return Follower(
        y[base + X], y[base + Y], y[base + THETA], y[base + V], y[base + OMEGA], y[base + RHO], y[h], y[h + 1], y[h + 2]
    )


@jit(inline=True)
def fleet_walk(
    controller: int, reference: ReferenceSignals, y: np.ndarray, fleet: FleetArrays, dy: np.ndarray, signals
) -> None:
    """Write ``ẏ`` of the whole fleet into ``dy`` and each robot's signals into ``signals`` (N, 21),
    the reference's signals being given: the walk of the formation tree, leaders first."""
    dy[0], dy[1], dy[2] = model.unicycle_rates(y[2], reference.v, reference.omega)
    excitation = Excitation(reference.v, reference.omega, reference.p, reference.p_dot)
    settings = law_settings(fleet)
    stride = _STRIDES[controller]
    for i in fleet.order:
        base = REFERENCE_SIZE + i * stride
        parent = fleet.parents[i]
        if parent < 0:
            leader = Leader(y[0], y[1], y[2], reference.v, reference.omega, reference.v_dot, reference.omega_dot)
        else:
            lb = REFERENCE_SIZE + parent * stride
            row = signals[parent]
            leader = Leader(y[lb + X], y[lb + Y], y[lb + THETA], row[ETA], row[ETA + 1], row[ACCEL], row[ACCEL + 1])
        robot = robot_constants(fleet, i, fleet.params)
        own = follower_state(controller, y, base)
        law = robot_law(controller, settings, own, leader, excitation, robot)
        dy[base + X], dy[base + Y], dy[base + THETA] = model.unicycle_rates(own.theta, law.v, law.omega)
        if controller == KINEMATIC:
            a_v, a_w = law.v_star_dot, law.omega_star_dot
            dy[base + RHO_KINEMATIC] = law.rho_dot
        else:
            a_v, a_w = plant_acceleration(robot, settings.body, law.v, law.omega, law.u1, law.u2)
            dy[base + V], dy[base + OMEGA], dy[base + RHO] = a_v, a_w, law.rho_dot
        if controller == ADAPTIVE:
            h = base + THETA_HAT
            dy[h], dy[h + 1], dy[h + 2] = law.m1_hat_dot, law.m2_hat_dot, law.c_hat_dot
        tau1, tau2 = model.wheel_torques(fleet.b_inverse[i], law.u1, law.u2)

        row = signals[i]
        row[E], row[E + 1], row[E + 2] = law.e_theta, law.e_x, law.e_y
        row[E_DOT], row[E_DOT + 1], row[E_DOT + 2] = law.e_theta_dot, law.e_x_dot, law.e_y_dot
        row[ETA], row[ETA + 1] = law.v, law.omega
        row[ETA_STAR], row[ETA_STAR + 1] = law.v_star, law.omega_star
        row[ETA_STAR_DOT], row[ETA_STAR_DOT + 1] = law.v_star_dot, law.omega_star_dot
        row[ETA_TILDE], row[ETA_TILDE + 1] = law.v_tilde, law.omega_tilde
        row[U], row[U + 1] = law.u1, law.u2
        row[TAU], row[TAU + 1] = tau1, tau2
        row[ACCEL], row[ACCEL + 1] = a_v, a_w
        row[RHO_DOT] = law.rho_dot


@jit(inline=True)
def plant_walk(
    controller: int, reference: ReferenceSignals, y: np.ndarray, fleet: FleetArrays, dy: np.ndarray, held
) -> None:
    """Write ``ẏ`` of the sampled loop's plant (``core.layout.PLANT_FIELDS``) into ``dy``: the
    reference vehicle (4) and every robot's (1)-(3) with its true parameters under the held force
    ``held[i]`` (``u = B τ``). A kinematic robot's ``v, ω`` are its held velocity command: constant."""
    dy[0], dy[1], dy[2] = model.unicycle_rates(y[2], reference.v, reference.omega)
    body = fleet.body_coordinates
    for i in range(fleet.parents.size):
        b = REFERENCE_SIZE + PLANT_STRIDE * i
        v, w = y[b + 3], y[b + 4]
        dy[b], dy[b + 1], dy[b + 2] = model.unicycle_rates(y[b + 2], v, w)
        if controller == KINEMATIC:
            dy[b + 3] = dy[b + 4] = 0.0
        else:
            dy[b + 3], dy[b + 4] = plant_acceleration(
                robot_constants(fleet, i, fleet.params), body, v, w, held[i, 0], held[i, 1]
            )


@jit(inline=True)
def reference_at(column: int, reference: np.ndarray, width) -> ReferenceSignals:
    """The reference's signals of column ``column`` of a :func:`reference_columns` table."""
    o, row = uint64(column), uint64(width)
    return ReferenceSignals(
        reference[o], reference[row + o], reference[uint64(2) * row + o], reference[uint64(3) * row + o],
        reference[uint64(4) * row + o], reference[uint64(5) * row + o],
    )  # fmt: skip


@jit
def reference_columns(fleet: FleetArrays, t: np.ndarray, count: int, width, stack, known, out) -> None:
    """The reference's signals at the times ``t[:count]`` in one pass of the signal interpreter
    (:func:`leaderfollower.signals.columns.eval_signal_columns`): v_r, v̇_r, ω_r, ω̇_r, p, ṗ in rows
    0-5 of the flat table ``out``, whose rows are ``width`` long; ``stack`` (2 depth x width) and
    ``known`` (3 depth) are workspaces. A DOP853 attempt knows the times of its stages before it
    evaluates them: one pass for all of them costs a fraction of one per stage."""
    ops, consts, start, breaks, coeffs = fleet.ops, fleet.consts, fleet.start, fleet.breaks, fleet.coeffs
    row = uint64(width)  # unsigned: the interpreter's loops index with unsigned offsets
    for p in range(len(REFERENCE_PROGRAMS)):
        eval_signal_columns(
            ops, consts, start, REFERENCE_PROGRAMS[p], t, 0, count, breaks, coeffs, stack, known, out, 2 * p,
            2 * p + 1, row,
        )  # fmt: skip


BATCH = 64
"""Times whose reference signals :func:`signals_along` computes in one pass."""


@jit(inline=True)
def walk_along(controller: int, times: np.ndarray, states: np.ndarray, fleet: FleetArrays, rates, out) -> None:
    """The vector field at each sample: its rates into ``rates`` (T, n) and the per-robot signal
    table into ``out`` (T, N, 21)."""
    depth = max(fleet.stack.shape[0], 1)
    stack, known = np.empty(2 * depth * BATCH), np.empty(3 * depth)
    table = np.empty(REFERENCE_ROWS * BATCH)
    for first in range(0, times.size, BATCH):
        count = min(BATCH, times.size - first)
        reference_columns(fleet, times[first:], count, BATCH, stack, known, table)
        for k in range(count):
            fleet_walk(controller, reference_at(k, table, BATCH), states[first + k], fleet, rates[first + k],
                       out[first + k])  # fmt: skip


@jit
def _walk_kinematic(times, states, fleet, rates, out) -> None:
    walk_along(KINEMATIC, times, states, fleet, rates, out)


@jit
def _walk_dynamic(times, states, fleet, rates, out) -> None:
    walk_along(DYNAMIC, times, states, fleet, rates, out)


@jit
def _walk_adaptive(times, states, fleet, rates, out) -> None:
    walk_along(ADAPTIVE, times, states, fleet, rates, out)


_WALKS = {KINEMATIC: _walk_kinematic, DYNAMIC: _walk_dynamic, ADAPTIVE: _walk_adaptive}


def rates_along(times: np.ndarray, states: np.ndarray, fleet: FleetArrays) -> tuple[np.ndarray, np.ndarray]:
    """``ẏ`` (T, n) and the per-robot signal table (T, N, 21) at each sample ``(times[k], states[k])``."""
    times = np.ascontiguousarray(times, dtype=float).reshape(-1)
    states = np.ascontiguousarray(states, dtype=float).reshape(times.size, -1)
    rates = np.empty_like(states)
    out = np.empty((times.size, fleet.parents.size, SIGNAL_COLUMNS))
    if times.size:
        _WALKS[fleet.controller](times, states, fleet, rates, out)
    return rates, out


def signals_along(times: np.ndarray, states: np.ndarray, fleet: FleetArrays) -> np.ndarray:
    """The per-robot signal table at each sample: shape (T, N, 21)."""
    return rates_along(times, states, fleet)[1]


def fleet_rhs(t: float, y: np.ndarray, fleet: FleetArrays, dy: np.ndarray, signals: np.ndarray) -> None:
    """Write ``ẏ`` of the whole fleet at ``(t, y)`` into ``dy`` and each robot's signals into
    ``signals`` (N, 21): the vector field for Python callers."""
    rates, table = rates_along(np.array([float(t)]), np.asarray(y, dtype=float)[None, :], fleet)
    dy[:] = rates[0]
    signals[:] = table[0]


def vector_field(fleet: FleetArrays, size: int):
    """``f(t, y) -> ẏ`` as a plain Python callable (for SciPy's solvers and for tests)."""

    def f(t: float, y: np.ndarray) -> np.ndarray:
        rates, _ = rates_along(np.array([float(t)]), np.asarray(y, dtype=float)[None, :], fleet)
        return rates[0]

    return f
