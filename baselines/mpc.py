"""Linear MPC of the paper: leader motion MPC (13)/(17) and follower formation MPC (14)/(19).

Both are condensed QPs over input increments, built once in OSQP and updated every period.

Prediction model (PAPER_NOTES items 1-3). The error dynamics are linearised and discretised
(forward Euler by default: ``A_T = I + T A``, ``B_T = T B``, ``w_T = T f0``)::

    x~(k+1) = A_T x~(k) + B_T u~(k) + w_T

with ``u~`` the input deviation from the linearisation input. The augmented state
``xbar = [x~(k); u~(k-1)]`` (size 5) gives eq. (13)/(14)::

    xbar(k+1) = Abar xbar(k) + Bbar du(k) + wbar,  Abar = [[A_T, B_T], [0, I2]],
    Bbar = [B_T; I2],  wbar = [w_T; 0],  y = Cbar xbar,  Cbar = [I3, 0].

Stacking ``j = 1..Np`` with ``du(k+i) = 0`` for ``i >= Nc`` (PAPER_NOTES: Delta u = 0 after Nc)::

    Y = Lam xbar(k) + Psi dU + Gam,
    Lam[j]     = Cbar Abar^j                          (3 Np x 5),
    Psi[j, i]  = Cbar Abar^(j-1-i) Bbar, i < min(j, Nc) (3 Np x 2 Nc, block lower triangular),
    Gam[j]     = sum_{i<j} Cbar Abar^i wbar           (3 Np),

and the inputs ``u~(k+i) = Ibar dU + 1_Nc (x) u~(k-1)`` with ``Ibar`` the block lower-triangular
matrix of 2x2 identities. Cost (16) as corrected in PAPER_NOTES item 1/2::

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
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sp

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
#: Statuses whose primal solution is used (checked finite, then projected onto the input box).
ACCEPTED_STATUSES = frozenset({1, 2})
#: Status recorded when OSQP raised during update/solve (e.g. invalid bounds).
STATUS_EXCEPTION = -1
STATUS_NAMES[STATUS_EXCEPTION] = "solver_exception"


@dataclass(frozen=True)
class MPCConfig:
    """MPC settings; defaults are the paper's Section 4 and PAPER_NOTES' constraint bounds."""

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
    discretisation: str = "euler"  # "euler" (paper) or "exact" (matrix exponential)
    include_d: bool = False  # leader only: offset d in the prediction model
    eps_abs: float = 1e-6
    eps_rel: float = 1e-6
    max_iter: int = 4000
    time_limit: float = 0.0  # s, 0 = none
    polish: bool = False
    scaling: int = 10  # OSQP's Ruiz scaling iterations (0 = off: ~40% faster here, see docs)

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
    """Continuous ``x' = A x + B u + w`` -> ``(A_T, B_T, w_T)`` (PAPER_NOTES item 3)."""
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
    """Builds ``Lam``, ``Psi``, ``Gam`` of the condensed prediction for fixed ``Np``, ``Nc``."""

    def __init__(self, Np: int, Nc: int, nx: int = 3, nu: int = 2) -> None:
        self.Np, self.Nc, self.nx, self.nu = Np, Nc, nx, nu
        j = np.arange(1, Np + 1)[:, None]
        i = np.arange(Nc)[None, :]
        k = j - 1 - i
        self._mask = (k >= 0).astype(float)[:, :, None, None]
        self._k = np.clip(k, 0, None)
        # Ibar: block lower-triangular ones, 2Nc x 2Nc.
        self.Ibar = np.kron(np.tril(np.ones((Nc, Nc))), np.eye(nu))

    def __call__(self, A_T: np.ndarray, B_T: np.ndarray, w_T: np.ndarray):
        nx, nu, Np, Nc = self.nx, self.nu, self.Np, self.Nc
        n = nx + nu
        Abar = np.zeros((n, n))
        Abar[:nx, :nx] = A_T
        Abar[:nx, nx:] = B_T
        Abar[nx:, nx:] = np.eye(nu)
        Bbar = np.vstack([B_T, np.eye(nu)])
        wbar = np.concatenate([w_T, np.zeros(nu)])
        # CA[j] = Cbar Abar^j, j = 0..Np (rows of the powers; Cbar selects the first nx rows).
        CA = np.empty((Np + 1, nx, n))
        P = np.eye(n)
        for jj in range(Np + 1):
            CA[jj] = P[:nx]
            P = P @ Abar
        Lam = CA[1:].reshape(Np * nx, n)
        M = CA[:Np] @ Bbar  # (Np, nx, nu): Cbar Abar^k Bbar
        blocks = M[self._k] * self._mask  # (Np, Nc, nx, nu)
        Psi = blocks.transpose(0, 2, 1, 3).reshape(Np * nx, Nc * nu)
        G = CA[:Np] @ wbar  # (Np, nx)
        Gam = np.cumsum(G, axis=0).reshape(Np * nx)
        return Lam, Psi, Gam


def _pattern(rows: np.ndarray, cols: np.ndarray, shape) -> tuple[sp.csc_matrix, np.ndarray]:
    """A csc matrix with a fixed structural pattern and the map csc-data-order -> list order."""
    ids = np.arange(1, rows.size + 1, dtype=float)
    mat = sp.csc_matrix((ids, (rows, cols)), shape=shape)
    perm = mat.data.astype(np.int64) - 1
    return mat, perm


@dataclass
class MPCDiagnostics:
    """Per-step solver records and event counters (never reset by ``reset()``; see ``clear``)."""

    status: list[int] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    solve_time: list[float] = field(default_factory=list)  # s, OSQP's own run_time
    wall_time: list[float] = field(default_factory=list)  # s, update + solve through Python
    fallback: list[str] = field(default_factory=list)  # "", "shifted_plan" or "safe_stop"
    projected: int = 0  # commands moved onto the feasible input box after the solve

    def clear(self) -> None:
        for f in ("status", "iterations", "solve_time", "wall_time", "fallback"):
            getattr(self, f).clear()
        self.projected = 0

    @property
    def status_counts(self) -> dict[str, int]:
        return {STATUS_NAMES[k]: v for k, v in sorted(Counter(self.status).items())}

    @property
    def fallback_counts(self) -> dict[str, int]:
        c = Counter(f for f in self.fallback if f)
        return {"shifted_plan": c.get("shifted_plan", 0), "safe_stop": c.get("safe_stop", 0)}

    def summary(self) -> dict:
        st = np.asarray(self.solve_time)
        wt = np.asarray(self.wall_time)
        out = {
            "n_solves": len(self.status),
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


class CondensedMPC:
    """Shared machinery: the QP in OSQP, built once; status handling; fallbacks; diagnostics.

    Subclasses linearise their model and call :meth:`_solve_qp`. Inputs inside are
    *deviations* ``u~ = u - u_lin`` from the linearisation input ``u_lin``.
    """

    soft_outputs: bool = False

    def __init__(self, config: MPCConfig | None = None) -> None:
        self.config = config = config or MPCConfig()
        Np, Nc = config.Np, config.Nc
        self.nz = 2 * Nc
        self.nvar = self.nz + (1 if self.soft_outputs else 0)
        self.condense = Condenser(Np, Nc)
        Q = np.asarray(config.Q)
        self._Qbar = np.kron(np.eye(Np), Q)
        self._Rbar = np.kron(np.eye(Nc), np.asarray(config.R))
        self.diagnostics = MPCDiagnostics()
        self._build_solver()
        self.reset()

    # -- QP structure -------------------------------------------------------------------------
    def _build_solver(self) -> None:
        cfg, nz, nvar = self.config, self.nz, self.nvar
        iu, ju = np.triu_indices(nz)
        prow, pcol = iu, ju
        if self.soft_outputs:
            prow = np.append(prow, nz)
            pcol = np.append(pcol, nz)
        self._P, self._P_perm = _pattern(prow, pcol, (nvar, nvar))
        self._triu = (iu, ju)

        Ibar = self.condense.Ibar
        rows, cols, vals = [np.arange(nz)], [np.arange(nz)], [np.ones(nz)]
        ti, tj = np.nonzero(Ibar)
        rows.append(nz + ti)
        cols.append(tj)
        vals.append(Ibar[ti, tj])
        n_rows = 2 * nz
        if self.soft_outputs:
            ny = 3 * cfg.Np
            # The Psi blocks: structurally dense below the block diagonal (ids in list order).
            pi_, pj_ = np.nonzero(np.kron(self.condense._mask[:, :, 0, 0], np.ones((3, 2))))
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
        rows_a = np.concatenate(rows)
        cols_a = np.concatenate(cols)
        self._A_vals = np.concatenate(vals)
        self._A, self._A_perm = _pattern(rows_a, cols_a, (n_rows, nvar))
        self._A.data = self._A_vals[self._A_perm]
        self.n_rows = n_rows
        P = self._P.copy()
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
        self._solver = osqp.OSQP()
        self._solver.setup(
            P,
            np.zeros(nvar),
            self._A,
            -np.ones(n_rows),
            np.ones(n_rows),
            **settings,
        )

    def reset(self) -> None:
        """Forget the previous plan (the solver stays built; its warm start is kept)."""
        self._plan: np.ndarray | None = None
        self._plan_age = 0
        self.last_prediction: np.ndarray | None = None
        self.last_slack = 0.0

    # -- one solve ----------------------------------------------------------------------------
    def _solve_qp(
        self,
        A_T: np.ndarray,
        B_T: np.ndarray,
        w_T: np.ndarray,
        x_err: np.ndarray,
        u_prev_dev: np.ndarray,
        u_lo_dev: np.ndarray,
        u_hi_dev: np.ndarray,
        stop_dev: np.ndarray,
        y_lo: np.ndarray | None = None,
        y_hi: np.ndarray | None = None,
    ) -> np.ndarray:
        """Solve one period; returns the deviation command ``u~(k)`` (finite, inside the box).

        ``stop_dev`` is the deviation of the safe-stop input (zero velocity) for fallback 2.
        """
        cfg, nz, Nc = self.config, self.nz, self.config.Nc
        Lam, Psi, Gam = self.condense(A_T, B_T, w_T)
        xbar = np.concatenate([x_err, u_prev_dev])
        free = Lam @ xbar + Gam  # Y_ref = 0: the references are zero errors
        QPsi = self._Qbar @ Psi
        H = 2.0 * (Psi.T @ QPsi + self._Rbar)
        g = 2.0 * (QPsi.T @ free)
        Px_list = H[self._triu]
        q = g
        if self.soft_outputs:
            Px_list = np.append(Px_list, 2.0 * cfg.slack_weight)
            q = np.append(g, 0.0)
        du_max = np.tile(cfg.du_max, Nc)
        l = [-du_max, np.tile(u_lo_dev - u_prev_dev, Nc)]
        u = [du_max, np.tile(u_hi_dev - u_prev_dev, Nc)]
        Ax = None
        if self.soft_outputs:
            ylo = np.tile(y_lo, cfg.Np) - free
            yhi = np.tile(y_hi, cfg.Np) - free
            inf = np.full(ylo.size, np.inf)
            l += [ylo, -inf, [0.0]]
            u += [inf, yhi, [np.inf]]
            vals = self._A_vals
            npsi = self._psi_idx[0].size
            psi_vals = Psi[self._psi_idx]
            o1, o2 = self._psi_off
            vals[o1 : o1 + npsi] = psi_vals
            vals[o2 : o2 + npsi] = psi_vals
            Ax = vals[self._A_perm]
        lo = np.concatenate(l)
        hi = np.concatenate(u)

        t0 = time.perf_counter()
        try:
            if Ax is None:
                self._solver.update(Px=Px_list[self._P_perm], q=q, l=lo, u=hi)
            else:
                self._solver.update(Px=Px_list[self._P_perm], Ax=Ax, q=q, l=lo, u=hi)
            res = self._solver.solve(raise_error=False)
            status = int(res.info.status_val)
            x = res.x
            iters, solve_time = int(res.info.iter), float(res.info.run_time)
        except Exception:  # OSQP raises on invalid data (e.g. l > u); handled as a failed solve
            status, x, iters, solve_time = STATUS_EXCEPTION, None, 0, 0.0
        wall = time.perf_counter() - t0
        d = self.diagnostics
        d.status.append(status)
        d.iterations.append(iters)
        d.solve_time.append(solve_time)
        d.wall_time.append(wall)

        ok = status in ACCEPTED_STATUSES and x is not None and np.all(np.isfinite(x[:nz]))
        if ok:
            dU = np.array(x[:nz])
            # Predicted outputs (error coordinates) and slack of the accepted plan.
            self.last_prediction = (free + Psi @ dU).reshape(cfg.Np, 3)
            self.last_slack = float(x[nz]) if self.soft_outputs else 0.0
            plan = dU.reshape(Nc, 2)
            self._plan, self._plan_age = plan, 0
            du = plan[0]
            d.fallback.append("")
        elif self._plan is not None and self._plan_age + 1 < Nc:
            # Fallback 1: the next increment of the last accepted plan (shifted plan).
            self._plan_age += 1
            du = self._plan[self._plan_age]
            d.fallback.append("shifted_plan")
        else:
            # Fallback 2: safe stop, decelerate towards zero velocity as fast as allowed.
            self._plan = None
            du = stop_dev - u_prev_dev
            d.fallback.append("safe_stop")
        return self._project(u_prev_dev, du, u_lo_dev, u_hi_dev)

    def _project(self, u_prev, du, u_lo, u_hi) -> np.ndarray:
        """Clip the increment to the rate box, then the command to the input box (15).

        If the previous input lies outside the input box by more than one increment, the
        input box wins (the rate limit is then violated; counted as a projection).
        """
        du_max = self.config.du_max
        du_c = np.clip(du, -du_max, du_max)
        cmd = np.clip(u_prev + du_c, u_lo, u_hi)
        if np.any(np.abs(cmd - (u_prev + du)) > 1e-6):
            self.diagnostics.projected += 1
        return cmd


@dataclass(frozen=True)
class LeaderMPCOutput:
    command: np.ndarray  # [v_d, w_d] absolute, m/s and rad/s
    error: np.ndarray  # q_l - q_r (theta wrapped)


class LeaderMPC(CondensedMPC):
    """Motion MPC (13)/(17) of the leader: error state ``q_l - q_r``, input ``[v, w] - [v_r, w_r]``.

    Point-mass model linearised at the reference (``include_d=False``, the paper's printed
    matrices): ``A = [[0,0,-v_r sin th_r],[0,0,v_r cos th_r],[0,0,0]]``,
    ``B = [[cos th_r, 0],[sin th_r, 0],[0, 1]]``. With ``include_d`` the offset enters ``A``,
    ``B`` and the known residual ``f(q_r, u_r) - q_r'`` as an affine term.
    """

    soft_outputs = False

    def reset(self) -> None:
        super().reset()
        self.u_prev = np.zeros(2)  # absolute previous command (PAPER_NOTES: zero at start)

    def __call__(
        self, pose: np.ndarray, ref_pose: np.ndarray, ref_vel: np.ndarray, d: float = 0.0
    ) -> np.ndarray:
        cfg = self.config
        th, vr, wr = float(ref_pose[2]), float(ref_vel[0]), float(ref_vel[1])
        c, s = np.cos(th), np.sin(th)
        A = np.array([[0.0, 0.0, -vr * s], [0.0, 0.0, vr * c], [0.0, 0.0, 0.0]])
        B = np.array([[c, 0.0], [s, 0.0], [0.0, 1.0]])
        w = np.zeros(3)
        if cfg.include_d and d != 0.0:
            A[0, 2] -= d * wr * c
            A[1, 2] -= d * wr * s
            B[0, 1], B[1, 1] = -d * s, d * c
            w = np.array([-d * wr * s, d * wr * c, 0.0])
        A_T, B_T, w_T = discretise(A, B, w, cfg.T, cfg.discretisation)
        err = np.asarray(pose, dtype=float) - np.asarray(ref_pose, dtype=float)
        err[2] = wrap_angle(err[2])
        u_lin = np.array([vr, wr])
        lo, hi = cfg.u_bounds
        cmd_dev = self._solve_qp(
            A_T, B_T, w_T, err, self.u_prev - u_lin, lo - u_lin, hi - u_lin, -u_lin
        )
        self.u_prev = cmd_dev + u_lin
        return self.u_prev.copy()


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


class FollowerMPC(CondensedMPC):
    """Formation MPC (14)/(19): error state ``X - X^d``, input ``[v_f, w_f] - u_ref``.

    Linearised at ``X^d`` and the follower reference velocity ``u_ref`` with the leader's
    measured ``(v_l, w_l)`` in the ``a_ij`` terms. ``X^d`` is not an equilibrium of (12) when
    ``d != 0``; the known residual ``f(X^d, u_ref)`` is carried as the affine term ``w``.
    Output constraints (18) are soft, with one slack.
    """

    soft_outputs = True

    def __init__(
        self,
        desired: np.ndarray,
        config: MPCConfig | None = None,
        u_ref: np.ndarray | None = None,
    ) -> None:
        desired = np.asarray(desired, dtype=float)
        if desired.shape != (3,) or not np.all(np.isfinite(desired)):
            raise ValueError(f"desired must be a finite [rho, psi, beta], got {desired!r}")
        if desired[0] <= 0:
            raise ValueError(f"desired rho must be > 0, got {desired[0]!r}")
        self.desired = desired
        self.u_ref = None if u_ref is None else np.asarray(u_ref, dtype=float)
        super().__init__(config)
        cfg = self.config
        self._y_lo = np.array(
            [cfg.rho_bounds[0] - desired[0], -cfg.psi_dev_max, cfg.beta_bounds[0] - desired[2]]
        )
        self._y_hi = np.array(
            [cfg.rho_bounds[1] - desired[0], cfg.psi_dev_max, cfg.beta_bounds[1] - desired[2]]
        )

    def reset(self) -> None:
        super().reset()
        self.u_prev = np.zeros(2)

    def __call__(
        self,
        formation: np.ndarray,
        leader_vel: np.ndarray,
        d: float,
        leader_ref_vel: np.ndarray | None = None,
    ) -> np.ndarray:
        cfg, Xd = self.config, self.desired
        if self.u_ref is not None:
            u_lin = self.u_ref
        else:
            base = leader_vel if leader_ref_vel is None else leader_ref_vel
            u_lin = rigid_follower_velocity(Xd, np.asarray(base, dtype=float))
        lv = np.asarray(leader_vel, dtype=float)
        A, B = formation_jacobians(Xd, u_lin, lv, d)
        f0 = formation_rhs(Xd, u_lin, lv, d)
        A_T, B_T, w_T = discretise(A, B, f0, cfg.T, cfg.discretisation)
        err = np.asarray(formation, dtype=float) - Xd
        err[1:] = wrap_angle(err[1:])
        lo, hi = cfg.u_bounds
        cmd_dev = self._solve_qp(
            A_T,
            B_T,
            w_T,
            err,
            self.u_prev - u_lin,
            lo - u_lin,
            hi - u_lin,
            -u_lin,
            self._y_lo,
            self._y_hi,
        )
        self.u_prev = cmd_dev + u_lin
        return self.u_prev.copy()
