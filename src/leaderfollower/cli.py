"""The ``leaderfollower`` command: run a scenario, reproduce the paper, run a Monte-Carlo or a robustness study.

Exit codes: 0 success; 2 bad input (unreadable file, schema or value error, an --out that cannot be
written, is locked by another command, holds other results without --force, or a full disk: one
line on stderr and nothing written); 3 numerical failure (divergence, step-size underflow or
[solver] max_steps reached: what was computed is written); 4 internal error (one line on stderr
and the traceback in a log file it names); 130 interrupted (Ctrl-C); 143 terminated (SIGTERM,
handled like Ctrl-C).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import os
import signal
import sys
import tempfile
import traceback
import warnings
from collections.abc import Sequence
from pathlib import Path

from leaderfollower.engine.outputs import (
    OutputError,
    OutputFolder,
    atomic_write,
    deferred_signals,
    describe_write_error,
)
from leaderfollower.engine.results import Result, write_json
from leaderfollower.errors import EXIT_BAD_INPUT, EXIT_NUMERICAL_FAILURE, EXIT_OK, InputError, ScenarioError, one_line
from leaderfollower.scenario.types import ENGINES, MonteCarlo, Scenario

EXIT_INTERRUPTED = 130
EXIT_INTERNAL_ERROR = 4
EXIT_TERMINATED = 143


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C would be: the command stops the same way, exit code 143."""


def _terminate(number: int, frame: object) -> None:
    raise Terminated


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


def write_run(
    result: Result,
    out: Path,
    summary: dict | None = None,
    *,
    animation: bool = True,
    plotly_js: Path | None = None,
) -> list:
    """Write what ``leaderfollower run`` writes for one result into ``out``: npz, summary, figures,
    ``formation.gif`` (unless not ``animation``) and the interactive ``report.html``, whose Plotly.js
    is ``plotly_js`` (written into ``out`` when None); ``summary``: the result's summary when
    already computed."""
    from leaderfollower.views.run_views import write_views  # noqa: PLC0415 (Matplotlib only when figures are drawn)

    out.mkdir(parents=True, exist_ok=True)
    result.save(out / "results.npz")
    write_json(out / "summary.json", result.summary() if summary is None else summary)
    return write_views(result, out, animation=animation, plotly_js=plotly_js)


def _report(result: Result, scenario: Scenario, summary: dict | None = None) -> None:
    """Print the run's table; on stderr, why it failed, or else a warning when two robots came
    closer than ``[output] min_separation_warning`` (the exit code stays that of the run)."""
    from leaderfollower.views.report import format_summary_table  # noqa: PLC0415

    summary = result.summary() if summary is None else summary
    print(format_summary_table(summary))
    if not result.ok:  # the one line that says why; a warning would only bury it
        print(f"leaderfollower: {result.scenario_name}: {result.message}", file=sys.stderr)
        return
    closest, limit = summary["min_separation"], scenario.output.min_separation_warning
    if closest is not None and closest["distance"] is not None and closest["distance"] < limit:
        first, second = closest["pair"]
        print(
            one_line(
                f"leaderfollower: warning: {result.scenario_name}: robots {first} and {second} come within "
                f"{closest['distance']:.3g} m of each other at t = {closest['time']:g} s "
                f"(below [output] min_separation_warning = {limit:g} m)"
            ),
            file=sys.stderr,
        )


def _compiled(scenarios: Sequence[Scenario], study: bool = False, engine: str | None = None) -> None:
    """Compile what these scenarios' runs (or studies) need and Numba's cache lacks, up front, in
    one line and a ticking bar (engine/warm.py); Ctrl-C or SIGTERM stops it within a tick."""
    from leaderfollower.engine import warm  # noqa: PLC0415

    kernels = []
    for scenario in scenarios:
        if engine is not None and engine != scenario.solver.engine:
            scenario = dataclasses.replace(scenario, solver=dataclasses.replace(scenario.solver, engine=engine))
        kernels += warm.kernels_for(scenario, study=study)
    warm.ensure_compiled(kernels)


def _simulate(scenario: Scenario, engine: str | None) -> Result:
    from leaderfollower.engine.simulation import simulate  # noqa: PLC0415

    return simulate(scenario, engine=engine)


def command_run(args: argparse.Namespace) -> int:
    from leaderfollower.scenario.toml import load_scenario  # noqa: PLC0415

    scenario = load_scenario(args.scenario)
    out = _output_dir(args.out)
    _compiled([scenario], engine=args.engine)
    with OutputFolder(out, "run", args.force):
        result = _simulate(scenario, args.engine)
        summary = result.summary()
        write_run(result, out, summary, animation=not args.no_animation)
    _report(result, scenario, summary)
    return EXIT_OK if result.ok else EXIT_NUMERICAL_FAILURE


def command_reproduce(args: argparse.Namespace) -> int:
    from leaderfollower.scenario.bundled import bundled_scenarios  # noqa: PLC0415
    from leaderfollower.scenario.toml import load_scenario  # noqa: PLC0415
    from leaderfollower.views.interactive import write_plotly_js  # noqa: PLC0415
    from leaderfollower.views.plots import Figure, paper_figures  # noqa: PLC0415
    from leaderfollower.views.report import write_index  # noqa: PLC0415

    out = _output_dir(args.out)
    scenarios = [load_scenario(path) for path in bundled_scenarios()]
    _compiled(scenarios, engine=args.engine)
    results: dict[str, Result] = {}
    summaries: dict[str, dict] = {}
    run_pages: list[Figure] = []
    with OutputFolder(out, "reproduce", args.force):
        plotly_js = write_plotly_js(out)
        for scenario in scenarios:
            print(f"== {scenario.name}", flush=True)
            result = _simulate(scenario, args.engine)
            results[scenario.name] = result
            summaries[scenario.name] = summary = result.summary()
            written = write_run(
                result, out / scenario.name, summary, animation=not args.no_animation, plotly_js=plotly_js
            )
            run_pages += [figure.in_folder(scenario.name) for figure in written]
            _report(result, scenario, summary)
        figures = paper_figures(results, out) + run_pages
        links, intro = _physics_check(out, scenarios, results, args.no_physics)
        index = write_index(out, figures, summaries, intro=intro, links=links)
    print(f"wrote {index}")
    failed = [name for name, result in results.items() if not result.ok]
    return EXIT_NUMERICAL_FAILURE if failed else EXIT_OK


PHYSICS_CHECK = ("mujoco-pe-dynamic", "mujoco-pe-adaptive")
"""The bundled scenarios ``reproduce`` also runs in MuJoCo, for the report's physics check page."""


def _physics_check(
    out: Path, scenarios: Sequence[Scenario], results: dict[str, Result], skip: bool
) -> tuple[list[tuple[str, str]], str]:
    """Run the ``PHYSICS_CHECK`` scenarios in MuJoCo and write ``physics-check/index.html``; the
    main index's link to it, or a note saying why it was not written."""
    from leaderfollower.errors import MissingDependency  # noqa: PLC0415
    from leaderfollower.robot.mujoco_loop import run_mujoco  # noqa: PLC0415
    from leaderfollower.robot.mujoco_model import load_mujoco  # noqa: PLC0415
    from leaderfollower.views.physics import write_physics_page  # noqa: PLC0415

    if skip:
        return [], "Physics check not run (--no-physics)."
    try:
        load_mujoco()
    except MissingDependency as error:
        print(f"leaderfollower: warning: physics check not run: {error}", file=sys.stderr)
        return [], f"Physics check not run: {error}"
    by_name = {scenario.name: scenario for scenario in scenarios}
    runs = []
    for name in PHYSICS_CHECK:
        print(f"== {name} in MuJoCo", flush=True)
        runs.append((run_mujoco(by_name[name]).result, results[name]))
    write_physics_page(out / "physics-check", runs, links=[("../index.html", "back to the report")])
    return [("physics-check/index.html", "Physics check: the PE chain in MuJoCo")], ""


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


def _settle_tolerance(value: float | None) -> float | None:
    """``--settle-tolerance``: a positive, finite number (None: the scenario's own)."""
    if value is not None and not (0.0 < value < float("inf")):
        raise InputError(f"--settle-tolerance: expected a positive number, got {value}")
    return value


def command_montecarlo(args: argparse.Namespace) -> int:
    from leaderfollower.scenario.toml import load_scenario  # noqa: PLC0415
    from leaderfollower.studies.montecarlo import RowStream, montecarlo, slowest_results, study_columns  # noqa: PLC0415
    from leaderfollower.views.plots import montecarlo_figures  # noqa: PLC0415

    scenario = load_scenario(args.scenario)
    spec = _study_spec(scenario, args)
    out = _output_dir(args.out)
    _compiled([scenario], study=args.study_engine == "ensemble")
    with OutputFolder(out, "montecarlo", args.force) as folder:
        table = RowStream(out / "runs.csv", study_columns(scenario))
        try:
            # The study acts on Ctrl-C itself (it stops and keeps its rows); a press after it
            # returns is held until its rows and summary are written.
            with deferred_signals():
                study = montecarlo(
                    scenario,
                    spec.runs,
                    spec.seed,
                    args.workers,
                    progress=not args.no_progress,
                    on_row=table.add,
                    stop_signals=(signal.SIGINT, signal.SIGTERM),
                    settle_tolerance=_settle_tolerance(args.settle_tolerance),
                    engine=args.study_engine,
                )
                folder.keep_on_error = True  # from here on, the rows written stay
                table.commit()
                if table.full:
                    raise OutputError(
                        f"cannot write the output: the disk is full; {out / 'runs.csv'} keeps the "
                        f"{table.written} runs written before it filled"
                    )
                summary = study.summary()
                write_json(out / "summary.json", summary)
        finally:
            table.close()
        montecarlo_figures(study, slowest_results(study), out)
    print(
        f"{summary['runs']} of {spec.runs} runs, {100 * (summary['fraction_converged'] or 0):.1f}% converged "
        f"(final |e| < {summary['settle_tolerance']:g} for every robot); worst run: {summary['worst_run']}; "
        f"wrote {out / 'runs.csv'}"
    )
    if study.interrupted:
        print("leaderfollower: interrupted; wrote the runs finished so far", file=sys.stderr)
        return EXIT_TERMINATED if study.stop_signal == signal.SIGTERM else EXIT_INTERRUPTED
    return EXIT_OK


def command_warmup(args: argparse.Namespace) -> int:
    """Compile every kernel a command may use into Numba's cache, one line per kernel."""
    from leaderfollower.engine import warm  # noqa: PLC0415

    for kernel in warm.KERNELS:
        if warm.is_cached(kernel):
            print(f"{warm.describe(kernel)}: in Numba's cache already")
            continue
        seconds = sum(warm.ensure_compiled([kernel], progress=not args.no_progress).values())
        print(f"{warm.describe(kernel)}: compiled in {seconds:.0f} s")
    return EXIT_OK


def command_list(args: argparse.Namespace) -> int:
    from leaderfollower.scenario.bundled import bundled_scenarios  # noqa: PLC0415
    from leaderfollower.scenario.toml import load_scenario  # noqa: PLC0415

    scenarios = [load_scenario(path) for path in bundled_scenarios()]
    width = max(len(scenario.name) for scenario in scenarios)
    for scenario in scenarios:
        what = f"{scenario.controller}, {len(scenario.robots)} robots, {scenario.duration:g} s"
        print(f"{scenario.name:<{width}}  {what:<28}  {scenario.description}")
    return EXIT_OK


def _dask_client(args: argparse.Namespace):
    """A client of the cluster at ``--scheduler``, or of an in-process cluster of threads."""
    from distributed import Client, LocalCluster  # noqa: PLC0415

    if args.scheduler:
        try:
            return Client(args.scheduler, timeout="20s"), None
        except (OSError, TimeoutError, ValueError) as error:
            raise InputError(f"--scheduler: cannot reach {args.scheduler}: {error}") from None
    threads = args.workers or os.cpu_count() or 1
    cluster = LocalCluster(n_workers=1, threads_per_worker=threads, processes=False, dashboard_address=None)
    return Client(cluster), cluster


def _quiet_distributed() -> None:
    """Silence Dask's loggers for the cluster's shutdown: its threads race the close (a worker's
    heartbeat to a scheduler already gone, after a Ctrl-C) and log tracebacks of what the sweep
    no longer needs; what the sweep needed to know it has already reported."""
    names = [name for name in logging.root.manager.loggerDict if name.startswith("distributed.")]
    for name in ["distributed", *names]:
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)


def _run_sweep(sweep, args: argparse.Namespace) -> int | None:
    """Run ``sweep`` into ``--out`` on the cluster the arguments name and summarise it; returns an
    exit code to stop with (interrupted), or None when every chunk is on disk."""
    from tqdm import tqdm  # noqa: PLC0415

    from leaderfollower.studies.sweep import prepare, run_sweep, summarise  # noqa: PLC0415

    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers: expected a whole number >= 1, got {args.workers}")
    out = _output_dir(args.out)
    prepare(sweep, out, args.chunk, args.resume, create=False)  # bad input is found before a cluster starts
    if args.scheduler is None:  # the in-process cluster shares this machine's cache: compile it once, here
        _compiled([sweep.scenario(point) for point in range(len(sweep.points))], study=True)
    client, cluster = _dask_client(args)
    bar = tqdm(total=len(sweep.points) * sweep.runs, unit="run", disable=args.no_progress, dynamic_ncols=True)
    try:
        done = prepare(sweep, out, args.chunk, args.resume)
        written, chunks = run_sweep(sweep, out, client, args.chunk, done, progress=bar.update)
    except KeyboardInterrupt:
        print(
            f"leaderfollower: interrupted; the finished chunks are in {out}; --resume finishes the sweep",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    finally:
        bar.close()
        _quiet_distributed()
        client.close()
        if cluster is not None:
            cluster.close()
    summary = summarise(sweep, out)
    print(f"{len(sweep.points)} points x {sweep.runs} runs: {written} of {chunks} chunks run now; wrote {summary}")
    return None


def command_sweep(args: argparse.Namespace) -> int:
    from leaderfollower.studies.sweep import load_sweep  # noqa: PLC0415

    stopped = _run_sweep(load_sweep(args.sweep), args)
    return EXIT_OK if stopped is None else stopped


def command_atlas(args: argparse.Namespace) -> int:
    from leaderfollower.scenario.bundled import scenarios_dir  # noqa: PLC0415
    from leaderfollower.studies.sweep import load_sweep, with_runs  # noqa: PLC0415
    from leaderfollower.views.atlas import write_atlas  # noqa: PLC0415

    sweep = load_sweep(scenarios_dir() / "sweeps" / "atlas.toml")
    if args.runs is not None:
        sweep = with_runs(sweep, args.runs)
    stopped = _run_sweep(sweep, args)
    if stopped is not None:
        return stopped
    print(f"wrote {write_atlas(sweep, args.out)}")
    return EXIT_OK


def command_sweep_plot(args: argparse.Namespace) -> int:
    from leaderfollower.studies.sweep import read_summary  # noqa: PLC0415
    from leaderfollower.views.sweep import heat_map  # noqa: PLC0415

    header, rows = read_summary(args.dir)
    path = heat_map(header, rows, args.x, args.y, args.metric, args.out, title=args.dir.name)
    print(f"wrote {path}")
    return EXIT_OK


def command_stall_study(args: argparse.Namespace) -> int:
    from leaderfollower.scenario.toml import load_scenario  # noqa: PLC0415
    from leaderfollower.studies.stall import MODES, compare_laws, summary  # noqa: PLC0415
    from leaderfollower.views.stall import stall_figures  # noqa: PLC0415

    scenario = load_scenario(args.scenario)
    if args.duration is not None:
        if not args.duration > 0:
            raise InputError(f"--duration: expected a positive number, got {args.duration}")
        scenario = dataclasses.replace(scenario, duration=args.duration)
    spec = _study_spec(scenario, args)
    out = _output_dir(args.out)
    _compiled([scenario])
    with OutputFolder(out, "stall-study", args.force):
        outcomes = compare_laws(scenario, spec, MODES, args.workers)
        followers = [i for i, robot in enumerate(scenario.robots) if robot.leader != "reference"]
        found = summary(outcomes, scenario.names, followers)
        stall_figures(outcomes, scenario.names, out)
        write_json(out / "stall.json", {"scenario": scenario.name, "runs": spec.runs, "seed": spec.seed,
                                        "duration": scenario.duration, "laws": found})  # fmt: skip
    for mode, law in found.items():
        print(f"{mode:9s}  every |e_i| < 1e-2 in {100 * law['fraction_all_below_1e-2']:5.1f}% of the runs; "
              f"worst follower {law['worst_follower_final_e']:.3g} (run {law['worst_run']})")  # fmt: skip
    return EXIT_OK


def _study_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of a study of one scenario over its [montecarlo] initial conditions."""
    parser.add_argument("scenario", type=Path, help="scenario file (TOML) or a bundled scenario's name")
    parser.add_argument("--runs", type=int, default=None, help="override [montecarlo] runs")
    parser.add_argument("--seed", type=int, default=None, help="override [montecarlo] seed")
    parser.add_argument("--workers", type=int, default=None, help="threads (default: all cores)")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--force", action="store_true", help=FORCE_HELP)


def _sweep_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, help="output folder (new, or the sweep's own with --resume)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--workers", type=int, default=None, help="threads of the in-process cluster (default: all cores)"
    )
    where.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="an existing Dask scheduler")
    parser.add_argument("--chunk", type=int, default=64, help="runs per task (default 64)")
    parser.add_argument("--resume", action="store_true", help="finish an interrupted sweep in --out")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


FORCE_HELP = "replace the results of a previous command in --out (exactly the files it wrote)"


def command_robustness(args: argparse.Namespace) -> int:
    from leaderfollower.scenario.toml import load_scenario  # noqa: PLC0415
    from leaderfollower.studies.robustness import FACTORS, robustness  # noqa: PLC0415
    from leaderfollower.views.report import write_index  # noqa: PLC0415
    from leaderfollower.views.robustness import robustness_figures  # noqa: PLC0415

    scenario = load_scenario(args.scenario)
    factors = list(FACTORS) if args.factors is None else [name.strip() for name in args.factors.split(",")]
    for name in factors:
        if name not in FACTORS:
            raise InputError(f"--factors: unknown factor {name!r} (expected some of {', '.join(FACTORS)})")
    if args.duration is not None and not args.duration > 0:
        raise InputError(f"--duration: expected a positive number of seconds, got {args.duration}")
    from leaderfollower.engine import warm  # noqa: PLC0415

    warm.ensure_compiled(["sampled"])  # every run of the study is one of the sampled loop
    out = _output_dir(args.out)
    with OutputFolder(out, "robustness", args.force):
        bar = None
        if not args.no_progress:
            from tqdm import tqdm  # noqa: PLC0415

            bar = tqdm(total=sum(2 * len(FACTORS[name]) for name in factors), unit="run", file=sys.stderr)
        on_run = (lambda done, total: bar.update(1)) if bar else None
        study = robustness(scenario, factors, args.duration, on_run=on_run)
        if bar is not None:
            bar.close()
        study.write_csv(out / "robustness.csv")
        figures = robustness_figures(study, out)
        write_index(out, figures, {}, title=f"Robustness of the sampled-data loop: {scenario.name}")
    print(f"{len(study.rows)} of {study.planned} runs; wrote {out / 'robustness.csv'} and {len(figures)} figures")
    if study.interrupted:
        print("leaderfollower: interrupted; wrote the runs finished so far", file=sys.stderr)
        return EXIT_INTERRUPTED
    return EXIT_OK


def command_check_pe(args: argparse.Namespace) -> int:
    from leaderfollower.scenario.toml import load_scenario  # noqa: PLC0415
    from leaderfollower.studies.pe import check_pe, window_grid  # noqa: PLC0415
    from leaderfollower.views.pe import pe_figures  # noqa: PLC0415

    scenario = load_scenario(args.scenario)
    window_grid(scenario.duration, args.window)  # a bad --window is found before anything runs
    out = _output_dir(args.out)
    with OutputFolder(out, "check-pe", args.force):
        report = check_pe(scenario, args.window)
        write_json(out / "pe.json", report.to_json())
        pe_figures(report, out)
    for line in report.verdicts():
        print(line)
    print(f"wrote {out / 'pe.json'}")
    if report.run_status != "finished":
        print(f"leaderfollower: {scenario.name}: {report.run_message}", file=sys.stderr)
        return EXIT_NUMERICAL_FAILURE
    return EXIT_OK


def command_mujoco(args: argparse.Namespace) -> int:
    from tqdm import tqdm  # noqa: PLC0415

    from leaderfollower.engine.simulation import simulate  # noqa: PLC0415
    from leaderfollower.robot.mujoco_loop import comparison, physics_scenario, run_mujoco  # noqa: PLC0415
    from leaderfollower.robot.mujoco_model import load_mujoco  # noqa: PLC0415
    from leaderfollower.scenario.toml import load_scenario  # noqa: PLC0415
    from leaderfollower.views import physics as views  # noqa: PLC0415
    from leaderfollower.views.report import format_summary_table  # noqa: PLC0415

    scenario = load_scenario(args.scenario)
    try:
        scenario = physics_scenario(scenario)
    except ScenarioError as error:
        raise error.in_file(str(args.scenario)) from None
    if args.video is not None and args.video.suffix.lower() != ".mp4":
        raise InputError(f"--video: expected a file name ending in .mp4, got {args.video}")
    if args.wheel_friction is not None and not (math.isfinite(args.wheel_friction) and args.wheel_friction > 0):
        raise InputError(f"--wheel-friction: expected a positive number, got {args.wheel_friction}")
    load_mujoco()  # a missing MuJoCo is bad input, found before --out is touched
    out = _output_dir(args.out)
    with OutputFolder(out, "mujoco", args.force):
        with tqdm(total=scenario.duration, desc="mujoco", unit="s", file=sys.stderr, leave=False,
                  disable=args.no_progress) as bar:  # fmt: skip
            run = run_mujoco(scenario, wheel_friction=args.wheel_friction, progress=lambda t: bar.update(t - bar.n))
        result = run.result
        ideal = simulate(scenario)
        summary = result.summary()
        summary["physics"]["ideal"] = comparison(result, ideal)
        result.save(out / "results.npz")
        ideal.save(out / "ideal.npz")
        write_json(out / "summary.json", summary)
        atomic_write(out / "world.xml", run.xml.encode("utf-8"))
        views.comparison_figure(result, ideal, out / views.COMPARISON)
        views.deviation_figure(result, ideal, out / views.DEVIATION)
    if args.video is not None:
        _output_dir(args.video.parent if str(args.video.parent) else Path("."))
        count = views.write_video(run, args.video, progress=not args.no_progress)
        print(f"wrote {args.video} ({count} frames)")
    print(format_summary_table(summary))
    worst = max((row["max_distance"] or 0.0 for row in summary["physics"]["ideal"]["robots"]), default=0.0)
    print(f"largest distance to the ideal model's run: {worst:.3g} m; wrote {out}")
    if not result.ok:
        print(f"leaderfollower: {result.scenario_name}: {result.message}", file=sys.stderr)
        return EXIT_NUMERICAL_FAILURE
    if summary["physics"]["slipped"]:
        print(f"leaderfollower: warning: {result.scenario_name}: {result.message}", file=sys.stderr)
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="leaderfollower",
        description="Leader-follower formation control of nonholonomic robots (Maghenem, Loría, Panteley).",
        epilog="Exit codes: 0 success, 2 bad input, 3 numerical failure, 4 internal error, 130 interrupted, "
        "143 terminated.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    engine = {"choices": ENGINES, "default": None, "help": "override [solver] engine"}

    run = commands.add_parser(
        "run",
        help="simulate one scenario file",
        description="Simulate one scenario file; write results.npz, summary.json and figures into --out.",
    )
    run.add_argument("scenario", type=Path, help="scenario file (TOML) or a bundled scenario's name")
    run.add_argument("--out", type=Path, required=True, help="output folder")
    run.add_argument("--force", action="store_true", help=FORCE_HELP)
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
    reproduce.add_argument("--force", action="store_true", help=FORCE_HELP)
    reproduce.add_argument("--engine", **engine)
    reproduce.add_argument("--no-animation", action="store_true", help="do not write formation.gif")
    reproduce.add_argument("--no-physics", action="store_true", help="do not run the physics check in MuJoCo")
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
    _study_arguments(montecarlo)
    montecarlo.add_argument(
        "--settle-tolerance",
        type=float,
        default=None,
        metavar="E",
        help="|e| below which a robot counts as settled (overrides [output] settle_tolerance, default 1e-3)",
    )
    montecarlo.add_argument("--no-progress", action="store_true", help="no progress bar")
    montecarlo.add_argument(
        "--engine",
        dest="study_engine",
        choices=("ensemble", "compiled"),
        default="ensemble",
        help="ensemble: runs side by side in SIMD lanes (default); compiled: one run at a time. The same steps "
        "and rows either way (see docs/performance.md)",
    )
    montecarlo.set_defaults(handler=command_montecarlo)

    listing = commands.add_parser(
        "list",
        help="the bundled scenarios",
        description="Print the bundled scenarios, one line each: name, controller, fleet, horizon, what it is. "
        "Any of these names can be given to run or montecarlo in place of a file.",
    )
    listing.set_defaults(handler=command_list)

    stall = commands.add_parser(
        "stall-study",
        help="the follower stall: the same runs under every law of the weight ρ",
        description="Run the scenario's [montecarlo] initial conditions under rho_mode = leader, forwarded and "
        "minimum; write stall.json (final errors, end slopes, fraction below 1e-2, ρ) and three figures.",
    )
    _study_arguments(stall)
    stall.add_argument("--duration", type=float, default=None, help="override the scenario's duration (s)")
    stall.set_defaults(handler=command_stall_study)

    sweep = commands.add_parser(
        "sweep",
        help="a grid of scenario settings, a Monte-Carlo study at each point, on Dask",
        description="Run a sweep file: every point of its axes, [montecarlo] runs per point, as chunks on a Dask "
        "cluster (in-process threads by default); each finished chunk is written at once to OUT/runs/ (Parquet).",
    )
    sweep.add_argument("sweep", type=Path, help="sweep file (TOML)")
    _sweep_arguments(sweep)
    sweep.set_defaults(handler=command_sweep)

    atlas = commands.add_parser(
        "atlas",
        help="the stability atlas: every reference class x law of rho x controller, by Monte-Carlo",
        description="Run the bundled atlas sweep (PE, vanishing and set-point references; rho_mode leader and "
        "forwarded; dynamic and adaptive controllers) and write OUT/atlas.html.",
    )
    atlas.add_argument("--runs", type=int, default=None, help="runs per cell (default 200)")
    _sweep_arguments(atlas)
    atlas.set_defaults(handler=command_atlas)

    sweep_plot = commands.add_parser(
        "sweep-plot",
        help="a heat map of a sweep's summary over two axes",
        description="Draw one column of DIR/summary.csv (fraction_converged, settle_p50, settle_p90, "
        "never_settled, ...) over two axes of the sweep, averaged over any other axis.",
    )
    sweep_plot.add_argument("dir", type=Path, help="the sweep's output folder")
    sweep_plot.add_argument("--x", required=True, help="axis on the horizontal")
    sweep_plot.add_argument("--y", required=True, help="axis on the vertical")
    sweep_plot.add_argument("--metric", default="settle_p90", help="column of summary.csv (default settle_p90)")
    sweep_plot.add_argument("--out", type=Path, required=True, help="PNG file to write")
    sweep_plot.set_defaults(handler=command_sweep_plot)
    robust = commands.add_parser(
        "robustness",
        help="the sampled-data loop, one factor at a time",
        description="Vary the controller rate, message delay, position noise, torque limit and nominal-parameter "
        "error one at a time around the scenario's [robot_loop], for the known-parameter and adaptive laws; "
        "write robustness.csv, one figure per factor and index.html into --out.",
    )
    robust.add_argument("scenario", type=Path, help="scenario file (TOML) or a bundled scenario's name")
    robust.add_argument("--out", type=Path, required=True, help="output folder")
    robust.add_argument("--force", action="store_true", help=FORCE_HELP)
    robust.add_argument("--factors", default=None, help="comma-separated subset of the factors (default: all)")
    robust.add_argument("--duration", type=float, default=None, help="override the scenario's duration (s)")
    robust.add_argument("--no-progress", action="store_true", help="no progress bar")
    robust.set_defaults(handler=command_robustness)

    check_pe = commands.add_parser(
        "check-pe",
        help="persistency-of-excitation diagnostics of a scenario: (9a), (13), (14), Prop. 5",
        description="Compute over windows of --window seconds sliding over the horizon the excitation of the "
        "reference (9a), of F(eta_r) (13), the integral of F (14) and the smallest eigenvalue of the regressor's "
        "Gramian (Prop. 5), for the reference at zero errors and along the run of each robot; write OUT/pe.json "
        "and figures, and print a verdict line per condition.",
    )
    check_pe.add_argument("scenario", type=Path, help="scenario file (TOML) or a bundled scenario's name")
    check_pe.add_argument("--out", type=Path, required=True, help="output folder")
    check_pe.add_argument("--force", action="store_true", help=FORCE_HELP)
    check_pe.add_argument("--window", type=float, default=20.0, help="window length T in seconds (default 20)")
    check_pe.set_defaults(handler=command_check_pe)

    warmup = commands.add_parser(
        "warmup",
        help="compile every engine once, up front",
        description="Compile the compiled engine, the ensemble engine (each controller) and the sampled robot "
        "loop into Numba's cache, one line each, so that later commands start at once (docs/performance.md).",
    )
    warmup.add_argument("--no-progress", action="store_true", help="no ticking bar on stderr")
    warmup.set_defaults(handler=command_warmup)

    physics = commands.add_parser(
        "mujoco",
        help="run the formation controllers on robots simulated by MuJoCo",
        description="Build a differential-drive MuJoCo robot from each robot's physical parameters, drive "
        "it with its formation controller at [robot_loop] rate_hz (100 Hz when absent), and compare with the "
        "ideal model's run: results.npz, ideal.npz, summary.json, world.xml and two figures in --out "
        "(docs/mujoco.md). Needs pip install 'leaderfollower[mujoco]'.",
    )
    physics.add_argument("scenario", type=Path, help="scenario file (TOML) or a bundled scenario's name")
    physics.add_argument("--out", type=Path, required=True, help="output folder")
    physics.add_argument("--force", action="store_true", help=FORCE_HELP)
    physics.add_argument("--video", type=Path, default=None, help="also render the run into this .mp4 (headless)")
    physics.add_argument("--wheel-friction", type=float, default=None, help="the wheels' friction coefficient")
    physics.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    physics.set_defaults(handler=command_mujoco)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``leaderfollower`` command; returns the exit code."""
    args = build_parser().parse_args(argv)
    previous = signal.signal(signal.SIGTERM, _terminate) if _in_main_thread() else None
    try:
        with warnings.catch_warnings():
            # Overflow in a diverged run's numbers is reported by its status, in one line, not as warnings.
            warnings.simplefilter("ignore", RuntimeWarning)
            return args.handler(args)
    except InputError as error:
        print(f"leaderfollower: error: {_bounded(one_line(str(error)))}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as error:  # the output could not be written (disk full, permissions, ...)
        print(f"leaderfollower: error: {describe_write_error(error)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Terminated:
        print("leaderfollower: terminated", file=sys.stderr)
        return EXIT_TERMINATED
    except KeyboardInterrupt:
        print("leaderfollower: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as error:  # noqa: BLE001 (the last resort: no traceback ever reaches a user)
        return _internal_error(error)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        if argv is None and _in_main_thread():  # the command is over: a late Ctrl-C changes nothing
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)


MESSAGE_MAX = 400
"""The longest error line printed: a huge value quoted by a message is cut, not echoed."""


def _bounded(message: str) -> str:
    return message if len(message) <= MESSAGE_MAX else message[: MESSAGE_MAX - 3] + "..."


def _in_main_thread() -> bool:
    import threading  # noqa: PLC0415

    return threading.current_thread() is threading.main_thread()


def _internal_error(error: BaseException) -> int:
    """An unexpected exception: one line on stderr, the traceback in a log file it names (exit 4)."""
    what = one_line(f"{type(error).__name__}: {error}")[:200]
    try:
        fd, log = tempfile.mkstemp(prefix="leaderfollower-error-", suffix=".log")
        with os.fdopen(fd, "w", encoding="utf-8") as stream:
            stream.write("".join(traceback.format_exception(error)))
        where = f"the traceback is in {log}"
    except OSError:
        where = "no log file could be written"
    print(f"leaderfollower: internal error ({what}); {where}; please report it", file=sys.stderr)
    return EXIT_INTERNAL_ERROR


if __name__ == "__main__":
    sys.exit(main())
