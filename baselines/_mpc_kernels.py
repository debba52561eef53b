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
