"""Figures analogous to the paper's Figures 3-12 (needs the ``plot`` extra: matplotlib)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from baselines.scenario import SimResult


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
    ax.plot(res.ref_pose[:, 0], res.ref_pose[:, 1], "k--", lw=1, label="reference")
    ax.plot(res.leader[:, 0], res.leader[:, 1], "C0", lw=1.5, label="leader")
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
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title)
    return _save(fig, path)


def fig_leader_errors(res: SimResult, title: str, path: Path, zoom: bool = True) -> str:
    plt = _plt()
    e = res.leader_error
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for j, lab in enumerate(("$e_x$ (m)", "$e_y$ (m)", r"$e_\theta$ (rad)")):
        ax.plot(res.t, e[:, j], lw=1.2, label=lab)
    ax.axhline(0.05, color="gray", ls=":", lw=1)
    ax.axhline(-0.05, color="gray", ls=":", lw=1)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("tracking error")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(title)
    if zoom:
        ins = ax.inset_axes([0.45, 0.45, 0.52, 0.45])
        m = res.t >= 5.0
        for j in range(3):
            ins.plot(res.t[m], e[m, j], lw=1)
        ins.axhline(0.05, color="gray", ls=":", lw=1)
        ins.axhline(-0.05, color="gray", ls=":", lw=1)
        ins.set_ylim(-0.08, 0.08)
        ins.set_title("t >= 5 s (bounds +/-0.05)", fontsize=7)
        ins.tick_params(labelsize=7)
        ins.grid(alpha=0.3)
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
        ax.set_ylabel(f"follower {i + 1}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, ncol=3)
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
    return _finish_panels(fig, axes, "Leader velocity tracking (cf. Fig. 9)", path)


def fig_follower_velocity(res: SimResult, path: Path) -> str:
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(7.5, 5.0), sharex=True)
    for j, (ax, lab) in enumerate(zip(axes, ("v (m/s)", r"$\omega$ (rad/s)"))):
        for i in range(res.follower_cmd.shape[1]):
            ax.step(
                res.t, res.follower_cmd[:, i, j], where="post", lw=1.2, label=f"follower {i + 1}"
            )
        ax.set_ylabel(lab)
    return _finish_panels(fig, axes, "Followers' velocities (cf. Fig. 10)", path)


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
    fig.suptitle("Disturbance estimate and its error (cf. Fig. 11)")
    return _save(fig, path)


def fig_control(res: SimResult, path: Path) -> str:
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(7.5, 5.0), sharex=True)
    u = res.inner["u"]
    n = max(1, int(round(0.1 / res.config.atsmc.dt)))
    k = np.ones(n) / n
    for j, (ax, lab) in enumerate(zip(axes, ("$u_1$ (N)", "$u_2$ (N)"))):
        ax.plot(res.t_inner, u[:, j], lw=0.4, alpha=0.5, label="u (every inner step)")
        ax.plot(res.t_inner, np.convolve(u[:, j], k, mode="same"), lw=1.2, label="0.1 s average")
        ax.set_ylabel(lab)
    return _finish_panels(fig, axes, "Leader control inputs (cf. Fig. 12)", path)


def paper_figures(with_res: SimResult, without_res: SimResult, outdir: Path) -> list[str]:
    outdir.mkdir(parents=True, exist_ok=True)
    return [
        fig_trajectory(
            with_res,
            "Trajectory tracking with compensation (cf. Fig. 3)",
            outdir / "fig03_trajectory_with.png",
        ),
        fig_trajectory(
            without_res,
            "Trajectory tracking without compensation (cf. Fig. 4)",
            outdir / "fig04_trajectory_without.png",
        ),
        fig_leader_errors(
            with_res,
            "Leader tracking errors with compensation (cf. Fig. 5)",
            outdir / "fig05_leader_errors_with.png",
        ),
        fig_leader_errors(
            without_res,
            "Leader tracking errors without compensation (cf. Fig. 6)",
            outdir / "fig06_leader_errors_without.png",
        ),
        fig_formation_errors(
            with_res,
            "Formation errors with compensation (cf. Fig. 7)",
            outdir / "fig07_formation_errors_with.png",
        ),
        fig_formation_errors(
            without_res,
            "Formation errors without compensation (cf. Fig. 8)",
            outdir / "fig08_formation_errors_without.png",
        ),
        fig_leader_velocity(with_res, outdir / "fig09_leader_velocity.png"),
        fig_follower_velocity(with_res, outdir / "fig10_follower_velocity.png"),
        fig_estimate(with_res, outdir / "fig11_disturbance_estimate.png"),
        fig_control(with_res, outdir / "fig12_control.png"),
    ]
