"""Issue 9, inputs: bounded reads (regular files of at most 64 MiB), errors that never quote an
unrelated file, name rules, bounded ``--runs``."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from cli_process import run_cli

from leaderfollower.scenario.bundled import bundled_scenario
from leaderfollower.scenario.toml import MAX_FILE_BYTES

# Runs the command line in a child and prints its exit code, peak resident memory (kB) and the
# processor time it used (s). The memory is VmHWM of /proc (ru_maxrss would keep the high-water
# mark of the forked test process across exec). Processor time, not wall time, so that a loaded
# machine (CI shares its two cores) cannot fail the test, while a read of /dev/zero, which burns
# processor time, does; a hang (a FIFO opened for reading blocks without using the processor)
# hits the wall timeout.
MEASURE = """
import resource, sys
from leaderfollower import cli
code = cli.main(sys.argv[1:])
usage = resource.getrusage(resource.RUSAGE_SELF)
with open("/proc/self/status") as stream:
    peak = next(line.split()[1] for line in stream if line.startswith("VmHWM:"))
print(code, peak, usage.ru_utime + usage.ru_stime, flush=True)
"""
WALL_TIMEOUT = 60.0


def measured(*args: object, cwd: Path) -> tuple[int, float, float, str]:
    """(exit code, peak memory in MB, processor seconds, stderr) of ``leaderfollower ARGS``."""
    proc = subprocess.run(
        [sys.executable, "-c", MEASURE, *map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=WALL_TIMEOUT
    )
    code, peak_kb, seconds = proc.stdout.split()
    return int(code), int(peak_kb) / 1024, float(seconds), proc.stderr


def base_text(duration: float = 1.0) -> str:
    return bundled_scenario("paper-pe-dynamic").read_text().replace("duration = 100.0", f"duration = {duration}")


def table_scenario(tmp_path: Path, file: str) -> Path:
    text = base_text().replace('kind = "expression"', f'kind = "table"\nfile = "{file}"')
    lines = [line for line in text.splitlines() if not line.startswith(("v = ", "omega = "))]
    path = tmp_path / "table.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def hostile(kind: str, tmp_path: Path) -> Path:
    if kind == "dev-zero":
        return Path("/dev/zero")
    if kind == "fifo":
        path = tmp_path / "fifo"
        os.mkfifo(path)
        return path
    if kind == "directory":
        path = tmp_path / "folder"
        path.mkdir()
        return path
    path = tmp_path / "huge"
    with open(path, "wb") as stream:  # 100 MiB, sparse
        stream.truncate(100 * 1024 * 1024)
    return path


KINDS = ["dev-zero", "fifo", "directory", "100-MiB"]


@pytest.fixture(scope="module")
def imports_peak_mb(tmp_path_factory) -> float:
    """Peak memory of the command line refusing a missing file: its imports and nothing else."""
    folder = tmp_path_factory.mktemp("baseline")
    code, peak_mb, _, stderr = measured("run", folder / "missing.toml", "--out", folder / "out", cwd=folder)
    assert code == 2, stderr
    return peak_mb


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc to read peak memory")
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("role", ["scenario", "table"])
def test_a_hostile_file_is_exit_2_within_5_s_and_200_mb(kind, role, tmp_path, imports_peak_mb):
    target = hostile(kind, tmp_path)
    scenario = target if role == "scenario" else table_scenario(tmp_path, str(target))
    out = tmp_path / "out"
    code, peak_mb, seconds, stderr = measured("run", scenario, "--out", out, cwd=tmp_path)
    assert code == 2, stderr
    assert len(stderr.splitlines()) == 1 and "Traceback" not in stderr
    assert seconds < 5.0, f"took {seconds:.1f} s of processor time"
    # Nothing beyond the imports: reading the 64 MiB limit, let alone /dev/zero, would add 64 MB.
    # The imports alone peak at 137 MB on this machine (under the 200 MB), but at 204 MB in
    # one full run of the suite on a fresh clone, so the bound is relative to them, measured here.
    assert peak_mb < imports_peak_mb + 32, f"peaked at {peak_mb:.0f} MB, the imports alone at {imports_peak_mb:.0f}"
    assert not out.exists()
    if kind == "100-MiB":
        assert "64 MiB" in stderr


def test_the_limit_is_64_mib():
    assert MAX_FILE_BYTES == 64 * 1024 * 1024


def test_a_table_that_does_not_parse_names_line_and_column_and_never_quotes_it(tmp_path):
    secret = "daemon:$6$zqxHashThatMustNotLeak:19000:0:99999:7:::"
    (tmp_path / "ref.csv").write_text(f"t,v,omega\n0,1,0\n1,1,0\n{secret}\n2,1,0\n")
    scenario = table_scenario(tmp_path, "ref.csv")
    proc = run_cli("run", scenario, "--out", tmp_path / "out", cwd=tmp_path, timeout=60)
    assert proc.returncode == 2
    assert "line 4, column 1" in proc.stderr
    assert "zqxHash" not in proc.stderr and "daemon" not in proc.stderr and "19000" not in proc.stderr


def test_an_unrelated_file_as_table_is_never_quoted(tmp_path):
    (tmp_path / "passwords").write_text("alice:hunter2\nbob:correct-horse-battery\n")
    scenario = table_scenario(tmp_path, "passwords")
    proc = run_cli("run", scenario, "--out", tmp_path / "out", cwd=tmp_path, timeout=60)
    assert proc.returncode == 2
    assert "hunter2" not in proc.stderr and "horse" not in proc.stderr and "alice" not in proc.stderr
    assert "line 2, column 1" in proc.stderr


# --- names ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "name",
    ["x" * 65, "R 1", "R\\u001b[31m", "R\\u0007", "../up", "é", "", "..", "R/1"],
    ids=["65-chars", "space", "escape", "bell", "slash-dots", "non-ascii", "empty", "dots", "slash"],
)
@pytest.mark.parametrize("where", ["robot", "scenario"])
def test_a_bad_name_is_exit_2_in_one_line_without_control_characters(name, where, tmp_path):
    text = base_text()
    if where == "robot":
        text = text.replace('name = "R4"', f'name = "{name}"').replace('leader = "R4"', f'leader = "{name}"')
    else:
        text = text.replace('name = "paper-pe-dynamic"', f'name = "{name}"')
    (tmp_path / "s.toml").write_text(text)
    proc = run_cli("run", "s.toml", "--out", "out", cwd=tmp_path, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.splitlines()) == 1
    assert all(ch.isprintable() for ch in proc.stderr.rstrip("\n"))
    assert "64" in proc.stderr and "name" in proc.stderr
    assert not (tmp_path / "out").exists()


def test_a_64_character_name_is_accepted():
    from leaderfollower.scenario.types import InitialState, Robot

    robot = Robot(name="a.b-c_" + "x" * 58, leader="reference", initial=InitialState(0, 0, 0), offset=(0.0, 0.0))
    assert robot.name.startswith("a.b")


def test_run_scenarios_of_a_study_keep_names_within_the_limit(paper):
    import dataclasses

    from leaderfollower.scenario.types import MonteCarlo
    from leaderfollower.studies.draws import run_scenario

    scenario = dataclasses.replace(paper("paper-pe-dynamic"), name="n" * 64)
    assert len(run_scenario(scenario, MonteCarlo(), 999_999_999).name) <= 64


# --- --runs --------------------------------------------------------------------------------------


@pytest.mark.parametrize("how", ["option", "table"])
def test_more_than_a_billion_runs_is_exit_2(how, tmp_path):
    text = base_text()
    options = []
    if how == "option":
        options = ["--runs", "1000000001"]
    else:
        text += "\n[montecarlo]\nruns = 1000000000000000000000000000000\n"
    (tmp_path / "s.toml").write_text(text)
    start = time.monotonic()
    proc = run_cli("montecarlo", "s.toml", *options, "--out", "out", cwd=tmp_path, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.splitlines()) == 1 and "runs" in proc.stderr
    assert time.monotonic() - start < 30
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("key", ["controller", "solver.engine"])
def test_a_huge_value_is_not_echoed_whole(key, tmp_path):
    text = base_text()
    huge = "z" * 100_000
    if key == "controller":
        text = text.replace('controller = "dynamic"', f'controller = "{huge}"')
    else:
        text = text.replace("atol = 1e-10", f'atol = 1e-10\nengine = "{huge}"')
    assert huge in text
    (tmp_path / "s.toml").write_text(text)
    proc = run_cli("run", "s.toml", "--out", "out", cwd=tmp_path, timeout=60)
    assert proc.returncode == 2
    assert len(proc.stderr.splitlines()) == 1 and len(proc.stderr) <= 401 + len("leaderfollower: error: ")
    assert key.split(".")[-1] in proc.stderr
