"""Pure, batched robot physics: kinematics (2), reduced dynamics (22) and fixed-step integrators.

Every function takes arrays whose last axis is the state or input dimension and any number
of leading (batch) axes, and returns new arrays; nothing here knows about spaces or agents.

State layouts
-------------
pose (3):          ``[x, y, theta]`` — centroid position (m) and heading (rad, unwrapped)
velocity (2):      ``[v, omega]`` (m/s, rad/s)
robot state (6):   ``[x, y, theta, x_v, v, omega]``; ``x_v = int v dt`` is the path length, the
                   first component of ``z = [x_v, theta]`` in eq. (22).
inputs (2):        ``u = [u1, u2]`` of eq. (22) (N), disturbance ``F_bar = [f_v, f_w/R]`` (N).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal, get_args

import numpy as np

from wmrf_env.params import PlantParams

POSE_DIM = 3
STATE_DIM = 6
X, Y, THETA, XV, V, W = range(6)
POSE = slice(X, THETA + 1)  # robot_state[..., POSE] -> [x, y, theta]
VEL = slice(V, W + 1)  # robot_state[..., VEL] -> [v, omega]
Z = [XV, THETA]  # robot_state[..., Z] -> z = [x_v, theta] of eq. (22)
XY = slice(X, Y + 1)  # robot_state[..., XY] -> the position [x, y]

Method = Literal["rk4", "euler"]
INTEGRATORS: tuple[str, ...] = get_args(Method)


def kinematics(pose: np.ndarray, vel: np.ndarray, d: float | np.ndarray) -> np.ndarray:
    """Eq. (2): ``q_dot = S(q) [v, omega]`` for the centroid at offset ``d`` from the axle."""
    th = pose[..., 2]
    v = vel[..., 0]
    w = vel[..., 1]
    c = np.cos(th)
    s = np.sin(th)
    dw = d * w
    xd = v * c - dw * s
    out = np.empty(xd.shape + (3,))
    out[..., 0] = xd
    out[..., 1] = v * s + dw * c
    out[..., 2] = w
    return out


def robot_rhs(
    state: np.ndarray, u: np.ndarray, disturbance: np.ndarray, params: PlantParams
) -> np.ndarray:
    """Time derivative of the torque-level robot state: eq. (2) with eq. (22).

    ``D(q) z_ddot + F_bar = u`` with ``D = diag(m, (J - m d^2)/R)`` and ``z = [x_v, theta]``.
    """
    out = np.empty(np.broadcast_shapes(state.shape, np.shape(u)[:-1] + (STATE_DIM,)))
    out[..., POSE] = kinematics(state[..., POSE], state[..., VEL], params.d)
    out[..., 3] = state[..., 4]
    out[..., VEL] = (u - disturbance) / params.inertia_diag
    return out


def rk4_step(f: Callable[..., np.ndarray], x: np.ndarray, dt: float, *args: Any) -> np.ndarray:
    """One classical Runge-Kutta step of ``x_dot = f(x, *args)`` with ``args`` held."""
    k1 = f(x, *args)
    k2 = f(x + 0.5 * dt * k1, *args)
    k3 = f(x + 0.5 * dt * k2, *args)
    k4 = f(x + dt * k3, *args)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def euler_step(f: Callable[..., np.ndarray], x: np.ndarray, dt: float, *args: Any) -> np.ndarray:
    """One explicit Euler step (first order; the cheap option)."""
    return x + dt * f(x, *args)


_STEPPERS = {"rk4": rk4_step, "euler": euler_step}


def check_method(method: str) -> str:
    if method not in _STEPPERS:
        raise ValueError(f"method must be one of {INTEGRATORS}, got {method!r}")
    return method


def integrate(
    f: Callable[..., np.ndarray],
    x: np.ndarray,
    dt: float,
    *args: Any,
    substeps: int = 1,
    method: Method = "rk4",
) -> np.ndarray:
    """Advance ``x`` by ``dt`` in ``substeps`` fixed steps, ``args`` held (zero-order hold)."""
    step = _STEPPERS[check_method(method)]
    h = dt / substeps
    for _ in range(substeps):
        x = step(f, x, h, *args)
    return x


def _kin_rhs(pose: np.ndarray, vel: np.ndarray, d: float | np.ndarray) -> np.ndarray:
    return kinematics(pose, vel, d)


def step_kinematics(
    pose: np.ndarray,
    vel: np.ndarray,
    dt: float,
    d: float | np.ndarray,
    *,
    substeps: int = 1,
    method: Method = "rk4",
) -> np.ndarray:
    """Velocity-level robot: hold ``[v, omega]`` over ``dt`` and integrate eq. (2)."""
    return integrate(_kin_rhs, pose, dt, vel, d, substeps=substeps, method=method)


def step_robot(
    state: np.ndarray,
    u: np.ndarray,
    disturbance: np.ndarray,
    dt: float,
    params: PlantParams,
    *,
    substeps: int = 1,
    method: Method = "rk4",
) -> np.ndarray:
    """Torque-level robot: hold ``u`` and ``F_bar`` over ``dt`` and integrate (2)+(22).

    With ``u`` and ``F_bar`` held the velocities are linear in time, so RK4's stage velocities
    are known in closed form; ``method="rk4"`` uses that (the same arithmetic as
    :func:`rk4_step` on :func:`robot_rhs`, with fewer array operations).
    """
    if check_method(method) == "euler":
        return integrate(
            robot_rhs, state, dt, u, disturbance, params, substeps=substeps, method=method
        )
    h = dt / substeps
    acc = (u - disturbance) / params.inertia_diag
    d = params.d
    for _ in range(substeps):
        pose = state[..., POSE]
        vel0 = state[..., VEL]
        velm = vel0 + (0.5 * h) * acc
        vel1 = vel0 + h * acc
        k1 = kinematics(pose, vel0, d)
        k2 = kinematics(pose + (0.5 * h) * k1, velm, d)
        k3 = kinematics(pose + (0.5 * h) * k2, velm, d)
        k4 = kinematics(pose + h * k3, vel1, d)
        new = np.empty(k4.shape[:-1] + (STATE_DIM,))
        new[..., POSE] = pose + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        new[..., 3] = state[..., 3] + h * vel0[..., 0] + (0.5 * h * h) * acc[..., 0]
        new[..., VEL] = vel1
        state = new
    return state


def initial_robot_state(pose: np.ndarray, vel: np.ndarray | None = None) -> np.ndarray:
    """Robot state ``[x, y, theta, 0, v, omega]`` from a pose (and velocity, default at rest)."""
    pose = np.asarray(pose, dtype=float)
    vel = np.zeros(pose.shape[:-1] + (2,)) if vel is None else np.asarray(vel, dtype=float)
    xv = np.zeros(pose.shape[:-1] + (1,))
    return np.concatenate([pose, xv, vel], axis=-1)
