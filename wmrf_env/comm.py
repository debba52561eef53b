"""The leader -> follower communication link: delay, jitter and packet dropout.

The followers do not measure the leader: they receive its state over a link. At every env
step ``k`` (time ``k dt`` of the episode) the leader sends a packet holding its state block
(``[x, y, theta, ., v, w]``, :class:`~wmrf_env.interface.StateLayout`) stamped with ``k``.
Packet ``k`` arrives after ``delay + jitter_k`` seconds, ``jitter_k ~ U[0, jitter]`` (so a
packet never arrives before the nominal delay, and packets may overtake one another), or never,
with probability ``dropout``. The followers share one link (the same packets reach all of
them): they hold the newest packet (by its stamp) among those that have arrived, and keep
holding it while nothing newer arrives. Packet 0, the
leader's initial state, is known at once (the followers start with it), so the view is
defined from the first step.

``delay``, ``jitter`` and ``dropout`` are each a number, or a ``(lo, hi)`` range from which a
value is drawn uniformly per episode (training on a distribution of links). Every random draw
comes from one Generator per episode, so an episode is reproducible from its seed.

With ``delay = D dt``, no jitter and no dropout the followers see the leader exactly ``D``
steps late (the first state until ``D`` steps have passed). The default link is perfect
(``delay = 0``, nothing random): the followers see the current state.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["LeaderLink", "LinkConfig"]

_EPS = 1e-9  # steps: arrival times are compared with this tolerance


def _as_range(name: str, value: Any, hi_max: float) -> tuple[float, float]:
    """A number or a ``(lo, hi)`` pair as a validated range ``0 <= lo <= hi <= hi_max``."""
    if isinstance(value, (bool, str, bytes, Mapping)):
        raise ValueError(f"{name} must be a number or a (lo, hi) pair, got {value!r}")
    if isinstance(value, (int, float, np.floating, np.integer)) or np.ndim(value) == 0:
        try:
            lo = hi = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a number or a (lo, hi) pair, got {value!r}") from None
    else:
        try:
            lo, hi = (float(v) for v in value)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a number or a (lo, hi) pair, got {value!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi)) or not 0.0 <= lo <= hi <= hi_max:
        raise ValueError(f"{name} must lie in [0, {hi_max:g}] with lo <= hi, got {value!r}")
    return lo, hi


def _child(rng: np.random.Generator) -> np.random.Generator:
    """An independent Generator spawned from ``rng``, without drawing from its stream."""
    try:
        return rng.spawn(1)[0]
    except (AttributeError, TypeError):  # no SeedSequence behind it: draw a seed instead
        return np.random.default_rng(int(rng.integers(0, 2**63)))


@dataclass(frozen=True)
class LinkConfig:
    """The leader -> follower link (see the module docstring for the packet model)."""

    delay: Any = 0.0  # s, latency; a number or a (lo, hi) range drawn per episode
    jitter: Any = 0.0  # s, extra latency per packet ~ U[0, jitter]; number or range
    dropout: Any = 0.0  # probability that a packet is lost, < 1; number or range

    def __post_init__(self) -> None:
        for name, hi in (("delay", 60.0), ("jitter", 60.0), ("dropout", 0.99)):
            r = _as_range(name, getattr(self, name), hi)
            object.__setattr__(self, name, r[0] if r[0] == r[1] else r)

    def range(self, name: str) -> tuple[float, float]:
        """``delay``, ``jitter`` or ``dropout`` as a ``(lo, hi)`` range."""
        return _as_range(name, getattr(self, name), np.inf)

    @property
    def perfect(self) -> bool:
        """No delay, jitter or dropout: the followers see the current state."""
        return all(self.range(n)[1] == 0.0 for n in ("delay", "jitter", "dropout"))

    @property
    def random(self) -> bool:
        """Whether an episode draws anything (a range, jitter or dropout)."""
        ranges = [self.range(n) for n in ("delay", "jitter", "dropout")]
        return any(lo != hi for lo, hi in ranges) or ranges[1][1] > 0 or ranges[2][1] > 0

    def max_latency(self) -> float:
        """The longest a packet can take to arrive (s)."""
        return self.range("delay")[1] + self.range("jitter")[1]


class LeaderLink:
    """The link of :class:`LinkConfig` for a batch of episodes, advanced once per env step.

    :meth:`reset` starts episodes with the leader's initial state (packet 0); :meth:`send`
    sends the leader's state of the next step and returns what the followers hold. ``age``
    is how old the held packet is (s); ``delay``, ``jitter``, ``dropout`` the episode's draws.
    """

    def __init__(self, cfg: LinkConfig, dt: float, batch: int, width: int) -> None:
        self.cfg, self.dt, self.B, self.W = cfg, float(dt), int(batch), int(width)
        self.K = int(np.floor(cfg.max_latency() / self.dt + _EPS)) + 2  # packets in flight
        B, K = self.B, self.K
        self.buf = np.zeros((B, K, self.W))
        self.sent = np.full((B, K), -1, dtype=np.int64)
        self.arrive = np.full((B, K), np.inf)  # arrival step (inf: lost or empty)
        self.k = np.zeros(B, dtype=np.int64)
        self.held = np.zeros((B, self.W))
        self.held_sent = np.zeros(B, dtype=np.int64)
        self.delay, self.jitter, self.dropout = np.zeros(B), np.zeros(B), np.zeros(B)
        self.rngs: list[np.random.Generator | None] = [None] * B

    def reset(self, rng: np.random.Generator | None, rows, first: np.ndarray) -> None:
        """Start episodes in ``rows`` (all if None) from the leader states ``first``.

        Each row gets its own Generator, spawned from ``rng`` (which consumes nothing from
        ``rng``'s stream, so the env's other draws are the same with any link).
        """
        rows = np.arange(self.B) if rows is None else np.atleast_1d(np.asarray(rows))
        first = np.asarray(first, dtype=float).reshape(len(rows), self.W)
        cfg = self.cfg
        for j, b in enumerate(rows):
            g = None
            if cfg.random:
                if rng is None:
                    raise ValueError("a random leader link needs a Generator to reset")
                g = _child(rng)
            self.rngs[b] = g
            for name in ("delay", "jitter", "dropout"):
                lo, hi = cfg.range(name)
                value = lo if lo == hi or g is None else float(g.uniform(lo, hi))
                getattr(self, name)[b] = value
            self.buf[b] = 0.0
            self.sent[b] = -1
            self.arrive[b] = np.inf
            self.buf[b, 0] = first[j]
            self.sent[b, 0] = 0
            self.arrive[b, 0] = 0.0  # the initial state is known at once
            self.held[b] = first[j]
            self.held_sent[b] = 0
            self.k[b] = 0

    def send(self, leader: np.ndarray, rows=None) -> np.ndarray:
        """Send the leader's states of the next step (rows ``rows``); return the held views."""
        rows = np.arange(self.B) if rows is None else np.atleast_1d(np.asarray(rows))
        leader = np.asarray(leader, dtype=float).reshape(len(rows), self.W)
        self.k[rows] += 1
        k = self.k[rows]
        slot = k % self.K
        lat = self.delay[rows].copy()
        lost = np.zeros(len(rows), dtype=bool)
        if self.cfg.random:
            u = np.stack([self.rngs[b].random(2) for b in rows])
            lat += self.jitter[rows] * u[:, 0]
            lost = u[:, 1] < self.dropout[rows]
        self.buf[rows, slot] = leader
        self.sent[rows, slot] = k
        self.arrive[rows, slot] = np.where(lost, np.inf, k + lat / self.dt)
        ok = (self.arrive[rows] <= k[:, None] + _EPS) & (
            self.sent[rows] > self.held_sent[rows, None]
        )
        new = ok.any(axis=1)
        pick = np.where(ok, self.sent[rows], -1).argmax(axis=1)
        r_new = rows[new]
        self.held[r_new] = self.buf[r_new, pick[new]]
        self.held_sent[r_new] = self.sent[r_new, pick[new]]
        return self.held[rows].copy()

    @property
    def age(self) -> np.ndarray:
        """How old each row's held packet is (s): (B,)."""
        return (self.k - self.held_sent) * self.dt
