"""Persistency-of-excitation diagnostics of a scenario: conditions (9a), (13), (14) and Proposition 5.

A user who writes a reference wants to know, before reading figures, which of the paper's cases it
falls in: persistently exciting (9a), vanishing (9b) with ``∫F(η_r)`` finite (14), or neither, and
whether the regressor ``Φ`` of (25) is excited enough for ``Θ̂`` to converge (Proposition 5).
This module computes, over windows of ``T`` seconds sliding over the horizon:

- ``∫_t^{t+T} |η_r|²`` (9a) and ``∫_t^{t+T} F(η_r)²`` (13), minimised over ``t`` (``mu``, ``f_level``);
- ``∫_0^{t_f} F(η_r)`` (14) and how much of it the last half of the horizon added;
- the smallest eigenvalue of the Gramian ``∫_t^{t+T} Φᵀ Φ`` of ``Φ(η̇_r, η_r)``, the regressor at
  zero errors (``e = 0, η = η* = η_r``), and of ``Φ(η̇_i*, η_i*)`` along the simulated run of each
  robot, minimised over ``t``;
- for an adaptive run, the decay rate of each robot's ``|Θ̃_i|`` and its rank correlation over
  the robots with the robots' ``λ_min``.

Windows are integrated exactly enough: the horizon is cut into intervals of at most
``MAX_STEP`` seconds whose ends fall on the window starts; each interval is integrated by
Gauss-Legendre quadrature (``GAUSS_NODES`` nodes, exact for polynomials of degree
``2 GAUSS_NODES - 1``). The reference's signals are closed forms, so their intervals are bisected
until the quadrature agrees with that of the two halves (this isolates the jumps of ``F`` at its
dead zone); a robot's signals come from one simulation sampled at the Gauss nodes by the
integrator's dense output (7th order), which the tests compare with a fine-grid quadrature.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.stats import permutation_test, spearmanr

from leaderfollower._jit import jit
from leaderfollower.core import control
from leaderfollower.core.closedloop import ETA, ETA_STAR, ETA_STAR_DOT, signals_along
from leaderfollower.engine.fleet import fleet_arrays, initial_state, state_layout
from leaderfollower.engine.simulation import STATUS_NAMES, failure_message, integrate_compiled
from leaderfollower.errors import InputError
from leaderfollower.scenario.types import Scenario
from leaderfollower.signals.reference import SIGNAL_OMEGA, SIGNAL_V, evaluate_signals, signal_bank

MAX_STEP = 0.05
"""Longest quadrature interval [s]; the window is cut into a whole number of them."""

GAUSS_NODES = 4
"""Gauss-Legendre nodes per interval (exact for polynomials of degree 7 on each interval)."""

REFERENCE_RTOL = 1e-10
"""Relative accuracy to which the reference's intervals are refined (of the total integral)."""

MAX_BISECTIONS = 60
"""Bisections of one reference interval at most (a jump of F is then isolated to 2⁻⁶⁰ of it)."""

DECAY_RATIO = 0.8
"""A windowed quantity "decays" when its minimum over the later half of the window starts is
below this fraction of its minimum over the earlier half."""

GROWTH_CONVERGED = 0.01
"""``∫F`` counts as converged (14) when the last half of the horizon added less than this fraction."""

ZERO = 1e-12
"""A windowed minimum at or below ``ZERO`` times its largest value (or 0) counts as zero."""

# Columns of the integrands: |η|², F², F, then the 9 entries of ΦᵀΦ (row-major).
_ETA2, _F2, _F, _GRAM = 0, 1, 2, 3
_COLUMNS = 12


# --------------------------------------------------------------------------------------------
# The window grid and the quadrature


@dataclass(frozen=True)
class WindowGrid:
    """Interval edges of the quadrature and the window starts, for windows of ``window`` seconds.

    ``edges`` holds every multiple of ``step`` up to the horizon, plus the horizon and its half;
    ``start_index[k]`` and ``end_index[k]`` are the edges where window ``k`` starts and ends.
    """

    window: float
    horizon: float
    step: float
    edges: np.ndarray
    start_index: np.ndarray
    end_index: np.ndarray
    half_index: int

    @property
    def starts(self) -> np.ndarray:
        """The window starts ``t`` [s]."""
        return self.edges[self.start_index]


def window_grid(horizon: float, window: float, max_step: float = MAX_STEP) -> WindowGrid:
    """Edges and window starts for windows of ``window`` seconds over ``[0, horizon]``.

    Raises :class:`InputError` (``--window``) unless ``0 < window <= horizon``.
    """
    if not (isinstance(window, int | float) and math.isfinite(window) and window > 0.0):
        raise InputError(f"--window: expected a positive number of seconds, got {window}")
    if window > horizon * (1.0 + 1e-12):
        raise InputError(f"--window: expected at most the scenario's duration {horizon:g} s, got {window:g}")
    per_window = math.ceil(window / max_step - 1e-9)
    step = window / per_window
    count = int(math.floor(horizon / step + 1e-9))
    grid = step * np.arange(count + 1)
    extras = [t for t in (horizon / 2.0, horizon) if np.min(np.abs(grid - t)) > 1e-9 * step]
    edges = np.sort(np.concatenate([grid, extras]))
    index_of = {k: int(np.argmin(np.abs(edges - step * k))) for k in range(count + 1)}
    starts = [k for k in range(count + 1) if k + per_window <= count]
    return WindowGrid(
        window=float(window),
        horizon=float(horizon),
        step=float(step),
        edges=edges,
        start_index=np.array([index_of[k] for k in starts], dtype=int),
        end_index=np.array([index_of[k + per_window] for k in starts], dtype=int),
        half_index=int(np.argmin(np.abs(edges - horizon / 2.0))),
    )


def gauss_nodes(a: np.ndarray, b: np.ndarray, nodes: int = GAUSS_NODES) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on each interval ``[a_j, b_j]``: two arrays (J, nodes)."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    half = (np.asarray(b) - np.asarray(a))[:, None] / 2.0
    middle = (np.asarray(b) + np.asarray(a))[:, None] / 2.0
    return middle + half * x[None, :], half * w[None, :]


def _gauss(integrand, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    t, w = gauss_nodes(a, b)
    values = integrand(t.ravel()).reshape(*t.shape, -1)
    return np.einsum("jn,jnc->jc", w, values)


def interval_integrals(integrand, edges: np.ndarray, rtol: float = REFERENCE_RTOL) -> np.ndarray:
    """``∫`` over each interval of ``edges`` of a vector integrand ``f(t) -> (len(t), C)``.

    Each interval is bisected until its Gauss-Legendre value agrees with the sum over its two
    halves to ``rtol`` of the whole horizon's integral (per component, shared out over intervals).
    """
    a, b = edges[:-1], edges[1:]
    whole = _gauss(integrand, a, b)
    scale = np.abs(whole).sum(axis=0).max() if whole.size else 0.0
    tolerance = rtol * scale / max(len(a), 1)
    result = np.zeros_like(whole)
    owner = np.arange(len(a))
    for _ in range(MAX_BISECTIONS):
        middle = (a + b) / 2.0
        left, right = _gauss(integrand, a, middle), _gauss(integrand, middle, b)
        halves = left + right
        done = np.abs(halves - whole).max(axis=1) <= tolerance
        np.add.at(result, owner[done], halves[done])
        if done.all():
            return result
        keep = ~done
        owner = np.concatenate([owner[keep], owner[keep]])
        a, b = np.concatenate([a[keep], middle[keep]]), np.concatenate([middle[keep], b[keep]])
        whole = np.concatenate([left[keep], right[keep]])
    np.add.at(result, owner, whole)  # what is left is a jump isolated to 2⁻⁶⁰ of an interval
    return result


def windowed(per_interval: np.ndarray, grid: WindowGrid) -> np.ndarray:
    """``∫_t^{t+T}`` at every window start, from the integrals over the intervals: (K, C)."""
    cumulative = np.concatenate([np.zeros((1, per_interval.shape[1])), np.cumsum(per_interval, axis=0)])
    return cumulative[grid.end_index] - cumulative[grid.start_index]


def smallest_eigenvalue(gramians: np.ndarray) -> np.ndarray:
    """``λ_min`` of symmetric 3x3 Gramians given as rows of 9 entries (…, 9), clipped at 0."""
    matrices = gramians.reshape(*gramians.shape[:-1], 3, 3)
    matrices = (matrices + np.swapaxes(matrices, -1, -2)) / 2.0
    return np.maximum(np.linalg.eigvalsh(matrices)[..., 0], 0.0)


# --------------------------------------------------------------------------------------------
# Integrands


@jit
def regressor_gramian_rates(
    omega: np.ndarray, v_star: np.ndarray, omega_star: np.ndarray, v_star_dot: np.ndarray, omega_star_dot: np.ndarray
) -> np.ndarray:
    """``Φᵀ Φ`` of (25) at each sample, as rows of 9 entries: ``Φ`` from ``control.regressor``."""
    out = np.empty((omega.size, 9))
    for k in range(omega.size):
        f11, f12, f13, f21, f22, f23 = control.regressor(
            omega[k], v_star[k], omega_star[k], v_star_dot[k], omega_star_dot[k]
        )
        first = (f11, f12, f13)
        second = (f21, f22, f23)
        for i in range(3):
            for j in range(3):
                out[k, 3 * i + j] = first[i] * first[j] + second[i] * second[j]
    return out


def reference_integrand(scenario: Scenario):
    """``f(t) -> (len(t), 12)``: ``|η_r|², F(η_r)², F(η_r)`` and ``Φ(η̇_r, η_r)ᵀΦ`` at zero errors.

    With ``e = 0`` and ``η = η*``, (10) gives ``v* = v_r``, ``ω* = ω_r`` and (6) ``ė = 0``, so
    ``η̇* = η̇_r`` and ``Φ = [[v̇_r, ω̇_r, ω_r²], [ω̇_r, v̇_r, -ω_r v_r]]``.
    """
    bank = signal_bank(scenario.reference, scenario.excitation.p)
    threshold = float(scenario.excitation.F_threshold)

    def integrand(t: np.ndarray) -> np.ndarray:
        values = evaluate_signals(bank, t)
        v, v_dot = values[:, SIGNAL_V, 0], values[:, SIGNAL_V, 1]
        w, w_dot = values[:, SIGNAL_OMEGA, 0], values[:, SIGNAL_OMEGA, 1]
        f = np.array([control.weight_gain(a, b, threshold) for a, b in zip(v, w, strict=True)])
        out = np.empty((t.size, _COLUMNS))
        out[:, _ETA2], out[:, _F2], out[:, _F] = v * v + w * w, f * f, f
        out[:, _GRAM:] = regressor_gramian_rates(w, v, w, v_dot, w_dot)
        return out

    return integrand


# --------------------------------------------------------------------------------------------
# Verdicts


@dataclass(frozen=True)
class Excitation:
    """One windowed quantity: its value at every window start, its minimum and the trend."""

    starts: np.ndarray  # (K,) window starts [s]
    values: np.ndarray  # (K,)
    minimum: float
    at: float  # window start of the minimum [s]
    earlier_min: float  # minimum over the earlier half of the starts
    later_min: float  # minimum over the later half

    @property
    def zero(self) -> bool:
        return self.minimum <= ZERO * max(float(np.max(self.values)), 0.0)

    @property
    def decays(self) -> bool:
        return self.later_min < DECAY_RATIO * self.earlier_min

    @property
    def holds(self) -> bool:
        """Excited over this horizon: a positive minimum that does not decay."""
        return not self.zero and not self.decays

    def verdict(self) -> str:
        if self.zero:
            return "zero: not excited"
        if self.decays:
            ratio = self.later_min / self.earlier_min
            return (
                f"positive but decaying (the later windows reach {ratio:.2g} of the earlier minimum): "
                "excitation not shown over this horizon"
            )
        return "excited over this horizon"


def excitation(values: np.ndarray, starts: np.ndarray) -> Excitation:
    """Minimum, its window and the earlier/later minima of a windowed quantity."""
    values = np.asarray(values, dtype=float)
    k = int(np.argmin(values))
    later = starts >= (starts[0] + starts[-1]) / 2.0
    earlier = ~later if (~later).any() else later
    return Excitation(
        starts=np.asarray(starts, dtype=float),
        values=values,
        minimum=float(values[k]),
        at=float(starts[k]),
        earlier_min=float(values[earlier].min()),
        later_min=float(values[later].min()),
    )


# --------------------------------------------------------------------------------------------
# The diagnostics


@dataclass(frozen=True)
class RobotExcitation:
    """``λ_min`` of the windowed Gramian of ``Φ(η̇_i*, η_i*)`` along one robot's run."""

    name: str
    lambda_min: Excitation
    lambda_min_last_half: float | None  # over the windows inside [t_f/2, t_f]
    decay_rate: float | None  # -slope of log|Θ̃_i| against t over [t_f/2, t_f] [1/s] (adaptive only)
    early_decay_rate: float | None  # ln(|Θ̃_i(0)| / |Θ̃_i(T)|) / T over the first window [1/s]
    theta_tilde_start: float | None  # |Θ̃_i| at t_f/2
    theta_tilde_final: float | None  # |Θ̃_i| at t_f


@dataclass(frozen=True)
class PEReport:
    """Everything ``check-pe`` writes: the reference's conditions, the robots', the correlation."""

    scenario: str
    controller: str
    grid: WindowGrid
    mu: Excitation
    f_level: Excitation
    f_integral: float
    f_integral_last_half: float
    f_cumulative: np.ndarray  # ∫_0^t F(η_r) at every edge
    regressor: Excitation
    robots: tuple[RobotExcitation, ...]
    run_status: str
    run_message: str
    edge_times: np.ndarray = field(repr=False)  # edges the robots' curves reach
    theta_tilde: np.ndarray | None = field(default=None, repr=False)  # (E, N) |Θ̃_i| at the edges

    @property
    def f_growth(self) -> float:
        """Fraction of ``∫_0^{t_f} F`` added by the last half of the horizon (0 when it is 0)."""
        return self.f_integral_last_half / self.f_integral if self.f_integral > 0.0 else 0.0

    @property
    def f_integral_converges(self) -> bool:
        return self.f_growth < GROWTH_CONVERGED

    @property
    def reference_class(self) -> str:
        """``PE`` (9a), ``vanishing`` (9b, with (14)) or ``neither``, as seen over this horizon."""
        if self.mu.holds:
            return "PE"
        if self.f_integral_converges:
            return "vanishing"
        return "neither"

    @property
    def regressor_source(self) -> str:
        if self.controller == "adaptive":
            return "the adaptive run: Φ of (25) as the estimator (24b) uses it"
        return (
            f"the {self.controller} run's η*, η̇* and ω: the Φ an adaptive law would use along this run "
            f"(the {self.controller} controller estimates no Θ)"
        )

    def correlation(self, measure: str = "all_windows") -> dict[str, Any] | None:
        """Spearman rank correlation over the robots of a ``λ_min`` with a decay rate of ``|Θ̃_i|``.

        ``measure``: ``all_windows`` (``regressor_lambda_min`` against the decay over the last
        half), ``last_half`` (``λ_min`` over the windows inside the last half, against the same
        decay) or ``first_window`` (``λ_min`` of the first window against the decay over it).
        """
        pick = {
            "all_windows": lambda r: (r.lambda_min.minimum, r.decay_rate),
            "last_half": lambda r: (r.lambda_min_last_half, r.decay_rate),
            "first_window": lambda r: (float(r.lambda_min.values[0]), r.early_decay_rate),
        }[measure]
        rows = [pick(robot) for robot in self.robots]
        rows = [row for row in rows if row[0] is not None and row[1] is not None]
        return rank_correlation(*np.array(rows, dtype=float).T) if len(rows) >= 3 else None

    def verdicts(self) -> list[str]:
        """One line per condition, for the terminal."""
        T = f"{self.grid.window:g} s windows"
        growth = f"{100 * self.f_growth:.3g}%"
        lines = [
            f"(9a) PE of η_r: min ∫|η_r|² over {T} = {self.mu.minimum:.4g}: {self.mu.verdict()}",
            f"(13) PE of F(η_r): min ∫F² over {T} = {self.f_level.minimum:.4g}: {self.f_level.verdict()}",
            f"(14) ∫_0^{self.grid.horizon:g} F(η_r) = {self.f_integral:.4g}, the last half added {growth}: "
            + ("converges (integrable)" if self.f_integral_converges else "still growing: not integrable"),
            f"Prop. 5, Φ(η̇_r, η_r) at zero errors: min λ_min of ∫ΦᵀΦ over {T} = {self.regressor.minimum:.4g}: "
            + (
                "excited: Θ̂ is predicted to converge"
                if self.regressor.holds
                else f"{self.regressor.verdict()}: Θ̂ need not converge"
            ),
        ]
        for robot in self.robots:
            line = f"robot {robot.name}: min λ_min along the run = {robot.lambda_min.minimum:.4g}"
            if robot.decay_rate is not None:
                line += f", |Θ̃| decays at {robot.decay_rate:.3g}/s over the last half"
            lines.append(line)
        if self.robots and self.controller != "adaptive":
            lines.append(f"(robots' Φ from {self.regressor_source})")
        correlation = self.correlation()
        if correlation is not None and correlation["spearman"] is not None:
            lines.append(
                f"Spearman rank correlation over {correlation['robots']} robots of λ_min with the decay rate "
                f"of |Θ̃| over the last half: {correlation['spearman']:+.2f} "
                f"(permutation p = {correlation['p_value']:.2g})"
            )
        lines.append(f"verdict: the reference is {_CLASS_TEXT[self.reference_class]}")
        return lines

    def to_json(self) -> dict[str, Any]:
        """The content of ``pe.json``."""

        def windowed_entry(item: Excitation) -> dict[str, Any]:
            return {
                "min": item.minimum,
                "at": item.at,
                "earlier_half_min": item.earlier_min,
                "later_half_min": item.later_min,
                "verdict": item.verdict(),
            }

        robots = {}
        for robot in self.robots:
            robots[robot.name] = {
                "regressor_lambda_min": robot.lambda_min.minimum,
                "regressor_lambda_min_at": robot.lambda_min.at,
                "regressor_lambda_min_last_half": robot.lambda_min_last_half,
                "regressor_lambda_min_first_window": float(robot.lambda_min.values[0]),
                "theta_tilde_decay_rate": robot.decay_rate,
                "theta_tilde_early_decay_rate": robot.early_decay_rate,
                "theta_tilde_at_half": robot.theta_tilde_start,
                "theta_tilde_final": robot.theta_tilde_final,
            }
        return {
            "scenario": self.scenario,
            "controller": self.controller,
            "window": self.grid.window,
            "horizon": self.grid.horizon,
            "window_starts": {
                "first": float(self.grid.starts[0]),
                "last": float(self.grid.starts[-1]),
                "count": int(self.grid.starts.size),
                "step": self.grid.step,
            },  # fmt: skip
            "reference": {
                "mu": self.mu.minimum,
                "f_level": self.f_level.minimum,
                "f_integral": self.f_integral,
                "f_integral_last_half": self.f_integral_last_half,
                "f_integral_growth_fraction": self.f_growth,
                "regressor_lambda_min": self.regressor.minimum,
                "class": self.reference_class,
                "windows": {
                    "mu": windowed_entry(self.mu),
                    "f_level": windowed_entry(self.f_level),
                    "regressor_lambda_min": windowed_entry(self.regressor),
                },  # fmt: skip
            },
            "robots": robots,
            "robots_regressor_from": self.regressor_source,
            "run": {"status": self.run_status, "message": self.run_message},
            "theta_tilde_correlation": {
                "decay_rate": "-slope of the least-squares line of log|Θ̃_i| against t over [t_f/2, t_f], 1/s",
                "early_decay_rate": "ln(|Θ̃_i(0)| / |Θ̃_i(T)|) / T over the first window, 1/s",
                "all_windows": self.correlation("all_windows"),
                "last_half_windows": self.correlation("last_half"),
                "first_window": self.correlation("first_window"),
            },
            "quadrature": (
                f"Gauss-Legendre, {GAUSS_NODES} nodes on intervals of {self.grid.step:g} s (the reference's "
                f"bisected to {REFERENCE_RTOL:g} relative); robots sampled at the nodes by DOP853's dense output"
            ),
            "verdicts": self.verdicts(),
        }


_CLASS_TEXT = {
    "PE": "persistently exciting (9a)",
    "vanishing": "vanishing (9b): ∫F(η_r) converges (14)",
    "neither": "neither persistently exciting (9a) nor vanishing (14) over this horizon",
}


def rank_correlation(x: np.ndarray, y: np.ndarray) -> dict[str, Any]:
    """Spearman's rank correlation of ``x`` and ``y`` with a two-sided permutation p-value (exact
    over all pairings up to 7 points, else 9999 seeded resamples); None values when one is constant."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if np.ptp(x) == 0.0 or np.ptp(y) == 0.0:
        return {"spearman": None, "p_value": None, "robots": int(x.size)}
    test = permutation_test(
        (x,),
        lambda sample: spearmanr(sample, y).statistic,
        permutation_type="pairings",
        vectorized=False,
        rng=np.random.default_rng(0),
    )
    return {"spearman": float(test.statistic), "p_value": float(test.pvalue), "robots": int(x.size)}


def decay_rate(t: np.ndarray, values: np.ndarray) -> float | None:
    """``-`` the least-squares slope of ``log values`` against ``t`` [1/s]; None if any value is 0."""
    values = np.asarray(values, dtype=float)
    if values.size < 2 or not np.all(np.isfinite(values)) or np.any(values <= 0.0):
        return None
    return float(-np.polyfit(np.asarray(t, dtype=float), np.log(values), 1)[0])


def robot_run(scenario: Scenario, grid: WindowGrid):
    """Simulate the scenario sampled at the grid's edges and Gauss nodes.

    Returns ``(per_interval, reached, theta_tilde, status, message)``: the integrals of ``Φᵀ Φ`` over
    the intervals reached (J, N, 9), the number of intervals reached, ``|Θ̃_i|`` at the edges
    reached (None unless adaptive), and how the run ended.
    """
    edges = grid.edges
    nodes, weights = gauss_nodes(edges[:-1], edges[1:])
    times = np.sort(np.concatenate([edges, nodes.ravel()]))
    fleet = fleet_arrays(scenario)
    trajectory = integrate_compiled(fleet, initial_state(scenario), times, scenario.solver)
    count = trajectory.times.size
    reached = 0 if count == 0 else int(np.searchsorted(edges, trajectory.times[-1], side="right")) - 1
    reached = max(reached, 0)
    signals = signals_along(trajectory.times, trajectory.states, fleet)
    n_robots = len(scenario.robots)
    per_interval = np.zeros((reached, n_robots, 9))
    positions = np.searchsorted(times, nodes[:reached].ravel())
    for i in range(n_robots):
        rows = signals[positions, i]
        rates = regressor_gramian_rates(
            np.ascontiguousarray(rows[:, ETA + 1]),
            np.ascontiguousarray(rows[:, ETA_STAR]),
            np.ascontiguousarray(rows[:, ETA_STAR + 1]),
            np.ascontiguousarray(rows[:, ETA_STAR_DOT]),
            np.ascontiguousarray(rows[:, ETA_STAR_DOT + 1]),
        ).reshape(reached, GAUSS_NODES, 9)
        per_interval[:, i] = np.einsum("jn,jnc->jc", weights[:reached], rates)
    layout = state_layout(scenario)
    theta_tilde = None
    if layout.has("m1_hat"):
        at_edges = trajectory.states[np.searchsorted(times, edges[: reached + 1])]
        theta_tilde = np.linalg.norm(layout.get_estimates(at_edges) - fleet.params[None], axis=-1)
    status = STATUS_NAMES[trajectory.status]
    return per_interval, reached, theta_tilde, status, failure_message(scenario, layout, trajectory)


def check_pe(scenario: Scenario, window: float = 20.0) -> PEReport:
    """The PE diagnostics of ``scenario`` over windows of ``window`` seconds (see the module)."""
    grid = window_grid(scenario.duration, window)
    reference = interval_integrals(reference_integrand(scenario), grid.edges)
    windows = windowed(reference, grid)
    starts = grid.starts
    cumulative_f = np.concatenate([[0.0], np.cumsum(reference[:, _F])])
    f_integral = float(cumulative_f[-1])

    per_interval, reached, theta_tilde, status, message = robot_run(scenario, grid)
    robots = []
    complete = grid.end_index <= reached
    half_windows = complete & (grid.start_index >= grid.half_index)
    for i, robot in enumerate(scenario.robots):
        if not complete.any():
            break
        cumulative = np.concatenate([np.zeros((1, 9)), np.cumsum(per_interval[:, i], axis=0)])
        lam = smallest_eigenvalue(cumulative[grid.end_index[complete]] - cumulative[grid.start_index[complete]])
        rate = early = start_value = final_value = None
        if theta_tilde is not None and reached == len(grid.edges) - 1:
            tail = slice(grid.half_index, None)
            rate = decay_rate(grid.edges[tail], theta_tilde[tail, i])
            start_value, final_value = float(theta_tilde[grid.half_index, i]), float(theta_tilde[-1, i])
            first, after = theta_tilde[grid.start_index[0], i], theta_tilde[grid.end_index[0], i]
            if first > 0.0 and after > 0.0:
                early = float(np.log(first / after) / grid.window)
        robots.append(
            RobotExcitation(
                name=robot.name,
                lambda_min=excitation(lam, starts[complete]),
                lambda_min_last_half=float(lam[half_windows[complete]].min()) if half_windows.any() else None,
                decay_rate=rate,
                early_decay_rate=early,
                theta_tilde_start=start_value,
                theta_tilde_final=final_value,
            )
        )
    return PEReport(
        scenario=scenario.name,
        controller=scenario.controller,
        grid=grid,
        mu=excitation(windows[:, _ETA2], starts),
        f_level=excitation(windows[:, _F2], starts),
        f_integral=f_integral,
        f_integral_last_half=float(cumulative_f[-1] - cumulative_f[grid.half_index]),
        f_cumulative=cumulative_f,
        regressor=excitation(smallest_eigenvalue(windows[:, _GRAM:]), starts),
        robots=tuple(robots),
        run_status=status,
        run_message=message,
        edge_times=grid.edges[: reached + 1],
        theta_tilde=theta_tilde,
    )
