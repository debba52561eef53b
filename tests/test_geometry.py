"""Formation geometry, eqs. (5)-(12): angle wrapping, pose <-> formation maps, eq. (12) and its
Jacobians, checked against hand values, round trips, invariances and finite differences of the
kinematics (2)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose, assert_array_equal

from wmrf_env.dynamics import step_kinematics
from wmrf_env.formation import (
    formation_error,
    formation_jacobians,
    formation_rhs,
    formation_to_pose,
    poses_to_formation,
    wrap_angle,
)

OFFSETS = [0.1, 0.0, 0.3]


def _random_setup(rng: np.random.Generator, n: int):
    """Leader poses, formation states (rho bounded away from 0) and velocities, batched."""
    leader = np.column_stack(
        [rng.uniform(-20, 20, n), rng.uniform(-20, 20, n), rng.uniform(-4 * np.pi, 4 * np.pi, n)]
    )
    X = np.column_stack(
        [rng.uniform(0.5, 5.0, n), rng.uniform(-np.pi, np.pi, n), rng.uniform(-np.pi, np.pi, n)]
    )
    vel_l = np.column_stack([rng.uniform(-2, 3, n), rng.uniform(-1, 1, n)])
    vel_f = np.column_stack([rng.uniform(-2, 3, n), rng.uniform(-1, 1, n)])
    return leader, X, vel_l, vel_f


def _wrapped_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a - b`` with the two angle components of a formation state wrapped."""
    e = a - b
    e[..., 1:] = wrap_angle(e[..., 1:])
    return e


# --------------------------------------------------------------------------- wrap_angle


def test_wrap_angle_boundaries_map_to_pi():
    assert wrap_angle(np.pi) == np.pi
    assert wrap_angle(-np.pi) == np.pi
    assert wrap_angle(0.0) == 0.0
    assert_allclose(wrap_angle(3 * np.pi), np.pi, atol=1e-12)
    assert_allclose(wrap_angle(-3 * np.pi), np.pi, atol=1e-12)
    # just inside the open end stays negative, just past pi jumps to the negative end
    assert_allclose(wrap_angle(-np.pi + 1e-9), -np.pi + 1e-9, atol=1e-15)
    assert_allclose(wrap_angle(np.pi + 1e-9), -np.pi + 1e-9, atol=1e-12)
    assert_allclose(wrap_angle([2 * np.pi, 7.0, -7.0]), [0.0, 7.0 - 2 * np.pi, 2 * np.pi - 7.0])


def test_wrap_angle_batched_shape_and_range():
    a = np.linspace(-50, 50, 2001).reshape(3, 667)
    w = wrap_angle(a)
    assert w.shape == a.shape
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    k = (a - w) / (2 * np.pi)  # an integer number of turns was removed
    assert_allclose(k, np.round(k), atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.floats(min_value=-1e4, max_value=1e4, allow_nan=False))
def test_wrap_angle_property(a):
    w = float(wrap_angle(a))
    assert -np.pi < w <= np.pi
    assert_allclose([np.cos(w), np.sin(w)], [np.cos(a), np.sin(a)], atol=1e-9)
    # idempotent on its range (up to one rounding)
    assert_allclose(float(wrap_angle(w)), w, atol=1e-12)


# --------------------------------------------------------------------------- poses <-> formation


def test_poses_to_formation_hand_values():
    d = 0.1
    leader = np.array([0.0, 0.0, 0.0])
    # rear-axle centre of the leader is (-0.1, 0); a follower 2 m straight behind it
    assert_allclose(
        poses_to_formation(leader, np.array([-2.1, 0.0, 0.0]), d), [2.0, np.pi, 0.0], atol=1e-15
    )
    # 2 m behind-left at 45 degrees, follower heading -0.5 rad
    f = np.array([-0.1 - np.sqrt(2.0), np.sqrt(2.0), -0.5])
    assert_allclose(poses_to_formation(leader, f, d), [2.0, 3 * np.pi / 4, 0.5], atol=1e-14)
    # straight to the leader's right (bearing -pi/2), leader heading pi/2 -> right is +x
    leader = np.array([1.0, 1.0, np.pi / 2])
    f = np.array([1.0 + 3.0, 1.0 - 0.1, np.pi / 2])
    assert_allclose(poses_to_formation(leader, f, d), [3.0, -np.pi / 2, 0.0], atol=1e-14)


@pytest.mark.parametrize("d", OFFSETS)
def test_formation_round_trips(d):
    rng = np.random.default_rng(1)
    leader, X, _, _ = _random_setup(rng, 500)
    follower = formation_to_pose(leader, X, d)
    assert follower.shape == (500, 3)
    X_back = poses_to_formation(leader, follower, d)
    assert_allclose(_wrapped_diff(X_back, X), 0.0, atol=1e-11)
    # the other direction: arbitrary follower poses
    follower = np.column_stack(
        [rng.uniform(-20, 20, 500), rng.uniform(-20, 20, 500), rng.uniform(-10, 10, 500)]
    )
    back = formation_to_pose(leader, poses_to_formation(leader, follower, d), d)
    assert_allclose(back[:, :2], follower[:, :2], atol=1e-11)
    assert_allclose(wrap_angle(back[:, 2] - follower[:, 2]), 0.0, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-100, 100),
    st.floats(-100, 100),
    st.floats(-10, 10),
    st.floats(0.05, 50),
    st.floats(-np.pi, np.pi),
    st.floats(-np.pi, np.pi),
    st.sampled_from(OFFSETS),
)
def test_formation_round_trip_property(xl, yl, thl, rho, psi, beta, d):
    leader = np.array([xl, yl, thl])
    X = np.array([rho, psi, beta])
    X_back = poses_to_formation(leader, formation_to_pose(leader, X, d), d)
    assert_allclose(_wrapped_diff(X_back, X), 0.0, atol=1e-9 * (1 + abs(xl) + abs(yl)) / rho)


@pytest.mark.parametrize("d", OFFSETS)
def test_poses_to_formation_rigid_motion_invariance(d):
    """Rotating and translating both robots together leaves ``[rho, psi, beta]`` unchanged."""
    rng = np.random.default_rng(2)
    n = 200
    leader, X, _, _ = _random_setup(rng, n)
    follower = formation_to_pose(leader, X, d)
    phi = rng.uniform(-np.pi, np.pi, n)
    shift = rng.uniform(-5, 5, (n, 2))
    c, s = np.cos(phi), np.sin(phi)

    def move(p):
        return np.column_stack(
            [c * p[:, 0] - s * p[:, 1] + shift[:, 0], s * p[:, 0] + c * p[:, 1] + shift[:, 1]]
            + [p[:, 2] + phi]
        )

    X2 = poses_to_formation(move(leader), move(follower), d)
    assert_allclose(_wrapped_diff(X2, poses_to_formation(leader, follower, d)), 0.0, atol=1e-10)


def test_poses_to_formation_batch_matches_single():
    rng = np.random.default_rng(3)
    leader, X, _, _ = _random_setup(rng, 20)
    follower = formation_to_pose(leader, X, 0.1)
    batched = poses_to_formation(leader, follower, 0.1)
    single = np.array([poses_to_formation(leader[i], follower[i], 0.1) for i in range(20)])
    assert_allclose(batched, single, rtol=1e-14, atol=1e-14)
    # broadcasting one leader against many followers
    many = poses_to_formation(leader[0], follower, 0.1)
    assert many.shape == (20, 3)
    assert_allclose(many[5], poses_to_formation(leader[0], follower[5], 0.1), atol=1e-14)


# --------------------------------------------------------------------------- eq. (12)


@pytest.mark.parametrize("d", OFFSETS)
def test_formation_rhs_matches_kinematics_finite_difference(d):
    """Eq. (12) equals d/dt of eqs. (6),(7),(10) along the kinematics (2) of both robots."""
    rng = np.random.default_rng(4)
    leader, X, vel_l, vel_f = _random_setup(rng, 300)
    follower = formation_to_pose(leader, X, d)
    h = 1e-5

    def formation_at(dt):
        lp = step_kinematics(leader, vel_l, dt, d, method="rk4")
        fp = step_kinematics(follower, vel_f, dt, d, method="rk4")
        return poses_to_formation(lp, fp, d)

    fd = _wrapped_diff(formation_at(h), formation_at(-h)) / (2 * h)
    rhs = formation_rhs(X, vel_f, vel_l, d)
    assert rhs.shape == (300, 3)
    assert_allclose(rhs, fd, rtol=0, atol=1e-6)


def test_formation_rhs_hand_values():
    # follower straight behind the leader (psi = pi), same heading, same speed: steady formation
    X = np.array([2.0, np.pi, 0.0])
    assert_allclose(
        formation_rhs(X, np.array([1.5, 0.0]), np.array([1.5, 0.0]), 0.1), 0, atol=1e-15
    )
    # leader at rest, follower driving straight at the leader's rear axle: rho shrinks at v_f
    X = np.array([2.0, np.pi, 0.0])
    assert_allclose(
        formation_rhs(X, np.array([0.7, 0.0]), np.array([0.0, 0.0]), 0.1), [-0.7, 0, 0], atol=1e-15
    )
    # both turning: beta_dot = w_l - w_f, psi_dot picks up -w_l
    out = formation_rhs(X, np.array([0.0, 0.2]), np.array([0.0, 0.5]), 0.0)
    assert_allclose(out, [0.0, -0.5, 0.3], atol=1e-15)


@pytest.mark.parametrize("d", OFFSETS)
def test_formation_jacobians_match_finite_differences(d):
    rng = np.random.default_rng(5)
    n = 100
    _, X, vel_l, vel_f = _random_setup(rng, n)
    A, B = formation_jacobians(X, vel_f, vel_l, d)
    assert A.shape == (n, 3, 3) and B.shape == (n, 3, 2)
    h = 1e-6
    A_fd = np.empty((n, 3, 3))
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        A_fd[:, :, j] = (
            formation_rhs(X + e, vel_f, vel_l, d) - formation_rhs(X - e, vel_f, vel_l, d)
        ) / (2 * h)
    B_fd = np.empty((n, 3, 2))
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        B_fd[:, :, j] = (
            formation_rhs(X, vel_f + e, vel_l, d) - formation_rhs(X, vel_f - e, vel_l, d)
        ) / (2 * h)
    assert_allclose(A, A_fd, rtol=1e-6, atol=1e-7)
    assert_allclose(B, B_fd, rtol=1e-6, atol=1e-7)


def test_formation_rhs_is_affine_in_follower_input():
    """Eq. (12) is control-affine: f(X, u) = f(X, 0) + B(X) u exactly (B from the Jacobians)."""
    rng = np.random.default_rng(6)
    _, X, vel_l, vel_f = _random_setup(rng, 50)
    _, B = formation_jacobians(X, vel_f, vel_l, 0.1)
    f0 = formation_rhs(X, np.zeros_like(vel_f), vel_l, 0.1)
    assert_allclose(
        formation_rhs(X, vel_f, vel_l, 0.1), f0 + (B @ vel_f[..., None])[..., 0], atol=1e-12
    )


# --------------------------------------------------------------------------- formation_error


def test_formation_error_wraps_angles_only():
    X = np.array([10.0, np.pi - 0.1, -np.pi + 0.1])
    Xd = np.array([1.0, -np.pi + 0.1, np.pi - 0.1])
    # rho is a distance: a difference of 9 m must not be wrapped
    assert_allclose(formation_error(X, Xd), [9.0, -0.2, 0.2], atol=1e-12)
    assert_allclose(
        formation_error([1.0, 0.3, -0.2], [1.5, 0.1, 0.4]), [-0.5, 0.2, -0.6], atol=1e-15
    )
    # a full turn difference is no error
    assert_allclose(
        formation_error([2.0, 0.5 + 2 * np.pi, -4 * np.pi], [2.0, 0.5, 0.0]), 0.0, atol=1e-12
    )


def test_formation_error_batched_range():
    rng = np.random.default_rng(7)
    X = rng.uniform(-20, 20, (64, 5, 3))
    Xd = rng.uniform(-20, 20, (64, 5, 3))
    e = formation_error(X, Xd)
    assert e.shape == (64, 5, 3)
    assert_array_equal(e[..., 0], X[..., 0] - Xd[..., 0])
    assert np.all(e[..., 1:] > -np.pi) and np.all(e[..., 1:] <= np.pi)
    assert_allclose(np.cos(e[..., 1:]), np.cos(X[..., 1:] - Xd[..., 1:]), atol=1e-12)
    assert_allclose(np.sin(e[..., 1:]), np.sin(X[..., 1:] - Xd[..., 1:]), atol=1e-12)
