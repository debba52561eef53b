"""Trained models shipped with the package (small files, in the wheel).

Each model is a folder named after it, laid out as a ``wmrf train`` run: ``config.json``
(the training config: env, residual setup, recipe), ``final/model.zip`` and
``final/obs_stats.npz`` (the final checkpoint and its observation statistics), and
``MODEL_CARD.md`` (env id and version, observation, recipe, training seeds, results).

>>> from training import models
>>> models.available()  # doctest: +SKIP
['residual_leader_v1_s0', 'residual_leader_v1_s1', 'residual_leader_v1_s2']
>>> ctrl = models.load("residual_leader_v1_s0")  # doctest: +SKIP

A shipped name works wherever a run folder does: ``wmrf bench --controllers
reference,residual_leader_v1_s0`` and ``wmrf eval --runs residual_leader_v1_s0``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from training.evaluate import Controller

MODELS_DIR = Path(__file__).resolve().parent


def available() -> list[str]:
    """Names of the shipped models, sorted."""
    return sorted(
        p.name
        for p in MODELS_DIR.iterdir()
        if (p / "config.json").is_file() and (p / "final" / "model.zip").is_file()
    )


def path(name: str) -> Path:
    """The folder of shipped model ``name`` (a ``wmrf train`` run layout)."""
    names = available()
    if name not in names:
        raise ValueError(f"no shipped model {name!r}; available: {names}")
    return MODELS_DIR / name


def load(name: str) -> Controller:
    """Shipped model ``name`` as a :class:`~training.evaluate.Controller` (rl extra)."""
    from training.train import load_controller

    return load_controller(path(name), "final")


__all__ = ["MODELS_DIR", "available", "load", "path"]
