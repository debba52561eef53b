"""``wmrf eval``: trained runs vs the reference on held-out seeds; JSON, markdown, plot."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from training.config import TrainConfig, load_config
from training.evaluate import Controller, bootstrap_ci, run_episodes, summarize
from wmrf_env._io import atomic_write_text
from wmrf_env._validation import parse_seeds


def paired_ci(a: np.ndarray, b: np.ndarray) -> dict[str, Any]:
    """Relative change of ``a`` vs ``b`` (mean over seeds) with a paired bootstrap CI.

    The per-seed differences ``(a_i - b_i) / mean(b)`` are the bootstrapped sample
    (percentile method, :func:`~wmrf_env.bench.metrics.bootstrap_ci`): seeds stay paired.
    """
    d = (np.asarray(a) - np.asarray(b)) / np.mean(b)
    lo, hi = bootstrap_ci(d)
    return {"mean": float(np.mean(d)), "ci95": [lo, hi]}


def evaluate(
    cfg: TrainConfig,
    runs: list[Controller],
    seeds: list[int],
    seconds: float,
    retune: bool = False,
) -> dict[str, Any]:
    env_cfg = cfg.env_config()
    base = cfg.residual_config()
    ctrls = [
        Controller("reference", base),
        Controller("reference_no_compensation", dataclasses.replace(base, compensation=False)),
    ]
    tuned = None
    if retune:
        from training.retune import retune as do_retune
        from training.retune import retuned_config

        tuned = do_retune(env_cfg, base, cfg.val_seeds, cfg.eval_seconds)
        ctrls.append(Controller("reference_retuned", retuned_config(base, tuned["best"])))
    ctrls += runs
    raw = {c.name: run_episodes(c, env_cfg, seeds, seconds) for c in ctrls}
    sat = raw["reference"]["saturated"]  # physics-limited seeds, by the paper-gain reference
    out: dict[str, Any] = {
        "seeds": seeds,
        "seconds": seconds,
        "saturating_seeds": [s for s, f in zip(seeds, sat) if f],
        "retune": tuned,
        "controllers": {},
    }
    ref = raw["reference"]
    for name, r in raw.items():
        entry = {
            "rmse_non_saturating": summarize(r["rmse"][~sat]),
            "rmse_saturating": summarize(r["rmse"][sat]),
            "effort": summarize(r["effort"]),
            "failures": int(r["failed"].sum()),
            "per_seed": {k: v.tolist() for k, v in r.items()},
        }
        if name != "reference" and (~sat).any():
            entry["rmse_change_vs_reference_non_saturating"] = paired_ci(
                r["rmse"][~sat], ref["rmse"][~sat]
            )
            entry["effort_change_vs_reference"] = paired_ci(r["effort"], ref["effort"])
        out["controllers"][name] = entry
    if "reference_retuned" in raw:
        rt = raw["reference_retuned"]
        for name in [c.name for c in runs]:
            if (~sat).any():
                out["controllers"][name]["rmse_change_vs_retuned_non_saturating"] = paired_ci(
                    raw[name]["rmse"][~sat], rt["rmse"][~sat]
                )
    return out


def markdown(res: dict[str, Any]) -> str:
    f = lambda s: f"{s['mean']:.4f} [{s['ci95'][0]:.4f}, {s['ci95'][1]:.4f}]" if s["n"] else "-"
    lines = [
        f"# Evaluation on {len(res['seeds'])} held-out seeds, {res['seconds']:g} s episodes",
        "",
        f"Saturating seeds (the paper-gain reference hits the actuator limit): "
        f"{len(res['saturating_seeds'])}.",
        "",
        "| controller | leader RMSE (m), non-saturating [95% CI] | RMSE, saturating | "
        "effort (N^2) | change vs reference (non-sat.) | failures |",
        "|---|---|---|---|---|---|",
    ]
    for name, e in res["controllers"].items():
        ch = e.get("rmse_change_vs_reference_non_saturating")
        chs = (
            f"{100 * ch['mean']:+.1f}% [{100 * ch['ci95'][0]:+.1f}, {100 * ch['ci95'][1]:+.1f}]"
            if ch
            else "-"
        )
        lines.append(
            f"| {name} | {f(e['rmse_non_saturating'])} | {f(e['rmse_saturating'])} | "
            f"{e['effort']['mean']:.1f} | {chs} | {e['failures']} |"
        )
    extra = [
        (n, e["rmse_change_vs_retuned_non_saturating"])
        for n, e in res["controllers"].items()
        if "rmse_change_vs_retuned_non_saturating" in e
    ]
    if extra:
        lines += ["", "| run | RMSE change vs retuned reference (non-sat.) [95% CI] |", "|---|---|"]
        for n, ch in extra:
            lines.append(
                f"| {n} | {100 * ch['mean']:+.1f}% "
                f"[{100 * ch['ci95'][0]:+.1f}, {100 * ch['ci95'][1]:+.1f}] |"
            )
    if res.get("retune"):
        b = res["retune"]["best"]
        lines += [
            "",
            f"Retuned reference (validation seeds): Q={b['Q']}, mu={b['mu']}, "
            f"boundary layer={b['boundary_layer']}.",
        ]
    return "\n".join(lines) + "\n"


def plot(res: dict[str, Any], path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    names = list(res["controllers"])
    m = [res["controllers"][n]["rmse_non_saturating"]["mean"] for n in names]
    ci = [res["controllers"][n]["rmse_non_saturating"]["ci95"] for n in names]
    if not np.all(np.isfinite(m)):  # e.g. every seed saturates: nothing to draw
        return
    err = np.array([[mm - c[0] for mm, c in zip(m, ci)], [c[1] - mm for mm, c in zip(m, ci)]])
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.bar(range(len(names)), m, yerr=err, capsize=4, color="C0")
    ax.set_xticks(range(len(names)), names, rotation=20, ha="right", fontsize=8)
    vals = np.asarray(m, dtype=float)
    if np.all(np.isfinite(vals)) and np.all(vals > 0):
        ax.set_yscale("log")  # a diverged controller (5 m) next to ~0.02 m ones
    ax.set_ylabel("leader RMSE (m), non-saturating")
    ax.set_title("held-out seeds, mean and 95% bootstrap CI")
    ax.grid(axis="y", alpha=0.3)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def evaluate_cli(args) -> int:
    from training.train import load_controller

    seeds = parse_seeds(args.seeds)
    runs = [load_controller(r) for r in args.runs] + [load_controller(r) for r in args.pure]
    if args.runs or args.pure:
        first = Path((args.runs or args.pure)[0])
        cfg = load_config(str(first / "config.json"))
        if cfg.mode == "pure" and args.runs:
            cfg = load_config(str(Path(args.runs[0]) / "config.json"))
    else:
        cfg = load_config(args.config)
    val = set(cfg.val_seeds)
    if val & set(seeds):
        raise ValueError(f"held-out seeds overlap the validation seeds: {sorted(val & set(seeds))}")
    res = evaluate(cfg, runs, seeds, args.seconds, retune=args.retune)
    out = Path(args.out)
    atomic_write_text(out / "eval.json", json.dumps(res, indent=2))
    md = markdown(res)
    atomic_write_text(out / "eval.md", md)
    plot(res, out / "eval.png")
    print(md)
    return 0
