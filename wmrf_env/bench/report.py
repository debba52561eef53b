"""Aggregates, tables and plots of a benchmark run (JSON, CSV, markdown, PNG)."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence

import numpy as np

from wmrf_env.bench.metrics import SCALARS, TIMING, aggregate
from wmrf_env.stats import axis_scale

OVERALL = "held_out"  # pseudo-scenario: all held-out scenarios pooled (stratified)
POOLED_METRICS = ("leader_rmse", "formation_rmse", "effort", "failed")
MIN_SEEDS = 5


def _values(cell: dict, metric: str) -> np.ndarray:
    return np.array(
        [np.nan if e.get(metric) is None else float(e[metric]) for e in cell["episodes"]]
    )


def aggregates(cells: Sequence[dict], suite, n_boot: int = 2000) -> tuple[list[dict], list[str]]:
    """Per (controller, scenario, metric) statistics, plus pooled held-out rows; warnings."""
    rows, warnings = [], []
    by_ctrl: dict[str, dict[str, dict]] = {}
    for c in cells:
        by_ctrl.setdefault(c["controller"], {})[c["scenario"]] = c
    held = {s.name for s in suite.scenarios if s.held_out}
    det = {s.name for s in suite.scenarios if s.deterministic}
    for ctrl, per in by_ctrl.items():
        for scen, c in per.items():
            n = len(c["episodes"])
            warn = None
            if n < MIN_SEEDS and scen not in det:
                warn = f"only {n} seeds (< {MIN_SEEDS}): CIs are unreliable"
                msg = f"scenario {scen}: {warn}"
                if msg not in warnings:
                    warnings.append(msg)
            for metric in SCALARS:
                agg = aggregate([_values(c, metric)], n_boot=n_boot)
                rows.append(
                    dict(
                        controller=ctrl, scenario=scen, metric=metric, seeds=n, warning=warn, **agg
                    )
                )
        pooled = [per[s] for s in per if s in held]
        if len(pooled) > 1:
            for metric in POOLED_METRICS:
                agg = aggregate([_values(c, metric) for c in pooled], n_boot=n_boot)
                rows.append(
                    dict(
                        controller=ctrl,
                        scenario=OVERALL,
                        metric=metric,
                        seeds=sum(len(c["episodes"]) for c in pooled),
                        warning=None,
                        **agg,
                    )
                )
    return rows, warnings


# -- CSV ---------------------------------------------------------------------------------------
def _num(x) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return ""
    if isinstance(x, bool):
        return str(int(x))
    return repr(x) if isinstance(x, float) else str(x)


def episodes_csv(cells: Sequence[dict]) -> str:
    nmax = max(
        (len(e.get("formation_rmse_per") or []) for c in cells for e in c["episodes"]), default=0
    )
    cols = ["suite", "scenario", "controller", "seed", "status", *SCALARS]
    cols += [f"formation_rmse_f{i}" for i in range(nmax)]
    cols += [f"formation_max_f{i}" for i in range(nmax)]
    cols += ["steps", "failure_reason"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for c in cells:
        for e in c["episodes"]:
            fr = list(e.get("formation_rmse_per") or [])
            fm = list(e.get("formation_max_per") or [])
            row = [c["suite"], c["scenario"], c["controller"], e["seed"], c["status"]]
            row += [_num(e.get(k)) for k in SCALARS]
            row += [_num(fr[i]) if i < len(fr) else "" for i in range(nmax)]
            row += [_num(fm[i]) if i < len(fm) else "" for i in range(nmax)]
            row += [e.get("steps", ""), e.get("failure_reason", "")]
            w.writerow(row)
    return buf.getvalue()


def summary_csv(rows: Sequence[dict]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(
        [
            "controller",
            "scenario",
            "metric",
            "n",
            "mean",
            "mean_lo",
            "mean_hi",
            "iqm",
            "iqm_lo",
            "iqm_hi",
            "warning",
        ]
    )
    for r in rows:
        w.writerow(
            [
                r["controller"],
                r["scenario"],
                r["metric"],
                r["n"],
                _num(r["mean"]),
                _num(r["mean_ci95"][0]),
                _num(r["mean_ci95"][1]),
                _num(r["iqm"]),
                _num(r["iqm_ci95"][0]),
                _num(r["iqm_ci95"][1]),
                r["warning"] or "",
            ]
        )
    return buf.getvalue()


# -- markdown ----------------------------------------------------------------------------------
def _fmt(x: float, scale: float = 1.0, digits: int = 3) -> str:
    if x is None or not math.isfinite(x):
        return "-"
    v = x * scale
    if v != 0 and (abs(v) >= 1e4 or abs(v) < 10 ** -(digits - 1)):
        return f"{v:.2e}"
    return f"{v:.{digits}g}" if abs(v) < 1000 else f"{v:.0f}"


def _cell(r: dict | None, scale: float = 1.0, ci: bool = True) -> str:
    if r is None or r["n"] == 0:
        return "-"
    s = _fmt(r["iqm"], scale)
    if ci:
        s += f" [{_fmt(r['iqm_ci95'][0], scale)}, {_fmt(r['iqm_ci95'][1], scale)}]"
    return s


TABLE = (  # (metric, header, scale, statistic)
    ("leader_rmse", "leader RMSE (mm)", 1e3, "iqm"),
    ("leader_max", "leader max (mm)", 1e3, "iqm"),
    ("settling_time", "settling (s)", 1.0, "iqm"),
    ("formation_rmse", "formation RMSE (mm)", 1e3, "iqm"),
    ("formation_max", "formation max (mm)", 1e3, "iqm"),
    ("effort", "effort (N²)", 1.0, "iqm"),
    ("chattering", "chattering (N)", 1.0, "iqm"),
    ("estimate_rmse", "estimate RMSE (N)", 1.0, "iqm"),
    ("constraint_violation", "violations (%)", 100.0, "mean"),
    ("saturation", "saturated (%)", 100.0, "mean"),
    ("min_distance", "min distance (m)", 1.0, "min"),
    ("qp_time_p50", "QP p50 / p95 / max (µs)", 1.0, "qp"),
    ("fallbacks", "fallbacks", 1.0, "sum"),
    ("failed", "failures", 1.0, "count"),
)


def is_privileged(cell: dict) -> bool:
    """Whether the cell's controller reads privileged (not deployable) simulator values."""
    opts = (cell.get("controller_spec") or {}).get("options")
    return bool(isinstance(opts, dict) and opts.get("privileged"))


def headroom(result: dict) -> list[dict]:
    """Per scenario: ``reference`` -> best deployable -> best privileged leader RMSE (IQM).

    The best of a group is its controller with the fewest failed episodes in the scenario,
    then the lowest leader-RMSE IQM. Empty unless the run has ``reference`` and at least one
    privileged controller. ``captured`` is what the best deployable gained of the whole gain
    ``reference -> privileged``; ``left`` is the privileged bound's change vs the best
    deployable (negative: headroom a deployable controller has not reached).
    """
    idx = {(r["controller"], r["scenario"], r["metric"]): r for r in result["aggregates"]}
    cells = {(c["controller"], c["scenario"]): c for c in result["cells"]}
    out: list[dict] = []
    if "reference" not in result["controllers"]:
        return out
    for s in result["scenarios"]:
        group: dict[bool, list[tuple[int, float, str]]] = {False: [], True: []}
        for c in result["controllers"]:
            cell, r = cells.get((c, s)), idx.get((c, s, "leader_rmse"))
            if cell is None or r is None or not r["n"]:
                continue
            k = sum(bool(e["failed"]) for e in cell["episodes"])
            group[is_privileged(cell)].append((k, float(r["iqm"]), c))
        ref = idx.get(("reference", s, "leader_rmse"))
        if ref is None or not group[True] or not group[False]:
            continue
        k_d, best_d, name_d = min(group[False])
        k_p, best_p, name_p = min(group[True])
        r0 = float(ref["iqm"])
        out.append(
            dict(
                scenario=s,
                reference=r0,
                best_deployable=name_d,
                deployable=best_d,
                deployable_failures=k_d,
                best_privileged=name_p,
                privileged=best_p,
                privileged_failures=k_p,
                captured=(r0 - best_d) / (r0 - best_p) if r0 != best_p else float("nan"),
                left=(best_p - best_d) / best_d if best_d else float("nan"),
            )
        )
    return out


def _headroom_lines(result: dict) -> list[str]:
    rows = headroom(result)
    if not rows:
        return []
    lines = [
        "## Leader headroom (leader RMSE IQM, mm)",
        "",
        "reference -> best deployable -> best privileged (not deployable: reads the "
        "simulator's true values) per scenario; the best of a group has the fewest failures, "
        "then the lowest IQM. Captured: the share of the gain reference -> privileged that "
        "the best deployable reaches.",
        "",
        "| scenario | reference | best deployable | best privileged | privileged vs "
        "deployable | captured |",
        "|---|---|---|---|---|---|",
    ]
    for h in rows:
        fd = f", {h['deployable_failures']} failed" if h["deployable_failures"] else ""
        fp = f", {h['privileged_failures']} failed" if h["privileged_failures"] else ""
        cap = h["captured"]
        lines.append(
            f"| {h['scenario']} | {_fmt(h['reference'], 1e3)} | "
            f"{_fmt(h['deployable'], 1e3)} ({h['best_deployable']}{fd}) | "
            f"{_fmt(h['privileged'], 1e3)} ({h['best_privileged']}{fp}) | "
            f"{100 * h['left']:+.1f} % | "
            + (f"{100 * cap:.0f} %" if math.isfinite(cap) else "-")
            + " |"
        )
    return lines + [""]


def markdown(result: dict) -> str:
    rows = result["aggregates"]
    idx = {(r["controller"], r["scenario"], r["metric"]): r for r in rows}
    ctrls = result["controllers"]
    scen = result["scenarios"]
    cells = {(c["controller"], c["scenario"]): c for c in result["cells"]}
    held = [s["name"] for s in result["scenario_defs"] if s["held_out"] and s["name"] in scen]
    cols = scen + ([OVERALL] if len(held) > 1 else [])
    lines = [
        f"# wmrf bench: {result['suite']}",
        "",
        f"Suite `{result['suite']}` (sha256 `{result['suite_hash'][:16]}`), wmrf-env "
        f"{result['package_version']}"
        + ("" if result["frozen_seeds"] else ", **custom seeds/length: not the frozen suite**")
        + ".",
        f"Command: `{result['command']}`",
        "",
        "Values: interquartile mean (IQM) over seeds [95 % bootstrap CI] (violations, "
        "saturation: mean; min distance: minimum; QP times: IQM of the per-episode "
        "percentiles); `held_out`: all "
        "held-out scenarios pooled, CI stratified by scenario. † fewer than 5 seeds. "
        "Definitions: docs/benchmark.md.",
        "",
    ]
    for metric, title, scale in (
        ("leader_rmse", "Leader tracking RMSE (mm)", 1e3),
        ("formation_rmse", "Formation RMSE (mm, mean over followers)", 1e3),
    ):
        warned = {r["scenario"] for r in rows if r.get("warning")}
        heads = [c + (" †" if c in warned else "") for c in cols]
        lines += [
            f"## {title}",
            "",
            "| controller | " + " | ".join(heads) + " |",
            "|---" * (len(cols) + 1) + "|",
        ]
        for c in ctrls:
            vals = [_cell(idx.get((c, s, metric)), scale, ci=False) for s in cols]
            lines.append(f"| {c} | " + " | ".join(vals) + " |")
        lines.append("")
    lines += _headroom_lines(result)
    pooled = len(held) > 1
    lines += [
        "## Failures (diverged or raised / episodes)",
        "",
        "| controller | "
        + " | ".join(scen)
        + (f" | {OVERALL} (rate [CI])" if pooled else "")
        + " |",
        "|---" * (len(scen) + 1 + pooled) + "|",
    ]
    for c in ctrls:
        vals = []
        for s in scen:
            cell = cells.get((c, s))
            if cell is None:
                vals.append("-")
                continue
            k = sum(bool(e["failed"]) for e in cell["episodes"])
            err = " (error)" if cell["status"] == "error" else ""
            vals.append(f"{k}/{len(cell['episodes'])}{err}")
        r = idx.get((c, OVERALL, "failed"))
        if pooled:
            vals.append(
                f"{100 * r['mean']:.1f} % [{100 * r['mean_ci95'][0]:.1f}, "
                f"{100 * r['mean_ci95'][1]:.1f}]"
                if r and r["n"]
                else "-"
            )
        lines.append(f"| {c} | " + " | ".join(vals) + " |")
    lines.append("")
    for sd in result["scenario_defs"]:
        s = sd["name"]
        if s not in scen:
            continue
        n = max((len(cells[(c, s)]["episodes"]) for c in ctrls if (c, s) in cells), default=0)
        few = " †" if n < MIN_SEEDS and not sd["deterministic"] else ""
        det = ", deterministic" if sd["deterministic"] else ""
        lines += [
            f"## Scenario `{s}` ({n} seed{'s' if n != 1 else ''}{det}{few})",
            "",
            sd["description"],
            "",
            "| controller | " + " | ".join(h for _, h, _, _ in TABLE) + " |",
            "|---" * (len(TABLE) + 1) + "|",
        ]
        for c in ctrls:
            cell = cells.get((c, s))
            if cell is None:
                continue
            vals = []
            for metric, _, scale, stat in TABLE:
                r = idx.get((c, s, metric))
                v = _values(cell, metric)
                fin = v[np.isfinite(v)]
                if stat == "iqm":
                    vals.append(_cell(r, scale))
                elif stat == "qp":
                    qs = [idx.get((c, s, f"qp_time_{q}")) for q in ("p50", "p95", "max")]
                    found = [q for q in qs if q and q["n"]]
                    vals.append(
                        " / ".join(_fmt(q["iqm"]) for q in found) if len(found) == len(qs) else "-"
                    )
                elif stat == "mean":
                    vals.append(_fmt(r["mean"], scale) if r and r["n"] else "-")
                elif stat == "min":
                    vals.append(_fmt(float(fin.min())) if fin.size else "-")
                elif stat == "sum":
                    vals.append(str(int(fin.sum())) if fin.size else "-")
                else:
                    vals.append(f"{int(fin.sum())}/{len(v)}")
            lines.append(f"| {c} | " + " | ".join(vals) + " |")
        lines.append("")
    if result["warnings"]:
        lines += ["## Warnings", ""] + [f"- {w}" for w in result["warnings"]] + [""]
    lines.append(
        "QP solve times are wall-clock measurements of this machine (update + solve per QP, "
        "with cells running in parallel) and change between runs; every other number is "
        "deterministic."
    )
    lines += [
        "",
        f"_Generated {result['created']}; this run {result['run_wall_s']:.0f} s, "
        f"cells {result['cells_wall_s']:.0f} s of compute._",
        "",
    ]
    return "\n".join(lines)


def _mm(x) -> str:
    if x is None or not math.isfinite(x):
        return "-"
    return f"{1e3 * x:.1f}" if 1e3 * x < 1000 else f"{1e3 * x:.0f}"


def summary_screen(result: dict) -> str:
    """A one-screen summary: leader / formation RMSE IQM (mm) and failures per scenario."""
    idx = {(r["controller"], r["scenario"], r["metric"]): r for r in result["aggregates"]}
    scen = result["scenarios"]
    w = max([len(c) for c in result["controllers"]] + [10])
    head = " " * (w + 2) + " ".join(f"{s[:14]:>14}" for s in scen)
    out = [f"{result['suite']}: leader RMSE / formation RMSE (mm, IQM), failures", head]
    for c in result["controllers"]:
        vals = []
        for s in scen:
            lr, fr, fl = (idx.get((c, s, m)) for m in ("leader_rmse", "formation_rmse", "failed"))
            if lr is None:
                vals.append(f"{'-':>14}")
                continue
            assert fr is not None  # leader_rmse and formation_rmse are aggregated together
            txt = f"{_mm(lr['iqm'])}/{_mm(fr['iqm'])}"
            k = int(round(fl["mean"] * fl["n"])) if fl and fl["n"] else 0
            vals.append(f"{txt + ('' if not k else f' F{k}'):>14}")
        out.append(f"{c:<{w}}  " + " ".join(vals))
    return "\n".join(out)


# -- plots -------------------------------------------------------------------------------------
def plot(result: dict) -> bytes | None:
    """``summary.png``: IQM [95 % CI] of four metrics per scenario and controller.

    Axes are in the tables' units (mm, N², failure rate), linear from zero unless a panel's
    values span more than 20x (then log, said in its label); a failure panel with no failure
    says so.
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    idx = {(r["controller"], r["scenario"], r["metric"]): r for r in result["aggregates"]}
    scen, ctrls = result["scenarios"], result["controllers"]
    panels = (
        ("leader_rmse", "leader RMSE (mm)", 1e3, "iqm"),
        ("formation_rmse", "formation RMSE (mm)", 1e3, "iqm"),
        ("effort", "effort (N²)", 1.0, "iqm"),
        ("failed", "failure rate", 1.0, "mean"),
    )
    fig, axes = plt.subplots(4, 1, figsize=(max(8, 1.1 * len(scen) + 3), 11), sharex=True)
    x = np.arange(len(scen))
    width = 0.8 / max(len(ctrls), 1)
    for ax, (metric, label, unit, stat) in zip(axes, panels):
        values: list[np.ndarray] = []
        for j, c in enumerate(ctrls):
            ys, los, his = [], [], []
            for s in scen:
                r = idx.get((c, s, metric))
                if r is not None and r["n"] > 0:
                    ys.append(r[stat])
                    ci = r[f"{stat}_ci95"]
                else:
                    ys.append(np.nan)
                    ci = [np.nan, np.nan]
                los.append(ci[0])
                his.append(ci[1])
            y, lo, hi = (unit * np.asarray(a, dtype=float) for a in (ys, los, his))
            values += [y, lo, hi]
            xs = x - 0.4 + width * (j + 0.5)
            if metric == "failed":
                ax.bar(xs, y, width, label=c)
            else:
                ax.errorbar(
                    xs,
                    y,
                    yerr=[np.clip(y - lo, 0, None), np.clip(hi - y, 0, None)],
                    fmt="o",
                    ms=4,
                    capsize=2,
                    label=c,
                )
        scale = "linear" if metric == "failed" else axis_scale(np.concatenate(values))
        ax.set_ylabel(label[:-1] + ", log axis)" if scale == "log" else label)
        if scale == "log":
            ax.set_yscale("log")
        elif metric == "failed":
            ax.set_ylim(0, 1.05)
            if not np.any(np.nan_to_num(np.concatenate(values)) > 0):
                ax.text(0.5, 0.5, "no failures in any cell", transform=ax.transAxes,
                        ha="center", va="center", fontsize=11, color="0.3")  # fmt: skip
        else:
            ax.set_ylim(bottom=0)
        ax.grid(True, which="both", alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.suptitle(f"{result['suite']}: IQM and 95 % CI over seeds (failure rate: mean)", y=0.995)
    ncol = min(len(ctrls), 6)
    fig.legend(
        handles,
        labels,
        loc="upper center",
        ncol=ncol,
        fontsize=9,
        bbox_to_anchor=(0.5, 0.972),
        frameon=False,
    )
    rows = -(-len(ctrls) // ncol)
    axes[-1].set_xticks(x, scen, rotation=30, ha="right")
    fig.tight_layout(rect=(0, 0, 1, 0.955 - 0.02 * (rows - 1)))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def strip_timing(cell: dict) -> dict:
    """A cell without its machine-dependent fields (QP times, wall time), for comparisons.

    Its ``digest`` (of the whole file, timings included) goes too.
    """
    out = {k: v for k, v in cell.items() if k not in ("wall_s", "digest")}
    out["episodes"] = [{k: v for k, v in e.items() if k not in TIMING} for e in cell["episodes"]]
    return out
