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

from wmrf_env import _compiled
from wmrf_env.disturbances import (
    CoulombViscous,
    Disturbance,
    ScaledDisturbance,
    SumDisturbance,
    split_disturbance,
)
from wmrf_env.dynamics import VEL, Method, Z, step_robot
from wmrf_env.params import PlantParams
from wmrf_env.robots import _kernels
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
    compiled: bool = True,
) -> LeaderLoopState:
    """Run the ATSMC inner loop over one period ``[t0, t0 + T)``, batched.

    Each inner step holds ``u`` and ``F_bar`` over ``dt`` (zero-order hold) and integrates the
    plant (2)+(22) with ``method``. ``torque_offset`` (same shape as ``u``) is added to the
    ATSMC command before the plant (a torque-level residual); the actuator limit of the
    ATSMC config then still applies. ``actuator_limit`` (N, per channel) is the plant's: the
    applied torque is clipped at it whatever the ATSMC knows (``None``: no limit). ``log``
    arrays of shape ``(n_total, ..., 2)`` receive inner-step records at rows
    ``log_start ...``. With ``compiled`` (and the kernels enabled, see
    :mod:`wmrf_env.robots._kernels`), RK4 and a disturbance that
    :func:`compile_disturbance` accepts, the period runs in the compiled kernel, the same
    arithmetic in the same order as the numpy loop below, which stays the reference.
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
    t_all = t0 + tau[..., 0]
    parts = compile_disturbance(disturbance) if compiled and _compiled.ENABLED else None
    if parts is not None and method == "rk4" and np.all(np.isfinite(robot)):
        return _compiled_period(
            loop, vd_new, T, n, slope, vd_all, t_all, atsmc, plant, parts,
            torque_offset, actuator_limit, log, log_start,
        )  # fmt: skip
    d_time, d_vel = split_disturbance(disturbance)
    F_time = None if d_time is None else d_time(t_all, vd_all)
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


class CompiledDisturbance(NamedTuple):
    """A disturbance as the kernel evaluates it: ``(time + coulomb_viscous) * scale``.

    ``time`` (time-only terms, evaluated by their own classes for all inner times of a period
    at once) and ``coulomb_viscous`` may each be None; ``scale`` is None (1) or the batch scale
    of a :class:`~wmrf_env.disturbances.ScaledDisturbance`.
    """

    time: Disturbance | None
    coulomb_viscous: CoulombViscous | None
    scale: np.ndarray | None


def compile_disturbance(dist: Disturbance) -> CompiledDisturbance | None:
    """``dist`` in the kernel's form, or None where the kernel cannot evaluate it exactly.

    Accepted: any time-only disturbance; a :class:`~wmrf_env.disturbances.CoulombViscous`
    term after time-only ones (a sum, the layout of
    :func:`~wmrf_env.disturbances.sample_disturbance`); and either inside one
    :class:`~wmrf_env.disturbances.ScaledDisturbance`. The kernel keeps the classes' order of
    operations (``((t_1 + t_2 + ...) + cv) * scale``).
    """
    scale = None
    if isinstance(dist, ScaledDisturbance):
        if not dist.velocity_dependent:
            return CompiledDisturbance(dist, None, None)
        scale = dist.scale
        dist = dist.inner
    if not dist.velocity_dependent:
        return CompiledDisturbance(dist, None, scale)
    if isinstance(dist, CoulombViscous):
        return CompiledDisturbance(None, dist, scale)
    if isinstance(dist, SumDisturbance):
        *head, last = dist.terms
        if isinstance(last, CoulombViscous) and not any(t.velocity_dependent for t in head):
            time = None if not head else head[0] if len(head) == 1 else SumDisturbance(tuple(head))
            return CompiledDisturbance(time, last, scale)
    return None


_NO_LOG = np.empty((0, 0, 2))


def _c_array(a, shape: tuple[int, ...]) -> np.ndarray:
    """``a`` broadcast to ``shape`` as a writable C-contiguous float64 array (one kernel type)."""
    out = np.asarray(a, dtype=float)
    if out.shape == shape and out.flags.c_contiguous and out.flags.writeable:
        return out
    return np.array(np.broadcast_to(out, shape), dtype=float, order="C")


def _compiled_period(
    loop, vd_new, T, n, slope, vd_all, t_all, atsmc, plant, parts,
    torque_offset, actuator_limit, log, log_start,
) -> LeaderLoopState:  # fmt: skip
    """:func:`leader_period` by :func:`~wmrf_env.robots._kernels.leader_period_kernel`."""
    robot0, ctrl, z_d0, vd_prev = loop
    batch = robot0.shape[:-1]
    B = int(np.prod(batch, dtype=int))
    rows = lambda a, w: _c_array(a, batch + (w,)).reshape(B, w)
    robot = rows(robot0, 6).copy()
    E = rows(ctrl.E, 2).copy()
    F_hat = rows(ctrl.F_hat, 2).copy()
    cfg = atsmc.config
    umax = np.full(2, np.inf) if atsmc.u_max is None else np.array(atsmc.u_max, float)
    lim = np.inf if actuator_limit is None else actuator_limit
    off = np.zeros((1, 2)) if torque_offset is None else rows(torque_offset, 2)
    pd = _c_array(plant.d, batch).reshape(B)
    if parts.time is None:
        F_time = np.zeros((n, B, 2))
    else:
        F_time = _c_array(parts.time(t_all, vd_all), (n,) + batch + (2,)).reshape(n, B, 2)
    cv = np.ones((B, 5))
    if parts.coulomb_viscous is not None:
        c = parts.coulomb_viscous
        cv[:, 0:2] = rows(c.coulomb, 2)
        cv[:, 2:4] = rows(c.viscous, 2)
        if parts.scale is not None:
            cv[:, 4] = np.broadcast_to(parts.scale, batch).reshape(B)
    logs, on = [], np.zeros(7, dtype=np.bool_)
    for i, key in enumerate(_kernels.LOG_KEYS):
        sink = None if log is None else log.get(key)
        if isinstance(sink, np.ndarray):
            view = sink[log_start : log_start + n]
            if view.flags.c_contiguous and view.size == n * B * 2 and view.dtype == float:
                logs.append(view.reshape(n, B, 2))
                on[i] = True
                continue
            raise ValueError(f"log[{key!r}] must be a C-contiguous float array of rows (n, ..., 2)")
        logs.append(_NO_LOG)
    _kernels.leader_period_kernel(
        robot, E, F_hat, rows(z_d0, 2), rows(vd_prev, 2), rows(slope, 2), n, cfg.dt,
        atsmc.kernel_gains, float(cfg.boundary_layer), bool(cfg.adaptation),
        _kernels.AW_MODES[cfg.anti_windup], umax, atsmc.u_max is not None,
        off, torque_offset is not None, rows(lim, 2), pd, rows(plant.inertia_diag, 2),
        F_time, cv, float(parts.coulomb_viscous.v_eps) if parts.coulomb_viscous else 1.0,
        parts.coulomb_viscous is not None, tuple(logs), on,
    )  # fmt: skip
    z_end = z_d0 + vd_prev * T + 0.5 * slope * T * T
    return LeaderLoopState(
        robot.reshape(batch + (6,)),
        ATSMCState(E.reshape(batch + (2,)), F_hat.reshape(batch + (2,))),
        z_end,
        np.array(vd_new, dtype=float),
    )
