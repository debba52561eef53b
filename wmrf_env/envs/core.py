"""Shared, batched action/observation/reward logic of the formation environments.

The API classes (PettingZoo ``ParallelEnv``, Gymnasium ``Env``) hold a :class:`FormationTask`
with B = 1; the batched vector env uses the same class with B > 1.
"""

from __future__ import annotations

import numpy as np

import wmrf_env._compiled as _compiled
from wmrf_env.comm import LeaderLink
from wmrf_env.config import FormationConfig
from wmrf_env.dynamics import POSE, VEL
from wmrf_env.engine import FormationEngine, RowGenerators
from wmrf_env.envs import _kernels as _envk
from wmrf_env.formation import formation_error, formation_to_pose, poses_to_formation
from wmrf_env.interface import (
    FOLLOWER_OBS,
    LEADER_OBS,
    OBS_LIMIT,
    StateLayout,
    action_scale,
    agent_names,
    follower_observations,
    observation_bounds,
)

__all__ = ["FOLLOWER_OBS", "LEADER_OBS", "OBS_LIMIT", "FormationTask", "check_action"]


def check_action(name: str, a, shape: tuple[int, ...]) -> np.ndarray:
    """Validate one action: shape, real dtype, finite; values outside [-1, 1] are clipped."""
    arr = np.asarray(a)
    if arr.dtype.kind not in "fiu" or arr.dtype == np.bool_:
        raise ValueError(f"action for {name} must be a real array, got dtype {arr.dtype}")
    if arr.shape != shape:
        raise ValueError(f"action for {name} must have shape {shape}, got {arr.shape}")
    arr = arr.astype(np.float64, copy=False) if arr.dtype != np.float64 else arr
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"action for {name} must be finite, got {arr.tolist()}")
    return arr


#: ``infos[agent]["termination_code"]``: why an episode terminated (0: it did not)
TERMINATION_CODES = {"": 0, "leader_diverged": 1, "formation_lost": 2, "non_finite_state": 3}
_REASONS = np.array(sorted(TERMINATION_CODES, key=TERMINATION_CODES.__getitem__), dtype=object)


class FormationTask:
    """Engine + action scaling + observations + rewards + termination, batched over B envs."""

    def __init__(self, config: FormationConfig, batch: int = 1) -> None:
        self.cfg = cfg = config
        self.engine = FormationEngine(cfg, batch)
        self.B, self.n = batch, cfg.n_followers
        self.agents = agent_names(self.n)
        self.lscale = action_scale(cfg, "leader")
        self.fscale = action_scale(cfg, "follower")
        self.prev_action = np.zeros((batch, 1 + self.n, 2))
        self.steps = np.zeros(batch, dtype=np.int64)
        self.clipped = np.zeros((batch, 1 + self.n), dtype=bool)
        self.obs_dims = (len(LEADER_OBS), len(FOLLOWER_OBS))
        # the spaces' bounds (float32), as float64 for clipping before the cast
        self.obs_bounds = {r: observation_bounds(cfg, r) for r in ("leader", "follower")}
        self._clip = {r: tuple(b.astype(np.float64) for b in v) for r, v in self.obs_bounds.items()}
        self.layout = StateLayout(self.n)
        self.state_dim = self.layout.dim
        self.max_steps = cfg.max_steps  # truncation; a time-limit wrapper may lower it
        # the followers' copy of the leader (None: a perfect link, they see the true leader)
        self.link = (
            None
            if cfg.leader_link.perfect or not self.n
            else LeaderLink(cfg.leader_link, self.engine.dt, batch, self.engine.leader.shape[1])
        )
        lo, hi = cfg.rho_limits
        self._outcome_pars = np.array(
            [self.engine.dt, cfg.reward_theta_weight, cfg.reward_effort_weight,
             cfg.max_tracking_error, lo, hi]
        )  # fmt: skip

    # -- reset / step ----------------------------------------------------------------------
    def reset(self, rng: np.random.Generator, idx=None) -> None:
        self.engine.reset(rng, idx)
        sel = slice(None) if idx is None else idx
        if self.link is not None:
            self.link.reset(rng, idx, self.engine.leader[sel])
        self.prev_action[sel] = 0.0
        self.steps[sel] = 0
        self.clipped[sel] = False

    def reset_rows(self, rngs: list[np.random.Generator], rows) -> None:
        """``reset(rngs[k], [rows[k]])`` for every k, batched.

        Each env draws from its own Generator the numbers a reset of it alone draws (see
        :class:`~wmrf_env.engine.RowGenerators`); the array work is done once.
        """
        rows = np.asarray(rows)
        if len(rows) != len(rngs):
            raise ValueError(f"reset_rows needs one Generator per row: {len(rngs)} for {len(rows)}")
        if len(rows) == 1:
            self.reset(rngs[0], rows)
            return
        self.engine.reset(RowGenerators(rngs), rows)
        if self.link is not None:
            for g, r in zip(rngs, rows):
                self.link.reset(g, [r], self.engine.leader[[r]])
        self.prev_action[rows] = 0.0
        self.steps[rows] = 0
        self.clipped[rows] = False

    def step(self, actions: np.ndarray):
        """Step with the normalised ``actions`` (B, 1+n, 2).

        Returns ``(rewards (B, 1+n), terminated (B,), truncated (B,), reasons list[str])``.
        """
        B, n = self.B, self.n
        kernels = _compiled.ENABLED
        actions = np.ascontiguousarray(actions, dtype=float)
        if kernels:  # the numpy lines below, compiled (envs/_kernels.py)
            a, clipped = np.empty((B, 1 + n, 2)), np.empty((B, 1 + n), dtype=bool)
            lcmd, fcmd = np.empty((B, 2)), np.empty((B, n, 2))
            ls, fs = self.lscale, self.fscale
            _envk.actions_kernel(
                actions, ls.center, ls.half, fs.center, fs.half, a, clipped, lcmd, fcmd
            )
            self.clipped = clipped
        else:
            a = np.clip(actions, -1.0, 1.0)
            self.clipped = np.any(a != actions, axis=-1)
            lcmd = self.lscale.to_physical(a[:, 0])
            fcmd = self.fscale.to_physical(a[:, 1:])
        finite = self.engine.step_checked(lcmd, fcmd)
        self.prev_action = a
        self.steps += 1
        if self.link is not None:  # a restored (non-finite) row did not step: nothing sent
            ok = np.flatnonzero(finite)
            if ok.size:
                self.link.send(self.engine.leader[ok], rows=ok)
        e = self.engine.leader_error()
        fe = self.engine.formation_error()
        if kernels:
            rewards, codes = np.empty((B, 1 + n)), np.empty(B, dtype=np.int64)
            X = self.engine.formation()
            _envk.outcome_kernel(e, fe, X, finite, a, self._outcome_pars, rewards, codes)
        else:
            rho = self.engine.formation()[..., 0]
            lo, hi = self.cfg.rho_limits
            diverged = np.hypot(e[:, 0], e[:, 1]) > self.cfg.max_tracking_error
            lost = np.any((rho < lo) | (rho > hi), axis=-1) if n else np.zeros(B, bool)
            # the first that holds: non-finite state, leader diverged, formation lost
            codes = np.where(~finite, 3, np.where(diverged, 1, np.where(lost, 2, 0)))
            rewards = self.rewards(e, fe, a)
        reasons = _REASONS[codes].tolist()
        terminated = codes != 0
        truncated = (self.steps >= self.max_steps) & ~terminated
        self.last_rewards = rewards
        return rewards, terminated, truncated, reasons

    # -- observations, state, rewards ------------------------------------------------------
    def rewards(self, e: np.ndarray, fe: np.ndarray, a: np.ndarray) -> np.ndarray:
        """The rewards of the leader and the followers.

        ``r_leader = -dt (e_x^2 + e_y^2 + w_th e_th^2 + w_u |a|^2)``;
        ``r_follower = -dt (e_rho^2 + w_th (e_psi^2 + e_beta^2) + w_u |a|^2)``.
        """
        cfg, dt = self.cfg, self.engine.dt
        wt, wu = cfg.reward_theta_weight, cfg.reward_effort_weight
        effort = np.sum(a**2, axis=-1)
        r = np.empty((self.B, 1 + self.n))
        r[:, 0] = -dt * (e[:, 0] ** 2 + e[:, 1] ** 2 + wt * e[:, 2] ** 2 + wu * effort[:, 0])
        if self.n:
            r[:, 1:] = -dt * (
                fe[..., 0] ** 2 + wt * (fe[..., 1] ** 2 + fe[..., 2] ** 2) + wu * effort[:, 1:]
            )
        return r

    def observations(self, rng) -> tuple[np.ndarray, np.ndarray]:
        """``(leader (B, 12), followers (B, n, 12))`` float32; see LEADER_OBS, FOLLOWER_OBS."""
        eng, cfg = self.engine, self.cfg
        der = eng.derived()
        ref, ahead, e = der.ref, der.ahead, der.leader_error
        if _compiled.ENABLED and not (cfg.obs_noise > 0.0 and rng is not None):
            # the numpy lines below, compiled (envs/_kernels.py)
            seen = self.seen_leader()
            if self.link is None:
                ferr = der.formation_error
            else:
                X = poses_to_formation(
                    seen[:, None, POSE], eng.followers[..., POSE], eng.leader_d()
                )
                ferr = formation_error(X, eng.slots[None])
            lo32 = np.empty((self.B, len(LEADER_OBS)), dtype=np.float32)
            fo32 = np.empty((self.B, self.n, len(FOLLOWER_OBS)), dtype=np.float32)
            (llo, lhi), (flo, fhi) = self._clip["leader"], self._clip["follower"]
            _envk.observations_kernel(
                eng.leader, e, ref.vel, ahead.vel, eng.t / cfg.episode_seconds, seen,
                eng.followers, ferr, eng.slots, self.prev_action, llo, lhi, flo, fhi, lo32, fo32,
            )  # fmt: skip
            return lo32, fo32
        th = eng.leader[:, 2]
        c, s = np.cos(th), np.sin(th)
        lo = np.empty((self.B, len(LEADER_OBS)))
        lo[:, 0] = c * e[:, 0] + s * e[:, 1]
        lo[:, 1] = -s * e[:, 0] + c * e[:, 1]
        lo[:, 2] = e[:, 2]
        lo[:, 3:5] = eng.leader[:, VEL]
        lo[:, 5:7] = ref.vel
        lo[:, 7:9] = ahead.vel
        lo[:, 9:11] = self.prev_action[:, 0]
        lo[:, 11] = eng.t / cfg.episode_seconds
        if self.n:
            fo = follower_observations(
                self.seen_leader(),
                eng.followers,
                eng.slots,
                self.prev_action[:, 1:],
                eng.leader_d(),
                error=eng.formation_error() if self.link is None else None,  # cached
            )
        else:
            fo = np.empty((self.B, 0, len(FOLLOWER_OBS)))
        if cfg.obs_noise > 0.0 and rng is not None:
            # one Generator per env (a list), or one for a single env
            rngs = rng if isinstance(rng, (list, tuple)) else [rng]
            for b, g in enumerate(rngs):
                lo[b] += g.normal(0.0, cfg.obs_noise, lo.shape[1:])
                fo[b] += g.normal(0.0, cfg.obs_noise, fo.shape[1:])
        lo = np.clip(lo, *self._clip["leader"]).astype(np.float32)
        fo = np.clip(fo, *self._clip["follower"]).astype(np.float32)
        return lo, fo

    def state(self) -> np.ndarray:
        """Global state (B, 6 + 6n + 6) float32.

        It holds the leader state, the follower states, the reference pose and velocity at t,
        and t.
        """
        eng = self.engine
        ref = eng.reference()
        parts = [eng.leader, eng.followers.reshape(self.B, -1), ref.pose, ref.vel, eng.t[:, None]]
        return np.clip(np.concatenate(parts, axis=-1), -OBS_LIMIT, OBS_LIMIT).astype(np.float32)

    def state64(self) -> np.ndarray:
        """The global state in float64 (what the reference policy reads)."""
        eng = self.engine
        ref = eng.reference()
        parts = [eng.leader, eng.followers.reshape(self.B, -1), ref.pose, ref.vel, eng.t[:, None]]
        return np.concatenate(parts, axis=-1)

    def seen_leader(self) -> np.ndarray:
        """The leader's state block as the followers hold it (B, 6): over the link, if any."""
        return self.engine.leader if self.link is None else self.link.held

    def follower_view(self) -> np.ndarray:
        """The global state (float64) with the leader's block as the followers received it.

        Pass it as ``follower_view`` to the reference policy; without a link it equals
        :meth:`state64`.
        """
        s = self.state64()
        if self.link is not None:
            s[:, self.layout.leader] = self.link.held
        return s

    def link_age(self) -> np.ndarray:
        """How old the leader state the followers hold is (s): (B,), zeros without a link."""
        return np.zeros(self.B) if self.link is None else self.link.age

    def infos(self, reasons: list[str] | None = None) -> list[dict[str, dict]]:
        """Per env: agent -> info dict (true disturbance, errors, applied inputs).

        Every step (and reset) carries the same keys for every agent of a role, numpy values
        only: ``termination_code`` (``TERMINATION_CODES``, 0 while running) and
        ``termination_reason`` (its name, ``""`` while running) included.
        """
        eng, st = self.engine, self.engine.stats
        # one copy of each quantity per call; every info entry is a row of it (no entry
        # aliases another, none aliases the env's own state)
        e, Fh = eng.leader_error().copy(), eng.leader_estimate().copy()
        lF, lu = st.leader_F.copy(), st.leader_u.copy()
        lcmd = self.lscale.to_physical(self.prev_action[:, 0])
        X, fe = eng.formation().copy(), eng.formation_error().copy()
        fF, fu = st.follower_F.copy(), st.follower_u.copy()
        fcmd = self.fscale.to_physical(self.prev_action[:, 1:])
        t, age, clipped = eng.t.copy(), self.link_age().copy(), self.clipped.copy()
        out = []
        for b in range(self.B):
            reason = "" if reasons is None else reasons[b]
            code, name = np.int64(TERMINATION_CODES[reason]), np.str_(reason)
            tb = t[b]
            d = {
                "leader_0": {
                    "t": tb,
                    "tracking_error": e[b],
                    "disturbance": lF[b],
                    "applied_input": lu[b],
                    "command": lcmd[b],
                    "F_hat": Fh[b],
                    "action_clipped": clipped[b, 0],
                    "termination_code": code,
                    "termination_reason": name,
                }
            }
            for i in range(self.n):
                d[f"follower_{i}"] = {
                    "t": tb,
                    "formation": X[b, i],
                    "formation_error": fe[b, i],
                    "disturbance": fF[b, i],
                    "applied_input": fu[b, i],
                    "command": fcmd[b, i],
                    "action_clipped": clipped[b, 1 + i],
                    "leader_age": age[b],
                    "termination_code": code,
                    "termination_reason": name,
                }
            out.append(d)
        return out

    # -- rendering helpers -----------------------------------------------------------------
    def slots_world(self, b: int = 0) -> np.ndarray:
        eng = self.engine
        if not self.n:
            return np.zeros((0, 2))
        d = eng.model.d
        return formation_to_pose(eng.leader[b, None, POSE], eng.slots, d)[:, :2]
