"""Issue 9, runs: divergence at the first step, the last-resort handler, interrupts (Ctrl-C any
number of times, SIGTERM), flat memory in ``--runs``, and ``Result.summary()`` against a plain
recomputation."""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from cli_process import run_cli

from leaderfollower import cli
from leaderfollower.engine.results import SETTLE_TOLERANCE, Result
from leaderfollower.scenario.bundled import bundled_scenario

TIMEOUT = 300
PE_V = 'v = "1 + 0.5*sin(0.2*t)"'


def scenario_file(tmp_path: Path, v: str | None = None, duration: float = 5.0, extra: str = "") -> Path:
    text = bundled_scenario("paper-pe-dynamic").read_text().replace("duration = 100.0", f"duration = {duration}")
    if v is not None:
        assert PE_V in text
        text = text.replace(PE_V, f'v = "{v}"')
    path = tmp_path / "s.toml"
    path.write_text(text + extra)
    return path


def cli_run(*args: object, cwd: Path) -> subprocess.CompletedProcess:
    return run_cli(*args, cwd=cwd, timeout=TIMEOUT)


def stop_time(line: str) -> float:
    match = re.search(r"\bt = ([-+0-9.eE]+) s\b", line)
    assert match, line
    return float(match.group(1))


def read_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as stream:
        return list(csv.DictReader(stream))


# --- divergence -----------------------------------------------------------------------------------


@pytest.mark.parametrize(("v", "window"), [("1e300", (0.0, 0.0)), ("1/(t-pi)", (3.0, np.pi + 1e-6))])
def test_a_reference_that_blows_up_is_exit_3_in_one_line_naming_it_and_the_time(v, window, tmp_path):
    scenario = scenario_file(tmp_path, v)
    proc = cli_run("run", scenario, "--out", tmp_path / "out", cwd=tmp_path)
    assert proc.returncode == 3, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    assert "the reference" in lines[0] and "robot 'R1'" in lines[0]
    assert window[0] <= stop_time(lines[0]) <= window[1]
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"] == "diverged" and summary["t_final"] is not None
    with np.load(tmp_path / "out" / "results.npz") as data:
        assert data["t"].size >= 1 and data["t"][0] == 0.0


def test_a_reference_that_blows_up_at_once_gives_diverged_rows_with_their_time(tmp_path):
    scenario = scenario_file(tmp_path, "1e300")
    out = tmp_path / "mc"
    proc = cli_run("montecarlo", scenario, "--runs", "3", "--no-progress", "--out", out, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    rows = read_rows(out / "runs.csv")
    assert len(rows) == 3
    for row in rows:
        assert row["status"] == "diverged" and float(row["t_stop"]) == 0.0
        assert "the reference" in row["message"]
        assert all(row[f"R{i}_final_e"] != "" for i in range(1, 5))  # |e(0)|, not a blank cell


def test_the_first_sample_of_a_run_that_stops_at_once_is_the_initial_state(paper):
    import dataclasses

    from leaderfollower.engine.simulation import simulate
    from leaderfollower.scenario.types import ExpressionReference

    scenario = dataclasses.replace(
        paper("paper-pe-dynamic"), duration=2.0, reference=ExpressionReference(v="1e300", omega="0")
    )
    for engine in ("compiled",):
        result = simulate(scenario, engine=engine)
        assert result.status == "diverged" and result.t.tolist() == [0.0]
        assert result.x[0].tolist() == [robot.initial.x for robot in scenario.robots]
        assert result.theta[0].tolist() == [robot.initial.theta for robot in scenario.robots]


# --- the last resort ----------------------------------------------------------------------------


def test_an_unexpected_exception_is_exit_4_one_line_and_a_log_with_the_traceback(tmp_path, capsys, monkeypatch):
    scenario = scenario_file(tmp_path, duration=1.0)
    monkeypatch.setenv("TMPDIR", str(tmp_path))

    def broken(scenario, engine):
        raise ZeroDivisionError("an unexpected bug")

    monkeypatch.setattr(cli, "_simulate", broken)
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    code = cli.main(["run", str(scenario), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 4
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    log = Path(re.search(r"the traceback is in (\S+?);", err).group(1))
    assert log.parent == tmp_path
    text = log.read_text()
    assert "Traceback" in text and "ZeroDivisionError: an unexpected bug" in text and "def broken" not in err
    assert not (tmp_path / "out").exists()  # the command's folder is rolled back


# --- interrupts -----------------------------------------------------------------------------------


def start_study(tmp_path: Path, runs: int = 100000) -> tuple[subprocess.Popen, Path]:
    scenario = scenario_file(tmp_path, duration=2.0, extra=f"\n[montecarlo]\nruns = {runs}\nseed = 1\n")
    out = tmp_path / "out"
    process = subprocess.Popen(
        [sys.executable, "-m", "leaderfollower.cli", "montecarlo", str(scenario), "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    return process, out


def wait_for_progress(process: subprocess.Popen, runs: int, seconds: float = 120) -> None:
    """Read the progress bar on stderr until it shows at least ``runs`` finished runs."""
    deadline = time.monotonic() + seconds
    seen = b""
    while time.monotonic() < deadline:
        chunk = process.stderr.read1(4096)
        if not chunk:
            break
        seen += chunk
        counts = [int(done) for done in re.findall(rb"(\d+)/\d+ \[", seen[-4096:])]
        if counts and max(counts) >= runs:
            return
    raise AssertionError(seen[-500:])


@pytest.mark.parametrize("presses", [1, 3, 5])
def test_ctrl_c_pressed_several_times_keeps_every_finished_row(presses, tmp_path):
    process, out = start_study(tmp_path)
    wait_for_progress(process, 20)
    for _ in range(presses):
        process.send_signal(signal.SIGINT)
        time.sleep(0.3)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 130, stderr.decode()[-2000:]
    assert b"Traceback" not in stderr
    rows = read_rows(out / "runs.csv")
    assert 20 <= len(rows) < 100000
    assert [int(row["run"]) for row in rows] == sorted(int(row["run"]) for row in rows)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["runs"] == len(rows)
    assert not [p for p in out.iterdir() if p.name.endswith(".partial")]


def test_sigterm_stops_a_study_like_ctrl_c_with_exit_143(tmp_path):
    process, out = start_study(tmp_path)
    wait_for_progress(process, 10)
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 143, stderr.decode()[-2000:]
    rows = read_rows(out / "runs.csv")
    assert len(rows) >= 10
    assert json.loads((out / "summary.json").read_text())["runs"] == len(rows)


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as stream:
        for line in stream:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc to read memory")
def test_two_million_runs_keep_memory_flat_and_stop_cleanly(tmp_path):
    scenario = scenario_file(tmp_path, duration=0.5)
    out = tmp_path / "out"
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "leaderfollower.cli",
            "montecarlo",
            str(scenario),
            "--runs",
            "2000000",
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    wait_for_progress(process, 1)
    peak = 0.0
    start = time.monotonic()
    while time.monotonic() - start < 20:
        peak = max(peak, rss_mb(process.pid))
        time.sleep(0.5)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 130, stderr.decode()[-2000:]
    assert peak < 500, f"{peak:.0f} MB"
    rows = read_rows(out / "runs.csv")
    assert len(rows) > 100
    assert json.loads((out / "summary.json").read_text())["runs"] == len(rows)


# --- summary() --------------------------------------------------------------------------------------


def random_result(robots: int, samples: int, seed: int = 0) -> Result:
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 10.0, samples)
    decay = np.exp(-t)[:, None, None]
    shape2, shape3 = (samples, robots, 2), (samples, robots, 3)
    return Result(
        scenario_name="random", controller="adaptive", t=t,
        names=np.array([f"r{i}" for i in range(robots)]), leaders=np.array(["reference"] * robots),
        x=rng.normal(size=(samples, robots)), y=rng.normal(size=(samples, robots)),
        theta=rng.normal(size=(samples, robots)), v=rng.normal(size=(samples, robots)),
        omega=rng.normal(size=(samples, robots)), rho=rng.random((samples, robots)),
        e=rng.normal(size=shape3) * decay * rng.uniform(0.1, 10, (1, robots, 1)),
        eta_tilde=rng.normal(size=shape2), tau=rng.normal(size=shape2), theta_hat=rng.normal(size=shape3),
        reference=rng.normal(size=(samples, 5)), params=rng.normal(size=(robots, 3)),
    )  # fmt: skip


def test_summary_agrees_with_a_plain_recomputation():
    result = random_result(robots=7, samples=301)
    summary = result.summary()
    for i, robot in enumerate(summary["robots"]):
        e = np.sqrt((result.e[:, i, :] ** 2).sum(axis=1))
        assert robot["final_e"] == pytest.approx(e[-1], rel=1e-14)
        assert robot["final_eta_tilde"] == pytest.approx(np.hypot(*result.eta_tilde[-1, i]), rel=1e-14)
        assert robot["peak_tau"] == pytest.approx(np.hypot(result.tau[:, i, 0], result.tau[:, i, 1]).max(), rel=1e-14)
        theta_tilde = np.sqrt(((result.theta_hat[-1, i] - result.params[i]) ** 2).sum())
        assert robot["final_theta_tilde"] == pytest.approx(theta_tilde, rel=1e-14)
        outside = np.flatnonzero(e >= SETTLE_TOLERANCE)
        settle = (
            None if outside.size and outside[-1] == e.size - 1 else result.t[outside[-1] + 1 if outside.size else 0]
        )
        assert robot["settle_time"] == settle


def test_ctrl_c_just_after_the_study_ends_still_writes_its_rows(tmp_path, monkeypatch, capsys):
    """A press that lands after the study has returned (its own hold of Ctrl-C over) and before
    runs.csv is written waits for the rows and the summary: exit 130 with every row kept."""
    from leaderfollower.studies import montecarlo as studies  # noqa: PLC0415

    real = studies.montecarlo

    def pressed_on_return(*args, **kwargs):
        study = real(*args, **kwargs)
        os.kill(os.getpid(), signal.SIGINT)
        return study

    monkeypatch.setattr(studies, "montecarlo", pressed_on_return)
    out = tmp_path / "mc"
    path = scenario_file(tmp_path, duration=0.5)
    code = cli.main(["montecarlo", str(path), "--runs", "6", "--workers", "1", "--no-progress", "--out", str(out)])
    assert code == cli.EXIT_INTERRUPTED
    assert [int(row["run"]) for row in read_rows(out / "runs.csv")] == list(range(6))
    assert json.loads((out / "summary.json").read_text())["runs"] == 6
    assert capsys.readouterr().err.strip().splitlines() == ["leaderfollower: interrupted"]
