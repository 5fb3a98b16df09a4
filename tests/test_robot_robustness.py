"""The robustness command at a tiny size, and Monte-Carlo runs of a sampled-data scenario."""

from __future__ import annotations

import csv
import dataclasses
import math

import leaderfollower as lf
from leaderfollower.cli import main
from leaderfollower.scenario.bundled import bundled_scenario
from leaderfollower.studies.draws import run_scenario
from leaderfollower.studies.montecarlo import montecarlo
from leaderfollower.studies.robustness import FACTORS

LOOP = '\n[robot_loop]\nrate_hz = 100.0\ntorque_limit = 20.0\nadaptation = "normalized"\n'


def paper_with_loop(tmp_path, name: str = "paper-pe-adaptive", extra: str = "") -> str:
    text = bundled_scenario(name).read_text(encoding="utf-8")
    path = tmp_path / f"{name}.toml"
    path.write_text(text + LOOP + extra, encoding="utf-8")
    return str(path)


def test_the_robustness_command_writes_one_row_per_run_and_one_figure_per_factor(tmp_path):
    scenario = paper_with_loop(tmp_path)
    out = tmp_path / "out"
    code = main(["robustness", scenario, "--out", str(out), "--factors", "rate_hz,torque_limit", "--duration", "10"])
    assert code == 0
    with open(out / "robustness.csv", encoding="utf-8") as stream:
        rows = list(csv.DictReader(stream))
    assert len(rows) == 2 * (len(FACTORS["rate_hz"]) + len(FACTORS["torque_limit"]))
    assert {row["controller"] for row in rows} == {"dynamic", "adaptive"}
    assert sorted(out.glob("robustness_*.png")) == [out / "robustness_rate_hz.png", out / "robustness_torque_limit.png"]
    assert "robustness_rate_hz.png" in (out / "index.html").read_text(encoding="utf-8")
    by = {(row["factor"], row["level"], row["controller"]): row for row in rows}
    # the held torque never exceeds the limit: peak |τ| <= √2 limit
    for level in ("50.0", "20.0", "10.0", "5.0"):
        for law in ("dynamic", "adaptive"):
            row = by[("torque_limit", level, law)]
            peaks = [float(row[f"R{i}_peak_tau"]) for i in range(1, 5)]
            assert all(math.isnan(p) or p <= math.sqrt(2) * float(level) + 1e-9 for p in peaks)
    # a slow controller tracks worse than a fast one (or breaks)
    fast = float(by[("rate_hz", "1000.0", "dynamic")]["rms_e_max"])
    slow = float(by[("rate_hz", "10.0", "dynamic")]["rms_e_max"])
    assert by[("rate_hz", "1000.0", "dynamic")]["status"] == "finished"
    assert math.isnan(slow) or slow > 3 * fast


def test_the_robustness_command_rejects_an_unknown_factor(tmp_path, capsys):
    scenario = paper_with_loop(tmp_path)
    assert main(["robustness", scenario, "--out", str(tmp_path / "out"), "--factors", "wind"]) == 2
    err = capsys.readouterr().err
    assert "--factors" in err and "wind" in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_montecarlo_runs_a_sampled_scenario_as_simulate_does(tmp_path):
    noise = "[robot_loop.noise]\nseed = 2\nposition_std = 0.001\n"
    loaded = lf.load_scenario(paper_with_loop(tmp_path, "paper-pe-dynamic", noise))
    spec = lf.MonteCarlo(runs=3, seed=5, position_spread=0.5, heading_spread=0.3)
    scenario = dataclasses.replace(loaded, duration=3.0, montecarlo=spec)
    study = montecarlo(scenario, workers=2)
    assert len(study.rows) == 3
    for row in study.rows:
        alone = lf.simulate(run_scenario(scenario, spec, row["run"]))
        assert alone.solver["engine"] == "sampled" and alone.ok
        assert row["R2_final_e"] == alone.outcome()["final_e"][1]
    assert len({row["R2_final_e"] for row in study.rows}) == 3  # the runs differ
