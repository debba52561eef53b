"""The paper's composite controller as a reference policy for the formation environments.

The policy is built from the env's *configuration* (never from the env) and acts on the
global state the env exposes (``env.unwrapped.full_state()``, float64; ``state()`` is the
same in float32). It returns normalised actions for every agent:

* velocity-mode robots get the MPC commands (leader: motion MPC (13)/(17); followers:
  formation MPC (14)/(19)); the env's inner velocity loop (the ATSMC) tracks them;
* torque-mode robots get the ATSMC torque (26) computed by the policy once per env step
  (step ``step_dt``, 10 ms by default) from the MPC command ramped over each period T.

The MPCs re-plan every ``T`` and hold their command in between (``T / step_dt`` steps).

>>> from wmrf_env import formation_v0
>>> from baselines.policy import ReferencePolicy, rollout
>>> env = formation_v0.parallel_env(preset="paper")
>>> log = rollout(env, ReferencePolicy(env.config), seed=0)
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Any

import numpy as np

from baselines.mpc import MPCConfig
from baselines.predictor import LeaderPredictor, PredictorConfig, guard_speed
from baselines.reference import RecoveryConfig, ReferenceController
from wmrf_env._validation import check_nonnegative
from wmrf_env.config import FormationConfig
from wmrf_env.dynamics import POSE, THETA, VEL, Z
from wmrf_env.interface import FormationPolicyBase, torque_mask
from wmrf_env.interface import agent_actions as _agent_actions
from wmrf_env.robots.atsmc import ATSMC, ATSMCConfig
from wmrf_env.robots.velocity_loop import ramp

ATSMC_DEFAULT_DT = ATSMCConfig().dt


def _at_period(mpc: MPCConfig, T: float, name: str) -> MPCConfig:
    """``mpc`` re-planning every env period ``T``; a different explicit ``T`` is a warning."""
    if mpc.T != T and mpc.T != MPCConfig().T:
        warnings.warn(
            f"{name}.T={mpc.T!r} is replaced by the env's MPC period T={T!r}",
            UserWarning,
            stacklevel=3,
        )
    return dataclasses.replace(mpc, T=T)


class ReferencePolicy(FormationPolicyBase):
    """MPC (+ ATSMC for torque-mode robots) for every agent of ``batch`` formation envs.

    Parameters
    ----------
    config:
        The env's :class:`~wmrf_env.config.FormationConfig`.
    mpc:
        MPC settings. Defaults: the paper's. The MPCs re-plan every env period ``config.T``,
        which replaces ``mpc.T`` (a warning says so when ``mpc.T`` was set to another value).
    follower_mpc:
        Settings of the followers' formation MPCs; None: ``mpc``.
    atsmc:
        ATSMC gains for torque-mode robots. It acts once per env step, so ``step_dt``
        replaces ``atsmc.dt`` (a warning says so when ``dt`` was set to another value).
    compensation:
        False switches the adaptive law off ("without compensation") for torque-mode robots.
    follower_u_ref:
        Linearisation velocities of the follower MPCs; None: rigid-formation velocities from
        the leader's reference velocity (equal to the paper's ``[1.8, 0.2]``, ``[2.2, 0.2]``).
    lateral_integral:
        Gain ``k_I`` (rad/s per m·s) of a non-learning integral action on the leader's
        body-frame lateral error ``e_lat = -sin(th) e_x + cos(th) e_y`` (``e = q_l - q_r``):
        at every re-plan, ``I += e_lat T`` while ``|e_lat| <= lateral_window`` (conditional
        integration: the transient from a large initial error does not wind it up), and the
        MPC's ``w`` command is lowered by ``k_I I``. It removes the steady lateral offset of
        the point-mass MPC model. 0: off.
    lateral_window:
        m, the band of ``|e_lat|`` inside which the integral action integrates.
    predictor:
        A :class:`~baselines.predictor.PredictorConfig`: the followers' MPCs read the leader
        state they received (``follower_view``) extrapolated to the present by
        :class:`~baselines.predictor.LeaderPredictor`; with ``horizon="age"`` set
        ``leader_age`` (B,) s before each call. None: they read it as received.
    recovery:
        A :class:`~baselines.reference.RecoveryConfig`: followers far from their slots (as
        they see the leader, after the predictor) track them by Kanayama's law instead of
        their MPC. None: always the MPC (the paper's controller).
    batch:
        Number of envs acted for at once (states of shape ``(batch, S)``); with ``batch=1``
        an unbatched state ``(S,)`` gives unbatched actions.
    """

    def __init__(
        self,
        config: FormationConfig,
        mpc: MPCConfig | None = None,
        atsmc: ATSMCConfig | None = None,
        *,
        compensation: bool = True,
        follower_u_ref=None,
        batch: int = 1,
        follower_mpc: MPCConfig | None = None,
        lateral_integral: float = 0.0,
        lateral_window: float = 0.1,
        predictor: PredictorConfig | None = None,
        recovery: RecoveryConfig | None = None,
    ) -> None:
        self.cfg = cfg = config
        self.lateral_integral = check_nonnegative("lateral_integral", lateral_integral)
        self.lateral_window = check_nonnegative("lateral_window", lateral_window)
        dt = cfg.resolved_step_dt
        mpc = _at_period(mpc or MPCConfig(), cfg.T, "mpc")
        if follower_mpc is not None:
            follower_mpc = _at_period(follower_mpc, cfg.T, "follower_mpc")
        atsmc = atsmc or ATSMCConfig()
        if atsmc.dt not in (ATSMC_DEFAULT_DT, dt):
            warnings.warn(
                f"atsmc.dt={atsmc.dt!r} is replaced by the env step step_dt={dt!r}: the policy's "
                "ATSMC acts once per env step",
                UserWarning,
                stacklevel=2,
            )
        atsmc = dataclasses.replace(atsmc, dt=dt)
        if not compensation:
            atsmc = dataclasses.replace(atsmc, adaptation=False)
        self.ctrl = ReferenceController(
            cfg.slots if cfg.n_followers else np.zeros((0, 3)),
            cfg.plant,
            mpc,
            atsmc,
            follower_mpc=follower_mpc,
            follower_u_ref=follower_u_ref,
            batch=batch,
            recovery=recovery,
        )
        self._bind(cfg, batch)
        #: (B,) the leader MPC's ``d`` (``include_d``) per env; None: the model's. Setting it
        #: to the plant's true ``d`` gives a privileged, non-deployable bound.
        self.leader_d: np.ndarray | None = None
        if predictor is not None and not isinstance(predictor, PredictorConfig):
            raise TypeError(f"predictor must be a PredictorConfig or None, got {predictor!r}")
        self.predictor = (
            None if predictor is None else LeaderPredictor(predictor, dt, batch, cfg.plant.d)
        )
        #: (B,) s, the age of the leader state the followers hold (for horizon="age"); set
        #: it before each call (``env.link_age()``); a full ``reset()`` clears it
        self.leader_age: np.ndarray | None = None
        if predictor is not None and predictor.guard > 0 and torque_mask(cfg)[1:].any():
            raise ValueError(
                "predictor.guard caps velocity commands: it needs velocity-commanded followers, "
                f"got follower_action={cfg.follower_action!r}"
            )
        self.decimation = int(round(cfg.T / dt))
        self.atsmc = ATSMC(cfg.plant.inertia_diag, atsmc)
        self.reset()

    def reset(self, envs=None) -> None:
        """Start new episodes: all envs, or those in ``envs``."""
        B, R = self.batch, 1 + self.n
        if envs is None:
            self.ctrl.reset()
            self.k = np.zeros(B, dtype=np.int64)
            self.cmd = np.zeros((B, R, 2))  # latest MPC commands (physical)
            self.cmd_prev = np.zeros((B, R, 2))
            self.tstate = self.atsmc.initial_state((B, R))
            self.z_d = np.full((B, R, 2), np.nan)
            self.lateral_sum = np.zeros(B)  # I of the integral action (m s)
            self.velocity_offset = np.zeros((B, R, 2))  # added to torque robots' v^d
            self.s = np.zeros((B, R, 2))  # the ATSMC's latest sliding variable
            self.vd = np.zeros((B, R, 2))  # the latest (ramped, offset) velocity command
            if self.predictor is not None:
                self.predictor.reset()
            self.leader_age = None
            return
        envs = np.atleast_1d(np.asarray(envs))
        self.ctrl.reset_rows(envs)
        self.k[envs] = 0
        self.cmd[envs] = 0.0
        self.cmd_prev[envs] = 0.0
        self.tstate.E[envs] = 0.0
        self.tstate.F_hat[envs] = 0.0
        self.z_d[envs] = np.nan
        self.lateral_sum[envs] = 0.0
        self.velocity_offset[envs] = 0.0
        self.s[envs] = 0.0
        self.vd[envs] = 0.0
        if self.predictor is not None:
            self.predictor.reset(envs)

    def physical(self, state: np.ndarray, follower_view: np.ndarray | None = None) -> np.ndarray:
        """Physical commands ``(B, 1 + n, 2)``: ``[v, w]`` or ``[u1, u2]`` per robot.

        ``follower_view`` (same layout as ``state``) is the state as the followers' MPCs
        receive it; only its leader part is read (e.g. a delayed leader, see
        :mod:`wmrf_env.bench`). By default the followers see ``state``.
        """
        s = np.asarray(state, dtype=float).reshape(self.batch, -1)
        leader, followers, ref = self.layout.split(s)
        seen = None
        fl = None
        if follower_view is not None or self.predictor is not None:
            fv = s if follower_view is None else follower_view
            fl = np.asarray(fv, dtype=float).reshape(self.batch, -1)[:, self.layout.leader]
            if self.predictor is not None:  # every step: it keeps the received history
                fl = self.predictor(fl, self.leader_age)
            seen = (fl[:, POSE], fl[:, VEL])
        robots = np.concatenate([leader[:, None], followers], axis=1)
        fresh = np.isnan(self.z_d[:, 0, 0])
        if fresh.any():
            self.z_d[fresh] = robots[fresh][..., Z]
        j = self.k % self.decimation
        due = j == 0
        every = bool(due.all())
        if every or due.any():
            if every:
                self.cmd_prev[...] = self.cmd
            else:
                self.cmd_prev[due] = self.cmd[due]
            vd, fc = self.ctrl.plan(
                leader[:, POSE],
                leader[:, VEL],
                followers[..., POSE],
                ref,
                active=None if every else due,
                leader_seen=seen,
                leader_d=self.leader_d,
            )
            if self.lateral_integral:
                vd = self._integral_action(vd, leader, ref.pose, due)
            if every:
                self.cmd[:, 0], self.cmd[:, 1:] = vd, fc
            else:
                self.cmd[due] = np.concatenate([vd[:, None], fc], axis=1)[due]
        self.k += 1
        out = self.cmd.copy()
        pc = None if self.predictor is None else self.predictor.cfg
        if pc is not None and pc.guard > 0 and fl is not None and self.n:
            vel_mode = ~self.torque[1:]
            capped = guard_speed(out[:, 1:], followers, fl, pc.guard, pc.guard_gain)
            out[:, 1:] = np.where(vel_mode[None, :, None], capped, out[:, 1:])
        if self.torque.any():
            out = np.where(self.torque[None, :, None], self._torque(robots, j), out)
        return out

    def _integral_action(self, vd, leader, ref_pose, due) -> np.ndarray:
        """The leader's command with the integral action on its lateral error (see above)."""
        e = leader[:, POSE] - ref_pose
        th = leader[:, THETA]
        e_lat = -np.sin(th) * e[:, 0] + np.cos(th) * e[:, 1]
        on = due & (np.abs(e_lat) <= self.lateral_window)
        self.lateral_sum[on] += e_lat[on] * self.cfg.T
        out = np.array(vd, dtype=float)
        out[:, 1] -= self.lateral_integral * self.lateral_sum
        return out

    def _torque(self, robots: np.ndarray, j: np.ndarray) -> np.ndarray:
        """ATSMC (26) at step ``dt`` on the MPC command ramped over the period (eq. (20)).

        ``velocity_offset`` (physical, per robot) is added to the ramped command: the
        velocity-level channel of a residual (:mod:`wmrf_env.residual`) enters here, before
        the ATSMC. Zero by default.
        """
        T, dt = self.cfg.T, self.dt
        slope, vd = ramp(self.cmd_prev, self.cmd, T, (j * dt)[:, None, None])  # eq. (20)
        vd = vd + self.velocity_offset
        z = robots[..., Z]
        out, self.tstate = self.atsmc.control(
            self.tstate, z - self.z_d, robots[..., VEL] - vd, slope
        )
        self.z_d = self.z_d + vd * dt + 0.5 * slope * dt * dt
        self.s, self.vd = out.s, vd
        return out.u


def agent_actions(policy, out: np.ndarray, unbatched: bool = False) -> dict[str, np.ndarray]:
    """Physical commands ``(B, 1 + n, 2)`` of ``policy`` as normalised actions per agent.

    The scaling is the policy's ``lscale`` / ``fscale``; ``unbatched`` drops the batch axis of
    B = 1.
    """
    return _agent_actions(policy.lscale, policy.fscale, out, unbatched)


def rollout(env, policy: ReferencePolicy, seed: int | None = None, max_steps: int | None = None):
    """Run ``policy`` in a PettingZoo formation env; returns per-step arrays.

    Keys: ``t``, ``leader`` (K+1, 6), ``followers`` (K+1, n, 6), ``tracking_error`` (K, 3),
    ``formation_error`` (K, n, 3), ``disturbance`` (K, 2), ``applied_input`` (K, 2),
    ``rewards`` (K, 1+n), ``termination_reason``.
    """
    env.reset(seed=seed)
    policy.reset()
    task = env.unwrapped.task if hasattr(env, "unwrapped") else env.task
    log: dict[str, list] = {
        k: []
        for k in (
            "t",
            "leader",
            "followers",
            "tracking_error",
            "formation_error",
            "disturbance",
            "applied_input",
            "rewards",
        )
    }
    log["leader"].append(task.engine.leader[0].copy())
    log["followers"].append(task.engine.followers[0].copy())
    reason = ""
    k = 0
    while env.agents and (max_steps is None or k < max_steps):
        policy.leader_age = env.link_age()
        acts = policy(env.full_state(), env.follower_view())
        _, rew, _, _, infos = env.step(acts)
        li = infos["leader_0"]
        log["t"].append(li["t"])
        log["leader"].append(task.engine.leader[0].copy())
        log["followers"].append(task.engine.followers[0].copy())
        log["tracking_error"].append(li["tracking_error"])
        log["formation_error"].append(
            np.array([infos[a]["formation_error"] for a in policy.agents[1:]]).reshape(-1, 3)
        )
        log["disturbance"].append(li["disturbance"])
        log["applied_input"].append(li["applied_input"])
        log["rewards"].append([rew[a] for a in policy.agents])
        reason = li.get("termination_reason", reason)
        k += 1
    out: dict[str, Any] = {k: np.asarray(v) for k, v in log.items()}
    out["termination_reason"] = reason
    return out
