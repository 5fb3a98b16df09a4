"""Figures of ``check-pe``: the sliding-window curves of (9a), (13), Proposition 5, and ``|Θ̃_i|``.

Drawn from a :class:`~leaderfollower.studies.pe.PEReport`, one PNG each, written atomically.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure as MplFigure

from leaderfollower.engine.outputs import atomic_write
from leaderfollower.studies.pe import PEReport
from leaderfollower.views.plots import DPI, Figure, _colors, _log_ready

_SIZE = (6.4, 6.4)


def _write(fig: MplFigure, path: Path) -> None:
    try:
        atomic_write(path, lambda stream: fig.savefig(stream, dpi=DPI, format="png"))
    finally:
        fig.clear()


def draw_reference(fig: MplFigure, report: PEReport) -> None:
    """Top: the windowed integrals of (9a), (13) and λ_min of Prop. 5 against the window start;
    bottom: ``∫_0^t F(η_r)`` (14)."""
    top, bottom = fig.subplots(2, 1)
    T = f"{report.grid.window:g}"
    for item, label in (
        (report.mu, f"∫|η_r|² over [t, t+{T}] (9a)"),
        (report.f_level, f"∫F(η_r)² over [t, t+{T}] (13)"),
        (report.regressor, f"λ_min ∫ΦᵀΦ over [t, t+{T}], Φ(η̇_r, η_r) (Prop. 5)"),
    ):
        top.plot(item.starts, _log_ready(item.values), linewidth=1.2, label=label)
    top.set_yscale("log")
    top.set_xlabel("window start t [s]")
    top.legend(fontsize="small")
    top.grid(True, alpha=0.3)
    bottom.plot(report.grid.edges, report.f_cumulative, color="black", linewidth=1.2)
    bottom.axvline(report.grid.horizon / 2.0, color="grey", linestyle=":", linewidth=1.0)
    bottom.set_xlabel("t [s]")
    bottom.set_ylabel("∫_0^t F(η_r) (14)")
    bottom.grid(True, alpha=0.3)


def draw_robots(fig: MplFigure, report: PEReport) -> None:
    """Top: λ_min of each robot's windowed Gramian along the run (the reference's dashed);
    bottom (adaptive runs): ``|Θ̃_i|`` with the least-squares line over the last half."""
    adaptive = report.theta_tilde is not None
    axes = fig.subplots(2 if adaptive else 1, 1, squeeze=False)[:, 0]
    colors = _colors(len(report.robots))
    top = axes[0]
    for robot, color in zip(report.robots, colors, strict=True):
        top.plot(robot.lambda_min.starts, _log_ready(robot.lambda_min.values), color=color, linewidth=1.2,
                 label=robot.name)  # fmt: skip
    top.plot(report.regressor.starts, _log_ready(report.regressor.values), color="black", linestyle="--",
             linewidth=1.0, label="reference, zero errors")  # fmt: skip
    top.set_yscale("log")
    top.set_xlabel("window start t [s]")
    top.set_ylabel(f"λ_min ∫ΦᵀΦ over {report.grid.window:g} s")
    top.legend(fontsize="small", ncol=2)
    top.grid(True, alpha=0.3)
    if not adaptive:
        return
    bottom = axes[1]
    t = report.edge_times
    half = t >= report.grid.horizon / 2.0
    for i, (robot, color) in enumerate(zip(report.robots, colors, strict=True)):
        bottom.plot(t, _log_ready(report.theta_tilde[: t.size, i]), color=color, linewidth=1.2)
        if robot.decay_rate is not None:  # the least-squares line of log|Θ̃_i| that defines the decay rate
            slope, intercept = np.polyfit(t[half], np.log(report.theta_tilde[: t.size, i][half]), 1)
            bottom.plot(t[half], np.exp(intercept + slope * t[half]), color=color, linestyle=":", linewidth=1.0)
    bottom.set_yscale("log")
    bottom.set_xlabel("t [s]")
    bottom.set_ylabel("|Θ̃_i| (dotted: slope fitted over the last half)")
    bottom.grid(True, alpha=0.3)


def pe_figures(report: PEReport, out: Path) -> list[Figure]:
    """Write ``pe_reference.png`` and ``pe_robots.png`` into ``out``."""
    written = []
    for name, draw, caption in (
        ("pe_reference.png", draw_reference, "Sliding-window excitation of the reference, and ∫F(η_r)."),
        ("pe_robots.png", draw_robots, "λ_min of each robot's regressor Gramian along the run, and |Θ̃_i|."),
    ):
        if name == "pe_robots.png" and not report.robots:
            continue
        fig = MplFigure(figsize=_SIZE, dpi=DPI, layout="constrained")
        draw(fig, report)
        fig.suptitle(f"{report.scenario}: windows of {report.grid.window:g} s", fontsize="medium")
        _write(fig, out / name)
        written.append(Figure(name, caption))
    return written
