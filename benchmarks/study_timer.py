"""A Monte-Carlo study timed on request, for benchmark 9 (benchmarks/run.py).

Run as ``python study_timer.py CONTROLLER DURATION RUNS WORKERS``, with ``PYTHONPATH`` pointing at
the sources to time (this checkout's, or the code of another commit). It builds the study of
benchmark 8 (the paper's PE scenario, rtol 1e-6, ± 3 m / ± 3.14 rad, seed 1), runs it once on
two runs to compile or load the cache, prints ``ready``, then times one whole study for every
line it reads and prints the wall time in seconds and the final ``|e|`` of every robot of every
run, as one JSON line. Only the API that both the issue's baseline commit and this one have is
used: ``montecarlo(scenario, workers=...)`` with its default engine.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time

import leaderfollower as lf
from leaderfollower.scenario.bundled import bundled_scenario
from leaderfollower.scenario.types import MonteCarlo
from leaderfollower.studies.montecarlo import montecarlo

RTOL, ATOL = 1e-6, 1e-8
"""The solver tolerances of benchmarks 8 and 9's studies."""


def study_scenario(controller: str, duration: float, runs: int) -> lf.Scenario:
    """Benchmark 8's study: the paper's PE scenario with ``controller``, ``duration`` and ``runs``."""
    scenario = lf.load_scenario(bundled_scenario(f"paper-pe-{'adaptive' if controller == 'adaptive' else 'dynamic'}"))
    solver = dataclasses.replace(scenario.solver, rtol=RTOL, atol=ATOL)
    spec = MonteCarlo(runs=runs, seed=1, position_spread=3.0, heading_spread=3.14)
    return dataclasses.replace(scenario, solver=solver, controller=controller, duration=duration, montecarlo=spec)


def main() -> None:
    controller, duration, runs, workers = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    scenario = study_scenario(controller, duration, runs)
    montecarlo(dataclasses.replace(scenario, montecarlo=dataclasses.replace(scenario.montecarlo, runs=2)), workers=1)
    print("ready", flush=True)
    for _ in sys.stdin:
        start = time.perf_counter()
        study = montecarlo(scenario, workers=workers)
        wall = time.perf_counter() - start
        final_e = [[row[f"{robot.name}_final_e"] for robot in scenario.robots] for row in study.rows]
        print(json.dumps({"wall": wall, "final_e": final_e}), flush=True)


if __name__ == "__main__":
    main()
