"""Fukao's wheel coordinates ([model] coordinates = "wheels"): physical parameters, the vector field
against the plain oracle, the sampled loop and the controller object, and how the two readings differ."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import compiled, p_by_hand, pe_by_hand, plain_fleet, random_tree_scenario
from plain_model import plain_signals, plain_vector_field

from leaderfollower import simulate
from leaderfollower.core.closedloop import ETA_STAR, ETA_TILDE, SIGNAL_COLUMNS, TAU, U, fleet_rhs
from leaderfollower.core.physical import PhysicalParameters, model_parameters, velocity_map
from leaderfollower.engine.fleet import fleet_arrays, initial_state, state_layout
from leaderfollower.errors import ScenarioError
from leaderfollower.robot.controller import FormationController, LeaderMessage, RobotState
from leaderfollower.scenario.toml import scenario_from_dict
from leaderfollower.scenario.types import ModelSettings, Physical, RobotLoop

PAPER_ROBOT = {
    "platform_mass": 30.0,
    "wheel_mass": 1.0,
    "wheel_radius": 0.15,
    "half_axle": 0.5,
    "com_offset": 0.3,
    "platform_inertia": 16.25,
    "wheel_inertia": 0.005,
    "motor_inertia": 0.0025,
}


def wheel_scenario(controller: str, seed: int = 3):
    """The random tree of conftest with a random platform per robot, B = I, in wheel coordinates."""
    base = random_tree_scenario(controller, seed=seed)
    rng = np.random.default_rng(seed + 100)
    robots = []
    for robot in base.robots:
        physical = Physical(
            platform_mass=rng.uniform(5, 40),
            wheel_mass=rng.uniform(0.2, 2),
            wheel_radius=rng.uniform(0.05, 0.2),
            half_axle=rng.uniform(0.15, 0.6),
            com_offset=rng.uniform(-0.2, 0.4),
            platform_inertia=rng.uniform(0.5, 20),
            wheel_inertia=rng.uniform(1e-3, 1e-2),
            motor_inertia=rng.uniform(1e-3, 5e-3),
        )
        robots.append(dataclasses.replace(robot, physical=physical, params=None, B=((1.0, 0.0), (0.0, 1.0))))
    return dataclasses.replace(base, robots=tuple(robots), model=ModelSettings("wheels"))


def random_states(scenario, rng, count):
    y0 = initial_state(scenario)
    layout = state_layout(scenario)
    for _ in range(count):
        y = y0 + rng.normal(scale=1.0, size=y0.size)
        layout.blocks(y)[:, layout.fields.index("rho")] = rng.uniform(0.0, 1.5, len(scenario.robots))
        yield rng.uniform(0.0, 30.0), y


def test_physical_parameters_give_the_papers_numbers():
    m1, m2, c = model_parameters(PhysicalParameters(**PAPER_ROBOT))
    assert (round(m1, 4), round(m2, 4), round(c, 4)) == (0.6227, -0.2577, 0.2025)


def test_wheel_model_energy_is_the_platforms_kinetic_energy():
    """½ η_wᵀ M η_w equals the kinetic energy of the platform, the wheels' translation, spin and
    yaw, written directly from the bodies' velocities (COM at d ahead of the axle)."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        p = PhysicalParameters(*rng.uniform(0.05, 3.0, 8))
        m1, m2, c = model_parameters(p)
        w_r, w_l = rng.normal(size=2)
        v, omega = velocity_map(p.wheel_radius, p.half_axle) @ (w_r, w_l)
        com = np.array([v, omega * p.com_offset])  # velocity of the platform's centre of mass
        wheels = [(v - omega * p.half_axle), (v + omega * p.half_axle)]  # right at -b, left at +b
        energy = (
            0.5 * p.platform_mass * com @ com
            + 0.5 * p.platform_inertia * omega**2
            + sum(0.5 * p.wheel_mass * s**2 + 0.5 * p.motor_inertia * omega**2 for s in wheels)
            + 0.5 * p.wheel_inertia * (w_r**2 + w_l**2)
        )
        q = np.array([w_r, w_l])
        assert 0.5 * q @ np.array([[m1, m2], [m2, m1]]) @ q == pytest.approx(energy, rel=1e-12)


@pytest.mark.parametrize("controller", ["dynamic", "adaptive"])
def test_wheel_vector_field_agrees_with_plain_oracle(controller):
    scenario = wheel_scenario(controller)
    oracle = plain_fleet(scenario, pe_by_hand, p_by_hand)
    assert oracle.wheels is not None
    rng = np.random.default_rng(17)
    for t, y in random_states(scenario, rng, 20):
        dy, signals = compiled(scenario, t, y)
        np.testing.assert_allclose(dy, plain_vector_field(t, y, oracle), rtol=1e-9, atol=1e-9)
        plain = plain_signals(t, y, oracle)
        np.testing.assert_allclose(signals[:, U : U + 2], plain["u"], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(signals[:, TAU : TAU + 2], plain["u"], rtol=1e-9, atol=1e-9)  # B = I
        np.testing.assert_allclose(signals[:, ETA_TILDE : ETA_TILDE + 2], plain["eta_tilde"], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(signals[:, ETA_STAR : ETA_STAR + 2], plain["eta_star"], rtol=1e-9, atol=1e-9)


def test_the_two_readings_give_different_vector_fields_from_the_same_numbers():
    """Same m1, m2, c, same state: the body reading differs from the wheel reading (so the oracle
    agreement above tells them apart), and the wheel reading with T = I is the body reading."""
    wheels = wheel_scenario("dynamic")
    body = dataclasses.replace(
        wheels,
        model=ModelSettings("body"),
        robots=tuple(dataclasses.replace(robot, physical=None) for robot in wheels.robots),
    )
    t, y = next(random_states(wheels, np.random.default_rng(5), 1))
    dy_wheels, _ = compiled(wheels, t, y)
    dy_body, _ = compiled(body, t, y)
    layout = state_layout(wheels)
    accelerations = [layout.fields.index("v"), layout.fields.index("omega")]
    gap = np.abs(layout.blocks(dy_wheels)[:, accelerations] - layout.blocks(dy_body)[:, accelerations])
    assert gap.min() > 1e-3
    body_oracle = plain_fleet(body, pe_by_hand, p_by_hand)
    np.testing.assert_allclose(dy_body, plain_vector_field(t, y, body_oracle), rtol=1e-9, atol=1e-9)


def test_the_papers_chain_in_wheel_coordinates_converges_and_differs_from_the_papers_reading(paper):
    """The paper's PE chain with the paper's platform in wheel coordinates: law (22) still drives
    every |e_i| to zero (Prop. 4 holds for any M > 0), along trajectories that differ from the
    body reading of the same numbers by decimetres on the way."""
    base = dataclasses.replace(paper("paper-pe-dynamic"), duration=40.0)
    physical = Physical(**PAPER_ROBOT)
    wheels = dataclasses.replace(
        base,
        model=ModelSettings("wheels"),
        robots=tuple(dataclasses.replace(robot, physical=physical, params=None) for robot in base.robots),
    )
    assert wheels.robots[0].params == base.robots[0].params.__class__(*model_parameters(physical.as_parameters()))
    ideal, reading = simulate(wheels), simulate(base)
    assert ideal.ok and ideal.coordinates == "wheels" and ideal.summary()["coordinates"] == "wheels"
    assert ideal.error_norm[-1].max() < 1e-3
    gap = np.hypot(ideal.x - reading.x, ideal.y - reading.y).max()
    assert gap > 0.05  # measured: 0.156 m
    print(f"largest distance between the two readings' robots: {gap:.3f} m")


def test_sampled_loop_in_wheel_coordinates_matches_the_continuous_loop_at_a_high_rate(paper):
    base = paper("paper-pe-dynamic")
    physical = Physical(**PAPER_ROBOT)
    wheels = dataclasses.replace(
        base,
        duration=10.0,
        model=ModelSettings("wheels"),
        robots=tuple(dataclasses.replace(robot, physical=physical, params=None) for robot in base.robots),
    )
    continuous = simulate(wheels)
    sampled = simulate(dataclasses.replace(wheels, robot_loop=RobotLoop(rate_hz=2000.0)))
    assert sampled.coordinates == "wheels"
    gap = np.hypot(continuous.x - sampled.x, continuous.y - sampled.y).max()
    assert gap < 5e-3
    # and the torques are the wheel torques of the wheel model, not the body forces
    np.testing.assert_allclose(sampled.tau[100:], continuous.tau[100:], atol=0.05 * np.abs(continuous.tau).max())


def test_controller_object_in_wheel_coordinates_returns_the_wheel_torques():
    """FormationController with velocity_map = T: its torque is (22) on the wheel speeds, written
    here by hand from the virtual controls it reports."""
    p = PhysicalParameters(**PAPER_ROBOT)
    m1, m2, c = model_parameters(p)
    T = velocity_map(p.wheel_radius, p.half_axle)
    ctrl = FormationController("dynamic", (1, 1, 1, 15, 10), (m1, m2, c), (0.0, 0.0), 1000.0, velocity_map=T, rho0=0.0)
    own = RobotState(0.1, -0.2, 0.3, 0.5, 0.2)
    leader = LeaderMessage(0.0, 1.0, 0.5, 0.1, 1.0, 0.1, 0.05, 0.02)
    tau = np.array(ctrl.step(0.0, own, leader))
    eta_star = np.array(ctrl.virtual_velocities)
    body = FormationController("dynamic", (1, 1, 1, 15, 10), (m1, m2, c), (0.0, 0.0), 1000.0, rho0=0.0)
    u_body = np.array(body.step(0.0, own, leader))
    np.testing.assert_allclose(body.virtual_velocities, eta_star, rtol=1e-12)
    # η̇* from the body law's u = M η̇* + C(ω) η* - kd η̃ (the outer loop does not depend on the reading)
    M = np.array([[m1, m2], [m2, m1]])
    C = np.array([[0.0, c * own.omega], [-c * own.omega, 0.0]])
    eta = np.array([own.v, own.omega])
    eta_star_dot = np.linalg.solve(M, u_body - C @ eta_star + 15 * (eta - eta_star))
    Ti = np.linalg.inv(T)
    expected = M @ (Ti @ eta_star_dot) + C @ (Ti @ eta_star) - 15 * (Ti @ (eta - eta_star))
    np.testing.assert_allclose(tau, expected, rtol=1e-9)
    assert not np.allclose(tau, u_body, rtol=1e-2)


def test_scenario_file_errors_for_wheel_coordinates(tmp_path):
    def load(text):
        return scenario_from_dict(__import__("tomllib").loads(text), source="s.toml")

    head = 'name = "w"\nduration = 1.0\ncontroller = "dynamic"\n[reference]\nkind = "setpoint"\n'
    robot = '[[robots]]\nname = "R1"\nleader = "reference"\noffset = [0, 0]\ninitial = { x = 0, y = 0, theta = 0 }\n'
    physical = "physical = { " + ", ".join(f"{k} = {v}" for k, v in PAPER_ROBOT.items()) + " }\n"
    good = load(head + '[model]\ncoordinates = "wheels"\n' + robot + physical)
    assert good.model.coordinates == "wheels"
    assert good.robots[0].params.m1 == pytest.approx(0.62274, abs=1e-5)
    cases = {
        '[model]\ncoordinates = "wheel"\n' + robot: "s.toml: model.coordinates: expected one of body, wheels",
        '[model]\ncoordinates = "wheels"\n' + robot: "s.toml: robots[0] (R1).physical: missing",
        robot + physical + "params = { m1 = 1.0 }\n": "s.toml: robots[0] (R1).physical: expected params or physical",
        robot + physical.replace("com_offset = 0.3, ", ""): "robots[0] (R1).physical.com_offset: missing required key",
        robot + physical.replace("wheel_radius = 0.15", "wheel_radius = -1"): "physical.wheel_radius: expected a pos",
        '[model]\ncoordinates = "wheels"\n' + robot + physical + "B = [[1, 0], [0.5, 1]]\n": "(R1).B: expected the id",
    }
    for body, expected in cases.items():
        with pytest.raises(ScenarioError) as caught:
            load(head + body)
        assert expected in str(caught.value), str(caught.value)
        assert "\n" not in str(caught.value)


def test_defaults_physical_and_a_robots_own_params():
    """[defaults] physical gives every robot its platform; a robot's own params replace it."""
    import tomllib

    physical = "physical = { " + ", ".join(f"{k} = {v}" for k, v in PAPER_ROBOT.items()) + " }\n"
    text = (
        'name = "w"\nduration = 1.0\ncontroller = "dynamic"\n[reference]\nkind = "setpoint"\n[defaults]\n'
        + physical
        + '[[robots]]\nname = "A"\nleader = "reference"\noffset = [0, 0]\ninitial = { x = 0, y = 0, theta = 0 }\n'
        + '[[robots]]\nname = "B"\nleader = "A"\noffset = [0, 0]\ninitial = { x = 0, y = 0, theta = 0 }\n'
        + "params = { m1 = 1.0, m2 = 0.1, c = 0.0 }\n"
        + '[[robots]]\nname = "C"\nleader = "A"\noffset = [0, 0]\ninitial = { x = 0, y = 0, theta = 0 }\n'
        + "physical = { platform_mass = 10.0 }\n"
    )
    scenario = scenario_from_dict(tomllib.loads(text), source="s.toml")
    a, b, c = scenario.robots
    assert a.physical.platform_mass == 30.0 and a.params.m2 == pytest.approx(-0.25774, abs=1e-5)
    assert b.physical is None and b.params.m1 == 1.0
    assert c.physical.platform_mass == 10.0 and c.physical.half_axle == 0.5
    assert c.params == type(c.params)(*model_parameters(c.physical.as_parameters()))


@pytest.mark.parametrize("controller", ["dynamic", "adaptive"])
def test_body_coordinates_skip_the_identity_maps_and_give_the_same_numbers(controller):
    """In the paper's reading (T = I for every robot) the vector field skips the velocity maps;
    the general path through them, with the same identity matrices, gives the same rates and
    signals exactly (equal element by element). A wheel-coordinate fleet takes the maps."""
    scenario = random_tree_scenario(controller, seed=4)
    fleet = fleet_arrays(scenario)
    assert fleet.body_coordinates
    assert not fleet_arrays(wheel_scenario(controller)).body_coordinates
    through_maps = fleet._replace(body_coordinates=False)
    n_robots = fleet.parents.size
    for t, y in random_states(scenario, np.random.default_rng(11), 20):
        dy, signals = np.empty(y.size), np.empty((n_robots, SIGNAL_COLUMNS))
        fleet_rhs(t, y, fleet, dy, signals)
        dy_maps, signals_maps = np.empty(y.size), np.empty((n_robots, SIGNAL_COLUMNS))
        fleet_rhs(t, y, through_maps, dy_maps, signals_maps)
        np.testing.assert_array_equal(dy, dy_maps)
        np.testing.assert_array_equal(signals, signals_maps)
