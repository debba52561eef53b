"""``wmrf sweep``: a grid of recipes x seeds x ``--set`` overrides, one ``wmrf train`` run each.

Every run gets its own folder under ``--out``, named from the recipe, the grid values and the
seed (``<recipe>[__key=value...]_s<seed>``). The runs go to the backends of ``wmrf bench``
(:mod:`wmrf_env._jobs`): a local process pool (default: one run per core, each with one
torch and BLAS thread) or Ray (one task per run, ``num_cpus=1``).

Resumable and idempotent: a finished run (``summary.json`` and ``final/model.zip``) is
skipped; an interrupted one resumes from its checkpoint (``wmrf train --resume``); a run that
fails is reported and the sweep goes on. ``sweep.json`` / ``sweep.md`` (per run: status,
steps, wall time, final validation RMSE) are written atomically after every finished run and
printed at the end. Every grid is checked before anything starts: each run's config is
built (and validated) first, naming the key that is wrong. With ``--eval`` every group of
runs (a recipe and grid combination, all its seeds) is then evaluated as ``wmrf eval`` does
(the fixed held-out set by default; leader runs).
"""

from __future__ import annotations

import itertools
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from training.config import load_config
from wmrf_env._io import atomic_write_text
from wmrf_env._validation import parse_seeds


@dataclass(frozen=True)
class Job:
    """One training run of a sweep."""

    name: str
    recipe: str | None
    sets: tuple[str, ...]  # every override, out_dir and seed included
    out_dir: str


def parse_grid(items: list[str]) -> dict[str, list[Any]]:
    """``key=v1,v2,...`` (JSON values; a bracketed list is one value) -> ``{key: values}``."""
    grid: dict[str, list[Any]] = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--grid must be key=value,value,..., got {item!r}")
        key, raw = item.split("=", 1)
        key = key.strip()
        if not key:
            raise ValueError(f"--grid needs a key, got {item!r}")
        if key in ("seed", "out_dir"):
            raise ValueError(f"--grid {key}: set by the sweep itself (use --seeds / --out)")
        try:
            values = json.loads(f"[{raw}]")
        except json.JSONDecodeError:
            values = [v.strip() for v in raw.split(",")]
        if not values:
            raise ValueError(f"--grid {key}: no values")
        if key in grid:
            raise ValueError(f"--grid {key} given twice")
        grid[key] = values
    return grid


def _tag(value: Any) -> str:
    text = json.dumps(value, separators=(",", ":")) if not isinstance(value, str) else value
    return "".join(c if c.isalnum() or c in "._-" else "-" for c in text)[:40]


def plan(
    recipes: list[str | None],
    seeds: list[int],
    sets: list[str] | None = None,
    grid: dict[str, list[Any]] | None = None,
    out: str | Path = "results/sweep",
) -> list[Job]:
    """Every run of the sweep, each config built and validated (bad input fails here)."""
    if not recipes:
        raise ValueError("a sweep needs at least one recipe (--recipes)")
    if not seeds:
        raise ValueError("a sweep needs at least one seed (--seeds)")
    grid = grid or {}
    keys = list(grid)
    jobs: list[Job] = []
    for recipe in recipes:
        stem = Path(recipe).stem if recipe else "default"
        for combo in itertools.product(*(grid[k] for k in keys)):
            label = "".join(f"__{k}={_tag(v)}" for k, v in zip(keys, combo))
            for seed in seeds:
                name = f"{stem}{label}_s{seed}"
                run_dir = str(Path(out) / name)
                over = [*(sets or [])]
                over += [f"{k}={json.dumps(v)}" for k, v in zip(keys, combo)]
                over += [f"seed={int(seed)}", f"out_dir={json.dumps(run_dir)}"]
                try:
                    load_config(recipe, over)
                except (ValueError, TypeError) as exc:
                    raise ValueError(f"run {name}: {exc}") from None
                jobs.append(Job(name, recipe, tuple(over), run_dir))
    names = [j.name for j in jobs]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise ValueError(f"runs with the same folder name: {dup} (recipes with the same name?)")
    return jobs


def _finished(run_dir: Path) -> dict | None:
    f = run_dir / "summary.json"
    if f.is_file() and (run_dir / "final" / "model.zip").is_file():
        try:
            s = json.loads(f.read_text())
        except ValueError:
            return None
        return s if isinstance(s, dict) else None
    return None


def _row(job: Job, status: str, summary: dict | None, wall: float, error: str = "") -> dict:
    hist = (summary or {}).get("history") or []
    return {
        "name": job.name,
        "out_dir": job.out_dir,
        "status": status,
        "steps": (summary or {}).get("num_timesteps"),
        "wall_s": round(wall, 1),
        "final_val_rmse": hist[-1]["val_rmse"] if hist else None,
        "error": error,
    }


def run_job(job: Job) -> dict:
    """Train one run (resuming its checkpoint, if any); never raises."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    t0 = time.perf_counter()
    run_dir = Path(job.out_dir)
    done = _finished(run_dir)
    if done is not None:
        return _row(job, "done before", done, 0.0)
    try:
        from training.train import train

        cfg = load_config(job.recipe, list(job.sets))
        resume = (run_dir / "checkpoint" / "state.json").is_file()
        summary = train(cfg, resume=resume, log=lambda *a: None)
        return _row(job, "resumed" if resume else "trained", summary, time.perf_counter() - t0)
    except Exception as exc:  # noqa: BLE001 - a failed run is reported, the sweep goes on
        msg = f"{type(exc).__name__}: {exc}".splitlines()[0][:300]
        return _row(job, "failed", None, time.perf_counter() - t0, msg)


def _failed(job: Job, message: str) -> dict:
    return _row(job, "failed", None, 0.0, message)


def markdown(rows: list[dict]) -> str:
    lines = [
        "| run | status | steps | wall (s) | final validation RMSE (mm) |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        v = r["final_val_rmse"]
        val = "" if v is None else f"{1000 * v:.4g}"
        status = r["status"] + (f": {r['error']}" if r["error"] else "")
        steps = "" if r["steps"] is None else f"{r['steps']:,}"
        lines.append(f"| {r['name']} | {status} | {steps} | {r['wall_s']:.0f} | {val} |")
    return "\n".join(lines) + "\n"


def run_sweep(
    jobs: list[Job],
    out: str | Path,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    stream=None,
) -> list[dict]:
    """Run ``jobs``; returns one row per run (in plan order), also in ``out/sweep.json``."""
    from wmrf_env._jobs import BACKENDS, run_local, run_ray

    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    stream = stream if stream is not None else sys.stderr
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, dict] = {}
    t0 = time.perf_counter()

    def write() -> None:
        ordered = [rows[j.name] for j in jobs if j.name in rows]
        atomic_write_text(out / "sweep.json", json.dumps({"runs": ordered}, indent=1))
        atomic_write_text(out / "sweep.md", markdown(ordered))

    def on_result(row: dict) -> None:
        rows[row["name"]] = row
        write()
        val = row["final_val_rmse"]
        tail = f", final val {1000 * val:.4g} mm" if val is not None else ""
        tail += f" ({row['error']})" if row["error"] else ""
        stream.write(
            f"[{len(rows)}/{len(jobs)}] {row['name']}: {row['status']} in {row['wall_s']:.0f} s"
            f"{tail} ({time.perf_counter() - t0:.0f} s elapsed)\n"
        )

    nw = workers or os.cpu_count() or 1
    stream.write(f"wmrf sweep: {len(jobs)} runs on {backend} with {nw} worker(s) -> {out}\n")
    if backend == "ray":
        run_ray(jobs, workers, on_result, address, fn=run_job, fail=_failed)
    else:
        run_local(jobs, nw, on_result, fn=run_job, fail=_failed)
    write()
    return [rows[j.name] for j in jobs]


def evaluate_groups(
    jobs: list[Job], rows: list[dict], out: str | Path, seeds: list[int], seconds: float
) -> list[Path]:
    """``wmrf eval`` of each recipe-and-grid group's finished runs (all its seeds together).

    Writes ``<out>/<group>_eval/eval.md`` and ``eval.json`` (every comparator, paired CIs vs
    the best deployable one, as ``wmrf eval``); returns those folders.
    """
    from training.report import evaluate
    from training.report import markdown as eval_markdown
    from training.train import load_controller

    groups: dict[str, list[Job]] = {}
    for j, r in zip(jobs, rows):
        if r["status"] != "failed":
            groups.setdefault(j.name.rsplit("_s", 1)[0], []).append(j)
    written = []
    for name, members in groups.items():
        cfg = load_config(members[0].recipe, list(members[0].sets))
        runs = [load_controller(j.out_dir) for j in members]
        res = evaluate(cfg, runs, seeds, seconds)
        folder = Path(out) / f"{name}_eval"
        atomic_write_text(folder / "eval.json", json.dumps(res, indent=2))
        atomic_write_text(folder / "eval.md", eval_markdown(res))
        written.append(folder)
    return written


def sweep_cli(args) -> int:
    recipes = [r.strip() for r in args.recipes.split(",") if r.strip()] if args.recipes else []
    seeds = [int(s) for s in parse_seeds(args.seeds)]
    jobs = plan(recipes, seeds, args.set, parse_grid(args.grid), args.out)
    eval_seeds: list[int] = []
    if args.eval:
        from training.report import EVAL_SEEDS

        followers = [j.name for j in jobs if load_config(j.recipe, list(j.sets)).agent != "leader"]
        if followers:
            raise ValueError(
                f"--eval evaluates leader runs (wmrf eval); {followers[0]} trains followers: "
                "evaluate them with wmrf bench (docs/residual-rl.md)"
            )
        eval_seeds = parse_seeds(args.eval_seeds) if args.eval_seeds else list(EVAL_SEEDS)
    rows = run_sweep(jobs, args.out, args.backend, args.workers, args.address)
    print(markdown(rows))
    print(f"-> {Path(args.out) / 'sweep.md'}")
    if args.eval:
        for folder in evaluate_groups(jobs, rows, args.out, eval_seeds, args.eval_seconds):
            print((folder / "eval.md").read_text())
            print(f"-> {folder / 'eval.md'}")
    return 1 if any(r["status"] == "failed" for r in rows) else 0
