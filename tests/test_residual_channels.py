"""Residual channels (torque / velocity / both, bias), the residual observation, the tracking
reward, the warm-up in env steps, and the bench acting with such a model."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import wmrf_env  # noqa: F401
from baselines.policy import ReferencePolicy
from wmrf_env.interface import LEADER_OBS
from wmrf_env.residual import (
    CONTROLLER_OBS,
    ResidualConfig,
    ResidualController,
    ResidualEnv,
    ResidualVectorEnv,
    tracking_reward,
)


def _env(**res):
    return ResidualEnv(gym.make("wmrf_env/LeaderTracking-v1").unwrapped, ResidualConfig(**res))


@pytest.mark.parametrize(
    "res",
    [
        dict(level="velocity"),
        dict(level="both", observe_controller=True),
        dict(level="both", bias_rate=2.0, observe_controller=True, reward="tracking"),
    ],
)
def test_zero_residual_is_the_reference_on_every_channel(res):
    e1 = gym.make("wmrf_env/LeaderTracking-v1").unwrapped
    e2 = _env(**res)
    o1, _ = e1.reset(seed=4)
    o2, _ = e2.reset(seed=4)
    p = ReferencePolicy(e1.config)
    k = e2.core.k
    assert e2.action_space.shape == (k,)
    for _ in range(120):
        o1, *_ = e1.step(p.act_flat(e1.full_state()))
        o2, *_ = e2.step(np.zeros(k))
        assert np.array_equal(o1, o2[:12])


def test_velocity_channel_offsets_the_atsmc_command_of_a_torque_leader():
    cfg = gym.make("wmrf_env/LeaderTracking-v1").unwrapped.config
    res = ResidualConfig(alpha=0.5, level="velocity", velocity_scale=(0.2, 0.1))
    plain = ResidualController(cfg, dataclasses.replace(res, alpha=0.0), 1)
    moved = ResidualController(cfg, res, 1)
    env = gym.make("wmrf_env/LeaderTracking-v1").unwrapped
    env.reset(seed=0)
    state = env.full_state()
    plain.reference(state)
    moved.reference(state)
    np.testing.assert_array_equal(plain.a_ref, moved.a_ref)  # nothing set yet
    plain.combine(np.zeros(2))
    moved.combine(np.array([0.4, -1.0]))
    plain.reference(state)  # the offset acts at the next reference step, before the ATSMC
    moved.reference(state)
    np.testing.assert_allclose(
        moved.policy.vd[0, 0] - plain.policy.vd[0, 0], [0.5 * 0.4 * 0.2, -0.5 * 1.0 * 0.1]
    )
    assert not np.array_equal(plain.a_ref, moved.a_ref)  # so the torque differs


def test_both_channels_take_four_entries_torque_first():
    env = _env(alpha=1.0, level="both", velocity_scale=(0.0, 0.0))
    env.reset(seed=0)
    ref = env.core.a_ref[0, 0].copy()
    _, _, _, _, info = env.step(np.array([0.25, -0.5, 1.0, 1.0]))
    np.testing.assert_allclose(info["reference_action"][0], ref)
    applied = info["applied_input"] / np.asarray(env.unwrapped.config.u_max)
    np.testing.assert_allclose(applied, ref + [0.25, -0.5], atol=1e-12)
    np.testing.assert_array_equal(info["residual"][0], [0.25, -0.5, 1.0, 1.0])


def test_bias_parametrisation_integrates_the_action_and_stays_bounded():
    env = _env(alpha=0.5, bias_rate=10.0)  # dt = 0.01: 0.1 per step at full rate
    env.reset(seed=0)
    seen = []
    for _ in range(12):
        _, _, _, _, info = env.step(np.array([1.0, -0.5]))
        seen.append(info["residual"][0].copy())
    np.testing.assert_allclose(seen[0], [0.1, -0.05])
    np.testing.assert_allclose(seen[4], [0.5, -0.25])
    np.testing.assert_allclose(seen[-1], [1.0, -0.6])  # the bias is bounded to [-1, 1]


def test_controller_observation_is_the_policy_state():
    env = _env(level="both", observe_controller=True)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (12 + 2 + len(CONTROLLER_OBS) + 4,)
    assert env.observation_space.contains(obs)
    for _ in range(30):
        obs, *_ = env.step(np.array([0.1, 0.2, -0.3, 0.4]))
    p = env.core.policy
    u_max = np.asarray(env.unwrapped.config.u_max)
    c = obs[14 : 14 + len(CONTROLLER_OBS)]
    np.testing.assert_allclose(c[0:2], p.tstate.F_hat[0, 0] / u_max, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(c[2:4], p.s[0, 0] / 0.1, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(c[6:8], p.vd[0, 0] / 2.0, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(obs[-4:], np.clip([0.1, 0.2, -0.3, 0.4], -1, 1), rtol=1e-6)


def test_reference_pose_ahead_is_the_reference_arc_in_the_body_frame():
    from wmrf_env.residual import _body_pose_ahead

    leader = np.array([[1.0, 2.0, np.pi / 2]])
    ref_pose = np.array([[1.0, 2.0, np.pi / 2]])  # on the reference, facing +y
    straight = _body_pose_ahead(leader, ref_pose, np.array([[2.0, 0.0]]))
    np.testing.assert_allclose(straight[0], [1.0, 0.0, 0.0, 2.0, 0.0, 0.0], atol=1e-12)
    # a quarter circle of radius 1 in 1 s (w = pi/2): 1 s ahead is at (-1, +1) body-left
    arc = _body_pose_ahead(leader, ref_pose, np.array([[np.pi / 2, np.pi / 2]]))
    np.testing.assert_allclose(arc[0, 3:], [1.0, 1.0, np.pi / 2], atol=1e-12)


def test_tracking_reward_counts_after_the_transient_and_the_residual_effort_only():
    res = ResidualConfig(
        reward="tracking",
        reward_after=5.0,
        reward_error_scale=0.01,
        residual_effort_weight=0.5,
        reward_exponent=2.0,
    )
    e = np.array([[0.02, 0.01, 0.3], [0.02, 0.01, 0.3]])
    r = tracking_reward(res, e, np.array([4.99, 5.0]), np.array([[0.1, 0.0], [0.1, 0.0]]), 0.01)
    np.testing.assert_allclose(r, [-0.01 * 0.5 * 0.01, -0.01 * (5.0 + 0.5 * 0.01)])
    res1 = dataclasses.replace(res, reward_exponent=1.0)
    r1 = tracking_reward(res1, e, np.array([6.0, 6.0]), np.zeros((2, 2)), 0.01)
    np.testing.assert_allclose(r1, -0.01 * np.sqrt(5.0))  # |e| / sigma = sqrt(5)
    env = _env(reward="tracking", alpha=0.2)
    env.reset(seed=0)
    _, rew, _, _, info = env.step(np.array([0.5, 0.0]))
    assert info["t"] < 5.0
    assert rew == pytest.approx(-0.01 * 0.1 * (0.2 * 0.5) ** 2)  # no tracking term yet


def test_tracking_reward_of_the_vector_env_uses_the_finished_episodes_last_step():
    kw = dict(view="leader", episode_seconds=0.05)
    res = ResidualConfig(
        reward="tracking", reward_after=0.0, residual_effort_weight=0.0, reward_exponent=2.0
    )
    v = ResidualVectorEnv(2, res, **kw)
    v.reset(seed=0)
    for _ in range(5):
        _, r, term, trunc, info = v.step(np.zeros((2, 2)))
    assert trunc.all()
    e = np.array([fi["tracking_error"] for fi in info["final_info"]])
    np.testing.assert_allclose(r, -0.01 * (e[:, 0] ** 2 + e[:, 1] ** 2) / 0.01**2)


def test_warm_up_counts_env_steps_in_the_vector_env():
    v = ResidualVectorEnv(4, ResidualConfig(alpha=0.8, alpha_warmup_steps=8), view="leader")
    v.reset(seed=0)
    scales = []
    for _ in range(3):
        scales.append(float(v.core.scale()[0]))
        v.step(np.zeros((4, 2)))
    np.testing.assert_allclose(scales, [0.0, 0.4, 0.8])


def test_observe_controller_needs_a_torque_leader():
    with pytest.raises(ValueError, match="observe_controller needs a torque-mode leader"):
        ResidualEnv(
            gym.make("wmrf_env/LeaderTracking-v1", leader_action="velocity").unwrapped,
            ResidualConfig(observe_controller=True),
        )


@pytest.mark.parametrize(
    "kw,field",
    [
        (dict(level="all"), "level"),
        (dict(reward="metric"), "reward"),
        (dict(velocity_scale=(0.1, -1.0)), "velocity_scale"),
        (dict(bias_rate=-1.0), "bias_rate"),
        (dict(reward_error_scale=0.0), "reward_error_scale"),
    ],
)
def test_bad_channel_settings_name_the_field(kw, field):
    with pytest.raises(ValueError, match=field):
        ResidualConfig(**kw)


def test_bench_model_agent_acts_as_the_training_wrapper(tmp_path):
    """A "both"-channel model with the residual observation runs in the bench, and its
    actions equal the wrapper's on the same states (a followerless scenario)."""
    pytest.importorskip("stable_baselines3")
    from training.config import load_config
    from training.train import load_controller, train
    from wmrf_env.bench import controllers as bc
    from wmrf_env.bench.suites import COMMON
    from wmrf_env.config import make_config

    sets = [
        f'out_dir="{tmp_path}"',
        "total_steps=200",
        "num_envs=2",
        "checkpoint_every=100",
        "eval_every=200",
        "eval_seconds=0.5",
        "progress_bar=false",
        "val_seeds=[7]",
        'env={"episode_seconds": 1.0}',
        'residual={"level": "both", "observe_controller": true, "alpha": 0.3}',
        'algo_kwargs={"n_steps": 50, "batch_size": 100, "n_epochs": 1}',
    ]
    train(load_config(None, sets), log=lambda *a: None)
    spec = bc.resolve_controller(str(tmp_path))
    cfg = make_config(**{**COMMON, "n_followers": 0})
    agent = bc.build(spec, cfg, 1)
    agent.reset()
    ctrl = load_controller(tmp_path)
    wrapper = ResidualVectorEnv(1, dataclasses.replace(ctrl.residual), view="leader", config=cfg)
    obs, _ = wrapper.reset(seed=5)
    base = wrapper.base
    for _ in range(30):
        state = base.full_state()
        a_bench = agent.act(state, state, obs[:, : len(LEADER_OBS)])
        r = ctrl.act(obs)
        out, _, _ = wrapper.core.combine(r)
        np.testing.assert_allclose(a_bench, out.reshape(1, -1), atol=1e-6)
        obs, *_ = wrapper.step(r)
