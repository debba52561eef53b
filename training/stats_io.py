"""Normalisation statistics of a training run as plain arrays (``obs_stats.npz``), no pickle.

``wmrf train`` wraps its env in SB3's ``VecNormalize``; :func:`save_obs_stats` writes what
reproduces that wrapper's normalisation exactly: the running mean / variance / count of the
observations (``obs_rms``) and of the discounted returns (``ret_rms``), ``clip_obs``,
``clip_reward``, ``epsilon``, ``gamma``, ``norm_obs`` and ``norm_reward``. One loader,
:func:`load_obs_stats`, serves training resume (:func:`apply_obs_stats` onto a fresh
``VecNormalize``), evaluation and the bench's model controllers
(:meth:`ObsStats.normalize`, the same formula as ``VecNormalize.normalize_obs``).

The per-env discounted return accumulator (``VecNormalize.returns``) is not saved: SB3 resets
it with the env (``reset``, ``set_venv``), which a resumed run does before stepping.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wmrf_env._io import atomic_write_bytes

STATS_FILE = "obs_stats.npz"
LEGACY_FILE = "vecnormalize.pkl"  # pickled RunningMeanStd of older runs: no longer read
FORMAT = 1


@dataclass(frozen=True)
class ObsStats:
    """The normalisation of a ``VecNormalize``: running statistics and its constants."""

    mean: np.ndarray
    var: np.ndarray
    count: float
    clip_obs: float = 10.0
    epsilon: float = 1e-8
    norm_obs: bool = True
    ret_mean: float = 0.0
    ret_var: float = 1.0
    ret_count: float = 1e-4
    clip_reward: float = 10.0
    gamma: float = 0.99
    norm_reward: bool = False

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """``VecNormalize.normalize_obs``: ``clip((obs - mean) / sqrt(var + eps), +-clip_obs)``.

        The result is float32; when ``norm_obs`` is false, it is the observation unchanged, as
        float32.
        """
        obs = np.asarray(obs)
        if not self.norm_obs:
            return obs.astype(np.float32)
        z = (obs - self.mean) / np.sqrt(self.var + self.epsilon)
        return np.clip(z, -self.clip_obs, self.clip_obs).astype(np.float32)


def obs_stats_of(venv) -> ObsStats:
    """A copy of the statistics of a live ``VecNormalize`` (not updated by later steps)."""
    if isinstance(venv.obs_rms, dict):
        raise ValueError("dict observation spaces are not supported")
    o, r = venv.obs_rms, venv.ret_rms
    return ObsStats(
        mean=np.array(o.mean, dtype=np.float64),
        var=np.array(o.var, dtype=np.float64),
        count=float(o.count),
        clip_obs=float(venv.clip_obs),
        epsilon=float(venv.epsilon),
        norm_obs=bool(venv.norm_obs),
        ret_mean=float(r.mean),
        ret_var=float(r.var),
        ret_count=float(r.count),
        clip_reward=float(venv.clip_reward),
        gamma=float(venv.gamma),
        norm_reward=bool(venv.norm_reward),
    )


def obs_stats_bytes(stats: ObsStats) -> bytes:
    """The ``.npz`` file content of ``stats``."""
    buf = io.BytesIO()
    fields = {k: np.asarray(v) for k, v in stats.__dict__.items()}
    # allow_pickle spelled out (numpy's default), so **fields cannot be read as that flag
    np.savez(buf, format=np.asarray(FORMAT), allow_pickle=True, **fields)
    return buf.getvalue()


def save_obs_stats(path: str | Path, venv_or_stats) -> None:
    """Write a ``VecNormalize``'s (or an :class:`ObsStats`') statistics to ``path``, atomically.

    Atomically means to a temporary file in the same folder, then a rename.
    """
    stats = venv_or_stats if isinstance(venv_or_stats, ObsStats) else obs_stats_of(venv_or_stats)
    atomic_write_bytes(path, obs_stats_bytes(stats))


def load_obs_stats(path: str | Path) -> ObsStats:
    """Read a file of :func:`save_obs_stats` (``.npz`` arrays only, ``allow_pickle=False``)."""
    with np.load(Path(path), allow_pickle=False) as z:
        if int(z["format"]) != FORMAT:
            raise ValueError(f"{path}: unknown statistics format {int(z['format'])}")
        kw: dict = {}
        for k in ObsStats.__dataclass_fields__:
            if k not in z.files:
                raise ValueError(f"{path}: missing {k!r}")
            v = z[k]
            if k in ("mean", "var"):
                kw[k] = v.astype(np.float64)
            else:
                kw[k] = bool(v) if k in ("norm_obs", "norm_reward") else float(v)
    return ObsStats(**kw)


def find_obs_stats(folder: str | Path) -> ObsStats | None:
    """The statistics saved in a model folder, or None if it has none.

    Model folders: ``best/``, ``final/``, ``checkpoint/``; a folder has none after a run
    without normalisation. A folder with only the pickle of an older run
    (``vecnormalize.pkl``) is refused: convert it (or retrain), pickles are not loaded.
    """
    folder = Path(folder)
    if (folder / STATS_FILE).is_file():
        return load_obs_stats(folder / STATS_FILE)
    if (folder / LEGACY_FILE).is_file():
        raise ValueError(
            f"{folder / LEGACY_FILE}: pickled statistics are no longer read; this run "
            f"predates {STATS_FILE} (retrain, or convert it with training.stats_io.save_obs_stats)"
        )
    return None


def apply_obs_stats(venv, stats: ObsStats) -> None:
    """Set a (fresh) ``VecNormalize``'s statistics and constants to ``stats``, exactly."""
    o = venv.obs_rms
    if isinstance(o, dict):
        raise ValueError("dict observation spaces are not supported")
    if np.shape(o.mean) != stats.mean.shape:
        raise ValueError(
            f"saved statistics have shape {stats.mean.shape}, the env's {np.shape(o.mean)}"
        )
    o.mean, o.var, o.count = stats.mean.copy(), stats.var.copy(), float(stats.count)
    r = venv.ret_rms
    r.mean = np.array(stats.ret_mean, dtype=np.float64)
    r.var = np.array(stats.ret_var, dtype=np.float64)
    r.count = float(stats.ret_count)
    venv.clip_obs, venv.epsilon, venv.norm_obs = stats.clip_obs, stats.epsilon, stats.norm_obs
    venv.clip_reward, venv.gamma = stats.clip_reward, stats.gamma
    venv.norm_reward = stats.norm_reward
