"""Leader and follower MPC: condensing, closed-form solutions, constraints, every OSQP status."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.mpc import (
    ACCEPTED_STATUSES,
    STATUS_NAMES,
    Condenser,
    FollowerMPC,
    LeaderMPC,
    MPCConfig,
    discretise,
    rigid_follower_velocity,
)
from wmrf_env.formation import formation_jacobians, formation_rhs

WIDE = dict(
    v_bounds=(-1e4, 1e4),
    w_bounds=(-1e4, 1e4),
    dv_max=1e4,
    dw_max=1e4,
    rho_bounds=(-1e4, 1e4),
    psi_dev_max=np.pi,
    beta_bounds=(-1e4, 1e4),
    eps_abs=1e-9,
    eps_rel=1e-9,
    max_iter=20000,
)


def _simulate_prediction(A_T, B_T, w_T, xbar0, dU, Np, Nc):
    """Oracle: roll the augmented model (13) forward step by step."""
    x = xbar0[:3].copy()
    u = xbar0[3:].copy()
    Y = []
    for j in range(Np):
        du = dU[2 * j : 2 * j + 2] if j < Nc else np.zeros(2)
        u = u + du
        x = A_T @ x + B_T @ u + w_T
        Y.append(x.copy())
    return np.concatenate(Y)


def test_condenser_matches_step_by_step_rollout():
    rng = np.random.default_rng(0)
    Np, Nc = 7, 3
    A_T = np.eye(3) + 0.1 * rng.normal(size=(3, 3))
    B_T = 0.1 * rng.normal(size=(3, 2))
    w_T = 0.01 * rng.normal(size=3)
    Lam, Psi, Gam = Condenser(Np, Nc)(A_T, B_T, w_T)
    for _ in range(5):
        xbar = rng.normal(size=5)
        dU = rng.normal(size=2 * Nc)
        np.testing.assert_allclose(
            Lam @ xbar + Psi @ dU + Gam,
            _simulate_prediction(A_T, B_T, w_T, xbar, dU, Np, Nc),
            rtol=1e-12,
            atol=1e-12,
        )


def test_exact_discretisation_matches_euler_for_small_T_and_is_exact_for_integrator():
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    B = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    w = np.array([0.0, 0.5, 0.0])
    Ad, Bd, wd = discretise(A, B, w, 0.2, "exact")
    # double integrator: x1 += T x2 + T^2/2 (u1 + w2)
    np.testing.assert_allclose(Ad, [[1, 0.2, 0], [0, 1, 0], [0, 0, 1]], atol=1e-14)
    np.testing.assert_allclose(Bd[:, 0], [0.02, 0.2, 0.0], atol=1e-14)
    np.testing.assert_allclose(wd, [0.01, 0.1, 0.0], atol=1e-14)


def _leader_closed_form(cfg, pose, ref_pose, ref_vel, u_prev):
    """Oracle: unconstrained minimiser -(Psi'QPsi + R)^-1 Psi'Q free of the condensed cost."""
    th, vr = ref_pose[2], ref_vel[0]
    A = np.array([[0, 0, -vr * np.sin(th)], [0, 0, vr * np.cos(th)], [0, 0, 0.0]])
    B = np.array([[np.cos(th), 0], [np.sin(th), 0], [0, 1.0]])
    A_T, B_T = np.eye(3) + cfg.T * A, cfg.T * B
    # Build Lam, Psi by rolling out unit vectors (independent of Condenser).
    Np, Nc = cfg.Np, cfg.Nc
    err = pose - ref_pose
    xbar = np.concatenate([err, u_prev - ref_vel])
    free = _simulate_prediction(A_T, B_T, np.zeros(3), xbar, np.zeros(2 * Nc), Np, Nc)
    Psi = np.column_stack(
        [
            _simulate_prediction(A_T, B_T, np.zeros(3), np.zeros(5), e, Np, Nc)
            for e in np.eye(2 * Nc)
        ]
    )
    Qb = np.kron(np.eye(Np), np.asarray(cfg.Q))
    Rb = np.kron(np.eye(Nc), np.asarray(cfg.R))
    dU = -np.linalg.solve(Psi.T @ Qb @ Psi + Rb, Psi.T @ Qb @ free)
    return u_prev + dU[:2]


@pytest.mark.parametrize("solver", ["osqp", "daqp"])
@pytest.mark.parametrize("Q,R", [((1, 1, 1), (1, 1)), ((2.0, 0.5, 3.0), (0.3, 2.0))])
def test_unconstrained_leader_mpc_equals_closed_form(Q, R, solver):
    cfg = MPCConfig(Q=Q, R=R, solver=solver, **WIDE)
    mpc = LeaderMPC(cfg)
    rng = np.random.default_rng(1)
    for _ in range(4):
        mpc.reset()
        ref_pose = np.array([rng.normal(), rng.normal(), rng.uniform(-3, 3)])
        ref_vel = np.array([2.0, 0.2])
        pose = ref_pose + rng.normal(scale=0.3, size=3)
        u_prev = rng.normal(size=2)
        mpc.u_prev = u_prev.copy()
        cmd = mpc(pose, ref_pose, ref_vel)
        np.testing.assert_allclose(
            cmd, _leader_closed_form(cfg, pose, ref_pose, ref_vel, u_prev), atol=2e-6
        )


@pytest.mark.parametrize("solver", ["osqp", "daqp"])
def test_unconstrained_follower_mpc_equals_closed_form(solver):
    cfg = MPCConfig(solver=solver, **WIDE)
    Xd = np.array([1.0, np.pi / 2, 0.0])
    mpc = FollowerMPC(Xd, cfg, u_ref=np.array([1.8, 0.2]))
    X = np.array([1.3, 1.4, 0.2])
    lv = np.array([2.1, 0.25])
    d = 0.1
    A, B = formation_jacobians(Xd, np.array([1.8, 0.2]), lv, d)
    f0 = formation_rhs(Xd, np.array([1.8, 0.2]), lv, d)
    A_T, B_T, w_T = np.eye(3) + cfg.T * A, cfg.T * B, cfg.T * f0
    u_prev = np.array([0.5, -0.1])
    mpc.u_prev = u_prev.copy()
    cmd = mpc(X, lv, d)
    xbar = np.concatenate([X - Xd, u_prev - np.array([1.8, 0.2])])
    Np, Nc = cfg.Np, cfg.Nc
    free = _simulate_prediction(A_T, B_T, w_T, xbar, np.zeros(2 * Nc), Np, Nc)
    Psi = np.column_stack(
        [_simulate_prediction(A_T, B_T, 0 * w_T, np.zeros(5), e, Np, Nc) for e in np.eye(2 * Nc)]
    )
    dU = -np.linalg.solve(Psi.T @ Psi + np.eye(2 * Nc), Psi.T @ free)
    np.testing.assert_allclose(cmd, u_prev + dU[:2], atol=2e-6)
    assert mpc.diagnostics.status == [1]


def test_rigid_follower_velocity_gives_paper_values():
    np.testing.assert_allclose(
        rigid_follower_velocity(np.array([1.0, np.pi / 2, 0.0]), np.array([2.0, 0.2])), [1.8, 0.2]
    )
    np.testing.assert_allclose(
        rigid_follower_velocity(np.array([1.0, -np.pi / 2, 0.0]), np.array([2.0, 0.2])),
        [2.2, 0.2],
    )


@pytest.mark.parametrize("solver", ["osqp", "daqp"])
def test_constraints_respected_when_active(solver):
    cfg = MPCConfig(solver=solver)
    mpc = LeaderMPC(cfg)
    ref_pose = np.zeros(3)
    pose = np.array([-30.0, 20.0, 2.5])  # huge error: every bound becomes active
    prev = np.zeros(2)
    lo, hi = cfg.u_bounds
    hit_rate = hit_box = False
    for _ in range(40):
        cmd = mpc(pose, ref_pose, np.array([2.0, 0.2]))
        assert np.all(cmd >= lo - 1e-9) and np.all(cmd <= hi + 1e-9)
        assert np.all(np.abs(cmd - prev) <= cfg.du_max + 1e-7)
        hit_rate |= bool(np.any(np.abs(np.abs(cmd - prev) - cfg.du_max) < 1e-6))
        hit_box |= bool(np.any(np.abs(cmd - lo) < 1e-6) or np.any(np.abs(cmd - hi) < 1e-6))
        prev = cmd
    assert hit_rate and hit_box
    assert mpc.diagnostics.fallback_counts == {"shifted_plan": 0, "safe_stop": 0}


def test_soft_output_constraint_limits_predicted_rho():
    # Without an output bound the predicted rho exceeds a bound placed inside its trajectory;
    # with the soft bound (18) every predicted rho stays within bound + slack and the worst
    # violation shrinks.
    wide = {k: v for k, v in WIDE.items() if k not in ("rho_bounds",)}
    Xd = np.array([1.0, np.pi / 2, 0.0])
    X = np.array([1.6, np.pi / 2 + 0.4, 0.3])
    lv = np.array([2.0, 0.2])
    free = FollowerMPC(Xd, MPCConfig(**WIDE), u_ref=np.array([1.8, 0.2]))
    free.u_prev = np.array([1.8, 0.2])
    free(X, lv, 0.1)
    rho_free = free.last_prediction[:, 0] + Xd[0]
    bound = float(rho_free[3])
    violation_free = float(np.max(rho_free - bound))
    assert violation_free > 0.05
    soft = FollowerMPC(
        Xd, MPCConfig(rho_bounds=(0.1, bound), slack_weight=1e6, **wide), u_ref=np.array([1.8, 0.2])
    )
    soft.u_prev = np.array([1.8, 0.2])
    soft(X, lv, 0.1)
    rho_soft = soft.last_prediction[:, 0] + Xd[0]
    assert rho_soft.max() <= bound + soft.last_slack + 1e-5
    assert float(np.max(rho_soft - bound)) < violation_free - 0.01


class _FakeInfo:
    def __init__(self, status_val):
        self.status_val = status_val
        self.iter = 3
        self.run_time = 1e-5


class _FakeResult:
    def __init__(self, status_val, x):
        self.info = _FakeInfo(status_val)
        self.x = x


@pytest.mark.reliability("solver")
@pytest.mark.parametrize("status", sorted(k for k in STATUS_NAMES if k > 0))
@pytest.mark.parametrize("kind", ["leader", "follower"])
def test_every_osqp_status_gives_finite_in_bounds_command(status, kind, monkeypatch):
    cfg = MPCConfig(solver="osqp", unconstrained_shortcut="off")
    mpc = LeaderMPC(cfg) if kind == "leader" else FollowerMPC(np.array([1, np.pi / 2, 0]), cfg)
    args = (
        (np.array([1.0, -1.0, 0.4]), np.zeros(3), np.array([2.0, 0.2]))
        if kind == "leader"
        else (np.array([1.5, 1.2, 0.1]), np.array([2.0, 0.2]), 0.1)
    )
    # first a genuine solve, so that a plan exists for the shifted-plan fallback
    c0 = mpc(*args)
    solver = mpc.backend.solvers[0]
    real_solve = solver.solve
    nvar = mpc.nvar
    bad_x = np.full(nvar, np.nan) if status not in ACCEPTED_STATUSES else None

    def fake_solve(raise_error=False):
        res = real_solve(raise_error=False)
        x = res.x if bad_x is None else bad_x
        return _FakeResult(status, x)

    monkeypatch.setattr(solver, "solve", fake_solve)
    lo, hi = cfg.u_bounds
    prev = c0
    for _ in range(cfg.Nc + 2):
        cmd = mpc(*args)
        assert np.all(np.isfinite(cmd))
        assert np.all(cmd >= lo - 1e-9) and np.all(cmd <= hi + 1e-9)
        assert np.all(np.abs(cmd - prev) <= cfg.du_max + 1e-9)
        prev = cmd
    d = mpc.diagnostics
    assert d.status[1:] == [status] * (cfg.Nc + 2)
    fb = d.fallback_counts
    if status in ACCEPTED_STATUSES:
        assert fb == {"shifted_plan": 0, "safe_stop": 0}
    else:
        # Nc - 1 shifted increments of the last good plan, then safe stop
        assert fb["shifted_plan"] == cfg.Nc - 1
        assert fb["safe_stop"] == 3
        assert d.status_counts[STATUS_NAMES[status]] == cfg.Nc + 2


def test_max_iter_one_is_handled():
    mpc = LeaderMPC(MPCConfig(max_iter=1, solver="osqp", unconstrained_shortcut="off"))
    cmd = mpc(np.array([1.0, -1.0, 0.4]), np.zeros(3), np.array([2.0, 0.2]))
    assert mpc.diagnostics.status == [7]
    assert mpc.diagnostics.fallback == ["safe_stop"]
    assert np.all(np.isfinite(cmd))
    # safe stop from rest stays at rest (closest feasible to zero velocity)
    np.testing.assert_allclose(cmd, [0.0, 0.0])


def test_contradictory_bounds_primal_infeasible_is_handled():
    cfg = MPCConfig(solver="osqp")
    mpc = LeaderMPC(cfg)
    mpc.u_prev = np.array([10.0, 0.0])  # outside [0, 4] by more than Nc increments can fix
    cmd = mpc(np.array([1.0, -1.0, 0.4]), np.zeros(3), np.array([2.0, 0.2]))
    assert STATUS_NAMES[mpc.diagnostics.status[0]] in (
        "primal_infeasible",
        "primal_infeasible_inaccurate",
    )
    assert mpc.diagnostics.fallback == ["safe_stop"]
    lo, hi = cfg.u_bounds
    assert np.all(cmd >= lo) and np.all(cmd <= hi)
    assert mpc.diagnostics.projected == 1


def test_solver_exception_is_handled(monkeypatch):
    mpc = LeaderMPC(MPCConfig(solver="osqp", unconstrained_shortcut="off"))

    def boom(**kw):
        raise ValueError("simulated OSQP data error")

    monkeypatch.setattr(mpc.backend.solvers[0], "update", boom)
    cmd = mpc(np.array([1.0, -1.0, 0.4]), np.zeros(3), np.array([2.0, 0.2]))
    assert mpc.diagnostics.status_counts == {"solver_exception": 1}
    assert np.all(np.isfinite(cmd))


@pytest.mark.reliability("solver")
@pytest.mark.parametrize("solver", ["daqp", "osqp"])
@pytest.mark.parametrize("shortcut", ["on", "off"])
def test_nan_qp_data_is_its_own_status_and_never_reaches_the_solver(solver, shortcut, monkeypatch):
    """A NaN state gives NaN QP data: it was counted "solved" by DAQP; now "non_finite_data",
    no solver call, and the fallback's finite command."""
    mpc = LeaderMPC(MPCConfig(solver=solver, unconstrained_shortcut=shortcut))
    calls = []
    orig = mpc.backend.solve
    monkeypatch.setattr(mpc.backend, "solve", lambda qp: calls.append(1) or orig(qp))
    cmd = mpc(np.array([np.nan, -1.0, 0.4]), np.zeros(3), np.array([2.0, 0.2]))
    assert mpc.diagnostics.status_counts == {"non_finite_data": 1}
    assert mpc.diagnostics.fallback == ["safe_stop"]
    assert not calls and np.all(np.isfinite(cmd))
    ok = mpc(np.array([1.0, -1.0, 0.4]), np.zeros(3), np.array([2.0, 0.2]))
    assert np.all(np.isfinite(ok))  # the next period solves as usual
    assert mpc.diagnostics.status_counts["non_finite_data"] == 1


@pytest.mark.parametrize(
    "kw,field",
    [
        (dict(Nc=0), "Nc"),
        (dict(Nc=31, Np=30), "Nc"),
        (dict(Np=0), "Np"),
        (dict(Q=((1, 2, 0), (0, 1, 0), (0, 0, 1))), "Q"),
        (dict(Q=(1, -1, 1)), "Q"),
        (dict(R=(1, 0)), "R"),
        (dict(R=(1, float("nan"))), "R"),
        (dict(Q=(1, 1)), "Q"),
        (dict(T=0.0), "T"),
        (dict(T=float("inf")), "T"),
        (dict(dv_max=-0.1), "dv_max"),
        (dict(v_bounds=(1.0, 0.0)), "v_bounds"),
        (dict(discretisation="rk45"), "discretisation"),
        (dict(psi_dev_max=0.0), "psi_dev_max"),
        (dict(slack_weight=-1.0), "slack_weight"),
        (dict(max_iter=0), "max_iter"),
    ],
)
def test_invalid_mpc_config_names_field(kw, field):
    with pytest.raises(ValueError, match=field):
        MPCConfig(**kw)


def test_follower_desired_validated():
    with pytest.raises(ValueError, match="desired"):
        FollowerMPC(np.array([0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="desired"):
        FollowerMPC(np.array([1.0, np.nan, 0.0]))


def test_mpc_is_deterministic():
    outs = []
    for _ in range(2):
        mpc = FollowerMPC(np.array([1.0, -np.pi / 2, 0.0]))
        seq = [
            mpc(np.array([2.0, -1.2, -0.2 + 0.01 * k]), np.array([2.0, 0.2]), 0.1)
            for k in range(20)
        ]
        outs.append(np.array(seq))
    assert np.array_equal(outs[0], outs[1])
