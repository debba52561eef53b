"""The formation environments: PettingZoo ``ParallelEnv`` and two Gymnasium views."""

from __future__ import annotations

import abc
import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv
from pettingzoo.utils import conversions
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from wmrf_env.config import FormationConfig, make_config
from wmrf_env.envs.core import (
    OBS_LIMIT,
    FormationTask,
    check_action,
)
from wmrf_env.interface import concatenated_bounds, observation_bounds
from wmrf_env.render import Canvas, HumanWindow, draw_scene

RENDER_MODES = ["human", "rgb_array"]
TRAIL = 300


def _resolve_config(config: FormationConfig | None, preset: str | None, overrides: dict):
    if config is not None:
        if overrides or preset not in (None, "random"):
            raise ValueError(
                "pass either config=FormationConfig(...) or preset/overrides, not both"
            )
        if not isinstance(config, FormationConfig):
            raise ValueError(f"config must be a FormationConfig, got {type(config).__name__}")
        return config
    return make_config(preset, **overrides)


def _real_time(metadata: dict[str, Any], cfg: FormationConfig) -> dict[str, Any]:
    """An instance's ``metadata`` with ``render_fps`` = env steps per second.

    A recorded video (e.g. Gymnasium's ``RecordVideo``) then plays in real time.
    """
    return {**metadata, "render_fps": max(1, int(round(1.0 / cfg.resolved_step_dt)))}


def v0_defaults(kwargs: dict[str, Any]) -> dict[str, Any]:
    """Keyword arguments of a v0 env (``formation_v0``, the ``-v0`` ids).

    Velocity-tracked robots without the actuator limit, unless a ``config`` is given (it says
    for itself).
    """
    if kwargs.get("config") is None:
        kwargs = {"limit_tracked_torque": False, **kwargs}
    return kwargs


def v2_defaults(kwargs: dict[str, Any]) -> dict[str, Any]:
    """Keyword arguments of a v2 env (``formation_v2``, the ``-v2`` ids).

    Tight observation bounds (``observation_bounds="tight"``, see
    :func:`wmrf_env.interface.observation_bounds`), unless a ``config`` is given (it says for
    itself).
    """
    if kwargs.get("config") is None:
        kwargs = {"observation_bounds": "tight", **kwargs}
    return kwargs


def leader_tracking_v2(**kwargs: Any) -> LeaderTrackingEnv:
    """Entry point of ``wmrf_env/LeaderTracking-v2``."""
    return LeaderTrackingEnv(**v2_defaults(kwargs))


def formation_env_v2(**kwargs: Any) -> FormationEnv:
    """Entry point of ``wmrf_env/Formation-v2``."""
    return FormationEnv(**v2_defaults(kwargs))


def leader_tracking_v0(**kwargs: Any) -> LeaderTrackingEnv:
    """Entry point of ``wmrf_env/LeaderTracking-v0``."""
    return LeaderTrackingEnv(**v0_defaults(kwargs))


def formation_env_v0(**kwargs: Any) -> FormationEnv:
    """Entry point of ``wmrf_env/Formation-v0``."""
    return FormationEnv(**v0_defaults(kwargs))


def with_max_cycles(cfg: FormationConfig, max_cycles: int | None) -> FormationConfig:
    """PettingZoo's ``max_cycles``: the episode length in steps.

    It is an alias of ``episode_seconds = max_cycles * step_dt`` (so the time limit stays one
    config field).
    """
    if max_cycles is None:
        return cfg
    if isinstance(max_cycles, bool) or not isinstance(max_cycles, (int, np.integer)):
        raise TypeError(f"max_cycles must be an integer >= 1, got {max_cycles!r}")
    if max_cycles < 1:
        raise ValueError(f"max_cycles must be an integer >= 1, got {max_cycles!r}")
    return dataclasses.replace(cfg, episode_seconds=int(max_cycles) * cfg.resolved_step_dt)


class _Renderer:
    """Path, trails, slots and robots of env 0 of a task, as an RGB array."""

    def __init__(self, task: FormationTask, render_mode: str | None, fps: int) -> None:
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(
                f"render_mode must be one of {RENDER_MODES} or None, got {render_mode!r}"
            )
        self.task, self.mode, self.fps = task, render_mode, fps
        self.window: HumanWindow | None = None
        self.trails: list[list[np.ndarray]] = []
        self.canvas: Canvas | None = None
        self.path = np.zeros((0, 2))

    def reset(self) -> None:
        eng = self.task.engine
        t = np.linspace(0.0, self.task.cfg.episode_seconds, 400)
        self.path = eng.trajectories[0](t).pose[:, :2]
        pts = np.concatenate([self.path, eng.leader[0:1, :2], eng.followers[0, :, :2]])
        lo, hi = pts.min(0) - 2.0, pts.max(0) + 2.0
        self.canvas = Canvas((lo[0], hi[0], lo[1], hi[1]))
        self.trails = [[p.copy()] for p in self._poses()[:, :2]]

    def _poses(self) -> np.ndarray:
        eng = self.task.engine
        return np.concatenate([eng.leader[0:1, :3], eng.followers[0, :, :3]])

    def record(self) -> None:
        if self.mode is None:
            return
        for tr, p in zip(self.trails, self._poses()[:, :2]):
            tr.append(p.copy())
            if len(tr) > TRAIL:
                del tr[0]

    def frame(self) -> np.ndarray:
        if self.canvas is None:
            self.reset()
        assert self.canvas is not None  # reset() made it
        return draw_scene(
            self.canvas,
            self.path,
            self._poses(),
            [np.asarray(t) for t in self.trails],
            self.task.slots_world(0),
        )

    def render(self):
        if self.mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode=...")
            return None
        img = self.frame()
        if self.mode == "rgb_array":
            return img
        if self.window is None:
            self.window = HumanWindow(self.fps)
        self.window.show(img)
        return None

    def close(self) -> None:
        if self.window is not None:
            self.window.close()
            self.window = None


class _GlobalState:
    """The global-state views shared by the PettingZoo and Gymnasium envs (one task, B = 1)."""

    task: FormationTask

    def state(self) -> np.ndarray:
        """Global state (float32): leader, followers, reference pose and velocity, ``t``."""
        return self.task.state()[0]

    def full_state(self) -> np.ndarray:
        """``state()`` in float64 (what controllers such as the reference policy read)."""
        return self.task.state64()[0]

    def follower_view(self) -> np.ndarray:
        """``full_state()`` with the leader as the followers received it over the leader link.

        Pass it as the reference policy's ``follower_view``; equal to ``full_state()`` with
        the default perfect link.
        """
        return self.task.follower_view()[0]

    def link_age(self) -> np.ndarray:
        """``(1,)``: how old (s) the leader state the followers hold is (0 without a link)."""
        return self.task.link_age()


_FLOATS = (np.dtype(np.float32), np.dtype(np.float64))


def _stack_actions(agents: list[str], actions: Mapping) -> np.ndarray:
    """The agents' actions as one (1, len(agents), 2) float64 array, each checked.

    Float arrays of shape (2,) are stacked and checked at once; anything else, or a
    non-finite value, goes through :func:`check_action` agent by agent (its errors name the
    agent).
    """
    acts = [actions[a] for a in agents]
    if all(type(x) is np.ndarray and x.shape == (2,) and x.dtype in _FLOATS for x in acts):
        arr = np.array(acts, dtype=np.float64)
        if math.isfinite(arr.sum()):  # every value finite (else check_action names one)
            return arr[None]
    return np.stack([check_action(a, x, (2,)) for a, x in zip(agents, acts)])[None]


class FormationParallelEnv(_GlobalState, ParallelEnv):
    """Leader-follower formation of nonholonomic wheeled robots (PettingZoo Parallel API).

    ## Description

    One leader tracks a reference trajectory (the paper's circle (32) by default) while N
    followers keep formation slots ``[rho, psi, beta]`` relative to it (eqs. (5)-(12)).
    The leader is a torque-level robot (eq. (22)) under wheel-ground friction disturbances,
    randomized per episode (``disturbance="random"``; ``preset="paper"`` gives eq. (33)).
    Followers are velocity-level (kinematic) by default, as in the paper.

    ## Action Space

    Every agent: ``Box(-1, 1, (2,), float32)``, scaled inside the env (out-of-range values are
    clipped and reported in ``infos[agent]["action_clipped"]``; NaN/inf raise ``ValueError``).

    | mode | index 0 | index 1 |
    |---|---|---|
    | ``velocity`` | ``v`` in ``v_range`` ([-4, 4] m/s) | ``w`` in ``w_range`` ([-2, 2] rad/s) |
    | ``torque`` | ``u1`` in ``+-u_max[0]`` (64 N) | ``u2`` in ``+-u_max[1]`` (64 N) |

    In ``velocity`` mode a torque-level robot tracks the command with the paper's ATSMC
    (24)-(27) at ``inner_dt`` (1 ms), ramping the command over the step (eq. (20)).

    ## Observation Space

    ``leader_0`` and ``follower_i``: ``Box(-1e4, 1e4, (12,), float32)``.

    | leader index | meaning (unit) |
    |---|---|
    | 0, 1 | tracking error ``q_l - q_r`` in the leader's frame (m) |
    | 2 | heading error (rad) |
    | 3, 4 | own ``v`` (m/s), ``w`` (rad/s) |
    | 5, 6 | reference ``v_r`` (m/s), ``w_r`` (rad/s) now |
    | 7, 8 | reference ``v_r``, ``w_r`` ``lookahead`` (1 s) ahead |
    | 9, 10 | previous action |
    | 11 | ``t / episode_seconds`` |

    | follower index | meaning (unit) |
    |---|---|
    | 0-2 | ``X - X^d``: e_rho (m), e_psi, e_beta (rad), to the leader as received |
    | 3, 4 | own ``v`` (m/s), ``w`` (rad/s) |
    | 5, 6 | leader's ``v``, ``w`` (as received over the link) |
    | 7-9 | desired slot rho_d (m), psi_d, beta_d (rad) |
    | 10, 11 | previous action |

    The link is ``leader_link`` (:mod:`wmrf_env.comm`: delay, jitter, dropout); the default is
    perfect, and then entries 0-2 and 5, 6 are the current ones. Each follower's info has
    ``leader_age`` (s), the age of the leader state it holds; ``follower_view()`` is the global
    state with the leader's block as the followers hold it.

    ``obs_noise`` adds Gaussian noise of that std to every component; values are clipped to
    +/-1e4 (reached only by diverging episodes). ``state()`` (with
    ``state_space``) is the global state: leader ``[x, y, theta, x_v, v, w]``, each follower's
    state, the reference pose and velocity, and ``t``.

    ## Rewards

    ``r_leader = -dt (e_x^2 + e_y^2 + w_th e_th^2 + w_u |a|^2)``,
    ``r_follower = -dt (e_rho^2 + w_th (e_psi^2 + e_beta^2) + w_u |a|^2)`` with
    ``w_th = reward_theta_weight`` (0.1), ``w_u = reward_effort_weight`` (0.01), ``a`` the
    normalised action and ``dt`` the step.

    ## Starting State

    ``initial="paper"``: the leader at the reference start plus ``[1, -1, pi/7]`` and followers
    at their slots plus ``[2, +-pi/12, +-pi/10]`` (the paper's ``[3, +-7pi/12, +-pi/10]``), at
    rest. ``initial="random"``: uniform offsets scaled by ``initial_noise``.

    ## Episode End

    ``terminated`` (all agents) when the leader's position error exceeds
    ``max_tracking_error`` (5 m), a follower's ``rho`` leaves ``rho_limits``, or the state
    becomes non-finite (the last finite state is kept); ``infos[agent]["termination_reason"]``
    says which. ``truncated`` after ``episode_seconds`` (40 s).

    ## Arguments

    ``config`` (a :class:`~wmrf_env.config.FormationConfig`) or ``preset`` (``"random"``
    default, ``"paper"``, ``"realistic"`` or None) plus any ``FormationConfig`` field as a
    keyword; unknown keywords raise ``ValueError``. ``render_mode``: ``"rgb_array"``,
    ``"human"`` or None. ``max_cycles`` (PettingZoo's name): the episode length in steps, an
    alias of ``episode_seconds = max_cycles * step_dt``.

    ## Example

    >>> from wmrf_env import formation_v0
    >>> env = formation_v0.parallel_env(preset="paper")
    >>> obs, infos = env.reset(seed=0)
    >>> actions = {a: env.action_space(a).sample() for a in env.agents}
    >>> obs, rewards, terms, truncs, infos = env.step(actions)

    ## Version History

    * v0: initial release. ``max_cycles`` keyword added in wmrf-env 0.2.0 (no behaviour change).
    """

    metadata: dict[str, Any] = {
        "render_modes": RENDER_MODES,
        "name": "formation_v0",
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        config: FormationConfig | None = None,
        *,
        preset: str | None = "random",
        render_mode: str | None = None,
        max_cycles: int | None = None,
        **overrides: Any,
    ) -> None:
        if max_cycles is not None and "episode_seconds" in overrides:
            raise ValueError(
                f"pass max_cycles={max_cycles!r} or episode_seconds="
                f"{overrides['episode_seconds']!r}, not both (max_cycles sets episode_seconds)"
            )
        self.config = with_max_cycles(_resolve_config(config, preset, overrides), max_cycles)
        self.task = FormationTask(self.config, 1)
        self.possible_agents = list(self.task.agents)
        self.agents: list[str] = []
        no, nf = self.task.obs_dims
        # one space for every agent (as PettingZoo's API test recommends): the union of the
        # leader's and the followers' bounds
        (llo, lhi), (flo, fhi) = self.task.obs_bounds["leader"], self.task.obs_bounds["follower"]
        box = spaces.Box(np.minimum(llo, flo), np.maximum(lhi, fhi), dtype=np.float32)
        self._obs_spaces = {a: box for a in self.possible_agents}
        self._act_spaces = {
            a: spaces.Box(-1.0, 1.0, (2,), np.float32) for a in self.possible_agents
        }
        self.state_space = spaces.Box(-OBS_LIMIT, OBS_LIMIT, (self.task.state_dim,), np.float32)
        self.render_mode = render_mode
        self.metadata = _real_time(self.metadata, self.config)
        self._renderer = _Renderer(self.task, render_mode, self.metadata["render_fps"])
        self.np_random, self.np_random_seed = seeding.np_random(None)

    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self._act_spaces[agent]

    def _obs(self) -> dict[str, np.ndarray]:
        lo, fo = self.task.observations(self.np_random)
        out = {"leader_0": lo[0]}
        for i in range(self.task.n):
            out[f"follower_{i}"] = fo[0, i]
        return out

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.np_random, self.np_random_seed = seeding.np_random(seed)
        self.task.reset(self.np_random)
        self.agents = list(self.possible_agents)
        self._renderer.reset()
        if self.render_mode == "human":
            self.render()
        return self._obs(), self.task.infos()[0]

    def set_leader_torque_offset(self, offset) -> None:
        """Hold ``offset`` ([u1, u2] in N, or None for none) on the leader's torque.

        It holds from the next step on; see
        :meth:`wmrf_env.engine.FormationEngine.set_torque_offset`. The torque-level residual
        wrappers drive it; a new episode resets it to zero.
        """
        self.task.engine.set_torque_offset(offset)

    def step(self, actions: dict[str, Any]):
        """PettingZoo step."""
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        if not isinstance(actions, Mapping):
            raise TypeError(
                f"actions must be a dict {{agent: action}} for {self.agents}, "
                f"got {type(actions).__name__}"
            )
        missing = [a for a in self.agents if a not in actions]
        extra = [a for a in actions if a not in self.agents]
        if missing or extra:
            raise ValueError(
                f"actions must be given for exactly {self.agents}; "
                f"missing {missing}, unknown {extra}"
            )
        arr = _stack_actions(self.agents, actions)
        r, term, trunc, reasons = self.task.step(arr)
        self._renderer.record()
        obs = self._obs()
        infos = self.task.infos(reasons)[0]
        rewards = {a: float(r[0, i]) for i, a in enumerate(self.agents)}
        terms = {a: bool(term[0]) for a in self.agents}
        truncs = {a: bool(trunc[0]) for a in self.agents}
        if term[0] or trunc[0]:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terms, truncs, infos

    def render(self):
        return self._renderer.render()

    def close(self) -> None:
        self._renderer.close()


class FormationAECEnv(conversions.parallel_to_aec_wrapper):
    """The AEC view of :class:`FormationParallelEnv`: each action is checked when submitted.

    PettingZoo's conversion only collects the agents' actions and steps the parallel env at
    the last agent, so a bad action of the first agent would surface later and leave the env
    unable to step; here it is refused at once (``ValueError`` naming the agent) and the env
    stays usable (the agent may submit again).
    """

    def step(self, action):
        agent = self.agent_selection
        if not (self.terminations[agent] or self.truncations[agent]):
            check_action(agent, action, (2,))
        super().step(action)


def aec_env(parallel: FormationParallelEnv, ordered: bool = True):
    """``parallel`` as an AEC env (with PettingZoo's order-enforcing wrapper if ``ordered``)."""
    raw = FormationAECEnv(parallel)
    return OrderEnforcingWrapper(raw) if ordered else raw


GYM_VERSION_HISTORY = """
    ## Version History

    * v2: tight observation bounds (angles within +/-pi, previous actions within [-1, 1],
      the episode fraction within [0, 1]; ``wmrf_env.interface.observation_bounds``), and a
      ``reward_threshold`` (the reference controller's mean return); otherwise v1.
    * v1: the time limit is decided by the configuration alone (``episode_seconds / step_dt``
      steps in every action mode); v0's registered step limit overrode it.
    * v0: initial release.
"""


class _GymBase(_GlobalState, gym.Env, abc.ABC):
    metadata = {"render_modes": RENDER_MODES, "render_fps": 10}

    #: config fields that default differently in this view (when no ``config`` is passed)
    DEFAULTS: dict[str, Any] = {}

    def __init__(
        self,
        config: FormationConfig | None = None,
        *,
        preset: str | None = "random",
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        if config is None:
            overrides = {**self.DEFAULTS, **overrides}
        self.config = cfg = _resolve_config(config, preset, overrides)
        self.action_space, self.observation_space = self._spaces(cfg)
        self.task = FormationTask(cfg, 1)
        self.render_mode = render_mode
        self.metadata = _real_time(self.metadata, cfg)
        self._renderer = _Renderer(self.task, render_mode, self.metadata["render_fps"])

    @abc.abstractmethod
    def _spaces(self, cfg: FormationConfig) -> tuple[spaces.Box, spaces.Box]:
        """``(action_space, observation_space)`` of this view."""

    @abc.abstractmethod
    def _observation(self) -> np.ndarray:
        """The agent's observation now."""

    @abc.abstractmethod
    def _reward(self, r: np.ndarray) -> float:
        """The agent's reward from the task's per-robot rewards ``r`` (1 + n,)."""

    @abc.abstractmethod
    def _info(self, reasons) -> dict:
        """The agent's info dict for termination ``reasons`` (None at reset)."""

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.task.reset(self.np_random)
        self._renderer.reset()
        if self.render_mode == "human":
            self.render()
        return self._observation(), self._info(None)

    def set_leader_torque_offset(self, offset) -> None:
        """As :meth:`FormationParallelEnv.set_leader_torque_offset`."""
        self.task.engine.set_torque_offset(offset)

    def step(self, action):
        """Gymnasium step."""
        a = check_action("the agent", action, self.action_space.shape)
        r, term, trunc, reasons = self.task.step(a.reshape(1, -1, 2))
        self._renderer.record()
        if self.render_mode == "human":
            self.render()
        return (
            self._observation(),
            float(self._reward(r[0])),
            bool(term[0]),
            bool(trunc[0]),
            self._info(reasons),
        )

    def render(self):
        return self._renderer.render()

    def close(self) -> None:
        self._renderer.close()


class LeaderTrackingEnv(_GymBase):
    """The leader alone: torque-level tracking of a reference under friction disturbances.

    ## Description

    The torque-level robot (2)+(22) tracks a reference trajectory (circle (32) by default)
    under randomized wheel-ground friction (``disturbance="random"``). This is
    :class:`FormationParallelEnv` with ``n_followers=0`` seen as a single-agent env.

    ## Action Space

    ``Box(-1, 1, (2,), float32)``. ``leader_action="torque"`` (default): generalised inputs
    ``[u1, u2] = a * u_max`` (N, default ``u_max = (64, 64)``) held over the step
    ``step_dt`` (10 ms), integrated with ``physics_substeps`` RK4 substeps.
    ``leader_action="velocity"``: ``[v, w]`` in ``v_range`` x ``w_range`` tracked by the ATSMC.

    ## Observation Space

    ``Box(-1e4, 1e4, (12,), float32)``: as ``leader_0`` of :class:`FormationParallelEnv`
    (tracking error in the robot frame (m, m, rad), ``v`` (m/s), ``w`` (rad/s), reference
    velocities now and ``lookahead`` s ahead, previous action, ``t / episode_seconds``).

    ## Rewards

    ``-dt (e_x^2 + e_y^2 + 0.1 e_th^2 + 0.01 |a|^2)``.

    ## Starting State

    Reference start plus a uniform offset (``initial="random"``, default) or ``[1, -1, pi/7]``
    (``initial="paper"``); at rest.

    ## Episode End

    ``terminated`` if the position error exceeds ``max_tracking_error`` (5 m) or the state is
    non-finite (``info["termination_reason"]``); ``truncated`` after
    ``episode_seconds / step_dt`` steps (40 s: 4,000 steps of 10 ms in torque mode). The v1 id
    registers no step limit of its own; the v0 id's registered 4,000 steps override the
    configuration.

    ## Arguments

    ``preset`` (``"random"``) and any ``FormationConfig`` field; ``render_mode``.

    ## Example

    >>> import gymnasium as gym
    >>> import wmrf_env  # registers the ids
    >>> env = gym.make("wmrf_env/LeaderTracking-v1")
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

    """

    __doc__ = (__doc__ or "") + GYM_VERSION_HISTORY

    DEFAULTS = {"leader_action": "torque", "n_followers": 0}

    def _spaces(self, cfg: FormationConfig) -> tuple[spaces.Box, spaces.Box]:
        if cfg.n_followers != 0:
            raise ValueError(f"n_followers must be 0 for LeaderTracking, got {cfg.n_followers}")
        act = spaces.Box(-1.0, 1.0, (2,), np.float32)
        return act, spaces.Box(*observation_bounds(cfg, "leader"), dtype=np.float32)

    def _observation(self) -> np.ndarray:
        return self.task.observations(self.np_random)[0][0]

    def _reward(self, r: np.ndarray) -> float:
        return r[0]

    def _info(self, reasons) -> dict:
        return self.task.infos(reasons)[0]["leader_0"]


class FormationEnv(_GymBase):
    """Centralized formation control: one agent acts for the leader and every follower.

    ## Description

    :class:`FormationParallelEnv` seen as a single agent: actions and observations of all
    robots concatenated, rewards summed.

    ## Action Space

    ``Box(-1, 1, (2 (1 + n),), float32)``: ``[leader a0, a1, follower_0 a0, a1, ...]``, each
    pair scaled as in :class:`FormationParallelEnv`.

    ## Observation Space

    ``Box(-1e4, 1e4, (12 + 12 n,), float32)``: the leader's 12 values, then each follower's 12.

    ## Rewards

    Sum of the per-agent rewards of :class:`FormationParallelEnv`.

    ## Starting State

    As :class:`FormationParallelEnv`.

    ## Episode End

    As :class:`FormationParallelEnv`; ``info`` holds the per-agent infos under agent names.

    ## Arguments

    ``preset`` (``"random"``) and any ``FormationConfig`` field; ``render_mode``.

    ## Example

    >>> import gymnasium as gym
    >>> import wmrf_env
    >>> env = gym.make("wmrf_env/Formation-v1", n_followers=3, formation="wedge")
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape
    (48,)

    """

    __doc__ = (__doc__ or "") + GYM_VERSION_HISTORY

    def _spaces(self, cfg: FormationConfig) -> tuple[spaces.Box, spaces.Box]:
        n = cfg.n_followers
        act = spaces.Box(-1.0, 1.0, (2 * (1 + n),), np.float32)
        return act, spaces.Box(*concatenated_bounds(cfg), dtype=np.float32)

    def _observation(self) -> np.ndarray:
        lo, fo = self.task.observations(self.np_random)
        return np.concatenate([lo[0], fo[0].reshape(-1)])

    def _reward(self, r: np.ndarray) -> float:
        return float(r.sum())

    def _info(self, reasons) -> dict:
        return self.task.infos(reasons)[0]
