"""The kinematic robot (the paper's followers): ``[v, omega]`` commands are the velocities."""

from __future__ import annotations

import math

import numpy as np

import wmrf_env._compiled as _compiled
from wmrf_env.dynamics import POSE, VEL, XV, Method, step_kinematics
from wmrf_env.robots import _kernels
from wmrf_env.robots.base import ActionScale, RobotModel, RobotStep, StepContext


def kinematic_substeps(
    pose: np.ndarray,
    vel: np.ndarray,
    dt: float,
    d,
    *,
    substeps: int = 1,
    method: Method = "rk4",
    compiled: bool = True,
) -> np.ndarray:
    """:func:`wmrf_env.dynamics.step_kinematics` (eq. (2), ``[v, omega]`` held over ``dt``).

    With ``compiled`` (and the kernels enabled) RK4 runs in
    :func:`~wmrf_env.robots._kernels.kinematic_kernel`: the same arithmetic, one call for
    every robot of the batch; ``step_kinematics`` is the numpy reference.
    """
    if not (compiled and _compiled.ENABLED and method == "rk4"):
        return step_kinematics(pose, vel, dt, d, substeps=substeps, method=method)
    pose = np.asarray(pose, dtype=float)
    vel = np.asarray(vel, dtype=float)
    shape = pose.shape[:-1]
    if vel.shape[:-1] == shape and np.ndim(d) == 0:  # the usual case: one shape, one d
        out = np.array(pose, order="C")
        v = np.ascontiguousarray(vel)
        dd = np.full(shape, d, dtype=float)
    else:
        shape = np.broadcast_shapes(shape, vel.shape[:-1], np.shape(d))
        out = np.array(np.broadcast_to(pose, shape + (3,)), dtype=float, order="C")
        v = np.array(np.broadcast_to(vel, shape + (2,)), dtype=float, order="C")
        dd = np.array(np.broadcast_to(d, shape), dtype=float, order="C")
    M = math.prod(shape)
    _kernels.kinematic_kernel(
        out.reshape(M, 3), v.reshape(M, 2), float(dt), dd.reshape(M), int(substeps)
    )
    return out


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
        d, shape = ctx.plant.d, robot.shape[:-1]
        if (
            _compiled.ENABLED
            and command.shape == shape + (2,)
            and (type(d) is float or np.shape(d) == shape)
        ):  # the lines below in one kernel call
            new = np.array(robot, dtype=float, order="C")
            M = math.prod(shape)
            _kernels.kinematic_robot_kernel(
                new.reshape(M, 6),
                np.ascontiguousarray(command, dtype=float).reshape(M, 2),
                float(dt),
                np.full(M, d) if type(d) is float else np.ascontiguousarray(d, float).reshape(M),
                int(self.settings.kinematic_substeps),
            )
            z = np.zeros(shape + (2,))
            return RobotStep(new, aux, z, z)
        new = robot.copy()
        new[..., POSE] = kinematic_substeps(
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
