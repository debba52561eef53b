"""Batched env and fast reference: throughput tables, side by side in one run.

    pip install -e ".[bench,rl]"   # vmas and mpe2 for the peers, SB3 for the PPO row
    python benchmarks/bench_batched.py [--seconds 3] [--skip-vmas] [--skip-ppo]

1. random actions, B = 1, 64, 1024: wmrf-env ``FormationVectorEnv`` (1 leader + 2 followers,
   all torque-level, torque actions) against VMAS ``navigation`` (3 agents, CPU, torch pinned
   to 1 thread);
2. reference policy in the loop (MPC every step + the env's 1 ms ATSMC inner loop, and a
   10 ms inner-loop variant), B = 1 and 64, per QP backend;
3. per-QP wall time (update + solve through Python) against the solver's own reported time;
4. SB3 PPO training throughput with the reference policy in the loop: the residual-RL
   recipe's leader setup, and parameter-shared followers with leaders driven by the
   batched reference policy.
"""

from __future__ import annotations

import argparse
import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from baselines.mpc import MPCConfig  # noqa: E402
from baselines.policy import ReferencePolicy  # noqa: E402
from wmrf_env.vector import FormationVectorEnv  # noqa: E402

TORQUE = dict(leader_action="torque", follower_action="torque", follower_dynamics="torque")


#: a timed row is split into this many windows and reports the fastest one: a shared machine's
#: speed moves between phases (up to 2x apart here), and the best window is the row's speed
#: in the fast phase, comparable between rows of one run
WINDOWS = 6


def _timed(fn, seconds: float) -> float:
    """Calls per second of ``fn``: the best of :data:`WINDOWS` windows of ``seconds /
    WINDOWS`` each (at least one call per window), after one warm-up call."""
    fn()
    best = 0.0
    for _ in range(WINDOWS):
        n = 0
        t0 = time.perf_counter()
        while n == 0 or time.perf_counter() - t0 < seconds / WINDOWS:
            fn()
            n += 1
        best = max(best, n / (time.perf_counter() - t0))
    return best


def random_rows(seconds: float, skip_vmas: bool) -> list[tuple]:
    rows = []
    for B in (1, 64, 1024):
        env = FormationVectorEnv(B, **TORQUE)
        env.reset(seed=0)
        acts = np.random.default_rng(0).uniform(-1, 1, (16, B, 6)).astype(np.float32)
        k = [0]

        def step(env=env, acts=acts, k=k):
            env.step(acts[k[0] % 16])
            k[0] += 1

        sps = _timed(step, seconds) * B
        rows.append(("wmrf-env formation (3 robots, torque)", B, sps, 3 * sps))
    if skip_vmas:
        return rows
    try:
        import torch
        import vmas
    except ImportError:
        rows.append(("VMAS navigation: not installed (pip install vmas)", 0, np.nan, np.nan))
        return rows
    torch.set_num_threads(1)
    for B in (1, 64, 1024):
        venv = vmas.make_env(
            "navigation", num_envs=B, device="cpu", continuous_actions=True, n_agents=3, seed=0
        )
        venv.reset()
        acts = [venv.get_random_action(a) for a in venv.agents]
        sps = _timed(lambda venv=venv, acts=acts: venv.step(acts), seconds) * B
        rows.append(("VMAS navigation (3 agents, CPU, 1 thread)", B, sps, 3 * sps))
    return rows


def reference_rows(seconds: float) -> tuple[list[tuple], list[tuple]]:
    rows, qp_rows = [], []
    for inner in (1e-3, 1e-2):
        for solver in ("daqp", "osqp"):
            for B in (1, 64):
                env = FormationVectorEnv(B, preset="random", inner_dt=inner)
                env.reset(seed=0)
                pol = ReferencePolicy(env.config, MPCConfig(solver=solver), batch=B)

                def step(env=env, pol=pol):
                    env.step(pol.act_flat(env.full_state()))

                sps = _timed(step, seconds) * B
                rows.append((f"inner {inner * 1e3:g} ms, {solver}", B, sps, 3 * sps))
                if inner == 1e-3:
                    for name, mpc in (
                        ("leader", pol.ctrl.leader_mpc),
                        ("follower", pol.ctrl.follower_mpc),
                    ):
                        d = mpc.diagnostics
                        w, s = np.mean(d.wall_time), np.mean(d.solve_time)
                        qp_rows.append((solver, B, name, 1e6 * w, 1e6 * s, w / s))
    return rows, qp_rows


def ppo_rows(total: int) -> list[tuple]:
    try:
        from stable_baselines3 import PPO

        from wmrf_env.sb3 import SharedFollowerVecEnv
    except ImportError:
        return [("SB3 not installed (pip install 'wmrf-env[rl]')", 0, np.nan)]
    import torch

    from wmrf_env.residual import ResidualConfig, ResidualVectorEnv

    torch.set_num_threads(1)
    rows = []
    # the residual-RL recipe's setup: leader in torque mode, reference MPC + ATSMC in the loop
    venv = ResidualVectorEnv(16, ResidualConfig(alpha=0.5), view="leader").as_sb3()
    model = PPO("MlpPolicy", venv, n_steps=512, batch_size=2048, n_epochs=5, seed=0, verbose=0)
    t0 = time.perf_counter()
    model.learn(total)
    el = time.perf_counter() - t0
    rows.append(
        ("PPO, residual leader (torque mode, 10 ms steps), 16 envs", total / el, total / el)
    )
    for inner in (1e-3, 1e-2):
        venv = SharedFollowerVecEnv(32, preset="random", inner_dt=inner)
        model = PPO("MlpPolicy", venv, n_steps=64, batch_size=256, n_epochs=4, seed=0, verbose=0)
        t0 = time.perf_counter()
        model.learn(total)
        el = time.perf_counter() - t0
        # one SB3 step is one follower step; env-steps count formations (2 followers each)
        rows.append(
            (
                f"PPO, shared followers, B = 32 formations, inner {inner * 1e3:g} ms",
                total / 2 / el,
                total / el,
            )
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="wall time per timed row")
    ap.add_argument("--skip-vmas", action="store_true")
    ap.add_argument("--skip-ppo", action="store_true")
    ap.add_argument("--ppo-steps", type=int, default=40960, help="PPO timesteps per row")
    args = ap.parse_args()
    print(
        f"# Batched env and fast reference ({platform.machine()}, python "
        f"{platform.python_version()}, numpy {np.__version__}, 1 process, 1 BLAS thread)\n"
    )
    print("## Random actions\n")
    print("| env | B | env-steps/s | agent-steps/s |")
    print("|---|---|---|---|")
    for label, B, sps, aps in random_rows(args.seconds, args.skip_vmas):
        print(f"| {label} | {B} | {sps:,.0f} | {aps:,.0f} |")
    rows, qp_rows = reference_rows(args.seconds)
    print("\n## Reference policy in the loop (1 leader + 2 followers, MPC every 0.1 s step)\n")
    print("| variant | B | env-steps/s | agent-steps/s |")
    print("|---|---|---|---|")
    for label, B, sps, aps in rows:
        print(f"| {label} | {B} | {sps:,.0f} | {aps:,.0f} |")
    print("\n## Per-QP wall time vs the solver's own time (inner 1 ms rows)\n")
    print("| backend | B | QP | wall mean (us) | solver time mean (us) | wall / solver |")
    print("|---|---|---|---|---|---|")
    for solver, B, name, w, s, ratio in qp_rows:
        print(f"| {solver} | {B} | {name} | {w:.1f} | {s:.1f} | {ratio:.2f} |")
    if not args.skip_ppo:
        print("\n## SB3 PPO with the reference policy in the loop\n")
        print("| run | env-steps/s | agent-steps/s |")
        print("|---|---|---|")
        for label, sps, aps in ppo_rows(args.ppo_steps):
            print(f"| {label} | {sps:,.0f} | {aps:,.0f} |")


if __name__ == "__main__":
    main()
