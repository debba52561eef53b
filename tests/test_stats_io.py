"""Normalisation statistics as ``.npz`` arrays: round trip, exact normalisation, exact resume."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from training.stats_io import (
    STATS_FILE,
    ObsStats,
    apply_obs_stats,
    find_obs_stats,
    load_obs_stats,
    obs_stats_of,
    save_obs_stats,
)


def _cfg(tmp_path, extra=()):
    from training.config import load_config

    return load_config(
        None,
        [
            f'out_dir="{tmp_path}"',
            "num_envs=2",
            'env={"episode_seconds": 2.0}',
            "progress_bar=false",
            "total_steps=600",
            "checkpoint_every=200",
            "eval_every=300",
            "eval_seconds=1.0",
            "val_seeds=[7]",
            'algo_kwargs={"n_steps": 100, "batch_size": 100, "n_epochs": 1}',
            *extra,
        ],
    )


def _stepped_venv(tmp_path, steps=50, seed=0):
    """The training env (VecNormalize on top), stepped with random actions."""
    pytest.importorskip("stable_baselines3")
    from training.train import make_train_env

    venv = make_train_env(_cfg(tmp_path))
    venv.reset()
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        venv.step(rng.uniform(-1, 1, (venv.num_envs, 2)).astype(np.float32))
    return venv


def _assert_same(a: ObsStats, b: ObsStats) -> None:
    for k in ObsStats.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)


def test_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(1)
    s = ObsStats(
        mean=rng.normal(size=5),
        var=rng.uniform(0.1, 3, 5),
        count=1234.0001,
        clip_obs=5.0,
        epsilon=1e-6,
        ret_mean=-0.3,
        ret_var=2.5,
        ret_count=99.0001,
        clip_reward=3.0,
        gamma=0.97,
        norm_reward=True,
    )
    save_obs_stats(tmp_path / STATS_FILE, s)
    back = load_obs_stats(tmp_path / STATS_FILE)
    _assert_same(s, back)
    _assert_same(find_obs_stats(tmp_path), s)
    assert find_obs_stats(tmp_path / "nothing") is None
    with np.load(tmp_path / STATS_FILE, allow_pickle=False) as z:  # plain arrays only
        assert {"mean", "var", "count", "clip_obs", "epsilon"} <= set(z.files)


@pytest.mark.reliability("files")
def test_pickled_statistics_are_refused(tmp_path):
    (tmp_path / "vecnormalize.pkl").write_bytes(pickle.dumps({"mean": 0}))
    with pytest.raises(ValueError, match="no longer read"):
        find_obs_stats(tmp_path)


def test_saved_stats_of_a_vecnormalize_normalise_exactly_as_it_does(tmp_path):
    venv = _stepped_venv(tmp_path)
    save_obs_stats(tmp_path / STATS_FILE, venv)
    s = load_obs_stats(tmp_path / STATS_FILE)
    np.testing.assert_array_equal(s.mean, venv.obs_rms.mean)
    np.testing.assert_array_equal(s.var, venv.obs_rms.var)
    assert s.count == venv.obs_rms.count and s.ret_count == venv.ret_rms.count
    assert s.ret_var == venv.ret_rms.var and s.clip_obs == venv.clip_obs
    raw = venv.get_original_obs()
    raw = np.concatenate([raw, 100.0 * raw])  # some beyond the clip
    got = s.normalize(raw)
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, venv.normalize_obs(raw))
    assert np.abs(got).max() == venv.clip_obs

    from training.evaluate import Controller
    from wmrf_env.residual import ResidualConfig

    class Echo:  # the policy sees the normalised observation
        def predict(self, obs, deterministic=True):
            return obs[:, :2], None

    ctrl = Controller("echo", ResidualConfig(), Echo(), s)
    np.testing.assert_array_equal(ctrl.act(raw), venv.normalize_obs(raw)[:, :2])
    venv.close()


def test_resume_continues_from_the_same_stats(tmp_path):
    from training.train import make_train_env

    a = _stepped_venv(tmp_path)
    save_obs_stats(tmp_path / STATS_FILE, a)
    b = make_train_env(_cfg(tmp_path))  # fresh, as training resume builds it
    apply_obs_stats(b, find_obs_stats(tmp_path))
    _assert_same(obs_stats_of(a), obs_stats_of(b))
    # the same env seed and actions from here: identical normalised obs, rewards and stats
    a.seed(123)
    b.seed(123)
    np.testing.assert_array_equal(a.reset(), b.reset())
    rng = np.random.default_rng(9)
    for _ in range(30):
        act = rng.uniform(-1, 1, (a.num_envs, 2)).astype(np.float32)
        oa, ra, da, _ = a.step(act)
        ob, rb, db, _ = b.step(act)
        np.testing.assert_array_equal(oa, ob)
        np.testing.assert_array_equal(ra, rb)
    _assert_same(obs_stats_of(a), obs_stats_of(b))
    a.close()
    b.close()


def test_train_resume_restores_the_checkpoint_stats_exactly(tmp_path):
    pytest.importorskip("stable_baselines3")
    from training.train import train

    train(_cfg(tmp_path), log=lambda *a: None)
    before = load_obs_stats(tmp_path / "checkpoint" / STATS_FILE)
    assert before.count > 1 and before.ret_count > 1 and before.norm_reward
    # nothing left to train: the checkpoint is rewritten from the restored env, unchanged
    train(_cfg(tmp_path), resume=True, log=lambda *a: None)
    _assert_same(before, load_obs_stats(tmp_path / "checkpoint" / STATS_FILE))
    for which in ("best", "final"):
        assert (tmp_path / which / STATS_FILE).is_file()
