"""Figures of a robustness study: per factor, the RMS formation error against the level, both laws."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure as MplFigure

from leaderfollower.engine.outputs import atomic_write
from leaderfollower.studies.robustness import FACTORS, LAWS, RobustnessStudy
from leaderfollower.views.plots import LOG_FLOOR, Figure

LABELS = {
    "rate_hz": "controller rate (Hz)",
    "delay_samples": "leader-message delay (samples)",
    "position_std": "position noise std (m)",
    "torque_limit": "torque limit (N m)",
    "parameter_error": "nominal-parameter error (fraction)",
}
LAW_NAMES = {"dynamic": "known-parameter law (22)", "adaptive": "adaptive law (24)"}
MARKERS = {"dynamic": "o", "adaptive": "s"}


def _level_text(level) -> str:
    return "none" if level is None else f"{level:g}"


def draw_factor(fig: MplFigure, study: RobustnessStudy, factor: str) -> None:
    """Worst robot's RMS ``|e|`` (last 20 % of the horizon) per level; a diverged run is an ✕ at the top."""
    levels = list(FACTORS[factor])
    ax = fig.add_subplot()
    positions = np.arange(len(levels))
    finite_max = LOG_FLOOR
    series = {}
    for law in LAWS:
        values = np.full(len(levels), np.nan)
        for row in study.rows:
            if row["factor"] == factor and row["controller"] == law:
                values[levels.index(row["level"])] = row["rms_e_max"]
        series[law] = values
        if np.isfinite(values).any():
            finite_max = max(finite_max, float(np.nanmax(values)))
    top = 10 ** math.ceil(math.log10(finite_max) + 0.5)
    for law, values in series.items():
        ran = [
            any(r["factor"] == factor and r["controller"] == law and r["level"] == lv for r in study.rows)
            for lv in levels
        ]
        shown = np.where(np.isfinite(values), np.maximum(values, LOG_FLOOR), np.nan)
        ax.plot(positions, shown, marker=MARKERS[law], label=LAW_NAMES[law])
        broke = [p for p, value, done in zip(positions, values, ran, strict=True) if done and not np.isfinite(value)]
        if broke:
            ax.plot(
                broke, [top] * len(broke), linestyle="none", marker="x", markersize=10, color=ax.lines[-1].get_color()
            )
    ax.set_yscale("log")
    ax.set_xticks(positions, [_level_text(level) for level in levels])
    ax.set_xlabel(LABELS[factor])
    ax.set_ylabel("RMS |e|, last 20 % of the run (worst robot)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    ax.set_title(f"{study.scenario.name}: {LABELS[factor]} (✕ = diverged)", fontsize="medium")


def robustness_figures(study: RobustnessStudy, outdir: Path) -> list[Figure]:
    """One PNG per factor studied, ``robustness_<factor>.png``."""
    figures = []
    for factor in study.factors:
        fig = MplFigure(figsize=(6.4, 4.2), layout="constrained")
        draw_factor(fig, study, factor)
        name = f"robustness_{factor}.png"
        atomic_write(Path(outdir) / name, lambda stream, fig=fig: fig.savefig(stream, dpi=110, format="png"))
        fig.clear()
        caption = f"RMS formation error against the {LABELS[factor]}, known-parameter and adaptive laws."
        figures.append(Figure(name, caption))
    return figures
