"""Reference trajectories with analytic derivatives.

A trajectory maps time ``t`` (s; scalar or array) to a :class:`ReferenceSample`: the pose
``q_r = [x_r, y_r, theta_r]``, the reference velocities ``[v_r, w_r]`` and their rates
``[dv_r, dw_r]``. For a planar curve ``p(t)``::

    v = |p'|,  theta = atan2(y', x'),  w = (x' y'' - y' x'') / v^2,
    dv = (x' x'' + y' y'') / v,
    dw = ((x' y''' - y' x''') v^2 - (x' y'' - y' x'') 2 v dv) / v^4.

Headings of general curves are returned wrapped to (-pi, pi]; the circle's heading is the
continuous ``theta_0 + w t`` as in eq. (32).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from wmrf_env._validation import check_fields, check_int, check_positive
from wmrf_env.formation import wrap_angle


class ReferenceSample(NamedTuple):
    pose: np.ndarray  # (..., 3) [x (m), y (m), theta (rad)]
    vel: np.ndarray  # (..., 2) [v (m/s), w (rad/s)]
    acc: np.ndarray  # (..., 2) [dv (m/s^2), dw (rad/s^2)]


def _from_derivatives(p, dp, ddp, dddp) -> ReferenceSample:
    xd, yd = dp
    xdd, ydd = ddp
    xddd, yddd = dddp
    v2 = xd * xd + yd * yd
    v = np.sqrt(v2)
    cross = xd * ydd - yd * xdd
    w = cross / v2
    dv = (xd * xdd + yd * ydd) / v
    dw = ((xd * yddd - yd * xddd) * v2 - cross * 2.0 * v * dv) / (v2 * v2)
    th = wrap_angle(np.arctan2(yd, xd))
    return ReferenceSample(
        np.stack([p[0], p[1], th], axis=-1),
        np.stack([v, w], axis=-1),
        np.stack([dv, dw], axis=-1),
    )


class Trajectory(abc.ABC):
    """Base class: subclasses implement :meth:`sample`."""

    name: str = "trajectory"

    @abc.abstractmethod
    def sample(self, t) -> ReferenceSample:
        """The reference at time(s) ``t``."""

    def __call__(self, t) -> ReferenceSample:
        return self.sample(np.asarray(t, dtype=float))


@dataclass(frozen=True)
class Circle(Trajectory):
    """Eq. (32) by default: ``x = cx + r sin(w t), y = cy - r cos(w t), theta = w t``.

    Starts at ``(cx, cy - r)`` heading along +x, turning anticlockwise for ``rate > 0``.
    """

    cx: float = 10.0  # m
    cy: float = 10.0  # m
    radius: float = 10.0  # m
    rate: float = 0.2  # rad/s, reference angular velocity w_r
    name: str = "circle"

    def __post_init__(self) -> None:
        check_fields(self, finite=("cx", "cy", "rate"), positive=("radius",))
        if self.rate == 0.0:
            raise ValueError("rate must be non-zero (use Line for straight paths), got 0.0")

    def sample(self, t) -> ReferenceSample:
        t = np.asarray(t, dtype=float)
        ph = self.rate * t
        pose = np.empty(t.shape + (3,))
        pose[..., 0] = self.cx + self.radius * np.sin(ph)
        pose[..., 1] = self.cy - self.radius * np.cos(ph)
        pose[..., 2] = ph if self.rate > 0 else ph + np.pi
        vel = np.empty(t.shape + (2,))
        vel[..., 0] = abs(self.radius * self.rate)
        vel[..., 1] = self.rate
        return ReferenceSample(pose, vel, np.zeros(t.shape + (2,)))


@dataclass(frozen=True)
class Line(Trajectory):
    """Straight line from ``(x0, y0)`` at heading ``heading`` with constant ``speed``."""

    x0: float = 0.0  # m
    y0: float = 0.0  # m
    heading: float = 0.0  # rad
    speed: float = 2.0  # m/s
    name: str = "line"

    def __post_init__(self) -> None:
        check_fields(self, finite=("x0", "y0", "heading"), positive=("speed",))

    def sample(self, t) -> ReferenceSample:
        t = np.asarray(t, dtype=float)
        ones = np.ones_like(t)
        x = self.x0 + self.speed * np.cos(self.heading) * t
        y = self.y0 + self.speed * np.sin(self.heading) * t
        return ReferenceSample(
            np.stack([x, y, self.heading * ones], axis=-1),
            np.stack([self.speed * ones, 0.0 * ones], axis=-1),
            np.zeros(t.shape + (2,)),
        )


@dataclass(frozen=True)
class FigureEight(Trajectory):
    """Lemniscate of Gerono: ``x = cx + a sin(W t)``, ``y = cy + (b/2) sin(2 W t)``.

    Starts at the crossing point ``(cx, cy)`` heading up-right; period ``2 pi / W``.
    """

    cx: float = 0.0  # m
    cy: float = 0.0  # m
    a: float = 10.0  # m, half-width
    b: float = 10.0  # m, height of each lobe (y amplitude is b/2)
    rate: float = 0.1  # rad/s, W
    name: str = "figure_eight"

    def __post_init__(self) -> None:
        check_fields(self, finite=("cx", "cy"), positive=("a", "b", "rate"))

    def sample(self, t) -> ReferenceSample:
        t = np.asarray(t, dtype=float)
        W, a, h = self.rate, self.a, 0.5 * self.b
        s1, c1 = np.sin(W * t), np.cos(W * t)
        s2, c2 = np.sin(2 * W * t), np.cos(2 * W * t)
        p = (self.cx + a * s1, self.cy + h * s2)
        dp = (a * W * c1, 2 * h * W * c2)
        ddp = (-a * W**2 * s1, -4 * h * W**2 * s2)
        dddp = (-a * W**3 * c1, -8 * h * W**3 * c2)
        return _from_derivatives(p, dp, ddp, dddp)


@dataclass(frozen=True)
class RandomSmooth(Trajectory):
    """A seeded random smooth path: forward drift plus a sum of sinusoids.

    ``x = x0 + speed t + sum_k a_k sin(W_k t + phi_k)``, ``y = y0 + sum_k b_k sin(W_k t + chi_k)``.
    The x-amplitudes are scaled so that ``sum_k |a_k| W_k <= 0.5 speed``: ``x'`` stays positive,
    so the speed never vanishes and the heading is defined everywhere.
    Build it with :meth:`from_rng`; every random number comes from the Generator passed in.
    """

    amps_x: tuple[float, ...] = ()
    amps_y: tuple[float, ...] = ()
    freqs: tuple[float, ...] = ()
    phases_x: tuple[float, ...] = ()
    phases_y: tuple[float, ...] = ()
    speed: float = 2.0  # m/s
    x0: float = 0.0  # m
    y0: float = 0.0  # m
    name: str = "random_smooth"

    def __post_init__(self) -> None:
        check_positive("speed", self.speed)
        n = len(self.freqs)
        for f in ("amps_x", "amps_y", "phases_x", "phases_y"):
            if len(getattr(self, f)) != n:
                raise ValueError(
                    f"{f} must have {n} entries like freqs, got {len(getattr(self, f))}"
                )
        if sum(abs(a) * w for a, w in zip(self.amps_x, self.freqs)) > 0.5 * self.speed + 1e-12:
            raise ValueError("sum |amps_x| * freqs must be <= 0.5 * speed so that x' > 0")

    @classmethod
    def from_rng(
        cls,
        rng: np.random.Generator,
        *,
        n_modes: int = 3,
        speed: float = 2.0,
        max_rate: float = 0.3,
        lateral_amplitude: float = 5.0,
    ) -> RandomSmooth:
        check_int("n_modes", n_modes, 1, 16)
        check_positive("max_rate", max_rate)
        check_positive("lateral_amplitude", lateral_amplitude)
        freqs = rng.uniform(0.2 * max_rate, max_rate, n_modes)
        ax = rng.uniform(-1.0, 1.0, n_modes)
        ax *= 0.5 * speed / max(float(np.sum(np.abs(ax) * freqs)), 1e-12) * rng.uniform(0.2, 1.0)
        ay = rng.uniform(-1.0, 1.0, n_modes) * lateral_amplitude / n_modes
        px = rng.uniform(-np.pi, np.pi, n_modes)
        py = rng.uniform(-np.pi, np.pi, n_modes)
        return cls(
            tuple(map(float, ax)),
            tuple(map(float, ay)),
            tuple(map(float, freqs)),
            tuple(map(float, px)),
            tuple(map(float, py)),
            speed=float(speed),
        )

    def sample(self, t) -> ReferenceSample:
        t = np.asarray(t, dtype=float)
        W = np.asarray(self.freqs)
        ax, ay = np.asarray(self.amps_x), np.asarray(self.amps_y)
        px, py = np.asarray(self.phases_x), np.asarray(self.phases_y)
        tt = t[..., None]
        sx, cx = np.sin(W * tt + px), np.cos(W * tt + px)
        sy, cy = np.sin(W * tt + py), np.cos(W * tt + py)
        p = (self.x0 + self.speed * t + (ax * sx).sum(-1), self.y0 + (ay * sy).sum(-1))
        dp = (self.speed + (ax * W * cx).sum(-1), (ay * W * cy).sum(-1))
        ddp = (-(ax * W**2 * sx).sum(-1), -(ay * W**2 * sy).sum(-1))
        dddp = (-(ax * W**3 * cx).sum(-1), -(ay * W**3 * cy).sum(-1))
        return _from_derivatives(p, dp, ddp, dddp)


TRAJECTORIES = {"circle": Circle, "line": Line, "figure_eight": FigureEight}
