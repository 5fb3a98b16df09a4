"""Compiling is said, ticks, stops on Ctrl-C or SIGTERM at once, is done once, and is timed apart
from the solver."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from leaderfollower import cli
from leaderfollower.engine import warm


def _fresh_cache_command(tmp_path, *args):
    """The command line as a child process with an empty Numba cache of its own: it must compile."""
    environment = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"), PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, "-m", "leaderfollower.cli", *map(str, args)],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=environment,
        start_new_session=True,  # a signal for it alone, as a terminal's Ctrl-C reaches its group
    )


@pytest.mark.parametrize(("number", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_while_compiling_stops_the_command_within_two_seconds(tmp_path, number, code):
    out = tmp_path / "run"
    process = _fresh_cache_command(tmp_path, "run", "paper-pe-dynamic", "--out", out)
    first = process.stderr.readline()  # the notice comes before any compiling
    assert first.startswith("leaderfollower: compiling the compiled engine (dynamic): once for this environment")
    time.sleep(3.0)  # well into the compilation (it takes tens of seconds)
    assert process.poll() is None
    sent = time.monotonic()
    os.killpg(process.pid, number)
    try:
        process.wait(timeout=10)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    waited = time.monotonic() - sent
    assert process.returncode == code
    assert waited < 2.0, f"acted on the signal after {waited:.1f} s"
    assert not (out / "results.npz").exists()


def test_the_notice_says_what_it_compiles_and_how_long_it_took_last_time(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    warm._record_times({"ensemble-adaptive": 83.4, "scalar-adaptive": 19.0})
    assert warm.last_times() == {"ensemble-adaptive": 83.4, "scalar-adaptive": 19.0}
    monkeypatch.setattr(warm, "is_cached", lambda kernel: kernel == "scalar-adaptive")
    compiled = []
    monkeypatch.setattr(warm, "_compile_in_child", lambda kernels, progress: compiled.append(kernels) or {})
    lines = []
    warm.ensure_compiled(["scalar-adaptive", "ensemble-adaptive"], notice=lines.append)
    assert compiled == [["ensemble-adaptive"]]  # only what the cache lacks
    assert lines == [
        "leaderfollower: compiling the ensemble engine (adaptive): once for this environment, later commands "
        "load it; it took 83 s last time"
    ]
    lines.clear()
    monkeypatch.setattr(warm, "is_cached", lambda kernel: True)
    warm.ensure_compiled(["scalar-adaptive", "ensemble-adaptive"], notice=lines.append)
    assert lines == []  # nothing to compile: nothing said


def test_warmup_leaves_every_kernel_in_the_cache(capsys):
    """`make test` runs `leaderfollower warmup` first: every kernel is then in Numba's cache."""
    assert cli.main(["warmup", "--no-progress"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == len(warm.KERNELS)
    for kernel, line in zip(warm.KERNELS, lines, strict=True):
        assert line.startswith(warm.describe(kernel) + ": ")
        assert warm.is_cached(kernel), kernel


def test_the_summary_times_loading_apart_from_the_solver(tmp_path):
    from cli_process import run_cli

    done = run_cli("run", "paper-pe-dynamic", "--out", tmp_path / "run", "--no-animation", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    solver = json.loads((tmp_path / "run" / "summary.json").read_text())["solver"]
    # a fresh process: its kernel comes from Numba's cache (compiled before, if it was not there)
    assert solver["compile_s"] == 0.0 and solver["load_s"] > 0.0
    assert solver["wall_s"] > 0.0


def test_a_compiled_function_is_compiled_once_per_signature_not_per_constant():
    """Numba would compile a callee once per literal value of its constant arguments (the stage loop
    is called with 0, 1 and 13 as its first stage): the package's decorator types them plainly."""
    from leaderfollower._jit import jit

    @jit
    def callee(first, x):
        return x * first

    @jit
    def caller(x):
        return callee(0, x) + callee(1, x) + callee(13, x)

    assert caller(2.0) == 28.0
    assert [tuple(str(t) for t in signature) for signature in callee.signatures] == [("int64", "float64")]


def test_a_run_compiles_one_copy_of_its_controllers_vector_field(tmp_path):
    """The steps, the initial step, the dense output and the samples' signals all go through one
    machine code of the stage loop: after a run (and whatever ran before it), Numba's cache holds
    one overload of it per controller and system, where the calls' constants would make three."""
    from cli_process import run_cli

    from leaderfollower.engine import dop853

    done = run_cli("run", "paper-pe-dynamic", "--out", tmp_path / "run", "--no-animation", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    stage_loops = [getattr(dop853, name) for name in dir(dop853) if name.startswith("_stages_")]
    overloads = {loop.__name__: len(loop._cache._cache_file._load_index()) for loop in stage_loops}
    assert len(overloads) == 6 and overloads["_stages_fleet_dynamic"] == 1, overloads
    assert max(overloads.values()) == 1, overloads


def test_a_failed_compiling_child_is_said_and_the_command_compiles_itself(monkeypatch):
    """A child that fails (here: it does not know the kernel and exits 2) is not taken for a
    compiled kernel: the command says so in one line and compiles in its own process, where an
    error would be raised."""
    assert warm._compile_in_child(["no-such-kernel"], progress=False) is None
    compiled, lines = [], []
    monkeypatch.setattr(warm, "is_cached", lambda kernel: False)
    monkeypatch.setattr(warm, "_compile_in_child", lambda kernels, progress: None)
    monkeypatch.setattr(warm, "compile_here", lambda kernel: compiled.append(kernel) or 1.5)
    monkeypatch.setattr(warm, "_record_times", lambda times: None)
    times = warm.ensure_compiled(["scalar-dynamic"], notice=lines.append, progress=False)
    assert compiled == ["scalar-dynamic"] and times == {"scalar-dynamic": 1.5}
    assert len(lines) == 2 and "failed" in lines[1] and warm.describe("scalar-dynamic") in lines[1]
