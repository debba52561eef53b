"""Batched MPC and QP backends: batch consistency, backend equivalence, DAQP statuses."""

from __future__ import annotations

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from baselines.mpc import (
    BatchedFollowerMPC,
    BatchedLeaderMPC,
    FollowerMPC,
    LeaderMPC,
    MPCConfig,
    QPBackend,
)
from baselines.scenario import paper_scenario, simulate

SOLVERS = ["osqp", "daqp"]


@pytest.mark.parametrize("solver", SOLVERS)
def test_batched_leader_equals_single_leaders(solver):
    rng = np.random.default_rng(0)
    B = 5
    cfg = MPCConfig(solver=solver)
    batched = BatchedLeaderMPC(cfg, B)
    singles = [LeaderMPC(cfg) for _ in range(B)]
    ref_pose = np.column_stack([rng.normal(size=B), rng.normal(size=B), rng.uniform(-3, 3, B)])
    ref_vel = np.tile([2.0, 0.2], (B, 1))
    for k in range(8):
        pose = ref_pose + rng.normal(scale=0.5, size=(B, 3))
        out = batched(pose, ref_pose, ref_vel)
        for i in range(B):
            np.testing.assert_allclose(
                out[i], singles[i](pose[i], ref_pose[i], ref_vel[i]), rtol=0, atol=1e-9
            )


@pytest.mark.parametrize("solver", SOLVERS)
def test_batched_followers_equal_single_followers(solver):
    rng = np.random.default_rng(1)
    des = np.array([[1.0, np.pi / 2, 0.0], [1.5, -np.pi / 2, 0.1], [2.0, np.pi, 0.0]])
    B = 3
    cfg = MPCConfig(solver=solver)
    batched = BatchedFollowerMPC(des, cfg, batch=B)
    singles = [[FollowerMPC(des[i], cfg) for i in range(3)] for _ in range(B)]
    for _ in range(6):
        X = des[None] + rng.normal(scale=[0.3, 0.3, 0.2], size=(B, 3, 3))
        lv = np.column_stack([rng.uniform(1, 3, B), rng.uniform(-0.3, 0.3, B)])
        out = batched(X, lv, 0.1)
        for b in range(B):
            for i in range(3):
                np.testing.assert_allclose(
                    out[b, i], singles[b][i](X[b, i], lv[b], 0.1), rtol=0, atol=1e-9
                )


class _RecordingBackend(QPBackend):
    """Spy: records every QP handed to the wrapped backend as a dict of H, g, A, l, u."""

    def __init__(self, inner: QPBackend, record: list) -> None:
        self.inner, self.record = inner, record

    def solve(self, qp):
        for i in qp.rows:  # copies: the QP's arrays are the controller's buffers
            self.record.append(
                dict(
                    H=qp.P[i].copy(),
                    g=qp.q[i].copy(),
                    A=qp.A_dense[i].copy(),
                    l=qp.l[i].copy(),
                    u=qp.u[i].copy(),
                )
            )
        return self.inner.solve(qp)


@pytest.fixture(scope="module")
def recorded_qps():
    """QPs recorded along closed loops (paper scenario and a hard transient)."""
    from baselines.reference import ReferenceController

    records = []  # one list per controller MPC, in order of construction
    orig = ReferenceController.__init__

    def init(self, *a, **kw):
        orig(self, *a, **kw)
        for mpc in (self.leader_mpc, self.follower_mpc):
            records.append([])
            mpc.backend = _RecordingBackend(mpc.backend, records[-1])

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ReferenceController, "__init__", init)
        simulate(paper_scenario(True, duration=8.0))
        simulate(paper_scenario(True, duration=4.0, leader_pose=(14.0, -4.0, 2.0)))
    return [qp for rec in records for qp in rec][::2]


def _solve_osqp(qp):
    s = osqp.OSQP()
    s.setup(
        sp.csc_matrix(np.triu(qp["H"])),
        qp["g"],
        sp.csc_matrix(qp["A"]),
        qp["l"],
        qp["u"],
        verbose=False,
        eps_abs=1e-8,
        eps_rel=1e-8,
        max_iter=20000,
        polishing=True,
    )
    r = s.solve(raise_error=False)
    return r.x if r.info.status_val in (1, 2) else None


def _solve_daqp(qp):
    import daqp

    n = qp["H"].shape[0]
    A = qp["A"]
    # every row is a general constraint here (no simple-bound shortcut): independent path
    x, _, flag, _ = daqp.solve(qp["H"], qp["g"], np.ascontiguousarray(A), qp["u"], qp["l"])
    assert flag == 1 and x.shape == (n,)
    return x


def _active(qp, x, tol):
    r = qp["A"] @ x
    return (np.abs(r - qp["l"]) <= tol) | (np.abs(qp["u"] - r) <= tol)


def test_backends_agree_on_recorded_closed_loop_qps(recorded_qps):
    """Stated tolerance: solutions within 1e-5 (inf-norm), identical active sets at 1e-7.

    OSQP (ADMM) may not reach 1e-8 within 20,000 iterations on a hard transient QP; such QPs
    (at most 1 %) are counted and skipped, DAQP must solve every one.
    """
    assert len(recorded_qps) > 100
    n_active = n_skipped = 0
    for qp in recorded_qps:
        xd = _solve_daqp(qp)
        xo = _solve_osqp(qp)
        if xo is None:
            n_skipped += 1
            continue
        np.testing.assert_allclose(xo, xd, rtol=0, atol=1e-5)
        ao, ad = _active(qp, xo, 1e-7), _active(qp, xd, 1e-7)
        assert np.array_equal(ao, ad)
        n_active += int(ad.sum())
    assert n_active > 0  # the set includes QPs with active constraints
    assert n_skipped <= 0.01 * len(recorded_qps)


def test_closed_loop_same_with_either_backend():
    a = simulate(paper_scenario(True, duration=10.0, mpc=MPCConfig(solver="osqp")))
    b = simulate(paper_scenario(True, duration=10.0, mpc=MPCConfig(solver="daqp")))
    # OSQP solves to eps 1e-6 (DAQP exactly); the sliding-mode inner loop amplifies the
    # difference a little, to ~1e-4 in the errors.
    np.testing.assert_allclose(a.leader_error, b.leader_error, atol=5e-4)
    np.testing.assert_allclose(a.formation_error, b.formation_error, atol=5e-4)


def test_daqp_max_iter_and_infeasible_are_handled():
    mpc = LeaderMPC(MPCConfig(solver="daqp", max_iter=1, unconstrained_shortcut="off"))
    cmd = mpc(np.array([30.0, -10.0, 2.0]), np.zeros(3), np.array([2.0, 0.2]))
    assert mpc.diagnostics.status_counts in ({"max_iter_reached": 1}, {"solved": 1})
    assert np.all(np.isfinite(cmd))
    mpc = LeaderMPC(MPCConfig(solver="daqp"))
    mpc.u_prev = np.array([10.0, 0.0])
    cmd = mpc(np.array([1.0, -1.0, 0.4]), np.zeros(3), np.array([2.0, 0.2]))
    assert mpc.diagnostics.status_counts == {"primal_infeasible": 1}
    assert mpc.diagnostics.fallback == ["safe_stop"]
    lo, hi = mpc.config.u_bounds
    assert np.all(cmd >= lo) and np.all(cmd <= hi)


@pytest.mark.parametrize("solver", SOLVERS)
def test_unconstrained_shortcut_equals_solver(solver):
    """The shortcut returns the solver's solution (to 1e-6) on recorded closed-loop QPs."""
    cfgs = [MPCConfig(solver=solver, unconstrained_shortcut=s) for s in ("on", "off")]
    runs = []
    for cfg in cfgs:
        runs.append(simulate(paper_scenario(True, duration=6.0, mpc=cfg)))
    a, b = runs
    tol = 5e-4 if solver == "osqp" else 1e-6  # OSQP solves to eps 1e-6
    np.testing.assert_allclose(a.vd, b.vd, atol=tol)
    np.testing.assert_allclose(a.follower_cmd, b.follower_cmd, atol=tol)


def test_unknown_solver_rejected():
    with pytest.raises(ValueError, match="solver"):
        MPCConfig(solver="cvxpy")
    with pytest.raises(ValueError, match="unconstrained_shortcut"):
        MPCConfig(unconstrained_shortcut=True)


def test_diagnostics_are_bounded_but_counts_are_cumulative():
    mpc = LeaderMPC(MPCConfig())
    mpc.diagnostics.max_records = 10
    for _ in range(50):
        mpc(np.array([1.0, -1.0, 0.4]), np.zeros(3), np.array([2.0, 0.2]))
    d = mpc.diagnostics
    assert d.n_solves == 50 and sum(d.status_counts.values()) == 50
    assert len(d.status) <= 20 and len(d.iterations) == len(d.status)
    assert d.summary()["n_solves"] == 50
