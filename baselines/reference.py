"""The paper's composite reference controller (Figure 2).

Outer loop, every ``T``: the leader's motion MPC gives ``v_l^d(k)``; each follower's formation
MPC gives its ``[v_f, w_f](k)``. Inner loop, every ``dt`` inside the period: the ATSMC drives
the leader's torque-level dynamics (22) to track ``v_l^d``; that loop lives on the robot-model
floor (:mod:`wmrf_env.robots.velocity_loop`) because it is also the plant of a velocity-mode
robot, and is re-exported here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import wmrf_env._compiled as _compiled
from baselines.classical import ClassicalConfig, kanayama
from baselines.mpc import (
    BatchedFollowerMPC,
    BatchedLeaderMPC,
    MPCConfig,
    rigid_follower_velocity,
)
from wmrf_env._validation import check_nonnegative, check_range
from wmrf_env.formation import formation_to_pose, poses_to_formation, wrap_angle
from wmrf_env.params import RobotParams
from wmrf_env.robots._kernels import poses_to_formation_kernel
from wmrf_env.robots.atsmc import ATSMC, ATSMCConfig
from wmrf_env.robots.velocity_loop import (
    INNER_LOG_KEYS,
    LeaderLoopState,
    inner_steps,
    leader_period,
)
from wmrf_env.trajectories import ReferenceSample

__all__ = [
    "INNER_LOG_KEYS",
    "LeaderLoopState",
    "RecoveryConfig",
    "ReferenceController",
    "inner_steps",
    "leader_period",
]


@dataclass(frozen=True)
class RecoveryConfig:
    """A follower far from its slot tracks it with Kanayama's law instead of its MPC.

    The follower MPC (14)/(19) is linearised at ``X^d``; far from it (a follower that fell
    behind a leader speeding up from rest, or that crossed to the other side of it) the
    linear model no longer describes the geometry and the MPC can drive the follower away.
    Each period, a follower with ``|wrap(psi - psi^d)| > psi_dev`` or ``|rho - rho^d| >
    rho_dev`` (measured from the leader it receives) gets Kanayama's command towards its slot
    pose (eq. (5)) with the rigid-formation velocity (:mod:`baselines.classical`, gains
    ``k1``-``k3``), clipped to the MPC's input box (15); its MPC then starts from that command.
    Not part of the paper's controller: an option (off by default).
    """

    psi_dev: float = 0.5  # rad
    rho_dev: float = 0.3  # m
    k1: float = 2.0  # 1/s
    k2: float = 1.0  # 1/m^2
    k3: float = 2.0  # 1/m

    def __post_init__(self) -> None:
        check_range("psi_dev", self.psi_dev, 0.0, np.pi, lo_open=True)
        check_range("rho_dev", self.rho_dev, 0.0, 1e6, lo_open=True)
        for name in ("k1", "k2", "k3"):
            check_nonnegative(name, getattr(self, name))

    @property
    def gains(self) -> ClassicalConfig:
        return ClassicalConfig(k1=self.k1, k2=self.k2, k3=self.k3)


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
    recovery:
        Followers far from their slots track them with Kanayama's law
        (:class:`RecoveryConfig`); ``None`` (the paper's controller): always the MPC.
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
        recovery: RecoveryConfig | None = None,
    ) -> None:
        if not (recovery is None or isinstance(recovery, RecoveryConfig)):
            raise TypeError(f"recovery must be a RecoveryConfig or None, got {recovery!r}")
        self.recovery = recovery
        #: (B, n) bool: the followers that tracked their slots by Kanayama's law last period
        self.recovering = np.zeros((batch, len(np.atleast_2d(desired))), dtype=bool)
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
        self.recovering[:] = False
        if self.follower_mpc is not None:
            self.follower_mpc.reset()

    def reset_rows(self, envs) -> None:
        """New episodes for formations ``envs`` of the batch."""
        envs = np.atleast_1d(np.asarray(envs))
        self.leader_mpc.reset_rows(envs)
        self.recovering[envs] = False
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
        leader_d: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One outer step: ``(v_l^d(k), follower commands)`` from the measured poses.

        Batched shapes ``(B, 3)``, ``(B, 2)``, ``(B, n, 3)`` give ``(B, 2)``, ``(B, n, 2)``;
        with ``batch == 1`` unbatched inputs give unbatched outputs. ``active`` (B,) bool
        re-plans only those formations (the others return their previous commands).
        ``leader_seen`` ``(pose, vel)`` is the leader as the followers receive it (e.g. over
        a delayed link); by default the followers see ``leader_pose`` and ``leader_vel``.
        ``leader_d`` (B,) replaces the model's ``d`` in the leader MPC (``include_d``), e.g.
        the plant's true value for a privileged, non-deployable bound.
        """
        single = np.ndim(leader_pose) == 1
        B, n, d = self.batch, self.n, self.model.d
        lp = np.asarray(leader_pose, dtype=float).reshape(B, 3)
        lv = np.asarray(leader_vel, dtype=float).reshape(B, 2)
        dl = d if leader_d is None else np.asarray(leader_d, dtype=float).reshape(B)
        vd = self.leader_mpc(
            lp, np.reshape(ref.pose, (B, 3)), np.reshape(ref.vel, (B, 2)), dl, active=active
        )
        if n:
            assert self.follower_mpc is not None  # built whenever there are followers
            if leader_seen is not None:
                lp = np.asarray(leader_seen[0], dtype=float).reshape(B, 3)
                lv = np.asarray(leader_seen[1], dtype=float).reshape(B, 2)
            fp = np.asarray(follower_poses, dtype=float).reshape(B, n, 3)
            if _compiled.ENABLED:  # the same eqs. (6), (7), (10), compiled
                X = np.empty((B, n, 3))
                poses_to_formation_kernel(
                    np.ascontiguousarray(lp), np.ascontiguousarray(fp), np.full(B, float(d)), X
                )
            else:
                X = poses_to_formation(lp[:, None, :], fp, d)
            cmds = self.follower_mpc(
                X, lv, d, leader_ref_vel=np.reshape(ref.vel, (B, 2)), active=active
            )
            if self.recovery is not None:
                cmds = self._recover(cmds, X, lp, lv, fp, active)
        else:
            cmds = np.zeros((B, 0, 2))
        if single:
            return vd[0], cmds[0]
        return vd, cmds

    def _recover(self, cmds, X, lp, lv, fp, active) -> np.ndarray:
        """Kanayama's command for the followers far from their slots (:class:`RecoveryConfig`)."""
        rc, fm = self.recovery, self.follower_mpc
        assert rc is not None and fm is not None
        e = X - self.desired[None]
        far = (np.abs(wrap_angle(e[..., 1])) > rc.psi_dev) | (np.abs(e[..., 0]) > rc.rho_dev)
        if active is not None:
            far &= np.asarray(active, dtype=bool)[:, None]
            self.recovering[active] = far[active]
        else:
            self.recovering = far
        if not far.any():
            return cmds
        want = formation_to_pose(lp[:, None, :], self.desired[None], self.model.d)
        vel = rigid_follower_velocity(self.desired[None], lv[:, None, :])
        lo, hi = fm.config.u_bounds
        kc = np.clip(kanayama(fp, want, vel, rc.gains), lo, hi)
        out = np.where(far[..., None], kc, cmds)
        fm.override(far.reshape(-1), out.reshape(-1, 2))
        return out

    def diagnostics(self) -> dict:
        """Solver summaries: the leader MPC, and one entry per follower (all formations)."""
        fd = self.follower_mpc.diagnostics if self.follower_mpc is not None else None
        return {
            "leader_mpc": self.leader_mpc.diagnostics.summary(),
            "follower_mpc": (
                [] if fd is None else [fd.subset(i, self.n).summary() for i in range(self.n)]
            ),
        }
