"""Named, versioned, frozen scenario suites of ``wmrf bench``.

A suite is a list of scenarios, each a formation-env configuration (a preset plus
overrides), an episode length, what the controllers' measurements suffer (sensor noise, a
delayed leader link) and a fixed seed list. Every suite version is frozen: the SHA-256 of its
canonical JSON (:func:`suite_hash`) is recorded in :data:`FROZEN`, and looking a suite up
(:func:`get_suite`) fails if its definition no longer matches. Changing a scenario means
adding a new version (``standard-v2``), never editing ``standard-v1``; results cite
``<name>-v<version>`` and the hash.

Common to every scenario (:data:`COMMON`): the leader acts in torque mode at 100 Hz
(``step_dt = 0.01`` s) and its controller owns the inner velocity loop; the MPC period is
``T = 0.1`` s; followers are kinematic (the paper's setting) and take velocity commands.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from typing import Any

from wmrf_env._validation import check_nonnegative, check_positive, parse_seeds, validate_seeds
from wmrf_env.comm import LinkConfig
from wmrf_env.config import make_config

__all__ = ["parse_seeds", "validate_seeds"]  # re-exported: they live with the validators

COMMON: dict[str, Any] = {"leader_action": "torque", "step_dt": 0.01, "T": 0.1}

HELD_OUT_SEEDS = tuple(range(100_000, 100_010))  # disjoint from training and validation seeds
SMOKE_SEEDS = (100_000, 100_001, 100_002)


@dataclass(frozen=True)
class Scenario:
    """One benchmark scenario: an env configuration, what the controllers measure, seeds."""

    name: str
    description: str
    env: dict  # make_config arguments: {"preset": ..., field: value, ...} (COMMON added)
    seeds: tuple
    seconds: float = 40.0  # episode length
    skip_seconds: float = 5.0  # transient excluded from RMSE / max / effort metrics
    state_noise: tuple = (0.0, 0.0, 0.0)  # std of the measured [position m, heading rad, velocity]
    comm_delay: float = 0.0  # s, age of the leader state the followers receive
    comm_jitter: float = 0.0  # s, extra latency per packet ~ U[0, comm_jitter]
    comm_dropout: float = 0.0  # probability that a leader packet is lost
    deterministic: bool = False  # every seed gives the same episode (one seed suffices)
    held_out: bool = True  # not the training distribution

    def __post_init__(self) -> None:
        check_positive("seconds", self.seconds)
        check_nonnegative("skip_seconds", self.skip_seconds)
        try:  # validates comm_delay, comm_jitter, comm_dropout
            self.link()
        except ValueError as e:
            raise ValueError(f"scenario {self.name!r}: comm_{e}") from None
        if len(self.state_noise) != 3:
            raise ValueError(f"state_noise must have 3 entries, got {self.state_noise!r}")
        for i, x in enumerate(self.state_noise):
            check_nonnegative(f"state_noise[{i}]", x)
        object.__setattr__(self, "seeds", validate_seeds(self.seeds, f"scenario {self.name!r}"))

    def link(self) -> LinkConfig:
        """The leader -> follower link of this scenario (:mod:`wmrf_env.comm`)."""
        return LinkConfig(delay=self.comm_delay, jitter=self.comm_jitter, dropout=self.comm_dropout)

    def env_config(self, seconds: float | None = None):
        """The :class:`~wmrf_env.config.FormationConfig` of this scenario."""
        kw = dict(self.env)
        preset = kw.pop("preset", "random")
        kw = {**COMMON, **kw, "episode_seconds": float(seconds or self.seconds)}
        return make_config(preset, **kw)


@dataclass(frozen=True)
class Suite:
    name: str
    version: int
    description: str
    scenarios: tuple = field(default_factory=tuple)

    @property
    def id(self) -> str:
        return f"{self.name}-v{self.version}"

    def scenario(self, name: str) -> Scenario:
        for s in self.scenarios:
            if s.name == name:
                return s
        raise ValueError(
            f"unknown scenario {name!r} in suite {self.id}; valid choices: "
            f"{', '.join(s.name for s in self.scenarios)}"
        )


def _standard_v1() -> Suite:
    S = HELD_OUT_SEEDS
    bumps = {"bump_amp": (20.0, 40.0), "bump_width": (1.0, 3.0), "n_bumps": (2, 4)}
    return Suite(
        "standard",
        1,
        "The paper's scenario, the training distribution and eight held-out shifts.",
        (
            Scenario(
                "paper",
                "Section 4: circle (32), disturbance (33) on the leader, paper initial errors.",
                {"preset": "paper"},
                (0,),
                deterministic=True,
                held_out=False,
            ),
            Scenario(
                "train",
                "The training distribution: random friction bumps/sinusoids, random initial.",
                {"preset": "random"},
                S,
                held_out=False,
            ),
            Scenario(
                "bumps_strong",
                "Stronger and longer bumps: 2-4 per channel, 20-40 N, 1-3 s wide.",
                {"preset": "random", "disturbance_ranges": bumps},
                S,
            ),
            Scenario(
                "coulomb_viscous",
                "Training bumps plus Coulomb (1-3 N) and viscous (0.5-2 N s/m) friction.",
                {
                    "preset": "random",
                    "disturbance_ranges": {"coulomb": (1.0, 3.0), "viscous": (0.5, 2.0)},
                },
                S,
            ),
            Scenario(
                "mismatch",
                "Plant parameters m, J, d off the controllers' model by up to +/-30 %.",
                {"preset": "random", "param_randomization": 0.3},
                S,
            ),
            Scenario(
                "sensor_noise",
                "Gaussian noise on measured states: 2 cm, 0.01 rad, 0.05 m/s (rad/s).",
                {"preset": "random", "obs_noise": 0.02},
                S,
                state_noise=(0.02, 0.01, 0.05),
            ),
            Scenario(
                "figure_eight",
                "Figure-eight reference instead of the circle.",
                {"preset": "random", "trajectory": "figure_eight"},
                S,
            ),
            Scenario(
                "random_smooth",
                "A seeded random smooth reference path per episode.",
                {"preset": "random", "trajectory": "random_smooth"},
                S,
            ),
            Scenario(
                "four_followers",
                "Four followers (slots 1 m and 2 m to each side).",
                {"preset": "random", "n_followers": 4},
                S,
            ),
            Scenario(
                "comm_delay",
                "The followers receive the leader's state 0.2 s late (two MPC periods).",
                {"preset": "random"},
                S,
                comm_delay=0.2,
            ),
        ),
    )


COMM_SEEDS = tuple(range(100_000, 100_030))  # 30 held-out seeds per link condition


def _standard_v2() -> Suite:
    """standard-v1's scenarios, ``comm_delay`` on 30 seeds, and five held-out link conditions."""
    v1 = _standard_v1()
    keep = [sc for sc in v1.scenarios if sc.name != "comm_delay"]
    S = COMM_SEEDS
    link = (
        Scenario(
            "comm_delay",
            "The followers receive the leader's state 0.2 s late (two MPC periods); 30 seeds.",
            {"preset": "random"},
            S,
            comm_delay=0.2,
        ),
        *(
            Scenario(
                f"comm_delay_{ms}ms",
                f"As comm_delay with a {ms} ms delay.",
                {"preset": "random"},
                S,
                comm_delay=ms / 1000.0,
            )
            for ms in (100, 300, 400)
        ),
        Scenario(
            "comm_jitter",
            "A jittered delay: 0.1 s plus U[0, 0.2] s per packet (packets may overtake).",
            {"preset": "random"},
            S,
            comm_delay=0.1,
            comm_jitter=0.2,
        ),
        Scenario(
            "comm_dropout",
            "A 0.2 s delay and 80 % of the leader's packets lost (the last one is held).",
            {"preset": "random"},
            S,
            comm_delay=0.2,
            comm_dropout=0.8,
        ),
    )
    return Suite(
        "standard",
        2,
        "standard-v1's scenarios, comm_delay on 30 seeds, and five held-out link conditions "
        "(delays of 0.1, 0.3 and 0.4 s, a jittered delay, packet dropout).",
        (*keep, *link),
    )


def _smoke_v1() -> Suite:
    return Suite(
        "smoke",
        1,
        "Three short scenarios on three seeds, for tests and a quick look (not for citing).",
        (
            Scenario(
                "train",
                "Training distribution, 4 s.",
                {"preset": "random"},
                SMOKE_SEEDS,
                seconds=4.0,
                skip_seconds=1.0,
                held_out=False,
            ),
            Scenario(
                "sensor_noise",
                "Sensor noise, 4 s.",
                {"preset": "random", "obs_noise": 0.02},
                SMOKE_SEEDS,
                seconds=4.0,
                skip_seconds=1.0,
                state_noise=(0.02, 0.01, 0.05),
            ),
            Scenario(
                "comm_delay",
                "Delayed leader link, 4 s.",
                {"preset": "random"},
                SMOKE_SEEDS,
                seconds=4.0,
                skip_seconds=1.0,
                comm_delay=0.2,
            ),
        ),
    )


SUITES: dict[str, Suite] = {s.id: s for s in (_standard_v1(), _standard_v2(), _smoke_v1())}
LATEST: dict[str, str] = {"standard": "standard-v2", "smoke": "smoke-v1"}
DEFAULT_SUITE = "standard"

# SHA-256 of each suite's canonical JSON, recorded when the version was frozen.
FROZEN: dict[str, str] = {
    "standard-v1": "097ece94eb5322128132099a3445f803129c602026d8083e258b59b25752faf4",
    "standard-v2": "21e105594c9194cb326488a2fc9b7674dd22cda2e1a2122e44cbf605933839e1",
    "smoke-v1": "350b12eaac985e36437190b85f751927057dc71180f5b2bd3d9ec479b684b096",
}


#: FormationConfig fields added after standard-v1 was frozen, with their defaults: left out of
#: a scenario's canonical form while at the default, so that old suites keep their hash.
ADDED_FIELDS: dict[str, Any] = {
    "leader_robot": None,
    "follower_robot": None,
    "limit_tracked_torque": True,
    "leader_link": asdict(LinkConfig()),
    "observation_bounds": "limit",
}
#: Scenario fields added after standard-v1 was frozen, left out the same way.
ADDED_SCENARIO_FIELDS: dict[str, Any] = {"comm_jitter": 0.0, "comm_dropout": 0.0}


def _canonical_config(cfg) -> dict:
    d = asdict(cfg)
    for k, default in ADDED_FIELDS.items():
        if d.get(k, default) == default:
            d.pop(k, None)
    return d


def canonical_json(suite: Suite) -> str:
    """The suite's definition plus every scenario's resolved env configuration.

    With the resolved configurations, a change of a package default that alters a scenario
    also breaks the freeze.
    """
    data = asdict(suite)
    for sc in data["scenarios"]:
        for k, default in ADDED_SCENARIO_FIELDS.items():
            if sc.get(k, default) == default:
                sc.pop(k, None)
    data["resolved"] = {s.name: _canonical_config(s.env_config()) for s in suite.scenarios}
    return json.dumps(data, sort_keys=True, separators=(",", ":"), default=repr)


def suite_hash(suite: Suite) -> str:
    return hashlib.sha256(canonical_json(suite).encode()).hexdigest()


def get_suite(name: str) -> Suite:
    """A suite by ``name`` (latest version) or ``name-vN``; checks it is still frozen."""
    key = LATEST.get(name, name)
    if key not in SUITES:
        choices = sorted(set(LATEST) | set(SUITES))
        raise ValueError(f"unknown suite {name!r}; valid choices: {', '.join(choices)}")
    suite = SUITES[key]
    h = suite_hash(suite)
    if FROZEN.get(key) != h:
        raise RuntimeError(
            f"suite {key} no longer matches its frozen definition (hash {h[:12]} != "
            f"{str(FROZEN.get(key))[:12]}); add a new version instead of editing a frozen one"
        )
    return suite
