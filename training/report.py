"""``wmrf eval``: trained runs vs the reference on held-out seeds; JSON, markdown, plot."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from training.comparators import COMPARATORS
from training.config import TrainConfig, load_config
from training.evaluate import Controller, bootstrap_ci, run_episodes, summarize
from wmrf_env._io import atomic_write_text
from wmrf_env._validation import parse_seeds
from wmrf_env.stats import axis_scale


def paired_ci(a: np.ndarray, b: np.ndarray) -> dict[str, Any]:
    """Relative change of ``a`` vs ``b`` (mean over seeds) with a paired bootstrap CI.

    The per-seed differences ``(a_i - b_i) / mean(b)`` are the bootstrapped sample
    (percentile method, :func:`~wmrf_env.bench.metrics.bootstrap_ci`): seeds stay paired.
    """
    d = (np.asarray(a) - np.asarray(b)) / np.mean(b)
    lo, hi = bootstrap_ci(d)
    return {"mean": float(np.mean(d)), "ci95": [lo, hi]}


EVAL_SEEDS = tuple(range(3_000_000, 3_000_030))  # the fixed evaluation set
EVAL_SECONDS = 40.0


def check_disjoint(seeds, runs: list[Controller], val_seeds=()) -> None:
    """Fail if an evaluation seed is a training or validation seed of any run."""
    used = set(int(s) for s in val_seeds)
    for c in runs:
        used |= set(c.seeds)
    overlap = sorted(used & set(int(s) for s in seeds))
    if overlap:
        raise ValueError(
            f"evaluation seeds overlap training/validation seeds: {overlap[:10]}"
            + (" ..." if len(overlap) > 10 else "")
        )


def evaluate(
    cfg: TrainConfig,
    runs: list[Controller],
    seeds: list[int],
    seconds: float,
    comparators: tuple[str, ...] | None = None,
) -> dict[str, Any]:
    """Every comparator and every run on ``seeds``; paired changes vs the best deployable.

    All seeds count in every headline number; ``saturating_seeds`` (where ``reference``
    reaches the actuator limit inside the evaluated window) are also reported by class.
    """
    check_disjoint(seeds, runs, cfg.val_seeds)
    env_cfg = cfg.env_config()
    base = cfg.residual_config()
    names = comparators or tuple(COMPARATORS)
    ctrls = [
        Controller(n, COMPARATORS[n].residual(base), privileged=COMPARATORS[n].privileged)
        for n in names
    ]
    ctrls += runs
    raw = {c.name: run_episodes(c, env_cfg, seeds, seconds) for c in ctrls}
    ref = raw["reference"] if "reference" in raw else raw[names[0]]
    sat = ref["saturated"]
    deploy = [n for n in names if not COMPARATORS[n].privileged]
    best = min(deploy, key=lambda n: float(np.mean(raw[n]["rmse"])))
    priv = [n for n in names if COMPARATORS[n].privileged]
    out: dict[str, Any] = {
        "seeds": list(seeds),
        "seconds": seconds,
        "saturating_seeds": [s for s, f in zip(seeds, sat) if f],
        "best_deployable": best,
        "best_privileged": (
            min(priv, key=lambda n: float(np.mean(raw[n]["rmse"]))) if priv else None
        ),
        "controllers": {},
    }
    for name, r in raw.items():
        comp = COMPARATORS.get(name)
        entry: dict[str, Any] = {
            "kind": "privileged" if comp and comp.privileged else "comparator" if comp else "run",
            "description": comp.description if comp else name,
            "rmse": summarize(r["rmse"]),
            "rmse_non_saturating": summarize(r["rmse"][~sat]),
            "rmse_saturating": summarize(r["rmse"][sat]),
            "effort": summarize(r["effort"]),
            "failures": int(r["failed"].sum()),
            "per_seed": {k: v.tolist() for k, v in r.items()},
        }
        if name != best:
            entry["rmse_change_vs_best"] = paired_ci(r["rmse"], raw[best]["rmse"])
            entry["effort_ratio_vs_best"] = float(
                np.mean(r["effort"]) / np.mean(raw[best]["effort"])
            )
        if comp is None:
            entry["rmse_change_vs"] = {
                n: paired_ci(r["rmse"], raw[n]["rmse"]) for n in names if n != name
            }
            if priv:
                bound = min(priv, key=lambda n: float(np.mean(raw[n]["rmse"])))
                b, p, x = (float(np.mean(raw[k]["rmse"])) for k in (best, bound, name))
                entry["headroom_captured"] = (b - x) / (b - p) if b != p else None
        out["controllers"][name] = entry
    return out


def markdown(res: dict[str, Any]) -> str:
    mm = lambda s: (
        f"{1000 * s['mean']:.3f} [{1000 * s['ci95'][0]:.3f}, {1000 * s['ci95'][1]:.3f}]"
        if s["n"]
        else "-"
    )
    pct = lambda ch: (
        f"{100 * ch['mean']:+.1f}% [{100 * ch['ci95'][0]:+.1f}, {100 * ch['ci95'][1]:+.1f}]"
    )
    best = res["best_deployable"]
    lines = [
        f"# Evaluation on {len(res['seeds'])} seeds ({res['seeds'][0]}...), "
        f"{res['seconds']:g} s episodes, leader RMSE after 5 s",
        "",
        f"Best deployable comparator: `{best}`. Seeds where `reference` reaches the actuator "
        f"limit after 5 s: {len(res['saturating_seeds'])} (all seeds count in every column; "
        "the last two split them).",
        "",
        "| controller | kind | RMSE (mm), all seeds [95% CI] | change vs best (paired) | "
        "effort (N^2) | effort / best | failures | RMSE non-sat. | RMSE sat. |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, e in res["controllers"].items():
        ch = e.get("rmse_change_vs_best")
        lines.append(
            f"| {name} | {e['kind']} | {mm(e['rmse'])} | {pct(ch) if ch else '-'} | "
            f"{e['effort']['mean']:.2f} | {e.get('effort_ratio_vs_best', 1.0):.3f} | "
            f"{e['failures']} | {mm(e['rmse_non_saturating'])} | {mm(e['rmse_saturating'])} |"
        )
    runs = [(n, e) for n, e in res["controllers"].items() if e["kind"] == "run"]
    if runs:
        comps = list(runs[0][1]["rmse_change_vs"])
        lines += [
            "",
            "Paired RMSE change of each run vs each comparator [95% CI]:",
            "",
            "| run | " + " | ".join(comps) + " | headroom captured |",
            "|---|" + "---|" * (len(comps) + 1),
        ]
        for n, e in runs:
            hc = e.get("headroom_captured")
            lines.append(
                f"| {n} | "
                + " | ".join(pct(e["rmse_change_vs"][c]) for c in comps)
                + f" | {'-' if hc is None else f'{100 * hc:.0f}%'} |"
            )
    return "\n".join(lines) + "\n"


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt


def plot(res: dict[str, Any], path: Path) -> None:
    """Mean leader RMSE (mm) over all seeds, dot and 95 % CI whisker, per controller.

    A linear axis from zero, or a log axis (said on the axis) where the means span more
    than 20x.
    """
    plt = _pyplot()
    if plt is None:
        return
    names = list(res["controllers"])
    m = np.array([1000 * res["controllers"][n]["rmse"]["mean"] for n in names])
    ci = np.array([[1000 * c for c in res["controllers"][n]["rmse"]["ci95"]] for n in names])
    if not np.all(np.isfinite(m)) or np.any(m <= 0):
        return
    colors = {"comparator": "C0", "privileged": "C7", "run": "C2"}
    kinds = [res["controllers"][n]["kind"] for n in names]
    fig, ax = plt.subplots(figsize=(8, 3.8))
    for i, (mean, (lo, hi), kind) in enumerate(zip(m, ci, kinds)):
        ax.errorbar(
            [i], [mean], yerr=[[max(mean - lo, 0.0)], [max(hi - mean, 0.0)]],
            fmt="o", ms=6, capsize=4, color=colors[kind],
        )  # fmt: skip
    ax.set_xticks(range(len(names)), names, rotation=25, ha="right", fontsize=8)
    if axis_scale(np.concatenate([m, ci.ravel()])) == "log":
        ax.set_yscale("log")
        ax.set_ylabel("leader RMSE after 5 s (mm, log axis)")
    else:
        ax.set_ylim(bottom=0)
        ax.set_ylabel("leader RMSE after 5 s (mm)")
    ax.set_title(
        f"{len(res['seeds'])} evaluation seeds: mean and 95% CI "
        "(blue: comparators, grey: privileged, green: trained runs)",
        fontsize=9,
    )
    ax.grid(axis="y", which="both", alpha=0.3)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def _plain_ticks():
    from matplotlib.ticker import FuncFormatter

    return FuncFormatter(lambda v, _: f"{v:g}")


def learning_curves(
    run_dirs: list[Path],
    path: Path,
    reference: float | None = None,
    ylabel: str = "validation leader RMSE (mm)",
    references: dict[str, float] | None = None,
) -> bool:
    """Validation RMSE vs env steps per run (``summary.json`` or the checkpoint's history).

    ``reference`` (m) draws the zero-residual base as a dashed line; ``references`` draws one
    labelled dashed line per base.
    """
    plt = _pyplot()
    if plt is None:
        return False
    fig, ax = plt.subplots(figsize=(7, 3.5))
    drawn = False
    for run in run_dirs:
        hist = None
        for f in (run / "summary.json", run / "checkpoint" / "state.json"):
            if f.is_file():
                hist = json.loads(f.read_text()).get("history")
                break
        if not hist:
            continue
        steps = [h["step"] for h in hist]
        ax.plot(steps, [1000 * h["val_rmse"] for h in hist], marker=".", label=run.name)
        drawn = True
    if not drawn:
        plt.close(fig)
        return False
    if reference is not None:
        ax.axhline(1000 * reference, color="k", ls="--", lw=1, label="base, zero residual")
    for (label, value), ls in zip((references or {}).items(), ("--", ":", "-.")):
        ax.axhline(1000 * value, color="k", ls=ls, lw=1, label=label)
    lo, hi = ax.get_ylim()
    vals = [v for line in ax.get_lines() for v in line.get_ydata() if v > 0]
    if vals and max(vals) / min(vals) > 20:  # spans over a decade: log scale, labelled in mm
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(_plain_ticks())
    ax.set_xlabel("env steps")
    ax.set_ylabel(ylabel)
    ax.set_title("learning curves: validation seeds, full-length episodes", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside the data
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return True


def evaluate_cli(args) -> int:
    from training.train import load_controller

    if (Path(args.out) / "eval.json").exists() and not getattr(args, "force", False):
        raise ValueError(
            f"--out {args.out} already holds an evaluation (eval.json); --force overwrites it, "
            "or choose another --out"
        )
    seeds = parse_seeds(args.seeds) if args.seeds else list(EVAL_SEEDS)
    from training import models

    resolve = lambda r: (
        str(models.path(r)) if r in models.available() and not Path(r).exists() else r
    )
    args.runs = [resolve(r) for r in args.runs]
    args.pure = [resolve(r) for r in args.pure]
    paths = list(args.runs) + list(args.pure)
    runs = [load_controller(r, args.which) for r in paths]
    if paths:
        first = Path(args.runs[0] if args.runs else args.pure[0])
        cfg = load_config(str(first / "config.json"))
    else:
        cfg = load_config(args.config)
    comps = None
    if args.comparators:
        comps = tuple(c.strip() for c in args.comparators.split(",") if c.strip())
        unknown = [c for c in comps if c not in COMPARATORS]
        if unknown:
            raise ValueError(f"unknown comparators {unknown}; choose from {list(COMPARATORS)}")
    res = evaluate(cfg, runs, seeds, args.seconds, comparators=comps)
    out = Path(args.out)
    atomic_write_text(out / "eval.json", json.dumps(res, indent=2))
    md = markdown(res)
    atomic_write_text(out / "eval.md", md)
    plot(res, out / "eval.png")
    if paths:
        learning_curves([Path(p) for p in paths], out / "learning_curves.png")
    print(md)
    print(f"{len(seeds)} seeds x {args.seconds:g} s -> {out}/eval.md (eval.json, eval.png)")
    return 0
