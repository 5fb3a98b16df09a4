"""The heat map of a sweep: one metric of ``summary.csv`` over two of its axes."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure as MplFigure

from leaderfollower.errors import InputError
from leaderfollower.studies.sweep import SUMMARY_COLUMNS


def _number(text: str) -> float:
    try:
        return float(text) if text != "" else np.nan
    except ValueError:
        return np.nan


def heat_map(
    header: Sequence[str], rows: Sequence[Mapping[str, str]], x: str, y: str, metric: str, out: Path, title: str = ""
) -> Path:
    """Draw ``metric`` over the values of axes ``x`` and ``y`` (averaged over any other axis)."""
    for name, what in ((x, "--x"), (y, "--y"), (metric, "--metric")):
        if name not in header:
            choices = ", ".join(h for h in header if h != "point")
            raise InputError(f"{what}: no column '{name}' in summary.csv (expected one of: {choices})")
    xs = sorted({row[x] for row in rows}, key=_sort_key)
    ys = sorted({row[y] for row in rows}, key=_sort_key)
    total = np.zeros((len(ys), len(xs)))
    count = np.zeros((len(ys), len(xs)))
    for row in rows:
        value = _number(row[metric])
        if np.isfinite(value):
            i, j = ys.index(row[y]), xs.index(row[x])
            total[i, j] += value
            count[i, j] += 1
    grid = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    others = [h for h in header if h not in (x, y, "point") and h in _axes(header)]
    fig = MplFigure(figsize=(1.2 + 1.1 * len(xs), 1.2 + 0.8 * len(ys)), layout="constrained")
    ax = fig.add_subplot()
    image = ax.imshow(np.ma.masked_invalid(grid), origin="lower", aspect="auto", cmap="viridis")
    for i in range(len(ys)):
        for j in range(len(xs)):
            text = "—" if not np.isfinite(grid[i, j]) else f"{grid[i, j]:.3g}"
            ax.text(j, i, text, ha="center", va="center", fontsize="small", color="white")
    ax.set_xticks(range(len(xs)), [_label(v) for v in xs], rotation=30 if len(xs) > 4 else 0)
    ax.set_yticks(range(len(ys)), [_label(v) for v in ys])
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    fig.colorbar(image, ax=ax, label=metric)
    note = f" (mean over {', '.join(others)})" if others else ""
    ax.set_title((title + ": " if title else "") + metric + note, fontsize="small")
    out = Path(out)
    fig.savefig(out, dpi=120)
    return out


def _axes(header: Sequence[str]) -> list[str]:
    return [h for h in header if h != "point" and h not in SUMMARY_COLUMNS]


def _sort_key(text: str) -> tuple[int, float, str]:
    value = _number(text)
    return (0, value, "") if np.isfinite(value) else (1, 0.0, text)


def _label(text: str) -> str:
    return text if len(text) <= 18 else text[:15] + "..."
