"""Figures of the stall study: final errors, end slopes and the weights ρ under each law of ρ."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure as MplFigure

from leaderfollower.studies.stall import LAST, THRESHOLD, LawOutcome

LAW_COLOURS = {"leader": "tab:red", "forwarded": "tab:blue", "minimum": "tab:green"}


def _boxes(ax, outcomes: Mapping[str, LawOutcome], names: Sequence[str], values: str) -> None:
    laws = list(outcomes)
    width = 0.8 / len(laws)
    for k, mode in enumerate(laws):
        data = getattr(outcomes[mode], values)
        columns = [data[np.isfinite(data[:, i]), i] for i in range(len(names))]
        positions = np.arange(len(names)) + (k - (len(laws) - 1) / 2) * width
        parts = ax.boxplot(columns, positions=positions, widths=width * 0.9, patch_artist=True, showfliers=True,
                           flierprops={"markersize": 2})  # fmt: skip
        for box in parts["boxes"]:
            box.set_facecolor(LAW_COLOURS.get(mode, "0.5"))
            box.set_alpha(0.6)
        ax.plot([], [], color=LAW_COLOURS.get(mode, "0.5"), linewidth=6, alpha=0.6, label=f"rho_mode = {mode}")
    ax.set_xticks(range(len(names)), names)
    ax.legend(fontsize="small")
    ax.grid(True, axis="y", alpha=0.3)


def stall_figures(outcomes: Mapping[str, LawOutcome], names: Sequence[str], out: Path) -> list[Path]:
    """``stall_final_errors.png``, ``stall_end_slopes.png`` and ``stall_rho.png`` in ``out``."""
    out = Path(out)
    paths = []
    horizon = next(iter(outcomes.values())).t[-1]

    fig = MplFigure(figsize=(8, 4.5), layout="constrained")
    ax = fig.add_subplot()
    _boxes(ax, outcomes, names, "final_e")
    ax.set_yscale("log")
    ax.axhline(THRESHOLD, color="0.35", linestyle="--", linewidth=0.9)
    ax.set_ylabel(f"|e_i| at t = {horizon:g} s [m, rad]")
    ax.set_title("final formation errors over the runs, per robot and law of ρ", fontsize="small")
    paths.append(out / "stall_final_errors.png")
    fig.savefig(paths[-1], dpi=110)

    fig = MplFigure(figsize=(8, 4.5), layout="constrained")
    ax = fig.add_subplot()
    _boxes(ax, outcomes, names, "slope")
    ax.axhline(0.0, color="0.35", linewidth=0.9)
    ax.axhline(-0.5, color="0.35", linestyle=":", linewidth=0.9)
    ax.set_ylabel(f"slope of log|e_i| against log t over the last {LAST:.0%} of the run")
    ax.set_title("still converging (slope < 0) or stalled (slope ≈ 0)", fontsize="small")
    paths.append(out / "stall_end_slopes.png")
    fig.savefig(paths[-1], dpi=110)

    fig = MplFigure(figsize=(8, 2.6 * len(outcomes)), layout="constrained")
    axes = fig.subplots(len(outcomes), 1, sharex=True, squeeze=False)[:, 0]
    colours = [f"C{i}" for i in range(len(names))]
    for ax, (mode, outcome) in zip(axes, outcomes.items(), strict=True):
        low, median, high = outcome.rho_quantiles
        for i, name in enumerate(names):
            ax.fill_between(outcome.t, np.maximum(low[:, i], 1e-16), np.maximum(high[:, i], 1e-16),
                            color=colours[i], alpha=0.15, linewidth=0)  # fmt: skip
            ax.plot(outcome.t, np.maximum(median[:, i], 1e-16), color=colours[i], label=name)
        ax.set_yscale("log")
        ax.set_ylabel("ρ_i")
        ax.set_title(f"rho_mode = {mode}: median and 10-90 % of the runs", fontsize="small")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize="small", ncol=len(names))
    axes[-1].set_xlabel("t [s]")
    paths.append(out / "stall_rho.png")
    fig.savefig(paths[-1], dpi=110)
    return paths
