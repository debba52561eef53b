"""The torque-level robot: ``[u1, u2]`` commands drive the dynamics (2)+(22) directly."""

from __future__ import annotations

import numpy as np

from wmrf_env.disturbances import Disturbance
from wmrf_env.dynamics import VEL, step_robot
from wmrf_env.robots.base import ActionScale, Plant, RobotModel, RobotStep, StepContext


def hold_torque(
    state: np.ndarray,
    u: np.ndarray,
    t: np.ndarray,
    dt: float,
    substeps: int,
    plant: Plant,
    dist: Disturbance,
) -> tuple[np.ndarray, np.ndarray]:
    """Torque held over ``dt``; the disturbance is sampled at each substep start.

    Returns the new state and the mean disturbance over the substeps.
    """
    h = dt / substeps
    Fsum = np.zeros_like(u)
    for j in range(substeps):
        F = dist(t + j * h, state[..., VEL])
        Fsum += F
        state = step_robot(state, u, F, h, plant)
    return state, Fsum / substeps


class TorqueRobot(RobotModel):
    """Torques held over the step, clipped at the actuator limit ``|u_i| <= u_max_i``."""

    name = "torque"
    command = "torque"
    inner_loop = False
    force_input = True

    @property
    def scale(self) -> ActionScale:
        um = np.asarray(self.settings.u_max)
        return ActionScale(-um, um)

    def step(
        self, robot: np.ndarray, aux: tuple, command: np.ndarray, ctx: StepContext
    ) -> RobotStep:
        um = self.settings.u_max
        u = command if ctx.torque_offset is None else command + ctx.torque_offset
        u = np.clip(u, -np.array(um), um)
        substeps = self.settings.physics_substeps
        new, F = hold_torque(robot, u, ctx.t, ctx.dt, substeps, ctx.plant, ctx.disturbance)
        return RobotStep(new, aux, u, F)
