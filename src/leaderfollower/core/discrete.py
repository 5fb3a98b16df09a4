"""The discrete-time control law of one robot at one sample: what a real robot computes each period.

At sample ``t_k`` (period ``T``) a robot, given its own measured state and its leader's newest
message (pose, velocities, acceleration):

1. computes ``e_k`` (5), ``v*_k, ω*_k`` (10) and ``v̇*_k, ω̇*_k`` with ``ρ̇_k = -F(η_l,k) ρ_k`` (11);
2. computes ``τ_k`` by (22) with its nominal parameters or by (24a) with ``Θ̂_k`` (on ``η`` or, in
   wheel coordinates, on the wheel speeds ``T⁻¹ η``), and clips each
   wheel torque to ``[-τ_max, τ_max]``; the torque is held until ``t_{k+1}`` (zero-order hold);
3. updates ``ρ_{k+1} = ρ_k exp(-F T)`` (exact under the hold) and, for the adaptive law,
   ``Θ̂_{k+1} = Θ̂_k - T γ Φ_kᵀ η̃_k`` (forward Euler of (24b)), or the normalised step
   ``Θ̂_k - T γ Φ_kᵀ η̃_k / (1 + T γ |Φ_k|²)``, then projects ``Θ̂`` onto the box ``[low, high]``.

The kinematic controller (Prop. 3) returns ``(v*, ω*)`` as velocity commands instead of torques.
Every quantity is computed by the compiled laws of :mod:`leaderfollower.core.control`; the
simulator's sampled-data loop and the robot's controller object both call :func:`sample_update`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from leaderfollower.core import control, model
from leaderfollower.core.layout import ADAPTIVE, KINEMATIC

EULER, NORMALIZED = 0, 1
ADAPTATION_CODES = {"euler": EULER, "normalized": NORMALIZED}

# Columns of the row that sample_update fills.
OUT_E = 0  # e_θ, e_x, e_y (5)
OUT_ETA_STAR = 3  # v*, ω* (10)
OUT_ETA_STAR_DOT = 5  # v̇*, ω̇*
OUT_ETA_TILDE = 7  # measured η - η*
OUT_TAU = 9  # held wheel torques after the limit (zero for the kinematic controller)
OUT_COMMAND = 11  # what the plant receives: u = B τ (dynamic laws) or (v*, ω*) (kinematic)
OUT_RHO_NEXT = 13  # ρ_{k+1}
OUT_THETA_HAT_NEXT = 14  # Θ̂_{k+1} (3 values; Θ̂_k copied unless adaptive)
OUT_ACCEL = 17  # the robot's own η̇ to send its followers: M⁻¹(B τ - C(ω) η), or η̇* (kinematic)
OUT_RHO_DOT = 19  # ρ̇_k
OUT_COLUMNS = 20


@njit(cache=True, nogil=True, error_model="numpy")
def clip(value: float, limit: float) -> float:
    """``value`` clipped to ``[-limit, limit]`` (``limit = inf``: no limit)."""
    if value > limit:
        return limit
    if value < -limit:
        return -limit
    return value


@njit(cache=True, nogil=True, error_model="numpy")
def sample_update(
    controller: int,
    own: np.ndarray,
    leader: np.ndarray,
    offset_x: float,
    offset_y: float,
    rho: float,
    theta_hat: np.ndarray,
    nominal: np.ndarray,
    gains: np.ndarray,
    b: np.ndarray,
    b_inverse: np.ndarray,
    velocity_map: np.ndarray,
    velocity_map_inverse: np.ndarray,
    p: float,
    p_dot: float,
    f_threshold: float,
    rho_mode: int,
    period: float,
    torque_limit: float,
    adaptation: int,
    low: np.ndarray,
    high: np.ndarray,
    out: np.ndarray,
) -> None:
    """One sample of the discrete-time law for one robot; writes the row ``out`` (OUT_COLUMNS).

    ``own`` is the robot's measured ``(x, y, θ, v, ω)`` (v, ω ignored by the kinematic law, which
    takes ``η = η*``); ``leader`` is ``(x_l, y_l, θ_l, v_l, ω_l, v̇_l, ω̇_l, v_r, ω_r)``, the last two the
    reference's velocity as the leader forwards it (used by ``rho_mode`` forwarded and minimum); ``nominal`` the
    ``m1, m2, c`` the known-parameter law (22) believes and the robot's own model for the sent
    acceleration; ``gains`` ``kx, ky, kθ, kd, γ``; ``theta_hat`` the estimate ``Θ̂_k`` (adaptive);
    ``low, high`` the projection box of ``Θ̂`` (±inf: none); ``torque_limit`` inf for none;
    ``velocity_map`` ``T`` from the generalised velocity the laws act on to ``(v, ω)`` (identity in
    the paper's reading, the wheel speeds' map in wheel coordinates) and ``velocity_map_inverse`` ``T⁻¹``.
    """
    kx, ky, kth, kd, gamma = gains[0], gains[1], gains[2], gains[3], gains[4]
    x_l, y_l, th_l, v_l, w_l, v_l_dot, w_l_dot = (
        leader[0], leader[1], leader[2], leader[3], leader[4], leader[5], leader[6]
    )  # fmt: skip
    e_th, e_x, e_y = control.formation_error(own[0], own[1], own[2], x_l, y_l, th_l, offset_x, offset_y)
    v_s, w_s = control.virtual_control(e_th, e_x, e_y, v_l, w_l, rho, p, kx, ky, kth)
    if controller == KINEMATIC:
        v, w = v_s, w_s
    else:
        v, w = own[3], own[4]
    ed_th, ed_x, ed_y = control.error_rates(e_th, e_x, e_y, v, w, v_l, w_l)
    gain_f = control.rho_gain(rho_mode, v_l, w_l, leader[7], leader[8], f_threshold)
    rho_dot = -gain_f * rho
    vd_s, wd_s = control.virtual_control_rate(
        e_th, e_x, e_y, ed_th, ed_x, ed_y, v_l, w_l, v_l_dot, w_l_dot, rho, rho_dot, p, p_dot, kx, ky, kth
    )
    v_t, w_t = v - v_s, w - w_s
    m1n, m2n, cn = nominal[0], nominal[1], nominal[2]
    out[OUT_THETA_HAT_NEXT], out[OUT_THETA_HAT_NEXT + 1], out[OUT_THETA_HAT_NEXT + 2] = (
        theta_hat[0], theta_hat[1], theta_hat[2]
    )  # fmt: skip
    if controller == KINEMATIC:
        tau1 = tau2 = 0.0
        command1, command2 = v_s, w_s
        a_v, a_w = vd_s, wd_s
    else:
        qs1, qs2 = model.map_pair(velocity_map_inverse, v_s, w_s)
        qds1, qds2 = model.map_pair(velocity_map_inverse, vd_s, wd_s)
        qt1, qt2 = model.map_pair(velocity_map_inverse, v_t, w_t)
        if controller == ADAPTIVE:
            u1, u2, dm1, dm2, dc = control.adaptive_control(
                theta_hat[0], theta_hat[1], theta_hat[2], w, qs1, qs2, qds1, qds2, qt1, qt2, kd, gamma
            )
            step = period
            if adaptation == NORMALIZED:
                f11, f12, f13, f21, f22, f23 = control.regressor(w, qs1, qs2, qds1, qds2)
                size = f11 * f11 + f12 * f12 + f13 * f13 + f21 * f21 + f22 * f22 + f23 * f23
                step = period / (1.0 + period * gamma * size)
            for j, rate in enumerate((dm1, dm2, dc)):
                value = theta_hat[j] + step * rate
                out[OUT_THETA_HAT_NEXT + j] = min(max(value, low[j]), high[j])
        else:
            u1, u2 = control.known_parameter_control(m1n, m2n, cn, w, qs1, qs2, qds1, qds2, qt1, qt2, kd)
        tau1, tau2 = model.wheel_torques(b_inverse, u1, u2)
        tau1, tau2 = clip(tau1, torque_limit), clip(tau2, torque_limit)
        command1 = b[0, 0] * tau1 + b[0, 1] * tau2
        command2 = b[1, 0] * tau1 + b[1, 1] * tau2
        a_v, a_w = model.acceleration(m1n, m2n, cn, v, w, command1, command2, velocity_map, velocity_map_inverse)
    out[OUT_E], out[OUT_E + 1], out[OUT_E + 2] = e_th, e_x, e_y
    out[OUT_ETA_STAR], out[OUT_ETA_STAR + 1] = v_s, w_s
    out[OUT_ETA_STAR_DOT], out[OUT_ETA_STAR_DOT + 1] = vd_s, wd_s
    out[OUT_ETA_TILDE], out[OUT_ETA_TILDE + 1] = v_t, w_t
    out[OUT_TAU], out[OUT_TAU + 1] = tau1, tau2
    out[OUT_COMMAND], out[OUT_COMMAND + 1] = command1, command2
    out[OUT_RHO_NEXT] = rho * np.exp(-gain_f * period)
    out[OUT_ACCEL], out[OUT_ACCEL + 1] = a_v, a_w
    out[OUT_RHO_DOT] = rho_dot
