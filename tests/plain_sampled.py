"""Plain, readable implementation of the sampled-data loop of issue 10, as an oracle for the tests.

Written from the text of the discrete-time law (docs/robot-loop.md), with the paper's equations
taken from ``plain_model`` (itself independent of the package): at each sample ``t_k = k T``,
leaders before followers, every robot computes ``e``, ``η*``, ``η̇*`` from its state and the newest
leader message it has (the one sent ``delay`` samples ago, the one of sample 0 before that), its
torque by (22) or (24a) clipped to the limit, ``ρ_{k+1} = ρ_k exp(-F T)`` and
``Θ̂_{k+1} = Θ̂_k - T γ Φᵀ η̃`` (or the normalised step, divided by ``1 + T γ |Φ|²``, then
projected onto a box). Between samples the plant is integrated either by classical Runge-Kutta
on ``ceil(T / substep)`` equal substeps (``plant="rk4"``, the scheme of the compiled loop's
``plant_integrator = "rk4"``, so the two agree to rounding) or accurately, by SciPy's DOP853 at
rtol = atol = 1e-12 over each interval (``plant="accurate"``). No noise, no loss; the leader's
acceleration is the one it sends (``leader_acceleration="message"``) or the backward difference of
the last two distinct messages the follower used, divided by their stamps' difference (zero while
it has used only one; ``"estimate"``).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from plain_model import (
    coriolis_matrix,
    error_dynamics,
    formation_errors,
    inertia_matrix,
    known_parameter_control,
    regressor_Phi,
    robot_dynamics,
    topological_order,
    unicycle_kinematics,
    virtual_controls,
    virtual_controls_derivative,
    weight_function_F,
)
from scipy.integrate import solve_ivp


def plain_sampled_loop(
    controller: str,
    parents: list[int],
    offsets: np.ndarray,
    params: np.ndarray,
    nominal: np.ndarray,
    gains: np.ndarray,
    B: np.ndarray,
    rho0: np.ndarray,
    estimate0: np.ndarray,
    initial: np.ndarray,  # (N, 5) x, y, theta, v, omega
    reference_start: np.ndarray,
    reference: Callable[[float], tuple[float, float, float, float]],  # v_r, ω_r, v̇_r, ω̇_r
    excitation: Callable[[float], tuple[float, float]],  # p, ṗ
    F_threshold: float,
    rate_hz: float,
    duration: float,
    torque_limit: float | None,
    delay: int,
    substep: float = 5e-3,
    normalized: bool = False,
    bounds: np.ndarray | None = None,
    rho_mode: str = "leader",
    plant: str = "rk4",
    leader_acceleration: str = "message",
) -> dict[str, np.ndarray]:
    """Run the loop; returns per-sample ``t`` (K,), ``states`` (K, N, 5) at the samples, ``tau``
    (K, N, 2) held torques (for the kinematic law: the velocity commands), ``rho``, ``theta_hat``
    in effect, and ``message_time`` (K, N): the stamp of the leader message each robot used."""
    n = len(parents)
    period = 1.0 / rate_hz
    samples = math.ceil(duration / period - 1e-9)
    order = topological_order(parents)
    pose_r = np.array(reference_start, dtype=float)
    robots = np.array(initial, dtype=float)
    rho = np.array(rho0, dtype=float)
    theta_hat = np.array(estimate0, dtype=float)
    sent: list[list[np.ndarray]] = [[] for _ in range(n)]  # every message a robot sent, by sample
    held = np.zeros((n, 2))  # u = B τ (dynamic laws) or (v*, ω*) (kinematic)
    used: list[list[np.ndarray]] = [[] for _ in range(n)]  # the distinct messages each follower used
    out = {
        name: [] for name in ("t", "states", "tau", "rho", "theta_hat", "message_time")
    }  # lists of per-sample arrays

    def plant_rate(t: float, pose_r: np.ndarray, robots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        v_r, w_r, _, _ = reference(t)
        d_ref = unicycle_kinematics(pose_r[2], v_r, w_r)
        d_robots = np.zeros_like(robots)
        for i in range(n):
            x, y, theta, v, w = robots[i]
            d_robots[i, :3] = unicycle_kinematics(theta, v, w)
            if controller != "kinematic":
                m1, m2, c = params[i]
                d_robots[i, 3:] = robot_dynamics(
                    inertia_matrix(m1, m2), coriolis_matrix(c, w), np.array([v, w]), held[i]
                )
        return d_ref, d_robots

    for k in range(samples):
        t = k * period
        v_r, w_r, v_r_dot, w_r_dot = reference(t)
        p, p_dot = excitation(t)
        tau_k, rho_k, theta_k, stamps = np.zeros((n, 2)), rho.copy(), theta_hat.copy(), np.zeros(n)
        states_k = robots.copy()
        for i in order:
            kx, ky, ktheta, kd, gamma = gains[i]
            x, y, theta, v, w = robots[i]
            leader = parents[i]
            if leader < 0:
                stamp, leader_pose = t, pose_r.copy()
                eta_l, eta_l_dot = np.array([v_r, w_r]), np.array([v_r_dot, w_r_dot])
                eta_forwarded = eta_l
            else:
                message = sent[leader][max(k - delay, 0)]
                stamp, leader_pose, eta_l, eta_l_dot = message[0], message[1:4], message[4:6], message[6:8]
                eta_forwarded = message[8:10]
                if not used[i] or used[i][-1][0] != stamp:
                    used[i].append(message)
                if leader_acceleration == "estimate":
                    if len(used[i]) < 2:
                        eta_l_dot = np.zeros(2)
                    else:
                        last, before = used[i][-1], used[i][-2]
                        eta_l_dot = (last[4:6] - before[4:6]) / (last[0] - before[0])
            e = formation_errors(leader_pose, np.array([x, y, theta]), offsets[i])
            eta_star = virtual_controls(e, eta_l, rho[i], p, kx, ky, ktheta)
            eta = eta_star if controller == "kinematic" else np.array([v, w])
            e_dot = error_dynamics(e, eta, eta_l)
            F_leader, F_reference = weight_function_F(eta_l, F_threshold), weight_function_F(eta_forwarded, F_threshold)
            F = {"leader": F_leader, "forwarded": F_reference, "minimum": min(F_leader, F_reference)}[rho_mode]
            rho_dot = -F * rho[i]
            eta_star_dot = virtual_controls_derivative(
                e, e_dot, eta_l, eta_l_dot, rho[i], rho_dot, p, p_dot, kx, ky, ktheta
            )
            eta_tilde = eta - eta_star
            M_nominal, C_nominal = inertia_matrix(nominal[i, 0], nominal[i, 1]), coriolis_matrix(nominal[i, 2], w)
            if controller == "kinematic":
                held[i] = eta_star
                tau_k[i] = eta_star
                robots[i, 3:] = eta_star
                acceleration = eta_star_dot
                velocity = eta_star
            else:
                Phi = regressor_Phi(eta_star, eta_star_dot, w)
                if controller == "adaptive":
                    u = Phi @ theta_hat[i] - kd * eta_tilde
                    step = period / (1 + period * gamma * np.sum(Phi**2)) if normalized else period
                    theta_hat[i] = theta_hat[i] - step * gamma * Phi.T @ eta_tilde
                    if bounds is not None:  # projection onto the box of plausible values
                        theta_hat[i] = np.clip(theta_hat[i], bounds[:, 0], bounds[:, 1])
                else:
                    u = known_parameter_control(M_nominal, C_nominal, eta_star, eta_star_dot, eta_tilde, kd)
                tau = np.linalg.solve(B[i], u)
                if torque_limit is not None:
                    tau = np.clip(tau, -torque_limit, torque_limit)
                tau_k[i] = tau
                held[i] = B[i] @ tau
                acceleration = np.linalg.solve(M_nominal, held[i] - C_nominal @ eta)
                velocity = eta
            sent[i].append(np.array([t, x, y, theta, *velocity, *acceleration, *eta_forwarded]))
            stamps[i] = stamp
            rho[i] = rho[i] * math.exp(-F * period)
        out["t"].append(t)
        out["states"].append(states_k)
        out["tau"].append(tau_k)
        out["rho"].append(rho_k)
        out["theta_hat"].append(theta_k)
        out["message_time"].append(stamps)

        t_next = min((k + 1) * period, duration)
        if plant == "accurate":

            def rate(a: float, z: np.ndarray) -> np.ndarray:
                d_ref, d_robots = plant_rate(a, z[:3], z[3:].reshape(n, 5))
                return np.concatenate([d_ref, d_robots.ravel()])

            z = solve_ivp(
                rate, (t, t_next), np.concatenate([pose_r, robots.ravel()]), method="DOP853", rtol=1e-12, atol=1e-12
            ).y[:, -1]
            pose_r, robots = z[:3], z[3:].reshape(n, 5)
            continue
        steps = max(1, math.ceil((t_next - t) / substep - 1e-9))
        h = (t_next - t) / steps
        for s in range(steps):
            a = t + s * h
            k1 = plant_rate(a, pose_r, robots)
            k2 = plant_rate(a + h / 2, pose_r + h / 2 * k1[0], robots + h / 2 * k1[1])
            k3 = plant_rate(a + h / 2, pose_r + h / 2 * k2[0], robots + h / 2 * k2[1])
            k4 = plant_rate(a + h, pose_r + h * k3[0], robots + h * k3[1])
            pose_r = pose_r + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            robots = robots + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    return {name: np.array(values) for name, values in out.items()}
