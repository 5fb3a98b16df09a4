"""The formation controller as one robot's own control loop calls it, one sample at a time.

::

    ctrl = FormationController.from_scenario(scenario, "R2")
    tau = ctrl.step(t, own=RobotState(x, y, theta, v, omega), leader=LeaderMessage(...))
    publish(ctrl.message())  # what this robot sends its own followers

Every call runs the discrete-time law of :mod:`leaderfollower.core.discrete` (the closed loop of
:func:`leaderfollower.core.law.robot_law`, the same code the simulator's engines call); the
object only keeps the controller's own state (``ρ`` and, for the adaptive law, ``Θ̂``) and the last
leader messages. It imports NumPy, Numba and the package's ``core`` and ``signals`` only: no
Matplotlib, no SciPy integrator, no scenario files, so a ROS 2 node or a microcontroller bridge can
import it alone (docs/robot-loop.md).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from leaderfollower.core.discrete import ADAPTATION_CODES, SampleOutput, Sampling, sample_update
from leaderfollower.core.law import Excitation, Follower, LawSettings, Leader, RobotConstants
from leaderfollower.core.layout import ADAPTIVE, CONTROLLER_CODES, KINEMATIC, RHO_MODE_CODES
from leaderfollower.signals.expressions import compile_expression, evaluate_bank, pack_signals

GAIN_NAMES = ("kx", "ky", "ktheta", "kd", "gamma")
PARAM_NAMES = ("m1", "m2", "c")


@dataclass(frozen=True)
class RobotState:
    """What a robot measures of itself: pose (m, rad) and velocities ``v`` (m/s), ``ω`` (rad/s)."""

    x: float
    y: float
    theta: float
    v: float = 0.0
    omega: float = 0.0


@dataclass(frozen=True)
class LeaderMessage:
    """What a leader sends its followers at one of its samples.

    ``t`` is the leader's time stamp; ``v_dot, omega_dot`` its acceleration, or None when it does
    not send one (the follower then estimates it from the last two messages); ``v_r, omega_r`` the
    reference's velocity the leader forwards (``[excitation] rho_mode`` forwarded and minimum), or
    None: then the message's own ``v, omega`` stand for it (a message from the reference itself).
    """

    t: float
    x: float
    y: float
    theta: float
    v: float
    omega: float
    v_dot: float | None = None
    omega_dot: float | None = None
    v_r: float | None = None
    omega_r: float | None = None


def _numbers(values: Mapping[str, float] | Sequence[float], names: tuple[str, ...], what: str) -> np.ndarray:
    if isinstance(values, Mapping):
        values = [values[name] for name in names]
    array = np.array(values, dtype=float)
    if array.shape != (len(names),) or not np.all(np.isfinite(array)):
        raise ValueError(f"{what}: expected {len(names)} finite numbers ({', '.join(names)}), got {values!r}")
    return array


class FormationController:
    """One robot's formation controller: kinematic (Prop. 3), known-parameter (22) or adaptive (24).

    ``params`` is what the controller believes (``m1, m2, c``): the known-parameter law uses it,
    and every law uses it for the acceleration it sends in :meth:`message`. ``rate_hz`` fixes the
    period ``T`` of the updates of ``ρ`` and ``Θ̂``. ``p`` is the excitation ``p(t)`` of (10b).
    ``velocity_map`` is ``T`` with ``(v, ω) = T q`` for the velocity ``q`` the laws act on: the
    identity in the paper's reading, the wheel speeds' map (:func:`leaderfollower.core.physical.velocity_map`)
    in wheel coordinates, where :meth:`step` returns the wheel torques ``(τ_R, τ_L)``.
    """

    def __init__(
        self,
        kind: str,
        gains: Mapping[str, float] | Sequence[float],
        params: Mapping[str, float] | Sequence[float],
        offset: Sequence[float],
        rate_hz: float,
        *,
        p: str = "20*sin(0.5*t)",
        F_threshold: float = 0.1,
        rho0: float = 1.0,
        estimate0: Sequence[float] = (0.0, 0.0, 0.0),
        B: Sequence[Sequence[float]] = ((1.0, 0.0), (0.0, 1.0)),
        torque_limit: float | None = None,
        leader_acceleration: str = "message",
        estimate_bounds: Sequence[Sequence[float]] | None = None,
        adaptation: str = "euler",
        rho_mode: str = "leader",
        velocity_map: Sequence[Sequence[float]] = ((1.0, 0.0), (0.0, 1.0)),
    ) -> None:
        if kind not in CONTROLLER_CODES:
            raise ValueError(f"kind: expected one of {', '.join(CONTROLLER_CODES)}, got {kind!r}")
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz: expected a positive number, got {rate_hz!r}")
        if torque_limit is not None and not (math.isfinite(torque_limit) and torque_limit > 0):
            raise ValueError(f"torque_limit: expected a positive number or None, got {torque_limit!r}")
        if leader_acceleration not in ("message", "estimate"):
            raise ValueError(f"leader_acceleration: expected message or estimate, got {leader_acceleration!r}")
        if rho_mode not in RHO_MODE_CODES:
            raise ValueError(f"rho_mode: expected one of {', '.join(RHO_MODE_CODES)}, got {rho_mode!r}")
        if adaptation not in ADAPTATION_CODES:
            raise ValueError(f"adaptation: expected one of {', '.join(ADAPTATION_CODES)}, got {adaptation!r}")
        self.kind = kind
        self.code = CONTROLLER_CODES[kind]
        self.gains = _numbers(gains, GAIN_NAMES, "gains")
        self.params = _numbers(params, PARAM_NAMES, "params")
        self.offset = _numbers(offset, ("d_x", "d_y"), "offset")
        self.period = 1.0 / float(rate_hz)
        self.b = np.array(B, dtype=float).reshape(2, 2)
        self.b_inverse = np.linalg.inv(self.b)
        self.velocity_map = np.array(velocity_map, dtype=float).reshape(2, 2)
        if not (np.all(np.isfinite(self.velocity_map)) and abs(np.linalg.det(self.velocity_map)) > 0.0):
            raise ValueError(f"velocity_map: expected an invertible 2x2 matrix, got {velocity_map!r}")
        self.velocity_map_inverse = np.linalg.inv(self.velocity_map)
        self.f_threshold = float(F_threshold)
        self.torque_limit = math.inf if torque_limit is None else float(torque_limit)
        self.leader_acceleration = leader_acceleration
        self.adaptation = ADAPTATION_CODES[adaptation]
        self.rho_mode = RHO_MODE_CODES[rho_mode]
        self._forwarded = (0.0, 0.0)  # the reference's velocity this robot forwards to its followers
        bounds = np.array(estimate_bounds, dtype=float) if estimate_bounds is not None else None
        self.low = np.full(3, -np.inf) if bounds is None else bounds[:, 0].copy()
        self.high = np.full(3, np.inf) if bounds is None else bounds[:, 1].copy()
        self._p = pack_signals([compile_expression(p)])
        self.rho = float(rho0)
        self.theta_hat = _numbers(estimate0, PARAM_NAMES, "estimate0") if self.code == ADAPTIVE else None
        self._received: list[LeaderMessage] = []  # the last two distinct messages, oldest first
        self._out: SampleOutput | None = None
        self._last: tuple[float, RobotState] | None = None
        self._settings = LawSettings(
            self.rho_mode, self.f_threshold, bool(np.array_equal(self.velocity_map, np.eye(2)))
        )
        flat = lambda matrix: tuple(float(value) for value in np.ravel(matrix))  # noqa: E731
        self._constants = RobotConstants(
            *(float(value) for value in (*self.offset, *self.gains, *self.params)),
            flat(self.velocity_map_inverse), flat(self.velocity_map),
        )  # fmt: skip
        self._sampling = Sampling(
            self.period, self.torque_limit, self.adaptation, flat(self.low), flat(self.high), flat(self.b),
            flat(self.b_inverse),
        )  # fmt: skip

    @classmethod
    def from_scenario(cls, scenario: Any, name: str, rate_hz: float | None = None) -> FormationController:
        """The controller of robot ``name`` of a scenario (its gains, nominal parameters, offset,
        ``rho0``, ``estimate0``, B, the scenario's ``p`` and ``[robot_loop]`` settings)."""
        robots = {robot.name: robot for robot in scenario.robots}
        if name not in robots:
            raise ValueError(f"no robot named {name!r} in scenario {scenario.name!r}")
        robot = robots[name]
        loop = scenario.robot_loop
        if rate_hz is None:
            rate_hz = getattr(robot, "rate_hz", None) or (loop.rate_hz if loop is not None else None)
        if rate_hz is None:
            raise ValueError("rate_hz: the scenario has no [robot_loop] table; give the rate")
        settings = {}
        if loop is not None:
            settings = {
                "torque_limit": loop.torque_limit,
                "leader_acceleration": loop.leader_acceleration,
                "estimate_bounds": loop.estimate_bounds,
                "adaptation": loop.adaptation,
            }
        nominal = getattr(robot, "nominal_params", None) or robot.params
        model = getattr(scenario, "model", None)
        if model is not None and model.coordinates == "wheels":
            settings["velocity_map"] = robot.physical.velocity_map()
        return cls(
            scenario.controller,
            robot.gains.as_array(),
            nominal.as_array(),
            robot.offset,
            rate_hz,
            p=scenario.excitation.p,
            F_threshold=scenario.excitation.F_threshold,
            rho_mode=scenario.excitation.rho_mode,
            rho0=robot.rho0,
            estimate0=robot.estimate0,
            B=robot.B,
            **settings,
        )

    def _leader(self, leader: LeaderMessage) -> Leader:
        """The leader as the law takes it, from the newest message and the one before (and the
        reference's velocity it forwards, kept for this robot's own message)."""
        if not self._received or leader.t != self._received[-1].t:
            self._received = [*self._received[-1:], leader]
        if self.leader_acceleration == "message" and leader.v_dot is not None and leader.omega_dot is not None:
            v_dot, omega_dot = leader.v_dot, leader.omega_dot
        elif len(self._received) == 2:
            older, newer = self._received
            gap = newer.t - older.t
            v_dot, omega_dot = (newer.v - older.v) / gap, (newer.omega - older.omega) / gap
        else:
            v_dot = omega_dot = 0.0
        forwarded = (
            (leader.v, leader.omega) if leader.v_r is None or leader.omega_r is None else (leader.v_r, leader.omega_r)
        )
        self._forwarded = (float(forwarded[0]), float(forwarded[1]))
        return Leader(*(float(value) for value in (leader.x, leader.y, leader.theta, leader.v, leader.omega)),
                      float(v_dot), float(omega_dot))  # fmt: skip

    def step(self, t: float, own: RobotState, leader: LeaderMessage) -> tuple[float, float]:
        """One sample at time ``t``: the wheel torques ``(τ1, τ2)`` to hold until the next sample
        (clipped to the torque limit), or for the kinematic controller the velocity command
        ``(v*, ω*)``. Updates ``ρ`` and ``Θ̂`` for the next sample."""
        p, p_dot = evaluate_bank(self._p, 0, float(t))
        theta_hat = self.theta_hat if self.theta_hat is not None else np.zeros(3)
        state = Follower(*(float(value) for value in (own.x, own.y, own.theta, own.v, own.omega, self.rho, *theta_hat)))
        leader_now = self._leader(leader)
        excitation = Excitation(*self._forwarded, float(p), float(p_dot))
        out = sample_update(self.code, self._settings, state, leader_now, excitation, self._constants, self._sampling)
        self._out = out
        self.rho = float(out.rho_next)
        if self.theta_hat is not None:
            self.theta_hat = np.array([out.m1_hat_next, out.m2_hat_next, out.c_hat_next])
        self._last = (float(t), own)
        if self.code == KINEMATIC:
            return float(out.command1), float(out.command2)
        return float(out.tau1), float(out.tau2)

    def _output(self) -> SampleOutput:
        if self._out is None:
            raise RuntimeError("call step() first")
        return self._out

    @property
    def error(self) -> tuple[float, float, float]:
        """``(e_θ, e_x, e_y)`` (5) at the last sample."""
        law = self._output().law
        return float(law.e_theta), float(law.e_x), float(law.e_y)

    @property
    def virtual_velocities(self) -> tuple[float, float]:
        """``(v*, ω*)`` (10) at the last sample."""
        law = self._output().law
        return float(law.v_star), float(law.omega_star)

    def message(self) -> LeaderMessage:
        """The message this robot sends its followers after its last :meth:`step`: its measured
        pose and velocities (the kinematic robot: its new velocity command) and its acceleration
        ``M⁻¹(B τ - C(ω) η)`` by its own model (the kinematic robot: ``η̇*``)."""
        if self._last is None:
            raise RuntimeError("message(): call step() first")
        t, own = self._last
        v, omega = (own.v, own.omega) if self.code != KINEMATIC else self.virtual_velocities
        out = self._output()
        return LeaderMessage(
            t, own.x, own.y, own.theta, v, omega, float(out.accel_v), float(out.accel_w), *self._forwarded
        )  # fmt: skip
