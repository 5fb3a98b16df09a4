"""The command line run as a child process, as a user runs it (shared by the hardening tests)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

TIMEOUT = 300


def run_cli(*args: object, cwd: Path, timeout: float = TIMEOUT) -> subprocess.CompletedProcess:
    """``python -m leaderfollower.cli ARGS`` in ``cwd``; its exit code, stdout and stderr."""
    return subprocess.run(
        [sys.executable, "-m", "leaderfollower.cli", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
