"""The robot-model interface the engine calls, and what every model shares.

A robot model turns a physical command held over one env step into the robot's new state:
``model.step(robot, aux, command, StepContext(t, dt, plant, disturbance)) -> RobotStep``.
``robot`` is the robot state ``[x, y, theta, x_v, v, omega]`` (last axis, any batch shape),
``aux`` the model's own carried state (a NamedTuple of arrays with the same batch shape,
e.g. the inner loop's integrators), ``plant`` the true mechanical parameters (a
:class:`~wmrf_env.params.RobotParams`, or :class:`PlantArrays` per robot when they are
randomized), and ``disturbance`` the wheel-ground friction model. Each model owns its action
scale (normalised action <-> physical command) and its actuator limit.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any, ClassVar, Literal, NamedTuple

import numpy as np

from wmrf_env.disturbances import Disturbance
from wmrf_env.params import RobotParams
from wmrf_env.robots.atsmc import ATSMCConfig

Command = Literal["velocity", "torque"]


class ActionScale:
    """Affine map between normalised actions in [-1, 1] and physical commands."""

    def __init__(self, lo: Any, hi: Any) -> None:
        self.lo = np.asarray(lo, dtype=float)
        self.hi = np.asarray(hi, dtype=float)
        self.center = 0.5 * (self.lo + self.hi)
        self.half = 0.5 * (self.hi - self.lo)

    def to_physical(self, a: np.ndarray) -> np.ndarray:
        return self.center + self.half * a

    def to_normalized(self, cmd: np.ndarray) -> np.ndarray:
        return (np.asarray(cmd, dtype=float) - self.center) / self.half


class PlantArrays(NamedTuple):
    """Per-robot plant parameters as arrays (duck-types :class:`RobotParams` for the physics)."""

    inertia_diag: np.ndarray  # (..., 2)
    d: np.ndarray  # (...,)


Plant = PlantArrays | RobotParams


def plant_row(plant: Plant, i: int) -> Plant:
    """Row ``i`` of per-robot plant arrays (shared parameters are returned as they are)."""
    if isinstance(plant, RobotParams):
        return plant
    return PlantArrays(plant.inertia_diag[i], plant.d[i])


@dataclass(frozen=True)
class RobotSettings:
    """What a robot model is built from (all from the env config)."""

    v_range: tuple[float, float]  # m/s, velocity command range
    w_range: tuple[float, float]  # rad/s
    u_max: tuple[float, float]  # N, torque command range +/-u_max
    nominal: RobotParams  # the inner loop's model of the plant
    loop: ATSMCConfig  # the velocity loop's gains, dt = inner step
    physics_substeps: int = 1  # RK4 substeps per torque-mode step
    limit_tracked_torque: bool = True  # a velocity-tracked robot applies at most u_max
    kinematic_substeps: int = 10  # RK4 substeps per kinematic step


class NoAux(NamedTuple):
    """The carried state of a model that carries none."""


class StepContext(NamedTuple):
    """What a model needs besides its own state and command for one step."""

    t: np.ndarray  # s, time at the step start (batch shape of the robots)
    dt: float  # s, the env step
    plant: Plant  # true mechanical parameters
    disturbance: Disturbance  # F_bar(t, vel)
    torque_offset: np.ndarray | None = None  # N, added to the torque of a torque-input model


class RobotStep(NamedTuple):
    robot: np.ndarray  # (..., 6) new robot state
    aux: tuple  # the model's carried state after the step
    u: np.ndarray  # (..., 2) N, applied generalised input averaged over the step (0: none)
    F: np.ndarray  # (..., 2) N, true disturbance F_bar averaged over the step


class RobotModel(abc.ABC):
    """One kind of robot as the engine sees it (see the module docstring)."""

    name: ClassVar[str]
    command: ClassVar[Command]  # what its physical command is: [v, w] or [u1, u2]
    force_input: ClassVar[bool]  # has a torque input (so friction can act on it)
    inner_loop: ClassVar[bool]  # runs an inner loop at the config's inner_dt

    def __init__(self, settings: RobotSettings) -> None:
        self.settings = settings

    @property
    @abc.abstractmethod
    def scale(self) -> ActionScale:
        """Normalised action in [-1, 1] <-> physical command."""

    def initial_aux(self, robot: np.ndarray) -> tuple:
        """The carried state at the start of an episode, for robots ``robot`` (..., 6)."""
        return NoAux()

    def reset_aux(self, aux: tuple, robot: np.ndarray, idx: Any) -> None:
        """Reset rows ``idx`` of ``aux`` in place for new episodes starting at ``robot[idx]``."""
        return None  # nothing carried by default

    def disturbance_estimate(self, aux: tuple, batch_shape: tuple[int, ...]) -> np.ndarray:
        """The model's own estimate of ``F_bar`` (N); zeros for a model without one."""
        return np.zeros(batch_shape + (2,))

    @abc.abstractmethod
    def step(
        self, robot: np.ndarray, aux: tuple, command: np.ndarray, ctx: StepContext
    ) -> RobotStep:
        """Advance by ``ctx.dt`` with ``command`` held.

        ``ctx.torque_offset`` (N, same shape as the command) is added to the torque of a model
        with a torque input; others refuse it.
        """
