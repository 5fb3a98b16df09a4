"""Tests for leaderfollower.views.plots and leaderfollower.views.report, on synthetic results only."""

from __future__ import annotations

import gc
import html
import os
import re
import subprocess
import sys
import weakref
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from leaderfollower.engine.results import Result
from leaderfollower.views import plots
from leaderfollower.views.plots import Figure, paper_figures, run_figures
from leaderfollower.views.report import MISSING, format_summary_table, write_index

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PARAMS = (0.6227, -0.2577, 0.2025)
RUN_FILES = {
    "reference_velocities.png", "formation_errors.png", "velocity_errors.png", "paths.png",
    "torques.png", "rho.png",
}  # fmt: skip
PAPER_FILES = [
    "fig1_reference_velocities.png", "fig2_pe_formation_errors.png", "fig3_pe_velocity_errors.png",
    "fig4_pe_paths.png", "fig5_parameter_errors.png", "fig6_vanishing_formation_errors.png",
    "fig7_vanishing_velocity_errors.png",
]  # fmt: skip


def make_result(
    controller: str = "dynamic",
    n: int = 4,
    samples: int = 161,
    scenario: str = "synthetic",
    holes: bool = False,
    status: str = "finished",
) -> Result:
    """A reference on a circle (radius 5) and a chain of robots converging exponentially to it."""
    t = np.linspace(0.0, 20.0, samples)
    v_r = np.ones_like(t)
    w_r = np.full_like(t, 0.2)
    theta_r = 0.2 * t
    reference = np.stack([5 * np.sin(theta_r), 5 * (1 - np.cos(theta_r)), theta_r, v_r, w_r], axis=1)
    rates = 0.4 + 0.2 * np.arange(n)
    decay = np.exp(-t[:, None] * rates[None, :])  # (T, N)
    offsets = np.stack([-0.8 * np.arange(n), 0.5 * (np.arange(n) % 2)], axis=1)
    start = np.stack([np.linspace(-2, 2, n), np.linspace(-3, 1, n)], axis=1)
    x = reference[:, None, 0] + offsets[None, :, 0] + start[None, :, 0] * decay
    y = reference[:, None, 1] + offsets[None, :, 1] + start[None, :, 1] * decay
    theta = theta_r[:, None] + 0.8 * decay
    e = np.stack([0.8 * decay, start[None, :, 0] * decay, start[None, :, 1] * decay], axis=-1)
    if controller == "kinematic":
        eta_tilde = np.zeros((samples, n, 2))
        tau = np.zeros((samples, n, 2))
    else:
        eta_tilde = np.stack([decay**2, 0.5 * decay**2], axis=-1)
        tau = np.stack([3 * decay * np.cos(t)[:, None], -2 * decay], axis=-1)
    params = np.tile(PARAMS, (n, 1))
    if controller == "adaptive":
        theta_hat = params[None] * (1 - np.exp(-0.3 * t))[:, None, None]
    else:
        theta_hat = np.full((samples, n, 3), np.nan)
    if holes:
        e[: samples // 3, 0] = 0.0  # exact zeros on a log axis
        e[10:20, 1] = np.nan
        e[30, 2] = np.inf
        eta_tilde[:, 0] = 0.0
        eta_tilde[40:50, 1] = np.nan
        x[60:65, 1] = np.nan
        e[:, 3] = np.nan  # a robot without a single finite error
    names = np.array([f"R{i + 1}" for i in range(n)])
    leaders = np.array(["reference"] + [f"R{i}" for i in range(1, n)])
    return Result(
        scenario_name=scenario, controller=controller, t=t, names=names, leaders=leaders,
        x=x, y=y, theta=theta, v=v_r[:, None] + 0.3 * decay, omega=w_r[:, None] - 0.3 * decay,
        rho=np.exp(-0.05 * t[:, None] * (1 + np.arange(n))[None, :]), e=e, eta_tilde=eta_tilde,
        tau=tau, theta_hat=theta_hat, reference=reference, params=params, status=status,
        message="" if status == "finished" else "state exceeded 1e6",
        solver={"engine": "compiled", "nfev": 12345, "accepted": 2000, "rejected": 3, "wall_s": 0.4567},
    )  # fmt: skip


def assert_png(path: Path) -> None:
    assert path.read_bytes()[:8] == PNG_SIGNATURE, path
    image = imread(path)
    assert image.ndim == 3 and image.shape[2] in (3, 4)
    height, width = image.shape[:2]
    assert 300 <= height <= 3000 and 300 <= width <= 3000, image.shape
    assert np.ptp(image[..., :3]) > 0.5, "blank image"


def files_in(folder: Path) -> set[str]:
    return {p.name for p in folder.iterdir()}


# --------------------------------------------------------------------------------------------
# run_figures


@pytest.mark.parametrize(
    ("controller", "extra", "empty"),
    [
        ("kinematic", set(), {"torques.png", "velocity_errors.png"}),  # η = η*, no torques: no empty figure
        ("dynamic", set(), set()),
        ("adaptive", {"parameter_errors.png"}, set()),
    ],
)
def test_run_figures_writes_exactly_the_expected_pngs(tmp_path, controller, extra, empty):
    result = make_result(controller)
    figures = run_figures(result, tmp_path / "run")
    expected = (RUN_FILES | extra) - empty
    assert {f.filename for f in figures} == expected
    assert files_in(tmp_path / "run") == expected  # no stray temporary files
    for figure in figures:
        assert isinstance(figure, Figure)
        assert "synthetic" in figure.caption and controller in figure.caption
        assert_png(tmp_path / "run" / figure.filename)


def test_many_robots_use_a_colour_bar_and_say_so(tmp_path):
    figures = run_figures(make_result("adaptive", n=12), tmp_path)
    assert files_in(tmp_path) == RUN_FILES | {"parameter_errors.png"}
    by_name = {f.filename: f.caption for f in figures}
    assert "legend is omitted" in by_name["formation_errors.png"]
    assert "colormap" in by_name["paths.png"]
    assert "legend is omitted" not in by_name["reference_velocities.png"]
    assert "legend is omitted" not in run_figures(make_result(n=4), tmp_path / "few")[1].caption
    for name in by_name:
        assert_png(tmp_path / name)


def test_zeros_nan_and_inf_survive_the_log_plots(tmp_path):
    result = make_result("adaptive", holes=True, status="diverged")
    figures = run_figures(result, tmp_path)
    assert files_in(tmp_path) == RUN_FILES | {"parameter_errors.png"}
    for figure in figures:
        assert_png(tmp_path / figure.filename)
        assert "diverged" in figure.caption


def test_log_values_are_floored_and_non_finite_skipped():
    data = plots._log_ready(np.array([0.0, -1.0, 1e-30, 0.5, np.nan, np.inf, -np.inf]))
    np.testing.assert_array_equal(data[:4], [plots.LOG_FLOOR, plots.LOG_FLOOR, plots.LOG_FLOOR, 0.5])
    assert np.isnan(data[4:]).all()


def test_a_single_sample_run_still_plots(tmp_path):
    full = make_result("dynamic")
    arrays = {name: getattr(full, name)[:1] for name in (
        "t", "x", "y", "theta", "v", "omega", "rho", "e", "eta_tilde", "tau", "theta_hat", "reference",
    )}  # fmt: skip
    result = Result(scenario_name="one", controller="dynamic", names=full.names,
                    leaders=full.leaders, params=full.params, **arrays)  # fmt: skip
    run_figures(result, tmp_path)
    assert files_in(tmp_path) == RUN_FILES


def test_figures_are_released(tmp_path, monkeypatch):
    alive: list[weakref.ref] = []

    class Tracked(plots.MplFigure):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            alive.append(weakref.ref(self))

    monkeypatch.setattr(plots, "MplFigure", Tracked)
    result = make_result("adaptive")
    for _ in range(3):
        run_figures(result, tmp_path)
    gc.collect()
    assert len(alive) == 3 * 7
    assert all(ref() is None for ref in alive)


def test_no_pyplot_and_no_backend_switch(tmp_path):
    code = (
        "import sys, matplotlib; from pathlib import Path;"
        "sys.path.insert(0, 'tests'); from test_plots import make_result;"
        "from leaderfollower.views.plots import run_figures;"
        f"run_figures(make_result('adaptive'), Path({str(tmp_path)!r}));"
        "assert 'matplotlib.pyplot' not in sys.modules, 'pyplot imported';"
        "from matplotlib import rcsetup;"
        "assert dict.__getitem__(matplotlib.rcParams, 'backend') is rcsetup._auto_backend_sentinel,"
        " 'backend switched'"
    )
    root = Path(__file__).resolve().parents[1]
    env = {key: value for key, value in os.environ.items() if key != "MPLBACKEND"}
    env["PYTHONPATH"] = str(root / "src")
    done = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


# --------------------------------------------------------------------------------------------
# paper_figures


def paper_results() -> dict[str, Result]:
    return {
        "paper-pe-dynamic": make_result("dynamic", scenario="paper-pe-dynamic"),
        "paper-pe-adaptive": make_result("adaptive", scenario="paper-pe-adaptive"),
        "paper-vanishing-dynamic": make_result("dynamic", scenario="paper-vanishing-dynamic"),
    }


def test_paper_figures_writes_the_seven_figures(tmp_path):
    figures = paper_figures(paper_results(), tmp_path)
    assert [f.filename for f in figures] == PAPER_FILES
    assert files_in(tmp_path) == set(PAPER_FILES)
    for number, figure in enumerate(figures, start=1):
        assert figure.caption.startswith(f"Fig. {number}. ")
        assert_png(tmp_path / figure.filename)
    assert "persistently exciting" in figures[1].caption and "paper-pe-dynamic" in figures[1].caption
    assert "paper-pe-adaptive" in figures[4].caption
    assert "vanishing" in figures[5].caption and "paper-vanishing-dynamic" in figures[6].caption


def test_paper_paths_can_be_truncated(tmp_path):
    figures = paper_figures(paper_results(), tmp_path, paths_t_max=5.0)
    assert "first 5 s" in figures[3].caption
    assert_png(tmp_path / "fig4_pe_paths.png")


@pytest.mark.parametrize("missing", ["paper-pe-dynamic", "paper-pe-adaptive", "paper-vanishing-dynamic"])
def test_paper_figures_names_a_missing_scenario(tmp_path, missing):
    results = paper_results()
    del results[missing]
    with pytest.raises(KeyError, match=missing):
        paper_figures(results, tmp_path / "out")
    assert not (tmp_path / "out").exists()  # nothing written


# --------------------------------------------------------------------------------------------
# report


def test_write_index_references_figures_escapes_and_marks_unsettled(tmp_path):
    run = make_result("adaptive", scenario="<script>alert(1)</script>")
    slow = make_result("dynamic", scenario="slow & steady")
    summary = run.summary()
    summary["robots"][2]["settle_time"] = None
    figures = [f.in_folder("runs/a b") for f in run_figures(run, tmp_path / "runs" / "a b")]
    figures += paper_figures(paper_results(), tmp_path)
    figures.append(Figure("gone.png", "a figure that was never written"))
    path = write_index(tmp_path, figures, {run.scenario_name: summary, "slow": slow.summary()})
    assert path == tmp_path / "index.html"
    assert files_in(tmp_path) >= {"index.html"}
    assert not [p for p in tmp_path.iterdir() if "partial" in p.name]
    text = path.read_text(encoding="utf-8")

    sources = set(re.findall(r'<img src="([^"]+)"', text))
    written = {p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*.png")}
    assert {s.replace("%20", " ") for s in sources} == written
    assert "runs/a%20b/parameter_errors.png" in sources
    assert "gone.png" not in sources and "missing figure file: gone.png" in text
    for figure in figures:
        assert f"<figcaption>{html.escape(figure.caption)}</figcaption>" in text

    assert "<script>" not in text
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in text
    assert "slow &amp; steady" in text
    assert f'<td class="num">{MISSING}</td>' in text
    assert "final |Θ̃|" in text  # adaptive column
    assert "nfev = 12345" in text
    assert "<link" not in text and "<script" not in text  # self-contained


def test_write_index_numbers_have_three_significant_digits(tmp_path):
    summary = make_result("dynamic").summary()
    summary["robots"][0]["final_e"] = 0.000123456
    summary["robots"][0]["peak_tau"] = 98765.4
    text = write_index(tmp_path, [], {"x": summary}).read_text(encoding="utf-8")
    assert ">0.000123<" in text and ">9.88e+04<" in text
    assert "final |Θ̃|" not in text  # not adaptive


def test_write_index_replaces_an_existing_page(tmp_path):
    (tmp_path / "index.html").write_text("old")
    write_index(tmp_path, [], {}, title="New <title>")
    text = (tmp_path / "index.html").read_text(encoding="utf-8")
    assert "New &lt;title&gt;" in text and "old" not in text
    assert files_in(tmp_path) == {"index.html"}


@pytest.mark.parametrize(("controller", "n"), [("dynamic", 4), ("adaptive", 12), ("kinematic", 1)])
def test_format_summary_table(controller, n):
    summary = make_result(controller, n=n).summary()
    summary["robots"][-1]["settle_time"] = None
    text = format_summary_table(summary)
    lines = text.splitlines()
    assert len(lines) == n + 2  # header, rule, one row per robot
    header = lines[0].split()
    assert header[:2] == ["robot", "leader"]
    assert ("|Θ̃|" in lines[0]) == (controller == "adaptive")
    for i, line in enumerate(lines[2:]):
        assert line.split()[0] == f"R{i + 1}"
    assert lines[-1].rstrip().endswith(MISSING)
    assert all(set(part) == {"-"} for part in lines[1].split())
