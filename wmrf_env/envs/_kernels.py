"""Compiled (numba) kernels of the formation task's per-step bookkeeping, fused over a batch.

* :func:`actions_kernel`: clip the normalised actions to [-1, 1], flag the clipped ones and
  scale them to physical commands (``ActionScale.to_physical``);
* :func:`outcome_kernel`: the rewards and the termination codes of ``FormationTask.step``;
* :func:`observations_kernel`: the leader's and the followers' observations, clipped to the
  spaces' bounds and cast to float32 (``FormationTask.observations`` without noise).

Each runs the arithmetic of the numpy code in :mod:`wmrf_env.envs.core` in the same order
(that code stays the reference; ``tests/test_kernels.py`` compares them). A step of a single
env is otherwise some fifty numpy calls on 2- to 12-element arrays, each costing more than
the arithmetic it does.
"""

from __future__ import annotations

import math

import numpy as np

from wmrf_env._compiled import jit as _jit


@_jit
def actions_kernel(actions, lcen, lhalf, fcen, fhalf, a, clipped, lcmd, fcmd):
    """``a = clip(actions, -1, 1)`` (B, 1+n, 2), ``clipped = any(a != actions, -1)``.

    ``lcmd`` (B, 2) and ``fcmd`` (B, n, 2) are ``center + half * a`` of the leader's and the
    followers' action scales.
    """
    B, m = actions.shape[0], actions.shape[1]
    for b in range(B):
        for i in range(m):
            c = False
            for j in range(2):
                x = actions[b, i, j]
                y = x
                if y < -1.0:
                    y = -1.0
                if y > 1.0:
                    y = 1.0
                a[b, i, j] = y
                c = c or (y != x)
                if i == 0:
                    lcmd[b, j] = lcen[j] + lhalf[j] * y
                else:
                    fcmd[b, i - 1, j] = fcen[j] + fhalf[j] * y
            clipped[b, i] = c


@_jit
def outcome_kernel(e, fe, X, finite, a, pars, rewards, codes):
    """Rewards (B, 1+n) and termination codes (B,) after a step.

    ``pars = [dt, w_theta, w_u, max_tracking_error, rho_lo, rho_hi]``. The leader's reward is
    ``-dt (e_x^2 + e_y^2 + w_th e_th^2 + w_u |a|^2)``, a follower's
    ``-dt (e_rho^2 + w_th (e_psi^2 + e_beta^2) + w_u |a|^2)``. The code is 3 for a non-finite
    state, else 1 when the leader's position error exceeds the limit, else 2 when a
    follower's ``rho`` leaves the limits, else 0.
    """
    dt, wt, wu, max_err, lo, hi = pars[0], pars[1], pars[2], pars[3], pars[4], pars[5]
    B, n = fe.shape[0], fe.shape[1]
    for b in range(B):
        eff = a[b, 0, 0] * a[b, 0, 0] + a[b, 0, 1] * a[b, 0, 1]
        ex, ey, et = e[b, 0], e[b, 1], e[b, 2]
        rewards[b, 0] = -dt * (ex * ex + ey * ey + wt * (et * et) + wu * eff)
        lost = False
        for i in range(n):
            eff = a[b, 1 + i, 0] * a[b, 1 + i, 0] + a[b, 1 + i, 1] * a[b, 1 + i, 1]
            r0, r1, r2 = fe[b, i, 0], fe[b, i, 1], fe[b, i, 2]
            rewards[b, 1 + i] = -dt * (r0 * r0 + wt * (r1 * r1 + r2 * r2) + wu * eff)
            rho = X[b, i, 0]
            lost = lost or rho < lo or rho > hi
        if not finite[b]:
            codes[b] = 3
        elif math.hypot(ex, ey) > max_err:
            codes[b] = 1
        elif lost:
            codes[b] = 2
        else:
            codes[b] = 0


@_jit
def _clip32(x, lo, hi):
    y = x
    if y < lo:
        y = lo
    if y > hi:
        y = hi
    return y


@_jit
def observations_kernel(
    leader, e, ref_vel, ahead_vel, tfrac, seen, followers, ferr, slots, prev,
    llo, lhi, flo, fhi, lo, fo,
):  # fmt: skip
    """The leader's (B, 12) and the followers' (B, n, 12) observations, float32 outputs.

    ``leader`` (B, 6) and ``followers`` (B, n, 6) robot states, ``e`` (B, 3) the leader's
    world-frame error, ``ref_vel`` / ``ahead_vel`` (B, 2) the reference's velocity now and
    ahead, ``tfrac`` (B,) ``t / episode_seconds``, ``seen`` (B, 6) the leader as the followers
    hold it, ``ferr`` (B, n, 3) the formation error to it, ``slots`` (n, 3), ``prev``
    (B, 1+n, 2) the previous actions; each value is clipped to ``[llo, lhi]`` (leader) or
    ``[flo, fhi]`` (followers) before the cast.
    """
    B, n = followers.shape[0], followers.shape[1]
    tmp = np.empty(12)
    for b in range(B):
        th = leader[b, 2]
        c, s = math.cos(th), math.sin(th)
        tmp[0] = c * e[b, 0] + s * e[b, 1]
        tmp[1] = -s * e[b, 0] + c * e[b, 1]
        tmp[2] = e[b, 2]
        tmp[3], tmp[4] = leader[b, 4], leader[b, 5]
        tmp[5], tmp[6] = ref_vel[b, 0], ref_vel[b, 1]
        tmp[7], tmp[8] = ahead_vel[b, 0], ahead_vel[b, 1]
        tmp[9], tmp[10] = prev[b, 0, 0], prev[b, 0, 1]
        tmp[11] = tfrac[b]
        for k in range(12):
            lo[b, k] = _clip32(tmp[k], llo[k], lhi[k])
        for i in range(n):
            tmp[0], tmp[1], tmp[2] = ferr[b, i, 0], ferr[b, i, 1], ferr[b, i, 2]
            tmp[3], tmp[4] = followers[b, i, 4], followers[b, i, 5]
            tmp[5], tmp[6] = seen[b, 4], seen[b, 5]
            tmp[7], tmp[8], tmp[9] = slots[i, 0], slots[i, 1], slots[i, 2]
            tmp[10], tmp[11] = prev[b, 1 + i, 0], prev[b, 1 + i, 1]
            for k in range(12):
                fo[b, i, k] = _clip32(tmp[k], flo[k], fhi[k])
