"""Non-learning retunes of the reference under an effort constraint.

A grid over the leader MPC's ``Q``, the ATSMC's adaptation gain ``mu`` and its boundary layer
is evaluated on the validation seeds; the retune is the grid point of least mean leader RMSE
whose mean effort is at most ``effort_ratio`` (1.05) times the base's own on the same seeds
(the base is a grid point too, so a retune is never worse than its base on those seeds).
``benchmarks/tune_reference.py`` runs it for the comparators of the residual-RL protocol
and prints the frozen gains.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any, TypedDict

import numpy as np

from training.evaluate import Controller, run_episodes
from wmrf_env.residual import ResidualConfig


class Grid(TypedDict):
    Q: list[tuple[float, float, float]]
    mu: list[tuple[float, float]]
    boundary_layer: list[float]


GRID: Grid = {
    "Q": [(1.0, 1.0, 1.0), (10.0, 10.0, 1.0)],
    "mu": [
        (300.0, 300.0),
        (1000.0, 1000.0),
        (3000.0, 3000.0),
        (10000.0, 10000.0),
        (30000.0, 30000.0),
    ],
    "boundary_layer": [0.05, 0.1],
}

EFFORT_RATIO = 1.05


def _point(base: ResidualConfig, q, mu, phi) -> ResidualConfig:
    return dataclasses.replace(
        base,
        mpc=dataclasses.replace(base.mpc, Q=tuple(q)),
        atsmc=dataclasses.replace(base.atsmc, mu=tuple(mu), boundary_layer=float(phi)),
    )


def retune(
    env_config,
    base: ResidualConfig,
    seeds,
    seconds: float,
    grid: Grid | None = None,
    effort_ratio: float = EFFORT_RATIO,
) -> dict[str, Any]:
    """Evaluate ``base`` and every grid point on ``seeds``; the best admissible point.

    Returns ``{"best", "base", "scores", "effort_limit"}``: each score holds the point's
    ``Q``, ``mu``, ``boundary_layer``, ``val_rmse``, ``val_effort`` and ``admissible``
    (its effort within ``effort_ratio`` of the base's).
    """
    g = grid or GRID

    def score(res: ResidualConfig, **point) -> dict[str, Any]:
        out = run_episodes(Controller("grid", res), env_config, seeds, seconds)
        return {
            **point,
            "val_rmse": float(np.mean(out["rmse"])),
            "val_effort": float(np.mean(out["effort"])),
            "failures": int(np.sum(out["failed"])),
        }

    b = score(
        base,
        Q=tuple(float(q) for q in np.diag(np.asarray(base.mpc.Q, dtype=float))),
        mu=tuple(base.atsmc.mu),
        boundary_layer=base.atsmc.boundary_layer,
    )
    limit = effort_ratio * b["val_effort"]
    scores = [b]
    for q, mu, phi in itertools.product(g["Q"], g["mu"], g["boundary_layer"]):
        scores.append(score(_point(base, q, mu, phi), Q=q, mu=mu, boundary_layer=phi))
    for s in scores:
        s["admissible"] = bool(s["val_effort"] <= limit and s["failures"] <= b["failures"])
    best = min((s for s in scores if s["admissible"]), key=lambda s: s["val_rmse"])
    return {"best": best, "base": b, "scores": scores, "effort_limit": limit}


def retuned_config(base: ResidualConfig, best: dict[str, Any]) -> ResidualConfig:
    """``base`` with the gains of a :func:`retune` result's ``best`` point."""
    return _point(base, best["Q"], best["mu"], best["boundary_layer"])
