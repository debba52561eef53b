"""A non-learning predictor of the leader state the followers receive late.

Over a delayed link (:mod:`wmrf_env.comm`) the followers hold a leader state that is
``tau`` seconds old. The predictor extrapolates it to the present before the followers'
MPCs read it:

* the velocity ``[v, w]`` by its recent rate of change: ``v^ = v + a tau``, with ``a`` the
  difference of the received velocities over the last ``accel_window`` seconds of packet
  stamps, divided by their stamp difference (clipped to ``+/-max_accel``;
  ``accel_window = 0``: constant velocity);
* the pose ``[x, y, theta]`` (the centroid's) by integrating the kinematics (2), with the
  model's centroid offset ``d``, over ``tau`` with the velocity ramping linearly from the
  received to the predicted one (midpoint rule, ``substeps`` steps).

``horizon`` is ``tau``: a number (the link's nominal delay, assumed known), or ``"age"``,
the held packet's own age from its time stamp (which a real link provides; it is right
under jitter and dropout, where a nominal delay is not).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from wmrf_env._validation import check_int, check_nonnegative, check_positive
from wmrf_env.dynamics import POSE, VEL, kinematics

__all__ = ["LeaderPredictor", "PredictorConfig"]


@dataclass(frozen=True)
class PredictorConfig:
    """Settings of :class:`LeaderPredictor` (see the module docstring)."""

    horizon: Any = 0.2  # s, the delay extrapolated over, or "age" (the packet's time stamp)
    accel_window: float = 0.1  # s, baseline of the acceleration estimate (0: none)
    max_accel: tuple[float, float] = (4.0, 4.0)  # m/s^2, rad/s^2: the estimate's clip
    substeps: int = 10  # midpoint steps of the pose extrapolation
    #: m, the gap a follower keeps to the (predicted) leader ahead of it; 0: no guard
    guard: float = 0.0
    guard_gain: float = 2.0  # 1/s, how fast the gap is closed when inside the guard

    def __post_init__(self) -> None:
        if self.horizon != "age":
            if isinstance(self.horizon, (bool, str)):
                raise ValueError(f"horizon must be a number >= 0 or 'age', got {self.horizon!r}")
            object.__setattr__(self, "horizon", check_nonnegative("horizon", self.horizon))
        check_nonnegative("accel_window", self.accel_window)
        try:
            ma = tuple(float(x) for x in self.max_accel)
        except (TypeError, ValueError):
            raise ValueError(
                f"max_accel must be two numbers (m/s^2, rad/s^2), got {self.max_accel!r}"
            ) from None
        if len(ma) != 2:
            raise ValueError(f"max_accel must have 2 entries, got {self.max_accel!r}")
        for i, x in enumerate(ma):
            check_positive(f"max_accel[{i}]", x)
        object.__setattr__(self, "max_accel", ma)
        check_int("substeps", self.substeps, 1, 1000)
        check_nonnegative("guard", self.guard)
        check_positive("guard_gain", self.guard_gain)


class LeaderPredictor:
    """:class:`PredictorConfig` for a batch; call once per env step with the held leader.

    ``d`` is the controllers' model of the leader's centroid offset (the pose is the
    centroid's, eq. (2)). The acceleration is estimated from the packets themselves: the
    history keeps each new packet's velocity and stamp (``t - age`` when the age is given,
    else one packet per call), so held packets (dropout) and out-of-order arrivals (jitter)
    do not distort it.
    """

    def __init__(self, cfg: PredictorConfig, dt: float, batch: int, d: float = 0.0) -> None:
        self.cfg, self.dt, self.B, self.d = cfg, float(dt), int(batch), float(d)
        if 0.0 < cfg.accel_window < self.dt:
            raise ValueError(
                f"accel_window must be 0 or at least the env step {self.dt!r}, "
                f"got {cfg.accel_window!r}"
            )
        self.M = int(np.floor(cfg.accel_window / self.dt + 1e-9)) + 1  # packets kept
        self.vel = np.zeros((self.B, self.M, 2))  # received velocities, newest last
        self.stamp = np.full((self.B, self.M), -np.inf)  # their stamps (steps)
        self.k = np.zeros(self.B, dtype=np.int64)  # calls since the episode started

    def reset(self, rows=None) -> None:
        rows = slice(None) if rows is None else rows
        self.vel[rows] = 0.0
        self.stamp[rows] = -np.inf
        self.k[rows] = 0

    def acceleration(self) -> np.ndarray:
        """The velocity's rate of change (B, 2), zero with fewer than two packets.

        The newest packet against the oldest one within ``accel_window`` of it (the previous
        packet if none is), over their stamp difference.
        """
        if self.cfg.accel_window == 0:
            return np.zeros((self.B, 2))
        newest = self.stamp[:, -1]
        span = self.cfg.accel_window / self.dt + 1e-9
        ok = np.isfinite(self.stamp) & (self.stamp >= (newest - span)[:, None])
        ok[:, -1] = False
        ok[:, -2] |= np.isfinite(self.stamp[:, -2])  # none in the window: the previous one
        has = ok.any(axis=1)
        first = np.argmax(ok, axis=1)  # the oldest packet in the window
        rows = np.arange(self.B)
        dv = self.vel[:, -1] - self.vel[rows, first]
        dts = (newest - self.stamp[rows, first]) * self.dt
        a = np.where(has[:, None], dv / np.where(has, dts, 1.0)[:, None], 0.0)
        lim = np.asarray(self.cfg.max_accel)
        return np.clip(a, -lim, lim)

    def __call__(self, leader: np.ndarray, age: np.ndarray | None = None) -> np.ndarray:
        """The leader blocks ``(B, 6)`` extrapolated to the present (x_v is left as it is)."""
        seen = np.asarray(leader, dtype=float)
        if self.cfg.horizon == "age" and age is None:
            raise ValueError("horizon='age' needs the held packet's age")
        if age is None:
            stamp = self.k.astype(float)  # one new packet per call
        else:
            stamp = self.k - np.round(np.asarray(age, dtype=float).reshape(self.B) / self.dt)
        new = stamp > self.stamp[:, -1]
        if new.any():
            self.vel[new] = np.roll(self.vel[new], -1, axis=1)
            self.stamp[new] = np.roll(self.stamp[new], -1, axis=1)
            self.vel[new, -1] = seen[new][:, VEL]
            self.stamp[new, -1] = stamp[new]
        self.k += 1
        if self.cfg.horizon == "age":
            tau = np.asarray(age, dtype=float).reshape(self.B)
        else:
            tau = np.full(self.B, float(self.cfg.horizon))
        acc = self.acceleration()
        out = seen.copy()
        out[:, VEL] = seen[:, VEL] + acc * tau[:, None]
        pose = seen[:, POSE].copy()
        n = self.cfg.substeps
        h = tau / n
        for i in range(n):  # kinematics (2) of the centroid, midpoint rule
            vel = seen[:, VEL] + acc * (h * (i + 0.5))[:, None]
            mid = pose + 0.5 * h[:, None] * kinematics(pose, vel, self.d)
            pose = pose + h[:, None] * kinematics(mid, vel, self.d)
        out[:, POSE] = pose
        return out


def guard_speed(
    cmd: np.ndarray, followers: np.ndarray, leader: np.ndarray, gap: float, gain: float
) -> np.ndarray:
    """Cap the followers' speed commands behind a leader that is close ahead of them.

    ``cmd`` (B, n, 2) ``[v, w]``; ``followers`` (B, n, 6) and ``leader`` (B, 6) state blocks.
    Where the leader lies within +/-60 degrees of a follower's heading and nearer than
    ``gap + v_f / gain``, the follower's ``v`` is capped at ``v_l cos(th_l - th_f) +
    gain (dist - gap)`` (not below 0): a follower closes in on the leader from behind no
    faster than the gap allows (the MPCs have no collision constraint).
    """
    r = leader[:, None, 0:2] - followers[..., 0:2]
    dist = np.hypot(r[..., 0], r[..., 1])
    thf = followers[..., 2]
    ahead = (r[..., 0] * np.cos(thf) + r[..., 1] * np.sin(thf)) > 0.5 * dist
    v_along = leader[:, None, 4] * np.cos(leader[:, None, 2] - thf)
    cap = np.maximum(v_along + gain * (dist - gap), 0.0)
    out = cmd.copy()
    on = ahead & (dist < gap + np.maximum(cmd[..., 0], 0.0) / gain)
    out[..., 0] = np.where(on, np.minimum(cmd[..., 0], cap), cmd[..., 0])
    return out
