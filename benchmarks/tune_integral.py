"""Choose the gain of the reference's lateral integral action on validation seeds.

The bench's ``reference_integral`` controller adds a non-learning integral action on the
leader's body-frame lateral error to the paper's reference (``ReferencePolicy(...,
lateral_integral=k)``). Its gain is chosen here, on the ``train`` scenario of ``standard-v1``
with validation seeds (900000-900009, disjoint from the bench's held-out seeds 100000+ and
from ``wmrf eval``'s), by the lowest leader RMSE (IQM) among the gains whose mean control
effort stays within 1.05x the reference's and that fail no more episodes. Prints a table::

    python benchmarks/tune_integral.py
"""

from __future__ import annotations

import argparse

import numpy as np

from wmrf_env.bench.controllers import ControllerSpec
from wmrf_env.bench.metrics import iqm
from wmrf_env.bench.runner import make_cell, run_cell
from wmrf_env.bench.suites import HELD_OUT_SEEDS, get_suite

VAL_SEEDS = tuple(range(900_000, 900_010))
GAINS = (0.0, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="train")
    ap.add_argument("--seconds", type=float, default=40.0)
    args = ap.parse_args()
    assert not set(VAL_SEEDS) & set(HELD_OUT_SEEDS)
    suite = get_suite("standard-v1")
    sc = suite.scenario(args.scenario)
    rows = []
    for k in GAINS:
        spec = ControllerSpec(f"k{k:g}", "reference", {"lateral_integral": k})
        cell = make_cell(suite, sc, spec, VAL_SEEDS, args.seconds)
        res = run_cell(cell)
        if res["status"] != "ok":
            raise SystemExit(f"gain {k}: {res.get('error')}")
        eps = res["episodes"]
        num = lambda key, eps=eps: np.array([np.nan if e[key] is None else e[key] for e in eps])
        fails = sum(bool(e["failed"]) for e in eps)
        # effort over the episodes that ran to the end (a failed one has no effort)
        rows.append((k, float(iqm(num("leader_rmse"))), float(np.nanmean(num("effort"))), fails))
    base = rows[0]
    ok = [r for r in rows if r[2] <= 1.05 * base[2] and r[3] <= base[3]]
    best = min(ok, key=lambda r: r[1])
    print(
        f"scenario {args.scenario}, validation seeds {VAL_SEEDS[0]}-{VAL_SEEDS[-1]}, "
        f"{args.seconds:g} s; effort limit 1.05 x {base[2]:.0f} N^2"
    )
    print("| k_I (rad/s per m s) | leader RMSE IQM (mm) | effort mean (N^2) | failures | |")
    print("|---|---|---|---|---|")
    for k, r, e, f in rows:
        mark = "chosen" if (k, r, e, f) == best else ("" if e <= 1.05 * base[2] else "effort")
        print(f"| {k:g} | {1000 * r:.2f} | {e:.0f} | {f}/{len(VAL_SEEDS)} | {mark} |")


if __name__ == "__main__":
    main()
