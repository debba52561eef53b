"""The followers' leader predictor and speed guard (baselines.predictor)."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.policy import ReferencePolicy
from baselines.predictor import LeaderPredictor, PredictorConfig, guard_speed
from wmrf_env.config import make_config


def _block(x, y, th, v, w):
    return np.array([[x, y, th, 0.0, v, w]])


def test_constant_velocity_arc_is_extrapolated_along_the_circle():
    v, w, tau, R = 2.0, 0.2, 0.3, 10.0
    p = LeaderPredictor(PredictorConfig(horizon=tau, accel_window=0.1), 0.01, 1)
    for k in range(20):  # a leader on a circle of radius v / w about the origin
        phi = w * 0.01 * k
        out = p(_block(R * np.sin(phi), R * (1 - np.cos(phi)), phi, v, w))
    phi = w * (0.01 * 19 + tau)
    np.testing.assert_allclose(
        out[0, :3], [R * np.sin(phi), R * (1 - np.cos(phi)), phi], rtol=0, atol=1e-6
    )
    np.testing.assert_allclose(out[0, 4:], [v, w])  # constant velocity: no acceleration


def test_linear_velocity_ramp_is_extrapolated_exactly():
    a, tau, dt = 1.5, 0.2, 0.01
    p = LeaderPredictor(PredictorConfig(horizon=tau, accel_window=0.1), dt, 1)
    for k in range(15):
        t = dt * k
        out = p(_block(t + 0.5 * a * t * t, 0.0, 0.0, 1.0 + a * t, 0.0))
    t = dt * 14
    assert out[0, 4] == pytest.approx(1.0 + a * (t + tau))
    assert out[0, 0] == pytest.approx((t + tau) + 0.5 * a * (t + tau) ** 2)
    # the estimate is clipped, and zero until the window has filled
    q = LeaderPredictor(PredictorConfig(horizon=tau, accel_window=0.1, max_accel=(1.0, 1.0)), dt, 1)
    first = q(_block(0, 0, 0, 1.0, 0.0))
    assert first[0, 4] == 1.0
    for k in range(1, 15):
        out = q(_block(0, 0, 0, 1.0 + a * dt * k, 0.0))
    assert out[0, 4] == pytest.approx(1.0 + a * dt * 14 + 1.0 * tau)


def test_age_horizon_uses_each_rows_age():
    p = LeaderPredictor(PredictorConfig(horizon="age", accel_window=0.0), 0.01, 2)
    out = p(np.repeat(_block(0, 0, 0, 2.0, 0.0), 2, 0), age=np.array([0.0, 0.25]))
    assert out[:, 0].tolist() == pytest.approx([0.0, 0.5])
    with pytest.raises(ValueError, match="needs the held packet's age"):
        p(np.repeat(_block(0, 0, 0, 2.0, 0.0), 2, 0))
    with pytest.raises(ValueError, match="horizon must be"):
        PredictorConfig(horizon="nominal")
    with pytest.raises(ValueError, match="guard"):
        PredictorConfig(guard=-1.0)


def test_guard_caps_only_a_follower_closing_in_behind_the_leader():
    leader = np.array([[0.0, 0.0, 0.0, 0.0, 1.0, 0.0]])  # at the origin, heading +x, 1 m/s
    followers = np.array(
        [
            [[-0.7, 0.0, 0.0, 0.0, 0.0, 0.0]],  # 0.7 m behind, facing it
            [[0.7, 0.0, 0.0, 0.0, 0.0, 0.0]],  # 0.7 m ahead, facing away
            [[-5.0, 0.0, 0.0, 0.0, 0.0, 0.0]],  # far behind
        ]
    ).reshape(1, 3, 6)
    cmd = np.array([[[4.0, 0.3], [4.0, 0.3], [4.0, 0.3]]])
    out = guard_speed(cmd, followers, leader, gap=0.5, gain=2.0)
    assert out[0, 0, 0] == pytest.approx(1.0 + 2.0 * (0.7 - 0.5))  # v_l + gain (dist - gap)
    assert out[0, 1, 0] == 4.0 and out[0, 2, 0] == 4.0  # not ahead / not near: unchanged
    np.testing.assert_array_equal(out[..., 1], cmd[..., 1])  # turn rates untouched


def test_a_zero_horizon_predictor_without_guard_changes_nothing():
    cfg = make_config("random", leader_action="torque", step_dt=0.01, episode_seconds=1.0)
    from wmrf_env.vector import FormationVectorEnv

    v = FormationVectorEnv(2, view="formation", config=cfg)
    v.reset(seed=[1, 2])
    plain = ReferencePolicy(cfg, batch=2)
    pred = ReferencePolicy(cfg, batch=2, predictor=PredictorConfig(horizon=0.0))
    for _ in range(15):
        s = v.full_state()
        a, b = plain.act_flat(s), pred.act_flat(s, s)
        np.testing.assert_array_equal(a, b)
        v.step(a)


def test_the_centroid_offset_d_is_in_the_extrapolation():
    """Eq. (2) for the centroid: on a circle the axle point moves on radius v / w and the
    centroid sits d ahead of it; the prediction lands on the exact centroid."""
    v, w, tau, d = 0.5, 0.8, 0.2, 0.1
    R = v / w
    p = LeaderPredictor(PredictorConfig(horizon=tau, accel_window=0.0), 0.01, 1, d=d)

    def centroid(phi):
        ax, ay = R * np.sin(phi), R * (1 - np.cos(phi))
        return ax + d * np.cos(phi), ay + d * np.sin(phi)

    out = p(_block(*centroid(0.3), 0.3, v, w))
    x, y = centroid(0.3 + w * tau)
    np.testing.assert_allclose(out[0, :3], [x, y, 0.3 + w * tau], rtol=0, atol=1e-6)


def test_acceleration_uses_packet_stamps_under_dropout_and_jitter():
    """A leader ramping at exactly 1 m/s^2 over a lossy, jittered link: the estimate from the
    stamps is exact, whatever packets were lost or held."""
    from wmrf_env.comm import LeaderLink, LinkConfig

    dt, a = 0.01, 1.0
    for link_cfg in (LinkConfig(delay=0.1, dropout=0.8), LinkConfig(delay=0.05, jitter=0.1)):
        link = LeaderLink(link_cfg, dt, 1, 6)
        link.reset(np.random.default_rng(3), None, _block(0, 0, 0, 1.0, 0.0))
        p = LeaderPredictor(PredictorConfig(horizon="age", accel_window=0.1), dt, 1)
        p(link.held, link.age)
        est = []
        for k in range(1, 400):
            held = link.send(_block(0, 0, 0, 1.0 + a * dt * k, 0.0))
            out = p(held, link.age)
            if np.isfinite(p.stamp[0, -2]):  # two packets received
                est.append(p.acceleration()[0, 0])
                assert out[0, 4] == pytest.approx(1.0 + a * dt * k)  # the present velocity
        np.testing.assert_allclose(est, a)
