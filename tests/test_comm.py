"""The leader -> follower link (wmrf_env.comm) and its use in the envs and the bench."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from wmrf_env.comm import LeaderLink, LinkConfig
from wmrf_env.config import make_config
from wmrf_env.formation import formation_error, poses_to_formation
from wmrf_env.vector import FormationVectorEnv


def _naive(cfg: LinkConfig, dt: float, seed: int, steps: int, first: float):
    """An independent model of the link: every packet's arrival, then the newest arrived.

    It draws what LeaderLink draws, in the same order: per episode a spawned Generator and
    the ranges, per packet ``(jitter, loss)`` uniforms.
    """
    g0 = np.random.default_rng(seed)
    g = g0.spawn(1)[0] if cfg.random else None
    par = {}
    for name in ("delay", "jitter", "dropout"):
        lo, hi = cfg.range(name)
        par[name] = lo if lo == hi or g is None else float(g.uniform(lo, hi))
    arrivals = [0.0]  # packet 0 is known at once
    held, out, ages = 0, [], []
    for k in range(1, steps + 1):
        lat, lost = par["delay"], False
        if g is not None:
            u = g.random(2)
            lat += par["jitter"] * u[0]
            lost = u[1] < par["dropout"]
        arrivals.append(np.inf if lost else k + lat / dt)
        arrived = [j for j in range(k + 1) if arrivals[j] <= k + 1e-9]
        held = max([held, *arrived])
        out.append(first + held)  # packet j carries the value first + j
        ages.append((k - held) * dt)
    return np.array(out), np.array(ages), par


@pytest.mark.parametrize(
    "cfg",
    [
        LinkConfig(delay=0.2),
        LinkConfig(delay=0.13, jitter=0.07),
        LinkConfig(delay=0.1, jitter=0.25, dropout=0.3),
        LinkConfig(delay=(0.05, 0.4), jitter=(0.0, 0.1), dropout=(0.0, 0.5)),
    ],
)
def test_link_matches_an_independent_packet_model(cfg):
    dt, steps, B = 0.01, 300, 3
    link = LeaderLink(cfg, dt, B, 6)
    for b in range(B):
        link.reset(np.random.default_rng(10 + b), [b], np.full(6, 100.0 * b))
    got, ages = [], []
    for k in range(1, steps + 1):
        leader = 100.0 * np.arange(B)[:, None] + np.full((B, 6), float(k))
        got.append(link.send(leader)[:, 0])
        ages.append(link.age.copy())
    got, ages = np.array(got), np.array(ages)
    for b in range(B):
        want, want_age, par = _naive(cfg, dt, 10 + b, steps, 100.0 * b)
        np.testing.assert_array_equal(got[:, b], want)
        np.testing.assert_allclose(ages[:, b], want_age)
        assert link.delay[b] == par["delay"] and link.dropout[b] == par["dropout"]


def test_fixed_delay_is_exactly_that_many_steps_late():
    link = LeaderLink(LinkConfig(delay=0.05), 0.01, 1, 1)
    link.reset(None, None, np.zeros((1, 1)))
    seen = [link.send(np.array([[float(k)]]))[0, 0] for k in range(1, 12)]
    assert seen == [0, 0, 0, 0, 0, 1, 2, 3, 4, 5, 6]
    assert link.age[0] == pytest.approx(0.05)


def _run(cfg: LinkConfig, steps: int = 3000, dt: float = 0.01):
    link = LeaderLink(cfg, dt, 1, 1)
    link.reset(np.random.default_rng(0), None, np.zeros((1, 1)))
    seen, ages = [], []
    for k in range(1, steps + 1):
        seen.append(link.send(np.array([[float(k)]]))[0, 0])
        ages.append(link.age[0])
    return np.array(seen), np.array(ages)


def test_jitter_never_arrives_early_nor_later_than_its_bound():
    seen, ages = _run(LinkConfig(delay=0.1, jitter=0.1))
    assert np.all(np.diff(seen) >= 0)  # the newest packet by stamp, never an older one
    assert np.all(ages[10:] >= 0.1 - 1e-12) and np.all(ages <= 0.2 + 1e-12)
    assert len(np.unique(np.round(ages[10:], 6))) > 5  # the age does vary


def test_dropout_holds_the_last_packet():
    seen, ages = _run(LinkConfig(delay=0.1, dropout=0.5))
    new = np.diff(seen) > 0
    assert 0.45 < new.mean() < 0.55  # about half the packets get through
    assert np.all(ages[10:] >= 0.1 - 1e-12) and ages.max() > 0.15  # held through the losses
    assert np.all(seen[1:][~new] == seen[:-1][~new])


def test_link_config_is_validated_by_name():
    with pytest.raises(ValueError, match="delay must lie in"):
        LinkConfig(delay=-0.1)
    with pytest.raises(ValueError, match="dropout must lie in"):
        LinkConfig(dropout=1.0)
    with pytest.raises(ValueError, match="jitter must be a number or a"):
        LinkConfig(jitter="a lot")
    with pytest.raises(ValueError, match="delay must lie in .* lo <= hi"):
        LinkConfig(delay=(0.3, 0.1))
    assert LinkConfig(delay=[0.2, 0.2]).delay == 0.2  # a degenerate range is a number
    assert LinkConfig().perfect and not LinkConfig(delay=0.1).random
    with pytest.raises(ValueError, match="leader_link"):
        make_config(leader_link=0.2)
    cfg = make_config(leader_link={"delay": 0.2, "dropout": 0.1})
    assert cfg.leader_link == LinkConfig(delay=0.2, dropout=0.1)
    with pytest.raises(ValueError, match="unknown key"):
        make_config(leader_link={"latency": 0.2})


def _vec(link: LinkConfig, seeds, **kw):
    cfg = make_config("random", leader_link=link, episode_seconds=3.0, **kw)
    v = FormationVectorEnv(len(seeds), view="formation", config=cfg)
    obs, info = v.reset(seed=list(seeds))
    return v, obs


def test_followers_observe_the_delayed_leader_and_the_rest_is_unchanged():
    """Oracle: the link changes only the followers' leader-dependent entries, by the formation
    relative to the leader state D steps old; the dynamics under the same actions are equal."""
    seeds = [4, 5]
    v0, o0 = _vec(LinkConfig(), seeds)
    v1, o1 = _vec(LinkConfig(delay=0.3), seeds)  # 3 steps of 0.1 s
    np.testing.assert_array_equal(o0, o1)  # at reset both hold the initial leader
    rng = np.random.default_rng(0)
    leaders = [v0.full_state()[:, :6]]
    for k in range(1, 8):
        a = rng.uniform(-1, 1, (2, v0.single_action_space.shape[0]))
        o0, *_, i0 = v0.step(a)
        o1, *_, i1 = v1.step(a)
        np.testing.assert_array_equal(v0.full_state(), v1.full_state())
        leaders.append(v0.full_state()[:, :6])
        seen = leaders[max(0, k - 3)]
        np.testing.assert_array_equal(v1.follower_view()[:, :6], seen)
        np.testing.assert_array_equal(v1.follower_view()[:, 6:], v1.full_state()[:, 6:])
        np.testing.assert_array_equal(v0.follower_view(), v0.full_state())
        np.testing.assert_allclose(i1["leader_age"], min(k, 3) * 0.1)
        np.testing.assert_array_equal(i0["leader_age"], 0.0)
        lead = 12  # the leader's observation comes first in the formation view
        np.testing.assert_array_equal(o0[:, :lead], o1[:, :lead])
        f0, f1 = o0[:, lead:].reshape(2, 2, 12), o1[:, lead:].reshape(2, 2, 12)
        np.testing.assert_array_equal(f0[..., 3:5], f1[..., 3:5])
        np.testing.assert_array_equal(f0[..., 7:], f1[..., 7:])
        np.testing.assert_allclose(f1[..., 5:7], np.repeat(seen[:, None, 4:6], 2, 1), rtol=1e-6)
        # the formation error relative to the leader state received (the plant's d)
        X = poses_to_formation(
            seen[:, None, :3],
            v1.full_state()[:, 6:18].reshape(2, 2, 6)[..., :3],
            v1.task.engine.leader_d(),
        )
        want = formation_error(X, v1.task.engine.slots[None])
        np.testing.assert_allclose(f1[..., 0:3], want, rtol=1e-6, atol=1e-6)
        if k > 3:
            assert not np.array_equal(f0[..., 0:3], f1[..., 0:3])


def test_random_link_is_reproducible_per_seed_and_leaves_the_dynamics_alone():
    link = LinkConfig(delay=(0.1, 0.4), jitter=0.1, dropout=0.2)
    a, oa = _vec(link, [7, 8], obs_noise=0.01)
    _, on = _vec(LinkConfig(), [7, 8], obs_noise=0.01)
    np.testing.assert_array_equal(oa[:, :12], on[:, :12])  # the noise draws are the same
    a, _ = _vec(link, [7, 8])
    b, _ = _vec(link, [7, 9])
    assert a.task.link.delay[0] == b.task.link.delay[0]  # the same seed draws the same link
    assert a.task.link.delay[1] != b.task.link.delay[1]
    plain, _ = _vec(LinkConfig(), [7, 8])
    np.testing.assert_array_equal(a.full_state(), plain.full_state())  # same episode draws
    z = np.zeros((2, a.single_action_space.shape[0]))
    for _ in range(5):
        a.step(z)
        plain.step(z)
    np.testing.assert_array_equal(a.full_state(), plain.full_state())


def test_single_env_follower_view_and_bench_link():
    from wmrf_env import formation_v1

    env = formation_v1.parallel_env(leader_link={"delay": 0.35})  # 0.1 s steps
    env.reset(seed=3)
    s0 = env.full_state()
    for _ in range(3):
        env.step({a: np.zeros(2) for a in env.agents})
    np.testing.assert_array_equal(env.follower_view()[:6], s0[:6])
    assert not np.array_equal(env.full_state()[:6], s0[:6])
    assert env.unwrapped.task.engine.dt == 0.1
    assert dataclasses.asdict(env.unwrapped.config.leader_link)["delay"] == 0.35


@pytest.mark.parametrize(
    "predictor",
    ['{"horizon": "age"}', '{"horizon": 0.2}, "age_gate": 0.05'],
    ids=["stamped", "gated"],
)
def test_bench_follower_model_acts_as_its_training_env(tmp_path, predictor):
    """A parameter-shared follower residual trained at the bench's step over a delayed link
    on top of the predictor runs in the bench, and its actions equal the training env's on
    the same states (the bench builds the followers' observations from their link view);
    with an age gate, both scale the residual by the gate of the age the follower holds."""
    pytest.importorskip("stable_baselines3")
    from training.config import load_config
    from training.train import load_controller, train
    from wmrf_env.bench import controllers as bc
    from wmrf_env.bench.runner import Measurement
    from wmrf_env.bench.suites import get_suite
    from wmrf_env.sb3 import SharedFollowerVecEnv

    env = {"leader_action": "torque", "step_dt": 0.01, "T": 0.1, "episode_seconds": 1.0}
    link = {"delay": 0.2, "jitter": 0.05, "dropout": 0.2}
    sets = [
        'agent="followers"',
        f'out_dir="{tmp_path}"',
        "total_steps=400",
        "num_envs=2",
        "checkpoint_every=200",
        "eval_every=400",
        "eval_seconds=0.5",
        "progress_bar=false",
        "val_seeds=[7]",
        f"env={json.dumps({**env, 'leader_link': link})}",
        # a small recovery band, so that the recovery mode acts in these 60 steps
        f'residual={{"alpha": 0.5, "predictor": {predictor}, "observe_link_age": true, '
        '"recovery": {"rho_dev": 0.02, "psi_dev": 0.05}}',
        'algo_kwargs={"n_steps": 100, "batch_size": 100, "n_epochs": 1}',
    ]
    train(load_config(None, sets), log=lambda *a: None)
    spec = bc.resolve_controller(str(tmp_path))
    sc = get_suite("standard-v2").scenario("comm_delay")  # deterministic: both links agree
    cfg = sc.env_config(1.0)
    agent = bc.build(spec, cfg, 1)
    assert isinstance(agent, bc.FollowerModelAgent)
    agent.reset()
    ctrl = load_controller(tmp_path)
    # the training env with the scenario's link (the bench applies it to the measurements)
    train_cfg = dataclasses.replace(cfg, leader_link=sc.link())
    venv = SharedFollowerVecEnv(1, residual_alpha=0.5, reference=ctrl.residual, config=train_cfg)
    obs = venv.reset_to([5])
    meas = Measurement(sc, cfg, [5])
    gates = []
    for _ in range(60):
        state = venv.venv.full_state()
        s_meas, fview = meas(state)
        agent.observe_link(meas.age)
        np.testing.assert_array_equal(fview, venv.venv.follower_view())  # one link model
        np.testing.assert_array_equal(meas.age, venv.venv.task.link_age())
        a_bench = agent.act(s_meas, fview, None)
        r = ctrl.act(obs)
        venv.step_async(r)
        ref = venv._ref  # the reference actions of this step, before stepping
        gate = ctrl.residual.age_gate_factor(meas.age, 0.01)
        gates.append(float(gate[0]))
        fa = np.clip(ref[:, 1:] + 0.5 * gate * r.reshape(1, -1, 2), -1, 1)
        np.testing.assert_allclose(a_bench[:, 2:], fa.reshape(1, -1), atol=1e-6)
        np.testing.assert_allclose(a_bench[:, :2], ref[:, 0], atol=1e-12)
        obs, _, dones, _ = venv.step_wait()
        if dones.any():
            break
    assert agent.policy.ctrl.recovery is not None and agent.policy.ctrl.recovering.any()
    if "age_gate" in predictor:
        assert gates and min(gates) == 0.0 and max(gates) > 0.0  # the gate closed and opened


def test_a_non_finite_row_sends_nothing_and_rollout_passes_the_age():
    v, _ = _vec(LinkConfig(delay=0.2), [1, 2])
    link = v.task.link
    k0 = link.k.copy()
    v.task.engine.leader[1, 4] = np.nan  # row 1's state turns non-finite in the next step
    z = np.zeros((2, v.single_action_space.shape[0]))
    _, _, term, _, info = v.step(z)
    assert info["termination_reason"][1] == "non_finite_state"
    assert link.k[0] == k0[0] + 1 and link.k[1] == k0[1]  # the restored row did not step
    from baselines.policy import ReferencePolicy, rollout
    from baselines.predictor import PredictorConfig
    from wmrf_env import formation_v1

    env = formation_v1.parallel_env(leader_link={"delay": 0.2}, episode_seconds=1.0)
    pol = ReferencePolicy(env.config, predictor=PredictorConfig(horizon="age"))
    log = rollout(env, pol, seed=0)  # horizon="age" reads env.link_age() every step
    assert np.all(np.isfinite(log["formation_error"]))
    np.testing.assert_allclose(pol.leader_age, [0.2])
