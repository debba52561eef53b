"""Running one benchmark cell (a controller on a scenario's seeds) and planning cells.

A cell runs every seed of its scenario as one batch of :class:`~wmrf_env.vector.FormationVectorEnv`
envs (so its result does not depend on where it runs) and returns a JSON-able dict.
:func:`run_cell` never raises: a controller that raises fails the whole cell (``status =
"error"``, every episode ``failed``); one that diverges or returns non-finite actions fails
that episode only.
"""

from __future__ import annotations

import hashlib
import json
import time
import traceback
from dataclasses import asdict, dataclass

import numpy as np

from baselines.mpc import MPCConfig
from wmrf_env import __version__
from wmrf_env._io import jsonable
from wmrf_env.bench.controllers import ControllerSpec, build
from wmrf_env.bench.metrics import episode_metrics, floor_failure
from wmrf_env.bench.suites import Scenario, get_suite, suite_hash
from wmrf_env.comm import LeaderLink
from wmrf_env.dynamics import POSE, VEL, XY
from wmrf_env.formation import formation_to_pose
from wmrf_env.interface import StateLayout
from wmrf_env.loop import run_batch
from wmrf_env.vector import FormationVectorEnv

LEADER = StateLayout(0).leader  # the leader's block of the global state


@dataclass(frozen=True)
class Cell:
    suite: str  # suite id, e.g. "standard-v1"
    scenario: str
    controller: ControllerSpec
    seeds: tuple
    seconds: float
    key: str = ""

    @property
    def file_name(self) -> str:
        return f"{self.controller.name}__{self.scenario}.json"


def make_cell(suite, scenario: Scenario, spec: ControllerSpec, seeds, seconds) -> Cell:
    """A cell with its resume key: a hash of everything that determines its result."""
    material = {
        "suite": suite.id,
        "suite_hash": suite_hash(suite),
        "scenario": scenario.name,
        "controller": spec.fingerprint(),
        "seeds": list(seeds),
        "seconds": float(seconds),
        "package": __version__,
    }
    key = hashlib.sha256(json.dumps(material, sort_keys=True).encode()).hexdigest()
    return Cell(suite.id, scenario.name, spec, tuple(seeds), float(seconds), key)


class Measurement:
    """What the controllers read: the true state plus sensor noise, and the leader's link.

    Noise (std ``state_noise`` on ``[x, y]``, ``theta`` and ``[v, w]`` of every robot) is
    drawn from one Generator per episode, seeded from the episode seed, so a cell is
    reproducible. The followers' copy of the leader comes over the scenario's link
    (:class:`~wmrf_env.comm.LeaderLink`: the measured leader state, ``comm_delay`` late, with
    the scenario's jitter and dropout, drawn from a second Generator per episode); ``age`` is
    how old each episode's held packet is (s).
    """

    def __init__(self, scenario: Scenario, cfg, seeds) -> None:
        R = 1 + cfg.n_followers
        sp, sh, sv = scenario.state_noise
        self.sigma = np.tile([sp, sp, sh, sv, sv], R)
        self.cols = (6 * np.arange(R)[:, None] + np.array([0, 1, 2, 4, 5])).ravel()
        self.noisy = bool(np.any(self.sigma > 0))
        self.rngs = [np.random.default_rng([int(s), 0x5E45]) for s in seeds]
        self.link_rngs = [np.random.default_rng([int(s), 0x11CC]) for s in seeds]
        link = scenario.link()
        self.link = None if link.perfect else LeaderLink(link, cfg.resolved_step_dt, len(seeds), 6)
        self.age = np.zeros(len(seeds))
        self._started = False

    def __call__(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m = state
        if self.noisy:
            m = state.copy()
            noise = np.stack([g.normal(0.0, 1.0, self.cols.size) for g in self.rngs])
            m[:, self.cols] += noise * self.sigma
        if self.link is None:
            return m, m
        fv = m.copy()
        if not self._started:
            for b, g in enumerate(self.link_rngs):
                self.link.reset(g, [b], m[b, LEADER])
            self._started = True
            fv[:, LEADER] = self.link.held
        else:
            fv[:, LEADER] = self.link.send(m[:, LEADER])
        self.age = self.link.age
        return m, fv


def _simulate(cell: Cell) -> tuple[list[dict], dict]:
    suite = get_suite(cell.suite)
    sc = suite.scenario(cell.scenario)
    cfg = sc.env_config(cell.seconds)
    seeds = list(cell.seeds)
    B, n, K = len(seeds), cfg.n_followers, cfg.max_steps
    R = 1 + n
    venv = FormationVectorEnv(B, view="formation", autoreset_mode="next_step", config=cfg)
    obs, _ = venv.reset(seed=seeds)
    agent = build(cell.controller, cfg, B)
    agent.reset()
    meas = Measurement(sc, cfg, seeds)
    eng = venv.task.engine
    rec = {
        "e": np.zeros((K, B, 3)),
        "u": np.zeros((K, B, 2)),
        "F": np.zeros((K, B, 2)),
        "F_hat": np.zeros((K, B, 2)),
        "p": np.zeros((K, B, R, 2)),
        "vel": np.zeros((K, B, R, 2)),
        "X": np.zeros((K, B, n, 3)),
        "pd": np.zeros((K, B, n, 2)),
    }
    has_est = True
    true_d = np.broadcast_to(np.asarray(eng.leader_d(), dtype=float).reshape(-1), (B,))

    def act(k: int, obs) -> np.ndarray:
        nonlocal has_est
        s_meas, fview = meas(venv.full_state())
        agent.observe_link(meas.age)
        if agent.privileged:  # a non-deployable bound: the simulator's true values
            agent.give_privileged(true_d, rec["F"][k - 1] if k else np.zeros((B, 2)))
        a = agent.act(s_meas, fview, obs)
        est = agent.estimate()
        if est is None:
            has_est = False
        else:
            rec["F_hat"][k] = est
        return a

    def record(k: int, info: dict, alive: np.ndarray) -> None:
        rec["e"][k] = info["tracking_error"]
        rec["u"][k] = info["applied_input"]
        rec["F"][k] = info["disturbance"]
        rec["p"][k, :, 0] = eng.leader[:, XY]
        rec["vel"][k, :, 0] = eng.leader[:, VEL]
        if n:
            rec["p"][k, :, 1:] = eng.followers[..., XY]
            rec["vel"][k, :, 1:] = eng.followers[..., VEL]
            rec["X"][k] = eng.formation()
            pd = formation_to_pose(eng.leader[:, None, POSE], eng.slots, eng.leader_d())
            rec["pd"][k] = pd[..., XY]

    book = run_batch(venv.step, act, obs, B, K, record)
    failed, reasons, length = book.failed, book.reasons, book.length
    qp = agent.qp_records(B)
    bounds = _mpc_bounds()
    dt = cfg.resolved_step_dt
    episodes = []
    for b, seed in enumerate(seeds):
        L = int(length[b])
        t = (np.arange(L) + 1) * dt
        sl = slice(0, L)
        if L == 0:  # failed before its first step
            m = floor_failure({}, cfg.max_tracking_error, cell.seconds)
            m.update(failure_reason=reasons[b], seed=int(seed), steps=0)
            episodes.append(jsonable(m))
            continue
        m = episode_metrics(
            t=t,
            skip=min(sc.skip_seconds, 0.5 * cell.seconds),
            leader_error=rec["e"][sl, b],
            u=rec["u"][sl, b],
            u_max=np.asarray(cfg.u_max),
            F=rec["F"][sl, b],
            F_hat=rec["F_hat"][sl, b] if has_est else None,
            positions=rec["p"][sl, b],
            desired_positions=rec["pd"][sl, b],
            velocities=rec["vel"][sl, b],
            formation=rec["X"][sl, b],
            slots=eng.slots,
            bounds=bounds,
            failed=bool(failed[b]),
            fail_floor=cfg.max_tracking_error,
            qp_times=np.asarray(qp[b][0]) if qp else None,
            fallbacks=qp[b][1] if qp else 0,
            seconds=cell.seconds,
        )
        m["failure_reason"] = reasons[b]
        m["seed"] = int(seed)
        m["steps"] = L
        episodes.append(jsonable(m))
    return episodes, {"n_followers": n, "step_dt": dt}


def _mpc_bounds() -> dict:
    """The MPC's input box (15) and output box (18), for ``constraint_violation``."""
    c = MPCConfig()
    return {
        "v": c.v_bounds,
        "w": c.w_bounds,
        "rho": c.rho_bounds,
        "psi_dev": c.psi_dev_max,
        "beta": c.beta_bounds,
    }


def failed_cell(cell: Cell, error: str, wall: float = 0.0) -> dict:
    """The record of a cell whose controller raised: every episode failed."""
    try:
        floor = get_suite(cell.suite).scenario(cell.scenario).env_config().max_tracking_error
    except Exception:  # noqa: BLE001 - the suite itself may be what failed
        floor = 5.0
    eps = []
    for seed in cell.seeds:
        m = floor_failure({}, floor, cell.seconds)
        m.update(seed=int(seed), steps=0, failure_reason=error.splitlines()[0][:200])
        eps.append(jsonable(m))
    return _record(cell, "error", eps, {}, wall, error)


def _record(cell: Cell, status: str, eps, meta, wall, error=None) -> dict:
    return {
        "key": cell.key,
        "suite": cell.suite,
        "scenario": cell.scenario,
        "controller": cell.controller.name,
        "controller_spec": asdict(cell.controller),
        "seeds": list(cell.seeds),
        "seconds": cell.seconds,
        "status": status,
        "error": error,
        "meta": meta,
        "wall_s": round(wall, 3),
        "episodes": eps,
    }


def run_cell(cell: Cell) -> dict:
    """Run one cell; never raises (see the module docstring)."""
    t0 = time.perf_counter()
    try:
        eps, meta = _simulate(cell)
    except Exception as e:  # noqa: BLE001 - a failing controller must not stop the bench
        tb = traceback.format_exc(limit=4)
        return failed_cell(cell, f"{type(e).__name__}: {e}\n{tb}", time.perf_counter() - t0)
    return _record(cell, "ok", eps, meta, time.perf_counter() - t0)
