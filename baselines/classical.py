"""A classical baseline: kinematic tracking laws with PI velocity loops (no MPC, no SMC).

Outer loop, every env step: Kanayama's kinematic tracking law (Kanayama et al., "A stable
tracking control method for an autonomous mobile robot", ICRA 1990). With the pose error in
the robot frame ``e = [e1, e2, e3]``, ``[e1, e2] = R(theta)^T (p_r - p)``,
``e3 = wrap(theta_r - theta)``::

    v_c = v_r cos(e3) + k1 e1
    w_c = w_r + v_r (k2 e2 + k3 sin(e3))

The leader tracks the reference trajectory. Each follower tracks its slot as a point of the
leader's rigid body: the desired pose is eq. (5) at ``X^d`` from the leader's pose, and the
desired velocity is the rigid-formation velocity
(:func:`baselines.mpc.rigid_follower_velocity`) from the leader's measured velocity.

Inner loop (torque-mode robots), every env step: a PI law per channel on the velocity error
with the model's inertia ``D`` (eq. (22)) as gain scale::

    u = D (kp (v_c - v) + ki int (v_c - v) dt)

(no feed-forward of the commanded acceleration: differencing commands computed from noisy
measurements amplifies the noise by ``1 / dt``)
with conditional-integration anti-windup (the integral is frozen while the command is
saturated at ``u_max`` and the error pushes further into saturation). Velocity-mode robots get
``[v_c, w_c]`` directly (the env's own inner loop tracks it).

The laws neglect the centroid offset ``d`` (they treat the robot as a unicycle at its
centroid); with the default ``d = 0.1`` m this leaves a small steady offset on curved paths.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from baselines.mpc import rigid_follower_velocity
from wmrf_env._validation import check_nonnegative, check_positive
from wmrf_env.config import FormationConfig
from wmrf_env.dynamics import POSE, VEL
from wmrf_env.formation import formation_to_pose, wrap_angle
from wmrf_env.interface import FormationPolicyBase


@dataclass(frozen=True)
class ClassicalConfig:
    """Gains of the kinematic law and the PI velocity loops."""

    k1: float = 2.0  # 1/s, along-track gain
    k2: float = 1.0  # 1/m^2, cross-track gain (times v_r)
    k3: float = 2.0  # 1/m, heading gain (times v_r)
    kp: tuple[float, float] = (20.0, 20.0)  # 1/s, PI proportional gain per channel
    ki: tuple[float, float] = (100.0, 100.0)  # 1/s^2, PI integral gain per channel

    def __post_init__(self) -> None:
        for name in ("k1", "k2", "k3"):
            check_nonnegative(name, getattr(self, name))
        for name in ("kp", "ki"):
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 2:
                raise ValueError(f"{name} must have 2 entries, got {getattr(self, name)!r}")
            for i, x in enumerate(v):
                check_nonnegative(f"{name}[{i}]", x)
            object.__setattr__(self, name, v)
        check_positive("kp[0] + kp[1]", self.kp[0] + self.kp[1])


def kanayama(pose, ref_pose, ref_vel, cfg: ClassicalConfig) -> np.ndarray:
    """Kanayama's law, batched: ``[v_c, w_c]`` (..., 2) from poses (..., 3) and ``ref_vel``."""
    dx = ref_pose[..., 0] - pose[..., 0]
    dy = ref_pose[..., 1] - pose[..., 1]
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    e1 = c * dx + s * dy
    e2 = -s * dx + c * dy
    e3 = wrap_angle(ref_pose[..., 2] - pose[..., 2])
    vr, wr = ref_vel[..., 0], ref_vel[..., 1]
    v = vr * np.cos(e3) + cfg.k1 * e1
    w = wr + vr * (cfg.k2 * e2 + cfg.k3 * np.sin(e3))
    return np.stack([v, w], axis=-1)


class ClassicalPolicy(FormationPolicyBase):
    """Kinematic tracking + PI velocity loops for ``batch`` formation envs.

    Same calling convention as :class:`baselines.policy.ReferencePolicy`: it reads the global
    state (``full_state()``) and returns normalised actions per agent; ``physical`` returns
    physical commands ``(B, 1 + n, 2)``.
    """

    def __init__(
        self, config: FormationConfig, gains: ClassicalConfig | None = None, *, batch: int = 1
    ) -> None:
        self._bind(cfg := config, batch)
        self.gains = gains or ClassicalConfig()
        self.slots = cfg.slots
        self.D = np.asarray(cfg.plant.inertia_diag, dtype=float)
        self.d = float(cfg.plant.d)
        self.u_max = np.asarray(cfg.u_max, dtype=float)
        self.reset()

    def reset(self, envs=None) -> None:
        B, R = self.batch, 1 + self.n
        if envs is None:
            self.integral = np.zeros((B, R, 2))
            return
        envs = np.atleast_1d(np.asarray(envs))
        self.integral[envs] = 0.0

    def velocity_commands(self, s: np.ndarray, follower_view: np.ndarray | None) -> np.ndarray:
        """Kinematic-law commands ``[v_c, w_c]`` (B, 1 + n, 2)."""
        n, B = self.n, self.batch
        leader, followers, ref = self.layout.split(s)
        out = np.empty((B, 1 + n, 2))
        out[:, 0] = kanayama(leader[:, POSE], ref.pose, ref.vel, self.gains)
        if n:
            seen = leader if follower_view is None else follower_view[:, self.layout.leader]
            # desired follower pose: eq. (5) at X^d from the leader pose the followers see
            want = formation_to_pose(seen[:, None, POSE], self.slots, self.d)
            vel = rigid_follower_velocity(self.slots[None], seen[:, None, VEL])
            out[:, 1:] = kanayama(followers[..., POSE], want, vel, self.gains)
        return out

    def physical(self, state: np.ndarray, follower_view: np.ndarray | None = None) -> np.ndarray:
        s = np.asarray(state, dtype=float).reshape(self.batch, -1)
        fv = None if follower_view is None else np.asarray(follower_view).reshape(self.batch, -1)
        vc = self.velocity_commands(s, fv)
        if not self.torque.any():
            return vc
        leader, followers, _ = self.layout.split(s)
        vel = np.concatenate([leader[:, None, VEL], followers[..., VEL]], 1)
        g = self.gains
        err = vc - vel
        kp, ki = np.asarray(g.kp), np.asarray(g.ki)
        u_raw = self.D * (kp * err + ki * (self.integral + err * self.dt))
        u = np.clip(u_raw, -self.u_max, self.u_max)
        # conditional integration: freeze while saturated and the error pushes outward
        windup = (u_raw != u) & (np.sign(err) == np.sign(u_raw))
        self.integral = np.where(windup, self.integral, self.integral + err * self.dt)
        return np.where(self.torque[None, :, None], u, vc)
