"""The kinematic robot (the paper's followers): ``[v, omega]`` commands are the velocities."""

from __future__ import annotations

import numpy as np

from wmrf_env.dynamics import POSE, VEL, XV, step_kinematics
from wmrf_env.robots.base import ActionScale, RobotModel, RobotStep, StepContext


class KinematicRobot(RobotModel):
    """Eq. (2) with the commanded ``[v, omega]`` held over the step (RK4 substeps).

    The state's velocity columns store the command; there is no force input, so friction
    does not act on it.
    """

    name = "kinematic"
    command = "velocity"
    inner_loop = False
    force_input = False

    @property
    def scale(self) -> ActionScale:
        s = self.settings
        return ActionScale([s.v_range[0], s.w_range[0]], [s.v_range[1], s.w_range[1]])

    def step(
        self, robot: np.ndarray, aux: tuple, command: np.ndarray, ctx: StepContext
    ) -> RobotStep:
        if ctx.torque_offset is not None:
            raise ValueError("a kinematic robot has no torque input for a torque offset")
        dt = ctx.dt
        new = robot.copy()
        new[..., POSE] = step_kinematics(
            robot[..., POSE],
            command,
            dt,
            ctx.plant.d,
            substeps=self.settings.kinematic_substeps,
        )
        new[..., XV] += dt * command[..., 0]
        new[..., VEL] = command
        z = np.zeros_like(command)
        return RobotStep(new, aux, z, z)
