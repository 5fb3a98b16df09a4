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


def write_run(result: Result, out: Path, *, animation: bool = True, plotly_js: Path | None = None) -> list:
    """Write what ``leaderfollower run`` writes for one result into ``out``: npz, summary, figures,
    ``formation.gif`` (unless not ``animation``) and the interactive ``report.html``, whose Plotly.js
    is ``plotly_js`` (written into ``out`` when None)."""
    from leaderfollower.views.run_views import write_views  # noqa: PLC0415 (Matplotlib only when figures are drawn)

    out.mkdir(parents=True, exist_ok=True)
    result.save(out / "results.npz")
    write_json(out / "summary.json", result.summary())
    return write_views(result, out, animation=animation, plotly_js=plotly_js)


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
    write_run(result, out, animation=not args.no_animation)
    _report(result)
    return EXIT_OK if result.ok else EXIT_NUMERICAL_FAILURE


def command_reproduce(args: argparse.Namespace) -> int:
    from leaderfollower.scenario.bundled import bundled_scenarios  # noqa: PLC0415
    from leaderfollower.scenario.toml import load_scenario  # noqa: PLC0415
    from leaderfollower.views.interactive import write_plotly_js  # noqa: PLC0415
    from leaderfollower.views.plots import Figure, paper_figures  # noqa: PLC0415
    from leaderfollower.views.report import write_index  # noqa: PLC0415

    out = _output_dir(args.out)
    scenarios = [load_scenario(path) for path in bundled_scenarios()]
    out.mkdir(parents=True, exist_ok=True)
    plotly_js = write_plotly_js(out)
    results: dict[str, Result] = {}
    run_pages: list[Figure] = []
    for scenario in scenarios:
        print(f"== {scenario.name}", flush=True)
        result = _simulate(scenario, args.engine)
        results[scenario.name] = result
        written = write_run(result, out / scenario.name, animation=not args.no_animation, plotly_js=plotly_js)
        run_pages += [figure.in_folder(scenario.name) for figure in written]
        _report(result)
    figures = paper_figures(results, out) + run_pages
    index = write_index(out, figures, {name: result.summary() for name, result in results.items()})
    print(f"wrote {index}")
    failed = [name for name, result in results.items() if not result.ok]
    return EXIT_NUMERICAL_FAILURE if failed else EXIT_OK


def command_animate(args: argparse.Namespace) -> int:
    from leaderfollower.views.animation import check_options, write_animation  # noqa: PLC0415

    try:
        check_options(args.out, args.fps, args.speed, args.trail, args.size)
    except ValueError as error:
        raise InputError(str(error)) from None
    _output_dir(args.out.parent if str(args.out.parent) else Path("."))
    if args.out.is_dir():
        raise InputError(f"--out: expected a file name ending in .gif or .mp4, but {args.out} is a folder")
    try:
        result = Result.load(args.results)
    except Exception as error:  # noqa: BLE001 (any unreadable file is bad input, named in one line)
        raise InputError(f"{args.results}: cannot read a results file: {error}") from None
    args.out.parent.mkdir(parents=True, exist_ok=True)
    count = write_animation(result, args.out, fps=args.fps, speed=args.speed, trail=args.trail, size=args.size,
                            progress=not args.no_progress)  # fmt: skip
    print(f"wrote {args.out} ({count} frames)")
    return EXIT_OK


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
    study = montecarlo(scenario, spec.runs, spec.seed, args.workers, progress=not args.no_progress)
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
    run.add_argument("--no-animation", action="store_true", help="do not write formation.gif")
    run.set_defaults(handler=command_run)

    reproduce = commands.add_parser(
        "reproduce",
        help="run the bundled scenarios and draw the paper's figures",
        description="Run every bundled scenario into OUT/<name>/ and write "
        "Figures 1-7 of the paper and OUT/index.html.",
    )
    reproduce.add_argument("--out", type=Path, required=True, help="output folder")
    reproduce.add_argument("--engine", **engine)
    reproduce.add_argument("--no-animation", action="store_true", help="do not write formation.gif")
    reproduce.set_defaults(handler=command_reproduce)

    animate = commands.add_parser(
        "animate",
        help="animate a results file (MP4 or GIF)",
        description="Write an animation of the formation of RESULTS.npz: MP4 or GIF by the extension of --out. "
        "One frame every SPEED/FPS simulated seconds, from t = 0 to the final time.",
    )
    animate.add_argument("results", type=Path, help="results.npz written by run or reproduce")
    animate.add_argument("--out", type=Path, required=True, help="animation file, .mp4 or .gif")
    animate.add_argument("--fps", type=float, default=20.0, help="frames per second of the video (default 20)")
    animate.add_argument("--speed", type=float, default=5.0, help="simulated seconds per video second (default 5)")
    animate.add_argument("--trail", type=float, default=10.0, help="seconds of trail behind each robot (default 10)")
    animate.add_argument("--size", type=int, default=800, help="width and height in pixels (default 800)")
    animate.add_argument("--no-progress", action="store_true", help="no progress bar")
    animate.set_defaults(handler=command_animate)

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
