"""Env throughput: wmrf-env formation_v0 against mpe2 simple_spread (v4, or v3) and CartPole.

    pip install -e ".[bench]"        # mpe2 (the peers are not core dependencies)
    python benchmarks/bench_envs.py [--seconds 3]

Each row steps one env with a fixed pre-drawn action sequence (random actions) or with the
reference policy for ``--seconds`` of wall time (auto-resetting at episode end) and reports
env-steps/s and agent-steps/s. Single-threaded BLAS; numbers are from one process.
"""

from __future__ import annotations

import argparse
import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import platform  # noqa: E402
import time  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import wmrf_env  # noqa: E402, F401
from baselines.policy import ReferencePolicy  # noqa: E402
from wmrf_env import formation_v0  # noqa: E402


def _time_parallel(env, seconds: float, policy=None) -> tuple[float, int]:
    rng = np.random.default_rng(0)
    acts_pool = {
        a: rng.uniform(
            env.action_space(a).low, env.action_space(a).high, (512,) + env.action_space(a).shape
        ).astype(np.float32)
        for a in env.possible_agents
    }
    env.reset(seed=0)
    if policy is not None:
        policy.reset()
    steps = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(50):
            if not env.agents:
                env.reset()
                if policy is not None:
                    policy.reset()
            if policy is None:
                acts = {a: acts_pool[a][steps % 512] for a in env.agents}
            else:
                acts = policy(env.full_state())
            env.step(acts)
            steps += 1
    el = time.perf_counter() - t0
    return steps / el, len(env.possible_agents)


def _time_gym(env, seconds: float) -> float:
    env.reset(seed=0)
    env.action_space.seed(0)
    acts = [env.action_space.sample() for _ in range(512)]
    steps = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(200):
            _, _, term, trunc, _ = env.step(acts[steps % 512])
            steps += 1
            if term or trunc:
                env.reset()
    return steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="wall time per row")
    args = ap.parse_args()
    S = args.seconds
    rows = []
    cases = [
        (
            "formation_v0 torque mode (all robots torque-level)",
            dict(leader_action="torque", follower_action="torque", follower_dynamics="torque"),
        ),
        ("formation_v0 velocity mode, inner ATSMC 10 ms", dict(inner_dt=1e-2)),
        ("formation_v0 velocity mode, inner ATSMC 1 ms (paper)", dict()),
    ]
    for label, kw in cases:
        env = formation_v0.parallel_env(**kw)
        sps, n = _time_parallel(env, S)
        rows.append((label + ", random actions", sps, sps * n))
    for label, kw in cases[1:]:
        env = formation_v0.parallel_env(**kw)
        sps, n = _time_parallel(env, S, ReferencePolicy(env.config))
        rows.append((label + ", reference policy", sps, sps * n))
    try:
        import mpe2

        try:  # mpe2 >= 1.2 renamed simple_spread_v3 to simple_spread_v4
            from mpe2 import simple_spread_v4 as spread_mod

            name = "simple_spread_v4"
        except ImportError:
            from mpe2 import simple_spread_v3 as spread_mod

            name = "simple_spread_v3"
        env = spread_mod.parallel_env(N=3, continuous_actions=True)
        sps, n = _time_parallel(env, S)
        label = f"mpe2 {mpe2.__version__} {name} (3 agents, continuous), random actions"
        rows.append((label, sps, sps * n))
        spread = sps
    except ImportError:
        spread = None
        rows.append(("mpe2: not installed (pip install mpe2)", float("nan"), float("nan")))
    sps = _time_gym(gym.make("CartPole-v1").unwrapped, S)
    rows.append(("gymnasium CartPole-v1 (unwrapped), random actions", sps, sps))
    print(
        f"# Env throughput ({platform.machine()}, python {platform.python_version()}, "
        f"numpy {np.__version__}, 1 process, 1 BLAS thread, {S:g} s per row)\n"
    )
    print("| env | env-steps/s | agent-steps/s | vs simple_spread |")
    print("|---|---|---|---|")
    for label, sps, aps in rows:
        ratio = f"{sps / spread:.2f}x" if spread and np.isfinite(sps) else "-"
        print(f"| {label} | {sps:,.0f} | {aps:,.0f} | {ratio} |")


if __name__ == "__main__":
    main()
