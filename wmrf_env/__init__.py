"""wmrf-env: leader-follower formation control of nonholonomic wheeled mobile robots.

Importing the package registers the Gymnasium ids ``wmrf_env/LeaderTracking-v0`` and
``wmrf_env/Formation-v0``; the PettingZoo env is ``wmrf_env.formation_v0``.
"""

from __future__ import annotations

import gymnasium

__version__ = "0.1.0"

# 40 s episodes: 4,000 steps of 10 ms (torque mode) and 400 steps of 0.1 s (velocity mode).
gymnasium.register(
    id="wmrf_env/LeaderTracking-v0",
    entry_point="wmrf_env.envs.formation_env:LeaderTrackingEnv",
    vector_entry_point="wmrf_env.vector:make_leader_vec",
    max_episode_steps=4000,
)
gymnasium.register(
    id="wmrf_env/Formation-v0",
    entry_point="wmrf_env.envs.formation_env:FormationEnv",
    vector_entry_point="wmrf_env.vector:make_formation_vec",
    max_episode_steps=400,
)
