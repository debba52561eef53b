"""Controllers of ``wmrf bench``: the built-in variants, and saved RL / residual-RL models.

A controller is a :class:`ControllerSpec` (picklable, JSON-able) that :func:`build` turns into
an :class:`Agent` for one scenario and a batch of episodes. Built-ins (:data:`BUILTIN`):

* ``reference``: the paper's composite controller (MPC (13)/(14) + ATSMC (26)), paper gains;
* ``reference_retuned``: MPC ``Q = diag(10, 10, 1)`` (leader and followers), ATSMC
  ``mu = 1000`` and a 0.02 boundary layer: the best point of ``wmrf eval --retune``'s grid
  on the validation seeds of the leader-tracking task (tuned without followers);

``options`` are typed per kind (:data:`OPTIONS`; a mapping of fields is built into them):
:class:`ReferenceOptions` (``mpc`` for every MPC, ``follower_mpc`` for the followers' MPCs if
they differ, ``atsmc``, ``compensation``, and ``limits``: the ATSMC gets the scenario's
``u_max``), :class:`~baselines.classical.ClassicalConfig`, :class:`ModelOptions`.
* ``reference_limits``: paper gains; the ATSMC knows the scenario's actuator limits ``u_max``
  and uses projection anti-windup on its adaptive estimate;
* ``reference_smooth``: ``reference_limits`` plus a 0.05 boundary layer on the ATSMC's
  switching term (``sat`` for ``sgn``): the reference the residual-RL recipes train on;
* ``reference_d``: paper gains; the leader MPC predicts with the centroid offset ``d``
  (``MPCConfig.include_d``), which removes the point-mass model's steady offset;
* ``reference_integral``: paper gains plus a non-learning integral action on the leader's
  body-frame lateral error (``ReferencePolicy(lateral_integral=2.0)``, integrating within
  0.1 m; the gain is the best on validation seeds at unchanged effort,
  ``benchmarks/tune_integral.py``);
* ``reference_tuned``, ``reference_d_tuned``, ``reference_d_integral_tuned``:
  ``reference_smooth`` (plus ``include_d``, plus the integral action) retuned on the
  validation seeds of the residual-RL recipe under an effort constraint (effort at most
  1.05x the base's; ``training/retune.py``, ``benchmarks/tune_reference.py``):
  ``Q = diag(10, 10, 1)``, ``mu = 30000``; the last is the base of the residual recipe
  ``residual_leader_v1.json``;
* ``reference_predictor``, ``reference_predictor_stamped``: ``reference_smooth`` whose
  followers extrapolate the leader they receive over the nominal 0.2 s delay, or over each
  packet's age (:mod:`baselines.predictor`), with a 0.5 m speed guard behind the leader and
  the recovery mode (:class:`~baselines.reference.RecoveryConfig`: a follower more than
  0.5 rad or 0.3 m from its slot tracks it by Kanayama's law);
* ``privileged_d_paper``, ``privileged_d``, ``privileged_d_disturbance`` (not deployable, on
  request): ``reference_d`` and ``reference_d_tuned`` whose leader MPC predicts with the
  plant's true ``d``, the last plus a feed-forward of the true disturbance;
* ``reference_no_comp``: paper gains without the adaptive compensation (``F^ = 0``);
* ``classical``: Kanayama tracking + PI velocity loops (:mod:`baselines.classical`).

Any other name is read as the path of a training run of ``wmrf train`` (a folder with
``config.json`` and ``final/model.zip``, the last checkpoint of the run), optionally
``label=path``; its leader policy acts (residual on the reference with any channel, or pure)
and the followers use the reference, or, for a run of ``agent="followers"``, its shared
follower policy acts for every follower (:class:`FollowerModelAgent`).

Adding a controller: an :class:`Agent` subclass registered in :data:`AGENTS` under a new
``kind``, and a ``ControllerSpec`` of that kind in :data:`BUILTIN` (see ``docs/benchmark.md``).
"""

from __future__ import annotations

import abc
import dataclasses
import hashlib
import json
import re
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np

from baselines.classical import ClassicalConfig, ClassicalPolicy
from baselines.mpc import MPCConfig
from baselines.policy import ReferencePolicy
from baselines.predictor import PredictorConfig
from baselines.reference import RecoveryConfig
from training import models as shipped_models
from training.config import TrainConfig
from training.stats_io import STATS_FILE
from wmrf_env._validation import config_field, from_mapping
from wmrf_env.bench.suites import COMMON
from wmrf_env.config import Role, make_config
from wmrf_env.interface import (
    FOLLOWER_OBS,
    LEADER_OBS,
    OBS_LIMIT,
    follower_observations,
    residual_action,
    torque_mask,
)
from wmrf_env.residual import ResidualController
from wmrf_env.robots.atsmc import ATSMCConfig

_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")
PRIVILEGED = ("d", "disturbance")  # what a privileged reference may read from the simulator


@dataclass(frozen=True)
class ReferenceOptions:
    """Settings of a ``reference`` controller (the paper's composite controller)."""

    mpc: MPCConfig = field(default_factory=MPCConfig)  # every MPC (T is the scenario's)
    atsmc: ATSMCConfig = field(default_factory=ATSMCConfig)  # gains (dt is the env step)
    compensation: bool = True  # the adaptive law (27) on
    limits: bool = False  # the ATSMC saturates at the scenario's u_max
    follower_mpc: MPCConfig | None = None  # the followers' MPCs, if they differ from mpc
    lateral_integral: float = 0.0  # rad/s per m s, ReferencePolicy's integral action
    lateral_window: float = 0.1  # m, where it integrates
    #: privileged (not deployable) knowledge read from the simulator: "d" (the leader MPC
    #: predicts with the plant's true d), "disturbance" (the leader's torque adds the true
    #: disturbance of the previous step); such controllers bound what a correction can reach
    privileged: tuple[str, ...] = ()
    #: the followers' leader predictor (baselines.predictor); None: they use what they receive
    predictor: PredictorConfig | None = None
    #: followers far from their slots track them by Kanayama's law (baselines.reference)
    recovery: RecoveryConfig | None = None

    def __post_init__(self) -> None:
        config_field(self, "predictor", PredictorConfig, where="predictor")
        config_field(self, "recovery", RecoveryConfig, where="recovery")
        if isinstance(self.privileged, str):
            raise ValueError(
                f"privileged must be a list of entries of {PRIVILEGED}, got the string "
                f"{self.privileged!r}"
            )
        priv = tuple(self.privileged)
        bad = [p for p in priv if p not in PRIVILEGED]
        if bad or len(set(priv)) != len(priv):
            raise ValueError(
                f"privileged must be distinct entries of {PRIVILEGED}, got {self.privileged!r}"
            )
        object.__setattr__(self, "privileged", priv)
        for name in ("mpc", "atsmc", "follower_mpc"):
            cls = ATSMCConfig if name == "atsmc" else MPCConfig
            config_field(self, name, cls, where=name, optional=name == "follower_mpc")


Checkpoint = Literal["best", "final", "checkpoint"]  # the model folders of a training run
CHECKPOINTS: tuple[str, ...] = get_args(Checkpoint)


@dataclass(frozen=True)
class ModelOptions:
    """A trained run of ``wmrf train``: its folder and the checkpoint that acts."""

    path: str
    which: Checkpoint = "final"

    def __post_init__(self) -> None:
        if self.which not in CHECKPOINTS:
            raise ValueError(f"which must be one of {CHECKPOINTS}, got {self.which!r}")


#: kind -> options type; a kind without one (a user's own) keeps its options mapping.
OPTIONS: dict[str, type] = {
    "reference": ReferenceOptions,
    "classical": ClassicalConfig,
    "model": ModelOptions,
}


@dataclass(frozen=True)
class ControllerSpec:
    name: str
    kind: str
    options: Any = None  # the kind's OPTIONS type (a mapping of its fields is built into it)
    description: str = ""

    def __post_init__(self) -> None:
        cls = OPTIONS.get(self.kind)
        opts = {} if self.options is None else self.options
        if cls is not None and isinstance(opts, Mapping):
            opts = from_mapping(cls, opts, where=f"controller {self.name!r} options")
        elif cls is not None and not isinstance(opts, cls):
            raise TypeError(
                f"options of controller {self.name!r} must be a {cls.__name__} or a mapping, "
                f"got {type(opts).__name__}"
            )
        object.__setattr__(self, "options", opts)

    def fingerprint(self) -> str:
        """Hash of what determines the controller's behaviour (model files included)."""
        h = hashlib.sha256(json.dumps(asdict(self), sort_keys=True, default=repr).encode())
        if self.kind == "model":
            run = Path(self.options.path)
            h.update((run / "config.json").read_bytes())
            h.update((run / self.options.which / "model.zip").read_bytes())
            norm = run / self.options.which / STATS_FILE
            if norm.is_file():
                h.update(norm.read_bytes())
        return h.hexdigest()


BUILTIN: dict[str, ControllerSpec] = {
    s.name: s
    for s in (
        ControllerSpec("reference", "reference", None, "MPC + ATSMC, the paper's gains"),
        ControllerSpec(
            "reference_retuned",
            "reference",
            {
                "mpc": {"Q": (10.0, 10.0, 1.0)},
                "atsmc": {"mu": (1000.0, 1000.0), "boundary_layer": 0.02},
            },
            "MPC + ATSMC, retuned (Q, mu, boundary layer)",
        ),
        ControllerSpec(
            "reference_limits",
            "reference",
            {"atsmc": {"anti_windup": "projection"}, "limits": True},
            "MPC + ATSMC with actuator limits and anti-windup",
        ),
        ControllerSpec(
            "reference_smooth",
            "reference",
            {"atsmc": {"anti_windup": "projection", "boundary_layer": 0.05}, "limits": True},
            "reference_limits + a 0.05 boundary layer (the residual-RL recipes' base)",
        ),
        ControllerSpec(
            "reference_d",
            "reference",
            {"mpc": {"include_d": True}},
            "MPC + ATSMC, the leader MPC's prediction model includes the offset d",
        ),
        ControllerSpec(
            "reference_integral",
            "reference",
            {"lateral_integral": 2.0},
            "MPC + ATSMC + integral action on the leader's lateral error (gain 2, chosen on "
            "validation seeds by benchmarks/tune_integral.py)",
        ),
        *(
            ControllerSpec(
                name,
                "reference",
                {
                    "mpc": {"include_d": d, "Q": (10.0, 10.0, 1.0)},
                    "follower_mpc": {},  # tuned on the leader-only task: the leader's MPC only
                    "atsmc": {
                        "anti_windup": "projection",
                        "boundary_layer": 0.05,
                        "mu": (30000.0, 30000.0),
                    },
                    "limits": True,
                    "lateral_integral": k_i,
                },
                f"{base} retuned under an effort constraint (Q = diag(10, 10, 1), mu = 30000; "
                "training/retune.py)",
            )
            for name, d, k_i, base in (
                ("reference_tuned", False, 0.0, "reference_smooth"),
                ("reference_d_tuned", True, 0.0, "reference_smooth + include_d"),
                (
                    "reference_d_integral_tuned",
                    True,
                    2.0,
                    "reference_smooth + include_d + integral action (the residual recipe's base)",
                ),
            )
        ),
        *(
            ControllerSpec(
                name,
                "reference",
                {
                    "atsmc": {"anti_windup": "projection", "boundary_layer": 0.05},
                    "limits": True,
                    "predictor": {"horizon": horizon, "accel_window": 0.1, "guard": 0.5},
                    "recovery": {},
                },
                text,
            )
            for name, horizon, text in (
                (
                    "reference_predictor",
                    0.2,
                    "reference_smooth whose followers extrapolate the leader they receive over "
                    "the nominal 0.2 s delay (pose and velocity), keep a 0.5 m gap behind it, "
                    "and track their slots by Kanayama's law when far from them",
                ),
                (
                    "reference_predictor_stamped",
                    "age",
                    "reference_predictor extrapolating over each packet's own age (its time "
                    "stamp) instead of the nominal delay",
                ),
            )
        ),
        ControllerSpec(
            "privileged_d_paper",
            "reference",
            {"mpc": {"include_d": True}, "privileged": ("d",)},
            "NOT DEPLOYABLE: reference_d whose leader MPC predicts with the plant's true d",
        ),
        *(
            ControllerSpec(
                name,
                "reference",
                {
                    "mpc": {"include_d": True, "Q": (10.0, 10.0, 1.0)},
                    "follower_mpc": {},
                    "atsmc": {
                        "anti_windup": "projection",
                        "boundary_layer": 0.05,
                        "mu": (30000.0, 30000.0),
                    },
                    "limits": True,
                    "privileged": priv,
                },
                text,
            )
            for name, priv, text in (
                (
                    "privileged_d",
                    ("d",),
                    "NOT DEPLOYABLE: reference_d_tuned whose leader MPC predicts with the "
                    "plant's true d (a bound on velocity-level corrections)",
                ),
                (
                    "privileged_d_disturbance",
                    ("d", "disturbance"),
                    "NOT DEPLOYABLE: privileged_d plus a feed-forward of the leader's true "
                    "disturbance of the previous step",
                ),
            )
        ),
        ControllerSpec(
            "reference_no_comp",
            "reference",
            {"compensation": False},
            "MPC + ATSMC without adaptive compensation",
        ),
        ControllerSpec("classical", "classical", None, "Kanayama tracking + PI velocity loops"),
    )
}
#: the default list: every built-in but the leader-only retunes (on request: they take a
#: third longer and lose formations, see docs/benchmark.md) and the privileged bounds
ON_REQUEST = (
    "reference_tuned",
    "reference_d_tuned",
    "reference_d_integral_tuned",
    "privileged_d_paper",
    "privileged_d",
    "privileged_d_disturbance",
)
DEFAULT_CONTROLLERS = tuple(n for n in BUILTIN if n not in ON_REQUEST)


def resolve_controller(text: str) -> ControllerSpec:
    """A built-in name, or ``[label=]path`` of a training run; fails listing valid choices."""
    if text in BUILTIN:
        return BUILTIN[text]
    label, _, path = text.rpartition("=") if "=" in text else ("", "", text)
    run = Path(path)
    if path in shipped_models.available() and not run.exists():
        run, label = shipped_models.path(path), label or path
    if not run.exists():
        raise ValueError(
            f"unknown controller {text!r}: not a built-in ({', '.join(BUILTIN)}), not a "
            f"shipped model ({', '.join(shipped_models.available()) or 'none'}) and no such "
            "path (a training run folder of `wmrf train`)"
        )
    cfg_path = run / "config.json"
    model = run / "final" / "model.zip"
    for p in (cfg_path, model):
        if not p.is_file():
            raise ValueError(f"controller {text!r}: unreadable model, missing {p}")
    try:
        cfg = json.loads(cfg_path.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"controller {text!r}: unreadable {cfg_path}: {e}") from None
    if not isinstance(cfg, dict):
        raise ValueError(
            f"controller {text!r}: {cfg_path} is not a training config (a JSON object)"
        )
    import zipfile

    if not zipfile.is_zipfile(model):
        raise ValueError(f"controller {text!r}: unreadable model, {model} is not a zip archive")
    agent = cfg.get("agent", "leader")
    if agent not in ("leader", "followers"):
        raise ValueError(
            f"controller {text!r}: agent must be 'leader' or 'followers', got {agent!r}"
        )
    _check_training_env(text, cfg)
    mode, base = str(cfg.get("mode", "model")), run.resolve().name
    name = label or (base if base.startswith(mode) else f"{mode}_{base}")
    if not _NAME.match(name):
        raise ValueError(f"controller label must match {_NAME.pattern}, got {name!r}")
    return ControllerSpec(
        name, "model", ModelOptions(str(run.resolve())), f"{cfg.get('mode')} {cfg.get('algo')}"
    )


def _check_training_env(text: str, cfg: dict) -> None:
    """The run's leader must act as the suites' leader does (torque mode, same step)."""
    try:
        env = from_mapping(TrainConfig, cfg, where="training config").env_config()
    except (TypeError, ValueError) as e:
        raise ValueError(f"controller {text!r}: invalid training config: {e}") from None
    role: Role = "follower" if cfg.get("agent") == "followers" else "leader"
    want = make_config(**COMMON).robot_kind(role)
    if env.robot_kind(role) != want or not np.isclose(env.resolved_step_dt, COMMON["step_dt"]):
        raise ValueError(
            f"controller {text!r} was trained with a {env.robot_kind(role)!r} {role}, "
            f"step_dt={env.resolved_step_dt}; the suites run a {want!r} {role}, "
            f"step_dt={COMMON['step_dt']}"
        )


class Agent(abc.ABC):
    """What acts in one cell: ``reset``, ``act`` and optional diagnostics."""

    @abc.abstractmethod
    def __init__(self, cfg, options: Any, batch: int) -> None:
        """Build for env config ``cfg``, the spec's ``options`` and ``batch`` episodes."""

    @abc.abstractmethod
    def reset(self) -> None:
        """Start the batch of episodes."""

    @abc.abstractmethod
    def act(self, state: np.ndarray, follower_view: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Normalised actions ``(B, 2 (1 + n))`` in agent order.

        ``state`` is the measured global state, ``follower_view`` the same with the leader
        as the followers received it over the scenario's link, ``obs`` the env's
        observations. The bench's env has a perfect link (the link acts on the
        measurements), so the followers' entries of ``obs`` hold the true leader: build a
        follower's observation from ``follower_view``, as :class:`FollowerModelAgent` does.
        """

    #: privileged (not deployable) knowledge the agent reads from the simulator, a subset of
    #: :data:`PRIVILEGED`; the runner calls :meth:`give_privileged` before every ``act``
    privileged: tuple[str, ...] = ()

    def give_privileged(self, d: np.ndarray, disturbance: np.ndarray) -> None:
        """The plant's true leader offset ``d`` (B,) m and last disturbance (B, 2) N."""
        return None

    def observe_link(self, age: np.ndarray) -> None:
        """How old the leader state in ``follower_view`` is (B,) s; called before ``act``."""
        return None

    def estimate(self) -> np.ndarray | None:
        """The leader's disturbance estimate ``F^`` (B, 2) N, or None."""
        return None

    def qp_records(self, B: int) -> list[tuple[list[float], int]] | None:
        """Per episode: (QP wall times in s, fallback count), or None without QPs."""
        return None


def _flat(acts: dict, agents) -> np.ndarray:
    return np.concatenate([acts[a] for a in agents], axis=-1)


class ReferenceAgent(Agent):
    def __init__(
        self, cfg, options: ReferenceOptions, batch: int, policy: ReferencePolicy | None = None
    ) -> None:
        """``policy``, if given, replaces the one ``options`` describe (a training run's)."""
        atsmc = options.atsmc
        if options.limits:
            atsmc = dataclasses.replace(atsmc, u_max=tuple(cfg.u_max))
        self.policy = policy or ReferencePolicy(
            cfg,
            options.mpc,
            atsmc,
            compensation=options.compensation,
            batch=batch,
            follower_mpc=options.follower_mpc,
            lateral_integral=options.lateral_integral,
            lateral_window=options.lateral_window,
            predictor=options.predictor,
            recovery=options.recovery,
        )
        self.n = cfg.n_followers
        self.has_estimate = options.compensation and bool(torque_mask(cfg)[0])
        self.privileged = options.privileged
        if "disturbance" in self.privileged and not torque_mask(cfg)[0]:
            raise ValueError("privileged 'disturbance' needs a torque-mode leader")
        self.u_max = np.asarray(cfg.u_max, dtype=float)
        self._ff: np.ndarray | None = None

    def observe_link(self, age):
        self.policy.leader_age = np.asarray(age, dtype=float)

    def give_privileged(self, d, disturbance):
        if "d" in self.privileged:
            self.policy.leader_d = np.array(d, dtype=float)
        if "disturbance" in self.privileged:
            self._ff = np.asarray(disturbance, dtype=float) / self.u_max

    def reset(self) -> None:
        self._ff = None
        self.policy.reset()
        self.policy.ctrl.leader_mpc.diagnostics.clear()
        if self.policy.ctrl.follower_mpc is not None:
            self.policy.ctrl.follower_mpc.diagnostics.clear()

    def reference_actions(self, state, follower_view) -> np.ndarray:
        return _flat(self.policy(state, follower_view), self.policy.agents)

    def act(self, state, follower_view, obs):
        a = self.reference_actions(state, follower_view)
        if self._ff is not None:  # the leader's torque entries, as a residual with alpha 1
            a[:, :2] = np.clip(a[:, :2] + self._ff, -1.0, 1.0)
        return a

    def estimate(self):
        if not self.has_estimate:
            return None
        return self.policy.tstate.F_hat[:, 0].copy()

    def qp_records(self, B):
        ctrl = self.policy.ctrl
        ld = ctrl.leader_mpc.diagnostics
        out = []
        for b in range(B):
            sub = ld.subset(b, B)
            times = list(sub.wall_time)
            fb = sum(1 for f in sub.fallback if f)
            if ctrl.follower_mpc is not None:
                fd = ctrl.follower_mpc.diagnostics
                n = self.n
                for i in range(n):
                    fs = fd.subset(b * n + i, B * n)
                    times += fs.wall_time
                    fb += sum(1 for f in fs.fallback if f)
            out.append((times, fb))
        return out


class ClassicalAgent(Agent):
    def __init__(self, cfg, options: ClassicalConfig, batch: int) -> None:
        self.policy = ClassicalPolicy(cfg, options, batch=batch)
        self.n = cfg.n_followers

    def reset(self) -> None:
        self.policy.reset()

    def act(self, state, follower_view, obs):
        return _flat(self.policy(state, follower_view), self.policy.agents)


class ModelAgent(ReferenceAgent):
    """A trained leader policy (residual on the reference, any channel, or pure RL).

    The residual is combined by the same :class:`~wmrf_env.residual.ResidualController`
    that trained it (the leader's residual only; the followers act by the reference with the
    paper's MPC settings, since the policy was trained without followers).
    """

    def __init__(self, cfg, options: ModelOptions, batch: int) -> None:
        from training.train import load_controller

        ctrl = load_controller(options.path, options.which)
        alpha = float(np.atleast_1d(np.asarray(ctrl.residual.alpha, dtype=float))[0])
        res = dataclasses.replace(
            ctrl.residual, alpha=(alpha,) + (0.0,) * cfg.n_followers, alpha_warmup_steps=0
        )
        # a leader policy: its MPC settings are the leader's; the followers use the paper's
        self.core = ResidualController(cfg, res, batch, follower_mpc=MPCConfig())
        self.policy = self.core.policy
        self.n = cfg.n_followers
        self.has_estimate = res.compensation and bool(torque_mask(cfg)[0])
        self.ctrl = ctrl
        self.pure = ctrl.mode == "pure"  # pure runs train on the plain env observation
        dim = int(np.prod(ctrl.model.observation_space.shape))
        want = len(LEADER_OBS) + (0 if self.pure else self.core.n_leader_features)
        if dim != want:
            raise ValueError(f"model {options.path}: observation size {dim}, expected {want}")

    def reset(self) -> None:
        super().reset()
        self.core.reset()

    def act(self, state, follower_view, obs):
        self.core.reference(state, follower_view)
        lo = np.asarray(obs[:, : len(LEADER_OBS)], dtype=np.float32)
        if self.pure:
            a = self.core.a_ref.copy()
            a[:, 0] = np.clip(self.ctrl.act(lo), -1.0, 1.0)
            return a.reshape(len(a), -1)
        lo = np.concatenate([lo, self.core.leader_features()], axis=1)
        r = np.zeros((len(lo), 1 + self.n, self.core.k))
        r[:, 0] = self.ctrl.act(lo)
        out, _, _ = self.core.combine(r)
        return out.reshape(len(out), -1)


class FollowerModelAgent(ReferenceAgent):
    """A trained parameter-shared follower policy (residual on the reference, or pure).

    Every follower observes what the envs give it (:func:`~wmrf_env.interface.
    follower_observations`), built here from the followers' view: the measured leader over
    the scenario's link (never the true state) and the controllers' model ``d``; a residual
    policy also observes its reference action. The leader, and the followers' reference,
    act by the reference with the run's settings (its MPC, ATSMC and predictor), as in
    training.
    """

    def __init__(self, cfg, options: ModelOptions, batch: int) -> None:
        from training.train import load_controller

        self.ctrl = ctrl = load_controller(options.path, options.which)
        res = ctrl.residual
        # the reference of the run's training env, built as training builds it
        ref = ReferenceOptions(compensation=res.compensation)
        super().__init__(cfg, ref, batch, policy=res.reference_policy(cfg, batch))
        self.pure = ctrl.mode == "pure"
        self.alpha = float(np.atleast_1d(np.asarray(res.alpha, dtype=float))[-1])
        self.slots = cfg.slots
        self.d = cfg.plant.d  # the controllers' model of the leader's offset
        self.fscale = self.policy.fscale
        self.prev = np.zeros((batch, self.n, 2))
        dim = int(np.prod(ctrl.model.observation_space.shape))
        self.observe_age = res.observe_link_age
        self.res, self.dt = res, cfg.resolved_step_dt
        want = len(FOLLOWER_OBS) + (0 if self.pure else 2) + self.observe_age
        if dim != want:
            raise ValueError(f"model {options.path}: observation size {dim}, expected {want}")

    def reset(self) -> None:
        super().reset()
        self.prev[:] = 0.0

    def act(self, state, follower_view, obs):
        a = self.reference_actions(state, follower_view).reshape(len(state), 1 + self.n, 2)
        B, n = len(state), self.n
        lay = self.policy.layout
        fv = np.asarray(follower_view, dtype=float)
        followers = np.asarray(state, dtype=float)[:, lay.followers].reshape(B, n, -1)
        fo = follower_observations(fv[:, lay.leader], followers, self.slots, self.prev, self.d)
        fo = np.clip(fo, -OBS_LIMIT, OBS_LIMIT).astype(np.float32).reshape(B * n, -1)
        if not self.pure:
            fo = np.concatenate([fo, np.clip(a[:, 1:], -1, 1).reshape(B * n, 2)], axis=1)
        age = np.zeros(B) if self.policy.leader_age is None else self.policy.leader_age
        if self.observe_age:
            fo = np.concatenate([fo, np.repeat(age, n)[:, None]], axis=1)
        r = np.asarray(self.ctrl.act(fo.astype(np.float32)), dtype=float).reshape(B, n, 2)
        if self.pure:
            fa = np.clip(r, -1.0, 1.0)
        else:
            gate = self.res.age_gate_factor(age, self.dt).reshape(B, 1, 1)
            fa, _ = residual_action(a[:, 1:], r, self.alpha * gate)
        a[:, 1:] = fa
        self.prev = np.clip(fa, -1.0, 1.0)
        return a.reshape(B, -1)


# kind -> Agent class, called as ``cls(env_config, spec.options, batch)``
AGENTS: dict[str, type[Agent]] = {
    "reference": ReferenceAgent,
    "classical": ClassicalAgent,
    "model": ModelAgent,  # a followers' run builds a FollowerModelAgent (see build)
}


def build(spec: ControllerSpec, cfg, batch: int) -> Agent:
    """The :class:`Agent` of ``spec`` for env config ``cfg`` and ``batch`` episodes."""
    if spec.kind not in AGENTS:
        raise ValueError(f"controller kind must be one of {tuple(AGENTS)}, got {spec.kind!r}")
    if spec.kind == "model" and AGENTS["model"] is ModelAgent:
        run = json.loads((Path(spec.options.path) / "config.json").read_text())
        if run.get("agent") == "followers":
            return FollowerModelAgent(cfg, spec.options, batch)
    return AGENTS[spec.kind](cfg, spec.options, batch)
