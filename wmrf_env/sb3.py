"""Stable-Baselines3 ``VecEnv`` views of the batched formation envs (needs the ``rl`` extra).

* :class:`FormationSB3VecEnv`: the single-agent views (leader or centralized formation) as a
  native SB3 ``VecEnv`` — no subprocesses, no SuperSuit.
* :class:`SharedFollowerVecEnv`: parameter-shared training of the followers. Each of the
  ``num_envs * n_followers`` slots is one follower of one formation; the leader of every
  formation is driven by the paper's reference policy (batched), optionally with the
  followers' actions replaced by the reference for a fraction of them.

SB3 autoreset convention: a finished env is reset in the step that finished it; its last
observation is ``infos[i]["terminal_observation"]`` and ``infos[i]["TimeLimit.truncated"]``
tells a time-limit end from a termination.
"""

from __future__ import annotations

from typing import Any

import numpy as np

try:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv
except ImportError as exc:  # pragma: no cover - exercised without the extra
    raise ImportError("wmrf_env.sb3 needs stable-baselines3: pip install 'wmrf-env[rl]'") from exc
from gymnasium import spaces

from wmrf_env.formation import slot_distance
from wmrf_env.interface import FOLLOWER_OBS, OBS_LIMIT, residual_action
from wmrf_env.vector import FormationVectorEnv


class _Plumbing(VecEnv):
    """The parts of SB3's ``VecEnv`` interface that act on the one underlying batched env."""

    venv: FormationVectorEnv

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self.venv, attr_name) for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        fn = getattr(self.venv, method_name)
        return [fn(*args, **kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)


class _SameStepSB3(_Plumbing):
    """SB3 ``VecEnv`` over a batched source with same-step autoreset.

    The source has ``reset(seed)`` and ``step(actions)`` returning Gymnasium vector tuples with
    ``final_obs``.
    """

    def _init_source(self, source, observation_space, action_space) -> None:
        self._source = source
        super().__init__(source.num_envs, observation_space, action_space)
        self._actions: np.ndarray | None = None
        self._seed: int | None = None

    def reset(self) -> np.ndarray:
        obs, _ = self._source.reset(seed=self._seed)
        self._seed = None
        return obs

    def seed(self, seed: int | None = None):
        self._seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        obs, rew, term, trunc, info = self._source.step(self._actions)
        infos = _split_infos(info, self.num_envs)
        for i in np.flatnonzero(term | trunc):
            infos[i]["terminal_observation"] = info["final_obs"][i]
            infos[i]["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
        return obs, rew.astype(np.float32), term | trunc, infos


class FormationSB3VecEnv(_SameStepSB3):
    """``FormationVectorEnv`` (same-step autoreset) as an SB3 ``VecEnv``.

    Keyword arguments are those of :class:`~wmrf_env.vector.FormationVectorEnv`.
    """

    def __init__(self, num_envs: int = 1, **kwargs: Any) -> None:
        kwargs["autoreset_mode"] = "same_step"
        self.venv = FormationVectorEnv(num_envs, **kwargs)
        self._init_source(
            self.venv, self.venv.single_observation_space, self.venv.single_action_space
        )


def as_sb3(envs: FormationVectorEnv) -> FormationSB3VecEnv:
    """An SB3 ``VecEnv`` with the settings of a :class:`~wmrf_env.vector.FormationVectorEnv`.

    SB3 does not take a Gymnasium ``VectorEnv`` (it reports that it "expects OpenAI Gym");
    this builds a new :class:`FormationSB3VecEnv` (not a view of ``envs``) with the same
    ``num_envs``, ``view``, config and time limit, with SB3's same-step autoreset.
    """
    if not isinstance(envs, FormationVectorEnv):
        raise TypeError(f"as_sb3 needs a FormationVectorEnv, got {type(envs).__name__}")
    return FormationSB3VecEnv(
        envs.num_envs,
        view=envs.view,
        config=envs.config,
        max_episode_steps=envs._max_episode_steps,
    )


def _split_infos(info: dict[str, Any], n: int) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = [{} for _ in range(n)]
    for k, v in info.items():
        if k.startswith("_") or k in ("final_obs", "final_info"):
            continue
        mask = info.get("_" + k)
        for i in range(n):
            if mask is None or mask[i]:
                out[i][k] = v[i]
    return out


def follower_tracking_reward(
    residual: Any,
    distance: np.ndarray,
    t: np.ndarray,
    applied: np.ndarray,
    dt: float,
    failed_for: np.ndarray,
    floor: float,
) -> np.ndarray:
    """The followers' ``reward="tracking"`` (B, n), with ``residual`` a ``ResidualConfig``.

    The leader's ``tracking_reward`` on the slot distance, plus the failure floor::

        -dt ((|p - p^d| / sigma)^p [t >= t0] + w |alpha r|^2) - t_left (floor / sigma)^p

    ``distance`` (B, n) m from :func:`~wmrf_env.formation.slot_distance`, ``t`` (B,) s after
    the step, ``applied`` (B, n, 2) the scaled residuals, and ``failed_for`` (B,) the seconds
    left in the episodes that ended by a termination this step (0 elsewhere): a lost formation
    earns the ``floor`` distance (the env's ``max_tracking_error``, as ``wmrf bench`` scores it) for
    the rest of its episode, so that ending an episode early never pays.
    """
    en = distance / residual.reward_error_scale
    track = np.where(t[:, None] >= residual.reward_after, en**residual.reward_exponent, 0.0)
    effort = residual.residual_effort_weight * np.sum(applied**2, axis=-1)
    fail = failed_for * (floor / residual.reward_error_scale) ** residual.reward_exponent
    return -dt * (track + effort) - fail[:, None]


class SharedFollowerVecEnv(_Plumbing):
    """Followers of ``num_envs`` formations as ``num_envs * n_followers`` SB3 envs.

    The policy being trained acts for every follower (parameter sharing); each leader is
    driven by the batched reference policy (its motion MPC; ATSMC inner loop in the env).
    Observations are the followers' 12 values (see ``FormationParallelEnv``), rewards the
    followers' own. With ``residual_alpha`` the followers' actions are residuals on the
    reference's formation-MPC commands (``clip(reference + alpha * residual)``, velocity
    level) and each observation gains that follower's reference action (2 values).
    ``reference`` (a :class:`~wmrf_env.residual.ResidualConfig`; its ``alpha`` and channel
    fields are not used) sets the reference policy: its MPC and ATSMC settings,
    ``compensation`` and the followers' leader ``predictor``; None: the paper's; with its
    ``observe_link_age`` each observation ends with the age (s) of the leader state the
    follower holds (after the reference action, if any), with its ``age_gate`` > 0 each
    residual is scaled by :meth:`~wmrf_env.residual.ResidualConfig.age_gate_factor` of that
    age (the reward's residual term sees the scaled one), and with its ``reward="tracking"``
    the rewards are :func:`follower_tracking_reward` on the followers'
    distances from their slots (a lost formation earns the failure floor for the rest of its
    episode). Infos carry each follower's ``formation_error`` and ``slot_distance`` (m) of
    the step, a finished episode's last step included. With the
    env's ``leader_link`` the followers observe, and their reference sees, the leader as
    received. Keyword arguments go to :class:`~wmrf_env.vector.FormationVectorEnv`.
    """

    def __init__(
        self,
        num_envs: int = 1,
        *,
        residual_alpha: float | None = None,
        reference: Any = None,
        **kwargs: Any,
    ) -> None:
        from baselines.policy import ReferencePolicy

        kwargs["autoreset_mode"] = "same_step"
        kwargs["view"] = "formation"
        self.venv = FormationVectorEnv(num_envs, **kwargs)
        self.n = self.venv.config.n_followers
        if self.n < 1:
            raise ValueError("SharedFollowerVecEnv needs n_followers >= 1")
        if residual_alpha is not None and not (np.isfinite(residual_alpha) and residual_alpha >= 0):
            raise ValueError(f"residual_alpha must be >= 0, got {residual_alpha!r}")
        self.alpha = residual_alpha
        self.observe_age = bool(reference is not None and reference.observe_link_age)
        #: the ResidualConfig whose reward="tracking" replaces the env's follower rewards
        self.tracking = (
            reference if reference is not None and reference.reward == "tracking" else None
        )
        self.B = num_envs
        #: the ResidualConfig whose age_gate scales the residual (None: no gate)
        self.gate = reference if reference is not None and reference.age_gate > 0 else None
        self._gate = np.ones((num_envs, 1, 1))
        if reference is None:
            self.policy = ReferencePolicy(self.venv.config, batch=num_envs)
        else:
            self.policy = reference.reference_policy(self.venv.config, num_envs)
        dim = len(FOLLOWER_OBS) + (2 if residual_alpha is not None else 0) + self.observe_age
        obs_space = spaces.Box(-OBS_LIMIT, OBS_LIMIT, (dim,), np.float32)
        act_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        super().__init__(num_envs * self.n, obs_space, act_space)
        self._actions: np.ndarray | None = None
        self._seed: int | list[int] | None = None
        self._ref: np.ndarray | None = None

    def reset_to(self, seeds) -> np.ndarray:
        """Reset formation ``i`` with ``seeds[i]`` (``num_envs`` ints, e.g. validation seeds).

        Returns the followers' observations as :meth:`reset` does.
        """
        self._seed = [int(s) for s in seeds]
        return self.reset()

    def _reference(self) -> None:
        self.policy.leader_age = self.venv.task.link_age()
        self._gate = self._age_gate(self.policy.leader_age)
        acts = self.policy(self.venv.full_state(), self.venv.follower_view())
        self._ref = np.stack([acts[k] for k in self.policy.agents], axis=1)  # (B, 1+n, 2)

    def _age_gate(self, age) -> np.ndarray:
        """(B, 1, 1): the reference config's age gate on the residual (ones without one)."""
        if self.gate is None or age is None:
            return np.ones((self.B, 1, 1))
        dt = self.venv.config.resolved_step_dt
        return self.gate.age_gate_factor(age, dt).reshape(self.B, 1, 1)

    def _follower_obs(
        self, full_obs: np.ndarray, ref: np.ndarray | None = None, age: np.ndarray | None = None
    ) -> np.ndarray:
        lead = full_obs.shape[1] - self.n * len(FOLLOWER_OBS)
        fo = full_obs[:, lead:].reshape(-1, len(FOLLOWER_OBS))
        parts = [fo]
        if self.alpha is not None:
            src = self._ref if ref is None else ref
            assert src is not None  # _reference() runs before any observation is built
            parts.append(np.clip(src[:, 1:].reshape(-1, 2), -1, 1).astype(np.float32))
        if self.observe_age:
            a = self.venv.task.link_age() if age is None else np.asarray(age, dtype=float)
            parts.append(np.repeat(a, self.n)[:, None].astype(np.float32))
        return parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)

    def reset(self) -> np.ndarray:
        obs, _ = self.venv.reset(seed=self._seed)
        self._seed = None
        self.policy.reset()
        self._reference()
        return self._follower_obs(obs)

    def seed(self, seed: int | None = None):
        self._seed = seed
        return [seed for _ in range(self.num_envs)]

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        B, n = self.B, self.n
        ref = self._ref
        fa = self._actions.reshape(B, n, 2).astype(float)
        gate = self._gate  # of the age the policy observed with this step's reference
        if self.alpha is not None:
            fa, _ = residual_action(ref[:, 1:], fa, self.alpha * gate)
        acts = np.concatenate([ref[:, 0], fa.reshape(B, 2 * n)], axis=1)
        obs, _, term, trunc, info = self.venv.step(acts)
        done_env = term | trunc
        # the step's errors and times; a finished episode's are in final_info (autoreset)
        fe = np.array(info["formation_error"], dtype=float).reshape(B, n, 3)
        t = np.array(info["t"], dtype=float).reshape(B)
        for i in np.flatnonzero(done_env):
            fe[i] = info["final_info"][i]["formation_error"]
            t[i] = info["final_info"][i]["t"]
        dist = slot_distance(fe, self.venv.task.engine.slots)
        if self.tracking is not None:
            res = self._actions.reshape(B, n, 2).astype(float)
            applied = np.clip(res, -1.0, 1.0) * (1.0 if self.alpha is None else self.alpha * gate)
            cfg = self.venv.config
            left = np.where(term, np.maximum(cfg.episode_seconds - t, 0.0), 0.0)
            r = (
                follower_tracking_reward(
                    self.tracking,
                    dist,
                    t,
                    applied,
                    cfg.resolved_step_dt,
                    left,
                    cfg.max_tracking_error,
                )
                .reshape(B * n)
                .astype(np.float32)
            )
        else:  # per-follower rewards of the task (column 0 is the leader's)
            r = self.venv.task.last_rewards[:, 1:].reshape(B * n).astype(np.float32)
        if done_env.any():
            self.policy.reset(np.flatnonzero(done_env))
        self._reference()
        fobs = self._follower_obs(obs)
        dones = np.repeat(done_env, n)
        infos: list[dict[str, Any]] = [{} for _ in range(B * n)]
        for i in range(B):
            for j in range(n):
                infos[i * n + j]["formation_error"] = fe[i, j]
                infos[i * n + j]["slot_distance"] = float(dist[i, j])
        if done_env.any():
            final = info["final_obs"]
            for i in np.flatnonzero(done_env):
                age = np.array([info["final_info"][i]["leader_age"]]) if self.observe_age else None
                fo = self._follower_obs(final[i][None], ref[i : i + 1], age)
                for j in range(n):
                    infos[i * n + j]["terminal_observation"] = fo[j]
                    infos[i * n + j]["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
        return fobs, r, dones, infos


class ResidualSB3VecEnv(_SameStepSB3):
    """A :class:`~wmrf_env.residual.ResidualVectorEnv` as an SB3 ``VecEnv``.

    The agent's actions are residuals on top of the batched reference policy.
    """

    def __init__(self, residual_venv) -> None:
        self.rvenv = residual_venv
        self.venv = residual_venv.venv
        self._init_source(
            residual_venv,
            residual_venv.single_observation_space,
            residual_venv.single_action_space,
        )
