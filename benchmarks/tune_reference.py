"""Effort-constrained retunes of the residual-RL comparators (training/retune.py).

    python benchmarks/tune_reference.py [--recipe training/recipes/residual_leader_v1.json]

For each base (the paper's gains on the recipe's ATSMC settings, the same with the
``include_d`` leader MPC, and ``include_d`` with the integral action) it evaluates the grid of
``training.retune.GRID`` on the recipe's validation seeds (full-length episodes) and prints a
table and the chosen gains: the point of least validation RMSE whose effort is at most
1.05x its base's. The frozen comparators of ``training/comparators.py`` hold these gains.
"""

from __future__ import annotations

import argparse
import dataclasses
import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

from baselines.mpc import MPCConfig  # noqa: E402
from training.config import load_config  # noqa: E402
from training.retune import retune  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--recipe", default="training/recipes/residual_leader_v1.json")
    ap.add_argument("--base", default=None, help="one base only: paper, include_d, d_integral")
    args = ap.parse_args()
    cfg = load_config(args.recipe)
    plain = dataclasses.replace(
        cfg.residual,
        lateral_integral=0.0,
        mpc=MPCConfig(),
        atsmc=dataclasses.replace(cfg.residual.atsmc, mu=(300.0, 300.0)),
    )
    bases = {
        "paper": plain,
        "include_d": dataclasses.replace(plain, mpc=MPCConfig(include_d=True)),
        "d_integral": dataclasses.replace(
            plain, mpc=MPCConfig(include_d=True), lateral_integral=2.0
        ),
    }
    if args.base is not None:
        if args.base not in bases:
            raise SystemExit(f"--base must be one of {list(bases)}, got {args.base!r}")
        bases = {args.base: bases[args.base]}
    env = cfg.env_config()
    for name, base in bases.items():
        r = retune(env, base, cfg.val_seeds, cfg.eval_seconds)
        print(f"## {name} base: effort limit {r['effort_limit']:.2f} N^2")
        print("| Q | mu | boundary layer | val RMSE (mm) | effort (N^2) | admissible |")
        print("|---|---|---|---|---|---|")
        for s in r["scores"]:
            print(
                f"| {s['Q']} | {s['mu'][0]:g} | {s['boundary_layer']:g} | "
                f"{1000 * s['val_rmse']:.3f} | {s['val_effort']:.2f} | {s['admissible']} |"
            )
        b = r["best"]
        print(
            f"chosen: Q={b['Q']}, mu={b['mu']}, boundary_layer={b['boundary_layer']}, "
            f"val RMSE {1000 * b['val_rmse']:.3f} mm\n",
            flush=True,
        )


if __name__ == "__main__":
    main()
