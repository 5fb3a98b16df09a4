"""Figures of one run, and Figures 1-7 of the paper, as PNG files.

Every figure is drawn on a :class:`matplotlib.figure.Figure` created directly (not through
``pyplot``), saved with ``savefig`` (which picks the Agg canvas for PNG by itself, without switching
the global backend) and cleared at once, so that no figure outlives its call.

There is one drawing function per kind of plot (``draw_*``, each taking a Matplotlib figure and a
:class:`~leaderfollower.engine.results.Result`); :func:`run_figures` and :func:`paper_figures` only choose
file names, captions and which result feeds which plot.

Speed: every figure has a fixed layout (margins set once, no constrained layout or tight bounding
box, which cost two thirds of the drawing time), and curves longer than ``CURVE_BINS`` bins are
reduced to the minimum and maximum of each bin, which is all a figure of that width can show.
Colours come from :func:`leaderfollower.views.style.robot_colors`, shared with the animation and the
interactive report.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np
from matplotlib import colormaps
from matplotlib.cm import ScalarMappable
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure as MplFigure
from matplotlib.ticker import FixedLocator, FuncFormatter, LogLocator, NullLocator

from leaderfollower.engine.outputs import atomic_write
from leaderfollower.engine.results import Result
from leaderfollower.views.style import LEGEND_MAX, LINK_COLOR, REFERENCE_COLOR, robot_colors

LOG_FLOOR = 1e-16
"""Values below this (zeros included) are drawn at this floor on logarithmic axes."""

DPI = 150
WIDE = (6.4, 3.6)
SQUARE = (7.6, 6.0)
SNAPSHOTS = 4
"""Instants (the first and last included) at which the path plot draws the formation's shape."""
CURVE_BINS = 1200
"""Curves with more than twice this many samples keep only each bin's minimum and maximum."""
MARGINS = {"left": 0.13, "right": 0.97, "bottom": 0.14, "top": 0.9}
"""Fixed figure margins (fractions of the figure) of the time plots: no layout engine runs."""
TORQUE_UNIT = "N m"
PNG_COMPRESSION = 1
"""zlib level of the PNG files: level 1 writes them 5x faster than the default 6, ~30 % larger."""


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


def _colors(n: int) -> list[str]:
    return robot_colors(n)


def _envelope(t: np.ndarray, values: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per column of ``values`` (T, N), the samples a figure can show: all of them for short runs,
    else the minimum and the maximum of each of ``CURVE_BINS`` bins, in time order (spikes kept)."""
    samples = t.size
    if samples <= 2 * CURVE_BINS:
        return [(t, values[:, i]) for i in range(values.shape[1])]
    width = -(-samples // CURVE_BINS)
    bins = -(-samples // width)
    padded = np.full((bins * width, values.shape[1]), np.nan)
    padded[:samples] = values
    blocks = padded.reshape(bins, width, values.shape[1])
    start = (np.arange(bins) * width)[:, None]
    low = start + np.argmin(np.where(np.isnan(blocks), np.inf, blocks), axis=1)
    high = start + np.argmax(np.where(np.isnan(blocks), -np.inf, blocks), axis=1)
    curves = []
    for i in range(values.shape[1]):
        index = np.unique(np.concatenate([low[:, i], high[:, i], [0, samples - 1]]))
        index = index[index < samples]
        curves.append((t[index], values[index, i]))
    return curves


def _key(fig: MplFigure, axes, n: int) -> None:
    """A legend for few robots, a colour bar over the robot index for many."""
    if n <= LEGEND_MAX:
        first = axes[0] if isinstance(axes, (list, tuple)) else axes
        first.legend(fontsize="small", ncol=2 if n > 5 else 1, framealpha=0.8, loc="upper right")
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


_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def power_label(value: float, _position: object = None) -> str:
    """Tick label ``10⁻⁴`` (or ``−10³``, ``0``) in plain Unicode: Matplotlib's default labels are
    mathtext, whose parser costs more than the rest of a figure."""
    if value == 0 or not np.isfinite(value):
        return "0" if value == 0 else ""
    exponent = int(np.round(np.log10(abs(value))))
    if not np.isclose(abs(value), 10.0**exponent, rtol=1e-6):
        return ""
    return ("−" if value < 0 else "") + "10" + str(exponent).translate(_SUPERSCRIPT)


def _log_axis(ax) -> None:
    """A logarithmic y axis with at most ~8 labelled decades and no minor ticks (each tick is a text
    object to lay out: minor ticks over 16 decades cost more than the curves)."""
    ax.set_yscale("log")
    ax.yaxis.set_major_locator(LogLocator(base=10.0, numticks=8))
    ax.yaxis.set_minor_locator(NullLocator())
    ax.yaxis.set_major_formatter(FuncFormatter(power_label))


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
    for i, (color, (t_i, data_i)) in enumerate(zip(_colors(n), _envelope(t, data), strict=True)):
        ax.plot(t_i, data_i, color=color, linewidth=1.2, label=labels[i])
    if log:
        _log_axis(ax)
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
    ax.plot(t, result.reference[:, 3], color=REFERENCE_COLOR, linewidth=1.4, label=r"$v_r$ [m/s]")
    ax.plot(t, result.reference[:, 4], color=REFERENCE_COLOR, linestyle="--", linewidth=1.4,
            label=r"$\omega_r$ [rad/s]")  # fmt: skip
    ax.set_ylabel(r"$v_r$ [m/s], $\omega_r$ [rad/s]")
    _time_axis(ax, t)
    ax.legend(fontsize="small", loc="upper right")


def draw_formation_errors(fig: MplFigure, result: Result) -> None:
    """``|e_i(t)|`` per leader-follower pair, logarithmic, with the settle tolerance drawn."""
    _per_robot(fig, result, result.error_norm, _pair_labels(result), r"$|e_i|$ [m, rad]", log=True)
    _settle_line(fig.axes[0], result.settle_tolerance)


def _settle_line(ax, tolerance: float) -> None:
    """The settle tolerance as a dashed horizontal line, labelled on the axes."""
    ax.axhline(tolerance, color="0.35", linestyle="--", linewidth=0.9)
    ax.annotate(f"settle tolerance {tolerance:g}", (0.995, tolerance), xycoords=("axes fraction", "data"),
                ha="right", va="bottom", fontsize="x-small", color="0.35")  # fmt: skip


def draw_velocity_errors(fig: MplFigure, result: Result) -> None:
    """``|η̃_i(t)|`` per leader-follower pair, logarithmic."""
    label = r"$|\tilde\eta_i|$ [m/s, rad/s]"
    _per_robot(fig, result, result.velocity_error_norm, _pair_labels(result), label, log=True)


def draw_parameter_errors(fig: MplFigure, result: Result) -> None:
    """``|Θ̃_i(t)|`` per robot, logarithmic (meaningful for the adaptive controller only)."""
    label = r"$|\tilde\Theta_i|$ [SI units of $m_1, m_2, c$]"
    _per_robot(fig, result, result.parameter_error_norm, _robot_labels(result), label, log=True)


def draw_rho(fig: MplFigure, result: Result) -> None:
    """The weights ``ρ_i(t)`` of eqs (11)-(12), logarithmic: they fall to 1e-10 behind busy leaders."""
    _per_robot(fig, result, result.rho, _robot_labels(result), r"$\rho_i$ [dimensionless]", log=True)


def torque_linear_threshold(tau: np.ndarray) -> float:
    """The half-width of the linear band of the symmetric-log torque axes: the power of ten above
    the median non-zero ``|τ|``, so that the steady torques keep their shape in the linear band and
    the start-up spike is read in decades instead of flattening them."""
    magnitude = np.abs(np.asarray(tau, dtype=float))
    magnitude = magnitude[np.isfinite(magnitude) & (magnitude > 0)]
    if not magnitude.size:
        return 1.0
    return float(10.0 ** np.ceil(np.log10(max(np.median(magnitude), 1e-12))))


def symlog_ticks(threshold: float, values: np.ndarray, most: int = 4) -> list[float]:
    """Ticks of a symmetric-log axis: 0 and ±10^k from the linear band's edge to the largest
    ``|value|``, every decade or every other one, at most ``most`` on each side."""
    magnitude = np.abs(np.asarray(values, dtype=float))
    magnitude = magnitude[np.isfinite(magnitude)]
    first = int(np.round(np.log10(threshold)))
    last = int(np.ceil(np.log10(magnitude.max()))) if magnitude.size and magnitude.max() > threshold else first
    step = max(1, -(-(last - first + 1) // most))
    decades = [10.0**k for k in range(first, last + 1, step)]
    return [-d for d in reversed(decades)] + [0.0] + decades


def draw_torques(fig: MplFigure, result: Result) -> None:
    """Both wheel torques per robot, one axes per wheel, sharing the time axis, symmetric-log."""
    axes = fig.subplots(2, 1, sharex=True)
    fig.subplots_adjust(hspace=0.12)
    t = np.asarray(result.t, dtype=float)
    tau = np.asarray(result.tau, dtype=float)
    tau = np.where(np.isfinite(tau), tau, np.nan)
    labels = _robot_labels(result)
    n = tau.shape[1]
    threshold = torque_linear_threshold(tau)
    for wheel, ax in enumerate(axes):
        for i, (color, (t_i, tau_i)) in enumerate(zip(_colors(n), _envelope(t, tau[:, :, wheel]), strict=True)):
            ax.plot(t_i, tau_i, color=color, linewidth=1.0, label=labels[i])
        ax.set_yscale("symlog", linthresh=threshold)
        ax.yaxis.set_major_locator(FixedLocator(symlog_ticks(threshold, tau[:, :, wheel])))
        ax.yaxis.set_minor_locator(NullLocator())
        ax.yaxis.set_major_formatter(FuncFormatter(power_label))
        ax.set_ylabel(rf"$\tau_{{i,{wheel + 1}}}$ [{TORQUE_UNIT}]")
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


def leader_indices(result: Result) -> np.ndarray:
    """Index of each robot's leader in the result's robot order, -1 for the reference."""
    names = [str(name) for name in result.names.tolist()]
    position = {name: i for i, name in enumerate(names)}
    return np.array([position.get(str(leader), -1) for leader in result.leaders.tolist()], dtype=int)


def draw_paths(fig: MplFigure, result: Result, *, t_max: float | None = None) -> None:
    """x-y paths of the reference and every robot, equal aspect, with the formation's shape.

    At ``SNAPSHOTS`` instants (the first and the last sample included) every robot is drawn as a
    triangle along its heading, joined to its leader by a thin grey line (the tree); the reference
    (black, dashed path, hollow triangles) is drawn on top of the robots. Starting points are marked
    with circles. ``t_max`` truncates the paths in time.
    """
    ax = fig.add_axes((0.1, 0.08, 0.66, 0.86))
    t = np.asarray(result.t, dtype=float)
    keep = np.ones(t.shape, dtype=bool) if t_max is None else t <= t_max
    if not keep.any():
        keep[:1] = True
    t = t[keep]
    ref = np.asarray(result.reference, dtype=float)[keep]
    x = np.asarray(result.x, dtype=float)[keep]
    y = np.asarray(result.y, dtype=float)[keep]
    theta = np.asarray(result.theta, dtype=float)[keep]
    n = x.shape[1]
    colors = _colors(n)

    xs = np.concatenate([ref[:, 0], x.ravel()])
    ys = np.concatenate([ref[:, 1], y.ravel()])
    finite = np.isfinite(xs) & np.isfinite(ys)
    extent = max(np.ptp(xs[finite]), np.ptp(ys[finite])) if finite.any() else 0.0
    size = 0.025 * extent if extent > 0 else 0.1

    last = x.shape[0] - 1
    instants = np.unique(np.round(np.linspace(0, last, SNAPSHOTS)).astype(int))
    labels = _robot_labels(result)
    for i, color in enumerate(colors):
        ax.plot(x[:, i], y[:, i], color=color, linewidth=1.0, alpha=0.85, label=labels[i], zorder=2)
        ax.plot(x[0, i], y[0, i], "o", color=color, markersize=4, markeredgecolor="k",
                markeredgewidth=0.4, zorder=3)  # fmt: skip

    leaders = leader_indices(result)
    leader_x = np.where(leaders[None, :] >= 0, x[:, np.maximum(leaders, 0)], ref[:, 0:1])
    leader_y = np.where(leaders[None, :] >= 0, y[:, np.maximum(leaders, 0)], ref[:, 1:2])
    links = np.stack(
        [np.stack([x[instants], y[instants]], axis=-1), np.stack([leader_x[instants], leader_y[instants]], axis=-1)],
        axis=2,
    ).reshape(-1, 2, 2)
    links = links[np.isfinite(links).all(axis=(1, 2))]
    ax.add_collection(LineCollection(links, colors=LINK_COLOR, linewidths=0.8, zorder=4))
    for i, color in enumerate(colors):
        tri = _triangles(x[instants, i], y[instants, i], theta[instants, i], size)
        ok = np.isfinite(tri).all(axis=(1, 2))
        ax.add_collection(PolyCollection(tri[ok], facecolors=[color], edgecolors="k", linewidths=0.4, zorder=5))

    ax.plot(ref[:, 0], ref[:, 1], "--", color=REFERENCE_COLOR, linewidth=1.3, label="reference", zorder=6)
    ref_tri = _triangles(ref[instants, 0], ref[instants, 1], ref[instants, 2], 1.3 * size)
    ok = np.isfinite(ref_tri).all(axis=(1, 2))
    ax.add_collection(PolyCollection(ref_tri[ok], facecolors="white", edgecolors=REFERENCE_COLOR, linewidths=1.0,
                                     zorder=7))  # fmt: skip
    for k in instants:
        if np.isfinite(ref[k, :2]).all():
            ax.annotate(f"t = {t[k]:.3g} s", (ref[k, 0], ref[k, 1]), xytext=(6, 6), textcoords="offset points",
                        fontsize="x-small", zorder=8)  # fmt: skip
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    if n <= LEGEND_MAX:
        ax.legend(fontsize="small", framealpha=0.8, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0)
    else:
        ax.legend(fontsize="small", framealpha=0.8, handles=ax.get_lines()[-1:], loc="upper left",
                  bbox_to_anchor=(1.02, 1.0), borderaxespad=0)  # fmt: skip
        mappable = ScalarMappable(norm=Normalize(1, n), cmap=colormaps["viridis"])
        fig.colorbar(mappable, cax=fig.add_axes((0.8, 0.08, 0.03, 0.7)), label="robot (index in scenario order)")


# --------------------------------------------------------------------------------------------
# Saving


Draw = Callable[[MplFigure, Result], None]


def _save(draw: Draw, result: Result, path: Path, figsize: tuple[float, float], title: str) -> None:
    """Draw one figure with fixed margins, write it as PNG (atomically) and release it."""
    fig = MplFigure(figsize=figsize, dpi=DPI)
    try:
        fig.subplots_adjust(**MARGINS)
        draw(fig, result)
        if title:
            fig.suptitle(title, fontsize="medium")
        atomic_write(
            path,
            lambda stream: fig.savefig(stream, dpi=DPI, format="png", pil_kwargs={"compress_level": PNG_COMPRESSION}),
        )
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
        lambda r: "Paths in the plane: the reference (black, dashed, hollow triangles, drawn on top) and"
        f" the robots; circles mark the starting points. At {SNAPSHOTS} instants (labelled at the"
        " reference) every robot is drawn along its heading and joined to its leader by a grey line:"
        " the formation's shape.",
    ),
    "torques": _Kind(
        draw_torques, (6.4, 4.8),
        lambda r: f"Wheel torques τ_i = B⁻¹u_i [{TORQUE_UNIT}] of every robot (top: first wheel, bottom:"
        f" second). Symmetric-log scale, linear within ±{torque_linear_threshold(r.tau):g} {TORQUE_UNIT}.",
    ),
    "parameter_errors": _Kind(
        draw_parameter_errors, WIDE,
        lambda r: "Normed parameter-estimation errors |Θ̃_i| = |Θ̂_i − Θ_i| for each robot."
        + _FLOOR_NOTE,
    ),
    "rho": _Kind(
        draw_rho, WIDE,
        lambda r: "Weights ρ_i(t) of the excitation term, eqs (11)-(12)." + _FLOOR_NOTE,
    ),
}  # fmt: skip

RUN_KINDS = ("reference_velocities", "formation_errors", "velocity_errors", "paths", "torques",
             "parameter_errors", "rho")  # fmt: skip
ADAPTIVE_ONLY = frozenset({"parameter_errors"})
DYNAMICS_ONLY = frozenset({"velocity_errors", "torques"})
"""Figures of quantities the kinematic controller does not model (η = η*, no torques)."""


def _has_content(name: str, result: Result) -> bool:
    """False for a figure that would be empty: no finite non-zero value to draw."""
    data = {"velocity_errors": result.velocity_error_norm, "torques": result.tau}.get(name)
    if data is None:
        return True
    data = np.asarray(data, dtype=float)
    return bool((np.isfinite(data) & (data != 0)).any())


def run_figures(result: Result, outdir: Path, *, kinds: Sequence[str] = RUN_KINDS) -> list[Figure]:
    """Write the PNGs of one run into ``outdir`` (created if needed); filenames are relative to it.

    ``kinds`` restricts the figures to some of ``RUN_KINDS`` (drawn in the order of ``RUN_KINDS``).
    ``parameter_errors.png`` is written only for the adaptive controller; ``velocity_errors.png`` and
    ``torques.png`` only when there is something to draw (never for the kinematic controller).
    """
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    n = len(result.names)
    figures = []
    for name in RUN_KINDS:
        if name not in kinds:
            continue
        if name in ADAPTIVE_ONLY and result.controller != "adaptive":
            continue
        if name in DYNAMICS_ONLY and (result.controller == "kinematic" or not _has_content(name, result)):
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
        _log_axis(ax)
        _settle_line(ax, result.settle_tolerance)
        ax.set_ylabel("|e_i| [m, rad]")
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
