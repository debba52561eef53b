"""The ``wmrf`` command line.

``wmrf paper`` reproduces the paper's Section 4; ``wmrf train``, ``wmrf eval`` (residual RL)
and ``wmrf bench`` (the benchmark suite).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from wmrf_env._io import atomic_write_text, jsonable
from wmrf_env._validation import parse_seeds, validate_seeds


def cmd_paper(args: argparse.Namespace) -> int:
    from baselines import paper

    if args.list:
        print("wmrf paper variants (each runs with and without compensation):")
        for v in paper.VARIANTS:
            print(f"  {v.name:<16} {v.description}")
        return 0
    variants = tuple(args.variants.split(",")) if args.variants else paper.VARIANT_NAMES
    if "paper" not in variants:
        variants = ("paper",) + variants
    by_name = {v.name: v for v in paper.VARIANTS}
    unknown = [v for v in variants if v not in by_name]
    if unknown:
        print(
            f"wmrf paper: unknown variant(s) {', '.join(unknown)}; "
            f"valid: {', '.join(paper.VARIANT_NAMES)}",
            file=sys.stderr,
        )
        return 2
    figures = not args.no_figures
    if figures:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            print(
                "wmrf paper: figures need matplotlib: pip install 'wmrf-env[plot]' "
                "(or pass --no-figures)",
                file=sys.stderr,
            )
            return 2
    out = Path(args.out)
    n_runs = 2 * len(variants)
    counter = {"i": 0}
    t_start = time.perf_counter()

    def progress(label: str) -> None:
        counter["i"] += 1
        el = time.perf_counter() - t_start
        print(f"[{counter['i']}/{n_runs}] {label}  ({el:.1f} s)", file=sys.stderr, flush=True)

    runs = paper.run_all(variants, progress=progress)
    metrics = {v: {k: m for k, (_, m) in d.items()} for v, d in runs.items()}
    wall = time.perf_counter() - t_start
    descr = {v: by_name[v].description for v in variants}
    payload = {
        "scenario": "paper Section 4 (conventions of docs/paper-reproduction.md)",
        "wall_time_s": wall,
        "variants": descr,
        "metrics": metrics,
        "claims": {v: paper.claims_table(metrics, v) for v in variants},
    }
    payload = jsonable(payload)
    atomic_write_text(out / "metrics.json", json.dumps(payload, indent=2))
    atomic_write_text(out / "claims.md", paper.claims_markdown(metrics, descr))
    files = [str(out / "metrics.json"), str(out / "claims.md")]
    if figures:
        from baselines.plots import paper_figures

        print("writing figures ...", file=sys.stderr, flush=True)
        kv = runs.get("small_Kv")
        small = None if kv is None else (kv["with"][0], kv["without"][0])
        files += paper_figures(runs["paper"]["with"][0], runs["paper"]["without"][0], out, small)
    if args.json:
        print(json.dumps(payload, indent=2))
        return 0
    rows = paper.claims_table(metrics, "paper")
    print(f"\nwmrf paper: {n_runs} closed-loop runs of 40 s in {wall:.1f} s -> {out}/")
    print(f"\n{'claim':<66} {'holds':>5}")
    for r in rows:
        print(f"{r['claim'][:66]:<66} {'yes' if r['holds'] else 'no':>5}")
        print(f"    measured: {r['measured']}")
    print(f"\nfull table with sensitivity variants: {out / 'claims.md'}")
    print(f"files: {len(files)} written ({', '.join(Path(f).name for f in files[:3])}, ...)")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from training.config import load_config

    try:
        cfg = load_config(args.config, args.set)
    except ValueError as exc:
        print(f"wmrf train: {exc}", file=sys.stderr)
        return 2
    try:
        from training.train import train

        summary = train(cfg, resume=args.resume, force=args.force)
    except (ValueError, ImportError) as exc:
        print(f"wmrf train: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=2))
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from training.sweep import sweep_cli

    if args.workers is not None and args.workers < 1:
        print(f"wmrf sweep: --workers must be >= 1, got {args.workers}", file=sys.stderr)
        return 2
    try:
        return sweep_cli(args)
    except (ValueError, RuntimeError, ImportError) as exc:
        print(f"wmrf sweep: {exc}", file=sys.stderr)
        return 2


def cmd_eval(args: argparse.Namespace) -> int:
    from training.report import evaluate_cli

    try:
        return evaluate_cli(args)
    except (ValueError, ImportError) as exc:
        print(f"wmrf eval: {exc}", file=sys.stderr)
        return 2


def _split(text: str | None, flag: str = "") -> list[str] | None:
    """A comma-separated selection; None when not given; an empty one is refused."""
    if text is None:
        return None
    items = [x.strip() for x in text.split(",") if x.strip()]
    if not items:
        raise ValueError(f"{flag} selects nothing (got {text!r}); leave it out to select all")
    return items


def _bench_list() -> str:
    from wmrf_env.bench.controllers import BUILTIN
    from wmrf_env.bench.suites import LATEST, SUITES, suite_hash

    lines = ["suites (name -> latest version):"]
    lines += [f"  {k} -> {v}" for k, v in LATEST.items()]
    for sid, s in SUITES.items():
        lines.append(f"\n{sid} (sha256 {suite_hash(s)[:16]}): {s.description}")
        for sc in s.scenarios:
            n = len(sc.seeds)
            seeds = f"{n:>3} seed{'s' if n != 1 else ' '}"
            lines.append(f"  {sc.name:<16} {seeds} {sc.seconds:>5.0f} s  {sc.description}")
    lines.append("\ncontrollers (or a training run folder, optionally label=path):")
    lines += [f"  {k:<18} {v.description}" for k, v in BUILTIN.items()]
    return "\n".join(lines)


def cmd_bench(args: argparse.Namespace) -> int:
    from wmrf_env.bench.bench import run_bench
    from wmrf_env.bench.report import summary_screen

    if args.list:
        print(_bench_list())
        return 0
    seeds = None
    if args.seeds:
        try:
            seeds = list(validate_seeds(parse_seeds(args.seeds), "--seeds"))
        except ValueError as exc:
            print(f"wmrf bench: {exc}", file=sys.stderr)
            return 2
    try:
        result = run_bench(
            args.suite,
            _split(args.controllers, "--controllers"),
            _split(args.scenarios, "--scenarios"),
            seeds,
            args.seconds,
            args.out,
            args.backend,
            args.address,
            args.workers,
            plots=not args.no_plots,
            command=" ".join(["wmrf bench", *(sys.argv[2:] if args.argv is None else args.argv)]),
        )
    except (ValueError, RuntimeError, ImportError) as exc:
        print(f"wmrf bench: {exc}", file=sys.stderr)
        return 2
    print()
    print(summary_screen(result))
    for w in result["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    n, wall = len(result["cells"]), result["run_wall_s"]
    print(f"\n{n} cells in {wall:.0f} s -> {result['out']}/summary.md")
    return 0


HELP = {
    "backend": "local: a process pool on this machine; ray: Ray tasks (a local instance, or the "
    "cluster at --address)",
    "variants": "comma-separated sensitivity variants (default: all; --list names them); "
    "'paper' always runs",
    "set": "override a config field (JSON value; dotted keys for nested fields)",
    "resume": "continue from out_dir/checkpoint (losing at most one interval); every setting "
    "must equal the run's config.json",
}


def build_parser() -> argparse.ArgumentParser:
    from wmrf_env import __version__

    p = argparse.ArgumentParser(prog="wmrf", description="wmrf-env command line")
    p.add_argument("--version", action="version", version=f"wmrf-env {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    pp = sub.add_parser(
        "paper",
        help="reproduce the paper's Section 4 (figures, metrics, claims)",
        description="Run the paper's 40 s scenario with and without compensation, and the "
        "sensitivity variants (--list shows them), then write metrics.json, claims.md and "
        "the figures.",
    )
    pp.add_argument("--out", default="results/paper", help="output folder (default results/paper)")
    pp.add_argument("--json", action="store_true", help="print the metrics JSON to stdout")
    pp.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    pp.add_argument("--variants", default="", help=HELP["variants"])
    pp.add_argument("--list", action="store_true", help="list the variants and exit")
    pp.set_defaults(func=cmd_paper)
    pt = sub.add_parser(
        "train",
        help="train a residual (or pure) RL policy for the leader or the followers",
        description="Train one SB3 run from a JSON config (training/recipes/) with --set "
        "overrides; checkpoints, validation history and the final model go to out_dir.",
    )
    pt.add_argument("--config", default=None, help="JSON training config (training.config)")
    pt.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=HELP["set"])
    pt.add_argument("--resume", action="store_true", help=HELP["resume"])
    pt.add_argument(
        "--force", action="store_true", help="overwrite an out_dir that already holds a run"
    )
    pt.set_defaults(func=cmd_train)
    pe = sub.add_parser(
        "eval",
        help="evaluate trained runs against the reference",
        description="Evaluate trained leader runs (or shipped models) and every comparator "
        "on held-out seeds; paired CIs vs the best deployable comparator; writes eval.md, "
        "eval.json and plots to --out.",
    )
    pe.add_argument(
        "--runs",
        nargs="*",
        default=[],
        help="residual training run folders or shipped model names (training.models)",
    )
    pe.add_argument("--pure", nargs="*", default=[], help="pure-RL training run folders")
    pe.add_argument(
        "--seeds",
        default=None,
        help="evaluation seeds, a:b (half-open) or a,b,c (default: the fixed evaluation set "
        "3000000-3000029, disjoint from every training and validation seed, checked)",
    )
    pe.add_argument(
        "--which",
        default="final",
        choices=("final", "best", "checkpoint"),
        help="the model folder of each run that acts (default: final)",
    )
    pe.add_argument(
        "--comparators",
        default=None,
        help="comma-separated comparators (training.comparators; default: all)",
    )
    pe.add_argument("--seconds", type=float, default=40.0, help="episode length (s)")
    pe.add_argument(
        "--config", default=None, help="training config for env/residual setup when no run is given"
    )
    pe.add_argument("--out", default="results/eval", help="output folder (default results/eval)")
    pe.add_argument(
        "--force", action="store_true", help="overwrite an --out that holds an evaluation"
    )
    pe.set_defaults(func=cmd_eval)
    pb = sub.add_parser(
        "bench",
        help="benchmark controllers on a frozen scenario suite (resumable)",
        description="Run controllers (built-ins, training runs, shipped models) on a frozen "
        "suite's scenarios and seeds; cells are cached and resumed; writes summary.md, "
        "results.json, episodes.csv and summary.png.",
    )
    pb.add_argument("--suite", default="standard", help="suite name or id (default: standard)")
    pb.add_argument(
        "--controllers",
        default=None,
        help="comma-separated built-in names and/or training run folders ([label=]path); "
        "default: every built-in",
    )
    pb.add_argument("--scenarios", default=None, help="comma-separated subset of the suite")
    pb.add_argument(
        "--seeds",
        default=None,
        help="override the suite's seeds: a:b (half-open, a..b-1) or a,b,c; not citable",
    )
    pb.add_argument(
        "--seconds", type=float, default=None, help="override the episode length (not citable)"
    )
    pb.add_argument("--out", default=None, help="output folder (default results/bench/<suite>)")
    pb.add_argument("--backend", default="local", choices=("local", "ray"), help=HELP["backend"])
    pb.add_argument("--address", default=None, help="Ray cluster address (default: a local one)")
    pb.add_argument("--workers", type=int, default=None, help="parallel cells (default: all cores)")
    pb.add_argument("--no-plots", action="store_true", help="skip summary.png")
    pb.add_argument("--list", action="store_true", help="list suites, scenarios, controllers")
    pb.set_defaults(func=cmd_bench, argv=None)
    ps = sub.add_parser(
        "sweep",
        help="train recipes x seeds x --grid values, one wmrf train run each (local pool or Ray)",
        description="Train a grid of runs: every recipe x every --grid combination x every "
        "seed, each in its own folder under --out. Finished runs are skipped, interrupted ones "
        "resumed; a per-run table is written to OUT/sweep.md and printed.",
    )
    ps.add_argument("--recipes", required=True, help="comma-separated JSON training configs")
    ps.add_argument(
        "--seeds", default="0:3", help="training seeds, a:b (half-open, a..b-1) or a,b,c"
    )
    ps.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=HELP["set"])
    ps.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2",
        help="sweep a config field over JSON values (one run per combination)",
    )
    ps.add_argument("--out", default="results/sweep", help="folder of the runs' folders")
    ps.add_argument("--backend", default="local", choices=("local", "ray"), help=HELP["backend"])
    ps.add_argument("--address", default=None, help="Ray cluster address (default: a local one)")
    ps.add_argument("--workers", type=int, default=None, help="runs at a time (default: all cores)")
    ps.add_argument(
        "--eval",
        action="store_true",
        help="then evaluate each recipe's runs across seeds as wmrf eval (leader runs)",
    )
    ps.add_argument(
        "--eval-seeds",
        default=None,
        help="evaluation seeds for --eval, a:b or a,b,c (default: the fixed evaluation set)",
    )
    ps.add_argument(
        "--eval-seconds", type=float, default=40.0, help="episode length for --eval (s)"
    )
    ps.set_defaults(func=cmd_sweep)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if argv is not None and args.command == "bench":
        args.argv = list(argv[1:])
    return int(args.func(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
