"""Residual wrappers (identity at zero, saturation) and the training/eval workflow."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from conftest import kill_when

import wmrf_env  # noqa: F401
from baselines.policy import ReferencePolicy
from wmrf_env import formation_v0
from wmrf_env.residual import ResidualConfig, ResidualEnv, ResidualParallelEnv, ResidualVectorEnv
from wmrf_env.vector import FormationVectorEnv


@pytest.mark.parametrize(
    "kw",
    [
        dict(preset="random"),  # leader torque mode: residual added to the ATSMC torque
        dict(preset="random", leader_action="velocity", inner_dt=1e-2),  # torque offset
    ],
)
def test_zero_residual_is_the_reference_gym(kw):
    e1 = gym.make("wmrf_env/LeaderTracking-v1", **kw).unwrapped
    e2 = ResidualEnv(gym.make("wmrf_env/LeaderTracking-v1", **kw).unwrapped, ResidualConfig())
    o1, _ = e1.reset(seed=3)
    o2, _ = e2.reset(seed=3)
    p = ReferencePolicy(e1.config)
    assert np.array_equal(o1, o2[:12])
    for _ in range(150):
        o1, r1, t1, tr1, _ = e1.step(p.act_flat(e1.full_state()))
        o2, r2, t2, tr2, info = e2.step(np.zeros(2))
        assert np.array_equal(o1, o2[:12]) and r1 == r2 and t1 == t2
    np.testing.assert_array_equal(info["residual"], 0.0)


def test_zero_residual_is_the_reference_pettingzoo():
    kw = dict(preset="paper", inner_dt=1e-2)
    e1 = formation_v0.parallel_env(**kw)
    e2 = ResidualParallelEnv(formation_v0.parallel_env(**kw), ResidualConfig(alpha=[0.4, 0, 0]))
    e1.reset(seed=0)
    e2.reset(seed=0)
    p = ReferencePolicy(e1.config)
    for _ in range(60):
        o1, *_ = e1.step(p(e1.full_state()))
        o2, *_ = e2.step({a: np.zeros(2) for a in e2.possible_agents})
        for a in o1:
            assert np.array_equal(o1[a], o2[a][:12])


def test_zero_residual_is_the_reference_vector():
    kw = dict(preset="random", view="leader")
    v1 = FormationVectorEnv(3, autoreset_mode="same_step", **kw)
    v2 = ResidualVectorEnv(3, ResidualConfig(alpha=0.7), **kw)
    o1, _ = v1.reset(seed=1)
    o2, _ = v2.reset(seed=1)
    p = ReferencePolicy(v1.config, batch=3)
    for _ in range(120):
        o1, r1, *_ = v1.step(p.act_flat(v1.full_state()))
        o2, r2, *_ = v2.step(np.zeros((3, 2)))
        assert np.array_equal(o1, o2[:, :12]) and np.array_equal(r1, r2)


def test_residual_saturates_after_the_sum_and_reports_it():
    env = ResidualEnv(gym.make("wmrf_env/LeaderTracking-v1").unwrapped, ResidualConfig(alpha=1.0))
    env.reset(seed=0)
    ref = env.core.a_ref[0, 0].copy()
    _, _, _, _, info = env.step(np.array([1.0, -1.0]))
    raw = ref + np.array([1.0, -1.0])
    np.testing.assert_allclose(info["clipped"][0], np.abs(raw - np.clip(raw, -1, 1)))
    np.testing.assert_allclose(info["reference_action"][0], ref)
    applied = info["applied_input"] / np.asarray(env.unwrapped.config.u_max)
    np.testing.assert_allclose(applied, np.clip(raw, -1, 1), atol=1e-12)


def test_alpha_schedule_ramps_linearly():
    env = ResidualEnv(
        gym.make("wmrf_env/LeaderTracking-v1").unwrapped,
        ResidualConfig(alpha=0.8, alpha_warmup_steps=4),
    )
    env.reset(seed=0)
    scales = []
    for _ in range(6):
        scales.append(float(env.core.scale()[0]))
        env.step(np.zeros(2))
    np.testing.assert_allclose(scales, [0.0, 0.2, 0.4, 0.6, 0.8, 0.8])


@pytest.mark.parametrize(
    "kw,field",
    [
        (dict(alpha=-0.1), "alpha"),
        (dict(level="jerk"), "level"),
        (dict(alpha_warmup_steps=-1), "alpha_warmup_steps"),
    ],
)
def test_bad_residual_config(kw, field):
    with pytest.raises(ValueError, match=field):
        ResidualConfig(**kw)


@pytest.mark.reliability("cli")
def test_bad_training_configs_fail_before_training(tmp_path):
    from training.config import load_config

    with pytest.raises(ValueError, match="bogus"):
        load_config(None, ["bogus=1"])
    with pytest.raises(ValueError, match="total_steps"):
        load_config(None, ["total_steps=0"])
    with pytest.raises(ValueError, match="alpha"):
        load_config(None, ['residual={"alpha": -1}'])
    with pytest.raises(ValueError, match="param_randomization"):
        load_config(None, ['env={"param_randomization": 5}'])
    with pytest.raises(ValueError, match="not found"):
        load_config(str(tmp_path / "missing.json"))
    from training.train import train

    cfg = load_config(None, [f'out_dir="{tmp_path / "nothing"}"'])
    pytest.importorskip("stable_baselines3")
    with pytest.raises(ValueError, match="resume"):
        train(cfg, resume=True)


def _tiny(tmp_path, algo, extra=()):
    from training.config import load_config

    sets = [
        f"algo={json.dumps(algo)}",
        f'out_dir="{tmp_path}"',
        "total_steps=600",
        "num_envs=2",
        "checkpoint_every=200",
        "eval_every=300",
        "eval_seconds=1.0",
        "progress_bar=false",
        'env={"episode_seconds": 2.0}',
        "val_seeds=[7, 8]",
    ]
    if algo == "ppo":
        sets.append('algo_kwargs={"n_steps": 100, "batch_size": 100, "n_epochs": 1}')
    else:
        sets.append('algo_kwargs={"learning_starts": 100, "batch_size": 64, "buffer_size": 5000}')
    return load_config(None, sets + list(extra))


@pytest.mark.reliability("overwrite")
@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_train_save_load_resume_eval_smoke(tmp_path, algo):
    pytest.importorskip("stable_baselines3")
    from training.report import evaluate
    from training.train import load_controller, train

    cfg = _tiny(tmp_path, algo)
    s1 = train(cfg, log=lambda *a: None)
    assert s1["num_timesteps"] >= 600
    assert (tmp_path / "checkpoint" / "model.zip").is_file()
    assert (tmp_path / "checkpoint" / "obs_stats.npz").is_file()
    assert not list(tmp_path.rglob("vecnormalize.pkl"))  # statistics are arrays, not pickles
    if algo == "sac":
        assert (tmp_path / "checkpoint" / "replay_buffer.pkl").is_file()
    cfg2 = _tiny(tmp_path, algo, ["total_steps=1000"])
    s2 = train(cfg2, resume=True, log=lambda *a: None)
    assert s2["num_timesteps"] >= 1000
    ctrl = load_controller(tmp_path)
    assert ctrl.obs_stats.mean.shape == ctrl.model.observation_space.shape
    res = evaluate(cfg2, [ctrl], [11, 12], 1.0)
    from training.comparators import COMPARATORS

    assert set(res["controllers"]) == set(COMPARATORS) | {ctrl.name}
    for e in res["controllers"].values():
        assert np.isfinite(e["effort"]["mean"]) and e["rmse"]["n"] == 2
    run = res["controllers"][ctrl.name]
    assert set(run["rmse_change_vs"]) == set(COMPARATORS)
    assert res["best_deployable"] in COMPARATORS
    assert not COMPARATORS[res["best_deployable"]].privileged
    with pytest.raises(ValueError, match="overlap training/validation seeds: \\[1\\]"):
        evaluate(cfg2, [ctrl], [1, 12], 1.0)  # seed 1 is training env 1's (seed 0 * 1000 + 1)
    from wmrf_env.cli import main

    out = tmp_path / "eval"
    args = ["eval", "--runs", str(tmp_path), "--seeds", "11:13", "--seconds", "1"]
    rc = main(args + ["--out", str(out), "--comparators", "reference,reference_integral"])
    assert rc == 0
    saved = json.loads((out / "eval.json").read_text())
    assert saved["seeds"] == [11, 12] and (out / "eval.md").is_file()
    assert set(saved["controllers"]) == {"reference", "reference_integral", ctrl.name}
    assert (out / "learning_curves.png").is_file()
    before = (out / "eval.json").read_bytes()
    assert main(args + ["--out", str(out)]) == 2  # a rerun never overwrites silently
    assert (out / "eval.json").read_bytes() == before
    force = ["--out", str(out), "--force"]
    assert main(args + force + ["--comparators", "nope"]) == 2
    assert main(["eval", "--runs", str(tmp_path), "--seeds", "7:9", *force]) == 2


@pytest.mark.reliability("faults")
def test_training_killed_then_resumed_reaches_target(tmp_path):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "run"
    args = [
        sys.executable,
        "-m",
        "wmrf_env.cli",
        "train",
        "--set",
        f'out_dir="{out}"',
        "--set",
        "total_steps=6000",
        "--set",
        "num_envs=2",
        "--set",
        "checkpoint_every=500",
        "--set",
        "eval_every=100000",
        "--set",
        "progress_bar=false",
        "--set",
        'env={"episode_seconds": 2.0}',
        "--set",
        'algo_kwargs={"n_steps": 100, "batch_size": 100, "n_epochs": 1}',
    ]
    state = out / "checkpoint" / "state.json"
    kill_when(args, state.is_file, 120, settle=0.5)
    assert state.is_file()
    done_before = json.loads(state.read_text())["num_timesteps"]
    assert done_before < 6000
    env = dict(os.environ)
    r = subprocess.run(args + ["--resume"], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["num_timesteps"] >= 6000


def test_committed_recipes_load_and_validate():
    from pathlib import Path

    from training.config import load_config

    recipes = sorted((Path(__file__).resolve().parents[1] / "training" / "recipes").glob("*.json"))
    assert len(recipes) >= 3
    for r in recipes:
        cfg = load_config(str(r))
        assert cfg.total_steps > 0 and not set(cfg.val_seeds) & set(range(2000, 2030))
        cfg.env_config()
        cfg.residual_config()


def test_shared_followers_zero_residual_is_the_reference():
    pytest.importorskip("stable_baselines3")
    from wmrf_env.sb3 import SharedFollowerVecEnv

    kw = dict(preset="random", inner_dt=1e-2)
    shared = SharedFollowerVecEnv(2, residual_alpha=0.5, **kw)
    shared.seed(4)
    obs = shared.reset()
    assert obs.shape == (4, 14)
    ref_env = FormationVectorEnv(2, autoreset_mode="same_step", **kw)
    ref_env.reset(seed=4)
    pol = ReferencePolicy(ref_env.config, batch=2)
    for _ in range(40):
        o_ref, *_ = ref_env.step(pol.act_flat(ref_env.full_state()))
        obs, r, d, infos = shared.step(np.zeros((4, 2), np.float32))
        np.testing.assert_array_equal(obs[:, :12], o_ref[:, 12:].reshape(4, 12))


def test_slot_distance_is_the_distance_of_the_placed_poses():
    from wmrf_env.formation import formation_to_pose, slot_distance

    rng = np.random.default_rng(3)
    slots = np.array([[1.0, np.pi / 2, 0.0], [2.0, -2.5, 0.3]])
    err = rng.normal(0.0, 0.4, (50, 2, 3))
    leader = rng.normal(0.0, 3.0, (50, 1, 3))
    p = formation_to_pose(leader, slots + err, 0.1)[..., :2]
    pd = formation_to_pose(leader, np.broadcast_to(slots, err.shape), 0.1)[..., :2]
    np.testing.assert_allclose(
        slot_distance(err, slots), np.linalg.norm(p - pd, axis=-1), rtol=0, atol=1e-12
    )


def test_shared_followers_tracking_reward_and_the_failure_floor():
    """Oracle: reward = -dt (|p - p^d| / sigma) after t0, with the slot distance recomputed
    from the engine's poses; a lost formation's last step adds the floor for the seconds
    left; the infos hold that last step, not the next episode's first."""
    pytest.importorskip("stable_baselines3")
    from wmrf_env.formation import formation_to_pose
    from wmrf_env.residual import ResidualConfig
    from wmrf_env.sb3 import SharedFollowerVecEnv

    res = ResidualConfig(reward="tracking", reward_after=0.05, reward_error_scale=0.02)
    env = dict(preset="random", inner_dt=1e-2, episode_seconds=3.0, rho_limits=(0.05, 1.3))
    shared = SharedFollowerVecEnv(1, residual_alpha=0.5, reference=res, **env)
    shared.seed(7)
    shared.reset()
    eng, cfg = shared.venv.task.engine, shared.venv.config
    push = np.array([[1.0, 1.0], [0.0, 0.0]], np.float32)  # follower 1 turns away
    for k in range(300):
        obs, r, dones, infos = shared.step(push)
        t = (k + 1) * cfg.resolved_step_dt
        effort = res.residual_effort_weight * np.sum((0.5 * push) ** 2, axis=1)
        dist = np.array([i["slot_distance"] for i in infos])
        if dones[0]:
            break
        pd = formation_to_pose(eng.leader[:, None, :3], eng.slots, eng.leader_d())
        want = np.linalg.norm(eng.followers[0, :, :2] - pd[0, :, :2], axis=-1)
        np.testing.assert_allclose(dist, want, rtol=0, atol=1e-9)
        track = (dist / 0.02) if t >= 0.05 else 0.0
        np.testing.assert_allclose(r, -cfg.resolved_step_dt * (track + effort), rtol=1e-5)
    assert dones[0] and not infos[0]["TimeLimit.truncated"]  # lost, before the 3 s limit
    assert max(dist) > 0.5  # the lost formation's last distances, not a fresh episode's
    left = cfg.episode_seconds - t
    expect = -cfg.resolved_step_dt * (dist / 0.02 + effort) - left * (cfg.max_tracking_error / 0.02)
    np.testing.assert_allclose(r, expect, rtol=1e-5)


def test_the_age_gate_leaves_the_reference_alone_at_the_assumed_delay():
    """Oracle: at the predictor's assumed delay (fixed 0.2 s link) a gated residual moves
    nothing (the trajectory is the zero residual's, bit for bit); 0.1 s off it acts in full;
    the factor is the documented clip((|age - tau| - dt/2) / age_gate, 0, 1)."""
    pytest.importorskip("stable_baselines3")
    from baselines.predictor import PredictorConfig
    from wmrf_env.residual import ResidualConfig
    from wmrf_env.sb3 import SharedFollowerVecEnv

    res = ResidualConfig(
        predictor=PredictorConfig(horizon=0.2), observe_link_age=True, age_gate=0.05
    )
    got = res.age_gate_factor([0.0, 0.2, 0.205, 0.23, 0.26, 0.1, 0.2 + 1e-12], 0.01)
    np.testing.assert_allclose(got, [1.0, 0.0, 0.0, 0.5, 1.0, 1.0, 0.0], atol=1e-9)
    np.testing.assert_array_equal(ResidualConfig().age_gate_factor([0.0, 0.3], 0.01), 1.0)
    with pytest.raises(ValueError, match="age_gate=0.05 needs observe_link_age"):
        ResidualConfig(age_gate=0.05)
    with pytest.raises(ValueError, match="age_gate"):
        ResidualConfig(observe_link_age=True, age_gate=-1.0)

    def run(delay, push):
        link = {"delay": [delay, delay]}
        env = dict(preset="random", leader_action="torque", step_dt=0.01, leader_link=link)
        shared = SharedFollowerVecEnv(1, residual_alpha=0.5, reference=res, **env)
        shared.seed(3)
        obs = [shared.reset()]
        for k in range(60):  # the held state ages 0, 0.01, ... until the first one arrives
            a = push if k >= 25 else 0.0
            obs.append(shared.step(np.full((2, 2), a, np.float32))[0])
            assert k < 30 or obs[-1][0, -1] == np.float32(delay)  # the observed age
        return np.array(obs)

    np.testing.assert_array_equal(run(0.2, 1.0), run(0.2, 0.0))
    assert np.abs(run(0.3, 1.0) - run(0.3, 0.0)).max() > 1e-3


def test_train_followers_smoke(tmp_path):
    pytest.importorskip("stable_baselines3")
    from training.config import load_config
    from training.train import train

    cfg = load_config(
        None,
        [
            'agent="followers"',
            'mode="residual"',
            "total_steps=400",
            "num_envs=2",
            f'out_dir="{tmp_path}"',
            "checkpoint_every=200",
            "eval_every=200",
            "eval_seconds=1.0",
            "progress_bar=false",
            'env={"inner_dt": 0.01}',
            "val_seeds=[5]",
            'algo_kwargs={"n_steps": 100, "batch_size": 100, "n_epochs": 1}',
        ],
    )
    summary = train(cfg, log=lambda *a: None)
    assert summary["num_timesteps"] >= 400 and np.isfinite(summary["best_val_rmse"])


def test_failed_episodes_never_score_better_than_the_threshold():
    from training.config import load_config
    from training.evaluate import Controller, run_episodes

    class FullThrottle:
        def predict(self, obs, deterministic=True):
            return np.ones((len(obs), 2), np.float32), None

    cfg = load_config(None, [])
    env_cfg = cfg.env_config()
    ctrl = Controller("bad", cfg.residual_config(), FullThrottle(), None, "pure")
    out = run_episodes(ctrl, env_cfg, [1, 2], 30.0)
    assert out["failed"].all()
    assert np.all(out["rmse"] >= env_cfg.max_tracking_error)


def test_evaluation_uses_the_full_alpha_after_warm_up():
    from training.config import load_config
    from training.evaluate import Controller, run_episodes

    class Push:
        def predict(self, obs, deterministic=True):
            return np.full((len(obs), 2), 0.5, np.float32), None

    cfg = load_config(None, ['residual={"alpha": 0.3, "alpha_warmup_steps": 100000}'])
    env_cfg = cfg.env_config()
    ref = run_episodes(Controller("ref", cfg.residual_config()), env_cfg, [3], 6.0)
    pushed = run_episodes(Controller("push", cfg.residual_config(), Push()), env_cfg, [3], 6.0)
    assert pushed["effort"][0] != ref["effort"][0]


@pytest.mark.parametrize("leader_action", ["torque", "velocity"])
def test_residual_env_is_a_real_wrapper(leader_action):
    from gymnasium.wrappers import TransformReward

    kw = dict(preset="random", leader_action=leader_action, inner_dt=1e-2)
    env = ResidualEnv(gym.make("wmrf_env/LeaderTracking-v1", max_episode_steps=10, **kw))
    env.reset(seed=0)
    steps, trunc = 0, False
    while not trunc:
        _, _, term, trunc, _ = env.step(np.full(2, 0.1))
        assert not term
        steps += 1
    assert steps == 10  # the inner TimeLimit is honoured
    plain = ResidualEnv(gym.make("wmrf_env/LeaderTracking-v1", **kw))
    scaled = ResidualEnv(
        TransformReward(gym.make("wmrf_env/LeaderTracking-v1", **kw), lambda r: 3 * r)
    )
    plain.reset(seed=1)
    scaled.reset(seed=1)
    for _ in range(5):
        a = np.array([0.2, -0.3])
        _, r1, *_ = plain.step(a)
        _, r3, *_ = scaled.step(a)
        assert r3 == pytest.approx(3 * r1) and r1 != 0.0  # the inner TransformReward applies


def test_residual_parallel_and_vector_envs_derive_from_the_wrapper_bases():
    from gymnasium.vector import VectorWrapper
    from pettingzoo.utils.wrappers import BaseParallelWrapper

    p = ResidualParallelEnv(
        formation_v0.parallel_env(preset="paper", inner_dt=1e-2), ResidualConfig(alpha=[0.3, 0, 0])
    )
    assert isinstance(p, BaseParallelWrapper) and p.unwrapped is p.env.unwrapped
    v = ResidualVectorEnv(FormationVectorEnv(2, autoreset_mode="same_step", view="leader"))
    assert isinstance(v, VectorWrapper)
    assert v.observation_space.shape == (2, 12 + 2)
    with pytest.raises(ValueError, match="same_step"):
        ResidualVectorEnv(FormationVectorEnv(2, view="leader"))
    with pytest.raises(TypeError, match="env keywords"):
        ResidualVectorEnv(FormationVectorEnv(2, autoreset_mode="same_step"), view="leader")


def test_torque_offset_is_a_held_input_not_a_step_keyword():
    env = gym.make("wmrf_env/LeaderTracking-v1", leader_action="torque")
    env.reset(seed=0)
    with pytest.raises(TypeError):
        env.unwrapped.step(np.zeros(2), leader_torque_offset=np.ones(2))
    env.unwrapped.set_leader_torque_offset([5.0, -5.0])
    for _ in range(2):  # held from step to step
        _, _, _, _, info = env.step(np.zeros(2))
        np.testing.assert_array_equal(info["applied_input"], [5.0, -5.0])
    env.reset(seed=0)  # a new episode resets it
    _, _, _, _, info = env.step(np.zeros(2))
    np.testing.assert_array_equal(info["applied_input"], [0.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        env.unwrapped.set_leader_torque_offset([np.nan, 0.0])
    vel = gym.make("wmrf_env/LeaderTracking-v1", leader_action="velocity", inner_dt=1e-2)
    vel.reset(seed=0)
    _, _, _, _, off = vel.step(np.zeros(2))
    vel.reset(seed=0)
    vel.unwrapped.set_leader_torque_offset([5.0, -5.0])
    _, _, _, _, on = vel.step(np.zeros(2))  # inside the ATSMC loop, which reacts to it
    assert not np.allclose(on["applied_input"], off["applied_input"])


def test_residual_env_passes_the_gymnasium_checker_and_pickles():
    import pickle

    from gymnasium.utils.env_checker import check_env

    env = ResidualEnv(gym.make("wmrf_env/LeaderTracking-v1"), ResidualConfig(alpha=0.2))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # the checker's note that it checks a wrapped env (which is the point here)
        warnings.filterwarnings("ignore", message=".*different from the unwrapped")
        check_env(env, skip_render_check=True)
    env.reset(seed=0)
    env.step(np.full(2, 0.1))
    twin = pickle.loads(pickle.dumps(env))
    a, b = env.step(np.full(2, 0.1)), twin.step(np.full(2, 0.1))
    assert np.array_equal(a[0], b[0]) and a[1] == b[1]


def test_alpha_must_not_be_empty():
    with pytest.raises(ValueError, match="alpha"):
        ResidualConfig(alpha=())


@pytest.mark.parametrize("leader_action", ["torque", "velocity"])
def test_the_residual_is_clipped_to_its_range_on_every_path(leader_action):
    kw = dict(preset="random", leader_action=leader_action, inner_dt=1e-2)
    outs = []
    for a in (np.array([5.0, -7.0]), np.array([1.0, -1.0])):
        env = ResidualEnv(gym.make("wmrf_env/LeaderTracking-v1", **kw), ResidualConfig(alpha=0.5))
        env.reset(seed=2)
        obs, r, _, _, info = env.step(a)
        outs.append((obs, r, info))
    assert np.array_equal(outs[0][0], outs[1][0]) and outs[0][1] == outs[1][1]
    assert outs[0][2]["residual_clipped"].tolist() == [True]
    assert outs[1][2]["residual_clipped"].tolist() == [False]
    np.testing.assert_array_equal(outs[0][2]["residual"], [[1.0, -1.0]])


@pytest.mark.reliability("files")
@pytest.mark.reliability("resume")
@pytest.mark.reliability("overwrite")
def test_run_folders_are_never_overwritten_or_resumed_with_other_settings(tmp_path):
    """A second run into a used out_dir is refused (unless force); --resume refuses other
    settings, naming them, and leaves config.json as it was; damaged checkpoint files are
    refused naming the file."""
    pytest.importorskip("stable_baselines3")
    from training.train import load_controller, train

    quiet = dict(log=lambda *a: None)
    train(_tiny(tmp_path, "ppo"), **quiet)
    saved = (tmp_path / "config.json").read_bytes()
    with pytest.raises(ValueError, match="already holds a training run; continue it with --resume"):
        train(_tiny(tmp_path, "ppo"), **quiet)
    for extra, key in ((["net_arch=[8]"], "net_arch"), (["num_envs=3"], "num_envs")):
        with pytest.raises(ValueError, match=f"--resume with settings that differ.*{key}"):
            train(_tiny(tmp_path, "ppo", extra), resume=True, **quiet)
        assert (tmp_path / "config.json").read_bytes() == saved
    with pytest.raises(ValueError, match="algo"):
        train(_tiny(tmp_path, "sac"), resume=True, **quiet)
    state = tmp_path / "checkpoint" / "state.json"
    good = state.read_bytes()
    for bad in (b"[1]", b"{not json", b'{"num_timesteps": "x", "history": [], "best": 1}'):
        state.write_bytes(bad)
        with pytest.raises(ValueError, match=f"checkpoint state {state}"):
            train(_tiny(tmp_path, "ppo"), resume=True, **quiet)
    state.write_bytes(good)
    model = tmp_path / "final" / "model.zip"
    model.write_bytes(model.read_bytes()[:200])  # half-written
    with pytest.raises(ValueError, match=f"model file {model} is damaged"):
        load_controller(tmp_path)
    model.unlink()
    with pytest.raises(ValueError, match="no model in"):
        load_controller(tmp_path)
    (tmp_path / "config.json").write_text("[1]")
    with pytest.raises(ValueError, match="training config .*config.json is not a JSON object"):
        load_controller(tmp_path)
    (tmp_path / "config.json").write_bytes(saved)
    s = train(_tiny(tmp_path, "ppo", ["total_steps=800"]), resume=True, **quiet)
    assert s["num_timesteps"] >= 800 and s["total_steps"] == 800  # a longer run is allowed
    assert (tmp_path / "config.json").read_bytes() == saved
    train(_tiny(tmp_path, "ppo"), force=True, **quiet)  # --force starts over


def test_train_says_how_it_rounds_steps_prints_progress_and_defines_its_rates(
    tmp_path, monkeypatch
):
    """total_steps=500 with rollouts of 100 x 2 = 200 steps: the run says it stops at 600
    (and does); with no progress bar it prints progress lines; summary.json holds and
    defines every rate (their arithmetic: the next test)."""
    pytest.importorskip("stable_baselines3")
    from training import train as tr

    monkeypatch.setattr(tr, "PROGRESS_EVERY_S", 0.0)
    lines: list[str] = []
    s = tr.train(_tiny(tmp_path, "ppo", ["total_steps=500"]), log=lines.append)
    assert s["num_timesteps"] == 600
    assert any("total_steps=500 is not a multiple of the rollout" in x and "stops at 600" in x
               for x in lines)  # fmt: skip
    assert any(x.startswith("step ") and "/500 (" in x and "env steps/s" in x for x in lines)
    saved = json.loads((tmp_path / "summary.json").read_text())
    for key in ("steps_per_s", "train_steps_per_s", "validation_time_s", "wall_time_s"):
        assert key in saved["definitions"] and saved[key] is not None


def test_the_summary_rates_are_steps_over_their_times():
    """``run_rates`` on given times (no clock): steps / wall with validation, steps / (wall -
    validation) without, and None for no steps or no time left (oracle: the arithmetic)."""
    from training.train import run_rates

    assert run_rates(600, 4.0, 1.0) == {"steps_per_s": 150.0, "train_steps_per_s": 200.0}
    assert run_rates(0, 4.0, 1.0) == {"steps_per_s": None, "train_steps_per_s": None}
    assert run_rates(600, 2.0, 2.0) == {"steps_per_s": 300.0, "train_steps_per_s": None}
    assert run_rates(600, 0.0, 0.0) == {"steps_per_s": None, "train_steps_per_s": None}
