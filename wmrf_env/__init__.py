"""wmrf-env: leader-follower formation control of nonholonomic wheeled mobile robots.

Importing the package registers the Gymnasium ids ``wmrf_env/LeaderTracking-v1`` and
``wmrf_env/Formation-v1`` (and their v0 predecessors); the PettingZoo env is
``wmrf_env.formation_v1`` (and ``formation_v0``).

Time limits: every env truncates itself after ``episode_seconds / step_dt`` steps, decided by
its configuration; the v1 ids register no step limit of their own (``max_episode_steps``
passed to ``gymnasium.make`` adds one as usual). The v0 ids kept their registered limits of
4,000 and 400 steps, which override the configuration, and their velocity-tracked robots
apply torques beyond ``u_max`` (see ``CHANGELOG.md``).
"""

from __future__ import annotations

import gymnasium

__version__ = "0.6.0"

_IDS = {
    "LeaderTracking": ("LeaderTrackingEnv", "make_leader_vec", "leader_tracking_v0", 4000),
    "Formation": ("FormationEnv", "make_formation_vec", "formation_env_v0", 400),
}
for _name, (_cls, _vec, _v0, _v0_steps) in _IDS.items():
    gymnasium.register(
        id=f"wmrf_env/{_name}-v1",
        entry_point=f"wmrf_env.envs.formation_env:{_cls}",
        vector_entry_point=f"wmrf_env.vector:{_vec}",
    )
    # v0, kept for reproducibility: 40 s episodes in the default action modes only, and
    # velocity-tracked robots without the actuator limit.
    gymnasium.register(
        id=f"wmrf_env/{_name}-v0",
        entry_point=f"wmrf_env.envs.formation_env:{_v0}",
        vector_entry_point=f"wmrf_env.vector:{_vec}_v0",
        max_episode_steps=_v0_steps,
    )
