"""``wmrf train``: SB3 training of the leader, residual on the reference or pure RL.

Checkpoints are written atomically (temporary file, then rename): ``checkpoint/model.zip``,
``checkpoint/obs_stats.npz`` (the VecNormalize statistics as arrays, :mod:`training.stats_io`),
``checkpoint/replay_buffer.pkl`` (off-policy algorithms) and ``checkpoint/state.json`` last,
naming the step count. ``--resume`` continues from there (the VecNormalize statistics restored
exactly), so a killed run loses at most one checkpoint interval. The best model on the
validation seeds is ``best/``; the final one ``final/``.
"""

from __future__ import annotations

import json
import pickle
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from training.config import TrainConfig
from training.evaluate import Controller, run_episodes
from training.stats_io import (
    STATS_FILE,
    apply_obs_stats,
    find_obs_stats,
    obs_stats_of,
    save_obs_stats,
)
from wmrf_env._io import atomic_write_bytes as _atomic_bytes
from wmrf_env._io import read_json_file

if TYPE_CHECKING:
    from stable_baselines3.common.base_class import BaseAlgorithm


def _require_sb3():
    try:
        import stable_baselines3  # noqa: F401
        import torch  # noqa: F401
    except ImportError as exc:
        raise ImportError("training needs the rl extra: pip install 'wmrf-env[rl]'") from exc


def _save_model(model, folder: Path, venv, with_buffer: bool) -> None:
    import io

    buf = io.BytesIO()
    model.save(buf)
    _atomic_bytes(folder / "model.zip", buf.getvalue())
    if venv is not None and hasattr(venv, "obs_rms"):
        save_obs_stats(folder / STATS_FILE, venv)
    if with_buffer and getattr(model, "replay_buffer", None) is not None:
        _atomic_bytes(folder / "replay_buffer.pkl", pickle.dumps(model.replay_buffer))


def make_train_env(cfg: TrainConfig):
    from stable_baselines3.common.vec_env import VecCheckNan, VecEnv, VecNormalize

    from wmrf_env.residual import ResidualVectorEnv
    from wmrf_env.sb3 import FormationSB3VecEnv

    env_cfg = cfg.env_config()
    venv: VecEnv
    if cfg.agent == "followers":
        from wmrf_env.sb3 import SharedFollowerVecEnv

        alpha = None
        if cfg.mode == "residual":
            a = np.atleast_1d(np.asarray(cfg.residual_config().alpha, dtype=float))
            alpha = float(a[-1])
        venv = SharedFollowerVecEnv(
            cfg.num_envs, residual_alpha=alpha, reference=cfg.residual_config(), config=env_cfg
        )
    elif cfg.mode == "residual":
        venv = ResidualVectorEnv(
            cfg.num_envs, cfg.residual_config(), view="leader", config=env_cfg
        ).as_sb3()
    else:
        venv = FormationSB3VecEnv(cfg.num_envs, view="leader", config=env_cfg)
    venv.seed(cfg.seed * 1000)
    venv = VecCheckNan(venv, raise_exception=True, warn_once=False)
    if cfg.normalize_obs:
        # rewards are -dt * (squared errors): scaled to unit variance for the critic
        venv = VecNormalize(venv, norm_obs=True, norm_reward=True, clip_obs=10.0)
    return venv


def learning_rate(cfg: TrainConfig):
    """SB3's learning rate: a float, or the schedule of ``learning_rate_schedule``."""
    if cfg.learning_rate_schedule == "linear":
        lr = cfg.learning_rate
        return lambda progress_remaining: lr * progress_remaining
    return cfg.learning_rate


def _build_model(cfg: TrainConfig, venv, out: Path):
    from stable_baselines3 import PPO, SAC, TD3

    algos: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC, "td3": TD3}
    cls = algos[cfg.algo]
    kwargs: dict[str, Any] = dict(
        learning_rate=learning_rate(cfg),
        seed=cfg.seed,
        verbose=0,
        device="cpu",
        tensorboard_log=str(out / "tb"),
        policy_kwargs=dict(net_arch=list(cfg.net_arch)),
    )
    import inspect

    known = set(inspect.signature(cls.__init__).parameters) - {"self", "policy", "env"}
    unknown = sorted(set(cfg.algo_kwargs) - known)
    if unknown:
        raise ValueError(
            f"algo_kwargs: unknown key(s) for {cls.__name__}: {', '.join(unknown)}; valid keys: "
            f"{', '.join(sorted(known))}"
        )
    kwargs.update(cfg.algo_kwargs)
    try:
        return cls("MlpPolicy", venv, **kwargs)
    except (AssertionError, ValueError, TypeError) as exc:  # SB3 checks its arguments so
        raise ValueError(
            f"algo_kwargs {cfg.algo_kwargs!r} refused by {cls.__name__}: {exc}"
        ) from None


def validate(model, venv, cfg: TrainConfig) -> float:
    """Mean leader RMSE (or followers' formation RMSE) over the validation seeds."""
    stats = obs_stats_of(venv) if hasattr(venv, "obs_rms") else None
    if cfg.agent == "followers":
        from training.evaluate import run_follower_episodes

        return float(np.mean(run_follower_episodes(model, stats, cfg)))
    ctrl = Controller("current", cfg.residual_config(), model, stats, cfg.mode)
    res = run_episodes(ctrl, cfg.env_config(), cfg.val_seeds, cfg.eval_seconds)
    return float(np.mean(res["rmse"]))


#: settings that may differ on --resume: the run's length (to extend or end it; the summary
#: records the target) and the progress bar; they change nothing the checkpoint holds
RESUME_FREE = ("total_steps", "progress_bar")


def _holds_run(out: Path) -> bool:
    return any(
        (out / p).exists()
        for p in ("config.json", "checkpoint/state.json", "final/model.zip", "summary.json")
    )


def _read_state(path: Path) -> dict:
    st = read_json_file(path, "checkpoint state")
    ok = (
        isinstance(st, dict)
        and isinstance(st.get("num_timesteps"), int)
        and isinstance(st.get("history"), list)
        and isinstance(st.get("best"), (int, float))
    )
    if not ok:
        raise ValueError(
            f"checkpoint state {path} is damaged or foreign: expected an object with "
            "num_timesteps (int), history (list) and best (number)"
        )
    return st


def _check_resume(cfg: TrainConfig, out: Path) -> None:
    """``--resume`` continues the run as it was configured: every setting must be equal."""
    saved = read_json_file(out / "config.json", "training config")
    if not isinstance(saved, dict):
        raise ValueError(f"training config {out / 'config.json'} is not a JSON object")
    now = json.loads(json.dumps(cfg.to_dict()))  # tuples as lists, as saved
    keys = sorted(set(saved) | set(now))
    diff = [k for k in keys if k not in RESUME_FREE and saved.get(k) != now.get(k)]
    if diff:
        shown = "; ".join(f"{k}: {saved.get(k)!r} -> {now.get(k)!r}" for k in diff[:6])
        raise ValueError(
            f"--resume with settings that differ from the run's {out / 'config.json'}: "
            f"{', '.join(diff)} ({shown}); resume with the run's own settings, or start a "
            "new out_dir"
        )


def load_model(cls, path: Path, **kw):
    """``cls.load(path)`` (an SB3 zip), or ``ValueError`` naming a missing or damaged file.

    SB3 zips hold pickled Python objects: load only models you trust.
    """
    if not path.is_file():
        raise ValueError(f"model file {path} is missing")
    try:
        return cls.load(path, device="cpu", **kw)
    except Exception as exc:  # a truncated or foreign zip fails in many ways inside SB3
        raise ValueError(f"model file {path} is damaged or not an SB3 model ({exc!r})") from None


#: s between progress lines when no progress bar is drawn (stdout not a terminal)
PROGRESS_EVERY_S = 30.0

#: what each number of summary.json means
SUMMARY_DEFINITIONS = {
    "num_timesteps": "env steps trained in all (PPO stops at a whole rollout, n_steps x "
    "num_envs, so it may pass total_steps)",
    "wall_time_s": "s of this call's training loop: rollouts, updates, the periodic "
    "validation and checkpoints",
    "validation_time_s": "s of that spent in the periodic validation episodes",
    "steps_per_s": "env steps trained by this call / wall_time_s (validation included)",
    "train_steps_per_s": "env steps trained by this call / (wall_time_s - validation_time_s)",
    "best_val_rmse": "m, the best validation score (mean episode RMSE on val_seeds)",
}


def run_rates(trained: int, wall: float, val_time: float) -> dict[str, float | None]:
    """``steps_per_s`` and ``train_steps_per_s`` as :data:`SUMMARY_DEFINITIONS` defines them.

    None where no step was trained or the time is not positive.
    """
    return {
        "steps_per_s": (trained / wall) if trained > 0 and wall > 0 else None,
        "train_steps_per_s": (
            trained / (wall - val_time) if trained > 0 and wall > val_time else None
        ),
    }


def train(
    cfg: TrainConfig, *, resume: bool = False, force: bool = False, log=print
) -> dict[str, Any]:
    """Train (or resume) a run; returns a summary dict (also in ``out_dir/summary.json``).

    Without ``resume`` an ``out_dir`` that already holds a run is refused unless ``force``
    (which overwrites it); with ``resume`` every setting must equal the run's
    ``config.json`` (except :data:`RESUME_FREE`), which is never rewritten. Nothing is
    written before the settings and the env were accepted.
    """
    _require_sb3()
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(cfg.torch_threads)
    out = Path(cfg.out_dir)
    ckpt = out / "checkpoint"
    state_file = ckpt / "state.json"
    if resume:
        if not state_file.is_file():
            raise ValueError(f"--resume: no checkpoint in {ckpt} (missing {state_file.name})")
        _check_resume(cfg, out)
        st = _read_state(state_file)
    elif not force and _holds_run(out):
        raise ValueError(
            f"out_dir {out} already holds a training run; continue it with --resume, "
            "overwrite it with --force, or choose another out_dir"
        )
    venv = make_train_env(cfg)
    history: list[dict] = []
    best = float("inf")
    if resume:
        from stable_baselines3 import PPO, SAC, TD3

        algos: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC, "td3": TD3}
        cls = algos[cfg.algo]
        stats = find_obs_stats(ckpt)
        if hasattr(venv, "obs_rms") and stats is not None:
            apply_obs_stats(venv, stats)  # the running statistics where the checkpoint left them
        model = load_model(cls, ckpt / "model.zip", env=venv)
        if (ckpt / "replay_buffer.pkl").is_file() and hasattr(model, "replay_buffer"):
            model.replay_buffer = pickle.loads((ckpt / "replay_buffer.pkl").read_bytes())
        history, best = st["history"], st["best"]
        log(f"resuming {out} at step {model.num_timesteps}")
    else:
        model = _build_model(cfg, venv, out)
        out.mkdir(parents=True, exist_ok=True)  # written once everything above was accepted
        _atomic_bytes(out / "config.json", json.dumps(cfg.to_dict(), indent=2).encode())

    off_policy = cfg.algo in ("sac", "td3")
    remaining = cfg.total_steps - model.num_timesteps
    rollout = 0 if off_policy else int(model.n_steps * model.n_envs)
    if rollout and remaining > 0 and remaining % rollout:
        runs_to = model.num_timesteps + -(-remaining // rollout) * rollout
        log(
            f"total_steps={cfg.total_steps:,} is not a multiple of the rollout "
            f"(n_steps x num_envs = {model.n_steps} x {model.n_envs} = {rollout:,} env steps): "
            f"{cfg.algo.upper()} collects whole rollouts and stops at {runs_to:,}"
        )
    show_progress = not (cfg.progress_bar and sys.stdout.isatty())
    val_time = 0.0

    class Periodic(BaseCallback):
        def __init__(self):
            super().__init__()
            self.next_ckpt = (
                model.num_timesteps // cfg.checkpoint_every + 1
            ) * cfg.checkpoint_every
            self.next_eval = (model.num_timesteps // cfg.eval_every + 1) * cfg.eval_every
            self.t_start = self.last_line = time.perf_counter()
            self.n_start = model.num_timesteps

        def _on_step(self) -> bool:
            nonlocal best, val_time
            t = self.model.num_timesteps
            now = time.perf_counter()
            if show_progress and now - self.last_line >= PROGRESS_EVERY_S:
                self.last_line = now
                rate = (t - self.n_start) / max(now - self.t_start, 1e-9)
                log(f"step {t:,}/{cfg.total_steps:,} ({100 * t / cfg.total_steps:.0f} %), "
                    f"{rate:,.0f} env steps/s")  # fmt: skip
            if t >= self.next_eval:
                self.next_eval += cfg.eval_every
                v0 = time.perf_counter()
                score = validate(self.model, venv, cfg)
                val_time += time.perf_counter() - v0
                history.append({"step": int(t), "val_rmse": score})
                self.logger.record("eval/val_rmse", score)
                if score < best:
                    best = score
                    _save_model(self.model, out / "best", venv, False)
            if t >= self.next_ckpt:
                self.next_ckpt += cfg.checkpoint_every
                _save_model(self.model, ckpt, venv, off_policy)
                _atomic_bytes(
                    state_file,
                    json.dumps(
                        {"num_timesteps": int(t), "history": history, "best": best}
                    ).encode(),
                )
            return True

    start_steps = int(model.num_timesteps)
    t0 = time.perf_counter()
    if remaining > 0:
        model.learn(
            remaining,
            callback=Periodic(),
            reset_num_timesteps=not resume,
            progress_bar=cfg.progress_bar,
            tb_log_name="run",
        )
    wall = time.perf_counter() - t0
    _save_model(model, out / "final", venv, False)
    final_score = validate(model, venv, cfg)
    if final_score < best:
        best = final_score
        _save_model(model, out / "best", venv, False)
    history.append({"step": int(model.num_timesteps), "val_rmse": final_score})
    trained = int(model.num_timesteps) - start_steps
    summary = {
        "num_timesteps": int(model.num_timesteps),
        "total_steps": cfg.total_steps,
        "wall_time_s": wall,
        "validation_time_s": val_time,
        **run_rates(trained, wall, val_time),
        "best_val_rmse": best,
        "history": history,
        "definitions": SUMMARY_DEFINITIONS,
    }
    _atomic_bytes(out / "summary.json", json.dumps(summary, indent=2).encode())
    _save_model(model, ckpt, venv, off_policy)
    _atomic_bytes(
        state_file,
        json.dumps(
            {"num_timesteps": int(model.num_timesteps), "history": history, "best": best}
        ).encode(),
    )
    venv.close()
    return summary


def load_controller(run_dir: str | Path, which: str = "final") -> Controller:
    """A trained run as a :class:`Controller` (model + normalisation + its residual setup)."""
    _require_sb3()
    from stable_baselines3 import PPO, SAC, TD3

    run = Path(run_dir)
    cfg_path = run / "config.json"
    if not cfg_path.is_file():
        raise ValueError(f"not a training run (no config.json): {run}")
    from wmrf_env._validation import from_mapping

    raw = read_json_file(cfg_path, "training config")
    if not isinstance(raw, dict):
        raise ValueError(f"training config {cfg_path} is not a JSON object")
    cfg = from_mapping(TrainConfig, raw, where=f"training config {cfg_path}")
    folder = run / which
    if not (folder / "model.zip").is_file():
        raise ValueError(f"no model in {folder}")
    algos: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC, "td3": TD3}
    cls = algos[cfg.algo]
    model = load_model(cls, folder / "model.zip")
    stats = find_obs_stats(folder)
    return Controller(
        f"{cfg.mode}:{run.name}",
        cfg.residual_config(),
        model,
        stats,
        cfg.mode,
        seeds=cfg.train_seeds() + cfg.val_seeds,
    )
