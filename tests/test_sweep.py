"""Sweeps on Dask: a real scheduler and real workers on 127.0.0.1, a worker and a client killed
mid-sweep, resuming, and rows equal bit for bit to the in-process Monte-Carlo of the same point."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

import leaderfollower as lf
from leaderfollower import cli
from leaderfollower.studies.montecarlo import montecarlo
from leaderfollower.studies.sweep import done_chunks, load_sweep, read_rows, read_summary

ROOT = Path(__file__).resolve().parent.parent
DASK = Path(sys.executable).with_name("dask")
CLI = Path(sys.executable).with_name("leaderfollower")


def base_scenario(folder: Path, controller: str = "dynamic", duration: float = 10.0) -> Path:
    """The paper's PE scenario, shortened: a base that sweeps fast."""
    text = (ROOT / "scenarios" / "paper-pe-dynamic.toml").read_text()
    text = text.replace("duration = 100.0", f"duration = {duration}").replace("rtol = 1e-8", "rtol = 1e-6")
    text = text.replace('controller = "dynamic"', f'controller = "{controller}"')
    path = folder / "base.toml"
    path.write_text(text)
    return path


def sweep_file(folder: Path, runs: int = 4, axes: str | None = None, **base) -> Path:
    base_scenario(folder, **base)
    axes = axes or '"defaults.gains.kd" = [5.0, 15.0]\n"excitation.p" = ["10*sin(0.5*t)", "20*sin(0.5*t)"]\n'
    path = folder / "sweep.toml"
    path.write_text(
        f'base = "base.toml"\nname = "test"\n[axes]\n{axes}[montecarlo]\nruns = {runs}\nseed = 3\n'
        "position_spread = 1.0\nheading_spread = 1.0\n"
    )
    return path


def comparable(rows: list[dict]) -> str:
    """Rows as text in which NaN equals NaN, so that two datasets compare bit for bit."""
    return json.dumps(rows, sort_keys=True)


def complete(out: Path, sweep) -> list[dict]:
    rows = read_rows(out)
    keys = [(row["point"], row["run"]) for row in rows]
    assert len(keys) == len(set(keys)), "a run was written twice"
    assert set(keys) == {(p, r) for p in range(len(sweep.points)) for r in range(sweep.runs)}
    return rows


# --- the sweep file ---------------------------------------------------------------------------


def test_a_grid_is_the_cartesian_product_of_the_axes(tmp_path):
    sweep = load_sweep(sweep_file(tmp_path))
    assert sweep.axes == ("defaults.gains.kd", "excitation.p")
    assert sweep.points == (
        (5.0, "10*sin(0.5*t)"),
        (5.0, "20*sin(0.5*t)"),
        (15.0, "10*sin(0.5*t)"),
        (15.0, "20*sin(0.5*t)"),
    )
    scenario = sweep.scenario(3)
    assert all(robot.gains.kd == 15.0 for robot in scenario.robots) and scenario.excitation.p == "20*sin(0.5*t)"


def test_one_robot_can_be_an_axis(tmp_path):
    sweep = load_sweep(sweep_file(tmp_path, axes='"robots.R2.gains.kd" = [3.0, 7.0]\n'))
    kd = [[robot.gains.kd for robot in sweep.scenario(point).robots] for point in range(2)]
    assert kd == [[15.0, 3.0, 15.0, 15.0], [15.0, 7.0, 15.0, 15.0]]


@pytest.mark.parametrize("kind", ["latin", "sobol"])
def test_latin_and_sobol_points_fill_the_box_reproducibly(tmp_path, kind):
    axes = '"defaults.gains.kd" = [5.0, 30.0]\n"defaults.gains.kx" = [0.5, 2.0]\n'
    path = sweep_file(tmp_path, axes=axes)
    path.write_text(path.read_text() + f'[sampling]\nkind = "{kind}"\npoints = 16\nseed = 4\n')
    sweep = load_sweep(path)
    assert len(sweep.points) == 16 and sweep.points == load_sweep(path).points
    kd = [p[0] for p in sweep.points]
    kx = [p[1] for p in sweep.points]
    assert 5.0 <= min(kd) and max(kd) <= 30.0 and 0.5 <= min(kx) and max(kx) <= 2.0
    if kind == "latin":  # one point in each of the 16 strata of every axis
        assert sorted(int((v - 5.0) / 25.0 * 16) for v in kd) == list(range(16))


@pytest.mark.parametrize(
    ("axes", "expected"),
    [
        ('"defaults.gains.kd" = [5.0, -1.0]\n', "axes.defaults.gains.kd = -1.0: makes an invalid scenario"),
        ('"robots.R9.gains.kd" = [5.0]\n', "axes.robots.R9.gains.kd: the base scenario has no robot named 'R9'"),
        ('"defaults.gains.kq" = [5.0]\n', "axes.defaults.gains.kq = 5.0: makes an invalid scenario: defaults.gains"),
        ('"excitation.p" = ["__import__(\'os\')"]\n', "axes.excitation.p = \"__import__('os')\": makes an invalid"),
    ],
)
def test_a_bad_axis_is_refused_before_anything_runs(tmp_path, capsys, axes, expected):
    path = sweep_file(tmp_path, axes=axes)
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and expected in error and str(path) in error
    assert not (tmp_path / "out").exists()


def test_a_folder_that_is_not_empty_is_refused_without_resume(tmp_path, capsys):
    path = sweep_file(tmp_path)
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "notes.txt").write_text("mine")
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "not empty" in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["notes.txt"]


# --- in-process runs --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A sweep run to the end in-process, and its folder."""
    folder = tmp_path_factory.mktemp("finished")
    path = sweep_file(folder)
    out = folder / "out"
    assert cli.main(["sweep", str(path), "--out", str(out), "--chunk", "3", "--workers", "2", "--no-progress"]) == 0
    return load_sweep(path), out


def test_every_run_of_every_point_is_written_once(finished):
    sweep, out = finished
    complete(out, sweep)
    assert done_chunks(out) == set(range(len(sweep.chunks(3))))
    state = json.loads((out / "sweep.json").read_text())
    assert state["digest"] == sweep.digest and state["chunk"] == 3 and len(state["points"]) == 4


def test_runs_of_every_point_share_their_initial_conditions(finished):
    sweep, out = finished
    rows = read_rows(out)
    for run in range(sweep.runs):
        starts = {
            tuple(row[f"R{i}_{c}"] for i in (1, 2, 3, 4) for c in ("x0", "y0", "theta0"))
            for row in rows
            if row["run"] == run
        }
        assert len(starts) == 1  # common random numbers: points differ only by their axes


def test_the_summary_recounts_the_rows(finished):
    sweep, out = finished
    header, summary = read_summary(out)
    assert header[:3] == ["point", "defaults.gains.kd", "excitation.p"]
    rows = read_rows(out)
    for line in summary:
        point = int(line["point"])
        mine = [row for row in rows if row["point"] == point]
        tolerance = sweep.scenario(point).output.settle_tolerance
        converged = [r["status"] == "ok" and all(r[f"R{i}_final_e"] < tolerance for i in (1, 2, 3, 4)) for r in mine]
        assert float(line["fraction_converged"]) == pytest.approx(sum(converged) / len(mine))
        assert int(line["runs"]) == sweep.runs


def test_sweep_plot_draws_a_metric_over_two_axes(finished, tmp_path, capsys):
    _, out = finished
    png = tmp_path / "map.png"
    args = ["sweep-plot", str(out), "--x", "defaults.gains.kd", "--y", "excitation.p"]
    assert cli.main([*args, "--metric", "settle_p90", "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert cli.main([*args, "--metric", "speed", "--out", str(tmp_path / "x.png")]) == 2
    assert "no column 'speed'" in capsys.readouterr().err


def test_a_changed_sweep_file_is_refused_on_resume(finished, tmp_path, capsys):
    sweep, out = finished
    path = Path(sweep.source)
    original = path.read_text()
    try:
        path.write_text(original.replace("runs = 4", "runs = 5"))
        before = sorted(p.name for p in (out / "runs").iterdir())
        assert cli.main(["sweep", str(path), "--out", str(out), "--chunk", "3", "--resume"]) == 2
        assert "changed since the sweep" in capsys.readouterr().err
        assert sorted(p.name for p in (out / "runs").iterdir()) == before
    finally:
        path.write_text(original)


def test_sweep_rows_equal_the_in_process_montecarlo_bit_for_bit(finished):
    sweep, out = finished
    rows = read_rows(out)
    for point in (0, 3):
        scenario = sweep.scenario(point)
        study = montecarlo(scenario, runs=sweep.runs, seed=sweep.spec.seed, workers=1)
        mine = [{k: row[k] for k in study.columns} for row in rows if row["point"] == point]
        assert comparable(mine) == comparable([dict(r) for r in study.rows])


# --- a real cluster: scheduler and workers as processes on 127.0.0.1 --------------------------


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class Cluster:
    """``dask scheduler`` and ``dask worker`` processes on loopback, stopped at the end."""

    def __init__(self, folder: Path, workers: int = 2) -> None:
        self.logs = folder
        self.workers: list[subprocess.Popen] = []
        scheduler_file = folder / "scheduler.json"  # port 0: the scheduler binds a free port itself
        options = ["--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file", str(scheduler_file)]
        self.scheduler = self._start("scheduler", ["scheduler", *options])
        try:
            self.address = self._address(scheduler_file)
            self.workers = [
                self._start(f"worker{k}", ["worker", self.address, "--nthreads", "1", "--no-nanny", "--host",
                                           "127.0.0.1", "--no-dashboard", "--name", f"w{k}"])
                for k in range(workers)
            ]  # fmt: skip
            self.wait_for(workers)
        except BaseException:
            self.stop()  # no process outlives a cluster that failed to start
            raise

    def _address(self, scheduler_file: Path, timeout: float = 60.0) -> str:
        """The address the scheduler wrote into its file (a loopback address)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.scheduler.poll() is not None:
                raise RuntimeError(f"the scheduler exited; see {self.logs / 'scheduler.log'}")
            try:
                address = json.loads(scheduler_file.read_text())["address"]
            except (OSError, ValueError, KeyError):  # not written yet, or written half
                time.sleep(0.1)
                continue
            assert address.startswith("tcp://127.0.0.1:"), address
            return address
        raise TimeoutError(f"the scheduler wrote no address in {timeout:.0f} s")

    def _start(self, name: str, args: list[str]) -> subprocess.Popen:
        log = open(self.logs / f"{name}.log", "w")  # noqa: SIM115 (closed with the process)
        return subprocess.Popen([str(DASK), *args], stdout=log, stderr=subprocess.STDOUT, start_new_session=True)

    def wait_for(self, count: int, timeout: float = 120.0) -> None:
        from distributed import Client

        with Client(self.address, timeout="60s") as client:
            client.wait_for_workers(count, timeout=timeout)

    def stop(self) -> None:
        for process in [*self.workers, self.scheduler]:
            if process.poll() is None:
                process.terminate()
        for process in [*self.workers, self.scheduler]:
            try:
                process.wait(timeout=15)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(timeout=15)


@pytest.fixture
def cluster(tmp_path):
    running = Cluster(tmp_path)
    yield running
    running.stop()


def _default_ctrl_c() -> None:
    """In the child: Ctrl-C at its default, whatever this process inherited. A suite started in the
    background of a non-interactive shell (``.ci/run &``) has SIGINT ignored, children inherit
    that, and Python then installs no KeyboardInterrupt handler: the sweep would never see Ctrl-C."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start_sweep(path: Path, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [str(CLI), "sweep", str(path), "--out", str(out), "--chunk", "1", "--no-progress", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        preexec_fn=_default_ctrl_c,
    )  # fmt: skip


def wait_for_parts(out: Path, count: int, process: subprocess.Popen, timeout: float = 300.0) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        done = len(done_chunks(out))
        if done >= count or process.poll() is not None:
            return done
        time.sleep(0.02)
    raise AssertionError(f"fewer than {count} parts after {timeout} s")


def long_sweep(folder: Path, runs: int = 12, duration: float = 20.0) -> Path:
    """2 × runs chunks of one adaptive run each: long enough to kill something in the middle."""
    return sweep_file(
        folder, runs=runs, axes='"defaults.gains.kd" = [10.0, 20.0]\n', controller="adaptive", duration=duration
    )


def test_a_killed_worker_loses_no_run_and_duplicates_none(cluster, tmp_path):
    path, out = long_sweep(tmp_path), tmp_path / "out"
    sweep = load_sweep(path)
    process = start_sweep(path, out, "--scheduler", cluster.address)
    done_at_kill = wait_for_parts(out, 2, process)
    os.kill(cluster.workers[0].pid, signal.SIGKILL)
    assert done_at_kill < len(sweep.chunks(1)), "the sweep ended before the worker was killed"
    stdout, stderr = process.communicate(timeout=600)
    assert process.returncode == 0, stderr[-3000:]
    assert cluster.workers[0].wait(timeout=10) == -signal.SIGKILL
    rows = complete(out, sweep)
    # and the rows are those of the in-process Monte-Carlo of the same point and seed
    study = montecarlo(sweep.scenario(1), runs=sweep.runs, seed=sweep.spec.seed, workers=1)
    mine = [{k: row[k] for k in study.columns} for row in rows if row["point"] == 1]
    assert comparable(mine) == comparable([dict(r) for r in study.rows])


def test_a_killed_client_resumes_to_the_dataset_of_an_uninterrupted_sweep(tmp_path):
    path = long_sweep(tmp_path)
    sweep = load_sweep(path)
    whole = tmp_path / "whole"
    assert cli.main(["sweep", str(path), "--out", str(whole), "--chunk", "1", "--workers", "2", "--no-progress"]) == 0
    out = tmp_path / "killed"
    process = start_sweep(path, out, "--workers", "2")
    done_at_kill = wait_for_parts(out, 3, process)
    os.killpg(process.pid, signal.SIGKILL)
    process.communicate(timeout=60)
    assert 0 < done_at_kill < len(sweep.chunks(1)), "the sweep ended before the client was killed"
    assert len(done_chunks(out)) < len(sweep.chunks(1))
    assert cli.main(["sweep", str(path), "--out", str(out), "--chunk", "1", "--resume", "--no-progress"]) == 0
    assert not [p for p in (out / "runs").iterdir() if not p.name.startswith("part-")]
    assert comparable(complete(out, sweep)) == comparable(complete(whole, sweep))
    assert (out / "summary.csv").read_text() == (whole / "summary.csv").read_text()


def test_ctrl_c_keeps_the_finished_chunks_and_resume_completes_them(tmp_path):
    # 72 chunks: what is left after the second part outlasts any pause of this process
    path = long_sweep(tmp_path, runs=36)
    sweep = load_sweep(path)
    out = tmp_path / "out"
    process = start_sweep(path, out, "--workers", "1")
    at_signal = wait_for_parts(out, 2, process)
    running = process.poll() is None
    os.killpg(process.pid, signal.SIGINT)
    stdout, stderr = process.communicate(timeout=120)
    assert running, f"the sweep ended before the Ctrl-C, with {at_signal} parts: {stderr[-2000:]}"
    assert process.returncode == 130, (
        f"exit {process.returncode}; {at_signal} parts at the Ctrl-C, {len(done_chunks(out))} after; "
        f"stdout {stdout[-500:]!r}; stderr {stderr[-2000:]!r}"
    )
    assert "--resume finishes the sweep" in stderr and "Traceback" not in stderr
    kept = done_chunks(out)
    assert 0 < len(kept) < len(sweep.chunks(1))
    assert cli.main(["sweep", str(path), "--out", str(out), "--chunk", "1", "--resume", "--no-progress"]) == 0
    complete(out, sweep)
    assert math.isclose(len(read_rows(out)), len(sweep.points) * sweep.runs)


def test_an_unreachable_scheduler_is_bad_input(tmp_path, capsys):
    path = sweep_file(tmp_path)
    code = cli.main(
        ["sweep", str(path), "--out", str(tmp_path / "out"), "--scheduler", f"tcp://127.0.0.1:{free_port()}"]
    )
    assert code == 2 and "cannot reach" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_the_base_may_be_a_bundled_name(tmp_path):
    path = tmp_path / "sweep.toml"
    path.write_text('base = "setpoint"\n[axes]\n"defaults.gains.kx" = [1.0, 2.0]\n')
    sweep = load_sweep(path)
    assert sweep.scenario(1).name == lf.load_scenario("setpoint").name and sweep.runs == 100
