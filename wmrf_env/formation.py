"""Leader-follower formation geometry, eqs. (5)-(12), batched.

Formation state ``X = [rho, psi, beta]`` of a follower relative to the leader:
``rho`` (m) is the distance from the leader's rear-axle centre ``(x_l - d cos th_l, ...)`` to
the follower's centroid, ``psi`` (rad) the bearing of the follower seen from there, measured
from the leader's heading, and ``beta = th_l - th_f`` (rad). Angles are wrapped to (-pi, pi].
"""

from __future__ import annotations

import numpy as np


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Wrap angles to (-pi, pi] (correction C4 of docs/paper-reproduction.md)."""
    a = np.asarray(a, dtype=float)
    return np.pi - np.remainder(np.pi - a, 2.0 * np.pi)  # remainder in [0, 2 pi)


def poses_to_formation(
    leader_pose: np.ndarray, follower_pose: np.ndarray, d: float | np.ndarray
) -> np.ndarray:
    """Eqs. (6), (7), (10): poses -> ``[rho, psi, beta]``; ``atan2`` replaces ``arctan``."""
    thl = leader_pose[..., 2]
    rx = leader_pose[..., 0] - d * np.cos(thl) - follower_pose[..., 0]  # eq. (6)
    ry = leader_pose[..., 1] - d * np.sin(thl) - follower_pose[..., 1]
    rho = np.hypot(rx, ry)  # eq. (7)
    psi = wrap_angle(np.arctan2(ry, rx) - thl + np.pi)  # eq. (10)
    beta = wrap_angle(thl - follower_pose[..., 2])
    return np.stack([rho, psi, beta], axis=-1)


def formation_to_pose(
    leader_pose: np.ndarray, formation: np.ndarray, d: float | np.ndarray
) -> np.ndarray:
    """Eq. (5): the follower pose placed by ``[rho, psi, beta]`` (theta_f = theta_l - beta)."""
    thl = leader_pose[..., 2]
    rho, psi, beta = formation[..., 0], formation[..., 1], formation[..., 2]
    xf = leader_pose[..., 0] - d * np.cos(thl) + rho * np.cos(psi + thl)
    yf = leader_pose[..., 1] - d * np.sin(thl) + rho * np.sin(psi + thl)
    return np.stack([xf, yf, thl - beta], axis=-1)


def formation_rhs(
    formation: np.ndarray, follower_vel: np.ndarray, leader_vel: np.ndarray, d: float
) -> np.ndarray:
    """Eq. (12): ``X_dot = f(X, u)`` with ``u = [v_f, w_f]`` and the leader's ``[v_l, w_l]``."""
    rho, psi, beta = formation[..., 0], formation[..., 1], formation[..., 2]
    vf, wf = follower_vel[..., 0], follower_vel[..., 1]
    vl, wl = leader_vel[..., 0], leader_vel[..., 1]
    pb = psi + beta
    c, s = np.cos(pb), np.sin(pb)
    rho_dot = vf * c - vl * np.cos(psi) + d * wf * s  # eq. (9)
    psi_dot = (vl * np.sin(psi) - vf * s + d * wf * c) / rho - wl  # eq. (11)
    beta_dot = wl - wf
    return np.stack([rho_dot, psi_dot, beta_dot], axis=-1)


def formation_jacobians(
    formation: np.ndarray, follower_vel: np.ndarray, leader_vel: np.ndarray, d: float
) -> tuple[np.ndarray, np.ndarray]:
    """The printed ``a_ij``, ``b_ij`` (Section 3.2): Jacobians of (12) w.r.t. ``X`` and ``u``.

    Returns ``A`` with shape ``(..., 3, 3)`` and ``B`` with shape ``(..., 3, 2)``.
    """
    rho, psi, beta = formation[..., 0], formation[..., 1], formation[..., 2]
    vf, wf = follower_vel[..., 0], follower_vel[..., 1]
    vl = leader_vel[..., 0]
    pb = psi + beta
    c, s = np.cos(pb), np.sin(pb)
    shape = np.broadcast(rho, vf, vl).shape
    A = np.zeros(shape + (3, 3))
    B = np.zeros(shape + (3, 2))
    A[..., 0, 1] = -vf * s + vl * np.sin(psi) + d * wf * c  # a_12
    A[..., 0, 2] = -vf * s + d * wf * c  # a_13
    A[..., 1, 0] = -(vl * np.sin(psi) - vf * s + d * wf * c) / rho**2  # a_21
    A[..., 1, 1] = (vl * np.cos(psi) - vf * c - d * wf * s) / rho  # a_22
    A[..., 1, 2] = (-vf * c - d * wf * s) / rho  # a_23
    B[..., 0, 0] = c  # b_11
    B[..., 0, 1] = d * s  # b_12
    B[..., 1, 0] = -s / rho  # b_21
    B[..., 1, 1] = d * c / rho  # b_22
    B[..., 2, 1] = -1.0
    return A, B


def formation_error(formation: np.ndarray, desired: np.ndarray) -> np.ndarray:
    """``X - X^d`` with the angle components wrapped."""
    e = np.asarray(formation, dtype=float) - np.asarray(desired, dtype=float)
    return np.concatenate([e[..., :1], wrap_angle(e[..., 1:])], axis=-1)


def slot_distance(error: np.ndarray, slots: np.ndarray) -> np.ndarray:
    """Followers' distances (m) from their slots, from formation errors ``X - X^d`` (..., 3).

    The follower and its slot hang off the same leader point (eq. (5)), so the distance is
    ``|rho e^{i psi} - rho^d e^{i psi^d}|`` with ``rho = rho^d + e_rho`` and ``psi - psi^d =
    e_psi``: the position error that the benchmark's formation RMSE averages.
    """
    rho_d = np.asarray(slots, dtype=float)[..., 0]
    rho = rho_d + error[..., 0]
    sq = rho**2 + rho_d**2 - 2.0 * rho * rho_d * np.cos(error[..., 1])
    return np.sqrt(np.maximum(sq, 0.0))
