"""examples/rllib_formation.py: RLlib's PPO trains on the formation env and reports its returns.

Needs ``ray[rllib]`` (the ``rllib`` extra, which pins its own Gymnasium: ``.ci/rllib`` runs this
file in a virtual environment of its own); skipped where ``ray.rllib`` does not import.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

try:
    import ray.rllib  # noqa: F401
except ImportError as exc:  # ray without its rllib extra, or no ray at all
    pytest.skip(f"ray.rllib does not import: {exc}", allow_module_level=True)

from pettingzoo.utils import BaseParallelWrapper

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "rllib_formation.py"

#: what the env itself produced: every completed episode's per-agent returns; env steps, and
#: those of episodes reset before their end (RLlib's env check steps a fresh env once; the
#: env runner samples every episode it starts to its end, across iterations)
EPISODES: list[dict[str, float]] = []
STEPS = {"all": 0, "abandoned": 0}


class Recorder(BaseParallelWrapper):
    """The env, recording its episodes' returns as the env computes them (the oracle)."""

    def reset(self, seed=None, options=None):
        if getattr(self, "running", 0):
            STEPS["abandoned"] += self.running
        self.running = 0
        self.returns = dict.fromkeys(self.env.possible_agents, 0.0)
        return self.env.reset(seed=seed, options=options)

    def step(self, actions):
        obs, rew, term, trunc, infos = self.env.step(actions)
        STEPS["all"] += 1
        self.running += 1
        for agent, r in rew.items():
            assert r <= 0.0  # every reward is minus a weighted sum of squares
            self.returns[agent] += r
        if all(term.values()) or all(trunc.values()):
            EPISODES.append(dict(self.returns))
            self.running = 0
        return obs, rew, term, trunc, infos


def recording_env(env_config):
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    from wmrf_env import formation_v2

    return ParallelPettingZooEnv(Recorder(formation_v2.parallel_env(**env_config)))


def _example():
    # registered under its name: RLlib pickles the policy mapping function by reference
    spec = importlib.util.spec_from_file_location("rllib_formation", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    sys.modules["rllib_formation"] = module
    spec.loader.exec_module(module)
    return module


def test_rllib_ppo_example_trains_and_reports_the_envs_returns(monkeypatch, capsys):
    ex = _example()
    monkeypatch.setattr(ex, "make_env", recording_env)  # looked up when the env is registered
    EPISODES.clear()
    STEPS.update(all=0, abandoned=0)
    iterations, batch, max_steps = 2, 200, 20  # 2 s episodes of 0.1 s steps
    result = ex.main(
        iterations,
        env_config={"episode_seconds": 2.0},
        train_batch_size=batch,
        minibatch_size=100,
        num_epochs=1,
    )
    printed = capsys.readouterr().out
    runners = result["env_runners"]

    # the env runner sampled what the env stepped: the batch of every iteration
    sampled = STEPS["all"] - STEPS["abandoned"]
    assert runners["num_env_steps_sampled_lifetime"] == sampled == iterations * batch > 0
    assert runners["num_episodes_lifetime"] == len(EPISODES) > 0
    # the last iteration's episode metrics are those of the episodes the env completed in it
    last = EPISODES[-int(runners["num_episodes"]) :]
    totals = [sum(ep.values()) for ep in last]
    ret = runners["episode_return_mean"]
    assert math.isfinite(ret)
    np.testing.assert_allclose(ret, np.mean(totals), rtol=1e-6)
    np.testing.assert_allclose(runners["episode_return_max"], max(totals), rtol=1e-6)
    np.testing.assert_allclose(runners["episode_return_min"], min(totals), rtol=1e-6)
    # per agent: the leader and the followers got their own rewards
    for agent, mean in runners["agent_episode_returns_mean"].items():
        np.testing.assert_allclose(mean, np.mean([ep[agent] for ep in last]), rtol=1e-6)
    # within the env's bounds: r <= 0 every step, episodes end by the configured length
    assert 1 <= runners["episode_len_min"] <= runners["episode_len_max"] <= max_steps
    assert ret <= runners["episode_return_max"] <= 0.0
    assert printed.count("mean episode return") == iterations
    assert f"mean episode return {ret:.3f}" in printed
