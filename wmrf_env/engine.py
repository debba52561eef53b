"""Batched numerical engine behind the formation environments (no spaces, no agents).

``FormationEngine`` advances B environments of one leader and n followers by one env step
``step_dt`` from physical commands. It owns the state arrays, the per-episode random draws
(disturbances, parameter mismatch, initial offsets; all from a Generator passed in) and the
inner velocity loop (the paper's ATSMC, eqs. (24)-(27)) of torque-level robots. The env
classes translate actions and observations around it.

State arrays (leading axis B):
``t`` (B,) s; ``leader`` (B, 6) and ``followers`` (B, n, 6) robot states
``[x, y, theta, x_v, v, w]`` (see :mod:`wmrf_env.dynamics`; kinematic followers store their
commanded ``[v, w]`` in the last two columns).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from baselines.atsmc import ATSMC, ATSMCState
from baselines.reference import LeaderLoopState, leader_period
from wmrf_env.config import FormationConfig, make_trajectory
from wmrf_env.disturbances import (
    Disturbance,
    NoDisturbance,
    PaperDisturbance,
    ScaledDisturbance,
    assign_rows,
    sample_disturbance,
)
from wmrf_env.dynamics import initial_robot_state, step_kinematics, step_robot
from wmrf_env.formation import formation_error, formation_to_pose, poses_to_formation, wrap_angle
from wmrf_env.params import RobotParams
from wmrf_env.trajectories import ReferenceSample


class PlantArrays(NamedTuple):
    """Per-robot plant parameters as arrays (duck-types :class:`RobotParams` for the physics)."""

    inertia_diag: np.ndarray  # (..., 2)
    d: np.ndarray  # (...,)


def _rows(x: PlantArrays | RobotParams, i):
    if isinstance(x, RobotParams):
        return x
    return PlantArrays(x.inertia_diag[i], x.d[i])


class Derived(NamedTuple):
    """Quantities derived from the state at the current time (cached until the next step)."""

    ref: ReferenceSample  # reference at t
    ahead: ReferenceSample  # reference at t + lookahead
    leader_error: np.ndarray  # (B, 3)
    formation: np.ndarray  # (B, n, 3)
    formation_error: np.ndarray  # (B, n, 3)


class StepStats(NamedTuple):
    """Means over the env step of quantities that vary inside it (for ``infos``)."""

    leader_u: np.ndarray  # (B, 2) N, applied generalised input (0 for none)
    leader_F: np.ndarray  # (B, 2) N, true disturbance F_bar
    follower_u: np.ndarray  # (B, n, 2)
    follower_F: np.ndarray  # (B, n, 2)


class FormationEngine:
    def __init__(self, config: FormationConfig, batch: int = 1) -> None:
        self.cfg = cfg = config
        self.B = int(batch)
        self.n = cfg.n_followers
        self.dt = cfg.resolved_step_dt
        self.slots = cfg.slots
        self.model = cfg.plant
        self.loop = ATSMC(self.model.inertia_diag, cfg.loop_config)
        self.n_inner = int(round(self.dt / cfg.inner_dt))
        B, n = self.B, self.n
        self.k = np.zeros(B, dtype=np.int64)  # steps since reset; t = k * step_dt exactly
        self.t = np.zeros(B)
        self.leader = np.zeros((B, 6))
        self.followers = np.zeros((B, n, 6))
        self.l_ctrl = ATSMCState(np.zeros((B, 2)), np.zeros((B, 2)))
        self.l_zd = np.zeros((B, 2))
        self.l_vd = np.zeros((B, 2))
        self.f_ctrl = ATSMCState(np.zeros((B, n, 2)), np.zeros((B, n, 2)))
        self.f_zd = np.zeros((B, n, 2))
        self.f_vd = np.zeros((B, n, 2))
        self.trajectories = [make_trajectory(cfg.trajectory, np.random.default_rng(0))] * B
        self.leader_plant: PlantArrays | RobotParams = cfg.plant
        self.follower_plant: PlantArrays | RobotParams = cfg.plant
        self.leader_dist: Disturbance = NoDisturbance()
        self.follower_dist: Disturbance = NoDisturbance()
        self.stats = StepStats(
            np.zeros((B, 2)), np.zeros((B, 2)), np.zeros((B, n, 2)), np.zeros((B, n, 2))
        )
        self._derived: Derived | None = None

    # -- episode draws ---------------------------------------------------------------------
    def reset(self, rng: np.random.Generator, idx: np.ndarray | None = None) -> None:
        """Start new episodes for the envs in ``idx`` (all by default), drawing from ``rng``."""
        cfg, n = self.cfg, self.n
        idx = np.arange(self.B) if idx is None else np.asarray(idx)
        m = len(idx)
        if cfg.trajectory == "random_smooth":
            for i in idx:
                self.trajectories[i] = make_trajectory("random_smooth", rng)
        ref0 = self._reference_rows(np.zeros(m), idx)
        # Leader initial pose (PAPER_NOTES: the paper's error [1, -1, pi/7]).
        if cfg.initial == "paper":
            off = np.tile([1.0, -1.0, np.pi / 7], (m, 1))
        else:
            off = rng.uniform(-1.0, 1.0, (m, 3)) * cfg.initial_noise * np.array([2, 2, 1])
        lpose = ref0.pose + off
        # Followers placed by eq. (5) from offsets of their slots.
        side = np.where(np.sin(self.slots[:, 1]) < 0, -1.0, 1.0)
        if cfg.initial == "paper":
            X0 = self.slots + np.stack([np.full(n, 2.0), side * np.pi / 12, side * np.pi / 10], -1)
            X0 = np.broadcast_to(X0, (m, n, 3))
        else:
            X0 = self.slots + rng.uniform(-1.0, 1.0, (m, n, 3)) * cfg.initial_noise
            X0[..., 0] = np.maximum(X0[..., 0], 0.3)
        self._draw_plants(rng, idx)
        d_l = (
            self.leader_plant.d
            if isinstance(self.leader_plant, RobotParams)
            else (self.leader_plant.d[idx][:, None])
        )
        fposes = formation_to_pose(lpose[:, None, :], X0, d_l)
        self.t[idx] = 0.0
        self.k[idx] = 0
        self.leader[idx] = initial_robot_state(lpose)
        self.followers[idx] = initial_robot_state(fposes)
        for arr in (*self.l_ctrl, *self.f_ctrl, self.l_vd, self.f_vd):
            arr[idx] = 0.0
        self.l_zd[idx] = self.leader[idx][:, [3, 2]]
        self.f_zd[idx] = self.followers[idx][..., [3, 2]]
        self._draw_disturbances(rng, idx)
        self._derived = None

    def _draw_plants(self, rng: np.random.Generator, idx) -> None:
        f = self.cfg.param_randomization
        if f == 0.0:
            return
        B, n, p = self.B, self.n, self.model
        if isinstance(self.leader_plant, RobotParams):
            self.leader_plant = PlantArrays(np.tile(p.inertia_diag, (B, 1)), np.full(B, p.d))
            self.follower_plant = PlantArrays(
                np.tile(p.inertia_diag, (B, n, 1)), np.full((B, n), p.d)
            )
        m = len(idx)
        for plant, shape in ((self.leader_plant, (m,)), (self.follower_plant, (m, n))):
            mass = p.m * rng.uniform(1 - f, 1 + f, shape)
            J = p.J * rng.uniform(1 - f, 1 + f, shape)
            d = p.d * rng.uniform(1 - f, 1 + f, shape)
            J = np.maximum(J, 1.05 * mass * d**2)  # keep J > m d^2
            plant.inertia_diag[idx] = np.stack([mass, (J - mass * d**2) / p.R], -1)
            plant.d[idx] = d

    def _draw_disturbances(self, rng: np.random.Generator, idx) -> None:
        cfg, B, n, m = self.cfg, self.B, self.n, len(idx)
        if cfg.disturbance == "none":
            self.leader_dist = self.follower_dist = NoDisturbance()
            return
        if cfg.disturbance == "paper":
            self.leader_dist = PaperDisturbance()
            self.follower_dist = NoDisturbance()
            return
        lead_on = cfg.disturbed in ("leader", "all")
        fol_on = cfg.disturbed in ("followers", "all") and n > 0
        full = m == B and np.array_equal(idx, np.arange(B))
        for attr, on, shape in (("leader_dist", lead_on, (B,)), ("follower_dist", fol_on, (B, n))):
            if not on:
                setattr(self, attr, NoDisturbance())
                continue
            new = sample_disturbance(rng, cfg.disturbance_ranges, (m,) + shape[1:])
            cur = getattr(self, attr)
            if full or not isinstance(cur, ScaledDisturbance):
                if not full:  # first partial reset: a full-shape template, then overwrite rows
                    template = np.random.default_rng(0)  # not the episode's stream
                    cur = ScaledDisturbance(
                        sample_disturbance(template, cfg.disturbance_ranges, shape), np.ones(shape)
                    )
                    assign_rows(cur.inner, new, idx)
                    setattr(self, attr, cur)
                else:
                    setattr(self, attr, ScaledDisturbance(new, np.ones(shape)))
            else:
                assign_rows(cur.inner, new, idx)

    # -- reference -------------------------------------------------------------------------
    def _reference_rows(self, t: np.ndarray, idx) -> ReferenceSample:
        trajs = [self.trajectories[i] for i in idx]
        if all(tr is trajs[0] for tr in trajs):
            return trajs[0](t)
        parts = [tr(ti) for tr, ti in zip(trajs, t)]
        return ReferenceSample(*(np.stack(p) for p in zip(*parts)))

    def reference(self, dt_ahead: float = 0.0) -> ReferenceSample:
        """The reference of every env at ``t + dt_ahead``: arrays (B, 3), (B, 2), (B, 2)."""
        if dt_ahead == 0.0:
            return self.derived().ref
        return self._reference_rows(self.t + dt_ahead, np.arange(self.B))

    def _leader_d(self):
        if isinstance(self.leader_plant, RobotParams):
            return self.leader_plant.d
        return self.leader_plant.d[:, None]

    # -- derived quantities ----------------------------------------------------------------
    def derived(self) -> Derived:
        """References, errors and formation states at the current time (computed once)."""
        if self._derived is None:
            rows = np.arange(self.B)
            if all(tr is self.trajectories[0] for tr in self.trajectories):
                both = self.trajectories[0](np.stack([self.t, self.t + self.cfg.lookahead]))
                ref = ReferenceSample(*(x[0] for x in both))
                ahead = ReferenceSample(*(x[1] for x in both))
            else:
                ref = self._reference_rows(self.t, rows)
                ahead = self._reference_rows(self.t + self.cfg.lookahead, rows)
            e = self.leader[:, :3] - ref.pose
            e[:, 2] = wrap_angle(e[:, 2])
            X = poses_to_formation(
                self.leader[:, None, :3], self.followers[..., :3], self._leader_d()
            )
            fe = formation_error(X, self.slots[None])
            self._derived = Derived(ref, ahead, e, X, fe)
        return self._derived

    def leader_error(self) -> np.ndarray:
        """``q_l - q_r`` in the world frame, theta wrapped: (B, 3)."""
        return self.derived().leader_error

    def formation(self) -> np.ndarray:
        """``[rho, psi, beta]`` of every follower, eqs. (6)-(10): (B, n, 3)."""
        return self.derived().formation

    def formation_error(self) -> np.ndarray:
        return self.derived().formation_error

    # -- one env step ----------------------------------------------------------------------
    def step(
        self,
        leader_cmd: np.ndarray,
        follower_cmd: np.ndarray,
        leader_torque_offset: np.ndarray | None = None,
    ) -> StepStats:
        """Advance every env by ``step_dt`` from physical commands.

        ``leader_cmd`` (B, 2): ``[v, w]`` (velocity mode) or ``[u1, u2]`` (torque mode);
        ``follower_cmd`` (B, n, 2) likewise. ``leader_torque_offset`` (B, 2) is added to the
        leader's inner-loop torque (velocity mode) or to its torque command.
        """
        dt = self.dt
        lu, lF = self._step_leader(np.asarray(leader_cmd, float), leader_torque_offset)
        if self.n:
            fu, fF = self._step_followers(np.asarray(follower_cmd, float))
        else:
            fu = fF = np.zeros((self.B, 0, 2))
        self.k = self.k + 1
        self.t = self.k * dt
        self._derived = None
        self.stats = StepStats(lu, lF, fu, fF)
        return self.stats

    def _step_leader(self, cmd, offset):
        cfg, B = self.cfg, self.B
        plant = self.leader_plant
        if cfg.leader_action == "velocity":
            n_in = self.n_inner
            log = {k: np.empty((n_in,) + ((B,) if B > 1 else ()) + (2,)) for k in ("u", "F_bar")}
            log.update({k: _NullRows() for k in ("u_raw", "s", "F_hat", "vel", "vd")})
            if B == 1:  # unbatched: the scalar fast path of leader_period
                loop = LeaderLoopState(
                    self.leader[0],
                    ATSMCState(*(a[0] for a in self.l_ctrl)),
                    self.l_zd[0],
                    self.l_vd[0],
                )
                out = leader_period(
                    loop,
                    cmd[0],
                    self.t[0],
                    self.dt,
                    self.loop,
                    _rows(plant, 0),
                    _Row(self.leader_dist, 0),
                    torque_offset=None if offset is None else offset[0],
                    log=log,
                )
                self.leader[0] = out.robot
                self.l_ctrl.E[0], self.l_ctrl.F_hat[0] = out.ctrl
                self.l_zd[0], self.l_vd[0] = out.z_d, out.vd_prev
                return log["u"].mean(0)[None], log["F_bar"].mean(0)[None]
            loop = LeaderLoopState(self.leader, self.l_ctrl, self.l_zd, self.l_vd)
            out = leader_period(
                loop,
                cmd,
                self.t,
                self.dt,
                self.loop,
                plant,
                self.leader_dist,
                torque_offset=offset,
                log=log,
            )
            self.leader, self.l_zd, self.l_vd = out.robot, out.z_d, out.vd_prev
            self.l_ctrl = out.ctrl
            return log["u"].mean(0), log["F_bar"].mean(0)
        u = np.clip(cmd if offset is None else cmd + offset, -np.array(cfg.u_max), cfg.u_max)
        self.leader, F = _hold_torque(
            self.leader, u, self.t, self.dt, cfg.physics_substeps, plant, self.leader_dist
        )
        return u, F

    def _step_followers(self, cmd):
        cfg = self.cfg
        if cfg.follower_dynamics == "kinematic":
            d = self.follower_plant.d
            pose = step_kinematics(
                self.followers[..., :3], cmd, self.dt, d, substeps=cfg.kinematic_substeps
            )
            self.followers[..., :3] = pose
            self.followers[..., 3] += self.dt * cmd[..., 0]
            self.followers[..., 4:6] = cmd
            z = np.zeros_like(cmd)
            return z, z
        t = np.broadcast_to(self.t[:, None], self.followers.shape[:2])
        if cfg.follower_action == "velocity":
            n_in = self.n_inner
            log = {k: np.empty((n_in,) + self.followers.shape[:2] + (2,)) for k in ("u", "F_bar")}
            log.update({k: _NullRows() for k in ("u_raw", "s", "F_hat", "vel", "vd")})
            loop = LeaderLoopState(self.followers, self.f_ctrl, self.f_zd, self.f_vd)
            out = leader_period(
                loop, cmd, t, self.dt, self.loop, self.follower_plant, self.follower_dist, log=log
            )
            self.followers, self.f_zd, self.f_vd = out.robot, out.z_d, out.vd_prev
            self.f_ctrl = out.ctrl
            return log["u"].mean(0), log["F_bar"].mean(0)
        u = np.clip(cmd, -np.array(cfg.u_max), cfg.u_max)
        self.followers, F = _hold_torque(
            self.followers,
            u,
            t,
            self.dt,
            cfg.physics_substeps,
            self.follower_plant,
            self.follower_dist,
        )
        return u, F

    # -- snapshots (for divergence handling and autoreset) ---------------------------------
    def snapshot(self) -> dict:
        return {
            "t": self.t.copy(),
            "k": self.k.copy(),
            "leader": self.leader.copy(),
            "followers": self.followers.copy(),
            "l_ctrl": tuple(a.copy() for a in self.l_ctrl),
            "l_zd": self.l_zd.copy(),
            "l_vd": self.l_vd.copy(),
            "f_ctrl": tuple(a.copy() for a in self.f_ctrl),
            "f_zd": self.f_zd.copy(),
            "f_vd": self.f_vd.copy(),
        }

    def restore_rows(self, snap: dict, rows: np.ndarray) -> None:
        """Put back the state of envs ``rows`` from ``snap`` (after a non-finite step)."""
        for k in ("t", "k", "leader", "followers", "l_zd", "l_vd", "f_zd", "f_vd"):
            getattr(self, k)[rows] = snap[k][rows]
        for k in ("l_ctrl", "f_ctrl"):
            for cur, old in zip(getattr(self, k), snap[k]):
                cur[rows] = old[rows]
        self._derived = None

    def finite_rows(self) -> np.ndarray:
        ok = np.isfinite(self.leader).all(-1) & np.isfinite(self.followers).all((-1, -2))
        ok &= np.isfinite(self.l_ctrl.F_hat).all(-1) & np.isfinite(self.f_ctrl.F_hat).all((-1, -2))
        return ok


class _NullRows:
    """A log sink that drops what is written to it."""

    def __setitem__(self, key, value) -> None:
        pass


class _Row(Disturbance):
    """Row ``i`` of a batched disturbance, for the unbatched fast path."""

    def __init__(self, inner: Disturbance, i: int) -> None:
        self.inner, self.i = inner, i
        self.velocity_dependent = inner.velocity_dependent

    def __call__(self, t, vel):
        t = np.asarray(t, dtype=float)
        v = np.asarray(vel, dtype=float)
        batch_vel = np.broadcast_to(v[..., None, :], v.shape[:-1] + (1, 2))
        out = self.inner(t[..., None], batch_vel)
        if out.shape[-2] == 1:
            return out[..., 0, :]
        return out[..., self.i, :]


def _hold_torque(state, u, t, dt, substeps, plant, dist):
    """Torque held over ``dt``; the disturbance is sampled at each substep start."""
    h = dt / substeps
    Fsum = np.zeros_like(u)
    for j in range(substeps):
        F = dist(t + j * h, state[..., 4:6])
        Fsum += F
        state = step_robot(state, u, F, h, plant)
    return state, Fsum / substeps
