"""PettingZoo module of the formation environment (version 0).

``parallel_env(**kwargs)`` returns a :class:`~wmrf_env.envs.FormationParallelEnv`;
``raw_env`` is its AEC conversion, ``env`` the AEC env with PettingZoo's order-enforcing
wrapper (``parallel_to_aec`` applies it). Keyword arguments are those of
``FormationParallelEnv``.
"""

from __future__ import annotations

from pettingzoo.utils import conversions

from wmrf_env.envs.formation_env import FormationParallelEnv

__all__ = ["env", "parallel_env", "raw_env"]


def parallel_env(**kwargs) -> FormationParallelEnv:
    return FormationParallelEnv(**kwargs)


def raw_env(**kwargs):
    return conversions.parallel_to_aec_wrapper(FormationParallelEnv(**kwargs))


def env(**kwargs):
    return conversions.parallel_to_aec(FormationParallelEnv(**kwargs))
