"""Episode evaluation of controllers on held-out disturbance seeds, with bootstrap CIs.

Controllers are evaluated on the leader-tracking view of the batched env, one env per seed,
deterministic actions, for ``seconds`` of simulated time. Per episode:

* ``rmse``: ``sqrt(mean_t(e_x^2 + e_y^2))`` of the leader's position error (m) over
  ``t >= skip_seconds`` (5 s: after the initial transient, as the paper's claims);
* ``effort``: ``mean_t(u1^2 + u2^2)`` of the applied generalised inputs (N^2);
* ``saturated``: some applied input reached 99.9 % of the actuator limit ``u_max`` inside
  the evaluated window (``t >= skip_seconds``);
* ``failed``: the episode terminated (diverged) before ``seconds``; its ``rmse`` is then at
  least the env's termination threshold ``max_tracking_error`` (a failure never scores
  better than tracking).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from training.config import Mode
from training.stats_io import ObsStats
from wmrf_env.loop import run_batch
from wmrf_env.residual import ResidualConfig, ResidualVectorEnv
from wmrf_env.stats import bootstrap_ci
from wmrf_env.vector import FormationVectorEnv

__all__ = ["Controller", "bootstrap_ci", "run_episodes", "run_follower_episodes", "summarize"]


@dataclass
class Controller:
    """What acts: the reference (``model=None``) or a trained model with its residual setup."""

    name: str
    residual: ResidualConfig
    model: Any = None  # an SB3 model, or None for the reference alone
    obs_stats: ObsStats | None = None  # the training VecNormalize's statistics, if used
    mode: Mode = "residual"  # "residual" or "pure"
    #: privileged (not deployable) knowledge: "disturbance" (the torque residual is the true
    #: disturbance of the previous step), "d" (the leader MPC predicts with the true d)
    privileged: tuple[str, ...] = ()
    seeds: tuple[int, ...] = ()  # the generator seeds its training drew from (for checks)

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.model is None:
            return np.zeros((obs.shape[0], self.residual.action_dim))
        if self.obs_stats is not None:
            obs = self.obs_stats.normalize(obs)
        a, _ = self.model.predict(np.asarray(obs, dtype=np.float32), deterministic=True)
        return np.asarray(a, dtype=float)


def run_episodes(
    ctrl: Controller, env_config, seeds, seconds: float, skip_seconds: float = 5.0
) -> dict[str, np.ndarray]:
    """One episode per seed, batched; returns per-episode metric arrays."""
    cfg = dataclasses.replace(env_config, episode_seconds=float(seconds))
    B = len(seeds)
    # a trained residual acts with its full alpha (the warm-up belongs to training)
    residual = dataclasses.replace(ctrl.residual, alpha_warmup_steps=0)
    if ctrl.mode == "pure":
        # the reference is not in the loop: alpha = 1 on the raw action, reference ignored
        venv = FormationVectorEnv(B, view="leader", autoreset_mode="same_step", config=cfg)
        obs, _ = venv.reset(seed=list(seeds))
        step = lambda a: venv.step(a)
    else:
        rv = ResidualVectorEnv(B, residual, view="leader", config=cfg)
        obs, _ = rv.reset(seed=list(seeds))
        if "d" in ctrl.privileged:
            true_d = np.broadcast_to(rv.base.task.engine.leader_d(), (B, 1))[:, 0]
            rv.core.policy.leader_d = np.array(true_d, dtype=float)
        step = rv.step
    u_max = np.asarray(cfg.u_max)
    se = np.zeros(B)
    eff = np.zeros(B)
    n = np.zeros(B)
    sat = np.zeros(B, dtype=bool)
    skip = int(round(min(skip_seconds, 0.5 * seconds) / cfg.resolved_step_dt))

    last_f = np.zeros((B, 2))

    def record(k: int, info: dict, alive: np.ndarray) -> None:
        nonlocal se, eff, n, sat
        last_f[:] = info["disturbance"]
        e = info["tracking_error"]
        u = info["applied_input"]
        if "final_info" in info:  # same-step autoreset: the finished episode's last step
            for i in np.flatnonzero(info["_final_info"]):
                fi = info["final_info"][i]
                e[i], u[i] = fi["tracking_error"], fi["applied_input"]
        counted = alive & (k >= skip)
        se += counted * (e[:, 0] ** 2 + e[:, 1] ** 2)
        eff += counted * np.sum(u**2, axis=1)
        sat |= counted & np.any(np.abs(u) >= 0.999 * u_max, axis=1)
        n += counted

    if "disturbance" in ctrl.privileged:  # a bound on what a torque correction can add
        act = lambda k, o: last_f / u_max
    else:
        act = lambda k, o: ctrl.act(o)
    failed = run_batch(step, act, obs, B, cfg.max_steps, record).failed
    rmse = np.sqrt(se / np.maximum(n, 1))
    rmse = np.where(failed, np.maximum(rmse, cfg.max_tracking_error), rmse)
    return {
        "rmse": rmse,
        "effort": eff / np.maximum(n, 1),
        "saturated": sat,
        "failed": failed,
    }


def summarize(x: np.ndarray) -> dict[str, Any]:
    """Mean over episodes with its 95 % percentile-bootstrap CI (:func:`bootstrap_ci`)."""
    lo, hi = bootstrap_ci(x)
    return {
        "mean": float(np.mean(x)) if len(x) else float("nan"),
        "ci95": [lo, hi],
        "n": int(len(x)),
    }


def run_follower_episodes(model, obs_stats: ObsStats | None, cfg) -> np.ndarray:
    """Formation RMSE ``sqrt(mean_t |p - p^d|^2)`` (m, after 5 s) per validation seed.

    ``|p - p^d|`` is each follower's distance from its slot (mean over followers), the error
    of ``wmrf bench``'s formation RMSE.

    Each formation counts until its episode ends; one that is lost (terminated before the
    time limit) scores at least ``max_tracking_error`` (5 m), as in ``wmrf bench``.

    The policy is a follower policy trained with :class:`~wmrf_env.sb3.SharedFollowerVecEnv`.
    """
    from wmrf_env.sb3 import SharedFollowerVecEnv

    env_cfg = dataclasses.replace(cfg.env_config(), episode_seconds=cfg.eval_seconds)
    alpha = None
    if cfg.mode == "residual":
        alpha = float(np.atleast_1d(np.asarray(cfg.residual_config().alpha, dtype=float))[-1])
    venv = SharedFollowerVecEnv(
        len(cfg.val_seeds), residual_alpha=alpha, reference=cfg.residual_config(), config=env_cfg
    )
    obs = venv.reset_to(cfg.val_seeds)
    ctrl = Controller("followers", ResidualConfig(), model, obs_stats)
    B, n = len(cfg.val_seeds), venv.n
    se = np.zeros(B)
    cnt = np.zeros(B)
    alive = np.ones(B, dtype=bool)
    failed = np.zeros(B, dtype=bool)
    skip = int(round(min(5.0, 0.5 * cfg.eval_seconds) / env_cfg.resolved_step_dt))
    for k in range(env_cfg.max_steps):
        step_obs, _, dones, infos = venv.step(ctrl.act(obs))
        obs = np.asarray(step_obs)
        done = dones.reshape(B, n)[:, 0]
        # each follower's distance from its slot at this step (a finished episode's last one)
        dist = np.array([i["slot_distance"] for i in infos]).reshape(B, n)
        counted = alive & (k >= skip)
        se += counted * np.sum(dist**2, axis=1) / n
        cnt += counted
        truncated = np.array([bool(infos[i * n].get("TimeLimit.truncated")) for i in range(B)])
        failed |= alive & done & ~truncated
        alive &= ~done
        if not alive.any():
            break
    rmse = np.sqrt(se / np.maximum(cnt, 1))
    # a lost formation scores at least the env's failure floor, never better than tracking
    return np.where(failed, np.maximum(rmse, env_cfg.max_tracking_error), rmse)
