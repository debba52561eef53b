"""Compiled kernels against the numpy reference and the peers, every row in one run.

    pip install -e ".[bench,rl]"   # mpe2 and vmas for the peer rows
    python benchmarks/bench_kernels.py [--seconds 3] [--skip-peers] [--skip-cold]

Rows (1 process; BLAS, numba and torch at 1 thread each; peers at their defaults; each
throughput row is its best window of ``--seconds / 6``, the rows of a table taking their
windows in turn for 6 rounds, and the paper rows the best of ``--repeats`` runs, since the
machine's speed moves between phases):

1. the paper's 40 s main run (1 ms ATSMC inner loop, 1,200 QPs) with its breakdown: the
   leader's inner-loop kernel, the followers' kinematics, the MPC's own work and the DAQP
   calls (wall time around each call), compiled and with the kernels off (the numpy
   reference paths); and ``wmrf paper``'s computation (every variant, no figures);
2. the single env ``formation_v0.parallel_env()`` (default: velocity mode with 100 inner
   1 ms ATSMC steps per step; and all robots torque-level) against mpe2 ``simple_spread``
   (N = 3, continuous; ``_v4`` of mpe2 >= 1.2, else ``_v3``: printed);
3. the batched env at B = 1024 (default and torque mode) against VMAS ``navigation``
   (3 agents, CPU);
4. the reference policy in the loop with the 1 ms inner loop, B = 1 and B = 64;
5. cold start: the first-ever compile of the kernels (an empty numba cache) and a warm
   import plus first step (cache filled), each in a fresh process.
"""

from __future__ import annotations

import argparse
import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from contextlib import contextmanager  # noqa: E402

import daqp  # noqa: E402
import numpy as np  # noqa: E402
from bench_batched import _timed  # noqa: E402  (benchmarks/ is on the path of a script)
from bench_envs import _parallel_chunk, interleaved  # noqa: E402

from baselines import paper, scenario  # noqa: E402
from baselines.policy import ReferencePolicy  # noqa: E402
from wmrf_env import _compiled, formation_v0  # noqa: E402
from wmrf_env.vector import FormationVectorEnv  # noqa: E402

TORQUE = dict(leader_action="torque", follower_action="torque", follower_dynamics="torque")


@contextmanager
def kernels(on: bool):
    old = _compiled.ENABLED
    _compiled.ENABLED = on
    try:
        yield
    finally:
        _compiled.ENABLED = old


class _Clock:
    """Accumulates the wall time of wrapped functions."""

    def __init__(self) -> None:
        self.t: dict[str, float] = {}

    def wrap(self, name, fn):
        def timed(*a, **k):
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                self.t[name] = self.t.get(name, 0.0) + time.perf_counter() - t0

        return timed


def paper_rows(repeats: int) -> list[tuple]:
    """The 40 s main run: total and breakdown, best of ``repeats``, kernels on and off."""
    rows = []
    for on in (True, False):
        with kernels(on):
            best = None
            for _ in range(repeats + 1):  # the first run warms the caches
                clock = _Clock()
                orig = (scenario.leader_period, scenario.kinematic_substeps)
                scenario.leader_period = clock.wrap("inner loop", orig[0])
                scenario.kinematic_substeps = clock.wrap("followers", orig[1])
                cfg = scenario.paper_scenario(True)
                ctrl_cls = scenario.ReferenceController
                plan, solve = ctrl_cls.plan, daqp.solve
                ctrl_cls.plan = clock.wrap("MPC", plan)
                daqp.solve = clock.wrap("DAQP", solve)
                try:
                    t0 = time.perf_counter()
                    scenario.simulate(cfg)
                    total = time.perf_counter() - t0
                finally:
                    scenario.leader_period, scenario.kinematic_substeps = orig
                    ctrl_cls.plan, daqp.solve = plan, solve
                daqp_t = clock.t.get("DAQP", 0.0)
                row = (total, clock.t["inner loop"], clock.t["followers"], clock.t["MPC"], daqp_t)
                if best is None or total < best[0]:
                    best = row
            assert best is not None
            rows.append(("compiled kernels" if on else "numpy reference (WMRF_KERNELS=0)", *best))
    return rows


def paper_cli_row() -> float:
    """``wmrf paper``'s computation: every variant with and without compensation."""
    paper.run_all()  # warm
    t0 = time.perf_counter()
    paper.run_all()
    return time.perf_counter() - t0


def _interleaved(steppers: list[tuple[str, object, bool]], seconds: float) -> dict[str, float]:
    """:func:`bench_envs.interleaved` of ``(label, chunk, kernels on)`` rows."""

    def with_kernels(chunk, on):
        def run() -> int:
            with kernels(on):
                return chunk()

        return run

    return interleaved([(label, with_kernels(c, on)) for label, c, on in steppers], seconds)


def single_rows(seconds: float, peers: bool) -> list[tuple]:
    steppers = []
    for label, kw in (("default (velocity mode, 1 ms ATSMC)", {}), ("torque mode", TORQUE)):
        for on in (True, False):
            with kernels(on):
                chunk = _parallel_chunk(formation_v0.parallel_env(**kw))
            tag = "compiled" if on else "numpy"
            steppers.append((f"formation_v0.parallel_env(), {label}, {tag}", chunk, on))
    missing = None
    if peers:
        try:
            import mpe2

            try:
                from mpe2 import simple_spread_v4 as spread

                name = "simple_spread_v4"
            except ImportError:
                from mpe2 import simple_spread_v3 as spread

                name = "simple_spread_v3"
            env = spread.parallel_env(N=3, continuous_actions=True)
            label = f"mpe2 {mpe2.__version__} {name} (N = 3, continuous)"
            steppers.append((label, _parallel_chunk(env), True))
        except ImportError:
            missing = ("mpe2: not installed (pip install mpe2)", np.nan, np.nan)
    rates = _interleaved(steppers, seconds * len(steppers))
    rows = [(label, sps, 3 * sps) for label, sps in rates.items()]
    return rows + ([missing] if missing else [])


def batched_rows(seconds: float, peers: bool, B: int = 1024) -> list[tuple]:
    steppers = []
    for label, kw in (("default (velocity mode, 1 ms ATSMC)", {}), ("torque mode", TORQUE)):
        for on in (True, False):
            with kernels(on):
                env = FormationVectorEnv(B, **kw)
                env.reset(seed=0)
                acts = np.random.default_rng(0).uniform(-1, 1, (16,) + env.action_space.shape)
                k = [0]

                def step(env=env, acts=acts, k=k) -> int:
                    env.step(acts[k[0] % 16])
                    k[0] += 1
                    return B

            tag = "compiled" if on else "numpy"
            steppers.append((f"FormationVectorEnv({B}), {label}, {tag}", step, on))
    missing = None
    if peers:
        try:
            import torch
            import vmas

            torch.set_num_threads(1)
            venv = vmas.make_env(
                "navigation", num_envs=B, device="cpu", continuous_actions=True, n_agents=3, seed=0
            )
            venv.reset()
            vacts = [venv.get_random_action(a) for a in venv.agents]

            def vstep() -> int:
                venv.step(vacts)
                return B

            label = f"VMAS {vmas.__version__} navigation({B}), 3 agents, CPU"
            steppers.append((label, vstep, True))
        except ImportError:
            missing = ("VMAS: not installed (pip install vmas)", np.nan, np.nan)
    rates = _interleaved(steppers, seconds * len(steppers))
    rows = [(label, sps, 3 * sps) for label, sps in rates.items()]
    return rows + ([missing] if missing else [])


def reference_rows(seconds: float) -> list[tuple]:
    rows = []
    for B in (1, 64):
        for on in (True, False):
            with kernels(on):
                env = FormationVectorEnv(B, preset="random")
                env.reset(seed=0)
                pol = ReferencePolicy(env.config, batch=B)
                sps = _timed(
                    lambda env=env, pol=pol: env.step(pol.act_flat(env.full_state())), seconds
                )
            rows.append((f"B = {B}, {'compiled' if on else 'numpy'}", B * sps))
    return rows


_COLD = (
    "import time; t0 = time.perf_counter(); "
    "from wmrf_env.vector import FormationVectorEnv; "
    "from baselines.policy import ReferencePolicy; t1 = time.perf_counter(); "
    "e = FormationVectorEnv(2, preset='random'); e.reset(seed=0); "
    "p = ReferencePolicy(e.config, batch=2); e.step(p.act_flat(e.full_state())); "
    "t2 = time.perf_counter(); print(t1 - t0, t2 - t1)"
)


def cold_rows() -> list[tuple]:
    """Fresh processes: an empty numba cache (first-ever compile), then the warm cache."""
    out = []
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("first-ever run (empty numba cache)", "warm cache"):
            t0 = time.perf_counter()
            r = subprocess.run(
                [sys.executable, "-c", _COLD], env=env, capture_output=True, text=True, check=True
            )
            total = time.perf_counter() - t0
            imp, first = (float(x) for x in r.stdout.split())
            out.append((label, total, imp, first))
    return out


def _peer_table(title: str, peer: str, rows: list[tuple]) -> None:
    """A markdown table of (label, env-steps/s, agent-steps/s) rows with the ratio to the row
    whose label starts with ``peer``."""
    ref = next((r[1] for r in rows if r[0].startswith(peer) and np.isfinite(r[1])), None)
    print(f"{title}\n\n| env | env-steps/s | agent-steps/s | vs {peer} |\n|---|---|---|---|")
    for label, sps, aps in rows:
        ratio = f"{sps / ref:.2f}x" if ref and np.isfinite(sps) else "-"
        print(f"| {label} | {sps:,.0f} | {aps:,.0f} | {ratio} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="wall time per timed row")
    ap.add_argument("--repeats", type=int, default=3, help="paper runs per row (best kept)")
    ap.add_argument("--skip-peers", action="store_true", help="no mpe2 / VMAS rows")
    ap.add_argument("--skip-cold", action="store_true", help="no cold-start rows")
    args = ap.parse_args()
    peers = not args.skip_peers
    import numba

    threads = {v: os.environ.get(v) for v in ("OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS")}
    print(
        f"# Compiled kernels ({platform.machine()}, {os.cpu_count()} cores, python "
        f"{platform.python_version()}, numpy {np.__version__}, numba {numba.__version__}; "
        f"threads: BLAS {threads['OPENBLAS_NUM_THREADS']}, numba {threads['NUMBA_NUM_THREADS']}"
        ", torch 1)\n"
    )
    print("## Paper scenario, one 40 s main run (best of", args.repeats, "runs)\n")
    print("| path | total (s) | inner loop (s) | followers (s) | MPC (s) | of which DAQP calls (s) "
          "| MPC work outside DAQP / DAQP |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for label, total, inner, fol, mpc, dq in paper_rows(args.repeats):
        ratio = (mpc - dq) / dq if dq > 0 else float("nan")
        print(
            f"| {label} | {total:.3f} | {inner:.3f} | {fol:.3f} | {mpc:.3f} | {dq:.3f} "
            f"| {ratio:.2f} |"
        )
    with kernels(True):
        t = paper_cli_row()
    print(f"\n`wmrf paper`'s computation (every variant, with and without compensation, "
          f"{2 * len(paper.VARIANT_NAMES)} runs, no figures): {t:.2f} s\n")  # fmt: skip
    _peer_table("## Single env, random actions", "mpe2", single_rows(args.seconds, peers))
    _peer_table("\n## Batched, B = 1024, random actions", "VMAS", batched_rows(args.seconds, peers))
    print("\n## Reference policy in the loop (MPC every 0.1 s step, env's 1 ms ATSMC)\n")
    print("| B, path | env-steps/s |")
    print("|---|---|")
    for label, sps in reference_rows(args.seconds):
        print(f"| {label} | {sps:,.0f} |")
    if not args.skip_cold:
        print("\n## Cold start (fresh processes)\n")
        print("| case | process wall (s) | imports (s) | first env + reference step (s) |")
        print("|---|---|---|---|")
        for label, total, imp, first in cold_rows():
            print(f"| {label} | {total:.2f} | {imp:.2f} | {first:.2f} |")


if __name__ == "__main__":
    main()
