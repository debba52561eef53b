"""The velocity-tracking inner loop of a torque-level robot: the paper's ATSMC, eqs. (24)-(27).

In velocity mode a torque-level robot is *plant plus this loop*: every inner step ``dt``
(1 ms) the ATSMC computes the torque (26) that tracks the commanded ``v^d``, and the
dynamics (2)+(22) are integrated with that torque held. The same loop is the leader's inner
controller of the paper's composite scheme (Figure 2), which :mod:`baselines.reference` reuses.

MPC -> ATSMC: ``v^d`` is ramped linearly over the period from ``v^d(k-1)`` to ``v^d(k)``
(eq. (20)); the ramp's slope is ``z''_d`` and ``z^d = int v^d dt`` from ``z(0)``.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from collections.abc import Mapping
from functools import lru_cache
from typing import Any, NamedTuple, Protocol

import numpy as np

import wmrf_env._compiled as _compiled
from wmrf_env.disturbances import (
    ConstantDisturbance,
    CoulombViscous,
    Disturbance,
    GaussianBumps,
    NoDisturbance,
    PaperDisturbance,
    ScaledDisturbance,
    SinusoidDisturbance,
    SumDisturbance,
    split_disturbance,
)
from wmrf_env.dynamics import VEL, Method, Z, step_robot
from wmrf_env.params import PlantParams
from wmrf_env.robots import _kernels
from wmrf_env.robots.atsmc import ATSMC, ATSMCState


@lru_cache(maxsize=64)
def inner_steps(T: float, dt: float) -> int:
    """Number of inner steps per period; ``T / dt`` must be an integer."""
    n = int(round(T / dt))
    if n < 1 or abs(n * dt - T) > 1e-9 * max(T, 1.0):
        raise ValueError(f"dt must divide the period T={T!r} into an integer count, got dt={dt!r}")
    return n


class LeaderLoopState(NamedTuple):
    """Everything the leader's inner loop carries from one period to the next."""

    robot: np.ndarray  # (..., 6) [x, y, theta, x_v, v, w]
    ctrl: ATSMCState
    z_d: np.ndarray  # (..., 2) [x_v^d, theta^d] at the period start
    vd_prev: np.ndarray  # (..., 2) v^d(k-1)


def ramp(v_prev: np.ndarray, v_new: np.ndarray, T: float, tau) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (20): the command ramped linearly over a period ``T`` from ``v^d(k-1)`` to ``v^d(k)``.

    Returns ``(slope, v^d(tau))``: the slope is ``z''_d`` of the ATSMC, ``tau`` the time(s)
    since the period start. The desired position ``z^d = int v^d dt`` is integrated by the
    caller (in closed form over a period here, step by step in a policy acting at ``dt``).
    """
    slope = (v_new - v_prev) / T
    return slope, v_prev + slope * tau


class LogSink(Protocol):
    """Where inner-step records of one log key go: an array, or a sink that drops them."""

    def __setitem__(self, key: Any, value: Any, /) -> None: ...


INNER_LOG_KEYS = ("u", "u_raw", "s", "F_hat", "F_bar", "vel", "vd")


def leader_period(
    loop: LeaderLoopState,
    vd_new: np.ndarray,
    t0: float | np.ndarray,
    T: float,
    atsmc: ATSMC,
    plant: PlantParams,
    disturbance: Disturbance,
    *,
    method: Method = "rk4",
    torque_offset: np.ndarray | None = None,
    actuator_limit: np.ndarray | None = None,
    log: Mapping[str, LogSink] | None = None,
    log_start: int = 0,
    compiled: bool = True,
) -> LeaderLoopState:
    """Run the ATSMC inner loop over one period ``[t0, t0 + T)``, batched.

    Each inner step holds ``u`` and ``F_bar`` over ``dt`` (zero-order hold) and integrates the
    plant (2)+(22) with ``method``. ``torque_offset`` (same shape as ``u``) is added to the
    ATSMC command before the plant (a torque-level residual); the actuator limit of the
    ATSMC config then still applies. ``actuator_limit`` (N, per channel) is the plant's: the
    applied torque is clipped at it whatever the ATSMC knows (``None``: no limit). ``log``
    arrays of shape ``(n_total, ..., 2)`` receive inner-step records at rows
    ``log_start ...``. With ``compiled`` (and the kernels enabled, see
    :mod:`wmrf_env.robots._kernels`), RK4 and a disturbance that
    :func:`compile_disturbance` accepts, the period runs in the compiled kernel, the same
    arithmetic in the same order as the numpy loop below, which stays the reference.
    """
    dt = atsmc.config.dt
    n = inner_steps(T, dt)
    robot, ctrl, z_d0, vd_prev = loop
    t0 = np.asarray(t0, dtype=float)
    # a finite sum means finite states (an overflow to inf only sends it to the numpy loop)
    finite = math.isfinite(np.asarray(robot).sum())
    if compiled and _compiled.ENABLED and method == "rk4" and finite:
        parts = compile_disturbance(disturbance)
        if parts is not None:
            return _compiled_period(
                loop, vd_new, t0, T, n, atsmc, plant, parts,
                torque_offset, actuator_limit, log, log_start,
            )  # fmt: skip
    u_max = atsmc.u_max
    # Everything open-loop over the period is evaluated for all inner times at once.
    tau = (np.arange(n) * dt).reshape((n,) + (1,) * (np.ndim(vd_prev)))
    slope, vd_all = ramp(vd_prev, vd_new, T, tau)  # eq. (20); slope = z''_d
    zd_all = z_d0 + vd_prev * tau + 0.5 * slope * tau * tau
    t_all = t0 + tau[..., 0]
    d_time, d_vel = split_disturbance(disturbance)
    F_time = None if d_time is None else d_time(t_all, vd_all)
    for j in range(n):
        vd = vd_all[j]
        z = robot[..., Z]
        vel = robot[..., VEL]
        out, ctrl = atsmc.control(ctrl, z - zd_all[j], vel - vd, slope)
        u = out.u
        if torque_offset is not None:
            u = u + torque_offset
            if u_max is not None:
                u = np.clip(u, -u_max, u_max)
        if actuator_limit is not None:
            u = np.clip(u, -actuator_limit, actuator_limit)
        if d_vel is None:
            assert F_time is not None  # no velocity-dependent part: all of it is time-only
            F = F_time[j]
        elif F_time is None:
            F = d_vel(t_all[j], vel)
        else:
            F = F_time[j] + d_vel(t_all[j], vel)
        if log is not None:
            r = log_start + j
            log["u"][r] = u
            log["u_raw"][r] = out.u_raw
            log["s"][r] = out.s
            log["F_hat"][r] = ctrl.F_hat
            log["F_bar"][r] = F
            log["vel"][r] = vel
            log["vd"][r] = vd
        robot = step_robot(robot, u, F, dt, plant, method=method)
    z_end = z_d0 + vd_prev * T + 0.5 * slope * T * T
    return LeaderLoopState(robot, ctrl, z_end, np.array(vd_new, dtype=float, copy=True))


class CompiledDisturbance(NamedTuple):
    """A disturbance as the kernel evaluates it: ``(time + coulomb_viscous) * scale``.

    The time-only part is ``terms`` (leaves the kernel evaluates itself: constants,
    sinusoids, Gaussian bumps, the paper's (33) as those three, summed left to right) or,
    for other classes, ``time`` (evaluated by its own class for all inner times of a period
    at once); either may be empty. ``coulomb_viscous`` may be None; ``scale`` is None (1) or
    the batch scale of a :class:`~wmrf_env.disturbances.ScaledDisturbance`.
    """

    time: Disturbance | None
    terms: tuple[Disturbance, ...] | None
    coulomb_viscous: CoulombViscous | None
    scale: np.ndarray | None
    source: Disturbance | None = None  # the time-only part the terms come from


_LEAVES = (ConstantDisturbance, SinusoidDisturbance, GaussianBumps)


def _leaves(d: Disturbance) -> tuple[Disturbance, ...] | None:
    """``d`` as kernel leaves in its own order of summation, or None."""
    if isinstance(d, NoDisturbance):
        return ()
    if isinstance(d, PaperDisturbance):
        return _paper_leaves(d)
    terms = (d,) if isinstance(d, _LEAVES) else d.terms if isinstance(d, SumDisturbance) else ()
    if not terms or not all(isinstance(t, _LEAVES) for t in terms):
        return None
    if any(np.shape(getattr(t, "amp", np.zeros(1)))[-1] == 0 for t in terms):
        return None  # an empty sum of sinusoids or bumps: numpy evaluates it (0)
    return terms


@lru_cache(maxsize=16)
def _paper_leaves(d: PaperDisturbance) -> tuple[Disturbance, ...]:
    """Eq. (33) as kernel leaves: (bias + sin) + bump, the class's order."""
    return (
        ConstantDisturbance(np.full(2, d.bias)),
        SinusoidDisturbance(
            np.full((2, 1), d.sin_amp), np.full((2, 1), d.sin_freq), np.zeros((2, 1))
        ),
        GaussianBumps(
            np.full((2, 1), d.bump_amp), np.array([[d.t_v], [d.t_w]]), np.full((2, 1), d.h)
        ),
    )


#: compile_disturbance's results by the disturbance's id; an entry holds the disturbance (so
#: its id stays its own). Disturbances are frozen: the structure a result describes cannot
#: change, and the parameter arrays it refers to are read at each call.
_COMPILED: OrderedDict[int, tuple[Disturbance, CompiledDisturbance | None]] = OrderedDict()
#: entries kept by each cache of this module; one lock for both (envs may step in threads)
_CACHE_MAX = 32
_CACHE_LOCK = threading.Lock()


def compile_disturbance(dist: Disturbance) -> CompiledDisturbance | None:
    """:func:`_compile_disturbance`, reused for the same disturbance object."""
    with _CACHE_LOCK:
        hit = _COMPILED.get(id(dist))
        if hit is not None and hit[0] is dist:
            _COMPILED.move_to_end(id(dist))
            return hit[1]
    out = _compile_disturbance(dist)
    with _CACHE_LOCK:
        _COMPILED[id(dist)] = (dist, out)
        while len(_COMPILED) > _CACHE_MAX:
            _COMPILED.popitem(last=False)
    return out


def _compile_disturbance(dist: Disturbance) -> CompiledDisturbance | None:
    """``dist`` in the kernel's form (see :class:`CompiledDisturbance`).

    A :class:`~wmrf_env.disturbances.CoulombViscous` term is taken when it comes last in a
    sum (the layout of :func:`~wmrf_env.disturbances.sample_disturbance`) or alone, either
    inside one :class:`~wmrf_env.disturbances.ScaledDisturbance`; other velocity-dependent
    layouts return None (the numpy loop evaluates them). The kernel keeps the classes' order
    of operations (``((t_1 + t_2 + ...) + cv) * scale``).
    """
    scale = None
    if isinstance(dist, ScaledDisturbance):
        scale = dist.scale
        dist = dist.inner
    cv = None
    if isinstance(dist, CoulombViscous):
        cv, dist = dist, NoDisturbance()
    elif isinstance(dist, SumDisturbance) and isinstance(dist.terms[-1], CoulombViscous):
        cv = dist.terms[-1]
        head = dist.terms[:-1]
        dist = NoDisturbance() if not head else head[0] if len(head) == 1 else SumDisturbance(head)
    if dist.velocity_dependent:
        return None
    terms = _leaves(dist)
    return CompiledDisturbance(None if terms is not None else dist, terms, cv, scale, dist)


_NO_LOG = np.empty((0, 0, 2))
_NO_LOGBUF = np.empty((0, 0, 0, 2))
_NO_LEAVES = np.zeros((0, 3), dtype=np.int64)
_NO_TP = np.zeros((1, 2, 1, 3))


def _c_array(a, shape: tuple[int, ...]) -> np.ndarray:
    """``a`` broadcast to ``shape`` as a writable C-contiguous float64 array (one kernel type)."""
    out = np.asarray(a, dtype=float)
    if out.shape == shape and out.flags.c_contiguous and out.flags.writeable:
        return out
    return np.array(np.broadcast_to(out, shape), dtype=float, order="C")


def _pack_terms(terms, batch: tuple[int, ...], B: int) -> tuple[np.ndarray, np.ndarray]:
    """The leaves' kinds and parameters as the kernel reads them: (L, 3) ints, (B, 2, K, 3).

    Each leaf's block holds its K terms per channel: ``(value, 0, 1)`` for a constant,
    ``(amp, freq, phase)`` for sinusoids, ``(amp, centre, width)`` for Gaussian bumps, each
    field broadcast to the batch (copied into one C-contiguous array).
    """
    leaves: list[tuple[int, int, int]] = []
    blocks: list[tuple[Any, ...]] = []
    k0 = 0
    for t in terms:
        fields: tuple[Any, ...]
        if isinstance(t, ConstantDisturbance):
            v = np.asarray(t.value, dtype=float)[..., None]
            fields, kind = (v, 0.0, 1.0), 0
        elif isinstance(t, SinusoidDisturbance):
            fields, kind = (t.amp, t.freq, t.phase), 1
        else:
            fields, kind = (t.amp, t.center, t.width), 2
        K = np.broadcast_shapes(*(np.shape(f) for f in fields))[-1]
        leaves.append((kind, k0, K))
        blocks.append(fields)
        k0 += K
    if not blocks:
        return _NO_LEAVES.copy(), np.zeros((B, 2, 1, 3))
    tp = np.empty((B, 2, k0, 3))
    for (_, lo, K), fields in zip(leaves, blocks):
        for c, f in enumerate(fields):
            tp[:, :, lo : lo + K, c] = np.broadcast_to(f, batch + (2, K)).reshape(B, 2, K)
    return np.array(leaves, dtype=np.int64), tp


#: the parameter fields of each kind of kernel leaf, in :func:`_pack_terms`' order
_LEAF_FIELDS = {
    ConstantDisturbance: ("value",),
    SinusoidDisturbance: ("amp", "freq", "phase"),
    GaussianBumps: ("amp", "center", "width"),
}


def _leaf_fields(terms: tuple[Disturbance, ...]) -> list[tuple[Disturbance, str]]:
    """The leaves' parameter fields ``(leaf, name)``, in :func:`_pack_terms`' order."""
    out: list[tuple[Disturbance, str]] = []
    for t in terms:
        names = _LEAF_FIELDS.get(type(t))
        if names is None:  # a subclass of a leaf
            names = next(v for k, v in _LEAF_FIELDS.items() if isinstance(t, k))
        out.extend((t, n) for n in names)
    return out


def _values(a) -> tuple:
    """An array's values as bytes, with its shape and type: equal iff unchanged."""
    a = np.asarray(a)
    return (a.shape, a.dtype.str, a.tobytes())


def leaf_snapshot(terms) -> tuple[list, tuple, tuple]:
    """``(fields, arrays, values)`` of the leaves' parameters, for :func:`_unchanged`."""
    fields = _leaf_fields(terms)
    arrays = tuple(getattr(leaf, name) for leaf, name in fields)
    return fields, arrays, tuple(map(_values, arrays))


def _unchanged(fields: list, held: tuple, values: tuple) -> bool:
    """Whether the ``fields`` still hold the ``values`` packed (``held``: the arrays then).

    A field that holds the very array packed, read-only and owning its data, is unchanged
    (it cannot be written without making it writeable first; the engine's sampled
    disturbances are such arrays, see :func:`wmrf_env.disturbances.freeze`); any other is
    compared by value.
    """
    for (leaf, name), ref, val in zip(fields, held, values):
        a = getattr(leaf, name)
        if a is ref and isinstance(a, np.ndarray):
            f = a.flags  # frozen: read-only and owning its data
            if f.owndata and not f.writeable:
                continue
        if _values(a) != val:
            return False
    return True


#: packed leaves of the disturbances in use, by the leaves' ids and the batch shape; an entry
#: holds its leaves (so their ids stay theirs), their fields, the arrays the fields held and
#: their values when packed (a disturbance changed in place, by hand or by ``assign_rows`` at
#: a reset, is packed again)
_PACKED: OrderedDict[tuple, tuple] = OrderedDict()


def _pack_terms_cached(terms, batch: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_pack_terms`, reused while the leaves' values are unchanged."""
    key = (tuple(map(id, terms)), batch)
    with _CACHE_LOCK:
        hit = _PACKED.get(key)
    if hit is not None and _unchanged(hit[1], hit[2], hit[3]):
        with _CACHE_LOCK:
            if key in _PACKED:
                _PACKED.move_to_end(key)
        return hit[4]
    fields, arrays, values = leaf_snapshot(terms)
    out = _pack_terms(terms, batch, math.prod(batch))
    for a in out:
        a.flags.writeable = False  # shared between calls: the kernels only read them
    with _CACHE_LOCK:
        _PACKED[key] = (terms, fields, arrays, values, out)
        _PACKED.move_to_end(key)
        while len(_PACKED) > _CACHE_MAX:
            _PACKED.popitem(last=False)
    return out


@lru_cache(maxsize=64)
def _packed_fixed(dist: Disturbance, batch: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_pack_terms` of an immutable disturbance (the paper's (33), none), cached."""
    terms = _leaves(dist)
    assert terms is not None
    out = _pack_terms(terms, batch, math.prod(batch))
    for a in out:
        a.flags.writeable = False  # shared between calls: the kernel only reads them
    return out


@lru_cache(maxsize=256)
def kernel_pars(floats: tuple, ints: tuple) -> tuple[np.ndarray, np.ndarray]:
    """A kernel's scalar parameters as ``(float64, int64)`` arrays, made once per value.

    Read-only: shared between calls (the kernels only read them).
    """
    f, i = np.array(floats, dtype=float), np.array(ints, dtype=np.int64)
    f.flags.writeable = i.flags.writeable = False
    return f, i


def hold_pars(h: float, substeps: int, parts: CompiledDisturbance, mode: int):
    """``(fpars, ipars)`` of :func:`~wmrf_env.robots._kernels.torque_hold_kernel`."""
    cv = parts.coulomb_viscous
    return kernel_pars(
        (h, 1.0 if cv is None else cv.v_eps),
        (substeps, mode, cv is not None, parts.scale is not None),
    )


def period_pars(atsmc: ATSMC, parts: CompiledDisturbance, n: int, has_offset: bool, mode: int):
    """``(fpars, ipars)`` of :func:`~wmrf_env.robots._kernels.leader_period_kernel`."""
    cfg, cv = atsmc.config, parts.coulomb_viscous
    umax = (np.inf, np.inf) if atsmc.u_max is None else atsmc.u_max
    return kernel_pars(
        (cfg.dt, cfg.boundary_layer, 1.0 if cv is None else cv.v_eps, *map(float, umax)),
        (n, cfg.adaptation, _kernels.AW_MODES[cfg.anti_windup], atsmc.u_max is not None,
         has_offset, mode, cv is not None, parts.scale is not None),
    )  # fmt: skip


def fill_columns(inp: np.ndarray, batch: tuple[int, ...], a, lo: int, w: int) -> None:
    """Columns ``lo:lo + w`` of a kernel's packed ``inp`` (B, k): ``a`` per robot or shared."""
    if type(a) is float:  # one value for every robot
        inp[:, lo : lo + w] = a
        return
    a = np.asarray(a, dtype=float)
    try:
        if w == 1:
            inp[:, lo] = a.reshape(-1) if a.ndim else a
        else:
            inp[:, lo : lo + w] = a.reshape(-1, w) if a.ndim > 1 else a
    except ValueError:  # partly broadcast batch axes
        shape = batch + (w,) if w > 1 else batch
        inp[:, lo : lo + w] = np.broadcast_to(a, shape).reshape(len(inp), w)


def scale_and_friction_columns(
    inp: np.ndarray, batch: tuple[int, ...], parts: CompiledDisturbance, lo: int
) -> None:
    """Columns ``lo`` (the batch scale) and ``lo + 1 : lo + 5`` (Coulomb, viscous) of ``inp``."""
    fill_columns(inp, batch, 1.0 if parts.scale is None else parts.scale, lo, 1)
    inp[:, lo + 1 : lo + 5] = 0.0
    if parts.coulomb_viscous is not None:
        fill_columns(inp, batch, parts.coulomb_viscous.coulomb, lo + 1, 2)
        fill_columns(inp, batch, parts.coulomb_viscous.viscous, lo + 3, 2)


def packed_disturbance(
    parts: CompiledDisturbance, batch: tuple[int, ...], n: int, time_only
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The kernels' time-only disturbance: ``(F_time, leaves, tp, time mode)``.

    Leaves the kernel evaluates (mode 2), or for a class it does not know the values
    ``time_only()`` returns for the ``n`` steps (shape ``(n,) + batch + (2,)``, mode 1), or
    none (mode 0).
    """
    if parts.terms is not None:
        if isinstance(parts.source, (PaperDisturbance, NoDisturbance)):
            leaves, tp = _packed_fixed(parts.source, batch)
        else:
            leaves, tp = _pack_terms_cached(parts.terms, batch)
        return _NO_LOG, leaves, tp, 2 if len(leaves) else 0
    if parts.time is not None:  # a class the kernel does not know: evaluated by numpy
        F = _c_array(time_only(), (n,) + batch + (2,)).reshape(n, math.prod(batch), 2)
        return F, _NO_LEAVES, _NO_TP, 1
    return _NO_LOG, _NO_LEAVES, _NO_TP, 0


def _compiled_period(
    loop, vd_new, t0, T, n, atsmc, plant, parts,
    torque_offset, actuator_limit, log, log_start,
) -> LeaderLoopState:  # fmt: skip
    """:func:`leader_period` by :func:`~wmrf_env.robots._kernels.leader_period_kernel`."""
    robot0, ctrl, z_d0, vd_prev = loop
    batch = robot0.shape[:-1]
    B = math.prod(batch)
    slope = (np.asarray(vd_new, dtype=float) - vd_prev) / T  # eq. (20), as ramp()
    cfg = atsmc.config
    state = np.empty((B, 10))
    state[:, 0:6] = np.reshape(robot0, (B, 6))
    state[:, 6:8] = np.reshape(ctrl.E, (-1, 2))
    state[:, 8:10] = np.reshape(ctrl.F_hat, (-1, 2))
    inp = np.empty((B, 19))

    def col(a, lo: int, w: int) -> None:
        fill_columns(inp, batch, a, lo, w)

    col(z_d0, 0, 2)
    col(vd_prev, 2, 2)
    col(slope, 4, 2)
    col(0.0 if torque_offset is None else torque_offset, 6, 2)
    col(np.inf if actuator_limit is None else actuator_limit, 8, 2)
    col(plant.d, 10, 1)
    col(plant.inertia_diag, 11, 2)
    col(t0, 13, 1)
    scale_and_friction_columns(inp, batch, parts, 14)

    def time_only() -> np.ndarray:
        tau = (np.arange(n) * cfg.dt).reshape((n,) + (1,) * np.ndim(vd_prev))
        return parts.time(t0 + tau[..., 0], vd_prev + slope * tau)

    F_time, leaves, tp, mode = packed_disturbance(parts, batch, n, time_only)
    fpars, ipars = period_pars(atsmc, parts, n, torque_offset is not None, mode)
    sinks: list[Any] = []  # arrays, or sinks with a shape
    idx = [-1] * len(_kernels.LOG_KEYS)
    if log is not None:
        for i, k in enumerate(_kernels.LOG_KEYS):
            sink = log[k]
            if not getattr(sink, "drops_records", False):
                idx[i] = len(sinks)
                sinks.append(sink)
    logidx = np.array(idx, dtype=np.int64)
    logbuf = np.empty((len(sinks), n, B, 2)) if sinks else _NO_LOGBUF
    _kernels.leader_period_kernel(
        state, inp, atsmc.kernel_gains, fpars, ipars, F_time, leaves, tp, logbuf, logidx
    )
    for slot, sink in enumerate(sinks):
        sink[log_start : log_start + n] = logbuf[slot].reshape((n,) + sink.shape[1:])
    robot = state[:, 0:6].copy()
    E, F_hat = state[:, 6:8].copy(), state[:, 8:10].copy()
    z_end = z_d0 + vd_prev * T + 0.5 * slope * T * T
    return LeaderLoopState(
        robot.reshape(batch + (6,)),
        ATSMCState(E.reshape(batch + (2,)), F_hat.reshape(batch + (2,))),
        z_end,
        np.array(vd_new, dtype=float),
    )
