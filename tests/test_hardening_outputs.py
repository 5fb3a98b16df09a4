"""Issue 9, outputs: no write through a symlink, one writer per --out, results that never mix,
and a full disk that leaves nothing half-written (``leaderfollower.engine.outputs``)."""

from __future__ import annotations

import csv
import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest
from cli_process import run_cli

from leaderfollower.engine import outputs
from leaderfollower.engine.outputs import MANIFEST, OutputError, OutputFolder, atomic_write
from leaderfollower.scenario.bundled import bundled_scenario

TIMEOUT = 300
RUN_FILES = {
    "results.npz", "summary.json", "reference_velocities.png", "formation_errors.png", "velocity_errors.png",
    "paths.png", "torques.png", "rho.png", "formation.gif", "report.html", "plotly.min.js",
}  # fmt: skip


def cli(*args: object, cwd: Path) -> subprocess.CompletedProcess:
    return run_cli(*args, cwd=cwd, timeout=TIMEOUT)


def short(tmp_path: Path, name: str = "paper-pe-dynamic", duration: float = 1.0, file: str = "s.toml") -> Path:
    text = bundled_scenario(name).read_text(encoding="utf-8").replace("duration = 100.0", f"duration = {duration}")
    path = tmp_path / file
    path.write_text(text, encoding="utf-8")
    return path


def listing(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if not p.is_dir()}


def manifest(folder: Path) -> dict:
    return json.loads((folder / MANIFEST).read_text(encoding="utf-8"))


def one_error_line(proc: subprocess.CompletedProcess) -> str:
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    return lines[0]


# --- symlinks -----------------------------------------------------------------------------------


def test_a_symlink_at_every_name_run_writes_is_replaced_never_written_through(tmp_path):
    scenario = short(tmp_path, "paper-pe-adaptive")
    out = tmp_path / "out"
    out.mkdir()
    victims = tmp_path / "victims"
    victims.mkdir()
    names = RUN_FILES | {"parameter_errors.png", MANIFEST}
    planted = names | {f"{n}.partial" for n in names} | {f"{n}.partial.png" for n in names}
    planted |= {f".index-{n}" for n in names}
    for k, name in enumerate(sorted(planted)):
        victim = victims / f"victim{k}"
        victim.write_text(f"precious {k}\n")
        (out / name).symlink_to(victim)
    proc = cli("run", scenario, "--out", out, "--force", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    for k, _ in enumerate(sorted(planted)):
        assert (victims / f"victim{k}").read_text() == f"precious {k}\n"
    for name in names:
        assert (out / name).is_file() and not (out / name).is_symlink(), name
    assert np.load(out / "results.npz")["t"].size == 21


def test_a_symlinked_out_or_a_symlink_inside_its_path_is_refused(tmp_path):
    scenario = short(tmp_path)
    real = tmp_path / "real"
    real.mkdir()
    (tmp_path / "link").symlink_to(real)
    for out in (tmp_path / "link", tmp_path / "link" / "below"):
        proc = cli("run", scenario, "--out", out, cwd=tmp_path)
        assert proc.returncode == 2
        assert "symbolic link" in one_error_line(proc)
        assert list(real.iterdir()) == []


def test_a_symlinked_subfolder_is_never_written_through(tmp_path):
    victim = tmp_path / "victim"
    victim.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    (out / "sub").symlink_to(victim)
    with pytest.raises(OutputError, match="symbolic link"):
        with OutputFolder(out, "test", force=True):
            atomic_write(out / "sub" / "file.txt", b"data")
    assert list(victim.iterdir()) == []


def test_atomic_write_outside_a_command_replaces_a_symlink_and_leaves_no_temporary_file(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    (tmp_path / "target.txt").symlink_to(victim)
    atomic_write(tmp_path / "target.txt", b"new")
    assert victim.read_text() == "precious"
    assert (tmp_path / "target.txt").read_bytes() == b"new" and not (tmp_path / "target.txt").is_symlink()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["target.txt", "victim.txt"]


# --- one writer per folder, results that never mix ----------------------------------------------


def test_two_concurrent_runs_on_one_out_exactly_one_succeeds_and_its_results_alone_remain(tmp_path):
    first = short(tmp_path, "paper-pe-dynamic", 3.0, "first.toml")
    second = short(tmp_path, "setpoint", 3.0, "second.toml")
    out = tmp_path / "out"
    command = [sys.executable, "-m", "leaderfollower.cli", "run"]
    procs = [
        subprocess.Popen([*command, str(path), "--out", str(out)], cwd=tmp_path, stderr=subprocess.PIPE, text=True)
        for path in (first, second)
    ]
    codes = [proc.wait(timeout=TIMEOUT) for proc in procs]
    errors = [proc.stderr.read() for proc in procs]
    assert sorted(codes) == [0, 2], errors
    loser = errors[codes.index(2)]
    assert len(loser.splitlines()) == 1 and "--out" in loser
    winner = ("paper-pe-dynamic", "setpoint")[codes.index(0)]
    summary = json.loads((out / "summary.json").read_text())
    with np.load(out / "results.npz") as data:
        meta = json.loads(str(data["meta"]))
    assert summary["scenario"] == meta["scenario"] == winner
    written = manifest(out)
    assert written["complete"] is True
    assert listing(out) == {entry["path"] for entry in written["files"]} | {MANIFEST}


def test_a_second_run_into_one_folder_is_refused_and_with_force_leaves_no_file_of_the_first(tmp_path):
    adaptive = short(tmp_path, "paper-pe-adaptive", 1.0, "adaptive.toml")
    dynamic = short(tmp_path, "paper-pe-dynamic", 1.0, "dynamic.toml")
    out = tmp_path / "out"
    assert cli("run", adaptive, "--out", out, cwd=tmp_path).returncode == 0
    assert (out / "parameter_errors.png").is_file()
    before = {name: (out / name).read_bytes() for name in listing(out)}

    refused = cli("run", dynamic, "--out", out, cwd=tmp_path)
    assert refused.returncode == 2
    assert "--force" in one_error_line(refused)
    assert {name: (out / name).read_bytes() for name in listing(out)} == before

    forced = cli("run", dynamic, "--out", out, "--force", cwd=tmp_path)
    assert forced.returncode == 0, forced.stderr
    assert not (out / "parameter_errors.png").exists()
    assert listing(out) == RUN_FILES | {MANIFEST}
    assert json.loads((out / "summary.json").read_text())["controller"] == "dynamic"
    # every file is in the manifest, those the second process drew (animation, torques, ρ) too
    assert {entry["path"] for entry in manifest(out)["files"]} == RUN_FILES
    for entry in manifest(out)["files"]:
        import hashlib

        assert hashlib.sha256((out / entry["path"]).read_bytes()).hexdigest() == entry["sha256"]


def test_force_refuses_to_remove_a_file_changed_since_it_was_written(tmp_path):
    out = tmp_path / "out"
    with OutputFolder(out, "test"):
        atomic_write(out / "a.txt", b"one")
        atomic_write(out / "b.txt", b"two")
    (out / "b.txt").write_bytes(b"edited by hand")
    with pytest.raises(OutputError, match="changed"):
        with OutputFolder(out, "test", force=True):
            pass
    assert (out / "a.txt").read_bytes() == b"one" and (out / "b.txt").read_bytes() == b"edited by hand"


def test_a_folder_of_other_files_is_refused_without_force(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match="not written by leaderfollower"):
        with OutputFolder(out, "test"):
            pass
    assert listing(out) == {"notes.txt"}


def test_a_failed_command_removes_what_it_wrote_and_the_folder_it_created(tmp_path):
    out = tmp_path / "new" / "out"
    with pytest.raises(RuntimeError):
        with OutputFolder(out, "test"):
            atomic_write(out / "a.txt", b"one")
            atomic_write(out / "sub" / "b.txt", b"two")
            raise RuntimeError("boom")
    assert not (tmp_path / "new").exists()


# --- disk full ------------------------------------------------------------------------------------


def test_disk_full_while_writing_removes_the_temporary_file_and_keeps_the_old_one(tmp_path, monkeypatch):
    target = tmp_path / "data.bin"
    target.write_bytes(b"old")

    def full(stream):
        stream.write(b"x" * 10)
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OSError) as caught:
        atomic_write(target, full)
    assert outputs.disk_full(caught.value)
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data.bin"]


def test_a_streamed_table_keeps_whole_rows_when_the_disk_fills(tmp_path, monkeypatch):
    from leaderfollower.engine.outputs import StreamedFile

    stream = StreamedFile(tmp_path / "rows.csv")
    assert stream.append(b"a,b\n") and stream.append(b"1,2\n")
    real_write = os.write
    calls = []

    def half_then_full(fd, data):
        calls.append(len(data))
        if len(calls) == 1:
            return real_write(fd, bytes(data[:3]))  # a partial write, then the disk is full
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(outputs.os, "write", half_then_full)
    assert not stream.append(b"3,4\n5,6\n")
    monkeypatch.setattr(outputs.os, "write", real_write)
    stream.commit()
    assert (tmp_path / "rows.csv").read_bytes() == b"a,b\n1,2\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rows.csv"]


@pytest.fixture
def small_disk(tmp_path):
    """A tmpfs of 1 MiB (needs root and mount; skipped with the reason otherwise)."""
    mount = tmp_path / f"disk-{uuid.uuid4().hex[:6]}"
    mount.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root and mount(8)")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mount)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode(errors='replace').strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", str(mount)], check=False)


def fill(disk: Path, leave: int) -> None:
    """Fill ``disk`` up to ``leave`` free bytes."""
    free = shutil.disk_usage(disk).free - leave
    with open(disk / "filler", "wb") as stream:
        stream.write(b"\0" * max(free, 0))


def test_run_on_a_full_disk_exits_2_and_leaves_what_was_there(small_disk, tmp_path):
    scenario = short(tmp_path, "paper-pe-adaptive", 5.0)
    (small_disk / "before.txt").write_text("kept")
    fill(small_disk, 150_000)  # room for the results and a few figures, not for all
    out = small_disk / "out"
    proc = cli("run", scenario, "--out", out, cwd=tmp_path)
    assert proc.returncode == 2
    assert "disk is full" in one_error_line(proc)
    assert sorted(p.name for p in small_disk.iterdir()) == ["before.txt", "filler"]
    assert (small_disk / "before.txt").read_text() == "kept"


def test_montecarlo_on_a_full_disk_keeps_the_rows_written_before(small_disk, tmp_path):
    scenario = short(tmp_path, "paper-pe-dynamic", 0.5)
    fill(small_disk, 40_000)
    out = small_disk / "mc"
    proc = cli("montecarlo", scenario, "--runs", "5000", "--no-progress", "--out", out, cwd=tmp_path)
    assert proc.returncode == 2
    assert "disk is full" in one_error_line(proc)
    with open(out / "runs.csv", newline="") as stream:
        rows = list(csv.DictReader(stream))
    assert 1 <= len(rows) < 5000
    assert [int(row["run"]) for row in rows] == list(range(len(rows)))
    assert all(row["status"] == "ok" and float(row["R1_final_e"]) >= 0 for row in rows)
    assert not [p for p in out.iterdir() if p.name.endswith(".partial")]


def _write_then_press_ctrl_c(stream) -> None:
    stream.write(b"whole")
    os.kill(os.getpid(), signal.SIGINT)  # held by the write, delivered after it


def test_ctrl_c_during_a_write_lands_after_the_file_is_in_the_manifest(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt), OutputFolder(out, "run"):
        atomic_write(out / "a.txt", b"first")
        atomic_write(out / "b.txt", _write_then_press_ctrl_c)
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["complete"] is False
    assert sorted(entry["path"] for entry in manifest["files"]) == ["a.txt", "b.txt"]
    assert (out / "b.txt").read_bytes() == b"whole"


def test_a_signal_during_a_childs_write_lands_after_the_file_is_listed(tmp_path, monkeypatch):
    """A drawing child reports the files it wrote: one whose write was cut by Ctrl-C is listed."""
    monkeypatch.setattr(outputs, "_active", None)
    monkeypatch.setattr(outputs, "_written_in_child", [])  # as detach_for_child, undone after the test
    with pytest.raises(KeyboardInterrupt):
        atomic_write(tmp_path / "drawn.png", _write_then_press_ctrl_c)
    assert outputs.written_in_child() == [tmp_path / "drawn.png"]
    assert (tmp_path / "drawn.png").read_bytes() == b"whole"
