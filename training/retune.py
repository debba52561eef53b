"""A small non-learning retune of the reference: grid over Q, mu and the boundary layer."""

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
    "mu": [(300.0, 300.0), (1000.0, 1000.0)],
    "boundary_layer": [0.02, 0.1],
}


def retune(env_config, base: ResidualConfig, seeds, seconds: float) -> dict[str, Any]:
    """Evaluate every grid point on ``seeds``; returns the best overrides and all scores."""
    scores: list[dict[str, Any]] = []
    for q, mu, phi in itertools.product(GRID["Q"], GRID["mu"], GRID["boundary_layer"]):
        res = dataclasses.replace(
            base,
            mpc=dataclasses.replace(base.mpc, Q=q),
            atsmc=dataclasses.replace(base.atsmc, mu=mu, boundary_layer=phi),
        )
        out = run_episodes(Controller("grid", res), env_config, seeds, seconds)
        scores.append(
            {"Q": q, "mu": mu, "boundary_layer": phi, "val_rmse": float(np.mean(out["rmse"]))}
        )
    best = min(scores, key=lambda s: s["val_rmse"])
    return {"best": best, "scores": scores}


def retuned_config(base: ResidualConfig, best: dict[str, Any]) -> ResidualConfig:
    return dataclasses.replace(
        base,
        mpc=dataclasses.replace(base.mpc, Q=tuple(best["Q"])),
        atsmc=dataclasses.replace(
            base.atsmc, mu=tuple(best["mu"]), boundary_layer=best["boundary_layer"]
        ),
    )
