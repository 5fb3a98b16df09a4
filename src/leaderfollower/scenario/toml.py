"""Scenario files: TOML text in, a validated :class:`~leaderfollower.scenario.Scenario` out.

This module checks the STRUCTURE and TYPES of a scenario file (which tables and keys exist, and
whether a value is a number, a string, a list or a table); the dataclasses of
:mod:`leaderfollower.scenario` check the VALUES. Whatever goes wrong (an unreadable file, a TOML
syntax error, an unknown key, a wrong type, a value out of range) surfaces as ONE
:class:`~leaderfollower.errors.ScenarioError` whose one-line message names the file, the field
path in TOML names (``robots[2].gains.kx``) and what was expected, so the command line can print
it without a traceback.

A robot's ``params`` and ``gains`` are merged key by key over ``[defaults]``; keys given nowhere
take the dataclass defaults, which are the paper's values. A robot's ``rho0`` defaults to
``defaults.rho0``, else to ``excitation.rho0``.
"""

from __future__ import annotations

import dataclasses
import io
import os
import stat
import tomllib
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from leaderfollower.core.physical import PHYSICAL_FIELDS
from leaderfollower.errors import ScenarioError
from leaderfollower.scenario.bundled import bundled_path
from leaderfollower.scenario.types import (
    Excitation,
    ExpressionReference,
    Gains,
    InitialState,
    ModelSettings,
    MonteCarlo,
    Noise,
    Output,
    Params,
    Physical,
    Reference,
    Robot,
    RobotLoop,
    Scenario,
    SetpointReference,
    Solver,
    TableReference,
    VanishingReference,
    robot_path,
)

__all__ = ["load_scenario", "read_toml", "scenario_from_dict", "with_overrides"]

T = TypeVar("T")

TOP_KEYS = (
    "name",
    "description",
    "duration",
    "controller",
    "output",
    "solver",
    "reference",
    "excitation",
    "defaults",
    "robots",
    "montecarlo",
    "robot_loop",
    "model",
)
MODEL_KEYS = ("coordinates",)
OUTPUT_KEYS = ("dt", "settle_tolerance", "min_separation_warning")
SOLVER_KEYS = ("rtol", "atol", "engine", "divergence_bound", "max_steps")
EXCITATION_KEYS = ("p", "rho0", "F_threshold", "rho_mode")
MONTECARLO_KEYS = ("runs", "seed", "position_spread", "heading_spread")
REFERENCE_KEYS = {
    "expression": ("v", "omega"),
    "vanishing": ("a", "b", "v0", "omega0"),
    "setpoint": (),
    "table": ("file",),
}
ROBOT_KEYS = (
    "name", "leader", "offset", "initial", "params", "physical", "gains", "estimate0", "B", "rho0", "nominal_params",
    "rate_hz",
)  # fmt: skip
DEFAULT_KEYS = ("params", "physical", "gains", "estimate0", "B", "rho0", "nominal_params")
MERGED_KEYS = ("params", "physical", "gains", "nominal_params")  # tables merged key by key over [defaults]
ROBOT_LOOP_KEYS = (
    "rate_hz",
    "torque_limit",
    "leader_acceleration",
    "delay_samples",
    "loss",
    "noise",
    "estimate_bounds",
    "adaptation",
    "plant_integrator",
)
NOISE_KEYS = ("seed", "position_std", "heading_std", "velocity_std")
INITIAL_KEYS = ("x", "y", "theta", "v", "omega")
PARAM_KEYS = ("m1", "m2", "c")
PHYSICAL_KEYS = PHYSICAL_FIELDS
GAIN_KEYS = ("kx", "ky", "ktheta", "kd", "gamma")

_MISSING = object()


# --- public API ----------------------------------------------------------------------------------


def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Read a TOML scenario file; any problem is one :class:`ScenarioError` naming the file.

    ``path`` may also name a bundled scenario (``"paper-pe-adaptive"``, see ``leaderfollower
    list``) when no such file exists. A table reference's CSV file is looked up relative to the
    scenario file's folder.
    """
    data, file = read_toml(path)
    return scenario_from_dict(data, source=str(file), base_dir=file.parent)


def read_toml(path: str | os.PathLike[str], what: str = "scenario") -> tuple[dict[str, Any], Path]:
    """The parsed content of a TOML file and its path (a bundled scenario's when ``path`` names one
    and no such file exists); any problem is one :class:`ScenarioError` naming the file."""
    source = os.fspath(path)
    file = Path(source)
    if not file.exists() and (bundled := bundled_path(source)) is not None:
        source, file = str(bundled), bundled
    try:
        raw = read_bounded(file)
    except _Unreadable as error:
        hint = ", nor a bundled scenario of that name (see leaderfollower list)" if str(error) == "no such file" else ""
        raise ScenarioError("", f"cannot read the {what}: {error}{hint}", source) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as error:
        raise ScenarioError("", f"cannot read the {what}: not UTF-8 text (byte {error.start})", source) from None
    try:
        return tomllib.loads(text), file
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError("", f"invalid TOML: {_one_line(str(error))}", source) from None
    except RecursionError:
        raise ScenarioError("", "invalid TOML: values nested too deeply", source) from None


def scenario_from_dict(data: Mapping[str, Any], source: str = "<dict>", base_dir: Path | None = None) -> Scenario:
    """Build a :class:`Scenario` from parsed TOML (nested dicts and lists).

    ``source`` names the origin in error messages; ``base_dir`` is where a table reference's
    relative ``file`` is looked up (the current folder when None).
    """
    try:
        return _build(data, Path.cwd() if base_dir is None else Path(base_dir))
    except ScenarioError as error:
        raise error.in_file(source) from None


def with_overrides(scenario: Scenario, **changes: Any) -> Scenario:
    """A copy of ``scenario`` with some top-level fields replaced, validated again."""
    return dataclasses.replace(scenario, **changes)


# --- bounded reads ---------------------------------------------------------------------------------

MAX_FILE_BYTES = 64 * 1024 * 1024
"""The largest scenario or table file read (64 MiB): anything larger is bad input, not a hang."""


class _Unreadable(Exception):
    """Why a file could not be read, as the end of a one-line message (never its contents)."""


def read_bounded(file: Path, limit: int = MAX_FILE_BYTES) -> bytes:
    """The bytes of ``file``, which must be a regular file of at most ``limit`` bytes.

    The file is opened without blocking (a FIFO or a device never hangs the open) and checked with
    ``fstat`` before anything is read; the read itself is bounded by ``limit + 1`` bytes, so a file
    that grows while it is read is refused too.
    """
    try:
        fd = os.open(file, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY | os.O_CLOEXEC)
    except FileNotFoundError:
        raise _Unreadable("no such file") from None
    except IsADirectoryError:
        raise _Unreadable("it is a directory") from None
    except OSError as error:
        raise _Unreadable(_one_line(error.strerror or type(error).__name__)) from None
    try:
        info = os.fstat(fd)
        if stat.S_ISDIR(info.st_mode):
            raise _Unreadable("it is a directory")
        if not stat.S_ISREG(info.st_mode):
            raise _Unreadable("not a regular file (a device, a pipe or a socket)")
        if info.st_size > limit:
            raise _Unreadable(f"larger than the limit of {limit // (1024 * 1024)} MiB ({info.st_size} bytes)")
        chunks, size = [], 0
        while size <= limit:
            chunk = os.read(fd, limit + 1 - size)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        if size > limit:
            raise _Unreadable(f"larger than the limit of {limit // (1024 * 1024)} MiB")
        return b"".join(chunks)
    except OSError as error:
        raise _Unreadable(_one_line(error.strerror or type(error).__name__)) from None
    finally:
        os.close(fd)


# --- structure and type checks -------------------------------------------------------------------


def _one_line(text: str) -> str:
    return " ".join(text.split())


def _describe(value: Any) -> str:
    """A short, one-line description of a TOML value for error messages."""
    if isinstance(value, bool):
        return f"the boolean {'true' if value else 'false'}"
    if isinstance(value, Mapping):
        return "a table"
    if isinstance(value, list):
        return f"an array of {len(value)} item{'' if len(value) == 1 else 's'}"
    if isinstance(value, str):
        text = repr(value[:40]) if len(value) <= 40 else repr(value[:40])[:-1] + "...'"
        return f"the string {text}"
    text = _one_line(repr(value))
    return text if len(text) <= 40 else text[:40] + "..."


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _table(value: Any, path: str, what: str = "a table") -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise ScenarioError(path, f"expected {what}, got {_describe(value)}")
    for key in value:
        if not isinstance(key, str):
            raise ScenarioError(path, f"expected string keys, got {_describe(key)}")
    return dict(value)


def _check_keys(table: Mapping[str, Any], path: str, allowed: tuple[str, ...], required: tuple[str, ...] = ()) -> None:
    """Reject unknown keys, then missing required ones (in the order of ``allowed``)."""
    for key in table:
        if key not in allowed:
            where = "" if path else "top-level "
            raise ScenarioError(
                path,
                f"unknown {where}key '{key}' (expected one of: {', '.join(allowed)})",
            )
    for key in required:
        if key not in table:
            raise ScenarioError(_join(path, key), "missing required key")


def _number(value: Any, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(path, f"expected a number, got {_describe(value)}")
    try:
        return float(value)
    except OverflowError:
        raise ScenarioError(path, "expected a finite number, got an integer too large") from None


def _whole(value: Any, path: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ScenarioError(path, f"expected a whole number, got {_describe(value)}")
    return value


def _string(value: Any, path: str, what: str = "a string") -> str:
    if not isinstance(value, str):
        raise ScenarioError(path, f"expected {what}, got {_describe(value)}")
    return value


def _expression_text(value: Any, path: str) -> str:
    return _string(value, path, 'an expression of t as a string, e.g. "0.5*sin(0.3*t)"')


def _numbers(value: Any, path: str, size: int) -> tuple[float, ...]:
    what = f"a list of {size} numbers"
    if not isinstance(value, list):
        raise ScenarioError(path, f"expected {what}, got {_describe(value)}")
    if len(value) != size:
        raise ScenarioError(path, f"expected {what}, got {len(value)} item{'s' * (len(value) != 1)}")
    return tuple(_number(item, f"{path}[{k}]") for k, item in enumerate(value))


def _matrix2(value: Any, path: str) -> tuple[tuple[float, ...], ...]:
    what = "a 2x2 matrix [[b11, b12], [b21, b22]]"
    if not isinstance(value, list) or len(value) != 2:
        raise ScenarioError(path, f"expected {what}, got {_describe(value)}")
    rows = []
    for k, row in enumerate(value):
        if not isinstance(row, list) or len(row) != 2:
            raise ScenarioError(f"{path}[{k}]", f"expected a row of 2 numbers in {what}, got {_describe(row)}")
        rows.append(tuple(_number(item, f"{path}[{k}][{j}]") for j, item in enumerate(row)))
    return tuple(rows)


def _number_table(value: Any, path: str, keys: tuple[str, ...]) -> dict[str, float]:
    """A table whose keys are all optional numbers, e.g. ``params`` or ``gains``."""
    table = _table(value, path, f"a table with keys among {', '.join(keys)}")
    _check_keys(table, path, keys)
    return {key: _number(item, _join(path, key)) for key, item in table.items()}


def _make(cls: Callable[..., T], prefix: str, **kwargs: Any) -> T:
    """Build a dataclass, putting ``prefix`` before the field path of any error it raises."""
    try:
        return cls(**kwargs)
    except ScenarioError as error:
        raise error.within(prefix) from None


def _section(data: Mapping[str, Any], key: str) -> dict[str, Any] | None:
    """An optional top-level table, or None when it is absent."""
    if key not in data:
        return None
    return _table(data[key], key, f"a table [{key}]")


# --- sections ------------------------------------------------------------------------------------


# How each key of a settings table is read (a plain number unless listed here).
_SETTING_READERS: dict[str, Callable[[Any, str], Any]] = {
    "solver.engine": _string,
    "solver.max_steps": _whole,
    "excitation.p": _expression_text,
    "excitation.rho_mode": _string,
    "model.coordinates": _string,
    "montecarlo.runs": _whole,
    "montecarlo.seed": _whole,
}


def _settings(data: Mapping[str, Any], section: str, cls: type, keys: tuple[str, ...]) -> Any:
    """An optional settings table ([output], [solver], [excitation], [montecarlo]) as ``cls``;
    ``None`` when the table is absent."""
    table = _section(data, section)
    if table is None:
        return None
    _check_keys(table, section, keys)
    values = {
        key: _SETTING_READERS.get(f"{section}.{key}", _number)(item, f"{section}.{key}") for key, item in table.items()
    }
    return _make(cls, section, **values)


def _reference(data: Mapping[str, Any], base_dir: Path) -> Reference:
    if "reference" not in data:
        raise ScenarioError("reference", "missing required table [reference]")
    table = _table(data["reference"], "reference", "a table [reference]")
    if "kind" not in table:
        raise ScenarioError("reference.kind", f"missing required key (one of: {', '.join(REFERENCE_KEYS)})")
    kind = _string(table["kind"], "reference.kind")
    if kind not in REFERENCE_KEYS:
        raise ScenarioError("reference.kind", f"expected one of {', '.join(REFERENCE_KEYS)}, got {kind!r}")
    keys = REFERENCE_KEYS[kind]
    for key in table:
        if key not in ("kind", *keys, "start"):
            raise ScenarioError(
                "reference",
                f"unknown key '{key}' for kind '{kind}' (expected one of: {', '.join(('kind', *keys, 'start'))})",
            )
    for key in keys:
        if key not in table:
            raise ScenarioError(f"reference.{key}", f"missing required key for kind '{kind}'")
    start: dict[str, Any] = {}
    if "start" in table:
        start["start"] = _numbers(table["start"], "reference.start", 3)
    if kind == "expression":
        v = _expression_text(table["v"], "reference.v")
        omega = _expression_text(table["omega"], "reference.omega")
        return _make(ExpressionReference, "reference", v=v, omega=omega, **start)
    if kind == "vanishing":
        values = {key: _number(table[key], f"reference.{key}") for key in keys}
        return _make(VanishingReference, "reference", **values, **start)
    if kind == "setpoint":
        return _make(SetpointReference, "reference", **start)
    name = _string(table["file"], "reference.file", "a CSV file name as a string")
    file = Path(name)
    if not file.is_absolute():
        file = base_dir / file
    t, v, omega = _read_table(file, name)
    try:
        return TableReference(t=t, v=v, omega=omega, source=str(file), **start)
    except ScenarioError as error:
        if error.field == "start":
            raise error.within("reference") from None
        raise ScenarioError("reference.file", f"'{name}': column {error.field}: {error.message}") from None


def _read_table(file: Path, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Columns t, v, omega of a CSV file with an optional header line ``t,v,omega``.

    Errors name the file as the scenario gives it (its first 40 characters) and, for a table that
    does not parse, the line number and column: never a line of the file.
    """
    shown = name if len(name) <= 40 else name[:40] + "..."
    try:
        text = read_bounded(file).decode("utf-8")
    except _Unreadable as error:
        raise ScenarioError("reference.file", f"cannot read '{shown}': {error}") from None
    except UnicodeDecodeError as error:
        raise ScenarioError("reference.file", f"cannot read '{shown}': not UTF-8 text (byte {error.start})") from None
    lines = text.splitlines()
    skip = 0
    if lines and not _numeric_line(lines[0]):
        skip = 1  # a header
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            table = np.loadtxt(io.StringIO(text), delimiter=",", ndmin=2, skiprows=skip, dtype=float)
    except Exception:  # noqa: BLE001 (locate the cell that does not parse, without quoting it)
        raise ScenarioError("reference.file", f"'{shown}': {_first_bad_cell(lines, skip)}") from None
    if table.shape[0] == 0:
        raise ScenarioError("reference.file", f"'{name}': expected rows t,v,omega, got no data")
    if table.shape[1] != 3:
        raise ScenarioError("reference.file", f"'{name}': expected 3 columns t,v,omega, got {table.shape[1]}")
    return table[:, 0], table[:, 1], table[:, 2]


def _numeric_line(line: str) -> bool:
    try:
        [float(cell) for cell in line.split(",")]
    except ValueError:
        return False
    return True


def _first_bad_cell(lines: list[str], skip: int) -> str:
    """Where a CSV table first fails to parse: ``line L, column C: ...`` (1-based), no contents."""
    width = None
    for number, line in enumerate(lines[skip:], start=skip + 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        cells = line.split("#", 1)[0].split(",")
        for column, cell in enumerate(cells, start=1):
            try:
                float(cell)
            except ValueError:
                return f"line {number}, column {column}: expected a number"
        if width is None:
            width = len(cells)
        elif len(cells) != width:
            return f"line {number}: expected {width} columns t,v,omega like the lines before, got {len(cells)}"
    return "expected rows of numbers t,v,omega"


# --- robots --------------------------------------------------------------------------------------


def _robot_fields(table: Mapping[str, Any], path: str) -> dict[str, Any]:
    """Type-check the keys a robot and ``[defaults]`` share (params and gains stay dicts)."""
    fields: dict[str, Any] = {}
    if "params" in table:
        fields["params"] = _number_table(table["params"], _join(path, "params"), PARAM_KEYS)
    if "params" in table and "physical" in table:
        raise ScenarioError(
            _join(path, "physical"), "expected params or physical, not both (params derive from physical)"
        )
    if "physical" in table:
        fields["physical"] = _number_table(table["physical"], _join(path, "physical"), PHYSICAL_KEYS)
    if "gains" in table:
        fields["gains"] = _number_table(table["gains"], _join(path, "gains"), GAIN_KEYS)
    if "estimate0" in table:
        fields["estimate0"] = _numbers(table["estimate0"], _join(path, "estimate0"), 3)
    if "B" in table:
        fields["B"] = _matrix2(table["B"], _join(path, "B"))
    if "rho0" in table:
        fields["rho0"] = _number(table["rho0"], _join(path, "rho0"))
    if "nominal_params" in table:
        fields["nominal_params"] = _number_table(table["nominal_params"], _join(path, "nominal_params"), PARAM_KEYS)
    return fields


def _build_robot(
    fields: Mapping[str, Any],
    path: str,
    name: str,
    leader: str,
    initial: InitialState,
    offset: dict[str, Any],
) -> Robot:
    """A Robot from merged, type-checked fields; errors are reported under ``path``."""
    gains = _make(Gains, _join(path, "gains"), **fields.get("gains", {}))
    extra = {key: fields[key] for key in ("estimate0", "B", "rho0", "rate_hz") if key in fields}
    if "physical" in fields:
        physical_path = _join(path, "physical")
        _check_keys(fields["physical"], physical_path, PHYSICAL_KEYS, required=PHYSICAL_KEYS)
        physical = _make(Physical, physical_path, **fields["physical"])
        params = _make(Params, physical_path, **_params_dict(physical.model_params()))
        extra["physical"] = physical
    else:
        params = _make(Params, _join(path, "params"), **fields.get("params", {}))
    if "nominal_params" in fields:  # keys not given are the robot's true params
        nominal = {**_params_dict(params), **fields["nominal_params"]}
        extra["nominal_params"] = _make(Params, _join(path, "nominal_params"), **nominal)
    return _make(
        Robot,
        path,
        name=name,
        leader=leader,
        initial=initial,
        params=params,
        gains=gains,
        **offset,
        **extra,
    )


def _params_dict(params: Params) -> dict[str, float]:
    return {name: getattr(params, name) for name in PARAM_KEYS}


def _defaults(data: Mapping[str, Any], rho0: float) -> dict[str, Any]:
    """``[defaults]``, type-checked and validated on its own so its errors name ``defaults.*``."""
    table = _section(data, "defaults")
    fields: dict[str, Any] = {"rho0": rho0}
    if table is None:
        return fields
    _check_keys(table, "defaults", DEFAULT_KEYS)
    fields.update(_robot_fields(table, "defaults"))
    _build_robot(fields, "defaults", "defaults", "reference", InitialState(0.0, 0.0, 0.0), {"offset": (0.0, 0.0)})
    return fields


def _robots(data: Mapping[str, Any], defaults: Mapping[str, Any]) -> tuple[Robot, ...]:
    if "robots" not in data:
        raise ScenarioError("robots", "missing required array of tables [[robots]]")
    items = data["robots"]
    if not isinstance(items, list):
        raise ScenarioError("robots", f"expected an array of tables [[robots]], got {_describe(items)}")
    robots = []
    for i, item in enumerate(items):
        table = _table(item, f"robots[{i}]", "a table (one [[robots]] entry)")
        path = robot_path(i, table.get("name"))
        _check_keys(table, path, ROBOT_KEYS, required=("name", "leader", "initial"))
        if "offset" not in table:
            raise ScenarioError(
                f"{path}.offset",
                "missing required key: [d_x, d_y] in the global frame, the follower's place being "
                "(x_l - d_x, y_l - d_y) (see docs/model.md); [0, 0] puts it on its leader",
            )
        name = _string(table["name"], f"{path}.name", "a robot name as a string")
        leader = _string(table["leader"], f"{path}.leader", "a robot name or 'reference'")
        initial_table = _table(table["initial"], f"{path}.initial", "a table { x, y, theta } (v, omega optional)")
        _check_keys(initial_table, f"{path}.initial", INITIAL_KEYS, required=("x", "y", "theta"))
        initial_values = {key: _number(value, f"{path}.initial.{key}") for key, value in initial_table.items()}
        initial = _make(InitialState, f"{path}.initial", **initial_values)
        offset = {"offset": _numbers(table["offset"], f"{path}.offset", 2)}
        own = _robot_fields(table, path)
        if "rate_hz" in table:
            own["rate_hz"] = _number(table["rate_hz"], f"{path}.rate_hz")
        fields = dict(defaults)
        # A robot's own params replace [defaults] physical, and its own physical [defaults] params.
        for own_key, other in (("params", "physical"), ("physical", "params")):
            if own_key in own:
                fields.pop(other, None)
        for key, value in own.items():
            if key in MERGED_KEYS:
                fields[key] = {**defaults.get(key, {}), **value}
            else:
                fields[key] = value
        robots.append(_build_robot(fields, path, name, leader, initial, offset))
    return tuple(robots)


# --- the whole file ------------------------------------------------------------------------------


def _build(data: Any, base_dir: Path) -> Scenario:
    data = _table(data, "", "a table of scenario keys")
    _check_keys(data, "", TOP_KEYS, required=("name", "duration", "controller"))
    name = _string(data["name"], "name", "a scenario name as a string")
    description = _string(data.get("description", ""), "description", "one line of text")
    duration = _number(data["duration"], "duration")
    controller = _string(data["controller"], "controller")
    output = _settings(data, "output", Output, OUTPUT_KEYS) or Output()
    solver = _settings(data, "solver", Solver, SOLVER_KEYS) or Solver()
    reference = _reference(data, base_dir)
    excitation = _settings(data, "excitation", Excitation, EXCITATION_KEYS) or Excitation()
    defaults = _defaults(data, excitation.rho0)
    robots = _robots(data, defaults)
    montecarlo = _settings(data, "montecarlo", MonteCarlo, MONTECARLO_KEYS)
    robot_loop = _robot_loop(data)
    model = _settings(data, "model", ModelSettings, MODEL_KEYS) or ModelSettings()
    return Scenario(
        name=name,
        description=description,
        duration=duration,
        controller=controller,
        reference=reference,
        robots=robots,
        excitation=excitation,
        output=output,
        solver=solver,
        montecarlo=montecarlo,
        robot_loop=robot_loop,
        model=model,
    )


# --- the sampled-data loop -----------------------------------------------------------------------


def _robot_loop(data: Mapping[str, Any]) -> RobotLoop | None:
    """``[robot_loop]`` with its ``noise`` and ``estimate_bounds`` tables; None when absent."""
    table = _section(data, "robot_loop")
    if table is None:
        return None
    _check_keys(table, "robot_loop", ROBOT_LOOP_KEYS)
    values: dict[str, Any] = {}
    for key, item in table.items():
        path = f"robot_loop.{key}"
        if key in ("leader_acceleration", "adaptation", "plant_integrator"):
            values[key] = _string(item, path)
        elif key == "delay_samples":
            values[key] = _whole(item, path)
        elif key == "noise":
            noise = _table(item, path, "a table [robot_loop.noise]")
            _check_keys(noise, path, NOISE_KEYS)
            read = {k: (_whole if k == "seed" else _number)(v, f"{path}.{k}") for k, v in noise.items()}
            values[key] = _make(Noise, path, **read)
        elif key == "estimate_bounds":
            bounds = _table(item, path, "a table { m1 = [low, high], m2 = [low, high], c = [low, high] }")
            _check_keys(bounds, path, PARAM_KEYS, required=PARAM_KEYS)
            values[key] = tuple(_numbers(bounds[name], f"{path}.{name}", 2) for name in PARAM_KEYS)
        else:
            values[key] = _number(item, path)
    return _make(RobotLoop, "robot_loop", **values)
