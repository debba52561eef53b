"""PettingZoo module of the formation environment, version 0 (kept for reproducibility).

As :mod:`wmrf_env.formation_v1`, except that velocity-tracked robots apply the torque of their
inner loop without the actuator limit ``u_max`` (``limit_tracked_torque=False``, unless a
``config`` is passed). New work should use ``formation_v1``.
"""

from __future__ import annotations

from typing import Any

from wmrf_env.envs.formation_env import FormationParallelEnv, aec_env, v0_defaults

__all__ = ["env", "parallel_env", "raw_env"]


def parallel_env(**kwargs: Any) -> FormationParallelEnv:
    return FormationParallelEnv(**v0_defaults(kwargs))


def raw_env(**kwargs: Any):
    return aec_env(parallel_env(**kwargs), ordered=False)


def env(**kwargs: Any):
    return aec_env(parallel_env(**kwargs))
