"""Regression tests of hostile inputs: each is refused at the boundary with a message naming
the field, or handled without leaving the env unusable."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import wmrf_env  # noqa: F401  (registers the envs)
from wmrf_env import formation_v1
from wmrf_env.cli import main
from wmrf_env.config import make_config
from wmrf_env.disturbances import DisturbanceRanges


@pytest.mark.reliability("physics")
@pytest.mark.reliability("types")
@pytest.mark.parametrize(
    "kw, match",
    [
        ({"v_range": 4.0}, r"v_range must be a \(low, high\) pair of numbers, got 4.0"),
        ({"w_range": "ab"}, "w_range must be a"),
        ({"w_range": (1.0, 2.0, 3.0)}, "3 entries"),
        ({"v_range": (2.0, 1.0)}, "v_range must satisfy low < high"),
        ({"u_max": 64.0}, "u_max must be a pair"),
        ({"u_max": (1e12, 1e12)}, r"u_max\[0\] must be in \[0.0, 10000.0\]"),
        ({"u_max": (0.0, 1.0)}, r"u_max must be two values in \(0, 10000.0\]"),
        ({"rho_limits": {"lo": 1}}, "rho_limits must be a"),
        ({"formation": [[1, 2], [3]]}, "formation must be one of .* got \\[\\[1, 2\\], \\[3\\]\\]"),
        ({"formation": {"a": 1}}, "formation must be one of"),
        ({"initial_noise": 1e6}, r"initial_noise must be in \[0.0, 10.0\]"),
        ({"formation_spacing": 1e9}, "formation_spacing must be in"),
        ({"reward_effort_weight": 1e300}, "reward_effort_weight must be in"),
        ({"disturbance_ranges": {"coulomb": (-1.0, 0.0)}}, r"coulomb\[0\] must be in \[0.0"),
        ({"disturbance_ranges": {"viscous": (-2.0, -1.0)}}, r"viscous\[0\] must be in \[0.0"),
        ({"disturbance_ranges": {"constant": (0.0, 1e9)}}, r"constant\[1\] must be in"),
    ],
)
def test_bad_env_values_name_the_field(kw, match):
    with pytest.raises(ValueError, match=match):
        make_config("random", **kw)
    with pytest.raises(ValueError, match=match):
        formation_v1.parallel_env(**kw)


@pytest.mark.reliability("physics")
def test_negative_friction_is_refused_and_zero_friction_accepted():
    with pytest.raises(ValueError, match="coulomb"):
        DisturbanceRanges(coulomb=(-3.0, 3.0))
    assert DisturbanceRanges(coulomb=(0.0, 3.0), viscous=(0.0, 0.0)).coulomb == (0.0, 3.0)


@pytest.mark.reliability("types")
@pytest.mark.parametrize("seed", [1.5, "3", True])
def test_vector_reset_seed_types(seed):
    envs = gym.make_vec(
        "wmrf_env/Formation-v1", num_envs=2, vectorization_mode="vector_entry_point"
    )
    with pytest.raises(TypeError, match="seed must be None, an int or 2 ints"):
        envs.reset(seed=seed)
    with pytest.raises(ValueError, match="seeds must be >= 0"):
        envs.reset(seed=[1, -2])
    obs, _ = envs.reset(seed=[1, 2])  # still usable
    assert np.all(np.isfinite(obs))


@pytest.mark.reliability("actions")
@pytest.mark.reliability("types")
@pytest.mark.parametrize("actions", [None, [np.zeros(2)] * 3, np.zeros((3, 2))])
def test_parallel_step_needs_a_dict(actions):
    env = formation_v1.parallel_env()
    env.reset(seed=0)
    with pytest.raises(TypeError, match=r"actions must be a dict \{agent: action\}"):
        env.step(actions)
    env.step({a: np.zeros(2) for a in env.agents})  # the env still steps


@pytest.mark.reliability("actions")
@pytest.mark.parametrize("make", [formation_v1.env, formation_v1.raw_env])
def test_aec_refuses_a_bad_action_when_it_is_submitted_and_stays_usable(make):
    env = make()
    env.reset(seed=0)
    first = env.agent_selection
    with pytest.raises(ValueError, match=f"action for {first} must be finite"):
        env.step(np.array([np.nan, 0.0]))
    assert env.agent_selection == first  # nothing was recorded; the agent submits again
    with pytest.raises(ValueError, match="must have shape"):
        env.step(np.zeros(3))
    for _ in range(2 * len(env.possible_agents)):  # two full rounds step normally
        env.step(np.zeros(2))
    assert all(np.isfinite(r) for r in env.rewards.values())


def _bench(*args):
    from wmrf_env.cli import main

    base = ["bench", "--suite", "smoke", "--controllers", "classical", "--seeds", "1"]
    return main(base + ["--seconds", "0.5", "--no-plots", *args])


@pytest.mark.reliability("cli")
@pytest.mark.parametrize("where", ["file", "under_file", "cells_file"])
def test_bench_refuses_an_unusable_out_before_any_cell(tmp_path, capsys, where):
    f = tmp_path / "f"
    f.write_text("x")
    out = {"file": f, "under_file": f / "sub", "cells_file": tmp_path / "o"}[where]
    if where == "cells_file":
        out.mkdir()
        (out / "cells").write_text("x")
    assert _bench("--out", str(out)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"wmrf bench: --out {out}: cannot write")


@pytest.mark.reliability("cli")
@pytest.mark.parametrize("flag", ["--scenarios", "--controllers"])
def test_bench_refuses_an_empty_selection(tmp_path, capsys, flag):
    from wmrf_env.cli import main

    rc = main(["bench", "--suite", "smoke", flag, " , ", "--out", str(tmp_path / "o")])
    assert rc == 2 and f"{flag} selects nothing" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.reliability("overwrite")
def test_custom_bench_runs_get_their_own_folder():
    from wmrf_env.bench.bench import default_out

    frozen = default_out("smoke-v1")
    a, b = default_out("smoke-v1", [1, 2]), default_out("smoke-v1", None, 2.0)
    assert frozen.name == "smoke-v1" and len({frozen, a, b}) == 3
    assert a.name.startswith("smoke-v1_custom_") and a == default_out("smoke-v1", (1, 2))


@pytest.mark.reliability("types")
@pytest.mark.reliability("cli")
@pytest.mark.parametrize(
    "setting, match",
    [
        ("net_arch=5", "net_arch must be a list of layer sizes"),
        ("net_arch=[0]", r"net_arch\[0\] must be an integer in \[1, 65536\]"),
        ('normalize_obs="maybe"', "normalize_obs must be true or false, got 'maybe'"),
        ("progress_bar=2", "progress_bar must be true or false, got 2"),
        ("val_seeds=[1.5]", "val_seeds: seeds must be integers"),
        ("env.v_range=4", r"v_range must be a \(low, high\) pair"),
        ("algo_kwargs.bogus=1", "algo_kwargs: unknown key.* for PPO: bogus"),
        ("algo_kwargs.n_steps=0", "algo_kwargs .* refused by PPO"),
    ],
)
def test_bad_training_settings_fail_cleanly_and_write_nothing(tmp_path, capsys, setting, match):
    import re

    if setting.startswith("algo_kwargs"):
        pytest.importorskip("stable_baselines3")
    from wmrf_env.cli import main

    out = tmp_path / "run"
    rc = main(["train", "--set", setting, "--set", "total_steps=100", "--set", f'out_dir="{out}"'])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and re.search(match, err[0]), err
    assert err[0].startswith("wmrf train: ")
    assert not out.exists()


@pytest.mark.reliability("cli")
def test_a_ray_address_that_does_not_answer_fails_quickly(tmp_path, capsys):
    """``--address host:port`` with nothing listening: one line, rc 2, and no cell runs;
    the probe connects with a bounded timeout (``ray.init`` alone waited without one)."""
    pytest.importorskip("ray")
    import socket

    seen = []
    real = socket.create_connection

    def probe(addr, timeout=None, *a, **kw):
        seen.append((addr, timeout))
        return real(addr, timeout, *a, **kw)

    args = ["bench", "--backend", "ray", "--address", "127.0.0.1:1", "--out", str(tmp_path)]
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(socket, "create_connection", probe)  # the probe of wmrf_env._jobs
        rc = main([*args, "--scenarios", "paper", "--controllers", "reference"])
    assert rc == 2 and seen == [(("127.0.0.1", 1), 15.0)]
    err = capsys.readouterr().err
    assert "could not reach the Ray cluster at '127.0.0.1:1'" in err
    assert not list((tmp_path / "cells").glob("*.json"))
