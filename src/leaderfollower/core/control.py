"""Control laws of the paper as pure functions of time-signals, own state and the leader's state.

Nothing here knows about fleets, arrays of robots or integrators: each function takes numbers and
returns numbers, compiled with Numba and callable from plain Python, so a real robot's control
loop can call the same code the simulator calls. Notation and equation numbers are the paper's;
``e = (e_θ, e_x, e_y)`` is the formation error of a follower with respect to its leader ``l``.

The functions are inlined where they are called (``inline="always"``) and written without
branches (a choice between two values computed beforehand is a select): the ensemble engine calls
them inside loops over its lanes, which LLVM turns into vector instructions only when the loop
body has no calls and no branches. :mod:`leaderfollower.core.law` composes them into the closed
loop of one robot.
"""

from __future__ import annotations

import numpy as np

from leaderfollower._jit import jit
from leaderfollower.core.layout import RHO_FORWARDED, RHO_LEADER
from leaderfollower.core.model import coriolis_term, inertia_times
from leaderfollower.signals.trig import sincos

SERIES_BELOW = 2e-2
"""``|s|`` under which ``sinc`` and its derivative use their Taylor series (to full double
precision there; the closed forms lose digits to cancellation near 0)."""


@jit(inline=True)
def sinc(s: float) -> float:
    """``φ(s) = sin(s)/s`` with ``φ(0) = 1`` (series near 0 to full double precision)."""
    closed = abs(s) >= SERIES_BELOW
    s2 = s * s
    series = 1.0 - s2 / 6.0 * (1.0 - s2 / 20.0 * (1.0 - s2 / 42.0))
    sin_s, _ = sincos(s)
    ratio = sin_s / (s if closed else 1.0)
    return ratio if closed else series


@jit(inline=True)
def sinc_derivative(s: float) -> float:
    """``φ'(s) = (s cos s - sin s)/s²`` (series ``-s/3 + s³/30 - s⁵/840`` near 0)."""
    closed = abs(s) >= SERIES_BELOW
    s2 = s * s
    series = -s / 3.0 * (1.0 - s2 / 10.0 * (1.0 - s2 / 28.0))
    sin_s, cos_s = sincos(s)
    safe = s if closed else 1.0
    ratio = (s * cos_s - sin_s) / (safe * safe)
    return ratio if closed else series


@jit(inline=True)
def formation_error(
    x: float, y: float, theta: float, x_l: float, y_l: float, theta_l: float, d_x: float, d_y: float
) -> tuple[float, float, float]:
    """``(e_θ, e_x, e_y)`` of eq (5): the leader's offset pose in the follower's frame.

    The offsets ``d_x, d_y`` are in the global frame: ``p_x = x_l - x - d_x``.
    """
    p_x = x_l - x - d_x
    p_y = y_l - y - d_y
    sin_t, cos_t = sincos(theta)
    return theta_l - theta, cos_t * p_x + sin_t * p_y, -sin_t * p_x + cos_t * p_y


@jit(inline=True)
def error_rates(
    e_theta: float, e_x: float, e_y: float, v: float, omega: float, v_l: float, omega_l: float
) -> tuple[float, float, float]:
    """``(ė_θ, ė_x, ė_y)`` of eq (6), with the follower's actual ``v, ω``."""
    sin_e, cos_e = sincos(e_theta)
    return omega_l - omega, omega * e_y - v + v_l * cos_e, -omega * e_x + v_l * sin_e


@jit(inline=True)
def weight_gain(v_l: float, omega_l: float, threshold: float) -> float:
    """``F(η_l)`` of eq (12) with ``α(s) = s``: 0 inside the dead zone ``|η_l| <= threshold``."""
    norm = np.sqrt(v_l * v_l + omega_l * omega_l)
    return 0.0 if norm <= threshold else norm


@jit(inline=True)
def rho_gain(mode: int, v_l: float, w_l: float, v_r: float, w_r: float, threshold: float) -> float:
    """``F`` of (11)-(12) for the weight ρ of a robot: of its leader's actual velocity ``η_l`` (the
    paper's law), of the reference's velocity ``η_r`` forwarded down the tree, or the smaller."""
    of_leader = weight_gain(v_l, w_l, threshold)
    of_reference = weight_gain(v_r, w_r, threshold)
    smaller = of_leader if of_leader < of_reference else of_reference
    other = of_reference if mode == RHO_FORWARDED else smaller
    return of_leader if mode == RHO_LEADER else other


@jit(inline=True)
def virtual_control(
    e_theta: float,
    e_x: float,
    e_y: float,
    v_l: float,
    omega_l: float,
    rho: float,
    p: float,
    kx: float,
    ky: float,
    ktheta: float,
) -> tuple[float, float]:
    """``(v*, ω*)`` of eq (10): the velocities that drive the formation error to zero."""
    n = np.sqrt(e_x * e_x + e_y * e_y)
    _, cos_e = sincos(e_theta)
    v_star = v_l * cos_e + kx * e_x
    omega_star = omega_l + ktheta * e_theta + ky * e_y * v_l * sinc(e_theta) + rho * ky * p * n
    return v_star, omega_star


@jit(inline=True)
def virtual_control_rate(
    e_theta: float,
    e_x: float,
    e_y: float,
    e_theta_dot: float,
    e_x_dot: float,
    e_y_dot: float,
    v_l: float,
    omega_l: float,
    v_l_dot: float,
    omega_l_dot: float,
    rho: float,
    rho_dot: float,
    p: float,
    p_dot: float,
    kx: float,
    ky: float,
    ktheta: float,
) -> tuple[float, float]:
    """``(v̇*, ω̇*)``: the exact time derivative of eq (10), needed by (22) and (24).

    ``ė`` comes from (6) and ``ρ̇`` from (11); ``v̇_l, ω̇_l`` is the leader's actual acceleration.
    ``d|e_xy|/dt`` is taken as 0 where ``|e_xy| = 0``.
    """
    n = np.sqrt(e_x * e_x + e_y * e_y)
    moving = n > 0.0
    ratio = (e_x * e_x_dot + e_y * e_y_dot) / (n if moving else 1.0)
    n_dot = ratio if moving else 0.0
    phi = sinc(e_theta)
    sin_e, cos_e = sincos(e_theta)
    v_star_dot = v_l_dot * cos_e - v_l * sin_e * e_theta_dot + kx * e_x_dot
    omega_star_dot = (
        omega_l_dot
        + ktheta * e_theta_dot
        + ky * (e_y_dot * v_l * phi + e_y * v_l_dot * phi + e_y * v_l * sinc_derivative(e_theta) * e_theta_dot)
        + ky * (rho_dot * p * n + rho * p_dot * n + rho * p * n_dot)
    )
    return v_star_dot, omega_star_dot


@jit(inline=True)
def known_parameter_control(
    m1: float,
    m2: float,
    c: float,
    omega: float,
    v_star: float,
    omega_star: float,
    v_star_dot: float,
    omega_star_dot: float,
    v_tilde: float,
    omega_tilde: float,
    kd: float,
) -> tuple[float, float]:
    """``u = M η̇* + C(ω) η* - k_d η̃`` of eq (22)."""
    mv, mw = inertia_times(m1, m2, v_star_dot, omega_star_dot)
    cv, cw = coriolis_term(c, omega, v_star, omega_star)
    return mv + cv - kd * v_tilde, mw + cw - kd * omega_tilde


@jit(inline=True)
def regressor(
    omega: float, v_star: float, omega_star: float, v_star_dot: float, omega_star_dot: float
) -> tuple[float, float, float, float, float, float]:
    """Rows of ``Φ`` of (25), ``Φ Θ = M η̇* + C(ω) η*`` for ``Θ = [m1, m2, c]``, row-major."""
    return (
        v_star_dot, omega_star_dot, omega * omega_star,
        omega_star_dot, v_star_dot, -omega * v_star,
    )  # fmt: skip


@jit(inline=True)
def adaptive_control(
    m1_hat: float,
    m2_hat: float,
    c_hat: float,
    omega: float,
    v_star: float,
    omega_star: float,
    v_star_dot: float,
    omega_star_dot: float,
    v_tilde: float,
    omega_tilde: float,
    kd: float,
    gamma: float,
) -> tuple[float, float, float, float, float]:
    """``u`` of (24a) and ``Θ̂̇`` of (24b): returns ``(u1, u2, ṁ1, ṁ2, ċ)`` of the estimates."""
    f11, f12, f13, f21, f22, f23 = regressor(omega, v_star, omega_star, v_star_dot, omega_star_dot)
    u1 = f11 * m1_hat + f12 * m2_hat + f13 * c_hat - kd * v_tilde
    u2 = f21 * m1_hat + f22 * m2_hat + f23 * c_hat - kd * omega_tilde
    return (
        u1,
        u2,
        -gamma * (f11 * v_tilde + f21 * omega_tilde),
        -gamma * (f12 * v_tilde + f22 * omega_tilde),
        -gamma * (f13 * v_tilde + f23 * omega_tilde),
    )
