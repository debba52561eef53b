"""PPO throughput of the residual-RL recipes: env steps/s of ``model.learn``, in one process.

    python benchmarks/bench_residual_ppo.py [--steps 32768]

Rows: the first-round recipe (``residual_leader_realistic.json``: torque channel, env
observation + the reference's action, the env's reward) and the controller-observation
recipe (``residual_leader_v1.json``: both channels, the residual observation, the tracking
reward), each trained for ``--steps`` env steps from scratch with its own PPO settings but
one torch thread, without validation or checkpoints. The ratio column is against the first
row of the same run.
"""

from __future__ import annotations

import argparse
import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import platform  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RECIPES = ("residual_leader_realistic.json", "residual_leader_v1.json")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=32768, help="env steps per row")
    args = ap.parse_args()
    import tempfile

    import torch

    from training.config import load_config
    from training.train import _build_model, make_train_env

    torch.set_num_threads(1)
    print(f"# {platform.processor() or platform.machine()}, python {platform.python_version()}")
    print("| recipe | obs size | env steps | wall (s) | env steps/s | ratio |")
    print("|---|---|---|---|---|---|")
    first = None
    for name in RECIPES:
        cfg = load_config(str(ROOT / "training" / "recipes" / name))
        with tempfile.TemporaryDirectory() as tmp:
            venv = make_train_env(cfg)
            model = _build_model(cfg, venv, Path(tmp))
            model.tensorboard_log = None
            t0 = time.perf_counter()
            model.learn(args.steps)
            wall = time.perf_counter() - t0
            venv.close()
        rate = model.num_timesteps / wall
        first = first or rate
        dim = venv.observation_space.shape[0]
        print(
            f"| {name} | {dim} | {model.num_timesteps} | {wall:.1f} | {rate:.0f} | "
            f"{rate / first:.2f} |"
        )


if __name__ == "__main__":
    main()
