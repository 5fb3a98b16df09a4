"""The MuJoCo robots against the wheel-coordinate model they are built from (issue 15).

Fukao's ``(m1, m2, c)`` from the physical parameters, checked against the paper's numbers and
against the kinetic energy written out; MuJoCo's mass matrix projected on the wheel speeds against
the derived ``M``; an open-loop torque profile on one MuJoCo robot against the ideal model
``M η̇_w + C(ω) η_w = τ`` integrated here with SciPy; slip when the friction is too low.
"""

from __future__ import annotations

import math
import subprocess
import sys

import mujoco
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from leaderfollower.core.physical import PhysicalParameters, model_parameters, velocity_map
from leaderfollower.errors import InputError, MissingDependency
from leaderfollower.robot import mujoco_model as mm

PAPER = PhysicalParameters(30.0, 1.0, 0.15, 0.5, 0.3, 16.25, 0.005, 0.0025)
OPEN_LOOP_SECONDS = 5.0


def random_physical(rng: np.random.Generator) -> PhysicalParameters:
    """A plausible robot: a wheel's axle inertia at most the sum of its two diameter inertias."""
    wheel_mass, radius = rng.uniform(0.2, 3.0), rng.uniform(0.04, 0.3)
    wheel_inertia = 0.5 * wheel_mass * radius**2 * rng.uniform(0.5, 1.0)
    return PhysicalParameters(
        platform_mass=rng.uniform(5.0, 50.0),
        wheel_mass=wheel_mass,
        wheel_radius=radius,
        half_axle=rng.uniform(0.15, 0.6),
        com_offset=rng.uniform(-0.1, 0.3),
        platform_inertia=rng.uniform(0.2, 20.0),
        wheel_inertia=wheel_inertia,
        motor_inertia=0.5 * wheel_inertia * rng.uniform(1.0, 2.0),
    )


RANDOM = random_physical(np.random.default_rng(15))


def world(specs, **options):
    model = mujoco.MjModel.from_xml_string(mm.world_mjcf(specs, **options))
    return model, mujoco.MjData(model)


def derived_mass_matrix(physical: PhysicalParameters) -> np.ndarray:
    m1, m2, _ = model_parameters(physical)
    return np.array([[m1, m2], [m2, m1]])


# ---- Fukao's formulas ------------------------------------------------------------------------


def test_paper_numbers_from_physical_parameters():
    m1, m2, c = model_parameters(PAPER)
    assert (round(m1, 4), round(m2, 4), round(c, 4)) == (0.6227, -0.2577, 0.2025)


@pytest.mark.parametrize("physical", [PAPER, RANDOM])
def test_mass_matrix_is_the_kinetic_energy_of_the_rolling_robot(physical):
    """½ η_wᵀ M η_w equals the kinetic energy of platform and wheels written body by body."""
    p = physical
    m, _, _ = model_parameters(p)
    mass = derived_mass_matrix(p)
    rng = np.random.default_rng(7)
    for _ in range(20):
        omega_right, omega_left = rng.normal(0.0, 5.0, 2)
        v = p.wheel_radius * (omega_right + omega_left) / 2
        omega = p.wheel_radius * (omega_right - omega_left) / (2 * p.half_axle)
        # the platform's centre of mass moves at (v, d ω) in its own frame; each wheel's centre at
        # v ± b ω, and spins at ω_R or ω_L about its axle while yawing at ω about a diameter
        platform = 0.5 * p.platform_mass * (v**2 + (p.com_offset * omega) ** 2) + 0.5 * p.platform_inertia * omega**2
        wheels = sum(
            0.5 * p.wheel_mass * (v + sign * p.half_axle * omega) ** 2
            + 0.5 * p.wheel_inertia * spin**2
            + 0.5 * p.motor_inertia * omega**2
            for sign, spin in ((1.0, omega_right), (-1.0, omega_left))
        )
        eta = np.array([omega_right, omega_left])
        assert 0.5 * eta @ mass @ eta == pytest.approx(platform + wheels, rel=1e-12)


# ---- the MJCF world --------------------------------------------------------------------------


@pytest.mark.parametrize("physical, theta", [(PAPER, 0.0), (RANDOM, 0.7)])
def test_mujoco_reduced_mass_matrix_equals_the_derived_one(physical, theta):
    model, data = world([mm.RobotSpec("R1", physical, 1.0, -2.0, theta)])
    (handle,) = mm.handles(model, ["R1"])
    reduced = mm.reduced_mass_matrix(model, data, handle, physical)
    derived = derived_mass_matrix(physical)
    assert np.abs(reduced - derived).max() <= 1e-3 * np.abs(derived).max()
    # and the robot's whole mass is where it should be: m_c + 2 m_w under the platform
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "R1")
    assert model.body_subtreemass[body] == pytest.approx(physical.platform_mass + 2 * physical.wheel_mass)


def test_four_robots_are_found_where_they_were_put():
    specs = [mm.RobotSpec(f"R{i + 1}", PAPER if i % 2 else RANDOM, -2.0 * i, 1.5 * i, 0.4 * i - 0.6) for i in range(4)]
    model, data = world(specs, torque_limit=20.0)
    found = mm.handles(model, [spec.name for spec in specs])
    addresses = [a for h in found for a in (h.qpos, h.right_qvel, h.left_qvel, h.right_actuator, h.left_actuator)]
    assert len({(h.qpos, h.qvel) for h in found}) == 4 and len(found) == 4 and len(addresses) == 20
    mujoco.mj_forward(model, data)
    for spec, handle in zip(specs, found, strict=True):
        state = mm.read_robot(model, data, handle, spec.physical)
        assert (state.x, state.y, state.theta) == pytest.approx((spec.x, spec.y, spec.theta), abs=1e-12)
        reduced = mm.reduced_mass_matrix(model, data, handle, spec.physical)
        assert np.allclose(reduced, derived_mass_matrix(spec.physical), rtol=1e-9)
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "overview") >= 0


def test_torque_limit_clips_the_motors():
    model, data = world([mm.RobotSpec("R1", PAPER, 0.0, 0.0, 0.0)], torque_limit=20.0)
    (handle,) = mm.handles(model, ["R1"])
    mm.set_torques(data, handle, 100.0, -7.0)
    mujoco.mj_forward(model, data)
    assert data.actuator_force[handle.right_actuator] == pytest.approx(20.0)
    assert data.actuator_force[handle.left_actuator] == pytest.approx(-7.0)
    model, data = world([mm.RobotSpec("R1", PAPER, 0.0, 0.0, 0.0)])
    mm.set_torques(data, mm.handles(model, ["R1"])[0], 100.0, -7.0)
    mujoco.mj_forward(model, data)
    assert data.actuator_force[0] == pytest.approx(100.0)


def test_caster_carries_the_weight_the_offset_centre_of_mass_puts_ahead_of_the_axle():
    """At rest, moments about the axle: the caster at x_c carries m_c g d / x_c."""
    model, data = world([mm.RobotSpec("R1", PAPER, 0.0, 0.0, 0.0)])
    for _ in range(300):
        mujoco.mj_step(model, data)
    caster = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "R1_caster")
    normal = {}
    force = np.zeros(6)
    for i in range(data.ncon):
        mujoco.mj_contactForce(model, data, i, force)
        geoms = {int(data.contact[i].geom1), int(data.contact[i].geom2)}
        normal["caster" if caster in geoms else f"wheel{i}"] = force[0]
    expected = PAPER.platform_mass * 9.81 * PAPER.com_offset / mm.caster_offset(PAPER)
    assert normal["caster"] == pytest.approx(expected, rel=1e-3)
    total = PAPER.platform_mass + 2 * PAPER.wheel_mass
    assert sum(normal.values()) == pytest.approx(total * 9.81, rel=1e-3)


def test_bad_robots_are_refused_with_one_line():
    with pytest.raises(InputError, match="robot R1: physical.wheel_inertia .* exceeds 2 × motor_inertia"):
        mm.world_mjcf([mm.RobotSpec("R1", PAPER._replace(wheel_inertia=0.01), 0.0, 0.0, 0.0)])
    with pytest.raises(InputError, match="robot R2: physical.platform_mass: expected a positive number"):
        mm.world_mjcf([mm.RobotSpec("R2", PAPER._replace(platform_mass=-1.0), 0.0, 0.0, 0.0)])
    with pytest.raises(InputError, match="distinct"):
        mm.world_mjcf([mm.RobotSpec("R1", PAPER, 0.0, 0.0, 0.0)] * 2)


def test_without_mujoco_the_module_imports_and_says_what_to_install():
    script = (
        "import sys; sys.modules['mujoco'] = None\n"
        "from leaderfollower.robot import mujoco_model as mm\n"
        "from leaderfollower.errors import MissingDependency\n"
        "robot = mm.PhysicalParameters(30, 1, .15, .5, .3, 16.25, .005, .0025)\n"
        "assert '<mujoco' in mm.world_mjcf([mm.RobotSpec('R1', robot, 0, 0, 0)])\n"
        "try:\n    mm.handles(None, ['R1'])\nexcept MissingDependency as error:\n    print(error)\n"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "MuJoCo is not installed: pip install 'leaderfollower[mujoco]'"
    assert issubclass(MissingDependency, InputError)


# ---- open loop: MuJoCo against the ideal wheel-coordinate model -------------------------------


def torque_profile(t: float) -> tuple[float, float]:
    return 2.0 * math.sin(1.3 * t) + 1.0, 1.5 * math.sin(0.7 * t + 0.4) + 1.0


def ideal_run(physical: PhysicalParameters, start: tuple[float, float, float], times: np.ndarray) -> np.ndarray:
    """``M η̇_w + C(ω) η_w = τ``, ``(v, ω) = T η_w`` and the unicycle (1): rows x, y, θ, v, ω."""
    m1, m2, c = model_parameters(physical)
    inverse = np.linalg.inv(np.array([[m1, m2], [m2, m1]]))
    t_map = velocity_map(physical.wheel_radius, physical.half_axle)

    def rates(t, state):
        _, _, theta, omega_right, omega_left = state
        v, omega = t_map @ state[3:]
        coriolis = np.array([c * omega * omega_left, -c * omega * omega_right])
        wheel_accel = inverse @ (np.array(torque_profile(t)) - coriolis)
        return [v * math.cos(theta), v * math.sin(theta), omega, *wheel_accel]

    solution = solve_ivp(
        rates, (0.0, times[-1]), [*start, 0.0, 0.0], method="DOP853", rtol=1e-10, atol=1e-12, t_eval=times
    )
    assert solution.success
    v, omega = t_map @ solution.y[3:]
    return np.vstack([solution.y[:3], v, omega])


def mujoco_run(physical: PhysicalParameters, start: tuple[float, float, float], **options):
    """The torque profile held over each 1 ms step; the states at every step, and the violations."""
    model, data = world([mm.RobotSpec("R1", physical, *start)], **options)
    (handle,) = mm.handles(model, ["R1"])
    steps = round(OPEN_LOOP_SECONDS / model.opt.timestep)
    rows, violations = [], []
    for k in range(steps + 1):
        state = mm.read_robot(model, data, handle, physical)
        rows.append((state.x, state.y, state.theta, *state.wheel_velocities(physical)))
        violations.append(mm.rolling_violation(state, physical))
        if k < steps:
            mm.set_torques(data, handle, *torque_profile(data.time))
            mujoco.mj_step(model, data)
    return np.arange(steps + 1) * model.opt.timestep, np.array(rows).T, np.array(violations)


@pytest.fixture(scope="module", params=[PAPER, RANDOM], ids=["paper", "random"])
def open_loop(request):
    """The paper's robot, and a light one (7 kg) with its centre of mass behind the axle."""
    start = (0.5, -1.0, 0.3)
    times, measured, violations = mujoco_run(request.param, start)
    return measured, ideal_run(request.param, start, times), violations


def test_open_loop_speeds_agree_with_the_ideal_model(open_loop):
    """v and ω within 2 % of each one's peak |value| over the run (measured: 1e-4 and 4e-4 of it)."""
    measured, ideal, _ = open_loop
    for row in (3, 4):
        peak = np.abs(ideal[row]).max()
        assert peak > 0.1  # the profile does drive and turn the robot (2.8 m/s and 0.26 rad/s)
        assert np.abs(measured[row] - ideal[row]).max() <= 0.02 * peak


def test_open_loop_positions_agree_with_the_ideal_model(open_loop):
    """Within 2 cm over 5 s (measured: 1.3 mm and 1.9 mm, 9.4 m and 14 m travelled), the heading
    within 1e-3 rad."""
    measured, ideal, _ = open_loop
    assert np.hypot(*(measured[:2] - ideal[:2])).max() <= 0.02
    assert np.hypot(*(ideal[:2, -1] - ideal[:2, 0])) > 5.0  # it went somewhere
    heading = np.angle(np.exp(1j * (measured[2] - ideal[2])))
    assert np.abs(heading).max() <= 1e-3


def test_rolling_holds_with_normal_friction(open_loop):
    """The measured violation stays well below the slip threshold (0.7 mm/s and 1.8 mm/s)."""
    *_, violations = open_loop
    assert violations.max() < 0.25 * mm.ROLLING_TOLERANCE


def test_low_friction_makes_the_wheels_slip_and_the_violation_shows_it():
    """μ = 0.05: about 4 N of traction per wheel, the profile asks for up to 20 (violation: 100+ m/s)."""
    _, _, violations = mujoco_run(PAPER, (0.0, 0.0, 0.0), wheel_friction=0.05)
    assert violations.max() > 100 * mm.ROLLING_TOLERANCE
    assert (violations > mm.ROLLING_TOLERANCE).mean() > 0.5
