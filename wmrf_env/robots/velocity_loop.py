"""The velocity-tracking inner loop of a torque-level robot: the paper's ATSMC, eqs. (24)-(27).

In velocity mode a torque-level robot is *plant plus this loop*: every inner step ``dt``
(1 ms) the ATSMC computes the torque (26) that tracks the commanded ``v^d``, and the
dynamics (2)+(22) are integrated with that torque held. The same loop is the leader's inner
controller of the paper's composite scheme (Figure 2), which :mod:`baselines.reference` reuses.

MPC -> ATSMC: ``v^d`` is ramped linearly over the period from ``v^d(k-1)`` to ``v^d(k)``
(eq. (20)); the ramp's slope is ``z''_d`` and ``z^d = int v^d dt`` from ``z(0)``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple, Protocol

import numpy as np

from wmrf_env.disturbances import Disturbance, split_disturbance
from wmrf_env.dynamics import VEL, Method, Z, step_robot
from wmrf_env.params import PlantParams
from wmrf_env.robots._scalar_loop import leader_period_scalar
from wmrf_env.robots.atsmc import ATSMC, ATSMCState


def inner_steps(T: float, dt: float) -> int:
    """Number of inner steps per period; ``T / dt`` must be an integer."""
    n = int(round(T / dt))
    if n < 1 or abs(n * dt - T) > 1e-9 * max(T, 1.0):
        raise ValueError(f"dt must divide the period T={T!r} into an integer count, got dt={dt!r}")
    return n


class LeaderLoopState(NamedTuple):
    """Everything the leader's inner loop carries from one period to the next."""

    robot: np.ndarray  # (..., 6) [x, y, theta, x_v, v, w]
    ctrl: ATSMCState
    z_d: np.ndarray  # (..., 2) [x_v^d, theta^d] at the period start
    vd_prev: np.ndarray  # (..., 2) v^d(k-1)


def ramp(v_prev: np.ndarray, v_new: np.ndarray, T: float, tau) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (20): the command ramped linearly over a period ``T`` from ``v^d(k-1)`` to ``v^d(k)``.

    Returns ``(slope, v^d(tau))``: the slope is ``z''_d`` of the ATSMC, ``tau`` the time(s)
    since the period start. The desired position ``z^d = int v^d dt`` is integrated by the
    caller (in closed form over a period here, step by step in a policy acting at ``dt``).
    """
    slope = (v_new - v_prev) / T
    return slope, v_prev + slope * tau


class LogSink(Protocol):
    """Where inner-step records of one log key go: an array, or a sink that drops them."""

    def __setitem__(self, key: Any, value: Any, /) -> None: ...


INNER_LOG_KEYS = ("u", "u_raw", "s", "F_hat", "F_bar", "vel", "vd")


def leader_period(
    loop: LeaderLoopState,
    vd_new: np.ndarray,
    t0: float | np.ndarray,
    T: float,
    atsmc: ATSMC,
    plant: PlantParams,
    disturbance: Disturbance,
    *,
    method: Method = "rk4",
    torque_offset: np.ndarray | None = None,
    actuator_limit: np.ndarray | None = None,
    log: Mapping[str, LogSink] | None = None,
    log_start: int = 0,
    scalar_fast_path: bool = True,
) -> LeaderLoopState:
    """Run the ATSMC inner loop over one period ``[t0, t0 + T)``, batched.

    Each inner step holds ``u`` and ``F_bar`` over ``dt`` (zero-order hold) and integrates the
    plant (2)+(22) with ``method``. ``torque_offset`` (same shape as ``u``) is added to the
    ATSMC command before the plant (a torque-level residual); the actuator limit of the
    ATSMC config then still applies. ``actuator_limit`` (N, per channel) is the plant's: the
    applied torque is clipped at it whatever the ATSMC knows (``None``: no limit). ``log``
    arrays of shape ``(n_total, ..., 2)`` receive inner-step records at rows
    ``log_start ...``. An unbatched robot with a time-only disturbance takes a scalar fast
    path with the same arithmetic (``scalar_fast_path``).
    """
    dt = atsmc.config.dt
    n = inner_steps(T, dt)
    robot, ctrl, z_d0, vd_prev = loop
    t0 = np.asarray(t0, dtype=float)
    u_max = atsmc.u_max
    # Everything open-loop over the period is evaluated for all inner times at once.
    tau = (np.arange(n) * dt).reshape((n,) + (1,) * (np.ndim(vd_prev)))
    slope, vd_all = ramp(vd_prev, vd_new, T, tau)  # eq. (20); slope = z''_d
    zd_all = z_d0 + vd_prev * tau + 0.5 * slope * tau * tau
    d_time, d_vel = split_disturbance(disturbance)
    t_all = t0 + tau[..., 0]
    F_time = None if d_time is None else d_time(t_all, vd_all)
    fast = scalar_fast_path and robot.ndim == 1 and d_vel is None and method == "rk4"
    if fast and not np.all(np.isfinite(robot)):
        fast = False  # a state that left the floats: the numpy path carries NaN/inf along
    if fast:
        assert F_time is not None  # no velocity-dependent part: all of it is time-only
        try:  # the same arithmetic on Python floats (numpy overhead dominates 2-vectors)
            r, E, F_hat = leader_period_scalar(
                robot,
                ctrl.E,
                ctrl.F_hat,
                vd_all,
                zd_all,
                slope,
                F_time,
                atsmc,
                plant,
                torque_offset,
                actuator_limit,
                log,
                log_start,
            )
            z_end = z_d0 + vd_prev * T + 0.5 * slope * T * T
            return LeaderLoopState(r, ATSMCState(E, F_hat), z_end, np.array(vd_new, dtype=float))
        except (ValueError, OverflowError):  # math.cos(inf) raises where numpy gives NaN
            pass
    for j in range(n):
        vd = vd_all[j]
        z = robot[..., Z]
        vel = robot[..., VEL]
        out, ctrl = atsmc.control(ctrl, z - zd_all[j], vel - vd, slope)
        u = out.u
        if torque_offset is not None:
            u = u + torque_offset
            if u_max is not None:
                u = np.clip(u, -u_max, u_max)
        if actuator_limit is not None:
            u = np.clip(u, -actuator_limit, actuator_limit)
        if d_vel is None:
            assert F_time is not None  # no velocity-dependent part: all of it is time-only
            F = F_time[j]
        elif F_time is None:
            F = d_vel(t_all[j], vel)
        else:
            F = F_time[j] + d_vel(t_all[j], vel)
        if log is not None:
            r = log_start + j
            log["u"][r] = u
            log["u_raw"][r] = out.u_raw
            log["s"][r] = out.s
            log["F_hat"][r] = ctrl.F_hat
            log["F_bar"][r] = F
            log["vel"][r] = vel
            log["vd"][r] = vd
        robot = step_robot(robot, u, F, dt, plant, method=method)
    z_end = z_d0 + vd_prev * T + 0.5 * slope * T * T
    return LeaderLoopState(robot, ctrl, z_end, np.array(vd_new, dtype=float, copy=True))
