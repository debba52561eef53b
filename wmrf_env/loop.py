"""The closed-loop driver of batched evaluation: one episode per env, run to its end.

:func:`run_batch` steps a batched env (any object with Gymnasium's vector ``step``) with the
actions of a controller until every episode has ended, and keeps the book: which episodes
are still running, which failed and why, how long each lasted. What is recorded along the
way is the caller's (``on_step``). ``wmrf bench`` and ``wmrf eval`` both run through it.
(``wmrf paper``'s closed loop, :func:`baselines.scenario.simulate`, is kept apart on
purpose: it is the independent integration the envs are tested against.)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

NON_FINITE_ACTION = "controller returned non-finite actions"


@dataclass
class EpisodeBook:
    """Per-episode status of a batch (B,)."""

    alive: np.ndarray  # bool: still running
    failed: np.ndarray  # bool: ended by a termination or a non-finite action
    length: np.ndarray  # int: steps taken while running
    reasons: list[str] = field(default_factory=list)  # why each failed ("" if it did not)


def _reason(info: dict[str, Any], i: int) -> str:
    """The termination reason of env ``i`` (from ``final_info`` under same-step autoreset)."""
    if "final_info" in info and info["_final_info"][i]:
        r = info["final_info"][i].get("termination_reason", "")
    else:
        r = info["termination_reason"][i] if "termination_reason" in info else ""
    return str(r) or "terminated"


def run_batch(
    step: Callable[[np.ndarray], tuple],
    act: Callable[[int, Any], np.ndarray],
    obs: Any,
    batch: int,
    max_steps: int,
    on_step: Callable[[int, dict, np.ndarray], None] | None = None,
) -> EpisodeBook:
    """Run ``batch`` episodes to their ends (or ``max_steps``).

    At step ``k``: ``a = act(k, obs)`` (B, A); a row with a non-finite action fails its
    episode and is replaced by zeros; then ``obs, r, term, trunc, info = step(a)`` and
    ``on_step(k, info, alive)`` with ``alive`` the episodes running *during* that step.
    A terminated episode has failed; a truncated one ended normally. Episodes that ended are
    not counted again (the env may autoreset them).
    """
    book = EpisodeBook(
        alive=np.ones(batch, dtype=bool),
        failed=np.zeros(batch, dtype=bool),
        length=np.zeros(batch, dtype=np.int64),
        reasons=[""] * batch,
    )
    for k in range(max_steps):
        a = np.array(act(k, obs), dtype=float).reshape(batch, -1)
        finite = np.isfinite(a).all(axis=1)
        bad = book.alive & ~finite
        for i in np.flatnonzero(bad):
            book.reasons[i] = NON_FINITE_ACTION
        book.failed |= bad
        book.alive &= ~bad
        a[~finite] = 0.0
        obs, _, term, trunc, info = step(a)
        if on_step is not None:
            on_step(k, info, book.alive.copy())
        book.length[book.alive] = k + 1
        newly = book.alive & term
        for i in np.flatnonzero(newly):
            book.reasons[i] = _reason(info, int(i))
        book.failed |= newly
        book.alive &= ~(term | trunc)
        if not book.alive.any():
            break
    return book
