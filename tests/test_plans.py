"""The engine's prepared role steps (wmrf_env.robots.plans) against the robot models' steps.

Oracle: the same envs with the plans switched off (``wmrf_env.engine.role_plan`` returning
None makes the engine call each robot model's ``step``, itself tested against the numpy
reference in ``test_kernels.py``): states, observations, rewards, terminations, the models'
carried state and the step means must be equal to the bit.
"""

from __future__ import annotations

import numpy as np
import pytest

import wmrf_env.engine as engine_mod
from wmrf_env import _compiled
from wmrf_env.config import make_config
from wmrf_env.disturbances import ConstantDisturbance, Disturbance, ScaledDisturbance
from wmrf_env.params import RobotParams
from wmrf_env.robots import ROBOT_MODELS, TorqueRobot
from wmrf_env.robots.plans import RolePlan, role_plan
from wmrf_env.vector import FormationVectorEnv

pytestmark = pytest.mark.skipif(not _compiled.ENABLED, reason="kernels off (numba or env var)")

TORQUE = dict(leader_action="torque", follower_action="torque", follower_dynamics="torque")
CONFIGS = {
    "random": dict(preset="random"),
    "paper": dict(preset="paper"),
    # torque followers, every robot disturbed, Coulomb/viscous friction, per-robot plants
    "realistic": dict(preset="realistic"),
    "torque": dict(preset="random", **TORQUE),
    "velocity_tracked_followers": dict(
        preset="realistic", follower_action="velocity", follower_dynamics="torque"
    ),
    "four_followers": dict(preset="random", leader_action="torque", n_followers=4),
}


def _record(env, out: list, o, r, te, tr, info) -> None:
    eng = env.task.engine
    arrays = [o, r, te, tr, eng.t, eng.k, eng.leader, eng.followers, *eng.stats]
    arrays += [*eng.leader_aux, *eng.follower_aux]
    arrays += [info[k] for k in ("tracking_error", "disturbance", "applied_input", "F_hat")]
    out.extend(np.asarray(a).tobytes() for a in arrays)


def _rollout(monkeypatch, kw: dict, B: int, steps: int, planned: bool, hook=None):
    """Random actions (some beyond the box) with resets; the recorded bytes and the plans."""
    if not planned:
        monkeypatch.setattr(engine_mod, "role_plan", lambda *a, **k: None)
    cfg = make_config(**{**kw, "episode_seconds": 3.0})
    env = FormationVectorEnv(B, config=cfg)
    env.reset(seed=7)
    rng = np.random.default_rng(1)
    eng = env.task.engine
    out: list = []
    for k in range(steps):
        if hook is not None:
            hook(k, env)
        if eng.leader_model.force_input and k % 9 == 4:
            eng.set_torque_offset(rng.uniform(-5.0, 5.0, (B, 2)))
        step = env.step(rng.uniform(-1.2, 1.2, env.action_space.shape))
        _record(env, out, *step)
    monkeypatch.setattr(engine_mod, "role_plan", role_plan)
    return out, {role: p for role, (_, p) in eng._plans.items()}


def _same(a: list, b: list) -> bool:
    return len(a) == len(b) and all(x == y for x, y in zip(a, b))


@pytest.mark.parametrize("B", [1, 3])
@pytest.mark.parametrize("name", list(CONFIGS))
def test_planned_steps_are_the_robot_models_steps_to_the_bit(monkeypatch, name, B):
    """Two and a half episodes (resets in between, torque offsets on force-input leaders)."""
    kw = CONFIGS[name]
    generic, none = _rollout(monkeypatch, kw, B, 75, planned=False)
    planned, plans = _rollout(monkeypatch, kw, B, 75, planned=True)
    assert set(none.values()) == {None}  # the oracle run used no plan
    assert all(isinstance(plans[r], RolePlan) for r in ("leader", "follower"))  # plans ran
    assert _same(planned, generic)


def test_a_step_to_a_non_finite_state_is_put_back_as_without_plans(monkeypatch):
    """Rows whose step overflows keep their state and time (and terminate as non-finite)."""

    def blow(k, env):
        eng = env.task.engine
        if k in (5, 11):
            eng.leader[1, 4] = 1.7e308  # finite, but the step overflows
            eng.followers[2, 0, 4] = 1.7e308

    def run(planned):
        with np.errstate(over="ignore", invalid="ignore"):  # numpy's own overflow warnings
            out, _ = _rollout(monkeypatch, CONFIGS["realistic"], 4, 16, planned, hook=blow)
        return out

    generic = run(False)
    planned = run(True)
    assert _same(planned, generic)
    env = FormationVectorEnv(4, config=make_config(preset="realistic", episode_seconds=3.0))
    env.reset(seed=7)
    env.task.engine.leader[1, 4] = 1.7e308
    t0 = env.task.engine.t.copy()
    with np.errstate(over="ignore", invalid="ignore"):
        *_, info = env.step(np.zeros(env.action_space.shape))
    assert info["termination_reason"][1] == "non_finite_state"  # the oracle's premise: it blew up
    assert env.task.engine.t[1] == t0[1] and env.task.engine.t[0] > t0[0]


def test_plans_follow_what_changes_between_steps(monkeypatch):
    """Per-robot plant arrays and the batch scale changed in place, a disturbance parameter
    changed in place (writeable again), a reset of one env (``assign_rows`` puts new frozen
    parameter and friction arrays in place), a new disturbance object: each acts at the next
    step, as on the models' own path."""

    def change(k, env):
        eng = env.task.engine
        if k == 4:
            eng.leader_plant.d[0] = 0.2  # read at every step
            eng.leader_plant.inertia_diag[1, 0] = 9.0
        if k == 8:
            eng.leader_dist.scale[:] = [0.5, 2.0]
        if k == 12:
            const = eng.leader_dist.inner.terms[0]
            const.value.flags.writeable = True  # no longer frozen: compared by value
            const.value[0] = [4.0, -3.0]
        if k == 16:  # a reset of env 1 alone: its rows of the frozen arrays are new arrays
            env.task.reset_rows([np.random.default_rng(5)], [1])
        if k == 18:  # a new friction array alone (as assign_rows sets a frozen one)
            cv = eng.leader_dist.inner.terms[-1]
            object.__setattr__(cv, "coulomb", np.array([[2.5, 0.0], [0.0, 2.5]]))
        if k == 20:
            eng.leader_dist = ConstantDisturbance(np.array([[3.0, -2.0], [1.0, 0.5]]))

    kw = dict(preset="realistic", leader_action="torque")
    generic, _ = _rollout(monkeypatch, kw, 2, 24, planned=False, hook=change)
    planned, plans = _rollout(monkeypatch, kw, 2, 24, planned=True, hook=change)
    assert isinstance(plans["leader"], RolePlan)
    assert _same(planned, generic)


class _CustomTorque(TorqueRobot):
    """A subclass may change ``step``: it gets no plan."""


class _Unknown(Disturbance):
    velocity_dependent = False

    def __call__(self, t, vel):
        return np.zeros(np.shape(vel))


def test_only_the_built_in_models_and_compiled_disturbances_get_plans():
    cfg = make_config(preset="random", **TORQUE)
    model = cfg.leader_model
    p = RobotParams()
    dist = ConstantDisturbance(np.array([1.0, 2.0]))
    assert set(ROBOT_MODELS.values()) >= {type(model)}
    assert isinstance(role_plan(model, p, dist, (2,), 0.1, False), RolePlan)
    assert role_plan(_CustomTorque(model.settings), p, dist, (2,), 0.1, False) is None
    assert role_plan(model, p, _Unknown(), (2,), 0.1, False) is None  # numpy evaluates it
    scale = np.ones(3)  # a writeable array of another shape than the batch: not planned
    assert role_plan(model, p, ScaledDisturbance(dist, scale), (2,), 0.1, False) is None


def test_copied_arrays_are_compared_and_overflowing_sums_take_the_numpy_loop(monkeypatch):
    """A frozen friction array the plan copied, made writeable and changed in place, acts at
    the next step; a finite state whose sum overflows takes the models' numpy loop (their
    rule), as without plans; a torque offset set by hand in another (broadcast) shape too."""

    def change(k, env):
        eng = env.task.engine
        if k == 3:
            cv = eng.leader_dist.inner.terms[-1]
            assert not cv.coulomb.flags.writeable  # frozen: the plan holds a copy
            cv.coulomb.flags.writeable = True
            cv.coulomb[:] = 7.0
        if k == 6:
            eng.leader[1, 0] = eng.leader[1, 1] = 1e308  # finite, the sum is not
        if k == 8:
            eng.leader_torque_offset = np.array([1.0, -2.0])  # (2,) for B = 2

    kw = dict(preset="realistic", leader_action="torque")
    with np.errstate(over="ignore", invalid="ignore"):
        generic, _ = _rollout(monkeypatch, kw, 2, 12, planned=False, hook=change)
        planned, plans = _rollout(monkeypatch, kw, 2, 12, planned=True, hook=change)
    assert _same(planned, generic)


def test_the_shared_plant_rows_follow_a_new_plant_object():
    """The errors kernel's d rows are made again for another RobotParams (held, so a new
    object cannot take the old one's id): the formation states are those of formation.py."""
    from wmrf_env.formation import poses_to_formation

    env = FormationVectorEnv(2, config=make_config(preset="random"))
    env.reset(seed=0)
    eng = env.task.engine
    for i in range(12):
        eng.leader_plant = RobotParams(d=0.05 + 0.01 * i)
        eng._derived = None
        want = poses_to_formation(
            eng.leader[:, None, :3], eng.followers[..., :3], eng.leader_plant.d
        )
        np.testing.assert_allclose(eng.formation(), want, rtol=0, atol=1e-12)
