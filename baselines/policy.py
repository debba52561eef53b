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

import numpy as np

from baselines.atsmc import ATSMC, ATSMCConfig
from baselines.mpc import MPCConfig
from baselines.reference import ReferenceController
from wmrf_env.config import FormationConfig
from wmrf_env.envs.core import action_scale, agent_names
from wmrf_env.trajectories import ReferenceSample


class ReferencePolicy:
    """MPC (+ ATSMC for torque-mode robots) for every agent of a formation env.

    Parameters
    ----------
    config:
        The env's :class:`~wmrf_env.config.FormationConfig`.
    mpc:
        MPC settings (``T`` is taken from the config). Defaults: the paper's.
    atsmc:
        ATSMC gains for torque-mode robots (``dt`` is taken from ``step_dt``).
    compensation:
        False switches the adaptive law off ("without compensation") for torque-mode robots.
    follower_u_ref:
        Linearisation velocities of the follower MPCs; None: rigid-formation velocities from
        the leader's reference velocity (equal to the paper's ``[1.8, 0.2]``, ``[2.2, 0.2]``).
    """

    def __init__(
        self,
        config: FormationConfig,
        mpc: MPCConfig | None = None,
        atsmc: ATSMCConfig | None = None,
        *,
        compensation: bool = True,
        follower_u_ref=None,
    ) -> None:
        import dataclasses

        self.cfg = cfg = config
        mpc = dataclasses.replace(mpc or MPCConfig(), T=cfg.T)
        dt = cfg.resolved_step_dt
        atsmc = dataclasses.replace(atsmc or ATSMCConfig(), dt=dt)
        if not compensation:
            atsmc = dataclasses.replace(atsmc, adaptation=False)
        self.ctrl = ReferenceController(
            cfg.slots if cfg.n_followers else np.zeros((0, 3)),
            cfg.plant,
            mpc,
            atsmc,
            follower_u_ref=follower_u_ref,
        )
        self.n = cfg.n_followers
        self.agents = agent_names(self.n)
        self.decimation = int(round(cfg.T / dt))
        self.dt = dt
        self.torque = np.array(
            [cfg.leader_action == "torque"] + [cfg.follower_action == "torque"] * self.n
        )
        self.atsmc = ATSMC(cfg.plant.inertia_diag, atsmc)
        self.lscale = action_scale(cfg, cfg.leader_action)
        self.fscale = action_scale(cfg, cfg.follower_action)
        self.reset()

    def reset(self) -> None:
        self.ctrl.reset()
        R = 1 + self.n
        self.k = 0
        self.cmd = np.zeros((R, 2))  # latest MPC commands (physical)
        self.cmd_prev = np.zeros((R, 2))
        self.tstate = self.atsmc.initial_state((R,))
        self.z_d: np.ndarray | None = None

    def _unpack(self, s: np.ndarray):
        n = self.n
        leader = s[0:6]
        followers = s[6 : 6 + 6 * n].reshape(n, 6)
        o = 6 + 6 * n
        ref = ReferenceSample(s[o : o + 3], s[o + 3 : o + 5], np.zeros(2))
        return leader, followers, ref

    def __call__(self, state: np.ndarray) -> dict[str, np.ndarray]:
        """Normalised actions (float64, within [-1, 1] up to the saturation noted in infos)."""
        leader, followers, ref = self._unpack(np.asarray(state, dtype=float))
        robots = np.concatenate([leader[None], followers])
        if self.z_d is None:
            self.z_d = robots[:, [3, 2]].copy()
        j = self.k % self.decimation
        if j == 0:
            self.cmd_prev = self.cmd.copy()
            vd, fc = self.ctrl.plan(leader[:3], leader[4:6], followers[:, :3], ref)
            self.cmd = np.concatenate([vd[None], fc])
        self.k += 1
        out = self.cmd.copy()
        if self.torque.any():
            out = np.where(self.torque[:, None], self._torque(robots, j), out)
        acts = {"leader_0": self.lscale.to_normalized(out[0])}
        for i in range(self.n):
            acts[f"follower_{i}"] = self.fscale.to_normalized(out[1 + i])
        return acts

    def _torque(self, robots: np.ndarray, j: int) -> np.ndarray:
        """ATSMC (26) at step ``dt`` on the MPC command ramped over the period (eq. (20))."""
        T, dt = self.cfg.T, self.dt
        slope = (self.cmd - self.cmd_prev) / T
        tau = j * dt
        vd = self.cmd_prev + slope * tau
        z = robots[:, [3, 2]]
        out, self.tstate = self.atsmc.control(self.tstate, z - self.z_d, robots[:, 4:6] - vd, slope)
        self.z_d = self.z_d + vd * dt + 0.5 * slope * dt * dt
        return out.u

    def act_flat(self, state: np.ndarray) -> np.ndarray:
        """Actions concatenated in agent order (for ``FormationEnv`` / ``LeaderTrackingEnv``)."""
        a = self(state)
        return np.concatenate([a[k] for k in self.agents])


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
        acts = policy(env.full_state())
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
    out = {k: np.asarray(v) for k, v in log.items()}
    out["termination_reason"] = reason
    return out
