"""Scalar fast path of :func:`wmrf_env.robots.velocity_loop.leader_period` for one unbatched robot.

Numpy's per-call overhead dominates an inner loop on 2-vectors (about 50 us per 1 ms step),
so for a single robot with a time-only disturbance (precomputed for the period by numpy)
the same arithmetic runs on Python floats: eqs. (24), (26), (27) and the RK4 step of
:func:`wmrf_env.dynamics.step_robot`, in the same order of operations. Tests check it
against the batched numpy path.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from wmrf_env.robots.velocity_loop import LogSink


def _sgn(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def leader_period_scalar(
    robot: np.ndarray,
    E: np.ndarray,
    F_hat: np.ndarray,
    vd_all: np.ndarray,
    zd_all: np.ndarray,
    slope: np.ndarray,
    F_time: np.ndarray,
    atsmc,
    plant,
    torque_offset: np.ndarray | None,
    actuator_limit: np.ndarray | None,
    log: Mapping[str, LogSink] | None,
    log_start: int,
):
    cfg = atsmc.config
    dt = cfg.dt
    h = dt
    g0, g1 = cfg.gamma
    N0, N1 = cfg.N
    Kw0, Kw1 = cfg.K_w
    Kv0, Kv1 = cfg.K_v
    mu0, mu1 = cfg.mu
    D0, D1 = (float(x) for x in atsmc.D)
    DN0, DN1 = (float(x) for x in atsmc.DN)
    phi = cfg.boundary_layer
    adapt = cfg.adaptation
    aw = cfg.anti_windup
    umax = cfg.u_max
    um0, um1 = umax if umax is not None else (math.inf, math.inf)
    fm0, fm1 = cfg.F_hat_max
    off0, off1 = (0.0, 0.0) if torque_offset is None else (float(x) for x in torque_offset)
    has_off = torque_offset is not None
    has_lim = actuator_limit is not None
    al0, al1 = (math.inf, math.inf)
    if actuator_limit is not None:
        al0, al1 = (float(x) for x in actuator_limit)
    pd = float(plant.d)
    P0, P1 = (float(x) for x in plant.inertia_diag)
    zdd0, zdd1 = float(slope[0]), float(slope[1])
    x, y, th, xv, v, w = (float(q) for q in robot)
    E0, E1 = float(E[0]), float(E[1])
    Fh0, Fh1 = float(F_hat[0]), float(F_hat[1])
    vd_l = vd_all.tolist()
    zd_l = zd_all.tolist()
    F_l = F_time.tolist()
    n = len(vd_l)
    keep = log is not None
    r_u, r_ur, r_s, r_fh, r_vel = [], [], [], [], []
    cos, sin = math.cos, math.sin
    for j in range(n):
        vd0, vd1 = vd_l[j]
        zd0, zd1 = zd_l[j]
        e0 = xv - zd0
        e1 = th - zd1
        ed0 = v - vd0
        ed1 = w - vd1
        Ed0 = _sgn(e0) * abs(e0) ** g0  # eq. (24)
        Ed1 = _sgn(e1) * abs(e1) ** g1
        s0 = ed0 + N0 * E0
        s1 = ed1 + N1 * E1
        if phi > 0.0:
            sw0 = min(max(s0 / phi, -1.0), 1.0)
            sw1 = min(max(s1 / phi, -1.0), 1.0)
        else:
            sw0, sw1 = _sgn(s0), _sgn(s1)
        ur0 = -Kw0 * s0 - Kv0 * sw0 + D0 * zdd0 - DN0 * Ed0 + Fh0  # eq. (26)
        ur1 = -Kw1 * s1 - Kv1 * sw1 + D1 * zdd1 - DN1 * Ed1 + Fh1
        u0 = min(max(ur0, -um0), um0)
        u1 = min(max(ur1, -um1), um1)
        sat0 = u0 != ur0
        sat1 = u1 != ur1
        E0 = E0 + dt * Ed0
        E1 = E1 + dt * Ed1
        if adapt:
            dF0 = -dt * mu0 * s0  # eq. (27)
            dF1 = -dt * mu1 * s1
            if aw == "conditional":
                dF0 = 0.0 if sat0 else dF0
                dF1 = 0.0 if sat1 else dF1
            Fh0 = Fh0 + dF0
            Fh1 = Fh1 + dF1
            if aw == "projection":
                Fh0 = min(max(Fh0, -fm0), fm0)
                Fh1 = min(max(Fh1, -fm1), fm1)
        if has_off:
            u0 = min(max(u0 + off0, -um0), um0)
            u1 = min(max(u1 + off1, -um1), um1)
        if has_lim:
            u0 = min(max(u0, -al0), al0)
            u1 = min(max(u1, -al1), al1)
        F0, F1 = F_l[j]
        if keep:
            r_u.append((u0, u1))
            r_ur.append((ur0, ur1))
            r_s.append((s0, s1))
            r_fh.append((Fh0, Fh1))
            r_vel.append((v, w))
        # RK4 of (2)+(22) with u, F held (dynamics.step_robot, method="rk4").
        a0 = (u0 - F0) / P0
        a1 = (u1 - F1) / P1
        vm = v + (0.5 * h) * a0
        wm = w + (0.5 * h) * a1
        v1 = v + h * a0
        w1 = w + h * a1
        c, s = cos(th), sin(th)
        dw = pd * w
        k1x, k1y, k1t = v * c - dw * s, v * s + dw * c, w
        th2 = th + (0.5 * h) * k1t
        c, s = cos(th2), sin(th2)
        dw = pd * wm
        k2x, k2y, k2t = vm * c - dw * s, vm * s + dw * c, wm
        th3 = th + (0.5 * h) * k2t
        c, s = cos(th3), sin(th3)
        k3x, k3y, k3t = vm * c - dw * s, vm * s + dw * c, wm
        th4 = th + h * k3t
        c, s = cos(th4), sin(th4)
        dw = pd * w1
        k4x, k4y, k4t = v1 * c - dw * s, v1 * s + dw * c, w1
        x = x + (h / 6.0) * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
        y = y + (h / 6.0) * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
        th = th + (h / 6.0) * (k1t + 2.0 * k2t + 2.0 * k3t + k4t)
        xv = xv + h * v + (0.5 * h * h) * a0
        v, w = v1, w1
    if log is not None:
        sl = slice(log_start, log_start + n)
        log["u"][sl] = r_u
        log["u_raw"][sl] = r_ur
        log["s"][sl] = r_s
        log["F_hat"][sl] = r_fh
        log["F_bar"][sl] = F_time
        log["vel"][sl] = r_vel
        log["vd"][sl] = vd_all
    robot_new = np.array([x, y, th, xv, v, w])
    return robot_new, np.array([E0, E1]), np.array([Fh0, Fh1])
