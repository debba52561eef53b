"""The non-learning comparators of the residual-RL protocol, frozen with their gains.

Every comparator is built from a recipe's residual setup (its env's actuator limits, the
ATSMC's anti-windup and boundary layer) by replacing the reference's gains, so a trained
residual and its comparators differ only in what the comparator names:

* ``reference``: the paper's gains (leader MPC without ``d``, ``mu = 300``), no integral
  action;
* ``reference_d``: the same with the ``include_d`` leader MPC;
* ``reference_integral``: the paper's gains plus the integral action on the leader's
  lateral error (``lateral_integral = 2``);
* ``reference_tuned``, ``reference_d_tuned``, ``reference_d_integral_tuned``: the paper
  base, the ``include_d`` base and the ``include_d`` + integral base, each retuned on the
  validation seeds under the effort constraint of :mod:`training.retune` (effort at most
  1.05x the base's); ``benchmarks/tune_reference.py`` prints the grid and the choice
  (``Q = diag(10, 10, 1)``, ``mu = 30000`` for all three);
* ``privileged_d`` (not deployable): ``reference_d_tuned`` whose leader MPC predicts with
  the plant's true ``d`` (randomized per episode; no integral action, which has no model
  error left to remove), a bound on what a velocity-level correction of the model error can
  reach;
* ``privileged_d_disturbance`` (not deployable): ``privileged_d`` plus a feed-forward of the
  true disturbance of the previous step (torque level).

The headroom of a run is measured against the best privileged comparator on the evaluation
seeds.

The residual recipe ``residual_leader_v1.json`` trains on ``reference_d_integral_tuned``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from baselines.mpc import MPCConfig
from wmrf_env.residual import ResidualConfig


@dataclass(frozen=True)
class Comparator:
    """A named reference variant: gains to set on a recipe's residual setup."""

    name: str
    description: str
    include_d: bool = False
    lateral_integral: float = 0.0
    mu: float = 300.0
    Q: tuple[float, float, float] = (1.0, 1.0, 1.0)
    boundary_layer: float | None = None  # None: the recipe's
    privileged: tuple[str, ...] = ()  # "disturbance", "d": true values (not deployable)

    def residual(self, base: ResidualConfig) -> ResidualConfig:
        """The comparator on the residual setup ``base`` (zero residual, torque level)."""
        atsmc: dict[str, Any] = {"mu": (self.mu, self.mu)}
        if self.boundary_layer is not None:
            atsmc["boundary_layer"] = self.boundary_layer
        return dataclasses.replace(
            base,
            alpha=1.0 if "disturbance" in self.privileged else base.alpha,
            level="torque",
            bias_rate=0.0,
            observe_reference=False,
            observe_controller=False,
            mpc=dataclasses.replace(MPCConfig(), include_d=self.include_d, Q=self.Q),
            atsmc=dataclasses.replace(base.atsmc, **atsmc),
            lateral_integral=self.lateral_integral,
        )


_TUNED: dict[str, Any] = {"mu": 30000.0, "Q": (10.0, 10.0, 1.0)}  # tune_reference.py's choices

COMPARATORS: dict[str, Comparator] = {
    c.name: c
    for c in (
        Comparator("reference", "the paper's gains"),
        Comparator("reference_d", "include_d leader MPC", include_d=True),
        Comparator("reference_integral", "integral action, gain 2", lateral_integral=2.0),
        Comparator("reference_tuned", "paper base retuned (effort <= 1.05x)", **_TUNED),
        Comparator(
            "reference_d_tuned",
            "include_d base retuned (effort <= 1.05x)",
            include_d=True,
            **_TUNED,
        ),
        Comparator(
            "reference_d_integral_tuned",
            "include_d + integral base retuned (effort <= 1.05x)",
            include_d=True,
            lateral_integral=2.0,
            **_TUNED,
        ),
        Comparator(
            "privileged_d",
            "reference_d_tuned with the plant's true d in the MPC (not deployable)",
            include_d=True,
            privileged=("d",),
            **_TUNED,
        ),
        Comparator(
            "privileged_d_disturbance",
            "privileged_d + true-disturbance feed-forward (not deployable)",
            include_d=True,
            privileged=("d", "disturbance"),
            **_TUNED,
        ),
    )
}
DEPLOYABLE = tuple(n for n, c in COMPARATORS.items() if not c.privileged)
