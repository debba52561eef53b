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

from collections.abc import Mapping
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
from wmrf_env._validation import check_int, from_mapping
from wmrf_env.interface import residual_action
from wmrf_env.robots.atsmc import ATSMCConfig
from wmrf_env.vector import FormationVectorEnv

Level = Literal["torque", "velocity"]
LEVELS: tuple[str, ...] = get_args(Level)


@dataclass(frozen=True)
class ResidualConfig:
    """How the residual is combined with the reference policy.

    ``mpc`` and ``atsmc`` configure the reference (its ``T`` and the ATSMC's ``dt`` are the
    env's, see :class:`~baselines.policy.ReferencePolicy`); a mapping of fields (a JSON object)
    is accepted and built into the config.
    """

    alpha: float | tuple[float, ...] = 0.3  # float, or one per agent (leader first)
    level: Level = "torque"  # "torque" or "velocity"
    alpha_warmup_steps: int = 0  # linear ramp of alpha from 0 over this many env steps
    observe_reference: bool = True  # append the reference's normalised actions to obs
    compensation: bool = True  # the reference's adaptive law on (False: "without")
    mpc: MPCConfig = field(default_factory=MPCConfig)  # the reference's MPCs
    atsmc: ATSMCConfig = field(default_factory=ATSMCConfig)  # the reference's ATSMC gains

    def __post_init__(self) -> None:
        for name, cls in (("mpc", MPCConfig), ("atsmc", ATSMCConfig)):
            value = getattr(self, name)
            if isinstance(value, Mapping):
                object.__setattr__(self, name, from_mapping(cls, value, where=f"residual.{name}"))
            elif not isinstance(value, cls):
                raise TypeError(f"{name} must be a {cls.__name__} or a mapping, got {value!r}")
        a = np.atleast_1d(np.asarray(self.alpha, dtype=float))
        if a.ndim != 1 or a.size == 0 or not np.all(np.isfinite(a)) or np.any(a < 0):
            raise ValueError(f"alpha must be >= 0 (a float or one per agent), got {self.alpha!r}")
        if self.level not in LEVELS:
            raise ValueError(f"level must be one of {LEVELS}, got {self.level!r}")
        check_int("alpha_warmup_steps", self.alpha_warmup_steps, 0)


class _ResidualCore:
    """Reference policy + combination rule for B envs of one formation config."""

    def __init__(self, env_config, residual: ResidualConfig, batch: int) -> None:
        cfg = env_config
        self.cfg, self.res, self.B = cfg, residual, batch
        self.R = 1 + cfg.n_followers
        a = np.atleast_1d(np.asarray(residual.alpha, dtype=float))
        if a.size == 1:
            a = np.full(self.R, a[0])
        if a.size != self.R:
            raise ValueError(f"alpha must have 1 or {self.R} entries, got {a.size}")
        self.alpha = a
        # what each robot's model takes as its command: "velocity" or "torque"
        modes = [cfg.leader_model.command] + [cfg.follower_model.command] * cfg.n_followers
        if residual.level == "velocity" and any(m != "velocity" for m in modes):
            raise ValueError("level='velocity' needs every robot in velocity mode")
        if residual.level == "torque":
            for i, m in enumerate(modes[1:]):
                if m == "velocity" and a[1 + i] > 0:
                    raise ValueError(
                        "level='torque' on a velocity-mode follower is not supported; set its "
                        "alpha to 0 or use follower_action='torque'"
                    )
        self.offset_leader = residual.level == "torque" and modes[0] == "velocity"
        self.policy = ReferencePolicy(
            cfg,
            residual.mpc,
            residual.atsmc,
            compensation=residual.compensation,
            batch=batch,
        )
        self.u_max = np.asarray(cfg.u_max)
        self.steps = 0
        self.a_ref = np.zeros((batch, self.R, 2))

    def scale(self) -> np.ndarray:
        w = self.res.alpha_warmup_steps
        f = 1.0 if w == 0 else min(1.0, self.steps / w)
        return f * self.alpha

    def reference(self, state: np.ndarray) -> np.ndarray:
        """Compute (and cache) the reference's normalised actions (B, R, 2) for ``state``."""
        acts = self.policy(np.asarray(state, dtype=float).reshape(self.B, -1))
        self.a_ref = np.stack([acts[k] for k in self.policy.agents], axis=1)
        return self.a_ref

    def combine(self, residual: np.ndarray):
        """``(executed actions (B, R, 2), leader torque offset (B, 2) or None, info)``."""
        given = np.asarray(residual, dtype=float).reshape(self.B, self.R, 2)
        if not np.all(np.isfinite(given)):
            raise ValueError("residual actions must be finite")
        r = np.clip(given, -1.0, 1.0)  # the residual's range, on every path
        al = self.scale()[None, :, None]
        self.steps += 1
        if self.offset_leader:
            # the leader's residual becomes a torque offset (N) inside the env's inner loop
            al = al.copy()
            offset = al[:, 0] * r[:, 0] * self.u_max
            al[:, 0] = 0.0
        else:
            offset = None
        out, raw = residual_action(self.a_ref, r, al)
        clipped = np.abs(raw - out)
        if offset is not None:
            clipped[:, 0] = 0.0  # the env reports the torque saturation itself
        info = {
            "reference_action": self.a_ref.copy(),
            "residual": r.copy(),  # as applied (clipped to [-1, 1])
            "residual_clipped": np.any(given != r, axis=-1),
            "clipped": clipped,
        }
        return out, offset, info


def _augmented_box(space: spaces.Box, k: int) -> spaces.Box:
    """``space`` with ``k`` more entries in [-1, 1] (the reference's normalised actions)."""
    low = np.concatenate([space.low, -np.ones(k, np.float32)])
    high = np.concatenate([space.high, np.ones(k, np.float32)])
    return spaces.Box(low, high, dtype=np.float32)


class ResidualEnv(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Residual wrapper for ``LeaderTrackingEnv`` / ``FormationEnv`` (Gymnasium).

    The agent's action (same space as the env's) is the residual. Observations gain the
    reference's normalised actions when ``observe_reference``. The executed action goes
    through every wrapper below this one (time limits, reward transforms, checkers); a
    torque offset is set on the base env as a held input
    (:meth:`~wmrf_env.envs.formation_env.LeaderTrackingEnv.set_leader_torque_offset`).
    """

    def __init__(self, env: gym.Env, residual: ResidualConfig | None = None) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, residual=residual)
        gym.Wrapper.__init__(self, env)
        self.res = residual or ResidualConfig()
        self.core = _ResidualCore(env.unwrapped.config, self.res, 1)  # type: ignore[attr-defined]
        n_ref = 2 * self.core.R if self.res.observe_reference else 0
        self.observation_space = _augmented_box(env.observation_space, n_ref)  # type: ignore[arg-type]
        self.action_space = env.action_space

    def _aug(self, obs):
        if not self.res.observe_reference:
            return obs
        ref = np.clip(self.core.a_ref.reshape(-1), -1, 1).astype(np.float32)
        return np.concatenate([obs, ref])

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.core.policy.reset()
        self.core.reference(self.env.unwrapped.full_state())
        return self._aug(obs), info

    def step(self, action):
        out, offset, rinfo = self.core.combine(action)
        base = self.env.unwrapped
        if self.core.offset_leader:
            base.set_leader_torque_offset(offset)
        obs, r, term, trunc, info = self.env.step(out.reshape(-1))
        info = dict(info, **{k: v[0] for k, v in rinfo.items()})
        if not (term or trunc):
            self.core.reference(base.full_state())
        return self._aug(obs), r, term, trunc, info


class ResidualParallelEnv(BaseParallelWrapper):
    """Residual wrapper for the PettingZoo ``FormationParallelEnv``.

    Each agent's action is its residual. The executed actions go through every wrapper below
    this one.
    """

    def __init__(self, env, residual: ResidualConfig | None = None) -> None:
        super().__init__(env)
        self.res = residual or ResidualConfig()
        self.core = _ResidualCore(env.unwrapped.config, self.res, 1)
        k = 2 * self.core.R if self.res.observe_reference else 0
        self._obs_spaces = {
            a: _augmented_box(env.observation_space(a), k) for a in env.possible_agents
        }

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

    def _aug(self, obs):
        if not self.res.observe_reference:
            return obs
        ref = np.clip(self.core.a_ref.reshape(-1), -1, 1).astype(np.float32)
        return {a: np.concatenate([o, ref]) for a, o in obs.items()}

    def reset(self, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options=options)
        self.core.policy.reset()
        self.core.reference(self.env.unwrapped.full_state())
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
        for i, a in enumerate(agents):
            infos[a] = dict(infos[a], **{k: v[0, i] for k, v in rinfo.items()})
        if self.env.agents:
            self.core.reference(base.full_state())
        return self._aug(obs), rew, term, trunc, infos

    def full_state(self):
        return self.env.unwrapped.full_state()


class ResidualVectorEnv(VectorWrapper):
    """Residual wrapper around B batched envs (same-step autoreset), for training.

    ``ResidualVectorEnv(venv, residual)`` wraps a :class:`~wmrf_env.vector.FormationVectorEnv`
    (possibly wrapped) built with ``autoreset_mode="same_step"``;
    ``ResidualVectorEnv(num_envs, residual, **env_kwargs)`` builds that env. ``step(residuals
    (B, A))`` returns ``(obs, rewards, terminated, truncated, infos)`` like the wrapped env;
    :meth:`as_sb3` gives an SB3 ``VecEnv``.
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
        self.core = _ResidualCore(base.config, self.res, venv.num_envs)
        k = 2 * self.core.R if self.res.observe_reference else 0
        self.single_observation_space = _augmented_box(venv.single_observation_space, k)  # type: ignore[arg-type]
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.single_action_space = venv.single_action_space
        self.action_space = venv.action_space

    def _aug(self, obs):
        if not self.res.observe_reference:
            return obs
        ref = np.clip(self.core.a_ref.reshape(self.num_envs, -1), -1, 1).astype(np.float32)
        return np.concatenate([obs, ref], axis=1)

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.core.policy.reset()
        self.core.reference(self.base.full_state())
        return self._aug(obs), info

    def step(self, actions):
        out, offset, rinfo = self.core.combine(actions)
        if self.core.offset_leader:
            self.base.set_leader_torque_offset(offset)
        obs, r, term, trunc, info = self.env.step(out.reshape(self.num_envs, -1))
        done = term | trunc
        if done.any():
            self.core.policy.reset(np.flatnonzero(done))
            if self.res.observe_reference:
                fo = info["final_obs"]
                for i in np.flatnonzero(done):
                    fo[i] = np.concatenate(
                        [fo[i], np.clip(self.core.a_ref[i].reshape(-1), -1, 1).astype(np.float32)]
                    )
        self.core.reference(self.base.full_state())
        info.update(rinfo)
        return self._aug(obs), r, term, trunc, info

    def full_state(self):
        return self.base.full_state()

    def as_sb3(self):
        from wmrf_env.sb3 import ResidualSB3VecEnv

        return ResidualSB3VecEnv(self)


__all__ = ["ResidualConfig", "ResidualEnv", "ResidualParallelEnv", "ResidualVectorEnv"]
