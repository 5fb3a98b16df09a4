"""What a simulation *is*: the immutable, validated configuration of a formation experiment.

A :class:`Scenario` holds the fleet (robots, leaders, offsets, parameters, gains), the reference,
the excitation ``p(t)`` with the weight ρ of eqs (11)-(12), the controller, and the solver and
output settings. Every value is checked when the object is built, whether it comes from a TOML
file (:mod:`leaderfollower.scenario.toml`) or from Python; a bad value raises
:class:`~leaderfollower.errors.ScenarioError` naming the field and what was expected.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from leaderfollower.core.graph import REFERENCE, FormationTree, GraphError, build_tree
from leaderfollower.core.layout import CONTROLLER_CODES, REFERENCE_SIZE, RHO_MODE_CODES, STRIDE
from leaderfollower.errors import ScenarioError
from leaderfollower.signals.expressions import ExpressionError, Program, compile_expression
from leaderfollower.signals.reference import evaluate_signals, signal_bank

CONTROLLERS = ("kinematic", "dynamic", "adaptive")
MAX_SAMPLES = 10_000_000
MAX_SAMPLED_VALUES = 500_000_000
"""Upper bounds on ``duration / dt`` and on the sampled state values (4 GB), kept in memory."""
ENGINES = ("compiled", "scipy")

Vector2 = tuple[float, float]
Vector3 = tuple[float, float, float]
Matrix2 = tuple[Vector2, Vector2]


def _finite(field_name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ScenarioError(field_name, f"expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ScenarioError(field_name, f"expected a finite number, got {value}")
    return value


def _positive(field_name: str, value: float) -> float:
    value = _finite(field_name, value)
    if value <= 0.0:
        raise ScenarioError(field_name, f"expected a positive number, got {value}")
    return value


def _non_negative(field_name: str, value: float) -> float:
    value = _finite(field_name, value)
    if value < 0.0:
        raise ScenarioError(field_name, f"expected a number >= 0, got {value}")
    return value


def _vector(field_name: str, value: Sequence[float], size: int) -> tuple[float, ...]:
    if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)):
        raise ScenarioError(field_name, f"expected a list of {size} numbers, got {value!r}")
    if len(value) != size:
        raise ScenarioError(field_name, f"expected a list of {size} numbers, got {len(value)}")
    return tuple(_finite(f"{field_name}[{k}]", item) for k, item in enumerate(value))


def _whole(field_name: str, value: int, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ScenarioError(field_name, f"expected a whole number >= {low}, got {value!r}")
    return int(value)


def _expression(field_name: str, text: str) -> Program:
    if not isinstance(text, str):
        raise ScenarioError(field_name, f"expected an expression of t as a string, got {text!r}")
    try:
        return compile_expression(text)
    except ExpressionError as error:
        raise ScenarioError(field_name, str(error)) from None


def robot_path(index: int, name: object = None) -> str:
    """How errors name a robot: ``robots[3] (R4)``, or ``robots[3]`` when it has no usable name."""
    return f"robots[{index}] ({name})" if isinstance(name, str) and name.strip() else f"robots[{index}]"


def _set(obj: object, name: str, value: object) -> None:
    """Store a normalised value on a frozen dataclass during ``__post_init__``."""
    object.__setattr__(obj, name, value)


# --- references (eq 4) -------------------------------------------------------------------------


@dataclass(frozen=True)
class ExpressionReference:
    """``v_r(t)``, ``ω_r(t)`` given as expressions of t, differentiated exactly."""

    v: str
    omega: str
    start: Vector3 = (0.0, 0.0, 0.0)
    kind = "expression"

    def __post_init__(self) -> None:
        _set(self, "start", _vector("start", self.start, 3))
        _expression("v", self.v)
        _expression("omega", self.omega)


@dataclass(frozen=True)
class VanishingReference:
    """The paper's vanishing reference: ``v̇_r = -a v_r³``, ``ω̇_r = -b ω_r³`` from ``v0, omega0``."""

    a: float
    b: float
    v0: float
    omega0: float
    start: Vector3 = (0.0, 0.0, 0.0)
    kind = "vanishing"

    def __post_init__(self) -> None:
        _set(self, "a", _non_negative("a", self.a))
        _set(self, "b", _non_negative("b", self.b))
        _set(self, "v0", _finite("v0", self.v0))
        _set(self, "omega0", _finite("omega0", self.omega0))
        _set(self, "start", _vector("start", self.start, 3))


@dataclass(frozen=True)
class SetpointReference:
    """A reference vehicle at rest at ``start``: set-point stabilisation."""

    start: Vector3 = (0.0, 0.0, 0.0)
    kind = "setpoint"

    def __post_init__(self) -> None:
        _set(self, "start", _vector("start", self.start, 3))


@dataclass(frozen=True)
class TableReference:
    """A recorded reference: samples ``t, v, omega``, interpolated by a cubic spline."""

    t: tuple[float, ...]
    v: tuple[float, ...]
    omega: tuple[float, ...]
    start: Vector3 = (0.0, 0.0, 0.0)
    source: str = ""
    kind = "table"

    def __post_init__(self) -> None:
        columns = {}
        for name in ("t", "v", "omega"):
            values = np.asarray(getattr(self, name), dtype=float)
            if values.ndim != 1 or values.size < 2:
                raise ScenarioError(name, "expected a column of at least 2 samples")
            if not np.all(np.isfinite(values)):
                raise ScenarioError(name, "expected finite samples only")
            columns[name] = tuple(values.tolist())
        if not len(columns["t"]) == len(columns["v"]) == len(columns["omega"]):
            raise ScenarioError("t", "expected columns t, v, omega of equal length")
        if np.any(np.diff(columns["t"]) <= 0.0):
            raise ScenarioError("t", "expected strictly increasing times")
        for name, values in columns.items():
            _set(self, name, values)
        _set(self, "start", _vector("start", self.start, 3))


Reference = ExpressionReference | VanishingReference | SetpointReference | TableReference


# --- the fleet ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Params:
    """True inertial parameters of eq (3): ``M = [[m1, m2], [m2, m1]]``, Coriolis coefficient c."""

    m1: float = 0.6227
    m2: float = -0.2577
    c: float = 0.2025

    def __post_init__(self) -> None:
        for name in ("m1", "m2", "c"):
            _set(self, name, _finite(name, getattr(self, name)))
        if not self.m1 > abs(self.m2):
            raise ScenarioError(
                "",
                f"expected M = [[m1, m2], [m2, m1]] positive definite (m1 > |m2|), got m1 = {self.m1}, m2 = {self.m2}",
            )

    def as_array(self) -> np.ndarray:
        return np.array([self.m1, self.m2, self.c])


@dataclass(frozen=True)
class Gains:
    """Control gains: ``kx, ky, ktheta`` of (10), ``kd`` of (22)/(24a), ``gamma`` of (24b)."""

    kx: float = 1.0
    ky: float = 1.0
    ktheta: float = 1.0
    kd: float = 15.0
    gamma: float = 10.0

    def __post_init__(self) -> None:
        for name in ("kx", "ky", "ktheta", "kd", "gamma"):
            _set(self, name, _positive(name, getattr(self, name)))

    def as_array(self) -> np.ndarray:
        return np.array([self.kx, self.ky, self.ktheta, self.kd, self.gamma])


@dataclass(frozen=True)
class InitialState:
    """Initial pose and velocities of a robot (θ is not wrapped)."""

    x: float
    y: float
    theta: float
    v: float = 0.0
    omega: float = 0.0

    def __post_init__(self) -> None:
        for name in ("x", "y", "theta", "v", "omega"):
            _set(self, name, _finite(name, getattr(self, name)))


@dataclass(frozen=True)
class Robot:
    """One unicycle of the fleet and the leader it follows."""

    name: str
    leader: str
    initial: InitialState
    offset: Vector2  # d_x, d_y in the global frame: the leader stands at the follower's place + offset
    params: Params = field(default_factory=Params)
    gains: Gains = field(default_factory=Gains)
    estimate0: Vector3 = (0.0, 0.0, 0.0)
    B: Matrix2 = ((1.0, 0.0), (0.0, 1.0))
    rho0: float = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ScenarioError("name", f"expected a non-empty string, got {self.name!r}")
        if self.name == REFERENCE:
            raise ScenarioError("name", f"'{REFERENCE}' is reserved for the virtual leader")
        if not isinstance(self.leader, str):
            raise ScenarioError("leader", f"expected a robot name or '{REFERENCE}'")
        _set(self, "offset", _vector("offset", self.offset, 2))
        _set(self, "estimate0", _vector("estimate0", self.estimate0, 3))
        if isinstance(self.B, (str, bytes)) or not isinstance(self.B, (Sequence, np.ndarray)) or len(self.B) != 2:
            raise ScenarioError("B", "expected a 2x2 matrix [[b11, b12], [b21, b22]]")
        rows = tuple(_vector(f"B[{k}]", row, 2) for k, row in enumerate(self.B))
        _set(self, "B", rows)
        b = np.array(rows)
        if abs(np.linalg.det(b)) <= 1e-12 * max(1.0, float(np.abs(b).max()) ** 2):
            raise ScenarioError("B", f"expected a full-rank matrix, got the singular {rows}")
        _set(self, "rho0", _non_negative("rho0", self.rho0))


# --- settings ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Excitation:
    """``p(t)`` of (10b) and the weight ρ of (11)-(12): ``rho0``, the dead zone of F, and what
    drives ρ: ``leader`` (the paper: F of the leader's actual velocity), ``forwarded`` (F of the
    reference's velocity, which every leader forwards to its followers) or ``minimum`` (the
    smaller of the two)."""

    p: str = "20*sin(0.5*t)"
    rho0: float = 1.0
    F_threshold: float = 0.1
    rho_mode: str = "leader"

    def __post_init__(self) -> None:
        _expression("p", self.p)
        _set(self, "rho0", _non_negative("rho0", self.rho0))
        _set(self, "F_threshold", _non_negative("F_threshold", self.F_threshold))
        if self.rho_mode not in RHO_MODE_CODES:
            raise ScenarioError("rho_mode", f"expected one of {', '.join(RHO_MODE_CODES)}, got {self.rho_mode!r}")


@dataclass(frozen=True)
class Solver:
    """Integrator settings.

    A run stops as diverged when its state grows past ``divergence_bound``, and as failed after
    ``max_steps`` accepted steps (a reference with a singularity would otherwise crawl forever).
    """

    rtol: float = 1e-8
    atol: float = 1e-10
    engine: str = "compiled"
    divergence_bound: float = 1e6
    max_steps: int = 1_000_000

    def __post_init__(self) -> None:
        _set(self, "rtol", _positive("rtol", self.rtol))
        _set(self, "atol", _positive("atol", self.atol))
        _set(self, "divergence_bound", _positive("divergence_bound", self.divergence_bound))
        _set(self, "max_steps", _whole("max_steps", self.max_steps, 1))
        if self.engine not in ENGINES:
            raise ScenarioError("engine", f"expected one of {', '.join(ENGINES)}, got {self.engine!r}")


@dataclass(frozen=True)
class Output:
    """Sampling of the results (every ``dt`` seconds from 0 to the duration), the ``|e|`` below
    which a robot counts as settled, and the distance between two robots below which the command
    line warns."""

    dt: float = 0.05
    settle_tolerance: float = 1e-3
    min_separation_warning: float = 0.2

    def __post_init__(self) -> None:
        _set(self, "dt", _positive("dt", self.dt))
        _set(self, "settle_tolerance", _positive("settle_tolerance", self.settle_tolerance))
        _set(self, "min_separation_warning", _non_negative("min_separation_warning", self.min_separation_warning))


@dataclass(frozen=True)
class MonteCarlo:
    """A study over random initial conditions around each robot's initial pose."""

    runs: int = 100
    seed: int = 0
    position_spread: float = 3.0
    heading_spread: float = 3.14

    def __post_init__(self) -> None:
        for name, low in (("runs", 1), ("seed", 0)):
            _set(self, name, _whole(name, getattr(self, name), low))
        _set(self, "position_spread", _non_negative("position_spread", self.position_spread))
        _set(self, "heading_spread", _non_negative("heading_spread", self.heading_spread))


@dataclass(frozen=True)
class Scenario:
    """A complete, validated formation experiment."""

    name: str
    duration: float
    controller: str
    reference: Reference
    robots: tuple[Robot, ...]
    excitation: Excitation = field(default_factory=Excitation)
    output: Output = field(default_factory=Output)
    solver: Solver = field(default_factory=Solver)
    montecarlo: MonteCarlo | None = None
    description: str = ""  # one line, shown by `leaderfollower list` and the report

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ScenarioError("name", f"expected a non-empty string, got {self.name!r}")
        if not isinstance(self.description, str) or "\n" in self.description or len(self.description) > 200:
            raise ScenarioError("description", "expected one line of text (at most 200 characters)")
        _set(self, "duration", _positive("duration", self.duration))
        if self.controller not in CONTROLLERS:
            raise ScenarioError("controller", f"expected one of {', '.join(CONTROLLERS)}, got {self.controller!r}")
        if self.output.dt > self.duration:
            raise ScenarioError("output.dt", f"expected at most the duration {self.duration}")
        samples = self.duration / self.output.dt + 2
        values = samples * (REFERENCE_SIZE + len(self.robots) * STRIDE[CONTROLLER_CODES[self.controller]])
        if samples > MAX_SAMPLES or values > MAX_SAMPLED_VALUES:
            raise ScenarioError(
                "output.dt",
                f"expected at most {MAX_SAMPLES:.0e} samples and {MAX_SAMPLED_VALUES:.0e} "
                f"sampled values, got duration / dt = {samples - 2:.3g} samples of "
                f"{values / samples:.0f} values",
            )
        robots = tuple(self.robots)
        if not robots:
            raise ScenarioError("robots", "expected at least one robot")
        _set(self, "robots", robots)
        seen: dict[str, int] = {}
        for i, robot in enumerate(robots):
            if robot.name in seen:
                raise ScenarioError(f"{robot_path(i, robot.name)}.name", f"duplicate robot name '{robot.name}'")
            seen[robot.name] = i
        try:
            tree = build_tree(self.names, [robot.leader for robot in robots])
        except GraphError as error:
            where = robot_path(error.robot, robots[error.robot].name)
            raise ScenarioError(f"{where}.leader", str(error)) from None
        _set(self, "tree", tree)
        if isinstance(self.reference, TableReference):
            if self.reference.t[0] > 0.0 or self.reference.t[-1] < self.duration:
                raise ScenarioError(
                    "reference.file",
                    f"expected samples covering [0, {self.duration}], "
                    f"got [{self.reference.t[0]}, {self.reference.t[-1]}]",
                )
        self._check_signals_finite()

    tree: FormationTree = field(init=False, repr=False, compare=False)

    @property
    def names(self) -> list[str]:
        return [robot.name for robot in self.robots]

    @cached_property
    def sample_times(self) -> np.ndarray:
        """The output times ``0, dt, 2 dt, ...`` up to the duration (included)."""
        count = int(math.floor(self.duration / self.output.dt + 1e-9))
        # k dt rounded to 12 significant digits of the duration, so that t = 57.4 is stored as 57.4
        # and not 57.400000000000006 (1148 * 0.05); the shift is below 1e-12 of the duration.
        times = np.round(np.arange(count + 1) * self.output.dt, 12 - math.floor(math.log10(self.duration)))
        if self.duration - times[-1] > 1e-9 * self.duration:
            times = np.append(times, self.duration)
        return times

    def _check_signals_finite(self) -> None:
        """The reference velocities and p(t) must be finite over the whole run."""
        grid = np.linspace(0.0, self.duration, 2001)
        values = evaluate_signals(signal_bank(self.reference, self.excitation.p), grid)
        for row, name in enumerate(("reference.v", "reference.omega", "excitation.p")):
            bad = ~np.isfinite(values[:, row, :]).all(axis=1)
            if bad.any():
                when = float(grid[np.argmax(bad)])
                raise ScenarioError(
                    name,
                    f"expected a signal finite on [0, {self.duration}], "
                    f"got a non-finite value or derivative at t = {when:g}",
                )
