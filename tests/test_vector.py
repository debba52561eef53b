"""Batched vector env: make_vec, sub-env equals single env, autoreset modes, SB3 VecEnvs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import wmrf_env  # noqa: F401
from baselines.policy import ReferencePolicy
from wmrf_env.envs import FormationEnv, LeaderTrackingEnv
from wmrf_env.vector import FormationVectorEnv

TORQUE = dict(leader_action="torque", follower_action="torque", follower_dynamics="torque")


@pytest.mark.parametrize("env_id", ["wmrf_env/LeaderTracking-v1", "wmrf_env/Formation-v1"])
def test_make_vec_returns_native_batched_env(env_id):
    envs = gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point")
    assert isinstance(envs, FormationVectorEnv)
    obs, infos = envs.reset(seed=0)
    assert obs.shape == envs.observation_space.shape and obs.dtype == np.float32
    assert envs.observation_space.contains(obs)
    obs, r, te, tr, infos = envs.step(envs.action_space.sample())
    assert r.shape == (3,) and te.dtype == bool and tr.dtype == bool
    assert infos["tracking_error"].shape == (3, 3)


def _single_rollout(cls, seed, actions, kw):
    env = cls(**kw)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, r, te, tr, _ = env.step(a)
        out.append(np.append(obs, r))
        if te or tr:
            obs, _ = env.reset()
            out.append(obs)
    return out


@pytest.mark.parametrize(
    "view,cls,kw",
    [
        (
            "formation",
            FormationEnv,
            dict(
                preset="realistic",
                obs_noise=0.02,
                **TORQUE,
                trajectory="random_smooth",
                episode_seconds=0.5,
            ),
        ),
        (
            "leader",
            LeaderTrackingEnv,
            dict(preset="random", param_randomization=0.3, episode_seconds=0.3),
        ),
        ("formation", FormationEnv, dict(preset="random", episode_seconds=2.0)),
    ],
)
def test_sub_env_reproduces_single_env_exactly(view, cls, kw):
    B, steps = 4, 120
    rng = np.random.default_rng(0)
    probe = cls(**kw)
    A = rng.uniform(-0.5, 0.8, (steps, B) + probe.action_space.shape).astype(np.float32)
    venv = FormationVectorEnv(B, view=view, autoreset_mode="next_step", **kw)
    obs, _ = venv.reset(seed=10)
    traces = [[o] for o in obs]
    pending = np.zeros(B, bool)
    for k in range(steps):
        obs, r, te, tr, _ = venv.step(A[k])
        for i in range(B):
            if pending[i]:
                traces[i].append(obs[i])  # next-step autoreset: the first obs of the new episode
            else:
                traces[i].append(np.append(obs[i], r[i]))
        pending = te | tr
    for i in range(B):
        acts = [A[k, i] for k in range(steps) if not (k > 0 and _was_reset_step(traces[i], k))]
        single = _single_rollout(cls, 10 + i, acts, kw)
        got = traces[i]
        assert len(single) >= 2
        n = min(len(single), len(got))
        for a, b in zip(single[:n], got[:n]):
            assert np.array_equal(a, b)


def _was_reset_step(trace, k):
    # entries of length obs_dim (no reward appended) after index 0 are reset observations
    return len(trace[k + 1]) == len(trace[0])


def test_vector_env_is_deterministic_and_seeds_differ():
    def run(seed):
        v = FormationVectorEnv(5, preset="realistic", inner_dt=1e-2)
        o, _ = v.reset(seed=seed)
        outs = [o]
        a = np.full((5, 6), 0.3, np.float32)
        for _ in range(60):
            o, r, *_ = v.step(a)
            outs.append(o)
        return np.array(outs)

    a, b, c = run(3), run(3), run(4)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_same_step_autoreset_reports_final_observation():
    v = FormationVectorEnv(3, autoreset_mode="same_step", episode_seconds=0.3, inner_dt=1e-2)
    v.reset(seed=0)
    a = np.zeros((3, 6), np.float32)
    for _ in range(2):
        o, r, te, tr, info = v.step(a)
        assert not (te | tr).any()
    o, r, te, tr, info = v.step(a)
    assert tr.all()
    assert info["_final_obs"].all()
    # the returned observation is the new episode's first: time fraction back to 0
    assert np.all(o[:, 11] == 0.0)
    assert np.all(np.stack(info["final_obs"])[:, 11] == pytest.approx(1.0))


def test_next_step_autoreset_ignores_action_and_resets():
    v = FormationVectorEnv(2, autoreset_mode="next_step", episode_seconds=0.2, inner_dt=1e-2)
    v.reset(seed=0)
    a = np.zeros((2, 6), np.float32)
    v.step(a)
    o, r, te, tr, _ = v.step(a)
    assert tr.all()
    o, r, te, tr, _ = v.step(np.ones((2, 6), np.float32))
    assert np.all(r == 0.0) and not te.any() and not tr.any()
    assert np.all(o[:, 11] == 0.0)


@pytest.mark.parametrize(
    "bad,match",
    [
        (np.zeros((3, 5)), "shape"),
        (np.full((3, 6), np.nan), "finite"),
        (np.zeros((3, 6), dtype=bool), "dtype"),
    ],
)
def test_vector_env_bad_actions(bad, match):
    v = FormationVectorEnv(3, inner_dt=1e-2)
    v.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        v.step(bad)


def test_vector_env_bad_arguments():
    with pytest.raises(ValueError, match="num_envs"):
        FormationVectorEnv(0)
    with pytest.raises(ValueError, match="view"):
        FormationVectorEnv(2, view="god")
    with pytest.raises(ValueError, match="autoreset_mode"):
        FormationVectorEnv(2, autoreset_mode="never")
    with pytest.raises(ValueError, match="bogus"):
        FormationVectorEnv(2, bogus=3)


def test_batched_reference_policy_matches_single_policies():
    kw = dict(preset="random", inner_dt=1e-2)
    B = 3
    v = FormationVectorEnv(B, **kw)
    v.reset(seed=5)
    bp = ReferencePolicy(v.config, batch=B)
    singles = [ReferencePolicy(v.config) for _ in range(B)]
    for _ in range(15):
        s = v.full_state()
        ab = bp(s)
        for i in range(B):
            ai = singles[i](s[i])
            for k in ai:
                np.testing.assert_allclose(ab[k][i], ai[k], rtol=0, atol=1e-9)
        act = np.concatenate([ab[k] for k in bp.agents], axis=1)
        v.step(act)


def test_reference_policy_in_vector_env_keeps_formation():
    v = FormationVectorEnv(4, preset="random", inner_dt=1e-2)
    v.reset(seed=1)
    p = ReferencePolicy(v.config, batch=4)
    for _ in range(150):
        o, r, te, tr, info = v.step(p.act_flat(v.full_state()))
        assert not te.any()
    assert np.abs(info["formation_error"][..., 0]).max() < 0.1
    assert np.abs(info["tracking_error"][:, :2]).max() < 0.2


def test_sb3_vecenv_and_shared_followers_smoke():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecCheckNan

    from wmrf_env.sb3 import FormationSB3VecEnv, SharedFollowerVecEnv

    venv = VecCheckNan(
        FormationSB3VecEnv(4, view="leader", episode_seconds=0.5), raise_exception=True
    )
    obs = venv.reset()
    assert obs.shape == (4, 12)
    seen_terminal = False
    for _ in range(60):
        obs, r, done, infos = venv.step(np.zeros((4, 2), np.float32))
        if done.any():
            i = int(np.flatnonzero(done)[0])
            assert infos[i]["terminal_observation"].shape == (12,)
            assert infos[i]["TimeLimit.truncated"] is True
            seen_terminal = True
    assert seen_terminal
    shared = SharedFollowerVecEnv(3, inner_dt=1e-2, episode_seconds=0.5)
    assert shared.num_envs == 6
    o = shared.reset()
    assert o.shape == (6, 12)
    for _ in range(5):
        o, r, d, infos = shared.step(np.zeros((6, 2), np.float32))
    assert d.all() and infos[5]["terminal_observation"].shape == (12,)
    model = PPO("MlpPolicy", shared, n_steps=16, batch_size=48, n_epochs=1, seed=0, verbose=0)
    model.learn(96)
    o, r, d, i = shared.step(np.zeros((6, 2), np.float32))
    assert r.dtype == np.float32 and np.all(np.isfinite(r))


def test_a_vector_env_gives_sb3_its_own_vecenv_with_the_same_settings():
    """SB3 refuses a Gymnasium VectorEnv with a misleading message; ``as_sb3(envs)`` builds
    the native VecEnv with the same settings, whose first observations equal the vector
    env's."""
    pytest.importorskip("stable_baselines3")
    import gymnasium as gym
    from stable_baselines3 import PPO

    envs = gym.make_vec(
        "wmrf_env/LeaderTracking-v1", num_envs=3, vectorization_mode="vector_entry_point"
    )
    from wmrf_env.sb3 import as_sb3

    venv = as_sb3(envs)
    assert venv.num_envs == 3 and venv.venv.config == envs.config and venv.venv.view == "leader"
    assert venv.venv.task.max_steps == envs.task.max_steps
    obs_vec, _ = envs.reset(seed=4)
    venv.seed(4)
    np.testing.assert_array_equal(venv.reset(), obs_vec)
    PPO("MlpPolicy", venv, n_steps=8, batch_size=24, seed=0)  # SB3 accepts it
    with pytest.raises(TypeError, match="as_sb3 needs a FormationVectorEnv"):
        as_sb3(venv)


@pytest.mark.parametrize(
    "kw",
    [
        dict(
            preset="realistic",
            trajectory="random_smooth",
            param_randomization=0.3,
            leader_link={"delay": (0.0, 0.3), "jitter": 0.05, "dropout": (0.0, 0.2)},
            disturbance_ranges={"coulomb": (1.0, 3.0), "viscous": (0.5, 2.0)},
        ),
        dict(preset="random", initial="random", disturbed="all", **TORQUE),
    ],
    ids=["realistic_link", "torque_all_disturbed"],
)
def test_a_batched_reset_of_some_rows_is_their_resets_one_by_one(kw):
    """``reset_rows`` (what the vector env's autoreset calls) draws each row's episode from
    its own Generator exactly as resetting the rows one at a time does (oracle: one
    ``reset`` per row), for rows 1 and 3 of 5 after a first reset of all."""
    from wmrf_env.config import make_config
    from wmrf_env.envs.core import FormationTask

    cfg = make_config(kw.pop("preset"), **kw)
    tasks = [FormationTask(cfg, 5), FormationTask(cfg, 5)]
    for task in tasks:
        task.reset_rows([np.random.default_rng(s) for s in range(5)], np.arange(5))
        task.step(np.random.default_rng(9).uniform(-1, 1, (5, 1 + task.n, 2)))
    rows = np.array([1, 3])
    gens = [[np.random.default_rng(100 + r) for r in rows] for _ in tasks]
    tasks[0].reset_rows(gens[0], rows)
    for g, r in zip(gens[1], rows):
        tasks[1].reset(g, np.array([r]))
    a, b = (t.engine for t in tasks)
    for name in ("t", "k", "leader", "followers"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    for x, y in zip(a.leader_aux + a.follower_aux, b.leader_aux + b.follower_aux):
        np.testing.assert_array_equal(x, y)
    for p, q in ((a.leader_plant, b.leader_plant), (a.follower_plant, b.follower_plant)):
        for x, y in zip(p, q) if isinstance(p, tuple) else [(p, q)]:
            np.testing.assert_array_equal(x, y)
    t = np.linspace(0.0, 3.0, 7)
    dists = ((a.leader_dist, b.leader_dist, (5,)), (a.follower_dist, b.follower_dist, (5, a.n)))
    for da, db, shape in dists:
        for tk in t:
            vel = np.full(shape + (2,), 0.7)
            np.testing.assert_array_equal(da(tk, vel), db(tk, vel))
    for ta, tb in zip(a.trajectories, b.trajectories):
        np.testing.assert_array_equal(ta(t).pose, tb(t).pose)
    if tasks[0].link is not None:
        la, lb = tasks[0].link, tasks[1].link
        for name in ("delay", "jitter", "dropout", "held", "buf", "arrive"):
            np.testing.assert_array_equal(getattr(la, name), getattr(lb, name), err_msg=name)
    # the next steps agree too (the links' own Generators included)
    act = np.random.default_rng(5).uniform(-1, 1, (5, 1 + a.n, 2))
    for _ in range(3):
        ra, rb = tasks[0].step(act), tasks[1].step(act)
        np.testing.assert_array_equal(ra[0], rb[0])
        for x, y in zip(tasks[0].observations(None), tasks[1].observations(None)):
            np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("kernels", [True, False], ids=["compiled", "numpy"])
@pytest.mark.parametrize(
    "kw",
    [
        dict(preset="random", param_randomization=0.3),
        dict(preset="realistic", trajectory="random_smooth"),
    ],
    ids=["shared_trajectory_randomized_plant", "per_row_trajectories"],
)
def test_derived_quantities_after_a_partial_reset_are_a_full_recomputation(
    monkeypatch, kernels, kw
):
    """After resets of some rows (and a restore of others), the engine recomputes its cached
    references, errors and formation states for those rows only; the result must equal a
    recomputation of every row from the state (oracle: ``derived()`` with the cache
    dropped), and quantities read before the reset keep their values."""
    import wmrf_env._compiled as _compiled
    from wmrf_env.config import make_config
    from wmrf_env.envs.core import FormationTask

    monkeypatch.setattr(_compiled, "ENABLED", kernels and _compiled.ENABLED)
    kw = dict(kw)  # the parametrized dict is shared between the kernel cases
    cfg = make_config(kw.pop("preset"), **kw)
    task = FormationTask(cfg, 6)
    task.reset_rows([np.random.default_rng(s) for s in range(6)], np.arange(6))
    rng = np.random.default_rng(3)
    for _ in range(3):
        task.step(rng.uniform(-1, 1, (6, 1 + task.n, 2)))
    eng = task.engine
    before = eng.derived()
    kept = before.leader_error.copy()
    snap = eng.snapshot()
    task.step(rng.uniform(-1, 1, (6, 1 + task.n, 2)))
    eng.derived()
    task.reset_rows([np.random.default_rng(50), np.random.default_rng(51)], np.array([4, 1]))
    eng.restore_rows(snap, np.array([2]))
    task.reset(np.random.default_rng(52), np.array([1]))
    patched = eng.derived()
    eng._derived = None  # the oracle: every row recomputed from the state
    full = eng.derived()
    for name, a, b in zip(patched._fields, patched, full):
        for x, y in zip(a, b) if isinstance(a, tuple) else [(a, b)]:
            np.testing.assert_array_equal(x, y, err_msg=name)
    np.testing.assert_array_equal(before.leader_error, kept)
    assert not np.array_equal(patched.leader_error[1], kept[1])  # row 1 did change


@pytest.mark.parametrize(
    "rows",
    [np.array([2, 0]), np.array([False, True, True, False]), slice(1, 3), [3, 3, 1], np.arange(4)],
    ids=["unsorted", "mask", "slice", "duplicates", "all"],
)
def test_a_restore_after_derived_quantities_were_read_recomputes_the_restored_rows(rows):
    """``restore_rows`` with any index (unsorted, a mask, a slice, duplicates, every row)
    after the derived quantities were read: each row must equal a recomputation from the
    state (oracle: ``derived()`` with the cache dropped)."""
    from wmrf_env.config import FormationConfig
    from wmrf_env.engine import FormationEngine

    e = FormationEngine(FormationConfig(disturbance="none", initial="random"), 4)
    e.reset(np.random.default_rng(0))
    snap = e.snapshot()
    e.step(np.full((4, 2), [1.0, 0.3]), np.full((4, e.n, 2), [1.0, 0.1]))
    e.derived()
    e.restore_rows(snap, rows)
    got = e.derived()
    e._derived = None
    want = e.derived()
    for name, a, b in zip(got._fields, got, want):
        for x, y in zip(a, b) if isinstance(a, tuple) else [(a, b)]:
            np.testing.assert_array_equal(x, y, err_msg=name)
