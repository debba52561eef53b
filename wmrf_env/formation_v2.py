"""PettingZoo module of the formation environment, version 2.

``parallel_env(**kwargs)`` returns a :class:`~wmrf_env.envs.FormationParallelEnv`;
``raw_env`` is its AEC conversion, ``env`` the AEC env with PettingZoo's order-enforcing
wrapper. Version 2 is version 1 with tight observation bounds
(``observation_bounds="tight"``: angles within +/-pi, previous actions within [-1, 1], the
episode fraction within [0, 1]; :func:`wmrf_env.interface.observation_bounds`); the
dynamics, rewards and time limits are version 1's. See ``CHANGELOG.md``.
"""

from __future__ import annotations

from typing import Any

from wmrf_env.envs.formation_env import FormationParallelEnv, aec_env, v2_defaults

__all__ = ["env", "parallel_env", "raw_env"]


def parallel_env(**kwargs: Any) -> FormationParallelEnv:
    return FormationParallelEnv(**v2_defaults(kwargs))


def raw_env(**kwargs: Any):
    return aec_env(parallel_env(**kwargs), ordered=False)


def env(**kwargs: Any):
    return aec_env(parallel_env(**kwargs))
