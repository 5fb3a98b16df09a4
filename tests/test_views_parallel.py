"""The second drawing process of ``run`` (views.parallel.Background) when the command fails.

Each case runs in a fresh interpreter: the child is forked only from a process without threads,
and its stderr (where multiprocessing prints a child's traceback) is the subprocess's.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from leaderfollower.engine.outputs import MANIFEST

TIMEOUT = 120

DRIVER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from leaderfollower.engine.outputs import OutputFolder, atomic_write
    from leaderfollower.views.parallel import Background

    def write(path, then):
        atomic_write(path, b"drawn by the child")
        if then == "sleep":
            time.sleep(60)
        return b"x" * (64 << 20) if then == "big" else None

    mode, out = sys.argv[1], Path(sys.argv[2])
    try:
        with OutputFolder(out, "run"):
            atomic_write(out / "parent.txt", b"drawn here")
            then = {"finished": "return", "drawing": "sleep", "sending": "big"}[mode]
            child = Background(write, out / "child.txt", then)
            assert child.process is not None, "no child process"
            if mode == "finished":
                child.process.join(30)
            elif mode == "drawing":
                while not (out / "child.txt").exists():
                    time.sleep(0.01)
            else:  # data in the pipe: the child is inside send, its 64 MB blocked on the full pipe
                assert child.receive.poll(60), "the child sent nothing"
            try:
                raise OSError("the disk is full")
            except BaseException:
                child.cancel()
                raise
    except OSError as error:
        print("failed:", error, "exit", child.process.exitcode)
    """
)


def _drive(mode: str, out) -> subprocess.CompletedProcess:
    if (os.cpu_count() or 1) < 2:
        pytest.skip("the second drawing process needs two cores")
    return subprocess.run(
        [sys.executable, "-c", DRIVER, mode, str(out)], capture_output=True, text=True, timeout=TIMEOUT
    )


@pytest.mark.parametrize("mode", ["finished", "drawing", "sending"])
def test_a_failed_command_removes_what_its_child_drew_and_prints_no_traceback(tmp_path, mode):
    """The parent fails after the child ended, while it draws, or while it sends its outcome:
    the folder the command created is gone (the child's file with the parent's), and stderr is
    empty (a child stopped mid-send used to print the traceback of its stop)."""
    out = tmp_path / "out"
    proc = _drive(mode, out)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("failed: the disk is full"), proc.stdout
    assert proc.stderr == ""
    assert not out.exists(), sorted(p.name for p in out.rglob("*"))
    if mode == "sending":
        assert proc.stdout.split()[-1] == "1"  # stopped mid-send, it removed its file and left


WAITING = textwrap.dedent(
    """
    import signal, sys, time
    from pathlib import Path
    from leaderfollower.engine.outputs import OutputFolder, atomic_write
    from leaderfollower.views.parallel import Background

    def write(path):
        atomic_write(path, b"drawn by the child")
        time.sleep(60)

    def interrupt(number, frame):
        raise KeyboardInterrupt

    out = Path(sys.argv[1])
    started = time.monotonic()
    try:
        with OutputFolder(out, "run"):
            atomic_write(out / "parent.txt", b"drawn here")
            child = Background(write, out / "child.txt")
            assert child.process is not None, "no child process"
            while not (out / "child.txt").exists():
                time.sleep(0.01)
            signal.signal(signal.SIGALRM, interrupt)
            signal.setitimer(signal.ITIMER_REAL, 0.3)  # Ctrl-C while the command waits for the child
            child.result()
    except KeyboardInterrupt:
        print("interrupted after", round(time.monotonic() - started), "s")
    """
)


@pytest.mark.parametrize("when", ["after the child ended", "while waiting for it"])
def test_an_interrupted_command_lists_its_childs_file_in_the_manifest(tmp_path, when):
    """Ctrl-C keeps what was written and lists it: the child's file as well as the parent's; and
    a command interrupted while it waits for its child stops the child instead of waiting."""
    if (os.cpu_count() or 1) < 2:
        pytest.skip("the second drawing process needs two cores")
    out = tmp_path / "out"
    if when == "after the child ended":
        driver = DRIVER.replace('raise OSError("the disk is full")', "raise KeyboardInterrupt")
        driver = driver.replace("except OSError as error:", "except KeyboardInterrupt as error:")
        command = [sys.executable, "-c", driver, "finished", str(out)]
    else:
        command = [sys.executable, "-c", WAITING, str(out)]
    proc = subprocess.run(command, capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    if when == "while waiting for it":
        assert proc.stdout.split()[-2] in ("0", "1", "2", "3"), proc.stdout  # not the child's 60 s
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["complete"] is False
    assert sorted(entry["path"] for entry in manifest["files"]) == ["child.txt", "parent.txt"]
