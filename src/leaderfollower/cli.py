"""The ``leaderfollower`` command: run a scenario, reproduce the paper, run a Monte-Carlo study.

Exit codes: 0 success; 2 bad input (unreadable file, schema or value error, an --out that cannot be
written: one line on stderr and nothing written); 3 numerical failure (divergence, step-size
underflow or [solver] max_steps reached: what was computed is written); 130 interrupted.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from leaderfollower.engine.results import Result, write_json
from leaderfollower.errors import EXIT_BAD_INPUT, EXIT_NUMERICAL_FAILURE, EXIT_OK, InputError, ScenarioError, one_line
from leaderfollower.scenario.types import ENGINES, MonteCarlo, Scenario

EXIT_INTERRUPTED = 130


def _output_dir(path: Path) -> Path:
    """Check that ``--out`` can be a folder, before anything is computed or written."""
    for folder in (path, *path.parents):
        if folder.exists():
            if not folder.is_dir():
                raise InputError(f"--out: expected a folder, but {folder} is a file")
            if not os.access(folder, os.W_OK | os.X_OK):
                raise InputError(f"--out: cannot write into {folder}")
            return path
    return path


def write_run(result: Result, out: Path) -> list:
    """Write what ``leaderfollower run`` writes for one result into ``out``: npz, summary, figures."""
    from leaderfollower.views.plots import run_figures  # noqa: PLC0415 (Matplotlib only when figures are drawn)

    out.mkdir(parents=True, exist_ok=True)
    result.save(out / "results.npz")
    write_json(out / "summary.json", result.summary())
    return run_figures(result, out)


def _report(result: Result) -> None:
    from leaderfollower.views.report import format_summary_table  # noqa: PLC0415

    print(format_summary_table(result.summary()))
    if not result.ok:
        print(f"leaderfollower: {result.scenario_name}: {result.message}", file=sys.stderr)


def _simulate(scenario: Scenario, engine: str | None) -> Result:
    from leaderfollower.engine.simulation import simulate  # noqa: PLC0415

    return simulate(scenario, engine=engine)


def command_run(args: argparse.Namespace) -> int:
    from leaderfollower.scenario.toml import load_scenario  # noqa: PLC0415

    scenario = load_scenario(args.scenario)
    out = _output_dir(args.out)
    result = _simulate(scenario, args.engine)
    write_run(result, out)
    _report(result)
    return EXIT_OK if result.ok else EXIT_NUMERICAL_FAILURE


def command_reproduce(args: argparse.Namespace) -> int:
    from leaderfollower.scenario.bundled import bundled_scenarios  # noqa: PLC0415
    from leaderfollower.scenario.toml import load_scenario  # noqa: PLC0415
    from leaderfollower.views.plots import Figure, paper_figures  # noqa: PLC0415
    from leaderfollower.views.report import write_index  # noqa: PLC0415

    out = _output_dir(args.out)
    scenarios = [load_scenario(path) for path in bundled_scenarios()]
    results: dict[str, Result] = {}
    run_pages: list[Figure] = []
    for scenario in scenarios:
        print(f"== {scenario.name}", flush=True)
        result = _simulate(scenario, args.engine)
        results[scenario.name] = result
        run_pages += [figure.in_folder(scenario.name) for figure in write_run(result, out / scenario.name)]
        _report(result)
    figures = paper_figures(results, out) + run_pages
    index = write_index(out, figures, {name: result.summary() for name, result in results.items()})
    print(f"wrote {index}")
    failed = [name for name, result in results.items() if not result.ok]
    return EXIT_NUMERICAL_FAILURE if failed else EXIT_OK


def _study_spec(scenario: Scenario, args: argparse.Namespace) -> MonteCarlo:
    """The scenario's ``[montecarlo]`` table with the command line's overrides, validated."""
    spec = scenario.montecarlo or MonteCarlo()
    changes = {name: value for name in ("runs", "seed") if (value := getattr(args, name)) is not None}
    try:
        spec = dataclasses.replace(spec, **changes)
    except ScenarioError as error:
        raise InputError(f"--{error.field}: {error.message}") from None
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers: expected a whole number >= 1, got {args.workers}")
    return spec


def command_montecarlo(args: argparse.Namespace) -> int:
    from leaderfollower.scenario.toml import load_scenario  # noqa: PLC0415
    from leaderfollower.studies.montecarlo import montecarlo, slowest_results, write_study  # noqa: PLC0415
    from leaderfollower.views.plots import montecarlo_figures  # noqa: PLC0415

    scenario = load_scenario(args.scenario)
    spec = _study_spec(scenario, args)
    out = _output_dir(args.out)
    study = montecarlo(scenario, spec.runs, spec.seed, args.workers, progress=not args.no_progress, engine=args.engine)
    write_study(study, out)
    montecarlo_figures(study, slowest_results(study), out)
    summary = study.summary()
    print(
        f"{summary['runs']} of {spec.runs} runs, {100 * (summary['fraction_converged'] or 0):.1f}% converged "
        f"(final |e| < {summary['settle_tolerance']:g} for every robot); worst run: {summary['worst_run']}; "
        f"wrote {out / 'runs.csv'}"
    )
    if study.interrupted:
        print("leaderfollower: interrupted; wrote the runs finished so far", file=sys.stderr)
        return EXIT_INTERRUPTED
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="leaderfollower",
        description="Leader-follower formation control of nonholonomic robots (Maghenem, Loría, Panteley).",
        epilog="Exit codes: 0 success, 2 bad input, 3 numerical failure, 130 interrupted.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    engine = {"choices": ENGINES, "default": None, "help": "override [solver] engine"}

    run = commands.add_parser(
        "run",
        help="simulate one scenario file",
        description="Simulate one scenario file; write results.npz, summary.json and figures into --out.",
    )
    run.add_argument("scenario", type=Path, help="scenario file (TOML)")
    run.add_argument("--out", type=Path, required=True, help="output folder")
    run.add_argument("--engine", **engine)
    run.set_defaults(handler=command_run)

    reproduce = commands.add_parser(
        "reproduce",
        help="run the bundled scenarios and draw the paper's figures",
        description="Run every bundled scenario into OUT/<name>/ and write "
        "Figures 1-7 of the paper and OUT/index.html.",
    )
    reproduce.add_argument("--out", type=Path, required=True, help="output folder")
    reproduce.add_argument("--engine", **engine)
    reproduce.set_defaults(handler=command_reproduce)

    montecarlo = commands.add_parser(
        "montecarlo",
        help="random initial conditions, many runs",
        description="Simulate many runs from random initial conditions "
        "(the scenario's [montecarlo] table) over all cores.",
    )
    montecarlo.add_argument("scenario", type=Path, help="scenario file (TOML)")
    montecarlo.add_argument("--runs", type=int, default=None, help="override [montecarlo] runs")
    montecarlo.add_argument("--seed", type=int, default=None, help="override [montecarlo] seed")
    montecarlo.add_argument("--workers", type=int, default=None, help="threads (default: all cores)")
    montecarlo.add_argument("--out", type=Path, required=True, help="output folder")
    montecarlo.add_argument("--no-progress", action="store_true", help="no progress bar")
    montecarlo.add_argument(
        "--engine",
        choices=("ensemble", "compiled"),
        default="ensemble",
        help="ensemble: runs side by side in SIMD lanes (default); compiled: one run at a time",
    )
    montecarlo.set_defaults(handler=command_montecarlo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``leaderfollower`` command; returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        return args.handler(args)
    except InputError as error:
        print(f"leaderfollower: error: {one_line(str(error))}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as error:  # the output could not be written (disk full, permissions, ...)
        print(f"leaderfollower: error: cannot write the output: {one_line(str(error))}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("leaderfollower: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
