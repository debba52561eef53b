"""TorchRL's wrappers on the formation envs: spec checks, and rollouts that carry the env's data.

Each rollout goes through TorchRL (with its resets after a termination and a truncation) and
is compared, step by step, with the same seed and actions applied to the env directly.
Skipped without torchrl (the ``torchrl`` extra).
"""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("torchrl")
import torch  # noqa: E402
from torchrl.envs import GymEnv, GymWrapper, PettingZooWrapper  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

import wmrf_env  # noqa: E402, F401  (registers the ids)
from wmrf_env import formation_v2  # noqa: E402
from wmrf_env.wrappers import NumericInfos  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested:UserWarning")

DOC = Path(__file__).resolve().parents[1] / "docs" / "environments.md"
SECTION = DOC.read_text().split("## Other RL libraries", 1)[1].split("\n## ", 1)[0]
SNIPPET = re.search(r"```python\n(.*?)```", SECTION, flags=re.S).group(1)

#: short episodes that end both ways: the leader's error starts at |(1, -1)| = 1.41 m
#: (``initial="paper"``), full forward-and-turn actions push it past 1.6 m within a few steps
#: (terminated); near-zero actions keep it below for the 8 steps of 0.8 s (truncated)
PZ_KW = {"inner_dt": 1e-2, "initial": "paper", "max_tracking_error": 1.6, "episode_seconds": 0.8}
#: the same for the leader alone, in torque mode: 80 steps of 10 ms
GYM_ID = "wmrf_env/LeaderTracking-v2"
GYM_KW = {"initial": "paper", "max_tracking_error": 1.6, "episode_seconds": 0.8}
SEED = 3


@pytest.fixture(scope="module")
def doc():
    """The namespace of the docs' TorchRL block, run as written (its print captured)."""
    ns: dict = {"__name__": "__docs__"}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(SNIPPET, "docs/environments.md", "exec"), ns)
    ns["printed"] = out.getvalue()
    return ns


def _actions(rng, episode, shape):
    """Push hard in the first episode (it terminates), idle in the second (it truncates)."""
    base = np.array([1.0, -1.0]) if episode == 0 else np.zeros(2)
    return np.clip(base + 0.1 * rng.standard_normal(shape), -1.0, 1.0).astype(np.float32)


def _direct(step, reset, agents, extra=3):
    """Step the env directly until two episodes ended and ``extra`` steps more.

    ``reset(seed)`` and ``step(actions)`` are the env's own; returns one record per step: the
    observation before it, the actions, and what the step returned.
    """
    rng = np.random.default_rng(0)
    obs, _ = reset(SEED)
    records, episode, left = [], 0, extra
    while left:
        actions = {a: _actions(rng, episode, 2) for a in agents}
        nobs, rew, term, trunc, info = step(actions)
        records.append(
            dict(
                obs=obs, actions=actions, next_obs=nobs, rew=rew, term=term, trunc=trunc, info=info
            )
        )
        if episode >= 2:
            left -= 1
        if all(term.values()) or all(trunc.values()):
            episode += 1
            obs, _ = reset(None)  # TorchRL's reset after a done step passes no seed
        else:
            obs = nobs
    ends = [
        "term" if all(r["term"].values()) else "trunc"
        for r in records
        if all(r["term"].values()) or all(r["trunc"].values())
    ]
    assert ends[:2] == ["term", "trunc"]  # the scenario does end both ways
    return records


class Replay:
    """A TorchRL policy that plays the recorded actions, one step after the other."""

    def __init__(self, records, write):
        self.records, self.write, self.k = records, write, 0

    def __call__(self, tensordict):
        self.write(tensordict, self.records[self.k]["actions"])
        self.k += 1
        return tensordict


def _f32(x):
    return torch.as_tensor(np.asarray(x, dtype=np.float32))


def test_docs_block_runs_and_prints_the_follower_reward_shape(doc):
    assert doc["printed"].strip().startswith("torch.Size([5, 2, 1])")
    assert doc["marl"].group_map == {
        "leader": ["leader_0"],
        "follower": ["follower_0", "follower_1"],
    }


@pytest.mark.parametrize(
    "kw", [PZ_KW, {"preset": "realistic", "n_followers": 3, "formation": "wedge", "inner_dt": 1e-2}]
)
def test_pettingzoo_wrapper_check_env_specs(doc, kw):
    env = PettingZooWrapper(NumericInfos(formation_v2.parallel_env(**kw)), return_state=True)
    check_env_specs(env, seed=0)
    raw = formation_v2.parallel_env(**kw)
    groups = {
        "leader": ["leader_0"],
        "follower": [a for a in raw.possible_agents if a != "leader_0"],
    }
    assert env.group_map == groups
    for group, agents in groups.items():
        spec = env.full_action_spec[group, "action"]
        assert spec.shape == (len(agents), 2)
        assert torch.equal(spec.space.low, torch.full((len(agents), 2), -1.0))
        assert env.observation_spec[group, "observation"].shape == (len(agents), 12)
    assert env.observation_spec["state"].shape == raw.state_space.shape


def test_pettingzoo_wrapper_rollout_is_the_env_stepped_directly(doc):
    direct = formation_v2.parallel_env(**PZ_KW)
    states = []

    def step(actions):
        out = direct.step(actions)
        states.append(direct.state())
        return out

    records = _direct(step, lambda s: direct.reset(seed=s), direct.possible_agents)

    env = PettingZooWrapper(NumericInfos(formation_v2.parallel_env(**PZ_KW)), return_state=True)
    groups = env.group_map

    def write(td, actions):
        for group, agents in groups.items():
            td.set((group, "action"), _f32([actions[a] for a in agents]))

    td0 = env.reset(seed=SEED)
    out = env.rollout(
        len(records),
        Replay(records, write),
        auto_reset=False,
        tensordict=td0,
        break_when_any_done=False,
        trust_policy=True,
    )
    assert out.batch_size == (len(records),)
    for k, r in enumerate(records):
        for group, agents in groups.items():
            obs = out[k][group, "observation"]
            nxt = out[k]["next", group]
            assert torch.equal(obs, _f32([r["obs"][a] for a in agents])), (k, group)
            assert torch.equal(nxt["observation"], _f32([r["next_obs"][a] for a in agents]))
            assert torch.equal(nxt["reward"], _f32([[r["rew"][a]] for a in agents]))
            assert nxt["terminated"].flatten().tolist() == [r["term"][a] for a in agents]
            assert nxt["truncated"].flatten().tolist() == [r["trunc"][a] for a in agents]
            for key in ("t", "command", "applied_input", "termination_code"):
                want = _f32([r["info"][a][key] for a in agents]).reshape(nxt["info", key].shape)
                assert torch.equal(nxt["info", key], want), (k, group, key)
        assert torch.equal(out[k]["next", "state"], _f32(states[k]))
        done = all(r["term"].values()) or all(r["trunc"].values())
        assert out[k]["next", "done"].item() == done
        assert out[k]["next", "terminated"].item() == all(r["term"].values())
        assert out[k]["next", "truncated"].item() == all(r["trunc"].values())
    np.testing.assert_array_equal(
        out["next", "leader", "info", "tracking_error"][:, 0].numpy(),
        np.array([r["info"]["leader_0"]["tracking_error"] for r in records], np.float32),
    )


def _gym_wrapper():
    return GymWrapper(gym.make(GYM_ID, **GYM_KW))


def _gym_env():
    return GymEnv(GYM_ID, **GYM_KW)


GYM_MAKERS = [
    pytest.param(_gym_wrapper, id="GymWrapper"),
    # GymEnv passes frameskip=1 to gym.make and drops it on Python's own message for an
    # unexpected keyword, which the wmrf ids give
    pytest.param(_gym_env, id="GymEnv"),
]


@pytest.mark.parametrize("make", GYM_MAKERS)
def test_gym_check_env_specs(make):
    env = make()
    check_env_specs(env, seed=0)
    assert env.action_spec.shape == (2,)
    assert torch.equal(env.action_spec.space.high, torch.ones(2))
    assert env.observation_spec["observation"].shape == (12,)


@pytest.mark.parametrize("make", GYM_MAKERS)
def test_gym_rollout_is_the_env_stepped_directly(make):
    env = make()  # before the direct run: a GymEnv that cannot be built fails here
    direct = gym.make(GYM_ID, **GYM_KW)

    def step(actions):
        obs, rew, term, trunc, info = direct.step(actions["agent"])
        return {"agent": obs}, {"agent": rew}, {"agent": term}, {"agent": trunc}, info

    def reset(seed):
        obs, info = direct.reset(seed=seed)
        return {"agent": obs}, info

    records = _direct(step, reset, ["agent"])

    def write(td, actions):
        td.set("action", _f32(actions["agent"]))

    td0 = env.reset(seed=SEED)
    out = env.rollout(
        len(records),
        Replay(records, write),
        auto_reset=False,
        tensordict=td0,
        break_when_any_done=False,
        trust_policy=True,
    )
    assert out.batch_size == (len(records),)
    obs = np.array([r["obs"]["agent"] for r in records])
    np.testing.assert_array_equal(out["observation"].numpy(), obs)
    nxt = np.array([r["next_obs"]["agent"] for r in records])
    np.testing.assert_array_equal(out["next", "observation"].numpy(), nxt)
    rew = np.array([[r["rew"]["agent"]] for r in records], np.float32)
    np.testing.assert_array_equal(out["next", "reward"].numpy(), rew)
    term = [[r["term"]["agent"]] for r in records]
    trunc = [[r["trunc"]["agent"]] for r in records]
    assert out["next", "terminated"].tolist() == term
    assert out["next", "truncated"].tolist() == trunc
    assert out["next", "done"].tolist() == [[a or b] for (a,), (b,) in zip(term, trunc)]
