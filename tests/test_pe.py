"""PE diagnostics (``leaderfollower check-pe``): conditions (9a), (13), (14) and Proposition 5.

The windowed values are compared with an independent computation: the reference's velocities
written out by hand (``conftest``), the regressor ``Φ`` of (25) written out again here, and a
plain trapezoidal quadrature on a fine uniform grid with window starts on a fine grid.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import pe_by_hand, vanishing_by_hand

from leaderfollower import cli
from leaderfollower.core.closedloop import ETA, ETA_STAR, ETA_STAR_DOT, signals_along
from leaderfollower.engine.fleet import fleet_arrays, initial_state
from leaderfollower.engine.simulation import integrate_compiled
from leaderfollower.scenario.bundled import bundled_scenario
from leaderfollower.scenario.toml import load_scenario
from leaderfollower.scenario.types import Output
from leaderfollower.studies.pe import check_pe, window_grid

QUADRATURE_RTOL = 1e-3  # the agreement the issue asks of the windows' quadrature
F_THRESHOLD = 0.1


def gram_by_hand(omega, v_star, omega_star, v_star_dot, omega_star_dot) -> np.ndarray:
    """``Φᵀ Φ`` of (25), ``Φ = [[v̇*, ω̇*, ω ω*], [ω̇*, v̇*, -ω v*]]``: shape (len, 3, 3)."""
    first = np.stack([v_star_dot, omega_star_dot, omega * omega_star], axis=-1)
    second = np.stack([omega_star_dot, v_star_dot, -omega * v_star], axis=-1)
    return first[:, :, None] * first[:, None, :] + second[:, :, None] * second[:, None, :]


def windows_by_trapezoid(t: np.ndarray, values: np.ndarray, window: float, start_every: int) -> np.ndarray:
    """``∫_s^{s+T}`` of sampled ``values`` (len, ...) by the trapezoidal rule, for starts ``s`` on every
    ``start_every``-th sample whose window fits in the horizon."""
    steps = np.diff(t).reshape(-1, *([1] * (values.ndim - 1)))
    cumulative = np.concatenate(
        [np.zeros((1, *values.shape[1:])), np.cumsum(steps * (values[1:] + values[:-1]) / 2, 0)]
    )
    per_window = int(round(window / (t[1] - t[0])))
    starts = np.arange(0, t.size - per_window, start_every)
    return cumulative[starts + per_window] - cumulative[starts]


def reference_by_hand(by_hand, horizon: float, window: float, step: float = 1e-3):
    """Fine-grid ``(mu, f_level, f_integral, λ_min)`` of a reference given by hand."""
    t = np.linspace(0.0, horizon, int(round(horizon / step)) + 1)
    v, w, v_dot, w_dot = by_hand(t)  # the hand-written signals are NumPy expressions of t
    norm = np.hypot(v, w)
    f = np.where(norm > F_THRESHOLD, norm, 0.0)
    every = int(round(0.01 / step))
    mu = windows_by_trapezoid(t, norm**2, window, every).min()
    f_level = windows_by_trapezoid(t, f**2, window, every).min()
    f_integral = np.trapezoid(f, t)
    gram = windows_by_trapezoid(t, gram_by_hand(w, v, w, v_dot, w_dot), window, every)
    return mu, f_level, f_integral, np.linalg.eigvalsh(gram)[:, 0].min()


@pytest.fixture(scope="module")
def pe_report():
    return check_pe(load_scenario("paper-pe-adaptive"), 20.0)


@pytest.fixture(scope="module")
def tree_report():
    return check_pe(load_scenario("branching-tree"), 20.0)


# --- the reference -------------------------------------------------------------------------------


def test_pe_reference_is_excited_and_agrees_with_a_fine_grid_quadrature(pe_report):
    mu, f_level, f_integral, lam = reference_by_hand(pe_by_hand, 100.0, 20.0)
    assert pe_report.mu.minimum > 0 and pe_report.regressor.minimum > 0
    assert pe_report.mu.holds and pe_report.regressor.holds and pe_report.reference_class == "PE"
    assert pe_report.mu.minimum == pytest.approx(mu, rel=QUADRATURE_RTOL)
    assert pe_report.f_level.minimum == pytest.approx(f_level, rel=QUADRATURE_RTOL)
    assert pe_report.f_integral == pytest.approx(f_integral, rel=QUADRATURE_RTOL)
    assert pe_report.regressor.minimum == pytest.approx(lam, rel=QUADRATURE_RTOL)
    # |η_r| >= 0.5 > F_threshold: F = |η_r|, so (13) equals (9a), and ∫F keeps growing (not (14))
    assert pe_report.f_level.minimum == pytest.approx(pe_report.mu.minimum, rel=1e-12)
    assert not pe_report.f_integral_converges and pe_report.f_growth > 0.4


def test_vanishing_reference_has_a_finite_f_integral():
    report = check_pe(load_scenario("paper-vanishing-adaptive"), 20.0)
    # F vanishes once |η_r| <= 0.1 (t ≈ 1.5 s): a fine grid there (steep start) gives the exact ∫F
    _, _, f_integral, _ = reference_by_hand(vanishing_by_hand, 5.0, 1.0, step=1e-5)
    assert report.f_integral == pytest.approx(f_integral, rel=QUADRATURE_RTOL)
    assert np.isfinite(report.f_integral) and report.f_integral_last_half == 0.0 and report.f_integral_converges
    assert report.f_level.minimum == 0.0
    assert report.mu.minimum > 0 and report.mu.decays and not report.mu.holds  # (9a) fails: the windows decay
    assert not report.regressor.holds
    assert report.reference_class == "vanishing"
    mu, _, _, lam = reference_by_hand(vanishing_by_hand, 100.0, 20.0)
    assert report.mu.minimum == pytest.approx(mu, rel=QUADRATURE_RTOL)


def test_setpoint_has_no_excitation():
    report = check_pe(load_scenario("setpoint"), 20.0)
    assert report.mu.minimum == 0.0 and report.regressor.minimum == 0.0 and report.f_integral == 0.0
    assert report.mu.zero and report.regressor.zero and report.reference_class == "vanishing"
    assert "estimates no Θ" in report.regressor_source  # the dynamic controller's Φ is said to be computed


# --- along a run ---------------------------------------------------------------------------------


def test_robots_lambda_min_agrees_with_a_fine_grid_quadrature_of_the_run():
    scenario = dataclasses.replace(load_scenario("paper-pe-adaptive"), duration=30.0)
    report = check_pe(scenario, 10.0)
    fine = dataclasses.replace(scenario, output=Output(dt=0.002))
    fleet = fleet_arrays(fine)
    trajectory = integrate_compiled(fleet, initial_state(fine), fine.sample_times, fine.solver)
    signals = signals_along(trajectory.times, trajectory.states, fleet)
    for i, robot in enumerate(report.robots):
        s = signals[:, i]
        gram = gram_by_hand(
            s[:, ETA + 1], s[:, ETA_STAR], s[:, ETA_STAR + 1], s[:, ETA_STAR_DOT], s[:, ETA_STAR_DOT + 1]
        )
        windows = windows_by_trapezoid(trajectory.times, gram, 10.0, 25)
        assert robot.lambda_min.minimum == pytest.approx(np.linalg.eigvalsh(windows)[:, 0].min(), rel=QUADRATURE_RTOL)
        # the first window holds the catch-up transient: far more excited than the reference
        assert robot.lambda_min.values[0] > 100 * report.regressor.values[0]


# --- does a larger λ_min go with a faster decay of |Θ̃|? (docs/pe.md) --------------------------


def test_lambda_min_and_the_decay_of_theta_tilde(pe_report, tree_report):
    """Measured (docs/pe.md): after the transients every robot's η* is close to its formation
    motion, so the robots' minimum λ_min agree with the reference's to 0.2%, and their ranks say
    little: Spearman +1 (chain, p = 1/12, the smallest possible with 4 robots) but +0.37 on the tree
    (p = 0.50); over the windows of the last half alone the sign turns (-1 and -0.31). The first
    window (the catch-up) is 4.7-54 times more excited for the followers than for R1, and R1's
    |Θ̃| decays slowest over it (0.088/s against 0.21-0.36/s)."""
    for report in (pe_report, tree_report):
        minima = np.array([robot.lambda_min.minimum for robot in report.robots])
        assert np.ptp(minima) < 2e-3 * report.regressor.minimum
        early = [robot.early_decay_rate for robot in report.robots]
        assert early[0] < 0.1 < 0.2 < min(early[1:])
        first = [float(robot.lambda_min.values[0]) for robot in report.robots]
        assert 4.5 * first[0] < min(first[1:])
    chain, tree = pe_report.correlation(), tree_report.correlation()
    assert (
        chain["robots"] == 4 and chain["spearman"] == pytest.approx(1.0) and chain["p_value"] == pytest.approx(1 / 12)
    )
    assert tree["robots"] == 6 and tree["spearman"] == pytest.approx(13 / 35) and tree["p_value"] > 0.4
    assert pe_report.correlation("last_half")["spearman"] == pytest.approx(-1.0)
    assert tree_report.correlation("last_half")["spearman"] == pytest.approx(-11 / 35)


# --- the command ---------------------------------------------------------------------------------


def run_check_pe(*args: object, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "leaderfollower.cli", "check-pe", *map(str, args)],
        cwd=cwd, capture_output=True, text=True, encoding="utf-8", timeout=300, check=False,
    )  # fmt: skip


def short_scenario(tmp_path: Path, duration: float = 20.0) -> Path:
    text = bundled_scenario("paper-pe-adaptive").read_text(encoding="utf-8")
    assert text.count("duration = 100.0") == 1
    path = tmp_path / "short.toml"
    path.write_text(text.replace("duration = 100.0", f"duration = {duration!r}"), encoding="utf-8")
    return path


def test_bad_window_is_one_line_and_exit_2(tmp_path):
    out = tmp_path / "out"
    proc = run_check_pe(short_scenario(tmp_path), "--out", out, "--window", "0", cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and "--window" in lines[0] and "Traceback" not in proc.stderr
    assert not out.exists()


@pytest.mark.parametrize("window", ["-5", "20.5", "nan", "inf"])
def test_every_bad_window_is_refused_before_anything_runs(tmp_path, capsys, window):
    out = tmp_path / "out"
    assert cli.main(["check-pe", str(short_scenario(tmp_path)), "--out", str(out), f"--window={window}"]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("leaderfollower: error: --window: expected")
    assert not out.exists()


def test_check_pe_writes_pe_json_figures_and_verdicts(tmp_path):
    out = tmp_path / "out"
    proc = run_check_pe(short_scenario(tmp_path), "--out", out, "--window", "5", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    data = json.loads((out / "pe.json").read_text(encoding="utf-8"))
    reference = data["reference"]
    for key in ("mu", "f_level", "f_integral", "f_integral_last_half", "regressor_lambda_min"):
        assert np.isfinite(reference[key])
    assert reference["mu"] > 0 and reference["regressor_lambda_min"] > 0
    assert sorted(data["robots"]) == ["R1", "R2", "R3", "R4"]
    assert all(robot["regressor_lambda_min"] > 0 for robot in data["robots"].values())
    assert data["window"] == 5.0
    for name in ("pe_reference.png", "pe_robots.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for condition in ("(9a)", "(13)", "(14)", "Prop. 5", "verdict: the reference is"):
        assert condition in proc.stdout
    assert data["verdicts"] == proc.stdout.splitlines()[:-1]
    assert not list(out.glob("*.partial*"))


def test_window_grid_puts_window_ends_on_edges():
    grid = window_grid(30.0, 7.0)
    assert np.allclose(grid.edges[grid.end_index] - grid.edges[grid.start_index], 7.0)
    assert grid.starts[-1] + 7.0 <= 30.0 + 1e-9 and grid.starts[-1] + 7.0 + grid.step > 30.0
    assert np.isclose(grid.edges[grid.half_index], 15.0) and grid.edges[-1] == 30.0


def test_a_diverging_run_exits_3_with_the_reference_written(tmp_path, capsys):
    text = short_scenario(tmp_path).read_text(encoding="utf-8")
    path = tmp_path / "diverging.toml"
    path.write_text(text.replace("atol = 1e-10", "atol = 1e-10\ndivergence_bound = 5.0"), encoding="utf-8")
    out = tmp_path / "out"
    assert cli.main(["check-pe", str(path), "--out", str(out), "--window", "5"]) == 3
    assert "diverged at t =" in capsys.readouterr().err
    data = json.loads((out / "pe.json").read_text(encoding="utf-8"))
    assert data["run"]["status"] == "diverged" and data["robots"] == {} and data["reference"]["mu"] > 0
