"""Sweeps: a grid (or a Latin-hypercube or Sobol sample) of points in the space of scenario
settings, each point a Monte-Carlo study over initial conditions, run on Dask.

A sweep file names a base scenario and the *axes*, dotted paths into the scenario file
(``defaults.gains.kd``, ``robots.R2.gains.kd``, ``excitation.p``) with their values. Every point is
validated before anything runs. Tasks are chunks of runs of one point; the client collects them
with ``as_completed`` and writes each finished chunk at once as ``runs/part-<chunk>.parquet``
(written to a temporary name and renamed, so a part on disk is always whole). Run k of every point
starts from the same initial condition (common random numbers), and a run's row is the same bit
for bit on any executor as in the in-process :func:`~leaderfollower.studies.montecarlo.montecarlo`.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import hashlib
import io
import itertools
import json
import math
import os
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from leaderfollower.engine import capabilities
from leaderfollower.engine.outputs import TEMP_PREFIX, TEMP_SUFFIX, atomic_write
from leaderfollower.engine.results import write_json
from leaderfollower.errors import InputError, ScenarioError
from leaderfollower.scenario.toml import read_toml, scenario_from_dict
from leaderfollower.scenario.types import MonteCarlo, Scenario
from leaderfollower.studies.montecarlo import Study, _RunContext, study_columns, study_engines

SAMPLINGS = ("grid", "latin", "sobol")
SWEEP_KEYS = ("base", "name", "axes", "sampling", "montecarlo")
SAMPLING_KEYS = ("kind", "points", "seed")
MONTECARLO_KEYS = ("runs", "seed", "position_spread", "heading_spread")
MAX_POINTS = 1_000_000
STATE_FILE = "sweep.json"
PARTS = "runs"
SUMMARY_COLUMNS = ("runs", "fraction_converged", "settle_p50", "settle_p90", "never_settled", "worst_run")


@dataclass(frozen=True)
class Sweep:
    """A validated sweep: the base scenario's file content, the axes and their points."""

    name: str
    source: str
    digest: str  # sha256 of the sweep file and of the base scenario file
    base: Mapping[str, Any]  # the base scenario file, parsed
    base_dir: str  # where the base's table files are looked up
    axes: tuple[str, ...]
    axis_values: tuple[tuple[Any, ...], ...]  # as written in the file (values, or [low, high])
    sampling: str
    points: tuple[tuple[Any, ...], ...]  # one value per axis
    spec: MonteCarlo

    def scenario_data(self, point: int) -> dict[str, Any]:
        """The base scenario file's content with point ``point``'s values put in."""
        data = copy.deepcopy(dict(self.base))
        for axis, value in zip(self.axes, self.points[point], strict=True):
            set_path(data, axis, value)
        data["montecarlo"] = dataclasses.asdict(self.spec)
        return data

    def scenario(self, point: int) -> Scenario:
        """The validated scenario of point ``point``."""
        return build_point(self.scenario_data(point), self.base_dir, f"{self.source}: point {point}")

    @property
    def runs(self) -> int:
        return self.spec.runs

    def chunks(self, size: int) -> list[tuple[int, int, int, int]]:
        """``(chunk, point, first run, end run)`` of every task, chunk ids in order: each point's
        runs cut into chunks of at most ``size`` runs, of sizes that differ by one at most (so that
        no short chunk is left to run alone at the end)."""
        count = math.ceil(self.runs / size)
        bounds = [k * self.runs // count for k in range(count + 1)]
        tasks = []
        for point in range(len(self.points)):
            for start, stop in zip(bounds[:-1], bounds[1:], strict=True):
                tasks.append((len(tasks), point, start, stop))
        return tasks

    def columns(self, scenario: Scenario) -> tuple[str, ...]:
        """The dataset's columns: point, the axes, run, seed, then the runs.csv columns."""
        study = [c for c in study_columns(scenario) if c != "run"]
        return ("point", *self.axes, "run", "seed", *study)


def build_point(data: Mapping[str, Any], base_dir: str, source: str) -> Scenario:
    return scenario_from_dict(data, source=source, base_dir=Path(base_dir))


# --- dotted paths -----------------------------------------------------------------------------


def set_path(data: dict[str, Any], dotted: str, value: Any) -> None:
    """Put ``value`` at a dotted path of a scenario file's content: ``defaults.gains.kd``,
    ``excitation.p``, or ``robots.<name>.<key>...`` for one robot (tables are created as needed)."""
    keys = dotted.split(".")
    if not dotted or any(not key for key in keys):
        raise KeyError("expected a dotted path of keys such as defaults.gains.kd")
    node: Any = data
    if keys[0] == "robots":
        if len(keys) < 3:
            raise KeyError("expected robots.<name>.<key>")
        robots = data.get("robots")
        matches = (
            [r for r in robots if isinstance(r, dict) and r.get("name") == keys[1]] if isinstance(robots, list) else []
        )
        if len(matches) != 1:
            raise KeyError(f"the base scenario has no robot named '{keys[1]}'")
        node, keys = matches[0], keys[2:]
    for key in keys[:-1]:
        child = node.setdefault(key, {})
        if not isinstance(child, dict):
            raise KeyError(f"'{key}' is not a table in the base scenario")
        node = child
    node[keys[-1]] = value


# --- reading a sweep file ---------------------------------------------------------------------


def load_sweep(path: str | os.PathLike[str]) -> Sweep:
    """Read and validate a sweep file and every point's scenario; any problem is one
    :class:`ScenarioError` naming the file and the field (an axis and its value)."""
    data, file = read_toml(path, what="sweep")
    source = str(file)
    try:
        return _build(data, file)
    except ScenarioError as error:
        raise error if error.source else error.in_file(source) from None


def _build(data: dict[str, Any], file: Path) -> Sweep:
    unknown = sorted(set(data) - set(SWEEP_KEYS))
    if unknown:
        raise ScenarioError("", f"unknown key '{unknown[0]}' (expected one of: {', '.join(SWEEP_KEYS)})")
    for key in ("base", "axes"):
        if key not in data:
            raise ScenarioError(key, "missing required key")
    if not isinstance(data["base"], str):
        raise ScenarioError("base", "expected a scenario file relative to the sweep file, or a bundled name")
    base_path = file.parent / data["base"]
    base, base_file = read_toml(base_path if base_path.exists() else data["base"])
    name = data.get("name", file.stem)
    if not isinstance(name, str) or not name.strip():
        raise ScenarioError("name", "expected a non-empty string")
    axes_table = data["axes"]
    if not isinstance(axes_table, dict) or not axes_table:
        raise ScenarioError("axes", 'expected a table of dotted paths, e.g. "defaults.gains.kd" = [5.0, 10.0]')
    sampling = data.get("sampling", {})
    if not isinstance(sampling, dict):
        raise ScenarioError("sampling", "expected a table { kind, points, seed }")
    for key in sampling:
        if key not in SAMPLING_KEYS:
            raise ScenarioError("sampling", f"unknown key '{key}' (expected one of: {', '.join(SAMPLING_KEYS)})")
    kind = sampling.get("kind", "grid")
    if kind not in SAMPLINGS:
        raise ScenarioError("sampling.kind", f"expected one of {', '.join(SAMPLINGS)}, got {kind!r}")
    axes = tuple(axes_table)
    values = tuple(_axis_values(axis, axes_table[axis], kind) for axis in axes)
    points = _points(kind, values, sampling)
    spec = _montecarlo(data.get("montecarlo", {}))
    digest = hashlib.sha256(file.read_bytes() + b"\0" + base_file.read_bytes()).hexdigest()
    sweep = Sweep(
        name=name,
        source=str(file),
        digest=digest,
        base=base,
        base_dir=str(base_file.parent),
        axes=axes,
        axis_values=values,
        sampling=kind,
        points=points,
        spec=spec,
    )
    _check_points(sweep)
    return sweep


def _axis_values(axis: str, value: Any, kind: str) -> tuple[Any, ...]:
    field = f"axes.{axis}"
    if not isinstance(value, list) or not value:
        raise ScenarioError(field, "expected a non-empty list of values")
    if kind == "grid":
        return tuple(value)
    if len(value) != 2 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise ScenarioError(field, f"expected [low, high] for {kind} sampling")
    low, high = float(value[0]), float(value[1])
    if not (math.isfinite(low) and math.isfinite(high) and low < high):
        raise ScenarioError(field, f"expected finite low < high, got [{low}, {high}]")
    return (low, high)


def _points(kind: str, values: Sequence[tuple[Any, ...]], sampling: Mapping[str, Any]) -> tuple[tuple[Any, ...], ...]:
    if kind == "grid":
        count = math.prod(len(v) for v in values)
        if count > MAX_POINTS:
            raise ScenarioError("axes", f"expected at most {MAX_POINTS} grid points, got {count}")
        return tuple(itertools.product(*values))
    from scipy.stats import qmc  # noqa: PLC0415

    points = sampling.get("points")
    seed = sampling.get("seed", 0)
    for key, number, low in (("points", points, 1), ("seed", seed, 0)):
        if isinstance(number, bool) or not isinstance(number, int) or number < low:
            raise ScenarioError(f"sampling.{key}", f"expected a whole number >= {low}, got {number!r}")
    if points > MAX_POINTS:
        raise ScenarioError("sampling.points", f"expected at most {MAX_POINTS}, got {points}")
    engine = (qmc.LatinHypercube if kind == "latin" else qmc.Sobol)(d=len(values), seed=np.random.default_rng(seed))
    unit = engine.random(points)
    low = np.array([v[0] for v in values])
    high = np.array([v[1] for v in values])
    return tuple(tuple(float(x) for x in row) for row in qmc.scale(unit, low, high))


def _montecarlo(table: Any) -> MonteCarlo:
    if not isinstance(table, dict):
        raise ScenarioError("montecarlo", "expected a table { runs, seed, position_spread, heading_spread }")
    for key in table:
        if key not in MONTECARLO_KEYS:
            raise ScenarioError("montecarlo", f"unknown key '{key}' (expected one of: {', '.join(MONTECARLO_KEYS)})")
    try:
        return MonteCarlo(**table)
    except ScenarioError as error:
        raise error.within("montecarlo") from None
    except TypeError as error:
        raise ScenarioError("montecarlo", str(error)) from None


def _check_points(sweep: Sweep) -> None:
    """Every point must make a valid scenario: the first bad one is named by its axes' values."""
    for point in range(len(sweep.points)):
        try:
            data = sweep.scenario_data(point)
        except KeyError as error:
            axis = next(a for a in sweep.axes if _fails(sweep.base, a))
            raise ScenarioError(f"axes.{axis}", str(error.args[0])) from None
        try:
            build_point(data, sweep.base_dir, "")
        except ScenarioError as error:
            pairs = list(zip(sweep.axes, sweep.points[point], strict=True))
            culprits = [(a, v) for a, v in pairs if not _valid_alone(sweep, a, v)] or pairs
            where = ", ".join(f"{a} = {_short(v)}" for a, v in culprits)
            raise ScenarioError(f"axes.{where}", f"makes an invalid scenario: {error.field}: {error.message}") from None


def _valid_alone(sweep: Sweep, axis: str, value: Any) -> bool:
    """Whether the base scenario with only ``axis`` set to ``value`` is valid."""
    data = copy.deepcopy(dict(sweep.base))
    set_path(data, axis, value)
    try:
        build_point(data, sweep.base_dir, "")
    except ScenarioError:
        return False
    return True


def _fails(base: Mapping[str, Any], axis: str) -> bool:
    try:
        set_path(copy.deepcopy(dict(base)), axis, 0.0)
    except KeyError:
        return True
    return False


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


# --- running ----------------------------------------------------------------------------------


def run_chunk(data: Mapping[str, Any], base_dir: str, point: int, start: int, stop: int) -> list[dict[str, Any]]:
    """The rows of runs ``start .. stop - 1`` of one point (a Dask task: plain data in and out)."""
    scenario = build_point(data, base_dir, f"point {point}")
    spec = scenario.montecarlo
    return _RunContext(scenario, spec, notice=lambda line: None).rows(range(start, stop))  # the client said it


def part_path(out: Path, chunk: int) -> Path:
    return out / PARTS / f"part-{chunk:06d}.parquet"


def done_chunks(out: Path) -> set[int]:
    """Chunks whose part is on disk (whole by construction: parts appear by rename)."""
    folder = out / PARTS
    if not folder.is_dir():
        return set()
    return {int(p.stem.split("-")[1]) for p in folder.glob("part-*.parquet")}


def write_part(out: Path, chunk: int, rows: list[dict[str, Any]], columns: Sequence[str]) -> Path:
    """Write one chunk's rows as a Parquet file, whole or not at all."""
    import pyarrow as pa  # noqa: PLC0415
    import pyarrow.parquet as pq  # noqa: PLC0415

    table = pa.table({name: [row[name] for row in rows] for name in columns})
    target = part_path(out, chunk)
    atomic_write(target, lambda stream: pq.write_table(table, stream))
    return target


def _state(sweep: Sweep, chunk: int) -> dict[str, Any]:
    return {
        "name": sweep.name,
        "sweep_file": sweep.source,
        "digest": sweep.digest,
        "sampling": sweep.sampling,
        "axes": {axis: list(values) for axis, values in zip(sweep.axes, sweep.axis_values, strict=True)},
        "points": [list(point) for point in sweep.points],
        "montecarlo": dataclasses.asdict(sweep.spec),
        "chunk": chunk,
        "chunks": len(sweep.chunks(chunk)),
    }


def prepare(sweep: Sweep, out: Path, chunk: int, resume: bool, create: bool = True) -> set[int]:
    """Check ``out`` against the sweep (a new folder, or the same sweep when resuming) and return
    the chunks already written; with ``create``, start the folder of a new sweep."""
    if chunk < 1:
        raise InputError(f"--chunk: expected a whole number >= 1, got {chunk}")
    state_file = out / STATE_FILE
    if resume:
        try:
            state = json.loads(state_file.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            raise InputError(f"--resume: {out} holds no sweep to resume ({STATE_FILE} missing or unreadable)") from None
        if state.get("digest") != sweep.digest:
            raise InputError(f"--resume: {sweep.source} (or its base scenario) changed since the sweep in {out} began")
        if state.get("chunk") != chunk:
            raise InputError(f"--chunk: the sweep in {out} uses chunks of {state.get('chunk')} runs, got {chunk}")
        for stale in (out / PARTS).glob(f"{TEMP_PREFIX}*{TEMP_SUFFIX}") if create else ():  # a client died writing
            stale.unlink(missing_ok=True)
        return done_chunks(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(f"--out: {out} is not empty (use --resume to finish a sweep, or a new folder)")
    if not create:
        return set()
    (out / PARTS).mkdir(parents=True, exist_ok=True)
    write_json(state_file, _state(sweep, chunk))
    return set()


def run_sweep(
    sweep: Sweep,
    out: Path,
    client: Any,
    chunk: int = 64,
    done: set[int] | None = None,
    progress: Callable[[int], None] | None = None,
) -> tuple[int, int]:
    """Run the chunks not in ``done`` (see :func:`prepare`) on a Dask ``client``, writing each as it
    finishes; returns (chunks written now, chunks in all). Ctrl-C stops after the chunks already
    finished are written (the rest is cancelled; ``--resume`` finishes it)."""
    from distributed import as_completed  # noqa: PLC0415

    done = set() if done is None else done
    tasks = [task for task in sweep.chunks(chunk) if task[0] not in done]
    if progress is not None:
        progress(sum(stop - start for c, _, start, stop in sweep.chunks(chunk) if c in done))
    data = {point: sweep.scenario_data(point) for point in {task[1] for task in tasks}}
    columns = {point: sweep.columns(sweep.scenario(point)) for point in data}
    notices: set[str] = set()  # an engine a point moves to, said once for the sweep (not per chunk)
    for point in sorted(data):
        capabilities.choose(sweep.scenario(point), study_engines(sweep.scenario(point)), notices.add)
    for line in sorted(notices):
        print(f"leaderfollower: {line}", file=sys.stderr)
    futures, task_of = [], {}
    for chunk_id, point, start, stop in tasks:
        future = client.submit(
            run_chunk, data[point], sweep.base_dir, point, start, stop, key=f"{sweep.digest[:12]}-chunk-{chunk_id}",
            pure=False, retries=2,
        )  # fmt: skip
        futures.append(future)
        task_of[future.key] = (chunk_id, point, start, stop)
    written: set[str] = set()

    def write(future: Any) -> None:
        chunk_id, point, start, stop = task_of[future.key]
        rows = future.result()
        for row in rows:
            row["point"], row["seed"] = point, sweep.spec.seed
            row.update(zip(sweep.axes, map(axis_cell, sweep.points[point]), strict=True))
        write_part(out, chunk_id, rows, columns[point])
        written.add(future.key)
        future.release()
        if progress is not None:
            progress(stop - start)

    try:
        for future in as_completed(futures):
            write(future)
    except KeyboardInterrupt:
        client.cancel([future for future in futures if not future.done()])
        for future in futures:  # finished while we were interrupted: keep them
            if future.key not in written and future.status == "finished":
                write(future)
        raise
    return len(written), len(sweep.chunks(chunk))


# --- reading the dataset and summarising ------------------------------------------------------


def read_rows(out: Path) -> list[dict[str, Any]]:
    """Every row of the dataset in ``out``, ordered by (point, run)."""
    import pyarrow.parquet as pq  # noqa: PLC0415

    rows: list[dict[str, Any]] = []
    for part in sorted((out / PARTS).glob("part-*.parquet")):
        rows += pq.read_table(part).to_pylist()
    return sorted(rows, key=lambda row: (row["point"], row["run"]))


def summarise(sweep: Sweep, out: Path) -> Path:
    """``summary.csv``: one row per point, its axes, the fraction of runs converged, the settling
    time's median and 90th percentile, the runs that never settle and the worst run."""
    by_point: dict[int, list[dict[str, Any]]] = {}
    for row in read_rows(out):
        by_point.setdefault(row["point"], []).append(row)
    header = ["point", *sweep.axes, *SUMMARY_COLUMNS]
    lines = []
    for point in range(len(sweep.points)):
        rows = by_point.get(point, [])
        scenario = sweep.scenario(point)
        study = Study(scenario, sweep.spec, study_columns(scenario), tuple(_float_cells(rows)))
        summary = study.summary()
        lines.append([
            point, *map(axis_cell, sweep.points[point]), len(rows), summary["fraction_converged"],
            summary["settle_time_percentiles"]["p50"], summary["settle_time_percentiles"]["p90"],
            summary["runs_never_settled"], summary["worst_run"],
        ])  # fmt: skip
    text = io.StringIO()
    writer = csv.writer(text)
    writer.writerow(header)
    writer.writerows([["" if cell is None else _cell(cell) for cell in line] for line in lines])
    return atomic_write(out / "summary.csv", text.getvalue().encode())


def axis_cell(value: Any) -> Any:
    """An axis value as a dataset cell: numbers and strings as they are, a table (a whole
    ``reference``, say) as its JSON text."""
    return json.dumps(value, sort_keys=True) if isinstance(value, (dict, list)) else value


def with_runs(sweep: Sweep, runs: int) -> Sweep:
    """The same sweep with ``runs`` runs per point (its digest changes with it)."""
    try:
        spec = dataclasses.replace(sweep.spec, runs=runs)
    except ScenarioError as error:
        raise InputError(f"--runs: {error.message}") from None
    digest = hashlib.sha256(f"{sweep.digest}:runs={runs}".encode()).hexdigest()
    return dataclasses.replace(sweep, spec=spec, digest=digest)


def _float_cells(rows: Iterable[dict[str, Any]]) -> Iterable[dict[str, Any]]:
    for row in rows:
        yield {key: (np.nan if value is None else value) for key, value in row.items()}


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return "" if math.isnan(value) else repr(value)
    return str(value)


def read_summary(out: Path) -> tuple[list[str], list[dict[str, str]]]:
    """The header and rows of ``summary.csv``."""
    path = out / "summary.csv"
    try:
        with open(path, newline="", encoding="utf-8") as stream:
            reader = csv.DictReader(stream)
            return list(reader.fieldnames or []), list(reader)
    except OSError:
        raise InputError(f"{path}: no summary of a finished sweep") from None
