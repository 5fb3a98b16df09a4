"""The ensemble engine: many runs of one scenario side by side in SIMD lanes, each with its own steps.

A Monte-Carlo study is many independent integrations of the same vector field from different
initial states. :func:`integrate_runs` keeps ``LANES`` of them in flight: every state is stored
structure-of-arrays, ``(component, lane)`` with the lanes contiguous, so that one pass of the
vector field computes all lanes at once and LLVM turns the lane loop into vector instructions.

- **Each lane is its own DOP853.** All lanes compute the 12 stages of an *attempt* in lockstep;
  then every lane applies SciPy's error norm, accept/reject and step-size rule on its own (the
  rules of :mod:`leaderfollower.engine.dop853`), from its own initial step. Lanes are in lockstep
  in attempts, not in time: no run takes a step it would not take alone. The stage sums and
  error norms are those of OpenBLAS's ``dgemv`` and ``ddot`` to the last bit (:func:`_gemv_lanes`,
  :func:`_ddot_lanes`: their summation order, with fused multiply-adds), and the vector field is
  bit-equal to ``fleet_rhs`` (one ``sincos`` for both, :mod:`leaderfollower.signals.trig`), so
  every run takes exactly the accepted and rejected steps of dop853.integrate.
- **Refill and compaction.** A finished lane takes the next run from the queue that all threads
  of a study share (:class:`RunQueue`); when none is left, the last active lane moves into the
  gap, so the active lanes are always ``0 .. active-1`` and no lane computes while masked. The
  last few runs (``ALONE_BELOW``) finish in the scalar engine.
- **Branch-free vector field.** The paper's closed loop (:mod:`leaderfollower.core.closedloop`)
  written per lane: the series of ``sinc`` (10) near 0, the dead zone of ``F`` (12) and
  ``|e| = 0`` in ``d|e|/dt`` are selects between two finite values; ``sincos`` is branch-free
  arithmetic too, so the loop bodies have no calls and no branches.
- **Outcomes inside the loop.** The output times a step passed are queued in slots, LANES at a
  time: each slot's state is interpolated (DOP853's dense output), the vector field gives its
  errors and torques, and the final ``|e|``, settling time, peak ``|τ|`` and final ``|Θ̃|`` are
  accumulated exactly as :func:`leaderfollower.engine.results.outcome` computes them from stored
  samples; no trajectory is stored. A study's rows are the compiled engine's to the last bit.
  When only a few lanes of an attempt passed an output time (the adaptive loop's short steps),
  their steps wait in pending tables and get their dense output LANES at a time.

Compiled with ``cache=True``: later processes load the machine code (tests/test_ensemble.py
checks that the lane loop of the compiled kernel holds vector instructions).
"""

from __future__ import annotations

import platform
import threading
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from llvmlite import ir
from numba import int64, njit, types, uint64
from numba.core import cgutils
from numba.extending import intrinsic

from leaderfollower.core.closedloop import REFERENCE_PROGRAMS, FleetArrays, reference_columns
from leaderfollower.core.control import formation_error
from leaderfollower.core.layout import (
    ADAPTIVE,
    DYNAMIC,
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
from leaderfollower.engine._atomic import compare_exchange, load_acquire, publish, store_release
from leaderfollower.engine.dop853 import DIVERGED as DIVERGED
from leaderfollower.engine.dop853 import (
    E3,
    E5,
    ERROR_EXPONENT,
    FAILED,
    FINISHED,
    INTERPOLATOR_POWER,
    MAX_FACTOR,
    MIN_FACTOR,
    N_STAGES,
    N_STAGES_EXTENDED,
    SAFETY,
    TOO_MANY_STEPS,
    A,
    B,
    C,
    D,
    advance,
)
from leaderfollower.engine.results import SETTLE_TOLERANCE
from leaderfollower.scenario.types import Solver
from leaderfollower.signals.columns import eval_signal_columns
from leaderfollower.signals.trig import sincos


@intrinsic
def fma(typingctx, a, b, c):
    """``a * b + c`` rounded once (LLVM's ``llvm.fma.f64``, which vectorises to ``vfmadd``): the
    fused multiply-add of OpenBLAS's kernels, which Numba does not expose (no ``math.fma``)."""
    if not all(isinstance(arg, types.Float) for arg in (a, b, c)):
        return None
    signature = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, sig, args):
        double = ir.DoubleType()
        function = builder.module.declare_intrinsic("llvm.fma", [double], ir.FunctionType(double, [double] * 3))
        return builder.call(function, args)

    return signature, codegen


HAS_TIME_STAMPS = platform.machine().lower() in ("x86_64", "amd64")
"""Whether :func:`cycle_counter` reads a counter: x86-64's ``rdtsc`` works in user mode; the
cycle counters of other processors (AArch64's ``pmccntr_el0``) may trap there."""


@intrinsic
def cycle_counter(typingctx):
    """The processor's time-stamp counter (LLVM's ``llvm.readcyclecounter``; 0 where not
    HAS_TIME_STAMPS): when each run retires, so that a benchmark can tell how much of a study's
    wall time its last runs take. Timing only: no result depends on it."""

    def codegen(context, builder, sig, args):
        counter = ir.IntType(64)
        if not HAS_TIME_STAMPS:
            return ir.Constant(counter, 0)
        function = builder.module.declare_intrinsic("llvm.readcyclecounter", (), ir.FunctionType(counter, []))
        return builder.call(function, [])

    return types.int64(), codegen


@njit(cache=True, nogil=True)
def time_stamp() -> int:
    """The time-stamp counter now, in the units of :attr:`EnsembleRuns.retired_at`."""
    return cycle_counter()


def _without_meminfo(context, builder, value_type, value):
    """``value`` with every array in it (itself, or the members of a tuple) pointing at the same
    data through a null memory-info pointer: an array nobody counts references to."""
    if isinstance(value_type, types.Array):
        array = context.make_array(value_type)(context, builder, value=value)
        array.meminfo = cgutils.get_null_value(array.meminfo.type)
        array.parent = cgutils.get_null_value(array.parent.type)
        return array._getvalue()
    if isinstance(value_type, types.BaseTuple):
        for index, member_type in enumerate(value_type):
            member = builder.extract_value(value, index)
            value = builder.insert_value(value, _without_meminfo(context, builder, member_type, member), index)
    return value


@intrinsic
def borrowed(typingctx, value):
    """``value`` (an array, or a tuple holding arrays) as borrowed views of the same memory.

    Numba counts references with an atomic increment and decrement of each array argument of a
    function that calls another non-inlined one; its pruning pass leaves those, so every stage
    paid some 40 pairs (27 in lanes_rhs alone), on counters the threads share (measured: 29 % of
    the kinematic loop's time). A view without memory info makes them a null test. The caller
    must keep the owners alive while the views are in use (see :func:`integrate_runs`), and no
    view may escape.
    """

    def codegen(context, builder, signature, args):
        return _without_meminfo(context, builder, signature.args[0], args[0])

    return value(value), codegen


def _openblas_core() -> str:
    """The kernel set of SciPy's OpenBLAS on this machine ("SkylakeX", "Haswell", ...), "" if unknown."""
    import ctypes
    import glob
    import os

    import scipy

    for path in glob.glob(os.path.join(os.path.dirname(scipy.__file__), os.pardir, "scipy.libs", "*openblas*")):
        library = ctypes.CDLL(path)
        for name in ("scipy_openblas_get_corename", "openblas_get_corename", "scipy_openblas_get_corename64_"):
            function = getattr(library, name, None)
            if function is not None:
                function.restype = ctypes.c_char_p
                return function().decode()
    return ""


OPENBLAS_CORE = _openblas_core()
HASWELL_ORDER = OPENBLAS_CORE in ("Haswell", "Zen")
"""Whether SciPy's OpenBLAS runs its Haswell kernels (AVX2; also on Zen), whose ``dgemv`` and
``ddot`` sum in another order than the SkylakeX build's (both emulated, see :func:`_gemv_lanes`).
A compile-time constant of the kernels; Numba's cache is per CPU, and so is OpenBLAS's choice."""

LANES = 16
"""Runs integrated side by side by one thread (a compile-time constant of the kernels)."""

FULL_WIDTH = LANES
"""Lanes every pass of the vector field computes, however few are active (the others on stale
values, never read). LLVM compiles a lane loop to a vector body of several registers' width and
a scalar remainder: with 512-bit registers (AMD Zen 5) a pass over 8 or 12 lanes ran scalar code
and cost 1.6x one over all 16 (adaptive robot loop, 250-262 against 157-166 ns): the passes over
the active lanes rounded up to 4, as they were, made a draining batch's attempts (and the
adaptive loop's deferred samples) cost more than full ones."""

ALONE_BELOW = 5
"""When fewer lanes than this are left and no run waits, each goes to the hand-over pool, where
the first thread with empty lanes finishes it alone in the scalar engine, longest first
(:func:`leaderfollower.engine.dop853.advance`, the same steps): an attempt of the lane tables
costs about as much for a few lanes as for all of them: measured best at 4 or fewer (adaptive
study, 1.52x integrate against 1.13x at 2 or fewer and 1.52x at 8 or fewer; with one queue for
2 threads, 2 and 8 or fewer were within the VM's noise of it)."""

RUNNING = -1  # lane status while its run is under way (the others are dop853's codes)
NOT_STARTED = -2  # status of a run no lane took: its study stopped first

HANDED_OVER = -3  # lane status of a run put in the hand-over pool: another lane finishes it

# The run queue that the threads of one call share, an int64 array: the next run to take, how many
# runs' initial states are written (the count published by the thread that writes them), a stop
# flag, the lock of the hand-over pool and the runs in it; and each run's mark in ``ended``: 1 once
# its results are written, 2 once read.
Q_NEXT, Q_PUBLISHED, Q_STOP, Q_LOCK, Q_HANDED = 0, 1, 2, 3, 4
QUEUE_SIZE = 5
ENDED, HARVESTED = 1, 2

# Every lane array is flat: row r of a (rows, LANES) table holds elements r * LANES ... r * LANES +
# LANES - 1, and lane loops index it with unsigned integers. Both matter to LLVM: a signed index
# gets a wraparound select that hides the access pattern, and rows at a constant distance from
# one another form one group in its alias analysis, so the loops need few runtime checks.

# Rows per robot of the lanes' signal table: what followers read of their leader and what the
# outcomes read of every robot. The reference has the last block: v_r, ω_r, their rates, p, ṗ.
SIG_V, SIG_W, SIG_AV, SIG_AW, SIG_E, SIG_TAU, SIG_P = 0, 1, 2, 3, 4, 7, 9
SIG_ROWS = 11

_SERIES_BELOW = 2e-2  # as core.control.sinc: |s| under which φ and φ' use their Taylor series
_STRIDES = np.array(STRIDE)

# Outcome accumulators per robot (rows of ``acc``, robot-major) and the columns of the results.
OUT_FINAL_E, OUT_SETTLE, OUT_PEAK_TAU, OUT_THETA_TILDE = 0, 1, 2, 3
OUTCOMES = 4
# Integer results per run.
RES_STATUS, RES_BAD, RES_NFEV, RES_ACCEPTED, RES_REJECTED, RES_SAMPLES, RES_RETIRED = 0, 1, 2, 3, 4, 5, 6
INT_RESULTS = 7
# Float results per run.
RES_T_STOP, RES_DISTANCE = 0, 1
FLOAT_RESULTS = 2


# --------------------------------------------------------------------------------------------
# The vector field of all lanes
# --------------------------------------------------------------------------------------------


def _rows(first: int, count: int) -> tuple[np.uint64, ...]:
    """Element offsets of ``count`` consecutive rows from ``first``, as unsigned constants."""
    return tuple(np.uint64((first + q) * LANES) for q in range(count))


# A robot's lanes go through a scratch table: inputs gathered from the state and the leader's
# signals, then one loop that reads and writes nothing else (constant rows of one array: no
# runtime alias checks, which LLVM would otherwise need by the dozen and refuse), then a scatter.
_P, _P_DOT, _V_L, _W_L, _V_L_DOT, _W_L_DOT, _X_L, _Y_L, _TH_L, _X, _Y, _TH, _RHO, _V, _W, _M1, _M2, _C = _rows(0, 18)
(
    _D_X, _D_Y, _D_TH, _D_V, _D_W, _D_RHO, _D_M1, _D_M2, _D_C,
    _S_V, _S_W, _S_AV, _S_AW, _S_ETH, _S_EX, _S_EY, _S_TAU1, _S_TAU2,
) = _rows(18, 18)  # fmt: skip
_SIN_T, _COS_T, _SIN_E, _COS_E = _rows(36, 4)
SCRATCH_ROWS = 40
# Offsets of the rows of a robot's state block and of a signal block.
_B_X, _B_Y, _B_TH, _B_V, _B_W, _B_RHO, _B_M1, _B_M2, _B_C = _rows(0, 9)
_B_RHO_KIN = np.uint64(RHO_KINEMATIC * LANES)
_G_V, _G_W, _G_AV, _G_AW, _G_ETH, _G_EX, _G_EY, _G_TAU1, _G_TAU2, _G_P, _G_P_DOT = _rows(0, SIG_ROWS)
assert (X, Y, THETA, V, OMEGA, RHO, THETA_HAT) == (0, 1, 2, 3, 4, 5, 6)
assert (SIG_V, SIG_W, SIG_AV, SIG_AW, SIG_E, SIG_TAU, SIG_P) == (0, 1, 2, 3, 4, 7, 9)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _row(r: int) -> np.uint64:
    """Element offset of row ``r`` of a flat lane table."""
    return uint64(r * LANES)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _wide(r: int, width: np.uint64) -> np.uint64:
    """Element offset of row ``r`` of a flat table whose rows are ``width`` long."""
    return uint64(r) * width


class RobotArrays(NamedTuple):
    """What a robot's lane loop reads of the fleet: passing these, not the whole FleetArrays
    (14 arrays and 3 numbers, some 120 machine words), to each robot's call."""

    parents: np.ndarray
    offsets: np.ndarray
    gains: np.ndarray
    params: np.ndarray
    b_inverse: np.ndarray
    f_threshold: float


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def robot_arrays(fleet: FleetArrays) -> RobotArrays:
    """The :class:`RobotArrays` of ``fleet``."""
    return RobotArrays(fleet.parents, fleet.offsets, fleet.gains, fleet.params, fleet.b_inverse, fleet.f_threshold)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _robot_lanes(controller, robot, i, lo, hi, y, y_row, dy, dy_row, sig, scr) -> None:
    """Robot ``i``'s rates and signals in lanes ``lo .. hi-1`` (its leader's are already in ``sig``).

    The equations of :func:`leaderfollower.core.closedloop.fleet_rhs`, with the same operations
    in the same order, written without branches or calls: (5), (6), (10), its rate, (11)-(12),
    and (22) or (24)-(25), then (1)-(3).
    """
    stride = _STRIDES[controller]
    base = REFERENCE_SIZE + i * stride
    leader = robot.parents[i]
    n_robots = robot.parents.size
    o_own = _row(y_row + base)
    o_pose = _row(y_row + (0 if leader < 0 else REFERENCE_SIZE + leader * stride))  # reference: rows 0..2
    o_lead = _row((n_robots if leader < 0 else leader) * SIG_ROWS)
    o_ref = _row(n_robots * SIG_ROWS)
    o_rate = _row(dy_row + base)
    o_sig = _row(i * SIG_ROWS)
    o_rho = _B_RHO_KIN if controller == KINEMATIC else _B_RHO
    d_x, d_y = robot.offsets[i, 0], robot.offsets[i, 1]
    kx, ky, kth, kd, gamma = (
        robot.gains[i, 0],
        robot.gains[i, 1],
        robot.gains[i, 2],
        robot.gains[i, 3],
        robot.gains[i, 4],
    )
    m1, m2, c = robot.params[i, 0], robot.params[i, 1], robot.params[i, 2]
    b00, b01, b10, b11 = (
        robot.b_inverse[i, 0, 0],
        robot.b_inverse[i, 0, 1],
        robot.b_inverse[i, 1, 0],
        robot.b_inverse[i, 1, 1],
    )
    threshold = robot.f_threshold
    for k in range(uint64(lo), uint64(hi)):  # gather
        scr[_P + k] = sig[o_ref + _G_P + k]
        scr[_P_DOT + k] = sig[o_ref + _G_P_DOT + k]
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
    for k in range(uint64(lo), uint64(hi)):  # sin and cos of the heading and of the heading error
        theta = scr[_TH + k]
        sin_t, cos_t = sincos(theta)
        scr[_SIN_T + k] = sin_t
        scr[_COS_T + k] = cos_t
        sin_e, cos_e = sincos(scr[_TH_L + k] - theta)
        scr[_SIN_E + k] = sin_e
        scr[_COS_E + k] = cos_e
    for k in range(uint64(lo), uint64(hi)):  # the closed loop, on the scratch table alone
        p, p_dot = scr[_P + k], scr[_P_DOT + k]
        v_l, w_l, v_l_dot, w_l_dot = scr[_V_L + k], scr[_W_L + k], scr[_V_L_DOT + k], scr[_W_L_DOT + k]
        theta = scr[_TH + k]
        rho = scr[_RHO + k]
        sin_t, cos_t = scr[_SIN_T + k], scr[_COS_T + k]
        # (5): the leader's offset pose in the follower's frame
        p_x = scr[_X_L + k] - scr[_X + k] - d_x
        p_y = scr[_Y_L + k] - scr[_Y + k] - d_y
        e_th = scr[_TH_L + k] - theta
        e_x = cos_t * p_x + sin_t * p_y
        e_y = -sin_t * p_x + cos_t * p_y
        sin_e, cos_e = scr[_SIN_E + k], scr[_COS_E + k]
        # φ(e_θ) and φ'(e_θ), the series near 0 (core.control.sinc, sinc_derivative)
        small = abs(e_th) < _SERIES_BELOW
        s2 = e_th * e_th
        safe = 1.0 if small else e_th
        phi = 1.0 - s2 / 6.0 * (1.0 - s2 / 20.0 * (1.0 - s2 / 42.0)) if small else sin_e / safe
        phi_dot = (
            -e_th / 3.0 * (1.0 - s2 / 10.0 * (1.0 - s2 / 28.0)) if small else (e_th * cos_e - sin_e) / (safe * safe)
        )
        # (10)
        n = np.sqrt(e_x * e_x + e_y * e_y)
        v_s = v_l * cos_e + kx * e_x
        w_s = w_l + kth * e_th + ky * e_y * v_l * phi + rho * ky * p * n
        if controller == KINEMATIC:
            v, w = v_s, w_s
        else:
            v, w = scr[_V + k], scr[_W + k]
        # (6)
        ed_th = w_l - w
        ed_x = w * e_y - v + v_l * cos_e
        ed_y = -w * e_x + v_l * sin_e
        # (11)-(12)
        norm_l = np.sqrt(v_l * v_l + w_l * w_l)
        rho_dot = -(0.0 if norm_l <= threshold else norm_l) * rho
        # the rate of (10)
        n_safe = n if n > 0.0 else 1.0
        n_dot = (e_x * ed_x + e_y * ed_y) / n_safe if n > 0.0 else 0.0
        vd_s = v_l_dot * cos_e - v_l * sin_e * ed_th + kx * ed_x
        wd_s = (
            w_l_dot
            + kth * ed_th
            + ky * (ed_y * v_l * phi + e_y * v_l_dot * phi + e_y * v_l * phi_dot * ed_th)
            + ky * (rho_dot * p * n + rho * p_dot * n + rho * p * n_dot)
        )
        v_t, w_t = v - v_s, w - w_s
        # (1)
        scr[_D_X + k] = v * cos_t
        scr[_D_Y + k] = v * sin_t
        scr[_D_TH + k] = w
        scr[_D_RHO + k] = rho_dot
        if controller == KINEMATIC:
            u1 = u2 = 0.0
            a_v, a_w = vd_s, wd_s
        else:
            if controller == ADAPTIVE:  # (24)-(25)
                f11, f12, f13 = vd_s, wd_s, w * w_s
                f21, f22, f23 = wd_s, vd_s, -w * v_s
                m1_hat, m2_hat, c_hat = scr[_M1 + k], scr[_M2 + k], scr[_C + k]
                u1 = f11 * m1_hat + f12 * m2_hat + f13 * c_hat - kd * v_t
                u2 = f21 * m1_hat + f22 * m2_hat + f23 * c_hat - kd * w_t
                scr[_D_M1 + k] = -gamma * (f11 * v_t + f21 * w_t)
                scr[_D_M2 + k] = -gamma * (f12 * v_t + f22 * w_t)
                scr[_D_C + k] = -gamma * (f13 * v_t + f23 * w_t)
            else:  # (22)
                u1 = m1 * vd_s + m2 * wd_s + c * w * w_s - kd * v_t
                u2 = m2 * vd_s + m1 * wd_s + -c * w * v_s - kd * w_t
            # (2)
            r1, r2 = u1 - c * w * w, u2 - -c * w * v
            det = m1 * m1 - m2 * m2
            a_v, a_w = (m1 * r1 - m2 * r2) / det, (m1 * r2 - m2 * r1) / det
            scr[_D_V + k] = a_v
            scr[_D_W + k] = a_w
        scr[_S_V + k] = v
        scr[_S_W + k] = w
        scr[_S_AV + k] = a_v
        scr[_S_AW + k] = a_w
        scr[_S_ETH + k] = e_th
        scr[_S_EX + k] = e_x
        scr[_S_EY + k] = e_y
        scr[_S_TAU1 + k] = b00 * u1 + b01 * u2  # (3): τ = B⁻¹ u
        scr[_S_TAU2 + k] = b10 * u1 + b11 * u2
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


@njit(cache=True, nogil=True, error_model="numpy")
def _kinematic_lanes(robot, i, lo, hi, y, y_row, dy, dy_row, sig, scr) -> None:
    _robot_lanes(KINEMATIC, robot, i, lo, hi, y, y_row, dy, dy_row, sig, scr)


@njit(cache=True, nogil=True, error_model="numpy")
def _dynamic_lanes(robot, i, lo, hi, y, y_row, dy, dy_row, sig, scr) -> None:
    _robot_lanes(DYNAMIC, robot, i, lo, hi, y, y_row, dy, dy_row, sig, scr)


@njit(cache=True, nogil=True, error_model="numpy")
def _adaptive_lanes(robot, i, lo, hi, y, y_row, dy, dy_row, sig, scr) -> None:
    _robot_lanes(ADAPTIVE, robot, i, lo, hi, y, y_row, dy, dy_row, sig, scr)


@njit(cache=True, nogil=True, error_model="numpy")
def _errors_lanes(fleet: FleetArrays, y, sig, lo: int, hi: int) -> None:
    """Only the formation errors (5) of every robot, and zero torques, into ``sig``: what the
    outcomes read of the kinematic loop (its ``τ`` is 0), by fleet_rhs's own function."""
    stride = _STRIDES[fleet.controller]
    for i in fleet.order:
        leader = fleet.parents[i]
        o_own = _row(REFERENCE_SIZE + i * stride)
        o_pose = _row(0 if leader < 0 else REFERENCE_SIZE + leader * stride)
        o_sig = _row(i * SIG_ROWS)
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


# Each piece of the vector field is a function of its own: with all of them inlined into one, the
# function took minutes to compile. A function that calls others keeps Numba's increment and
# decrement of every array of its arguments, on entry and on return (26 pairs for lanes_rhs, 51
# for _flush_samples): integrate_runs passes borrowed views, on which they are null tests (see
# borrowed), but still calls. So the small functions that call others once an attempt or more
# (lanes_rhs, _stages, _combine, _error_sums, _flush_samples) are inlined at Numba's level: they
# have no entry and return of their own. The kinematic loop is 15 % faster (47 against 55 ms for
# 200 runs, 1 thread, 3 of 3 pairs), the dynamic loop about 5 % (5 of 6 pairs), the adaptive one
# unchanged; the first, uncached compilation takes 118 instead of 105 s.


# The reference's signals, in the order of reference_columns' programs (v_r, ω_r, p): each
# program's value and rate go to these rows of the lanes' signal table (the reference's block),
# and to rows 2 p and 2 p + 1 of a reference table (_reference_table).
_PROGRAMS = tuple(zip(REFERENCE_PROGRAMS, (SIG_V, SIG_W, SIG_P), (SIG_AV, SIG_AW, SIG_P + 1), strict=True))
REFERENCE_ROWS = 2 * len(_PROGRAMS)  # a value and a rate per program

TABLE_STAGES = N_STAGES
"""Evaluations whose reference signals one interpreter pass computes: stages 1 .. 11 of an attempt
and the 13th, at its end (see :func:`_reference_table`)."""
TABLE_WIDTH = TABLE_STAGES * LANES


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def lanes_rhs(fleet: FleetArrays, t, y, y_row: int, dy, dy_row: int, sig, scr, stack, known, lo: int, hi: int) -> None:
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
    _fleet_lanes(fleet, y, y_row, dy, dy_row, sig, scr, lo, hi)


@njit(cache=True, nogil=True, error_model="numpy")
def _reference_table(fleet: FleetArrays, t, columns: int, stack, known, table) -> None:
    """The reference's signals at the times ``t[:columns]`` (several evaluations of every lane,
    LANES columns each) into ``table`` (REFERENCE_ROWS rows of TABLE_WIDTH), for
    :func:`_given_rhs`: one pass of the signal interpreter for all of an attempt's stages
    (:func:`leaderfollower.core.closedloop.reference_columns`)."""
    reference_columns(fleet, t, columns, uint64(TABLE_WIDTH), stack, known, table)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _given_rhs(fleet, table, column: int, y, y_row: int, dy, dy_row: int, sig, scr, lo: int, hi: int) -> None:
    """:func:`lanes_rhs` with the reference's signals taken from evaluation ``column`` of a
    :func:`_reference_table`."""
    ref = fleet.parents.size * SIG_ROWS
    o_table = uint64(column * LANES)
    for p in range(len(_PROGRAMS)):
        o_value, o_rate = _row(ref + _PROGRAMS[p][1]), _row(ref + _PROGRAMS[p][2])
        t_value, t_rate = _wide(2 * p, uint64(TABLE_WIDTH)) + o_table, _wide(2 * p + 1, uint64(TABLE_WIDTH)) + o_table
        for k in range(uint64(lo), uint64(hi)):
            sig[o_value + k] = table[t_value + k]
            sig[o_rate + k] = table[t_rate + k]
    _fleet_lanes(fleet, y, y_row, dy, dy_row, sig, scr, lo, hi)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _fleet_lanes(fleet, y, y_row: int, dy, dy_row: int, sig, scr, lo: int, hi: int) -> None:
    """The reference vehicle's and the robots' rates, the reference's signals being in ``sig``."""
    n_robots = fleet.parents.size
    o_ref, o_y, o_dy = _row(n_robots * SIG_ROWS), _row(y_row), _row(dy_row)
    for k in range(uint64(lo), uint64(hi)):  # the reference vehicle (1)
        sin_r, cos_r = sincos(y[o_y + _B_TH + k])
        v_r = sig[o_ref + _G_V + k]
        dy[o_dy + _B_X + k] = v_r * cos_r
        dy[o_dy + _B_Y + k] = v_r * sin_r
        dy[o_dy + _B_TH + k] = sig[o_ref + _G_W + k]
    controller = fleet.controller
    robot = robot_arrays(fleet)
    for i in fleet.order:
        if controller == KINEMATIC:
            _kinematic_lanes(robot, i, lo, hi, y, y_row, dy, dy_row, sig, scr)
        elif controller == DYNAMIC:
            _dynamic_lanes(robot, i, lo, hi, y, y_row, dy, dy_row, sig, scr)
        else:
            _adaptive_lanes(robot, i, lo, hi, y, y_row, dy, dy_row, sig, scr)


# --------------------------------------------------------------------------------------------
# The integrator of all lanes
# --------------------------------------------------------------------------------------------


class Workspace(NamedTuple):
    """The arrays of one batch's lanes (allocated once per call of :func:`integrate_runs`, by
    :func:`workspaces`)."""

    y: np.ndarray  # (n rows) state of each lane
    f: np.ndarray  # (n rows) ẏ at that state
    y_new: np.ndarray  # (n rows)
    y_stage: np.ndarray  # (n rows)
    stages: np.ndarray  # (16 n rows): stage s is rows s n ... s n + n - 1
    dense: np.ndarray  # (7 n rows): the dense-output polynomial
    sig: np.ndarray  # ((N + 1) SIG_ROWS rows)
    scr: np.ndarray  # (SCRATCH_ROWS rows)
    stack: np.ndarray  # (2 depth rows)
    known: np.ndarray  # (3 depth,) the signal evaluator's values common to all lanes
    t_table: np.ndarray  # (TABLE_WIDTH,) the times of an attempt's evaluations, LANES each
    ref_table: np.ndarray  # (REFERENCE_ROWS rows of TABLE_WIDTH) the reference's signals at them
    wide_stack: np.ndarray  # (2 depth rows of TABLE_WIDTH) the signal evaluator's stack for them
    t_eval: np.ndarray  # (LANES,) time of each lane's current evaluation
    y_sample: np.ndarray  # (n rows) interpolated states at output times, a slot per column
    dy_sample: np.ndarray  # (n rows) their ẏ (not used; lanes_rhs writes it)
    t_sample: np.ndarray  # (LANES,) the output time of each slot
    x_sample: np.ndarray  # (LANES,) its fraction of its lane's step
    slot_norms: np.ndarray  # (3 rows) |e|, |τ| and |Θ̃| of one robot at each slot
    slot_lane: np.ndarray  # (LANES,) the lane each slot samples
    slot_sample: np.ndarray  # (LANES,) and which of its output times
    h: np.ndarray  # (LANES,) step of the current attempt
    h_rows: np.ndarray  # (n rows) h repeated in every row, so that products with it are flat loops
    mask: np.ndarray  # (LANES,) 1.0 where the attempt was accepted
    sum5: np.ndarray  # (LANES,) and the rest: per-lane sums of the error norm
    sum3: np.ndarray
    err5: np.ndarray  # (n rows) the scaled error estimates
    err3: np.ndarray
    dot_acc: np.ndarray  # (48 rows) the accumulators of _ddot_lanes
    column: np.ndarray  # (n,) one lane's vector, for _start_lane
    acc: np.ndarray  # (N * OUTCOMES, LANES) outcome accumulators
    lane_float: np.ndarray  # (5, LANES): see LF_*
    lane_int: np.ndarray  # (8, LANES): see LI_*
    # The output samples a column's step passed, entry_first .. entry_stop - 1, of lane entry_lane
    # (in the lanes' tables, the column's own lane; in the pending tables, the lane it came from).
    entry_lane: np.ndarray  # (LANES,)
    entry_first: np.ndarray  # (LANES,)
    entry_stop: np.ndarray  # (LANES,)


# rows of lane_float and lane_int
LF_T, LF_H_ABS, LF_T_NEW, LF_MIN_STEP, LF_DISTANCE = range(5)
LI_RUN, LI_STATUS, LI_BAD, LI_NFEV, LI_ACCEPTED, LI_REJECTED, LI_SAMPLE, LI_FLAGS = range(8)
FLAG_FRESH, FLAG_REJECTED, FLAG_ACCEPT, FLAG_HANDED = 1, 2, 4, 8


class Handovers(NamedTuple):
    """The hand-over pool of a queue: the last runs of a thread's lanes, at the start of a step,
    wait here for any thread to finish them alone (longest first), so that the threads share the
    scalar tail of a study. Column ``run`` of each table holds that run's lane (the tables of
    :class:`LaneState`, one column per run instead of one per lane)."""

    y: np.ndarray  # (n, R)
    f: np.ndarray  # (n, R)
    lane_float: np.ndarray  # (5, R)
    lane_int: np.ndarray  # (8, R)
    acc: np.ndarray  # (N * OUTCOMES, R)
    runs: np.ndarray  # (R,) the runs in the pool, queue[Q_HANDED] of them


class LaneState(NamedTuple):
    """What persists of the lanes' runs between attempts, as (rows, LANES) tables: views of a
    :class:`Workspace` (see :func:`lane_state`)."""

    y: np.ndarray
    f: np.ndarray
    lane_float: np.ndarray
    lane_int: np.ndarray
    acc: np.ndarray


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def lane_state(w) -> LaneState:
    """The :class:`LaneState` of workspace ``w`` (its flat y and f as (n, LANES) views)."""
    n = w.y.size // LANES
    return LaneState(w.y.reshape((n, LANES)), w.f.reshape((n, LANES)), w.lane_float, w.lane_int, w.acc)


@njit(cache=True, nogil=True, error_model="numpy")
def _copy_run(dst, d: int, src, s: int) -> None:
    """Copy column ``s`` of ``src`` to column ``d`` of ``dst``: a run's state, counters and
    outcome accumulators (each a :class:`LaneState` or a :class:`Handovers`)."""
    for j in range(src.y.shape[0]):
        dst.y[j, d] = src.y[j, s]
        dst.f[j, d] = src.f[j, s]
    for r in range(src.lane_float.shape[0]):
        dst.lane_float[r, d] = src.lane_float[r, s]
    for r in range(src.lane_int.shape[0]):
        dst.lane_int[r, d] = src.lane_int[r, s]
    for r in range(src.acc.shape[0]):
        dst.acc[r, d] = src.acc[r, s]


@njit(cache=True, nogil=True, error_model="numpy")
def _first_bad_lane(a, first_row: int, n: int, k: int, bound: float) -> int:
    """Index of the first of ``n`` components of lane ``k`` from row ``first_row`` of ``a`` that
    is not finite or exceeds ``bound``, else -1."""
    for j in range(n):
        value = a[(first_row + j) * LANES + k]
        if not np.isfinite(value) or abs(value) > bound:
            return j
    return -1


@njit(cache=True, nogil=True, error_model="numpy")
def _start_lane(fleet, w, k, run, y0s, t0, t_end, rtol, atol) -> None:
    """Load run ``run`` into lane ``k``: f(t0, y0) and the initial step (dop853.integrate's rule)."""
    n = y0s.shape[1]
    y, f, y_stage, stages = w.y, w.f, w.y_stage, w.stages
    lf, li = w.lane_float, w.lane_int
    for j in range(n):
        y[j * LANES + k] = y0s[run, j]
    for r in range(li.shape[0]):
        li[r, k] = 0
    li[LI_RUN, k] = run
    li[LI_STATUS, k] = RUNNING
    li[LI_BAD, k] = -1
    li[LI_FLAGS, k] = FLAG_FRESH
    lf[LF_T, k] = t0
    lf[LF_DISTANCE, k] = 0.0
    for r in range(w.acc.shape[0]):
        w.acc[r, k] = np.nan
    for i in range(w.acc.shape[0] // OUTCOMES):
        w.acc[i * OUTCOMES + OUT_PEAK_TAU, k] = 0.0
    w.t_eval[k] = t0
    lanes_rhs(fleet, w.t_eval, y, 0, f, 0, w.sig, w.scr, w.stack, w.known, k, k + 1)
    li[LI_NFEV, k] = 1
    bad = _first_bad_lane(f, 0, n, k, np.inf)
    if bad >= 0:
        li[LI_STATUS, k] = DIVERGED
        li[LI_BAD, k] = bad
        return
    interval = abs(t_end - t0)
    column = w.column  # the norms as dop853._rms forms them: ddot, in OpenBLAS's order
    for j in range(n):
        column[j] = y[j * LANES + k] / (atol + abs(y[j * LANES + k]) * rtol)
    d0 = np.sqrt(_ddot(column)) / n**0.5
    for j in range(n):
        column[j] = f[j * LANES + k] / (atol + abs(y[j * LANES + k]) * rtol)
    d1 = np.sqrt(_ddot(column)) / n**0.5
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    h0 = min(h0, interval)
    for j in range(n):
        y_stage[j * LANES + k] = y[j * LANES + k] + h0 * f[j * LANES + k]
    w.t_eval[k] = t0 + h0
    lanes_rhs(fleet, w.t_eval, y_stage, 0, stages, n, w.sig, w.scr, w.stack, w.known, k, k + 1)
    li[LI_NFEV, k] = 2
    for j in range(n):
        column[j] = (stages[(n + j) * LANES + k] - f[j * LANES + k]) / (atol + abs(y[j * LANES + k]) * rtol)
    d2 = np.sqrt(_ddot(column)) / n**0.5 / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1.0 / 8.0)
    lf[LF_H_ABS, k] = min(100.0 * h0, h1, interval)


@njit(cache=True, nogil=True, error_model="numpy")
def _claim(queue) -> int:
    """The next run whose initial state is published, taken for this thread (no other takes it),
    or -1 when none is published yet or the call stops."""
    while load_acquire(queue, Q_STOP) == 0:
        run = load_acquire(queue, Q_NEXT)
        if run >= load_acquire(queue, Q_PUBLISHED):
            return -1
        if compare_exchange(queue, Q_NEXT, run, run + 1):
            return run
    return -1


@njit(cache=True, nogil=True, error_model="numpy")
def _exhausted(queue, runs: int) -> bool:
    """Whether no run is left for any thread to take: all taken, or the call stops."""
    return load_acquire(queue, Q_STOP) != 0 or load_acquire(queue, Q_NEXT) >= runs


@njit(cache=True, nogil=True, error_model="numpy")
def _lock(queue) -> None:
    """Take the hand-over pool's lock (a spin lock: it is held for a few loads and stores)."""
    while not compare_exchange(queue, Q_LOCK, 0, 1):
        pass


@njit(cache=True, nogil=True, error_model="numpy")
def _hand_over(w, k, queue, pool) -> None:
    """Put lane ``k``'s run, at the start of a step, in the hand-over pool."""
    run = w.lane_int[LI_RUN, k]
    _copy_run(pool, run, lane_state(w), k)
    _lock(queue)
    count = queue[Q_HANDED]
    pool.runs[count] = run
    queue[Q_HANDED] = count + 1
    store_release(queue, Q_LOCK, 0)


@njit(cache=True, nogil=True, error_model="numpy")
def _take_handed(w, k, queue, pool, t_end) -> bool:
    """Load the hand-over pool's longest run (by its steps left at its step size) into lane ``k``;
    whether there was one."""
    _lock(queue)
    count = queue[Q_HANDED]
    best, longest = -1, -1.0
    for e in range(count):
        run = pool.runs[e]
        left = (t_end - pool.lane_float[LF_T, run]) / pool.lane_float[LF_H_ABS, run]
        if left > longest:
            best, longest = e, left
    run = -1
    if best >= 0:
        run = pool.runs[best]
        pool.runs[best] = pool.runs[count - 1]
        queue[Q_HANDED] = count - 1
    store_release(queue, Q_LOCK, 0)
    if run < 0:
        return False
    _copy_run(lane_state(w), k, pool, run)
    w.lane_int[LI_FLAGS, k] = FLAG_FRESH | FLAG_HANDED
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def _move_lane(w, src: int, dst: int) -> None:
    """Copy everything that persists between attempts from lane ``src`` to lane ``dst``."""
    lanes = lane_state(w)
    _copy_run(lanes, dst, lanes, src)


@njit(cache=True, nogil=True, error_model="numpy")
def _retire_lane(w, k, out_int, out_float, out_robot, ended) -> None:
    """Write the results of lane ``k``'s finished run, then mark it ended (``ended[run] = 1``,
    with release: a thread that reads the mark with acquire sees the results)."""
    li, lf = w.lane_int, w.lane_float
    run = li[LI_RUN, k]
    status = li[LI_STATUS, k]
    out_int[run, RES_STATUS] = status
    out_int[run, RES_BAD] = li[LI_BAD, k]
    out_int[run, RES_NFEV] = li[LI_NFEV, k]
    out_int[run, RES_ACCEPTED] = li[LI_ACCEPTED, k]
    out_int[run, RES_REJECTED] = li[LI_REJECTED, k]
    out_int[run, RES_SAMPLES] = li[LI_SAMPLE, k]
    out_int[run, RES_RETIRED] = cycle_counter()
    out_float[run, RES_T_STOP] = lf[LF_T, k]
    out_float[run, RES_DISTANCE] = lf[LF_DISTANCE, k] if li[LI_SAMPLE, k] > 0 else np.nan
    for i in range(out_robot.shape[1]):
        for q in range(OUTCOMES):
            out_robot[run, i, q] = w.acc[i * OUTCOMES + q, k]
        if status != FINISHED:
            out_robot[run, i, OUT_SETTLE] = np.nan  # as results.outcome: no settling time unless ok
    store_release(ended, run, ENDED)


@njit(cache=True, nogil=True, error_model="numpy")
def _gemv_lanes(stages, n, count, weights, out) -> None:
    """``out = stages[:count].T @ weights[:count]`` in every lane, bit for bit as OpenBLAS's ``dgemv``.

    ``np.dot(K[:s].T, a)`` (SciPy's DOP853, and dop853.integrate through engine._blas) is
    ``dgemv('n')`` on the (n, s) column-major transpose. SciPy's OpenBLAS on this machine
    (SkylakeX, kernel/x86_64/dgemv_n_4.c) sums the first ``n - n % 4`` components by blocks of
    4 columns, ``fma(a3, x3, fma(a2, x2, fma(a0, x0, a1 x1)))`` (fma: one rounding), then a block
    of 2, ``fma(a0, x0, a1 x1)``, and one of 1, ``a0 x0``, each block added to the component;
    the last ``n % 4`` components are one fused chain over the columns, ``t = fma(a_c, x_c, t)``.
    The Haswell build (``HASWELL_ORDER``) sums a block of 4 as ``fma(a2, x2, a0 x0) + fma(a3,
    x3, a1 x1)``, a block of 2 as ``a0 x0 + a1 x1``, and the last components unfused.
    Found by comparing candidate orders with engine._blas bit for bit; tests/test_ensemble.py
    checks the result against engine._blas for n = 4 ... 69 and 1 ... 16 columns (below 4 rows
    OpenBLAS takes another path, which no fleet has: n >= 7). Every zero weight is kept, so the
    results are the same to the last bit.

    The first ``n - n % 4`` components of a stage are one contiguous block of the flat table (all
    lanes), so each block of columns is one long loop: the loop overhead, not the arithmetic, was
    most of the time with a loop per component. Inactive lanes compute on stale values (never read).
    """
    head = uint64((n - (n & 3)) * LANES)
    size = uint64(n * LANES)
    stage = uint64(n * LANES)
    for q in range(size):
        out[q] = 0.0
    c = 0
    while c + 4 <= count:
        w0, w1, w2, w3 = weights[c], weights[c + 1], weights[c + 2], weights[c + 3]
        o0 = uint64(c) * stage
        o1 = o0 + stage
        o2 = o1 + stage
        o3 = o2 + stage
        if HASWELL_ORDER:  # the assembly micro-kernel: two fused pairs, then their sum
            for q in range(head):
                even = fma(stages[o2 + q], w2, stages[o0 + q] * w0)
                odd = fma(stages[o3 + q], w3, stages[o1 + q] * w1)
                out[q] = out[q] + (even + odd)
        else:
            for q in range(head):
                block = fma(stages[o0 + q], w0, stages[o1 + q] * w1)
                block = fma(stages[o2 + q], w2, block)
                out[q] = out[q] + fma(stages[o3 + q], w3, block)
        c += 4
    if count - c >= 2:
        w0, w1 = weights[c], weights[c + 1]
        o0 = uint64(c) * stage
        o1 = o0 + stage
        if HASWELL_ORDER:
            for q in range(head):
                out[q] = out[q] + (stages[o0 + q] * w0 + stages[o1 + q] * w1)
        else:
            for q in range(head):
                out[q] = out[q] + fma(stages[o0 + q], w0, stages[o1 + q] * w1)
        c += 2
    if count - c >= 1:
        w0, o0 = weights[c], uint64(c) * stage
        for q in range(head):
            out[q] = out[q] + stages[o0 + q] * w0
    for c in range(count):  # the last n % 4 components
        w0, o0 = weights[c], uint64(c) * stage
        if HASWELL_ORDER:  # the Haswell build's tail is not contracted
            for q in range(head, size):
                out[q] = out[q] + stages[o0 + q] * w0
        else:
            for q in range(head, size):
                out[q] = fma(stages[o0 + q], w0, out[q])


@njit(cache=True, nogil=True, error_model="numpy")
def _ddot_lanes(x, n, out, acc) -> None:
    """``out[k] = x[:, k] @ x[:, k]`` in every lane, bit for bit as OpenBLAS's ``ddot`` on SkylakeX.

    kernel/x86_64/ddot.c with its SkylakeX micro-kernel: the first ``n & -16`` elements go
    into fused accumulators, 32 (four 8-wide vectors) per pass while 32 remain, folded to 16
    (four 4-wide), which take 16 per pass; then the 16 are reduced, ``v_l = ((a_0l + a_1l) +
    a_2l) + a_3l`` and ``(v_0 + v_2) + (v_1 + v_3)``, and the remaining elements are a fused
    chain. ``acc`` is a flat (48, LANES) workspace.
    """
    n1 = n & -16
    n32 = 0 if HASWELL_ORDER else n1 & -32  # Haswell: 16 per pass only
    for q in range(uint64(48 * LANES)):
        acc[q] = 0.0
    i = 0
    while i < n32:  # accumulators 0 .. 31 take rows i .. i + 31: one block of the flat table
        o_x = _row(i)
        for q in range(uint64(32 * LANES)):
            acc[q] = fma(x[o_x + q], x[o_x + q], acc[q])
        i += 32
    for q4 in range(4):  # folded: 32 + 4 q4 + l = (8 q4 + l) + (8 q4 + 4 + l), l = 0 .. 3
        o_n, o_lo, o_hi = _row(32 + 4 * q4), _row(8 * q4), _row(8 * q4 + 4)
        for q in range(uint64(4 * LANES)):
            acc[o_n + q] = acc[o_lo + q] + acc[o_hi + q]
    o_16 = _row(32)
    while i < n1:
        o_x = _row(i)
        for q in range(uint64(16 * LANES)):
            acc[o_16 + q] = fma(x[o_x + q], x[o_x + q], acc[o_16 + q])
        i += 16
    for k in range(uint64(LANES)):
        out[k] = 0.0
    o0, o1, o2, o3 = _row(32), _row(33), _row(34), _row(35)  # a_0l of l = 0..3; a_ql is 4 q rows on
    d1, d2, d3 = _row(4), _row(8), _row(12)
    if n1 > 0 and HASWELL_ORDER:  # each accumulator's halves, accumulators pairwise, then the pair
        for k in range(uint64(LANES)):
            a0 = acc[o0 + k] + acc[o2 + k]
            b0 = acc[o1 + k] + acc[o3 + k]
            a1 = acc[o0 + d1 + k] + acc[o2 + d1 + k]
            b1 = acc[o1 + d1 + k] + acc[o3 + d1 + k]
            a2 = acc[o0 + d2 + k] + acc[o2 + d2 + k]
            b2 = acc[o1 + d2 + k] + acc[o3 + d2 + k]
            a3 = acc[o0 + d3 + k] + acc[o2 + d3 + k]
            b3 = acc[o1 + d3 + k] + acc[o3 + d3 + k]
            out[k] = ((a0 + a1) + (a2 + a3)) + ((b0 + b1) + (b2 + b3))
    elif n1 > 0:
        for k in range(uint64(LANES)):
            v0 = ((acc[o0 + k] + acc[o0 + d1 + k]) + acc[o0 + d2 + k]) + acc[o0 + d3 + k]
            v1 = ((acc[o1 + k] + acc[o1 + d1 + k]) + acc[o1 + d2 + k]) + acc[o1 + d3 + k]
            v2 = ((acc[o2 + k] + acc[o2 + d1 + k]) + acc[o2 + d2 + k]) + acc[o2 + d3 + k]
            v3 = ((acc[o3 + k] + acc[o3 + d1 + k]) + acc[o3 + d2 + k]) + acc[o3 + d3 + k]
            out[k] = (v0 + v2) + (v1 + v3)
    for j in range(n1, n):
        o = _row(j)
        if HASWELL_ORDER:  # an unfused tail
            for k in range(uint64(LANES)):
                out[k] = out[k] + x[o + k] * x[o + k]
        else:
            for k in range(uint64(LANES)):
                out[k] = fma(x[o + k], x[o + k], out[k])


@njit(cache=True, nogil=True, error_model="numpy")
def _ddot(x: np.ndarray) -> float:
    """``x @ x`` of one vector, bit for bit as OpenBLAS's ``ddot`` (the order of :func:`_ddot_lanes`)."""
    n = x.size
    n1 = n & -16
    n32 = 0 if HASWELL_ORDER else n1 & -32
    acc = np.zeros(48)
    i = 0
    while i < n32:
        for r in range(32):
            acc[r] = fma(x[i + r], x[i + r], acc[r])
        i += 32
    for q in range(4):
        for lane in range(4):
            acc[32 + 4 * q + lane] = acc[8 * q + lane] + acc[8 * q + lane + 4]
    while i < n1:
        for r in range(16):
            acc[32 + r] = fma(x[i + r], x[i + r], acc[32 + r])
        i += 16
    dot = 0.0
    if n1 > 0 and HASWELL_ORDER:
        h = np.empty((4, 2))  # accumulator q's halves: (a_q0 + a_q2, a_q1 + a_q3)
        for q in range(4):
            h[q, 0] = acc[32 + 4 * q] + acc[32 + 4 * q + 2]
            h[q, 1] = acc[32 + 4 * q + 1] + acc[32 + 4 * q + 3]
        low = (h[0, 0] + h[1, 0]) + (h[2, 0] + h[3, 0])
        high = (h[0, 1] + h[1, 1]) + (h[2, 1] + h[3, 1])
        dot = low + high
    elif n1 > 0:
        v = np.empty(4)
        for lane in range(4):
            v[lane] = ((acc[32 + lane] + acc[36 + lane]) + acc[40 + lane]) + acc[44 + lane]
        dot = (v[0] + v[2]) + (v[1] + v[3])
    for j in range(n1, n):
        dot = dot + x[j] * x[j] if HASWELL_ORDER else fma(x[j], x[j], dot)
    return dot


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _combine(stages, n, count, weights, y, h_rows, out) -> None:
    """``out = y + np.dot(stages[:count].T, weights[:count]) * h`` per lane, as SciPy forms it
    (``h_rows``: each lane's step in every row)."""
    _gemv_lanes(stages, n, count, weights, out)
    for q in range(uint64(n * LANES)):
        out[q] = y[q] + out[q] * h_rows[q]


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _stages(fleet, w, first, last, n, end) -> None:
    """Stages ``first .. last-1`` of every lane: their states, then the vector field. The
    reference's signals at all their times come first, in one pass (:func:`_reference_table`),
    with those at the end of the step after them if ``end`` (the 13th evaluation's, column
    ``last - first`` of the table). Every pass computes all LANES lanes, the inactive ones on
    stale values (never read): see :data:`FULL_WIDTH`."""
    t, h, t_table = w.lane_float[LF_T], w.h, w.t_table
    for s in range(first, last):
        o = uint64((s - first) * LANES)
        for k in range(uint64(LANES)):
            t_table[o + k] = t[k] + C[s] * h[k]
    columns = last - first
    if end:
        o = uint64(columns * LANES)
        for k in range(uint64(LANES)):
            t_table[o + k] = t[k] + h[k]
        columns += 1
    _reference_table(fleet, t_table, columns * LANES, w.wide_stack, w.known, w.ref_table)
    for s in range(first, last):
        _combine(w.stages, n, s, A[s], w.y, w.h_rows, w.y_stage)
        _given_rhs(fleet, w.ref_table, s - first, w.y_stage, 0, w.stages, s * n, w.sig, w.scr, 0, FULL_WIDTH)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _error_sums(w, n, rtol, atol) -> None:
    """Per lane, the squared norms of SciPy's 5th- and 3rd-order error estimates, scaled: the
    ``np.dot`` of the stages with E5 and E3, divided by the scale, then ``ddot`` of each with
    itself, in OpenBLAS's orders (as dop853.integrate and SciPy form them)."""
    stages, y, y_new = w.stages, w.y, w.y_new
    err5, err3 = w.err5, w.err3
    _gemv_lanes(stages, n, N_STAGES + 1, E5, err5)
    _gemv_lanes(stages, n, N_STAGES + 1, E3, err3)
    for q in range(uint64(n * LANES)):
        scale = atol + max(abs(y[q]), abs(y_new[q])) * rtol
        err5[q] = err5[q] / scale
        err3[q] = err3[q] / scale
    _ddot_lanes(err5, n, w.sum5, w.dot_acc)
    _ddot_lanes(err3, n, w.sum3, w.dot_acc)


@njit(cache=True, nogil=True, error_model="numpy")
def _dense_output(w, n) -> None:
    """The coefficients of DOP853's dense output (scipy's Dop853DenseOutput) in every lane."""
    stages, dense, y, y_new, h = w.stages, w.dense, w.y, w.y_new, w.h_rows
    size = uint64(n * LANES)
    for r in range(INTERPOLATOR_POWER - 3):
        o_r = uint64((3 + r) * n * LANES)
        for q in range(size):
            dense[o_r + q] = 0.0
        for s in range(N_STAGES_EXTENDED):
            weight = D[r, s]
            if weight != 0.0:
                o_s = uint64(s * n * LANES)
                for q in range(size):
                    dense[o_r + q] += weight * stages[o_s + q]
        for q in range(size):
            dense[o_r + q] *= h[q]
    o1, o2, o_k12 = _row(n), _row(2 * n), _row(N_STAGES * n)
    for q in range(size):
        delta = y_new[q] - y[q]
        dense[q] = delta
        dense[o1 + q] = h[q] * stages[q] - delta
        dense[o2 + q] = 2.0 * delta - h[q] * (stages[o_k12 + q] + stages[q])


@njit(cache=True, nogil=True, error_model="numpy")
def _interpolate_slots(w, n, k, first, count) -> None:
    """Lane ``k``'s dense output at the fractions ``x_sample[first : first + count]`` of its step,
    into those columns of ``y_sample`` (a lane passes several output times in a long step: the
    loop over them vectorises)."""
    dense, y, out, xs = w.dense, w.y, w.y_sample, w.x_sample
    for j in range(n):
        o = _row(j)  # unsigned: with a signed row offset, the stores below compiled to scatters
        c6, c5, c4 = dense[(6 * n + j) * LANES + k], dense[(5 * n + j) * LANES + k], dense[(4 * n + j) * LANES + k]
        c3, c2, c1 = dense[(3 * n + j) * LANES + k], dense[(2 * n + j) * LANES + k], dense[(n + j) * LANES + k]
        c0, y0 = dense[j * LANES + k], y[j * LANES + k]
        for q in range(uint64(first), uint64(first + count)):
            x = xs[q]
            x1 = 1.0 - x
            acc = c6 * x
            acc = (acc + c5) * x1
            acc = (acc + c4) * x
            acc = (acc + c3) * x1
            acc = (acc + c2) * x
            acc = (acc + c1) * x1
            acc = (acc + c0) * x
            out[o + q] = acc + y0


@njit(cache=True, nogil=True, error_model="numpy")
def _record_samples(fleet, w, slots, tolerance, states_out) -> None:
    """Accumulate the outcomes of the ``slots`` samples (states and signals in the columns of the
    sample tables) into their lanes, in queue order: per lane, time order.

    The arithmetic of results._outcome, in time order: ``|e|`` at the last sample, the time from
    which ``|e|`` stays below ``tolerance`` (a sample above it restarts the clock), the largest
    ``|τ|``, ``|Θ̃|`` at the last sample, and the largest ``|e|`` at the first sample. The norms
    are computed for all slots at once, then reduced slot by slot.
    """
    sig, acc, y, norms = w.sig, w.acc, w.y_sample, w.slot_norms
    controller = fleet.controller
    stride = _STRIDES[controller]
    o_e, o_tau, o_tilde = _row(0), _row(1), _row(2)
    for i in range(fleet.parents.size):
        own = i * SIG_ROWS
        a = i * OUTCOMES
        o_th, o_x, o_y = _row(own + SIG_E), _row(own + SIG_E + 1), _row(own + SIG_E + 2)
        o_t1, o_t2 = _row(own + SIG_TAU), _row(own + SIG_TAU + 1)
        for q in range(uint64(slots)):
            norms[o_e + q] = np.sqrt(sig[o_th + q] ** 2 + sig[o_x + q] ** 2 + sig[o_y + q] ** 2)
            norms[o_tau + q] = np.sqrt(sig[o_t1 + q] ** 2 + sig[o_t2 + q] ** 2)
        if controller == ADAPTIVE:
            h = REFERENCE_SIZE + i * stride + THETA_HAT
            o_m1, o_m2, o_c = _row(h), _row(h + 1), _row(h + 2)
            m1, m2, c = fleet.params[i, 0], fleet.params[i, 1], fleet.params[i, 2]
            for q in range(uint64(slots)):
                norms[o_tilde + q] = np.sqrt((y[o_m1 + q] - m1) ** 2 + (y[o_m2 + q] - m2) ** 2 + (y[o_c + q] - c) ** 2)
        for q in range(slots):
            k = w.slot_lane[q]
            norm = norms[q]
            acc[a + OUT_FINAL_E, k] = norm
            if w.slot_sample[q] == 0:
                w.lane_float[LF_DISTANCE, k] = max(w.lane_float[LF_DISTANCE, k], norm)
            if norm < tolerance:
                if np.isnan(acc[a + OUT_SETTLE, k]):
                    acc[a + OUT_SETTLE, k] = w.t_sample[q]
            else:
                acc[a + OUT_SETTLE, k] = np.nan
            acc[a + OUT_PEAK_TAU, k] = max(acc[a + OUT_PEAK_TAU, k], norms[LANES + q])
            if controller == ADAPTIVE:
                acc[a + OUT_THETA_TILDE, k] = norms[2 * LANES + q]
    if states_out.shape[0] > 0:
        for q in range(slots):
            run = w.lane_int[LI_RUN, w.slot_lane[q]]
            for j in range(y.size // LANES):
                states_out[run, w.slot_sample[q], j] = y[j * LANES + q]


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _flush_samples(fleet, w, slots, tolerance, states_out) -> None:
    """The vector field at the ``slots`` interpolated samples, side by side, then each sample's
    outcomes into its lane's accumulators, in the order the samples were queued (per lane, time
    order)."""
    if fleet.controller == KINEMATIC:  # the outcomes need only e: no vector field
        _errors_lanes(fleet, w.y_sample, w.sig, 0, FULL_WIDTH)
    else:
        lanes_rhs(fleet, w.t_sample, w.y_sample, 0, w.dy_sample, 0, w.sig, w.scr, w.stack, w.known, 0, FULL_WIDTH)
    _record_samples(fleet, w, slots, tolerance, states_out)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _flush_full(fleet, w, slots, tolerance, states_out) -> int:
    """Evaluate the queued slots when all LANES are taken; the slots still queued."""
    if slots < LANES:
        return slots
    _flush_samples(fleet, w, slots, tolerance, states_out)
    return 0


@njit(cache=True, nogil=True, error_model="numpy")
def _queue_step_samples(x_sample, t_sample, slot_lane, slot_sample, t_out, first, take, sample, lane, t, h) -> None:
    """Queue output samples ``sample .. sample+take-1`` of lane ``lane``, whose step from ``t``
    is ``h``, in slots ``first ..``: their times, and their fractions of the step. The indices
    are unsigned: with signed ones, this loop compiled to gathers and scatters."""
    for q in range(uint64(first), uint64(first + take)):
        at = t_out[uint64(sample) + (q - uint64(first))]
        x_sample[q] = (at - t) / h
        t_sample[q] = at
        slot_lane[q] = lane
        slot_sample[q] = sample + int64(q - uint64(first))


@njit(cache=True, nogil=True, error_model="numpy")
def _sample_entries(fleet, w, src, entries, t_out, tolerance, states_out) -> None:
    """The output samples of columns ``0 .. entries-1`` of ``src``'s step tables (``w`` itself or
    the pending tables), from their dense output, queued a slot each (a lane's in time order) and
    evaluated LANES slots at a time into the accumulators of their lanes in ``w``."""
    n = src.y.size // LANES
    slots = 0
    for e in range(entries):
        sample, stop, lane = src.entry_first[e], src.entry_stop[e], src.entry_lane[e]
        t, h = src.lane_float[LF_T, e], src.h[e]
        while sample < stop:
            first = slots
            take = min(LANES - slots, stop - sample)
            _queue_step_samples(
                w.x_sample, w.t_sample, w.slot_lane, w.slot_sample, t_out, first, take, sample, lane, t, h
            )
            slots += take
            sample += take
            _interpolate_slots(src, n, e, first, take)
            slots = _flush_full(fleet, w, slots, tolerance, states_out)
    if slots > 0:
        _flush_samples(fleet, w, slots, tolerance, states_out)


@njit(cache=True, nogil=True, error_model="numpy")
def _defer(w, pw, k, p) -> None:
    """Copy what lane ``k``'s dense output needs of its accepted step (its state before and after,
    its step, stages 0 .. 12 and the samples it passed) into column ``p`` of the pending tables."""
    n = w.y.size // LANES
    for j in range(n):
        q, r = j * LANES + k, j * LANES + p
        pw.y[r] = w.y[q]
        pw.y_new[r] = w.y_new[q]
        pw.h_rows[r] = w.h_rows[q]
    for j in range((N_STAGES + 1) * n):
        pw.stages[j * LANES + p] = w.stages[j * LANES + k]
    pw.h[p] = w.h[k]
    pw.lane_float[LF_T, p] = w.lane_float[LF_T, k]
    pw.entry_lane[p] = k
    pw.entry_first[p] = w.entry_first[k]
    pw.entry_stop[p] = w.entry_stop[k]


@njit(cache=True, nogil=True, error_model="numpy")
def _flush_pending(fleet, w, pw, pending, t_out, tolerance, states_out) -> None:
    """The dense output of the ``pending`` deferred steps side by side (their three more stages,
    as in the lanes), then their output samples."""
    n = w.y.size // LANES
    _stages(fleet, pw, N_STAGES + 1, N_STAGES_EXTENDED, n, False)
    _dense_output(pw, n)
    _sample_entries(fleet, w, pw, pending, t_out, tolerance, states_out)


@njit(cache=True, nogil=True, error_model="numpy")
def _record_states(fleet, w, k, states, t_out, first, stop, tolerance, states_out) -> None:
    """The outcomes of lane ``k``'s run at output samples ``first .. stop-1``, whose states are
    rows ``first ..`` of ``states`` (computed elsewhere), through the sample slots."""
    slots = 0
    for sample in range(first, stop):
        for j in range(states.shape[1]):
            w.y_sample[j * LANES + slots] = states[sample, j]
        # its state is given: the fraction of a step (t = 0, h = 1) is not used
        _queue_step_samples(w.x_sample, w.t_sample, w.slot_lane, w.slot_sample, t_out, slots, 1, sample, k, 0.0, 1.0)
        slots = _flush_full(fleet, w, slots + 1, tolerance, states_out)
    if slots > 0:
        _flush_samples(fleet, w, slots, tolerance, states_out)


@njit(cache=True, nogil=True, error_model="numpy")
def _record_initial(fleet, w, k, y0s, t_out, tolerance, states_out) -> None:
    """The outcomes of lane ``k``'s run at its initial state, as its only sample (a run that stops
    within its first step: the scalar engine's rule, engine.simulation.integrate_compiled)."""
    run = w.lane_int[LI_RUN, k]
    _record_states(fleet, w, k, y0s[run : run + 1], t_out, 0, 1, tolerance, states_out)
    w.lane_int[LI_SAMPLE, k] = 1


@njit(cache=True, nogil=True, error_model="numpy")
def _finish_alone(fleet, w, k, t_out, t_end, rtol, atol, bound, max_steps, tolerance, states_out) -> None:
    """Run lane ``k``'s remaining steps in the scalar engine, from the start of a step (the same
    steps: the vector field and the sums are bit-equal), then its outcomes at the output times it
    passed, through the sample slots."""
    li, lf = w.lane_int, w.lane_float
    n = w.y.size // LANES
    y, f = np.empty(n), np.empty(n)
    for j in range(n):
        y[j] = w.y[j * LANES + k]
        f[j] = w.f[j * LANES + k]
    first = li[LI_SAMPLE, k]
    states = np.empty((t_out.size, n))
    status, t_stop, bad, samples, nfev, accepted, rejected = advance(
        fleet, y, f, lf[LF_T, k], lf[LF_H_ABS, k], t_end, t_out, first, rtol, atol, bound, max_steps,
        states, li[LI_NFEV, k], li[LI_ACCEPTED, k], li[LI_REJECTED, k],
    )  # fmt: skip
    _record_states(fleet, w, k, states, t_out, first, samples, tolerance, states_out)
    li[LI_STATUS, k] = status
    li[LI_BAD, k] = bad
    li[LI_SAMPLE, k] = samples
    li[LI_NFEV, k] = nfev
    li[LI_ACCEPTED, k] = accepted
    li[LI_REJECTED, k] = rejected
    lf[LF_T, k] = t_stop


def workspaces(fleet: FleetArrays, n: int) -> tuple[Workspace, Workspace]:
    """The tables of one call of :func:`integrate_runs` for states of ``n`` components: the
    lanes', and the pending tables, where accepted steps wait for their dense output until LANES
    of them are queued (when few lanes pass an output time in an attempt). The pending tables
    have their own step tables and share the rest."""
    rows, depth = n * LANES, max(fleet.stack.shape[0], 1)
    lanes = Workspace(
        y=np.zeros(rows),
        f=np.zeros(rows),
        y_new=np.zeros(rows),
        y_stage=np.zeros(rows),
        stages=np.zeros(N_STAGES_EXTENDED * rows),
        dense=np.zeros(INTERPOLATOR_POWER * rows),
        sig=np.zeros((fleet.parents.size + 1) * SIG_ROWS * LANES),
        scr=np.zeros(SCRATCH_ROWS * LANES),
        stack=np.zeros(2 * depth * LANES),
        known=np.zeros(3 * depth),
        t_table=np.zeros(TABLE_WIDTH),
        ref_table=np.zeros(REFERENCE_ROWS * TABLE_WIDTH),
        wide_stack=np.zeros(2 * depth * TABLE_WIDTH),
        t_eval=np.zeros(LANES),
        y_sample=np.zeros(rows),
        dy_sample=np.zeros(rows),
        t_sample=np.zeros(LANES),
        x_sample=np.zeros(LANES),
        slot_norms=np.zeros(3 * LANES),
        slot_lane=np.zeros(LANES, dtype=np.int64),
        slot_sample=np.zeros(LANES, dtype=np.int64),
        h=np.zeros(LANES),
        h_rows=np.zeros(rows),
        mask=np.zeros(LANES),
        sum5=np.zeros(LANES),
        sum3=np.zeros(LANES),
        err5=np.zeros(rows),
        err3=np.zeros(rows),
        dot_acc=np.zeros(48 * LANES),
        column=np.zeros(n),
        acc=np.zeros((fleet.parents.size * OUTCOMES, LANES)),
        lane_float=np.zeros((5, LANES)),
        lane_int=np.zeros((8, LANES), dtype=np.int64),
        entry_lane=np.arange(LANES, dtype=np.int64),  # each column holds its own lane's step
        entry_first=np.zeros(LANES, dtype=np.int64),
        entry_stop=np.zeros(LANES, dtype=np.int64),
    )
    pending = lanes._replace(
        y=np.zeros(rows),
        y_new=np.zeros(rows),
        stages=np.zeros(N_STAGES_EXTENDED * rows),
        dense=np.zeros(INTERPOLATOR_POWER * rows),
        h=np.zeros(LANES),
        h_rows=np.zeros(rows),
        lane_float=np.zeros((5, LANES)),
        entry_lane=np.zeros(LANES, dtype=np.int64),
        entry_first=np.zeros(LANES, dtype=np.int64),
        entry_stop=np.zeros(LANES, dtype=np.int64),
    )
    return lanes, pending


@njit(cache=True, nogil=True, error_model="numpy")
def integrate_runs(
    fleet: FleetArrays,
    lanes: Workspace,
    pending_tables: Workspace,
    y0s: np.ndarray,
    t_out: np.ndarray,
    rtol: float,
    atol: float,
    bound: float,
    max_steps: int,
    tolerance: float,
    out_int: np.ndarray,
    out_float: np.ndarray,
    out_robot: np.ndarray,
    states_out: np.ndarray,
    queue: np.ndarray,
    ended: np.ndarray,
    pool: Handovers,
) -> None:
    """Integrate the runs of ``y0s`` (R, n) that this thread takes from ``queue``, from
    ``t_out[0]`` to ``t_out[-1]``, LANES at a time; return when its lanes are empty and no run
    is published for it and none waits in the hand-over ``pool`` (see :class:`RunQueue`: several
    threads can share one queue and its pool).

    Each run follows dop853.integrate's rules on its own; per run it writes ``out_int`` (R, 7:
    status, bad component, nfev, accepted, rejected, samples, time stamp at its end),
    ``out_float`` (R, 2: t_stop, initial distance) and ``out_robot`` (R, N, 4: final |e|,
    settling time below ``tolerance``, peak |τ|, final |Θ̃|), then marks it in ``ended`` (R,).
    ``states_out`` (R, T, n) receives the sampled states when it has R rows (for tests; pass
    shape (0, 0, 0) otherwise). ``lanes`` and ``pending_tables`` are the workspaces of
    :func:`workspaces`, the thread's own.
    """
    n = y0s.shape[1]
    runs = y0s.shape[0]
    n_out = t_out.size
    t0, t_end = t_out[0], t_out[-1]
    # Every array below is a borrowed view (see borrowed) of an argument: its owner is the caller's.
    w = borrowed(lanes)
    pw = borrowed(pending_tables)
    fleet = borrowed(fleet)
    y0s, t_out, out_int, out_float, out_robot = borrowed((y0s, t_out, out_int, out_float, out_robot))
    states_out, queue, ended, pool = borrowed((states_out, queue, ended, pool))
    lf, li = w.lane_float, w.lane_int
    y, f, y_new, stages = w.y, w.f, w.y_new, w.stages
    active = 0
    pending = 0  # columns of the pending tables in use

    while True:
        # Prepare every active lane's attempt; retire finished lanes, refilling or compacting.
        k = 0
        takes = True  # whether a run may be published for this thread (asked again every attempt)
        while k < active or (active < LANES and takes):
            if k >= active:  # an empty lane: start the next run, if one is published
                run = _claim(queue)
                if run >= 0:
                    _start_lane(fleet, w, active, run, y0s, t0, t_end, rtol, atol)
                    active += 1
                elif active == 0 and _take_handed(w, 0, queue, pool, t_end):
                    active = 1  # a run handed over by a thread (this one or another): alone, below
                else:
                    takes = False
                continue
            if li[LI_STATUS, k] == RUNNING:
                flags = li[LI_FLAGS, k]
                if flags & FLAG_FRESH:  # the start of a step (dop853.integrate's outer loop)
                    if active < ALONE_BELOW and _exhausted(queue, runs):
                        if pending > 0:  # its deferred samples first: a lane's are in time order
                            _flush_pending(fleet, w, pw, pending, t_out, tolerance, states_out)
                            pending = 0
                        if flags & FLAG_HANDED:
                            _finish_alone(
                                fleet, w, k, t_out, t_end, rtol, atol, bound, max_steps, tolerance, states_out
                            )
                        else:  # to the pool, where the first thread with empty lanes takes it
                            _hand_over(w, k, queue, pool)
                            li[LI_STATUS, k] = HANDED_OVER
                    elif li[LI_ACCEPTED, k] >= max_steps:
                        li[LI_STATUS, k] = TOO_MANY_STEPS
                    else:
                        t = lf[LF_T, k]
                        lf[LF_MIN_STEP, k] = 10.0 * abs(np.nextafter(t, np.inf) - t)
                        if lf[LF_H_ABS, k] < lf[LF_MIN_STEP, k]:
                            lf[LF_H_ABS, k] = lf[LF_MIN_STEP, k]
                        flags = 0
                if li[LI_STATUS, k] == RUNNING:
                    if lf[LF_H_ABS, k] < lf[LF_MIN_STEP, k]:
                        li[LI_STATUS, k] = FAILED
                    else:
                        t = lf[LF_T, k]
                        t_new = t + lf[LF_H_ABS, k]
                        if t_new > t_end:
                            t_new = t_end
                        lf[LF_T_NEW, k] = t_new
                        w.h[k] = t_new - t
                        lf[LF_H_ABS, k] = abs(t_new - t)
                        li[LI_FLAGS, k] = flags & FLAG_REJECTED
            if li[LI_STATUS, k] != RUNNING:
                if pending > 0:  # deferred samples go to their lanes before a lane is retired or moved
                    _flush_pending(fleet, w, pw, pending, t_out, tolerance, states_out)
                    pending = 0
                if li[LI_STATUS, k] != HANDED_OVER:
                    if li[LI_SAMPLE, k] == 0:  # stopped within its first step: y0 is its sample at t_out[0]
                        _record_initial(fleet, w, k, y0s, t_out, tolerance, states_out)
                    _retire_lane(w, k, out_int, out_float, out_robot, ended)
                run = _claim(queue) if takes else -1
                if run >= 0:
                    _start_lane(fleet, w, k, run, y0s, t0, t_end, rtol, atol)
                else:
                    takes = False
                    active -= 1
                    if k < active:
                        _move_lane(w, active, k)
                continue  # prepare lane k again: a new run, or the one moved into it
            k += 1
        if active == 0:
            break

        # The 12 stages of every active lane, in lockstep, and the 13th at the new state.
        for j in range(n):
            o = _row(j)
            for k in range(uint64(LANES)):
                w.h_rows[o + k] = w.h[k]
        for q in range(uint64(n * LANES)):
            stages[q] = f[q]
        _stages(fleet, w, 1, N_STAGES, n, True)
        _combine(stages, n, N_STAGES, B, y, w.h_rows, y_new)
        # at the step's end: the table's last column (_stages from stage 1 to N_STAGES - 1, then the end)
        _given_rhs(fleet, w.ref_table, N_STAGES - 1, y_new, 0, stages, N_STAGES * n, w.sig, w.scr, 0, FULL_WIDTH)

        # SciPy's error norm, then each lane's own accept/reject and next step size.
        _error_sums(w, n, rtol, atol)
        sampled = 0  # accepted lanes whose step passed an output time
        for k in range(active, LANES):  # the inactive lanes keep the state they were left with
            w.mask[k] = 0.0
        for k in range(active):
            w.entry_first[k] = w.entry_stop[k] = 0
            li[LI_NFEV, k] += N_STAGES
            e5 = np.sqrt(w.sum5[k]) ** 2
            e3 = np.sqrt(w.sum3[k]) ** 2
            h = w.h[k]
            if e5 == 0.0 and e3 == 0.0:
                error_norm = 0.0
            else:
                error_norm = abs(h) * e5 / np.sqrt((e5 + 0.01 * e3) * n)
            flags = li[LI_FLAGS, k]
            w.mask[k] = 0.0
            if not np.isfinite(error_norm):
                bad = _first_bad_lane(y_new, 0, n, k, np.inf)
                for s in range(N_STAGES + 1):
                    if bad < 0:
                        bad = _first_bad_lane(stages, s * n, n, k, np.inf)
                li[LI_STATUS, k] = DIVERGED
                li[LI_BAD, k] = bad
                continue
            if error_norm < 1.0:
                if error_norm == 0.0:
                    factor = MAX_FACTOR
                else:
                    factor = min(MAX_FACTOR, SAFETY * error_norm**ERROR_EXPONENT)
                if flags & FLAG_REJECTED:
                    factor = min(1.0, factor)
                lf[LF_H_ABS, k] *= factor
                flags |= FLAG_ACCEPT
                w.mask[k] = 1.0
                sample = li[LI_SAMPLE, k]
                stop = sample
                while stop < n_out and t_out[stop] <= lf[LF_T_NEW, k]:
                    stop += 1
                if stop > sample:
                    w.entry_first[k], w.entry_stop[k] = sample, stop
                    li[LI_SAMPLE, k] = stop
                    li[LI_NFEV, k] += N_STAGES_EXTENDED - N_STAGES - 1
                    sampled += 1
            else:
                lf[LF_H_ABS, k] *= max(MIN_FACTOR, SAFETY * error_norm**ERROR_EXPONENT)
                flags |= FLAG_REJECTED
                li[LI_REJECTED, k] += 1
            li[LI_FLAGS, k] = flags

        if 2 * sampled > LANES:
            # Most lanes passed an output time: three more stages for all lanes at once, DOP853's
            # dense output, then the samples (after those still pending: a lane's in time order).
            if pending > 0:
                _flush_pending(fleet, w, pw, pending, t_out, tolerance, states_out)
                pending = 0
            _stages(fleet, w, N_STAGES + 1, N_STAGES_EXTENDED, n, False)
            _dense_output(w, n)
            _sample_entries(fleet, w, w, active, t_out, tolerance, states_out)
        elif sampled > 0:
            # A few did (the adaptive loop's short steps): their steps wait in the pending tables,
            # whose dense output is computed LANES steps at a time, not for every lane each time.
            if pending + sampled > LANES:
                _flush_pending(fleet, w, pw, pending, t_out, tolerance, states_out)
                pending = 0
            for k in range(active):
                if w.entry_stop[k] > w.entry_first[k]:
                    _defer(w, pw, k, pending)
                    pending += 1

        # Accepted lanes move on; a state past the bound stops its run (dop853.integrate's checks).
        mask = w.mask
        o_new = _row(N_STAGES * n)
        for j in range(n):
            o = _row(j)
            for k in range(uint64(LANES)):
                accept = mask[k] != 0.0
                y[o + k] = y_new[o + k] if accept else y[o + k]
                f[o + k] = stages[o_new + o + k] if accept else f[o + k]
        for k in range(active):
            if mask[k] == 0.0:
                continue
            li[LI_ACCEPTED, k] += 1
            lf[LF_T, k] = lf[LF_T_NEW, k]
            li[LI_FLAGS, k] = FLAG_FRESH
            bad = _first_bad_lane(y, 0, n, k, bound)
            if bad >= 0:
                li[LI_STATUS, k] = DIVERGED
                li[LI_BAD, k] = bad
            elif lf[LF_T, k] >= t_end:
                li[LI_STATUS, k] = FINISHED


# --------------------------------------------------------------------------------------------
# From Python
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EnsembleRuns:
    """What :func:`simulate_runs` reports of each run (R runs, N robots)."""

    status: np.ndarray  # (R,) dop853's codes: FINISHED, DIVERGED, FAILED, TOO_MANY_STEPS; or NOT_STARTED
    t_stop: np.ndarray  # (R,)
    bad_component: np.ndarray  # (R,) state index that diverged, else -1
    nfev: np.ndarray  # (R,)
    accepted: np.ndarray  # (R,)
    rejected: np.ndarray  # (R,)
    samples: np.ndarray  # (R,) output samples reached
    initial_distance: np.ndarray  # (R,) max_i |e_i(0)|
    final_e: np.ndarray  # (R, N)
    settle_time: np.ndarray  # (R, N), NaN: never settled, or the run did not finish
    peak_tau: np.ndarray  # (R, N)
    final_theta_tilde: np.ndarray  # (R, N), NaN unless adaptive
    retired_at: np.ndarray  # (R,) time_stamp() when the run ended (timing only)
    states: np.ndarray | None  # (R, T, n) sampled states when asked for (tests), else None


@njit(cache=True, nogil=True)
def _harvest(ended: np.ndarray, out: np.ndarray) -> int:
    """The runs marked ended since the last harvest, into ``out``; their count. One thread
    harvests a queue: it reads each mark with acquire (so the run's results are visible to it)
    and marks the run read."""
    count = 0
    for run in range(ended.size):
        if load_acquire(ended, run) == ENDED:
            ended[run] = HARVESTED
            out[count] = run
            count += 1
    return count


class RunQueue:
    """Runs of one fleet integrated by the lanes of one or more threads, which take them in order
    from one queue as their initial states are published. A thread whose lanes free up takes the
    next run, so the threads end together, and the call drains its lanes once, not once a batch
    (adaptive study of 200 runs on 2 threads: 9.5 s as 2 batches, 12.9 s as 4). Its last runs
    wait in a hand-over pool (:class:`Handovers`) for any thread to finish them alone, longest
    first: the threads share the scalar tail too (the same study 8.4-8.6 s against 9.3-10.1 s).

    Write initial states into rows of :attr:`y0s` and :meth:`publish` them; :meth:`start`
    threads (or :meth:`work` in the calling one); :meth:`harvest` gives the runs ended since it
    was last asked, whose :meth:`results` are then final; :meth:`stop` leaves the runs not taken
    (status NOT_STARTED) and lets the runs under way end; :meth:`wait` for the threads to end.
    """

    def __init__(
        self,
        fleet: FleetArrays,
        runs: int,
        n: int,
        times: np.ndarray,
        solver: Solver,
        settle_tolerance: float = SETTLE_TOLERANCE,
        keep_states: bool = False,
    ) -> None:
        if not fleet.body_coordinates:
            raise ValueError("the ensemble engine integrates the paper's body coordinates only (velocity_map = I)")
        self.fleet = fleet
        self.times = np.ascontiguousarray(times, dtype=float)
        self.solver = solver
        self.settle_tolerance = float(settle_tolerance)
        self.keep_states = keep_states
        self.y0s = np.zeros((runs, n))
        self.out_int = np.zeros((runs, INT_RESULTS), dtype=np.int64)
        self.out_int[:, RES_STATUS] = NOT_STARTED
        self.out_int[:, RES_BAD] = -1
        self.out_float = np.full((runs, FLOAT_RESULTS), np.nan)
        self.out_robot = np.full((runs, fleet.parents.size, OUTCOMES), np.nan)
        self.states = np.full((runs, self.times.size, n), np.nan) if keep_states else np.zeros((0, 0, 0))
        self.queue = np.zeros(QUEUE_SIZE, dtype=np.int64)
        self.ended = np.zeros(runs, dtype=np.int64)
        # rows for every run: a run is handed over at most once (at most 4 a thread at a time)
        self.pool = Handovers(
            y=np.zeros((n, runs)),
            f=np.zeros((n, runs)),
            lane_float=np.zeros((5, runs)),
            lane_int=np.zeros((8, runs), dtype=np.int64),
            acc=np.zeros((fleet.parents.size * OUTCOMES, runs)),
            runs=np.zeros(runs, dtype=np.int64),
        )
        self._harvested = np.zeros(runs, dtype=np.int64)
        self._changed = threading.Condition()  # a publish, a stop, a thread's end
        self._threads: list[threading.Thread] = []
        self._working = 0
        self._in_lanes = 0  # threads inside integrate_runs: they may hand runs over
        self._errors: list[BaseException] = []

    @property
    def taken(self) -> int:
        """Runs the threads have taken so far."""
        return int(self.queue[Q_NEXT])

    def publish(self, count: int) -> None:
        """Rows ``0 .. count-1`` of :attr:`y0s` hold their runs' initial states: threads may take them."""
        publish(self.queue, Q_PUBLISHED, count)
        with self._changed:
            self._changed.notify_all()

    def stop(self) -> None:
        """Take no more runs; those under way end (their results are kept)."""
        publish(self.queue, Q_STOP, 1)
        with self._changed:
            self._changed.notify_all()

    def _exhausted(self) -> bool:
        return _exhausted(self.queue, self.y0s.shape[0])

    def _again(self) -> bool:
        """Whether a thread whose lanes emptied has more to do (wait for it under ``_changed``):
        a run handed over, a run published, or, while other threads still have lanes, their
        hand-overs to come (looked for every millisecond: compiled code cannot notify)."""
        while True:
            if self.queue[Q_HANDED] > 0:
                return True
            if not self._exhausted():
                if self.queue[Q_NEXT] < self.queue[Q_PUBLISHED]:
                    return True
                self._changed.wait()  # a publish or a stop notifies
            elif self._in_lanes == 0:
                return False
            else:
                self._changed.wait(0.001)

    def work(self) -> None:
        """Integrate runs in this thread, with lanes of its own, until none is left to take."""
        fleet = self.fleet._replace(stack=np.empty_like(self.fleet.stack))  # its signal workspace
        tables = workspaces(fleet, self.y0s.shape[1])
        solver = self.solver
        arguments = (float(solver.rtol), float(solver.atol), float(solver.divergence_bound), int(solver.max_steps))
        while True:
            with self._changed:
                self._in_lanes += 1
            try:
                integrate_runs(
                    fleet, *tables, self.y0s, self.times, *arguments, self.settle_tolerance,
                    self.out_int, self.out_float, self.out_robot, self.states, self.queue, self.ended, self.pool,
                )  # fmt: skip
            except BaseException:
                self.stop()  # the others end their runs under way, and wait raises this
                raise
            finally:
                with self._changed:  # its lanes are empty (or it failed): the others need not wait
                    self._in_lanes -= 1
                    self._changed.notify_all()
            with self._changed:  # wait for more, or end
                if not self._again():
                    return

    def _thread(self) -> None:
        try:
            self.work()
        except BaseException as error:  # raised again by wait
            self._errors.append(error)
        finally:
            with self._changed:
                self._working -= 1
                self._changed.notify_all()

    def start(self, threads: int) -> None:
        """Start ``threads`` threads (daemons) working on the queue."""
        # Compile (or load) the kernel here first, before any other thread runs: compiled by the
        # first of two new threads, its first use took 320 s instead of 223 s (cold cache).
        RunQueue(self.fleet, 0, self.y0s.shape[1], self.times, self.solver, self.settle_tolerance).work()
        for _ in range(threads):
            thread = threading.Thread(target=self._thread, name="leaderfollower-lanes", daemon=True)
            with self._changed:
                self._working += 1
            self._threads.append(thread)
            thread.start()

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until every thread started has ended (at most ``timeout`` s); whether they have.
        Raises what a thread raised."""
        with self._changed:
            ended = self._changed.wait_for(lambda: self._working == 0, timeout)
        if ended:
            for thread in self._threads:
                thread.join()
            if self._errors:
                raise self._errors[0]
        return ended

    def harvest(self) -> np.ndarray:
        """Indices of the runs ended since the last call (from one thread), whose results are final."""
        return self._harvested[: _harvest(self.ended, self._harvested)].copy()

    def results(self, runs: np.ndarray | slice = slice(None)) -> EnsembleRuns:
        """What the runs ``runs`` (indices into :attr:`y0s`) gave, as copies."""
        out_int, out_float, out_robot = self.out_int[runs], self.out_float[runs], self.out_robot[runs]
        return EnsembleRuns(
            status=out_int[:, RES_STATUS].copy(),
            t_stop=out_float[:, RES_T_STOP].copy(),
            bad_component=out_int[:, RES_BAD].copy(),
            nfev=out_int[:, RES_NFEV].copy(),
            accepted=out_int[:, RES_ACCEPTED].copy(),
            rejected=out_int[:, RES_REJECTED].copy(),
            samples=out_int[:, RES_SAMPLES].copy(),
            initial_distance=out_float[:, RES_DISTANCE].copy(),
            final_e=out_robot[:, :, OUT_FINAL_E].copy(),
            settle_time=out_robot[:, :, OUT_SETTLE].copy(),
            peak_tau=out_robot[:, :, OUT_PEAK_TAU].copy(),
            final_theta_tilde=out_robot[:, :, OUT_THETA_TILDE].copy(),
            retired_at=out_int[:, RES_RETIRED].copy(),
            states=self.states[runs].copy() if self.keep_states else None,
        )


def simulate_runs(
    fleet: FleetArrays,
    y0s: np.ndarray,
    times: np.ndarray,
    solver: Solver,
    settle_tolerance: float = SETTLE_TOLERANCE,
    keep_states: bool = False,
    threads: int = 1,
) -> EnsembleRuns:
    """Integrate the runs ``y0s`` (R, n) of one fleet over ``times`` and return their outcomes.

    Every run takes the steps :func:`leaderfollower.engine.dop853.integrate` takes for it alone
    (to rounding), and its outcomes are those of :func:`leaderfollower.engine.results.outcome` on
    its samples at ``times``, with ``settle_tolerance``. ``threads`` threads share the runs (1:
    the calling thread alone); the results do not depend on how many.
    """
    runs, n = np.shape(y0s)
    queue = RunQueue(fleet, runs, n, times, solver, settle_tolerance, keep_states)
    queue.y0s[:] = y0s
    queue.publish(runs)
    if threads <= 1:
        queue.work()
    else:
        queue.start(threads)
        queue.wait()
    return queue.results()
