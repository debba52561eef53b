"""Natively batched formation environments: B envs in one set of numpy arrays.

:class:`FormationVectorEnv` is a Gymnasium ``VectorEnv`` for the single-agent views
(``view="leader"`` = ``LeaderTracking-v1``, ``view="formation"`` = ``Formation-v1``) and is
each id's ``vector_entry_point``::

    envs = gymnasium.make_vec("wmrf_env/Formation-v1", num_envs=64,
                              vectorization_mode="vector_entry_point")

Autoreset (``autoreset_mode``):

* ``"next_step"`` (Gymnasium's default): the step after an episode ends resets that env,
  ignores its action and returns its first observation with reward 0 and both flags False.
* ``"same_step"``: the env is reset inside the step that ended it; the returned observation
  is the new episode's first, and ``infos["final_obs"]`` / ``infos["final_info"]`` (masked by
  ``infos["_final_obs"]``) hold the last observation and info of the finished episode. This
  is what Stable-Baselines3 expects (see :mod:`wmrf_env.sb3`).

Seeding: ``reset(seed=s)`` seeds env ``i`` with ``s + i`` (or ``seed=[s_0, s_1, ...]``), each
with its own Generator, so sub-env ``i`` reproduces a single env reset with the same seed.
"""

from __future__ import annotations

import math
from typing import Any, Literal, get_args

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from wmrf_env.config import FormationConfig
from wmrf_env.envs.core import (
    TERMINATION_CODES,
    FormationTask,
)
from wmrf_env.envs.formation_env import (
    LeaderTrackingEnv,
    _resolve_config,
    v0_defaults,
    v2_defaults,
)
from wmrf_env.interface import concatenated_bounds, observation_bounds

View = Literal["leader", "formation"]
Autoreset = Literal["next_step", "same_step"]
VIEWS: tuple[str, ...] = get_args(View)
AUTORESET = {"next_step": AutoresetMode.NEXT_STEP, "same_step": AutoresetMode.SAME_STEP}


class FormationVectorEnv(VectorEnv):
    """B formation envs advanced together (see the module docstring for semantics).

    Arguments: ``num_envs``; ``view`` (``"formation"`` or ``"leader"``); ``autoreset_mode``
    (``"next_step"`` or ``"same_step"``); ``config`` or ``preset`` plus any
    ``FormationConfig`` field (as the single envs; ``view="leader"`` defaults to
    ``leader_action="torque"``, ``n_followers=0``); ``max_episode_steps`` (an episode is
    truncated at the earlier of it and ``episode_seconds``).
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        *,
        view: View = "formation",
        autoreset_mode: Autoreset = "next_step",
        config: FormationConfig | None = None,
        preset: str | None = "random",
        render_mode: str | None = None,
        max_episode_steps: int | None = None,
        **overrides: Any,
    ) -> None:
        if view not in VIEWS:
            raise ValueError(f"view must be one of {VIEWS}, got {view!r}")
        if autoreset_mode not in AUTORESET:
            raise ValueError(
                f"autoreset_mode must be one of {tuple(AUTORESET)}, got {autoreset_mode!r}"
            )
        if (
            isinstance(num_envs, bool)
            or not isinstance(num_envs, (int, np.integer))
            or num_envs < 1
        ):
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if render_mode is not None:
            raise ValueError("FormationVectorEnv does not render; use a single env to render")
        if view == "leader" and config is None:
            overrides = {**LeaderTrackingEnv.DEFAULTS, **overrides}
        self.config = cfg = _resolve_config(config, preset, overrides)
        if view == "leader" and cfg.n_followers != 0:
            raise ValueError(f"n_followers must be 0 for view='leader', got {cfg.n_followers}")
        self.num_envs = int(num_envs)
        self.view = view
        self.autoreset = autoreset_mode
        self.metadata = dict(self.metadata, autoreset_mode=AUTORESET[autoreset_mode])
        self._max_episode_steps = max_episode_steps
        self.task = FormationTask(cfg, self.num_envs)
        if max_episode_steps is not None:  # from the registration; episode_seconds also applies
            self.task.max_steps = min(self.task.max_steps, int(max_episode_steps))
        n = cfg.n_followers
        self.n_robots = 1 + n
        bounds = observation_bounds(cfg, "leader") if view == "leader" else concatenated_bounds(cfg)
        self.single_observation_space = spaces.Box(*bounds, dtype=np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (2 * (1 + n),), np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self._rngs = [seeding.np_random(None)[0] for _ in range(self.num_envs)]
        self._needs_reset = np.zeros(self.num_envs, dtype=bool)
        self._started = False

    # -- helpers ---------------------------------------------------------------------------
    def _obs(self) -> np.ndarray:
        lo, fo = self.task.observations(self._rngs)
        return np.concatenate([lo, fo.reshape(self.num_envs, -1)], axis=1)

    def _infos(self, reasons: list[str] | None = None) -> dict[str, Any]:
        eng = self.task.engine
        st = eng.stats
        info: dict[str, Any] = {
            "t": eng.t.copy(),
            "tracking_error": eng.leader_error().copy(),
            "disturbance": st.leader_F.copy(),
            "applied_input": st.leader_u.copy(),
            "F_hat": eng.leader_estimate().copy(),
            "action_clipped": self.task.clipped.any(axis=1),
        }
        if self.task.n:
            info["formation_error"] = eng.formation_error().copy()
            info["leader_age"] = self.task.link_age().copy()  # s, the followers' leader state
        r = np.array([""] * self.num_envs if reasons is None else reasons, dtype=object)
        codes = np.zeros(self.num_envs, dtype=np.int64)
        for name, code in TERMINATION_CODES.items():
            if code:
                codes[r == name] = code
        info["termination_code"] = codes
        info["termination_reason"] = r
        info["_termination_reason"] = r != ""
        return info

    def _reset_rows(self, rows: np.ndarray) -> None:
        rows = np.asarray(rows)
        if len(rows):  # each row from its own Generator, as a reset of that row alone
            self.task.reset_rows([self._rngs[i] for i in rows], rows)

    # -- API -------------------------------------------------------------------------------
    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        """Reset every sub-env (env i seeded ``seed + i``, or by ``seed[i]``).

        ``options`` is accepted and ignored: there are no reset options (see
        ``docs/environments.md``).
        """
        if seed is not None:
            if isinstance(seed, (bool, np.bool_)) or not (
                isinstance(seed, (int, np.integer)) or hasattr(seed, "__iter__")
            ):
                raise TypeError(f"seed must be None, an int or {self.num_envs} ints, got {seed!r}")
            seeds = (
                [int(seed) + i for i in range(self.num_envs)]
                if isinstance(seed, (int, np.integer))
                else list(seed)
            )
            bad = [s for s in seeds if isinstance(s, bool) or not isinstance(s, (int, np.integer))]
            if bad:
                raise TypeError(f"seed must be None, an int or {self.num_envs} ints, got {seed!r}")
            if any(s < 0 for s in seeds):
                raise ValueError(f"seeds must be >= 0, got {seed!r}")
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed must be an int or {self.num_envs} ints, got {len(seeds)}")
            self._rngs = [seeding.np_random(s)[0] for s in seeds]
        self._reset_rows(np.arange(self.num_envs))
        self._needs_reset[:] = False
        self._started = True
        return self._obs(), self._infos()

    def set_leader_torque_offset(self, offset) -> None:
        """Hold ``offset`` ((B, 2) N, or None) on every leader's torque from the next step on.

        See :meth:`wmrf_env.engine.FormationEngine.set_torque_offset`. A reset row's offset
        returns to zero.
        """
        self.task.engine.set_torque_offset(offset)

    def step(self, actions):
        """Vector step."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions)
        B, R = self.num_envs, self.n_robots
        if a.dtype.kind not in "fiu" or a.dtype == np.bool_:
            raise ValueError(f"actions must be a real array, got dtype {a.dtype}")
        if a.shape != (B, 2 * R):
            raise ValueError(f"actions must have shape {(B, 2 * R)}, got {a.shape}")
        a = a.astype(np.float64)
        if not math.isfinite(a.sum()) and not np.all(np.isfinite(a)):  # a finite sum: all are
            bad = np.nonzero(~np.isfinite(a).all(axis=1))[0].tolist()
            raise ValueError(f"actions must be finite; non-finite rows {bad}")
        resetting = self._needs_reset.copy()
        if self.autoreset == "next_step" and resetting.any():
            a = np.where(resetting[:, None], 0.0, a)  # the throwaway step of a finished row
            off = self.task.engine.leader_torque_offset
            if off is not None:
                off[resetting] = 0.0
        r, term, trunc, reasons = self.task.step(a.reshape(B, R, 2))
        rewards = r.sum(axis=1)
        if self.autoreset == "next_step":
            if resetting.any():
                self._reset_rows(np.flatnonzero(resetting))
                rewards[resetting] = 0.0
                term[resetting] = False
                trunc[resetting] = False
                for i in np.flatnonzero(resetting):
                    reasons[i] = ""
            obs = self._obs()
            infos = self._infos(reasons)
            self._needs_reset = term | trunc
            return obs, rewards, term, trunc, infos
        done = term | trunc
        infos = self._infos(reasons)
        if done.any():
            final_obs = self._obs()
            rows = np.flatnonzero(done)
            self._reset_rows(rows)
            obs = self._obs()
            fo = np.empty(B, dtype=object)
            finfo = np.empty(B, dtype=object)
            for i in rows:
                fo[i] = final_obs[i]
                finfo[i] = {k: v[i] for k, v in infos.items() if not k.startswith("_")}
            infos["final_obs"], infos["_final_obs"] = fo, done.copy()
            infos["final_info"], infos["_final_info"] = finfo, done.copy()
        else:
            obs = self._obs()
        return obs, rewards, term, trunc, infos

    def full_state(self) -> np.ndarray:
        """Global states (B, S) in float64, as ``FormationParallelEnv.full_state()``."""
        return self.task.state64()

    def follower_view(self) -> np.ndarray:
        """Global states (B, S) with the leader as the followers received it (the link)."""
        return self.task.follower_view()

    def link_age(self) -> np.ndarray:
        """(B,) s: how old the leader state the followers hold is (0 without a link)."""
        return self.task.link_age()

    def close_extras(self, **kwargs) -> None:
        pass


def make_leader_vec(num_envs: int = 1, **kwargs) -> FormationVectorEnv:
    """``vector_entry_point`` of ``wmrf_env/LeaderTracking-v1``."""
    kwargs.pop("vectorization_mode", None)
    return FormationVectorEnv(num_envs, view="leader", **kwargs)


def make_formation_vec(num_envs: int = 1, **kwargs) -> FormationVectorEnv:
    """``vector_entry_point`` of ``wmrf_env/Formation-v1``."""
    kwargs.pop("vectorization_mode", None)
    return FormationVectorEnv(num_envs, view="formation", **kwargs)


def make_leader_vec_v2(num_envs: int = 1, **kwargs) -> FormationVectorEnv:
    """``vector_entry_point`` of ``wmrf_env/LeaderTracking-v2``."""
    return make_leader_vec(num_envs, **v2_defaults(kwargs))


def make_formation_vec_v2(num_envs: int = 1, **kwargs) -> FormationVectorEnv:
    """``vector_entry_point`` of ``wmrf_env/Formation-v2``."""
    return make_formation_vec(num_envs, **v2_defaults(kwargs))


def make_leader_vec_v0(num_envs: int = 1, **kwargs) -> FormationVectorEnv:
    """``vector_entry_point`` of ``wmrf_env/LeaderTracking-v0``."""
    return make_leader_vec(num_envs, **v0_defaults(kwargs))


def make_formation_vec_v0(num_envs: int = 1, **kwargs) -> FormationVectorEnv:
    """``vector_entry_point`` of ``wmrf_env/Formation-v0``."""
    return make_formation_vec(num_envs, **v0_defaults(kwargs))
