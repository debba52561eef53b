"""The ``>>>`` examples of the public docstrings run and print what they say."""

from __future__ import annotations

import doctest

import pytest

import baselines.policy
import wmrf_env.envs.formation_env


@pytest.mark.parametrize("module", [wmrf_env.envs.formation_env, baselines.policy])
def test_docstring_examples(module):
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0
    assert result.failed == 0
