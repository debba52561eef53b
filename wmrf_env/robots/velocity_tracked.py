"""The velocity-tracked robot: a torque-level robot under the paper's ATSMC inner loop.

In velocity mode the ATSMC, eqs. (24)-(27), is part of the *plant*: the env's command is
``[v, omega]`` and every inner step (``inner_dt``, 1 ms) the loop computes the torque that
tracks it (:func:`wmrf_env.robots.velocity_loop.leader_period`, with the command ramped over
the step by eq. (20)).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from wmrf_env.dynamics import Z
from wmrf_env.robots.atsmc import ATSMC, ATSMCState
from wmrf_env.robots.base import (
    ActionScale,
    RobotModel,
    RobotSettings,
    RobotStep,
    StepContext,
)
from wmrf_env.robots.velocity_loop import LeaderLoopState, LogSink, inner_steps, leader_period


class TrackerState(NamedTuple):
    """What the inner loop carries between env steps (batch shape of the robots)."""

    E: np.ndarray  # (..., 2) integral of sig^gamma(e), eq. (24)
    F_hat: np.ndarray  # (..., 2) N, adaptive disturbance estimate, eq. (27)
    z_d: np.ndarray  # (..., 2) [x_v^d, theta^d] at the step start
    vd_prev: np.ndarray  # (..., 2) the previous command v^d(k-1)


class VelocityTrackedRobot(RobotModel):
    """``[v, omega]`` commands tracked by the ATSMC.

    The controller's model of ``D`` is the nominal plant. The applied torque is clipped at the
    actuator limit ``u_max`` (unless ``limit_tracked_torque`` is off: the v0 envs' behaviour);
    the ATSMC itself knows of a limit only through its own ``u_max`` (none by default), which
    drives its anti-windup.
    """

    name = "velocity_tracked"
    command = "velocity"
    inner_loop = True
    force_input = True

    def __init__(self, settings: RobotSettings) -> None:
        super().__init__(settings)
        self.loop = ATSMC(settings.nominal.inertia_diag, settings.loop)
        # the plant's actuator limit (N), fixed per model: computed once, not every step
        self.limit = np.asarray(settings.u_max, float) if settings.limit_tracked_torque else None

    @property
    def scale(self) -> ActionScale:
        s = self.settings
        return ActionScale([s.v_range[0], s.w_range[0]], [s.v_range[1], s.w_range[1]])

    def initial_aux(self, robot: np.ndarray) -> TrackerState:
        shape = robot.shape[:-1] + (2,)
        return TrackerState(np.zeros(shape), np.zeros(shape), robot[..., Z], np.zeros(shape))

    def reset_aux(self, aux: tuple, robot: np.ndarray, idx) -> None:
        assert isinstance(aux, TrackerState)
        aux.E[idx] = 0.0
        aux.F_hat[idx] = 0.0
        aux.vd_prev[idx] = 0.0
        aux.z_d[idx] = robot[idx][..., Z]

    def disturbance_estimate(self, aux: tuple, batch_shape: tuple[int, ...]) -> np.ndarray:
        assert isinstance(aux, TrackerState)
        return aux.F_hat

    def step(
        self, robot: np.ndarray, aux: tuple, command: np.ndarray, ctx: StepContext
    ) -> RobotStep:
        assert isinstance(aux, TrackerState)
        t, dt, plant, disturbance, torque_offset = ctx
        n_in = inner_steps(dt, self.settings.loop.dt)
        batch = robot.shape[:-1]
        log_shape = (n_in,) + batch + (2,)
        u_log, F_log = np.empty(log_shape), np.empty(log_shape)
        log: dict[str, LogSink] = {"u": u_log, "F_bar": F_log}
        log.update(_DROPPED)
        loop = LeaderLoopState(robot, ATSMCState(aux.E, aux.F_hat), aux.z_d, aux.vd_prev)
        out = leader_period(
            loop,
            command,
            t,
            dt,
            self.loop,
            plant,
            disturbance,
            torque_offset=torque_offset,
            actuator_limit=self.limit,
            log=log,
        )
        new_aux = TrackerState(out.ctrl.E, out.ctrl.F_hat, out.z_d, out.vd_prev)
        # the means over the inner steps (np.mean's sum, then its division)
        u_mean, F_mean = np.add.reduce(u_log) / n_in, np.add.reduce(F_log) / n_in
        return RobotStep(out.robot, new_aux, u_mean, F_mean)


class _NullRows:
    """A log sink that drops what is written to it."""

    drops_records = True  # the compiled path then does not record the key at all

    def __setitem__(self, key, value) -> None:
        pass


#: the inner-loop records a step does not keep
_DROPPED: dict[str, LogSink] = {k: _NullRows() for k in ("u_raw", "s", "F_hat", "vel", "vd")}
