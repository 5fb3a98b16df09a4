"""What a simulation *is*: the immutable, validated configuration of a formation experiment.

A :class:`Scenario` holds the fleet (robots, leaders, offsets, parameters, gains), the reference,
the excitation ``p(t)`` with the weight ρ of eqs (11)-(12), the controller, and the solver and
output settings. Every value is checked when the object is built, whether it comes from a TOML
file (:mod:`leaderfollower.scenario.toml`) or from Python; a bad value raises
:class:`~leaderfollower.errors.ScenarioError` naming the field and what was expected.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from leaderfollower.core.graph import REFERENCE, FormationTree, GraphError, build_tree
from leaderfollower.core.layout import CONTROLLER_CODES, REFERENCE_SIZE, RHO_MODE_CODES, STRIDE
from leaderfollower.core.physical import PHYSICAL_FIELDS, PhysicalParameters, model_parameters, velocity_map
from leaderfollower.errors import ScenarioError
from leaderfollower.signals.expressions import ExpressionError, Program, compile_expression
from leaderfollower.signals.reference import evaluate_signals, signal_bank

CONTROLLERS = ("kinematic", "dynamic", "adaptive")
COORDINATES = ("body", "wheels")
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


NAME_MAX = 64
_NAME = re.compile(rf"[A-Za-z0-9_.-]{{1,{NAME_MAX}}}")
MAX_RUNS = 10**9
"""The most runs a Monte-Carlo study may ask for."""


def _name(field_name: str, value: object) -> str:
    """A scenario or robot name: 1 to 64 ASCII letters, digits, ``_``, ``-``, ``.`` (it names
    files, folders and table columns, and is printed on terminals)."""
    if not isinstance(value, str):
        raise ScenarioError(field_name, f"expected a name as a string, got {type(value).__name__}")
    if not _NAME.fullmatch(value) or value in (".", ".."):
        shown = value if len(value) <= 40 else value[:40] + "..."
        raise ScenarioError(
            field_name,
            f"expected at most {NAME_MAX} letters, digits, '_', '-' or '.', got {shown!r} ({len(value)} characters)",
        )
    return value


def robot_path(index: int, name: object = None) -> str:
    """How errors name a robot: ``robots[3] (R4)``, or ``robots[3]`` when it has no valid name."""
    return f"robots[{index}] ({name})" if isinstance(name, str) and _NAME.fullmatch(name) else f"robots[{index}]"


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
class Physical:
    """A differential-drive platform (Fukao et al. 2000) in SI units; ``(m1, m2, c)`` derive from it
    (:func:`leaderfollower.core.physical.model_parameters`) and so do the wheel speeds' map ``T``."""

    platform_mass: float
    wheel_mass: float
    wheel_radius: float
    half_axle: float
    com_offset: float
    platform_inertia: float
    wheel_inertia: float
    motor_inertia: float

    def __post_init__(self) -> None:
        for name in ("platform_mass", "wheel_radius", "half_axle"):
            _set(self, name, _positive(name, getattr(self, name)))
        for name in ("wheel_mass", "platform_inertia", "wheel_inertia", "motor_inertia"):
            _set(self, name, _non_negative(name, getattr(self, name)))
        _set(self, "com_offset", _finite("com_offset", self.com_offset))

    def as_parameters(self) -> PhysicalParameters:
        return PhysicalParameters(*(getattr(self, name) for name in PHYSICAL_FIELDS))

    def model_params(self) -> Params:
        """``(m1, m2, c)`` of eq (3) in wheel coordinates."""
        try:
            return Params(*model_parameters(self.as_parameters()))
        except ScenarioError as error:
            raise ScenarioError("", f"these physical parameters give {error.message}") from None

    def velocity_map(self) -> np.ndarray:
        """``T``: ``(v, ω) = T (ω_R, ω_L)``."""
        return velocity_map(self.wheel_radius, self.half_axle)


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
    params: Params | None = None  # None: derived from physical, or the paper's values
    gains: Gains = field(default_factory=Gains)
    estimate0: Vector3 = (0.0, 0.0, 0.0)
    B: Matrix2 = ((1.0, 0.0), (0.0, 1.0))
    rho0: float = 1.0
    nominal_params: Params | None = None  # what the known-parameter law believes (None: params)
    rate_hz: float | None = None  # this robot's controller rate in a [robot_loop] (None: the loop's)
    physical: Physical | None = None  # the platform, from which params derive (given instead of params)

    def __post_init__(self) -> None:
        _name("name", self.name)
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
        if self.rate_hz is not None:
            _set(self, "rate_hz", _positive("rate_hz", self.rate_hz))
        if self.physical is not None:
            if not isinstance(self.physical, Physical):
                raise ScenarioError("physical", f"expected Physical, got {self.physical!r}")
            derived = self.physical.model_params()
            if self.params is not None and self.params != derived:
                raise ScenarioError("params", "expected params or physical, not both (params derive from physical)")
            _set(self, "params", derived)
        elif self.params is None:
            _set(self, "params", Params())
        elif not isinstance(self.params, Params):
            raise ScenarioError("params", f"expected Params, got {self.params!r}")
        if self.nominal_params is None:
            _set(self, "nominal_params", self.params)
        elif not isinstance(self.nominal_params, Params):
            raise ScenarioError("nominal_params", f"expected Params, got {self.nominal_params!r}")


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
class ModelSettings:
    """``[model]``: what the velocity of the dynamics (2)-(3) and the laws (22), (24) is. ``body``
    (default, the paper): ``η = (v, ω)`` with ``u = B τ``. ``wheels`` (Fukao et al., physically
    consistent for the derived ``m1, m2, c``): the wheel speeds ``η_w = T⁻¹ η``, ``u = τ``; every
    robot then gives ``physical`` (docs/model.md, "Wheel coordinates")."""

    coordinates: str = "body"

    def __post_init__(self) -> None:
        if self.coordinates not in COORDINATES:
            raise ScenarioError("coordinates", f"expected one of {', '.join(COORDINATES)}, got {self.coordinates!r}")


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
        if self.runs > MAX_RUNS:
            raise ScenarioError("runs", f"expected a whole number <= {MAX_RUNS:.0e}, got {self.runs}")
        _set(self, "position_spread", _non_negative("position_spread", self.position_spread))
        _set(self, "heading_spread", _non_negative("heading_spread", self.heading_spread))


LEADER_ACCELERATIONS = ("message", "estimate")
ADAPTATIONS = ("euler", "normalized")
PLANT_INTEGRATORS = ("dop853", "rk4")
"""How the sampled loop integrates the plant between samples: the project's DOP853 at the
scenario's ``[solver]`` tolerances (the default), or classical Runge-Kutta on fixed substeps."""


@dataclass(frozen=True)
class Noise:
    """Odometry noise on what each robot measures of itself (and so sends): Gaussian, per robot
    streams spawned from ``seed``."""

    seed: int = 0
    position_std: float = 0.0
    heading_std: float = 0.0
    velocity_std: float = 0.0

    def __post_init__(self) -> None:
        _set(self, "seed", _whole("seed", self.seed, 0))
        for name in ("position_std", "heading_std", "velocity_std"):
            _set(self, name, _non_negative(name, getattr(self, name)))


@dataclass(frozen=True)
class RobotLoop:
    """The sampled-data loop of a real robot (docs/robot-loop.md): every controller runs at
    ``rate_hz`` with zero-order-hold torques, optional torque limit, leader messages that may be
    late (``delay_samples``) or lost (``loss``), odometry noise, and for the adaptive law an
    optional projection box ``estimate_bounds`` ((low, high) for m1, m2, c) and adaptation step;
    ``plant_integrator`` says how the plant is integrated between samples (PLANT_INTEGRATORS)."""

    rate_hz: float = 100.0
    torque_limit: float | None = None
    leader_acceleration: str = "message"
    delay_samples: int = 0
    loss: float = 0.0
    noise: Noise = field(default_factory=Noise)
    estimate_bounds: tuple[Vector2, Vector2, Vector2] | None = None
    adaptation: str = "euler"
    plant_integrator: str = "dop853"

    def __post_init__(self) -> None:
        _set(self, "rate_hz", _positive("rate_hz", self.rate_hz))
        if self.plant_integrator not in PLANT_INTEGRATORS:
            raise ScenarioError(
                "plant_integrator", f"expected one of {', '.join(PLANT_INTEGRATORS)}, got {self.plant_integrator!r}"
            )
        if self.torque_limit is not None:
            _set(self, "torque_limit", _positive("torque_limit", self.torque_limit))
        if self.leader_acceleration not in LEADER_ACCELERATIONS:
            raise ScenarioError(
                "leader_acceleration",
                f"expected one of {', '.join(LEADER_ACCELERATIONS)}, got {self.leader_acceleration!r}",
            )
        _set(self, "delay_samples", _whole("delay_samples", self.delay_samples, 0))
        loss = _finite("loss", self.loss)
        if not 0.0 <= loss < 1.0:
            raise ScenarioError("loss", f"expected a probability in [0, 1), got {loss}")
        _set(self, "loss", loss)
        if not isinstance(self.noise, Noise):
            raise ScenarioError("noise", f"expected Noise, got {self.noise!r}")
        if self.adaptation not in ADAPTATIONS:
            raise ScenarioError("adaptation", f"expected one of {', '.join(ADAPTATIONS)}, got {self.adaptation!r}")
        if self.estimate_bounds is not None:
            if len(self.estimate_bounds) != 3:
                raise ScenarioError("estimate_bounds", "expected bounds for m1, m2, c")
            bounds = []
            for name, pair in zip(("m1", "m2", "c"), self.estimate_bounds, strict=True):
                low, high = _vector(f"estimate_bounds.{name}", pair, 2)
                if not low <= high:
                    raise ScenarioError(f"estimate_bounds.{name}", f"expected [low, high] with low <= high, got {pair}")
                bounds.append((low, high))
            _set(self, "estimate_bounds", tuple(bounds))

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz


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
    robot_loop: RobotLoop | None = None  # absent: the continuous-time loop
    model: ModelSettings = field(default_factory=ModelSettings)

    def __post_init__(self) -> None:
        _name("name", self.name)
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
        if self.model.coordinates == "wheels":
            for i, robot in enumerate(robots):
                if robot.physical is None:
                    raise ScenarioError(
                        f"{robot_path(i, robot.name)}.physical",
                        "missing: [model] coordinates = 'wheels' needs each robot's physical parameters "
                        "(the wheel radius and half axle map the wheel speeds to v, omega)",
                    )
                if robot.B != ((1.0, 0.0), (0.0, 1.0)):
                    raise ScenarioError(
                        f"{robot_path(i, robot.name)}.B",
                        "expected the identity with [model] coordinates = 'wheels' (the force is the wheel torque)",
                    )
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

    def velocity_maps(self) -> np.ndarray:
        """``T`` of every robot, (N, 2, 2): wheel speeds to ``(v, ω)`` in wheel coordinates, the
        identity in the paper's body coordinates."""
        if self.model.coordinates == "wheels":
            return np.array([robot.physical.velocity_map() for robot in self.robots])
        return np.tile(np.eye(2), (len(self.robots), 1, 1))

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
