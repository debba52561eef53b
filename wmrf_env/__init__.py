"""wmrf-env: leader-follower formation control of nonholonomic wheeled mobile robots.

Importing the package registers the Gymnasium ids ``wmrf_env/LeaderTracking-v2`` and
``wmrf_env/Formation-v2`` (and their v1 and v0 predecessors); the PettingZoo env is
``wmrf_env.formation_v2`` (and ``formation_v1``, ``formation_v0``).

Versions: v2 is v1 with tight observation bounds and a ``reward_threshold`` (the reference
controller's mean return over seeds 0-4, rounded down; ``benchmarks/returns.py``).
``wmrf_env/LeaderTrackingShort-v2`` and ``wmrf_env/FormationShort-v2`` are the v2 ids with
5 s episodes, for quick sanity runs.

Time limits: every env truncates itself after ``episode_seconds / step_dt`` steps, decided by
its configuration; the v1 and v2 ids register no step limit of their own
(``max_episode_steps`` passed to ``gymnasium.make`` adds one as usual). The v0 ids kept their
registered limits of 4,000 and 400 steps, which override the configuration, and their
velocity-tracked robots apply torques beyond ``u_max`` (see ``CHANGELOG.md``).
"""

from __future__ import annotations

import gymnasium

__version__ = "0.7.3"

#: episode length of the ``...Short-v2`` ids (s)
SHORT_EPISODE_SECONDS = 5.0

_IDS = {
    "LeaderTracking": ("LeaderTrackingEnv", "make_leader_vec", "leader_tracking", 4000, -1.0),
    "Formation": ("FormationEnv", "make_formation_vec", "formation_env", 400, -2.0),
}
for _name, (_cls, _vec, _fn, _v0_steps, _threshold) in _IDS.items():
    gymnasium.register(
        id=f"wmrf_env/{_name}-v2",
        entry_point=f"wmrf_env.envs.formation_env:{_fn}_v2",
        vector_entry_point=f"wmrf_env.vector:{_vec}_v2",
        reward_threshold=_threshold,
    )
    # 5 s episodes for quick sanity runs (a return to compare is in docs/environments.md)
    gymnasium.register(
        id=f"wmrf_env/{_name}Short-v2",
        entry_point=f"wmrf_env.envs.formation_env:{_fn}_v2",
        vector_entry_point=f"wmrf_env.vector:{_vec}_v2",
        kwargs={"episode_seconds": SHORT_EPISODE_SECONDS},
    )
    gymnasium.register(
        id=f"wmrf_env/{_name}-v1",
        entry_point=f"wmrf_env.envs.formation_env:{_cls}",
        vector_entry_point=f"wmrf_env.vector:{_vec}",
    )
    # v0, kept for reproducibility: 40 s episodes in the default action modes only, and
    # velocity-tracked robots without the actuator limit.
    gymnasium.register(
        id=f"wmrf_env/{_name}-v0",
        entry_point=f"wmrf_env.envs.formation_env:{_fn}_v0",
        vector_entry_point=f"wmrf_env.vector:{_vec}_v0",
        max_episode_steps=_v0_steps,
    )
