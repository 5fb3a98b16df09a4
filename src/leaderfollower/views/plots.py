"""Figures of one run, and Figures 1-7 of the paper, as PNG files.

Every figure is drawn on a :class:`matplotlib.figure.Figure` created directly (not through
``pyplot``), saved with ``savefig`` (which picks the Agg canvas for PNG by itself, without switching
the global backend) and cleared at once, so that no figure outlives its call.

There is one drawing function per kind of plot (``draw_*``, each taking a Matplotlib figure and a
:class:`~leaderfollower.engine.results.Result`); :func:`run_figures` and :func:`paper_figures` only choose
file names, captions and which result feeds which plot.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np
from matplotlib import colormaps
from matplotlib.cm import ScalarMappable
from matplotlib.collections import PolyCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure as MplFigure

from leaderfollower.engine.outputs import atomic_write
from leaderfollower.engine.results import Result

LOG_FLOOR = 1e-16
"""Values below this (zeros included) are drawn at this floor on logarithmic axes."""

LEGEND_MAX = 10
"""Beyond this many robots the legend is replaced by a colour bar over the robot index."""

DPI = 150
WIDE = (6.4, 3.6)
SQUARE = (6.4, 6.0)
HEADING_INSTANTS = 5
"""Number of instants (besides the final one) at which robot headings are drawn on path plots."""


@dataclass(frozen=True)
class Figure:
    """A written figure: ``filename`` relative to the output folder, and its caption (plain text)."""

    filename: str
    caption: str

    def in_folder(self, folder: str) -> Figure:
        """The same figure seen from the parent of ``folder`` (for an index one level up)."""
        return Figure(str(PurePosixPath(folder) / self.filename), self.caption)


# --------------------------------------------------------------------------------------------
# Helpers


def _pair_labels(result: Result) -> list[str]:
    return [f"{leader} → {name}" for leader, name in zip(result.leaders.tolist(), result.names.tolist(), strict=True)]


def _robot_labels(result: Result) -> list[str]:
    return [str(name) for name in result.names.tolist()]


def _colors(n: int) -> list:
    if n <= LEGEND_MAX:
        cmap = colormaps["tab10"]
        return [cmap(i % 10) for i in range(n)]
    cmap = colormaps["viridis"]
    return [cmap(value) for value in np.linspace(0.0, 1.0, n)]


def _key(fig: MplFigure, axes, n: int) -> None:
    """A legend for few robots, a colour bar over the robot index for many."""
    if n <= LEGEND_MAX:
        first = axes[0] if isinstance(axes, (list, tuple)) else axes
        first.legend(fontsize="small", ncol=2 if n > 5 else 1, framealpha=0.8)
        return
    mappable = ScalarMappable(norm=Normalize(1, n), cmap=colormaps["viridis"])
    fig.colorbar(mappable, ax=axes, label="robot (index in scenario order)")


def _many_note(n: int) -> str:
    if n <= LEGEND_MAX:
        return ""
    return (
        f" With {n} robots the legend is omitted: line colours run along the viridis colormap"
        " in scenario order (see the colour bar)."
    )


def _log_ready(values: np.ndarray) -> np.ndarray:
    """Non-finite values become NaN (gaps), the rest is clipped from below at LOG_FLOOR."""
    data = np.asarray(values, dtype=float)
    return np.maximum(np.where(np.isfinite(data), data, np.nan), LOG_FLOOR)


def _time_axis(ax, t: np.ndarray) -> None:
    ax.set_xlabel("t [s]")
    if t.size > 1 and np.isfinite(t[0]) and np.isfinite(t[-1]) and t[-1] > t[0]:
        ax.set_xlim(float(t[0]), float(t[-1]))
    ax.grid(True, which="major", alpha=0.3)


def _per_robot(
    fig: MplFigure,
    result: Result,
    values: np.ndarray,
    labels: Sequence[str],
    ylabel: str,
    *,
    log: bool,
) -> None:
    """One line per robot (column of ``values``) against time."""
    ax = fig.add_subplot()
    t = np.asarray(result.t, dtype=float)
    data = _log_ready(values) if log else np.where(np.isfinite(values), values, np.nan)
    n = data.shape[1]
    for i, color in enumerate(_colors(n)):
        ax.plot(t, data[:, i], color=color, linewidth=1.2, label=labels[i])
    if log:
        ax.set_yscale("log")
    if not np.isfinite(data).any():
        if log:
            ax.set_ylim(LOG_FLOOR, 1.0)
        ax.text(0.5, 0.5, "no finite values", transform=ax.transAxes, ha="center", va="center")
    ax.set_ylabel(ylabel)
    _time_axis(ax, t)
    _key(fig, ax, n)


def _status_note(result: Result) -> str:
    if result.ok:
        return ""
    message = f": {result.message}" if result.message else ""
    return f" The run {result.status}{message}."


def _context(result: Result) -> str:
    return f"Scenario “{result.scenario_name}”, {result.controller} controller."


# --------------------------------------------------------------------------------------------
# One drawing function per kind of plot


def draw_reference_velocities(fig: MplFigure, result: Result) -> None:
    """``v_r(t)`` and ``ω_r(t)`` on one axes."""
    ax = fig.add_subplot()
    t = np.asarray(result.t, dtype=float)
    ax.plot(t, result.reference[:, 3], color="tab:blue", linewidth=1.4, label=r"$v_r$ [m/s]")
    ax.plot(t, result.reference[:, 4], color="tab:orange", linewidth=1.4, label=r"$\omega_r$ [rad/s]")
    ax.set_ylabel("reference velocities")
    _time_axis(ax, t)
    ax.legend(fontsize="small")


def draw_formation_errors(fig: MplFigure, result: Result) -> None:
    """``|e_i(t)|`` per leader-follower pair, logarithmic, with the settle tolerance drawn."""
    _per_robot(fig, result, result.error_norm, _pair_labels(result), r"$|e_i|$", log=True)
    _settle_line(fig.axes[0], result.settle_tolerance)


def _settle_line(ax, tolerance: float) -> None:
    """The settle tolerance as a dashed horizontal line, labelled on the axes."""
    ax.axhline(tolerance, color="0.35", linestyle="--", linewidth=0.9)
    ax.annotate(f"settle tolerance {tolerance:g}", (0.995, tolerance), xycoords=("axes fraction", "data"),
                ha="right", va="bottom", fontsize="x-small", color="0.35")  # fmt: skip


def draw_velocity_errors(fig: MplFigure, result: Result) -> None:
    """``|η̃_i(t)|`` per leader-follower pair, logarithmic."""
    _per_robot(fig, result, result.velocity_error_norm, _pair_labels(result), r"$|\tilde\eta_i|$", log=True)


def draw_parameter_errors(fig: MplFigure, result: Result) -> None:
    """``|Θ̃_i(t)|`` per robot, logarithmic (meaningful for the adaptive controller only)."""
    _per_robot(fig, result, result.parameter_error_norm, _robot_labels(result), r"$|\tilde\Theta_i|$", log=True)


def draw_rho(fig: MplFigure, result: Result) -> None:
    """The weights ``ρ_i(t)`` of eqs (11)-(12), linear."""
    _per_robot(fig, result, result.rho, _robot_labels(result), r"$\rho_i$", log=False)


def draw_torques(fig: MplFigure, result: Result) -> None:
    """Both wheel torques per robot, one axes per wheel, sharing the time axis."""
    axes = fig.subplots(2, 1, sharex=True)
    t = np.asarray(result.t, dtype=float)
    tau = np.asarray(result.tau, dtype=float)
    tau = np.where(np.isfinite(tau), tau, np.nan)
    labels = _robot_labels(result)
    n = tau.shape[1]
    for wheel, ax in enumerate(axes):
        for i, color in enumerate(_colors(n)):
            ax.plot(t, tau[:, i, wheel], color=color, linewidth=1.0, label=labels[i])
        ax.set_ylabel(rf"$\tau_{{i,{wheel + 1}}}$")
        ax.grid(True, alpha=0.3)
    axes[0].tick_params(labelbottom=False)
    _time_axis(axes[1], t)
    _key(fig, list(axes), n)


def _triangles(x: np.ndarray, y: np.ndarray, heading: np.ndarray, size: float) -> np.ndarray:
    """Isosceles triangles (K, 3, 2) pointing along ``heading``, nose ``size`` ahead of (x, y)."""
    c, s = np.cos(heading), np.sin(heading)
    half = 0.35 * size
    nose = np.stack([x + size * c, y + size * s], axis=-1)
    back_x, back_y = x - 0.5 * size * c, y - 0.5 * size * s
    left = np.stack([back_x - half * s, back_y + half * c], axis=-1)
    right = np.stack([back_x + half * s, back_y - half * c], axis=-1)
    return np.stack([nose, left, right], axis=1)


def draw_paths(fig: MplFigure, result: Result, *, t_max: float | None = None) -> None:
    """x-y paths of the reference (dashed) and every robot, equal aspect, headings as triangles.

    Headings are drawn at ``HEADING_INSTANTS`` evenly spaced interior instants and at the last
    sample;
    starting points are marked with circles. ``t_max`` truncates the paths in time.
    """
    ax = fig.add_subplot()
    t = np.asarray(result.t, dtype=float)
    keep = np.ones(t.shape, dtype=bool) if t_max is None else t <= t_max
    if not keep.any():
        keep[:1] = True
    ref = np.asarray(result.reference, dtype=float)[keep]
    x = np.asarray(result.x, dtype=float)[keep]
    y = np.asarray(result.y, dtype=float)[keep]
    theta = np.asarray(result.theta, dtype=float)[keep]
    n = x.shape[1]
    colors = _colors(n)

    xs = np.concatenate([ref[:, 0], x.ravel()])
    ys = np.concatenate([ref[:, 1], y.ravel()])
    finite = np.isfinite(xs) & np.isfinite(ys)
    if finite.any():
        extent = max(np.ptp(xs[finite]), np.ptp(ys[finite]))
    else:
        extent = 0.0
    size = 0.025 * extent if extent > 0 else 0.1

    last = x.shape[0] - 1
    # HEADING_INSTANTS evenly spaced interior instants and the last sample (the start has a circle).
    instants = np.unique(np.round(np.linspace(0, last, HEADING_INSTANTS + 2)[1:]).astype(int))

    ax.plot(ref[:, 0], ref[:, 1], "--", color="0.25", linewidth=1.2, label="reference")
    ref_tri = _triangles(ref[instants, 0], ref[instants, 1], ref[instants, 2], size)
    ok = np.isfinite(ref_tri).all(axis=(1, 2))
    ax.add_collection(PolyCollection(ref_tri[ok], facecolors="none", edgecolors="0.25", linewidths=0.8, zorder=3))
    labels = _robot_labels(result)
    for i, color in enumerate(colors):
        ax.plot(x[:, i], y[:, i], color=color, linewidth=1.1, label=labels[i])
        ax.plot(x[0, i], y[0, i], "o", color=color, markersize=4, markeredgecolor="k",
                markeredgewidth=0.4)  # fmt: skip
        tri = _triangles(x[instants, i], y[instants, i], theta[instants, i], size)
        ok = np.isfinite(tri).all(axis=(1, 2))
        ax.add_collection(PolyCollection(tri[ok], facecolors=[color], edgecolors="k", linewidths=0.4, zorder=4))
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    if n <= LEGEND_MAX:
        ax.legend(fontsize="small", ncol=2 if n > 5 else 1, framealpha=0.8)
    else:
        ax.legend(fontsize="small", framealpha=0.8, handles=ax.get_lines()[:1])
        _key(fig, ax, n)


# --------------------------------------------------------------------------------------------
# Saving


Draw = Callable[[MplFigure, Result], None]


def _save(draw: Draw, result: Result, path: Path, figsize: tuple[float, float], title: str) -> None:
    """Draw one figure, write it as PNG (atomically) and release it."""
    fig = MplFigure(figsize=figsize, dpi=DPI, layout="constrained")
    try:
        draw(fig, result)
        if title:
            fig.suptitle(title, fontsize="medium")
        atomic_write(path, lambda stream: fig.savefig(stream, dpi=DPI, format="png"))
    finally:
        fig.clear()


def _zero_note(values: np.ndarray, what: str) -> str:
    values = np.asarray(values, dtype=float)
    if values.size and np.all(values == 0):
        return f" All {what} are identically zero (drawn at the floor {LOG_FLOOR:g})."
    return ""


@dataclass(frozen=True)
class _Kind:
    """One kind of plot: how to draw it, its size, and its caption for a run."""

    draw: Draw
    figsize: tuple[float, float]
    describe: Callable[[Result], str]


_FLOOR_NOTE = f" Logarithmic scale; zeros are drawn at {LOG_FLOOR:g}, non-finite values are skipped."

KINDS: dict[str, _Kind] = {
    "reference_velocities": _Kind(
        draw_reference_velocities, WIDE,
        lambda r: "Reference velocities v_r(t) and ω_r(t).",
    ),
    "formation_errors": _Kind(
        draw_formation_errors, WIDE,
        lambda r: "Normed relative errors |e_i| for each pair leader → follower."
        + _FLOOR_NOTE + _zero_note(r.error_norm, "formation errors"),
    ),
    "velocity_errors": _Kind(
        draw_velocity_errors, WIDE,
        lambda r: "Normed velocity errors |η̃_i| = |η_i − η_i*| for each pair leader → follower."
        + _FLOOR_NOTE + _zero_note(r.velocity_error_norm, "velocity errors"),
    ),
    "paths": _Kind(
        draw_paths, SQUARE,
        lambda r: "Paths in the plane: reference (dashed, hollow triangles) and robots; circles mark"
        f" the starting points, triangles the headings at {HEADING_INSTANTS} instants and at the end.",
    ),
    "torques": _Kind(
        draw_torques, (6.4, 4.8),
        lambda r: "Wheel torques τ_i = B⁻¹u_i of every robot (top: first wheel, bottom: second)."
        + (" The kinematic controller models no torques: they are all zero."
           if r.controller == "kinematic" else ""),
    ),
    "parameter_errors": _Kind(
        draw_parameter_errors, WIDE,
        lambda r: "Normed parameter-estimation errors |Θ̃_i| = |Θ̂_i − Θ_i| for each robot."
        + _FLOOR_NOTE,
    ),
    "rho": _Kind(
        draw_rho, WIDE,
        lambda r: "Weights ρ_i(t) of the excitation term, eqs (11)-(12).",
    ),
}  # fmt: skip

RUN_KINDS = ("reference_velocities", "formation_errors", "velocity_errors", "paths", "torques",
             "parameter_errors", "rho")  # fmt: skip
ADAPTIVE_ONLY = frozenset({"parameter_errors"})


def run_figures(result: Result, outdir: Path) -> list[Figure]:
    """Write the PNGs of one run into ``outdir`` (created if needed); filenames are relative to it.

    ``parameter_errors.png`` is written only for the adaptive controller.
    """
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    n = len(result.names)
    figures = []
    for name in RUN_KINDS:
        if name in ADAPTIVE_ONLY and result.controller != "adaptive":
            continue
        kind = KINDS[name]
        filename = f"{name}.png"
        _save(kind.draw, result, outdir / filename, kind.figsize, result.scenario_name)
        caption = kind.describe(result) + " " + _context(result)
        if name != "reference_velocities":
            caption += _many_note(n)
        caption += _status_note(result)
        figures.append(Figure(filename, caption))
    return figures


@dataclass(frozen=True)
class _PaperFigure:
    filename: str
    kind: str
    scenario: str
    caption: str


PE_DYNAMIC = "paper-pe-dynamic"
PE_ADAPTIVE = "paper-pe-adaptive"
VANISHING_DYNAMIC = "paper-vanishing-dynamic"

PAPER_FIGURES = (
    _PaperFigure("fig1_reference_velocities.png", "reference_velocities", PE_DYNAMIC,
                 "Fig. 1. Reference velocity trajectories v_r(t) and ω_r(t)"),
    _PaperFigure("fig2_pe_formation_errors.png", "formation_errors", PE_DYNAMIC,
                 "Fig. 2. Normed relative errors for each pair leader-follower, with persistently"
                 " exciting reference trajectories"),
    _PaperFigure("fig3_pe_velocity_errors.png", "velocity_errors", PE_DYNAMIC,
                 "Fig. 3. Normed relative velocities for each pair leader-follower, with"
                 " persistently exciting reference trajectories"),
    _PaperFigure("fig4_pe_paths.png", "paths", PE_DYNAMIC,
                 "Fig. 4. Path followed by the formation with (truncated) persistently exciting"
                 " trajectories"),
    _PaperFigure("fig5_parameter_errors.png", "parameter_errors", PE_ADAPTIVE,
                 "Fig. 5. Normed parameter estimation errors for each of the four vehicles"),
    _PaperFigure("fig6_vanishing_formation_errors.png", "formation_errors", VANISHING_DYNAMIC,
                 "Fig. 6. Normed relative errors for each pair leader-follower, with vanishing"
                 " reference trajectories"),
    _PaperFigure("fig7_vanishing_velocity_errors.png", "velocity_errors", VANISHING_DYNAMIC,
                 "Fig. 7. Normed relative velocities for each pair leader-follower, with vanishing"
                 " reference trajectories"),
)  # fmt: skip


def paper_figures(results: Mapping[str, Result], outdir: Path, *, paths_t_max: float | None = None) -> list[Figure]:
    """Write Figures 1-7 of the paper into ``outdir`` from results keyed by bundled scenario name.

    Needs ``"paper-pe-dynamic"`` (Figs 1-4), ``"paper-pe-adaptive"`` (Fig 5) and
    ``"paper-vanishing-dynamic"`` (Figs 6-7); a missing one raises :class:`KeyError` naming it,
    before anything is written. ``paths_t_max`` truncates the paths of Fig. 4 in time (the paper's
    figure shows a truncated path); ``None`` draws the whole run.
    """
    needed = list(dict.fromkeys(spec.scenario for spec in PAPER_FIGURES))
    missing = [name for name in needed if name not in results]
    if missing:
        raise KeyError("paper_figures needs the result of scenario(s) " + ", ".join(repr(m) for m in missing))
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    figures = []
    for spec in PAPER_FIGURES:
        result = results[spec.scenario]
        kind = KINDS[spec.kind]
        draw = kind.draw
        caption = spec.caption
        if spec.kind == "paths" and paths_t_max is not None:
            t_max = float(paths_t_max)

            def draw(fig: MplFigure, res: Result, t_max: float = t_max) -> None:
                draw_paths(fig, res, t_max=t_max)

            caption += f", first {t_max:g} s"
        _save(draw, result, outdir / spec.filename, kind.figsize, "")
        caption += f". Scenario “{spec.scenario}”, {result.controller} controller."
        caption += _many_note(len(result.names)) if spec.kind != "reference_velocities" else ""
        caption += _status_note(result)
        figures.append(Figure(spec.filename, caption))
    return figures


# --------------------------------------------------------------------------------------------
# Monte-Carlo studies


def draw_settle_histogram(fig: MplFigure, study) -> None:
    """Distribution of the runs' settling times (every robot below the settle tolerance)."""
    ax = fig.add_subplot()
    settle = study.run_settle_time()
    finite = settle[np.isfinite(settle)]
    if finite.size:
        ax.hist(finite, bins=min(50, max(5, int(np.sqrt(finite.size)))), color="tab:blue", alpha=0.8)
    never = int(np.isinf(settle).sum())
    ax.set_xlabel("settling time [s]")
    ax.set_ylabel("runs")
    ax.set_title(
        f"{finite.size} runs settled (every |e_i| below {study.settle_tolerance:g}), {never} never did",
        fontsize="small",
    )
    ax.grid(True, alpha=0.3)


def draw_settle_vs_distance(fig: MplFigure, study) -> None:
    """Settling time of each run against its initial distance to the formation, max_i |e_i(0)|."""
    ax = fig.add_subplot()
    settle = study.run_settle_time()
    distance = study.column("initial_distance")
    done = np.isfinite(settle)
    ax.scatter(distance[done], settle[done], s=8, color="tab:blue", label="settled")
    if (~done).any():
        top = float(study.scenario.duration)
        ax.scatter(
            distance[~done],
            np.full((~done).sum(), top),
            s=14,
            marker="x",
            color="tab:red",
            label=f"never settled (drawn at {top:g} s)",
        )
    ax.set_xlabel("initial distance to the formation max_i |e_i(0)|")
    ax.set_ylabel("settling time [s]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")


def draw_slowest_runs(fig: MplFigure, slow: Mapping[int, Result]) -> None:
    """|e_i(t)| of a few runs, one panel each (log scale)."""
    axes = fig.subplots(len(slow), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (run, result) in zip(axes, slow.items(), strict=True):
        data = _log_ready(result.error_norm)
        for i, color in enumerate(_colors(data.shape[1])):
            ax.plot(result.t, data[:, i], color=color, linewidth=1.0, label=_pair_labels(result)[i])
        ax.set_yscale("log")
        _settle_line(ax, result.settle_tolerance)
        ax.set_ylabel("|e_i|")
        ax.set_title(f"run {run}" + ("" if result.ok else f" ({result.status})"), fontsize="small")
        ax.grid(True, alpha=0.3)
    _time_axis(axes[-1], next(iter(slow.values())).t)
    if len(next(iter(slow.values())).names) <= LEGEND_MAX:
        axes[0].legend(fontsize="x-small", ncol=2)


def montecarlo_figures(study, slow: Mapping[int, Result], outdir: Path) -> list[Figure]:
    """Write the figures of a Monte-Carlo study (see :mod:`leaderfollower.studies.montecarlo`) into ``outdir``."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    name = study.scenario.name
    figures = [
        ("settle_time_histogram.png", draw_settle_histogram, study, WIDE,
         "Distribution of settling times: the time after which every robot's |e_i| stays below "
         "the settle tolerance; runs that never settle are counted in the title."),
        ("settle_vs_distance.png", draw_settle_vs_distance, study, WIDE,
         "Settling time against the initial distance to the formation, max_i |e_i(0)|."),
    ]  # fmt: skip
    if slow:
        figures.append(
            (
                "slowest_runs.png",
                draw_slowest_runs,
                slow,
                (6.4, 1.6 + 1.5 * len(slow)),
                f"Formation errors |e_i| of the {len(slow)} slowest runs, re-simulated alone from "
                "their recorded initial conditions.",
            )
        )
    written = []
    for filename, draw, data, size, caption in figures:
        _save(draw, data, outdir / filename, size, f"{name}: {study.spec.runs} runs, seed {study.spec.seed}")
        written.append(Figure(filename, caption))
    return written
