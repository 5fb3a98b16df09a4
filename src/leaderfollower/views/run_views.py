"""Everything ``run`` draws for one result: the PNG figures, ``formation.gif`` and ``report.html``.

On two cores the work is shared with a second process (:class:`~leaderfollower.views.parallel.Background`):
it draws the animation and ``CHILD_KINDS`` of the figures while this process draws the other figures
and the page, which roughly halves the wall time of a run's outputs.
"""

from __future__ import annotations

import os
from pathlib import Path

from leaderfollower.engine.results import Result
from leaderfollower.views.animation import write_run_animation
from leaderfollower.views.interactive import write_page, write_plotly_js
from leaderfollower.views.parallel import Background
from leaderfollower.views.plots import RUN_KINDS, Figure, run_figures

ANIMATION = "formation.gif"
PAGE = "report.html"
CHILD_KINDS = ("torques", "rho")
"""The figures drawn next to the animation (together about as long as the other figures and the page)."""


def _child_part(result: Result, out: Path, animation: bool) -> list[Figure]:
    figures = run_figures(result, out, kinds=CHILD_KINDS)
    if animation:
        write_run_animation(result, out / ANIMATION)
    return figures


def write_views(result: Result, out: Path, *, animation: bool = True, plotly_js: Path | None = None) -> list[Figure]:
    """Write the figures, the animation (unless not ``animation``) and the interactive page of
    ``result`` into ``out``; ``plotly_js`` is the Plotly.js file the page loads (written into ``out``
    when None). Returns the figures in :data:`~leaderfollower.views.plots.RUN_KINDS` order."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    child = Background(_child_part, result, out, animation)
    try:
        figures = run_figures(result, out, kinds=[kind for kind in RUN_KINDS if kind not in CHILD_KINDS])
        plotly_js = write_plotly_js(out) if plotly_js is None else Path(plotly_js)
        back = "../index.html" if plotly_js.resolve().parent != out.resolve() else None
        source = Path(os.path.relpath(plotly_js, out)).as_posix()
        write_page(result, out / PAGE, plotly_src=source, back=back)
    except BaseException:
        child.cancel()
        raise
    figures += child.result()
    order = {f"{kind}.png": k for k, kind in enumerate(RUN_KINDS)}
    return sorted(figures, key=lambda figure: order[figure.filename])
