"""Time the paper's Section 4 scenario and its MPC solves; prints a markdown table.

    python benchmarks/bench_paper.py [--repeats 3]

Rows: each QP backend (DAQP, the default, and OSQP, the paper's), with the exact
unconstrained-minimiser shortcut on its default ("auto") and off. Columns: wall time of the
40 s closed loop (1 ms ATSMC inner loop, 1,200 QPs), real-time factor, and per-QP wall time
(update + solve through Python) against the solver's own reported time for the same solve
(OSQP ``run_time``; DAQP setup + solve time; for QPs answered by the shortcut, its batched
solve). Single-threaded BLAS is forced so that the numbers are "one core".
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
from baselines.scenario import paper_scenario, simulate  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="runs per row; the fastest is kept")
    args = ap.parse_args()
    rows = []
    for solver in ("daqp", "osqp"):
        for shortcut in ("auto", "off"):
            best = None
            for _ in range(args.repeats):
                cfg = paper_scenario(
                    True, mpc=MPCConfig(solver=solver, unconstrained_shortcut=shortcut)
                )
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
                rows.append((f"{solver}, shortcut {shortcut}", wall, res.config.duration, name, dd))
    print(
        f"# Paper scenario timing ({platform.processor() or platform.machine()}, "
        f"python {platform.python_version()}, numpy {np.__version__}, 1 BLAS thread)\n"
    )
    print(
        "| backend | wall (s) | real-time factor | QP | solves | QP wall mean (us) "
        "| solver time mean (us) | wall / solver | iters mean | iters max |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for label, wall, dur, name, dd in rows:
        print(
            f"| {label} | {wall:.3f} | {dur / wall:.0f}x | {name} "
            f"| {dd['n_solves']} | {1e6 * dd['wall_time_mean_s']:.1f} "
            f"| {1e6 * dd['solve_time_mean_s']:.1f} | {dd['wall_over_solve']:.2f} "
            f"| {dd['iterations_mean']:.1f} | {dd['iterations_max']} |"
        )
    by = {}
    for label, wall, _dur, _name, dd in rows:
        by.setdefault(label, [wall, 0.0])[1] += dd["wall_time_mean_s"] * dd["n_solves"]
    print(
        "\n| backend | closed loop (s) | of which MPC solves (s) | rest: inner loop, condensing, "
        "kinematics (s) |"
    )
    print("|---|---|---|---|")
    for label, (wall, mpc) in by.items():
        print(f"| {label} | {wall:.3f} | {mpc:.3f} | {wall - mpc:.3f} |")


if __name__ == "__main__":
    main()
