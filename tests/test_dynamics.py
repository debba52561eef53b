"""Kinematics (2), reduced dynamics (22), the fixed-step integrators, robot parameters, wheel
torque mapping, and the finite-time convergence of Lemma 3.2 / eq. (23)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from wmrf_env.dynamics import (
    XV,
    integrate,
    kinematics,
    robot_rhs,
    step_kinematics,
    step_robot,
)
from wmrf_env.params import RobotParams, inputs_to_wheel_torques, wheel_torques_to_inputs
from wmrf_env.robots.atsmc import ATSMCConfig, sig


def circle_pose(pose0, v, w, d, t):
    """Closed-form unicycle with constant ``v, w != 0`` and centroid offset ``d``.

    The rear-axle centre moves on a circle of radius ``v / w``; the centroid sits at
    ``rear + d [cos th, sin th]``.
    """
    x0, y0, th0 = pose0
    rx0, ry0 = x0 - d * np.cos(th0), y0 - d * np.sin(th0)
    th = th0 + w * t
    rx = rx0 + (v / w) * (np.sin(th) - np.sin(th0))
    ry = ry0 - (v / w) * (np.cos(th) - np.cos(th0))
    return np.stack([rx + d * np.cos(th), ry + d * np.sin(th), th], axis=-1)


def line_pose(pose0, v, t):
    x0, y0, th0 = pose0
    return np.array([x0 + v * t * np.cos(th0), y0 + v * t * np.sin(th0), th0])


def _random_states(rng, n):
    return np.column_stack(
        [
            rng.uniform(-10, 10, n),
            rng.uniform(-10, 10, n),
            rng.uniform(-np.pi, np.pi, n),
            rng.uniform(0, 50, n),
            rng.uniform(-2, 2, n),
            rng.uniform(-1, 1, n),
        ]
    )


# --------------------------------------------------------------------------- kinematics (2)


def test_kinematics_closed_form_derivative():
    """Eq. (2) is the time derivative of the closed-form circle (central difference)."""
    pose0, v, w, d = np.array([1.0, -2.0, 0.3]), 1.5, 0.7, 0.1
    t, h = 2.0, 1e-5
    fd = (circle_pose(pose0, v, w, d, t + h) - circle_pose(pose0, v, w, d, t - h)) / (2 * h)
    assert_allclose(kinematics(circle_pose(pose0, v, w, d, t), np.array([v, w]), d), fd, atol=1e-8)


def test_kinematics_rear_axle_moves_along_heading():
    """The rear-axle centre ``q - d [cos th, sin th]`` has velocity ``v [cos th, sin th]``."""
    rng = np.random.default_rng(0)
    pose = rng.uniform(-5, 5, (100, 3))
    vel = rng.uniform(-2, 2, (100, 2))
    d = 0.25
    qd = kinematics(pose, vel, d)
    th, thd = pose[:, 2], qd[:, 2]
    rear_dot = qd[:, :2] - d * np.column_stack([-np.sin(th), np.cos(th)]) * thd[:, None]
    assert_allclose(rear_dot, vel[:, :1] * np.column_stack([np.cos(th), np.sin(th)]), atol=1e-14)
    assert_array_equal(thd, vel[:, 1])


@pytest.mark.parametrize("d", [0.1, 0.0, 0.3])
@pytest.mark.parametrize("method", ["rk4", "euler"])
def test_step_kinematics_matches_closed_form_circle(d, method):
    pose0, v, w, T = np.array([1.0, -2.0, 0.3]), 1.5, 0.7, 4.0
    exact = circle_pose(pose0, v, w, d, T)
    n, tol = (200, 1e-8) if method == "rk4" else (20000, 5e-4)
    got = step_kinematics(pose0, np.array([v, w]), T, d, substeps=n, method=method)
    assert_allclose(got, exact, atol=tol)


@pytest.mark.parametrize(
    "method, n0, order", [("rk4", 10, 4), ("euler", 200, 1)], ids=["rk4", "euler"]
)
def test_integrator_convergence_order(method, n0, order):
    pose0, v, w, d, T = np.array([1.0, -2.0, 0.3]), 1.5, 0.7, 0.1, 4.0
    exact = circle_pose(pose0, v, w, d, T)
    errs = []
    for n in (n0, 2 * n0, 4 * n0):
        got = step_kinematics(pose0, np.array([v, w]), T, d, substeps=n, method=method)
        errs.append(np.max(np.abs(got - exact)))
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    expected = 2.0**order
    assert_allclose(ratios, expected, rtol=0.12), (errs, ratios)


@pytest.mark.parametrize("method", ["rk4", "euler"])
def test_step_kinematics_straight_line_exact(method):
    pose0 = np.array([0.5, -1.0, 2.2])
    got = step_kinematics(pose0, np.array([1.3, 0.0]), 3.0, 0.2, substeps=7, method=method)
    assert_allclose(got, line_pose(pose0, 1.3, 3.0), atol=1e-12)


def test_step_kinematics_backward_in_time_inverts():
    rng = np.random.default_rng(1)
    pose = rng.uniform(-5, 5, (50, 3))
    vel = rng.uniform(-2, 2, (50, 2))
    fwd = step_kinematics(pose, vel, 0.5, 0.1, substeps=50)
    back = step_kinematics(fwd, vel, -0.5, 0.1, substeps=50)
    assert_allclose(back, pose, atol=1e-10)


def test_integrate_rejects_unknown_method():
    with pytest.raises(ValueError, match="method"):
        step_kinematics(np.zeros(3), np.ones(2), 0.1, 0.1, method="midpoint")
    with pytest.raises(ValueError, match="method"):
        step_robot(np.zeros(6), np.ones(2), np.zeros(2), 0.1, RobotParams(), method="rk45")


# --------------------------------------------------------------------------- dynamics (22)


@pytest.mark.parametrize("substeps", [1, 3])
def test_step_robot_rk4_equals_generic_rk4(substeps):
    """The specialised RK4 of step_robot is the classical RK4 on robot_rhs."""
    rng = np.random.default_rng(2)
    n = 64
    params = RobotParams(m=4.0, J=3.0, r=0.15, R=0.3, d=0.2)
    state = _random_states(rng, n)
    u = rng.uniform(-20, 20, (n, 2))
    F = rng.uniform(-5, 5, (n, 2))
    dt = 0.05
    fast = step_robot(state, u, F, dt, params, substeps=substeps, method="rk4")
    generic = integrate(robot_rhs, state, dt, u, F, params, substeps=substeps, method="rk4")
    assert fast.shape == (n, 6)
    assert_allclose(fast, generic, rtol=0, atol=1e-12)
    # broadcasting: one input for the whole batch
    fast = step_robot(state, u[0], F, dt, params, substeps=substeps)
    generic = integrate(robot_rhs, state, dt, u[0], F, params, substeps=substeps)
    assert_allclose(fast, generic, rtol=0, atol=1e-12)


@pytest.mark.parametrize("substeps", [1, 4, 9])
def test_step_robot_constant_input_velocity_and_path_length(substeps):
    """With ``u`` and ``F_bar`` held, ``D z'' = u - F_bar``: velocities are linear in time."""
    params = RobotParams()
    m, J, R, d = params.m, params.J, params.R, params.d
    state0 = np.array([1.0, 2.0, 0.4, 3.0, 0.8, -0.1])
    u, F = np.array([5.0, 1.2]), np.array([0.5, 0.2])
    a = (u[0] - F[0]) / m
    alpha = (u[1] - F[1]) / ((J - m * d**2) / R)
    t = 1.7
    s = step_robot(state0, u, F, t, params, substeps=substeps)
    assert_allclose(s[4], 0.8 + a * t, rtol=1e-14)
    assert_allclose(s[5], -0.1 + alpha * t, rtol=1e-13)
    assert_allclose(s[XV], 3.0 + 0.8 * t + 0.5 * a * t**2, rtol=1e-14)
    # explicit Euler: exact velocities, x_v is the left Riemann sum of the linear v(t)
    h = t / substeps
    s = step_robot(state0, u, F, t, params, substeps=substeps, method="euler")
    assert_allclose(s[4:6], [0.8 + a * t, -0.1 + alpha * t], rtol=1e-13)
    assert_allclose(s[XV], 3.0 + 0.8 * t + 0.5 * a * t**2 - 0.5 * a * h * t, rtol=1e-13)


def test_step_robot_disturbance_enters_with_minus_sign():
    """``D z'' + F_bar = u``: a disturbance equal to the input gives no acceleration, and the
    robot then follows the velocity-level kinematics (and the closed-form circle)."""
    params = RobotParams()
    state0 = np.array([1.0, -2.0, 0.3, 0.0, 1.5, 0.7])
    u = np.array([3.0, -4.0])
    s = step_robot(state0, u, u.copy(), 4.0, params, substeps=400)
    assert_array_equal(s[4:6], state0[4:6])
    assert_allclose(s[XV], 1.5 * 4.0, rtol=1e-14)
    kin = step_kinematics(state0[:3], state0[4:6], 4.0, params.d, substeps=400)
    assert_allclose(s[:3], kin, atol=1e-12)
    assert_allclose(s[:3], circle_pose(state0[:3], 1.5, 0.7, params.d, 4.0), atol=1e-10)
    # opposite disturbance decelerates at F/m
    s = step_robot(state0, np.zeros(2), np.array([1.2, 0.0]), 0.5, params)
    assert_allclose(s[4], 1.5 - 1.2 / params.m * 0.5, rtol=1e-14)


def test_stronger_right_wheel_turns_anticlockwise():
    params = RobotParams()
    u = wheel_torques_to_inputs(1.0, 0.4, params)
    assert u[0] > 0 and u[1] > 0
    assert_allclose(u, [1.4 / params.r, 0.6 / params.r], rtol=1e-15)
    state = np.zeros(6)
    state = step_robot(state, u, np.zeros(2), 1.0, params, substeps=100)
    assert state[5] > 0  # omega increased
    assert state[2] > 0  # heading turned anticlockwise
    assert state[1] > 0  # moving forward along +x it veers to +y (left)
    # mirrored torques turn the other way by the same amount
    mirror = step_robot(
        np.zeros(6),
        wheel_torques_to_inputs(0.4, 1.0, params),
        np.zeros(2),
        1.0,
        params,
        substeps=100,
    )
    assert_allclose(mirror * [1, -1, -1, 1, 1, -1], state, atol=1e-14)


def test_wheel_torque_mapping_round_trip():
    rng = np.random.default_rng(3)
    params = RobotParams(r=0.17)
    tr, tl = rng.uniform(-10, 10, (2, 40, 3))
    u = wheel_torques_to_inputs(tr, tl, params)
    assert u.shape == (40, 3, 2)
    tr2, tl2 = inputs_to_wheel_torques(u, params)
    assert_allclose(tr2, tr, atol=1e-13)
    assert_allclose(tl2, tl, atol=1e-13)
    u = rng.uniform(-50, 50, (100, 2))
    assert_allclose(
        wheel_torques_to_inputs(*inputs_to_wheel_torques(u, params), params), u, atol=1e-12
    )


def test_inertia_diag_and_scaled():
    p = RobotParams(m=6.0, J=5.0, r=0.2, R=0.25, d=0.1)
    assert_allclose(p.inertia_diag, [6.0, (5.0 - 6.0 * 0.01) / 0.25], rtol=1e-15)
    with pytest.raises(ValueError):
        p.inertia_diag[0] = 1.0  # read-only
    q = p.scaled(mass_factor=1.5, inertia_factor=2.0)
    assert (q.m, q.J, q.r, q.R, q.d) == (9.0, 10.0, 0.2, 0.25, 0.1)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"m": 0.0}, "m"),
        ({"m": -1.0}, "m"),
        ({"m": float("nan")}, "m"),
        ({"J": 0.0}, "J"),
        ({"J": -5.0}, "J"),
        ({"J": float("inf")}, "J"),
        ({"r": 0.0}, "r"),
        ({"r": float("nan")}, "r"),
        ({"R": 0.0}, "R"),
        ({"R": -0.25}, "R"),
        ({"d": -0.1}, "d"),
        ({"d": float("nan")}, "d"),
        ({"J": 1.0, "m": 4.0, "d": 0.5}, "J"),  # J == m d^2 exactly (all representable)
        ({"J": 0.05, "m": 6.0, "d": 0.1}, "J"),  # J < m d^2
        ({"m": "heavy"}, "m"),
    ],
)
def test_robot_params_validation(kwargs, field):
    with pytest.raises(ValueError, match=rf"^{field} must"):
        RobotParams(**kwargs)


def test_robot_params_accepts_boundary_values():
    p = RobotParams(d=0.0, J=1e-4)
    assert p.d == 0.0
    with pytest.raises(ValueError, match=r"J must be in \[0.0001, 10000.0\], got 1e-09"):
        RobotParams(d=0.0, J=1e-9)  # below the physical range: accelerations overflow
    p = RobotParams(J=0.0601, m=6.0, d=0.1)
    assert p.inertia_diag[1] > 0


def test_step_robot_deterministic_and_pure():
    rng = np.random.default_rng(4)
    params = RobotParams()
    state = _random_states(rng, 32)
    u = rng.uniform(-10, 10, (32, 2))
    F = rng.uniform(-2, 2, (32, 2))
    copies = [a.copy() for a in (state, u, F)]
    for method in ("rk4", "euler"):
        a = step_robot(state, u, F, 0.02, params, substeps=5, method=method)
        b = step_robot(state, u, F, 0.02, params, substeps=5, method=method)
        assert np.array_equal(a, b)
    for orig, cp in zip((state, u, F), copies):
        assert np.array_equal(orig, cp)  # inputs are not modified
    a = step_kinematics(state[:, :3], state[:, 4:], 0.1, 0.1, substeps=3)
    assert np.array_equal(a, step_kinematics(state[:, :3], state[:, 4:], 0.1, 0.1, substeps=3))


@pytest.mark.parametrize("method", ["rk4", "euler"])
def test_step_robot_batch_matches_single(method):
    rng = np.random.default_rng(5)
    params = RobotParams()
    n = 16
    state = _random_states(rng, n)
    u = rng.uniform(-10, 10, (n, 2))
    F = rng.uniform(-2, 2, (n, 2))
    batched = step_robot(state, u, F, 0.05, params, substeps=4, method=method)
    single = np.array(
        [
            step_robot(state[i], u[i], F[i], 0.05, params, substeps=4, method=method)
            for i in range(n)
        ]
    )
    # element-wise arithmetic: identical up to (possible) SIMD differences in sin/cos
    assert_allclose(batched, single, rtol=1e-14, atol=1e-14)
    # extra leading axes
    batched2 = step_robot(
        state.reshape(4, 4, 6),
        u.reshape(4, 4, 2),
        F.reshape(4, 4, 2),
        0.05,
        params,
        substeps=4,
        method=method,
    )
    assert_allclose(batched2.reshape(n, 6), batched, rtol=1e-14, atol=1e-14)


def test_step_kinematics_batch_matches_single():
    rng = np.random.default_rng(6)
    pose = rng.uniform(-5, 5, (10, 3))
    vel = rng.uniform(-2, 2, (10, 2))
    batched = step_kinematics(pose, vel, 0.3, 0.1, substeps=3)
    single = np.array([step_kinematics(pose[i], vel[i], 0.3, 0.1, substeps=3) for i in range(10)])
    assert_allclose(batched, single, rtol=1e-14, atol=1e-14)


# --------------------------------------------------------------------------- Lemma 3.2, eq. (23)


def test_sig_function():
    assert_allclose(
        sig(np.array([-8.0, 0.0, 8.0, 0.25]), 1.0 / 3.0), [-2.0, 0.0, 2.0, 0.25 ** (1 / 3)]
    )
    x = np.linspace(-3, 3, 61)
    for a in (0.2, 0.5, 0.9):
        assert_allclose(sig(-x, a), -sig(x, a), atol=1e-15)  # odd
        assert np.all(sig(x, a) * x >= 0)  # same sign as x
    assert_allclose(sig(x, 1.0), x)
    # per-channel exponents broadcast like in the ATSMC
    assert_allclose(sig(np.array([4.0, -4.0]), np.array([0.5, 0.5])), [2.0, -2.0])


def test_sig_of_one_half_is_the_correctly_rounded_square_root():
    """``|x|^(1/2)`` is ``sqrt(|x|)`` bit for bit (oracle: ``math.sqrt``, correctly rounded),
    for a scalar exponent and per channel next to another exponent (oracle: ``math.pow``
    for that channel), here and in the compiled kernel's ``_power``."""
    import math

    from wmrf_env import _compiled
    from wmrf_env.robots._kernels import _power

    x = np.exp(np.random.default_rng(0).uniform(-40.0, 5.0, (4000, 2))) * np.array([1.0, -1.0])
    root = np.array([[math.sqrt(abs(v)) for v in row] for row in x])
    np.testing.assert_array_equal(sig(x, 0.5), np.sign(x) * root)
    mixed = sig(x, np.array([0.5, 0.7]))
    np.testing.assert_array_equal(mixed[:, 0], root[:, 0])
    np.testing.assert_array_equal(mixed[:, 1], -(np.abs(x[:, 1]) ** np.full(len(x), 0.7)))
    if _compiled.ENABLED:
        # with the values where this machine's libm pow(v, 0.5) is not sqrt(v), if any
        many = np.exp(np.random.default_rng(1).uniform(-40.0, 5.0, 100_000))
        hard = [v for v in many if math.pow(v, 0.5) != math.sqrt(v)]
        for v in hard + list(many[:200]):
            assert _power(v, 0.5) == math.sqrt(v), v
        assert all(_power(v, 0.7) == math.pow(v, 0.7) for v in many[:200])


def lemma_closed_form(x0, k, alpha, t):
    """Eq. (23): |x|^(1-a) = |x0|^(1-a) - k (1-a) t until T = |x0|^(1-a) / (k (1-a)), then 0."""
    base = np.maximum(np.abs(x0) ** (1 - alpha) - k * (1 - alpha) * t, 0.0)
    return np.sign(x0) * base ** (1.0 / (1.0 - alpha))


@pytest.mark.parametrize("alpha, k", [(0.5, 2.0), (0.3, 1.0), (0.7, 3.0)])
@pytest.mark.parametrize("method", ["rk4", "euler"])
def test_lemma_3_2_finite_time_convergence(alpha, k, method):
    """``x' = -k sig^alpha(x)`` integrated with a fine step follows the closed form (23) and
    settles at ``T = |x0|^(1-alpha) / (k (1-alpha))``."""
    x0 = np.array([1.5, -0.8, 3.0, -0.05])
    T = np.abs(x0) ** (1 - alpha) / (k * (1 - alpha))
    h = 1e-3 if method == "rk4" else 2e-4
    n = int(math.ceil(1.5 * T.max() / h))
    f = lambda x: -k * sig(x, alpha)
    xs = [x0]
    for _ in range(n):
        xs.append(integrate(f, xs[-1], h, method=method))
    xs = np.array(xs)
    t = h * np.arange(n + 1)[:, None]
    exact = lemma_closed_form(x0, k, alpha, t)
    # after convergence the iterate chatters at the size where one step overshoots x
    chatter = (k * h) ** (1.0 / (1.0 - alpha))
    after = t >= T + 10 * h
    assert np.all(np.abs(xs[after]) <= 10 * chatter), (np.abs(xs * after).max(0), chatter)
    rel = 2e-5 if method == "rk4" else 5e-4
    err = np.abs(xs - exact).max(axis=0)
    assert np.all(err <= 10 * chatter + rel * np.abs(x0)), (err, chatter)
    # and not earlier: at 0.9 T the state is still well away from 0
    i = np.round(0.9 * T / h).astype(int)
    x_09 = xs[i, np.arange(x0.size)]
    assert np.all(np.abs(x_09) > 0.5 * np.abs(lemma_closed_form(x0, k, alpha, 0.9 * T)))
    assert np.all(np.sign(x_09) == np.sign(x0))


def test_lemma_3_2_settling_time_formula():
    """The closed form reaches zero exactly at T and not before (monotone decrease of |x|)."""
    x0, k, alpha = 2.0, 1.5, 0.4
    T = abs(x0) ** (1 - alpha) / (k * (1 - alpha))
    t = np.linspace(0, 2 * T, 2001)
    x = lemma_closed_form(x0, k, alpha, t)
    assert np.all(np.diff(np.abs(x)) <= 0)
    assert np.all(x[t < 0.999 * T] > 0)
    assert_array_equal(x[t >= T], 0.0)
    # and it solves the ODE: x' = -k sig(x) (central differences away from T)
    h = 1e-6
    tt = np.linspace(0.05 * T, 0.95 * T, 50)
    fd = (lemma_closed_form(x0, k, alpha, tt + h) - lemma_closed_form(x0, k, alpha, tt - h)) / (
        2 * h
    )
    assert_allclose(fd, -k * sig(lemma_closed_form(x0, k, alpha, tt), alpha), rtol=1e-6)


# --------------------------------------------------------------------------- ATSMCConfig


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"gamma": (0.0, 0.5)}, "gamma"),
        ({"gamma": (0.5, 1.0)}, "gamma"),
        ({"gamma": (0.5,)}, "gamma"),
        ({"N": (0.0, 0.01)}, "N"),
        ({"mu": (300.0, -1.0)}, "mu"),
        ({"K_w": (-1.0, 5.0)}, "K_w"),
        ({"K_v": (40.0, float("nan"))}, "K_v"),
        ({"boundary_layer": -0.1}, "boundary_layer"),
        ({"u_max": (0.0, 10.0)}, "u_max"),
        ({"anti_windup": "clamp"}, "anti_windup"),
        ({"F_hat_max": (0.0, 50.0)}, "F_hat_max"),
        ({"dt": 0.0}, "dt"),
    ],
)
def test_atsmc_config_validation(kwargs, field):
    with pytest.raises(ValueError, match=rf"^{field} must"):
        ATSMCConfig(**kwargs)


def test_atsmc_config_defaults_are_valid():
    cfg = ATSMCConfig()
    assert cfg.gamma == (0.5, 0.5) and cfg.K_w == (20.0, 5.0) and cfg.dt == 1e-3
    ATSMCConfig(K_w=(0.0, 0.0), K_v=(0.0, 0.0), u_max=(10.0, 5.0), anti_windup="projection")
