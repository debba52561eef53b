"""Batched numerical engine behind the formation environments (no spaces, no agents).

``FormationEngine`` advances B environments of one leader and n followers by one env step
``step_dt`` from physical commands. It owns the state arrays, the per-episode random draws
(disturbances, parameter mismatch, initial offsets; all from a Generator passed in) and
calls one robot model per role (:mod:`wmrf_env.robots`, named by the config) to advance the
robots. The env classes translate actions and observations around it.

State arrays (leading axis B):
``t`` (B,) s; ``leader`` (B, 6) and ``followers`` (B, n, 6) robot states
``[x, y, theta, x_v, v, w]`` (see :mod:`wmrf_env.dynamics`; kinematic followers store their
commanded ``[v, w]`` in the last two columns); ``leader_aux`` and ``follower_aux``: what the
robot models carry between steps (e.g. the ATSMC integrators of a velocity-tracked robot).
"""

from __future__ import annotations

import math
from typing import NamedTuple, cast

import numpy as np

import wmrf_env._compiled as _compiled
from wmrf_env.config import (
    PAPER_FOLLOWER_OFFSET,
    PAPER_LEADER_OFFSET,
    FormationConfig,
    make_trajectory,
)
from wmrf_env.disturbances import (
    Disturbance,
    NoDisturbance,
    PaperDisturbance,
    ScaledDisturbance,
    assign_rows,
    freeze,
    sample_disturbance,
)
from wmrf_env.dynamics import POSE, initial_robot_state
from wmrf_env.formation import formation_error, formation_to_pose, poses_to_formation, wrap_angle
from wmrf_env.params import RobotParams
from wmrf_env.robots import PlantArrays, RobotModel, StepContext, _kernels
from wmrf_env.robots.plans import RolePlan, role_plan
from wmrf_env.trajectories import ReferenceSample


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


class RowGenerators:
    """One Generator per env of a batched reset, drawn from as by one reset per env.

    A draw of shape ``(m, ...)`` takes row ``k`` from ``rows[k]`` as a draw of shape
    ``(1, ...)``: the same numbers, in the same order, as resetting the m envs one at a time
    with their own Generators (what a vector env's autoreset does), with the array work
    done once.
    """

    def __init__(self, rows: list[np.random.Generator]) -> None:
        self.rows = list(rows)

    def _draw(self, name: str, args: tuple, size) -> np.ndarray:
        size = (size,) if isinstance(size, (int, np.integer)) else tuple(size)
        if not size or size[0] != len(self.rows):
            raise ValueError(f"a draw of size {size} needs a leading axis of {len(self.rows)}")
        one = (1,) + size[1:]
        return np.concatenate([getattr(g, name)(*args, one) for g in self.rows])

    def uniform(self, low=0.0, high=1.0, size=None) -> np.ndarray:
        return self._draw("uniform", (low, high), size)

    def integers(self, low, high=None, size=None) -> np.ndarray:
        return self._draw("integers", (low, high), size)

    def normal(self, loc=0.0, scale=1.0, size=None) -> np.ndarray:
        return self._draw("normal", (loc, scale), size)


class FormationEngine:
    def __init__(self, config: FormationConfig, batch: int = 1) -> None:
        self.cfg = cfg = config
        self.B = int(batch)
        self.n = cfg.n_followers
        self.dt = cfg.resolved_step_dt
        self.slots = cfg.slots
        self.model = cfg.plant
        self.leader_model: RobotModel = cfg.leader_model
        self.follower_model: RobotModel = cfg.follower_model
        B, n = self.B, self.n
        self.k = np.zeros(B, dtype=np.int64)  # steps since reset; t = k * step_dt exactly
        self.t: np.ndarray = np.zeros(B)
        self.leader = np.zeros((B, 6))
        self.followers = np.zeros((B, n, 6))
        self.leader_aux = self.leader_model.initial_aux(self.leader)
        self.follower_aux = self.follower_model.initial_aux(self.followers)
        self.trajectories = [make_trajectory(cfg.trajectory, np.random.default_rng(0))] * B
        self.leader_plant: PlantArrays | RobotParams = cfg.plant
        self.follower_plant: PlantArrays | RobotParams = cfg.plant
        self.leader_dist: Disturbance = NoDisturbance()
        self.follower_dist: Disturbance = NoDisturbance()
        self.leader_torque_offset: np.ndarray | None = None  # (B, 2) N, see set_torque_offset
        self.stats = StepStats(
            np.zeros((B, 2)), np.zeros((B, 2)), np.zeros((B, n, 2)), np.zeros((B, n, 2))
        )
        self._derived: Derived | None = None
        self._stale: np.ndarray | None = None  # rows of _derived to recompute
        #: the prepared compiled steps of the two roles (see step_checked), made on demand
        self._plans: dict[str, tuple[tuple, RolePlan | None]] = {}
        self._d_rows: tuple[RobotParams | None, int, np.ndarray | None] = (None, 0, None)

    # -- episode draws ---------------------------------------------------------------------
    def reset(
        self, rng: np.random.Generator | RowGenerators, idx: np.ndarray | None = None
    ) -> None:
        """Start new episodes for the envs in ``idx`` (all by default), drawing from ``rng``.

        ``rng`` is one Generator for all of them, or :class:`RowGenerators` (one per env of
        ``idx``: each env's draws are then those of a reset of that env alone).
        """
        cfg, n = self.cfg, self.n
        idx = np.arange(self.B) if idx is None else np.asarray(idx)
        m = len(idx)
        if isinstance(rng, RowGenerators) and len(rng.rows) != m:
            raise ValueError(f"RowGenerators has {len(rng.rows)} Generators for {m} envs")
        if cfg.trajectory == "random_smooth":
            gens = rng.rows if isinstance(rng, RowGenerators) else [rng] * m
            for i, g in zip(idx, gens):
                self.trajectories[i] = make_trajectory("random_smooth", g)
        ref0 = self._reference_rows(np.zeros(m), idx)
        # Leader initial pose: the paper's initial error, or a random offset.
        if cfg.initial == "paper":
            off = np.tile(PAPER_LEADER_OFFSET, (m, 1))
        else:
            off = rng.uniform(-1.0, 1.0, (m, 3)) * cfg.initial_noise * np.array([2, 2, 1])
        lpose = ref0.pose + off
        # Followers placed by eq. (5) from offsets of their slots.
        side = np.where(np.sin(self.slots[:, 1]) < 0, -1.0, 1.0)
        if cfg.initial == "paper":
            drho, dpsi, dbeta = PAPER_FOLLOWER_OFFSET
            X0 = self.slots + np.stack([np.full(n, drho), side * dpsi, side * dbeta], -1)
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
        for arr in self.stats:  # a new episode has no previous step to report
            arr[idx] = 0.0
        self.leader_model.reset_aux(self.leader_aux, self.leader, idx)
        self.follower_model.reset_aux(self.follower_aux, self.followers, idx)
        if self.leader_torque_offset is not None:
            self.leader_torque_offset[idx] = 0.0
        self._draw_disturbances(rng, idx)
        if m == self.B:
            self._derived = None
        else:
            self._stale_rows(idx)

    def _draw_plants(self, rng: np.random.Generator | RowGenerators, idx) -> None:
        f = self.cfg.param_randomization
        if f == 0.0:
            return
        B, n, p = self.B, self.n, self.model
        if isinstance(self.leader_plant, RobotParams):
            self.leader_plant = PlantArrays(np.tile(p.inertia_diag, (B, 1)), np.full(B, p.d))
            self.follower_plant = PlantArrays(
                np.tile(p.inertia_diag, (B, n, 1)), np.full((B, n), p.d)
            )
        # both roles switch to per-robot arrays together (above)
        assert isinstance(self.leader_plant, PlantArrays)
        assert isinstance(self.follower_plant, PlantArrays)
        m = len(idx)
        for plant, shape in ((self.leader_plant, (m,)), (self.follower_plant, (m, n))):
            mass = p.m * rng.uniform(1 - f, 1 + f, shape)
            J = p.J * rng.uniform(1 - f, 1 + f, shape)
            d = p.d * rng.uniform(1 - f, 1 + f, shape)
            J = np.maximum(J, 1.05 * mass * d**2)  # keep J > m d^2
            plant.inertia_diag[idx] = np.stack([mass, (J - mass * d**2) / p.R], -1)
            plant.d[idx] = d

    def _draw_disturbances(self, rng: np.random.Generator | RowGenerators, idx) -> None:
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
            draws = cast(np.random.Generator, rng)  # RowGenerators has the methods it calls
            new = freeze(sample_disturbance(draws, cfg.disturbance_ranges, (m,) + shape[1:]))
            cur = getattr(self, attr)
            if full or not isinstance(cur, ScaledDisturbance):
                if not full:  # first partial reset: a full-shape template, then overwrite rows
                    template = np.random.default_rng(0)  # not the episode's stream
                    cur = ScaledDisturbance(
                        freeze(sample_disturbance(template, cfg.disturbance_ranges, shape)),
                        np.ones(shape),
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

    def leader_d(self):
        """The leader's centroid offset ``d``: a float, or (B, 1) when randomized."""
        if isinstance(self.leader_plant, RobotParams):
            return self.leader_plant.d
        return self.leader_plant.d[:, None]

    # -- derived quantities ----------------------------------------------------------------
    def derived(self) -> Derived:
        """References, errors and formation states at the current time (computed once).

        After a reset or restore of some rows only, the cached quantities are recomputed for
        those rows (each row's numbers depend on that row alone: the same values as a full
        recomputation, tested).
        """
        if self._derived is None:
            self._derived = self._derive(np.arange(self.B))
            self._stale = None
        elif self._stale is not None:
            rows, old = self._stale, self._derived
            part = self._derive(rows)
            self._stale = None

            def put(full: np.ndarray, sub: np.ndarray) -> np.ndarray:
                out = full.copy()  # a new array: a caller's earlier reference stays as it was
                out[rows] = sub
                return out

            ref = ReferenceSample(*map(put, old.ref, part.ref))
            ahead = ReferenceSample(*map(put, old.ahead, part.ahead))
            self._derived = Derived(
                ref,
                ahead,
                put(old.leader_error, part.leader_error),
                put(old.formation, part.formation),
                put(old.formation_error, part.formation_error),
            )
        return self._derived

    def _stale_rows(self, idx) -> None:
        """Rows ``idx`` changed outside a step: :meth:`derived` recomputes them only."""
        if self._derived is None:
            return
        rows = np.unique(np.arange(self.B)[idx])  # any index (mask, slice, order) as sorted rows
        if self._stale is not None:
            rows = np.union1d(self._stale, rows)
        if len(rows) == self.B:
            self._derived = self._stale = None
        else:
            self._stale = rows

    def _derive(self, rows: np.ndarray) -> Derived:
        """:class:`Derived` of the envs ``rows`` (all of them, or a sorted subset)."""
        m = len(rows)
        full = m == self.B
        t = self.t if full else self.t[rows]
        leader = self.leader if full else self.leader[rows]
        followers = self.followers if full else self.followers[rows]
        trs = self.trajectories  # one shared trajectory object (a C-level identity check)
        if len(set(map(id, trs))) == 1:
            both = self.trajectories[0](np.array((t, t + self.cfg.lookahead)))
            pose, vel, acc = both
            ref = ReferenceSample(pose[0], vel[0], acc[0])
            ahead = ReferenceSample(pose[1], vel[1], acc[1])
        else:
            ref = self._reference_rows(t, rows)
            ahead = self._reference_rows(t + self.cfg.lookahead, rows)
        p = self.leader_plant
        if _compiled.ENABLED:  # the same equations, compiled (tests/test_kernels.py)
            e, X = np.empty((m, 3)), np.empty((m, self.n, 3))
            fe = np.empty((m, self.n, 3))
            if isinstance(p, RobotParams):
                d = self._shared_d(p, m)
            else:
                d = p.d if full else p.d[rows]
            _kernels.errors_kernel(
                leader, followers, np.asarray(ref.pose, dtype=float), self.slots, d, e, X, fe
            )
        else:
            e = leader[:, POSE] - ref.pose
            e[:, 2] = wrap_angle(e[:, 2])
            d_l = self.leader_d()
            if not isinstance(d_l, float) and not full:
                d_l = d_l[rows]
            X = poses_to_formation(leader[:, None, POSE], followers[..., POSE], d_l)
            fe = formation_error(X, self.slots[None])
        return Derived(ref, ahead, e, X, fe)

    def _shared_d(self, p: RobotParams, m: int) -> np.ndarray:
        """``np.full(m, p.d)`` read-only, made once per (plant, m) (the errors kernel reads it)."""
        held, rows, d = self._d_rows
        if held is not p or rows != m or d is None:
            d = np.full(m, p.d)
            d.flags.writeable = False
            self._d_rows = (p, m, d)  # the plant held: its id cannot pass to another
        return d

    def leader_error(self) -> np.ndarray:
        """``q_l - q_r`` in the world frame, theta wrapped: (B, 3)."""
        return self.derived().leader_error

    def formation(self) -> np.ndarray:
        """``[rho, psi, beta]`` of every follower, eqs. (6)-(10): (B, n, 3)."""
        return self.derived().formation

    def formation_error(self) -> np.ndarray:
        return self.derived().formation_error

    # -- one env step ----------------------------------------------------------------------
    def set_torque_offset(self, offset: np.ndarray | None) -> None:
        """Hold ``offset`` (B, 2) N on the leader's torque from the next step on.

        ``None`` means none. It is added to the torque command of a torque robot, or inside the
        inner loop of a velocity-tracked one, before the model's actuator limit (a torque
        robot's ``u_max``; for a velocity-tracked one the inner loop's own
        ``velocity_loop.u_max``, none by default). A new episode resets a row's offset to zero.
        A robot model without a torque input refuses it.
        """
        if offset is None:
            self.leader_torque_offset = None
            return
        if not self.leader_model.force_input:
            raise ValueError(f"the {self.leader_model.name!r} leader has no torque input")
        off = np.asarray(offset, dtype=float).reshape(self.B, 2)
        if not np.all(np.isfinite(off)):
            raise ValueError(f"leader torque offset must be finite, got {off.tolist()}")
        self.leader_torque_offset = off.copy()

    def step(self, leader_cmd: np.ndarray, follower_cmd: np.ndarray) -> StepStats:
        """Advance every env by ``step_dt`` from physical commands.

        ``leader_cmd`` (B, 2) and ``follower_cmd`` (B, n, 2): ``[v, w]`` or ``[u1, u2]`` as
        the role's robot model takes them.
        """
        dt = self.dt
        lctx = StepContext(
            self.t, dt, self.leader_plant, self.leader_dist, self.leader_torque_offset
        )
        lcmd = np.asarray(leader_cmd, float)
        lstep = self.leader_model.step(self.leader, self.leader_aux, lcmd, lctx)
        self.leader, self.leader_aux = lstep.robot, lstep.aux
        if self.n:
            t = np.repeat(self.t[:, None], self.n, axis=1)  # (B, n): each follower's time
            fctx = StepContext(t, dt, self.follower_plant, self.follower_dist)
            fcmd = np.asarray(follower_cmd, float)
            fstep = self.follower_model.step(self.followers, self.follower_aux, fcmd, fctx)
            self.followers, self.follower_aux = fstep.robot, fstep.aux
            fu, fF = fstep.u, fstep.F
        else:
            fu = fF = np.zeros((self.B, 0, 2))
        self.k = self.k + 1
        self.t = self.k * dt
        self._derived = None
        self.stats = StepStats(lstep.u, lstep.F, fu, fF)
        return self.stats

    def step_checked(self, leader_cmd: np.ndarray, follower_cmd: np.ndarray) -> np.ndarray:
        """:meth:`step`, then the envs whose state is not all finite put back as they were.

        Returns which envs stepped to a finite state (B,) (:meth:`finite_rows`); the others
        keep their state and time from before the step (:meth:`restore_rows`). With the
        kernels enabled and built-in robot models, both roles step by their prepared plans
        (:mod:`wmrf_env.robots.plans`, three kernel calls per role): the same results.
        """
        if _compiled.ENABLED and self.n:
            finite = self._planned_step(leader_cmd, follower_cmd)
            if finite is not None:
                return finite
        snap = self.snapshot()
        self.step(leader_cmd, follower_cmd)
        finite = self.finite_rows()
        if not finite.all():
            self.restore_rows(snap, np.nonzero(~finite)[0])
        return finite

    def _plan(self, role: str, model: RobotModel, plant, dist, shape, offset) -> RolePlan | None:
        """The role's plan for these objects (kept while :meth:`RolePlan.valid`), or None.

        None is remembered for the objects it was found for: not tried again at every step.
        """
        now = (model, plant, dist, shape, offset is not None)
        key, plan = self._plans.get(role, (None, None))
        if plan is not None:
            if plan.valid(*now):
                return plan
        elif key is not None and all(a is b for a, b in zip(key[:3], now)) and key[3:] == now[3:]:
            return None
        plan = role_plan(model, plant, dist, shape, self.dt, now[4])
        self._plans[role] = (now, plan)
        return plan

    def _planned_step(self, leader_cmd, follower_cmd) -> np.ndarray | None:
        """:meth:`step_checked` by the roles' plans; None (nothing done) where one has none."""
        B, n = self.B, self.n
        offset = self.leader_torque_offset
        lp = self._plan(
            "leader", self.leader_model, self.leader_plant, self.leader_dist, (B,), offset
        )
        fp = self._plan(
            "follower", self.follower_model, self.follower_plant, self.follower_dist, (B, n), None
        )
        if lp is None or fp is None:
            return None
        lcmd = np.asarray(leader_cmd, float)
        fcmd = np.asarray(follower_cmd, float)
        if lcmd.shape != (B, 2) or fcmd.shape != (B, n, 2):
            return None
        if offset is not None and offset.shape != (B, 2):  # set by hand: the models broadcast it
            return None
        ok = np.ones(B, dtype=bool)
        lstep = lp.run(self.leader, self.leader_aux, lcmd, self.t, offset, ok)
        if lstep is None:
            return None
        fstep = fp.run(self.followers, self.follower_aux, fcmd, self.t, None, ok)
        if fstep is None:
            return None
        # the state before the step is the snapshot: the plans wrote new arrays
        snap: dict = {k: getattr(self, k) for k in self._SNAPSHOT}
        snap.update(leader_aux=self.leader_aux, follower_aux=self.follower_aux)
        self.leader, self.leader_aux = lstep.robot, lstep.aux
        self.followers, self.follower_aux = fstep.robot, fstep.aux
        self.k = self.k + 1
        self.t = self.k * self.dt
        self._derived = None
        self.stats = StepStats(lstep.u, lstep.F, fstep.u, fstep.F)
        if not ok.all():
            self.restore_rows(snap, np.nonzero(~ok)[0])
        return ok

    def leader_estimate(self) -> np.ndarray:
        """The leader model's own disturbance estimate (B, 2) N (zeros without one)."""
        return self.leader_model.disturbance_estimate(self.leader_aux, (self.B,))

    # -- snapshots (for divergence handling and autoreset) ---------------------------------
    _SNAPSHOT = ("t", "k", "leader", "followers")

    def snapshot(self) -> dict:
        snap: dict = {k: getattr(self, k).copy() for k in self._SNAPSHOT}
        snap["leader_aux"] = tuple(a.copy() for a in self.leader_aux)
        snap["follower_aux"] = tuple(a.copy() for a in self.follower_aux)
        return snap

    def restore_rows(self, snap: dict, rows: np.ndarray) -> None:
        """Put back the state of envs ``rows`` from ``snap`` (after a non-finite step)."""
        for k in self._SNAPSHOT:
            getattr(self, k)[rows] = snap[k][rows]
        for k in ("leader_aux", "follower_aux"):
            for cur, old in zip(getattr(self, k), snap[k]):
                cur[rows] = old[rows]
        self._stale_rows(rows)

    def finite_rows(self) -> np.ndarray:
        """Which envs' states (robots and the models' carried state) are all finite: (B,)."""
        arrays = (self.leader, self.followers, *self.leader_aux, *self.follower_aux)
        # a finite sum has no inf or nan term (an overflow to inf takes the exact check)
        if math.isfinite(sum(float(a.sum()) for a in arrays)):
            return np.ones(self.B, dtype=bool)
        # an array: the stubs type all(axis) of any ndim as "bool | ndarray"
        ok = cast(
            np.ndarray, np.isfinite(self.leader).all(-1) & np.isfinite(self.followers).all((-1, -2))
        )
        for a in self.leader_aux:
            ok &= np.isfinite(a).all(-1)
        for a in self.follower_aux:
            ok &= np.isfinite(a).all((-1, -2))
        return ok
