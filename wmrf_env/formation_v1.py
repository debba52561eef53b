"""PettingZoo module of the formation environment, version 1.

``parallel_env(**kwargs)`` returns a :class:`~wmrf_env.envs.FormationParallelEnv`;
``raw_env`` is its AEC conversion, ``env`` the AEC env with PettingZoo's order-enforcing
wrapper. Version 1: velocity-tracked robots apply at most ``u_max`` (version 0 let their inner
loop's torque exceed it); see ``CHANGELOG.md``.
"""

from __future__ import annotations

from typing import Any

from wmrf_env.envs.formation_env import FormationParallelEnv, aec_env

__all__ = ["env", "parallel_env", "raw_env"]


def parallel_env(**kwargs: Any) -> FormationParallelEnv:
    return FormationParallelEnv(**kwargs)


def raw_env(**kwargs: Any):
    return aec_env(parallel_env(**kwargs), ordered=False)


def env(**kwargs: Any):
    return aec_env(parallel_env(**kwargs))
