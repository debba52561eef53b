"""What the envs, the controllers and the policies share.

That is: agent names, the layout of the global state, observation labels and the action
scaling.

Controllers and wrappers import these names from here, never from the env classes.

Global state (``env.full_state()`` float64, ``env.state()`` float32), for ``n`` followers::

    [ leader (6) | follower 0 (6) ... follower n-1 (6) | ref pose (3) | ref vel (2) | t (1) ]

Each robot block is a robot state ``[x, y, theta, x_v, v, omega]`` whose columns are named by
:data:`wmrf_env.dynamics.POSE`, :data:`~wmrf_env.dynamics.VEL` and
:data:`~wmrf_env.dynamics.Z` (``[x_v, theta]``).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from wmrf_env.config import FormationConfig, Role
from wmrf_env.dynamics import POSE, STATE_DIM, VEL, Z
from wmrf_env.formation import formation_error, poses_to_formation
from wmrf_env.robots import ActionScale
from wmrf_env.trajectories import ReferenceSample

LEADER = "leader_0"

LEADER_OBS = (
    "e_x body (m)",
    "e_y body (m)",
    "e_theta (rad)",
    "v (m/s)",
    "w (rad/s)",
    "v_r (m/s)",
    "w_r (rad/s)",
    "v_r ahead (m/s)",
    "w_r ahead (rad/s)",
    "previous action 0",
    "previous action 1",
    "episode time fraction t / episode_seconds",
)
#: A follower's observation. ``e_rho``, ``e_psi``, ``e_beta`` (its formation error) and
#: ``v_l``, ``w_l`` are computed from the leader state the follower received over the env's
#: leader link (``FormationConfig.leader_link``, :mod:`wmrf_env.comm`: delayed, jittered,
#: dropped); with the default perfect link they are the current ones. The age of the held
#: leader state is in each follower's info (``leader_age``, s).
FOLLOWER_OBS = (
    "e_rho (m)",
    "e_psi (rad)",
    "e_beta (rad)",
    "v_f (m/s)",
    "w_f (rad/s)",
    "v_l (m/s)",
    "w_l (rad/s)",
    "rho_d (m)",
    "psi_d (rad)",
    "beta_d (rad)",
    "previous action 0",
    "previous action 1",
)

#: Observations and the state are clipped to +/-OBS_LIMIT (documented; only a diverging
#: episode, which terminates, gets near it).
OBS_LIMIT = 1e4


def observation_bounds(cfg: FormationConfig, role: Role) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` float32 of a role's observation (:data:`LEADER_OBS` / :data:`FOLLOWER_OBS`).

    ``cfg.observation_bounds == "limit"`` (the v1 envs): every component within
    ``+/-OBS_LIMIT``. ``"tight"`` (the v2 envs): the angle errors ``e_theta``, ``e_psi``,
    ``e_beta`` within ``+/-pi`` (they are wrapped), the slot angles ``psi_d``, ``beta_d``
    within ``+/-pi`` (or the largest magnitude of a custom slot beyond it), ``rho_d`` within
    ``[0, OBS_LIMIT]``, the previous actions within ``[-1, 1]`` and the episode fraction within
    ``[0, 1]``; the unbounded quantities (position errors, velocities, references) within
    ``+/-OBS_LIMIT``, as every component is clipped to its bounds. With observation noise
    (``obs_noise > 0``) every component is noisy, so all are within ``+/-OBS_LIMIT``.
    """
    dim = len(LEADER_OBS) if role == "leader" else len(FOLLOWER_OBS)
    low, high = np.full(dim, -OBS_LIMIT), np.full(dim, OBS_LIMIT)
    if cfg.observation_bounds == "tight" and cfg.obs_noise == 0.0:
        if role == "leader":
            low[2], high[2] = -np.pi, np.pi  # e_theta
            low[9:11], high[9:11] = -1.0, 1.0  # previous action
            low[11], high[11] = 0.0, 1.0  # t / episode_seconds
        else:
            low[1:3], high[1:3] = -np.pi, np.pi  # e_psi, e_beta
            slots = cfg.slots
            ang = max(np.pi, float(np.max(np.abs(slots[:, 1:]), initial=0.0)))
            low[7] = 0.0  # rho_d
            low[8:10], high[8:10] = -ang, ang  # psi_d, beta_d
            low[10:12], high[10:12] = -1.0, 1.0  # previous action
    return low.astype(np.float32), high.astype(np.float32)


def concatenated_bounds(cfg: FormationConfig) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the leader's observation followed by each follower's (the Formation view)."""
    (llo, lhi), (flo, fhi) = observation_bounds(cfg, "leader"), observation_bounds(cfg, "follower")
    n = cfg.n_followers
    return np.concatenate([llo, np.tile(flo, n)]), np.concatenate([lhi, np.tile(fhi, n)])


def follower_name(i: int) -> str:
    return f"follower_{i}"


def agent_names(n_followers: int) -> list[str]:
    """``["leader_0", "follower_0", ...]``: the agent order of every env and policy."""
    return [LEADER] + [follower_name(i) for i in range(n_followers)]


@dataclass(frozen=True)
class StateLayout:
    """Named parts of the global state of a formation with ``n`` followers."""

    n: int

    @property
    def dim(self) -> int:
        return STATE_DIM * (1 + self.n) + 6

    @property
    def leader(self) -> slice:
        return slice(0, STATE_DIM)

    @property
    def followers(self) -> slice:
        return slice(STATE_DIM, STATE_DIM * (1 + self.n))

    @property
    def ref_pose(self) -> slice:
        o = STATE_DIM * (1 + self.n)
        return slice(o, o + 3)

    @property
    def ref_vel(self) -> slice:
        o = STATE_DIM * (1 + self.n) + 3
        return slice(o, o + 2)

    @property
    def t(self) -> int:
        return self.dim - 1

    def split(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray, ReferenceSample]:
        """``(leader (B, 6), followers (B, n, 6), reference at t)`` of states (B, dim)."""
        s = np.asarray(state)
        leader = s[:, self.leader]
        followers = s[:, self.followers].reshape(len(s), self.n, STATE_DIM)
        ref = ReferenceSample(s[:, self.ref_pose], s[:, self.ref_vel], np.zeros((len(s), 2)))
        return leader, followers, ref


def action_scale(cfg: FormationConfig, role: Role) -> ActionScale:
    """Normalised action <-> physical command of ``role``'s robot model."""
    return cfg.robot(role).scale


def torque_mask(cfg: FormationConfig) -> np.ndarray:
    """(1 + n,) bool: which robots (leader first) take torque commands."""
    lead = cfg.leader_model.command == "torque"
    fol = cfg.follower_model.command == "torque"
    return np.array([lead] + [fol] * cfg.n_followers)


def agent_actions(
    lscale: ActionScale, fscale: ActionScale, out: np.ndarray, unbatched: bool = False
) -> dict[str, np.ndarray]:
    """Physical commands ``(B, 1 + n, 2)`` as normalised actions per agent.

    ``unbatched`` drops the batch axis of B = 1.
    """
    acts = {LEADER: lscale.to_normalized(out[:, 0])}
    for i in range(out.shape[1] - 1):
        acts[follower_name(i)] = fscale.to_normalized(out[:, 1 + i])
    if unbatched and out.shape[0] == 1:
        acts = {k: v[0] for k, v in acts.items()}
    return acts


class FormationPolicyBase(abc.ABC):
    """What every controller that acts for all agents of a formation env shares.

    That is, from the env config: agent names, which robots take torques, the action scales
    and the state layout; :meth:`__call__` turns :meth:`physical` commands into normalised
    actions per agent.
    """

    def _bind(self, cfg: FormationConfig, batch: int) -> None:
        self.cfg = cfg
        self.batch = batch
        self.n = cfg.n_followers
        self.agents = agent_names(self.n)
        self.dt = cfg.resolved_step_dt
        self.torque = torque_mask(cfg)
        self.lscale = action_scale(cfg, "leader")
        self.fscale = action_scale(cfg, "follower")
        self.layout = StateLayout(self.n)

    @abc.abstractmethod
    def physical(self, state: np.ndarray, follower_view: np.ndarray | None = None) -> np.ndarray:
        """Physical commands ``(B, 1 + n, 2)`` for global states ``(B, dim)``."""

    def __call__(
        self, state: np.ndarray, follower_view: np.ndarray | None = None
    ) -> dict[str, np.ndarray]:
        """Normalised actions per agent (float64; (2,) each, or (B, 2) when batched)."""
        out = self.physical(state, follower_view)
        return agent_actions(self.lscale, self.fscale, out, np.ndim(state) == 1)

    def act_flat(self, state: np.ndarray, follower_view: np.ndarray | None = None) -> np.ndarray:
        """Actions concatenated in agent order (for ``FormationEnv`` / ``LeaderTrackingEnv``)."""
        a = self(state, follower_view)
        return np.concatenate([a[k] for k in self.agents], axis=-1)


def follower_observations(
    leader_seen: np.ndarray,
    followers: np.ndarray,
    slots: np.ndarray,
    prev_action: np.ndarray,
    d,
    error: np.ndarray | None = None,
) -> np.ndarray:
    """The followers' :data:`FOLLOWER_OBS` (B, n, 12) in float64, before noise and clipping.

    ``leader_seen`` (B, 6) is the leader's state block as the followers hold it (over the
    link), ``followers`` (B, n, 6) their own states, ``slots`` (n, 3) the desired
    ``[rho, psi, beta]``, ``prev_action`` (B, n, 2) their previous normalised actions and ``d``
    the leader's centroid offset (a float or (B, 1)); ``error`` (B, n, 3), if given, is the
    formation error already computed for ``leader_seen``. The envs and ``wmrf bench`` both
    build the followers' observations with it.
    """
    B, n = followers.shape[:2]
    if error is None:
        X = poses_to_formation(leader_seen[:, None, POSE], followers[..., POSE], d)
        error = formation_error(X, np.asarray(slots)[None])
    fo = np.empty((B, n, len(FOLLOWER_OBS)))
    fo[..., 0:3] = error
    fo[..., 3:5] = followers[..., VEL]
    fo[..., 5:7] = leader_seen[:, None, VEL]
    fo[..., 7:10] = np.asarray(slots)[None]
    fo[..., 10:12] = prev_action
    return fo


def residual_action(
    reference: np.ndarray, residual: np.ndarray, alpha
) -> tuple[np.ndarray, np.ndarray]:
    """The residual-RL combination: ``(clip(reference + alpha * r, -1, 1), unclipped sum)``.

    It acts on normalised actions: the residual is first clipped to its range,
    ``r = clip(residual, -1, 1)``; ``alpha`` broadcasts (a float, or one per agent and channel).
    """
    raw = reference + alpha * np.clip(residual, -1.0, 1.0)
    return np.clip(raw, -1.0, 1.0), raw


__all__ = [
    "FormationPolicyBase",
    "agent_actions",
    "residual_action",
    "FOLLOWER_OBS",
    "LEADER",
    "LEADER_OBS",
    "OBS_LIMIT",
    "POSE",
    "VEL",
    "Z",
    "ActionScale",
    "StateLayout",
    "action_scale",
    "agent_names",
    "follower_name",
    "torque_mask",
]
