"""Compiled (numba) kernels of the inner loops, fused over a batch.

* :func:`leader_period_kernel`: the velocity-tracked robot's period, ``n`` inner steps of the
  ATSMC (24)-(27) with every option of :class:`~wmrf_env.robots.atsmc.ATSMCConfig` and the
  RK4 step of (2)+(22) (:func:`wmrf_env.dynamics.step_robot`), for B robots in one call;
* :func:`kinematic_kernel`: RK4 substeps of eq. (2) with the velocities held
  (:func:`wmrf_env.dynamics.step_kinematics`).

They run the same arithmetic, in the same order, as the numpy functions named above, which
stay the readable reference; ``tests/test_kernels.py`` compares them. The disturbance enters
as parameter arrays (see :func:`wmrf_env.robots.velocity_loop.compile_disturbance`): the
time-only part of the disturbance, evaluated by its own classes for all inner times of the
period at once, and an optional Coulomb/viscous term ``c tanh(v / v_eps) + b v`` evaluated
inside the kernel at each inner step, with the batch scale of a
:class:`~wmrf_env.disturbances.ScaledDisturbance`.

``WMRF_KERNELS=0`` in the environment (read at import, see :mod:`wmrf_env._compiled`) turns
the kernels off: every caller then takes its numpy path. Without numba the same happens.
"""

from __future__ import annotations

import math

import numpy as np

from wmrf_env._compiled import jit as _jit
from wmrf_env._compiled import jit_inline as _jit_inline

#: anti-windup modes of the kernel, by ATSMCConfig.anti_windup
AW_MODES = {"none": 0, "projection": 1, "conditional": 2}
#: the log keys of velocity_loop.INNER_LOG_KEYS, in the kernel's order
LOG_KEYS = ("u", "u_raw", "s", "F_hat", "F_bar", "vel", "vd")


@_jit
def _sgn(x):
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else (x if x != x else 0.0))


@_jit_inline
def _power(m, g):
    """``m ** g`` for ``m >= 0`` or NaN; ``g = 1/2`` by ``sqrt`` (see ``atsmc.sig``)."""
    return math.sqrt(m) if g == 0.5 else m**g


@_jit
def _clip(x, lo, hi):  # NaN passes through, as np.clip
    return lo if x < lo else (hi if x > hi else x)


@_jit
def _log(logbuf, slot, j, b, x0, x1):
    """Record ``(x0, x1)`` at inner step ``j`` of robot ``b`` in ``logbuf[slot]`` (-1: none)."""
    if slot >= 0:
        logbuf[slot, j, b, 0] = x0
        logbuf[slot, j, b, 1] = x1


@_jit_inline
def _bump_arg(centre, w, t):
    """A Gaussian bump's exponent ``-(t - centre)^2 / (2 w^2)`` (GaussianBumps' formula)."""
    return -((t - centre) ** 2) / (2.0 * w**2)


@_jit_inline
def _bump(amp, centre, w, t):
    """``amp exp(-(t - centre)^2 / (2 w^2))`` (GaussianBumps), no ``exp`` where it is known.

    ``exp`` of an argument below -746 is 0.0 in double precision (it rounds to zero), and
    of an argument <= 0 a finite value, so there (and for a zero amplitude) the term is
    ``amp * 0.0``: the same number as evaluating it, signed zeros, infinities and NaN
    included.
    """
    arg = _bump_arg(centre, w, t)
    if arg < -746.0 or (amp == 0.0 and arg <= 0.0):
        return amp * 0.0
    return amp * math.exp(arg)


#: ``exp(-50)`` (1.93e-22) rounded up, with room (3.5 %) for the relative rounding of ``exp``,
#: the products and the sums of normal numbers
_EXP_M50_UP = 2e-22


@_jit_inline
def _bumps_vanish(tp, b, ch, k0, K, t, F):
    """Whether ``F + (bumps k0 .. k0 + K - 1 at t)`` is ``F`` exactly, without ``exp``.

    True when ``|F| >= 2^-960``, each bump's argument is at most -50 (so its term is at most
    ``|amp| exp(-50)``) and the terms' bound ``sum |amp| * 2e-22`` (finite) is at most
    ``|F| 2^-55``. That bound is below half the spacing of the doubles next to ``F`` (for
    ``2^e <= |F| < 2^(e+1)`` the smaller spacing is ``2^(e-53)``, and
    ``|F| 2^-55 < 2^(e-54)``), so round-to-nearest returns ``F`` itself. The floor on ``|F|``
    keeps ``|F| 2^-55`` normal: subnormal terms round to multiples of ``2^-1074`` (an
    absolute error up to ``2^-1075`` each, which near ``|F| = 2^-1020`` could double a term
    and reach a tie), far below the bound's margin above it. Infinite or NaN amplitudes and
    a zero or tiny ``F`` are never skipped.
    """
    if not (abs(F) >= 2.0**-960):  # zero, tiny or NaN
        return False
    s = 0.0
    for k in range(k0, k0 + K):
        arg = _bump_arg(tp[b, ch, k, 1], tp[b, ch, k, 2], t)
        if not (arg <= -50.0):  # NaN included
            return False
        s += abs(tp[b, ch, k, 0])
    return math.isfinite(s) and s * _EXP_M50_UP <= abs(F) * 2.0**-55


@_jit_inline
def _time_terms(leaves, tp, b, ch, t):
    """Channel ``ch`` of robot ``b``'s time-only terms at ``t``, summed left to right.

    The formulas of ConstantDisturbance, SinusoidDisturbance and GaussianBumps. A leaf of
    bumps whose terms cannot change the sum so far (:func:`_bumps_vanish`) is not
    evaluated: the sum is the same number. Inlined into the kernels (measured 13 % faster
    leader inner steps than a call, 165 vs 144 ns per robot-step at B = 1024).
    """
    F = 0.0
    for i in range(leaves.shape[0]):
        kind, k0, K = leaves[i, 0], leaves[i, 1], leaves[i, 2]
        if kind == 2 and i > 0 and _bumps_vanish(tp, b, ch, k0, K, t, F):
            continue
        if kind == 0:
            x = tp[b, ch, k0, 0]
        elif kind == 1:
            x = tp[b, ch, k0, 0] * math.sin(tp[b, ch, k0, 1] * t + tp[b, ch, k0, 2])
            for k in range(k0 + 1, k0 + K):
                x += tp[b, ch, k, 0] * math.sin(tp[b, ch, k, 1] * t + tp[b, ch, k, 2])
        else:
            x = _bump(tp[b, ch, k0, 0], tp[b, ch, k0, 1], tp[b, ch, k0, 2], t)
            for k in range(k0 + 1, k0 + K):
                x += _bump(tp[b, ch, k, 0], tp[b, ch, k, 1], tp[b, ch, k, 2], t)
        F = x if i == 0 else F + x
    return F


@_jit_inline
def _disturbance(
    F_time, j, b, t, v, w, time_mode, leaves, tp, cv, cv_eps, has_cv, scale, has_scale
):  # fmt: skip
    """Robot ``b``'s ``F_bar`` at time ``t`` and velocities ``(v, w)`` (step ``j``).

    ``((t_1 + t_2 + ...) + coulomb_viscous) * scale``, as the classes order it; the time-only
    part is ``F_time[j, b]`` (time mode 1), the terms ``leaves``/``tp`` (mode 2) or zero.
    """
    if time_mode == 1:
        F0, F1 = F_time[j, b, 0], F_time[j, b, 1]
    elif time_mode == 2:
        F0 = _time_terms(leaves, tp, b, 0, t)
        F1 = _time_terms(leaves, tp, b, 1, t)
    else:
        F0, F1 = 0.0, 0.0
    if has_cv:
        F0 = F0 + (cv[b, 0] * math.tanh(v / cv_eps) + cv[b, 2] * v)
        F1 = F1 + (cv[b, 1] * math.tanh(w / cv_eps) + cv[b, 3] * w)
    if has_scale:
        F0 = F0 * scale[b]
        F1 = F1 * scale[b]
    return F0, F1


@_jit_inline
def _rk4_plant(x, y, th, xv, v, w, u0, u1, F0, F1, P0, P1, pdb, h):
    """One RK4 step of (2)+(22) with ``u``, ``F_bar`` held (``dynamics.step_robot``).

    Used by the torque kernel and by ``_leader_period`` (inlined: its inner step measured
    the same as with these lines written out, 178 vs 178 ns per robot-step at B = 1024).
    """
    a0 = (u0 - F0) / P0
    a1 = (u1 - F1) / P1
    vm = v + (0.5 * h) * a0
    wm = w + (0.5 * h) * a1
    v1 = v + h * a0
    w1 = w + h * a1
    c, s = math.cos(th), math.sin(th)
    dw = pdb * w
    k1x, k1y, k1t = v * c - dw * s, v * s + dw * c, w
    th2 = th + (0.5 * h) * k1t
    c, s = math.cos(th2), math.sin(th2)
    dw = pdb * wm
    k2x, k2y, k2t = vm * c - dw * s, vm * s + dw * c, wm
    th3 = th + (0.5 * h) * k2t
    c, s = math.cos(th3), math.sin(th3)
    k3x, k3y, k3t = vm * c - dw * s, vm * s + dw * c, wm
    th4 = th + h * k3t
    c, s = math.cos(th4), math.sin(th4)
    dw = pdb * w1
    k4x, k4y, k4t = v1 * c - dw * s, v1 * s + dw * c, w1
    x = x + (h / 6.0) * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
    y = y + (h / 6.0) * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
    th = th + (h / 6.0) * (k1t + 2.0 * k2t + 2.0 * k3t + k4t)
    xv = xv + h * v + (0.5 * h * h) * a0
    return x, y, th, xv, v1, w1


@_jit
def torque_hold_kernel(state, inp, fpars, ipars, F_time, leaves, tp, F_mean):
    """``robots.torque.hold_torque`` on packed arrays, for B robots in one call.

    Torques held over ``substeps`` RK4 substeps of (2)+(22), the disturbance sampled at each
    substep's start. ``state`` (B, 6) in/out; ``inp`` (B, 12): u (2), d (1), inertia
    diagonal (2), t (1), scale (1), coulomb (2), viscous (2); ``fpars``: h (the substep),
    cv_eps; ``ipars``: substeps, time mode, has Coulomb/viscous, has scale. ``F_mean``
    (B, 2) gets the mean disturbance over the substeps.
    """
    h, cv_eps = fpars[0], fpars[1]
    n, time_mode, has_cv, has_scale = ipars[0], ipars[1], ipars[2] != 0, ipars[3] != 0
    cv = inp[:, 8:12]
    scale = inp[:, 7]
    for b in range(state.shape[0]):
        x, y, th, xv, v, w = (
            state[b, 0], state[b, 1], state[b, 2], state[b, 3], state[b, 4], state[b, 5]
        )  # fmt: skip
        u0, u1, pdb, P0, P1, t = inp[b, 0], inp[b, 1], inp[b, 2], inp[b, 3], inp[b, 4], inp[b, 5]
        S0, S1 = 0.0, 0.0
        for j in range(n):
            F0, F1 = _disturbance(
                F_time, j, b, t + j * h, v, w, time_mode, leaves, tp, cv, cv_eps, has_cv,
                scale, has_scale,
            )  # fmt: skip
            S0 += F0
            S1 += F1
            x, y, th, xv, v, w = _rk4_plant(x, y, th, xv, v, w, u0, u1, F0, F1, P0, P1, pdb, h)
        state[b, 0], state[b, 1], state[b, 2] = x, y, th
        state[b, 3], state[b, 4], state[b, 5] = xv, v, w
        F_mean[b, 0], F_mean[b, 1] = S0 / n, S1 / n


@_jit
def _leader_period(
    robot,  # (B, 6) in/out
    E,  # (B, 2) in/out
    F_hat,  # (B, 2) in/out
    z_d0,  # (B, 2)
    vd_prev,  # (B, 2)
    slope,  # (B, 2) eq. (20)'s z''_d
    n,
    dt,
    gains,  # (8, 2): gamma, N, K_w, K_v, D, D N, F_hat_max, mu
    phi,
    adapt,
    aw,
    umax,  # (2,), inf where none
    has_umax,
    offset,  # (B, 2); used when has_off
    has_off,
    alim,  # (B, 2); inf where none
    pd,  # (B,)
    P,  # (B, 2) plant inertia diagonal
    t0,  # (B,) s, the period's start
    time_mode,  # 0: no time-only part, 1: F_time, 2: the terms ``leaves``/``tp``
    F_time,  # (n, B, 2) time-only disturbance evaluated outside (time_mode 1)
    leaves,  # (L, 3) int: kind (0 constant, 1 sinusoids, 2 Gaussian bumps), k0, K
    tp,  # (B, 2, Ktot, 3) the terms' parameters (value | amp, freq, phase | amp, centre, width)
    cv,  # (B, 4): coulomb (2), viscous (2); used when has_cv
    cv_eps,
    has_cv,
    scale,  # (B,) batch scale of a ScaledDisturbance; used when has_scale
    has_scale,
    logbuf,  # (K, n, B, 2): log key i (LOG_KEYS order) goes to logbuf[logidx[i]]
    logidx,  # (7,) ints, -1 where key i is not logged
):
    B = robot.shape[0]
    h = dt
    g0, g1 = gains[0, 0], gains[0, 1]
    N0, N1 = gains[1, 0], gains[1, 1]
    Kw0, Kw1 = gains[2, 0], gains[2, 1]
    Kv0, Kv1 = gains[3, 0], gains[3, 1]
    D0, D1 = gains[4, 0], gains[4, 1]
    DN0, DN1 = gains[5, 0], gains[5, 1]
    fm0, fm1 = gains[6, 0], gains[6, 1]
    um0, um1 = umax[0], umax[1]
    mu0, mu1 = gains[7, 0], gains[7, 1]
    for b in range(B):
        x, y, th, xv, v, w = (
            robot[b, 0],
            robot[b, 1],
            robot[b, 2],
            robot[b, 3],
            robot[b, 4],
            robot[b, 5],
        )
        E0, E1 = E[b, 0], E[b, 1]
        Fh0, Fh1 = F_hat[b, 0], F_hat[b, 1]
        zdd0, zdd1 = slope[b, 0], slope[b, 1]
        p0, p1 = vd_prev[b, 0], vd_prev[b, 1]
        z0, z1 = z_d0[b, 0], z_d0[b, 1]
        pdb = pd[b]
        P0, P1 = P[b, 0], P[b, 1]
        for j in range(n):
            tau = j * dt
            vd0 = p0 + zdd0 * tau  # eq. (20)
            vd1 = p1 + zdd1 * tau
            zd0 = z0 + p0 * tau + 0.5 * zdd0 * tau * tau
            zd1 = z1 + p1 * tau + 0.5 * zdd1 * tau * tau
            e0 = xv - zd0
            e1 = th - zd1
            ed0 = v - vd0
            ed1 = w - vd1
            Ed0 = _sgn(e0) * _power(abs(e0), g0)  # eq. (24)
            Ed1 = _sgn(e1) * _power(abs(e1), g1)
            s0 = ed0 + N0 * E0
            s1 = ed1 + N1 * E1
            if phi > 0.0:
                sw0 = _clip(s0 / phi, -1.0, 1.0)
                sw1 = _clip(s1 / phi, -1.0, 1.0)
            else:
                sw0, sw1 = _sgn(s0), _sgn(s1)
            ur0 = -Kw0 * s0 - Kv0 * sw0 + D0 * zdd0 - DN0 * Ed0 + Fh0  # eq. (26)
            ur1 = -Kw1 * s1 - Kv1 * sw1 + D1 * zdd1 - DN1 * Ed1 + Fh1
            if has_umax:
                u0 = _clip(ur0, -um0, um0)
                u1 = _clip(ur1, -um1, um1)
            else:
                u0, u1 = ur0, ur1
            sat0 = has_umax and u0 != ur0  # as ATSMC.control: nothing saturates without u_max
            sat1 = has_umax and u1 != ur1
            E0 = E0 + dt * Ed0
            E1 = E1 + dt * Ed1
            if adapt:
                dF0 = -dt * mu0 * s0  # eq. (27)
                dF1 = -dt * mu1 * s1
                if aw == 2:  # conditional integration
                    dF0 = 0.0 if sat0 else dF0
                    dF1 = 0.0 if sat1 else dF1
                Fh0 = Fh0 + dF0
                Fh1 = Fh1 + dF1
                if aw == 1:  # projection
                    Fh0 = _clip(Fh0, -fm0, fm0)
                    Fh1 = _clip(Fh1, -fm1, fm1)
            if has_off:
                u0 = u0 + offset[b, 0]
                u1 = u1 + offset[b, 1]
                if has_umax:
                    u0 = _clip(u0, -um0, um0)
                    u1 = _clip(u1, -um1, um1)
            u0 = _clip(u0, -alim[b, 0], alim[b, 0])
            u1 = _clip(u1, -alim[b, 1], alim[b, 1])
            # ((t_1 + t_2 + ...) + coulomb_viscous) * scale, as the classes order it: the
            # lines of _disturbance, written out (with that helper inlined here the inner
            # step measured 4-20 % slower)
            if time_mode == 1:
                F0, F1 = F_time[j, b, 0], F_time[j, b, 1]
            elif time_mode == 2:
                t = t0[b] + tau
                F0 = _time_terms(leaves, tp, b, 0, t)
                F1 = _time_terms(leaves, tp, b, 1, t)
            else:
                F0, F1 = 0.0, 0.0
            if has_cv:
                F0 = F0 + (cv[b, 0] * math.tanh(v / cv_eps) + cv[b, 2] * v)
                F1 = F1 + (cv[b, 1] * math.tanh(w / cv_eps) + cv[b, 3] * w)
            if has_scale:
                F0 = F0 * scale[b]
                F1 = F1 * scale[b]
            _log(logbuf, logidx[0], j, b, u0, u1)
            _log(logbuf, logidx[1], j, b, ur0, ur1)
            _log(logbuf, logidx[2], j, b, s0, s1)
            _log(logbuf, logidx[3], j, b, Fh0, Fh1)
            _log(logbuf, logidx[4], j, b, F0, F1)
            _log(logbuf, logidx[5], j, b, v, w)
            _log(logbuf, logidx[6], j, b, vd0, vd1)
            # RK4 of (2)+(22) with u, F held (dynamics.step_robot, method="rk4")
            x, y, th, xv, v, w = _rk4_plant(x, y, th, xv, v, w, u0, u1, F0, F1, P0, P1, pdb, h)
        robot[b, 0], robot[b, 1], robot[b, 2] = x, y, th
        robot[b, 3], robot[b, 4], robot[b, 5] = xv, v, w
        E[b, 0], E[b, 1] = E0, E1
        F_hat[b, 0], F_hat[b, 1] = Fh0, Fh1


@_jit
def kinematic_kernel(pose, vel, dt, d, substeps):
    """RK4 substeps of eq. (2) in place: ``pose`` (M, 3), ``vel`` (M, 2), ``d`` (M,)."""
    M = pose.shape[0]
    h = dt / substeps
    for m in range(M):
        x, y, th = pose[m, 0], pose[m, 1], pose[m, 2]
        v, w = vel[m, 0], vel[m, 1]
        dw = d[m] * w
        for _ in range(substeps):
            c, s = math.cos(th), math.sin(th)
            k1x, k1y = v * c - dw * s, v * s + dw * c
            th2 = th + 0.5 * h * w
            c, s = math.cos(th2), math.sin(th2)
            k2x, k2y = v * c - dw * s, v * s + dw * c
            k3x, k3y = k2x, k2y  # the stage-3 pose has the stage-2 heading (k2's theta' = w)
            th4 = th + h * w
            c, s = math.cos(th4), math.sin(th4)
            k4x, k4y = v * c - dw * s, v * s + dw * c
            x = x + (h / 6.0) * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
            y = y + (h / 6.0) * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
            th = th + (h / 6.0) * (w + 2.0 * w + 2.0 * w + w)
        pose[m, 0], pose[m, 1], pose[m, 2] = x, y, th


@_jit
def kinematic_robot_kernel(robot, cmd, dt, d, substeps):
    """The kinematic robot's step in place: ``robot`` (M, 6), ``cmd`` (M, 2), ``d`` (M,).

    The pose by :func:`kinematic_kernel`, ``x_v += dt v`` and the velocities set to ``cmd``
    (``KinematicRobot.step``).
    """
    kinematic_kernel(robot[:, 0:3], cmd, dt, d, substeps)
    for m in range(robot.shape[0]):
        robot[m, 3] = robot[m, 3] + dt * cmd[m, 0]
        robot[m, 4], robot[m, 5] = cmd[m, 0], cmd[m, 1]


@_jit
def leader_period_kernel(state, inp, gains, fpars, ipars, F_time, leaves, tp, logbuf, logidx):
    """:func:`_leader_period` on packed arrays: numba's call overhead is per argument.

    ``state`` (B, 10) in/out: robot (6), E (2), F_hat (2); ``inp`` (B, 19):
    z_d0 (2), vd_prev (2), slope (2), torque offset (2), actuator limit (2), d (1), inertia
    diagonal (2), t0 (1), scale (1), coulomb (2), viscous (2); ``fpars``: dt, phi, cv_eps,
    u_max (2); ``ipars``: n, adaptation, anti-windup mode, has u_max, has offset, time mode,
    has Coulomb/viscous, has scale.
    """
    _leader_period(
        state[:, 0:6], state[:, 6:8], state[:, 8:10], inp[:, 0:2], inp[:, 2:4], inp[:, 4:6],
        ipars[0], fpars[0], gains, fpars[1], ipars[1] != 0, ipars[2], fpars[3:5], ipars[3] != 0,
        inp[:, 6:8], ipars[4] != 0, inp[:, 8:10], inp[:, 10], inp[:, 11:13], inp[:, 13],
        ipars[5], F_time, leaves, tp, inp[:, 15:19], fpars[2], ipars[6] != 0, inp[:, 14],
        ipars[7] != 0, logbuf, logidx,
    )  # fmt: skip


@_jit
def wrap(a):
    """``wmrf_env.formation.wrap_angle`` of one angle: ``pi - remainder(pi - a, 2 pi)``."""
    return np.pi - np.remainder(np.pi - a, 2.0 * np.pi)


@_jit
def poses_to_formation_kernel(leader_pose, follower_pose, d, out):
    """``wmrf_env.formation.poses_to_formation`` for (B, 3) leaders and (B, n, 3) followers.

    Eqs. (6), (7), (10) with ``atan2``, in the numpy function's order, into ``out`` (B, n, 3);
    ``d`` (B,) is each leader's centroid offset.
    """
    for b in range(follower_pose.shape[0]):
        thl = leader_pose[b, 2]
        cx = leader_pose[b, 0] - d[b] * math.cos(thl)
        cy = leader_pose[b, 1] - d[b] * math.sin(thl)
        for i in range(follower_pose.shape[1]):
            rx = cx - follower_pose[b, i, 0]  # eq. (6)
            ry = cy - follower_pose[b, i, 1]
            out[b, i, 0] = math.hypot(rx, ry)  # eq. (7)
            out[b, i, 1] = wrap(math.atan2(ry, rx) - thl + math.pi)  # eq. (10)
            out[b, i, 2] = wrap(thl - follower_pose[b, i, 2])


@_jit
def errors_kernel(leader, followers, ref_pose, slots, d, e, X, fe):
    """The engine's derived errors, for B envs in one call.

    ``e = q_l - q_r`` (B, 3), theta wrapped; the formation states ``X`` (B, n, 3) by
    :func:`poses_to_formation_kernel`; ``fe = X - X^d`` with its angles wrapped
    (``wmrf_env.formation.formation_error``). ``leader`` (B, 6) and ``followers`` (B, n, 6)
    are robot states, ``slots`` (n, 3), ``d`` (B,).
    """
    B = leader.shape[0]
    for b in range(B):
        e[b, 0] = leader[b, 0] - ref_pose[b, 0]
        e[b, 1] = leader[b, 1] - ref_pose[b, 1]
        e[b, 2] = wrap(leader[b, 2] - ref_pose[b, 2])
    poses_to_formation_kernel(leader[:, 0:3], followers[:, :, 0:3], d, X)
    for b in range(B):
        for i in range(X.shape[1]):
            fe[b, i, 0] = X[b, i, 0] - slots[i, 0]
            fe[b, i, 1] = wrap(X[b, i, 1] - slots[i, 1])
            fe[b, i, 2] = wrap(X[b, i, 2] - slots[i, 2])


#: robot kinds of :func:`role_pack_kernel`
ROLE_TORQUE, ROLE_VELOCITY, ROLE_KINEMATIC = 0, 1, 2


@_jit
def _finite_rows(a, per, ok):
    """``ok[m // per] &= all(isfinite(a[m]))`` for the rows of ``a`` (M, k)."""
    for m in range(a.shape[0]):
        for c in range(a.shape[1]):
            if not math.isfinite(a[m, c]):
                ok[m // per] = False


@_jit
def role_pack_kernel(
    rint, T, robot, cmd, E, F_hat, z_d, vd_prev, t, d, P, scale, coul, visc, offset, alim,
    inp, state, o_robot, o_u,
):  # fmt: skip
    """The inputs of one role's model kernel for an env step of its M robots.

    ``rint``: kind (``ROLE_*``), robots per env ``per`` (row m belongs to env ``m // per``;
    ``t`` has one start time per env), has offset, has scale, has Coulomb/viscous. Inputs
    (M rows): ``robot`` (6), ``cmd`` (2), the velocity-tracked robot's carried ``E``,
    ``F_hat``, ``z_d``, ``vd_prev``; the plant's ``d`` and inertia diagonal ``P``, the
    disturbance's batch ``scale`` and Coulomb/viscous coefficients, the leader's torque
    ``offset`` and the actuator limit ``alim`` (inf where none). Fills the packed ``inp``
    of :func:`torque_hold_kernel` (torque: with the clipped torque, also in ``o_u``, and
    ``o_robot`` the state to step) or ``state`` and ``inp`` of
    :func:`leader_period_kernel` (velocity-tracked), or copies ``robot`` to ``o_robot``
    (kinematic). The caller sends a torque-level robot with a non-finite state to its
    model's numpy loop instead (as the models do).
    """
    kind, per, has_off, has_scale, has_cv = rint[0], rint[1], rint[2], rint[3], rint[4]
    M = robot.shape[0]
    if kind == ROLE_TORQUE:  # TorqueRobot.step, hold_torque's packed inputs
        for m in range(M):
            for c in range(2):
                u = cmd[m, c] + offset[m, c] if has_off else cmd[m, c]
                u = _clip(u, -alim[m, c], alim[m, c])
                o_u[m, c] = u
                inp[m, c] = u
            inp[m, 2], inp[m, 3], inp[m, 4], inp[m, 5] = d[m], P[m, 0], P[m, 1], t[m // per]
            inp[m, 7] = scale[m] if has_scale else 1.0
            for c in range(2):
                inp[m, 8 + c] = coul[m, c] if has_cv else 0.0
                inp[m, 10 + c] = visc[m, c] if has_cv else 0.0
            for c in range(6):
                o_robot[m, c] = robot[m, c]
    elif kind == ROLE_VELOCITY:  # VelocityTrackedRobot.step, _compiled_period's packing
        for m in range(M):
            for c in range(6):
                state[m, c] = robot[m, c]
            for c in range(2):
                state[m, 6 + c], state[m, 8 + c] = E[m, c], F_hat[m, c]
                inp[m, c], inp[m, 2 + c] = z_d[m, c], vd_prev[m, c]
                inp[m, 4 + c] = (cmd[m, c] - vd_prev[m, c]) / T  # eq. (20)
                inp[m, 6 + c] = offset[m, c] if has_off else 0.0
                inp[m, 8 + c] = alim[m, c]
                inp[m, 11 + c] = P[m, c]
                inp[m, 15 + c] = coul[m, c] if has_cv else 0.0
                inp[m, 17 + c] = visc[m, c] if has_cv else 0.0
            inp[m, 10], inp[m, 13] = d[m], t[m // per]
            inp[m, 14] = scale[m] if has_scale else 1.0
    else:  # KinematicRobot.step
        for m in range(M):
            for c in range(6):
                o_robot[m, c] = robot[m, c]


@_jit
def role_finish_kernel(
    rint, T, cmd, z_d, vd_prev, inp, state, logbuf, o_robot, o_E, o_F_hat, o_z_d, o_vd_prev,
    o_u, o_F, ok,
):  # fmt: skip
    """The rest of the step after the model kernel (see :func:`role_pack_kernel`).

    Velocity-tracked: the new state from ``state``, ``z_d`` at the step's end, the command
    as ``vd_prev``, and the means of the applied torque and the disturbance over the inner
    steps from ``logbuf`` (2, n, M, 2) (np.add.reduce's sum, then the division);
    kinematic: zero input and disturbance. Then ``ok[env] &= finite`` over everything the
    robots carry.
    """
    kind, per = rint[0], rint[1]
    M = o_robot.shape[0]
    if kind == ROLE_VELOCITY:
        n = logbuf.shape[1]
        for m in range(M):
            for c in range(6):
                o_robot[m, c] = state[m, c]
            for c in range(2):
                o_E[m, c], o_F_hat[m, c] = state[m, 6 + c], state[m, 8 + c]
                p, slope = vd_prev[m, c], inp[m, 4 + c]
                o_z_d[m, c] = z_d[m, c] + p * T + 0.5 * slope * T * T
                o_vd_prev[m, c] = cmd[m, c]
                su, sf = logbuf[0, 0, m, c], logbuf[1, 0, m, c]
                for j in range(1, n):
                    su += logbuf[0, j, m, c]
                    sf += logbuf[1, j, m, c]
                o_u[m, c], o_F[m, c] = su / n, sf / n
        _finite_rows(o_E, per, ok)
        _finite_rows(o_F_hat, per, ok)
        _finite_rows(o_z_d, per, ok)
        _finite_rows(o_vd_prev, per, ok)
    elif kind == ROLE_KINEMATIC:
        for m in range(M):
            o_u[m, 0] = o_u[m, 1] = o_F[m, 0] = o_F[m, 1] = 0.0
    _finite_rows(o_robot, per, ok)
