"""The figures a researcher puts in a paper, and the index page: scales, units, snapshots, colours."""

from __future__ import annotations

import re

import numpy as np
import pytest
from matplotlib.collections import LineCollection
from matplotlib.colors import to_hex
from matplotlib.figure import Figure as MplFigure
from test_plots import make_result, paper_results

from leaderfollower.views import plots, report
from leaderfollower.views.animation import Formation, FrameDrawer
from leaderfollower.views.interactive import page_data
from leaderfollower.views.plots import paper_figures, run_figures
from leaderfollower.views.report import SCENARIO_NOTES, write_index
from leaderfollower.views.style import robot_colors


def drawn(draw, result) -> MplFigure:
    figure = MplFigure(figsize=plots.WIDE, dpi=50)
    draw(figure, result)
    return figure


def data_axes(figure: MplFigure) -> list:
    return [ax for ax in figure.axes if ax.get_lines()]


def test_torques_use_a_symmetric_log_scale_with_units_and_keep_the_steady_part_readable():
    result = make_result("dynamic")
    result.tau[0] = [7.6e3, -7.6e3]  # a start-up spike as in the paper's adaptive run
    figure = drawn(plots.draw_torques, result)
    axes = data_axes(figure)
    assert len(axes) == 2
    median = np.median(np.abs(result.tau[result.tau != 0]))
    for ax in axes:
        assert ax.get_yscale() == "symlog"
        assert "[N m]" in ax.get_ylabel()
        threshold = ax.yaxis.get_transform().linthresh
        assert median <= threshold <= 10 * median  # the steady torques are drawn in the linear band


@pytest.mark.parametrize(
    ("draw", "unit"),
    [
        (plots.draw_formation_errors, "[m, rad]"),
        (plots.draw_velocity_errors, "[m/s, rad/s]"),
        (plots.draw_parameter_errors, "[SI"),
        (plots.draw_rho, "[dimensionless]"),
    ],
)
def test_quantities_spanning_decades_are_logarithmic_with_units(draw, unit):
    figure = drawn(draw, make_result("adaptive"))
    (ax,) = data_axes(figure)
    assert ax.get_yscale() == "log"
    assert unit in ax.get_ylabel() and ax.get_xlabel() == "t [s]"


def test_every_axis_of_every_run_figure_has_a_unit(tmp_path):
    result = make_result("adaptive")
    for name in plots.RUN_KINDS:
        figure = drawn(plots.KINDS[name].draw, result)
        for ax in data_axes(figure):
            for label in (ax.get_xlabel(), ax.get_ylabel()):
                if label:
                    assert re.search(r"\[[^\]]+\]", label), (name, label)
            assert ax.get_ylabel(), name


def test_the_path_plot_shows_the_formation_at_snapshots_with_the_reference_on_top():
    result = make_result("dynamic", n=4)
    figure = MplFigure(figsize=plots.SQUARE, dpi=50)
    plots.draw_paths(figure, result)
    ax = figure.axes[0]
    (links,) = [c for c in ax.collections if isinstance(c, LineCollection)]
    segments = links.get_segments()
    assert len(segments) == plots.SNAPSHOTS * 4
    # each link joins a robot to its leader at a snapshot instant (computed here from the arrays)
    instants = np.unique(np.round(np.linspace(0, result.t.size - 1, plots.SNAPSHOTS)).astype(int))
    expected = []
    for k in instants:
        for i in range(4):
            leader = (result.reference[k, 0], result.reference[k, 1]) if i == 0 else (result.x[k, i - 1],
                                                                                    result.y[k, i - 1])  # fmt: skip
            expected.append(((result.x[k, i], result.y[k, i]), leader))
    np.testing.assert_allclose(np.array(segments), np.array(expected))
    lines = {line.get_label(): line for line in ax.get_lines()}
    assert lines["reference"].get_zorder() > max(lines[f"R{i}"].get_zorder() for i in range(1, 5))
    assert lines["reference"].get_zorder() > links.get_zorder()
    legend = [text.get_text() for text in ax.get_legend().get_texts()]
    assert legend == ["R1", "R2", "R3", "R4", "reference"]


def test_one_colour_per_robot_in_figures_animation_and_page():
    result = make_result("adaptive", n=5)
    colors = robot_colors(5)
    (ax,) = data_axes(drawn(plots.draw_formation_errors, result))
    robots = [line for line in ax.get_lines() if not line.get_label().startswith("_")]  # not the tolerance line
    assert [to_hex(line.get_color()) for line in robots] == colors
    drawer = FrameDrawer(Formation.of(result), size=96)
    assert [to_hex(patch.get_facecolor()) for patch in drawer.bodies] == colors
    assert [to_hex(line.get_color()) for line in drawer.trails] == colors
    drawer.close()
    assert page_data(result)["colors"] == colors
    many = robot_colors(40)
    assert len(set(many)) == 40


def test_long_curves_keep_each_bins_extremes():
    rng = np.random.default_rng(5)
    t = np.linspace(0, 1000, 40001)
    values = rng.normal(size=(t.size, 2))
    values[12345, 0] = 50.0  # a spike must survive
    values[20000:20100, 1] = np.nan
    curves = plots._envelope(t, values)
    for i, (t_i, v_i) in enumerate(curves):
        assert t_i.size <= 2 * plots.CURVE_BINS + 2
        assert np.all(np.diff(t_i) > 0)
        assert np.nanmax(v_i) == np.nanmax(values[:, i]) and np.nanmin(v_i) == np.nanmin(values[:, i])
        assert t_i[0] == t[0] and t_i[-1] == t[-1]
    assert 50.0 in curves[0][1]
    short = plots._envelope(t[:100], values[:100])
    np.testing.assert_array_equal(short[0][1], values[:100, 0])


def test_kinematic_runs_draw_no_empty_figure(tmp_path):
    names = {f.filename for f in run_figures(make_result("kinematic"), tmp_path)}
    assert "torques.png" not in names and "velocity_errors.png" not in names
    assert {"formation_errors.png", "paths.png", "rho.png"} <= names


# --------------------------------------------------------------------------------------------
# the index page


def index_text(tmp_path, keys=("paper-pe-adaptive", "my own")) -> str:
    summaries = {}
    figures = []
    for key in keys:
        result = make_result("adaptive", scenario=key)
        summaries[key] = result.summary()
        figures += [f.in_folder(key) for f in run_figures(result, tmp_path / key)]
        (tmp_path / key / "report.html").write_text("page")
    figures += paper_figures(paper_results(), tmp_path)
    return write_index(tmp_path, figures, summaries).read_text(encoding="utf-8")


def test_index_has_contents_sections_notes_and_figures_under_their_table(tmp_path):
    text = index_text(tmp_path)
    assert '<a href="#run-1">paper-pe-adaptive</a>' in text and '<a href="#run-2">my own</a>' in text
    first, second = text.index('id="run-1"'), text.index('id="run-2"')
    figures = text.index('id="figures"')
    assert first < second < figures
    section = text[first:second]
    assert section.index("<table>") < section.index('src="paper-pe-adaptive/formation_errors.png"')
    assert 'href="paper-pe-adaptive/report.html"' in section
    assert "R1" in section and "0.085" in section  # the note of what the paper claims and what runs show
    assert "Paper:" in section and "This run:" in section and "docs/model.md" in section
    assert "Paper:" not in text[second:figures]  # no note for a scenario of the user's own
    assert 'src="fig5_parameter_errors.png"' in text[figures:]
    assert "<script" not in text


def test_index_links_docs_model_of_the_checkout_when_there_is_one(tmp_path, monkeypatch):
    doc = tmp_path / "checkout" / "docs" / "model.md"
    monkeypatch.setattr(report, "MODEL_DOC", doc)
    out = tmp_path / "out"
    text = index_text(out, keys=("setpoint",))
    assert "docs/model.md in the leaderfollower repository" in text and 'model.md"' not in text
    doc.parent.mkdir(parents=True)
    doc.write_text("# model")
    text = index_text(out, keys=("setpoint",))
    assert '<a href="../checkout/docs/model.md">docs/model.md</a>' in text
    assert (out / "../checkout/docs/model.md").resolve() == doc.resolve()


def test_notes_cover_the_bundled_paper_scenarios():
    for name in ("paper-pe-dynamic", "paper-pe-adaptive", "paper-vanishing-dynamic", "setpoint"):
        assert set(SCENARIO_NOTES[name]) == {"paper", "run"}
