"""The compiled kernels (wmrf_env.robots._kernels) against the numpy reference paths.

Oracle: the same closed loops with the kernels switched off (``wmrf_env._compiled.ENABLED = False``
makes every caller take its numpy path); trajectories must agree within 1e-12 (m, rad) and
the observations, rewards and terminations of the envs exactly where nothing chatters.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import ATSMC_OPTIONS

from baselines.scenario import paper_scenario, simulate
from wmrf_env import _compiled
from wmrf_env.disturbances import (
    ConstantDisturbance,
    CoulombViscous,
    Disturbance,
    GaussianBumps,
    PaperDisturbance,
    ScaledDisturbance,
    SinusoidDisturbance,
    SumDisturbance,
)
from wmrf_env.dynamics import initial_robot_state
from wmrf_env.params import RobotParams
from wmrf_env.robots.atsmc import ATSMC, ATSMCConfig
from wmrf_env.robots.base import PlantArrays
from wmrf_env.robots.kinematic import kinematic_substeps
from wmrf_env.robots.velocity_loop import (
    INNER_LOG_KEYS,
    LeaderLoopState,
    compile_disturbance,
    leader_period,
)
from wmrf_env.vector import FormationVectorEnv

pytestmark = pytest.mark.skipif(not _compiled.ENABLED, reason="kernels off (numba or env var)")
P = RobotParams()


def _both(monkeypatch, fn):
    """``fn()`` with the kernels on, then off."""
    on = fn()
    monkeypatch.setattr(_compiled, "ENABLED", False)
    off = fn()
    monkeypatch.setattr(_compiled, "ENABLED", True)
    return on, off


@pytest.mark.parametrize("compensation", [True, False])
def test_the_paper_run_is_the_numpy_run(monkeypatch, compensation):
    """The 40 s paper scenario (1 ms ATSMC, 1,200 QPs, kinematic followers): every logged
    trajectory within 1e-12 (m, rad, m/s, rad/s), the inner torques within 1e-10 N."""
    cfg = paper_scenario(compensation)
    a, b = _both(monkeypatch, lambda: simulate(cfg))
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, dict):
            arrays = [k for k in x if isinstance(x[k], np.ndarray)]
            for k in arrays:  # torques (N) carry the state's rounding times the gains
                tol = 1e-10 if k in ("u", "u_raw", "F_hat") else 1e-12
                np.testing.assert_allclose(x[k], y[k], rtol=0, atol=tol, err_msg=k)
            assert f.name != "inner" or set(arrays) == set(INNER_LOG_KEYS)
        elif isinstance(x, np.ndarray) and x.dtype.kind == "f":
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-12, err_msg=f.name)


def _rollout(kw, steps=150, seed=3):
    env = FormationVectorEnv(4, **kw)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(0)
    out = [obs]
    for _ in range(steps):
        act = rng.uniform(-1, 1, env.action_space.shape)
        obs, rew, term, trunc, _ = env.step(act)
        out += [obs, rew, term, trunc]
    return out


@pytest.mark.parametrize(
    "kw",
    [
        dict(preset="random", episode_seconds=6.0),  # velocity-tracked leader, random bumps
        dict(  # Coulomb/viscous friction inside the engine's ScaledDisturbance
            preset="random",
            episode_seconds=6.0,
            disturbance_ranges={"coulomb": (1.0, 3.0), "viscous": (0.5, 2.0)},
            param_randomization=0.3,
        ),
        dict(preset="paper", episode_seconds=3.0, leader_action="velocity"),
        dict(  # every robot torque-level: the torque-hold kernel, with friction and mismatch
            preset="random",
            episode_seconds=6.0,
            leader_action="torque",
            follower_action="torque",
            follower_dynamics="torque",
            disturbance_ranges={"coulomb": (1.0, 3.0), "viscous": (0.5, 2.0)},
            param_randomization=0.3,
        ),
    ],
    ids=["random", "coulomb_viscous_mismatch", "paper", "torque"],
)
def test_batched_envs_step_as_on_the_numpy_path(monkeypatch, kw):
    a, b = _both(monkeypatch, lambda: _rollout(kw))
    for x, y in zip(a, b):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("cfg", ATSMC_OPTIONS)
def test_a_batched_period_with_every_option_is_the_numpy_period(monkeypatch, cfg):
    """B = 5 robots with their own plants (d, inertia), torque offsets, an actuator limit
    and a scaled sum of every disturbance class, over 20 periods: state and every log."""
    rng = np.random.default_rng(1)
    B, K = 5, 20
    n = int(round(0.1 / cfg.dt))
    a = ATSMC(P.inertia_diag, cfg)
    k = (B, 2, 2)
    dist = ScaledDisturbance(
        SumDisturbance(
            (
                ConstantDisturbance(rng.uniform(-1, 1, (B, 2))),
                SinusoidDisturbance(
                    rng.uniform(0, 1, k), rng.uniform(0, 3, k), rng.uniform(size=k)
                ),
                GaussianBumps(rng.uniform(5, 20, k), rng.uniform(0, 2, k), rng.uniform(0.2, 1, k)),
                CoulombViscous(rng.uniform(1, 3, (B, 2)), rng.uniform(0.5, 2, (B, 2))),
            )
        ),
        np.array([1.0, 0.0, 1.0, 1.0, 0.5]),
    )
    assert compile_disturbance(dist) is not None
    inertia = P.inertia_diag * rng.uniform(0.7, 1.3, (B, 2))
    plant = PlantArrays(inertia, rng.uniform(0.05, 0.2, B))
    rob = initial_robot_state(rng.uniform(-1, 1, (B, 3)))

    def run():
        loop = LeaderLoopState(rob, a.initial_state((B,)), rob[:, [3, 2]].copy(), np.zeros((B, 2)))
        log = {key: np.zeros((K * n, B, 2)) for key in INNER_LOG_KEYS}
        g = np.random.default_rng(2)
        for j in range(K):
            loop = leader_period(
                loop,
                g.uniform(0, 2, (B, 2)),
                0.1 * j,
                0.1,
                a,
                plant,
                dist,
                torque_offset=g.uniform(-2, 2, (B, 2)),
                actuator_limit=np.array([12.0, 4.0]),
                log=log,
                log_start=j * n,
            )
        return loop, log

    (la, ga), (lb, gb) = _both(monkeypatch, run)
    np.testing.assert_allclose(la.robot, lb.robot, rtol=0, atol=1e-12)
    np.testing.assert_allclose(la.ctrl.E, lb.ctrl.E, rtol=0, atol=1e-12)
    np.testing.assert_allclose(la.ctrl.F_hat, lb.ctrl.F_hat, rtol=1e-12, atol=1e-12)
    for key in INNER_LOG_KEYS:
        np.testing.assert_allclose(ga[key], gb[key], rtol=1e-12, atol=1e-12, err_msg=key)


class _Ramp(Disturbance):
    """A time-only class the kernel does not know: numpy evaluates it for the period."""

    def __call__(self, t, vel):
        t = np.asarray(t, dtype=float)
        return np.broadcast_to(
            0.5 * t[..., None], np.broadcast_shapes(t.shape, np.shape(vel)[:-1]) + (2,)
        )


def test_how_disturbances_compile_and_the_ones_that_do_not():
    cv = CoulombViscous(np.ones(2), np.ones(2))
    paper = compile_disturbance(PaperDisturbance())
    assert paper.coulomb_viscous is None and paper.time is None and len(paper.terms) == 3
    assert compile_disturbance(cv).terms == ()
    assert compile_disturbance(SumDisturbance((PaperDisturbance(), cv))).coulomb_viscous is cv
    assert compile_disturbance(SumDisturbance((cv, PaperDisturbance()))) is None  # cv first
    assert compile_disturbance(SumDisturbance((cv, cv))) is None
    ramp = compile_disturbance(_Ramp())
    assert ramp.terms is None and isinstance(ramp.time, _Ramp)  # evaluated by numpy


@pytest.mark.parametrize("dist", [PaperDisturbance(), _Ramp()], ids=["paper", "other_class"])
def test_an_unbatched_period_with_a_shared_disturbance(monkeypatch, dist):
    """One robot of shape (6,) (as the paper scenario steps it) with the paper's (33) or a
    time-only class the kernel does not know, logs on: the numpy path's numbers."""
    cfg = ATSMCConfig(boundary_layer=0.02)
    a = ATSMC(P.inertia_diag, cfg)
    rob = initial_robot_state(np.array([1.0, -1.0, 0.3]))

    def run():
        loop = LeaderLoopState(rob, a.initial_state(), rob[[3, 2]].copy(), np.zeros(2))
        log = {key: np.zeros((30 * 100, 2)) for key in INNER_LOG_KEYS}
        for j in range(30):
            vd = np.array([1.0 + 0.1 * j, 0.2])
            loop = leader_period(
                loop, vd, 11.0 + 0.1 * j, 0.1, a, P, dist, log=log, log_start=j * 100
            )
        return loop, log

    (la, ga), (lb, gb) = _both(monkeypatch, run)
    np.testing.assert_allclose(la.robot, lb.robot, rtol=0, atol=1e-12)
    for key in INNER_LOG_KEYS:
        np.testing.assert_allclose(ga[key], gb[key], rtol=1e-12, atol=1e-12, err_msg=key)


@pytest.mark.parametrize(
    "dist",
    [
        PaperDisturbance(),
        _Ramp(),
        ScaledDisturbance(
            SumDisturbance((PaperDisturbance(), CoulombViscous(np.ones(2), 0.5 * np.ones(2)))),
            np.array([0.5, 2.0]),
        ),
    ],
    ids=["paper", "other_class", "scaled_with_friction"],
)
def test_the_torque_hold_kernel_is_the_numpy_hold(monkeypatch, dist):
    """Two robots (batch (2,)) holding torques over 10 substeps for 40 steps: states and
    mean disturbances as on the numpy path, whatever the class of the disturbance."""
    from wmrf_env.robots.torque import hold_torque

    rng = np.random.default_rng(2)
    plant = PlantArrays(np.array([[10.0, 2.0], [12.0, 2.5]]), np.array([0.1, 0.15]))
    u = rng.uniform(-20, 20, (40, 2, 2))

    def run():
        st = initial_robot_state(np.array([[0.0, 0.0, 0.1], [1.0, -1.0, 0.3]]))
        out = []
        for k in range(40):
            st, F = hold_torque(st, u[k], 4.8 + 0.1 * k + np.zeros(2), 0.1, 10, plant, dist)
            out += [st, F]
        return out

    a, b = _both(monkeypatch, run)
    for x, y in zip(a, b):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)
    assert max(np.abs(F).max() for F in a[1::2]) > 0.1  # the disturbance acted


def test_a_disturbance_changed_in_place_is_packed_again(monkeypatch):
    """The kernels' packed leaves are reused while the disturbance is unchanged; changed in
    place (as ``assign_rows`` does at a reset, or by hand) the next period sees the change."""
    cfg = ATSMCConfig()
    a = ATSMC(P.inertia_diag, cfg)
    rob = initial_robot_state(np.zeros((3, 3)))

    def run():
        dist = SumDisturbance(
            (
                SinusoidDisturbance(
                    np.full((3, 2, 1), 5.0), np.ones((3, 2, 1)), np.zeros((3, 2, 1))
                ),
                GaussianBumps(
                    np.full((3, 2, 2), 10.0), np.full((3, 2, 2), 0.5), np.ones((3, 2, 2))
                ),
            )
        )
        loop = LeaderLoopState(rob, a.initial_state((3,)), rob[:, [3, 2]].copy(), np.zeros((3, 2)))
        out = []
        for j in range(6):
            if j == 3:
                dist.terms[1].amp[1] = -30.0  # robot 1's bumps, in place
                dist.terms[0].freq[...] = 2.0
            loop = leader_period(loop, np.tile([1.0, 0.2], (3, 1)), 0.1 * j, 0.1, a, P, dist)
            out.append(loop.robot)
        return out

    on, off = _both(monkeypatch, run)
    for x, y in zip(on, off):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)
    assert not np.allclose(on[-1][1], on[-1][0])  # the change acted on robot 1


def test_the_kinematic_kernel_is_bit_exact(monkeypatch):
    rng = np.random.default_rng(4)
    pose = rng.uniform(-3, 3, (6, 2, 3))
    vel = rng.uniform(-2, 2, (6, 2, 2))
    d = rng.uniform(0, 0.3, (6, 2))
    a, b = _both(monkeypatch, lambda: kinematic_substeps(pose, vel, 0.1, d, substeps=10))
    np.testing.assert_array_equal(a, b)
    assert a.shape == pose.shape


@pytest.mark.parametrize("kind", ["leader", "follower"])
def test_the_compiled_condensing_is_the_numpy_condensing(monkeypatch, kind):
    """The QP data (Psi, free response, H, g, bounds) of Q = 6 random periods."""
    from baselines.mpc import BatchedFollowerMPC, BatchedLeaderMPC, _Period

    rng = np.random.default_rng(5)
    Q = 6
    if kind == "leader":
        mpc = BatchedLeaderMPC(batch=Q)
    else:
        mpc = BatchedFollowerMPC(np.array([[1.0, 2.5, 0.0]]), batch=Q)
    y = (rng.normal(size=(Q, 3)), rng.normal(size=(Q, 3))) if kind == "follower" else ()
    p = _Period(
        np.eye(3) + 0.1 * rng.normal(size=(Q, 3, 3)),
        0.1 * rng.normal(size=(Q, 3, 2)),
        0.1 * rng.normal(size=(Q, 3)),
        rng.normal(size=(Q, 3)),
        rng.normal(size=(Q, 2)),
        -np.ones((Q, 2)),
        np.ones((Q, 2)),
        np.zeros((Q, 2)),
        *y,
    )

    def build():
        qp, free = mpc._build_qp(p, np.arange(Q))
        return [a.copy() for a in (qp.P, qp.q, qp.l, qp.u, qp.Psi, free)]

    on, off = _both(monkeypatch, build)
    for a, b in zip(on, off):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("kind", ["leader", "follower"])
def test_the_compiled_mpc_step_is_the_numpy_step_with_failures_and_masks(monkeypatch, kind):
    """Q = 3 MPCs over 14 periods with DAQP failing on a schedule (exceptions and an
    unsolved flag), a NaN state, active masks and an override: commands, plans, predictions
    and every diagnostic record of the compiled step equal the numpy step's."""
    import baselines.mpc as M

    Q = 3
    fails = {(0, 2), (2, 0), (3, 0), (4, 1), (6, 2), (7, 0), (8, 0), (9, 0)}  # (period, QP)
    real = M.daqp.solve

    def run():
        calls = iter(range(10_000))
        state = {"k": 0}

        def flaky(H, f, A, bu, bl, **kw):
            i = next(calls) % Q
            if (state["k"], i) in fails:
                if state["k"] % 2:
                    raise RuntimeError("forced")
                x, fval, _, info = real(H, f, A, bu, bl, **kw)
                return x, fval, -3, info  # DAQP's "not solved" flag
            return real(H, f, A, bu, bl, **kw)

        monkeypatch.setattr(M.daqp, "solve", flaky)
        if kind == "leader":
            mpc = M.BatchedLeaderMPC(batch=Q)
        else:
            mpc = M.BatchedFollowerMPC(np.array([[1.0, 2.5, 0.0], [1.2, -2.4, 0.1]]), batch=Q)
        g = np.random.default_rng(9)
        out = []
        for k in range(14):
            state["k"] = k
            active = None if k % 3 else np.array([True, k % 2 == 0, True])
            if kind == "leader":
                pose = g.normal(size=(Q, 3))
                if k == 5:
                    pose[1, 0] = np.nan
                ref = g.normal(size=(Q, 3))
                cmd = mpc(pose, ref, g.uniform(0.5, 2, (Q, 2)), 0.1, active=active)
            else:
                X = np.array([1.0, 2.5, 0.0]) + 0.2 * g.normal(size=(Q, 2, 3))
                if k == 5:
                    X[1, 0, 0] = np.nan
                cmd = mpc(X, g.uniform(0.5, 2, (Q, 2)), 0.1, active=active)
            if k == 10:
                mpc.override(np.array([True, False, True] * (mpc.Q // Q)), np.zeros((mpc.Q, 2)))
            out += [cmd, mpc._plan.copy(), mpc._has_plan.copy(), mpc._plan_age.copy()]
            out.append(np.nan_to_num(mpc.last_predictions, nan=7.0))
        d = mpc.diagnostics
        monkeypatch.setattr(M.daqp, "solve", real)
        return out, (d.status, d.iterations, d.fallback, d.projections)

    (a, da), (b, db) = _both(monkeypatch, run)
    for x, y in zip(a, b):  # the QP data agree to rounding; DAQP's solutions carry it x1e3
        np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-9)
    assert da[0] == db[0] and da[2:] == db[2:]  # statuses, fallbacks, projections exactly
    assert {"shifted_plan", "safe_stop"} <= set(da[2])  # both fallbacks were exercised
    assert -2 in da[0]  # the NaN state: non_finite_data, never handed to DAQP


def test_an_empty_sum_of_sinusoids_is_left_to_numpy_and_gives_its_zero(monkeypatch):
    """K = 0 terms (amp of shape (..., 2, 0)): numpy sums them to 0; the kernel would read
    past them, so they take the numpy time path, with the same result."""
    empty = SinusoidDisturbance(np.zeros((2, 0)), np.zeros((2, 0)), np.zeros((2, 0)))
    dist = SumDisturbance((ConstantDisturbance(np.array([0.3, -0.2])), empty))
    parts = compile_disturbance(dist)
    assert parts.terms is None and parts.time is dist
    a = ATSMC(P.inertia_diag, ATSMCConfig(u_max=(30.0, 30.0), anti_windup="conditional"))
    rob = initial_robot_state(np.array([0.0, 0.0, 0.1]))
    loop = LeaderLoopState(rob, a.initial_state(), rob[[3, 2]].copy(), np.zeros(2))
    run = lambda: leader_period(loop, np.array([1.0, 0.3]), 0.0, 0.1, a, P, dist).robot
    on, off = _both(monkeypatch, run)
    np.testing.assert_allclose(on, off, rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "kind, shortcut",
    [("leader", "auto"), ("follower", "auto"), ("leader", "on"), ("follower", "on")],
)
def test_the_compiled_shortcut_and_linearisations_are_the_numpy_ones(monkeypatch, kind, shortcut):
    """Q = 10 MPCs (the unconstrained shortcut on by "auto" from 8 QPs) over 12 periods: the
    leader with the offset ``d`` per row in its model (``include_d``), the followers with a
    fixed ``u_ref`` and with the rigid-body one; some QPs are solved by the shortcut, the
    others by DAQP, and every command, plan, prediction and record equals the numpy path's."""
    from baselines.mpc import BatchedFollowerMPC, BatchedLeaderMPC, MPCConfig

    Q = 10 if shortcut == "auto" else 3
    desired = np.array([[1.0, 2.5, 0.0], [1.2, -2.4, 0.1]])

    def run():
        g = np.random.default_rng(4)
        cfg = MPCConfig(include_d=True, unconstrained_shortcut=shortcut)
        if kind == "leader":
            mpcs = [BatchedLeaderMPC(cfg, batch=Q)]
        else:
            fixed = BatchedFollowerMPC(
                desired, cfg, u_ref=np.array([[1.8, 0.2], [2.2, 0.2]]), batch=Q
            )
            mpcs = [fixed, BatchedFollowerMPC(desired, cfg, batch=Q)]
        out = []
        for k in range(12):
            for mpc in mpcs:
                if kind == "leader":
                    ref = g.normal(size=(Q, 3))
                    pose = ref + g.normal(scale=0.05 if k % 2 else 0.6, size=(Q, 3))
                    d = g.uniform(0.0, 0.2, Q) * (k % 3 > 0)  # all zero every third period
                    cmd = mpc(pose, ref, g.uniform(0.5, 2, (Q, 2)), d)
                else:
                    X = desired + g.normal(scale=0.02 if k % 2 else 0.4, size=(Q, 2, 3))
                    lv = g.uniform(0.5, 2, (Q, 2))
                    cmd = mpc(X, lv, 0.1, leader_ref_vel=lv + g.normal(scale=0.1, size=(Q, 2)))
                out += [cmd, mpc._plan.copy(), mpc.last_predictions.copy(), mpc.last_slacks]
        recs = [
            (m.diagnostics.status, m.diagnostics.iterations, m.diagnostics.fallback) for m in mpcs
        ]
        return out, recs

    (a, ra), (b, rb) = _both(monkeypatch, run)
    for x, y in zip(a, b):
        np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-9)
    assert ra == rb  # statuses, iterations (0 for the shortcut) and fallbacks exactly
    iters = [i for _, it, _ in ra for i in it]
    assert 0 in iters and max(iters) > 0  # both the shortcut and DAQP solved some QPs


@pytest.mark.parametrize("n", [0, 3])
def test_the_engine_errors_kernel_is_the_geometry_of_formation_py(n):
    """``e``, ``X`` and ``X - X^d`` of 200 random leaders and followers (angles far outside
    (-pi, pi]) by the kernel and by wmrf_env.formation's numpy functions, within 1e-14."""
    from wmrf_env.formation import formation_error, poses_to_formation, wrap_angle
    from wmrf_env.robots._kernels import errors_kernel

    rng = np.random.default_rng(0)
    B = 200
    L, F = rng.uniform(-9, 9, (B, 6)), rng.uniform(-9, 9, (B, n, 6))
    R, S, d = rng.uniform(-9, 9, (B, 3)), rng.uniform(-4, 4, (n, 3)), rng.uniform(0, 0.3, B)
    e, X, fe = np.empty((B, 3)), np.empty((B, n, 3)), np.empty((B, n, 3))
    errors_kernel(L, F, R, S, d, e, X, fe)
    e_ref = L[:, :3] - R
    e_ref[:, 2] = wrap_angle(e_ref[:, 2])
    X_ref = poses_to_formation(L[:, None, :3], F[..., :3], d[:, None])
    for a, b in ((e, e_ref), (X, X_ref), (fe, formation_error(X_ref, S[None]))):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-14)
    assert np.all(np.abs(fe[..., 1:]) <= np.pi)


def test_envs_stepping_in_threads_give_their_serial_results():
    """Four batched envs (own disturbances, packed and cached by the kernels' module-level
    caches) stepped from four threads at once give exactly what each gives alone."""
    from concurrent.futures import ThreadPoolExecutor

    kw = dict(preset="random", episode_seconds=3.0, leader_action="torque")

    def run(seed):
        return _rollout(kw, steps=60, seed=seed)

    serial = [run(s) for s in range(4)]
    with ThreadPoolExecutor(4) as pool:
        threaded = list(pool.map(run, range(4)))
    for a, b in zip(serial, threaded):
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)


def test_a_qp_never_solved_records_zero_iterations_and_times(monkeypatch):
    """A period after a solved one, with a NaN state: the QP is never handed to DAQP, so its
    record has zero iterations and times on both paths (not the previous solve's)."""
    from baselines.mpc import BatchedLeaderMPC

    def run():
        mpc = BatchedLeaderMPC(batch=1)
        ref, vel = np.zeros((1, 3)), np.array([[2.0, 0.2]])
        mpc(np.array([[0.3, -0.2, 0.1]]), ref, vel)
        mpc(np.array([[np.nan, 0.0, 0.0]]), ref, vel)
        d = mpc.diagnostics
        return d.status, d.iterations, d.solve_time, d.wall_time

    (sa, ia, ta, wa), (sb, ib, tb, wb) = _both(monkeypatch, run)
    assert sa == sb == [1, -2]
    assert ia[0] > 0 and ia[1] == ib[1] == 0
    assert ta[1] == tb[1] == 0.0 and wa[1] == wb[1] == 0.0


def test_the_torque_hold_with_one_shared_time_and_a_class_the_kernel_does_not_know(monkeypatch):
    """``t`` a float (one time for the batch) and a time-only class evaluated by numpy: the
    kernel path broadcasts the time to the robots as the loop does."""
    from wmrf_env.robots.torque import hold_torque

    st0 = initial_robot_state(np.array([[0.0, 0.0, 0.1], [1.0, -1.0, 0.3], [2.0, 0.5, -0.2]]))
    u = np.array([[5.0, 1.0], [-3.0, 0.5], [8.0, -2.0]])
    a, b = _both(monkeypatch, lambda: hold_torque(st0, u, 4.8, 0.1, 3, P, _Ramp()))
    for x, y in zip(a, b):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)
    assert a[1].shape == (3, 2) and np.all(a[1] > 2.0)  # the ramp's mean over the substeps


def test_the_kernels_bumps_skip_exp_only_where_its_value_is_known():
    """The kernel skips ``exp`` where its value is known (an argument below -746, a zero
    amplitude); every term must still be the formula's number bit for bit (oracle: the
    formula with ``math.exp``, signed zeros included) and the class's value (oracle:
    ``GaussianBumps.__call__``), far and near times, an infinite amplitude and NaN
    included."""
    import math

    from wmrf_env.robots import _kernels
    from wmrf_env.robots.velocity_loop import _pack_terms

    amp = np.array([[[0.0, -0.0, 7.5, -3.0, np.inf, np.nan]]]).repeat(2, axis=1)  # (1, 2, 6)
    centre = np.array([[[5.0, 30.0, 12.0, 0.3, 20.0, 8.0]]]).repeat(2, axis=1)
    width = np.array([[[0.25, 1.0, 0.25, 0.5, 0.25, 1.0]]]).repeat(2, axis=1)
    vel = np.zeros((1, 2))
    for k in range(6):  # one bump at a time: the kernel's sum is then the term itself
        sl = slice(k, k + 1)
        bump = GaussianBumps(amp[..., sl], centre[..., sl], width[..., sl])
        leaves, tp = _pack_terms((bump,), (1,), 1)
        for t in (0.0, 2.0, 2.513, 2.347, 11.9, 12.0, 19.99, 25.0, 39.0):  # 2.513: a subnormal term
            a, c, w = (float(x[0, 0, k]) for x in (amp, centre, width))
            formula = a * math.exp(-((t - c) ** 2) / (2.0 * w**2))  # inf * 0.0 is nan
            got = _kernels._time_terms(leaves, tp, 0, 0, t)
            assert np.array_equal(got, formula, equal_nan=True), (k, t, got, formula)
            assert np.signbit(got) == np.signbit(formula), (k, t, got, formula)
            with np.errstate(invalid="ignore"):
                want = bump(t, vel)[0, 0]
            assert np.array_equal(got, want, equal_nan=True), (k, t, got, want)


def test_bumps_that_cannot_change_the_sum_are_skipped_and_the_sum_is_the_formulas():
    """A leaf of bumps after another term is skipped where its terms are below half the
    spacing of the doubles next to the sum so far (``_bumps_vanish``); the kernel's channel
    sum must equal the formula's left-to-right sum ``c + (b_1 + b_2)`` bit for bit (oracle:
    ``math.exp``), signed zeros, subnormals, infinities and NaN included, and the skip
    must happen in some of the cases (so the test exercises it). The cases include sums
    just above the subnormal range with subnormal terms that round up to a tie, which the
    skip must not take."""
    import math

    from wmrf_env.robots import _kernels
    from wmrf_env.robots.velocity_loop import _pack_terms

    consts = [1.0, -1.0, 3.7, 2.0**-30, 1e-300, 5e-324, 0.0, -0.0, np.inf, -np.inf, np.nan]
    amps = [0.0, -0.0, 1.0, -5.0, 1e5, -1.38e5, 1e6, -4e6, 1e20, np.inf, np.nan]
    args = [-0.5, -49.0, -49.9, -50.0, -50.1, -100.0, -800.0]
    width = 0.5
    # F just above the subnormal range (odd last bit), terms at argument -50 that round up
    # to 2^-1074 each: their sum is half the spacing next to F, a tie that rounds F up
    tie = (0.5000001 / math.exp(-50.0)) * 2.0**-1074
    tiny_consts = [float(np.nextafter(1.5 * 2.0**-1020, 1.0)), float(np.nextafter(2.0**-1019, 0.0))]
    cases = [(c, a1, g1, None, None) for c in consts for a1 in amps for g1 in args]
    cases += [(c, a, -50.0, a, -50.0) for c in tiny_consts for a in (tie, -tie, 2 * tie)]
    skipped = checked = 0
    rng = np.random.default_rng(3)
    for c, a1, g1, a2, g2 in cases:
        if a2 is None:
            a2, g2 = float(rng.choice(amps)), float(rng.choice(args))
        t = 10.0  # centres at t + w sqrt(-2 g): the arguments g1, g2
        c1, c2 = (t + width * math.sqrt(-2.0 * g) for g in (g1, g2))
        dist = SumDisturbance(
            (
                ConstantDisturbance(np.array([[c, c]])),
                GaussianBumps(
                    np.array([[[a1, a2]] * 2]),
                    np.array([[[c1, c2]] * 2]),
                    np.full((1, 2, 2), width),
                ),
            )
        )
        leaves, tp = _pack_terms(dist.terms, (1,), 1)
        got = _kernels._time_terms(leaves, tp, 0, 0, t)
        b1, b2 = (a * math.exp(-((t - m) ** 2) / (2.0 * width**2)) for a, m in ((a1, c1), (a2, c2)))
        want = c + (b1 + b2)
        assert np.array_equal(got, want, equal_nan=True), (c, a1, a2, g1, g2, got, want)
        if not math.isnan(want):  # (a NaN's sign bit carries no meaning)
            assert np.signbit(got) == np.signbit(want), (c, a1, a2, g1, g2, got, want)
        checked += 1
        skipped += bool(_kernels._bumps_vanish(tp, 0, 0, 1, 2, t, c))
    assert checked == len(consts) * len(amps) * len(args) + 6
    assert 0 < skipped < checked
