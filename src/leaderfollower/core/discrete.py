"""The discrete-time control law of one robot at one sample: what a real robot computes each period.

At sample ``t_k`` (period ``T``) a robot, given its own measured state and its leader's newest
message (pose, velocities, acceleration):

1. computes ``e_k`` (5), ``v*_k, ω*_k`` (10) and ``v̇*_k, ω̇*_k`` with ``ρ̇_k = -F ρ_k`` (11), by the
   closed loop of :func:`leaderfollower.core.law.robot_law`, with its nominal parameters;
2. takes ``τ_k = B⁻¹ u_k`` of (22) or (24a) and clips each wheel torque to ``[-τ_max, τ_max]``; the
   torque is held until ``t_{k+1}`` (zero-order hold);
3. updates ``ρ_{k+1} = ρ_k exp(-F T)`` (exact under the hold) and, for the adaptive law,
   ``Θ̂_{k+1} = Θ̂_k - T γ Φ_kᵀ η̃_k`` (forward Euler of (24b)), or the normalised step
   ``Θ̂_k - T γ Φ_kᵀ η̃_k / (1 + T γ |Φ_k|²)``, then projects ``Θ̂`` onto the box ``[low, high]``.

The kinematic controller (Prop. 3) returns ``(v*, ω*)`` as velocity commands instead of torques.
The simulator's sampled-data loop (compiled, with :func:`sample_law` inlined) and the robot's
controller object (:func:`sample_update`) compute the same numbers.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from leaderfollower._jit import jit
from leaderfollower.core import control
from leaderfollower.core.law import (
    Excitation,
    Follower,
    LawOutput,
    LawSettings,
    Leader,
    RobotConstants,
    plant_acceleration,
    robot_law,
    to_q,
)
from leaderfollower.core.layout import ADAPTIVE, DYNAMIC, KINEMATIC

EULER, NORMALIZED = 0, 1
ADAPTATION_CODES = {"euler": EULER, "normalized": NORMALIZED}


class Sampling(NamedTuple):
    """How a robot samples and actuates: its period, the torque limit (inf: none), the adaptation
    step (EULER, NORMALIZED), the projection box of ``Θ̂`` (±inf: none) and its input matrix ``B``
    with ``B⁻¹``, row-major."""

    period: float
    torque_limit: float
    adaptation: int
    low: tuple[float, float, float]
    high: tuple[float, float, float]
    b: tuple[float, float, float, float]
    b_inverse: tuple[float, float, float, float]


class SampleOutput(NamedTuple):
    """What one sample computes: the closed loop's quantities (``law``), the held wheel torques
    after the limit (zero for the kinematic law), what the plant receives (``u = B τ``, or
    ``(v*, ω*)`` for the kinematic law), the weight and estimate of the next sample, and the
    robot's own acceleration to send its followers (by its nominal model: ``M⁻¹(B τ - C(ω) η)``,
    or ``η̇*`` for the kinematic law)."""

    law: LawOutput
    tau1: float
    tau2: float
    command1: float
    command2: float
    rho_next: float
    m1_hat_next: float
    m2_hat_next: float
    c_hat_next: float
    accel_v: float
    accel_w: float


@jit(inline=True)
def clip(value: float, limit: float) -> float:
    """``value`` clipped to ``[-limit, limit]`` (``limit = inf``: no limit)."""
    return min(max(value, -limit), limit)


@jit(inline=True)
def sample_law(
    controller: int,
    settings: LawSettings,
    own: Follower,
    leader: Leader,
    excitation: Excitation,
    robot: RobotConstants,
    sampling: Sampling,
) -> SampleOutput:
    """One sample of the discrete-time law for one robot (``robot`` holds its nominal parameters;
    ``excitation``'s ``v_r, ω_r`` are the reference's velocity as the leader forwards it)."""
    law = robot_law(controller, settings, own, leader, excitation, robot)
    rho_next = own.rho * np.exp(-law.weight * sampling.period)
    m1_next, m2_next, c_next = own.m1_hat, own.m2_hat, own.c_hat
    if controller == KINEMATIC:
        return SampleOutput(
            law, 0.0, 0.0, law.v_star, law.omega_star, rho_next, m1_next, m2_next, c_next, law.v_star_dot,
            law.omega_star_dot,
        )  # fmt: skip
    if controller == ADAPTIVE:
        step = sampling.period
        if sampling.adaptation == NORMALIZED:
            body = settings.body
            qs1, qs2 = to_q(robot, body, law.v_star, law.omega_star)
            qds1, qds2 = to_q(robot, body, law.v_star_dot, law.omega_star_dot)
            f11, f12, f13, f21, f22, f23 = control.regressor(law.omega, qs1, qs2, qds1, qds2)
            size = f11 * f11 + f12 * f12 + f13 * f13 + f21 * f21 + f22 * f22 + f23 * f23
            step = sampling.period / (1.0 + sampling.period * robot.gamma * size)
        low, high = sampling.low, sampling.high
        m1_next = min(max(own.m1_hat + step * law.m1_hat_dot, low[0]), high[0])
        m2_next = min(max(own.m2_hat + step * law.m2_hat_dot, low[1]), high[1])
        c_next = min(max(own.c_hat + step * law.c_hat_dot, low[2]), high[2])
    b_inv, b = sampling.b_inverse, sampling.b
    tau1 = clip(b_inv[0] * law.u1 + b_inv[1] * law.u2, sampling.torque_limit)
    tau2 = clip(b_inv[2] * law.u1 + b_inv[3] * law.u2, sampling.torque_limit)
    command1, command2 = b[0] * tau1 + b[1] * tau2, b[2] * tau1 + b[3] * tau2
    accel_v, accel_w = plant_acceleration(robot, settings.body, law.v, law.omega, command1, command2)
    return SampleOutput(
        law, tau1, tau2, command1, command2, rho_next, m1_next, m2_next, c_next, accel_v, accel_w
    )  # fmt: skip


@jit
def _sample_kinematic(settings, own, leader, excitation, robot, sampling) -> SampleOutput:
    return sample_law(KINEMATIC, settings, own, leader, excitation, robot, sampling)


@jit
def _sample_dynamic(settings, own, leader, excitation, robot, sampling) -> SampleOutput:
    return sample_law(DYNAMIC, settings, own, leader, excitation, robot, sampling)


@jit
def _sample_adaptive(settings, own, leader, excitation, robot, sampling) -> SampleOutput:
    return sample_law(ADAPTIVE, settings, own, leader, excitation, robot, sampling)


_SAMPLES = {KINEMATIC: _sample_kinematic, DYNAMIC: _sample_dynamic, ADAPTIVE: _sample_adaptive}


def sample_update(
    controller: int,
    settings: LawSettings,
    own: Follower,
    leader: Leader,
    excitation: Excitation,
    robot: RobotConstants,
    sampling: Sampling,
) -> SampleOutput:
    """:func:`sample_law` from Python (a robot's own loop), compiled once per controller."""
    return _SAMPLES[controller](settings, own, leader, excitation, robot, sampling)
