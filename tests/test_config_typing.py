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
