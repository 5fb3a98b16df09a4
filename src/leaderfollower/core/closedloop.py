"""The fleet's closed-loop vector field: every robot's model (1)-(3) under the control laws.

The scenario is turned once into flat arrays (:class:`FleetArrays`); the compiled function
:func:`fleet_rhs` then walks the formation tree in topological order, so that each follower sees
its leader's actual velocity and acceleration, at a cost linear in the number of robots. The same
walk fills a table of per-robot signals (errors, virtual controls, torques) that is used both to
pass leaders' quantities down the tree and to report them.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, uint64

from leaderfollower.core import control, model
from leaderfollower.core.layout import (
    ADAPTIVE,
    KINEMATIC,
    OMEGA,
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
from leaderfollower.signals.expressions import eval_signal
from leaderfollower.signals.reference import SIGNAL_OMEGA, SIGNAL_P, SIGNAL_V

REFERENCE_PROGRAMS = (SIGNAL_V, SIGNAL_OMEGA, SIGNAL_P)
"""The reference's programs in the order of :func:`reference_columns`'s rows: v_r, ω_r, p."""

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
# path that may raise, which keeps Numba from pruning reference counting in fleet_rhs.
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


@njit(cache=True, nogil=True, error_model="numpy")
def fleet_rhs(t: float, y: np.ndarray, fleet: FleetArrays, dy: np.ndarray, signals: np.ndarray) -> None:
    """Write ``ẏ`` of the whole fleet into ``dy`` and each robot's signals into ``signals`` (N, 21)."""
    ops, consts, start, stack = fleet.ops, fleet.consts, fleet.start, fleet.stack
    breaks, coeffs = fleet.breaks, fleet.coeffs
    v_r, v_r_dot = eval_signal(ops, consts, start, SIGNAL_V, t, breaks, coeffs, stack)
    w_r, w_r_dot = eval_signal(ops, consts, start, SIGNAL_OMEGA, t, breaks, coeffs, stack)
    p, p_dot = eval_signal(ops, consts, start, SIGNAL_P, t, breaks, coeffs, stack)
    fleet_rhs_given(v_r, v_r_dot, w_r, w_r_dot, p, p_dot, y, fleet, dy, signals)


@njit(cache=True, nogil=True, error_model="numpy")
def reference_columns(fleet: FleetArrays, t: np.ndarray, count: int, width, stack, known, out) -> None:
    """The reference's signals at the times ``t[:count]`` in one pass of the signal interpreter
    (:func:`leaderfollower.signals.columns.eval_signal_columns`, eval_signal's arithmetic):
    v_r, v̇_r, ω_r, ω̇_r, p, ṗ in rows 0-5 of the flat table ``out``, whose rows are ``width``
    long; ``stack`` (2 depth x width) and ``known`` (3 depth) are workspaces. A DOP853 attempt
    knows the times of its stages before it evaluates them: one pass for all of them costs a
    fraction of one per stage (:func:`fleet_rhs_at`)."""
    ops, consts, start, breaks, coeffs = fleet.ops, fleet.consts, fleet.start, fleet.breaks, fleet.coeffs
    row = uint64(width)  # unsigned: the interpreter's loops index with unsigned offsets
    for p in range(len(REFERENCE_PROGRAMS)):
        eval_signal_columns(
            ops, consts, start, REFERENCE_PROGRAMS[p], t, 0, count, breaks, coeffs, stack, known, out, 2 * p,
            2 * p + 1, row,
        )  # fmt: skip


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def fleet_rhs_at(column: int, reference: np.ndarray, width, y, fleet: FleetArrays, dy, signals) -> None:
    """:func:`fleet_rhs` at the time of column ``column`` of a :func:`reference_columns` table."""
    o, row = uint64(column), uint64(width)
    fleet_rhs_given(
        reference[o], reference[row + o], reference[uint64(2) * row + o], reference[uint64(3) * row + o],
        reference[uint64(4) * row + o], reference[uint64(5) * row + o], y, fleet, dy, signals,
    )  # fmt: skip


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def fleet_rhs_given(
    v_r: float, v_r_dot: float, w_r: float, w_r_dot: float, p: float, p_dot: float, y, fleet: FleetArrays, dy, signals
) -> None:
    """:func:`fleet_rhs` with the reference's signals given: v_r, ω_r, p and their rates."""
    dy[0], dy[1], dy[2] = model.unicycle_rates(y[2], v_r, w_r)

    controller = fleet.controller
    stride = _STRIDES[controller]
    for i in fleet.order:
        base = REFERENCE_SIZE + i * stride
        leader = fleet.parents[i]
        if leader < 0:
            x_l, y_l, th_l = y[0], y[1], y[2]
            v_l, w_l, v_l_dot, w_l_dot = v_r, w_r, v_r_dot, w_r_dot
        else:
            lb = REFERENCE_SIZE + leader * stride
            x_l, y_l, th_l = y[lb + X], y[lb + Y], y[lb + THETA]
            v_l, w_l = signals[leader, ETA], signals[leader, ETA + 1]
            v_l_dot, w_l_dot = signals[leader, ACCEL], signals[leader, ACCEL + 1]
        gains = fleet.gains[i]
        kx, ky, kth, kd, gamma = gains[0], gains[1], gains[2], gains[3], gains[4]
        theta = y[base + THETA]
        rho = y[base + (RHO_KINEMATIC if controller == KINEMATIC else RHO)]

        e_th, e_x, e_y = control.formation_error(
            y[base + X], y[base + Y], theta, x_l, y_l, th_l, fleet.offsets[i, 0], fleet.offsets[i, 1]
        )
        v_s, w_s = control.virtual_control(e_th, e_x, e_y, v_l, w_l, rho, p, kx, ky, kth)
        if controller == KINEMATIC:
            v, w = v_s, w_s
        else:
            v, w = y[base + V], y[base + OMEGA]
        ed_th, ed_x, ed_y = control.error_rates(e_th, e_x, e_y, v, w, v_l, w_l)
        rho_dot = -control.rho_gain(fleet.rho_mode, v_l, w_l, v_r, w_r, fleet.f_threshold) * rho
        vd_s, wd_s = control.virtual_control_rate(
            e_th, e_x, e_y, ed_th, ed_x, ed_y, v_l, w_l, v_l_dot, w_l_dot, rho, rho_dot, p, p_dot, kx, ky, kth
        )
        v_t, w_t = v - v_s, w - w_s
        m1, m2, c = fleet.params[i, 0], fleet.params[i, 1], fleet.params[i, 2]

        dy[base + X], dy[base + Y], dy[base + THETA] = model.unicycle_rates(theta, v, w)
        if controller == KINEMATIC:
            u1 = u2 = 0.0
            a_v, a_w = vd_s, wd_s
            dy[base + RHO_KINEMATIC] = rho_dot
        else:
            # (22)-(24) and (2) act on the generalised velocity q = T⁻¹ η: η itself in the paper's
            # reading (T = I: the maps would multiply by 1 and add 0, the same numbers; skipped,
            # about 4 % of an attempt), the wheel speeds in wheel coordinates (core.physical).
            to_q = fleet.velocity_map_inverse[i]
            if fleet.body_coordinates:
                qs1, qs2, qds1, qds2, qt1, qt2 = v_s, w_s, vd_s, wd_s, v_t, w_t
            else:
                qs1, qs2 = model.map_pair(to_q, v_s, w_s)
                qds1, qds2 = model.map_pair(to_q, vd_s, wd_s)
                qt1, qt2 = model.map_pair(to_q, v_t, w_t)
            if controller == ADAPTIVE:
                h = base + THETA_HAT
                u1, u2, dm1, dm2, dc = control.adaptive_control(
                    y[h], y[h + 1], y[h + 2], w, qs1, qs2, qds1, qds2, qt1, qt2, kd, gamma
                )
                dy[h], dy[h + 1], dy[h + 2] = dm1, dm2, dc
            else:
                u1, u2 = control.known_parameter_control(m1, m2, c, w, qs1, qs2, qds1, qds2, qt1, qt2, kd)
            if fleet.body_coordinates:
                a_v, a_w = model.generalised_acceleration(m1, m2, c, w, v, w, u1, u2)
            else:
                a_v, a_w = model.acceleration(m1, m2, c, v, w, u1, u2, fleet.velocity_map[i], to_q)
            dy[base + V], dy[base + OMEGA], dy[base + RHO] = a_v, a_w, rho_dot
        tau1, tau2 = model.wheel_torques(fleet.b_inverse[i], u1, u2)

        row = signals[i]
        row[E], row[E + 1], row[E + 2] = e_th, e_x, e_y
        row[E_DOT], row[E_DOT + 1], row[E_DOT + 2] = ed_th, ed_x, ed_y
        row[ETA], row[ETA + 1] = v, w
        row[ETA_STAR], row[ETA_STAR + 1] = v_s, w_s
        row[ETA_STAR_DOT], row[ETA_STAR_DOT + 1] = vd_s, wd_s
        row[ETA_TILDE], row[ETA_TILDE + 1] = v_t, w_t
        row[U], row[U + 1] = u1, u2
        row[TAU], row[TAU + 1] = tau1, tau2
        row[ACCEL], row[ACCEL + 1] = a_v, a_w
        row[RHO_DOT] = rho_dot


@njit(cache=True, nogil=True, error_model="numpy")
def signals_along(times: np.ndarray, states: np.ndarray, fleet: FleetArrays) -> np.ndarray:
    """The per-robot signal table at each sample: shape (T, N, 21)."""
    n_robots = fleet.parents.size
    out = np.empty((times.size, n_robots, SIGNAL_COLUMNS))
    dy = np.empty(states.shape[1])
    for k in range(times.size):
        fleet_rhs(times[k], states[k], fleet, dy, out[k])
    return out


def vector_field(fleet: FleetArrays, size: int):
    """``f(t, y) -> ẏ`` as a plain Python callable (for SciPy's solvers and for tests)."""
    signals = np.empty((fleet.parents.size, SIGNAL_COLUMNS))

    def f(t: float, y: np.ndarray) -> np.ndarray:
        dy = np.empty(size)
        fleet_rhs(float(t), np.ascontiguousarray(y, dtype=float), fleet, dy, signals)
        return dy

    return f
