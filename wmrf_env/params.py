"""Robot parameters (Section 2 and Section 4 of the paper)."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from wmrf_env._validation import check_range


class PlantParams(Protocol):
    """What the physics reads of a plant: :class:`RobotParams`, or per-robot arrays of the same.

    The per-robot arrays are :class:`wmrf_env.robots.base.PlantArrays`.
    """

    @property
    def inertia_diag(self) -> np.ndarray: ...

    @property
    def d(self) -> float | np.ndarray: ...


@dataclass(frozen=True)
class RobotParams:
    """Mechanical parameters of one wheeled mobile robot; defaults are the paper's Section 4.

    ``d`` is the distance from the rear-axle centre to the centroid, the offset of the
    kinematics (2). ``J`` is the rotational inertia about the centroid; the reduced dynamics
    (4)/(22) need ``J > m d^2``.
    """

    m: float = 6.0  # kg
    J: float = 5.0  # kg m^2
    r: float = 0.2  # m, wheel radius
    R: float = 0.25  # m, half the axle length
    d: float = 0.1  # m, rear-axle centre to centroid

    def __post_init__(self) -> None:
        for name, lo, hi in (
            ("m", 1e-2, 1e4),
            ("J", 1e-4, 1e4),
            ("r", 1e-3, 10.0),
            ("R", 1e-3, 10.0),
        ):
            object.__setattr__(self, name, check_range(name, getattr(self, name), lo, hi))
        d = check_range("d", self.d, 0.0, 10.0)
        object.__setattr__(self, "d", d)
        if self.J <= self.m * self.d**2:
            raise ValueError(
                f"J must be > m*d^2 = {self.m * self.d**2:.6g} (allowed range: J > m d^2), "
                f"got J={self.J!r}"
            )

    @functools.cached_property
    def inertia_diag(self) -> np.ndarray:
        """Diagonal of D(q) in eq. (22): ``[m, (J - m d^2)/R]`` (kg, kg m); read-only."""
        D = np.array([self.m, (self.J - self.m * self.d**2) / self.R])
        D.flags.writeable = False
        return D

    def scaled(self, mass_factor: float = 1.0, inertia_factor: float = 1.0) -> RobotParams:
        """A copy with mass and inertia scaled (for model-mismatch studies)."""
        return RobotParams(
            m=self.m * mass_factor, J=self.J * inertia_factor, r=self.r, R=self.R, d=self.d
        )


def wheel_torques_to_inputs(tau_right, tau_left, params: RobotParams) -> np.ndarray:
    """Wheel torques (N m) -> generalised inputs ``u = [u1, u2]`` of eq. (22), in N.

    The paper prints ``u2 = (tau_l - tau_r)/r``, which turns the robot clockwise for an
    anticlockwise-positive heading (correction C6 of docs/paper-reproduction.md). We define
    ``u2 = (tau_r - tau_l)/r`` so that a stronger right wheel (positive ``u2``) turns the robot
    anticlockwise. ``u1 = (tau_r + tau_l)/r``.
    """
    tr = np.asarray(tau_right, dtype=float)
    tl = np.asarray(tau_left, dtype=float)
    return np.stack([(tr + tl) / params.r, (tr - tl) / params.r], axis=-1)


def inputs_to_wheel_torques(u, params: RobotParams) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`wheel_torques_to_inputs`: returns ``(tau_right, tau_left)`` in N m."""
    u = np.asarray(u, dtype=float)
    tr = 0.5 * params.r * (u[..., 0] + u[..., 1])
    tl = 0.5 * params.r * (u[..., 0] - u[..., 1])
    return tr, tl
