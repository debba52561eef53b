"""Env throughput: wmrf-env formation_v0 against mpe2 simple_spread (v4, or v3) and CartPole.

    pip install -e ".[bench]"        # mpe2 (the peers are not core dependencies)
    python benchmarks/bench_envs.py [--seconds 3]

Each row steps one env with a fixed pre-drawn action sequence (random actions) or with the
reference policy for ``--seconds`` of wall time (auto-resetting at episode end) and reports
env-steps/s and agent-steps/s: the best of 6 windows of ``--seconds / 6``, the rows taking
their windows in turn (the machine's speed moves between phases; every row sees the same
ones). Single-threaded BLAS; numbers are from one process.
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

#: a row is split into this many windows and reports the fastest one (a shared machine's
#: speed moves between phases, up to 2x apart here; see bench_batched.WINDOWS)
WINDOWS = 6


def _parallel_chunk(env, policy=None):
    """A function that runs 50 steps of a PettingZoo parallel env (random actions from a fixed
    pool, or ``policy``; resetting at episode end) and returns 50."""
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
    count = [0]

    def chunk() -> int:
        for _ in range(50):
            if not env.agents:
                env.reset()
                if policy is not None:
                    policy.reset()
            if policy is None:
                acts = {a: acts_pool[a][count[0] % 512] for a in env.agents}
            else:
                acts = policy(env.full_state())
            env.step(acts)
            count[0] += 1
        return 50

    return chunk


def interleaved(chunks: list[tuple[str, object]], seconds: float) -> dict[str, float]:
    """Steps per second of each ``(label, chunk)``: windows of ``seconds / WINDOWS`` taken in
    turn, row after row, for WINDOWS rounds; each row's best window (after one warm-up
    chunk each).

    Taking the rows' windows in turn puts every row through the same phases of the machine's
    speed, so the ratios between rows hold within a table.
    """
    best = {label: 0.0 for label, _ in chunks}
    for _, chunk in chunks:
        chunk()
    for _ in range(WINDOWS):
        for label, chunk in chunks:
            steps = 0
            t0 = time.perf_counter()
            while steps == 0 or time.perf_counter() - t0 < seconds / WINDOWS:
                steps += chunk()
            best[label] = max(best[label], steps / (time.perf_counter() - t0))
    return best


def _gym_chunk(env):
    """A function that runs 200 steps of a Gymnasium env (random actions from a fixed pool)."""
    env.reset(seed=0)
    env.action_space.seed(0)
    acts = [env.action_space.sample() for _ in range(512)]
    count = [0]

    def chunk() -> int:
        for _ in range(200):
            _, _, term, trunc, _ = env.step(acts[count[0] % 512])
            count[0] += 1
            if term or trunc:
                env.reset()
        return 200

    return chunk


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="wall time per row")
    args = ap.parse_args()
    S = args.seconds
    chunks, agents = [], {}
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
        chunks.append((label + ", random actions", _parallel_chunk(env)))
        agents[chunks[-1][0]] = len(env.possible_agents)
    for label, kw in cases[1:]:
        env = formation_v0.parallel_env(**kw)
        chunks.append(
            (label + ", reference policy", _parallel_chunk(env, ReferencePolicy(env.config)))
        )
        agents[chunks[-1][0]] = len(env.possible_agents)
    spread_label = None
    try:
        import mpe2

        try:  # mpe2 >= 1.2 renamed simple_spread_v3 to simple_spread_v4
            from mpe2 import simple_spread_v4 as spread_mod

            name = "simple_spread_v4"
        except ImportError:
            from mpe2 import simple_spread_v3 as spread_mod

            name = "simple_spread_v3"
        env = spread_mod.parallel_env(N=3, continuous_actions=True)
        spread_label = f"mpe2 {mpe2.__version__} {name} (3 agents, continuous), random actions"
        chunks.append((spread_label, _parallel_chunk(env)))
        agents[spread_label] = 3
    except ImportError:
        pass
    cart = gym.make("CartPole-v1").unwrapped
    chunks.append(("gymnasium CartPole-v1 (unwrapped), random actions", _gym_chunk(cart)))
    agents[chunks[-1][0]] = 1
    rates = interleaved(chunks, S)
    rows = [(label, sps, sps * agents[label]) for label, sps in rates.items()]
    spread = rates.get(spread_label) if spread_label else None
    if spread_label is None:
        rows.append(("mpe2: not installed (pip install mpe2)", float("nan"), float("nan")))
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
