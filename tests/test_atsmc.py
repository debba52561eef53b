"""ATSMC (24)-(27): tracking, finite-time reaching, adaptation, limits and anti-windup."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ATSMC_OPTIONS

from wmrf_env.disturbances import ConstantDisturbance, NoDisturbance, PaperDisturbance
from wmrf_env.dynamics import initial_robot_state
from wmrf_env.params import RobotParams
from wmrf_env.robots.atsmc import ATSMC, ATSMCConfig
from wmrf_env.robots.velocity_loop import INNER_LOG_KEYS, LeaderLoopState, leader_period

P = RobotParams()


def _run(cfg, dist, seconds, vd=(1.0, 0.2), robot0=None, batch=()):
    a = ATSMC(P.inertia_diag, cfg)
    robot = initial_robot_state(np.zeros(batch + (3,))) if robot0 is None else robot0
    loop = LeaderLoopState(
        robot, a.initial_state(batch), robot[..., [3, 2]].copy(), np.zeros(batch + (2,))
    )
    n_per = int(round(0.1 / cfg.dt))
    K = int(round(seconds / 0.1))
    log = {k: np.zeros((K * n_per,) + batch + (2,)) for k in INNER_LOG_KEYS}
    vd = np.broadcast_to(np.asarray(vd, dtype=float), batch + (2,))
    for k in range(K):
        loop = leader_period(loop, vd, k * 0.1, 0.1, a, P, dist, log=log, log_start=k * n_per)
    return loop, log


def test_tracks_velocity_on_nominal_model():
    loop, log = _run(ATSMCConfig(), NoDisturbance(), 5.0)
    err = log["vel"] - log["vd"]
    assert np.abs(err[-1000:]).max() < 0.02
    np.testing.assert_allclose(loop.robot[4:6], [1.0, 0.2], atol=0.02)


def test_sliding_variable_reaches_band_within_reaching_time_bound():
    # Without disturbance and with F_hat = 0: D s' = -K_w s - K_v sgn(s) - ... gives a reaching
    # time of at most D |s(0)| / K_v per channel; afterwards |s| stays in a band of order
    # K_v dt / D (discrete sliding).
    cfg = ATSMCConfig(adaptation=False)
    vd = np.array([1.5, 0.6])
    loop, log = _run(cfg, NoDisturbance(), 1.0, vd=vd)
    s = log["s"]
    t = np.arange(len(s)) * cfg.dt
    s0 = np.abs(s[1])  # s right after the first step of the ramp
    D, Kv = P.inertia_diag, np.asarray(cfg.K_v)
    bound = D * np.max(np.abs(s[:20]), axis=0) / Kv + 0.05
    band = 3 * Kv * cfg.dt / D
    for ch in range(2):
        late = t > bound[ch]
        assert np.abs(s[late, ch]).max() <= band[ch] + 1e-3, (ch, s0)


def test_adaptive_estimate_converges_to_constant_disturbance_with_boundary_layer():
    # In the boundary layer the loop is linear and (27) drives F_tilde to zero.
    F = np.array([3.0, -1.5])
    cfg = ATSMCConfig(boundary_layer=1.0)
    loop, log = _run(cfg, ConstantDisturbance(F), 20.0)
    np.testing.assert_allclose(loop.ctrl.F_hat, F, rtol=0.01, atol=0.01)


def test_without_compensation_estimate_stays_zero():
    loop, log = _run(ATSMCConfig(adaptation=False), PaperDisturbance(), 3.0)
    assert np.all(log["F_hat"] == 0.0)


def test_actuator_limit_and_windup_with_and_without_anti_windup():
    F = np.array([30.0, 0.0])  # exceeds the actuator limit of channel 0
    um = (20.0, 20.0)
    free, _ = _run(ATSMCConfig(u_max=um), ConstantDisturbance(F), 5.0)
    proj, lp = _run(
        ATSMCConfig(u_max=um, anti_windup="projection", F_hat_max=(25.0, 25.0)),
        ConstantDisturbance(F),
        5.0,
    )
    cond, lc = _run(ATSMCConfig(u_max=um, anti_windup="conditional"), ConstantDisturbance(F), 5.0)
    for log in (lp, lc):
        assert np.abs(log["u"]).max() <= 20.0 + 1e-12
    # the printed law winds up without bound: F_hat keeps growing far past any disturbance
    assert free.ctrl.F_hat[0] > 200.0
    assert abs(proj.ctrl.F_hat[0]) <= 25.0 + 1e-12
    assert abs(cond.ctrl.F_hat[0]) < 50.0


def test_extreme_errors_soak_stays_finite_and_bounded():
    robot0 = initial_robot_state(np.array([1e3, -1e3, 50.0]))
    robot0[3] = 500.0  # path-length error of 500 m
    cfg = ATSMCConfig(u_max=(100.0, 100.0), anti_windup="projection")
    loop, log = _run(cfg, PaperDisturbance(), 30.0, robot0=robot0)
    for k in INNER_LOG_KEYS:
        assert np.all(np.isfinite(log[k]))
    assert np.abs(log["F_hat"]).max() <= 50.0 + 1e-12
    assert np.abs(log["u"]).max() <= 100.0 + 1e-12


@pytest.mark.parametrize("cfg", ATSMC_OPTIONS)
@pytest.mark.parametrize("limit", [None, np.array([12.0, 4.0])])
def test_compiled_kernel_equals_the_numpy_path(cfg, limit):
    a = ATSMC(P.inertia_diag, cfg)
    rob = initial_robot_state(np.array([11.0, -1.0, 0.4]))
    rng = np.random.default_rng(0)
    n = int(round(0.1 / cfg.dt))
    loops = [LeaderLoopState(rob, a.initial_state(), rob[[3, 2]].copy(), np.zeros(2))] * 2
    logs = [{k: np.zeros((30 * n, 2)) for k in INNER_LOG_KEYS} for _ in range(2)]
    offset = np.array([0.5, -0.3])
    for k in range(30):
        vd = rng.uniform(0, 2, 2)
        for i, fast in enumerate((True, False)):
            loops[i] = leader_period(
                loops[i],
                vd,
                11 + 0.1 * k,
                0.1,
                a,
                P,
                PaperDisturbance(),
                torque_offset=offset,
                actuator_limit=limit,
                log=logs[i],
                log_start=k * n,
                compiled=fast,
            )
    # Same arithmetic; numpy may fuse a multiply-add differently, so allow a few ulps.
    np.testing.assert_allclose(loops[0].robot, loops[1].robot, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(loops[0].ctrl.F_hat, loops[1].ctrl.F_hat, rtol=1e-12, atol=1e-12)
    for k in INNER_LOG_KEYS:
        np.testing.assert_allclose(logs[0][k], logs[1][k], rtol=1e-12, atol=1e-12, err_msg=k)
    if limit is not None:  # the limit binds (the ATSMC asks for more) and holds on both paths
        assert np.all(np.abs(logs[0]["u"]) <= limit) and np.any(np.abs(logs[0]["u_raw"]) > limit)


def test_batched_inner_loop_equals_unbatched_runs():
    cfg = ATSMCConfig(boundary_layer=0.02)
    vds = np.array([[1.0, 0.2], [2.0, -0.3], [0.5, 0.0]])
    batched, _ = _run(cfg, PaperDisturbance(), 1.0, vd=vds, batch=(3,))
    for i in range(3):
        single, _ = _run(cfg, PaperDisturbance(), 1.0, vd=vds[i])
        np.testing.assert_allclose(batched.robot[i], single.robot, rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "kw,field",
    [
        (dict(gamma=(1.0, 0.5)), "gamma"),
        (dict(gamma=(0.0, 0.5)), "gamma"),
        (dict(N=(0.0, 0.01)), "N"),
        (dict(K_w=(-1.0, 5.0)), "K_w"),
        (dict(K_v=(40.0,)), "K_v"),
        (dict(mu=(300.0, float("nan"))), "mu"),
        (dict(boundary_layer=-0.1), "boundary_layer"),
        (dict(u_max=(0.0, 1.0)), "u_max"),
        (dict(anti_windup="clamp"), "anti_windup"),
        (dict(F_hat_max=(-1.0, 1.0)), "F_hat_max"),
        (dict(dt=0.0), "dt"),
    ],
)
def test_invalid_atsmc_config_names_field(kw, field):
    with pytest.raises(ValueError, match=field):
        ATSMCConfig(**kw)


def test_inner_step_must_divide_period():
    a = ATSMC(P.inertia_diag, ATSMCConfig(dt=0.03))
    rob = initial_robot_state(np.zeros(3))
    loop = LeaderLoopState(rob, a.initial_state(), rob[[3, 2]].copy(), np.zeros(2))
    with pytest.raises(ValueError, match="dt"):
        leader_period(loop, np.ones(2), 0.0, 0.1, a, P, NoDisturbance())


@pytest.mark.reliability("physics")
def test_a_state_that_overflows_mid_period_ends_non_finite_instead_of_raising():
    """The unbatched fast path runs on Python floats, where math.cos(inf) raises; a heading
    that overflows within a period now gives the numpy path's non-finite state."""
    a = ATSMC(P.inertia_diag, ATSMCConfig())
    rob = initial_robot_state(np.zeros(3))
    rob[5] = 1e307  # w: theta passes 1e308 and overflows within the period
    loop = LeaderLoopState(rob, a.initial_state(), rob[[3, 2]].copy(), np.zeros(2))
    with np.errstate(all="ignore"):  # as the engine steps: the state check ends the episode
        out = leader_period(loop, np.ones(2), 0.0, 0.1, a, P, ConstantDisturbance(np.zeros(2)))
    assert not np.all(np.isfinite(out.robot))
    fine = leader_period(  # and a finite state takes the fast path to the numpy result
        LeaderLoopState(rob * 0, a.initial_state(), np.zeros(2), np.zeros(2)),
        np.ones(2),
        0.0,
        0.1,
        a,
        P,
        ConstantDisturbance(np.zeros(2)),
    )
    slow = leader_period(
        LeaderLoopState(rob * 0, a.initial_state(), np.zeros(2), np.zeros(2)),
        np.ones(2),
        0.0,
        0.1,
        a,
        P,
        ConstantDisturbance(np.zeros(2)),
        compiled=False,
    )
    np.testing.assert_allclose(fine.robot, slow.robot, rtol=0, atol=1e-12)
