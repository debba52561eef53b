"""Closed-loop simulation of a leader and N followers under the composite reference controller.

The paper's Section 4 scenario is :func:`paper_scenario`; every reading of the paper that
the reproduction fixes (docs/paper-reproduction.md) is a field of :class:`ScenarioConfig`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from baselines.mpc import MPCConfig
from baselines.reference import (
    INNER_LOG_KEYS,
    LeaderLoopState,
    ReferenceController,
    inner_steps,
    leader_period,
)
from wmrf_env._validation import check_int, check_positive
from wmrf_env.config import PAPER_FORMATION, PAPER_INITIAL, PAPER_LEADER_OFFSET
from wmrf_env.disturbances import Disturbance, PaperDisturbance
from wmrf_env.dynamics import (
    POSE,
    VEL,
    Method,
    Z,
    check_method,
    initial_robot_state,
)
from wmrf_env.formation import formation_error, formation_to_pose, poses_to_formation, wrap_angle
from wmrf_env.params import RobotParams
from wmrf_env.robots.atsmc import ATSMCConfig
from wmrf_env.robots.kinematic import kinematic_substeps
from wmrf_env.trajectories import Circle, Trajectory

PAPER_DESIRED = PAPER_FORMATION
PAPER_INITIAL_FORMATION = PAPER_INITIAL
PAPER_FOLLOWER_U_REF = ((1.8, 0.2), (2.2, 0.2))


@dataclass(frozen=True)
class ScenarioConfig:
    """A closed-loop scenario: by default the paper's Section 4 (docs/paper-reproduction.md)."""

    duration: float = 40.0  # s
    # the circle's start (10, 0, 0) plus the paper's initial error
    leader_pose: tuple[float, float, float] = (
        10.0 + PAPER_LEADER_OFFSET[0],
        PAPER_LEADER_OFFSET[1],
        PAPER_LEADER_OFFSET[2],
    )  # m, m, rad
    desired: tuple = PAPER_DESIRED  # (n, 3) [rho (m), psi (rad), beta (rad)]
    initial_formation: tuple = PAPER_INITIAL_FORMATION  # (n, 3), placed by eq. (5)
    follower_u_ref: tuple | None = PAPER_FOLLOWER_U_REF  # (n, 2) m/s, rad/s; None = rigid
    plant: RobotParams = field(default_factory=RobotParams)
    model: RobotParams = field(default_factory=RobotParams)  # the controllers' model
    mpc: MPCConfig = field(default_factory=MPCConfig)
    atsmc: ATSMCConfig = field(default_factory=ATSMCConfig)
    trajectory: Trajectory = field(default_factory=Circle)
    disturbance: Disturbance = field(default_factory=PaperDisturbance)
    integrator: Method = "rk4"  # leader plant, one step per inner dt
    follower_substeps: int = 10  # RK4 substeps of the velocity-level followers per period

    def __post_init__(self) -> None:
        check_positive("duration", self.duration)
        check_method(self.integrator)
        check_int("follower_substeps", self.follower_substeps, 1)
        des = np.asarray(self.desired, dtype=float)
        ini = np.asarray(self.initial_formation, dtype=float)
        if des.ndim != 2 or des.shape[1] != 3:
            raise ValueError(f"desired must have shape (n, 3), got {des.shape}")
        if ini.shape != des.shape:
            raise ValueError(f"initial_formation must have shape {des.shape}, got {ini.shape}")
        if self.follower_u_ref is not None and np.shape(self.follower_u_ref) != (len(des), 2):
            raise ValueError(
                f"follower_u_ref must have shape ({len(des)}, 2), "
                f"got {np.shape(self.follower_u_ref)}"
            )
        inner_steps(self.mpc.T, self.atsmc.dt)

    def replace(self, **changes: Any) -> ScenarioConfig:
        return dataclasses.replace(self, **changes)

    @property
    def n_followers(self) -> int:
        return len(self.desired)


def paper_scenario(compensation: bool = True, **changes: Any) -> ScenarioConfig:
    """Section 4, with (26)+(27) or "without compensation" (the same (26), ``F_hat = 0``)."""
    cfg = ScenarioConfig(**changes)
    if not compensation:
        cfg = cfg.replace(atsmc=dataclasses.replace(cfg.atsmc, adaptation=False))
    return cfg


@dataclass
class SimResult:
    """Logs of one closed-loop run: outer-rate arrays (K+1 samples) and inner-rate arrays."""

    config: ScenarioConfig
    t: np.ndarray  # (K+1,) s
    leader: np.ndarray  # (K+1, 6) robot state
    ref_pose: np.ndarray  # (K+1, 3)
    ref_vel: np.ndarray  # (K+1, 2)
    vd: np.ndarray  # (K+1, 2) MPC command v_l^d(k) issued at t_k (last row repeats)
    followers: np.ndarray  # (K+1, n, 3) poses
    follower_cmd: np.ndarray  # (K+1, n, 2)
    formation: np.ndarray  # (K+1, n, 3) [rho, psi, beta]
    t_inner: np.ndarray  # (K*n_in,) s
    inner: dict[str, np.ndarray]  # INNER_LOG_KEYS -> (K*n_in, 2)
    diagnostics: dict

    @property
    def leader_error(self) -> np.ndarray:
        """``q_l - q_r`` in the world frame, theta wrapped (as the paper reports it)."""
        e = self.leader[:, POSE] - self.ref_pose
        e[:, 2] = wrap_angle(e[:, 2])
        return e

    @property
    def formation_error(self) -> np.ndarray:
        des = np.asarray(self.config.desired, dtype=float)
        return formation_error(self.formation, des[None])

    @property
    def estimate_error(self) -> np.ndarray:
        """``F_tilde = F_hat - F_bar`` at the inner rate."""
        return self.inner["F_hat"] - self.inner["F_bar"]


def initial_follower_poses(cfg: ScenarioConfig) -> np.ndarray:
    """Followers placed by eq. (5) from the leader's initial pose and ``initial_formation``."""
    lp = np.asarray(cfg.leader_pose, dtype=float)
    return formation_to_pose(lp[None], np.asarray(cfg.initial_formation, dtype=float), cfg.plant.d)


def simulate(cfg: ScenarioConfig, *, progress=None) -> SimResult:
    """Run ``cfg`` in closed loop with the composite reference controller.

    ``progress``, if given, is called as ``progress(k, K)`` after each period.
    """
    T = cfg.mpc.T
    K = int(round(cfg.duration / T))
    n_in = inner_steps(T, cfg.atsmc.dt)
    ctrl = ReferenceController(
        cfg.desired, cfg.model, cfg.mpc, cfg.atsmc, follower_u_ref=cfg.follower_u_ref
    )
    nf = cfg.n_followers
    lp0 = np.asarray(cfg.leader_pose, dtype=float)
    robot = initial_robot_state(lp0)
    fposes = initial_follower_poses(cfg)
    loop = LeaderLoopState(robot, ctrl.atsmc.initial_state(), robot[Z].copy(), np.zeros(2))

    t = np.arange(K + 1) * T
    leader = np.empty((K + 1, 6))
    followers = np.empty((K + 1, nf, 3))
    vd_log = np.empty((K + 1, 2))
    fcmd = np.empty((K + 1, nf, 2))
    ref = cfg.trajectory(t)
    inner = {k: np.empty((K * n_in, 2)) for k in INNER_LOG_KEYS}
    d_plant = cfg.plant.d

    for k in range(K):
        leader[k] = loop.robot
        followers[k] = fposes
        rk = type(ref)(ref.pose[k], ref.vel[k], ref.acc[k])
        vd, cmds = ctrl.plan(loop.robot[POSE], loop.robot[VEL], fposes, rk)
        vd_log[k] = vd
        fcmd[k] = cmds
        loop = leader_period(
            loop,
            vd,
            t[k],
            T,
            ctrl.atsmc,
            cfg.plant,
            cfg.disturbance,
            method=cfg.integrator,
            log=inner,
            log_start=k * n_in,
        )
        fposes = kinematic_substeps(fposes, cmds, T, d_plant, substeps=cfg.follower_substeps)
        if progress is not None:
            progress(k + 1, K)
    leader[K] = loop.robot
    followers[K] = fposes
    vd_log[K] = vd_log[K - 1]
    fcmd[K] = fcmd[K - 1]
    formation = poses_to_formation(leader[:, None, POSE], followers, d_plant)
    return SimResult(
        config=cfg,
        t=t,
        leader=leader,
        ref_pose=ref.pose,
        ref_vel=ref.vel,
        vd=vd_log,
        followers=followers,
        follower_cmd=fcmd,
        formation=formation,
        t_inner=np.arange(K * n_in) * cfg.atsmc.dt,
        inner=inner,
        diagnostics=ctrl.diagnostics(),
    )
