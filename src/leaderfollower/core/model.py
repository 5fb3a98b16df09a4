"""The robot: unicycle kinematics (1) and Lagrangian dynamics (2)-(3), as pure compiled functions.

``M q̇ + C(ω) q = u`` with ``M = [[m1, m2], [m2, m1]]`` and ``C(ω) = [[0, c ω], [-c ω, 0]]``, ``ω``
the robot's angular velocity. The generalised velocity ``q`` is ``η = (v, ω)`` in the paper's
reading (``[model] coordinates = "body"``: ``C(ω) η = [c ω², -c ω v]``, wheel torques ``τ = B⁻¹ u``)
or the wheel speeds ``η_w = T⁻¹ η`` in Fukao's (``"wheels"``: ``u = τ``); see
:mod:`leaderfollower.core.physical`. Units: SI (m, rad, s, kg, N m).
"""

from __future__ import annotations

import numpy as np

from leaderfollower._jit import jit
from leaderfollower.signals.trig import sincos


@jit(inline=True)
def unicycle_rates(theta: float, v: float, omega: float) -> tuple[float, float, float]:
    """``(ẋ, ẏ, θ̇)`` of eq (1) for heading θ, forward velocity v and angular velocity ω."""
    sin_t, cos_t = sincos(theta)
    return v * cos_t, v * sin_t, omega


@jit(inline=True)
def coriolis_term(c: float, omega: float, a: float, b: float) -> tuple[float, float]:
    """``C(ω) [a, b]`` of eq (3): ``[c ω b, -c ω a]``."""
    return c * omega * b, -c * omega * a


@jit(inline=True)
def inertia_times(m1: float, m2: float, a: float, b: float) -> tuple[float, float]:
    """``M [a, b]`` of eq (3)."""
    return m1 * a + m2 * b, m2 * a + m1 * b


@jit(inline=True)
def generalised_acceleration(
    m1: float, m2: float, c: float, omega: float, q1: float, q2: float, u1: float, u2: float
) -> tuple[float, float]:
    """``q̇ = M⁻¹ (u - C(ω) q)`` of eq (2a) for the generalised velocity ``q`` at angular velocity ω."""
    cv, cw = coriolis_term(c, omega, q1, q2)
    r1, r2 = u1 - cv, u2 - cw
    det = m1 * m1 - m2 * m2
    return (m1 * r1 - m2 * r2) / det, (m1 * r2 - m2 * r1) / det


@jit(inline=True)
def map_pair(matrix: np.ndarray, a: float, b: float) -> tuple[float, float]:
    """``matrix @ (a, b)`` for a 2x2 matrix: between body velocities and wheel speeds (``T``, ``T⁻¹``)."""
    return matrix[0, 0] * a + matrix[0, 1] * b, matrix[1, 0] * a + matrix[1, 1] * b


@jit(inline=True)
def wheel_torques(b_inverse: np.ndarray, u1: float, u2: float) -> tuple[float, float]:
    """``τ = B⁻¹ u``: the wheel torques that produce the generalised force u."""
    return map_pair(b_inverse, u1, u2)
