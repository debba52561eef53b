"""Wheel-ground friction disturbances ``F_bar = [f_v, f_w / R]`` (N) of eq. (22), batched.

A disturbance is called as ``F = dist(t, vel)`` with time ``t`` (s; a scalar or an array of
shape ``(B,)``) and the robot velocities ``vel = [v, w]`` of shape ``(B, 2)``; it returns
shape ``(B, 2)``: channel 0 is the longitudinal ``f_v``, channel 1 the steering ``f_w / R``.
Parameters of the parametric models carry a leading batch axis so that B environments can
hold B different draws. :func:`sample_disturbance` draws them from configurable ranges with
a numpy Generator passed in (never the global RNG).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, fields, is_dataclass

import numpy as np

from wmrf_env._validation import (
    check_finite,
    check_int,
    check_nonnegative,
    check_pair,
    check_positive,
)


def _time_column(t, ndim_extra: int) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    return t.reshape(t.shape + (1,) * ndim_extra)


class Disturbance(abc.ABC):
    """``F_bar(t, vel)``; subclasses implement :meth:`__call__`.

    ``velocity_dependent`` is False for models that depend on time only; those can be
    evaluated for many times at once (``t`` of shape ``(n, B)``), which the inner loop uses.
    """

    velocity_dependent: bool = False

    @abc.abstractmethod
    def __call__(self, t, vel: np.ndarray) -> np.ndarray:
        """Disturbance at time(s) ``t`` for velocities ``vel`` (..., 2) -> (..., 2) in N."""

    def __add__(self, other: Disturbance) -> Disturbance:
        return SumDisturbance((self, other))


@dataclass(frozen=True)
class NoDisturbance(Disturbance):
    def __call__(self, t, vel):
        return np.zeros(np.broadcast_shapes(np.shape(vel)[:-1], np.shape(t)) + (2,))


@dataclass(frozen=True)
class PaperDisturbance(Disturbance):
    """Eq. (33): ``0.2 + 0.2 sin(2t) + 20 exp(-(t - t_c)^2 / (2 h^2))`` per channel.

    The Gaussian bump hits the longitudinal channel at 12 s and the steering channel at 22 s;
    ``h`` is a time in seconds (correction C5 of docs/paper-reproduction.md).
    """

    h: float = 0.5  # s
    bias: float = 0.2  # N
    sin_amp: float = 0.2  # N
    sin_freq: float = 2.0  # rad/s
    bump_amp: float = 20.0  # N
    t_v: float = 12.0  # s
    t_w: float = 22.0  # s

    def __post_init__(self) -> None:
        check_positive("h", self.h)
        for f in ("bias", "sin_amp", "sin_freq", "bump_amp", "t_v", "t_w"):
            check_finite(f, getattr(self, f))

    def __call__(self, t, vel):
        t = np.asarray(t, dtype=float)
        base = self.bias + self.sin_amp * np.sin(self.sin_freq * t)
        g = 2.0 * self.h**2
        fv = base + self.bump_amp * np.exp(-((t - self.t_v) ** 2) / g)
        fw = base + self.bump_amp * np.exp(-((t - self.t_w) ** 2) / g)
        out = np.stack([fv, fw], axis=-1)
        shape = np.broadcast_shapes(np.shape(vel)[:-1], t.shape) + (2,)
        return np.broadcast_to(out, shape).copy()


@dataclass(frozen=True, eq=False)
class ConstantDisturbance(Disturbance):
    value: np.ndarray  # (..., 2) N

    def __call__(self, t, vel):
        shape = np.broadcast_shapes(np.shape(vel)[:-1], np.shape(t), np.shape(self.value)[:-1])
        return np.broadcast_to(self.value, shape + (2,)).copy()


@dataclass(frozen=True, eq=False)
class SinusoidDisturbance(Disturbance):
    """``sum_k amp_k sin(freq_k t + phase_k)``; arrays of shape (..., 2, K)."""

    amp: np.ndarray  # N
    freq: np.ndarray  # rad/s
    phase: np.ndarray  # rad

    def __call__(self, t, vel):
        tt = _time_column(t, 2)
        return np.sum(self.amp * np.sin(self.freq * tt + self.phase), axis=-1)


@dataclass(frozen=True, eq=False)
class GaussianBumps(Disturbance):
    """``sum_k amp_k exp(-(t - center_k)^2 / (2 width_k^2))``; arrays of shape (..., 2, K)."""

    amp: np.ndarray  # N
    center: np.ndarray  # s
    width: np.ndarray  # s

    def __call__(self, t, vel):
        tt = _time_column(t, 2)
        return np.sum(self.amp * np.exp(-((tt - self.center) ** 2) / (2.0 * self.width**2)), -1)


@dataclass(frozen=True, eq=False)
class CoulombViscous(Disturbance):
    """Velocity-dependent friction ``F = c tanh(vel / v_eps) + b vel`` per channel.

    ``tanh(./v_eps)`` is a smooth Coulomb sign (documented regularisation: a pure sign makes
    a robot at rest chatter at the integration step); ``v_eps`` is in the channel's unit
    (m/s for channel 0, rad/s for channel 1).
    """

    coulomb: np.ndarray  # (..., 2) N
    viscous: np.ndarray  # (..., 2) N s/m and N s/rad
    v_eps: float = 0.01
    velocity_dependent = True

    def __call__(self, t, vel):
        vel = np.asarray(vel, dtype=float)
        return self.coulomb * np.tanh(vel / self.v_eps) + self.viscous * vel


@dataclass(frozen=True)
class SumDisturbance(Disturbance):
    terms: tuple[Disturbance, ...]

    @property
    def velocity_dependent(self) -> bool:  # type: ignore[override]
        return any(t.velocity_dependent for t in self.terms)

    def __call__(self, t, vel):
        out = self.terms[0](t, vel)
        for term in self.terms[1:]:
            out = out + term(t, vel)
        return out


@dataclass(frozen=True, eq=False)
class ScaledDisturbance(Disturbance):
    """``scale[..., None] * inner(t, vel)``: switch a batch of disturbances on (1) or off (0)."""

    inner: Disturbance
    scale: np.ndarray  # batch shape

    @property
    def velocity_dependent(self) -> bool:  # type: ignore[override]
        return self.inner.velocity_dependent

    def __call__(self, t, vel):
        return self.inner(t, vel) * self.scale[..., None]


def assign_rows(dst: Disturbance, src: Disturbance, idx) -> None:
    """Copy batch rows ``src[:]`` into ``dst[idx]`` for same-structured sampled disturbances."""
    if type(dst) is not type(src):
        raise ValueError("assign_rows needs disturbances of the same structure")
    if isinstance(dst, SumDisturbance):
        assert isinstance(src, SumDisturbance)  # same type, checked above
        if len(dst.terms) != len(src.terms):
            raise ValueError("assign_rows needs disturbances of the same structure")
        for a, b in zip(dst.terms, src.terms):
            assign_rows(a, b, idx)
        return
    if isinstance(dst, ScaledDisturbance):
        assert isinstance(src, ScaledDisturbance)  # same type, checked above
        dst.scale[idx] = src.scale
        assign_rows(dst.inner, src.inner, idx)
        return
    if not is_dataclass(dst):
        raise TypeError(f"assign_rows needs dataclass disturbances, got {type(dst).__name__}")
    for f in fields(dst):
        v = getattr(dst, f.name)
        if isinstance(v, np.ndarray):
            if v.flags.writeable:
                v[idx] = getattr(src, f.name)
            else:  # a frozen array (see freeze): a new frozen array with the rows assigned
                new = v.copy()
                new[idx] = getattr(src, f.name)
                new.flags.writeable = False
                object.__setattr__(dst, f.name, new)


def freeze(dist: Disturbance) -> Disturbance:
    """Make the parameter arrays of ``dist``'s parametric terms read-only; returns ``dist``.

    The compiled inner loops then reuse their packed copy of the parameters without comparing
    values at every call (a read-only array that owns its data cannot change unless made
    writeable again). :func:`assign_rows` replaces a frozen array by a new frozen one. The
    batch scale of a :class:`ScaledDisturbance` stays writeable (it is read at every call).
    """
    if isinstance(dist, SumDisturbance):
        for t in dist.terms:
            freeze(t)
    elif isinstance(dist, ScaledDisturbance):
        freeze(dist.inner)
    elif is_dataclass(dist):
        for f in fields(dist):
            v = getattr(dist, f.name)
            if isinstance(v, np.ndarray):
                v.flags.writeable = False
    return dist


def split_disturbance(dist: Disturbance) -> tuple[Disturbance | None, Disturbance | None]:
    """``(time-only part, velocity-dependent part)``; either may be ``None``."""
    terms = dist.terms if isinstance(dist, SumDisturbance) else (dist,)
    tt = tuple(t for t in terms if not t.velocity_dependent)
    vt = tuple(t for t in terms if t.velocity_dependent)
    pack = lambda ts: None if not ts else (ts[0] if len(ts) == 1 else SumDisturbance(ts))
    return pack(tt), pack(vt)


#: N, the largest disturbance force (and range bound) accepted
FORCE_LIMIT = 1e4
_LIMITS = {"sin_freq": 1e3, "bump_width": 1e4, "bump_time": 1e6, "viscous": 1e4}


@dataclass(frozen=True)
class DisturbanceRanges:
    """Ranges the randomized disturbance is drawn from (uniform in each range).

    The draw is ``constant + sinusoids + Gaussian bumps + Coulomb/viscous friction``, per
    channel (channel 0: ``f_v`` in N; channel 1: ``f_w/R`` in N). Set a range to ``(0, 0)`` to
    switch a term off. The Coulomb and viscous coefficients are >= 0 (friction dissipates);
    forces lie within ``+/-FORCE_LIMIT`` N.
    """

    constant: tuple[float, float] = (0.0, 0.5)  # N
    sin_amp: tuple[float, float] = (0.0, 0.5)  # N
    sin_freq: tuple[float, float] = (0.5, 3.0)  # rad/s
    n_sin: int = 1
    n_bumps: tuple[int, int] = (1, 2)  # bumps per channel, drawn uniformly in [lo, hi]
    bump_amp: tuple[float, float] = (5.0, 20.0)  # N
    bump_width: tuple[float, float] = (0.25, 1.0)  # s (the h of eq. (33))
    bump_time: tuple[float, float] = (5.0, 35.0)  # s
    coulomb: tuple[float, float] = (0.0, 0.0)  # N
    viscous: tuple[float, float] = (0.0, 0.0)  # N s/m (channel 0), N s/rad (channel 1)
    v_eps: float = 0.01

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name in ("n_sin", "v_eps", "n_bumps"):
                continue
            # friction dissipates (a negative one would inject energy); forces stay within
            # what a wheel can meet (|F| <= FORCE_LIMIT N)
            lo = 0.0 if f.name in ("coulomb", "viscous", "sin_freq", "bump_width") else None
            lo = -FORCE_LIMIT if lo is None else lo
            pair = check_pair(f.name, getattr(self, f.name), lo, _LIMITS.get(f.name, FORCE_LIMIT))
            object.__setattr__(self, f.name, pair)
        check_int("n_sin", self.n_sin, 0, 16)
        lo, hi = self.n_bumps
        check_int("n_bumps[0]", lo, 0, 16)
        check_int("n_bumps[1]", hi, lo, 16)
        check_positive("v_eps", self.v_eps)
        if self.bump_width[0] <= 0.0:
            raise ValueError(f"bump_width must be > 0, got {self.bump_width!r}")
        check_nonnegative("sin_freq[0]", self.sin_freq[0])


def sample_disturbance(
    rng: np.random.Generator, ranges: DisturbanceRanges, batch: int | tuple[int, ...]
) -> SumDisturbance:
    """Draw independent disturbances for a batch shape; all randomness comes from ``rng``.

    ``batch`` is an int or a shape tuple such as ``(n_envs, n_robots)``.
    """
    shape = (batch,) if isinstance(batch, (int, np.integer)) else tuple(batch)
    for i, b in enumerate(shape):
        check_int(f"batch[{i}]", b, 1)
    u = lambda r, s: rng.uniform(r[0], r[1], s)
    terms: list[Disturbance] = [ConstantDisturbance(u(ranges.constant, shape + (2,)))]
    if ranges.n_sin > 0:
        k = shape + (2, ranges.n_sin)
        terms.append(
            SinusoidDisturbance(
                u(ranges.sin_amp, k), u(ranges.sin_freq, k), rng.uniform(-np.pi, np.pi, k)
            )
        )
    lo, hi = ranges.n_bumps
    if hi > 0:
        k = shape + (2, hi)
        n = rng.integers(lo, hi + 1, shape + (2, 1))
        active = np.arange(hi) < n
        amp = u(ranges.bump_amp, k) * active
        terms.append(GaussianBumps(amp, u(ranges.bump_time, k), u(ranges.bump_width, k)))
    if ranges.coulomb != (0.0, 0.0) or ranges.viscous != (0.0, 0.0):
        terms.append(
            CoulombViscous(
                u(ranges.coulomb, shape + (2,)), u(ranges.viscous, shape + (2,)), ranges.v_eps
            )
        )
    return SumDisturbance(tuple(terms))
