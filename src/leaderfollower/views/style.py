"""One colour per robot, shared by the figures, the animation and the interactive report.

A robot's colour depends only on its index in the scenario file and on the number of robots, so
R2 is drawn in the same colour in every PNG, every frame of ``formation.gif`` and every plot of the
report. Up to ``LEGEND_MAX`` robots get Matplotlib's qualitative ``tab10`` colours; beyond, the
``viridis`` colormap is sampled evenly in scenario order.
"""

from __future__ import annotations

import numpy as np
from matplotlib import colormaps
from matplotlib.colors import to_hex

LEGEND_MAX = 10
"""Beyond this many robots colours run along a colormap (and figures show a colour bar)."""

REFERENCE_COLOR = "#000000"
"""The virtual reference vehicle: black, drawn hollow, in every view."""

LINK_COLOR = "#8c8c8c"
"""Leader links (a thin grey line from each follower to its leader)."""


def robot_colors(n: int) -> list[str]:
    """The colours of ``n`` robots as ``#rrggbb`` strings, in scenario order."""
    if n <= LEGEND_MAX:
        cmap = colormaps["tab10"]
        return [to_hex(cmap(i % 10)) for i in range(n)]
    cmap = colormaps["viridis"]
    return [to_hex(cmap(value)) for value in np.linspace(0.0, 1.0, n)]
