"""What a new user meets first: the README's Python block, the documents it cites, offsets,
bundled scenarios by name, the closest approach of two robots, and the settle tolerance."""

from __future__ import annotations

import csv
import dataclasses
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import leaderfollower as lf
from leaderfollower import cli
from leaderfollower.engine.results import closest_approach
from leaderfollower.scenario.bundled import bundled_scenarios
from leaderfollower.studies.montecarlo import montecarlo

ROOT = Path(__file__).resolve().parent.parent


def readme_python_block() -> str:
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(encoding="utf-8"), re.S)
    assert blocks, "the README has a Python block"
    return blocks[0]


def test_the_readme_python_block_runs_verbatim_from_any_folder(tmp_path):
    script = tmp_path / "readme_block.py"
    script.write_text(readme_python_block(), encoding="utf-8")
    work = tmp_path / "elsewhere"
    work.mkdir()
    done = subprocess.run(
        [sys.executable, str(script)], cwd=work, capture_output=True, text=True, timeout=600, check=False
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert "'name': 'R1'" in done.stdout
    fraction = float(done.stdout.strip().splitlines()[-1])
    assert 0.0 <= fraction <= 1.0
    assert list(work.iterdir()) == []  # it wrote nothing into the folder it ran from
    assert not (ROOT / "results.npz").exists()


CITED_PATH = re.compile(r"(?<![\w/.-])((?:docs|tests|scenarios|benchmarks|src)/[\w./-]*\w)")
MARKDOWN_LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def cited_files(text: str, base: Path) -> set[Path]:
    """Paths of the repository a text names: markdown links relative to ``base`` and paths that
    start with one of the repository's folders."""
    cited = {ROOT / match for match in CITED_PATH.findall(text)}
    cited |= {(base / link).resolve() for link in MARKDOWN_LINK.findall(text) if "://" not in link}
    return cited


def test_every_file_the_readme_docs_and_scenarios_cite_exists():
    sources = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *bundled_scenarios()]
    missing = []
    for source in sources:
        text = source.read_text(encoding="utf-8")
        assert "shared/" not in text, f"{source.name} cites shared/, which is not in the repository"
        base = ROOT if source.suffix == ".toml" else source.parent
        missing += [f"{source.name}: {path}" for path in cited_files(text, base) if not path.exists()]
    assert (ROOT / "docs" / "model.md").is_file()
    assert missing == []


def test_the_citation_check_finds_a_missing_file():
    assert cited_files("see docs/nowhere.md and [x](docs/model.md)", ROOT) == {
        ROOT / "docs/nowhere.md",
        ROOT / "docs/model.md",
    }


# --- offsets ---------------------------------------------------------------------------------


def scenario_text(offset_line: str) -> str:
    return f"""
name = "two"
duration = 5.0
controller = "dynamic"
[reference]
kind = "expression"
v = "1"
omega = "0"
[[robots]]
name = "R1"
leader = "reference"
offset = [0.0, 0.0]
initial = {{ x = -1.0, y = 0.5, theta = 0.0 }}
[[robots]]
name = "R2"
leader = "R1"
{offset_line}
initial = {{ x = -3.0, y = -0.5, theta = 0.2 }}
"""


def test_a_robot_without_an_offset_is_refused_with_one_line(tmp_path, capsys):
    path = tmp_path / "no-offset.toml"
    path.write_text(scenario_text(""))
    code = cli.main(["run", str(path), "--out", str(tmp_path / "out")])
    error = capsys.readouterr().err
    assert code == 2
    assert error.count("\n") == 1 and "robots[1] (R2).offset: missing required key" in error
    assert not (tmp_path / "out").exists()


def test_a_follower_settles_at_its_leader_minus_the_offset(tmp_path):
    path = tmp_path / "behind-left.toml"
    path.write_text(scenario_text("offset = [1.0, -1.0]").replace("duration = 5.0", "duration = 40.0"))
    result = lf.simulate(lf.load_scenario(path))
    # the reference drives along +x: R2 ends 1 m behind (smaller x) and 1 m to its left (larger y)
    assert result.x[-1, 1] == pytest.approx(result.x[-1, 0] - 1.0, abs=1e-3)
    assert result.y[-1, 1] == pytest.approx(result.y[-1, 0] + 1.0, abs=1e-3)


# --- min_separation --------------------------------------------------------------------------


def brute_force_closest(x: np.ndarray, y: np.ndarray) -> tuple[float, int, int, int]:
    best = (np.inf, -1, -1, -1)
    for k in range(x.shape[0]):
        for i in range(x.shape[1]):
            for j in range(i + 1, x.shape[1]):
                d = float(np.hypot(x[k, i] - x[k, j], y[k, i] - y[k, j]))
                if d < best[0]:
                    best = (d, k, i, j)
    return best


def test_the_closest_approach_agrees_with_a_brute_force_search():
    rng = np.random.default_rng(3)
    for robots in (2, 3, 7, 25):
        x, y = rng.normal(size=(2, 40, robots)).cumsum(axis=1)
        assert closest_approach(x, y) == pytest.approx(brute_force_closest(x, y))
    x = np.zeros((5, 6))  # every robot at the same x: the sweep cannot prune, and must still be right
    y = rng.normal(size=(5, 6))
    assert closest_approach(x, y) == pytest.approx(brute_force_closest(x, y))


def test_min_separation_of_a_run_is_the_direct_computation(branching_tree_result):
    result = branching_tree_result
    closest = result.summary()["min_separation"]
    distance, sample, i, j = brute_force_closest(result.x, result.y)
    assert closest["distance"] == pytest.approx(distance, rel=1e-12)
    assert closest["time"] == result.t[sample]
    assert closest["pair"] == [result.names[i], result.names[j]]


@pytest.fixture(scope="module")
def branching_tree_result():
    scenario = lf.load_scenario("branching-tree")
    short = dataclasses.replace(scenario, duration=8.0, controller="dynamic")
    return lf.simulate(short)


def test_two_robots_given_the_same_place_are_reported_and_warned_about(tmp_path, capsys):
    # R3 follows R1 with R2's offset: both converge onto the same place
    text = scenario_text("offset = [1.0, 0.0]").replace("duration = 5.0", "duration = 30.0") + (
        '[[robots]]\nname = "R3"\nleader = "R1"\noffset = [1.0, 0.0]\ninitial = { x = -2.0, y = 2.0, theta = 0.0 }\n'
    )
    path = tmp_path / "same-place.toml"
    path.write_text(text)
    code = cli.main(["run", str(path), "--out", str(tmp_path / "out")])
    captured = capsys.readouterr()
    assert code == 0
    summary = lf.Result.load(tmp_path / "out" / "results.npz").summary()
    closest = summary["min_separation"]
    assert closest["pair"] == ["R2", "R3"] and closest["distance"] < 1e-3
    warnings = [line for line in captured.err.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "R2 and R3" in warnings[0] and "min_separation_warning = 0.2 m" in warnings[0]


def test_no_warning_when_the_robots_keep_their_distance(tmp_path, capsys):
    path = tmp_path / "apart.toml"
    path.write_text(
        scenario_text("offset = [1.5, 0.0]").replace(
            "[[robots]]", "[output]\nmin_separation_warning = 0.01\n[[robots]]", 1
        )
    )
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out")]) == 0
    assert "warning" not in capsys.readouterr().err


# --- bundled scenarios by name ---------------------------------------------------------------


def test_a_bundled_scenario_loads_by_name_from_any_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    by_name = lf.load_scenario("paper-pe-adaptive")
    assert by_name == lf.load_scenario(ROOT / "scenarios" / "paper-pe-adaptive.toml")
    (tmp_path / "paper-pe-adaptive").write_text("not toml = [")  # a file of that name wins
    with pytest.raises(lf.ScenarioError, match="invalid TOML"):
        lf.load_scenario("paper-pe-adaptive")


def test_an_unknown_name_says_where_to_look(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(lf.ScenarioError, match="nor a bundled scenario of that name .see leaderfollower list."):
        lf.load_scenario("paper-pe-adaptiv")


def test_list_prints_every_bundled_scenario_once(capsys):
    assert cli.main(["list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    names = [line.split()[0] for line in lines]
    assert names == [path.stem for path in bundled_scenarios()]
    for line, path in zip(lines, bundled_scenarios(), strict=True):
        scenario = lf.load_scenario(path)
        assert scenario.description and line.endswith(scenario.description)
        assert f"{scenario.controller}, {len(scenario.robots)} robots" in line


# --- settle tolerance and CSV numbers --------------------------------------------------------


@pytest.fixture(scope="module")
def short_study_scenario():
    scenario = lf.load_scenario("paper-pe-dynamic")
    return dataclasses.replace(scenario, duration=20.0, solver=dataclasses.replace(scenario.solver, rtol=1e-6))


def test_the_settle_tolerance_decides_convergence_as_a_recount_of_the_rows(short_study_scenario):
    loose = montecarlo(short_study_scenario, runs=6, seed=2, workers=1, settle_tolerance=0.5)
    tight = montecarlo(short_study_scenario, runs=6, seed=2, workers=1, settle_tolerance=1e-9)
    names = short_study_scenario.names
    for study, tolerance in ((loose, 0.5), (tight, 1e-9)):
        assert study.summary()["settle_tolerance"] == tolerance
        recount = [all(row[f"{n}_final_e"] < tolerance for n in names) for row in study.rows]
        assert list(study.converged()) == recount
    assert loose.converged().sum() > tight.converged().sum()
    # a looser tolerance settles every robot earlier (or at the same sample)
    for a, b in zip(loose.rows, tight.rows, strict=True):
        for n in names:
            assert np.isnan(b[f"{n}_settle_time"]) or a[f"{n}_settle_time"] <= b[f"{n}_settle_time"]


def test_settle_tolerance_in_the_file_and_on_the_command_line(tmp_path):
    path = tmp_path / "tol.toml"
    path.write_text(
        scenario_text("offset = [1.0, 0.0]").replace("[[robots]]", "[output]\nsettle_tolerance = 0.25\n[[robots]]", 1)
    )
    scenario = lf.load_scenario(path)
    assert scenario.output.settle_tolerance == 0.25
    assert lf.simulate(scenario).summary()["settle_tolerance"] == 0.25
    assert (
        cli.main(["montecarlo", str(path), "--runs", "2", "--settle-tolerance", "-1", "--out", str(tmp_path / "o")])
        == 2
    )
    assert not (tmp_path / "o").exists()


def test_csv_numbers_are_the_shortest_repr_that_round_trips(short_study_scenario, tmp_path):
    study = montecarlo(short_study_scenario, runs=3, seed=1, workers=1, settle_tolerance=0.05)
    path = study.write_csv(tmp_path / "runs.csv")
    with open(path, newline="") as stream:
        rows = list(csv.DictReader(stream))
    times = [row[f"{n}_settle_time"] for row in rows for n in short_study_scenario.names]
    assert times and all(text == repr(float(text)) for text in times if text)
    # settling times are sample times, and sample times are decimal multiples of dt
    dt = short_study_scenario.output.dt
    for text in filter(None, times):
        assert len(text.split(".")[-1]) <= 2, text
        assert float(text) / dt == pytest.approx(round(float(text) / dt), abs=1e-9)


def test_sample_times_are_the_decimal_multiples_of_dt():
    scenario = lf.load_scenario("paper-pe-dynamic")
    times = scenario.sample_times
    assert times[1148] == 57.4 and repr(float(times[1148])) == "57.4"
    assert np.max(np.abs(times - np.arange(times.size) * scenario.output.dt)) < 1e-12 * scenario.duration
