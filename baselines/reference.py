"""The paper's composite reference controller (Figure 2) and its leader inner loop.

Outer loop, every ``T``: the leader's motion MPC gives ``v_l^d(k)``; each follower's formation
MPC gives its ``[v_f, w_f](k)``. Inner loop, every ``dt`` inside the period: the ATSMC drives
the leader's torque-level dynamics (22) to track ``v_l^d``.

MPC -> ATSMC (PAPER_NOTES): ``v^d`` is ramped linearly over the period from ``v^d(k-1)`` to
``v^d(k)`` (eq. 20); the ramp's slope is ``z''_d`` and ``z^d = int v^d dt`` from ``z(0)``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from baselines._scalar_loop import leader_period_scalar
from baselines.atsmc import ATSMC, ATSMCConfig, ATSMCState
from baselines.mpc import BatchedFollowerMPC, BatchedLeaderMPC, MPCConfig
from wmrf_env.disturbances import Disturbance, split_disturbance
from wmrf_env.dynamics import step_robot
from wmrf_env.formation import poses_to_formation
from wmrf_env.params import RobotParams
from wmrf_env.trajectories import ReferenceSample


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


INNER_LOG_KEYS = ("u", "u_raw", "s", "F_hat", "F_bar", "vel", "vd")


def leader_period(
    loop: LeaderLoopState,
    vd_new: np.ndarray,
    t0: float | np.ndarray,
    T: float,
    atsmc: ATSMC,
    plant: RobotParams,
    disturbance: Disturbance,
    *,
    method: str = "rk4",
    torque_offset: np.ndarray | None = None,
    log: dict[str, np.ndarray] | None = None,
    log_start: int = 0,
    scalar_fast_path: bool = True,
) -> LeaderLoopState:
    """Run the ATSMC inner loop over one period ``[t0, t0 + T)``, batched.

    Each inner step holds ``u`` and ``F_bar`` over ``dt`` (zero-order hold) and integrates the
    plant (2)+(22) with ``method``. ``torque_offset`` (same shape as ``u``) is added to the
    ATSMC command before the plant (a torque-level residual); the actuator limit of the
    ATSMC config then still applies. ``log`` arrays of shape ``(n_total, ..., 2)`` receive
    inner-step records at rows ``log_start ...``. An unbatched robot with a time-only
    disturbance takes a scalar fast path with the same arithmetic (``scalar_fast_path``).
    """
    dt = atsmc.config.dt
    n = inner_steps(T, dt)
    robot, ctrl, z_d0, vd_prev = loop
    slope = (vd_new - vd_prev) / T  # z''_d of the ramp
    t0 = np.asarray(t0, dtype=float)
    u_max = atsmc.u_max
    # Everything open-loop over the period is evaluated for all inner times at once.
    tau = (np.arange(n) * dt).reshape((n,) + (1,) * (np.ndim(vd_prev)))
    vd_all = vd_prev + slope * tau
    zd_all = z_d0 + vd_prev * tau + 0.5 * slope * tau * tau
    d_time, d_vel = split_disturbance(disturbance)
    t_all = t0 + tau[..., 0]
    F_time = None if d_time is None else d_time(t_all, vd_all)
    if scalar_fast_path and robot.ndim == 1 and d_vel is None and method == "rk4":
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
            log,
            log_start,
        )  # same arithmetic on Python floats (numpy overhead dominates 2-vectors)
        z_end = z_d0 + vd_prev * T + 0.5 * slope * T * T
        return LeaderLoopState(r, ATSMCState(E, F_hat), z_end, np.array(vd_new, dtype=float))
    for j in range(n):
        vd = vd_all[j]
        z = robot[..., [3, 2]]
        vel = robot[..., 4:6]
        out, ctrl = atsmc.control(ctrl, z - zd_all[j], vel - vd, slope)
        u = out.u
        if torque_offset is not None:
            u = u + torque_offset
            if u_max is not None:
                u = np.clip(u, -u_max, u_max)
        if d_vel is None:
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


class ReferenceController:
    """The composite controller for one leader and ``len(desired)`` followers (Figure 2).

    Batched over ``batch`` formations: every MPC of every formation is one QP of a batched
    MPC (see :mod:`baselines.mpc`), solved together.

    Parameters
    ----------
    desired:
        ``(n_followers, 3)`` desired formation states ``[rho, psi, beta]``.
    model:
        The controllers' robot model (``d`` for the formation geometry, ``D`` for the ATSMC);
        may differ from the plant to study mismatch.
    mpc, follower_mpc:
        Configs of the leader MPC and of every follower MPC (``follower_mpc`` defaults to ``mpc``).
    atsmc:
        ATSMC config.
    follower_u_ref:
        ``(n_followers, 2)`` linearisation velocities of the follower MPCs; ``None`` computes the
        rigid-formation velocity from the leader's reference velocity each period.
    batch:
        Number of formations controlled at once.
    """

    def __init__(
        self,
        desired,
        model: RobotParams | None = None,
        mpc: MPCConfig | None = None,
        atsmc: ATSMCConfig | None = None,
        follower_mpc: MPCConfig | None = None,
        follower_u_ref=None,
        batch: int = 1,
    ) -> None:
        self.model = model or RobotParams()
        desired = np.asarray(desired, dtype=float)
        if desired.ndim != 2 or desired.shape[1] != 3:
            raise ValueError(f"desired must have shape (n_followers, 3), got {desired.shape}")
        self.desired = desired
        self.n = len(desired)
        self.batch = batch
        self.mpc_config = mpc or MPCConfig()
        self.leader_mpc = BatchedLeaderMPC(self.mpc_config, batch)
        fcfg = follower_mpc or self.mpc_config
        if follower_u_ref is not None:
            follower_u_ref = np.asarray(follower_u_ref, dtype=float)
            if follower_u_ref.shape != (len(desired), 2):
                raise ValueError(
                    f"follower_u_ref must have shape ({len(desired)}, 2), "
                    f"got {follower_u_ref.shape}"
                )
        self.follower_mpc = (
            BatchedFollowerMPC(desired, fcfg, follower_u_ref, batch) if self.n else None
        )
        self.atsmc = ATSMC(self.model.inertia_diag, atsmc)

    @property
    def T(self) -> float:
        return self.mpc_config.T

    def reset(self) -> None:
        self.leader_mpc.reset()
        if self.follower_mpc is not None:
            self.follower_mpc.reset()

    def reset_rows(self, envs) -> None:
        """New episodes for formations ``envs`` of the batch."""
        envs = np.atleast_1d(np.asarray(envs))
        self.leader_mpc.reset_rows(envs)
        if self.follower_mpc is not None:
            rows = (envs[:, None] * self.n + np.arange(self.n)[None]).reshape(-1)
            self.follower_mpc.reset_rows(rows)

    def plan(
        self,
        leader_pose: np.ndarray,
        leader_vel: np.ndarray,
        follower_poses: np.ndarray,
        ref: ReferenceSample,
        active: np.ndarray | None = None,
        leader_seen: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One outer step: ``(v_l^d(k), follower commands)`` from the measured poses.

        Batched shapes ``(B, 3)``, ``(B, 2)``, ``(B, n, 3)`` give ``(B, 2)``, ``(B, n, 2)``;
        with ``batch == 1`` unbatched inputs give unbatched outputs. ``active`` (B,) bool
        re-plans only those formations (the others return their previous commands).
        ``leader_seen`` ``(pose, vel)`` is the leader as the followers receive it (e.g. over
        a delayed link); by default the followers see ``leader_pose`` and ``leader_vel``.
        """
        single = np.ndim(leader_pose) == 1
        B, n, d = self.batch, self.n, self.model.d
        lp = np.asarray(leader_pose, dtype=float).reshape(B, 3)
        lv = np.asarray(leader_vel, dtype=float).reshape(B, 2)
        vd = self.leader_mpc(
            lp, np.reshape(ref.pose, (B, 3)), np.reshape(ref.vel, (B, 2)), d, active=active
        )
        if n:
            if leader_seen is not None:
                lp = np.asarray(leader_seen[0], dtype=float).reshape(B, 3)
                lv = np.asarray(leader_seen[1], dtype=float).reshape(B, 2)
            fp = np.asarray(follower_poses, dtype=float).reshape(B, n, 3)
            X = poses_to_formation(lp[:, None, :], fp, d)
            cmds = self.follower_mpc(
                X, lv, d, leader_ref_vel=np.reshape(ref.vel, (B, 2)), active=active
            )
        else:
            cmds = np.zeros((B, 0, 2))
        if single:
            return vd[0], cmds[0]
        return vd, cmds

    def diagnostics(self) -> dict:
        """Solver summaries: the leader MPC, and one entry per follower (all formations)."""
        fd = self.follower_mpc.diagnostics if self.follower_mpc is not None else None
        return {
            "leader_mpc": self.leader_mpc.diagnostics.summary(),
            "follower_mpc": [fd.subset(i, self.n).summary() for i in range(self.n)],
        }
