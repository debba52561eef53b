"""Compiled (numba) condensing of the MPC's QPs, eqs. (16)-(18), for Q QPs in one call.

:func:`condense_qp` computes what :class:`baselines.mpc.Condenser` and
``BatchedMPC._build_qp`` compute with numpy (the readable reference, used where the kernels
are off or the output weight is not diagonal): with the augmented state
``xbar = [x_err, u_prev]``, ``Abar = [[A_T, B_T], [0, I]]``, ``Bbar = [B_T; I]`` and
``wbar = [w_T; 0]``,

* the free response ``Lam xbar + Gam`` with ``Lam_j = Cbar Abar^(j+1)`` and
  ``Gam_j = sum_(k<=j) Cbar Abar^k wbar``;
* ``Psi[3j + r, 2i + c] = (Cbar Abar^(j-i) Bbar)[r, c]`` for ``j >= i``, else 0;
* ``H = 2 (Psi' diag(q) Psi + Rbar)`` and ``g = 2 (diag(q) Psi)' free``.

The sums run in a fixed order (not BLAS's), so results agree with the numpy path to
rounding (``tests/test_kernels.py`` checks 1e-12 relative on the QP data).
"""

from __future__ import annotations

import math

import numpy as np

from wmrf_env._compiled import jit
from wmrf_env.robots._kernels import wrap as _wrap


@jit
def condense_qp(A_T, B_T, w_T, x_err, u_prev, Np, Nc, qdiag, Rbar, Psi, free, H, g):
    """Fill ``Psi`` (Q, 3Np, 2Nc), ``free`` (Q, 3Np), ``H`` (Q, 2Nc, 2Nc), ``g`` (Q, 2Nc).

    ``xbar = [x_err, u_prev]`` (Q, 3 + 2) is the augmented state.

    ``qdiag`` (3Np,) is the diagonal of ``Qbar``, the same 3 weights in every output block.
    ``Psi`` is block Toeplitz (its block ``(j, i)`` is ``M_(j-i) = Cbar Abar^(j-i) Bbar``), so
    the block ``(i_a, i_b)``, ``i_a <= i_b``, of ``Psi' Qbar Psi`` is
    ``sum_(k=0)^(Np-1-i_b) M_(k+i_b-i_a)' diag(q) M_k``: one running sum per block distance,
    in the order of the rows of ``Psi``.
    """
    Q = A_T.shape[0]
    Ab = np.zeros((5, 5))
    Bb = np.zeros((5, 2))
    wb = np.zeros(5)
    Pw = np.zeros((5, 5))
    Pn = np.zeros((5, 5))
    M = np.zeros((Np, 3, 2))
    S = np.zeros((Np, 2, 2))  # running sums of one block distance, by their last k
    q0, q1, q2 = qdiag[0], qdiag[1], qdiag[2]
    for q in range(Q):
        Ab[:] = 0.0
        Bb[:] = 0.0
        wb[:] = 0.0
        for r in range(3):
            for c in range(3):
                Ab[r, c] = A_T[q, r, c]
            for c in range(2):
                Ab[r, 3 + c] = B_T[q, r, c]
                Bb[r, c] = B_T[q, r, c]
            wb[r] = w_T[q, r]
        Ab[3, 3] = 1.0
        Ab[4, 4] = 1.0
        Bb[3, 0] = 1.0
        Bb[4, 1] = 1.0
        Pw[:] = 0.0
        for r in range(5):
            Pw[r, r] = 1.0
        gam0 = 0.0
        gam1 = 0.0
        gam2 = 0.0
        for j in range(Np):
            # CA_j = rows 0..2 of Abar^j (in Pw): M_j = CA_j Bbar, Gam_j += CA_j wbar
            for r in range(3):
                for c in range(2):
                    acc = 0.0
                    for k in range(5):
                        acc += Pw[r, k] * Bb[k, c]
                    M[j, r, c] = acc
            acc0 = 0.0
            acc1 = 0.0
            acc2 = 0.0
            for k in range(5):
                acc0 += Pw[0, k] * wb[k]
                acc1 += Pw[1, k] * wb[k]
                acc2 += Pw[2, k] * wb[k]
            gam0 += acc0
            gam1 += acc1
            gam2 += acc2
            # Abar^(j+1) = Abar^j Abar; its rows 0..2 are Lam_j (rows 3, 4 stay [0, I])
            for r in range(3):
                for c in range(5):
                    acc = 0.0
                    for k in range(5):
                        acc += Pw[r, k] * Ab[k, c]
                    Pn[r, c] = acc
            for r in range(3):
                for c in range(5):
                    Pw[r, c] = Pn[r, c]
            for r in range(3):
                acc = 0.0
                for k in range(5):
                    acc += Pw[r, k] * (x_err[q, k] if k < 3 else u_prev[q, k - 3])
                free[q, 3 * j + r] = acc + (gam0 if r == 0 else (gam1 if r == 1 else gam2))
        for j in range(Np):
            for r in range(3):
                row = 3 * j + r
                for i in range(Nc):
                    if j >= i:
                        Psi[q, row, 2 * i] = M[j - i, r, 0]
                        Psi[q, row, 2 * i + 1] = M[j - i, r, 1]
                    else:
                        Psi[q, row, 2 * i] = 0.0
                        Psi[q, row, 2 * i + 1] = 0.0
        # H = 2 (Psi' Qbar Psi + Rbar): block distance dd = i_b - i_a
        for dd in range(Nc):
            for ca in range(2):
                for cb in range(2):
                    acc = 0.0
                    for k in range(Np - dd):
                        x = M[k + dd]
                        y = M[k]
                        acc += x[0, ca] * (q0 * y[0, cb])
                        acc += x[1, ca] * (q1 * y[1, cb])
                        acc += x[2, ca] * (q2 * y[2, cb])
                        S[k, ca, cb] = acc
            for ia in range(Nc - dd):
                ib = ia + dd
                last = Np - 1 - ib
                for ca in range(2):
                    for cb in range(2):
                        if dd == 0 and cb < ca:
                            continue  # the upper triangle of the diagonal block is enough
                        a = 2 * ia + ca
                        b = 2 * ib + cb
                        acc = S[last, ca, cb]
                        H[q, a, b] = 2.0 * (acc + Rbar[a, b])
                        H[q, b, a] = 2.0 * (acc + Rbar[b, a])
        for ia in range(Nc):
            for ca in range(2):
                acc = 0.0
                for j in range(ia, Np):
                    x = M[j - ia]
                    acc += (q0 * x[0, ca]) * free[q, 3 * j]
                    acc += (q1 * x[1, ca]) * free[q, 3 * j + 1]
                    acc += (q2 * x[2, ca]) * free[q, 3 * j + 2]
                g[q, 2 * ia + ca] = 2.0 * acc


@jit
def daqp_arrays(
    Psi, free, Hz, gz, u_lo, u_hi, u_prev, y_lo, y_hi, du_max, Np, Nc, soft, slack_weight,
    fill_fixed, H, f, A, bu, bl, finite,
):  # fmt: skip
    """The QPs of ``BatchedMPC._build_qp`` in DAQP's layout, for every QP.

    ``H`` (Q, nvar, nvar), ``f`` (Q, nvar); ``A`` (Q, n_general, nvar) holds the general
    rows (input box through ``Ibar``, then the soft output rows ``Psi dU +/- eps`` of (18));
    ``bu``/``bl`` (Q, n_simple + n_general) the bounds in DAQP's order (the increment box and
    ``eps >= 0`` as simple bounds first). ``u_lo``/``u_hi`` (Q, 2) are the input box, ``u_prev``
    (Q, 2) the previous input, ``y_lo``/``y_hi`` (Q, 3) the output box (used when ``soft``).
    ``finite`` (Q,) marks QPs whose data is finite (bounds may be infinite, not NaN).
    The entries that never change (the ``Ibar`` rows, the slack column, the increment and
    slack bounds) are written when ``fill_fixed``: once per set of buffers.
    """
    Q = Psi.shape[0]
    nz = 2 * Nc
    ny = 3 * Np
    nvar = nz + (1 if soft else 0)
    ns = nvar  # simple bounds: dU box (and eps)
    for q in range(Q):
        ok = True
        for row in range(ny):
            for b in range(nz):
                ok = ok and math.isfinite(Psi[q, row, b])
        if fill_fixed:
            for a in range(nvar):
                for b in range(nvar):
                    H[q, a, b] = 0.0
                f[q, a] = 0.0
        for a in range(nz):
            for b in range(nz):
                v = Hz[q, a, b]
                H[q, a, b] = v
                ok = ok and math.isfinite(v)
            f[q, a] = gz[q, a]
            ok = ok and math.isfinite(gz[q, a])
        if soft and fill_fixed:
            H[q, nz, nz] = 2.0 * slack_weight
        # simple bounds: the increment box, then eps in [0, inf)
        if fill_fixed:
            for a in range(nz):
                bu[q, a] = du_max[a % 2]
                bl[q, a] = -du_max[a % 2]
            if soft:
                bu[q, nz] = math.inf
                bl[q, nz] = 0.0
        # general rows: the input box through Ibar (block lower-triangular ones)
        for i in range(Nc):
            for c in range(2):
                r = 2 * i + c
                if fill_fixed:
                    for b in range(nvar):
                        A[q, r, b] = 0.0
                    for k in range(i + 1):
                        A[q, r, 2 * k + c] = 1.0
                hi = u_hi[q, c] - u_prev[q, c]
                lo = u_lo[q, c] - u_prev[q, c]
                bu[q, ns + r] = hi
                bl[q, ns + r] = lo
                ok = ok and not (math.isnan(hi) or math.isnan(lo))
        if soft:
            for row in range(ny):
                r1 = nz + row
                r2 = nz + ny + row
                for b in range(nz):
                    v = Psi[q, row, b]
                    A[q, r1, b] = v
                    A[q, r2, b] = v
                fr = free[q, row]
                bl[q, ns + r1] = y_lo[q, row % 3] - fr
                bu[q, ns + r2] = y_hi[q, row % 3] - fr
                if fill_fixed:
                    A[q, r1, nz] = 1.0
                    A[q, r2, nz] = -1.0
                    bu[q, ns + r1] = math.inf
                    bl[q, ns + r2] = -math.inf
                ok = ok and not (math.isnan(bl[q, ns + r1]) or math.isnan(bu[q, ns + r2]))
        finite[q] = ok


@jit
def post_solve(
    x, status, accepted, act, plan, has_plan, plan_age, u_prev, u_stop, u_lo, u_hi, du_max,
    Psi, free, soft, cmd, pred, slack, label, moved,
):  # fmt: skip
    """After the solves: the plan update, fallbacks and projection of ``BatchedMPC``.

    ``x`` (Q, nvar) the solutions (NaN where none), ``status`` (Q,) their statuses, used where
    they are among the ``accepted`` codes;
    fills ``cmd`` (Q, 2, the deviation commands; ``u_prev`` where not ``act``), ``pred``
    (Q, 3Np), ``slack`` (Q,), ``label`` (0 none, 1 shifted plan, 2 safe stop) and ``moved``;
    updates ``plan`` (Q, Nc, 2), ``has_plan``, ``plan_age``.
    """
    Q, Nc = plan.shape[0], plan.shape[1]
    nz = 2 * Nc
    ny = free.shape[1]
    for q in range(Q):
        ok = False
        for code in accepted:
            ok = ok or status[q] == code
        ok = ok and act[q]
        if ok:
            for a in range(nz):
                if not math.isfinite(x[q, a]):
                    ok = False
        for row in range(ny):
            acc = 0.0
            if ok:
                for b in range(nz):
                    acc += Psi[q, row, b] * x[q, b]
            pred[q, row] = free[q, row] + acc
        slack[q] = x[q, nz] if (soft and ok) else 0.0
        du0, du1 = 0.0, 0.0
        label[q] = 0
        if ok:
            for i in range(Nc):
                plan[q, i, 0] = x[q, 2 * i]
                plan[q, i, 1] = x[q, 2 * i + 1]
            has_plan[q] = True
            plan_age[q] = 0
            du0, du1 = plan[q, 0, 0], plan[q, 0, 1]
        elif act[q]:
            if has_plan[q] and plan_age[q] + 1 < Nc:
                plan_age[q] += 1
                du0, du1 = plan[q, plan_age[q], 0], plan[q, plan_age[q], 1]
                label[q] = 1
            else:
                has_plan[q] = False
                du0 = u_stop[q, 0] - u_prev[q, 0]
                du1 = u_stop[q, 1] - u_prev[q, 1]
                label[q] = 2
        # clip the increment to the rate box, then the command to the input box (15)
        d0 = min(max(du0, -du_max[0]), du_max[0])
        d1 = min(max(du1, -du_max[1]), du_max[1])
        c0 = min(max(u_prev[q, 0] + d0, u_lo[q, 0]), u_hi[q, 0])
        c1 = min(max(u_prev[q, 1] + d1, u_lo[q, 1]), u_hi[q, 1])
        moved[q] = abs(c0 - (u_prev[q, 0] + du0)) > 1e-6 or abs(c1 - (u_prev[q, 1] + du1)) > 1e-6
        if act[q]:
            cmd[q, 0], cmd[q, 1] = c0, c1
        else:
            cmd[q, 0], cmd[q, 1] = u_prev[q, 0], u_prev[q, 1]


@jit
def leader_period_data(
    pose, ref_pose, ref_vel, d, include_d, T, u_abs, u_min, u_max,
    A_T, B_T, w_T, x_err, u_prev, u_lo, u_hi, u_stop,
):  # fmt: skip
    """One period's QP data of ``BatchedLeaderMPC`` (forward Euler), for every leader.

    What ``leader_linearisation`` and ``_discretise_batch`` compute, in the same order:
    the point-mass model linearised at the reference pose ``ref_pose`` (Q, 3) and velocity
    ``ref_vel`` (Q, 2) (with the offset ``d`` (Q,) when ``include_d`` and some ``d != 0``),
    ``A_T = I + T A``, ``B_T = T B``, ``w_T = T w``; the error ``pose - ref_pose`` with its
    angle wrapped; and the previous input ``u_abs``, the input box and the zero-velocity
    target as deviations from ``ref_vel``.
    """
    Q = pose.shape[0]
    with_d = False
    if include_d:
        for q in range(Q):
            with_d = with_d or d[q] != 0.0
    for q in range(Q):
        th, vr, wr = ref_pose[q, 2], ref_vel[q, 0], ref_vel[q, 1]
        c, s = math.cos(th), math.sin(th)
        a02, a12 = -vr * s, vr * c
        b01, b11, w0, w1 = 0.0, 0.0, 0.0, 0.0
        if with_d:
            dq = d[q]
            a02 -= dq * wr * c
            a12 -= dq * wr * s
            b01, b11 = -dq * s, dq * c
            w0, w1 = -dq * wr * s, dq * wr * c
        for r in range(3):
            for k in range(3):
                A_T[q, r, k] = 1.0 if r == k else 0.0
        A_T[q, 0, 2] = T * a02
        A_T[q, 1, 2] = T * a12
        B_T[q, 0, 0], B_T[q, 0, 1] = T * c, T * b01
        B_T[q, 1, 0], B_T[q, 1, 1] = T * s, T * b11
        B_T[q, 2, 0], B_T[q, 2, 1] = 0.0, T * 1.0
        w_T[q, 0], w_T[q, 1], w_T[q, 2] = T * w0, T * w1, 0.0
        x_err[q, 0] = pose[q, 0] - ref_pose[q, 0]
        x_err[q, 1] = pose[q, 1] - ref_pose[q, 1]
        x_err[q, 2] = _wrap(pose[q, 2] - ref_pose[q, 2])
        for c2 in range(2):
            ur = ref_vel[q, c2]
            u_prev[q, c2] = u_abs[q, c2] - ur
            u_lo[q, c2] = u_min[c2] - ur
            u_hi[q, c2] = u_max[c2] - ur
            u_stop[q, c2] = -ur


@jit
def follower_period_data(
    X, lv, base, desired, u_ref, rigid, d, T, u_abs, u_min, u_max,
    u_lin, A_T, B_T, w_T, x_err, u_prev, u_lo, u_hi, u_stop,
):  # fmt: skip
    """One period's QP data of ``BatchedFollowerMPC`` (forward Euler), for B x n followers.

    QP ``q = b n + i`` is follower ``i`` of formation ``b``: formation state ``X`` (Q, 3),
    leader velocity ``lv`` (B, 2), slot ``desired`` (n, 3). The linearisation input
    ``u_lin`` is ``u_ref`` (n, 2), or with ``rigid`` what ``rigid_follower_velocity`` gives
    for the leader velocity ``base`` (B, 2). At ``(X^d, u_lin)`` with the leader's measured
    velocity: the Jacobians of ``formation_jacobians`` (the printed ``a_ij``, ``b_ij``) and
    the residual of ``formation_rhs`` (eq. (12)), discretised as ``I + T A``, ``T B``,
    ``T f``; the error ``X - X^d`` with its angles wrapped; inputs as deviations from
    ``u_lin``.
    """
    n = desired.shape[0]
    Q = X.shape[0]
    for q in range(Q):
        b, i = q // n, q % n
        rho, psi, beta = desired[i, 0], desired[i, 1], desired[i, 2]
        vl, wl = lv[b, 0], lv[b, 1]
        if rigid:
            bv, bw = base[b, 0], base[b, 1]
            vx = bv - bw * rho * math.sin(psi)
            vy = bw * rho * math.cos(psi)
            vf, wf = vx * math.cos(beta) - vy * math.sin(beta), bw
        else:
            vf, wf = u_ref[i, 0], u_ref[i, 1]
        u_lin[q, 0], u_lin[q, 1] = vf, wf
        pb = psi + beta
        c, s = math.cos(pb), math.sin(pb)
        sp, cp = math.sin(psi), math.cos(psi)
        a01 = -vf * s + vl * sp + d * wf * c
        a02 = -vf * s + d * wf * c
        a10 = -(vl * sp - vf * s + d * wf * c) / (rho * rho)
        a11 = (vl * cp - vf * c - d * wf * s) / rho
        a12 = (-vf * c - d * wf * s) / rho
        f0 = vf * c - vl * cp + d * wf * s  # eq. (9)
        f1 = (vl * sp - vf * s + d * wf * c) / rho - wl  # eq. (11)
        f2 = wl - wf
        A_T[q, 0, 0], A_T[q, 0, 1], A_T[q, 0, 2] = 1.0 + T * 0.0, 0.0 + T * a01, 0.0 + T * a02
        A_T[q, 1, 0], A_T[q, 1, 1], A_T[q, 1, 2] = 0.0 + T * a10, 1.0 + T * a11, 0.0 + T * a12
        A_T[q, 2, 0], A_T[q, 2, 1], A_T[q, 2, 2] = 0.0, 0.0, 1.0
        B_T[q, 0, 0], B_T[q, 0, 1] = T * c, T * (d * s)
        B_T[q, 1, 0], B_T[q, 1, 1] = T * (-s / rho), T * (d * c / rho)
        B_T[q, 2, 0], B_T[q, 2, 1] = 0.0, T * -1.0
        w_T[q, 0], w_T[q, 1], w_T[q, 2] = T * f0, T * f1, T * f2
        x_err[q, 0] = X[q, 0] - rho
        x_err[q, 1] = _wrap(X[q, 1] - psi)
        x_err[q, 2] = _wrap(X[q, 2] - beta)
        for c2 in range(2):
            ur = u_lin[q, c2]
            u_prev[q, c2] = u_abs[q, c2] - ur
            u_lo[q, c2] = u_min[c2] - ur
            u_hi[q, c2] = u_max[c2] - ur
            u_stop[q, c2] = -ur


@jit
def shortcut_qp(
    Hz, gz, Psi, free, u_lo, u_hi, u_prev, y_lo, y_hi, du_max, soft, try_rows, tol, x, status,
    solved,
):  # fmt: skip
    """``BatchedMPC._shortcut`` for the QPs ``try_rows``, compiled.

    The unconstrained minimiser is the exact optimum of the convex QP where it satisfies
    every constraint. For each QP of ``try_rows`` this solves ``Hz dU = -gz`` and checks,
    within ``tol``, the increment box, the input box through the cumulative sums of ``dU``
    (``u_lo - u_prev <= sum_(k<=i) du_k <= u_hi - u_prev``) and, when ``soft``, the output
    box (18) on ``free + Psi dU`` with ``eps = 0``. Where all hold: ``x`` gets the
    minimiser (and ``eps = 0``), ``status`` 1 (solved) and ``solved`` True.
    """
    nz = Hz.shape[1]
    ny = free.shape[1]
    for q in try_rows:
        xu = np.linalg.solve(Hz[q], -gz[q])
        ok = True
        for a in range(nz):
            ok = ok and abs(xu[a]) <= du_max[a % 2] + tol
        for c in range(2):
            cum = 0.0
            lo = u_lo[q, c] - u_prev[q, c]
            hi = u_hi[q, c] - u_prev[q, c]
            for i in range(nz // 2):
                cum += xu[2 * i + c]
                ok = ok and cum >= lo - tol and cum <= hi + tol
        if soft and ok:
            for row in range(ny):
                acc = 0.0
                for b in range(nz):
                    acc += Psi[q, row, b] * xu[b]
                fr = free[q, row]
                ok = ok and acc >= (y_lo[q, row % 3] - fr) - tol
                ok = ok and acc <= (y_hi[q, row % 3] - fr) + tol
        solved[q] = ok
        if ok:
            for a in range(nz):
                x[q, a] = xu[a]
            if soft:
                x[q, nz] = 0.0
            status[q] = 1
