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


@jit
def condense_qp(A_T, B_T, w_T, xbar, Np, Nc, qdiag, Rbar, Psi, free, H, g):
    """Fill ``Psi`` (Q, 3Np, 2Nc), ``free`` (Q, 3Np), ``H`` (Q, 2Nc, 2Nc), ``g`` (Q, 2Nc)."""
    Q = A_T.shape[0]
    nz = 2 * Nc
    Ab = np.zeros((5, 5))
    Bb = np.zeros((5, 2))
    wb = np.zeros(5)
    Pw = np.zeros((5, 5))
    Pn = np.zeros((5, 5))
    M = np.zeros((Np, 3, 2))
    QPsi = np.zeros((3 * Np, nz))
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
            # Abar^(j+1) = Abar^j Abar; its rows 0..2 are Lam_j
            for r in range(5):
                for c in range(5):
                    acc = 0.0
                    for k in range(5):
                        acc += Pw[r, k] * Ab[k, c]
                    Pn[r, c] = acc
            Pw[:] = Pn
            for r in range(3):
                acc = 0.0
                for k in range(5):
                    acc += Pw[r, k] * xbar[q, k]
                free[q, 3 * j + r] = acc + (gam0 if r == 0 else (gam1 if r == 1 else gam2))
        for j in range(Np):
            for r in range(3):
                row = 3 * j + r
                for i in range(Nc):
                    for c in range(2):
                        v = M[j - i, r, c] if j >= i else 0.0
                        Psi[q, row, 2 * i + c] = v
                        QPsi[row, 2 * i + c] = qdiag[row] * v
        for a in range(nz):
            i_a = a // 2
            for b in range(a, nz):
                i_b = b // 2
                acc = 0.0
                for row in range(3 * max(i_a, i_b), 3 * Np):  # Psi is zero above its blocks
                    acc += Psi[q, row, a] * QPsi[row, b]
                H[q, a, b] = 2.0 * (acc + Rbar[a, b])
                H[q, b, a] = 2.0 * (acc + Rbar[b, a])
            acc = 0.0
            for row in range(3 * i_a, 3 * Np):
                acc += QPsi[row, a] * free[q, row]
            g[q, a] = 2.0 * acc


@jit
def daqp_arrays(
    Psi, free, Hz, gz, u_lo, u_hi, y_lo, y_hi, du_max, Np, Nc, soft, slack_weight,
    H, f, A, bu, bl, finite,
):  # fmt: skip
    """The QPs of ``BatchedMPC._build_qp`` in DAQP's layout, for every QP.

    ``H`` (Q, nvar, nvar), ``f`` (Q, nvar); ``A`` (Q, n_general, nvar) holds the general
    rows (input box through ``Ibar``, then the soft output rows ``Psi dU +/- eps`` of (18));
    ``bu``/``bl`` (Q, n_simple + n_general) the bounds in DAQP's order (the increment box and
    ``eps >= 0`` as simple bounds first). ``u_lo``/``u_hi`` (Q, 2) are the input box minus the
    previous input, ``y_lo``/``y_hi`` (Q, 3) the output box (used when ``soft``).
    ``finite`` (Q,) marks QPs whose data is finite (bounds may be infinite, not NaN).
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
                bu[q, ns + r] = u_hi[q, c]
                bl[q, ns + r] = u_lo[q, c]
                ok = ok and not (math.isnan(u_hi[q, c]) or math.isnan(u_lo[q, c]))
        if soft:
            for row in range(ny):
                r1 = nz + row
                r2 = nz + ny + row
                for b in range(nz):
                    v = Psi[q, row, b]
                    A[q, r1, b] = v
                    A[q, r2, b] = v
                A[q, r1, nz] = 1.0
                A[q, r2, nz] = -1.0
                fr = free[q, row]
                bl[q, ns + r1] = y_lo[q, row % 3] - fr
                bu[q, ns + r1] = math.inf
                bl[q, ns + r2] = -math.inf
                bu[q, ns + r2] = y_hi[q, row % 3] - fr
                ok = ok and not (math.isnan(bl[q, ns + r1]) or math.isnan(bu[q, ns + r2]))
        finite[q] = ok


@jit
def post_solve(
    x, accepted, act, plan, has_plan, plan_age, u_prev, u_stop, u_lo, u_hi, du_max, Psi, free,
    soft, cmd, pred, slack, label, moved,
):  # fmt: skip
    """After the solves: the plan update, fallbacks and projection of ``BatchedMPC``.

    ``x`` (Q, nvar) the solutions (NaN where none), ``accepted`` (Q,) their statuses' verdict;
    fills ``cmd`` (Q, 2, the deviation commands; ``u_prev`` where not ``act``), ``pred``
    (Q, 3Np), ``slack`` (Q,), ``label`` (0 none, 1 shifted plan, 2 safe stop) and ``moved``;
    updates ``plan`` (Q, Nc, 2), ``has_plan``, ``plan_age``.
    """
    Q, Nc = plan.shape[0], plan.shape[1]
    nz = 2 * Nc
    ny = free.shape[1]
    for q in range(Q):
        ok = accepted[q] and act[q]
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
