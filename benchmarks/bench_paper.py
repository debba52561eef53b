"""Time the paper's Section 4 scenario and its MPC solves; prints a markdown table.

    python benchmarks/bench_paper.py [--repeats 3]

Columns: wall time of the 40 s closed loop (1 ms ATSMC inner loop, 1,200 QPs), real-time
factor, the time inside the MPC calls, and per-QP wall time (update + solve through Python)
against OSQP's own reported ``run_time`` for the same solve. Single-threaded BLAS is forced
so that the numbers are "one core".
"""

from __future__ import annotations

import argparse
import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from baselines.scenario import paper_scenario, simulate  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="runs per row; the fastest is kept")
    args = ap.parse_args()
    rows = []
    for comp in (True, False):
        best = None
        for _ in range(args.repeats):
            cfg = paper_scenario(comp)
            t0 = time.perf_counter()
            res = simulate(cfg)
            wall = time.perf_counter() - t0
            if best is None or wall < best[0]:
                best = (wall, res)
        wall, res = best
        d = res.diagnostics
        for name, dd in [("leader", d["leader_mpc"])] + [
            (f"follower {i + 1}", f) for i, f in enumerate(d["follower_mpc"])
        ]:
            rows.append((comp, wall, res.config.duration, name, dd))
    print(
        f"# Paper scenario timing ({platform.processor() or platform.machine()}, "
        f"python {platform.python_version()}, numpy {np.__version__}, 1 BLAS thread)\n"
    )
    print(
        "| compensation | wall (s) | real-time factor | QP | solves | QP wall mean (us) "
        "| OSQP run_time mean (us) | wall / OSQP | iters mean | iters max |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for comp, wall, dur, name, dd in rows:
        print(
            f"| {'with' if comp else 'without'} | {wall:.3f} | {dur / wall:.0f}x | {name} "
            f"| {dd['n_solves']} | {1e6 * dd['wall_time_mean_s']:.1f} "
            f"| {1e6 * dd['solve_time_mean_s']:.1f} | {dd['wall_over_solve']:.2f} "
            f"| {dd['iterations_mean']:.1f} | {dd['iterations_max']} |"
        )
    mpc_time = sum(dd["wall_time_mean_s"] * dd["n_solves"] for c, *_r, dd in rows if c)
    wall_with = rows[0][1]
    print(
        f"\nWith compensation: {mpc_time:.3f} s of {wall_with:.3f} s inside OSQP update+solve; "
        f"the rest ({wall_with - mpc_time:.3f} s) is the 40,000-step ATSMC inner loop, "
        "condensing and the followers' kinematics."
    )


if __name__ == "__main__":
    main()
