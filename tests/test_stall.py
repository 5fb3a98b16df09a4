"""The follower stall under the paper's law of ρ, the forwarded law that removes it, the study that
compares them, and the stability atlas."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import leaderfollower as lf
from leaderfollower import cli
from leaderfollower.scenario.bundled import bundled_scenario
from leaderfollower.scenario.types import MonteCarlo
from leaderfollower.studies.montecarlo import run_scenario
from leaderfollower.studies.stall import compare_laws, end_slope, summary
from leaderfollower.studies.sweep import read_rows


def test_the_end_slope_of_a_power_law_is_its_exponent():
    t = np.linspace(0.0, 300.0, 3001)[1:]
    errors = np.column_stack([3.0 / np.sqrt(t), np.full_like(t, 0.2), 5.0 * t**-1.5])
    np.testing.assert_allclose(end_slope(t, errors), [-0.5, 0.0, -1.5], atol=1e-12)


@pytest.fixture(scope="module")
def stall_runs():
    return {mode: lf.simulate(lf.load_scenario(f"stall-{mode}")) for mode in ("leader", "forwarded")}


def test_under_the_paper_law_the_followers_of_the_worst_run_stall(stall_runs):
    """Measured by the stall study (run 76 of 200, seed 1): R3 and R4 end 0.316 and 0.432 from
    their places, their weights ρ collapsed, their errors no longer decreasing."""
    result = stall_runs["leader"]
    final = result.error_norm[-1]
    np.testing.assert_allclose(final[2:], [0.316, 0.432], rtol=5e-3)
    assert np.all(result.rho[-1, 1:] < 1e-2) and result.rho[-1, 0] == pytest.approx(0.7573, rel=1e-4)
    slopes = end_slope(result.t, result.error_norm)
    assert np.all(np.abs(slopes[2:]) < 0.05)  # stalled
    assert slopes[0] < -0.5  # R1, whose leader is the reference, still converges


def test_the_forwarded_law_removes_the_stall_on_the_same_run(stall_runs):
    """Same initial poses: every |e_i| below 3.3e-3 at 300 s, every ρ_i at R1's 0.757, every error
    still decreasing (measured: 6.4e-4, 6.4e-4, 2.6e-4, 3.3e-3)."""
    result = stall_runs["forwarded"]
    final = result.error_norm[-1]
    assert np.all(final < 3.5e-3)
    np.testing.assert_allclose(final, [6.37e-4, 6.40e-4, 2.57e-4, 3.27e-3], rtol=1e-2)
    np.testing.assert_allclose(result.rho[-1], result.rho[-1, 0], rtol=1e-12)
    assert np.all(end_slope(result.t, result.error_norm) < -0.3)
    leader = stall_runs["leader"]
    assert np.array_equal(leader.x[0], result.x[0]) and np.array_equal(leader.theta[0], result.theta[0])


def test_the_study_compares_the_laws_on_the_same_initial_conditions():
    scenario = lf.load_scenario("paper-vanishing-dynamic")
    scenario = dataclasses.replace(scenario, duration=40.0, output=dataclasses.replace(scenario.output, dt=0.2))
    spec = MonteCarlo(runs=4, seed=1)
    outcomes = compare_laws(scenario, spec, ("leader", "forwarded"), workers=2)
    found = summary(outcomes, scenario.names, [1, 2, 3])
    for mode, outcome in outcomes.items():
        law = dataclasses.replace(scenario, excitation=dataclasses.replace(scenario.excitation, rho_mode=mode))
        alone = lf.simulate(run_scenario(law, spec, 2))
        np.testing.assert_array_equal(outcome.final_e[2], alone.error_norm[-1])
        below = np.mean(np.all(outcome.final_e < 1e-2, axis=1))
        assert found[mode]["fraction_all_below_1e-2"] == pytest.approx(below)
    # R1 follows the reference: the law of ρ makes no difference to it, up to the integrator's step
    # sequence (chosen for the whole fleet, whose followers differ): 1e-4 relative at rtol 1e-8
    np.testing.assert_allclose(outcomes["leader"].final_e[:, 0], outcomes["forwarded"].final_e[:, 0], rtol=1e-4)
    assert not np.allclose(outcomes["leader"].final_e[:, 1:], outcomes["forwarded"].final_e[:, 1:], rtol=1e-2)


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
