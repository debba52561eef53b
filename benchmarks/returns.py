"""What a return is worth on each registered id: the reference controller and random actions.

    python benchmarks/returns.py [--seeds 0:5] [--ids wmrf_env/LeaderTracking-v2,...]

Each row is the mean (and min, max) undiscounted return over full episodes of the id's
defaults (40 s) for the seeds given: the reference controller (the paper's MPC + ATSMC,
``baselines.policy.ReferencePolicy`` on the env's global state) and uniformly random actions
(the action space sampled with a Generator seeded by the episode's seed). The v2 ids'
``reward_threshold`` is the reference's mean over seeds 0-4, rounded down to one decimal.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import wmrf_env  # noqa: F401  (registers the ids)
from baselines.policy import ReferencePolicy

IDS = ("wmrf_env/LeaderTracking-v2", "wmrf_env/Formation-v2")


def episode_return(env_id: str, seed: int, controller: str) -> float:
    env = gym.make(env_id)
    obs, _ = env.reset(seed=seed)
    base = env.unwrapped
    policy = ReferencePolicy(base.config) if controller == "reference" else None
    rng = np.random.default_rng(seed)
    total, done = 0.0, False
    while not done:
        if policy is None:
            a = rng.uniform(-1.0, 1.0, env.action_space.shape).astype(np.float32)
        else:
            a = policy.act_flat(base.full_state()).astype(np.float32)
        obs, r, term, trunc, _ = env.step(a)
        total += float(r)
        done = term or trunc
    env.close()
    return total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="0:5", help="half-open range a:b (a..b-1)")
    ap.add_argument("--ids", default=",".join(IDS))
    args = ap.parse_args()
    a, b = (int(x) for x in args.seeds.split(":"))
    print(f"| id | controller | mean return (seeds {a}-{b - 1}) | min | max |")
    print("|---|---|---|---|---|")
    for env_id in args.ids.split(","):
        for ctrl in ("reference", "random"):
            rets = [episode_return(env_id, s, ctrl) for s in range(a, b)]
            print(
                f"| {env_id} | {ctrl} | {np.mean(rets):.3f} | {np.min(rets):.3f} | "
                f"{np.max(rets):.3f} |"
            )


if __name__ == "__main__":
    main()
