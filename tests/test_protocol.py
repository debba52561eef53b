"""The residual-RL protocol: comparators, retune constraint, evaluation seeds, shipped models."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from training.comparators import COMPARATORS, DEPLOYABLE
from training.config import load_config
from training.evaluate import Controller, run_episodes
from training.report import EVAL_SEEDS, check_disjoint


def _recipe():
    return load_config("training/recipes/residual_leader_v1.json")


def test_comparators_set_their_gains_on_the_recipe_setup():
    base = _recipe().residual
    c = COMPARATORS["reference_d_integral_tuned"].residual(base)
    assert c.mpc.include_d and c.lateral_integral == 2.0 and c.atsmc.mu == (30000.0, 30000.0)
    assert np.diag(c.mpc.Q).tolist() == [10.0, 10.0, 1.0]
    assert c.atsmc.u_max == base.atsmc.u_max and c.atsmc.anti_windup == "projection"
    r = COMPARATORS["reference"].residual(base)
    assert not r.mpc.include_d and r.lateral_integral == 0.0 and r.atsmc.mu == (300.0, 300.0)
    # the recipe trains on the best deployable comparator's gains
    assert base.mpc == c.mpc and base.atsmc == c.atsmc and base.lateral_integral == 2.0
    assert "privileged_d" not in DEPLOYABLE and "reference_d_tuned" in DEPLOYABLE


def _rmse(name, cfg, env, seeds):
    comp = COMPARATORS[name]
    ctrl = Controller(name, comp.residual(cfg.residual), privileged=comp.privileged)
    return run_episodes(ctrl, env, seeds, 2.0)["rmse"]


def test_privileged_d_uses_the_plants_true_d():
    cfg = _recipe()
    env = dataclasses.replace(cfg.env_config(), episode_seconds=2.0)
    # the plant's d differs from the model's: the privileged MPC acts differently
    assert _rmse("privileged_d", cfg, env, [5])[0] != _rmse("reference_d_tuned", cfg, env, [5])[0]
    nomis = dataclasses.replace(env, param_randomization=0.0)  # plant d == model d
    np.testing.assert_array_equal(
        _rmse("privileged_d", cfg, nomis, [5]), _rmse("reference_d_tuned", cfg, nomis, [5])
    )


def test_retune_respects_the_effort_constraint():
    from training.retune import retune

    cfg = _recipe()
    env = dataclasses.replace(cfg.env_config(), episode_seconds=1.0)
    base = COMPARATORS["reference"].residual(cfg.residual)
    grid = {"Q": [(1.0, 1.0, 1.0)], "mu": [(1000.0, 1000.0)], "boundary_layer": [0.05, 0.01]}
    r = retune(env, base, [3, 4], 1.0, grid=grid, effort_ratio=1.05)
    assert r["effort_limit"] == pytest.approx(1.05 * r["base"]["val_effort"])
    for s in r["scores"]:
        assert s["admissible"] == (s["val_effort"] <= r["effort_limit"])
    admissible = [s for s in r["scores"] if s["admissible"]]
    assert r["best"]["val_rmse"] == min(s["val_rmse"] for s in admissible)
    assert r["base"]["Q"] == (1.0, 1.0, 1.0)


def test_evaluation_seeds_are_disjoint_from_training_and_validation():
    cfg = _recipe()
    assert len(EVAL_SEEDS) == 30 and EVAL_SEEDS[0] == 3_000_000
    runs = [Controller("x", cfg.residual, seeds=cfg.train_seeds() + cfg.val_seeds)]
    check_disjoint(EVAL_SEEDS, runs, cfg.val_seeds)
    with pytest.raises(ValueError, match="overlap"):
        check_disjoint([900_003], runs)
    with pytest.raises(ValueError, match="val_seeds overlap the training envs' seeds"):
        load_config(None, ["seed=900", "val_seeds=[900005]"])


def test_unknown_shipped_model_lists_the_available_ones():
    from training import models

    with pytest.raises(ValueError, match="no shipped model 'nope'; available"):
        models.path("nope")


@pytest.mark.parametrize(
    "name", ["residual_leader_v1_s0", "residual_leader_v1_s1", "residual_leader_v1_s2"]
)
def test_shipped_models_load_and_match_their_recipe(name):
    pytest.importorskip("stable_baselines3")
    from training import models
    from wmrf_env.residual import ResidualVectorEnv

    assert name in models.available()
    ctrl = models.load(name)
    cfg = load_config(str(models.path(name) / "config.json"))
    venv = ResidualVectorEnv(1, ctrl.residual, view="leader", config=cfg.env_config())
    obs, _ = venv.reset(seed=3_000_000)
    assert ctrl.model.observation_space.shape == obs.shape[1:]
    a = ctrl.act(obs)
    assert a.shape == (1, ctrl.residual.action_dim) and np.all(np.abs(a) <= 1.0 + 1e-6)
    card = (models.path(name) / "MODEL_CARD.md").read_text()
    assert "residual_leader_v1.json" in card and f"training seed {cfg.seed}" in card


def test_bench_resolves_a_shipped_model_by_name():
    pytest.importorskip("stable_baselines3")
    from wmrf_env.bench import controllers as bc

    spec = bc.resolve_controller("residual_leader_v1_s0")
    assert spec.kind == "model" and spec.name == "residual_leader_v1_s0"
    assert spec.options.which == "final"


class _Constant:
    """A stand-in model: the same action for every observation."""

    def __init__(self, a):
        self.a = np.asarray(a, dtype=np.float32)

    def predict(self, obs, deterministic=True):
        return np.tile(self.a, (len(obs), 1)), None


def test_follower_validation_floors_lost_formations():
    """A follower policy that drives away loses the formation: it scores the 5 m floor (it
    scored 0 when the first lost formation stopped the evaluation before 5 s)."""
    from training.config import TrainConfig
    from training.evaluate import run_follower_episodes

    env = {"episode_seconds": 8.0, "rho_limits": [0.05, 5.0]}  # lost within 5 s
    base = dict(agent="followers", env=env, val_seeds=(900001, 900002))
    away = TrainConfig(mode="pure", eval_seconds=8.0, **base)
    rmse = run_follower_episodes(_Constant([1.0, 1.0]), None, away)
    np.testing.assert_array_equal(rmse, [5.0, 5.0])
    keep = TrainConfig(mode="residual", eval_seconds=8.0, **base)
    rmse = run_follower_episodes(_Constant([0.0, 0.0]), None, keep)  # the reference itself
    assert np.all((rmse > 0) & (rmse < 0.5))


def test_paired_iqm_difference_resamples_the_seeds_jointly():
    from training.follower_report import compare, paired_iqm_difference

    rng = np.random.default_rng(0)
    b = rng.lognormal(0.0, 1.0, 30)  # seeds differ a lot; the pairs differ by a constant
    r = paired_iqm_difference(b - 0.1, b)
    np.testing.assert_allclose([r["diff"], *r["ci95"]], -0.1, atol=1e-12)  # no seed noise
    far = paired_iqm_difference(rng.permutation(b), b)  # unpaired: the CI is wide
    assert far["ci95"][0] < -0.1 < 0.1 < far["ci95"][1]
    rows = [
        {"scenario": "s", "controller": c, "seed": str(i), "formation_rmse": str(v), "failed": f}
        for c, vals in (("base", b), ("run", b - 0.1))
        for i, (v, f) in enumerate(zip(vals, ["1"] + ["0"] * 29))
    ]
    out = compare(rows, {"g": ("base", ["run"])})["g"]["scenarios"]["s"]
    assert out["base"]["lost"] == 1 and out["run"]["lost"] == 1
    assert out["run"]["vs_base"]["diff"] == pytest.approx(-0.1)


def test_linear_learning_rate_schedule():
    from training.config import load_config
    from training.train import learning_rate

    assert learning_rate(load_config(None, [])) == 3e-4
    lr = learning_rate(load_config(None, ['learning_rate_schedule="linear"', "learning_rate=0.01"]))
    assert lr(1.0) == 0.01 and lr(0.25) == pytest.approx(0.0025) and lr(0.0) == 0.0
    with pytest.raises(ValueError, match="learning_rate_schedule must be one of"):
        load_config(None, ['learning_rate_schedule="cosine"'])


@pytest.mark.parametrize("version", ["v3", "v4"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_shipped_follower_models_run_in_the_bench(seed, version):
    """The shipped learned followers build as the bench's follower agent (their training
    env's reference, predictor and recovery mode) and act finitely on a link scenario."""
    pytest.importorskip("stable_baselines3")
    from training import models
    from wmrf_env.bench import controllers as bc
    from wmrf_env.bench.runner import Measurement
    from wmrf_env.bench.suites import get_suite
    from wmrf_env.vector import FormationVectorEnv

    name = f"residual_followers_predictor_{version}_s{seed}"
    assert name in models.available()
    spec = bc.resolve_controller(name)
    sc = get_suite("standard-v2").scenario("comm_jitter")
    cfg = sc.env_config(1.0)
    agent = bc.build(spec, cfg, 2)
    assert isinstance(agent, bc.FollowerModelAgent) and agent.policy.ctrl.recovery is not None
    agent.reset()
    venv = FormationVectorEnv(2, view="formation", config=cfg)
    venv.reset(seed=[100000, 100001])
    meas = Measurement(sc, cfg, [100000, 100001])
    for _ in range(20):
        s, fv = meas(venv.full_state())
        agent.observe_link(meas.age)
        a = agent.act(s, fv, None)
        assert a.shape == (2, 6) and np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0)
        venv.step(a)
    card = (models.path(name) / "MODEL_CARD.md").read_text()
    assert (
        f"residual_followers_predictor_{version}.json" in card and f"training seed {seed}" in card
    )
    assert ("age gate of 0.05 s" in card) == (version == "v4")
