"""Per-episode metrics and aggregate statistics of ``wmrf bench`` (pure functions).

An episode is recorded at the end of every env step ``k = 1..K`` (``t_k = k dt``). ``S`` is the
set of steps with ``t_k >= skip`` (the transient is excluded); ``|S|`` its size. With the
leader's world-frame error ``e_k = q_l - q_r``, applied generalised input ``u_k`` (N), true
disturbance ``F_k`` and its estimate ``F^_k`` (N), robot centroids ``p_{i,k}``, and each
follower's desired centroid ``p^d_{i,k}`` (eq. (5) at ``X^d`` from the leader's pose):

* ``leader_rmse = sqrt(mean_S (e_x^2 + e_y^2))``; ``leader_max = max_S sqrt(e_x^2 + e_y^2)`` (m)
* ``settling_time``: the first ``t_k`` from which ``sqrt(e_x^2 + e_y^2) <= 0.05`` m holds to the
  end of the episode (the paper's bound); the episode length if the last step is outside
* ``formation_rmse[i] = sqrt(mean_S |p_i - p^d_i|^2)``, ``formation_max[i] = max_S |p_i - p^d_i|``
* ``effort = mean_S |u|^2`` (N^2); ``chattering = mean_{k in S, k-1 in S} |u_k - u_{k-1}|_1`` (N)
* ``estimate_rmse = sqrt(mean_S |F^ - F|^2)`` (N), NaN for a controller without an estimate
* ``constraint_violation``: fraction of all steps where a robot's velocity leaves the MPC's
  input box (15) or a follower's ``[rho, psi - psi^d, beta]`` leaves the box (18)
* ``saturation``: fraction of all steps where some ``|u_j| >= 0.999 u_max_j``
* ``min_distance = min_{k, i<j} |p_i - p_j|`` over all steps (m), NaN with one robot
* ``qp_time_p50/p95/max`` (us): the episode's QP solve times (update + solve, per QP);
  ``fallbacks``: its solves that fell back to a shifted plan or a safe stop
* ``failed``: the episode terminated early (divergence) or its controller raised / returned
  non-finite actions. A failed episode's error metrics are at least the env's
  ``max_tracking_error`` (a failure never scores better than tracking) and its
  ``settling_time`` is the episode length.

Aggregates: mean, interquartile mean (IQM: the mean of the middle 50 %, as
``scipy.stats.trim_mean(x, 0.25)``) and 95 % percentile-bootstrap CIs
(``scipy.stats.bootstrap``, ``method="percentile"``), stratified by scenario when pooling
scenarios (each bootstrap replicate resamples the seeds within each scenario).
"""

from __future__ import annotations

__all__ = ["aggregate", "bootstrap_ci", "episode_metrics", "iqm", "stratified_bootstrap_ci"]

from collections.abc import Sequence

import numpy as np

from wmrf_env.stats import bootstrap_ci, iqm, settling_time, stratified_bootstrap_ci

SETTLE_TOL = 0.05  # m, the paper's leader error bound
# The scalar per-episode metrics, in table order, with units.
SCALARS: dict[str, str] = {
    "leader_rmse": "m",
    "leader_max": "m",
    "settling_time": "s",
    "formation_rmse": "m",  # mean over followers (per follower in formation_rmse_per)
    "formation_max": "m",  # max over followers
    "effort": "N^2",
    "chattering": "N",
    "estimate_rmse": "N",
    "constraint_violation": "",
    "saturation": "",
    "min_distance": "m",
    "qp_time_p50": "us",
    "qp_time_p95": "us",
    "qp_time_max": "us",
    "fallbacks": "",
    "failed": "",
}
TIMING = ("qp_time_p50", "qp_time_p95", "qp_time_max")  # machine-dependent


def _mean(x: np.ndarray) -> float:
    return float(np.mean(x)) if np.size(x) else float("nan")


def _max(x: np.ndarray) -> float:
    return float(np.max(x)) if np.size(x) else float("nan")


def _settling(t: np.ndarray, err_norm: np.ndarray) -> float:
    """:func:`wmrf_env.stats.settling_time` at 0.05 m; the episode's end if it never settles."""
    st = settling_time(t, err_norm, SETTLE_TOL)
    return float(t[-1]) if st is None else st


def episode_metrics(
    *,
    t: np.ndarray,
    skip: float,
    leader_error: np.ndarray,
    u: np.ndarray,
    u_max: np.ndarray,
    F: np.ndarray,
    F_hat: np.ndarray | None,
    positions: np.ndarray,
    desired_positions: np.ndarray,
    velocities: np.ndarray,
    formation: np.ndarray,
    slots: np.ndarray,
    bounds: dict,
    failed: bool,
    fail_floor: float,
    qp_times: np.ndarray | None = None,
    fallbacks: int = 0,
    seconds: float | None = None,
) -> dict:
    """Metrics of one episode (formulas in the module docstring).

    Shapes, ``K`` recorded steps (up to the last step of the episode), ``R = 1 + n`` robots:
    ``t`` (K,), ``leader_error`` (K, 3), ``u``/``F``/``F_hat`` (K, 2), ``positions`` (K, R, 2),
    ``desired_positions`` (K, n, 2), ``velocities`` (K, R, 2), ``formation`` (K, n, 3),
    ``slots`` (n, 3). ``seconds``: the episode length (settling time of a failure).
    ``bounds``: ``v``, ``w``, ``rho``, ``psi_dev``, ``beta`` (MPC boxes).
    """
    t = np.asarray(t, dtype=float)
    S = t >= skip - 1e-9
    e = np.hypot(leader_error[:, 0], leader_error[:, 1])
    fe = np.linalg.norm(positions[:, 1:] - desired_positions, axis=-1)  # (K, n)
    n = fe.shape[1]
    m: dict = {
        "leader_rmse": float(np.sqrt(_mean(e[S] ** 2))),
        "leader_max": _max(e[S]),
        "settling_time": _settling(t, e),
        "formation_rmse_per": [float(np.sqrt(_mean(fe[S, i] ** 2))) for i in range(n)],
        "formation_max_per": [_max(fe[S, i]) for i in range(n)],
        "effort": _mean(np.sum(u[S] ** 2, axis=1)),
    }
    SS = S[1:] & S[:-1]
    m["chattering"] = _mean(np.sum(np.abs(np.diff(u, axis=0))[SS], axis=1))
    if F_hat is None:
        m["estimate_rmse"] = float("nan")
    else:
        m["estimate_rmse"] = float(np.sqrt(_mean(np.sum((F_hat[S] - F[S]) ** 2, axis=1))))
    v, w = velocities[..., 0], velocities[..., 1]
    bad = np.any((v < bounds["v"][0] - 1e-9) | (v > bounds["v"][1] + 1e-9), axis=1)
    bad |= np.any((w < bounds["w"][0] - 1e-9) | (w > bounds["w"][1] + 1e-9), axis=1)
    if n:
        rho, psi, beta = formation[..., 0], formation[..., 1], formation[..., 2]
        dpsi = np.abs(np.angle(np.exp(1j * (psi - slots[None, :, 1]))))
        bad |= np.any((rho < bounds["rho"][0] - 1e-9) | (rho > bounds["rho"][1] + 1e-9), axis=1)
        bad |= np.any(dpsi > bounds["psi_dev"] + 1e-9, axis=1)
        bad |= np.any((beta < bounds["beta"][0] - 1e-9) | (beta > bounds["beta"][1] + 1e-9), 1)
    m["constraint_violation"] = _mean(bad.astype(float))
    m["saturation"] = _mean(np.any(np.abs(u) >= 0.999 * np.asarray(u_max), axis=1).astype(float))
    R = positions.shape[1]
    if R > 1:
        i, j = np.triu_indices(R, 1)
        dist = np.linalg.norm(positions[:, i] - positions[:, j], axis=-1)
        m["min_distance"] = float(np.min(dist))
    else:
        m["min_distance"] = float("nan")
    if qp_times is not None and len(qp_times):
        q = np.asarray(qp_times, dtype=float) * 1e6
        m["qp_time_p50"] = float(np.percentile(q, 50))
        m["qp_time_p95"] = float(np.percentile(q, 95))
        m["qp_time_max"] = float(np.max(q))
    else:
        m["qp_time_p50"] = m["qp_time_p95"] = m["qp_time_max"] = float("nan")
    m["fallbacks"] = int(fallbacks)
    m["failed"] = bool(failed)
    if failed:
        m = floor_failure(m, fail_floor, float(t[-1]) if seconds is None else seconds)
    m["formation_rmse"] = _mean(np.asarray(m["formation_rmse_per"]))
    m["formation_max"] = _max(np.asarray(m["formation_max_per"]))
    return m


def floor_failure(m: dict, floor: float, seconds: float) -> dict:
    """A failed episode's error metrics floored at ``floor``; settling at ``seconds``."""
    m = dict(m)
    m["failed"] = True
    for k in ("leader_rmse", "leader_max"):
        m[k] = float(np.fmax(m.get(k, np.nan), floor))
    for k in ("formation_rmse_per", "formation_max_per"):
        m[k] = [float(np.fmax(x, floor)) for x in m.get(k, [])]
    m["settling_time"] = float(seconds)
    return m


# -- aggregates ------------------------------------------------------------------------------
def aggregate(groups: Sequence[np.ndarray], n_boot: int = 2000, seed: int = 0) -> dict:
    """Mean and IQM of the pooled episodes with stratified-bootstrap 95 % CIs.

    Non-finite values (a metric a controller does not have) are dropped; an all-NaN metric
    gives NaN statistics and ``n = 0``.
    """
    groups = [np.asarray(g, dtype=float) for g in groups]
    groups = [g[np.isfinite(g)] for g in groups]
    pooled = np.concatenate(groups) if groups else np.zeros(0)
    if pooled.size == 0:
        nan = float("nan")
        return {"n": 0, "mean": nan, "iqm": nan, "mean_ci95": [nan, nan], "iqm_ci95": [nan, nan]}
    return {
        "n": int(pooled.size),
        "mean": float(np.mean(pooled)),
        "iqm": float(iqm(pooled)),
        "mean_ci95": list(stratified_bootstrap_ci(groups, lambda a: a.mean(axis=1), n_boot, seed)),
        "iqm_ci95": list(stratified_bootstrap_ci(groups, lambda a: iqm(a, 1), n_boot, seed)),
    }
