"""The follower stall behind a vanishing reference, and the laws of ρ that compare with it.

Under the paper's law (11) a follower's weight ``ρ`` is driven by ``F`` of its *leader's actual*
velocity; a leader's catch-up manoeuvre makes ``∫F`` large, ``ρ`` collapses, and the follower loses
the term of (10b) meant for vanishing references. This study runs the same Monte-Carlo initial
conditions under each ``[excitation] rho_mode`` and reports, per law and per follower, the
distribution of ``|e_i|`` at the horizon, the fraction of runs whose every ``|e_i|`` is below a
threshold, whether the errors still decrease at the end (the slope of ``log |e_i|`` against
``log t`` over the last third: about 0 for a stall, about -1/2 or steeper for the paper's
vanishing case) and ``ρ_i`` over time.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from leaderfollower.engine.simulation import simulate
from leaderfollower.scenario.types import MonteCarlo, Scenario
from leaderfollower.studies.draws import run_scenario

MODES = ("leader", "forwarded", "minimum")
THRESHOLD = 1e-2
LAST = 1.0 / 3.0  # the slope is fitted over the last third of the horizon


def end_slope(t: np.ndarray, error: np.ndarray, last: float = LAST) -> np.ndarray:
    """Least-squares slope of ``log |e_i|`` against ``log t`` over the last ``last`` of the
    horizon, per robot: about 0 when an error stalls, negative while it still decreases."""
    window = t >= t[-1] * (1.0 - last)
    log_t = np.log(t[window])
    log_e = np.log(np.maximum(error[window], 1e-300))
    centred = log_t - log_t.mean()
    return centred @ (log_e - log_e.mean(axis=0)) / (centred @ centred)


@dataclass(frozen=True)
class LawOutcome:
    """One law of ρ over the study's runs: per run and robot the final ``|e|`` and end slope, and
    the quantiles of ``ρ_i(t)`` over the runs."""

    mode: str
    final_e: np.ndarray  # (runs, N)
    slope: np.ndarray  # (runs, N)
    t: np.ndarray  # (T,)
    rho_quantiles: np.ndarray  # (3, T, N): 10 %, 50 %, 90 % over the runs
    statuses: tuple[str, ...]

    def fraction_below(self, threshold: float, robots: Sequence[int]) -> float:
        """Fraction of the runs that finished with every ``|e_i|`` of ``robots`` below ``threshold``."""
        ok = np.array([status == "finished" for status in self.statuses])
        return float(np.mean(ok & np.all(self.final_e[:, robots] < threshold, axis=1)))


def _measure(scenario: Scenario, spec: MonteCarlo, run: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """Final ``|e_i|``, end slopes and ``ρ_i(t)`` of one run (NaN for a run that stopped early)."""
    result = simulate(run_scenario(scenario, spec, run))
    if not result.ok:
        nan = np.full(len(result.names), np.nan)
        return nan, nan, np.full((scenario.sample_times.size, len(result.names)), np.nan), result.status
    error = result.error_norm
    return error[-1], end_slope(result.t, error), result.rho, result.status


def compare_laws(
    scenario: Scenario,
    spec: MonteCarlo,
    modes: Sequence[str] = MODES,
    workers: int | None = None,
) -> dict[str, LawOutcome]:
    """Run ``spec.runs`` initial conditions of ``scenario`` under every law of ρ in ``modes``
    (run k starts from the same poses under every law)."""
    outcomes = {}
    workers = workers or os.cpu_count() or 1
    for mode in modes:
        law = dataclasses.replace(scenario, excitation=dataclasses.replace(scenario.excitation, rho_mode=mode))
        with ThreadPoolExecutor(max_workers=workers) as pool:
            measured = list(pool.map(lambda run, law=law: _measure(law, spec, run), range(spec.runs)))
        finals, slopes, rho, statuses = zip(*measured, strict=True)
        outcomes[mode] = LawOutcome(
            mode=mode,
            final_e=np.array(finals),
            slope=np.array(slopes),
            t=scenario.sample_times,
            rho_quantiles=np.nanquantile(np.array(rho), [0.1, 0.5, 0.9], axis=0),
            statuses=statuses,
        )
    return outcomes


def worst_run(outcome: LawOutcome, robots: Sequence[int]) -> int:
    """The run whose worst follower ends furthest from its place."""
    return int(np.nanargmax(np.nanmax(outcome.final_e[:, robots], axis=1)))


def summary(outcomes: dict[str, LawOutcome], names: Sequence[str], followers: Sequence[int]) -> dict[str, Any]:
    """What the study found, per law: quantiles of each follower's final ``|e|`` and end slope,
    the fraction of runs with every ``|e_i|`` below 1e-2, and the final median ``ρ_i``."""
    laws = {}
    for mode, outcome in outcomes.items():
        robots = {}
        for i, name in enumerate(names):
            final, slope = outcome.final_e[:, i], outcome.slope[:, i]
            robots[name] = {
                "final_e_quantiles": dict(zip(("p10", "p50", "p90", "max"), _quantiles(final), strict=True)),
                "slope_quantiles": dict(zip(("p10", "p50", "p90", "max"), _quantiles(slope), strict=True)),
                "stalled_fraction": float(np.mean(slope > -0.1)),
                "final_rho_median": float(outcome.rho_quantiles[1, -1, i]),
            }
        worst = worst_run(outcome, followers)
        laws[mode] = {
            "fraction_all_below_1e-2": outcome.fraction_below(THRESHOLD, range(len(names))),
            "fraction_followers_below_1e-2": outcome.fraction_below(THRESHOLD, followers),
            "worst_follower_final_e": float(np.nanmax(outcome.final_e[:, followers])),
            "worst_run": worst,
            "robots": robots,
            "statuses": {s: outcome.statuses.count(s) for s in sorted(set(outcome.statuses))},
        }
    return laws


def _quantiles(values: np.ndarray) -> list[float]:
    finite = values[np.isfinite(values)]
    if not finite.size:
        return [float("nan")] * 4
    return [float(v) for v in (*np.quantile(finite, [0.1, 0.5, 0.9]), finite.max())]
