"""Formation environments: official checkers, determinism, pickling, bad input, reference policy."""

from __future__ import annotations

import copy
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    seed_test,
)

import wmrf_env  # noqa: F401  (registers the ids)
from baselines.policy import ReferencePolicy, rollout
from baselines.scenario import paper_scenario, simulate
from wmrf_env import formation_v0, formation_v1, formation_v2
from wmrf_env.config import FormationConfig, make_config
from wmrf_env.envs import FormationEnv, FormationParallelEnv, LeaderTrackingEnv
from wmrf_env.vector import FormationVectorEnv

WMRF_IDS = sorted(i for i in gym.registry if i.startswith("wmrf_env/"))
MODES = [
    {},
    {"leader_action": "torque"},
    {"leader_action": "velocity"},
    {"leader_action": "torque", "follower_action": "torque", "follower_dynamics": "torque"},
]
# every registered id in every action mode (fast inner loop)
GYM_CASES = [(i, {**m, "inner_dt": 1e-2}) for i in WMRF_IDS for m in MODES]


@pytest.mark.parametrize("env_id,kw", GYM_CASES)
def test_gymnasium_check_env_without_warnings(env_id, kw):
    env = gym.make(env_id, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)


@pytest.mark.parametrize("env_id,kw", GYM_CASES)
def test_sb3_check_env(env_id, kw):
    sb3 = pytest.importorskip("stable_baselines3.common.env_checker")
    env = gym.make(env_id, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3.check_env(env.unwrapped, warn=True)


@pytest.mark.parametrize(
    "kw",
    [
        {"inner_dt": 1e-2},
        {"preset": "realistic", "inner_dt": 1e-2, "n_followers": 3, "formation": "wedge"},
        {"leader_action": "torque", "follower_action": "torque", "follower_dynamics": "torque"},
    ],
)
def test_pettingzoo_parallel_and_aec_api(kw):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(formation_v0.parallel_env(**kw), num_cycles=150)
        api_test(formation_v0.env(**kw), num_cycles=150)


@pytest.mark.parametrize(
    "kw", [{"preset": "paper", "inner_dt": 1e-2}, {"preset": "realistic", "inner_dt": 1e-2}]
)
def test_pettingzoo_seed_tests(kw):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_seed_test(lambda: formation_v0.parallel_env(**kw), num_cycles=50)
        seed_test(lambda: formation_v0.env(**kw), num_cycles=50)


def test_pettingzoo_max_cycles_test():
    max_cycles_test(formation_v0)
    max_cycles_test(formation_v1)


def test_time_limit_truncates_every_agent():
    env = formation_v0.parallel_env(preset="paper", episode_seconds=1.0, inner_dt=1e-2)
    env.reset(seed=0)
    policy = ReferencePolicy(env.config)
    steps = 0
    while env.agents:
        _, _, terms, truncs, _ = env.step(policy(env.full_state()))
        steps += 1
    assert steps == 10
    assert all(truncs.values()) and not any(terms.values())


def _mode_kwargs(env_id: str, mode: dict) -> dict:
    """An action mode for ``env_id`` with the fast inner loop (no follower keys for a leader)."""
    kw = {**mode, "inner_dt": 1e-2}
    if "LeaderTracking" in env_id:
        kw = {k: v for k, v in kw.items() if not k.startswith("follower")}
    return kw


def _episode_length(env, cap: int = 100_000) -> int:
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape, np.float32)
    for k in range(1, cap):
        _, _, term, trunc, _ = env.step(zero)
        if term or trunc:
            assert trunc and not term
            return k
    raise AssertionError("no truncation")


def test_the_registry_holds_v0_v1_and_v2_of_both_ids():
    assert WMRF_IDS == [
        "wmrf_env/Formation-v0",
        "wmrf_env/Formation-v1",
        "wmrf_env/Formation-v2",
        "wmrf_env/FormationShort-v2",
        "wmrf_env/LeaderTracking-v0",
        "wmrf_env/LeaderTracking-v1",
        "wmrf_env/LeaderTracking-v2",
        "wmrf_env/LeaderTrackingShort-v2",
    ]
    for name in ("LeaderTracking", "Formation"):  # the short ids: v2 with 5 s episodes
        short = gym.make(f"wmrf_env/{name}Short-v2")
        assert short.unwrapped.config.episode_seconds == 5.0
        assert short.unwrapped.config.observation_bounds == "tight"


@pytest.mark.parametrize("env_id", [i for i in WMRF_IDS if i.endswith(("-v1", "-v2"))])
@pytest.mark.parametrize("mode", MODES, ids=lambda m: "-".join(m.values()) or "default")
def test_v1_time_limit_is_episode_seconds_over_step_dt(env_id, mode):
    kw = _mode_kwargs(env_id, mode)
    env = gym.make(env_id, **kw)
    cfg = env.unwrapped.config
    assert env.spec.max_episode_steps is None
    assert env.unwrapped.task.max_steps == round(cfg.episode_seconds / cfg.resolved_step_dt)
    short = gym.make(env_id, **kw, episode_seconds=6 * cfg.resolved_step_dt)
    assert _episode_length(short) == 6
    # a custom, longer episode is honoured too (v0's registered limit cut it short)
    longer = gym.make(env_id, **kw, episode_seconds=45.0)
    assert longer.unwrapped.task.max_steps == round(45.0 / cfg.resolved_step_dt)


@pytest.mark.parametrize("env_id", [i for i in WMRF_IDS if i.endswith("-v0")])
def test_v0_keeps_its_registered_limit(env_id):
    env = gym.make(env_id)
    assert env.spec.max_episode_steps == env.unwrapped.config.max_steps  # default modes agree
    if "Formation" in env_id:  # the v0 bug, kept for reproducibility: 400 steps of 10 ms
        assert gym.make(env_id, leader_action="torque").spec.max_episode_steps == 400


def test_outer_time_limit_still_applies():
    env = gym.make("wmrf_env/LeaderTracking-v1", max_episode_steps=7)
    assert _episode_length(env) == 7


def test_max_cycles_is_an_alias_of_the_episode_length():
    env = formation_v0.parallel_env(preset="paper", max_cycles=5, inner_dt=1e-2)
    assert env.config.episode_seconds == pytest.approx(5 * env.config.resolved_step_dt)
    env.reset(seed=0)
    steps = 0
    while env.agents:
        env.step({a: np.zeros(2, np.float32) for a in env.agents})
        steps += 1
    assert steps == 5
    with pytest.raises(ValueError, match="max_cycles"):
        formation_v0.parallel_env(max_cycles=0)
    with pytest.raises(TypeError, match="max_cycles"):
        formation_v0.parallel_env(max_cycles=2.5)


@pytest.mark.reliability("episode-length")
def test_zero_step_episodes_are_refused():
    with pytest.raises(ValueError, match="episode_seconds"):
        formation_v0.parallel_env(leader_action="torque", episode_seconds=0.004)


def test_declared_spaces_match_returned_observations():
    env = formation_v0.parallel_env(preset="realistic", inner_dt=1e-2, n_followers=3)
    obs, infos = env.reset(seed=1)
    for i, a in enumerate(env.possible_agents):
        env.action_space(a).seed(i)
    for _ in range(40):
        if not env.agents:
            obs, infos = env.reset()
        for a in env.agents:
            sp = env.observation_space(a)
            assert obs[a].shape == sp.shape and obs[a].dtype == sp.dtype
            assert sp.contains(obs[a])
        s = env.state()
        assert s.shape == env.state_space.shape and s.dtype == np.float32
        assert env.state_space.contains(s)
        obs, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})
    g = gym.make("wmrf_env/Formation-v1", n_followers=3, formation="column", inner_dt=1e-2)
    o, _ = g.reset(seed=0)
    assert o.shape == g.observation_space.shape == (48,)
    assert g.observation_space.contains(o)


def test_v2_bounds_are_tight_and_hold_every_observation_of_v1():
    """formation_v2 / the -v2 ids: the same observations as v1 (same seeds, same actions),
    inside bounds of +/-pi for the angle errors and slot angles, [-1, 1] for the previous
    actions and [0, 1] for the episode fraction, through terminations; SuperSuit's agent
    indicator (the smallest upper bound) is then 1, not OBS_LIMIT."""
    kw = dict(preset="realistic", inner_dt=1e-2, n_followers=3, max_tracking_error=1.2)
    v1, v2 = formation_v1.parallel_env(**kw), formation_v2.parallel_env(**kw)
    assert v2.config.observation_bounds == "tight" and v1.config.observation_bounds == "limit"
    # the Gymnasium views: each role's own bounds
    lead = gym.make("wmrf_env/LeaderTracking-v2").observation_space
    fol = gym.make("wmrf_env/Formation-v2").observation_space
    assert lead.high[2] == np.float32(np.pi) and lead.low[11] == 0.0 and lead.high[11] == 1.0
    assert np.all(lead.high[9:11] == 1.0) and np.all(fol.high[12 + 10 : 12 + 12] == 1.0)
    assert np.all(fol.high[[13, 14, 20, 21]] == np.float32(np.pi)) and fol.low[19] == 0.0
    # PettingZoo: one space for every agent, the union of the two roles' bounds
    box = v2.observation_space("leader_0")
    assert all(v2.observation_space(a) == box for a in v2.possible_agents)
    np.testing.assert_array_equal(box.high, np.maximum(lead.high, fol.high[12:24]))
    assert min(float(sp.high.min()) for sp in (lead, fol, box)) == 1.0
    for a in v1.possible_agents:
        assert np.all(v1.observation_space(a).high == np.float32(1e4))
    rng = np.random.default_rng(0)
    o1, _ = v1.reset(seed=3)
    o2, _ = v2.reset(seed=3)
    ends = 0
    for _ in range(300):
        if not v1.agents:
            ends += 1
            o1, _ = v1.reset()
            o2, _ = v2.reset()
        acts = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in v1.agents}
        for a in v1.agents:
            np.testing.assert_array_equal(o1[a], o2[a])
            assert v2.observation_space(a).contains(o2[a]), a
        o1, *_ = v1.step(acts)
        o2, *_ = v2.step(acts)
    assert ends >= 1  # episodes ended (terminated) and restarted on the way
    g = gym.make("wmrf_env/Formation-v2", n_followers=3)
    assert g.spec.reward_threshold == -2.0
    assert g.observation_space.shape == (48,) and g.observation_space.high[11] == 1.0
    noisy = formation_v2.parallel_env(obs_noise=0.01)  # noise on every component: +/-OBS_LIMIT
    assert np.all(noisy.observation_space("leader_0").high == np.float32(1e4))
    with pytest.raises(ValueError, match="observation_bounds must be one of"):
        formation_v2.parallel_env(observation_bounds="loose")


def test_pettingzoo_api_on_v2():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(formation_v2.parallel_env(inner_dt=1e-2), num_cycles=100)
        api_test(formation_v2.env(inner_dt=1e-2), num_cycles=100)


@pytest.mark.slow
def test_the_v2_reward_thresholds_are_the_reference_returns_rounded_down():
    """The registered thresholds: the reference's mean return over seeds 0-4, rounded down to
    one decimal (benchmarks/returns.py measures it; 40 s episodes)."""
    import math
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from returns import episode_return

    for env_id in ("wmrf_env/LeaderTracking-v2", "wmrf_env/Formation-v2"):
        mean = float(np.mean([episode_return(env_id, s, "reference") for s in range(5)]))
        assert gym.spec(env_id).reward_threshold == math.floor(mean * 10) / 10


def _rollout_arrays(env, seed, n_steps, action_seed):
    rng = np.random.default_rng(action_seed)
    obs, _ = env.reset(seed=seed)
    out = [np.concatenate([obs[a] for a in env.possible_agents])]
    for _ in range(n_steps):
        if not env.agents:
            obs, _ = env.reset()
        acts = {a: rng.uniform(-0.3, 0.6, 2).astype(np.float32) for a in env.agents}
        obs, rew, *_ = env.step(acts)
        out.append(np.concatenate([obs[a] for a in env.possible_agents] + [env.state()]))
    return out


def test_multi_step_seeded_determinism_with_randomization():
    kw = dict(preset="realistic", inner_dt=1e-2, trajectory="random_smooth", obs_noise=0.01)
    a = _rollout_arrays(formation_v0.parallel_env(**kw), 7, 600, 0)
    b = _rollout_arrays(formation_v0.parallel_env(**kw), 7, 600, 0)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert np.array_equal(x, y)
    c = _rollout_arrays(formation_v0.parallel_env(**kw), 8, 50, 0)
    assert not all(np.array_equal(x, y) for x, y in zip(a[:51], c))


def test_reset_without_seed_continues_the_rng_stream():
    env = formation_v0.parallel_env(preset="random")
    o1, _ = env.reset(seed=3)
    o2, _ = env.reset()
    assert not np.array_equal(o1["leader_0"], o2["leader_0"])
    env2 = formation_v0.parallel_env(preset="random")
    env2.reset(seed=3)
    o2b, _ = env2.reset()
    assert np.array_equal(o2["leader_0"], o2b["leader_0"])


@pytest.mark.parametrize("how", ["pickle", "deepcopy"])
def test_pickle_and_deepcopy_mid_episode(how):
    env = formation_v0.parallel_env(preset="realistic", inner_dt=1e-2)
    env.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(30):
        env.step({a: rng.uniform(-0.2, 0.5, 2) for a in env.agents})
    twin = pickle.loads(pickle.dumps(env)) if how == "pickle" else copy.deepcopy(env)
    for _ in range(100):
        acts = {a: rng.uniform(-0.2, 0.5, 2) for a in env.agents}
        o1, r1, t1, tr1, _ = env.step(acts)
        o2, r2, t2, tr2, _ = twin.step(acts)
        for a in o1:
            assert np.array_equal(o1[a], o2[a])
        assert r1 == r2 and t1 == t2 and tr1 == tr2
        if not env.agents:
            break


def test_observations_do_not_share_memory_between_steps():
    env = formation_v0.parallel_env(inner_dt=1e-2)
    o1, _ = env.reset(seed=0)
    o2, *_ = env.step({a: np.zeros(2) for a in env.agents})
    assert not np.shares_memory(o1["leader_0"], o2["leader_0"])


@pytest.mark.parametrize(
    "bad,exc",
    [
        (np.zeros(3), "shape"),
        (np.array([np.nan, 0.0]), "finite"),
        (np.array([np.inf, 0.0]), "finite"),
        (np.array(["a", "b"]), "dtype"),
        (np.array([True, False]), "dtype"),
    ],
)
def test_bad_actions_raise_clear_errors(bad, exc):
    env = formation_v0.parallel_env(inner_dt=1e-2)
    env.reset(seed=0)
    acts = {a: np.zeros(2) for a in env.agents}
    acts["follower_0"] = bad
    before = env.full_state().copy()
    with pytest.raises(ValueError, match=exc):
        env.step(acts)
    assert np.array_equal(env.full_state(), before)  # nothing happened


def test_missing_or_unknown_agent_action_raises():
    env = formation_v0.parallel_env(inner_dt=1e-2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="missing"):
        env.step({"leader_0": np.zeros(2)})
    with pytest.raises(ValueError, match="unknown"):
        env.step({**{a: np.zeros(2) for a in env.agents}, "intruder": np.zeros(2)})


def test_out_of_range_actions_are_clipped_and_reported():
    env = formation_v0.parallel_env(inner_dt=1e-2)
    env.reset(seed=0)
    acts = {a: np.zeros(2) for a in env.agents}
    acts["leader_0"] = np.array([1e308, -5.0])
    _, _, _, _, infos = env.step(acts)
    assert infos["leader_0"]["action_clipped"] == np.True_
    assert infos["follower_0"]["action_clipped"] == np.False_
    np.testing.assert_allclose(infos["leader_0"]["command"], [4.0, -2.0])
    assert np.all(np.isfinite(env.full_state()))


def test_subnormal_actions_are_accepted():
    env = formation_v0.parallel_env(inner_dt=1e-2)
    env.reset(seed=0)
    env.step({a: np.full(2, 5e-324) for a in env.agents})
    assert np.all(np.isfinite(env.full_state()))


@pytest.mark.reliability("physics")
def test_forced_divergence_terminates_with_reason_and_reset_is_valid():
    env = LeaderTrackingEnv(initial="paper", disturbance="none")
    env.reset(seed=0)
    terminated, info, steps = False, {}, 0
    while not terminated and steps < 4000:
        obs, r, terminated, truncated, info = env.step(np.array([1.0, 1.0], np.float32))
        steps += 1
    assert terminated and info["termination_reason"] == "leader_diverged"
    assert np.all(np.isfinite(obs))
    obs, _ = env.reset(seed=1)
    assert env.observation_space.contains(obs)


def test_unknown_constructor_arguments_are_errors():
    with pytest.raises(ValueError, match="bogus"):
        formation_v0.parallel_env(bogus=1)
    with pytest.raises(ValueError, match="bogus"):
        gym.make("wmrf_env/Formation-v1", bogus=1)
    with pytest.raises(ValueError, match="preset"):
        formation_v0.parallel_env(preset="nope")


@pytest.mark.parametrize(
    "kw,field",
    [
        (dict(n_followers=-1), "n_followers"),
        (dict(formation="star"), "formation"),
        (dict(formation=((1.0, 0.0, 0.0),), n_followers=2), "formation"),
        (dict(trajectory="spiral"), "trajectory"),
        (dict(episode_seconds=0.0), "episode_seconds"),
        (dict(T=-0.1), "T"),
        (dict(leader_action="force"), "leader_action"),
        (dict(follower_action="torque"), "follower_action"),
        (dict(disturbed="all"), "disturbed"),
        (dict(disturbance="wind"), "disturbance"),
        (dict(inner_dt=0.03), "inner_dt"),
        (dict(step_dt=0.03), "step_dt"),
        (dict(v_range=(1.0, 0.0)), "v_range"),
        (dict(u_max=(0.0, 1.0)), "u_max"),
        (dict(param_randomization=1.5), "param_randomization"),
        (dict(obs_noise=-1.0), "obs_noise"),
        (dict(max_tracking_error=0.0), "max_tracking_error"),
        (dict(rho_limits=(2.0, 1.0)), "rho_limits"),
        (dict(initial="anywhere"), "initial"),
        (dict(physics_substeps=0), "physics_substeps"),
        (dict(reward_effort_weight=-1.0), "reward_effort_weight"),
        (dict(lookahead=float("nan")), "lookahead"),
        (dict(plant="robot"), "plant"),
        (dict(kinematic_substeps=0), "kinematic_substeps"),
        (dict(formation_spacing=0.0), "formation_spacing"),
    ],
)
def test_invalid_configs_name_the_field(kw, field):
    with pytest.raises(ValueError, match=field):
        FormationConfig(**kw)


def test_reference_policy_through_env_reproduces_core_paper_run_exactly():
    env = formation_v0.parallel_env(preset="paper")
    log = rollout(env, ReferencePolicy(env.config), seed=0)
    res = simulate(paper_scenario(True))
    assert log["termination_reason"] == ""
    assert np.array_equal(log["leader"], res.leader)
    assert np.array_equal(log["followers"][..., :3], res.followers)
    assert np.array_equal(log["tracking_error"], res.leader_error[1:])


def test_reference_policy_tracks_in_gym_envs():
    env = gym.make("wmrf_env/LeaderTracking-v1", preset="paper")
    policy = ReferencePolicy(env.unwrapped.config)
    env.reset(seed=0)
    errs = []
    for _ in range(1500):
        obs, r, term, trunc, info = env.step(policy.act_flat(env.unwrapped.full_state()))
        errs.append(info["tracking_error"])
        assert not term
    errs = np.array(errs)
    # torque mode: the ATSMC runs at the 10 ms env step; after 5 s the error stays small
    assert np.abs(errs[500:, :2]).max() < 0.1
    fenv = FormationEnv(preset="paper", inner_dt=1e-2)
    p2 = ReferencePolicy(fenv.config)
    fenv.reset(seed=0)
    for _ in range(100):
        _, _, term, _, info = fenv.step(p2.act_flat(fenv.full_state()))
    assert np.abs(info["follower_0"]["formation_error"]).max() < 0.05


def test_reference_policy_actions_are_within_the_action_space():
    env = formation_v0.parallel_env(preset="random", inner_dt=1e-2)
    env.reset(seed=2)
    policy = ReferencePolicy(env.config)
    for _ in range(50):
        acts = policy(env.full_state())
        for a, v in acts.items():
            assert env.action_space(a).contains(v.astype(np.float32))
        env.step(acts)


def test_randomized_parameters_and_disturbances_within_declared_bounds():
    cfg = make_config("realistic", inner_dt=1e-2)
    env = FormationParallelEnv(cfg)
    f = cfg.param_randomization
    p = cfg.plant
    r = cfg.disturbance_ranges
    for seed in range(300):
        env.reset(seed=seed)
        eng = env.task.engine
        for plant in (eng.leader_plant, eng.follower_plant):
            m = plant.inertia_diag[..., 0]
            assert np.all((m >= p.m * (1 - f)) & (m <= p.m * (1 + f)))
            assert np.all((plant.d >= p.d * (1 - f)) & (plant.d <= p.d * (1 + f)))
            assert np.all(plant.inertia_diag[..., 1] > 0)
        const = eng.leader_dist.inner.terms[0].value
        assert np.all((const >= r.constant[0]) & (const <= r.constant[1]))
        bumps = eng.follower_dist.inner.terms[2]
        assert np.all((bumps.amp >= 0) & (bumps.amp <= r.bump_amp[1]))


def test_paper_preset_is_not_random():
    env = formation_v0.parallel_env(preset="paper")
    o1, _ = env.reset(seed=0)
    o2, _ = env.reset(seed=123)
    for a in o1:
        assert np.array_equal(o1[a], o2[a])
    np.testing.assert_allclose(env.full_state()[:3], [11.0, -1.0, np.pi / 7])


def test_infos_carry_true_disturbance_and_inputs():
    env = formation_v0.parallel_env(preset="paper", inner_dt=1e-3)
    env.reset(seed=0)
    policy = ReferencePolicy(env.config)
    for _ in range(121):
        _, _, _, _, infos = env.step(policy(env.full_state()))
    li = infos["leader_0"]
    # t = 12.1 s: step mean of eq. (33), channel 0 near the bump peak
    t = np.arange(100) * 1e-3 + 12.0
    expect = 0.2 + 0.2 * np.sin(2 * t) + 20 * np.exp(-((t - 12) ** 2) / 0.5)
    np.testing.assert_allclose(li["disturbance"][0], expect.mean(), rtol=1e-12)
    assert li["t"] == pytest.approx(12.1)
    assert abs(li["applied_input"][0] - li["disturbance"][0]) < 5.0


def test_render_rgb_array_draws_robots():
    env = formation_v0.parallel_env(preset="paper", render_mode="rgb_array", inner_dt=1e-2)
    env.reset(seed=0)
    for _ in range(5):
        env.step({a: np.zeros(2) for a in env.agents})
    img = env.render()
    assert img.shape == (400, 400, 3) and img.dtype == np.uint8
    colors = {tuple(c) for c in img.reshape(-1, 3)}
    assert (31, 119, 180) in colors  # leader
    assert (255, 127, 14) in colors and (44, 160, 44) in colors  # followers
    assert (170, 170, 170) in colors  # reference path
    g = gym.make("wmrf_env/LeaderTracking-v1", render_mode="rgb_array")
    g.reset(seed=0)
    assert g.render().shape == (400, 400, 3)


def test_render_human_with_matplotlib_backend(monkeypatch):
    mpl = pytest.importorskip("matplotlib")
    mpl.use("Agg")
    env = formation_v0.parallel_env(render_mode="human", inner_dt=1e-2)
    env.reset(seed=0)
    env.step({a: np.zeros(2) for a in env.agents})
    assert env._renderer.window is not None
    env.close()
    assert env._renderer.window is None


def test_render_mode_validated():
    with pytest.raises(ValueError, match="render_mode"):
        formation_v0.parallel_env(render_mode="ascii")


@pytest.mark.reliability("episode-length")
def test_max_cycles_and_episode_seconds_together_are_refused():
    with pytest.raises(ValueError, match="max_cycles=5 or episode_seconds=3.0, not both"):
        formation_v0.parallel_env(max_cycles=5, episode_seconds=3.0)


def test_a_reset_reports_no_step_statistics_of_the_previous_episode():
    env = gym.make("wmrf_env/LeaderTracking-v1")
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.ones(2, np.float32))
    _, info = env.reset(seed=1)
    np.testing.assert_array_equal(info["applied_input"], [0.0, 0.0])
    np.testing.assert_array_equal(info["disturbance"], [0.0, 0.0])


def test_next_step_reset_row_steps_without_the_held_torque_offset():
    from wmrf_env.vector import FormationVectorEnv

    v = FormationVectorEnv(2, view="leader", episode_seconds=0.03)
    v.reset(seed=0)
    v.set_leader_torque_offset(np.array([[10.0, 0.0], [10.0, 0.0]]))
    for _ in range(3):
        _, _, _, trunc, _ = v.step(np.zeros((2, 2)))
    assert trunc.all()
    v.set_leader_torque_offset(np.array([[10.0, 0.0], [10.0, 0.0]]))
    _, r, term, trunc, info = v.step(np.zeros((2, 2)))  # the reset step of both rows
    np.testing.assert_array_equal(info["applied_input"], 0.0)


def test_the_two_encodings_of_the_paper_initial_state_agree():
    from wmrf_env.config import PAPER_FOLLOWER_OFFSET, PAPER_FORMATION, PAPER_INITIAL

    slots = np.array(PAPER_FORMATION)
    side = np.where(np.sin(slots[:, 1]) < 0, -1.0, 1.0)
    drho, dpsi, dbeta = PAPER_FOLLOWER_OFFSET
    derived = slots + np.stack([np.full(2, drho), side * dpsi, side * dbeta], -1)
    np.testing.assert_allclose(derived, np.array(PAPER_INITIAL), rtol=0, atol=1e-15)


@pytest.mark.parametrize("env_id", [i for i in WMRF_IDS if i.endswith("-v1")])
@pytest.mark.parametrize("mode", MODES, ids=lambda m: "-".join(m.values()) or "default")
def test_v1_applied_torque_never_exceeds_u_max(env_id, mode):
    kw = _mode_kwargs(env_id, mode)
    env = gym.make(env_id, **kw, preset="realistic" if "Formation" in env_id else "random")
    base = env.unwrapped
    u_max = np.asarray(base.config.u_max)
    env.reset(seed=0)
    base.set_leader_torque_offset([1000.0, -1000.0])  # far beyond the limit
    for k in range(30):
        a = np.where(np.arange(env.action_space.shape[0]) % 2 == 0, 1.0, -1.0) * (-1) ** (k // 5)
        _, _, term, trunc, info = env.step(a.astype(np.float32))
        infos = info.values() if "leader_0" in info else [info]
        for i in infos:
            assert np.all(np.abs(i["applied_input"]) <= u_max + 1e-9), i["applied_input"]
        if term or trunc:
            break


def test_v0_keeps_the_unlimited_velocity_tracked_torque():
    kw = dict(leader_action="velocity", inner_dt=1e-2, n_followers=0, preset="random")
    over = []
    for env in (formation_v0.parallel_env(**kw), formation_v1.parallel_env(**kw)):
        env.reset(seed=0)
        env.set_leader_torque_offset([1000.0, 0.0])
        _, _, _, _, infos = env.step({"leader_0": np.ones(2, np.float32)})
        over.append(float(np.abs(infos["leader_0"]["applied_input"]).max()))
    assert over[0] > 100.0 and over[1] <= 64.0


def test_unknown_keywords_are_type_errors_too_and_render_fps_is_real_time():
    # Python's and Gymnasium's convention and wording (TorchRL's GymEnv relies on the words)
    with pytest.raises(TypeError, match="got an unexpected keyword argument 'bogus'") as err:
        gym.make("wmrf_env/LeaderTracking-v1", bogus=1)
    assert isinstance(err.value, ValueError)  # and the package's own bad-input class
    with pytest.raises(TypeError, match="unexpected keyword argument 'bogus'"):
        formation_v1.parallel_env(bogus=1)
    assert gym.make("wmrf_env/LeaderTracking-v1").unwrapped.metadata["render_fps"] == 100
    assert formation_v1.parallel_env().metadata["render_fps"] == 10  # velocity mode, 0.1 s


def test_infos_have_the_same_numpy_keys_on_every_step():
    """Oracle: the key set of reset's infos for every agent of a role, on every later step
    (TorchRL reads its info spec from the first step); no Python float/bool values; a
    termination's code matches its reason."""
    from wmrf_env.envs.core import TERMINATION_CODES

    env = formation_v1.parallel_env(leader_action="torque", episode_seconds=0.5)
    _, infos = env.reset(seed=3)
    keys = {a: set(v) for a, v in infos.items()}
    assert keys["follower_0"] == keys["follower_1"]
    assert {"termination_code", "termination_reason"} <= keys["leader_0"]
    for _ in range(200):
        if not env.agents:
            break
        acts = {a: np.array([1.0, 1.0], np.float32) for a in env.agents}
        _, _, term, _, infos = env.step(acts)
        for a, v in infos.items():
            assert set(v) == keys[a]
            assert not any(type(x) in (float, bool, int) for x in v.values()), a
            assert TERMINATION_CODES[v["termination_reason"]] == v["termination_code"]
            assert (v["termination_code"] != 0) == term[a]
    venv = FormationVectorEnv(2)
    _, info = venv.reset(seed=0)
    assert info["termination_code"].tolist() == [0, 0]
    _, _, _, _, info = venv.step(np.zeros(venv.action_space.shape))
    assert info["termination_code"].dtype == np.int64 and "termination_reason" in info
