"""Training configuration: a dataclass with a docstring per field, from JSON and ``--set``."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

from wmrf_env._validation import (
    check_int,
    check_positive,
    config_field,
    from_mapping,
    validate_seeds,
)
from wmrf_env.config import make_config
from wmrf_env.envs import LeaderTrackingEnv
from wmrf_env.residual import ResidualConfig

Algo = Literal["ppo", "sac", "td3"]
Mode = Literal["residual", "pure"]
AgentRole = Literal["leader", "followers"]
Schedule = Literal["constant", "linear"]
SCHEDULES: tuple[str, ...] = get_args(Schedule)
ALGOS: tuple[str, ...] = get_args(Algo)
MODES: tuple[str, ...] = get_args(Mode)
AGENTS: tuple[str, ...] = get_args(AgentRole)


@dataclass(frozen=True)
class TrainConfig:
    """One training run: the leader or the followers.

    The leader trains on the ``LeaderTracking`` view of the batched env; the followers are
    parameter-shared, with the leader driven by the reference policy.
    """

    agent: AgentRole = "leader"
    """"leader", or "followers" (one shared policy for every follower of every formation)."""
    algo: Algo = "ppo"
    """SB3 algorithm: "ppo", "sac" or "td3"."""
    mode: Mode = "residual"
    """"residual": learn a correction on top of the reference policy; "pure": no reference."""
    env: dict = field(default_factory=dict)
    """FormationConfig fields of the training env (e.g. {"preset": "random"})."""
    residual: ResidualConfig = field(default_factory=ResidualConfig)
    """How the residual combines with the reference (alpha, level, the reference's MPC and
    ATSMC settings, ...); a mapping of ResidualConfig fields in JSON."""
    total_steps: int = 200_000
    """Environment steps to train for (over all parallel envs)."""
    num_envs: int = 16
    """Parallel envs in the batched training env."""
    seed: int = 0
    """Seed of the algorithm and of the training envs (env i gets seed*1000 + i)."""
    out_dir: str = "results/train/run"
    """Folder for checkpoints, TensorBoard logs, evaluations and the final model."""
    checkpoint_every: int = 50_000
    """Steps between checkpoints (model, normalisation statistics, replay buffer)."""
    eval_every: int = 50_000
    """Steps between evaluations on the validation seeds (best model kept)."""
    val_seeds: tuple = (900_000, 900_001, 900_002, 900_003, 900_004)
    """Validation disturbance seeds (never used for training or the final test; checked)."""
    eval_seconds: float = 20.0
    """Episode length of the validation episodes (s)."""
    learning_rate: float = 3e-4
    """Optimizer learning rate."""
    learning_rate_schedule: Schedule = "constant"
    """"constant", or "linear": decays from learning_rate to 0 over total_steps (SB3's
    progress_remaining; a resumed run continues the same schedule)."""
    net_arch: tuple = (64, 64)
    """Hidden layers of policy and value networks."""
    algo_kwargs: dict = field(default_factory=dict)
    """Extra keyword arguments of the SB3 algorithm (n_steps, batch_size, gamma, ...)."""
    normalize_obs: bool = True
    """Running observation (and reward) normalisation (VecNormalize), saved with every
    checkpoint; evaluation uses the observation statistics."""
    progress_bar: bool = True
    """Show SB3's progress bar."""
    torch_threads: int = 1
    """torch intra-op threads (1 keeps runs independent on a 2-core machine)."""

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, got {self.algo!r}")
        if self.agent not in AGENTS:
            raise ValueError(f"agent must be one of {AGENTS}, got {self.agent!r}")
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        check_int("total_steps", self.total_steps, 1)
        check_int("num_envs", self.num_envs, 1, 4096)
        check_int("seed", self.seed, 0)
        check_int("checkpoint_every", self.checkpoint_every, 1)
        check_int("eval_every", self.eval_every, 1)
        check_int("torch_threads", self.torch_threads, 1, 64)
        check_positive("learning_rate", self.learning_rate)
        if self.learning_rate_schedule not in SCHEDULES:
            raise ValueError(
                f"learning_rate_schedule must be one of {SCHEDULES}, "
                f"got {self.learning_rate_schedule!r}"
            )
        check_positive("eval_seconds", self.eval_seconds)
        object.__setattr__(self, "val_seeds", validate_seeds(self.val_seeds, "val_seeds"))
        arch = self.net_arch
        if isinstance(arch, (str, bytes, Mapping)) or not hasattr(arch, "__iter__"):
            raise ValueError(
                f"net_arch must be a list of layer sizes (e.g. [64, 64]), got {arch!r}"
            )
        sizes = tuple(arch)
        for i, n in enumerate(sizes):
            check_int(f"net_arch[{i}]", n, 1, 65536)
        object.__setattr__(self, "net_arch", tuple(int(n) for n in sizes))
        for name in ("normalize_obs", "progress_bar"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        for name in ("env", "algo_kwargs"):
            if not isinstance(getattr(self, name), dict):
                raise ValueError(f"{name} must be a mapping, got {getattr(self, name)!r}")
        config_field(self, "residual", ResidualConfig, where="residual", optional=False)
        overlap = set(self.train_seeds()) & set(self.val_seeds)
        if overlap:
            raise ValueError(
                f"val_seeds overlap the training envs' seeds (seed*1000 + i): {sorted(overlap)}"
            )
        # the env config is validated here, before anything runs
        self.env_config()

    def train_seeds(self) -> tuple[int, ...]:
        """The seeds of the training envs' generators (env i: ``seed * 1000 + i``)."""
        return tuple(self.seed * 1000 + i for i in range(self.num_envs))

    def env_config(self):
        kw = dict(self.env)
        preset = kw.pop("preset", "random")
        if self.agent == "leader":  # the LeaderTracking view's defaults
            kw = {**LeaderTrackingEnv.DEFAULTS, **kw}
        return make_config(preset, **kw)

    def residual_config(self) -> ResidualConfig:
        return self.residual

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def load_config(path: str | None, overrides: list[str] | None = None) -> TrainConfig:
    """A config from a JSON file (optional) with ``key=value`` overrides.

    The values are JSON; dotted keys set nested fields, e.g. ``residual.alpha=0.5``.
    """
    data: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise ValueError(f"config file not found: {path}")
        data = json.loads(p.read_text())
        if not isinstance(data, dict):
            raise ValueError(f"config file must hold a JSON object, got {type(data).__name__}")
    for item in overrides or []:
        if "=" not in item:
            raise ValueError(f"override must be key=value, got {item!r}")
        key, raw = item.split("=", 1)
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        parts = key.split(".")
        d = data
        for k in parts[:-1]:
            d = d.setdefault(k, {})
            if not isinstance(d, dict):
                raise ValueError(f"override {key!r}: {k!r} is not a mapping")
        d[parts[-1]] = value
    return from_mapping(TrainConfig, data, where="training config")
