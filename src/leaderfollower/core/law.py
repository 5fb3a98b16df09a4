"""The closed loop of one robot, in one function that every engine calls.

:func:`robot_law` computes, for one robot at one instant, the formation error (5), its rate (6),
the virtual controls (10) and their exact rate, the weight's rate (11)-(12) under the law of ρ,
and the control (22) or (24)-(25) with the estimator's rates: everything the controller computes
from its own state, its leader's and the reference's signals. :func:`plant_acceleration` is the
robot's dynamics (2)-(3) under a force. The scalar vector field
(:func:`leaderfollower.core.closedloop.fleet_rhs`), the ensemble engine's SIMD lanes
(:mod:`leaderfollower.engine.lanes`), the discrete-time law of a real robot
(:func:`leaderfollower.core.discrete.sample_update`) and so the controller object all call these
two functions: the closed loop is written once.

``controller`` is given apart from the records: at every call site it is a constant
(``KINEMATIC``, ``DYNAMIC`` or ``ADAPTIVE``), so Numba compiles only that controller's code there
(the others' branches are pruned) and the records hold only numbers.
"""

from __future__ import annotations

from typing import NamedTuple

from leaderfollower._jit import jit
from leaderfollower.core import control, model
from leaderfollower.core.layout import ADAPTIVE, KINEMATIC


class Follower(NamedTuple):
    """What the law reads of the robot itself (SI units): its pose, its velocities (ignored by the
    kinematic law, which takes ``η = η*``), its weight ρ and its estimate ``Θ̂`` (adaptive law)."""

    x: float
    y: float
    theta: float
    v: float
    omega: float
    rho: float
    m1_hat: float
    m2_hat: float
    c_hat: float


class Leader(NamedTuple):
    """What the law knows of the robot's leader: its pose, velocities and accelerations (the
    reference's ``v_r, ω_r`` and rates for a robot behind the reference)."""

    x: float
    y: float
    theta: float
    v: float
    omega: float
    v_dot: float
    omega_dot: float


class Excitation(NamedTuple):
    """The signals of time the law takes: the reference's velocity ``η_r`` (for the laws of ρ
    that forward it) and the excitation ``p(t)`` of (10) with its rate."""

    v_r: float
    omega_r: float
    p: float
    p_dot: float


class RobotConstants(NamedTuple):
    """A robot's constants: its offset (global frame), gains, the parameters ``m1, m2, c`` its laws
    believe (the true ones in the model, the nominal ones on a robot) and the map ``T⁻¹`` from
    ``η = (v, ω)`` to the velocity ``q`` that (2)-(3) and the laws act on, with ``T`` its inverse
    (the identity in the paper's reading, the wheel speeds' map in wheel coordinates)."""

    d_x: float
    d_y: float
    kx: float
    ky: float
    ktheta: float
    kd: float
    gamma: float
    m1: float
    m2: float
    c: float
    to_q: tuple[float, float, float, float]  # T⁻¹, row-major
    to_body: tuple[float, float, float, float]  # T, row-major


class LawSettings(NamedTuple):
    """What every robot of a fleet shares: the law of ρ (``core.layout.RHO_*``), the dead zone of
    ``F`` (12), and whether ``T = I`` for every robot (the maps are then skipped: same numbers)."""

    rho_mode: int
    threshold: float
    body: bool


class LawOutput(NamedTuple):
    """What :func:`robot_law` computes. ``v, omega`` is the velocity the law used (the measured one,
    or ``η*`` for the kinematic law); ``u1, u2`` the generalised force (zero for the kinematic law);
    ``weight`` the ``F`` of (11)-(12); the last three the rates of ``Θ̂`` (24b) (zero unless adaptive)."""

    e_theta: float
    e_x: float
    e_y: float
    e_theta_dot: float
    e_x_dot: float
    e_y_dot: float
    v: float
    omega: float
    v_star: float
    omega_star: float
    v_star_dot: float
    omega_star_dot: float
    v_tilde: float
    omega_tilde: float
    weight: float
    rho_dot: float
    u1: float
    u2: float
    m1_hat_dot: float
    m2_hat_dot: float
    c_hat_dot: float


@jit(inline=True)
def to_q(robot: RobotConstants, body: bool, a: float, b: float) -> tuple[float, float]:
    """``T⁻¹ (a, b)``: a body velocity (or its rate) as the velocity the dynamics act on."""
    t = robot.to_q
    mapped_a, mapped_b = t[0] * a + t[1] * b, t[2] * a + t[3] * b
    return (a if body else mapped_a), (b if body else mapped_b)


@jit(inline=True)
def robot_law(
    controller: int,
    settings: LawSettings,
    own: Follower,
    leader: Leader,
    excitation: Excitation,
    robot: RobotConstants,
) -> LawOutput:
    """The closed loop of one robot: (5), (6), (10) and its rate, (11)-(12), and (22) or (24)-(25)."""
    kx, ky, kth = robot.kx, robot.ky, robot.ktheta
    v_l, w_l = leader.v, leader.omega
    rho, p = own.rho, excitation.p
    e_th, e_x, e_y = control.formation_error(
        own.x, own.y, own.theta, leader.x, leader.y, leader.theta, robot.d_x, robot.d_y
    )
    v_s, w_s = control.virtual_control(e_th, e_x, e_y, v_l, w_l, rho, p, kx, ky, kth)
    if controller == KINEMATIC:
        v, w = v_s, w_s
    else:
        v, w = own.v, own.omega
    ed_th, ed_x, ed_y = control.error_rates(e_th, e_x, e_y, v, w, v_l, w_l)
    weight = control.rho_gain(settings.rho_mode, v_l, w_l, excitation.v_r, excitation.omega_r, settings.threshold)
    rho_dot = -weight * rho
    vd_s, wd_s = control.virtual_control_rate(
        e_th, e_x, e_y, ed_th, ed_x, ed_y, v_l, w_l, leader.v_dot, leader.omega_dot, rho, rho_dot, p,
        excitation.p_dot, kx, ky, kth,
    )  # fmt: skip
    v_t, w_t = v - v_s, w - w_s
    u1 = u2 = dm1 = dm2 = dc = 0.0
    if controller != KINEMATIC:
        # (22)-(24) act on q = T⁻¹ η: η itself in the paper's reading, the wheel speeds in wheel
        # coordinates (core.physical); the Coriolis term takes the body's ω either way.
        body = settings.body
        qs1, qs2 = to_q(robot, body, v_s, w_s)
        qds1, qds2 = to_q(robot, body, vd_s, wd_s)
        qt1, qt2 = to_q(robot, body, v_t, w_t)
        if controller == ADAPTIVE:
            u1, u2, dm1, dm2, dc = control.adaptive_control(
                own.m1_hat, own.m2_hat, own.c_hat, w, qs1, qs2, qds1, qds2, qt1, qt2, robot.kd, robot.gamma
            )
        else:
            u1, u2 = control.known_parameter_control(
                robot.m1, robot.m2, robot.c, w, qs1, qs2, qds1, qds2, qt1, qt2, robot.kd
            )
    return LawOutput(
        e_th, e_x, e_y, ed_th, ed_x, ed_y, v, w, v_s, w_s, vd_s, wd_s, v_t, w_t, weight, rho_dot, u1, u2, dm1, dm2, dc
    )


@jit(inline=True)
def plant_acceleration(
    robot: RobotConstants, body: bool, v: float, omega: float, u1: float, u2: float
) -> tuple[float, float]:
    """``(v̇, ω̇)`` of (2)-(3) under the force ``u``: ``T M⁻¹ (u - C(ω) q)`` at ``q = T⁻¹ η``, with the
    parameters of ``robot``."""
    q1, q2 = to_q(robot, body, v, omega)
    a1, a2 = model.generalised_acceleration(robot.m1, robot.m2, robot.c, omega, q1, q2, u1, u2)
    t = robot.to_body
    mapped_1, mapped_2 = t[0] * a1 + t[1] * a2, t[2] * a1 + t[3] * a2
    return (a1 if body else mapped_1), (a2 if body else mapped_2)
