"""End-to-end tests of the ``leaderfollower`` command (``leaderfollower.cli``).

The command is run as a separate process (``sys.executable -m leaderfollower.cli``), so exit codes,
stderr and what lands on disk are those a user sees; a few cheap checks call ``cli.main([...])``
in-process. Scenarios are short copies of the bundled paper files written into ``tmp_path``.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from leaderfollower import cli
from leaderfollower.scenario.bundled import bundled_scenario, bundled_scenarios

TIMEOUT = 300  # seconds; a hung run fails instead of blocking the suite
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
RUN_FIGURES = {"reference_velocities", "formation_errors", "velocity_errors", "paths", "torques", "rho"}
PAPER_FIGURES = {
    "fig1_reference_velocities.png", "fig2_pe_formation_errors.png", "fig3_pe_velocity_errors.png",
    "fig4_pe_paths.png", "fig5_parameter_errors.png", "fig6_vanishing_formation_errors.png",
    "fig7_vanishing_velocity_errors.png",
}  # fmt: skip
RENAMED = {"R1": "alpha", "R2": "bravo", "R3": "charlie", "R4": "delta"}
PE_V = 'v = "1 + 0.5*sin(0.2*t)"'
PE_OMEGA = 'omega = "0.5*sin(0.3*t)"'


# --- helpers -------------------------------------------------------------------------------------


def run_cli(*args: object, cwd: Path, timeout: float = TIMEOUT) -> subprocess.CompletedProcess:
    """Run ``python -m leaderfollower.cli ARGS`` in ``cwd`` and capture its output."""
    return subprocess.run(
        [sys.executable, "-m", "leaderfollower.cli", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        encoding="utf-8",
        errors="replace",
        timeout=timeout,
        check=False,
    )


def edit(text: str, old: str, new: str) -> str:
    """``text`` with the single occurrence of ``old`` replaced (fails if ``old`` is not there once)."""
    assert text.count(old) == 1, f"{old!r} occurs {text.count(old)} times in the base scenario"
    return text.replace(old, new)


def scenario_text(name: str = "paper-pe-adaptive", duration: float = 5.0) -> str:
    """A bundled scenario shortened to ``duration`` seconds."""
    text = bundled_scenario(name).read_text(encoding="utf-8")
    return edit(text, "duration = 100.0", f"duration = {duration!r}")


def with_solver(text: str, line: str) -> str:
    """Add a key to the ``[solver]`` table."""
    return edit(text, "atol = 1e-10", f"atol = 1e-10\n{line}")


def write(tmp_path: Path, text: str | bytes, name: str = "scenario.toml") -> Path:
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    return path


def tree(folder: Path) -> list[str]:
    """Every file and folder below ``folder``, relative to it."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def one_line(stderr: str) -> str:
    """The single line of ``stderr`` (fails unless there is exactly one)."""
    lines = stderr.splitlines()
    assert len(lines) == 1, f"expected one line on stderr, got {len(lines)}:\n{stderr}"
    assert stderr.endswith("\n")
    return lines[0]


def assert_png(path: Path) -> None:
    assert path.is_file(), f"missing {path.name}"
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, f"{path.name} is not a PNG"
    assert len(data) > 2000, f"{path.name} is suspiciously small ({len(data)} bytes)"


def load_npz(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as data:
        return {key: data[key] for key in data.files}


def stop_time(message: str) -> float:
    """The time in a failure line ``... at t = 5.00001 s ...``."""
    match = re.search(r"\bt = ([-+0-9.eE]+) s\b", message)
    assert match, f"no 't = ... s' in {message!r}"
    return float(match.group(1))


# --- a successful run ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Run:
    scenario: Path
    out: Path
    proc: subprocess.CompletedProcess
    duration: float
    dt: float


def _run_once(folder: Path, text: str, duration: float, dt: float = 0.05) -> Run:
    folder.mkdir(parents=True, exist_ok=True)
    scenario = write(folder, text)
    out = folder / "out"
    proc = run_cli("run", scenario, "--out", out, cwd=folder)
    return Run(scenario, out, proc, duration, dt)


def renamed(text: str) -> str:
    for old, new in RENAMED.items():
        text = text.replace(f'"{old}"', f'"{new}"')
    return text


@pytest.fixture(scope="module")
def adaptive_run(tmp_path_factory) -> Run:
    """The paper's adaptive PE scenario, 5 s, robots renamed so that the table check means something."""
    return _run_once(tmp_path_factory.mktemp("adaptive"), renamed(scenario_text("paper-pe-adaptive", 5.0)), 5.0)


@pytest.fixture(scope="module")
def dynamic_run(tmp_path_factory) -> Run:
    return _run_once(tmp_path_factory.mktemp("dynamic"), scenario_text("paper-pe-dynamic", 3.0), 3.0)


def test_run_succeeds_and_prints_the_table(adaptive_run):
    proc = adaptive_run.proc
    assert proc.returncode == 0, proc.stderr
    # the paper's robots pass within 9 cm of each other during the catch-up: one warning, nothing else
    (warning,) = proc.stderr.splitlines()
    assert warning.startswith("leaderfollower: warning: ") and "robots alpha and charlie" in warning
    assert "Traceback" not in proc.stdout
    lines = proc.stdout.splitlines()
    for name in RENAMED.values():
        rows = [line for line in lines if line.split()[:1] == [name]]
        assert len(rows) == 1, f"robot {name} has {len(rows)} rows in the table:\n{proc.stdout}"
    assert not any(re.search(rf"\b{old}\b", proc.stdout) for old in RENAMED), "old robot names leaked"


def test_run_writes_results_summary_and_all_adaptive_figures(adaptive_run):
    out = adaptive_run.out
    assert (out / "results.npz").is_file()
    assert (out / "summary.json").is_file()
    for name in RUN_FIGURES | {"parameter_errors"}:
        assert_png(out / f"{name}.png")
    assert not list(out.glob("*.partial")), "temporary files left behind"


def test_results_npz_has_the_documented_arrays_and_shapes(adaptive_run):
    data = load_npz(adaptive_run.out / "results.npz")
    T = round(adaptive_run.duration / adaptive_run.dt) + 1
    N = len(RENAMED)
    expected = {
        "t": (T,), "names": (N,),
        "x": (T, N), "y": (T, N), "theta": (T, N), "v": (T, N), "omega": (T, N), "rho": (T, N),
        "e": (T, N, 3), "eta_tilde": (T, N, 2), "tau": (T, N, 2), "theta_hat": (T, N, 3), "reference": (T, 5),
    }  # fmt: skip
    for key, shape in expected.items():
        assert key in data, f"results.npz lacks {key}"
        assert data[key].shape == shape, f"{key}: shape {data[key].shape}, expected {shape}"
    assert data["names"].tolist() == list(RENAMED.values())
    t = data["t"]
    assert t[0] == 0.0
    assert t[-1] == pytest.approx(adaptive_run.duration, abs=1e-12)
    np.testing.assert_allclose(np.diff(t), adaptive_run.dt, rtol=1e-9)
    for key in expected:
        if key != "names":
            assert np.isfinite(data[key]).all(), f"{key} has non-finite values in a finished adaptive run"
    # The reference's velocities are the scenario's expressions, sampled at t.
    np.testing.assert_allclose(data["reference"][:, 3], 1 + 0.5 * np.sin(0.2 * t), rtol=0, atol=1e-12)
    np.testing.assert_allclose(data["reference"][:, 4], 0.5 * np.sin(0.3 * t), rtol=0, atol=1e-12)
    # The adaptive estimates start at estimate0 = 0 and move.
    assert np.all(data["theta_hat"][0] == 0.0)
    assert np.abs(data["theta_hat"][-1]).max() > 0.0
    # The initial poses are those of the file.
    np.testing.assert_array_equal(data["x"][0], [-1.0, -2.5, 1.0, -3.0])
    np.testing.assert_array_equal(data["y"][0], [-2.0, 1.0, 2.0, -3.0])


def test_summary_json_agrees_with_results_npz(adaptive_run):
    summary = json.loads((adaptive_run.out / "summary.json").read_text(encoding="utf-8"))
    data = load_npz(adaptive_run.out / "results.npz")
    assert summary["status"] == "finished"
    assert summary["controller"] == "adaptive"
    assert summary["t_final"] == pytest.approx(float(data["t"][-1]), abs=0)
    assert [robot["name"] for robot in summary["robots"]] == list(RENAMED.values())
    last_e = data["e"][-1]  # (N, 3)
    for i, robot in enumerate(summary["robots"]):
        independent = math.sqrt(sum(float(c) ** 2 for c in last_e[i]))
        assert robot["final_e"] == pytest.approx(independent, rel=1e-12, abs=0), robot["name"]
        assert robot["final_e"] > 0.0
        assert isinstance(robot["final_theta_tilde"], float)
    solver = summary["solver"]
    assert solver["engine"] in ("compiled", "scipy")
    assert solver["engine"] == "compiled"  # the file does not set one; compiled is the default
    for key in ("nfev", "accepted", "rejected"):
        assert type(solver[key]) is int, f"solver.{key} is {solver[key]!r}"
    assert type(solver["wall_s"]) is float
    assert solver["accepted"] > 0 and solver["rejected"] >= 0
    assert solver["nfev"] >= 12 * (solver["accepted"] + solver["rejected"])  # DOP853: 12 stages a step
    assert solver["wall_s"] >= 0.0


def test_non_adaptive_run_has_nan_estimates_and_no_parameter_figure(dynamic_run):
    assert dynamic_run.proc.returncode == 0, dynamic_run.proc.stderr
    out = dynamic_run.out
    for name in RUN_FIGURES:
        assert_png(out / f"{name}.png")
    assert not (out / "parameter_errors.png").exists()
    data = load_npz(out / "results.npz")
    T = round(dynamic_run.duration / dynamic_run.dt) + 1
    assert data["theta_hat"].shape == (T, 4, 3)
    assert np.isnan(data["theta_hat"]).all()
    assert np.isfinite(data["tau"]).all() and np.abs(data["tau"]).max() > 0.0
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert all(robot["final_theta_tilde"] is None for robot in summary["robots"])


def test_same_scenario_twice_gives_bit_identical_arrays(adaptive_run, tmp_path):
    again = tmp_path / "again"
    proc = run_cli("run", adaptive_run.scenario, "--out", again, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    first = load_npz(adaptive_run.out / "results.npz")
    second = load_npz(again / "results.npz")
    assert sorted(first) == sorted(second)
    for key in first:
        if key == "meta":
            continue
        a, b = first[key], second[key]
        assert a.dtype == b.dtype and a.shape == b.shape, key
        assert a.tobytes() == b.tobytes(), f"{key} differs between two identical runs"
    # meta (a JSON string) carries the solver statistics; only the times may differ.
    meta = [json.loads(str(data["meta"])) for data in (first, second)]
    for item in meta:
        for seconds in ("wall_s", "compile_s", "load_s"):
            item.get("solver", {}).pop(seconds, None)
    assert meta[0] == meta[1]


def test_engine_option_overrides_the_file(tmp_path):
    run = _run_once(tmp_path, scenario_text("paper-pe-dynamic", 1.0), 1.0)
    assert run.proc.returncode == 0, run.proc.stderr
    other = tmp_path / "scipy"
    proc = run_cli("run", run.scenario, "--out", other, "--engine", "scipy", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((other / "summary.json").read_text(encoding="utf-8"))
    assert summary["solver"]["engine"] == "scipy"
    compiled, scipy = load_npz(run.out / "results.npz"), load_npz(other / "results.npz")
    for key in ("x", "y", "theta", "v", "omega", "e"):
        np.testing.assert_allclose(scipy[key], compiled[key], rtol=1e-7, atol=1e-9, err_msg=key)


# --- help ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "command", [[], ["run"], ["reproduce"], ["montecarlo"]], ids=["top", "run", "reproduce", "montecarlo"]
)
def test_help(command, tmp_path):
    proc = run_cli(*command, "--help", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.lower().startswith("usage:")
    assert " ".join(["leaderfollower", *command]) in proc.stdout
    expected = ["--out"] if command else ["run", "reproduce", "montecarlo", "Exit codes"]
    assert all(word in proc.stdout for word in expected), proc.stdout
    assert tree(tmp_path) == []


def test_console_script_help(tmp_path):
    script = Path(sys.executable).with_name("leaderfollower")
    if not script.exists():
        pytest.skip(f"no console script next to {sys.executable}")
    proc = subprocess.run([str(script), "--help"], cwd=tmp_path, capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.lower().startswith("usage: leaderfollower")


def test_no_command_is_a_usage_error(tmp_path):
    proc = run_cli(cwd=tmp_path)
    assert proc.returncode == 2
    assert "usage:" in proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout


# --- bad input: exit code 2, one line, nothing written -------------------------------------------


BASE = scenario_text("paper-pe-adaptive", 5.0)


@dataclass(frozen=True)
class Broken:
    id: str
    make: Callable[[Path], Path]


def broken(case_id: str, content: str | bytes | Callable[[str], str]) -> Broken:
    def make(folder: Path) -> Path:
        text = content(BASE) if callable(content) else content
        return write(folder, text, f"{case_id}.toml")

    return Broken(case_id, make)


def _directory(folder: Path) -> Path:
    path = folder / "a-folder.toml"
    path.mkdir()
    return path


def _reference_v(expression: str) -> Callable[[str], str]:
    return lambda text: edit(text, PE_V, f'v = "{expression}"')


def _no_robots(text: str) -> str:
    head = text[: text.index("[[robots]]")]
    return edit(head, 'controller = "adaptive"', 'controller = "adaptive"\nrobots = []')


def _table_reference(text: str) -> str:
    text = edit(text, 'kind = "expression"', 'kind = "table"\nfile = "missing.csv"')
    return edit(edit(text, PE_V + "\n", ""), PE_OMEGA + "\n", "")


CORPUS = [
    broken("bad-toml", lambda t: edit(t, 'name = "paper-pe-adaptive"', 'name = "paper-pe-adaptive')),
    Broken("missing-file", lambda folder: folder / "does-not-exist.toml"),
    Broken("directory", _directory),
    broken("empty-file", ""),
    broken("not-utf8", b'name = "caf\xe9"\n'),
    broken("nested-too-deep", "x = " + "[" * 100_000),
    broken("unknown-top-key", lambda t: edit(t, 'controller = "adaptive"', 'controller = "adaptive"\ncolour = 1')),
    broken("unknown-robot-key", lambda t: edit(t, 'name = "R2"', 'name = "R2"\ngain = { kx = 1.0 }')),
    broken("wrong-type-duration", lambda t: edit(t, "duration = 5.0", 'duration = "5 s"')),
    broken("wrong-type-gain", lambda t: edit(t, "kx = 1.0,", 'kx = "1.0",')),
    broken("wrong-type-robots", lambda t: edit(_no_robots(t), "robots = []", 'robots = "R1"')),
    broken("nan-initial", lambda t: edit(t, "initial = { x = -1.0,", "initial = { x = nan,")),
    broken("inf-tolerance", lambda t: edit(t, "rtol = 1e-8", "rtol = inf")),
    broken("huge-integer", lambda t: edit(t, "duration = 5.0", "duration = 1" + "0" * 400)),
    broken("negative-gain", lambda t: edit(t, "kd = 15.0", "kd = -15.0")),
    broken("zero-gain", lambda t: edit(t, "gamma = 10.0", "gamma = 0.0")),
    broken("negative-duration", lambda t: edit(t, "duration = 5.0", "duration = -5.0")),
    broken("zero-dt", lambda t: edit(t, "dt = 0.05", "dt = 0.0")),
    broken("dt-above-duration", lambda t: edit(t, "dt = 0.05", "dt = 50.0")),
    broken("singular-B", lambda t: edit(t, "B = [[1.0, 0.0], [0.0, 1.0]]", "B = [[1.0, 2.0], [2.0, 4.0]]")),
    broken("B-wrong-shape", lambda t: edit(t, "B = [[1.0, 0.0], [0.0, 1.0]]", "B = [1.0, 0.0, 0.0, 1.0]")),
    broken("indefinite-M", lambda t: edit(t, "m1 = 0.6227, m2 = -0.2577", "m1 = 0.2, m2 = -0.5")),
    broken("estimate0-wrong-length", lambda t: edit(t, "estimate0 = [0.0, 0.0, 0.0]", "estimate0 = [0.0, 0.0]")),
    broken("cycle-of-leaders", lambda t: edit(t, 'leader = "reference"', 'leader = "R4"')),
    broken("unknown-leader", lambda t: edit(t, 'leader = "R1"', 'leader = "R9"')),
    broken("own-leader", lambda t: edit(t, 'name = "R2"\nleader = "R1"', 'name = "R2"\nleader = "R2"')),
    broken("duplicate-name", lambda t: edit(t, 'name = "R3"', 'name = "R2"')),
    broken("no-robots", _no_robots),
    broken("unknown-controller", lambda t: edit(t, 'controller = "adaptive"', 'controller = "pid"')),
    broken("unknown-engine", lambda t: with_solver(t, 'engine = "fortran"')),
    broken("unknown-reference-kind", lambda t: edit(t, 'kind = "expression"', 'kind = "spline"')),
    broken("missing-csv", _table_reference),
    broken("unsafe-import", _reference_v("__import__('os').system('touch PWNED')")),
    broken("unsafe-dunder", _reference_v("().__class__.__bases__")),
    broken("unsafe-lambda", _reference_v("lambda: 1")),
    broken("unsafe-open", lambda t: edit(t, 'p = "20*sin(0.5*t)"', "p = \"open('PWNED', 'w')\"")),
    broken("huge-power", _reference_v("2**100000")),
    broken("unknown-name", _reference_v("sin(x)")),
    broken("syntax-error", _reference_v("1 +")),
    broken("signal-not-finite", _reference_v("sqrt(t - 3)")),
    broken("montecarlo-negative-runs", lambda t: t + "\n[montecarlo]\nruns = -5\n"),
]


def assert_bad_input(returncode: int, stdout: str, stderr: str, names: str) -> str:
    assert returncode == 2, f"exit {returncode}; stderr:\n{stderr}"
    line = one_line(stderr)
    assert line.startswith("leaderfollower: error: "), line
    assert names in line, f"{names!r} not named in {line!r}"
    assert "Traceback" not in stderr and "Traceback" not in stdout
    return line


def assert_not_pwned(tmp_path: Path) -> None:
    assert not list(tmp_path.rglob("PWNED")), "an expression was executed"
    assert not (Path.cwd() / "PWNED").exists(), "an expression was executed"


@pytest.mark.parametrize("case", CORPUS, ids=[case.id for case in CORPUS])
def test_bad_scenario_exits_2_with_one_line_and_writes_nothing(case, tmp_path):
    scenario = case.make(tmp_path)
    out = tmp_path / "out"
    before = tree(tmp_path)
    proc = run_cli("run", scenario, "--out", out, cwd=tmp_path)
    assert_bad_input(proc.returncode, proc.stdout, proc.stderr, str(scenario))
    assert not out.exists(), f"--out was created: {tree(out)}"
    assert tree(tmp_path) == before, "files were written"
    assert_not_pwned(tmp_path)


@pytest.mark.parametrize("case", CORPUS, ids=[case.id for case in CORPUS])
def test_bad_scenario_in_process_leaves_an_existing_out_empty(case, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    scenario = case.make(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    before = tree(tmp_path)
    code = cli.main(["run", str(scenario), "--out", str(out)])
    captured = capsys.readouterr()
    assert_bad_input(code, captured.out, captured.err, str(scenario))
    assert list(out.iterdir()) == []
    assert tree(tmp_path) == before
    assert_not_pwned(tmp_path)


@pytest.mark.parametrize("command", ["run", "reproduce", "montecarlo"])
def test_out_is_an_existing_file(command, tmp_path):
    scenario = write(tmp_path, BASE)
    target = write(tmp_path, "precious\n", "results.txt")
    args = [command] if command == "reproduce" else [command, scenario]
    proc = run_cli(*args, "--out", target, cwd=tmp_path)
    assert_bad_input(proc.returncode, proc.stdout, proc.stderr, str(target))
    assert target.read_text() == "precious\n"
    assert tree(tmp_path) == ["results.txt", "scenario.toml"]


# --- montecarlo: bad values ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("options", "named"),
    [(["--runs", "-1"], "--runs"), (["--runs", "0"], "--runs"), (["--seed", "-3"], "--seed"),
     (["--workers", "0"], "--workers")],
    ids=["runs-negative", "runs-zero", "seed-negative", "workers-zero"],
)  # fmt: skip
def test_montecarlo_bad_options(options, named, tmp_path):
    scenario = write(tmp_path, BASE)
    out = tmp_path / "out"
    proc = run_cli("montecarlo", scenario, *options, "--no-progress", "--out", out, cwd=tmp_path)
    assert_bad_input(proc.returncode, proc.stdout, proc.stderr, named)
    assert not out.exists()
    assert tree(tmp_path) == ["scenario.toml"]


@pytest.mark.parametrize(
    "table",
    ["position_spread = inf", "runs = -5", "runs = 0", "seed = -1", "heading_spread = nan", "runs = 2.5",
     "position_spread = -1.0", "samples = 3"],
)  # fmt: skip
def test_montecarlo_bad_table(table, tmp_path):
    scenario = write(tmp_path, BASE + f"\n[montecarlo]\n{table}\n")
    out = tmp_path / "out"
    out.mkdir()
    proc = run_cli("montecarlo", scenario, "--no-progress", "--out", out, cwd=tmp_path)
    line = assert_bad_input(proc.returncode, proc.stdout, proc.stderr, str(scenario))
    assert "montecarlo" in line
    assert list(out.iterdir()) == []


def test_montecarlo_smoke(tmp_path):
    scenario = write(tmp_path, scenario_text("paper-pe-dynamic", 5.0))
    out = tmp_path / "mc"
    proc = run_cli("montecarlo", scenario, "--runs", "4", "--no-progress", "--out", out, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    rows = (out / "runs.csv").read_text(encoding="utf-8").splitlines()
    assert rows[0].startswith("run,status,")
    assert len(rows) == 1 + 4
    assert sorted(int(row.split(",")[0]) for row in rows[1:]) == [0, 1, 2, 3]
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["runs"] == summary["runs_requested"] == 4


# --- numerical failure: exit code 3, what was computed is written ---------------------------------


DIVERGING = {
    # The paper's initial poses are 3 m from the origin: a bound of 3 is crossed at once.
    "bound-3": (lambda: with_solver(scenario_text("paper-pe-dynamic", 10.0), "divergence_bound = 3.0"),
                r"robot '(R1|R2|R3|R4)'", (0.0, 1.0)),
    # v_r blows up at t = 5.00001 (between samples of the finiteness check): R1's v follows it.
    "singular-reference": (lambda: edit(scenario_text("paper-pe-dynamic", 10.0), PE_V, 'v = "1/(t - 5.00001)"'),
                           r"robot 'R1'", (4.9, 5.00002)),
    # The reference vehicle itself runs away (kinematic fleet).
    "reference-runs-away": (
        lambda: with_solver(
            edit(edit(scenario_text("paper-pe-dynamic", 10.0), PE_V, 'v = "1/(5.00001 - t)**2"'),
                 'controller = "dynamic"', 'controller = "kinematic"'),
            "divergence_bound = 50.0",
        ),
        r"reference", (4.0, 5.00002),
    ),
}  # fmt: skip


@pytest.mark.parametrize("case", list(DIVERGING))
def test_divergence_exits_3_and_keeps_what_was_computed(case, tmp_path):
    make, who, window = DIVERGING[case]
    duration = 10.0
    scenario = write(tmp_path, make())
    out = tmp_path / "out"
    proc = run_cli("run", scenario, "--out", out, cwd=tmp_path)
    assert proc.returncode == 3, f"exit {proc.returncode}; stderr:\n{proc.stderr}"
    assert "Traceback" not in proc.stderr + proc.stdout
    line = one_line(proc.stderr)
    assert re.search(who, line), f"{who!r} not in {line!r}"
    t_stop = stop_time(line)
    assert window[0] <= t_stop <= window[1], line

    data = load_npz(out / "results.npz")
    t = data["t"]
    T_full = round(duration / 0.05) + 1
    assert 1 <= t.size < T_full
    assert t[-1] < duration and t[-1] <= t_stop + 1e-9
    assert t_stop - t[-1] <= 0.05 + 1e-9, "samples before the stop are missing"
    for key in ("x", "y", "theta", "v", "omega", "rho", "e", "eta_tilde", "tau", "theta_hat", "reference"):
        assert data[key].shape[0] == t.size, key

    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["status"] == "diverged"
    assert summary["message"] and summary["message"] in line
    assert summary["t_final"] == float(t[-1])
    assert (out / "formation_errors.png").is_file()


# --- reproduce -----------------------------------------------------------------------------------


def test_reproduce_writes_the_paper_figures_and_one_folder_per_scenario(tmp_path):
    out = tmp_path / "paper"
    # every bundled scenario, the sampled-data and MuJoCo ones first compiled here on a fresh clone
    proc = run_cli("reproduce", "--out", out, cwd=tmp_path, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr + proc.stdout
    index = out / "index.html"
    assert index.is_file()
    page = index.read_text(encoding="utf-8")
    assert {p.name for p in out.glob("fig*.png")} == PAPER_FIGURES
    for name in PAPER_FIGURES:
        assert_png(out / name)
        assert name in page, f"index.html does not show {name}"
    names = {path.stem for path in bundled_scenarios()}
    assert {p.name for p in out.iterdir() if p.is_dir()} == names | {"physics-check"}
    physics = (out / "physics-check" / "index.html").read_text(encoding="utf-8")
    assert 'href="physics-check/index.html"' in page
    for name in cli.PHYSICS_CHECK:
        summary = json.loads((out / name / "summary.json").read_text(encoding="utf-8"))
        assert summary["coordinates"] == "wheels"
        for figure in ("mujoco_vs_ideal.png", "mujoco_deviation.png"):
            assert_png(out / "physics-check" / name / figure)
            assert f"{name}/{figure}" in physics
        assert "no slip" in physics
    for name in names:
        folder = out / name
        assert (folder / "results.npz").is_file(), name
        summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
        assert summary["scenario"] == name and summary["status"] == "finished"
        assert_png(folder / "formation_errors.png")
        assert f"{name}/formation_errors.png" in page


# --- inputs that once broke the one-line rule ------------------------------------------------------


def test_error_stays_on_one_line_with_a_newline_in_a_name(tmp_path, capsys):
    scenario = write(tmp_path, edit(BASE, 'leader = "R1"', 'leader = "R\\n9"'))
    code = cli.main(["run", str(scenario), "--out", str(tmp_path / "out")])
    captured = capsys.readouterr()
    assert_bad_input(code, captured.out, captured.err, str(scenario))


def test_out_below_a_file_is_bad_input(tmp_path):
    scenario = write(tmp_path, scenario_text("paper-pe-dynamic", 0.5))
    write(tmp_path, "x\n", "plain-file")
    proc = run_cli("run", scenario, "--out", tmp_path / "plain-file" / "sub", cwd=tmp_path)
    assert_bad_input(proc.returncode, proc.stdout, proc.stderr, "plain-file")


def test_absurd_sample_count_is_bad_input(tmp_path):
    scenario = write(tmp_path, edit(BASE, "duration = 5.0", "duration = 1e12"))
    out = tmp_path / "out"
    proc = run_cli("run", scenario, "--out", out, cwd=tmp_path)
    assert_bad_input(proc.returncode, proc.stdout, proc.stderr, str(scenario))
    assert not out.exists()


def test_a_reference_with_a_singularity_stops_after_max_steps_instead_of_hanging(tmp_path):
    """1/(t - 5.00001) makes the adaptive loop crawl with steps of ~1e-11 s near t = 5 without
    ever growing past the divergence bound: [solver] max_steps turns that into exit code 3."""
    text = with_solver(
        edit(scenario_text("paper-pe-adaptive", 10.0), PE_V, 'v = "1/(t - 5.00001)"'), "max_steps = 20000"
    )
    scenario = write(tmp_path, text)
    out = tmp_path / "out"
    proc = run_cli("run", scenario, "--out", out, cwd=tmp_path)
    assert proc.returncode == 3, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "20000 steps" in lines[0] and "t = " in lines[0]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["solver"]["accepted"] == 20000
