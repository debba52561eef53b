"""Wall time of a ``wmrf bench`` suite on each backend, side by side in one run.

    pip install -e ".[ray]"
    python benchmarks/bench_suite.py [--suite standard] [--workers 2] [--skip-ray]

Runs the suite's built-in controllers from scratch (fresh temporary output folders) with
the in-process runner (1 worker), the local process pool and a local Ray instance, checks
that every backend gives the same per-episode numbers (QP times excepted), and prints a
table: wall time, cells per minute, simulated robot-seconds per wall second.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time

from wmrf_env.bench import run_bench
from wmrf_env.bench.report import strip_timing


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default="standard")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--skip-serial", action="store_true", help="skip the 1-worker run")
    ap.add_argument("--skip-ray", action="store_true")
    args = ap.parse_args()
    runs = [] if args.skip_serial else [("in-process (1 worker)", "local", 1)]
    runs.append((f"local pool ({args.workers} workers)", "local", args.workers))
    if not args.skip_ray:
        runs.append((f"Ray, local instance ({args.workers} CPUs)", "ray", args.workers))
    rows, ref = [], None
    for label, backend, workers in runs:
        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            r = run_bench(
                args.suite, out=out, backend=backend, workers=workers, progress=False, plots=False
            )
            wall = time.perf_counter() - t0
        cells = [strip_timing(c) for c in r["cells"]]
        same = "-" if ref is None else ("yes" if cells == ref else "NO")
        ref = ref or cells
        sim = sum(
            c["seconds"] * len(c["episodes"]) * (1 + (c["meta"] or {}).get("n_followers", 0))
            for c in r["cells"]
        )
        rows.append((label, len(r["cells"]), wall, 60 * len(r["cells"]) / wall, sim / wall, same))
    print(
        f"\n{r['suite']} ({r['suite_hash'][:12]}), {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores, Python {platform.python_version()}\n"
    )
    print("| backend | cells | wall (s) | cells/min | robot-s simulated / s | same numbers |")
    print("|---|---|---|---|---|---|")
    for label, n, wall, cpm, rate, same in rows:
        print(f"| {label} | {n} | {wall:.1f} | {cpm:.1f} | {rate:.0f} | {same} |")


if __name__ == "__main__":
    main()
