"""``wmrf sweep`` (training.sweep): grids, backends, resuming."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from conftest import kill_when

from training.sweep import parse_grid, plan, run_sweep

TINY = {
    "total_steps": 200,
    "num_envs": 2,
    "checkpoint_every": 100,
    "eval_every": 100,
    "eval_seconds": 0.5,
    "progress_bar": False,
    "env": {"episode_seconds": 1.0},
    "val_seeds": [7],
    "algo_kwargs": {"n_steps": 50, "batch_size": 50, "n_epochs": 1},
}


def _recipe(tmp_path, **over):
    p = tmp_path / "tiny.json"
    p.write_text(json.dumps({**TINY, **over}))
    return str(p)


@pytest.mark.reliability("cli")
def test_bad_grids_fail_before_anything_starts_naming_the_key(tmp_path):
    r = _recipe(tmp_path)
    with pytest.raises(ValueError, match="run tiny__net_arch=5_s0: net_arch must be a list"):
        plan([r], [0], grid=parse_grid(["net_arch=5"]), out=tmp_path / "o")
    with pytest.raises(ValueError, match="unknown key.*bogus"):
        plan([r], [0], grid=parse_grid(["bogus=1,2"]), out=tmp_path / "o")
    with pytest.raises(ValueError, match="--grid seed: set by the sweep itself"):
        parse_grid(["seed=1,2"])
    with pytest.raises(ValueError, match="config file not found"):
        plan([str(tmp_path / "nope.json")], [0], out=tmp_path / "o")
    assert not (tmp_path / "o").exists()
    jobs = plan([r], [0, 1], grid=parse_grid(["learning_rate=0.001,0.0003"]), out=tmp_path / "o")
    assert [j.name for j in jobs] == [
        "tiny__learning_rate=0.001_s0",
        "tiny__learning_rate=0.001_s1",
        "tiny__learning_rate=0.0003_s0",
        "tiny__learning_rate=0.0003_s1",
    ]


def _equal_to_alone(tmp_path, backend):
    """Two runs of a sweep: the same steps and final validation metrics as each ``wmrf
    train`` alone; a rerun skips both."""
    pytest.importorskip("stable_baselines3")
    from training.config import load_config
    from training.train import train

    r = _recipe(tmp_path)
    out = tmp_path / backend
    jobs = plan([r], [0, 1], out=out)
    rows = run_sweep(jobs, out, backend=backend, workers=2, stream=_Null())
    assert [row["status"] for row in rows] == ["trained", "trained"], rows
    for seed, row in zip((0, 1), rows):
        one = train(
            load_config(r, [f"seed={seed}", f'out_dir="{tmp_path / f"alone{seed}"}"']),
            log=lambda *a: None,
        )
        assert row["steps"] == one["num_timesteps"]
        assert row["final_val_rmse"] == one["history"][-1]["val_rmse"]
    saved = json.loads((out / "sweep.json").read_text())["runs"]
    assert saved == rows and "| tiny_s0 | trained |" in (out / "sweep.md").read_text()
    again = run_sweep(jobs, out, backend="local", workers=1, stream=_Null())
    assert [row["status"] for row in again] == ["done before", "done before"]
    assert [row["final_val_rmse"] for row in again] == [row["final_val_rmse"] for row in rows]


def test_a_sweep_on_the_local_pool_equals_the_runs_trained_alone(tmp_path):
    _equal_to_alone(tmp_path, "local")


@pytest.mark.slow
def test_a_sweep_on_local_ray_equals_the_runs_trained_alone(tmp_path):
    pytest.importorskip("ray")
    _equal_to_alone(tmp_path, "ray")


def test_a_failing_run_is_reported_and_the_sweep_goes_on(tmp_path):
    pytest.importorskip("stable_baselines3")
    r = _recipe(tmp_path)
    jobs = plan([r], [0, 1], out=tmp_path / "sweep")
    (tmp_path / "sweep" / "tiny_s0").mkdir(parents=True)
    (tmp_path / "sweep" / "tiny_s0" / "config.json").write_text("{}")  # a foreign folder
    rows = run_sweep(jobs, tmp_path / "sweep", workers=1, stream=_Null())
    assert rows[0]["status"] == "failed" and "already holds a training run" in rows[0]["error"]
    assert rows[1]["status"] == "trained"


@pytest.mark.reliability("faults")
def test_a_killed_sweep_resumes_without_redoing_finished_runs(tmp_path):
    pytest.importorskip("stable_baselines3")
    r = _recipe(tmp_path, total_steps=1200, checkpoint_every=100, eval_every=100000)
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "wmrf_env.cli", "sweep", "--recipes", r, "--seeds", "0:2"]
    cmd += ["--workers", "1", "--out", str(out)]
    second = out / "tiny_s1" / "checkpoint" / "state.json"
    kill_when(cmd, second.is_file, 300)
    assert (out / "tiny_s0" / "summary.json").is_file() and second.is_file()
    first_model = (out / "tiny_s0" / "final" / "model.zip").read_bytes()
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert "tiny_s0: done before" in res.stderr and "tiny_s1: resumed" in res.stderr
    assert (out / "tiny_s0" / "final" / "model.zip").read_bytes() == first_model
    assert json.loads((out / "tiny_s1" / "summary.json").read_text())["num_timesteps"] >= 1200


class _Null:
    def write(self, text):
        pass


def test_sweep_eval_evaluates_each_recipe_across_its_seeds(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    from wmrf_env.cli import main

    r = _recipe(tmp_path)
    out = tmp_path / "sweep"
    args = ["sweep", "--recipes", r, "--seeds", "0:2", "--workers", "1", "--out", str(out)]
    rc = main(args + ["--eval", "--eval-seeds", "3000000,3000001", "--eval-seconds", "1"])
    assert rc == 0
    res = json.loads((out / "tiny_eval" / "eval.json").read_text())
    runs = [n for n in res["controllers"] if n.endswith(("tiny_s0", "tiny_s1"))]
    assert len(runs) == 2 and res["seeds"] == [3000000, 3000001]
    assert "tiny_eval/eval.md" in capsys.readouterr().out
    fr = tmp_path / "f.json"
    fr.write_text(json.dumps({**TINY, "agent": "followers"}))
    bad = ["sweep", "--recipes", str(fr), "--out", str(tmp_path / "o"), "--eval"]
    assert main(bad) == 2 and "--eval evaluates leader runs" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
