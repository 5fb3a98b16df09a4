"""The formation controllers on MuJoCo robots (robot.mujoco_loop) and the `mujoco` command: the
paper's PE chain converges in the physics engine and stays near the ideal wheel model's run, slip
is reported, and the outputs follow the results contract."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

import imageio_ffmpeg
import numpy as np
import pytest
from cli_process import run_cli

from leaderfollower import load_scenario, simulate
from leaderfollower.engine.results import Result
from leaderfollower.robot.mujoco_loop import comparison, deviation, physics_scenario, run_mujoco
from leaderfollower.scenario.bundled import bundled_scenario
from leaderfollower.scenario.types import RobotLoop

CONVERGED = 2e-2  # every |e_i| at 30 s, m
NEAR_IDEAL = 0.1  # m, every robot, the whole run


@pytest.fixture(scope="module")
def dynamic_runs():
    scenario = load_scenario("mujoco-pe-dynamic")
    return run_mujoco(scenario), simulate(physics_scenario(scenario))


@pytest.fixture(scope="module")
def adaptive_runs():
    scenario = load_scenario("mujoco-pe-adaptive")
    return run_mujoco(scenario), simulate(physics_scenario(scenario))


@pytest.mark.parametrize("law", ["dynamic", "adaptive"])
def test_the_papers_chain_converges_in_mujoco_and_stays_near_the_ideal_model(law, dynamic_runs, adaptive_runs):
    run, ideal = dynamic_runs if law == "dynamic" else adaptive_runs
    result = run.result
    assert result.ok and ideal.ok
    assert result.t[-1] == pytest.approx(30.0)
    final = result.error_norm[-1]
    distance = deviation(result, ideal)
    print(f"{law}: final |e_i| {np.array2string(final, precision=2)}, max distance {np.nanmax(distance):.3g} m")
    assert final.max() < CONVERGED
    assert np.isfinite(distance).all() and distance.max() < NEAR_IDEAL
    assert not result.physics["slipped"]
    assert max(row["max_rolling_violation"] for row in result.physics["robots"]) < result.physics["slip_threshold"]
    # the torques hold to the 20 N m limit, and the robots moved: the check is not vacuous
    assert np.abs(result.tau).max() <= 20.0 + 1e-12
    assert np.hypot(result.x[-1] - result.x[0], result.y[-1] - result.y[0]).min() > 5.0


def test_the_adaptive_estimates_move_towards_the_true_parameters(adaptive_runs):
    run, _ = adaptive_runs
    errors = run.result.parameter_error_norm
    assert (errors[-1] < 0.5 * errors[0]).all()


def test_slip_is_reported_when_the_wheels_cannot_grip():
    """With friction 0.05 the 20 N m torques spin the wheels: the rolling check says so, by robot
    and time, in the summary and the message; the same run with the normal friction does not."""
    scenario = dataclasses.replace(load_scenario("mujoco-pe-dynamic"), duration=3.0)
    slipping = run_mujoco(scenario, wheel_friction=0.05).result
    summary = slipping.summary()
    assert summary["physics"]["slipped"]
    first = [row["first_slip_time"] for row in summary["physics"]["robots"]]
    assert any(t is not None for t in first)
    assert "slipped" in slipping.message
    worst = max(row["max_rolling_violation"] for row in summary["physics"]["robots"])
    assert worst > 5 * summary["physics"]["slip_threshold"]
    gripping = run_mujoco(scenario).result
    assert not gripping.summary()["physics"]["slipped"] and gripping.message == ""


def test_the_loop_uses_the_scenarios_rate():
    """At 50 Hz the held torques change every 20 ms: the MuJoCo run's samples are the loop's."""
    base = load_scenario("mujoco-pe-dynamic")
    scenario = dataclasses.replace(
        base, duration=1.0, robot_loop=RobotLoop(rate_hz=50.0, torque_limit=20.0), output=dataclasses.replace(
            base.output, dt=0.01
        )
    )  # fmt: skip
    result = run_mujoco(scenario).result
    assert result.solver["samples"] == 50
    assert result.t[1] - result.t[0] == pytest.approx(0.02)  # one output per sample when dt < T


def test_mujoco_command_writes_the_contract_figures_and_a_video(tmp_path):
    scenario = tmp_path / "short.toml"
    source = bundled_scenario("mujoco-pe-dynamic").read_text(encoding="utf-8")
    assert "duration = 30.0" in source and 'coordinates = "wheels"' in source
    scenario.write_text(source.replace("duration = 30.0", "duration = 2.0"), encoding="utf-8")
    out, video = tmp_path / "out", tmp_path / "run.mp4"
    proc = run_cli("mujoco", scenario, "--out", out, "--video", video, "--no-progress", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr + proc.stdout
    result, ideal = Result.load(out / "results.npz"), Result.load(out / "ideal.npz")
    assert result.solver["engine"] == "mujoco" and ideal.solver["engine"] == "sampled"
    assert result.coordinates == "wheels" and result.physics["engine"] == "mujoco"
    assert result.x.shape == (41, 4) and result.t[-1] == pytest.approx(2.0)
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["physics"]["ideal"] == json.loads(json.dumps(comparison(result, ideal)))
    for name in ("mujoco_vs_ideal.png", "mujoco_deviation.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "world.xml").read_text(encoding="utf-8").startswith("<mujoco")
    frames = imageio_ffmpeg.read_frames(str(video))
    meta = next(frames)
    images = [np.frombuffer(frame, dtype=np.uint8) for frame in frames]
    assert meta["size"] == (480, 480) and len(images) >= 55  # 2 s at 30 frames per second
    assert len({image.tobytes()[::997] for image in images}) > 1  # the robots move in the picture
    assert float(np.std(images[0])) > 5.0  # not a blank frame


def test_mujoco_command_rejects_a_scenario_without_physical_parameters(tmp_path):
    proc = run_cli("mujoco", "paper-pe-dynamic", "--out", tmp_path / "out", cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "robots[0] (R1).physical: missing" in lines[0] and "paper-pe-dynamic" in lines[0]
    assert not (tmp_path / "out").exists()
    proc = run_cli("mujoco", "mujoco-pe-dynamic", "--out", tmp_path / "o", "--video", tmp_path / "v.gif", cwd=tmp_path)
    assert proc.returncode == 2 and "--video: expected a file name ending in .mp4" in proc.stderr


def test_mujoco_missing_is_one_line_and_exit_2(tmp_path):
    """Without MuJoCo importable (hidden by a stub that raises on import), the command says what to
    install, in one line."""
    stub = tmp_path / "stub"
    stub.mkdir()
    (stub / "mujoco.py").write_text("raise ImportError('hidden for the test')\n", encoding="utf-8")
    command = [sys.executable, "-m", "leaderfollower.cli", "mujoco", "mujoco-pe-dynamic", "--out", str(tmp_path / "o")]
    environment = {**os.environ, "PYTHONPATH": str(stub)}
    proc = subprocess.run(command, capture_output=True, text=True, timeout=120, cwd=tmp_path, env=environment)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "pip install 'leaderfollower[mujoco]'" in proc.stderr
    assert not (tmp_path / "o").exists()
