"""Robustness of the sampled-data loop: one factor at a time around a scenario, both dynamic laws.

Each factor is varied over its levels while the others keep the scenario's ``[robot_loop]`` values
(or the defaults of :class:`~leaderfollower.scenario.types.RobotLoop` when it has none): the
controller rate, the message delay, the position noise, the torque limit and the error of the
nominal parameters (``nominal_params = (1 + level) params``; for the adaptive law they only enter
the acceleration a robot sends). Every run is the known-parameter law (22) and the adaptive law
(24); a row records, per robot, the RMS of ``|e|`` over the last 20 % of the horizon and the peak
``|τ|`` (NaN after a divergence, whose time is in ``t_stop``).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from leaderfollower.engine.outputs import atomic_write
from leaderfollower.engine.results import Result
from leaderfollower.engine.simulation import simulate
from leaderfollower.scenario.types import Params, RobotLoop, Scenario

FACTORS: dict[str, tuple[Any, ...]] = {
    "rate_hz": (1000.0, 200.0, 100.0, 50.0, 20.0, 10.0),
    "delay_samples": (0, 1, 2, 3, 4, 5),
    "position_std": (0.0, 1e-3, 1e-2, 5e-2),
    "torque_limit": (None, 50.0, 20.0, 10.0, 5.0),
    "parameter_error": (0.0, 0.1, 0.2, 0.5),
}
LAWS = ("dynamic", "adaptive")
TAIL = 0.2
"""The share of the horizon, at its end, over which the RMS formation error is taken."""


@dataclass
class RobustnessStudy:
    """The rows of a study, in the order run; ``interrupted`` when Ctrl-C stopped it early."""

    scenario: Scenario
    factors: tuple[str, ...]
    rows: list[dict[str, Any]] = field(default_factory=list)
    interrupted: bool = False
    planned: int = 0

    @property
    def columns(self) -> list[str]:
        per_robot = [f"{name}_{what}" for name in self.scenario.names for what in ("rms_e", "peak_tau")]
        return ["factor", "level", "controller", "status", "t_stop", "rms_e_max", *per_robot]

    def write_csv(self, path: str | os.PathLike[str]) -> Path:
        """``robustness.csv``, one row per run; the file appears complete or not at all."""
        text = io.StringIO()
        writer = csv.DictWriter(text, fieldnames=self.columns)
        writer.writeheader()
        for row in self.rows:
            writer.writerow({key: _cell(value) for key, value in row.items()})
        return atomic_write(path, text.getvalue().encode("utf-8"))


def _cell(value: Any) -> Any:
    if value is None:
        return "none"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else repr(value)
    return value


def variant(scenario: Scenario, law: str, factor: str, level: Any) -> Scenario:
    """The scenario with ``law`` as its controller and one factor of its robot loop at ``level``."""
    loop = scenario.robot_loop or RobotLoop()
    robots = scenario.robots
    if factor == "position_std":
        loop = dataclasses.replace(loop, noise=dataclasses.replace(loop.noise, position_std=float(level)))
    elif factor == "parameter_error":
        scale = 1.0 + float(level)
        robots = tuple(
            dataclasses.replace(r, nominal_params=Params(r.params.m1 * scale, r.params.m2 * scale, r.params.c * scale))
            for r in robots
        )
    elif factor in FACTORS:
        loop = dataclasses.replace(loop, **{factor: level})
    else:
        raise ValueError(f"unknown factor {factor!r} (expected one of {', '.join(FACTORS)})")
    return dataclasses.replace(scenario, controller=law, robot_loop=loop, robots=robots)


def row_of(result: Result, factor: str, level: Any, law: str) -> dict[str, Any]:
    """Per robot the RMS ``|e|`` over the last TAIL of the horizon and the peak ``|τ|``."""
    row: dict[str, Any] = {
        "factor": factor,
        "level": level,
        "controller": law,
        "status": result.status,
        "t_stop": float(result.t[-1]) if result.t.size else 0.0,
    }
    horizon = result.t[-1] if result.ok else np.inf
    tail = result.t >= (1.0 - TAIL) * horizon
    values = []
    for i, name in enumerate(result.names.tolist()):
        rms = float(np.sqrt(np.mean(result.error_norm[tail, i] ** 2))) if result.ok else math.nan
        row[f"{name}_rms_e"] = rms
        row[f"{name}_peak_tau"] = float(result.torque_norm[:, i].max()) if result.ok else math.nan
        values.append(rms)
    row["rms_e_max"] = max(values)
    return row


def robustness(
    scenario: Scenario,
    factors: Sequence[str] | None = None,
    duration: float | None = None,
    on_run: Callable[[int, int], None] | None = None,
) -> RobustnessStudy:
    """Run every level of every factor for both laws; Ctrl-C keeps the rows finished so far.

    ``duration`` overrides the scenario's horizon (tests and quick looks).
    """
    factors = tuple(FACTORS) if factors is None else tuple(factors)
    for factor in factors:
        if factor not in FACTORS:
            raise ValueError(f"unknown factor {factor!r} (expected one of {', '.join(FACTORS)})")
    if duration is not None:
        scenario = dataclasses.replace(scenario, duration=duration)
    plan = [(factor, level, law) for factor in factors for level in FACTORS[factor] for law in LAWS]
    study = RobustnessStudy(scenario, factors, planned=len(plan))
    try:
        for done, (factor, level, law) in enumerate(plan, start=1):
            study.rows.append(row_of(simulate(variant(scenario, law, factor, level)), factor, level, law))
            if on_run is not None:
                on_run(done, len(plan))
    except KeyboardInterrupt:
        study.interrupted = True
    return study
