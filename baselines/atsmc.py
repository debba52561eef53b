"""Deprecated location of the ATSMC: it lives on the robot-model floor now.

``from baselines.atsmc import ATSMC`` keeps working with a ``DeprecationWarning``; import from
:mod:`wmrf_env.robots.atsmc` instead.
"""

from __future__ import annotations

import warnings
from typing import Any

from wmrf_env.robots import atsmc as _atsmc

_MOVED = ("ANTI_WINDUP", "ATSMC", "ATSMCConfig", "ATSMCOutput", "ATSMCState", "sig")


def __getattr__(name: str) -> Any:
    if name in _MOVED:
        warnings.warn(
            f"baselines.atsmc.{name} moved to wmrf_env.robots.atsmc.{name}",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(_atsmc, name)
    raise AttributeError(f"module 'baselines.atsmc' has no attribute {name!r}")
