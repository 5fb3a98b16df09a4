"""The sampled-data robot loop (issue 10): against a plain implementation, the continuous loop,
the controller object stepped by hand, and the properties of limits, delays, losses and noise."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from conftest import p_by_hand, pe_by_hand, random_tree_scenario
from plain_sampled import plain_sampled_loop
from scipy.integrate import solve_ivp

import leaderfollower as lf
from leaderfollower.cli import main
from leaderfollower.engine.sampled import PLANT_STRIDE, run_loop
from leaderfollower.robot import FormationController, LeaderMessage, RobotState
from leaderfollower.scenario.types import Noise, Params, RobotLoop

BOUNDS = ((0.1, 2.0), (-1.5, 1.5), (-1.0, 1.0))
# trace columns (engine/sampled.py): stamp, measured x y θ v ω, τ1 τ2, ρ, Θ̂ (3), lost, command (2)
STAMP, MEASURED, TAU, RHO, THETA_HAT, LOST, COMMAND = 0, 1, 6, 8, 9, 12, 13


def with_loop(scenario: lf.Scenario, duration: float | None = None, **loop) -> lf.Scenario:
    changes = {"robot_loop": RobotLoop(**loop)}
    if duration is not None:
        changes["duration"] = duration
    return dataclasses.replace(scenario, **changes)


def plain_run(scenario: lf.Scenario, **extra) -> dict[str, np.ndarray]:
    robots, loop = scenario.robots, scenario.robot_loop
    return plain_sampled_loop(
        scenario.controller,
        [int(p) for p in scenario.tree.parents],
        np.array([r.offset for r in robots]),
        np.array([r.params.as_array() for r in robots]),
        np.array([r.nominal_params.as_array() for r in robots]),
        np.array([r.gains.as_array() for r in robots]),
        np.array([r.B for r in robots]),
        np.array([r.rho0 for r in robots]),
        np.array([r.estimate0 for r in robots]),
        np.array([[r.initial.x, r.initial.y, r.initial.theta, r.initial.v, r.initial.omega] for r in robots]),
        np.array(scenario.reference.start),
        pe_by_hand,
        p_by_hand,
        scenario.excitation.F_threshold,
        loop.rate_hz,
        scenario.duration,
        loop.torque_limit,
        loop.delay_samples,
        rho_mode=scenario.excitation.rho_mode,
        **extra,
    )


@pytest.mark.parametrize(
    ("controller", "rho_mode"),
    [("dynamic", "leader"), ("adaptive", "leader"), ("kinematic", "leader"),
     ("dynamic", "forwarded"), ("adaptive", "forwarded"), ("kinematic", "minimum")],
)  # fmt: skip
@pytest.mark.parametrize("plant", ["rk4", "dop853"])
def test_the_compiled_loop_agrees_with_a_plain_implementation_on_a_random_tree(controller, rho_mode, plant):
    """With ``plant_integrator = "rk4"`` the loop agrees with the plain loop's own RK4 to rounding;
    with the default DOP853 at tight tolerances, with the plain loop integrating its plant
    accurately (SciPy's DOP853 at 1e-12 over each interval)."""
    scenario = random_tree_scenario(controller, duration=5.0)
    scenario = dataclasses.replace(scenario, excitation=dataclasses.replace(scenario.excitation, rho_mode=rho_mode))
    if plant == "dop853":
        scenario = dataclasses.replace(scenario, solver=dataclasses.replace(scenario.solver, rtol=1e-12, atol=1e-12))
    extra = {"plant": "rk4" if plant == "rk4" else "accurate"}
    tolerance = 1e-8 if plant == "rk4" else 1e-7
    loop = {"rate_hz": 50.0, "torque_limit": 5.0, "delay_samples": 2, "plant_integrator": plant}
    if controller == "adaptive":  # forward Euler with these random gains drives Θ̂ to hundreds, chaotically
        loop.update(adaptation="normalized", estimate_bounds=BOUNDS)
        extra.update(normalized=True, bounds=np.array(BOUNDS))
    scenario = with_loop(scenario, **loop)
    trace = run_loop(scenario, record_trace=True).trace
    plain = plain_run(scenario, **extra)
    assert trace.shape[0] == plain["t"].size == 250
    pose = 3 if controller == "kinematic" else 5  # the kinematic robot's v, ω are its commands
    measured = trace[:, :, MEASURED : MEASURED + pose]
    np.testing.assert_allclose(measured, plain["states"][:, :, :pose], rtol=0, atol=tolerance)
    held = trace[:, :, COMMAND : COMMAND + 2] if controller == "kinematic" else trace[:, :, TAU : TAU + 2]
    np.testing.assert_allclose(held, plain["tau"], rtol=0, atol=tolerance)
    np.testing.assert_allclose(trace[:, :, RHO], plain["rho"], rtol=0, atol=1e-10)
    np.testing.assert_array_equal(trace[:, :, STAMP], plain["message_time"])
    if controller == "adaptive":
        np.testing.assert_allclose(trace[:, :, THETA_HAT : THETA_HAT + 3], plain["theta_hat"], rtol=0, atol=tolerance)
    if controller != "kinematic":
        assert (np.abs(trace[:, :, TAU : TAU + 2]) == 5.0).mean() > 0.1  # the limit is active


def test_estimated_accelerations_down_a_chain_follow_an_accurate_plant(paper):
    """A 100 Hz adaptive chain whose followers estimate their leaders' accelerations by backward
    differences (divided by the 10 ms period, so every error of the plant's integration is
    amplified down the chain): at the scenario's own rtol = 1e-8 the loop follows the plain loop
    with an accurate plant to rounding, where fixed 5 ms RK4 substeps leave an error that grows
    from robot to robot (measured: 2.8e-9 at R1, 2.8e-8 at R4)."""
    scenario = with_loop(
        paper("paper-pe-adaptive"), duration=5.0, rate_hz=100.0, leader_acceleration="estimate",
        adaptation="normalized", estimate_bounds=BOUNDS,
    )  # fmt: skip
    extra = {"normalized": True, "bounds": np.array(BOUNDS), "leader_acceleration": "estimate"}
    accurate = plain_run(scenario, plant="accurate", **extra)
    fixed = plain_run(scenario, plant="rk4", **extra)
    trace = run_loop(scenario, record_trace=True).trace
    assert trace.shape[0] == accurate["t"].size == 500
    error = np.abs(trace[:, :, MEASURED : MEASURED + 5] - accurate["states"]).max(axis=(0, 2))
    assert error.max() < 1e-10, error
    fixed_error = np.abs(fixed["states"] - accurate["states"]).max(axis=(0, 2))
    assert fixed_error[-1] > 1e-9 and fixed_error[-1] > 3 * fixed_error[0], fixed_error  # the check tells them apart
    meta = lf.simulate(scenario).solver
    assert meta["plant_integrator"] == "dop853" and meta["rtol"] == 1e-8


def test_the_sampled_known_parameter_loop_converges_linearly_to_the_continuous_one(paper):
    scenario = paper("paper-pe-dynamic", rtol=1e-11, atol=1e-12)
    continuous = lf.simulate(scenario)
    deviations = []
    periods = []
    for rate in (100.0, 200.0, 400.0):
        sampled = lf.simulate(with_loop(scenario, rate_hz=rate))
        assert sampled.ok and sampled.t[-1] == continuous.t[-1] == 100.0
        final = [np.hypot(sampled.x[-1] - continuous.x[-1], sampled.y[-1] - continuous.y[-1])]
        deviations.append(np.max(final))
        periods.append(1.0 / rate)
    orders = np.diff(np.log(deviations)) / np.diff(np.log(periods))
    assert np.all((orders > 0.7) & (orders < 1.5)), (deviations, orders)


def test_every_held_torque_satisfies_the_limit_and_the_plant_receives_exactly_it(paper):
    scenario = with_loop(
        paper("paper-pe-dynamic", rtol=1e-12, atol=1e-12), duration=2.0, rate_hz=50.0, torque_limit=3.0
    )
    run = run_loop(scenario, record_trace=True)
    tau = run.trace[:, :, TAU : TAU + 2]
    assert np.all(np.abs(tau) <= 3.0) and np.mean(np.abs(tau) == 3.0) > 0.2
    # Integrate one robot alone over a sample with the clipped torque held (B = I): the loop's state
    # at the next sample must be what that torque produces.
    robot = 1
    m1, m2, c = scenario.robots[robot].params.as_array()
    M = np.array([[m1, m2], [m2, m1]])
    checked = 0
    for k in range(0, 99):
        if not np.any(np.abs(tau[k, robot]) == 3.0):
            continue
        u = tau[k, robot]

        def rate(_t, s, u=u):
            x, y, th, v, w = s
            return [v * np.cos(th), v * np.sin(th), w, *np.linalg.solve(M, u - np.array([c * w * w, -c * w * v]))]

        start = run.trace[k, robot, MEASURED : MEASURED + 5]
        end = solve_ivp(rate, (0.0, 0.02), start, rtol=1e-12, atol=1e-12).y[:, -1]
        np.testing.assert_allclose(end, run.trace[k + 1, robot, MEASURED : MEASURED + 5], rtol=0, atol=1e-9)
        checked += 1
    assert checked > 10


def test_a_follower_uses_the_message_its_leader_sent_delay_samples_ago(paper):
    delay = 3
    scenario = with_loop(paper("paper-pe-dynamic"), duration=1.0, rate_hz=50.0, delay_samples=delay)
    trace = run_loop(scenario, record_trace=True).trace
    k = np.arange(trace.shape[0])
    period = scenario.robot_loop.period  # sample k is at k T
    sent_at = np.maximum(k - delay, 0) * period
    for i, robot in enumerate(scenario.robots):
        expected = k * period if robot.leader == "reference" else sent_at
        np.testing.assert_array_equal(trace[:, i, STAMP], expected)


def test_lost_messages_are_seeded_at_the_stated_rate_and_the_last_one_received_is_kept(paper):
    scenario = with_loop(
        paper("paper-pe-dynamic"), duration=10.0, rate_hz=100.0, loss=0.3, delay_samples=1, noise=Noise(seed=7)
    )
    trace = run_loop(scenario, record_trace=True).trace
    followers = [i for i, r in enumerate(scenario.robots) if r.leader != "reference"]
    lost = trace[2:, followers, LOST]  # from sample 2 on, the message of sample k - 1 >= 1 can be lost
    n = lost.size
    assert abs(lost.mean() - 0.3) < 3 * math.sqrt(0.3 * 0.7 / n)
    stamps = trace[:, followers, STAMP]
    for k in range(2, trace.shape[0]):
        for j in range(len(followers)):
            if trace[k, followers[j], LOST]:
                assert stamps[k, j] == stamps[k - 1, j]
            else:
                assert stamps[k, j] == (k - 1) * scenario.robot_loop.period
    again = run_loop(scenario, record_trace=True).trace
    np.testing.assert_array_equal(trace, again)


def test_odometry_noise_has_the_stated_deviations_and_is_reproducible_by_seed(paper):
    noise = Noise(seed=3, position_std=0.01, heading_std=0.02, velocity_std=0.05)
    scenario = with_loop(paper("paper-pe-dynamic"), duration=10.0, rate_hz=50.0, noise=noise)
    scenario = dataclasses.replace(scenario, output=lf.Output(dt=0.02))  # outputs at the samples
    run = run_loop(scenario, record_trace=True)
    samples = run.trace.shape[0]
    true = run.states[:samples, 3:].reshape(samples, -1, PLANT_STRIDE)
    residual = run.trace[:, :, MEASURED : MEASURED + 5] - true
    for columns, std in (((0, 1), 0.01), ((2,), 0.02), ((3, 4), 0.05)):
        values = residual[:, :, list(columns)].ravel()
        assert abs(values.mean()) < 4 * std / math.sqrt(values.size)
        assert abs(values.std() / std - 1) < 4 / math.sqrt(2 * values.size)
    same = lf.simulate(scenario)
    np.testing.assert_array_equal(same.x, lf.simulate(scenario).x)
    other = lf.simulate(
        dataclasses.replace(
            scenario, robot_loop=dataclasses.replace(scenario.robot_loop, noise=dataclasses.replace(noise, seed=4))
        )
    )
    assert not np.array_equal(same.x, other.x)


def _mismatched(scenario: lf.Scenario, factor: float) -> lf.Scenario:
    robots = []
    for robot in scenario.robots:
        p = robot.params
        robots.append(dataclasses.replace(robot, nominal_params=Params(p.m1 * factor, p.m2 * factor, p.c * factor)))
    return dataclasses.replace(scenario, robots=tuple(robots))


def _gains(scenario: lf.Scenario, **gains) -> lf.Scenario:
    robots = tuple(dataclasses.replace(r, gains=dataclasses.replace(r.gains, **gains)) for r in scenario.robots)
    return dataclasses.replace(scenario, robots=robots)


def test_the_adaptive_law_removes_the_error_that_wrong_nominal_parameters_leave(paper):
    # A lower damping gain kd = 3 lets the mismatch show; the adaptive law runs at 100 Hz with a
    # 20 N m limit using the normalised step and the projection box (docs/robot-loop.md, "The robustness study").
    loop = {"rate_hz": 100.0, "torque_limit": 20.0, "adaptation": "normalized", "estimate_bounds": BOUNDS}
    dynamic = _gains(paper("paper-pe-dynamic"), kd=3.0)
    known = lf.simulate(with_loop(_mismatched(dynamic, 0.8), duration=20.0, **loop))
    adaptive = lf.simulate(with_loop(_gains(paper("paper-pe-adaptive"), kd=3.0, gamma=50.0), duration=20.0, **loop))
    exact = lf.simulate(with_loop(dynamic, duration=20.0, **loop))
    assert known.ok and adaptive.ok and exact.ok
    tail = slice(int(0.8 * known.t.size), None)
    rms = {
        name: np.sqrt(np.mean(r.error_norm[tail] ** 2))
        for name, r in (("known", known), ("adaptive", adaptive), ("exact", exact))
    }
    assert rms["known"] > 3 * rms["adaptive"], rms
    assert rms["known"] > 5 * rms["exact"], rms
    # the estimates moved towards the truth
    truth = adaptive.params
    assert np.all(np.linalg.norm(adaptive.theta_hat[-1] - truth, axis=1) < 0.8 * np.linalg.norm(truth, axis=1))


@pytest.mark.parametrize(("acceleration", "rho_mode"), [("message", "leader"), ("estimate", "leader"),
                                                       ("message", "forwarded")])  # fmt: skip
def test_the_controller_object_stepped_by_hand_follows_the_simulated_loop(paper, acceleration, rho_mode):
    rate, duration, h = 100.0, 3.0, 1e-4
    scenario = with_loop(
        paper("paper-pe-dynamic"), duration=duration, rate_hz=rate, torque_limit=20.0, leader_acceleration=acceleration
    )
    scenario = dataclasses.replace(scenario, excitation=dataclasses.replace(scenario.excitation, rho_mode=rho_mode))
    scenario = dataclasses.replace(scenario, output=lf.Output(dt=0.01))
    simulated = lf.simulate(scenario)
    names = scenario.names
    controllers = {name: FormationController.from_scenario(scenario, name) for name in names}
    robots = {
        r.name: [r.initial.x, r.initial.y, r.initial.theta, r.initial.v, r.initial.omega] for r in scenario.robots
    }
    params = {r.name: r.params.as_array() for r in scenario.robots}
    leaders = {r.name: r.leader for r in scenario.robots}
    reference = list(scenario.reference.start)
    held = dict.fromkeys(names, (0.0, 0.0))
    substeps = round(1.0 / rate / h)
    positions = []
    for k in range(round(duration * rate)):
        t = k / rate
        positions.append([robots[name][:2] for name in names])
        v_r, w_r, v_r_dot, w_r_dot = pe_by_hand(t)
        messages = {"reference": LeaderMessage(t, *reference, v_r, w_r, v_r_dot, w_r_dot)}
        for name in names:  # the scenario lists leaders before followers
            own = RobotState(*robots[name])
            held[name] = controllers[name].step(t, own, messages[leaders[name]])
            messages[name] = controllers[name].message()
        for s in range(substeps):  # plain explicit Euler on the plant
            tau_time = t + s * h
            v_r, w_r, _, _ = pe_by_hand(tau_time)
            reference = [
                reference[0] + h * v_r * math.cos(reference[2]),
                reference[1] + h * v_r * math.sin(reference[2]),
                reference[2] + h * w_r,
            ]
            for name in names:
                x, y, th, v, w = robots[name]
                m1, m2, c = params[name]
                u1, u2 = held[name]
                r1, r2 = u1 - c * w * w, u2 + c * w * v
                det = m1 * m1 - m2 * m2
                robots[name] = [
                    x + h * v * math.cos(th),
                    y + h * v * math.sin(th),
                    th + h * w,
                    v + h * (m1 * r1 - m2 * r2) / det,
                    w + h * (m1 * r2 - m2 * r1) / det,
                ]
    by_hand = np.array(positions)
    loop = np.stack([simulated.x[: len(positions)], simulated.y[: len(positions)]], axis=-1)
    deviation = np.abs(by_hand - loop).max()
    assert deviation < 2e-3, deviation
    assert np.abs(loop[-1] - loop[0]).max() > 1.0  # the fleet moved: the comparison is not trivial
    other = "estimate" if acceleration == "message" else "message"
    changed = lf.simulate(
        dataclasses.replace(scenario, robot_loop=dataclasses.replace(scenario.robot_loop, leader_acceleration=other))
    )
    assert (
        np.abs(changed.x - simulated.x).max() > 10 * deviation
    )  # the two ways differ by more than the test's tolerance


def test_the_sampled_adaptive_law_with_the_papers_gains_diverges_and_is_reported(paper, tmp_path):
    scenario = with_loop(paper("paper-pe-adaptive"), duration=5.0, rate_hz=100.0)
    result = lf.simulate(scenario)
    assert result.status == "diverged" and result.t[-1] < 0.1
    assert "t = " in result.message and "robot '" in result.message


def test_the_result_file_records_the_robot_loop(paper, tmp_path):
    scenario = with_loop(paper("paper-pe-dynamic"), duration=1.0, rate_hz=50.0, torque_limit=20.0, delay_samples=1)
    result = lf.simulate(scenario)
    path = result.save(tmp_path / "results.npz")
    with np.load(path) as data:
        meta = json.loads(str(data["meta"]))
    assert meta["robot_loop"]["rate_hz"] == 50.0 and meta["robot_loop"]["delay_samples"] == 1
    loaded = lf.Result.load(path)
    assert loaded.robot_loop == meta["robot_loop"]
    np.testing.assert_array_equal(loaded.tau, result.tau)


def test_a_sampled_run_settles_with_the_scenarios_tolerance(paper):
    """[output] settle_tolerance reaches the sampled loop's result (it once fell back to 1e-3)."""
    base = with_loop(paper("paper-pe-dynamic"), duration=20.0, rate_hz=100.0)
    loose = dataclasses.replace(base, output=dataclasses.replace(base.output, settle_tolerance=0.25))
    strict, relaxed = lf.simulate(base).summary(), lf.simulate(loose).summary()
    assert relaxed["settle_tolerance"] == 0.25 and strict["settle_tolerance"] == base.output.settle_tolerance
    for tight, wide in zip(strict["robots"], relaxed["robots"], strict=True):
        assert wide["settle_time"] < tight["settle_time"]


def _rates(scenario: lf.Scenario, rates: dict[str, float]) -> lf.Scenario:
    robots = tuple(dataclasses.replace(r, rate_hz=rates.get(r.name)) for r in scenario.robots)
    return dataclasses.replace(scenario, robots=robots)


def test_per_robot_rates_sample_each_robot_at_its_own_period(paper):
    rates = {"R1": 100.0, "R2": 50.0, "R3": 100.0, "R4": 25.0}  # the chain R1 -> R2 -> R3 -> R4
    delay = 1
    base = with_loop(paper("paper-pe-dynamic"), duration=2.0, rate_hz=100.0, delay_samples=delay, torque_limit=20.0)
    run = run_loop(_rates(base, rates), record_trace=True)
    assert run.status == 0
    trace = run.trace
    names = base.names
    for i, robot in enumerate(base.robots):
        period = 1.0 / rates[robot.name]
        samples = round(2.0 * rates[robot.name])
        assert np.isfinite(trace[:samples, i, STAMP]).all() and np.isnan(trace[samples:, i, STAMP]).all()
        if robot.leader == "reference":
            continue
        lead_period = 1.0 / rates[robot.leader]
        for k in range(samples):
            newest = math.floor(k * period / lead_period + 1e-9)  # the leader's newest sample at k T
            assert trace[k, i, STAMP] == max(newest - delay, 0) * lead_period, (robot.name, k)
    # a robot's held torque changes only at its own samples: R4 (25 Hz) holds for 4 of R1's
    r4 = names.index("R4")
    tau = run_loop(_rates(dataclasses.replace(base, output=lf.Output(dt=0.01)), rates)).held[:, r4, 0]
    at_own_sample = tau[(np.arange(tau.size) // 4) * 4]  # outputs every 0.01 s, R4 samples every 0.04 s
    np.testing.assert_array_equal(tau, at_own_sample)
    assert np.unique(tau).size > 20
    # the same rate given per robot is the same run, bit for bit
    same = run_loop(_rates(base, dict.fromkeys(rates, 100.0)), record_trace=True)
    np.testing.assert_array_equal(same.trace, run_loop(base, record_trace=True).trace)


def test_a_bad_per_robot_rate_is_bad_input(paper):
    with pytest.raises(lf.ScenarioError, match="rate_hz"):
        _rates(paper("paper-pe-dynamic"), {"R2": 0.0})


SCENARIO = """
name = "loop"
duration = 1.0
controller = "adaptive"
[reference]
kind = "expression"
v = "1"
omega = "0.1"
[[robots]]
name = "R1"
leader = "reference"
offset = [0.0, 0.0]
initial = {{ x = -1.0, y = -1.0, theta = 0.0 }}
[robot_loop]
{loop}
"""


@pytest.mark.parametrize(
    ("line", "field"),
    [
        ("rate_hz = 0.0", "robot_loop.rate_hz"),
        ("rate_hz = -5", "robot_loop.rate_hz"),
        ("loss = 1.0", "robot_loop.loss"),
        ("loss = -0.1", "robot_loop.loss"),
        ("torque_limit = 0.0", "robot_loop.torque_limit"),
        ("noise = { position_std = -0.01 }", "robot_loop.noise.position_std"),
        ("delay_samples = -1", "robot_loop.delay_samples"),
        ('leader_acceleration = "guess"', "robot_loop.leader_acceleration"),
    ],
)
def test_bad_robot_loop_values_are_bad_input_in_one_line(tmp_path, capsys, line, field):
    path = tmp_path / "bad.toml"
    path.write_text(SCENARIO.format(loop=line), encoding="utf-8")
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and field in err and str(path) in err
    assert not (tmp_path / "out").exists()


def test_the_run_command_exits_3_when_the_sampled_loop_diverges(tmp_path, capsys):
    from leaderfollower.scenario.bundled import bundled_scenario  # noqa: PLC0415

    text = bundled_scenario("paper-pe-adaptive").read_text(encoding="utf-8")
    path = tmp_path / "diverging.toml"
    path.write_text(text.replace("duration = 100.0", "duration = 2.0") + "\n[robot_loop]\nrate_hz = 100.0\n")
    code = main(["run", str(path), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 3, err
    assert "diverged at t = 0.0" in err and "robot 'R" in err and err.count("\n") == 1
    assert lf.Result.load(tmp_path / "out" / "results.npz").status == "diverged"


def test_a_divergence_at_the_first_sample_keeps_the_initial_state(paper):
    scenario = with_loop(paper("paper-pe-adaptive"), duration=1.0, rate_hz=100.0)
    scenario = dataclasses.replace(scenario, solver=dataclasses.replace(scenario.solver, divergence_bound=10.0))
    result = lf.simulate(scenario)  # the first torques (86 N m) already exceed the bound
    assert result.status == "diverged" and "t = 0 s" in result.message and "tau_" in result.message
    assert result.t.tolist() == [0.0]
    assert result.x[0].tolist() == [r.initial.x for r in scenario.robots]
    assert result.summary()["status"] == "diverged"


def test_the_forwarded_law_keeps_the_followers_weights_at_the_reference_s_in_the_sampled_loop(paper):
    """Behind the vanishing reference the followers' ρ collapse under the paper's law, and stay at
    R1's under the forwarded one: the reference's velocity really travels in the messages."""
    base = with_loop(paper("paper-vanishing-dynamic"), duration=10.0, rate_hz=100.0, torque_limit=50.0)
    rho = {}
    for mode in ("leader", "forwarded"):
        scenario = dataclasses.replace(base, excitation=dataclasses.replace(base.excitation, rho_mode=mode))
        result = lf.simulate(scenario)
        assert result.ok, result.message
        rho[mode] = result.rho[-1]
    assert np.all(rho["leader"][1:] < 1e-3 * rho["leader"][0])
    np.testing.assert_allclose(rho["forwarded"], rho["forwarded"][0], rtol=1e-12)
    assert rho["forwarded"][0] == pytest.approx(rho["leader"][0], rel=1e-12)  # R1 follows the reference either way
