"""The controller as a real robot runs it: :class:`FormationController`, the object a robot's own
loop calls once per sample, and the messages it exchanges (:class:`RobotState`,
:class:`LeaderMessage`). It imports only ``core`` and ``signals``; the simulator's sampled-data
loop that runs the same law on a whole fleet is ``engine.sampled``."""

from leaderfollower.robot.controller import FormationController, LeaderMessage, RobotState

__all__ = ["FormationController", "LeaderMessage", "RobotState"]
