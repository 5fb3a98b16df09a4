"""Compiling, once and visibly: the compiled kernels a command needs, whether Numba's cache holds
them, and compiling the missing ones in a child process while the command says so.

Numba compiles a kernel at its first call and caches the machine code on disk; a first call in a
fresh environment takes seconds to minutes, in native code that neither prints nor answers Ctrl-C.
:func:`ensure_compiled` checks the cache first, and compiles what is missing in a child process
(``python -m leaderfollower.engine.warm KERNEL ...``, which runs each kernel once on a tiny
scenario): the command prints one line saying what it compiles, that it happens once, and how long
it took last time; a bar ticks its elapsed time; Ctrl-C or SIGTERM stops the child at once and the
command exits (130 or 143). The command then loads the kernels from the cache.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from leaderfollower.engine._compiled_cache import cache_folders

PACKAGE = Path(__file__).resolve().parents[1]
CONTROLLERS = ("kinematic", "dynamic", "adaptive")
KERNELS = (
    *(f"scalar-{c}" for c in CONTROLLERS),
    *(f"ensemble-{c}" for c in CONTROLLERS),
    "sampled",
)
"""Every kernel a user compiles: the scalar engine (``run``) and the ensemble (studies) per
controller, and the sampled robot loop (one kernel for every controller)."""

DESCRIPTIONS = {
    "scalar": "the compiled engine",
    "ensemble": "the ensemble engine",
    "sampled": "the sampled robot loop",
}
TIMES_FILE = "compile-times.json"
TICK = 0.5
"""Seconds between two refreshes of the compile bar (the child is polled as often)."""


def describe(kernel: str) -> str:
    """``ensemble-adaptive`` -> ``the ensemble engine (adaptive)``."""
    engine, _, controller = kernel.partition("-")
    return DESCRIPTIONS[engine] + (f" ({controller})" if controller else "")


def kernels_for(scenario: Any, study: bool = False) -> list[str]:
    """The kernels a run (``study=False``) or a Monte-Carlo study of ``scenario`` calls."""
    if scenario.robot_loop is not None:
        return ["sampled"]
    if scenario.solver.engine != "compiled":
        return []
    kernels = [f"scalar-{scenario.controller}"]
    return kernels + [f"ensemble-{scenario.controller}"] if study else kernels


def _dispatchers(kernel: str) -> list[Any]:
    """The top-level compiled functions of ``kernel`` (what a cached kernel has an index for)."""
    from leaderfollower.core.layout import CONTROLLER_CODES  # noqa: PLC0415

    engine, _, controller = kernel.partition("-")
    if engine == "scalar":
        from leaderfollower.engine import dop853  # noqa: PLC0415

        return [dop853.KERNELS[CONTROLLER_CODES[controller]]]
    if engine == "ensemble":
        from leaderfollower.engine.lanes import stepper  # noqa: PLC0415

        return [stepper.KERNELS[CONTROLLER_CODES[controller]]]
    from leaderfollower.engine import sampled  # noqa: PLC0415

    return [sampled.run_samples]


def is_cached(kernel: str) -> bool:
    """Whether Numba's cache holds machine code of ``kernel`` built from the current sources."""
    try:
        return all(len(d._cache._cache_file._load_index()) > 0 for d in _dispatchers(kernel))
    except Exception:  # noqa: BLE001 (another Numba: then assume it must be compiled)
        return False


def _times_path() -> Path:
    return cache_folders(PACKAGE)[0] / TIMES_FILE


def last_times() -> dict[str, float]:
    """Seconds each kernel took to compile the last time it was, where known."""
    try:
        times = json.loads(_times_path().read_text(encoding="utf-8"))
        return {str(k): float(v) for k, v in times.items()}
    except (OSError, ValueError, TypeError, AttributeError):
        return {}


def _record_times(times: dict[str, float]) -> None:
    known = last_times() | times
    with contextlib.suppress(OSError):
        path = _times_path()
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(path.name + ".partial")
        partial.write_text(json.dumps(known, indent=1, sort_keys=True), encoding="utf-8")
        partial.replace(path)


def ensure_compiled(
    kernels: Iterable[str], notice: Callable[[str], None] | None = None, progress: bool = True
) -> dict[str, float]:
    """Compile the ``kernels`` Numba's cache lacks, in a child process, saying so; returns the
    seconds each compiled one took (empty when all were cached). Ctrl-C or SIGTERM stops the
    child and raises as the command's own handlers expect (KeyboardInterrupt, Terminated)."""
    missing = [k for k in dict.fromkeys(kernels) if not is_cached(k)]
    if not missing:
        return {}
    say = notice or (lambda line: print(line, file=sys.stderr, flush=True))
    known = last_times()
    last = sum(known[k] for k in missing) if all(k in known for k in missing) else None
    what = ", ".join(describe(k) for k in missing)
    when = f"; it took {last:.0f} s last time" if last is not None else ""
    say(f"leaderfollower: compiling {what}: once for this environment, later commands load it{when}")
    times = _compile_in_child(missing, progress)
    if times is None:  # the child failed: compile here, where the error (if it is one) is raised
        say(f"leaderfollower: the compiling process failed; compiling {what} in this one")
        times = {kernel: compile_here(kernel) for kernel in missing}
        _record_times(times)
    return times


def _compile_in_child(kernels: Sequence[str], progress: bool) -> dict[str, float] | None:
    """Compile ``kernels`` in a child process with a ticking bar: the seconds each took, or None
    when the child failed."""
    from tqdm import tqdm  # noqa: PLC0415

    child = subprocess.Popen(
        [sys.executable, "-m", "leaderfollower.engine.warm", *kernels],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    bar = tqdm(desc="compiling", bar_format="{desc} {elapsed}", disable=not progress, leave=False)
    try:
        while child.poll() is None:
            time.sleep(TICK)
            bar.refresh()
    except BaseException:  # Ctrl-C, SIGTERM (Terminated): stop compiling now
        child.kill()
        child.wait()
        raise
    finally:
        bar.close()
    times = {}
    for line in (child.stdout.read() if child.stdout else "").splitlines():
        name, _, seconds = line.partition(" ")
        with contextlib.suppress(ValueError):
            times[name] = float(seconds)
    if child.returncode != 0 or set(times) != set(kernels):
        return None
    _record_times(times)
    return times


def compile_here(kernel: str) -> float:
    """Compile ``kernel`` in this process (run it once on a tiny scenario); returns the seconds."""
    from leaderfollower.engine.fleet import fleet_arrays, initial_state  # noqa: PLC0415
    from leaderfollower.engine.simulation import simulate  # noqa: PLC0415
    from leaderfollower.scenario.bundled import bundled_scenario  # noqa: PLC0415
    from leaderfollower.scenario.toml import load_scenario  # noqa: PLC0415
    from leaderfollower.scenario.types import RobotLoop  # noqa: PLC0415

    start = time.perf_counter()
    engine, _, controller = kernel.partition("-")
    scenario = load_scenario(bundled_scenario("paper-pe-dynamic"))
    scenario = dataclasses.replace(scenario, controller=controller or "dynamic", duration=0.1)
    if engine == "scalar":
        simulate(scenario)
    elif engine == "ensemble":
        from leaderfollower.engine import ensemble  # noqa: PLC0415

        y0s = initial_state(scenario)[None, :]
        ensemble.simulate_runs(fleet_arrays(scenario), y0s, scenario.sample_times, scenario.solver)
    else:
        simulate(dataclasses.replace(scenario, robot_loop=RobotLoop(rate_hz=50.0)))
    return time.perf_counter() - start


def prepare(kernel: Any, arguments: tuple) -> tuple[float, float]:
    """Make ``kernel`` ready for ``arguments`` before it is timed: ``(compile_s, load_s)``, the
    seconds spent compiling it or loading it from Numba's cache (0, 0 when it was in memory)."""
    import numba  # noqa: PLC0415

    signature = tuple(numba.typeof(argument) for argument in arguments)
    if signature in kernel.overloads:
        return 0.0, 0.0
    hits = sum(kernel.stats.cache_hits.values())
    start = time.perf_counter()
    kernel.compile(signature)
    seconds = time.perf_counter() - start
    loaded = sum(kernel.stats.cache_hits.values()) > hits
    return (0.0, seconds) if loaded else (seconds, 0.0)


def dask_setup(worker: Any = None) -> None:
    """A Dask worker preload (``dask worker ... --preload leaderfollower.engine.warm``): compile
    the kernels of studies, or load them from Numba's cache, before the worker takes tasks."""
    for kernel in KERNELS:
        if kernel != "sampled" and not is_cached(kernel):
            print(f"leaderfollower: worker compiling {describe(kernel)}", file=sys.stderr, flush=True)
        if kernel != "sampled":
            compile_here(kernel)


def main(kernels: Sequence[str]) -> int:
    """The child: compile each kernel, printing ``name seconds`` per kernel on stdout."""
    for kernel in kernels:
        if kernel not in KERNELS:
            print(f"unknown kernel {kernel!r}", file=sys.stderr)
            return 2
        print(f"{kernel} {compile_here(kernel):.3f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
