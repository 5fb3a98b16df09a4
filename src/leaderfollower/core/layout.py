"""Names of the parts of the state vector, in one place; every index is derived from here.

The state is ``[x_r, y_r, θ_r]`` of the reference vehicle followed by one block per robot, in the
scenario's robot order. A block holds only what the controller makes a state:

- kinematic: ``x, y, theta, rho`` (η = η* is algebraic),
- dynamic:   ``x, y, theta, v, omega, rho``,
- adaptive:  ``x, y, theta, v, omega, rho, m1_hat, m2_hat, c_hat``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

REFERENCE_FIELDS = ("x_r", "y_r", "theta_r")
REFERENCE_SIZE = len(REFERENCE_FIELDS)

KINEMATIC, DYNAMIC, ADAPTIVE = 0, 1, 2
CONTROLLER_CODES = {"kinematic": KINEMATIC, "dynamic": DYNAMIC, "adaptive": ADAPTIVE}

# What drives a robot's weight ρ in (11): ρ̇ = -F(η) ρ with η its leader's actual velocity (the
# paper), the reference's velocity forwarded down the tree, or the smaller F of the two.
RHO_LEADER, RHO_FORWARDED, RHO_MINIMUM = 0, 1, 2
RHO_MODE_CODES = {"leader": RHO_LEADER, "forwarded": RHO_FORWARDED, "minimum": RHO_MINIMUM}

ROBOT_FIELDS = {
    KINEMATIC: ("x", "y", "theta", "rho"),
    DYNAMIC: ("x", "y", "theta", "v", "omega", "rho"),
    ADAPTIVE: ("x", "y", "theta", "v", "omega", "rho", "m1_hat", "m2_hat", "c_hat"),
}

# Offsets inside a robot's block, derived from the names above, for the compiled code (Numba
# freezes these constants). The dynamic block is the adaptive one without the estimates.
assert ROBOT_FIELDS[ADAPTIVE][: len(ROBOT_FIELDS[DYNAMIC])] == ROBOT_FIELDS[DYNAMIC]
X, Y, THETA, V, OMEGA, RHO = (ROBOT_FIELDS[ADAPTIVE].index(name) for name in ("x", "y", "theta", "v", "omega", "rho"))
RHO_KINEMATIC = ROBOT_FIELDS[KINEMATIC].index("rho")
THETA_HAT = ROBOT_FIELDS[ADAPTIVE].index("m1_hat")  # then m2_hat, c_hat
STRIDE = tuple(len(ROBOT_FIELDS[code]) for code in (KINEMATIC, DYNAMIC, ADAPTIVE))  # block size by controller

# The plant of the sampled-data loop: the reference's pose, then x, y, θ, v, ω of every robot
# (the controllers' ρ and Θ̂ change only at samples and are not part of it).
PLANT_FIELDS = ("x", "y", "theta", "v", "omega")
PLANT_STRIDE = len(PLANT_FIELDS)


@dataclass(frozen=True)
class StateLayout:
    """Where each named quantity of each robot lives in the state vector."""

    controller: int
    robots: int

    @property
    def fields(self) -> tuple[str, ...]:
        return ROBOT_FIELDS[self.controller]

    @property
    def stride(self) -> int:
        return STRIDE[self.controller]

    @property
    def size(self) -> int:
        return REFERENCE_SIZE + self.robots * self.stride

    def has(self, name: str) -> bool:
        return name in self.fields

    def robot_of(self, index: int) -> int:
        """The robot whose block holds state component ``index`` (-1: the reference)."""
        return -1 if index < REFERENCE_SIZE else (index - REFERENCE_SIZE) // self.stride

    def blocks(self, states: np.ndarray) -> np.ndarray:
        """View states of shape (..., size) as robot blocks of shape (..., robots, stride)."""
        return states[..., REFERENCE_SIZE:].reshape(*states.shape[:-1], self.robots, self.stride)

    def get(self, states: np.ndarray, name: str) -> np.ndarray:
        """One named quantity of every robot, shape (..., robots)."""
        return self.blocks(states)[..., self.fields.index(name)]

    def get_estimates(self, states: np.ndarray) -> np.ndarray:
        """``Θ̂ = [m̂1, m̂2, ĉ]`` of every robot, shape (..., robots, 3) (adaptive only)."""
        return self.blocks(states)[..., THETA_HAT : THETA_HAT + 3]
