"""The differential-drive platform behind the model (2)-(3): physical parameters to ``(m1, m2, c)``.

The paper's model comes from Fukao, Nakagawa and Adachi (IEEE TRA 16(5), 2000): a platform of mass
``m_c`` and yaw inertia ``I_c`` whose centre of mass lies ``d`` ahead of the wheel axle, two wheels
of radius ``r``, mass ``m_w``, spin inertia ``I_w`` and inertia about a diameter ``I_m``, a half
``b`` of the axle apart from its middle. With the wheel speeds ``η_w = (ω_R, ω_L)``,

- ``v = r (ω_R + ω_L) / 2`` and ``ω = r (ω_R - ω_L) / (2 b)``: ``(v, ω) = T η_w``;
- ``M η̇_w + C(ω) η_w = τ`` with ``M = [[m1, m2], [m2, m1]]``, ``C(ω) = [[0, c ω], [-c ω, 0]]`` and
  ``I = m_c d² + 2 m_w b² + I_c + 2 I_m``, ``m = m_c + 2 m_w``,
  ``m1 = r²/(4b²) (m b² + I) + I_w``, ``m2 = r²/(4b²) (m b² - I)``, ``c = r² m_c d / (2b)``.

Plain Python and NumPy only: the scenario layer derives ``(m1, m2, c)`` with it, and the MuJoCo
model is built from the same numbers (docs/model.md, "Wheel coordinates").
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

PHYSICAL_FIELDS = (
    "platform_mass",
    "wheel_mass",
    "wheel_radius",
    "half_axle",
    "com_offset",
    "platform_inertia",
    "wheel_inertia",
    "motor_inertia",
)
"""The keys of a robot's ``physical`` table, in SI units (kg, m, kg m²)."""


class PhysicalParameters(NamedTuple):
    """A differential-drive platform (Fukao et al. 2000), SI units."""

    platform_mass: float  # m_c, kg
    wheel_mass: float  # m_w, kg, each wheel with its motor rotor
    wheel_radius: float  # r, m
    half_axle: float  # b, m: from the middle of the axle to each wheel
    com_offset: float  # d, m: the platform's centre of mass ahead of the axle
    platform_inertia: float  # I_c, kg m²: the platform about the vertical through its centre of mass
    wheel_inertia: float  # I_w, kg m²: each wheel about its axle
    motor_inertia: float  # I_m, kg m²: each wheel about a diameter


def total_mass(physical: PhysicalParameters) -> float:
    """``m = m_c + 2 m_w``."""
    return physical.platform_mass + 2.0 * physical.wheel_mass


def yaw_inertia(physical: PhysicalParameters) -> float:
    """``I = m_c d² + 2 m_w b² + I_c + 2 I_m``: the whole robot about the vertical through the axle's middle."""
    p = physical
    return (
        p.platform_mass * p.com_offset**2
        + 2.0 * p.wheel_mass * p.half_axle**2
        + p.platform_inertia
        + 2.0 * p.motor_inertia
    )


def model_parameters(physical: PhysicalParameters) -> tuple[float, float, float]:
    """``(m1, m2, c)`` of eq (3) in wheel coordinates, by Fukao's formulas above."""
    p = physical
    r, b = p.wheel_radius, p.half_axle
    mass, inertia = total_mass(p), yaw_inertia(p)
    scale = r * r / (4.0 * b * b)
    m1 = scale * (mass * b * b + inertia) + p.wheel_inertia
    m2 = scale * (mass * b * b - inertia)
    c = r * r * p.platform_mass * p.com_offset / (2.0 * b)
    return m1, m2, c


def velocity_map(wheel_radius: float, half_axle: float) -> np.ndarray:
    """``T`` with ``(v, ω) = T (ω_R, ω_L)``: the body velocities of the wheel speeds."""
    r, b = wheel_radius, half_axle
    return np.array([[r / 2.0, r / 2.0], [r / (2.0 * b), -r / (2.0 * b)]])


def wheel_speeds(wheel_radius: float, half_axle: float, v: float, omega: float) -> tuple[float, float]:
    """``(ω_R, ω_L) = T⁻¹ (v, ω)``: the wheel speeds of a body velocity."""
    return (v + half_axle * omega) / wheel_radius, (v - half_axle * omega) / wheel_radius
