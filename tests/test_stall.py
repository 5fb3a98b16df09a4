"""The follower stall under the paper's law of ρ, the forwarded law that removes it, the study that
compares them, and the stability atlas."""

from __future__ import annotations

import dataclasses
import functools
import json
import tomllib

import numpy as np
import pytest
from conftest import p_by_hand, plain_fleet, vanishing_by_hand, vanishing_rho
from plain_model import BLOCK_SIZE, plain_signals, plain_vector_field
from scipy.integrate import solve_ivp

import leaderfollower as lf
from leaderfollower import cli
from leaderfollower.scenario.bundled import bundled_scenario, scenarios_dir
from leaderfollower.scenario.types import MonteCarlo, VanishingReference
from leaderfollower.studies.montecarlo import montecarlo
from leaderfollower.studies.stall import MODES, compare_laws, end_slope, summary
from leaderfollower.studies.sweep import read_rows

VANISHING = VanishingReference(a=50.0, b=100.0, v0=1.0, omega0=1.0)  # the reference of vanishing_by_hand


def with_law(scenario: lf.Scenario, mode: str) -> lf.Scenario:
    return dataclasses.replace(scenario, excitation=dataclasses.replace(scenario.excitation, rho_mode=mode))


def drawn_poses(scenario: lf.Scenario, spec: MonteCarlo, run: int) -> np.ndarray:
    """Run ``run``'s initial (x, y, θ) of every robot by the documented stream, not the package's
    drawing: the scenario's poses plus the spreads times default_rng([seed, run]).uniform(-1, 1)."""
    nominal = np.array([(r.initial.x, r.initial.y, r.initial.theta) for r in scenario.robots])
    spread = np.array([spec.position_spread, spec.position_spread, spec.heading_spread])
    return nominal + spread * np.random.default_rng([spec.seed, run]).uniform(-1.0, 1.0, size=nominal.shape)


def plain_end(scenario: lf.Scenario, poses: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """|e_i| and ρ_i at the horizon by the plain model (tests/plain_model.py) under SciPy's DOP853,
    at tolerances 10x tighter than the package's 1e-8, from ``poses`` (default the scenario's),
    with the vanishing reference and p(t) = 20 sin(t/2) written by hand."""
    assert scenario.reference == dataclasses.replace(VANISHING, start=scenario.reference.start)
    assert scenario.excitation.p == "20*sin(0.5*t)" and scenario.controller in BLOCK_SIZE
    if poses is None:
        poses = [(r.initial.x, r.initial.y, r.initial.theta) for r in scenario.robots]
    blocks = []
    for robot, pose in zip(scenario.robots, poses, strict=True):
        velocity = [] if scenario.controller == "kinematic" else [robot.initial.v, robot.initial.omega]
        estimate = list(robot.estimate0) if scenario.controller == "adaptive" else []
        blocks.append([*pose, *velocity, robot.rho0, *estimate])
    y0 = np.concatenate([scenario.reference.start, *blocks])
    fleet = plain_fleet(scenario, vanishing_by_hand, p_by_hand)
    sol = solve_ivp(
        plain_vector_field, (0.0, scenario.duration), y0, args=(fleet,), method="DOP853", rtol=1e-9, atol=1e-11
    )
    assert sol.success and sol.t[-1] == scenario.duration, sol.message
    end = sol.y[:, -1]
    block, rho = BLOCK_SIZE[scenario.controller], 3 if scenario.controller == "kinematic" else 5
    rhos = np.array([end[3 + block * i + rho] for i in range(len(scenario.robots))])
    return np.linalg.norm(plain_signals(scenario.duration, end, fleet)["e"], axis=1), rhos


def short_vanishing() -> lf.Scenario:
    """The paper's vanishing case cut to 40 s, sampled every 0.2 s."""
    scenario = lf.load_scenario("paper-vanishing-dynamic")
    return dataclasses.replace(scenario, duration=40.0, output=dataclasses.replace(scenario.output, dt=0.2))


SHORT_SPEC = MonteCarlo(runs=4, seed=1)


@functools.cache
def plain_short_run(mode: str, run: int) -> np.ndarray:
    """Final |e_i| of run ``run`` of the short vanishing study under the law ``mode``, by the plain model."""
    scenario = with_law(short_vanishing(), mode)
    return plain_end(scenario, drawn_poses(scenario, SHORT_SPEC, run))[0]


def test_the_end_slope_of_a_power_law_is_its_exponent():
    t = np.linspace(0.0, 300.0, 3001)[1:]
    errors = np.column_stack([3.0 / np.sqrt(t), np.full_like(t, 0.2), 5.0 * t**-1.5])
    np.testing.assert_allclose(end_slope(t, errors), [-0.5, 0.0, -1.5], atol=1e-12)


@pytest.fixture(scope="module")
def stall_runs():
    return {mode: lf.simulate(lf.load_scenario(f"stall-{mode}")) for mode in ("leader", "forwarded")}


@pytest.fixture(scope="module")
def plain_stall():
    """The same two runs by the plain model: final |e_i| and ρ_i (about 20 s each)."""
    return {mode: plain_end(lf.load_scenario(f"stall-{mode}")) for mode in ("leader", "forwarded")}


def test_under_the_paper_law_the_followers_of_the_worst_run_stall(stall_runs, plain_stall):
    """Run 76 of 200 of the stall study (seed 1): R3 and R4 end 0.316 and 0.432 from their places
    (the plain model's numbers), their weights ρ collapsed, their errors no longer decreasing."""
    result = stall_runs["leader"]
    final = result.error_norm[-1]
    plain_e, plain_rho = plain_stall["leader"]
    np.testing.assert_allclose(final, plain_e, rtol=1e-4)
    assert np.all(final[2:] > 0.3)
    np.testing.assert_allclose(result.rho[-1], plain_rho, rtol=1e-4)
    # R1's ρ is driven by the reference alone: ρ0 exp(-∫F dt), in closed form but for a quadrature
    assert np.all(result.rho[-1, 1:] < 1e-2) and result.rho[-1, 0] == pytest.approx(vanishing_rho(300.0), rel=1e-6)
    slopes = end_slope(result.t, result.error_norm)
    assert np.all(np.abs(slopes[2:]) < 0.05)  # stalled
    assert slopes[0] < -0.5  # R1, whose leader is the reference, still converges


def test_the_forwarded_law_removes_the_stall_on_the_same_run(stall_runs, plain_stall):
    """Same initial poses: every |e_i| below 3.3e-3 at 300 s (the plain model's 6.4e-4, 6.4e-4,
    2.6e-4, 3.3e-3), every ρ_i at R1's, every error still decreasing."""
    result = stall_runs["forwarded"]
    final = result.error_norm[-1]
    assert np.all(final < 3.5e-3)
    np.testing.assert_allclose(final, plain_stall["forwarded"][0], rtol=1e-4)
    # every ρ_i is driven by the reference's F: each is ρ0 exp(-∫F dt)
    np.testing.assert_allclose(result.rho[-1], vanishing_rho(300.0), rtol=1e-6)
    assert np.all(end_slope(result.t, result.error_norm) < -0.3)
    leader = stall_runs["leader"]
    assert np.array_equal(leader.x[0], result.x[0]) and np.array_equal(leader.theta[0], result.theta[0])


def test_the_study_compares_the_laws_on_the_same_initial_conditions():
    scenario = short_vanishing()
    outcomes = compare_laws(scenario, SHORT_SPEC, ("leader", "forwarded"), workers=2)
    found = summary(outcomes, scenario.names, [1, 2, 3])
    for mode, outcome in outcomes.items():
        # run 2 under each law, by the plain model from the run's initial poses
        np.testing.assert_allclose(outcome.final_e[2], plain_short_run(mode, 2), rtol=1e-4)
        below = np.mean(np.all(outcome.final_e < 1e-2, axis=1))
        assert found[mode]["fraction_all_below_1e-2"] == pytest.approx(below)
    # R1 follows the reference: the law of ρ makes no difference to it, up to the integrator's step
    # sequence (chosen for the whole fleet, whose followers differ): 1e-4 relative at rtol 1e-8
    np.testing.assert_allclose(outcomes["leader"].final_e[:, 0], outcomes["forwarded"].final_e[:, 0], rtol=1e-4)
    assert not np.allclose(outcomes["leader"].final_e[:, 1:], outcomes["forwarded"].final_e[:, 1:], rtol=1e-2)


@pytest.mark.parametrize("mode", MODES)
def test_a_monte_carlo_study_integrates_under_the_scenarios_law_of_rho(mode):
    """With its default engine (the ensemble), a study's row of run 2 is the plain model's under
    the scenario's ``rho_mode``."""
    scenario = dataclasses.replace(with_law(short_vanishing(), mode), montecarlo=SHORT_SPEC)
    study = montecarlo(scenario, workers=2)
    row = study.rows[2]
    assert row["run"] == 2 and row["status"] == "ok"
    poses = [[row[f"{name}_{c}"] for c in ("x0", "y0", "theta0")] for name in scenario.names]
    np.testing.assert_allclose(poses, drawn_poses(scenario, SHORT_SPEC, 2), rtol=1e-15)
    final = [row[f"{name}_final_e"] for name in scenario.names]
    np.testing.assert_allclose(final, plain_short_run(mode, 2), rtol=1e-4)


def test_rho_mode_in_a_scenario_file(tmp_path):
    text = bundled_scenario("stall-leader").read_text()
    path = tmp_path / "bad.toml"
    path.write_text(text.replace('rho_mode = "leader"', 'rho_mode = "psychic"'))
    with pytest.raises(lf.ScenarioError, match=r"excitation.rho_mode: expected one of leader, forwarded, minimum"):
        lf.load_scenario(path)


def test_the_atlas_runs_every_cell_and_writes_its_page(tmp_path, capsys):
    out = tmp_path / "atlas"
    assert cli.main(["atlas", "--runs", "2", "--chunk", "2", "--workers", "2", "--out", str(out), "--no-progress"]) == 0
    rows = read_rows(out)
    cells = {(row["reference"], row["excitation.rho_mode"], row["controller"]) for row in rows}
    assert len(cells) == 12 and len(rows) == 24
    kinds = {json.loads(reference)["kind"] for reference, _, _ in cells}
    assert kinds == {"expression", "vanishing", "setpoint"}
    page = (out / "atlas.html").read_text()
    assert page.count("<tr>") == 13  # a header and one row per cell
    for label in ("PE · leader · dynamic", "vanishing · forwarded · adaptive", "set point · leader · adaptive"):
        assert label in page
    for image in ("atlas_settle_times.png", "atlas_slowest.png"):
        assert (out / image).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The numbers of the cells vanishing · (each law of ρ) · dynamic: run 0 by the plain model,
    # from the initial poses of the atlas's seed and spreads.
    atlas = tomllib.loads((scenarios_dir() / "sweeps" / "atlas.toml").read_text(encoding="utf-8"))
    spec = MonteCarlo(**{k: atlas["montecarlo"][k] for k in ("seed", "position_spread", "heading_spread")})
    base = dataclasses.replace(lf.load_scenario(atlas["base"]), controller="dynamic", reference=VANISHING)
    for mode in atlas["axes"]["excitation.rho_mode"]:
        cell = [
            row for row in rows
            if json.loads(row["reference"])["kind"] == "vanishing" and row["excitation.rho_mode"] == mode
            and row["controller"] == "dynamic"
        ]  # fmt: skip
        assert [row["run"] for row in cell] == [0, 1]
        row, scenario = cell[0], with_law(base, mode)
        assert json.loads(row["reference"]) == {"kind": "vanishing", "a": 50.0, "b": 100.0, "v0": 1.0,
                                                "omega0": 1.0, "start": [0.0, 0.0, 0.0]}  # fmt: skip
        poses = drawn_poses(scenario, spec, 0)
        found = [[row[f"{name}_{c}"] for c in ("x0", "y0", "theta0")] for name in scenario.names]
        np.testing.assert_allclose(found, poses, rtol=1e-15)
        final = [row[f"{name}_final_e"] for name in scenario.names]
        np.testing.assert_allclose(final, plain_end(scenario, poses)[0], rtol=1e-4, err_msg=f"rho_mode {mode}")
