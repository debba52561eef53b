"""Property-based tests of the env boundary (hypothesis).

Valid but extreme configs and random actions: finite observations and rewards, and every
termination with a reason; invalid values: ``ValueError``/``TypeError`` naming the field.
The default run draws a bounded number of examples; ``-m slow`` draws many more.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wmrf_env.config import make_config
from wmrf_env.vector import FormationVectorEnv

FAST = settings(
    max_examples=int(os.environ.get("WMRF_PROPERTY_EXAMPLES", "12")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
)
SLOW = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

pair = lambda lo, hi: st.tuples(st.floats(lo, hi), st.floats(lo, hi)).map(sorted).map(tuple)

EXTREME = st.fixed_dictionaries(
    {},
    optional={
        "u_max": st.tuples(st.floats(1e-3, 1e4), st.floats(1e-3, 1e4)),
        "initial_noise": st.floats(0.0, 10.0),
        "formation_spacing": st.floats(1e-3, 100.0),
        "reward_theta_weight": st.floats(0.0, 1e6),
        "reward_effort_weight": st.floats(0.0, 1e6),
        "obs_noise": st.floats(0.0, 100.0),
        "param_randomization": st.floats(0.0, 0.9),
        "n_followers": st.integers(0, 4),
        "leader_action": st.sampled_from(["torque", "velocity"]),
        "follower_action": st.sampled_from(["velocity"]),
        "disturbance_ranges": st.fixed_dictionaries(
            {},
            optional={
                "constant": pair(-1e4, 1e4),
                "bump_amp": pair(-1e4, 1e4),
                "coulomb": pair(0.0, 1e4),
                "viscous": pair(0.0, 1e4),
            },
        ),
        "plant": st.fixed_dictionaries(
            {"m": st.floats(1e-2, 1e4), "J": st.floats(1e-4, 1e4), "d": st.floats(0.0, 0.2)}
        ),
    },
)


def _config(kw):
    plant = kw.get("plant")
    if plant is not None and plant["J"] <= plant["m"] * plant["d"] ** 2:
        kw = {**kw, "plant": {**plant, "J": plant["m"] * plant["d"] ** 2 + 1.0}}
    return make_config("random", episode_seconds=0.5, step_dt=0.1, inner_dt=0.01, **kw)


def _run(kw, seed):
    cfg = _config(kw)
    env = FormationVectorEnv(2, config=cfg, autoreset_mode="same_step")
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(cfg.max_steps):
        a = rng.uniform(-1.5, 1.5, (2,) + env.single_action_space.shape)
        obs, r, term, trunc, info = env.step(a)
        assert np.all(np.isfinite(obs)), "non-finite observation"
        assert np.all(np.isfinite(r)), "non-finite reward"
        for i in np.flatnonzero(term):
            assert info["final_info"][i]["termination_reason"], "termination without a reason"


@pytest.mark.reliability("actions")
@pytest.mark.reliability("physics")
@FAST
@given(EXTREME, st.integers(0, 2**31))
def test_extreme_valid_configs_step_finitely(kw, seed):
    _run(kw, seed)


@pytest.mark.reliability("actions")
@pytest.mark.reliability("physics")
@pytest.mark.slow
@SLOW
@given(EXTREME, st.integers(0, 2**31))
def test_extreme_valid_configs_step_finitely_many(kw, seed):
    _run(kw, seed)


INVALID = st.one_of(
    st.tuples(st.just("v_range"), st.one_of(st.floats(), st.text(max_size=3), st.just({}))),
    st.tuples(st.just("u_max"), st.tuples(st.floats(-1e9, 0.0), st.floats(1.0, 2.0))),
    st.tuples(st.just("u_max"), st.tuples(st.floats(1e4 + 1, 1e300), st.floats(1.0, 2.0))),
    st.tuples(st.just("initial_noise"), st.floats(10.001, 1e300) | st.floats(-1e9, -1e-9)),
    st.tuples(st.just("rho_limits"), st.just((2.0, 1.0)) | st.just([1.0]) | st.just("x")),
    st.tuples(st.just("formation"), st.just([[1.0, 0.0]]) | st.just({"a": 1}) | st.just(3)),
    st.tuples(st.just("episode_seconds"), st.floats(-1e9, 0.0) | st.just(float("nan"))),
    st.tuples(st.just("n_followers"), st.integers(65, 10**6) | st.just(1.5) | st.just(True)),
)


def _check_invalid(item):
    name, value = item
    with pytest.raises((ValueError, TypeError)) as exc:
        make_config("random", **{name: value})
    assert name in str(exc.value), str(exc.value)


@pytest.mark.reliability("physics")
@pytest.mark.reliability("types")
@FAST
@given(INVALID)
def test_invalid_values_are_refused_naming_the_field(item):
    _check_invalid(item)


@pytest.mark.reliability("physics")
@pytest.mark.reliability("types")
@pytest.mark.slow
@SLOW
@given(INVALID)
def test_invalid_values_are_refused_naming_the_field_many(item):
    _check_invalid(item)
