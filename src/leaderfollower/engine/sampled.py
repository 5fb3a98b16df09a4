"""The sampled-data loop of a scenario with a ``[robot_loop]`` table: controllers at a fixed rate.

At each of its samples ``t_k = k T`` (every robot at ``[robot_loop] rate_hz`` or its own ``rate_hz``;
robots due at the same time sample together, leaders before followers) a robot reads its odometry (the true
state plus seeded Gaussian noise), takes the newest message of its leader that has arrived
(``delay_samples`` late, possibly lost), and computes its held torque by the discrete-time law of
:func:`leaderfollower.core.discrete.sample_law`. Between samples the plant (1)-(3) of every
robot and the continuous reference vehicle are integrated with the held torques by the project's
DOP853 (:func:`leaderfollower.engine.dop853.advance`) at the scenario's ``[solver] rtol, atol``:
under a held torque each interval is smooth, so the adaptive steps are few and the plant is as
accurate as the continuous engine's. ``[robot_loop] plant_integrator = "rk4"`` asks instead for
classical fourth-order Runge-Kutta on substeps of at most ``SUBSTEP`` seconds. The whole loop is
one compiled function (the controller an argument), called chunk by chunk so that noise is drawn
in bounded memory; :mod:`leaderfollower.engine.sampled_result` turns a run into a ``Result``.

Messages: a robot's message of sample k is ``(t_k, x, y, θ, v, ω, v̇, ω̇)`` with its *measured* state
and, in ``"message"`` mode, its own acceleration just after applying its new torque (nominal model);
the kinematic robot sends its new velocity command and its rate. A follower at sample k uses its
leader's message of sample ``k - d`` (the one of sample 0 while ``k < d``; with rates that differ,
the message sent ``d`` of the leader's samples before its newest one) unless that reception
is lost (probability ``loss``, drawn per follower and sample from its own stream; sample 0's message
is never lost), in which case it keeps the last one received. In ``"estimate"`` mode the leader's
acceleration is the backward difference of the last two distinct messages received (zero while only
one). A robot that follows the reference computes it on board: exact, never late or lost.
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

import numpy as np

from leaderfollower._jit import jit
from leaderfollower.core.closedloop import (
    REFERENCE_ROWS,
    FleetArrays,
    law_settings,
    plant_walk,
    reference_at,
    reference_columns,
    robot_constants,
)
from leaderfollower.core.discrete import ADAPTATION_CODES, Sampling, sample_law
from leaderfollower.core.law import Excitation, Follower, Leader, RobotConstants
from leaderfollower.core.layout import (
    ADAPTIVE,
    KINEMATIC,
    PLANT_FIELDS,
    PLANT_STRIDE,
    REFERENCE_FIELDS,
    REFERENCE_SIZE,
)
from leaderfollower.engine.dop853 import PLANT, advance
from leaderfollower.engine.fleet import fleet_arrays
from leaderfollower.engine.stepping import FINISHED as PLANT_FINISHED
from leaderfollower.engine.stepping import Tolerances
from leaderfollower.scenario.types import Scenario

SUBSTEP = 5e-3
"""Largest Runge-Kutta step of the plant between two samples with ``plant_integrator = "rk4"``, in s."""
CHUNK = 2048
"""Samples per call of the compiled loop (noise for one chunk is drawn at a time)."""

CONTROLLER_FIELDS = ("rho", "m1_hat", "m2_hat", "c_hat", "tau_1", "tau_2")
"""Per-robot quantities checked at each sample after the plant's: a bad one is reported by name."""
MESSAGE_SIZE = 10  # t, x, y, θ, v, ω, v̇, ω̇, and the reference's v_r, ω_r the sender forwards
HELD_COLUMNS = 8  # τ1, τ2, ρ_k, Θ̂_k (3), v*_k, ω*_k: the controller's values in effect
HELD_TAU, HELD_RHO, HELD_THETA_HAT, HELD_ETA_STAR = 0, 2, 3, 6  # where each starts in a held row
TRACE_COLUMNS = 15  # stamp of the leader message used, measured state (5), τ (2), ρ_k, Θ̂_k (3), lost, command (2)
MESSAGE, ESTIMATE = 0, 1
FINISHED, DIVERGED, CHUNK_DONE = 0, 1, 2
PLANT_DOP853, PLANT_RK4 = 0, 1
PLANT_METHODS = {"dop853": PLANT_DOP853, "rk4": PLANT_RK4}


class LoopArrays(NamedTuple):
    """The ``[robot_loop]`` settings and the per-robot data of the discrete law, as arrays."""

    nominal: np.ndarray  # (N, 3) m1, m2, c the known-parameter law believes
    b: np.ndarray  # (N, 2, 2)
    periods: np.ndarray  # (N,) each robot's controller period
    torque_limit: float  # inf: none
    acceleration_mode: int  # MESSAGE | ESTIMATE
    delay: int
    loss: float
    adaptation: int
    low: np.ndarray  # (3,) projection box of Θ̂ (-inf: none)
    high: np.ndarray
    bound: float  # divergence bound of every checked quantity
    plant_method: int  # PLANT_DOP853 | PLANT_RK4
    rtol: float  # the plant's DOP853 tolerances ([solver])
    atol: float
    max_steps: int  # the plant's DOP853 steps allowed per interval
    substep: float  # largest RK4 substep


class SampledRun(NamedTuple):
    """What the sampled loop produced: output samples and, when asked for, a per-sample trace."""

    times: np.ndarray  # (S,) output times reached
    states: np.ndarray  # (S, 3 + 5 N) plant: reference pose, then x, y, θ, v, ω per robot
    held: np.ndarray  # (S, N, HELD_COLUMNS)
    status: int
    t_stop: float
    bad_robot: int  # -1: the reference (or none)
    bad_field: str
    samples: int  # controller samples taken, all robots
    plant_steps: tuple[int, int, int]  # the plant integrator's evaluations, accepted and rejected steps
    plant_status: int  # how the plant's last integration ended (engine.stepping's codes)
    trace: np.ndarray | None  # (samples, N, TRACE_COLUMNS) by each robot's own sample index (NaN: none)
    wall_s: float


def loop_arrays(scenario: Scenario) -> LoopArrays:
    loop = scenario.robot_loop
    bounds = loop.estimate_bounds
    low = np.full(3, -np.inf) if bounds is None else np.array([pair[0] for pair in bounds])
    high = np.full(3, np.inf) if bounds is None else np.array([pair[1] for pair in bounds])
    return LoopArrays(
        nominal=np.array([robot.nominal_params.as_array() for robot in scenario.robots], dtype=float),
        b=np.array([robot.B for robot in scenario.robots], dtype=float),
        periods=np.array([1.0 / (robot.rate_hz or loop.rate_hz) for robot in scenario.robots], dtype=float),
        torque_limit=np.inf if loop.torque_limit is None else float(loop.torque_limit),
        acceleration_mode=MESSAGE if loop.leader_acceleration == "message" else ESTIMATE,
        delay=int(loop.delay_samples),
        loss=float(loop.loss),
        adaptation=ADAPTATION_CODES[loop.adaptation],
        low=low,
        high=high,
        bound=float(scenario.solver.divergence_bound),
        plant_method=PLANT_METHODS[loop.plant_integrator],
        rtol=float(scenario.solver.rtol),
        atol=float(scenario.solver.atol),
        max_steps=int(scenario.solver.max_steps),
        substep=SUBSTEP,
    )


def sample_count(duration: float, period: float) -> int:
    """Samples ``k = 0, 1, ...`` with ``k T`` before the end of the run."""
    return max(1, math.ceil(duration / period - 1e-9))


@jit(inline=True)
def _rk4(controller, fleet, t, y, h, held, stack, known, table, k1, k2, k3, k4, work, out) -> None:
    """One classical Runge-Kutta step of the plant of size h from (t, y) into ``out``."""
    times = np.array([t, t + 0.5 * h, t + h])
    reference_columns(fleet, times, 3, 3, stack, known, table)
    plant_walk(controller, reference_at(0, table, 3), y, fleet, k1, held)
    for j in range(y.size):
        work[j] = y[j] + 0.5 * h * k1[j]
    plant_walk(controller, reference_at(1, table, 3), work, fleet, k2, held)
    for j in range(y.size):
        work[j] = y[j] + 0.5 * h * k2[j]
    plant_walk(controller, reference_at(1, table, 3), work, fleet, k3, held)
    for j in range(y.size):
        work[j] = y[j] + h * k3[j]
    plant_walk(controller, reference_at(2, table, 3), work, fleet, k4, held)
    for j in range(y.size):
        out[j] = y[j] + h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


@jit(inline=True)
def _bad(value, bound):
    return not np.isfinite(value) or abs(value) > bound


@jit(inline=True)
def _robot_sampling(fleet: FleetArrays, loop: LoopArrays, i: int) -> Sampling:
    """Robot ``i``'s :class:`~leaderfollower.core.discrete.Sampling`."""
    b, b_inv = loop.b[i], fleet.b_inverse[i]
    return Sampling(
        loop.periods[i], loop.torque_limit, loop.adaptation, (loop.low[0], loop.low[1], loop.low[2]),
        (loop.high[0], loop.high[1], loop.high[2]), (b[0, 0], b[0, 1], b[1, 0], b[1, 1]),
        (b_inv[0, 0], b_inv[0, 1], b_inv[1, 0], b_inv[1, 1]),
    )  # fmt: skip


@jit(inline=True)
def _nominal_constants(fleet: FleetArrays, loop: LoopArrays, i: int) -> RobotConstants:
    """Robot ``i``'s constants with the parameters its controller believes (nominal ones)."""
    return robot_constants(fleet, i, loop.nominal)


@jit
def run_samples(
    controller: int,
    fleet: FleetArrays,
    loop: LoopArrays,
    totals: np.ndarray,
    next_k: np.ndarray,
    base_k: np.ndarray,
    clock: np.ndarray,
    t_end: float,
    y: np.ndarray,
    rho: np.ndarray,
    theta_hat: np.ndarray,
    command: np.ndarray,
    held: np.ndarray,
    ring: np.ndarray,
    first: np.ndarray,
    received: np.ndarray,
    previous: np.ndarray,
    count: np.ndarray,
    noise: np.ndarray,
    uniform: np.ndarray,
    t_out: np.ndarray,
    cursor: np.ndarray,
    states_out: np.ndarray,
    held_out: np.ndarray,
    trace: np.ndarray,
    record_trace: bool,
    counts: np.ndarray,
) -> tuple[int, int, float, int, int]:
    """Run the samples of every robot, in time order, until the run ends or a robot due at the
    next sample has no noise row left in this chunk (status CHUNK_DONE: the plant waits at that
    sample for the next call).

    Robot i takes samples ``k = 0 .. totals[i] - 1`` at ``k T_i``; ``next_k[i]`` is its next one and
    ``base_k[i]`` the sample of row 0 of ``noise`` (chunk, N, 5) and ``uniform`` (chunk, N). Robots
    due at the same time sample together, leaders before followers; the plant then moves to the
    next sample time of any robot (``clock[0]`` is the plant's time) by DOP853 at the scenario's
    tolerances (``loop.plant_method`` DOP853) or RK4 substeps. Every array argument is state
    carried from chunk to chunk and updated in place; ``cursor[0]`` is the next output sample and
    ``counts`` the plant integrator's evaluations and accepted and rejected steps. Returns
    ``(status, integration status, t_stop, robot, field)`` where ``field`` indexes PLANT_FIELDS
    then CONTROLLER_FIELDS (robot -1: the reference).
    """
    n = fleet.parents.size
    slots = loop.delay + 1
    rows = noise.shape[0]
    due = np.zeros(n, dtype=np.bool_)
    k1, k2, k3, k4 = np.empty(y.size), np.empty(y.size), np.empty(y.size), np.empty(y.size)
    work, y_new, f = np.empty(y.size), np.empty(y.size), np.empty(y.size)
    depth = max(fleet.stack.shape[0], 1)
    stack, known = np.empty(2 * depth * 3), np.empty(3 * depth)
    table = np.empty(REFERENCE_ROWS * 3)
    tolerance = 1e-9 * loop.periods.min()
    settings = law_settings(fleet)
    tolerances = Tolerances(loop.rtol, loop.atol, loop.bound, loop.max_steps)
    while True:
        t = clock[0]
        pending = False
        for i in range(n):
            due[i] = next_k[i] < totals[i] and abs(next_k[i] * loop.periods[i] - t) <= tolerance
            pending = pending or next_k[i] < totals[i]
            if due[i] and next_k[i] - base_k[i] >= rows:
                return CHUNK_DONE, PLANT_FINISHED, t, -1, -1
        if t >= t_end or not pending:
            return FINISHED, PLANT_FINISHED, t, -1, -1
        reference_columns(fleet, np.array([t]), 1, 3, stack, known, table)
        reference = reference_at(0, table, 3)
        excitation_p, excitation_p_dot = reference.p, reference.p_dot
        for i in fleet.order:
            if not due[i]:
                continue
            k = next_k[i]
            row = k - base_k[i]
            base = REFERENCE_SIZE + PLANT_STRIDE * i
            x_m = y[base] + noise[row, i, 0]
            y_m = y[base + 1] + noise[row, i, 1]
            theta_m = y[base + 2] + noise[row, i, 2]
            v_m = y[base + 3] + noise[row, i, 3]
            w_m = y[base + 4] + noise[row, i, 4]
            parent = fleet.parents[i]
            lost = False
            if parent < 0:  # the reference, computed on board: exact
                leader = Leader(y[0], y[1], y[2], reference.v, reference.omega, reference.v_dot, reference.omega_dot)
                forwarded_v, forwarded_w = reference.v, reference.omega
                stamp = t
            else:
                sent = next_k[parent] - 1 - loop.delay  # the leader's newest sample is next_k - 1
                lost = sent >= 1 and uniform[row, i] < loop.loss
                if not lost:
                    message = first[parent] if sent <= 0 else ring[parent, sent % slots]
                    if count[i] == 0 or message[0] != received[i, 0]:
                        previous[i, :] = received[i, :]
                        received[i, :] = message
                        count[i] += 1
                msg = received[i]
                stamp = msg[0]
                if loop.acceleration_mode == MESSAGE:
                    a_v, a_w = msg[6], msg[7]
                elif count[i] >= 2:
                    gap = msg[0] - previous[i, 0]
                    a_v, a_w = (msg[4] - previous[i, 4]) / gap, (msg[5] - previous[i, 5]) / gap
                else:
                    a_v = a_w = 0.0
                leader = Leader(msg[1], msg[2], msg[3], msg[4], msg[5], a_v, a_w)
                forwarded_v, forwarded_w = msg[8], msg[9]
            own = Follower(
                x_m, y_m, theta_m, v_m, w_m, rho[i], theta_hat[i, 0], theta_hat[i, 1], theta_hat[i, 2]
            )  # fmt: skip
            excitation = Excitation(forwarded_v, forwarded_w, excitation_p, excitation_p_dot)
            nominal, sampling = _nominal_constants(fleet, loop, i), _robot_sampling(fleet, loop, i)
            out = sample_law(controller, settings, own, leader, excitation, nominal, sampling)
            h = held[i]
            h[HELD_TAU], h[HELD_TAU + 1], h[HELD_RHO] = out.tau1, out.tau2, rho[i]
            for j in range(3):
                h[HELD_THETA_HAT + j] = theta_hat[i, j]
            h[HELD_ETA_STAR], h[HELD_ETA_STAR + 1] = out.law.v_star, out.law.omega_star
            if record_trace:
                tr = trace[k, i]
                tr[0] = stamp
                tr[1], tr[2], tr[3], tr[4], tr[5] = x_m, y_m, theta_m, v_m, w_m
                tr[6], tr[7], tr[8] = out.tau1, out.tau2, rho[i]
                tr[9], tr[10], tr[11] = theta_hat[i, 0], theta_hat[i, 1], theta_hat[i, 2]
                tr[12] = 1.0 if lost else 0.0
                tr[13], tr[14] = out.command1, out.command2
            command[i, 0], command[i, 1] = out.command1, out.command2
            slot = ring[i, k % slots]
            slot[0] = t
            slot[1], slot[2], slot[3] = x_m, y_m, theta_m
            if controller == KINEMATIC:
                slot[4], slot[5] = out.command1, out.command2
                y[base + 3], y[base + 4] = out.command1, out.command2
            else:
                slot[4], slot[5] = v_m, w_m
            slot[6], slot[7] = out.accel_v, out.accel_w
            slot[8], slot[9] = forwarded_v, forwarded_w  # forwarded to this robot's followers
            if k == 0:
                first[i, :] = slot
            rho[i] = out.rho_next
            if controller == ADAPTIVE:
                theta_hat[i, 0], theta_hat[i, 1], theta_hat[i, 2] = out.m1_hat_next, out.m2_hat_next, out.c_hat_next
            next_k[i] = k + 1
            checks = (rho[i], theta_hat[i, 0], theta_hat[i, 1], theta_hat[i, 2], h[HELD_TAU], h[HELD_TAU + 1])
            for j in range(len(checks)):
                if (controller == ADAPTIVE or j == 0 or j > 3) and _bad(checks[j], loop.bound):
                    return DIVERGED, PLANT_FINISHED, t, i, PLANT_STRIDE + j

        # The plant moves to the next sample of any robot under the held commands. An output time
        # within the tolerance of the next sample (57.4 against 1148 * 0.05) is that sample's: it
        # is recorded after the sample, with the new held commands.
        t_next = t_end
        for i in range(n):
            if next_k[i] < totals[i]:
                t_next = min(t_next, next_k[i] * loop.periods[i])
        stop = cursor[0]
        while stop < t_out.size and t_out[stop] < t_next - tolerance:
            stop += 1
        first_out = cursor[0]
        if loop.plant_method == PLANT_DOP853:
            ended = advance(
                controller, PLANT, fleet, command, y, f, t, 0.0, t_next, t_out[:stop], cursor[0], tolerances,
                states_out, counts[0], counts[1], counts[2],
            )  # fmt: skip
            cursor[0], counts[0], counts[1], counts[2] = ended.samples, ended.nfev, ended.accepted, ended.rejected
            if ended.status != PLANT_FINISHED:
                for o in range(first_out, cursor[0]):
                    held_out[o, :, :] = held
                clock[0] = ended.t_stop
                j = ended.bad_component
                if j < 0:  # the step size fell below the smallest one, or too many steps
                    return DIVERGED, ended.status, ended.t_stop, -1, -1
                robot = -1 if j < REFERENCE_SIZE else (j - REFERENCE_SIZE) // PLANT_STRIDE
                field = j if j < REFERENCE_SIZE else (j - REFERENCE_SIZE) % PLANT_STRIDE
                return DIVERGED, ended.status, ended.t_stop, robot, field
        else:
            substeps = max(1, int(np.ceil((t_next - t) / loop.substep - 1e-9)))
            step = (t_next - t) / substeps
            for s in range(substeps):
                a = t + s * step
                while cursor[0] < stop and t_out[cursor[0]] < a + step:
                    o = cursor[0]
                    _rk4(controller, fleet, a, y, max(t_out[o] - a, 0.0), command, stack, known, table, k1, k2, k3, k4,
                         work, y_new)  # fmt: skip
                    states_out[o, :] = y_new
                    cursor[0] += 1
                _rk4(controller, fleet, a, y, step, command, stack, known, table, k1, k2, k3, k4, work, y_new)
                y[:] = y_new
            counts[0] += 4 * substeps
            counts[1] += substeps
        for o in range(first_out, cursor[0]):
            held_out[o, :, :] = held
        clock[0] = t_next
        for j in range(y.size):
            if _bad(y[j], loop.bound):
                robot = -1 if j < REFERENCE_SIZE else (j - REFERENCE_SIZE) // PLANT_STRIDE
                field = j if j < REFERENCE_SIZE else (j - REFERENCE_SIZE) % PLANT_STRIDE
                return DIVERGED, PLANT_FINISHED, t_next, robot, field


def reference_poses(scenario: Scenario, times: np.ndarray) -> np.ndarray:
    """The reference vehicle's pose (4) at ``times`` (T, 3), integrated by DOP853 at the scenario's
    tolerances from its start: the sampled loop's own plant with no robot in it."""
    fleet = fleet_arrays(scenario)
    alone = fleet._replace(parents=np.empty(0, dtype=fleet.parents.dtype), order=np.empty(0, dtype=fleet.order.dtype))
    times = np.ascontiguousarray(times, dtype=float)
    poses = np.empty((times.size, REFERENCE_SIZE))
    y0 = np.array(scenario.reference.start, dtype=float)
    solver = scenario.solver
    tolerances = Tolerances(float(solver.rtol), float(solver.atol), np.inf, int(solver.max_steps))
    ended = _reference_plant(alone, y0, float(times[-1]) if times.size else 0.0, times, tolerances, poses)
    if ended.status != PLANT_FINISHED or ended.samples != times.size:
        raise ValueError(
            f"the reference vehicle could not be integrated (status {ended.status} at t = {ended.t_stop:g})"
        )
    return poses


@jit
def _reference_plant(fleet, y0, t_end, t_out, tolerances, poses):
    y, f = y0.copy(), np.empty(y0.size)
    return advance(
        KINEMATIC, PLANT, fleet, np.empty((0, 2)), y, f, 0.0, 0.0, t_end, t_out, 0, tolerances, poses, 0, 0, 0
    )


def noise_streams(scenario: Scenario) -> list[tuple[np.random.Generator, np.random.Generator]]:
    """Per robot, the generators of its odometry noise and of its message losses, spawned from
    ``[robot_loop.noise] seed`` with ``SeedSequence.spawn``: the same seed gives the same run."""
    children = np.random.SeedSequence(scenario.robot_loop.noise.seed).spawn(len(scenario.robots))
    return [tuple(np.random.default_rng(stream) for stream in child.spawn(2)) for child in children]


def run_loop(scenario: Scenario, record_trace: bool = False) -> SampledRun:
    """Run the sampled-data loop of a scenario that has a ``[robot_loop]`` table."""
    fleet = fleet_arrays(scenario)
    loop = loop_arrays(scenario)
    settings = scenario.robot_loop
    robots = scenario.robots
    n = len(robots)
    y = np.zeros(REFERENCE_SIZE + PLANT_STRIDE * n)
    y[:REFERENCE_SIZE] = scenario.reference.start
    for i, robot in enumerate(robots):
        b = REFERENCE_SIZE + PLANT_STRIDE * i
        y[b : b + PLANT_STRIDE] = (
            robot.initial.x, robot.initial.y, robot.initial.theta, robot.initial.v, robot.initial.omega
        )  # fmt: skip
    rho = np.array([robot.rho0 for robot in robots], dtype=float)
    theta_hat = np.array([robot.estimate0 for robot in robots], dtype=float)
    if fleet.controller != ADAPTIVE:
        theta_hat[:] = np.nan
    command = np.zeros((n, 2))
    held = np.zeros((n, HELD_COLUMNS))
    ring = np.zeros((n, loop.delay + 1, MESSAGE_SIZE))
    first = np.zeros((n, MESSAGE_SIZE))
    received = np.zeros((n, MESSAGE_SIZE))
    previous = np.zeros((n, MESSAGE_SIZE))
    count = np.zeros(n, dtype=np.int64)
    t_out = scenario.sample_times
    cursor = np.zeros(1, dtype=np.int64)
    states_out = np.empty((t_out.size, y.size))
    held_out = np.empty((t_out.size, n, HELD_COLUMNS))
    totals = np.array([sample_count(scenario.duration, period) for period in loop.periods], dtype=np.int64)
    next_k = np.zeros(n, dtype=np.int64)
    base_k = np.zeros(n, dtype=np.int64)
    clock = np.zeros(1)
    counts = np.zeros(3, dtype=np.int64)
    trace = np.full((int(totals.max()) if record_trace else 0, n, TRACE_COLUMNS), np.nan)
    noise_std = settings.noise
    scale = np.array([noise_std.position_std] * 2 + [noise_std.heading_std] + [noise_std.velocity_std] * 2)
    noisy = bool(np.any(scale > 0.0))
    streams = noise_streams(scenario) if (noisy or loop.loss > 0.0) else []
    chunk = int(min(CHUNK, totals.max()))
    noise = np.zeros((chunk, n, PLANT_STRIDE))
    uniform = np.ones((chunk, n))
    start = time.perf_counter()
    while True:
        base_k[:] = next_k
        rows = np.minimum(totals - base_k, chunk)
        for i, (noise_rng, loss_rng) in enumerate(streams):
            if noisy:
                noise[: rows[i], i, :] = noise_rng.standard_normal((rows[i], PLANT_STRIDE)) * scale
            if loop.loss > 0.0:
                uniform[: rows[i], i] = loss_rng.random(rows[i])
        status, plant_status, t_stop, bad_robot, bad_field = run_samples(
            fleet.controller,
            fleet, loop, totals, next_k, base_k, clock, float(scenario.duration), y, rho, theta_hat, command,
            held, ring, first, received, previous, count, noise, uniform, t_out, cursor, states_out, held_out,
            trace, record_trace, counts,
        )  # fmt: skip
        if status != CHUNK_DONE:
            break
    if status != FINISHED:  # the plant is at t_stop: an output sample there is what was computed
        while cursor[0] < t_out.size and t_out[cursor[0]] <= t_stop:
            states_out[cursor[0]] = y
            held_out[cursor[0]] = held
            cursor[0] += 1
    if status == FINISHED:  # the samples at the very end of the run
        while cursor[0] < t_out.size:
            states_out[cursor[0]] = y
            held_out[cursor[0]] = held
            cursor[0] += 1
    wall = time.perf_counter() - start
    taken = int(cursor[0])
    samples = int(next_k.sum())
    if bad_field < 0:
        field = ""
    elif bad_robot < 0:
        field = REFERENCE_FIELDS[bad_field]
    else:
        field = (*PLANT_FIELDS, *CONTROLLER_FIELDS)[bad_field]
    return SampledRun(
        times=t_out[:taken].copy(),
        states=states_out[:taken],
        held=held_out[:taken],
        status=status,
        t_stop=float(t_stop),
        bad_robot=int(bad_robot),
        bad_field=field,
        samples=samples,
        plant_steps=(int(counts[0]), int(counts[1]), int(counts[2])),
        plant_status=int(plant_status),
        trace=trace[: int(next_k.max())] if record_trace else None,
        wall_s=wall,
    )
