"""The formation graph: a spanning tree rooted at the virtual reference vehicle.

Each robot names exactly one leader, either another robot or the reference (Section III-B).
The tree is stored as arrays so that the vector field can walk it in topological order
(leaders before followers) at a cost linear in the number of robots.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

REFERENCE = "reference"
"""The name a robot gives as its leader to follow the virtual reference vehicle."""


class GraphError(ValueError):
    """A leader assignment that is not a spanning tree rooted at the reference.

    ``robot`` is the index of the robot whose ``leader`` entry is at fault.
    """

    def __init__(self, robot: int, message: str) -> None:
        self.robot = robot
        super().__init__(message)


@dataclass(frozen=True)
class FormationTree:
    """Robots' leaders as indices (``parents[i] == -1``: robot i follows the reference).

    ``order`` lists the robots so that every leader comes before its followers.
    """

    parents: np.ndarray
    order: np.ndarray

    @property
    def size(self) -> int:
        return int(self.parents.size)

    def depth(self) -> np.ndarray:
        """Number of edges from the reference to each robot (1 for a robot led by the reference)."""
        depth = np.zeros(self.size, dtype=np.int64)
        for i in self.order:
            parent = self.parents[i]
            depth[i] = 1 if parent < 0 else depth[parent] + 1
        return depth


def build_tree(names: Sequence[str], leaders: Sequence[str]) -> FormationTree:
    """Check that ``leaders`` make a spanning tree rooted at the reference and index it.

    Rejects unknown leaders, self-leaders and cycles (a set of robots that lead one another and
    is therefore not connected to the reference).
    """
    if len(names) != len(leaders):
        raise ValueError("names and leaders must have the same length")
    index = {name: i for i, name in enumerate(names)}
    parents = np.empty(len(names), dtype=np.int64)
    for i, (name, leader) in enumerate(zip(names, leaders, strict=True)):
        if leader == REFERENCE:
            parents[i] = -1
        elif leader == name:
            raise GraphError(i, f"robot '{name}' cannot be its own leader")
        elif leader not in index:
            known = ", ".join([REFERENCE, *names])
            raise GraphError(i, f"unknown leader '{leader}' (expected one of: {known})")
        else:
            parents[i] = index[leader]

    children: list[list[int]] = [[] for _ in names]
    roots = []
    for i, parent in enumerate(parents):
        if parent < 0:
            roots.append(i)
        else:
            children[parent].append(i)
    order: list[int] = []
    stack = list(reversed(roots))
    while stack:
        i = stack.pop()
        order.append(i)
        stack.extend(reversed(children[i]))
    if len(order) != len(names):
        reached = set(order)
        stranded = next(i for i in range(len(names)) if i not in reached)
        raise GraphError(
            stranded,
            f"robot '{names[stranded]}' is on a cycle of leaders that never reaches the reference",
        )
    return FormationTree(parents=parents, order=np.asarray(order, dtype=np.int64))
