"""A non-learning predictor of the leader state the followers receive late.

Over a delayed link (:mod:`wmrf_env.comm`) the followers hold a leader state that is
``tau`` seconds old. The predictor extrapolates it to the present before the followers'
MPCs read it:

* the velocity ``[v, w]`` by its recent rate of change: ``v^ = v + a tau``, with ``a`` the
  difference of the received velocities over the last ``accel_window`` seconds (clipped to
  ``+/-max_accel``; ``accel_window = 0``: constant velocity);
* the pose ``[x, y, theta]`` by integrating the unicycle kinematics (2) over ``tau`` with
  the velocity ramping linearly from the received to the predicted one (midpoint rule,
  ``substeps`` steps).

``horizon`` is ``tau``: a number (the link's nominal delay, assumed known), or ``"age"``,
the held packet's own age from its time stamp (which a real link provides; it is right
under jitter and dropout, where a nominal delay is not).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from wmrf_env._validation import check_int, check_nonnegative, check_positive
from wmrf_env.dynamics import POSE, VEL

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
        ma = tuple(float(x) for x in self.max_accel)
        if len(ma) != 2:
            raise ValueError(f"max_accel must have 2 entries, got {self.max_accel!r}")
        for i, x in enumerate(ma):
            check_positive(f"max_accel[{i}]", x)
        object.__setattr__(self, "max_accel", ma)
        check_int("substeps", self.substeps, 1, 1000)
        check_nonnegative("guard", self.guard)
        check_positive("guard_gain", self.guard_gain)


class LeaderPredictor:
    """:class:`PredictorConfig` for a batch; call once per env step with the held leader."""

    def __init__(self, cfg: PredictorConfig, dt: float, batch: int) -> None:
        self.cfg, self.dt, self.B = cfg, float(dt), int(batch)
        self.W = int(round(cfg.accel_window / self.dt))
        self.hist = np.zeros((self.B, self.W + 1, 2))  # received velocities, oldest first
        self.count = np.zeros(self.B, dtype=np.int64)

    def reset(self, rows=None) -> None:
        rows = slice(None) if rows is None else rows
        self.hist[rows] = 0.0
        self.count[rows] = 0

    def acceleration(self) -> np.ndarray:
        """The velocity's rate of change (B, 2) over the window (zero until it has filled)."""
        if self.W == 0:
            return np.zeros((self.B, 2))
        a = (self.hist[:, -1] - self.hist[:, 0]) / (self.W * self.dt)
        a[self.count <= self.W] = 0.0
        lim = np.asarray(self.cfg.max_accel)
        return np.clip(a, -lim, lim)

    def __call__(self, leader: np.ndarray, age: np.ndarray | None = None) -> np.ndarray:
        """The leader blocks ``(B, 6)`` extrapolated to the present (x_v is left as it is)."""
        seen = np.asarray(leader, dtype=float)
        self.hist = np.roll(self.hist, -1, axis=1)
        self.hist[:, -1] = seen[:, VEL]
        self.count += 1
        if self.cfg.horizon == "age":
            if age is None:
                raise ValueError("horizon='age' needs the held packet's age")
            tau = np.asarray(age, dtype=float).reshape(self.B)
        else:
            tau = np.full(self.B, float(self.cfg.horizon))
        acc = self.acceleration()
        out = seen.copy()
        out[:, VEL] = seen[:, VEL] + acc * tau[:, None]
        pose = seen[:, POSE].copy()
        n = self.cfg.substeps
        h = tau / n
        for i in range(n):  # kinematics (2), velocity ramping from seen to predicted
            vel = seen[:, VEL] + acc * (h * (i + 0.5))[:, None]
            th = pose[:, 2] + 0.5 * h * vel[:, 1]
            pose[:, 0] += h * vel[:, 0] * np.cos(th)
            pose[:, 1] += h * vel[:, 0] * np.sin(th)
            pose[:, 2] += h * vel[:, 1]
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
