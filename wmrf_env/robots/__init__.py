"""Robot models: the floor between the physics and the engine.

Each model is an object the engine calls once per env step (see
:class:`~wmrf_env.robots.base.RobotModel`):

* :class:`KinematicRobot` (``"kinematic"``): eq. (2), velocity commands are the velocities;
* :class:`TorqueRobot` (``"torque"``): eqs. (2)+(22), torque commands;
* :class:`VelocityTrackedRobot` (``"velocity_tracked"``): the torque robot under the paper's
  ATSMC inner loop, eqs. (24)-(27), velocity commands.

:data:`ROBOT_MODELS` maps names to classes; adding a robot type is a new file here and one
entry in that table.
"""

from __future__ import annotations

from wmrf_env.robots.base import (
    ActionScale,
    NoAux,
    PlantArrays,
    RobotModel,
    RobotSettings,
    RobotStep,
    StepContext,
    plant_row,
)
from wmrf_env.robots.kinematic import KinematicRobot
from wmrf_env.robots.torque import TorqueRobot
from wmrf_env.robots.velocity_tracked import TrackerState, VelocityTrackedRobot

ROBOT_MODELS: dict[str, type[RobotModel]] = {
    cls.name: cls for cls in (KinematicRobot, TorqueRobot, VelocityTrackedRobot)
}


def make_robot(name: str, settings: RobotSettings) -> RobotModel:
    """The robot model registered as ``name``, built from ``settings``."""
    if name not in ROBOT_MODELS:
        raise ValueError(f"robot model must be one of {tuple(ROBOT_MODELS)}, got {name!r}")
    return ROBOT_MODELS[name](settings)


__all__ = [
    "ROBOT_MODELS",
    "ActionScale",
    "KinematicRobot",
    "NoAux",
    "PlantArrays",
    "RobotModel",
    "RobotSettings",
    "RobotStep",
    "StepContext",
    "TorqueRobot",
    "TrackerState",
    "VelocityTrackedRobot",
    "make_robot",
    "plant_row",
]
