"""Each engine declares the scenario features it implements; anything else is refused with exit 2
or runs on an engine that has it, with one line saying so, never silently dropped."""

from __future__ import annotations

import dataclasses

import pytest

import leaderfollower as lf
from leaderfollower import cli
from leaderfollower.engine import capabilities
from leaderfollower.engine.capabilities import ENGINE_FEATURES, Feature, scenario_features
from leaderfollower.scenario.types import MonteCarlo, RobotLoop
from leaderfollower.studies.montecarlo import montecarlo


def _short(scenario: lf.Scenario, duration: float = 0.5) -> lf.Scenario:
    return dataclasses.replace(scenario, duration=duration, montecarlo=MonteCarlo(runs=3, seed=1))


def test_every_engine_declares_every_feature_a_scenario_has(paper):
    features = scenario_features(paper("paper-pe-dynamic"))
    for engine, declared in ENGINE_FEATURES.items():
        assert set(declared) == set(features), engine
    # and every value a scenario may take is implemented by some engine
    for name, values in {"rho_mode": ("leader", "forwarded", "minimum"), "coordinates": ("body", "wheels")}.items():
        assert set(values) <= set().union(*(declared[name] for declared in ENGINE_FEATURES.values()))


def test_a_feature_no_engine_declares_is_refused_not_dropped(paper, monkeypatch, tmp_path, capsys):
    """A new scenario feature that the engines do not (yet) declare stops every command that would
    run it, with exit 2 and a line naming the field and the engine."""
    real = capabilities.scenario_features

    def with_new_feature(scenario):
        features = real(scenario)
        features["friction"] = Feature("friction", "model.friction", "coulomb")
        return features

    monkeypatch.setattr(capabilities, "scenario_features", with_new_feature)
    with pytest.raises(lf.ScenarioError, match=r"model.friction: 'coulomb' is not implemented by the compiled engine"):
        lf.simulate(_short(paper("paper-pe-dynamic")))
    with pytest.raises(lf.ScenarioError, match=r"model.friction: .* not implemented by the ensemble engine"):
        montecarlo(_short(paper("paper-pe-dynamic")), workers=1)
    capsys.readouterr()
    assert cli.main(["run", "paper-pe-dynamic", "--out", str(tmp_path / "run")]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and "model.friction" in error[0] and "compiled" in error[0], error
    assert not (tmp_path / "run" / "results.npz").exists()


def test_a_value_the_ensemble_does_not_declare_moves_the_study_with_one_line(paper, monkeypatch, capsys):
    """Take 'forwarded' out of the ensemble's declaration: the study then runs one run at a time
    on the compiled engine, says so in one line, and gives the rows of the compiled engine."""
    scenario = _short(dataclasses.replace(paper("stall-forwarded"), duration=2.0))
    asked = montecarlo(scenario, workers=1, engine="compiled")
    capsys.readouterr()
    ensemble = dict(ENGINE_FEATURES["ensemble"], rho_mode=("leader", "minimum"))
    monkeypatch.setitem(ENGINE_FEATURES, "ensemble", ensemble)
    moved = montecarlo(scenario, workers=1)
    lines = [line for line in capsys.readouterr().err.splitlines() if "excitation.rho_mode" in line]
    assert lines == [
        "leaderfollower: excitation.rho_mode = 'forwarded' is not implemented by the ensemble engine: "
        "running on the compiled engine"
    ]
    assert len(moved.rows) == len(asked.rows) == 3
    for mine, theirs in zip(moved.rows, asked.rows, strict=True):
        assert mine.keys() == theirs.keys()
        for key, value in mine.items():  # the same numbers (NaN: a run that did not settle)
            assert value == theirs[key] or (value != value and theirs[key] != theirs[key]), key


def test_a_study_on_the_ensemble_says_nothing_about_engines(paper, capsys):
    montecarlo(_short(paper("stall-forwarded")), workers=1)
    assert "not implemented" not in capsys.readouterr().err


def test_a_robot_loop_study_runs_on_the_sampled_loop_and_says_so(paper, capsys):
    scenario = dataclasses.replace(_short(paper("paper-pe-dynamic")), robot_loop=RobotLoop(rate_hz=50.0))
    study = montecarlo(scenario, workers=1)
    assert len(study.rows) == 3
    err = capsys.readouterr().err
    assert "robot_loop = 'sampled' is not implemented by the ensemble engine: running on the sampled engine" in err
    row = study.rows[1]
    single = lf.simulate(dataclasses.replace(scenario, montecarlo=None, robots=_run_robots(scenario, 1)))
    assert row[f"{scenario.names[0]}_final_e"] == pytest.approx(single.outcome()["final_e"][0], rel=1e-12)


def _run_robots(scenario: lf.Scenario, run: int):
    from leaderfollower.studies.draws import run_scenario  # noqa: PLC0415

    return run_scenario(scenario, scenario.montecarlo, run).robots


def test_scipy_cannot_integrate_a_robot_loop_and_says_so(paper):
    scenario = dataclasses.replace(_short(paper("paper-pe-dynamic")), robot_loop=RobotLoop(rate_hz=50.0))
    with pytest.raises(lf.ScenarioError, match=r"solver.engine: 'scipy' is not implemented by the sampled engine"):
        lf.simulate(scenario, engine="scipy")
