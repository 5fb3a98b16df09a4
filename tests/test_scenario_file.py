"""Scenario files: the bundled scenarios hold the paper's settings, and every malformed file is
one readable ScenarioError naming the file and the field, never a traceback."""

from __future__ import annotations

import re
from importlib.resources import files
from pathlib import Path

import numpy as np
import pytest

from leaderfollower.errors import ScenarioError
from leaderfollower.scenario.toml import load_scenario, scenario_from_dict, with_overrides
from leaderfollower.scenario.types import (
    Excitation,
    ExpressionReference,
    Gains,
    InitialState,
    MonteCarlo,
    Output,
    Params,
    Robot,
    Scenario,
    SetpointReference,
    Solver,
    TableReference,
    VanishingReference,
)

SCENARIOS = Path(str(files("leaderfollower.scenario") / "files"))
BUNDLED = sorted(path.name for path in SCENARIOS.glob("*.toml"))

PAPER_OFFSETS = [(0.0, 0.0), (-1.0, 0.0), (0.5, -0.5), (0.0, 1.0)]
PAPER_INITIAL = [(-1.0, -2.0, 0.0), (-2.5, 1.0, 0.5), (1.0, 2.0, -0.5), (-3.0, -3.0, 1.0)]
PAPER_FILES = {
    "paper-pe-dynamic.toml": ("dynamic", ExpressionReference),
    "paper-pe-adaptive.toml": ("adaptive", ExpressionReference),
    "paper-vanishing-dynamic.toml": ("dynamic", VanishingReference),
    "paper-vanishing-adaptive.toml": ("adaptive", VanishingReference),
    "setpoint.toml": ("dynamic", SetpointReference),
}


def write(tmp_path: Path, text: str, name: str = "scenario.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


# --- the bundled scenarios -------------------------------------------------------------------------


def test_all_expected_scenarios_are_bundled() -> None:
    expected = {*PAPER_FILES, "branching-tree.toml", "recorded-reference.toml"}
    assert expected <= set(BUNDLED)


@pytest.mark.parametrize("name", BUNDLED)
def test_every_bundled_scenario_loads_and_says_what_it_is(name: str) -> None:
    scenario = load_scenario(SCENARIOS / name)
    assert isinstance(scenario, Scenario)
    assert scenario.name == name.removesuffix(".toml")
    first_line = (SCENARIOS / name).read_text(encoding="utf-8").splitlines()[0]
    assert first_line.startswith("# ")


@pytest.mark.parametrize("name", sorted(PAPER_FILES))
def test_paper_scenarios_hold_the_settings_of_section_v(name: str) -> None:
    controller, reference_class = PAPER_FILES[name]
    scenario = load_scenario(SCENARIOS / name)
    assert scenario.controller == controller
    assert isinstance(scenario.reference, reference_class)
    assert scenario.reference.start == (0.0, 0.0, 0.0)
    assert scenario.duration == 100.0
    assert scenario.output.dt == 0.05
    assert (scenario.solver.rtol, scenario.solver.atol) == (1e-8, 1e-10)
    assert scenario.excitation == Excitation(p="20*sin(0.5*t)", rho0=1.0, F_threshold=0.1)
    assert [robot.name for robot in scenario.robots] == ["R1", "R2", "R3", "R4"]
    assert [robot.leader for robot in scenario.robots] == ["reference", "R1", "R2", "R3"]
    assert [robot.offset for robot in scenario.robots] == PAPER_OFFSETS
    for robot, (x, y, theta) in zip(scenario.robots, PAPER_INITIAL, strict=True):
        assert robot.initial == InitialState(x, y, theta, 0.0, 0.0)
        assert robot.params == Params(m1=0.6227, m2=-0.2577, c=0.2025)
        assert robot.gains == Gains(kx=1.0, ky=1.0, ktheta=1.0, kd=15.0, gamma=10.0)
        assert robot.estimate0 == (0.0, 0.0, 0.0)
        assert robot.B == ((1.0, 0.0), (0.0, 1.0))
        assert robot.rho0 == 1.0
    assert list(scenario.tree.parents) == [-1, 0, 1, 2]


def test_paper_reference_signals() -> None:
    pe = load_scenario(SCENARIOS / "paper-pe-adaptive.toml").reference
    assert (pe.v, pe.omega) == ("1 + 0.5*sin(0.2*t)", "0.5*sin(0.3*t)")
    vanishing = load_scenario(SCENARIOS / "paper-vanishing-adaptive.toml").reference
    assert vanishing == VanishingReference(a=50.0, b=100.0, v0=1.0, omega0=1.0)


def test_branching_tree_is_a_tree_but_not_a_chain() -> None:
    scenario = load_scenario(SCENARIOS / "branching-tree.toml")
    assert scenario.controller == "adaptive"
    assert len(scenario.robots) >= 6
    leaders = {robot.name: robot.leader for robot in scenario.robots}
    assert leaders == {
        "R1": "reference", "R2": "R1", "R3": "R1", "R4": "R2", "R5": "R2", "R6": "R3",
    }  # fmt: skip
    assert list(scenario.tree.depth()) == [1, 2, 2, 3, 3, 3]
    poses = {(r.initial.x, r.initial.y, r.initial.theta) for r in scenario.robots}
    assert len(poses) == len(scenario.robots)
    # Target positions relative to R1 (x_i = x_leader - d_x) are pairwise at least 1 m apart.
    target = {"R1": np.zeros(2)}
    for robot in scenario.robots[1:]:
        target[robot.name] = target[robot.leader] - np.array(robot.offset)
    points = np.array(list(target.values()))
    gaps = np.linalg.norm(points[:, None] - points[None, :], axis=-1)
    assert gaps[~np.eye(len(points), dtype=bool)].min() >= 1.0 - 1e-12


def test_recorded_reference_reads_its_csv() -> None:
    scenario = load_scenario(SCENARIOS / "recorded-reference.toml")
    reference = scenario.reference
    assert isinstance(reference, TableReference)
    assert scenario.controller == "kinematic" and len(scenario.robots) == 3
    assert scenario.duration == 60.0
    t = np.asarray(reference.t)
    np.testing.assert_allclose(t, np.arange(121) * 0.5)
    np.testing.assert_allclose(reference.v, 0.8 + 0.3 * np.sin(0.15 * t), atol=1e-10)
    np.testing.assert_allclose(reference.omega, 0.4 * np.cos(0.25 * t), atol=1e-10)
    assert Path(reference.source) == SCENARIOS / "recorded-reference.csv"


# --- merging and equivalence -------------------------------------------------------------------------

MERGE_TEXT = """
name = "merge"
duration = 10.0
controller = "adaptive"
[reference]
kind = "setpoint"
[excitation]
rho0 = 0.5
[defaults]
gains = { kx = 2.0, kd = 12.0 }
params = { m1 = 1.0 }
[[robots]]
name = "A"
leader = "reference"
offset = [0.0, 0.0]
initial = { x = 0.0, y = 0.0, theta = 0.0 }
gains = { gamma = 5.0 }
[[robots]]
name = "B"
leader = "A"
offset = [1.0, -1.0]
initial = { x = 1, y = 2, theta = 3, v = 0.5, omega = -0.5 }
params = { c = 0.3 }
rho0 = 2.0
"""


def test_robot_tables_merge_key_by_key_over_defaults(tmp_path: Path) -> None:
    a, b = load_scenario(write(tmp_path, MERGE_TEXT)).robots
    assert a.gains == Gains(kx=2.0, ky=1.0, ktheta=1.0, kd=12.0, gamma=5.0)
    assert b.gains == Gains(kx=2.0, kd=12.0)
    assert a.params == Params(m1=1.0)
    assert b.params == Params(m1=1.0, c=0.3)
    assert a.rho0 == 0.5, "a robot's rho0 defaults to excitation.rho0"
    assert b.rho0 == 2.0
    assert b.initial == InitialState(1.0, 2.0, 3.0, 0.5, -0.5)


def test_defaults_rho0_overrides_excitation_rho0(tmp_path: Path) -> None:
    text = MERGE_TEXT.replace("[defaults]\n", "[defaults]\nrho0 = 0.25\n")
    a, b = load_scenario(write(tmp_path, text)).robots
    assert (a.rho0, b.rho0) == (0.25, 2.0)


def test_missing_keys_take_the_dataclass_defaults(tmp_path: Path) -> None:
    text = MERGE_TEXT.replace("[defaults]\ngains = { kx = 2.0, kd = 12.0 }\nparams = { m1 = 1.0 }\n", "")
    scenario = load_scenario(write(tmp_path, text))
    assert scenario.robots[0].gains == Gains(gamma=5.0)
    assert scenario.robots[1].params == Params(c=0.3)
    assert scenario.output == Output() and scenario.solver == Solver()
    assert scenario.montecarlo is None


EQUIVALENT_TEXT = """
name = "built"
duration = 30
controller = "dynamic"
[output]
dt = 0.1
[solver]
rtol = 1e-6
atol = 1e-9
engine = "scipy"
divergence_bound = 1e5
[reference]
kind = "expression"
v = "1 + 0.5*sin(0.2*t)"
omega = "0.5*sin(0.3*t)"
start = [1, 2, 0.5]
[excitation]
p = "10*sin(t)"
rho0 = 0.5
F_threshold = 0.2
[defaults]
gains = { kd = 10.0 }
B = [[2.0, 0.0], [0.0, 2.0]]
[[robots]]
name = "R1"
leader = "reference"
offset = [0.0, 0.0]
initial = { x = -1.0, y = -2.0, theta = 0.0 }
[[robots]]
name = "R2"
leader = "R1"
offset = [-1, 0]
initial = { x = -2.5, y = 1.0, theta = 0.5, v = 0.1 }
estimate0 = [0.5, 0.0, 0.1]
rho0 = 1.0
[montecarlo]
runs = 20
seed = 3
position_spread = 2.0
heading_spread = 1.0
"""


def test_scenario_built_in_python_equals_the_loaded_one(tmp_path: Path) -> None:
    B = ((2.0, 0.0), (0.0, 2.0))
    built = Scenario(
        name="built",
        duration=30.0,
        controller="dynamic",
        reference=ExpressionReference("1 + 0.5*sin(0.2*t)", "0.5*sin(0.3*t)", (1.0, 2.0, 0.5)),
        robots=(
            Robot("R1", "reference", InitialState(-1.0, -2.0, 0.0), (0.0, 0.0), gains=Gains(kd=10.0), B=B, rho0=0.5),
            Robot(
                "R2",
                "R1",
                InitialState(-2.5, 1.0, 0.5, v=0.1),
                offset=(-1.0, 0.0),
                gains=Gains(kd=10.0),
                B=B,
                estimate0=(0.5, 0.0, 0.1),
                rho0=1.0,
            ),
        ),  # fmt: skip
        excitation=Excitation(p="10*sin(t)", rho0=0.5, F_threshold=0.2),
        output=Output(dt=0.1),
        solver=Solver(rtol=1e-6, atol=1e-9, engine="scipy", divergence_bound=1e5),
        montecarlo=MonteCarlo(runs=20, seed=3, position_spread=2.0, heading_spread=1.0),
    )
    assert load_scenario(write(tmp_path, EQUIVALENT_TEXT)) == built


def test_with_overrides_validates_again(tmp_path: Path) -> None:
    scenario = load_scenario(write(tmp_path, EQUIVALENT_TEXT))
    shorter = with_overrides(scenario, duration=10.0)
    assert shorter.duration == 10.0 and shorter.robots == scenario.robots
    with pytest.raises(ScenarioError, match="duration"):
        with_overrides(scenario, duration=-1.0)


@pytest.mark.parametrize("header", ["t,v,omega\n", ""])
def test_table_reference_with_or_without_header(tmp_path: Path, header: str) -> None:
    (tmp_path / "data").mkdir()
    rows = "".join(f"{t},{1 + 0.01 * t},{0.1}\n" for t in range(0, 21))
    (tmp_path / "data" / "ref.csv").write_text(header + rows)
    text = MERGE_TEXT.replace('kind = "setpoint"', 'kind = "table"\nfile = "data/ref.csv"')
    reference = load_scenario(write(tmp_path, text)).reference
    assert isinstance(reference, TableReference)
    assert reference.t == tuple(float(t) for t in range(21))
    assert reference.v[-1] == pytest.approx(1.2)
    assert reference.source == str(tmp_path / "data" / "ref.csv")


def test_scenario_from_dict_names_its_source() -> None:
    with pytest.raises(ScenarioError) as caught:
        scenario_from_dict({"name": "x"})
    assert str(caught.value) == "<dict>: duration: missing required key"
    with pytest.raises(ScenarioError) as caught:
        scenario_from_dict(["not", "a", "table"], source="api")  # type: ignore[arg-type]
    assert str(caught.value).startswith("api: expected a table")


# --- the corpus of broken files ------------------------------------------------------------------

HEAD = """\
name = "corpus"
duration = 100.0
controller = "adaptive"

[output]
dt = 0.05

[solver]
rtol = 1e-8
atol = 1e-10
engine = "compiled"

[reference]
kind = "expression"
v = "1 + 0.5*sin(0.2*t)"
omega = "0.5*sin(0.3*t)"
start = [0.0, 0.0, 0.0]

[excitation]
p = "20*sin(0.5*t)"
rho0 = 1.0
F_threshold = 0.1

[defaults]
params = { m1 = 0.6227, m2 = -0.2577, c = 0.2025 }
gains = { kx = 1.0, ky = 1.0, ktheta = 1.0, kd = 15.0, gamma = 10.0 }
estimate0 = [0.0, 0.0, 0.0]
B = [[1.0, 0.0], [0.0, 1.0]]
"""
ROBOTS = """
[[robots]]
name = "R1"
leader = "reference"
offset = [0.0, 0.0]
initial = { x = -1.0, y = -2.0, theta = 0.0 }
gains = { kx = 2.0 }
B = [[2.0, 0.0], [0.0, 2.0]]

[[robots]]
name = "R2"
leader = "R1"
offset = [-1.0, 0.0]
initial = { x = -2.5, y = 1.0, theta = 0.5 }

[[robots]]
name = "R3"
leader = "R2"
offset = [0.5, -0.5]
initial = { x = 1.0, y = 2.0, theta = -0.5 }
"""
MONTECARLO = """
[montecarlo]
runs = 10
seed = 1
position_spread = 3.0
heading_spread = 3.14
"""
BASE = HEAD + ROBOTS + MONTECARLO
TABLE_REFERENCE = '[reference]\nkind = "table"\nfile = "ref.csv"\n'
GOOD_ROWS = "".join(f"{t},1.0,0.1\n" for t in range(0, 101, 5))


def edit(old: str, new: str, text: str = BASE) -> str:
    """The base text with one exact, unique piece replaced."""
    assert text.count(old) == 1, old
    return text.replace(old, new)


TABLE_BASE = re.sub(r"\[reference\]\n(.+\n)+", TABLE_REFERENCE, BASE, count=1)


def table_case(case: str, rows: str | None) -> tuple[str, str, str, dict[str, str]]:
    """A corpus case whose table reference reads ``rows`` (no CSV file at all when None)."""
    return case, TABLE_BASE, "reference.file", {} if rows is None else {"ref.csv": rows}


R1_INITIAL = "initial = { x = -1.0, y = -2.0, theta = 0.0 }"
R1_GAINS = "gains = { kx = 2.0 }"
R1_B = "B = [[2.0, 0.0], [0.0, 2.0]]"
DEFAULT_GAINS = "gains = { kx = 1.0, ky = 1.0, ktheta = 1.0, kd = 15.0, gamma = 10.0 }"

# (case id, scenario text, expected field path, extra files next to the scenario)
CORPUS: list[tuple[str, str, str, dict[str, str]]] = [
    ("toml-syntax", edit("duration = 100.0", "duration = "), "", {}),
    ("toml-duplicate-key", edit("dt = 0.05", "dt = 0.05\ndt = 0.1"), "", {}),
    ("missing-name", edit('name = "corpus"\n', ""), "name", {}),
    ("missing-duration", edit("duration = 100.0\n", ""), "duration", {}),
    ("missing-controller", edit('controller = "adaptive"\n', ""), "controller", {}),
    ("missing-reference", re.sub(r"\[reference\]\n(.+\n)+", "", BASE), "reference", {}),
    ("missing-reference-kind", edit('kind = "expression"\n', ""), "reference.kind", {}),
    ("missing-reference-v", edit('v = "1 + 0.5*sin(0.2*t)"\n', ""), "reference.v", {}),
    (
        "missing-vanishing-a",
        edit(
            'kind = "expression"\nv = "1 + 0.5*sin(0.2*t)"\nomega = "0.5*sin(0.3*t)"\n',
            'kind = "vanishing"\nb = 1.0\nv0 = 1.0\nomega0 = 1.0\n',
        ),
        "reference.a",
        {},
    ),  # fmt: skip
    ("missing-robots", HEAD + MONTECARLO, "robots", {}),
    ("no-robots", edit("duration = 100.0\n", "duration = 100.0\nrobots = []\n", HEAD), "robots", {}),
    ("missing-robot-leader", edit('leader = "reference"\n', ""), "robots[0] (R1).leader", {}),
    ("missing-initial-x", edit(R1_INITIAL, "initial = { y = -2.0, theta = 0.0 }"), "robots[0] (R1).initial.x", {}),
    ("unknown-top-level", edit('controller = "adaptive"\n', 'controller = "adaptive"\ncolour = 1\n'), "", {}),
    (
        "unknown-in-reference",
        edit("start = [0.0, 0.0, 0.0]\n", "start = [0.0, 0.0, 0.0]\nspeed = 1\n"),
        "reference",
        {},
    ),
    ("unknown-in-robot", edit(R1_GAINS, "gainz = { kx = 2.0 }"), "robots[0] (R1)", {}),
    ("unknown-in-gains", edit(R1_GAINS, "gains = { kz = 2.0 }"), "robots[0] (R1).gains", {}),
    ("unknown-in-defaults", edit("estimate0 = [0.0, 0.0, 0.0]\n", "kd = 1.0\n"), "defaults", {}),
    ("unknown-in-default-gains", edit(DEFAULT_GAINS, "gains = { k = 1.0 }"), "defaults.gains", {}),
    ("unknown-in-solver", edit('engine = "compiled"', 'method = "rk45"'), "solver", {}),
    (
        "unknown-in-initial",
        edit(R1_INITIAL, "initial = { x = 1, y = 2, theta = 0, z = 0 }"),
        "robots[0] (R1).initial",
        {},
    ),
    ("duration-string", edit("duration = 100.0", 'duration = "100"'), "duration", {}),
    ("duration-bool", edit("duration = 100.0", "duration = true"), "duration", {}),
    ("robots-as-table", HEAD + '[robots]\nname = "R1"\n', "robots", {}),
    ("robots-of-strings", edit("duration = 100.0\n", 'duration = 100.0\nrobots = ["R1"]\n', HEAD), "robots[0]", {}),
    (
        "reference-as-string",
        re.sub(r"\[reference\]\n(.+\n)+", "", BASE).replace(
            'controller = "adaptive"\n', 'controller = "adaptive"\nreference = "pe"\n'
        ),
        "reference",
        {},
    ),  # fmt: skip
    (
        "output-as-number",
        edit("[output]\ndt = 0.05\n", "").replace(
            'controller = "adaptive"\n', 'controller = "adaptive"\noutput = 0.05\n'
        ),
        "output",
        {},
    ),  # fmt: skip
    ("offset-3-numbers", edit("offset = [-1.0, 0.0]", "offset = [-1.0, 0.0, 0.0]"), "robots[1] (R2).offset", {}),
    ("offset-of-strings", edit("offset = [-1.0, 0.0]", 'offset = ["-1", 0.0]'), "robots[1] (R2).offset[0]", {}),
    ("B-3x2", edit(R1_B, "B = [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]"), "robots[0] (R1).B", {}),
    ("B-row-too-short", edit(R1_B, "B = [[1.0], [0.0, 1.0]]"), "robots[0] (R1).B[0]", {}),
    ("initial-as-list", edit(R1_INITIAL, "initial = [-1.0, -2.0, 0.0]"), "robots[0] (R1).initial", {}),
    ("gains-as-string", edit(R1_GAINS, 'gains = "fast"'), "robots[0] (R1).gains", {}),
    ("gain-as-string", edit(R1_GAINS, 'gains = { kx = "2" }'), "robots[0] (R1).gains.kx", {}),
    ("name-number", edit('name = "corpus"', "name = 5"), "name", {}),
    ("robot-name-number", edit('name = "R1"', "name = 1"), "robots[0].name", {}),
    ("controller-number", edit('controller = "adaptive"', "controller = 2"), "controller", {}),
    ("expression-number", edit('omega = "0.5*sin(0.3*t)"', "omega = 0.5"), "reference.omega", {}),
    ("start-2-numbers", edit("start = [0.0, 0.0, 0.0]", "start = [0.0, 0.0]"), "reference.start", {}),
    ("estimate0-2-numbers", edit(R1_GAINS, "estimate0 = [0.0, 0.0]"), "robots[0] (R1).estimate0", {}),
    ("duration-nan", edit("duration = 100.0", "duration = nan"), "duration", {}),
    ("duration-inf", edit("duration = 100.0", "duration = inf"), "duration", {}),
    ("gain-inf", edit(R1_GAINS, "gains = { kx = inf }"), "robots[0] (R1).gains.kx", {}),
    ("default-gain-nan", edit(DEFAULT_GAINS, "gains = { kd = nan }"), "defaults.gains.kd", {}),
    ("initial-nan", edit(R1_INITIAL, "initial = { x = nan, y = -2.0, theta = 0.0 }"), "robots[0] (R1).initial.x", {}),
    (
        "initial-theta-inf",
        edit(R1_INITIAL, "initial = { x = 0, y = 0, theta = -inf }"),
        "robots[0] (R1).initial.theta",
        {},
    ),
    ("huge-integer", edit("duration = 100.0", "duration = 1" + "0" * 400), "duration", {}),
    ("gain-negative", edit(R1_GAINS, "gains = { kx = -1.0 }"), "robots[0] (R1).gains.kx", {}),
    ("gain-zero", edit(R1_GAINS, "gains = { kd = 0 }"), "robots[0] (R1).gains.kd", {}),
    ("default-gain-negative", edit(DEFAULT_GAINS, "gains = { gamma = -10.0 }"), "defaults.gains.gamma", {}),
    ("rho0-negative", edit(R1_GAINS, "rho0 = -1.0"), "robots[0] (R1).rho0", {}),
    ("dt-zero", edit("dt = 0.05", "dt = 0.0"), "output.dt", {}),
    ("dt-negative", edit("dt = 0.05", "dt = -0.05"), "output.dt", {}),
    ("dt-above-duration", edit("dt = 0.05", "dt = 200.0"), "output.dt", {}),
    ("rtol-zero", edit("rtol = 1e-8", "rtol = 0.0"), "solver.rtol", {}),
    ("rtol-negative", edit("rtol = 1e-8", "rtol = -1e-8"), "solver.rtol", {}),
    ("unknown-engine", edit('engine = "compiled"', 'engine = "rk4"'), "solver.engine", {}),
    ("B-singular", edit(R1_B, "B = [[1.0, 2.0], [2.0, 4.0]]"), "robots[0] (R1).B", {}),
    ("default-B-singular", edit("B = [[1.0, 0.0], [0.0, 1.0]]", "B = [[0.0, 0.0], [0.0, 0.0]]"), "defaults.B", {}),
    ("M-indefinite", edit(R1_GAINS, "params = { m1 = 0.2 }"), "robots[0] (R1).params", {}),
    ("default-M-indefinite", edit("m1 = 0.6227", "m1 = 0.1"), "defaults.params", {}),
    ("leader-cycle", edit('leader = "R1"', 'leader = "R3"'), "robots[1] (R2).leader", {}),
    ("leader-unknown", edit('leader = "R2"', 'leader = "R9"'), "robots[2] (R3).leader", {}),
    ("leader-self", edit('leader = "R1"', 'leader = "R2"'), "robots[1] (R2).leader", {}),
    ("duplicate-name", edit('name = "R3"', 'name = "R2"\n'), "robots[2] (R2).name", {}),
    ("reserved-name", edit('name = "R3"', 'name = "reference"'), "robots[2] (reference).name", {}),
    ("missing-offset", edit("offset = [-1.0, 0.0]\n", ""), "robots[1] (R2).offset", {}),
    ("unknown-controller", edit('controller = "adaptive"', 'controller = "pid"'), "controller", {}),
    ("unknown-reference-kind", edit('kind = "expression"', 'kind = "spline"'), "reference.kind", {}),
    ("unsafe-import", edit('v = "1 + 0.5*sin(0.2*t)"', "v = \"__import__('os').system('true')\""), "reference.v", {}),
    ("unsafe-attribute", edit('omega = "0.5*sin(0.3*t)"', 'omega = "t.__class__"'), "reference.omega", {}),
    ("unsafe-lambda", edit('p = "20*sin(0.5*t)"', 'p = "lambda: 1"'), "excitation.p", {}),
    ("unsafe-power", edit('v = "1 + 0.5*sin(0.2*t)"', 'v = "2**100000"'), "reference.v", {}),
    ("unsafe-eval", edit('v = "1 + 0.5*sin(0.2*t)"', "v = \"eval('t')\""), "reference.v", {}),
    ("expression-not-finite", edit('v = "1 + 0.5*sin(0.2*t)"', 'v = "1/t"'), "reference.v", {}),
    table_case("table-csv-missing", None),
    table_case("table-csv-malformed", "t,v,omega\n0,1,0\n5,abc,0\n100,1,0\n"),
    table_case("table-csv-2-columns", "0,1\n100,1\n"),
    table_case("table-csv-empty", ""),
    table_case("table-csv-not-increasing", "0,1,0\n50,1,0\n50,1,0\n100,1,0\n"),
    table_case("table-csv-too-short", "t,v,omega\n0,1,0\n50,1,0\n"),
    ("table-file-number", edit('file = "ref.csv"', "file = 3", TABLE_BASE), "reference.file", {}),
    ("montecarlo-runs-negative", edit("runs = 10", "runs = -1"), "montecarlo.runs", {}),
    ("montecarlo-runs-fraction", edit("runs = 10", "runs = 1.5"), "montecarlo.runs", {}),
    ("montecarlo-seed-bool", edit("seed = 1", "seed = false"), "montecarlo.seed", {}),
    ("montecarlo-spread-inf", edit("position_spread = 3.0", "position_spread = inf"), "montecarlo.position_spread", {}),
]


def assert_one_line_error(error: ScenarioError, path: Path, field: str) -> None:
    message = str(error)
    assert "\n" not in message and "\r" not in message
    assert "Traceback" not in message
    assert message.startswith(f"{path}: ")
    assert path.name in message
    assert error.field == field
    if field:
        assert f": {field}: " in message


def test_the_corpus_is_large_and_its_base_is_valid(tmp_path: Path) -> None:
    assert len(CORPUS) >= 35
    assert len({case[0] for case in CORPUS}) == len(CORPUS)
    load_scenario(write(tmp_path, BASE))
    (tmp_path / "ref.csv").write_text(GOOD_ROWS)
    assert isinstance(load_scenario(write(tmp_path, TABLE_BASE)).reference, TableReference)


@pytest.mark.parametrize(("text", "field", "extra"), [case[1:] for case in CORPUS],
                         ids=[case[0] for case in CORPUS])  # fmt: skip
def test_a_broken_scenario_is_one_readable_error(tmp_path: Path, text: str, field: str, extra: dict[str, str]) -> None:
    for name, content in extra.items():
        (tmp_path / name).write_text(content)
    path = write(tmp_path, text, "broken.toml")
    with pytest.raises(ScenarioError) as caught:
        load_scenario(path)
    assert_one_line_error(caught.value, path, field)


def test_a_toml_syntax_error_gives_its_line(tmp_path: Path) -> None:
    path = write(tmp_path, edit("duration = 100.0", "duration = "), "broken.toml")
    with pytest.raises(ScenarioError, match=r"invalid TOML: .*line 2"):
        load_scenario(path)


def test_unknown_key_lists_the_keys_expected(tmp_path: Path) -> None:
    path = write(tmp_path, edit(R1_GAINS, "gainz = { kx = 2.0 }"), "x.toml")
    with pytest.raises(ScenarioError) as caught:
        load_scenario(path)
    assert str(caught.value) == (
        f"{path}: robots[0] (R1): unknown key 'gainz' (expected one of: name, leader, offset, "
        "initial, params, physical, gains, estimate0, B, rho0, nominal_params, rate_hz)"
    )


def test_a_bad_value_names_the_path_and_the_expectation(tmp_path: Path) -> None:
    text = edit('leader = "R2"\n', 'leader = "R2"\ngains = { kx = -1.0 }\n')
    path = write(tmp_path, text, "x.toml")
    with pytest.raises(ScenarioError) as caught:
        load_scenario(path)
    assert str(caught.value) == f"{path}: robots[2] (R3).gains.kx: expected a positive number, got -1.0"


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nowhere.toml"
    with pytest.raises(ScenarioError) as caught:
        load_scenario(path)
    assert_one_line_error(caught.value, path, "")
    assert "no such file" in str(caught.value)


def test_a_directory_is_not_a_scenario(tmp_path: Path) -> None:
    path = tmp_path / "folder.toml"
    path.mkdir()
    with pytest.raises(ScenarioError) as caught:
        load_scenario(path)
    assert_one_line_error(caught.value, path, "")
    assert "directory" in str(caught.value)


def test_a_file_that_is_not_utf8(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes(BASE.replace('"corpus"', '"caf\u00e9"').encode("latin-1"))
    with pytest.raises(ScenarioError) as caught:
        load_scenario(path)
    assert_one_line_error(caught.value, path, "")
    assert "UTF-8" in str(caught.value)


def test_values_nested_too_deeply(tmp_path: Path) -> None:
    path = write(tmp_path, BASE + "deep = " + "[" * 5000 + "]" * 5000 + "\n", "deep.toml")
    with pytest.raises(ScenarioError) as caught:
        load_scenario(path)
    assert_one_line_error(caught.value, path, "")
