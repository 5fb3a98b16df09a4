"""Differential-drive robots in MuJoCo, built from their physical parameters (Fukao et al. 2000).

:func:`world_mjcf` writes one MJCF world with one robot per :class:`RobotSpec` on a plane;
:func:`handles` finds each robot's joints and motors in the compiled model, :func:`read_robot`
reads its pose, wheel speeds and actual body velocities, :func:`set_torques` drives its wheels.
:func:`reduced_mass_matrix` projects MuJoCo's mass matrix on the two wheel speeds, which equals
the ``M = [[m1, m2], [m2, m1]]`` of :func:`leaderfollower.core.physical.model_parameters` when the
model is what it claims to be; :func:`rolling_violation` measures how far the wheels slip.

The robot (all frames right-handed, x forward, z up):

- a **platform** body on a free joint, its frame origin at the middle of the wheel axle at the
  height of the wheel centres, with an explicit inertial: mass ``m_c`` at ``(d, 0, 0)``, yaw
  inertia ``I_c`` and roll and pitch inertias ``0.75 I_c`` (a flat platform; they barely matter, the
  contacts hold roll and pitch);
- two **wheel** bodies at ``(0, -b, 0)`` (right) and ``(0, +b, 0)`` (left) on hinges about the
  platform's y axis, so that a positive hinge speed drives forward: ``ω_R``, ``ω_L`` are the
  hinge speeds. Each has an explicit inertial: mass ``m_w``, ``I_w`` about the axle and ``I_m``
  about its diameters. Its contact geom is a sphere of radius ``r``: one contact point straight
  below the centre, so a turning robot scrubs nothing (Fukao's model has no torsional friction); a
  cylinder drawn over it is only for the eye;
- a **caster**: a frictionless sphere (``condim = 1``, priority over the floor) fixed to the
  platform, with no mass of its own, on the side of the axle where the centre of mass is, at
  ``4 d`` (at least ``b / 2``) from the axle, so it carries the part of the weight that the centre
  of mass being ahead of (or behind) the axle puts off the wheels; a second one, 5 mm above the
  floor on the other side, only catches the platform if a large torque pitches it over;
- robots never touch each other (contact bits: tyres and casters touch the floor only), as the
  model's point robots; a robot's own wheels never touch each other;
- a torque **motor** on each hinge, ``gear = 1``, named ``{name}_right`` and ``{name}_left``, its
  ``ctrlrange`` the torque limit when there is one. Joint damping, armature and frictionloss are
  zero: the only forces are the motors, gravity and the contacts.

The settings and why (measured in tests/test_mujoco_model.py and docs/mujoco.md):

- ``timestep = 1 ms``, the ``implicitfast`` integrator: ten steps per sample of a 100 Hz robot
  loop. The model has no damping for the implicit part to act on; ``implicitfast`` is MuJoCo's
  recommended default, ``Euler`` gives the same numbers here and ``RK4`` is 1.7× slower for
  no gain that matters (it cannot help the contacts). Open loop, the speeds agree with the ideal
  wheel model to 4e-4 of their peak, the positions to 1.3 mm over 5 s.
- wheel contacts: a sphere of radius ``r`` with ``priority = 1`` over the floor, so its own
  parameters hold: friction ``3`` (high, so that the wheels roll as the model assumes: see
  ``DEFAULT_WHEEL_FRICTION``), ``condim = 3`` (sliding friction
  only), the elliptic cone, ``solref = (2 timesteps, 1)``, the stiffest MuJoCo allows, and
  ``solimp = (0.95, 0.99, 0.001)``. The stiffness matters twice. MuJoCo's constraints hold a
  contact at the acceleration level without the ``J̇ q̇`` term, so a rolling wheel that turns
  (whose contact point has a sideways acceleration ``ω v``) drifts sideways at ``ω v`` divided by
  the stabilisation rate ``2 / timeconst``: 0.7 mm/s at 0.7 m/s² here, 4 mm/s with the default
  time constant mixed with the floor's. And the wheels sink about 1 µm into the floor, not the 0.1 mm of
  MuJoCo's default contact, which would shorten the rolling radius.
- ``noslip_iterations = 10``: MuJoCo's friction is soft (a regularised force, which creeps under
  any traction); the no-slip pass solves the friction forces again without that softness while
  they stay within the cone. Here it removes the last few 1e-5 m/s of creep; without it the
  numbers are within 10 % of the same.
- the robots start with the wheels ``INITIAL_SINK = 1 µm`` into the floor, about where their weight
  presses them: at zero depth MuJoCo has no contact yet and the first step's torque spins the
  wheels free (a 4 cm/s kick).
- the caster: ``condim = 1`` (frictionless: it carries load and never drags; Fukao's model has
  no caster), ``priority = 1``, the wheels' stiffness.

Everything here but the model itself is plain NumPy; MuJoCo is imported only when a function
needs it, so ``import leaderfollower.robot.mujoco_model`` works without it and the functions that
need it raise :class:`leaderfollower.errors.MissingDependency` with the line to install it.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from leaderfollower.core.physical import PhysicalParameters, velocity_map, wheel_speeds
from leaderfollower.errors import InputError, MissingDependency

DEFAULT_TIMESTEP = 1e-3
"""Seconds per MuJoCo step: ten steps per sample of a 100 Hz robot loop."""
DEFAULT_WHEEL_FRICTION = 3.0
"""Sliding friction coefficient of the wheels on the floor: high, so the wheels roll as the model
assumes. Measured with the paper's platform (32 kg, caster 1.2 m ahead, about 120 N on each wheel)
in the paper's PE chain at a 20 N m torque limit (``mujoco-pe-dynamic``): 20 N m asks 133 N of
traction of a wheel, and R4's fast transient (3.6 m/s while turning and braking) slips at 1.5
(rolling violation 3.6 m/s) and 2 (0.3 m/s), not at 3 (6.5 mm/s); rubber on concrete is about 1."""
DEFAULT_NOSLIP_ITERATIONS = 10
"""Iterations of MuJoCo's no-slip pass, which removes the creep of its soft friction."""
INTEGRATOR = "implicitfast"
CONE = "elliptic"
CONTACT_TIMECONST_STEPS = 2.0
"""The wheel contacts' time constant in steps: 2, the stiffest that MuJoCo lets a contact be."""
WHEEL_SOLIMP = (0.95, 0.99, 0.001)
ROLLING_TOLERANCE = 0.01
"""m/s: a :func:`rolling_violation` above this is slip. The model's own sideways drift is about
``ω v × timestep`` (0.7 mm/s at the 0.7 m/s² of the open-loop test), so this holds for sideways
accelerations below 10 m/s², about 1 g, more than a wheel with a friction coefficient below 1 can
take anyway."""
# Contact bits: a robot's tyres and casters touch the floor and nothing else, so robots pass through
# one another. The formation controller has no collision avoidance and the model's robots are points:
# in the paper's PE chain R1 and R3 pass 2.5 cm apart, centre to centre.
ROBOT_CONTYPE, ROBOT_CONAFFINITY = "2", "1"
FLOOR_CONTYPE, FLOOR_CONAFFINITY = "1", "2"
INITIAL_SINK = 1e-6
"""Metres the wheels start below the floor's surface: about where their weight presses them, so the
contacts hold from the first step (at zero depth MuJoCo has no contact yet and a torque spins the
wheels free)."""
CASTER_GUARD_GAP = 0.005
"""Metres between the floor and the guard caster on the other side of the axle."""


class RobotSpec(NamedTuple):
    """One robot of the world: its name, physical parameters and initial pose (m, m, rad)."""

    name: str
    physical: PhysicalParameters
    x: float
    y: float
    theta: float


class RobotHandles(NamedTuple):
    """Where one robot lives in a compiled model: addresses in ``qpos``/``qvel`` and actuator ids."""

    name: str
    qpos: int  # the free joint's 7 entries: position (3), orientation quaternion (w, x, y, z)
    qvel: int  # the free joint's 6 entries: linear velocity (world frame), angular velocity (body frame)
    right_qvel: int  # the right wheel's hinge speed ω_R
    left_qvel: int  # the left wheel's hinge speed ω_L
    right_actuator: int
    left_actuator: int


class WheelState(NamedTuple):
    """What MuJoCo says one robot does: pose, wheel speeds and the platform's actual velocities.

    ``v_body``, ``lateral_body`` are the velocity of the axle's middle along the platform's x and y
    axes (m/s), ``omega_body`` the platform's yaw rate (rad/s): measured from the free joint, not
    from the wheels, so that they show a slip that the wheel speeds hide.
    """

    x: float
    y: float
    theta: float  # yaw of the platform, in (-π, π]
    omega_right: float  # hinge speeds, rad/s
    omega_left: float
    v_body: float
    lateral_body: float
    omega_body: float

    def wheel_velocities(self, physical: PhysicalParameters) -> tuple[float, float]:
        """``(v, ω) = T (ω_R, ω_L)``: the body velocities the wheels report when they roll."""
        return body_velocities(physical, self.omega_right, self.omega_left)


def body_velocities(physical: PhysicalParameters, omega_right: float, omega_left: float) -> tuple[float, float]:
    """``(v, ω) = T (ω_R, ω_L)`` of :func:`leaderfollower.core.physical.velocity_map`."""
    t = velocity_map(physical.wheel_radius, physical.half_axle)
    return float(t[0, 0] * omega_right + t[0, 1] * omega_left), float(t[1, 0] * omega_right + t[1, 1] * omega_left)


def load_mujoco() -> Any:
    """The ``mujoco`` module, or a one-line error saying how to install it. Rendering is headless
    (``MUJOCO_GL=egl``) unless the environment chose otherwise before MuJoCo was first imported."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        import mujoco
    except ImportError:
        raise MissingDependency("MuJoCo is not installed: pip install 'leaderfollower[mujoco]'") from None
    return mujoco


def _numbers(*values: float) -> str:
    return " ".join(f"{float(value):.17g}" for value in values)


def _check(spec: RobotSpec) -> None:
    """Reject what no rigid body can be (MuJoCo would reject it with a less helpful message)."""
    p = spec.physical
    where = f"robot {spec.name}"
    positive = ("platform_mass", "wheel_mass", "wheel_radius", "half_axle", "platform_inertia")
    for field in (*positive, "wheel_inertia", "motor_inertia"):
        value = getattr(p, field)
        if not (math.isfinite(value) and value > 0):
            raise InputError(f"{where}: physical.{field}: expected a positive number, got {value}")
    if not math.isfinite(p.com_offset):
        raise InputError(f"{where}: physical.com_offset: expected a finite number, got {p.com_offset}")
    if p.wheel_inertia > 2.0 * p.motor_inertia:
        raise InputError(
            f"{where}: physical.wheel_inertia {p.wheel_inertia} exceeds 2 × motor_inertia {p.motor_inertia}: "
            "no rigid wheel has an axle inertia above the sum of its two diameter inertias"
        )
    for field in ("x", "y", "theta"):
        if not math.isfinite(getattr(spec, field)):
            raise InputError(f"{where}: initial {field}: expected a finite number, got {getattr(spec, field)}")


def caster_offset(physical: PhysicalParameters) -> float:
    """The caster's distance ahead of the axle (negative: behind): ``4 d``, at least ``b / 2``, on the side of the
    centre of mass, so the centre of mass lies between the axle and the caster and the wheels carry
    three quarters of the platform's weight. (At ``2 d`` the caster took half, and braking at 20 N m
    per wheel shifted so much more onto it that a wheel of the paper's platform lost contact.)"""
    d, b = physical.com_offset, physical.half_axle
    reach = max(4.0 * abs(d), 0.5 * b)
    return reach if d >= 0 else -reach


def _robot_body(
    worldbody: ET.Element,
    spec: RobotSpec,
    torque_limit: float | None,
    wheel_friction: float,
    timestep: float,
    actuators: ET.Element,
) -> None:
    p = spec.physical
    r, b, d = p.wheel_radius, p.half_axle, p.com_offset
    name = spec.name
    half = 0.5 * spec.theta
    platform = ET.SubElement(
        worldbody,
        "body",
        name=name,
        pos=_numbers(spec.x, spec.y, r - INITIAL_SINK),
        quat=_numbers(math.cos(half), 0.0, 0.0, math.sin(half)),
    )
    ET.SubElement(platform, "freejoint", name=f"{name}_free")
    ET.SubElement(
        platform,
        "inertial",
        pos=_numbers(d, 0.0, 0.0),
        mass=_numbers(p.platform_mass),
        diaginertia=_numbers(0.75 * p.platform_inertia, 0.75 * p.platform_inertia, p.platform_inertia),
    )
    # The platform drawn as a thin box between the wheels, the caster and a nose marker (no contacts).
    caster_x = caster_offset(p)
    front, back = max(caster_x, 0.6 * b), min(caster_x, -0.6 * b)
    ET.SubElement(
        platform,
        "geom",
        name=f"{name}_deck",
        type="box",
        size=_numbers(0.5 * (front - back), 0.8 * b, 0.1 * r),
        pos=_numbers(0.5 * (front + back), 0.0, 0.2 * r),
        material="deck",
        contype="0",
        conaffinity="0",
        mass="0",
    )
    ET.SubElement(
        platform,
        "geom",
        name=f"{name}_nose",
        type="sphere",
        size=_numbers(0.25 * r),
        pos=_numbers(front, 0.0, 0.35 * r),
        material="nose",
        contype="0",
        conaffinity="0",
        mass="0",
    )
    caster_radius = 0.5 * r
    for label, x, gap in (("caster", caster_x, 0.0), ("guard", -math.copysign(0.6 * b, caster_x), CASTER_GUARD_GAP)):
        ET.SubElement(
            platform,
            "geom",
            name=f"{name}_{label}",
            type="sphere",
            size=_numbers(caster_radius),
            pos=_numbers(x, 0.0, -(r - caster_radius) + gap),
            condim="1",
            priority="1",
            friction="0 0 0",
            contype=ROBOT_CONTYPE,
            conaffinity=ROBOT_CONAFFINITY,
            solref=_numbers(CONTACT_TIMECONST_STEPS * timestep, 1.0),
            solimp=_numbers(*WHEEL_SOLIMP),
            material="caster",
            mass="0",
        )
    for side, y in (("right", -b), ("left", b)):
        wheel = ET.SubElement(platform, "body", name=f"{name}_{side}_wheel", pos=_numbers(0.0, y, 0.0))
        ET.SubElement(
            wheel,
            "joint",
            name=f"{name}_{side}_wheel",
            type="hinge",
            axis="0 1 0",
            damping="0",
            armature="0",
            frictionloss="0",
        )
        ET.SubElement(
            wheel,
            "inertial",
            pos="0 0 0",
            mass=_numbers(p.wheel_mass),
            diaginertia=_numbers(p.motor_inertia, p.wheel_inertia, p.motor_inertia),
        )
        ET.SubElement(
            wheel,
            "geom",
            name=f"{name}_{side}_tyre",
            type="sphere",
            size=_numbers(r),
            condim="3",
            friction=_numbers(wheel_friction, 0.0, 0.0),
            contype=ROBOT_CONTYPE,
            conaffinity=ROBOT_CONAFFINITY,
            solref=_numbers(CONTACT_TIMECONST_STEPS * timestep, 1.0),
            priority="1",
            solimp=_numbers(*WHEEL_SOLIMP),
            group="3",
            mass="0",
            rgba="0 0 0 0",
        )
        ET.SubElement(
            wheel,
            "geom",
            name=f"{name}_{side}_rim",
            type="cylinder",
            size=_numbers(r, 0.15 * r),
            zaxis="0 1 0",
            material="wheel",
            contype="0",
            conaffinity="0",
            mass="0",
        )
        motor = ET.SubElement(actuators, "motor", name=f"{name}_{side}", joint=f"{name}_{side}_wheel", gear="1")
        if torque_limit is not None:
            motor.set("ctrllimited", "true")
            motor.set("ctrlrange", _numbers(-torque_limit, torque_limit))
        else:
            motor.set("ctrllimited", "false")


def world_mjcf(
    robots: Sequence[RobotSpec],
    *,
    timestep: float = DEFAULT_TIMESTEP,
    torque_limit: float | None = None,
    wheel_friction: float = DEFAULT_WHEEL_FRICTION,
    noslip_iterations: int = DEFAULT_NOSLIP_ITERATIONS,
) -> str:
    """The MJCF text of one world holding ``robots`` on a plane (the settings: the module's docstring).

    ``torque_limit`` (N m) becomes each wheel motor's ``ctrlrange``; ``wheel_friction`` the wheels'
    sliding friction coefficient (lower it to make them slip). The camera ``overview`` looks down on
    the whole formation and follows its centre of mass; ``top`` is fixed above the initial poses.
    """
    if not robots:
        raise InputError("mujoco: expected at least one robot")
    names = [spec.name for spec in robots]
    if len(set(names)) != len(names):
        raise InputError(f"mujoco: robot names must be distinct, got {names}")
    if not (math.isfinite(timestep) and timestep > 0):
        raise InputError(f"mujoco: timestep: expected a positive number of seconds, got {timestep}")
    if torque_limit is not None and not (math.isfinite(torque_limit) and torque_limit > 0):
        raise InputError(f"mujoco: torque_limit: expected a positive number of N m, got {torque_limit}")
    if not (math.isfinite(wheel_friction) and wheel_friction >= 0):
        raise InputError(f"mujoco: wheel_friction: expected a number >= 0, got {wheel_friction}")
    if int(noslip_iterations) != noslip_iterations or noslip_iterations < 0:
        raise InputError(f"mujoco: noslip_iterations: expected a whole number >= 0, got {noslip_iterations}")
    for spec in robots:
        _check(spec)

    root = ET.Element("mujoco", model="leaderfollower")
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    ET.SubElement(
        root,
        "option",
        timestep=_numbers(timestep),
        integrator=INTEGRATOR,
        cone=CONE,
        noslip_iterations=str(int(noslip_iterations)),
        gravity="0 0 -9.81",
    )
    visual = ET.SubElement(root, "visual")
    ET.SubElement(visual, "global", offwidth="1280", offheight="720")
    ET.SubElement(visual, "headlight", ambient="0.3 0.3 0.3", diffuse="0.4 0.4 0.4", specular="0.1 0.1 0.1")
    asset = ET.SubElement(root, "asset")
    ET.SubElement(
        asset,
        "texture",
        name="floor",
        type="2d",
        builtin="checker",
        rgb1="0.62 0.63 0.62",
        rgb2="0.52 0.53 0.52",
        width="256",
        height="256",
    )
    ET.SubElement(asset, "material", name="floor", texture="floor", texrepeat="1 1", texuniform="true")
    ET.SubElement(asset, "material", name="deck", rgba="0.20 0.40 0.70 1")
    ET.SubElement(asset, "material", name="nose", rgba="0.90 0.40 0.10 1")
    ET.SubElement(asset, "material", name="wheel", rgba="0.15 0.15 0.15 1")
    ET.SubElement(asset, "material", name="caster", rgba="0.6 0.6 0.6 1")
    worldbody = ET.SubElement(root, "worldbody")
    xs = np.array([spec.x for spec in robots])
    ys = np.array([spec.y for spec in robots])
    reach = max(float(np.ptp(xs)), float(np.ptp(ys)), 2.0) + 4.0 * max(s.physical.half_axle for s in robots)
    height = 1.2 * reach  # a 60-90 degree field of view sees about the height across
    cx, cy = float(xs.mean()), float(ys.mean())
    ET.SubElement(
        worldbody,
        "light",
        name="sun",
        directional="true",
        pos=_numbers(cx, cy, height),
        dir="0.3 0.2 -1",
        diffuse="0.5 0.5 0.5",
        castshadow="false",
    )
    ET.SubElement(
        worldbody,
        "geom",
        name="floor",
        type="plane",
        size="0 0 1",
        material="floor",
        friction="0 0 0",
        condim="3",
        contype=FLOOR_CONTYPE,
        conaffinity=FLOOR_CONAFFINITY,
    )
    # MuJoCo takes the larger of two geoms' friction coefficients: the floor asks for none, so the
    # wheels' own coefficient is the one that counts.
    ET.SubElement(
        worldbody,
        "camera",
        name="overview",
        mode="trackcom",
        pos=_numbers(cx, cy - 0.5 * height, height),
        xyaxes="1 0 0 0 0.894427191 0.447213595",
        fovy="60",
    )
    ET.SubElement(worldbody, "camera", name="top", mode="fixed", pos=_numbers(cx, cy, height), fovy="60")
    actuators = ET.Element("actuator")
    contact = ET.Element("contact")
    for spec in robots:
        _robot_body(worldbody, spec, torque_limit, wheel_friction, timestep, actuators)
        # a robot's two wheels never touch each other (they would, as spheres, were r > b)
        ET.SubElement(contact, "exclude", body1=f"{spec.name}_right_wheel", body2=f"{spec.name}_left_wheel")
    root.append(contact)
    root.append(actuators)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")


def _id(mujoco: Any, model: Any, kind: Any, name: str) -> int:
    index = mujoco.mj_name2id(model, kind, name)
    if index < 0:
        raise InputError(f"mujoco: the model has no {name!r} (expected a world from world_mjcf)")
    return int(index)


def handles(model: Any, names: Sequence[str]) -> list[RobotHandles]:
    """The :class:`RobotHandles` of the robots ``names`` in a model compiled from :func:`world_mjcf`."""
    mujoco = load_mujoco()
    found = []
    for name in names:
        free = _id(mujoco, model, mujoco.mjtObj.mjOBJ_JOINT, f"{name}_free")
        right = _id(mujoco, model, mujoco.mjtObj.mjOBJ_JOINT, f"{name}_right_wheel")
        left = _id(mujoco, model, mujoco.mjtObj.mjOBJ_JOINT, f"{name}_left_wheel")
        found.append(
            RobotHandles(
                name=name,
                qpos=int(model.jnt_qposadr[free]),
                qvel=int(model.jnt_dofadr[free]),
                right_qvel=int(model.jnt_dofadr[right]),
                left_qvel=int(model.jnt_dofadr[left]),
                right_actuator=_id(mujoco, model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{name}_right"),
                left_actuator=_id(mujoco, model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{name}_left"),
            )
        )
    return found


def _rotation(quaternion: np.ndarray) -> np.ndarray:
    """The rotation matrix (body to world) of a unit quaternion ``(w, x, y, z)``."""
    w, x, y, z = quaternion / np.linalg.norm(quaternion)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def read_robot(model: Any, data: Any, handle: RobotHandles, physical: PhysicalParameters) -> WheelState:
    """One robot's :class:`WheelState` from MuJoCo's state (``qpos``, ``qvel``; no computation needed).

    ``θ`` is the heading of the platform's x axis in the floor plane; ``v_body``, ``lateral_body``
    are the world velocity of the free joint (the axle's middle) along the platform's x and y
    axes, ``omega_body`` the platform's angular velocity about its own z axis. ``model`` and
    ``physical`` are not needed for the reading itself and are taken for symmetry with the
    other functions.
    """
    del model, physical
    position = data.qpos[handle.qpos : handle.qpos + 3]
    rotation = _rotation(np.asarray(data.qpos[handle.qpos + 3 : handle.qpos + 7], dtype=float))
    linear = rotation.T @ np.asarray(data.qvel[handle.qvel : handle.qvel + 3], dtype=float)
    angular = data.qvel[handle.qvel + 3 : handle.qvel + 6]
    return WheelState(
        x=float(position[0]),
        y=float(position[1]),
        theta=math.atan2(rotation[1, 0], rotation[0, 0]),
        omega_right=float(data.qvel[handle.right_qvel]),
        omega_left=float(data.qvel[handle.left_qvel]),
        v_body=float(linear[0]),
        lateral_body=float(linear[1]),
        omega_body=float(angular[2]),
    )


def set_velocity(
    model: Any, data: Any, handle: RobotHandles, physical: PhysicalParameters, v: float, omega: float
) -> None:
    """Start one robot rolling at ``(v, ω)``: the free joint's velocity along its heading and about
    the vertical, the wheels' hinge speeds ``T⁻¹ (v, ω)`` (call ``mj_forward`` afterwards)."""
    theta = read_robot(model, data, handle, physical).theta
    data.qvel[handle.qvel : handle.qvel + 6] = (v * math.cos(theta), v * math.sin(theta), 0.0, 0.0, 0.0, omega)
    data.qvel[handle.right_qvel], data.qvel[handle.left_qvel] = wheel_speeds(
        physical.wheel_radius, physical.half_axle, v, omega
    )


def set_torques(data: Any, handle: RobotHandles, tau_right: float, tau_left: float) -> None:
    """Command the wheel torques (N m) of one robot until the next call; MuJoCo clips them to the
    ``ctrlrange`` of a world built with a torque limit."""
    data.ctrl[handle.right_actuator] = tau_right
    data.ctrl[handle.left_actuator] = tau_left


def rolling_violation(state: WheelState, physical: PhysicalParameters) -> float:
    """How far the measured motion breaks rolling without slipping, in m/s.

    ``max(|v_body - v_wheels|, |lateral_body|, b |ω_body - ω_wheels|)`` with ``(v_wheels,
    ω_wheels) = T (ω_R, ω_L)``: the forward slip of the axle's middle, its sideways slip, and the
    difference in yaw rate as a speed at the wheels. All three are zero when both wheels roll
    (their contact points at rest on the floor); a wheel that spins or skids shows as the speed
    of its contact point, at most twice over.
    """
    v_wheels, omega_wheels = state.wheel_velocities(physical)
    return max(
        abs(state.v_body - v_wheels),
        abs(state.lateral_body),
        physical.half_axle * abs(state.omega_body - omega_wheels),
    )


def rolling_jacobian(model: Any, data: Any, handle: RobotHandles, physical: PhysicalParameters) -> np.ndarray:
    """``J`` (nv × 2): the generalised velocities of one robot rolling at wheel speeds ``(ω_R, ω_L)``.

    Rolling moves the axle's middle at ``v`` along the platform's x axis and turns the platform at
    ``ω`` about its z axis, ``(v, ω) = T (ω_R, ω_L)``; the free joint's linear velocity is in the
    world frame, its angular velocity in the body frame; the hinges turn at ``ω_R``, ``ω_L``.
    """
    t = velocity_map(physical.wheel_radius, physical.half_axle)
    rotation = _rotation(np.asarray(data.qpos[handle.qpos + 3 : handle.qpos + 7], dtype=float))
    jacobian = np.zeros((model.nv, 2))
    jacobian[handle.qvel : handle.qvel + 3, :] = np.outer(rotation[:, 0], t[0])
    jacobian[handle.qvel + 5, :] = t[1]
    jacobian[handle.right_qvel, 0] = 1.0
    jacobian[handle.left_qvel, 1] = 1.0
    return jacobian


def reduced_mass_matrix(model: Any, data: Any, handle: RobotHandles, physical: PhysicalParameters) -> np.ndarray:
    """``Jᵀ M J`` (2 × 2): MuJoCo's mass matrix (``mj_fullM``) seen by the two wheel speeds.

    ``J`` is :func:`rolling_jacobian`; the kinetic energy of the rolling robot is
    ``½ η_wᵀ Jᵀ M J η_w``, so this is the wheel-coordinate ``M`` of eq (3) that MuJoCo's model
    carries, to compare with :func:`leaderfollower.core.physical.model_parameters`. Runs
    ``mj_forward`` first, so that ``data.qM`` belongs to the current ``qpos`` (the state is not
    changed).
    """
    mujoco = load_mujoco()
    mujoco.mj_forward(model, data)
    full = np.zeros((model.nv, model.nv))
    if hasattr(data, "qM"):  # MuJoCo 3: mj_fullM(m, dst, M)
        mujoco.mj_fullM(model, full, data.qM)
    else:  # MuJoCo 4: mj_fullM(m, d, dst)
        mujoco.mj_fullM(model, data, full)
    jacobian = rolling_jacobian(model, data, handle, physical)
    return jacobian.T @ full @ jacobian
