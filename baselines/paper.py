"""The paper's Section 4: runs, measured metrics, and every quantitative claim beside them.

Metric definitions (also in docs/paper-reproduction.md):

* leader errors: ``q_l - q_r`` (world frame, theta wrapped), sampled every T = 0.1 s;
  ``settling_time`` is the first time after which all three stay within the 0.05 bound.
* estimate error: ``F_tilde = F_hat - F_bar`` at the inner rate; ``peak`` is
  ``max |F_tilde_i|`` over the bump window ``[t_c - 2, t_c + 4]`` s of that channel's bump
  (t_c = 12 s for f_v, 22 s for f_w); ``suppression_time`` is the last time in
  ``[t_c, t_c + 8]`` s at which ``|F_tilde_i|`` exceeds ``SUPPRESSION_BOUND`` (0.5 N), minus
  t_c (None if it is still above the bound at t_c + 8 s).
* control oscillation: ``u_i`` minus its 0.1 s moving average (the fast part, which pure
  ``sgn`` makes a 1 kHz chatter); ``amplitude`` is half its peak-to-peak in the bump window.
  ``mean_dev`` is ``max |avg(u_i) - F_bar_i|`` in the window (how far the averaged control
  departs from the disturbance it must cancel).
* deviation: ``max ||(e_x, e_y)||`` in the bump windows.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from baselines.scenario import ScenarioConfig, SimResult, paper_scenario, simulate
from wmrf_env.stats import settling_time

BOUND_ERR = 0.05  # the paper's "within 0.05"
BUMPS = {"f_v": (0, 12.0), "f_w": (1, 22.0)}  # channel, bump centre (s)
WINDOW = (-2.0, 4.0)  # s around a bump centre
SUPPRESSION_BOUND = 0.5  # N
SUPPRESSION_SEARCH = 8.0  # s after the bump centre


def _moving_average(x: np.ndarray, n: int) -> np.ndarray:
    """The centred moving average of ``n`` samples, the ends padded with the end values.

    Window sums as differences of one running sum: O(len(x)) rather than the O(n len(x))
    of a convolution (the same averages to ~1e-13 N).
    """
    pad = np.pad(np.asarray(x, dtype=float), (n // 2, n - 1 - n // 2), mode="edge")
    if not np.isfinite(pad).all():  # a running sum would carry an inf or NaN past its window
        return np.convolve(pad, np.ones(n) / n, mode="valid")
    run = np.concatenate(([0.0], np.cumsum(pad)))
    return (run[n:] - run[:-n]) / n


def measure(res: SimResult) -> dict[str, Any]:
    """All metrics of one run (plain floats, JSON-ready)."""
    t, ti = res.t, res.t_inner
    e = res.leader_error
    fe = res.formation_error
    after = t >= 5.0
    out: dict[str, Any] = {}
    out["leader_error_max_after_5s"] = dict(
        zip(("x", "y", "theta"), map(float, np.abs(e[after]).max(0)))
    )
    out["leader_error_settling_time_s"] = settling_time(t, e, BOUND_ERR)
    out["formation_error_max_after_5s"] = [
        dict(zip(("rho", "psi", "beta"), map(float, np.abs(fe[after, i]).max(0))))
        for i in range(fe.shape[1])
    ]
    dt = res.config.atsmc.dt
    n_avg = max(1, int(round(0.1 / dt)))
    Ft = res.estimate_error
    u = res.inner["u"]
    Fb = res.inner["F_bar"]
    bumps = {}
    dev = []
    for name, (ch, tc) in BUMPS.items():
        w = (ti >= tc + WINDOW[0]) & (ti <= tc + WINDOW[1])
        ft = np.abs(Ft[w, ch])
        ws = (ti >= tc) & (ti <= tc + SUPPRESSION_SEARCH)
        fs = np.abs(Ft[ws, ch]) > SUPPRESSION_BOUND
        above = np.nonzero(fs)[0]
        if not above.size:
            supp = 0.0
        elif above[-1] == fs.size - 1:
            supp = None
        else:
            supp = float(ti[ws][above[-1]] - tc)
        u_avg = _moving_average(u[:, ch], n_avg)
        fast = u[:, ch] - u_avg
        wk = (t >= tc + WINDOW[0]) & (t <= tc + WINDOW[1])
        dev.append(float(np.hypot(e[wk, 0], e[wk, 1]).max()))
        bumps[name] = {
            "estimate_error_peak_N": float(ft.max()),
            "estimate_error_suppression_time_s": supp,
            "control_oscillation_amplitude_N": float(0.5 * np.ptp(fast[w])),
            "control_mean_deviation_N": float(np.abs(u_avg[w] - Fb[w, ch]).max()),
            "position_deviation_max_m": dev[-1],
        }
    out["bumps"] = bumps
    vd_err = res.vd[:-1] - res.ref_vel[:-1]
    out["vd_settling_time_s"] = settling_time(t[:-1], vd_err, BOUND_ERR)
    vel_err = res.inner["vel"] - res.inner["vd"]
    out["atsmc_velocity_error_max_after_5s"] = dict(
        zip(("v", "w"), map(float, np.abs(vel_err[ti >= 5.0]).max(0)))
    )
    fcmd = res.follower_cmd[:-1]
    out["follower_velocity_settling_time_s"] = [
        settling_time(t[:-1], fcmd[:, i] - fcmd[-1, i], BOUND_ERR) for i in range(fcmd.shape[1])
    ]
    out["leader_rmse_m"] = float(np.sqrt(np.mean(e[after, 0] ** 2 + e[after, 1] ** 2)))
    out["mpc"] = res.diagnostics
    return out


@dataclass(frozen=True)
class Variant:
    name: str
    description: str
    changes: dict

    def config(self, compensation: bool) -> ScenarioConfig:
        base = paper_scenario(compensation)
        ch = dict(self.changes)
        if "atsmc" in ch:
            ch["atsmc"] = dataclasses.replace(base.atsmc, **ch["atsmc"])
        if "mpc" in ch:
            ch["mpc"] = dataclasses.replace(base.mpc, **ch["mpc"])
        return base.replace(**ch)


VARIANTS = (
    Variant("paper", "Section 4 as printed (the conventions of docs/paper-reproduction.md)", {}),
    Variant(
        "boundary_layer",
        "sgn(s) replaced by sat(s/phi), phi = 0.05",
        {"atsmc": {"boundary_layer": 0.05}},
    ),
    Variant(
        "small_Kv",
        "K_v = diag(4, 2): switching gain below the 20 N bumps",
        {"atsmc": {"K_v": (4.0, 2.0)}},
    ),
    Variant("inner_10ms", "ATSMC inner step 10 ms", {"atsmc": {"dt": 1e-2}}),
    Variant("inner_0.1ms", "ATSMC inner step 0.1 ms", {"atsmc": {"dt": 1e-4}}),
    Variant("leader_model_d", "leader MPC prediction includes d", {"mpc": {"include_d": True}}),
)
VARIANT_NAMES = tuple(v.name for v in VARIANTS)


def run_all(
    variants: tuple[str, ...] = VARIANT_NAMES,
    *,
    progress: Callable[[str], None] | None = None,
) -> dict[str, dict[str, tuple[SimResult, dict]]]:
    """Run each variant with and without compensation.

    Returns ``{variant: {"with" | "without": (result, metrics)}}``.
    """
    by_name = {v.name: v for v in VARIANTS}
    unknown = [v for v in variants if v not in by_name]
    if unknown:
        raise ValueError(f"unknown variant(s) {unknown}; valid: {list(VARIANT_NAMES)}")
    out: dict[str, dict[str, tuple[SimResult, dict]]] = {}
    for name in variants:
        out[name] = {}
        for comp, key in ((True, "with"), (False, "without")):
            if progress is not None:
                progress(f"{name} ({key} compensation)")
            res = simulate(by_name[name].config(comp))
            out[name][key] = (res, measure(res))
    return out


def _fmt(x, unit: str = "", nd: int = 3) -> str:
    if x is None:
        return "never"
    return f"{x:.{nd}g}{unit}"


def claims_table(metrics: dict[str, dict[str, dict]], variant: str = "paper") -> list[dict]:
    """Rows ``{claim, paper, measured, holds}`` for one variant."""
    w = metrics[variant]["with"]
    wo = metrics[variant]["without"]
    rows = []
    le = w["leader_error_max_after_5s"]
    emax = max(le.values())
    rows.append(
        dict(
            claim="Leader errors within 0.05 after about 5 s (Fig. 5)",
            paper="|e| <= 0.05 for t >= ~5 s",
            measured=(
                f"max |e_x|, |e_y|, |e_th| for t >= 5 s = {le['x']:.3f}, {le['y']:.3f}, "
                f"{le['theta']:.3f}; settles at {_fmt(w['leader_error_settling_time_s'], ' s')}"
            ),
            holds=emax <= BOUND_ERR,
        )
    )
    for name, bound in (("f_v", 2.0), ("f_w", 0.6)):
        b = w["bumps"][name]
        rows.append(
            dict(
                claim=f"Estimate error of {name} at its bump within {bound} N (Fig. 11)",
                paper=f"|F_tilde| <= {bound} N",
                measured=f"peak |F_tilde| = {b['estimate_error_peak_N']:.2f} N",
                holds=b["estimate_error_peak_N"] <= bound,
            )
        )
        rows.append(
            dict(
                claim=f"Estimate error of {name} suppressed within 4 s (Fig. 11)",
                paper="<= 4 s",
                measured=(
                    f"|F_tilde| last above {SUPPRESSION_BOUND} N at "
                    f"t_c + {_fmt(b['estimate_error_suppression_time_s'], ' s')}"
                    if b["estimate_error_suppression_time_s"] is not None
                    else f"|F_tilde| still above {SUPPRESSION_BOUND} N at t_c + 8 s"
                ),
                holds=b["estimate_error_suppression_time_s"] is not None
                and b["estimate_error_suppression_time_s"] <= 4.0,
            )
        )
    for name in ("f_v", "f_w"):
        b = w["bumps"][name]
        rows.append(
            dict(
                claim=f"Control oscillation of amplitude 6 N at the {name} bump (Fig. 12)",
                paper="~6 N",
                measured=(
                    f"fast-part amplitude {b['control_oscillation_amplitude_N']:.1f} N; "
                    f"averaged u departs from F_bar by {b['control_mean_deviation_N']:.1f} N"
                ),
                holds=abs(b["control_oscillation_amplitude_N"] - 6.0) <= 3.0,
            )
        )
    for name in ("f_v", "f_w"):
        dw, dwo = (m["bumps"][name]["position_deviation_max_m"] for m in (w, wo))
        rows.append(
            dict(
                claim=f"Large deviation without compensation at the {name} bump (Figs. 4, 6)",
                paper="large (leader nearly cannot track)",
                measured=f"max position error {dwo:.3f} m without vs {dw:.3f} m with",
                holds=dwo > max(5.0 * dw, 0.2),
            )
        )
    fw = w["formation_error_max_after_5s"]
    rows.append(
        dict(
            claim="Formation errors very small, e_rho especially (Fig. 7)",
            paper="small; tiny chattering in e_psi, e_beta at the bumps",
            measured="; ".join(
                f"follower {i + 1}: |e_rho| {f['rho']:.3f} m, |e_psi| {f['psi']:.3f}, "
                f"|e_beta| {f['beta']:.3f} rad"
                for i, f in enumerate(fw)
            ),
            holds=all(f["rho"] <= BOUND_ERR for f in fw),
        )
    )
    rows.append(
        dict(
            claim="v_l^d converges to v_l^r within about 5 s (Fig. 9)",
            paper="~5 s",
            measured=f"|v^d - v^r| <= 0.05 from {_fmt(w['vd_settling_time_s'], ' s')}",
            holds=w["vd_settling_time_s"] is not None and w["vd_settling_time_s"] <= 6.0,
        )
    )
    return rows


def claims_markdown(metrics: dict[str, dict[str, dict]], variant_descriptions: dict) -> str:
    lines = [
        "# Paper claims vs measured (wmrf paper)",
        "",
        "Section 4 scenario under the conventions of docs/paper-reproduction.md, which also",
        "defines the metrics and explains why measured values differ from the paper's. A claim",
        "'holds' when the measured value meets the paper's number (qualitative claims: the",
        "criterion is given in the definitions).",
        "",
    ]
    for variant in metrics:
        label = "main run" if variant == "paper" else "sensitivity variant"
        lines += [
            f"## {variant} ({label}): {variant_descriptions[variant]}",
            "",
            "| claim | paper | measured | holds |",
            "|---|---|---|---|",
        ]
        for r in claims_table(metrics, variant):
            holds = "yes" if r["holds"] else "no"
            lines.append(f"| {r['claim']} | {r['paper']} | {r['measured']} | {holds} |")
        lines.append("")
    return "\n".join(lines)
