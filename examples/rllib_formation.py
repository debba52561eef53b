"""PPO from RLlib (new API stack) on the PettingZoo formation env, one policy per role.

The leader and the followers get one RLModule each (``"leader"``, ``"follower"``, the followers
sharing theirs), trained by PPO on ``formation_v2.parallel_env()`` seen through RLlib's
``ParallelPettingZooEnv``. A few iterations on short episodes, to show the wiring::

    pip install torch && pip install -e ".[rllib]"
    python examples/rllib_formation.py --iterations 3

``ray[rllib]`` pins its own Gymnasium version, so it goes in a virtual environment of its own
(``.ci/rllib`` builds one and runs ``tests/test_rllib_example.py`` in it).
"""

from __future__ import annotations

import argparse
import math
from typing import Any

ENV_NAME = "wmrf_formation_v2"

#: the env's keywords: 5 s episodes (50 steps of 0.1 s), the inner velocity loop at 10 ms
ENV_CONFIG: dict[str, Any] = {"episode_seconds": 5.0, "inner_dt": 1e-2}

#: the RLModules: one for the leader, one shared by the followers
POLICIES = ("leader", "follower")


def make_env(env_config: dict[str, Any]):
    """``formation_v2.parallel_env(**env_config)`` as an RLlib ``MultiAgentEnv``."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    from wmrf_env import formation_v2

    return ParallelPettingZooEnv(formation_v2.parallel_env(**env_config))


def policy_for(agent_id: str, *args: Any, **kwargs: Any) -> str:
    """The RLModule of an agent: ``"leader"`` for ``leader_0``, else ``"follower"``."""
    return "leader" if agent_id == "leader_0" else "follower"


def build_config(
    env_config: dict[str, Any] | None = None,
    *,
    train_batch_size: int = 400,
    minibatch_size: int = 100,
    num_epochs: int = 2,
    seed: int = 0,
):
    """The ``PPOConfig``: sampling in the local env runner, one learner on the CPU."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.tune.registry import register_env

    register_env(ENV_NAME, make_env)
    modules = {m: RLModuleSpec(model_config={"fcnet_hiddens": [64, 64]}) for m in POLICIES}
    return (
        PPOConfig()
        .environment(ENV_NAME, env_config={**ENV_CONFIG, **(env_config or {})})
        .env_runners(num_env_runners=0, num_envs_per_env_runner=1)
        .multi_agent(policies=set(POLICIES), policy_mapping_fn=policy_for)
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs=modules))
        .training(
            train_batch_size_per_learner=train_batch_size,
            minibatch_size=minibatch_size,
            num_epochs=num_epochs,
            lr=3e-4,
        )
        .debugging(seed=seed)
    )


def main(
    iterations: int = 3,
    *,
    env_config: dict[str, Any] | None = None,
    train_batch_size: int = 400,
    minibatch_size: int = 100,
    num_epochs: int = 2,
    seed: int = 0,
    verbose: bool = True,
) -> dict[str, Any]:
    """Train for ``iterations``; returns the last ``algo.train()`` result.

    ``result["env_runners"]["episode_return_mean"]`` is the mean return (summed over the
    agents) of the episodes completed so far (NaN before the first one).
    """
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, ignore_reinit_error=True)
    try:
        config = build_config(
            env_config,
            train_batch_size=train_batch_size,
            minibatch_size=minibatch_size,
            num_epochs=num_epochs,
            seed=seed,
        )
        algo = config.build_algo()
        try:
            for i in range(iterations):
                result = algo.train()
                runners = result["env_runners"]
                ret = runners.get("episode_return_mean", math.nan)
                if verbose:
                    print(
                        f"iteration {i + 1}: env steps {runners['num_env_steps_sampled_lifetime']}"
                        f", episodes {runners.get('num_episodes_lifetime', 0)}"
                        f", mean episode return {ret:.3f}"
                    )
        finally:
            algo.stop()
    finally:
        ray.shutdown()
    return result


def _cli() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--episode-seconds", type=float, default=ENV_CONFIG["episode_seconds"])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    main(args.iterations, env_config={"episode_seconds": args.episode_seconds}, seed=args.seed)


if __name__ == "__main__":
    _cli()
