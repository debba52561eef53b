"""Learned followers vs their bases on ``wmrf bench`` link scenarios: paired statistics.

``python -m training.follower_report BENCH_DIR --group LABEL=BASE:RUN,RUN,... [--group ...]
--out FOLDER`` reads a bench folder's ``episodes.csv`` (every controller on the same seeds of
each scenario) and writes, for each group (a base controller and the runs trained on it):

* ``compare.md`` / ``compare.json``: per scenario and run, the formation-RMSE IQM over seeds
  (mm; a lost formation counts at the failure floor, as in the bench), the lost formations,
  and the paired difference of IQMs vs the base, ``IQM(run) - IQM(base)``, with a 95 %
  percentile-bootstrap CI that resamples the seeds jointly (each replicate draws seed indices
  once and applies them to both controllers), also relative to the base's IQM;
* ``episodes.csv``: the bench's per-seed rows of these controllers (the numbers behind it);
* ``learning_curves.png`` when ``--runs-dir`` holds the runs' folders (named as the runs):
  validation RMSE vs steps, with each base's zero-residual validation score (``--base-val``).

``--rename BENCH_LABEL=NAME`` names a bench controller (a ``label=path`` label) in the
outputs; groups then use the new names.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from wmrf_env._io import atomic_write_text
from wmrf_env.stats import iqm

#: the per-seed columns kept in the report's episodes.csv (the bench's has every metric)
EPISODE_COLUMNS = (
    "suite",
    "scenario",
    "controller",
    "seed",
    "status",
    "failed",
    "formation_rmse",
    "formation_max",
    "leader_rmse",
    "min_distance",
)


def paired_iqm_difference(
    a: np.ndarray, b: np.ndarray, n_boot: int = 10_000, seed: int = 0
) -> dict[str, Any]:
    """``IQM(a) - IQM(b)`` over paired seeds, with a joint-resampling 95 % bootstrap CI.

    Returns the difference, its CI, and both relative to ``IQM(b)``.
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape or a.ndim != 1 or a.size < 2:
        raise ValueError(f"need two paired samples of >= 2 seeds, got {a.shape} and {b.shape}")
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, a.size, (n_boot, a.size))
    reps = np.asarray(iqm(a[idx], axis=1)) - np.asarray(iqm(b[idx], axis=1))
    lo, hi = (float(x) for x in np.percentile(reps, [2.5, 97.5]))
    d, base = float(iqm(a) - iqm(b)), float(iqm(b))
    return {
        "diff": d,
        "ci95": [lo, hi],
        "relative": d / base,
        "relative_ci95": [lo / base, hi / base],
    }


def read_episodes(bench_dir: Path) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO((bench_dir / "episodes.csv").read_text())))


def compare(rows, groups: dict[str, tuple[str, list[str]]]) -> dict[str, Any]:
    """The paired table of every group (label -> (base, runs)) on every scenario."""
    by: dict[tuple[str, str], dict[int, tuple[float, bool]]] = {}
    for r in rows:
        key = (r["scenario"], r["controller"])
        by.setdefault(key, {})[int(r["seed"])] = (float(r["formation_rmse"]), r["failed"] == "1")
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    out: dict[str, Any] = {}
    for label, (base, runs) in groups.items():
        table: dict[str, Any] = {}
        for sc in scenarios:
            if (sc, base) not in by:
                continue
            seeds = sorted(by[(sc, base)])
            b = np.array([by[(sc, base)][s][0] for s in seeds])
            entry: dict[str, Any] = {
                "seeds": len(seeds),
                base: {"iqm": float(iqm(b)), "lost": sum(by[(sc, base)][s][1] for s in seeds)},
            }
            for run in runs:
                got = by.get((sc, run))
                if got is None or sorted(got) != seeds:
                    raise ValueError(f"{run} on {sc}: not on the same seeds as {base}")
                a = np.array([got[s][0] for s in seeds])
                entry[run] = {
                    "iqm": float(iqm(a)),
                    "lost": sum(got[s][1] for s in seeds),
                    "vs_base": paired_iqm_difference(a, b),
                }
            table[sc] = entry
        out[label] = {"base": base, "runs": runs, "scenarios": table}
    return out


def markdown(result: dict[str, Any]) -> str:
    lines = []
    for label, g in result.items():
        base, runs = g["base"], g["runs"]
        lines += [
            f"## {label}: runs on `{base}`",
            "",
            "Formation RMSE IQM over seeds (mm), lost formations, and the paired difference "
            f"of IQMs vs `{base}` (mm [95 % CI], relative).",
            "",
            "| scenario | " + " | ".join([f"`{base}`", *[f"`{r}`" for r in runs]]) + " |",
            "|---" * (2 + len(runs)) + "|",
        ]
        for sc, e in g["scenarios"].items():
            n = e["seeds"]
            cells = [f"{1000 * e[base]['iqm']:.3g}, {e[base]['lost']}/{n} lost"]
            for r in runs:
                v = e[r]["vs_base"]
                lo, hi = (1000 * x for x in v["ci95"])
                cells.append(
                    f"{1000 * e[r]['iqm']:.3g}, {e[r]['lost']}/{n}; "
                    f"{1000 * v['diff']:+.3g} [{lo:+.3g}, {hi:+.3g}] ({100 * v['relative']:+.0f} %)"
                )
            lines.append(f"| {sc} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def _groups(texts: list[str]) -> dict[str, tuple[str, list[str]]]:
    out = {}
    for t in texts:
        try:
            label, rest = t.split("=", 1)
            base, runs = rest.split(":", 1)
        except ValueError:
            raise ValueError(f"--group must be LABEL=BASE:RUN,RUN,..., got {t!r}") from None
        out[label] = (base, [r for r in runs.split(",") if r])
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m training.follower_report", description=__doc__)
    p.add_argument("bench_dir", type=Path)
    p.add_argument("--group", action="append", required=True, help="LABEL=BASE:RUN,RUN,...")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--runs-dir", type=Path, default=None, help="folder of the runs' folders")
    p.add_argument(
        "--base-val", action="append", default=[], help="LABEL=RMSE_M: a base's validation score"
    )
    p.add_argument(
        "--rename", action="append", default=[], help="BENCH_LABEL=NAME: a controller's name here"
    )
    a = p.parse_args(argv)
    groups = _groups(a.group)
    names = dict(t.split("=", 1) for t in a.rename)
    rows = read_episodes(a.bench_dir)
    for r in rows:
        r["controller"] = names.get(r["controller"], r["controller"])
    result = compare(rows, groups)
    a.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(a.out / "compare.json", json.dumps(result, indent=1))
    atomic_write_text(a.out / "compare.md", markdown(result))
    keep = {c for base, runs in groups.values() for c in [base, *runs]}
    kept = [r for r in rows if r["controller"] in keep]
    buf = io.StringIO()
    cols = [c for c in EPISODE_COLUMNS if c in rows[0]] + sorted(
        c for c in rows[0] if c.startswith("formation_rmse_f")
    )
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    w.writerows(kept)
    atomic_write_text(a.out / "episodes.csv", buf.getvalue())
    if a.runs_dir is not None:
        from training.report import learning_curves

        refs = {}
        for t in a.base_val:
            label, v = t.split("=", 1)
            refs[f"{label}, zero residual"] = float(v)
        dirs = [a.runs_dir / r for _, runs in groups.values() for r in runs]
        learning_curves(
            dirs,
            a.out / "learning_curves.png",
            ylabel="validation formation RMSE (mm)",
            references=refs,
        )
    print(markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
