"""The stability atlas page: for every cell (reference × law of ρ × controller) the fraction of
runs converged within the horizon, the distribution of settling times and the slowest initial
conditions with their error curves."""

from __future__ import annotations

import html
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure as MplFigure

from leaderfollower.engine.outputs import atomic_write
from leaderfollower.engine.simulation import simulate
from leaderfollower.studies.draws import run_scenario
from leaderfollower.studies.montecarlo import Study, study_columns
from leaderfollower.studies.sweep import Sweep, read_rows

REFERENCE_LABELS = {"expression": "PE", "table": "PE (table)", "vanishing": "vanishing", "setpoint": "set point"}


def cell_label(sweep: Sweep, point: int) -> str:
    """``PE · leader · dynamic``: the point's values of the axes that vary, a reference table by
    its kind."""
    parts = []
    for value, values in zip(sweep.points[point], sweep.axis_values, strict=True):
        if len(values) == 1:
            continue
        if isinstance(value, dict):
            parts.append(REFERENCE_LABELS.get(value.get("kind"), json.dumps(value, sort_keys=True)))
        else:
            parts.append(str(value))
    return " · ".join(parts)


def _studies(sweep: Sweep, out: Path) -> list[Study]:
    by_point: dict[int, list[dict[str, Any]]] = {}
    for row in read_rows(out):
        by_point.setdefault(row["point"], []).append({k: (np.nan if v is None else v) for k, v in row.items()})
    studies = []
    for point in range(len(sweep.points)):
        scenario = sweep.scenario(point)
        studies.append(Study(scenario, sweep.spec, study_columns(scenario), tuple(by_point.get(point, []))))
    return studies


def _grid(count: int) -> tuple[int, int]:
    columns = min(4, count)
    return (count + columns - 1) // columns, columns


def _settle_figure(sweep: Sweep, studies: Sequence[Study], path: Path) -> None:
    rows, columns = _grid(len(studies))
    fig = MplFigure(figsize=(3.2 * columns, 2.4 * rows), layout="constrained")
    axes = fig.subplots(rows, columns, squeeze=False).ravel()
    horizon = max(study.scenario.duration for study in studies)
    bins = np.linspace(0.0, horizon, 26)
    for ax, (point, study) in zip(axes, enumerate(studies), strict=False):
        settle = study.run_settle_time()
        finite = settle[np.isfinite(settle)]
        ax.hist(finite, bins=bins, color="tab:blue", alpha=0.8)
        never = int(np.isinf(settle).sum())
        ax.set_title(f"{cell_label(sweep, point)}\n{never} of {settle.size} never settled", fontsize="x-small")
        ax.set_xlabel("settling time [s]", fontsize="x-small")
        ax.tick_params(labelsize="x-small")
    for ax in axes[len(studies) :]:
        ax.set_visible(False)
    atomic_write(path, lambda stream, fig=fig: fig.savefig(stream, dpi=100, format="png"))


def _slowest_figure(sweep: Sweep, studies: Sequence[Study], path: Path) -> None:
    rows, columns = _grid(len(studies))
    fig = MplFigure(figsize=(3.2 * columns, 2.4 * rows), layout="constrained")
    axes = fig.subplots(rows, columns, squeeze=False).ravel()
    for ax, (point, study) in zip(axes, enumerate(studies), strict=False):
        if not study.rows:
            ax.set_visible(False)
            continue
        run = study.slowest(1)[0]
        result = simulate(run_scenario(study.scenario, study.spec, run))
        error = np.maximum(result.error_norm, 1e-16)
        for i, name in enumerate(result.names):
            ax.plot(result.t, error[:, i], linewidth=0.9, color=f"C{i}", label=str(name))
        ax.axhline(study.settle_tolerance, color="0.35", linestyle="--", linewidth=0.8)
        ax.set_yscale("log")
        ax.set_title(f"{cell_label(sweep, point)}: run {run}", fontsize="x-small")
        ax.set_xlabel("t [s]", fontsize="x-small")
        ax.set_ylabel("|e_i|", fontsize="x-small")
        ax.tick_params(labelsize="x-small")
    axes[0].legend(fontsize="xx-small", ncol=2)
    for ax in axes[len(studies) :]:
        ax.set_visible(False)
    atomic_write(path, lambda stream, fig=fig: fig.savefig(stream, dpi=100, format="png"))


def _fmt(value: Any) -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        return f"{value:.3g}"
    return str(value)


def atlas_table(sweep: Sweep, studies: Sequence[Study]) -> list[dict[str, Any]]:
    """One row per cell: its label, runs, fraction converged, settling-time median, p90, worst."""
    table = []
    for point, study in enumerate(studies):
        summary = study.summary()
        percentiles: Mapping[str, Any] = summary["settle_time_percentiles"]
        table.append({
            "cell": cell_label(sweep, point),
            "runs": summary["runs"],
            "fraction_converged": summary["fraction_converged"],
            "settle_p50": percentiles["p50"],
            "settle_p90": percentiles["p90"],
            "never_settled": summary["runs_never_settled"],
            "worst_run": summary["worst_run"],
        })  # fmt: skip
    return table


def write_atlas(sweep: Sweep, out: Path) -> Path:
    """``atlas.html`` with its table and two figures, in the sweep's folder ``out``."""
    out = Path(out)
    studies = _studies(sweep, out)
    _settle_figure(sweep, studies, out / "atlas_settle_times.png")
    _slowest_figure(sweep, studies, out / "atlas_slowest.png")
    table = atlas_table(sweep, studies)
    columns = ("cell", "runs", "fraction_converged", "settle_p50", "settle_p90", "never_settled", "worst_run")
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(_fmt(row[c]))}</td>" for c in columns) + "</tr>" for row in table
    )
    tolerance = studies[0].settle_tolerance if studies else float("nan")
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>Stability atlas</title>
<style>body{{font-family:sans-serif;max-width:70em;margin:2em auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:.3em .6em;text-align:right}}td:first-child{{text-align:left}}
img{{max-width:100%}}</style></head><body>
<h1>Stability atlas</h1>
<p>Every cell runs the same {sweep.runs} initial conditions (seed {sweep.spec.seed}: positions
± {sweep.spec.position_spread:g} m, headings ± {sweep.spec.heading_spread:g} rad around the paper's).
A run has converged when it finished with every |e_i| below {tolerance:g} at the horizon; its
settling time is the time after which every |e_i| stays below it.</p>
<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>
<h2>Settling times</h2><img src="atlas_settle_times.png" alt="settling-time distribution per cell">
<h2>The slowest initial condition of each cell</h2><img src="atlas_slowest.png" alt="error curves">
</body></html>
"""
    path = out / "atlas.html"
    atomic_write(path, page.encode("utf-8"))
    return path
