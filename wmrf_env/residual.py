"""Residual RL on top of the paper's reference policy.

Executed action = reference action + ``alpha * residual``, saturated after the sum. Two levels:

* ``level="torque"`` (default): the residual acts on the torque. For a robot in torque mode
  it is added to the reference's (normalised) ATSMC torque action and the sum is clipped to
  [-1, 1]; for the leader in velocity mode (the env's inner ATSMC loop) it becomes a torque
  offset ``alpha * residual * u_max`` (N) added to the ATSMC output inside the step; the
  applied torque is then clipped at the actuator limit ``u_max`` (the v1 envs; the v0 envs
  apply it unlimited).
* ``level="velocity"``: the residual is added to the MPC's (normalised) velocity command.

``alpha`` is per agent (a float applies to all) and can ramp up linearly over
``alpha_warmup_steps`` calls of ``step`` (vector steps of the batched wrapper, each
``num_envs`` env steps). ``observe_reference`` appends the reference's normalised
actions to the observation. The residual is clipped to its range [-1, 1] first, on every
path. ``info`` carries ``reference_action``, ``residual`` (as applied), ``residual_clipped``
(the given residual was outside its range) and ``clipped`` (the amount removed by the
saturation of the sum). A zero residual reproduces the reference
policy exactly (tested).

The default ``alpha`` applies to every agent; with velocity-mode followers (the default
formation env) give the followers 0, e.g. ``alpha=[0.3, 0, 0]``, or use torque-mode followers.

Wrappers: :class:`ResidualEnv` (Gymnasium ``LeaderTrackingEnv`` / ``FormationEnv``),
:class:`ResidualParallelEnv` (PettingZoo), :class:`ResidualVectorEnv` (the batched env, with
:meth:`ResidualVectorEnv.as_sb3` for Stable-Baselines3).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal, get_args

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import VectorEnv, VectorWrapper
from gymnasium.vector.utils import batch_space
from pettingzoo.utils.wrappers import BaseParallelWrapper

from baselines.mpc import MPCConfig
from baselines.policy import ReferencePolicy
from baselines.predictor import PredictorConfig
from baselines.reference import RecoveryConfig
from wmrf_env._validation import (
    check_int,
    check_nonnegative,
    check_positive,
    check_range,
    config_field,
)
from wmrf_env.dynamics import POSE, VEL
from wmrf_env.interface import OBS_LIMIT
from wmrf_env.robots.atsmc import ATSMCConfig
from wmrf_env.vector import FormationVectorEnv

Level = Literal["torque", "velocity", "both"]
LEVELS: tuple[str, ...] = get_args(Level)
Reward = Literal["env", "tracking"]
REWARDS: tuple[str, ...] = get_args(Reward)

#: the residual observation of the leader (``observe_controller``): name (unit) / scale
CONTROLLER_OBS: tuple[tuple[str, float], ...] = (
    ("F_hat_1 / u_max_1 (ATSMC disturbance estimate, eq. (27))", 1.0),
    ("F_hat_2 / u_max_2", 1.0),
    ("s_1 (m/s), sliding variable of eq. (25)", 0.1),
    ("s_2 (rad/s)", 0.1),
    ("E_1, integral of sig^gamma(e) of eq. (24)", 1.0),
    ("E_2", 1.0),
    ("v^d (m/s), the velocity command the ATSMC tracks (MPC + ramp + velocity residual)", 2.0),
    ("w^d (rad/s)", 2.0),
    ("v - v^d (m/s)", 0.1),
    ("w - w^d (rad/s)", 0.1),
    ("reference pose 0.5 s ahead, body-frame x (m)", 1.0),
    ("reference pose 0.5 s ahead, body-frame y (m)", 1.0),
    ("reference pose 0.5 s ahead, heading relative to the leader's (rad)", 1.0),
    ("reference pose 1 s ahead, body-frame x (m)", 1.0),
    ("reference pose 1 s ahead, body-frame y (m)", 1.0),
    ("reference pose 1 s ahead, heading relative to the leader's (rad)", 1.0),
    ("k_I I (rad/s), the integral action's lowering of the w command (0 without it)", 0.1),
)
_AHEAD = (0.5, 1.0)  # s, horizons of the reference pose ahead


@dataclass(frozen=True)
class ResidualConfig:
    """How the residual is combined with the reference policy (see the module docstring).

    ``mpc`` and ``atsmc`` configure the reference (its ``T`` and the ATSMC's ``dt`` are the
    env's, see :class:`~baselines.policy.ReferencePolicy`); a mapping of fields (a JSON object)
    is accepted and built into the config.
    """

    alpha: float | tuple[float, ...] = 0.3  # float, or one per agent (leader first)
    level: Level = "torque"  # "torque", "velocity" or "both"
    alpha_warmup_steps: int = 0  # linear ramp of alpha from 0 over this many env steps
    observe_reference: bool = True  # append the reference's normalised actions to obs
    compensation: bool = True  # the reference's adaptive law on (False: "without")
    mpc: MPCConfig = field(default_factory=MPCConfig)  # the reference's MPCs
    atsmc: ATSMCConfig = field(default_factory=ATSMCConfig)  # the reference's ATSMC gains
    velocity_scale: tuple[float, float] = (0.1, 0.1)  # m/s, rad/s: torque robots' v channel
    bias_rate: float = 0.0  # 1/s; > 0: the action is the rate of a bounded bias
    observe_controller: bool = False  # append the leader's CONTROLLER_OBS
    reward: Reward = "env"  # "env": the env's reward; "tracking": see tracking_reward
    reward_after: float = 5.0  # s, the tracking reward counts from this time on
    reward_error_scale: float = 0.01  # m, sigma of the tracking reward
    reward_exponent: float = 1.0  # p of (|e_xy| / sigma)^p: 1 fits a mean of episode RMSEs
    residual_effort_weight: float = 0.1  # weight of the residual's squared magnitude
    lateral_integral: float = 0.0  # the reference's integral action (ReferencePolicy)
    lateral_window: float = 0.1  # m
    #: the followers' leader predictor of the reference (baselines.predictor); None: none
    predictor: PredictorConfig | None = None
    #: the followers' recovery mode of the reference (baselines.reference.RecoveryConfig)
    recovery: RecoveryConfig | None = None
    #: followers (SharedFollowerVecEnv, the bench): append the age (s) of the leader state
    #: each follower holds over the link (its time stamp) to its observation
    observe_link_age: bool = False
    #: followers: > 0 scales each follower's residual by the age gate (s), see
    #: :meth:`age_gate_factor`; 0: no gate. Needs ``observe_link_age``.
    age_gate: float = 0.0

    def __post_init__(self) -> None:
        for name, cls in (("mpc", MPCConfig), ("atsmc", ATSMCConfig)):
            config_field(self, name, cls, where=f"residual.{name}", optional=False)
        config_field(self, "predictor", PredictorConfig, where="residual.predictor")
        config_field(self, "recovery", RecoveryConfig, where="residual.recovery")
        a = np.atleast_1d(np.asarray(self.alpha, dtype=float))
        if a.ndim != 1 or a.size == 0 or not np.all(np.isfinite(a)) or np.any(a < 0):
            raise ValueError(f"alpha must be >= 0 (a float or one per agent), got {self.alpha!r}")
        if self.level not in LEVELS:
            raise ValueError(f"level must be one of {LEVELS}, got {self.level!r}")
        if self.reward not in REWARDS:
            raise ValueError(f"reward must be one of {REWARDS}, got {self.reward!r}")
        check_int("alpha_warmup_steps", self.alpha_warmup_steps, 0)
        vs = np.asarray(self.velocity_scale, dtype=float)
        if vs.shape != (2,) or not np.all(np.isfinite(vs)) or np.any(vs < 0):
            raise ValueError(
                f"velocity_scale must be two values >= 0 (m/s, rad/s), got {self.velocity_scale!r}"
            )
        object.__setattr__(self, "velocity_scale", (float(vs[0]), float(vs[1])))
        check_nonnegative("bias_rate", self.bias_rate)
        check_nonnegative("reward_after", self.reward_after)
        check_positive("reward_error_scale", self.reward_error_scale)
        check_positive("reward_exponent", self.reward_exponent)
        check_nonnegative("residual_effort_weight", self.residual_effort_weight)
        check_nonnegative("lateral_integral", self.lateral_integral)
        check_nonnegative("lateral_window", self.lateral_window)
        check_range("age_gate", self.age_gate, 0.0, 10.0)
        if self.age_gate > 0 and not self.observe_link_age:
            raise ValueError(
                f"age_gate={self.age_gate!r} needs observe_link_age=true: the gate uses the "
                "age of the leader state each follower holds, which it must then observe"
            )
        if self.age_gate > 0 and self.predictor is not None and self.predictor.horizon == "age":
            raise ValueError(
                "age_gate needs a predictor with a fixed horizon (the delay it assumes), "
                "got horizon='age'"
            )

    @property
    def channels(self) -> tuple[str, ...]:
        """The residual's channels per robot, in action order: 2 entries each."""
        return ("torque", "velocity") if self.level == "both" else (self.level,)

    @property
    def action_dim(self) -> int:
        """Residual entries per robot (2 per channel)."""
        return 2 * len(self.channels)

    def age_gate_factor(self, age, dt: float) -> np.ndarray:
        """The followers' residual gate for leader states ``age`` s old (one per formation).

        ``clip((|age - tau| - dt / 2) / age_gate, 0, 1)``, with ``tau`` the delay the
        reference's predictor assumes (its ``horizon``; 0 without a predictor) and ``dt`` the
        env step (the link's resolution): 0 where the held state is exactly as old as the
        reference assumes, so the residual leaves the reference alone there, and 1 once
        the age is ``age_gate`` s off. All ones when ``age_gate`` is 0.
        """
        age = np.asarray(age, dtype=float)
        if self.age_gate == 0:
            return np.ones_like(age)
        tau = 0.0 if self.predictor is None else float(self.predictor.horizon)
        return np.clip((np.abs(age - tau) - 0.5 * dt) / self.age_gate, 0.0, 1.0)

    def reference_policy(
        self, cfg, batch: int, follower_mpc: MPCConfig | None = None
    ) -> ReferencePolicy:
        """The reference policy this setup names, for env config ``cfg`` and ``batch`` envs.

        Its MPC, ATSMC, compensation, integral action, the followers' predictor and recovery.
        """
        return ReferencePolicy(
            cfg,
            self.mpc,
            self.atsmc,
            compensation=self.compensation,
            batch=batch,
            lateral_integral=self.lateral_integral,
            lateral_window=self.lateral_window,
            follower_mpc=follower_mpc,
            predictor=self.predictor,
            recovery=self.recovery,
        )


def tracking_reward(
    residual: ResidualConfig, error: np.ndarray, t: np.ndarray, applied: np.ndarray, dt: float
) -> np.ndarray:
    """The residual's ``reward="tracking"``: ``-dt ((|e_xy| / sigma)^p [t >= t0] + w |r|^2)``.

    ``error`` (B, >= 2) is the leader's position error (m), ``t`` (B,) the time after the step
    (s), ``applied`` (B, k) the residual as scaled into the actions (``alpha r``, fractions of
    the channels' ranges), ``dt`` the env step. The tracking term is the evaluated metric's
    (the leader RMSE after ``reward_after``), the effort term penalises the residual only,
    never the reference's own torque. With ``p = 1`` (default) an episode's return is
    proportional to its mean error norm, close to its RMSE, so the summed return weighs the
    episodes as the metric (a mean of per-episode RMSEs) does; ``p = 2`` sums squared errors,
    which the episodes with the largest errors dominate.
    """
    en = np.hypot(error[:, 0], error[:, 1]) / residual.reward_error_scale
    track = np.where(t >= residual.reward_after, en**residual.reward_exponent, 0.0)
    effort = residual.residual_effort_weight * np.sum(applied**2, axis=1)
    return -dt * (track + effort)


def _body_pose_ahead(leader: np.ndarray, ref_pose: np.ndarray, ref_vel: np.ndarray) -> np.ndarray:
    """The reference pose ``h`` ahead (constant-velocity arc) in the leader's body frame."""
    out = []
    th = leader[:, 2]
    c, s = np.cos(th), np.sin(th)
    for h in _AHEAD:
        v, w = ref_vel[:, 0], ref_vel[:, 1]
        th_r = ref_pose[:, 2]
        dth = w * h
        # exact arc of the unicycle (its straight-line limit where w h is small)
        small = np.abs(dth) < 1e-9
        ws = np.where(small, 1.0, w)
        dx = np.where(small, v * h * np.cos(th_r), v / ws * (np.sin(th_r + dth) - np.sin(th_r)))
        dy = np.where(small, v * h * np.sin(th_r), -v / ws * (np.cos(th_r + dth) - np.cos(th_r)))
        px = ref_pose[:, 0] + dx - leader[:, 0]
        py = ref_pose[:, 1] + dy - leader[:, 1]
        rel = np.arctan2(np.sin(th_r + dth - th), np.cos(th_r + dth - th))
        out += [c * px + s * py, -s * px + c * py, rel]
    return np.stack(out, axis=1)


class ResidualController:
    """Reference policy + combination rule for B envs of one formation config.

    It acts on the env's global state (``full_state()``), like the reference policy, so the
    same object serves the wrappers below and the benchmark. ``follower_mpc`` sets the
    followers' MPCs apart from ``residual.mpc`` (None: the same). Per step: :meth:`reference`
    (the reference's actions and the controller features for ``state``), then
    :meth:`combine` (the executed actions for a residual).
    """

    def __init__(
        self,
        env_config,
        residual: ResidualConfig,
        batch: int,
        follower_mpc: MPCConfig | None = None,
    ) -> None:
        cfg = env_config
        self.cfg, self.res, self.B = cfg, residual, batch
        self.R = 1 + cfg.n_followers
        self.k = residual.action_dim
        a = np.atleast_1d(np.asarray(residual.alpha, dtype=float))
        if a.size == 1:
            a = np.full(self.R, a[0])
        if a.size != self.R:
            raise ValueError(f"alpha must have 1 or {self.R} entries, got {a.size}")
        self.alpha = a
        # what each robot's model takes as its command: "velocity" or "torque"
        modes = [cfg.leader_model.command] + [cfg.follower_model.command] * cfg.n_followers
        self.torque = np.array([m == "torque" for m in modes])
        if "torque" in residual.channels:
            for i, m in enumerate(modes[1:]):
                if m == "velocity" and a[1 + i] > 0:
                    raise ValueError(
                        f"level={residual.level!r}: the torque channel of a velocity-mode "
                        "follower is not supported; set its alpha to 0 or use "
                        "follower_action='torque'"
                    )
        if residual.observe_controller and not self.torque[0]:
            raise ValueError(
                "observe_controller needs a torque-mode leader (the policy's ATSMC); got "
                f"leader_action={cfg.leader_model.command!r}"
            )
        self.offset_leader = "torque" in residual.channels and not self.torque[0]
        self.policy = residual.reference_policy(cfg, batch, follower_mpc)
        self.u_max = np.asarray(cfg.u_max)
        self.dt = cfg.resolved_step_dt
        self.steps = 0  # env steps (over the batch) taken, for the warm-up
        self.a_ref = np.zeros((batch, self.R, 2))
        self.features = np.zeros((batch, self.n_features))
        self.reset()

    @property
    def n_features(self) -> int:
        """Entries appended to the observation: reference actions, controller obs, residual."""
        n = 2 * self.R if self.res.observe_reference else 0
        if self.res.observe_controller:
            n += len(CONTROLLER_OBS) + self.k
        return n

    @property
    def n_leader_features(self) -> int:
        """Entries of :meth:`leader_features`: those of the leader alone."""
        return self.n_features - (2 * (self.R - 1) if self.res.observe_reference else 0)

    def feature_bounds(self, leader: bool = True) -> np.ndarray:
        """Bounds (symmetric) of the features: 1 for actions and residuals, else ``OBS_LIMIT``.

        ``leader=False``: those of a follower's observation (the reference's actions only).
        """
        ref = np.ones(2 * self.R if self.res.observe_reference else 0)
        if not leader or not self.res.observe_controller:
            return ref
        return np.concatenate([ref, np.full(len(CONTROLLER_OBS), OBS_LIMIT), np.ones(self.k)])

    def leader_features(self) -> np.ndarray:
        """(B, n_leader_features) float32: the features as a leader-only env has them.

        The reference's action of the leader only, then the controller observation and the
        previous residual; equal to :attr:`features` without followers.
        """
        f = self.features
        if self.res.observe_reference and self.R > 1:
            f = np.concatenate([f[:, :2], f[:, 2 * self.R :]], axis=1)
        return np.clip(f, -OBS_LIMIT, OBS_LIMIT).astype(np.float32)

    def reset(self, envs=None) -> None:
        """New episodes: all envs, or those in ``envs``."""
        self.policy.reset(envs)
        if envs is None:
            self.bias = np.zeros((self.B, self.R, self.k))
            self.last = np.zeros((self.B, self.R, self.k))  # previous residual, as applied
        else:
            self.bias[envs] = 0.0
            self.last[envs] = 0.0

    def scale(self) -> np.ndarray:
        w = self.res.alpha_warmup_steps
        f = 1.0 if w == 0 else min(1.0, self.steps / w)
        return f * self.alpha

    def reference(
        self,
        state: np.ndarray,
        follower_view: np.ndarray | None = None,
        leader_age: np.ndarray | None = None,
    ) -> np.ndarray:
        """Compute (and cache) the reference's normalised actions (B, R, 2) for ``state``.

        ``follower_view`` and ``leader_age`` are the leader as the followers hold it and its
        age (the env's ``follower_view()``, ``link_age()``). The observation features
        (:attr:`features`) are computed for the same state.
        """
        s = np.asarray(state, dtype=float).reshape(self.B, -1)
        if leader_age is not None:
            self.policy.leader_age = np.asarray(leader_age, dtype=float).reshape(self.B)
        acts = self.policy(s, follower_view)
        self.a_ref = np.stack([acts[k] for k in self.policy.agents], axis=1)
        parts = []
        if self.res.observe_reference:
            parts.append(np.clip(self.a_ref.reshape(self.B, -1), -1, 1))
        if self.res.observe_controller:
            parts += [self._controller_obs(s), self.last[:, 0]]
        self.features = np.concatenate(parts, axis=1) if parts else np.zeros((self.B, 0))
        return self.a_ref

    def _controller_obs(self, state: np.ndarray) -> np.ndarray:
        p = self.policy
        leader, _, ref = p.layout.split(state)
        vel = leader[:, VEL]
        raw = np.concatenate(
            [
                p.tstate.F_hat[:, 0] / self.u_max,
                p.s[:, 0],
                p.tstate.E[:, 0],
                p.vd[:, 0],
                vel - p.vd[:, 0],
                _body_pose_ahead(leader[:, POSE], ref.pose, ref.vel),
                (p.lateral_integral * p.lateral_sum)[:, None],
            ],
            axis=1,
        )
        return raw / np.array([sc for _, sc in CONTROLLER_OBS])

    def combine(self, residual: np.ndarray):
        """``(executed actions (B, R, 2), leader torque offset (B, 2) or None, info)``.

        The velocity channel of a torque-mode robot is set on the policy's ATSMC command, so
        it acts from the next call of :meth:`reference` on (one env step later).
        """
        given = np.asarray(residual, dtype=float).reshape(self.B, self.R, self.k)
        if not np.all(np.isfinite(given)):
            raise ValueError("residual actions must be finite")
        r = np.clip(given, -1.0, 1.0)  # the residual's range, on every path
        if self.res.bias_rate > 0:  # the action is the rate of a bias bounded to [-1, 1]
            self.bias = np.clip(self.bias + self.res.bias_rate * self.dt * r, -1.0, 1.0)
            r = self.bias.copy()
        al = self.scale()[None, :, None]
        self.steps += self.B
        self.last = r.copy()
        applied = al * r
        offset = None
        raw = self.a_ref.copy()
        for c, name in enumerate(self.res.channels):
            part = applied[..., 2 * c : 2 * c + 2]
            if name == "torque":
                if self.offset_leader:
                    # the leader's residual becomes a torque offset (N) in the env's inner loop
                    offset = part[:, 0] * self.u_max
                raw = raw + np.where(self.torque[None, :, None], part, 0.0)
            else:
                # torque-mode robots: a physical offset on the ATSMC's command (next step);
                # velocity-mode robots: on the normalised MPC command (now)
                vs = np.asarray(self.res.velocity_scale)
                self.policy.velocity_offset = np.where(self.torque[None, :, None], part * vs, 0.0)
                raw = raw + np.where(self.torque[None, :, None], 0.0, part)
        out = np.clip(raw, -1.0, 1.0)
        clipped = np.abs(raw - out)
        info = {
            "reference_action": self.a_ref.copy(),
            "residual": r.copy(),  # as applied (clipped to [-1, 1]; the bias if bias_rate)
            "residual_clipped": np.any(given != np.clip(given, -1.0, 1.0), axis=-1),
            "clipped": clipped,
        }
        return out, offset, info

    def reward(self, error: np.ndarray, t: np.ndarray) -> np.ndarray:
        """:func:`tracking_reward` of the latest :meth:`combine` (leader's residual)."""
        applied = self.scale()[0] * self.last[:, 0]
        return tracking_reward(self.res, error, t, applied, self.dt)


def _augmented_box(space: spaces.Box, core: ResidualController, leader: bool = True) -> spaces.Box:
    """``space`` with the residual features appended (their bounds in :meth:`feature_bounds`)."""
    f = core.feature_bounds(leader)
    return spaces.Box(
        np.concatenate([space.low, -f]).astype(np.float32),
        np.concatenate([space.high, f]).astype(np.float32),
        dtype=np.float32,
    )


def _features(core: ResidualController) -> np.ndarray:
    return np.clip(core.features, -OBS_LIMIT, OBS_LIMIT).astype(np.float32)


def _residual_box(core: ResidualController, n_agents: int) -> spaces.Box:
    return spaces.Box(-1.0, 1.0, (n_agents * core.k,), np.float32)


class ResidualEnv(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Residual wrapper for ``LeaderTrackingEnv`` / ``FormationEnv`` (Gymnasium).

    The agent's action is the residual: the env's action space with ``level`` "torque" or
    "velocity", twice its entries per robot with "both" (``[torque, velocity]`` per robot).
    Observations gain the residual features. The executed action goes through every wrapper
    below this one (time limits, reward transforms, checkers); a torque offset is set on the
    base env as a held input
    (:meth:`~wmrf_env.envs.formation_env.LeaderTrackingEnv.set_leader_torque_offset`).
    """

    def __init__(self, env: gym.Env, residual: ResidualConfig | None = None) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, residual=residual)
        gym.Wrapper.__init__(self, env)
        self.res = residual or ResidualConfig()
        self.core = ResidualController(env.unwrapped.config, self.res, 1)  # type: ignore[attr-defined]
        self.observation_space = _augmented_box(env.observation_space, self.core)  # type: ignore[arg-type]
        self.action_space = _residual_box(self.core, self.core.R)

    def _aug(self, obs):
        return np.concatenate([obs, _features(self.core)[0]])

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.core.reset()
        self.core.reference(
            self.env.unwrapped.full_state(),
            self.env.unwrapped.follower_view(),
            self.env.unwrapped.link_age(),
        )
        return self._aug(obs), info

    def step(self, action):
        out, offset, rinfo = self.core.combine(action)
        base = self.env.unwrapped
        if self.core.offset_leader:
            base.set_leader_torque_offset(offset)
        obs, r, term, trunc, info = self.env.step(out.reshape(-1))
        if self.res.reward == "tracking":
            le = info.get("leader_0", info)  # FormationEnv infos are per agent
            r = float(self.core.reward(le["tracking_error"][None], np.array([le["t"]]))[0])
        info = dict(info, **{k: v[0] for k, v in rinfo.items()})
        if not (term or trunc):
            self.core.reference(base.full_state(), base.follower_view(), base.link_age())
        return self._aug(obs), r, term, trunc, info


class ResidualParallelEnv(BaseParallelWrapper):
    """Residual wrapper for the PettingZoo ``FormationParallelEnv``.

    Each agent's action is its residual (2 entries per channel). The leader's observation
    gains the residual features; the followers' gain the reference's actions when
    ``observe_reference``. With ``reward="tracking"`` the leader's reward is
    :func:`tracking_reward`. The executed actions go through every wrapper below this one.
    """

    def __init__(self, env, residual: ResidualConfig | None = None) -> None:
        super().__init__(env)
        self.res = residual or ResidualConfig()
        self.core = ResidualController(env.unwrapped.config, self.res, 1)
        self._obs_spaces = {
            a: _augmented_box(env.observation_space(a), self.core, leader=i == 0)
            for i, a in enumerate(env.possible_agents)
        }
        self._act_spaces = {a: _residual_box(self.core, 1) for a in env.possible_agents}

    @property
    def agents(self):
        return self.env.agents

    @property
    def possible_agents(self):
        return self.env.possible_agents

    @property
    def metadata(self):
        return self.env.metadata

    def observation_space(self, agent):
        return self._obs_spaces[agent]

    def action_space(self, agent):
        return self._act_spaces[agent]

    def _aug(self, obs):
        f = _features(self.core)[0]
        k_ref = 2 * self.core.R if self.res.observe_reference else 0
        lead = self.possible_agents[0]
        return {a: np.concatenate([o, f if a == lead else f[:k_ref]]) for a, o in obs.items()}

    def reset(self, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options=options)
        self.core.reset()
        self.core.reference(
            self.env.unwrapped.full_state(),
            self.env.unwrapped.follower_view(),
            self.env.unwrapped.link_age(),
        )
        return self._aug(obs), infos

    def step(self, actions):
        agents = self.possible_agents
        res = np.stack([np.asarray(actions[a], dtype=float) for a in agents])
        out, offset, rinfo = self.core.combine(res)
        base = self.env.unwrapped
        if self.core.offset_leader:
            base.set_leader_torque_offset(offset)
        acts = {a: out[0, i] for i, a in enumerate(agents)}
        obs, rew, term, trunc, infos = self.env.step(acts)
        if self.res.reward == "tracking" and agents[0] in infos:
            le = infos[agents[0]]
            rew = dict(rew)
            rew[agents[0]] = float(
                self.core.reward(le["tracking_error"][None], np.array([le["t"]]))[0]
            )
        for i, a in enumerate(agents):
            infos[a] = dict(infos[a], **{k: v[0, i] for k, v in rinfo.items()})
        if self.env.agents:
            self.core.reference(base.full_state(), base.follower_view(), base.link_age())
        return self._aug(obs), rew, term, trunc, infos

    def full_state(self):
        return self.env.unwrapped.full_state()


class ResidualVectorEnv(VectorWrapper):
    """Residual wrapper around B batched envs (same-step autoreset), for training.

    ``ResidualVectorEnv(venv, residual)`` wraps a :class:`~wmrf_env.vector.FormationVectorEnv`
    (possibly wrapped) built with ``autoreset_mode="same_step"``;
    ``ResidualVectorEnv(num_envs, residual, **env_kwargs)`` builds that env. ``step(residuals
    (B, A))`` returns ``(obs, rewards, terminated, truncated, infos)`` like the wrapped env;
    :meth:`as_sb3` gives an SB3 ``VecEnv``. The appended features of ``final_obs`` are the
    controller's at the finished episode's last step.
    """

    def __init__(
        self,
        env: VectorEnv | int,
        residual: ResidualConfig | None = None,
        **env_kwargs: Any,
    ) -> None:
        if isinstance(env, VectorEnv):
            if env_kwargs:
                raise TypeError(
                    f"env keywords {sorted(env_kwargs)} apply only when building the env "
                    "(pass num_envs instead of an env)"
                )
            venv = env
        else:
            env_kwargs["autoreset_mode"] = "same_step"
            venv = FormationVectorEnv(env, **env_kwargs)
        base = venv.unwrapped
        if not isinstance(base, FormationVectorEnv) or base.autoreset != "same_step":
            raise ValueError(
                "ResidualVectorEnv needs a FormationVectorEnv with autoreset_mode='same_step'"
            )
        super().__init__(venv)
        self.venv = venv
        self.base = base
        self.config = base.config
        self.res = residual or ResidualConfig()
        self.core = ResidualController(base.config, self.res, venv.num_envs)
        self.single_observation_space = _augmented_box(
            venv.single_observation_space,  # type: ignore[arg-type]
            self.core,
        )
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        n_agents = int(np.prod(venv.single_action_space.shape)) // 2  # type: ignore[arg-type]
        self.single_action_space = _residual_box(self.core, n_agents)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

    def _aug(self, obs, feats):
        return np.concatenate([obs, feats], axis=1)

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.core.reset()
        self.core.reference(self.base.full_state(), self.base.follower_view(), self.base.link_age())
        return self._aug(obs, _features(self.core)), info

    def step(self, actions):
        out, offset, rinfo = self.core.combine(actions)
        if self.core.offset_leader:
            self.base.set_leader_torque_offset(offset)
        obs, r, term, trunc, info = self.env.step(out.reshape(self.num_envs, -1))
        done = term | trunc
        if self.res.reward == "tracking":
            e, t = np.array(info["tracking_error"]), np.array(info["t"])
            for i in np.flatnonzero(done):  # same-step autoreset: the finished episode's step
                fi = info["final_info"][i]
                e[i], t[i] = fi["tracking_error"], fi["t"]
            r = self.core.reward(e, t)
        if done.any():
            idx = np.flatnonzero(done)
            before = _features(self.core)  # the finished episodes' last features
            self.core.reset(idx)
            fo = info["final_obs"]
            for i in idx:
                fo[i] = np.concatenate([fo[i], before[i]])
        self.core.reference(self.base.full_state(), self.base.follower_view(), self.base.link_age())
        info.update(rinfo)
        return self._aug(obs, _features(self.core)), r, term, trunc, info

    def full_state(self):
        return self.base.full_state()

    def as_sb3(self):
        from wmrf_env.sb3 import ResidualSB3VecEnv

        return ResidualSB3VecEnv(self)


__all__ = [
    "CONTROLLER_OBS",
    "ResidualConfig",
    "ResidualController",
    "ResidualEnv",
    "ResidualParallelEnv",
    "ResidualVectorEnv",
    "tracking_reward",
]
