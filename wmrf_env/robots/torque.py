"""The torque-level robot: ``[u1, u2]`` commands drive the dynamics (2)+(22) directly."""

from __future__ import annotations

import math

import numpy as np

import wmrf_env._compiled as _compiled
from wmrf_env.disturbances import Disturbance
from wmrf_env.dynamics import VEL, step_robot
from wmrf_env.robots import _kernels
from wmrf_env.robots.base import ActionScale, Plant, RobotModel, RobotStep, StepContext
from wmrf_env.robots.velocity_loop import (
    CompiledDisturbance,
    compile_disturbance,
    fill_columns,
    hold_pars,
    packed_disturbance,
    scale_and_friction_columns,
)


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

    Returns the new state and the mean disturbance over the substeps. With the kernels
    enabled and a disturbance that :func:`~wmrf_env.robots.velocity_loop.compile_disturbance`
    accepts, :func:`~wmrf_env.robots._kernels.torque_hold_kernel` runs the same arithmetic
    for the whole batch; the loop below stays the reference.
    """
    state = np.asarray(state, dtype=float)
    if (
        _compiled.ENABLED
        and np.shape(u) == state.shape[:-1] + (2,)
        and math.isfinite(state.sum())
        and (parts := compile_disturbance(dist)) is not None
    ):
        return _compiled_hold(state, u, t, dt, substeps, plant, parts)
    h = dt / substeps
    Fsum = np.zeros_like(u)
    for j in range(substeps):
        F = dist(t + j * h, state[..., VEL])
        Fsum += F
        state = step_robot(state, u, F, h, plant)
    return state, Fsum / substeps


def _compiled_hold(state, u, t, dt, substeps, plant, parts: CompiledDisturbance):
    """:func:`hold_torque` by the kernel (``u`` has the batch shape of ``state``)."""
    batch = state.shape[:-1]
    B = math.prod(batch)
    h = dt / substeps
    st = np.array(state, order="C").reshape(B, 6)
    inp = np.empty((B, 12))
    fill_columns(inp, batch, u, 0, 2)
    fill_columns(inp, batch, plant.d, 2, 1)
    fill_columns(inp, batch, plant.inertia_diag, 3, 2)
    fill_columns(inp, batch, t, 5, 1)
    scale_and_friction_columns(inp, batch, parts, 7)

    def time_only() -> np.ndarray:  # called only for a time-only class (parts.time)
        assert parts.time is not None
        times = np.asarray(t, dtype=float)
        times = np.broadcast_to(times, batch)  # a shared time: one per robot, as the loop's
        tau = (np.arange(substeps) * h).reshape((substeps,) + (1,) * len(batch))
        return parts.time(
            times + tau, np.broadcast_to(state[..., VEL], (substeps,) + state[..., VEL].shape)
        )

    F_time, leaves, tp, mode = packed_disturbance(parts, batch, substeps, time_only)
    fpars, ipars = hold_pars(h, substeps, parts, mode)
    F_mean = np.empty((B, 2))
    _kernels.torque_hold_kernel(st, inp, fpars, ipars, F_time, leaves, tp, F_mean)
    return st.reshape(batch + (6,)), F_mean.reshape(batch + (2,))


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
        hi = np.asarray(self.settings.u_max, dtype=float)
        u = command if ctx.torque_offset is None else command + ctx.torque_offset
        u = np.minimum(np.maximum(u, -hi), hi)  # np.clip's values (NaN passes), fewer layers
        substeps = self.settings.physics_substeps
        new, F = hold_torque(robot, u, ctx.t, ctx.dt, substeps, ctx.plant, ctx.disturbance)
        return RobotStep(new, aux, u, F)
