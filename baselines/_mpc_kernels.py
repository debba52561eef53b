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
rounding (``tests/test_kernels.py`` checks 1e-12 relative on the QP data). The kernels keep
``Psi`` as its ``Np`` blocks ``M_j`` (``M``, (Q, Np, 3, 2)) rather than the dense
(Q, 3Np, 2Nc) matrix, and run independent sums side by side (one loop, each sum in its own
order), so the processor overlaps them; DAQP's arrays are written only for the QPs it solves.
"""

from __future__ import annotations

import math

import numpy as np

from wmrf_env._compiled import jit, jit_inline
from wmrf_env.robots._kernels import wrap as _wrap


@jit_inline
def _dot5(p0, p1, p2, p3, p4, c0, c1, c2, c3, c4):
    """``sum_k p_k c_k`` summed left to right from ``0.0`` (the order of the loops it replaces)."""
    return ((((0.0 + p0 * c0) + p1 * c1) + p2 * c2) + p3 * c3) + p4 * c4


@jit
def condense_qp(A_T, B_T, w_T, x_err, u_prev, Np, Nc, qdiag, Rbar, M, free, H, g):
    """Fill ``M`` (Q, Np, 3, 2), ``free`` (Q, 3Np), ``H`` (Q, 2Nc, 2Nc), ``g`` (Q, 2Nc).

    ``xbar = [x_err, u_prev]`` (Q, 3 + 2) is the augmented state. ``M[q, j]`` is the block
    ``M_j = Cbar Abar^j Bbar``: ``Psi`` is block Toeplitz, its block ``(j, i)`` is
    ``M_(j-i)`` for ``j >= i`` and zero otherwise (:func:`psi_from_blocks` writes it out).

    ``qdiag`` (3Np,) is the diagonal of ``Qbar``, the same 3 weights in every output block.
    The block ``(i_a, i_b)``, ``i_a <= i_b``, of ``Psi' Qbar Psi`` is
    ``sum_(k=0)^(Np-1-i_b) M_(k+i_b-i_a)' diag(q) M_k``: one running sum per block distance,
    in the order of the rows of ``Psi``. Each sum keeps its order; the independent sums run
    side by side (one loop over ``k``), which lets the processor overlap them.
    """
    Q = A_T.shape[0]
    S = np.empty((Nc, 2, 2))  # the running sums of the block distances
    G = np.empty((Nc, 2))  # the running sums of g
    q0, q1, q2 = qdiag[0], qdiag[1], qdiag[2]
    for q in range(Q):
        a00, a01, a02 = A_T[q, 0, 0], A_T[q, 0, 1], A_T[q, 0, 2]
        a10, a11, a12 = A_T[q, 1, 0], A_T[q, 1, 1], A_T[q, 1, 2]
        a20, a21, a22 = A_T[q, 2, 0], A_T[q, 2, 1], A_T[q, 2, 2]
        b00, b01 = B_T[q, 0, 0], B_T[q, 0, 1]
        b10, b11 = B_T[q, 1, 0], B_T[q, 1, 1]
        b20, b21 = B_T[q, 2, 0], B_T[q, 2, 1]
        w0, w1, w2 = w_T[q, 0], w_T[q, 1], w_T[q, 2]
        x0, x1, x2 = x_err[q, 0], x_err[q, 1], x_err[q, 2]
        x3, x4 = u_prev[q, 0], u_prev[q, 1]
        # rows 0..2 of Abar^j, Abar = [[A_T, B_T], [0, I]] (rows 3, 4 stay [0, I]); j = 0: I
        p00, p01, p02, p03, p04 = 1.0, 0.0, 0.0, 0.0, 0.0
        p10, p11, p12, p13, p14 = 0.0, 1.0, 0.0, 0.0, 0.0
        p20, p21, p22, p23, p24 = 0.0, 0.0, 1.0, 0.0, 0.0
        gam0 = 0.0
        gam1 = 0.0
        gam2 = 0.0
        for j in range(Np):
            # Gam_j += CA_j wbar, wbar = [w_T; 0]
            gam0 += _dot5(p00, p01, p02, p03, p04, w0, w1, w2, 0.0, 0.0)
            gam1 += _dot5(p10, p11, p12, p13, p14, w0, w1, w2, 0.0, 0.0)
            gam2 += _dot5(p20, p21, p22, p23, p24, w0, w1, w2, 0.0, 0.0)
            # Abar^(j+1) = Abar^j Abar; its columns 3, 4 are M_j = CA_j Bbar (Bbar = [B_T; I])
            n00 = _dot5(p00, p01, p02, p03, p04, a00, a10, a20, 0.0, 0.0)
            n01 = _dot5(p00, p01, p02, p03, p04, a01, a11, a21, 0.0, 0.0)
            n02 = _dot5(p00, p01, p02, p03, p04, a02, a12, a22, 0.0, 0.0)
            n03 = _dot5(p00, p01, p02, p03, p04, b00, b10, b20, 1.0, 0.0)
            n04 = _dot5(p00, p01, p02, p03, p04, b01, b11, b21, 0.0, 1.0)
            n10 = _dot5(p10, p11, p12, p13, p14, a00, a10, a20, 0.0, 0.0)
            n11 = _dot5(p10, p11, p12, p13, p14, a01, a11, a21, 0.0, 0.0)
            n12 = _dot5(p10, p11, p12, p13, p14, a02, a12, a22, 0.0, 0.0)
            n13 = _dot5(p10, p11, p12, p13, p14, b00, b10, b20, 1.0, 0.0)
            n14 = _dot5(p10, p11, p12, p13, p14, b01, b11, b21, 0.0, 1.0)
            n20 = _dot5(p20, p21, p22, p23, p24, a00, a10, a20, 0.0, 0.0)
            n21 = _dot5(p20, p21, p22, p23, p24, a01, a11, a21, 0.0, 0.0)
            n22 = _dot5(p20, p21, p22, p23, p24, a02, a12, a22, 0.0, 0.0)
            n23 = _dot5(p20, p21, p22, p23, p24, b00, b10, b20, 1.0, 0.0)
            n24 = _dot5(p20, p21, p22, p23, p24, b01, b11, b21, 0.0, 1.0)
            M[q, j, 0, 0], M[q, j, 0, 1] = n03, n04
            M[q, j, 1, 0], M[q, j, 1, 1] = n13, n14
            M[q, j, 2, 0], M[q, j, 2, 1] = n23, n24
            p00, p01, p02, p03, p04 = n00, n01, n02, n03, n04
            p10, p11, p12, p13, p14 = n10, n11, n12, n13, n14
            p20, p21, p22, p23, p24 = n20, n21, n22, n23, n24
            # the free response Lam_j xbar + Gam_j (Lam_j: rows 0..2 of Abar^(j+1))
            free[q, 3 * j] = _dot5(p00, p01, p02, p03, p04, x0, x1, x2, x3, x4) + gam0
            free[q, 3 * j + 1] = _dot5(p10, p11, p12, p13, p14, x0, x1, x2, x3, x4) + gam1
            free[q, 3 * j + 2] = _dot5(p20, p21, p22, p23, p24, x0, x1, x2, x3, x4) + gam2
        # H = 2 (Psi' Qbar Psi + Rbar): the sum of block distance dd over k < Np - dd; the
        # block (ia, ia + dd) takes it at k = Np - 1 - ia - dd
        S[:] = 0.0
        for k in range(Np):
            m0, m1 = M[q, k, 0, 0], M[q, k, 0, 1]
            m2, m3 = M[q, k, 1, 0], M[q, k, 1, 1]
            m4, m5 = M[q, k, 2, 0], M[q, k, 2, 1]
            for dd in range(min(Nc, Np - k)):
                kk = k + dd
                for ca in range(2):
                    xa0, xa1, xa2 = M[q, kk, 0, ca], M[q, kk, 1, ca], M[q, kk, 2, ca]
                    s0 = S[dd, ca, 0]
                    s0 += xa0 * (q0 * m0)
                    s0 += xa1 * (q1 * m2)
                    s0 += xa2 * (q2 * m4)
                    S[dd, ca, 0] = s0
                    s1 = S[dd, ca, 1]
                    s1 += xa0 * (q0 * m1)
                    s1 += xa1 * (q1 * m3)
                    s1 += xa2 * (q2 * m5)
                    S[dd, ca, 1] = s1
                ia = Np - 1 - k - dd
                if ia < Nc - dd:
                    ib = ia + dd
                    for ca in range(2):
                        for cb in range(2):
                            if dd == 0 and cb < ca:
                                continue  # the upper triangle of the diagonal block is enough
                            a = 2 * ia + ca
                            b = 2 * ib + cb
                            acc = S[dd, ca, cb]
                            H[q, a, b] = 2.0 * (acc + Rbar[a, b])
                            H[q, b, a] = 2.0 * (acc + Rbar[b, a])
        # g = 2 (Qbar Psi)' free: the sum of (ia, ca) over j >= ia, side by side
        G[:] = 0.0
        for j in range(Np):
            f0, f1, f2 = free[q, 3 * j], free[q, 3 * j + 1], free[q, 3 * j + 2]
            for ia in range(min(j + 1, Nc)):
                jj = j - ia
                for ca in range(2):
                    acc = G[ia, ca]
                    acc += (q0 * M[q, jj, 0, ca]) * f0
                    acc += (q1 * M[q, jj, 1, ca]) * f1
                    acc += (q2 * M[q, jj, 2, ca]) * f2
                    G[ia, ca] = acc
        for ia in range(Nc):
            g[q, 2 * ia] = 2.0 * G[ia, 0]
            g[q, 2 * ia + 1] = 2.0 * G[ia, 1]


@jit_inline
def _put_psi_row(M, q, j, r, Nc, out, o, row):
    """Row ``3 j + r`` of QP ``q``'s ``Psi`` into ``out[o, row, :2Nc]``.

    Zeros above the block diagonal.
    """
    for i in range(Nc):
        if j >= i:
            out[o, row, 2 * i] = M[q, j - i, r, 0]
            out[o, row, 2 * i + 1] = M[q, j - i, r, 1]
        else:
            out[o, row, 2 * i] = 0.0
            out[o, row, 2 * i + 1] = 0.0


@jit
def psi_from_blocks(M, Nc, Psi):
    """``Psi`` (Q, 3Np, 2Nc) from its blocks ``M`` (Q, Np, 3, 2) (see :func:`condense_qp`)."""
    Q, Np = M.shape[0], M.shape[1]
    for q in range(Q):
        for j in range(Np):
            for r in range(3):
                _put_psi_row(M, q, j, r, Nc, Psi, q, 3 * j + r)


@jit_inline
def _psi_block_dot(M, q, j, Nc, x):
    """Rows ``3 j .. 3 j + 2`` of ``Psi`` times ``x[:2Nc]``, each summed as a dense row.

    The entries of ``Psi`` above the block diagonal are zero; with a finite ``x`` their
    products are zeros that leave a sum started at ``0.0`` unchanged, so they are skipped.
    The three sums run side by side.
    """
    a0 = 0.0
    a1 = 0.0
    a2 = 0.0
    for i in range(min(j + 1, Nc)):
        u0, u1 = x[2 * i], x[2 * i + 1]
        k = j - i
        a0 += M[q, k, 0, 0] * u0
        a0 += M[q, k, 0, 1] * u1
        a1 += M[q, k, 1, 0] * u0
        a1 += M[q, k, 1, 1] * u1
        a2 += M[q, k, 2, 0] * u0
        a2 += M[q, k, 2, 1] * u1
    return a0, a1, a2


@jit
def qp_finite(
    M, Hz, gz, u_lo, u_hi, u_prev, free, y_lo, y_hi, soft, finite,
    unsolved, x, status, iterations, solve_time, wall_time, solved,
):  # fmt: skip
    """``finite`` (Q,): the QP's data is finite (bounds may be infinite, not NaN).

    ``Psi`` (its blocks ``M``), ``H`` and ``g`` finite; the input box relative to
    ``u_prev`` and, when ``soft``, the output box (18) relative to the free response not NaN.
    Also starts the period's results as ``QPResult.empty`` does: ``x`` NaN, ``status``
    ``unsolved``, zero iterations and times; ``solved`` (by the shortcut) False.
    """
    Q, Np = M.shape[0], M.shape[1]
    nz = Hz.shape[1]
    for q in range(Q):
        for a in range(x.shape[1]):
            x[q, a] = math.nan
        status[q] = unsolved
        iterations[q] = 0
        solve_time[q] = 0.0
        wall_time[q] = 0.0
        solved[q] = False
        ok = True
        for j in range(Np):
            for r in range(3):
                ok = ok and math.isfinite(M[q, j, r, 0]) and math.isfinite(M[q, j, r, 1])
        for a in range(nz):
            for b in range(nz):
                ok = ok and math.isfinite(Hz[q, a, b])
            ok = ok and math.isfinite(gz[q, a])
        for c in range(2):
            ok = ok and not (math.isnan(u_hi[q, c] - u_prev[q, c]))
            ok = ok and not (math.isnan(u_lo[q, c] - u_prev[q, c]))
        if soft:
            for row in range(3 * Np):
                fr = free[q, row]
                ok = ok and not math.isnan(y_lo[q, row % 3] - fr)
                ok = ok and not math.isnan(y_hi[q, row % 3] - fr)
        finite[q] = ok


@jit
def daqp_arrays(
    M, free, Hz, gz, u_lo, u_hi, u_prev, y_lo, y_hi, du_max, Nc, soft, slack_weight,
    fill_fixed, rows, H, f, A, bu, bl,
):  # fmt: skip
    """The QPs ``rows`` of ``BatchedMPC._build_qp`` in DAQP's layout.

    ``H`` (Q, nvar, nvar), ``f`` (Q, nvar); ``A`` (Q, n_general, nvar) holds the general
    rows (input box through ``Ibar``, then the soft output rows ``Psi dU +/- eps`` of (18));
    ``bu``/``bl`` (Q, n_simple + n_general) the bounds in DAQP's order (the increment box and
    ``eps >= 0`` as simple bounds first). ``u_lo``/``u_hi`` (Q, 2) are the input box, ``u_prev``
    (Q, 2) the previous input, ``y_lo``/``y_hi`` (Q, 3) the output box (used when ``soft``).
    The entries that never change (the ``Ibar`` rows, the slack column, the increment and
    slack bounds) are written for every QP when ``fill_fixed``: once per set of buffers.
    """
    Q, Np = M.shape[0], M.shape[1]
    nz = 2 * Nc
    ny = 3 * Np
    nvar = nz + (1 if soft else 0)
    ns = nvar  # simple bounds: dU box (and eps)
    if fill_fixed:
        for q in range(Q):
            for a in range(nvar):
                for b in range(nvar):
                    H[q, a, b] = 0.0
                f[q, a] = 0.0
            if soft:
                H[q, nz, nz] = 2.0 * slack_weight
            # simple bounds: the increment box, then eps in [0, inf)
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
                    for b in range(nvar):
                        A[q, r, b] = 0.0
                    for k in range(i + 1):
                        A[q, r, 2 * k + c] = 1.0
            if soft:
                for row in range(ny):
                    r1 = nz + row
                    r2 = nz + ny + row
                    A[q, r1, nz] = 1.0
                    A[q, r2, nz] = -1.0
                    bu[q, ns + r1] = math.inf
                    bl[q, ns + r2] = -math.inf
    for q in rows:
        for a in range(nz):
            for b in range(nz):
                H[q, a, b] = Hz[q, a, b]
            f[q, a] = gz[q, a]
        for i in range(Nc):
            for c in range(2):
                r = 2 * i + c
                bu[q, ns + r] = u_hi[q, c] - u_prev[q, c]
                bl[q, ns + r] = u_lo[q, c] - u_prev[q, c]
        if soft:
            for j in range(Np):
                for r in range(3):
                    row = 3 * j + r
                    r1 = nz + row
                    r2 = nz + ny + row
                    _put_psi_row(M, q, j, r, Nc, A, q, r1)
                    _put_psi_row(M, q, j, r, Nc, A, q, r2)
                    fr = free[q, row]
                    bl[q, ns + r1] = y_lo[q, r] - fr
                    bu[q, ns + r2] = y_hi[q, r] - fr


@jit
def post_solve(
    x, status, accepted, act, plan, has_plan, plan_age, u_prev, u_stop, u_lo, u_hi, du_max,
    M, free, soft, cmd, pred, slack, label, moved,
):  # fmt: skip
    """After the solves: the plan update, fallbacks and projection of ``BatchedMPC``.

    ``x`` (Q, nvar) the solutions (NaN where none), ``status`` (Q,) their statuses, used where
    they are among the ``accepted`` codes;
    fills ``cmd`` (Q, 2, the deviation commands; ``u_prev`` where not ``act``), ``pred``
    (Q, 3Np), ``slack`` (Q,), ``label`` (0 none, 1 shifted plan, 2 safe stop) and ``moved``;
    updates ``plan`` (Q, Nc, 2), ``has_plan``, ``plan_age``.
    """
    Q, Nc = plan.shape[0], plan.shape[1]
    Np = M.shape[1]
    nz = 2 * Nc
    for q in range(Q):
        ok = False
        for code in accepted:
            ok = ok or status[q] == code
        ok = ok and act[q]
        if ok:
            for a in range(nz):
                if not math.isfinite(x[q, a]):
                    ok = False
        xq = x[q]
        for j in range(Np):
            if ok:
                a0, a1, a2 = _psi_block_dot(M, q, j, Nc, xq)
            else:
                a0, a1, a2 = 0.0, 0.0, 0.0
            pred[q, 3 * j] = free[q, 3 * j] + a0
            pred[q, 3 * j + 1] = free[q, 3 * j + 1] + a1
            pred[q, 3 * j + 2] = free[q, 3 * j + 2] + a2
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
    Hz, gz, M, free, u_lo, u_hi, u_prev, y_lo, y_hi, du_max, soft, try_rows, tol, x, status,
    solved,
):  # fmt: skip
    """``BatchedMPC._shortcut`` for the QPs ``try_rows``, compiled.

    The unconstrained minimiser is the exact optimum of the convex QP where it satisfies
    every constraint. For each QP of ``try_rows`` this solves ``Hz dU = -gz`` and checks,
    within ``tol``, the increment box, the input box through the cumulative sums of ``dU``
    (``u_lo - u_prev <= sum_(k<=i) du_k <= u_hi - u_prev``) and, when ``soft``, the output
    box (18) on ``free + Psi dU`` (``Psi`` by its blocks ``M``) with ``eps = 0``. Where all
    hold: ``x`` gets the minimiser (and ``eps = 0``), ``status`` 1 (solved) and ``solved``
    True.
    """
    nz = Hz.shape[1]
    Np, Nc = M.shape[1], nz // 2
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
        if soft and ok:  # xu is finite here (it passed the increment box)
            for j in range(Np):
                a0, a1, a2 = _psi_block_dot(M, q, j, Nc, xu)
                for r, acc in ((0, a0), (1, a1), (2, a2)):
                    fr = free[q, 3 * j + r]
                    ok = ok and acc >= (y_lo[q, r] - fr) - tol
                    ok = ok and acc <= (y_hi[q, r] - fr) + tol
        solved[q] = ok
        if ok:
            for a in range(nz):
                x[q, a] = xu[a]
            if soft:
                x[q, nz] = 0.0
            status[q] = 1
