"""One interactive HTML page per run: a player of the formation and Plotly plots with a time cursor.

The page embeds the run's trajectories, resampled on at most ``PAGE_SAMPLES`` instants, as JSON;
a small script draws the formation on a ``<canvas>`` (play, pause, a time slider, speed) and moves
a cursor over every plot to the player's time (a click on a plot moves the player there). The plots
are drawn by Plotly.js, which :func:`write_plotly_js` writes once next to the pages
(``plotly.min.js``, from the ``plotly`` package): no page needs the network. Colours are those of
:func:`leaderfollower.views.style.robot_colors`, as in the PNG figures and the animation.
"""

from __future__ import annotations

import html
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from leaderfollower.engine.outputs import atomic_write
from leaderfollower.engine.results import Result
from leaderfollower.views.style import LINK_COLOR, REFERENCE_COLOR, robot_colors

PLOTLY_JS = "plotly.min.js"
PAGE_SAMPLES = 1000
"""Instants embedded in a page (a uniform grid over the run; the result's own samples if fewer)."""
TRAIL_SECONDS = 10.0


def _atomic_write(path: Path, text: str) -> Path:
    """Write ``text`` to ``path``: complete or absent, never through a symlink (engine.outputs)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, text.encode("utf-8"))


def write_plotly_js(folder: str | os.PathLike[str]) -> Path:
    """Write Plotly.js (the version of the installed ``plotly`` package) as ``folder/plotly.min.js``,
    unless the same file is already there."""
    from plotly.offline import get_plotlyjs  # noqa: PLC0415

    # written even when the same file is there: every file of a command is its own, in its manifest
    return _atomic_write(Path(folder) / PLOTLY_JS, get_plotlyjs())


def _grid(t: np.ndarray) -> np.ndarray:
    finite = t[np.isfinite(t)]
    if finite.size <= PAGE_SAMPLES or finite.size < 2:
        return finite
    return np.linspace(finite[0], finite[-1], PAGE_SAMPLES)


def _resample(t: np.ndarray, values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Each column of ``values`` (T, M) at the instants ``grid`` (linear interpolation), (K, M)."""
    values = np.asarray(values, dtype=float).reshape(t.size, -1)
    if grid.size == t.size and np.array_equal(grid, t):
        return values
    return np.stack([np.interp(grid, t, values[:, j]) for j in range(values.shape[1])], axis=1)


class _Numbers:
    """A JSON fragment of numbers with 5 significant digits; NaN and infinities become ``null``."""

    def __init__(self, values: np.ndarray) -> None:
        self.values = np.asarray(values, dtype=float)

    def json(self) -> str:
        text = np.char.mod("%.5g", self.values)
        text = np.where(np.isfinite(self.values), text, "null")
        if self.values.ndim == 1:
            return "[" + ",".join(text.tolist()) + "]"
        return "[" + ",".join("[" + ",".join(row) + "]" for row in text.tolist()) + "]"


def _dumps(value: Any) -> str:
    """JSON with :class:`_Numbers` spliced in as written (fast for long float arrays)."""
    if isinstance(value, _Numbers):
        return value.json()
    if isinstance(value, dict):
        return "{" + ",".join(json.dumps(str(k)) + ":" + _dumps(v) for k, v in value.items()) + "}"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_dumps(v) for v in value) + "]"
    return json.dumps(value, allow_nan=False)


def _positive(values: np.ndarray) -> np.ndarray:
    """For a logarithmic plot: non-positive and non-finite values become gaps."""
    values = np.asarray(values, dtype=float)
    return np.where(np.isfinite(values) & (values > 0), values, np.nan)


def page_data(result: Result) -> dict[str, Any]:
    """What a page embeds: names, colours, the tree, resampled poses and the plots' series."""
    from leaderfollower.views.animation import Formation  # noqa: PLC0415
    from leaderfollower.views.plots import leader_indices  # noqa: PLC0415

    t = np.asarray(result.t, dtype=float)
    keep = np.isfinite(t)
    grid = _grid(t)
    n = len(result.names)

    def series(values: np.ndarray) -> _Numbers:
        return _Numbers(_resample(t[keep], np.asarray(values, dtype=float)[keep], grid).T)

    formation = Formation.of(result)
    names = [str(name) for name in result.names.tolist()]
    pairs = [f"{leader} → {name}" for leader, name in zip(result.leaders.tolist(), names, strict=True)]
    plots: list[dict[str, Any]] = [
        {"id": "plot-e", "title": "formation errors |e<sub>i</sub>|", "ylabel": "|e<sub>i</sub>| [m, rad]",
         "log": True, "labels": pairs, "series": series(_positive(result.error_norm))},
    ]  # fmt: skip
    if result.controller != "kinematic":
        plots.append({"id": "plot-eta", "title": "velocity errors |η̃<sub>i</sub>|",
                      "ylabel": "|η̃<sub>i</sub>| [m/s, rad/s]", "log": True, "labels": pairs,
                      "series": series(_positive(result.velocity_error_norm))})  # fmt: skip
    plots += [
        {"id": "plot-v", "title": "linear velocities v<sub>i</sub>", "ylabel": "v<sub>i</sub> [m/s]", "log": False,
         "labels": names, "series": series(result.v)},
        {"id": "plot-omega", "title": "angular velocities ω<sub>i</sub>", "ylabel": "ω<sub>i</sub> [rad/s]",
         "log": False, "labels": names, "series": series(result.omega)},
    ]  # fmt: skip
    if result.controller != "kinematic":
        plots.append({"id": "plot-tau", "title": "wheel torques |τ<sub>i</sub>|", "ylabel": "|τ<sub>i</sub>| [N m]",
                      "log": True, "labels": names, "series": series(_positive(result.torque_norm))})  # fmt: skip
    plots.append({"id": "plot-rho", "title": "weights ρ<sub>i</sub>, eqs (11)-(12)",
                  "ylabel": "ρ<sub>i</sub> [dimensionless]", "log": True, "labels": names,
                  "series": series(_positive(result.rho))})  # fmt: skip
    if result.controller == "adaptive":
        plots.append({"id": "plot-theta", "title": "parameter errors |Θ̃<sub>i</sub>|",
                      "ylabel": "|Θ̃<sub>i</sub>| [SI]", "log": True, "labels": names,
                      "series": series(_positive(result.parameter_error_norm))})  # fmt: skip
    return {
        "scenario": result.scenario_name,
        "controller": result.controller,
        "names": names,
        "leaders": [int(i) for i in leader_indices(result)],
        "colors": robot_colors(n),
        "referenceColor": REFERENCE_COLOR,
        "linkColor": LINK_COLOR,
        "offsets": _Numbers(formation.offsets),
        "bounds": _Numbers(np.array(formation.bounds())),
        "trail": TRAIL_SECONDS,
        "t": _Numbers(grid),
        "x": series(result.x),
        "y": series(result.y),
        "theta": series(formation.theta),
        "ref": _Numbers(_resample(t[keep], np.asarray(result.reference, dtype=float)[keep, :3], grid).T),
        "maxError": _Numbers(_resample(t[keep], formation.error[keep, None], grid)[:, 0]),
        "plots": plots,
    }


_CSS = """
body { font-family: system-ui, sans-serif; max-width: 1200px; margin: 1.5em auto; padding: 0 1em; color: #222; }
h1 { font-size: 1.4em; margin-bottom: 0.2em; } .facts { color: #444; margin-top: 0; }
.player { display: flex; flex-wrap: wrap; gap: 1em; align-items: flex-start; }
#lf-canvas { width: min(560px, 92vw); height: min(560px, 92vw); border: 1px solid #ccc; background: #fff; }
.controls { display: flex; flex-direction: column; gap: 0.6em; flex: 1; min-width: 260px; max-width: 480px; }
.controls input[type=range] { width: 100%; } .controls button { font-size: 1em; padding: 0.3em 1em; }
#lf-time { font-family: monospace; }
.legend span { display: inline-block; margin-right: 0.8em; } .legend i { display: inline-block; width: 0.9em;
  height: 0.9em; margin-right: 0.3em; vertical-align: -0.1em; border: 1px solid #333; }
.plots { display: grid; grid-template-columns: repeat(auto-fit, minmax(520px, 1fr)); gap: 0.5em; margin-top: 1em; }
.lf-plot { height: 340px; border: 1px solid #eee; }
"""

_SCRIPT = r"""
(function () {
  'use strict';
  var D = JSON.parse(document.getElementById('lf-data').textContent);
  var K = D.t.length, N = D.names.length;
  var canvas = document.getElementById('lf-canvas'), ctx = canvas.getContext('2d');
  var slider = document.getElementById('lf-slider'), button = document.getElementById('lf-play');
  var speed = document.getElementById('lf-speed'), stamp = document.getElementById('lf-time');
  var k = 0, playing = false, clock = null, simTime = D.t[0], lastCursor = 0;
  var b = D.bounds, span = Math.max(b[1] - b[0], b[3] - b[2]);
  slider.max = String(K - 1);

  function px(x) { return (x - b[0]) / span * canvas.width; }
  function py(y) { return canvas.height - (y - b[2]) / span * canvas.height; }
  function ok(v) { return v !== null && isFinite(v); }

  function triangle(x, y, th, size, fill, stroke, width) {
    if (!ok(x) || !ok(y) || !ok(th)) return;
    var c = Math.cos(th), s = Math.sin(th), h = 0.4 * size, bx = x - 0.6 * size * c, by = y - 0.6 * size * s;
    ctx.beginPath();
    ctx.moveTo(px(x + size * c), py(y + size * s));
    ctx.lineTo(px(bx - h * s), py(by + h * c));
    ctx.lineTo(px(bx + h * s), py(by - h * c));
    ctx.closePath();
    if (fill) { ctx.fillStyle = fill; ctx.fill(); }
    ctx.lineWidth = width; ctx.strokeStyle = stroke; ctx.stroke();
  }

  function polyline(xs, ys, from, to, color, width, dash) {
    ctx.beginPath(); ctx.setLineDash(dash || []); ctx.strokeStyle = color; ctx.lineWidth = width;
    var pen = false;
    for (var j = from; j <= to; j++) {
      if (!ok(xs[j]) || !ok(ys[j])) { pen = false; continue; }
      if (pen) ctx.lineTo(px(xs[j]), py(ys[j])); else ctx.moveTo(px(xs[j]), py(ys[j]));
      pen = true;
    }
    ctx.stroke(); ctx.setLineDash([]);
  }

  function grid() {
    var step = Math.pow(10, Math.floor(Math.log10(span / 4)));
    if (span / step > 12) step *= 2;
    if (span / step > 12) step *= 2.5;
    ctx.strokeStyle = '#e6e6e6'; ctx.lineWidth = 1; ctx.fillStyle = '#888';
    ctx.font = Math.round(canvas.width / 50) + 'px sans-serif';
    for (var g = Math.ceil(b[0] / step) * step; g <= b[0] + span; g += step) {
      ctx.beginPath(); ctx.moveTo(px(g), 0); ctx.lineTo(px(g), canvas.height); ctx.stroke();
      ctx.fillText(+g.toFixed(6) + ' m', px(g) + 2, canvas.height - 4);
    }
    for (g = Math.ceil(b[2] / step) * step; g <= b[2] + span; g += step) {
      ctx.beginPath(); ctx.moveTo(0, py(g)); ctx.lineTo(canvas.width, py(g)); ctx.stroke();
      ctx.fillText(+g.toFixed(6) + ' m', 2, py(g) - 2);
    }
  }

  function draw() {
    var t = D.t[k], lw = canvas.width / 400, size = 0.022 * span;
    ctx.fillStyle = '#fff'; ctx.fillRect(0, 0, canvas.width, canvas.height);
    grid();
    var j0 = k;
    while (j0 > 0 && D.t[j0 - 1] >= t - D.trail) j0--;
    polyline(D.ref[0], D.ref[1], j0, k, D.referenceColor, 1.2 * lw, [6 * lw, 4 * lw]);
    for (var i = 0; i < N; i++) polyline(D.x[i], D.y[i], j0, k, D.colors[i], 1.6 * lw);
    for (i = 0; i < N; i++) {
      var l = D.leaders[i], lx = l < 0 ? D.ref[0][k] : D.x[l][k], ly = l < 0 ? D.ref[1][k] : D.y[l][k];
      if (!ok(lx) || !ok(ly) || !ok(D.x[i][k]) || !ok(D.y[i][k])) continue;
      ctx.beginPath(); ctx.strokeStyle = D.linkColor; ctx.lineWidth = lw;
      ctx.moveTo(px(D.x[i][k]), py(D.y[i][k])); ctx.lineTo(px(lx), py(ly)); ctx.stroke();
      ctx.beginPath(); ctx.strokeStyle = D.colors[i]; ctx.lineWidth = 1.5 * lw;
      ctx.arc(px(lx - D.offsets[i][0]), py(ly - D.offsets[i][1]), 0.6 * size / span * canvas.width, 0, 2 * Math.PI);
      ctx.stroke();
    }
    for (i = 0; i < N; i++) triangle(D.x[i][k], D.y[i][k], D.theta[i][k], size, D.colors[i], '#000', 0.6 * lw);
    triangle(D.ref[0][k], D.ref[1][k], D.ref[2][k], 1.2 * size, null, D.referenceColor, 1.5 * lw);
    var e = D.maxError[k];
    stamp.textContent = 't = ' + t.toFixed(2) + ' s   max |e_i| = ' + (ok(e) ? e.toExponential(2) : '—');
  }

  function plots() { return document.querySelectorAll('.lf-plot'); }

  function moveCursors(force) {
    var now = performance.now();
    if (!force && now - lastCursor < 120) return;
    lastCursor = now;
    var t = D.t[k];
    plots().forEach(function (div) {
      if (div.layout) Plotly.relayout(div, {'shapes[0].x0': t, 'shapes[0].x1': t});
    });
  }

  function setIndex(j, force) {
    k = Math.max(0, Math.min(K - 1, j));
    slider.value = String(k);
    simTime = D.t[k];
    draw();
    moveCursors(force);
  }

  function indexOf(time) {
    var lo = 0, hi = K - 1;
    while (lo < hi) { var mid = (lo + hi + 1) >> 1; if (D.t[mid] <= time) lo = mid; else hi = mid - 1; }
    return lo;
  }

  function tick(now) {
    if (!playing) return;
    if (clock !== null) simTime += (now - clock) / 1000 * parseFloat(speed.value);
    clock = now;
    if (simTime >= D.t[K - 1]) { setIndex(K - 1, true); stop(); return; }
    var j = indexOf(simTime), keep = simTime;
    setIndex(j, false); simTime = keep;
    requestAnimationFrame(tick);
  }

  function start() {
    if (k >= K - 1) setIndex(0, true);
    playing = true; clock = null; button.textContent = 'Pause'; requestAnimationFrame(tick);
  }
  function stop() { playing = false; button.textContent = 'Play'; moveCursors(true); }

  button.addEventListener('click', function () { if (playing) stop(); else start(); });
  slider.addEventListener('input', function () { setIndex(parseInt(slider.value, 10), true); });

  function resize() {
    var scale = window.devicePixelRatio || 1, css = canvas.clientWidth;
    canvas.width = Math.round(css * scale); canvas.height = Math.round(css * scale);
    draw();
  }
  window.addEventListener('resize', resize);

  D.plots.forEach(function (spec) {
    var div = document.getElementById(spec.id);
    var traces = spec.series.map(function (ys, i) {
      return {x: D.t, y: ys, name: spec.labels[i], mode: 'lines', line: {color: D.colors[i], width: 1.5},
              hovertemplate: '%{y:.3e}<extra>' + spec.labels[i] + '</extra>'};
    });
    var layout = {
      title: {text: spec.title, font: {size: 14}}, margin: {l: 70, r: 20, t: 40, b: 80},
      xaxis: {title: {text: 't [s]'}}, hovermode: 'x',
      yaxis: {title: {text: spec.ylabel}, type: spec.log ? 'log' : 'linear', exponentformat: 'power'},
      shapes: [{type: 'line', xref: 'x', yref: 'paper', x0: D.t[0], x1: D.t[0], y0: 0, y1: 1,
                line: {color: '#444', width: 1.5, dash: 'dot'}}],
      legend: {orientation: 'h', y: -0.3}, showlegend: N <= 10
    };
    Plotly.newPlot(div, traces, layout, {responsive: true, displaylogo: false});
    div.on('plotly_click', function (event) {
      if (event.points && event.points.length) setIndex(indexOf(event.points[0].x), true);
    });
  });
  resize();
  setIndex(0, true);
  document.body.setAttribute('data-ready', 'true');
})();
"""


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def render_page(result: Result, *, plotly_src: str = PLOTLY_JS, back: str | None = None) -> str:
    """The HTML text of one run's interactive page (see :func:`write_page`)."""
    content = page_data(result)
    data = _dumps(content).replace("</", "<\\/")
    names = [str(name) for name in result.names.tolist()]
    legend = "".join(f'<span><i style="background:{c}"></i>{_e(name)}</span>'
                     for name, c in zip(names, robot_colors(len(names)), strict=True))  # fmt: skip
    legend += f'<span><i style="background:#fff;border-color:{REFERENCE_COLOR}"></i>reference (hollow)</span>'
    plots = "".join(f'<div class="lf-plot" id="{spec["id"]}"></div>' for spec in content["plots"])
    back_link = f'<p><a href="{_e(back)}">← all scenarios</a></p>' if back else ""
    status = result.status + (f": {result.message}" if result.message else "")
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        '<link rel="icon" href="data:,">\n'
        f"<title>{_e(result.scenario_name)}: formation player</title>\n<style>{_CSS}</style>\n"
        f'<script src="{_e(plotly_src)}"></script>\n</head>\n<body>\n{back_link}'
        f"<h1>{_e(result.scenario_name)}</h1>\n"
        f'<p class="facts">{_e(result.controller)} controller · {len(names)} robots · status {_e(status)}</p>\n'
        '<div class="player">\n<canvas id="lf-canvas" width="560" height="560"></canvas>\n<div class="controls">\n'
        '<button id="lf-play" type="button">Play</button>\n'
        '<label>time <input id="lf-slider" type="range" min="0" max="0" step="1" value="0"></label>\n'
        '<span id="lf-time"></span>\n'
        '<label>speed <select id="lf-speed"><option value="1">1× (real time)</option><option value="2">2×</option>'
        '<option value="5" selected>5×</option><option value="10">10×</option><option value="20">20×</option>'
        "</select></label>\n"
        f'<div class="legend">{legend}</div>\n'
        "<p>Each robot is a triangle along its heading, with its trail of the last "
        f"{TRAIL_SECONDS:g} s, a grey line to its leader and a hollow circle where it should be (its leader's "
        "position minus its offset). Click a plot to move the player to that time.</p>\n"
        "</div>\n</div>\n"
        f'<div class="plots">{plots}</div>\n'
        f'<script type="application/json" id="lf-data">{data}</script>\n'
        f"<script>{_SCRIPT}</script>\n</body>\n</html>\n"
    )


def write_page(
    result: Result, path: str | os.PathLike[str], *, plotly_src: str = PLOTLY_JS, back: str | None = None
) -> Path:
    """Write the interactive page of ``result`` to ``path`` (atomically).

    ``plotly_src`` is the address of ``plotly.min.js`` relative to the page (write it with
    :func:`write_plotly_js`); ``back`` an optional link to the index page.
    """
    return _atomic_write(Path(path), render_page(result, plotly_src=plotly_src, back=back))
