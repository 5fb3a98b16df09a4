"""The fleet's vector field in SIMD lanes: many runs' states side by side, one pass for all.

Each robot's lanes call :func:`leaderfollower.core.law.robot_law`, the closed loop every engine
calls, on numbers gathered from the lane tables: the loop over the lanes has no calls and no
branches once inlined (the law is branch-free: selects between finite values), so LLVM turns it
into vector instructions, and each lane computes what the scalar engine computes for its run, to
the last bit. The controller is a constant of the compiled code, as in the scalar engine.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import uint64

from leaderfollower._jit import jit
from leaderfollower.core.closedloop import REFERENCE_PROGRAMS, FleetArrays, reference_columns
from leaderfollower.core.control import formation_error
from leaderfollower.core.law import (
    Excitation,
    Follower,
    LawSettings,
    Leader,
    RobotConstants,
    plant_acceleration,
    robot_law,
)
from leaderfollower.core.layout import ADAPTIVE, DYNAMIC, KINEMATIC, REFERENCE_SIZE, RHO_KINEMATIC
from leaderfollower.core.model import unicycle_rates, wheel_torques
from leaderfollower.engine.lanes.layout import (
    LANES,
    SIG_AV,
    SIG_AW,
    SIG_P,
    SIG_ROWS,
    SIG_V,
    SIG_W,
    STRIDES,
    row,
    rows,
    wide,
)
from leaderfollower.engine.stepping import N_STAGES
from leaderfollower.signals.columns import eval_signal_columns

# A robot's lanes go through a scratch table: inputs gathered from the state and the leader's
# signals, then one loop that reads and writes nothing else (constant rows of one array: no
# runtime alias checks, which LLVM would otherwise need by the dozen and refuse), then a scatter.
_P, _P_DOT, _V_L, _W_L, _V_L_DOT, _W_L_DOT, _X_L, _Y_L, _TH_L, _X, _Y, _TH, _RHO, _V, _W, _M1, _M2, _C = rows(0, 18)
(
    _D_X, _D_Y, _D_TH, _D_V, _D_W, _D_RHO, _D_M1, _D_M2, _D_C,
    _S_V, _S_W, _S_AV, _S_AW, _S_ETH, _S_EX, _S_EY, _S_TAU1, _S_TAU2,
) = rows(18, 18)  # fmt: skip
_V_R, _W_R = rows(36, 2)
SCRATCH_ROWS = 38
# Offsets of the rows of a robot's state block and of a signal block.
_B_X, _B_Y, _B_TH, _B_V, _B_W, _B_RHO, _B_M1, _B_M2, _B_C = rows(0, 9)
_B_RHO_KIN = np.uint64(RHO_KINEMATIC * LANES)
_G_V, _G_W, _G_AV, _G_AW, _G_ETH, _G_EX, _G_EY, _G_TAU1, _G_TAU2, _G_P, _G_P_DOT = rows(0, SIG_ROWS)


class RobotArrays(NamedTuple):
    """What a robot's lane loop reads of the fleet: passing these, not the whole FleetArrays
    (14 arrays and 3 numbers, some 120 machine words), to each robot's call."""

    parents: np.ndarray
    offsets: np.ndarray
    gains: np.ndarray
    params: np.ndarray
    b_inverse: np.ndarray
    velocity_map: np.ndarray
    velocity_map_inverse: np.ndarray
    settings: LawSettings


@jit(inline=True)
def robot_arrays(fleet: FleetArrays) -> RobotArrays:
    """The :class:`RobotArrays` of ``fleet``."""
    return RobotArrays(
        fleet.parents, fleet.offsets, fleet.gains, fleet.params, fleet.b_inverse, fleet.velocity_map,
        fleet.velocity_map_inverse, LawSettings(fleet.rho_mode, fleet.f_threshold, fleet.body_coordinates),
    )  # fmt: skip


@jit(inline=True)
def robot_lanes(controller, robot: RobotArrays, i, lo, hi, y, y_row, dy, dy_row, sig, scr) -> None:
    """Robot ``i``'s rates and signals in lanes ``lo .. hi-1`` (its leader's are already in ``sig``):
    a gather from the lane tables, :func:`~leaderfollower.core.law.robot_law` and the plant
    (1)-(3) on the scratch table alone, then a scatter."""
    stride = STRIDES[controller]
    base = REFERENCE_SIZE + i * stride
    leader = robot.parents[i]
    n_robots = robot.parents.size
    o_own = row(y_row + base)
    o_pose = row(y_row + (0 if leader < 0 else REFERENCE_SIZE + leader * stride))  # reference: rows 0..2
    o_lead = row((n_robots if leader < 0 else leader) * SIG_ROWS)
    o_ref = row(n_robots * SIG_ROWS)
    o_rate = row(dy_row + base)
    o_sig = row(i * SIG_ROWS)
    o_rho = _B_RHO_KIN if controller == KINEMATIC else _B_RHO
    g, to_q, to_body = robot.gains[i], robot.velocity_map_inverse[i], robot.velocity_map[i]
    constants = RobotConstants(
        robot.offsets[i, 0], robot.offsets[i, 1], g[0], g[1], g[2], g[3], g[4],
        robot.params[i, 0], robot.params[i, 1], robot.params[i, 2],
        (to_q[0, 0], to_q[0, 1], to_q[1, 0], to_q[1, 1]), (to_body[0, 0], to_body[0, 1], to_body[1, 0], to_body[1, 1]),
    )  # fmt: skip
    b_inverse = robot.b_inverse[i]
    settings = robot.settings
    for k in range(uint64(lo), uint64(hi)):  # gather
        scr[_P + k] = sig[o_ref + _G_P + k]
        scr[_P_DOT + k] = sig[o_ref + _G_P_DOT + k]
        scr[_V_R + k] = sig[o_ref + _G_V + k]
        scr[_W_R + k] = sig[o_ref + _G_W + k]
        scr[_V_L + k] = sig[o_lead + _G_V + k]
        scr[_W_L + k] = sig[o_lead + _G_W + k]
        scr[_V_L_DOT + k] = sig[o_lead + _G_AV + k]
        scr[_W_L_DOT + k] = sig[o_lead + _G_AW + k]
        scr[_X_L + k] = y[o_pose + _B_X + k]
        scr[_Y_L + k] = y[o_pose + _B_Y + k]
        scr[_TH_L + k] = y[o_pose + _B_TH + k]
        scr[_X + k] = y[o_own + _B_X + k]
        scr[_Y + k] = y[o_own + _B_Y + k]
        scr[_TH + k] = y[o_own + _B_TH + k]
        scr[_RHO + k] = y[o_own + o_rho + k]
        if controller != KINEMATIC:
            scr[_V + k] = y[o_own + _B_V + k]
            scr[_W + k] = y[o_own + _B_W + k]
        if controller == ADAPTIVE:
            scr[_M1 + k] = y[o_own + _B_M1 + k]
            scr[_M2 + k] = y[o_own + _B_M2 + k]
            scr[_C + k] = y[o_own + _B_C + k]
    for k in range(uint64(lo), uint64(hi)):  # the closed loop, on the scratch table alone
        has_velocity, adaptive = controller != KINEMATIC, controller == ADAPTIVE
        own = Follower(
            scr[_X + k], scr[_Y + k], scr[_TH + k], scr[_V + k] if has_velocity else 0.0,
            scr[_W + k] if has_velocity else 0.0, scr[_RHO + k], scr[_M1 + k] if adaptive else 0.0,
            scr[_M2 + k] if adaptive else 0.0, scr[_C + k] if adaptive else 0.0,
        )  # fmt: skip
        lead = Leader(
            scr[_X_L + k], scr[_Y_L + k], scr[_TH_L + k], scr[_V_L + k], scr[_W_L + k], scr[_V_L_DOT + k],
            scr[_W_L_DOT + k],
        )  # fmt: skip
        excitation = Excitation(scr[_V_R + k], scr[_W_R + k], scr[_P + k], scr[_P_DOT + k])
        law = robot_law(controller, settings, own, lead, excitation, constants)
        d_x, d_y, d_th = unicycle_rates(own.theta, law.v, law.omega)  # (1)
        scr[_D_X + k] = d_x
        scr[_D_Y + k] = d_y
        scr[_D_TH + k] = d_th
        scr[_D_RHO + k] = law.rho_dot
        if controller == KINEMATIC:
            a_v, a_w = law.v_star_dot, law.omega_star_dot
        else:
            a_v, a_w = plant_acceleration(constants, settings.body, law.v, law.omega, law.u1, law.u2)  # (2)
            scr[_D_V + k] = a_v
            scr[_D_W + k] = a_w
        if controller == ADAPTIVE:
            scr[_D_M1 + k] = law.m1_hat_dot
            scr[_D_M2 + k] = law.m2_hat_dot
            scr[_D_C + k] = law.c_hat_dot
        tau1, tau2 = wheel_torques(b_inverse, law.u1, law.u2)  # (3): τ = B⁻¹ u
        scr[_S_V + k] = law.v
        scr[_S_W + k] = law.omega
        scr[_S_AV + k] = a_v
        scr[_S_AW + k] = a_w
        scr[_S_ETH + k] = law.e_theta
        scr[_S_EX + k] = law.e_x
        scr[_S_EY + k] = law.e_y
        scr[_S_TAU1 + k] = tau1
        scr[_S_TAU2 + k] = tau2
    for k in range(uint64(lo), uint64(hi)):  # scatter
        dy[o_rate + _B_X + k] = scr[_D_X + k]
        dy[o_rate + _B_Y + k] = scr[_D_Y + k]
        dy[o_rate + _B_TH + k] = scr[_D_TH + k]
        dy[o_rate + o_rho + k] = scr[_D_RHO + k]
        if controller != KINEMATIC:
            dy[o_rate + _B_V + k] = scr[_D_V + k]
            dy[o_rate + _B_W + k] = scr[_D_W + k]
        if controller == ADAPTIVE:
            dy[o_rate + _B_M1 + k] = scr[_D_M1 + k]
            dy[o_rate + _B_M2 + k] = scr[_D_M2 + k]
            dy[o_rate + _B_C + k] = scr[_D_C + k]
        sig[o_sig + _G_V + k] = scr[_S_V + k]
        sig[o_sig + _G_W + k] = scr[_S_W + k]
        sig[o_sig + _G_AV + k] = scr[_S_AV + k]
        sig[o_sig + _G_AW + k] = scr[_S_AW + k]
        sig[o_sig + _G_ETH + k] = scr[_S_ETH + k]
        sig[o_sig + _G_EX + k] = scr[_S_EX + k]
        sig[o_sig + _G_EY + k] = scr[_S_EY + k]
        sig[o_sig + _G_TAU1 + k] = scr[_S_TAU1 + k]
        sig[o_sig + _G_TAU2 + k] = scr[_S_TAU2 + k]


@jit(specialise=True)
def _kinematic_lanes(robot, i, lo, hi, y, y_row, dy, dy_row, sig, scr) -> None:
    robot_lanes(KINEMATIC, robot, i, lo, hi, y, y_row, dy, dy_row, sig, scr)


@jit(specialise=True)
def _dynamic_lanes(robot, i, lo, hi, y, y_row, dy, dy_row, sig, scr) -> None:
    robot_lanes(DYNAMIC, robot, i, lo, hi, y, y_row, dy, dy_row, sig, scr)


@jit(specialise=True)
def _adaptive_lanes(robot, i, lo, hi, y, y_row, dy, dy_row, sig, scr) -> None:
    robot_lanes(ADAPTIVE, robot, i, lo, hi, y, y_row, dy, dy_row, sig, scr)


# Each robot's lanes are a function of their own (one per controller), called once per robot and
# evaluation: with all of them inlined into one, the kernel took minutes to compile. The small
# functions around them are inlined at Numba's level (no entry and return of their own, so no
# reference counting of their array arguments).


@jit(specialise=True)
def errors_lanes(fleet: FleetArrays, y, sig, lo: int, hi: int) -> None:
    """Only the formation errors (5) of every robot, and zero torques, into ``sig``: what the
    outcomes read of the kinematic loop (its ``τ`` is 0), by the closed loop's own function."""
    stride = STRIDES[fleet.controller]
    for i in fleet.order:
        leader = fleet.parents[i]
        o_own = row(REFERENCE_SIZE + i * stride)
        o_pose = row(0 if leader < 0 else REFERENCE_SIZE + leader * stride)
        o_sig = row(i * SIG_ROWS)
        d_x, d_y = fleet.offsets[i, 0], fleet.offsets[i, 1]
        for k in range(uint64(lo), uint64(hi)):
            e_th, e_x, e_y = formation_error(
                y[o_own + _B_X + k], y[o_own + _B_Y + k], y[o_own + _B_TH + k],
                y[o_pose + _B_X + k], y[o_pose + _B_Y + k], y[o_pose + _B_TH + k], d_x, d_y,
            )  # fmt: skip
            sig[o_sig + _G_ETH + k] = e_th
            sig[o_sig + _G_EX + k] = e_x
            sig[o_sig + _G_EY + k] = e_y
            sig[o_sig + _G_TAU1 + k] = 0.0
            sig[o_sig + _G_TAU2 + k] = 0.0


# The reference's signals, in the order of reference_columns' programs (v_r, ω_r, p): each
# program's value and rate go to these rows of the lanes' signal table (the reference's block),
# and to rows 2 p and 2 p + 1 of a reference table (reference_table).
_PROGRAMS = tuple(zip(REFERENCE_PROGRAMS, (SIG_V, SIG_W, SIG_P), (SIG_AV, SIG_AW, SIG_P + 1), strict=True))

TABLE_STAGES = N_STAGES
"""Evaluations whose reference signals one interpreter pass computes: stages 1 .. 11 of an attempt
and the 13th, at its end (see :func:`reference_table`)."""
TABLE_WIDTH = TABLE_STAGES * LANES


@jit(inline=True)
def lanes_rhs(
    controller, fleet: FleetArrays, t, y, y_row: int, dy, dy_row: int, sig, scr, stack, known, lo: int, hi: int
) -> None:
    """``ẏ`` of lanes ``lo .. hi-1``, each lane at its own time ``t[k]``.

    The state is rows ``y_row ...`` of the flat lane table ``y``, and ``ẏ`` goes to rows
    ``dy_row ...`` of ``dy``. Fills ``sig`` ((N + 1) * SIG_ROWS rows) with every robot's signals
    and the reference's; ``scr`` (SCRATCH_ROWS rows), ``stack`` and ``known`` (3 * depth) are
    workspaces.
    """
    ops, consts, start, breaks, coeffs = fleet.ops, fleet.consts, fleet.start, fleet.breaks, fleet.coeffs
    ref = fleet.parents.size * SIG_ROWS
    for index, value, rate in _PROGRAMS:
        eval_signal_columns(
            ops, consts, start, index, t, lo, hi, breaks, coeffs, stack, known, sig, ref + value, ref + rate,
            uint64(LANES),
        )  # fmt: skip
    fleet_lanes(controller, fleet, y, y_row, dy, dy_row, sig, scr, lo, hi)


@jit(specialise=True)
def reference_table(fleet: FleetArrays, t, columns: int, stack, known, table) -> None:
    """The reference's signals at the times ``t[:columns]`` (several evaluations of every lane,
    LANES columns each) into ``table`` (REFERENCE_ROWS rows of TABLE_WIDTH), for
    :func:`given_rhs`: one pass of the signal interpreter for all of an attempt's stages
    (:func:`leaderfollower.core.closedloop.reference_columns`)."""
    reference_columns(fleet, t, columns, uint64(TABLE_WIDTH), stack, known, table)


@jit(inline=True)
def given_rhs(
    controller, fleet, table, column: int, y, y_row: int, dy, dy_row: int, sig, scr, lo: int, hi: int
) -> None:
    """:func:`lanes_rhs` with the reference's signals taken from evaluation ``column`` of a
    :func:`reference_table`."""
    ref = fleet.parents.size * SIG_ROWS
    o_table = uint64(column * LANES)
    for p in range(len(_PROGRAMS)):
        o_value, o_rate = row(ref + _PROGRAMS[p][1]), row(ref + _PROGRAMS[p][2])
        t_value, t_rate = wide(2 * p, uint64(TABLE_WIDTH)) + o_table, wide(2 * p + 1, uint64(TABLE_WIDTH)) + o_table
        for k in range(uint64(lo), uint64(hi)):
            sig[o_value + k] = table[t_value + k]
            sig[o_rate + k] = table[t_rate + k]
    fleet_lanes(controller, fleet, y, y_row, dy, dy_row, sig, scr, lo, hi)


@jit(inline=True)
def fleet_lanes(controller, fleet, y, y_row: int, dy, dy_row: int, sig, scr, lo: int, hi: int) -> None:
    """The reference vehicle's and the robots' rates, the reference's signals being in ``sig``."""
    n_robots = fleet.parents.size
    o_ref, o_y, o_dy = row(n_robots * SIG_ROWS), row(y_row), row(dy_row)
    for k in range(uint64(lo), uint64(hi)):  # the reference vehicle (1)
        d_x, d_y, d_th = unicycle_rates(y[o_y + _B_TH + k], sig[o_ref + _G_V + k], sig[o_ref + _G_W + k])
        dy[o_dy + _B_X + k] = d_x
        dy[o_dy + _B_Y + k] = d_y
        dy[o_dy + _B_TH + k] = d_th
    robot = robot_arrays(fleet)
    for i in fleet.order:
        if controller == KINEMATIC:
            _kinematic_lanes(robot, i, lo, hi, y, y_row, dy, dy_row, sig, scr)
        elif controller == DYNAMIC:
            _dynamic_lanes(robot, i, lo, hi, y, y_row, dy, dy_row, sig, scr)
        else:
            _adaptive_lanes(robot, i, lo, hi, y, y_row, dy, dy_row, sig, scr)
