"""Figures analogous to the paper's Figures 3-12 (needs the ``plot`` extra: matplotlib)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from baselines.mpc import rigid_follower_velocity
from baselines.scenario import SimResult
from wmrf_env.disturbances import PaperDisturbance


def _plt():
    try:
        import matplotlib
    except ImportError as exc:  # pragma: no cover - exercised without the extra
        raise ImportError("figures need matplotlib: pip install 'wmrf-env[plot]'") from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> str:
    """Write ``fig`` to ``path`` atomically (temporary file, then rename) and close it."""
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    os.replace(tmp, path)
    _plt().close(fig)
    return str(path)


def _finish_panels(fig, axes, title: str, path: Path) -> str:
    """Shared tail of the stacked time-series figures: grids, legends, labels, save."""
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title(title)
    return _save(fig, path)


def fig_trajectory(res: SimResult, title: str, path: Path) -> str:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 6.0))
    ax.plot(res.leader[:, 0], res.leader[:, 1], "C0", lw=2.0, alpha=0.6, label="leader")
    # the reference above the leader trace that follows it closely
    ax.plot(res.ref_pose[:, 0], res.ref_pose[:, 1], "k--", lw=1, label="reference", zorder=5)
    for i in range(res.followers.shape[1]):
        ax.plot(
            res.followers[:, i, 0],
            res.followers[:, i, 1],
            f"C{i + 1}",
            lw=1.2,
            label=f"follower {i + 1}",
        )
    starts = [res.leader[0, :2]] + [res.followers[0, i, :2] for i in range(res.followers.shape[1])]
    ends = [res.leader[-1, :2]] + [res.followers[-1, i, :2] for i in range(res.followers.shape[1])]
    for j, (s, e) in enumerate(zip(starts, ends)):
        ax.plot(*s, "o", color=f"C{j}", mfc="none", ms=8)
        ax.plot(*e, "s", color=f"C{j}", mfc="none", ms=8)
    ax.plot([], [], "o", color="0.3", mfc="none", ms=8, label="start (t = 0)")
    ax.plot([], [], "s", color="0.3", mfc="none", ms=8, label=f"end (t = {res.t[-1]:g} s)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title)
    return _save(fig, path)


def _bump_times(res: SimResult) -> list[tuple[float, str]]:
    """The paper disturbance's bump centres, ``[(t, channel label)]``; none for others."""
    dist = res.config.disturbance
    if not isinstance(dist, PaperDisturbance):
        return []
    return [(float(dist.t_v), "longitudinal"), (float(dist.t_w), "steering")]


def fig_leader_errors(res: SimResult, title: str, path: Path, zoom: bool = True) -> str:
    """The leader's tracking errors (m, rad) over the run.

    With ``zoom``, panels below show t >= 5 s and, under the paper's disturbance (33), the
    windows of its two bumps.
    """
    plt = _plt()
    e = res.leader_error
    labels = ("$e_x$ (m)", "$e_y$ (m)", r"$e_\theta$ (rad)")
    # (start, end, bump centre or None, label)
    windows: list[tuple[float, float, float | None, str]] = []
    if zoom:
        windows.append((5.0, float(res.t[-1]), None, "t >= 5 s"))
        for centre, channel in _bump_times(res):
            windows.append((centre - 1.5, centre + 2.5, centre, f"{channel} bump at {centre:g} s"))
    if windows:
        fig = plt.figure(figsize=(9.0, 6.4))
        grid = fig.add_gridspec(2, len(windows), height_ratios=(1.5, 1.0), hspace=0.35)
        ax = fig.add_subplot(grid[0, :])
        zooms = [fig.add_subplot(grid[1, k]) for k in range(len(windows))]
    else:
        fig, ax = plt.subplots(figsize=(9.0, 4.2))
        zooms = []
    for j, lab in enumerate(labels):
        ax.plot(res.t, e[:, j], lw=1.2, label=lab)
    ax.axhline(0.05, color="gray", ls=":", lw=1, label="+/-0.05 (the paper's bound)")
    ax.axhline(-0.05, color="gray", ls=":", lw=1)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("tracking error (m, rad)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.set_title(title)
    for z, (t0, t1, tb, label) in zip(zooms, windows):
        w = (res.t >= t0) & (res.t <= t1)
        for j in range(3):
            z.plot(res.t[w], e[w, j], lw=1)
        z.axhline(0.05, color="gray", ls=":", lw=1)
        z.axhline(-0.05, color="gray", ls=":", lw=1)
        if tb is None:
            z.set_ylim(-0.08, 0.08)
        else:  # the bump's centre; the scale follows the errors in the window
            z.axvline(tb, color="k", ls="--", lw=0.8)
            lim = max(0.01, 1.2 * float(np.max(np.abs(e[w]))))
            z.set_ylim(-lim, lim)
        z.set_title(f"zoom: {label}", fontsize=8)
        z.set_xlabel("t (s)", fontsize=8)
        z.tick_params(labelsize=7)
        z.grid(alpha=0.3)
    if zooms:
        zooms[0].set_ylabel("m, rad", fontsize=8)
    return _save(fig, path)


def fig_formation_errors(res: SimResult, title: str, path: Path) -> str:
    plt = _plt()
    fe = res.formation_error
    n = fe.shape[1]
    fig, axes = plt.subplots(n, 1, figsize=(7.5, 2.6 * n), sharex=True, squeeze=False)
    for i in range(n):
        ax = axes[i, 0]
        for j, lab in enumerate((r"$e_\rho$ (m)", r"$e_\psi$ (rad)", r"$e_\beta$ (rad)")):
            ax.plot(res.t, fe[:, i, j], lw=1.2, label=lab)
        ax.set_ylabel(f"follower {i + 1} (m, rad)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, ncol=3, loc="lower left")
        # the steady formation error (about 1 cm) and the bump-time ripples, zoomed
        ins = ax.inset_axes([0.42, 0.4, 0.56, 0.55])
        m = res.t >= 5.0
        for j in range(3):
            ins.plot(res.t[m], fe[m, i, j], lw=0.9)
        lim = max(0.02, 1.2 * float(np.max(np.abs(fe[m, i]))) if m.any() else 0.02)
        ins.set_ylim(-lim, lim)
        ins.set_title("t >= 5 s", fontsize=7)
        ins.tick_params(labelsize=7)
        ins.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("t (s)")
    axes[0, 0].set_title(title)
    return _save(fig, path)


def fig_leader_velocity(res: SimResult, path: Path) -> str:
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(7.5, 5.0), sharex=True)
    vel = res.inner["vel"]
    channels = (("v (m/s)", "v"), (r"$\omega$ (rad/s)", r"\omega"))
    for j, (ax, (lab, sym)) in enumerate(zip(axes, channels)):
        # the leader first, so that the command and the reference stay visible on top of it
        ax.plot(res.t_inner, vel[:, j], lw=2.0, alpha=0.45, color="C0", label="leader (ATSMC)")
        ax.step(
            res.t, res.vd[:, j], where="post", lw=1.0, color="C1", label=f"MPC command ${sym}^d$"
        )
        ax.plot(res.t, res.ref_vel[:, j], "k--", lw=1.0, label=f"reference ${sym}^r$")
        ax.set_ylabel(lab)
    return _finish_panels(
        fig, axes, "Leader velocity tracking, paper scenario with compensation (cf. Fig. 9)", path
    )


def fig_follower_velocity(res: SimResult, path: Path) -> str:
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(7.5, 5.0), sharex=True)
    levels = rigid_follower_velocity(
        np.asarray(res.config.desired, dtype=float), res.ref_vel[-1][None]
    )  # the slots' velocities at the reference's steady [v_r, w_r]: 1.8 / 2.2 m/s, 0.2 rad/s
    for j, (ax, lab) in enumerate(zip(axes, ("v (m/s)", r"$\omega$ (rad/s)"))):
        for i in range(res.follower_cmd.shape[1]):
            ax.step(
                res.t, res.follower_cmd[:, i, j], where="post", lw=1.2, label=f"follower {i + 1}"
            )
        for i, lv in enumerate(np.unique(np.round(levels[:, j], 6))):
            ax.axhline(
                lv,
                color="k",
                ls=":",
                lw=1,
                label="slot velocity at the reference" if i == 0 else None,
            )
            ax.annotate(f"{lv:g}", (res.t[-1], lv), xytext=(3, 0), textcoords="offset points",
                        va="center", fontsize=7)  # fmt: skip
        ax.set_ylabel(lab)
    return _finish_panels(
        fig, axes, "Followers' velocities, paper scenario with compensation (cf. Fig. 10)", path
    )


def fig_estimate(res: SimResult, path: Path) -> str:
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(10, 5.4), sharex=True)
    Fh, Fb = res.inner["F_hat"], res.inner["F_bar"]
    for j, name in enumerate(("$f_v$", r"$f_\omega / R$")):
        axes[0, j].plot(res.t_inner, Fb[:, j], "k--", lw=1, label="true")
        axes[0, j].plot(res.t_inner, Fh[:, j], lw=1, label="estimate")
        axes[0, j].set_title(f"{name} (N)")
        axes[0, j].legend(fontsize=8)
        axes[1, j].plot(res.t_inner, Fh[:, j] - Fb[:, j], "C3", lw=0.8)
        axes[1, j].set_title(f"estimate error of {name} (N)")
        axes[1, j].set_xlabel("t (s)")
        for ax in axes[:, j]:
            ax.grid(alpha=0.3)
    fig.suptitle(
        "Disturbance estimate and its error, paper scenario with compensation (cf. Fig. 11)"
    )
    return _save(fig, path)


def fig_control(res: SimResult, path: Path) -> str:
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(7.5, 5.0), sharex=True)
    u = res.inner["u"]
    n = max(1, int(round(0.1 / res.config.atsmc.dt)))
    t_avg, u_avg = centred_average(res.t_inner, u, n)
    for j, (ax, lab) in enumerate(zip(axes, ("$u_1$ (N)", "$u_2$ (N)"))):
        ax.plot(res.t_inner, u[:, j], lw=0.4, alpha=0.5, label="u (every 1 ms inner step)")
        ax.plot(t_avg, u_avg[:, j], lw=1.2, label="centred 0.1 s average")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=2, frameon=False)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle("Leader control inputs, paper scenario with compensation (cf. Fig. 12)", y=1.0)
    return _save(fig, path)


def centred_average(t: np.ndarray, x: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``n``-sample moving average of ``x`` (T, k) at the centre of each window.

    Only full windows (no zero padding, so no sag at the ends): ``T - n + 1`` samples, at the
    mean time of their window.
    """
    c = np.cumsum(np.vstack([np.zeros((1, x.shape[1])), x]), axis=0)
    avg = (c[n:] - c[:-n]) / n
    tc = np.cumsum(np.concatenate([[0.0], t]))
    return (tc[n:] - tc[:-n]) / n, avg


def fig_with_without(with_res: SimResult, without_res: SimResult, label: str, path: Path) -> str:
    """Both runs of one setting overlaid: the leader's position and formation errors.

    A caption line says whether compensation changes them (the paper's qualitative claim:
    it reduces them).
    """
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(7.5, 5.6), sharex=True)
    peak = {}
    for res, name, style in ((with_res, "with", "C0"), (without_res, "without", "C3")):
        e = np.hypot(res.leader_error[:, 0], res.leader_error[:, 1])
        rho = np.abs(res.formation_error[..., 0]).max(axis=1)
        m = res.t >= min(5.0, float(res.t[-1]))
        peak[name] = float(e[m].max())
        axes[0].plot(res.t, e, style, lw=1.1, label=f"{name} compensation")
        axes[1].plot(res.t, rho, style, lw=1.1, label=f"{name} compensation")
    axes[0].set_ylabel("leader |e_xy| (m)")
    axes[1].set_ylabel(r"max$_i$ |e_$\rho$| (m)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("t (s)")
    ratio = peak["without"] / max(peak["with"], 1e-12)
    if ratio >= 2.0:
        verdict = f"compensation reduces it {ratio:.1f}x: the paper's qualitative claim"
    elif ratio <= 0.5:
        verdict = f"compensation makes it {1 / ratio:.1f}x larger"
    else:
        verdict = "the two runs nearly coincide: compensation changes little here"
    axes[0].set_title(f"With and without compensation, {label}", fontsize=10)
    fig.text(
        0.01, -0.02,
        f"Max leader position error after 5 s: {peak['with']:.3f} m with, "
        f"{peak['without']:.3f} m without; {verdict}.",
        fontsize=8, ha="left", va="top",
    )  # fmt: skip
    return _save(fig, path)


def paper_figures(
    with_res: SimResult,
    without_res: SimResult,
    outdir: Path,
    small_kv: tuple[SimResult, SimResult] | None = None,
) -> list[str]:
    """Figures 3-12 of the paper scenario, then the with/without overlays.

    fig13 overlays the literal reading's two runs; given the ``small_Kv`` variant's (with,
    without) runs, fig14 overlays those.
    """
    outdir.mkdir(parents=True, exist_ok=True)
    extra = [
        fig_with_without(
            with_res, without_res, "paper scenario as printed (K_v = diag(40, 20))",
            outdir / "fig13_with_without_paper.png",
        )
    ]  # fmt: skip
    if small_kv is not None:
        extra.append(
            fig_with_without(
                *small_kv, "small_Kv variant (K_v = diag(4, 2), below the 20 N bumps)",
                outdir / "fig14_with_without_small_Kv.png",
            )
        )  # fmt: skip
    return [
        fig_trajectory(
            with_res,
            "Trajectory tracking, paper scenario with compensation (cf. Fig. 3)",
            outdir / "fig03_trajectory_with.png",
        ),
        fig_trajectory(
            without_res,
            "Trajectory tracking, paper scenario without compensation (cf. Fig. 4)",
            outdir / "fig04_trajectory_without.png",
        ),
        fig_leader_errors(
            with_res,
            "Leader tracking errors, paper scenario with compensation (cf. Fig. 5)",
            outdir / "fig05_leader_errors_with.png",
        ),
        fig_leader_errors(
            without_res,
            "Leader tracking errors, paper scenario without compensation (cf. Fig. 6)",
            outdir / "fig06_leader_errors_without.png",
        ),
        fig_formation_errors(
            with_res,
            "Formation errors, paper scenario with compensation (cf. Fig. 7)",
            outdir / "fig07_formation_errors_with.png",
        ),
        fig_formation_errors(
            without_res,
            "Formation errors, paper scenario without compensation (cf. Fig. 8)",
            outdir / "fig08_formation_errors_without.png",
        ),
        fig_leader_velocity(with_res, outdir / "fig09_leader_velocity.png"),
        fig_follower_velocity(with_res, outdir / "fig10_follower_velocity.png"),
        fig_estimate(with_res, outdir / "fig11_disturbance_estimate.png"),
        fig_control(with_res, outdir / "fig12_control.png"),
    ] + extra
