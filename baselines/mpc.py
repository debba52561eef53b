"""Linear MPC of the paper: leader motion MPC (13)/(17) and follower formation MPC (14)/(19).

Both are condensed QPs over input increments, built once and updated every period. One
implementation serves a single robot (``LeaderMPC``, ``FollowerMPC``) and a batch of Q QPs
(``BatchedLeaderMPC``, ``BatchedFollowerMPC``): condensing, cost and bounds are computed for
all QPs in one set of numpy arrays; the QPs are then solved by a backend, ``solver="osqp"``
(one OSQP instance per QP, warm-started; the paper's choice and the default of the paper
scenario) or ``solver="daqp"`` (dense dual active set, exact).

Prediction model (corrections C1-C3, docs/paper-reproduction.md). The error dynamics are
linearised and discretised (forward Euler by default: ``A_T = I + T A``, ``B_T = T B``,
``w_T = T f0``)::

    x~(k+1) = A_T x~(k) + B_T u~(k) + w_T

with ``u~`` the input deviation from the linearisation input. The augmented state
``xbar = [x~(k); u~(k-1)]`` (size 5) gives eq. (13)/(14)::

    xbar(k+1) = Abar xbar(k) + Bbar du(k) + wbar,  Abar = [[A_T, B_T], [0, I2]],
    Bbar = [B_T; I2],  wbar = [w_T; 0],  y = Cbar xbar,  Cbar = [I3, 0].

Stacking ``j = 1..Np`` with ``du(k+i) = 0`` for ``i >= Nc`` (Delta u = 0 after Nc)::

    Y = Lam xbar(k) + Psi dU + Gam,
    Lam[j]     = Cbar Abar^j                          (3 Np x 5),
    Psi[j, i]  = Cbar Abar^(j-1-i) Bbar, i < min(j, Nc) (3 Np x 2 Nc, block lower triangular),
    Gam[j]     = sum_{i<j} Cbar Abar^i wbar           (3 Np),

and the inputs ``u~(k+i) = Ibar dU + 1_Nc (x) u~(k-1)`` with ``Ibar`` the block lower-triangular
matrix of 2x2 identities. Cost (16) as corrected (C1, C2 of docs/paper-reproduction.md)::

    J = ||Y - Y_ref||^2_Qbar + ||dU||^2_Rbar + xi eps^2
      = 1/2 dU' H dU + g' dU + const,   H = 2 (Psi' Qbar Psi + Rbar),
      g = 2 Psi' Qbar (Lam xbar + Gam - Y_ref).

Decision vector (OSQP ``x``)::

    x = [du_0(0), du_1(0), du_0(1), du_1(1), ..., du_0(Nc-1), du_1(Nc-1)  (, eps)]

Constraint rows (OSQP ``l <= A x <= u``)::

    rows [0, 2Nc)            du box (15):           du_min <= du <= du_max
    rows [2Nc, 4Nc)          input box (15)/(17):   u_min - u~(k-1) <= Ibar dU <= u_max - u~(k-1)
    follower only, soft outputs (18) with one slack eps >= 0 (weight xi):
    rows [4Nc, 4Nc+3Np)      Psi dU + eps >= Y_min - Lam xbar - Gam
    rows [4Nc+3Np, 4Nc+6Np)  Psi dU - eps <= Y_max - Lam xbar - Gam
    row  4Nc+6Np             eps >= 0
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Literal, NamedTuple, get_args

import daqp
import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sp

import wmrf_env._compiled as _compiled
from baselines._mpc_kernels import (
    condense_qp,
    daqp_arrays,
    follower_period_data,
    leader_period_data,
    post_solve,
    psi_from_blocks,
    qp_finite,
    shortcut_qp,
)
from wmrf_env._validation import (
    as_spd_matrix,
    check_int,
    check_nonnegative,
    check_positive,
    check_range,
)
from wmrf_env.formation import formation_jacobians, formation_rhs, wrap_angle

# Every OSQP status (osqp.SolverStatus, OSQP >= 1.0) and what the MPC does with it.
STATUS_NAMES = {
    1: "solved",
    2: "solved_inaccurate",
    3: "primal_infeasible",
    4: "primal_infeasible_inaccurate",
    5: "dual_infeasible",
    6: "dual_infeasible_inaccurate",
    7: "max_iter_reached",
    8: "time_limit_reached",
    9: "non_convex",
    10: "sigint",
    11: "unsolved",
}
STATUS_SOLVED, STATUS_UNSOLVED = 1, 11
#: Statuses whose primal solution is used (checked finite, then projected onto the input box).
ACCEPTED_STATUSES = frozenset({1, 2})
_ACCEPTED = np.array(sorted(ACCEPTED_STATUSES))


#: fallback labels of the diagnostics by post_solve's code
_FALLBACK_LABELS = np.array(["", "shifted_plan", "safe_stop"], dtype=object)


def _accepted(status: np.ndarray) -> np.ndarray:
    """``np.isin(status, _ACCEPTED)`` for the few accepted codes, without isin's overhead."""
    out = status == _ACCEPTED[0]
    for code in _ACCEPTED[1:]:
        out |= status == code
    return out


#: Status recorded when OSQP raised during update/solve (e.g. invalid bounds).
STATUS_EXCEPTION = -1
STATUS_NAMES[STATUS_EXCEPTION] = "solver_exception"
#: Status of a QP whose data (cost, bounds or model) holds NaN or an infinite cost: it is not
#: handed to a solver (some report such problems as solved); the fallbacks act.
STATUS_NON_FINITE = -2
STATUS_NAMES[STATUS_NON_FINITE] = "non_finite_data"
Solver = Literal["osqp", "daqp"]
Discretisation = Literal["euler", "exact"]
Shortcut = Literal["auto", "on", "off"]
SOLVERS: tuple[str, ...] = get_args(Solver)
# DAQP exit flags -> the status codes above.
DAQP_STATUS = {1: 1, 2: 2, -1: 3, -2: 11, -3: 5, -4: 7, -5: 9, -6: 11}


@dataclass(frozen=True)
class MPCConfig:
    """MPC settings: the paper's Section 4 and the bounds of docs/paper-reproduction.md."""

    T: float = 0.1  # s, sampling period
    Nc: int = 10  # control horizon
    Np: int = 30  # prediction horizon
    Q: tuple = (1.0, 1.0, 1.0)  # output weight (diagonal or full 3x3)
    R: tuple = (1.0, 1.0)  # increment weight (diagonal or full 2x2)
    v_bounds: tuple[float, float] = (0.0, 4.0)  # m/s, eq. (15)
    w_bounds: tuple[float, float] = (-1.5, 1.5)  # rad/s, eq. (15)
    dv_max: float = 0.4  # m/s per period, eq. (15)
    dw_max: float = 0.3  # rad/s per period, eq. (15)
    rho_bounds: tuple[float, float] = (0.5, 3.5)  # m, eq. (18), follower only
    psi_dev_max: float = np.pi / 3  # rad, |psi - psi^d| bound, eq. (18)
    beta_bounds: tuple[float, float] = (-np.pi / 3, np.pi / 3)  # rad, eq. (18)
    slack_weight: float = 1e4  # xi of eq. (16)
    discretisation: Discretisation = "euler"  # "euler" (paper) or "exact" (matrix exponential)
    include_d: bool = False  # leader only: offset d in the prediction model
    eps_abs: float = 1e-6
    eps_rel: float = 1e-6
    max_iter: int = 4000
    time_limit: float = 0.0  # s, 0 = none
    polish: bool = False
    scaling: int = 10  # OSQP's Ruiz scaling iterations (0 = off: ~40% faster here, see docs)
    # QP backend: "daqp" (dense dual active set, exact; measured 5-20x faster per QP here, see
    # docs/fast-reference.md) or "osqp" (sparse ADMM, the paper's choice).
    solver: Solver = "daqp"
    # Return the unconstrained minimiser without calling the solver when it satisfies every
    # constraint (it is then the exact optimum of the convex QP): "on", "off", or "auto" (on
    # for OSQP; for DAQP only when a call solves >= 8 QPs, below which DAQP is cheaper than
    # numpy's per-call overhead; measured in docs/fast-reference.md).
    unconstrained_shortcut: Shortcut = "auto"

    def __post_init__(self) -> None:
        check_positive("T", self.T)
        check_int("Np", self.Np, 1, 1000)
        check_int("Nc", self.Nc, 1, self.Np)
        object.__setattr__(self, "Q", tuple(map(tuple, as_spd_matrix("Q", self.Q, 3))))
        object.__setattr__(self, "R", tuple(map(tuple, as_spd_matrix("R", self.R, 2))))
        for name in ("v_bounds", "w_bounds", "rho_bounds", "beta_bounds"):
            lo, hi = (float(x) for x in getattr(self, name))
            check_range(f"{name}[0]", lo, -1e6, 1e6)
            check_range(f"{name}[1]", hi, lo, 1e6, lo_open=True)
            object.__setattr__(self, name, (lo, hi))
        check_positive("dv_max", self.dv_max)
        check_positive("dw_max", self.dw_max)
        check_range("psi_dev_max", self.psi_dev_max, 0.0, np.pi, lo_open=True)
        check_nonnegative("slack_weight", self.slack_weight)
        if self.discretisation not in ("euler", "exact"):
            raise ValueError(
                f"discretisation must be 'euler' or 'exact', got {self.discretisation!r}"
            )
        check_positive("eps_abs", self.eps_abs)
        check_positive("eps_rel", self.eps_rel)
        check_int("max_iter", self.max_iter, 1)
        check_nonnegative("time_limit", self.time_limit)
        check_int("scaling", self.scaling, 0, 100)
        if self.unconstrained_shortcut not in ("auto", "on", "off"):
            raise ValueError(
                "unconstrained_shortcut must be 'auto', 'on' or 'off', "
                f"got {self.unconstrained_shortcut!r}"
            )
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {self.solver!r}")

    @property
    def u_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return (
            np.array([self.v_bounds[0], self.w_bounds[0]]),
            np.array([self.v_bounds[1], self.w_bounds[1]]),
        )

    @property
    def du_max(self) -> np.ndarray:
        return np.array([self.dv_max, self.dw_max])


def discretise(A: np.ndarray, B: np.ndarray, w: np.ndarray, T: float, method: str):
    """Continuous ``x' = A x + B u + w`` -> ``(A_T, B_T, w_T)`` (correction C3)."""
    if method == "euler":
        return np.eye(A.shape[0]) + T * A, T * B, T * w
    n, m = B.shape
    M = np.zeros((n + m + 1, n + m + 1))
    M[:n, :n] = A
    M[:n, n : n + m] = B
    M[:n, -1] = w
    E = scipy.linalg.expm(T * M)
    return E[:n, :n], E[:n, n : n + m], E[:n, -1]


class Condenser:
    """Builds ``Lam``, ``Psi``, ``Gam`` of the condensed prediction for fixed ``Np``, ``Nc``.

    Batched: ``A_T`` (Q, 3, 3), ``B_T`` (Q, 3, 2), ``w_T`` (Q, 3) give ``Lam`` (Q, 3Np, 5),
    ``Psi`` (Q, 3Np, 2Nc), ``Gam`` (Q, 3Np); unbatched inputs give unbatched outputs.
    """

    def __init__(self, Np: int, Nc: int, nx: int = 3, nu: int = 2) -> None:
        self.Np, self.Nc, self.nx, self.nu = Np, Nc, nx, nu
        j = np.arange(1, Np + 1)[:, None]
        i = np.arange(Nc)[None, :]
        k = j - 1 - i
        self.block_mask = (k >= 0).astype(float)  # (Np, Nc): 1 where Psi[j, i] may be nonzero
        # Gather map: Psi[3j + r, 2i + c] = M[j-1-i, r, c] (flat index into M of one QP,
        # laid out (k, r, c)), or the trailing zero for i >= j.
        jj, rr, ii, cc = np.meshgrid(
            np.arange(Np), np.arange(nx), np.arange(Nc), np.arange(nu), indexing="ij"
        )
        kk = jj - ii
        flat = (kk * nx + rr) * nu + cc
        self._gather = np.where(kk >= 0, flat, Np * nx * nu).reshape(-1)
        # Ibar: block lower-triangular ones, 2Nc x 2Nc.
        self.Ibar = np.kron(np.tril(np.ones((Nc, Nc))), np.eye(nu))

    def __call__(self, A_T: np.ndarray, B_T: np.ndarray, w_T: np.ndarray):
        if A_T.ndim == 2:
            Lam, Psi, Gam = self(A_T[None], B_T[None], w_T[None])
            return Lam[0], Psi[0], Gam[0]
        nx, nu, Np, Nc = self.nx, self.nu, self.Np, self.Nc
        Q = A_T.shape[0]
        n = nx + nu
        Abar = np.zeros((Q, n, n))
        Abar[:, :nx, :nx] = A_T
        Abar[:, :nx, nx:] = B_T
        Abar[:, nx:, nx:] = np.eye(nu)
        Bbar = np.concatenate([B_T, np.broadcast_to(np.eye(nu), (Q, nu, nu))], axis=1)
        wbar = np.concatenate([w_T, np.zeros((Q, nu))], axis=1)
        # CA[j] = Cbar Abar^j, j = 0..Np (Cbar selects the first nx rows).
        CA = np.empty((Np + 1, Q, nx, n))
        P = np.broadcast_to(np.eye(n), (Q, n, n))
        for jj in range(Np + 1):
            CA[jj] = P[:, :nx]
            P = P @ Abar
        Lam = CA[1:].transpose(1, 0, 2, 3).reshape(Q, Np * nx, n)
        M = CA[:Np] @ Bbar[None]  # (Np, Q, nx, nu): Cbar Abar^k Bbar
        Mf = np.zeros((Q, Np * nx * nu + 1))
        Mf[:, :-1] = M.transpose(1, 0, 2, 3).reshape(Q, -1)
        Psi = Mf[:, self._gather].reshape(Q, Np * nx, Nc * nu)
        G = (CA[:Np] @ wbar[None, :, :, None])[..., 0]  # (Np, Q, nx)
        Gam = np.cumsum(G, axis=0).transpose(1, 0, 2).reshape(Q, Np * nx)
        return Lam, Psi, Gam


def _pattern(rows: np.ndarray, cols: np.ndarray, shape) -> tuple[sp.csc_matrix, np.ndarray]:
    """A csc matrix with a fixed structural pattern and the map csc-data-order -> list order."""
    ids = np.arange(1, rows.size + 1, dtype=float)
    mat = sp.csc_matrix((ids, (rows, cols)), shape=shape)
    perm = mat.data.astype(np.int64) - 1
    return mat, perm


@dataclass
class MPCDiagnostics:
    """Per-solve records and event counters over all QPs of a controller (see ``clear``).

    Counts (``n_solves``, ``status_counts``, ``fallback_counts``, ``projected``) cover every
    solve since the last ``clear``; the per-solve lists (and the timing statistics of
    ``summary``) keep the most recent ``max_records`` solves, so that a controller in a long
    training run does not grow without bound.
    """

    status: list[int] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    solve_time: list[float] = field(default_factory=list)  # s, the solver's own time
    wall_time: list[float] = field(default_factory=list)  # s, update + solve through Python
    fallback: list[str] = field(default_factory=list)  # "", "shifted_plan" or "safe_stop"
    projections: list[bool] = field(default_factory=list)  # command moved onto the input box
    max_records: int = 200_000

    def __post_init__(self) -> None:
        self._status_total = Counter(self.status)
        self._fallback_total = Counter(f for f in self.fallback if f)
        self._n = len(self.status)
        self._proj = int(sum(self.projections))

    _LISTS = ("status", "iterations", "solve_time", "wall_time", "fallback", "projections")

    def record(
        self, status, iterations, solve_time, wall_time, fallback, projections, group: int = 1
    ) -> None:
        """Append one call's records (``group`` QPs per call keeps ``subset`` aligned)."""
        self.status.extend(status)
        self.iterations.extend(iterations)
        self.solve_time.extend(solve_time)
        self.wall_time.extend(wall_time)
        self.fallback.extend(fallback)
        self.projections.extend(projections)
        self._status_total.update(status)
        if any(fallback):
            self._fallback_total.update(f for f in fallback if f)
        self._n += len(status)
        self._proj += int(sum(projections))
        if len(self.status) > 2 * self.max_records:
            cut = len(self.status) - self.max_records
            cut -= cut % max(group, 1)
            for name in self._LISTS:
                del getattr(self, name)[:cut]

    def clear(self) -> None:
        for f in self._LISTS:
            getattr(self, f).clear()
        self.__post_init__()

    @property
    def n_solves(self) -> int:
        return self._n

    @property
    def projected(self) -> int:
        """Number of commands moved onto the feasible input box after the solve."""
        return self._proj

    @property
    def status_counts(self) -> dict[str, int]:
        return {STATUS_NAMES[k]: v for k, v in sorted(self._status_total.items())}

    @property
    def fallback_counts(self) -> dict[str, int]:
        c = self._fallback_total
        return {"shifted_plan": c.get("shifted_plan", 0), "safe_stop": c.get("safe_stop", 0)}

    def subset(self, i: int, n: int) -> MPCDiagnostics:
        """Recorded solves of QP ``i`` of every group of ``n`` (e.g. one follower)."""
        return MPCDiagnostics(*(getattr(self, f)[i::n] for f in self._LISTS))

    def summary(self) -> dict:
        st = np.asarray(self.solve_time)
        wt = np.asarray(self.wall_time)
        out = {
            "n_solves": self.n_solves,
            "status_counts": self.status_counts,
            "fallback_counts": self.fallback_counts,
            "projected": self.projected,
        }
        if st.size:
            out.update(
                solve_time_mean_s=float(st.mean()),
                wall_time_mean_s=float(wt.mean()),
                wall_over_solve=float(wt.sum() / max(st.sum(), 1e-12)),
                iterations_mean=float(np.mean(self.iterations)),
                iterations_max=int(np.max(self.iterations)),
            )
        return out


class ConstraintMatrix:
    """The constraint matrix ``A`` of Q QPs (rows as in the module docstring), fixed pattern.

    ``rows``, ``cols``, ``vals0`` list its structural non-zeros ("list order"); ``dense0`` is
    the dense matrix with the ``Psi`` blocks zero. Only the two ``Psi`` blocks of the follower's
    soft output rows (18) change from period to period; :meth:`values` (sparse, for OSQP) and
    :meth:`dense` (for DAQP) fill them into per-controller buffers made on first use.
    """

    def __init__(self, condense: Condenser, soft: bool, Q: int) -> None:
        nz, ny = 2 * condense.Nc, 3 * condense.Np
        self.nz, self.ny, self.soft, self.Q = nz, ny, soft, Q
        self.nvar = nz + (1 if soft else 0)
        # Row blocks: du box, input box, and (follower) the soft output bounds.
        self.du_rows, self.u_rows = slice(0, nz), slice(nz, 2 * nz)
        self.ylo_rows = slice(2 * nz, 2 * nz + ny)
        self.yhi_rows = slice(2 * nz + ny, 2 * nz + 2 * ny)
        Ibar = condense.Ibar
        rows: list[np.ndarray] = [np.arange(nz)]
        cols: list[np.ndarray] = [np.arange(nz)]
        vals: list[np.ndarray] = [np.ones(nz)]
        ti, tj = np.nonzero(Ibar)
        rows.append(nz + ti)
        cols.append(tj)
        vals.append(Ibar[ti, tj])
        n_rows = 2 * nz
        if soft:
            pi_, pj_ = np.nonzero(np.kron(condense.block_mask, np.ones((3, 2))))
            self._psi_idx = (pi_, pj_)
            # Offsets of the two Psi blocks in list order (du box, Ibar, Psi, slack col, Psi, ...).
            self._psi_off = (nz + ti.size, nz + ti.size + pi_.size + ny)
            for base, sign in ((n_rows, 1.0), (n_rows + ny, -1.0)):
                rows += [base + pi_, base + np.arange(ny)]
                cols += [pj_, np.full(ny, nz)]
                vals += [np.zeros(pi_.size), np.full(ny, sign)]
            rows.append(np.array([n_rows + 2 * ny]))
            cols.append(np.array([nz]))
            vals.append(np.ones(1))
            n_rows += 2 * ny + 1
        self.rows, self.cols = np.concatenate(rows), np.concatenate(cols)
        self.vals0 = np.concatenate(vals)
        self.n_rows = n_rows
        self.dense0 = np.zeros((n_rows, self.nvar))
        self.dense0[self.rows, self.cols] = self.vals0
        self._vals: np.ndarray | None = None
        self._dense: np.ndarray | None = None

    def values(self, Psi: np.ndarray) -> np.ndarray | None:
        """Non-zeros of every QP's ``A`` in list order (Q, nnz); None: ``A`` is constant."""
        if not self.soft:
            return None
        if self._vals is None:
            self._vals = np.tile(self.vals0, (self.Q, 1))
        psi_vals = Psi[:, self._psi_idx[0], self._psi_idx[1]]
        npsi = psi_vals.shape[1]
        o1, o2 = self._psi_off
        self._vals[:, o1 : o1 + npsi] = psi_vals
        self._vals[:, o2 : o2 + npsi] = psi_vals
        return self._vals

    def dense(self, Psi: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Every QP's dense ``A`` (Q, n_rows, nvar), up to date for QPs ``rows``."""
        if not self.soft:
            return np.broadcast_to(self.dense0, (self.Q,) + self.dense0.shape)
        if self._dense is None:
            self._dense = np.tile(self.dense0, (self.Q, 1, 1))
        self._dense[rows, self.ylo_rows, : self.nz] = Psi[rows]
        self._dense[rows, self.yhi_rows, : self.nz] = Psi[rows]
        return self._dense


@dataclass
class QP:
    """The Q condensed QPs of one period: ``min 1/2 x' P x + q' x`` s.t. ``l <= A x <= u``.

    ``x = [dU (, eps)]``; ``P`` (Q, nvar, nvar), ``q`` (Q, nvar), ``l``/``u`` (Q, n_rows).
    ``rows`` are the QPs to solve. ``A`` is the constraint matrix with the current ``Psi``
    (Q, 3Np, 2Nc); a backend reads it as ``A_values`` or ``A_dense``, built on first access.
    The arrays are the controller's buffers: valid until its next period.
    """

    P: np.ndarray
    q: np.ndarray
    l: np.ndarray
    u: np.ndarray
    rows: np.ndarray
    Psi: np.ndarray
    A: ConstraintMatrix

    @cached_property
    def A_values(self) -> np.ndarray | None:
        """Non-zeros of ``A`` in ``A.rows``/``A.cols`` order (Q, nnz); None if constant."""
        return self.A.values(self.Psi)

    @cached_property
    def A_dense(self) -> np.ndarray:
        """Dense ``A`` (Q, n_rows, nvar); only the QPs ``rows`` are guaranteed current."""
        return self.A.dense(self.Psi, self.rows)


class QPResult(NamedTuple):
    """Solutions of ``n`` QPs: ``x`` (n, nvar; NaN where none), the rest (n,)."""

    x: np.ndarray
    status: np.ndarray  # keys of STATUS_NAMES
    iterations: np.ndarray
    solve_time: np.ndarray  # s, the solver's own time
    wall_time: np.ndarray  # s, update + solve through Python

    @classmethod
    def empty(cls, n: int, nvar: int) -> QPResult:
        z = np.zeros(n, dtype=np.int64)
        return cls(np.full((n, nvar), np.nan), z, z.copy(), np.zeros(n), np.zeros(n))

    def put(self, rows: np.ndarray, other: QPResult) -> None:
        """Write ``other`` (one entry per row of ``rows``) into rows ``rows``."""
        for mine, theirs in zip(self, other):
            mine[rows] = theirs


def _finite_data(qp: QP, rows: np.ndarray) -> np.ndarray:
    """(len(rows),) bool: finite cost and model, bounds without NaN (infinite bounds are fine)."""
    return (
        np.isfinite(qp.P[rows]).all(axis=(1, 2))
        & np.isfinite(qp.q[rows]).all(axis=1)
        & ~np.isnan(qp.l[rows]).any(axis=1)
        & ~np.isnan(qp.u[rows]).any(axis=1)
        & np.isfinite(qp.Psi[rows]).all(axis=(1, 2))
    )


class QPBackend(ABC):
    """A QP solver for the Q QPs of one controller, built once as ``cls(A, Q, config)``."""

    @abstractmethod
    def solve(self, qp: QP) -> QPResult:
        """Solve QPs ``qp.rows``; one result per row, in that order."""


class OSQPBackend(QPBackend):
    """One OSQP instance per QP, built once (fixed sparsity), updated every period."""

    def __init__(self, A: ConstraintMatrix, Q: int, cfg: MPCConfig) -> None:
        nz, nvar = A.nz, A.nvar
        self.nvar = nvar
        prow, pcol = np.triu_indices(nz)
        if A.soft:
            prow = np.append(prow, nz)
            pcol = np.append(pcol, nz)
        P, self._P_perm = _pattern(prow, pcol, (nvar, nvar))
        self._pidx = (prow, pcol)  # upper triangle (and the slack diagonal), list order
        Am, self._A_perm = _pattern(A.rows, A.cols, (A.n_rows, nvar))
        Am.data = A.vals0[self._A_perm]
        P.data = np.ones_like(P.data)
        settings = dict(
            verbose=False,
            warm_starting=True,
            eps_abs=cfg.eps_abs,
            eps_rel=cfg.eps_rel,
            max_iter=cfg.max_iter,
            polishing=cfg.polish,
            scaling=cfg.scaling,
        )
        if cfg.time_limit > 0.0:
            settings["time_limit"] = cfg.time_limit
        ones = np.ones(A.n_rows)
        self.solvers = []
        for _ in range(Q):
            s = osqp.OSQP()
            # each instance gets its own matrices: OSQP may keep and scale the data it is given
            s.setup(P.copy(), np.zeros(nvar), Am.copy(), -ones, ones, **settings)
            self.solvers.append(s)

    def solve(self, qp: QP) -> QPResult:
        # C order: OSQP reads the raw buffer of each row (a strided row gives garbage)
        Px = np.ascontiguousarray(qp.P[:, self._pidx[0], self._pidx[1]][:, self._P_perm])
        q = np.ascontiguousarray(qp.q)
        A_vals = qp.A_values  # None: A unchanged since setup
        res = QPResult.empty(len(qp.rows), self.nvar)
        for r, i in enumerate(qp.rows):
            s = self.solvers[i]
            t0 = time.perf_counter()
            try:
                if A_vals is None:
                    s.update(Px=Px[i], q=q[i], l=qp.l[i], u=qp.u[i])
                else:
                    s.update(Px=Px[i], Ax=A_vals[i][self._A_perm], q=q[i], l=qp.l[i], u=qp.u[i])
                out = s.solve(raise_error=False)
                res.status[r] = int(out.info.status_val)
                if out.x is not None:
                    res.x[r] = out.x
                res.iterations[r] = int(out.info.iter)
                res.solve_time[r] = float(out.info.run_time)
            except Exception:  # OSQP raises on invalid data (e.g. l > u); a failed solve
                res.status[r] = STATUS_EXCEPTION
            res.wall_time[r] = time.perf_counter() - t0
        return res


class DAQPBackend(QPBackend):
    """Dense dual active-set solves (DAQP), exact up to its tolerances; one call per QP.

    The increment box (and ``eps >= 0``) are passed as DAQP's simple bounds, the other rows
    as its general constraints.
    """

    def __init__(self, A: ConstraintMatrix, Q: int, cfg: MPCConfig) -> None:
        self.max_iter = cfg.max_iter
        self.nvar = A.nvar
        n_rows, soft = A.n_rows, A.soft
        simple = list(range(A.nz)) + ([n_rows - 1] if soft else [])
        general = list(range(A.nz, n_rows - (1 if soft else 0)))
        self.order = np.array(simple + general)  # DAQP row order -> our rows

    def solve(self, qp: QP) -> QPResult:
        rows = qp.rows
        res = QPResult.empty(len(rows), self.nvar)
        gen = self.order[self.nvar :]
        # DAQP's row order for all solved QPs at once (each QP's block C-contiguous)
        A_all = np.ascontiguousarray(qp.A_dense[rows][:, gen])
        bu_all = np.ascontiguousarray(qp.u[rows][:, self.order])
        bl_all = np.ascontiguousarray(qp.l[rows][:, self.order])
        H_all = np.ascontiguousarray(qp.P[rows])
        q_all = np.ascontiguousarray(qp.q[rows])
        for r in range(len(rows)):
            _daqp_solve(res, r, H_all[r], q_all[r], A_all[r], bu_all[r], bl_all[r], self.max_iter)
        return res


def _daqp_solve(res: QPResult, r: int, H, f, A, bu, bl, iter_limit: int) -> None:
    """One DAQP solve into row ``r`` of ``res`` (status, x, iterations, solver and wall time)."""
    t0 = time.perf_counter()
    try:
        x, _, flag, info = daqp.solve(H, f, A, bu, bl, iter_limit=iter_limit)
        res.status[r] = DAQP_STATUS.get(int(flag), STATUS_UNSOLVED)
        res.x[r] = x
        res.iterations[r] = int(info["iterations"])
        res.solve_time[r] = float(info["setup_time"]) + float(info["solve_time"])
    except Exception:
        res.status[r] = STATUS_EXCEPTION
    res.wall_time[r] = time.perf_counter() - t0


#: The QP backends by ``MPCConfig.solver``.
BACKENDS: dict[str, Callable[[ConstraintMatrix, int, MPCConfig], QPBackend]] = {
    "osqp": OSQPBackend,
    "daqp": DAQPBackend,
}


class _Period(NamedTuple):
    """One period's data of the Q QPs; inputs are deviations from the linearisation input."""

    A_T: np.ndarray  # (Q, 3, 3), the discretised model
    B_T: np.ndarray  # (Q, 3, 2)
    w_T: np.ndarray  # (Q, 3)
    x_err: np.ndarray  # (Q, 3), state error
    u_prev: np.ndarray  # (Q, 2), previous input
    u_lo: np.ndarray  # (Q, 2), input box (15)
    u_hi: np.ndarray  # (Q, 2)
    u_stop: np.ndarray  # (Q, 2), zero velocity (the safe-stop target)
    y_lo: np.ndarray | None = None  # (Q, 3), output box (18), follower only
    y_hi: np.ndarray | None = None  # (Q, 3)


class _KernelBuffers:
    """The arrays of one controller's compiled periods (Q QPs), allocated once."""

    def __init__(self, Q: int, cfg: MPCConfig, nvar: int, n_rows: int) -> None:
        nz, ny = 2 * cfg.Nc, 3 * cfg.Np
        e = np.empty
        self.M, self.free = e((Q, cfg.Np, 3, 2)), e((Q, ny))  # M: the blocks of Psi
        self.Hz, self.gz = e((Q, nz, nz)), e((Q, nz))
        self.no_y = np.zeros((Q, 3))
        self.H, self.f = e((Q, nvar, nvar)), e((Q, nvar))
        self.A, self.bu, self.bl = e((Q, n_rows - nvar, nvar)), e((Q, n_rows)), e((Q, n_rows))
        self.finite, self.solved = e(Q, dtype=np.bool_), e(Q, dtype=np.bool_)
        self.filled = False  # the fixed entries of H, A and the bounds are written
        self.sol = QPResult.empty(Q, nvar)
        self.cmd, self.pred, self.slack = e((Q, 2)), e((Q, ny)), e(Q)
        self.label, self.moved = e(Q, dtype=np.int64), e(Q, dtype=np.bool_)
        # the period data of the compiled linearisations
        self.period = _Period(
            e((Q, 3, 3)),
            e((Q, 3, 2)),
            e((Q, 3)),
            e((Q, 3)),
            e((Q, 2)),
            e((Q, 2)),
            e((Q, 2)),
            e((Q, 2)),
        )
        self.u_lin = e((Q, 2))


class BatchedMPC:
    """Shared machinery for Q QPs of one structure: condensing, bounds, backend, fallbacks.

    Subclasses linearise their model and call :meth:`_solve`. Inputs inside are *deviations*
    ``u~ = u - u_lin`` from the linearisation input ``u_lin``. Fallbacks (per QP): statuses
    other than solved / solved-inaccurate (or a non-finite solution, or a solver exception)
    use the next increment of the last accepted plan ("shifted plan", at most ``Nc - 1``
    times in a row), then a "safe stop" (the largest allowed step towards zero velocity).
    Every command is then clipped to the rate box and the input box (15).
    """

    soft_outputs: bool = False

    def __init__(self, config: MPCConfig | None, Q: int) -> None:
        self.config = cfg = config or MPCConfig()
        self.Q = Q
        Np, Nc = cfg.Np, cfg.Nc
        self.nz = 2 * Nc
        self.nvar = self.nz + (1 if self.soft_outputs else 0)
        self.condense = Condenser(Np, Nc)
        self._Qbar = np.kron(np.eye(Np), np.asarray(cfg.Q))
        Qm = np.asarray(cfg.Q)
        # diagonal Q (the usual case): Qbar Psi is a row scaling
        self._qdiag = (
            np.tile(np.diag(Qm), Np) if np.count_nonzero(Qm - np.diag(np.diag(Qm))) == 0 else None
        )
        self._Rbar = np.kron(np.eye(Nc), np.asarray(cfg.R))
        self.diagnostics = MPCDiagnostics()
        self._u_box = cfg.u_bounds
        self._slack_weight = float(cfg.slack_weight)
        self._all_act = np.ones(Q, dtype=bool)
        self._all_rows = np.arange(Q)
        for a in (self._all_act, self._all_rows, *self._u_box):
            a.flags.writeable = False
        self.A = ConstraintMatrix(self.condense, self.soft_outputs, Q)
        self.n_rows = self.A.n_rows
        self.backend: QPBackend = BACKENDS[cfg.solver](self.A, Q, cfg)
        self._buffers()
        self.reset()

    def reset_rows(self, rows) -> None:
        """Forget plans and inputs of QPs ``rows`` (a new episode of those robots)."""
        self._plan[rows] = 0.0
        self._has_plan[rows] = False
        self._plan_age[rows] = 0
        self._u_prev[rows] = 0.0

    def override(self, rows: np.ndarray, u: np.ndarray) -> None:
        """The commands ``u`` (Q, 2) were issued instead of this period's plan for ``rows``.

        ``rows`` (Q,) bool: those QPs start their next period (rate bounds (15)) from ``u``
        and drop their plan (its shifted fallback no longer applies).
        """
        rows = np.asarray(rows, dtype=bool)
        self._u_prev[rows] = np.asarray(u, dtype=float)[rows]
        self._has_plan[rows] = False
        self._plan_age[rows] = 0

    def reset(self) -> None:
        """Forget the previous plans and inputs (solvers stay built; warm starts are kept)."""
        Q, Nc = self.Q, self.config.Nc
        self._plan = np.zeros((Q, Nc, 2))
        self._has_plan = np.zeros(Q, dtype=bool)
        self._plan_age = np.zeros(Q, dtype=np.int64)
        self._u_prev = np.zeros((Q, 2))  # absolute previous commands (zero at start)
        self.last_predictions: np.ndarray | None = None
        self.last_slacks = np.zeros(Q)

    def _buffers(self) -> None:
        """Per-period arrays of the QPs whose constant parts are filled once."""
        cfg, nz, Q, A = self.config, self.nz, self.Q, self.A
        self._lo = np.empty((Q, self.n_rows))
        self._hi = np.empty((Q, self.n_rows))
        self._du_max = np.array(cfg.du_max, dtype=float)
        du_max = np.tile(cfg.du_max, cfg.Nc)
        self._lo[:, A.du_rows], self._hi[:, A.du_rows] = -du_max, du_max
        if self.soft_outputs:
            self._hi[:, A.ylo_rows] = np.inf
            self._lo[:, A.yhi_rows] = -np.inf
            self._lo[:, -1], self._hi[:, -1] = 0.0, np.inf
            self._H = np.zeros((Q, nz + 1, nz + 1))
            self._H[:, nz, nz] = 2.0 * cfg.slack_weight
            self._g = np.zeros((Q, nz + 1))

    def _solve(self, p: _Period, active=None) -> np.ndarray:
        """Solve the Q QPs of one period; returns the deviation commands ``u~(k)`` (Q, 2).

        ``active`` (Q,) bool selects the QPs solved this call; the others keep their previous
        command and plan (and record nothing).
        """
        if active is None:
            act, rows = self._all_act, self._all_rows
        else:
            act = np.asarray(active, dtype=bool)
            rows = np.flatnonzero(act)
        if (
            _compiled.ENABLED
            and self._qdiag is not None
            and type(self.backend) is DAQPBackend  # a substituted backend takes the general path
        ):
            return self._solve_compiled(p, act, rows, active is None)
        qp, free = self._build_qp(p, rows)
        sol = QPResult.empty(self.Q, self.nvar)
        bad = ~_finite_data(qp, rows)
        if bad.any():  # never handed to a solver: its own status, then the fallbacks
            sol.status[rows[bad]] = STATUS_NON_FINITE
            qp = replace(qp, rows=rows[~bad])
        if len(qp.rows) and self._use_shortcut(len(qp.rows)):
            feas, res = self._shortcut(qp)
            sol.put(qp.rows[feas], res)
            qp = replace(qp, rows=qp.rows[~feas])
        if len(qp.rows):
            sol.put(qp.rows, self.backend.solve(qp))
        nz = self.nz
        ok = _accepted(sol.status) & np.isfinite(sol.x[:, :nz]).all(axis=1) & act
        dU = np.where(ok[:, None], sol.x[:, :nz], 0.0)
        pred = free + (qp.Psi @ dU[..., None])[..., 0]
        self.last_predictions = pred.reshape(self.Q, self.config.Np, 3)
        self.last_slacks = (
            np.where(ok, sol.x[:, nz], 0.0) if self.soft_outputs else np.zeros(self.Q)
        )
        du, labels = self._fallbacks(ok, dU, act, p.u_prev, p.u_stop)
        cmd, moved = self._project(p.u_prev, du, p.u_lo, p.u_hi)
        self.diagnostics.record(
            sol.status[rows].tolist(),
            sol.iterations[rows].tolist(),
            sol.solve_time[rows].tolist(),
            sol.wall_time[rows].tolist(),
            labels[rows].tolist(),
            moved[rows].tolist(),
            group=self.Q if active is None else 1,
        )
        return np.where(act[:, None], cmd, p.u_prev)

    def _solve_compiled(
        self, p: _Period, act: np.ndarray, rows: np.ndarray, all_rows: bool
    ) -> np.ndarray:
        """:meth:`_solve` with DAQP, its numpy work in compiled kernels.

        The same QPs (built by ``condense_qp``, checked by ``qp_finite``, which also starts
        the results, and written in DAQP's layout by ``daqp_arrays`` for the QPs DAQP
        solves), the same unconstrained shortcut (``shortcut_qp``) where
        :meth:`_use_shortcut` says so, the same per-QP DAQP calls, and the same fallbacks
        and projection (``post_solve``).
        """
        cfg, Q, soft = self.config, self.Q, self.soft_outputs
        b = self._kernel_buffers()
        y_lo, y_hi = (p.y_lo, p.y_hi) if soft else (b.no_y, b.no_y)
        # the period's arrays are float64 (numba compiles one variant per layout)
        condense_qp(
            p.A_T, p.B_T, p.w_T, p.x_err, p.u_prev, cfg.Np, cfg.Nc, self._qdiag,
            self._Rbar, b.M, b.free, b.Hz, b.gz,
        )  # fmt: skip
        sol = b.sol
        qp_finite(
            b.M, b.Hz, b.gz, p.u_lo, p.u_hi, p.u_prev, b.free, y_lo, y_hi, soft, b.finite,
            STATUS_UNSOLVED, *sol, b.solved,
        )  # fmt: skip
        finite = b.finite
        if not (finite.all() if all_rows else finite[rows].all()):  # never handed to a solver
            # (as _solve): their own status
            sol.status[rows[~finite[rows]]] = STATUS_NON_FINITE
            rows_ok = rows[finite[rows]]
        else:
            rows_ok = rows
        if len(rows_ok) and self._use_shortcut(len(rows_ok)):
            t0 = time.perf_counter()
            shortcut_qp(
                b.Hz, b.gz, b.M, b.free, p.u_lo, p.u_hi, p.u_prev, y_lo, y_hi, self._du_max,
                soft, rows_ok, 1e-9, sol.x, sol.status, b.solved,
            )  # fmt: skip
            per = (time.perf_counter() - t0) / len(rows_ok)
            hit = rows_ok[b.solved[rows_ok]]
            sol.solve_time[hit] = per
            sol.wall_time[hit] = per
            sol.iterations[hit] = 0
            rows_ok = rows_ok[~b.solved[rows_ok]]
        if len(rows_ok):  # DAQP's arrays of the QPs it solves
            daqp_arrays(
                b.M, b.free, b.Hz, b.gz, p.u_lo, p.u_hi, p.u_prev, y_lo, y_hi, self._du_max,
                cfg.Nc, soft, self._slack_weight, not b.filled, rows_ok, b.H, b.f, b.A, b.bu,
                b.bl,
            )  # fmt: skip
            b.filled = True
        it = cfg.max_iter
        for r in rows_ok:
            _daqp_solve(sol, r, b.H[r], b.f[r], b.A[r], b.bu[r], b.bl[r], it)
        post_solve(
            sol.x, sol.status, _ACCEPTED, act, self._plan, self._has_plan, self._plan_age,
            p.u_prev, p.u_stop, p.u_lo, p.u_hi, self._du_max, b.M, b.free, soft,
            b.cmd, b.pred, b.slack, b.label, b.moved,
        )  # fmt: skip
        self.last_predictions = b.pred.reshape(Q, cfg.Np, 3).copy()
        self.last_slacks = b.slack.copy()
        if all_rows:
            recs = [a.tolist() for a in sol[1:]]
            labels = _FALLBACK_LABELS[b.label].tolist()
            moved = b.moved.tolist()
        else:
            recs = [a[rows].tolist() for a in sol[1:]]
            labels = _FALLBACK_LABELS[b.label[rows]].tolist()
            moved = b.moved[rows].tolist()
        status, iters, solve_t, wall_t = recs
        self.diagnostics.record(
            status, iters, solve_t, wall_t, labels, moved, group=Q if all_rows else 1
        )
        return b.cmd.copy()

    def _kernel_buffers(self) -> _KernelBuffers:
        """The compiled path's arrays, made on first use (valid until the next period)."""
        b = self.__dict__.get("_kbuf")
        if b is None:
            b = self._kbuf = _KernelBuffers(self.Q, self.config, self.nvar, self.n_rows)
        return b

    def _condense_compiled(self, p: _Period):
        """``(Psi, free, H, g)`` of every QP by ``condense_qp`` (diagonal output weight)."""
        cfg, Q, nz, ny = self.config, self.Q, self.nz, 3 * self.config.Np
        M, Psi, free = np.empty((Q, cfg.Np, 3, 2)), np.empty((Q, ny, nz)), np.empty((Q, ny))
        Hz, gz = np.empty((Q, nz, nz)), np.empty((Q, nz))
        f64 = lambda a: np.ascontiguousarray(a, dtype=float)
        condense_qp(
            f64(p.A_T), f64(p.B_T), f64(p.w_T), f64(p.x_err), f64(p.u_prev), cfg.Np, cfg.Nc,
            self._qdiag, self._Rbar, M, free, Hz, gz,
        )  # fmt: skip
        psi_from_blocks(M, cfg.Nc, Psi)
        return Psi, free, Hz, gz

    def _build_qp(self, p: _Period, rows: np.ndarray) -> tuple[QP, np.ndarray]:
        """The condensed QPs (16)-(18) to solve for QPs ``rows``, and the free response of all Q.

        The free response is ``Lam xbar + Gam`` (Q, 3Np).
        """
        cfg, nz, A = self.config, self.nz, self.A
        if _compiled.ENABLED and self._qdiag is not None:  # the same sums, compiled
            Psi, free, Hz, gz = self._condense_compiled(p)
        else:
            xbar = np.concatenate([p.x_err, p.u_prev], axis=-1)
            Lam, Psi, Gam = self.condense(p.A_T, p.B_T, p.w_T)
            free = (Lam @ xbar[..., None])[..., 0] + Gam  # Y_ref = 0: references are zero errors
            QPsi = self._Qbar @ Psi if self._qdiag is None else self._qdiag[:, None] * Psi
            PsiT = np.ascontiguousarray(Psi.transpose(0, 2, 1))
            Hz = 2.0 * (PsiT @ QPsi + self._Rbar)
            gz = 2.0 * (QPsi.transpose(0, 2, 1) @ free[..., None])[..., 0]
        lo, hi = self._lo, self._hi
        lo[:, A.u_rows] = np.tile(p.u_lo - p.u_prev, cfg.Nc)
        hi[:, A.u_rows] = np.tile(p.u_hi - p.u_prev, cfg.Nc)
        if self.soft_outputs:
            assert p.y_lo is not None and p.y_hi is not None  # set by every soft-output MPC
            H, g = self._H, self._g
            H[:, :nz, :nz] = Hz
            g[:, :nz] = gz
            lo[:, A.ylo_rows] = np.tile(p.y_lo, cfg.Np) - free
            hi[:, A.yhi_rows] = np.tile(p.y_hi, cfg.Np) - free
        else:
            H, g = Hz, gz
        return QP(H, g, lo, hi, rows, Psi, A), free

    def _use_shortcut(self, n: int) -> bool:
        """Whether to try the unconstrained minimiser on a call that solves ``n`` QPs."""
        cfg = self.config
        if cfg.unconstrained_shortcut == "auto":
            return cfg.solver == "osqp" or n >= 8
        return cfg.unconstrained_shortcut == "on"

    def _shortcut(self, qp: QP) -> tuple[np.ndarray, QPResult]:
        """The exact solutions of the QPs ``qp.rows`` that need no solver.

        The unconstrained minimiser (eps = 0) is the QP's optimum wherever it satisfies every
        constraint (convex QP): checked row block by row block. Returns the mask over
        ``qp.rows`` of the QPs so solved and their results.
        """
        rows, nz, A = qp.rows, self.nz, self.A
        t0 = time.perf_counter()
        xu = np.linalg.solve(qp.P[rows, :nz, :nz], -qp.q[rows, :nz][..., None])[..., 0]
        cum = xu @ self.condense.Ibar.T
        lo, hi, tol = qp.l[rows], qp.u[rows], 1e-9
        feas = np.all(np.abs(xu) <= hi[:, A.du_rows] + tol, axis=1)
        feas &= np.all((cum >= lo[:, A.u_rows] - tol) & (cum <= hi[:, A.u_rows] + tol), 1)
        if self.soft_outputs:
            pred = (qp.Psi[rows] @ xu[..., None])[..., 0]
            feas &= np.all(pred >= lo[:, A.ylo_rows] - tol, axis=1)
            feas &= np.all(pred <= hi[:, A.yhi_rows] + tol, axis=1)
        res = QPResult.empty(int(feas.sum()), self.nvar)
        res.x[:, :nz] = xu[feas]
        if self.soft_outputs:
            res.x[:, nz] = 0.0
        res.status[:] = STATUS_SOLVED
        res.wall_time[:] = res.solve_time[:] = (time.perf_counter() - t0) / len(rows)
        return feas, res

    def _fallbacks(self, ok, dU, act, u_prev, u_stop) -> tuple[np.ndarray, np.ndarray]:
        """Increments (Q, 2) and fallback labels (see the class docstring); updates the plans.

        ``ok`` (Q,) marks the accepted solutions ``dU`` (Q, 2Nc) of the active QPs ``act``.
        """
        Nc = self.config.Nc
        du = np.zeros((self.Q, 2))
        self._plan[ok] = dU[ok].reshape(-1, Nc, 2)
        self._has_plan[ok] = True
        self._plan_age[ok] = 0
        du[ok] = self._plan[ok, 0]
        shift = act & ~ok & self._has_plan & (self._plan_age + 1 < Nc)
        self._plan_age[shift] += 1
        du[shift] = self._plan[shift, self._plan_age[shift]]
        stop = act & ~ok & ~shift
        self._has_plan[stop] = False
        du[stop] = u_stop[stop] - u_prev[stop]
        if ok.all():  # the usual case: no fallback
            labels = np.full(self.Q, "", dtype=object)
        else:
            labels = np.where(ok, "", np.where(shift, "shifted_plan", "safe_stop")).astype(object)
        return du, labels

    def _project(self, u_prev, du, u_lo, u_hi) -> tuple[np.ndarray, np.ndarray]:
        """Clip the increment to the rate box, then the command to the input box (15).

        If the previous input lies outside the input box by more than one increment, the
        input box wins (the rate limit is then violated; counted as a projection).
        """
        du_max = self.config.du_max
        du_c = np.clip(du, -du_max, du_max)
        cmd = np.clip(u_prev + du_c, u_lo, u_hi)
        moved = np.any(np.abs(cmd - (u_prev + du)) > 1e-6, -1)
        return cmd, moved


def leader_linearisation(ref_pose, ref_vel, d, include_d: bool):
    """``A``, ``B``, ``w`` of the leader's error dynamics at the reference, batched (Q, ...).

    ``d`` is a float, or one value per row (Q,).
    """
    th, vr, wr = ref_pose[..., 2], ref_vel[..., 0], ref_vel[..., 1]
    c, s = np.cos(th), np.sin(th)
    shape = th.shape
    A = np.zeros(shape + (3, 3))
    B = np.zeros(shape + (3, 2))
    w = np.zeros(shape + (3,))
    A[..., 0, 2] = -vr * s
    A[..., 1, 2] = vr * c
    B[..., 0, 0] = c
    B[..., 1, 0] = s
    B[..., 2, 1] = 1.0
    if include_d and np.any(np.asarray(d) != 0.0):
        A[..., 0, 2] -= d * wr * c
        A[..., 1, 2] -= d * wr * s
        B[..., 0, 1], B[..., 1, 1] = -d * s, d * c
        w[..., 0], w[..., 1] = -d * wr * s, d * wr * c
    return A, B, w


def _discretise_batch(A, B, w, T, method):
    if method == "euler":
        return np.eye(3) + T * A, T * B, T * w
    out = [discretise(a, b, ww, T, method) for a, b, ww in zip(A, B, w)]
    return tuple(np.stack(x) for x in zip(*out))


class BatchedLeaderMPC(BatchedMPC):
    """Motion MPC (13)/(17) of ``batch`` leaders: error ``q_l - q_r``, input ``[v, w] - u_r``.

    Point-mass model linearised at the reference (``include_d=False``, the paper's printed
    matrices): ``A = [[0,0,-v_r sin th_r],[0,0,v_r cos th_r],[0,0,0]]``,
    ``B = [[cos th_r, 0],[sin th_r, 0],[0, 1]]``. With ``include_d`` the offset enters ``A``,
    ``B`` and the known residual ``f(q_r, u_r) - q_r'`` as an affine term.
    """

    soft_outputs = False

    def __init__(self, config: MPCConfig | None = None, batch: int = 1) -> None:
        super().__init__(config, batch)

    def _d_rows(self, d) -> np.ndarray:
        """``d`` (a number, or one per QP) as one float per QP (Q,)."""
        if type(d) is float or type(d) is int:
            return np.full(self.Q, float(d))
        return np.array(np.broadcast_to(d, self.Q), dtype=float)

    def __call__(
        self, pose, ref_pose, ref_vel, d: float | np.ndarray = 0.0, active=None
    ) -> np.ndarray:
        """Commands ``[v_d, w_d]`` (batch, 2) from poses (batch, 3) and references.

        ``active`` (batch,) bool: re-plan only those leaders (others keep their command).
        """
        cfg = self.config
        pose = np.asarray(pose, dtype=float).reshape(self.Q, 3)
        ref_pose = np.asarray(ref_pose, dtype=float).reshape(self.Q, 3)
        ref_vel = np.asarray(ref_vel, dtype=float).reshape(self.Q, 2)
        lo, hi = self._u_box
        if _compiled.ENABLED and cfg.discretisation == "euler":
            period = self._kernel_buffers().period
            leader_period_data(
                pose, ref_pose, ref_vel, self._d_rows(d),
                cfg.include_d, cfg.T, self._u_prev, lo, hi, *period[:8],
            )  # fmt: skip
        else:
            A, B, w = leader_linearisation(ref_pose, ref_vel, d, cfg.include_d)
            A_T, B_T, w_T = _discretise_batch(A, B, w, cfg.T, cfg.discretisation)
            err = pose - ref_pose
            err[:, 2] = wrap_angle(err[:, 2])
            period = _Period(
                A_T, B_T, w_T, err, self._u_prev - ref_vel, lo - ref_vel, hi - ref_vel, -ref_vel
            )
        cmd_dev = self._solve(period, active)
        new = cmd_dev + ref_vel
        self._u_prev = (
            new if active is None else np.where(np.asarray(active)[:, None], new, self._u_prev)
        )
        return self._u_prev.copy()


def rigid_follower_velocity(desired: np.ndarray, leader_vel: np.ndarray) -> np.ndarray:
    """Follower velocity ``[v_f, w_f]`` that keeps a rigid slot ``X^d`` while the leader moves.

    The slot (at ``rho`` from the leader's axle centre, bearing ``psi``) moves as a point of the
    leader's rigid body; ``v_f`` is its velocity along the follower's heading
    ``th_l - beta``, ``w_f = w_l``. For the paper's slots and ``[v_r, w_r] = [2, 0.2]`` this gives
    the quoted ``[1.8, 0.2]`` and ``[2.2, 0.2]``.
    """
    rho, psi, beta = desired[..., 0], desired[..., 1], desired[..., 2]
    vl, wl = leader_vel[..., 0], leader_vel[..., 1]
    # In the leader frame: slot at rho (cos psi, sin psi); its velocity (vl - wl rho sin psi,
    # wl rho cos psi); follower heading at angle -beta.
    vx = vl - wl * rho * np.sin(psi)
    vy = wl * rho * np.cos(psi)
    vf = vx * np.cos(beta) - vy * np.sin(beta)
    return np.stack([vf, np.broadcast_to(wl, np.shape(vf))], axis=-1)


class BatchedFollowerMPC(BatchedMPC):
    """Formation MPC (14)/(19) for ``batch`` x ``n`` followers: error ``X - X^d``.

    Linearised at ``X^d`` and the follower reference velocity ``u_ref`` with the leader's
    measured ``(v_l, w_l)`` in the ``a_ij`` terms. ``X^d`` is not an equilibrium of (12) when
    ``d != 0``; the known residual ``f(X^d, u_ref)`` is carried as the affine term ``w``.
    Output constraints (18) are soft, with one slack per QP.
    """

    soft_outputs = True

    def __init__(
        self,
        desired: np.ndarray,
        config: MPCConfig | None = None,
        u_ref: np.ndarray | None = None,
        batch: int = 1,
    ) -> None:
        desired = np.asarray(desired, dtype=float)
        if desired.ndim == 1:
            desired = desired[None]
        if desired.ndim != 2 or desired.shape[1] != 3 or not np.all(np.isfinite(desired)):
            raise ValueError(f"desired must be finite [rho, psi, beta] rows, got {desired!r}")
        if np.any(desired[:, 0] <= 0):
            raise ValueError(f"desired rho must be > 0, got {desired[:, 0].tolist()!r}")
        self.desired = desired
        self.n = len(desired)
        self.batch = batch
        self.u_ref = None if u_ref is None else np.asarray(u_ref, dtype=float).reshape(self.n, 2)
        super().__init__(config, batch * self.n)
        cfg = self.config
        self._y_lo = np.stack(
            [
                cfg.rho_bounds[0] - desired[:, 0],
                np.full(self.n, -cfg.psi_dev_max),
                cfg.beta_bounds[0] - desired[:, 2],
            ],
            -1,
        )
        self._y_hi = np.stack(
            [
                cfg.rho_bounds[1] - desired[:, 0],
                np.full(self.n, cfg.psi_dev_max),
                cfg.beta_bounds[1] - desired[:, 2],
            ],
            -1,
        )
        self._ylo_q = np.tile(self._y_lo, (batch, 1))
        self._yhi_q = np.tile(self._y_hi, (batch, 1))
        self._desired_k = np.ascontiguousarray(desired)
        self._no_u_ref = np.zeros((self.n, 2))

    def __call__(
        self, formation, leader_vel, d: float, leader_ref_vel=None, active=None
    ) -> np.ndarray:
        """Commands (batch, n, 2) from formation states and leader velocities.

        The formation states are (batch, n, 3), the leader velocities (batch, 2); ``active``
        (batch,) bool re-plans only those formations.
        """
        cfg, B, n = self.config, self.batch, self.n
        X = np.asarray(formation, dtype=float).reshape(B, n, 3)
        act = None if active is None else np.repeat(np.asarray(active, dtype=bool), n)
        if _compiled.ENABLED and cfg.discretisation == "euler":
            kb = self._kernel_buffers()
            lv2 = np.ascontiguousarray(np.reshape(leader_vel, (B, 2)), dtype=float)
            base = lv2 if leader_ref_vel is None else np.reshape(leader_ref_vel, (B, 2))
            u_q = kb.u_lin
            lo, hi = self._u_box
            follower_period_data(
                np.ascontiguousarray(X.reshape(B * n, 3)), lv2,
                np.ascontiguousarray(base, dtype=float), self._desired_k,
                self._no_u_ref if self.u_ref is None else np.ascontiguousarray(self.u_ref),
                self.u_ref is None, float(d), cfg.T, self._u_prev, lo, hi, u_q, *kb.period[:8],
            )  # fmt: skip
            period = kb.period._replace(y_lo=self._ylo_q, y_hi=self._yhi_q)
            cmd_dev = self._solve(period, act)
            new = cmd_dev + u_q
            self._u_prev = new if act is None else np.where(act[:, None], new, self._u_prev)
            return self._u_prev.reshape(B, n, 2).copy()
        lv = np.broadcast_to(np.asarray(leader_vel, dtype=float).reshape(B, 1, 2), (B, n, 2))
        Xd = np.broadcast_to(self.desired, (B, n, 3))
        if self.u_ref is not None:
            u_lin = np.broadcast_to(self.u_ref, (B, n, 2))
        else:
            base = (
                lv
                if leader_ref_vel is None
                else np.broadcast_to(
                    np.asarray(leader_ref_vel, dtype=float).reshape(B, 1, 2), (B, n, 2)
                )
            )
            u_lin = rigid_follower_velocity(Xd, base)
        Q = B * n
        Xd_q, u_q, lv_q = Xd.reshape(Q, 3), u_lin.reshape(Q, 2), lv.reshape(Q, 2)
        A, Bm = formation_jacobians(Xd_q, u_q, lv_q, d)
        f0 = formation_rhs(Xd_q, u_q, lv_q, d)
        A_T, B_T, w_T = _discretise_batch(A, Bm, f0, cfg.T, cfg.discretisation)
        err = X.reshape(Q, 3) - Xd_q
        err[:, 1:] = wrap_angle(err[:, 1:])
        lo, hi = cfg.u_bounds
        ylo, yhi = self._ylo_q, self._yhi_q
        period = _Period(A_T, B_T, w_T, err, self._u_prev - u_q, lo - u_q, hi - u_q, -u_q, ylo, yhi)
        cmd_dev = self._solve(period, act)
        new = cmd_dev + u_q
        self._u_prev = new if act is None else np.where(act[:, None], new, self._u_prev)
        return self._u_prev.reshape(B, n, 2).copy()


class _SingleQP:
    """Unbatched views of a batch-1 MPC's state."""

    _u_prev: np.ndarray
    last_predictions: np.ndarray | None
    last_slacks: np.ndarray

    @property
    def u_prev(self) -> np.ndarray:
        return self._u_prev[0]

    @u_prev.setter
    def u_prev(self, value) -> None:
        self._u_prev[0] = value

    @property
    def last_prediction(self):
        return None if self.last_predictions is None else self.last_predictions[0]

    @property
    def last_slack(self) -> float:
        return float(self.last_slacks[0])


class LeaderMPC(_SingleQP, BatchedLeaderMPC):
    """The motion MPC for one leader: ``__call__(pose (3,), ref_pose, ref_vel, d) -> (2,)``."""

    def __init__(self, config: MPCConfig | None = None) -> None:
        super().__init__(config, 1)

    def __call__(
        self, pose, ref_pose, ref_vel, d: float | np.ndarray = 0.0, active=None
    ) -> np.ndarray:
        return super().__call__(pose, ref_pose, ref_vel, d, active)[0]


class FollowerMPC(_SingleQP, BatchedFollowerMPC):
    """The formation MPC for one follower: ``__call__(X (3,), leader_vel, d) -> (2,)``."""

    def __init__(self, desired, config: MPCConfig | None = None, u_ref=None) -> None:
        desired = np.asarray(desired, dtype=float)
        if desired.shape != (3,):
            raise ValueError(f"desired must be a finite [rho, psi, beta], got {desired!r}")
        super().__init__(desired, config, u_ref, 1)

    def __call__(
        self, formation, leader_vel, d: float, leader_ref_vel=None, active=None
    ) -> np.ndarray:
        return super().__call__(formation, leader_vel, d, leader_ref_vel, active)[0, 0]
