"""Prepared compiled steps of the built-in robot models: three kernel calls per role and step.

A model's ``step`` packs its kernel's inputs anew at every call (a few dozen small numpy
operations around a kernel of a few microseconds at B = 1). A :class:`RolePlan` packs what
stays fixed over an episode once (the disturbance's parameter arrays, the kernel's scalar
parameters, the constant plant and limit columns) and keeps references to the arrays that
may change in place between steps (per-robot plant arrays, a disturbance's batch scale and
friction coefficients). At each step :func:`~wmrf_env.robots._kernels.role_pack_kernel`
fills the model kernel's inputs from them, the model's own kernel runs, and
:func:`~wmrf_env.robots._kernels.role_finish_kernel` unpacks its results, the step means
and the finiteness check. The same kernels run on the same values as in the model's
``step``, so the results are the same to the bit (``tests/test_plans.py``).

A plan holds for the plant, disturbance and batch shape it was made for while the objects
it read are still in place: :meth:`RolePlan.valid` checks their identities and, for the
disturbance's packed parameters and the arrays it copied, that they are unchanged (the
packed parameters as the kernels' caches check them, see
:func:`~wmrf_env.robots.velocity_loop._unchanged`). The engine makes a new plan otherwise.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

import wmrf_env._compiled as _compiled
from wmrf_env.disturbances import Disturbance, NoDisturbance, PaperDisturbance
from wmrf_env.robots import _kernels
from wmrf_env.robots.base import Plant, RobotStep
from wmrf_env.robots.kinematic import KinematicRobot
from wmrf_env.robots.torque import TorqueRobot
from wmrf_env.robots.velocity_loop import (
    _NO_LEAVES,
    _NO_LOG,
    _NO_LOGBUF,
    _NO_TP,
    _unchanged,
    _values,
    compile_disturbance,
    hold_pars,
    inner_steps,
    leaf_snapshot,
    packed_disturbance,
    period_pars,
)
from wmrf_env.robots.velocity_tracked import VelocityTrackedRobot

_NONE2 = np.zeros((0, 2))
_NONE1 = np.zeros(0)
_NO_GAINS = np.zeros((8, 2))
_NO_LOGIDX = np.full(7, -1, dtype=np.int64)


class NoPlan(Exception):
    """A model, plant or disturbance a plan does not take (the model's ``step`` runs)."""


class _Packed(NamedTuple):
    """A compiled disturbance as the kernels read it, with what a plan checks of it."""

    F_time: np.ndarray
    leaves: np.ndarray
    tp: np.ndarray
    leaf_check: tuple | None  # _unchanged's (fields, held, values) of the packed leaves
    scale: np.ndarray | None
    coul: np.ndarray | None
    visc: np.ndarray | None


def _pack(dist: Disturbance, shape: tuple[int, ...], n: int, checks: list) -> tuple:
    """``(parts, time mode, _Packed)`` of ``dist`` for ``n`` steps (raises NoPlan)."""
    parts = compile_disturbance(dist)
    if parts is None:
        raise NoPlan("a velocity-dependent disturbance the kernels do not take")
    if parts.terms is None and parts.time is not None:
        raise NoPlan("a time-only disturbance class the kernels do not know")
    F_time, leaves, tp, mode = packed_disturbance(parts, shape, n, None)
    leaf_check = None
    if parts.terms is not None and not isinstance(parts.source, (PaperDisturbance, NoDisturbance)):
        leaf_check = leaf_snapshot(parts.terms)
    scale = coul = visc = None
    if parts.scale is not None:  # compile_disturbance took dist.scale
        scale = _source(dist, "scale", parts.scale, shape, 1, checks)
    cv = parts.coulomb_viscous
    if cv is not None:
        coul = _source(cv, "coulomb", cv.coulomb, shape, 2, checks)
        visc = _source(cv, "viscous", cv.viscous, shape, 2, checks)
    return parts, mode, _Packed(F_time, leaves, tp, leaf_check, scale, coul, visc)


def _source(owner: Any, name: str, value: Any, shape: tuple[int, ...], w: int, checks: list):
    """``value`` as a (M,) or (M, w) float64 array the kernel reads at every call.

    A writeable float64 C-contiguous array of the batch shape is used in place (a view:
    changes made in place reach the kernel). A Python float or a read-only array owning its
    data is copied once, broadcast (the kernels then see writeable arrays only: one compiled
    signature); a copied array's values are compared at every step (it may be made
    writeable and changed). Anything else raises :class:`NoPlan`. ``checks`` gets
    ``(owner, name, array, values)``: the attribute must still hold the array (``owner``
    None: nothing to look up), with those values (None: not compared).
    """
    full = shape + ((w,) if w > 1 else ())
    M = math.prod(shape)
    rows = (M, w) if w > 1 else (M,)
    if isinstance(value, np.ndarray):
        if value.flags.writeable:
            if value.dtype == np.float64 and value.shape == full and value.flags.c_contiguous:
                checks.append((owner, name, value, None))
                return value.reshape(rows)
            raise NoPlan(f"{name} of shape {value.shape}")
        if not value.flags.owndata:
            raise NoPlan(f"{name}: a read-only view")
        checks.append((owner, name, value, _values(value)))
        return np.array(np.broadcast_to(value, full), dtype=float, order="C").reshape(rows)
    if type(value) is float:
        return np.full(rows, value)
    raise NoPlan(f"{name} of type {type(value).__name__}")


class RolePlan:
    """The prepared step of one role's robots (see the module docstring)."""

    def __init__(
        self,
        kind: int,
        model,
        plant: Plant,
        dist: Disturbance,
        shape: tuple[int, ...],
        has_offset: bool,
        *,
        T: float,
        checks: list,
        d: np.ndarray,
        P: np.ndarray,
        alim: np.ndarray,
        fpars: np.ndarray,
        ipars: np.ndarray,
        packed: _Packed | None = None,
        gains: np.ndarray = _NO_GAINS,
        width: int = 0,
        logbuf: np.ndarray = _NO_LOGBUF,
        logidx: np.ndarray = _NO_LOGIDX,
    ) -> None:
        self.kind, self.model, self.plant, self.dist, self.shape = kind, model, plant, dist, shape
        self.has_offset = has_offset
        M = self.M = math.prod(shape)
        self.T = float(T)
        self.checks = checks
        pk = packed or _Packed(_NO_LOG, _NO_LEAVES, _NO_TP, None, None, None, None)
        self.leaf_check = pk.leaf_check
        self.rint = np.array(
            [kind, math.prod(shape[1:]), has_offset, pk.scale is not None, pk.coul is not None],
            dtype=np.int64,
        )
        self.args = (
            d, P,
            _NONE1 if pk.scale is None else pk.scale,
            _NONE2 if pk.coul is None else pk.coul,
            _NONE2 if pk.visc is None else pk.visc,
        )  # fmt: skip
        self.alim = alim
        self.kpars = (gains, fpars, ipars, pk.F_time, pk.leaves, pk.tp)
        self.inp = np.empty((M, width)) if width else _NONE2
        self.state = np.empty((M, 10)) if kind == _kernels.ROLE_VELOCITY else _NONE2
        self.logbuf, self.logidx = logbuf, logidx
        self.substeps = int(ipars[0])  # the kinematic kernel's substeps (an int, as its callers')

    def valid(self, model, plant: Plant, dist: Disturbance, shape, has_offset: bool) -> bool:
        """Whether this plan still holds for a step with these inputs."""
        if (
            model is not self.model
            or plant is not self.plant
            or dist is not self.dist
            or shape != self.shape
            or has_offset != self.has_offset
        ):
            return False
        for owner, name, held, values in self.checks:
            if owner is not None and getattr(owner, name) is not held:
                return False
            if values is not None and _values(held) != values:
                return False
        lc = self.leaf_check
        return lc is None or _unchanged(*lc)

    def run(
        self,
        robot: np.ndarray,
        aux: tuple,
        command: np.ndarray,
        t: np.ndarray,
        offset: np.ndarray | None,
        ok: np.ndarray,
    ) -> RobotStep | None:
        """The model's step of ``robot`` (the plan's batch shape) from ``command``.

        ``t`` holds one start time per env (the first axis of the batch shape);
        ``ok[env]`` is cleared where anything carried is not finite after
        the step. None (nothing done) where the sum of a torque-level robot's states is not
        finite (the models then take their numpy loops).
        """
        kind, shape, M = self.kind, self.shape, self.M
        if kind != _kernels.ROLE_KINEMATIC and not math.isfinite(robot.sum()):
            return None  # the models' own rule (hold_torque, leader_period): the numpy loop
        o_robot = np.empty(shape + (6,))
        o_u, o_F = np.empty(shape + (2,)), np.empty(shape + (2,))
        velocity = kind == _kernels.ROLE_VELOCITY
        if velocity:
            E, F_hat, z_d, vd_prev = (_c(a).reshape(M, 2) for a in aux)
            new = tuple(np.empty(shape + (2,)) for _ in range(4))
            outs = tuple(a.reshape(M, 2) for a in new)
        else:
            E = F_hat = z_d = vd_prev = _NONE2
            outs = (_NONE2,) * 4
        r2, c2 = _c(robot).reshape(M, 6), _c(command).reshape(M, 2)
        o_r2, o_u2, o_F2 = o_robot.reshape(M, 6), o_u.reshape(M, 2), o_F.reshape(M, 2)
        off = _NONE2 if offset is None else offset.reshape(M, 2)
        _kernels.role_pack_kernel(
            self.rint, self.T, r2, c2, E, F_hat, z_d, vd_prev, t, *self.args, off, self.alim,
            self.inp, self.state, o_r2, o_u2,
        )  # fmt: skip
        gains, fpars, ipars, F_time, leaves, tp = self.kpars
        if kind == _kernels.ROLE_TORQUE:
            _kernels.torque_hold_kernel(o_r2, self.inp, fpars, ipars, F_time, leaves, tp, o_F2)
        elif kind == _kernels.ROLE_VELOCITY:
            _kernels.leader_period_kernel(
                self.state, self.inp, gains, fpars, ipars, F_time, leaves, tp,
                self.logbuf, self.logidx,
            )  # fmt: skip
        else:
            _kernels.kinematic_robot_kernel(o_r2, c2, self.T, self.args[0], self.substeps)
        _kernels.role_finish_kernel(
            self.rint, self.T, c2, z_d, vd_prev, self.inp, self.state, self.logbuf, o_r2,
            *outs, o_u2, o_F2, ok,
        )  # fmt: skip
        new_aux = type(aux)(*new) if velocity else aux
        return RobotStep(o_robot, new_aux, o_u, o_F)


def _c(a: np.ndarray) -> np.ndarray:
    """``a`` as a C-contiguous float64 array (one compiled signature for every input layout)."""
    return np.ascontiguousarray(a, dtype=float)


def _plant_sources(plant: Plant, shape: tuple[int, ...], checks: list):
    return (
        _source(plant, "d", plant.d, shape, 1, checks),
        _source(plant, "inertia_diag", plant.inertia_diag, shape, 2, checks),
    )


def _limit(limit, shape: tuple[int, ...]) -> np.ndarray:
    """A (2,) limit (None: none) as the kernel's (M, 2) rows (inf where none)."""
    lim = np.full(2, np.inf) if limit is None else np.asarray(limit, dtype=float)
    return np.array(np.broadcast_to(lim, (math.prod(shape), 2)), order="C")


def torque_plan(model, plant: Plant, dist: Disturbance, shape, dt: float, has_offset: bool):
    """The plan of :class:`~wmrf_env.robots.torque.TorqueRobot` (``hold_torque``'s kernel)."""
    substeps = model.settings.physics_substeps
    h = dt / substeps
    checks: list = []
    parts, mode, packed = _pack(dist, shape, substeps, checks)
    fpars, ipars = hold_pars(h, substeps, parts, mode)
    d, P = _plant_sources(plant, shape, checks)
    return RolePlan(
        _kernels.ROLE_TORQUE, model, plant, dist, shape, has_offset, T=dt, checks=checks,
        d=d, P=P, alim=_limit(model.settings.u_max, shape), fpars=fpars, ipars=ipars, packed=packed,
        width=12,
    )  # fmt: skip


def velocity_plan(model, plant: Plant, dist: Disturbance, shape, dt: float, has_offset: bool):
    """The plan of :class:`~wmrf_env.robots.velocity_tracked.VelocityTrackedRobot`."""
    atsmc = model.loop
    n = inner_steps(dt, atsmc.config.dt)
    checks: list = []
    parts, mode, packed = _pack(dist, shape, n, checks)
    fpars, ipars = period_pars(atsmc, parts, n, has_offset, mode)
    d, P = _plant_sources(plant, shape, checks)
    M = math.prod(shape)
    logidx = np.full(len(_kernels.LOG_KEYS), -1, dtype=np.int64)
    logidx[_kernels.LOG_KEYS.index("u")] = 0
    logidx[_kernels.LOG_KEYS.index("F_bar")] = 1
    return RolePlan(
        _kernels.ROLE_VELOCITY, model, plant, dist, shape, has_offset, T=dt, checks=checks,
        d=d, P=P, alim=_limit(model.limit, shape), fpars=fpars, ipars=ipars, packed=packed,
        gains=atsmc.kernel_gains, width=19, logbuf=np.empty((2, n, M, 2)), logidx=logidx,
    )  # fmt: skip


def kinematic_plan(model, plant: Plant, dist: Disturbance, shape, dt: float, has_offset: bool):
    """The plan of :class:`~wmrf_env.robots.kinematic.KinematicRobot` (no force input)."""
    if has_offset:
        raise NoPlan("a kinematic robot has no torque input")
    checks: list = []
    d = _source(plant, "d", plant.d, shape, 1, checks)
    fpars = np.array([float(dt)])
    ipars = np.array([int(model.settings.kinematic_substeps)], dtype=np.int64)
    return RolePlan(
        _kernels.ROLE_KINEMATIC, model, plant, dist, shape, False, T=dt, checks=checks, d=d,
        P=_NONE2, alim=_NONE2, fpars=fpars, ipars=ipars,
    )  # fmt: skip


def role_plan(
    model, plant: Plant, dist: Disturbance, shape: tuple[int, ...], dt: float, has_offset: bool
) -> RolePlan | None:
    """The plan of a built-in robot model's step, or None (its ``step`` runs).

    Only the exact built-in classes have one (a subclass may change ``step``), and only with
    the kernels enabled.
    """
    build = _BUILDERS.get(type(model))
    if build is None or not _compiled.ENABLED:
        return None
    try:
        return build(model, plant, dist, shape, dt, has_offset)
    except NoPlan:
        return None


_BUILDERS = {
    TorqueRobot: torque_plan,
    VelocityTrackedRobot: velocity_plan,
    KinematicRobot: kinematic_plan,
}

__all__ = ["NoPlan", "RolePlan", "kinematic_plan", "role_plan", "torque_plan", "velocity_plan"]
