"""Typed configuration: nested dataclasses from mappings, Literal modes, no silent overrides."""

from __future__ import annotations

import dataclasses
import json
import typing
import warnings

import numpy as np
import pytest

from baselines.mpc import MPCConfig
from baselines.policy import ReferencePolicy
from training.config import TrainConfig, load_config
from wmrf_env.config import ACTION_MODES, FormationConfig, make_config
from wmrf_env.residual import ResidualConfig
from wmrf_env.robots.atsmc import ATSMCConfig


def test_nested_mappings_become_dataclasses_with_named_errors():
    r = ResidualConfig(mpc={"Q": (10.0, 10.0, 1.0)}, atsmc={"mu": (1000.0, 1000.0)})
    assert isinstance(r.mpc, MPCConfig) and np.diag(r.mpc.Q).tolist() == [10.0, 10.0, 1.0]
    assert isinstance(r.atsmc, ATSMCConfig) and r.atsmc.mu == (1000.0, 1000.0)
    with pytest.raises(ValueError, match=r"residual\.mpc: bogus"):
        ResidualConfig(mpc={"bogus": 1})
    with pytest.raises(TypeError, match="atsmc must be"):
        ResidualConfig(atsmc=3)
    with pytest.raises(ValueError, match=r"formation env\.plant: bogus"):
        make_config(plant={"bogus": 1})


def test_training_config_round_trips_through_json_and_set():
    cfg = load_config(None, ["residual.alpha=0.5", "residual.atsmc.boundary_layer=0.05"])
    assert isinstance(cfg.residual, ResidualConfig)
    assert cfg.residual.alpha == 0.5 and cfg.residual.atsmc.boundary_layer == 0.05
    back = TrainConfig(**json.loads(json.dumps(cfg.to_dict())))
    assert back == cfg  # the saved config.json reads back to the same typed config
    with pytest.raises(ValueError, match=r"residual\.atsmc: nope"):
        load_config(None, ["residual.atsmc.nope=1"])


def test_mode_strings_are_literal_types():
    hints = typing.get_type_hints(FormationConfig)
    assert typing.get_args(hints["leader_action"]) == ACTION_MODES == ("velocity", "torque")
    assert typing.get_args(typing.get_type_hints(ResidualConfig)["level"]) == (
        "torque",
        "velocity",
        "both",
    )
    with pytest.raises(ValueError, match="leader_action"):
        make_config(leader_action="thrust")


def test_policy_says_when_it_replaces_an_explicit_period_or_step():
    cfg = make_config("paper", leader_action="torque")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ReferencePolicy(cfg)  # defaults: nothing to say
        ReferencePolicy(cfg, MPCConfig(T=cfg.T), ATSMCConfig(dt=cfg.resolved_step_dt))
    with pytest.warns(UserWarning, match=r"mpc\.T=0\.2"):
        p = ReferencePolicy(cfg, MPCConfig(T=0.2))
    assert p.ctrl.T == cfg.T
    with pytest.warns(UserWarning, match=r"atsmc\.dt=0\.005"):
        p = ReferencePolicy(cfg, atsmc=ATSMCConfig(dt=0.005))
    assert p.atsmc.config.dt == cfg.resolved_step_dt
    assert dataclasses.is_dataclass(p.atsmc.config)


def test_a_robot_model_per_role_by_name():
    from wmrf_env.bench.suites import FROZEN, get_suite, suite_hash

    c = make_config("random", follower_robot="velocity_tracked", inner_dt=1e-2)
    assert (c.follower_action, c.follower_dynamics) == ("velocity", "torque")
    assert c.robot_kind("follower") == "velocity_tracked"
    assert c.follower_model.name == "velocity_tracked"
    # the same robot chosen by mode strings
    by_modes = make_config("random", follower_dynamics="torque", inner_dt=1e-2)
    assert by_modes.robot_kind("follower") == "velocity_tracked"
    assert dataclasses.replace(by_modes, follower_robot="velocity_tracked") == c
    with pytest.raises(ValueError, match="takes follower_action='velocity'"):
        make_config(follower_robot="kinematic", follower_action="torque")
    with pytest.raises(ValueError, match="leader_robot must be one of"):
        make_config(leader_robot="hovercraft")
    with pytest.raises(ValueError, match="force input"):
        make_config("random", leader_robot="kinematic")  # friction cannot act on it
    k = make_config("random", leader_robot="kinematic", disturbance="none")
    assert k.leader_model.name == "kinematic" and k.leader_action == "velocity"
    # a field added at its default leaves the frozen suite's canonical form alone
    assert suite_hash(get_suite("standard-v1")) == FROZEN["standard-v1"]


def test_a_kinematic_leader_runs_in_the_env():
    from wmrf_env import formation_v0

    env = formation_v0.parallel_env(
        preset="paper", leader_robot="kinematic", disturbance="none", n_followers=0
    )
    env.reset(seed=0)
    for _ in range(3):
        _, _, _, _, infos = env.step({"leader_0": np.array([0.5, 0.0], np.float32)})
    # a kinematic robot moves at its commanded velocity: v = 0.5 * 4 m/s
    assert infos["leader_0"]["applied_input"].tolist() == [0.0, 0.0]
    assert env.unwrapped.task.engine.leader[0, 4] == pytest.approx(2.0)
