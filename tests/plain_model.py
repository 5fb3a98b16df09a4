"""Plain, readable reference implementation of the leader-follower closed loop.

This module is an independent oracle for the test suite: it is written directly
from the equations of Maghenem, Loria, Panteley, "Adaptive leader-follower
formation control of mobile robots following arbitrary reference trajectories"
(equation numbers below are the paper's) and the accompanying model notes.
It favours clarity over speed: one Python loop over the robots, in topological
order of the leader tree, with small helpers named after the paper's quantities.

State layout of ``y``::

    [x_r, y_r, theta_r]                         reference vehicle (4)
    then one block per robot, in the given robot order:
    kinematic: [x, y, theta, rho]                                (4)
    dynamic:   [x, y, theta, v, omega, rho]                      (6)
    adaptive:  [x, y, theta, v, omega, rho, m1_hat, m2_hat, c_hat] (9)

Conventions: ``parents[i] == -1`` means robot i is led by the reference vehicle.
Offsets ``d = (d_x, d_y)`` are expressed in the global frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

CONTROLLERS = ("kinematic", "dynamic", "adaptive")
BLOCK_SIZE = {"kinematic": 4, "dynamic": 6, "adaptive": 9}
REFERENCE = -1

# Below this |s| the sinc function and its derivative are evaluated by series.
SINC_SERIES_THRESHOLD = 1e-2


@dataclass(frozen=True)
class PlainFleet:
    controller: str  # "kinematic" | "dynamic" | "adaptive"
    parents: list[int]  # parents[i] = index of robot i's leader, -1 = reference
    offsets: np.ndarray  # (N, 2) d_x, d_y
    params: np.ndarray  # (N, 3) true m1, m2, c
    gains: np.ndarray  # (N, 5) kx, ky, ktheta, kd, gamma
    F_threshold: float
    reference: Callable[[float], tuple[float, float, float, float]]  # t -> (v_r, w_r, v_r', w_r')
    excitation: Callable[[float], tuple[float, float]]  # t -> (p, p')
    rho_mode: str = "leader"  # leader: F(eta_leader) | forwarded: F(eta_reference) | minimum: the smaller
    # (N, 2) wheel radius r and half axle b: Fukao's wheel coordinates, where M, C and the laws act on
    # the wheel speeds (w_R, w_L) and u is the wheel torque; None: the paper's reading on (v, omega)
    wheels: np.ndarray | None = None


# ---------------------------------------------------------------------------
# Scalar helper functions
# ---------------------------------------------------------------------------


def sinc(s: float) -> float:
    """phi(s) = sin(s)/s with phi(0) = 1 (used in (10b))."""
    if abs(s) < SINC_SERIES_THRESHOLD:
        # sum_k (-1)^k s^(2k) / (2k+1)!; for |s| < 1e-2 the s^8 term is < 3e-22.
        s2 = s * s
        return 1.0 - s2 / 6.0 + s2**2 / 120.0 - s2**3 / 5040.0 + s2**4 / 362880.0
    return np.sin(s) / s


def sinc_prime(s: float) -> float:
    """phi'(s) = (s cos s - sin s) / s^2, with phi'(0) = 0."""
    if abs(s) < SINC_SERIES_THRESHOLD:
        # d/ds of the sinc series: sum_{k>=1} (-1)^k 2k s^(2k-1) / (2k+1)!
        s2 = s * s
        return s * (-1.0 / 3.0 + s2 / 30.0 - s2**2 / 840.0 + s2**3 / 45360.0 - s2**4 / 3991680.0)
    return (s * np.cos(s) - np.sin(s)) / (s * s)


def weight_function_F(eta_leader: np.ndarray, threshold: float) -> float:
    """F(eta) of (12) with alpha(s) = s: 0 if |eta| <= threshold, else |eta|."""
    norm = float(np.hypot(eta_leader[0], eta_leader[1]))
    if norm <= threshold:
        return 0.0
    return norm


# ---------------------------------------------------------------------------
# Robot model: (1)-(3)
# ---------------------------------------------------------------------------


def unicycle_kinematics(theta: float, v: float, omega: float) -> np.ndarray:
    """(1) / (4): [x', y', theta'] = [v cos theta, v sin theta, omega]."""
    return np.array([v * np.cos(theta), v * np.sin(theta), omega])


def inertia_matrix(m1: float, m2: float) -> np.ndarray:
    """M of (3)."""
    return np.array([[m1, m2], [m2, m1]])


def coriolis_matrix(c: float, omega: float) -> np.ndarray:
    """C(omega) of (3); C(omega) eta = [c omega^2, -c omega v] when eta = [v, omega]."""
    return np.array([[0.0, c * omega], [-c * omega, 0.0]])


# ---------------------------------------------------------------------------
# Formation errors and their dynamics: (5)-(6)
# ---------------------------------------------------------------------------


def formation_errors(leader_pose: np.ndarray, pose: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """e = [e_theta, e_x, e_y] of (5), from the global-frame offsets p_theta, p_x, p_y."""
    x_l, y_l, theta_l = leader_pose
    x, y, theta = pose
    d_x, d_y = offset
    p_theta = theta_l - theta
    p_x = x_l - x - d_x
    p_y = y_l - y - d_y
    e_theta = p_theta
    e_x = np.cos(theta) * p_x + np.sin(theta) * p_y
    e_y = -np.sin(theta) * p_x + np.cos(theta) * p_y
    return np.array([e_theta, e_x, e_y])


def error_dynamics(e: np.ndarray, eta: np.ndarray, eta_leader: np.ndarray) -> np.ndarray:
    """e' of (6), with the robot's actual velocities eta = [v, omega]."""
    e_theta, e_x, e_y = e
    v, omega = eta
    v_l, omega_l = eta_leader
    e_theta_dot = omega_l - omega  # (6a)
    e_x_dot = omega * e_y - v + v_l * np.cos(e_theta)  # (6b)
    e_y_dot = -omega * e_x + v_l * np.sin(e_theta)  # (6c)
    return np.array([e_theta_dot, e_x_dot, e_y_dot])


# ---------------------------------------------------------------------------
# Virtual controls (10) and their time derivatives
# ---------------------------------------------------------------------------


def virtual_controls(
    e: np.ndarray,
    eta_leader: np.ndarray,
    rho: float,
    p: float,
    kx: float,
    ky: float,
    ktheta: float,
) -> np.ndarray:
    """eta* = [v*, omega*] of (10a)-(10b)."""
    e_theta, e_x, e_y = e
    v_l, omega_l = eta_leader
    n = np.hypot(e_x, e_y)  # |e_xy|
    v_star = v_l * np.cos(e_theta) + kx * e_x  # (10a)
    omega_star = (  # (10b)
        omega_l + ktheta * e_theta + ky * e_y * v_l * sinc(e_theta) + rho * ky * p * n
    )
    return np.array([v_star, omega_star])


def virtual_controls_derivative(
    e: np.ndarray,
    e_dot: np.ndarray,
    eta_leader: np.ndarray,
    eta_leader_dot: np.ndarray,
    rho: float,
    rho_dot: float,
    p: float,
    p_dot: float,
    kx: float,
    ky: float,
    ktheta: float,
) -> np.ndarray:
    """d/dt [v*, omega*]: (10) differentiated along (6), (11) and the leader's motion."""
    e_theta, e_x, e_y = e
    e_theta_dot, e_x_dot, e_y_dot = e_dot
    v_l = eta_leader[0]
    v_l_dot, omega_l_dot = eta_leader_dot

    n = np.hypot(e_x, e_y)
    if n == 0.0:
        n_dot = 0.0  # |e_xy| is not differentiable at 0; use 0 by convention
    else:
        n_dot = (e_x * e_x_dot + e_y * e_y_dot) / n

    phi = sinc(e_theta)
    phi_prime = sinc_prime(e_theta)

    v_star_dot = v_l_dot * np.cos(e_theta) - v_l * np.sin(e_theta) * e_theta_dot + kx * e_x_dot
    omega_star_dot = (
        omega_l_dot
        + ktheta * e_theta_dot
        + ky * (e_y_dot * v_l * phi + e_y * v_l_dot * phi + e_y * v_l * phi_prime * e_theta_dot)
        + ky * (rho_dot * p * n + rho * p_dot * n + rho * p * n_dot)
    )
    return np.array([v_star_dot, omega_star_dot])


# ---------------------------------------------------------------------------
# Velocity-level controllers (22), (24)-(25)
# ---------------------------------------------------------------------------


def known_parameter_control(
    M: np.ndarray,
    C: np.ndarray,
    eta_star: np.ndarray,
    eta_star_dot: np.ndarray,
    eta_tilde: np.ndarray,
    kd: float,
) -> np.ndarray:
    """u = M eta*' + C(omega) eta* - kd eta_tilde, (22)."""
    return M @ eta_star_dot + C @ eta_star - kd * eta_tilde


def regressor_Phi(eta_star: np.ndarray, eta_star_dot: np.ndarray, omega: float) -> np.ndarray:
    """Phi of (25), such that Phi @ [m1, m2, c] = M eta*' + C(omega) eta*."""
    v_star, omega_star = eta_star
    v_star_dot, omega_star_dot = eta_star_dot
    return np.array(
        [
            [v_star_dot, omega_star_dot, omega * omega_star],
            [omega_star_dot, v_star_dot, -omega * v_star],
        ]
    )


def wheel_speeds_of(r: float, b: float, eta: np.ndarray) -> np.ndarray:
    """(w_R, w_L) of a body velocity (v, omega): the wheels roll, v = r (w_R + w_L)/2 and
    omega = r (w_R - w_L)/(2 b) (Fukao et al. 2000)."""
    v, omega = eta
    return np.array([(v + b * omega) / r, (v - b * omega) / r])


def robot_dynamics(M: np.ndarray, C: np.ndarray, eta: np.ndarray, u: np.ndarray) -> np.ndarray:
    """eta' from (2): M eta' + C(omega) eta = u."""
    return np.linalg.solve(M, u - C @ eta)


# ---------------------------------------------------------------------------
# Graph
# ---------------------------------------------------------------------------


def topological_order(parents: list[int]) -> list[int]:
    """Robots ordered so that every leader comes before its followers.

    Raises ValueError on a cycle or on a parent index that is not -1 or a robot.
    """
    n_robots = len(parents)
    for i, parent in enumerate(parents):
        if parent != REFERENCE and not (0 <= parent < n_robots):
            raise ValueError(f"robot {i} has invalid parent {parent}")

    order: list[int] = []
    placed = [False] * n_robots
    # Repeatedly place every robot whose leader is already placed (or is the reference).
    while len(order) < n_robots:
        progress = False
        for i in range(n_robots):
            if placed[i]:
                continue
            parent = parents[i]
            if parent == REFERENCE or placed[parent]:
                order.append(i)
                placed[i] = True
                progress = True
        if not progress:
            stuck = [i for i in range(n_robots) if not placed[i]]
            raise ValueError(f"leader graph has a cycle among robots {stuck}")
    return order


# ---------------------------------------------------------------------------
# Closed loop
# ---------------------------------------------------------------------------


def _check_fleet(fleet: PlainFleet, y: np.ndarray) -> int:
    if fleet.controller not in CONTROLLERS:
        raise ValueError(f"unknown controller {fleet.controller!r}")
    n_robots = len(fleet.parents)
    expected = 3 + BLOCK_SIZE[fleet.controller] * n_robots
    if y.shape != (expected,):
        raise ValueError(f"state has shape {y.shape}, expected ({expected},)")
    return n_robots


def _evaluate(t: float, y: np.ndarray, fleet: PlainFleet):
    """Compute the state derivative and all per-robot signals at (t, y)."""
    y = np.asarray(y, dtype=float)
    n_robots = _check_fleet(fleet, y)
    controller = fleet.controller
    block = BLOCK_SIZE[controller]
    order = topological_order(list(fleet.parents))

    dy = np.zeros_like(y)
    signals = {
        "e": np.zeros((n_robots, 3)),
        "e_dot": np.zeros((n_robots, 3)),
        "eta": np.zeros((n_robots, 2)),
        "eta_star": np.zeros((n_robots, 2)),
        "eta_star_dot": np.zeros((n_robots, 2)),
        "eta_tilde": np.zeros((n_robots, 2)),
        "u": np.zeros((n_robots, 2)),
        "rho_dot": np.zeros(n_robots),
    }

    # Reference vehicle (4).
    v_r, omega_r, v_r_dot, omega_r_dot = (float(z) for z in fleet.reference(t))
    reference_pose = y[0:3]
    dy[0:3] = unicycle_kinematics(reference_pose[2], v_r, omega_r)
    eta_reference = np.array([v_r, omega_r])
    eta_reference_dot = np.array([v_r_dot, omega_r_dot])

    p, p_dot = (float(z) for z in fleet.excitation(t))

    # Actual velocity and acceleration of each robot, filled in topological order
    # so that they are available to the robot's followers.
    eta_actual = np.zeros((n_robots, 2))
    eta_actual_dot = np.zeros((n_robots, 2))

    for i in order:
        start = 3 + block * i
        state = y[start : start + block]
        pose = state[0:3]

        parent = fleet.parents[i]
        if parent == REFERENCE:
            leader_pose = reference_pose
            eta_leader = eta_reference
            eta_leader_dot = eta_reference_dot
        else:
            parent_start = 3 + block * parent
            leader_pose = y[parent_start : parent_start + 3]
            eta_leader = eta_actual[parent]
            eta_leader_dot = eta_actual_dot[parent]

        kx, ky, ktheta, kd, gamma = fleet.gains[i]
        m1, m2, c = fleet.params[i]

        if controller == "kinematic":
            rho = state[3]
        else:
            rho = state[5]

        # Formation errors (5) and weight dynamics (11)-(12).
        e = formation_errors(leader_pose, pose, fleet.offsets[i])
        F_leader = weight_function_F(eta_leader, fleet.F_threshold)
        F_reference = weight_function_F(eta_reference, fleet.F_threshold)
        F_value = {"leader": F_leader, "forwarded": F_reference, "minimum": min(F_leader, F_reference)}[fleet.rho_mode]
        rho_dot = -F_value * rho

        # Virtual controls (10).
        eta_star = virtual_controls(e, eta_leader, rho, p, kx, ky, ktheta)

        # Actual velocities: eta = eta* in the kinematic case, else the state.
        if controller == "kinematic":
            eta = eta_star
        else:
            eta = state[3:5].copy()
        omega = eta[1]

        # Error dynamics (6) with the actual velocities, then eta*'.
        e_dot = error_dynamics(e, eta, eta_leader)
        eta_star_dot = virtual_controls_derivative(
            e, e_dot, eta_leader, eta_leader_dot, rho, rho_dot, p, p_dot, kx, ky, ktheta
        )

        # Kinematics (1).
        dy[start : start + 3] = unicycle_kinematics(pose[2], eta[0], eta[1])

        if controller == "kinematic":
            eta_tilde = np.zeros(2)
            u = np.zeros(2)
            eta_dot = eta_star_dot  # acceleration passed on to followers
            dy[start + 3] = rho_dot
        else:
            eta_tilde = eta - eta_star  # (8)
            M = inertia_matrix(m1, m2)  # true parameters, used by the plant
            C = coriolis_matrix(c, omega)
            # The velocity the dynamics and the laws act on: eta itself, or the wheel speeds.
            if fleet.wheels is None:
                q, q_star, q_star_dot = eta, eta_star, eta_star_dot
            else:
                r, b = fleet.wheels[i]
                q, q_star, q_star_dot = (wheel_speeds_of(r, b, z) for z in (eta, eta_star, eta_star_dot))
            q_tilde = q - q_star
            if controller == "dynamic":
                u = known_parameter_control(M, C, q_star, q_star_dot, q_tilde, kd)
            else:
                theta_hat = state[6:9]
                Phi = regressor_Phi(q_star, q_star_dot, omega)
                u = Phi @ theta_hat - kd * q_tilde  # (24a) with (25)
                theta_hat_dot = -gamma * Phi.T @ q_tilde  # (24b)
                dy[start + 6 : start + 9] = theta_hat_dot
            q_dot = robot_dynamics(M, C, q, u)  # (2) with the true M, C
            if fleet.wheels is None:
                eta_dot = q_dot
            else:
                eta_dot = np.array([r * (q_dot[0] + q_dot[1]) / 2.0, r * (q_dot[0] - q_dot[1]) / (2.0 * b)])
            dy[start + 3 : start + 5] = eta_dot
            dy[start + 5] = rho_dot

        eta_actual[i] = eta
        eta_actual_dot[i] = eta_dot

        signals["e"][i] = e
        signals["e_dot"][i] = e_dot
        signals["eta"][i] = eta
        signals["eta_star"][i] = eta_star
        signals["eta_star_dot"][i] = eta_star_dot
        signals["eta_tilde"][i] = eta_tilde
        signals["u"][i] = u
        signals["rho_dot"][i] = rho_dot

    return dy, signals


def plain_vector_field(t: float, y: np.ndarray, fleet: PlainFleet) -> np.ndarray:
    """Time derivative of the full closed-loop state y (layout in the module docstring)."""
    dy, _ = _evaluate(t, y, fleet)
    return dy


def plain_signals(t: float, y: np.ndarray, fleet: PlainFleet) -> dict[str, np.ndarray]:
    """Per-robot e (N,3), e_dot (N,3) from (6), eta (N,2) actual, eta_star (N,2), eta_star_dot (N,2),
    eta_tilde (N,2), u (N,2) (zeros for kinematic), rho_dot (N,)."""
    _, signals = _evaluate(t, y, fleet)
    return signals
