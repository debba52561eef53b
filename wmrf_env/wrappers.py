"""Small PettingZoo wrappers for clients with stricter conventions than PettingZoo's own."""

from __future__ import annotations

from typing import Any

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper


def numeric_infos(infos: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """``infos`` without their string entries (``termination_reason``): numbers only."""
    return {
        agent: {k: v for k, v in info.items() if not isinstance(v, (str, np.str_))}
        for agent, info in infos.items()
    }


class NumericInfos(BaseParallelWrapper):
    """A parallel env whose infos hold numbers only.

    For clients that store every info entry as a tensor (TorchRL's ``PettingZooWrapper``).
    The one string entry, ``termination_reason``, is dropped; ``termination_code`` carries
    the same information (``wmrf_env.envs.core.TERMINATION_CODES`` maps it to the reason).
    """

    def reset(self, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options=options)
        return obs, numeric_infos(infos)

    def step(self, actions):
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        return obs, rewards, terms, truncs, numeric_infos(infos)
