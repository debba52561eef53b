"""Configuration of the formation environments (frozen, validated at construction)."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

import numpy as np

from wmrf_env._validation import (
    check_int,
    check_nonnegative,
    check_pair,
    check_positive,
    check_range,
    from_mapping,
)
from wmrf_env.comm import LinkConfig
from wmrf_env.disturbances import DisturbanceRanges
from wmrf_env.params import RobotParams
from wmrf_env.robots import ROBOT_MODELS, RobotModel, RobotSettings, make_robot
from wmrf_env.robots.atsmc import ATSMCConfig
from wmrf_env.trajectories import Circle, FigureEight, Line, RandomSmooth, Trajectory

#: N, the largest actuator limit ``u_max`` accepted (the paper's robots: 64 N)
U_MAX_LIMIT = 1e4

# The paper's Section 4 initial state. The leader starts at the reference's start plus
# PAPER_LEADER_OFFSET (its initial error [1, -1, pi/7]); follower i starts at its slot plus
# PAPER_FOLLOWER_OFFSET, mirrored for slots on the right (psi < 0): for the two paper slots
# that is PAPER_INITIAL, [rho, psi, beta] = [3, +-7 pi/12, +-pi/10], placed by eq. (5).
PAPER_FORMATION = ((1.0, np.pi / 2, 0.0), (1.0, -np.pi / 2, 0.0))
PAPER_INITIAL = ((3.0, 7 * np.pi / 12, np.pi / 10), (3.0, -7 * np.pi / 12, -np.pi / 10))
PAPER_LEADER_OFFSET = (1.0, -1.0, np.pi / 7)  # m, m, rad
PAPER_FOLLOWER_OFFSET = (2.0, np.pi / 12, np.pi / 10)  # m, rad, rad
FormationName = Literal["paper", "line", "wedge", "column"]
ActionMode = Literal["velocity", "torque"]
Dynamics = Literal["kinematic", "torque"]
DisturbanceMode = Literal["random", "paper", "none"]
InitialMode = Literal["paper", "random"]
TrajectoryName = Literal["circle", "figure_eight", "line", "random_smooth"]
Disturbed = Literal["leader", "all", "followers"]
Role = Literal["leader", "follower"]
ObservationBounds = Literal["limit", "tight"]
FORMATIONS: tuple[str, ...] = get_args(FormationName)
ACTION_MODES: tuple[str, ...] = get_args(ActionMode)
DYNAMICS: tuple[str, ...] = get_args(Dynamics)
DISTURBANCES: tuple[str, ...] = get_args(DisturbanceMode)
INITIAL: tuple[str, ...] = get_args(InitialMode)
TRAJECTORIES: tuple[str, ...] = get_args(TrajectoryName)
DISTURBED: tuple[str, ...] = get_args(Disturbed)
OBSERVATION_BOUNDS: tuple[str, ...] = get_args(ObservationBounds)

#: (role, action mode, dynamics) -> robot model name (:data:`wmrf_env.robots.ROBOT_MODELS`).
#: A leader always has torque-level dynamics; in velocity mode the ATSMC tracks its command.
ROBOT_KINDS: dict[tuple[str, str, str], str] = {
    ("leader", "velocity", "torque"): "velocity_tracked",
    ("leader", "torque", "torque"): "torque",
    ("follower", "velocity", "kinematic"): "kinematic",
    ("follower", "velocity", "torque"): "velocity_tracked",
    ("follower", "torque", "torque"): "torque",
}


def formation_slots(kind, n: int, spacing: float = 1.0) -> np.ndarray:
    """Desired ``[rho, psi, beta]`` per follower for a named formation or a custom list.

    * ``paper``: the paper's slots (1 m to the left, 1 m to the right), alternating for n > 2
      at growing distance.
    * ``line``: abreast of the leader, alternating left/right, ``spacing`` apart.
    * ``wedge``: a V behind the leader at +/-135 degrees.
    * ``column``: one behind another.
    """
    if not isinstance(kind, str):
        try:
            arr = np.asarray(kind, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(
                f"formation must be one of {FORMATIONS} or a finite ({n}, 3) list of "
                f"[rho, psi, beta], got {kind!r}"
            ) from None
        if arr.shape != (n, 3) or not np.all(np.isfinite(arr)):
            raise ValueError(
                f"formation must be one of {FORMATIONS} or a finite ({n}, 3) list of "
                f"[rho, psi, beta], got shape {arr.shape}"
            )
        if np.any(arr[:, 0] <= 0):
            raise ValueError(f"formation rho must be > 0, got {arr[:, 0].tolist()}")
        return arr
    if kind not in FORMATIONS:
        raise ValueError(f"formation must be one of {FORMATIONS} or a list, got {kind!r}")
    k = np.arange(n)
    side = np.where(k % 2 == 0, 1.0, -1.0)
    rank = 1.0 + k // 2
    if kind in ("paper", "line"):
        return np.stack([spacing * rank, side * np.pi / 2, np.zeros(n)], -1)
    if kind == "wedge":
        return np.stack([spacing * rank * np.sqrt(2.0), side * 3 * np.pi / 4, np.zeros(n)], -1)
    return np.stack([spacing * (k + 1.0), np.full(n, np.pi), np.zeros(n)], -1)


def _random_smooth(rng: np.random.Generator | None) -> Trajectory:
    if rng is None:
        raise ValueError("trajectory 'random_smooth' needs a Generator")
    return dataclasses.replace(RandomSmooth.from_rng(rng), x0=10.0)


#: name -> factory(rng) of the named trajectories; every one starts near (10, 0).
TRAJECTORY_FACTORIES: dict[str, Callable[[np.random.Generator | None], Trajectory]] = {
    "circle": lambda rng: Circle(),  # eq. (32)
    "figure_eight": lambda rng: FigureEight(cx=10.0, cy=0.0, a=10.0, b=10.0, rate=0.15),
    "line": lambda rng: Line(x0=10.0, y0=0.0, heading=0.0, speed=2.0),
    "random_smooth": _random_smooth,  # drawn per episode
}
assert tuple(TRAJECTORY_FACTORIES) == TRAJECTORIES


def make_trajectory(spec, rng: np.random.Generator | None = None) -> Trajectory:
    """A :class:`Trajectory` instance as it is, or the named one (:data:`TRAJECTORY_FACTORIES`)."""
    if isinstance(spec, Trajectory):
        return spec
    if isinstance(spec, str) and spec in TRAJECTORY_FACTORIES:
        return TRAJECTORY_FACTORIES[spec](rng)
    raise ValueError(f"trajectory must be one of {TRAJECTORIES} or a Trajectory, got {spec!r}")


@dataclass(frozen=True)
class FormationConfig:
    """Everything that defines a formation environment.

    Units: metres, seconds, radians, newtons. See the env docstrings for the meaning of each
    field in the observation/action/reward contract.
    """

    n_followers: int = 2
    formation: Any = "paper"  # name in FORMATIONS or an (n, 3) list of [rho, psi, beta]
    formation_spacing: float = 1.0  # m, for named formations
    trajectory: Any = "circle"  # name in TRAJECTORIES or a Trajectory instance
    episode_seconds: float = 40.0  # s
    T: float = 0.1  # s, control period of the reference MPC (and of velocity-mode steps)
    step_dt: float | None = None  # s, env step; None: T, or 0.01 if any robot acts in torque
    leader_action: ActionMode = "velocity"  # "velocity" ([v, w] tracked by the ATSMC), "torque"
    follower_action: ActionMode = "velocity"
    follower_dynamics: Dynamics = "kinematic"  # "kinematic" (paper) or "torque"
    # The robot model of each role by name (wmrf_env.robots.ROBOT_MODELS), e.g.
    # follower_robot="velocity_tracked"; None: chosen by the mode strings above through
    # ROBOT_KINDS. When set, the mode strings follow the model (a conflicting one is an error).
    leader_robot: str | None = None
    follower_robot: str | None = None
    inner_dt: float = 1e-3  # s, inner velocity loop (ATSMC) of torque-level robots
    physics_substeps: int = 1  # RK4 substeps per torque-mode step
    kinematic_substeps: int = 10  # RK4 substeps per step of kinematic followers
    velocity_loop: ATSMCConfig = field(default_factory=ATSMCConfig)  # dt is set from inner_dt
    # Action ranges. Symmetric with power-of-two half-widths, so that scaling a physical
    # command to [-1, 1] and back is exact in floating point (the reference policy through
    # the env then reproduces the core's closed loop bit for bit).
    v_range: tuple[float, float] = (-4.0, 4.0)  # m/s, velocity action range
    w_range: tuple[float, float] = (-2.0, 2.0)  # rad/s
    u_max: tuple[float, float] = (64.0, 64.0)  # N, torque action range +/-u_max
    # Velocity-tracked robots apply at most u_max (the inner loop's torque is clipped at the
    # actuator). False: no limit unless velocity_loop.u_max is set (the v0 envs' behaviour).
    limit_tracked_torque: bool = True
    disturbance: DisturbanceMode = "random"  # "random", "paper" (eq. 33, leader), "none"
    disturbance_ranges: DisturbanceRanges = field(default_factory=DisturbanceRanges)
    disturbed: Disturbed = "leader"  # "leader", "all" or "followers" (torque-level robots only)
    param_randomization: float = 0.0  # +/- fraction on m, J and d of each plant
    initial: InitialMode = "paper"  # "paper" or "random" initial offsets
    initial_noise: float = 0.5  # m / rad scale of "random" initial offsets
    obs_noise: float = 0.0  # std of Gaussian noise on observations (their units)
    # The observation spaces' bounds (wmrf_env.interface.observation_bounds): "limit", every
    # component within +/-OBS_LIMIT (the v1 envs); "tight", angles within +/-pi, previous
    # actions within [-1, 1], the episode fraction within [0, 1] (the v2 envs).
    observation_bounds: ObservationBounds = "limit"
    max_tracking_error: float = 5.0  # m, leader terminates beyond this
    rho_limits: tuple[float, float] = (0.05, 10.0)  # m, a follower outside terminates
    reward_theta_weight: float = 0.1
    reward_effort_weight: float = 0.01
    plant: RobotParams = field(default_factory=RobotParams)
    lookahead: float = 1.0  # s, reference preview in the leader's observation
    #: the leader -> follower link (delay, jitter, dropout; wmrf_env.comm); perfect by default
    leader_link: LinkConfig = field(default_factory=LinkConfig)

    def __post_init__(self) -> None:
        check_int("n_followers", self.n_followers, 0, 64)
        formation_slots(self.formation, self.n_followers, self.formation_spacing)
        check_range("formation_spacing", self.formation_spacing, 0.0, 100.0, lo_open=True)
        if not isinstance(self.trajectory, (str, Trajectory)) or (
            isinstance(self.trajectory, str) and self.trajectory not in TRAJECTORIES
        ):
            raise ValueError(
                f"trajectory must be one of {TRAJECTORIES} or a Trajectory, got {self.trajectory!r}"
            )
        check_positive("episode_seconds", self.episode_seconds)
        check_positive("T", self.T)
        for name, allowed in (
            ("leader_action", ACTION_MODES),
            ("follower_action", ACTION_MODES),
            ("follower_dynamics", DYNAMICS),
            ("disturbance", DISTURBANCES),
            ("initial", INITIAL),
            ("disturbed", DISTURBED),
        ):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        self._apply_robot_names()
        if self.follower_action == "torque" and self.follower_dynamics != "torque":
            raise ValueError(
                "follower_action='torque' needs follower_dynamics='torque', "
                f"got follower_dynamics={self.follower_dynamics!r}"
            )
        follower_cls = ROBOT_MODELS[self.robot_kind("follower")]
        if self.disturbed in ("all", "followers") and not follower_cls.force_input:
            if self.n_followers > 0:
                raise ValueError(
                    f"disturbed={self.disturbed!r} needs follower_dynamics='torque' "
                    f"(the {follower_cls.name!r} followers have no force input)"
                )
        leader_cls = ROBOT_MODELS[self.robot_kind("leader")]
        if self.disturbed in ("all", "leader") and self.disturbance != "none":
            if not leader_cls.force_input:
                raise ValueError(
                    f"disturbed={self.disturbed!r} needs a leader with a force input, "
                    f"got leader_robot={leader_cls.name!r} (use disturbed='followers' or "
                    "disturbance='none')"
                )
        check_positive("inner_dt", self.inner_dt)
        check_int("physics_substeps", self.physics_substeps, 1, 1000)
        check_int("kinematic_substeps", self.kinematic_substeps, 1, 1000)
        sd = self.resolved_step_dt
        check_positive("step_dt", sd)
        n = sd / self.inner_dt
        if leader_cls.inner_loop or follower_cls.inner_loop:
            if abs(n - round(n)) > 1e-9 or round(n) < 1:
                raise ValueError(
                    f"inner_dt must divide step_dt={sd!r} into an integer count, "
                    f"got inner_dt={self.inner_dt!r}"
                )
        m = self.T / sd
        if abs(m - round(m)) > 1e-9 or round(m) < 1:
            raise ValueError(f"step_dt must divide T={self.T!r}, got step_dt={sd!r}")
        if self.max_steps < 1:
            raise ValueError(
                f"episode_seconds must last at least one step (step_dt={sd!r}), "
                f"got episode_seconds={self.episode_seconds!r}"
            )
        for name in ("v_range", "w_range"):
            object.__setattr__(
                self, name, check_pair(name, getattr(self, name), -1e3, 1e3, ordered="<")
            )
        um = check_pair("u_max", self.u_max, 0.0, U_MAX_LIMIT, ordered="")
        if min(um) <= 0:
            raise ValueError(
                f"u_max must be two values in (0, {U_MAX_LIMIT}] N, got {self.u_max!r}"
            )
        object.__setattr__(self, "u_max", um)
        check_range("param_randomization", self.param_randomization, 0.0, 0.9)
        check_range("initial_noise", self.initial_noise, 0.0, 10.0)
        check_range("obs_noise", self.obs_noise, 0.0, 100.0)
        if self.observation_bounds not in OBSERVATION_BOUNDS:
            raise ValueError(
                f"observation_bounds must be one of {OBSERVATION_BOUNDS}, "
                f"got {self.observation_bounds!r}"
            )
        check_range("max_tracking_error", self.max_tracking_error, 0.0, 1e3, lo_open=True)
        rl = check_pair("rho_limits", self.rho_limits, 0.0, 1e6, ordered="<")
        object.__setattr__(self, "rho_limits", rl)
        check_range("reward_theta_weight", self.reward_theta_weight, 0.0, 1e6)
        check_range("reward_effort_weight", self.reward_effort_weight, 0.0, 1e6)
        check_nonnegative("lookahead", self.lookahead)
        if not isinstance(self.plant, RobotParams):
            raise ValueError(f"plant must be a RobotParams, got {type(self.plant).__name__}")
        if not isinstance(self.disturbance_ranges, DisturbanceRanges):
            raise ValueError("disturbance_ranges must be a DisturbanceRanges")
        if not isinstance(self.velocity_loop, ATSMCConfig):
            raise ValueError("velocity_loop must be an ATSMCConfig")
        if not isinstance(self.leader_link, LinkConfig):
            raise ValueError(
                f"leader_link must be a LinkConfig or a mapping, got {self.leader_link!r}"
            )
        if self.n_followers == 0 and not self.leader_link.perfect:
            raise ValueError(
                "leader_link needs followers (it is the leader -> follower link), got "
                f"n_followers=0 and leader_link={self.leader_link!r}"
            )

    @property
    def resolved_step_dt(self) -> float:
        if self.step_dt is not None:
            return float(self.step_dt)
        torque = self.leader_action == "torque" or (
            self.n_followers > 0 and self.follower_action == "torque"
        )
        return 0.01 if torque else self.T

    def robot_kind(self, role: Role) -> str:
        """The robot model name of ``role`` ("leader" or "follower").

        ``leader_robot`` / ``follower_robot`` if set, else the mode strings' entry of
        :data:`ROBOT_KINDS`.
        """
        if role == "leader":
            return self.leader_robot or ROBOT_KINDS[("leader", self.leader_action, "torque")]
        return (
            self.follower_robot
            or ROBOT_KINDS[("follower", self.follower_action, self.follower_dynamics)]
        )

    def _apply_robot_names(self) -> None:
        """Make the mode strings follow ``leader_robot`` / ``follower_robot`` when set."""
        defaults = {f.name: f.default for f in dataclasses.fields(self)}
        for role, key in (("leader", "leader_robot"), ("follower", "follower_robot")):
            name = getattr(self, key)
            if name is None:
                continue
            if name not in ROBOT_MODELS:
                raise ValueError(
                    f"{key} must be one of {tuple(ROBOT_MODELS)} or None, got {name!r}"
                )
            cls = ROBOT_MODELS[name]
            follow: dict[str, str]
            if role == "leader":
                follow = {"leader_action": cls.command}
            else:
                dyn = "torque" if cls.force_input else "kinematic"
                follow = {"follower_action": cls.command, "follower_dynamics": dyn}
            for f, v in follow.items():
                cur = getattr(self, f)
                if cur != v and cur != defaults[f]:
                    raise ValueError(f"{key}={name!r} takes {f}={v!r}, got {f}={cur!r}")
                object.__setattr__(self, f, v)

    @functools.cached_property
    def robot_settings(self) -> RobotSettings:
        return RobotSettings(
            v_range=self.v_range,
            w_range=self.w_range,
            u_max=self.u_max,
            nominal=self.plant,
            loop=self.loop_config,
            physics_substeps=self.physics_substeps,
            limit_tracked_torque=self.limit_tracked_torque,
            kinematic_substeps=self.kinematic_substeps,
        )

    @functools.cached_property
    def leader_model(self) -> RobotModel:
        """The leader's robot model (built once per config)."""
        return make_robot(self.robot_kind("leader"), self.robot_settings)

    @functools.cached_property
    def follower_model(self) -> RobotModel:
        """The followers' robot model (built once per config)."""
        return make_robot(self.robot_kind("follower"), self.robot_settings)

    def robot(self, role: Role) -> RobotModel:
        return self.leader_model if role == "leader" else self.follower_model

    @property
    def max_steps(self) -> int:
        return int(round(self.episode_seconds / self.resolved_step_dt))

    @property
    def slots(self) -> np.ndarray:
        return formation_slots(self.formation, self.n_followers, self.formation_spacing)

    @property
    def loop_config(self) -> ATSMCConfig:
        return dataclasses.replace(self.velocity_loop, dt=self.inner_dt)

    @classmethod
    def from_kwargs(cls, **kwargs: Any) -> FormationConfig:
        """Build from keyword arguments; unknown names are an error (naming them)."""
        return from_mapping(cls, kwargs, where="formation env")


PRESETS: dict[str, dict[str, Any]] = {
    # Section 4 of the paper, non-random: eq. (33) on the leader, paper initial state.
    "paper": dict(disturbance="paper", initial="paper", param_randomization=0.0),
    # The default product: randomized friction bumps on the leader each episode.
    "random": dict(disturbance="random", initial="random"),
    # Harder: all robots torque-level and disturbed, +/-30% parameter mismatch.
    "realistic": dict(
        disturbance="random",
        initial="random",
        follower_dynamics="torque",
        disturbed="all",
        param_randomization=0.3,
        disturbance_ranges=DisturbanceRanges(coulomb=(0.0, 3.0), viscous=(0.0, 2.0)),
    ),
}


def make_config(preset: str | None = None, **kwargs: Any) -> FormationConfig:
    """A preset's settings overridden by ``kwargs``; unknown keys raise ``ValueError``."""
    base: dict[str, Any] = {}
    if preset is not None:
        if preset not in PRESETS:
            raise ValueError(f"preset must be one of {tuple(PRESETS)} or None, got {preset!r}")
        base = dict(PRESETS[preset])
    base.update(kwargs)
    # nested configs may come as mappings (JSON files, command lines): from_mapping builds them
    return FormationConfig.from_kwargs(**base)
