"""A static HTML index of the figures and run summaries, and the same summaries as terminal text.

The summaries are the dicts of :meth:`leaderfollower.engine.results.Result.summary`. All text placed in
the page is escaped (scenario names and messages come from users); the page needs no external CSS
or JavaScript. The index has a table of contents and one section per scenario: what the paper
claims and what this run shows (``SCENARIO_NOTES``, for the bundled scenarios), the summary table,
a link to the scenario's interactive page (``<name>/report.html``, see
:mod:`leaderfollower.views.interactive`), its animation and its figures.
"""

from __future__ import annotations

import html
import math
import os
import unicodedata
from collections.abc import Mapping, Sequence
from pathlib import Path, PurePosixPath
from typing import Any
from urllib.parse import quote

from leaderfollower.engine.outputs import atomic_write
from leaderfollower.views.plots import Figure

DEFAULT_TITLE = "leaderfollower: reproduction of Maghenem, Loría & Panteley"
MODEL_DOC = Path(__file__).resolve().parents[3] / "docs" / "model.md"
"""``docs/model.md`` of the repository checkout this package runs from (absent when installed)."""
PAGE = "report.html"
ANIMATION = "formation.gif"

SCENARIO_NOTES: dict[str, dict[str, str]] = {
    "paper-pe-dynamic": {
        "paper": "With a persistently exciting reference and known parameters, control law (22) makes every"
        " formation error converge exponentially (Figs 2-4).",
        "run": "Every |e_i| is below 1e-6 at 100 s.",
    },
    "paper-pe-adaptive": {
        "paper": "With unknown parameters, the adaptive law (24)-(25) makes the formation errors converge,"
        " and the persistently exciting reference makes the parameter estimates converge too (Fig. 5).",
        "run": "Every |e_i| is below 1e-3 at 100 s, but R1's |Θ̃| is still ≈ 0.06 (0.085 of its initial value;"
        " R2-R4 ≈ 0.001): R1 sees only the reference's excitation, while the followers also see their"
        " leaders' transients.",
    },
    "paper-vanishing-dynamic": {
        "paper": "With a vanishing reference (v_r, ω_r → 0, not persistently exciting) the formation errors"
        " still converge (Figs 6-7).",
        "run": "The followers stall at ≈ 5e-3 to 1e-2: their weight ρ collapses to ~1e-10 within 10 s, because"
        " their leaders' fast catch-up makes ∫F(η_l) large, and with it the excitation term of (10b)."
        " R1's ρ stays near 0.76 (its ∫F is finite).",
    },
    "paper-vanishing-adaptive": {
        "paper": "The adaptive law keeps the formation errors converging under a vanishing reference.",
        "run": "As with known parameters, the followers stall at ≈ 5e-3 to 1e-2: their ρ collapses to ~1e-10"
        " within 10 s (their leaders' catch-up makes ∫F(η_l) large), while R1's stays near 0.76.",
    },
    "setpoint": {
        "paper": "The same controller stabilises the formation around a reference at rest (a set-point).",
        "run": "Convergence is polynomial-like, not exponential: R1 is still at ≈ 0.11 at the end of the horizon.",
    },
    "stall-leader": {
        "paper": "Behind a vanishing reference every formation error converges, for any initial condition.",
        "run": "The worst of 200 random initial conditions of the stall study (docs/stall.md), under the paper's"
        " law of ρ: R3 and R4 are still 0.32 and 0.43 from their places at 300 s, their errors no longer"
        " decreasing (their ρ ≈ 2e-4, R2's 5e-3).",
    },
    "stall-forwarded": {
        "paper": "Not in the paper: ρ driven by the reference's velocity, forwarded by every leader"
        ' ([excitation] rho_mode = "forwarded").',
        "run": "The same initial poses as stall-leader: every |e_i| is below 3.3e-3 at 300 s and still decreasing;"
        " every ρ stays at R1's 0.757.",
    },
}
"""What the paper claims and what a run of each bundled scenario shows, as shown on the index page."""
MISSING = "—"
"""Shown for a value that is ``None``: a robot that never settled, or a non-finite number."""

_CSS = """
body { font-family: system-ui, sans-serif; max-width: 1100px; margin: 2em auto; padding: 0 1em;
       color: #222; line-height: 1.4; }
h1 { font-size: 1.6em; } h2 { font-size: 1.25em; margin-top: 2em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.5em 0 1em; font-size: 0.92em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; }
th { background: #f2f2f2; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
.status-finished { color: #1a7f37; } .status-diverged, .status-failed { color: #b42318; }
.solver { font-size: 0.85em; color: #555; }
figure { margin: 1.5em 0; } figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
.note { background: #f6f8fa; border-left: 4px solid #8c8c8c; padding: 0.4em 0.8em; }
nav.toc ul { columns: 2; } .links { font-weight: 600; }
.gallery { display: grid; grid-template-columns: repeat(auto-fill, minmax(440px, 1fr)); gap: 0 1em; }
.gallery figure { margin: 0.8em 0; }
figcaption { font-size: 0.9em; color: #333; margin-top: 0.3em; }
.missing { color: #b42318; }
"""


def _fmt(value: Any) -> str:
    """3 significant digits for numbers, ``—`` for None or non-finite, ``str`` otherwise."""
    if value is None:
        return MISSING
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, (int, float)):
        if not math.isfinite(value):
            return MISSING
        return f"{value:.3g}"
    return str(value)


def _fmt_stat(value: Any) -> str:
    """Solver statistics: integers in full, floats with 3 significant digits."""
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    return _fmt(value)


def _is_adaptive(summary: Mapping[str, Any]) -> bool:
    return summary.get("controller") == "adaptive"


def _columns(summary: Mapping[str, Any]) -> list[tuple[str, str, bool]]:
    """(header, key, numeric) of the per-robot table; final |Θ̃| only for the adaptive controller."""
    columns = [
        ("robot", "name", False),
        ("leader", "leader", False),
        ("final |e|", "final_e", True),
        ("final |η̃|", "final_eta_tilde", True),
    ]
    if _is_adaptive(summary):
        columns.append(("final |Θ̃|", "final_theta_tilde", True))
    columns += [("peak |τ|", "peak_tau", True), ("settle time [s]", "settle_time", True)]
    return columns


def _rows(summary: Mapping[str, Any]) -> tuple[list[str], list[list[str]], list[bool]]:
    columns = _columns(summary)
    headers = [header for header, _, _ in columns]
    numeric = [num for _, _, num in columns]
    rows = [
        [_fmt(robot.get(key)) if num else str(robot.get(key, "")) for _, key, num in columns]
        for robot in summary.get("robots", [])
    ]
    return headers, rows, numeric


# --------------------------------------------------------------------------------------------
# Terminal


def _width(text: str) -> int:
    """Display width, not counting combining characters (the tilde of ``η̃``)."""
    return sum(0 if unicodedata.combining(ch) else 1 for ch in text)


def _pad(text: str, width: int, right: bool) -> str:
    fill = " " * (width - _width(text))
    return fill + text if right else text + fill


def format_summary_table(summary: Mapping[str, Any]) -> str:
    """The per-robot table of a :meth:`Result.summary` as plain text: a header, a rule, one row per
    robot (``—`` for a robot that never settled). No trailing newline."""
    headers, rows, numeric = _rows(summary)
    widths = [max([_width(h)] + [_width(row[j]) for row in rows]) for j, h in enumerate(headers)]
    lines = ["  ".join(_pad(h, w, num) for h, w, num in zip(headers, widths, numeric, strict=True)).rstrip()]
    lines.append("  ".join("-" * w for w in widths))
    for row in rows:
        lines.append("  ".join(_pad(c, w, num) for c, w, num in zip(row, widths, numeric, strict=True)).rstrip())
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# HTML


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _relative(outdir: Path, filename: str) -> str:
    """``filename`` as a POSIX path relative to ``outdir`` (absolute paths are made relative)."""
    path = Path(filename)
    if path.is_absolute():
        path = Path(os.path.relpath(path, outdir))
    return PurePosixPath(*path.parts).as_posix()


def _summary_html(key: str, summary: Mapping[str, Any]) -> str:
    status = str(summary.get("status", ""))
    parts = [f'<section class="run">\n<h2>{_e(key)}</h2>']
    facts = [
        f"scenario <strong>{_e(summary.get('scenario', key))}</strong>",
        f"controller <strong>{_e(summary.get('controller', ''))}</strong>",
        f'status <strong class="status-{_e(status)}">{_e(status)}</strong>',
        f"t<sub>final</sub> = {_e(_fmt(summary.get('t_final')))} s",
        f"settled: |e| &lt; {_e(_fmt(summary.get('settle_tolerance')))}",
    ]
    parts.append("<p>" + " · ".join(facts) + "</p>")
    if summary.get("message"):
        parts.append(f'<p class="message">{_e(summary["message"])}</p>')
    headers, rows, numeric = _rows(summary)
    table = ["<table>", "<thead><tr>" + "".join(f"<th>{_e(h)}</th>" for h in headers) + "</tr></thead>",
             "<tbody>"]  # fmt: skip
    for row in rows:
        cells = "".join(
            f'<td class="num">{_e(c)}</td>' if num else f"<td>{_e(c)}</td>" for c, num in zip(row, numeric, strict=True)
        )
        table.append(f"<tr>{cells}</tr>")
    table += ["</tbody>", "</table>"]
    parts.append("\n".join(table))
    physics = summary.get("physics")
    if physics:
        worst = max((row.get("max_rolling_violation") or 0.0 for row in physics.get("robots", [])), default=0.0)
        slip = "wheels slipped" if physics.get("slipped") else "no slip"
        facts = [
            f"physics: MuJoCo {_e(physics.get('version', ''))}",
            f"time step {_e(_fmt(physics.get('timestep')))} s",
            f"{slip} (worst rolling violation {_e(_fmt(worst))} m/s, "
            f"threshold {_e(_fmt(physics.get('slip_threshold')))})",
        ]
        ideal = physics.get("ideal")
        if ideal:
            far = max((row.get("max_distance") or 0.0 for row in ideal.get("robots", [])), default=0.0)
            facts.append(f"largest distance to the ideal model's run {_e(_fmt(far))} m")
        parts.append('<p class="solver">' + " · ".join(facts) + "</p>")
    solver = summary.get("solver") or {}
    if solver:
        stats = ", ".join(f"{_e(k)} = {_e(_fmt_stat(v))}" for k, v in solver.items())
        parts.append(f'<p class="solver">solver: {stats}</p>')
    parts.append("</section>")
    return "\n".join(parts)


def _figure_html(outdir: Path, figure: Figure) -> str:
    relative = _relative(outdir, figure.filename)
    caption = f"<figcaption>{_e(figure.caption)}</figcaption>"
    if not (outdir / relative).is_file():
        return (f"<figure>\n<p class=\"missing\">missing figure file: {_e(relative)}</p>\n"
                f"{caption}\n</figure>")  # fmt: skip
    src = _e(quote(relative))
    alt = _e(figure.caption)
    return f'<figure>\n<img src="{src}" alt="{alt}" loading="lazy">\n{caption}\n</figure>'


def _model_doc(outdir: Path) -> str:
    """A link to ``docs/model.md`` of the checkout when it exists, else its name in plain text."""
    if MODEL_DOC.is_file():
        href = _e(quote(PurePosixPath(*Path(os.path.relpath(MODEL_DOC, outdir.resolve())).parts).as_posix()))
        return f'<a href="{href}">docs/model.md</a>'
    return "docs/model.md in the leaderfollower repository"


def _note_html(outdir: Path, summary: Mapping[str, Any]) -> str:
    note = SCENARIO_NOTES.get(str(summary.get("scenario", "")))
    if not note:
        return ""
    finals = [robot.get("final_e") for robot in summary.get("robots", []) if robot.get("final_e") is not None]
    measured = f" Measured here: largest final |e_i| = {_fmt(max(finals))}." if finals else ""
    return (
        f'<p class="note"><strong>Paper:</strong> {_e(note["paper"])}<br>'
        f"<strong>This run:</strong> {_e(note['run'] + measured)} Why: {_model_doc(outdir)}.</p>"
    )


def _run_section(outdir: Path, number: int, key: str, summary: Mapping[str, Any], figures: Sequence[Figure]) -> str:
    """One scenario: note, table, links to its page and animation, then its figures."""
    table = _summary_html(key, summary)
    head, _, tail = table.partition("</h2>")
    parts = [head.replace('<section class="run">', f'<section class="run" id="run-{number}">', 1) + "</h2>"]
    parts.append(_note_html(outdir, summary))
    links = []
    if (outdir / key / PAGE).is_file():
        links.append(f'<a href="{_e(quote(f"{key}/{PAGE}"))}">interactive page: player and plots</a>')
    if (outdir / key / ANIMATION).is_file():
        links.append(f'<a href="{_e(quote(f"{key}/{ANIMATION}"))}">animation (GIF)</a>')
    if links:
        parts.append('<p class="links">' + " · ".join(links) + "</p>")
    parts.append(tail.rsplit("</section>", 1)[0])
    if figures:
        parts.append('<div class="gallery">')
        parts += [_figure_html(outdir, figure) for figure in figures]
        parts.append("</div>")
    parts.append("</section>")
    return "\n".join(part for part in parts if part)


def render_index(
    outdir: Path,
    figures: Sequence[Figure],
    summaries: Mapping[str, Mapping[str, Any]],
    title: str = DEFAULT_TITLE,
    *,
    intro: str = "",
    links: Sequence[tuple[str, str]] = (),
) -> str:
    """The HTML text of :func:`write_index` (image paths are checked against ``outdir``); ``intro``
    is a paragraph of plain text under the title, ``links`` ``(href, text)`` pairs of other pages.

    A figure whose file name starts with ``<key>/`` (a key of ``summaries``) is shown in that
    scenario's section, under its table; the others (the paper's figures) in a section of their own.
    """
    outdir = Path(outdir)
    keys = list(summaries)
    own: dict[str, list[Figure]] = {key: [] for key in keys}
    others = []
    for figure in figures:
        folder = PurePosixPath(_relative(outdir, figure.filename)).parts[0]
        (own[folder] if folder in own and len(PurePosixPath(figure.filename).parts) > 1 else others).append(figure)
    body = [f"<h1>{_e(title)}</h1>"]
    if intro:
        body.append(f'<p class="note">{_e(intro)}</p>')
    if links:
        body.append(
            '<p class="links">' + " · ".join(f'<a href="{_e(href)}">{_e(text)}</a>' for href, text in links) + "</p>"
        )
    toc = [f'<li><a href="#run-{n}">{_e(key)}</a></li>' for n, key in enumerate(keys, start=1)]
    toc += [f'<li><a href="{_e(href)}">{_e(text)}</a></li>' for href, text in links]
    if others:
        toc.append('<li><a href="#figures">Figures</a></li>')
    if len(toc) > 1:
        body.append('<nav class="toc">\n<h2>Contents</h2>\n<ul>\n' + "\n".join(toc) + "\n</ul>\n</nav>")
    body += [_run_section(outdir, n, key, summaries[key], own[key]) for n, key in enumerate(keys, start=1)]
    if others:
        body.append('<section class="figures" id="figures">\n<h2>Figures</h2>')
        body += [_figure_html(outdir, figure) for figure in others]
        body.append("</section>")
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f'<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        f"<title>{_e(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
        + "\n".join(body)
        + "\n</body>\n</html>\n"
    )


def write_index(
    outdir: Path,
    figures: Sequence[Figure],
    summaries: Mapping[str, Mapping[str, Any]],
    title: str = DEFAULT_TITLE,
    *,
    intro: str = "",
    links: Sequence[tuple[str, str]] = (),
) -> Path:
    """Write ``outdir/index.html`` atomically and return its path.

    ``figures[k].filename`` is taken relative to ``outdir`` (subfolders allowed; an absolute path is
    made relative); a figure whose file does not exist is listed as missing instead of as an image.
    ``summaries`` maps a heading (normally the scenario name) to a :meth:`Result.summary` dict.
    """
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    text = render_index(outdir, figures, summaries, title, intro=intro, links=links)
    return atomic_write(outdir / "index.html", text.encode("utf-8"))
