"""The ensemble engine: many runs of one scenario side by side in SIMD lanes, each with its own steps.

A Monte-Carlo study is many independent integrations of the same vector field from different
initial states. :func:`integrate_runs` keeps ``LANES`` of them in flight: every state is stored
structure-of-arrays, ``(component, lane)`` with the lanes contiguous, so that one pass of the
vector field computes all lanes at once and LLVM turns the lane loop into vector instructions.

- **Each lane is its own DOP853.** All lanes compute the 12 stages of an *attempt* in lockstep;
  then every lane applies SciPy's error norm, accept/reject and step-size rule on its own (the
  rules of :mod:`leaderfollower.engine.dop853`), from its own initial step. Lanes are in lockstep
  in attempts, not in time: no run takes a step it would not take alone. The stage sums run in
  a fixed order instead of BLAS's, so a run agrees with the scalar engine to rounding; in rare
  runs a rounding difference flips one accept decision near the tolerance.
- **Refill and compaction.** A finished lane takes the next run of the batch; when none is left,
  the last active lane moves into the gap, so the active lanes are always ``0 .. active-1`` and
  no lane computes while masked.
- **Branch-free vector field.** The paper's closed loop (:mod:`leaderfollower.core.closedloop`)
  written per lane: the series of ``sinc`` (10) near 0, the dead zone of ``F`` (12) and
  ``|e| = 0`` in ``d|e|/dt`` are selects between two finite values, and ``sin``/``cos`` are
  :func:`leaderfollower.engine._sincos.sincos`, so the loop body has no calls and no branches.
- **Outcomes inside the loop.** At each output time the lane's state is interpolated (DOP853's
  dense output), the vector field gives its errors and torques, and the final ``|e|``, settling
  time, peak ``|τ|`` and final ``|Θ̃|`` are accumulated exactly as
  :func:`leaderfollower.engine.results.outcome` computes them from stored samples; no trajectory
  is stored.

Compiled with ``cache=True``: later processes load the machine code (tests/test_ensemble.py
checks that the lane loop of the compiled kernel holds vector instructions).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, uint64

from leaderfollower.core.closedloop import FleetArrays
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
from leaderfollower.engine._sincos import sincos
from leaderfollower.engine.dop853 import (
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
    E3,
    E5,
)
from leaderfollower.engine.dop853 import DIVERGED as DIVERGED
from leaderfollower.signals.expressions import (
    OP_ABS,
    OP_ADD,
    OP_CONST,
    OP_COS,
    OP_DIV,
    OP_EXP,
    OP_LOG,
    OP_MUL,
    OP_NEG,
    OP_POW,
    OP_SIN,
    OP_SPLINE,
    OP_SQRT,
    OP_SUB,
    OP_TAN,
    OP_TANH,
    OP_TIME,
)
from leaderfollower.signals.reference import SIGNAL_OMEGA, SIGNAL_P, SIGNAL_V

LANES = 8
"""Runs integrated side by side by one thread (a compile-time constant of the kernels)."""

RUNNING = -1  # lane status while its run is under way (the others are dop853's codes)

# Rows per robot of the lanes' signal table: what followers read of their leader and what the
# outcomes read of every robot. The reference has the last block (its v, ω and their rates).
SIG_V, SIG_W, SIG_AV, SIG_AW, SIG_E, SIG_TAU = 0, 1, 2, 3, 4, 7
SIG_ROWS = 9
# Rows of the reference signals: v_r, v̇_r, ω_r, ω̇_r, p, ṗ.
REF_V, REF_W, REF_P = 0, 2, 4

_SERIES_BELOW = 2e-2  # as core.control.sinc: |s| under which φ and φ' use their Taylor series
_STRIDES = np.array(STRIDE)

# Outcome accumulators per robot (rows of ``acc``, robot-major) and the columns of the results.
OUT_FINAL_E, OUT_SETTLE, OUT_PEAK_TAU, OUT_THETA_TILDE = 0, 1, 2, 3
OUTCOMES = 4
# Integer results per run.
RES_STATUS, RES_BAD, RES_NFEV, RES_ACCEPTED, RES_REJECTED, RES_SAMPLES = 0, 1, 2, 3, 4, 5
INT_RESULTS = 6
# Float results per run.
RES_T_STOP, RES_DISTANCE = 0, 1
FLOAT_RESULTS = 2


# --------------------------------------------------------------------------------------------
# The vector field of all lanes
# --------------------------------------------------------------------------------------------


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _signal_lanes(ops, consts, start, index, t, lo, hi, breaks, coeffs, stack, out, row) -> None:
    """Program ``index`` of the signal bank at each lane's time ``t[k]``, with its exact derivative
    (dual numbers, as :func:`leaderfollower.signals.expressions.eval_signal`), into ``out[row]``
    and ``out[row + 1]``. ``stack`` is a (depth, 2, LANES) workspace."""
    sp = 0
    for q in range(start[index], start[index + 1]):
        op = ops[q, 0]
        arg = ops[q, 1]
        if op == OP_CONST:
            value = consts[arg]
            for k in range(uint64(lo), uint64(hi)):
                stack[sp, 0, k] = value
                stack[sp, 1, k] = 0.0
            sp += 1
        elif op == OP_TIME:
            for k in range(uint64(lo), uint64(hi)):
                stack[sp, 0, k] = t[k]
                stack[sp, 1, k] = 1.0
            sp += 1
        elif op == OP_SPLINE:
            last = breaks.shape[0] - 2
            for k in range(uint64(lo), uint64(hi)):
                j = np.searchsorted(breaks, t[k], side="right") - 1
                j = 0 if j < 0 else (last if j > last else j)
                dx = t[k] - breaks[j]
                c0, c1, c2, c3 = coeffs[0, j, arg], coeffs[1, j, arg], coeffs[2, j, arg], coeffs[3, j, arg]
                stack[sp, 0, k] = ((c0 * dx + c1) * dx + c2) * dx + c3
                stack[sp, 1, k] = (3.0 * c0 * dx + 2.0 * c1) * dx + c2
            sp += 1
        elif op <= OP_DIV:
            sp -= 1
            b, a = sp, sp - 1
            if op == OP_ADD:
                for k in range(uint64(lo), uint64(hi)):
                    stack[a, 0, k] = stack[a, 0, k] + stack[b, 0, k]
                    stack[a, 1, k] = stack[a, 1, k] + stack[b, 1, k]
            elif op == OP_SUB:
                for k in range(uint64(lo), uint64(hi)):
                    stack[a, 0, k] = stack[a, 0, k] - stack[b, 0, k]
                    stack[a, 1, k] = stack[a, 1, k] - stack[b, 1, k]
            elif op == OP_MUL:
                for k in range(uint64(lo), uint64(hi)):
                    va, da, vb, db = stack[a, 0, k], stack[a, 1, k], stack[b, 0, k], stack[b, 1, k]
                    stack[a, 0, k] = va * vb
                    stack[a, 1, k] = da * vb + va * db
            else:
                for k in range(uint64(lo), uint64(hi)):
                    va, da, vb, db = stack[a, 0, k], stack[a, 1, k], stack[b, 0, k], stack[b, 1, k]
                    stack[a, 0, k] = va / vb
                    stack[a, 1, k] = (da * vb - va * db) / (vb * vb)
        else:
            a = sp - 1
            if op == OP_SIN:
                for k in range(uint64(lo), uint64(hi)):
                    s, c = sincos(stack[a, 0, k])
                    stack[a, 1, k] = c * stack[a, 1, k]
                    stack[a, 0, k] = s
            elif op == OP_COS:
                for k in range(uint64(lo), uint64(hi)):
                    s, c = sincos(stack[a, 0, k])
                    stack[a, 1, k] = -s * stack[a, 1, k]
                    stack[a, 0, k] = c
            elif op == OP_NEG:
                for k in range(uint64(lo), uint64(hi)):
                    stack[a, 0, k] = -stack[a, 0, k]
                    stack[a, 1, k] = -stack[a, 1, k]
            elif op == OP_SQRT:
                for k in range(uint64(lo), uint64(hi)):
                    value = np.sqrt(stack[a, 0, k])
                    stack[a, 1, k] = stack[a, 1, k] / (2.0 * value)
                    stack[a, 0, k] = value
            else:  # the rarer functions: libm, one lane at a time
                for k in range(uint64(lo), uint64(hi)):
                    va, da = stack[a, 0, k], stack[a, 1, k]
                    if op == OP_POW:
                        c = consts[arg]
                        value = va**c
                        deriv = 0.0 if c == 0.0 else c * va ** (c - 1.0) * da
                    elif op == OP_TAN:
                        value = np.tan(va)
                        cosine = np.cos(va)
                        deriv = da / (cosine * cosine)
                    elif op == OP_EXP:
                        value = np.exp(va)
                        deriv = value * da
                    elif op == OP_LOG:
                        value = np.log(va)
                        deriv = da / va
                    elif op == OP_TANH:
                        value = np.tanh(va)
                        deriv = (1.0 - value * value) * da
                    elif op == OP_ABS:
                        value = abs(va)
                        deriv = np.sign(va) * da
                    else:  # unreachable: pack_signals validates every opcode
                        value = np.nan
                        deriv = np.nan
                    stack[a, 0, k] = value
                    stack[a, 1, k] = deriv
    for k in range(uint64(lo), uint64(hi)):
        out[row, k] = stack[0, 0, k]
        out[row + 1, k] = stack[0, 1, k]


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _robot_lanes(controller, fleet, i, lo, hi, y, dy, sig, ref) -> None:
    """Robot ``i``'s rates and signals in lanes ``lo .. hi-1`` (its leader's are already in ``sig``).

    The equations of :func:`leaderfollower.core.closedloop.fleet_rhs`, with the same operations
    in the same order, written without branches or calls: (5), (6), (10), its rate, (11)-(12),
    and (22) or (24)-(25), then (1)-(3).
    """
    stride = _STRIDES[controller]
    base = REFERENCE_SIZE + i * stride
    leader = fleet.parents[i]
    pose = 0 if leader < 0 else REFERENCE_SIZE + leader * stride  # the reference's pose is rows 0..2
    n_robots = fleet.parents.size
    lead = (n_robots if leader < 0 else leader) * SIG_ROWS
    own = i * SIG_ROWS
    rho_row = base + (RHO_KINEMATIC if controller == KINEMATIC else RHO)
    d_x, d_y = fleet.offsets[i, 0], fleet.offsets[i, 1]
    kx, ky, kth, kd, gamma = fleet.gains[i, 0], fleet.gains[i, 1], fleet.gains[i, 2], fleet.gains[i, 3], fleet.gains[i, 4]
    m1, m2, c = fleet.params[i, 0], fleet.params[i, 1], fleet.params[i, 2]
    b00, b01, b10, b11 = fleet.b_inverse[i, 0, 0], fleet.b_inverse[i, 0, 1], fleet.b_inverse[i, 1, 0], fleet.b_inverse[i, 1, 1]
    threshold = fleet.f_threshold
    for k in range(uint64(lo), uint64(hi)):
        p, p_dot = ref[REF_P, k], ref[REF_P + 1, k]
        v_l, w_l, v_l_dot, w_l_dot = sig[lead + SIG_V, k], sig[lead + SIG_W, k], sig[lead + SIG_AV, k], sig[lead + SIG_AW, k]
        theta = y[base + THETA, k]
        rho = y[rho_row, k]
        sin_t, cos_t = sincos(theta)
        # (5): the leader's offset pose in the follower's frame
        p_x = y[pose + X, k] - y[base + X, k] - d_x
        p_y = y[pose + Y, k] - y[base + Y, k] - d_y
        e_th = y[pose + THETA, k] - theta
        e_x = cos_t * p_x + sin_t * p_y
        e_y = -sin_t * p_x + cos_t * p_y
        sin_e, cos_e = sincos(e_th)
        # φ(e_θ) and φ'(e_θ), the series near 0 (core.control.sinc, sinc_derivative)
        small = abs(e_th) < _SERIES_BELOW
        s2 = e_th * e_th
        safe = 1.0 if small else e_th
        phi = 1.0 - s2 / 6.0 * (1.0 - s2 / 20.0 * (1.0 - s2 / 42.0)) if small else sin_e / safe
        phi_dot = -e_th / 3.0 * (1.0 - s2 / 10.0 * (1.0 - s2 / 28.0)) if small else (e_th * cos_e - sin_e) / (safe * safe)
        # (10)
        n = np.sqrt(e_x * e_x + e_y * e_y)
        v_s = v_l * cos_e + kx * e_x
        w_s = w_l + kth * e_th + ky * e_y * v_l * phi + rho * ky * p * n
        if controller == KINEMATIC:
            v, w = v_s, w_s
        else:
            v, w = y[base + V, k], y[base + OMEGA, k]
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
        dy[base + X, k] = v * cos_t
        dy[base + Y, k] = v * sin_t
        dy[base + THETA, k] = w
        if controller == KINEMATIC:
            u1 = u2 = 0.0
            a_v, a_w = vd_s, wd_s
            dy[base + RHO_KINEMATIC, k] = rho_dot
        else:
            if controller == ADAPTIVE:  # (24)-(25)
                h = base + THETA_HAT
                f11, f12, f13 = vd_s, wd_s, w * w_s
                f21, f22, f23 = wd_s, vd_s, -w * v_s
                u1 = f11 * y[h, k] + f12 * y[h + 1, k] + f13 * y[h + 2, k] - kd * v_t
                u2 = f21 * y[h, k] + f22 * y[h + 1, k] + f23 * y[h + 2, k] - kd * w_t
                dy[h, k] = -gamma * (f11 * v_t + f21 * w_t)
                dy[h + 1, k] = -gamma * (f12 * v_t + f22 * w_t)
                dy[h + 2, k] = -gamma * (f13 * v_t + f23 * w_t)
            else:  # (22)
                u1 = m1 * vd_s + m2 * wd_s + c * w * w_s - kd * v_t
                u2 = m2 * vd_s + m1 * wd_s + -c * w * v_s - kd * w_t
            # (2)
            r1, r2 = u1 - c * w * w, u2 - -c * w * v
            det = m1 * m1 - m2 * m2
            a_v, a_w = (m1 * r1 - m2 * r2) / det, (m1 * r2 - m2 * r1) / det
            dy[base + V, k] = a_v
            dy[base + OMEGA, k] = a_w
            dy[base + RHO, k] = rho_dot
        sig[own + SIG_V, k] = v
        sig[own + SIG_W, k] = w
        sig[own + SIG_AV, k] = a_v
        sig[own + SIG_AW, k] = a_w
        sig[own + SIG_E, k] = e_th
        sig[own + SIG_E + 1, k] = e_x
        sig[own + SIG_E + 2, k] = e_y
        sig[own + SIG_TAU, k] = b00 * u1 + b01 * u2  # (3): τ = B⁻¹ u
        sig[own + SIG_TAU + 1, k] = b10 * u1 + b11 * u2


@njit(cache=True, nogil=True, error_model="numpy")
def lanes_rhs(fleet: FleetArrays, t, y, dy, sig, ref, stack, lo: int, hi: int) -> None:
    """``ẏ`` of lanes ``lo .. hi-1``: ``y``, ``dy`` (n, LANES), each lane at its own time ``t[k]``.

    Fills ``sig`` ((N + 1) * SIG_ROWS, LANES) with every robot's actual and leader-facing
    signals, ``ref`` (6, LANES) with the reference signals; ``stack`` is the signal workspace.
    """
    ops, consts, start, breaks, coeffs = fleet.ops, fleet.consts, fleet.start, fleet.breaks, fleet.coeffs
    _signal_lanes(ops, consts, start, SIGNAL_V, t, lo, hi, breaks, coeffs, stack, ref, REF_V)
    _signal_lanes(ops, consts, start, SIGNAL_OMEGA, t, lo, hi, breaks, coeffs, stack, ref, REF_W)
    _signal_lanes(ops, consts, start, SIGNAL_P, t, lo, hi, breaks, coeffs, stack, ref, REF_P)
    reference = fleet.parents.size * SIG_ROWS
    for k in range(uint64(lo), uint64(hi)):
        sin_r, cos_r = sincos(y[2, k])
        v_r, w_r = ref[REF_V, k], ref[REF_W, k]
        dy[0, k] = v_r * cos_r
        dy[1, k] = v_r * sin_r
        dy[2, k] = w_r
        sig[reference + SIG_V, k] = v_r
        sig[reference + SIG_W, k] = w_r
        sig[reference + SIG_AV, k] = ref[REF_V + 1, k]
        sig[reference + SIG_AW, k] = ref[REF_W + 1, k]
    controller = fleet.controller
    for i in fleet.order:
        if controller == KINEMATIC:
            _robot_lanes(KINEMATIC, fleet, i, lo, hi, y, dy, sig, ref)
        elif controller == DYNAMIC:
            _robot_lanes(DYNAMIC, fleet, i, lo, hi, y, dy, sig, ref)
        else:
            _robot_lanes(ADAPTIVE, fleet, i, lo, hi, y, dy, sig, ref)


# --------------------------------------------------------------------------------------------
# The integrator of all lanes
# --------------------------------------------------------------------------------------------


class Workspace(NamedTuple):
    """The arrays of one batch's lanes (allocated once per call of :func:`integrate_runs`)."""

    y: np.ndarray  # (n, LANES) state of each lane
    f: np.ndarray  # (n, LANES) ẏ at that state
    y_new: np.ndarray
    y_stage: np.ndarray
    stages: np.ndarray  # (16, n, LANES)
    dense: np.ndarray  # (7, n, LANES)
    sig: np.ndarray
    ref: np.ndarray
    stack: np.ndarray
    t_eval: np.ndarray  # (LANES,) time of each lane's current evaluation
    acc: np.ndarray  # (N * OUTCOMES, LANES) outcome accumulators
    lane_float: np.ndarray  # (8, LANES): t, h_abs, h, t_new, min_step, distance, x, error norm
    lane_int: np.ndarray  # (8, LANES): run, status, bad, nfev, accepted, rejected, sample, flags


# rows of lane_float and lane_int
LF_T, LF_H_ABS, LF_H, LF_T_NEW, LF_MIN_STEP, LF_DISTANCE, LF_X, LF_ERROR = range(8)
LI_RUN, LI_STATUS, LI_BAD, LI_NFEV, LI_ACCEPTED, LI_REJECTED, LI_SAMPLE, LI_FLAGS = range(8)
FLAG_FRESH, FLAG_REJECTED, FLAG_ACCEPT, FLAG_SAMPLE = 1, 2, 4, 8


@njit(cache=True, nogil=True, error_model="numpy")
def _first_bad_lane(a, k: int, bound: float) -> int:
    """Index of the first component of lane ``k`` of ``a`` (n, LANES) not finite or past ``bound``."""
    for j in range(a.shape[0]):
        if not np.isfinite(a[j, k]) or abs(a[j, k]) > bound:
            return j
    return -1


@njit(cache=True, nogil=True, error_model="numpy")
def _start_lane(fleet, w, k, run, y0s, t0, t_end, rtol, atol) -> None:
    """Load run ``run`` into lane ``k``: f(t0, y0) and the initial step (dop853.integrate's rule)."""
    n = y0s.shape[1]
    y, f, y_stage, stages = w.y, w.f, w.y_stage, w.stages
    lf, li = w.lane_float, w.lane_int
    for j in range(n):
        y[j, k] = y0s[run, j]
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
    lanes_rhs(fleet, w.t_eval, y, f, w.sig, w.ref, w.stack, k, k + 1)
    li[LI_NFEV, k] = 1
    bad = _first_bad_lane(f, k, np.inf)
    if bad >= 0:
        li[LI_STATUS, k] = DIVERGED
        li[LI_BAD, k] = bad
        lf[LF_T, k] = t0
        return
    interval = abs(t_end - t0)
    d0 = d1 = 0.0
    for j in range(n):
        scale = atol + abs(y[j, k]) * rtol
        d0 += (y[j, k] / scale) ** 2
        d1 += (f[j, k] / scale) ** 2
    d0, d1 = np.sqrt(d0) / n**0.5, np.sqrt(d1) / n**0.5
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    h0 = min(h0, interval)
    for j in range(n):
        y_stage[j, k] = y[j, k] + h0 * f[j, k]
    w.t_eval[k] = t0 + h0
    lanes_rhs(fleet, w.t_eval, y_stage, stages[1], w.sig, w.ref, w.stack, k, k + 1)
    li[LI_NFEV, k] = 2
    d2 = 0.0
    for j in range(n):
        scale = atol + abs(y[j, k]) * rtol
        d2 += ((stages[1, j, k] - f[j, k]) / scale) ** 2
    d2 = np.sqrt(d2) / n**0.5 / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1.0 / 8.0)
    lf[LF_H_ABS, k] = min(100.0 * h0, h1, interval)


@njit(cache=True, nogil=True, error_model="numpy")
def _move_lane(w, src: int, dst: int) -> None:
    """Copy everything that persists between attempts from lane ``src`` to lane ``dst``."""
    for j in range(w.y.shape[0]):
        w.y[j, dst] = w.y[j, src]
        w.f[j, dst] = w.f[j, src]
    for r in range(w.acc.shape[0]):
        w.acc[r, dst] = w.acc[r, src]
    for r in range(w.lane_float.shape[0]):
        w.lane_float[r, dst] = w.lane_float[r, src]
    for r in range(w.lane_int.shape[0]):
        w.lane_int[r, dst] = w.lane_int[r, src]


@njit(cache=True, nogil=True, error_model="numpy")
def _retire_lane(w, k, out_int, out_float, out_robot) -> None:
    """Write the results of lane ``k``'s finished run."""
    li, lf = w.lane_int, w.lane_float
    run = li[LI_RUN, k]
    status = li[LI_STATUS, k]
    out_int[run, RES_STATUS] = status
    out_int[run, RES_BAD] = li[LI_BAD, k]
    out_int[run, RES_NFEV] = li[LI_NFEV, k]
    out_int[run, RES_ACCEPTED] = li[LI_ACCEPTED, k]
    out_int[run, RES_REJECTED] = li[LI_REJECTED, k]
    out_int[run, RES_SAMPLES] = li[LI_SAMPLE, k]
    out_float[run, RES_T_STOP] = lf[LF_T, k]
    out_float[run, RES_DISTANCE] = lf[LF_DISTANCE, k] if li[LI_SAMPLE, k] > 0 else np.nan
    for i in range(out_robot.shape[1]):
        for q in range(OUTCOMES):
            out_robot[run, i, q] = w.acc[i * OUTCOMES + q, k]
        if status != FINISHED:
            out_robot[run, i, OUT_SETTLE] = np.nan  # as results.outcome: no settling time unless ok


@njit(cache=True, nogil=True, error_model="numpy")
def _combine(stages, count, weights, y, h, out, active) -> None:
    """``out = y + h * (stages[:count].T @ weights[:count])`` per lane, summed in stage order."""
    n = y.shape[0]
    for j in range(n):
        for k in range(uint64(active)):
            out[j, k] = 0.0
        for s in range(count):
            a = weights[s]
            if a != 0.0:
                for k in range(uint64(active)):
                    out[j, k] += a * stages[s, j, k]
        for k in range(uint64(active)):
            out[j, k] = y[j, k] + out[j, k] * h[k]


@njit(cache=True, nogil=True, error_model="numpy")
def _record_sample(fleet, w, k, sample, tolerance, states_out, run) -> None:
    """Accumulate lane ``k``'s outcomes at output sample ``sample`` (its state is in y_stage).

    The same arithmetic as results._outcome, in time order: ``|e|`` at the last sample, the
    time from which ``|e|`` stays below ``tolerance`` (a run of settled samples restarts the
    clock), the largest ``|τ|``, ``|Θ̃|`` at the last sample, and the largest ``|e|`` at t = 0.
    """
    sig, acc, y = w.sig, w.acc, w.y_stage
    t_sample = w.t_eval[k]
    controller = fleet.controller
    stride = _STRIDES[controller]
    for i in range(fleet.parents.size):
        own = i * SIG_ROWS
        a = i * OUTCOMES
        norm = np.sqrt(sig[own + SIG_E, k] ** 2 + sig[own + SIG_E + 1, k] ** 2 + sig[own + SIG_E + 2, k] ** 2)
        acc[a + OUT_FINAL_E, k] = norm
        if sample == 0:
            w.lane_float[LF_DISTANCE, k] = max(w.lane_float[LF_DISTANCE, k], norm)
        if norm < tolerance:
            if np.isnan(acc[a + OUT_SETTLE, k]):
                acc[a + OUT_SETTLE, k] = t_sample
        else:
            acc[a + OUT_SETTLE, k] = np.nan
        acc[a + OUT_PEAK_TAU, k] = max(
            acc[a + OUT_PEAK_TAU, k], np.sqrt(sig[own + SIG_TAU, k] ** 2 + sig[own + SIG_TAU + 1, k] ** 2)
        )
        if controller == ADAPTIVE:
            h = REFERENCE_SIZE + i * stride + THETA_HAT
            acc[a + OUT_THETA_TILDE, k] = np.sqrt(
                (y[h, k] - fleet.params[i, 0]) ** 2
                + (y[h + 1, k] - fleet.params[i, 1]) ** 2
                + (y[h + 2, k] - fleet.params[i, 2]) ** 2
            )
    if states_out.shape[0] > 0:
        for j in range(y.shape[0]):
            states_out[run, sample, j] = y[j, k]


@njit(cache=True, nogil=True, error_model="numpy")
def integrate_runs(
    fleet: FleetArrays,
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
) -> None:
    """Integrate every run of ``y0s`` (R, n) from ``t_out[0]`` to ``t_out[-1]``, LANES at a time.

    Each run follows dop853.integrate's rules on its own; per run it writes ``out_int`` (R, 6:
    status, bad component, nfev, accepted, rejected, samples), ``out_float`` (R, 2: t_stop,
    initial distance) and ``out_robot`` (R, N, 4: final |e|, settling time below ``tolerance``,
    peak |τ|, final |Θ̃|). ``states_out`` (R, T, n) receives the sampled states when it has R
    rows (for tests; pass shape (0, 0, 0) otherwise).
    """
    n = y0s.shape[1]
    runs = y0s.shape[0]
    n_robots = fleet.parents.size
    n_out = t_out.size
    t0, t_end = t_out[0], t_out[-1]
    w = Workspace(
        y=np.zeros((n, LANES)),
        f=np.zeros((n, LANES)),
        y_new=np.zeros((n, LANES)),
        y_stage=np.zeros((n, LANES)),
        stages=np.zeros((N_STAGES_EXTENDED, n, LANES)),
        dense=np.zeros((INTERPOLATOR_POWER, n, LANES)),
        sig=np.zeros(((n_robots + 1) * SIG_ROWS, LANES)),
        ref=np.zeros((6, LANES)),
        stack=np.zeros((max(fleet.stack.shape[0], 1), 2, LANES)),
        t_eval=np.zeros(LANES),
        acc=np.zeros((n_robots * OUTCOMES, LANES)),
        lane_float=np.zeros((8, LANES)),
        lane_int=np.zeros((8, LANES), dtype=np.int64),
    )
    lf, li = w.lane_float, w.lane_int
    y, f, y_new, y_stage, stages, dense = w.y, w.f, w.y_new, w.y_stage, w.stages, w.dense
    h_lane = np.zeros(LANES)
    sums5 = np.zeros(LANES)
    sums3 = np.zeros(LANES)
    next_run = 0
    active = 0

    while True:
        # Prepare every active lane's attempt; retire finished lanes, refilling or compacting.
        k = 0
        while k < active or (active < LANES and next_run < runs):
            if k >= active:  # an empty lane and a run waiting: start it
                _start_lane(fleet, w, active, next_run, y0s, t0, t_end, rtol, atol)
                next_run += 1
                active += 1
                continue
            if li[LI_STATUS, k] == RUNNING:
                flags = li[LI_FLAGS, k]
                if flags & FLAG_FRESH:  # the start of a step (dop853.integrate's outer loop)
                    if li[LI_ACCEPTED, k] >= max_steps:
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
                        lf[LF_H, k] = t_new - t
                        lf[LF_H_ABS, k] = abs(t_new - t)
                        li[LI_FLAGS, k] = flags & FLAG_REJECTED
            if li[LI_STATUS, k] != RUNNING:
                _retire_lane(w, k, out_int, out_float, out_robot)
                if next_run < runs:
                    _start_lane(fleet, w, k, next_run, y0s, t0, t_end, rtol, atol)
                    next_run += 1
                else:
                    active -= 1
                    if k < active:
                        _move_lane(w, active, k)
                continue  # prepare lane k again: a new run, or the one moved into it
            k += 1
        if active == 0:
            break

        # The 12 stages of every active lane, in lockstep.
        for k in range(uint64(active)):
            h_lane[k] = lf[LF_H, k]
        for j in range(n):
            for k in range(uint64(active)):
                stages[0, j, k] = f[j, k]
        for s in range(1, N_STAGES):
            _combine(stages, s, A[s], y, h_lane, y_stage, active)
            for k in range(uint64(active)):
                w.t_eval[k] = lf[LF_T, k] + C[s] * h_lane[k]
            lanes_rhs(fleet, w.t_eval, y_stage, stages[s], w.sig, w.ref, w.stack, 0, active)
        _combine(stages, N_STAGES, B, y, h_lane, y_new, active)
        for k in range(uint64(active)):
            w.t_eval[k] = lf[LF_T, k] + h_lane[k]
        lanes_rhs(fleet, w.t_eval, y_new, stages[N_STAGES], w.sig, w.ref, w.stack, 0, active)

        # SciPy's error norm, then each lane's own accept/reject and next step size.
        for k in range(uint64(active)):
            sums5[k] = 0.0
            sums3[k] = 0.0
        for j in range(n):
            for k in range(uint64(active)):
                scale = atol + max(abs(y[j, k]), abs(y_new[j, k])) * rtol
                e5 = 0.0
                e3 = 0.0
                for s in range(N_STAGES + 1):
                    e5 += E5[s] * stages[s, j, k]
                    e3 += E3[s] * stages[s, j, k]
                e5 /= scale
                e3 /= scale
                sums5[k] += e5 * e5
                sums3[k] += e3 * e3
        any_sample = False
        for k in range(active):
            li[LI_NFEV, k] += N_STAGES
            e5 = np.sqrt(sums5[k]) ** 2
            e3 = np.sqrt(sums3[k]) ** 2
            h = h_lane[k]
            if e5 == 0.0 and e3 == 0.0:
                error_norm = 0.0
            else:
                error_norm = abs(h) * e5 / np.sqrt((e5 + 0.01 * e3) * n)
            flags = li[LI_FLAGS, k]
            if not np.isfinite(error_norm):
                bad = _first_bad_lane(y_new, k, np.inf)
                for s in range(N_STAGES + 1):
                    if bad < 0:
                        bad = _first_bad_lane(stages[s], k, np.inf)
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
                sample = li[LI_SAMPLE, k]
                if sample < n_out and t_out[sample] <= lf[LF_T_NEW, k]:
                    any_sample = True
                    li[LI_NFEV, k] += N_STAGES_EXTENDED - N_STAGES - 1
            else:
                lf[LF_H_ABS, k] *= max(MIN_FACTOR, SAFETY * error_norm**ERROR_EXPONENT)
                flags |= FLAG_REJECTED
                li[LI_REJECTED, k] += 1
            li[LI_FLAGS, k] = flags

        if any_sample:
            # Dense output (scipy's Dop853DenseOutput): three more stages, for all lanes at once.
            for s in range(N_STAGES + 1, N_STAGES_EXTENDED):
                _combine(stages, s, A[s], y, h_lane, y_stage, active)
                for k in range(uint64(active)):
                    w.t_eval[k] = lf[LF_T, k] + C[s] * h_lane[k]
                lanes_rhs(fleet, w.t_eval, y_stage, stages[s], w.sig, w.ref, w.stack, 0, active)
            for j in range(n):
                for r in range(INTERPOLATOR_POWER - 3):
                    for k in range(uint64(active)):
                        dense[3 + r, j, k] = 0.0
                    for s in range(N_STAGES_EXTENDED):
                        weight = D[r, s]
                        if weight != 0.0:
                            for k in range(uint64(active)):
                                dense[3 + r, j, k] += weight * stages[s, j, k]
                for k in range(uint64(active)):
                    h = h_lane[k]
                    delta = y_new[j, k] - y[j, k]
                    dense[0, j, k] = delta
                    dense[1, j, k] = h * stages[0, j, k] - delta
                    dense[2, j, k] = 2.0 * delta - h * (stages[N_STAGES, j, k] + stages[0, j, k])
                    for r in range(3, INTERPOLATOR_POWER):
                        dense[r, j, k] *= h
            while True:  # one round per output time any lane passed in this step
                pending = False
                for k in range(active):
                    sample = li[LI_SAMPLE, k]
                    due = (
                        li[LI_STATUS, k] == RUNNING
                        and li[LI_FLAGS, k] & FLAG_ACCEPT
                        and sample < n_out
                        and t_out[sample] <= lf[LF_T_NEW, k]
                    )
                    if due:
                        pending = True
                        li[LI_FLAGS, k] |= FLAG_SAMPLE
                        w.t_eval[k] = t_out[sample]
                        lf[LF_X, k] = (t_out[sample] - lf[LF_T, k]) / h_lane[k]
                    else:
                        li[LI_FLAGS, k] &= ~FLAG_SAMPLE
                        w.t_eval[k] = lf[LF_T, k]
                        lf[LF_X, k] = 0.0
                if not pending:
                    break
                for j in range(n):
                    for k in range(uint64(active)):
                        x = lf[LF_X, k]
                        x1 = 1.0 - x
                        acc = dense[6, j, k] * x
                        acc = (acc + dense[5, j, k]) * x1
                        acc = (acc + dense[4, j, k]) * x
                        acc = (acc + dense[3, j, k]) * x1
                        acc = (acc + dense[2, j, k]) * x
                        acc = (acc + dense[1, j, k]) * x1
                        acc = (acc + dense[0, j, k]) * x
                        y_stage[j, k] = acc + y[j, k]
                lanes_rhs(fleet, w.t_eval, y_stage, stages[N_STAGES + 1], w.sig, w.ref, w.stack, 0, active)
                for k in range(active):
                    if li[LI_FLAGS, k] & FLAG_SAMPLE:
                        sample = li[LI_SAMPLE, k]
                        _record_sample(fleet, w, k, sample, tolerance, states_out, li[LI_RUN, k])
                        li[LI_SAMPLE, k] = sample + 1

        # Accepted lanes move on; a state past the bound stops its run (dop853.integrate's checks).
        for j in range(n):
            for k in range(uint64(active)):
                if li[LI_FLAGS, k] & FLAG_ACCEPT:
                    y[j, k] = y_new[j, k]
                    f[j, k] = stages[N_STAGES, j, k]
        for k in range(active):
            flags = li[LI_FLAGS, k]
            if li[LI_STATUS, k] != RUNNING or not flags & FLAG_ACCEPT:
                continue
            li[LI_ACCEPTED, k] += 1
            lf[LF_T, k] = lf[LF_T_NEW, k]
            li[LI_FLAGS, k] = FLAG_FRESH
            bad = _first_bad_lane(y, k, bound)
            if bad >= 0:
                li[LI_STATUS, k] = DIVERGED
                li[LI_BAD, k] = bad
            elif lf[LF_T, k] >= t_end:
                li[LI_STATUS, k] = FINISHED
